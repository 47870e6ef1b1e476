/* farm.security (fault): a coordinator with CURVE on and an allow-list,
 * attacked while it serves.
 *
 * Keys are made with `facture keygen` (coordinator; worker-1, tester and
 * dome-agent allow-listed; an intruder key that is not).  Checked:
 * - the allow-listed worker connects over CURVE and runs jobs;
 * - a worker with an unknown key never gets a WELCOME, and the
 *   coordinator's ZAP handler logs the refusal of that key;
 * - a worker whose key is allowed but who claims another name in READY is
 *   refused (identity counter);
 * - a client without CURVE gets nothing;
 * - an authenticated peer that sends malformed, truncated, wrong-version,
 *   unknown-command and empty frames has them counted (bad_frames) and
 *   dropped, and one that sends more than ZMQ_MAXMSGSIZE (16 MiB) is cut
 *   off by libzmq — while all of it happens, the jobs submitted before and
 *   after still complete;
 * - FORGET from an agent key (the dome's) is refused and changes nothing;
 *   from the client key it forgets the painting.  Bounded: 60 s. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <zmq.h>

#include "facture/curve.h"
#include "farm_common.h"

#define N 10

static void
keygen (fct_h_t *h, const char *base, const char *allow, const char *name, const char *role)
{
  char *argv[12];
  int n = 0;
  argv[n++] = (char *)fct_h_binpath (h, "facture");
  argv[n++] = "keygen";
  argv[n++] = (char *)base;
  if (allow)
    {
      argv[n++] = "--allow";
      argv[n++] = (char *)allow;
      argv[n++] = "--name";
      argv[n++] = (char *)name;
      argv[n++] = "--role";
      argv[n++] = (char *)role;
    }
  argv[n] = NULL;
  if (fct_h_run (h, "keygen", argv, 10000) != 0)
    fct_h_fail (h, "facture keygen %s failed", base);
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-security");
  static char coordk[1024], allow[1024], w1k[1024], testerk[1024], intrk[1024], coordpub[1100],
      setk[1100], seta[1100];
  snprintf (coordk, sizeof coordk, "%s", fct_h_path (&h, "coordinator"));
  snprintf (allow, sizeof allow, "%s", fct_h_path (&h, "allow.txt"));
  snprintf (w1k, sizeof w1k, "%s", fct_h_path (&h, "worker-1"));
  snprintf (testerk, sizeof testerk, "%s", fct_h_path (&h, "tester"));
  snprintf (intrk, sizeof intrk, "%s", fct_h_path (&h, "intruder"));
  keygen (&h, coordk, NULL, NULL, NULL);
  keygen (&h, w1k, allow, "worker-1", "worker");
  keygen (&h, testerk, allow, "tester", "client");
  char agentk[1100];
  snprintf (agentk, sizeof agentk, "%s", fct_h_path (&h, "dome-agent"));
  keygen (&h, agentk, allow, "dome-agent", "agent");
  keygen (&h, intrk, NULL, NULL, NULL);
  snprintf (coordpub, sizeof coordpub, "%s.pub", coordk);
  snprintf (setk, sizeof setk, "secret_key=%s.key", coordk);
  snprintf (seta, sizeof seta, "allow_list=%s", allow);

  int port = fct_h_free_port ();
  snprintf (farm_endpoint, sizeof farm_endpoint, "tcp://127.0.0.1:%d", port);
  char *cargv[] = { (char *)fct_h_binpath (&h, "facture-coordinator"),
                    "--bind",
                    farm_endpoint,
                    "--state",
                    (char *)fct_h_path (&h, "coord"),
                    "--set",
                    "curve=on",
                    "--set",
                    setk,
                    "--set",
                    seta,
                    "--set",
                    "heartbeat_ms=200",
                    NULL };
  fct_proc_t *coord = fct_h_spawn (&h, "coordinator", cargv);

  char w1key[1100], intkey[1100];
  snprintf (w1key, sizeof w1key, "%s.key", w1k);
  snprintf (intkey, sizeof intkey, "%s.key", intrk);
  char *w1argv[] = { (char *)fct_h_binpath (&h, "facture-worker"),
                     "--coordinator",
                     farm_endpoint,
                     "--key",
                     w1key,
                     "--server-key",
                     coordpub,
                     "--work",
                     (char *)fct_h_path (&h, "work-w1"),
                     "--heartbeat-ms",
                     "200",
                     NULL };
  fct_proc_t *w1 = fct_h_spawn (&h, "worker-1", w1argv);
  char *iargv[] = { (char *)fct_h_binpath (&h, "facture-worker"),
                    "--coordinator",
                    farm_endpoint,
                    "--key",
                    intkey,
                    "--server-key",
                    coordpub,
                    "--name",
                    "worker-1",
                    "--work",
                    (char *)fct_h_path (&h, "work-intruder"),
                    "--heartbeat-ms",
                    "200",
                    NULL };
  fct_proc_t *intr = fct_h_spawn (&h, "worker-intruder", iargv);
  /* Allowed key, false name: worker-1's key claiming to be "admin". */
  char *fargv[] = { (char *)fct_h_binpath (&h, "facture-worker"),
                    "--coordinator",
                    farm_endpoint,
                    "--key",
                    w1key,
                    "--server-key",
                    coordpub,
                    "--name",
                    "admin",
                    "--work",
                    (char *)fct_h_path (&h, "work-false"),
                    "--heartbeat-ms",
                    "200",
                    NULL };
  fct_proc_t *liar = fct_h_spawn (&h, "worker-false-name", fargv);

  char testkey[1100];
  snprintf (testkey, sizeof testkey, "%s.key", testerk);
  fct_hc_t hc;
  if (fct_hc_open_curve (&hc, farm_endpoint, 10, testkey, coordpub) != 0
      || fct_hc_declare (&hc, "sec", 0) / 100 != 2)
    fct_h_fail (&h, "the allow-listed client could not DECLARE over CURVE");
  static fct_checker_t ck;
  fct_ck_init (&ck);
  static char names[2 * N][64];
  const char *jobs[2 * N];
  farm_submit_noops (&h, &hc, &ck, names, jobs, 0, N, "sec", "{\"sleep_ms\": 50}");

  /* The attack, from an authenticated connection (tester's key). */
  fct_curve_keypair_t tkp, srv;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_curve_keypair_load (testkey, &tkp, &err) || fct_curve_keypair_load (coordpub, &srv, &err))
    fct_h_fail (&h, "%s", err.msg);
  void *ctx = zmq_ctx_new ();
  void *raw = NULL;
  if (fct_curve_dealer (ctx, farm_endpoint, &tkp, srv.public_z85, &raw, &err) != 0)
    fct_h_fail (&h, "%s", err.msg);
  long long bad0 = fct_hc_counter (&hc, "bad_frames");
  const unsigned char good_hdr[8] = { 'F', 'C', 'T', 'P', 1, 0x42, 0, 0 };
  const unsigned char bad_sig[8] = { 'X', 'C', 'T', 'P', 1, 0x42, 0, 0 };
  const unsigned char bad_ver[8] = { 'F', 'C', 'T', 'P', 9, 0x42, 0, 0 };
  const unsigned char bad_cmd[8] = { 'F', 'C', 'T', 'P', 1, 0x7f, 0, 0 };
  const unsigned char flags[8] = { 'F', 'C', 'T', 'P', 1, 0x42, 0, 1 };
  const unsigned char trunc_body[3] = { 0, 0, 0 }; /* STATUS needs 8 + ... bytes */
  int sent = 0;
  zmq_send (raw, "garbage", 7, 0), sent++;                                   /* 1 frame */
  zmq_send (raw, bad_sig, 8, ZMQ_SNDMORE), zmq_send (raw, "", 0, 0), sent++; /* signature */
  zmq_send (raw, bad_cmd, 8, ZMQ_SNDMORE), zmq_send (raw, "", 0, 0), sent++; /* command */
  zmq_send (raw, flags, 8, ZMQ_SNDMORE), zmq_send (raw, "", 0, 0), sent++;   /* flags */
  zmq_send (raw, good_hdr, 8, ZMQ_SNDMORE), zmq_send (raw, trunc_body, 3, 0),
      sent++; /* truncated */
  zmq_send (raw, good_hdr, 8, ZMQ_SNDMORE), zmq_send (raw, "", 0, ZMQ_SNDMORE),
      zmq_send (raw, "x", 1, ZMQ_SNDMORE), zmq_send (raw, "y", 1, 0), sent++; /* 4 frames */
  zmq_send (raw, bad_ver, 8, ZMQ_SNDMORE), zmq_send (raw, "", 0, 0), sent++;  /* version */
  /* Oversized: 17 MiB in one frame; libzmq drops the connection. */
  size_t big = 17u << 20;
  char *huge = calloc (1, big);
  if (huge)
    zmq_send (raw, huge, big, ZMQ_DONTWAIT);
  free (huge);
  fct_h_sleep_ms (500);
  long long bad1 = fct_hc_counter (&hc, "bad_frames");
  fprintf (stderr, "bad_frames %lld -> %lld after %d malformed messages\n", bad0, bad1, sent);
  if (bad1 - bad0 < sent)
    fct_h_fail (&h, "only %lld of %d malformed messages were counted", bad1 - bad0, sent);
  zmq_close (raw);
  zmq_ctx_term (ctx);

  /* A client without CURVE gets no answer at all. */
  fct_hc_t plain;
  fct_hc_open (&plain, farm_endpoint, 1);
  if (fct_hc_declare (&plain, "sec", 0) != -1)
    fct_h_fail (&h, "a client without CURVE got an answer");
  fct_hc_close (&plain);

  /* Still serving: more jobs, and all of them finish on worker-1. */
  farm_submit_noops (&h, &hc, &ck, names, jobs, N, N, "sec", "{\"sleep_ms\": 50}");
  farm_wait_t wt = { &hc, jobs, 2 * N, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 30000, 100))
    fct_h_fail (&h, "only %zu of %d jobs finished", wt.finished, 2 * N);
  if (fct_h_log_count (intr, "WELCOME") != 0)
    fct_h_fail (&h, "the intruder got a WELCOME");
  if (fct_h_log_count (liar, "WELCOME") != 0)
    fct_h_fail (&h, "the worker with a false name got a WELCOME");
  if (fct_h_log_count (coord, "refused unknown key") == 0)
    fct_h_fail (&h, "the coordinator did not log the intruder's refusal");
  long long identity = fct_hc_counter (&hc, "identity");
  fprintf (stderr, "identity refusals %lld; intruder refusals logged %zu\n", identity,
           fct_h_log_count (coord, "refused unknown key"));
  if (identity < 1)
    fct_h_fail (&h, "the false-name READY was not counted as identity");
  /* The refusals in STATUS too (counters and the refused keys an admin
   * would add): the intruder's public key, with its attempts. */
  long long zap_ok = fct_hc_counter (&hc, "zap_accepted"),
            zap_no = fct_hc_counter (&hc, "zap_refused");
  fprintf (stderr, "zap_accepted %lld, zap_refused %lld\n", zap_ok, zap_no);
  if (zap_ok < 2 || zap_no < 1)
    fct_h_fail (&h, "the ZAP counters do not show the accepted peers and the refused intruder");
  char intrpub[1100];
  snprintf (intrpub, sizeof intrpub, "%s.key", intrk);
  fct_curve_keypair_t ikp;
  if (fct_curve_keypair_load (intrpub, &ikp, &err))
    fct_h_fail (&h, "%s", err.msg);
  fct_json_t *farm = fct_hc_farm_status (&hc);
  const fct_json_t *keys = fct_json_get (farm, "refused_keys");
  bool listed = false;
  for (size_t i = 0; i < fct_json_len (keys); i++)
    {
      const fct_json_t *k = fct_json_at (keys, i);
      if (!strcmp (fct_json_string (fct_json_get (k, "public_key"), ""), ikp.public_z85)
          && fct_json_number (fct_json_get (k, "attempts"), 0) >= 1
          && strcmp (fct_json_string (fct_json_get (k, "address"), ""), "127.0.0.1") == 0)
        listed = true;
    }
  fct_json_free (&farm);
  if (!listed)
    fct_h_fail (&h, "STATUS refused_keys does not list the intruder's key from 127.0.0.1");
  /* And `facture status` shows them to the admin. */
  char *sargv[] = { (char *)fct_h_binpath (&h, "facture"),
                    "status",
                    "--coordinator",
                    farm_endpoint,
                    "--key",
                    testkey,
                    "--server-key",
                    coordpub,
                    NULL };
  fct_proc_t *st = fct_h_spawn (&h, "status-cli", sargv);
  if (fct_h_wait (st, 20000) != 0)
    fct_h_fail (&h, "facture status failed");
  if (fct_h_log_count (st, "refused keys") != 1 || fct_h_log_count (st, ikp.public_z85) != 1)
    fct_h_fail (&h, "facture status does not list the refused intruder key");
  farm_collect (&h, &hc, &ck, jobs, 2 * N);
  fct_ck_report_t r;
  fct_ck_check (&ck, &r);
  if (!fct_ck_ok (&r) || r.done != 2 * N)
    fct_h_fail (&h, "checker");
  if (fct_h_log_count (w1, "outcome=stored") != 2 * N)
    fct_h_fail (&h, "worker-1 stored %zu jobs, expected %d", fct_h_log_count (w1, "outcome=stored"),
                2 * N);
  /* FORGET is for client keys only: the dome's agent key is refused (400,
   * exit 3) and nothing is forgotten; the tester's client key may. */
  char agentkey[1200];
  snprintf (agentkey, sizeof agentkey, "%s.key", agentk);
  char *fargs[] = { (char *)fct_h_binpath (&h, "facture"),
                    "forget",
                    "painting",
                    "sec",
                    "--coordinator",
                    farm_endpoint,
                    "--key",
                    agentkey,
                    "--server-key",
                    coordpub,
                    NULL };
  int frc = fct_h_run (&h, "forget-agent", fargs, 20000);
  char state[32], reason[256];
  int attempt;
  if (frc != 3
      || fct_hc_job_state (&hc, jobs[0], state, sizeof state, reason, sizeof reason, &attempt)
             != 200)
    fct_h_fail (&h, "forget with an agent key: exit %d (expected 3), and the job must stay", frc);
  fargs[7] = testkey;
  if ((frc = fct_h_run (&h, "forget-client", fargs, 20000)) != 0
      || fct_hc_job_state (&hc, jobs[0], state, sizeof state, reason, sizeof reason, &attempt)
             != 404)
    fct_h_fail (&h, "forget with the client key: exit %d (expected 0), the job must be gone", frc);
  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
