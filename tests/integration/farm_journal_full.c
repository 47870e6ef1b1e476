/* farm.journal_full (fault): the coordinator's journal cannot grow (a
 * file size limit, `prlimit --fsize`, which fails its writes with EFBIG as
 * a full disk fails them with ENOSPC).  No-op SUBMITs one after another
 * until one cannot be committed:
 *   - that SUBMIT is answered at once, 503, with a message that says it
 *     was not done and what to do (before, it got no answer until the
 *     client's retries ran out);
 *   - the coordinator keeps serving: STATUS, which writes nothing, is
 *     answered 200, and the process is alive;
 *   - `facture submit` then ends with exit 7 at once, printing the reason;
 *   - after a restart without the limit, every job answered 201 is there
 *     and the refused one is not; submitted again it is 201.
 * Bounded: 60 s. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "farm_common.h"

enum
{
  MAX_JOBS = 2000
};

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-journal-full");
  if (access ("/usr/bin/prlimit", X_OK) != 0)
    {
      fprintf (stderr, "SKIP: /usr/bin/prlimit (util-linux) is not installed\n");
      fct_h_cleanup (&h);
      return 77;
    }
  int port = fct_h_free_port ();
  snprintf (farm_endpoint, sizeof farm_endpoint, "tcp://127.0.0.1:%d", port);
  char *argv[] = { "/usr/bin/prlimit",
                   "--fsize=400000",
                   (char *)fct_h_binpath (&h, "facture-coordinator"),
                   "--bind",
                   farm_endpoint,
                   "--state",
                   (char *)fct_h_path (&h, "coord"),
                   NULL };
  fct_proc_t *coord = fct_h_spawn (&h, "coordinator-limited", argv);
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "client");
  static char names[MAX_JOBS][64];
  int acked = 0, refused = -1;
  for (int i = 0; i < MAX_JOBS && refused < 0; i++)
    {
      snprintf (names[i], sizeof names[i], "full.n%04d", i);
      int64_t t0 = fct_h_now_ms ();
      int st = fct_hc_submit_noop (&hc, names[i], "full", "{\"sleep_ms\": 0, \"pad\": "
                                   "\"a few hundred bytes of params make each commit grow the "
                                   "journal's write-ahead log a little more than a bare job "
                                   "would, so that the limit is reached in a few hundred "
                                   "submissions rather than thousands\"}");
      int64_t ms = fct_h_now_ms () - t0;
      if (st == 201)
        acked++;
      else if (st == 503)
        {
          refused = i;
          fprintf (stderr, "SUBMIT %d answered 503 after %lld ms\n", i, (long long)ms);
          if (ms > 3000)
            fct_h_fail (&h, "the 503 took %lld ms: it should come at once", (long long)ms);
        }
      else
        fct_h_fail (&h, "SUBMIT %s answered %d (expected 201, then 503)", names[i], st);
    }
  if (refused < 0)
    fct_h_fail (&h, "%d SUBMITs were all committed: the file size limit did not bite", acked);
  /* The 503 goes out before the line is logged: wait for it (bounded). */
  for (int k = 0; k < 200 && fct_h_log_count (coord, "journal commit failed") < 1; k++)
    fct_h_sleep_ms (10);
  if (fct_h_log_count (coord, "journal commit failed") < 1)
    fct_h_fail (&h, "the coordinator did not log the failed commit within 2 s");
  char state[32], reason[256];
  int attempt;
  if (fct_hc_job_state (&hc, names[0], state, sizeof state, reason, sizeof reason, &attempt) != 200
      || strcmp (state, "queued") != 0)
    fct_h_fail (&h, "STATUS after the failed commit: not answered with the first job queued");
  if (!fct_h_alive (coord))
    fct_h_fail (&h, "the coordinator died of the full journal");
  /* The refusal told the client what happened, through `facture submit` too. */
  char *sargv[] = { (char *)fct_h_binpath (&h, "facture"), "submit", "--noop", "1", "--painting",
                    "full", "--prefix", "full.cli", "--coordinator", farm_endpoint, NULL };
  int64_t c0 = fct_h_now_ms ();
  fct_proc_t *cli = fct_h_spawn (&h, "submit-cli", sargv);
  int crc = fct_h_wait (cli, 30000);
  int64_t cms = fct_h_now_ms () - c0;
  fprintf (stderr, "facture submit while the journal is full: exit %d after %lld ms\n", crc,
           (long long)cms);
  if (crc != 7 || cms > 10000 || fct_h_log_count (cli, "not done: the coordinator could not") != 1)
    fct_h_fail (&h,
                "facture submit while the journal is full: exit %d after %lld ms (expected 7 "
                "at once, with the coordinator's reason)",
                crc, (long long)cms);

  fct_hc_close (&hc);
  fct_h_kill9 (coord);
  coord = farm_start_coordinator (&h, port, NULL);
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "client after the restart");
  for (int i = 0; i < refused; i++)
    if (fct_hc_job_state (&hc, names[i], state, sizeof state, reason, sizeof reason, &attempt)
        != 200)
      fct_h_fail (&h, "%s was answered 201 but is gone after the restart", names[i]);
  if (fct_hc_job_state (&hc, names[refused], state, sizeof state, reason, sizeof reason, &attempt)
      != 404)
    fct_h_fail (&h, "%s was answered 503 but is in the journal", names[refused]);
  if (fct_hc_submit_noop (&hc, names[refused], "full", "{}") != 201)
    fct_h_fail (&h, "%s submitted again after the restart was not 201", names[refused]);
  fprintf (stderr, "%d jobs acknowledged before the journal filled, all kept\n", acked);
  fct_hc_close (&hc);
  fct_h_kill9 (coord);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
