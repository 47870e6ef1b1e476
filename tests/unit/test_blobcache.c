/* Unit tests of the worker's blob cache (facture/blobclient.h): the size
 * limit evicts the least recently used blob, a lookup refreshes a blob,
 * pinned blobs are never evicted, a reopened cache finds its blobs (by
 * their access times) and drops partial downloads, and materialised files
 * survive eviction.  The transfer half of blobclient.h is tested against
 * the real coordinator in tests/integration/farm_blobs.c. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "check.h"
#include "facture/blobclient.h"

static fct_err_t err;

/* Writes `size` bytes at the cache path of a blob named {tag, 0, ...}, as
 * a download would, and records it. */
static void
put_blob (fct_blobcache_t *c, uint8_t tag, size_t size, const uint8_t (*pins)[FCT_SHA_LEN],
          size_t npins)
{
  uint8_t sha[FCT_SHA_LEN] = { tag };
  char path[4096];
  REQUIRE (fct_blobcache_path (c, sha, path, sizeof path, &err) == 0);
  FILE *f = fopen (path, "wb");
  REQUIRE (f);
  for (size_t i = 0; i < size; i++)
    fputc (tag, f);
  fclose (f);
  REQUIRE (fct_blobcache_added (c, sha, size, pins, npins, &err) == 0);
}

static bool
has (fct_blobcache_t *c, uint8_t tag)
{
  uint8_t sha[FCT_SHA_LEN] = { tag };
  return fct_blobcache_lookup (c, sha);
}

/* Access times are compared at nanosecond resolution, but a file system
 * may keep coarser stamps: wait 20 ms between uses so order is real. */
static void
tick (void)
{
  struct timespec ts = { 0, 20 * 1000 * 1000 };
  nanosleep (&ts, NULL);
}

int
main (void)
{
  char dir[] = "/tmp/fct-test-blobcache-XXXXXX";
  REQUIRE (mkdtemp (dir));
  char cdir[256];
  snprintf (cdir, sizeof cdir, "%s/cache", dir);
  fct_err_clear (&err);

  fct_blobcache_t *c = NULL;
  REQUIRE (fct_blobcache_open (cdir, 3000, &c, &err) == 0);
  put_blob (c, 1, 1000, NULL, 0);
  tick ();
  put_blob (c, 2, 1000, NULL, 0);
  tick ();
  put_blob (c, 3, 1000, NULL, 0);
  tick ();
  fct_blobcache_stats_t st;
  fct_blobcache_stats (c, &st);
  CHECK (st.bytes == 3000 && st.blobs == 3 && st.evictions == 0);

  /* Use 1, so 2 is now the least recently used; adding 4 evicts 2. */
  CHECK (has (c, 1));
  tick ();
  put_blob (c, 4, 1000, NULL, 0);
  tick ();
  CHECK (has (c, 1) && !has (c, 2) && has (c, 3) && has (c, 4));
  fct_blobcache_stats (c, &st);
  CHECK (st.bytes == 3000 && st.evictions == 1);

  /* Pins: use 3, then 1, then 4, so 3 is the least recently used; with 3
   * and 4 pinned, adding 5 must evict 1 instead. */
  tick ();
  uint8_t pins[2][FCT_SHA_LEN] = { { 3 }, { 4 } };
  CHECK (has (c, 3));
  tick ();
  CHECK (has (c, 1));
  tick ();
  CHECK (has (c, 4));
  tick ();
  put_blob (c, 5, 1000, (const uint8_t (*)[FCT_SHA_LEN])pins, 2);
  CHECK (!has (c, 1) && has (c, 3) && has (c, 4) && has (c, 5));

  /* Everything pinned: the cache goes over its limit rather than break a job. */
  uint8_t all[3][FCT_SHA_LEN] = { { 3 }, { 4 }, { 5 } };
  put_blob (c, 6, 1000, (const uint8_t (*)[FCT_SHA_LEN])all, 3);
  fct_blobcache_stats (c, &st);
  CHECK (st.bytes == 4000 && st.blobs == 4);
  /* The next unpinned addition brings it back within the limit. */
  tick ();
  put_blob (c, 7, 500, NULL, 0);
  fct_blobcache_stats (c, &st);
  CHECK_MSG (st.bytes <= 3000, "bytes %llu", (unsigned long long)st.bytes);

  /* Materialised files are hard links: they survive eviction. */
  uint8_t s7[FCT_SHA_LEN] = { 7 };
  char dest[512];
  snprintf (dest, sizeof dest, "%s/scratch/tiles/r00_c00/img_001.jpg", dir);
  CHECK (fct_blobcache_materialize (c, s7, dest, &err) == 0);
  struct stat sb;
  CHECK (stat (dest, &sb) == 0 && sb.st_size == 500);
  uint8_t s2[FCT_SHA_LEN] = { 2 };
  fct_err_clear (&err);
  CHECK (fct_blobcache_materialize (c, s2, dest, &err) == -1 && err.code == FCT_ENOENT);
  fct_err_clear (&err);
  fct_blobcache_destroy (&c);
  CHECK (c == NULL);

  /* Reopen: blobs found again, a partial download removed, junk ignored. */
  char part[512], junk[512];
  snprintf (part, sizeof part, "%s/%064d.part", cdir, 0);
  snprintf (junk, sizeof junk, "%s/README", cdir);
  FILE *f = fopen (part, "w");
  fputs ("partial", f);
  fclose (f);
  f = fopen (junk, "w");
  fputs ("x", f);
  fclose (f);
  REQUIRE (fct_blobcache_open (cdir, 3000, &c, &err) == 0);
  fct_blobcache_stats (c, &st);
  CHECK (st.blobs >= 3 && st.bytes <= 4000);
  CHECK (has (c, 7) && has (c, 5));
  CHECK (access (part, F_OK) != 0);
  CHECK (access (junk, F_OK) == 0);
  /* A blob deleted behind the cache's back is a miss, not a stale hit. */
  uint8_t s5[FCT_SHA_LEN] = { 5 };
  char p5[4096];
  fct_blobcache_path (c, s5, p5, sizeof p5, &err);
  unlink (p5);
  CHECK (!has (c, 5));
  fct_blobcache_destroy (&c);

  char cmd[400];
  snprintf (cmd, sizeof cmd, "rm -rf %s", dir);
  CHECK (system (cmd) == 0);
  return fct_check_done ();
}
