/* blobstore.c: content-addressed blob store on disk (facture/blobstore.h).
 *
 * Invariant: a file under objects/ always hashes to its name.  It gets there
 * only by rename(2) from tmp/ after fsync and a digest match, followed by an
 * fsync of the directory, so after a crash a blob is either whole and
 * visible or not visible at all.
 *
 * An upload session holds an open descriptor to its .part file, the
 * declared size, the next offset and a running SHA-256.  Chunks are written
 * with pwrite at the session's offset; one out of order gets RESYNC (the
 * uploader sends PUT_BEGIN again and resumes where the file ends).  Resume
 * re-hashes the bytes already in the .part file, which costs one sequential
 * read of at most the blob size.  Chunks go to the file in 64 KiB writes
 * (FCT_BLOB_WRITE_PIECE: on this project's VM a 1 MiB write into the page
 * cache costs far more CPU per byte; the profile is in docs/farm.md, and
 * bench_farm (b) measures the transfer against a raw copy written the same way).
 *
 * The ingest threads (fct_blobstore_start_threads, the coordinator's mode):
 * the owner thread checks each chunk's offset and queues it, without a
 * copy (the received message's frames travel with it), on its upload; an
 * upload with chunks waiting is in the ready ring, and one thread at a
 * time takes it and writes, hashes and (after the last chunk) verifies,
 * fsyncs, renames and fsyncs the directory, in order (an upload alone
 * is written by the owner thread itself but for its last chunk: in_line).
 * So the uploads of
 * several peers are received side by side on several cores and made
 * durable side by side (their fsyncs share the device's queue), and the
 * owner thread, which alone touches the socket, serves the other peers
 * meanwhile.  The answers go back through fct_blobstore_done (an eventfd
 * is readable while they wait): `more` once bytes are on disk, which
 * returns the peer's credit, so a peer never has more than its window
 * queued here (checked: more is RESYNC), and the outcome.  While an upload
 * is on a thread only that thread touches its descriptor and digest; the
 * owner thread ends such an upload (a lost peer, a new PUT_BEGIN) by
 * marking it doomed: its thread skips the rest of its chunks, and
 * fct_blobstore_done ends it.  A PUT_BEGIN of a blob whose last chunk is
 * in, or whose doomed upload is still on a thread, answers BUSY.
 *
 * Objects leave only by FORGET (fct_blobstore_remove, after the journal
 * no longer lists them): unlinked, never rewritten, so a hard link or an
 * open descriptor keeps the bytes.  "Present" answers are remembered in
 * memory (fct_blobstore_touch) for FORGET's grace; an object's
 * modification time is when it was stored.
 *
 * Reads keep the descriptor of the blob last read (a download is a run of
 * GETs of one blob; visible blobs never change), and lend GET replies
 * buffers from a pool that libzmq sends without a copy
 * (fct_blobstore_read_pool).
 */
#include "facture/blobstore.h"

#include <errno.h>
#include <fcntl.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <time.h>
#include <unistd.h>

#include "facture/blobclient.h"
#include "facture/fs.h"
#include "facture/sha256.h"

#define IDLE_TAKEOVER_MS 15000
#define COPY_CHUNK (1u << 20)
/* GET replies in flight without a copy: 64 MiB of buffers (four downloads
 * with the default 16 MiB window); beyond that replies are copied. */
#define READ_POOL_BYTES (64u << 20)
/* Chunks an ingest thread writes of one upload before it lets another
 * waiting upload have its turn. */
#define FAIR_CHUNKS 4
#define NOTE_STILL_WRITTEN                                                                          \
  "chunks of an earlier upload of this blob are still being written; retry in a moment"

/* A chunk waiting for an ingest thread: its bytes stay where libzmq
 * received them (hold), not copied. */
typedef struct task
{
  struct task *next;
  uint64_t off;
  const uint8_t *data;
  size_t len;
  void *hold;
  void (*hold_free) (void *);
} task_t;

typedef struct
{
  bool used;
  uint8_t owner[FCT_PROTO_PEER_MAX];
  size_t owner_len;
  uint8_t sha[FCT_SHA_LEN];
  uint64_t size;
  uint64_t offset; /* the next byte expected from the peer */
  int fd;
  fct_sha256_t *ctx;
  int64_t last_ms;
  /* With the ingest threads.  The owner thread's alone: */
  bool syncing;   /* the last chunk is in: no more are taken */
  bool doomed;    /* to end once no thread has it (also read by them, under mu) */
  uint64_t tag;   /* the request its answers carry */
  uint64_t acked; /* the offset last answered `more` */
  /* Under mu: */
  task_t *head, *tail; /* chunks not yet written, in order */
  bool active;         /* in the ready ring or on a thread: only that thread touches fd, ctx */
  bool notify;         /* an answer (or the end of a doomed session) waits for fct_blobstore_done */
  uint64_t written;    /* bytes written and hashed */
  bool finished;       /* the outcome is known: */
  int status;          /* FCT_PUTACK_STORED, _BAD_HASH or _IO */
  char note[160];
} upload_t;

typedef struct
{
  uint8_t sha[FCT_SHA_LEN];
  int64_t ms; /* wall clock; 0: a free slot */
} touch_t;

struct fct_blobstore
{
  char root[FCT_PATH_MAX - 256]; /* leaves room for objects/ab/<64 hex> */
  uint32_t max_uploads;
  uint64_t reserve;
  upload_t *up;
  fct_blobstore_stats_t st;
  uint64_t tmp_seq;
  /* The blob last read: a download is a run of GETs of one blob, and a
   * visible blob never changes (nothing rewrites objects/; FORGET's removal
   * closes it), so its descriptor is kept instead of an open + fstat +
   * close per chunk. */
  int read_fd;
  uint8_t read_sha[FCT_SHA_LEN];
  /* "present" answers (fct_blobstore_touch): FORGET's grace */
  touch_t *touch;
  size_t touch_cap, touch_n;
  uint64_t read_size;
  fct_blobpool_t *read_pool;
  size_t read_chunk; /* the read pool's buffer size */
  /* ingest threads (NULL queue: none, every chunk written in line) */
  uint32_t *queue; /* indices into up[] of active uploads, a ring of max_uploads */
  uint64_t window; /* bytes a peer may have queued (its credit) */
  size_t qhead, qlen;
  bool stop, thread_up;
  pthread_t *th;
  unsigned nthreads;
  pthread_mutex_t mu;
  pthread_cond_t cv;      /* work for the thread */
  pthread_cond_t done_cv; /* an upload finished */
  int evfd;
};

static int64_t
mono_ms (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

int
fct_blobstore_open (const char *root, uint32_t max_uploads, uint64_t reserve, fct_blobstore_t **bsp,
                    fct_err_t *err)
{
  *bsp = NULL;
  fct_blob_tune_malloc (); /* chunks are received at line rate: facture/blobclient.h */
  if (strlen (root) >= FCT_PATH_MAX - 256)
    return fct_err_set (err, FCT_ERANGE, "%s: blob store path too long", root);
  fct_blobstore_t *bs = calloc (1, sizeof *bs);
  if (!bs)
    return fct_err_set (err, FCT_ENOMEM, "no memory for the blob store");
  snprintf (bs->root, sizeof bs->root, "%s", root);
  bs->read_fd = -1;
  bs->evfd = -1;
  bs->max_uploads = max_uploads ? max_uploads : 64;
  bs->reserve = reserve ? reserve : (256ull << 20);
  bs->up = calloc (bs->max_uploads, sizeof *bs->up);
  char dir[FCT_PATH_MAX];
  if (!bs->up)
    {
      free (bs);
      return fct_err_set (err, FCT_ENOMEM, "no memory for the blob store");
    }
  snprintf (dir, sizeof dir, "%s/objects", root);
  if (fct_mkdir_p (dir, err))
    goto fail;
  snprintf (dir, sizeof dir, "%s/tmp", root);
  if (fct_mkdir_p (dir, err))
    goto fail;
  *bsp = bs;
  return 0;
fail:
  free (bs->up);
  free (bs);
  return -1;
}

static void
session_close (upload_t *u)
{
  if (!u->used)
    return;
  if (u->fd >= 0)
    close (u->fd);
  fct_sha256_destroy (&u->ctx);
  for (task_t *t = u->head, *next; t; t = next)
    {
      next = t->next;
      if (t->hold_free)
        t->hold_free (t->hold);
      free (t);
    }
  memset (u, 0, sizeof *u);
  u->fd = -1;
}

/* No thread has the upload or chunks of it, and it has no outcome yet
 * (one that failed on a thread waits for fct_blobstore_done to answer it):
 * the owner thread may write to it, or end it without losing an answer. */
static bool
settled (fct_blobstore_t *bs, upload_t *u)
{
  if (!bs->thread_up)
    return true;
  pthread_mutex_lock (&bs->mu);
  bool idle = !u->active && !u->head && !u->finished;
  pthread_mutex_unlock (&bs->mu);
  return idle;
}

/* Ends a session now, or, while a thread has chunks of it, marks it to end
 * once they are done with (skipped).  true when it ended now. */
static bool
release (fct_blobstore_t *bs, upload_t *u)
{
  if (bs->thread_up)
    {
      pthread_mutex_lock (&bs->mu);
      bool busy = u->active || u->head;
      if (busy)
        u->doomed = true;
      pthread_mutex_unlock (&bs->mu);
      if (busy)
        return false;
    }
  session_close (u);
  return true;
}

void
fct_blobstore_close (fct_blobstore_t **bsp)
{
  if (!bsp || !*bsp)
    return;
  fct_blobstore_t *bs = *bsp;
  if (bs->thread_up)
    {
      /* Writes and syncs what it was given, then stops; answers not yet
       * collected are dropped with their sessions. */
      pthread_mutex_lock (&bs->mu);
      bs->stop = true;
      pthread_cond_broadcast (&bs->cv);
      pthread_mutex_unlock (&bs->mu);
      for (unsigned i = 0; i < bs->nthreads; i++)
        pthread_join (bs->th[i], NULL);
      free (bs->th);
      pthread_mutex_destroy (&bs->mu);
      pthread_cond_destroy (&bs->cv);
      pthread_cond_destroy (&bs->done_cv);
    }
  if (bs->evfd >= 0)
    close (bs->evfd);
  free (bs->queue);
  for (uint32_t i = 0; i < bs->max_uploads; i++)
    session_close (&bs->up[i]);
  if (bs->read_fd >= 0)
    close (bs->read_fd);
  fct_blobpool_destroy (&bs->read_pool);
  free (bs->touch);
  free (bs->up);
  free (bs);
  *bsp = NULL;
}

int
fct_blobstore_path (const fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN], char *out,
                    size_t cap, fct_err_t *err)
{
  char hex[2 * FCT_SHA_LEN + 1];
  fct_proto_hex (sha, hex);
  int n = snprintf (out, cap, "%s/objects/%.2s/%s", bs->root, hex, hex);
  if (n < 0 || (size_t)n >= cap)
    return fct_err_set (err, FCT_ERANGE, "blob path too long");
  return 0;
}

static void
part_path (const fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN], char *out, size_t cap)
{
  char hex[2 * FCT_SHA_LEN + 1];
  fct_proto_hex (sha, hex);
  snprintf (out, cap, "%s/tmp/%s.part", bs->root, hex);
}

/* Waits until no upload of this blob whose last chunk is in is still on a
 * thread, so that a message that follows a blob's last chunk on its
 * connection (a RESULT or SUBMIT sent without waiting for the PUT_ACK)
 * sees it stored, as it did when the store wrote in line.  Rare:
 * uploaders wait for the PUT_ACK. */
static void
wait_synced (fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN])
{
  if (!bs->thread_up)
    return;
  pthread_mutex_lock (&bs->mu);
  for (uint32_t i = 0; i < bs->max_uploads; i++)
    {
      upload_t *u = &bs->up[i];
      if (u->used && u->syncing && memcmp (u->sha, sha, FCT_SHA_LEN) == 0)
        while (!u->finished)
          pthread_cond_wait (&bs->done_cv, &bs->mu);
    }
  pthread_mutex_unlock (&bs->mu);
}

bool
fct_blobstore_has (fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN], uint64_t *size)
{
  char path[FCT_PATH_MAX];
  struct stat st;
  if (fct_blobstore_path (bs, sha, path, sizeof path, NULL))
    return false;
  if (stat (path, &st) != 0)
    {
      wait_synced (bs, sha);
      if (stat (path, &st) != 0)
        return false;
    }
  if (!S_ISREG (st.st_mode))
    return false;
  if (size)
    *size = (uint64_t)st.st_size;
  return true;
}

/* Moves a verified, synced temporary file into objects/ durably.  Reads
 * only the root: the ingest threads call it too. */
static int
publish_file (const fct_blobstore_t *bs, const char *tmp, const uint8_t sha[FCT_SHA_LEN],
              fct_err_t *err)
{
  char hex[2 * FCT_SHA_LEN + 1], dir[FCT_PATH_MAX - 128], path[FCT_PATH_MAX];
  fct_proto_hex (sha, hex);
  snprintf (dir, sizeof dir, "%s/objects/%.2s", bs->root, hex);
  if (fct_mkdir_p (dir, err))
    return -1;
  snprintf (path, sizeof path, "%s/%s", dir, hex);
  /* Read-only from here on: nothing rewrites an object, and a hard link
   * to it (facture run's results) cannot be edited in place by mistake. */
  if (chmod (tmp, 0444) != 0)
    return fct_err_errno (err, errno, "%s: cannot make the blob read-only", tmp);
  if (rename (tmp, path) != 0)
    return fct_err_errno (err, errno, "%s: cannot move blob into place", path);
  if (fct_fsync_path (dir, true) != 0)
    return fct_err_errno (err, errno, "%s: cannot fsync the blob directory", dir);
  return 0;
}

static int
publish (fct_blobstore_t *bs, const char *tmp, const uint8_t sha[FCT_SHA_LEN], fct_err_t *err)
{
  if (publish_file (bs, tmp, sha, err))
    return -1;
  bs->st.stored++;
  return 0;
}

static void
wake (fct_blobstore_t *bs)
{
  uint64_t one = 1;
  if (write (bs->evfd, &one, sizeof one) < 0)
    {
      /* Only a full counter (2^64 - 2 wakes) fails; the flags stay set. */
    }
}

/* Writes a chunk at off and adds it to the running digest:
 * FCT_PUTACK_MORE, or _IO with the note. */
static int
write_chunk (upload_t *u, uint64_t off, const uint8_t *data, size_t len, char *note, size_t cap)
{
  size_t done = 0;
  while (done < len)
    {
      size_t piece = len - done < FCT_BLOB_WRITE_PIECE ? len - done : FCT_BLOB_WRITE_PIECE;
      ssize_t n = pwrite (u->fd, data + done, piece, (off_t)(off + done));
      if (n < 0 && errno == EINTR)
        continue;
      if (n <= 0)
        {
          snprintf (note, cap, "write failed: %s", n < 0 ? strerror (errno) : "no space");
          return FCT_PUTACK_IO;
        }
      done += (size_t)n;
    }
  fct_sha256_update (u->ctx, data, len, NULL);
  return FCT_PUTACK_MORE;
}

/* After the last chunk: the digest compared, then the file fsynced and
 * moved into objects/ (FCT_PUTACK_STORED); on a mismatch it is removed
 * (_BAD_HASH).  Reads only the root of bs: the ingest threads call it. */
static int
finish (const fct_blobstore_t *bs, upload_t *u, char *note, size_t cap)
{
  uint8_t got[FCT_SHA_LEN];
  char part[FCT_PATH_MAX];
  part_path (bs, u->sha, part, sizeof part);
  fct_err_t e;
  fct_err_clear (&e);
  if (fct_sha256_final (u->ctx, got, &e))
    {
      snprintf (note, cap, "cannot hash the upload: %s", e.msg);
      return FCT_PUTACK_IO;
    }
  if (memcmp (got, u->sha, FCT_SHA_LEN) != 0)
    {
      unlink (part);
      char hex[2 * FCT_SHA_LEN + 1];
      fct_proto_hex (got, hex);
      snprintf (note, cap, "the bytes hash to %s, not to the blob's name; discarded", hex);
      return FCT_PUTACK_BAD_HASH;
    }
  if (fsync (u->fd) != 0)
    {
      snprintf (note, cap, "cannot fsync the upload: %s", strerror (errno));
      return FCT_PUTACK_IO;
    }
  if (publish_file (bs, part, u->sha, &e))
    {
      snprintf (note, cap, "%s", e.msg);
      return FCT_PUTACK_IO;
    }
  return FCT_PUTACK_STORED;
}

/* An ingest thread: takes an upload from the ready ring and writes its
 * queued chunks in order, the last one also hashed, synced and published,
 * until none is left, or after FAIR_CHUNKS of them when other uploads wait
 * (more uploads than threads take turns); one upload is on one thread at a
 * time. */
static void *
ingest_main (void *arg)
{
  fct_blobstore_t *bs = arg;
  pthread_mutex_lock (&bs->mu);
  for (;;)
    {
      while (bs->qlen == 0 && !bs->stop)
        pthread_cond_wait (&bs->cv, &bs->mu);
      if (bs->qlen == 0)
        break; /* stopping, nothing left */
      upload_t *u = &bs->up[bs->queue[bs->qhead]];
      bs->qhead = (bs->qhead + 1) % bs->max_uploads;
      bs->qlen--;
      for (unsigned turn = 0; u->head; turn++)
        {
          if (turn == FAIR_CHUNKS && bs->qlen > 0)
            {
              /* Others wait for a thread: this one goes to the back of the
               * ring (still active, so no other thread has it meanwhile). */
              bs->queue[(bs->qhead + bs->qlen) % bs->max_uploads] = (uint32_t)(u - bs->up);
              bs->qlen++;
              pthread_cond_signal (&bs->cv);
              break;
            }
          task_t *t = u->head;
          u->head = t->next;
          if (!u->head)
            u->tail = NULL;
          bool skip = u->doomed || u->finished;
          pthread_mutex_unlock (&bs->mu);
          /* u->fd and u->ctx are this thread's while u->active. */
          char note[sizeof u->note] = "";
          uint64_t end = t->off + t->len;
          int status = FCT_PUTACK_MORE;
          if (!skip)
            status = write_chunk (u, t->off, t->data, t->len, note, sizeof note);
          if (!skip && status == FCT_PUTACK_MORE && end == u->size)
            status = finish (bs, u, note, sizeof note);
          if (t->hold_free)
            t->hold_free (t->hold);
          free (t);
          pthread_mutex_lock (&bs->mu);
          if (!skip && (status == FCT_PUTACK_MORE || status == FCT_PUTACK_STORED))
            u->written = end;
          if (!skip && status != FCT_PUTACK_MORE)
            {
              u->finished = true;
              u->status = status;
              memcpy (u->note, note, sizeof note);
              pthread_cond_broadcast (&bs->done_cv);
            }
          u->notify = true;
          wake (bs);
        }
      /* Still under mu since the last chunk's notify: fct_blobstore_done
       * sees the upload let go together with its last answer. */
      if (!u->head)
        u->active = false;
    }
  pthread_mutex_unlock (&bs->mu);
  return NULL;
}

int
fct_blobstore_start_threads (fct_blobstore_t *bs, unsigned threads, uint32_t window, int *fd,
                             fct_err_t *err)
{
  *fd = -1;
  if (bs->thread_up)
    {
      *fd = bs->evfd;
      return 0;
    }
  if (threads < 1)
    threads = 1;
  bs->window = window ? window : FCT_BLOB_WINDOW_DEFAULT;
  bs->queue = calloc (bs->max_uploads, sizeof *bs->queue);
  bs->th = calloc (threads, sizeof *bs->th);
  bs->evfd = eventfd (0, EFD_NONBLOCK | EFD_CLOEXEC);
  if (!bs->queue || !bs->th || bs->evfd < 0)
    {
      int e = bs->evfd < 0 ? errno : ENOMEM;
      free (bs->queue);
      free (bs->th);
      bs->queue = NULL;
      bs->th = NULL;
      if (bs->evfd >= 0)
        close (bs->evfd);
      bs->evfd = -1;
      return fct_err_errno (err, e, "blob store: cannot start its ingest threads");
    }
  pthread_mutex_init (&bs->mu, NULL);
  pthread_cond_init (&bs->cv, NULL);
  pthread_cond_init (&bs->done_cv, NULL);
  int rc = 0;
  bs->nthreads = 0;
  while (bs->nthreads < threads
         && (rc = pthread_create (&bs->th[bs->nthreads], NULL, ingest_main, bs)) == 0)
    bs->nthreads++;
  if (bs->nthreads == 0)
    {
      pthread_mutex_destroy (&bs->mu);
      pthread_cond_destroy (&bs->cv);
      pthread_cond_destroy (&bs->done_cv);
      free (bs->queue);
      free (bs->th);
      bs->queue = NULL;
      bs->th = NULL;
      close (bs->evfd);
      bs->evfd = -1;
      return fct_err_errno (err, rc, "blob store: cannot start its ingest threads");
    }
  bs->thread_up = true;
  *fd = bs->evfd;
  return 0;
}

size_t
fct_blobstore_done (fct_blobstore_t *bs, fct_blob_done_t *out, size_t cap)
{
  if (!bs->thread_up)
    return 0;
  uint64_t v;
  if (read (bs->evfd, &v, sizeof v) < 0)
    {
      /* EAGAIN: nothing signalled since the last call; the flags decide. */
    }
  size_t n = 0;
  bool more = false;
  pthread_mutex_lock (&bs->mu);
  for (uint32_t i = 0; i < bs->max_uploads; i++)
    {
      upload_t *u = &bs->up[i];
      if (!u->used || !u->notify)
        continue;
      if (n == cap)
        {
          more = true; /* the rest at the next call */
          break;
        }
      u->notify = false;
      /* A finished or doomed upload ends once its thread lets go of it (the
       * thread sets notify again then); a doomed one is not answered. */
      bool ends = !u->active && (u->finished || u->doomed);
      fct_blob_done_t *o = &out[n];
      if (u->finished && !u->doomed)
        {
          if (!ends)
            continue;
          o->status = u->status;
          o->offset = u->status == FCT_PUTACK_STORED ? u->size : 0;
          snprintf (o->note, sizeof o->note, "%s", u->note);
          if (u->status == FCT_PUTACK_STORED)
            bs->st.stored++;
          if (u->status == FCT_PUTACK_BAD_HASH)
            bs->st.bad_hash++;
        }
      else if (!u->doomed && u->written > u->acked)
        {
          o->status = FCT_PUTACK_MORE;
          o->offset = u->acked = u->written;
          o->note[0] = 0;
        }
      else
        o = NULL;
      if (o)
        {
          memcpy (o->owner, u->owner, u->owner_len);
          o->owner_len = u->owner_len;
          memcpy (o->sha, u->sha, FCT_SHA_LEN);
          o->tag = u->tag;
          n++;
        }
      if (ends)
        session_close (u);
    }
  pthread_mutex_unlock (&bs->mu);
  if (more)
    wake (bs);
  return n;
}

/* An upload that takes no chunk and no new PUT_BEGIN yet: its last chunk is
 * in, or it waits for a thread to let go of it. */
static bool
busy (const upload_t *u)
{
  return u->used && (u->syncing || u->doomed);
}

static upload_t *
find (fct_blobstore_t *bs, const void *owner, size_t owner_len, const uint8_t sha[FCT_SHA_LEN],
      upload_t **same_blob)
{
  if (same_blob)
    *same_blob = NULL;
  for (uint32_t i = 0; i < bs->max_uploads; i++)
    {
      upload_t *u = &bs->up[i];
      if (!u->used || memcmp (u->sha, sha, FCT_SHA_LEN) != 0)
        continue;
      if (u->owner_len == owner_len && memcmp (u->owner, owner, owner_len) == 0)
        return u;
      if (same_blob)
        *same_blob = u;
    }
  return NULL;
}

static bool
is_empty_sha (const uint8_t sha[FCT_SHA_LEN])
{
  uint8_t e[FCT_SHA_LEN];
  return fct_sha256 (NULL, 0, e, NULL) == 0 && memcmp (e, sha, FCT_SHA_LEN) == 0;
}

int
fct_blobstore_put_begin (fct_blobstore_t *bs, const void *owner, size_t owner_len,
                         const uint8_t sha[FCT_SHA_LEN], uint64_t size, int *status,
                         uint64_t *offset, char *note, size_t cap, fct_err_t *err)
{
  *offset = 0;
  note[0] = 0;
  *status = FCT_PUT_REFUSED;
  if (owner_len > FCT_PROTO_PEER_MAX)
    {
      snprintf (note, cap, "owner id too long");
      return 0;
    }
  if (fct_blobstore_has (bs, sha, NULL))
    {
      *status = FCT_PUT_PRESENT;
      *offset = size;
      return 0;
    }
  if (size == 0)
    {
      if (!is_empty_sha (sha))
        {
          bs->st.refused++;
          snprintf (note, cap, "size 0 but the digest is not that of no bytes");
          return 0;
        }
      if (fct_blobstore_put_bytes (bs, "", 0, (uint8_t[FCT_SHA_LEN]){ 0 }, err))
        return -1;
      *status = FCT_PUT_PRESENT;
      return 0;
    }
  upload_t *other = NULL, *u = find (bs, owner, owner_len, sha, &other);
  int64_t now = mono_ms ();
  /* An upload ended while a thread had its chunks goes once they are done. */
  if (u && u->doomed && release (bs, u))
    u = NULL;
  if (other && other->doomed && release (bs, other))
    other = NULL;
  if ((u && busy (u)) || (!u && other && busy (other)))
    {
      bs->st.refused++;
      *status = FCT_PUT_BUSY;
      snprintf (note, cap, "%s",
                (u ? u : other)->syncing
                    ? "this blob is complete and being made durable; retry in a moment"
                    : NOTE_STILL_WRITTEN);
      return 0;
    }
  if (!u && other)
    {
      /* Idle and settled: taken over (a backlog on a thread is not idle). */
      if (now - other->last_ms < IDLE_TAKEOVER_MS || !settled (bs, other)
          || !release (bs, other))
        {
          bs->st.refused++;
          *status = FCT_PUT_BUSY;
          snprintf (note, cap, "this blob is being uploaded by another connection; retry later");
          return 0;
        }
    }
  /* A new PUT_BEGIN restarts the session from the file. */
  if (u && !release (bs, u))
    {
      bs->st.refused++;
      *status = FCT_PUT_BUSY;
      snprintf (note, cap, "%s", NOTE_STILL_WRITTEN);
      return 0;
    }
  uint64_t avail = fct_blobstore_free_bytes (bs);
  if (avail != UINT64_MAX)
    {
      if (avail < bs->reserve || size > avail - bs->reserve)
        {
          bs->st.refused++;
          snprintf (note, cap,
                    "disk full on the coordinator: %llu MB free, the blob needs %llu MB and "
                    "%llu MB are kept free (disk_reserve_mb); free some space there",
                    (unsigned long long)(avail >> 20), (unsigned long long)(size >> 20),
                    (unsigned long long)(bs->reserve >> 20));
          return 0;
        }
    }
  u = NULL;
  for (uint32_t i = 0; i < bs->max_uploads && !u; i++)
    if (!bs->up[i].used)
      u = &bs->up[i];
  if (!u)
    {
      /* Evict the longest-idle session if it is idle long enough. */
      upload_t *old = NULL;
      for (uint32_t i = 0; i < bs->max_uploads; i++)
        if (!busy (&bs->up[i]) && (!old || bs->up[i].last_ms < old->last_ms))
          old = &bs->up[i];
      if (old && now - old->last_ms >= IDLE_TAKEOVER_MS && settled (bs, old) && release (bs, old))
        u = old;
      else
        {
          bs->st.refused++;
          *status = FCT_PUT_BUSY;
          snprintf (note, cap, "%u uploads in progress (the limit); retry later", bs->max_uploads);
          return 0;
        }
    }
  char part[FCT_PATH_MAX];
  part_path (bs, sha, part, sizeof part);
  int fd = open (part, O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0)
    {
      snprintf (note, cap, "cannot create the upload file");
      return fct_err_errno (err, errno, "%s: cannot create", part);
    }
  struct stat st;
  if (fstat (fd, &st) != 0)
    {
      close (fd);
      return fct_err_errno (err, errno, "%s: cannot stat", part);
    }
  uint64_t have = (uint64_t)st.st_size;
  if (have > size)
    {
      if (ftruncate (fd, 0) != 0)
        {
          close (fd);
          return fct_err_errno (err, errno, "%s: cannot truncate", part);
        }
      have = 0;
    }
  fct_sha256_t *ctx = NULL;
  if (fct_sha256_new (&ctx, err))
    {
      close (fd);
      return -1;
    }
  /* Re-hash what an earlier connection left. */
  if (have)
    {
      uint8_t *buf = malloc (COPY_CHUNK);
      uint64_t done = 0;
      while (buf && done < have)
        {
          size_t want = have - done < COPY_CHUNK ? (size_t)(have - done) : COPY_CHUNK;
          ssize_t n = pread (fd, buf, want, (off_t)done);
          if (n <= 0)
            break;
          fct_sha256_update (ctx, buf, (size_t)n, NULL);
          done += (uint64_t)n;
        }
      free (buf);
      if (done != have)
        {
          fct_sha256_destroy (&ctx);
          close (fd);
          snprintf (note, cap, "cannot read the partial upload");
          return fct_err_set (err, FCT_EIO, "%s: cannot re-read the partial upload", part);
        }
      bs->st.resumed++;
    }
  u->used = true;
  memcpy (u->owner, owner, owner_len);
  u->owner_len = owner_len;
  memcpy (u->sha, sha, FCT_SHA_LEN);
  u->size = size;
  u->offset = have;
  u->written = u->acked = have;
  u->fd = fd;
  u->ctx = ctx;
  u->last_ms = now;
  *offset = have;
  *status = FCT_PUT_SEND;
  return 0;
}

/* Hands a chunk that fits its upload to the ingest threads. */
static int
queue_chunk (fct_blobstore_t *bs, upload_t *u, const uint8_t *data, size_t len, void **hold,
             void (**hold_free) (void *), uint64_t tag, int *status, char *note, size_t cap)
{
  /* Credit is counted against the answers sent: what docs/protocol.md
   * asks of an uploader, and it bounds the bytes queued here. */
  if (u->offset - u->acked + len > bs->window)
    {
      *status = FCT_PUTACK_RESYNC;
      snprintf (note, cap,
                "more than the window of %llu bytes sent before their PUT_ACK; send PUT_BEGIN",
                (unsigned long long)bs->window);
      release (bs, u);
      return 0;
    }
  task_t *t = malloc (sizeof *t);
  if (t && !*hold)
    {
      /* Bytes the caller keeps: copied. */
      uint8_t *copy = malloc (len ? len : 1);
      if (copy)
        memcpy (copy, data, len);
      *hold = copy;
      *hold_free = free;
      data = copy;
    }
  if (!t || !*hold)
    {
      free (t);
      *status = FCT_PUTACK_IO;
      snprintf (note, cap, "no memory for a %zu-byte chunk", len);
      release (bs, u);
      return -1;
    }
  *t = (task_t){
    .off = u->offset, .data = data, .len = len, .hold = *hold, .hold_free = *hold_free
  };
  pthread_mutex_lock (&bs->mu);
  if (u->tail)
    u->tail->next = t;
  else
    u->head = t;
  u->tail = t;
  if (!u->active)
    {
      u->active = true;
      bs->queue[(bs->qhead + bs->qlen) % bs->max_uploads] = (uint32_t)(u - bs->up);
      bs->qlen++;
      pthread_cond_signal (&bs->cv);
    }
  pthread_mutex_unlock (&bs->mu);
  *hold = NULL; /* the thread's now */
  u->offset += len;
  u->tag = tag;
  u->syncing = u->offset == u->size;
  *status = FCT_PUTACK_QUEUED;
  return 0;
}

/* With the threads, a chunk the owner thread still writes itself: when
 * its upload is the only one in progress, settled, and the
 * chunk is not its last (whose fsync must not hold the loop).  One upload
 * alone gains nothing from a thread but a hand-off per chunk (bench_farm
 * (b) on 2 cores: 0.91x the bytes per second); several at once gain the
 * cores. */
static bool
in_line (fct_blobstore_t *bs, upload_t *u, size_t len)
{
  if (u->offset + len == u->size)
    return false;
  for (uint32_t i = 0; i < bs->max_uploads; i++)
    if (&bs->up[i] != u && bs->up[i].used && !busy (&bs->up[i]))
      return false;
  return settled (bs, u);
}

int
fct_blobstore_put_chunk (fct_blobstore_t *bs, const void *owner, size_t owner_len,
                         const uint8_t sha[FCT_SHA_LEN], uint64_t offset, const uint8_t *data,
                         size_t len, void *hold, void (*hold_free) (void *), uint64_t tag,
                         int *status, uint64_t *next, char *note, size_t cap)
{
  note[0] = 0;
  int rc = 0;
  upload_t *u = find (bs, owner, owner_len, sha, NULL);
  *next = 0;
  *status = FCT_PUTACK_RESYNC;
  if (!u || u->doomed)
    snprintf (note, cap, "no upload of this blob in progress on this connection; send PUT_BEGIN");
  else if (u->syncing)
    {
      *next = u->size;
      snprintf (note, cap, "the blob is complete and being made durable; send PUT_BEGIN");
    }
  else if (offset != u->offset || len > u->size - u->offset)
    {
      *next = u->offset;
      snprintf (note, cap, "chunk at %llu+%zu, expected offset %llu of %llu",
                (unsigned long long)offset, len, (unsigned long long)u->offset,
                (unsigned long long)u->size);
      release (bs, u);
    }
  else if (bs->thread_up && !in_line (bs, u, len))
    {
      rc = queue_chunk (bs, u, data, len, &hold, &hold_free, tag, status, note, cap);
      if (*status == FCT_PUTACK_QUEUED)
        {
          bs->st.bytes_in += len;
          u->last_ms = mono_ms ();
        }
      *next = *status == FCT_PUTACK_QUEUED ? offset + len : offset;
    }
  else
    {
      /* In line: written, and (without the threads) after the last chunk
       * verified, durable and visible, before the answer. */
      *status = write_chunk (u, offset, data, len, note, cap);
      if (*status == FCT_PUTACK_MORE)
        {
          u->offset += len;
          u->written = u->acked = u->offset; /* answered now */
          u->last_ms = mono_ms ();
          bs->st.bytes_in += len;
          *next = u->offset;
          if (u->offset == u->size)
            *status = finish (bs, u, note, cap);
        }
      if (*status == FCT_PUTACK_STORED)
        bs->st.stored++;
      if (*status == FCT_PUTACK_BAD_HASH)
        bs->st.bad_hash++;
      if (*status != FCT_PUTACK_MORE)
        {
          *next = *status == FCT_PUTACK_STORED ? u->size : 0;
          rc = *status == FCT_PUTACK_IO ? -1 : 0;
          session_close (u);
        }
    }
  if (hold && hold_free)
    hold_free (hold);
  return rc;
}

void
fct_blobstore_drop_owner (fct_blobstore_t *bs, const void *owner, size_t owner_len)
{
  for (uint32_t i = 0; i < bs->max_uploads; i++)
    {
      upload_t *u = &bs->up[i];
      if (u->used && !busy (u) && u->owner_len == owner_len
          && memcmp (u->owner, owner, owner_len) == 0)
        release (bs, u);
    }
}

void
fct_blobstore_read (fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN], uint64_t offset,
                    size_t len, uint8_t *buf, size_t *got, uint64_t *size, int *status)
{
  *got = 0;
  *size = 0;
  if (bs->read_fd < 0 || memcmp (bs->read_sha, sha, FCT_SHA_LEN) != 0)
    {
      char path[FCT_PATH_MAX];
      if (fct_blobstore_path (bs, sha, path, sizeof path, NULL))
        {
          *status = FCT_CHUNK_IO;
          return;
        }
      int fd = open (path, O_RDONLY | O_CLOEXEC);
      if (fd < 0)
        {
          *status = errno == ENOENT ? FCT_CHUNK_NOT_FOUND : FCT_CHUNK_IO;
          return;
        }
      struct stat st;
      if (fstat (fd, &st) != 0)
        {
          close (fd);
          *status = FCT_CHUNK_IO;
          return;
        }
      if (bs->read_fd >= 0)
        close (bs->read_fd);
      bs->read_fd = fd;
      memcpy (bs->read_sha, sha, FCT_SHA_LEN);
      bs->read_size = (uint64_t)st.st_size;
    }
  int fd = bs->read_fd;
  *size = bs->read_size;
  if (offset > *size)
    {
      *status = FCT_CHUNK_RANGE;
      return;
    }
  if (len > *size - offset)
    len = (size_t)(*size - offset);
  size_t done = 0;
  while (done < len)
    {
      ssize_t n = pread (fd, buf + done, len - done, (off_t)(offset + done));
      if (n < 0 && errno == EINTR)
        continue;
      if (n <= 0)
        break;
      done += (size_t)n;
    }
  if (done != len)
    {
      close (bs->read_fd); /* reopened at the next GET */
      bs->read_fd = -1;
      *status = FCT_CHUNK_IO;
      return;
    }
  *got = done;
  bs->st.bytes_out += done;
  *status = FCT_CHUNK_OK;
}

/* Copies from fd_in (or a buffer) into a new temporary file, hashing. */
static int
store_stream (fct_blobstore_t *bs, int fd_in, const void *data, size_t len, const char *what,
              uint8_t sha[FCT_SHA_LEN], fct_err_t *err)
{
  char tmp[FCT_PATH_MAX];
  snprintf (tmp, sizeof tmp, "%s/tmp/import-%ld-%llu.tmp", bs->root, (long)getpid (),
            (unsigned long long)bs->tmp_seq++);
  int fd = open (tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0)
    return fct_err_errno (err, errno, "%s: cannot create", tmp);
  fct_sha256_t *ctx = NULL;
  uint8_t *buf = fd_in >= 0 ? malloc (COPY_CHUNK) : NULL;
  int rc = fct_sha256_new (&ctx, err);
  if (!rc && fd_in >= 0 && !buf)
    rc = fct_err_set (err, FCT_ENOMEM, "no memory to copy %s", what);
  size_t off = 0;
  while (!rc)
    {
      const uint8_t *p;
      ssize_t n;
      if (fd_in >= 0)
        {
          n = read (fd_in, buf, COPY_CHUNK);
          if (n < 0 && errno == EINTR)
            continue;
          if (n < 0)
            {
              rc = fct_err_errno (err, errno, "%s: read failed", what);
              break;
            }
          p = buf;
        }
      else
        {
          n = (ssize_t)(len - off > COPY_CHUNK ? COPY_CHUNK : len - off);
          p = (const uint8_t *)data + off;
          off += (size_t)n;
        }
      if (n == 0)
        break;
      fct_sha256_update (ctx, p, (size_t)n, NULL);
      rc = fct_write_full (fd, p, (size_t)n, -1, FCT_BLOB_WRITE_PIECE, tmp, err);
    }
  if (!rc && fsync (fd) != 0)
    rc = fct_err_errno (err, errno, "%s: fsync failed", tmp);
  if (close (fd) != 0 && !rc)
    rc = fct_err_errno (err, errno, "%s: close failed", tmp);
  if (!rc)
    rc = fct_sha256_final (ctx, sha, err);
  fct_sha256_destroy (&ctx);
  free (buf);
  if (!rc && fct_blobstore_has (bs, sha, NULL))
    {
      unlink (tmp);
      return 0;
    }
  if (!rc)
    rc = publish (bs, tmp, sha, err);
  if (rc)
    unlink (tmp);
  return rc;
}

int
fct_blobstore_put_file (fct_blobstore_t *bs, const char *path, uint8_t sha[FCT_SHA_LEN],
                        fct_err_t *err)
{
  int fd = open (path, O_RDONLY | O_CLOEXEC);
  if (fd < 0)
    return fct_err_errno (err, errno, "%s: cannot open", path);
  int rc = store_stream (bs, fd, NULL, 0, path, sha, err);
  close (fd);
  return rc;
}

int
fct_blobstore_put_bytes (fct_blobstore_t *bs, const void *data, size_t len,
                         uint8_t sha[FCT_SHA_LEN], fct_err_t *err)
{
  return store_stream (bs, -1, data, len, "buffer", sha, err);
}

fct_blobpool_t *
fct_blobstore_read_pool (fct_blobstore_t *bs, size_t chunk_max)
{
  if (!bs->read_pool && chunk_max >= FCT_PROTO_CHUNK_MIN && chunk_max <= FCT_PROTO_CHUNK_MAX)
    {
      unsigned n = (unsigned)(READ_POOL_BYTES / chunk_max);
      if (fct_blobpool_new (chunk_max, n ? n : 1, &bs->read_pool, NULL) != 0)
        bs->read_pool = NULL;
      else
        bs->read_chunk = chunk_max;
    }
  /* Its buffers must hold what the caller will read into them. */
  return chunk_max <= bs->read_chunk ? bs->read_pool : NULL;
}

void
fct_blobstore_stats (const fct_blobstore_t *bs, fct_blobstore_stats_t *st)
{
  *st = bs->st;
}

static int64_t
wall_ms (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_REALTIME, &ts);
  return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* The "present" answers: an open-addressing table keyed by digest. */
#define TOUCH_MAX ((size_t)1 << 20)

static size_t
touch_slot (const touch_t *t, size_t cap, const uint8_t sha[FCT_SHA_LEN])
{
  uint64_t h;
  memcpy (&h, sha, sizeof h); /* a digest: its bytes are already uniform */
  size_t i = (size_t)h & (cap - 1);
  while (t[i].ms && memcmp (t[i].sha, sha, FCT_SHA_LEN) != 0)
    i = (i + 1) & (cap - 1);
  return i;
}

/* Doubles the table (to TOUCH_MAX); at TOUCH_MAX keeps the newer half. */
static void
touch_grow (fct_blobstore_t *bs)
{
  size_t cap = bs->touch_cap ? bs->touch_cap * 2 : 1024;
  int64_t keep_after = 0;
  if (cap > 2 * TOUCH_MAX)
    {
      cap = 2 * TOUCH_MAX;
      int64_t lo = INT64_MAX, hi = 0; /* the median time, roughly: the midpoint */
      for (size_t i = 0; i < bs->touch_cap; i++)
        if (bs->touch[i].ms)
          {
            lo = bs->touch[i].ms < lo ? bs->touch[i].ms : lo;
            hi = bs->touch[i].ms > hi ? bs->touch[i].ms : hi;
          }
      keep_after = lo + (hi - lo) / 2;
    }
  touch_t *n = calloc (cap, sizeof *n);
  if (!n)
    return; /* keep the old table: FORGET is only more careful */
  size_t count = 0;
  for (size_t i = 0; i < bs->touch_cap; i++)
    if (bs->touch[i].ms > keep_after)
      {
        n[touch_slot (n, cap, bs->touch[i].sha)] = bs->touch[i];
        count++;
      }
  free (bs->touch);
  bs->touch = n;
  bs->touch_cap = cap;
  bs->touch_n = count;
}

void
fct_blobstore_touch (fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN])
{
  if (2 * (bs->touch_n + 1) > bs->touch_cap)
    touch_grow (bs);
  if (2 * (bs->touch_n + 1) > bs->touch_cap)
    return;
  size_t i = touch_slot (bs->touch, bs->touch_cap, sha);
  if (!bs->touch[i].ms)
    {
      memcpy (bs->touch[i].sha, sha, FCT_SHA_LEN);
      bs->touch_n++;
    }
  bs->touch[i].ms = wall_ms ();
}

/* When the blob was last answered present (0: not in this process). */
static int64_t
touched_ms (const fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN])
{
  if (!bs->touch_cap)
    return 0;
  return bs->touch[touch_slot (bs->touch, bs->touch_cap, sha)].ms;
}

int
fct_blobstore_remove (fct_blobstore_t *bs, const uint8_t sha[FCT_SHA_LEN], int64_t grace_ms,
                      bool by_upload, int *outcome, uint64_t *bytes, fct_err_t *err)
{
  *outcome = FCT_BLOB_ABSENT;
  *bytes = 0;
  char path[FCT_PATH_MAX];
  if (fct_blobstore_path (bs, sha, path, sizeof path, err))
    return -1;
  struct stat st;
  if (stat (path, &st) != 0)
    return errno == ENOENT ? 0 : fct_err_errno (err, errno, "%s: cannot read the blob", path);
  int64_t now = wall_ms ();
  int64_t stored = (int64_t)st.st_mtim.tv_sec * 1000 + st.st_mtim.tv_nsec / 1000000;
  int64_t touched = touched_ms (bs, sha);
  if ((touched && now - touched < grace_ms) || (by_upload && now - stored < grace_ms))
    {
      *outcome = FCT_BLOB_RECENT;
      return 0;
    }
  if (unlink (path) != 0)
    return errno == ENOENT ? 0 : fct_err_errno (err, errno, "%s: cannot delete the blob", path);
  if (bs->read_fd >= 0 && memcmp (bs->read_sha, sha, FCT_SHA_LEN) == 0)
    {
      close (bs->read_fd);
      bs->read_fd = -1;
    }
  *outcome = FCT_BLOB_REMOVED;
  *bytes = (uint64_t)st.st_size;
  return 0;
}

int
fct_blobstore_each (fct_blobstore_t *bs, int prefix, int (*fn) (void *ctx, const uint8_t *sha),
                    void *ctx, fct_err_t *err)
{
  char sub[FCT_PATH_MAX];
  snprintf (sub, sizeof sub, "%s/objects/%02x", bs->root, prefix & 0xff);
  if (!fct_is_dir (sub))
    return 0;
  char **names = NULL;
  size_t n = 0;
  if (fct_list_files (sub, NULL, &names, &n, err))
    return -1;
  int rc = 0;
  for (size_t k = 0; k < n && rc == 0; k++)
    {
      uint8_t sha[FCT_SHA_LEN];
      if (strlen (names[k]) == 2 * FCT_SHA_LEN && fct_proto_unhex (names[k], sha) == 0
          && sha[0] == (prefix & 0xff))
        rc = fn (ctx, sha);
    }
  fct_strv_free (&names, n);
  return rc;
}

uint64_t
fct_blobstore_free_bytes (const fct_blobstore_t *bs)
{
  struct statvfs vfs;
  if (statvfs (bs->root, &vfs) != 0)
    return UINT64_MAX;
  return (uint64_t)vfs.f_bavail * vfs.f_frsize;
}
