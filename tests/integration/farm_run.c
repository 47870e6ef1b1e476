/* farm.run: `facture run` when things go wrong, and running it again.
 *
 * On a one-tile virtual painting (160x120, 24 lights) with one photograph
 * truncated:
 *   1. the run ends with status 3 and prints the tile as held with the
 *      decoder's message, which names the file and says to copy it again;
 *   2. run again unchanged: the held tile is queued again (said so), tried,
 *      and held again: status 3;
 *   3. the photograph mended, run again: the import's SUBMIT replaces the
 *      held job's inputs, the tile is fitted, status 0, its folder
 *      complete;
 *   4. a run whose only worker cannot start (its scratch folder is a file)
 *      ends with status 4 within seconds, naming the problem, instead of
 *      waiting for its --timeout.
 * Bounded: 90 s. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"
#include "farm_common.h"

static fct_proc_t *
run (fct_h_t *h, const char *name, const char *cap, const char *out, int *rc)
{
  char *argv[] = { (char *)fct_h_binpath (h, "facture"),
                   "run",
                   (char *)cap,
                   "--out",
                   (char *)out,
                   "--timeout",
                   "60",
                   NULL };
  fct_proc_t *p = fct_h_spawn (h, name, argv);
  *rc = fct_h_wait (p, 80000);
  return p;
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-run");
  static char cap[1024], out[1024], photo[1200];
  snprintf (cap, sizeof cap, "%s", fct_h_path (&h, "cap"));
  snprintf (out, sizeof out, "%s", fct_h_path (&h, "out"));
  farm_synth (&h, cap, "1x1", "6");
  snprintf (photo, sizeof photo, "%s/tiles/r00_c00/img_003.jpg", cap);
  char *good = NULL;
  size_t len = 0;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_read_file (photo, 1 << 24, &good, &len, &err) != 0 || len < 1000)
    fct_h_fail (&h, "%s: %s", photo, err.msg);
  if (fct_write_file (photo, good, len / 2, &err) != 0)
    fct_h_fail (&h, "%s", err.msg);

  int rc;
  fct_proc_t *p = run (&h, "run-1", cap, out, &rc);
  size_t msg = fct_h_log_count (p, "tile r00_c00 held: format: tiles/r00_c00/img_003.jpg");
  size_t advice = fct_h_log_count (p, "re-copy it");
  fprintf (stderr, "run 1: status %d, held with the decoder's message: %zu, advice: %zu\n", rc, msg,
           advice);
  if (rc != 3 || msg != 1 || advice < 1)
    fct_h_fail (&h, "run 1: a truncated photograph must hold its tile (status 3) with the "
                    "decoder's message");

  p = run (&h, "run-2", cap, out, &rc);
  size_t again = fct_h_log_count (p, "1 tile(s) an earlier run left held or canceled are queued "
                                     "again");
  fprintf (stderr, "run 2: status %d, queued again: %zu\n", rc, again);
  if (rc != 3 || again != 1 || fct_h_log_count (p, "tile r00_c00 held") != 1)
    fct_h_fail (&h, "run 2: the held tile must be tried again, and held again");

  if (fct_write_file (photo, good, len, &err) != 0)
    fct_h_fail (&h, "%s", err.msg);
  free (good);
  p = run (&h, "run-3", cap, out, &rc);
  char report[1200];
  snprintf (report, sizeof report, "%s/tiles/r00_c00/report.json", out);
  fprintf (stderr, "run 3 (photograph mended): status %d, report.json %s\n", rc,
           fct_is_file (report) ? "there" : "missing");
  if (rc != 0 || !fct_is_file (report))
    fct_h_fail (&h, "run 3: the mended tile must be fitted");

  /* A worker that cannot start: its scratch folder is a file. */
  static char out2[1024];
  snprintf (out2, sizeof out2, "%s", fct_h_path (&h, "out2"));
  char wdir[1100], scratch[1200];
  snprintf (wdir, sizeof wdir, "%s/.farm/run-w1", out2);
  snprintf (scratch, sizeof scratch, "%s/scratch", wdir);
  if (fct_mkdir_p (wdir, &err) != 0 || fct_write_file (scratch, "x", 1, &err) != 0)
    fct_h_fail (&h, "%s", err.msg);
  int64_t t0 = fct_h_now_ms ();
  p = run (&h, "run-4", cap, out2, &rc);
  double secs = (fct_h_now_ms () - t0) / 1000.0;
  size_t why = fct_h_log_count (p, "exists and is not a directory");
  fprintf (stderr, "run 4 (no worker can start): status %d after %.1f s, reason printed: %zu\n", rc,
           secs, why);
  if (rc != 4 || why < 1 || secs > 30)
    fct_h_fail (&h, "run 4: without a worker the run must stop at once with status 4 and why");

  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
