/* blobstore.h: the coordinator's content-addressed blob store on disk
 * (docs/protocol.md §3 "Blob store", docs/coordinator.md).
 *
 * A blob is named by the SHA-256 of its bytes and lives at
 * ROOT/objects/ab/abcdef...(64 hex).  Uploads are written to
 * ROOT/tmp/<hex>.part in order, hashed as they arrive; when the last byte is
 * in, the file is fsynced, the digest compared, and only on a match renamed
 * into objects/ (and the directory fsynced).  So a visible blob always
 * hashes to its name, and a crash leaves at most a partial file, from which
 * the next PUT_BEGIN resumes (its bytes are re-hashed first).
 *
 * Uploads in progress are keyed by (owner, blob): the owner is the peer's
 * routing id, so chunks must come on the connection that began the upload.
 * At most max_uploads run at once; an upload idle for 15 s may be taken
 * over by another owner.  Reads are stateless for the peer (pread by
 * offset); the store keeps the last blob read open.
 *
 * Threads: a store belongs to one thread, apart from its ingest threads
 * (fct_blobstore_start_threads), which write and hash the chunks of
 * uploads and make completed ones durable and visible (fsync, rename,
 * fsync of the directory), several uploads at once, while the owner
 * thread goes on serving; each touches only the upload it has.
 */
#ifndef FACTURE_BLOBSTORE_H
#define FACTURE_BLOBSTORE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/blobclient.h"
#include "facture/err.h"
#include "facture/proto.h"

#ifdef __cplusplus
extern "C"
{
#endif

  typedef struct fct_blobstore fct_blobstore_t;

  typedef struct
  {
    uint64_t bytes_in, bytes_out, stored, bad_hash, resumed, refused;
  } fct_blobstore_stats_t;

  /* Opens (creating) the store under root.  max_uploads 0: 64.  reserve_bytes:
   * free disk space to keep (PUT_BEGIN is refused below it); 0: 256 MiB.
   * Caller owns *bs; free with fct_blobstore_close. */
  int fct_blobstore_open (const char *root, uint32_t max_uploads, uint64_t reserve_bytes,
                          fct_blobstore_t **bs, fct_err_t *err);
  void fct_blobstore_close (fct_blobstore_t **bs_p);

  /* true when the blob is stored; *size (may be NULL) gets its length. */
  bool fct_blobstore_has (fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN], uint64_t *size);
  /* The blob's path (whether or not it exists). */
  int fct_blobstore_path (const fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN], char *out,
                          size_t cap, fct_err_t *err);

  /* PUT_BEGIN: *status FCT_PUT_SEND (from *offset), FCT_PUT_PRESENT or
   * FCT_PUT_REFUSED (note says why).  Fails (-1) only on our own I/O errors
   * that the caller should log; the peer then gets REFUSED too. */
  int fct_blobstore_put_begin (fct_blobstore_t *bs, const void *owner, size_t owner_len,
                               const uint8_t sha[FCT_SHA_LEN], uint64_t size, int *status,
                               uint64_t *offset, char *note, size_t note_cap, fct_err_t *err);

  /* PUT_CHUNK.  hold (may be NULL) keeps data alive: the store takes it
   * and calls hold_free on it once done with the bytes (fct_msg_detach of
   * the received message, so a chunk is not copied).  Without the ingest
   * threads: *status FCT_PUTACK_MORE, _STORED, _BAD_HASH, _RESYNC or _IO
   * at once, *next the next offset expected (or where to resume).  With
   * them, the same for a chunk of the only upload in progress, if it is not
   * the last; any other chunk that fits its upload gives FCT_PUTACK_QUEUED:
   * answer nothing; a thread writes and hashes it (and after the last chunk
   * verifies, syncs and publishes the blob), and the answers come from
   * fct_blobstore_done with this tag: `more` up to the bytes written, then
   * the outcome.  _RESYNC is still answered at once, also for a peer that
   * sent more than the window before its PUT_ACK. */
  int fct_blobstore_put_chunk (fct_blobstore_t *bs, const void *owner, size_t owner_len,
                               const uint8_t sha[FCT_SHA_LEN], uint64_t offset, const uint8_t *data,
                               size_t len, void *hold, void (*hold_free) (void *), uint64_t tag,
                               int *status, uint64_t *next, char *note, size_t note_cap);

/* Internal status of fct_blobstore_put_chunk, never on the wire (above). */
#define FCT_PUTACK_QUEUED 100

  /* Starts `threads` ingest threads (at least 1; the coordinator does,
   * tests may not): that many uploads are written, hashed and made durable
   * at once, each upload's chunks in order on one thread at a time.
   * window: the bytes of credit a peer has (the coordinator's `window`).
   * *fd gets a descriptor to poll: readable while answers wait for
   * fct_blobstore_done.  Idempotent. */
  int fct_blobstore_start_threads (fct_blobstore_t *bs, unsigned threads, uint32_t window, int *fd,
                                   fct_err_t *err);

  /* An answer the ingest threads produced: send it as the PUT_ACK of the
   * request `tag` to `owner`. */
  typedef struct
  {
    uint8_t owner[FCT_PROTO_PEER_MAX];
    size_t owner_len;
    uint8_t sha[FCT_SHA_LEN];
    uint64_t offset; /* _MORE: bytes written; _STORED: the size; else 0 */
    uint64_t tag;
    int status;     /* FCT_PUTACK_MORE, _STORED, _BAD_HASH or _IO */
    char note[160]; /* why, for _BAD_HASH and _IO */
  } fct_blob_done_t;

  /* Up to cap answers, at most one per upload (its latest `more`, or its
   * outcome: the upload then ends); the descriptor stays readable while
   * more wait.  0 without the threads. */
  size_t fct_blobstore_done (fct_blobstore_t *bs, fct_blob_done_t *out, size_t cap);

  /* Forgets the uploads of an owner (a lost peer); their partial files stay
   * for a resume. */
  void fct_blobstore_drop_owner (fct_blobstore_t *bs, const void *owner, size_t owner_len);

  /* GET: reads up to len bytes at offset into buf.  *status FCT_CHUNK_OK,
   * _NOT_FOUND, _RANGE or _IO; *got the bytes read; *size the blob's size. */
  void fct_blobstore_read (fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN], uint64_t offset,
                           size_t len, uint8_t *buf, size_t *got, uint64_t *size, int *status);

  /* Buffers of chunk_max bytes for GET replies sent without a copy
   * (fct_blobpool_take, fct_blobstore_read into it, fct_blobpool_send):
   * created at the first call, at most 64 MiB of them; later calls return
   * the same pool when its buffers hold chunk_max bytes, NULL when they are
   * smaller.  Borrowed, valid until fct_blobstore_close; NULL when there is
   * no memory or chunk_max is out of range (copy then). */
  fct_blobpool_t *fct_blobstore_read_pool (fct_blobstore_t *bs, size_t chunk_max);

  /* Stores a local file or buffer (tests, embedded use): hashed, copied to a
   * temporary file, fsynced, renamed.  *sha receives the name. */
  int fct_blobstore_put_file (fct_blobstore_t *bs, const char *path, uint8_t sha[FCT_SHA_LEN],
                              fct_err_t *err);
  int fct_blobstore_put_bytes (fct_blobstore_t *bs, const void *data, size_t len,
                               uint8_t sha[FCT_SHA_LEN], fct_err_t *err);

  void fct_blobstore_stats (const fct_blobstore_t *bs, fct_blobstore_stats_t *st);

  /* Bytes free for the store on its disk (UINT64_MAX when unknown). */
  uint64_t fct_blobstore_free_bytes (const fct_blobstore_t *bs);

  /* Records that the store has just told an uploader the blob is present,
   * so a SUBMIT listing it may follow: FORGET keeps it for its grace
   * period.  In memory (this process's answers; at most 1 << 20 kept, the
   * oldest dropped first). */
  void fct_blobstore_touch (fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN]);

  /* FORGET (docs/protocol.md §3): deletes a stored blob unless it was
   * answered present (fct_blobstore_touch) within grace_ms of now, or, with
   * by_upload, stored within it (its file's modification time: an upload
   * whose SUBMIT may still come).  *outcome is one of these; *bytes its
   * size when removed. */
  enum
  {
    FCT_BLOB_REMOVED = 0,
    FCT_BLOB_RECENT = 1,
    FCT_BLOB_ABSENT = 2,
  };
  int fct_blobstore_remove (fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN], int64_t grace_ms,
                            bool by_upload, int *outcome, uint64_t *bytes, fct_err_t *err);

  /* Calls fn for every stored blob whose digest starts with the byte
   * prefix (0..255: one folder of objects/); stops early when fn returns
   * non-zero (and returns that).  Names that are not blobs are skipped. */
  int fct_blobstore_each (fct_blobstore_t *bs, int prefix,
                          int (*fn) (void *ctx, const uint8_t *sha), void *ctx, fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
