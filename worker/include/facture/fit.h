/* fit.h: the tile fit — one RTI tile (N photographs under known lights) to
 * measured surface maps.  `facture fit`, the worker daemon and `facture run`
 * all call fct_fit_tile; nothing else drives the science.
 *
 * The stack is streamed in strips of rows on all cores (never held whole);
 * each strip is flat-fielded and linearised, then handed to the normal /
 * albedo / specular fit and to every registered strip sink (the RTI
 * fitters of facture/rti*.h use this hook), so one decode of the
 * photographs serves every product.
 */
#ifndef FACTURE_FIT_H
#define FACTURE_FIT_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/json.h"
#include "facture/log.h"
#include "facture/pool.h"
#include "facture/vec.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef enum { FCT_INPUT_AUTO, FCT_INPUT_SRGB, FCT_INPUT_LINEAR } fct_input_color_t;
typedef enum { FCT_FIT_ROBUST, FCT_FIT_LSQ } fct_fit_method_t;

/* The compact form of a strip of 8-bit photographs (JPEG, PNG8): the
 * decoder's codes as they came out of it, and what turns a code into the
 * linear, flat-fielded float of the planar form, so that a consumer
 * converts the pixels it is about to use, in a block that stays in its
 * cache, instead of reading 12-17 bytes per sample back from memory (3 bytes
 * per sample here; see stack.h for the figures).  For light k, channel c,
 * strip row r, pixel x (i = cell[x], L = line + ((r * lights + k) * 3 + c) *
 * line_stride: a row's lines together):
 *   code   codes[((k * rows + r) * width + x) * 3 + c]   (RGB interleaved,
 *          each image's rows contiguous: what the decoder writes)
 *   value  lut[code] * ((L[i] + (L[i + 1] - L[i]) * t[x]) * gain[k * 3 + c])
 *          in that order of float operations (the flat-field multiplier of
 *          flatfield.h, fct_flat_gain_row's rounding), which is the planar
 *          form's rgb value bit for bit;
 *   Y      0.2126 R + 0.7152 G + 0.0722 B of the three values, summed left
 *          to right (the planar form's luminance);
 *   saturated: a code of 255 in any channel (what FCT_STACK_SAT_LEVEL
 *          gives for 8-bit).
 * Without a flat-field model: one cell, L = {1, 1}, t = 0, gain 1.  L holds
 * 16 zero floats after L[cells], so a 16-lane load from any cell is
 * readable.  vec16: every 16 pixels from a multiple of 16 lie in at most 16
 * consecutive cells (a 16-lane vector reaches its cells with one permute).
 * Borrowed, as the strip. */
typedef struct {
  const uint8_t *codes;
  const float *lut;    /* 256 */
  const float *gain;   /* lights x 3 */
  const float *line;   /* rows x lights x 3 lines of line_stride floats */
  size_t line_stride;  /* >= cells + 1 + 16 */
  int cells;
  const int32_t *cell; /* width */
  const float *t;      /* width */
  bool vec16;
  const void *priv;    /* the reader's tables for its vector conversion (stack.c), or NULL */
} fct_strip_codes_t;

/* One strip of the linear, flat-fielded stack, as handed to sinks.
 * Planar layout, rows of `width` floats:
 *   rgb[((k * 3 + c) * rows + r) * width + x]     light k, channel c
 * or, for 8-bit photographs under far lights (the JPEG case), rgb is NULL
 * and `codes` gives the compact form above; fct_strip_rgb gives either as
 * floats.
 * dirs (NULL when the fit uses far lights; then use far_dirs[k]):
 *   dirs[((k * 3 + a) * rows + r) * width + x]    axis a of the unit direction
 * used (NULL: every sample usable): 1 where sample (k, r, x) was kept by the
 * shadow/highlight exclusion of the normal fit:
 *   used[(k * rows + r) * width + x]
 * Borrowed; valid during the sink call only. */
typedef struct {
  int width, height; /* the tile */
  int y0, rows;      /* this strip: rows [y0, y0 + rows) */
  size_t lights;
  const float *rgb;
  const fct_vec3_t *far_dirs;
  const float *dirs;
  const uint8_t *used;
  const fct_strip_codes_t *codes; /* NULL: rgb holds the floats */
} fct_strip_t;

/* The planar floats of light k, strip row r, pixels [x0, x0 + n) into R, G
 * and B (n floats each), from either form of the strip (the compact one
 * converted as its comment says, with AVX-512 where the CPU has it; the
 * same floats either way).  The caller keeps x0 + n <= width.  Thread-safe
 * (worker/src/stack.c). */
void fct_strip_rgb (const fct_strip_t *s, size_t k, int r, size_t x0, size_t n, float *R,
                    float *G, float *B);

/* A consumer of strips.  begin is called once before the first strip, strip
 * once per strip in increasing y (it may use the pool), end once after the
 * last (out_dir is where products go).  Any callback may fail with -1.
 * report (may be NULL) appends the sink's own members to the top-level
 * object of the fit's report.json, after end. */
typedef struct {
  void *ctx;
  int (*begin) (void *ctx, int width, int height, size_t lights,
                const fct_vec3_t *far_dirs, fct_err_t *err);
  int (*strip) (void *ctx, const fct_strip_t *strip, fct_pool_t *pool, fct_err_t *err);
  int (*end) (void *ctx, const char *out_dir, fct_err_t *err);
  void (*report) (void *ctx, fct_jw_t *w);
  /* Optional (NULL: the sink reads its samples in strip() only): the
   * normal fit's packed blocks (normals.h, fct_ps_row_t.block), for a sink
   * that would otherwise convert and read the same samples again.  Before
   * each strip's normal fit, blocks_begin says whether the sink takes that
   * strip's blocks (1), not (0), or fails (-1).  Its strip describes the
   * strip about to be fitted (geometry, lights, far_dirs, dirs, codes; the
   * samples are not read yet); threads is the pool's, lanes the kernel's
   * block width.  Then block is called from the pool's threads (thread <
   * threads) for every block of every strip row r (0 <= r < rows), the
   * blocks of a row in increasing x0 from one thread, with rgb[(c * lights
   * + k) * lanes + i] the planar floats of pixel x0 + i (i < nb); strip()
   * follows as usual.  block cannot fail: a sink keeps its error for
   * strip() to return. */
  int (*blocks_begin) (void *ctx, const fct_strip_t *strip, int threads, size_t lanes,
                       fct_err_t *err);
  void (*block) (void *ctx, int thread, int r, size_t x0, size_t nb, size_t lanes,
                 const float *rgb);
} fct_strip_sink_t;

#define FCT_FIT_MAX_SINKS 8

struct fct_flat; /* facture/flatfield.h */

typedef struct {
  const char *lp_path;    /* NULL: TILE_DIR/../../dome.lp, then TILE_DIR/../dome.lp */
  const char *flat_dir;   /* NULL: TILE_DIR/../../flat when present */
  bool no_flat;           /* skip flat-field correction */
  const struct fct_flat *flat_model; /* borrowed; a model the caller built once for
                                        the capture (then flat_dir is not read) */
  const char *flat_cache; /* NULL: FLAT_DIR/../.facture-cache/flat-WxH.bin; "" : none */
  double white;           /* white-target reflectance; 0: truth/synth.json, else 0.99 */
  double spec_black;      /* black point of the published specular (sRGB); 0: 0.8 */
  bool per_pixel;         /* per-pixel light directions from dome.json */
  const char *dome_path;  /* NULL: beside the LP file */
  double dpi;             /* 0: from painting.json above the tile */
  fct_input_color_t input;
  fct_fit_method_t method;
  int flatten;            /* low-frequency removal strength N (docs/fit.md); 0 = off;
                             -1 = the default (FCT_FLATTEN_DEFAULT, 30) */
  int threads;            /* 0: all cores */
  int strip_rows;         /* 0: automatic */
  size_t mem_limit;       /* bytes for strip buffers; 0: 1 GiB (strips are also
                             capped at 64 rows: taller ones are not faster) */
  fct_strip_sink_t sinks[FCT_FIT_MAX_SINKS];
  size_t nsinks;
  bool no_maps;           /* write none of the maps (normal, albedo, specular, residual):
                             only report.json and the sinks' products (facture rti); the
                             fit itself still runs (its exclusions feed the sinks) */
  bool scratch_outputs;   /* the maps are a working copy that the caller makes durable
                             elsewhere (the worker daemon uploads them to the coordinator's
                             blob store, which fsyncs, then deletes them): written without
                             fsync (fct_image_writer_set_scratch) */
  const fct_log_t *log;
} fct_fit_opts_t;

/* Fills opts with the defaults (robust, flatten -1 = default, auto colour,
 * everything else 0/NULL). */
void fct_fit_opts_default (fct_fit_opts_t *opts);

/* "auto", "srgb" or "linear" (the --input option and the job params'
 * "input") into *out; -1 for any other name (*out unchanged). */
int fct_input_color_parse (const char *name, fct_input_color_t *out);

/* Fits the tile in tile_dir and writes the products and report.json into
 * out_dir (created if needed).  An old out_dir/report.json is removed
 * first; products are written under temporary names (".tmp-<name>") and
 * renamed at the end, report.json last, so a failed fit never leaves a
 * partial output that looks complete (the temporaries are removed).
 * Returns 0, or -1 with *err naming the file and the problem.
 * Thread rules: runs its own pool of opts->threads threads; concurrent
 * calls on distinct out_dirs are independent. */
int fct_fit_tile (const char *tile_dir, const char *out_dir,
                  const fct_fit_opts_t *opts, fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
