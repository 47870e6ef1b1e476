/* stack.h: the photographs of a tile (or a flat-field set) read as one
 * stack, strip by strip, into planar linear float.
 *
 * One fct_image_reader_t per photograph stays open; a strip of rows
 * [y0, y0 + rows) is read from every image in parallel over the images on
 * the pool (each image by one thread, so the decoders stream in increasing
 * y), then converted in the same thread while the rows are in cache:
 *   - to linear light: sRGB (IEC 61966-2-1) for 8-bit files, linear for
 *     camera RAW, and for 16-bit and float files what `input` says
 *     (FCT_INPUT_AUTO: linear, which is what `facture synth` writes and
 *     what a raw converter exports; FCT_INPUT_SRGB overrides it for every
 *     non-RAW file, FCT_INPUT_LINEAR too);
 *   - saturation: a sample whose stored integer value is >= 0.998 of full
 *     scale in any channel (255 in 8-bit, >= 65405 in 16-bit) is flagged
 *     unsaturated = 0 (float files are never flagged);
 *   - optionally multiplied per light, channel and pixel by
 *     gain[k*3+c] / F_kc(x, y) (the flat-field model) and, for per-pixel
 *     directions, by lz_k(x, y) / far_lz[k] (see flatfield.h);
 *   - luminance Y = 0.2126 R + 0.7152 G + 0.0722 B (Rec. 709 primaries).
 * Output layout (the fct_strip_t layout of fit.h), rows = strip rows:
 *   rgb[((k * 3 + c) * rows + r) * width + x], lum[(k * rows + r) * width + x],
 *   unsat[(k * rows + r) * width + x].
 * Memory: per pool thread one interleaved strip of one image
 * (rows x width x 3 floats), plus what the caller gives as output.
 *
 * The compact form (dest->codes; fit.h, fct_strip_codes_t): when every
 * image is 8-bit with one encoding and the directions are far lights
 * (fct_stack_compact), the read leaves each image's decoded codes where the
 * decoder wrote them, straight into the caller's strip (3 bytes per
 * sample), and adds only the flat-field model's lines at its cell
 * resolution (rows x lights x 3 lines of cells + 17 floats); the
 * conversion to linear, the multiplier, Y and the saturation flag move into
 * the consumers' block copies (normals_kernel.h pack, the RTI fit's tiles,
 * fct_strip_rgb), which compute the planar form's floats bit for bit.  Why:
 * the planar form is 17 bytes per sample (RGB, Y, flag) — 480 MB per strip
 * of 64 x 4896 pixels x 90 lights, 24.5 GB per full tile written to memory
 * and read back by the kernel and the RTI sink, while the compact one is
 * 85 MB of codes (+ 12 MB of lines) per strip; the read pass becomes the
 * bare decode.
 */
#ifndef FACTURE_STACK_H
#define FACTURE_STACK_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/fit.h"
#include "facture/flatfield.h"
#include "facture/pool.h"

#ifdef __cplusplus
extern "C" {
#endif

#define FCT_STACK_MAX_IMAGES 1000
#define FCT_STACK_SAT_LEVEL 0.998f

typedef struct fct_stack fct_stack_t;

/* Opens dir/names[k] for k < n (copies its input).  Fails naming the file
 * when one is missing or unreadable, or when its size differs from the
 * first image's.  Caller owns *stack; free with fct_stack_destroy. */
int fct_stack_open (const char *dir, char *const *names, size_t n, fct_input_color_t input,
                    fct_stack_t **stack, fct_err_t *err);

void fct_stack_destroy (fct_stack_t **stack_p);

int fct_stack_width (const fct_stack_t *s);
int fct_stack_height (const fct_stack_t *s);
size_t fct_stack_count (const fct_stack_t *s);
/* Borrowed, valid until the stack is destroyed. */
const char *fct_stack_path (const fct_stack_t *s, size_t k);
/* "srgb" or "linear": how image k is decoded. */
const char *fct_stack_encoding (const fct_stack_t *s, size_t k);

typedef struct {
  float *rgb;              /* required */
  float *lum;              /* NULL: not computed */
  uint8_t *unsat;          /* NULL: not computed */
  const fct_flat_t *flat;  /* NULL: no flat-field division */
  const size_t *flat_of;   /* NULL: image k uses flat light k; else flat_of[k] */
  const float *gain;       /* NULL: 1; else count x 3 multipliers */
  const float *dirs;       /* NULL; else strip directions (fit.h layout): lz / far_lz */
  const float *far_lz;     /* with dirs: count values */
  /* The compact form instead of rgb, lum and unsat (those are then not
   * written, and dirs must be NULL): fct_stack_compact must have said yes
   * for this flat.  codes: count x rows x width x 3 bytes; line:
   * fct_stack_line_floats floats; *compact is filled to describe the
   * strip (pointers into codes, line, gain and the stack, valid until the
   * next read or the stack's destruction). */
  uint8_t *codes;
  float *line;
  fct_strip_codes_t *compact;
} fct_stack_dest_t;

/* Whether fct_stack_read can give the compact form with this flat-field
 * model (NULL: none) and far lights: every image 8-bit, all with the same
 * encoding, and the model's cells the layout the form assumes (they cover
 * the width in order). */
bool fct_stack_compact (const fct_stack_t *s, const fct_flat_t *flat);

/* Floats of dest->line for strips of `rows` rows with this model: count x 3
 * x rows x (cells + 17), 0 when the product overflows. */
size_t fct_stack_line_floats (const fct_stack_t *s, const fct_flat_t *flat, int rows);

/* Reads rows [y0, y0 + rows) of every image into *dest.  Returns 0, or -1
 * with the failing file's message. */
int fct_stack_read (fct_stack_t *s, fct_pool_t *pool, int y0, int rows,
                    const fct_stack_dest_t *dest, fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
