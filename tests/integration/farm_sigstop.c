/* farm.sigstop (fault): a worker frozen with SIGSTOP past its lease.
 * worker-1 takes a 1.5 s noop job and is stopped; the coordinator loses it
 * (no heartbeat for 600 ms), the job is leased again to worker-2 and
 * stored.  Then SIGCONT: worker-1 finishes its stale attempt (it was
 * stopped 1.2 s into it) and reconnects.  Its late outcome must change
 * nothing: either its RESULT is answered stale/duplicate (and counted), or
 * the coordinator's ABORT of the old attempt reaches it first and it drops
 * the outcome itself.  Either way the job is stored once, by worker-2's
 * attempt.  Bounded: 40 s. */
#include <signal.h>
#include <stdio.h>
#include <string.h>

#include "farm_common.h"

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-sigstop");
  farm_start_coordinator (&h, fct_h_free_port (), NULL);
  fct_proc_t *w1 = farm_start_worker (&h, "worker-1", "1", "1");
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0 || fct_hc_declare (&hc, "ss", 0) / 100 != 2)
    fct_h_fail (&h, "DECLARE");
  static fct_checker_t ck;
  fct_ck_init (&ck);
  static char names[1][64];
  const char *jobs[1];
  farm_submit_noops (&h, &hc, &ck, names, jobs, 0, 1, "ss", "{\"sleep_ms\": 1500}");
  int64_t until = fct_h_now_ms () + 10000;
  while (!farm_job_on (&hc, jobs, 1, "worker-1") && fct_h_now_ms () < until)
    fct_h_sleep_ms (20);
  if (fct_h_now_ms () >= until)
    fct_h_fail (&h, "worker-1 never took the job");
  fct_h_sleep_ms (1200);
  fct_h_signal (w1, SIGSTOP);
  fprintf (stderr, "worker-1 stopped while holding %s\n", jobs[0]);
  /* Now a second worker: the job must move to it once worker-1 is lost. */
  farm_start_worker (&h, "worker-2", "1", "1");
  farm_wait_t wt = { &hc, jobs, 1, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 15000, 50))
    fct_h_fail (&h, "the job was not re-leased and done while worker-1 was stopped");
  char who[128];
  int attempt = 0;
  fct_hc_job_string (&hc, jobs[0], "result_worker", who, sizeof who);
  fct_hc_job_state (&hc, jobs[0], NULL, 0, NULL, 0, &attempt);
  fprintf (stderr, "stored by %s, attempt %d\n", who, attempt);
  if (strcmp (who, "worker-2") != 0 || attempt < 2)
    fct_h_fail (&h, "stored by '%s' attempt %d; expected worker-2, attempt >= 2", who, attempt);

  fct_h_signal (w1, SIGCONT);
  /* worker-1 wakes, finishes attempt 1, reconnects and reports it. */
  until = fct_h_now_ms () + 15000;
  size_t late = 0, dropped = 0;
  while (late + dropped == 0 && fct_h_now_ms () < until)
    {
      fct_h_sleep_ms (100);
      late = fct_h_log_count (w1, "outcome=stale") + fct_h_log_count (w1, "outcome=duplicate");
      dropped = fct_h_log_count (w1, "outcome dropped (aborted)");
    }
  if (late + dropped == 0)
    fct_h_fail (&h, "worker-1's late outcome was neither answered stale/duplicate nor aborted");
  fct_hc_job_string (&hc, jobs[0], "result_worker", who, sizeof who);
  if (strcmp (who, "worker-2") != 0)
    fct_h_fail (&h, "the late result replaced the stored one (now '%s')", who);
  long long stale = fct_hc_counter (&hc, "stale_results"),
            dup = fct_hc_counter (&hc, "duplicate_results");
  fprintf (stderr, "late outcome of attempt 1: %s; stale_results %lld, duplicate_results %lld\n",
           late ? "sent and answered stale/duplicate" : "dropped by the worker after ABORT", stale,
           dup);
  if (late && stale + dup < 1)
    fct_h_fail (&h, "the coordinator did not count the late result");
  farm_collect (&h, &hc, &ck, jobs, 1);
  fct_ck_report_t r;
  fct_ck_check (&ck, &r);
  if (!fct_ck_ok (&r) || r.done != 1)
    fct_h_fail (&h, "checker");
  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
