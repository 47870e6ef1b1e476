/* rti_fit_internal.h (private to worker/src/rti_*.c): the RTI fit object
 * shared by the fitting side (rti_fit.c: sink callbacks, kernels, solves,
 * leave-one-out) and the output side (rti_out.c: the quantise-and-write
 * pass over the temporary file, the report, the viewer page).
 *
 * A temporary record per pixel holds the canonical planes (rtibasis.h) of
 * every output basis, concatenated in out_basis order, as IEEE half floats
 * (see rti_fit.c for the error bound).  The file holds rows top first, row
 * y at byte offset y * rstride * 2 in the anonymous file tfd (rstride: W *
 * rec halves rounded up to TEMP_ALIGN bytes, so that every row starts
 * aligned for O_DIRECT); inside a row the
 * pixels go in tiles of TILE_X (the last one narrower), and a tile of nx
 * pixels starting at x0 is stored plane-major at half offset x0 * rec of
 * its row: plane p of pixel x0 + i at x0 * rec + p * nx + i.  Plane-major
 * tiles let both passes convert 8 values per instruction.
 *
 * Kernels: the accumulation, the half-float store and the final
 * quantisation have an AVX2 + FMA + F16C version (x86-64-v3, chosen at
 * run time when the CPU has it) and a portable one, and the accumulation
 * an AVX-512 one (F, BW, VL; the same bits as AVX2); FCT_RTI_KERNEL=avx2
 * or generic in the environment caps the choice (the tests compare them).
 * The temporary file is written in pieces of at most 256 KiB (small page
 * cache folios, see rti_io.c); FCT_RTI_TEMP=memory makes it a memfd.
 */
#ifndef FACTURE_RTI_FIT_INTERNAL_H
#define FACTURE_RTI_FIT_INTERNAL_H

#include <stdbool.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

#include "facture/fs.h"
#include "facture/rti_fit.h"

#define TILE_X 64
#define CONV_TILES 4 /* tiles of a compact strip converted at a time (rti_fit.c do_block) */
#define BLOCK_ROWS 8
#define CHUNK_ROWS 64
#define PTM_T 6
#define MAX_T 15 /* PTM 6 + HSH 9 */
#define MAX_OUT 3
#define MAX_REC 54 /* planes of a record: HSH3 27 + PTM-LRGB 9 + PTM-RGB 18 */
#define HALF_CLAMP 65000.0f
#define TEMP_ALIGN 4096 /* O_DIRECT: buffers, offsets and lengths in these units */

/* --- IEEE 754 binary16, round to nearest even --- */

static inline uint16_t
f2h (float f)
{
  uint32_t x;
  memcpy (&x, &f, 4);
  uint32_t sign = (x >> 16) & 0x8000u, ax = x & 0x7fffffffu;
  /* the common case, a normal half: rebias the exponent and round the 13
   * dropped bits to nearest even, in one add */
  if (ax - 0x38800000u < 0x477ff000u - 0x38800000u)
    return (uint16_t)(sign | ((ax - 0x38000000u + 0xfffu + ((ax >> 13) & 1u)) >> 13));
  if (ax >= 0x7f800000u)
    return (uint16_t)(sign | (ax > 0x7f800000u ? 0x7e00u : 0x7c00u));
  if (ax >= 0x477ff000u) /* rounds to >= 65520: overflow */
    return (uint16_t)(sign | 0x7c00u);
  if (ax < 0x38800000u) /* below the smallest normal half: subnormal or 0 */
    {
      if (ax < 0x33000000u)
        return (uint16_t)sign;
      uint32_t m = (ax & 0x7fffffu) | 0x800000u;
      int shift = 113 - (int)(ax >> 23) + 13; /* 14..24 */
      uint32_t h = m >> shift, rem = m & ((1u << shift) - 1), half = 1u << (shift - 1);
      if (rem > half || (rem == half && (h & 1)))
        h++;
      return (uint16_t)(sign | h);
    }
  uint32_t h = ((ax >> 13) - (112u << 10)), rem = ax & 0x1fffu;
  if (rem > 0x1000u || (rem == 0x1000u && (h & 1)))
    h++;
  return (uint16_t)(sign | h);
}

static inline float
h2f (uint16_t h)
{
  uint32_t sign = (uint32_t)(h & 0x8000u) << 16, e = (h >> 10) & 0x1fu, m = h & 0x3ffu, x;
  if (e - 1u < 30u) /* normal */
    {
      x = sign | (((uint32_t)(h & 0x7fffu) << 13) + (112u << 23));
      float f;
      memcpy (&f, &x, 4);
      return f;
    }
  if (e == 0)
    {
      float f = (float)m * (1.0f / 16777216.0f); /* m * 2^-24 */
      return sign ? -f : f;
    }
  if (e == 31)
    x = sign | 0x7f800000u | (m << 13);
  else
    x = sign | ((e + 112) << 23) | (m << 13);
  float f;
  memcpy (&f, &x, 4);
  return f;
}

/* --- the fit object --- */

typedef struct
{
  double sse[FCT_RTI_EVAL_MAX][FCT_RTI_BASES];
  double n[FCT_RTI_EVAL_MAX][FCT_RTI_BASES];
  double ssim[FCT_RTI_EVAL_MAX][FCT_RTI_BASES];
  double ssim_n[FCT_RTI_EVAL_MAX][FCT_RTI_BASES];
} eval_acc_t;

typedef struct
{
  float *B;     /* [3][MAX_T][TILE_X] */
  float *R;     /* [rec][TILE_X]: one tile's records, plane-major, before the store */
  double *wpix; /* per-pixel light weights [K][MAX_T] (per-pixel path) */
  float *I;     /* [3][K][CONV_TILES * TILE_X]: the samples of CONV_TILES tiles converted from
                   a compact strip (fit.h) */
  float *luma;  /* [E][FCT_RTI_BASES + 1][BLOCK_ROWS][W] */
  float rlo[MAX_REC], rhi[MAX_REC]; /* range of the stored values of each record plane */
  eval_acc_t *acc;
  double t_temp_write; /* this thread's seconds in pwrite */
  double cpu_fit;      /* this thread's CPU seconds in the strips' tasks */
  uint64_t blk_ticks;  /* this thread's time in the block hook (fct_rti_ticks units) */
  uint16_t *blk_row;   /* the block hook's row of records (rstride halves), written to the
                          temporary file when the row is complete */
  bool blk_failed;     /* a block's temporary write failed: blk_err, for strip() */
  fct_err_t blk_err;
} scratch_t;

/* Stores the planes of one tile (R: [rec][TILE_X] floats, nx pixels) as
 * halves into dst ([rec][nx]), clamped to +-HALF_CLAMP, and widens lo/hi
 * ([rec]) to the stored values (non-finite ones skipped). */
typedef void (*store_fn) (const float *R, int rec, size_t nx, uint16_t *dst, float *lo, float *hi);
/* B[t][x] (t < Tpad, x < nx; B rows TILE_X apart) = sum_k A[k][t] I_k[x]
 * (times the 0/1 mask u when u0 is not NULL). */
typedef void (*acc_fn) (const struct fct_rti_fit *f, const float *I0, size_t kstride,
                        const uint8_t *u0, size_t ustride, size_t nx, float *B);
/* Quantised bytes of one plane of one tile: src nx halves, out[i * P]
 * = the byte of value i with inv = 255 / scale, bias (fct_rti_quantise's
 * arithmetic, rounding to nearest even, clamped to 0..255, NaN to 0). */
/* The far-light, unmasked solve of one tile: B [3][MAX_T][TILE_X] to the
 * records R [rec][TILE_X] (rti_kernels.c). */
typedef void (*solve_fn) (const struct fct_rti_fit *f, const float *B, float *R);
typedef void (*quant_fn) (const uint16_t *src, size_t nx, float bias, float inv, uint8_t *out,
                          size_t P);

struct fct_rti_fit
{
  fct_rti_fit_opts_t o;
  char out_dir[FCT_PATH_MAX], tmp_dir[FCT_PATH_MAX];
  /* from begin */
  int W, H;
  size_t K;
  fct_vec3_t *dirs;
  bool need_ptm, need_hsh;
  int Th, off_h, Tall;
  float *A;  /* [K][Tall] */
  float *A5; /* [K][Tpad]: A with zero columns up to a multiple of 5 terms (AVX2 kernel) */
  int Tpad;
  bool simd; /* the AVX2 kernels are used */
  const char *kernel; /* "generic", "avx2" or "avx512" (the accumulation's version) */
  acc_fn acc;
  store_fn store;
  quant_fn quant;
  solve_fn solve;
  double Mp[PTM_T * PTM_T], Mh[81], Lp[PTM_T * PTM_T], Lh[81];
  bool Lp_ok, Lh_ok;
  float Pinv[PTM_T * PTM_T], Hinv[81], Hinv2[16]; /* inverses (fast path), Hinv is Th x Th */
  /* outputs */
  int nout;
  fct_rti_basis_t out_basis[MAX_OUT];
  int out_off[MAX_OUT], rec;  /* plane offsets in a temporary record; planes per record */
  fct_rti_t out_hdr[MAX_OUT]; /* scale/bias after end */
  int tfd;
  size_t temp_bytes;
  uint16_t *chunk;   /* [CHUNK_ROWS][rstride] halves, TEMP_ALIGN-aligned */
  uint16_t *chunk2;  /* the end pass's second buffer (the next chunk is read meanwhile) */
  size_t rstride;    /* halves from one row's records to the next, in memory and in
                        the file: W * rec rounded up to TEMP_ALIGN bytes */
  bool direct;       /* the temporary file is written and read with O_DIRECT */
  bool temp_in_memory; /* the temporary file is a memfd (shmem), not a file in tmp_dir */
  bool tmp_given;      /* opts.tmp_dir was set (--rti-tmp): the temporary goes there */
  int rows_done;
  /* eval */
  int E;
  int eval_idx[FCT_RTI_EVAL_MAX];
  double (*Lp_e)[PTM_T * PTM_T], (*Lh_e)[81];
  bool *Lp_e_ok, *Lh_e_ok;
  fct_rti_eval_t eval[FCT_RTI_BASES];
  double eval_light_psnr[FCT_RTI_EVAL_MAX][FCT_RTI_BASES];
  /* threads */
  int threads;
  scratch_t *scr;
  /* report */
  double seconds;
  /* seconds by stage: fitting the strips (wall, pool), writing the
   * temporary file (summed over the threads); in end: reading it back
   * (wall), quantising, the .rti/.ptm writers, the web RTI writers (JPEG
   * encoding; these three summed over the threads), closing (wall) */
  double t_fit, t_temp_write, t_temp_read, t_quant, t_files, t_web, t_close;
  double cpu_fit, cpu_end; /* CPU seconds over all threads: strips' tasks; end pass */
  char files[6][64];
  int nfiles;
  /* the strip being processed (valid during strip()) */
  const fct_strip_t *s;
  int chunk_r0;
  /* the kernel's blocks (fit.h blocks_begin / block; rti_fit.c) */
  bool blocks_off;     /* FCT_RTI_BLOCKS=0: never take them (the strip path, for tests) */
  bool blk_active;     /* the current strip's blocks were taken */
  int blk_strips;      /* strips fitted from the kernel's blocks */
  uint64_t tick0;      /* fct_rti_ticks () and fct_rti_now () at begin, to convert ticks */
  double tick0_s;
  double t_blocks;     /* seconds in the block hook, summed over the threads (after end) */
};

/* A cheap time stamp for the block hook (called twice per 16 pixels): the
 * time-stamp counter on x86-64 (a few ns; converted to seconds against
 * CLOCK_MONOTONIC over the whole fit), nanoseconds of CLOCK_MONOTONIC
 * elsewhere. */
#if defined(__x86_64__) && defined(__GNUC__)
#include <x86intrin.h>
static inline uint64_t
fct_rti_ticks (void)
{
  return __rdtsc ();
}
#else
static inline uint64_t
fct_rti_ticks (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}
#endif

static inline double
fct_rti_now (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* CPU seconds of the calling thread (the stage figures in CPU time do not
 * depend on what else the machine runs, unlike the wall times). */
static inline double
fct_rti_cpu (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_THREAD_CPUTIME_ID, &ts);
  return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* The output pass (rti_out.c): merges the ranges, quantises the temporary
 * file's records and streams them into tile.rti / tile.ptm / the web RTIs
 * in dir (f->o.out_dir first), then writes the viewer pages.  Each file is
 * written under a temporary name and renamed when complete. */
int fct_rti_fit_write (fct_rti_fit_t *f, const char *out_dir, fct_err_t *err);

/* Sets f->acc, f->store, f->quant, f->solve, f->simd and f->kernel (rti_kernels.c);
 * FCT_RTI_KERNEL=generic or avx2 in the environment caps the choice. */
void fct_rti_kernels_pick (fct_rti_fit_t *f);

#endif
