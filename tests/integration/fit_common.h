/* fit_common.h: helpers of the `facture fit` integration tests — run the
 * CLI with its output captured, read maps back, angular statistics.
 * Header-only (static functions), included by each fit_*.c test. */
#ifndef FACTURE_TESTS_FIT_COMMON_H
#define FACTURE_TESTS_FIT_COMMON_H

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"
#include "facture/image.h"

typedef struct {
  char dir[256];
  char bin[512];
  char log[512];
} fit_env_t;

static void
fit_env_init (fit_env_t *e, const char *tag)
{
  const char *bin = getenv ("FCT_BIN");
  if (!bin)
    SKIP ("FCT_BIN is not set (run through ctest)");
  snprintf (e->bin, sizeof e->bin, "%s", bin);
  snprintf (e->dir, sizeof e->dir, "/tmp/fct-%s-XXXXXX", tag);
  REQUIRE (mkdtemp (e->dir) != NULL);
  snprintf (e->log, sizeof e->log, "%s/cmd.log", e->dir);
}

static void
fit_env_done (fit_env_t *e)
{
  if (getenv ("FCT_KEEP"))
    {
      fprintf (stderr, "kept %s\n", e->dir);
      return;
    }
  fct_err_t err;
  fct_err_clear (&err);
  fct_rm_rf (e->dir, &err);
}

/* Runs "$FCT_BIN/facture <args>" with stdout+stderr in e->log; returns the
 * exit status (or -1 when it did not exit normally). */
static int __attribute__ ((format (printf, 2, 3)))
fit_run (fit_env_t *e, const char *fmt, ...)
{
  char args[4096], cmd[8192];
  va_list ap;
  va_start (ap, fmt);
  vsnprintf (args, sizeof args, fmt, ap);
  va_end (ap);
  snprintf (cmd, sizeof cmd, "'%s/facture' %s > '%s' 2>&1", e->bin, args, e->log);
  int st = system (cmd);
  if (st == -1 || !WIFEXITED (st))
    return -1;
  return WEXITSTATUS (st);
}

/* The captured output of the last fit_run (static buffer). */
static const char *
fit_log (fit_env_t *e)
{
  static char buf[65536];
  buf[0] = '\0';
  FILE *fp = fopen (e->log, "r");
  if (fp)
    {
      size_t n = fread (buf, 1, sizeof buf - 1, fp);
      buf[n] = '\0';
      fclose (fp);
    }
  return buf;
}

static const char *
fit_path (fit_env_t *e, const char *rel)
{
  static char ring[8][4096];
  static int at;
  char *p = ring[at++ % 8];
  snprintf (p, 4096, "%s/%s", e->dir, rel);
  return p;
}

static inline bool
fit_exists (const char *path)
{
  struct stat st;
  return stat (path, &st) == 0;
}

/* true when dir holds a file whose name starts with ".tmp-". */
static inline bool
fit_has_tmp (const char *dir)
{
  char cmd[1200];
  snprintf (cmd, sizeof cmd, "ls -A '%s' 2>/dev/null | grep -q '^\\.tmp-'", dir);
  return system (cmd) == 0;
}

/* Angle between two 3-vectors in degrees (atan2 form, accurate when tiny). */
static inline double
fit_angle (const float *a, const float *b)
{
  double cx = a[1] * b[2] - a[2] * b[1], cy = a[2] * b[0] - a[0] * b[2];
  double cz = a[0] * b[1] - a[1] * b[0], d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  return atan2 (sqrt (cx * cx + cy * cy + cz * cz), d) * 180 / M_PI;
}

static inline int
fit_cmp_double (const void *a, const void *b)
{
  double x = *(const double *) a, y = *(const double *) b;
  return x < y ? -1 : x > y;
}

#endif
