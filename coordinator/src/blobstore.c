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
 * The sync threads (fct_blobstore_sync_start, the coordinator's mode): the
 * last chunk of an upload is hashed and checked on the caller's thread;
 * the fsync, the rename and the directory's fsync — milliseconds of disk
 * wait per blob — run on one of the store's threads (sync_threads), so the
 * coordinator serves the other peers meanwhile, and the uploads of
 * several peers are made durable side by side (their fsyncs share the
 * device's queue and the file system's journal commits) instead of each
 * waiting behind the others'.  The session stays in the table (owner, blob,
 * descriptor) until fct_blobstore_synced hands its outcome back, and while
 * it syncs only that thread touches its descriptor: PUT_BEGIN of the blob
 * answers BUSY, a chunk RESYNC, eviction and drop_owner leave it alone.
 * The queue holds indices into the table (at most max_uploads), behind one
 * mutex; an eventfd is readable while outcomes wait.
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

typedef struct
{
  bool used;
  uint8_t owner[FCT_PROTO_PEER_MAX];
  size_t owner_len;
  uint8_t sha[FCT_SHA_LEN];
  uint64_t size, offset;
  int fd;
  fct_sha256_t *ctx;
  int64_t last_ms;
  /* sync threads */
  bool syncing; /* handed to a sync thread: only that thread touches fd */
  bool synced;  /* its outcome waits for fct_blobstore_synced */
  uint64_t tag;
  int sync_status;
  char sync_note[160];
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
  /* sync threads (NULL queue: synchronous) */
  uint32_t *queue; /* indices into up[], a ring of max_uploads */
  size_t qhead, qlen;
  bool stop, thread_up;
  pthread_t *th;
  unsigned nthreads;
  pthread_mutex_t mu;
  pthread_cond_t cv;      /* work for the thread */
  pthread_cond_t done_cv; /* an upload synced */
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
  memset (u, 0, sizeof *u);
  u->fd = -1;
}

void
fct_blobstore_close (fct_blobstore_t **bsp)
{
  if (!bsp || !*bsp)
    return;
  fct_blobstore_t *bs = *bsp;
  if (bs->thread_up)
    {
      /* Finishes what it was given (durable), then stops; outcomes not
       * yet collected are dropped with their sessions. */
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

/* Waits until no upload of this blob is on a sync thread, so that a
 * message that follows a blob's last chunk on its connection (a RESULT or
 * SUBMIT sent without waiting for the PUT_ACK) sees it stored, as it did
 * when the store synced in line.  Rare: uploaders wait for the PUT_ACK. */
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
        while (!u->synced)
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
 * only the root: the sync threads call it too. */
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

static void *
sync_main (void *arg)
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
      pthread_mutex_unlock (&bs->mu);
      /* u->fd, u->sha are this thread's until synced is set. */
      char part[FCT_PATH_MAX];
      part_path (bs, u->sha, part, sizeof part);
      fct_err_t e;
      fct_err_clear (&e);
      int status = FCT_PUTACK_STORED;
      if (fsync (u->fd) != 0)
        fct_err_errno (&e, errno, "cannot fsync the upload");
      else
        publish_file (bs, part, u->sha, &e);
      if (e.code != FCT_OK)
        status = FCT_PUTACK_IO;
      pthread_mutex_lock (&bs->mu);
      u->sync_status = status;
      snprintf (u->sync_note, sizeof u->sync_note, "%.150s", status == FCT_PUTACK_IO ? e.msg : "");
      u->synced = true;
      pthread_cond_broadcast (&bs->done_cv);
      uint64_t one = 1;
      if (write (bs->evfd, &one, sizeof one) < 0)
        {
          /* Only a full counter (2^64 - 2 wakes) fails; the flag stays set. */
        }
    }
  pthread_mutex_unlock (&bs->mu);
  return NULL;
}

int
fct_blobstore_sync_start (fct_blobstore_t *bs, unsigned threads, int *fd, fct_err_t *err)
{
  *fd = -1;
  if (bs->thread_up)
    {
      *fd = bs->evfd;
      return 0;
    }
  if (threads < 1)
    threads = 1;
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
      return fct_err_errno (err, e, "blob store: cannot start its sync threads");
    }
  pthread_mutex_init (&bs->mu, NULL);
  pthread_cond_init (&bs->cv, NULL);
  pthread_cond_init (&bs->done_cv, NULL);
  int rc = 0;
  bs->nthreads = 0;
  while (bs->nthreads < threads
         && (rc = pthread_create (&bs->th[bs->nthreads], NULL, sync_main, bs)) == 0)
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
      return fct_err_errno (err, rc, "blob store: cannot start its sync threads");
    }
  bs->thread_up = true;
  *fd = bs->evfd;
  return 0;
}

size_t
fct_blobstore_synced (fct_blobstore_t *bs, fct_blob_synced_t *out, size_t cap)
{
  if (!bs->thread_up)
    return 0;
  uint64_t v;
  if (read (bs->evfd, &v, sizeof v) < 0)
    {
      /* EAGAIN: nothing signalled since the last call; the flags decide. */
    }
  size_t n = 0;
  pthread_mutex_lock (&bs->mu);
  for (uint32_t i = 0; i < bs->max_uploads && n < cap; i++)
    {
      upload_t *u = &bs->up[i];
      if (!u->used || !u->synced)
        continue;
      fct_blob_synced_t *o = &out[n++];
      memcpy (o->owner, u->owner, u->owner_len);
      o->owner_len = u->owner_len;
      memcpy (o->sha, u->sha, FCT_SHA_LEN);
      o->size = u->size;
      o->tag = u->tag;
      o->status = u->sync_status;
      snprintf (o->note, sizeof o->note, "%s", u->sync_note);
      if (u->sync_status == FCT_PUTACK_STORED)
        bs->st.stored++;
      session_close (u);
    }
  bool more = false;
  for (uint32_t i = 0; i < bs->max_uploads && !more; i++)
    more = bs->up[i].used && bs->up[i].synced;
  pthread_mutex_unlock (&bs->mu);
  if (more)
    {
      uint64_t one = 1; /* the caller's cap was reached: poll again */
      if (write (bs->evfd, &one, sizeof one) < 0)
        {
        }
    }
  return n;
}

/* A session a sync thread has (or whose outcome waits): hands off. */
static bool
syncing (const upload_t *u)
{
  return u->used && u->syncing;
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
  if ((u && syncing (u)) || (!u && other && syncing (other)))
    {
      bs->st.refused++;
      *status = FCT_PUT_BUSY;
      snprintf (note, cap, "this blob is complete and being made durable; retry in a moment");
      return 0;
    }
  if (!u && other)
    {
      if (now - other->last_ms < IDLE_TAKEOVER_MS)
        {
          bs->st.refused++;
          *status = FCT_PUT_BUSY;
          snprintf (note, cap, "this blob is being uploaded by another connection; retry later");
          return 0;
        }
      session_close (other); /* idle: take over */
    }
  if (u)
    session_close (u); /* a new PUT_BEGIN restarts the session from the file */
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
        if (!syncing (&bs->up[i]) && (!old || bs->up[i].last_ms < old->last_ms))
          old = &bs->up[i];
      if (old && now - old->last_ms >= IDLE_TAKEOVER_MS)
        {
          session_close (old);
          u = old;
        }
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
  u->fd = fd;
  u->ctx = ctx;
  u->last_ms = now;
  *offset = have;
  *status = FCT_PUT_SEND;
  return 0;
}

int
fct_blobstore_put_chunk (fct_blobstore_t *bs, const void *owner, size_t owner_len,
                         const uint8_t sha[FCT_SHA_LEN], uint64_t offset, const uint8_t *data,
                         size_t len, uint64_t tag, int *status, uint64_t *next, char *note,
                         size_t cap)
{
  note[0] = 0;
  upload_t *u = find (bs, owner, owner_len, sha, NULL);
  if (!u)
    {
      *status = FCT_PUTACK_RESYNC;
      *next = 0;
      snprintf (note, cap, "no upload of this blob in progress on this connection; send PUT_BEGIN");
      return 0;
    }
  if (syncing (u))
    {
      *status = FCT_PUTACK_RESYNC;
      *next = u->size;
      snprintf (note, cap, "the blob is complete and being made durable; send PUT_BEGIN");
      return 0;
    }
  *next = u->offset;
  if (offset != u->offset || len > u->size - u->offset)
    {
      *status = FCT_PUTACK_RESYNC;
      snprintf (note, cap, "chunk at %llu+%zu, expected offset %llu of %llu",
                (unsigned long long)offset, len, (unsigned long long)u->offset,
                (unsigned long long)u->size);
      session_close (u);
      return 0;
    }
  size_t done = 0;
  while (done < len)
    {
      size_t piece = len - done < FCT_BLOB_WRITE_PIECE ? len - done : FCT_BLOB_WRITE_PIECE;
      ssize_t n = pwrite (u->fd, data + done, piece, (off_t)(offset + done));
      if (n < 0 && errno == EINTR)
        continue;
      if (n <= 0)
        {
          *status = FCT_PUTACK_IO;
          snprintf (note, cap, "write failed: %s", strerror (errno));
          session_close (u);
          return -1;
        }
      done += (size_t)n;
    }
  fct_sha256_update (u->ctx, data, len, NULL);
  u->offset += len;
  u->last_ms = mono_ms ();
  bs->st.bytes_in += len;
  *next = u->offset;
  if (u->offset < u->size)
    {
      *status = FCT_PUTACK_MORE;
      return 0;
    }
  /* Complete: verified, durable, then visible (the last two on the sync
   * thread when there is one). */
  uint8_t got[FCT_SHA_LEN];
  char part[FCT_PATH_MAX];
  part_path (bs, sha, part, sizeof part);
  fct_err_t e;
  fct_err_clear (&e);
  if (fct_sha256_final (u->ctx, got, &e))
    {
      *status = FCT_PUTACK_IO;
      snprintf (note, cap, "cannot hash the upload: %s", e.msg);
      session_close (u);
      return -1;
    }
  if (memcmp (got, sha, FCT_SHA_LEN) == 0 && bs->thread_up)
    {
      u->syncing = true;
      u->tag = tag;
      pthread_mutex_lock (&bs->mu);
      bs->queue[(bs->qhead + bs->qlen) % bs->max_uploads] = (uint32_t)(u - bs->up);
      bs->qlen++;
      pthread_cond_signal (&bs->cv);
      pthread_mutex_unlock (&bs->mu);
      *status = FCT_PUTACK_SYNCING;
      return 0;
    }
  if (memcmp (got, sha, FCT_SHA_LEN) == 0 && fsync (u->fd) != 0)
    {
      *status = FCT_PUTACK_IO;
      snprintf (note, cap, "cannot fsync the upload: %s", strerror (errno));
      session_close (u);
      return -1;
    }
  session_close (u);
  if (memcmp (got, sha, FCT_SHA_LEN) != 0)
    {
      unlink (part);
      bs->st.bad_hash++;
      *status = FCT_PUTACK_BAD_HASH;
      *next = 0;
      char hex[2 * FCT_SHA_LEN + 1];
      fct_proto_hex (got, hex);
      snprintf (note, cap, "the bytes hash to %s, not to the blob's name; discarded", hex);
      return 0;
    }
  if (publish (bs, part, sha, &e))
    {
      *status = FCT_PUTACK_IO;
      snprintf (note, cap, "%s", e.msg);
      return -1;
    }
  *status = FCT_PUTACK_STORED;
  return 0;
}

void
fct_blobstore_drop_owner (fct_blobstore_t *bs, const void *owner, size_t owner_len)
{
  for (uint32_t i = 0; i < bs->max_uploads; i++)
    {
      upload_t *u = &bs->up[i];
      if (u->used && !u->syncing && u->owner_len == owner_len
          && memcmp (u->owner, owner, owner_len) == 0)
        session_close (u);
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
