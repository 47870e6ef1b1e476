/* test_blobstore.c: the coordinator's content-addressed store
 * (facture/blobstore.h) on a real directory.
 *
 * Shown: a chunked upload becomes visible only when complete and its bytes
 * hash to its name; wrong bytes are discarded (bad_hash) and never visible;
 * an out-of-order chunk asks for a resync; an interrupted upload resumes
 * from the partial file and still verifies; a second connection cannot
 * interleave an upload of the same blob; the upload limit refuses; reads
 * are exact, bounded and report range and absence; size-0 blobs work; and
 * with the ingest threads the same outcomes arrive through their
 * descriptor, a peer over its credit is stopped, and an upload ended while
 * its chunks are queued resumes from the bytes written.
 * All checks are exact byte comparisons.
 */
#include <dirent.h>
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "check.h"
#include "facture/blobstore.h"
#include "facture/fs.h"
#include "facture/sha256.h"

#define SIZE (3u * 1000u * 1000u + 17u)
#define CHUNK (1u << 20)

static uint8_t *
pattern (size_t n, unsigned seed)
{
  uint8_t *p = malloc (n);
  uint32_t x = seed * 2654435761u + 1;
  for (size_t i = 0; i < n; i++)
    {
      x ^= x << 13;
      x ^= x >> 17;
      x ^= x << 5;
      p[i] = (uint8_t)x;
    }
  return p;
}

static int
upload (fct_blobstore_t *bs, const char *owner, const uint8_t sha[32], const uint8_t *data,
        size_t from, size_t to, uint64_t *next)
{
  int status = -1;
  char note[256];
  for (size_t off = from; off < to; off += CHUNK)
    {
      size_t len = to - off < CHUNK ? to - off : CHUNK;
      fct_blobstore_put_chunk (bs, owner, strlen (owner), sha, off, data + off, len, NULL, NULL, 0,
                               &status, next, note, sizeof note);
      if (status != FCT_PUTACK_MORE && status != FCT_PUTACK_QUEUED)
        break;
    }
  return status;
}

static void
fct_h_sleep (int ms)
{
  struct timespec ts = { 0, (long)ms * 1000000L };
  nanosleep (&ts, NULL);
}

/* With the ingest threads: collects answers until every one of the n
 * uploads tagged tag0..tag0+n-1 has its outcome (out[k]), or 20 s pass
 * (bounded: a few fsyncs of 3 MB).  Checks that the `more` answers of each
 * only grow, end at a chunk's end within `size` and come before its
 * outcome, and that
 * every answer names its upload's owner ("peer<k>" or `owner1` for n = 1). */
static size_t
outcomes (fct_blobstore_t *bs, int fd, uint64_t tag0, size_t n, const char *owner1,
          uint64_t size, fct_blob_done_t *out)
{
  uint64_t more[8] = { 0 };
  bool have[8] = { false };
  size_t got = 0;
  int64_t until = (int64_t)time (NULL) + 20;
  while (got < n && (int64_t)time (NULL) < until)
    {
      struct pollfd pfd = { fd, POLLIN, 0 };
      if (poll (&pfd, 1, 1000) != 1)
        continue;
      fct_blob_done_t d[4];
      size_t k = fct_blobstore_done (bs, d, 4);
      for (size_t i = 0; i < k; i++)
        {
          uint64_t q = d[i].tag - tag0;
          CHECK (q < n && !have[q]);
          if (q >= n || have[q])
            continue;
          char owner[8];
          snprintf (owner, sizeof owner, "peer%u", (unsigned)q);
          const char *want = n == 1 ? owner1 : owner;
          CHECK (d[i].owner_len == strlen (want) && !memcmp (d[i].owner, want, d[i].owner_len));
          if (d[i].status == FCT_PUTACK_MORE)
            {
              /* bytes on disk: the end of a chunk */
              CHECK (d[i].offset > more[q] && d[i].offset < size && d[i].offset % CHUNK == 0);
              more[q] = d[i].offset;
              continue;
            }
          out[q] = d[i];
          have[q] = true;
          got++;
        }
    }
  return got;
}

/* Begins uploads by "peer0".."peer<n-1>" of n new blobs of len bytes
 * (patterns seed0 + q): d[q], sha[q], owner[q] get their bytes, names and
 * owners. */
static void
begin_peers (fct_blobstore_t *bs, int n, size_t len, unsigned seed0, uint8_t **d,
             uint8_t (*sha)[32], char (*owner)[8])
{
  fct_err_t err;
  for (int q = 0; q < n; q++)
    {
      int status;
      uint64_t offset;
      char note[256];
      d[q] = pattern (len, seed0 + (unsigned)q);
      REQUIRE (fct_sha256 (d[q], len, sha[q], &err) == 0);
      snprintf (owner[q], 8, "peer%d", q);
      REQUIRE (fct_blobstore_put_begin (bs, owner[q], 5, sha[q], len, &status, &offset, note,
                                        sizeof note, &err)
               == 0);
      CHECK (status == FCT_PUT_SEND && offset == 0);
    }
}

/* Sends the n uploads of begin_peers chunk by chunk, interleaved as they
 * arrive from n connections (upload q's requests tagged tag0 + q); with
 * several in progress every chunk must be QUEUED. */
static void
interleave (fct_blobstore_t *bs, int n, size_t len, uint8_t **d, uint8_t (*sha)[32],
            char (*owner)[8], uint64_t tag0)
{
  for (size_t off = 0; off < len; off += CHUNK)
    for (int q = 0; q < n; q++)
      {
        int status = -1;
        uint64_t next;
        char note[256];
        fct_blobstore_put_chunk (bs, owner[q], 5, sha[q], off, d[q] + off,
                                 len - off < CHUNK ? len - off : CHUNK, NULL, NULL,
                                 tag0 + (uint64_t)q, &status, &next, note, sizeof note);
        CHECK (status == FCT_PUTACK_QUEUED);
      }
}

/* PUT_BEGIN until it is no longer BUSY (an ended upload still on a thread),
 * collecting answers meanwhile, none of which may carry `gone` (the ended
 * upload's tag); the offset to resume from. */
static uint64_t
resume (fct_blobstore_t *bs, int fd, const char *owner, const uint8_t sha[32], uint64_t size,
        uint64_t gone)
{
  int status;
  uint64_t offset = UINT64_MAX;
  char note[256];
  fct_err_t err;
  int64_t until = (int64_t)time (NULL) + 20;
  do
    {
      fct_blob_done_t d[4];
      for (size_t k = fct_blobstore_done (bs, d, 4), i = 0; i < k; i++)
        CHECK (d[i].tag != gone);
      REQUIRE (fct_blobstore_put_begin (bs, owner, strlen (owner), sha, size, &status, &offset,
                                        note, sizeof note, &err)
               == 0);
      if (status == FCT_PUT_BUSY)
        {
          CHECK (strstr (note, "still being written"));
          struct pollfd pfd = { fd, POLLIN, 0 };
          poll (&pfd, 1, 100);
        }
    }
  while (status == FCT_PUT_BUSY && (int64_t)time (NULL) < until);
  CHECK (status == FCT_PUT_SEND);
  return offset;
}

/* Sends data[from, size) as a well-behaved uploader does: never more than
 * `window` bytes beyond the last `more`; returns the outcome's status. */
static int
send_credit (fct_blobstore_t *bs, int fd, const char *owner, const uint8_t sha[32],
             const uint8_t *data, uint64_t from, uint64_t size, uint64_t window)
{
  uint64_t acked = from, off = from;
  int final = -1;
  int64_t until = (int64_t)time (NULL) + 20;
  while (final < 0 && (int64_t)time (NULL) < until)
    {
      while (off < size && off + CHUNK - acked <= window)
        {
          size_t len = size - off < CHUNK ? (size_t)(size - off) : CHUNK;
          int status = -1;
          uint64_t next;
          char note[256];
          fct_blobstore_put_chunk (bs, owner, strlen (owner), sha, off, data + off, len, NULL, NULL,
                                   99, &status, &next, note, sizeof note);
          CHECK (status == FCT_PUTACK_QUEUED);
          if (status != FCT_PUTACK_QUEUED)
            return status;
          off += len;
        }
      struct pollfd pfd = { fd, POLLIN, 0 };
      if (poll (&pfd, 1, 1000) != 1)
        continue;
      fct_blob_done_t d[4];
      for (size_t k = fct_blobstore_done (bs, d, 4), i = 0; i < k; i++)
        {
          CHECK (d[i].tag == 99);
          if (d[i].status == FCT_PUTACK_MORE)
            {
              CHECK (d[i].offset > acked && d[i].offset <= off && d[i].offset % CHUNK == 0);
              acked = d[i].offset;
            }
          else
            final = d[i].status;
        }
    }
  return final;
}

typedef struct
{
  uint8_t want[32];
  size_t calls, found;
} seen_t;

static int
each_seen (void *ctx, const uint8_t *sha)
{
  seen_t *s = ctx;
  s->calls++;
  s->found += memcmp (s->want, sha, 32) == 0;
  return 0;
}

int
main (void)
{
  char root[256];
  snprintf (root, sizeof root, "/tmp/fct_blobstore_%ld", (long)getpid ());
  fct_err_t err;
  fct_err_clear (&err);
  fct_blobstore_t *bs = NULL;
  REQUIRE (fct_blobstore_open (root, 2, 1, &bs, &err) == 0);

  uint8_t *data = pattern (SIZE, 1), sha[32];
  REQUIRE (fct_sha256 (data, SIZE, sha, &err) == 0);
  CHECK (!fct_blobstore_has (bs, sha, NULL));

  /* A whole upload. */
  int status;
  uint64_t offset, next, size;
  char note[256];
  REQUIRE (
      fct_blobstore_put_begin (bs, "peerA", 5, sha, SIZE, &status, &offset, note, sizeof note, &err)
      == 0);
  CHECK (status == FCT_PUT_SEND && offset == 0);
  CHECK (upload (bs, "peerA", sha, data, 0, 2 * CHUNK, &next) == FCT_PUTACK_MORE);
  CHECK (!fct_blobstore_has (bs, sha, NULL)); /* not visible before the end */
  /* Another connection may not interleave. */
  REQUIRE (
      fct_blobstore_put_begin (bs, "peerB", 5, sha, SIZE, &status, &offset, note, sizeof note, &err)
      == 0);
  CHECK (status == FCT_PUT_BUSY && strstr (note, "another connection"));
  /* Out of order: resync, then resume from the partial file. */
  fct_blobstore_put_chunk (bs, "peerA", 5, sha, 5, data + 5, 10, NULL, NULL, 0, &status, &next,
                           note, sizeof note);
  CHECK (status == FCT_PUTACK_RESYNC && next == 2 * CHUNK);
  REQUIRE (
      fct_blobstore_put_begin (bs, "peerA", 5, sha, SIZE, &status, &offset, note, sizeof note, &err)
      == 0);
  CHECK (status == FCT_PUT_SEND && offset == 2 * CHUNK);
  CHECK (upload (bs, "peerA", sha, data, offset, SIZE, &next) == FCT_PUTACK_STORED);
  CHECK (next == SIZE);
  CHECK (fct_blobstore_has (bs, sha, &size) && size == SIZE);
  /* The stored file hashes to its name. */
  char path[4096];
  uint8_t got[32];
  REQUIRE (fct_blobstore_path (bs, sha, path, sizeof path, &err) == 0);
  REQUIRE (fct_sha256_file (path, got, &size, &err) == 0);
  CHECK (memcmp (got, sha, 32) == 0 && size == SIZE);
  /* Already present. */
  REQUIRE (
      fct_blobstore_put_begin (bs, "peerB", 5, sha, SIZE, &status, &offset, note, sizeof note, &err)
      == 0);
  CHECK (status == FCT_PUT_PRESENT);

  /* Reads: exact, short at the end, range, absent. */
  uint8_t *buf = malloc (CHUNK);
  size_t n;
  fct_blobstore_read (bs, sha, 12345, 1000, buf, &n, &size, &status);
  CHECK (status == FCT_CHUNK_OK && n == 1000 && size == SIZE && !memcmp (buf, data + 12345, 1000));
  fct_blobstore_read (bs, sha, SIZE - 7, 1000, buf, &n, &size, &status);
  CHECK (status == FCT_CHUNK_OK && n == 7 && !memcmp (buf, data + SIZE - 7, 7));
  fct_blobstore_read (bs, sha, SIZE + 1, 10, buf, &n, &size, &status);
  CHECK (status == FCT_CHUNK_RANGE && n == 0);
  uint8_t other[32] = { 7 };
  fct_blobstore_read (bs, other, 0, 10, buf, &n, &size, &status);
  CHECK (status == FCT_CHUNK_NOT_FOUND);

  /* Wrong bytes under a name: discarded, never visible. */
  uint8_t *bad = pattern (SIZE, 2), badsha[32];
  memcpy (badsha, sha, 32);
  badsha[0] ^= 1;
  REQUIRE (fct_blobstore_put_begin (bs, "peerC", 5, badsha, SIZE, &status, &offset, note,
                                    sizeof note, &err)
           == 0);
  CHECK (status == FCT_PUT_SEND);
  CHECK (upload (bs, "peerC", badsha, bad, 0, SIZE, &next) == FCT_PUTACK_BAD_HASH);
  CHECK (!fct_blobstore_has (bs, badsha, NULL));
  /* ... and a fresh upload under that name starts at 0 again. */
  REQUIRE (fct_blobstore_put_begin (bs, "peerC", 5, badsha, SIZE, &status, &offset, note,
                                    sizeof note, &err)
           == 0);
  CHECK (status == FCT_PUT_SEND && offset == 0);

  /* A chunk without a session, and the upload limit (2). */
  fct_blobstore_put_chunk (bs, "peerZ", 5, sha, 0, data, 10, NULL, NULL, 0, &status, &next, note,
                           sizeof note);
  CHECK (status == FCT_PUTACK_RESYNC);
  uint8_t s2[32] = { 2 }, s3[32] = { 3 };
  REQUIRE (
      fct_blobstore_put_begin (bs, "peerD", 5, s2, 100, &status, &offset, note, sizeof note, &err)
      == 0);
  CHECK (status == FCT_PUT_SEND);
  REQUIRE (
      fct_blobstore_put_begin (bs, "peerD", 5, s3, 100, &status, &offset, note, sizeof note, &err)
      == 0);
  CHECK (status == FCT_PUT_BUSY && strstr (note, "uploads in progress"));
  fct_blobstore_drop_owner (bs, "peerC", 5);
  REQUIRE (
      fct_blobstore_put_begin (bs, "peerD", 5, s3, 100, &status, &offset, note, sizeof note, &err)
      == 0);
  CHECK (status == FCT_PUT_SEND);

  /* Size 0: only the empty digest. */
  uint8_t empty[32];
  REQUIRE (fct_sha256 (NULL, 0, empty, &err) == 0);
  REQUIRE (
      fct_blobstore_put_begin (bs, "peerE", 5, empty, 0, &status, &offset, note, sizeof note, &err)
      == 0);
  CHECK (status == FCT_PUT_PRESENT && fct_blobstore_has (bs, empty, &size) && size == 0);
  REQUIRE (
      fct_blobstore_put_begin (bs, "peerE", 5, s2, 0, &status, &offset, note, sizeof note, &err)
      == 0);
  CHECK (status == FCT_PUT_REFUSED);

  /* put_bytes: the name is the digest. */
  uint8_t s4[32];
  REQUIRE (fct_blobstore_put_bytes (bs, "hello", 5, s4, &err) == 0);
  fct_blobstore_read (bs, s4, 0, 100, buf, &n, &size, &status);
  CHECK (status == FCT_CHUNK_OK && n == 5 && !memcmp (buf, "hello", 5));
  /* The store keeps the last blob read open: switching blobs back and
   * forth reads each one's bytes and size, never the other's. */
  for (int k = 0; k < 3; k++)
    {
      fct_blobstore_read (bs, sha, 100, 1000, buf, &n, &size, &status);
      CHECK (status == FCT_CHUNK_OK && n == 1000 && size == SIZE
             && !memcmp (buf, data + 100, 1000));
      fct_blobstore_read (bs, s4, 1, 100, buf, &n, &size, &status);
      CHECK (status == FCT_CHUNK_OK && n == 4 && size == 5 && !memcmp (buf, "ello", 4));
    }
  fct_blobstore_read (bs, other, 0, 10, buf, &n, &size, &status);
  CHECK (status == FCT_CHUNK_NOT_FOUND);
  /* The GET pool: one per store, buffers of the first chunk_max asked;
   * a caller that would read more into them gets none (and copies). */
  fct_blobpool_t *rp = fct_blobstore_read_pool (bs, CHUNK);
  CHECK (rp && fct_blobstore_read_pool (bs, CHUNK / 2) == rp);
  CHECK (fct_blobstore_read_pool (bs, 2 * CHUNK) == NULL);
  void *pb = rp ? fct_blobpool_take (rp) : NULL;
  CHECK (pb != NULL);
  if (pb)
    {
      fct_blobstore_read (bs, sha, 0, CHUNK, pb, &n, &size, &status);
      CHECK (status == FCT_CHUNK_OK && n == CHUNK && !memcmp (pb, data, CHUNK));
      fct_blobpool_give (rp, pb);
    }

  fct_blobstore_stats_t st;
  fct_blobstore_stats (bs, &st);
  CHECK (st.stored == 3 && st.bad_hash == 1 && st.resumed == 1);
  fct_blobstore_close (&bs);
  CHECK (bs == NULL);

  /* The ingest threads: an upload alone is written in line but for its
   * last chunk; with others in progress every chunk answers QUEUED.  The
   * descriptor turns readable, the answers carry owner and tag: `more` as
   * bytes reach the disk, then the outcome with the size; the blob is then
   * visible and whole; a bad hash comes the same way; PUT_BEGIN of a blob
   * already stored is PRESENT.  Closing with an upload handed over finishes it
   * (durable) before the threads stop. */
  REQUIRE (fct_blobstore_open (root, 4, 1, &bs, &err) == 0);
  int sfd = -1, sfd2 = -2;
  REQUIRE (fct_blobstore_start_threads (bs, 4, 16 * CHUNK, &sfd, &err) == 0 && sfd >= 0);
  REQUIRE (fct_blobstore_start_threads (bs, 4, 16 * CHUNK, &sfd2, &err) == 0
           && sfd2 == sfd); /* idempotent */
  uint8_t *d4 = pattern (SIZE, 4), sha4[32];
  REQUIRE (fct_sha256 (d4, SIZE, sha4, &err) == 0);
  REQUIRE (fct_blobstore_put_begin (bs, "peerS", 5, sha4, SIZE, &status, &offset, note,
                                    sizeof note, &err)
           == 0);
  CHECK (status == FCT_PUT_SEND && offset == 0);
  for (size_t off = 0; off < SIZE; off += CHUNK)
    {
      size_t len = SIZE - off < CHUNK ? SIZE - off : CHUNK;
      status = -1;
      fct_blobstore_put_chunk (bs, "peerS", 5, sha4, off, d4 + off, len, NULL, NULL, 4242, &status,
                               &next, note, sizeof note);
      /* The only upload in progress: written in line and answered at
       * once, but for the last chunk, which goes to a thread. */
      CHECK ((off + len < SIZE ? status == FCT_PUTACK_MORE : status == FCT_PUTACK_QUEUED)
             && next == off + len);
    }
  fct_blob_done_t out[4];
  CHECK (outcomes (bs, sfd, 4242, 1, "peerS", SIZE, out) == 1);
  CHECK (out[0].status == FCT_PUTACK_STORED && out[0].offset == SIZE
         && !memcmp (out[0].sha, sha4, 32));
  CHECK (fct_blobstore_has (bs, sha4, &size) && size == SIZE);
  fct_blobstore_read (bs, sha4, SIZE - 100, 100, buf, &n, &size, &status);
  CHECK (status == FCT_CHUNK_OK && n == 100 && !memcmp (buf, d4 + SIZE - 100, 100));
  CHECK (fct_blobstore_done (bs, out, 4) == 0); /* nothing more */
  REQUIRE (fct_blobstore_put_begin (bs, "peerT", 5, sha4, SIZE, &status, &offset, note,
                                    sizeof note, &err)
           == 0);
  CHECK (status == FCT_PUT_PRESENT);
  /* Wrong bytes: BAD_HASH through the same answers, offset 0, never visible. */
  uint8_t sha5[32];
  memcpy (sha5, sha4, 32);
  sha5[0] ^= 1;
  REQUIRE (fct_blobstore_put_begin (bs, "peerS", 5, sha5, SIZE, &status, &offset, note,
                                    sizeof note, &err)
           == 0);
  for (size_t off = 0; off < SIZE; off += CHUNK)
    fct_blobstore_put_chunk (bs, "peerS", 5, sha5, off, d4 + off,
                             SIZE - off < CHUNK ? SIZE - off : CHUNK, NULL, NULL, 55, &status,
                             &next, note, sizeof note);
  CHECK (outcomes (bs, sfd, 55, 1, "peerS", SIZE, out) == 1);
  CHECK (out[0].status == FCT_PUTACK_BAD_HASH && out[0].offset == 0
         && strstr (out[0].note, "not to the blob's name"));
  CHECK (!fct_blobstore_has (bs, sha5, NULL));
  /* Four peers' uploads at once (the store's limit of 4), their chunks
   * interleaved as they arrive from four connections: the threads write
   * them side by side; every outcome comes back once, to its owner with its
   * tag, and every blob is visible and whole. */
  {
    uint8_t *dq[4], shaq[4][32];
    char owner[4][8];
    begin_peers (bs, 4, SIZE, 10, dq, shaq, owner);
    interleave (bs, 4, SIZE, dq, shaq, owner, 7000);
    fct_blob_done_t outq[4];
    CHECK (outcomes (bs, sfd, 7000, 4, NULL, SIZE, outq) == 4);
    for (int q = 0; q < 4; q++)
      {
        CHECK (outq[q].status == FCT_PUTACK_STORED && !memcmp (outq[q].sha, shaq[q], 32));
        CHECK (fct_blobstore_has (bs, shaq[q], &size) && size == SIZE);
        fct_blobstore_read (bs, shaq[q], 1000, 100, buf, &n, &size, &status);
        CHECK (status == FCT_CHUNK_OK && n == 100 && !memcmp (buf, dq[q] + 1000, 100));
        free (dq[q]);
      }
  }
  {
    fct_blobstore_stats_t stt;
    fct_blobstore_stats (bs, &stt);
    CHECK (stt.stored == 5 && stt.bad_hash == 1);
  }
  /* Handed over, then closed at once: the threads finish it first. */
  uint8_t *d6 = pattern (SIZE, 6), sha6[32];
  REQUIRE (fct_sha256 (d6, SIZE, sha6, &err) == 0);
  REQUIRE (fct_blobstore_put_begin (bs, "peerS", 5, sha6, SIZE, &status, &offset, note,
                                    sizeof note, &err)
           == 0);
  CHECK (upload (bs, "peerS", sha6, d6, 0, SIZE, &next) == FCT_PUTACK_QUEUED);
  fct_blobstore_close (&bs);
  REQUIRE (fct_blobstore_open (root, 4, 1, &bs, &err) == 0);
  CHECK (fct_blobstore_has (bs, sha6, &size) && size == SIZE);
  fct_blobstore_close (&bs);

  /* Credit, with a window of 4 chunks: a peer that sends a fifth before
   * any answer gets RESYNC at once, and its upload ends once its thread
   * lets go of the chunks queued (skipped or written, never half); until
   * then PUT_BEGIN answers BUSY, after it resumes from the bytes on disk.
   * A lost peer (drop_owner) with a chunk queued: the same, resumed on
   * another connection, which then completes it keeping to its credit.
   * Neither ended upload is ever answered. */
  {
    REQUIRE (fct_blobstore_open (root, 4, 1, &bs, &err) == 0);
    REQUIRE (fct_blobstore_start_threads (bs, 2, 4 * CHUNK, &sfd, &err) == 0);
    size_t big = 6 * CHUNK;
    uint8_t *d7 = pattern (big, 7), sha7[32];
    REQUIRE (fct_sha256 (d7, big, sha7, &err) == 0);
    /* Another upload in progress (idle), so that no chunk is written in line. */
    uint8_t shad[32] = { 0xd };
    REQUIRE (fct_blobstore_put_begin (bs, "peerD", 5, shad, SIZE, &status, &offset, note,
                                      sizeof note, &err)
             == 0);
    CHECK (status == FCT_PUT_SEND);
    REQUIRE (fct_blobstore_put_begin (bs, "peerW", 5, sha7, big, &status, &offset, note,
                                      sizeof note, &err)
             == 0);
    size_t off = 0;
    for (; off < 5 * CHUNK; off += CHUNK)
      {
        fct_blobstore_put_chunk (bs, "peerW", 5, sha7, off, d7 + off, CHUNK, NULL, NULL, 77,
                                 &status, &next, note, sizeof note);
        if (status != FCT_PUTACK_QUEUED)
          break;
      }
    CHECK (off == 4 * CHUNK && status == FCT_PUTACK_RESYNC && strstr (note, "window"));
    uint64_t o1 = resume (bs, sfd, "peerW", sha7, big, 77);
    CHECK (o1 <= 4 * CHUNK && o1 % CHUNK == 0);
    fct_blobstore_put_chunk (bs, "peerW", 5, sha7, o1, d7 + o1, CHUNK, NULL, NULL, 78, &status,
                             &next, note, sizeof note);
    CHECK (status == FCT_PUTACK_QUEUED);
    fct_blobstore_drop_owner (bs, "peerW", 5);
    uint64_t o2 = resume (bs, sfd, "peer0", sha7, big, 78);
    CHECK (o2 == o1 || o2 == o1 + CHUNK);
    CHECK (send_credit (bs, sfd, "peer0", sha7, d7, o2, big, 4 * CHUNK) == FCT_PUTACK_STORED);
    CHECK (fct_blobstore_has (bs, sha7, &size) && size == big);
    fct_blobstore_read (bs, sha7, big - 100, 100, buf, &n, &size, &status);
    CHECK (status == FCT_CHUNK_OK && n == 100 && !memcmp (buf, d7 + big - 100, 100));
    free (d7);
    fct_blobstore_close (&bs);
  }
  /* More uploads than threads (3 on 1): the path where an upload goes
   * back to the ring after FAIR_CHUNKS chunks keeps each one in order, all
   * stored and whole (that they take turns is not timed here). */
  {
    REQUIRE (fct_blobstore_open (root, 4, 1, &bs, &err) == 0);
    REQUIRE (fct_blobstore_start_threads (bs, 1, 16 * CHUNK, &sfd, &err) == 0);
    size_t len3 = 6 * CHUNK;
    uint8_t *d3[3], sha3[3][32];
    char owner[3][8];
    begin_peers (bs, 3, len3, 30, d3, sha3, owner);
    interleave (bs, 3, len3, d3, sha3, owner, 300);
    fct_blob_done_t out3[3];
    CHECK (outcomes (bs, sfd, 300, 3, NULL, len3, out3) == 3);
    for (int q = 0; q < 3; q++)
      {
        CHECK (out3[q].status == FCT_PUTACK_STORED && out3[q].offset == len3);
        CHECK (fct_blobstore_has (bs, sha3[q], &size) && size == len3);
        free (d3[q]);
      }
    fct_blobstore_close (&bs);
  }

  /* A write that fails on a thread (a file size limit: EFBIG, as a full
   * disk gives ENOSPC): the upload's outcome is IO naming the error, sent
   * once the chunks queued after it are skipped; nothing is visible; with
   * the limit lifted, PUT_BEGIN resumes from the bytes written. */
  {
    REQUIRE (fct_blobstore_open (root, 4, 1, &bs, &err) == 0);
    REQUIRE (fct_blobstore_start_threads (bs, 2, 16 * CHUNK, &sfd, &err) == 0);
    uint8_t *d8 = pattern (SIZE, 8), sha8[32], shad[32] = { 0xe };
    REQUIRE (fct_sha256 (d8, SIZE, sha8, &err) == 0);
    REQUIRE (fct_blobstore_put_begin (bs, "peerD", 5, shad, SIZE, &status, &offset, note,
                                      sizeof note, &err)
             == 0); /* another upload in progress: every chunk goes to a thread */
    REQUIRE (fct_blobstore_put_begin (bs, "peer0", 5, sha8, SIZE, &status, &offset, note,
                                      sizeof note, &err)
             == 0);
    struct rlimit old, lim;
    REQUIRE (getrlimit (RLIMIT_FSIZE, &old) == 0);
    lim = old;
    lim.rlim_cur = CHUNK + CHUNK / 2; /* the second chunk fails */
    signal (SIGXFSZ, SIG_IGN);
    REQUIRE (setrlimit (RLIMIT_FSIZE, &lim) == 0);
    for (size_t off = 0; off < SIZE; off += CHUNK)
      {
        fct_blobstore_put_chunk (bs, "peer0", 5, sha8, off, d8 + off,
                                 SIZE - off < CHUNK ? SIZE - off : CHUNK, NULL, NULL, 0, &status,
                                 &next, note, sizeof note);
        CHECK (status == FCT_PUTACK_QUEUED);
      }
    CHECK (outcomes (bs, sfd, 0, 1, "peer0", SIZE, out) == 1);
    REQUIRE (setrlimit (RLIMIT_FSIZE, &old) == 0);
    CHECK (out[0].status == FCT_PUTACK_IO && out[0].offset == 0
           && strstr (out[0].note, "write failed") && strstr (out[0].note, "too large"));
    CHECK (!fct_blobstore_has (bs, sha8, NULL));
    uint64_t o = resume (bs, sfd, "peer0", sha8, SIZE, 0);
    CHECK (o >= CHUNK && o <= CHUNK + CHUNK / 2);
    fct_blobstore_drop_owner (bs, "peerD", 5); /* alone now: in line, the last on a thread */
    CHECK (upload (bs, "peer0", sha8, d8, o, SIZE, &next) == FCT_PUTACK_QUEUED);
    CHECK (outcomes (bs, sfd, 0, 1, "peer0", SIZE, out) == 1);
    CHECK (out[0].status == FCT_PUTACK_STORED && fct_blobstore_has (bs, sha8, &size)
           && size == SIZE);
    fct_blobstore_read (bs, sha8, 0, 100, buf, &n, &size, &status);
    CHECK (status == FCT_CHUNK_OK && n == 100 && !memcmp (buf, d8, 100));
    /* The failure answered only later: another upload ends after the
     * thread failed this one's chunk but before fct_blobstore_done ran, and
     * the next chunk arrives.  It must not be written in line past the
     * failed bytes (that left a hole and answered `more` beyond the bytes
     * on disk): it is queued and skipped, and the answer is io. */
    uint8_t *d9 = pattern (4 * CHUNK, 9), sha9[32];
    REQUIRE (fct_sha256 (d9, 4 * CHUNK, sha9, &err) == 0);
    REQUIRE (fct_blobstore_put_begin (bs, "peerD", 5, shad, SIZE, &status, &offset, note,
                                      sizeof note, &err)
             == 0);
    REQUIRE (fct_blobstore_put_begin (bs, "peer1", 5, sha9, 4 * CHUNK, &status, &offset, note,
                                      sizeof note, &err)
             == 0);
    REQUIRE (setrlimit (RLIMIT_FSIZE, &lim) == 0);
    for (size_t off = 0; off < 2 * CHUNK; off += CHUNK)
      {
        fct_blobstore_put_chunk (bs, "peer1", 5, sha9, off, d9 + off, CHUNK, NULL, NULL, 9, &status,
                                 &next, note, sizeof note);
        CHECK (status == FCT_PUTACK_QUEUED);
      }
    /* Both chunks done on the thread (one wake each), nothing collected. */
    uint64_t wakes = 0;
    for (int64_t until = (int64_t)time (NULL) + 20; wakes < 2 && (int64_t)time (NULL) < until;)
      {
        struct pollfd pfd = { sfd, POLLIN, 0 };
        uint64_t v;
        if (poll (&pfd, 1, 1000) == 1 && read (sfd, &v, sizeof v) == sizeof v)
          wakes += v;
      }
    CHECK (wakes >= 2);
    REQUIRE (setrlimit (RLIMIT_FSIZE, &old) == 0);
    fct_blobstore_drop_owner (bs, "peerD", 5); /* peer1 is alone now */
    fct_blobstore_put_chunk (bs, "peer1", 5, sha9, 2 * CHUNK, d9 + 2 * CHUNK, CHUNK, NULL, NULL, 9,
                             &status, &next, note, sizeof note);
    CHECK (status == FCT_PUTACK_QUEUED);
    CHECK (outcomes (bs, sfd, 9, 1, "peer1", 4 * CHUNK, out) == 1);
    CHECK (out[0].status == FCT_PUTACK_IO);
    char part9[4300], hex9[65];
    fct_proto_hex (sha9, hex9);
    snprintf (part9, sizeof part9, "%s/tmp/%s.part", root, hex9);
    struct stat st9;
    CHECK (stat (part9, &st9) == 0 && st9.st_size == (off_t)(CHUNK + CHUNK / 2));
    free (d9);
    free (d8);
    fct_blobstore_close (&bs);
  }

  REQUIRE (fct_blobstore_open (root, 4, 1, &bs, &err) == 0);

  /* FORGET's removal.  Scope removal (by_upload false): a blob answered
   * present within the grace stays, one only stored stays no longer; the
   * sweep (by_upload true) keeps one stored within the grace too.  A
   * removed blob is then NOT_FOUND, not served from the descriptor kept
   * for the last blob read; removing again finds it absent. */
  fct_blobstore_read (bs, sha6, 0, 10, buf, &n, &size, &status);
  CHECK (status == FCT_CHUNK_OK);
  int outcome;
  uint64_t freed;
  REQUIRE (fct_blobstore_remove (bs, sha6, 3600000, true, &outcome, &freed, &err) == 0);
  CHECK (outcome == FCT_BLOB_RECENT && freed == 0 && fct_blobstore_has (bs, sha6, NULL));
  fct_blobstore_touch (bs, sha6); /* "present" */
  REQUIRE (fct_blobstore_path (bs, sha6, path, sizeof path, &err) == 0);
  struct timespec old[2];
  clock_gettime (CLOCK_REALTIME, &old[0]);
  old[0].tv_sec -= 7200;
  old[1] = old[0];
  REQUIRE (utimensat (AT_FDCWD, path, old, 0) == 0); /* stored two hours ago */
  REQUIRE (fct_blobstore_remove (bs, sha6, 3600000, false, &outcome, &freed, &err) == 0);
  CHECK (outcome == FCT_BLOB_RECENT); /* the present answer */
  REQUIRE (fct_blobstore_remove (bs, sha6, 10, true, &outcome, &freed, &err) == 0);
  CHECK (outcome == FCT_BLOB_RECENT || outcome == FCT_BLOB_REMOVED);
  if (outcome == FCT_BLOB_RECENT) /* the touch was under 10 ms ago */
    {
      fct_h_sleep (20);
      REQUIRE (fct_blobstore_remove (bs, sha6, 10, true, &outcome, &freed, &err) == 0);
    }
  CHECK (outcome == FCT_BLOB_REMOVED && freed == SIZE && !fct_blobstore_has (bs, sha6, NULL));
  fct_blobstore_read (bs, sha6, 0, 10, buf, &n, &size, &status);
  CHECK (status == FCT_CHUNK_NOT_FOUND);
  REQUIRE (fct_blobstore_remove (bs, sha6, 0, true, &outcome, &freed, &err) == 0);
  CHECK (outcome == FCT_BLOB_ABSENT);
  /* Stored just now, never answered present: the scope removal takes it. */
  uint8_t fresh[32];
  REQUIRE (fct_blobstore_put_bytes (bs, "fresh", 5, fresh, &err) == 0);
  REQUIRE (fct_blobstore_remove (bs, fresh, 3600000, false, &outcome, &freed, &err) == 0);
  CHECK (outcome == FCT_BLOB_REMOVED && freed == 5);
  /* A present answer survives the table's growth (5000 more answers). */
  uint8_t kept[32];
  REQUIRE (fct_blobstore_put_bytes (bs, "kept", 4, kept, &err) == 0);
  fct_blobstore_touch (bs, kept);
  for (int k = 0; k < 5000; k++)
    {
      uint8_t t[32] = { 0 };
      memcpy (t, &k, sizeof k);
      t[31] = 0x77;
      fct_blobstore_touch (bs, t);
    }
  REQUIRE (fct_blobstore_remove (bs, kept, 3600000, false, &outcome, &freed, &err) == 0);
  CHECK (outcome == FCT_BLOB_RECENT && fct_blobstore_has (bs, kept, NULL));
  /* each: the blobs of one objects/ folder, other names skipped. */
  char stray[4200];
  snprintf (stray, sizeof stray, "%s/objects/%02x/not-a-blob", root, sha[0]);
  FILE *sf = fopen (stray, "w");
  REQUIRE (sf && fclose (sf) == 0);
  seen_t seen = { 0 };
  memcpy (seen.want, sha, 32);
  REQUIRE (fct_blobstore_each (bs, sha[0], each_seen, &seen, &err) == 0);
  CHECK (seen.calls >= 1 && seen.found == 1);
  size_t all = 0;
  for (int k = 0; k < 256; k++)
    {
      seen_t per = { 0 };
      REQUIRE (fct_blobstore_each (bs, k, each_seen, &per, &err) == 0);
      all += per.calls;
    }
  /* Against a count of the 64-hex-digit files under objects/. */
  size_t files = 0;
  char odir[4200];
  snprintf (odir, sizeof odir, "%s/objects", root);
  DIR *top = opendir (odir);
  REQUIRE (top);
  struct dirent *d;
  while ((d = readdir (top)))
    {
      if (d->d_name[0] == '.')
        continue;
      char sub[4600];
      snprintf (sub, sizeof sub, "%.4200s/%.255s", odir, d->d_name);
      DIR *in = opendir (sub);
      struct dirent *f;
      while (in && (f = readdir (in)))
        files += strlen (f->d_name) == 64 && strspn (f->d_name, "0123456789abcdef") == 64;
      if (in)
        closedir (in);
    }
  closedir (top);
  CHECK_MSG (all == files && files >= 5, "each found %zu blobs, objects/ holds %zu", all, files);
  fct_blobstore_close (&bs);
  free (d4);
  free (d6);
  free (buf);
  free (data);
  free (bad);
  fct_rm_rf (root, &err);
  return fct_check_done ();
}
