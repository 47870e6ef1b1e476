/* test_flatfield.c: the smoothed white-image model, built in memory.
 *
 * Two lights; light 0's white image is a smooth fall-off field times
 * (1 + uniform noise of +-4 %) with a dark 3x3 speck of dust; light 1 is a
 * different field without noise.  The model must follow the smooth field,
 * ignore the noise and the speck, keep the exact means, and its inverse row
 * must be mean / F.
 *
 * JPEG flats read at reduced resolution (flatfield.h, "Reduced reads"):
 * three synthetic 2501 x 1601 flats (neither side a multiple of 8; cells of
 * 16 px, so the automatic reduction is 1/4) with strong vignetting, a
 * saturated hot spot and a dim light; the models from 1/4 and 1/8 reads
 * must agree with the full-resolution model, per pixel, in the per-light
 * multiplier 1 / F that the fit applies.  The cache: a second load is a
 * hit, and a version-1 file (full-resolution reads) with the same key is
 * not taken for a model built from reduced reads.
 *
 * With FCT_FLAT_COMPARE=<folder of JPEG flats> (for instance
 * /tmp/full/flat) it also builds that set both ways and prints the same
 * figures (a measurement for docs/fit.md; under the bench lock, it decodes
 * every flat at full size); FCT_FLAT_DEBUG=1 prints the worst pixel of
 * each light and channel.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "check.h"
#include "facture/color.h"
#include "facture/flatfield.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/pool.h"

#define W 320
#define H 200

static double
field (int k, double x, double y)
{
  if (k == 0)
    return 0.5 * (1 + 0.3 * x / W) * (1 - 0.2 * pow ((y - H / 2.0) / H, 2));
  double dx = (x - 0.3 * W) / W, dy = (y - 0.6 * H) / H;
  return 0.8 / (1 + 0.8 * (dx * dx + dy * dy));
}

static uint32_t rng = 12345;
static double
noise (void)
{
  rng = rng * 1664525u + 1013904223u;
  return ((rng >> 8) / 16777216.0) * 2 - 1;
}

/* Relative difference of the per-light multiplier 1 / F (mean / F over the
 * mean) of model a against model b, every pixel, light and channel: max
 * and mean; and the worst relative difference of the means. */
static void
compare_models (const fct_flat_t *a, const fct_flat_t *b, double *max, double *mean,
                double *mean_max)
{
  int w = fct_flat_width (b), h = fct_flat_height (b);
  float *ra = malloc ((size_t) w * sizeof *ra), *rb = malloc ((size_t) w * sizeof *rb);
  REQUIRE (ra && rb);
  double m = 0, s = 0, mm = 0;
  size_t n = 0;
  for (size_t k = 0; k < fct_flat_lights (b); k++)
    for (int c = 0; c < 3; c++)
      {
        double ma = fct_flat_mean (a, k, c), mb = fct_flat_mean (b, k, c);
        double km = 0;
        int kx = 0, ky = 0;
        mm = fmax (mm, fabs (ma / mb - 1));
        for (int y = 0; y < h; y++)
          {
            fct_flat_inv_row (a, k, c, y, ra);
            fct_flat_inv_row (b, k, c, y, rb);
            for (int x = 0; x < w; x++)
              {
                double e = fabs ((ra[x] / ma) / (rb[x] / mb) - 1);
                if (e > km)
                  km = e, kx = x, ky = y;
                m = fmax (m, e);
                s += e;
                n++;
              }
          }
        if (getenv ("FCT_FLAT_DEBUG"))
          fprintf (stderr, "  light %zu channel %d (mean %.4f): max %.5f at (%d, %d)\n", k, c, mb,
                   km, kx, ky);
      }
  free (ra);
  free (rb);
  *max = m;
  *mean = s / (double) n;
  *mean_max = mm;
}

#define JW 2501
#define JH 1601
#define JK 3

/* Linear white image of light k at (x, y), before clipping to 1. */
static double
jfield (int k, double x, double y)
{
  double dx = (x - 0.42 * JW) / JW, dy = (y - 0.55 * JH) / JW;
  double r2 = dx * dx + dy * dy;
  if (k == 0) /* cos^4-like vignetting times a near LED: 0.85 down to ~0.2 */
    return 0.85 / pow (1 + 2.5 * r2, 2);
  if (k == 1) /* a hot spot that saturates (> 1) over a disc of ~150 px */
    return 0.35 + 0.9 * exp (-r2 / 0.02);
  return 0.04 / (1 + 1.5 * r2); /* dim: codes ~40-55, where rounding weighs most */
}

static void
test_jpeg_flats (const char *root)
{
  fct_err_t err;
  fct_err_clear (&err);
  char *names[JK];
  char path[1024];
  fct_image_t img;
  REQUIRE (fct_image_alloc (&img, JW, JH, 3, &err) == 0);
  for (int k = 0; k < JK; k++)
    {
      names[k] = malloc (32);
      REQUIRE (names[k]);
      snprintf (names[k], 32, "white_%02d.jpg", k + 1);
      for (int y = 0; y < JH; y++)
        for (int x = 0; x < JW; x++)
          for (int c = 0; c < 3; c++)
            {
              double v = jfield (k, x, y) * (1 - 0.08 * c) * (1 + 0.02 * noise ());
              img.data[((size_t) y * JW + x) * 3 + c] = fct_linear_to_srgb ((float) fmin (v, 1.0));
            }
      snprintf (path, sizeof path, "%s/%s", root, names[k]);
      fct_image_write_opts_t o = { FCT_PIX_U8, 92, NULL };
      REQUIRE (fct_image_write (path, &img, &o, &err) == 0);
    }
  fct_image_free (&img);
  CHECK (fct_flat_jpeg_reduction (JW, JH) == 4);
  CHECK (fct_flat_jpeg_reduction (4896, 3263) == 4); /* f = 31: 7.75 px a cell */
  CHECK (fct_flat_jpeg_reduction (1632, 1088) == 2); /* f = 11: 5.5 px */
  CHECK (fct_flat_jpeg_reduction (480, 320) == 1);   /* f = 3 */
  fct_pool_t *pool = NULL;
  REQUIRE (fct_pool_new (2, &pool, &err) == 0);
  fct_flat_t *full = NULL, *red = NULL, *red8 = NULL;
  int used = 0;
  REQUIRE (fct_flat_build (root, names, JK, JW, JH, FCT_INPUT_AUTO, 1, pool, &full, &used, &err)
           == 0);
  CHECK (used == 1);
  REQUIRE (fct_flat_build (root, names, JK, JW, JH, FCT_INPUT_AUTO, 0, pool, &red, &used, &err)
           == 0);
  CHECK (used == 4);
  REQUIRE (fct_flat_build (root, names, JK, JW, JH, FCT_INPUT_AUTO, 8, pool, &red8, &used, &err)
           == 0);
  CHECK (used == 8);
  double mx, mean, mm, mx8, mean8, mm8;
  compare_models (red, full, &mx, &mean, &mm);
  compare_models (red8, full, &mx8, &mean8, &mm8);
  fprintf (stderr,
           "synthetic JPEG flats %dx%d: multiplier 1/F, 1/4 reads vs full: max %.5f mean %.6f "
           "(means %.6f); 1/8: max %.5f mean %.6f (means %.6f)\n",
           JW, JH, mx, mean, mm, mx8, mean8, mm8);
  /* Tolerances.  Sources of difference: the rounding of each reduced
   * pixel to a code (up to 0.5 code, 2.5 % of a code-50 value in linear
   * light; the DCT has already averaged the noise away, so neighbouring
   * reduced pixels round the same way and the error does not average out
   * over a cell), the JPEG padding at the right and bottom edges (the last
   * reduced row here stands for 1 real row; test_image measures up to 7
   * codes in the edge MCUs), the reduced IDCT's departure from a block
   * mean (<= 2.5 codes inside), and the order of averaging (codes averaged
   * per block, then linearised: Jensen's bias of the sRGB curve over the
   * +-2 % noise, ~1e-4).  Measured: 1/4 reads max 0.70 % (the bottom row of
   * the dim light), mean 0.043 %, means 0.027 %; 1/8 reads max 2.3 % (same
   * place), mean 0.098 %, means 0.073 %; the bright lights stay under
   * 0.3 % (1/4) and 0.5 % (1/8).  Limits: 1/4 mean 0.1 %, max 1 %; 1/8
   * mean 0.2 %, max 3 %; means 0.1 %.  For scale: the model itself is
   * within 1.3 % of the true field (above) and fit.synth's albedo error is
   * 7 %. */
  CHECK_MSG (mean < 1e-3 && mx < 1e-2, "1/4: max %.5f mean %.6f", mx, mean);
  CHECK_MSG (mean8 < 2e-3 && mx8 < 3e-2, "1/8: max %.5f mean %.6f", mx8, mean8);
  CHECK_MSG (mm < 1e-3 && mm8 < 1e-3, "means: %.6f %.6f", mm, mm8);
  fct_flat_destroy (&red8);

  /* Cache: a miss, a hit with the same grids, then a version-1 file. */
  char cache[1100];
  snprintf (cache, sizeof cache, "%s/cache/flat.bin", root);
  fct_flat_t *c1 = NULL, *c2 = NULL, *c3 = NULL;
  bool hit = true;
  REQUIRE (fct_flat_load_or_build (root, names, JK, JW, JH, FCT_INPUT_AUTO, cache, pool, NULL,
                                   &c1, &hit, &err)
           == 0);
  CHECK (!hit);
  REQUIRE (fct_flat_load_or_build (root, names, JK, JW, JH, FCT_INPUT_AUTO, cache, pool, NULL,
                                   &c2, &hit, &err)
           == 0);
  CHECK (hit);
  compare_models (c2, red, &mx, &mean, &mm);
  CHECK_MSG (mx == 0 && mm == 0, "cached model differs: %g %g", mx, mm); /* the same floats */
  FILE *fp = fopen (cache, "r+b");
  REQUIRE (fp);
  REQUIRE (fwrite ("FCTFLAT1", 1, 8, fp) == 8);
  fclose (fp);
  REQUIRE (fct_flat_load_or_build (root, names, JK, JW, JH, FCT_INPUT_AUTO, cache, pool, NULL,
                                   &c3, &hit, &err)
           == 0);
  CHECK_MSG (!hit, "a version-1 cache file was taken");
  char magic[8] = { 0 };
  fp = fopen (cache, "rb");
  REQUIRE (fp);
  REQUIRE (fread (magic, 1, 8, fp) == 8);
  fclose (fp);
  CHECK (memcmp (magic, "FCTFLAT2", 8) == 0); /* rewritten */

  /* The model file the capture agent ships: the same floats back, the
   * reduction kept, and every damaged file refused naming it. */
  char model[1100];
  snprintf (model, sizeof model, "%s/cache/model.bin", root);
  REQUIRE (fct_flat_save (red, model, &err) == 0);
  fct_flat_t *m1 = NULL;
  REQUIRE (fct_flat_load (model, &m1, &err) == 0);
  compare_models (m1, red, &mx, &mean, &mm);
  CHECK_MSG (mx == 0 && mm == 0, "model file differs: %g %g", mx, mm); /* the same floats */
  CHECK (fct_flat_width (m1) == JW && fct_flat_height (m1) == JH && fct_flat_lights (m1) == JK);
  /* Saved again it is the same bytes (the reduction read back, not reset). */
  char model2[1100];
  snprintf (model2, sizeof model2, "%s/cache/model2.bin", root);
  REQUIRE (fct_flat_save (m1, model2, &err) == 0);
  char *b1 = NULL, *b2 = NULL;
  size_t l1 = 0, l2 = 0;
  REQUIRE (fct_read_file (model, 1 << 26, &b1, &l1, &err) == 0);
  REQUIRE (fct_read_file (model2, 1 << 26, &b2, &l2, &err) == 0);
  CHECK (l1 == l2 && memcmp (b1, b2, l1) == 0);
  fct_flat_destroy (&m1);
  /* Damage: truncated, one byte too many, a grid of another tile size, a
   * NaN cell, a black light, another magic. */
  struct
  {
    const char *what;
    size_t at, at2; /* bytes to change (0: none) */
    uint8_t v, v2;  /* their new values */
    long len;       /* new length (-1: keep) */
    const char *msg;
  } cases[] = {
    { "truncated", 0, 0, 0, 0, (long) l1 - 5, "truncated" },
    { "too long", 0, 0, 0, 0, (long) l1 + 1, "too long" },
    { "grid", 24, 0, 0x7f, 0, -1, "grid" },                    /* f (i32 at 24) */
    { "nan", l1 - 1, l1 - 2, 0x7f, 0xff, -1, "non-finite" },  /* the last cell: NaN */
    { "magic", 7, 0, '9', 0, -1, "not a flat-field model" },
    { "lights", 41, 0, 0xff, 0, -1, "out of range" },          /* u64 lights at 40: > 65000 */
  };
  for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++)
    {
      char bad_path[1100];
      snprintf (bad_path, sizeof bad_path, "%s/cache/bad-%s.bin", root, cases[i].what);
      char *b = malloc (l1 + 1);
      REQUIRE (b);
      memcpy (b, b1, l1);
      b[l1] = 0;
      if (cases[i].at)
        b[cases[i].at] = (char) cases[i].v;
      if (cases[i].at2)
        b[cases[i].at2] = (char) cases[i].v2;
      size_t len = cases[i].len >= 0 ? (size_t) cases[i].len : l1;
      FILE *bf = fopen (bad_path, "wb");
      REQUIRE (bf && fwrite (b, 1, len, bf) == len);
      fclose (bf);
      free (b);
      fct_flat_t *mb = NULL;
      fct_err_clear (&err);
      CHECK_MSG (fct_flat_load (bad_path, &mb, &err) == -1 && mb == NULL, "%s taken",
                 cases[i].what);
      CHECK_MSG (err.code == FCT_EFORMAT && strstr (err.msg, bad_path)
                     && strstr (err.msg, cases[i].msg),
                 "%s: %s", cases[i].what, err.msg);
    }
  /* A black light: every mean of light 1 zero (means start at byte 48). */
  {
    char bad_path[1100];
    snprintf (bad_path, sizeof bad_path, "%s/cache/bad-black.bin", root);
    char *b = malloc (l1);
    REQUIRE (b);
    memcpy (b, b1, l1);
    memset (b + 48, 0, 3 * sizeof (double));
    FILE *bf = fopen (bad_path, "wb");
    REQUIRE (bf && fwrite (b, 1, l1, bf) == l1);
    fclose (bf);
    free (b);
    fct_flat_t *mb = NULL;
    CHECK (fct_flat_load (bad_path, &mb, &err) == -1 && mb == NULL);
    CHECK_MSG (strstr (err.msg, bad_path) && strstr (err.msg, "black"), "%s", err.msg);
  }
  fct_err_clear (&err);
  fct_flat_t *none = NULL;
  CHECK (fct_flat_load ("/nonexistent/model.bin", &none, &err) == -1 && err.code == FCT_ENOENT);
  free (b1);
  free (b2);

  /* A flat of another size is an error naming it (reduced path). */
  fct_image_t small;
  REQUIRE (fct_image_alloc (&small, 1200, 800, 3, &err) == 0);
  for (size_t i = 0; i < (size_t) 1200 * 800 * 3; i++)
    small.data[i] = 0.7f;
  snprintf (path, sizeof path, "%s/%s", root, names[1]);
  fct_image_write_opts_t o = { FCT_PIX_U8, 92, NULL };
  REQUIRE (fct_image_write (path, &small, &o, &err) == 0);
  fct_image_free (&small);
  fct_flat_t *bad = NULL;
  fct_err_clear (&err);
  CHECK (fct_flat_build (root, names, JK, JW, JH, FCT_INPUT_AUTO, 0, pool, &bad, &used, &err)
         == -1);
  CHECK_MSG (err.code == FCT_EFORMAT && strstr (err.msg, "white_02.jpg")
                 && strstr (err.msg, "1200x800"),
             "%s", err.msg);
  CHECK (bad == NULL);
  fct_flat_destroy (&c1);
  fct_flat_destroy (&c2);
  fct_flat_destroy (&c3);
  fct_flat_destroy (&full);
  fct_flat_destroy (&red);
  fct_pool_destroy (&pool);
  for (int k = 0; k < JK; k++)
    free (names[k]);
}

/* FCT_FLAT_COMPARE: a real flat set, full resolution against automatic. */
static void
compare_real (const char *dir)
{
  fct_err_t err;
  fct_err_clear (&err);
  static const char *const exts[] = { "jpg", "jpeg", NULL };
  char **names = NULL;
  size_t n = 0;
  REQUIRE (fct_list_files (dir, exts, &names, &n, &err) == 0 && n > 0);
  char path[1024];
  snprintf (path, sizeof path, "%s/%s", dir, names[0]);
  fct_image_reader_t *r = NULL;
  REQUIRE (fct_image_reader_open (path, &r, &err) == 0);
  int w = fct_image_reader_info (r)->width, h = fct_image_reader_info (r)->height;
  fct_image_reader_destroy (&r);
  fct_pool_t *pool = NULL;
  REQUIRE (fct_pool_new (2, &pool, &err) == 0);
  fct_flat_t *full = NULL, *red = NULL;
  int used = 0;
  struct timespec t0, t1, t2;
  clock_gettime (CLOCK_MONOTONIC, &t0);
  REQUIRE (fct_flat_build (dir, names, n, w, h, FCT_INPUT_AUTO, 1, pool, &full, NULL, &err) == 0);
  clock_gettime (CLOCK_MONOTONIC, &t1);
  REQUIRE (fct_flat_build (dir, names, n, w, h, FCT_INPUT_AUTO, 0, pool, &red, &used, &err) == 0);
  clock_gettime (CLOCK_MONOTONIC, &t2);
  double tf = (double) (t1.tv_sec - t0.tv_sec) + 1e-9 * (double) (t1.tv_nsec - t0.tv_nsec);
  double tr = (double) (t2.tv_sec - t1.tv_sec) + 1e-9 * (double) (t2.tv_nsec - t1.tv_nsec);
  double mx, mean, mm;
  compare_models (red, full, &mx, &mean, &mm);
  fprintf (stderr,
           "%s: %zu flats %dx%d read at 1/%d: multiplier 1/F vs full resolution: max %.5f mean "
           "%.6f (means %.6f); build %.2f s full, %.2f s reduced (2 threads, side by side)\n",
           dir, n, w, h, used, mx, mean, mm, tf, tr);
  /* The synthetic set's limits for 1/4 (see test_jpeg_flats); measured
   * on /tmp/full (1/4): max 0.36 %, mean 0.025 %, means 0.023 %; on
   * /tmp/mid (1/2): max 0.24 %, mean 0.016 %, means 0.005 %. */
  CHECK (mean < 1e-3 && mx < 1e-2 && mm < 1e-3);
  fct_flat_destroy (&full);
  fct_flat_destroy (&red);
  fct_pool_destroy (&pool);
  fct_strv_free (&names, n);
}

int
main (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  fct_flat_builder_t *b = NULL;
  REQUIRE (fct_flat_builder_new (W, H, 2, &b, &err) == 0);
  /* Feed strips of 7 rows (not a multiple of the block size). */
  float *strip = malloc ((size_t) 3 * 7 * W * sizeof (float));
  REQUIRE (strip);
  double sum[2][3] = { { 0 } };
  for (int k = 0; k < 2; k++)
    for (int y0 = 0; y0 < H; y0 += 7)
      {
        int rows = H - y0 < 7 ? H - y0 : 7;
        size_t plane = (size_t) rows * W;
        for (int r = 0; r < rows; r++)
          for (int x = 0; x < W; x++)
            {
              int y = y0 + r;
              double v = field (k, x, y);
              if (k == 0)
                v *= 1 + 0.04 * noise ();
              if (k == 0 && x >= 100 && x < 103 && y >= 50 && y < 53)
                v *= 0.2; /* dust */
              for (int c = 0; c < 3; c++)
                {
                  double vc = v * (1 + 0.1 * c);
                  strip[c * plane + (size_t) r * W + x] = (float) vc;
                  sum[k][c] += (float) vc;
                }
            }
        fct_flat_builder_add (b, (size_t) k, y0, rows, strip, plane);
      }
  fct_flat_t *f = NULL;
  REQUIRE (fct_flat_builder_finish (&b, &f, &err) == 0);
  CHECK (b == NULL);
  CHECK (fct_flat_lights (f) == 2 && fct_flat_width (f) == W && fct_flat_height (f) == H);
  /* Means are exact sums (double accumulation): 1e-6 relative. */
  for (int k = 0; k < 2; k++)
    for (int c = 0; c < 3; c++)
      CHECK_NEAR (fct_flat_mean (f, (size_t) k, c) / (sum[k][c] / (W * H)), 1.0, 1e-6);
  /* Follows the smooth field.  Interior (beyond 8 px of the border): 2 %
   * for light 0 (uniform noise of +-4 % is 2.3 % RMS; averaged over 2x2-px
   * cells, median-filtered and smoothed over ~3 cells it leaves ~0.35 %
   * RMS, and the worst of 57 000 pixels is ~4 RMS: measured 1.27 %) and
   * 0.5 % for the noiseless light 1 (only the smoothing's curvature bias;
   * measured 0.02 %).  Whole image: 3 % (the outer half-cell is
   * extrapolated as a constant; measured 1.3 %). */
  double worst_in[2] = { 0, 0 }, worst_all[2] = { 0, 0 };
  for (int k = 0; k < 2; k++)
    for (int y = 0; y < H; y++)
      for (int x = 0; x < W; x++)
        {
          double e = fabs (fct_flat_value (f, (size_t) k, 0, x, y) / field (k, x, y) - 1);
          bool inner = x >= 8 && x < W - 8 && y >= 8 && y < H - 8;
          if (inner)
            worst_in[k] = fmax (worst_in[k], e);
          worst_all[k] = fmax (worst_all[k], e);
        }
  fprintf (stderr, "flat model: interior worst %.4f / %.4f, whole %.4f / %.4f\n", worst_in[0],
           worst_in[1], worst_all[0], worst_all[1]);
  CHECK (worst_in[0] < 0.02);
  CHECK (worst_in[1] < 0.005);
  CHECK (worst_all[0] < 0.03 && worst_all[1] < 0.03);
  /* Inverse rows: mean / F, to float rounding plus the interpolation of the
   * inverse instead of the value (0.1 % for a field this smooth). */
  float inv[W];
  for (int y = 0; y < H; y += 13)
    {
      fct_flat_inv_row (f, 1, 2, y, inv);
      for (int x = 0; x < W; x += 7)
        CHECK_NEAR (inv[x] * fct_flat_value (f, 1, 2, x, y) / fct_flat_mean (f, 1, 2), 1.0, 1e-3);
    }
  fct_flat_destroy (&f);
  CHECK (f == NULL);

  /* A black flat (an LED that did not fire) is an error naming the light. */
  REQUIRE (fct_flat_builder_new (16, 8, 2, &b, &err) == 0);
  float z[3 * 8 * 16];
  for (int i = 0; i < 3 * 8 * 16; i++)
    z[i] = 0.5f;
  fct_flat_builder_add (b, 0, 0, 8, z, 8 * 16);
  memset (z, 0, sizeof z);
  fct_flat_builder_add (b, 1, 0, 8, z, 8 * 16);
  CHECK (fct_flat_builder_finish (&b, &f, &err) == -1);
  CHECK (err.code == FCT_EFORMAT && strstr (err.msg, "flat-field image 2") && strstr (err.msg, "black"));
  CHECK (f == NULL && b == NULL);
  /* Absurd sizes are refused before any allocation. */
  fct_err_clear (&err);
  CHECK (fct_flat_builder_new (100000, 10, 2, &b, &err) == -1 && err.code == FCT_ERANGE);
  free (strip);

  const char *tmpdir = getenv ("TMPDIR");
  char root[512];
  snprintf (root, sizeof root, "%s/fct_test_flat_XXXXXX", tmpdir ? tmpdir : "/tmp");
  REQUIRE (mkdtemp (root));
  test_jpeg_flats (root);
  fct_err_clear (&err);
  CHECK (fct_rm_rf (root, &err) == 0);
  const char *real = getenv ("FCT_FLAT_COMPARE");
  if (real && *real)
    compare_real (real);
  return fct_check_done ();
}
