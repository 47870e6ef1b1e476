/* farm.coord_restart (fault): kill -9 of the coordinator mid-run, then a
 * restart on the same port and state folder.
 *
 * Two workers (2 slots each) work through 24 noop jobs of 300 ms.  Once
 * both are in session and at least 4 jobs are stored, the coordinator is
 * killed; while it is down the test's
 * client submits 8 more jobs (its SUBMITs wait and are resent: Lazy
 * Pirate); after 1.5 s the coordinator is restarted.  Then every
 * acknowledged job must be done (nothing acknowledged lost), no job stored
 * twice (the workers' JOB_ACK "stored" lines, and the journal's first
 * result wins), and both workers must have reconnected by themselves
 * (a second WELCOME in each log).  The checker does the accounting.
 * While the coordinator is down a worker must wait, not spin: each uses
 * under 80 ms of CPU in the 1.5 s outage (a worker whose loop polled
 * with a zero timeout used 170 ms on a loaded machine, a waiting one
 * 10 ms: the bound sits between them).
 * Bounded: 60 s. */
#include <pthread.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>

#include "farm_common.h"

#define N1 24
#define N2 8

static fct_h_t h;
static fct_checker_t ck;
static char names[N1 + N2][64];
static const char *jobs[N1 + N2];

/* CPU seconds (user + system) of a running process, from /proc; -1 if unknown. */
static double
cpu_s (const fct_proc_t *p)
{
  char path[64];
  snprintf (path, sizeof path, "/proc/%d/stat", (int)p->pid);
  fct_h_stat_t st;
  return fct_h_read_stat (path, &st) == 0 ? st.cpu_s : -1;
}

/* Submits the second batch from a thread while the coordinator is down. */
static void *
late_submitter (void *arg)
{
  fct_hc_t hc2;
  /* 12 tries of up to 3 s (back-off 0.25 s doubling to 4 s): rides over
   * the 1.5 s outage. */
  if (fct_hc_open (&hc2, farm_endpoint, 12) != 0)
    return NULL;
  farm_submit_noops (&h, &hc2, &ck, names, jobs, N1, N2, "cr", "{\"sleep_ms\": 300}");
  fct_hc_close (&hc2);
  return arg;
}

int
main (void)
{
  fct_h_init (&h, "farm-crestart");
  int port = fct_h_free_port ();
  fct_proc_t *coord = farm_start_coordinator (&h, port, NULL);
  fct_proc_t *w1 = farm_start_worker (&h, "worker-1", "2", "1");
  fct_proc_t *w2 = farm_start_worker (&h, "worker-2", "2", "1");
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 12) != 0 || fct_hc_declare (&hc, "cr", 0) / 100 != 2)
    fct_h_fail (&h, "DECLARE");
  fct_ck_init (&ck);
  farm_submit_noops (&h, &hc, &ck, names, jobs, 0, N1, "cr", "{\"sleep_ms\": 300}");
  /* Mid-run: both workers in session and a few jobs stored, not all. */
  int64_t until = fct_h_now_ms () + 30000;
  while (
      fct_h_now_ms () < until
      && (fct_h_log_count (w1, "WELCOME") == 0 || fct_h_log_count (w2, "WELCOME") == 0
          || fct_h_log_count (w1, "outcome=stored") + fct_h_log_count (w2, "outcome=stored") < 4))
    fct_h_sleep_ms (20);
  size_t stored_before
      = fct_h_log_count (w1, "outcome=stored") + fct_h_log_count (w2, "outcome=stored");
  if (stored_before < 4 || stored_before >= N1)
    fct_h_fail (&h, "could not catch the farm mid-run (%zu of %d stored)", stored_before, N1);
  fct_h_kill9 (coord);
  fprintf (stderr, "coordinator killed with %zu of %d jobs stored\n", stored_before, N1);
  double cpu0[2] = { cpu_s (w1), cpu_s (w2) };
  pthread_t t;
  pthread_create (&t, NULL, late_submitter, NULL);
  fct_h_sleep_ms (1500);
  double cpu1[2] = { cpu_s (w1), cpu_s (w2) };
  for (int i = 0; i < 2; i++)
    {
      fprintf (stderr, "worker-%d: %.3f s of CPU while the coordinator was down\n", i + 1,
               cpu1[i] - cpu0[i]);
      if (cpu0[i] < 0 || cpu1[i] < 0)
        fct_h_fail (&h, "cannot read worker-%d's CPU time from /proc", i + 1);
      if (cpu1[i] - cpu0[i] > 0.080)
        fct_h_fail (&h, "worker-%d used %.3f s of CPU in a 1.5 s outage: it spins", i + 1,
                    cpu1[i] - cpu0[i]);
    }
  coord = farm_start_coordinator (&h, port, NULL);
  fprintf (stderr, "coordinator restarted\n");
  void *ok = NULL;
  pthread_join (t, &ok);
  (void)ok;
  for (int i = N1; i < N1 + N2; i++)
    if (!jobs[i])
      fct_h_fail (&h, "the late submissions did not all go through");

  farm_wait_t wt = { &hc, jobs, N1 + N2, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 40000, 200))
    fct_h_fail (&h, "only %zu of %d jobs finished after the restart", wt.finished, N1 + N2);
  farm_collect (&h, &hc, &ck, jobs, N1 + N2);
  fct_ck_report_t r;
  fct_ck_check (&ck, &r);
  if (!fct_ck_ok (&r) || r.done != N1 + N2)
    fct_h_fail (&h, "checker: %zu of %d done", r.done, N1 + N2);
  size_t wel1 = fct_h_log_count (w1, "WELCOME"), wel2 = fct_h_log_count (w2, "WELCOME");
  fprintf (stderr, "WELCOMEs: worker-1 %zu, worker-2 %zu\n", wel1, wel2);
  if (wel1 < 2 || wel2 < 2)
    fct_h_fail (&h, "a worker did not reconnect to the restarted coordinator");
  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
