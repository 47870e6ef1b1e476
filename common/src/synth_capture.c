/* synth_capture.c: the virtual painting's capture folder (facture/synth.h,
 * DESIGN.md 2, docs/synth.md).
 *
 * Order of work, chosen so that a failed run never looks like a capture:
 *   1. check the parameters and that OUT is absent or empty;
 *   2. the layout (nominal grid, seeded true poses) and the surface;
 *   3. dome.lp (far-light directions from the dome centre, what RTIBuilder
 *      would use) and dome.json (LED positions for per-pixel directions),
 *      the flat-field set;
 *   4. per tile: sample the surface through the true pose, render every
 *      light, write the tile's truth on the photographs' pixel grid;
 *   5. the painting-wide truth maps, the depth map at scanner resolution,
 *      the IR image, poses.json and synth.json;
 *   6. painting.json, last: its presence marks a complete capture.
 *
 * Whole-painting rasters (truth maps, depth, IR) are produced in strips of
 * 64 rows, computed in parallel and streamed to their writers in order, so
 * memory never holds a painting-sized float image (DESIGN.md 3).  A tile
 * is held whole while its lights are rendered (synth_render.c).
 *
 * Determinism: poses, strokes and noise come from hashes of the seed, and
 * every parallel loop writes disjoint outputs, so the bytes written do not
 * depend on --threads.
 */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "facture/dome.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/json.h"
#include "facture/lp.h"
#include "facture/pool.h"
#include "synth_internal.h"

#define RASTER_STRIP 64

void
fct_synth_params_default (fct_synth_params_t *p)
{
  memset (p, 0, sizeof *p);
  p->seed = 1;
  p->tiles_x = 2;
  p->tiles_y = 2;
  p->tile_w = 640;
  p->tile_h = 427;
  p->lights = 90;
  p->dpi = 660;
  p->scanner_dpi = 254;
  p->overlap = 0.10;
  p->format = FCT_SYNTH_JPEG;
  p->quality = 92;
  p->threads = 0;
  p->gain = 0.85;
  p->white_reflectance = 0.99;
  p->full_well_e = 20000;
  p->read_noise_e = 8;
  p->shininess = 60;
  p->max_offset_px = 4;
  p->max_rotation_deg = 0.5;
  p->depth_noise_mm = 0.01;
  p->painting_truth = true;
  p->technical_ir = true;
  p->log = NULL;
}

int
fct_synth_params_check (const fct_synth_params_t *p, fct_err_t *err)
{
  if (p->tiles_x < 1 || p->tiles_y < 1 || p->tiles_x > FCT_SYNTH_MAX_TILES_SIDE
      || p->tiles_y > FCT_SYNTH_MAX_TILES_SIDE)
    return fct_err_set (err, FCT_EINVAL, "--tiles: %dx%d is outside 1x1..%dx%d", p->tiles_x,
                        p->tiles_y, FCT_SYNTH_MAX_TILES_SIDE, FCT_SYNTH_MAX_TILES_SIDE);
  if (p->tile_w < FCT_SYNTH_MIN_TILE_DIM || p->tile_h < FCT_SYNTH_MIN_TILE_DIM
      || p->tile_w > FCT_SYNTH_MAX_TILE_DIM || p->tile_h > FCT_SYNTH_MAX_TILE_DIM)
    return fct_err_set (err, FCT_EINVAL, "--tile-size: %dx%d is outside %dx%d..%dx%d px",
                        p->tile_w, p->tile_h, FCT_SYNTH_MIN_TILE_DIM, FCT_SYNTH_MIN_TILE_DIM,
                        FCT_SYNTH_MAX_TILE_DIM, FCT_SYNTH_MAX_TILE_DIM);
  fct_dome_t dome;
  fct_dome_default (&dome);
  if (p->lights < 1 || (size_t) p->lights > dome.count)
    return fct_err_set (err, FCT_EINVAL, "--lights: %d is outside 1..%zu (the dome's LEDs)",
                        p->lights, dome.count);
  if (!(p->dpi >= 50 && p->dpi <= 5000))
    return fct_err_set (err, FCT_EINVAL, "--dpi: %g is outside 50..5000", p->dpi);
  if (!(p->scanner_dpi >= 10 && p->scanner_dpi <= p->dpi))
    return fct_err_set (err, FCT_EINVAL, "--scanner-dpi: %g must be in 10..dpi (%g)",
                        p->scanner_dpi, p->dpi);
  if (!(p->overlap >= 0 && p->overlap <= 0.5))
    return fct_err_set (err, FCT_EINVAL, "--overlap: %g is outside 0..0.5", p->overlap);
  if (p->quality < 1 || p->quality > 100)
    return fct_err_set (err, FCT_EINVAL, "--quality: %d is outside 1..100", p->quality);
  if (p->threads < 0 || p->threads > 1024)
    return fct_err_set (err, FCT_EINVAL, "--threads: %d is outside 0..1024", p->threads);
  if (!(p->gain > 0 && p->gain <= 1))
    return fct_err_set (err, FCT_EINVAL, "--gain: %g is outside (0, 1]", p->gain);
  if (!(p->white_reflectance > 0 && p->white_reflectance <= 1))
    return fct_err_set (err, FCT_EINVAL, "--white: %g is outside (0, 1]",
                        p->white_reflectance);
  if (!(p->full_well_e >= 0 && p->full_well_e <= 1e7))
    return fct_err_set (err, FCT_EINVAL, "--full-well: %g is outside 0..1e7 e- (0: no noise)",
                        p->full_well_e);
  if (!(p->read_noise_e >= 0 && p->read_noise_e <= 1000))
    return fct_err_set (err, FCT_EINVAL, "--read-noise: %g is outside 0..1000 e-",
                        p->read_noise_e);
  if (!(p->shininess >= 1 && p->shininess <= 10000))
    return fct_err_set (err, FCT_EINVAL, "--shininess: %g is outside 1..10000", p->shininess);
  if (!(p->max_offset_px >= 0 && p->max_offset_px <= 100))
    return fct_err_set (err, FCT_EINVAL, "--max-offset: %g is outside 0..100 px",
                        p->max_offset_px);
  if (!(p->max_rotation_deg >= 0 && p->max_rotation_deg <= 10))
    return fct_err_set (err, FCT_EINVAL, "--max-rotation: %g is outside 0..10 deg",
                        p->max_rotation_deg);
  if (!(p->depth_noise_mm >= 0 && p->depth_noise_mm <= 1))
    return fct_err_set (err, FCT_EINVAL, "--depth-noise: %g is outside 0..1 mm",
                        p->depth_noise_mm);
  /* The painting frame must stay within the image limits. */
  double pw = (double) p->tiles_x * p->tile_w, ph = (double) p->tiles_y * p->tile_h;
  if (pw > 4.0 * FCT_MAX_DIM || ph > 4.0 * FCT_MAX_DIM)
    return fct_err_set (err, FCT_EINVAL, "--tiles/--tile-size: a %.0f x %.0f px painting is "
                        "too large", pw, ph);
  return 0;
}

int
fct_synth_image_name (const fct_synth_params_t *p, int k, char *out, size_t cap,
                      fct_err_t *err)
{
  const char *ext = p->format == FCT_SYNTH_JPEG ? "jpg" : (p->format == FCT_SYNTH_TIFF16 ? "tif"
                                                                                     : "png");
  int n = snprintf (out, cap, "img_%03d.%s", k + 1, ext);
  if (n < 0 || (size_t) n >= cap)
    return fct_err_set (err, FCT_ERANGE, "synth: image name buffer too small");
  return 0;
}

/* --- layout ------------------------------------------------------------ */

int
fct_synth_layout_make (const fct_synth_params_t *p, fct_synth_layout_t *l, fct_err_t *err)
{
  memset (l, 0, sizeof *l);
  if (fct_synth_params_check (p, err) < 0)
    return -1;
  l->overlap_x = (int) lround (p->overlap * p->tile_w);
  l->overlap_y = (int) lround (p->overlap * p->tile_h);
  l->painting_w = p->tiles_x * p->tile_w - (p->tiles_x - 1) * l->overlap_x;
  l->painting_h = p->tiles_y * p->tile_h - (p->tiles_y - 1) * l->overlap_y;
  double pitch = syn_pitch_mm (p->dpi);
  l->painting_w_mm = l->painting_w * pitch;
  l->painting_h_mm = l->painting_h * pitch;
  l->ntiles = p->tiles_x * p->tiles_y;
  l->tiles = fct_calloc_array ((size_t) l->ntiles, sizeof *l->tiles, "synth tile poses", err);
  if (!l->tiles)
    return -1;
  for (int r = 0; r < p->tiles_y; r++)
    for (int c = 0; c < p->tiles_x; c++)
      {
        int i = r * p->tiles_x + c;
        fct_synth_pose_t *t = &l->tiles[i];
        snprintf (t->id, sizeof t->id, "r%02u_c%02u", (unsigned) r % 100u, (unsigned) c % 100u);
        t->row = r;
        t->col = c;
        t->nominal_x = (double) c * (p->tile_w - l->overlap_x);
        t->nominal_y = (double) r * (p->tile_h - l->overlap_y);
        uint64_t k = syn_hash4 (p->seed, SYN_STREAM_LAYOUT, (uint64_t) i, 0);
        t->offset_x = p->max_offset_px * (2 * syn_unit (syn_mix (k + 1)) - 1);
        t->offset_y = p->max_offset_px * (2 * syn_unit (syn_mix (k + 2)) - 1);
        t->rotation_deg = p->max_rotation_deg * (2 * syn_unit (syn_mix (k + 3)) - 1);
      }
  return 0;
}

void
fct_synth_layout_free (fct_synth_layout_t *l)
{
  if (!l)
    return;
  free (l->tiles);
  memset (l, 0, sizeof *l);
}

void
fct_synth_tile_to_painting (const fct_synth_pose_t *t, int tile_w, int tile_h, double tx,
                            double ty, double *px, double *py)
{
  double a = t->rotation_deg * M_PI / 180, ca = cos (a), sa = sin (a);
  double cx = tile_w / 2.0, cy = tile_h / 2.0, dx = tx - cx, dy = ty - cy;
  *px = t->nominal_x + t->offset_x + cx + ca * dx - sa * dy;
  *py = t->nominal_y + t->offset_y + cy + sa * dx + ca * dy;
}

/* --- strip rasters ------------------------------------------------------- */

#define RASTER_MAX_OUT 4

typedef struct raster raster_t;
/* Fills row y of every output (row_out[o] holds width * channels[o] floats). */
typedef void (*raster_row_fn) (const raster_t *r, int y, float *row_out[RASTER_MAX_OUT]);

struct raster {
  const syn_ctx_t *ctx;
  int width, height, nout;
  int channels[RASTER_MAX_OUT];
  float *strip[RASTER_MAX_OUT];
  int y0;
  double pitch_mm; /* of this raster */
  raster_row_fn row;
};

static int
raster_rows (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  raster_t *r = vctx;
  for (size_t i = begin; i < end; i++)
    {
      float *outs[RASTER_MAX_OUT] = { 0 };
      for (int o = 0; o < r->nout; o++)
        outs[o] = r->strip[o] + i * (size_t) r->width * r->channels[o];
      r->row (r, r->y0 + (int) i, outs);
    }
  return 0;
}

/* Computes the raster in strips and streams each output to paths[o]. */
static int
raster_write (raster_t *r, const char *const *paths, const fct_image_write_opts_t *opts,
              fct_err_t *err)
{
  fct_image_writer_t *wr[RASTER_MAX_OUT] = { 0 };
  int rc = 0;
  for (int o = 0; o < r->nout && rc == 0; o++)
    {
      r->strip[o] = fct_alloc_array ((size_t) RASTER_STRIP * r->width,
                                     (size_t) r->channels[o] * sizeof (float),
                                     "synth raster strip", err);
      if (!r->strip[o]
          || fct_image_writer_open (paths[o], r->width, r->height, r->channels[o], &opts[o],
                                    &wr[o], err)
               < 0)
        rc = -1;
    }
  for (int y0 = 0; y0 < r->height && rc == 0; y0 += RASTER_STRIP)
    {
      int rows = r->height - y0 < RASTER_STRIP ? r->height - y0 : RASTER_STRIP;
      r->y0 = y0;
      rc = fct_pool_for (r->ctx->pool, (size_t) rows, 2, raster_rows, r, err);
      for (int o = 0; o < r->nout && rc == 0; o++)
        rc = fct_image_writer_write_rows (wr[o], y0, y0 + rows, r->strip[o], err);
    }
  for (int o = 0; o < r->nout; o++)
    {
      if (rc == 0)
        rc = fct_image_writer_close (&wr[o], err);
      fct_image_writer_destroy (&wr[o]);
      free (r->strip[o]);
      r->strip[o] = NULL;
    }
  return rc;
}

static void
truth_row (const raster_t *r, int y, float *out[RASTER_MAX_OUT])
{
  for (int x = 0; x < r->width; x++)
    {
      fct_synth_sample_t s;
      fct_synth_surface_eval (r->ctx->surf, (x + 0.5) * r->pitch_mm, (y + 0.5) * r->pitch_mm,
                              &s);
      double nx = -s.dh_du, ny = s.dh_dv, len = sqrt (nx * nx + ny * ny + 1);
      out[0][x * 3 + 0] = (float) (nx / len);
      out[0][x * 3 + 1] = (float) (ny / len);
      out[0][x * 3 + 2] = (float) (1 / len);
      for (int c = 0; c < 3; c++)
        out[1][x * 3 + c] = s.albedo[c];
      out[2][x] = s.specular;
      out[3][x] = (float) s.height;
    }
}

/* Scanner: the mean of 2 x 2 samples inside each scanner pixel (the laser
 * spot is about a pixel wide) plus Gaussian noise. */
static void
depth_row (const raster_t *r, int y, float *out[RASTER_MAX_OUT])
{
  const fct_synth_params_t *p = r->ctx->p;
  uint64_t key = syn_hash4 (p->seed, SYN_STREAM_DEPTH_NOISE, 0, 0);
  for (int x = 0; x < r->width; x++)
    {
      double sum = 0;
      for (int j = 0; j < 2; j++)
        for (int i = 0; i < 2; i++)
          sum += fct_synth_surface_height (r->ctx->surf, (x + 0.25 + 0.5 * i) * r->pitch_mm,
                                           (y + 0.25 + 0.5 * j) * r->pitch_mm);
      double n = p->depth_noise_mm
                 * syn_gauss (syn_hash4 (key, (uint64_t) y, (uint64_t) x, 0));
      out[0][x] = (float) (sum / 4 + n);
    }
}

static void
ir_row (const raster_t *r, int y, float *out[RASTER_MAX_OUT])
{
  for (int x = 0; x < r->width; x++)
    out[0][x] = (float) fct_synth_surface_ir (r->ctx->surf, (x + 0.5) * r->pitch_mm,
                                              (y + 0.5) * r->pitch_mm);
}

/* --- writing ----------------------------------------------------------- */

static int
join2 (char *out, size_t cap, const char *a, const char *b, const char *c, fct_err_t *err)
{
  char tmp[FCT_PATH_MAX];
  if (fct_path_join (tmp, sizeof tmp, a, b, err) < 0)
    return -1;
  return c ? fct_path_join (out, cap, tmp, c, err) : fct_path_join (out, cap, a, b, err);
}

static int
check_out_dir (const char *dir, fct_err_t *err)
{
  if (!fct_is_dir (dir))
    {
      if (fct_is_file (dir))
        return fct_err_set (err, FCT_EINVAL, "%s: exists and is a file; give a new folder",
                            dir);
      return fct_mkdir_p (dir, err);
    }
  char **names = NULL, **dirs = NULL;
  size_t nf = 0, nd = 0;
  if (fct_list_files (dir, NULL, &names, &nf, err) < 0)
    return -1;
  fct_strv_free (&names, nf);
  if (fct_list_dirs (dir, &dirs, &nd, err) < 0)
    return -1;
  fct_strv_free (&dirs, nd);
  if (nf || nd)
    return fct_err_set (err, FCT_EINVAL,
                        "%s: folder is not empty; give a new or empty folder (a capture is "
                        "never written over another)",
                        dir);
  return 0;
}

static int
write_tile_truth (const syn_tile_t *t, const char *dir, fct_err_t *err)
{
  char path[FCT_PATH_MAX];
  fct_image_write_opts_t f32 = { FCT_PIX_F32, 0, NULL };
  struct
  {
    const char *name;
    int ch;
    float *data;
  } maps[] = { { "normal.exr", 3, t->normal },
               { "albedo.exr", 3, t->albedo },
               { "specular.exr", 1, t->spec },
               { "height.exr", 1, t->height } };
  for (size_t i = 0; i < sizeof maps / sizeof maps[0]; i++)
    {
      fct_image_t img = { t->w, t->h, maps[i].ch, maps[i].data };
      if (fct_path_join (path, sizeof path, dir, maps[i].name, err) < 0
          || fct_image_write (path, &img, &f32, err) < 0)
        return -1;
    }
  return 0;
}

static const char *
format_name (fct_synth_format_t f)
{
  return f == FCT_SYNTH_JPEG ? "jpeg" : (f == FCT_SYNTH_TIFF16 ? "tiff16" : "png16");
}

static int
write_poses (const char *path, const fct_synth_params_t *p, const fct_synth_layout_t *l,
             fct_err_t *err)
{
  fct_jw_t w;
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  fct_jw_key (&w, "convention");
  fct_jw_string (&w, "P = nominal + offset + c + R(rotation) (t - c); t, P image px (y down, "
                     "pixel centres at i+0.5); c = (tile_w/2, tile_h/2); R(a) = [cos a, -sin a; "
                     "sin a, cos a]");
  fct_jw_key (&w, "tile_size");
  fct_jw_array_begin (&w);
  fct_jw_int (&w, p->tile_w);
  fct_jw_int (&w, p->tile_h);
  fct_jw_array_end (&w);
  fct_jw_key (&w, "tiles");
  fct_jw_array_begin (&w);
  for (int i = 0; i < l->ntiles; i++)
    {
      const fct_synth_pose_t *t = &l->tiles[i];
      fct_jw_object_begin (&w);
      fct_jw_key (&w, "id");
      fct_jw_string (&w, t->id);
      fct_jw_key (&w, "row");
      fct_jw_int (&w, t->row);
      fct_jw_key (&w, "col");
      fct_jw_int (&w, t->col);
      fct_jw_key (&w, "nominal");
      fct_jw_array_begin (&w);
      fct_jw_number (&w, t->nominal_x);
      fct_jw_number (&w, t->nominal_y);
      fct_jw_array_end (&w);
      fct_jw_key (&w, "offset_px");
      fct_jw_array_begin (&w);
      fct_jw_number (&w, t->offset_x);
      fct_jw_number (&w, t->offset_y);
      fct_jw_array_end (&w);
      fct_jw_key (&w, "rotation_deg");
      fct_jw_number (&w, t->rotation_deg);
      fct_jw_object_end (&w);
    }
  fct_jw_array_end (&w);
  fct_jw_object_end (&w);
  int rc = fct_jw_write_file (&w, path, err);
  fct_jw_free (&w);
  return rc;
}

static void
jw_num (fct_jw_t *w, const char *k, double v)
{
  fct_jw_key (w, k);
  fct_jw_number (w, v);
}

static void
jw_str (fct_jw_t *w, const char *k, const char *v)
{
  fct_jw_key (w, k);
  fct_jw_string (w, v);
}

static int
write_synth_json (const char *path, const syn_ctx_t *ctx, const fct_synth_layout_t *l,
                  const int *sel, int depth_w, int depth_h, double ir_dpi, fct_err_t *err)
{
  const fct_synth_params_t *p = ctx->p;
  const fct_synth_surface_info_t *in = &ctx->info;
  fct_jw_t w;
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  char seed[32];
  snprintf (seed, sizeof seed, "%llu", (unsigned long long) p->seed);
  jw_str (&w, "seed", seed);
  jw_str (&w, "generator", "facture synth (docs/synth.md)");
  /* The figures a fit needs most, at the top level as well. */
  jw_num (&w, "white_reflectance", p->white_reflectance);
  jw_num (&w, "gain", p->gain);
  jw_num (&w, "dpi", p->dpi);
  fct_jw_key (&w, "capture");
  fct_jw_object_begin (&w);
  jw_num (&w, "tiles_x", p->tiles_x);
  jw_num (&w, "tiles_y", p->tiles_y);
  jw_num (&w, "tile_w", p->tile_w);
  jw_num (&w, "tile_h", p->tile_h);
  jw_num (&w, "dpi", p->dpi);
  jw_num (&w, "pixel_pitch_mm", ctx->pitch_mm);
  jw_num (&w, "scanner_dpi", p->scanner_dpi);
  jw_num (&w, "overlap", p->overlap);
  jw_num (&w, "painting_w_px", l->painting_w);
  jw_num (&w, "painting_h_px", l->painting_h);
  jw_num (&w, "painting_w_mm", l->painting_w_mm);
  jw_num (&w, "painting_h_mm", l->painting_h_mm);
  jw_str (&w, "format", format_name (p->format));
  jw_num (&w, "jpeg_quality", p->quality);
  jw_str (&w, "encoding", p->format == FCT_SYNTH_JPEG
                            ? "sRGB (IEC 61966-2-1) of the clipped linear value, 8 bits"
                            : "linear, 16 bits, no sRGB curve");
  jw_num (&w, "depth_w_px", depth_w);
  jw_num (&w, "depth_h_px", depth_h);
  jw_num (&w, "ir_dpi", ir_dpi);
  fct_jw_object_end (&w);

  fct_jw_key (&w, "photometry");
  fct_jw_object_begin (&w);
  jw_str (&w, "equation",
          "value_c = gain (R/r)^2 max(0, n.w) V (rho_c + ks (m+8)/8 max(0, n.h)^m), "
          "w = (L - p)/r, p = (x_mm, y_mm, height), h = normalize(w + (0,0,1)), "
          "V = 0 in cast shadow; then + N(0, value/full_well + (read/full_well)^2), "
          "clip [0,1], encode");
  jw_num (&w, "gain", p->gain);
  jw_num (&w, "dome_radius_mm", ctx->dome->radius_mm);
  jw_num (&w, "white_reflectance", p->white_reflectance);
  jw_str (&w, "specular_model", "normalised Blinn-Phong, white (dielectric varnish)");
  jw_num (&w, "shininess", p->shininess);
  jw_num (&w, "specular_floor", 1e-7);
  jw_str (&w, "view", "telecentric: v = (0, 0, 1) at every pixel");
  jw_str (&w, "led", "isotropic point source, equal intensity for every LED");
  jw_num (&w, "full_well_e", p->full_well_e);
  jw_num (&w, "read_noise_e", p->read_noise_e);
  jw_num (&w, "shadow_margin_px", ctx->margin_px);
  jw_num (&w, "shadow_bias_mm", ctx->bias_mm);
  fct_jw_key (&w, "led_indices");
  fct_jw_array_begin (&w);
  for (size_t k = 0; k < ctx->dome->count; k++)
    fct_jw_int (&w, sel[k]);
  fct_jw_array_end (&w);
  fct_jw_object_end (&w);

  fct_jw_key (&w, "surface");
  fct_jw_object_begin (&w);
  jw_num (&w, "strokes", in->strokes);
  jw_num (&w, "impasto_strokes", in->impasto_strokes);
  jw_str (&w, "impasto", "crest 1-2 mm, length 6-25 mm, width 1.5-5 mm, random orientation");
  jw_str (&w, "flat_strokes", "0.05-0.3 mm, length 10-40 mm, width 2-8 mm");
  jw_num (&w, "deformation_amplitude_mm", in->deformation_mm);
  jw_num (&w, "deformation_max_slope", in->max_support_slope);
  jw_num (&w, "weave_peak_to_peak_mm", in->weave_mm);
  jw_num (&w, "weave_period_mm", in->weave_period_mm);
  jw_num (&w, "crack_depth_mm", in->crack_depth_mm);
  jw_num (&w, "crack_halfwidth_mm", in->crack_halfwidth_mm);
  jw_num (&w, "crack_cell_mm", in->crack_cell_mm);
  jw_num (&w, "relief_max_mm", in->relief_max_mm);
  jw_num (&w, "ks_min", in->ks_min);
  jw_num (&w, "ks_max", in->ks_max);
  jw_num (&w, "albedo_min", 0.05);
  jw_num (&w, "albedo_max", 0.85);
  jw_num (&w, "gradient_step_mm", FCT_SYNTH_GRAD_STEP_MM);
  fct_jw_object_end (&w);

  fct_jw_key (&w, "placement");
  fct_jw_object_begin (&w);
  jw_num (&w, "max_offset_px", p->max_offset_px);
  jw_num (&w, "max_rotation_deg", p->max_rotation_deg);
  jw_str (&w, "poses", "truth/poses.json");
  fct_jw_object_end (&w);

  fct_jw_key (&w, "depth");
  fct_jw_object_begin (&w);
  jw_str (&w, "value", "height in mm toward the camera, mean of 2x2 samples per pixel");
  jw_num (&w, "noise_mm", p->depth_noise_mm);
  jw_str (&w, "frame", "pixel (i, j) covers painting mm [i, i+1) x [j, j+1) times 25.4/scanner_dpi");
  fct_jw_object_end (&w);
  fct_jw_object_end (&w);
  int rc = fct_jw_write_file (&w, path, err);
  fct_jw_free (&w);
  return rc;
}

static int
write_painting_json (const char *path, const fct_synth_params_t *p,
                     const fct_synth_layout_t *l, fct_err_t *err)
{
  fct_jw_t w;
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  char id[48], title[96];
  snprintf (id, sizeof id, "synth-%llu", (unsigned long long) p->seed);
  snprintf (title, sizeof title, "Virtual painting (seed %llu)", (unsigned long long) p->seed);
  jw_str (&w, "id", id);
  jw_str (&w, "title", title);
  fct_jw_key (&w, "synthetic");
  fct_jw_bool (&w, true);
  fct_jw_key (&w, "size_mm");
  fct_jw_array_begin (&w);
  fct_jw_number (&w, l->painting_w_mm);
  fct_jw_number (&w, l->painting_h_mm);
  fct_jw_array_end (&w);
  fct_jw_key (&w, "size_px");
  fct_jw_array_begin (&w);
  fct_jw_int (&w, l->painting_w);
  fct_jw_int (&w, l->painting_h);
  fct_jw_array_end (&w);
  jw_num (&w, "dpi", p->dpi);
  jw_num (&w, "scanner_dpi", p->scanner_dpi);
  /* The flat-field target's reflectance, as a technician records it from
   * the target's calibration sheet; facture fit calibrates albedo by it. */
  jw_num (&w, "white_reflectance", p->white_reflectance);
  fct_jw_key (&w, "tile_grid");
  fct_jw_object_begin (&w);
  jw_num (&w, "rows", p->tiles_y);
  jw_num (&w, "cols", p->tiles_x);
  fct_jw_object_end (&w);
  fct_jw_key (&w, "tile_size");
  fct_jw_array_begin (&w);
  fct_jw_int (&w, p->tile_w);
  fct_jw_int (&w, p->tile_h);
  fct_jw_array_end (&w);
  fct_jw_key (&w, "overlap_px");
  fct_jw_array_begin (&w);
  fct_jw_int (&w, l->overlap_x);
  fct_jw_int (&w, l->overlap_y);
  fct_jw_array_end (&w);
  jw_num (&w, "overlap", p->overlap);
  jw_num (&w, "lights", p->lights);
  jw_str (&w, "image_format", format_name (p->format));
  jw_str (&w, "color", p->format == FCT_SYNTH_JPEG ? "srgb" : "linear");
  jw_str (&w, "lp", "dome.lp");
  jw_str (&w, "dome", "dome.json");
  jw_str (&w, "flat", "flat");
  jw_str (&w, "depth", "depth/depth.tif");
  if (p->technical_ir)
    jw_str (&w, "ir", "technical/ir.tif");
  fct_jw_key (&w, "tiles");
  fct_jw_array_begin (&w);
  for (int i = 0; i < l->ntiles; i++)
    {
      const fct_synth_pose_t *t = &l->tiles[i];
      char dir[48];
      snprintf (dir, sizeof dir, "tiles/%s", t->id);
      fct_jw_object_begin (&w);
      jw_str (&w, "id", t->id);
      jw_str (&w, "dir", dir);
      jw_num (&w, "row", t->row);
      jw_num (&w, "col", t->col);
      jw_num (&w, "x", t->nominal_x);
      jw_num (&w, "y", t->nominal_y);
      fct_jw_object_end (&w);
    }
  fct_jw_array_end (&w);
  fct_jw_object_end (&w);
  int rc = fct_jw_write_file (&w, path, err);
  fct_jw_free (&w);
  return rc;
}

static void
say (const fct_synth_params_t *p, const char *what)
{
  fct_log (p->log, FCT_LOG_INFO, "synth: %s", what);
}

int
fct_synth_write_capture (const char *out, const fct_synth_params_t *p, fct_err_t *err)
{
  fct_synth_layout_t l = { 0 };
  fct_synth_surface_t *surf = NULL;
  fct_pool_t *pool = NULL;
  fct_dome_t *full = NULL, *used = NULL;
  syn_ctx_t *ctx = NULL;
  fct_lp_t lp = { 0 };
  syn_tile_t tile = { 0 };
  int sel[FCT_DOME_MAX_LEDS];
  char path[FCT_PATH_MAX], dir[FCT_PATH_MAX];
  int rc = -1;

  if (fct_synth_params_check (p, err) < 0 || check_out_dir (out, err) < 0
      || fct_synth_layout_make (p, &l, err) < 0
      || fct_synth_surface_new (p, l.painting_w_mm, l.painting_h_mm, &surf, err) < 0
      || fct_pool_new (p->threads, &pool, err) < 0)
    goto done;
  full = calloc (1, sizeof *full);
  used = calloc (1, sizeof *used);
  ctx = calloc (1, sizeof *ctx);
  if (!full || !used || !ctx)
    {
      fct_err_set (err, FCT_ENOMEM, "synth: out of memory");
      goto done;
    }
  fct_dome_default (full);
  used->radius_mm = full->radius_mm;
  used->count = (size_t) p->lights;
  for (int k = 0; k < p->lights; k++)
    {
      sel[k] = (int) (((size_t) k * full->count) / (size_t) p->lights);
      used->led_mm[k] = full->led_mm[sel[k]];
    }
  ctx->p = p;
  ctx->surf = surf;
  ctx->dome = used;
  ctx->pool = pool;
  fct_synth_surface_info (surf, &ctx->info);
  syn_ctx_prepare (ctx);

  /* Dome files. */
  char fmt[32];
  snprintf (fmt, sizeof fmt, "img_%%03zu.%s",
            p->format == FCT_SYNTH_JPEG ? "jpg" : (p->format == FCT_SYNTH_TIFF16 ? "tif" : "png"));
  if (fct_dome_to_lp (used, fmt, &lp, err) < 0
      || fct_path_join (path, sizeof path, out, "dome.lp", err) < 0
      || fct_lp_write (path, &lp, err) < 0
      || fct_path_join (path, sizeof path, out, "dome.json", err) < 0
      || fct_dome_write_json (path, used, err) < 0)
    goto done;

  /* Flat-field set. */
  say (p, "flat-field set (flat/)");
  if (fct_path_join (dir, sizeof dir, out, "flat", err) < 0 || fct_mkdir_p (dir, err) < 0
      || syn_flat_render (ctx, dir, err) < 0)
    goto done;

  /* Tiles. */
  for (int i = 0; i < l.ntiles; i++)
    {
      const fct_synth_pose_t *pose = &l.tiles[i];
      say (p, pose->id);
      if (join2 (dir, sizeof dir, out, "tiles", pose->id, err) < 0 || fct_mkdir_p (dir, err) < 0
          || syn_tile_make (ctx, pose, &tile, err) < 0 || syn_tile_render (ctx, &tile, i, dir, err) < 0)
        goto done;
      char tdir[FCT_PATH_MAX];
      if (join2 (path, sizeof path, out, "truth", "tiles", err) < 0
          || fct_path_join (tdir, sizeof tdir, path, pose->id, err) < 0
          || fct_mkdir_p (tdir, err) < 0 || write_tile_truth (&tile, tdir, err) < 0)
        goto done;
      syn_tile_free (&tile);
    }

  /* Painting-wide truth. */
  if (join2 (dir, sizeof dir, out, "truth", NULL, err) < 0 || fct_mkdir_p (dir, err) < 0)
    goto done;
  if (p->painting_truth)
    {
      say (p, "painting truth (truth/)");
      char pn[4][FCT_PATH_MAX];
      const char *names[4] = { "normal.exr", "albedo.exr", "specular.exr", "height.exr" };
      const char *paths[4];
      fct_image_write_opts_t o[4];
      for (int k = 0; k < 4; k++)
        {
          if (fct_path_join (pn[k], sizeof pn[k], dir, names[k], err) < 0)
            goto done;
          paths[k] = pn[k];
          o[k] = (fct_image_write_opts_t) { FCT_PIX_F32, 0, NULL };
        }
      raster_t r = { ctx, l.painting_w, l.painting_h, 4, { 3, 3, 1, 1 }, { 0 }, 0,
                     ctx->pitch_mm, truth_row };
      if (raster_write (&r, paths, o, err) < 0)
        goto done;
    }

  /* Depth at scanner resolution. */
  int dw = (int) lround (l.painting_w_mm / 25.4 * p->scanner_dpi);
  int dh = (int) lround (l.painting_h_mm / 25.4 * p->scanner_dpi);
  if (dw < 1)
    dw = 1;
  if (dh < 1)
    dh = 1;
  {
    say (p, "depth map (depth/depth.tif)");
    const char *paths[1] = { path };
    fct_image_write_opts_t o = { FCT_PIX_F32, 0, NULL };
    raster_t r = { ctx, dw, dh, 1, { 1 }, { 0 }, 0, syn_pitch_mm (p->scanner_dpi), depth_row };
    if (join2 (dir, sizeof dir, out, "depth", NULL, err) < 0 || fct_mkdir_p (dir, err) < 0
        || fct_path_join (path, sizeof path, dir, "depth.tif", err) < 0
        || raster_write (&r, paths, &o, err) < 0)
      goto done;
  }

  /* Infrared (underdrawing) at half the capture resolution. */
  double ir_dpi = p->dpi / 2;
  if (p->technical_ir)
    {
      say (p, "infrared (technical/ir.tif)");
      int iw = (int) lround (l.painting_w_mm / 25.4 * ir_dpi);
      int ih = (int) lround (l.painting_h_mm / 25.4 * ir_dpi);
      const char *paths[1] = { path };
      fct_image_write_opts_t o = { FCT_PIX_U16, 0, NULL };
      raster_t r = { ctx, iw < 1 ? 1 : iw, ih < 1 ? 1 : ih, 1, { 1 }, { 0 }, 0,
                     syn_pitch_mm (ir_dpi), ir_row };
      if (join2 (dir, sizeof dir, out, "technical", NULL, err) < 0 || fct_mkdir_p (dir, err) < 0
          || fct_path_join (path, sizeof path, dir, "ir.tif", err) < 0
          || raster_write (&r, paths, &o, err) < 0)
        goto done;
    }

  if (join2 (path, sizeof path, out, "truth", "poses.json", err) < 0
      || write_poses (path, p, &l, err) < 0
      || join2 (path, sizeof path, out, "truth", "synth.json", err) < 0
      || write_synth_json (path, ctx, &l, sel, dw, dh, ir_dpi, err) < 0
      || fct_path_join (path, sizeof path, out, "painting.json", err) < 0
      || write_painting_json (path, p, &l, err) < 0)
    goto done;
  rc = 0;

done:
  syn_tile_free (&tile);
  fct_lp_free (&lp);
  fct_pool_destroy (&pool);
  fct_synth_surface_destroy (&surf);
  fct_synth_layout_free (&l);
  free (full);
  free (used);
  free (ctx);
  return rc;
}
