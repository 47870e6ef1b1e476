/* jpeg_err.c: the shared libjpeg error manager (jpeg_err.h). */
#include "jpeg_err.h"

static void
on_error (j_common_ptr c)
{
  fct_jpeg_err_t *e = (fct_jpeg_err_t *)c->err;
  (*c->err->format_message) (c, e->msg);
  longjmp (e->jb, 1);
}

/* Level -1 is a warning (corrupt data, premature end): an error here.
 * Levels >= 0 are trace messages: ignored. */
static void
on_message (j_common_ptr c, int level)
{
  if (level < 0)
    on_error (c);
}

void
fct_jpeg_err_init (fct_jpeg_err_t *e, struct jpeg_error_mgr **slot)
{
  *slot = jpeg_std_error (&e->pub);
  e->pub.error_exit = on_error;
  e->pub.emit_message = on_message;
  e->msg[0] = 0;
}
