/* synth_render.c: one tile of the virtual painting under the dome, and the
 * flat-field set (facture/synth.h, docs/synth.md "Image formation").
 *
 * A tile is first sampled: every pixel centre t of the tile is mapped
 * through the tile's true pose to the painting (P = nominal + offset + c +
 * R (t - c)), where the surface is evaluated: height, gradient (turned into
 * the tile frame: the tile's photograph sees the painting rotated), albedo,
 * gloss.  Around the tile, a margin of heights only is sampled the same way
 * for the cast-shadow map (occluders outside the frame throw shadows into
 * it).  That costs ~5 surface evaluations per tile pixel plus one per
 * margin pixel, once per tile, and holds 8 floats per tile pixel plus the
 * height grid and its maximum mipmap (~0.6 GB for a 4896 x 3263 tile).
 *
 * Each light's photograph is then formed pixel by pixel (camera fixed to
 * the dome, telecentric: view direction (0, 0, 1); LED k at L_k, mm):
 *   p      = (x_mm, y_mm, h)                   the surface point, dome frame
 *   w      = (L_k - p) / |L_k - p|,  r = |L_k - p|
 *   E      = gain (R / r)^2 max(0, n.w) V       V = 0 in cast shadow, else 1
 *   H      = (w + (0, 0, 1)) / |w + (0, 0, 1)|
 *   value  = E (rho_c + ks (m + 8) / 8 max(0, n.H)^m)
 * that is, pi times a Lambertian rho/pi plus a normalised Blinn-Phong lobe
 * ks (m + 8) / (8 pi) (n.H)^m, so a white Lambertian (rho = 1) facing an
 * LED at r = R reads exactly `gain`.  Then sensor noise, nearly Gaussian
 * (Irwin-Hall of 4 uniforms) with variance value / full_well +
 * (read / full_well)^2, drawn from a hash of (seed, tile, light, pixel,
 * channel); then a clip to [0, 1] (highlights may
 * clip, as in real captures); then the sRGB curve (JPEG only) and
 * quantisation by the writer (8 bits JPEG, 16 bits TIFF/PNG).
 *
 * Lights run in parallel on the pool, one image per participant at a time,
 * each streamed to its writer in strips of 32 rows, so memory beyond the
 * tile's maps is a strip per thread.  Each image depends only on its own
 * inputs and hashes: bytes do not depend on the number of threads.
 *
 * The flat-field set is the same formula on a flat Lambertian target at
 * z = 0 of reflectance white_reflectance, without gloss or shadow.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "facture/color.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "synth_internal.h"

#define STRIP_ROWS 32
#define MAX_MARGIN_PX 4096
/* Specular terms below this are not computed (saves a pow per pixel). */
#define SPEC_FLOOR 1e-7

void
syn_ctx_prepare (syn_ctx_t *ctx)
{
  for (int i = 0; i <= SYN_SRGB_LUT; i++)
    ctx->srgb_lut[i] = fct_linear_to_srgb ((float) i / SYN_SRGB_LUT);
  ctx->pitch_mm = syn_pitch_mm (ctx->p->dpi);
  if (ctx->p->full_well_e > 0)
    {
      double rn = ctx->p->read_noise_e / ctx->p->full_well_e;
      ctx->inv_full_well = 1.0 / ctx->p->full_well_e;
      ctx->read_var = rn * rn;
    }
  /* The lowest elevation of any LED seen from any tile corner. */
  double tan_min = 1e9;
  int cx[2] = { 0, ctx->p->tile_w - 1 }, cy[2] = { 0, ctx->p->tile_h - 1 };
  for (size_t k = 0; k < ctx->dome->count; k++)
    for (int a = 0; a < 2; a++)
      for (int b = 0; b < 2; b++)
        {
          fct_vec3_t c = syn_pixel_mm (ctx, cx[a], cy[b]);
          fct_vec3_t l = ctx->dome->led_mm[k];
          double hor = hypot (l.x - c.x, l.y - c.y);
          if (hor > 1e-9)
            tan_min = fmin (tan_min, l.z / hor);
        }
  /* An occluder of height H (paint relief plus a crack under the point)
   * at distance d shadows the point if H + s d > d tan(el), s the support's
   * slope bound: d < H / (tan(el) - s). */
  double hrel = ctx->info.relief_max_mm + ctx->info.crack_depth_mm;
  double denom = tan_min - ctx->info.max_support_slope;
  double d_mm = denom > 0.01 ? hrel / denom : MAX_MARGIN_PX * ctx->pitch_mm;
  int m = (int) ceil (d_mm / ctx->pitch_mm) + 2;
  ctx->margin_px = m > MAX_MARGIN_PX ? MAX_MARGIN_PX : m;
  /* Bilinear cells depart from the true surface by up to ~curvature x
   * pitch^2 / 8: ~0.001 mm on the weave, ~0.01 mm across a crack.  The
   * start bias keeps the ray from grazing its own cell. */
  ctx->bias_mm = 0.004;
}

fct_vec3_t
syn_pixel_mm (const syn_ctx_t *ctx, int x, int y)
{
  return fct_dome_pixel_mm (x, y, ctx->p->tile_w, ctx->p->tile_h, ctx->p->dpi);
}

static inline float
encode (const syn_ctx_t *ctx, double v)
{
  if (ctx->p->format != FCT_SYNTH_JPEG)
    return (float) v;
  double f = v * SYN_SRGB_LUT;
  int i = (int) f;
  if (i >= SYN_SRGB_LUT)
    return ctx->srgb_lut[SYN_SRGB_LUT];
  double t = f - i;
  return (float) (ctx->srgb_lut[i] + (ctx->srgb_lut[i + 1] - ctx->srgb_lut[i]) * t);
}

/* Noise, clip, encode one linear value. */
static inline float
expose (const syn_ctx_t *ctx, double v, uint64_t h)
{
  if (ctx->inv_full_well > 0)
    v += sqrt ((v > 0 ? v : 0) * ctx->inv_full_well + ctx->read_var) * syn_gauss_fast (h);
  v = syn_clamp (v, 0.0, 1.0);
  return encode (ctx, v);
}

/* --- sampling a tile ----------------------------------------------------- */

typedef struct {
  const syn_ctx_t *ctx;
  const fct_synth_pose_t *pose;
  syn_tile_t *tile;
  float *grid;
  int gw, gh, m;
  double ca, sa;
} sample_job_t;

static int
sample_rows (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  sample_job_t *j = vctx;
  const syn_ctx_t *ctx = j->ctx;
  syn_tile_t *t = j->tile;
  double pitch = ctx->pitch_mm;
  for (size_t gj = begin; gj < end; gj++)
    {
      int y = (int) gj - j->m;
      for (int gi = 0; gi < j->gw; gi++)
        {
          int x = gi - j->m;
          double px, py;
          fct_synth_tile_to_painting (j->pose, t->w, t->h, x + 0.5, y + 0.5, &px, &py);
          double u = px * pitch, v = py * pitch;
          float hval;
          if (x >= 0 && y >= 0 && x < t->w && y < t->h)
            {
              fct_synth_sample_t s;
              fct_synth_surface_eval (ctx->surf, u, v, &s);
              double gx = j->ca * s.dh_du + j->sa * s.dh_dv;
              double gy = -j->sa * s.dh_du + j->ca * s.dh_dv;
              /* y up in the surface frame: n = (-dh/dx, -dh/dy_up, 1). */
              double nx = -gx, ny = gy, nz = 1;
              double len = sqrt (nx * nx + ny * ny + nz * nz);
              size_t idx = (size_t) y * t->w + x;
              t->normal[idx * 3 + 0] = (float) (nx / len);
              t->normal[idx * 3 + 1] = (float) (ny / len);
              t->normal[idx * 3 + 2] = (float) (nz / len);
              for (int c = 0; c < 3; c++)
                t->albedo[idx * 3 + c] = s.albedo[c];
              t->spec[idx] = s.specular;
              t->height[idx] = (float) s.height;
              hval = (float) s.height;
            }
          else
            hval = (float) fct_synth_surface_height (ctx->surf, u, v);
          j->grid[gj * (size_t) j->gw + gi] = hval;
        }
    }
  return 0;
}

void
syn_tile_free (syn_tile_t *t)
{
  free (t->normal);
  free (t->albedo);
  free (t->spec);
  free (t->height);
  fct_synth_hmap_destroy (&t->hmap);
  memset (t, 0, sizeof *t);
}

int
syn_tile_make (const syn_ctx_t *ctx, const fct_synth_pose_t *pose, syn_tile_t *t,
               fct_err_t *err)
{
  memset (t, 0, sizeof *t);
  t->w = ctx->p->tile_w;
  t->h = ctx->p->tile_h;
  size_t n = (size_t) t->w * (size_t) t->h;
  t->normal = fct_alloc_array (n, 3 * sizeof (float), "synth tile normals", err);
  t->albedo = t->normal ? fct_alloc_array (n, 3 * sizeof (float), "synth tile albedo", err)
                        : NULL;
  t->spec = t->albedo ? fct_alloc_array (n, sizeof (float), "synth tile gloss", err) : NULL;
  t->height = t->spec ? fct_alloc_array (n, sizeof (float), "synth tile height", err) : NULL;
  if (!t->height)
    {
      syn_tile_free (t);
      return -1;
    }
  sample_job_t j = { ctx, pose, t, NULL, t->w + 2 * ctx->margin_px, t->h + 2 * ctx->margin_px,
                     ctx->margin_px, cos (pose->rotation_deg * M_PI / 180),
                     sin (pose->rotation_deg * M_PI / 180) };
  j.grid = fct_alloc_array ((size_t) j.gw * (size_t) j.gh, sizeof (float),
                            "synth shadow height grid", err);
  if (!j.grid)
    {
      syn_tile_free (t);
      return -1;
    }
  int rc = fct_pool_for (ctx->pool, (size_t) j.gh, 4, sample_rows, &j, err);
  if (rc == 0)
    rc = fct_synth_hmap_new (j.grid, j.gw, j.gh, ctx->pitch_mm, &t->hmap, err);
  free (j.grid);
  if (rc < 0)
    syn_tile_free (t);
  return rc;
}

/* --- photographs ------------------------------------------------------- */

typedef struct {
  const syn_ctx_t *ctx;
  const syn_tile_t *tile; /* NULL: the flat-field target */
  int tile_index;
  const char *dir;
} render_job_t;

static int
render_strip (const render_job_t *j, size_t k, int y0, int rows, float *out)
{
  const syn_ctx_t *ctx = j->ctx;
  const fct_synth_params_t *p = ctx->p;
  const syn_tile_t *t = j->tile;
  int w = p->tile_w, h = p->tile_h;
  fct_vec3_t led = ctx->dome->led_mm[k];
  double r2n = ctx->dome->radius_mm * ctx->dome->radius_mm;
  double m = p->shininess, snorm = (m + 8) / 8;
  double cut = pow (SPEC_FLOOR, 1.0 / m);
  int M = ctx->margin_px;
  /* The LED's foot in grid coordinates (pixel x's centre is x + 0.5 - w/2
   * pitches from the dome axis; grid sample x + M is pixel x). */
  double lgx = led.x / ctx->pitch_mm + w / 2.0 - 0.5 + M;
  double lgy = h / 2.0 - led.y / ctx->pitch_mm - 0.5 + M;
  uint64_t key = syn_hash4 (p->seed, t ? SYN_STREAM_PHOTO_NOISE : SYN_STREAM_FLAT_NOISE,
                            (uint64_t) j->tile_index, k);
  fct_vec3_t c00 = syn_pixel_mm (ctx, 0, 0);
  double x0mm = c00.x;
  for (int r = 0; r < rows; r++)
    {
      int y = y0 + r;
      double ymm = syn_pixel_mm (ctx, 0, y).y;
      for (int x = 0; x < w; x++)
        {
          size_t idx = (size_t) y * w + x;
          double v[3] = { 0, 0, 0 };
          /* The direction and squared distance to the LED, as
           * fct_dome_dir computes them (inlined: this is the inner loop). */
          double lx = led.x - (x0mm + x * ctx->pitch_mm), ly = led.y - ymm;
          double lz = led.z - (t ? t->height[idx] : 0.0);
          double d2 = lx * lx + ly * ly + lz * lz, inv = 1 / sqrt (d2);
          fct_vec3_t om = fct_vec3 (lx * inv, ly * inv, lz * inv);
          if (t)
            {
              const float *nn = t->normal + idx * 3;
              double cosi = nn[0] * om.x + nn[1] * om.y + nn[2] * om.z;
              if (cosi > 0
                  && !fct_synth_hmap_shadowed (t->hmap, x + M, y + M, lgx, lgy, led.z,
                                               ctx->bias_mm))
                {
                  double e = p->gain * r2n / d2 * cosi;
                  double hz = om.z + 1;
                  double nh = (nn[0] * om.x + nn[1] * om.y + nn[2] * hz)
                              / sqrt (om.x * om.x + om.y * om.y + hz * hz);
                  double spec = nh > cut ? t->spec[idx] * snorm * pow (nh, m) : 0;
                  for (int c = 0; c < 3; c++)
                    v[c] = e * (t->albedo[idx * 3 + c] + spec);
                }
            }
          else
            {
              double e = p->gain * r2n / d2 * (om.z > 0 ? om.z : 0);
              v[0] = v[1] = v[2] = e * p->white_reflectance;
            }
          float *o = out + ((size_t) r * w + x) * 3;
          for (int c = 0; c < 3; c++)
            o[c] = expose (ctx, v[c], syn_mix (key + idx * 3 + (uint64_t) c));
        }
    }
  (void) h;
  return 0;
}

static int
render_lights (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  const render_job_t *j = vctx;
  const syn_ctx_t *ctx = j->ctx;
  const fct_synth_params_t *p = ctx->p;
  int w = p->tile_w, h = p->tile_h;
  float *strip = fct_alloc_array ((size_t) STRIP_ROWS * (size_t) w, 3 * sizeof (float),
                                  "synth image strip", err);
  if (!strip)
    return -1;
  fct_image_write_opts_t wo = { p->format == FCT_SYNTH_JPEG ? FCT_PIX_U8 : FCT_PIX_U16,
                                p->quality, NULL };
  int rc = 0;
  for (size_t k = begin; k < end && rc == 0; k++)
    {
      char name[64], path[FCT_PATH_MAX];
      if (fct_synth_image_name (p, (int) k, name, sizeof name, err) < 0
          || fct_path_join (path, sizeof path, j->dir, name, err) < 0)
        {
          rc = -1;
          break;
        }
      fct_image_writer_t *wr = NULL;
      if (fct_image_writer_open (path, w, h, 3, &wo, &wr, err) < 0)
        {
          rc = -1;
          break;
        }
      for (int y0 = 0; y0 < h && rc == 0; y0 += STRIP_ROWS)
        {
          int rows = h - y0 < STRIP_ROWS ? h - y0 : STRIP_ROWS;
          render_strip (j, k, y0, rows, strip);
          rc = fct_image_writer_write_rows (wr, y0, y0 + rows, strip, err);
        }
      if (rc == 0)
        rc = fct_image_writer_close (&wr, err);
      fct_image_writer_destroy (&wr);
    }
  free (strip);
  return rc;
}

int
syn_tile_render (const syn_ctx_t *ctx, const syn_tile_t *tile, int tile_index, const char *dir,
                 fct_err_t *err)
{
  render_job_t j = { ctx, tile, tile_index, dir };
  return fct_pool_for (ctx->pool, ctx->dome->count, 1, render_lights, &j, err);
}

int
syn_flat_render (const syn_ctx_t *ctx, const char *dir, fct_err_t *err)
{
  render_job_t j = { ctx, NULL, 0, dir };
  return fct_pool_for (ctx->pool, ctx->dome->count, 1, render_lights, &j, err);
}
