/* farm.inputs: a worker fetches a job's inputs on its transfer streams.
 * A noop job lists seven input files, three of them the same bytes under
 * three names (one of them in a subfolder), four others distinct (1-3 MB
 * each, so that the three streams overlap).  The job must be done, each
 * digest downloaded once (the coordinator's blob_bytes_out is exactly the
 * sum of the distinct blobs' sizes), and every name materialised in the
 * job's scratch folder with the right bytes (the worker's debug log lists
 * nothing; the scratch is removed, so the check is the digest the worker
 * verified and the byte count).  A second job listing the same files
 * fetches nothing (all in the cache).  Bounded: 40 s. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "farm_common.h"

static void
write_file (fct_h_t *h, const char *path, size_t n, unsigned seed)
{
  FILE *f = fopen (path, "wb");
  if (!f)
    fct_h_fail (h, "cannot write %s", path);
  uint32_t x = seed * 2654435761u + 7;
  for (size_t i = 0; i < n; i++)
    {
      x ^= x << 13, x ^= x >> 17, x ^= x << 5;
      fputc ((int)(x & 0xff), f);
    }
  fclose (f);
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-inputs");
  farm_start_coordinator (&h, fct_h_free_port (), NULL);
  fct_proc_t *w = farm_start_worker (&h, "worker-1", "1", "1");
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0 || fct_hc_declare (&hc, "in", 0) / 100 != 2)
    fct_h_fail (&h, "DECLARE");
  static char paths[5][1024];
  const size_t sizes[5] = { 1u << 20, 2u << 20, 3u << 20, 1536u << 10, 2560u << 10 };
  for (int i = 0; i < 5; i++)
    {
      char name[32];
      snprintf (name, sizeof name, "blob%d.bin", i);
      snprintf (paths[i], sizeof paths[i], "%s", fct_h_path (&h, name));
      write_file (&h, paths[i], sizes[i], (unsigned)i + 1);
    }
  /* blob0 three times: a.bin, b.bin, sub/c.bin */
  const char *names[7] = { "a.bin", "b.bin", "sub/c.bin", "d.bin", "e.bin", "f.bin", "g.bin" };
  const char *files[7] = { paths[0], paths[0], paths[0], paths[1], paths[2], paths[3], paths[4] };
  uint64_t distinct = 0;
  for (int i = 0; i < 5; i++)
    distinct += sizes[i];
  long long out0 = fct_hc_counter (&hc, "blob_bytes_out");
  if (fct_hc_submit_noop_files (&hc, "in.j1", "in", "{}", names, files, 7) != 201)
    fct_h_fail (&h, "SUBMIT in.j1");
  const char *jobs[2] = { "in.j1", "in.j2" };
  farm_wait_t wt = { &hc, jobs, 1, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 20000, 50))
    fct_h_fail (&h, "in.j1 did not finish");
  char state[32], reason[512];
  fct_hc_job_state (&hc, "in.j1", state, sizeof state, reason, sizeof reason, NULL);
  long long out1 = fct_hc_counter (&hc, "blob_bytes_out");
  fprintf (stderr, "in.j1 %s (%s); bytes served %lld, distinct inputs %llu\n", state, reason,
           out1 - out0, (unsigned long long)distinct);
  if (strcmp (state, "done") != 0)
    fct_h_fail (&h, "in.j1 is %s: %s", state, reason);
  if (out1 - out0 != (long long)distinct)
    fct_h_fail (&h, "the worker fetched %lld bytes, not each of the %llu distinct bytes once",
                out1 - out0, (unsigned long long)distinct);
  /* Every name was linked into the scratch folder: a missing one fails the
   * job ("materialize"), so done says it; and again from the cache. */
  if (fct_hc_submit_noop_files (&hc, "in.j2", "in", "{}", names, files, 7) != 201)
    fct_h_fail (&h, "SUBMIT in.j2");
  farm_wait_t wt2 = { &hc, jobs + 1, 1, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt2, 20000, 50))
    fct_h_fail (&h, "in.j2 did not finish");
  fct_hc_job_state (&hc, "in.j2", state, sizeof state, reason, sizeof reason, NULL);
  long long out2 = fct_hc_counter (&hc, "blob_bytes_out");
  fprintf (stderr, "in.j2 %s; bytes served %lld\n", state, out2 - out1);
  if (strcmp (state, "done") != 0 || out2 != out1)
    fct_h_fail (&h, "in.j2 is %s, or fetched %lld bytes from a warm cache", state, out2 - out1);
  if (fct_h_log_count (w, "outcome=stored") != 2)
    fct_h_fail (&h, "the worker did not store both jobs");
  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
