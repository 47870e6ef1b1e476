/* Unit tests of facture/err.h and facture/log.h. */
#include <errno.h>
#include <string.h>

#include "check.h"
#include "facture/err.h"
#include "facture/log.h"

int
main (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  CHECK (err.code == FCT_OK && err.msg[0] == '\0');

  CHECK (fct_err_set (&err, FCT_EFORMAT, "%s: bad magic", "a.ptm") == -1);
  CHECK (err.code == FCT_EFORMAT);
  CHECK (strcmp (err.msg, "a.ptm: bad magic") == 0);

  /* The first error wins. */
  fct_err_set (&err, FCT_EIO, "later");
  CHECK (err.code == FCT_EFORMAT && strcmp (err.msg, "a.ptm: bad magic") == 0);

  fct_err_prefix (&err, "tile %s", "r00_c01");
  CHECK (strcmp (err.msg, "tile r00_c01: a.ptm: bad magic") == 0);

  fct_err_clear (&err);
  fct_err_errno (&err, ENOENT, "%s", "x.jpg");
  CHECK (err.code == FCT_ENOENT);
  CHECK (strncmp (err.msg, "x.jpg: ", 7) == 0 && strlen (err.msg) > 8);

  /* Long messages are truncated, not overflowed. */
  fct_err_clear (&err);
  char big[4000];
  memset (big, 'x', sizeof big - 1);
  big[sizeof big - 1] = '\0';
  fct_err_set (&err, FCT_EINVAL, "%s", big);
  CHECK (strlen (err.msg) == FCT_ERR_MSG_MAX - 1);
  fct_err_prefix (&err, "p");
  CHECK (strlen (err.msg) == FCT_ERR_MSG_MAX - 1 && strncmp (err.msg, "p: x", 4) == 0);

  /* Setting FCT_OK is our bug and is recorded as internal. */
  fct_err_clear (&err);
  fct_err_set (&err, FCT_OK, "oops");
  CHECK (err.code == FCT_EINTERNAL);

  CHECK (fct_err_set (NULL, FCT_EIO, "no target") == -1);
  CHECK (strcmp (fct_code_name (FCT_ENOMEM), "nomem") == 0);
  CHECK (fct_code_exit_status (FCT_OK) == 0);
  CHECK (fct_code_exit_status (FCT_EINVAL) == 2);
  CHECK (fct_code_exit_status (FCT_EFORMAT) == 3);
  /* A lost peer has its own name (the FAIL code a worker sends), and the
   * daemons' documented exit status 4 ("coordinator unreachable"). */
  CHECK (strcmp (fct_code_name (FCT_ECONN), "connection") == 0);
  CHECK (fct_code_exit_status (FCT_ECONN) == 4);
  CHECK (fct_code_exit_status (FCT_ECANCELED) == 7);

  fct_log_level_t lv;
  CHECK (fct_log_level_parse ("debug", &lv) == 0 && lv == FCT_LOG_DEBUG);
  CHECK (fct_log_level_parse ("loud", &lv) == -1);
  char buf[256] = { 0 };
  FILE *mem = fmemopen (buf, sizeof buf, "w");
  REQUIRE (mem);
  fct_log_t log = { mem, FCT_LOG_WARN, "t" };
  fct_log (&log, FCT_LOG_INFO, "hidden");
  fct_log (&log, FCT_LOG_WARN, "shown %d", 7);
  fclose (mem);
  CHECK (strstr (buf, "hidden") == NULL);
  CHECK (strstr (buf, "t WARN shown 7") != NULL);
  return fct_check_done ();
}
