/* coord.c: the coordinator's loop — sessions, scheduler and message
 * handlers (facture/coord.h, docs/protocol.md §4–§6).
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
 *   4. dispatch: lease queued jobs to workers with free slots, the one
 *      given work longest ago first;
 *   5. flush: commit (one fsync for the whole batch), then send the
 *      outbox.  If the commit fails, the outbox is dropped: nothing that
 *      was not stored is acknowledged, and the peers retry.
 *
 * Sends use ZMQ_DONTWAIT with ROUTER_MANDATORY, so a dead or slow peer
 * costs a counted EAGAIN/EHOSTUNREACH, never a stalled loop; a JOB that
 * cannot be sent is released again at once.
 *
 * Worker sessions live in memory only; leases live in the journal, keyed by
 * worker name, so a coordinator restart or a worker reconnect loses none.
 */
#include "facture/coord.h"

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

#define BATCH 256
#define OUTBOX_MAX (32u << 20)
#define SESSIONS_MAX 4096
#define EXPIRY_EVERY_MS 250
#define RESYNC_EVERY_MS 2000

typedef struct
{
  bool used;
  fct_peer_t peer;
  char name[FCT_PROTO_ID_MAX + 1];
  uint32_t slots, busy, threads, mem_mb;
  char kinds[FCT_PROTO_KINDS_MAX][FCT_PROTO_KIND_MAX + 1];
  size_t nkinds;
  int64_t last_recv, last_sent, given_work; /* monotonic ms */
  bool skip;                                /* no job of its kinds this round */
  bool gone; /* a send found its connection gone: no more JOBs until it is lost or reconnects */
} session_t;

typedef struct
{
  fct_wire_t w;
  bool is_job; /* a JOB: release the lease if it cannot be sent */
  char job[FCT_PROTO_ID_MAX + 1];
  uint32_t attempt;
  char worker[FCT_PROTO_ID_MAX + 1];
} out_t;

struct fct_coord
{
  fct_coord_config_t cfg;
  fct_log_t log;
  void *ctx, *sock;
  fct_zap_t *zap;
  char endpoint[256];
  uint64_t session_id;
  fct_journal_t *journal;
  fct_blobstore_t *blobs;
  session_t *sess;
  size_t nsess;
  out_t *out;
  size_t nout, capout, outbytes;
  fct_coord_counters_t n;
  int64_t mono, wall;
  int64_t next_expiry, next_resync, next_ready;
  bool may_dispatch;
  uint8_t *chunk_buf;
};

static const char *const KINDS[] = { "fit_tile", "noop", "mosaic", "depth",  "register",
                                     "fuse",     "mesh", "export", "render", "technical" };

static int64_t
mono_ms (void)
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

static out_t *
enqueue (fct_coord_t *c, const fct_peer_t *peer, const fct_msg_t *m)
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

static void
reply (fct_coord_t *c, const fct_peer_t *peer, uint64_t req, int status, const char *text,
       const char *json, size_t json_len)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_REPLY);
  m.req = req;
  m.status = (uint16_t)status;
  snprintf (m.text, sizeof m.text, "%s", text ? text : "");
  m.json = json;
  m.json_len = json_len;
  enqueue (c, peer, &m);
}

static void
disconnect (fct_coord_t *c, const fct_peer_t *peer, const char *why)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_DISCONNECT);
  snprintf (m.text, sizeof m.text, "%s", why);
  enqueue (c, peer, &m);
}

static void
job_ack (fct_coord_t *c, const fct_peer_t *peer, const char *job, uint32_t attempt, int outcome,
         const char *note)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_JOB_ACK);
  snprintf (m.job, sizeof m.job, "%s", job);
  m.attempt = attempt;
  m.outcome = (uint8_t)outcome;
  snprintf (m.text, sizeof m.text, "%s", note ? note : "");
  enqueue (c, peer, &m);
}

static void
abort_job (fct_coord_t *c, const fct_peer_t *peer, const char *job, uint32_t attempt,
           const char *why)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_ABORT);
  snprintf (m.job, sizeof m.job, "%s", job);
  m.attempt = attempt;
  snprintf (m.text, sizeof m.text, "%s", why);
  c->n.aborts++;
  enqueue (c, peer, &m);
}

/* ---------- sessions ---------- */

static session_t *
by_peer (fct_coord_t *c, const fct_peer_t *p)
{
  for (size_t i = 0; i < c->nsess; i++)
    if (c->sess[i].used && c->sess[i].peer.len == p->len
        && memcmp (c->sess[i].peer.id, p->id, p->len) == 0)
      return &c->sess[i];
  return NULL;
}

static session_t *
by_name (fct_coord_t *c, const char *name)
{
  for (size_t i = 0; i < c->nsess; i++)
    if (c->sess[i].used && strcmp (c->sess[i].name, name) == 0)
      return &c->sess[i];
  return NULL;
}

static session_t *
new_session (fct_coord_t *c)
{
  for (size_t i = 0; i < c->nsess; i++)
    if (!c->sess[i].used)
      return &c->sess[i];
  if (c->nsess == SESSIONS_MAX)
    return NULL;
  return &c->sess[c->nsess++];
}

static void
drop_session (fct_coord_t *c, session_t *s)
{
  fct_blobstore_drop_owner (c->blobs, s->peer.id, s->peer.len);
  memset (s, 0, sizeof *s);
}

static void
busy_dec (fct_coord_t *c, const char *worker)
{
  session_t *s = by_name (c, worker);
  if (s && s->busy)
    s->busy--;
  c->may_dispatch = true;
}

/* A journal write inside the batch transaction. */
static int
txn (fct_coord_t *c, fct_err_t *err)
{
  return fct_journal_begin (c->journal, err);
}

/* Fails every lease of a worker (lost, disconnected, restarted). */
static int
fail_leases_of (fct_coord_t *c, const char *worker, const char *what, const char *message,
                fct_err_t *err)
{
  fct_journal_lease_t *l = NULL;
  size_t n = 0;
  if (fct_journal_leased_by (c->journal, worker, &l, &n, err) || txn (c, err))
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

/* ---------- handlers ---------- */

static bool
role_ok (const fct_peer_t *p, const char *want1, const char *want2)
{
  if (!p->role[0] || !strcmp (p->role, "local"))
    return true;
  return !strcmp (p->role, want1) || (want2 && !strcmp (p->role, want2));
}

static int
on_ready (fct_coord_t *c, const fct_peer_t *p, const fct_msg_t *m, fct_err_t *err)
{
  if (!role_ok (p, "worker", NULL) || (p->user[0] && strcmp (p->user, m->worker) != 0))
    {
      c->n.identity++;
      fct_log (&c->log, FCT_LOG_WARN, "READY as \"%s\" refused: authenticated as \"%s\" (%s)",
               m->worker, p->user, p->role);
      disconnect (c, p, "READY refused: worker name does not match your key's name and role");
      return 0;
    }
  session_t *old = by_name (c, m->worker);
  if (old && (old->peer.len != p->len || memcmp (old->peer.id, p->id, p->len) != 0))
    {
      disconnect (c, &old->peer, "replaced by a new connection under the same name");
      drop_session (c, old);
    }
  session_t *s = by_peer (c, p);
  if (s && strcmp (s->name, m->worker) != 0)
    drop_session (c, s);
  s = by_peer (c, p);
  if (!s && !(s = new_session (c)))
    {
      disconnect (c, p, "too many workers connected");
      return 0;
    }
  bool fresh = !s->used;
  s->used = true;
  s->peer = *p;
  snprintf (s->name, sizeof s->name, "%s", m->worker);
  s->slots = m->slots;
  s->threads = m->threads;
  s->mem_mb = m->mem_mb;
  s->nkinds = m->nkinds;
  memcpy (s->kinds, m->kinds, sizeof s->kinds);
  s->last_recv = c->mono;
  s->given_work = fresh ? 0 : s->given_work;
  s->gone = false;
  fct_log (&c->log, FCT_LOG_INFO, "worker %s ready: %u slot(s), %u thread(s), %zu job(s) in hand",
           s->name, s->slots, s->threads, m->nrefs);

  fct_msg_t w;
  fct_msg_init (&w, FCT_CMD_WELCOME);
  w.session = c->session_id;
  w.heartbeat_ms = c->cfg.heartbeat_ms;
  w.liveness = (uint8_t)c->cfg.liveness;
  w.chunk_max = c->cfg.chunk_max;
  w.window = c->cfg.window;
  enqueue (c, p, &w);
  s->last_sent = c->mono;

  /* Reconcile: listed and current -> renewed; leased but not listed ->
   * failed; listed but not current -> ABORT. */
  fct_journal_lease_t *l = NULL;
  size_t n = 0;
  if (fct_journal_leased_by (c->journal, s->name, &l, &n, err) || txn (c, err))
    {
      free (l);
      return -1;
    }
  s->busy = 0;
  for (size_t i = 0; i < n; i++)
    {
      bool listed = false;
      for (size_t k = 0; k < m->nrefs; k++)
        if (!strcmp (m->refs[k].job, l[i].job) && m->refs[k].attempt == l[i].attempt)
          listed = true;
      if (listed)
        {
          bool renewed;
          if (fct_journal_renew (c->journal, l[i].job, l[i].attempt, s->name, c->wall, 0, NULL,
                                 &renewed, err))
            goto fail;
          s->busy++;
        }
      else
        {
          int outcome;
          if (fct_journal_fail (c->journal, l[i].job, l[i].attempt, s->name, "lost", "lost",
                                "worker reconnected without this job", c->wall, &outcome, err))
            goto fail;
          c->n.failures++;
          if (outcome == FCT_OUTCOME_HELD)
            c->n.held++;
        }
    }
  for (size_t k = 0; k < m->nrefs; k++)
    {
      bool current = false;
      for (size_t i = 0; i < n; i++)
        if (!strcmp (m->refs[k].job, l[i].job) && m->refs[k].attempt == l[i].attempt)
          current = true;
      if (!current)
        abort_job (c, p, m->refs[k].job, m->refs[k].attempt, "this attempt is not leased to you");
    }
  free (l);
  c->may_dispatch = true;
  return 0;
fail:
  free (l);
  return -1;
}

static session_t *
need_session (fct_coord_t *c, const fct_peer_t *p)
{
  session_t *s = by_peer (c, p);
  if (!s)
    {
      c->n.no_session++;
      disconnect (c, p, "no session; send READY");
    }
  return s;
}

static int
renew_refs (fct_coord_t *c, session_t *s, const fct_msg_t *m, fct_err_t *err)
{
  for (size_t k = 0; k < m->nrefs; k++)
    {
      bool renewed;
      if (txn (c, err)
          || fct_journal_renew (c->journal, m->refs[k].job, m->refs[k].attempt, s->name, c->wall,
                                m->refs[k].permille, NULL, &renewed, err))
        return -1;
      if (!renewed)
        abort_job (c, &s->peer, m->refs[k].job, m->refs[k].attempt,
                   "this attempt is not leased to you (re-leased, canceled or unknown)");
    }
  return 0;
}

static bool
report_ok (const fct_msg_t *m, char *why, size_t cap)
{
  if (!m->json_len)
    return true;
  fct_json_t *root = NULL;
  fct_err_t e;
  fct_err_clear (&e);
  if (fct_json_parse (m->json, m->json_len, NULL, "RESULT.report", &root, &e))
    {
      snprintf (why, cap, "%s", e.msg);
      return false;
    }
  bool obj = fct_json_type (root) == FCT_JSON_OBJECT;
  fct_json_free (&root);
  if (!obj)
    snprintf (why, cap, "RESULT.report must be a JSON object");
  return obj;
}

static int
on_result (fct_coord_t *c, session_t *s, const fct_msg_t *m, fct_err_t *err)
{
  /* Every output must already be in the store, with its size. */
  for (size_t i = 0; i < m->nentries; i++)
    {
      uint64_t size;
      if (!fct_blobstore_has (c->blobs, m->entries[i].sha, &size) || size != m->entries[i].size)
        {
          c->n.missing_results++;
          char note[FCT_PROTO_TEXT_MAX];
          snprintf (note, sizeof note, "output %s is not in the blob store; upload it and resend",
                    m->entries[i].name);
          job_ack (c, &s->peer, m->job, m->attempt, FCT_OUTCOME_MISSING, note);
          return 0;
        }
    }
  char why[FCT_ERR_MSG_MAX];
  if (txn (c, err))
    return -1;
  if (!report_ok (m, why, sizeof why))
    {
      int outcome;
      if (fct_journal_fail (c->journal, m->job, m->attempt, s->name, "invalid", "proto", why,
                            c->wall, &outcome, err))
        return -1;
      c->n.invalid_results++;
      if (outcome != FCT_OUTCOME_STALE)
        {
          c->n.failures++;
          busy_dec (c, s->name);
        }
      job_ack (c, &s->peer, m->job, m->attempt, FCT_OUTCOME_INVALID, why);
      return 0;
    }
  int outcome;
  if (fct_journal_result (c->journal, m, s->name, c->wall, &outcome, err))
    return -1;
  const char *note = "";
  if (outcome == FCT_OUTCOME_STORED)
    {
      c->n.results++;
      busy_dec (c, s->name);
      note = "stored";
    }
  else if (outcome == FCT_OUTCOME_DUPLICATE)
    {
      c->n.duplicate_results++;
      note = "the job already has a result; this one is ignored";
    }
  else
    {
      c->n.stale_results++;
      note = "this attempt is no longer leased to you; result ignored";
    }
  job_ack (c, &s->peer, m->job, m->attempt, outcome, note);
  return 0;
}

static int
on_fail (fct_coord_t *c, session_t *s, const fct_msg_t *m, fct_err_t *err)
{
  int outcome;
  if (txn (c, err)
      || fct_journal_fail (c->journal, m->job, m->attempt, s->name, "failed", m->code, m->text,
                           c->wall, &outcome, err))
    return -1;
  if (outcome != FCT_OUTCOME_STALE)
    {
      c->n.failures++;
      busy_dec (c, s->name);
      if (outcome == FCT_OUTCOME_HELD)
        {
          c->n.held++;
          fct_log (&c->log, FCT_LOG_WARN, "job %s held after attempt %u: %s: %s", m->job,
                   m->attempt, m->code, m->text);
        }
    }
  job_ack (c, &s->peer, m->job, m->attempt, outcome,
           outcome == FCT_OUTCOME_HELD    ? "held: no attempts left"
           : outcome == FCT_OUTCOME_STALE ? "this attempt is no longer leased to you"
                                          : "requeued with back-off");
  return 0;
}

static int
on_release (fct_coord_t *c, session_t *s, const fct_msg_t *m, fct_err_t *err)
{
  int outcome;
  if (txn (c, err)
      || fct_journal_release (c->journal, m->job, m->attempt, s->name, m->text, c->wall, &outcome,
                              err))
    return -1;
  if (outcome == FCT_OUTCOME_REQUEUED)
    {
      c->n.releases++;
      busy_dec (c, s->name);
    }
  job_ack (c, &s->peer, m->job, m->attempt, outcome,
           outcome == FCT_OUTCOME_REQUEUED ? "requeued"
                                           : "this attempt is no longer leased to you");
  return 0;
}

static void
on_blob (fct_coord_t *c, const fct_peer_t *p, const fct_msg_t *m)
{
  fct_msg_t r;
  char note[FCT_PROTO_TEXT_MAX];
  fct_err_t err;
  fct_err_clear (&err);
  switch (m->cmd)
    {
    case FCT_CMD_BLOB_HAVE:
      {
        uint8_t present[FCT_PROTO_HASHES_MAX];
        for (size_t i = 0; i < m->nhashes; i++)
          present[i] = fct_blobstore_has (c->blobs, m->hashes[i], NULL) ? 1 : 0;
        fct_msg_init (&r, FCT_CMD_BLOB_HAVE_REP);
        r.req = m->req;
        r.present = present;
        r.npresent = m->nhashes;
        enqueue (c, p, &r);
        return;
      }
    case FCT_CMD_PUT_BEGIN:
      {
        int status;
        uint64_t offset;
        if (fct_blobstore_put_begin (c->blobs, p->id, p->len, m->sha, m->size, &status, &offset,
                                     note, sizeof note, &err))
          fct_log (&c->log, FCT_LOG_ERROR, "blob store: %s", err.msg);
        fct_msg_init (&r, FCT_CMD_PUT_STATE);
        r.req = m->req;
        memcpy (r.sha, m->sha, FCT_SHA_LEN);
        r.status = (uint16_t)status;
        r.offset = offset;
        r.window = status == FCT_PUT_SEND ? c->cfg.window : 0;
        r.chunk_max = status == FCT_PUT_SEND ? c->cfg.chunk_max : 0;
        snprintf (r.text, sizeof r.text, "%s", note);
        enqueue (c, p, &r);
        return;
      }
    case FCT_CMD_PUT_CHUNK:
      {
        int status;
        uint64_t next;
        if (m->data_len > c->cfg.chunk_max)
          {
            status = FCT_PUTACK_RESYNC;
            next = m->offset;
            snprintf (note, sizeof note, "chunk of %zu bytes over chunk_max %u", m->data_len,
                      c->cfg.chunk_max);
            fct_blobstore_drop_owner (c->blobs, p->id, p->len);
          }
        else if (fct_blobstore_put_chunk (c->blobs, p->id, p->len, m->sha, m->offset, m->data,
                                          m->data_len, &status, &next, note, sizeof note))
          fct_log (&c->log, FCT_LOG_ERROR, "blob store: %s", note);
        c->n.blob_bytes_in += status == FCT_PUTACK_RESYNC ? 0 : m->data_len;
        if (status == FCT_PUTACK_STORED)
          c->n.blobs_stored++;
        if (status == FCT_PUTACK_BAD_HASH)
          c->n.blob_bad_hash++;
        fct_msg_init (&r, FCT_CMD_PUT_ACK);
        r.req = m->req;
        memcpy (r.sha, m->sha, FCT_SHA_LEN);
        r.status = (uint16_t)status;
        r.offset = next;
        snprintf (r.text, sizeof r.text, "%s", note);
        enqueue (c, p, &r);
        return;
      }
    case FCT_CMD_GET:
      {
        size_t got = 0;
        uint64_t size = 0;
        int status;
        size_t len = m->length < c->cfg.chunk_max ? m->length : c->cfg.chunk_max;
        fct_blobstore_read (c->blobs, m->sha, m->offset, len, c->chunk_buf, &got, &size, &status);
        fct_msg_init (&r, FCT_CMD_CHUNK);
        r.req = m->req;
        memcpy (r.sha, m->sha, FCT_SHA_LEN);
        r.status = (uint16_t)status;
        r.offset = m->offset;
        r.size = size;
        r.data = c->chunk_buf;
        r.data_len = status == FCT_CHUNK_OK ? got : 0;
        c->n.blob_bytes_out += r.data_len;
        enqueue (c, p, &r);
        return;
      }
    default: return;
    }
}

static bool
known_kind (const char *k)
{
  for (size_t i = 0; i < sizeof KINDS / sizeof KINDS[0]; i++)
    if (!strcmp (KINDS[i], k))
      return true;
  return false;
}

static void
write_counters (fct_coord_t *c, fct_jw_t *w)
{
  const fct_coord_counters_t *n = &c->n;
  struct
  {
    const char *name;
    uint64_t v;
  } const T[] = {
    { "bad_frames", n->bad_frames },
    { "bad_frames_frames", n->bad_frames_reason[FCT_BAD_FRAMES] },
    { "bad_frames_signature", n->bad_frames_reason[FCT_BAD_SIGNATURE] },
    { "bad_frames_version", n->bad_frames_reason[FCT_BAD_VERSION] },
    { "bad_frames_command", n->bad_frames_reason[FCT_BAD_COMMAND] },
    { "bad_frames_field", n->bad_frames_reason[FCT_BAD_FIELD] },
    { "bad_frames_size", n->bad_frames_reason[FCT_BAD_SIZE] },
    { "unexpected", n->unexpected },
    { "identity", n->identity },
    { "no_session", n->no_session },
    { "messages_in", n->messages_in },
    { "messages_out", n->messages_out },
    { "send_eagain", n->send_eagain },
    { "send_fail", n->send_fail },
    { "submits", n->submits },
    { "submits_dup", n->submits_dup },
    { "submits_conflict", n->submits_conflict },
    { "leases", n->leases },
    { "releases", n->releases },
    { "results", n->results },
    { "duplicate_results", n->duplicate_results },
    { "stale_results", n->stale_results },
    { "missing_results", n->missing_results },
    { "invalid_results", n->invalid_results },
    { "failures", n->failures },
    { "lost_workers", n->lost_workers },
    { "lease_expiries", n->lease_expiries },
    { "held", n->held },
    { "canceled", n->canceled },
    { "retried", n->retried },
    { "aborts", n->aborts },
    { "blob_bytes_in", n->blob_bytes_in },
    { "blob_bytes_out", n->blob_bytes_out },
    { "blobs_stored", n->blobs_stored },
    { "blob_bad_hash", n->blob_bad_hash },
    { "commits", n->commits },
  };
  fct_jw_key (w, "counters");
  fct_jw_object_begin (w);
  for (size_t i = 0; i < sizeof T / sizeof T[0]; i++)
    {
      fct_jw_key (w, T[i].name);
      fct_jw_int (w, (long long)T[i].v);
    }
  fct_jw_object_end (w);
}

static void
write_workers (fct_coord_t *c, fct_jw_t *w)
{
  fct_jw_key (w, "workers");
  fct_jw_array_begin (w);
  for (size_t i = 0; i < c->nsess; i++)
    {
      session_t *s = &c->sess[i];
      if (!s->used)
        continue;
      fct_jw_object_begin (w);
      fct_jw_key (w, "name");
      fct_jw_string (w, s->name);
      fct_jw_key (w, "slots");
      fct_jw_int (w, s->slots);
      fct_jw_key (w, "busy");
      fct_jw_int (w, s->busy);
      fct_jw_key (w, "threads");
      fct_jw_int (w, s->threads);
      fct_jw_key (w, "last_seen_ms");
      fct_jw_int (w, c->mono - s->last_recv);
      fct_jw_key (w, "kinds");
      fct_jw_array_begin (w);
      for (size_t k = 0; k < s->nkinds; k++)
        fct_jw_string (w, s->kinds[k]);
      fct_jw_array_end (w);
      fct_jw_object_end (w);
    }
  fct_jw_array_end (w);
}

static int
on_status (fct_coord_t *c, const fct_peer_t *p, const fct_msg_t *m, fct_err_t *err)
{
  fct_jw_t w;
  fct_jw_init (&w);
  w.max = FCT_PROTO_REPLY_JSON_MAX;
  fct_jw_object_begin (&w);
  int status = 200;
  if (m->scope == FCT_SCOPE_FARM)
    {
      char hex[17];
      snprintf (hex, sizeof hex, "%016" PRIx64, c->session_id);
      fct_jw_key (&w, "session");
      fct_jw_string (&w, hex);
      write_counters (c, &w);
    }
  if (m->scope == FCT_SCOPE_FARM || (m->flags & FCT_STATUS_WORKERS))
    write_workers (c, &w);
  if (fct_journal_status (c->journal, m->scope, m->id, m->tile, m->flags, c->wall, &w, &status,
                          err))
    {
      fct_jw_free (&w);
      return -1;
    }
  fct_jw_object_end (&w);
  if (w.failed)
    reply (c, p, m->req, 500, "status document over 8 MiB; ask for a narrower scope", NULL, 0);
  else if (status == 404)
    reply (c, p, m->req, 404, "no such collection, painting, tile or job", NULL, 0);
  else
    reply (c, p, m->req, 200, "ok", w.buf, w.len);
  fct_jw_free (&w);
  return 0;
}

static int
on_request (fct_coord_t *c, const fct_peer_t *p, const fct_msg_t *m, fct_err_t *err)
{
  char note[FCT_PROTO_TEXT_MAX + 1] = "";
  char body[512];
  int status = 200;
  if (m->cmd != FCT_CMD_STATUS && !role_ok (p, "agent", "client"))
    {
      c->n.identity++;
      reply (c, p, m->req, 400, "your key's role may not send this request", NULL, 0);
      return 0;
    }
  switch (m->cmd)
    {
    case FCT_CMD_SUBMIT:
      if (!known_kind (m->kind))
        {
          snprintf (
              note, sizeof note,
              "SUBMIT.kind \"%s\" is not a job kind of this coordinator (fit_tile, noop, ...)",
              m->kind);
          reply (c, p, m->req, 400, note, NULL, 0);
          return 0;
        }
      /* Every input must be stored already, or the job could only fail. */
      for (size_t i = 0; i < m->nentries; i++)
        {
          uint64_t size;
          if (!fct_blobstore_has (c->blobs, m->entries[i].sha, &size) || size != m->entries[i].size)
            {
              snprintf (
                  note, sizeof note,
                  "SUBMIT %s: input %s is not in the blob store (or has another size); upload it "
                  "first (PUT_BEGIN)",
                  m->job, m->entries[i].name);
              reply (c, p, m->req, 400, note, NULL, 0);
              return 0;
            }
        }
      if (txn (c, err)
          || fct_journal_submit (c->journal, m, c->wall, &status, note, sizeof note, err))
        return -1;
      c->n.submits++;
      if (status == 208)
        c->n.submits_dup++;
      if (status == 409)
        c->n.submits_conflict++;
      if (status == 201)
        c->may_dispatch = true;
      snprintf (body, sizeof body, "{\"job\": \"%s\"}", m->job); /* ids need no escaping */
      reply (c, p, m->req, status, note, body, strlen (body));
      return 0;
    case FCT_CMD_DECLARE:
      if (txn (c, err)
          || fct_journal_declare (c->journal, m, c->wall, &status, note, sizeof note, err))
        return -1;
      reply (c, p, m->req, status, note, NULL, 0);
      return 0;
    case FCT_CMD_PRIORITY:
      if (txn (c, err)
          || fct_journal_set_priority (c->journal, m->painting, m->priority, &status, err))
        return -1;
      reply (c, p, m->req, status, status == 200 ? "priority set" : "no such painting", NULL, 0);
      return 0;
    case FCT_CMD_CANCEL:
      {
        size_t changed, naborted;
        fct_journal_lease_t *ab = NULL;
        if (txn (c, err)
            || fct_journal_cancel (c->journal, m->scope, m->id, m->tile, c->wall, &status, &changed,
                                   &ab, &naborted, err))
          return -1;
        for (size_t i = 0; i < naborted; i++)
          {
            session_t *s = by_name (c, ab[i].worker);
            if (s)
              {
                abort_job (c, &s->peer, ab[i].job, ab[i].attempt, "canceled by request");
                if (s->busy)
                  s->busy--;
              }
          }
        free (ab);
        c->n.canceled += changed;
        snprintf (body, sizeof body, "{\"changed\": %zu}", changed);
        reply (c, p, m->req, status, status == 200 ? "canceled" : "nothing matches", body,
               strlen (body));
        c->may_dispatch = true;
        return 0;
      }
    case FCT_CMD_RETRY:
      {
        size_t changed;
        if (txn (c, err)
            || fct_journal_retry (c->journal, m->scope, m->id, m->tile, c->wall, &status, &changed,
                                  err))
          return -1;
        c->n.retried += changed;
        snprintf (body, sizeof body, "{\"changed\": %zu}", changed);
        reply (c, p, m->req, status,
               status == 200   ? "queued again"
               : status == 409 ? "the job is done; a done job is not retried"
                               : "nothing matches",
               body, strlen (body));
        c->may_dispatch = true;
        return 0;
      }
    case FCT_CMD_STATUS: return on_status (c, p, m, err);
    default: return 0;
    }
}

static int
handle (fct_coord_t *c, const fct_peer_t *p, const fct_msg_t *m, fct_err_t *err)
{
  session_t *s = by_peer (c, p);
  if (s)
    s->last_recv = c->mono; /* any message counts as a heartbeat */
  switch (m->cmd)
    {
    case FCT_CMD_READY: return on_ready (c, p, m, err);
    case FCT_CMD_HEARTBEAT:
      if (!(s = need_session (c, p)))
        return 0;
      return renew_refs (c, s, m, err);
    case FCT_CMD_PROGRESS:
      {
        if (!(s = need_session (c, p)))
          return 0;
        bool renewed;
        if (txn (c, err)
            || fct_journal_renew (c->journal, m->job, m->attempt, s->name, c->wall, m->permille,
                                  m->text, &renewed, err))
          return -1;
        if (!renewed)
          abort_job (c, p, m->job, m->attempt, "this attempt is not leased to you");
        return 0;
      }
    case FCT_CMD_RESULT:
      if (!(s = need_session (c, p)))
        return 0;
      return on_result (c, s, m, err);
    case FCT_CMD_FAIL:
      if (!(s = need_session (c, p)))
        return 0;
      return on_fail (c, s, m, err);
    case FCT_CMD_RELEASE:
      if (!(s = need_session (c, p)))
        return 0;
      return on_release (c, s, m, err);
    case FCT_CMD_DISCONNECT:
      if (s)
        {
          fct_log (&c->log, FCT_LOG_INFO, "worker %s disconnected: %s", s->name, m->text);
          char msg[FCT_PROTO_TEXT_MAX + 64];
          snprintf (msg, sizeof msg, "worker disconnected: %s", m->text);
          char name[FCT_PROTO_ID_MAX + 1];
          snprintf (name, sizeof name, "%s", s->name);
          drop_session (c, s);
          return fail_leases_of (c, name, "lost", msg, err);
        }
      return 0;
    case FCT_CMD_BLOB_HAVE:
    case FCT_CMD_PUT_BEGIN:
    case FCT_CMD_PUT_CHUNK:
    case FCT_CMD_GET: on_blob (c, p, m); return 0;
    case FCT_CMD_SUBMIT:
    case FCT_CMD_DECLARE:
    case FCT_CMD_STATUS:
    case FCT_CMD_CANCEL:
    case FCT_CMD_RETRY:
    case FCT_CMD_PRIORITY: return on_request (c, p, m, err);
    default:
      /* Commands the coordinator sends, never receives. */
      c->n.unexpected++;
      return 0;
    }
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
          drop_session (c, s);
          if (fail_leases_of (c, name, "lost", msg, err))
            return -1;
          continue;
        }
      if (c->mono - s->last_sent >= (int64_t)c->cfg.heartbeat_ms)
        {
          fct_msg_t h;
          fct_msg_init (&h, FCT_CMD_HEARTBEAT);
          enqueue (c, &s->peer, &h);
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
      if (n && txn (c, err))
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
          session_t *s = by_name (c, l[i].worker);
          if (s)
            {
              abort_job (c, &s->peer, l[i].job, l[i].attempt, "lease expired");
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

static int
dispatch (fct_coord_t *c, fct_err_t *err)
{
  if (!c->may_dispatch)
    return 0;
  c->may_dispatch = false;
  for (size_t i = 0; i < c->nsess; i++)
    c->sess[i].skip = false;
  for (;;)
    {
      session_t *best = NULL;
      for (size_t i = 0; i < c->nsess; i++)
        {
          session_t *s = &c->sess[i];
          if (s->used && !s->skip && !s->gone && s->busy < s->slots
              && (!best || s->given_work < best->given_work))
            best = s;
        }
      if (!best)
        break;
      fct_journal_job_t job;
      bool found;
      if (txn (c, err)
          || fct_journal_lease (c->journal, (const char (*)[FCT_PROTO_KIND_MAX + 1]) best->kinds,
                                best->nkinds, best->name, c->wall, &job, &found, err))
        return -1;
      if (!found)
        {
          best->skip = true;
          continue;
        }
      out_t *o = enqueue (c, &best->peer, &job.msg);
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
  int64_t when;
  if (fct_journal_next_ready (c->journal, &when, err))
    return -1;
  /* Jobs ready now but no taker: wait for an event (a slot, a worker)
   * rather than polling the journal in a loop. */
  c->next_ready = when > c->wall ? when : c->wall + 1000;
  return 0;
}

/* Commit, then send.  After a failed commit nothing is sent. */
static int
flush (fct_coord_t *c, fct_err_t *err)
{
  int rc = 0;
  fct_err_t cerr;
  fct_err_clear (&cerr);
  if (fct_journal_commit (c->journal, &cerr))
    {
      fct_log (&c->log, FCT_LOG_ERROR, "journal commit failed, %zu replies dropped: %s", c->nout,
               cerr.msg);
      for (size_t i = 0; i < c->nout; i++)
        fct_wire_free (&c->out[i].w);
      c->nout = 0;
      c->outbytes = 0;
      return fct_err_set (err, cerr.code, "%s", cerr.msg);
    }
  c->n.commits++;
  size_t release_n = 0;
  for (size_t i = 0; i < c->nout; i++)
    {
      out_t *o = &c->out[i];
      fct_err_t e;
      fct_err_clear (&e);
      if (fct_proto_send_wire (c->sock, &o->w, ZMQ_DONTWAIT, &e) == 0)
        c->n.messages_out++;
      else
        {
          int why = errno;
          if (why == EAGAIN)
            c->n.send_eagain++;
          else
            c->n.send_fail++;
          if (why == EHOSTUNREACH && o->w.has_peer)
            {
              session_t *gone = by_peer (c, &o->w.peer);
              if (gone)
                gone->gone = true;
            }
          if (o->is_job)
            {
              /* The worker never got it: hand the job back at once. */
              int outcome;
              if (!txn (c, err)
                  && !fct_journal_release (c->journal, o->job, o->attempt, o->worker,
                                           "JOB could not be sent", c->wall, &outcome, err)
                  && outcome == FCT_OUTCOME_REQUEUED)
                {
                  busy_dec (c, o->worker);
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
  zmq_pollitem_t item = { c->sock, 0, ZMQ_POLLIN, 0 };
  int64_t now = mono_ms ();
  int64_t until = c->next_expiry - now;
  if (until < 0)
    until = 0;
  int t = timeout_ms < 0 || until < timeout_ms ? (int)until : timeout_ms;
  int hb = (int)c->cfg.heartbeat_ms / 4;
  if (t > hb)
    t = hb;
  if (zmq_poll (&item, 1, t) < 0 && errno != EINTR)
    return fct_err_set (err, FCT_EIO, "poll: %s", zmq_strerror (errno));
  c->mono = mono_ms ();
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
                disconnect (c, &peer, e.msg);
              continue;
            }
          if (errno == EINTR)
            break;
          rc = fct_err_set (err, FCT_EIO, "%s", e.msg);
          break;
        }
      c->n.messages_in++;
      rc = handle (c, &peer, &m, err);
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
      for (size_t i = 0; i < c->nout; i++)
        fct_wire_free (&c->out[i].w);
      c->nout = 0;
      c->outbytes = 0;
      return -1;
    }
  return flush (c, err);
}

int
fct_coord_run (fct_coord_t *c, volatile sig_atomic_t *stop, fct_err_t *err)
{
  while (!*stop)
    {
      fct_err_t e;
      fct_err_clear (&e);
      if (fct_coord_step (c, 1000, &e))
        {
          /* A failed batch was rolled back and not acknowledged; the peers
           * retry.  Keep serving unless the socket itself is gone. */
          fct_log (&c->log, FCT_LOG_ERROR, "%s", e.msg);
          if (e.code == FCT_EIO && errno == ETERM)
            return fct_err_set (err, FCT_EIO, "%s", e.msg);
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
    c->session_id = (uint64_t)wall_ms () ^ ((uint64_t)mono_ms () << 20);
  char path[FCT_PATH_MAX];
  if (fct_mkdir_p (cfg->state_dir, err))
    goto fail;
  if (fct_path_join (path, sizeof path, cfg->state_dir, "journal.db", err)
      || fct_journal_open (path, &cfg->policy, &c->journal, err))
    goto fail;
  if (fct_path_join (path, sizeof path, cfg->state_dir, "blobs", err)
      || fct_blobstore_open (path, cfg->max_uploads, cfg->disk_reserve_mb << 20, &c->blobs, err))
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
  c->mono = mono_ms ();
  c->next_expiry = c->mono;
  c->next_resync = c->mono + RESYNC_EVERY_MS;
  c->may_dispatch = true;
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

void
fct_coord_counters (const fct_coord_t *c, fct_coord_counters_t *out)
{
  *out = c->n;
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
