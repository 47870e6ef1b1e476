/* rti_fit.c: PTM / HSH fitting as a strip sink and the leave-one-out
 * relighting test (see rti_fit.h); the quantise-and-write pass that ends a
 * fit is in rti_out.c, the shared object in rti_fit_internal.h.
 *
 * The least-squares problem per pixel and channel is min |A c - I|^2 with
 * A the K x T light weights; its normal equations M c = B (M = A'A,
 * B = A'I) are solved by Cholesky with a tiny ridge (1e-6 of the mean
 * diagonal, far below any real signal, so that a degenerate light set
 * cannot divide by zero).  Three cases, fastest first:
 *   far lights, no mask:  M is the same for every pixel: factor it once;
 *     B = sum_k a_k I_k is an axpy over rows of pixels (vectorised, tiles
 *     of 256 pixels so that B stays in cache): ~3KT flops per pixel.
 *   far lights, mask:     B as above with the 0/1 mask multiplied in;
 *     M = M_full - sum over the excluded lights of a_k a_k', factored per
 *     pixel (T^3/6 flops).
 *   per-pixel lights:     weights per pixel and light; M and B accumulated
 *     per pixel (the slow path, as the fit itself is then).
 * A pixel left with fewer than 2T kept samples is fitted with all its
 * samples: a fit through too few points would explode and, through the
 * per-plane ranges, cost every other pixel its precision.
 * The PTM family (6 terms) and the HSH family (9 terms, or 4 when only
 * order 2 is needed) share one pass over the samples.  HSH2 comes from the
 * HSH3 system for free: the leading 4x4 block of the Cholesky factor of M
 * is the factor of M's leading 4x4 block, and B's first 4 rows are HSH2's.
 *
 * Half floats in the temporary file: 11 significant bits, so a value v is
 * stored within |v| 2^-12.  For PTM planes the quantisation range holds 0
 * and v, so |v| <= range and the error is <= range/4096, 1/16 of a code
 * (range/255); for HSH planes it is <= max(|lo|,|hi|) / 4096, which is
 * below 1/16 code whenever the range is at least its offset from zero and
 * otherwise below 2.5e-4 of the value (under one 8-bit display step).
 * Values beyond the half range (65504) would become infinite: coefficients
 * are clamped to +-65000 first (they are in [0, 1] intensity units; a real
 * fit is below 100).
 *
 * Costs (HSH3 + PTM-LRGB, 90 lights, far lights, no mask): about 4 000
 * multiply-adds per pixel, 65 G for a full 4896 x 3263 tile; the temporary
 * file is 36 x 2 bytes per pixel, written and read once.
 */
#define _GNU_SOURCE /* O_DIRECT, memfd_create */
#include <errno.h>
#include <fcntl.h>
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>

#include "facture/alloc.h"
#include "facture/color.h"
#include "facture/fs.h"
#include "facture/hsh.h"
#include "facture/ptm.h"
#include "facture/rti_fit.h"
#include "facture/webrti.h"
#include "rti_fit_internal.h"

/* --- small dense linear algebra (row-major, leading dimension ld) --- */

/* Cholesky M + ridge I = L L' of the leading n x n block; false if M is not
 * positive definite.  The diagonal of L is stored inverted (1 / l_ii), so
 * that neither the factorisation's later rows nor the solves divide. */
static bool
chol (const double *M, int n, int ld, double *L)
{
  double tr = 0;
  for (int i = 0; i < n; i++)
    tr += M[i * ld + i];
  double ridge = 1e-6 * (tr > 0 ? tr / n : 1) + 1e-30;
  for (int i = 0; i < n; i++)
    for (int j = 0; j <= i; j++)
      {
        double s = M[i * ld + j] + (i == j ? ridge : 0);
        for (int k = 0; k < j; k++)
          s -= L[i * ld + k] * L[j * ld + k];
        if (i == j)
          {
            if (!(s > 0))
              return false;
            L[i * ld + i] = 1 / sqrt (s);
          }
        else
          L[i * ld + j] = s * L[j * ld + j];
      }
  return true;
}

/* Solves (L L') x = b with the factor of chol (inverted diagonal). */
static void
chol_solve (const double *L, int n, int ld, const double *b, double *x)
{
  double y[MAX_T];
  for (int i = 0; i < n; i++)
    {
      double s = b[i];
      for (int k = 0; k < i; k++)
        s -= L[i * ld + k] * y[k];
      y[i] = s * L[i * ld + i];
    }
  for (int i = n - 1; i >= 0; i--)
    {
      double s = y[i];
      for (int k = i + 1; k < n; k++)
        s -= L[k * ld + i] * x[k];
      x[i] = s * L[i * ld + i];
    }
}

void
fct_rti_fit_opts_default (fct_rti_fit_opts_t *o)
{
  memset (o, 0, sizeof *o);
  o->hsh = true;
  o->hsh_order = 3;
  o->ptm_lrgb = true;
  o->web = true;
}

int
fct_rti_fit_new (const fct_rti_fit_opts_t *opts, fct_rti_fit_t **fit_p, fct_err_t *err)
{
  *fit_p = NULL;
  if (opts->hsh && opts->hsh_order != 2 && opts->hsh_order != 3)
    return fct_err_set (err, FCT_EINVAL,
                        "--hsh %d: the HSH order must be 2 or 3 (order 4 is "
                        "not written: RTIViewer mis-evaluates it)",
                        opts->hsh_order);
  if (opts->eval_lights < 0 || opts->eval_lights > FCT_RTI_EVAL_MAX)
    return fct_err_set (err, FCT_EINVAL, "--eval-lights %d: expected 1..%d", opts->eval_lights,
                        FCT_RTI_EVAL_MAX);
  if (opts->web_quality < 0 || opts->web_quality > 100)
    return fct_err_set (err, FCT_EINVAL, "web JPEG quality %d: expected 1..100", opts->web_quality);
  fct_rti_fit_t *f = calloc (1, sizeof *f);
  if (!f)
    return fct_err_set (err, FCT_ENOMEM, "out of memory for the RTI fit");
  f->o = *opts;
  f->tfd = -1;
  if (opts->out_dir)
    snprintf (f->out_dir, sizeof f->out_dir, "%s", opts->out_dir);
  f->tmp_given = opts->tmp_dir != NULL;
  const char *t = opts->tmp_dir ? opts->tmp_dir : getenv ("TMPDIR");
  snprintf (f->tmp_dir, sizeof f->tmp_dir, "%s", t && *t ? t : "/tmp");
  f->o.out_dir = f->out_dir[0] ? f->out_dir : NULL;
  f->o.tmp_dir = f->tmp_dir;
  if (opts->hsh)
    f->out_basis[f->nout++] = opts->hsh_order == 2 ? FCT_RTI_HSH2 : FCT_RTI_HSH3;
  if (opts->ptm_lrgb)
    f->out_basis[f->nout++] = FCT_RTI_PTM_LRGB;
  if (opts->ptm_rgb)
    f->out_basis[f->nout++] = FCT_RTI_PTM_RGB;
  for (int i = 0; i < f->nout; i++)
    {
      f->out_off[i] = f->rec;
      f->rec += fct_rti_planes (f->out_basis[i]);
    }
  for (int b = 0; b < FCT_RTI_BASES; b++)
    f->eval[b].basis = (fct_rti_basis_t)b, f->eval[b].psnr_db = NAN, f->eval[b].ssim = NAN,
    f->eval[b].psnr_min_db = NAN;
  *fit_p = f;
  return 0;
}

static void
free_run (fct_rti_fit_t *f)
{
  free (f->dirs), f->dirs = NULL;
  free (f->A), f->A = NULL;
  free (f->A5), f->A5 = NULL;
  free (f->chunk), f->chunk = NULL;
  free (f->chunk2), f->chunk2 = NULL;
  free (f->Lp_e), f->Lp_e = NULL;
  free (f->Lh_e), f->Lh_e = NULL;
  free (f->Lp_e_ok), f->Lp_e_ok = NULL;
  free (f->Lh_e_ok), f->Lh_e_ok = NULL;
  if (f->scr)
    for (int t = 0; t < f->threads; t++)
      {
        free (f->scr[t].B);
        free (f->scr[t].R);
        free (f->scr[t].wpix);
        free (f->scr[t].I);
        free (f->scr[t].luma);
        free (f->scr[t].acc);
        free (f->scr[t].blk_row);
      }
  free (f->scr), f->scr = NULL;
  f->threads = 0;
  if (f->tfd >= 0)
    close (f->tfd);
  f->tfd = -1;
}

void
fct_rti_fit_destroy (fct_rti_fit_t **fit_p)
{
  if (!fit_p || !*fit_p)
    return;
  free_run (*fit_p);
  free (*fit_p);
  *fit_p = NULL;
}

/* Weights of both families for light l into w[Tall]. */
static void
weights_all (const fct_rti_fit_t *f, fct_vec3_t l, double *w)
{
  if (f->need_ptm)
    fct_rti_weights (FCT_RTI_PTM_RGB, l, w);
  if (f->need_hsh)
    fct_rti_weights (f->Th == 9 ? FCT_RTI_HSH3 : FCT_RTI_HSH2, l, w + f->off_h);
}

/* Held-out lights spread over the dome: the most zenithal first, then
 * each time the light farthest (in angle) from those already chosen. */
static void
choose_eval (fct_rti_fit_t *f)
{
  size_t K = f->K;
  int E = f->o.eval_lights;
  if ((size_t)E > K / 4)
    E = (int)(K / 4); /* never remove more than a quarter of the lights in total */
  f->E = 0;
  if (E <= 0)
    return;
  size_t first = 0;
  for (size_t k = 1; k < K; k++)
    if (f->dirs[k].z > f->dirs[first].z)
      first = k;
  f->eval_idx[f->E++] = (int)first;
  while (f->E < E)
    {
      double best = -1;
      size_t bk = 0;
      for (size_t k = 0; k < K; k++)
        {
          double dmin = DBL_MAX;
          for (int e = 0; e < f->E; e++)
            {
              double a = fct_vec3_angle_deg (f->dirs[k], f->dirs[f->eval_idx[e]]);
              if (a < dmin)
                dmin = a;
            }
          if (dmin > best)
            best = dmin, bk = k;
        }
      if (best <= 0)
        break;
      f->eval_idx[f->E++] = (int)bk;
    }
}

/* MemAvailable of /proc/meminfo in bytes; 0 when unknown. */
static size_t
mem_available (void)
{
  FILE *fp = fopen ("/proc/meminfo", "r");
  if (!fp)
    return 0;
  char line[256];
  unsigned long long kb = 0;
  while (fgets (line, sizeof line, fp))
    if (sscanf (line, "MemAvailable: %llu kB", &kb) == 1)
      break;
  fclose (fp);
  return kb > SIZE_MAX / 1024 ? SIZE_MAX : (size_t)kb * 1024;
}

/* The temporary records' file (bytes: its final size): an unlinked file
 * in tmp_dir, or, with FCT_RTI_TEMP=memory and when it takes at most a
 * quarter of the available memory (and no --rti-tmp), an anonymous memfd
 * (shmem pages, never written to a disk, but not evictable either).  Not
 * the default: written in 256 KiB pieces (write_rows), a file costs less
 * CPU than a memfd (rti_speed --io 600: 0.10 vs 0.13 CPU-s to write,
 * 0.06 vs 0.10 to read back and punch), and the dear case that made the
 * memfd look good, 1.3-2.2 s of CPU per 1.15 GB, was the file written in
 * multi-megabyte writes (2 MB page-cache folios), docs/rti.md. */
static int
open_temp (fct_rti_fit_t *f, size_t bytes, fct_err_t *err)
{
  const char *tm = getenv ("FCT_RTI_TEMP");
  bool want_file = f->tmp_given || !tm || strcmp (tm, "memory") != 0;
  f->temp_in_memory = false, f->direct = false;
  if (!want_file)
    {
      size_t avail = mem_available ();
      if (avail > 0 && bytes <= avail / 4)
        {
          f->tfd = memfd_create ("facture-rti", MFD_CLOEXEC);
          f->temp_in_memory = f->tfd >= 0; /* else (no memfd here): the file */
        }
    }
  if (f->tfd < 0)
    {
      char tmpl[FCT_PATH_MAX + 32];
      snprintf (tmpl, sizeof tmpl, "%s/facture-rti-XXXXXX", f->tmp_dir);
      f->tfd = mkstemp (tmpl);
      if (f->tfd < 0)
        return fct_err_errno (err, errno,
                              "%s: cannot create the RTI fit's temporary file "
                              "(set TMPDIR to a disk with room)",
                              tmpl);
      unlink (tmpl); /* anonymous: gone with the process, even after a crash */
      /* FCT_RTI_TEMP=direct: O_DIRECT where the file system takes it (the
       * records go to the disk and back without page cache, whose fresh
       * pages are expensive on VMs).  Not the default: on a shared
       * disk the synchronous writes waited 1.5 s per 129 MB (/tmp/mid)
       * for no CPU saved (0.56 vs 0.52 CPU-s); docs/rti.md */
      int fl = fcntl (f->tfd, F_GETFL);
      f->direct = tm && !strcmp (tm, "direct") && fl >= 0
                  && fcntl (f->tfd, F_SETFL, fl | O_DIRECT) == 0;
    }
  return 0;
}

static int
sink_begin (void *ctx, int width, int height, size_t lights, const fct_vec3_t *far_dirs,
            fct_err_t *err)
{
  fct_rti_fit_t *f = ctx;
  double t0 = fct_rti_now ();
  free_run (f);
  f->rows_done = 0;
  const char *be = getenv ("FCT_RTI_BLOCKS");
  f->blocks_off = be && (!strcmp (be, "0") || !strcmp (be, "off"));
  f->blk_active = false, f->blk_strips = 0, f->t_blocks = 0;
  f->tick0 = fct_rti_ticks (), f->tick0_s = fct_rti_now ();
  if (width < 1 || height < 1 || (size_t)width * (size_t)height > FCT_RTI_MAX_PIXELS)
    return fct_err_set (err, FCT_ERANGE, "RTI fit: tile of %dx%d pixels is outside the limits",
                        width, height);
  f->W = width, f->H = height, f->K = lights;
  bool want_eval = f->o.eval_lights > 0;
  f->need_ptm = f->o.ptm_lrgb || f->o.ptm_rgb || want_eval;
  f->need_hsh = f->o.hsh || want_eval;
  f->Th = (f->o.hsh && f->o.hsh_order == 3) || want_eval ? 9 : 4;
  f->off_h = f->need_ptm ? PTM_T : 0;
  f->Tall = f->off_h + (f->need_hsh ? f->Th : 0);
  int Tmax = f->need_hsh ? f->Th : PTM_T;
  if (lights < (size_t)Tmax + 1 || lights > 100000)
    return fct_err_set (err, FCT_EINVAL, "RTI fit: %zu lights; fitting %d terms needs at least %d",
                        lights, Tmax, Tmax + 1);
  if (f->nout == 0 && !want_eval)
    return fct_err_set (err, FCT_EINVAL, "RTI fit: nothing to do (no HSH, no PTM, no --eval)");
  f->dirs = fct_alloc_array (lights, sizeof *f->dirs, "light directions", err);
  f->A = fct_alloc_array (lights, MAX_T * sizeof (float), "RTI light weights", err);
  f->Tpad = (f->Tall + 4) / 5 * 5; /* <= MAX_T */
  f->A5 = fct_calloc_array (lights, (size_t)f->Tpad * sizeof (float), "RTI light weights", err);
  if (!f->dirs || !f->A || !f->A5)
    return -1;
  fct_rti_kernels_pick (f);
  memset (f->Mp, 0, sizeof f->Mp);
  memset (f->Mh, 0, sizeof f->Mh);
  for (size_t k = 0; k < lights; k++)
    {
      fct_vec3_t l = fct_vec3_normalize (far_dirs[k]);
      if (!(fct_vec3_len (l) > 0))
        return fct_err_set (err, FCT_EINVAL, "RTI fit: light %zu has no direction", k + 1);
      f->dirs[k] = l;
      double w[MAX_T];
      weights_all (f, l, w);
      for (int t = 0; t < f->Tall; t++)
        {
          f->A[k * (size_t)f->Tall + (size_t)t] = (float)w[t];
          f->A5[k * (size_t)f->Tpad + (size_t)t] = (float)w[t];
        }
      if (f->need_ptm)
        for (int i = 0; i < PTM_T; i++)
          for (int j = 0; j < PTM_T; j++)
            f->Mp[i * PTM_T + j] += w[i] * w[j];
      if (f->need_hsh)
        for (int i = 0; i < f->Th; i++)
          for (int j = 0; j < f->Th; j++)
            f->Mh[i * 9 + j] += w[f->off_h + i] * w[f->off_h + j];
    }
  f->Lp_ok = f->need_ptm && chol (f->Mp, PTM_T, PTM_T, f->Lp);
  f->Lh_ok = f->need_hsh && chol (f->Mh, f->Th, 9, f->Lh);
  if ((f->need_ptm && !f->Lp_ok) || (f->need_hsh && !f->Lh_ok))
    return fct_err_set (err, FCT_EINVAL,
                        "RTI fit: the %zu light directions do not determine the "
                        "%s coefficients (too few distinct lights?); check the LP file",
                        lights, f->need_hsh && !f->Lh_ok ? "HSH" : "PTM");
  /* explicit inverses for the far-light fast path: a matrix-vector product
   * per pixel, vectorised over the pixels of a tile */
  for (int j = 0; j < 9; j++)
    {
      double e[9] = { 0 }, x[9];
      e[j] = 1;
      if (f->need_ptm && j < PTM_T)
        {
          chol_solve (f->Lp, PTM_T, PTM_T, e, x);
          for (int i = 0; i < PTM_T; i++)
            f->Pinv[i * PTM_T + j] = (float)x[i];
        }
      if (f->need_hsh && j < f->Th)
        {
          chol_solve (f->Lh, f->Th, 9, e, x);
          for (int i = 0; i < f->Th; i++)
            f->Hinv[i * f->Th + j] = (float)x[i];
        }
      if (f->need_hsh && j < 4)
        {
          chol_solve (f->Lh, 4, 9, e, x);
          for (int i = 0; i < 4; i++)
            f->Hinv2[i * 4 + j] = (float)x[i];
        }
    }
  choose_eval (f);
  if (f->E > 0)
    {
      f->Lp_e = calloc ((size_t)f->E, sizeof *f->Lp_e);
      f->Lh_e = calloc ((size_t)f->E, sizeof *f->Lh_e);
      f->Lp_e_ok = calloc ((size_t)f->E, 1);
      f->Lh_e_ok = calloc ((size_t)f->E, 1);
      if (!f->Lp_e || !f->Lh_e || !f->Lp_e_ok || !f->Lh_e_ok)
        return fct_err_set (err, FCT_ENOMEM, "RTI fit: out of memory");
      for (int e = 0; e < f->E; e++)
        {
          const float *a = f->A + (size_t)f->eval_idx[e] * (size_t)f->Tall;
          double M[81];
          for (int i = 0; i < PTM_T; i++)
            for (int j = 0; j < PTM_T; j++)
              M[i * PTM_T + j] = f->Mp[i * PTM_T + j] - (double)a[i] * a[j];
          f->Lp_e_ok[e] = chol (M, PTM_T, PTM_T, f->Lp_e[e]);
          for (int i = 0; i < 9; i++)
            for (int j = 0; j < 9; j++)
              M[i * 9 + j] = f->Mh[i * 9 + j] - (double)a[f->off_h + i] * a[f->off_h + j];
          f->Lh_e_ok[e] = chol (M, 9, 9, f->Lh_e[e]);
        }
    }
  if (f->nout > 0)
    {
      size_t row = (size_t)width * (size_t)f->rec * sizeof (uint16_t);
      row = (row + TEMP_ALIGN - 1) / TEMP_ALIGN * TEMP_ALIGN;
      if (open_temp (f, (size_t)height * row, err) < 0)
        return -1;
      f->rstride = row / sizeof (uint16_t);
      f->chunk = aligned_alloc (TEMP_ALIGN, (size_t)CHUNK_ROWS * row);
      f->chunk2 = aligned_alloc (TEMP_ALIGN, (size_t)CHUNK_ROWS * row);
      if (!f->chunk || !f->chunk2)
        return fct_err_set (err, FCT_ENOMEM, "RTI fit: out of memory for the chunk buffers (%zu MB)",
                            2 * (size_t)CHUNK_ROWS * row >> 20);
    }
  f->temp_bytes = 0;
  f->seconds += fct_rti_now () - t0;
  return 0;
}

static int
ensure_scratch (fct_rti_fit_t *f, int threads, fct_err_t *err)
{
  if (f->scr && f->threads >= threads)
    return 0;
  if (f->scr)
    {
      for (int t = 0; t < f->threads; t++)
        free (f->scr[t].B), free (f->scr[t].R), free (f->scr[t].wpix), free (f->scr[t].luma),
            free (f->scr[t].acc), free (f->scr[t].I), free (f->scr[t].blk_row);
      free (f->scr);
      f->scr = NULL;
    }
  f->scr = calloc ((size_t)threads, sizeof *f->scr);
  if (!f->scr)
    return fct_err_set (err, FCT_ENOMEM, "RTI fit: out of memory");
  f->threads = threads;
  for (int t = 0; t < threads; t++)
    {
      scratch_t *s = &f->scr[t];
      /* zero-filled: the tile solve (f->solve) reads every lane, also those a narrow tile
       * leaves unwritten */
      s->B = fct_calloc_array (3 * MAX_T * TILE_X, sizeof (float), "RTI tile", err);
      s->R = fct_calloc_array (MAX_REC * TILE_X, sizeof (float), "RTI tile records", err);
      s->wpix = fct_alloc_array (f->K, MAX_T * sizeof (double), "RTI pixel weights", err);
      s->I = fct_alloc_array (f->K * 3, CONV_TILES * TILE_X * sizeof (float), "RTI tile samples",
                              err);
      if (!s->B || !s->R || !s->wpix || !s->I)
        return -1;
      if (f->nout > 0 && f->rstride > 0
          && !(s->blk_row = aligned_alloc (64, (f->rstride * sizeof (uint16_t) + 63) / 64 * 64)))
        return fct_err_set (err, FCT_ENOMEM, "RTI fit: out of memory for a row of records");
      for (int p = 0; p < MAX_REC; p++)
        s->rlo[p] = INFINITY, s->rhi[p] = -INFINITY;
      if (f->E > 0)
        {
          s->luma = fct_alloc_array ((size_t)f->E * (FCT_RTI_BASES + 1) * BLOCK_ROWS,
                                     (size_t)f->W * sizeof (float), "SSIM buffers", err);
          s->acc = calloc (1, sizeof *s->acc);
          if (!s->luma || !s->acc)
            return fct_err_set (err, FCT_ENOMEM, "RTI fit: out of memory for the evaluation");
        }
    }
  return 0;
}

static float
luma_srgb (const double rgb[3], double out[3])
{
  for (int c = 0; c < 3; c++)
    {
      double v = rgb[c] < 0 ? 0 : (rgb[c] > 1 ? 1 : rgb[c]);
      out[c] = fct_linear_to_srgb ((float)v);
    }
  return (float)(0.299 * out[0] + 0.587 * out[1] + 0.114 * out[2]);
}

/* Solves the families for one pixel and relights / records.  Bp = B of the
 * PTM family per channel [3][6]; Bh [3][9]; Lp/Lh the factors to use. */
static void
pixel_outputs (const fct_rti_fit_t *f, const double *Bp, const double *Bh, const double *Lp,
               bool lp_ok, const double *Lh, bool lh_ok, float *rec)
{
  double cp[3][PTM_T] = { { 0 } }, ch[3][9] = { { 0 } }, ch2[3][4] = { { 0 } };
  double a[PTM_T] = { 0 }, rho[3] = { 0 };
  if (f->need_ptm && lp_ok)
    {
      double by[PTM_T];
      for (int c = 0; c < 3; c++)
        chol_solve (Lp, PTM_T, PTM_T, Bp + c * PTM_T, cp[c]);
      for (int i = 0; i < PTM_T; i++)
        by[i] = (Bp[i] + Bp[PTM_T + i] + Bp[2 * PTM_T + i]) / 3;
      chol_solve (Lp, PTM_T, PTM_T, by, a);
      double den = 0;
      for (int i = 0; i < PTM_T; i++)
        den += a[i] * by[i];
      double m = 0;
      for (int c = 0; c < 3; c++)
        {
          double num = 0;
          for (int i = 0; i < PTM_T; i++)
            num += a[i] * Bp[c * PTM_T + i];
          rho[c] = den > 1e-30 && num > 0 ? num / den : 0;
          if (rho[c] > m)
            m = rho[c];
        }
      if (m > 0)
        {
          for (int c = 0; c < 3; c++)
            rho[c] /= m;
          for (int i = 0; i < PTM_T; i++)
            a[i] *= m;
        }
      else
        for (int i = 0; i < PTM_T; i++)
          a[i] = 0;
    }
  if (f->need_hsh && lh_ok)
    for (int c = 0; c < 3; c++)
      {
        chol_solve (Lh, f->Th, 9, Bh + c * 9, ch[c]);
        chol_solve (Lh, 4, 9, Bh + c * 9, ch2[c]);
      }
  for (int o = 0; o < f->nout; o++)
    {
      float *r = rec + f->out_off[o];
      switch (f->out_basis[o])
        {
        case FCT_RTI_HSH3:
          for (int c = 0; c < 3; c++)
            for (int t = 0; t < 9; t++)
              r[c * 9 + t] = (float)ch[c][t];
          break;
        case FCT_RTI_HSH2:
          for (int c = 0; c < 3; c++)
            for (int t = 0; t < 4; t++)
              r[c * 4 + t] = (float)ch2[c][t];
          break;
        case FCT_RTI_PTM_LRGB:
          for (int i = 0; i < PTM_T; i++)
            r[i] = (float)a[i];
          for (int c = 0; c < 3; c++)
            r[6 + c] = (float)rho[c];
          break;
        case FCT_RTI_PTM_RGB:
          for (int c = 0; c < 3; c++)
            for (int i = 0; i < PTM_T; i++)
              r[c * 6 + i] = (float)cp[c][i];
          break;
        }
    }
}

/* Relit predictions of the four bases at held-out light e for one pixel.
 * B*: this pixel's normal-equation right sides (already without light e),
 * L*: factors without light e. */
static void
eval_predict (const fct_rti_fit_t *f, fct_vec3_t l, const double *Bp, const double *Bh,
              const double *Lp, bool lp_ok, const double *Lh, bool lh_ok,
              double pred[FCT_RTI_BASES][3])
{
  double cp[3][PTM_T] = { { 0 } }, ch[3][9] = { { 0 } }, ch2[3][4] = { { 0 } }, a[PTM_T] = { 0 },
         rho[3] = { 0 };
  if (lp_ok)
    {
      double by[PTM_T], den = 0, m = 0;
      for (int c = 0; c < 3; c++)
        chol_solve (Lp, PTM_T, PTM_T, Bp + c * PTM_T, cp[c]);
      for (int i = 0; i < PTM_T; i++)
        by[i] = (Bp[i] + Bp[PTM_T + i] + Bp[2 * PTM_T + i]) / 3;
      chol_solve (Lp, PTM_T, PTM_T, by, a);
      for (int i = 0; i < PTM_T; i++)
        den += a[i] * by[i];
      for (int c = 0; c < 3; c++)
        {
          double num = 0;
          for (int i = 0; i < PTM_T; i++)
            num += a[i] * Bp[c * PTM_T + i];
          rho[c] = den > 1e-30 && num > 0 ? num / den : 0;
          if (rho[c] > m)
            m = rho[c];
        }
      (void)m; /* the LRGB rescaling does not change the relit value */
    }
  if (lh_ok)
    for (int c = 0; c < 3; c++)
      {
        chol_solve (Lh, 9, 9, Bh + c * 9, ch[c]);
        chol_solve (Lh, 4, 9, Bh + c * 9, ch2[c]);
      }
  double wp[PTM_T], wh[9], wh2[4];
  fct_rti_weights (FCT_RTI_PTM_RGB, l, wp);
  fct_rti_weights (FCT_RTI_HSH3, fct_rti_render_light (FCT_RTI_HSH3, l), wh);
  fct_rti_weights (FCT_RTI_HSH2, fct_rti_render_light (FCT_RTI_HSH2, l), wh2);
  double L = 0;
  for (int i = 0; i < PTM_T; i++)
    L += a[i] * wp[i];
  for (int c = 0; c < 3; c++)
    {
      double vr = 0, v3 = 0, v2 = 0;
      for (int i = 0; i < PTM_T; i++)
        vr += cp[c][i] * wp[i];
      for (int t = 0; t < 9; t++)
        v3 += ch[c][t] * wh[t];
      for (int t = 0; t < 4; t++)
        v2 += ch2[c][t] * wh2[t];
      pred[FCT_RTI_PTM_LRGB][c] = rho[c] * L;
      pred[FCT_RTI_PTM_RGB][c] = vr;
      pred[FCT_RTI_HSH2][c] = v2;
      pred[FCT_RTI_HSH3][c] = v3;
    }
}

/* Rows [r0, r1) of the current strip (one block). */
static int
do_block (fct_rti_fit_t *f, int r0, int r1, int thread, fct_err_t *err)
{
  const fct_strip_t *s = f->s;
  scratch_t *sc = &f->scr[thread];
  const size_t W = (size_t)s->width, R = (size_t)s->rows, K = f->K;
  const int Tall = f->Tall, Th = f->Th, oh = f->off_h;
  const bool mask = f->o.use_mask && s->used;
  const bool perpix = s->dirs != NULL;
  float recbuf[MAX_OUT * 27 + 16];
  for (int r = r0; r < r1; r++)
    {
      size_t crow = (size_t)(s->y0 + r - f->chunk_r0); /* row within the chunk */
      for (size_t x0 = 0; x0 < W; x0 += TILE_X)
        {
          size_t nx = W - x0 < TILE_X ? W - x0 : TILE_X;
          float *B = sc->B;
          /* The tile's samples: sample (k, c) of pixel x0 + xi at I[c * cs + k * ks + xi],
           * in the strip itself (planar floats) or, from a compact strip,
           * converted into the thread's tile block (fct_strip_rgb: the same floats) */
          const float *I;
          size_t ks, cs;
          if (s->codes)
            {
              /* converted CONV_TILES tiles at a time: each light's codes are
               * then read in runs of 768 bytes, not 192 */
              float *blk = sc->I;
              const size_t cw = CONV_TILES * TILE_X;
              if (x0 % cw == 0)
                {
                  size_t nc = W - x0 < cw ? W - x0 : cw;
                  for (size_t k = 0; k < K; k++)
                    fct_strip_rgb (s, k, r, x0, nc, blk + k * cw, blk + (K + k) * cw,
                                   blk + (2 * K + k) * cw);
                }
              I = blk + x0 % cw, ks = cw, cs = K * cw;
            }
          else
            I = s->rgb + (size_t)r * W + x0, ks = 3 * R * W, cs = R * W;
          if (!perpix)
            for (int c = 0; c < 3; c++)
              f->acc (f, I + (size_t)c * cs, ks, mask ? s->used + (size_t)r * W + x0 : NULL,
                      R * W, nx, B + (size_t)c * MAX_T * TILE_X);
          const bool fast = !perpix && !mask;
          if (fast && f->nout)
            f->solve (f, B, sc->R);
          /* per pixel: the masked and per-pixel fits, and the leave-one-out
           * (nothing when fast without it) */
          size_t npix = fast && f->E == 0 ? 0 : nx;
          for (size_t xi = 0; xi < npix; xi++)
            {
              size_t x = x0 + xi;
              double Bp[3 * PTM_T] = { 0 }, Bh[3 * 9] = { 0 };
              double Mp[PTM_T * PTM_T], Mh[81], Lp[PTM_T * PTM_T], Lh[81];
              const double *lp = f->Lp, *lh = f->Lh;
              bool lp_ok = f->Lp_ok, lh_ok = f->Lh_ok;
              bool pix_mask = mask;
              if (!perpix)
                {
                  for (int c = 0; c < 3; c++)
                    {
                      for (int t = 0; t < PTM_T && f->need_ptm; t++)
                        Bp[c * PTM_T + t] = B[((size_t)c * MAX_T + (size_t)t) * TILE_X + xi];
                      for (int t = 0; t < Th && f->need_hsh; t++)
                        Bh[c * 9 + t] = B[((size_t)c * MAX_T + (size_t)(oh + t)) * TILE_X + xi];
                    }
                  if (mask)
                    {
                      size_t nexc = 0;
                      for (size_t k = 0; k < K; k++)
                        nexc += !s->used[(k * R + (size_t)r) * W + x];
                      int Tmax = f->need_hsh ? Th : PTM_T;
                      if (nexc == 0)
                        pix_mask = false;
                      else if (K - nexc < (size_t)(2 * Tmax))
                        {
                          /* too few kept samples: fit all of them (B without mask) */
                          pix_mask = false;
                          memset (Bp, 0, sizeof Bp), memset (Bh, 0, sizeof Bh);
                          for (size_t k = 0; k < K; k++)
                            {
                              const float *ak = f->A + k * (size_t)Tall;
                              for (int c = 0; c < 3; c++)
                                {
                                  double Ik = I[(size_t)c * cs + k * ks + xi];
                                  for (int t = 0; t < PTM_T && f->need_ptm; t++)
                                    Bp[c * PTM_T + t] += ak[t] * Ik;
                                  for (int t = 0; t < Th && f->need_hsh; t++)
                                    Bh[c * 9 + t] += ak[oh + t] * Ik;
                                }
                            }
                        }
                      else
                        {
                          memcpy (Mp, f->Mp, sizeof Mp);
                          memcpy (Mh, f->Mh, sizeof Mh);
                          for (size_t k = 0; k < K; k++)
                            {
                              if (s->used[(k * R + (size_t)r) * W + x])
                                continue;
                              const float *ak = f->A + k * (size_t)Tall;
                              for (int i = 0; i < PTM_T && f->need_ptm; i++)
                                for (int j = 0; j < PTM_T; j++)
                                  Mp[i * PTM_T + j] -= (double)ak[i] * ak[j];
                              for (int i = 0; i < Th && f->need_hsh; i++)
                                for (int j = 0; j < Th; j++)
                                  Mh[i * 9 + j] -= (double)ak[oh + i] * ak[oh + j];
                            }
                        }
                    }
                }
              else
                {
                  /* per-pixel light directions: weights and normal equations per pixel */
                  memset (Mp, 0, sizeof Mp), memset (Mh, 0, sizeof Mh);
                  size_t kept = 0;
                  for (int pass = 0; pass < 2; pass++)
                    {
                      for (size_t k = 0; k < K; k++)
                        {
                          double *w = sc->wpix + k * MAX_T;
                          if (pass == 0)
                            {
                              fct_vec3_t l
                                  = fct_vec3 (s->dirs[((k * 3 + 0) * R + (size_t)r) * W + x],
                                              s->dirs[((k * 3 + 1) * R + (size_t)r) * W + x],
                                              s->dirs[((k * 3 + 2) * R + (size_t)r) * W + x]);
                              weights_all (f, fct_vec3_normalize (l), w);
                            }
                          if (pix_mask && !s->used[(k * R + (size_t)r) * W + x])
                            continue;
                          kept++;
                          for (int c = 0; c < 3; c++)
                            {
                              double Ik = I[(size_t)c * cs + k * ks + xi];
                              for (int t = 0; t < PTM_T && f->need_ptm; t++)
                                Bp[c * PTM_T + t] += w[t] * Ik;
                              for (int t = 0; t < Th && f->need_hsh; t++)
                                Bh[c * 9 + t] += w[oh + t] * Ik;
                            }
                          for (int i = 0; i < PTM_T && f->need_ptm; i++)
                            for (int j = 0; j < PTM_T; j++)
                              Mp[i * PTM_T + j] += w[i] * w[j];
                          for (int i = 0; i < Th && f->need_hsh; i++)
                            for (int j = 0; j < Th; j++)
                              Mh[i * 9 + j] += w[oh + i] * w[oh + j];
                        }
                      int Tmax = f->need_hsh ? Th : PTM_T;
                      if (!pix_mask || kept >= (size_t)(2 * Tmax))
                        break;
                      pix_mask = false, kept = 0; /* too few kept: again with all samples */
                      memset (Mp, 0, sizeof Mp), memset (Mh, 0, sizeof Mh);
                      memset (Bp, 0, sizeof Bp), memset (Bh, 0, sizeof Bh);
                    }
                }
              if (perpix || pix_mask)
                {
                  lp_ok = f->need_ptm && chol (Mp, PTM_T, PTM_T, Lp);
                  lh_ok = f->need_hsh && chol (Mh, Th, 9, Lh);
                  lp = Lp, lh = Lh;
                }
              if (f->nout && !fast)
                {
                  pixel_outputs (f, Bp, Bh, lp, lp_ok, lh, lh_ok, recbuf);
                  for (int p = 0; p < f->rec; p++)
                    sc->R[(size_t)p * TILE_X + xi] = recbuf[p];
                }
              /* leave-one-out */
              for (int e = 0; e < f->E; e++)
                {
                  size_t i = (size_t)f->eval_idx[e];
                  /* did sample i enter this pixel's normal equations? */
                  bool used_i = !pix_mask || s->used[(i * R + (size_t)r) * W + x];
                  double ai[MAX_T];
                  fct_vec3_t li;
                  if (perpix)
                    {
                      for (int t = 0; t < Tall; t++)
                        ai[t] = sc->wpix[i * MAX_T + (size_t)t];
                      li = fct_vec3_normalize (
                          fct_vec3 (s->dirs[((i * 3 + 0) * R + (size_t)r) * W + x],
                                    s->dirs[((i * 3 + 1) * R + (size_t)r) * W + x],
                                    s->dirs[((i * 3 + 2) * R + (size_t)r) * W + x]));
                    }
                  else
                    {
                      for (int t = 0; t < Tall; t++)
                        ai[t] = f->A[i * (size_t)Tall + (size_t)t];
                      li = f->dirs[i];
                    }
                  double Ii[3], Bpe[3 * PTM_T], Bhe[27];
                  for (int c = 0; c < 3; c++)
                    Ii[c] = I[(size_t)c * cs + i * ks + xi];
                  memcpy (Bpe, Bp, sizeof Bpe), memcpy (Bhe, Bh, sizeof Bhe);
                  const double *lpe = f->Lp_e[e], *lhe = f->Lh_e[e];
                  bool lpe_ok = f->Lp_e_ok[e], lhe_ok = f->Lh_e_ok[e];
                  double Lpe[PTM_T * PTM_T], Lhe[81];
                  if (used_i)
                    for (int c = 0; c < 3; c++)
                      {
                        for (int t = 0; t < PTM_T; t++)
                          Bpe[c * PTM_T + t] -= ai[t] * Ii[c];
                        for (int t = 0; t < 9; t++)
                          Bhe[c * 9 + t] -= ai[oh + t] * Ii[c];
                      }
                  if (perpix || pix_mask)
                    {
                      double Mpe[PTM_T * PTM_T], Mhe[81];
                      memcpy (Mpe, Mp, sizeof Mpe), memcpy (Mhe, Mh, sizeof Mhe);
                      if (used_i)
                        {
                          for (int a = 0; a < PTM_T; a++)
                            for (int b = 0; b < PTM_T; b++)
                              Mpe[a * PTM_T + b] -= ai[a] * ai[b];
                          for (int a = 0; a < 9; a++)
                            for (int b = 0; b < 9; b++)
                              Mhe[a * 9 + b] -= ai[oh + a] * ai[oh + b];
                        }
                      lpe_ok = chol (Mpe, PTM_T, PTM_T, Lpe);
                      lhe_ok = chol (Mhe, 9, 9, Lhe);
                      lpe = Lpe, lhe = Lhe;
                    }
                  double pred[FCT_RTI_BASES][3], enc[3], encp[3];
                  eval_predict (f, li, Bpe, Bhe, lpe, lpe_ok, lhe, lhe_ok, pred);
                  float yI = luma_srgb (Ii, encp);
                  size_t lr = (size_t)(r - r0);
                  sc->luma[(((size_t)e * (FCT_RTI_BASES + 1) + FCT_RTI_BASES) * BLOCK_ROWS + lr) * W
                           + x]
                      = yI;
                  for (int b = 0; b < FCT_RTI_BASES; b++)
                    {
                      float yP = luma_srgb (pred[b], enc);
                      sc->luma[(((size_t)e * (FCT_RTI_BASES + 1) + (size_t)b) * BLOCK_ROWS + lr) * W
                               + x]
                          = yP;
                      for (int c = 0; c < 3; c++)
                        sc->acc->sse[e][b] += (enc[c] - encp[c]) * (enc[c] - encp[c]);
                      sc->acc->n[e][b] += 3;
                    }
                }
            }
          if (f->nout)
            f->store (sc->R, f->rec, nx, f->chunk + crow * f->rstride + x0 * (size_t)f->rec,
                      sc->rlo, sc->rhi);
        }
    }
  /* SSIM on the block's 8 rows: windows of 8x8, stride 4 along x */
  if (f->E > 0 && r1 - r0 == BLOCK_ROWS)
    {
      const double C1 = 0.01 * 0.01, C2 = 0.03 * 0.03;
      for (int e = 0; e < f->E; e++)
        {
          const float *yi
              = sc->luma + ((size_t)e * (FCT_RTI_BASES + 1) + FCT_RTI_BASES) * BLOCK_ROWS * W;
          for (int b = 0; b < FCT_RTI_BASES; b++)
            {
              const float *yp
                  = sc->luma + ((size_t)e * (FCT_RTI_BASES + 1) + (size_t)b) * BLOCK_ROWS * W;
              for (size_t x0 = 0; x0 + 8 <= W; x0 += 4)
                {
                  double sp = 0, si = 0, spp = 0, sii = 0, spi = 0;
                  for (int rr = 0; rr < BLOCK_ROWS; rr++)
                    for (size_t x = x0; x < x0 + 8; x++)
                      {
                        double p = yp[(size_t)rr * W + x], q = yi[(size_t)rr * W + x];
                        sp += p, si += q, spp += p * p, sii += q * q, spi += p * q;
                      }
                  double n = 64, mp = sp / n, mi = si / n;
                  double vp = spp / n - mp * mp, vi = sii / n - mi * mi, cv = spi / n - mp * mi;
                  double ss = ((2 * mp * mi + C1) * (2 * cv + C2))
                              / ((mp * mp + mi * mi + C1) * (vp + vi + C2));
                  sc->acc->ssim[e][b] += ss;
                  sc->acc->ssim_n[e][b] += 1;
                }
            }
        }
    }
  (void)err;
  return 0;
}

/* Writes rows [y, y + n) of the tile from the chunk buffer to the
 * temporary file; called by each block's task, so that the copies into the
 * page cache run on every thread, beside the other threads' fitting. */
static int
write_rows_from (fct_rti_fit_t *f, int y, int n, const uint16_t *src, int thread, fct_err_t *err)
{
  double t0 = fct_rti_now ();
  size_t row = f->rstride * sizeof (uint16_t); /* a multiple of TEMP_ALIGN */
  const char *p = (const char *)src;
  size_t bytes = (size_t)n * row, done = 0;
  off_t off = (off_t)((size_t)y * row);
  while (done < bytes)
    {
      /* pieces of at most 256 KiB: small page-cache folios (see
       * fct_rtiio_out_write) when the temporary is a file */
      size_t k = bytes - done < ((size_t)256 << 10) ? bytes - done : ((size_t)256 << 10);
      ssize_t w = pwrite (f->tfd, p + done, k, off + (off_t)done);
      if (w < 0 && errno == EINTR)
        continue;
      if (w <= 0)
        return fct_err_errno (err, w < 0 ? errno : ENOSPC,
                              "%s: writing the RTI fit's temporary file "
                              "failed (disk full? set TMPDIR)",
                              f->tmp_dir);
      done += (size_t)w;
    }
  f->scr[thread].t_temp_write += fct_rti_now () - t0;
  return 0;
}

static int
write_rows (fct_rti_fit_t *f, int y, int n, int thread, fct_err_t *err)
{
  return write_rows_from (f, y, n, f->chunk + (size_t)(y - f->chunk_r0) * f->rstride, thread,
                          err);
}

static int
block_fn (void *ctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  fct_rti_fit_t *f = ctx;
  const fct_strip_t *s = f->s;
  int base = f->chunk_r0 - s->y0; /* chunk's first row within the strip */
  int limit = s->rows;
  double c0 = fct_rti_cpu ();
  if (base + CHUNK_ROWS < limit)
    limit = base + CHUNK_ROWS;
  for (size_t b = begin; b < end; b++)
    {
      int r0 = base + (int)b * BLOCK_ROWS, r1 = r0 + BLOCK_ROWS;
      if (r1 > limit)
        r1 = limit;
      if (do_block (f, r0, r1, thread, err) < 0)
        return -1;
      if (f->nout && write_rows (f, s->y0 + r0, r1 - r0, thread, err) < 0)
        return -1;
    }
  f->scr[thread].cpu_fit += fct_rti_cpu () - c0;
  return 0;
}

static int
check_strip (const fct_rti_fit_t *f, const fct_strip_t *s, fct_err_t *err)
{
  if (s->width != f->W || s->height != f->H || s->lights != f->K || s->y0 != f->rows_done
      || s->rows < 1 || s->y0 + s->rows > f->H)
    return fct_err_set (err, FCT_EINTERNAL,
                        "RTI fit: strip rows %d..%d of %dx%d out of order "
                        "(expected row %d of %dx%d)",
                        s->y0, s->y0 + s->rows, s->width, s->height, f->rows_done, f->W, f->H);
  return 0;
}

/* --- the kernel's blocks (fit.h: blocks_begin, block) ---
 *
 * In the common case (far lights, no mask, no leave-one-out, the kernel's
 * 16-pixel blocks) the accumulation reads the normal fit's packed block
 * right after the kernel built it, while it is in L1: the codes are then
 * converted once for both fits, and the strip is not read a second time
 * (it was: 17 GB of samples per full tile from memory, or the codes again
 * plus their conversion).  The block's floats are the planar form's, the
 * accumulations are per lane (a 16-pixel group goes through the same
 * multiply-adds as inside a 64-pixel tile), so the records, and the
 * files, are those of the strip path (FCT_RTI_BLOCKS=0 keeps that path:
 * the tests compare the two).  A thread's blocks of a row arrive in
 * order; each fills 16 lanes of the thread's tile of right-hand sides,
 * and the fourth (or the row's last) solves and stores the tile into the
 * thread's row of records (352 KB at full width: it stays in L2, where the
 * strip's 23 MB chunk, fresh memory, did not); the row's last also writes
 * the row to the temporary file, while its records are in cache. */
static int
sink_blocks_begin (void *ctx, const fct_strip_t *s, int threads, size_t lanes, fct_err_t *err)
{
  fct_rti_fit_t *f = ctx;
  f->blk_active = false;
  if (f->blocks_off || lanes != 16 || f->nout == 0 || f->E > 0 || f->o.use_mask || s->dirs
      || s->rows > CHUNK_ROWS || threads < 1)
    return 0;
  if (check_strip (f, s, err) < 0 || ensure_scratch (f, threads, err) < 0)
    return -1;
  for (int t = 0; t < f->threads; t++)
    f->scr[t].blk_failed = false;
  f->chunk_r0 = s->y0;
  f->blk_active = true;
  return 1;
}

static void
sink_block (void *ctx, int thread, int r, size_t x0, size_t nb, size_t lanes, const float *rgb)
{
  fct_rti_fit_t *f = ctx;
  scratch_t *sc = &f->scr[thread];
  uint64_t t0 = fct_rti_ticks ();
  const size_t K = f->K, W = (size_t)f->W, xo = x0 % TILE_X;
  for (int c = 0; c < 3; c++)
    f->acc (f, rgb + (size_t)c * K * lanes, lanes, NULL, 0, nb,
            sc->B + (size_t)c * MAX_T * TILE_X + xo);
  if (xo + nb == TILE_X || x0 + nb == W)
    {
      size_t tx = x0 - xo, nx = xo + nb;
      f->solve (f, sc->B, sc->R);
      f->store (sc->R, f->rec, nx, sc->blk_row + tx * (size_t)f->rec, sc->rlo, sc->rhi);
      if (x0 + nb == W && !sc->blk_failed
          && write_rows_from (f, f->chunk_r0 + r, 1, sc->blk_row, thread, &sc->blk_err) < 0)
        sc->blk_failed = true;
    }
  sc->blk_ticks += fct_rti_ticks () - t0;
}

static int
sink_strip (void *ctx, const fct_strip_t *s, fct_pool_t *pool, fct_err_t *err)
{
  fct_rti_fit_t *f = ctx;
  double t0 = fct_rti_now ();
  if (check_strip (f, s, err) < 0)
    return -1;
  if (f->blk_active)
    {
      /* fitted and written from the kernel's blocks (sink_block) */
      f->blk_active = false;
      if (s->y0 != f->chunk_r0)
        return fct_err_set (err, FCT_EINTERNAL, "RTI fit: strip at row %d, blocks of row %d",
                            s->y0, f->chunk_r0);
      for (int t = 0; t < f->threads; t++)
        if (f->scr[t].blk_failed)
          {
            *err = f->scr[t].blk_err;
            return -1;
          }
      f->temp_bytes += (size_t)s->rows * f->rstride * sizeof (uint16_t);
      f->rows_done += s->rows;
      f->blk_strips++;
      f->seconds += fct_rti_now () - t0;
      return 0;
    }
  int threads = pool ? fct_pool_threads (pool) : 1;
  if (ensure_scratch (f, threads, err) < 0)
    return -1;
  f->s = s;
  for (int cr = 0; cr < s->rows; cr += CHUNK_ROWS)
    {
      int n = s->rows - cr < CHUNK_ROWS ? s->rows - cr : CHUNK_ROWS;
      f->chunk_r0 = s->y0 + cr;
      size_t nblocks = (size_t)((n + BLOCK_ROWS - 1) / BLOCK_ROWS);
      double ta = fct_rti_now ();
      int rc = pool ? fct_pool_for (pool, nblocks, 1, block_fn, f, err)
                    : block_fn (f, 0, nblocks, 0, err);
      f->t_fit += fct_rti_now () - ta; /* the temporary file's writes included */
      if (rc < 0)
        return -1;
      if (f->nout)
        f->temp_bytes += (size_t)n * f->rstride * sizeof (uint16_t);
    }
  f->rows_done += s->rows;
  f->s = NULL;
  f->seconds += fct_rti_now () - t0;
  return 0;
}

static void
finish_eval (fct_rti_fit_t *f)
{
  for (int b = 0; b < FCT_RTI_BASES; b++)
    {
      double sse = 0, n = 0, ss = 0, ssn = 0, worst = DBL_MAX;
      for (int e = 0; e < f->E; e++)
        {
          double se = 0, ne = 0;
          for (int t = 0; t < f->threads; t++)
            {
              const eval_acc_t *a = f->scr[t].acc;
              se += a->sse[e][b], ne += a->n[e][b], ss += a->ssim[e][b], ssn += a->ssim_n[e][b];
            }
          double mse = ne > 0 ? se / ne : NAN;
          double p = mse > 0 ? 10 * log10 (1 / mse) : (mse == 0 ? 99.0 : NAN);
          f->eval_light_psnr[e][b] = p;
          if (p < worst)
            worst = p;
          sse += se, n += ne;
        }
      double mse = n > 0 ? sse / n : NAN;
      f->eval[b].psnr_db = mse > 0 ? 10 * log10 (1 / mse) : (mse == 0 ? 99.0 : NAN);
      f->eval[b].ssim = ssn > 0 ? ss / ssn : NAN;
      f->eval[b].psnr_min_db = f->E > 0 ? worst : NAN;
    }
}

static int
sink_end (void *ctx, const char *out_dir, fct_err_t *err)
{
  fct_rti_fit_t *f = ctx;
  double t0 = fct_rti_now ();
  if (f->rows_done != f->H)
    return fct_err_set (err, FCT_EINTERNAL, "RTI fit: only %d of %d rows arrived", f->rows_done,
                        f->H);
  if (f->E > 0 && f->scr)
    finish_eval (f);
  f->t_temp_write = f->cpu_fit = 0;
  uint64_t ticks = 0;
  for (int t = 0; f->scr && t < f->threads; t++)
    f->t_temp_write += f->scr[t].t_temp_write, f->cpu_fit += f->scr[t].cpu_fit,
        ticks += f->scr[t].blk_ticks;
  /* the block hook's time: its ticks at the rate they ran since begin */
  double el = fct_rti_now () - f->tick0_s;
  uint64_t tk = fct_rti_ticks () - f->tick0;
  f->t_blocks = tk > 0 && el > 0 ? (double)ticks * (el / (double)tk) : 0;
  f->cpu_fit += f->t_blocks; /* running threads: their time is CPU time */
  f->seconds += f->t_blocks;
  int rc = f->nout > 0 ? fct_rti_fit_write (f, out_dir, err) : 0;
  if (f->tfd >= 0)
    close (f->tfd);
  f->tfd = -1;
  f->seconds += fct_rti_now () - t0;
  return rc;
}

static void
sink_report (void *ctx, fct_jw_t *w)
{
  fct_rti_fit_report (ctx, w);
}

fct_strip_sink_t
fct_rti_fit_sink (fct_rti_fit_t *fit)
{
  fct_strip_sink_t s = { fit,         sink_begin,        sink_strip, sink_end,
                         sink_report, sink_blocks_begin, sink_block };
  return s;
}

size_t
fct_rti_fit_eval (const fct_rti_fit_t *fit, const fct_rti_eval_t **per_basis)
{
  if (per_basis)
    *per_basis = fit->eval;
  return (size_t)fit->E;
}

double
fct_rti_fit_seconds (const fct_rti_fit_t *fit)
{
  return fit->seconds;
}
