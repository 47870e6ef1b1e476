/* err.c: the error value of facture/err.h.
 *
 * The first error recorded wins, so the message a user sees names the root
 * cause; callers add context with fct_err_prefix.  Messages are truncated
 * (never overflowed) at FCT_ERR_MSG_MAX - 1 bytes.
 */
#include "facture/err.h"

#include <stdarg.h>
#include <stdio.h>
#include <errno.h>
#include <string.h>


void
fct_err_clear (fct_err_t *err)
{
  if (!err)
    return;
  err->code = FCT_OK;
  err->msg[0] = '\0';
}

__attribute__ ((format (printf, 4, 0))) static int
vset (fct_err_t *err, fct_code_t code, const char *suffix, const char *fmt, va_list ap)
{
  if (!err || err->code != FCT_OK)
    return -1;
  err->code = code == FCT_OK ? FCT_EINTERNAL : code;
  int n = vsnprintf (err->msg, sizeof err->msg, fmt, ap);
  if (suffix && n >= 0 && (size_t) n < sizeof err->msg)
    snprintf (err->msg + n, sizeof err->msg - (size_t) n, ": %s", suffix);
  return -1;
}

int
fct_err_set (fct_err_t *err, fct_code_t code, const char *fmt, ...)
{
  va_list ap;
  va_start (ap, fmt);
  vset (err, code, NULL, fmt, ap);
  va_end (ap);
  return -1;
}

int
fct_err_errno (fct_err_t *err, int errnum, const char *fmt, ...)
{
  fct_code_t code = FCT_EIO;
  if (errnum == ENOENT)
    code = FCT_ENOENT;
  else if (errnum == ENOMEM)
    code = FCT_ENOMEM;
  va_list ap;
  va_start (ap, fmt);
  vset (err, code, strerror (errnum), fmt, ap);
  va_end (ap);
  return -1;
}

void
fct_err_prefix (fct_err_t *err, const char *fmt, ...)
{
  if (!err || err->code == FCT_OK)
    return;
  char prefix[FCT_ERR_MSG_MAX];
  va_list ap;
  va_start (ap, fmt);
  vsnprintf (prefix, sizeof prefix, fmt, ap);
  va_end (ap);
  /* Compose in a buffer that always fits, then truncate into msg. */
  char joined[2 * FCT_ERR_MSG_MAX + 2];
  size_t plen = strlen (prefix), mlen = strlen (err->msg);
  memcpy (joined, prefix, plen);
  memcpy (joined + plen, ": ", 2);
  memcpy (joined + plen + 2, err->msg, mlen + 1);
  size_t total = plen + 2 + mlen;
  if (total > FCT_ERR_MSG_MAX - 1)
    total = FCT_ERR_MSG_MAX - 1;
  memcpy (err->msg, joined, total);
  err->msg[total] = '\0';
}

const char *
fct_code_name (fct_code_t code)
{
  switch (code)
    {
    case FCT_OK: return "ok";
    case FCT_EINVAL: return "invalid";
    case FCT_EIO: return "io";
    case FCT_ENOENT: return "not-found";
    case FCT_EFORMAT: return "format";
    case FCT_ERANGE: return "range";
    case FCT_ENOMEM: return "nomem";
    case FCT_EPROTO: return "protocol";
    case FCT_ECANCELED: return "canceled";
    case FCT_EINTERNAL: return "internal";
    case FCT_ECONN: return "connection";
    case FCT_EBUSY: return "busy";
    }
  return "unknown";
}

int
fct_code_exit_status (fct_code_t code)
{
  switch (code)
    {
    case FCT_OK: return 0;
    case FCT_EINVAL: return 2;
    case FCT_ENOENT:
    case FCT_EFORMAT: return 3;
    case FCT_EIO:
    case FCT_ECONN:
    case FCT_EBUSY: return 4;
    case FCT_ERANGE:
    case FCT_ENOMEM: return 5;
    case FCT_EPROTO: return 6;
    case FCT_ECANCELED: return 7;
    case FCT_EINTERNAL: return 70;
    }
  return 70;
}
