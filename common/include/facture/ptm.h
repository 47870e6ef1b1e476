/* ptm.h: HP PTM 1.2 files (.ptm), LRGB and RGB, as RTIViewer reads them.
 *
 * Layout (reference/rti-formats.md 2.1): ASCII header lines "PTM_1.2",
 * the format, width and height on SEPARATE lines (RTIViewer needs that),
 * 6 scales, 6 integer biases; then raw bytes, every block BOTTOM row first:
 *   PTM_FORMAT_LRGB (1.2): W*H x [a0..a5], then W*H x [R,G,B]
 *   PTM_FORMAT_LRGB (1.1): W*H x [a0..a5,R,G,B] interleaved (read only)
 *   PTM_FORMAT_RGB:        W*H x [a0..a5] for R, then for G, then for B
 * Coefficients dequantise as a_i = (byte - bias_i) * scale_i in 0-255 units
 * and weigh (u², v², uv, u, v, 1) with (u, v) = (lx, ly), +v toward the
 * image top.  In memory (fct_rti_t) rows are top first and the scale/bias
 * are converted to the canonical form of rtibasis.h.
 *
 * Not supported (clear error): JPEG and LUT formats, LUM.  The writer makes
 * only what RTIViewer opens: LRGB and RGB raw.
 */
#ifndef FACTURE_PTM_H
#define FACTURE_PTM_H

#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/rtibasis.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Reads a .ptm file.  Errors name the file and what is wrong (magic,
 * format, sizes, truncation, trailing bytes).  Caller owns rti->data; free
 * with fct_rti_free. */
int fct_ptm_read (const char *path, fct_rti_t *rti, fct_err_t *err);

/* The same from memory (`what` names it in messages); for tests and fuzzing.
 * Copies its input. */
int fct_ptm_parse (const void *data, size_t len, const char *what, fct_rti_t *rti, fct_err_t *err);

/* Writes rti (basis FCT_RTI_PTM_LRGB or FCT_RTI_PTM_RGB) to path (tmp then
 * rename).  The scale/bias must be PTM-representable: one per coefficient
 * shared by the channels, the bias an integer byte, as fct_rti_quant_finish
 * makes them. */
int fct_ptm_write (const char *path, const fct_rti_t *rti, fct_err_t *err);

/* A writer fed rows in order (for tiles too big to hold quantised whole).
 * hdr gives basis, size, scale and bias; its data is not used. */
typedef struct fct_ptm_writer fct_ptm_writer_t;

/* Caller owns the result; finish with fct_ptm_writer_close or abandon with
 * fct_ptm_writer_destroy. */
int fct_ptm_writer_open (const char *path, const fct_rti_t *hdr, fct_ptm_writer_t **w,
                         fct_err_t *err);
/* rows x width pixels of canonical bytes (rtibasis.h), image rows
 * [y0, y0 + rows) top first; y0 must be the next row not yet written. */
int fct_ptm_writer_rows (fct_ptm_writer_t *w, int y0, int rows, const uint8_t *px, fct_err_t *err);
/* Fails if rows are missing; renames the file into place on success. */
int fct_ptm_writer_close (fct_ptm_writer_t **w_p, fct_err_t *err);
/* Abandons (removes the temporary file).  Accepts NULL. */
void fct_ptm_writer_destroy (fct_ptm_writer_t **w_p);

#ifdef __cplusplus
}
#endif
#endif
