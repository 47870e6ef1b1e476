/* farm.sigterm (fault): SIGTERM to a worker in the middle of a job.
 * worker-1 holds a 4 s noop job when it gets SIGTERM: it must hand the job
 * back (RELEASE, not a failure: the attempt count does not grow toward the
 * hold), exit 0 within 2 s, and the job must move to worker-2 because of
 * the hand-back (no lease expiry, no lost worker) and be done.
 * Bounded: 40 s. */
#include <signal.h>
#include <stdio.h>
#include <string.h>

#include "farm_common.h"

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-sigterm");
  farm_start_coordinator (&h, fct_h_free_port (), NULL);
  fct_proc_t *w1 = farm_start_worker (&h, "worker-1", "1", "1");
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0 || fct_hc_declare (&hc, "st", 0) / 100 != 2)
    fct_h_fail (&h, "DECLARE");
  static fct_checker_t ck;
  fct_ck_init (&ck);
  static char names[1][64];
  const char *jobs[1];
  farm_submit_noops (&h, &hc, &ck, names, jobs, 0, 1, "st", "{\"sleep_ms\": 4000}");
  int64_t until = fct_h_now_ms () + 10000;
  while (!farm_job_on (&hc, jobs, 1, "worker-1") && fct_h_now_ms () < until)
    fct_h_sleep_ms (20);
  if (fct_h_now_ms () >= until)
    fct_h_fail (&h, "worker-1 never took the job");
  farm_start_worker (&h, "worker-2", "1", "1");
  fct_h_sleep_ms (500);
  int64_t t0 = fct_h_now_ms ();
  fct_h_signal (w1, SIGTERM);
  int rc = fct_h_wait (w1, 2000);
  fprintf (stderr, "worker-1 exited with %d %lld ms after SIGTERM\n", rc,
           (long long)(fct_h_now_ms () - t0));
  if (rc != 0)
    fct_h_fail (&h, "worker-1 did not exit 0 within 2 s of SIGTERM (status %d)", rc);
  if (fct_h_log_count (w1, "RELEASE job=st.n000") != 1)
    fct_h_fail (&h, "worker-1 did not hand its job back");
  /* Leased to worker-2 quickly: the hand-back, not a timeout. */
  int64_t moved = -1;
  while (fct_h_now_ms () < t0 + 10000)
    {
      if (farm_job_on (&hc, jobs, 1, "worker-2"))
        {
          moved = fct_h_now_ms () - t0;
          break;
        }
      fct_h_sleep_ms (20);
    }
  fprintf (stderr, "the job reached worker-2 %lld ms after SIGTERM\n", (long long)moved);
  /* Timing is only a sanity bound (5 s; sanitizer builds on a loaded
   * machine are slow): the proof that the hand-back moved the job is in
   * the counters below — a release, and no lease expiry, lost worker or
   * failure. */
  if (moved < 0 || moved > 5000)
    fct_h_fail (&h, "the job took %lld ms to reach worker-2", (long long)moved);
  farm_wait_t wt = { &hc, jobs, 1, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 15000, 100))
    fct_h_fail (&h, "the job did not finish on worker-2");
  long long failures = fct_hc_counter (&hc, "failures"),
            releases = fct_hc_counter (&hc, "releases"),
            expiries = fct_hc_counter (&hc, "lease_expiries"),
            lost = fct_hc_counter (&hc, "lost_workers");
  fprintf (stderr, "releases %lld, failures %lld, lease expiries %lld, lost workers %lld\n",
           releases, failures, expiries, lost);
  if (releases < 1 || failures != 0 || expiries != 0 || lost != 0)
    fct_h_fail (&h, "expected a release and no failure, expiry or lost worker");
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
