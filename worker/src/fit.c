/* fit.c: the tile fit — from a folder of photographs to the maps and
 * report.json (fit.h).
 *
 * Pipeline per strip of rows (all on one pool, all cores):
 *   [per-pixel only] light directions of every pixel to every LED (rows)
 *   stack read: decode + linearise + flat-field + luminance (images)
 *   photometric stereo (rows), normals copied into the tile's normal map
 *   strip sinks (RTI fitters), then the strip's maps are handed to the
 *   writer thread, which writes them while the pool reads and fits the
 *   next strip (the strip map buffers are double: one set is filled while
 *   the other is written).
 * After the last strip: the writer thread finishes and syncs the streamed
 * maps while the pool runs the flatten high-pass of the whole normal map;
 * then normal.exr / normal.png, the sinks' end, renames, report.json.
 *
 * Memory (K lights, W x H tile, R strip rows, T threads):
 *   stack strip  8-bit photographs, far lights (the compact form, fit.h):
 *                K R W (3 code bytes + 1 kept flag) = 4 K R W bytes, plus
 *                the flat lines 12 K R (cells + 17) bytes (12 MB at full
 *                size, 158 cells);
 *                else K R W (3 floats + 1 float + 1 byte) = 17 K R W bytes
 *   directions   12 K R W bytes (per-pixel only)
 *   read buffers T (R + 2) W 12 bytes; fit scratch T K 1 KiB
 *   strip maps   31 floats R W (14 of them twice); normal map 12 W H bytes
 * With K = 90, W = 4896, R = 64: 125 MB of compact strip (480 MB in
 * floats) and 190 MB of map.
 *
 * Light matching: images are the tile's image files in sorted order.  When
 * the LP names (basenames) are exactly the image names, each image takes
 * its own LP line; otherwise image i takes LP line i and a warning says so.
 * Lights at or below the painting plane (lz <= 0) are dropped with a
 * warning; fewer than 3 left is an error.
 */
#include "facture/fit.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>

#include "facture/alloc.h"
#include "facture/dome.h"
#include "facture/flatfield.h"
#include "facture/flatten.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/json.h"
#include "facture/lp.h"
#include "facture/normals.h"
#include "facture/stack.h"

#define MAX_STRIP_ROWS 64

static const char *const IMAGE_EXTS[]
  = { "jpg", "jpeg", "png", "tif", "tiff", "exr", "cr2", "cr3", "nef", "arw", "dng", "raf",
      "orf", "rw2", "pef", "srw", NULL };

int
fct_input_color_parse (const char *name, fct_input_color_t *out)
{
  static const struct
  {
    const char *name;
    fct_input_color_t v;
  } names[] = { { "auto", FCT_INPUT_AUTO }, { "srgb", FCT_INPUT_SRGB }, { "linear", FCT_INPUT_LINEAR } };
  for (size_t i = 0; name && i < sizeof names / sizeof names[0]; i++)
    if (strcmp (name, names[i].name) == 0)
      {
        *out = names[i].v;
        return 0;
      }
  return -1;
}

void
fct_fit_opts_default (fct_fit_opts_t *o)
{
  memset (o, 0, sizeof *o);
  o->input = FCT_INPUT_AUTO;
  o->method = FCT_FIT_ROBUST;
  o->flatten = -1;
}

/* Outputs written while strips stream, then renamed. */
enum { O_NRAW, O_ALB_EXR, O_ALB_PNG, O_MED_PNG, O_SPEC_EXR, O_SPEC_PNG, O_SMAX_EXR, O_SMAX_PNG,
       O_RES_EXR, O_NORM_EXR, O_NORM_PNG, O_COUNT };
static const char *const OUT_NAMES[O_COUNT]
  = { "normal_raw.exr", "albedo.exr", "albedo.png", "albedo_median.png", "specular.exr",
      "specular.png", "specular_max.exr", "specular_max.png", "residual.exr", "normal.exr",
      "normal.png" };
static const int OUT_CH[O_COUNT] = { 3, 3, 3, 3, 1, 1, 1, 1, 3, 3, 3 };

typedef struct {
  const fct_fit_opts_t *o;
  const fct_log_t *log;
  char tile[FCT_PATH_MAX], out[FCT_PATH_MAX], lp_path[FCT_PATH_MAX], capture[FCT_PATH_MAX];
  char flat_dir[FCT_PATH_MAX], cache_path[FCT_PATH_MAX], dome_path[FCT_PATH_MAX];
  char tmp[O_COUNT][FCT_PATH_MAX];
  bool tmp_made[O_COUNT];
  char **names;
  size_t nnames;
  char **flat_names;
  size_t nflat;
  fct_lp_t lp;
  bool names_matched;
  /* usable lights */
  size_t K;
  size_t *img_of;       /* usable light j -> image index (and flat index) */
  size_t *lp_line;      /* usable light j -> LP line (and dome LED) */
  fct_vec3_t *far;      /* K */
  float *far_lz;        /* K */
  char **use_names;     /* K borrowed names */
  fct_stack_t *stack;
  fct_flat_t *flat_own;
  const fct_flat_t *flat;
  bool flat_cached;
  double white;
  const char *white_from;
  float *gain;          /* K * 3 */
  fct_dome_t *dome;
  double dpi;
  fct_pool_t *pool;
  int threads;
  fct_ps_t *ps;
  fct_ps_params_t pp;
  int W, H, R;
  size_t strip_bytes;
  float *rgb, *lum, *dirs;
  uint8_t *used;
  bool compact;         /* the strip in the compact form (fit.h): codes + line, no rgb / lum */
  uint8_t *codes;       /* K R W 3 */
  float *line;          /* fct_stack_line_floats */
  fct_strip_codes_t cx; /* the current strip's description (fct_stack_read fills it) */
  float *s_norm, *s_alb, *s_med, *s_sres, *s_smax, *s_res, *enc;
  float *normal_map;
  float **scratch;
  fct_ps_stats_t *stats; /* per thread */
  uint64_t *kept;        /* per thread x K */
  fct_image_writer_t *wr[O_COUNT];
  struct wthread *wt;     /* the writer thread of the streamed maps */
  bool sinks_begun;
  size_t blk_sink[FCT_FIT_MAX_SINKS]; /* the sinks that take this strip's blocks (fit.h) */
  size_t nblk;
  size_t lanes;                       /* the kernel's block width (fct_ps_lanes) */
  double t_flat, t_read, t_fit, t_sink, t_write, t_flatten, t_total;
  double t_sink_begin, t_sink_end; /* the sinks' begin and end callbacks (RTI: set-up; solve, quantise, write) */
  double t_write_bg;      /* the writer thread's busy seconds */
  double t_write_bg_cpu;  /* and its CPU seconds */
  double t_write_normals; /* normal.exr + normal.png, after the flattening */
  double t_write_last;    /* then the wait for the writer thread's closes */
  int flatten;
} fit_t;

static double
now (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int
parent (char *out, const char *path, int levels, fct_err_t *err)
{
  char tmp[FCT_PATH_MAX];
  snprintf (tmp, sizeof tmp, "%s", path);
  for (int i = 0; i < levels; i++)
    {
      /* dirname of "a/b/" must be "a": drop trailing slashes first */
      size_t n = strlen (tmp);
      while (n > 1 && tmp[n - 1] == '/')
        tmp[--n] = '\0';
      char up[FCT_PATH_MAX];
      if (fct_path_dirname (up, sizeof up, tmp, err) != 0)
        return -1;
      snprintf (tmp, sizeof tmp, "%s", up);
    }
  snprintf (out, FCT_PATH_MAX, "%s", tmp);
  return 0;
}

/* ---------- set-up ---------- */

static int
find_lp (fit_t *F, fct_err_t *err)
{
  if (F->o->lp_path)
    {
      if (!fct_is_file (F->o->lp_path))
        return fct_err_set (err, FCT_ENOENT, "%s: LP file not found (--lp)", F->o->lp_path);
      snprintf (F->lp_path, sizeof F->lp_path, "%s", F->o->lp_path);
      return 0;
    }
  for (int lv = 2; lv >= 1; lv--)
    {
      char up[FCT_PATH_MAX];
      if (parent (up, F->tile, lv, err) != 0)
        return -1;
      if (fct_path_join (F->lp_path, sizeof F->lp_path, up, "dome.lp", err) != 0)
        return -1;
      if (fct_is_file (F->lp_path))
        return 0;
    }
  return fct_err_set (err, FCT_ENOENT,
                      "%s: no dome.lp found two or one levels up (a capture's CAPTURE/dome.lp); "
                      "give the light file with --lp",
                      F->tile);
}

static int
match_lights (fit_t *F, fct_err_t *err)
{
  if (fct_lp_read (F->lp_path, &F->lp, err) != 0)
    return -1;
  if (F->lp.count != F->nnames)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: lists %zu lights but %s has %zu photographs; the LP file must have "
                        "one line per photograph",
                        F->lp_path, F->lp.count, F->tile, F->nnames);
  size_t n = F->nnames;
  /* lp_of[i]: LP line of image i. */
  size_t *lp_of = calloc (n, sizeof *lp_of);
  if (!lp_of)
    return fct_err_set (err, FCT_ENOMEM, "out of memory");
  bool all = true;
  for (size_t i = 0; i < n && all; i++)
    {
      bool found = false;
      for (size_t j = 0; j < n; j++)
        if (strcmp (fct_lp_basename (F->lp.entries[j].name), F->names[i]) == 0)
          {
            lp_of[i] = j;
            found = true;
            break;
          }
      all = found;
    }
  /* A one-to-one match (names are unique within the folder; check the LP
   * does not name one image twice). */
  if (all)
    for (size_t i = 0; i < n && all; i++)
      for (size_t j = i + 1; j < n; j++)
        if (lp_of[i] == lp_of[j])
          {
            all = false;
            break;
          }
  F->names_matched = all;
  if (!all)
    {
      for (size_t i = 0; i < n; i++)
        lp_of[i] = i;
      fct_log (F->log, FCT_LOG_WARN,
               "%s: the LP's file names do not match the photographs of %s; image %zu of the "
               "sorted folder takes LP line %zu, and so on (check the order)",
               F->lp_path, F->tile, (size_t) 1, (size_t) 1);
    }
  F->img_of = calloc (n, sizeof *F->img_of);
  F->lp_line = calloc (n, sizeof *F->lp_line);
  F->far = calloc (n, sizeof *F->far);
  F->far_lz = calloc (n, sizeof *F->far_lz);
  F->use_names = calloc (n, sizeof *F->use_names);
  if (!F->img_of || !F->lp_line || !F->far || !F->far_lz || !F->use_names)
    {
      free (lp_of);
      return fct_err_set (err, FCT_ENOMEM, "out of memory");
    }
  F->K = 0;
  for (size_t i = 0; i < n; i++)
    {
      fct_vec3_t d = F->lp.entries[lp_of[i]].dir;
      if (!(d.z > 0.0))
        {
          fct_log (F->log, FCT_LOG_WARN, "%s: light of %s (line %zu) is at or below the painting "
                   "plane (lz = %g); it is not used", F->lp_path, F->names[i], lp_of[i] + 2, d.z);
          continue;
        }
      F->img_of[F->K] = i;
      F->lp_line[F->K] = lp_of[i];
      F->far[F->K] = d;
      F->far_lz[F->K] = (float) d.z;
      F->use_names[F->K] = F->names[i];
      F->K++;
    }
  free (lp_of);
  if (F->K < 3)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: only %zu usable lights (above the painting plane); photometric "
                        "stereo needs at least 3",
                        F->lp_path, F->K);
  return 0;
}

static double
json_number_at (const char *path, const char *key, double fallback)
{
  if (!fct_is_file (path))
    return fallback;
  fct_json_t *root = NULL;
  fct_err_t e;
  fct_err_clear (&e);
  if (fct_json_read_file (path, &root, &e) != 0)
    return fallback;
  double v = fct_json_number (fct_json_get (root, key), fallback);
  fct_json_free (&root);
  return v;
}

/* The capture's painting.json "white_reflectance": 1 and *white when it
 * is there, 0 when the file or the member is absent, -1 when the file is
 * not JSON or the value is not a reflectance. */
static int
painting_white (const fit_t *F, double *white, fct_err_t *err)
{
  char pj[FCT_PATH_MAX];
  if (fct_path_join (pj, sizeof pj, F->capture, "painting.json", err) != 0)
    return -1;
  if (!fct_is_file (pj))
    return 0;
  fct_json_t *root = NULL;
  if (fct_json_read_file (pj, &root, err) != 0)
    return -1;
  const fct_json_t *v = fct_json_get (root, "white_reflectance");
  int rc = 0;
  if (v)
    {
      double r = fct_json_number (v, -1);
      if (!(r > 0 && r <= 1))
        rc = fct_err_set (err, FCT_EFORMAT, "%s: \"white_reflectance\" must be the white "
                          "target's reflectance, a number in (0, 1] (as on its calibration "
                          "sheet), or be left out", pj);
      else
        {
          *white = r;
          rc = 1;
        }
    }
  fct_json_free (&root);
  return rc;
}

static int
setup_flat (fit_t *F, fct_err_t *err)
{
  const fct_fit_opts_t *o = F->o;
  if (o->no_flat)
    return 0;
  double t0 = now ();
  if (o->flat_model)
    {
      F->flat = o->flat_model;
      if (fct_flat_lights (F->flat) != F->nnames || fct_flat_width (F->flat) != F->W
          || fct_flat_height (F->flat) != F->H)
        return fct_err_set (err, FCT_EINVAL, "the given flat-field model (%zu lights, %dx%d) does "
                            "not fit this tile (%zu photographs, %dx%d)", fct_flat_lights (F->flat),
                            fct_flat_width (F->flat), fct_flat_height (F->flat), F->nnames, F->W, F->H);
    }
  else
    {
      if (o->flat_dir)
        {
          if (!fct_is_dir (o->flat_dir))
            return fct_err_set (err, FCT_ENOENT, "%s: flat-field folder not found (--flat)",
                                o->flat_dir);
          snprintf (F->flat_dir, sizeof F->flat_dir, "%s", o->flat_dir);
        }
      else
        {
          if (fct_path_join (F->flat_dir, sizeof F->flat_dir, F->capture, "flat", err) != 0)
            return -1;
          if (!fct_is_dir (F->flat_dir))
            {
              fct_log (F->log, FCT_LOG_WARN, "%s: no flat-field set; fitting without it (albedo "
                       "is then in camera units, not reflectance; --no-flat silences this)",
                       F->flat_dir);
              F->flat_dir[0] = '\0';
              return 0;
            }
        }
      if (fct_list_files (F->flat_dir, IMAGE_EXTS, &F->flat_names, &F->nflat, err) != 0)
        return -1;
      if (F->nflat != F->nnames)
        return fct_err_set (err, FCT_EFORMAT,
                            "%s: %zu flat-field images for %zu photographs in %s; the flat set "
                            "needs one white image per light",
                            F->flat_dir, F->nflat, F->nnames, F->tile);
      const char *cache = NULL;
      if (o->flat_cache)
        cache = o->flat_cache[0] ? o->flat_cache : NULL;
      else
        {
          char up[FCT_PATH_MAX], name[64];
          if (parent (up, F->flat_dir, 1, err) != 0)
            return -1;
          snprintf (name, sizeof name, ".facture-cache/flat-%dx%d.bin", F->W, F->H);
          if (fct_path_join (F->cache_path, sizeof F->cache_path, up, name, err) != 0)
            return -1;
          cache = F->cache_path;
        }
      if (cache && cache != F->cache_path)
        snprintf (F->cache_path, sizeof F->cache_path, "%s", cache);
      if (fct_flat_load_or_build (F->flat_dir, F->flat_names, F->nflat, F->W, F->H, o->input,
                                  cache, F->pool, F->log, &F->flat_own, &F->flat_cached, err)
          != 0)
        return -1;
      F->flat = F->flat_own;
    }
  /* White reflectance: option, then the capture's painting.json, then the
   * synthetic truth, then 0.99. */
  char synth[FCT_PATH_MAX];
  F->white = 0.99;
  F->white_from = "default";
  int in_painting = 0;
  if (o->white > 0)
    {
      F->white = o->white;
      F->white_from = "option";
    }
  else if ((in_painting = painting_white (F, &F->white, err)) < 0)
    return -1;
  else if (in_painting)
    F->white_from = "painting.json";
  else if (fct_path_join (synth, sizeof synth, F->capture, "truth/synth.json", err) == 0)
    {
      double v = json_number_at (synth, "white_reflectance", 0);
      if (v > 0 && v <= 1)
        {
          F->white = v;
          F->white_from = "truth/synth.json";
        }
    }
  F->gain = fct_alloc_array (F->K * 3, sizeof (float), "flat gains", err);
  if (!F->gain)
    return -1;
  for (size_t j = 0; j < F->K; j++)
    for (int c = 0; c < 3; c++)
      F->gain[j * 3 + c]
        = (float) (F->white * F->far_lz[j] / fct_flat_mean (F->flat, F->img_of[j], c));
  F->t_flat = now () - t0;
  return 0;
}

static int
setup_dome (fit_t *F, fct_err_t *err)
{
  const fct_fit_opts_t *o = F->o;
  if (!o->per_pixel)
    return 0;
  if (o->dome_path)
    snprintf (F->dome_path, sizeof F->dome_path, "%s", o->dome_path);
  else
    {
      char up[FCT_PATH_MAX];
      if (fct_path_dirname (up, sizeof up, F->lp_path, err) != 0
          || fct_path_join (F->dome_path, sizeof F->dome_path, up, "dome.json", err) != 0)
        return -1;
    }
  if (!fct_is_file (F->dome_path))
    return fct_err_set (err, FCT_ENOENT, "%s: dome geometry not found; --per-pixel needs "
                        "dome.json (give it with --dome)", F->dome_path);
  F->dome = malloc (sizeof *F->dome);
  if (!F->dome)
    return fct_err_set (err, FCT_ENOMEM, "out of memory");
  if (fct_dome_read_json (F->dome_path, F->dome, err) != 0)
    return -1;
  if (F->dome->count != F->nnames)
    return fct_err_set (err, FCT_EFORMAT, "%s: %zu LEDs but %zu photographs in %s",
                        F->dome_path, F->dome->count, F->nnames, F->tile);
  F->dpi = o->dpi;
  if (!(F->dpi > 0))
    {
      char pj[FCT_PATH_MAX];
      if (fct_path_join (pj, sizeof pj, F->capture, "painting.json", err) != 0)
        return -1;
      F->dpi = json_number_at (pj, "dpi", 0);
      if (!(F->dpi > 0 && F->dpi < 100000))
        return fct_err_set (err, FCT_ENOENT, "%s: no usable \"dpi\"; --per-pixel needs the "
                            "capture DPI (give it with --dpi)", pj);
    }
  return 0;
}

/* The stack strip (rgb, lum, used, dirs): hundreds of MB written in full by
 * every strip's read (and the tile's normal map, 190 MB at full size,
 * written once).  Aligned to 2 MiB and marked for transparent huge
 * pages, so that its first touch takes one fault per 2 MiB instead of one
 * per 4 KiB page (measured on this project's VM: 480 MB first touched in
 * 1.9 s of CPU with 4 KiB pages, 0.9 s with huge pages), and so that the
 * kernel's ~450 interleaved plane streams need far fewer TLB entries.
 * Where huge pages are off or unavailable this is a plain aligned block.
 * Caller owns the result; free with free(). */
static void *
strip_alloc (size_t n, size_t size, const char *what, fct_err_t *err)
{
  size_t bytes;
  if (!fct_size_mul (n, size, &bytes) || bytes > FCT_MAX_ALLOC)
    {
      fct_err_set (err, FCT_ENOMEM, "%s: %zu x %zu bytes is beyond the allocation limit", what, n,
                   size);
      return NULL;
    }
  const size_t huge = (size_t) 2 << 20;
  void *p = NULL;
  if (bytes < huge)
    return fct_alloc_array (n, size, what, err);
  if (posix_memalign (&p, huge, bytes) != 0)
    {
      fct_err_set (err, FCT_ENOMEM, "%s: out of memory (%zu MB)", what, bytes >> 20);
      return NULL;
    }
#ifdef MADV_HUGEPAGE
  (void) madvise (p, bytes & ~(huge - 1), MADV_HUGEPAGE); /* advice only: failure is harmless */
#endif
  return p;
}

static int
setup_buffers (fit_t *F, fct_err_t *err)
{
  size_t K = F->K, W = (size_t) F->W;
  /* The compact form for 8-bit photographs under far lights: 3 bytes of
   * codes and the kept flag per sample, and the flat model's lines (K x 3
   * lines of at most FCT_FLAT_MAX_CELLS + 17 floats per row) instead of
   * 17 bytes of RGB, Y and flag: 125 MB against 480 MB at full size. */
  F->compact = !F->o->per_pixel && fct_stack_compact (F->stack, F->flat);
  size_t per_row = F->compact ? K * W * (3 + 1) + fct_stack_line_floats (F->stack, F->flat, 1) * 4
                              : K * W * (12 + 4 + 1) + (F->o->per_pixel ? K * W * 12 : 0);
  size_t limit = F->o->mem_limit ? F->o->mem_limit : ((size_t) 1 << 30);
  size_t rows = limit / per_row;
  if (rows < 1)
    rows = 1;
  if (F->o->strip_rows > 0)
    rows = (size_t) F->o->strip_rows;
  if (rows > MAX_STRIP_ROWS && F->o->strip_rows <= 0)
    rows = MAX_STRIP_ROWS;
  if (rows > (size_t) F->H)
    rows = (size_t) F->H;
  F->R = (int) rows;
  size_t plane = rows * W;
  F->strip_bytes = per_row * rows;
  if (F->compact)
    {
      size_t lines = fct_stack_line_floats (F->stack, F->flat, (int) rows);
      if (!lines || !(F->codes = strip_alloc (K * 3, plane, "stack strip (codes)", err))
          || !(F->line = strip_alloc (lines, sizeof (float), "stack strip (flat lines)", err)))
        return lines ? -1 : fct_err_set (err, FCT_ENOMEM, "stack strip (flat lines): size overflows");
    }
  else if (!(F->rgb = strip_alloc (K * 3, plane * sizeof (float), "stack strip (RGB)", err))
           || !(F->lum = strip_alloc (K, plane * sizeof (float), "stack strip (luminance)", err)))
    return -1;
  if (!(F->used = strip_alloc (K, plane, "stack strip (mask)", err)))
    return -1;
  if (F->o->per_pixel
      && !(F->dirs = strip_alloc (K * 3, plane * sizeof (float), "light directions", err)))
    return -1;
  if (!(F->s_norm = fct_alloc_array (plane, 3 * sizeof (float), "strip maps", err))
      || !(F->s_alb = fct_alloc_array (plane, 3 * sizeof (float), "strip maps", err))
      || !(F->s_med = fct_alloc_array (plane, 3 * sizeof (float), "strip maps", err))
      || !(F->s_res = fct_alloc_array (plane, 3 * sizeof (float), "strip maps", err))
      || !(F->enc = fct_alloc_array (plane, 3 * sizeof (float), "strip maps", err))
      || !(F->s_sres = fct_alloc_array (plane, sizeof (float), "strip maps", err))
      || !(F->s_smax = fct_alloc_array (plane, sizeof (float), "strip maps", err)))
    return -1;
  if (!(F->normal_map = strip_alloc ((size_t) F->W * F->H, 3 * sizeof (float),
                                     "normal map of the tile", err)))
    return -1;
  F->scratch = calloc ((size_t) F->threads, sizeof *F->scratch);
  F->stats = calloc ((size_t) F->threads, sizeof *F->stats);
  F->kept = calloc ((size_t) F->threads * K, sizeof *F->kept);
  if (!F->scratch || !F->stats || !F->kept)
    return fct_err_set (err, FCT_ENOMEM, "out of memory");
  for (int t = 0; t < F->threads; t++)
    if (!(F->scratch[t] = fct_alloc_array (fct_ps_scratch_floats (F->ps), sizeof (float),
                                           "fit scratch", err)))
      return -1;
  return 0;
}

/* How each map is stored (docs/image-io.md has the measurements behind
 * it).  PNG: 16-bit, stored without compression by Facture's encoder
 * (level "0"): the maps' low bytes are noise, the best deflate leaves them
 * at 85-88 % for 10-20x the CPU.  The sRGB maps are encoded by the
 * writer's table.  EXR: the normals in float, albedo, specular and the
 * residual in half (11-bit mantissa, 5e-4 relative: far below their
 * noise), all without compression: PIZ saved 8 % on float normals and
 * 25 % on the half maps for 15-45x the CPU of writing them raw. */
static int
open_map (fit_t *F, int i, fct_err_t *err)
{
  bool png = strstr (OUT_NAMES[i], ".png") != NULL;
  fct_image_write_opts_t wo = { .type = png ? FCT_PIX_U16
                                        : (i == O_NRAW || i == O_NORM_EXR) ? FCT_PIX_F32
                                                                           : FCT_PIX_F16,
                                .compression = png ? "0" : "none" };
  if (fct_image_writer_open (F->tmp[i], F->W, F->H, OUT_CH[i], &wo, &F->wr[i], err) != 0)
    return -1;
  F->tmp_made[i] = true;
  if (F->o->scratch_outputs && fct_image_writer_set_scratch (F->wr[i], err) != 0)
    return -1;
  if ((i == O_ALB_PNG || i == O_MED_PNG || i == O_SPEC_PNG)
      && fct_image_writer_set_srgb (F->wr[i], err) != 0)
    return -1;
  return 0;
}

static int writer_start (fit_t *F, fct_err_t *err);

static int
open_writers (fit_t *F, fct_err_t *err)
{
  for (int i = 0; i < O_COUNT; i++)
    {
      char name[128];
      snprintf (name, sizeof name, ".tmp-%s", OUT_NAMES[i]);
      if (fct_path_join (F->tmp[i], sizeof F->tmp[i], F->out, name, err) != 0)
        return -1;
    }
  for (int i = 0; i < O_NORM_EXR; i++)
    if (open_map (F, i, err) != 0)
      return -1;
  return writer_start (F, err);
}

/* ---------- per strip ---------- */

typedef struct {
  fit_t *F;
  int y0, rows;
} strip_ctx_t;

static int
dirs_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  strip_ctx_t *c = vctx;
  fit_t *F = c->F;
  size_t plane = (size_t) c->rows * F->W;
  for (size_t r = begin; r < end; r++)
    for (int x = 0; x < F->W; x++)
      {
        fct_vec3_t p = fct_dome_pixel_mm (x, c->y0 + (int) r, F->W, F->H, F->dpi);
        for (size_t j = 0; j < F->K; j++)
          {
            double d2;
            fct_vec3_t l = fct_dome_dir (F->dome, F->lp_line[j], p, &d2);
            size_t at = r * F->W + x;
            F->dirs[(j * 3 + 0) * plane + at] = (float) l.x;
            F->dirs[(j * 3 + 1) * plane + at] = (float) l.y;
            F->dirs[(j * 3 + 2) * plane + at] = (float) l.z;
          }
      }
  return 0;
}

/* The kernel's blocks of one row to the sinks that take them (fit.h). */
typedef struct {
  fit_t *F;
  int thread, r;
} blk_ctx_t;

static void
block_cb (void *vctx, size_t x0, size_t nb, size_t lanes, const float *rgb)
{
  const blk_ctx_t *b = vctx;
  const fct_strip_sink_t *sinks = b->F->o->sinks;
  for (size_t i = 0; i < b->F->nblk; i++)
    {
      const fct_strip_sink_t *s = &sinks[b->F->blk_sink[i]];
      s->block (s->ctx, b->thread, b->r, x0, nb, lanes, rgb);
    }
}

static int
fit_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  strip_ctx_t *c = vctx;
  fit_t *F = c->F;
  size_t W = (size_t) F->W, plane = (size_t) c->rows * W;
  for (size_t r = begin; r < end; r++)
    {
      size_t off = r * W;
      blk_ctx_t bc = { F, thread, (int) r };
      fct_ps_row_t row = { .n = W, .stride = plane, .used = F->used + off,
                           .block = F->nblk ? block_cb : NULL, .block_ctx = &bc };
      if (F->compact)
        {
          row.codes = F->codes + 3 * off;
          row.cx = &F->cx;
          row.line = F->cx.line + r * F->K * 3 * F->cx.line_stride;
          row.line_kstride = F->cx.line_stride;
        }
      else
        {
          row.lum = F->lum + off;
          row.rgb = F->rgb + off;
          row.dirs = F->dirs ? F->dirs + off : NULL;
        }
      fct_ps_out_t out = { .normal = F->s_norm + 3 * off, .albedo = F->s_alb + 3 * off,
                           .median = F->s_med + 3 * off, .spec_res = F->s_sres + off,
                           .spec_max = F->s_smax + off, .residual = F->s_res + 3 * off };
      fct_ps_fit_row (F->ps, &row, &out, &F->stats[thread], F->scratch[thread]);
      uint64_t *kept = F->kept + (size_t) thread * F->K;
      /* The kept flags are 0 or 1: 8 at a time, a word's byte sum is
       * (w * 0x0101010101010101) >> 56 (at most 8, no carry between
       * bytes); this file is built at -O2, where the byte loop stayed
       * scalar (2 % of a /tmp/mid fit's samples). */
      for (size_t k = 0; k < F->K; k++)
        {
          const uint8_t *u = F->used + k * plane + off;
          uint64_t s = 0;
          size_t x = 0;
          for (; x + 8 <= W; x += 8)
            {
              uint64_t w;
              memcpy (&w, u + x, sizeof w);
              s += (w * 0x0101010101010101ull) >> 56;
            }
          for (; x < W; x++)
            s += u[x];
          kept[k] += s;
        }
    }
  return 0;
}

/* ---------- the writer thread ----------
 *
 * The nine streamed maps are written by one thread of their own, so that
 * their conversion, encoding and write(2) calls overlap the next strip's
 * decoding and fitting instead of stopping the pool (and the fsync of the
 * closes overlaps the flatten pass).  Hand-over: the strip's six map
 * buffers go to the thread and the fit gets the spare set, which the
 * thread has finished with (write_strip waits for it to be idle first).
 * At most one job is pending; the main thread waits only when the writer
 * is still busy with the previous strip, and that wait is what report.json
 * calls time_s.write; the thread's own busy time is write_background.
 * The thread touches only the streamed writers (F->wr[0 .. O_NORM_EXR)),
 * and only between a hand-over and the next idle state. */

enum { M_NORM, M_ALB, M_MED, M_SRES, M_SMAX, M_RES, M_COUNT };
static const int M_CH[M_COUNT] = { 3, 3, 3, 1, 1, 3 };

enum { W_IDLE, W_STRIP, W_CLOSE, W_QUIT };

struct wthread {
  fit_t *F;
  pthread_t th;
  pthread_mutex_t mu;
  pthread_cond_t cv;
  int job;                 /* W_*: set by the main thread, W_IDLE by the writer */
  int y0, rows;
  float *set[M_COUNT];     /* the buffers of the strip being written */
  float *spare[M_COUNT];   /* the other set, owned here, freed at the end */
  int rc;                  /* 0, or -1 once a write failed (err says why) */
  fct_err_t err;
  double busy;             /* wall seconds spent on jobs */
  double cpu;              /* the thread's CPU seconds (user + system) */
};

static int
write_streamed (fit_t *F, float *const *set, int y0, int rows, fct_err_t *err)
{
  for (int j = 0; j < O_NORM_EXR; j++)
    {
      const float *src = NULL;
      switch (j)
        {
        case O_NRAW: src = set[M_NORM]; break;
        case O_ALB_EXR: src = set[M_ALB]; break;
        case O_SPEC_EXR: src = set[M_SRES]; break;
        case O_SMAX_EXR: src = set[M_SMAX]; break;
        case O_RES_EXR: src = set[M_RES]; break;
        case O_SMAX_PNG: src = set[M_SMAX]; break; /* already a display value in [0, 1] */
        case O_ALB_PNG: src = set[M_ALB]; break;   /* linear; sRGB by the writer */
        case O_MED_PNG: src = set[M_MED]; break;
        case O_SPEC_PNG: src = set[M_SRES]; break;
        default: continue;
        }
      if (fct_image_writer_write_rows (F->wr[j], y0, y0 + rows, src, err) != 0)
        return -1;
    }
  return 0;
}

static void *
writer_main (void *arg)
{
  struct wthread *t = arg;
  pthread_mutex_lock (&t->mu);
  for (;;)
    {
      while (t->job == W_IDLE)
        pthread_cond_wait (&t->cv, &t->mu);
      int job = t->job;
      if (job == W_QUIT)
        break;
      pthread_mutex_unlock (&t->mu);
      double t0 = now ();
      fct_err_t e;
      fct_err_clear (&e);
      int rc = 0;
      if (t->rc == 0 && job == W_STRIP)
        rc = write_streamed (t->F, t->set, t->y0, t->rows, &e);
      else if (t->rc == 0 && job == W_CLOSE)
        for (int j = 0; j < O_NORM_EXR && rc == 0; j++)
          rc = fct_image_writer_close (&t->F->wr[j], &e);
      double busy = now () - t0;
      pthread_mutex_lock (&t->mu);
      t->busy += busy;
      if (rc != 0 && t->rc == 0)
        {
          t->rc = -1;
          t->err = e;
        }
      t->job = W_IDLE;
      pthread_cond_broadcast (&t->cv);
    }
  struct timespec ts;
  if (clock_gettime (CLOCK_THREAD_CPUTIME_ID, &ts) == 0)
    t->cpu = ts.tv_sec + ts.tv_nsec * 1e-9;
  pthread_mutex_unlock (&t->mu);
  return NULL;
}

/* Waits until the writer is idle; -1 with its error if a write failed.
 * Called with t->mu held. */
static int
wait_idle_locked (struct wthread *t, fct_err_t *err)
{
  while (t->job != W_IDLE)
    pthread_cond_wait (&t->cv, &t->mu);
  if (t->rc != 0)
    {
      if (err)
        *err = t->err;
      return -1;
    }
  return 0;
}

static int
writer_start (fit_t *F, fct_err_t *err)
{
  struct wthread *t = calloc (1, sizeof *t);
  if (!t)
    return fct_err_set (err, FCT_ENOMEM, "out of memory");
  t->F = F;
  size_t plane = (size_t) F->R * F->W;
  for (int m = 0; m < M_COUNT; m++)
    if (!(t->spare[m] = fct_alloc_array (plane, M_CH[m] * sizeof (float), "strip maps", err)))
      {
        for (int k = 0; k < m; k++)
          free (t->spare[k]);
        free (t);
        return -1;
      }
  pthread_mutex_init (&t->mu, NULL);
  pthread_cond_init (&t->cv, NULL);
  t->job = W_IDLE;
  int rc = pthread_create (&t->th, NULL, writer_main, t);
  if (rc != 0)
    {
      pthread_cond_destroy (&t->cv);
      pthread_mutex_destroy (&t->mu);
      for (int m = 0; m < M_COUNT; m++)
        free (t->spare[m]);
      free (t);
      return fct_err_errno (err, rc, "cannot start the map writer thread");
    }
  F->wt = t;
  return 0;
}

/* Stops the thread (after its current job) and frees the spare set.
 * Accepts a fit without a writer thread. */
static void
writer_stop (fit_t *F)
{
  struct wthread *t = F->wt;
  if (!t)
    return;
  pthread_mutex_lock (&t->mu);
  while (t->job != W_IDLE)
    pthread_cond_wait (&t->cv, &t->mu);
  t->job = W_QUIT;
  pthread_cond_broadcast (&t->cv);
  pthread_mutex_unlock (&t->mu);
  pthread_join (t->th, NULL);
  pthread_cond_destroy (&t->cv);
  pthread_mutex_destroy (&t->mu);
  F->t_write_bg = t->busy;
  F->t_write_bg_cpu = t->cpu;
  for (int m = 0; m < M_COUNT; m++)
    {
      free (t->spare[m]);
      free (t->set[m]); /* never the same buffer as F->s_* */
    }
  free (t);
  F->wt = NULL;
}

static int
writer_post (fit_t *F, int job, int y0, int rows, fct_err_t *err)
{
  struct wthread *t = F->wt;
  pthread_mutex_lock (&t->mu);
  if (wait_idle_locked (t, err) != 0)
    {
      pthread_mutex_unlock (&t->mu);
      return -1;
    }
  if (job == W_STRIP)
    {
      float **cur[M_COUNT] = { &F->s_norm, &F->s_alb, &F->s_med, &F->s_sres, &F->s_smax,
                               &F->s_res };
      for (int m = 0; m < M_COUNT; m++)
        {
          /* The strip's buffers go to the writer; the fit gets the set
           * the writer has just finished (or the spare, the first time). */
          float *done = t->set[m] ? t->set[m] : t->spare[m];
          if (!t->set[m])
            t->spare[m] = NULL; /* now owned through F->s_* */
          t->set[m] = *cur[m];
          *cur[m] = done;
        }
      t->y0 = y0;
      t->rows = rows;
    }
  t->job = job;
  pthread_cond_broadcast (&t->cv);
  pthread_mutex_unlock (&t->mu);
  return 0;
}

static int
writer_wait (fit_t *F, fct_err_t *err)
{
  struct wthread *t = F->wt;
  pthread_mutex_lock (&t->mu);
  int rc = wait_idle_locked (t, err);
  pthread_mutex_unlock (&t->mu);
  return rc;
}

/* Hands the strip's maps to the writer thread (waiting only if it is
 * still writing the previous strip). */
static int
write_strip (fit_t *F, int y0, int rows, fct_err_t *err)
{
  return writer_post (F, W_STRIP, y0, rows, err);
}

static int
run_strips (fit_t *F, fct_err_t *err)
{
  fct_strip_sink_t *sinks = (fct_strip_sink_t *) F->o->sinks;
  double tb = now ();
  for (size_t i = 0; i < F->o->nsinks; i++)
    if (sinks[i].begin && sinks[i].begin (sinks[i].ctx, F->W, F->H, F->K, F->far, err) != 0)
      return -1;
  F->t_sink_begin = now () - tb;
  F->sinks_begun = true;
  for (int y0 = 0; y0 < F->H; y0 += F->R)
    {
      int rows = F->H - y0 < F->R ? F->H - y0 : F->R;
      strip_ctx_t c = { .F = F, .y0 = y0, .rows = rows };
      double t0 = now ();
      if (F->dirs && fct_pool_for (F->pool, (size_t) rows, 1, dirs_task, &c, err) != 0)
        return -1;
      fct_stack_dest_t d = { .flat = F->flat, .gain = F->flat ? F->gain : NULL,
                             .far_lz = F->far_lz, .flat_of = F->img_of };
      if (F->compact)
        {
          d.codes = F->codes;
          d.line = F->line;
          d.compact = &F->cx;
        }
      else
        {
          d.rgb = F->rgb;
          d.lum = F->lum;
          d.unsat = F->used;
          d.dirs = F->flat ? F->dirs : NULL;
        }
      if (fct_stack_read (F->stack, F->pool, y0, rows, &d, err) != 0)
        return -1;
      double t1 = now ();
      fct_strip_t st = { .width = F->W, .height = F->H, .y0 = y0, .rows = rows, .lights = F->K,
                         .rgb = F->rgb, .far_dirs = F->far, .dirs = F->dirs, .used = F->used,
                         .codes = F->compact ? &F->cx : NULL };
      /* the sinks that take the kernel's blocks of this strip (their work
       * then runs inside the fit's tasks, and counts in its time) */
      F->nblk = 0;
      for (size_t i = 0; i < F->o->nsinks; i++)
        if (sinks[i].blocks_begin && sinks[i].block)
          {
            int take = sinks[i].blocks_begin (sinks[i].ctx, &st, fct_pool_threads (F->pool),
                                              F->lanes, err);
            if (take < 0)
              return -1;
            if (take)
              F->blk_sink[F->nblk++] = i;
          }
      int frc = fct_pool_for (F->pool, (size_t) rows, 1, fit_task, &c, err);
      F->nblk = 0;
      if (frc != 0)
        return -1;
      memcpy (F->normal_map + (size_t) y0 * F->W * 3, F->s_norm,
              (size_t) rows * F->W * 3 * sizeof (float));
      double t2 = now ();
      for (size_t i = 0; i < F->o->nsinks; i++)
        if (sinks[i].strip && sinks[i].strip (sinks[i].ctx, &st, F->pool, err) != 0)
          return -1;
      double t3 = now ();
      if (!F->o->no_maps && write_strip (F, y0, rows, err) != 0)
        return -1;
      double t4 = now ();
      F->t_read += t1 - t0;
      F->t_fit += t2 - t1;
      F->t_sink += t3 - t2;
      F->t_write += t4 - t3;
    }
  return 0;
}

/* Task 0 writes normal.exr, task 1 normal.png (0.5 + 0.5 n), in parallel.
 * Only task 1 uses F->enc. */
static int
normal_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  fit_t *F = vctx;
  for (size_t j = begin; j < end; j++)
    for (int y0 = 0; y0 < F->H; y0 += F->R)
      {
        int rows = F->H - y0 < F->R ? F->H - y0 : F->R;
        const float *src = F->normal_map + (size_t) y0 * F->W * 3;
        size_t n = (size_t) rows * F->W * 3;
        if (j == 1)
          {
            for (size_t i = 0; i < n; i++)
              F->enc[i] = 0.5f + 0.5f * src[i];
            src = F->enc;
          }
        if (fct_image_writer_write_rows (F->wr[j ? O_NORM_PNG : O_NORM_EXR], y0, y0 + rows, src,
                                         err) != 0)
          return -1;
      }
  /* Each task closes (and syncs) its own file: the two syncs overlap. */
  for (size_t j = begin; j < end; j++)
    if (fct_image_writer_close (&F->wr[j ? O_NORM_PNG : O_NORM_EXR], err) != 0)
      return -1;
  return 0;
}

/* The writer thread closes (and syncs) the streamed maps while the pool
 * runs the flatten pass; then both normal maps are written in parallel and
 * closed here, and the writer thread is stopped. */
static int
write_normals (fit_t *F, fct_err_t *err)
{
  double t0 = now ();
  if (writer_post (F, W_CLOSE, 0, 0, err) != 0)
    return -1;
  F->t_write += now () - t0;
  t0 = now ();
  if (fct_flatten_normals (F->normal_map, F->W, F->H, F->flatten, F->pool, err) != 0)
    return -1;
  F->t_flatten = now () - t0;
  t0 = now ();
  if (open_map (F, O_NORM_EXR, err) != 0 || open_map (F, O_NORM_PNG, err) != 0)
    return -1;
  if (fct_pool_for (F->pool, 2, 1, normal_task, F, err) != 0)
    return -1;
  double t1 = now ();
  if (writer_wait (F, err) != 0)
    return -1;
  writer_stop (F);
  double t2 = now ();
  F->t_write_normals = t1 - t0;
  F->t_write_last = t2 - t1;
  F->t_write += t2 - t0;
  return 0;
}

/* The sinks' end callbacks, in order, timed into F->t_sink_end; the first
 * failure stops them (rc, err). */
typedef struct
{
  fit_t *F;
  int rc;
  fct_err_t err;
} sink_end_t;

static void *
sink_end_main (void *arg)
{
  sink_end_t *se = arg;
  fit_t *F = se->F;
  fct_strip_sink_t *sinks = (fct_strip_sink_t *) F->o->sinks;
  double te = now ();
  for (size_t i = 0; i < F->o->nsinks && se->rc == 0; i++)
    if (sinks[i].end && sinks[i].end (sinks[i].ctx, F->out, &se->err) != 0)
      se->rc = -1;
  F->t_sink_end = now () - te;
  return NULL;
}

/* ---------- report ---------- */

static void
jw_kv_num (fct_jw_t *w, const char *k, double v)
{
  fct_jw_key (w, k);
  fct_jw_number (w, v);
}

static void
jw_kv_int (fct_jw_t *w, const char *k, long long v)
{
  fct_jw_key (w, k);
  fct_jw_int (w, v);
}

static void
jw_kv_str (fct_jw_t *w, const char *k, const char *v)
{
  fct_jw_key (w, k);
  if (v)
    fct_jw_string (w, v);
  else
    fct_jw_null (w);
}

static int
write_report (fit_t *F, const fct_ps_stats_t *st, fct_err_t *err)
{
  fct_jw_t w;
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  jw_kv_str (&w, "kind", "facture.fit_tile");
  jw_kv_int (&w, "version", 1);
  jw_kv_str (&w, "tile_dir", F->tile);
  jw_kv_int (&w, "width", F->W);
  jw_kv_int (&w, "height", F->H);
  fct_jw_key (&w, "options");
  fct_jw_object_begin (&w);
  jw_kv_str (&w, "method", F->pp.method == FCT_FIT_ROBUST ? "robust" : "lsq");
  jw_kv_int (&w, "irls_iters", F->pp.irls_iters);
  jw_kv_num (&w, "tukey_c", F->pp.tukey_c);
  jw_kv_num (&w, "cos_min", F->pp.cos_min);
  jw_kv_num (&w, "trim_low", F->pp.trim_low);
  jw_kv_num (&w, "trim_high", F->pp.trim_high);
  jw_kv_num (&w, "spec_black", F->pp.spec_black);
  jw_kv_int (&w, "flatten", F->flatten);
  jw_kv_num (&w, "flatten_sigma_px", fct_flatten_sigma_px (F->flatten));
  fct_jw_key (&w, "per_pixel");
  fct_jw_bool (&w, F->o->per_pixel);
  jw_kv_str (&w, "input", F->o->input == FCT_INPUT_SRGB ? "srgb"
                          : F->o->input == FCT_INPUT_LINEAR ? "linear" : "auto");
  jw_kv_int (&w, "threads", F->threads);
  jw_kv_int (&w, "strip_rows", F->R);
  jw_kv_str (&w, "strip_form", F->compact ? "codes8" : "float");
  fct_jw_object_end (&w);
  fct_jw_key (&w, "inputs");
  fct_jw_object_begin (&w);
  jw_kv_str (&w, "lp", F->lp_path);
  fct_jw_key (&w, "lp_names_matched");
  fct_jw_bool (&w, F->names_matched);
  jw_kv_str (&w, "flat_dir", F->flat ? (F->flat_dir[0] ? F->flat_dir : "(given by the caller)") : NULL);
  jw_kv_str (&w, "flat_cache", F->flat_own && F->cache_path[0] ? F->cache_path : NULL);
  fct_jw_key (&w, "flat_from_cache");
  fct_jw_bool (&w, F->flat_cached);
  fct_jw_key (&w, "albedo_calibrated");
  fct_jw_bool (&w, F->flat != NULL);
  if (F->flat)
    {
      jw_kv_num (&w, "white_reflectance", F->white);
      jw_kv_str (&w, "white_reflectance_from", F->white_from);
    }
  if (F->dome)
    {
      jw_kv_str (&w, "dome", F->dome_path);
      jw_kv_num (&w, "dpi", F->dpi);
    }
  fct_jw_key (&w, "images");
  fct_jw_array_begin (&w);
  for (size_t i = 0; i < F->nnames; i++)
    fct_jw_string (&w, F->names[i]);
  fct_jw_array_end (&w);
  fct_jw_object_end (&w);

  fct_jw_key (&w, "lights");
  fct_jw_object_begin (&w);
  jw_kv_int (&w, "count", (long long) F->nnames);
  jw_kv_int (&w, "used", (long long) F->K);
  fct_jw_key (&w, "per_light");
  fct_jw_array_begin (&w);
  uint64_t npx = (uint64_t) F->W * F->H;
  for (size_t j = 0; j < F->K; j++)
    {
      uint64_t kept = 0;
      for (int t = 0; t < F->threads; t++)
        kept += F->kept[(size_t) t * F->K + j];
      fct_jw_object_begin (&w);
      jw_kv_str (&w, "image", F->use_names[j]);
      fct_jw_key (&w, "dir");
      fct_jw_array_begin (&w);
      fct_jw_number (&w, F->far[j].x);
      fct_jw_number (&w, F->far[j].y);
      fct_jw_number (&w, F->far[j].z);
      fct_jw_array_end (&w);
      jw_kv_str (&w, "encoding", fct_stack_encoding (F->stack, j));
      jw_kv_num (&w, "kept_fraction", npx ? (double) kept / npx : 0);
      fct_jw_object_end (&w);
    }
  fct_jw_array_end (&w);
  fct_jw_object_end (&w);

  fct_jw_key (&w, "samples");
  fct_jw_object_begin (&w);
  jw_kv_int (&w, "pixels", (long long) st->pixels);
  jw_kv_int (&w, "total", (long long) st->samples);
  jw_kv_int (&w, "shadow", (long long) st->shadow);
  jw_kv_int (&w, "highlight", (long long) st->highlight);
  jw_kv_int (&w, "saturated", (long long) st->saturated);
  jw_kv_num (&w, "shadow_fraction", st->samples ? (double) st->shadow / st->samples : 0);
  jw_kv_num (&w, "highlight_fraction", st->samples ? (double) st->highlight / st->samples : 0);
  jw_kv_int (&w, "pixels_failed", (long long) st->failed);
  fct_jw_object_end (&w);

  fct_jw_key (&w, "residual");
  fct_jw_object_begin (&w);
  jw_kv_str (&w, "unit", "linear luminance (reflectance when calibrated), RMS over kept samples per pixel");
  uint64_t ok = st->pixels - st->failed;
  jw_kv_num (&w, "mean", ok ? st->sum_rms / ok : 0);
  jw_kv_num (&w, "p50", fct_ps_stats_quantile (st, 0.5));
  jw_kv_num (&w, "p95", fct_ps_stats_quantile (st, 0.95));
  jw_kv_num (&w, "p99", fct_ps_stats_quantile (st, 0.99));
  fct_jw_object_end (&w);

  fct_jw_key (&w, "time_s");
  fct_jw_object_begin (&w);
  jw_kv_num (&w, "flat_model", F->t_flat);
  jw_kv_num (&w, "read_decode", F->t_read);
  jw_kv_num (&w, "fit", F->t_fit);
  jw_kv_num (&w, "sinks", F->t_sink);
  jw_kv_num (&w, "sinks_begin", F->t_sink_begin);
  jw_kv_num (&w, "sinks_end", F->t_sink_end);
  jw_kv_num (&w, "flatten", F->t_flatten);
  jw_kv_num (&w, "write", F->t_write);
  jw_kv_num (&w, "write_background", F->t_write_bg);
  jw_kv_num (&w, "write_background_cpu", F->t_write_bg_cpu);
  jw_kv_num (&w, "write_normals", F->t_write_normals);
  jw_kv_num (&w, "write_last_closes", F->t_write_last);
  jw_kv_num (&w, "total", F->t_total);
  fct_jw_object_end (&w);

  fct_jw_key (&w, "memory");
  fct_jw_object_begin (&w);
  jw_kv_int (&w, "strip_bytes", (long long) F->strip_bytes);
  jw_kv_int (&w, "normal_map_bytes", (long long) ((size_t) F->W * F->H * 12));
  jw_kv_int (&w, "peak_rss_bytes", (long long) fct_peak_rss_bytes ());
  fct_jw_object_end (&w);

  fct_jw_key (&w, "outputs");
  fct_jw_array_begin (&w);
  for (int i = 0; i < (F->o->no_maps ? 0 : O_COUNT); i++)
    fct_jw_string (&w, OUT_NAMES[i]);
  fct_jw_array_end (&w);
  /* the sinks' own members (RTI: files, stage times, CPU seconds) */
  const fct_strip_sink_t *sinks = F->o->sinks;
  for (size_t i = 0; i < F->o->nsinks; i++)
    if (sinks[i].report)
      sinks[i].report (sinks[i].ctx, &w);
  fct_jw_object_end (&w);

  char path[FCT_PATH_MAX];
  int rc = fct_path_join (path, sizeof path, F->out, "report.json", err);
  if (rc == 0)
    rc = fct_jw_write_file (&w, path, err);
  fct_jw_free (&w);
  return rc;
}

/* ---------- driver ---------- */

static int
fit_run (fit_t *F, fct_err_t *err)
{
  double t0 = now ();
  const fct_fit_opts_t *o = F->o;
  if (o->method != FCT_FIT_ROBUST && o->method != FCT_FIT_LSQ)
    return fct_err_set (err, FCT_EINVAL, "fit: unknown method");
  F->flatten = o->flatten < 0 ? FCT_FLATTEN_DEFAULT : o->flatten;
  if (F->flatten > FCT_FLATTEN_MAX)
    return fct_err_set (err, FCT_EINVAL, "--flatten %d: strength must be 0 (off) to %d",
                        F->flatten, FCT_FLATTEN_MAX);
  if (!fct_is_dir (F->tile))
    return fct_err_set (err, FCT_ENOENT, "%s: tile folder not found", F->tile);
  if (parent (F->capture, F->tile, 2, err) != 0 || find_lp (F, err) != 0)
    return -1;
  if (fct_list_files (F->tile, IMAGE_EXTS, &F->names, &F->nnames, err) != 0)
    return -1;
  if (F->nnames == 0)
    return fct_err_set (err, FCT_ENOENT, "%s: no photographs (.jpg .png .tif .exr or camera RAW)",
                        F->tile);
  if (match_lights (F, err) != 0)
    return -1;
  /* Output folder; an old report.json goes first so a failed run cannot
   * leave a complete-looking folder behind. */
  if (fct_mkdir_p (F->out, err) != 0)
    return -1;
  char rp[FCT_PATH_MAX];
  if (fct_path_join (rp, sizeof rp, F->out, "report.json", err) != 0)
    return -1;
  if (unlink (rp) != 0 && errno != ENOENT)
    return fct_err_errno (err, errno, "%s: cannot remove the old report", rp);

  char **use = F->use_names;
  if (fct_stack_open (F->tile, use, F->K, o->input, &F->stack, err) != 0)
    return -1;
  F->W = fct_stack_width (F->stack);
  F->H = fct_stack_height (F->stack);
  if (fct_pool_new (o->threads, &F->pool, err) != 0)
    return -1;
  F->threads = fct_pool_threads (F->pool);
  if (setup_flat (F, err) != 0 || setup_dome (F, err) != 0)
    return -1;
  fct_ps_params_default (&F->pp);
  F->pp.method = o->method;
  if (o->spec_black > 0)
    F->pp.spec_black = o->spec_black;
  if (fct_ps_new (F->K, F->far, &F->pp, &F->ps, err) != 0)
    {
      fct_err_prefix (err, "%s", F->lp_path);
      if (err)
        err->code = FCT_EFORMAT; /* the LP file's content, not a usage error */
      return -1;
    }
  F->lanes = fct_ps_lanes (F->ps);
  if (setup_buffers (F, err) != 0 || (!o->no_maps && open_writers (F, err) != 0))
    return -1;
  fct_log (F->log, FCT_LOG_INFO, "fit %s: %dx%d, %zu lights, %s, strips of %d rows, %d threads%s",
           F->tile, F->W, F->H, F->K, o->method == FCT_FIT_ROBUST ? "robust" : "lsq", F->R,
           F->threads, F->flat ? ", flat-fielded" : "");
  if (run_strips (F, err) != 0)
    return -1;
  /* The sinks' end (RTI: read back, quantise and write the files, with a
   * pool of its own) runs in a thread of its own while the normal maps are
   * flattened and written: neither needs the other, and each waits on its
   * own writes part of the time. */
  sink_end_t se = { .F = F };
  fct_err_clear (&se.err);
  pthread_t set;
  bool se_thread = o->nsinks > 0 && pthread_create (&set, NULL, sink_end_main, &se) == 0;
  int wrc = !o->no_maps ? write_normals (F, err) : 0;
  if (se_thread)
    pthread_join (set, NULL);
  else if (wrc == 0)
    sink_end_main (&se);
  if (wrc != 0)
    return -1;
  if (se.rc != 0)
    {
      if (err)
        *err = se.err;
      return -1;
    }
  for (int i = 0; i < (o->no_maps ? 0 : O_COUNT); i++)
    {
      char dst[FCT_PATH_MAX];
      if (fct_path_join (dst, sizeof dst, F->out, OUT_NAMES[i], err) != 0)
        return -1;
      if (rename (F->tmp[i], dst) != 0)
        return fct_err_errno (err, errno, "%s: cannot rename into place", dst);
      F->tmp_made[i] = false;
    }
  fct_ps_stats_t *all = calloc (1, sizeof *all);
  if (!all)
    return fct_err_set (err, FCT_ENOMEM, "out of memory");
  for (int t = 0; t < F->threads; t++)
    fct_ps_stats_add (all, &F->stats[t]);
  F->t_total = now () - t0;
  int rc = write_report (F, all, err);
  if (rc == 0)
    fct_log (F->log, FCT_LOG_INFO, "fit %s: done in %.2f s (read %.2f, fit %.2f, write %.2f); "
             "shadow %.1f %%, highlight %.1f %% of samples -> %s", F->tile, F->t_total, F->t_read,
             F->t_fit, F->t_write, all->samples ? 100.0 * all->shadow / all->samples : 0,
             all->samples ? 100.0 * all->highlight / all->samples : 0, F->out);
  free (all);
  return rc;
}

static void
fit_free (fit_t *F)
{
  writer_stop (F); /* before the writers it uses are destroyed */
  for (int i = 0; i < O_COUNT; i++)
    {
      fct_image_writer_destroy (&F->wr[i]);
      if (F->tmp_made[i])
        unlink (F->tmp[i]);
    }
  fct_strv_free (&F->names, F->nnames);
  fct_strv_free (&F->flat_names, F->nflat);
  fct_lp_free (&F->lp);
  free (F->img_of);
  free (F->lp_line);
  free (F->far);
  free (F->far_lz);
  free (F->use_names);
  fct_stack_destroy (&F->stack);
  fct_flat_destroy (&F->flat_own);
  free (F->gain);
  free (F->dome);
  fct_ps_destroy (&F->ps);
  free (F->rgb);
  free (F->lum);
  free (F->dirs);
  free (F->used);
  free (F->codes);
  free (F->line);
  free (F->s_norm);
  free (F->s_alb);
  free (F->s_med);
  free (F->s_sres);
  free (F->s_smax);
  free (F->s_res);
  free (F->enc);
  free (F->normal_map);
  if (F->scratch)
    for (int t = 0; t < F->threads; t++)
      free (F->scratch[t]);
  free (F->scratch);
  free (F->stats);
  free (F->kept);
  fct_pool_destroy (&F->pool);
}

int
fct_fit_tile (const char *tile_dir, const char *out_dir, const fct_fit_opts_t *opts,
              fct_err_t *err)
{
  fit_t *F = calloc (1, sizeof *F);
  if (!F)
    return fct_err_set (err, FCT_ENOMEM, "fit: out of memory");
  F->o = opts;
  F->log = opts->log;
  int rc = -1;
  if (snprintf (F->tile, sizeof F->tile, "%s", tile_dir) >= (int) sizeof F->tile
      || snprintf (F->out, sizeof F->out, "%s", out_dir) >= (int) sizeof F->out)
    fct_err_set (err, FCT_ERANGE, "fit: path too long");
  else if (opts->nsinks > FCT_FIT_MAX_SINKS)
    fct_err_set (err, FCT_EINVAL, "fit: %zu sinks (at most %d)", opts->nsinks, FCT_FIT_MAX_SINKS);
  else
    rc = fit_run (F, err);
  fit_free (F);
  free (F);
  return rc;
}
