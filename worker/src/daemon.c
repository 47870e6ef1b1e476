/* daemon.c: the worker's socket loop (facture/daemon.h).
 *
 * One thread owns the control DEALER and every wjob_t.  It polls three
 * things: the DEALER, the pipe on which job threads hand finished jobs
 * back, and the stop fd.  The poll timeout is the time to the next
 * heartbeat, so the loop wakes at least every heartbeat_ms however long a
 * fit runs — that is the point of computing in other threads
 * (../shared/reference/jobfarm.md 1.6).
 *
 * Heartbeats: a HEARTBEAT listing every job held (with its permille) goes
 * out every heartbeat_ms while jobs are held (it renews their leases,
 * docs/protocol.md §4), and after heartbeat_ms of silence otherwise.  The
 * coordinator is lost after liveness x heartbeat_ms without any message;
 * then the socket is closed and a new one opened after a back-off of 1 s
 * doubling to 32 s (Paranoid Pirate), READY listing the jobs still held.
 *
 * Outcomes are sent when ready and again after every WELCOME until a
 * JOB_ACK answers them (the coordinator deduplicates, docs/protocol.md §5),
 * and once more if no JOB_ACK came within 10 s on a live session.
 */
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <malloc.h>
#include <poll.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>
#include <zmq.h>

#include "daemon_internal.h"
#include "facture/blobclient.h"
#include "facture/flatfield.h"
#include "facture/pool.h"

#define BACKOFF_MIN_MS 1000
#define BACKOFF_MAX_MS 32000
#define RESEND_MS 10000
#define SEND_RETRY_MS 20 /* after a send refused for want of a pipe */
#define STOP_ACK_WAIT_MS 5000

static const char *const OUTCOME[]
    = { "stored", "duplicate", "stale", "missing", "requeued", "held", "invalid" };

static int64_t
now_ms (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

void
fct_daemon_opts_default (fct_daemon_opts_t *o)
{
  memset (o, 0, sizeof *o);
  o->endpoint = "tcp://127.0.0.1:5570";
  o->stop_fd = -1;
  o->nice = FCT_DAEMON_NICE;
  o->disk_free = FCT_DAEMON_DISK_FREE;
}

int
fct_wd_dealer (fct_wd_t *wd, void **sock, fct_err_t *err)
{
  return fct_curve_dealer (wd->ctx, wd->o.endpoint, wd->curve ? &wd->kp : NULL, wd->server_pub,
                           sock, err);
}

typedef struct
{
  fct_wd_t *wd;
  void *sock;
  bool session;
  uint32_t hb_ms;
  int liveness;
  int64_t last_recv, last_send, last_hb;
  int64_t retry_at; /* no send attempt before this (a refused send waits) */
  int backoff;
  wjob_t *jobs;
  int answered;
  bool stopping;
  bool ready_pending; /* READY not yet taken by the socket (still connecting) */
  int64_t stop_deadline;
  char kinds[FCT_PROTO_KINDS_MAX][FCT_PROTO_KIND_MAX + 1];
  size_t nkinds;
  fct_ref_t refs[FCT_PROTO_REFS_MAX]; /* scratch for READY / HEARTBEAT */
} loop_t;

static bool
send_msg (loop_t *L, const fct_msg_t *m)
{
  if (!L->sock)
    return false;
  fct_err_t err;
  fct_err_clear (&err);
  /* DONTWAIT: with ZMQ_IMMEDIATE and no connection the message is dropped
   * (EAGAIN); everything we send is repeated until answered. */
  if (fct_proto_send (L->sock, NULL, m, ZMQ_DONTWAIT, &err) != 0)
    {
      if (zmq_errno () != EAGAIN)
        fct_log (L->wd->log, FCT_LOG_WARN, "send %s: %s", fct_proto_cmd_name (m->cmd), err.msg);
      L->retry_at = now_ms () + SEND_RETRY_MS;
      return false;
    }
  L->last_send = now_ms ();
  return true;
}

static size_t
held_refs (loop_t *L, fct_ref_t *refs, size_t cap)
{
  size_t n = 0;
  for (wjob_t *j = L->jobs; j && n < cap; j = j->next)
    {
      if (j->released || j->aborted)
        continue;
      snprintf (refs[n].job, sizeof refs[n].job, "%s", j->job);
      refs[n].attempt = j->attempt;
      unsigned p = atomic_load (&j->permille);
      refs[n].permille = (uint16_t)(p > 1000 ? 1000 : p);
      n++;
    }
  return n;
}

static void
send_ready (loop_t *L)
{
  fct_wd_t *wd = L->wd;
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_READY);
  snprintf (m.worker, sizeof m.worker, "%s", wd->name);
  m.slots = (uint16_t)(wd->o.slots + wd->o.prefetch); /* the jobs we take */
  m.threads = (uint16_t)wd->o.threads;
  m.mem_mb = wd->o.mem_mb;
  m.heartbeat_ms = wd->o.heartbeat_ms;
  for (size_t i = 0; i < L->nkinds; i++)
    snprintf (m.kinds[i], sizeof m.kinds[i], "%s", L->kinds[i]);
  m.nkinds = L->nkinds;
  m.refs = L->refs;
  m.nrefs = held_refs (L, L->refs, FCT_PROTO_REFS_MAX);
  L->ready_pending = !send_msg (L, &m);
  if (!L->ready_pending)
    fct_log (wd->log, FCT_LOG_INFO, "READY sent to %s (%zu jobs held)", wd->o.endpoint, m.nrefs);
}

static void
send_heartbeat (loop_t *L)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_HEARTBEAT);
  m.refs = L->refs;
  m.nrefs = held_refs (L, L->refs, FCT_PROTO_REFS_MAX);
  send_msg (L, &m);
  L->last_hb = now_ms ();
}

static void
send_release (loop_t *L, const char *job, uint32_t attempt, const char *reason)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_RELEASE);
  snprintf (m.job, sizeof m.job, "%s", job);
  m.attempt = attempt;
  snprintf (m.text, sizeof m.text, "%s", reason);
  send_msg (L, &m);
  fct_log (L->wd->log, FCT_LOG_INFO, "RELEASE job=%s attempt=%" PRIu32 " (%s)", job, attempt,
           reason);
}

static void
send_outcome (loop_t *L, wjob_t *j)
{
  fct_msg_t m;
  fct_msg_init (&m, j->failed ? FCT_CMD_FAIL : FCT_CMD_RESULT);
  snprintf (m.job, sizeof m.job, "%s", j->job);
  m.attempt = j->attempt;
  if (j->failed)
    {
      snprintf (m.code, sizeof m.code, "%s", j->code);
      snprintf (m.text, sizeof m.text, "%s", j->message);
    }
  else
    {
      m.json = j->report;
      m.json_len = j->report_len;
      m.entries = j->outputs;
      m.nentries = j->noutputs;
    }
  j->state = J_AWAIT_ACK;
  j->sent_ms = now_ms ();
  send_msg (L, &m);
}

static void
remove_scratch (wjob_t *j)
{
  if (j->scratch[0] && fct_is_dir (j->scratch))
    {
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_rm_rf (j->scratch, &err) != 0)
        fct_log (j->wd->log, FCT_LOG_WARN, "%s", err.msg);
    }
}

/* Unlinks and frees a job whose thread has been joined. */
static void
forget (loop_t *L, wjob_t *j)
{
  for (wjob_t **pp = &L->jobs; *pp; pp = &(*pp)->next)
    if (*pp == j)
      {
        *pp = j->next;
        break;
      }
  remove_scratch (j);
  fct_wd_job_free (j);
}

static wjob_t *
find_job (loop_t *L, const char *job, uint32_t attempt)
{
  for (wjob_t *j = L->jobs; j; j = j->next)
    if (strcmp (j->job, job) == 0 && j->attempt == attempt)
      return j;
  return NULL;
}

static int
running (loop_t *L, bool count_released)
{
  int n = 0;
  for (wjob_t *j = L->jobs; j; j = j->next)
    if (j->state == J_RUNNING && (count_released || (!j->released && !j->aborted)))
      n++;
  return n;
}

static int
start_thread (loop_t *L, wjob_t *j)
{
  atomic_store (&j->cancel, 0);
  if (!j->upload_only)
    j->computing = false; /* no thread of it runs yet */
  j->state = J_RUNNING;
  /* An explicit stack size keeps a slot's stack in glibc's stack cache
   * (about 40 MiB): 32 default 8 MiB stacks overflow it, so every job paid
   * an mmap + mprotect + munmap and the TLB shootdowns that go with them. */
  pthread_attr_t attr;
  int rc = pthread_attr_init (&attr);
  if (rc == 0)
    rc = pthread_attr_setstacksize (&attr, FCT_WD_JOB_STACK);
  if (rc == 0)
    rc = pthread_create (&j->thr, &attr, fct_wd_job_main, j);
  pthread_attr_destroy (&attr);
  if (rc != 0)
    {
      fct_log (L->wd->log, FCT_LOG_ERROR, "job %s: cannot start a thread (%s)", j->job,
               strerror (rc));
      j->has_thread = false;
      return -1;
    }
  j->has_thread = true;
  return 0;
}

static void
on_job (loop_t *L, const fct_msg_t *m)
{
  fct_wd_t *wd = L->wd;
  if (find_job (L, m->job, m->attempt))
    return; /* a repeat of a JOB we hold */
  /* A new attempt of a job we still run: the coordinator has given up on
   * the old one (its ABORT may follow).  The new attempt supersedes it and
   * the old one no longer takes a slot. */
  for (wjob_t *o = L->jobs, *next; o; o = next)
    {
      next = o->next;
      if (strcmp (o->job, m->job) != 0 || o->aborted)
        continue;
      fct_log (wd->log, FCT_LOG_INFO, "job %s: attempt %" PRIu32 " supersedes %" PRIu32, m->job,
               m->attempt, o->attempt);
      if (o->state == J_RUNNING)
        {
          o->aborted = true;
          atomic_store (&o->cancel, 1);
        }
      else
        forget (L, o);
    }
  if (L->stopping)
    {
      send_release (L, m->job, m->attempt, "worker stopping");
      return;
    }
  if (running (L, false) >= wd->o.slots + wd->o.prefetch)
    {
      send_release (L, m->job, m->attempt, "no free slot");
      return;
    }
  wjob_t *j = calloc (1, sizeof *j);
  if (!j)
    {
      send_release (L, m->job, m->attempt, "worker out of memory");
      return;
    }
  j->wd = wd;
  snprintf (j->job, sizeof j->job, "%s", m->job);
  snprintf (j->kind, sizeof j->kind, "%s", m->kind);
  snprintf (j->painting, sizeof j->painting, "%s", m->painting);
  snprintf (j->tile, sizeof j->tile, "%s", m->tile);
  j->attempt = m->attempt;
  j->lease_ms = m->lease_ms;
  if (m->json_len)
    {
      j->params = malloc (m->json_len);
      if (j->params)
        memcpy (j->params, m->json, m->json_len);
      j->params_len = m->json_len;
    }
  if (m->nentries)
    {
      j->inputs = calloc (m->nentries, sizeof *j->inputs);
      if (j->inputs)
        memcpy (j->inputs, m->entries, m->nentries * sizeof *j->inputs);
      j->ninputs = m->nentries;
    }
  if ((m->json_len && !j->params) || (m->nentries && !j->inputs))
    {
      fct_wd_job_free (j);
      send_release (L, m->job, m->attempt, "worker out of memory");
      return;
    }
  snprintf (j->scratch, sizeof j->scratch, "%.3900s/%s.%" PRIu32, wd->scratch_dir, j->job,
            j->attempt);
  remove_scratch (j);
  j->seq = wd->next_seq++;
  j->next = L->jobs;
  L->jobs = j;
  fct_log (wd->log, FCT_LOG_DEBUG, "JOB job=%s attempt=%" PRIu32 " kind=%s inputs=%zu", j->job,
           j->attempt, j->kind, j->ninputs);
  if (start_thread (L, j) != 0)
    {
      forget (L, j);
      send_release (L, m->job, m->attempt, "worker cannot start a thread");
    }
}

static void
on_job_done (loop_t *L, wjob_t *j)
{
  pthread_join (j->thr, NULL);
  j->has_thread = false;
  if (j->aborted || j->released)
    {
      fct_log (L->wd->log, FCT_LOG_INFO, "job %s attempt %" PRIu32 ": outcome dropped (%s)", j->job,
               j->attempt, j->aborted ? "aborted" : "handed back");
      forget (L, j);
      return;
    }
  if (j->failed)
    fct_log (L->wd->log, FCT_LOG_WARN, "job %s attempt %" PRIu32 " failed: %s: %s", j->job,
             j->attempt, j->code, j->message);
  j->state = J_FINISHED;
  if (L->session)
    send_outcome (L, j);
}

static void
on_ack (loop_t *L, const fct_msg_t *m)
{
  wjob_t *j = find_job (L, m->job, m->attempt);
  const char *name = m->outcome < sizeof OUTCOME / sizeof OUTCOME[0] ? OUTCOME[m->outcome] : "?";
  fct_log (L->wd->log, FCT_LOG_INFO, "RESULT job=%s attempt=%" PRIu32 " outcome=%s%s%s", m->job,
           m->attempt, name, m->text[0] ? " note=" : "", m->text);
  if (!j)
    return;
  if (m->outcome == FCT_OUTCOME_MISSING && j->state == J_AWAIT_ACK && !j->failed)
    {
      j->upload_only = true;
      if (start_thread (L, j) != 0)
        j->state = J_FINISHED; /* try the RESULT again later */
      return;
    }
  if (j->state == J_RUNNING)
    return; /* an answer to our RELEASE; the thread is still winding down */
  L->answered++;
  forget (L, j);
}

static void
on_abort (loop_t *L, const fct_msg_t *m)
{
  wjob_t *j = find_job (L, m->job, m->attempt);
  fct_log (L->wd->log, FCT_LOG_INFO, "ABORT job=%s attempt=%" PRIu32 ": %s", m->job, m->attempt,
           m->text);
  if (!j)
    return;
  if (j->state == J_RUNNING)
    {
      j->aborted = true;
      atomic_store (&j->cancel, 1);
    }
  else
    forget (L, j);
}

static bool
recallable (const wjob_t *j)
{
  return j->state == J_RUNNING && !j->released && !j->aborted && !j->upload_only;
}

/* RECALL: the coordinator has an idle worker and no queued job for it.  A
 * job that has not taken a compute slot (its inputs still coming, or
 * waiting for a slot) is handed back with RELEASE: the one named, or, when
 * that one computes (the slots need not go in lease order), the newest
 * other job of its kind that has not started; if none, nothing.  The
 * test and the cancel are one step under compute_mu, so compute_acquire
 * either took the slot before (the job stays) or sees the cancel (it never
 * starts). */
static void
on_recall (loop_t *L, const fct_msg_t *m)
{
  fct_wd_t *wd = L->wd;
  wjob_t *named = find_job (L, m->job, m->attempt), *give = NULL;
  pthread_mutex_lock (&wd->compute_mu);
  if (named && recallable (named) && !named->computing)
    give = named;
  /* Another of the same kind (the idle worker runs the named one's). */
  for (wjob_t *j = L->jobs; j && !give && named; j = j->next)
    if (j != named && recallable (j) && !j->computing && !strcmp (j->kind, named->kind))
      give = j; /* the list is newest first */
  if (give)
    atomic_store (&give->cancel, 1);
  pthread_cond_broadcast (&wd->compute_cv);
  pthread_mutex_unlock (&wd->compute_mu);
  if (!give)
    {
      fct_log (wd->log, FCT_LOG_INFO,
               "RECALL job=%s attempt=%" PRIu32 ": kept, no job of its kind is waiting", m->job,
               m->attempt);
      return;
    }
  give->released = true;
  send_release (L, give->job, give->attempt, "recalled before it started");
}

static void
close_sock (loop_t *L)
{
  if (L->sock)
    zmq_close (L->sock);
  L->sock = NULL;
  L->session = false;
}

static void
on_message (loop_t *L, const fct_msg_t *m)
{
  fct_wd_t *wd = L->wd;
  switch (m->cmd)
    {
    case FCT_CMD_WELCOME:
      L->session = true;
      L->hb_ms = m->heartbeat_ms;
      L->liveness = m->liveness;
      atomic_store (&wd->chunk_max, m->chunk_max);
      atomic_store (&wd->window, m->window);
      L->backoff = BACKOFF_MIN_MS;
      fct_log (wd->log, FCT_LOG_INFO,
               "WELCOME: session %016" PRIx64 ", heartbeat %" PRIu32 " ms x %u", m->session,
               m->heartbeat_ms, (unsigned)m->liveness);
      for (wjob_t *j = L->jobs; j; j = j->next)
        if ((j->state == J_FINISHED || j->state == J_AWAIT_ACK) && !j->released && !j->aborted)
          send_outcome (L, j);
      break;
    case FCT_CMD_HEARTBEAT: break;
    case FCT_CMD_DISCONNECT:
      fct_log (wd->log, FCT_LOG_WARN, "DISCONNECT from the coordinator: %s", m->text);
      if (strstr (m->text, "no session"))
        {
          L->session = false;
          send_ready (L);
        }
      else
        {
          close_sock (L);
          L->last_recv = 0; /* reconnect with back-off */
        }
      break;
    case FCT_CMD_JOB: on_job (L, m); break;
    case FCT_CMD_JOB_ACK: on_ack (L, m); break;
    case FCT_CMD_ABORT: on_abort (L, m); break;
    case FCT_CMD_RECALL: on_recall (L, m); break;
    default: fct_log (wd->log, FCT_LOG_DEBUG, "ignored %s", fct_proto_cmd_name (m->cmd)); break;
    }
}

static void
begin_stop (loop_t *L, const char *why)
{
  if (L->stopping)
    return;
  L->stopping = true;
  L->stop_deadline = now_ms () + STOP_ACK_WAIT_MS;
  fct_log (L->wd->log, FCT_LOG_INFO, "stopping (%s): %s", why,
           L->wd->o.finish_on_stop ? "finishing running jobs" : "handing running jobs back");
  if (L->wd->o.finish_on_stop)
    return;
  for (wjob_t *j = L->jobs; j; j = j->next)
    if (j->state == J_RUNNING && !j->released && !j->aborted)
      {
        send_release (L, j->job, j->attempt, "worker stopping");
        j->released = true;
        atomic_store (&j->cancel, 1);
      }
}

static bool
stop_done (loop_t *L)
{
  if (!L->stopping)
    return false;
  for (wjob_t *j = L->jobs; j; j = j->next)
    {
      if (j->released || j->aborted)
        continue;
      if (j->state == J_RUNNING)
        return false; /* finish_on_stop: wait for it */
      if (now_ms () < L->stop_deadline)
        return false; /* an outcome not yet acknowledged */
    }
  return true;
}

static void
drain_done_pipe (loop_t *L)
{
  for (;;)
    {
      wjob_t *j;
      ssize_t r = read (L->wd->done_pipe[0], &j, sizeof j);
      if (r != (ssize_t)sizeof j)
        break;
      on_job_done (L, j);
    }
}

static void
drain_stop_fd (loop_t *L)
{
  char buf[256];
  while (read (L->wd->o.stop_fd, buf, sizeof buf) > 0)
    ;
  begin_stop (L, "asked to stop");
}

/* Polls the control socket (when open), the done pipe and the stop fd. */
static void
poll_once (loop_t *L, long timeout_ms)
{
  zmq_pollitem_t it[3];
  int n = 0, isock = -1, ipipe, istop = -1;
  if (L->sock)
    {
      it[n] = (zmq_pollitem_t){ L->sock, 0, ZMQ_POLLIN, 0 };
      isock = n++;
    }
  it[n] = (zmq_pollitem_t){ NULL, L->wd->done_pipe[0], ZMQ_POLLIN, 0 };
  ipipe = n++;
  if (L->wd->o.stop_fd >= 0)
    {
      it[n] = (zmq_pollitem_t){ NULL, L->wd->o.stop_fd, ZMQ_POLLIN, 0 };
      istop = n++;
    }
  if (timeout_ms < 0)
    timeout_ms = 0;
  int rc = zmq_poll (it, n, timeout_ms);
  if (rc <= 0)
    return;
  if (it[ipipe].revents & ZMQ_POLLIN)
    drain_done_pipe (L);
  if (istop >= 0 && (it[istop].revents & ZMQ_POLLIN))
    drain_stop_fd (L);
  if (isock >= 0 && L->sock && (it[isock].revents & ZMQ_POLLIN))
    for (int k = 0; k < 1000 && L->sock; k++)
      {
        fct_msg_t m;
        fct_err_t err;
        fct_err_clear (&err);
        fct_proto_reason_t reason;
        int r = fct_proto_recv (L->sock, NULL, &m, ZMQ_DONTWAIT, &reason, &err);
        if (r == 1)
          break;
        if (r < 0)
          {
            if (err.code == FCT_EPROTO)
              {
                L->last_recv = now_ms ();
                fct_log (L->wd->log, FCT_LOG_WARN, "dropped a bad message (%s): %s",
                         fct_proto_reason_name (reason), err.msg);
                continue;
              }
            break;
          }
        L->last_recv = now_ms ();
        on_message (L, &m);
        fct_msg_clear (&m);
      }
}

static int
setup (fct_wd_t *wd, const fct_daemon_opts_t *opts, fct_err_t *err)
{
  wd->o = *opts;
  wd->log = opts->log;
  wd->done_pipe[0] = wd->done_pipe[1] = -1;
  pthread_mutex_init (&wd->model_mu, NULL);
  pthread_mutex_init (&wd->compute_mu, NULL);
  pthread_cond_init (&wd->compute_cv, NULL);
  if (!wd->o.endpoint || !wd->o.endpoint[0])
    return fct_err_set (err, FCT_EINVAL,
                        "no coordinator endpoint; pass --coordinator tcp://HOST:PORT");
  if (wd->o.slots <= 0)
    wd->o.slots = 1;
  if (wd->o.slots > FCT_DAEMON_MAX_SLOTS)
    return fct_err_set (err, FCT_EINVAL, "--slots %d: at most %d", wd->o.slots,
                        FCT_DAEMON_MAX_SLOTS);
  if (wd->o.transfer_streams == 0)
    wd->o.transfer_streams = FCT_DAEMON_STREAMS;
  if (wd->o.transfer_streams < 1 || wd->o.transfer_streams > FCT_DAEMON_MAX_STREAMS)
    return fct_err_set (err, FCT_EINVAL, "--transfer-streams %d: must be 1..%d",
                        wd->o.transfer_streams, FCT_DAEMON_MAX_STREAMS);
  if (wd->o.prefetch < 0 || wd->o.prefetch > FCT_DAEMON_MAX_SLOTS)
    return fct_err_set (err, FCT_EINVAL, "--prefetch %d: must be 0..%d", wd->o.prefetch,
                        FCT_DAEMON_MAX_SLOTS);
  wd->compute_free = wd->o.slots;
  if (wd->o.threads <= 0)
    wd->o.threads = fct_cpu_count ();
  if (wd->o.threads > 4096)
    wd->o.threads = 4096;
  wd->threads_per_job = wd->o.threads / wd->o.slots > 0 ? wd->o.threads / wd->o.slots : 1;
  if (wd->o.heartbeat_ms == 0)
    wd->o.heartbeat_ms = 1000;
  if (wd->o.heartbeat_ms < 100 || wd->o.heartbeat_ms > 60000)
    return fct_err_set (err, FCT_EINVAL, "--heartbeat-ms %" PRIu32 ": must be 100..60000",
                        wd->o.heartbeat_ms);
  if (wd->o.mem_mb == 0)
    {
      FILE *f = fopen ("/proc/meminfo", "r");
      unsigned long kb = 0;
      if (f)
        {
          if (fscanf (f, "MemTotal: %lu kB", &kb) != 1)
            kb = 0;
          fclose (f);
        }
      wd->o.mem_mb = (uint32_t)(kb / 1024);
    }
  if (wd->o.key_path)
    {
      if (!wd->o.server_key_path)
        return fct_err_set (err, FCT_EINVAL, "--key needs --server-key (the coordinator's .pub)");
      fct_curve_keypair_t srv;
      if (fct_curve_keypair_load (wd->o.key_path, &wd->kp, err) != 0
          || fct_curve_keypair_load (wd->o.server_key_path, &srv, err) != 0)
        return -1;
      if (!wd->kp.secret_z85[0])
        return fct_err_set (err, FCT_EINVAL, "%s: has no secret key; pass the .key file",
                            wd->o.key_path);
      memcpy (wd->server_pub, srv.public_z85, sizeof wd->server_pub);
      wd->curve = true;
    }
  if (!wd->curve && !fct_curve_endpoint_is_local (wd->o.endpoint))
    return fct_err_set (err, FCT_EINVAL,
                        "%s is not on this machine: CURVE is required; pass "
                        "--key FILE.key and --server-key coordinator.pub",
                        wd->o.endpoint);
  if (wd->o.name)
    snprintf (wd->name, sizeof wd->name, "%s", wd->o.name);
  else if (wd->o.key_path)
    {
      const char *b = strrchr (wd->o.key_path, '/');
      snprintf (wd->name, sizeof wd->name, "%s", b ? b + 1 : wd->o.key_path);
      char *dot = strrchr (wd->name, '.');
      if (dot)
        *dot = '\0';
    }
  else
    {
      char host[64] = "worker";
      gethostname (host, sizeof host - 1);
      host[sizeof host - 1] = '\0';
      snprintf (wd->name, sizeof wd->name, "%s-%ld", host, (long)getpid ());
    }
  if (!fct_proto_valid_id (wd->name, strlen (wd->name)))
    return fct_err_set (err, FCT_EINVAL,
                        "worker name \"%s\": use letters, digits and ._:@+=- "
                        "(pass --name)",
                        wd->name);
  if (wd->o.work_dir)
    snprintf (wd->work, sizeof wd->work, "%s", wd->o.work_dir);
  else
    snprintf (wd->work, sizeof wd->work, "/tmp/facture-worker-%s", wd->name);
  snprintf (wd->cache_dir, sizeof wd->cache_dir, "%s/cache", wd->work);
  snprintf (wd->scratch_dir, sizeof wd->scratch_dir, "%s/scratch", wd->work);
  /* Scratch left by a crash holds nothing we still need. */
  if (fct_is_dir (wd->scratch_dir) && fct_rm_rf (wd->scratch_dir, err) != 0)
    return -1;
  if (fct_mkdir_p (wd->scratch_dir, err) != 0
      || fct_blobcache_open (wd->cache_dir, wd->o.cache_max ? wd->o.cache_max : (8ull << 30),
                             &wd->cache, err)
             != 0)
    return -1;
  if (pipe (wd->done_pipe) != 0)
    return fct_err_errno (err, errno, "pipe");
  fcntl (wd->done_pipe[0], F_SETFL, O_NONBLOCK);
  fcntl (wd->done_pipe[0], F_SETFD, FD_CLOEXEC);
  fcntl (wd->done_pipe[1], F_SETFD, FD_CLOEXEC);
  if (wd->o.stop_fd >= 0)
    fcntl (wd->o.stop_fd, F_SETFL, fcntl (wd->o.stop_fd, F_GETFL) | O_NONBLOCK);
  wd->ctx = wd->o.zmq_ctx;
  if (!wd->ctx)
    {
      wd->ctx = zmq_ctx_new ();
      wd->own_ctx = true;
      if (!wd->ctx)
        return fct_err_set (err, FCT_EINTERNAL, "zmq_ctx_new: %s", zmq_strerror (zmq_errno ()));
    }
  atomic_store (&wd->chunk_max, FCT_BLOB_CHUNK_DEFAULT);
  atomic_store (&wd->window, FCT_BLOB_WINDOW_DEFAULT);
  return 0;
}

static int
parse_kinds (loop_t *L, const char *list, fct_err_t *err)
{
  const char *p = list ? list : "fit_tile,noop";
  while (*p)
    {
      size_t n = strcspn (p, ",");
      if (n == 0 || n > FCT_PROTO_KIND_MAX || !fct_proto_valid_kind (p, n))
        return fct_err_set (err, FCT_EINVAL, "--kinds: \"%.*s\" is not a job kind", (int)n, p);
      if (L->nkinds == FCT_PROTO_KINDS_MAX)
        return fct_err_set (err, FCT_EINVAL, "--kinds: at most %d", FCT_PROTO_KINDS_MAX);
      memcpy (L->kinds[L->nkinds], p, n);
      L->kinds[L->nkinds++][n] = '\0';
      p += n;
      if (*p == ',')
        p++;
    }
  if (L->nkinds == 0)
    return fct_err_set (err, FCT_EINVAL, "--kinds: empty");
  return 0;
}

static void
teardown (fct_wd_t *wd, loop_t *L)
{
  /* Released or aborted jobs may still be computing: wait for them (the
   * fit cannot be interrupted; fetch, upload and noop stop early). */
  while (L && L->jobs)
    {
      wjob_t *j = L->jobs;
      if (j->has_thread)
        {
          pthread_join (j->thr, NULL);
          j->has_thread = false;
          /* Its pointer is in the pipe too; the pipe is closed below. */
        }
      forget (L, j);
    }
  if (L)
    close_sock (L);
  if (wd->done_pipe[0] >= 0)
    close (wd->done_pipe[0]);
  if (wd->done_pipe[1] >= 0)
    close (wd->done_pipe[1]);
  fct_blobcache_destroy (&wd->cache);
  fct_flat_destroy (&wd->model);
  pthread_mutex_destroy (&wd->model_mu);
  pthread_cond_destroy (&wd->compute_cv);
  pthread_mutex_destroy (&wd->compute_mu);
  if (wd->own_ctx && wd->ctx)
    zmq_ctx_term (wd->ctx);
  wd->ctx = NULL;
}

/* A worker runs job after job of the same sizes, so it keeps the memory of
 * one job for the next: glibc's malloc would map each large buffer (a
 * fit's strips, its maps) afresh and unmap it at free, and every page of
 * a fresh mapping is faulted in and zeroed again.  On the VMs this was
 * measured on a fault costs about 12 us (0.34 GB/s; tests/bench/farm
 * prints the faults), which was a tenth of a 1224x816 fit's CPU time.
 * With mmap off and no trimming, freed blocks stay in the heap and are
 * handed out again: bench_farm (c), one worker, 8 tiles, run side by side
 * under GLIBC_TUNABLES: worker CPU 13.63 / 12.06 s and 103 k / 89 k
 * faults, against 11.53 / 11.46 s and 56 k / 52 k.  The worker's resident
 * size stays at its largest job's peak, which its memory slots already
 * budget.  Once per process (`facture run` runs several workers in one),
 * after the blob client's own tuning so that it cannot undo this. */
static void
keep_memory_once (void)
{
  fct_blob_tune_malloc ();
  mallopt (M_MMAP_MAX, 0);
  mallopt (M_TRIM_THRESHOLD, INT32_MAX);
}

int
fct_daemon_run (const fct_daemon_opts_t *opts, fct_err_t *err)
{
  static pthread_once_t keep_memory = PTHREAD_ONCE_INIT;
  pthread_once (&keep_memory, keep_memory_once);
  fct_wd_t *wd = calloc (1, sizeof *wd);
  loop_t *L = calloc (1, sizeof *L);
  if (!wd || !L)
    {
      free (wd);
      free (L);
      return fct_err_set (err, FCT_ENOMEM, "no memory for the worker");
    }
  if (setup (wd, opts, err) != 0 || parse_kinds (L, opts->kinds, err) != 0)
    {
      teardown (wd, NULL);
      free (wd);
      free (L);
      return -1;
    }
  L->wd = wd;
  L->hb_ms = wd->o.heartbeat_ms;
  L->liveness = 3;
  L->backoff = BACKOFF_MIN_MS;
  fct_log (wd->log, FCT_LOG_INFO,
           "worker %s: %d slot(s) + %d prefetched, %d thread(s) per job, %s, cache %s", wd->name,
           wd->o.slots, wd->o.prefetch, wd->threads_per_job,
           wd->curve ? "CURVE" : "loopback without CURVE", wd->cache_dir);
  int rc = 0;
  while (!stop_done (L))
    {
      if (!L->sock)
        {
          if (fct_wd_dealer (wd, &L->sock, err) != 0)
            {
              rc = -1;
              break;
            }
          L->session = false;
          L->last_recv = now_ms ();
          send_ready (L);
        }
      int64_t t = now_ms ();
      if (L->ready_pending && !L->session)
        send_ready (L); /* the connection may be up now */
      int64_t next_hb = L->last_send + L->hb_ms;
      if (L->jobs && L->last_hb + L->hb_ms < next_hb)
        next_hb = L->last_hb + L->hb_ms;
      if (L->ready_pending && next_hb > t + 20)
        next_hb = t + 20;
      /* A send refused for want of a pipe is tried again in 20 ms, not at
       * once: last_send then stays old and next_hb long past, and this loop
       * spun at a zero poll timeout while the coordinator was away. */
      if (next_hb < L->retry_at)
        next_hb = L->retry_at;
      poll_once (L, (long)(next_hb - t > 0 ? next_hb - t : 0));
      t = now_ms ();
      if (L->sock && t - L->last_recv > (int64_t)L->liveness * L->hb_ms)
        {
          fct_log (wd->log, FCT_LOG_WARN,
                   "coordinator lost (no message for %.1f s); reconnecting "
                   "in %.1f s",
                   (double)(t - L->last_recv) / 1000.0, L->backoff / 1000.0);
          close_sock (L);
        }
      if (!L->sock)
        {
          if (L->stopping)
            {
              /* Nobody to hand jobs back to: their leases will expire. */
              if (stop_done (L) || now_ms () >= L->stop_deadline)
                break;
            }
          int64_t until = now_ms () + L->backoff;
          while (now_ms () < until && !(L->stopping && stop_done (L)))
            poll_once (L, (long)(until - now_ms ()));
          L->backoff = L->backoff * 2 > BACKOFF_MAX_MS ? BACKOFF_MAX_MS : L->backoff * 2;
          continue;
        }
      /* No heartbeat before WELCOME: it would overtake nothing but could
       * reach the coordinator before our READY is handled. */
      if (L->session && (t - L->last_send >= L->hb_ms || (L->jobs && t - L->last_hb >= L->hb_ms)))
        send_heartbeat (L);
      else if (!L->session && !L->ready_pending && t - L->last_send >= (int64_t)2 * L->hb_ms)
        send_ready (L); /* READY unanswered (lost on a reconnecting pipe): again */
      if (L->session)
        for (wjob_t *j = L->jobs; j; j = j->next)
          if (j->state == J_AWAIT_ACK && t - j->sent_ms > RESEND_MS && !j->released)
            send_outcome (L, j);
      if (wd->o.max_jobs > 0 && L->answered >= wd->o.max_jobs && !L->stopping)
        {
          wd->o.finish_on_stop = true;
          begin_stop (L, "max jobs reached");
        }
    }
  if (L->sock)
    {
      fct_msg_t m;
      fct_msg_init (&m, FCT_CMD_DISCONNECT);
      snprintf (m.text, sizeof m.text, "worker %s stopping", wd->name);
      send_msg (L, &m);
      /* Give the DISCONNECT a moment to leave (LINGER is 0). */
      zmq_pollitem_t it = { L->sock, 0, ZMQ_POLLIN, 0 };
      zmq_poll (&it, 1, 100);
    }
  fct_log (wd->log, FCT_LOG_INFO, "worker %s stopped", wd->name);
  teardown (wd, L);
  free (wd);
  free (L);
  return rc;
}
