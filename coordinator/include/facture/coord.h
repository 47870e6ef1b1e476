/* coord.h: the farm coordinator — one ROUTER socket, the journal, the blob
 * store and the scheduler in one single-threaded loop (docs/coordinator.md,
 * docs/protocol.md).
 *
 * The loop: poll the socket; take up to a batch of messages, each handled
 * against the journal inside one open transaction and answered into an
 * outbox; commit (one fsync: group commit); then send the outbox.  So every
 * acknowledgement (STORED job, JOB_ACK, REPLY 201) leaves only after what it
 * acknowledges is durable.  Timers in the same loop send heartbeats, detect
 * lost workers, expire leases, and lease queued jobs to workers with free
 * slots (the least busy first; RECALL moves a job a busy worker holds to an
 * idle one).
 *
 * Threads: a coordinator belongs to the thread that runs it; the ZAP handler
 * (CURVE) runs in a thread of its own (facture/curve.h).
 */
#ifndef FACTURE_COORD_H
#define FACTURE_COORD_H

#include <signal.h>
#include <stdbool.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/fs.h"
#include "facture/journal.h"
#include "facture/log.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_COORD_DEFAULT_BIND "tcp://127.0.0.1:5570"

  /* The configuration; every key of the config file (docs/coordinator.md). */
  typedef struct
  {
    char bind[256];                   /* bind: endpoint; loopback by default */
    char state_dir[FCT_PATH_MAX];     /* state_dir: journal.db and blobs/ */
    char endpoint_file[FCT_PATH_MAX]; /* endpoint_file: write the bound endpoint here ("" none) */
    uint32_t heartbeat_ms;            /* heartbeat_ms (100..60000, 1000) */
    uint32_t liveness;                /* liveness (2..10, 3) */
    fct_journal_policy_t
        policy;            /* max_attempts, backoff_base_ms, backoff_max_ms, lease_ms, max_run_ms */
    uint32_t chunk_max;    /* chunk_max (4096..4 MiB, 1 MiB) */
    uint32_t window;       /* window (chunk_max..256 MiB, 16 MiB) */
    uint32_t max_uploads;  /* max_uploads (1..4096, 64) */
    uint32_t sync_threads; /* sync_threads (1..64, 4): uploads received at once */
    uint64_t disk_reserve_mb;      /* disk_reserve_mb (256) */
    uint32_t forget_grace_s;       /* forget_grace_s (0..30 days, 3600 s) */
    uint64_t dispatch_reserve_mb;  /* dispatch_reserve_mb (1024; 0: never pause) */
    uint32_t forget_budget_ms;     /* forget_budget_ms (1..60000, 500) */
    char curve[8];                 /* curve: auto | on | off */
    char secret_key[FCT_PATH_MAX]; /* secret_key: the coordinator's .key file */
    char allow_list[FCT_PATH_MAX]; /* allow_list: public keys allowed in */
    fct_log_level_t log_level;     /* log_level: error | warn | info | debug */
  } fct_coord_config_t;

  void fct_coord_config_default (fct_coord_config_t *cfg);
  /* Sets one key from text; `what` names the source for messages
   * ("coordinator.conf:12").  Unknown keys and bad values are errors. */
  int fct_coord_config_set (fct_coord_config_t *cfg, const char *key, const char *value,
                            const char *what, fct_err_t *err);
  /* Reads a config file of `key = value` lines ('#' starts a comment line). */
  int fct_coord_config_read (const char *path, fct_coord_config_t *cfg, fct_err_t *err);

  /* In-memory counters (docs/protocol.md §9); they only grow. */
  typedef struct
  {
    uint64_t bad_frames, bad_frames_reason[FCT_BAD_COUNT_];
    uint64_t unexpected, identity, no_session, messages_in, messages_out, send_eagain, send_fail;
    uint64_t submits, submits_dup, submits_conflict, leases, releases, results, duplicate_results,
        stale_results, missing_results, invalid_results, failures, lost_workers, lease_expiries,
        held, canceled, retried, aborts, recalls, forgotten;
    uint64_t blob_bytes_in, blob_bytes_out, blobs_stored, blob_bad_hash, blobs_deleted, commits;
  } fct_coord_counters_t;

  typedef struct fct_coord fct_coord_t;

  /* Opens the journal and blob store under cfg->state_dir (created), runs the
   * start-up recovery, and binds.  log may be NULL (stderr); it must outlive
   * the coordinator.  Caller owns *c; free with fct_coord_destroy. */
  int fct_coord_new (const fct_coord_config_t *cfg, const fct_log_t *log, fct_coord_t **c,
                     fct_err_t *err);

  /* The endpoint actually bound (tcp://127.0.0.1:0 resolves to a port).
   * Borrowed, valid until destroy. */
  const char *fct_coord_endpoint (const fct_coord_t *c);

  /* Where this coordinator's blob store keeps the blob named sha (whether
   * or not it is stored), for a caller in the same process: `facture run`
   * hard-links its results from there.  A stored blob never changes and is
   * read-only (mode 0444).  Safe from any thread (the store's root does not
   * change while the coordinator lives). */
  int fct_coord_blob_path (const fct_coord_t *c, const uint8_t sha[FCT_SHA_LEN], char *out,
                           size_t cap, fct_err_t *err);

  /* One loop iteration, waiting at most timeout_ms for traffic. */
  int fct_coord_step (fct_coord_t *c, int timeout_ms, fct_err_t *err);

  /* Runs until *stop becomes non-zero (a signal handler sets it). */
  int fct_coord_run (fct_coord_t *c, volatile sig_atomic_t *stop, fct_err_t *err);

  /* The same loop until stop(ctx) is true (another thread's flag: facture
   * run).  A step that fails (the journal cannot commit: disk full, ...)
   * is rolled back and logged, and the loop goes on serving after 100 ms:
   * nothing was acknowledged, so the peers retry.  Returns -1 only when
   * the socket itself is gone. */
  int fct_coord_serve (fct_coord_t *c, bool (*stop) (void *ctx), void *ctx, fct_err_t *err);

  void fct_coord_counters (const fct_coord_t *c, fct_coord_counters_t *out);

  /* Deletes from the store the blobs that only done jobs list, and only as
   * inputs (fct_journal_done_inputs): `facture run`, once every tile is
   * done, so OUT keeps the results and not a second copy of the capture.
   * Only while no loop runs (after fct_coord_serve returned).  *n and
   * *bytes: what was deleted. */
  int fct_coord_drop_done_inputs (fct_coord_t *c, size_t *n, uint64_t *bytes, fct_err_t *err);

  void fct_coord_destroy (fct_coord_t **c_p);

#ifdef __cplusplus
}
#endif
#endif
