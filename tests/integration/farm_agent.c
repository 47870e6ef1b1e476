/* farm.agent (fault): the capture agent killed mid-import, then run again;
 * and the hot folder.
 *
 * 1. `facture-capture import` is killed -9 a moment after it starts
 *    (during hashing/upload/submission); a second run must finish the job:
 *    every tile stored once, done, nothing lost (the checker reads both
 *    runs' SUBMIT lines and the worker's RESULT lines).
 * 2. `facture-capture watch HOT` on a folder filled file by file, as a
 *    dome would: each tile must be submitted exactly once (201), never
 *    while incomplete, and all of them done.  Bounded: 150 s. */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"
#include "farm_common.h"

static const char *TILES[4] = { "r00_c00", "r00_c01", "r01_c00", "r01_c01" };

static void
copy (fct_h_t *h, const char *from, const char *to)
{
  char *d = NULL;
  size_t n = 0;
  fct_err_t err;
  fct_err_clear (&err);
  char parent[2048];
  if (fct_read_file (from, 1 << 26, &d, &n, &err)
      || fct_path_dirname (parent, sizeof parent, to, &err) || fct_mkdir_p (parent, &err)
      || fct_write_file (to, d, n, &err))
    fct_h_fail (h, "copy %s: %s", from, err.msg);
  free (d);
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-agent");
  if (!fct_h_have_bin (&h, "facture-capture"))
    SKIP ("facture-capture not built");
  static char cap[1024], cap2[1024], hot[1024];
  snprintf (cap, sizeof cap, "%s", fct_h_path (&h, "capture"));
  snprintf (cap2, sizeof cap2, "%s", fct_h_path (&h, "capture2"));
  snprintf (hot, sizeof hot, "%s", fct_h_path (&h, "hot"));
  farm_synth (&h, cap, "2x2", "6");
  farm_synth (&h, cap2, "2x2", "7");
  farm_start_coordinator (&h, fct_h_free_port (), NULL);
  farm_start_worker (&h, "worker-1", "1", "2");
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "client");

  /* 1. kill -9 mid-import, then again. */
  char *aargv[] = { (char *)fct_h_binpath (&h, "facture-capture"),
                    "import",
                    cap,
                    "--coordinator",
                    farm_endpoint,
                    NULL };
  fct_proc_t *agent = fct_h_spawn (&h, "agent", aargv);
  int64_t until = fct_h_now_ms () + 20000;
  while (fct_h_log_count (agent, "SUBMIT job=") == 0 && fct_h_alive (agent)
         && fct_h_now_ms () < until)
    fct_h_sleep_ms (5);
  fct_h_kill9 (agent);
  size_t before = fct_h_log_count (agent, "SUBMIT job=");
  fprintf (stderr, "agent killed after %zu SUBMIT(s)\n", before);
  if (fct_h_run (&h, "agent", aargv, 60000) != 0)
    fct_h_fail (&h, "the second import failed");
  const char *jobs[8];
  static char jn[8][64];
  for (int i = 0; i < 4; i++)
    {
      snprintf (jn[i], sizeof jn[i], "synth-6.%s", TILES[i]);
      snprintf (jn[4 + i], sizeof jn[4 + i], "synth-7.%s", TILES[i]);
      jobs[i] = jn[i];
      jobs[4 + i] = jn[4 + i];
    }
  farm_wait_t wt = { &hc, jobs, 4, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 60000, 200))
    fct_h_fail (&h, "only %zu of 4 tiles finished after the resumed import", wt.finished);

  /* 2. The hot folder. */
  fct_mkdir_p (hot, NULL);
  char *wargv[] = { (char *)fct_h_binpath (&h, "facture-capture"),
                    "watch",
                    hot,
                    "--coordinator",
                    farm_endpoint,
                    "--stable-ms",
                    "400",
                    "--poll-ms",
                    "100",
                    "--idle-exit-ms",
                    "3000",
                    NULL };
  fct_proc_t *watch = fct_h_spawn (&h, "agent-watch", wargv);
  const char *shared[] = { "dome.lp", "dome.json", "truth/synth.json", "painting.json" };
  char a[2048], b[2048];
  for (int i = 0; i < 4; i++)
    {
      snprintf (a, sizeof a, "%s/%s", cap2, shared[i]);
      snprintf (b, sizeof b, "%s/%s", hot, shared[i]);
      if (fct_is_file (a))
        copy (&h, a, b);
    }
  char **flats = NULL;
  size_t nf = 0;
  snprintf (a, sizeof a, "%s/flat", cap2);
  fct_list_files (a, NULL, &flats, &nf, NULL);
  for (size_t k = 0; k < nf; k++)
    {
      snprintf (a, sizeof a, "%s/flat/%s", cap2, flats[k]);
      snprintf (b, sizeof b, "%s/flat/%s", hot, flats[k]);
      copy (&h, a, b);
    }
  fct_strv_free (&flats, nf);
  for (int t = 0; t < 4; t++)
    {
      char **imgs = NULL;
      size_t ni = 0;
      snprintf (a, sizeof a, "%s/tiles/%s", cap2, TILES[t]);
      fct_list_files (a, NULL, &imgs, &ni, NULL);
      for (size_t k = 0; k < ni; k++)
        {
          snprintf (a, sizeof a, "%s/tiles/%s/%s", cap2, TILES[t], imgs[k]);
          snprintf (b, sizeof b, "%s/tiles/%s/%s", hot, TILES[t], imgs[k]);
          copy (&h, a, b);
          fct_h_sleep_ms (20); /* photographs arrive one by one */
          /* Not submitted before its last photograph is in. */
          char needle[128];
          snprintf (needle, sizeof needle, "SUBMIT job=synth-7.%s", TILES[t]);
          if (k + 1 < ni && fct_h_log_count (watch, needle) != 0)
            fct_h_fail (&h, "tile %s was submitted with %zu of %zu photographs", TILES[t], k + 1,
                        ni);
        }
      fct_strv_free (&imgs, ni);
    }
  int rc = fct_h_wait (watch, 30000);
  if (rc != 0)
    fct_h_fail (&h, "watch did not exit cleanly after idling (status %d)", rc);
  for (int t = 0; t < 4; t++)
    {
      char needle[128];
      snprintf (needle, sizeof needle, "SUBMIT job=synth-7.%s status=201", TILES[t]);
      if (fct_h_log_count (watch, needle) != 1)
        fct_h_fail (&h, "watch did not submit %s exactly once", TILES[t]);
    }
  farm_wait_t wt2 = { &hc, jobs, 8, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt2, 60000, 200))
    fct_h_fail (&h, "only %zu of 8 tiles finished", wt2.finished);
  static fct_checker_t ck;
  fct_ck_init (&ck);
  farm_collect (&h, &hc, &ck, jobs, 8);
  fct_ck_report_t r;
  fct_ck_check (&ck, &r);
  if (!fct_ck_ok (&r) || r.done != 8)
    fct_h_fail (&h, "checker: %zu of 8 done", r.done);
  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
