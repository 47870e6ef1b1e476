/* journal.h: the coordinator's durable state — collections, paintings,
 * jobs, their input and output files, results and an event trail — in one
 * SQLite database (docs/coordinator.md, docs/protocol.md §5).
 *
 * Durability: WAL mode with synchronous=FULL, so a committed transaction
 * survives kill -9 and power loss.  The coordinator groups every change of
 * one loop iteration into one transaction (fct_journal_begin/commit) and
 * sends acknowledgements only after the commit: nothing acknowledged to
 * another process can be lost.  The schema is versioned (meta.schema); a
 * database of another version is refused with a message.
 *
 * The state machine (queued -> leased -> done | queued with back-off |
 * held | canceled) is enforced here: every transition checks the current
 * state, attempt and lease holder in SQL, so a late or foreign message can
 * never move a job.  The first stored result wins; later results of a done
 * job increment its duplicate count.
 *
 * Times are wall-clock milliseconds (they persist across restarts).
 * Threads: a journal belongs to one thread.
 */
#ifndef FACTURE_JOURNAL_H
#define FACTURE_JOURNAL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/json.h"
#include "facture/proto.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_JOURNAL_SCHEMA 1
#define FCT_JOURNAL_LIST_MAX 10000 /* entries in one status list */

  typedef struct fct_journal fct_journal_t;

  typedef struct
  {
    uint32_t max_attempts;   /* failed attempts before a job is held (default 3) */
    int64_t backoff_base_ms; /* first retry delay (default 1000) */
    int64_t backoff_max_ms;  /* cap (default 60000) */
    int64_t lease_ms;        /* lease length (default 30000) */
    int64_t max_run_ms;      /* hard run limit of one attempt (default 6 h) */
    uint64_t seed;           /* jitter seed */
  } fct_journal_policy_t;

  void fct_journal_policy_default (fct_journal_policy_t *p);

  /* Opens (creating when absent) the journal at path.  Caller owns *j; free
   * with fct_journal_close. */
  int fct_journal_open (const char *path, const fct_journal_policy_t *policy, fct_journal_t **j,
                        fct_err_t *err);
  void fct_journal_close (fct_journal_t **j_p);

  /* Group commit.  begin is a no-op inside a transaction; commit is a no-op
   * outside one.  On a failed commit the transaction is rolled back. */
  int fct_journal_begin (fct_journal_t *j, fct_err_t *err);
  int fct_journal_commit (fct_journal_t *j, fct_err_t *err);
  void fct_journal_rollback (fct_journal_t *j);

  /* Start-up recovery: every leased job gets a fresh lease until now +
   * lease_ms (so reconnecting workers can claim it).  *n: how many. */
  int fct_journal_recover (fct_journal_t *j, int64_t now_ms, size_t *n, fct_err_t *err);

  /* SUBMIT.  *status: 201 stored, 208 identical job already stored, 409 the
   * id exists with other content or the painting belongs to another
   * collection (*err-free; message in note, cap FCT_PROTO_TEXT_MAX+1). */
  int fct_journal_submit (fct_journal_t *j, const fct_msg_t *submit, int64_t now_ms, int *status,
                          char *note, size_t note_cap, fct_err_t *err);

  /* DECLARE: creates or updates a painting (and its collection). *status 200
   * or 409 (painting in another collection). */
  int fct_journal_declare (fct_journal_t *j, const fct_msg_t *declare, int64_t now_ms, int *status,
                           char *note, size_t note_cap, fct_err_t *err);

  /* PRIORITY: *status 200 or 404. */
  int fct_journal_set_priority (fct_journal_t *j, const char *painting, int priority, int *status,
                                fct_err_t *err);

  /* A leased job, as sent in JOB.  The caller owns it; free with
   * fct_journal_job_clear. */
  typedef struct
  {
    fct_msg_t msg; /* cmd JOB: every field set; msg.entries and msg.json owned by the job */
    char *params;
  } fct_journal_job_t;
  void fct_journal_job_clear (fct_journal_job_t *job);

  /* Leases the best queued job (highest painting priority, then oldest) whose
   * kind is in kinds and whose back-off has passed, to worker.  *found is
   * false when there is none. */
  int fct_journal_lease (fct_journal_t *j, const char kinds[][FCT_PROTO_KIND_MAX + 1],
                         size_t nkinds, const char *worker, int64_t now_ms, fct_journal_job_t *job,
                         bool *found, fct_err_t *err);

  /* Renews the lease of (job, attempt) if worker holds it; also records
   * permille/note when note is not NULL.  *renewed tells. */
  int fct_journal_renew (fct_journal_t *j, const char *job, uint32_t attempt, const char *worker,
                         int64_t now_ms, int permille, const char *note, bool *renewed,
                         fct_err_t *err);

  /* RESULT.  *outcome: FCT_OUTCOME_STORED, _DUPLICATE, _STALE.  The caller
   * has checked that every output blob is stored (else MISSING, not here). */
  int fct_journal_result (fct_journal_t *j, const fct_msg_t *result, const char *worker,
                          int64_t now_ms, int *outcome, fct_err_t *err);

  /* Fails the attempt (FAIL from the holder, lost worker, expired lease):
   * back to queued with back-off, or held after max_attempts failures.
   * worker NULL means whoever holds it.  *outcome: _REQUEUED, _HELD or
   * _STALE (not the current attempt: nothing changed). */
  int fct_journal_fail (fct_journal_t *j, const char *job, uint32_t attempt, const char *worker,
                        const char *what, const char *code, const char *message, int64_t now_ms,
                        int *outcome, fct_err_t *err);

  /* RELEASE from the holder: back to queued at once, not a failure.
   * *outcome: _REQUEUED or _STALE. */
  int fct_journal_release (fct_journal_t *j, const char *job, uint32_t attempt, const char *worker,
                           const char *reason, int64_t now_ms, int *outcome, fct_err_t *err);

  /* A lease, for the lists below. */
  typedef struct
  {
    char job[FCT_PROTO_ID_MAX + 1];
    uint32_t attempt;
    char worker[FCT_PROTO_ID_MAX + 1];
  } fct_journal_lease_t;

  /* Leases that expired by now_ms (lease or run limit); *out (caller owns,
   * free()) at most cap entries. */
  int fct_journal_expired (fct_journal_t *j, int64_t now_ms, fct_journal_lease_t **out, size_t *n,
                           fct_err_t *err);
  /* Jobs leased to worker. */
  int fct_journal_leased_by (fct_journal_t *j, const char *worker, fct_journal_lease_t **out,
                             size_t *n, fct_err_t *err);
  /* The job of one of the kinds leased to worker most recently (*found
   * false: none), the one a RECALL asks back. */
  int fct_journal_newest_lease (fct_journal_t *j, const char *worker,
                                const char kinds[][FCT_PROTO_KIND_MAX + 1], size_t nkinds,
                                fct_journal_lease_t *out, bool *found, fct_err_t *err);

  /* CANCEL: queued/leased/held jobs of the scope become canceled; the leases
   * that were live are returned in *aborted (caller frees) so their holders
   * can be told.  *status 200 or 404. *changed counts jobs. */
  int fct_journal_cancel (fct_journal_t *j, int scope, const char *id, const char *tile,
                          int64_t now_ms, int *status, size_t *changed,
                          fct_journal_lease_t **aborted, size_t *naborted, fct_err_t *err);

  /* RETRY: held/canceled jobs of the scope go back to queued with their
   * failures reset.  *status 200, 404, or 409 (scope job and the job is done). */
  int fct_journal_retry (fct_journal_t *j, int scope, const char *id, const char *tile,
                         int64_t now_ms, int *status, size_t *changed, fct_err_t *err);

  /* FORGET (docs/protocol.md §3): the finished jobs of the scope (and for
   * scope painting / collection those records too) are deleted.  *status
   * 200, 404, or 409 when some job of the scope is queued or leased (then
   * *busy counts them and nothing changes).  On 200, *shas (caller frees;
   * FCT_SHA_LEN bytes each) lists the blobs those jobs listed that no
   * remaining job lists: delete them from the store after the commit.
   * Scope farm changes nothing and lists nothing. */
  int fct_journal_forget (fct_journal_t *j, int scope, const char *id, const char *tile,
                          int *status, size_t *changed, size_t *paintings, size_t *busy,
                          uint8_t **shas, size_t *nshas, fct_err_t *err);

  /* The blobs that only done jobs list, and only as inputs: copies of a
   * capture's files nothing will read again (a done job is not retried;
   * new content is a new job, whose SUBMIT uploads what is missing).
   * *shas: FCT_SHA_LEN bytes each, caller frees. */
  int fct_journal_done_inputs (fct_journal_t *j, uint8_t **shas, size_t *nshas, fct_err_t *err);

  /* Whether any job lists the blob (as an input or an output). */
  int fct_journal_blob_listed (fct_journal_t *j, const uint8_t sha[FCT_SHA_LEN], bool *listed,
                               fct_err_t *err);

  /* Earliest not_before_ms of a queued job, or INT64_MAX when none. */
  int fct_journal_next_ready (fct_journal_t *j, int64_t *when_ms, fct_err_t *err);

  /* Counts of jobs by state over everything. */
  typedef struct
  {
    uint64_t queued, leased, done, held, canceled, duplicates;
  } fct_journal_counts_t;
  int fct_journal_counts (fct_journal_t *j, fct_journal_counts_t *c, fct_err_t *err);

  /* Writes the status document of docs/protocol.md §8 for the scope into w
   * (an object's members, between the caller's object_begin/end).  *status
   * 200 or 404. */
  int fct_journal_status (fct_journal_t *j, int scope, const char *id, const char *tile, int flags,
                          int64_t now_ms, fct_jw_t *w, int *status, fct_err_t *err);

  /* PRAGMA integrity_check; FCT_EFORMAT with its first line when not ok. */
  int fct_journal_check (fct_journal_t *j, fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
