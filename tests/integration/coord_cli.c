/* coord_cli.c: the `facture` client verbs against a real coordinator and a
 * real facture-worker (noop jobs), on loopback.
 *
 * Shown, by exit code and output: submit --noop (stored, then "already
 * there" on a rerun: idempotent); watch until done (0); status of the farm,
 * a painting and a job (0), of a missing job (8); jobs that fail are held
 * with their message and watch exits 1; retry queues them again; cancel of
 * queued jobs; fetch of done jobs writes every output with its digest
 * checked, and a second fetch downloads nothing; an unreachable coordinator
 * exits 7; a bad option exits 2.  Bounded: ~15 s.
 */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"
#include "harness.h"

static fct_h_t H;
static char ep[256], fbin[512];
static int ncli;

/* Runs `facture ARGS... --coordinator EP`; returns the exit code; *log
 * gets the process (for its output). */
static int
cli (fct_proc_t **log, const char *a0, const char *a1, const char *a2, const char *a3,
     const char *a4, const char *a5)
{
  char name[32];
  snprintf (name, sizeof name, "cli%02d-%s", ++ncli, a0);
  const char *args[] = { a0, a1, a2, a3, a4, a5 };
  char *argv[16];
  int n = 0;
  argv[n++] = fbin;
  for (int i = 0; i < 6 && args[i]; i++)
    argv[n++] = (char *)args[i];
  argv[n++] = "--coordinator";
  argv[n++] = ep;
  argv[n] = NULL;
  int64_t t0 = fct_h_now_ms ();
  int rc = fct_h_run (&H, name, argv, 30000);
  if (getenv ("FCT_TEST_VERBOSE"))
    fprintf (stderr, "%s: exit %d in %lld ms\n", name, rc, (long long)(fct_h_now_ms () - t0));
  if (log)
    *log = &H.procs[H.nprocs - 1];
  return rc;
}

int
main (void)
{
  fct_h_init (&H, "coord-cli");
  if (!fct_h_have_bin (&H, "facture-coordinator") || !fct_h_have_bin (&H, "facture-worker")
      || !fct_h_have_bin (&H, "facture"))
    SKIP ("facture, facture-coordinator or facture-worker not built");
  snprintf (fbin, sizeof fbin, "%s", fct_h_binpath (&H, "facture"));
  char epfile[512], state[512], cbin[512], wbin[512], work[512];
  snprintf (epfile, sizeof epfile, "%s", fct_h_path (&H, "endpoint"));
  snprintf (state, sizeof state, "%s", fct_h_path (&H, "state"));
  snprintf (work, sizeof work, "%s", fct_h_path (&H, "work"));
  snprintf (cbin, sizeof cbin, "%s", fct_h_binpath (&H, "facture-coordinator"));
  snprintf (wbin, sizeof wbin, "%s", fct_h_binpath (&H, "facture-worker"));
  char *cargv[] = { cbin,
                    "--bind",
                    "tcp://127.0.0.1:0",
                    "--state",
                    state,
                    "--endpoint-file",
                    epfile,
                    "--set",
                    "max_attempts=2",
                    "--set",
                    "backoff_base_ms=100",
                    NULL };
  fct_h_spawn (&H, "coordinator", cargv);
  for (int i = 0; i < 300 && access (epfile, F_OK) != 0; i++)
    fct_h_sleep_ms (50);
  FILE *f = fopen (epfile, "r");
  if (!f || !fgets (ep, sizeof ep, f))
    fct_h_fail (&H, "coordinator did not write its endpoint");
  fclose (f);

  fct_proc_t *p;
  /* Usage errors and an unreachable coordinator. */
  CHECK (cli (NULL, "status", "--bogus", NULL, NULL, NULL, NULL) == 2);
  {
    char *argv[]
        = { fbin, "status", "--coordinator", "tcp://127.0.0.1:1", "--timeout", "200", NULL };
    CHECK (fct_h_run (&H, "unreachable", argv, 10000) == 7);
  }

  /* Jobs queued before any worker: cancel some, then run the rest. */
  CHECK (cli (&p, "submit", "--noop", "6", "--painting", "P1", NULL) == 0);
  CHECK (fct_h_log_count (p, "6 job(s) stored, 0 already there") == 1);
  CHECK (cli (&p, "submit", "--noop", "6", "--painting", "P1", NULL) == 0);
  CHECK (fct_h_log_count (p, "0 job(s) stored, 6 already there") == 1);
  CHECK (cli (&p, "cancel", "job", "P1.noop.000005", NULL, NULL, NULL) == 0);
  CHECK (fct_h_log_count (p, "1 job(s) canceled") == 1);
  CHECK (cli (&p, "cancel", "job", "P1.noop.000005", NULL, NULL, NULL) == 0);
  CHECK (fct_h_log_count (p, "0 job(s) canceled") == 1);
  CHECK (cli (NULL, "status", "job", "nosuch", NULL, NULL, NULL) == 8);
  /* Two jobs that always fail: held after 2 attempts. */
  CHECK (cli (NULL, "submit", "--noop", "2", "--painting", "P2", "--fail") != 0); /* needs value */
  {
    char *argv[] = { fbin,
                     "submit",
                     "--noop",
                     "2",
                     "--painting",
                     "P2",
                     "--fail",
                     "decoder: truncated JPEG",
                     "--coordinator",
                     ep,
                     NULL };
    CHECK (fct_h_run (&H, "submit-fail", argv, 30000) == 0);
  }

  char *wargv[] = { wbin, "--coordinator", ep,   "--name",  "w1",   "--slots",
                    "2",  "--work",        work, "--kinds", "noop", NULL };
  fct_h_spawn (&H, "worker", wargv);

  /* P1: 5 jobs done, 1 canceled -> watch exits 1 (something canceled). */
  CHECK (cli (&p, "watch", "painting", "P1", "--interval", "100", NULL) == 1);
  CHECK (fct_h_log_count (p, "5/6 done") >= 1);
  /* P2: held with the worker's message. */
  CHECK (cli (&p, "watch", "painting", "P2", "--interval", "100", NULL) == 1);
  CHECK (fct_h_log_count (p, "2 held") >= 1);
  CHECK (cli (&p, "status", "job", "P2.noop.000000", NULL, NULL, NULL) == 0);
  CHECK (fct_h_log_count (p, "held") >= 1 && fct_h_log_count (p, "truncated JPEG") >= 1);
  CHECK (cli (&p, "status", NULL, NULL, NULL, NULL, NULL) == 0);
  CHECK (fct_h_log_count (p, "w1") >= 1 && fct_h_log_count (p, "jobs: 8 total, 5 done") == 1);
  CHECK (cli (&p, "status", "--json", NULL, NULL, NULL, NULL) == 0);
  CHECK (fct_h_log_count (p, "\"counters\"") == 1);

  /* Retry: the canceled P1 job runs to done; watch P1 exits 0. */
  CHECK (cli (&p, "retry", "painting", "P1", NULL, NULL, NULL) == 0);
  CHECK (fct_h_log_count (p, "1 job(s) queued again") == 1);
  CHECK (cli (NULL, "watch", "painting", "P1", "--interval", "100", NULL) == 0);
  CHECK (cli (NULL, "retry", "job", "P1.noop.000000", NULL, NULL, NULL) == 9); /* done */

  /* Fetch P1's results, twice. */
  char out[512];
  snprintf (out, sizeof out, "%s", fct_h_path (&H, "results"));
  CHECK (cli (&p, "fetch", "painting", "P1", "--out", out, NULL) == 0);
  CHECK (fct_h_log_count (p, "6 job(s) done, 0 not done") == 1);
  size_t fetched = fct_h_log_count (p, "file(s) fetched");
  CHECK (fetched == 1);
  CHECK (cli (&p, "fetch", "painting", "P1", "--out", out, NULL) == 0);
  CHECK (fct_h_log_count (p, " 0 file(s) fetched") == 1);
  /* P2 is held: fetch says so with exit 1. */
  CHECK (cli (NULL, "fetch", "painting", "P2", "--out", out, NULL) == 1);

  int rc = fct_check_done ();
  if (rc)
    fct_h_dump_logs (&H, 1500);
  fct_h_cleanup (&H);
  return rc;
}
