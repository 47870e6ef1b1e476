/* image_jpeg.c: JPEG at reduced resolution through libjpeg's DCT scaling
 * (fct_image_is_jpeg, fct_image_read_jpeg_scaled in facture/image.h).
 *
 * What for.  The flat-field model (worker/src/flatfield.c) keeps only block
 * means of each white photograph, over cells of ceil(max(W, H) / 160)
 * pixels (31 px for a 4896 x 3263 tile), so decoding its 90 flats at full
 * resolution and summing every pixel was most of the first tile's fixed
 * cost.  libjpeg decodes at scale_num / scale_denom (here 1/1, 1/2, 1/4,
 * 1/8): each 8x8 block goes through a reduced inverse DCT of its 8/scale
 * lowest coefficients, so a 1/8 pixel is the block's DC term, the block
 * mean.  Entropy decoding still reads every coefficient, which is why a
 * 1/4 or 1/8 decode costs ~40 % of a full one and not 1/16 or 1/64 of it
 * (docs/fit.md, "Flat-field model", has the figures).
 *
 * Why libjpeg directly and not the OpenImageIO module: OpenImageIO's JPEG
 * reader does not expose DCT scaling, and a read here needs no module load
 * (image_load.c), so a worker can build its flat model while the module is
 * still loading.  libfct_common already links libjpeg (rti_web.c).
 *
 * Errors: libjpeg reports fatal errors through error_exit (longjmp back
 * here) and "warnings" through emit_message with level -1; a truncated file
 * is only a warning to it (it pads with grey), so every warning is an
 * error here, with libjpeg's text and the file name.
 *
 * Output: 8-bit codes, not floats as elsewhere in image.h: the one
 * consumer linearises them through a 256-entry table, and a float per
 * value would cost a conversion and a table test each (measured: a third
 * of the reduced flat build).
 *
 * Invariants: the output is always 3 channels (libjpeg converts YCbCr and
 * grey to RGB); sizes are checked against FCT_MAX_DIM before any
 * allocation; nothing is kept between calls (no state, thread-safe).
 */
#include <errno.h>
#include <setjmp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <jpeglib.h>

#include "facture/alloc.h"
#include "facture/image.h"
#include "jpeg_err.h"

int
fct_image_is_jpeg (const char *path, bool *is_jpeg, fct_err_t *err)
{
  *is_jpeg = false;
  FILE *fp = fopen (path, "rb");
  if (!fp)
    return fct_err_errno (err, errno, "%s: cannot open the image", path);
  unsigned char m[3];
  size_t n = fread (m, 1, sizeof m, fp);
  int rc = 0;
  if (n < sizeof m && ferror (fp))
    rc = fct_err_errno (err, errno, "%s: cannot read the image", path);
  else
    *is_jpeg = n == sizeof m && m[0] == 0xFF && m[1] == 0xD8 && m[2] == 0xFF;
  fclose (fp);
  return rc;
}


/* The part that may longjmp back to its own setjmp.  After a jump it only
 * reads its parameters, which it never assigns, so no local needs to be
 * volatile; what it allocated is reached through rgb, and the caller frees
 * it. */
static int
decode (struct jpeg_decompress_struct *ci, fct_jpeg_err_t *je, const char *path, int scale,
        unsigned char **rgb, int *width, int *height, fct_image_info_t *info, fct_err_t *err)
{
  if (setjmp (je->jb))
    return fct_err_set (err, FCT_EFORMAT, "%s: truncated or corrupt JPEG (%s); re-copy the file",
                        path, je->msg);
  jpeg_read_header (ci, TRUE);
  if (ci->image_width < 1 || ci->image_height < 1 || ci->image_width > FCT_MAX_DIM
      || ci->image_height > FCT_MAX_DIM)
    return fct_err_set (err, FCT_ERANGE, "%s: JPEG of %ux%u pixels (limit %d per side)", path,
                        ci->image_width, ci->image_height, FCT_MAX_DIM);
  if (ci->jpeg_color_space == JCS_CMYK || ci->jpeg_color_space == JCS_YCCK)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: CMYK JPEG; Facture reads RGB or grey photographs, export the file "
                        "as RGB",
                        path);
  if (info)
    {
      memset (info, 0, sizeof *info);
      info->width = (int)ci->image_width;
      info->height = (int)ci->image_height;
      info->channels = ci->num_components;
      info->type = FCT_PIX_U8;
      info->is_raw = false;
      snprintf (info->format, sizeof info->format, "jpeg");
    }
  ci->scale_num = 1;
  ci->scale_denom = (unsigned)scale;
  ci->out_color_space = JCS_RGB;
  jpeg_start_decompress (ci);
  if (ci->output_components != 3)
    return fct_err_set (err, FCT_EFORMAT, "%s: JPEG decodes to %d components, not RGB", path,
                        ci->output_components);
  int w = (int)ci->output_width, h = (int)ci->output_height;
  *rgb = fct_alloc_array ((size_t)w * h, 3, "reduced JPEG", err);
  if (!*rgb)
    return -1;
  while (ci->output_scanline < ci->output_height)
    {
      size_t y = ci->output_scanline;
      JSAMPROW r = *rgb + y * (size_t)w * 3;
      if (jpeg_read_scanlines (ci, &r, 1) != 1)
        return fct_err_set (err, FCT_EFORMAT,
                            "%s: truncated JPEG (row %zu of %u); re-copy the file", path,
                            y * (size_t)scale, ci->image_height);
    }
  jpeg_finish_decompress (ci);
  *width = w;
  *height = h;
  return 0;
}

int
fct_image_read_jpeg_scaled (const char *path, int scale, unsigned char **rgb, int *width,
                            int *height, fct_image_info_t *info, fct_err_t *err)
{
  *rgb = NULL;
  *width = *height = 0;
  if (scale != 1 && scale != 2 && scale != 4 && scale != 8)
    return fct_err_set (err, FCT_EINVAL, "%s: JPEG reduction 1/%d (use 1, 2, 4 or 8)", path, scale);
  bool is_jpeg = false;
  if (fct_image_is_jpeg (path, &is_jpeg, err) != 0)
    return -1;
  if (!is_jpeg)
    return fct_err_set (err, FCT_EFORMAT, "%s: not a JPEG file (no FF D8 FF at its start)", path);
  FILE *fp = fopen (path, "rb");
  if (!fp)
    return fct_err_errno (err, errno, "%s: cannot open the image", path);
  struct jpeg_decompress_struct ci;
  fct_jpeg_err_t je;
  fct_jpeg_err_init (&je, &ci.err);
  jpeg_create_decompress (&ci);
  jpeg_stdio_src (&ci, fp);
  int rc = decode (&ci, &je, path, scale, rgb, width, height, info, err);
  /* jpeg_destroy_decompress is safe in any state, after a longjmp too. */
  jpeg_destroy_decompress (&ci);
  fclose (fp);
  if (rc != 0)
    {
      free (*rgb);
      *rgb = NULL;
      *width = *height = 0;
    }
  return rc;
}
