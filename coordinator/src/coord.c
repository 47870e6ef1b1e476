/* coord.c: the coordinator's loop — outbox, sessions, timers, scheduler
 * and life cycle (facture/coord.h, docs/protocol.md §4–§6).  The handler of
 * each command is in coord_handlers.c; coord_priv.h is what they share.
 *
 * One thread, one ROUTER socket.  Each iteration:
 *   1. poll with a timeout bounded by the next timer;
 *   2. receive up to BATCH messages (or until the outbox holds OUTBOX_MAX
 *      bytes); each is decoded by the codec (a refused one is counted by
 *      reason and dropped) and handled: journal changes go into one open
 *      transaction, replies into the outbox;
 *   3. timers: heartbeats to idle workers, lost workers (silent for
 *      liveness x heartbeat), expired leases (every 250 ms), a resync of
 *      each worker's busy count from the journal (every 2 s);
 *   4. dispatch: lease queued jobs to workers with free slots, the least
 *      busy first, then the one given work longest ago; RECALL for an
 *      idle worker (recall below);
 *   5. flush: commit (one fsync for the whole batch), then send the
 *      outbox.  If the commit fails, the outbox is dropped: nothing that
 *      was not stored is acknowledged, and the peers retry.  (FORGET
 *      flushes in the middle of a batch, co_flush: it deletes blobs only
 *      once the journal no longer lists them durably.)
 *
 * Sends use ZMQ_DONTWAIT with ROUTER_MANDATORY, so a dead or slow peer
 * costs a counted EAGAIN/EHOSTUNREACH, never a stalled loop; a JOB that
 * cannot be sent is released again at once.
 *
 * Worker sessions live in memory only; leases live in the journal, keyed by
 * worker name, so a coordinator restart or a worker reconnect loses none.
 */
#include "coord_priv.h"

#include <errno.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/random.h>
#include <time.h>
#include <zmq.h>

#include "facture/blobstore.h"
#include "facture/curve.h"
#include "facture/json.h"
#include "facture/proto.h"

int64_t
co_mono_ms (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

static int64_t
wall_ms (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_REALTIME, &ts);
  return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* ---------- outbox ---------- */

out_t *
co_enqueue (fct_coord_t *c, const fct_peer_t *peer, const fct_msg_t *m)
{
  if (c->nout == c->capout)
    {
      size_t cap = c->capout ? c->capout * 2 : 64;
      out_t *p = realloc (c->out, cap * sizeof *p);
      if (!p)
        {
          fct_log (&c->log, FCT_LOG_ERROR, "no memory for the outbox; dropping a %s",
                   fct_proto_cmd_name (m->cmd));
          return NULL;
        }
      c->out = p;
      c->capout = cap;
    }
  out_t *o = &c->out[c->nout];
  memset (o, 0, sizeof *o);
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_proto_wire (m, peer, &o->w, &err))
    {
      /* Our own message failed the codec's checks: a bug, logged loudly. */
      fct_log (&c->log, FCT_LOG_ERROR, "internal: cannot encode %s: %s",
               fct_proto_cmd_name (m->cmd), err.msg);
      return NULL;
    }
  c->nout++;
  c->outbytes += o->w.body.len + o->w.data_len + 64;
  return o;
}

void
co_reply (fct_coord_t *c, const fct_peer_t *peer, uint64_t req, int status, const char *text,
          const char *json, size_t json_len)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_REPLY);
  m.req = req;
  m.status = (uint16_t)status;
  snprintf (m.text, sizeof m.text, "%s", text ? text : "");
  m.json = json;
  m.json_len = json_len;
  out_t *o = co_enqueue (c, peer, &m);
  if (o && peer)
    {
      o->is_reply = true;
      o->req = req;
      o->peer = *peer;
    }
}

/* The commit failed: nothing of the batch is stored.  Each request that
 * was to be answered gets 503 with the reason, so a client learns it at
 * once instead of after its timeouts; every other message (JOB, JOB_ACK,
 * ...) is dropped, and its peer retries. */
static void
answer_unavailable (fct_coord_t *c, const char *why)
{
  for (size_t i = 0; i < c->nout; i++)
    {
      out_t *o = &c->out[i];
      if (o->is_reply)
        {
          fct_msg_t m;
          fct_msg_init (&m, FCT_CMD_REPLY);
          m.req = o->req;
          m.status = 503;
          snprintf (m.text, sizeof m.text,
                    "not done: the coordinator could not store it (%.200s); free space on its "
                    "disk or see its log, then retry",
                    why);
          fct_wire_t w;
          fct_err_t e;
          fct_err_clear (&e);
          if (fct_proto_wire (&m, &o->peer, &w, &e) == 0)
            {
              co_count_send (c, &o->peer, fct_proto_send_wire (c->sock, &w, ZMQ_DONTWAIT, &e));
              fct_wire_free (&w);
            }
        }
      fct_wire_free (&o->w);
    }
  c->nout = 0;
  c->outbytes = 0;
}

void
co_disconnect (fct_coord_t *c, const fct_peer_t *peer, const char *why)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_DISCONNECT);
  snprintf (m.text, sizeof m.text, "%s", why);
  co_enqueue (c, peer, &m);
}

void
co_job_ack (fct_coord_t *c, const fct_peer_t *peer, const char *job, uint32_t attempt, int outcome,
            const char *note)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_JOB_ACK);
  snprintf (m.job, sizeof m.job, "%s", job);
  m.attempt = attempt;
  m.outcome = (uint8_t)outcome;
  snprintf (m.text, sizeof m.text, "%s", note ? note : "");
  co_enqueue (c, peer, &m);
}

void
co_abort_job (fct_coord_t *c, const fct_peer_t *peer, const char *job, uint32_t attempt,
              const char *why)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_ABORT);
  snprintf (m.job, sizeof m.job, "%s", job);
  m.attempt = attempt;
  snprintf (m.text, sizeof m.text, "%s", why);
  c->n.aborts++;
  co_enqueue (c, peer, &m);
}

/* ---------- sessions ---------- */

session_t *
co_by_peer (fct_coord_t *c, const fct_peer_t *p)
{
  for (size_t i = 0; i < c->nsess; i++)
    if (c->sess[i].used && c->sess[i].peer.len == p->len
        && memcmp (c->sess[i].peer.id, p->id, p->len) == 0)
      return &c->sess[i];
  return NULL;
}

session_t *
co_by_name (fct_coord_t *c, const char *name)
{
  for (size_t i = 0; i < c->nsess; i++)
    if (c->sess[i].used && strcmp (c->sess[i].name, name) == 0)
      return &c->sess[i];
  return NULL;
}

session_t *
co_new_session (fct_coord_t *c)
{
  for (size_t i = 0; i < c->nsess; i++)
    if (!c->sess[i].used)
      return &c->sess[i];
  if (c->nsess == SESSIONS_MAX)
    return NULL;
  return &c->sess[c->nsess++];
}

void
co_drop_session (fct_coord_t *c, session_t *s)
{
  fct_blobstore_drop_owner (c->blobs, s->peer.id, s->peer.len);
  memset (s, 0, sizeof *s);
}

void
co_busy_dec (fct_coord_t *c, const char *worker)
{
  session_t *s = co_by_name (c, worker);
  if (s && s->busy)
    s->busy--;
  c->may_dispatch = true;
}

/* A journal write inside the batch transaction. */
int
co_txn (fct_coord_t *c, fct_err_t *err)
{
  return fct_journal_begin (c->journal, err);
}

/* Fails every lease of a worker (lost, disconnected, restarted). */
int
co_fail_leases_of (fct_coord_t *c, const char *worker, const char *what, const char *message,
                   fct_err_t *err)
{
  fct_journal_lease_t *l = NULL;
  size_t n = 0;
  if (fct_journal_leased_by (c->journal, worker, &l, &n, err) || co_txn (c, err))
    return -1;
  for (size_t i = 0; i < n; i++)
    {
      int outcome;
      if (fct_journal_fail (c->journal, l[i].job, l[i].attempt, worker, what, what, message,
                            c->wall, &outcome, err))
        {
          free (l);
          return -1;
        }
      c->n.failures++;
      if (outcome == FCT_OUTCOME_HELD)
        c->n.held++;
    }
  free (l);
  c->may_dispatch = true;
  return 0;
}

/* ---------- timers and dispatch ---------- */

static int
timers (fct_coord_t *c, fct_err_t *err)
{
  int64_t dead_after = (int64_t)c->cfg.liveness * c->cfg.heartbeat_ms;
  for (size_t i = 0; i < c->nsess; i++)
    {
      session_t *s = &c->sess[i];
      if (!s->used)
        continue;
      if (c->mono - s->last_recv > dead_after)
        {
          char name[FCT_PROTO_ID_MAX + 1], msg[256];
          snprintf (name, sizeof name, "%s", s->name);
          snprintf (msg, sizeof msg, "worker %s lost: no message for %.1f s", name,
                    (double)(c->mono - s->last_recv) / 1000.0);
          fct_log (&c->log, FCT_LOG_WARN, "%s", msg);
          c->n.lost_workers++;
          co_drop_session (c, s);
          if (co_fail_leases_of (c, name, "lost", msg, err))
            return -1;
          continue;
        }
      if (c->mono - s->last_sent >= (int64_t)c->cfg.heartbeat_ms)
        {
          fct_msg_t h;
          fct_msg_init (&h, FCT_CMD_HEARTBEAT);
          co_enqueue (c, &s->peer, &h);
          s->last_sent = c->mono;
        }
    }
  if (c->mono >= c->next_expiry)
    {
      c->next_expiry = c->mono + EXPIRY_EVERY_MS;
      fct_journal_lease_t *l = NULL;
      size_t n = 0;
      if (fct_journal_expired (c->journal, c->wall, &l, &n, err))
        return -1;
      if (n && co_txn (c, err))
        {
          free (l);
          return -1;
        }
      for (size_t i = 0; i < n; i++)
        {
          int outcome;
          char msg[160];
          snprintf (msg, sizeof msg,
                    "lease of attempt %u expired (not renewed for %lld ms, or ran over %lld ms)",
                    l[i].attempt, (long long)c->cfg.policy.lease_ms,
                    (long long)c->cfg.policy.max_run_ms);
          if (fct_journal_fail (c->journal, l[i].job, l[i].attempt, NULL, "expired", "expired", msg,
                                c->wall, &outcome, err))
            {
              free (l);
              return -1;
            }
          if (outcome == FCT_OUTCOME_STALE)
            continue;
          c->n.lease_expiries++;
          c->n.failures++;
          if (outcome == FCT_OUTCOME_HELD)
            c->n.held++;
          session_t *s = co_by_name (c, l[i].worker);
          if (s)
            {
              co_abort_job (c, &s->peer, l[i].job, l[i].attempt, "lease expired");
              if (s->busy)
                s->busy--;
            }
          c->may_dispatch = true;
        }
      free (l);
    }
  if (c->mono >= c->next_resync)
    {
      c->next_resync = c->mono + RESYNC_EVERY_MS;
      for (size_t i = 0; i < c->nsess; i++)
        {
          session_t *s = &c->sess[i];
          if (!s->used)
            continue;
          fct_journal_lease_t *l = NULL;
          size_t n = 0;
          if (fct_journal_leased_by (c->journal, s->name, &l, &n, err))
            return -1;
          free (l);
          if (s->busy != n)
            c->may_dispatch = true;
          s->busy = (uint32_t)n;
        }
    }
  if (c->wall >= c->next_ready)
    c->may_dispatch = true;
  return 0;
}

/* After dispatch: a worker with nothing to do (every session with a free
 * slot found no job of its kinds) while another holds two or more jobs —
 * one taken ahead of its compute slots (--prefetch) may not have started.
 * The busiest such worker is asked (RECALL) for its newest lease of a kind
 * the idle one runs, once per lease; a job not yet computing comes back
 * with RELEASE and is leased to the idle worker, the least busy first. */
static int
recall (fct_coord_t *c, fct_err_t *err)
{
  session_t *v = NULL; /* the busiest (an idle one is never it: busy 0) */
  for (size_t k = 0; k < c->nsess; k++)
    {
      session_t *s = &c->sess[k];
      if (s->used && !s->gone && s->busy >= 2 && (!v || s->busy > v->busy))
        v = s;
    }
  if (!v)
    return 0;
  for (size_t i = 0; i < c->nsess; i++)
    {
      session_t *idle = &c->sess[i];
      if (!idle->used || idle->gone || idle->busy != 0 || idle->slots == 0)
        continue;
      fct_journal_lease_t l;
      bool found;
      if (fct_journal_newest_lease (c->journal, v->name,
                                    (const char (*)[FCT_PROTO_KIND_MAX + 1]) idle->kinds,
                                    idle->nkinds, &l, &found, err))
        return -1;
      if (!found || (!strcmp (l.job, v->recalled) && l.attempt == v->recalled_attempt))
        continue;
      fct_msg_t m;
      fct_msg_init (&m, FCT_CMD_RECALL);
      snprintf (m.job, sizeof m.job, "%s", l.job);
      m.attempt = l.attempt;
      snprintf (m.text, sizeof m.text, "worker %.200s is idle", idle->name);
      co_enqueue (c, &v->peer, &m);
      snprintf (v->recalled, sizeof v->recalled, "%s", l.job);
      v->recalled_attempt = l.attempt;
      c->n.recalls++;
      fct_log (&c->log, FCT_LOG_INFO, "recall %s attempt %u from %s for idle %s", l.job, l.attempt,
               v->name, idle->name);
    }
  return 0;
}

/* Whether the store's disk is too full to lease (dispatch_reserve_mb):
 * a job's results could not be stored, so its compute would be lost.
 * Logged when it starts, every minute while it lasts, and when it ends. */
static bool
disk_paused (fct_coord_t *c)
{
  if (!c->cfg.dispatch_reserve_mb)
    return false;
  uint64_t free_b = fct_blobstore_free_bytes (c->blobs);
  bool paused = free_b != UINT64_MAX && (free_b >> 20) < c->cfg.dispatch_reserve_mb;
  if (paused && (!c->paused || c->mono - c->paused_logged >= 60000))
    {
      fct_log (&c->log, FCT_LOG_WARN,
               "no new leases: the coordinator's disk (%s) has %llu MB free, under "
               "dispatch_reserve_mb %llu; free some space (facture forget) and leasing resumes",
               c->cfg.state_dir, (unsigned long long)(free_b >> 20),
               (unsigned long long)c->cfg.dispatch_reserve_mb);
      c->paused_logged = c->mono;
    }
  else if (!paused && c->paused)
    fct_log (&c->log, FCT_LOG_INFO, "leasing resumed: %llu MB free",
             (unsigned long long)(free_b >> 20));
  c->paused = paused;
  c->paused_mb = paused ? free_b >> 20 : 0;
  return paused;
}

static int
dispatch (fct_coord_t *c, fct_err_t *err)
{
  if (!c->may_dispatch)
    return 0;
  c->may_dispatch = false;
  if (disk_paused (c))
    {
      c->next_ready = c->wall + 1000; /* look again in a second */
      return 0;
    }
  for (size_t i = 0; i < c->nsess; i++)
    c->sess[i].skip = false;
  for (;;)
    {
      session_t *best = NULL;
      for (size_t i = 0; i < c->nsess; i++)
        {
          session_t *s = &c->sess[i];
          /* the least busy first (an idle worker before one with a
           * slot left), then the one given work longest ago */
          if (s->used && !s->skip && !s->gone && s->busy < s->slots
              && (!best || s->busy < best->busy
                  || (s->busy == best->busy && s->given_work < best->given_work)))
            best = s;
        }
      if (!best)
        break;
      fct_journal_job_t job;
      bool found;
      if (co_txn (c, err)
          || fct_journal_lease (c->journal, (const char (*)[FCT_PROTO_KIND_MAX + 1]) best->kinds,
                                best->nkinds, best->name, c->wall, &job, &found, err))
        return -1;
      if (!found)
        {
          best->skip = true;
          continue;
        }
      out_t *o = co_enqueue (c, &best->peer, &job.msg);
      if (o)
        {
          o->is_job = true;
          snprintf (o->job, sizeof o->job, "%s", job.msg.job);
          o->attempt = job.msg.attempt;
          snprintf (o->worker, sizeof o->worker, "%s", best->name);
        }
      fct_log (&c->log, FCT_LOG_DEBUG, "leased %s attempt %u to %s", job.msg.job, job.msg.attempt,
               best->name);
      fct_journal_job_clear (&job);
      c->n.leases++;
      best->busy++;
      best->given_work = c->mono;
      best->last_sent = c->mono;
    }
  if (recall (c, err))
    return -1;
  int64_t when;
  if (fct_journal_next_ready (c->journal, &when, err))
    return -1;
  /* Jobs ready now but no taker: wait for an event (a slot, a worker)
   * rather than polling the journal in a loop. */
  c->next_ready = when > c->wall ? when : c->wall + 1000;
  return 0;
}

/* Commit, then send.  After a failed commit nothing is sent. */
int
co_flush (fct_coord_t *c, fct_err_t *err)
{
  int rc = 0;
  fct_err_t cerr;
  fct_err_clear (&cerr);
  if (fct_journal_commit (c->journal, &cerr))
    {
      size_t dropped = c->nout;
      answer_unavailable (c, cerr.msg);
      return fct_err_set (err, cerr.code,
                          "journal commit failed, %zu messages not sent (requests answered 503): %s",
                          dropped, cerr.msg);
    }
  c->n.commits++;
  size_t release_n = 0;
  for (size_t i = 0; i < c->nout; i++)
    {
      out_t *o = &c->out[i];
      fct_err_t e;
      fct_err_clear (&e);
      int sent = fct_proto_send_wire (c->sock, &o->w, ZMQ_DONTWAIT, &e);
      co_count_send (c, o->w.has_peer ? &o->w.peer : NULL, sent);
      if (sent != 0)
        {
          if (o->is_job)
            {
              /* The worker never got it: hand the job back at once. */
              int outcome;
              if (!co_txn (c, err)
                  && !fct_journal_release (c->journal, o->job, o->attempt, o->worker,
                                           "JOB could not be sent", c->wall, &outcome, err)
                  && outcome == FCT_OUTCOME_REQUEUED)
                {
                  co_busy_dec (c, o->worker);
                  release_n++;
                }
            }
        }
      fct_wire_free (&o->w);
    }
  c->nout = 0;
  c->outbytes = 0;
  (void)release_n;
  return rc || fct_journal_commit (c->journal, err) ? -1 : 0;
}

int
fct_coord_step (fct_coord_t *c, int timeout_ms, fct_err_t *err)
{
  zmq_pollitem_t item[2]
      = { { c->sock, 0, ZMQ_POLLIN, 0 }, { NULL, c->blob_done_fd, ZMQ_POLLIN, 0 } };
  int64_t now = co_mono_ms ();
  int64_t until = c->next_expiry - now;
  if (until < 0)
    until = 0;
  int t = timeout_ms < 0 || until < timeout_ms ? (int)until : timeout_ms;
  int hb = (int)c->cfg.heartbeat_ms / 4;
  if (t > hb)
    t = hb;
  if (zmq_poll (item, c->blob_done_fd >= 0 ? 2 : 1, t) < 0 && errno != EINTR)
    return fct_err_set (err, FCT_EIO, "poll: %s", zmq_strerror (errno));
  if (c->blob_done_fd >= 0 && (item[1].revents & ZMQ_POLLIN))
    co_blob_done (c);
  c->mono = co_mono_ms ();
  c->wall = wall_ms ();
  int rc = 0;
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_NONE);
  for (int i = 0; i < BATCH && c->outbytes < OUTBOX_MAX && !rc; i++)
    {
      fct_peer_t peer;
      fct_proto_reason_t reason;
      fct_err_t e;
      fct_err_clear (&e);
      int got = fct_proto_recv (c->sock, &peer, &m, ZMQ_DONTWAIT, &reason, &e);
      if (got == 1)
        break;
      if (got < 0)
        {
          if (e.code == FCT_EPROTO)
            {
              c->n.bad_frames++;
              if (reason < FCT_BAD_COUNT_)
                c->n.bad_frames_reason[reason]++;
              fct_log (&c->log, FCT_LOG_DEBUG, "dropped a bad message: %s", e.msg);
              if (reason == FCT_BAD_VERSION && peer.len)
                co_disconnect (c, &peer, e.msg);
              continue;
            }
          if (errno == EINTR)
            break;
          rc = fct_err_set (err, FCT_EIO, "%s", e.msg);
          break;
        }
      c->n.messages_in++;
      rc = co_handle (c, &peer, &m, err);
      fct_msg_clear (&m);
    }
  fct_msg_clear (&m);
  if (!rc)
    rc = timers (c, err);
  if (!rc)
    rc = dispatch (c, err);
  if (rc)
    {
      fct_journal_rollback (c->journal);
      answer_unavailable (c, err && err->msg[0] ? err->msg : "journal error");
      return -1;
    }
  return co_flush (c, err);
}

static bool
stop_flag (void *ctx)
{
  return *(volatile sig_atomic_t *)ctx != 0;
}

int
fct_coord_run (fct_coord_t *c, volatile sig_atomic_t *stop, fct_err_t *err)
{
  return fct_coord_serve (c, stop_flag, (void *)stop, err);
}

int
fct_coord_serve (fct_coord_t *c, bool (*stop) (void *ctx), void *ctx, fct_err_t *err)
{
  int64_t last_log = 0;
  unsigned long unlogged = 0;
  while (!stop (ctx))
    {
      fct_err_t e;
      fct_err_clear (&e);
      if (fct_coord_step (c, 1000, &e))
        {
          if (e.code == FCT_EIO && errno == ETERM)
            return fct_err_set (err, FCT_EIO, "%s", e.msg);
          /* A failed batch was rolled back and not acknowledged; the peers
           * retry.  Keep serving.  A cause that lasts (a full disk) fails
           * every step: one line per 10 s says so, with the count. */
          int64_t now = co_mono_ms ();
          if (!last_log || now - last_log >= 10000)
            {
              if (unlogged)
                fct_log (&c->log, FCT_LOG_ERROR,
                         "%s (and %lu more failed steps since the last "
                         "message)",
                         e.msg, unlogged);
              else
                fct_log (&c->log, FCT_LOG_ERROR, "%s", e.msg);
              last_log = now;
              unlogged = 0;
            }
          else
            unlogged++;
          struct timespec ts = { 0, 100 * 1000 * 1000 };
          nanosleep (&ts, NULL);
        }
    }
  return 0;
}

/* ---------- life cycle ---------- */

static int
setup_socket (fct_coord_t *c, fct_err_t *err)
{
  c->sock = zmq_socket (c->ctx, ZMQ_ROUTER);
  if (!c->sock)
    return fct_err_set (err, FCT_EIO, "zmq_socket: %s", zmq_strerror (errno));
  int one = 1, zero = 0;
  int64_t maxmsg = FCT_PROTO_MSG_MAX;
  zmq_setsockopt (c->sock, ZMQ_ROUTER_MANDATORY, &one, sizeof one);
  zmq_setsockopt (c->sock, ZMQ_LINGER, &zero, sizeof zero);
  zmq_setsockopt (c->sock, ZMQ_MAXMSGSIZE, &maxmsg, sizeof maxmsg);
  bool local = fct_curve_endpoint_is_local (c->cfg.bind);
  bool curve = !strcmp (c->cfg.curve, "on") || (!strcmp (c->cfg.curve, "auto") && !local);
  if (!curve && !local)
    return fct_err_set (err, FCT_EINVAL,
                        "bind = %s leaves this machine but curve = off; set curve = on with "
                        "secret_key and allow_list, or bind to 127.0.0.1",
                        c->cfg.bind);
  if (curve)
    {
      if (!c->cfg.secret_key[0] || !c->cfg.allow_list[0])
        return fct_err_set (err, FCT_EINVAL,
                            "CURVE is on for %s: set secret_key (facture keygen coordinator) and "
                            "allow_list in the config",
                            c->cfg.bind);
      fct_curve_keypair_t kp;
      if (fct_curve_keypair_load (c->cfg.secret_key, &kp, err)
          || fct_zap_new (c->ctx, c->cfg.allow_list, false, &c->log, &c->zap, err)
          || fct_curve_setup_server (c->sock, &kp, err))
        return -1;
      memset (&kp, 0, sizeof kp);
    }
  if (zmq_bind (c->sock, c->cfg.bind) != 0)
    return fct_err_set (err, FCT_EIO, "cannot bind %s: %s; is another coordinator running there?",
                        c->cfg.bind, zmq_strerror (errno));
  size_t len = sizeof c->endpoint;
  if (zmq_getsockopt (c->sock, ZMQ_LAST_ENDPOINT, c->endpoint, &len) != 0)
    snprintf (c->endpoint, sizeof c->endpoint, "%s", c->cfg.bind);
  return 0;
}

int
fct_coord_new (const fct_coord_config_t *cfg, const fct_log_t *log, fct_coord_t **cp,
               fct_err_t *err)
{
  *cp = NULL;
  if (cfg->window < cfg->chunk_max)
    return fct_err_set (err, FCT_EINVAL, "config: window (%u) must be at least chunk_max (%u)",
                        cfg->window, cfg->chunk_max);
  fct_coord_t *c = calloc (1, sizeof *c);
  if (!c)
    return fct_err_set (err, FCT_ENOMEM, "no memory for the coordinator");
  c->blob_done_fd = -1;
  c->cfg = *cfg;
  if (log)
    c->log = *log;
  else
    c->log = (fct_log_t){ NULL, cfg->log_level, "coordinator" };
  c->sess = calloc (SESSIONS_MAX, sizeof *c->sess);
  c->chunk_buf = malloc (FCT_PROTO_CHUNK_MAX);
  if (!c->sess || !c->chunk_buf)
    {
      fct_err_set (err, FCT_ENOMEM, "no memory for the coordinator");
      goto fail;
    }
  if (getrandom (&c->session_id, sizeof c->session_id, 0) != sizeof c->session_id)
    c->session_id = (uint64_t)wall_ms () ^ ((uint64_t)co_mono_ms () << 20);
  char path[FCT_PATH_MAX];
  if (fct_mkdir_p (cfg->state_dir, err))
    goto fail;
  if (fct_path_join (path, sizeof path, cfg->state_dir, "journal.db", err)
      || fct_journal_open (path, &cfg->policy, &c->journal, err))
    goto fail;
  if (fct_path_join (path, sizeof path, cfg->state_dir, "blobs", err)
      || fct_blobstore_open (path, cfg->max_uploads, cfg->disk_reserve_mb << 20, &c->blobs, err)
      || fct_blobstore_start_threads (c->blobs, c->cfg.sync_threads, c->cfg.window,
                                      &c->blob_done_fd, err))
    goto fail;
  size_t n = 0;
  c->wall = wall_ms ();
  if (fct_journal_begin (c->journal, err) || fct_journal_recover (c->journal, c->wall, &n, err)
      || fct_journal_commit (c->journal, err))
    goto fail;
  if (n)
    fct_log (&c->log, FCT_LOG_INFO, "recovery: %zu leased job(s) kept for their workers", n);
  c->ctx = zmq_ctx_new ();
  if (!c->ctx || setup_socket (c, err))
    goto fail;
  if (cfg->endpoint_file[0]
      && fct_write_file (cfg->endpoint_file, c->endpoint, strlen (c->endpoint), err))
    goto fail;
  c->mono = co_mono_ms ();
  c->next_expiry = c->mono;
  c->next_resync = c->mono + RESYNC_EVERY_MS;
  c->may_dispatch = true;
  if (c->cfg.dispatch_reserve_mb && c->cfg.dispatch_reserve_mb < c->cfg.disk_reserve_mb)
    fct_log (&c->log, FCT_LOG_WARN,
             "dispatch_reserve_mb %llu is below disk_reserve_mb %llu: jobs may be leased whose "
             "results the store will refuse; set it above",
             (unsigned long long)c->cfg.dispatch_reserve_mb,
             (unsigned long long)c->cfg.disk_reserve_mb);
  fct_log (&c->log, FCT_LOG_INFO, "coordinator %016" PRIx64 " serving %s, state in %s",
           c->session_id, c->endpoint, cfg->state_dir);
  *cp = c;
  return 0;
fail:
  fct_coord_destroy (&c);
  return -1;
}

const char *
fct_coord_endpoint (const fct_coord_t *c)
{
  return c->endpoint;
}

int
fct_coord_blob_path (const fct_coord_t *c, const uint8_t sha[FCT_SHA_LEN], char *out, size_t cap,
                     fct_err_t *err)
{
  return fct_blobstore_path (c->blobs, sha, out, cap, err);
}

void
fct_coord_counters (const fct_coord_t *c, fct_coord_counters_t *out)
{
  *out = c->n;
}

int
fct_coord_drop_done_inputs (fct_coord_t *c, size_t *n, uint64_t *bytes, fct_err_t *err)
{
  *n = 0;
  *bytes = 0;
  uint8_t *shas = NULL;
  size_t count = 0;
  if (fct_journal_done_inputs (c->journal, &shas, &count, err))
    return -1;
  int rc = 0;
  for (size_t i = 0; i < count && rc == 0; i++)
    {
      int outcome;
      uint64_t b;
      rc = fct_blobstore_remove (c->blobs, shas + i * FCT_SHA_LEN, 0, false, &outcome, &b, err);
      if (rc == 0 && outcome == FCT_BLOB_REMOVED)
        {
          (*n)++;
          *bytes += b;
        }
    }
  free (shas);
  return rc;
}

void
fct_coord_destroy (fct_coord_t **cp)
{
  if (!cp || !*cp)
    return;
  fct_coord_t *c = *cp;
  for (size_t i = 0; i < c->nout; i++)
    fct_wire_free (&c->out[i].w);
  free (c->out);
  if (c->sock)
    zmq_close (c->sock);
  fct_zap_destroy (&c->zap);
  if (c->ctx)
    zmq_ctx_term (c->ctx);
  fct_journal_close (&c->journal);
  fct_blobstore_close (&c->blobs);
  free (c->sess);
  free (c->chunk_buf);
  free (c);
  *cp = NULL;
}
