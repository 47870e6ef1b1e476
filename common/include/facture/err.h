/* err.h: how errors travel in Facture.
 *
 * Every fallible function returns 0 on success and -1 on failure, and writes
 * one message into a caller-owned fct_err_t at the place the error is found
 * (STYLE.md 5).  There is no global error state.  A message says what, where
 * and what to do:
 *   "tiles/r00_c01/img_042.jpg: truncated JPEG (read 1.2 MB of 8.1 MB); re-copy the file"
 *
 * The first message written wins: fct_err_set on an err that already holds
 * an error keeps the original (the root cause) and returns -1 again, so
 * callers may add context with fct_err_prefix instead.
 */
#ifndef FACTURE_ERR_H
#define FACTURE_ERR_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef enum {
  FCT_OK = 0,
  FCT_EINVAL,    /* bad argument or option */
  FCT_EIO,       /* file system or device failed */
  FCT_ENOENT,    /* a file or folder that should exist does not */
  FCT_EFORMAT,   /* input that does not follow its format */
  FCT_ERANGE,    /* a size or value beyond the accepted limits */
  FCT_ENOMEM,    /* an allocation failed or would exceed its cap */
  FCT_EPROTO,    /* a peer broke the protocol */
  FCT_ECANCELED, /* the caller asked to stop */
  FCT_EINTERNAL, /* our own bug */
  FCT_ECONN,     /* a peer could not be reached, or the connection to it was lost */
  FCT_EBUSY      /* a peer cannot take the request now (another upload of it, no free slot) */
} fct_code_t;

#define FCT_ERR_MSG_MAX 1024

typedef struct {
  fct_code_t code;
  char msg[FCT_ERR_MSG_MAX];
} fct_err_t;

/* Resets *err to FCT_OK with an empty message. */
void fct_err_clear (fct_err_t *err);

/* Records an error (printf-style message) unless *err already holds one.
 * err may be NULL.  Always returns -1 so that `return fct_err_set (...)`
 * reads as the failure path. */
int fct_err_set (fct_err_t *err, fct_code_t code, const char *fmt, ...)
  __attribute__ ((format (printf, 3, 4)));

/* Like fct_err_set with strerror(errnum) appended: "...: No such file". */
int fct_err_errno (fct_err_t *err, int errnum, const char *fmt, ...)
  __attribute__ ((format (printf, 3, 4)));

/* Prepends "prefix: " to an existing message (e.g. the file being read). */
void fct_err_prefix (fct_err_t *err, const char *fmt, ...)
  __attribute__ ((format (printf, 2, 3)));

/* A stable lower-case name for a code ("format", "nomem", ...). */
const char *fct_code_name (fct_code_t code);

/* Process exit status for a code, for CLIs: 0 ok, 2 usage, 3 input/format,
 * 4 I/O or a peer unreachable or busy, 5 out of memory or range, 6 protocol, 7 canceled,
 * 70 internal. */
int fct_code_exit_status (fct_code_t code);

#ifdef __cplusplus
}
#endif
#endif
