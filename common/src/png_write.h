/* png_write.h: a streaming PNG encoder on zlib, private to
 * libfacture-common (used by image_oiio.cpp's writer; png_write.c says
 * why Facture has its own).
 *
 * Rows go in top first, as PNG scanline bytes (samples big-endian for 16
 * bits, channels interleaved, no filter byte); the encoder filters them,
 * deflates them and writes IDAT chunks of at most 1 MiB to the file
 * descriptor as it goes.  The encoder never closes or syncs the fd.
 *
 * Thread rules: one encoder is used by one thread at a time.
 */
#ifndef FACTURE_PNG_WRITE_H
#define FACTURE_PNG_WRITE_H

#include <stddef.h>

#include "facture/err.h"

#ifdef __cplusplus
extern "C"
{
#endif

  typedef struct fct_pngw fct_pngw_t;

  /* Starts a PNG of width x height pixels, `channels` 1..4 (grey, grey +
   * alpha, RGB, RGBA), `bits` 8 or 16, on `fd` (written from its current
   * offset).  `level` is the zlib level 0..9: 0 stores the rows (no
   * filter, no compression), 1..9 filter every row with Up and deflate.
   * `name` is the file name used in messages (copied).  Writes the
   * signature and IHDR.  Caller owns the result; free with
   * fct_pngw_destroy. */
  int fct_pngw_open (int fd, const char *name, int width, int height, int channels, int bits,
                     int level, fct_pngw_t **enc, fct_err_t *err);

  /* Appends `n` rows of scanline bytes (n * width * channels * bits / 8
   * bytes).  More rows than the height is FCT_EINVAL. */
  int fct_pngw_rows (fct_pngw_t *enc, const unsigned char *rows, int n, fct_err_t *err);

  /* Ends the zlib stream and writes the last IDAT and IEND.  Fails with
   * FCT_EINVAL if fewer rows than the height were given. */
  int fct_pngw_finish (fct_pngw_t *enc, fct_err_t *err);

  /* Accepts NULL; sets *enc_p to NULL. */
  void fct_pngw_destroy (fct_pngw_t **enc_p);

#ifdef __cplusplus
}
#endif
#endif
