/* image_module.h: the contract between the image front end
 * (image_load.c, in every binary) and the image module
 * (libfct_image_oiio.so: image_oiio.cpp behind image_entry.c), private to
 * libfacture-common.  docs/dependencies.md says why the adapter is loaded
 * on first use.
 *
 * The module exports one symbol, FCT_IMAGE_MODULE_ENTRY, a function that
 * returns a pointer to a constant table of the adapter's entry points.  The
 * front end checks `abi` and `size` before it uses any pointer, so a module
 * left over from another build is refused with a message instead of called
 * through a table of another shape.  Raise FCT_IMAGE_MODULE_ABI whenever a
 * field changes meaning; appending a field changes `size`.
 *
 * fct_image_alloc and fct_image_free need no OpenImageIO: they live in
 * image_buf.c, linked into both sides, and are not in the table.
 */
#ifndef FACTURE_IMAGE_MODULE_H
#define FACTURE_IMAGE_MODULE_H

#include <stddef.h>

#include "facture/image.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_IMAGE_MODULE_ABI 3 /* 2: writer_set_scratch; 3: no read/write (the front end composes them) */
#define FCT_IMAGE_MODULE_ENTRY "fct_image_module_ops"
#define FCT_IMAGE_MODULE_FILE "libfct_image_oiio.so"

/* Channels per image that fct_image_alloc accepts (image_oiio.cpp refuses
 * files with more: MAX_CHANNELS there, the same value). */
#define FCT_IMAGE_MAX_CHANNELS 64

  typedef struct
  {
    int abi;     /* FCT_IMAGE_MODULE_ABI of the module's build */
    size_t size; /* sizeof (fct_image_ops_t) of the module's build */
    int (*reader_open) (const char *path, fct_image_reader_t **reader, fct_err_t *err);
    const fct_image_info_t *(*reader_info) (const fct_image_reader_t *reader);
    int (*reader_read_rows) (fct_image_reader_t *reader, int y0, int y1, int channels, float *out,
                             fct_err_t *err);
    void (*reader_destroy) (fct_image_reader_t **reader_p);
    int (*writer_open) (const char *path, int width, int height, int channels,
                        const fct_image_write_opts_t *opts, fct_image_writer_t **writer,
                        fct_err_t *err);
    int (*writer_open_tiled) (const char *path, int width, int height, int channels,
                              const fct_image_write_opts_t *opts, int tile,
                              fct_image_writer_t **writer, fct_err_t *err);
    int (*writer_write_rows) (fct_image_writer_t *writer, int y0, int y1, const float *rows,
                              fct_err_t *err);
    int (*writer_close) (fct_image_writer_t **writer_p, fct_err_t *err);
    void (*writer_destroy) (fct_image_writer_t **writer_p);
    int (*writer_set_srgb) (fct_image_writer_t *writer, fct_err_t *err);
    int (*writer_set_scratch) (fct_image_writer_t *writer, fct_err_t *err);
    int (*reader_read_rows_u8) (fct_image_reader_t *reader, int y0, int y1, int channels,
                                unsigned char *out, fct_err_t *err);
  } fct_image_ops_t;

  /* The module's one exported function (named FCT_IMAGE_MODULE_ENTRY).
   * Borrowed, valid while the module is loaded (it is never unloaded). */
  const fct_image_ops_t *fct_image_module_ops (void);

#ifdef __cplusplus
}
#endif
#endif
