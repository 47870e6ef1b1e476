/* flatfield.h: the flat-field model of a capture — per light and channel,
 * the photograph of the white target, heavily smoothed.
 *
 * Why: under a near LED the irradiance falls off across the tile (1/r^2 and
 * the LED's beam), and the lens vignettes; a far-light fit would read that
 * as tilt.  Dividing each photograph by its light's white image removes both
 * (DESIGN.md 6; the published workflow did it in Nip2 with a median-filtered
 * white).  The white target is flat and diffuse, so its image under light k
 * is W_k(p) = R E_k(p) l_kz(p) (R its reflectance, E the irradiance, l_z the
 * cosine on the flat target).  The corrected sample
 *   I'_k(p) = I_k(p) * R * l_kz / W_k(p)
 * is rho(p) * n(p).l_k in reflectance units: the flat divided out, and the
 * albedo calibrated against the white target.  fit.c passes the gain
 * R * l_kz / mean(W_k) and this model evaluates mean(W_k) / W_k(p), i.e. the
 * flat "normalised to its mean".
 *
 * Smoothing: the flat is block-averaged while it is read (blocks of
 * f = ceil(max(w, h) / 160) pixels, so a full 4896 x 3263 tile gives a
 * 158 x 106 grid), then each grid gets a 3x3 median (dust, specks) and a
 * normalised Gaussian of 1 cell; it is evaluated per row by bilinear
 * interpolation between cell centres (constant beyond the outer centres).
 * Memory: lights x 3 x cells floats (90 lights: 18 MB at full size).
 *
 * Reduced reads: only the block means reach the grid, so JPEG flats are
 * decoded at 1/s of each side by libjpeg's DCT scaling
 * (fct_image_read_jpeg_scaled), s the largest of 8, 4, 2 that leaves a cell
 * >= 4 reduced pixels wide (full size, f = 31: s = 4; 1632 x 1088, f = 11:
 * s = 2; f < 8: full resolution).  A reduced pixel is the mean of the
 * gamma-encoded codes of its s x s block, linearised after averaging, and
 * counts in each cell it overlaps with the area of the overlap, so cells
 * and means are those of the full-size average up to that order of
 * operations (docs/fit.md, "Flat-field model", has the measured difference).
 * Flats in other formats (PNG, TIFF, EXR, RAW) are read at full resolution
 * through the stack, as before.
 *
 * Cache: fct_flat_load_or_build keeps the grids in a small binary file
 * keyed by the format version, the reduction, the flat files' names, sizes
 * and mtimes and the tile size, so fitting the many tiles of a capture
 * decodes the 90 flats once.
 */
#ifndef FACTURE_FLATFIELD_H
#define FACTURE_FLATFIELD_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/fit.h"
#include "facture/log.h"
#include "facture/pool.h"

#ifdef __cplusplus
extern "C" {
#endif

#define FCT_FLAT_MAX_CELLS 160

/* The manifest name under which the capture agent ships a capture's model
 * (fct_flat_save) to the workers in place of the flats (docs/protocol.md
 * §7): SCRATCH/in/flat-model.bin. */
#define FCT_FLAT_MODEL_NAME "flat-model.bin"

typedef struct fct_flat fct_flat_t;
typedef struct fct_flat_builder fct_flat_builder_t;

/* A builder accumulates block sums of width x height images of `lights`
 * lights.  Caller owns *b; it is consumed by fct_flat_builder_finish or
 * freed with fct_flat_builder_destroy. */
int fct_flat_builder_new (int width, int height, size_t lights, fct_flat_builder_t **b,
                          fct_err_t *err);
/* Adds rows [y0, y0 + rows) of light k: planar rgb[(c * rows + r) * width + x].
 * Distinct k may be added from distinct threads at once. */
void fct_flat_builder_add (fct_flat_builder_t *b, size_t k, int y0, int rows, const float *rgb,
                           size_t chan_stride);
/* As fct_flat_builder_add for light k's image reduced by 1/scale (scale >= 1):
 * rows [y0, y0 + rows) of the reduced image, ceil(width / scale) pixels
 * wide, planar as above; reduced pixel (i, j) stands for the full-size
 * pixels [i scale, (i + 1) scale) x [j scale, (j + 1) scale) clipped to the
 * image, and adds its value times the area it shares with each cell.
 * scale 1 is fct_flat_builder_add.  Same thread rules. */
void fct_flat_builder_add_reduced (fct_flat_builder_t *b, size_t k, int scale, int y0, int rows,
                                   const float *rgb, size_t chan_stride);
/* Smooths the grids into a model.  Fails (FCT_EFORMAT) when a light's white
 * image has a zero or non-finite mean channel (an unlit or black flat).
 * Takes ownership of *b and sets it to NULL.  Caller owns *flat; free with
 * fct_flat_destroy. */
int fct_flat_builder_finish (fct_flat_builder_t **b, fct_flat_t **flat, fct_err_t *err);
void fct_flat_builder_destroy (fct_flat_builder_t **b_p);

/* Loads the model of the flat set dir/names[0..n) for a width x height tile
 * from cache_path when that file matches (key and sizes), else decodes the
 * flats (in parallel on pool), builds it and writes cache_path (tmp +
 * rename; a cache that cannot be written is logged, not fatal).
 * cache_path NULL: no cache.  *from_cache says which happened.
 * Errors name the flat file (missing, unreadable, other size). */
int fct_flat_load_or_build (const char *dir, char *const *names, size_t n, int width, int height,
                            fct_input_color_t input, const char *cache_path, fct_pool_t *pool,
                            const fct_log_t *log, fct_flat_t **flat, bool *from_cache,
                            fct_err_t *err);

/* The reduction fct_flat_load_or_build uses for JPEG flats of a width x
 * height tile (1, 2, 4 or 8; see above).  Other formats always use 1. */
int fct_flat_jpeg_reduction (int width, int height);

/* Builds the model of dir/names[0..n) without any cache, decoding the flats
 * at 1/reduce: reduce 0 chooses as fct_flat_load_or_build does, 1 forces
 * full resolution, 2, 4 or 8 force that reduction (FCT_EINVAL if a flat is
 * not a JPEG).  *used (may be NULL) gets the reduction used.  Errors as
 * fct_flat_load_or_build.  Caller owns *flat; free with fct_flat_destroy. */
int fct_flat_build (const char *dir, char *const *names, size_t n, int width, int height,
                    fct_input_color_t input, int reduce, fct_pool_t *pool, fct_flat_t **flat,
                    int *used, fct_err_t *err);

/* Writes the model to path (the cache's file format, flatfield.c; tmp +
 * rename).  The capture agent builds a capture's model once and ships this
 * file to the workers instead of the flats (docs/farm.md). */
int fct_flat_save (const fct_flat_t *flat, const char *path, fct_err_t *err);

/* Reads a model written by fct_flat_save (or a cache file) of any tile
 * size.  Every field is checked (sizes, the grid against the tile size,
 * the exact length, finite cells, every light lit); errors name the file.
 * Caller owns *flat; free with fct_flat_destroy. */
int fct_flat_load (const char *path, fct_flat_t **flat, fct_err_t *err);

void fct_flat_destroy (fct_flat_t **flat_p);

size_t fct_flat_lights (const fct_flat_t *f);
int fct_flat_width (const fct_flat_t *f);
int fct_flat_height (const fct_flat_t *f);
/* Mean of the white image of light k, channel c (raw linear units). */
double fct_flat_mean (const fct_flat_t *f, size_t k, int c);
/* The smoothed white image itself at (x, y), for tests. */
double fct_flat_value (const fct_flat_t *f, size_t k, int c, double x, double y);

/* out[x] = mean_kc / F_kc(x, y) for x < width (the inverse of the smoothed
 * flat normalised to its mean).  Thread-safe. */
void fct_flat_inv_row (const fct_flat_t *f, size_t k, int c, int y, float *out);

/* out[x] = (mean_kc / F_kc(x, y)) * gain: the inverse row times a constant,
 * rounded exactly as fct_flat_inv_row followed by out[x] *= gain.  The
 * stack's multiplier row (gain = R l_kz / mean).  Thread-safe. */
void fct_flat_gain_row (const fct_flat_t *f, size_t k, int c, int y, float gain, float *out);

/* The pieces of fct_flat_gain_row, for a caller that fuses the multiplier
 * into its own pass over a row (the stack's 8-bit path): the inverse row
 * is, for cell i < cells and pixels x in [run[i], run[i + 1]),
 *   a + d * t[x]  with  a = line[i], d = line[i + 1] - line[i],
 * and fct_flat_gain_row's value is that times the gain, in that order.
 * fct_flat_line fills line[0 .. cells] (at most FCT_FLAT_MAX_CELLS + 1
 * floats) for light k, channel c, row y.  The map is borrowed, valid
 * until the model is destroyed.  Thread-safe. */
typedef struct {
  int cells;
  const int *run;  /* cells + 1 */
  const float *t;  /* width */
} fct_flat_xmap_t;
void fct_flat_xmap (const fct_flat_t *f, fct_flat_xmap_t *map);
void fct_flat_line (const fct_flat_t *f, size_t k, int c, int y, float *line);

#ifdef __cplusplus
}
#endif
#endif
