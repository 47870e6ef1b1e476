/* journal_priv.h: what journal.c and journal_status.c share — the handle
 * and the prepared-statement cache.  Private to the coordinator library. */
#ifndef FACTURE_JOURNAL_PRIV_H
#define FACTURE_JOURNAL_PRIV_H

#include <sqlite3.h>

#include "facture/journal.h"

/* Statements are prepared once (SQLITE_PREPARE_PERSISTENT) and reused. */
#define JQ_MAX 64
#define JQ_DYN_MAX 48

struct fct_journal
{
  sqlite3 *db;
  char path[1024];
  fct_journal_policy_t policy;
  uint64_t rng;
  bool in_txn;
  sqlite3_stmt *st[JQ_MAX];
  /* STATUS builds its SQL from the scope, so its statements are cached by
   * their text: a `facture watch` or dashboard asks every second, and
   * preparing the same few statements again was 60 % of a STATUS. */
  sqlite3_stmt *dyn[JQ_DYN_MAX];
  char *dyn_sql[JQ_DYN_MAX];
};

/* The cached statement for sql (a string literal; its index is slot),
 * reset with bindings cleared.  NULL with *err set on failure. */
sqlite3_stmt *fct_jq (fct_journal_t *j, int slot, const char *sql, fct_err_t *err);
/* The statement for sql (any text), reset with bindings cleared: the
 * cached one when this text was prepared before, else prepared now and
 * cached while there is room (JQ_DYN_MAX).  Give it back with
 * fct_jq_release, never sqlite3_finalize.  NULL with *err set on failure. */
sqlite3_stmt *fct_jq_text (fct_journal_t *j, const char *sql, fct_err_t *err);
/* Resets a statement of fct_jq_text (finalizes it if it was not cached). */
void fct_jq_release (fct_journal_t *j, sqlite3_stmt *s);
/* Message for the last SQLite error of j. */
int fct_jerr (fct_journal_t *j, fct_err_t *err, const char *what);

/* *exists: whether the target of a scope (FCT_SCOPE_*: a collection, a
 * painting, a tile with jobs, a job; the farm always) is in the journal.
 * -1 with *err on a SQLite error, which is never taken for "absent". */
int fct_jscope_exists (fct_journal_t *j, int scope, const char *id, const char *tile, bool *exists,
                       fct_err_t *err);

#endif
