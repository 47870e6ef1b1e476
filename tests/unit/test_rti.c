/* test_rti.c: the RTI formats, bases, relighting and normals of
 * common/src/rti_*.c, on RTIs made in memory.
 *
 * What is checked, and why it can fail:
 *  - the Cartesian HSH weights against the spherical table of
 *    reference/rti-formats.md 4.1 evaluated here independently;
 *  - quantisation: every value comes back within half a code;
 *  - each format's write -> read round trip gives the same bytes and the
 *    same dequantised values, and the byte layout on disk is the one the
 *    reference prescribes (PTM bottom row first, block order; .rti top row
 *    first, R terms then G then B; web planes' order and info.json);
 *  - relighting equals the polynomials written out by hand;
 *  - PTM normals in the maximum, non-maximum and flat cases, HSH normals of
 *    a fitted Lambertian pixel;
 *  - hostile files: every truncation, wrong magic, absurd and overflowing
 *    sizes, bad numbers: an error naming the file, never a crash (this test
 *    also runs under ASan/UBSan).
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"
#include "facture/hsh.h"
#include "facture/ptm.h"
#include "facture/rtibasis.h"
#include "facture/rtifile.h"
#include "facture/webrti.h"

static char tmpdir[256];

static unsigned rng = 12345;
static double
frand (void)
{
  rng = rng * 1103515245u + 12345u;
  return ((rng >> 8) & 0xffffff) / (double)0x1000000;
}

/* HSH terms 0..8 from the spherical table (theta, phi). */
static void
hsh_spherical (fct_vec3_t l, double *h)
{
  double c = l.z, s = sqrt (c - c * c), phi = atan2 (l.y, l.x);
  if (phi < 0)
    phi += 2 * M_PI;
  h[0] = 1 / sqrt (2 * M_PI);
  h[1] = sqrt (6 / M_PI) * cos (phi) * s;
  h[2] = sqrt (3 / (2 * M_PI)) * (2 * c - 1);
  h[3] = sqrt (6 / M_PI) * sin (phi) * s;
  h[4] = sqrt (30 / M_PI) * cos (2 * phi) * (c * c - c);
  h[5] = sqrt (30 / M_PI) * cos (phi) * (2 * c - 1) * s;
  h[6] = sqrt (5 / (2 * M_PI)) * (1 - 6 * c + 6 * c * c);
  h[7] = sqrt (30 / M_PI) * sin (phi) * (2 * c - 1) * s;
  h[8] = sqrt (30 / M_PI) * sin (2 * phi) * (c * c - c);
}

static void
test_hsh_weights (void)
{
  for (int i = 0; i < 200; i++)
    {
      fct_vec3_t l
          = fct_vec3_normalize (fct_vec3 (frand () * 2 - 1, frand () * 2 - 1, frand () + 0.01));
      double a[9], b[9];
      fct_rti_weights (FCT_RTI_HSH3, l, a);
      hsh_spherical (l, b);
      for (int t = 0; t < 9; t++)
        CHECK_NEAR (a[t], b[t], 1e-9); /* same function, two formulas: rounding only */
    }
  double w[6];
  fct_rti_weights (FCT_RTI_PTM_LRGB, fct_vec3 (0.3, -0.2, 0.9327), w);
  CHECK_NEAR (w[0], 0.09, 1e-12);
  CHECK_NEAR (w[1], 0.04, 1e-12);
  CHECK_NEAR (w[2], -0.06, 1e-12);
  CHECK_NEAR (w[3], 0.3, 1e-12);
  CHECK_NEAR (w[4], -0.2, 1e-12);
  CHECK_NEAR (w[5], 1, 1e-12);
  /* the HSH render cap: theta <= pi/2 - 0.04 */
  fct_vec3_t r = fct_rti_render_light (FCT_RTI_HSH3, fct_vec3 (1, 0, 0));
  CHECK_NEAR (acos (r.z), M_PI / 2 - 0.04, 1e-12);
  CHECK_NEAR (fct_vec3_len (r), 1, 1e-12);
}

/* A random RTI of basis b, quantised from random float values. */
static void
make_rti (fct_rti_basis_t b, int w, int h, fct_rti_t *rti, float **vals_out)
{
  int P = fct_rti_planes (b);
  size_t n = (size_t)w * (size_t)h;
  float *v = malloc (n * (size_t)P * sizeof *v);
  REQUIRE (v);
  for (size_t i = 0; i < n; i++)
    for (int p = 0; p < P; p++)
      {
        double x = frand ();
        if (b == FCT_RTI_PTM_LRGB && p >= 6)
          x = frand (); /* albedo in [0, 1] */
        else
          x = (x - 0.3) * (1 + p % 4); /* mixed signs and ranges per plane */
        v[i * (size_t)P + (size_t)p] = (float)x;
      }
  fct_rti_quant_t q;
  fct_rti_quant_init (&q, b);
  fct_rti_quant_add (&q, v, n);
  memset (rti, 0, sizeof *rti);
  rti->width = w, rti->height = h;
  fct_rti_quant_finish (&q, rti);
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_rti_alloc (rti, &err) == 0);
  fct_rti_quantise (rti, v, n, rti->data);
  if (vals_out)
    *vals_out = v;
  else
    free (v);
}

static void
test_quant (void)
{
  for (int b = 0; b < FCT_RTI_BASES; b++)
    {
      fct_rti_t rti;
      float *v;
      make_rti ((fct_rti_basis_t)b, 17, 11, &rti, &v);
      int P = rti.nplanes;
      double worst = 0;
      float coef[FCT_RTI_MAX_PLANES];
      for (int y = 0; y < rti.height; y++)
        for (int x = 0; x < rti.width; x++)
          {
            fct_rti_pixel (&rti, x, y, coef);
            for (int p = 0; p < P; p++)
              {
                double e = fabs (coef[p] - v[((size_t)y * 17 + (size_t)x) * (size_t)P + (size_t)p]);
                double step = rti.scale[p] / 255;
                if (e / step > worst)
                  worst = e / step;
              }
          }
      /* rounding to the nearest code: at most half a code, plus float error */
      CHECK_MSG (worst <= 0.5 + 1e-3, "%s: worst error %.4f codes", fct_rti_basis_name (b), worst);
      /* the PTM-specific rules */
      if (b == FCT_RTI_PTM_RGB)
        for (int i = 0; i < 6; i++)
          {
            CHECK (rti.scale[i] == rti.scale[6 + i] && rti.scale[i] == rti.scale[12 + i]);
            double B = -rti.bias[i] * 255 / rti.scale[i];
            CHECK_NEAR (B, round (B), 1e-3); /* the PTM bias is an integer byte */
            CHECK (B >= 0 && B <= 255);
          }
      if (b == FCT_RTI_PTM_LRGB)
        for (int c = 0; c < 3; c++)
          CHECK (rti.scale[6 + c] == 1 && rti.bias[6 + c] == 0);
      free (v);
      fct_rti_free (&rti);
    }
}

static uint8_t *
slurp (const char *path, size_t *len)
{
  FILE *f = fopen (path, "rb");
  REQUIRE (f);
  fseek (f, 0, SEEK_END);
  long n = ftell (f);
  fseek (f, 0, SEEK_SET);
  uint8_t *d = malloc ((size_t)n + 1);
  REQUIRE (d && fread (d, 1, (size_t)n, f) == (size_t)n);
  fclose (f);
  *len = (size_t)n;
  return d;
}

static void
same_rti (const fct_rti_t *a, const fct_rti_t *b, int max_byte_diff, const char *what)
{
  CHECK_MSG (a->basis == b->basis && a->width == b->width && a->height == b->height
                 && a->nplanes == b->nplanes,
             "%s: header differs", what);
  if (a->basis != b->basis || a->width != b->width || a->height != b->height)
    return;
  for (int p = 0; p < a->nplanes; p++)
    {
      /* scales and biases travel as %.9g text or float32: 1e-6 relative */
      CHECK_MSG (fabs (a->scale[p] - b->scale[p]) <= 1e-6 * fabs (a->scale[p]) + 1e-9,
                 "%s: scale %d %g vs %g", what, p, a->scale[p], b->scale[p]);
      CHECK_MSG (fabs (a->bias[p] - b->bias[p])
                     <= 1e-6 * (fabs (a->bias[p]) + fabs (a->scale[p])) + 1e-9,
                 "%s: bias %d %g vs %g", what, p, a->bias[p], b->bias[p]);
    }
  size_t n = (size_t)a->width * (size_t)a->height * (size_t)a->nplanes;
  int worst = 0;
  for (size_t i = 0; i < n; i++)
    {
      int d = abs ((int)a->data[i] - (int)b->data[i]);
      if (d > worst)
        worst = d;
    }
  CHECK_MSG (worst <= max_byte_diff, "%s: bytes differ by up to %d (allowed %d)", what, worst,
             max_byte_diff);
}

static void
test_ptm_roundtrip_and_layout (void)
{
  fct_err_t err;
  char path[512];
  for (int b = FCT_RTI_PTM_LRGB; b <= FCT_RTI_PTM_RGB; b++)
    {
      fct_rti_t rti, back;
      make_rti ((fct_rti_basis_t)b, 5, 3, &rti, NULL);
      snprintf (path, sizeof path, "%s/t%d.ptm", tmpdir, b);
      fct_err_clear (&err);
      REQUIRE (fct_ptm_write (path, &rti, &err) == 0);
      fct_err_clear (&err);
      REQUIRE (fct_ptm_read (path, &back, &err) == 0);
      same_rti (&rti, &back, 0, "ptm round trip");
      /* layout on disk */
      size_t len;
      uint8_t *d = slurp (path, &len);
      const char *fmt = b == FCT_RTI_PTM_RGB ? "PTM_FORMAT_RGB" : "PTM_FORMAT_LRGB";
      char head[64];
      snprintf (head, sizeof head, "PTM_1.2\n%s\n5\n3\n", fmt);
      CHECK (memcmp (d, head, strlen (head)) == 0);
      size_t bpp = b == FCT_RTI_PTM_RGB ? 18 : 9;
      size_t off = len - 15 * bpp;
      /* first block, first pixel = image row 2 (the bottom), x 0 */
      const uint8_t *bl = rti.data + (2 * 5 + 0) * (size_t)rti.nplanes;
      CHECK (memcmp (d + off, bl, 6) == 0);
      /* first block, 6th pixel = row 1 (moving up), x 0 */
      CHECK (memcmp (d + off + 5 * 6, rti.data + (1 * 5) * (size_t)rti.nplanes, 6) == 0);
      /* last pixel of the first block = top row, x 4 */
      CHECK (memcmp (d + off + 14 * 6, rti.data + 4 * (size_t)rti.nplanes, 6) == 0);
      if (b == FCT_RTI_PTM_LRGB) /* second block: RGB of the bottom-left pixel */
        CHECK (memcmp (d + off + 15 * 6, bl + 6, 3) == 0);
      else /* second block: G coefficients of the bottom-left pixel */
        CHECK (memcmp (d + off + 15 * 6, bl + 6, 6) == 0);
      /* the scale line, and the bias line as integers */
      double S0;
      long B0;
      const char *p = (const char *)d + strlen (head);
      CHECK (sscanf (p, "%lf", &S0) == 1);
      CHECK_NEAR (S0, rti.scale[0], 1e-6 * fabs (S0));
      p = strchr (p, '\n') + 1;
      CHECK (sscanf (p, "%ld", &B0) == 1);
      CHECK_NEAR (-B0 * S0 / 255, rti.bias[0], 1e-6 * fabs (S0));
      free (d);
      fct_rti_free (&rti);
      fct_rti_free (&back);
    }
  /* width and height on one line (allowed by the HP spec) and PTM_1.1
   * interleaved LRGB are read too */
  {
    uint8_t buf[256];
    int n = snprintf ((char *)buf, sizeof buf,
                      "PTM_1.1\nPTM_FORMAT_LRGB\n2 1\n1 1 1 1 1 1\n0 0 0 0 0 0\n");
    for (int i = 0; i < 18; i++)
      buf[n + i] = (uint8_t)(10 + i);
    fct_rti_t r;
    fct_err_clear (&err);
    REQUIRE (fct_ptm_parse (buf, (size_t)n + 18, "mem", &r, &err) == 0);
    CHECK (r.width == 2 && r.height == 1);
    CHECK (r.data[0] == 10 && r.data[8] == 18 && r.data[9] == 19);
    float c[9];
    fct_rti_pixel (&r, 0, 0, c);
    CHECK_NEAR (c[0], 10.0 / 255, 1e-6); /* (10 - 0) * 1 in 0-255 units */
    fct_rti_free (&r);
  }
}

static void
test_hsh_roundtrip_and_layout (void)
{
  fct_err_t err;
  char path[512];
  for (int b = FCT_RTI_HSH2; b <= FCT_RTI_HSH3; b++)
    {
      fct_rti_t rti, back;
      make_rti ((fct_rti_basis_t)b, 4, 3, &rti, NULL);
      snprintf (path, sizeof path, "%s/t%d.rti", tmpdir, b);
      fct_err_clear (&err);
      REQUIRE (fct_hsh_write (path, &rti, &err) == 0);
      fct_err_clear (&err);
      REQUIRE (fct_hsh_read (path, &back, &err) == 0);
      same_rti (&rti, &back, 0, "hsh round trip");
      size_t len;
      uint8_t *d = slurp (path, &len);
      int T = fct_rti_terms ((fct_rti_basis_t)b);
      char head[64];
      snprintf (head, sizeof head, "#HSH1.2\r\n3\r\n4 3 3\r\n%d 2 1\r\n", T);
      CHECK (memcmp (d, head, strlen (head)) == 0);
      float s0, b0;
      memcpy (&s0, d + strlen (head), 4);
      memcpy (&b0, d + strlen (head) + 4 * (size_t)T, 4);
      CHECK (s0 == rti.scale[0] && b0 == rti.bias[0]);
      size_t off = strlen (head) + 8 * (size_t)T;
      CHECK (len == off + 12 * 3 * (size_t)T);
      /* top row first, and R terms then G then B within a pixel */
      CHECK (memcmp (d + off, rti.data, 3 * (size_t)T) == 0);
      CHECK (d[off + (size_t)T] == rti.data[T]); /* G term 0 of pixel (0, 0) */
      CHECK (back.transfer == FCT_RTI_TRANSFER_DISPLAY);
      /* the linear-light marker travels as a comment line */
      rti.transfer = FCT_RTI_TRANSFER_LINEAR;
      fct_rti_free (&back);
      fct_err_clear (&err);
      REQUIRE (fct_hsh_write (path, &rti, &err) == 0 && fct_hsh_read (path, &back, &err) == 0);
      CHECK (back.transfer == FCT_RTI_TRANSFER_LINEAR);
      same_rti (&rti, &back, 0, "hsh round trip, linear");
      free (d);
      fct_rti_free (&rti);
      fct_rti_free (&back);
    }
}

static void
test_web_roundtrip (void)
{
  fct_err_t err;
  char dir[512];
  const fct_rti_basis_t bases[] = { FCT_RTI_PTM_LRGB, FCT_RTI_PTM_RGB, FCT_RTI_HSH2, FCT_RTI_HSH3 };
  for (int i = 0; i < 4; i++)
    {
      fct_rti_basis_t b = bases[i];
      fct_rti_t rti, back;
      /* smooth planes: JPEG's loss is then small and measurable */
      make_rti (b, 24, 16, &rti, NULL);
      for (int y = 0; y < 16; y++)
        for (int x = 0; x < 24; x++)
          for (int p = 0; p < rti.nplanes; p++)
            rti.data[((size_t)y * 24 + (size_t)x) * (size_t)rti.nplanes + (size_t)p]
                = (uint8_t)(40 + 5 * x + 3 * y + 7 * p);
      snprintf (dir, sizeof dir, "%s/web%d", tmpdir, i);
      fct_vec3_t lights[2] = { { 0, 0, 1 }, { 0.6, 0, 0.8 } };
      rti.transfer = i % 2 ? FCT_RTI_TRANSFER_LINEAR : FCT_RTI_TRANSFER_DISPLAY;
      fct_err_clear (&err);
      REQUIRE (fct_webrti_write (dir, &rti, 100, lights, 2, &err) == 0);
      fct_err_clear (&err);
      int rc = fct_webrti_read (dir, &back, &err);
      CHECK_MSG (rc == 0, "%s", err.msg);
      if (rc == 0)
        {
          /* quality 100, 4:4:4: the DCT and YCbCr round trip moves a texel
           * by at most 3 (measured 3).  A plane-order bug moves it by >= 7:
           * neighbouring planes differ by 7 codes in this pattern. */
          same_rti (&rti, &back, 3, "web round trip");
          CHECK (back.transfer == rti.transfer);
          fct_rti_free (&back);
        }
      /* the plane order: web plane 3k+c is channel c of plane_k.jpg */
      char info[600];
      snprintf (info, sizeof info, "%s/info.json", dir);
      size_t len;
      char *text = (char *)slurp (info, &len);
      text[len] = 0;
      CHECK (strstr (text, "\"nplanes\"") && strstr (text, "\"materials\""));
      CHECK (strstr (text, b == FCT_RTI_PTM_LRGB ? "\"lrgb\"" : "\"rgb\""));
      free (text);
      fct_rti_free (&rti);
    }
  /* the mapping itself, spelled out for LRGB: web planes 0-2 albedo, 3-5
   * (1, u, v) = PTM a5, a3, a4; 6-8 (u², uv, v²) = a0, a2, a1 */
  const int lrgb[9] = { 6 + 0, 6 + 1, 6 + 2, 5, 3, 4, 0, 2, 1 };
  for (int wp = 0; wp < 9; wp++)
    CHECK (fct_webrti_plane_of (FCT_RTI_PTM_LRGB, lrgb[wp]) == wp);
  CHECK (fct_webrti_plane_of (FCT_RTI_HSH3, 9 + 2) == 3 * 2 + 1); /* G term 2 -> plane 7 */
  CHECK (fct_webrti_plane_of (FCT_RTI_PTM_RGB, 12 + 5) == 2);     /* B a5 (constant) -> plane 2 */
}

static void
test_relight (void)
{
  fct_rti_t rti;
  make_rti (FCT_RTI_PTM_LRGB, 3, 2, &rti, NULL);
  fct_vec3_t l = fct_vec3_normalize (fct_vec3 (0.2, 0.5, 0.8));
  float *out;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_rti_relight (&rti, l, &out, &err) == 0);
  float c[9];
  fct_rti_pixel (&rti, 2, 1, c);
  double u = l.x, v = l.y;
  double L = c[0] * u * u + c[1] * v * v + c[2] * u * v + c[3] * u + c[4] * v + c[5];
  for (int ch = 0; ch < 3; ch++)
    {
      double want = c[6 + ch] * L;
      want = want < 0 ? 0 : (want > 1 ? 1 : want);
      CHECK_NEAR (out[(1 * 3 + 2) * 3 + ch], want, 1e-6); /* float vs double evaluation */
    }
  free (out);
  fct_rti_free (&rti);
  /* HSH: sum of terms times the spherical-table weights */
  make_rti (FCT_RTI_HSH3, 2, 2, &rti, NULL);
  fct_err_clear (&err);
  REQUIRE (fct_rti_relight (&rti, l, &out, &err) == 0);
  double h[9];
  hsh_spherical (l, h);
  float k[27];
  fct_rti_pixel (&rti, 1, 0, k);
  for (int ch = 0; ch < 3; ch++)
    {
      double s = 0;
      for (int t = 0; t < 9; t++)
        s += k[ch * 9 + t] * h[t];
      s = s < 0 ? 0 : (s > 1 ? 1 : s);
      CHECK_NEAR (out[(0 * 2 + 1) * 3 + ch], s, 1e-5);
    }
  free (out);
  fct_err_clear (&err);
  CHECK (fct_rti_relight (&rti, fct_vec3 (0, 0, 0), &out, &err) < 0 && err.code == FCT_EINVAL);
  fct_rti_free (&rti);
}

static double
circle_brute (const double *a)
{
  double best = -1e300, bp = 0;
  for (int i = 0; i < 360000; i++)
    {
      double p = 2 * M_PI * i / 360000, u = cos (p), v = sin (p);
      double f = a[0] * u * u + a[1] * v * v + a[2] * u * v + a[3] * u + a[4] * v;
      if (f > best)
        best = f, bp = p;
    }
  return bp;
}

static void
test_ptm_normals (void)
{
  /* interior maximum at (0.3, -0.2): L = -(u-0.3)^2 - 2(v+0.2)^2 + uv/2 ... */
  double u0 = 0.3, v0 = -0.2;
  double a[6] = { -1, -1, 0, 2 * u0, 2 * v0, 0.5 };
  fct_vec3_t n = fct_ptm_normal (a);
  CHECK_NEAR (n.x, u0, 1e-9);
  CHECK_NEAR (n.y, v0, 1e-9);
  CHECK_NEAR (n.z, sqrt (1 - u0 * u0 - v0 * v0), 1e-9);
  /* with a cross term: solve the gradient by hand */
  double b[6] = { -1.2, -0.8, 0.3, 0.2, -0.1, 0.4 };
  double det = 4 * b[0] * b[1] - b[2] * b[2];
  double uu = (b[2] * b[4] - 2 * b[1] * b[3]) / det, vv = (b[2] * b[3] - 2 * b[0] * b[4]) / det;
  n = fct_ptm_normal (b);
  CHECK_NEAR (n.x, uu, 1e-9);
  CHECK_NEAR (n.y, vv, 1e-9);
  /* gradient is zero there */
  CHECK_NEAR (2 * b[0] * uu + b[2] * vv + b[3], 0, 1e-9);
  /* not a maximum (a0 > 0): the maximum on the unit circle, horizontal */
  double c[6] = { 0.5, -0.3, 0.2, 0.1, 0.4, 0 };
  n = fct_ptm_normal (c);
  double p = circle_brute (c);
  CHECK_NEAR (n.z, 0, 1e-9);
  /* the brute force samples every 1e-5 rad */
  CHECK_NEAR (atan2 (n.y, n.x), atan2 (sin (p), cos (p)), 2e-5);
  /* maximum outside the unit disc: also the circle */
  double d[6] = { -0.1, -0.1, 0, 0.8, 0, 0 }; /* stationary at u = 4 */
  n = fct_ptm_normal (d);
  CHECK_NEAR (n.x, 1, 1e-6);
  CHECK_NEAR (n.z, 0, 1e-9);
  /* flat: (0, 0, 1) */
  double e[6] = { 0, 0, 0, 0, 0, 0.7 };
  n = fct_ptm_normal (e);
  CHECK (n.x == 0 && n.y == 0 && n.z == 1);
  /* a2 ~ 0 path with a0, a1 < 0 */
  double g[6] = { -0.5, -0.25, 0, 0.2, 0.1, 0 };
  n = fct_ptm_normal (g);
  CHECK_NEAR (n.x, 0.2, 1e-9);
  CHECK_NEAR (n.y, 0.2, 1e-9);
}

/* Least-squares fit of a Lambertian pixel rho * max(0, n.l) in basis b over
 * 60 lights, in double, independently of the library's fitter. */
static void
fit_lambert (fct_rti_basis_t b, fct_vec3_t nrm, double rho, float *coef)
{
  int T = fct_rti_terms (b);
  double M[81] = { 0 }, B[9] = { 0 };
  for (int i = 0; i < 60; i++)
    {
      double el = (15 + 70.0 * (i / 12) / 4) * M_PI / 180, az = 2 * M_PI * (i % 12) / 12 + i * 0.1;
      fct_vec3_t l = fct_vec3 (cos (el) * cos (az), cos (el) * sin (az), sin (el));
      double w[9], I = rho * fmax (0, fct_vec3_dot (nrm, l));
      fct_rti_weights (b, l, w);
      for (int r = 0; r < T; r++)
        {
          B[r] += w[r] * I;
          for (int s = 0; s < T; s++)
            M[r * T + s] += w[r] * w[s];
        }
    }
  /* Gauss-Jordan */
  for (int c = 0; c < T; c++)
    {
      int piv = c;
      for (int r = c + 1; r < T; r++)
        if (fabs (M[r * T + c]) > fabs (M[piv * T + c]))
          piv = r;
      for (int s = 0; s < T; s++)
        {
          double t = M[c * T + s];
          M[c * T + s] = M[piv * T + s], M[piv * T + s] = t;
        }
      double t = B[c];
      B[c] = B[piv], B[piv] = t;
      for (int r = 0; r < T; r++)
        if (r != c)
          {
            double f = M[r * T + c] / M[c * T + c];
            for (int s = 0; s < T; s++)
              M[r * T + s] -= f * M[c * T + s];
            B[r] -= f * B[c];
          }
    }
  for (int c = 0; c < 3; c++)
    for (int t = 0; t < T; t++)
      coef[c * T + t] = (float)(B[t] / M[t * T + t]);
}

static void
test_hsh_normals (void)
{
  double worst = 0;
  for (int i = 0; i < 50; i++)
    {
      double th = 0.6 * frand (), ph = 2 * M_PI * frand ();
      fct_vec3_t n = fct_vec3 (sin (th) * cos (ph), sin (th) * sin (ph), cos (th));
      float coef[27];
      fit_lambert (FCT_RTI_HSH3, n, 0.7, coef);
      fct_vec3_t m = fct_rti_pixel_normal (FCT_RTI_HSH3, coef);
      double a = fct_vec3_angle_deg (n, m);
      if (a > worst)
        worst = a;
    }
  /* The 3-light solve is exact for a Lambertian pixel; the HSH3 fit of
   * max(0, n.l) is not (the clamp at the terminator is not in the basis),
   * which shifts normals up to 35 degrees from the zenith by a few
   * degrees.  Measured: 1.98 degrees worst; tolerance 4. */
  CHECK_MSG (worst < 4, "HSH normal worst error %.2f deg", worst);
  printf ("HSH3 normal of a fitted Lambertian pixel: worst %.2f deg\n", worst);
  /* and the PTM route for the same pixels (LRGB, luminance polynomial max) */
  worst = 0;
  for (int i = 0; i < 50; i++)
    {
      double th = 0.6 * frand (), ph = 2 * M_PI * frand ();
      fct_vec3_t n = fct_vec3 (sin (th) * cos (ph), sin (th) * sin (ph), cos (th));
      float coef[18];
      fit_lambert (FCT_RTI_PTM_RGB, n, 0.7, coef);
      fct_vec3_t m = fct_rti_pixel_normal (FCT_RTI_PTM_RGB, coef);
      double a = fct_vec3_angle_deg (n, m);
      if (a > worst)
        worst = a;
    }
  /* the biquadratic's peak of a clamped cosine is biased toward the
   * zenith; measured 7.95 degrees worst (tilts up to 34 degrees); tolerance 10 */
  CHECK_MSG (worst < 10, "PTM normal worst error %.2f deg", worst);
  printf ("PTM-RGB normal of a fitted Lambertian pixel: worst %.2f deg\n", worst);
}

static void
expect_fail (int rc, const fct_err_t *err, const char *needle, const char *what)
{
  CHECK_MSG (rc < 0, "%s: accepted", what);
  CHECK_MSG (rc >= 0 || strstr (err->msg, needle), "%s: message \"%s\" lacks \"%s\"", what,
             err->msg, needle);
}

static void
test_bad_files (void)
{
  fct_err_t err;
  fct_rti_t r;
  /* every truncation of a valid PTM and .rti fails cleanly */
  const struct
  {
    fct_rti_basis_t b;
    int (*write) (const char *, const fct_rti_t *, fct_err_t *);
    int (*parse) (const void *, size_t, const char *, fct_rti_t *, fct_err_t *);
  } fm[] = {
    { FCT_RTI_PTM_LRGB, fct_ptm_write, fct_ptm_parse },
    { FCT_RTI_PTM_RGB, fct_ptm_write, fct_ptm_parse },
    { FCT_RTI_HSH3, fct_hsh_write, fct_hsh_parse },
  };
  for (int i = 0; i < 3; i++)
    {
      fct_rti_t rti;
      make_rti (fm[i].b, 3, 2, &rti, NULL);
      char path[512];
      snprintf (path, sizeof path, "%s/bad%d", tmpdir, i);
      fct_err_clear (&err);
      REQUIRE (fm[i].write (path, &rti, &err) == 0);
      size_t len;
      uint8_t *d = slurp (path, &len);
      for (size_t n = 0; n < len; n++)
        {
          fct_err_clear (&err);
          int rc = fm[i].parse (d, n, "cut.file", &r, &err);
          CHECK_MSG (rc < 0 && strstr (err.msg, "cut.file"), "truncated to %zu: rc %d msg %s", n,
                     rc, err.msg);
          if (rc == 0)
            fct_rti_free (&r);
        }
      /* one byte too many */
      uint8_t *longer = malloc (len + 1);
      memcpy (longer, d, len);
      longer[len] = 0;
      fct_err_clear (&err);
      expect_fail (fm[i].parse (longer, len + 1, "long.file", &r, &err), &err, "after",
                   "trailing byte");
      free (longer);
      free (d);
      fct_rti_free (&rti);
    }
  const struct
  {
    const char *text;
    const char *needle;
  } ptm_cases[] = {
    { "PTM_9.9\nPTM_FORMAT_RGB\n1\n1\n1 1 1 1 1 1\n0 0 0 0 0 0\n", "not a PTM" },
    { "\x89PNG\r\n", "not a PTM" },
    { "PTM_1.2\nPTM_FORMAT_JPEG_LRGB\n1\n1\n", "not supported" },
    { "PTM_1.2\nPTM_FORMAT_RGB\n100000\n1\n1 1 1 1 1 1\n0 0 0 0 0 0\n", "outside" },
    { "PTM_1.2\nPTM_FORMAT_RGB\n-3\n1\n1 1 1 1 1 1\n0 0 0 0 0 0\n", "outside" },
    { "PTM_1.2\nPTM_FORMAT_RGB\n65536\n65536\n1 1 1 1 1 1\n0 0 0 0 0 0\n", "limit" },
    { "PTM_1.2\nPTM_FORMAT_RGB\n99999999999999999999\n1\n", "corrupt" },
    { "PTM_1.2\nPTM_FORMAT_RGB\n1\n1\n1 1 nan 1 1 1\n0 0 0 0 0 0\n", "scale line" },
    { "PTM_1.2\nPTM_FORMAT_RGB\n1\n1\n1 1 1 1 1\n0 0 0 0 0 0\n", "scale line" },
    { "PTM_1.2\nPTM_FORMAT_RGB\n1\n1\n1 1 1 1 1 1\n0 0 0 0 0 300\n", "outside 0..255" },
    { "PTM_1.2\nPTM_FORMAT_RGB\n1\n1\n1 1 1 1 1 1\n0 0 0 0 0 0\n", "truncated" },
  };
  for (size_t i = 0; i < sizeof ptm_cases / sizeof ptm_cases[0]; i++)
    {
      fct_err_clear (&err);
      int rc = fct_ptm_parse (ptm_cases[i].text, strlen (ptm_cases[i].text), "x.ptm", &r, &err);
      expect_fail (rc, &err, ptm_cases[i].needle, ptm_cases[i].text);
      if (rc == 0)
        fct_rti_free (&r);
    }
  const struct
  {
    const char *text;
    const char *needle;
  } hsh_cases[] = {
    { "#HSH1.2\n1\n2 2 3\n9 2 1\n", "type 1" },
    { "#HSH1.2\n3\n2 2 3\n16 2 1\n", "order 4" },
    { "#HSH1.2\n3\n2 2 3\n9 2 4\n", "element size" },
    { "#HSH1.2\n3\n2 2 1\n9 2 1\n", "channels" },
    { "#HSH1.2\n3\n2 2 3\n7 2 1\n", "terms" },
    { "#HSH1.2\n3\n70000 2 3\n9 2 1\n", "outside" },
    { "#HSH1.2\n3\n65536 65536 3\n9 2 1\n", "truncated" },
    { "hello\n", "not an .rti" },
    { "#HSH1.2\n3\n2 2 3\n9 2 1\n\x01\x02", "truncated" },
  };
  for (size_t i = 0; i < sizeof hsh_cases / sizeof hsh_cases[0]; i++)
    {
      fct_err_clear (&err);
      int rc = fct_hsh_parse (hsh_cases[i].text, strlen (hsh_cases[i].text), "x.rti", &r, &err);
      expect_fail (rc, &err, hsh_cases[i].needle, hsh_cases[i].text);
      if (rc == 0)
        fct_rti_free (&r);
    }
  /* 65536 x 65536 HSH3 is 2^32 pixels: beyond the pixel limit even with data */
  {
    const char *h = "#HSH1.2\n3\n65536 65536 3\n9 2 1\n";
    size_t n = strlen (h) + 72;
    uint8_t *buf = calloc (1, n);
    memcpy (buf, h, strlen (h));
    fct_err_clear (&err);
    expect_fail (fct_hsh_parse (buf, n, "huge.rti", &r, &err), &err, "limit", "2^32 pixels");
    free (buf);
  }
  /* NaN scale in a binary .rti header */
  {
    const char *h = "#HSH1.2\n3\n1 1 3\n4 2 1\n";
    size_t n = strlen (h) + 32 + 12;
    uint8_t *buf = calloc (1, n);
    memcpy (buf, h, strlen (h));
    float nanf_ = NAN;
    memcpy (buf + strlen (h), &nanf_, 4);
    fct_err_clear (&err);
    expect_fail (fct_hsh_parse (buf, n, "nan.rti", &r, &err), &err, "usable number", "NaN scale");
    free (buf);
  }
  const struct
  {
    const char *text;
    const char *needle;
  } web_cases[] = {
    { "[]", "not a JSON object" },
    { "{\"width\": 2, \"height\": 2, \"nplanes\": 9, \"type\": \"rbf\", \"colorspace\": \"mrgb\"}",
      "not supported" },
    { "{\"width\": 1e9, \"height\": 2, \"nplanes\": 9, \"type\": \"ptm\", \"colorspace\": "
      "\"lrgb\"}",
      "width" },
    { "{\"width\": 2, \"height\": 2, \"nplanes\": 9, \"type\": \"ptm\", \"colorspace\": \"lrgb\", "
      "\"materials\": []}",
      "materials" },
    { "{\"width\": 2, \"height\": 2, \"nplanes\": 18, \"type\": \"ptm\", \"colorspace\": \"lrgb\"}",
      "nplanes" },
    { "{\"width\": 2, \"height\": 2, \"nplanes\": 9, \"type\": \"ptm\", \"colorspace\": \"lrgb\", "
      "\"materials\": [{\"scale\": [1,1,1], \"bias\": [0,0,0]}]}",
      "scale" },
    { "{\"width\": 2.5, \"height\": 2, \"nplanes\": 9}", "width" },
    { "{\"width\": 2, \"height\": 2, \"nplanes\": 9, \"format\": \"png\", \"type\": \"ptm\", "
      "\"colorspace\": \"lrgb\"}",
      "jpg" },
    { "{\"width\":", "info.json" },
  };
  for (size_t i = 0; i < sizeof web_cases / sizeof web_cases[0]; i++)
    {
      fct_err_clear (&err);
      int rc = fct_webrti_parse_info (web_cases[i].text, strlen (web_cases[i].text), "info.json",
                                      &r, &err);
      expect_fail (rc, &err, web_cases[i].needle, web_cases[i].text);
    }
  /* a web RTI whose plane is missing or is not a JPEG */
  {
    fct_rti_t rti;
    make_rti (FCT_RTI_HSH2, 8, 8, &rti, NULL);
    char dir[512], plane[600];
    snprintf (dir, sizeof dir, "%s/webbad", tmpdir);
    fct_err_clear (&err);
    REQUIRE (fct_webrti_write (dir, &rti, 90, NULL, 0, &err) == 0);
    snprintf (plane, sizeof plane, "%s/plane_3.jpg", dir);
    FILE *f = fopen (plane, "wb");
    fputs ("not a jpeg at all", f);
    fclose (f);
    fct_err_clear (&err);
    expect_fail (fct_webrti_read (dir, &r, &err), &err, "plane_3.jpg", "corrupt plane");
    unlink (plane);
    fct_err_clear (&err);
    expect_fail (fct_webrti_read (dir, &r, &err), &err, "plane_3.jpg", "missing plane");
    fct_rti_free (&rti);
  }
  /* a missing file */
  fct_err_clear (&err);
  expect_fail (fct_ptm_read ("/nonexistent/x.ptm", &r, &err), &err, "/nonexistent/x.ptm",
               "missing");
  /* writers refuse what the format cannot hold */
  {
    fct_rti_t rti;
    make_rti (FCT_RTI_PTM_RGB, 2, 2, &rti, NULL);
    rti.scale[7] *= 2; /* G coefficient 1 differs from R's */
    char path[512];
    snprintf (path, sizeof path, "%s/refuse.ptm", tmpdir);
    fct_err_clear (&err);
    expect_fail (fct_ptm_write (path, &rti, &err), &err, "per", "per-channel PTM scale");
    CHECK (!fct_is_file (path));
    rti.basis = FCT_RTI_HSH3;
    fct_err_clear (&err);
    CHECK (fct_ptm_write (path, &rti, &err) < 0);
    fct_rti_free (&rti);
  }
}

/* fct_rti_load sniffs the content, not the extension */
static void
test_load (void)
{
  fct_err_t err;
  fct_rti_t rti, back;
  char path[512];
  make_rti (FCT_RTI_HSH2, 3, 3, &rti, NULL);
  snprintf (path, sizeof path, "%s/renamed.ptm", tmpdir); /* an .rti under a .ptm name */
  fct_err_clear (&err);
  REQUIRE (fct_hsh_write (path, &rti, &err) == 0);
  CHECK (fct_rti_load (path, &back, &err) == 0 && back.basis == FCT_RTI_HSH2);
  fct_rti_free (&back);
  snprintf (path, sizeof path, "%s/web-load", tmpdir);
  REQUIRE (fct_webrti_write (path, &rti, 90, NULL, 0, &err) == 0);
  CHECK (fct_rti_load (path, &back, &err) == 0 && back.basis == FCT_RTI_HSH2);
  fct_rti_free (&back);
  snprintf (path, sizeof path, "%s/garbage.rti", tmpdir);
  FILE *f = fopen (path, "wb");
  fputs ("GIF89a", f);
  fclose (f);
  fct_err_clear (&err);
  expect_fail (fct_rti_load (path, &back, &err), &err, "not a PTM", "garbage");
  fct_rti_free (&rti);
}

int
main (void)
{
  snprintf (tmpdir, sizeof tmpdir, "/tmp/test_rti_%d", (int)getpid ());
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_mkdir_p (tmpdir, &err) == 0);
  test_hsh_weights ();
  test_quant ();
  test_ptm_roundtrip_and_layout ();
  test_hsh_roundtrip_and_layout ();
  test_web_roundtrip ();
  test_relight ();
  test_ptm_normals ();
  test_hsh_normals ();
  test_bad_files ();
  test_load ();
  fct_err_clear (&err);
  fct_rm_rf (tmpdir, &err);
  return fct_check_done ();
}
