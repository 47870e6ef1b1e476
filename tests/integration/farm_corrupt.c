/* farm.corrupt (fault): a corrupt photograph in one tile.
 *
 * In a 2x2 virtual painting, tiles/r00_c01/img_007.jpg is truncated to a
 * third of its bytes (a copy interrupted at the dome).  The farm must hold
 * that tile's job after max_attempts (3) failed attempts, with the
 * decoder's message naming the file (relative to the capture, as `facture
 * fit` would name it) as its reason, and complete the three other tiles.
 *
 * Then a second painting whose flat/img_005.jpg is truncated: the capture
 * agent cannot build the flat-field model, says so naming the flat, and
 * lists the flats instead (facture/agent.h), so every tile's job is held
 * with the decoder's message naming flat/img_005.jpg — nothing is fitted
 * without its flat-field correction.  Bounded: 150 s. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "farm_common.h"

/* Cuts a file to a third of its bytes (a copy interrupted at the dome). */
static void
truncate_third (fct_h_t *h, const char *path)
{
  FILE *f = fopen (path, "rb");
  if (!f)
    fct_h_fail (h, "%s missing (synth naming changed?)", path);
  fseek (f, 0, SEEK_END);
  long size = ftell (f);
  fclose (f);
  if (size < 100 || truncate (path, size / 3) != 0)
    fct_h_fail (h, "cannot truncate %s", path);
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-corrupt");
  if (!fct_h_have_bin (&h, "facture-capture"))
    SKIP ("facture-capture not built");
  static char cap[1024], victim[1200];
  snprintf (cap, sizeof cap, "%s", fct_h_path (&h, "capture"));
  char *sargv[] = { (char *)fct_h_binpath (&h, "facture"),
                    "synth",
                    cap,
                    "--tiles",
                    "2x2",
                    "--tile-size",
                    "160x120",
                    "--lights",
                    "24",
                    "--seed",
                    "4",
                    "--quiet",
                    "--no-painting-truth",
                    "--no-ir",
                    "--threads",
                    "2",
                    NULL };
  if (fct_h_run (&h, "synth", sargv, 60000) != 0)
    fct_h_fail (&h, "facture synth failed");
  snprintf (victim, sizeof victim, "%s/tiles/r00_c01/img_007.jpg", cap);
  truncate_third (&h, victim);

  farm_start_coordinator (&h, fct_h_free_port (), NULL);
  farm_start_worker (&h, "worker-1", "1", "1");
  farm_start_worker (&h, "worker-2", "1", "1");
  char *aargv[] = { (char *)fct_h_binpath (&h, "facture-capture"),
                    "import",
                    cap,
                    "--coordinator",
                    farm_endpoint,
                    NULL };
  if (fct_h_run (&h, "agent", aargv, 60000) != 0)
    fct_h_fail (&h, "facture-capture import failed");
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "client");
  const char *jobs[4]
      = { "synth-4.r00_c00", "synth-4.r00_c01", "synth-4.r01_c00", "synth-4.r01_c01" };
  farm_wait_t wt = { &hc, jobs, 4, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 90000, 200))
    fct_h_fail (&h, "only %zu of 4 tiles finished", wt.finished);
  for (int i = 0; i < 4; i++)
    {
      char state[32], reason[1024];
      int attempt = 0;
      fct_hc_job_state (&hc, jobs[i], state, sizeof state, reason, sizeof reason, &attempt);
      fprintf (stderr, "%s: %s (attempt %d)%s%s\n", jobs[i], state, attempt, reason[0] ? ": " : "",
               reason);
      if (i == 1)
        {
          if (strcmp (state, "held") || attempt != 3)
            fct_h_fail (&h, "the corrupt tile is %s at attempt %d, expected held at 3", state,
                        attempt);
          if (!strstr (reason, "tiles/r00_c01/img_007.jpg") || strstr (reason, "/scratch/"))
            fct_h_fail (&h, "the reason does not name the file relative to the capture: %s",
                        reason);
        }
      else if (strcmp (state, "done") != 0)
        fct_h_fail (&h, "%s is %s, expected done", jobs[i], state);
    }
  static fct_checker_t ck;
  fct_ck_init (&ck);
  farm_collect (&h, &hc, &ck, jobs, 4);
  fct_ck_report_t r;
  fct_ck_check (&ck, &r);
  if (!fct_ck_ok (&r) || r.done != 3 || r.held != 1)
    fct_h_fail (&h, "checker");

  /* A damaged flat. */
  static char cap2[1024], flat[1200];
  snprintf (cap2, sizeof cap2, "%s", fct_h_path (&h, "capture2"));
  sargv[2] = cap2;
  sargv[10] = "9";
  if (fct_h_run (&h, "synth", sargv, 60000) != 0)
    fct_h_fail (&h, "facture synth failed");
  snprintf (flat, sizeof flat, "%s/flat/img_005.jpg", cap2);
  truncate_third (&h, flat);
  aargv[2] = cap2;
  fct_proc_t *agent2 = fct_h_spawn (&h, "agent2", aargv);
  if (fct_h_wait (agent2, 60000) != 0)
    fct_h_fail (&h, "facture-capture import of the second painting failed");
  if (fct_h_log_count (agent2, "flat-field model not made") != 1
      || fct_h_log_count (agent2, "flat/img_005.jpg") < 1
      || fct_h_log_count (agent2, "files=52") != 4) /* 4 shared + 24 flats + 24 photographs */
    fct_h_fail (&h, "the agent did not report the model it could not make and list the flats");
  const char *jobs2[4]
      = { "synth-9.r00_c00", "synth-9.r00_c01", "synth-9.r01_c00", "synth-9.r01_c01" };
  farm_wait_t wt2 = { &hc, jobs2, 4, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt2, 90000, 200))
    fct_h_fail (&h, "only %zu of 4 tiles of the second painting finished", wt2.finished);
  for (int i = 0; i < 4; i++)
    {
      char state[32], reason[1024];
      int attempt = 0;
      fct_hc_job_state (&hc, jobs2[i], state, sizeof state, reason, sizeof reason, &attempt);
      fprintf (stderr, "%s: %s (attempt %d)%s%s\n", jobs2[i], state, attempt,
               reason[0] ? ": " : "", reason);
      if (strcmp (state, "held") || attempt != 3 || !strstr (reason, "flat/img_005.jpg")
          || strstr (reason, "/scratch/"))
        fct_h_fail (&h, "%s is %s at attempt %d (%s), expected held at 3 naming the flat",
                    jobs2[i], state, attempt, reason);
    }
  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
