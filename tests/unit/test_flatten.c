/* test_flatten.c: the low-frequency removal of normals.
 *
 * A height field = tilt + a broad bump + fine detail, its normals computed
 * analytically.  Flattening with sigma = 64 px (N = 64) must remove the
 * tilt and most of the bump and keep the detail: the result is compared
 * with the normals of the detail alone.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "facture/flatten.h"
#include "facture/pool.h"

#define W 512
#define H 384

/* Slopes of the three parts at pixel (x, y); y up in the surface frame, so
 * the image row index grows against +y. */
static void
slopes (int x, int y, int parts, double *hx, double *hy)
{
  double X = x + 0.5, Y = H - (y + 0.5);
  *hx = *hy = 0;
  if (parts & 1) /* tilt: 0.15 in x, -0.1 in y (8.5 and 5.7 degrees) */
    *hx += 0.15, *hy += -0.10;
  if (parts & 2) /* bump: amplitude 40 px, width 150 px (max slope ~0.16) */
    {
      double dx = X - W / 2.0, dy = Y - H / 2.0, s = 150;
      double g = 40 * exp (-(dx * dx + dy * dy) / (2 * s * s));
      *hx += -g * dx / (s * s);
      *hy += -g * dy / (s * s);
    }
  if (parts & 4) /* detail: period 16 px, max slope 0.2 (11 degrees) */
    {
      double k = 2 * M_PI / 16, a = 0.2 / k;
      *hx += a * k * cos (k * X) * sin (k * Y);
      *hy += a * k * sin (k * X) * cos (k * Y);
    }
}

static void
make (float *n, int parts)
{
  for (int y = 0; y < H; y++)
    for (int x = 0; x < W; x++)
      {
        double hx, hy;
        slopes (x, y, parts, &hx, &hy);
        double l = sqrt (hx * hx + hy * hy + 1);
        float *p = n + 3 * ((size_t) y * W + x);
        p[0] = (float) (-hx / l);
        p[1] = (float) (-hy / l);
        p[2] = (float) (1 / l);
      }
}

static double
mean_angle (const float *a, const float *b)
{
  double s = 0;
  for (size_t i = 0; i < (size_t) W * H; i++)
    {
      const float *p = a + 3 * i, *q = b + 3 * i;
      double cx = p[1] * q[2] - p[2] * q[1], cy = p[2] * q[0] - p[0] * q[2];
      double cz = p[0] * q[1] - p[1] * q[0], d = p[0] * q[0] + p[1] * q[1] + p[2] * q[2];
      s += atan2 (sqrt (cx * cx + cy * cy + cz * cz), d) * 180 / M_PI;
    }
  return s / ((double) W * H);
}

int
main (void)
{
  size_t n = (size_t) W * H * 3;
  float *all = malloc (n * sizeof (float)), *detail = malloc (n * sizeof (float));
  float *copy = malloc (n * sizeof (float));
  REQUIRE (all && detail && copy);
  make (all, 1 | 2 | 4);
  make (detail, 4);
  fct_err_t err;
  fct_err_clear (&err);

  /* The mapping of docs/fit.md. */
  CHECK_NEAR (fct_flatten_sigma_px (30), 4096.0 / 30, 1e-9);
  CHECK_NEAR (fct_flatten_sigma_px (64), 64.0, 1e-9);

  /* N = 0 is the identity; a negative or huge N is refused. */
  memcpy (copy, all, n * sizeof (float));
  CHECK (fct_flatten_normals (copy, W, H, 0, NULL, &err) == 0);
  CHECK (memcmp (copy, all, n * sizeof (float)) == 0);
  CHECK (fct_flatten_normals (copy, W, H, -1, NULL, &err) == -1 && err.code == FCT_EINVAL);
  fct_err_clear (&err);
  CHECK (fct_flatten_normals (copy, W, H, FCT_FLATTEN_MAX + 1, NULL, &err) == -1);
  fct_err_clear (&err);

  double before = mean_angle (all, detail);
  memcpy (copy, all, n * sizeof (float));
  REQUIRE (fct_flatten_normals (copy, W, H, 64, NULL, &err) == 0);
  double after = mean_angle (copy, detail);
  fprintf (stderr, "flatten N=64: mean angle to the detail-only normals %.3f -> %.3f deg\n",
           before, after);
  /* The tilt (10 deg) is removed exactly (measured 0.000 deg alone) and the
   * detail kept exactly (0.000 alone); the bump (width 150 px against the
   * low-pass's 64) keeps the band-pass part of its slope, a difference of
   * Gaussians: measured 1.35 deg of its 7.5 deg mean.  Bound 2.0 deg mean,
   * and at least 5x better than before (measured 8.4x). */
  CHECK (after < 2.0);
  CHECK (after < before / 5);
  /* If the detail had been removed the error would be its own mean angle
   * (about 4.6 deg): check the detail's slope amplitude survives within
   * 5 % (period 16 px is 4 sigma below the cutoff: response ~1). */
  double sa = 0, sd = 0;
  for (size_t i = 0; i < (size_t) W * H; i++)
    {
      sa += copy[3 * i] * copy[3 * i];
      sd += detail[3 * i] * detail[3 * i];
    }
  CHECK_NEAR (sqrt (sa / sd), 1.0, 0.05);
  /* The mean normal of the flattened map points at the camera: mean nx, ny
   * below 0.005 (the tilt was 0.15 / 0.1). */
  double mx = 0, my = 0;
  for (size_t i = 0; i < (size_t) W * H; i++)
    mx += copy[3 * i], my += copy[3 * i + 1];
  mx /= (double) W * H;
  my /= (double) W * H;
  CHECK (fabs (mx) < 0.005 && fabs (my) < 0.005);

  /* The pool gives the same answer as the calling thread alone (each task
   * writes disjoint rows; 1e-6 allows nothing but float noise). */
  fct_pool_t *pool = NULL;
  REQUIRE (fct_pool_new (2, &pool, &err) == 0);
  float *copy2 = malloc (n * sizeof (float));
  REQUIRE (copy2);
  memcpy (copy2, all, n * sizeof (float));
  REQUIRE (fct_flatten_normals (copy2, W, H, 64, pool, &err) == 0);
  double dmax = 0;
  for (size_t i = 0; i < n; i++)
    dmax = fmax (dmax, fabs (copy2[i] - copy[i]));
  CHECK (dmax < 1e-6);
  /* Unit length everywhere. */
  double lmax = 0;
  for (size_t i = 0; i < (size_t) W * H; i++)
    {
      double l = sqrt (copy2[3 * i] * copy2[3 * i] + copy2[3 * i + 1] * copy2[3 * i + 1]
                       + copy2[3 * i + 2] * copy2[3 * i + 2]);
      lmax = fmax (lmax, fabs (l - 1));
    }
  CHECK (lmax < 1e-5);
  fct_pool_destroy (&pool);
  CHECK (pool == NULL);
  free (all);
  free (detail);
  free (copy);
  free (copy2);
  return fct_check_done ();
}
