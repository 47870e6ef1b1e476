/* blobclient.c: chunked blob upload/download with byte credit, and the
 * worker's LRU blob cache (facture/blobclient.h).
 *
 * Upload, per docs/protocol.md §3:
 *   PUT_BEGIN(req, sha, size) -> PUT_STATE(send, offset, window, chunk_max)
 *   PUT_CHUNK(req, sha, offset, data) ... while unacked + chunk <= window
 *   <- PUT_ACK(more, offset) frees credit; PUT_ACK(stored) ends it.
 * A resync or a lost reply restarts from PUT_BEGIN under a new req, so
 * that acknowledgements of the abandoned attempt are told apart and
 * dropped.  bad_hash restarts once from the coordinator's offset (the file
 * may have been read while it was being copied in); a second one is an
 * error.
 *
 * Download: GET(req, sha, offset, length) while requested-but-unanswered
 * <= window; CHUNK replies come back in order on the one connection
 * (DEALER -> ROUTER -> DEALER keeps order, and the coordinator answers in
 * order), so the hash is computed as the bytes arrive and no re-read is
 * needed.  A reply out of order is a protocol error.
 *
 * A download that fails for want of the coordinator keeps path.part; the
 * next try hashes it again and asks only for the rest (GET names its
 * offset; the coordinator keeps no per-download state).
 *
 * Costs, per byte (measured with perf in tests/bench/farm, docs/farm.md):
 * an upload reads (pread or memcpy) into a pooled buffer that libzmq sends
 * as it is; a download is received by libzmq into a malloc of the chunk
 * (kept from page faults by fct_blob_tune_malloc), written to the file in
 * 64 KiB pieces and hashed.  Memory: window / chunk + 2 pooled chunk
 * buffers per client.  Typical: 1 MiB chunks, 16 MiB window.
 */
#include "facture/blobclient.h"

#include <assert.h>
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <malloc.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>
#include <zmq.h>

#include "facture/curve.h"
#include "facture/fs.h"
#include "facture/sha256.h"

#define MAX_RESTARTS 5
/* window_max / chunk_min + 2 (256 MiB of 4 KiB chunks): a pointer each. */
#define POOL_BUFS_MAX ((FCT_PROTO_WINDOW_MAX / FCT_PROTO_CHUNK_MIN) + 2u)

/* --- the pool of chunk buffers lent to libzmq --- */

struct fct_blobpool
{
  pthread_mutex_t lock;
  size_t buf_bytes;
  unsigned max, allocated, nfree;
  unsigned refs; /* 1 for the owner until destroy, + 1 per buffer held by libzmq */
  void **free_list, **all;
};

int
fct_blobpool_new (size_t buf_bytes, unsigned max_bufs, fct_blobpool_t **out, fct_err_t *err)
{
  *out = NULL;
  if (buf_bytes == 0 || buf_bytes > FCT_PROTO_CHUNK_MAX || max_bufs == 0
      || max_bufs > POOL_BUFS_MAX)
    return fct_err_set (err, FCT_EINVAL,
                        "blob pool of %u buffers of %zu bytes: must be 1..%u of 1..%u bytes",
                        max_bufs, buf_bytes, POOL_BUFS_MAX, FCT_PROTO_CHUNK_MAX);
  fct_blobpool_t *p = calloc (1, sizeof *p);
  if (p)
    {
      p->free_list = calloc (max_bufs, sizeof *p->free_list);
      p->all = calloc (max_bufs, sizeof *p->all);
    }
  if (!p || !p->free_list || !p->all)
    {
      if (p)
        {
          free (p->free_list);
          free (p->all);
        }
      free (p);
      return fct_err_set (err, FCT_ENOMEM, "no memory for a blob buffer pool");
    }
  pthread_mutex_init (&p->lock, NULL);
  p->buf_bytes = buf_bytes;
  p->max = max_bufs;
  p->refs = 1;
  *out = p;
  return 0;
}

static void
pool_free_all (fct_blobpool_t *p)
{
  for (unsigned i = 0; i < p->allocated; i++)
    free (p->all[i]);
  free (p->all);
  free (p->free_list);
  pthread_mutex_destroy (&p->lock);
  free (p);
}

void *
fct_blobpool_take (fct_blobpool_t *p)
{
  void *b = NULL;
  pthread_mutex_lock (&p->lock);
  if (p->nfree)
    b = p->free_list[--p->nfree];
  else if (p->allocated < p->max && (b = malloc (p->buf_bytes)))
    p->all[p->allocated++] = b;
  pthread_mutex_unlock (&p->lock);
  return b;
}

void
fct_blobpool_give (fct_blobpool_t *p, void *buf)
{
  pthread_mutex_lock (&p->lock);
  assert (p->nfree < p->allocated);
  p->free_list[p->nfree++] = buf;
  pthread_mutex_unlock (&p->lock);
}

/* libzmq's free callback (its I/O thread, or ours when a send fails). */
static void
pool_release (void *data, void *hint)
{
  fct_blobpool_t *p = hint;
  pthread_mutex_lock (&p->lock);
  assert (p->nfree < p->allocated && p->refs >= 1);
  p->free_list[p->nfree++] = data;
  bool last = --p->refs == 0;
  pthread_mutex_unlock (&p->lock);
  if (last)
    pool_free_all (p);
}

int
fct_blobpool_send (fct_blobpool_t *p, void *sock, const fct_peer_t *peer, const fct_msg_t *m,
                   int zmq_flags, fct_err_t *err)
{
  pthread_mutex_lock (&p->lock);
  p->refs++;
  pthread_mutex_unlock (&p->lock);
  return fct_proto_send_zc (sock, peer, m, zmq_flags, pool_release, p, err);
}

unsigned
fct_blobpool_allocated (fct_blobpool_t *p)
{
  pthread_mutex_lock (&p->lock);
  unsigned n = p->allocated;
  pthread_mutex_unlock (&p->lock);
  return n;
}

void
fct_blobpool_destroy (fct_blobpool_t **pp)
{
  if (!pp || !*pp)
    return;
  fct_blobpool_t *p = *pp;
  *pp = NULL;
  pthread_mutex_lock (&p->lock);
  bool last = --p->refs == 0;
  pthread_mutex_unlock (&p->lock);
  if (last)
    pool_free_all (p);
}

struct fct_blobclient
{
  void *sock;
  uint32_t chunk, window;
  int timeout_ms;
  uint64_t req;
  fct_blobclient_stats_t st;
  fct_blobpool_t *pool; /* window / chunk + 2 chunk buffers, sent without a copy */
  uint8_t *buf;         /* one chunk, only when the pool runs dry (allocated then) */
  bool no_fsync;
};

static void
tune_malloc_once (void)
{
  mallopt (M_MMAP_THRESHOLD, (int)(FCT_PROTO_CHUNK_MAX + (64u << 10)));
  mallopt (M_TRIM_THRESHOLD, (int)(2 * FCT_BLOB_WINDOW_DEFAULT));
}

void
fct_blob_tune_malloc (void)
{
  /* Once per process: job threads open links concurrently, and mallopt
   * writes glibc's parameters without a lock other threads' mallocs take. */
  static pthread_once_t once = PTHREAD_ONCE_INIT;
  pthread_once (&once, tune_malloc_once);
}

int
fct_blobclient_new (void *sock, const fct_blobclient_opts_t *opts, fct_blobclient_t **out,
                    fct_err_t *err)
{
  *out = NULL;
  fct_blob_tune_malloc ();
  fct_blobclient_t *bc = calloc (1, sizeof *bc);
  if (!bc)
    return fct_err_set (err, FCT_ENOMEM, "no memory for the blob client");
  bc->sock = sock;
  bc->chunk = opts && opts->chunk ? opts->chunk : FCT_BLOB_CHUNK_DEFAULT;
  bc->window = opts && opts->window ? opts->window : FCT_BLOB_WINDOW_DEFAULT;
  bc->timeout_ms = opts && opts->timeout_ms > 0 ? opts->timeout_ms : FCT_BLOB_TIMEOUT_DEFAULT;
  bc->req = opts && opts->first_req ? opts->first_req : 1;
  bc->no_fsync = opts && opts->no_fsync;
  uint32_t chunk = bc->chunk, window = bc->window;
  if (chunk < FCT_PROTO_CHUNK_MIN || chunk > FCT_PROTO_CHUNK_MAX)
    {
      free (bc);
      return fct_err_set (err, FCT_EINVAL, "blob chunk %" PRIu32 " bytes: must be %u..%u", chunk,
                          FCT_PROTO_CHUNK_MIN, FCT_PROTO_CHUNK_MAX);
    }
  if (window < chunk || window > FCT_PROTO_WINDOW_MAX)
    {
      free (bc);
      return fct_err_set (err, FCT_EINVAL, "blob window %" PRIu32 " bytes: must be chunk..%u",
                          window, FCT_PROTO_WINDOW_MAX);
    }
  /* The window's worth of chunks, plus two: libzmq may still hold the
   * last chunk written when the acknowledgement that frees credit comes. */
  if (fct_blobpool_new (bc->chunk, bc->window / bc->chunk + 2, &bc->pool, err) != 0)
    {
      free (bc);
      return -1;
    }
  *out = bc;
  return 0;
}

void
fct_blobclient_set_socket (fct_blobclient_t *bc, void *sock)
{
  bc->sock = sock;
}

void
fct_blobclient_limit (fct_blobclient_t *bc, uint32_t chunk_max, uint32_t window)
{
  if (chunk_max >= FCT_PROTO_CHUNK_MIN && chunk_max < bc->chunk)
    bc->chunk = chunk_max;
  if (window >= bc->chunk && window < bc->window)
    bc->window = window;
  if (bc->window < bc->chunk)
    bc->window = bc->chunk;
}

void
fct_blobclient_stats (const fct_blobclient_t *bc, fct_blobclient_stats_t *stats)
{
  *stats = bc->st;
}

void
fct_blobclient_destroy (fct_blobclient_t **bc_p)
{
  if (!bc_p || !*bc_p)
    return;
  free ((*bc_p)->buf);
  fct_blobpool_destroy (&(*bc_p)->pool);
  free (*bc_p);
  *bc_p = NULL;
}

static int64_t
now_ms (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* Sends m, waiting up to the timeout for the socket to take it (a DEALER
 * with ZMQ_IMMEDIATE has nowhere to queue while disconnected). */
static int
send_msg (fct_blobclient_t *bc, const fct_msg_t *m, fct_err_t *err)
{
  int64_t deadline = now_ms () + bc->timeout_ms;
  for (;;)
    {
      fct_err_t e2;
      fct_err_clear (&e2);
      if (fct_proto_send (bc->sock, NULL, m, ZMQ_DONTWAIT, &e2) == 0)
        return 0;
      if (zmq_errno () != EAGAIN)
        return fct_err_set (err, FCT_ECONN, "%s", e2.msg);
      int64_t left = deadline - now_ms ();
      if (left <= 0)
        return fct_err_set (err, FCT_ECONN,
                            "coordinator not reachable: could not send %s within "
                            "%d ms; check that it runs and the endpoint",
                            fct_proto_cmd_name (m->cmd), bc->timeout_ms);
      zmq_pollitem_t it = { bc->sock, 0, ZMQ_POLLOUT, 0 };
      zmq_poll (&it, 1, (long)(left < 100 ? left : 100));
    }
}

/* Waits for a `want` message with this req (and blob, when sha is given).
 * Drops and counts anything else.  Silence for the timeout is FCT_ECONN. */
static int
recv_match (fct_blobclient_t *bc, fct_cmd_t want, uint64_t req, const uint8_t *sha, fct_msg_t *m,
            fct_err_t *err)
{
  int64_t deadline = now_ms () + bc->timeout_ms;
  for (;;)
    {
      int64_t left = deadline - now_ms ();
      if (left <= 0)
        return fct_err_set (err, FCT_ECONN,
                            "coordinator silent for %d ms while waiting for %s; "
                            "reconnect and retry",
                            bc->timeout_ms, fct_proto_cmd_name (want));
      zmq_pollitem_t it = { bc->sock, 0, ZMQ_POLLIN, 0 };
      int rc = zmq_poll (&it, 1, (long)left);
      if (rc < 0 && zmq_errno () == EINTR)
        continue;
      if (rc < 0)
        return fct_err_set (err, FCT_ECONN, "zmq_poll: %s", zmq_strerror (zmq_errno ()));
      if (rc == 0)
        continue;
      fct_err_t e2;
      fct_err_clear (&e2);
      fct_proto_reason_t reason = FCT_BAD_NONE;
      rc = fct_proto_recv (bc->sock, NULL, m, ZMQ_DONTWAIT, &reason, &e2);
      if (rc == 1)
        continue;
      if (rc < 0)
        {
          if (e2.code == FCT_EPROTO)
            {
              bc->st.dropped++;
              continue;
            }
          return fct_err_set (err, FCT_ECONN, "%s", e2.msg);
        }
      deadline = now_ms () + bc->timeout_ms; /* any message shows the peer alive */
      if (m->cmd == FCT_CMD_DISCONNECT)
        {
          fct_err_set (err, FCT_ECONN, "coordinator disconnected us: %s", m->text);
          fct_msg_clear (m);
          return -1;
        }
      if (m->cmd == want && m->req == req && (!sha || memcmp (m->sha, sha, FCT_SHA_LEN) == 0))
        return 0;
      bc->st.dropped++;
      fct_msg_clear (m);
    }
}

int
fct_blob_have (fct_blobclient_t *bc, const uint8_t (*shas)[FCT_SHA_LEN], size_t n, uint8_t *present,
               fct_err_t *err)
{
  if (n == 0 || n > FCT_PROTO_HASHES_MAX)
    return fct_err_set (err, FCT_EINVAL, "BLOB_HAVE of %zu blobs: must be 1..%d", n,
                        FCT_PROTO_HASHES_MAX);
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_BLOB_HAVE);
  m.req = bc->req++;
  m.hashes = (uint8_t (*)[FCT_SHA_LEN])shas;
  m.nhashes = n;
  uint64_t req = m.req;
  if (send_msg (bc, &m, err) != 0)
    return -1;
  fct_msg_init (&m, FCT_CMD_NONE);
  if (recv_match (bc, FCT_CMD_BLOB_HAVE_REP, req, NULL, &m, err) != 0)
    return -1;
  int rc = 0;
  if (m.npresent != n)
    rc = fct_err_set (err, FCT_EPROTO, "BLOB_HAVE_REP lists %zu blobs for the %zu asked",
                      m.npresent, n);
  else
    for (size_t i = 0; i < n; i++)
      present[i] = m.present[i] ? 1 : 0;
  fct_msg_clear (&m);
  return rc;
}

int
fct_blob_request (fct_blobclient_t *bc, fct_msg_t *request, fct_msg_t *reply, fct_err_t *err)
{
  request->req = bc->req++;
  if (send_msg (bc, request, err) != 0)
    return -1;
  fct_msg_init (reply, FCT_CMD_NONE);
  return recv_match (bc, FCT_CMD_REPLY, request->req, NULL, reply, err);
}

/* Where upload bytes come from. */
typedef struct
{
  int fd;
  const uint8_t *mem;
  uint64_t size;
  const char *what; /* for messages */
} source_t;

/* Copies n bytes at off of the source into dst. */
static int
source_read (const source_t *src, uint64_t off, uint32_t n, uint8_t *dst, fct_err_t *err)
{
  if (src->mem)
    {
      memcpy (dst, src->mem + off, n);
      return 0;
    }
  size_t got = 0;
  while (got < n)
    {
      ssize_t r = pread (src->fd, dst + got, n - got, (off_t)(off + got));
      if (r < 0 && errno == EINTR)
        continue;
      if (r < 0)
        return fct_err_errno (err, errno, "%s: read at offset %" PRIu64, src->what, off + got);
      if (r == 0)
        return fct_err_set (err, FCT_EIO,
                            "%s: file shrank while being uploaded (at %" PRIu64 " of %" PRIu64
                            " bytes); do not modify captures in place",
                            src->what, off + got, src->size);
      got += (size_t)r;
    }
  return 0;
}

/* Sends PUT_CHUNK *m with the n source bytes at off: read straight into a
 * pooled buffer that libzmq sends without a copy; when the pool is dry
 * (libzmq still holds them all), through the copying send.  Waits for the
 * socket like send_msg. */
static int
send_chunk (fct_blobclient_t *bc, fct_msg_t *m, const source_t *src, uint64_t off, uint32_t n,
            fct_err_t *err)
{
  int64_t deadline = now_ms () + bc->timeout_ms;
  for (;;)
    {
      uint8_t *pb = fct_blobpool_take (bc->pool);
      if (!pb)
        {
          if (src->mem)
            m->data = src->mem + off;
          else
            {
              if (!bc->buf && !(bc->buf = malloc (bc->chunk)))
                return fct_err_set (err, FCT_ENOMEM, "no memory for a %" PRIu32 "-byte chunk",
                                    bc->chunk);
              if (source_read (src, off, n, bc->buf, err) != 0)
                return -1;
              m->data = bc->buf;
            }
          m->data_len = n;
          return send_msg (bc, m, err);
        }
      if (source_read (src, off, n, pb, err) != 0)
        {
          fct_blobpool_give (bc->pool, pb);
          return -1;
        }
      m->data = pb;
      m->data_len = n;
      fct_err_t e2;
      fct_err_clear (&e2);
      if (fct_blobpool_send (bc->pool, bc->sock, NULL, m, ZMQ_DONTWAIT, &e2) == 0)
        return 0;
      if (zmq_errno () != EAGAIN)
        return fct_err_set (err, FCT_ECONN, "%s", e2.msg);
      int64_t left = deadline - now_ms ();
      if (left <= 0)
        return fct_err_set (err, FCT_ECONN,
                            "coordinator not reachable: could not send PUT_CHUNK within "
                            "%d ms; check that it runs and the endpoint",
                            bc->timeout_ms);
      zmq_pollitem_t it = { bc->sock, 0, ZMQ_POLLOUT, 0 };
      zmq_poll (&it, 1, (long)(left < 100 ? left : 100));
    }
}

static int
put (fct_blobclient_t *bc, const source_t *src, const uint8_t sha[FCT_SHA_LEN], bool *was_present,
     fct_err_t *err)
{
  int restarts = 0, bad_hashes = 0;
  char hex[2 * FCT_SHA_LEN + 1];
  fct_proto_hex (sha, hex);
  if (was_present)
    *was_present = false;
  for (;;)
    {
      fct_msg_t m;
      fct_msg_init (&m, FCT_CMD_PUT_BEGIN);
      uint64_t req = bc->req++;
      m.req = req;
      memcpy (m.sha, sha, FCT_SHA_LEN);
      m.size = src->size;
      if (send_msg (bc, &m, err) != 0)
        return -1;
      if (recv_match (bc, FCT_CMD_PUT_STATE, req, sha, &m, err) != 0)
        return -1;
      if (m.status == FCT_PUT_PRESENT)
        {
          fct_msg_clear (&m);
          bc->st.uploads_present++;
          if (was_present)
            *was_present = true;
          return 0;
        }
      if (m.status != FCT_PUT_SEND)
        {
          /* busy passes (the farm link tries again after a while); a
           * refusal stands. */
          fct_err_set (err, m.status == FCT_PUT_BUSY ? FCT_EBUSY : FCT_EIO,
                       "%s: the coordinator %s the upload: %s", src->what,
                       m.status == FCT_PUT_BUSY ? "cannot take" : "refused", m.text);
          fct_msg_clear (&m);
          return -1;
        }
      uint64_t sent = m.offset, acked = m.offset;
      uint32_t chunk = bc->chunk, window = bc->window;
      if (m.chunk_max >= FCT_PROTO_CHUNK_MIN && m.chunk_max < chunk)
        chunk = m.chunk_max;
      if (m.window >= chunk && m.window < window)
        window = m.window;
      if (window < chunk)
        window = chunk;
      fct_msg_clear (&m);
      if (sent > src->size)
        return fct_err_set (err, FCT_EPROTO,
                            "PUT_STATE offset %" PRIu64 " beyond the %" PRIu64 "-byte blob %s",
                            sent, src->size, hex);
      bool restart = false;
      while (!restart)
        {
          while (sent < src->size && sent - acked < window)
            {
              uint64_t left = src->size - sent;
              uint32_t n = left < chunk ? (uint32_t)left : chunk;
              if (sent - acked + n > window && sent > acked)
                break;
              fct_msg_init (&m, FCT_CMD_PUT_CHUNK);
              m.req = req;
              memcpy (m.sha, sha, FCT_SHA_LEN);
              m.offset = sent;
              if (send_chunk (bc, &m, src, sent, n, err) != 0)
                return -1;
              sent += n;
              bc->st.bytes_sent += n;
            }
          fct_msg_init (&m, FCT_CMD_NONE);
          if (recv_match (bc, FCT_CMD_PUT_ACK, req, sha, &m, err) != 0)
            return -1;
          uint8_t status = (uint8_t)m.status;
          uint64_t off = m.offset;
          char note[256];
          snprintf (note, sizeof note, "%.200s", m.text);
          fct_msg_clear (&m);
          switch (status)
            {
            case FCT_PUTACK_MORE:
              if (off > sent)
                return fct_err_set (err, FCT_EPROTO,
                                    "PUT_ACK offset %" PRIu64 " beyond the %" PRIu64 " bytes sent",
                                    off, sent);
              if (off > acked)
                acked = off;
              break;
            case FCT_PUTACK_STORED: bc->st.uploads++; return 0;
            case FCT_PUTACK_BAD_HASH:
              bc->st.bad_hash++;
              if (++bad_hashes > 1)
                return fct_err_set (err, FCT_EIO,
                                    "%s: the bytes sent did not hash to %s twice; "
                                    "the file changes while it is read",
                                    src->what, hex);
              restart = true;
              break;
            case FCT_PUTACK_RESYNC:
              bc->st.resyncs++;
              restart = true;
              break;
            default:
              return fct_err_set (err, FCT_EIO, "%s: the coordinator could not store blob %s: %s",
                                  src->what, hex, note);
            }
        }
      if (++restarts > MAX_RESTARTS)
        return fct_err_set (err, FCT_ECONN, "%s: upload of %s restarted %d times; giving up",
                            src->what, hex, MAX_RESTARTS);
    }
}

int
fct_blob_put_mem (fct_blobclient_t *bc, const void *data, size_t len, const uint8_t *sha,
                  uint8_t out_sha[FCT_SHA_LEN], bool *was_present, fct_err_t *err)
{
  uint8_t digest[FCT_SHA_LEN];
  if (!sha)
    {
      if (fct_sha256 (data, len, digest, err) != 0)
        return -1;
      sha = digest;
    }
  if (out_sha)
    memcpy (out_sha, sha, FCT_SHA_LEN);
  if (len > FCT_PROTO_BLOB_MAX)
    return fct_err_set (err, FCT_ERANGE, "blob of %zu bytes: more than the 64 GiB accepted", len);
  source_t src = { -1, data, len, "memory blob" };
  return put (bc, &src, sha, was_present, err);
}

int
fct_blob_put_file (fct_blobclient_t *bc, const char *path, const uint8_t *sha,
                   uint8_t out_sha[FCT_SHA_LEN], bool *was_present, fct_err_t *err)
{
  uint8_t digest[FCT_SHA_LEN];
  if (!sha)
    {
      if (fct_sha256_file (path, digest, NULL, err) != 0)
        return -1;
      sha = digest;
    }
  if (out_sha)
    memcpy (out_sha, sha, FCT_SHA_LEN);
  int fd = open (path, O_RDONLY | O_CLOEXEC);
  if (fd < 0)
    return fct_err_errno (err, errno, "%s: cannot open", path);
  struct stat st;
  if (fstat (fd, &st) != 0 || !S_ISREG (st.st_mode))
    {
      close (fd);
      return fct_err_set (err, FCT_EINVAL, "%s: not a regular file", path);
    }
  if ((uint64_t)st.st_size > FCT_PROTO_BLOB_MAX)
    {
      close (fd);
      return fct_err_set (err, FCT_ERANGE, "%s: %lld bytes, more than the 64 GiB accepted", path,
                          (long long)st.st_size);
    }
  source_t src = { fd, NULL, (uint64_t)st.st_size, path };
  int rc = put (bc, &src, sha, was_present, err);
  close (fd);
  return rc;
}

/* Where download bytes go. */
typedef struct
{
  int fd;
  uint8_t *mem;
  const char *what;
} sink_t;

static int
get (fct_blobclient_t *bc, const uint8_t sha[FCT_SHA_LEN], uint64_t size, const sink_t *sink,
     uint64_t start, fct_sha256_t *h, fct_err_t *err)
{
  char hex[2 * FCT_SHA_LEN + 1];
  fct_proto_hex (sha, hex);
  uint64_t req = bc->req++, asked = start, got = start;
  int rc = 0;
  /* The first GET goes alone: a coordinator whose chunk_max is below ours
   * answers it short (docs/protocol.md, Changes 07:55), and every later
   * request then uses its size, so the pipelined offsets stay contiguous. */
  bool probing = true;
  while (got < size && rc == 0)
    {
      while (asked < size && asked - got < bc->window && !(probing && asked > start))
        {
          uint64_t left = size - asked;
          uint32_t n = left < bc->chunk ? (uint32_t)left : bc->chunk;
          if (asked - got + n > bc->window && asked > got)
            break;
          fct_msg_t m;
          fct_msg_init (&m, FCT_CMD_GET);
          m.req = req;
          memcpy (m.sha, sha, FCT_SHA_LEN);
          m.offset = asked;
          m.length = n;
          if (send_msg (bc, &m, err) != 0)
            {
              rc = -1;
              break;
            }
          asked += n;
        }
      if (rc)
        break;
      fct_msg_t m;
      fct_msg_init (&m, FCT_CMD_NONE);
      if (recv_match (bc, FCT_CMD_CHUNK, req, sha, &m, err) != 0)
        {
          rc = -1;
          break;
        }
      uint64_t left = size - got;
      uint64_t expect = left < bc->chunk ? left : bc->chunk;
      if (probing && m.status == FCT_CHUNK_OK && m.offset == start && m.data_len > 0
          && m.data_len < expect)
        {
          bc->chunk = (uint32_t)m.data_len; /* the coordinator's chunk_max */
          expect = m.data_len;
          asked = start + m.data_len;
        }
      probing = false;
      if (m.status == FCT_CHUNK_NOT_FOUND)
        rc = fct_err_set (err, FCT_ENOENT,
                          "blob %s is not in the coordinator's store; upload "
                          "it again (resubmit the capture)",
                          hex);
      else if (m.status != FCT_CHUNK_OK)
        rc = fct_err_set (err, FCT_EIO,
                          "blob %s: the coordinator answered CHUNK status %u at "
                          "offset %" PRIu64,
                          hex, (unsigned)m.status, m.offset);
      else if (m.size != size)
        rc = fct_err_set (err, FCT_EFORMAT,
                          "blob %s: the store holds %" PRIu64 " bytes, the "
                          "manifest says %" PRIu64,
                          hex, m.size, size);
      else if (m.offset != got || m.data_len != expect)
        rc = fct_err_set (err, FCT_EPROTO,
                          "blob %s: CHUNK at %" PRIu64 " of %zu bytes, "
                          "expected %" PRIu64 " bytes at %" PRIu64,
                          hex, m.offset, m.data_len, expect, got);
      else
        {
          if (sink->mem)
            memcpy (sink->mem + got, m.data, m.data_len);
          else
            rc = fct_write_full (sink->fd, m.data, m.data_len, (long long)got, FCT_BLOB_WRITE_PIECE,
                                 sink->what, err);
          if (rc == 0 && fct_sha256_update (h, m.data, m.data_len, err) != 0)
            rc = -1;
          got += m.data_len;
          bc->st.bytes_received += m.data_len;
        }
      fct_msg_clear (&m);
    }
  uint8_t digest[FCT_SHA_LEN];
  if (rc == 0 && fct_sha256_final (h, digest, err) != 0)
    rc = -1;
  if (rc == 0 && memcmp (digest, sha, FCT_SHA_LEN) != 0)
    {
      bc->st.bad_hash++;
      char got_hex[2 * FCT_SHA_LEN + 1];
      fct_proto_hex (digest, got_hex);
      rc = fct_err_set (err, FCT_EFORMAT, "blob %s: the bytes received hash to %s; discarded", hex,
                        got_hex);
    }
  if (rc == 0)
    bc->st.downloads++;
  return rc;
}

int
fct_blob_get_mem (fct_blobclient_t *bc, const uint8_t sha[FCT_SHA_LEN], uint64_t size, void *buf,
                  fct_err_t *err)
{
  if (size > FCT_PROTO_BLOB_MAX)
    return fct_err_set (err, FCT_ERANGE, "blob: size %" PRIu64 " beyond 64 GiB", size);
  fct_sha256_t *h = NULL;
  if (fct_sha256_new (&h, err) != 0)
    return -1;
  sink_t sink = { -1, buf, "memory" };
  int rc = get (bc, sha, size, &sink, 0, h, err);
  fct_sha256_destroy (&h);
  return rc;
}

/* Hashes the `have` bytes an interrupted download left in fd into h. */
static int
rehash_part (fct_blobclient_t *bc, int fd, uint64_t have, fct_sha256_t *h, const char *what,
             fct_err_t *err)
{
  uint8_t *b = fct_blobpool_take (bc->pool);
  if (!b)
    return fct_err_set (err, FCT_ENOMEM, "%s: no buffer to re-read the partial download", what);
  size_t cap = bc->chunk;
  int rc = 0;
  for (uint64_t off = 0; off < have && rc == 0;)
    {
      size_t want = have - off < cap ? (size_t)(have - off) : cap;
      ssize_t r = pread (fd, b, want, (off_t)off);
      if (r < 0 && errno == EINTR)
        continue;
      if (r <= 0)
        rc = fct_err_errno (err, r < 0 ? errno : EIO, "%s: re-read of the partial download", what);
      else if (fct_sha256_update (h, b, (size_t)r, err) != 0)
        rc = -1;
      else
        off += (uint64_t)r;
    }
  fct_blobpool_give (bc->pool, b);
  return rc;
}

int
fct_blob_get_file (fct_blobclient_t *bc, const uint8_t sha[FCT_SHA_LEN], uint64_t size,
                   const char *path, fct_err_t *err)
{
  /* The restart and the clean-up below decide on the error's code, so
   * one is kept even when the caller passes none. */
  fct_err_t local;
  if (!err)
    {
      fct_err_clear (&local);
      err = &local;
    }
  char part[FCT_PATH_MAX + 8];
  if (snprintf (part, sizeof part, "%s.part", path) >= (int)sizeof part)
    return fct_err_set (err, FCT_ERANGE, "%s: path too long", path);
  if (size > FCT_PROTO_BLOB_MAX)
    return fct_err_set (err, FCT_ERANGE, "%s: size %" PRIu64 " beyond 64 GiB", path, size);
  int fd = open (part, O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0)
    return fct_err_errno (err, errno, "%s: cannot create", part);
  /* Resume: what an interrupted try left in path.part came in order from
   * the store (each CHUNK's offset checked), so the download continues at
   * its end, after hashing it again; the digest of the whole blob is still
   * what decides.  A part longer than the blob is garbage: start over. */
  fct_sha256_t *h = NULL;
  struct stat st;
  uint64_t have = 0;
  int rc = fct_sha256_new (&h, err);
  if (rc == 0 && fstat (fd, &st) != 0)
    rc = fct_err_errno (err, errno, "%s: stat", part);
  if (rc == 0)
    have = (uint64_t)st.st_size;
  if (rc == 0 && have > size)
    {
      have = 0;
      if (ftruncate (fd, 0) != 0)
        rc = fct_err_errno (err, errno, "%s: truncate", part);
    }
  if (rc == 0 && have > 0)
    {
      rc = rehash_part (bc, fd, have, h, part, err);
      if (rc == 0)
        bc->st.resumed_bytes += have;
    }
  sink_t sink = { fd, NULL, part };
  if (rc == 0)
    rc = get (bc, sha, size, &sink, have, h, err);
  if (rc != 0 && have > 0 && err->code == FCT_EFORMAT)
    {
      /* The part was not a prefix of this blob (left by another download
       * to the same path): once more from 0. */
      fct_sha256_destroy (&h);
      fct_err_clear (err);
      rc = fct_sha256_new (&h, err);
      if (rc == 0 && ftruncate (fd, 0) != 0)
        rc = fct_err_errno (err, errno, "%s: truncate", part);
      if (rc == 0)
        rc = get (bc, sha, size, &sink, 0, h, err);
    }
  fct_sha256_destroy (&h);
  /* fsync before rename: a blob in place is trusted by its name alone
   * (a cache's files instead are checked after a machine crash). */
  if (rc == 0 && !bc->no_fsync && fsync (fd) != 0)
    rc = fct_err_errno (err, errno, "%s: fsync", part);
  if (close (fd) != 0 && rc == 0)
    rc = fct_err_errno (err, errno, "%s: close", part);
  if (rc == 0 && rename (part, path) != 0)
    rc = fct_err_errno (err, errno, "%s: rename into place", path);
  /* Kept only when the connection failed (the retry resumes from it); a
   * hash mismatch or any other failure starts the next try from 0. */
  if (rc != 0 && err->code != FCT_ECONN)
    unlink (part);
  return rc;
}

/* --- the self-reconnecting link --- */

struct fct_farmlink
{
  void *ctx;
  char endpoint[512];
  bool curve;
  fct_curve_keypair_t kp;
  char server_public[FCT_CURVE_Z85_LEN + 1];
  int timeout_ms, tries;
  const _Atomic int *cancel;
  uint32_t chunk_max, window;
  void *sock;
  fct_blobclient_t *bc;
  fct_blobclient_stats_t past; /* of closed connections */
  unsigned connects;
  uint64_t next_req;
  bool no_fsync;
};

int
fct_farmlink_new (const fct_farmlink_opts_t *o, fct_farmlink_t **out, fct_err_t *err)
{
  *out = NULL;
  if (!o->zmq_ctx || !o->endpoint)
    return fct_err_set (err, FCT_EINVAL, "farm link: no context or endpoint");
  fct_farmlink_t *l = calloc (1, sizeof *l);
  if (!l)
    return fct_err_set (err, FCT_ENOMEM, "no memory for a farm link");
  l->ctx = o->zmq_ctx;
  if (snprintf (l->endpoint, sizeof l->endpoint, "%s", o->endpoint) >= (int)sizeof l->endpoint)
    {
      free (l);
      return fct_err_set (err, FCT_ERANGE, "endpoint too long");
    }
  if (o->keypair)
    {
      l->curve = true;
      l->kp = *(const fct_curve_keypair_t *)o->keypair;
      snprintf (l->server_public, sizeof l->server_public, "%s",
                o->server_public ? o->server_public : "");
    }
  l->timeout_ms = o->timeout_ms > 0 ? o->timeout_ms : 5000;
  l->tries = o->tries > 0 ? o->tries : 8;
  l->cancel = o->cancel;
  l->chunk_max = o->chunk_max;
  l->window = o->window;
  l->no_fsync = o->no_fsync;
  l->next_req = 1;
  *out = l;
  return 0;
}

static void
link_close (fct_farmlink_t *l)
{
  if (l->bc)
    {
      fct_blobclient_stats_t s;
      fct_blobclient_stats (l->bc, &s);
      l->past.bytes_sent += s.bytes_sent;
      l->past.bytes_received += s.bytes_received;
      l->past.uploads += s.uploads;
      l->past.uploads_present += s.uploads_present;
      l->past.downloads += s.downloads;
      l->past.resyncs += s.resyncs;
      l->past.bad_hash += s.bad_hash;
      l->past.dropped += s.dropped;
      l->past.resumed_bytes += s.resumed_bytes;
      l->next_req = l->bc->req;
    }
  fct_blobclient_destroy (&l->bc);
  if (l->sock)
    zmq_close (l->sock);
  l->sock = NULL;
}

static int
link_open (fct_farmlink_t *l, fct_err_t *err)
{
  if (fct_curve_dealer (l->ctx, l->endpoint, l->curve ? &l->kp : NULL, l->server_public, &l->sock,
                        err)
      != 0)
    return -1;
  /* Request numbers keep growing across connections, so that nothing
   * meant for an earlier one could ever match. */
  fct_blobclient_opts_t bo = { 0, 0, l->timeout_ms, l->next_req, l->no_fsync };
  if (fct_blobclient_new (l->sock, &bo, &l->bc, err) != 0)
    {
      zmq_close (l->sock);
      l->sock = NULL;
      return -1;
    }
  fct_blobclient_limit (l->bc, l->chunk_max, l->window);
  l->connects++;
  return 0;
}

typedef struct
{
  int kind; /* 0 request, 1 have, 2 put, 3 get */
  fct_msg_t *request, *reply;
  const uint8_t (*shas)[FCT_SHA_LEN];
  size_t n;
  uint8_t *present;
  const char *path;
  const uint8_t *sha;
  uint64_t size;
  bool *was_present;
} link_op_t;

static bool
cancelled (const fct_farmlink_t *l)
{
  return l->cancel && atomic_load (l->cancel);
}

static int
link_run (fct_farmlink_t *l, link_op_t *op, fct_err_t *err)
{
  int backoff = 250;
  fct_err_t e;
  fct_err_clear (&e);
  for (int k = 0; k < l->tries; k++)
    {
      fct_err_clear (&e);
      if (cancelled (l))
        return fct_err_set (err, FCT_ECANCELED, "stopped while talking to %s", l->endpoint);
      if (!l->sock && link_open (l, &e) != 0)
        break;
      int rc;
      switch (op->kind)
        {
        case 0: rc = fct_blob_request (l->bc, op->request, op->reply, &e); break;
        case 1: rc = fct_blob_have (l->bc, op->shas, op->n, op->present, &e); break;
        case 2: rc = fct_blob_put_file (l->bc, op->path, op->sha, NULL, op->was_present, &e); break;
        default: rc = fct_blob_get_file (l->bc, op->sha, op->size, op->path, &e); break;
        }
      if (rc == 0)
        return 0;
      if (e.code != FCT_ECONN && e.code != FCT_EBUSY)
        break;
      link_close (l);
      if (k + 1 == l->tries)
        break;
      for (int waited = 0; waited < backoff && !cancelled (l); waited += 50)
        {
          struct timespec ts = { 0, 50 * 1000000L };
          nanosleep (&ts, NULL);
        }
      backoff = backoff * 2 > 4000 ? 4000 : backoff * 2;
    }
  *err = e;
  return -1;
}

int
fct_farmlink_request (fct_farmlink_t *l, fct_msg_t *request, fct_msg_t *reply, fct_err_t *err)
{
  link_op_t op = { .kind = 0, .request = request, .reply = reply };
  return link_run (l, &op, err);
}

int
fct_farmlink_have (fct_farmlink_t *l, const uint8_t (*shas)[FCT_SHA_LEN], size_t n,
                   uint8_t *present, fct_err_t *err)
{
  link_op_t op = { .kind = 1, .shas = shas, .n = n, .present = present };
  return link_run (l, &op, err);
}

int
fct_farmlink_put_file (fct_farmlink_t *l, const char *path, const uint8_t sha[FCT_SHA_LEN],
                       bool *was_present, fct_err_t *err)
{
  link_op_t op = { .kind = 2, .path = path, .sha = sha, .was_present = was_present };
  return link_run (l, &op, err);
}

int
fct_farmlink_get_file (fct_farmlink_t *l, const uint8_t sha[FCT_SHA_LEN], uint64_t size,
                       const char *path, fct_err_t *err)
{
  link_op_t op = { .kind = 3, .path = path, .sha = sha, .size = size };
  return link_run (l, &op, err);
}

void
fct_farmlink_stats (const fct_farmlink_t *l, fct_blobclient_stats_t *s)
{
  *s = l->past;
  if (l->bc)
    {
      fct_blobclient_stats_t c;
      fct_blobclient_stats (l->bc, &c);
      s->bytes_sent += c.bytes_sent;
      s->bytes_received += c.bytes_received;
      s->uploads += c.uploads;
      s->uploads_present += c.uploads_present;
      s->downloads += c.downloads;
      s->resyncs += c.resyncs;
      s->bad_hash += c.bad_hash;
      s->dropped += c.dropped;
      s->resumed_bytes += c.resumed_bytes;
    }
}

unsigned
fct_farmlink_connects (const fct_farmlink_t *l)
{
  return l->connects;
}

void
fct_farmlink_destroy (fct_farmlink_t **lp)
{
  if (!lp || !*lp)
    return;
  link_close (*lp);
  free (*lp);
  *lp = NULL;
}

/* --- the cache --- */

typedef struct
{
  uint8_t sha[FCT_SHA_LEN];
  uint64_t size;
  int64_t used_ns; /* last use, CLOCK_REALTIME (matches the file's atime) */
} centry_t;

struct fct_blobcache
{
  char dir[FCT_PATH_MAX];
  uint64_t max_bytes;
  pthread_mutex_t lock;
  centry_t *e;
  size_t n, cap;
  fct_blobcache_stats_t st;
};

static int64_t
real_ns (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_REALTIME, &ts);
  return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static centry_t *
cfind (fct_blobcache_t *c, const uint8_t sha[FCT_SHA_LEN])
{
  for (size_t i = 0; i < c->n; i++)
    if (memcmp (c->e[i].sha, sha, FCT_SHA_LEN) == 0)
      return &c->e[i];
  return NULL;
}

static int
cadd (fct_blobcache_t *c, const uint8_t sha[FCT_SHA_LEN], uint64_t size, int64_t used,
      fct_err_t *err)
{
  centry_t *e = cfind (c, sha);
  if (e)
    {
      c->st.bytes -= e->size;
      e->size = size;
      e->used_ns = used;
      c->st.bytes += size;
      return 0;
    }
  if (c->n == c->cap)
    {
      size_t ncap = c->cap ? c->cap * 2 : 256;
      centry_t *ne = realloc (c->e, ncap * sizeof *ne);
      if (!ne)
        return fct_err_set (err, FCT_ENOMEM, "blob cache: no memory for %zu entries", ncap);
      c->e = ne;
      c->cap = ncap;
    }
  e = &c->e[c->n++];
  memcpy (e->sha, sha, FCT_SHA_LEN);
  e->size = size;
  e->used_ns = used;
  c->st.bytes += size;
  c->st.blobs = c->n;
  return 0;
}

static void
cremove (fct_blobcache_t *c, centry_t *e)
{
  c->st.bytes -= e->size;
  *e = c->e[--c->n];
  c->st.blobs = c->n;
}

/* This boot of the machine (a machine crash changes it, a process's does
 * not). */
static void
boot_id (char out[64])
{
  out[0] = 0;
  FILE *f = fopen ("/proc/sys/kernel/random/boot_id", "r");
  if (!f)
    return;
  if (!fgets (out, 64, f))
    out[0] = 0;
  fclose (f);
  out[strcspn (out, "\n")] = 0;
}

/* fct_blobcache_open's marker: rehash after a machine crash, then mark
 * the cache as open on this boot (durably: the marker must survive the
 * crash it is there for). */
static int
check_unsynced (fct_blobcache_t *c, fct_err_t *err)
{
  char mark[FCT_PATH_MAX], boot[64], prev[64] = "";
  snprintf (mark, sizeof mark, "%.4000s/.unsynced", c->dir);
  boot_id (boot);
  FILE *f = fopen (mark, "r");
  bool crashed = false;
  if (f)
    {
      if (!fgets (prev, sizeof prev, f))
        prev[0] = 0;
      fclose (f);
      prev[strcspn (prev, "\n")] = 0;
      crashed = !boot[0] || strcmp (prev, boot) != 0;
    }
  for (size_t i = 0; crashed && i < c->n;)
    {
      char path[FCT_PATH_MAX];
      uint8_t got[FCT_SHA_LEN];
      uint64_t size = 0;
      fct_blobcache_path (c, c->e[i].sha, path, sizeof path, NULL);
      fct_err_t e;
      fct_err_clear (&e);
      c->st.rehashed++;
      if (fct_sha256_file (path, got, &size, &e) == 0 && size == c->e[i].size
          && memcmp (got, c->e[i].sha, FCT_SHA_LEN) == 0)
        {
          i++;
          continue;
        }
      c->st.damaged++;
      unlink (path);
      cremove (c, &c->e[i]); /* moves the last entry here: same i again */
    }
  if (f && !crashed)
    return 0;
  return fct_write_file (mark, boot, strlen (boot), err);
}

int
fct_blobcache_open (const char *dir, uint64_t max_bytes, fct_blobcache_t **out, fct_err_t *err)
{
  *out = NULL;
  if (strlen (dir) + 2 * FCT_SHA_LEN + 8 >= FCT_PATH_MAX)
    return fct_err_set (err, FCT_ERANGE, "%s: cache path too long", dir);
  if (fct_mkdir_p (dir, err) != 0)
    return -1;
  fct_blobcache_t *c = calloc (1, sizeof *c);
  if (!c)
    return fct_err_set (err, FCT_ENOMEM, "no memory for the blob cache");
  snprintf (c->dir, sizeof c->dir, "%s", dir);
  c->max_bytes = max_bytes;
  pthread_mutex_init (&c->lock, NULL);
  DIR *d = opendir (dir);
  if (!d)
    {
      fct_err_errno (err, errno, "%s: cannot list the blob cache", dir);
      fct_blobcache_destroy (&c);
      return -1;
    }
  struct dirent *de;
  while ((de = readdir (d)))
    {
      char path[FCT_PATH_MAX];
      snprintf (path, sizeof path, "%s/%.255s", dir, de->d_name);
      size_t len = strlen (de->d_name);
      if (len > 5 && strcmp (de->d_name + len - 5, ".part") == 0)
        {
          unlink (path); /* an interrupted download */
          continue;
        }
      uint8_t sha[FCT_SHA_LEN];
      if (len != 2 * FCT_SHA_LEN || fct_proto_unhex (de->d_name, sha) != 0)
        continue;
      struct stat st;
      if (stat (path, &st) != 0 || !S_ISREG (st.st_mode))
        continue;
      int64_t used = (int64_t)st.st_atim.tv_sec * 1000000000 + st.st_atim.tv_nsec;
      if (cadd (c, sha, (uint64_t)st.st_size, used, err) != 0)
        {
          closedir (d);
          fct_blobcache_destroy (&c);
          return -1;
        }
    }
  closedir (d);
  if (check_unsynced (c, err) != 0)
    {
      fct_blobcache_destroy (&c);
      return -1;
    }
  *out = c;
  return 0;
}

int
fct_blobcache_path (const fct_blobcache_t *c, const uint8_t sha[FCT_SHA_LEN], char *out, size_t cap,
                    fct_err_t *err)
{
  char hex[2 * FCT_SHA_LEN + 1];
  fct_proto_hex (sha, hex);
  if (snprintf (out, cap, "%s/%s", c->dir, hex) >= (int)cap)
    return fct_err_set (err, FCT_ERANGE, "%s: cache path too long", c->dir);
  return 0;
}

bool
fct_blobcache_lookup (fct_blobcache_t *c, const uint8_t sha[FCT_SHA_LEN])
{
  char path[FCT_PATH_MAX];
  fct_blobcache_path (c, sha, path, sizeof path, NULL);
  pthread_mutex_lock (&c->lock);
  centry_t *e = cfind (c, sha);
  bool hit = false;
  if (e)
    {
      struct stat st;
      if (stat (path, &st) == 0 && (uint64_t)st.st_size == e->size)
        {
          struct timespec ts[2] = { { 0, UTIME_NOW }, { 0, UTIME_OMIT } };
          utimensat (AT_FDCWD, path, ts, 0);
          e->used_ns = real_ns ();
          hit = true;
        }
      else
        cremove (c, e); /* removed or damaged behind our back */
    }
  if (hit)
    c->st.hits++;
  else
    c->st.misses++;
  pthread_mutex_unlock (&c->lock);
  return hit;
}

static bool
pinned (const uint8_t sha[FCT_SHA_LEN], const uint8_t (*pins)[FCT_SHA_LEN], size_t npins)
{
  for (size_t i = 0; i < npins; i++)
    if (memcmp (pins[i], sha, FCT_SHA_LEN) == 0)
      return true;
  return false;
}

/* Evicts the least recently used blob that is neither one of pins nor
 * keep (may be NULL); false when there is none or it cannot be unlinked.
 * Under c->lock. */
static bool
evict_lru (fct_blobcache_t *c, const uint8_t (*pins)[FCT_SHA_LEN], size_t npins,
           const uint8_t *keep)
{
  centry_t *victim = NULL;
  for (size_t i = 0; i < c->n; i++)
    if (!pinned (c->e[i].sha, pins, npins) && !(keep && !memcmp (c->e[i].sha, keep, FCT_SHA_LEN))
        && (!victim || c->e[i].used_ns < victim->used_ns))
      victim = &c->e[i];
  if (!victim)
    return false;
  char path[FCT_PATH_MAX];
  fct_blobcache_path (c, victim->sha, path, sizeof path, NULL);
  if (unlink (path) != 0 && errno != ENOENT)
    return false;
  cremove (c, victim);
  c->st.evictions++;
  return true;
}

int
fct_blobcache_added (fct_blobcache_t *c, const uint8_t sha[FCT_SHA_LEN], uint64_t size,
                     const uint8_t (*pins)[FCT_SHA_LEN], size_t npins, fct_err_t *err)
{
  pthread_mutex_lock (&c->lock);
  int rc = cadd (c, sha, size, real_ns (), err);
  /* Everything left in use: over the limit until the job ends. */
  while (rc == 0 && c->max_bytes && c->st.bytes > c->max_bytes && evict_lru (c, pins, npins, sha))
    ;
  pthread_mutex_unlock (&c->lock);
  return rc;
}

/* Bytes available to unprivileged users on dir's file system; UINT64_MAX
 * when statvfs fails (then nothing is evicted for space). */
static uint64_t
disk_avail (const char *dir)
{
  struct statvfs v;
  if (statvfs (dir, &v) != 0)
    return UINT64_MAX;
  return (uint64_t)v.f_bavail * (uint64_t)v.f_frsize;
}

size_t
fct_blobcache_make_room (fct_blobcache_t *c, uint64_t need, uint64_t keep_free,
                         const uint8_t (*pins)[FCT_SHA_LEN], size_t npins, uint64_t *avail)
{
  size_t evicted = 0;
  uint64_t want = need + keep_free < need ? UINT64_MAX : need + keep_free;
  pthread_mutex_lock (&c->lock);
  uint64_t have = disk_avail (c->dir);
  while (have < want && evict_lru (c, pins, npins, NULL))
    {
      evicted++;
      have = disk_avail (c->dir);
    }
  pthread_mutex_unlock (&c->lock);
  if (avail)
    *avail = have;
  return evicted;
}

static int
copy_file (const char *src, const char *dst, fct_err_t *err)
{
  int in = open (src, O_RDONLY | O_CLOEXEC);
  if (in < 0)
    return fct_err_errno (err, errno, "%s: cannot open", src);
  int outfd = open (dst, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (outfd < 0)
    {
      int e = errno;
      close (in);
      return fct_err_errno (err, e, "%s: cannot create", dst);
    }
  char buf[1 << 16];
  int rc = 0;
  for (;;)
    {
      ssize_t r = read (in, buf, sizeof buf);
      if (r < 0 && errno == EINTR)
        continue;
      if (r < 0)
        {
          rc = fct_err_errno (err, errno, "%s: read", src);
          break;
        }
      if (r == 0)
        break;
      ssize_t off = 0;
      while (off < r)
        {
          ssize_t w = write (outfd, buf + off, (size_t)(r - off));
          if (w < 0 && errno == EINTR)
            continue;
          if (w < 0)
            {
              rc = fct_err_errno (err, errno, "%s: write", dst);
              break;
            }
          off += w;
        }
      if (rc)
        break;
    }
  close (in);
  if (close (outfd) != 0 && rc == 0)
    rc = fct_err_errno (err, errno, "%s: close", dst);
  return rc;
}

int
fct_blobcache_materialize (fct_blobcache_t *c, const uint8_t sha[FCT_SHA_LEN], const char *dest,
                           fct_err_t *err)
{
  char src[FCT_PATH_MAX], parent[FCT_PATH_MAX];
  if (fct_blobcache_path (c, sha, src, sizeof src, err) != 0
      || fct_path_dirname (parent, sizeof parent, dest, err) != 0 || fct_mkdir_p (parent, err) != 0)
    return -1;
  unlink (dest);
  if (link (src, dest) == 0)
    return 0;
  if (errno == ENOENT)
    return fct_err_set (err, FCT_ENOENT, "%s: blob evicted from the cache before use", src);
  return copy_file (src, dest, err);
}

void
fct_blobcache_stats (fct_blobcache_t *c, fct_blobcache_stats_t *stats)
{
  pthread_mutex_lock (&c->lock);
  *stats = c->st;
  pthread_mutex_unlock (&c->lock);
}

void
fct_blobcache_destroy (fct_blobcache_t **cp)
{
  if (!cp || !*cp)
    return;
  fct_blobcache_t *c = *cp;
  /* Everything written is on disk: the next open need not check. */
  int dfd = open (c->dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0)
    {
      if (syscall (SYS_syncfs, dfd) == 0)
        {
          char mark[FCT_PATH_MAX];
          snprintf (mark, sizeof mark, "%.4000s/.unsynced", c->dir);
          unlink (mark);
        }
      close (dfd);
    }
  pthread_mutex_destroy (&c->lock);
  free (c->e);
  free (c);
  *cp = NULL;
}
