/* normals.c: the per-pixel photometric-stereo kernel (see normals.h for the
 * method and its references).
 *
 * Cost model: for K lights the robust fit makes 1 + irls_iters + 1 passes
 * over the K luminance samples of a pixel (about 20 flops each), the median
 * 3 x 12 cheap passes; everything else is per pixel.  Every pass is a loop
 * over lights outside a loop over up to FCT_PS_CHUNK pixels, with the
 * chunk's accumulators in planar arrays, so the inner loops have unit stride
 * and no data-dependent branches: the compiler turns them into AVX2 code
 * (the hot function is cloned for x86-64-v3 and baseline, chosen at load).
 *
 * Invariants: the kernel never reads outside [x0, x0 + n) of each light row;
 * it writes `used` only for those samples; a pixel whose 3x3 normal matrix is
 * singular keeps its previous estimate (initial fit: the pixel fails).
 */
#include "facture/normals.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "facture/color.h"

#define CH FCT_PS_CHUNK
#define MEDIAN_STEPS 10
#define TRIM_STEPS 8
#ifndef MAD_STEPS
#define MAD_STEPS 8
#endif
#ifndef SCALE_ITERS
#define SCALE_ITERS 4
#endif

struct fct_ps {
  size_t k;
  fct_ps_params_t p;
  float *dir;  /* 3 * k: x, y, z of light j at 3j */
  float *pinv; /* 3 * k: row a of the pseudo-inverse at a * k */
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
  ps->p = *params;
  ps->lin_black = fct_srgb_to_linear ((float) params->spec_black);
  ps->dir = fct_alloc_array (lights * 3, sizeof (float), "light directions", err);
  ps->pinv = fct_alloc_array (lights * 3, sizeof (float), "pseudo-inverse", err);
  if (!ps->dir || !ps->pinv)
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
    }
  *ps_out = ps;
  return 0;
}

void
fct_ps_destroy (fct_ps_t **ps_p)
{
  if (!ps_p || !*ps_p)
    return;
  free ((*ps_p)->dir);
  free ((*ps_p)->pinv);
  free (*ps_p);
  *ps_p = NULL;
}

/* Per-chunk working set, planar. */
typedef struct {
  float a00[CH], a01[CH], a02[CH], a11[CH], a12[CH], a22[CH];
  float r0[CH], r1[CH], r2[CH];
  float bx[CH], by[CH], bz[CH];
  float inv_rho[CH], inv_cs[CH];
  float sw[CH], swe2[CH];
  uint8_t fail[CH];
} acc_t;

/* Adds sample (light l, luminance y) with weight w to pixel i's normal
 * equations: A += w l l^T, r += w y l.  Inlined into the per-light loops
 * over x, which stay vectorisable. */
static inline void
acc_add (acc_t *A, size_t i, float w, float lx, float ly, float lz, float y)
{
  A->a00[i] += w * (lx * lx);
  A->a01[i] += w * (lx * ly);
  A->a02[i] += w * (lx * lz);
  A->a11[i] += w * (ly * ly);
  A->a12[i] += w * (ly * lz);
  A->a22[i] += w * (lz * lz);
  float wy = w * y;
  A->r0[i] += wy * lx;
  A->r1[i] += wy * ly;
  A->r2[i] += wy * lz;
}

#define ALWAYS_INLINE static inline __attribute__ ((always_inline))

ALWAYS_INLINE void
acc_zero (acc_t *A, size_t n)
{
  for (size_t i = 0; i < n; i++)
    {
      A->a00[i] = A->a01[i] = A->a02[i] = A->a11[i] = A->a12[i] = A->a22[i] = 0.f;
      A->r0[i] = A->r1[i] = A->r2[i] = 0.f;
      A->sw[i] = A->swe2[i] = 0.f;
    }
}

/* Solves the 3x3 symmetric systems; initial: a singular pixel fails,
 * otherwise it keeps its previous b. */
ALWAYS_INLINE void
acc_solve (acc_t *A, size_t n, bool initial)
{
  for (size_t i = 0; i < n; i++)
    {
      float a00 = A->a00[i], a01 = A->a01[i], a02 = A->a02[i];
      float a11 = A->a11[i], a12 = A->a12[i], a22 = A->a22[i];
      float c00 = a11 * a22 - a12 * a12;
      float c01 = a02 * a12 - a01 * a22;
      float c02 = a01 * a12 - a02 * a11;
      float c11 = a00 * a22 - a02 * a02;
      float c12 = a01 * a02 - a00 * a12;
      float c22 = a00 * a11 - a01 * a01;
      float det = a00 * c00 + a01 * c01 + a02 * c02;
      float tr = (a00 + a11 + a22) * (1.f / 3.f);
      bool ok = det > 1e-6f * tr * tr * tr && tr > 0.f;
      float inv = ok ? 1.f / det : 0.f;
      float x = (c00 * A->r0[i] + c01 * A->r1[i] + c02 * A->r2[i]) * inv;
      float y = (c01 * A->r0[i] + c11 * A->r1[i] + c12 * A->r2[i]) * inv;
      float z = (c02 * A->r0[i] + c12 * A->r1[i] + c22 * A->r2[i]) * inv;
      if (initial)
        {
          A->bx[i] = x;
          A->by[i] = y;
          A->bz[i] = z;
          A->fail[i] = !ok;
        }
      else
        {
          A->bx[i] = ok ? x : A->bx[i];
          A->by[i] = ok ? y : A->by[i];
          A->bz[i] = ok ? z : A->bz[i];
        }
    }
}

/* Per-pixel luminance quantiles trim_low and 1 - trim_high over the K
 * samples, by TRIM_STEPS bisection steps on the counts (both at once). */
ALWAYS_INLINE void
trim_bounds (const fct_ps_t *ps, const fct_ps_row_t *row, size_t x0, size_t n, float *tlo,
             float *thi)
{
  const size_t K = ps->k, S = row->stride;
  float lo[CH], hi[CH], alo[CH], ahi[CH], clo[CH], chi[CH];
  /* Targets: at least nlo samples <= the low bound, nhi <= the high one. */
  const float nlo = (float) ceil (ps->p.trim_low * (double) K);
  const float nhi = (float) floor ((1.0 - ps->p.trim_high) * (double) K);
  for (size_t i = 0; i < n; i++)
    {
      lo[i] = FLT_MAX;
      hi[i] = -FLT_MAX;
    }
  for (size_t k = 0; k < K; k++)
    {
      const float *v = row->lum + k * S + x0;
      for (size_t i = 0; i < n; i++)
        {
          lo[i] = v[i] < lo[i] ? v[i] : lo[i];
          hi[i] = v[i] > hi[i] ? v[i] : hi[i];
        }
    }
  /* Brackets [alo, tlo] and [ahi, thi]; invariant count(v <= t) >= target. */
  for (size_t i = 0; i < n; i++)
    {
      alo[i] = ahi[i] = lo[i];
      tlo[i] = thi[i] = hi[i];
    }
  for (int step = 0; step < TRIM_STEPS; step++)
    {
      float mlo[CH], mhi[CH];
      for (size_t i = 0; i < n; i++)
        {
          mlo[i] = 0.5f * (alo[i] + tlo[i]);
          mhi[i] = 0.5f * (ahi[i] + thi[i]);
          clo[i] = chi[i] = 0.f;
        }
      for (size_t k = 0; k < K; k++)
        {
          const float *v = row->lum + k * S + x0;
          for (size_t i = 0; i < n; i++)
            {
              clo[i] += v[i] <= mlo[i] ? 1.f : 0.f;
              chi[i] += v[i] <= mhi[i] ? 1.f : 0.f;
            }
        }
      for (size_t i = 0; i < n; i++)
        {
          bool a = clo[i] >= nlo, b = chi[i] >= nhi;
          tlo[i] = a ? mlo[i] : tlo[i];
          alo[i] = a ? alo[i] : mlo[i];
          thi[i] = b ? mhi[i] : thi[i];
          ahi[i] = b ? ahi[i] : mhi[i];
        }
    }
  /* Keep samples strictly above the low quantile's bracket bottom. */
  for (size_t i = 0; i < n; i++)
    tlo[i] = alo[i] > lo[i] ? alo[i] : lo[i];
}

ALWAYS_INLINE void
kernel (const fct_ps_t *ps, const fct_ps_row_t *row, size_t x0, size_t n, const fct_ps_out_t *out,
        fct_ps_stats_t *st, float *ebuf, bool pp)
{
  acc_t A;
  const size_t K = ps->k, S = row->stride;
  const fct_ps_params_t *p = &ps->p;
  const float cos_min = (float) p->cos_min;
  const bool robust = p->method == FCT_FIT_ROBUST;

  /* Pass 1: least squares.  LSQ method: b = P y over every light.
   * Robust: over the unsaturated samples between the per-pixel trim_low and
   * (1 - trim_high) quantiles of luminance (found by bisection), so that
   * neither the shadows nor the highlights steer the starting point. */
  if (!robust && !pp)
    {
      for (size_t i = 0; i < n; i++)
        A.bx[i] = A.by[i] = A.bz[i] = 0.f;
      for (size_t k = 0; k < K; k++)
        {
          const float *y = row->lum + k * S + x0;
          float p0 = ps->pinv[k], p1 = ps->pinv[K + k], p2 = ps->pinv[2 * K + k];
          for (size_t i = 0; i < n; i++)
            {
              A.bx[i] += p0 * y[i];
              A.by[i] += p1 * y[i];
              A.bz[i] += p2 * y[i];
            }
        }
      for (size_t i = 0; i < n; i++)
        A.fail[i] = 0;
    }
  else
    {
      float tlo[CH], thi[CH];
      if (robust)
        trim_bounds (ps, row, x0, n, tlo, thi);
      acc_zero (&A, n);
      for (size_t k = 0; k < K; k++)
        {
          const float *y = row->lum + k * S + x0;
          const uint8_t *u = row->used + k * S + x0;
          const float *dx = pp ? row->dirs + (k * 3 + 0) * S + x0 : NULL;
          const float *dy = pp ? row->dirs + (k * 3 + 1) * S + x0 : NULL;
          const float *dz = pp ? row->dirs + (k * 3 + 2) * S + x0 : NULL;
          const float fx = ps->dir[3 * k], fy = ps->dir[3 * k + 1], fz = ps->dir[3 * k + 2];
          for (size_t i = 0; i < n; i++)
            {
              float lx = pp ? dx[i] : fx, ly = pp ? dy[i] : fy, lz = pp ? dz[i] : fz;
              float w = robust ? ((u[i] && y[i] >= tlo[i] && y[i] <= thi[i]) ? 1.f : 0.f) : 1.f;
              acc_add (&A, i, w, lx, ly, lz, y[i]);
            }
        }
      acc_solve (&A, n, true);
    }

  /* IRLS passes with Tukey's biweight on the lit, unsaturated samples.
   * The first SCALE_ITERS passes re-estimate the scale: residuals of the
   * previous b (kept in ebuf, gated-out samples set to FLT_MAX), then
   * sigma = 1.4826 MAD of the gated residuals by bisection, then the
   * weighted normal equations.  Later passes keep that scale and fuse the
   * residual and the accumulation into one pass. */
  if (robust)
    for (int it = 0; it < p->irls_iters; it++)
      {
        const bool rescale = it < SCALE_ITERS;
        float pbx[CH], pby[CH], pbz[CH];
        for (size_t i = 0; i < n; i++)
          {
            float rho = sqrtf (A.bx[i] * A.bx[i] + A.by[i] * A.by[i] + A.bz[i] * A.bz[i]);
            A.inv_rho[i] = rho > 0.f ? 1.f / rho : 0.f;
            pbx[i] = A.bx[i];
            pby[i] = A.by[i];
            pbz[i] = A.bz[i];
          }
        if (rescale)
          {
            float ng[CH], emax[CH], se2[CH];
            for (size_t i = 0; i < n; i++)
              ng[i] = emax[i] = se2[i] = 0.f;
            for (size_t k = 0; k < K; k++)
              {
                const float *y = row->lum + k * S + x0;
                const uint8_t *u = row->used + k * S + x0;
                const float *dx = pp ? row->dirs + (k * 3 + 0) * S + x0 : NULL;
                const float *dy = pp ? row->dirs + (k * 3 + 1) * S + x0 : NULL;
                const float *dz = pp ? row->dirs + (k * 3 + 2) * S + x0 : NULL;
                const float fx = ps->dir[3 * k], fy = ps->dir[3 * k + 1], fz = ps->dir[3 * k + 2];
                float *e = ebuf + k * CH;
                for (size_t i = 0; i < n; i++)
                  {
                    float lx = pp ? dx[i] : fx, ly = pp ? dy[i] : fy, lz = pp ? dz[i] : fz;
                    float d = pbx[i] * lx + pby[i] * ly + pbz[i] * lz;
                    bool g = u[i] && d * A.inv_rho[i] > cos_min;
                    float ev = y[i] - d;
                    float ae = ev < 0.f ? -ev : ev;
                    e[i] = g ? ev : FLT_MAX;
                    ng[i] += g ? 1.f : 0.f;
                    se2[i] += g ? ev * ev : 0.f;
                    emax[i] = (g && ae > emax[i]) ? ae : emax[i];
                  }
              }
            /* MAD by bisection on [0, hi]: count(|e| <= hi) >= ceil(ng/2)
             * holds for hi = max |e| and, by Markov's inequality, for
             * hi = sqrt(2) RMS; the smaller is the tighter bracket. */
            float mlo[CH], mhi[CH], half[CH];
            for (size_t i = 0; i < n; i++)
              {
                float rms2 = ng[i] > 0.f ? 1.415f * sqrtf (se2[i] / ng[i]) : 0.f;
                mlo[i] = 0.f;
                mhi[i] = rms2 < emax[i] ? rms2 : emax[i];
                half[i] = ceilf (0.5f * ng[i]);
              }
            for (int step = 0; step < MAD_STEPS; step++)
              {
                float mid[CH], cnt[CH];
                for (size_t i = 0; i < n; i++)
                  {
                    mid[i] = 0.5f * (mlo[i] + mhi[i]);
                    cnt[i] = 0.f;
                  }
                for (size_t k = 0; k < K; k++)
                  {
                    const float *e = ebuf + k * CH;
                    for (size_t i = 0; i < n; i++)
                      cnt[i] += (e[i] <= mid[i] && e[i] >= -mid[i]) ? 1.f : 0.f;
                  }
                for (size_t i = 0; i < n; i++)
                  {
                    bool up = cnt[i] >= half[i];
                    mhi[i] = up ? mid[i] : mhi[i];
                    mlo[i] = up ? mlo[i] : mid[i];
                  }
              }
            const float c = (float) p->tukey_c, fl = (float) p->sigma_floor;
            const float rel = (float) p->sigma_rel;
            for (size_t i = 0; i < n; i++)
              {
                float rho = A.inv_rho[i] > 0.f ? 1.f / A.inv_rho[i] : 0.f;
                float sg = 1.4826f * mhi[i], smin = fl + rel * rho;
                sg = sg > smin ? sg : smin;
                A.inv_cs[i] = 1.f / (c * sg);
              }
          }
        acc_zero (&A, n);
        for (size_t k = 0; k < K; k++)
          {
            const float *y = row->lum + k * S + x0;
            const uint8_t *u = row->used + k * S + x0;
            const float *dx = pp ? row->dirs + (k * 3 + 0) * S + x0 : NULL;
            const float *dy = pp ? row->dirs + (k * 3 + 1) * S + x0 : NULL;
            const float *dz = pp ? row->dirs + (k * 3 + 2) * S + x0 : NULL;
            const float fx = ps->dir[3 * k], fy = ps->dir[3 * k + 1], fz = ps->dir[3 * k + 2];
            const float *e = ebuf + k * CH;
            for (size_t i = 0; i < n; i++)
              {
                float lx = pp ? dx[i] : fx, ly = pp ? dy[i] : fy, lz = pp ? dz[i] : fz;
                float ev;
                if (rescale)
                  ev = e[i];
                else
                  {
                    float d = pbx[i] * lx + pby[i] * ly + pbz[i] * lz;
                    bool g = u[i] && d * A.inv_rho[i] > cos_min;
                    ev = g ? y[i] - d : FLT_MAX;
                  }
                float t = ev * A.inv_cs[i];
                t = 1.f - t * t; /* ev = FLT_MAX (gated out) gives -inf: weight 0 */
                float w = t > 0.f ? t * t : 0.f;
                acc_add (&A, i, w, lx, ly, lz, y[i]);
              }
          }
        acc_solve (&A, n, false);
      }

  /* Final pass: classify, keep, RGB albedo for the fixed normal, residual
   * and specular products. */
  float cs[CH], nsh[CH], nhl[CH], nsat[CH], nkeep[CH], se2[CH], spec[CH], ymax[CH];
  float ss[CH], sr[CH], sg[CH], sb[CH];
  for (size_t i = 0; i < n; i++)
    {
      float rho = sqrtf (A.bx[i] * A.bx[i] + A.by[i] * A.by[i] + A.bz[i] * A.bz[i]);
      A.inv_rho[i] = rho > 0.f ? 1.f / rho : 0.f;
      /* Without IRLS passes, the outlier test uses the floor scale. */
      float sfl = (float) (p->tukey_c * (p->sigma_floor + p->sigma_rel * rho));
      cs[i] = !robust ? FLT_MAX : (p->irls_iters > 0 ? 1.f / A.inv_cs[i] : sfl);
      nsh[i] = nhl[i] = nsat[i] = nkeep[i] = se2[i] = spec[i] = 0.f;
      ymax[i] = -FLT_MAX;
      ss[i] = sr[i] = sg[i] = sb[i] = 0.f;
    }
  for (size_t k = 0; k < K; k++)
    {
      const float *y = row->lum + k * S + x0;
      const float *R = row->rgb + (k * 3 + 0) * S + x0;
      const float *G = row->rgb + (k * 3 + 1) * S + x0;
      const float *B = row->rgb + (k * 3 + 2) * S + x0;
      uint8_t *u = row->used + k * S + x0;
      const float *dx = pp ? row->dirs + (k * 3 + 0) * S + x0 : NULL;
      const float *dy = pp ? row->dirs + (k * 3 + 1) * S + x0 : NULL;
      const float *dz = pp ? row->dirs + (k * 3 + 2) * S + x0 : NULL;
      const float fx = ps->dir[3 * k], fy = ps->dir[3 * k + 1], fz = ps->dir[3 * k + 2];
      for (size_t i = 0; i < n; i++)
        {
          float lx = pp ? dx[i] : fx, ly = pp ? dy[i] : fy, lz = pp ? dz[i] : fz;
          float d = A.bx[i] * lx + A.by[i] * ly + A.bz[i] * lz;
          float s = d * A.inv_rho[i];
          float e = y[i] - d;
          bool lit = s > cos_min;
          bool sat = !u[i];
          bool hl = sat || (lit && e > cs[i]);
          bool sh = !sat && (!lit || e < -cs[i]);
          bool keep = robust ? !(hl || sh) : true;
          u[i] = keep;
          nsh[i] += sh ? 1.f : 0.f;
          nhl[i] += hl ? 1.f : 0.f;
          nsat[i] += sat ? 1.f : 0.f;
          float kf = keep ? 1.f : 0.f;
          nkeep[i] += kf;
          se2[i] += kf * e * e;
          float er = lit ? e : 0.f;
          spec[i] = er > spec[i] ? er : spec[i];
          ymax[i] = y[i] > ymax[i] ? y[i] : ymax[i];
          float ks = kf * s;
          ss[i] += ks * s;
          sr[i] += ks * R[i];
          sg[i] += ks * G[i];
          sb[i] += ks * B[i];
        }
    }

  /* Per-pixel results and statistics. */
  const float black = (float) p->spec_black;
  for (size_t i = 0; i < n; i++)
    {
      bool failed = A.fail[i] || nkeep[i] < 3.f || !(A.inv_rho[i] > 0.f) || !(ss[i] > 0.f);
      float inv_rho = A.inv_rho[i];
      float nx = failed ? 0.f : A.bx[i] * inv_rho;
      float ny = failed ? 0.f : A.by[i] * inv_rho;
      float nz = failed ? 1.f : A.bz[i] * inv_rho;
      float rms = nkeep[i] > 0.f ? sqrtf (se2[i] / nkeep[i]) : 0.f;
      size_t x = x0 + i;
      if (out->normal)
        {
          out->normal[3 * x] = nx;
          out->normal[3 * x + 1] = ny;
          out->normal[3 * x + 2] = nz;
        }
      if (out->albedo)
        {
          float inv = failed ? 0.f : 1.f / ss[i];
          out->albedo[3 * x] = sr[i] * inv;
          out->albedo[3 * x + 1] = sg[i] * inv;
          out->albedo[3 * x + 2] = sb[i] * inv;
        }
      if (out->spec_res)
        out->spec_res[x] = failed ? 0.f : spec[i];
      if (out->spec_max)
        {
          float m = ymax[i] > 1.f ? 1.f : ymax[i];
          float g = m > ps->lin_black ? (fct_linear_to_srgb (m) - black) / (1.f - black) : 0.f;
          out->spec_max[x] = g < 0.f ? 0.f : (g > 1.f ? 1.f : g);
        }
      if (out->residual)
        {
          out->residual[3 * x] = rms;
          out->residual[3 * x + 1] = nkeep[i] / (float) K;
          out->residual[3 * x + 2] = nsh[i] / (float) K;
        }
      if (failed)
        for (size_t k = 0; k < K; k++)
          row->used[k * S + x0 + i] = 0;
      st->pixels++;
      st->samples += K;
      st->shadow += (uint64_t) nsh[i];
      st->highlight += (uint64_t) nhl[i];
      st->saturated += (uint64_t) nsat[i];
      if (failed)
        st->failed++;
      else
        {
          st->sum_rms += rms;
          double b = rms / FCT_PS_HIST_STEP;
          size_t bin = b < FCT_PS_HIST_BINS ? (size_t) b : FCT_PS_HIST_BINS;
          st->hist[bin]++;
        }
    }

  /* Median projection per channel: bisection on the count of samples <= m. */
  if (out->median)
    {
      const size_t half = (K + 1) / 2;
      for (int c = 0; c < 3; c++)
        {
          float lo[CH], hi[CH], cnt[CH], sum[CH];
          for (size_t i = 0; i < n; i++)
            {
              lo[i] = FLT_MAX;
              hi[i] = -FLT_MAX;
              sum[i] = 0.f;
            }
          for (size_t k = 0; k < K; k++)
            {
              const float *v = row->rgb + (k * 3 + c) * S + x0;
              for (size_t i = 0; i < n; i++)
                {
                  lo[i] = v[i] < lo[i] ? v[i] : lo[i];
                  hi[i] = v[i] > hi[i] ? v[i] : hi[i];
                  sum[i] += v[i];
                }
            }
          /* For non-negative samples the median is at most twice the mean
           * (Markov), a much tighter bracket than the maximum when a
           * highlight is among them. */
          for (size_t i = 0; i < n; i++)
            {
              float m2 = 2.f * sum[i] / (float) K;
              hi[i] = (lo[i] >= 0.f && m2 < hi[i]) ? m2 : hi[i];
              lo[i] = lo[i] >= 0.f ? 0.f : lo[i];
            }
          /* Invariant: count(v <= hi) >= half; lo moves up to just below the median. */
          for (int step = 0; step < MEDIAN_STEPS; step++)
            {
              float mid[CH];
              for (size_t i = 0; i < n; i++)
                {
                  mid[i] = 0.5f * (lo[i] + hi[i]);
                  cnt[i] = 0.f;
                }
              for (size_t k = 0; k < K; k++)
                {
                  const float *v = row->rgb + (k * 3 + c) * S + x0;
                  for (size_t i = 0; i < n; i++)
                    cnt[i] += v[i] <= mid[i] ? 1.f : 0.f;
                }
              for (size_t i = 0; i < n; i++)
                {
                  bool up = cnt[i] >= (float) half;
                  hi[i] = up ? mid[i] : hi[i];
                  lo[i] = up ? lo[i] : mid[i];
                }
            }
          for (size_t i = 0; i < n; i++)
            out->median[3 * (x0 + i) + c] = hi[i];
        }
    }
}

/* target_clones dispatches through an ifunc resolver, which the sanitizer
 * runtimes cannot run before they are initialised (ASan and TSan crash at
 * start-up): the sanitizer builds use the baseline code only. */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)                     \
    && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
#define CLONES __attribute__ ((target_clones ("arch=x86-64-v3", "default")))
#else
#define CLONES
#endif

CLONES static void
kernel_far (const fct_ps_t *ps, const fct_ps_row_t *row, size_t x0, size_t n,
            const fct_ps_out_t *out, fct_ps_stats_t *st, float *ebuf)
{
  kernel (ps, row, x0, n, out, st, ebuf, false);
}

CLONES static void
kernel_pp (const fct_ps_t *ps, const fct_ps_row_t *row, size_t x0, size_t n,
           const fct_ps_out_t *out, fct_ps_stats_t *st, float *ebuf)
{
  kernel (ps, row, x0, n, out, st, ebuf, true);
}

size_t
fct_ps_scratch_floats (const fct_ps_t *ps)
{
  return ps->k * CH;
}

void
fct_ps_fit_row (const fct_ps_t *ps, const fct_ps_row_t *row, const fct_ps_out_t *out,
                fct_ps_stats_t *stats, float *scratch)
{
  for (size_t x0 = 0; x0 < row->n; x0 += CH)
    {
      size_t n = row->n - x0 < CH ? row->n - x0 : CH;
      if (row->dirs)
        kernel_pp (ps, row, x0, n, out, stats, scratch);
      else
        kernel_far (ps, row, x0, n, out, stats, scratch);
    }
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
