/* normals.c: the per-pixel photometric-stereo kernel (see normals.h for the
 * method and its references; the kernel's body is normals_kernel.h,
 * included here once per instruction set).
 *
 * Cost model: for K lights the robust fit makes, over the K samples of a
 * block of pixels (one vector register wide: 16, 8 or 4), 1 copy pass (which also gathers the extremes and sums the
 * trim and the median brackets need), the trim's selection, 1 least-
 * squares pass, irls_iters x (1 residual pass + the MAD's selection + 1
 * weighted pass), 1 final pass and the median's selection for the three
 * channels together, each pass 2-20 vector instructions per light.  A
 * selection (normals_kernel.h, qselect) is one pass storing 8-bit codes
 * of the values in the bracket and 8 bisection steps counting codes, 4
 * lights per vector (the median: then MEDIAN_STEPS - 8 float steps);
 * before 13 Dec 2026 evening each of the 8 steps counted the floats, 61
 * passes for the defaults.  The block (width x K x 9 floats) stays in L1, the
 * accumulators in registers.  Measured with one thread on a synthetic
 * 64 x 1632 strip (90 lights, AVX-512 version, machine loaded): 5.5-6.5 ns
 * per sample, against 18-25 ns for the chunked kernel it replaced (256
 * pixels per pass, whose 90 light rows, 4 KiB-aliased, fell out of L1 on
 * every pass); about a third of it is the copy out of the strip, which comes
 * from memory.
 *
 * Where the AVX-512 version's time goes after 03a868e (perf annotate, by
 * loop, ps_kernel's strip; 5.2-5.3 ns per sample on one thread, a read
 * floor of 1.4): the copy 26-28 % (about the read floor: the strip's bytes
 * from memory; software prefetch 16-128 pixels ahead, in the copy or spread
 * over the first pass, changed nothing measurable), the weighted IRLS
 * accumulations 15 %, the count loops 28 % (MAD 13, median 10, trim 5; now
 * 2 instructions per sample and step: compare to a mask, masked add), the
 * residual passes 7-9 %, the final pass 5 %, the first fit 4 %, writing
 * `used` back 4-5 %.  So the rest is arithmetic over the passes the method
 * asks for.  What cuts passes also changes results, measured on
 * fit.synth's robust + flat fit (mean / p95 normal error, now 1.240 /
 * 2.972 deg): SCALE_ITERS 3 1.294 / 3.127, 2 1.392 / 3.445 (unit.normals'
 * glossy sphere fails its p95 bound); MAD_STEPS 6 1.277 / 3.051;
 * TRIM_STEPS 6 1.277 / 3.042 — every one a loss, so none was taken; and an
 * exit when b converges (all 16 lanes within 1e-3 of |b|) stops 0.3 % of
 * the IRLS passes on /tmp/mid.  MEDIAN_STEPS 9 would save ~1 % (and halve
 * the median's stated precision).  FMA would save ~8 % of the
 * instructions in v3/v4 but make them differ from the baseline version.
 *
 * 13 Dec 2026, evening (468bbc7 .. e9e8988): the selections on 8-bit
 * codes, their count loop without GCC's copies and, up to 255 lights, in
 * bytes; the gate as b.l > cos_min |b|; the trimmed fit's 0/1 weights as
 * masked adds; the per-pixel results lane-wise, the published specular's
 * sRGB encoding in float.  ps_kernel --against 682790f, v4 VBMI from
 * codes: 4.58 -> 3.91 ns per sample (1.173; in-process A/B 1.175, v3
 * 1.011, baseline 0.990).  The profile's "count loops 28 %"
 * overstated what counting costs: knocking the MAD's selection out
 * entirely saved 0.8 ns per sample, of which 0.7 the bisection steps
 * (latency: 8 steps wait on each other) and 0.2 the codes' pass; the
 * per-pixel section was 8 % (3.5 % the published specular's double pow).
 * The arithmetic passes are multiply-bound (the weighted pass: 13
 * products and 10 sums per light).  FMA in every pass (residuals,
 * weighted and first fits, final pass) measured 1.08-1.10 on v4 and 1.04
 * on v3 in an in-process A/B, but the versions must agree and the
 * baseline has no FMA: fmaf per lane made it 9x slower (19 -> 176 ns per
 * sample here, where glibc's fmaf is the instruction; worse on the CPUs
 * that really run it), so it was not taken.
 *
 * The compact strip (fit.h; pack_codes in normals_kernel.h): the block is
 * built from the codes, the conversion in registers, so the copy reads 3
 * bytes per sample instead of 17.  ps_kernel, 64 x 1632 x 90, one thread,
 * best of 3 (13 Dec 2026): AVX-512 from floats 5.14 ns per sample, from
 * codes 4.39 with VBMI (RATIO_FORM 1.17), 5.18 with gathers (0.996: the
 * reason for the VBMI copy _v4b); AVX2 8.71 / 11.65 and baseline 16.75 /
 * 19.26 (their lanes are converted by a scalar loop: slower, but no CPU
 * this project runs on picks them).  Every version and form gives the same
 * outputs (unit.normals, ps_kernel).
 *
 * Invariants: the kernel never reads outside [x0, x0 + n) of each light row;
 * it writes `used` only for those samples; a pixel whose 3x3 normal matrix is
 * singular keeps its previous estimate (initial fit: the pixel fails).
 */
#include "facture/normals.h"

#include <float.h>
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#include <immintrin.h>
#endif
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "facture/color.h"

#include "codes_vbmi.h"

/* The median's bisection steps: 8 on codes, the rest in floats (>= 8). */
#ifndef MEDIAN_STEPS
#define MEDIAN_STEPS 10
#endif
#if MEDIAN_STEPS < 8
#error "MEDIAN_STEPS: at least the 8 steps of the codes"
#endif
#ifndef SCALE_ITERS
#define SCALE_ITERS 4
#endif

typedef void (*row_fn_t) (const fct_ps_t *ps, const fct_ps_row_t *row, const fct_ps_out_t *out,
                          fct_ps_stats_t *st, float *scratch);
static row_fn_t pick_row_fn (fct_ps_isa_t isa);

struct fct_ps {
  size_t k;
  row_fn_t row_fn; /* the kernel for this CPU's instruction set */
  fct_ps_params_t p;
  float *dir;  /* 3 * k: x, y, z of light j at 3j */
  float *pinv; /* 3 * k: row a of the pseudo-inverse at a * k */
  float *lt;   /* 9 * k: lx, ly, lz, lxx, lxy, lxz, lyy, lyz, lzz of light j at 9j */
  float lin_black; /* spec_black decoded to linear: below it spec_max is 0 */
};

void
fct_ps_params_default (fct_ps_params_t *p)
{
  p->method = FCT_FIT_ROBUST;
  p->irls_iters = 4;
  p->trim_low = 0.25;
  p->trim_high = 0.1;
  p->tukey_c = 3.5;
  p->cos_min = 0.1;
  p->sigma_floor = 0.002;
  p->sigma_rel = 0.01;
  p->spec_black = 0.8;
  p->isa = FCT_PS_ISA_AUTO;
}

int
fct_ps_new (size_t lights, const fct_vec3_t *dirs, const fct_ps_params_t *params,
            fct_ps_t **ps_out, fct_err_t *err)
{
  *ps_out = NULL;
  if (lights < 3)
    return fct_err_set (err, FCT_EINVAL, "photometric stereo needs at least 3 usable lights, got %zu",
                        lights);
  if (lights > 100000)
    return fct_err_set (err, FCT_ERANGE, "%zu lights is beyond the limit of 100000", lights);
  if (params->irls_iters < 0 || params->irls_iters > 50 || !(params->tukey_c > 0)
      || !(params->sigma_floor > 0) || !(params->cos_min >= 0 && params->cos_min < 1)
      || !(params->spec_black >= 0 && params->spec_black < 1))
    return fct_err_set (err, FCT_EINVAL, "photometric stereo: parameter out of range "
                        "(irls_iters 0..50, tukey_c > 0, sigma_floor > 0, cos_min in [0,1), "
                        "spec_black in [0,1))");
  row_fn_t row_fn = pick_row_fn (params->isa);
  if (!row_fn)
    return fct_err_set (err, FCT_EINVAL, "photometric stereo: the requested instruction set "
                        "(isa %d) is not available on this CPU or in this build; use "
                        "FCT_PS_ISA_AUTO", (int) params->isa);
  double m[3][3] = { { 0 } };
  for (size_t j = 0; j < lights; j++)
    {
      fct_vec3_t d = dirs[j];
      double len = fct_vec3_len (d);
      if (!isfinite (len) || fabs (len - 1.0) > 1e-3)
        return fct_err_set (err, FCT_EINVAL, "light %zu: direction (%g, %g, %g) is not a unit vector",
                            j + 1, d.x, d.y, d.z);
      double v[3] = { d.x, d.y, d.z };
      for (int a = 0; a < 3; a++)
        for (int b = 0; b < 3; b++)
          m[a][b] += v[a] * v[b];
    }
  double c[3][3];
  c[0][0] = m[1][1] * m[2][2] - m[1][2] * m[2][1];
  c[0][1] = m[0][2] * m[2][1] - m[0][1] * m[2][2];
  c[0][2] = m[0][1] * m[1][2] - m[0][2] * m[1][1];
  c[1][0] = m[1][2] * m[2][0] - m[1][0] * m[2][2];
  c[1][1] = m[0][0] * m[2][2] - m[0][2] * m[2][0];
  c[1][2] = m[0][2] * m[1][0] - m[0][0] * m[1][2];
  c[2][0] = m[1][0] * m[2][1] - m[1][1] * m[2][0];
  c[2][1] = m[0][1] * m[2][0] - m[0][0] * m[2][1];
  c[2][2] = m[0][0] * m[1][1] - m[0][1] * m[1][0];
  double det = m[0][0] * c[0][0] + m[0][1] * c[1][0] + m[0][2] * c[2][0];
  double tr = (m[0][0] + m[1][1] + m[2][2]) / 3.0;
  /* 1e-6 of the well-spread value: the lights are (nearly) coplanar. */
  if (!(det > 1e-6 * tr * tr * tr))
    return fct_err_set (err, FCT_EINVAL,
                        "the %zu light directions do not span 3-D (they are nearly coplanar); "
                        "normals cannot be fitted — check the LP file",
                        lights);
  fct_ps_t *ps = calloc (1, sizeof *ps);
  if (!ps)
    return fct_err_set (err, FCT_ENOMEM, "photometric stereo tables: out of memory");
  ps->k = lights;
  ps->row_fn = row_fn;
  ps->p = *params;
  ps->lin_black = fct_srgb_to_linear ((float) params->spec_black);
  ps->dir = fct_alloc_array (lights * 3, sizeof (float), "light directions", err);
  ps->pinv = fct_alloc_array (lights * 3, sizeof (float), "pseudo-inverse", err);
  ps->lt = fct_alloc_array (lights * 9, sizeof (float), "light products", err);
  if (!ps->dir || !ps->pinv || !ps->lt)
    {
      fct_ps_destroy (&ps);
      return -1;
    }
  for (size_t j = 0; j < lights; j++)
    {
      double v[3] = { dirs[j].x, dirs[j].y, dirs[j].z };
      for (int a = 0; a < 3; a++)
        {
          ps->dir[3 * j + a] = (float) v[a];
          ps->pinv[a * lights + j]
            = (float) ((c[a][0] * v[0] + c[a][1] * v[1] + c[a][2] * v[2]) / det);
        }
      float *t = ps->lt + 9 * j, lx = ps->dir[3 * j], ly = ps->dir[3 * j + 1], lz = ps->dir[3 * j + 2];
      t[0] = lx, t[1] = ly, t[2] = lz;
      t[3] = lx * lx, t[4] = lx * ly, t[5] = lx * lz;
      t[6] = ly * ly, t[7] = ly * lz, t[8] = lz * lz;
    }
  *ps_out = ps;
  return 0;
}

int
fct_ps_new_isa (size_t lights, const fct_vec3_t *dirs, fct_ps_isa_t isa, fct_ps_t **ps,
                fct_err_t *err)
{
  fct_ps_params_t p;
  fct_ps_params_default (&p);
  p.isa = isa;
  return fct_ps_new (lights, dirs, &p, ps, err);
}

void
fct_ps_destroy (fct_ps_t **ps_p)
{
  if (!ps_p || !*ps_p)
    return;
  free ((*ps_p)->dir);
  free ((*ps_p)->pinv);
  free ((*ps_p)->lt);
  free (*ps_p);
  *ps_p = NULL;
}


/* ---------- the kernel, one block of B pixels at a time ----------
 *
 * The strip's planes are a multiple of 4 KiB apart (64 rows x 4896 pixels x
 * 4 bytes), so the same x of every light maps to the same L1 set: a pass
 * over a 256-pixel chunk of 90 light rows could not stay in L1 and every one
 * of the ~80 passes went to L2 or beyond.  Now a block of B = 16 pixels is
 * first copied (once, from the strip) into the caller's scratch, contiguous:
 * 16 K floats of luminance, 16 K lane masks of `used`, 48 K floats of RGB
 * (and 48 K of per-pixel directions), 16 K residuals — 35 KB for 90 far
 * lights, inside L1 — and every pass then runs over the packed block with
 * its per-pixel accumulators in vector registers (one B-lane vector per
 * pixel quantity, B the lanes of one register: 16 floats in zmm for
 * x86-64-v4, 8 in ymm for v3, 4 in xmm for the baseline; with vectors wider
 * than the registers, GCC 12 split the masked comparisons into scalar code
 * and the AVX2 version ran 5x slower than the old kernel).
 */

/* store3's permutes (AVX-512): output vector j of a, b, c interleaved is
 * permutex2var (permutex2var (a, [j][0], b), [j][1], c) — element e = 16 j
 * + t is lane e / 3 of a, b or c for e % 3 = 0, 1, 2. */
static const int32_t INTERLEAVE3[3][2][16] __attribute__ ((unused)) = {
  { { 0, 16, 0, 1, 17, 0, 2, 18, 0, 3, 19, 0, 4, 20, 0, 5 },
    { 0, 1, 16, 3, 4, 17, 6, 7, 18, 9, 10, 19, 12, 13, 20, 15 } },
  { { 21, 0, 6, 22, 0, 7, 23, 0, 8, 24, 0, 9, 25, 0, 10, 26 },
    { 0, 21, 2, 3, 22, 5, 6, 23, 8, 9, 24, 11, 12, 25, 14, 15 } },
  { { 0, 11, 27, 0, 12, 28, 0, 13, 29, 0, 14, 30, 0, 15, 31, 0 },
    { 26, 1, 2, 27, 4, 5, 28, 7, 8, 29, 10, 11, 30, 13, 14, 31 } },
};

/* Every function taking or returning a vector is inlined into the clones,
 * so no vector crosses a call and the ABI note does not apply. */
#pragma GCC diagnostic ignored "-Wpsabi"

#define ALWAYS_INLINE static inline __attribute__ ((always_inline))

/* Floats of the packed block: lum, used, e (K vectors each), rgb and dir
 * (3 K each), the selections' three code arrays ((K + 3) / 4 groups of 4 B
 * bytes each), plus the alignment slack, for the widest block (B_MAX). */
#define B_MAX 16
#define BLOCK_FLOATS(K) ((size_t) (K) * 9 * B_MAX + 3 * (((size_t) (K) + 3) / 4) * B_MAX + B_MAX)


/* The kernel for each instruction set (see normals_kernel.h for why it is
 * included rather than cloned): x86-64-v4 (AVX-512, 16-pixel blocks), v3
 * (AVX2 + FMA, 8 pixels), baseline (SSE2, 4 pixels).  The
 * ifunc resolver that target_clones needs cannot run under the sanitizer
 * runtimes; this plain dispatch can, so sanitizer builds test the same code. */
#define KNAME(n) n##_base
#define B 4
#include "normals_kernel.h"
#undef B
#undef KNAME
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define HAVE_ISA_LEVELS 1
#pragma GCC push_options
#pragma GCC target("arch=x86-64-v3")
#define KNAME(n) n##_v3
#define B 8
#include "normals_kernel.h"
#undef B
#undef KNAME
#pragma GCC pop_options
#pragma GCC push_options
#pragma GCC target("arch=x86-64-v4")
#define KNAME(n) n##_v4
#define B 16
#include "normals_kernel.h"
#undef B
#undef KNAME
#pragma GCC pop_options
/* v4 with VBMI: the same kernel; only the compact strip's table lookups
 * differ (byte permutes for gathers, codes_vbmi.h), not the results. */
#pragma GCC push_options
#pragma GCC target("arch=x86-64-v4,avx512vbmi")
#define KNAME(n) n##_v4b
#define B 16
#include "normals_kernel.h"
#undef B
#undef KNAME
#pragma GCC pop_options
#endif

/* The kernel for isa, NULL when this CPU (or this build) lacks it. */
static row_fn_t
pick_row_fn (fct_ps_isa_t isa)
{
#ifdef HAVE_ISA_LEVELS
  bool v4 = __builtin_cpu_supports ("x86-64-v4"), v3 = __builtin_cpu_supports ("x86-64-v3");
  bool vbmi = v4 && __builtin_cpu_supports ("avx512vbmi");
  if (isa == FCT_PS_ISA_V4_GATHER)
    return v4 ? fit_row_v4 : NULL;
  if (isa == FCT_PS_ISA_V4 || (isa == FCT_PS_ISA_AUTO && v4))
    return v4 ? (vbmi ? fit_row_v4b : fit_row_v4) : NULL;
  if (isa == FCT_PS_ISA_V3 || (isa == FCT_PS_ISA_AUTO && v3))
    return v3 ? fit_row_v3 : NULL;
#else
  if (isa == FCT_PS_ISA_V4 || isa == FCT_PS_ISA_V3 || isa == FCT_PS_ISA_V4_GATHER)
    return NULL;
#endif
  return fit_row_base;
}

size_t
fct_ps_lanes (const fct_ps_t *ps)
{
#ifdef HAVE_ISA_LEVELS
  if (ps->row_fn == fit_row_v4 || ps->row_fn == fit_row_v4b)
    return 16;
  if (ps->row_fn == fit_row_v3)
    return 8;
#endif
  return 4;
}

size_t
fct_ps_scratch_floats (const fct_ps_t *ps)
{
  return BLOCK_FLOATS (ps->k);
}

void
fct_ps_fit_row (const fct_ps_t *ps, const fct_ps_row_t *row, const fct_ps_out_t *out,
                fct_ps_stats_t *stats, float *scratch)
{
  ps->row_fn (ps, row, out, stats, scratch);
}

void
fct_ps_stats_add (fct_ps_stats_t *a, const fct_ps_stats_t *b)
{
  a->pixels += b->pixels;
  a->samples += b->samples;
  a->shadow += b->shadow;
  a->highlight += b->highlight;
  a->saturated += b->saturated;
  a->failed += b->failed;
  a->sum_rms += b->sum_rms;
  for (size_t i = 0; i <= FCT_PS_HIST_BINS; i++)
    a->hist[i] += b->hist[i];
}

double
fct_ps_stats_quantile (const fct_ps_stats_t *s, double q)
{
  uint64_t total = 0;
  for (size_t i = 0; i <= FCT_PS_HIST_BINS; i++)
    total += s->hist[i];
  if (total == 0)
    return 0.0;
  double want = q * (double) total;
  uint64_t run = 0;
  for (size_t i = 0; i <= FCT_PS_HIST_BINS; i++)
    {
      run += s->hist[i];
      if ((double) run >= want && run > 0)
        return (i + 0.5) * FCT_PS_HIST_STEP;
    }
  return (FCT_PS_HIST_BINS + 0.5) * FCT_PS_HIST_STEP;
}
