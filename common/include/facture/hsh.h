/* hsh.h: CHI's .rti files with the HSH basis (RTI type 3), as the CHI HSH
 * fitter writes them and RTIViewer reads them.
 *
 * Layout (reference/rti-formats.md 2.2):
 *   "#HSH1.2\r\n"          comment lines starting with '#' (Facture adds
 *                          "#FACTURE_TRANSFER linear" for linear-light fits)
 *   "3\r\n"                RTI type 3 = HSH
 *   "W H 3\r\n"            width, height, colour channels
 *   "T 2 1\r\n"            terms (4 or 9), basis type 2, element size 1 byte
 *   float32 LE scale[T], float32 LE bias[T]
 *   uint8 data[H][W][3][T]: rows TOP first; per pixel T bytes of R, then G, B
 * Dequantise: coeff = byte / 255 * scale[t] + bias[t], one scale and bias
 * per term shared by R, G, B.  That is the canonical form of rtibasis.h, so
 * the bytes go to and from fct_rti_t unchanged.
 *
 * Terms 4 (order 2) and 9 (order 3) only; legacy term codes 1 and 2 read as
 * 4 and 9.  16 terms (order 4) are refused: the CHI fitter and RTIViewer
 * evaluate two of its terms differently and RTIViewer's renderer overruns.
 */
#ifndef FACTURE_HSH_H
#define FACTURE_HSH_H

#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/rtibasis.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Reads an .rti (HSH) file.  Caller owns rti->data; free with fct_rti_free. */
int fct_hsh_read (const char *path, fct_rti_t *rti, fct_err_t *err);

/* The same from memory; copies its input.  For tests and fuzzing. */
int fct_hsh_parse (const void *data, size_t len, const char *what, fct_rti_t *rti, fct_err_t *err);

/* Writes rti (FCT_RTI_HSH2 or FCT_RTI_HSH3; scale/bias shared per term) to
 * path, tmp then rename. */
int fct_hsh_write (const char *path, const fct_rti_t *rti, fct_err_t *err);

/* Row-streaming writer, same contract as the PTM one (ptm.h). */
typedef struct fct_hsh_writer fct_hsh_writer_t;
int fct_hsh_writer_open (const char *path, const fct_rti_t *hdr, fct_hsh_writer_t **w,
                         fct_err_t *err);
int fct_hsh_writer_rows (fct_hsh_writer_t *w, int y0, int rows, const uint8_t *px, fct_err_t *err);
int fct_hsh_writer_close (fct_hsh_writer_t **w_p, fct_err_t *err);
void fct_hsh_writer_destroy (fct_hsh_writer_t **w_p);

#ifdef __cplusplus
}
#endif
#endif
