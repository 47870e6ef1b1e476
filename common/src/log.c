/* log.c: leveled log lines, "2026-12-13T07:30:01Z facture-worker WARN msg". */
#include "facture/log.h"

#include <stdarg.h>
#include <string.h>
#include <time.h>

int
fct_log_level_parse (const char *s, fct_log_level_t *level)
{
  static const char *const names[] = { "error", "warn", "info", "debug" };
  for (int i = 0; i < 4; i++)
    if (s && strcmp (s, names[i]) == 0)
      {
        *level = (fct_log_level_t) i;
        return 0;
      }
  return -1;
}

void
fct_log (const fct_log_t *log, fct_log_level_t level, const char *fmt, ...)
{
  static const char *const names[] = { "ERROR", "WARN", "INFO", "DEBUG" };
  fct_log_level_t max = log ? log->level : FCT_LOG_INFO;
  if (level > max)
    return;
  FILE *out = log && log->stream ? log->stream : stderr;
  char msg[2048];
  va_list ap;
  va_start (ap, fmt);
  vsnprintf (msg, sizeof msg, fmt, ap);
  va_end (ap);
  char stamp[32];
  time_t now = time (NULL);
  struct tm tm;
  gmtime_r (&now, &tm);
  strftime (stamp, sizeof stamp, "%Y-%m-%dT%H:%M:%SZ", &tm);
  fprintf (out, "%s %s%s%s %s\n", stamp, log && log->tag ? log->tag : "",
           log && log->tag ? " " : "", names[level], msg);
  fflush (out);
}
