/* test_rti_fit.c: the PTM/HSH fit sink (worker/src/rti_fit.c), driven the
 * way the fit engine drives it (begin, strips in order on a real thread
 * pool, end), on a stack rendered here: a hemispherical bump on a flat
 * ground, Lambertian, textured albedo, 45 far lights in 5 tiers.
 *
 * Checks (each can fail; tolerances are stated where they are used):
 *  - the written coefficients equal an independent double-precision least
 *    squares done here, within the files' quantisation;
 *  - orientation, for tile.rti, tile.ptm (LRGB), tile-rgb.ptm and both web
 *    RTIs: a light from the image top makes the up-facing half of the bump
 *    brighter than the down-facing half, a light from the right the
 *    right-facing half; normals from the files point the right way;
 *  - relit images agree with the photographs at the fitting lights and
 *    with each other (PSNR);
 *  - the shadow/highlight mask helps when samples are corrupted;
 *  - per-pixel light directions equal to the far ones give the same files;
 *  - leave-one-out PSNR equals a brute-force refit done here;
 *  - fitted from the normal fit's blocks (fit.h block hook), the same
 *    bytes as from the strips;
 *  - misuse and bad parameters are refused with a message.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "facture/color.h"
#include "facture/fs.h"
#include "facture/hsh.h"
#include "facture/pool.h"
#include "facture/ptm.h"
#include "facture/rti_fit.h"
#include "facture/webrti.h"

#define W 64
#define H 48
#define K 45
#define CX 32.0
#define CY 24.0
#define RAD 18.0

static char tmpdir[256];
static fct_vec3_t lights[K];

static fct_vec3_t
true_normal (int x, int y)
{
  double X = x + 0.5 - CX, Y = CY - (y + 0.5); /* y up */
  double r2 = X * X + Y * Y;
  if (r2 >= RAD * RAD)
    return fct_vec3 (0, 0, 1);
  return fct_vec3 (X / RAD, Y / RAD, sqrt (RAD * RAD - r2) / RAD);
}

static void
albedo (int x, int y, double rho[3])
{
  double t = 0.8 + 0.2 * (((x / 8) + (y / 8)) % 2);
  rho[0] = 0.75 * t, rho[1] = 0.5 * t, rho[2] = 0.3 * t;
}

static void
make_lights (void)
{
  for (int i = 0; i < K; i++)
    {
      int tier = i / 9, j = i % 9;
      double el = (15 + 15 * tier) * M_PI / 180, az = 2 * M_PI * j / 9 + tier * 0.35;
      lights[i] = fct_vec3 (cos (el) * cos (az), cos (el) * sin (az), sin (el));
    }
}

/* The full stack, planar as fct_strip_t wants it for rows [0, H). */
static float *
render (void)
{
  float *s = malloc (sizeof (float) * K * 3 * H * W);
  REQUIRE (s);
  for (int k = 0; k < K; k++)
    for (int y = 0; y < H; y++)
      for (int x = 0; x < W; x++)
        {
          double rho[3], d = fmax (0, fct_vec3_dot (true_normal (x, y), lights[k]));
          albedo (x, y, rho);
          for (int c = 0; c < 3; c++)
            s[(((size_t)k * 3 + (size_t)c) * H + (size_t)y) * W + (size_t)x] = (float)(rho[c] * d);
        }
  return s;
}

/* Copies rows [y0, y0+rows) of a full planar stack into a strip buffer. */
static void
cut (const float *full, size_t per_k, int y0, int rows, float *out)
{
  for (size_t k = 0; k < per_k; k++)
    for (int r = 0; r < rows; r++)
      memcpy (out + (k * (size_t)rows + (size_t)r) * W, full + (k * H + (size_t)(y0 + r)) * W,
              W * sizeof (float));
}

/* The sink's report members, parsed (the caller frees *root). */
static void
report_json (const fct_rti_fit_t *fit, fct_json_t **root)
{
  fct_err_t err;
  fct_err_clear (&err);
  fct_jw_t j;
  fct_jw_init (&j);
  fct_jw_object_begin (&j);
  fct_rti_fit_report (fit, &j);
  fct_jw_object_end (&j);
  REQUIRE (!j.failed && fct_json_parse (j.buf, j.len, NULL, "rti report", root, &err) == 0);
  fct_jw_free (&j);
}

/* out/tile.rti into got[0], out/tile.ptm into got[1]. */
static void
read_outputs (const char *out, fct_rti_t got[2])
{
  fct_err_t err;
  fct_err_clear (&err);
  char p[600];
  snprintf (p, sizeof p, "%s/tile.rti", out);
  REQUIRE (fct_hsh_read (p, &got[0], &err) == 0);
  snprintf (p, sizeof p, "%s/tile.ptm", out);
  REQUIRE (fct_ptm_read (p, &got[1], &err) == 0);
}

/* Checks that two runs wrote the same bytes (a and b: tile.rti, tile.ptm)
 * and frees them. */
static void
check_same_outputs (fct_rti_t a[2], fct_rti_t b[2], const char *what)
{
  for (int f = 0; f < 2; f++)
    {
      CHECK_MSG (a[f].width == b[f].width && a[f].height == b[f].height
                     && a[f].nplanes == b[f].nplanes,
                 "%s: %s: %dx%d x %d against %dx%d x %d", f ? "tile.ptm" : "tile.rti", what,
                 a[f].width, a[f].height, a[f].nplanes, b[f].width, b[f].height, b[f].nplanes);
      size_t n = (size_t)a[f].width * (size_t)a[f].height * (size_t)a[f].nplanes, nd = 0;
      if (a[f].width != b[f].width || a[f].height != b[f].height || a[f].nplanes != b[f].nplanes)
        n = 0, nd = 1;
      for (size_t i = 0; i < n; i++)
        nd += a[f].data[i] != b[f].data[i];
      for (int p = 0; p < a[f].nplanes && n > 0; p++) /* the headers' ranges too */
        nd += a[f].scale[p] != b[f].scale[p] || a[f].bias[p] != b[f].bias[p];
      CHECK_MSG (nd == 0, "%s: %s: %zu of %zu bytes differ", f ? "tile.ptm" : "tile.rti", what, nd,
                 n);
      fct_rti_free (&a[f]), fct_rti_free (&b[f]);
    }
}

/* Runs the sink over the stack in strips of `strip` rows. */
static int
run_sink (fct_rti_fit_t *fit, const float *stack, const uint8_t *used, const float *dirs, int strip,
          fct_pool_t *pool, const char *out, fct_err_t *err)
{
  fct_strip_sink_t s = fct_rti_fit_sink (fit);
  if (s.begin (s.ctx, W, H, K, lights, err) < 0)
    return -1;
  float *rgb = malloc (sizeof (float) * K * 3 * (size_t)strip * W);
  float *dd = dirs ? malloc (sizeof (float) * K * 3 * (size_t)strip * W) : NULL;
  uint8_t *uu = used ? malloc ((size_t)K * (size_t)strip * W) : NULL;
  int rc = 0;
  for (int y0 = 0; y0 < H && rc == 0; y0 += strip)
    {
      int rows = H - y0 < strip ? H - y0 : strip;
      cut (stack, K * 3, y0, rows, rgb);
      if (dd)
        cut (dirs, K * 3, y0, rows, dd);
      if (uu)
        for (int k = 0; k < K; k++)
          for (int r = 0; r < rows; r++)
            memcpy (uu + ((size_t)k * (size_t)rows + (size_t)r) * W,
                    used + ((size_t)k * H + (size_t)(y0 + r)) * W, W);
      fct_strip_t st = { W, H, y0, rows, K, rgb, lights, dd, uu, NULL };
      rc = s.strip (s.ctx, &st, pool, err);
    }
  if (rc == 0)
    rc = s.end (s.ctx, out, err);
  free (rgb), free (dd), free (uu);
  return rc;
}

/* --- independent least squares (double, Gauss-Jordan) --- */

static void
solve (double *M, double *b, int n, int nrhs)
{
  for (int c = 0; c < n; c++)
    {
      int piv = c;
      for (int r = c + 1; r < n; r++)
        if (fabs (M[r * n + c]) > fabs (M[piv * n + c]))
          piv = r;
      for (int s = 0; s < n; s++)
        {
          double t = M[c * n + s];
          M[c * n + s] = M[piv * n + s], M[piv * n + s] = t;
        }
      for (int j = 0; j < nrhs; j++)
        {
          double t = b[c * nrhs + j];
          b[c * nrhs + j] = b[piv * nrhs + j], b[piv * nrhs + j] = t;
        }
      for (int r = 0; r < n; r++)
        if (r != c)
          {
            double f = M[r * n + c] / M[c * n + c];
            for (int s = 0; s < n; s++)
              M[r * n + s] -= f * M[c * n + s];
            for (int j = 0; j < nrhs; j++)
              b[r * nrhs + j] -= f * b[c * nrhs + j];
          }
    }
  for (int r = 0; r < n; r++)
    for (int j = 0; j < nrhs; j++)
      b[r * nrhs + j] /= M[r * n + r];
}

/* Fits pixel (x, y) in basis b without light `skip` (-1: none): coef in
 * canonical order (LRGB normalised as the fitter does). */
static void
ref_fit (const float *stack, fct_rti_basis_t b, int x, int y, int skip, float *coef)
{
  int T = fct_rti_terms (b);
  double M[81] = { 0 }, B[9 * 4] = { 0 };
  for (int k = 0; k < K; k++)
    {
      if (k == skip)
        continue;
      double w[9];
      fct_rti_weights (b, lights[k], w);
      double I[3];
      for (int c = 0; c < 3; c++)
        I[c] = stack[(((size_t)k * 3 + (size_t)c) * H + (size_t)y) * W + (size_t)x];
      for (int r = 0; r < T; r++)
        {
          for (int c = 0; c < 3; c++)
            B[r * 4 + c] += w[r] * I[c];
          B[r * 4 + 3] += w[r] * (I[0] + I[1] + I[2]) / 3;
          for (int s = 0; s < T; s++)
            M[r * T + s] += w[r] * w[s];
        }
    }
  double M2[81];
  memcpy (M2, M, sizeof M);
  double Bs[36];
  memcpy (Bs, B, sizeof B);
  solve (M2, Bs, T, 4);
  if (b != FCT_RTI_PTM_LRGB)
    {
      for (int c = 0; c < 3; c++)
        for (int t = 0; t < T; t++)
          coef[c * T + t] = (float)Bs[t * 4 + c];
      return;
    }
  double a[6], rho[3], den = 0, m = 0;
  for (int i = 0; i < 6; i++)
    a[i] = Bs[i * 4 + 3], den += a[i] * B[i * 4 + 3];
  for (int c = 0; c < 3; c++)
    {
      double num = 0;
      for (int i = 0; i < 6; i++)
        num += a[i] * B[i * 4 + c];
      rho[c] = num > 0 ? num / den : 0;
      m = fmax (m, rho[c]);
    }
  for (int i = 0; i < 6; i++)
    coef[i] = (float)(a[i] * m);
  for (int c = 0; c < 3; c++)
    coef[6 + c] = (float)(rho[c] / m);
}

static double
srgb (double v)
{
  return fct_linear_to_srgb ((float)(v < 0 ? 0 : (v > 1 ? 1 : v)));
}

/* PSNR (sRGB, peak 1) of a relit RTI against the photographs at every
 * fitting light. */
static double
psnr_vs_photos (const fct_rti_t *rti, const float *stack)
{
  double sse = 0, n = 0;
  for (int k = 0; k < K; k++)
    {
      float *img;
      fct_err_t err;
      fct_err_clear (&err);
      REQUIRE (fct_rti_relight (rti, lights[k], &img, &err) == 0);
      for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++)
          for (int c = 0; c < 3; c++)
            {
              double d
                  = srgb (img[((size_t)y * W + (size_t)x) * 3 + (size_t)c])
                    - srgb (stack[(((size_t)k * 3 + (size_t)c) * H + (size_t)y) * W + (size_t)x]);
              sse += d * d, n++;
            }
      free (img);
    }
  return 10 * log10 (n / sse);
}

static double
psnr_between (const fct_rti_t *a, const fct_rti_t *b)
{
  double sse = 0, n = 0;
  for (int k = 0; k < K; k++)
    {
      float *ia, *ib;
      fct_err_t err;
      fct_err_clear (&err);
      REQUIRE (fct_rti_relight (a, lights[k], &ia, &err) == 0);
      REQUIRE (fct_rti_relight (b, lights[k], &ib, &err) == 0);
      for (size_t i = 0; i < (size_t)W * H * 3; i++)
        {
          double d = srgb (ia[i]) - srgb (ib[i]);
          sse += d * d, n++;
        }
      free (ia), free (ib);
    }
  return 10 * log10 (n / sse);
}

/* Mean relit luma over the bump's pixels whose true normal has
 * n.axis > 0.4 (sign +1) or < -0.4 (sign -1). */
static double
region_mean (const float *img, int axis, int sign)
{
  double s = 0;
  int n = 0;
  for (int y = 0; y < H; y++)
    for (int x = 0; x < W; x++)
      {
        fct_vec3_t t = true_normal (x, y);
        double v = axis == 0 ? t.x : t.y;
        if (t.z < 1 && sign * v > 0.4)
          {
            const float *p = img + ((size_t)y * W + (size_t)x) * 3;
            s += (p[0] + p[1] + p[2]) / 3, n++;
          }
      }
  return s / n;
}

static void
check_orientation (const fct_rti_t *rti, const char *what)
{
  fct_err_t err;
  float *img;
  /* light from the top of the image (+y) */
  fct_err_clear (&err);
  REQUIRE (fct_rti_relight (rti, fct_vec3 (0, 0.8, 0.6), &img, &err) == 0);
  double up = region_mean (img, 1, +1), down = region_mean (img, 1, -1);
  /* Lambertian truth: about 0.68 vs 0.12 of the albedo; a flip or a
   * swapped axis reverses or equalises them.  Margin: 2x. */
  CHECK_MSG (up > 2 * down, "%s: light from the top: up-facing %.3f, down-facing %.3f", what, up,
             down);
  free (img);
  fct_err_clear (&err);
  REQUIRE (fct_rti_relight (rti, fct_vec3 (0.8, 0, 0.6), &img, &err) == 0);
  double right = region_mean (img, 0, +1), left = region_mean (img, 0, -1);
  CHECK_MSG (right > 2 * left, "%s: light from the right: right-facing %.3f, left-facing %.3f",
             what, right, left);
  free (img);
  /* normals: mean angular error on the bump's inner part, and the signs */
  float *n;
  fct_err_clear (&err);
  REQUIRE (fct_rti_normals (rti, &n, &err) == 0);
  double sum = 0, upy = 0, rightx = 0;
  int cnt = 0, cu = 0, cr = 0;
  for (int y = 0; y < H; y++)
    for (int x = 0; x < W; x++)
      {
        fct_vec3_t t = true_normal (x, y);
        if (t.z < 0.6)
          continue; /* steep rim: attached shadows dominate */
        const float *p = n + ((size_t)y * W + (size_t)x) * 3;
        fct_vec3_t m = fct_vec3 (p[0], p[1], p[2]);
        sum += fct_vec3_angle_deg (t, m), cnt++;
        if (t.y > 0.4)
          upy += m.y, cu++;
        if (t.x > 0.4)
          rightx += m.x, cr++;
      }
  double mean = sum / cnt;
  /* Measured mean error up to 53 deg from the zenith: HSH3 0.9 (web 1.1),
   * PTM 3.1 (web 3.3) degrees (the biquadratic fit of a clamped cosine
   * biases PTM normals toward the zenith); tolerance 6 degrees. */
  CHECK_MSG (mean < 6, "%s: normals mean error %.2f deg", what, mean);
  CHECK_MSG (upy / cu > 0.3 && rightx / cr > 0.3, "%s: normals point (%.2f up, %.2f right)", what,
             upy / cu, rightx / cr);
  free (n);
  printf ("%-14s top/bottom %.3f/%.3f right/left %.3f/%.3f normals %.2f deg\n", what, up, down,
          right, left, mean);
}

static void
read_all (const char *dir, fct_rti_t *hsh, fct_rti_t *lrgb, fct_rti_t *rgb, fct_rti_t *wh,
          fct_rti_t *wp)
{
  char p[600];
  fct_err_t err;
  snprintf (p, sizeof p, "%s/tile.rti", dir);
  fct_err_clear (&err);
  REQUIRE (fct_hsh_read (p, hsh, &err) == 0);
  snprintf (p, sizeof p, "%s/tile.ptm", dir);
  REQUIRE (fct_ptm_read (p, lrgb, &err) == 0 && lrgb->basis == FCT_RTI_PTM_LRGB);
  snprintf (p, sizeof p, "%s/tile-rgb.ptm", dir);
  REQUIRE (fct_ptm_read (p, rgb, &err) == 0 && rgb->basis == FCT_RTI_PTM_RGB);
  snprintf (p, sizeof p, "%s/web-hsh", dir);
  REQUIRE (fct_webrti_read (p, wh, &err) == 0);
  snprintf (p, sizeof p, "%s/web-ptm/info.json", dir);
  REQUIRE (fct_webrti_read (p, wp, &err) == 0);
}

static void
test_fit_files (const float *stack, fct_pool_t *pool)
{
  char out[512];
  snprintf (out, sizeof out, "%s/fit", tmpdir);
  fct_rti_fit_opts_t o;
  fct_rti_fit_opts_default (&o);
  o.ptm_rgb = true;
  o.web_quality = 95;
  fct_rti_fit_t *fit;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_rti_fit_new (&o, &fit, &err) == 0);
  int rc = run_sink (fit, stack, NULL, NULL, 16, pool, out, &err);
  CHECK_MSG (rc == 0, "%s", err.msg);
  REQUIRE (rc == 0);
  fct_rti_t hsh, lrgb, rgb, wh, wp;
  read_all (out, &hsh, &lrgb, &rgb, &wh, &wp);
  char idx[600];
  snprintf (idx, sizeof idx, "%s/web-hsh/index.html", out);
  CHECK (fct_is_file (idx));
  /* 1. coefficients = independent least squares, within quantisation:
   *    half a code for rounding + 1/16 code for the half-float temporary
   *    file + float accumulation: 0.6 codes */
  const fct_rti_t *files[3] = { &hsh, &lrgb, &rgb };
  for (int f = 0; f < 3; f++)
    {
      double worst = 0;
      for (int y = 1; y < H; y += 5)
        for (int x = 2; x < W; x += 7)
          {
            float ref[27], got[27];
            ref_fit (stack, files[f]->basis, x, y, -1, ref);
            fct_rti_pixel (files[f], x, y, got);
            for (int p = 0; p < files[f]->nplanes; p++)
              {
                double codes = fabs (ref[p] - got[p]) / (files[f]->scale[p] / 255);
                if (codes > worst)
                  worst = codes;
              }
          }
      CHECK_MSG (worst <= 0.6, "%s: coefficients off by %.3f codes",
                 fct_rti_basis_name (files[f]->basis), worst);
      printf ("%-9s coefficients within %.3f codes of the reference fit\n",
              fct_rti_basis_name (files[f]->basis), worst);
    }
  /* web planes hold the same quantised bytes as the files, through JPEG */
  /* 2. orientation and normals, every format */
  check_orientation (&hsh, "tile.rti");
  check_orientation (&lrgb, "tile.ptm lrgb");
  check_orientation (&rgb, "tile-rgb.ptm");
  check_orientation (&wh, "web-hsh");
  check_orientation (&wp, "web-ptm");
  /* 3. relit at the fitting lights vs the photographs, and vs each other.
   * A Lambertian bump with attached shadows is not in either basis: the
   * clamp at the terminator costs most.  Measured: HSH3 30.8 dB, PTM-LRGB
   * 28.5, PTM-RGB 28.5, HSH3 vs PTM-LRGB 31.4 dB, web vs file 39.1 (HSH)
   * and 39.6 dB (PTM) at JPEG quality 95.  Tolerances about 2.5 dB below
   * (a flipped row or a mis-ordered plane gives under 15 dB). */
  double ph = psnr_vs_photos (&hsh, stack), pl = psnr_vs_photos (&lrgb, stack),
         pr = psnr_vs_photos (&rgb, stack), hp = psnr_between (&hsh, &lrgb),
         ww = psnr_between (&hsh, &wh), wl = psnr_between (&lrgb, &wp);
  printf ("PSNR vs photos: hsh3 %.1f, ptm-lrgb %.1f, ptm-rgb %.1f dB; hsh vs ptm %.1f; web vs file "
          "hsh %.1f, ptm %.1f dB\n",
          ph, pl, pr, hp, ww, wl);
  CHECK (ph > 28.3);
  CHECK (pl > 26.0);
  CHECK (pr > 26.0);
  CHECK (hp > 28.9);
  CHECK (ww > 36.5 && wl > 36.5);
  fct_rti_free (&hsh), fct_rti_free (&lrgb), fct_rti_free (&rgb), fct_rti_free (&wh),
      fct_rti_free (&wp);
  /* the report names the files */
  fct_jw_t j;
  fct_jw_init (&j);
  fct_jw_object_begin (&j);
  fct_rti_fit_report (fit, &j);
  fct_jw_object_end (&j);
  CHECK (!j.failed && strstr (j.buf, "tile-rgb.ptm") && strstr (j.buf, "web-hsh/"));
  fct_jw_free (&j);
  CHECK (fct_rti_fit_seconds (fit) > 0);
  fct_rti_fit_destroy (&fit);
  CHECK (fit == NULL);
}

/* Masked fit: cast-shadow-like corruption (samples set to 0) flagged in
 * `used` must not spoil the fit when the mask is honoured. */
static void
test_mask (const float *stack, fct_pool_t *pool)
{
  float *bad = malloc (sizeof (float) * K * 3 * H * W);
  uint8_t *used = malloc ((size_t)K * H * W);
  memcpy (bad, stack, sizeof (float) * K * 3 * H * W);
  memset (used, 1, (size_t)K * H * W);
  unsigned r = 7;
  for (int k = 0; k < K; k++)
    for (int i = 0; i < H * W; i++)
      {
        r = r * 1103515245u + 12345u;
        if ((r >> 16) % 100 < 12) /* 12 % of the samples are "shadowed" */
          {
            used[(size_t)k * H * W + (size_t)i] = 0;
            for (int c = 0; c < 3; c++)
              bad[((size_t)k * 3 + (size_t)c) * H * W + (size_t)i] = 0;
          }
      }
  double psnr[2];
  for (int m = 0; m < 2; m++)
    {
      char out[512];
      snprintf (out, sizeof out, "%s/mask%d", tmpdir, m);
      fct_rti_fit_opts_t o;
      fct_rti_fit_opts_default (&o);
      o.web = false;
      o.use_mask = m;
      fct_rti_fit_t *fit;
      fct_err_t err;
      fct_err_clear (&err);
      REQUIRE (fct_rti_fit_new (&o, &fit, &err) == 0);
      REQUIRE (run_sink (fit, bad, used, NULL, 16, pool, out, &err) == 0);
      fct_rti_fit_destroy (&fit);
      char p[600];
      snprintf (p, sizeof p, "%s/tile.rti", out);
      fct_rti_t hsh;
      REQUIRE (fct_hsh_read (p, &hsh, &err) == 0);
      psnr[m] = psnr_vs_photos (&hsh, stack); /* against the clean photographs */
      fct_rti_free (&hsh);
    }
  printf ("mask: HSH3 PSNR vs clean photos %.1f dB without, %.1f dB with the mask\n", psnr[0],
          psnr[1]);
  /* measured 23.9 vs 30.7 dB; the mask must win by at least 4 dB */
  CHECK (psnr[1] > psnr[0] + 4);
  free (bad), free (used);
}

/* Per-pixel light directions equal to the far ones: the same bytes (up to
 * one code from float vs double accumulation order). */
static void
test_per_pixel (const float *stack, fct_pool_t *pool)
{
  float *dirs = malloc (sizeof (float) * K * 3 * H * W);
  for (int k = 0; k < K; k++)
    for (int i = 0; i < H * W; i++)
      {
        dirs[((size_t)k * 3 + 0) * H * W + (size_t)i] = (float)lights[k].x;
        dirs[((size_t)k * 3 + 1) * H * W + (size_t)i] = (float)lights[k].y;
        dirs[((size_t)k * 3 + 2) * H * W + (size_t)i] = (float)lights[k].z;
      }
  fct_rti_t got[2][2];
  for (int m = 0; m < 2; m++)
    {
      char out[512];
      snprintf (out, sizeof out, "%s/pp%d", tmpdir, m);
      fct_rti_fit_opts_t o;
      fct_rti_fit_opts_default (&o);
      o.web = false;
      fct_rti_fit_t *fit;
      fct_err_t err;
      fct_err_clear (&err);
      REQUIRE (fct_rti_fit_new (&o, &fit, &err) == 0);
      REQUIRE (run_sink (fit, stack, NULL, m ? dirs : NULL, 20, pool, out, &err) == 0);
      fct_rti_fit_destroy (&fit);
      read_outputs (out, got[m]);
    }
  for (int f = 0; f < 2; f++)
    {
      int worst = 0;
      size_t n = (size_t)W * H * (size_t)got[0][f].nplanes;
      for (size_t i = 0; i < n; i++)
        worst = fmax (worst, abs ((int)got[0][f].data[i] - (int)got[1][f].data[i]));
      CHECK_MSG (worst <= 1, "per-pixel vs far lights: bytes differ by %d", worst);
      fct_rti_free (&got[0][f]), fct_rti_free (&got[1][f]);
    }
  free (dirs);
}

/* A pool wider than the end pass's old fixed table of 64 threads: the
 * same bytes as with the shared 2-thread pool (the pool size changes only
 * which thread fits which rows), and the end pass's CPU time is counted
 * (rti.cpu_s.end > 0 in the report). */
static void
test_many_threads (const float *stack, fct_pool_t *pool2)
{
  fct_pool_t *wide = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_pool_new (72, &wide, &err) == 0);
  fct_rti_t got[2][2];
  double cpu_end = -1;
  for (int m = 0; m < 2; m++)
    {
      char out[512];
      snprintf (out, sizeof out, "%s/threads%d", tmpdir, m);
      fct_rti_fit_opts_t o;
      fct_rti_fit_opts_default (&o);
      fct_rti_fit_t *fit;
      REQUIRE (fct_rti_fit_new (&o, &fit, &err) == 0);
      int rc = run_sink (fit, stack, NULL, NULL, 20, m ? wide : pool2, out, &err);
      CHECK_MSG (rc == 0, "RTI fit on a pool of %d threads: %s", m ? 72 : 2, err.msg);
      if (m == 1 && rc == 0)
        {
          fct_json_t *root = NULL;
          report_json (fit, &root);
          cpu_end = fct_json_number (
              fct_json_get (fct_json_get (fct_json_get (root, "rti"), "cpu_s"), "end"), -1);
          fct_json_free (&root);
        }
      fct_rti_fit_destroy (&fit);
      REQUIRE (rc == 0);
      read_outputs (out, got[m]);
    }
  CHECK_MSG (cpu_end > 0, "72 threads: rti.cpu_s.end is %g, expected > 0", cpu_end);
  check_same_outputs (got[0], got[1], "72 threads vs 2");
  fct_pool_destroy (&wide);
}

/* The temporary records in memory (a memfd: FCT_RTI_TEMP=memory, when
 * they fit a quarter of the available memory) and in a file (the default;
 * opts.tmp_dir given, as --rti-tmp does): report.json's rti.temp_in says
 * which, and the bytes written are the same (the same halves go through
 * either). */
static void
test_temp_kinds (const float *stack, fct_pool_t *pool)
{
  fct_err_t err;
  fct_err_clear (&err);
  fct_rti_t got[2][2];
  char kind[2][16] = { "", "" };
  for (int m = 0; m < 2; m++)
    {
      char out[512];
      snprintf (out, sizeof out, "%s/temp%d", tmpdir, m);
      fct_rti_fit_opts_t o;
      fct_rti_fit_opts_default (&o);
      o.web = false;
      o.tmp_dir = m ? tmpdir : NULL;
      if (m == 0)
        setenv ("FCT_RTI_TEMP", "memory", 1);
      else
        unsetenv ("FCT_RTI_TEMP");
      fct_rti_fit_t *fit;
      REQUIRE (fct_rti_fit_new (&o, &fit, &err) == 0);
      int rc = run_sink (fit, stack, NULL, NULL, 20, pool, out, &err);
      unsetenv ("FCT_RTI_TEMP");
      CHECK_MSG (rc == 0, "RTI fit, temporary in %s: %s", m ? "a file" : "memory", err.msg);
      fct_json_t *root = NULL;
      report_json (fit, &root);
      snprintf (kind[m], sizeof kind[m], "%s",
                fct_json_string (fct_json_get (fct_json_get (root, "rti"), "temp_in"), "?"));
      fct_json_free (&root);
      fct_rti_fit_destroy (&fit);
      REQUIRE (rc == 0);
      read_outputs (out, got[m]);
    }
  CHECK_MSG (!strcmp (kind[0], "memory"), "FCT_RTI_TEMP=memory: temporary in %s", kind[0]);
  CHECK_MSG (!strcmp (kind[1], "file"), "temporary with tmp_dir in %s, expected file", kind[1]);
  check_same_outputs (got[0], got[1], "temporary in memory vs file");
}

static void
test_eval (const float *stack, fct_pool_t *pool)
{
  fct_rti_fit_opts_t o;
  memset (&o, 0, sizeof o);
  o.eval_lights = 6;
  fct_rti_fit_t *fit;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_rti_fit_new (&o, &fit, &err) == 0);
  REQUIRE (run_sink (fit, stack, NULL, NULL, 16, pool, NULL, &err) == 0);
  const fct_rti_eval_t *ev;
  size_t E = fct_rti_fit_eval (fit, &ev);
  CHECK (E == 6);
  fct_jw_t j;
  fct_jw_init (&j);
  fct_jw_object_begin (&j);
  fct_rti_fit_report (fit, &j);
  fct_jw_object_end (&j);
  /* the held-out light indices, from the report (1-based) */
  int held[6], nh = 0;
  const char *p = j.buf;
  while (nh < 6 && (p = strstr (p, "\"light\"")))
    {
      p = strchr (p, ':') + 1;
      held[nh++] = atoi (p) - 1;
    }
  CHECK (nh == 6);
  /* brute force: refit without light i here, relight, compare */
  const fct_rti_basis_t bs[2] = { FCT_RTI_HSH3, FCT_RTI_PTM_RGB };
  for (int bi = 0; bi < 2; bi++)
    {
      double sse = 0, n = 0;
      for (int e = 0; e < nh; e++)
        for (int y = 0; y < H; y++)
          for (int x = 0; x < W; x++)
            {
              float coef[27], rgb[3];
              ref_fit (stack, bs[bi], x, y, held[e], coef);
              fct_rti_eval (bs[bi], coef, fct_rti_render_light (bs[bi], lights[held[e]]), rgb);
              for (int c = 0; c < 3; c++)
                {
                  double d = srgb (rgb[c])
                             - srgb (stack[(((size_t)held[e] * 3 + (size_t)c) * H + (size_t)y) * W
                                           + (size_t)x]);
                  sse += d * d, n++;
                }
            }
      double want = 10 * log10 (n / sse);
      printf ("leave-one-out %s: %.2f dB (brute force %.2f dB), SSIM %.4f\n",
              fct_rti_basis_name (bs[bi]), ev[bs[bi]].psnr_db, want, ev[bs[bi]].ssim);
      /* the same computation in float vs double: 0.05 dB */
      CHECK_NEAR (ev[bs[bi]].psnr_db, want, 0.05);
    }
  for (int b = 0; b < FCT_RTI_BASES; b++)
    {
      CHECK (isfinite (ev[b].psnr_db) && ev[b].psnr_db > 15);
      CHECK (ev[b].ssim > 0.5 && ev[b].ssim <= 1.0);
      CHECK (ev[b].psnr_min_db <= ev[b].psnr_db + 1e-9);
    }
  fct_jw_free (&j);
  fct_rti_fit_destroy (&fit);
}

/* The kernel's blocks (fit.h blocks_begin / block), driven as fit.c
 * drives them: before each strip, blocks_begin; then every row's blocks of
 * 16 pixels ([c][k][16] floats, lanes past the width zero) from the pool's
 * threads, a row's blocks in order from one thread; then strip().  The
 * files must be those of the strip path, byte for byte (the same floats
 * through per-lane accumulations), at a width of 64 (whole tiles) and of
 * 57 (a last block of 9 pixels, a narrow tile); the report counts the
 * strips fitted from blocks.  blocks_begin declines (0) what the block
 * path does not do: other lane counts, the mask, the leave-one-out. */
typedef struct
{
  const fct_strip_sink_t *s;
  const float *rgb;
  int w, rows;
} blk_job_t;

static int
blk_task (void *ctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  const blk_job_t *j = ctx;
  float blk[3 * K * 16];
  for (size_t r = begin; r < end; r++)
    for (int x0 = 0; x0 < j->w; x0 += 16)
      {
        int nb = j->w - x0 < 16 ? j->w - x0 : 16;
        for (int c = 0; c < 3; c++)
          for (int k = 0; k < K; k++)
            for (int i = 0; i < 16; i++)
              blk[((size_t)c * K + (size_t)k) * 16 + (size_t)i]
                  = i < nb ? j->rgb[(((size_t)k * 3 + (size_t)c) * (size_t)j->rows + r) * (size_t)j->w
                                    + (size_t)(x0 + i)]
                           : 0.0f;
        j->s->block (j->s->ctx, thread, (int)r, (size_t)x0, (size_t)nb, 16, blk);
      }
  (void)err;
  return 0;
}

/* The sink over columns [0, w) of the stack, strips of `strip` rows, from
 * blocks or from the strips. */
static int
run_sink_w (fct_rti_fit_t *fit, const float *stack, int w, int strip, bool blocks, fct_pool_t *pool,
            const char *out, fct_err_t *err)
{
  fct_strip_sink_t s = fct_rti_fit_sink (fit);
  if (s.begin (s.ctx, w, H, K, lights, err) < 0)
    return -1;
  float *rgb = malloc (sizeof (float) * K * 3 * (size_t)strip * (size_t)w);
  REQUIRE (rgb);
  int rc = 0;
  for (int y0 = 0; y0 < H && rc == 0; y0 += strip)
    {
      int rows = H - y0 < strip ? H - y0 : strip;
      for (size_t k = 0; k < (size_t)K * 3; k++)
        for (int r = 0; r < rows; r++)
          memcpy (rgb + (k * (size_t)rows + (size_t)r) * (size_t)w,
                  stack + (k * H + (size_t)(y0 + r)) * W, (size_t)w * sizeof (float));
      fct_strip_t st = { w, H, y0, rows, K, rgb, lights, NULL, NULL, NULL };
      if (blocks)
        {
          int take = s.blocks_begin (s.ctx, &st, fct_pool_threads (pool), 16, err);
          CHECK_MSG (take == 1, "blocks_begin of rows %d..%d returned %d (%s)", y0, y0 + rows, take,
                     err->msg);
          if (take < 0)
            {
              rc = -1;
              break;
            }
          blk_job_t j = { &s, rgb, w, rows };
          if (take == 1)
            rc = fct_pool_for (pool, (size_t)rows, 1, blk_task, &j, err);
        }
      if (rc == 0)
        rc = s.strip (s.ctx, &st, pool, err);
    }
  if (rc == 0)
    rc = s.end (s.ctx, out, err);
  free (rgb);
  return rc;
}

static void
test_blocks (const float *stack, fct_pool_t *pool)
{
  fct_err_t err;
  fct_err_clear (&err);
  const int widths[2] = { 64, 57 };
  for (int wi = 0; wi < 2; wi++)
    {
      fct_rti_t got[2][2];
      int from_blocks[2] = { -1, -1 };
      for (int m = 0; m < 2; m++)
        {
          char out[512];
          snprintf (out, sizeof out, "%s/blocks%d_%d", tmpdir, widths[wi], m);
          fct_rti_fit_opts_t o;
          fct_rti_fit_opts_default (&o);
          o.web = false;
          o.ptm_rgb = wi == 1; /* the third output: PTM-RGB beside LRGB */
          fct_rti_fit_t *fit;
          REQUIRE (fct_rti_fit_new (&o, &fit, &err) == 0);
          int rc = run_sink_w (fit, stack, widths[wi], 20, m == 1, pool, out, &err);
          CHECK_MSG (rc == 0, "RTI fit from %s, width %d: %s", m ? "blocks" : "strips",
                     widths[wi], err.msg);
          fct_json_t *root = NULL;
          report_json (fit, &root);
          from_blocks[m] = (int)fct_json_number (
              fct_json_get (fct_json_get (root, "rti"), "strips_from_blocks"), -1);
          fct_json_free (&root);
          fct_rti_fit_destroy (&fit);
          REQUIRE (rc == 0);
          read_outputs (out, got[m]);
        }
      /* H = 48 in strips of 20: 3 strips */
      CHECK_MSG (from_blocks[0] == 0 && from_blocks[1] == 3,
                 "strips_from_blocks: %d without blocks, %d with (expected 0 and 3)",
                 from_blocks[0], from_blocks[1]);
      char what[64];
      snprintf (what, sizeof what, "blocks vs strips, width %d", widths[wi]);
      check_same_outputs (got[0], got[1], what);
    }
  /* what the block path declines */
  for (int m = 0; m < 3; m++)
    {
      fct_rti_fit_opts_t o;
      fct_rti_fit_opts_default (&o);
      o.use_mask = m == 1;
      o.eval_lights = m == 2 ? 4 : 0;
      fct_rti_fit_t *fit;
      REQUIRE (fct_rti_fit_new (&o, &fit, &err) == 0);
      fct_strip_sink_t s = fct_rti_fit_sink (fit);
      REQUIRE (s.begin (s.ctx, W, H, K, lights, &err) == 0);
      fct_strip_t st = { W, H, 0, 16, K, stack, lights, NULL, NULL, NULL };
      int take = s.blocks_begin (s.ctx, &st, 2, m == 0 ? 8 : 16, &err);
      CHECK_MSG (take == 0, "blocks_begin took the blocks (%d) with %s", take,
                 m == 0 ? "8 lanes" : m == 1 ? "the mask" : "the leave-one-out");
      fct_rti_fit_destroy (&fit);
    }
}

static void
test_misuse (const float *stack)
{
  fct_rti_fit_opts_t o;
  fct_rti_fit_opts_default (&o);
  fct_rti_fit_t *fit;
  fct_err_t err;
  o.hsh_order = 4;
  fct_err_clear (&err);
  CHECK (fct_rti_fit_new (&o, &fit, &err) < 0 && strstr (err.msg, "order"));
  fct_rti_fit_opts_default (&o);
  o.web = false;
  fct_err_clear (&err);
  REQUIRE (fct_rti_fit_new (&o, &fit, &err) == 0);
  fct_strip_sink_t s = fct_rti_fit_sink (fit);
  fct_err_clear (&err);
  CHECK (s.begin (s.ctx, W, H, 5, lights, &err) < 0 && strstr (err.msg, "lights"));
  fct_err_clear (&err);
  REQUIRE (s.begin (s.ctx, W, H, K, lights, &err) == 0);
  float *rgb = malloc (sizeof (float) * K * 3 * 8 * W);
  cut (stack, K * 3, 8, 8, rgb);
  fct_strip_t st = { W, H, 8, 8, K, rgb, lights, NULL, NULL, NULL }; /* skips rows 0..7 */
  fct_err_clear (&err);
  CHECK (s.strip (s.ctx, &st, NULL, &err) < 0 && strstr (err.msg, "order"));
  fct_err_clear (&err);
  CHECK (s.end (s.ctx, tmpdir, &err) < 0 && strstr (err.msg, "rows"));
  char p[600];
  snprintf (p, sizeof p, "%s/tile.rti", tmpdir);
  CHECK (!fct_is_file (p)); /* nothing that looks complete */
  free (rgb);
  fct_rti_fit_destroy (&fit);
}

int
main (void)
{
  snprintf (tmpdir, sizeof tmpdir, "/tmp/test_rti_fit_%d", (int)getpid ());
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_mkdir_p (tmpdir, &err) == 0);
  make_lights ();
  float *stack = render ();
  fct_pool_t *pool;
  REQUIRE (fct_pool_new (2, &pool, &err) == 0);
  test_fit_files (stack, pool);
  test_mask (stack, pool);
  test_per_pixel (stack, pool);
  test_many_threads (stack, pool);
  test_temp_kinds (stack, pool);
  test_blocks (stack, pool);
  test_eval (stack, pool);
  test_misuse (stack);
  fct_pool_destroy (&pool);
  free (stack);
  fct_err_clear (&err);
  fct_rm_rf (tmpdir, &err);
  return fct_check_done ();
}
