/* farm.model_param: a tile job that lists the flat-field model says so in
 * its params, so that no worker fits it without flat-field correction.
 * 1. `facture-capture import` of a 1x1 capture lists flat-model.bin in
 *    place of the flats and submits params {"flat_model": true, ...} (read
 *    from the coordinator's journal, real SQLite), keeping the user's own
 *    members; a worker fits it with the model (its log says
 *    "flat-fielded").  A worker older than the model refuses the member
 *    as unknown (fit_options refuses every unknown member) instead of
 *    fitting without the flats: that is the point of the flag.
 * 2. A job whose params say "flat_model": true but list the flats and no
 *    model (imported with --no-flat-model) fails on every attempt with a
 *    message naming flat-model.bin and is held; nothing is stored.
 * Bounded: 90 s. */
#include <sqlite3.h>
#include <stdio.h>
#include <string.h>

#include "farm_common.h"

static void
import (fct_h_t *h, const char *name, const char *cap, const char *params, bool no_model)
{
  char *argv[] = { (char *)fct_h_binpath (h, "facture-capture"),
                   "import",
                   (char *)cap,
                   "--coordinator",
                   farm_endpoint,
                   "--state",
                   (char *)fct_h_path (h, name),
                   "--params",
                   (char *)params,
                   no_model ? "--no-flat-model" : NULL,
                   NULL };
  if (fct_h_run (h, name, argv, 60000) != 0)
    fct_h_fail (h, "%s: facture-capture import failed", name);
}

/* The params of the only job of painting `painting`, from the journal. */
static void
job_params (fct_h_t *h, const char *painting, char *out, size_t cap)
{
  sqlite3 *db = NULL;
  sqlite3_stmt *s = NULL;
  out[0] = 0;
  if (sqlite3_open_v2 (fct_h_path (h, "coord/journal.db"), &db, SQLITE_OPEN_READONLY, NULL)
          != SQLITE_OK
      || sqlite3_prepare_v2 (db, "SELECT params FROM jobs WHERE painting = ?1", -1, &s, NULL)
             != SQLITE_OK)
    fct_h_fail (h, "journal: %s", db ? sqlite3_errmsg (db) : "cannot open");
  sqlite3_bind_text (s, 1, painting, -1, SQLITE_TRANSIENT);
  if (sqlite3_step (s) == SQLITE_ROW)
    snprintf (out, cap, "%s", (const char *)sqlite3_column_text (s, 0));
  sqlite3_finalize (s);
  sqlite3_close (db);
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-model-param");
  farm_start_coordinator (&h, fct_h_free_port (), NULL);
  fct_proc_t *w = farm_start_worker (&h, "worker-1", "1", "1");
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "no coordinator");

  /* --- 1 --- */
  static char cap[1024], cap2[1024], params[4096];
  snprintf (cap, sizeof cap, "%s", fct_h_path (&h, "model"));
  farm_synth (&h, cap, "1x1", "3");
  import (&h, "agent-1", cap, "{ \"flatten\": 20 }", false);
  const char *painting = "synth-3"; /* painting.json's id, from the seed */
  job_params (&h, painting, params, sizeof params);
  fprintf (stderr, "params of the imported tile: %s\n", params);
  if (!strstr (params, "\"flat_model\": true") || !strstr (params, "\"flatten\": 20"))
    fct_h_fail (&h, "the tile's params do not say flat_model, or lost the user's members");
  const char *job = "synth-3.r00_c00";
  const char *jobs[1] = { job };
  farm_wait_t wt = { &hc, jobs, 1, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 30000, 100))
    fct_h_fail (&h, "the tile did not finish");
  char state[32], reason[512];
  fct_hc_job_state (&hc, job, state, sizeof state, reason, sizeof reason, NULL);
  if (strcmp (state, "done") != 0)
    fct_h_fail (&h, "the tile is %s (%s), not done", state, reason);
  if (fct_h_log_count (w, "flat-fielded") < 1)
    fct_h_fail (&h, "the worker did not fit the tile with the flat-field model");

  /* --- 2 --- */
  snprintf (cap2, sizeof cap2, "%s", fct_h_path (&h, "flats"));
  farm_synth (&h, cap2, "1x1", "4");
  import (&h, "agent-2", cap2, "{\"flat_model\": true}", true);
  const char *job2 = "synth-4.r00_c00";
  const char *jobs2[1] = { job2 };
  farm_wait_t wt2 = { &hc, jobs2, 1, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt2, 30000, 100))
    fct_h_fail (&h, "the job without its model did not end");
  fct_hc_job_state (&hc, job2, state, sizeof state, reason, sizeof reason, NULL);
  fprintf (stderr, "a job saying flat_model without the model: %s: %s\n", state, reason);
  if (strcmp (state, "held") != 0 || !strstr (reason, "flat_model")
      || !strstr (reason, "flat-model.bin"))
    fct_h_fail (&h, "expected it held with a reason naming flat_model and flat-model.bin");
  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
