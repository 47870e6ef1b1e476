/* journal_status.c: the status documents of docs/protocol.md §8, read from
 * the journal (facture/journal.h, fct_journal_status).
 *
 * The dashboard and `facture status/watch/fetch` read the durable journal,
 * not an in-memory event stream, so history survives restarts.  Every list
 * is capped at FCT_JOURNAL_LIST_MAX entries with "truncated": true, so a
 * reply never exceeds the REPLY body limit whatever the collection size
 * (10 000 job rows of ~200 bytes = 2 MB < 8 MiB).
 */
#include "journal_priv.h"

#include <stdio.h>
#include <string.h>

#include "facture/proto.h"

#define EVENTS_MAX 50

static void
col_string (fct_jw_t *w, const char *key, sqlite3_stmt *s, int col)
{
  const unsigned char *t = sqlite3_column_text (s, col);
  fct_jw_key (w, key);
  fct_jw_string (w, t ? (const char *)t : "");
}

static void
col_int (fct_jw_t *w, const char *key, sqlite3_stmt *s, int col)
{
  fct_jw_key (w, key);
  fct_jw_int (w, sqlite3_column_int64 (s, col));
}

/* "jobs": {"queued": n, ...} over a WHERE clause with ?1/?2. */
static int
counts (fct_journal_t *j, fct_jw_t *w, const char *where, const char *id, const char *tile,
        fct_err_t *err)
{
  char sql[512];
  snprintf (sql, sizeof sql, "SELECT state, count (*) FROM jobs WHERE %s GROUP BY state", where);
  sqlite3_stmt *s = fct_jq_text (j, sql, err);
  if (!s)
    return -1;
  if (sqlite3_bind_parameter_count (s) >= 1)
    sqlite3_bind_text (s, 1, id, -1, SQLITE_TRANSIENT);
  if (sqlite3_bind_parameter_count (s) >= 2)
    sqlite3_bind_text (s, 2, tile, -1, SQLITE_TRANSIENT);
  long long n[5] = { 0 };
  static const char *const NAMES[5] = { "queued", "leased", "done", "held", "canceled" };
  int rc;
  while ((rc = sqlite3_step (s)) == SQLITE_ROW)
    {
      const char *st = (const char *)sqlite3_column_text (s, 0);
      for (int k = 0; k < 5; k++)
        if (st && !strcmp (st, NAMES[k]))
          n[k] = sqlite3_column_int64 (s, 1);
    }
  fct_jq_release (j, s);
  if (rc != SQLITE_DONE)
    return fct_jerr (j, err, "count jobs");
  fct_jw_key (w, "jobs");
  fct_jw_object_begin (w);
  long long total = 0;
  for (int k = 0; k < 5; k++)
    {
      fct_jw_key (w, NAMES[k]);
      fct_jw_int (w, n[k]);
      total += n[k];
    }
  fct_jw_key (w, "total");
  fct_jw_int (w, total);
  fct_jw_object_end (w);
  return 0;
}

/* "store_bytes": the bytes of the distinct blobs the painting's jobs list
 * (inputs and outputs): what `facture forget` of it frees at most (a blob
 * another painting lists stays).  Painting scope only: it reads every file
 * row of the painting. */
static int
store_bytes (fct_journal_t *j, fct_jw_t *w, const char *painting, fct_err_t *err)
{
  sqlite3_stmt *s = fct_jq_text (j,
                                 "SELECT coalesce (sum (size), 0) FROM (SELECT sha, max (size) AS "
                                 "size FROM files WHERE job IN (SELECT id FROM jobs WHERE "
                                 "painting = ?1) GROUP BY sha)",
                                 err);
  if (!s)
    return -1;
  sqlite3_bind_text (s, 1, painting, -1, SQLITE_TRANSIENT);
  int rc = sqlite3_step (s);
  if (rc == SQLITE_ROW)
    {
      fct_jw_key (w, "store_bytes");
      fct_jw_int (w, sqlite3_column_int64 (s, 0));
    }
  fct_jq_release (j, s);
  return rc == SQLITE_ROW ? 0 : fct_jerr (j, err, "store bytes");
}

static int
paintings (fct_journal_t *j, fct_jw_t *w, const char *where, const char *id, fct_err_t *err)
{
  char sql[1024];
  snprintf (sql, sizeof sql,
            "SELECT p.id, coalesce (p.collection, ''), p.priority, p.tiles_expected, p.info, "
            "(SELECT count (*) FROM jobs WHERE painting = p.id), "
            "(SELECT count (*) FROM jobs WHERE painting = p.id AND state = 'done'), "
            "(SELECT count (*) FROM jobs WHERE painting = p.id AND state = 'held'), "
            "(SELECT count (*) FROM jobs WHERE painting = p.id AND state = 'leased'), "
            "(SELECT count (*) FROM jobs WHERE painting = p.id AND state = 'canceled'), "
            "(SELECT count (*) FROM jobs WHERE painting = p.id AND state = 'done' "
            " AND kind = 'fit_tile') "
            "FROM paintings p WHERE %s ORDER BY p.priority DESC, p.id LIMIT %d",
            where, FCT_JOURNAL_LIST_MAX + 1);
  sqlite3_stmt *s = fct_jq_text (j, sql, err);
  if (!s)
    return -1;
  if (sqlite3_bind_parameter_count (s) >= 1)
    sqlite3_bind_text (s, 1, id, -1, SQLITE_TRANSIENT);
  fct_jw_key (w, "paintings");
  fct_jw_array_begin (w);
  int rc, count = 0;
  while ((rc = sqlite3_step (s)) == SQLITE_ROW && count < FCT_JOURNAL_LIST_MAX)
    {
      count++;
      fct_jw_object_begin (w);
      col_string (w, "painting", s, 0);
      col_string (w, "collection", s, 1);
      col_int (w, "priority", s, 2);
      col_int (w, "tiles_expected", s, 3);
      col_string (w, "info", s, 4);
      col_int (w, "total", s, 5);
      col_int (w, "done", s, 6);
      col_int (w, "held", s, 7);
      col_int (w, "leased", s, 8);
      col_int (w, "canceled", s, 9);
      col_int (w, "tiles_done", s, 10);
      /* Every declared tile fitted: the painting stages may start. */
      fct_jw_key (w, "tiles_complete");
      fct_jw_bool (w, sqlite3_column_int64 (s, 3) > 0
                          && sqlite3_column_int64 (s, 10) >= sqlite3_column_int64 (s, 3));
      fct_jw_object_end (w);
    }
  bool truncated = rc == SQLITE_ROW;
  fct_jq_release (j, s);
  if (rc != SQLITE_DONE && rc != SQLITE_ROW)
    return fct_jerr (j, err, "list paintings");
  fct_jw_array_end (w);
  if (truncated)
    {
      fct_jw_key (w, "paintings_truncated");
      fct_jw_bool (w, true);
    }
  return 0;
}

static int
files (fct_journal_t *j, fct_jw_t *w, const char *key, const char *job, int role, fct_err_t *err)
{
  sqlite3_stmt *s = fct_jq_text (j,
                                 "SELECT name, size, sha FROM files WHERE job = ?1 AND role = ?2 "
                                 "ORDER BY name",
                                 err);
  if (!s)
    return -1;
  sqlite3_bind_text (s, 1, job, -1, SQLITE_TRANSIENT);
  sqlite3_bind_int (s, 2, role);
  fct_jw_key (w, key);
  fct_jw_array_begin (w);
  int rc;
  while ((rc = sqlite3_step (s)) == SQLITE_ROW)
    {
      fct_jw_object_begin (w);
      col_string (w, "name", s, 0);
      col_int (w, "size", s, 1);
      char hex[2 * FCT_SHA_LEN + 1] = "";
      if (sqlite3_column_bytes (s, 2) == FCT_SHA_LEN)
        fct_proto_hex (sqlite3_column_blob (s, 2), hex);
      fct_jw_key (w, "sha256");
      fct_jw_string (w, hex);
      fct_jw_object_end (w);
    }
  fct_jq_release (j, s);
  fct_jw_array_end (w);
  if (rc != SQLITE_DONE)
    return fct_jerr (j, err, "list files");
  return 0;
}

#define JOB_COLS                                                                                   \
  "j.id, j.kind, coalesce (p.collection, ''), j.painting, j.tile, j.state, j.attempt, "            \
  "j.failures, j.max_attempts, j.reason, j.worker, j.lease_expires_ms, j.not_before_ms, "          \
  "j.permille, j.note, j.duplicates, j.priority"

/* One job as an object; detail adds files, report and events. */
static int
job_object (fct_journal_t *j, fct_jw_t *w, sqlite3_stmt *s, int64_t now, bool detail,
            fct_err_t *err)
{
  fct_jw_object_begin (w);
  col_string (w, "id", s, 0);
  col_string (w, "kind", s, 1);
  col_string (w, "collection", s, 2);
  col_string (w, "painting", s, 3);
  col_string (w, "tile", s, 4);
  col_string (w, "state", s, 5);
  col_int (w, "attempt", s, 6);
  col_int (w, "failures", s, 7);
  col_int (w, "max_attempts", s, 8);
  col_string (w, "reason", s, 9);
  col_string (w, "worker", s, 10);
  const char *state = (const char *)sqlite3_column_text (s, 5);
  int64_t lease = sqlite3_column_int64 (s, 11), nb = sqlite3_column_int64 (s, 12);
  fct_jw_key (w, "lease_left_ms");
  fct_jw_int (w, state && !strcmp (state, "leased") && lease > now ? lease - now : 0);
  fct_jw_key (w, "not_before_ms");
  fct_jw_int (w, state && !strcmp (state, "queued") && nb > now ? nb - now : 0);
  col_int (w, "permille", s, 13);
  col_string (w, "note", s, 14);
  col_int (w, "duplicates", s, 15);
  col_int (w, "priority", s, 16);
  if (detail)
    {
      char id[FCT_PROTO_ID_MAX + 1];
      snprintf (id, sizeof id, "%s", (const char *)sqlite3_column_text (s, 0));
      if (files (j, w, "inputs", id, 0, err) || files (j, w, "outputs", id, 1, err))
        return -1;
      sqlite3_stmt *r
          = fct_jq_text (j, "SELECT report, attempt, worker FROM results WHERE job = ?1", err);
      if (!r)
        return -1;
      sqlite3_bind_text (r, 1, id, -1, SQLITE_TRANSIENT);
      if (sqlite3_step (r) == SQLITE_ROW)
        {
          col_string (w, "report", r, 0);
          col_int (w, "result_attempt", r, 1);
          col_string (w, "result_worker", r, 2);
        }
      fct_jq_release (j, r);
      sqlite3_stmt *e
          = fct_jq_text (j,
                         "SELECT t_ms, what, attempt, worker, text FROM (SELECT * FROM events "
                         "WHERE job = ?1 ORDER BY seq DESC LIMIT ?2) ORDER BY seq",
                         err);
      if (!e)
        return -1;
      sqlite3_bind_text (e, 1, id, -1, SQLITE_TRANSIENT);
      sqlite3_bind_int (e, 2, EVENTS_MAX);
      fct_jw_key (w, "events");
      fct_jw_array_begin (w);
      while (sqlite3_step (e) == SQLITE_ROW)
        {
          fct_jw_object_begin (w);
          col_int (w, "t", e, 0);
          col_string (w, "what", e, 1);
          col_int (w, "attempt", e, 2);
          col_string (w, "worker", e, 3);
          col_string (w, "text", e, 4);
          fct_jw_object_end (w);
        }
      fct_jq_release (j, e);
      fct_jw_array_end (w);
    }
  fct_jw_object_end (w);
  return 0;
}

static int
job_list (fct_journal_t *j, fct_jw_t *w, const char *where, const char *id, const char *tile,
          int64_t now, bool detail, fct_err_t *err)
{
  char sql[1024];
  snprintf (sql, sizeof sql,
            "SELECT " JOB_COLS " FROM jobs j JOIN paintings p ON p.id = j.painting WHERE %s "
            "ORDER BY j.seq LIMIT %d",
            where, FCT_JOURNAL_LIST_MAX + 1);
  sqlite3_stmt *s = fct_jq_text (j, sql, err);
  if (!s)
    return -1;
  if (sqlite3_bind_parameter_count (s) >= 1)
    sqlite3_bind_text (s, 1, id, -1, SQLITE_TRANSIENT);
  if (sqlite3_bind_parameter_count (s) >= 2)
    sqlite3_bind_text (s, 2, tile, -1, SQLITE_TRANSIENT);
  fct_jw_key (w, "job_list");
  fct_jw_array_begin (w);
  int rc, count = 0;
  while ((rc = sqlite3_step (s)) == SQLITE_ROW && count < FCT_JOURNAL_LIST_MAX)
    {
      count++;
      if (job_object (j, w, s, now, detail, err))
        {
          fct_jq_release (j, s);
          return -1;
        }
    }
  bool truncated = rc == SQLITE_ROW;
  fct_jq_release (j, s);
  fct_jw_array_end (w);
  if (rc != SQLITE_DONE && rc != SQLITE_ROW)
    return fct_jerr (j, err, "list jobs");
  if (truncated)
    {
      fct_jw_key (w, "truncated");
      fct_jw_bool (w, true);
    }
  return 0;
}

int
fct_journal_status (fct_journal_t *j, int scope, const char *id, const char *tile, int flags,
                    int64_t now_ms, fct_jw_t *w, int *status, fct_err_t *err)
{
  *status = 200;
  switch (scope)
    {
    case FCT_SCOPE_FARM:
      if (counts (j, w, "1", NULL, NULL, err) || paintings (j, w, "1", NULL, err))
        return -1;
      if ((flags & FCT_STATUS_JOBS) && job_list (j, w, "1", NULL, NULL, now_ms, false, err))
        return -1;
      return 0;
    case FCT_SCOPE_COLLECTION:
      {
        bool found;
        if (fct_jscope_exists (j, scope, id, tile, &found, err))
          return -1;
        if (!found)
          {
            *status = 404;
            return 0;
          }
        fct_jw_key (w, "collection");
        fct_jw_string (w, id);
        const char *where = "painting IN (SELECT id FROM paintings WHERE collection = ?1)";
        if (counts (j, w, where, id, NULL, err) || paintings (j, w, "p.collection = ?1", id, err))
          return -1;
        if ((flags & FCT_STATUS_JOBS)
            && job_list (j, w, "p.collection = ?1", id, NULL, now_ms, false, err))
          return -1;
        return 0;
      }
    case FCT_SCOPE_PAINTING:
      {
        bool found;
        if (fct_jscope_exists (j, scope, id, tile, &found, err))
          return -1;
        if (!found)
          {
            *status = 404;
            return 0;
          }
        if (counts (j, w, "painting = ?1", id, NULL, err) || paintings (j, w, "p.id = ?1", id, err)
            || store_bytes (j, w, id, err))
          return -1;
        if ((flags & FCT_STATUS_JOBS)
            && job_list (j, w, "j.painting = ?1", id, NULL, now_ms, false, err))
          return -1;
        return 0;
      }
    case FCT_SCOPE_TILE:
      {
        bool found;
        if (fct_jscope_exists (j, scope, id, tile, &found, err))
          return -1;
        if (!found)
          {
            *status = 404;
            return 0;
          }
        return job_list (j, w, "j.painting = ?1 AND j.tile = ?2", id, tile, now_ms, true, err);
      }
    case FCT_SCOPE_JOB:
      {
        sqlite3_stmt *s
            = fct_jq_text (j,
                           "SELECT " JOB_COLS " FROM jobs j JOIN paintings p ON p.id = j.painting "
                           "WHERE j.id = ?1",
                           err);
        if (!s)
          return -1;
        sqlite3_bind_text (s, 1, id, -1, SQLITE_TRANSIENT);
        int rc = sqlite3_step (s);
        if (rc != SQLITE_ROW)
          {
            fct_jq_release (j, s);
            if (rc != SQLITE_DONE)
              return fct_jerr (j, err, "read job");
            *status = 404;
            return 0;
          }
        fct_jw_key (w, "job");
        rc = job_object (j, w, s, now_ms, true, err);
        fct_jq_release (j, s);
        return rc;
      }
    default:
      return fct_err_set (err, FCT_EINVAL, "status: scope %d is not one of farm..job", scope);
    }
}
