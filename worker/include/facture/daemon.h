/* daemon.h: the farm worker (`facture-worker`, and the worker threads of
 * `facture run`).
 *
 * A worker is one DEALER connected to the coordinator (docs/protocol.md §4):
 * READY with its slots, threads, memory and job kinds; WELCOME gives the
 * heartbeat interval, liveness and blob limits; then JOBs arrive, at most
 * `slots` at a time.  Each job runs in a thread of its own — inputs fetched
 * into the blob cache and linked into a scratch folder, the kind run
 * (fit_tile: fct_fit_tile; noop: a sleep or a failure on request), outputs
 * uploaded — while the socket loop keeps heartbeating and renewing the
 * job's lease.  Blob transfers use their own DEALER per job thread (sockets
 * are not thread-safe).
 *
 * Failure handling:
 * - Coordinator silent for liveness x heartbeat: close the socket, open a
 *   new one, READY again (listing the jobs still held) with exponential
 *   back-off 1 s .. 32 s; jobs keep computing meanwhile.  Finished jobs
 *   whose JOB_ACK never came send their RESULT/FAIL again after WELCOME
 *   (the coordinator deduplicates).
 * - DISCONNECT("no session"): READY at once on the same socket.
 * - ABORT: the job's result is dropped when it ends.
 * - Stop (SIGTERM in facture-worker): running jobs are handed back with
 *   RELEASE (or, with finish_on_stop, finished and delivered), then the
 *   worker says DISCONNECT and returns.
 *
 * Each JOB_ACK is logged as an event line
 *   "RESULT job=<id> attempt=<n> outcome=<stored|duplicate|stale|...>"
 * which the integration tests' checker reads.
 */
#ifndef FACTURE_DAEMON_H
#define FACTURE_DAEMON_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/log.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_DAEMON_MAX_SLOTS 64
#define FCT_DAEMON_STREAMS 3 /* transfer streams per job, by default */
#define FCT_DAEMON_MAX_STREAMS 8

  typedef struct
  {
    const char *endpoint; /* coordinator ROUTER, e.g. tcp://127.0.0.1:5570 */
    const char *name;     /* worker name (an id); NULL: the key file's base name, else host-pid */
    int slots;            /* jobs computed at once, 1..FCT_DAEMON_MAX_SLOTS; 0: 1 */
    int prefetch;         /* jobs taken beyond the slots, 0..FCT_DAEMON_MAX_SLOTS: their
                             inputs are fetched (and the last one's outputs uploaded)
                             while the slots compute; 0: none */
    int transfer_streams; /* a job's transfers (missing inputs, outputs) on this many
                             links at once, 1..FCT_DAEMON_MAX_STREAMS; 0: FCT_DAEMON_STREAMS */
    int threads;          /* cores for computing, split between slots; 0: all */
    uint32_t mem_mb;      /* announced memory; 0: from /proc/meminfo */
    const char *work_dir; /* cache/ and scratch/ live here; NULL: /tmp/facture-worker-<name> */
    uint64_t cache_max;   /* blob cache limit in bytes; 0: 8 GiB */
    uint64_t disk_free;   /* bytes kept free on the work folder's disk: before a job's
                             inputs are fetched, cached blobs are evicted (least recently
                             used first) while less would be left; 0: off; default
                             FCT_DAEMON_DISK_FREE */
    const char *key_path; /* our CURVE .key file, or NULL (loopback only) */
    const char *server_key_path; /* the coordinator's .pub file (with key_path) */
    uint32_t heartbeat_ms;       /* the interval we offer before WELCOME; 0: 1000 */
    const char *kinds;           /* comma-separated job kinds; NULL: "fit_tile,noop" */
    bool finish_on_stop;         /* on stop, finish running jobs instead of RELEASE */
    int stop_fd;                 /* readable = stop (signalfd, pipe); -1: never */
    void *zmq_ctx;               /* NULL: a context of its own */
    const fct_log_t *log;        /* NULL: stderr at info */
    int max_jobs; /* stop after this many jobs answered (tests, benches); 0: no limit */
    int nice;     /* added to the nice value of the threads that compute (0..19):
                     the socket loop, transfers and other processes on the machine come
                     first; default FCT_DAEMON_NICE */
  } fct_daemon_opts_t;

/* Default of fct_daemon_opts_t.nice: a lab PC's user, the worker's own
 * heartbeats and transfers, and a coordinator on the same machine are
 * served before a fit. */
#define FCT_DAEMON_NICE 10

/* Default of fct_daemon_opts_t.disk_free: room for a full-size tile's maps
 * (about 1 GB) and more, on a disk the cache shares with the machine. */
#define FCT_DAEMON_DISK_FREE (2ull << 30)

  /* Fills the defaults (stop_fd -1, nice FCT_DAEMON_NICE, disk_free
   * FCT_DAEMON_DISK_FREE). */
  void fct_daemon_opts_default (fct_daemon_opts_t *opts);

  /* Runs the worker until stop_fd becomes readable (or max_jobs are done).
   * Returns 0 after a clean stop; -1 with *err for a configuration error
   * (bad key file, bad endpoint, work folder not writable) — the coordinator
   * being unreachable is not an error, the worker keeps trying. */
  int fct_daemon_run (const fct_daemon_opts_t *opts, fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
