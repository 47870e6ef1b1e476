/* daemon_internal.h: what the worker's socket loop (daemon.c) and its job
 * threads (daemon_job.c) share.
 *
 * Ownership: the socket loop creates a wjob_t per JOB and owns it; the job
 * thread reads the job's inputs and writes its outcome fields, and then
 * hands the job back by writing its pointer to the "done" pipe.
 * Between thread start and that message, the loop touches only the atomic
 * fields (permille, cancel).  The loop frees a job once its thread has been
 * joined and the coordinator has answered (or the job was dropped).
 */
#ifndef FACTURE_DAEMON_INTERNAL_H
#define FACTURE_DAEMON_INTERNAL_H

#include <pthread.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdint.h>

#include "facture/blobclient.h"
#include "facture/curve.h"
#include "facture/daemon.h"
#include "facture/fs.h"
#include "facture/proto.h"

/* Stack of a job thread and of its fit thread; fit work runs in the pool
 * threads (facture/pool.h). */
#define FCT_WD_JOB_STACK ((size_t)1 << 20)

typedef enum
{
  J_RUNNING,  /* its thread computes (or uploads) */
  J_FINISHED, /* outcome ready, not yet sent (no session) */
  J_AWAIT_ACK /* RESULT / FAIL sent, waiting for JOB_ACK */
} jstate_t;

typedef struct fct_wd fct_wd_t;

typedef struct wjob
{
  struct wjob *next;
  fct_wd_t *wd;
  /* the JOB, copied */
  char job[FCT_PROTO_ID_MAX + 1];
  uint32_t attempt, lease_ms;
  char kind[FCT_PROTO_KIND_MAX + 1];
  char painting[FCT_PROTO_ID_MAX + 1];
  char tile[FCT_PROTO_ID_MAX + 1];
  char *params;
  size_t params_len;
  fct_entry_t *inputs;
  size_t ninputs;
  /* loop-owned state */
  jstate_t state;
  bool aborted;     /* ABORT received: drop the outcome */
  bool released;    /* RELEASE sent: drop the outcome */
  bool upload_only; /* re-run only the upload (JOB_ACK missing) */
  bool has_thread;
  pthread_t thr;
  int64_t sent_ms;
  /* shared with the thread */
  _Atomic int cancel;
  _Atomic unsigned permille;
  bool computing; /* holds a compute slot, or has held one (under compute_mu) */
  uint64_t seq;   /* arrival order of the JOB: compute slots go in this order */
  /* the thread's outcome */
  bool failed;
  char code[FCT_PROTO_KIND_MAX + 1];
  char message[FCT_PROTO_TEXT_MAX + 1];
  char *report;
  size_t report_len;
  fct_entry_t *outputs;
  size_t noutputs;
  char scratch[FCT_PATH_MAX];
  double seconds;
} wjob_t;

struct fct_wd
{
  fct_daemon_opts_t o;
  const fct_log_t *log;
  char name[FCT_PROTO_ID_MAX + 1];
  void *ctx;
  bool own_ctx;
  bool curve;
  fct_curve_keypair_t kp;
  char server_pub[FCT_CURVE_Z85_LEN + 1];
  char work[FCT_PATH_MAX - 64];
  char cache_dir[FCT_PATH_MAX];
  char scratch_dir[FCT_PATH_MAX];
  fct_blobcache_t *cache;
  _Atomic uint32_t chunk_max, window; /* from WELCOME */
  int threads_per_job;
  int done_pipe[2]; /* job threads write their wjob_t * to [1] when done */
  /* The flat-field model last loaded (a painting's tiles ship the same
   * flat-model.bin): kept, read-only, for the next job that names the
   * same blob, instead of a 17 MB read and its inverse per tile. */
  pthread_mutex_t model_mu;
  uint8_t model_sha[FCT_SHA_LEN];
  struct fct_flat *model;
  int model_users;
  /* The compute slots (o.slots of them): a job takes one for its fit, so
   * that up to o.prefetch more jobs fetch and upload meanwhile. */
  pthread_mutex_t compute_mu;
  pthread_cond_t compute_cv;
  int compute_free;
  /* The seq of every job waiting for a compute slot (under compute_mu):
   * a free slot goes to the smallest, so jobs compute in the order the
   * coordinator leased them (its priority order). */
  uint64_t waiting[2 * FCT_DAEMON_MAX_SLOTS];
  size_t nwaiting;
  uint64_t next_seq; /* the socket loop's */
};

/* A DEALER to the coordinator with our keys (job threads use their own). */
int fct_wd_dealer (fct_wd_t *wd, void **sock, fct_err_t *err);

/* The job thread: runs j (or only its upload) and writes j to done_pipe. */
void *fct_wd_job_main (void *arg);

/* Frees what a job owns (not the struct's thread). */
void fct_wd_job_free (wjob_t *j);

/* Copies an error code name into a protocol `kind` ("not-found" ->
 * "not_found"). */
void fct_wd_code (fct_code_t code, char out[FCT_PROTO_KIND_MAX + 1]);

#endif
