/* farm.noop: a coordinator and two worker processes run 40 noop jobs
 * (20 ms each) and one that always fails.  Every job must end done, the
 * failing one held after max_attempts (3) with the worker's message as its
 * reason; a resubmission answers 208; the checker finds nothing lost or
 * stored twice.  Bounded: 30 s for the jobs to finish. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "farm_common.h"

#define NJOBS 40

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-noop");
  int port = fct_h_free_port ();
  fct_proc_t *coord = farm_start_coordinator (&h, port, NULL);
  farm_start_worker (&h, "worker-1", "2", "1");
  farm_start_worker (&h, "worker-2", "2", "1");

  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "client");
  if (fct_hc_declare (&hc, "bench", 0) / 100 != 2)
    fct_h_fail (&h, "DECLARE was not accepted");
  static fct_checker_t ck;
  fct_ck_init (&ck);
  static char names[NJOBS + 1][64];
  const char *jobs[NJOBS + 1];
  for (int i = 0; i <= NJOBS; i++)
    {
      if (i < NJOBS)
        snprintf (names[i], sizeof names[i], "bench.n%03d", i);
      else
        snprintf (names[i], sizeof names[i], "bench.fails");
      jobs[i] = names[i];
      fct_ck_submit (&ck, jobs[i]);
      int st = fct_hc_submit_noop (&hc, jobs[i], "bench",
                                   i < NJOBS ? "{\"sleep_ms\": 20}"
                                             : "{\"fail\": \"deliberate failure for the test\"}");
      if (st != 201)
        fct_h_fail (&h, "SUBMIT %s answered %d, expected 201", jobs[i], st);
      fct_ck_ack (&ck, jobs[i]);
    }
  /* Idempotent: the same SUBMIT again changes nothing. */
  if (fct_hc_submit_noop (&hc, jobs[0], "bench", "{\"sleep_ms\": 20}") != 208)
    fct_h_fail (&h, "resubmission of %s did not answer 208", jobs[0]);
  if (fct_hc_submit_noop (&hc, jobs[0], "bench", "{\"sleep_ms\": 21}") != 409)
    fct_h_fail (&h, "conflicting resubmission of %s did not answer 409", jobs[0]);

  farm_wait_t w = { &hc, jobs, NJOBS + 1, 0 };
  if (!fct_h_wait_until (farm_all_finished, &w, 30000, 100))
    fct_h_fail (&h, "only %zu of %d jobs finished within 30 s", w.finished, NJOBS + 1);

  char state[32], reason[512];
  int attempt = 0;
  fct_hc_job_state (&hc, "bench.fails", state, sizeof state, reason, sizeof reason, &attempt);
  if (strcmp (state, "held") || !strstr (reason, "deliberate failure for the test"))
    fct_h_fail (&h, "bench.fails: state %s, reason '%s'", state, reason);
  fprintf (stderr, "bench.fails held after attempt %d: %s\n", attempt, reason);
  if (attempt != 3)
    fct_h_fail (&h, "bench.fails held at attempt %d, expected 3 (max_attempts)", attempt);

  farm_collect (&h, &hc, &ck, jobs, NJOBS + 1);
  fct_ck_report_t r;
  fct_ck_check (&ck, &r);
  if (!fct_ck_ok (&r) || r.done != NJOBS || r.held != 1)
    fct_h_fail (&h, "checker: done %zu held %zu", r.done, r.held);
  fct_hc_close (&hc);
  (void)coord;
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
