/* image_native.h: Facture's own image backend, which the front end
 * (image_load.c) tries before the OpenImageIO module.  Private to
 * libfacture-common; image_native.c says what it reads and writes, and why.
 *
 * It offers the module's table (image_module.h) with one difference: an
 * open of something it does not handle returns FCT_NATIVE_NOT_MINE (and
 * writes nothing, touches no error), and the front end then asks the
 * module.  Its handles are its own structs behind the image.h handle
 * types; the front end never looks inside a backend's handle.
 */
#ifndef FACTURE_IMAGE_NATIVE_H
#define FACTURE_IMAGE_NATIVE_H

#include "image_module.h"

#define FCT_NATIVE_NOT_MINE 1

/* The backend's table (static, never NULL).  reader_open, writer_open and
 * writer_open_tiled may return FCT_NATIVE_NOT_MINE. */
const fct_image_ops_t *fct_image_native_ops (void);

#endif
