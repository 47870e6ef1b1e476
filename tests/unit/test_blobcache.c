/* Unit tests of the worker's blob cache (facture/blobclient.h): the size
 * limit evicts the least recently used blob, a lookup refreshes a blob,
 * pinned blobs are never evicted, a reopened cache finds its blobs (by
 * their access times) and drops partial downloads, and materialised files
 * survive eviction.  The pool of chunk buffers lent to libzmq: at most
 * max buffers, a sent buffer arrives intact (over inproc) and comes back
 * to the pool once libzmq is done with it, a failed send gives it back at
 * once, and a pool destroyed while libzmq still holds a buffer is freed by
 * the last release (ASan build: no leak, no use after free).  The transfer
 * half of blobclient.h is tested against the real coordinator in
 * tests/integration/farm_blobs.c.  The crash check: blobs hashed again,
 * and a damaged one deleted, only after the machine (not the process)
 * went down with the cache open.  Room on the disk (make_room, on a small
 * tmpfs of its own; skipped, saying so, where mounting is not allowed):
 * least recently used blobs go first, pinned ones never, no more than
 * asked. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mount.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <time.h>
#include <unistd.h>

#include <zmq.h>

#include "check.h"
#include "facture/blobclient.h"
#include "facture/fs.h"
#include "facture/proto.h"
#include "facture/sha256.h"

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

/* A real blob (named by its SHA-256) of n bytes of `fill`. */
static void
put_real (fct_blobcache_t *c, char fill, size_t n, uint8_t sha[FCT_SHA_LEN])
{
  char *d = malloc (n);
  REQUIRE (d);
  memset (d, fill, n);
  REQUIRE (fct_sha256 (d, n, sha, &err) == 0);
  char path[4096];
  REQUIRE (fct_blobcache_path (c, sha, path, sizeof path, &err) == 0);
  FILE *f = fopen (path, "wb");
  REQUIRE (f && fwrite (d, 1, n, f) == n);
  fclose (f);
  free (d);
  REQUIRE (fct_blobcache_added (c, sha, n, NULL, 0, &err) == 0);
}

/* The crash check: the marker is there while the cache is open and gone
 * after a clean close (no rehash on the next open); a marker from another
 * boot (the machine went down with the cache open) makes the next open
 * hash every blob and delete the one whose bytes no longer match. */
static void
test_crash (const char *dir)
{
  char cdir[300], mark[400];
  snprintf (cdir, sizeof cdir, "%s/crash", dir);
  snprintf (mark, sizeof mark, "%s/.unsynced", cdir);
  fct_blobcache_t *c = NULL;
  REQUIRE (fct_blobcache_open (cdir, 0, &c, &err) == 0);
  CHECK (access (mark, F_OK) == 0);
  uint8_t a[FCT_SHA_LEN], b[FCT_SHA_LEN];
  put_real (c, 'a', 5000, a);
  put_real (c, 'b', 7000, b);
  fct_blobcache_destroy (&c);
  CHECK (access (mark, F_OK) != 0); /* synced, so no check next time */
  REQUIRE (fct_blobcache_open (cdir, 0, &c, &err) == 0);
  fct_blobcache_stats_t st;
  fct_blobcache_stats (c, &st);
  CHECK (st.rehashed == 0 && st.damaged == 0 && st.blobs == 2);
  fct_blobcache_destroy (&c);
  /* The machine went down: the marker names another boot, and b lost a
   * byte's worth of its contents (same size). */
  REQUIRE (fct_write_file (mark, "another-boot", 12, &err) == 0);
  char pb[4096];
  snprintf (pb, sizeof pb, "%s/", cdir);
  char hex[2 * FCT_SHA_LEN + 1];
  fct_proto_hex (b, hex);
  strncat (pb, hex, sizeof pb - strlen (pb) - 1);
  FILE *f = fopen (pb, "r+b");
  REQUIRE (f);
  fseek (f, 1234, SEEK_SET);
  fputc ('x', f);
  fclose (f);
  REQUIRE (fct_blobcache_open (cdir, 0, &c, &err) == 0);
  fct_blobcache_stats (c, &st);
  CHECK_MSG (st.rehashed == 2 && st.damaged == 1 && st.blobs == 1, "rehashed %llu damaged %llu",
             (unsigned long long)st.rehashed, (unsigned long long)st.damaged);
  CHECK (fct_blobcache_lookup (c, a) && !fct_blobcache_lookup (c, b));
  CHECK (access (pb, F_OK) != 0); /* deleted */
  fct_blobcache_destroy (&c);
}

static void
test_pool (void)
{
  fct_blobpool_t *pool = NULL;
  CHECK (fct_blobpool_new (0, 4, &pool, &err) != 0 && pool == NULL);
  REQUIRE (fct_blobpool_new (8192, 3, &pool, &err) == 0);
  void *b[4];
  for (int i = 0; i < 3; i++)
    REQUIRE ((b[i] = fct_blobpool_take (pool)));
  CHECK (fct_blobpool_take (pool) == NULL); /* all lent */
  CHECK (fct_blobpool_allocated (pool) == 3);
  fct_blobpool_give (pool, b[2]);
  CHECK ((b[3] = fct_blobpool_take (pool)) == b[2]); /* kept, not allocated again */
  fct_blobpool_give (pool, b[3]);
  fct_blobpool_give (pool, b[1]);

  void *ctx = zmq_ctx_new ();
  void *a = zmq_socket (ctx, ZMQ_PAIR), *z = zmq_socket (ctx, ZMQ_PAIR);
  REQUIRE (zmq_bind (a, "inproc://pool") == 0 && zmq_connect (z, "inproc://pool") == 0);
  int zero = 0;
  zmq_setsockopt (a, ZMQ_LINGER, &zero, sizeof zero);
  zmq_setsockopt (z, ZMQ_LINGER, &zero, sizeof zero);
  memset (b[0], 0x5a, 8192);
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_PUT_CHUNK);
  m.req = 7;
  m.sha[0] = 1;
  m.offset = 0;
  m.data = b[0];
  m.data_len = 8192;
  REQUIRE (fct_blobpool_send (pool, a, NULL, &m, 0, &err) == 0);
  fct_msg_t r;
  fct_proto_reason_t why;
  REQUIRE (fct_proto_recv (z, NULL, &r, 0, &why, &err) == 0);
  CHECK (r.cmd == FCT_CMD_PUT_CHUNK && r.req == 7 && r.data_len == 8192);
  bool same = r.data_len == 8192;
  for (size_t i = 0; same && i < r.data_len; i++)
    same = r.data[i] == 0x5a;
  CHECK (same);
  fct_msg_clear (&r); /* inproc passes the message itself: this releases it */
  int back = 0;
  for (int i = 0; i < 3; i++)
    if ((b[i] = fct_blobpool_take (pool)))
      back++;
  CHECK (back == 3); /* the sent buffer came back */
  for (int i = 0; i < 3; i++)
    if (b[i])
      fct_blobpool_give (pool, b[i]);
  CHECK (fct_blobpool_allocated (pool) == 3);

  /* A failed send (not a message with a data frame) gives the buffer back. */
  fct_msg_init (&m, FCT_CMD_GET);
  m.data = fct_blobpool_take (pool);
  m.data_len = 10;
  CHECK (fct_blobpool_send (pool, a, NULL, &m, ZMQ_DONTWAIT, &err) != 0);
  back = 0;
  for (int i = 0; i < 3; i++)
    if ((b[i] = fct_blobpool_take (pool)))
      back++;
  CHECK (back == 3);
  for (int i = 0; i < 3; i++)
    if (b[i])
      fct_blobpool_give (pool, b[i]);

  /* Destroyed while libzmq holds a buffer (sent, never received): the
   * release at socket close frees the pool. */
  fct_msg_init (&m, FCT_CMD_PUT_CHUNK);
  m.data = fct_blobpool_take (pool);
  m.data_len = 100;
  REQUIRE (m.data);
  REQUIRE (fct_blobpool_send (pool, a, NULL, &m, 0, &err) == 0);
  fct_blobpool_destroy (&pool);
  CHECK (pool == NULL);
  zmq_close (z);
  zmq_close (a);
  zmq_ctx_term (ctx);
}

static uint64_t
avail_of (const char *dir)
{
  struct statvfs v;
  REQUIRE (statvfs (dir, &v) == 0);
  return (uint64_t)v.f_bavail * v.f_frsize;
}

/* fct_blobcache_make_room on a file system of its own (an 8 MiB tmpfs, so
 * that nothing else changes its free space): least recently used blobs go
 * first, pinned ones never, and no more than the room asked for. */
static void
test_room (const char *dir)
{
  char mnt[512], cdir[600];
  snprintf (mnt, sizeof mnt, "%s/small", dir);
  snprintf (cdir, sizeof cdir, "%s/cache", mnt);
  REQUIRE (mkdir (mnt, 0755) == 0);
  if (mount ("tmpfs", mnt, "tmpfs", 0, "size=8m") != 0)
    {
      fprintf (stderr,
               "SKIP part: cannot mount a small tmpfs here (%s): "
               "fct_blobcache_make_room is not tested\n",
               strerror (errno));
      return;
    }
  fct_blobcache_t *c = NULL;
  REQUIRE (fct_blobcache_open (cdir, 0, &c, &err) == 0);
  for (uint8_t tag = 11; tag <= 16; tag++)
    {
      put_blob (c, tag, 1 << 20, NULL, 0);
      tick ();
    }
  const uint64_t mib = 1 << 20, before = avail_of (cdir);
  uint8_t pin[1][FCT_SHA_LEN] = { { 11 } };
  uint64_t after = 0;
  /* Room for 1 MiB with (before + 1.5 MiB) to stay free: 2.5 MiB to free,
   * three blobs of 1 MiB: 12, 13 and 14 (11, the oldest, is pinned). */
  size_t n = fct_blobcache_make_room (c, mib, before + mib + mib / 2,
                                      (const uint8_t (*)[FCT_SHA_LEN])pin, 1, &after);
  CHECK_MSG (n == 3, "evicted %zu", n);
  CHECK (after >= before + 2 * mib + mib / 2 && after < before + 4 * mib);
  CHECK (has (c, 11) && !has (c, 12) && !has (c, 13) && !has (c, 14) && has (c, 15) && has (c, 16));
  /* Enough room already: nothing goes. */
  CHECK (fct_blobcache_make_room (c, 0, mib, NULL, 0, NULL) == 0);
  /* More than eviction can free: every blob but the pinned one goes, and
   * the space left says the room is not there. */
  n = fct_blobcache_make_room (c, 64 * mib, 0, (const uint8_t (*)[FCT_SHA_LEN])pin, 1, &after);
  CHECK (n == 2 && after < 64 * mib && has (c, 11));
  fct_blobcache_stats_t st;
  fct_blobcache_stats (c, &st);
  CHECK (st.blobs == 1 && st.evictions == 5);
  fct_blobcache_destroy (&c);
  CHECK (umount (mnt) == 0);
}

int
main (void)
{
  char dir[] = "/tmp/fct-test-blobcache-XXXXXX";
  REQUIRE (mkdtemp (dir));
  char cdir[256];
  snprintf (cdir, sizeof cdir, "%s/cache", dir);
  fct_err_clear (&err);
  test_pool ();
  test_crash (dir);
  test_room (dir);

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
