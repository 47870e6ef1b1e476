/* blobclient.h: the peer side of the farm's blob store (docs/protocol.md
 * §3 "Blob store") — chunked upload and download with credit-based flow
 * control and SHA-256 checks — and the worker's blob cache.
 *
 * Transfer (ZeroMQ Guide ch. 7, "credit"): the credit is a byte window.
 * An upload keeps at most `window` bytes of PUT_CHUNK data unacknowledged
 * by PUT_ACK; a download keeps at most `window` bytes of GET lengths
 * outstanding.  So neither side ever queues more than the window on the
 * connection, high-water marks are never reached, and memory is the window
 * plus one chunk.  Uploads resume from the offset PUT_BEGIN returns (a
 * partial upload from an earlier connection); downloads keep no state on
 * the coordinator, so a retry asks for the rest: a download is written to
 * path.part, hashed as it arrives, and renamed into place only when the
 * SHA-256 and size match (a mismatch discards it); a try cut off by the
 * connection leaves path.part, and the next try re-hashes it and continues
 * from its end.
 *
 * The client borrows a DEALER socket connected to the coordinator and uses
 * it from one thread.  Replies are matched by `req` and blob; anything else
 * that arrives meanwhile (a stale reply from an earlier timeout) is dropped
 * and counted.  Silence longer than timeout_ms fails with FCT_ECONN, after
 * which the caller should close the socket, open a new one and try again
 * (Lazy Pirate, docs/protocol.md §2).
 *
 * The cache is a directory of blobs named by their hex digest, with a size
 * limit: least recently used blobs (by the access time the cache itself
 * sets on every lookup, so relatime mounts do not matter) are evicted,
 * except those the caller pins (the inputs of the job in hand).  Blobs
 * reach their place in the cache only after their hash was checked, so the
 * cache trusts its files.  Thread rules: a cache may be shared by threads
 * (one mutex).
 */
#ifndef FACTURE_BLOBCLIENT_H
#define FACTURE_BLOBCLIENT_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/proto.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_BLOB_CHUNK_DEFAULT (1u << 20)   /* 1 MiB */
#define FCT_BLOB_WINDOW_DEFAULT (16u << 20) /* 16 MiB */
#define FCT_BLOB_TIMEOUT_DEFAULT 10000      /* ms of silence before giving up */
/* Blob bytes go to files in write(2)s of at most this: a 1 MiB write makes
 * the kernel (6.x, ext4 large folios) allocate one high-order folio, which
 * in a VM whose balloon reports free memory to the host comes from
 * unbacked memory: the copy into it cost 10-20x more CPU per byte than
 * 64 KiB writes, measured with perf in tests/bench/farm (docs/farm.md). */
#define FCT_BLOB_WRITE_PIECE ((size_t)64 << 10)

  typedef struct
  {
    uint32_t chunk;     /* bytes per chunk; 0: FCT_BLOB_CHUNK_DEFAULT (capped by the peer's) */
    uint32_t window;    /* credit in bytes; 0: FCT_BLOB_WINDOW_DEFAULT (capped by the peer's) */
    int timeout_ms;     /* 0: FCT_BLOB_TIMEOUT_DEFAULT */
    uint64_t first_req; /* first request number (0: 1); distinct clients on one socket must not
                           overlap */
    bool no_fsync;      /* downloads are not fsynced before their rename: for files that go
                           to a fct_blobcache, which re-hashes them after a machine crash */
  } fct_blobclient_opts_t;

  typedef struct
  {
    uint64_t bytes_sent, bytes_received; /* blob payload only */
    uint64_t uploads, uploads_present;   /* PUT_BEGIN answered send / present */
    uint64_t downloads;
    uint64_t resyncs,
        bad_hash;     /* PUT_ACK resync / bad_hash seen; downloads that failed their hash */
    uint64_t dropped; /* messages that matched no request */
    uint64_t
        resumed_bytes; /* downloads: bytes an earlier try left in path.part, not fetched again */
  } fct_blobclient_stats_t;

  /* --- chunk buffers lent to libzmq ---
   *
   * A chunk sent with zmq_send is copied into a fresh allocation per
   * message; at 1 MiB that is a page fault per 4 KiB every time glibc hands
   * the memory back to the kernel and takes it again (measured: the largest
   * cost of the transfer, docs/farm.md).  A pool keeps at most max_bufs
   * buffers of buf_bytes, allocated on first use and kept, that are sent
   * without a copy and come back when libzmq's I/O thread has written them.
   * Thread rules: take/give/send/destroy from the owner's thread; buffers
   * return from libzmq's thread (a mutex).  Destroying the pool while
   * libzmq still holds buffers is allowed: the last one back frees it. */
  typedef struct fct_blobpool fct_blobpool_t;

  /* Caller owns the result; free with fct_blobpool_destroy. */
  int fct_blobpool_new (size_t buf_bytes, unsigned max_bufs, fct_blobpool_t **pool, fct_err_t *err);
  /* A buffer of buf_bytes, or NULL when all max_bufs are lent out (or no
   * memory): then copy instead.  Borrowed until given back or sent. */
  void *fct_blobpool_take (fct_blobpool_t *pool);
  void fct_blobpool_give (fct_blobpool_t *pool, void *buf);
  /* Sends *m whose m->data (m->data_len > 0) is a buffer taken from pool,
   * without copying it; takes ownership of the buffer, which goes back to
   * the pool when libzmq is done with it, also when the send fails.
   * Returns and sets errno like fct_proto_send. */
  int fct_blobpool_send (fct_blobpool_t *pool, void *sock, const fct_peer_t *peer,
                         const fct_msg_t *m, int zmq_flags, fct_err_t *err);
  /* Buffers allocated so far (at most max_bufs). */
  unsigned fct_blobpool_allocated (fct_blobpool_t *pool);
  void fct_blobpool_destroy (fct_blobpool_t **pool_p);

  /* Process-wide: makes glibc keep the memory of freed chunk messages
   * instead of handing it back to the kernel at every free.  libzmq
   * receives each chunk into a fresh malloc of its size (no way around it
   * in its stable API); with glibc's defaults a window's worth of them is
   * trimmed away and faulted in again, a page fault per 4 KiB received
   * (measured: the largest cost left in the receiving I/O thread,
   * docs/farm.md).  Sets M_MMAP_THRESHOLD just above the largest chunk
   * and M_TRIM_THRESHOLD to two default windows (32 MiB), which also turns
   * off glibc's moving thresholds.  Called by fct_blobclient_new and
   * fct_blobstore_open; it acts once per process (pthread_once), so
   * calling it again, from any thread, is harmless. */
  void fct_blob_tune_malloc (void);

  typedef struct fct_blobclient fct_blobclient_t;

  /* sock: a connected DEALER, borrowed, valid until the client is destroyed
   * or fct_blobclient_set_socket replaces it.  opts may be NULL.  Caller owns
   * the result; free with fct_blobclient_destroy. */
  int fct_blobclient_new (void *sock, const fct_blobclient_opts_t *opts, fct_blobclient_t **bc,
                          fct_err_t *err);
  /* After a reconnect: use this socket from now on (borrowed). */
  void fct_blobclient_set_socket (fct_blobclient_t *bc, void *sock);
  /* Caps chunk and window at what the coordinator announced (WELCOME). */
  void fct_blobclient_limit (fct_blobclient_t *bc, uint32_t chunk_max, uint32_t window);
  void fct_blobclient_stats (const fct_blobclient_t *bc, fct_blobclient_stats_t *stats);
  void fct_blobclient_destroy (fct_blobclient_t **bc_p);

  /* BLOB_HAVE: present[i] = 1 when blob i is stored (n <= FCT_PROTO_HASHES_MAX). */
  int fct_blob_have (fct_blobclient_t *bc, const uint8_t (*shas)[FCT_SHA_LEN], size_t n,
                     uint8_t *present, fct_err_t *err);

  /* Uploads a file (sha: its digest, or NULL to compute it; *out_sha gets it
   * when not NULL).  Returns 0 when the blob is stored (sent now or already
   * present; *was_present says which, may be NULL).  A file that changes
   * while it is sent fails with FCT_EIO (bad_hash twice). */
  int fct_blob_put_file (fct_blobclient_t *bc, const char *path, const uint8_t *sha,
                         uint8_t out_sha[FCT_SHA_LEN], bool *was_present, fct_err_t *err);

  /* Uploads len bytes from memory; as fct_blob_put_file. */
  int fct_blob_put_mem (fct_blobclient_t *bc, const void *data, size_t len, const uint8_t *sha,
                        uint8_t out_sha[FCT_SHA_LEN], bool *was_present, fct_err_t *err);

  /* Downloads blob sha of `size` bytes (the manifest's) to path: written as
   * path.part, hash and size checked, then renamed.  FCT_ENOENT when the
   * store has no such blob; FCT_EFORMAT when the bytes did not hash to sha
   * (nothing is left at path).  Resumable: a path.part left by a try that
   * failed for want of the coordinator (FCT_ECONN; any other failure,
   * a full disk included, deletes it) is hashed again and the download continues from its end, so a
   * retry after a reconnect fetches only the rest (stats.resumed_bytes). */
  int fct_blob_get_file (fct_blobclient_t *bc, const uint8_t sha[FCT_SHA_LEN], uint64_t size,
                         const char *path, fct_err_t *err);

  /* Downloads into a caller buffer of exactly `size` bytes; hash checked. */
  int fct_blob_get_mem (fct_blobclient_t *bc, const uint8_t sha[FCT_SHA_LEN], uint64_t size,
                        void *buf, fct_err_t *err);

  /* A request/reply on the same socket: sets request->req, sends it, and
   * waits for the REPLY with that req (docs/protocol.md §3, producer and
   * client requests).  *reply is filled (clear it with fct_msg_clear). */
  int fct_blob_request (fct_blobclient_t *bc, fct_msg_t *request, fct_msg_t *reply, fct_err_t *err);

  /* --- a link to the coordinator that reconnects by itself ---
   *
   * Lazy Pirate (docs/protocol.md §2): an operation that fails for want of
   * the coordinator (FCT_ECONN: silence for timeout_ms, unreachable) closes
   * the DEALER, waits (0.25 s doubling to 4 s), opens a new one and tries
   * again, up to `tries` times; requests are idempotent, so resending is
   * safe.  A coordinator busy with the blob (FCT_EBUSY: another
   * connection uploads it, or its upload slots are full) is tried again
   * the same way.  Other errors (a refused upload, a missing blob, a hash mismatch,
   * a local file that cannot be read or written, a full disk, a
   * configuration error) are returned at once.  Used by the worker's job
   * threads, the capture agent and the client verbs.  One thread per link. */

  typedef struct fct_farmlink fct_farmlink_t;

  typedef struct
  {
    void *zmq_ctx;              /* borrowed; must outlive the link */
    const char *endpoint;       /* copied */
    const void *keypair;        /* a const fct_curve_keypair_t * (copied), or NULL: no CURVE */
    const char *server_public;  /* Z85 (copied); with keypair */
    int timeout_ms;             /* silence per try; 0: 5000 */
    int tries;                  /* 0: 8 */
    const _Atomic int *cancel;  /* non-zero stops retrying (FCT_ECANCELED); may be NULL */
    uint32_t chunk_max, window; /* caps from WELCOME; 0: defaults */
    bool no_fsync;              /* as fct_blobclient_opts_t.no_fsync */
  } fct_farmlink_opts_t;

  /* Connects lazily (at the first operation).  Caller owns the result; free
   * with fct_farmlink_destroy. */
  int fct_farmlink_new (const fct_farmlink_opts_t *opts, fct_farmlink_t **link, fct_err_t *err);
  int fct_farmlink_request (fct_farmlink_t *link, fct_msg_t *request, fct_msg_t *reply,
                            fct_err_t *err);
  int fct_farmlink_have (fct_farmlink_t *link, const uint8_t (*shas)[FCT_SHA_LEN], size_t n,
                         uint8_t *present, fct_err_t *err);
  int fct_farmlink_put_file (fct_farmlink_t *link, const char *path, const uint8_t sha[FCT_SHA_LEN],
                             bool *was_present, fct_err_t *err);
  int fct_farmlink_get_file (fct_farmlink_t *link, const uint8_t sha[FCT_SHA_LEN], uint64_t size,
                             const char *path, fct_err_t *err);
  /* Statistics summed over every connection the link opened. */
  void fct_farmlink_stats (const fct_farmlink_t *link, fct_blobclient_stats_t *stats);
  /* Connections (re)opened so far. */
  unsigned fct_farmlink_connects (const fct_farmlink_t *link);
  void fct_farmlink_destroy (fct_farmlink_t **link_p);

  /* --- the worker's blob cache --- */

  typedef struct fct_blobcache fct_blobcache_t;

  /* Opens (creating) dir as a cache of at most max_bytes (0: no limit).
   * Leftover partial downloads are removed.  The cache's files may be
   * written without fsync (fct_blobclient_opts_t.no_fsync): a marker file
   * DIR/.unsynced holds the boot id of the machine that opened the cache
   * and is removed after a syncfs by fct_blobcache_destroy, so when the
   * machine went down with the cache open (the marker names another boot)
   * every blob is hashed again and one that does not match its name is
   * deleted (logged in the stats as `rehashed` / `damaged`).  A process
   * that died on a running machine leaves the page cache whole: nothing
   * to check.  Caller owns the result; free with fct_blobcache_destroy. */
  int fct_blobcache_open (const char *dir, uint64_t max_bytes, fct_blobcache_t **cache,
                          fct_err_t *err);

  /* The path a blob has (or will have) in the cache, into out[cap]. */
  int fct_blobcache_path (const fct_blobcache_t *cache, const uint8_t sha[FCT_SHA_LEN], char *out,
                          size_t cap, fct_err_t *err);

  /* true when the blob is in the cache; marks it as just used. */
  bool fct_blobcache_lookup (fct_blobcache_t *cache, const uint8_t sha[FCT_SHA_LEN]);

  /* Records a blob that was just written (verified) at its cache path, then
   * evicts least recently used blobs, never one of pins[0..npins), until the
   * cache is within its limit.  Returns 0; an eviction that cannot unlink
   * logs nothing and is retried at the next call. */
  int fct_blobcache_added (fct_blobcache_t *cache, const uint8_t sha[FCT_SHA_LEN], uint64_t size,
                           const uint8_t (*pins)[FCT_SHA_LEN], size_t npins, fct_err_t *err);

  /* Keeps the cache's disk from filling: evicts least recently used blobs,
   * never one of pins[0..npins), while the file system of the cache has
   * less than need + keep_free bytes available (statvfs, for unprivileged
   * users).  Returns the number of blobs evicted; *avail (may be NULL) gets
   * the bytes available afterwards.  Only space that eviction can free
   * counts: a blob that a job's scratch still links keeps its bytes until
   * that job ends. */
  size_t fct_blobcache_make_room (fct_blobcache_t *cache, uint64_t need, uint64_t keep_free,
                                  const uint8_t (*pins)[FCT_SHA_LEN], size_t npins,
                                  uint64_t *avail);

  /* Makes dest (creating its parent directories) a hard link to the cached
   * blob, or a copy when linking is not possible (another file system).  The
   * job's scratch tree then survives eviction. */
  int fct_blobcache_materialize (fct_blobcache_t *cache, const uint8_t sha[FCT_SHA_LEN],
                                 const char *dest, fct_err_t *err);

  typedef struct
  {
    uint64_t bytes, blobs, hits, misses, evictions;
    uint64_t rehashed, damaged; /* at open, after a machine crash (fct_blobcache_open) */
  } fct_blobcache_stats_t;
  void fct_blobcache_stats (fct_blobcache_t *cache, fct_blobcache_stats_t *stats);

  void fct_blobcache_destroy (fct_blobcache_t **cache_p);

#ifdef __cplusplus
}
#endif
#endif
