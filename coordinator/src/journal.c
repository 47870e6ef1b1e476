/* journal.c: the coordinator's journal in SQLite (facture/journal.h).
 *
 * Schema (version 1):
 *   meta(key, value)                      schema version, created time
 *   collections(id)                       first-class records
 *   paintings(id, collection, tiles_expected, priority, info)
 *   jobs(seq, id, kind, painting, tile, params, digest, state, priority,
 *        attempt, failures, max_attempts, not_before_ms, worker,
 *        lease_expires_ms, leased_ms, permille, note, reason, duplicates, ...)
 *   files(job, role 0 input | 1 output, name, size, sha)
 *   results(job, attempt, worker, report, stored_ms)   one row: first wins
 *   events(seq, t_ms, job, what, attempt, worker, text) append-only trail
 * jobs.priority is the painting's, copied so that the queue index
 * (state, priority DESC, seq) serves the scheduler's ORDER BY directly:
 * leasing the next job reads one index entry, whatever the queue length.
 *
 * Every transition is a single UPDATE whose WHERE clause names the state,
 * attempt and holder it expects; sqlite3_changes() then says whether the
 * message that asked for it was current.  That is what makes late results,
 * replays and messages from a worker that lost its lease harmless.
 *
 * Durability: journal_mode=WAL, synchronous=FULL (each commit fsyncs the
 * WAL), foreign_keys=ON, busy_timeout 5 s.  The caller batches a loop
 * iteration into one transaction (group commit), which keeps fsyncs to one
 * per iteration.
 */
#include "journal_priv.h"

#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char *const SCHEMA
    = "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);"
      "CREATE TABLE collections (id TEXT PRIMARY KEY, created_ms INTEGER NOT NULL);"
      "CREATE TABLE paintings (id TEXT PRIMARY KEY, collection TEXT REFERENCES collections (id),"
      "  tiles_expected INTEGER NOT NULL DEFAULT 0, priority INTEGER NOT NULL DEFAULT 5,"
      "  info TEXT NOT NULL DEFAULT '{}', created_ms INTEGER NOT NULL);"
      "CREATE TABLE jobs (seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE,"
      "  kind TEXT NOT NULL, painting TEXT NOT NULL REFERENCES paintings (id),"
      "  tile TEXT NOT NULL DEFAULT '', params TEXT NOT NULL, digest BLOB NOT NULL,"
      "  state TEXT NOT NULL CHECK (state IN ('queued','leased','done','held','canceled')),"
      "  priority INTEGER NOT NULL, attempt INTEGER NOT NULL DEFAULT 0,"
      "  failures INTEGER NOT NULL DEFAULT 0, max_attempts INTEGER NOT NULL,"
      "  not_before_ms INTEGER NOT NULL DEFAULT 0, worker TEXT NOT NULL DEFAULT '',"
      "  lease_expires_ms INTEGER NOT NULL DEFAULT 0, leased_ms INTEGER NOT NULL DEFAULT 0,"
      "  permille INTEGER NOT NULL DEFAULT 0, note TEXT NOT NULL DEFAULT '',"
      "  reason TEXT NOT NULL DEFAULT '', duplicates INTEGER NOT NULL DEFAULT 0,"
      "  created_ms INTEGER NOT NULL, updated_ms INTEGER NOT NULL);"
      "CREATE INDEX jobs_queue ON jobs (state, priority DESC, seq);"
      "CREATE INDEX jobs_worker ON jobs (worker, state);"
      "CREATE INDEX jobs_tile ON jobs (painting, tile);"
      "CREATE INDEX jobs_lease ON jobs (state, lease_expires_ms);"
      "CREATE INDEX jobs_ready ON jobs (state, not_before_ms);"
      "CREATE TABLE files (job TEXT NOT NULL REFERENCES jobs (id), role INTEGER NOT NULL,"
      "  name TEXT NOT NULL, size INTEGER NOT NULL, sha BLOB NOT NULL,"
      "  PRIMARY KEY (job, role, name)) WITHOUT ROWID;"
      "CREATE TABLE results (job TEXT PRIMARY KEY REFERENCES jobs (id), attempt INTEGER NOT NULL,"
      "  worker TEXT NOT NULL, report TEXT NOT NULL, stored_ms INTEGER NOT NULL);"
      "CREATE TABLE events (seq INTEGER PRIMARY KEY AUTOINCREMENT, t_ms INTEGER NOT NULL,"
      "  job TEXT NOT NULL, what TEXT NOT NULL, attempt INTEGER NOT NULL, worker TEXT NOT NULL,"
      "  text TEXT NOT NULL);"
      "CREATE INDEX events_job ON events (job, seq);"
      "CREATE INDEX files_sha ON files (sha);";

/* Added to journals made before FORGET (an index only: schema 1 still). */
static const char *const SCHEMA_ADDED = "CREATE INDEX IF NOT EXISTS files_sha ON files (sha);";

enum
{
  Q_EVENT,
  Q_JOB_GET,
  Q_JOB_SUBMITTED, /* what SUBMIT compares against (fct_journal_submit) */
  Q_COLL_INS,
  Q_PAINT_GET,
  Q_PAINT_INS,
  Q_PAINT_SETCOLL,
  Q_JOB_INS,
  Q_FILE_INS,
  Q_PAINT_UPD,
  Q_PRIO_P,
  Q_PRIO_J,
  Q_LEASE_PICK,
  Q_LEASE_SET,
  Q_FILES_IN,
  Q_RENEW,
  Q_RENEW_NOTE,
  Q_DONE,
  Q_RESULT_INS,
  Q_DUP,
  Q_FAIL_HOLD,
  Q_FAIL_QUEUE,
  Q_RELEASE,
  Q_EXPIRED,
  Q_LEASED_BY,
  Q_NEWEST_LEASE,
  Q_NEXT_READY,
  Q_COUNTS,
  Q_RECOVER,
  Q_DUPSUM,
  Q_BLOB_LISTED,
  Q_COUNT_
};

_Static_assert(Q_COUNT_ <= JQ_MAX, "statement cache too small");

int
fct_jerr (fct_journal_t *j, fct_err_t *err, const char *what)
{
  int rc = sqlite3_errcode (j->db);
  fct_code_t code = rc == SQLITE_FULL                             ? FCT_EIO
                    : rc == SQLITE_BUSY || rc == SQLITE_LOCKED    ? FCT_EIO
                    : rc == SQLITE_CORRUPT || rc == SQLITE_NOTADB ? FCT_EFORMAT
                                                                  : FCT_EIO;
  return fct_err_set (err, code, "%s: journal %s: %s", j->path, what, sqlite3_errmsg (j->db));
}

sqlite3_stmt *
fct_jq (fct_journal_t *j, int slot, const char *sql, fct_err_t *err)
{
  sqlite3_stmt *s = j->st[slot];
  if (!s)
    {
      if (sqlite3_prepare_v3 (j->db, sql, -1, SQLITE_PREPARE_PERSISTENT, &s, NULL) != SQLITE_OK)
        {
          fct_jerr (j, err, "prepare");
          return NULL;
        }
      j->st[slot] = s;
    }
  sqlite3_reset (s);
  sqlite3_clear_bindings (s);
  return s;
}

sqlite3_stmt *
fct_jq_text (fct_journal_t *j, const char *sql, fct_err_t *err)
{
  int slot = -1;
  for (int i = 0; i < JQ_DYN_MAX; i++)
    if (j->dyn_sql[i] && strcmp (j->dyn_sql[i], sql) == 0)
      {
        sqlite3_reset (j->dyn[i]);
        sqlite3_clear_bindings (j->dyn[i]);
        return j->dyn[i];
      }
    else if (!j->dyn_sql[i] && slot < 0)
      slot = i;
  sqlite3_stmt *s = NULL;
  char *copy = slot >= 0 ? strdup (sql) : NULL;
  if (sqlite3_prepare_v3 (j->db, sql, -1, copy ? SQLITE_PREPARE_PERSISTENT : 0, &s, NULL)
      != SQLITE_OK)
    {
      free (copy);
      fct_jerr (j, err, "prepare status");
      return NULL;
    }
  if (copy)
    {
      j->dyn[slot] = s;
      j->dyn_sql[slot] = copy;
    }
  return s;
}

void
fct_jq_release (fct_journal_t *j, sqlite3_stmt *s)
{
  for (int i = 0; i < JQ_DYN_MAX; i++)
    if (j->dyn[i] == s)
      {
        sqlite3_reset (s);
        return;
      }
  sqlite3_finalize (s);
}

static int
exec (fct_journal_t *j, const char *sql, fct_err_t *err)
{
  char *msg = NULL;
  if (sqlite3_exec (j->db, sql, NULL, NULL, &msg) != SQLITE_OK)
    {
      fct_err_set (err, FCT_EIO, "%s: journal: %s", j->path, msg ? msg : "error");
      sqlite3_free (msg);
      return -1;
    }
  return 0;
}

/* Steps a statement that gives at most one row: 1 on a row (the caller
 * reads its columns, then resets it), 0 when there is none, -1 on an
 * error (both reset; *err says what). */
static int
step_row (fct_journal_t *j, sqlite3_stmt *s, fct_err_t *err, const char *what)
{
  int rc = sqlite3_step (s);
  if (rc == SQLITE_ROW)
    return 1;
  sqlite3_reset (s);
  return rc == SQLITE_DONE ? 0 : fct_jerr (j, err, what);
}

/* Runs a statement that returns no rows. */
static int
step_done (fct_journal_t *j, sqlite3_stmt *s, fct_err_t *err, const char *what)
{
  int rc = sqlite3_step (s);
  sqlite3_reset (s);
  if (rc != SQLITE_DONE)
    return fct_jerr (j, err, what);
  return 0;
}

static void
bind_text (sqlite3_stmt *s, int i, const char *t)
{
  sqlite3_bind_text (s, i, t ? t : "", -1, SQLITE_TRANSIENT);
}

static void
copy_col (sqlite3_stmt *s, int col, char *out, size_t cap)
{
  const unsigned char *t = sqlite3_column_text (s, col);
  snprintf (out, cap, "%s", t ? (const char *)t : "");
}

void
fct_journal_policy_default (fct_journal_policy_t *p)
{
  p->max_attempts = 3;
  p->backoff_base_ms = 1000;
  p->backoff_max_ms = 60000;
  p->lease_ms = 30000;
  p->max_run_ms = 6ll * 3600 * 1000;
  p->seed = 24301;
}

int
fct_journal_open (const char *path, const fct_journal_policy_t *policy, fct_journal_t **jp,
                  fct_err_t *err)
{
  *jp = NULL;
  fct_journal_t *j = calloc (1, sizeof *j);
  if (!j)
    return fct_err_set (err, FCT_ENOMEM, "%s: no memory for the journal", path);
  snprintf (j->path, sizeof j->path, "%s", path);
  if (policy)
    j->policy = *policy;
  else
    fct_journal_policy_default (&j->policy);
  j->rng = j->policy.seed ? j->policy.seed : 1;
  if (sqlite3_open_v2 (path, &j->db,
                       SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX, NULL)
      != SQLITE_OK)
    {
      fct_err_set (err, FCT_EIO, "%s: cannot open the journal: %s; check the state directory", path,
                   j->db ? sqlite3_errmsg (j->db) : "out of memory");
      sqlite3_close (j->db);
      free (j);
      return -1;
    }
  sqlite3_busy_timeout (j->db, 5000);
  sqlite3_extended_result_codes (j->db, 0);
  if (exec (j, "PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL; PRAGMA foreign_keys=ON;", err))
    goto fail;
  /* Schema: create when empty, refuse another version. */
  sqlite3_stmt *s = NULL;
  if (sqlite3_prepare_v2 (j->db, "SELECT count(*) FROM sqlite_master WHERE name='meta'", -1, &s,
                          NULL)
          != SQLITE_OK
      || sqlite3_step (s) != SQLITE_ROW)
    {
      sqlite3_finalize (s);
      fct_jerr (j, err, "read schema (is this a Facture journal?)");
      goto fail;
    }
  int has_meta = sqlite3_column_int (s, 0);
  sqlite3_finalize (s);
  if (!has_meta)
    {
      char sql[256];
      snprintf (sql, sizeof sql,
                "INSERT INTO meta VALUES ('schema', '%d'); INSERT INTO meta VALUES ('created', "
                "strftime('%%s','now'));",
                FCT_JOURNAL_SCHEMA);
      if (exec (j, "BEGIN IMMEDIATE", err) || exec (j, SCHEMA, err) || exec (j, sql, err)
          || exec (j, "COMMIT", err))
        {
          exec (j, "ROLLBACK", NULL);
          goto fail;
        }
    }
  else
    {
      if (sqlite3_prepare_v2 (j->db, "SELECT value FROM meta WHERE key='schema'", -1, &s, NULL)
              != SQLITE_OK
          || sqlite3_step (s) != SQLITE_ROW)
        {
          sqlite3_finalize (s);
          fct_err_set (err, FCT_EFORMAT, "%s: journal has no schema version; not a Facture journal",
                       path);
          goto fail;
        }
      int v = atoi ((const char *)sqlite3_column_text (s, 0));
      sqlite3_finalize (s);
      if (v != FCT_JOURNAL_SCHEMA)
        {
          fct_err_set (err, FCT_EFORMAT,
                       "%s: journal schema version %d, this coordinator reads version %d; use the "
                       "matching coordinator or a new state directory",
                       path, v, FCT_JOURNAL_SCHEMA);
          goto fail;
        }
      if (exec (j, SCHEMA_ADDED, err))
        goto fail;
    }
  *jp = j;
  return 0;
fail:
  sqlite3_close (j->db);
  free (j);
  return -1;
}

void
fct_journal_close (fct_journal_t **jp)
{
  if (!jp || !*jp)
    return;
  fct_journal_t *j = *jp;
  if (j->in_txn)
    fct_journal_rollback (j);
  for (int i = 0; i < JQ_MAX; i++)
    sqlite3_finalize (j->st[i]);
  for (int i = 0; i < JQ_DYN_MAX; i++)
    {
      sqlite3_finalize (j->dyn[i]);
      free (j->dyn_sql[i]);
    }
  sqlite3_close (j->db);
  free (j);
  *jp = NULL;
}

int
fct_journal_begin (fct_journal_t *j, fct_err_t *err)
{
  if (j->in_txn)
    return 0;
  if (exec (j, "BEGIN IMMEDIATE", err))
    return -1;
  j->in_txn = true;
  return 0;
}

int
fct_journal_commit (fct_journal_t *j, fct_err_t *err)
{
  if (!j->in_txn)
    return 0;
  j->in_txn = false;
  if (exec (j, "COMMIT", err))
    {
      exec (j, "ROLLBACK", NULL);
      return -1;
    }
  return 0;
}

void
fct_journal_rollback (fct_journal_t *j)
{
  if (!j->in_txn)
    return;
  j->in_txn = false;
  exec (j, "ROLLBACK", NULL);
}

static int
event (fct_journal_t *j, const char *job, const char *what, uint32_t attempt, const char *worker,
       const char *text, int64_t now, fct_err_t *err)
{
  sqlite3_stmt *s = fct_jq (j, Q_EVENT,
                            "INSERT INTO events (t_ms, job, what, attempt, worker, text) "
                            "VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                            err);
  if (!s)
    return -1;
  sqlite3_bind_int64 (s, 1, now);
  bind_text (s, 2, job);
  bind_text (s, 3, what);
  sqlite3_bind_int64 (s, 4, attempt);
  bind_text (s, 5, worker);
  bind_text (s, 6, text);
  return step_done (j, s, err, "record event");
}

int
fct_journal_recover (fct_journal_t *j, int64_t now_ms, size_t *n, fct_err_t *err)
{
  sqlite3_stmt *s
      = fct_jq (j, Q_RECOVER, "UPDATE jobs SET lease_expires_ms = ?1 WHERE state = 'leased'", err);
  if (!s)
    return -1;
  sqlite3_bind_int64 (s, 1, now_ms + j->policy.lease_ms);
  if (step_done (j, s, err, "renew leases at start-up"))
    return -1;
  *n = (size_t)sqlite3_changes (j->db);
  return 0;
}

/* Ensures the painting (and its collection) exists.  *conflict when the
 * painting belongs to another collection. */
static int
ensure_painting (fct_journal_t *j, const char *collection, const char *painting, int64_t now,
                 bool *conflict, char *note, size_t cap, int *priority, fct_err_t *err)
{
  *conflict = false;
  if (collection[0])
    {
      sqlite3_stmt *s = fct_jq (
          j, Q_COLL_INS, "INSERT OR IGNORE INTO collections (id, created_ms) VALUES (?1, ?2)", err);
      if (!s)
        return -1;
      bind_text (s, 1, collection);
      sqlite3_bind_int64 (s, 2, now);
      if (step_done (j, s, err, "insert collection"))
        return -1;
    }
  sqlite3_stmt *s
      = fct_jq (j, Q_PAINT_GET,
                "SELECT coalesce (collection, ''), priority FROM paintings WHERE id = ?1", err);
  if (!s)
    return -1;
  bind_text (s, 1, painting);
  int rc = step_row (j, s, err, "read painting");
  if (rc < 0)
    return -1;
  if (rc)
    {
      char have[FCT_PROTO_ID_MAX + 1];
      copy_col (s, 0, have, sizeof have);
      *priority = sqlite3_column_int (s, 1);
      sqlite3_reset (s);
      if (collection[0] && have[0] && strcmp (have, collection) != 0)
        {
          *conflict = true;
          snprintf (note, cap, "painting %s belongs to collection %s, not %s", painting, have,
                    collection);
          return 0;
        }
      if (collection[0] && !have[0])
        {
          sqlite3_stmt *u = fct_jq (j, Q_PAINT_SETCOLL,
                                    "UPDATE paintings SET collection = ?2 WHERE id = ?1", err);
          if (!u)
            return -1;
          bind_text (u, 1, painting);
          bind_text (u, 2, collection);
          return step_done (j, u, err, "set painting collection");
        }
      return 0;
    }
  s = fct_jq (j, Q_PAINT_INS,
              "INSERT INTO paintings (id, collection, created_ms) VALUES (?1, nullif (?2, ''), ?3)",
              err);
  if (!s)
    return -1;
  bind_text (s, 1, painting);
  bind_text (s, 2, collection);
  sqlite3_bind_int64 (s, 3, now);
  *priority = 5;
  return step_done (j, s, err, "insert painting");
}

static int
insert_files (fct_journal_t *j, const char *job, int role, const fct_entry_t *e, size_t n,
              fct_err_t *err)
{
  for (size_t i = 0; i < n; i++)
    {
      sqlite3_stmt *s = fct_jq (j, Q_FILE_INS,
                                "INSERT INTO files (job, role, name, size, sha) "
                                "VALUES (?1, ?2, ?3, ?4, ?5)",
                                err);
      if (!s)
        return -1;
      bind_text (s, 1, job);
      sqlite3_bind_int (s, 2, role);
      bind_text (s, 3, e[i].name);
      sqlite3_bind_int64 (s, 4, (sqlite3_int64)e[i].size);
      sqlite3_bind_blob (s, 5, e[i].sha, FCT_SHA_LEN, SQLITE_TRANSIENT);
      if (step_done (j, s, err, "insert file"))
        return -1;
    }
  return 0;
}

/* SUBMIT's new content for a held or canceled job (fct_journal_submit):
 * params, digest and inputs replaced, queued again with its failures
 * cleared as RETRY does; the attempt number goes on, so a result of an old
 * attempt stays stale. */
static int
replace_job (fct_journal_t *j, const fct_msg_t *m, const uint8_t digest[FCT_SHA_LEN],
             int64_t now_ms, int *status, char *note, size_t cap, fct_err_t *err)
{
  sqlite3_stmt *u = NULL;
  if (sqlite3_prepare_v2 (
          j->db,
          "UPDATE jobs SET params = ?2, digest = ?3, state = 'queued', failures = 0, "
          "not_before_ms = 0, reason = '', worker = '', note = '', permille = 0, "
          "updated_ms = ?4 WHERE id = ?1",
          -1, &u, NULL)
      != SQLITE_OK)
    return fct_jerr (j, err, "prepare");
  bind_text (u, 1, m->job);
  sqlite3_bind_text (u, 2, m->json_len ? m->json : "{}", m->json_len ? (int)m->json_len : 2,
                     SQLITE_TRANSIENT);
  sqlite3_bind_blob (u, 3, digest, FCT_SHA_LEN, SQLITE_TRANSIENT);
  sqlite3_bind_int64 (u, 4, now_ms);
  int rc = sqlite3_step (u);
  sqlite3_finalize (u);
  if (rc != SQLITE_DONE)
    return fct_jerr (j, err, "replace job");
  sqlite3_stmt *d = NULL;
  if (sqlite3_prepare_v2 (j->db, "DELETE FROM files WHERE job = ?1 AND role = 0", -1, &d, NULL)
      != SQLITE_OK)
    return fct_jerr (j, err, "prepare");
  bind_text (d, 1, m->job);
  rc = sqlite3_step (d);
  sqlite3_finalize (d);
  if (rc != SQLITE_DONE)
    return fct_jerr (j, err, "replace inputs");
  if (insert_files (j, m->job, 0, m->entries, m->nentries, err)
      || event (j, m->job, "replaced", 0, "", "submitted again with new content", now_ms, err))
    return -1;
  *status = 201;
  snprintf (note, cap,
            "job %s replaced: it was held or canceled, and is queued with the new content", m->job);
  return 0;
}

int
fct_journal_submit (fct_journal_t *j, const fct_msg_t *m, int64_t now_ms, int *status, char *note,
                    size_t cap, fct_err_t *err)
{
  uint8_t digest[FCT_SHA_LEN];
  if (fct_proto_submit_digest (m, digest, err))
    return -1;
  note[0] = 0;
  sqlite3_stmt *s
      = fct_jq (j, Q_JOB_SUBMITTED,
                "SELECT digest, state, kind, painting, tile FROM jobs WHERE id = ?1", err);
  if (!s)
    return -1;
  bind_text (s, 1, m->job);
  int rc = step_row (j, s, err, "look up job");
  if (rc < 0)
    return -1;
  bool replace = false;
  if (rc)
    {
      bool same = sqlite3_column_bytes (s, 0) == FCT_SHA_LEN
                  && memcmp (sqlite3_column_blob (s, 0), digest, FCT_SHA_LEN) == 0;
      char state[16];
      snprintf (state, sizeof state, "%s", (const char *)sqlite3_column_text (s, 1));
      /* A job that is held or canceled, submitted again with other inputs
       * or params for the same kind, painting and tile: the capture was
       * mended (a photograph copied again, as a decoder's message asks), so
       * the job takes the new content and is queued again. */
      replace = !same && (!strcmp (state, "held") || !strcmp (state, "canceled"))
                && !strcmp ((const char *)sqlite3_column_text (s, 2), m->kind)
                && !strcmp ((const char *)sqlite3_column_text (s, 3), m->painting)
                && !strcmp ((const char *)sqlite3_column_text (s, 4), m->tile);
      sqlite3_reset (s);
      if (!replace)
        {
          *status = same ? 208 : 409;
          if (same)
            snprintf (note, cap, "job %s is already stored", m->job);
          else if (!strcmp (state, "done"))
            snprintf (note, cap,
                      "job %s is done with other content: its results stand; to fit the new "
                      "content give it a new job id (for a capture, a new painting id)",
                      m->job);
          else
            snprintf (note, cap,
                      "job %s is %s with other content; it can take new content only once held "
                      "or canceled (facture cancel), or give it a new job id",
                      m->job, state);
          return 0;
        }
    }
  bool conflict;
  int priority = 5;
  if (ensure_painting (j, m->collection, m->painting, now_ms, &conflict, note, cap, &priority, err))
    return -1;
  if (conflict)
    {
      *status = 409;
      return 0;
    }
  if (replace)
    return replace_job (j, m, digest, now_ms, status, note, cap, err);
  s = fct_jq (j, Q_JOB_INS,
              "INSERT INTO jobs (id, kind, painting, tile, params, digest, state, priority, "
              "max_attempts, created_ms, updated_ms) "
              "VALUES (?1, ?2, ?3, ?4, ?5, ?6, 'queued', ?7, ?8, ?9, ?9)",
              err);
  if (!s)
    return -1;
  bind_text (s, 1, m->job);
  bind_text (s, 2, m->kind);
  bind_text (s, 3, m->painting);
  bind_text (s, 4, m->tile);
  sqlite3_bind_text (s, 5, m->json_len ? m->json : "{}", m->json_len ? (int)m->json_len : 2,
                     SQLITE_TRANSIENT);
  sqlite3_bind_blob (s, 6, digest, FCT_SHA_LEN, SQLITE_TRANSIENT);
  sqlite3_bind_int (s, 7, priority);
  sqlite3_bind_int64 (s, 8, j->policy.max_attempts);
  sqlite3_bind_int64 (s, 9, now_ms);
  if (step_done (j, s, err, "insert job")
      || insert_files (j, m->job, 0, m->entries, m->nentries, err)
      || event (j, m->job, "submitted", 0, "", m->kind, now_ms, err))
    return -1;
  *status = 201;
  snprintf (note, cap, "job %s stored", m->job);
  return 0;
}

int
fct_journal_declare (fct_journal_t *j, const fct_msg_t *m, int64_t now_ms, int *status, char *note,
                     size_t cap, fct_err_t *err)
{
  bool conflict;
  int priority;
  note[0] = 0;
  if (ensure_painting (j, m->collection, m->painting, now_ms, &conflict, note, cap, &priority, err))
    return -1;
  if (conflict)
    {
      *status = 409;
      return 0;
    }
  sqlite3_stmt *s = fct_jq (j, Q_PAINT_UPD,
                            "UPDATE paintings SET tiles_expected = ?2, priority = ?3, info = ?4 "
                            "WHERE id = ?1",
                            err);
  if (!s)
    return -1;
  bind_text (s, 1, m->painting);
  sqlite3_bind_int64 (s, 2, m->tiles_expected);
  sqlite3_bind_int (s, 3, m->priority);
  sqlite3_bind_text (s, 4, m->json_len ? m->json : "{}", m->json_len ? (int)m->json_len : 2,
                     SQLITE_TRANSIENT);
  if (step_done (j, s, err, "update painting"))
    return -1;
  int st2;
  if (fct_journal_set_priority (j, m->painting, m->priority, &st2, err))
    return -1;
  *status = 200;
  snprintf (note, cap, "painting %s declared", m->painting);
  return 0;
}

int
fct_journal_set_priority (fct_journal_t *j, const char *painting, int priority, int *status,
                          fct_err_t *err)
{
  sqlite3_stmt *s = fct_jq (j, Q_PRIO_P, "UPDATE paintings SET priority = ?2 WHERE id = ?1", err);
  if (!s)
    return -1;
  bind_text (s, 1, painting);
  sqlite3_bind_int (s, 2, priority);
  if (step_done (j, s, err, "set priority"))
    return -1;
  if (sqlite3_changes (j->db) == 0)
    {
      *status = 404;
      return 0;
    }
  s = fct_jq (j, Q_PRIO_J, "UPDATE jobs SET priority = ?2 WHERE painting = ?1", err);
  if (!s)
    return -1;
  bind_text (s, 1, painting);
  sqlite3_bind_int (s, 2, priority);
  if (step_done (j, s, err, "set job priorities"))
    return -1;
  *status = 200;
  return 0;
}

void
fct_journal_job_clear (fct_journal_job_t *job)
{
  if (!job)
    return;
  free (job->msg.entries);
  free (job->params);
  memset (job, 0, sizeof *job);
}

/* ",kind1,kind2," so that instr() matches whole names; its length. */
#define KINDS_LIST_MAX (FCT_PROTO_KINDS_MAX * (FCT_PROTO_KIND_MAX + 1) + 2)
static size_t
kinds_list (const char kinds[][FCT_PROTO_KIND_MAX + 1], size_t nkinds, char list[KINDS_LIST_MAX])
{
  size_t len = 0;
  list[len++] = ',';
  for (size_t i = 0; i < nkinds; i++)
    len += (size_t)snprintf (list + len, KINDS_LIST_MAX - len, "%s,", kinds[i]);
  return len;
}

int
fct_journal_lease (fct_journal_t *j, const char kinds[][FCT_PROTO_KIND_MAX + 1], size_t nkinds,
                   const char *worker, int64_t now_ms, fct_journal_job_t *job, bool *found,
                   fct_err_t *err)
{
  *found = false;
  memset (job, 0, sizeof *job);
  char list[KINDS_LIST_MAX];
  size_t len = kinds_list (kinds, nkinds, list);
  sqlite3_stmt *s = fct_jq (j, Q_LEASE_PICK,
                            "SELECT j.seq, j.id, j.kind, coalesce (p.collection, ''), j.painting, "
                            "j.tile, j.params, j.attempt, j.priority "
                            "FROM jobs j INDEXED BY jobs_queue "
                            "JOIN paintings p ON p.id = j.painting "
                            "WHERE j.state = 'queued' AND j.not_before_ms <= ?1 "
                            "AND instr (?2, ',' || j.kind || ',') > 0 "
                            "ORDER BY j.priority DESC, j.seq LIMIT 1",
                            err);
  if (!s)
    return -1;
  sqlite3_bind_int64 (s, 1, now_ms);
  sqlite3_bind_text (s, 2, list, (int)len, SQLITE_TRANSIENT);
  int rc = step_row (j, s, err, "pick a job");
  if (rc <= 0)
    return rc;
  fct_msg_t *m = &job->msg;
  fct_msg_init (m, FCT_CMD_JOB);
  sqlite3_int64 seq = sqlite3_column_int64 (s, 0);
  copy_col (s, 1, m->job, sizeof m->job);
  copy_col (s, 2, m->kind, sizeof m->kind);
  copy_col (s, 3, m->collection, sizeof m->collection);
  copy_col (s, 4, m->painting, sizeof m->painting);
  copy_col (s, 5, m->tile, sizeof m->tile);
  int plen = sqlite3_column_bytes (s, 6);
  job->params = malloc ((size_t)plen + 1);
  if (!job->params)
    {
      sqlite3_reset (s);
      return fct_err_set (err, FCT_ENOMEM, "no memory for job params");
    }
  memcpy (job->params, sqlite3_column_text (s, 6), (size_t)plen);
  job->params[plen] = 0;
  m->json = job->params;
  m->json_len = (size_t)plen;
  m->attempt = (uint32_t)sqlite3_column_int64 (s, 7) + 1;
  m->priority = (uint8_t)sqlite3_column_int (s, 8);
  m->lease_ms = (uint32_t)j->policy.lease_ms;
  sqlite3_reset (s);

  s = fct_jq (j, Q_LEASE_SET,
              "UPDATE jobs SET state = 'leased', attempt = attempt + 1, worker = ?2, "
              "lease_expires_ms = ?3, leased_ms = ?4, permille = 0, note = '', updated_ms = ?4 "
              "WHERE seq = ?1 AND state = 'queued'",
              err);
  if (!s)
    goto fail;
  sqlite3_bind_int64 (s, 1, seq);
  bind_text (s, 2, worker);
  sqlite3_bind_int64 (s, 3, now_ms + j->policy.lease_ms);
  sqlite3_bind_int64 (s, 4, now_ms);
  if (step_done (j, s, err, "lease job"))
    goto fail;
  /* Inputs, in name order. */
  s = fct_jq (j, Q_FILES_IN,
              "SELECT name, size, sha FROM files WHERE job = ?1 AND role = ?2 ORDER BY name", err);
  if (!s)
    goto fail;
  bind_text (s, 1, m->job);
  sqlite3_bind_int (s, 2, 0);
  size_t cap = 0;
  while ((rc = sqlite3_step (s)) == SQLITE_ROW)
    {
      if (m->nentries == cap)
        {
          size_t ncap = cap ? cap * 2 : 16;
          if (ncap > FCT_PROTO_MANIFEST_MAX)
            ncap = FCT_PROTO_MANIFEST_MAX;
          fct_entry_t *e = ncap > cap ? realloc (m->entries, ncap * sizeof *e) : NULL;
          if (!e)
            {
              sqlite3_reset (s);
              fct_err_set (err, FCT_ENOMEM, "job %s: too many inputs or no memory", m->job);
              goto fail;
            }
          m->entries = e;
          cap = ncap;
        }
      fct_entry_t *e = &m->entries[m->nentries++];
      copy_col (s, 0, e->name, sizeof e->name);
      e->size = (uint64_t)sqlite3_column_int64 (s, 1);
      if (sqlite3_column_bytes (s, 2) == FCT_SHA_LEN)
        memcpy (e->sha, sqlite3_column_blob (s, 2), FCT_SHA_LEN);
    }
  sqlite3_reset (s);
  if (rc != SQLITE_DONE)
    {
      fct_jerr (j, err, "read inputs");
      goto fail;
    }
  if (event (j, m->job, "leased", m->attempt, worker, "", now_ms, err))
    goto fail;
  *found = true;
  return 0;
fail:
  fct_journal_job_clear (job);
  return -1;
}

int
fct_journal_renew (fct_journal_t *j, const char *job, uint32_t attempt, const char *worker,
                   int64_t now_ms, int permille, const char *note, bool *renewed, fct_err_t *err)
{
  sqlite3_stmt *s = note
                        ? fct_jq (j, Q_RENEW_NOTE,
                                  "UPDATE jobs SET lease_expires_ms = ?4, permille = ?5, note = ?6 "
                                  "WHERE id = ?1 AND attempt = ?2 AND worker = ?3 "
                                  "AND state = 'leased'",
                                  err)
                        : fct_jq (j, Q_RENEW,
                                  "UPDATE jobs SET lease_expires_ms = ?4, permille = ?5 "
                                  "WHERE id = ?1 AND attempt = ?2 AND worker = ?3 "
                                  "AND state = 'leased'",
                                  err);
  if (!s)
    return -1;
  bind_text (s, 1, job);
  sqlite3_bind_int64 (s, 2, attempt);
  bind_text (s, 3, worker);
  sqlite3_bind_int64 (s, 4, now_ms + j->policy.lease_ms);
  sqlite3_bind_int (s, 5, permille);
  if (note)
    bind_text (s, 6, note);
  if (step_done (j, s, err, "renew lease"))
    return -1;
  *renewed = sqlite3_changes (j->db) > 0;
  return 0;
}

int
fct_journal_result (fct_journal_t *j, const fct_msg_t *m, const char *worker, int64_t now_ms,
                    int *outcome, fct_err_t *err)
{
  sqlite3_stmt *s = fct_jq (j, Q_DONE,
                            "UPDATE jobs SET state = 'done', permille = 1000, updated_ms = ?4, "
                            "lease_expires_ms = 0 "
                            "WHERE id = ?1 AND attempt = ?2 AND worker = ?3 AND state = 'leased'",
                            err);
  if (!s)
    return -1;
  bind_text (s, 1, m->job);
  sqlite3_bind_int64 (s, 2, m->attempt);
  bind_text (s, 3, worker);
  sqlite3_bind_int64 (s, 4, now_ms);
  if (step_done (j, s, err, "store result"))
    return -1;
  if (sqlite3_changes (j->db) == 1)
    {
      s = fct_jq (j, Q_RESULT_INS,
                  "INSERT INTO results (job, attempt, worker, report, stored_ms) "
                  "VALUES (?1, ?2, ?3, ?4, ?5)",
                  err);
      if (!s)
        return -1;
      bind_text (s, 1, m->job);
      sqlite3_bind_int64 (s, 2, m->attempt);
      bind_text (s, 3, worker);
      sqlite3_bind_text (s, 4, m->json_len ? m->json : "{}", m->json_len ? (int)m->json_len : 2,
                         SQLITE_TRANSIENT);
      sqlite3_bind_int64 (s, 5, now_ms);
      if (step_done (j, s, err, "insert result")
          || insert_files (j, m->job, 1, m->entries, m->nentries, err)
          || event (j, m->job, "done", m->attempt, worker, "", now_ms, err))
        return -1;
      *outcome = FCT_OUTCOME_STORED;
      return 0;
    }
  /* Not stored: a duplicate of a done job, or stale. */
  s = fct_jq (j, Q_DUP,
              "UPDATE jobs SET duplicates = duplicates + 1 WHERE id = ?1 AND state = 'done'", err);
  if (!s)
    return -1;
  bind_text (s, 1, m->job);
  if (step_done (j, s, err, "count duplicate"))
    return -1;
  bool dup = sqlite3_changes (j->db) > 0;
  *outcome = dup ? FCT_OUTCOME_DUPLICATE : FCT_OUTCOME_STALE;
  char text[64];
  snprintf (text, sizeof text, "attempt %u ignored", m->attempt);
  /* Only jobs we know get an event (a foreign id has no row to refer to). */
  sqlite3_stmt *g = fct_jq (j, Q_JOB_GET, "SELECT digest FROM jobs WHERE id = ?1", err);
  if (!g)
    return -1;
  bind_text (g, 1, m->job);
  int known = sqlite3_step (g) == SQLITE_ROW;
  sqlite3_reset (g);
  if (known
      && event (j, m->job, dup ? "duplicate" : "stale", m->attempt, worker, text, now_ms, err))
    return -1;
  return 0;
}

static int64_t
backoff (fct_journal_t *j, uint32_t failures)
{
  int64_t d = j->policy.backoff_base_ms;
  for (uint32_t k = 1; k < failures && d < j->policy.backoff_max_ms; k++)
    d *= 2;
  if (d > j->policy.backoff_max_ms)
    d = j->policy.backoff_max_ms;
  /* Equal jitter: [d/2, d]. */
  j->rng ^= j->rng << 13;
  j->rng ^= j->rng >> 7;
  j->rng ^= j->rng << 17;
  int64_t half = d / 2;
  return half + (half > 0 ? (int64_t)(j->rng % (uint64_t)(half + 1)) : 0);
}

int
fct_journal_fail (fct_journal_t *j, const char *job, uint32_t attempt, const char *worker,
                  const char *what, const char *code, const char *message, int64_t now_ms,
                  int *outcome, fct_err_t *err)
{
  char reason[FCT_PROTO_TEXT_MAX + 64];
  snprintf (reason, sizeof reason, "%s%s%s", code && code[0] ? code : "",
            code && code[0] ? ": " : "", message ? message : "");
  sqlite3_stmt *s = fct_jq (j, Q_FAIL_HOLD,
                            "SELECT failures, max_attempts, worker FROM jobs WHERE id = ?1 "
                            "AND attempt = ?2 AND (?3 = '' OR worker = ?3) AND state = 'leased'",
                            err);
  if (!s)
    return -1;
  bind_text (s, 1, job);
  sqlite3_bind_int64 (s, 2, attempt);
  bind_text (s, 3, worker ? worker : "");
  int rc = step_row (j, s, err, "read job for failure");
  if (rc < 0)
    return -1;
  if (rc == 0)
    {
      *outcome = FCT_OUTCOME_STALE;
      return 0;
    }
  uint32_t failures = (uint32_t)sqlite3_column_int64 (s, 0) + 1;
  uint32_t max_attempts = (uint32_t)sqlite3_column_int64 (s, 1);
  char holder[FCT_PROTO_ID_MAX + 1];
  copy_col (s, 2, holder, sizeof holder);
  sqlite3_reset (s);
  bool hold = failures >= max_attempts;
  int64_t not_before = hold ? 0 : now_ms + backoff (j, failures);
  s = fct_jq (j, Q_FAIL_QUEUE,
              "UPDATE jobs SET state = ?3, failures = ?4, reason = ?5, not_before_ms = ?6, "
              "lease_expires_ms = 0, updated_ms = ?7 "
              "WHERE id = ?1 AND attempt = ?2 AND state = 'leased'",
              err);
  if (!s)
    return -1;
  bind_text (s, 1, job);
  sqlite3_bind_int64 (s, 2, attempt);
  bind_text (s, 3, hold ? "held" : "queued");
  sqlite3_bind_int64 (s, 4, failures);
  bind_text (s, 5, reason);
  sqlite3_bind_int64 (s, 6, not_before);
  sqlite3_bind_int64 (s, 7, now_ms);
  if (step_done (j, s, err, hold ? "hold job" : "requeue job"))
    return -1;
  *outcome = hold ? FCT_OUTCOME_HELD : FCT_OUTCOME_REQUEUED;
  if (event (j, job, what, attempt, holder, reason, now_ms, err))
    return -1;
  if (hold)
    {
      char text[FCT_PROTO_TEXT_MAX + 128];
      snprintf (text, sizeof text, "after %u failed attempts: %s", failures, reason);
      return event (j, job, "held", attempt, holder, text, now_ms, err);
    }
  char text[64];
  snprintf (text, sizeof text, "retry in %lld ms", (long long)(not_before - now_ms));
  return event (j, job, "requeued", attempt, holder, text, now_ms, err);
}

int
fct_journal_release (fct_journal_t *j, const char *job, uint32_t attempt, const char *worker,
                     const char *reason, int64_t now_ms, int *outcome, fct_err_t *err)
{
  sqlite3_stmt *s = fct_jq (j, Q_RELEASE,
                            "UPDATE jobs SET state = 'queued', not_before_ms = 0, "
                            "lease_expires_ms = 0, updated_ms = ?4 "
                            "WHERE id = ?1 AND attempt = ?2 AND worker = ?3 AND state = 'leased'",
                            err);
  if (!s)
    return -1;
  bind_text (s, 1, job);
  sqlite3_bind_int64 (s, 2, attempt);
  bind_text (s, 3, worker);
  sqlite3_bind_int64 (s, 4, now_ms);
  if (step_done (j, s, err, "release job"))
    return -1;
  if (sqlite3_changes (j->db) == 0)
    {
      *outcome = FCT_OUTCOME_STALE;
      return 0;
    }
  *outcome = FCT_OUTCOME_REQUEUED;
  return event (j, job, "released", attempt, worker, reason, now_ms, err);
}

/* Collects (job, attempt, worker) rows of a prepared statement. */
static int
collect_leases (fct_journal_t *j, sqlite3_stmt *s, fct_journal_lease_t **out, size_t *n,
                fct_err_t *err)
{
  *out = NULL;
  *n = 0;
  size_t cap = 0;
  int rc;
  while ((rc = sqlite3_step (s)) == SQLITE_ROW)
    {
      if (*n == cap)
        {
          size_t ncap = cap ? cap * 2 : 16;
          fct_journal_lease_t *p = realloc (*out, ncap * sizeof *p);
          if (!p)
            {
              sqlite3_reset (s);
              free (*out);
              *out = NULL;
              *n = 0;
              return fct_err_set (err, FCT_ENOMEM, "no memory for a lease list");
            }
          *out = p;
          cap = ncap;
        }
      fct_journal_lease_t *l = &(*out)[(*n)++];
      copy_col (s, 0, l->job, sizeof l->job);
      l->attempt = (uint32_t)sqlite3_column_int64 (s, 1);
      copy_col (s, 2, l->worker, sizeof l->worker);
    }
  sqlite3_reset (s);
  if (rc != SQLITE_DONE)
    {
      free (*out);
      *out = NULL;
      *n = 0;
      return fct_jerr (j, err, "list leases");
    }
  return 0;
}

int
fct_journal_expired (fct_journal_t *j, int64_t now_ms, fct_journal_lease_t **out, size_t *n,
                     fct_err_t *err)
{
  sqlite3_stmt *s = fct_jq (j, Q_EXPIRED,
                            "SELECT id, attempt, worker FROM jobs WHERE state = 'leased' "
                            "AND (lease_expires_ms < ?1 OR leased_ms + ?2 < ?1) LIMIT 1000",
                            err);
  if (!s)
    return -1;
  sqlite3_bind_int64 (s, 1, now_ms);
  sqlite3_bind_int64 (s, 2, j->policy.max_run_ms);
  return collect_leases (j, s, out, n, err);
}

int
fct_journal_leased_by (fct_journal_t *j, const char *worker, fct_journal_lease_t **out, size_t *n,
                       fct_err_t *err)
{
  sqlite3_stmt *s = fct_jq (j, Q_LEASED_BY,
                            "SELECT id, attempt, worker FROM jobs WHERE worker = ?1 "
                            "AND state = 'leased'",
                            err);
  if (!s)
    return -1;
  bind_text (s, 1, worker);
  return collect_leases (j, s, out, n, err);
}

int
fct_journal_newest_lease (fct_journal_t *j, const char *worker,
                          const char kinds[][FCT_PROTO_KIND_MAX + 1], size_t nkinds,
                          fct_journal_lease_t *out, bool *found, fct_err_t *err)
{
  *found = false;
  memset (out, 0, sizeof *out);
  char list[KINDS_LIST_MAX];
  size_t len = kinds_list (kinds, nkinds, list);
  sqlite3_stmt *s = fct_jq (j, Q_NEWEST_LEASE,
                            "SELECT id, attempt, worker FROM jobs WHERE worker = ?1 "
                            "AND state = 'leased' AND instr (?2, ',' || kind || ',') > 0 "
                            "ORDER BY leased_ms DESC, seq DESC LIMIT 1",
                            err);
  if (!s)
    return -1;
  bind_text (s, 1, worker);
  sqlite3_bind_text (s, 2, list, (int)len, SQLITE_TRANSIENT);
  int rc = step_row (j, s, err, "find the newest lease");
  if (rc <= 0)
    return rc;
  copy_col (s, 0, out->job, sizeof out->job);
  out->attempt = (uint32_t)sqlite3_column_int64 (s, 1);
  copy_col (s, 2, out->worker, sizeof out->worker);
  sqlite3_reset (s);
  *found = true;
  return 0;
}

/* The WHERE clause of a scope (?1 id, ?2 tile), and whether it matches
 * anything at all (for 404). */
static const char *
scope_where (int scope)
{
  switch (scope)
    {
    case FCT_SCOPE_FARM: return "1";
    case FCT_SCOPE_COLLECTION:
      return "painting IN (SELECT id FROM paintings WHERE collection = ?1)";
    case FCT_SCOPE_PAINTING: return "painting = ?1";
    case FCT_SCOPE_TILE: return "painting = ?1 AND tile = ?2";
    case FCT_SCOPE_JOB: return "id = ?1";
    default: return NULL;
    }
}

int
fct_jscope_exists (fct_journal_t *j, int scope, const char *id, const char *tile, bool *exists,
                   fct_err_t *err)
{
  const char *where = scope_where (scope);
  if (!where)
    return fct_err_set (err, FCT_EINVAL, "scope %d is not one of farm..job", scope);
  char sql[512];
  if (scope == FCT_SCOPE_COLLECTION)
    snprintf (sql, sizeof sql, "SELECT 1 FROM collections WHERE id = ?1");
  else if (scope == FCT_SCOPE_PAINTING)
    snprintf (sql, sizeof sql, "SELECT 1 FROM paintings WHERE id = ?1");
  else
    snprintf (sql, sizeof sql, "SELECT 1 FROM jobs WHERE %s LIMIT 1", where);
  sqlite3_stmt *s = NULL;
  if (sqlite3_prepare_v2 (j->db, sql, -1, &s, NULL) != SQLITE_OK)
    return fct_jerr (j, err, "prepare scope");
  if (scope != FCT_SCOPE_FARM)
    bind_text (s, 1, id);
  if (scope == FCT_SCOPE_TILE)
    bind_text (s, 2, tile);
  int rc = sqlite3_step (s);
  sqlite3_finalize (s);
  if (rc != SQLITE_ROW && rc != SQLITE_DONE)
    return fct_jerr (j, err, "read scope");
  *exists = scope == FCT_SCOPE_FARM || rc == SQLITE_ROW;
  return 0;
}

/* Prepares "<head> WHERE <scope> <tail>" with the scope's bindings. */
static sqlite3_stmt *
scoped (fct_journal_t *j, const char *head, int scope, const char *tail, const char *id,
        const char *tile, fct_err_t *err)
{
  char sql[1024];
  snprintf (sql, sizeof sql, "%s WHERE (%s) %s", head, scope_where (scope), tail);
  sqlite3_stmt *s = NULL;
  if (sqlite3_prepare_v2 (j->db, sql, -1, &s, NULL) != SQLITE_OK)
    {
      fct_jerr (j, err, "prepare");
      return NULL;
    }
  if (scope != FCT_SCOPE_FARM)
    bind_text (s, 1, id);
  if (scope == FCT_SCOPE_TILE)
    bind_text (s, 2, tile);
  return s;
}

/* 1 with *status 404 when the target of a verb does not exist, 0 when it
 * does, -1 on error. */
static int
scope_missing (fct_journal_t *j, int scope, const char *id, const char *tile, int *status,
               fct_err_t *err)
{
  bool exists;
  if (fct_jscope_exists (j, scope, id, tile, &exists, err))
    return -1;
  if (exists)
    return 0;
  *status = 404;
  return 1;
}

int
fct_journal_cancel (fct_journal_t *j, int scope, const char *id, const char *tile, int64_t now_ms,
                    int *status, size_t *changed, fct_journal_lease_t **aborted, size_t *naborted,
                    fct_err_t *err)
{
  *changed = 0;
  *aborted = NULL;
  *naborted = 0;
  int missing = scope_missing (j, scope, id, tile, status, err);
  if (missing)
    return missing < 0 ? -1 : 0;
  sqlite3_stmt *s = scoped (j, "SELECT id, attempt, worker FROM jobs", scope,
                            "AND state = 'leased'", id, tile, err);
  if (!s)
    return -1;
  int rc = collect_leases (j, s, aborted, naborted, err);
  sqlite3_finalize (s);
  if (rc)
    return -1;
  /* Events first (they need the rows still in their old state). */
  char sql[1024];
  snprintf (sql, sizeof sql,
            "INSERT INTO events (t_ms, job, what, attempt, worker, text) "
            "SELECT ?3, id, 'canceled', attempt, worker, 'canceled by request' FROM jobs "
            "WHERE (%s) AND state IN ('queued','leased','held')",
            scope_where (scope));
  sqlite3_stmt *e = NULL;
  if (sqlite3_prepare_v2 (j->db, sql, -1, &e, NULL) != SQLITE_OK)
    goto fail;
  if (scope != FCT_SCOPE_FARM)
    bind_text (e, 1, id);
  if (scope == FCT_SCOPE_TILE)
    bind_text (e, 2, tile);
  sqlite3_bind_int64 (e, 3, now_ms);
  rc = sqlite3_step (e);
  sqlite3_finalize (e);
  if (rc != SQLITE_DONE)
    goto fail;
  s = scoped (j, "UPDATE jobs SET state = 'canceled', lease_expires_ms = 0, updated_ms = ?3", scope,
              "AND state IN ('queued','leased','held')", id, tile, err);
  if (!s)
    goto fail_noerr;
  sqlite3_bind_int64 (s, 3, now_ms);
  rc = sqlite3_step (s);
  sqlite3_finalize (s);
  if (rc != SQLITE_DONE)
    goto fail;
  *changed = (size_t)sqlite3_changes (j->db);
  *status = 200;
  return 0;
fail:
  fct_jerr (j, err, "cancel");
fail_noerr:
  free (*aborted);
  *aborted = NULL;
  *naborted = 0;
  return -1;
}

int
fct_journal_retry (fct_journal_t *j, int scope, const char *id, const char *tile, int64_t now_ms,
                   int *status, size_t *changed, fct_err_t *err)
{
  *changed = 0;
  int missing = scope_missing (j, scope, id, tile, status, err);
  if (missing)
    return missing < 0 ? -1 : 0;
  if (scope == FCT_SCOPE_JOB)
    {
      sqlite3_stmt *g = NULL;
      if (sqlite3_prepare_v2 (j->db, "SELECT state FROM jobs WHERE id = ?1", -1, &g, NULL)
          != SQLITE_OK)
        return fct_jerr (j, err, "prepare");
      bind_text (g, 1, id);
      bool done = sqlite3_step (g) == SQLITE_ROW
                  && strcmp ((const char *)sqlite3_column_text (g, 0), "done") == 0;
      sqlite3_finalize (g);
      if (done)
        {
          *status = 409;
          return 0;
        }
    }
  char sql[1024];
  snprintf (sql, sizeof sql,
            "INSERT INTO events (t_ms, job, what, attempt, worker, text) "
            "SELECT ?3, id, 'retried', attempt, '', 'retry by request' FROM jobs "
            "WHERE (%s) AND state IN ('held','canceled')",
            scope_where (scope));
  sqlite3_stmt *e = NULL;
  if (sqlite3_prepare_v2 (j->db, sql, -1, &e, NULL) != SQLITE_OK)
    return fct_jerr (j, err, "prepare");
  if (scope != FCT_SCOPE_FARM)
    bind_text (e, 1, id);
  if (scope == FCT_SCOPE_TILE)
    bind_text (e, 2, tile);
  sqlite3_bind_int64 (e, 3, now_ms);
  int rc = sqlite3_step (e);
  sqlite3_finalize (e);
  if (rc != SQLITE_DONE)
    return fct_jerr (j, err, "retry events");
  sqlite3_stmt *s = scoped (j,
                            "UPDATE jobs SET state = 'queued', failures = 0, not_before_ms = 0, "
                            "reason = '', worker = '', updated_ms = ?3",
                            scope, "AND state IN ('held','canceled')", id, tile, err);
  if (!s)
    return -1;
  sqlite3_bind_int64 (s, 3, now_ms);
  rc = sqlite3_step (s);
  sqlite3_finalize (s);
  if (rc != SQLITE_DONE)
    return fct_jerr (j, err, "retry");
  *changed = (size_t)sqlite3_changes (j->db);
  *status = 200;
  return 0;
}

/* Runs "<head> WHERE <scope> <tail>"; *changes (may be NULL) gets the
 * rows changed. */
static int
scoped_exec (fct_journal_t *j, const char *head, int scope, const char *tail, const char *id,
             const char *tile, size_t *changes, fct_err_t *err)
{
  sqlite3_stmt *s = scoped (j, head, scope, tail, id, tile, err);
  if (!s)
    return -1;
  int rc = sqlite3_step (s);
  sqlite3_finalize (s);
  if (rc != SQLITE_DONE && rc != SQLITE_ROW)
    return fct_jerr (j, err, "forget");
  if (changes)
    *changes = (size_t)sqlite3_changes (j->db);
  return 0;
}

/* Runs sql with ?1 = id; *changes (may be NULL) gets the rows changed. */
static int
delete_by_id (fct_journal_t *j, const char *sql, const char *id, size_t *changes, fct_err_t *err)
{
  sqlite3_stmt *s = NULL;
  if (sqlite3_prepare_v2 (j->db, sql, -1, &s, NULL) != SQLITE_OK)
    return fct_jerr (j, err, "prepare forget");
  bind_text (s, 1, id);
  int rc = sqlite3_step (s);
  sqlite3_finalize (s);
  if (rc != SQLITE_DONE)
    return fct_jerr (j, err, "forget");
  if (changes)
    *changes = (size_t)sqlite3_changes (j->db);
  return 0;
}

/* Runs sql (one column of digests) into *shas (FCT_SHA_LEN bytes each;
 * caller frees), *nshas. */
static int
collect_shas (fct_journal_t *j, const char *sql, uint8_t **shas, size_t *nshas, fct_err_t *err)
{
  *shas = NULL;
  *nshas = 0;
  sqlite3_stmt *s = NULL;
  if (sqlite3_prepare_v2 (j->db, sql, -1, &s, NULL) != SQLITE_OK)
    return fct_jerr (j, err, "prepare blob list");
  size_t cap = 0;
  int rc;
  while ((rc = sqlite3_step (s)) == SQLITE_ROW)
    {
      if (sqlite3_column_bytes (s, 0) != FCT_SHA_LEN)
        continue;
      if (*nshas == cap)
        {
          size_t ncap = cap ? cap * 2 : 64;
          uint8_t *n = realloc (*shas, ncap * FCT_SHA_LEN);
          if (!n)
            {
              rc = SQLITE_NOMEM;
              break;
            }
          *shas = n;
          cap = ncap;
        }
      memcpy (*shas + *nshas * FCT_SHA_LEN, sqlite3_column_blob (s, 0), FCT_SHA_LEN);
      (*nshas)++;
    }
  sqlite3_finalize (s);
  if (rc != SQLITE_DONE)
    {
      free (*shas);
      *shas = NULL;
      *nshas = 0;
      return rc == SQLITE_NOMEM ? fct_err_set (err, FCT_ENOMEM, "no memory for the blob list")
                                : fct_jerr (j, err, "blob list");
    }
  return 0;
}

int
fct_journal_forget (fct_journal_t *j, int scope, const char *id, const char *tile, int *status,
                    size_t *changed, size_t *paintings, size_t *busy, uint8_t **shas, size_t *nshas,
                    fct_err_t *err)
{
  *changed = *paintings = *busy = *nshas = 0;
  *shas = NULL;
  int missing = scope_missing (j, scope, id, tile, status, err);
  if (missing)
    return missing < 0 ? -1 : 0;
  *status = 200;
  if (scope == FCT_SCOPE_FARM)
    return 0;
  sqlite3_stmt *s = scoped (j, "SELECT count(*) FROM jobs", scope,
                            "AND state IN ('queued','leased')", id, tile, err);
  if (!s)
    return -1;
  int rc = sqlite3_step (s);
  *busy = rc == SQLITE_ROW ? (size_t)sqlite3_column_int64 (s, 0) : 0;
  sqlite3_finalize (s);
  if (rc != SQLITE_ROW)
    return fct_jerr (j, err, "forget");
  if (*busy)
    {
      *status = 409;
      return 0;
    }
  /* The blobs the jobs list, kept aside while their rows go. */
  if (exec (j,
            "CREATE TEMP TABLE IF NOT EXISTS forget_sha (sha BLOB PRIMARY KEY) WITHOUT ROWID;"
            "DELETE FROM forget_sha;",
            err))
    return -1;
  /* "<head> (SELECT id FROM jobs WHERE <scope>)"; the last step, the
   * jobs themselves, "DELETE FROM jobs WHERE <scope>". */
  static const char *const STEPS[]
      = { "INSERT OR IGNORE INTO forget_sha SELECT sha FROM files WHERE job IN",
          "DELETE FROM events WHERE job IN", "DELETE FROM results WHERE job IN",
          "DELETE FROM files WHERE job IN" };
  for (size_t i = 0; i < sizeof STEPS / sizeof STEPS[0]; i++)
    {
      char head[160];
      snprintf (head, sizeof head, "%s (SELECT id FROM jobs", STEPS[i]);
      if (scoped_exec (j, head, scope, ")", id, tile, NULL, err))
        return -1;
    }
  if (scoped_exec (j, "DELETE FROM jobs", scope, "", id, tile, changed, err))
    return -1;
  /* The records: a painting's, or a collection's and its paintings'. */
  if (scope == FCT_SCOPE_PAINTING
      && delete_by_id (j, "DELETE FROM paintings WHERE id = ?1", id, paintings, err))
    return -1;
  if (scope == FCT_SCOPE_COLLECTION
      && (delete_by_id (j, "DELETE FROM paintings WHERE collection = ?1", id, paintings, err)
          || delete_by_id (j, "DELETE FROM collections WHERE id = ?1", id, NULL, err)))
    return -1;
  return collect_shas (j, "SELECT sha FROM forget_sha WHERE sha NOT IN (SELECT sha FROM files)",
                       shas, nshas, err);
}

int
fct_journal_done_inputs (fct_journal_t *j, uint8_t **shas, size_t *nshas, fct_err_t *err)
{
  return collect_shas (j,
                       "SELECT DISTINCT f.sha FROM files f JOIN jobs jb ON jb.id = f.job "
                       "WHERE f.role = 0 AND jb.state = 'done' AND f.sha NOT IN "
                       "(SELECT g.sha FROM files g JOIN jobs k ON k.id = g.job "
                       "WHERE g.role = 1 OR k.state != 'done')",
                       shas, nshas, err);
}

int
fct_journal_blob_listed (fct_journal_t *j, const uint8_t sha[FCT_SHA_LEN], bool *listed,
                         fct_err_t *err)
{
  sqlite3_stmt *s = fct_jq (j, Q_BLOB_LISTED, "SELECT 1 FROM files WHERE sha = ?1 LIMIT 1", err);
  if (!s)
    return -1;
  sqlite3_bind_blob (s, 1, sha, FCT_SHA_LEN, SQLITE_STATIC);
  int rc = sqlite3_step (s);
  sqlite3_reset (s);
  if (rc != SQLITE_ROW && rc != SQLITE_DONE)
    return fct_jerr (j, err, "blob lookup");
  *listed = rc == SQLITE_ROW;
  return 0;
}

int
fct_journal_next_ready (fct_journal_t *j, int64_t *when_ms, fct_err_t *err)
{
  sqlite3_stmt *s = fct_jq (j, Q_NEXT_READY,
                            "SELECT min (not_before_ms) FROM jobs WHERE state = 'queued'", err);
  if (!s)
    return -1;
  int rc = sqlite3_step (s);
  *when_ms = INT64_MAX;
  if (rc == SQLITE_ROW && sqlite3_column_type (s, 0) != SQLITE_NULL)
    *when_ms = sqlite3_column_int64 (s, 0);
  sqlite3_reset (s);
  if (rc != SQLITE_ROW)
    return fct_jerr (j, err, "next ready");
  return 0;
}

int
fct_journal_counts (fct_journal_t *j, fct_journal_counts_t *c, fct_err_t *err)
{
  memset (c, 0, sizeof *c);
  sqlite3_stmt *s = fct_jq (j, Q_COUNTS, "SELECT state, count (*) FROM jobs GROUP BY state", err);
  if (!s)
    return -1;
  int rc;
  while ((rc = sqlite3_step (s)) == SQLITE_ROW)
    {
      const char *st = (const char *)sqlite3_column_text (s, 0);
      uint64_t n = (uint64_t)sqlite3_column_int64 (s, 1);
      if (!strcmp (st, "queued"))
        c->queued = n;
      else if (!strcmp (st, "leased"))
        c->leased = n;
      else if (!strcmp (st, "done"))
        c->done = n;
      else if (!strcmp (st, "held"))
        c->held = n;
      else if (!strcmp (st, "canceled"))
        c->canceled = n;
    }
  sqlite3_reset (s);
  if (rc != SQLITE_DONE)
    return fct_jerr (j, err, "count jobs");
  s = fct_jq (j, Q_DUPSUM, "SELECT coalesce (sum (duplicates), 0) FROM jobs", err);
  if (!s)
    return -1;
  if (sqlite3_step (s) == SQLITE_ROW)
    c->duplicates = (uint64_t)sqlite3_column_int64 (s, 0);
  sqlite3_reset (s);
  return 0;
}

int
fct_journal_check (fct_journal_t *j, fct_err_t *err)
{
  sqlite3_stmt *s = NULL;
  if (sqlite3_prepare_v2 (j->db, "PRAGMA integrity_check", -1, &s, NULL) != SQLITE_OK)
    return fct_jerr (j, err, "integrity check");
  int rc = sqlite3_step (s);
  char first[256] = "";
  if (rc == SQLITE_ROW)
    copy_col (s, 0, first, sizeof first);
  sqlite3_finalize (s);
  if (rc != SQLITE_ROW || strcmp (first, "ok") != 0)
    return fct_err_set (err, FCT_EFORMAT, "%s: integrity check failed: %s", j->path,
                        first[0] ? first : sqlite3_errmsg (j->db));
  return 0;
}
