/* farm.corrupt (fault): a corrupt photograph in one tile.
 *
 * In a 2x2 virtual painting, tiles/r00_c01/img_007.jpg is truncated to a
 * third of its bytes (a copy interrupted at the dome).  The farm must hold
 * that tile's job after max_attempts (3) failed attempts, with the
 * decoder's message naming the file (relative to the capture, as `facture
 * fit` would name it) as its reason, and complete the three other tiles.
 * Bounded: 120 s. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "farm_common.h"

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
  FILE *f = fopen (victim, "rb");
  if (!f)
    fct_h_fail (&h, "%s missing (synth naming changed?)", victim);
  fseek (f, 0, SEEK_END);
  long size = ftell (f);
  fclose (f);
  if (size < 100 || truncate (victim, size / 3) != 0)
    fct_h_fail (&h, "cannot truncate %s", victim);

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
  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
