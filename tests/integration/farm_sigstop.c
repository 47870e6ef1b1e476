/* farm.sigstop (fault): a worker frozen with SIGSTOP past its lease, whose
 * late RESULT then reaches the coordinator.
 * worker-1 takes a 1.5 s noop job and is stopped 1.2 s into it; the
 * coordinator loses it (no heartbeat for 600 ms), the job is leased again
 * to worker-2 and stored.  Then the coordinator itself is stopped and
 * worker-1 continued: it finishes its stale attempt while the coordinator
 * cannot answer, loses it, and reconnects.  When the coordinator continues,
 * worker-1's READY lists the finished attempt; the coordinator answers
 * WELCOME and, the attempt no longer being leased to it, ABORT; the
 * worker resends its unacknowledged RESULT on WELCOME, before it reads the
 * ABORT (docs/protocol.md §5: outcomes are resent after every WELCOME).
 * That is the real race of a worker cut off past its lease, produced
 * without a test hook: the RESULT must be answered stale or duplicate,
 * counted, and change nothing (the job stays stored once, by worker-2's
 * attempt; results stored = 1).  Freezing the coordinator is what makes it
 * deterministic: without it, worker-1 heartbeats as soon as it wakes, the
 * coordinator's ABORT comes before the 0.3 s left of the job end, and the
 * worker drops the outcome itself.  Bounded: 40 s. */
#include <signal.h>
#include <stdio.h>
#include <string.h>

#include "farm_common.h"

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-sigstop");
  fct_proc_t *coord = farm_start_coordinator (&h, fct_h_free_port (), NULL);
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

  long long stored_before = fct_hc_counter (&hc, "results");
  /* The client link must not count the coordinator's freeze as a failure:
   * it is closed now and opened again afterwards. */
  fct_hc_close (&hc);
  fct_h_signal (coord, SIGSTOP);
  fct_h_signal (w1, SIGCONT);
  /* worker-1: 0.3 s of job left, then 600 ms of silence before it gives the
   * coordinator up, 1 s of back-off, a new connection whose READY waits. */
  until = fct_h_now_ms () + 10000;
  while (fct_h_log_count (w1, "coordinator lost") == 0 && fct_h_now_ms () < until)
    fct_h_sleep_ms (50);
  if (fct_h_log_count (w1, "coordinator lost") == 0)
    fct_h_fail (&h, "worker-1 did not notice the frozen coordinator");
  /* By now the job's last 0.3 s are long over (its RESULT went to the
   * frozen socket), and the worker is in its back-off or reconnecting. */
  fct_h_sleep_ms (1000);
  fct_h_signal (coord, SIGCONT);
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "the coordinator did not answer after SIGCONT");
  until = fct_h_now_ms () + 15000;
  size_t late = 0, dropped = 0;
  while (late == 0 && fct_h_now_ms () < until)
    {
      fct_h_sleep_ms (100);
      late = fct_h_log_count (w1, "outcome=stale") + fct_h_log_count (w1, "outcome=duplicate");
      dropped = fct_h_log_count (w1, "outcome dropped (aborted)");
    }
  if (late == 0)
    fct_h_fail (&h, "worker-1's late RESULT was not answered stale/duplicate (outcome %s)",
                dropped ? "dropped by the worker after an ABORT" : "never sent");
  fct_hc_job_string (&hc, jobs[0], "result_worker", who, sizeof who);
  if (strcmp (who, "worker-2") != 0)
    fct_h_fail (&h, "the late result replaced the stored one (now '%s')", who);
  long long stale = fct_hc_counter (&hc, "stale_results"),
            dup = fct_hc_counter (&hc, "duplicate_results"),
            stored = fct_hc_counter (&hc, "results");
  fprintf (stderr,
           "late RESULT of attempt 1 answered stale/duplicate; stale_results %lld, "
           "duplicate_results %lld, results stored %lld (before the late one: %lld)\n",
           stale, dup, stored, stored_before);
  if (stale + dup < 1)
    fct_h_fail (&h, "the coordinator did not count the late result");
  if (stored != 1 || stored_before != 1)
    fct_h_fail (&h, "results stored: %lld (%lld before the late one); expected 1", stored,
                stored_before);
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
