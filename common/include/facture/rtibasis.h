/* rtibasis.h: the RTI bases (PTM, HSH), the in-memory RTI, relighting and
 * normals from fitted coefficients.
 *
 * An RTI in memory (fct_rti_t) is what the files hold: 8-bit quantised
 * coefficient planes with one scale and bias per plane, rows TOP first
 * whatever the file's own row order (the PTM reader and writer flip).  The
 * bytes of one pixel are in a canonical order, the same for every format:
 *
 *   FCT_RTI_PTM_LRGB  9 planes: a0..a5 (luminance), then R, G, B (albedo)
 *   FCT_RTI_PTM_RGB  18 planes: R a0..a5, G a0..a5, B a0..a5
 *   FCT_RTI_HSH2/3   3T planes: R t0..T-1, G t0..T-1, B t0..T-1 (T = 4, 9)
 *
 * and every plane p dequantises the same way, in intensity units where 1 is
 * a white that fills the 8-bit range:
 *
 *   value = byte / 255 * scale[p] + bias[p]
 *
 * (the .rti convention, reference/rti-formats.md 2.2).  The formats' own
 * conventions are converted on read and write: PTM a = (byte - B) * S in
 * 0-255 units gives scale = S and bias = -B * S / 255 (2.1); web v = (c/255
 * - wb) * ws gives scale = ws and bias = -wb * ws (2.4).
 *
 * Light weights (reference 2.1 and 4.1), for a unit light (lx, ly, lz) in the
 * surface frame (x right, y toward the image top, z toward the camera):
 *   PTM  (u², v², uv, u, v, 1) with (u, v) = (lx, ly): L = sum a_i w_i
 *        LRGB output = RGB * L; RGB output per channel.
 *   HSH  H_0..H_8 of the table in 4.1 (Cartesian form), theta capped at
 *        pi/2 - 0.04 for rendering as RTIViewer does.  Never order 4: the CHI
 *        fitter and RTIViewer disagree on terms 9 and 15 and RTIViewer's
 *        renderer overruns with 16 terms.
 *
 * The coefficients Facture fits are in linear light (DESIGN.md 3); relit
 * values are linear and are encoded to sRGB only for display files.
 *
 * Normals: PTM by the maximum of the luminance polynomial (Malzbender 2001,
 * eqs. 16-17, with RTIViewer's handling of the non-maximum cases, 4.2); HSH
 * by virtual photometric stereo under three lights at 45 degrees elevation
 * (4.3).
 */
#ifndef FACTURE_RTIBASIS_H
#define FACTURE_RTIBASIS_H

#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/vec.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef enum
{
  FCT_RTI_PTM_LRGB,
  FCT_RTI_PTM_RGB,
  FCT_RTI_HSH2,
  FCT_RTI_HSH3
} fct_rti_basis_t;

#define FCT_RTI_BASES 4

/* What the coefficients' values mean: Facture fits linear light; other
 * fitters (CHI's HSH fitter, HP's PTMfitter, relight) fit the 8-bit sRGB
 * pixel values, so their relit values are display values already.
 * .rti carries it as a comment line "#FACTURE_TRANSFER linear", the web
 * format as "transfer": "linear"; PTM has no room for it (unknown). */
typedef enum
{
  FCT_RTI_TRANSFER_UNKNOWN,
  FCT_RTI_TRANSFER_LINEAR,
  FCT_RTI_TRANSFER_DISPLAY
} fct_rti_transfer_t;

#define FCT_RTI_MAX_TERMS 9
#define FCT_RTI_MAX_PLANES 27

/* Bases stay below this many pixels in memory or in a file: 2^31 pixels
 * (a 46 000 x 46 000 image) keeps every byte offset well inside size_t. */
#define FCT_RTI_MAX_PIXELS ((size_t)1 << 31)

typedef struct
{
  fct_rti_basis_t basis;
  int width, height;
  int nplanes;                     /* bytes per pixel (fct_rti_planes) */
  float scale[FCT_RTI_MAX_PLANES]; /* value = byte / 255 * scale + bias */
  float bias[FCT_RTI_MAX_PLANES];
  uint8_t *data; /* height rows, top first, width * nplanes bytes each */
  fct_rti_transfer_t transfer;
} fct_rti_t;

/* Terms of the light polynomial: 6 for PTM, 4 and 9 for HSH2/HSH3. */
int fct_rti_terms (fct_rti_basis_t basis);
/* Bytes per pixel: 9, 18, 12, 27. */
int fct_rti_planes (fct_rti_basis_t basis);
/* "ptm-lrgb", "ptm-rgb", "hsh2", "hsh3". */
const char *fct_rti_basis_name (fct_rti_basis_t basis);
/* Parses those names; -1 for anything else. */
int fct_rti_basis_parse (const char *name, fct_rti_basis_t *basis);

/* The light weights of the basis for the unit light l, into w[terms].
 * PTM: (u², v², uv, u, v, 1); HSH: H_t of reference 4.1, with lz clamped to
 * [0, 1] (a light below the horizon weighs as one on it). */
void fct_rti_weights (fct_rti_basis_t basis, fct_vec3_t l, double *w);

/* The light RTIViewer renders for a requested direction: l normalised, and
 * for HSH its elevation raised so that theta <= pi/2 - 0.04. */
fct_vec3_t fct_rti_render_light (fct_rti_basis_t basis, fct_vec3_t l);

/* Checks the header fields of rti (basis, sizes, nplanes, finite scale and
 * bias); `what` names the source in the message. */
int fct_rti_check (const fct_rti_t *rti, const char *what, fct_err_t *err);

/* Allocates rti->data for the header already filled in (checked).
 * Caller owns rti->data; free with fct_rti_free. */
int fct_rti_alloc (fct_rti_t *rti, fct_err_t *err);
void fct_rti_free (fct_rti_t *rti);

/* The dequantised coefficients of pixel (x, y), planes in canonical order. */
void fct_rti_pixel (const fct_rti_t *rti, int x, int y, float *coef);

/* Relit linear RGB of one pixel's coefficients under light l (already a
 * render light: unit, capped): RGB clamped to [0, 1] as the viewer does. */
void fct_rti_eval (fct_rti_basis_t basis, const float *coef, fct_vec3_t l, float rgb[3]);

/* Relights the whole RTI under light l (any non-zero vector; normalised and
 * capped by fct_rti_render_light).  *rgb: linear RGB in [0, 1], 3 floats
 * per pixel, rows top first.  Caller owns *rgb; free with free(). */
int fct_rti_relight (const fct_rti_t *rti, fct_vec3_t l, float **rgb, fct_err_t *err);

/* Normal of one pixel from its coefficients: PTM by reference 4.2 (RGB:
 * the mean of the three channel normals, renormalised), HSH by 4.3.  Unit
 * vector in the surface frame. */
fct_vec3_t fct_rti_pixel_normal (fct_rti_basis_t basis, const float *coef);

/* Normals of the whole RTI: 3 floats per pixel, rows top first.
 * Caller owns *xyz; free with free(). */
int fct_rti_normals (const fct_rti_t *rti, float **xyz, fct_err_t *err);

/* The PTM luminance polynomial's normal (reference 4.2) for coefficients
 * a[0..5] in any units; exposed for tests of the non-maximum cases. */
fct_vec3_t fct_ptm_normal (const double *a);

/* --- quantisation --- */

/* Running min/max of each plane's values, merged into per-plane scale and
 * bias by fct_rti_quant_finish with the rules of the target format:
 *   HSH: one range per term over all pixels and the three channels,
 *        scale = max - min, bias = min (CHI's fitter);
 *   PTM: one range per coefficient over the three channels (the file has
 *        6 scales and biases), widened to hold 0 because the PTM bias is an
 *        integer byte; LRGB albedo planes scale 1, bias 0.
 * A plane that never varies gets scale 1 and bias = its value, so that
 * every byte code still decodes exactly to it. */
typedef struct
{
  fct_rti_basis_t basis;
  double lo[FCT_RTI_MAX_PLANES], hi[FCT_RTI_MAX_PLANES];
} fct_rti_quant_t;

void fct_rti_quant_init (fct_rti_quant_t *q, fct_rti_basis_t basis);
/* Adds n pixels of nplanes float values each (canonical order).  Non-finite
 * values are skipped (the fitter never makes them). */
void fct_rti_quant_add (fct_rti_quant_t *q, const float *values, size_t n);
void fct_rti_quant_merge (fct_rti_quant_t *into, const fct_rti_quant_t *from);
/* Fills rti->scale and rti->bias (rti->basis and nplanes are set too). */
void fct_rti_quant_finish (const fct_rti_quant_t *q, fct_rti_t *rti);
/* Quantises n pixels of float values to bytes with rti's scale and bias,
 * rounding to the nearest code and clamping to 0..255. */
void fct_rti_quantise (const fct_rti_t *rti, const float *values, size_t n, uint8_t *bytes);

#ifdef __cplusplus
}
#endif
#endif
