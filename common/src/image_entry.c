/* image_entry.c: the one exported symbol of the image module
 * (libfct_image_oiio.so), the table of the adapter's entry points that the
 * front end (image_load.c) calls through.  image_module.h has the contract.
 *
 * Inside the module the adapter keeps its public names; the version script
 * (image_module.map) makes them and the module's own copies of err.c,
 * alloc.c, fs.c and image_buf.c local, and -Bsymbolic binds them inside
 * the module, so they neither clash with nor interpose on the binary's.
 * Those copies hold no state (no static or global variables), so two of
 * them in one process are two copies of code, never of state.
 */
#include "image_module.h"

const fct_image_ops_t *
fct_image_module_ops (void)
{
  static const fct_image_ops_t ops = {
    .abi = FCT_IMAGE_MODULE_ABI,
    .size = sizeof (fct_image_ops_t),
    .reader_open = fct_image_reader_open,
    .reader_info = fct_image_reader_info,
    .reader_read_rows = fct_image_reader_read_rows,
    .reader_destroy = fct_image_reader_destroy,
    .writer_open = fct_image_writer_open,
    .writer_open_tiled = fct_image_writer_open_tiled,
    .writer_write_rows = fct_image_writer_write_rows,
    .writer_close = fct_image_writer_close,
    .writer_destroy = fct_image_writer_destroy,
    .writer_set_srgb = fct_image_writer_set_srgb,
    .writer_set_scratch = fct_image_writer_set_scratch,
    .reader_read_rows_u8 = fct_image_reader_read_rows_u8,
  };
  return &ops;
}
