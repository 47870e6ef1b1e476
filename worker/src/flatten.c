/* flatten.c: high-pass of a normal field through its gradient field (the
 * method and its cutoff are in flatten.h).
 *
 * Steps, each parallel over rows on the pool:
 *   1. block sums of p = -nx/nz and q = -ny/nz and pixel counts on a grid of
 *      g x g blocks (one grid row per task);
 *   2. a separable Gaussian of sigma/g cells on the sums and the counts
 *      (horizontal pass per grid row, vertical pass per grid row reading
 *      its neighbours); low-pass = blurred sum / blurred count, which is the
 *      normalised convolution that ignores the outside of the tile;
 *   3. per pixel: bilinear low-pass, p' = p - lp, q' = q - lq,
 *      n = normalize(-p', -q', 1).
 * Grid memory: 3 arrays x 2 (ping-pong) of cells, doubles for sums.
 */
#include "facture/flatten.h"

#include <math.h>
#include <stdlib.h>

#include "facture/alloc.h"

#define NZ_MIN 0.05f

double
fct_flatten_sigma_px (int n)
{
  return n > 0 ? FCT_FLATTEN_SCALE / n : 0.0;
}

typedef struct {
  float *normal;
  int w, h, g, gw, gh;
  double *sp, *sq, *sc; /* grid: sums of p, q and counts */
  double *tp, *tq, *tc; /* ping-pong */
  double *kern;         /* 2r+1 taps */
  int r;
} ctx_t;

static int
run (fct_pool_t *pool, size_t n, fct_pool_fn fn, void *ctx, fct_err_t *err)
{
  if (pool)
    return fct_pool_for (pool, n, 1, fn, ctx, err);
  return fn (ctx, 0, n, 0, err);
}

static inline void
slopes (const float *nv, float *p, float *q)
{
  float nz = nv[2] > NZ_MIN ? nv[2] : NZ_MIN;
  *p = -nv[0] / nz;
  *q = -nv[1] / nz;
}

static int
block_sums (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  ctx_t *c = vctx;
  for (size_t j = begin; j < end; j++)
    {
      double *sp = c->sp + j * c->gw, *sq = c->sq + j * c->gw, *sc = c->sc + j * c->gw;
      for (int i = 0; i < c->gw; i++)
        sp[i] = sq[i] = sc[i] = 0.0;
      int y1 = (int) (j + 1) * c->g < c->h ? (int) (j + 1) * c->g : c->h;
      for (int y = (int) j * c->g; y < y1; y++)
        {
          const float *row = c->normal + (size_t) y * c->w * 3;
          for (int x = 0; x < c->w; x++)
            {
              float p, q;
              slopes (row + 3 * x, &p, &q);
              int i = x / c->g;
              sp[i] += p;
              sq[i] += q;
              sc[i] += 1.0;
            }
        }
    }
  return 0;
}

/* Horizontal Gaussian: s* -> t*. */
static int
blur_h (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  ctx_t *c = vctx;
  for (size_t j = begin; j < end; j++)
    {
      const double *in[3] = { c->sp + j * c->gw, c->sq + j * c->gw, c->sc + j * c->gw };
      double *out[3] = { c->tp + j * c->gw, c->tq + j * c->gw, c->tc + j * c->gw };
      for (int i = 0; i < c->gw; i++)
        {
          int a0 = i - c->r < 0 ? 0 : i - c->r;
          int a1 = i + c->r >= c->gw ? c->gw - 1 : i + c->r;
          for (int m = 0; m < 3; m++)
            {
              double s = 0.0;
              for (int a = a0; a <= a1; a++)
                s += c->kern[a - i + c->r] * in[m][a];
              out[m][i] = s;
            }
        }
    }
  return 0;
}

/* Vertical Gaussian: t* -> s*. */
static int
blur_v (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  ctx_t *c = vctx;
  for (size_t j = begin; j < end; j++)
    {
      int b0 = (int) j - c->r < 0 ? 0 : (int) j - c->r;
      int b1 = (int) j + c->r >= c->gh ? c->gh - 1 : (int) j + c->r;
      double *out[3] = { c->sp + j * c->gw, c->sq + j * c->gw, c->sc + j * c->gw };
      const double *in[3] = { c->tp, c->tq, c->tc };
      for (int m = 0; m < 3; m++)
        {
          for (int i = 0; i < c->gw; i++)
            out[m][i] = 0.0;
          for (int b = b0; b <= b1; b++)
            {
              double wgt = c->kern[b - (int) j + c->r];
              const double *src = in[m] + (size_t) b * c->gw;
              for (int i = 0; i < c->gw; i++)
                out[m][i] += wgt * src[i];
            }
        }
    }
  return 0;
}

static inline void
lowpass_at (const ctx_t *c, double u, double v, float *lp, float *lq)
{
  /* Cell centres at (i + 0.5) g - 0.5 pixels. */
  double fu = u, fv = v;
  int i0 = (int) floor (fu), j0 = (int) floor (fv);
  double tu = fu - i0, tv = fv - j0;
  if (i0 < 0)
    i0 = 0, tu = 0;
  if (j0 < 0)
    j0 = 0, tv = 0;
  if (i0 >= c->gw - 1)
    i0 = c->gw - 1, tu = 0;
  if (j0 >= c->gh - 1)
    j0 = c->gh - 1, tv = 0;
  int i1 = i0 + 1 < c->gw ? i0 + 1 : i0, j1 = j0 + 1 < c->gh ? j0 + 1 : j0;
  size_t a = (size_t) j0 * c->gw + i0, b = (size_t) j0 * c->gw + i1;
  size_t d = (size_t) j1 * c->gw + i0, e = (size_t) j1 * c->gw + i1;
  double w00 = (1 - tu) * (1 - tv), w10 = tu * (1 - tv), w01 = (1 - tu) * tv, w11 = tu * tv;
  /* The grid holds normalised low-pass values after finish_grid. */
  *lp = (float) (w00 * c->sp[a] + w10 * c->sp[b] + w01 * c->sp[d] + w11 * c->sp[e]);
  *lq = (float) (w00 * c->sq[a] + w10 * c->sq[b] + w01 * c->sq[d] + w11 * c->sq[e]);
}

static int
apply (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  ctx_t *c = vctx;
  for (size_t y = begin; y < end; y++)
    {
      float *row = c->normal + y * c->w * 3;
      double v = (y + 0.5) / c->g - 0.5;
      for (int x = 0; x < c->w; x++)
        {
          float p, q, lp, lq;
          slopes (row + 3 * x, &p, &q);
          lowpass_at (c, (x + 0.5) / c->g - 0.5, v, &lp, &lq);
          float gx = -(p - lp), gy = -(q - lq);
          float inv = 1.f / sqrtf (gx * gx + gy * gy + 1.f);
          row[3 * x] = gx * inv;
          row[3 * x + 1] = gy * inv;
          row[3 * x + 2] = inv;
        }
    }
  return 0;
}

int
fct_flatten_normals (float *normal, int width, int height, int n, fct_pool_t *pool,
                     fct_err_t *err)
{
  if (n == 0)
    return 0;
  if (n < 0 || n > FCT_FLATTEN_MAX)
    return fct_err_set (err, FCT_EINVAL, "--flatten %d: strength must be 0 (off) to %d", n,
                        FCT_FLATTEN_MAX);
  if (width < 1 || height < 1 || width > FCT_MAX_DIM || height > FCT_MAX_DIM)
    return fct_err_set (err, FCT_EINVAL, "flatten: bad map size %dx%d", width, height);
  double sigma = fct_flatten_sigma_px (n);
  ctx_t c = { .normal = normal, .w = width, .h = height };
  c.g = (int) (sigma / 4.0);
  if (c.g < 1)
    c.g = 1;
  c.gw = (width + c.g - 1) / c.g;
  c.gh = (height + c.g - 1) / c.g;
  double sg = sigma / c.g;
  c.r = (int) ceil (3.0 * sg);
  size_t cells = (size_t) c.gw * c.gh;
  int rc = -1;
  double *mem = fct_alloc_array (cells * 6 + 2 * (size_t) c.r + 1, sizeof (double),
                                 "flatten grid", err);
  if (!mem)
    return -1;
  c.sp = mem;
  c.sq = mem + cells;
  c.sc = mem + 2 * cells;
  c.tp = mem + 3 * cells;
  c.tq = mem + 4 * cells;
  c.tc = mem + 5 * cells;
  c.kern = mem + 6 * cells;
  for (int t = -c.r; t <= c.r; t++)
    c.kern[t + c.r] = exp (-0.5 * t * t / (sg * sg));
  if (run (pool, (size_t) c.gh, block_sums, &c, err) != 0
      || run (pool, (size_t) c.gh, blur_h, &c, err) != 0
      || run (pool, (size_t) c.gh, blur_v, &c, err) != 0)
    goto done;
  for (size_t i = 0; i < cells; i++)
    {
      double cnt = c.sc[i];
      c.sp[i] = cnt > 1e-12 ? c.sp[i] / cnt : 0.0;
      c.sq[i] = cnt > 1e-12 ? c.sq[i] / cnt : 0.0;
    }
  if (run (pool, (size_t) height, apply, &c, err) != 0)
    goto done;
  rc = 0;
done:
  free (mem);
  return rc;
}
