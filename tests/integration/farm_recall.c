/* farm.recall: a job taken ahead (--prefetch) goes to an idle worker.
 * Part 1: worker-1 (one slot, --prefetch 1) holds both jobs of a painting,
 * one computing (a 3 s noop) and one waiting for the slot, when worker-2
 * joins with nothing to do.  The coordinator must RECALL the waiting job,
 * worker-1 hand it back (RELEASE, not a failure), and worker-2 run it, so
 * the painting takes one job's time, not two; the computing job stays.
 * Part 2: worker-3 with two slots computes both jobs of another painting
 * when worker-4 joins: the recall of a computing job is refused and both
 * stay on worker-3.
 * Part 3: worker-5 (one slot, --prefetch 4) takes five jobs at once; the
 * four that wait for its slot compute in the order they were leased, as
 * the coordinator ordered them (priority, then submission), not in the
 * order their threads happen to ask for it.  The checker: every job stored once.  Bounded: 60 s. */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "facture/fs.h"
#include "farm_common.h"

static size_t
jobs_on (fct_hc_t *hc, const char **jobs, size_t n, const char *worker)
{
  size_t k = 0;
  for (size_t i = 0; i < n; i++)
    if (farm_job_on (hc, &jobs[i], 1, worker))
      k++;
  return k;
}

/* Waits until `worker` holds `want` of the jobs (15 s). */
static void
wait_held (fct_h_t *h, fct_hc_t *hc, const char **jobs, size_t n, const char *worker, size_t want)
{
  int64_t until = fct_h_now_ms () + 15000;
  while (jobs_on (hc, jobs, n, worker) != want)
    {
      if (fct_h_now_ms () > until)
        fct_h_fail (h, "%s never held %zu of the jobs", worker, want);
      fct_h_sleep_ms (20);
    }
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-recall");
  farm_start_coordinator (&h, fct_h_free_port (), NULL);
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0 || fct_hc_declare (&hc, "rc", 0) / 100 != 2
      || fct_hc_declare (&hc, "rd", 0) / 100 != 2)
    fct_h_fail (&h, "DECLARE");
  static fct_checker_t ck;
  fct_ck_init (&ck);
  static char names[9][64];
  const char *jobs[9];

  /* --- part 1 --- */
  farm_worker_prefetch = "1";
  fct_proc_t *w1 = farm_start_worker (&h, "worker-1", "1", "1");
  farm_worker_prefetch = NULL;
  farm_submit_noops (&h, &hc, &ck, names, jobs, 0, 2, "rc", "{\"sleep_ms\": 3000}");
  wait_held (&h, &hc, jobs, 2, "worker-1", 2);
  int64_t t0 = fct_h_now_ms ();
  fct_proc_t *w2 = farm_start_worker (&h, "worker-2", "1", "1");
  farm_wait_t wt = { &hc, jobs, 2, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 20000, 50))
    fct_h_fail (&h, "painting rc did not finish");
  int64_t took = fct_h_now_ms () - t0;
  long long recalls = fct_hc_counter (&hc, "recalls"), releases = fct_hc_counter (&hc, "releases"),
            failures = fct_hc_counter (&hc, "failures"),
            expiries = fct_hc_counter (&hc, "lease_expiries");
  fprintf (stderr,
           "part 1: done %lld ms after worker-2 started; recalls %lld, releases %lld, "
           "failures %lld, lease expiries %lld\n",
           (long long)took, recalls, releases, failures, expiries);
  /* worker-1 hands back exactly the job it had not started (which of the
   * two took its slot first is the threads' race), worker-2 stores that
   * one, and worker-1 the one it computed. */
  size_t r0 = fct_h_log_count (w1, "RELEASE job=rc.n000"),
         r1 = fct_h_log_count (w1, "RELEASE job=rc.n001");
  if (r0 + r1 != 1)
    fct_h_fail (&h, "worker-1 handed back %zu jobs, not the one waiting for its slot", r0 + r1);
  const char *moved = r1 ? "RESULT job=rc.n001" : "RESULT job=rc.n000",
             *stayed = r1 ? "RESULT job=rc.n000" : "RESULT job=rc.n001";
  if (fct_h_log_count (w2, moved) != 1 || fct_h_log_count (w1, stayed) != 1)
    fct_h_fail (&h, "the handed-back job was not stored by worker-2, or the other by worker-1");
  if (recalls != 1 || releases != 1 || failures != 0 || expiries != 0)
    fct_h_fail (&h, "expected one recall and one release, no failure or expiry");
  /* Both jobs ran side by side: well under the 6 s of one after the
   * other (a sanity bound; sanitizer builds are slow). */
  if (took > 5500)
    fct_h_fail (&h, "painting rc took %lld ms: the recalled job did not run in parallel",
                (long long)took);
  /* Idle workers leave: part 2 needs the two it starts alone. */
  fct_h_signal (w1, SIGTERM);
  fct_h_signal (w2, SIGTERM);
  if (fct_h_wait (w1, 5000) != 0 || fct_h_wait (w2, 5000) != 0)
    fct_h_fail (&h, "worker-1 or worker-2 did not exit on SIGTERM");

  /* --- part 2 --- */
  fct_proc_t *w3 = farm_start_worker (&h, "worker-3", "2", "2");
  farm_submit_noops (&h, &hc, &ck, names, jobs, 2, 2, "rd", "{\"sleep_ms\": 3000}");
  wait_held (&h, &hc, jobs + 2, 2, "worker-3", 2);
  fct_proc_t *w4 = farm_start_worker (&h, "worker-4", "1", "1");
  farm_wait_t wt2 = { &hc, jobs + 2, 2, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt2, 20000, 50))
    fct_h_fail (&h, "painting rd did not finish");
  long long recalls2 = fct_hc_counter (&hc, "recalls"),
            releases2 = fct_hc_counter (&hc, "releases");
  fprintf (stderr, "part 2: recalls %lld, releases %lld\n", recalls2, releases2);
  if (recalls2 != 2 || releases2 != 1
      || fct_h_log_count (w3, "kept, no job of its kind is waiting") != 1
      || fct_h_log_count (w3, "RESULT job=rd.n00") != 2 || fct_h_log_count (w4, "RESULT job=") != 0)
    fct_h_fail (&h, "a computing job was recalled, or not exactly once");

  /* --- part 3 --- */
  fct_h_signal (w3, SIGTERM);
  fct_h_signal (w4, SIGTERM);
  if (fct_h_wait (w3, 5000) != 0 || fct_h_wait (w4, 5000) != 0)
    fct_h_fail (&h, "worker-3 or worker-4 did not exit on SIGTERM");
  if (fct_hc_declare (&hc, "re", 0) / 100 != 2)
    fct_h_fail (&h, "DECLARE re");
  farm_submit_noops (&h, &hc, &ck, names, jobs, 4, 5, "re", "{\"sleep_ms\": 200}");
  farm_worker_prefetch = "4";
  fct_proc_t *w5 = farm_start_worker (&h, "worker-5", "1", "1");
  farm_worker_prefetch = NULL;
  farm_wait_t wt3 = { &hc, jobs + 4, 5, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt3, 20000, 50))
    fct_h_fail (&h, "painting re did not finish");
  /* One slot, five jobs leased at once.  The first to reach the free slot
   * is whichever thread gets there first; the four that then wait for it
   * compute, hence finish, in the order they were leased (the
   * coordinator's order: submission). */
  char *log = NULL;
  size_t len = 0;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_read_file (w5->log, 1u << 24, &log, &len, &err) != 0)
    fct_h_fail (&h, "%s", err.msg);
  const char *at[9] = { NULL }, *first = NULL;
  for (int i = 4; i < 9; i++)
    {
      char needle[64];
      snprintf (needle, sizeof needle, "RESULT job=re.n%03d", i);
      if (!(at[i] = strstr (log, needle)))
        fct_h_fail (&h, "worker-5 did not store re.n%03d", i);
      if (!first || at[i] < first)
        first = at[i];
    }
  const char *prev = first;
  for (int i = 4; i < 9; i++)
    {
      if (at[i] == first)
        continue;
      if (at[i] < prev)
        fct_h_fail (&h, "worker-5 stored re.n%03d before a job leased ahead of it", i);
      prev = at[i];
    }
  free (log);
  fprintf (stderr, "part 3: the jobs that waited for the slot were computed in lease order\n");

  farm_collect (&h, &hc, &ck, jobs, 9);
  fct_ck_report_t r;
  fct_ck_check (&ck, &r);
  if (!fct_ck_ok (&r) || r.done != 9)
    fct_h_fail (&h, "checker");
  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
