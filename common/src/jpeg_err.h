/* jpeg_err.h: the libjpeg error manager that libfct_common's two direct
 * libjpeg users share (image_jpeg.c, the reduced reads of the flat-field
 * model; rti_web.c, the web RTI planes).  Private to libfct_common. */
#ifndef FACTURE_JPEG_ERR_H
#define FACTURE_JPEG_ERR_H

#include <setjmp.h>
#include <stdio.h>

#include <jpeglib.h>

typedef struct
{
  struct jpeg_error_mgr pub;
  jmp_buf jb;
  char msg[JMSG_LENGTH_MAX];
} fct_jpeg_err_t;

/* Makes e the error manager *slot points to (a jpeg struct's err): an error,
 * and a warning too (a truncated JPEG is only a warning to libjpeg), puts
 * libjpeg's message into e->msg and longjmps to e->jb, which the caller has
 * set with setjmp before its next libjpeg call; trace messages are
 * ignored. */
void fct_jpeg_err_init (fct_jpeg_err_t *e, struct jpeg_error_mgr **slot);

#endif
