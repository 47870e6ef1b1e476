/* synth_surface.c: the virtual painting's surface, defined continuously in
 * millimetres (facture/synth.h).
 *
 * The height field, measured toward the camera, is a sum of layers:
 *
 *   h(u, v) = D(u, v) + G + W(u, v) e^(-T / 0.25) + T(u, v) - C(u, v)
 *
 *   D  support deformation: two low sinusoids, amplitude min(3 mm, 0.5 % of
 *      the painting's longer side), so its slope stays below ~0.04 at any
 *      painting size (~2 mm over a 36 cm canvas); the slope bound matters:
 *      it sets the shadow margin (synth_render.c);
 *   G  ground (priming) thickness, 0.1 mm, a constant;
 *   W  plain canvas weave: warp and weft threads of period 0.5 mm with a
 *      sin^2 cross-section and over/under alternation sin(pi fx) sin(pi fy),
 *      0.08 mm peak to peak, turned 1.2 degrees off the stretcher, thread
 *      thickness varying +-15 % (slubs); paint fills it (the e^(-T/0.25));
 *   T  paint thickness from the strokes, in painting order: flat strokes
 *      (0.05-0.3 mm high, 2-8 mm wide, 10-40 mm long) first, then impasto
 *      strokes (crest 1-2 mm, 4-12 mm wide, 8-30 mm long), random
 *      orientations.  A stroke is a bent, tapered band: across it (t in
 *      -1..1) the profile is (1 - t^2)^2 (1 + 3 t^2) / 1.05 (paint pushed
 *      slightly toward the edges, a shallow central trough), along it (a in
 *      -1..1) the taper is 1 - a^4, the width narrows to 65 % at the ends,
 *      bristle grooves 0.4-0.8 mm apart and 0.01-0.08 mm deep run along it.
 *      Strokes combine as T = max(T, t_i) + 0.25 min(T, t_i) (wet paint
 *      pushed aside rather than stacked), softly capped at 2.6 mm (above
 *      2 mm, T = 2 + 0.6 tanh((T - 2) / 0.6));
 *   C  craquelure: grooves of half-width 0.05 mm and depth 0.08 mm
 *      ((1 - (e/w)^2)^2 across, e the distance to the nearest Voronoi
 *      bisector of a domain-warped jittered grid of ~3 mm cells), present
 *      in patches (a low-frequency mask).
 *
 * Albedo (diffuse reflectance rho, linear RGB): painted regions (a warped
 * Voronoi of ~1/3 of the painting's short side, colours from a seeded
 * palette, 1 mm soft borders); each stroke carries its own colour and lays
 * it with an opacity that fades over the last 20 % of its width and 15 % of
 * its length; a +-10 % low-frequency mottle; cracks are darker (dirt, up to
 * 50 %).  Everything is clamped to 0.05..0.85.
 *
 * Gloss: the varnish's Blinn-Phong strength ks varies as a smooth noise
 * field between 0.02 and 0.25 and vanishes in the cracks.
 *
 * Costs: one height evaluation visits the strokes registered in one 4 mm
 * grid cell (typically 5-20), one 3x3 Voronoi search for the cracks and a
 * handful of value-noise lookups: ~0.2-0.5 us.  fct_synth_surface_eval
 * takes five (height and a central-difference gradient).
 *
 * Invariants: the surface is immutable after fct_synth_surface_new, so any
 * number of threads evaluate it at once; every value depends only on the
 * seed and the point (and the painting size, which sets the deformation
 * and the region scale).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "synth_internal.h"

#define GROUND_MM 0.1
#define WEAVE_PERIOD_MM 0.5
#define WEAVE_PP_MM 0.08
#define WEAVE_ANGLE_DEG 1.2
#define WEAVE_FILL_MM 0.25
#define CRACK_HALFWIDTH_MM 0.05
#define CRACK_DEPTH_MM 0.08
#define CRACK_CELL_MM 3.0
#define STROKE_CELL_MM 4.0
#define GRID_MARGIN_MM 12.0
#define T_SOFT_MM 2.0
#define T_CAP_MM 2.6
#define KS_MIN 0.02
#define KS_MAX 0.25
#define PALETTE_MAX 10
/* Strokes are capped so that a huge painting cannot ask for unbounded memory
 * (a 2 m canvas at this density is ~150 000 strokes). */
#define MAX_STROKES 400000
#define MAX_CELL_ITEMS 40000000

typedef struct {
  double cx, cy;         /* centre, mm */
  double dx, dy;         /* unit direction along the stroke */
  double half_len;       /* mm */
  double half_w;         /* mm, at the centre */
  double bend;           /* 1/mm: centre line q = bend s^2 */
  double height;         /* crest, mm */
  double bristles;       /* grooves across */
  double groove;         /* bristle groove amplitude, mm */
  double phase;
  float colour[3];
  float opacity;
} stroke_t;

struct fct_synth_surface {
  double w_mm, h_mm;
  uint64_t seed;

  double def_amp, def_l1, def_l2, def_l3, def_ph[3], def_ca, def_sa, def_slope;
  double weave_c, weave_s;

  stroke_t *strokes;
  int nstrokes, nimpasto;
  double grid_ox, grid_oy;
  int gw, gh;
  int *cell_start; /* gw * gh + 1 */
  int *cell_items;

  double region_cell;
  int npalette;
  float palette[PALETTE_MAX][3];

  uint64_t k_noise, k_regions, k_cracks, k_under;
};

/* --- noise ------------------------------------------------------------- */

static inline double
lattice (uint64_t key, int64_t i, int64_t j)
{
  return syn_unit (syn_hash4 (key, (uint64_t) i, (uint64_t) j, 0x5bd1e995));
}

/* Value noise in [0, 1] with quintic fade (C2), lattice spacing 1. */
static double
vnoise (uint64_t key, double x, double y)
{
  double fx = floor (x), fy = floor (y);
  int64_t i = (int64_t) fx, j = (int64_t) fy;
  double tx = x - fx, ty = y - fy;
  double sx = tx * tx * tx * (tx * (tx * 6 - 15) + 10);
  double sy = ty * ty * ty * (ty * (ty * 6 - 15) + 10);
  double a = lattice (key, i, j), b = lattice (key, i + 1, j);
  double c = lattice (key, i, j + 1), d = lattice (key, i + 1, j + 1);
  double ab = a + (b - a) * sx, cd = c + (d - c) * sx;
  return ab + (cd - ab) * sy;
}

/* Three octaves, normalised to [0, 1]. */
static double
fbm3 (uint64_t key, double x, double y)
{
  return (vnoise (key, x, y) * 4 + vnoise (key + 1, 2.03 * x + 17.1, 2.03 * y - 3.7) * 2
          + vnoise (key + 2, 4.11 * x - 9.3, 4.11 * y + 5.9))
         / 7.0;
}

/* Nearest two points of a jittered grid (jitter in [0.2, 0.8] of the cell,
 * so the 3x3 neighbourhood always holds the nearest point and, wherever the
 * two nearest are close to equidistant, the second as well).  Returns the
 * distance to their bisector, in cell units, and the nearest cell. */
static double
voronoi2 (uint64_t key, double x, double y, int64_t *ci, int64_t *cj, int64_t *ci2,
          int64_t *cj2)
{
  int64_t bx = (int64_t) floor (x), by = (int64_t) floor (y);
  double d1 = 1e30, d2 = 1e30, p1x = 0, p1y = 0, p2x = 0, p2y = 0;
  int64_t i1 = bx, j1 = by, i2 = bx, j2 = by;
  for (int64_t j = by - 1; j <= by + 1; j++)
    for (int64_t i = bx - 1; i <= bx + 1; i++)
      {
        uint64_t hsh = syn_hash4 (key, (uint64_t) i, (uint64_t) j, 0x27d4eb2f);
        double px = (double) i + 0.2 + 0.6 * syn_unit (hsh);
        double py = (double) j + 0.2 + 0.6 * syn_unit (syn_mix (hsh));
        double dd = (px - x) * (px - x) + (py - y) * (py - y);
        if (dd < d1)
          {
            d2 = d1, p2x = p1x, p2y = p1y, i2 = i1, j2 = j1;
            d1 = dd, p1x = px, p1y = py, i1 = i, j1 = j;
          }
        else if (dd < d2)
          d2 = dd, p2x = px, p2y = py, i2 = i, j2 = j;
      }
  *ci = i1, *cj = j1;
  if (ci2)
    *ci2 = i2, *cj2 = j2;
  double sep = sqrt ((p2x - p1x) * (p2x - p1x) + (p2y - p1y) * (p2y - p1y));
  return sep > 0 ? (d2 - d1) / (2.0 * sep) : 1.0;
}

/* --- the layers -------------------------------------------------------- */

static double
deformation (const fct_synth_surface_t *s, double u, double v)
{
  double r = u * s->def_ca + v * s->def_sa;
  return s->def_amp
         * (0.6 * sin (2 * M_PI * u / s->def_l1 + s->def_ph[0])
              * cos (2 * M_PI * v / s->def_l2 + s->def_ph[1])
            + 0.4 * sin (2 * M_PI * r / s->def_l3 + s->def_ph[2]));
}

static double
weave (const fct_synth_surface_t *s, double u, double v)
{
  double x = (u * s->weave_c + v * s->weave_s) / WEAVE_PERIOD_MM;
  double y = (-u * s->weave_s + v * s->weave_c) / WEAVE_PERIOD_MM;
  double sx = sin (M_PI * x), sy = sin (M_PI * y);
  double c = sx * sy;      /* +1 where the warp passes over, -1 under */
  double warp = sx * sx, weft = sy * sy;
  double slub = 0.85 + 0.3 * vnoise (s->k_noise + 10, x * 0.23, y * 0.23);
  return WEAVE_PP_MM * slub * 0.5 * (warp * (1 + c) + weft * (1 - c));
}

/* Crack groove depth (mm, >= 0) and its 0..1 strength. */
static double
cracks (const fct_synth_surface_t *s, double u, double v, double *strength)
{
  *strength = 0;
  double mask = syn_smoothstep (0.38, 0.55, vnoise (s->k_cracks + 1, u / 18.0, v / 18.0));
  if (mask <= 0)
    return 0;
  double x = u / CRACK_CELL_MM, y = v / CRACK_CELL_MM;
  double wx = x + 0.35 * (vnoise (s->k_cracks + 2, x * 0.7, y * 0.7) - 0.5);
  double wy = y + 0.35 * (vnoise (s->k_cracks + 3, x * 0.7 + 31.0, y * 0.7 - 11.0) - 0.5);
  int64_t ci, cj;
  double e = voronoi2 (s->k_cracks, wx, wy, &ci, &cj, NULL, NULL) * CRACK_CELL_MM;
  if (e >= CRACK_HALFWIDTH_MM)
    return 0;
  double q = e / CRACK_HALFWIDTH_MM;
  double g = (1 - q * q) * (1 - q * q);
  *strength = g * mask;
  return CRACK_DEPTH_MM * g * mask;
}

static void
region_colour (const fct_synth_surface_t *s, double u, double v, double rgb[3])
{
  double x = u / s->region_cell, y = v / s->region_cell;
  double wx = x + 0.45 * (fbm3 (s->k_regions + 5, x * 1.3, y * 1.3) - 0.5);
  double wy = y + 0.45 * (fbm3 (s->k_regions + 9, x * 1.3 + 7.7, y * 1.3 + 2.2) - 0.5);
  int64_t i1, j1, i2, j2;
  double e = voronoi2 (s->k_regions, wx, wy, &i1, &j1, &i2, &j2) * s->region_cell;
  int p1 = (int) (syn_hash4 (s->k_regions, (uint64_t) i1, (uint64_t) j1, 77) % s->npalette);
  int p2 = (int) (syn_hash4 (s->k_regions, (uint64_t) i2, (uint64_t) j2, 77) % s->npalette);
  double w = 0.5 + 0.5 * syn_smoothstep (0.0, 1.0, e); /* 1 mm soft border */
  for (int c = 0; c < 3; c++)
    rgb[c] = w * s->palette[p1][c] + (1 - w) * s->palette[p2][c];
}

/* The core: height, and (when rgb != NULL) albedo and gloss. */
static double
eval_core (const fct_synth_surface_t *s, double u, double v, double rgb[3], double *ks)
{
  double T = 0;
  int gi = (int) floor ((u - s->grid_ox) / STROKE_CELL_MM);
  int gj = (int) floor ((v - s->grid_oy) / STROKE_CELL_MM);
  if (rgb)
    region_colour (s, u, v, rgb);
  if (gi >= 0 && gj >= 0 && gi < s->gw && gj < s->gh)
    {
      size_t cell = (size_t) gj * (size_t) s->gw + (size_t) gi;
      for (int k = s->cell_start[cell]; k < s->cell_start[cell + 1]; k++)
        {
          const stroke_t *st = &s->strokes[s->cell_items[k]];
          double ddx = u - st->cx, ddy = v - st->cy;
          double sa = ddx * st->dx + ddy * st->dy;
          if (fabs (sa) >= st->half_len)
            continue;
          double a = sa / st->half_len;
          double q = -ddx * st->dy + ddy * st->dx - st->bend * sa * sa;
          double hw = st->half_w * (1 - 0.35 * a * a);
          double t = q / hw;
          if (fabs (t) >= 1)
            continue;
          double t2 = t * t, e2 = 1 - t2;
          double prof = e2 * e2 * (1 + 3 * t2) * (1 / 1.05);
          double a2 = a * a;
          double taper = 1 - a2 * a2;
          double bristle = st->groove * sin (M_PI * st->bristles * (t + 1) + st->phase) * e2;
          double th = (st->height * prof + bristle) * taper;
          double hi = th > T ? th : T, lo = th > T ? T : th;
          T = hi + 0.25 * lo;
          if (rgb)
            {
              double alpha = st->opacity * syn_smoothstep (1.0, 0.8, fabs (t))
                             * syn_smoothstep (1.0, 0.85, fabs (a));
              for (int c = 0; c < 3; c++)
                rgb[c] += alpha * (st->colour[c] - rgb[c]);
            }
        }
    }
  if (T > T_SOFT_MM)
    T = T_SOFT_MM + (T_CAP_MM - T_SOFT_MM) * tanh ((T - T_SOFT_MM) / (T_CAP_MM - T_SOFT_MM));
  double cs;
  double crack = cracks (s, u, v, &cs);
  double h = deformation (s, u, v) + GROUND_MM + weave (s, u, v) * exp (-T / WEAVE_FILL_MM) + T
             - crack;
  if (rgb)
    {
      double mottle = 0.9 + 0.2 * fbm3 (s->k_noise + 20, u / 6.0, v / 6.0);
      double dirt = 1 - 0.5 * cs;
      for (int c = 0; c < 3; c++)
        rgb[c] = syn_clamp (rgb[c] * mottle * dirt, 0.05, 0.85);
      double g = syn_smoothstep (0.3, 0.7, fbm3 (s->k_noise + 30, u / 15.0, v / 15.0));
      *ks = (KS_MIN + (KS_MAX - KS_MIN) * g) * (1 - cs);
    }
  return h;
}

double
fct_synth_surface_height (const fct_synth_surface_t *s, double u, double v)
{
  return eval_core (s, u, v, NULL, NULL);
}

void
fct_synth_surface_eval (const fct_synth_surface_t *s, double u, double v,
                        fct_synth_sample_t *out)
{
  double rgb[3], ks;
  const double e = FCT_SYNTH_GRAD_STEP_MM;
  out->height = eval_core (s, u, v, rgb, &ks);
  out->dh_du = (eval_core (s, u + e, v, NULL, NULL) - eval_core (s, u - e, v, NULL, NULL))
               / (2 * e);
  out->dh_dv = (eval_core (s, u, v + e, NULL, NULL) - eval_core (s, u, v - e, NULL, NULL))
               / (2 * e);
  for (int c = 0; c < 3; c++)
    out->albedo[c] = (float) rgb[c];
  out->specular = (float) ks;
}

double
fct_synth_surface_ir (const fct_synth_surface_t *s, double u, double v)
{
  /* Underdrawing: contour lines of a smooth field at 8 mm scale, drawn
   * where the field crosses 0.5 (line ~0.25 mm wide, varying pressure),
   * plus hatching in the darker half of a second field.  Chalk ground
   * reflects ~0.8 in the near infrared; carbon lines absorb. */
  double f = fbm3 (s->k_under, u / 8.0, v / 8.0);
  double gx = (fbm3 (s->k_under, (u + 0.05) / 8.0, v / 8.0)
               - fbm3 (s->k_under, (u - 0.05) / 8.0, v / 8.0)) / 0.1;
  double gy = (fbm3 (s->k_under, u / 8.0, (v + 0.05) / 8.0)
               - fbm3 (s->k_under, u / 8.0, (v - 0.05) / 8.0)) / 0.1;
  double gl = sqrt (gx * gx + gy * gy) + 1e-6;
  double dist = fabs (f - 0.5) / gl; /* mm to the contour */
  double pressure = 0.5 + 0.5 * vnoise (s->k_under + 3, u / 3.0, v / 3.0);
  double line = pressure * exp (-(dist * dist) / (0.12 * 0.12));
  double shade = syn_smoothstep (0.45, 0.3, fbm3 (s->k_under + 7, u / 12.0, v / 12.0));
  double hatch = 0.5 + 0.5 * sin (2 * M_PI * (u + v) / 0.9);
  double dark = syn_clamp (line + 0.35 * shade * hatch * hatch, 0, 1);
  double rgb[3], ks;
  eval_core (s, u, v, rgb, &ks);
  /* Most paints are partly transparent in the IR; lead white scatters. */
  double paint = 0.9 + 0.1 * (rgb[0] + rgb[1] + rgb[2]) / 3.0;
  return syn_clamp (0.8 * paint * (1 - 0.7 * dark), 0.0, 1.0);
}

/* --- building ---------------------------------------------------------- */

static void
make_palette (fct_synth_surface_t *s, syn_rng_t *r)
{
  s->npalette = 6 + (int) (syn_rng_unit (r) * 4); /* 6..9 */
  for (int p = 0; p < s->npalette; p++)
    {
      double light = syn_rng_range (r, 0.08, 0.7);
      double sat = syn_rng_range (r, 0.1, 0.75);
      double hue = syn_rng_range (r, 0, 2 * M_PI);
      for (int c = 0; c < 3; c++)
        {
          double tint = cos (hue - c * 2 * M_PI / 3);
          s->palette[p][c] = (float) syn_clamp (light * (1 + sat * tint), 0.05, 0.85);
        }
    }
}

static void
make_stroke (fct_synth_surface_t *s, syn_rng_t *r, bool impasto, stroke_t *st)
{
  double m = GRID_MARGIN_MM * 0.5;
  st->cx = syn_rng_range (r, -m, s->w_mm + m);
  st->cy = syn_rng_range (r, -m, s->h_mm + m);
  double ang = syn_rng_range (r, 0, M_PI);
  st->dx = cos (ang);
  st->dy = sin (ang);
  if (impasto)
    {
      st->half_len = 0.5 * syn_rng_range (r, 8, 30);
      st->half_w = 0.5 * syn_rng_range (r, 4, 12);
      st->height = syn_rng_range (r, 1.0, 2.0);
      st->groove = syn_rng_range (r, 0.03, 0.08);
    }
  else
    {
      st->half_len = 0.5 * syn_rng_range (r, 10, 40);
      st->half_w = 0.5 * syn_rng_range (r, 2, 8);
      st->height = syn_rng_range (r, 0.05, 0.3);
      st->groove = syn_rng_range (r, 0.01, 0.03);
    }
  st->bend = syn_rng_range (r, -1, 1) * 0.25 / (st->half_len * 2);
  /* Bristle clumps every 0.4-0.8 mm. */
  st->bristles = 2 * st->half_w / syn_rng_range (r, 0.4, 0.8);
  st->phase = syn_rng_range (r, 0, 2 * M_PI);
  st->opacity = (float) syn_rng_range (r, 0.85, 1.0);
  double base[3];
  region_colour (s, st->cx, st->cy, base);
  bool own = syn_rng_unit (r) < 0.4;
  int p = (int) (syn_rng_unit (r) * s->npalette) % s->npalette;
  for (int c = 0; c < 3; c++)
    {
      double col = own ? s->palette[p][c] : base[c];
      col *= syn_rng_range (r, 0.85, 1.15);
      st->colour[c] = (float) syn_clamp (col, 0.05, 0.85);
    }
}

/* Registers every stroke in the grid cells its bounding box touches, in
 * painting order (compressed rows: cell_start / cell_items). */
static int
build_grid (fct_synth_surface_t *s, fct_err_t *err)
{
  s->grid_ox = -GRID_MARGIN_MM;
  s->grid_oy = -GRID_MARGIN_MM;
  s->gw = (int) ceil ((s->w_mm + 2 * GRID_MARGIN_MM) / STROKE_CELL_MM);
  s->gh = (int) ceil ((s->h_mm + 2 * GRID_MARGIN_MM) / STROKE_CELL_MM);
  size_t ncell = (size_t) s->gw * (size_t) s->gh;
  s->cell_start = fct_calloc_array (ncell + 1, sizeof (int), "synth stroke grid", err);
  if (!s->cell_start)
    return -1;
  for (int pass = 0; pass < 2; pass++)
    {
      size_t total = 0;
      for (int k = 0; k < s->nstrokes; k++)
        {
          const stroke_t *st = &s->strokes[k];
          double ext = st->half_len + st->half_w + fabs (st->bend) * st->half_len * st->half_len;
          int i0 = (int) floor ((st->cx - ext - s->grid_ox) / STROKE_CELL_MM);
          int i1 = (int) floor ((st->cx + ext - s->grid_ox) / STROKE_CELL_MM);
          int j0 = (int) floor ((st->cy - ext - s->grid_oy) / STROKE_CELL_MM);
          int j1 = (int) floor ((st->cy + ext - s->grid_oy) / STROKE_CELL_MM);
          i0 = i0 < 0 ? 0 : i0;
          j0 = j0 < 0 ? 0 : j0;
          i1 = i1 >= s->gw ? s->gw - 1 : i1;
          j1 = j1 >= s->gh ? s->gh - 1 : j1;
          for (int j = j0; j <= j1; j++)
            for (int i = i0; i <= i1; i++)
              {
                size_t cell = (size_t) j * (size_t) s->gw + (size_t) i;
                if (pass == 0)
                  s->cell_start[cell + 1]++;
                else
                  s->cell_items[s->cell_start[cell]++] = k;
                total++;
              }
        }
      if (pass == 0)
        {
          if (total > MAX_CELL_ITEMS)
            return fct_err_set (err, FCT_ERANGE,
                                "synth: %zu stroke-grid entries exceed the cap of %d; "
                                "make a smaller painting",
                                total, MAX_CELL_ITEMS);
          for (size_t c = 0; c < ncell; c++)
            s->cell_start[c + 1] += s->cell_start[c];
          s->cell_items = fct_alloc_array (total ? total : 1, sizeof (int), "synth stroke grid",
                                           err);
          if (!s->cell_items)
            return -1;
        }
    }
  /* The fill advanced each start to the next cell's start: shift back. */
  for (size_t c = ncell; c > 0; c--)
    s->cell_start[c] = s->cell_start[c - 1];
  s->cell_start[0] = 0;
  return 0;
}

int
fct_synth_surface_new (const fct_synth_params_t *p, double w_mm, double h_mm,
                       fct_synth_surface_t **surf, fct_err_t *err)
{
  *surf = NULL;
  if (!(w_mm > 0 && h_mm > 0 && w_mm < 1e5 && h_mm < 1e5))
    return fct_err_set (err, FCT_EINVAL, "synth: painting size %g x %g mm is out of range",
                        w_mm, h_mm);
  fct_synth_surface_t *s = calloc (1, sizeof *s);
  if (!s)
    return fct_err_set (err, FCT_ENOMEM, "synth: out of memory for the surface");
  s->w_mm = w_mm;
  s->h_mm = h_mm;
  s->seed = p->seed;
  s->k_noise = syn_hash4 (p->seed, SYN_STREAM_NOISE_FIELDS, 0, 0);
  s->k_regions = syn_hash4 (p->seed, SYN_STREAM_REGIONS, 0, 0);
  s->k_cracks = syn_hash4 (p->seed, SYN_STREAM_CRACKS, 0, 0);
  s->k_under = syn_hash4 (p->seed, SYN_STREAM_UNDERDRAWING, 0, 0);

  syn_rng_t rd = { syn_hash4 (p->seed, SYN_STREAM_DEFORM, 0, 0), 0 };
  double longer = w_mm > h_mm ? w_mm : h_mm;
  s->def_amp = fmin (3.0, 0.005 * longer);
  s->def_l1 = 2.0 * w_mm;
  s->def_l2 = 2.0 * h_mm;
  s->def_l3 = 1.5 * longer;
  for (int k = 0; k < 3; k++)
    s->def_ph[k] = syn_rng_range (&rd, 0, 2 * M_PI);
  double da = syn_rng_range (&rd, 0, M_PI);
  s->def_ca = cos (da);
  s->def_sa = sin (da);
  s->def_slope = s->def_amp * 2 * M_PI
                 * (0.6 / s->def_l1 + 0.6 / s->def_l2 + 0.4 / s->def_l3);
  s->weave_c = cos (WEAVE_ANGLE_DEG * M_PI / 180);
  s->weave_s = sin (WEAVE_ANGLE_DEG * M_PI / 180);

  double shorter = w_mm < h_mm ? w_mm : h_mm;
  s->region_cell = fmax (8.0, shorter / 3.0);
  syn_rng_t rp = { syn_hash4 (p->seed, SYN_STREAM_REGIONS, 1, 0), 0 };
  make_palette (s, &rp);

  /* Stroke counts from coverage: flat strokes cover the area ~1.2 times,
   * impasto ~0.6 times (mean areas ~80 and ~110 mm^2). */
  double area = (w_mm + GRID_MARGIN_MM) * (h_mm + GRID_MARGIN_MM);
  double nflat = ceil (1.2 * area / 80.0), nimp = ceil (0.6 * area / 110.0);
  if (nflat + nimp > MAX_STROKES)
    {
      free (s);
      return fct_err_set (err, FCT_ERANGE,
                          "synth: a %.0f x %.0f mm painting needs %.0f strokes, more than "
                          "the cap of %d; make a smaller painting",
                          w_mm, h_mm, nflat + nimp, MAX_STROKES);
    }
  s->nstrokes = (int) (nflat + nimp);
  s->nimpasto = (int) nimp;
  s->strokes = fct_calloc_array ((size_t) s->nstrokes, sizeof (stroke_t), "synth strokes", err);
  if (!s->strokes)
    {
      free (s);
      return -1;
    }
  syn_rng_t rs = { syn_hash4 (p->seed, SYN_STREAM_STROKES, 0, 0), 0 };
  for (int k = 0; k < s->nstrokes; k++)
    make_stroke (s, &rs, k >= (int) nflat, &s->strokes[k]);
  if (build_grid (s, err) < 0)
    {
      fct_synth_surface_destroy (&s);
      return -1;
    }
  *surf = s;
  return 0;
}

void
fct_synth_surface_destroy (fct_synth_surface_t **surf_p)
{
  if (!surf_p || !*surf_p)
    return;
  fct_synth_surface_t *s = *surf_p;
  free (s->strokes);
  free (s->cell_start);
  free (s->cell_items);
  free (s);
  *surf_p = NULL;
}

void
fct_synth_surface_info (const fct_synth_surface_t *s, fct_synth_surface_info_t *info)
{
  memset (info, 0, sizeof *info);
  info->strokes = s->nstrokes;
  info->impasto_strokes = s->nimpasto;
  info->deformation_mm = s->def_amp;
  info->weave_mm = WEAVE_PP_MM;
  info->weave_period_mm = WEAVE_PERIOD_MM;
  info->crack_depth_mm = CRACK_DEPTH_MM;
  info->crack_halfwidth_mm = CRACK_HALFWIDTH_MM;
  info->crack_cell_mm = CRACK_CELL_MM;
  /* Highest point above the support: ground + capped paint + weave. */
  info->relief_max_mm = GROUND_MM + T_CAP_MM + WEAVE_PP_MM * 1.15;
  info->max_support_slope = s->def_slope;
  info->ks_min = KS_MIN;
  info->ks_max = KS_MAX;
}
