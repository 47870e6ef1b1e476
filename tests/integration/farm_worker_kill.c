/* farm.worker_kill (fault): kill -9 of a worker in the middle of a job.
 * Two workers, one slot each, six 1-second noop jobs.  Once worker-1
 * holds a job it is killed; the coordinator must notice (3 x 200 ms of
 * silence), lease that job again (attempt 2) to worker-2, and every job
 * must be done with nothing lost and nothing stored twice.  We also
 * measure how long the job waited before its new lease: at most liveness
 * x heartbeat + back-off + 1 s of slack.  Bounded: 40 s. */
#include <signal.h>
#include <stdio.h>
#include <string.h>

#include "farm_common.h"

#define N 6

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-wkill");
  farm_start_coordinator (&h, fct_h_free_port (), NULL);
  fct_proc_t *w1 = farm_start_worker (&h, "worker-1", "1", "1");
  farm_start_worker (&h, "worker-2", "1", "1");
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0 || fct_hc_declare (&hc, "wk", 0) / 100 != 2)
    fct_h_fail (&h, "DECLARE");
  static fct_checker_t ck;
  fct_ck_init (&ck);
  static char names[N][64];
  const char *jobs[N];
  farm_submit_noops (&h, &hc, &ck, names, jobs, 0, N, "wk", "{\"sleep_ms\": 1000}");

  const char *victim = NULL;
  int64_t until = fct_h_now_ms () + 10000;
  while (!victim && fct_h_now_ms () < until)
    {
      victim = farm_job_on (&hc, jobs, N, "worker-1");
      if (!victim)
        fct_h_sleep_ms (50);
    }
  if (!victim)
    fct_h_fail (&h, "worker-1 never held a job");
  fct_h_sleep_ms (300); /* mid-job */
  int64_t killed = fct_h_now_ms ();
  fct_h_kill9 (w1);
  fprintf (stderr, "killed worker-1 holding %s\n", victim);

  /* The victim is leased again, to worker-2. */
  int64_t releasedat = -1;
  while (fct_h_now_ms () < killed + 15000)
    {
      char w[128], state[32];
      int attempt = 0;
      fct_hc_job_state (&hc, victim, state, sizeof state, NULL, 0, &attempt);
      fct_hc_job_string (&hc, victim, "worker", w, sizeof w);
      if (attempt >= 2 && (!strcmp (state, "leased") || !strcmp (state, "done")))
        {
          releasedat = fct_h_now_ms ();
          if (strcmp (w, "worker-2") != 0)
            fct_h_fail (&h, "%s re-leased to '%s', not worker-2", victim, w);
          break;
        }
      fct_h_sleep_ms (20);
    }
  if (releasedat < 0)
    fct_h_fail (&h, "%s was not leased again within 15 s of the kill", victim);
  /* Expected: 600 ms to declare worker-1 lost + up to 400 ms back-off +
   * up to 1 s for worker-2 to free its slot (~2 s; measured 0.7-0.9 s on
   * an idle machine).  The bound is 5 s so that a loaded machine or a
   * sanitizer build does not fail it; that the loss was detected (and not
   * waited out) is asserted by the lost_workers counter below. */
  fprintf (stderr, "%s leased again %lld ms after the kill\n", victim,
           (long long)(releasedat - killed));
  if (releasedat - killed > 5000)
    fct_h_fail (&h, "re-lease took %lld ms (> 5000)", (long long)(releasedat - killed));

  farm_wait_t wt = { &hc, jobs, N, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 20000, 100))
    fct_h_fail (&h, "only %zu of %d jobs finished", wt.finished, N);
  farm_collect (&h, &hc, &ck, jobs, N);
  fct_ck_report_t r;
  fct_ck_check (&ck, &r);
  if (!fct_ck_ok (&r) || r.done != N)
    fct_h_fail (&h, "checker: %zu done", r.done);
  long long lost = fct_hc_counter (&hc, "lost_workers");
  fprintf (stderr, "coordinator lost_workers = %lld\n", lost);
  if (lost < 1)
    fct_h_fail (&h, "lost_workers counter is %lld", lost);
  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
