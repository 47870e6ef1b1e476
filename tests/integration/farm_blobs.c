/* farm.blobs: the blob client against the real coordinator's store.
 * A 5 MB random file goes up in 64 KiB chunks with a 256 KiB window (so
 * the credit loop turns ~80 times), comes back byte-identical, a second
 * upload is answered "present" without sending a byte, BLOB_HAVE tells
 * stored from unknown, a download of an unknown blob fails with
 * FCT_ENOENT, and a download whose manifest size is wrong is refused.
 * Resume (docs/farm.md): a download finds the path.part an interrupted try
 * left and fetches only the rest; a part that is not a prefix of the blob
 * is caught by the digest and the download starts over; and through a
 * real reconnect: the coordinator is frozen (SIGSTOP) while a farm link
 * downloads, the link times out, reconnects after SIGCONT and fetches only
 * what its first connection had not written (bytes received over both
 * connections = the blob's size, exactly).  A full disk is not a lost
 * connection: a farm link whose download cannot be written (RLIMIT_FSIZE
 * below the blob's size, the same EFBIG/ENOSPC path as a full file system)
 * fails at once on its first connection with FCT_EIO naming the part
 * file, and deletes the part instead of keeping it for a resume.
 * The worker's blob cache is exercised end to end in farm.fit. */
#include <pthread.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zmq.h>

#include "facture/blobclient.h"
#include "facture/curve.h"
#include "facture/fs.h"
#include "facture/sha256.h"
#include "farm_common.h"

/* Writes n bytes of data to path. */
static void
write_file (fct_h_t *h, const char *path, const void *data, size_t n)
{
  FILE *f = fopen (path, "wb");
  if (!f || fwrite (data, 1, n, f) != n || fclose (f) != 0)
    fct_h_fail (h, "cannot write %s", path);
}

static long long
file_size (const char *path)
{
  struct stat st;
  return stat (path, &st) == 0 ? (long long)st.st_size : -1;
}

typedef struct
{
  fct_farmlink_t *link;
  const uint8_t *sha;
  uint64_t size;
  const char *path;
  int rc;
  fct_err_t err;
  atomic_int done;
} dl_t;

static void *
dl_main (void *arg)
{
  dl_t *d = arg;
  fct_err_clear (&d->err);
  d->rc = fct_farmlink_get_file (d->link, d->sha, d->size, d->path, &d->err);
  atomic_store (&d->done, 1);
  return NULL;
}

/* A farm link downloads a big blob; the coordinator is frozen once the
 * part file holds a few MiB, for longer than the link's timeout, then
 * thawed.  Returns 1 when the resume was seen, 0 when the download ended
 * before the freeze (too fast to catch: the caller retries), fails else. */
static int
reconnect_resume (fct_h_t *h, fct_proc_t *coord, void *ctx, const uint8_t *sha, uint64_t size,
                  const char *path, uint32_t window)
{
  fct_farmlink_opts_t lo = { .zmq_ctx = ctx,
                             .endpoint = farm_endpoint,
                             .timeout_ms = 700,
                             .tries = 8,
                             .chunk_max = 64u << 10,
                             .window = window };
  dl_t d = { .sha = sha, .size = size, .path = path };
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_farmlink_new (&lo, &d.link, &err) != 0)
    fct_h_fail (h, "%s", err.msg);
  char part[4200];
  snprintf (part, sizeof part, "%s.part", path);
  pthread_t t;
  if (pthread_create (&t, NULL, dl_main, &d) != 0)
    fct_h_fail (h, "pthread_create");
  int64_t until = fct_h_now_ms () + 20000;
  while (!atomic_load (&d.done) && file_size (part) < (4 << 20) && fct_h_now_ms () < until)
    fct_h_sleep_ms (1);
  bool froze = !atomic_load (&d.done);
  long long at_stop = -1;
  if (froze)
    {
      fct_h_signal (coord, SIGSTOP);
      fct_h_sleep_ms (100);
      at_stop = file_size (part);
      fct_h_sleep_ms (1400); /* two timeouts of the link */
      fct_h_signal (coord, SIGCONT);
    }
  pthread_join (t, NULL);
  if (d.rc != 0)
    fct_h_fail (h, "download through the reconnect: %s", d.err.msg);
  fct_blobclient_stats_t st;
  fct_farmlink_stats (d.link, &st);
  unsigned connects = fct_farmlink_connects (d.link);
  fct_farmlink_destroy (&d.link);
  uint8_t got[FCT_SHA_LEN];
  if (fct_sha256_file (path, got, NULL, &err) != 0 || memcmp (got, sha, FCT_SHA_LEN) != 0)
    fct_h_fail (h, "the resumed download does not hash back");
  if (!froze || connects < 2)
    {
      fprintf (stderr, "download ended before the freeze took effect (%u connection(s)); again\n",
               connects);
      unlink (path);
      return 0;
    }
  fprintf (stderr,
           "frozen at %lld bytes; %u connections; %llu bytes received, %llu resumed from the "
           "part (blob %llu)\n",
           at_stop, connects, (unsigned long long)st.bytes_received,
           (unsigned long long)st.resumed_bytes, (unsigned long long)size);
  /* Exact: each byte is fetched once.  A restart from 0 would receive
   * size + resumed bytes. */
  if (st.resumed_bytes == 0 || st.bytes_received != size || st.resumed_bytes >= size)
    fct_h_fail (h,
                "after the reconnect: %llu bytes received, %llu resumed; expected the blob's "
                "%llu received once, with a resume",
                (unsigned long long)st.bytes_received, (unsigned long long)st.resumed_bytes,
                (unsigned long long)size);
  return 1;
}

/* A download through a farm link of 8 tries into a file limited to 1 MiB. */
static void
full_disk (fct_h_t *h, void *ctx, const uint8_t *sha, uint64_t size, const char *path)
{
  fct_farmlink_opts_t lo = { .zmq_ctx = ctx,
                             .endpoint = farm_endpoint,
                             .timeout_ms = 2000,
                             .tries = 8,
                             .chunk_max = 64u << 10,
                             .window = 256u << 10 };
  fct_farmlink_t *link = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_farmlink_new (&lo, &link, &err) != 0)
    fct_h_fail (h, "%s", err.msg);
  struct rlimit old, lim;
  if (getrlimit (RLIMIT_FSIZE, &old) != 0)
    fct_h_fail (h, "getrlimit");
  lim = old;
  lim.rlim_cur = 1u << 20;
  signal (SIGXFSZ, SIG_IGN); /* write() then fails with EFBIG instead */
  if (setrlimit (RLIMIT_FSIZE, &lim) != 0)
    fct_h_fail (h, "setrlimit");
  int64_t t0 = fct_h_now_ms ();
  int rc = fct_farmlink_get_file (link, sha, size, path, &err);
  int64_t ms = fct_h_now_ms () - t0;
  if (setrlimit (RLIMIT_FSIZE, &old) != 0)
    fct_h_fail (h, "setrlimit back");
  signal (SIGXFSZ, SIG_DFL);
  unsigned connects = fct_farmlink_connects (link);
  fct_farmlink_destroy (&link);
  char part[4200];
  snprintf (part, sizeof part, "%s.part", path);
  fprintf (stderr, "full disk: rc %d, code %s, %u connection(s), %lld ms: %s\n", rc,
           fct_code_name (err.code), connects, (long long)ms, err.msg);
  if (rc == 0 || err.code != FCT_EIO)
    fct_h_fail (h, "download onto a full disk: expected an I/O error, got %s",
                fct_code_name (err.code));
  if (!strstr (err.msg, ".part"))
    fct_h_fail (h, "the full-disk error does not name the file: %s", err.msg);
  /* One connection: a local write failure is not retried as a reconnect
   * (8 tries with back-off would take > 10 s). */
  if (connects != 1)
    fct_h_fail (h, "a full disk was retried over %u connections", connects);
  if (file_size (part) >= 0 || file_size (path) >= 0)
    fct_h_fail (h, "a failed download left %s behind", file_size (part) >= 0 ? part : path);
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-blobs");
  fct_proc_t *coord = farm_start_coordinator (&h, fct_h_free_port (), NULL);

  size_t size = 5u << 20;
  unsigned char *data = malloc (size), *back = malloc (size);
  if (!data || !back)
    fct_h_fail (&h, "no memory");
  uint64_t x = 0x9e3779b97f4a7c15ull;
  for (size_t i = 0; i < size; i++)
    {
      x ^= x << 13, x ^= x >> 7, x ^= x << 17;
      data[i] = (unsigned char)x;
    }
  const char *src = fct_h_path (&h, "blob.bin");
  write_file (&h, src, data, size);

  void *ctx = zmq_ctx_new ();
  void *sock = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_curve_dealer (ctx, farm_endpoint, NULL, NULL, &sock, &err) != 0)
    fct_h_fail (&h, "%s", err.msg);
  fct_blobclient_opts_t bo
      = { .chunk = 64u << 10, .window = 256u << 10, .timeout_ms = 5000, .first_req = 1 };
  fct_blobclient_t *bc = NULL;
  if (fct_blobclient_new (sock, &bo, &bc, &err) != 0)
    fct_h_fail (&h, "%s", err.msg);

  uint8_t sha[FCT_SHA_LEN];
  bool present = true;
  int64_t t0 = fct_h_now_ms ();
  if (fct_blob_put_file (bc, src, NULL, sha, &present, &err) != 0)
    fct_h_fail (&h, "upload: %s", err.msg);
  int64_t t1 = fct_h_now_ms ();
  fct_blobclient_stats_t st;
  fct_blobclient_stats (bc, &st);
  if (present || st.bytes_sent != size || st.uploads != 1)
    fct_h_fail (&h, "first upload: present %d, %llu bytes sent", present,
                (unsigned long long)st.bytes_sent);

  /* Again: present, nothing sent. */
  if (fct_blob_put_file (bc, src, sha, NULL, &present, &err) != 0 || !present)
    fct_h_fail (&h, "second upload was not 'present': %s", err.msg);
  fct_blobclient_stats (bc, &st);
  if (st.bytes_sent != size)
    fct_h_fail (&h, "second upload sent bytes");

  /* BLOB_HAVE: ours is stored, a made-up one is not. */
  uint8_t two[2][FCT_SHA_LEN];
  memcpy (two[0], sha, FCT_SHA_LEN);
  memset (two[1], 0xab, FCT_SHA_LEN);
  uint8_t have[2] = { 9, 9 };
  if (fct_blob_have (bc, (const uint8_t (*)[FCT_SHA_LEN])two, 2, have, &err) != 0 || have[0] != 1
      || have[1] != 0)
    fct_h_fail (&h, "BLOB_HAVE: %d %d %s", have[0], have[1], err.msg);

  /* Download to memory and to a file; both byte-identical. */
  int64_t t2 = fct_h_now_ms ();
  if (fct_blob_get_mem (bc, sha, size, back, &err) != 0)
    fct_h_fail (&h, "download: %s", err.msg);
  int64_t t3 = fct_h_now_ms ();
  if (memcmp (back, data, size) != 0)
    fct_h_fail (&h, "downloaded bytes differ");
  const char *dst = fct_h_path (&h, "back.bin");
  if (fct_blob_get_file (bc, sha, size, dst, &err) != 0)
    fct_h_fail (&h, "download to file: %s", err.msg);
  uint8_t sha2[FCT_SHA_LEN];
  if (fct_sha256_file (dst, sha2, NULL, &err) != 0 || memcmp (sha, sha2, FCT_SHA_LEN) != 0)
    fct_h_fail (&h, "downloaded file does not hash back");

  /* Unknown blob: FCT_ENOENT, nothing left behind. */
  fct_err_clear (&err);
  const char *none = fct_h_path (&h, "none.bin");
  if (fct_blob_get_file (bc, two[1], 100, none, &err) == 0 || err.code != FCT_ENOENT)
    fct_h_fail (&h, "unknown blob: expected not-found, got '%s'", err.msg);
  if (fct_is_file (none))
    fct_h_fail (&h, "a failed download left %s", none);
  /* A manifest that lies about the size is caught. */
  fct_err_clear (&err);
  if (fct_blob_get_mem (bc, sha, size - 1, back, &err) == 0 || err.code != FCT_EFORMAT)
    fct_h_fail (&h, "wrong size: expected a format error, got '%s'", err.msg);
  fct_blobclient_stats (bc, &st);
  fprintf (stderr,
           "5 MiB in 64 KiB chunks: up %.0f MB/s, down %.0f MB/s; %llu stray replies "
           "dropped\n",
           size / 1e3 / (double)(t1 - t0 + 1), size / 1e3 / (double)(t3 - t2 + 1),
           (unsigned long long)st.dropped);

  /* Resume from a part an interrupted try left: 2 MiB + 123 bytes (not a
   * chunk boundary) of the blob; only the rest is fetched. */
  char part[4200];
  const char *dst2 = fct_h_path (&h, "resumed.bin");
  snprintf (part, sizeof part, "%s.part", dst2);
  size_t kept = (2u << 20) + 123;
  write_file (&h, part, data, kept);
  fct_blobclient_stats_t before;
  fct_blobclient_stats (bc, &before);
  if (fct_blob_get_file (bc, sha, size, dst2, &err) != 0)
    fct_h_fail (&h, "resumed download: %s", err.msg);
  fct_blobclient_stats (bc, &st);
  if (fct_sha256_file (dst2, sha2, NULL, &err) != 0 || memcmp (sha, sha2, FCT_SHA_LEN) != 0
      || fct_is_file (part))
    fct_h_fail (&h, "resumed download does not hash back (or left its part)");
  if (st.bytes_received - before.bytes_received != size - kept
      || st.resumed_bytes - before.resumed_bytes != kept)
    fct_h_fail (&h, "resume: %llu bytes fetched, %llu resumed; expected %zu and %zu",
                (unsigned long long)(st.bytes_received - before.bytes_received),
                (unsigned long long)(st.resumed_bytes - before.resumed_bytes), size - kept, kept);

  /* A part that is not a prefix of this blob (another download to the same
   * path): the digest catches it and the download starts over from 0. */
  const char *dst3 = fct_h_path (&h, "stale.bin");
  snprintf (part, sizeof part, "%s.part", dst3);
  write_file (&h, part, back + 1, 1u << 20); /* shifted by one byte: wrong */
  fct_blobclient_stats (bc, &before);
  if (fct_blob_get_file (bc, sha, size, dst3, &err) != 0)
    fct_h_fail (&h, "download over a stale part: %s", err.msg);
  fct_blobclient_stats (bc, &st);
  if (fct_sha256_file (dst3, sha2, NULL, &err) != 0 || memcmp (sha, sha2, FCT_SHA_LEN) != 0)
    fct_h_fail (&h, "download over a stale part does not hash back");
  if (st.bad_hash - before.bad_hash != 1
      || st.bytes_received - before.bytes_received != size - (1u << 20) + size)
    fct_h_fail (&h, "stale part: %llu bad hashes, %llu bytes fetched",
                (unsigned long long)(st.bad_hash - before.bad_hash),
                (unsigned long long)(st.bytes_received - before.bytes_received));
  /* A part longer than the blob is dropped at once. */
  write_file (&h, part, data, size);
  FILE *fa = fopen (part, "ab");
  if (!fa || fputc (0, fa) == EOF || fclose (fa) != 0)
    fct_h_fail (&h, "cannot grow %s", part);
  unlink (dst3);
  if (fct_blob_get_file (bc, sha, size, dst3, &err) != 0)
    fct_h_fail (&h, "download over a long part: %s", err.msg);

  /* Through a real reconnect: a 48 MiB blob, frozen coordinator. */
  size_t big = 48u << 20;
  unsigned char *bigdata = malloc (big);
  if (!bigdata)
    fct_h_fail (&h, "no memory");
  for (size_t i = 0; i < big; i++)
    {
      x ^= x << 13, x ^= x >> 7, x ^= x << 17;
      bigdata[i] = (unsigned char)x;
    }
  uint8_t bigsha[FCT_SHA_LEN];
  if (fct_blob_put_mem (bc, bigdata, big, NULL, bigsha, NULL, &err) != 0)
    fct_h_fail (&h, "upload of the big blob: %s", err.msg);
  free (bigdata);
  int seen = 0;
  uint32_t windows[3] = { 256u << 10, 128u << 10, 64u << 10 };
  for (int k = 0; k < 3 && !seen; k++)
    seen = reconnect_resume (&h, coord, ctx, bigsha, big, fct_h_path (&h, "big.bin"), windows[k]);
  if (!seen)
    fct_h_fail (&h, "three downloads all ended before the coordinator could be frozen");

  full_disk (&h, ctx, sha, size, fct_h_path (&h, "full.bin"));

  fct_blobclient_destroy (&bc);
  zmq_close (sock);
  zmq_ctx_term (ctx);
  free (data);
  free (back);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
