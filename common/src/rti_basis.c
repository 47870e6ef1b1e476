/* rti_basis.c: PTM and HSH light weights, relighting, normals from
 * coefficients, and the per-format quantisation rules.
 *
 * Everything here works on one pixel's coefficients in the canonical plane
 * order of rtibasis.h and in [0, 1] intensity units, so the three file
 * formats share one evaluator and one normal estimator; only the readers
 * and writers know about row order and native scale/bias conventions.
 *
 * HSH weights use the Cartesian forms of reference/rti-formats.md 4.1 (they
 * avoid atan2 and match relight's xweights); they assume a unit vector.
 * The PTM normal follows RTIViewer's calculateNormal case by case (4.2); the
 * search on the unit circle for a non-maximum stationary point is done
 * numerically (72 samples, then golden-section refinement to 1e-9 rad)
 * rather than through RTIViewer's quartic: the same maximiser, without
 * hand-written root finding.
 *
 * Costs: a relight is ~40 flops per pixel (HSH3), a PTM normal ~50 unless
 * the circle search runs (~1 000), an HSH normal ~100.
 */
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "facture/rtibasis.h"

/* RTIViewer caps theta at pi/2 - 0.04 for HSH rendering (defaultrendering.h). */
#define HSH_THETA_MAX (M_PI / 2 - 0.04)
/* RTIViewer's tolerance on PTM coefficients scaled to about [0, 1]. */
#define PTM_TOL 1e-5

int
fct_rti_terms (fct_rti_basis_t basis)
{
  switch (basis)
    {
    case FCT_RTI_PTM_LRGB:
    case FCT_RTI_PTM_RGB: return 6;
    case FCT_RTI_HSH2: return 4;
    case FCT_RTI_HSH3: return 9;
    }
  return 0;
}

int
fct_rti_planes (fct_rti_basis_t basis)
{
  switch (basis)
    {
    case FCT_RTI_PTM_LRGB: return 9;
    case FCT_RTI_PTM_RGB: return 18;
    case FCT_RTI_HSH2: return 12;
    case FCT_RTI_HSH3: return 27;
    }
  return 0;
}

static const char *const BASIS_NAMES[FCT_RTI_BASES] = { "ptm-lrgb", "ptm-rgb", "hsh2", "hsh3" };

const char *
fct_rti_basis_name (fct_rti_basis_t basis)
{
  return (unsigned)basis < FCT_RTI_BASES ? BASIS_NAMES[basis] : "unknown";
}

int
fct_rti_basis_parse (const char *name, fct_rti_basis_t *basis)
{
  for (int b = 0; b < FCT_RTI_BASES; b++)
    if (strcmp (name, BASIS_NAMES[b]) == 0)
      {
        *basis = (fct_rti_basis_t)b;
        return 0;
      }
  return -1;
}

void
fct_rti_weights (fct_rti_basis_t basis, fct_vec3_t l, double *w)
{
  if (basis == FCT_RTI_PTM_LRGB || basis == FCT_RTI_PTM_RGB)
    {
      double u = l.x, v = l.y;
      w[0] = u * u;
      w[1] = v * v;
      w[2] = u * v;
      w[3] = u;
      w[4] = v;
      w[5] = 1;
      return;
    }
  double c = l.z < 0 ? 0 : (l.z > 1 ? 1 : l.z);
  double r = sqrt (c / (1 + c)); /* s / sin(theta), s = sqrt(c - c^2) */
  double k1 = sqrt (6 / M_PI);
  w[0] = 1 / sqrt (2 * M_PI);
  w[1] = k1 * l.x * r;
  w[2] = sqrt (3 / (2 * M_PI)) * (2 * c - 1);
  w[3] = k1 * l.y * r;
  if (basis == FCT_RTI_HSH2)
    return;
  double k4 = sqrt (30 / M_PI);
  w[4] = -k4 * (l.x * l.x - l.y * l.y) * c / (1 + c);
  w[5] = k4 * l.x * (2 * c - 1) * r;
  w[6] = sqrt (5 / (2 * M_PI)) * (1 - 6 * c + 6 * c * c);
  w[7] = k4 * l.y * (2 * c - 1) * r;
  w[8] = -2 * k4 * l.x * l.y * c / (1 + c);
}

fct_vec3_t
fct_rti_render_light (fct_rti_basis_t basis, fct_vec3_t l)
{
  l = fct_vec3_normalize (l);
  if (basis != FCT_RTI_HSH2 && basis != FCT_RTI_HSH3)
    return l;
  double zmin = cos (HSH_THETA_MAX);
  if (l.z >= zmin)
    return l;
  double h = sqrt (l.x * l.x + l.y * l.y);
  double s = sin (HSH_THETA_MAX);
  if (h <= 0)
    return fct_vec3 (0, 0, 1);
  return fct_vec3 (l.x / h * s, l.y / h * s, zmin);
}

int
fct_rti_check (const fct_rti_t *rti, const char *what, fct_err_t *err)
{
  if ((unsigned)rti->basis >= FCT_RTI_BASES)
    return fct_err_set (err, FCT_EFORMAT, "%s: unknown RTI basis %d", what, (int)rti->basis);
  if (rti->width < 1 || rti->height < 1 || rti->width > FCT_MAX_DIM || rti->height > FCT_MAX_DIM)
    return fct_err_set (err, FCT_ERANGE,
                        "%s: image size %dx%d is outside 1..%d per side; the header is corrupt",
                        what, rti->width, rti->height, FCT_MAX_DIM);
  if ((size_t)rti->width * (size_t)rti->height > FCT_RTI_MAX_PIXELS)
    return fct_err_set (err, FCT_ERANGE, "%s: %dx%d pixels is beyond the limit of %zu pixels", what,
                        rti->width, rti->height, FCT_RTI_MAX_PIXELS);
  if (rti->nplanes != fct_rti_planes (rti->basis))
    return fct_err_set (err, FCT_EINTERNAL, "%s: %d planes for basis %s (expected %d)", what,
                        rti->nplanes, fct_rti_basis_name (rti->basis), fct_rti_planes (rti->basis));
  for (int p = 0; p < rti->nplanes; p++)
    if (!isfinite (rti->scale[p]) || !isfinite (rti->bias[p]))
      return fct_err_set (err, FCT_EFORMAT, "%s: scale or bias of plane %d is not a finite number",
                          what, p);
  return 0;
}

int
fct_rti_alloc (fct_rti_t *rti, fct_err_t *err)
{
  rti->data = NULL;
  if (fct_rti_check (rti, "RTI", err) < 0)
    return -1;
  rti->data = fct_alloc_array ((size_t)rti->width * (size_t)rti->height, (size_t)rti->nplanes,
                               "RTI coefficient planes", err);
  return rti->data ? 0 : -1;
}

void
fct_rti_free (fct_rti_t *rti)
{
  if (!rti)
    return;
  free (rti->data);
  rti->data = NULL;
}

void
fct_rti_pixel (const fct_rti_t *rti, int x, int y, float *coef)
{
  const uint8_t *px
      = rti->data + ((size_t)y * (size_t)rti->width + (size_t)x) * (size_t)rti->nplanes;
  for (int p = 0; p < rti->nplanes; p++)
    coef[p] = px[p] * (1.0f / 255.0f) * rti->scale[p] + rti->bias[p];
}

static float
clamp01 (double v)
{
  return v < 0 ? 0.0f : (v > 1 ? 1.0f : (float)v);
}

/* Unclamped relit RGB from precomputed weights. */
static void
eval_w (fct_rti_basis_t basis, const float *coef, const double *w, double rgb[3])
{
  int T = fct_rti_terms (basis);
  if (basis == FCT_RTI_PTM_LRGB)
    {
      double L = 0;
      for (int i = 0; i < 6; i++)
        L += coef[i] * w[i];
      for (int c = 0; c < 3; c++)
        rgb[c] = coef[6 + c] * L;
      return;
    }
  for (int c = 0; c < 3; c++)
    {
      double s = 0;
      for (int t = 0; t < T; t++)
        s += coef[c * T + t] * w[t];
      rgb[c] = s;
    }
}

void
fct_rti_eval (fct_rti_basis_t basis, const float *coef, fct_vec3_t l, float rgb[3])
{
  double w[FCT_RTI_MAX_TERMS], v[3];
  fct_rti_weights (basis, l, w);
  eval_w (basis, coef, w, v);
  for (int c = 0; c < 3; c++)
    rgb[c] = clamp01 (v[c]);
}

int
fct_rti_relight (const fct_rti_t *rti, fct_vec3_t l, float **rgb, fct_err_t *err)
{
  *rgb = NULL;
  if (fct_rti_check (rti, "RTI", err) < 0)
    return -1;
  if (!(fct_vec3_len (l) > 0) || !isfinite (fct_vec3_len (l)))
    return fct_err_set (err, FCT_EINVAL,
                        "light (%g, %g, %g) is not a usable direction; give x,y,z "
                        "with z > 0",
                        l.x, l.y, l.z);
  size_t n = (size_t)rti->width * (size_t)rti->height;
  float *out = fct_alloc_array (n, 3 * sizeof (float), "relit image", err);
  if (!out)
    return -1;
  double w[FCT_RTI_MAX_TERMS];
  fct_rti_weights (rti->basis, fct_rti_render_light (rti->basis, l), w);
  float coef[FCT_RTI_MAX_PLANES];
  for (int y = 0; y < rti->height; y++)
    for (int x = 0; x < rti->width; x++)
      {
        double v[3];
        fct_rti_pixel (rti, x, y, coef);
        eval_w (rti->basis, coef, w, v);
        float *o = out + ((size_t)y * (size_t)rti->width + (size_t)x) * 3;
        for (int c = 0; c < 3; c++)
          o[c] = clamp01 (v[c]);
      }
  *rgb = out;
  return 0;
}

/* --- normals --- */

/* The PTM luminance on the unit circle at angle phi, without a5. */
static double
ptm_circle (const double *a, double phi)
{
  double u = cos (phi), v = sin (phi);
  return a[0] * u * u + a[1] * v * v + a[2] * u * v + a[3] * u + a[4] * v;
}

/* Angle of the largest value of the polynomial on the unit circle. */
static double
ptm_circle_max (const double *a)
{
  const int N = 72;
  double best = -DBL_MAX, phi = 0;
  for (int i = 0; i < N; i++)
    {
      double p = 2 * M_PI * i / N, f = ptm_circle (a, p);
      if (f > best)
        best = f, phi = p;
    }
  /* Golden-section search in the bracket around the best sample: the
   * function is a trigonometric polynomial of degree 2, so within one
   * 10-degree bracket around its sampled maximum it is unimodal. */
  double lo = phi - 2 * M_PI / N, hi = phi + 2 * M_PI / N;
  const double g = (sqrt (5.0) - 1) / 2;
  double x1 = hi - g * (hi - lo), x2 = lo + g * (hi - lo);
  double f1 = ptm_circle (a, x1), f2 = ptm_circle (a, x2);
  while (hi - lo > 1e-9)
    {
      if (f1 < f2)
        {
          lo = x1, x1 = x2, f1 = f2;
          x2 = lo + g * (hi - lo);
          f2 = ptm_circle (a, x2);
        }
      else
        {
          hi = x2, x2 = x1, f2 = f1;
          x1 = hi - g * (hi - lo);
          f1 = ptm_circle (a, x1);
        }
    }
  return (lo + hi) / 2;
}

fct_vec3_t
fct_ptm_normal (const double *a)
{
  bool flat = true;
  for (int i = 0; i < 5; i++)
    if (fabs (a[i]) >= PTM_TOL)
      flat = false;
  if (flat)
    return fct_vec3 (0, 0, 1);
  double u0, v0;
  bool is_max;
  if (fabs (a[2]) < PTM_TOL)
    {
      if (fabs (a[0]) < PTM_TOL || fabs (a[1]) < PTM_TOL)
        u0 = v0 = 0, is_max = false;
      else
        {
          u0 = -a[3] / (2 * a[0]);
          v0 = -a[4] / (2 * a[1]);
          is_max = a[0] < 0 && a[1] < 0;
        }
    }
  else
    {
      double det = 4 * a[0] * a[1] - a[2] * a[2];
      if (fabs (det) < PTM_TOL)
        u0 = v0 = 0, is_max = true;
      else
        {
          u0 = (a[2] * a[4] - 2 * a[1] * a[3]) / det;
          v0 = (a[2] * a[3] - 2 * a[0] * a[4]) / det;
          is_max = det > 0 && a[0] < 0;
        }
    }
  if (!is_max || u0 * u0 + v0 * v0 >= 1)
    {
      double phi = ptm_circle_max (a);
      if (isfinite (phi))
        u0 = cos (phi), v0 = sin (phi);
      else
        {
          double h = sqrt (u0 * u0 + v0 * v0);
          if (h > 0)
            u0 /= h, v0 /= h;
        }
    }
  double w2 = 1 - u0 * u0 - v0 * v0;
  fct_vec3_t n = fct_vec3_normalize (fct_vec3 (u0, v0, sqrt (w2 > 0 ? w2 : 0)));
  return fct_vec3_len (n) > 0 ? n : fct_vec3 (0, 0, 1);
}

/* The three virtual lights of reference 4.3: theta 45 degrees, phi 30, 150
 * and 270 degrees. */
static void
hsh_lights (fct_vec3_t L[3])
{
  double s = sin (M_PI / 4), c = cos (M_PI / 4);
  const double phi[3] = { M_PI / 6, 5 * M_PI / 6, 3 * M_PI / 2 };
  for (int i = 0; i < 3; i++)
    L[i] = fct_vec3 (s * cos (phi[i]), s * sin (phi[i]), c);
}

static bool
solve3 (const double m[3][3], const double b[3], double x[3])
{
  double det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
               - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
               + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
  if (fabs (det) < 1e-12)
    return false;
  for (int col = 0; col < 3; col++)
    {
      double t[3][3];
      memcpy (t, m, sizeof t);
      for (int r = 0; r < 3; r++)
        t[r][col] = b[r];
      x[col] = (t[0][0] * (t[1][1] * t[2][2] - t[1][2] * t[2][1])
                - t[0][1] * (t[1][0] * t[2][2] - t[1][2] * t[2][0])
                + t[0][2] * (t[1][0] * t[2][1] - t[1][1] * t[2][0]))
               / det;
    }
  return true;
}

fct_vec3_t
fct_rti_pixel_normal (fct_rti_basis_t basis, const float *coef)
{
  if (basis == FCT_RTI_PTM_LRGB || basis == FCT_RTI_PTM_RGB)
    {
      double a[6];
      if (basis == FCT_RTI_PTM_LRGB)
        {
          for (int i = 0; i < 6; i++)
            a[i] = coef[i];
          return fct_ptm_normal (a);
        }
      fct_vec3_t sum = fct_vec3 (0, 0, 0);
      for (int c = 0; c < 3; c++)
        {
          for (int i = 0; i < 6; i++)
            a[i] = coef[c * 6 + i];
          fct_vec3_t n = fct_ptm_normal (a);
          sum = fct_vec3 (sum.x + n.x, sum.y + n.y, sum.z + n.z);
        }
      fct_vec3_t n = fct_vec3_normalize (fct_vec3_scale (sum, 1.0 / 3));
      return fct_vec3_len (n) > 0 ? n : fct_vec3 (0, 0, 1);
    }
  fct_vec3_t L[3];
  hsh_lights (L);
  double m[3][3], f[3], n[3];
  for (int i = 0; i < 3; i++)
    {
      double w[FCT_RTI_MAX_TERMS], rgb[3];
      fct_rti_weights (basis, L[i], w);
      eval_w (basis, coef, w, rgb);
      f[i] = (rgb[0] + rgb[1] + rgb[2]) / 3;
      m[i][0] = L[i].x, m[i][1] = L[i].y, m[i][2] = L[i].z;
    }
  if (!solve3 (m, f, n))
    return fct_vec3 (0, 0, 1);
  fct_vec3_t v = fct_vec3_normalize (fct_vec3 (n[0], n[1], n[2]));
  return fct_vec3_len (v) > 0 ? v : fct_vec3 (0, 0, 1);
}

int
fct_rti_normals (const fct_rti_t *rti, float **xyz, fct_err_t *err)
{
  *xyz = NULL;
  if (fct_rti_check (rti, "RTI", err) < 0)
    return -1;
  size_t n = (size_t)rti->width * (size_t)rti->height;
  float *out = fct_alloc_array (n, 3 * sizeof (float), "normal map", err);
  if (!out)
    return -1;
  float coef[FCT_RTI_MAX_PLANES];
  for (int y = 0; y < rti->height; y++)
    for (int x = 0; x < rti->width; x++)
      {
        fct_rti_pixel (rti, x, y, coef);
        fct_vec3_t v = fct_rti_pixel_normal (rti->basis, coef);
        float *o = out + ((size_t)y * (size_t)rti->width + (size_t)x) * 3;
        o[0] = (float)v.x, o[1] = (float)v.y, o[2] = (float)v.z;
      }
  *xyz = out;
  return 0;
}

/* --- quantisation --- */

void
fct_rti_quant_init (fct_rti_quant_t *q, fct_rti_basis_t basis)
{
  q->basis = basis;
  for (int p = 0; p < FCT_RTI_MAX_PLANES; p++)
    q->lo[p] = DBL_MAX, q->hi[p] = -DBL_MAX;
}

void
fct_rti_quant_add (fct_rti_quant_t *q, const float *values, size_t n)
{
  int P = fct_rti_planes (q->basis);
  for (size_t i = 0; i < n; i++)
    for (int p = 0; p < P; p++)
      {
        double v = values[i * (size_t)P + (size_t)p];
        if (!isfinite (v))
          continue;
        if (v < q->lo[p])
          q->lo[p] = v;
        if (v > q->hi[p])
          q->hi[p] = v;
      }
}

void
fct_rti_quant_merge (fct_rti_quant_t *into, const fct_rti_quant_t *from)
{
  for (int p = 0; p < FCT_RTI_MAX_PLANES; p++)
    {
      if (from->lo[p] < into->lo[p])
        into->lo[p] = from->lo[p];
      if (from->hi[p] > into->hi[p])
        into->hi[p] = from->hi[p];
    }
}

/* Scale and bias (canonical) for a PTM coefficient with range [lo, hi]:
 * v = (byte - B) * step with an integer B in 0..255. */
static void
ptm_range (double lo, double hi, float *scale, float *bias)
{
  if (lo > hi) /* never seen */
    lo = hi = 0;
  if (lo > 0)
    lo = 0;
  if (hi < 0)
    hi = 0;
  if (hi - lo <= 0)
    {
      *scale = 1, *bias = 0;
      return;
    }
  double step = (hi - lo) / 255;
  long B = lround (-lo / step);
  if (B < 0)
    B = 0;
  if (B > 255)
    B = 255;
  if (B == 0 && lo < 0)
    B = 1;
  if (B == 255 && hi > 0)
    B = 254;
  if (lo < 0 && -lo / (double)B > step)
    step = -lo / (double)B;
  if (hi > 0 && hi / (double)(255 - B) > step)
    step = hi / (double)(255 - B);
  /* float rounding of the stored scale must not shrink the range below
   * [lo, hi]: nudge up by one part in 10^6 (far below one code). */
  step *= 1 + 1e-6;
  *scale = (float)(step * 255);
  *bias = (float)(-(double)B * step);
}

void
fct_rti_quant_finish (const fct_rti_quant_t *q, fct_rti_t *rti)
{
  fct_rti_basis_t b = q->basis;
  int T = fct_rti_terms (b);
  rti->basis = b;
  rti->nplanes = fct_rti_planes (b);
  if (b == FCT_RTI_PTM_LRGB || b == FCT_RTI_PTM_RGB)
    {
      int nc = b == FCT_RTI_PTM_RGB ? 3 : 1;
      for (int i = 0; i < 6; i++)
        {
          double lo = DBL_MAX, hi = -DBL_MAX;
          for (int c = 0; c < nc; c++)
            {
              lo = fmin (lo, q->lo[c * 6 + i]);
              hi = fmax (hi, q->hi[c * 6 + i]);
            }
          float s, bi;
          ptm_range (lo, hi, &s, &bi);
          for (int c = 0; c < nc; c++)
            rti->scale[c * 6 + i] = s, rti->bias[c * 6 + i] = bi;
        }
      if (b == FCT_RTI_PTM_LRGB)
        for (int c = 0; c < 3; c++)
          rti->scale[6 + c] = 1, rti->bias[6 + c] = 0;
      return;
    }
  for (int t = 0; t < T; t++)
    {
      double lo = DBL_MAX, hi = -DBL_MAX;
      for (int c = 0; c < 3; c++)
        {
          lo = fmin (lo, q->lo[c * T + t]);
          hi = fmax (hi, q->hi[c * T + t]);
        }
      float s, bi;
      if (lo > hi)
        s = 1, bi = 0;
      else if (hi - lo <= 0)
        s = 1, bi = (float)lo;
      else
        s = (float)((hi - lo) * (1 + 1e-6)), bi = (float)lo;
      for (int c = 0; c < 3; c++)
        rti->scale[c * T + t] = s, rti->bias[c * T + t] = bi;
    }
}

void
fct_rti_quantise (const fct_rti_t *rti, const float *values, size_t n, uint8_t *bytes)
{
  int P = rti->nplanes;
  float inv[FCT_RTI_MAX_PLANES];
  for (int p = 0; p < P; p++)
    inv[p] = rti->scale[p] != 0 ? 255.0f / rti->scale[p] : 0.0f;
  for (size_t i = 0; i < n; i++)
    for (int p = 0; p < P; p++)
      {
        size_t k = i * (size_t)P + (size_t)p;
        float v = (values[k] - rti->bias[p]) * inv[p];
        bytes[k] = !(v > 0) ? 0 : (v >= 255 ? 255 : (uint8_t)lrintf (v));
      }
}
