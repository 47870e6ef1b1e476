/* coord_rate.c: how many no-op jobs per second one facture-coordinator
 * process moves, with 1, 2, 4 and 8 scripted workers that answer every JOB
 * at once (RESULT with no outputs), so the figure is the coordinator's own
 * capacity: journal commits, leases, results, sends.  The real worker's
 * figure is tests/bench/farm.
 *
 * For each worker count: N jobs are submitted (pipelined), the workers
 * connect, and the time from the first JOB to the last JOB_ACK is measured.
 * Checked: every job is done exactly once (results == N, no duplicates,
 * farm status done == N).  The rate is printed, not asserted: the machine
 * is shared, so a threshold would test the neighbours (target from
 * issue 4: >= 2000 jobs/s).
 */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <zmq.h>

#include "check.h"
#include "facture/json.h"
#include "facture/proto.h"
#include "harness.h"

static fct_h_t H;
static void *ctx;

#define SLOTS 16

static void *
dealer (const char *ep)
{
  void *s = zmq_socket (ctx, ZMQ_DEALER);
  int zero = 0;
  zmq_setsockopt (s, ZMQ_LINGER, &zero, sizeof zero);
  REQUIRE (zmq_connect (s, ep) == 0);
  return s;
}

static void
sendm (void *s, fct_msg_t *m)
{
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_proto_send (s, NULL, m, 0, &err))
    fct_h_fail (&H, "send: %s", err.msg);
}

static double
run (int nworkers, int n, int round)
{
  char epfile[512], state[512], bin[512], ep[256], name[64];
  snprintf (name, sizeof name, "ep%d", round);
  snprintf (epfile, sizeof epfile, "%s", fct_h_path (&H, name));
  snprintf (name, sizeof name, "state%d", round);
  snprintf (state, sizeof state, "%s", fct_h_path (&H, name));
  snprintf (bin, sizeof bin, "%s", fct_h_binpath (&H, "facture-coordinator"));
  char *argv[] = { bin,    "--bind", "tcp://127.0.0.1:0", "--state", state, "--endpoint-file",
                   epfile, "--set",  "heartbeat_ms=2000", NULL };
  snprintf (name, sizeof name, "coordinator%d", round);
  fct_proc_t *coord = fct_h_spawn (&H, name, argv);
  for (int i = 0; i < 300 && access (epfile, F_OK) != 0; i++)
    fct_h_sleep_ms (50);
  FILE *f = fopen (epfile, "r");
  if (!f || !fgets (ep, sizeof ep, f))
    fct_h_fail (&H, "no endpoint");
  fclose (f);

  /* Submit n jobs, pipelined. */
  void *cl = dealer (ep);
  fct_msg_t m, r;
  fct_msg_init (&r, FCT_CMD_NONE);
  for (int k = 0; k < n; k++)
    {
      fct_msg_init (&m, FCT_CMD_SUBMIT);
      m.req = (uint64_t)k;
      snprintf (m.job, sizeof m.job, "n.%06d", k);
      snprintf (m.kind, sizeof m.kind, "noop");
      snprintf (m.painting, sizeof m.painting, "P");
      sendm (cl, &m);
    }
  int acked = 0;
  fct_proto_reason_t reason;
  fct_err_t err;
  while (acked < n)
    {
      zmq_pollitem_t it = { cl, 0, ZMQ_POLLIN, 0 };
      if (zmq_poll (&it, 1, 10000) <= 0)
        fct_h_fail (&H, "SUBMIT replies stopped at %d/%d", acked, n);
      fct_err_clear (&err);
      if (fct_proto_recv (cl, NULL, &r, 0, &reason, &err) == 0 && r.cmd == FCT_CMD_REPLY)
        acked += r.status == 201;
      fct_msg_clear (&r);
    }

  /* Workers. */
  void *w[8];
  zmq_pollitem_t items[8];
  for (int i = 0; i < nworkers; i++)
    {
      w[i] = dealer (ep);
      fct_msg_init (&m, FCT_CMD_READY);
      snprintf (m.worker, sizeof m.worker, "w%d", i);
      m.slots = SLOTS;
      m.threads = 1;
      m.heartbeat_ms = 2000;
      snprintf (m.kinds[0], sizeof m.kinds[0], "noop");
      m.nkinds = 1;
      sendm (w[i], &m);
      items[i] = (zmq_pollitem_t){ w[i], 0, ZMQ_POLLIN, 0 };
    }
  int done = 0, dup = 0;
  int64_t t0 = 0, t1 = 0;
  while (done < n)
    {
      if (zmq_poll (items, nworkers, 10000) <= 0)
        fct_h_fail (&H, "jobs stopped at %d/%d", done, n);
      for (int i = 0; i < nworkers; i++)
        {
          while (fct_err_clear (&err),
                 fct_proto_recv (w[i], NULL, &r, ZMQ_DONTWAIT, &reason, &err) == 0)
            {
              if (r.cmd == FCT_CMD_JOB)
                {
                  if (!t0)
                    t0 = fct_h_now_ms ();
                  fct_msg_init (&m, FCT_CMD_RESULT);
                  snprintf (m.job, sizeof m.job, "%s", r.job);
                  m.attempt = r.attempt;
                  sendm (w[i], &m);
                }
              else if (r.cmd == FCT_CMD_JOB_ACK)
                {
                  done += r.outcome == FCT_OUTCOME_STORED;
                  dup += r.outcome != FCT_OUTCOME_STORED;
                }
              fct_msg_clear (&r);
            }
        }
    }
  t1 = fct_h_now_ms ();
  CHECK (dup == 0);
  /* The journal agrees. */
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.req = 1u << 30;
  sendm (cl, &m);
  double jdone = -1, results = -1, commits = -1;
  for (int t = 0; t < 100 && jdone < 0; t++)
    {
      zmq_pollitem_t it = { cl, 0, ZMQ_POLLIN, 0 };
      if (zmq_poll (&it, 1, 100) <= 0)
        continue;
      fct_err_clear (&err);
      if (fct_proto_recv (cl, NULL, &r, 0, &reason, &err) == 0 && r.cmd == FCT_CMD_REPLY
          && r.req == m.req)
        {
          fct_json_t *body = NULL;
          if (fct_json_parse (r.json, r.json_len, NULL, "status", &body, &err) == 0)
            {
              jdone = fct_json_number (fct_json_get (fct_json_get (body, "jobs"), "done"), -1);
              results
                  = fct_json_number (fct_json_get (fct_json_get (body, "counters"), "results"), -1);
              commits
                  = fct_json_number (fct_json_get (fct_json_get (body, "counters"), "commits"), -1);
            }
          fct_json_free (&body);
        }
      fct_msg_clear (&r);
    }
  CHECK (jdone == n && results == n);
  double secs = (double)(t1 - t0) / 1000.0;
  double rate = secs > 0 ? n / secs : 0;
  printf ("%d worker(s) x %d slots: %d jobs in %.3f s = %.0f jobs/s (%.0f commits in all)\n",
          nworkers, SLOTS, n, secs, rate, commits);
  for (int i = 0; i < nworkers; i++)
    zmq_close (w[i]);
  zmq_close (cl);
  fct_h_signal (coord, SIGTERM);
  fct_h_wait (coord, 5000);
  return rate;
}

int
main (void)
{
  fct_h_init (&H, "coord-rate");
  if (!fct_h_have_bin (&H, "facture-coordinator"))
    SKIP ("facture-coordinator not built");
  ctx = zmq_ctx_new ();
  const int counts[] = { 1, 2, 4, 8 };
  for (int i = 0; i < 4; i++)
    run (counts[i], 1000, i);
  zmq_ctx_term (ctx);
  int rc = fct_check_done ();
  if (rc)
    fct_h_dump_logs (&H, 3000);
  fct_h_cleanup (&H);
  return rc;
}
