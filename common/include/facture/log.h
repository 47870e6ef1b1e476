/* log.h: leveled logging to a stream.
 *
 * A logger is a plain value passed to whoever logs; there is no global
 * logger.  A NULL logger means "stderr at FCT_LOG_INFO".  Each line is
 * written with one fprintf call, so lines from threads do not interleave.
 */
#ifndef FACTURE_LOG_H
#define FACTURE_LOG_H

#include <stdio.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef enum { FCT_LOG_ERROR, FCT_LOG_WARN, FCT_LOG_INFO, FCT_LOG_DEBUG } fct_log_level_t;

typedef struct {
  FILE *stream;          /* NULL means stderr */
  fct_log_level_t level; /* lines above this level are dropped */
  const char *tag;       /* program or component name, may be NULL */
} fct_log_t;

/* Parses "error", "warn", "info" or "debug"; returns -1 for anything else. */
int fct_log_level_parse (const char *s, fct_log_level_t *level);

void fct_log (const fct_log_t *log, fct_log_level_t level, const char *fmt, ...)
  __attribute__ ((format (printf, 3, 4)));

#ifdef __cplusplus
}
#endif
#endif
