/* synth_shadow.c: cast shadows on a height field under a near point light,
 * through a maximum mipmap (facture/synth.h).
 *
 * Why not a plain march: at the dome's lowest tier (10 degrees, less at the
 * far side of a tile) a 2 mm impasto ridge throws a shadow ~11 mm long,
 * about 300 px at 660 DPI, and a full tile is 16 Mpx x 90 lights.  Marching
 * every pixel pixel-by-pixel would cost ~10^11 steps.
 *
 * The scheme (after Tevs, Ihrke, Seidel, "Maximum mipmaps for fast,
 * accurate, and scalable dynamic height field rendering", I3D 2008):
 *   - the surface between sample centres is bilinear; level 0 holds, per
 *     cell of 2x2 samples, the largest of its four corners, which bounds the
 *     bilinear patch; level L holds the maximum of 2^L x 2^L cells;
 *   - the ray from the surface point toward the light rises linearly in
 *     height with horizontal distance (a straight line in 3D to a point at
 *     finite distance), so along it the ray height only grows;
 *   - at the current position the march climbs to the coarsest block whose
 *     maximum is below the ray's height there, and jumps to where the ray
 *     leaves that block (nothing inside can reach the ray, which only
 *     rises); when even the cell at level 0 is not below, the bilinear
 *     patch is tested at the ray's middle and exit in that cell;
 *   - the march stops lit when the ray is above the global maximum, leaves
 *     the grid, or reaches the light's foot point.
 * Typical cost: a few tens of steps per pixel even at grazing light.
 *
 * The caller gives the grid a margin around the tile large enough for the
 * tallest occluder at the lowest light (synth_render.c computes it).
 * Invariants: the map is immutable after fct_synth_hmap_new; any number of
 * threads query it at once.
 */
#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "synth_internal.h"

#define MAX_LEVELS 20

struct fct_synth_hmap {
  int w, h;               /* samples */
  double pitch_mm;
  float *z;               /* w * h samples */
  int nlev;
  int lw[MAX_LEVELS], lh[MAX_LEVELS];
  float *lev[MAX_LEVELS]; /* level L: lw[L] x lh[L] block maxima */
  float zmax;
};

int
fct_synth_hmap_new (const float *heights, int w, int h, double pitch_mm,
                    fct_synth_hmap_t **hm, fct_err_t *err)
{
  *hm = NULL;
  if (w < 2 || h < 2 || w > 4 * FCT_MAX_DIM || h > 4 * FCT_MAX_DIM || !(pitch_mm > 0))
    return fct_err_set (err, FCT_EINVAL, "synth shadow map: bad size %d x %d or pitch %g", w, h,
                        pitch_mm);
  fct_synth_hmap_t *m = calloc (1, sizeof *m);
  if (!m)
    return fct_err_set (err, FCT_ENOMEM, "synth shadow map: out of memory");
  m->w = w;
  m->h = h;
  m->pitch_mm = pitch_mm;
  size_t n = (size_t) w * (size_t) h;
  m->z = fct_alloc_array (n, sizeof (float), "synth shadow height grid", err);
  if (!m->z)
    {
      free (m);
      return -1;
    }
  memcpy (m->z, heights, n * sizeof (float));
  /* Level 0: cells between samples. */
  m->lw[0] = w - 1;
  m->lh[0] = h - 1;
  m->nlev = 1;
  while (m->nlev < MAX_LEVELS && (m->lw[m->nlev - 1] > 1 || m->lh[m->nlev - 1] > 1))
    {
      m->lw[m->nlev] = (m->lw[m->nlev - 1] + 1) / 2;
      m->lh[m->nlev] = (m->lh[m->nlev - 1] + 1) / 2;
      m->nlev++;
    }
  for (int l = 0; l < m->nlev; l++)
    {
      m->lev[l] = fct_alloc_array ((size_t) m->lw[l] * (size_t) m->lh[l], sizeof (float),
                                   "synth shadow mipmap", err);
      if (!m->lev[l])
        {
          fct_synth_hmap_destroy (&m);
          return -1;
        }
    }
  for (int j = 0; j < m->lh[0]; j++)
    for (int i = 0; i < m->lw[0]; i++)
      {
        const float *a = m->z + (size_t) j * w + i, *b = a + w;
        float mx = fmaxf (fmaxf (a[0], a[1]), fmaxf (b[0], b[1]));
        m->lev[0][(size_t) j * m->lw[0] + i] = mx;
      }
  for (int l = 1; l < m->nlev; l++)
    for (int j = 0; j < m->lh[l]; j++)
      for (int i = 0; i < m->lw[l]; i++)
        {
          float mx = -FLT_MAX;
          for (int dj = 0; dj < 2; dj++)
            for (int di = 0; di < 2; di++)
              {
                int ci = 2 * i + di, cj = 2 * j + dj;
                if (ci < m->lw[l - 1] && cj < m->lh[l - 1])
                  mx = fmaxf (mx, m->lev[l - 1][(size_t) cj * m->lw[l - 1] + ci]);
              }
          m->lev[l][(size_t) j * m->lw[l] + i] = mx;
        }
  m->zmax = m->lev[m->nlev - 1][0];
  *hm = m;
  return 0;
}

void
fct_synth_hmap_destroy (fct_synth_hmap_t **hm_p)
{
  if (!hm_p || !*hm_p)
    return;
  fct_synth_hmap_t *m = *hm_p;
  for (int l = 0; l < m->nlev; l++)
    free (m->lev[l]);
  free (m->z);
  free (m);
  *hm_p = NULL;
}

double
fct_synth_hmap_height (const fct_synth_hmap_t *m, double gx, double gy)
{
  gx = syn_clamp (gx, 0, m->w - 1);
  gy = syn_clamp (gy, 0, m->h - 1);
  int i = (int) gx, j = (int) gy;
  if (i > m->w - 2)
    i = m->w - 2;
  if (j > m->h - 2)
    j = m->h - 2;
  double tx = gx - i, ty = gy - j;
  const float *a = m->z + (size_t) j * m->w + i, *b = a + m->w;
  double top = a[0] + (a[1] - a[0]) * tx, bot = b[0] + (b[1] - b[0]) * tx;
  return top + (bot - top) * ty;
}

/* Distance along the ray (unit horizontal direction ux, uy) from (x, y) to
 * where it leaves the box [x0, x1] x [y0, y1]. */
static inline double
box_exit (double x, double y, double ux, double uy, double x0, double x1, double y0, double y1)
{
  double tx = ux > 0 ? (x1 - x) / ux : (ux < 0 ? (x0 - x) / ux : DBL_MAX);
  double ty = uy > 0 ? (y1 - y) / uy : (uy < 0 ? (y0 - y) / uy : DBL_MAX);
  double t = tx < ty ? tx : ty;
  return t > 0 ? t : 0;
}

bool
fct_synth_hmap_shadowed (const fct_synth_hmap_t *m, double gx, double gy, double lx, double ly,
                         double lz_mm, double bias_mm)
{
  double hp = fct_synth_hmap_height (m, gx, gy) + bias_mm;
  double ddx = lx - gx, ddy = ly - gy;
  double dist = sqrt (ddx * ddx + ddy * ddy);
  if (dist < 1e-9 || lz_mm <= hp)
    return false; /* light straight above, or below the point (attached shadow) */
  double ux = ddx / dist, uy = ddy / dist;
  double slope = (lz_mm - hp) / dist; /* mm of ray rise per px */
  /* Where the ray leaves the grid of cells [0, w-1] x [0, h-1]. */
  double dend = box_exit (gx, gy, ux, uy, 0, m->w - 1, 0, m->h - 1);
  if (dend > dist)
    dend = dist;
  const double eps = 1e-7;
  /* Reciprocals for the block exits; an axis the ray does not move along
   * never limits the exit. */
  if (fabs (ux) < 1e-12)
    ux = 0;
  if (fabs (uy) < 1e-12)
    uy = 0;
  double iux = ux != 0 ? 1 / ux : 0, iuy = uy != 0 ? 1 / uy : 0;
  const int lw0 = m->lw[0], lh0 = m->lh[0];
  double d = 0;
  int level = 0;
  /* Every step leaves a block; a ray crosses at most w + h cells, so this
   * bound only guards against a floating-point corner we did not foresee. */
  long steps = 0, max_steps = 8L * (m->w + m->h) + 1000;
  while (d < dend && steps++ < max_steps)
    {
      double z = hp + slope * d;
      if (z > m->zmax)
        return false;
      double x = gx + ux * d, y = gy + uy * d;
      if (x < 0 || y < 0)
        return false;
      /* The cell the ray is entering: a position exactly on a cell edge
       * (pixel centres are grid corners) belongs to the cell ahead, so
       * that the exit distance below is never zero. */
      int ci = (int) x, cj = (int) y;
      if (ux < 0 && x == (double) ci)
        ci--;
      if (uy < 0 && y == (double) cj)
        cj--;
      if (ci < 0 || cj < 0 || ci >= lw0 || cj >= lh0)
        return false;
      /* Climb while the next coarser block is below the ray. */
      while (level + 1 < m->nlev
             && m->lev[level + 1][(size_t) (cj >> (level + 1)) * m->lw[level + 1]
                                  + (ci >> (level + 1))]
                  < z)
        level++;
      /* Descend until a block is below the ray or we are at a cell. */
      while (level > 0 && m->lev[level][(size_t) (cj >> level) * m->lw[level] + (ci >> level)] >= z)
        level--;
      double size = (double) (1 << level);
      double x0 = (double) (ci >> level) * size, y0 = (double) (cj >> level) * size;
      double tx = ux > 0 ? (x0 + size - x) * iux : (ux < 0 ? (x0 - x) * iux : 1e300);
      double ty = uy > 0 ? (y0 + size - y) * iuy : (uy < 0 ? (y0 - y) * iuy : 1e300);
      double dexit = d + (tx < ty ? tx : ty);
      if (level == 0 && m->lev[0][(size_t) cj * lw0 + ci] >= z)
        {
          /* The bilinear patch against the ray at its middle and exit in
           * the cell (the entry was the previous cell's exit, or the point
           * itself). */
          double dm = 0.5 * (d + dexit);
          double de = dexit < dend ? dexit : dend;
          double probe[2] = { dm, de };
          const float *a = m->z + (size_t) cj * m->w + ci, *b = a + m->w;
          for (int k = 0; k < 2; k++)
            {
              double tpx = syn_clamp (gx + ux * probe[k] - ci, 0, 1);
              double tpy = syn_clamp (gy + uy * probe[k] - cj, 0, 1);
              double top = a[0] + (a[1] - a[0]) * tpx, bot = b[0] + (b[1] - b[0]) * tpx;
              if (top + (bot - top) * tpy > hp + slope * probe[k])
                return true;
            }
        }
      d = dexit + eps;
    }
  return false;
}
