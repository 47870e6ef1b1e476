/* coord_handlers.c: the coordinator's handler of each received command
 * (docs/protocol.md §3–§6), called by the loop in coord.c inside the batch
 * transaction.  A handler checks the sender's role and session, applies the
 * change to the journal (whose SQL checks state, attempt and holder), and
 * queues its answer in the outbox, which coord.c sends only after the
 * commit.  Blob replies, which depend on no journal change, are sent at
 * once (see blob_reply).  FORGET commits and sends what is queued before
 * it deletes blobs (on_forget).  A handler returns -1 only for our own failures
 * (journal I/O): the whole batch is then rolled back and nothing of it
 * acknowledged.
 */
#include "coord_priv.h"

#include <errno.h>
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <zmq.h>

static const char *const KINDS[] = { "fit_tile", "noop", "mosaic", "depth",  "register",
                                     "fuse",     "mesh", "export", "render", "technical" };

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
      co_disconnect (c, p, "READY refused: worker name does not match your key's name and role");
      return 0;
    }
  session_t *old = co_by_name (c, m->worker);
  if (old && (old->peer.len != p->len || memcmp (old->peer.id, p->id, p->len) != 0))
    {
      co_disconnect (c, &old->peer, "replaced by a new connection under the same name");
      co_drop_session (c, old);
    }
  session_t *s = co_by_peer (c, p);
  if (s && strcmp (s->name, m->worker) != 0)
    co_drop_session (c, s);
  s = co_by_peer (c, p);
  if (!s && !(s = co_new_session (c)))
    {
      co_disconnect (c, p, "too many workers connected");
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
  co_enqueue (c, p, &w);
  s->last_sent = c->mono;

  /* Reconcile: listed and current -> renewed; leased but not listed ->
   * failed; listed but not current -> ABORT. */
  fct_journal_lease_t *l = NULL;
  size_t n = 0;
  if (fct_journal_leased_by (c->journal, s->name, &l, &n, err) || co_txn (c, err))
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
        co_abort_job (c, p, m->refs[k].job, m->refs[k].attempt,
                      "this attempt is not leased to you");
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
  session_t *s = co_by_peer (c, p);
  if (!s)
    {
      c->n.no_session++;
      co_disconnect (c, p, "no session; send READY");
    }
  return s;
}

static int
renew_refs (fct_coord_t *c, session_t *s, const fct_msg_t *m, fct_err_t *err)
{
  for (size_t k = 0; k < m->nrefs; k++)
    {
      bool renewed;
      if (co_txn (c, err)
          || fct_journal_renew (c->journal, m->refs[k].job, m->refs[k].attempt, s->name, c->wall,
                                m->refs[k].permille, NULL, &renewed, err))
        return -1;
      if (!renewed)
        co_abort_job (c, &s->peer, m->refs[k].job, m->refs[k].attempt,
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
          co_job_ack (c, &s->peer, m->job, m->attempt, FCT_OUTCOME_MISSING, note);
          return 0;
        }
    }
  char why[FCT_ERR_MSG_MAX];
  if (co_txn (c, err))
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
          co_busy_dec (c, s->name);
        }
      co_job_ack (c, &s->peer, m->job, m->attempt, FCT_OUTCOME_INVALID, why);
      return 0;
    }
  int outcome;
  if (fct_journal_result (c->journal, m, s->name, c->wall, &outcome, err))
    return -1;
  const char *note = "";
  if (outcome == FCT_OUTCOME_STORED)
    {
      c->n.results++;
      co_busy_dec (c, s->name);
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
  co_job_ack (c, &s->peer, m->job, m->attempt, outcome, note);
  return 0;
}

static int
on_fail (fct_coord_t *c, session_t *s, const fct_msg_t *m, fct_err_t *err)
{
  int outcome;
  if (co_txn (c, err)
      || fct_journal_fail (c->journal, m->job, m->attempt, s->name, "failed", m->code, m->text,
                           c->wall, &outcome, err))
    return -1;
  if (outcome != FCT_OUTCOME_STALE)
    {
      c->n.failures++;
      co_busy_dec (c, s->name);
      if (outcome == FCT_OUTCOME_HELD)
        {
          c->n.held++;
          fct_log (&c->log, FCT_LOG_WARN, "job %s held after attempt %u: %s: %s", m->job,
                   m->attempt, m->code, m->text);
        }
    }
  co_job_ack (c, &s->peer, m->job, m->attempt, outcome,
              outcome == FCT_OUTCOME_HELD    ? "held: no attempts left"
              : outcome == FCT_OUTCOME_STALE ? "this attempt is no longer leased to you"
                                             : "requeued with back-off");
  return 0;
}

static int
on_release (fct_coord_t *c, session_t *s, const fct_msg_t *m, fct_err_t *err)
{
  int outcome;
  if (co_txn (c, err)
      || fct_journal_release (c->journal, m->job, m->attempt, s->name, m->text, c->wall, &outcome,
                              err))
    return -1;
  if (outcome == FCT_OUTCOME_REQUEUED)
    {
      c->n.releases++;
      co_busy_dec (c, s->name);
    }
  co_job_ack (c, &s->peer, m->job, m->attempt, outcome,
              outcome == FCT_OUTCOME_REQUEUED ? "requeued"
                                              : "this attempt is no longer leased to you");
  return 0;
}

/* Blob replies depend on no journal change (a stored blob is durable by
 * its own fsyncs before PUT_ACK says so), so they need not wait for the
 * batch's commit: sent at once, the uploader's credit and the downloader's
 * next chunk come back while the rest of the batch is handled, instead of
 * the whole window going out in one burst after it.  Unless an earlier
 * reply to the same peer is still in the outbox: then through the outbox,
 * which keeps a peer's replies in order. */
static bool
outbox_holds (const fct_coord_t *c, const fct_peer_t *p)
{
  for (size_t i = 0; i < c->nout; i++)
    if (c->out[i].w.has_peer && c->out[i].w.peer.len == p->len
        && memcmp (c->out[i].w.peer.id, p->id, p->len) == 0)
      return true;
  return false;
}

void
co_count_send (fct_coord_t *c, const fct_peer_t *p, int rc)
{
  if (rc == 0)
    {
      c->n.messages_out++;
      return;
    }
  int why = errno;
  if (why == EAGAIN)
    c->n.send_eagain++;
  else
    c->n.send_fail++;
  session_t *gone = why == EHOSTUNREACH && p ? co_by_peer (c, p) : NULL;
  if (gone)
    gone->gone = true;
  errno = why;
}

static void
blob_reply (fct_coord_t *c, const fct_peer_t *p, const fct_msg_t *r)
{
  if (outbox_holds (c, p))
    {
      co_enqueue (c, p, r);
      return;
    }
  fct_err_t e;
  fct_err_clear (&e);
  co_count_send (c, p, fct_proto_send (c->sock, p, r, ZMQ_DONTWAIT, &e));
}

void
co_blob_done (fct_coord_t *c)
{
  fct_blob_done_t done[16];
  size_t n = fct_blobstore_done (c->blobs, done, sizeof done / sizeof done[0]);
  for (size_t i = 0; i < n; i++)
    {
      fct_peer_t p;
      memset (&p, 0, sizeof p);
      memcpy (p.id, done[i].owner, done[i].owner_len);
      p.len = done[i].owner_len;
      if (done[i].status == FCT_PUTACK_STORED)
        c->n.blobs_stored++;
      else if (done[i].status == FCT_PUTACK_BAD_HASH)
        c->n.blob_bad_hash++;
      else if (done[i].status == FCT_PUTACK_IO)
        fct_log (&c->log, FCT_LOG_ERROR, "blob store: %s", done[i].note);
      fct_msg_t r;
      fct_msg_init (&r, FCT_CMD_PUT_ACK);
      r.req = done[i].tag;
      memcpy (r.sha, done[i].sha, FCT_SHA_LEN);
      r.status = (uint16_t)done[i].status;
      r.offset = done[i].offset;
      snprintf (r.text, sizeof r.text, "%s", done[i].note);
      blob_reply (c, &p, &r);
    }
}

static void
on_blob (fct_coord_t *c, const fct_peer_t *p, fct_msg_t *m)
{
  fct_msg_t r;
  char note[FCT_PROTO_TEXT_MAX];
  fct_err_t err;
  fct_err_clear (&err);
  /* A producer told "present" may SUBMIT a job listing the blob next, so
   * FORGET keeps it for its grace.  A worker needs no such care: a RESULT
   * whose output is gone is answered "missing" and uploaded again. */
  bool producer = co_by_peer (c, p) == NULL;
  switch (m->cmd)
    {
    case FCT_CMD_BLOB_HAVE:
      {
        uint8_t present[FCT_PROTO_HASHES_MAX];
        for (size_t i = 0; i < m->nhashes; i++)
          if ((present[i] = fct_blobstore_has (c->blobs, m->hashes[i], NULL) ? 1 : 0) && producer)
            fct_blobstore_touch (c->blobs, m->hashes[i]); /* FORGET's grace */
        fct_msg_init (&r, FCT_CMD_BLOB_HAVE_REP);
        r.req = m->req;
        r.present = present;
        r.npresent = m->nhashes;
        blob_reply (c, p, &r);
        return;
      }
    case FCT_CMD_PUT_BEGIN:
      {
        int status;
        uint64_t offset;
        if (fct_blobstore_put_begin (c->blobs, p->id, p->len, m->sha, m->size, &status, &offset,
                                     note, sizeof note, &err))
          fct_log (&c->log, FCT_LOG_ERROR, "blob store: %s", err.msg);
        if (status == FCT_PUT_PRESENT && producer)
          fct_blobstore_touch (c->blobs, m->sha); /* FORGET's grace */
        fct_msg_init (&r, FCT_CMD_PUT_STATE);
        r.req = m->req;
        memcpy (r.sha, m->sha, FCT_SHA_LEN);
        r.status = (uint16_t)status;
        r.offset = offset;
        r.window = status == FCT_PUT_SEND ? c->cfg.window : 0;
        r.chunk_max = status == FCT_PUT_SEND ? c->cfg.chunk_max : 0;
        snprintf (r.text, sizeof r.text, "%s", note);
        blob_reply (c, p, &r);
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
                                          m->data_len, fct_msg_detach (m), fct_msg_hold_free,
                                          m->req, &status, &next, note, sizeof note))
          fct_log (&c->log, FCT_LOG_ERROR, "blob store: %s", note);
        c->n.blob_bytes_in += status == FCT_PUTACK_RESYNC ? 0 : m->data_len;
        if (status == FCT_PUTACK_QUEUED)
          return; /* answered by co_blob_done once written */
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
        blob_reply (c, p, &r);
        return;
      }
    case FCT_CMD_GET:
      {
        size_t got = 0;
        uint64_t size = 0;
        int status;
        size_t len = m->length < c->cfg.chunk_max ? m->length : c->cfg.chunk_max;
        /* The chunk is read into a pooled buffer that libzmq sends as it
         * is (no copy into the outbox, none into a zmq message); the
         * copying path remains for a full pool or a peer with replies in
         * the outbox. */
        bool direct = !outbox_holds (c, p);
        fct_blobpool_t *pool = direct ? fct_blobstore_read_pool (c->blobs, c->cfg.chunk_max) : NULL;
        uint8_t *pb = pool ? fct_blobpool_take (pool) : NULL;
        fct_blobstore_read (c->blobs, m->sha, m->offset, len, pb ? pb : c->chunk_buf, &got, &size,
                            &status);
        fct_msg_init (&r, FCT_CMD_CHUNK);
        r.req = m->req;
        memcpy (r.sha, m->sha, FCT_SHA_LEN);
        r.status = (uint16_t)status;
        r.offset = m->offset;
        r.size = size;
        r.data = pb ? pb : c->chunk_buf;
        r.data_len = status == FCT_CHUNK_OK ? got : 0;
        c->n.blob_bytes_out += r.data_len;
        if (pb && r.data_len)
          {
            fct_err_t e;
            fct_err_clear (&e);
            co_count_send (c, p, fct_blobpool_send (pool, c->sock, p, &r, ZMQ_DONTWAIT, &e));
            return;
          }
        if (pb)
          {
            fct_blobpool_give (pool, pb);
            r.data = NULL;
          }
        if (direct)
          blob_reply (c, p, &r);
        else
          co_enqueue (c, p, &r);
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
    { "recalls", n->recalls },
    { "forgotten", n->forgotten },
    { "blobs_deleted", n->blobs_deleted },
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
  /* The ZAP handler's, when CURVE is on (its own thread's atomics). */
  if (c->zap)
    {
      fct_zap_stats_t z;
      fct_zap_stats (c->zap, &z);
      const struct
      {
        const char *name;
        uint64_t v;
      } Z[] = { { "zap_accepted", z.accepted },
                { "zap_refused", z.refused },
                { "zap_malformed", z.malformed },
                { "zap_reloads", z.reloads } };
      for (size_t i = 0; i < sizeof Z / sizeof Z[0]; i++)
        {
          fct_jw_key (w, Z[i].name);
          fct_jw_int (w, (long long)Z[i].v);
        }
    }
  fct_jw_object_end (w);
}

/* The keys the ZAP handler refused, newest first: what an admin checks
 * and then adds to the allow-list ("pending keys"). */
static void
write_refused_keys (fct_coord_t *c, fct_jw_t *w)
{
  if (!c->zap)
    return;
  fct_zap_refused_t r[FCT_ZAP_REFUSED_MAX];
  size_t n = fct_zap_refused (c->zap, r, sizeof r / sizeof r[0]);
  fct_jw_key (w, "refused_keys");
  fct_jw_array_begin (w);
  for (size_t i = 0; i < n; i++)
    {
      fct_jw_object_begin (w);
      fct_jw_key (w, "public_key");
      fct_jw_string (w, r[i].public_z85);
      fct_jw_key (w, "address");
      fct_jw_string (w, r[i].address);
      fct_jw_key (w, "attempts");
      fct_jw_int (w, (long long)r[i].attempts);
      fct_jw_object_end (w);
    }
  fct_jw_array_end (w);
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
      uint64_t free_b = fct_blobstore_free_bytes (c->blobs);
      if (free_b != UINT64_MAX)
        {
          fct_jw_key (&w, "store_free_mb");
          fct_jw_int (&w, (long long)(free_b >> 20));
        }
      if (c->paused)
        {
          char why[200];
          snprintf (why, sizeof why,
                    "no new leases: %llu MB free on the coordinator's disk, under "
                    "dispatch_reserve_mb %llu",
                    (unsigned long long)c->paused_mb,
                    (unsigned long long)c->cfg.dispatch_reserve_mb);
          fct_jw_key (&w, "paused");
          fct_jw_string (&w, why);
        }
      write_counters (c, &w);
      write_refused_keys (c, &w);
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
    co_reply (c, p, m->req, 500, "status document over 8 MiB; ask for a narrower scope", NULL, 0);
  else if (status == 404)
    co_reply (c, p, m->req, 404, "no such collection, painting, tile or job", NULL, 0);
  else
    co_reply (c, p, m->req, 200, "ok", w.buf, w.len);
  fct_jw_free (&w);
  return 0;
}

/* What FORGET deleted from the store, within its time budget. */
typedef struct
{
  fct_coord_t *c;
  bool sweep;                 /* farm scope: keep fresh uploads too */
  int64_t grace_ms, deadline; /* deadline: monotonic ms */
  size_t deleted, recent, failed;
  uint64_t bytes;
} forget_t;

static void
forget_blob (forget_t *f, const uint8_t *sha)
{
  int outcome;
  uint64_t bytes;
  fct_err_t e;
  fct_err_clear (&e);
  if (fct_blobstore_remove (f->c->blobs, sha, f->grace_ms, f->sweep, &outcome, &bytes, &e))
    {
      f->failed++;
      fct_log (&f->c->log, FCT_LOG_WARN, "forget: %s", e.msg);
      return;
    }
  f->deleted += outcome == FCT_BLOB_REMOVED;
  f->recent += outcome == FCT_BLOB_RECENT;
  f->bytes += bytes;
}

/* The farm-scope sweep: a blob no job lists.  1: the budget is spent. */
static int
sweep_one (void *ctx, const uint8_t *sha)
{
  forget_t *f = ctx;
  bool listed;
  fct_err_t e;
  fct_err_clear (&e);
  if (fct_journal_blob_listed (f->c->journal, sha, &listed, &e))
    {
      f->failed++;
      fct_log (&f->c->log, FCT_LOG_WARN, "forget: %s", e.msg);
      return -1;
    }
  if (!listed)
    forget_blob (f, sha);
  return co_mono_ms () >= f->deadline;
}

/* FORGET (docs/protocol.md §3): the journal first, committed, then the
 * blobs, so a crash in between leaves blobs nobody lists (the next
 * farm-scope FORGET deletes them), never a job whose blobs are gone.  The
 * loop is not held for more than forget_budget_ms of deletions (heartbeats
 * wait meanwhile): what is left is answered "more", and the client asks
 * again with scope farm, which goes on folder by folder of the store. */
static int
on_forget (fct_coord_t *c, const fct_peer_t *p, const fct_msg_t *m, fct_err_t *err)
{
  size_t changed, paintings, busy, nshas;
  uint8_t *shas = NULL;
  int status;
  if (co_txn (c, err)
      || fct_journal_forget (c->journal, m->scope, m->id, m->tile, &status, &changed, &paintings,
                             &busy, &shas, &nshas, err))
    return -1;
  char note[FCT_PROTO_TEXT_MAX + 1];
  if (status == 404)
    {
      co_reply (c, p, m->req, 404, "no such collection, painting, tile or job", NULL, 0);
      return 0;
    }
  if (status == 409)
    {
      snprintf (note, sizeof note,
                "%zu job(s) of this target are queued or leased; cancel them (facture cancel) or "
                "wait until they finish, then forget",
                busy);
      co_reply (c, p, m->req, 409, note, NULL, 0);
      return 0;
    }
  if ((changed || paintings) && co_flush (c, err))
    {
      free (shas);
      return -1;
    }
  forget_t f = { .c = c,
                 .sweep = m->scope == FCT_SCOPE_FARM,
                 .grace_ms = (int64_t)c->cfg.forget_grace_s * 1000,
                 .deadline = co_mono_ms () + c->cfg.forget_budget_ms };
  size_t i = 0;
  for (; i < nshas && co_mono_ms () < f.deadline; i++)
    forget_blob (&f, shas + i * FCT_SHA_LEN);
  bool more = i < nshas; /* unlisted now: the farm sweep takes the rest */
  free (shas);
  if (m->scope == FCT_SCOPE_FARM)
    {
      /* Folder by folder of objects/, from where the last sweep stopped;
       * "more" until a pass comes round to folder 00 again. */
      more = true;
      for (int k = 0; k < 256; k++)
        {
          fct_err_t e;
          fct_err_clear (&e);
          int rc = fct_blobstore_each (c->blobs, c->sweep_prefix, sweep_one, &f, &e);
          if (rc < 0 && e.msg[0])
            {
              f.failed++;
              fct_log (&c->log, FCT_LOG_WARN, "forget: %s", e.msg);
            }
          if (rc > 0)
            break; /* the budget ran out inside this folder: again from its start */
          c->sweep_prefix = (c->sweep_prefix + 1) & 0xff;
          if (c->sweep_prefix == 0)
            {
              more = false;
              break;
            }
          if (co_mono_ms () >= f.deadline)
            break;
        }
    }
  c->n.forgotten += changed;
  c->n.blobs_deleted += f.deleted;
  fct_log (&c->log, FCT_LOG_INFO,
           "forget %s%s%s: %zu job(s), %zu painting(s); %zu blob(s) deleted (%.1f MB), %zu kept "
           "(used within forget_grace_s), %zu failed%s",
           m->scope == FCT_SCOPE_FARM ? "farm" : m->id, m->tile[0] ? "/" : "", m->tile, changed,
           paintings, f.deleted, f.bytes / 1e6, f.recent, f.failed, more ? "; more to do" : "");
  char body[320];
  snprintf (body, sizeof body,
            "{\"changed\": %zu, \"paintings\": %zu, \"blobs_deleted\": %zu, \"bytes_freed\": "
            "%llu, \"blobs_kept_recent\": %zu, \"blobs_failed\": %zu, \"more\": %s}",
            changed, paintings, f.deleted, (unsigned long long)f.bytes, f.recent, f.failed,
            more ? "true" : "false");
  if (f.failed)
    snprintf (note, sizeof note,
              "forgotten, but %zu blob(s) could not be deleted: the coordinator's log says why",
              f.failed);
  else
    snprintf (note, sizeof note, "forgotten");
  co_reply (c, p, m->req, 200, note, body, strlen (body));
  /* Sent now: a later message's failure in this batch must not lose the
   * answer to a change already made. */
  return co_flush (c, err);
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
      co_reply (c, p, m->req, 400, "your key's role may not send this request", NULL, 0);
      return 0;
    }
  if (m->cmd == FCT_CMD_FORGET && !role_ok (p, "client", NULL))
    {
      c->n.identity++;
      co_reply (c, p, m->req, 400,
                "only a client key may forget (facture keygen NAME --allow FILE --role client)",
                NULL, 0);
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
          co_reply (c, p, m->req, 400, note, NULL, 0);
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
              co_reply (c, p, m->req, 400, note, NULL, 0);
              return 0;
            }
        }
      if (co_txn (c, err)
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
      co_reply (c, p, m->req, status, note, body, strlen (body));
      return 0;
    case FCT_CMD_DECLARE:
      if (co_txn (c, err)
          || fct_journal_declare (c->journal, m, c->wall, &status, note, sizeof note, err))
        return -1;
      co_reply (c, p, m->req, status, note, NULL, 0);
      return 0;
    case FCT_CMD_PRIORITY:
      if (co_txn (c, err)
          || fct_journal_set_priority (c->journal, m->painting, m->priority, &status, err))
        return -1;
      co_reply (c, p, m->req, status, status == 200 ? "priority set" : "no such painting", NULL, 0);
      return 0;
    case FCT_CMD_CANCEL:
      {
        size_t changed, naborted;
        fct_journal_lease_t *ab = NULL;
        if (co_txn (c, err)
            || fct_journal_cancel (c->journal, m->scope, m->id, m->tile, c->wall, &status, &changed,
                                   &ab, &naborted, err))
          return -1;
        for (size_t i = 0; i < naborted; i++)
          {
            session_t *s = co_by_name (c, ab[i].worker);
            if (s)
              {
                co_abort_job (c, &s->peer, ab[i].job, ab[i].attempt, "canceled by request");
                if (s->busy)
                  s->busy--;
              }
          }
        free (ab);
        c->n.canceled += changed;
        snprintf (body, sizeof body, "{\"changed\": %zu}", changed);
        co_reply (c, p, m->req, status, status == 200 ? "canceled" : "nothing matches", body,
                  strlen (body));
        c->may_dispatch = true;
        return 0;
      }
    case FCT_CMD_RETRY:
      {
        size_t changed;
        if (co_txn (c, err)
            || fct_journal_retry (c->journal, m->scope, m->id, m->tile, c->wall, &status, &changed,
                                  err))
          return -1;
        c->n.retried += changed;
        snprintf (body, sizeof body, "{\"changed\": %zu}", changed);
        co_reply (c, p, m->req, status,
                  status == 200   ? "queued again"
                  : status == 409 ? "the job is done; a done job is not retried"
                                  : "nothing matches",
                  body, strlen (body));
        c->may_dispatch = true;
        return 0;
      }
    case FCT_CMD_STATUS: return on_status (c, p, m, err);
    case FCT_CMD_FORGET: return on_forget (c, p, m, err);
    default: return 0;
    }
}

int
co_handle (fct_coord_t *c, const fct_peer_t *p, fct_msg_t *m, fct_err_t *err)
{
  session_t *s = co_by_peer (c, p);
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
        if (co_txn (c, err)
            || fct_journal_renew (c->journal, m->job, m->attempt, s->name, c->wall, m->permille,
                                  m->text, &renewed, err))
          return -1;
        if (!renewed)
          co_abort_job (c, p, m->job, m->attempt, "this attempt is not leased to you");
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
          co_drop_session (c, s);
          return co_fail_leases_of (c, name, "lost", msg, err);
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
    case FCT_CMD_FORGET:
    case FCT_CMD_PRIORITY: return on_request (c, p, m, err);
    default:
      /* Commands the coordinator sends, never receives. */
      c->n.unexpected++;
      return 0;
    }
}
