/* image_buf.c: whole-image buffers (fct_image_alloc, fct_image_free of
 * facture/image.h).  They need no decoder, so they are plain C linked into
 * every binary and into the image module alike: allocating an image never
 * loads OpenImageIO (image_load.c), and an image read by the module is
 * freed by the binary with the same libc free.  No state.
 */
#include <stdio.h>
#include <stdlib.h>

#include "facture/alloc.h"
#include "facture/image.h"
#include "image_module.h"

int
fct_image_alloc (fct_image_t *img, int width, int height, int channels, fct_err_t *err)
{
  if (!img)
    return fct_err_set (err, FCT_EINVAL, "image_alloc: NULL image");
  img->width = img->height = img->channels = 0;
  img->data = NULL;
  if (width <= 0 || height <= 0 || channels <= 0 || width > FCT_MAX_DIM || height > FCT_MAX_DIM
      || channels > FCT_IMAGE_MAX_CHANNELS)
    return fct_err_set (err, FCT_ERANGE,
                        "image of %d x %d x %d: sides must be 1..%d, channels 1..%d", width, height,
                        channels, FCT_MAX_DIM, FCT_IMAGE_MAX_CHANNELS);
  size_t n;
  if (!fct_size_mul3 ((size_t)width, (size_t)height, (size_t)channels, &n))
    return fct_err_set (err, FCT_ENOMEM, "image of %d x %d x %d: size overflows", width, height,
                        channels);
  char what[96];
  snprintf (what, sizeof what, "image of %d x %d x %d floats", width, height, channels);
  float *d = fct_calloc_array (n, sizeof (float), what, err);
  if (!d)
    return -1;
  img->width = width;
  img->height = height;
  img->channels = channels;
  img->data = d;
  return 0;
}

void
fct_image_free (fct_image_t *img)
{
  if (!img)
    return;
  free (img->data);
  img->data = NULL;
  img->width = img->height = img->channels = 0;
}
