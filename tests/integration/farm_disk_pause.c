/* farm.disk_pause: no job is leased while the coordinator's disk has less
 * free space than dispatch_reserve_mb (docs/coordinator.md), and leasing
 * resumes by itself once space is freed.
 *
 * Where a small tmpfs can be mounted (root, and mounting allowed), the
 * coordinator's state directory is a 24 MiB tmpfs; a filler file leaves
 * under 8 MB free with dispatch_reserve_mb = 8.  Three noop jobs and a
 * worker: for 2 s every job stays queued, farm STATUS says "paused" and
 * `facture status` prints it; the filler is deleted and every job is done
 * within 15 s, the log saying leasing resumed.  Elsewhere (no mount: it
 * says so) the same check runs with dispatch_reserve_mb larger than any
 * disk, and the resume is a restart with the default.  Bounded: 60 s. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mount.h>
#include <sys/stat.h>
#include <unistd.h>

#include "facture/fs.h"
#include "farm_common.h"

static char mnt[1024];
static bool mounted;

static void
unmount_at_exit (void)
{
  if (mounted)
    umount2 (mnt, MNT_DETACH);
  mounted = false;
}

static void
fill (fct_h_t *h, const char *path, size_t mb)
{
  FILE *f = fopen (path, "wb");
  static char block[1 << 20];
  memset (block, 0x5a, sizeof block);
  for (size_t i = 0; f && i < mb; i++)
    if (fwrite (block, 1, sizeof block, f) != sizeof block)
      break;
  if (!f || fclose (f) != 0)
    fct_h_fail (h, "cannot write the filler %s", path);
}

static bool
all_queued (fct_hc_t *hc, const char *const *jobs, size_t n)
{
  for (size_t i = 0; i < n; i++)
    {
      char state[32], reason[256];
      int attempt;
      if (fct_hc_job_state (hc, jobs[i], state, sizeof state, reason, sizeof reason, &attempt)
              != 200
          || strcmp (state, "queued") != 0 || attempt != 0)
        return false;
    }
  return true;
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-disk-pause");
  snprintf (mnt, sizeof mnt, "%s", fct_h_path (&h, "coord"));
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_mkdir_p (mnt, &err))
    fct_h_fail (&h, "%s", err.msg);
  atexit (unmount_at_exit); /* before the harness removes the folder */
  mounted = mount ("tmpfs", mnt, "tmpfs", 0, "size=24m") == 0;
  if (!mounted)
    fprintf (stderr,
             "SKIP part: cannot mount a small tmpfs here (%s); the pause is checked with a "
             "reserve larger than any disk and the resume by a restart\n",
             strerror (errno));
  char filler[1200];
  snprintf (filler, sizeof filler, "%s/filler", mnt);
  if (mounted)
    fill (&h, filler, 17); /* 24 MiB - 17 MiB - the journal: under 8 MB free */
  int port = fct_h_free_port ();
  fct_proc_t *coord = farm_start_coordinator (
      &h, port, mounted ? "dispatch_reserve_mb=8" : "dispatch_reserve_mb=1073741824");
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "client");
  const char *jobs[] = { "pause.a", "pause.b", "pause.c" };
  for (size_t i = 0; i < 3; i++)
    if (fct_hc_submit_noop (&hc, jobs[i], "pause", "{}") != 201)
      fct_h_fail (&h, "SUBMIT %s was not accepted", jobs[i]);
  farm_start_worker (&h, "worker-1", "2", "1");

  fct_h_sleep_ms (2000);
  if (!all_queued (&hc, jobs, 3))
    fct_h_fail (&h, "a job was leased while the coordinator's disk was under "
                    "dispatch_reserve_mb");
  fct_json_t *farm = fct_hc_farm_status (&hc);
  const char *paused = fct_json_string (fct_json_get (farm, "paused"), "");
  bool says = strstr (paused, "dispatch_reserve_mb") != NULL;
  fprintf (stderr, "farm STATUS paused: \"%s\"\n", paused);
  bool has_free = fct_json_get (farm, "store_free_mb") != NULL;
  fct_json_free (&farm);
  if (!has_free)
    fct_h_fail (&h, "farm STATUS has no store_free_mb");
  if (!says)
    fct_h_fail (&h, "farm STATUS does not say that leasing is paused");
  char *sargv[]
      = { (char *)fct_h_binpath (&h, "facture"), "status", "--coordinator", farm_endpoint, NULL };
  fct_proc_t *st = fct_h_spawn (&h, "status-cli", sargv);
  if (fct_h_wait (st, 20000) != 0 || fct_h_log_count (st, "PAUSED: no new leases") != 1
      || fct_h_log_count (st, "blob store: ") != 1)
    fct_h_fail (&h, "facture status does not print the pause and the free space");
  if (fct_h_log_count (coord, "no new leases") < 1)
    fct_h_fail (&h, "the coordinator did not log the pause");

  if (mounted)
    {
      if (unlink (filler) != 0)
        fct_h_fail (&h, "cannot delete the filler");
    }
  else
    {
      fct_hc_close (&hc);
      fct_h_kill9 (coord);
      coord = farm_start_coordinator (&h, port, "dispatch_reserve_mb=0");
      if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
        fct_h_fail (&h, "client after the restart");
    }
  farm_wait_t w = { &hc, jobs, 3, 0 };
  if (!fct_h_wait_until (farm_all_finished, &w, 15000, 100))
    fct_h_fail (&h, "only %zu of 3 jobs finished within 15 s of the space coming back", w.finished);
  for (size_t i = 0; i < 3; i++)
    {
      char state[32], reason[256];
      int attempt;
      fct_hc_job_state (&hc, jobs[i], state, sizeof state, reason, sizeof reason, &attempt);
      if (strcmp (state, "done") != 0 || attempt != 1)
        fct_h_fail (&h, "%s: %s after attempt %d; expected done at the first", jobs[i], state,
                    attempt);
    }
  if (mounted && fct_h_log_count (coord, "leasing resumed") != 1)
    fct_h_fail (&h, "the coordinator did not log that leasing resumed");
  fct_hc_close (&hc);
  fct_h_kill9 (coord);
  unmount_at_exit ();
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
