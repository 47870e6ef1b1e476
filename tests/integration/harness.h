/* harness.h: what the farm's integration and fault tests need to drive real
 * processes on loopback — spawn, kill -9, SIGSTOP/SIGCONT, wait with a
 * timeout, temporary folders, free ports — and the checker (a Jepsen-style
 * oracle, ../shared/reference/jobfarm.md 4.3) that records every
 * submission, acknowledgement and stored result and says whether any job
 * was lost or stored twice.
 *
 * Every process is started in its own process group with stdout and stderr
 * in LOGDIR/<name>.log, so a failing test can print what each process
 * said (fct_h_dump_logs).  fct_h_cleanup kills (SIGKILL) and reaps whatever
 * is still running, so a test that fails half-way leaves nothing behind;
 * call it on every exit path (fct_h_fail does).
 *
 * Not thread-safe: one test program drives the harness from one thread.
 */
#ifndef FACTURE_TESTS_HARNESS_H
#define FACTURE_TESTS_HARNESS_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <sys/types.h>

#include "facture/json.h"

#define FCT_H_MAX_PROCS 256 /* bench_farm with every variant starts ~100 */

typedef struct
{
  char name[64];
  char log[512];
  pid_t pid;    /* 0 when not running */
  bool stopped; /* SIGSTOPped */
  int status;   /* wait status after exit */
} fct_proc_t;

typedef struct
{
  char dir[256]; /* the test's temporary folder */
  char bin[512]; /* $FCT_BIN: built binaries */
  char src[512]; /* $FCT_SRC: source root */
  fct_proc_t procs[FCT_H_MAX_PROCS];
  size_t nprocs;
  bool keep; /* FCT_KEEP=1: leave the folder for inspection */
} fct_h_t;

/* Creates /tmp/fct-<tag>-XXXXXX, reads FCT_BIN / FCT_SRC (skipping the
 * test, exit 77, when FCT_BIN is unset), and installs the cleanup at exit. */
void fct_h_init (fct_h_t *h, const char *tag);

/* Path of a file in the test folder (static buffer ring of 8: copy it). */
const char *fct_h_path (fct_h_t *h, const char *rel);
/* Path of a built binary: $FCT_BIN/<name>. */
const char *fct_h_binpath (fct_h_t *h, const char *name);
/* true when $FCT_BIN/<name> exists and is executable. */
bool fct_h_have_bin (fct_h_t *h, const char *name);

/* A TCP port on 127.0.0.1 that was free a moment ago (bound to port 0,
 * read back, closed). */
int fct_h_free_port (void);

/* What /proc/PID/stat (or /proc/PID/task/TID/stat) says of a process or
 * thread: minor page faults, CPU seconds (user + system), nice value. */
typedef struct
{
  unsigned long minflt;
  double cpu_s;
  int nice;
} fct_h_stat_t;
/* 0, or -1 when the file cannot be read (the process or thread has ended). */
int fct_h_read_stat (const char *path, fct_h_stat_t *st);

/* Starts argv (argv[0] a path) as process `name` with its output in the
 * log; NULL-terminated argv.  Returns the process (borrowed from h). */
fct_proc_t *fct_h_spawn (fct_h_t *h, const char *name, char *const argv[]);

/* Signals the process (its whole group).  SIGSTOP/SIGCONT are tracked. */
int fct_h_signal (fct_proc_t *p, int sig);
/* kill -9 and reap. */
void fct_h_kill9 (fct_proc_t *p);

/* Waits up to timeout_ms for the process to exit.  Returns its exit code
 * (0-255), 128+signal when killed by a signal, or -1 on timeout. */
int fct_h_wait (fct_proc_t *p, int timeout_ms);

/* true when the process is still running (reaps it if it exited). */
bool fct_h_alive (fct_proc_t *p);

/* Runs argv to completion (at most timeout_ms), output into the log
 * `name`.  Returns the exit code, or -1 on timeout (the process is
 * killed). */
int fct_h_run (fct_h_t *h, const char *name, char *const argv[], int timeout_ms);

/* Polls pred(ctx) every poll_ms until it is true or timeout_ms pass. */
bool fct_h_wait_until (bool (*pred) (void *ctx), void *ctx, int timeout_ms, int poll_ms);

/* Number of lines of the process's log that contain needle. */
size_t fct_h_log_count (const fct_proc_t *p, const char *needle);

/* Prints the tail (last max_bytes) of every process log to stderr. */
void fct_h_dump_logs (fct_h_t *h, size_t max_bytes);

/* Kills -9 and reaps every process still running; removes the folder
 * unless FCT_KEEP is set.  Idempotent. */
void fct_h_cleanup (fct_h_t *h);

/* Prints the message, the logs, cleans up and exits 1. */
void fct_h_fail (fct_h_t *h, const char *fmt, ...)
    __attribute__ ((format (printf, 2, 3), noreturn));

int64_t fct_h_now_ms (void);
void fct_h_sleep_ms (int ms);

/* --- the checker --- */

#define FCT_CK_MAX_JOBS 4096

typedef struct
{
  char job[129];
  int submits; /* SUBMITs sent */
  int acks;    /* SUBMITs answered 201/208 (durable) */
  int stored;  /* results stored (JOB_ACK stored seen by a worker) */
  int done;    /* the coordinator reports the job done */
  int held;    /* the coordinator reports the job held */
} fct_ck_job_t;

typedef struct
{
  fct_ck_job_t jobs[FCT_CK_MAX_JOBS];
  size_t n;
} fct_checker_t;

typedef struct
{
  size_t acked;      /* jobs acknowledged to the producer */
  size_t lost;       /* acknowledged, never done nor held */
  size_t unexpected; /* stored or done without any submission */
  size_t duplicated; /* stored more than once */
  size_t recovered;  /* submitted, never acknowledged, done anyway */
  size_t done, held;
} fct_ck_report_t;

void fct_ck_init (fct_checker_t *ck);
/* Records events; job ids longer than 128 bytes or beyond FCT_CK_MAX_JOBS
 * jobs are a harness error (the test fails). */
void fct_ck_submit (fct_checker_t *ck, const char *job);
void fct_ck_ack (fct_checker_t *ck, const char *job);
void fct_ck_stored (fct_checker_t *ck, const char *job);
void fct_ck_done (fct_checker_t *ck, const char *job);
void fct_ck_held (fct_checker_t *ck, const char *job);

/* Reads "key=value" event lines that the agent and workers print:
 *   "SUBMIT job=<id> status=<201|208|...>" (a 2xx status is an ack)
 *   "RESULT job=<id> attempt=<n> outcome=stored"
 * from a log file.  Returns the number of events taken. */
size_t fct_ck_scan_log (fct_checker_t *ck, const char *path);

/* Computes the report; prints it to stderr with the offending job ids. */
void fct_ck_check (const fct_checker_t *ck, fct_ck_report_t *r);
/* true when nothing acknowledged was lost, nothing unexpected, nothing
 * duplicated, and every job is done or held. */
bool fct_ck_ok (const fct_ck_report_t *r);

#endif

/* --- a farm client for tests (STATUS, SUBMIT noop), over facture/blobclient.h --- */

typedef struct
{
  void *ctx;
  void *link; /* fct_farmlink_t * */
} fct_hc_t;

/* Connects lazily to endpoint (no CURVE); tries: per request (0: 3). */
int fct_hc_open (fct_hc_t *hc, const char *endpoint, int tries);
/* The same with CURVE: our .key file and the coordinator's .pub. */
int fct_hc_open_curve (fct_hc_t *hc, const char *endpoint, int tries, const char *key_path,
                       const char *server_key_path);
void fct_hc_close (fct_hc_t *hc);
/* DECLARE a painting (idempotent).  Returns the REPLY status, -1 when unreachable. */
int fct_hc_declare (fct_hc_t *hc, const char *painting, unsigned tiles_expected);
/* SUBMIT a noop job with params JSON.  Returns the REPLY status (201, 208,
 * ...), -1 when the coordinator could not be reached. */
int fct_hc_submit_noop (fct_hc_t *hc, const char *job, const char *painting, const char *params);
/* The same with inputs: each paths[i] uploaded (once per digest: the
 * store answers present) and listed as names[i] (at most 16).  -1 when an
 * upload failed. */
int fct_hc_submit_noop_files (fct_hc_t *hc, const char *job, const char *painting,
                              const char *params, const char *const *names,
                              const char *const *paths, size_t n);
/* STATUS of one job: state ("queued", "done", "held", ...; "" when
 * unknown) and reason.  Returns the REPLY status, -1 when unreachable. */
int fct_hc_job_state (fct_hc_t *hc, const char *job, char *state, size_t scap, char *reason,
                      size_t rcap, int *attempt);
/* The farm-scope STATUS body, parsed (caller frees with fct_json_free);
 * NULL when there is no answer. */
fct_json_t *fct_hc_farm_status (fct_hc_t *hc);
/* A farm-wide counter from STATUS scope farm ("bad_frames", ...), -1 if absent. */
long long fct_hc_counter (fct_hc_t *hc, const char *name);
/* A string member of STATUS job ("worker", "state", "reason", ...) into
 * out ("" when absent).  Returns the REPLY status, -1 when unreachable. */
int fct_hc_job_string (fct_hc_t *hc, const char *job, const char *key, char *out, size_t cap);
/* Downloads a done job's outputs (STATUS outputs + GET) into dest_dir
 * (created).  Returns the number of files, -1 on failure. */
int fct_hc_fetch (fct_hc_t *hc, const char *job, const char *dest_dir);
