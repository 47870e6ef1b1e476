/* coord_crash.c: kill -9 of the real facture-coordinator in the middle of a
 * stream of submissions, then a restart on the same state directory.
 *
 * Oracle (Jepsen-style, reference/jobfarm.md 4.3): every SUBMIT answered
 * 201/208 before the kill is in the restarted journal (lost = 0); a resend
 * of every job ever sent gets 201 or 208, never 409 (nothing half-stored or
 * corrupted); the farm's job count equals the number of distinct ids
 * stored (duplicated = 0); PRAGMA integrity_check passes after the last
 * round.  Three rounds, kill moment random (seed printed).  Then a lease
 * across a restart: a worker holding a job reconnects to the new
 * coordinator listing it, is not told to abort, and its RESULT is stored.
 * Bounded: ~10 s.
 */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <zmq.h>

#include "check.h"
#include "facture/journal.h"
#include "facture/json.h"
#include "facture/proto.h"
#include "facture/sha256.h"
#include "harness.h"

static fct_h_t H;
static void *ctx;
static char ep[128], state[512], bin[512];

#define MAXJOBS 20000
static bool sent[MAXJOBS], acked[MAXJOBS];

static fct_proc_t *
start (void)
{
  /* heartbeat 1 s: the scripted worker below sends nothing while it waits,
   * and must not be declared lost (3 s) during the test. */
  char *argv[] = { bin,     "--bind",        ep,  "--state", state, "--set", "heartbeat_ms=1000",
                   "--set", "lease_ms=5000", NULL };
  fct_proc_t *p = fct_h_spawn (&H, "coordinator", argv);
  /* Ready when it answers a STATUS (an ASan build starts slowly). */
  void *s = zmq_socket (ctx, ZMQ_DEALER);
  int zero = 0;
  zmq_setsockopt (s, ZMQ_LINGER, &zero, sizeof zero);
  REQUIRE (zmq_connect (s, ep) == 0);
  bool up = false;
  for (int t = 0; t < 150 && !up; t++)
    {
      fct_msg_t q, r;
      fct_msg_init (&q, FCT_CMD_STATUS);
      fct_msg_init (&r, FCT_CMD_NONE);
      q.req = 424242;
      fct_err_t err;
      fct_err_clear (&err);
      fct_proto_send (s, NULL, &q, ZMQ_DONTWAIT, &err);
      zmq_pollitem_t it = { s, 0, ZMQ_POLLIN, 0 };
      if (zmq_poll (&it, 1, 100) > 0)
        {
          fct_proto_reason_t reason;
          up = fct_proto_recv (s, NULL, &r, 0, &reason, &err) == 0 && r.cmd == FCT_CMD_REPLY;
          fct_msg_clear (&r);
        }
    }
  zmq_close (s);
  if (!up)
    fct_h_fail (&H, "the coordinator did not answer within 15 s of its start");
  return p;
}

static void *
dealer (void)
{
  void *s = zmq_socket (ctx, ZMQ_DEALER);
  int zero = 0;
  zmq_setsockopt (s, ZMQ_LINGER, &zero, sizeof zero);
  REQUIRE (zmq_connect (s, ep) == 0);
  return s;
}

static bool
recv_msg (void *s, fct_msg_t *m, int timeout_ms)
{
  zmq_pollitem_t it = { s, 0, ZMQ_POLLIN, 0 };
  if (zmq_poll (&it, 1, timeout_ms) <= 0)
    return false;
  fct_proto_reason_t reason;
  fct_err_t err;
  fct_err_clear (&err);
  return fct_proto_recv (s, NULL, m, 0, &reason, &err) == 0;
}

static void
send_submit (void *s, int k)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_SUBMIT);
  m.req = (uint64_t)k;
  snprintf (m.job, sizeof m.job, "c.%05d", k);
  snprintf (m.kind, sizeof m.kind, "noop");
  snprintf (m.painting, sizeof m.painting, "PC");
  snprintf (m.tile, sizeof m.tile, "t%05d", k);
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_proto_send (s, NULL, &m, 0, &err) == 0);
  sent[k] = true;
}

/* A REPLY for req, skipping others (and heartbeats). */
static int
await_reply (void *s, uint64_t req, fct_json_t **body)
{
  int64_t end = fct_h_now_ms () + 5000;
  fct_msg_t r;
  fct_msg_init (&r, FCT_CMD_NONE);
  while (fct_h_now_ms () < end)
    {
      if (!recv_msg (s, &r, 200))
        continue;
      if (r.cmd == FCT_CMD_REPLY && r.req == req)
        {
          int st = r.status;
          if (body)
            {
              fct_err_t err;
              fct_err_clear (&err);
              *body = NULL;
              if (r.json_len)
                fct_json_parse (r.json, r.json_len, NULL, "reply", body, &err);
            }
          fct_msg_clear (&r);
          return st;
        }
      fct_msg_clear (&r);
    }
  fct_h_fail (&H, "no reply to request %llu", (unsigned long long)req);
}

int
main (void)
{
  fct_h_init (&H, "coord-crash");
  if (!fct_h_have_bin (&H, "facture-coordinator"))
    SKIP ("facture-coordinator not built");
  ctx = zmq_ctx_new ();
  snprintf (ep, sizeof ep, "tcp://127.0.0.1:%d", fct_h_free_port ());
  snprintf (state, sizeof state, "%s", fct_h_path (&H, "state"));
  snprintf (bin, sizeof bin, "%s", fct_h_binpath (&H, "facture-coordinator"));
  uint64_t seed = (uint64_t)getpid () * 0x9e3779b97f4a7c15ull;
  fprintf (stderr, "seed %llu\n", (unsigned long long)seed);

  int next = 0;
  for (int round = 0; round < 3; round++)
    {
      fct_proc_t *coord = start ();
      void *s = dealer ();
      seed = seed * 6364136223846793005ull + 1442695040888963407ull;
      int64_t kill_at = fct_h_now_ms () + 50 + (int64_t)((seed >> 33) % 300);
      /* Keep up to 64 submissions in flight; record each 201/208. */
      int inflight = 0;
      fct_msg_t r;
      fct_msg_init (&r, FCT_CMD_NONE);
      int limit = next + 1500; /* bounded work per round */
      while (fct_h_now_ms () < kill_at && next < limit)
        {
          while (inflight < 64 && next < limit)
            {
              send_submit (s, next++);
              inflight++;
            }
          if (recv_msg (s, &r, 20))
            {
              if (r.cmd == FCT_CMD_REPLY && r.req < MAXJOBS)
                {
                  CHECK (r.status == 201 || r.status == 208);
                  acked[r.req] = true;
                  inflight--;
                }
              fct_msg_clear (&r);
            }
        }
      fct_h_kill9 (coord);
      /* Replies already queued on our side were sent before the kill. */
      while (recv_msg (s, &r, 50))
        {
          if (r.cmd == FCT_CMD_REPLY && r.req < MAXJOBS && (r.status == 201 || r.status == 208))
            acked[r.req] = true;
          fct_msg_clear (&r);
        }
      zmq_close (s);
      int nacked = 0;
      for (int k = 0; k < next; k++)
        nacked += acked[k];
      fprintf (stderr, "round %d: %d sent, %d acknowledged before kill -9\n", round, next, nacked);

      /* Restart and check. */
      coord = start ();
      s = dealer ();
      int lost = 0, conflicts = 0;
      for (int k = 0; k < next; k++)
        {
          if (!acked[k])
            continue;
          fct_msg_t q;
          fct_msg_init (&q, FCT_CMD_STATUS);
          q.req = 100000 + (uint64_t)k;
          q.scope = FCT_SCOPE_JOB;
          snprintf (q.id, sizeof q.id, "c.%05d", k);
          fct_err_t err;
          fct_err_clear (&err);
          REQUIRE (fct_proto_send (s, NULL, &q, 0, &err) == 0);
          if (await_reply (s, q.req, NULL) != 200)
            lost++;
        }
      /* Resend everything ever sent: 201 (was not stored) or 208 (was). */
      for (int k = 0; k < next; k++)
        {
          send_submit (s, k);
          int st = await_reply (s, (uint64_t)k, NULL);
          if (st == 409)
            conflicts++;
          CHECK (st == 201 || st == 208);
          acked[k] = true;
        }
      fct_msg_t q;
      fct_msg_init (&q, FCT_CMD_STATUS);
      q.req = 999999;
      fct_json_t *body = NULL;
      fct_err_t err;
      fct_err_clear (&err);
      REQUIRE (fct_proto_send (s, NULL, &q, 0, &err) == 0);
      REQUIRE (await_reply (s, q.req, &body) == 200);
      double total = fct_json_number (fct_json_get (fct_json_get (body, "jobs"), "total"), -1);
      fct_json_free (&body);
      CHECK_MSG (lost == 0, "round %d: %d acknowledged jobs lost", round, lost);
      CHECK (conflicts == 0);
      CHECK_MSG (total == next, "round %d: %d distinct jobs sent, journal holds %.0f", round, next,
                 total);
      zmq_close (s);
      if (round < 2)
        fct_h_kill9 (coord);
      else
        {
          /* Lease across a restart: a worker takes a job, the coordinator dies,
           * the worker reconnects listing it and its result is stored. */
          void *w = dealer ();
          fct_msg_t m;
          fct_msg_init (&m, FCT_CMD_READY);
          snprintf (m.worker, sizeof m.worker, "wk");
          m.slots = 1;
          m.threads = 1;
          m.heartbeat_ms = 200;
          snprintf (m.kinds[0], sizeof m.kinds[0], "noop");
          m.nkinds = 1;
          REQUIRE (fct_proto_send (w, NULL, &m, 0, &err) == 0);
          fct_msg_t job;
          fct_msg_init (&job, FCT_CMD_NONE);
          bool got = false;
          for (int t = 0; t < 50 && !got; t++)
            {
              if (recv_msg (w, &job, 100) && job.cmd == FCT_CMD_JOB)
                got = true;
              else
                fct_msg_clear (&job);
            }
          REQUIRE (got);
          char jid[FCT_PROTO_ID_MAX + 1];
          snprintf (jid, sizeof jid, "%s", job.job);
          uint32_t attempt = job.attempt;
          fct_msg_clear (&job);
          fct_h_kill9 (coord);
          zmq_close (w);
          coord = start ();
          w = dealer ();
          fct_ref_t ref = { "", attempt, 500 };
          snprintf (ref.job, sizeof ref.job, "%s", jid);
          m.refs = &ref;
          m.nrefs = 1;
          REQUIRE (fct_proto_send (w, NULL, &m, 0, &err) == 0);
          bool aborted = false, welcomed = false;
          fct_msg_t x;
          fct_msg_init (&x, FCT_CMD_NONE);
          for (int t = 0; t < 10; t++)
            if (recv_msg (w, &x, 100))
              {
                welcomed |= x.cmd == FCT_CMD_WELCOME;
                aborted |= x.cmd == FCT_CMD_ABORT && !strcmp (x.job, jid);
                fct_msg_clear (&x);
              }
          CHECK (welcomed && !aborted);
          /* The report blob, then the RESULT. */
          const char *rep = "{}";
          uint8_t sha[32];
          fct_sha256 (rep, 2, sha, &err);
          fct_msg_init (&m, FCT_CMD_PUT_BEGIN);
          m.req = 1;
          memcpy (m.sha, sha, 32);
          m.size = 2;
          REQUIRE (fct_proto_send (w, NULL, &m, 0, &err) == 0);
          fct_msg_init (&m, FCT_CMD_PUT_CHUNK);
          m.req = 1;
          memcpy (m.sha, sha, 32);
          m.data = (const uint8_t *)rep;
          m.data_len = 2;
          REQUIRE (fct_proto_send (w, NULL, &m, 0, &err) == 0);
          fct_entry_t e = { "report.json", 2, { 0 } };
          memcpy (e.sha, sha, 32);
          fct_msg_init (&m, FCT_CMD_RESULT);
          snprintf (m.job, sizeof m.job, "%s", jid);
          m.attempt = attempt;
          m.entries = &e;
          m.nentries = 1;
          REQUIRE (fct_proto_send (w, NULL, &m, 0, &err) == 0);
          int outcome = -1;
          for (int t = 0; t < 50 && outcome < 0; t++)
            if (recv_msg (w, &x, 100))
              {
                if (x.cmd == FCT_CMD_JOB_ACK && !strcmp (x.job, jid))
                  outcome = x.outcome;
                fct_msg_clear (&x);
              }
          CHECK_MSG (outcome == FCT_OUTCOME_STORED, "result after restart: outcome %d", outcome);
          zmq_close (w);
          fct_h_signal (coord, SIGTERM);
          CHECK (fct_h_wait (coord, 5000) == 0);
        }
    }
  /* The journal itself. */
  char db[600];
  snprintf (db, sizeof db, "%s/journal.db", state);
  fct_journal_t *j = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_journal_open (db, NULL, &j, &err) == 0);
  CHECK (fct_journal_check (j, &err) == 0);
  fct_journal_close (&j);
  zmq_ctx_term (ctx);
  int rc = fct_check_done ();
  if (rc)
    fct_h_dump_logs (&H, 3000);
  fct_h_cleanup (&H);
  return rc;
}
