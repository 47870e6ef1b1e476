/* farm.forget: FORGET (docs/protocol.md §3) against a real coordinator and
 * worker, through `facture forget`.
 *   - Painting P1's job lists shared.bin and only1.bin, P2's shared.bin
 *     and only2.bin.  While P1's job is still queued (no worker yet),
 *     forget is refused (409, exit 9) and changes nothing.
 *   - Once both are done, `forget painting P1` deletes P1's job and
 *     record and only1.bin's object; shared.bin (P2 lists it) and
 *     only2.bin stay; STATUS of the job is then 404, and again after a
 *     kill -9 and restart of the coordinator; forgetting P1 again is 404
 *     (exit 8).
 *   - After the restart (forget_grace_s = 3600), an uploader is told
 *     shared.bin is present and uploads fresh.bin (no SUBMIT yet).
 *     `forget painting P2` deletes only2.bin, stored minutes ago for P2
 *     alone, and keeps shared.bin; `forget farm` keeps both shared.bin
 *     (answered present) and fresh.bin (stored within the grace).
 *   - 3000 blobs no job lists, two hours old, and forget_budget_ms = 1:
 *     each FORGET answers "more" and `facture forget farm` asks again
 *     until all are deleted (the sweep goes on folder by folder), but not
 *     a blob BLOB_HAVE has just answered present.
 * The store is checked on disk, by each blob's object file. */
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <zmq.h>

#include "facture/blobclient.h"
#include "facture/fs.h"
#include "facture/json.h"
#include "facture/proto.h"
#include "facture/sha256.h"
#include "farm_common.h"

static void
write_file (fct_h_t *h, const char *path, const char *text)
{
  FILE *f = fopen (path, "wb");
  if (!f || fputs (text, f) < 0 || fclose (f) != 0)
    fct_h_fail (h, "cannot write %s", path);
}

/* The object file of path's blob in the coordinator's store. */
static void
object_of (fct_h_t *h, const char *path, char *out, size_t cap, uint8_t sha[FCT_SHA_LEN])
{
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_sha256_file (path, sha, NULL, &err))
    fct_h_fail (h, "%s", err.msg);
  char hex[2 * FCT_SHA_LEN + 1];
  fct_proto_hex (sha, hex);
  snprintf (out, cap, "%s/blobs/objects/%.2s/%s", fct_h_path (h, "coord"), hex, hex);
}

static bool
exists (const char *path)
{
  struct stat st;
  return stat (path, &st) == 0;
}

/* Sets a file's times two hours back (as if uploaded then). */
static void
age (fct_h_t *h, const char *path)
{
  struct timespec t[2];
  clock_gettime (CLOCK_REALTIME, &t[0]);
  t[0].tv_sec -= 7200;
  t[1] = t[0];
  if (utimensat (AT_FDCWD, path, t, 0) != 0)
    fct_h_fail (h, "cannot set the times of %s", path);
}

static long long
file_bytes (const char *path)
{
  struct stat st;
  return stat (path, &st) == 0 ? (long long)st.st_size : -1;
}

/* The sum of a done job's output sizes, from STATUS. */
static long long
output_bytes (fct_hc_t *hc, const char *job)
{
  fct_msg_t m, r;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = FCT_SCOPE_JOB;
  snprintf (m.id, sizeof m.id, "%s", job);
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_farmlink_request (hc->link, &m, &r, &err) != 0)
    return -1;
  fct_json_t *root = NULL;
  long long sum = -1;
  if (fct_json_parse (r.json, r.json_len, NULL, "status", &root, &err) == 0)
    {
      const fct_json_t *outs = fct_json_get (fct_json_get (root, "job"), "outputs");
      sum = 0;
      for (size_t i = 0; i < fct_json_len (outs); i++)
        sum += (long long)fct_json_number (fct_json_get (fct_json_at (outs, i), "size"), 0);
    }
  fct_json_free (&root);
  fct_msg_clear (&r);
  return sum;
}

static bool
log_has (fct_h_t *h, const char *name, const char *needle)
{
  char rel[96];
  snprintf (rel, sizeof rel, "%s.log", name);
  FILE *f = fopen (fct_h_path (h, rel), "r");
  if (!f)
    return false;
  char line[4096];
  bool found = false;
  while (!found && fgets (line, sizeof line, f))
    found = strstr (line, needle) != NULL;
  fclose (f);
  return found;
}

/* `facture forget TARGET...` as a process; its exit code. */
static int
forget (fct_h_t *h, const char *name, const char *scope, const char *id)
{
  char *argv[] = { (char *)fct_h_binpath (h, "facture"),
                   "forget",
                   (char *)scope,
                   (char *)id,
                   "--coordinator",
                   farm_endpoint,
                   NULL };
  if (!id)
    argv[3] = "--coordinator", argv[4] = farm_endpoint, argv[5] = NULL;
  return fct_h_run (h, name, argv, 30000);
}

static int
job_status (fct_hc_t *hc, const char *job, char *state, size_t cap)
{
  char reason[256];
  int attempt;
  return fct_hc_job_state (hc, job, state, cap, reason, sizeof reason, &attempt);
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-forget");
  int port = fct_h_free_port ();
  fct_proc_t *coord = farm_start_coordinator (&h, port, "forget_grace_s=0");
  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "client");

  char shared[1024], only1[1024], only2[1024];
  snprintf (shared, sizeof shared, "%s", fct_h_path (&h, "shared.bin"));
  snprintf (only1, sizeof only1, "%s", fct_h_path (&h, "only1.bin"));
  snprintf (only2, sizeof only2, "%s", fct_h_path (&h, "only2.bin"));
  write_file (&h, shared, "the dome's light positions, the same for both paintings\n");
  write_file (&h, only1, "a photograph of painting 1\n");
  write_file (&h, only2, "a photograph of painting 2\n");
  char o_shared[1200], o_only1[1200], o_only2[1200];
  uint8_t sha_shared[FCT_SHA_LEN], sha[FCT_SHA_LEN];
  object_of (&h, shared, o_shared, sizeof o_shared, sha_shared);
  object_of (&h, only1, o_only1, sizeof o_only1, sha);
  object_of (&h, only2, o_only2, sizeof o_only2, sha);

  const char *names1[] = { "dome.lp", "tiles/r00_c00/1.jpg" };
  const char *paths1[] = { shared, only1 };
  const char *paths2[] = { shared, only2 };
  if (fct_hc_declare (&hc, "P1", 1) / 100 != 2 || fct_hc_declare (&hc, "P2", 1) / 100 != 2)
    fct_h_fail (&h, "DECLARE was not accepted");
  if (fct_hc_submit_noop_files (&hc, "P1.a", "P1", "{}", names1, paths1, 2) != 201
      || fct_hc_submit_noop_files (&hc, "P2.a", "P2", "{}", names1, paths2, 2) != 201)
    fct_h_fail (&h, "SUBMIT with inputs was not accepted");
  if (!exists (o_shared) || !exists (o_only1) || !exists (o_only2))
    fct_h_fail (&h, "the uploaded inputs are not in the store");

  /* Queued, no worker: refused, nothing changed. */
  int rc = forget (&h, "forget-queued", "painting", "P1");
  if (rc != 9 || !log_has (&h, "forget-queued", "queued or leased"))
    fct_h_fail (&h,
                "forget of a painting with a queued job: exit %d (expected 9, \"queued or "
                "leased\")",
                rc);
  char state[32];
  if (job_status (&hc, "P1.a", state, sizeof state) != 200 || strcmp (state, "queued") != 0)
    fct_h_fail (&h, "P1.a after the refused forget: %s", state);

  farm_start_worker (&h, "worker-1", "1", "1");
  const char *jobs[] = { "P1.a", "P2.a" };
  farm_wait_t w = { &hc, jobs, 2, 0 };
  if (!fct_h_wait_until (farm_all_finished, &w, 20000, 100))
    fct_h_fail (&h, "the two jobs did not finish within 20 s");

  /* What forgetting P1 frees at most: the distinct blobs its job lists
   * (shared.bin, only1.bin and the job's outputs), in its STATUS. */
  long long want = file_bytes (shared) + file_bytes (only1) + output_bytes (&hc, "P1.a");
  char wanttext[64];
  snprintf (wanttext, sizeof wanttext, "\"store_bytes\": %lld", want);
  char *stargv[] = { (char *)fct_h_binpath (&h, "facture"), "status", "painting", "P1", "--json",
                     "--coordinator", farm_endpoint, NULL };
  if (fct_h_run (&h, "status-p1", stargv, 20000) != 0 || !log_has (&h, "status-p1", wanttext))
    fct_h_fail (&h, "STATUS of painting P1 does not say %s", wanttext);
  stargv[4] = "--coordinator", stargv[5] = farm_endpoint, stargv[6] = NULL;
  if (fct_h_run (&h, "status-p1-text", stargv, 20000) != 0
      || !log_has (&h, "status-p1-text", "MB of blobs in the store"))
    fct_h_fail (&h, "facture status painting P1 does not print the bytes its jobs list");

  rc = forget (&h, "forget-p1", "painting", "P1");
  if (rc != 0 || !log_has (&h, "forget-p1", "1 job(s) forgotten"))
    fct_h_fail (&h, "forget painting P1: exit %d", rc);
  if (exists (o_only1))
    fct_h_fail (&h, "only1.bin (listed by P1 alone) is still in the store");
  if (!exists (o_shared) || !exists (o_only2))
    fct_h_fail (&h, "a blob that P2 lists was deleted with P1");
  if (job_status (&hc, "P1.a", state, sizeof state) != 404)
    fct_h_fail (&h, "STATUS of the forgotten P1.a did not answer 404");
  if (job_status (&hc, "P2.a", state, sizeof state) != 200 || strcmp (state, "done") != 0)
    fct_h_fail (&h, "P2.a after forgetting P1: %s", state);
  if ((rc = forget (&h, "forget-p1-again", "painting", "P1")) != 8)
    fct_h_fail (&h, "forgetting P1 again: exit %d, expected 8 (not found)", rc);

  /* Durable: kill -9, restart with a grace of an hour. */
  fct_hc_close (&hc);
  fct_h_kill9 (coord);
  coord = farm_start_coordinator (&h, port, "forget_grace_s=3600");
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "client after the restart");
  if (job_status (&hc, "P1.a", state, sizeof state) != 404)
    fct_h_fail (&h, "P1.a is back after the coordinator's restart");

  /* An uploader is told shared.bin is present (PUT_BEGIN), as an agent
   * about to SUBMIT a new painting that lists it would be.  Forgetting P2
   * then deletes only2.bin, stored minutes ago for P2 alone, and keeps
   * shared.bin for the grace. */
  void *zctx = zmq_ctx_new ();
  fct_farmlink_opts_t lo = { 0 };
  lo.zmq_ctx = zctx;
  lo.endpoint = farm_endpoint;
  fct_farmlink_t *link = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  bool was_present = false;
  char fresh[1024];
  snprintf (fresh, sizeof fresh, "%s", fct_h_path (&h, "fresh.bin"));
  write_file (&h, fresh, "an upload whose SUBMIT has not come yet\n");
  uint8_t sha_fresh[FCT_SHA_LEN];
  char o_fresh[1200];
  object_of (&h, fresh, o_fresh, sizeof o_fresh, sha_fresh);
  if (fct_farmlink_new (&lo, &link, &err)
      || fct_farmlink_put_file (link, shared, sha_shared, &was_present, &err) || !was_present
      || fct_farmlink_put_file (link, fresh, sha_fresh, &was_present, &err) || was_present)
    fct_h_fail (&h, "uploads of shared.bin (present) and fresh.bin (new): %s", err.msg);
  fct_farmlink_destroy (&link);
  zmq_ctx_term (zctx);
  rc = forget (&h, "forget-p2", "painting", "P2");
  if (rc != 0 || !log_has (&h, "forget-p2", "1 job(s) forgotten; 1 blob(s) deleted")
      || !log_has (&h, "forget-p2", "1 kept"))
    fct_h_fail (&h, "forget painting P2: exit %d; expected only2.bin deleted, shared.bin kept", rc);
  if (exists (o_only2) || !exists (o_shared))
    fct_h_fail (&h, "after forgetting P2: only2.bin %s, shared.bin %s", exists (o_only2) ? "kept" : "gone",
                exists (o_shared) ? "kept" : "gone");
  /* The sweep: fresh.bin (no job lists it, stored seconds ago) and
   * shared.bin (answered present) stay; nothing else is left to delete. */
  rc = forget (&h, "forget-farm", "farm", NULL);
  if (rc != 0 || !log_has (&h, "forget-farm", "0 blob(s) deleted") || !exists (o_fresh)
      || !exists (o_shared))
    fct_h_fail (&h, "forget farm: exit %d; a fresh upload and a present blob must stay", rc);
  if (fct_hc_counter (&hc, "blobs_deleted") != 1)
    fct_h_fail (&h, "counter blobs_deleted is %lld after the restart, expected 1",
                fct_hc_counter (&hc, "blobs_deleted"));

  /* Many blobs no job lists (3000 uploads that never became jobs, two
   * hours old), and a coordinator that may spend 1 ms per FORGET: each
   * answer says "more", the store is swept folder by folder, and
   * `facture forget farm` asks until every one is gone. */
  fct_hc_close (&hc);
  fct_h_kill9 (coord);
  enum
  {
    ORPHANS = 3000
  };
  static char orphan[ORPHANS][1200];
  for (int i = 0; i < ORPHANS; i++)
    {
      char text[64], hex[2 * FCT_SHA_LEN + 1], dir[1100];
      int len = snprintf (text, sizeof text, "an upload that never became a job, %d\n", i);
      if (fct_sha256 (text, (size_t)len, sha, &err))
        fct_h_fail (&h, "%s", err.msg);
      fct_proto_hex (sha, hex);
      snprintf (dir, sizeof dir, "%s/blobs/objects/%.2s", fct_h_path (&h, "coord"), hex);
      if (fct_mkdir_p (dir, &err))
        fct_h_fail (&h, "%s", err.msg);
      snprintf (orphan[i], sizeof orphan[i], "%s/%s", dir, hex);
      write_file (&h, orphan[i], text);
      age (&h, orphan[i]);
    }
  coord = farm_start_coordinator (&h, port, "forget_budget_ms=1");
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "client after the second restart");
  /* After the restart nothing is remembered as present: shared.bin, two
   * hours old, is asked for by BLOB_HAVE, and that answer keeps it
   * through the sweep; fresh.bin, aged, goes with the orphans. */
  age (&h, o_shared);
  age (&h, o_fresh);
  zctx = zmq_ctx_new ();
  lo.zmq_ctx = zctx;
  uint8_t present = 0;
  if (fct_farmlink_new (&lo, &link, &err)
      || fct_farmlink_have (link, (const uint8_t (*)[FCT_SHA_LEN])sha_shared, 1, &present, &err)
      || !present)
    fct_h_fail (&h, "BLOB_HAVE of shared.bin: %s (present %d)", err.msg, present);
  fct_farmlink_destroy (&link);
  zmq_ctx_term (zctx);
  rc = forget (&h, "forget-orphans", "farm", NULL);
  if (rc != 0 || !log_has (&h, "forget-orphans", "3001 blob(s) deleted") || exists (o_fresh))
    fct_h_fail (&h, "forget farm of %d orphans in 1 ms slices: exit %d", ORPHANS, rc);
  size_t left = 0;
  for (int i = 0; i < ORPHANS; i++)
    left += exists (orphan[i]);
  size_t rounds = fct_h_log_count (coord, "more to do");
  fprintf (stderr, "%d orphans deleted in %zu FORGET requests\n", ORPHANS, rounds + 1);
  if (left || rounds < 2)
    fct_h_fail (&h, "%zu orphans left, %zu answers said more (expected several)", left, rounds);
  if (!exists (o_shared))
    fct_h_fail (&h, "the sweep deleted shared.bin, answered present by BLOB_HAVE just before");

  fct_hc_close (&hc);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
