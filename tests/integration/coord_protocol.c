/* coord_protocol.c: the real facture-coordinator process on loopback,
 * driven by scripted peers (a DEALER per role) through the codec.
 *
 * Shown, each against the running process:
 *  - malformed frames (garbage, truncated body, bad version, unknown
 *    command, flags, wrong frame count, a message over ZMQ_MAXMSGSIZE) are
 *    counted by reason and dropped, and the coordinator keeps answering;
 *  - SUBMIT is idempotent (201, 208, 409) and acknowledged;
 *  - a worker session: READY -> WELCOME, JOB, RESULT refused while its
 *    output blob is missing, blob upload in chunks, RESULT stored, a
 *    duplicate RESULT counted and ignored;
 *  - a FAIL is retried with back-off and held after max_attempts with the
 *    worker's message;
 *  - a worker that stops talking is declared lost after liveness x
 *    heartbeat, its job goes to another worker, and its late RESULT (after
 *    it comes back) is ignored (counted as a duplicate): the first stored
 *    result stays;
 *  - blob download by GET chunks returns the exact bytes;
 *  - 500 pipelined SUBMITs: the rate is printed (group commit).
 * Bounded: every wait has a deadline; the whole test runs in ~15 s.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <zmq.h>

#include "check.h"
#include "facture/json.h"
#include "facture/proto.h"
#include "facture/sha256.h"
#include "harness.h"

static fct_h_t H;
static void *ctx;
static char ep[256];

static void *
dealer (void)
{
  void *s = zmq_socket (ctx, ZMQ_DEALER);
  int zero = 0;
  zmq_setsockopt (s, ZMQ_LINGER, &zero, sizeof zero);
  REQUIRE (zmq_connect (s, ep) == 0);
  return s;
}

static void
send (void *s, fct_msg_t *m)
{
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_proto_send (s, NULL, m, 0, &err))
    fct_h_fail (&H, "send %s: %s", fct_proto_cmd_name (m->cmd), err.msg);
}

/* Messages received while waiting for another command, kept for later
 * (a JOB may arrive before the JOB_ACK being waited for). */
#define STASH_MAX 64
static struct
{
  void *s;
  fct_msg_t m;
} stash[STASH_MAX];
static size_t nstash;

/* Receives the next message of command cmd within timeout_ms (others are
 * stashed, HEARTBEATs dropped); false on timeout. */
static bool
recv_cmd (void *s, int cmd, fct_msg_t *m, int timeout_ms)
{
  for (size_t i = 0; i < nstash; i++)
    if (stash[i].s == s && (int)stash[i].m.cmd == cmd)
      {
        *m = stash[i].m;
        memmove (&stash[i], &stash[i + 1], (nstash - i - 1) * sizeof stash[0]);
        nstash--;
        return true;
      }
  int64_t end = fct_h_now_ms () + timeout_ms;
  for (;;)
    {
      int64_t left = end - fct_h_now_ms ();
      if (left <= 0)
        return false;
      zmq_pollitem_t it = { s, 0, ZMQ_POLLIN, 0 };
      if (zmq_poll (&it, 1, (long)left) <= 0)
        continue;
      fct_proto_reason_t reason;
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_proto_recv (s, NULL, m, 0, &reason, &err) != 0)
        fct_h_fail (&H, "the coordinator sent a message we refuse: %s", err.msg);
      if ((int)m->cmd == cmd)
        return true;
      if (m->cmd != FCT_CMD_HEARTBEAT && nstash < STASH_MAX)
        {
          stash[nstash].s = s;
          stash[nstash++].m = *m;
          fct_msg_init (m, FCT_CMD_NONE);
        }
      else
        fct_msg_clear (m);
    }
}

static int
request (void *s, fct_msg_t *m, fct_json_t **body, uint64_t req)
{
  m->req = req;
  send (s, m);
  fct_msg_t r;
  fct_msg_init (&r, FCT_CMD_NONE);
  for (;;)
    {
      if (!recv_cmd (s, FCT_CMD_REPLY, &r, 5000))
        fct_h_fail (&H, "no REPLY to %s within 5 s", fct_proto_cmd_name (m->cmd));
      if (r.req == req)
        break;
      fct_msg_clear (&r);
    }
  int status = r.status;
  if (body)
    {
      fct_err_t err;
      fct_err_clear (&err);
      *body = NULL;
      if (r.json_len && fct_json_parse (r.json, r.json_len, NULL, "reply", body, &err))
        fct_h_fail (&H, "reply body: %s", err.msg);
    }
  fct_msg_clear (&r);
  return status;
}

static double
counter (void *s, const char *name)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  fct_json_t *body;
  static uint64_t req = 1000000;
  REQUIRE (request (s, &m, &body, req++) == 200);
  double v = fct_json_number (fct_json_get (fct_json_get (body, "counters"), name), -1);
  fct_json_free (&body);
  return v;
}

static const char *
job_state (void *s, const char *job, char *reason, size_t cap)
{
  static char state[32];
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = FCT_SCOPE_JOB;
  snprintf (m.id, sizeof m.id, "%s", job);
  fct_json_t *body;
  static uint64_t req = 2000000;
  REQUIRE (request (s, &m, &body, req++) == 200);
  const fct_json_t *j = fct_json_get (body, "job");
  snprintf (state, sizeof state, "%s", fct_json_string (fct_json_get (j, "state"), "?"));
  if (reason)
    snprintf (reason, cap, "%s", fct_json_string (fct_json_get (j, "reason"), ""));
  fct_json_free (&body);
  return state;
}

/* "missing" when the coordinator answers 404 for the job. */
static const char *
job_state_or_missing (void *s, const char *job, char *buf, size_t cap)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = FCT_SCOPE_JOB;
  snprintf (m.id, sizeof m.id, "%s", job);
  int st = request (s, &m, NULL, 3000000);
  snprintf (buf, cap, "%s", st == 404 ? "missing" : "present");
  return buf;
}

static int
submit (void *s, const char *job, const char *params, uint64_t req)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_SUBMIT);
  snprintf (m.job, sizeof m.job, "%s", job);
  snprintf (m.kind, sizeof m.kind, "noop");
  snprintf (m.painting, sizeof m.painting, "P1");
  snprintf (m.tile, sizeof m.tile, "t%s", job);
  m.json = params;
  m.json_len = strlen (params);
  return request (s, &m, NULL, req);
}

static void
ready (void *s, const char *name, fct_ref_t *refs, size_t nrefs)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_READY);
  snprintf (m.worker, sizeof m.worker, "%s", name);
  m.slots = 1;
  m.threads = 1;
  m.heartbeat_ms = 200;
  snprintf (m.kinds[0], sizeof m.kinds[0], "noop");
  m.nkinds = 1;
  m.refs = refs;
  m.nrefs = nrefs;
  send (s, &m);
  fct_msg_t w;
  fct_msg_init (&w, FCT_CMD_NONE);
  if (!recv_cmd (s, FCT_CMD_WELCOME, &w, 5000))
    fct_h_fail (&H, "no WELCOME for %s", name);
  CHECK (w.heartbeat_ms == 200 && w.liveness == 3 && w.chunk_max == 65536);
  fct_msg_clear (&w);
}

static void
heartbeat (void *s, const char *job, uint32_t attempt)
{
  fct_msg_t m;
  fct_ref_t r = { "", attempt, 0 };
  if (job)
    snprintf (r.job, sizeof r.job, "%s", job);
  fct_msg_init (&m, FCT_CMD_HEARTBEAT);
  m.refs = &r;
  m.nrefs = job ? 1 : 0;
  send (s, &m);
}

static int
result (void *s, const char *job, uint32_t attempt, const uint8_t sha[32], uint64_t size)
{
  fct_msg_t m;
  fct_entry_t e = { "report.json", size, { 0 } };
  memcpy (e.sha, sha, 32);
  fct_msg_init (&m, FCT_CMD_RESULT);
  snprintf (m.job, sizeof m.job, "%s", job);
  m.attempt = attempt;
  m.json = "{\"kind\": \"noop\", \"seconds\": 0}";
  m.json_len = strlen (m.json);
  m.entries = &e;
  m.nentries = 1;
  send (s, &m);
  fct_msg_t a;
  fct_msg_init (&a, FCT_CMD_NONE);
  if (!recv_cmd (s, FCT_CMD_JOB_ACK, &a, 5000))
    fct_h_fail (&H, "no JOB_ACK for RESULT of %s", job);
  int outcome = a.outcome;
  fct_msg_clear (&a);
  return outcome;
}

static void
raw (void *s, const void *a, size_t na, const void *b, size_t nb, int frames)
{
  zmq_send (s, a, na, frames > 1 ? ZMQ_SNDMORE : 0);
  if (frames > 1)
    zmq_send (s, b, nb, 0);
}

int
main (void)
{
  fct_h_init (&H, "coord-protocol");
  if (!fct_h_have_bin (&H, "facture-coordinator"))
    SKIP ("facture-coordinator not built");
  ctx = zmq_ctx_new ();
  char epfile[512], state[512], bin[512];
  snprintf (epfile, sizeof epfile, "%s", fct_h_path (&H, "endpoint"));
  snprintf (state, sizeof state, "%s", fct_h_path (&H, "state"));
  snprintf (bin, sizeof bin, "%s", fct_h_binpath (&H, "facture-coordinator"));
  char *argv[] = { bin,
                   "--bind",
                   "tcp://127.0.0.1:0",
                   "--state",
                   state,
                   "--endpoint-file",
                   epfile,
                   "--set",
                   "heartbeat_ms=200",
                   "--set",
                   "max_attempts=2",
                   "--set",
                   "backoff_base_ms=200",
                   "--set",
                   "chunk_max=65536",
                   "--set",
                   "window=262144",
                   "--set",
                   "log_level=debug",
                   NULL };
  fct_h_spawn (&H, "coordinator", argv);
  for (int i = 0; i < 300 && access (epfile, F_OK) != 0; i++)
    fct_h_sleep_ms (50);
  FILE *f = fopen (epfile, "r");
  if (!f || !fgets (ep, sizeof ep, f))
    fct_h_fail (&H, "coordinator did not write its endpoint");
  fclose (f);

  void *cl = dealer ();
  /* --- malformed input, each followed by a STATUS that must be answered --- */
  uint8_t hdr[8] = { 'F', 'C', 'T', 'P', 1, FCT_CMD_STATUS, 0, 0 };
  raw (cl, "garbage", 7, NULL, 0, 1); /* signature */
  raw (cl, hdr, 8, "\x00\x01", 2, 2); /* truncated STATUS body */
  uint8_t v2[8] = { 'F', 'C', 'T', 'P', 2, FCT_CMD_STATUS, 0, 0 };
  raw (cl, v2, 8, "", 0, 2); /* version */
  uint8_t unk[8] = { 'F', 'C', 'T', 'P', 1, 0x7e, 0, 0 };
  raw (cl, unk, 8, "", 0, 2); /* unknown command */
  uint8_t flg[8] = { 'F', 'C', 'T', 'P', 1, FCT_CMD_STATUS, 0, 1 };
  raw (cl, flg, 8, "", 0, 2);   /* flags */
  raw (cl, hdr, 8, NULL, 0, 1); /* one frame */
  uint8_t wel[8] = { 'F', 'C', 'T', 'P', 1, FCT_CMD_WELCOME, 0, 0 };
  uint8_t welbody[21] = { 0 };
  welbody[10] = 0x03;
  welbody[11] = 0xe8;                           /* heartbeat_ms 1000 */
  welbody[12] = 3;                              /* liveness */
  welbody[15] = 0x10;                           /* chunk_max 4096 */
  welbody[19] = 0x10;                           /* window 4096 */
  raw (cl, wel, 8, welbody, sizeof welbody, 2); /* valid, but not for a coordinator */
  fct_msg_t vm;
  fct_msg_init (&vm, FCT_CMD_NONE);
  CHECK (recv_cmd (cl, FCT_CMD_DISCONNECT, &vm, 3000) && strstr (vm.text, "version 2"));
  fct_msg_clear (&vm);
  CHECK (counter (cl, "bad_frames") == 6);
  CHECK (counter (cl, "bad_frames_signature") == 1);
  CHECK (counter (cl, "bad_frames_version") == 1);
  CHECK (counter (cl, "bad_frames_command") == 2);
  CHECK (counter (cl, "bad_frames_field") == 1);
  CHECK (counter (cl, "bad_frames_frames") == 1);
  CHECK (counter (cl, "unexpected") == 1);
  /* Oversized: libzmq drops the connection (ZMQ_MAXMSGSIZE); a new one works. */
  {
    void *big = dealer ();
    size_t n = (size_t)FCT_PROTO_MSG_MAX + 4096;
    uint8_t *p = calloc (1, n);
    zmq_send (big, hdr, 8, ZMQ_SNDMORE);
    zmq_send (big, p, n, 0);
    free (p);
    fct_h_sleep_ms (300);
    zmq_close (big);
    CHECK (counter (cl, "bad_frames") == 6); /* never reached the codec */
  }

  /* --- idempotent submission --- */
  CHECK (submit (cl, "J1", "{}", 1) == 201);
  CHECK (submit (cl, "J1", "{}", 2) == 208);
  CHECK (submit (cl, "J1", "{\"x\": 1}", 3) == 409);
  CHECK (submit (cl, "J2", "{\"fail\": \"boom\"}", 4) == 201);
  /* An input that was never uploaded: refused (400), nothing stored. */
  {
    fct_msg_t m;
    fct_entry_t e = { "tiles/t/img.jpg", 123, { 5 } };
    fct_msg_init (&m, FCT_CMD_SUBMIT);
    snprintf (m.job, sizeof m.job, "J9");
    snprintf (m.kind, sizeof m.kind, "fit_tile");
    snprintf (m.painting, sizeof m.painting, "P1");
    m.entries = &e;
    m.nentries = 1;
    CHECK (request (cl, &m, NULL, 6) == 400);
    char r[64];
    CHECK (!strcmp (job_state_or_missing (cl, "J9", r, sizeof r), "missing"));
    fct_msg_init (&m, FCT_CMD_SUBMIT);
    snprintf (m.job, sizeof m.job, "J9");
    snprintf (m.kind, sizeof m.kind, "bogus_kind");
    snprintf (m.painting, sizeof m.painting, "P1");
    CHECK (request (cl, &m, NULL, 7) == 400);
  }

  /* --- a worker session --- */
  void *w1 = dealer ();
  ready (w1, "w1", NULL, 0);
  fct_msg_t job;
  fct_msg_init (&job, FCT_CMD_NONE);
  REQUIRE (recv_cmd (w1, FCT_CMD_JOB, &job, 5000));
  CHECK (!strcmp (job.job, "J1") && job.attempt == 1 && !strcmp (job.kind, "noop"));
  /* The output is not uploaded yet: MISSING. */
  const char *report = "{\"ok\": true}\n";
  uint8_t sha[32];
  fct_err_t err;
  fct_err_clear (&err);
  fct_sha256 (report, strlen (report), sha, &err);
  CHECK (result (w1, "J1", 1, sha, strlen (report)) == FCT_OUTCOME_MISSING);
  /* Upload it: PUT_BEGIN, chunks of 5 bytes, PUT_ACK stored. */
  {
    fct_msg_t m, a;
    fct_msg_init (&m, FCT_CMD_PUT_BEGIN);
    m.req = 77;
    memcpy (m.sha, sha, 32);
    m.size = strlen (report);
    send (w1, &m);
    fct_msg_init (&a, FCT_CMD_NONE);
    REQUIRE (recv_cmd (w1, FCT_CMD_PUT_STATE, &a, 5000));
    CHECK (a.status == FCT_PUT_SEND && a.offset == 0 && a.window == 262144);
    fct_msg_clear (&a);
    size_t len = strlen (report);
    int last = -1;
    for (size_t off = 0; off < len; off += 5)
      {
        fct_msg_init (&m, FCT_CMD_PUT_CHUNK);
        m.req = 77;
        memcpy (m.sha, sha, 32);
        m.offset = off;
        m.data = (const uint8_t *)report + off;
        m.data_len = len - off < 5 ? len - off : 5;
        send (w1, &m);
      }
    /* `more` acknowledges every byte up to its offset, so one may cover
     * several chunks: offsets only grow, then `stored`. */
    uint64_t acked = 0;
    for (int k = 0; k < 8 && last != FCT_PUTACK_STORED; k++)
      {
        REQUIRE (recv_cmd (w1, FCT_CMD_PUT_ACK, &a, 5000));
        last = a.status;
        CHECK (a.req == 77 && (last == FCT_PUTACK_STORED || last == FCT_PUTACK_MORE));
        CHECK (last == FCT_PUTACK_STORED ? a.offset == len : a.offset > acked && a.offset < len);
        acked = a.offset;
        fct_msg_clear (&a);
      }
    CHECK (last == FCT_PUTACK_STORED);
  }
  heartbeat (w1, "J1", 1);
  CHECK (result (w1, "J1", 1, sha, strlen (report)) == FCT_OUTCOME_STORED);
  CHECK (result (w1, "J1", 1, sha, strlen (report)) == FCT_OUTCOME_DUPLICATE);
  CHECK (!strcmp (job_state (cl, "J1", NULL, 0), "done"));
  CHECK (counter (cl, "duplicate_results") == 1);
  fct_msg_clear (&job);

  /* --- failure, back-off, hold (max_attempts = 2) --- */
  REQUIRE (recv_cmd (w1, FCT_CMD_JOB, &job, 5000));
  CHECK (!strcmp (job.job, "J2") && job.attempt == 1);
  fct_msg_t fm, ack;
  fct_msg_init (&fm, FCT_CMD_FAIL);
  snprintf (fm.job, sizeof fm.job, "J2");
  fm.attempt = 1;
  snprintf (fm.code, sizeof fm.code, "format");
  snprintf (fm.text, sizeof fm.text, "img_042.jpg: truncated JPEG");
  send (w1, &fm);
  fct_msg_init (&ack, FCT_CMD_NONE);
  REQUIRE (recv_cmd (w1, FCT_CMD_JOB_ACK, &ack, 5000));
  CHECK (ack.outcome == FCT_OUTCOME_REQUEUED);
  fct_msg_clear (&ack);
  int64_t t0 = fct_h_now_ms ();
  fct_msg_clear (&job);
  for (int k = 0; k < 20 && !recv_cmd (w1, FCT_CMD_JOB, &job, 100); k++)
    heartbeat (w1, NULL, 0);
  int64_t waited = fct_h_now_ms () - t0;
  /* Back-off of the first failure: [base/2, base] = [100, 200] ms, plus up
   * to one loop tick (heartbeat_ms / 4 = 50 ms) and scheduling slack. */
  CHECK_MSG (job.attempt == 2 && waited >= 90 && waited <= 600, "attempt %u after %lld ms",
             job.attempt, (long long)waited);
  fm.attempt = 2;
  send (w1, &fm);
  REQUIRE (recv_cmd (w1, FCT_CMD_JOB_ACK, &ack, 5000));
  CHECK (ack.outcome == FCT_OUTCOME_HELD);
  fct_msg_clear (&ack);
  fct_msg_clear (&job);
  char reason[512];
  CHECK (!strcmp (job_state (cl, "J2", reason, sizeof reason), "held"));
  CHECK_MSG (!strcmp (reason, "format: img_042.jpg: truncated JPEG"), "reason \"%s\"", reason);

  /* --- a lost worker: its job goes elsewhere, its late result is stale --- */
  CHECK (submit (cl, "J3", "{}", 5) == 201);
  REQUIRE (recv_cmd (w1, FCT_CMD_JOB, &job, 5000));
  CHECK (!strcmp (job.job, "J3"));
  fct_msg_clear (&job);
  void *w2 = dealer ();
  ready (w2, "w2", NULL, 0);
  /* w1 falls silent; w2 keeps heartbeating.  Lost after 3 x 200 ms. */
  bool got = false;
  for (int k = 0; k < 40 && !got; k++)
    {
      heartbeat (w2, NULL, 0);
      got = recv_cmd (w2, FCT_CMD_JOB, &job, 100);
    }
  CHECK (got && !strcmp (job.job, "J3") && job.attempt == 2);
  fct_msg_clear (&job);
  CHECK (counter (cl, "lost_workers") == 1);
  /* w2 stores its result first. */
  CHECK (result (w2, "J3", 2, sha, strlen (report)) == FCT_OUTCOME_STORED);
  /* w1 wakes up: no session; READY listing its job gets an ABORT; its
   * RESULT is ignored as a duplicate (the job is done). */
  heartbeat (w1, "J3", 1);
  fct_msg_t d;
  fct_msg_init (&d, FCT_CMD_NONE);
  CHECK (recv_cmd (w1, FCT_CMD_DISCONNECT, &d, 3000) && strstr (d.text, "no session"));
  fct_msg_clear (&d);
  fct_ref_t r1 = { "J3", 1, 900 };
  ready (w1, "w1", &r1, 1);
  CHECK (recv_cmd (w1, FCT_CMD_ABORT, &d, 3000) && !strcmp (d.job, "J3") && d.attempt == 1);
  fct_msg_clear (&d);
  CHECK (result (w1, "J3", 1, sha, strlen (report)) == FCT_OUTCOME_DUPLICATE);
  CHECK (!strcmp (job_state (cl, "J3", NULL, 0), "done"));

  /* --- download by GET chunks --- */
  {
    fct_msg_t g, c;
    char buf[64] = "";
    size_t len = strlen (report), have = 0;
    for (size_t off = 0; off < len; off += 4)
      {
        fct_msg_init (&g, FCT_CMD_GET);
        g.req = 100 + off;
        memcpy (g.sha, sha, 32);
        g.offset = off;
        g.length = 4;
        send (cl, &g);
      }
    fct_msg_init (&c, FCT_CMD_NONE);
    for (size_t off = 0; off < len; off += 4)
      {
        REQUIRE (recv_cmd (cl, FCT_CMD_CHUNK, &c, 5000));
        CHECK (c.status == FCT_CHUNK_OK && c.size == len);
        if (c.offset + c.data_len <= sizeof buf)
          memcpy (buf + c.offset, c.data, c.data_len);
        have += c.data_len;
        fct_msg_clear (&c);
      }
    CHECK (have == len && !memcmp (buf, report, len));
    uint8_t none[32] = { 1 };
    fct_msg_init (&g, FCT_CMD_GET);
    g.req = 999;
    memcpy (g.sha, none, 32);
    g.length = 10;
    send (cl, &g);
    REQUIRE (recv_cmd (cl, FCT_CMD_CHUNK, &c, 5000));
    CHECK (c.status == FCT_CHUNK_NOT_FOUND && c.data_len == 0);
    fct_msg_clear (&c);
  }

  /* --- pipelined submissions: group commit --- */
  {
    const int N = 500;
    int64_t t = fct_h_now_ms ();
    for (int k = 0; k < N; k++)
      {
        fct_msg_t m;
        fct_msg_init (&m, FCT_CMD_SUBMIT);
        m.req = 10000 + (uint64_t)k;
        snprintf (m.job, sizeof m.job, "bulk.%05d", k);
        snprintf (m.kind, sizeof m.kind, "noop");
        snprintf (m.painting, sizeof m.painting, "P2");
        send (cl, &m);
      }
    int ok = 0;
    fct_msg_t r;
    fct_msg_init (&r, FCT_CMD_NONE);
    for (int k = 0; k < N; k++)
      {
        if (!recv_cmd (cl, FCT_CMD_REPLY, &r, 10000))
          break;
        ok += r.status == 201;
        fct_msg_clear (&r);
      }
    double secs = (double)(fct_h_now_ms () - t) / 1000.0;
    CHECK (ok == N);
    printf ("pipelined SUBMIT: %d acknowledged in %.3f s = %.0f/s, %.0f commits\n", ok, secs,
            ok / secs, counter (cl, "commits"));
  }
  CHECK (counter (cl, "bad_frames") == 6);
  zmq_close (w1);
  zmq_close (w2);
  zmq_close (cl);
  zmq_ctx_term (ctx);
  int rc = fct_check_done ();
  if (rc)
    fct_h_dump_logs (&H, 4000);
  fct_h_cleanup (&H);
  return rc;
}
