/* test_journal.c: the coordinator's journal (facture/journal.h) on a real
 * SQLite file.
 *
 * Shown: idempotent submission (201, 208, 409); priority order; leases
 * renewed only by their holder; first stored result wins, duplicates and
 * stale results are counted and change nothing; failures back off
 * exponentially inside the equal-jitter window and hold after max_attempts
 * with the worker's message; release is not a failure; cancel and retry;
 * expiry; start-up recovery; a schema of another version is refused; and
 * crash safety: a child commits jobs and reports each commit, is killed
 * with SIGKILL at a random moment, and every reported job is in the
 * reopened journal, which passes PRAGMA integrity_check.
 * Times are simulated (the journal takes now_ms), so the back-off bounds are
 * exact: no tolerance beyond the documented jitter window [d/2, d].
 */
#include <signal.h>
#include <sqlite3.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"
#include "facture/journal.h"
#include "facture/json.h"

static char dir[256];

static void
submit_msg (fct_msg_t *m, const char *job, const char *painting, const char *params, fct_entry_t *e,
            size_t ne)
{
  fct_msg_init (m, FCT_CMD_SUBMIT);
  m->req = 1;
  snprintf (m->job, sizeof m->job, "%s", job);
  snprintf (m->kind, sizeof m->kind, "noop");
  snprintf (m->collection, sizeof m->collection, "coll");
  snprintf (m->painting, sizeof m->painting, "%s", painting);
  snprintf (m->tile, sizeof m->tile, "r00_c00");
  m->json = params;
  m->json_len = strlen (params);
  m->entries = e;
  m->nentries = ne;
}

static int
submit (fct_journal_t *j, const char *job, const char *painting, const char *params, int64_t now)
{
  fct_msg_t m;
  fct_entry_t e[2] = { { "a.jpg", 10, { 1 } }, { "b.jpg", 20, { 2 } } };
  submit_msg (&m, job, painting, params, e, 2);
  int status = 0;
  char note[256];
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_begin (j, &err) == 0);
  REQUIRE (fct_journal_submit (j, &m, now, &status, note, sizeof note, &err) == 0);
  REQUIRE (fct_journal_commit (j, &err) == 0);
  return status;
}

static const char KINDS[2][FCT_PROTO_KIND_MAX + 1] = { "noop", "fit_tile" };

static bool
lease (fct_journal_t *j, const char *worker, int64_t now, fct_journal_job_t *job)
{
  bool found = false;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_lease (j, KINDS, 2, worker, now, job, &found, &err) == 0);
  return found;
}

static int
result (fct_journal_t *j, const char *job, uint32_t attempt, const char *worker, int64_t now)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_RESULT);
  snprintf (m.job, sizeof m.job, "%s", job);
  m.attempt = attempt;
  m.json = "{\"seconds\": 1}";
  m.json_len = strlen (m.json);
  fct_entry_t out = { "report.json", 5, { 9 } };
  m.entries = &out;
  m.nentries = 1;
  int outcome = -1;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_result (j, &m, worker, now, &outcome, &err) == 0);
  return outcome;
}

static int
fail (fct_journal_t *j, const char *job, uint32_t attempt, const char *worker, int64_t now)
{
  int outcome = -1;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_fail (j, job, attempt, worker, "failed", "format",
                             "img_042.jpg: truncated JPEG", now, &outcome, &err)
           == 0);
  return outcome;
}

/* Reads a job's status document and returns the value of a string member. */
static void
job_field (fct_journal_t *j, const char *job, const char *key, char *out, size_t cap)
{
  fct_jw_t w;
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  int status;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_status (j, FCT_SCOPE_JOB, job, "", 0, 0, &w, &status, &err) == 0);
  fct_jw_object_end (&w);
  REQUIRE (status == 200 && !w.failed);
  fct_json_t *root = NULL;
  REQUIRE (fct_json_parse (w.buf, w.len, NULL, "status", &root, &err) == 0);
  const fct_json_t *o = fct_json_get (fct_json_get (root, "job"), key);
  if (fct_json_type (o) == FCT_JSON_NUMBER)
    snprintf (out, cap, "%.0f", fct_json_number (o, -1));
  else
    snprintf (out, cap, "%s", fct_json_string (o, "?"));
  fct_json_free (&root);
  fct_jw_free (&w);
}

static void
test_lifecycle (void)
{
  char path[512];
  snprintf (path, sizeof path, "%s/j1.db", dir);
  fct_journal_policy_t pol;
  fct_journal_policy_default (&pol);
  pol.max_attempts = 3;
  pol.backoff_base_ms = 1000;
  pol.backoff_max_ms = 60000;
  pol.lease_ms = 5000;
  fct_journal_t *j = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_open (path, &pol, &j, &err) == 0);
  int64_t t = 1000000;

  /* Idempotent submission. */
  CHECK (submit (j, "A", "P1", "{}", t) == 201);
  CHECK (submit (j, "A", "P1", "{}", t) == 208);
  CHECK (submit (j, "A", "P1", "{\"x\": 1}", t) == 409);
  CHECK (submit (j, "B", "P2", "{}", t) == 201);
  /* P2 in another collection than the one it has: conflict. */
  {
    fct_msg_t m;
    submit_msg (&m, "C", "P2", "{}", NULL, 0);
    snprintf (m.collection, sizeof m.collection, "other");
    int status;
    char note[256];
    REQUIRE (fct_journal_begin (j, &err) == 0);
    REQUIRE (fct_journal_submit (j, &m, t, &status, note, sizeof note, &err) == 0);
    REQUIRE (fct_journal_commit (j, &err) == 0);
    CHECK (status == 409 && strstr (note, "belongs to collection coll"));
  }
  /* Priority: P2 (declared 9) before P1 (5) although B came later. */
  {
    fct_msg_t d;
    fct_msg_init (&d, FCT_CMD_DECLARE);
    snprintf (d.collection, sizeof d.collection, "coll");
    snprintf (d.painting, sizeof d.painting, "P2");
    d.priority = 9;
    d.tiles_expected = 1;
    int status;
    char note[256];
    REQUIRE (fct_journal_begin (j, &err) == 0);
    REQUIRE (fct_journal_declare (j, &d, t, &status, note, sizeof note, &err) == 0);
    REQUIRE (fct_journal_commit (j, &err) == 0);
    CHECK (status == 200);
  }
  fct_journal_job_t job;
  REQUIRE (fct_journal_begin (j, &err) == 0);
  REQUIRE (lease (j, "w1", t, &job));
  CHECK (strcmp (job.msg.job, "B") == 0 && job.msg.attempt == 1 && job.msg.priority == 9);
  CHECK (job.msg.nentries == 2 && strcmp (job.msg.entries[1].name, "b.jpg") == 0
         && job.msg.entries[1].size == 20 && job.msg.entries[1].sha[0] == 2);
  CHECK (strcmp (job.msg.collection, "coll") == 0 && job.msg.lease_ms == 5000);
  fct_journal_job_clear (&job);
  REQUIRE (lease (j, "w2", t, &job));
  CHECK (strcmp (job.msg.job, "A") == 0);
  fct_journal_job_clear (&job);
  CHECK (!lease (j, "w3", t, &job)); /* queue empty */

  /* Renewal by the holder only. */
  bool renewed;
  REQUIRE (fct_journal_renew (j, "A", 1, "w1", t, 0, NULL, &renewed, &err) == 0);
  CHECK (!renewed);
  REQUIRE (fct_journal_renew (j, "A", 1, "w2", t + 100, 500, "half", &renewed, &err) == 0);
  CHECK (renewed);

  /* First result wins; then duplicates; a foreign worker is stale. */
  CHECK (result (j, "B", 1, "w2", t) == FCT_OUTCOME_STALE); /* B is w1's */
  CHECK (result (j, "B", 1, "w1", t) == FCT_OUTCOME_STORED);
  CHECK (result (j, "B", 1, "w1", t) == FCT_OUTCOME_DUPLICATE);
  CHECK (result (j, "B", 2, "w9", t) == FCT_OUTCOME_DUPLICATE);
  CHECK (result (j, "nosuch", 1, "w1", t) == FCT_OUTCOME_STALE);
  REQUIRE (fct_journal_commit (j, &err) == 0);
  char v[256];
  job_field (j, "B", "state", v, sizeof v);
  CHECK (strcmp (v, "done") == 0);
  job_field (j, "B", "duplicates", v, sizeof v);
  CHECK (strcmp (v, "2") == 0);
  job_field (j, "B", "result_worker", v, sizeof v);
  CHECK (strcmp (v, "w1") == 0);

  /* Failures: back-off within [d/2, d], d = 1 s then 2 s, then held. */
  REQUIRE (fct_journal_begin (j, &err) == 0);
  CHECK (fail (j, "A", 1, "w1", t) == FCT_OUTCOME_STALE); /* not w1's */
  CHECK (fail (j, "A", 1, "w2", t) == FCT_OUTCOME_REQUEUED);
  int64_t when;
  REQUIRE (fct_journal_next_ready (j, &when, &err) == 0);
  CHECK (when >= t + 500 && when <= t + 1000);
  CHECK (!lease (j, "w1", t + 499, &job));
  REQUIRE (lease (j, "w1", t + 1000, &job));
  CHECK (job.msg.attempt == 2);
  fct_journal_job_clear (&job);
  t += 1000;
  CHECK (fail (j, "A", 2, "w1", t) == FCT_OUTCOME_REQUEUED);
  REQUIRE (fct_journal_next_ready (j, &when, &err) == 0);
  CHECK (when >= t + 1000 && when <= t + 2000);
  t += 2000;
  REQUIRE (lease (j, "w1", t, &job));
  CHECK (job.msg.attempt == 3);
  fct_journal_job_clear (&job);
  CHECK (fail (j, "A", 3, "w1", t) == FCT_OUTCOME_HELD);
  CHECK (!lease (j, "w1", t + 100000, &job));
  REQUIRE (fct_journal_commit (j, &err) == 0);
  job_field (j, "A", "state", v, sizeof v);
  CHECK (strcmp (v, "held") == 0);
  job_field (j, "A", "reason", v, sizeof v);
  CHECK (strcmp (v, "format: img_042.jpg: truncated JPEG") == 0);

  /* Retry: held -> queued with failures reset; a done job is 409. */
  int status;
  size_t changed;
  REQUIRE (fct_journal_begin (j, &err) == 0);
  REQUIRE (fct_journal_retry (j, FCT_SCOPE_JOB, "B", "", t, &status, &changed, &err) == 0);
  CHECK (status == 409);
  REQUIRE (fct_journal_retry (j, FCT_SCOPE_PAINTING, "P1", "", t, &status, &changed, &err) == 0);
  CHECK (status == 200 && changed == 1);
  REQUIRE (fct_journal_retry (j, FCT_SCOPE_PAINTING, "nosuch", "", t, &status, &changed, &err)
           == 0);
  CHECK (status == 404);
  REQUIRE (lease (j, "w1", t, &job));
  CHECK (strcmp (job.msg.job, "A") == 0 && job.msg.attempt == 4);
  fct_journal_job_clear (&job);
  /* Release: queued at once, not a failure. */
  int outcome;
  REQUIRE (fct_journal_release (j, "A", 4, "w1", "SIGTERM", t, &outcome, &err) == 0);
  CHECK (outcome == FCT_OUTCOME_REQUEUED);
  REQUIRE (fct_journal_release (j, "A", 4, "w1", "again", t, &outcome, &err) == 0);
  CHECK (outcome == FCT_OUTCOME_STALE);
  REQUIRE (lease (j, "w1", t, &job));
  CHECK (job.msg.attempt == 5);
  fct_journal_job_clear (&job);
  REQUIRE (fct_journal_commit (j, &err) == 0);
  job_field (j, "A", "failures", v, sizeof v);
  CHECK (strcmp (v, "0") == 0);

  /* Expiry: not renewed for lease_ms. */
  fct_journal_lease_t *l = NULL;
  size_t n = 0;
  REQUIRE (fct_journal_expired (j, t + 4999, &l, &n, &err) == 0);
  CHECK (n == 0);
  free (l);
  REQUIRE (fct_journal_expired (j, t + 5001, &l, &n, &err) == 0);
  CHECK (n == 1 && n && strcmp (l[0].job, "A") == 0 && l[0].attempt == 5
         && strcmp (l[0].worker, "w1") == 0);
  free (l);

  /* Recovery on reopen renews leases. */
  fct_journal_close (&j);
  CHECK (j == NULL);
  REQUIRE (fct_journal_open (path, &pol, &j, &err) == 0);
  REQUIRE (fct_journal_begin (j, &err) == 0);
  REQUIRE (fct_journal_recover (j, t + 10000, &n, &err) == 0);
  REQUIRE (fct_journal_commit (j, &err) == 0);
  CHECK (n == 1);
  REQUIRE (fct_journal_expired (j, t + 14000, &l, &n, &err) == 0);
  CHECK (n == 0);
  free (l);

  /* Cancel a leased job: its lease is reported for an ABORT. */
  fct_journal_lease_t *ab = NULL;
  size_t nab = 0;
  REQUIRE (fct_journal_begin (j, &err) == 0);
  REQUIRE (fct_journal_cancel (j, FCT_SCOPE_JOB, "A", "", t, &status, &changed, &ab, &nab, &err)
           == 0);
  CHECK (status == 200 && changed == 1 && nab == 1 && nab && strcmp (ab[0].worker, "w1") == 0);
  free (ab);
  CHECK (result (j, "A", 5, "w1", t) == FCT_OUTCOME_STALE);
  REQUIRE (fct_journal_commit (j, &err) == 0);

  fct_journal_counts_t cnt;
  REQUIRE (fct_journal_counts (j, &cnt, &err) == 0);
  CHECK (cnt.done == 1 && cnt.canceled == 1 && cnt.duplicates == 2 && cnt.queued == 0);

  /* Farm status parses and counts. */
  fct_jw_t w;
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  REQUIRE (fct_journal_status (j, FCT_SCOPE_FARM, "", "", FCT_STATUS_JOBS, t, &w, &status, &err)
           == 0);
  fct_jw_object_end (&w);
  fct_json_t *root = NULL;
  REQUIRE (fct_json_parse (w.buf, w.len, NULL, "status", &root, &err) == 0);
  CHECK (fct_json_number (fct_json_get (fct_json_get (root, "jobs"), "total"), -1) == 2);
  CHECK (fct_json_len (fct_json_get (root, "paintings")) == 2);
  CHECK (fct_json_len (fct_json_get (root, "job_list")) == 2);
  fct_json_free (&root);
  fct_jw_free (&w);

  /* SUBMIT of other content for the same kind, painting and tile: the
   * canceled A takes it and is queued again, its attempt number going on
   * (a late result of attempt 5 stays stale); a done job (B) and a queued
   * one (A, then) are 409. */
  CHECK (submit (j, "B", "P2", "{\"x\": 2}", t) == 409);
  CHECK (submit (j, "A", "P1", "{\"x\": 2}", t) == 201);
  job_field (j, "A", "state", v, sizeof v);
  CHECK (strcmp (v, "queued") == 0);
  CHECK (submit (j, "A", "P1", "{\"x\": 2}", t) == 208);
  CHECK (submit (j, "A", "P1", "{\"x\": 3}", t) == 409);
  REQUIRE (fct_journal_begin (j, &err) == 0);
  REQUIRE (lease (j, "w1", t, &job));
  CHECK (strcmp (job.msg.job, "A") == 0 && job.msg.attempt == 6);
  CHECK (job.msg.json_len == 8 && memcmp (job.msg.json, "{\"x\": 2}", 8) == 0);
  fct_journal_job_clear (&job);
  CHECK (result (j, "A", 5, "w1", t) == FCT_OUTCOME_STALE);
  REQUIRE (fct_journal_commit (j, &err) == 0);
  REQUIRE (fct_journal_check (j, &err) == 0);
  fct_journal_close (&j);

  /* Another schema version is refused with a message. */
  sqlite3 *db;
  REQUIRE (sqlite3_open (path, &db) == SQLITE_OK);
  REQUIRE (sqlite3_exec (db, "UPDATE meta SET value = '99' WHERE key = 'schema'", NULL, NULL, NULL)
           == SQLITE_OK);
  sqlite3_close (db);
  fct_err_clear (&err);
  CHECK (fct_journal_open (path, &pol, &j, &err) == -1 && strstr (err.msg, "schema version 99"));
  CHECK (j == NULL);
}

/* kill -9 in the middle of writing: every acknowledged job survives. */
static void
test_crash (void)
{
  uint64_t seed = (uint64_t)getpid () * 2654435761u;
  fprintf (stderr, "test_crash seed %llu\n", (unsigned long long)seed);
  for (int round = 0; round < 5; round++)
    {
      char path[512];
      snprintf (path, sizeof path, "%s/crash%d.db", dir, round);
      int fds[2];
      REQUIRE (pipe (fds) == 0);
      pid_t pid = fork ();
      REQUIRE (pid >= 0);
      if (pid == 0)
        {
          close (fds[0]);
          fct_journal_t *j = NULL;
          fct_err_t err;
          fct_err_clear (&err);
          if (fct_journal_open (path, NULL, &j, &err))
            _exit (3);
          for (int i = 0;; i++)
            {
              char id[32];
              snprintf (id, sizeof id, "job%06d", i);
              if (submit (j, id, "P", "{}", 1000 + i) != 201)
                _exit (4);
              /* Acknowledge only after the commit returned. */
              if (write (fds[1], &i, sizeof i) != sizeof i)
                _exit (5);
            }
        }
      close (fds[1]);
      /* Wait for the first acknowledgement (the schema is created), then kill
       * at a random moment within the next 100 ms: fsync-bound commits take
       * a few ms each, so the kill lands inside some commit or between one
       * and its acknowledgement. */
      int last = -1, v;
      if (read (fds[0], &v, sizeof v) == sizeof v)
        last = v;
      seed = seed * 6364136223846793005ull + 1442695040888963407ull;
      usleep ((useconds_t)((seed >> 33) % 100000));
      kill (pid, SIGKILL);
      while (read (fds[0], &v, sizeof v) == sizeof v)
        last = v;
      close (fds[0]);
      int wst;
      waitpid (pid, &wst, 0);
      CHECK (WIFSIGNALED (wst));
      fct_journal_t *j = NULL;
      fct_err_t err;
      fct_err_clear (&err);
      REQUIRE (fct_journal_open (path, NULL, &j, &err) == 0);
      CHECK (fct_journal_check (j, &err) == 0);
      fct_journal_counts_t c;
      REQUIRE (fct_journal_counts (j, &c, &err) == 0);
      /* Every acknowledged job is there; at most one more (committed, not yet
       * acknowledged when the kill came). */
      CHECK_MSG (last >= 0 && c.queued >= (uint64_t)last + 1 && c.queued <= (uint64_t)last + 2,
                 "round %d: acknowledged %d, found %llu", round, last + 1,
                 (unsigned long long)c.queued);
      fprintf (stderr, "crash round %d: %d acknowledged, %llu in the journal\n", round, last + 1,
               (unsigned long long)c.queued);
      fct_journal_close (&j);
    }
}

/* Leasing reads the queue index: the cost of a lease does not grow with
 * the queue.  20 000 queued jobs, 500 leases: measured 0.04 s with the
 * index; a plan that sorts the queue per lease sorts 20 000 rows 500 times.
 * Bound 2 s: loose enough for a loaded shared machine (50x the measured
 * time), tight enough to catch a per-lease sort. */
static void
test_scale (void)
{
  char path[512];
  snprintf (path, sizeof path, "%s/scale.db", dir);
  fct_journal_t *j = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_open (path, NULL, &j, &err) == 0);
  REQUIRE (fct_journal_begin (j, &err) == 0);
  for (int i = 0; i < 20000; i++)
    {
      fct_msg_t m;
      char id[32];
      snprintf (id, sizeof id, "s%05d", i);
      submit_msg (&m, id, i % 2 ? "PA" : "PB", "{}", NULL, 0);
      int status;
      char note[256];
      REQUIRE (fct_journal_submit (j, &m, 1000, &status, note, sizeof note, &err) == 0);
    }
  REQUIRE (fct_journal_commit (j, &err) == 0);
  struct timespec a, b;
  clock_gettime (CLOCK_MONOTONIC, &a);
  REQUIRE (fct_journal_begin (j, &err) == 0);
  for (int i = 0; i < 500; i++)
    {
      fct_journal_job_t job;
      REQUIRE (lease (j, "w", 2000, &job));
      fct_journal_job_clear (&job);
      int64_t when;
      REQUIRE (fct_journal_next_ready (j, &when, &err) == 0);
    }
  REQUIRE (fct_journal_commit (j, &err) == 0);
  clock_gettime (CLOCK_MONOTONIC, &b);
  double secs = (double)(b.tv_sec - a.tv_sec) + (double)(b.tv_nsec - a.tv_nsec) / 1e9;
  fprintf (stderr, "500 leases from a queue of 20000: %.3f s\n", secs);
  CHECK (secs < 2.0);
  fct_journal_close (&j);
}

/* FORGET: refused while a job of the target is queued or leased; each
 * scope deletes just its jobs (and painting / collection records); the
 * blobs returned are those the forgotten jobs listed that no other job
 * lists. */
static size_t
forget (fct_journal_t *j, int scope, const char *id, const char *tile, int *status, size_t *changed,
        size_t *paintings, size_t *busy, uint8_t **shas)
{
  size_t n = 0;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_begin (j, &err) == 0);
  REQUIRE (fct_journal_forget (j, scope, id, tile, status, changed, paintings, busy, shas, &n, &err)
           == 0);
  REQUIRE (fct_journal_commit (j, &err) == 0);
  return n;
}

static int
scope_status (fct_journal_t *j, int scope, const char *id)
{
  fct_jw_t w;
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  int status = 0;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_status (j, scope, id, "", 0, 0, &w, &status, &err) == 0);
  fct_jw_free (&w);
  return status;
}

static void
test_forget (void)
{
  char path[512];
  snprintf (path, sizeof path, "%s/forget.db", dir);
  fct_journal_t *j = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_open (path, NULL, &j, &err) == 0);
  int64_t t = 1000;
  CHECK (submit (j, "A", "P1", "{}", t) == 201); /* inputs sha 1, 2 */
  CHECK (submit (j, "B", "P1", "{}", t) == 201);
  CHECK (submit (j, "C", "P2", "{}", t) == 201);
  /* D: another collection, listing sha 1 only. */
  fct_msg_t m;
  fct_entry_t e1 = { "a.jpg", 10, { 1 } };
  submit_msg (&m, "D", "P3", "{}", &e1, 1);
  snprintf (m.collection, sizeof m.collection, "other");
  int status = 0;
  char note[256];
  REQUIRE (fct_journal_begin (j, &err) == 0);
  REQUIRE (fct_journal_submit (j, &m, t, &status, note, sizeof note, &err) == 0);
  REQUIRE (fct_journal_commit (j, &err) == 0);
  CHECK (status == 201);

  size_t changed, paintings, busy;
  uint8_t *shas = NULL;
  size_t n
      = forget (j, FCT_SCOPE_TILE, "P1", "r00_c00", &status, &changed, &paintings, &busy, &shas);
  CHECK (status == 409 && busy == 2 && changed == 0 && n == 0);
  /* Leases go in submission order: A done (output sha 9), B leased then
   * canceled with its painting, C done; D stays queued. */
  for (int k = 0; k < 3; k++)
    {
      fct_journal_job_t leased;
      REQUIRE (fct_journal_begin (j, &err) == 0);
      REQUIRE (lease (j, "w", t, &leased));
      if (k != 1)
        CHECK (result (j, leased.msg.job, leased.msg.attempt, "w", t) == FCT_OUTCOME_STORED);
      REQUIRE (fct_journal_commit (j, &err) == 0);
      fct_journal_job_clear (&leased);
      if (k == 1)
        {
          fct_journal_lease_t *ab = NULL;
          size_t nab = 0;
          REQUIRE (fct_journal_begin (j, &err) == 0);
          REQUIRE (fct_journal_cancel (j, FCT_SCOPE_PAINTING, "P1", "", t, &status, &changed, &ab,
                                       &nab, &err)
                   == 0);
          REQUIRE (fct_journal_commit (j, &err) == 0);
          free (ab);
        }
    }
  char state[32];
  static const char *const WANT[][2]
      = { { "A", "done" }, { "B", "canceled" }, { "C", "done" }, { "D", "queued" } };
  for (size_t k = 0; k < 4; k++)
    {
      job_field (j, WANT[k][0], "state", state, sizeof state);
      CHECK_MSG (strcmp (state, WANT[k][1]) == 0, "%s is %s", WANT[k][0], state);
    }

  /* Job scope: A goes; its blobs are listed by B, C, D. */
  n = forget (j, FCT_SCOPE_JOB, "A", "", &status, &changed, &paintings, &busy, &shas);
  CHECK (status == 200 && changed == 1 && paintings == 0 && n == 0);
  free (shas);
  CHECK (scope_status (j, FCT_SCOPE_JOB, "A") == 404);
  /* Its events and result went too: the same id submitted again is a new
   * job with one event (submitted), no outputs, at attempt 0. */
  CHECK (submit (j, "A", "P1", "{\"again\": 1}", t) == 201);
  {
    fct_jw_t w;
    fct_jw_init (&w);
    fct_jw_object_begin (&w);
    REQUIRE (fct_journal_status (j, FCT_SCOPE_JOB, "A", "", 0, 0, &w, &status, &err) == 0);
    fct_jw_object_end (&w);
    fct_json_t *root = NULL;
    REQUIRE (fct_json_parse (w.buf, w.len, NULL, "status", &root, &err) == 0);
    const fct_json_t *job = fct_json_get (root, "job");
    CHECK_MSG (fct_json_len (fct_json_get (job, "events")) == 1
                   && fct_json_len (fct_json_get (job, "outputs")) == 0
                   && fct_json_number (fct_json_get (job, "attempt"), -1) == 0,
               "the resubmitted A has %zu events, %zu outputs",
               fct_json_len (fct_json_get (job, "events")),
               fct_json_len (fct_json_get (job, "outputs")));
    fct_json_free (&root);
    fct_jw_free (&w);
  }
  n = forget (j, FCT_SCOPE_JOB, "A", "", &status, &changed, &paintings, &busy, &shas);
  CHECK (status == 409); /* queued again: refused */
  fct_journal_lease_t *ab2 = NULL;
  size_t nab2 = 0;
  REQUIRE (fct_journal_begin (j, &err) == 0);
  REQUIRE (fct_journal_cancel (j, FCT_SCOPE_JOB, "A", "", t, &status, &changed, &ab2, &nab2, &err)
           == 0);
  REQUIRE (fct_journal_commit (j, &err) == 0);
  free (ab2);
  n = forget (j, FCT_SCOPE_JOB, "A", "", &status, &changed, &paintings, &busy, &shas);
  CHECK (status == 200 && changed == 1 && n == 0);
  free (shas);
  /* Painting scope: B and the painting P1. */
  n = forget (j, FCT_SCOPE_PAINTING, "P1", "", &status, &changed, &paintings, &busy, &shas);
  CHECK (status == 200 && changed == 1 && paintings == 1 && n == 0);
  free (shas);
  CHECK (scope_status (j, FCT_SCOPE_PAINTING, "P1") == 404);
  /* Collection scope: C, P2 and the collection; sha 2 and 9 are free, sha
   * 1 is still D's. */
  n = forget (j, FCT_SCOPE_COLLECTION, "coll", "", &status, &changed, &paintings, &busy, &shas);
  CHECK (status == 200 && changed == 1 && paintings == 1 && n == 2);
  bool saw2 = false, saw9 = false;
  for (size_t i = 0; i < n; i++)
    {
      saw2 |= shas[i * FCT_SHA_LEN] == 2;
      saw9 |= shas[i * FCT_SHA_LEN] == 9;
    }
  CHECK (saw2 && saw9);
  free (shas);
  CHECK (scope_status (j, FCT_SCOPE_COLLECTION, "coll") == 404);
  CHECK (scope_status (j, FCT_SCOPE_PAINTING, "P3") == 200);
  n = forget (j, FCT_SCOPE_COLLECTION, "coll", "", &status, &changed, &paintings, &busy, &shas);
  CHECK (status == 404 && n == 0);
  uint8_t one[FCT_SHA_LEN] = { 1 }, two[FCT_SHA_LEN] = { 2 };
  bool listed = false;
  REQUIRE (fct_journal_blob_listed (j, one, &listed, &err) == 0);
  CHECK (listed);
  REQUIRE (fct_journal_blob_listed (j, two, &listed, &err) == 0);
  CHECK (!listed);
  /* D, queued, is untouched and blocks its own painting's forget. */
  job_field (j, "D", "state", state, sizeof state);
  CHECK (strcmp (state, "queued") == 0);
  n = forget (j, FCT_SCOPE_PAINTING, "P3", "", &status, &changed, &paintings, &busy, &shas);
  CHECK (status == 409 && busy == 1);
  fct_journal_close (&j);
}

int
main (void)
{
  snprintf (dir, sizeof dir, "/tmp/fct_journal_%ld", (long)getpid ());
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_mkdir_p (dir, &err) == 0);
  test_lifecycle ();
  test_crash ();
  test_scale ();
  test_forget ();
  fct_rm_rf (dir, &err);
  return fct_check_done ();
}
