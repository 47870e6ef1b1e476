/* proto.c: the FCTP v1 codec (facture/proto.h, docs/protocol.md).
 *
 * Why a table: every command is a fixed sequence of typed fields.  SPECS[]
 * lists, per command, the fields in wire order with their ranges; encode()
 * and decode() both walk it, so the two directions cannot drift apart, and
 * adding a command is one table row plus a line in docs/protocol.md.
 * Checks that involve two fields (a window at least one chunk, a scope and
 * its ids, a data frame and its status) are in cross_check(), used by both
 * directions too.
 *
 * Hostile input is the normal case: the reader never reads past a frame,
 * every count is capped before anything is allocated, every string is
 * checked byte by byte (ids, kinds, paths against their alphabets; text and
 * JSON for valid UTF-8 without NUL), and a body must be consumed exactly.
 * A refused message is cleared as a whole, so no caller can use half of it.
 *
 * Costs: decoding is linear in the message size plus an n log n check of
 * name uniqueness in manifests (n <= 4096).  Bodies are copied once into a
 * fct_buf_t on encode; zmq_send copies again (simple, and small next to the
 * network for the 1 MiB chunks the blob transfer uses).
 */
#include "facture/proto.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <zmq.h>

#include "facture/sha256.h"

/* ---------- field descriptors ---------- */

typedef enum
{
  F_REQ,
  F_SESSION,
  F_OFFSET,
  F_SIZE, /* u64 */
  F_ATTEMPT,
  F_LEASE,
  F_HB,
  F_MEM,
  F_CHUNKMAX,
  F_WINDOW,
  F_LENGTH,
  F_TILES, /* u32 */
  F_SLOTS,
  F_THREADS,
  F_PERMILLE,
  F_STATUS16, /* u16 */
  F_STATUS8,
  F_OUTCOME,
  F_LIVENESS,
  F_PRIORITY,
  F_SCOPE,
  F_FLAGS, /* u8 */
  F_SHA,
  F_WORKER,
  F_JOB,
  F_COLLECTION,
  F_PAINTING,
  F_TILE,
  F_ID, /* id */
  F_KIND,
  F_CODE, /* kind */
  F_TEXT,
  F_KINDS,
  F_REFS,
  F_MANIFEST,
  F_HASHES,
  F_PRESENT, /* lists */
  F_JSON,
  F_JSONBIG,
  F_COUNT_
} fid_t;

static const char *const FNAME[F_COUNT_] = {
  "req",      "session",   "offset", "size",    "attempt",        "lease_ms", "heartbeat_ms",
  "mem_mb",   "chunk_max", "window", "length",  "tiles_expected", "slots",    "threads",
  "permille", "status",    "status", "outcome", "liveness",       "priority", "scope",
  "flags",    "blob",      "worker", "job",     "collection",     "painting", "tile",
  "id",       "kind",      "code",   "text",    "kinds",          "jobs",     "manifest",
  "blobs",    "present",   "json",   "body",
};

/* For integers: the accepted range.  For ids: min 0 means optional (may be
 * empty).  For lists: the accepted count. */
typedef struct
{
  fid_t f;
  uint64_t min, max;
} fspec_t;

#define MAXF 12
typedef struct
{
  fct_cmd_t cmd;
  const char *name;
  bool data; /* a third frame */
  fspec_t f[MAXF];
  int n;
} cspec_t;

#define U32M 0xffffffffull
#define U64M 0xffffffffffffffffull
#define BLOBM FCT_PROTO_BLOB_MAX

static const cspec_t SPECS[] = {
  { FCT_CMD_READY,
    "READY",
    false,
    { { F_WORKER, 1, 0 },
      { F_SLOTS, 1, 1024 },
      { F_THREADS, 1, 4096 },
      { F_MEM, 0, U32M },
      { F_HB, 100, 60000 },
      { F_KINDS, 1, FCT_PROTO_KINDS_MAX },
      { F_REFS, 0, FCT_PROTO_REFS_MAX } },
    7 },
  { FCT_CMD_WELCOME,
    "WELCOME",
    false,
    { { F_SESSION, 0, U64M },
      { F_HB, 100, 60000 },
      { F_LIVENESS, 2, 10 },
      { F_CHUNKMAX, FCT_PROTO_CHUNK_MIN, FCT_PROTO_CHUNK_MAX },
      { F_WINDOW, FCT_PROTO_CHUNK_MIN, FCT_PROTO_WINDOW_MAX } },
    5 },
  { FCT_CMD_HEARTBEAT, "HEARTBEAT", false, { { F_REFS, 0, FCT_PROTO_REFS_MAX } }, 1 },
  { FCT_CMD_DISCONNECT, "DISCONNECT", false, { { F_TEXT, 0, 0 } }, 1 },
  { FCT_CMD_JOB,
    "JOB",
    false,
    { { F_JOB, 1, 0 },
      { F_ATTEMPT, 1, U32M },
      { F_LEASE, 1000, 86400000 },
      { F_KIND, 1, 0 },
      { F_COLLECTION, 0, 0 },
      { F_PAINTING, 1, 0 },
      { F_TILE, 0, 0 },
      { F_PRIORITY, 0, 9 },
      { F_JSON, 0, 0 },
      { F_MANIFEST, 0, FCT_PROTO_MANIFEST_MAX } },
    10 },
  { FCT_CMD_PROGRESS,
    "PROGRESS",
    false,
    { { F_JOB, 1, 0 }, { F_ATTEMPT, 1, U32M }, { F_PERMILLE, 0, 1000 }, { F_TEXT, 0, 0 } },
    4 },
  { FCT_CMD_RESULT,
    "RESULT",
    false,
    { { F_JOB, 1, 0 },
      { F_ATTEMPT, 1, U32M },
      { F_JSON, 0, 0 },
      { F_MANIFEST, 0, FCT_PROTO_MANIFEST_MAX } },
    4 },
  { FCT_CMD_FAIL,
    "FAIL",
    false,
    { { F_JOB, 1, 0 }, { F_ATTEMPT, 1, U32M }, { F_CODE, 1, 0 }, { F_TEXT, 0, 0 } },
    4 },
  { FCT_CMD_RELEASE,
    "RELEASE",
    false,
    { { F_JOB, 1, 0 }, { F_ATTEMPT, 1, U32M }, { F_TEXT, 0, 0 } },
    3 },
  { FCT_CMD_JOB_ACK,
    "JOB_ACK",
    false,
    { { F_JOB, 1, 0 }, { F_ATTEMPT, 1, U32M }, { F_OUTCOME, 0, 6 }, { F_TEXT, 0, 0 } },
    4 },
  { FCT_CMD_ABORT,
    "ABORT",
    false,
    { { F_JOB, 1, 0 }, { F_ATTEMPT, 1, U32M }, { F_TEXT, 0, 0 } },
    3 },
  { FCT_CMD_RECALL,
    "RECALL",
    false,
    { { F_JOB, 1, 0 }, { F_ATTEMPT, 1, U32M }, { F_TEXT, 0, 0 } },
    3 },
  { FCT_CMD_BLOB_HAVE,
    "BLOB_HAVE",
    false,
    { { F_REQ, 0, U64M }, { F_HASHES, 1, FCT_PROTO_HASHES_MAX } },
    2 },
  { FCT_CMD_BLOB_HAVE_REP,
    "BLOB_HAVE_REP",
    false,
    { { F_REQ, 0, U64M }, { F_PRESENT, 1, FCT_PROTO_HASHES_MAX } },
    2 },
  { FCT_CMD_PUT_BEGIN,
    "PUT_BEGIN",
    false,
    { { F_REQ, 0, U64M }, { F_SHA, 0, 0 }, { F_SIZE, 0, BLOBM } },
    3 },
  { FCT_CMD_PUT_STATE,
    "PUT_STATE",
    false,
    { { F_REQ, 0, U64M },
      { F_SHA, 0, 0 },
      { F_STATUS8, 0, 2 },
      { F_OFFSET, 0, BLOBM },
      { F_WINDOW, 0, FCT_PROTO_WINDOW_MAX },
      { F_CHUNKMAX, 0, FCT_PROTO_CHUNK_MAX },
      { F_TEXT, 0, 0 } },
    7 },
  { FCT_CMD_PUT_CHUNK,
    "PUT_CHUNK",
    true,
    { { F_REQ, 0, U64M }, { F_SHA, 0, 0 }, { F_OFFSET, 0, BLOBM } },
    3 },
  { FCT_CMD_PUT_ACK,
    "PUT_ACK",
    false,
    { { F_REQ, 0, U64M },
      { F_SHA, 0, 0 },
      { F_STATUS8, 0, 4 },
      { F_OFFSET, 0, BLOBM },
      { F_TEXT, 0, 0 } },
    5 },
  { FCT_CMD_GET,
    "GET",
    false,
    { { F_REQ, 0, U64M },
      { F_SHA, 0, 0 },
      { F_OFFSET, 0, BLOBM },
      { F_LENGTH, 1, FCT_PROTO_CHUNK_MAX } },
    4 },
  { FCT_CMD_CHUNK,
    "CHUNK",
    true,
    { { F_REQ, 0, U64M },
      { F_SHA, 0, 0 },
      { F_STATUS8, 0, 3 },
      { F_OFFSET, 0, BLOBM },
      { F_SIZE, 0, BLOBM } },
    5 },
  { FCT_CMD_SUBMIT,
    "SUBMIT",
    false,
    { { F_REQ, 0, U64M },
      { F_JOB, 1, 0 },
      { F_KIND, 1, 0 },
      { F_COLLECTION, 0, 0 },
      { F_PAINTING, 1, 0 },
      { F_TILE, 0, 0 },
      { F_JSON, 0, 0 },
      { F_MANIFEST, 0, FCT_PROTO_MANIFEST_MAX } },
    8 },
  { FCT_CMD_DECLARE,
    "DECLARE",
    false,
    { { F_REQ, 0, U64M },
      { F_COLLECTION, 0, 0 },
      { F_PAINTING, 1, 0 },
      { F_TILES, 0, 100000 },
      { F_PRIORITY, 0, 9 },
      { F_JSON, 0, 0 } },
    6 },
  { FCT_CMD_STATUS,
    "STATUS",
    false,
    { { F_REQ, 0, U64M }, { F_SCOPE, 0, 4 }, { F_ID, 0, 0 }, { F_TILE, 0, 0 }, { F_FLAGS, 0, 3 } },
    5 },
  { FCT_CMD_CANCEL,
    "CANCEL",
    false,
    { { F_REQ, 0, U64M }, { F_SCOPE, 0, 4 }, { F_ID, 0, 0 }, { F_TILE, 0, 0 } },
    4 },
  { FCT_CMD_RETRY,
    "RETRY",
    false,
    { { F_REQ, 0, U64M }, { F_SCOPE, 0, 4 }, { F_ID, 0, 0 }, { F_TILE, 0, 0 } },
    4 },
  { FCT_CMD_PRIORITY,
    "PRIORITY",
    false,
    { { F_REQ, 0, U64M }, { F_PAINTING, 1, 0 }, { F_PRIORITY, 0, 9 } },
    3 },
  { FCT_CMD_REPLY,
    "REPLY",
    false,
    { { F_REQ, 0, U64M }, { F_STATUS16, 100, 599 }, { F_TEXT, 0, 0 }, { F_JSONBIG, 0, 0 } },
    4 },
  { FCT_CMD_FORGET,
    "FORGET",
    false,
    { { F_REQ, 0, U64M }, { F_SCOPE, 0, 4 }, { F_ID, 0, 0 }, { F_TILE, 0, 0 } },
    4 },
};
#define NSPECS (sizeof SPECS / sizeof SPECS[0])

static const cspec_t *
spec_of (int cmd)
{
  for (size_t i = 0; i < NSPECS; i++)
    if ((int)SPECS[i].cmd == cmd)
      return &SPECS[i];
  return NULL;
}

const char *
fct_proto_cmd_name (int cmd)
{
  const cspec_t *s = spec_of (cmd);
  return s ? s->name : NULL;
}

const char *
fct_proto_reason_name (fct_proto_reason_t reason)
{
  switch (reason)
    {
    case FCT_BAD_NONE: return "none";
    case FCT_BAD_FRAMES: return "frames";
    case FCT_BAD_SIGNATURE: return "signature";
    case FCT_BAD_VERSION: return "version";
    case FCT_BAD_COMMAND: return "command";
    case FCT_BAD_FIELD: return "field";
    case FCT_BAD_SIZE: return "size";
    default: return "unknown";
    }
}

/* ---------- message lifetime ---------- */

typedef struct
{
  zmq_msg_t frames[3];
  int n;
} hold_t;

void
fct_msg_init (fct_msg_t *m, fct_cmd_t cmd)
{
  memset (m, 0, sizeof *m);
  m->cmd = cmd;
  m->version = FCT_PROTO_VERSION;
}

void
fct_msg_clear (fct_msg_t *m)
{
  if (!m)
    return;
  if (m->owned_)
    {
      free (m->entries);
      free (m->refs);
      free (m->hashes);
      free (m->present);
    }
  fct_msg_hold_free (m->hold_);
  memset (m, 0, sizeof *m);
}

void *
fct_msg_detach (fct_msg_t *m)
{
  void *h = m->hold_;
  m->hold_ = NULL;
  return h;
}

void
fct_msg_hold_free (void *hold)
{
  hold_t *h = hold;
  if (!h)
    return;
  for (int i = 0; i < h->n; i++)
    zmq_msg_close (&h->frames[i]);
  free (h);
}

void
fct_buf_free (fct_buf_t *b)
{
  if (!b)
    return;
  free (b->buf);
  b->buf = NULL;
  b->len = b->cap = 0;
}

/* ---------- character rules ---------- */

static bool
is_alnum (unsigned char c)
{
  return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9');
}

bool
fct_proto_valid_id (const char *s, size_t len)
{
  if (!s || len < 1 || len > FCT_PROTO_ID_MAX || !is_alnum ((unsigned char)s[0]))
    return false;
  for (size_t i = 1; i < len; i++)
    {
      unsigned char c = (unsigned char)s[i];
      if (!is_alnum (c) && !strchr ("._:@+=-", c))
        return false;
      if (c == 0)
        return false;
    }
  return true;
}

bool
fct_proto_valid_kind (const char *s, size_t len)
{
  if (!s || len < 1 || len > FCT_PROTO_KIND_MAX || !(s[0] >= 'a' && s[0] <= 'z'))
    return false;
  for (size_t i = 1; i < len; i++)
    {
      char c = s[i];
      if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_'))
        return false;
    }
  return true;
}

bool
fct_proto_valid_path (const char *s, size_t len)
{
  if (!s || len < 1 || len > FCT_PROTO_PATH_MAX)
    return false;
  size_t start = 0;
  int parts = 0;
  for (size_t i = 0; i <= len; i++)
    {
      if (i == len || s[i] == '/')
        {
          if (++parts > FCT_PROTO_PATH_PARTS || !fct_proto_valid_id (s + start, i - start))
            return false;
          start = i + 1;
        }
    }
  return true;
}

/* Valid UTF-8 (no overlong forms, no surrogates, <= U+10FFFF) without NUL. */
static bool
valid_text (const uint8_t *p, size_t len)
{
  size_t i = 0;
  while (i < len)
    {
      uint8_t c = p[i];
      if (c == 0)
        return false;
      if (c < 0x80)
        {
          i++;
          continue;
        }
      size_t n;
      uint32_t cp;
      if (c >= 0xC2 && c <= 0xDF)
        {
          n = 1;
          cp = c & 0x1F;
        }
      else if (c >= 0xE0 && c <= 0xEF)
        {
          n = 2;
          cp = c & 0x0F;
        }
      else if (c >= 0xF0 && c <= 0xF4)
        {
          n = 3;
          cp = c & 0x07;
        }
      else
        return false;
      if (len - i - 1 < n)
        return false;
      for (size_t k = 1; k <= n; k++)
        {
          uint8_t cc = p[i + k];
          if ((cc & 0xC0) != 0x80)
            return false;
          cp = (cp << 6) | (cc & 0x3F);
        }
      if ((n == 2 && cp < 0x800) || (n == 3 && cp < 0x10000) || cp > 0x10FFFF
          || (cp >= 0xD800 && cp <= 0xDFFF))
        return false;
      i += n + 1;
    }
  return true;
}

/* ---------- field access ---------- */

static uint64_t *
u64_of (fct_msg_t *m, fid_t f)
{
  switch (f)
    {
    case F_REQ: return &m->req;
    case F_SESSION: return &m->session;
    case F_OFFSET: return &m->offset;
    case F_SIZE: return &m->size;
    default: return NULL;
    }
}

static uint32_t *
u32_of (fct_msg_t *m, fid_t f)
{
  switch (f)
    {
    case F_ATTEMPT: return &m->attempt;
    case F_LEASE: return &m->lease_ms;
    case F_HB: return &m->heartbeat_ms;
    case F_MEM: return &m->mem_mb;
    case F_CHUNKMAX: return &m->chunk_max;
    case F_WINDOW: return &m->window;
    case F_LENGTH: return &m->length;
    case F_TILES: return &m->tiles_expected;
    default: return NULL;
    }
}

static uint16_t *
u16_of (fct_msg_t *m, fid_t f)
{
  switch (f)
    {
    case F_SLOTS: return &m->slots;
    case F_THREADS: return &m->threads;
    case F_PERMILLE: return &m->permille;
    case F_STATUS16: return &m->status;
    default: return NULL;
    }
}

static uint8_t *
u8_of (fct_msg_t *m, fid_t f)
{
  switch (f)
    {
    case F_OUTCOME: return &m->outcome;
    case F_LIVENESS: return &m->liveness;
    case F_PRIORITY: return &m->priority;
    case F_SCOPE: return &m->scope;
    case F_FLAGS: return &m->flags;
    default: return NULL;
    }
}

static char *
str_of (fct_msg_t *m, fid_t f)
{
  switch (f)
    {
    case F_WORKER: return m->worker;
    case F_JOB: return m->job;
    case F_COLLECTION: return m->collection;
    case F_PAINTING: return m->painting;
    case F_TILE: return m->tile;
    case F_ID: return m->id;
    case F_KIND: return m->kind;
    case F_CODE: return m->code;
    case F_TEXT: return m->text;
    default: return NULL;
    }
}

static bool
is_id (fid_t f)
{
  return f >= F_WORKER && f <= F_ID;
}

static bool
is_kind (fid_t f)
{
  return f == F_KIND || f == F_CODE;
}

/* ---------- checks shared by both directions ---------- */

static int
range_err (const cspec_t *s, const fspec_t *fs, uint64_t v, fct_proto_reason_t *reason,
           fct_err_t *err)
{
  if (reason)
    *reason = FCT_BAD_FIELD;
  return fct_err_set (err, FCT_EPROTO, "%s.%s: %llu is out of range %llu..%llu", s->name,
                      FNAME[fs->f], (unsigned long long)v, (unsigned long long)fs->min,
                      (unsigned long long)fs->max);
}

static int
field_err (const cspec_t *s, fid_t f, fct_proto_reason_t r, fct_proto_reason_t *reason,
           fct_err_t *err, const char *what)
{
  if (reason)
    *reason = r;
  return fct_err_set (err, FCT_EPROTO, "%s.%s: %s", s->name, FNAME[f], what);
}

static int
cmp_names (const void *a, const void *b)
{
  const fct_entry_t *const *x = a, *const *y = b;
  return strcmp ((*x)->name, (*y)->name);
}

/* Names in a manifest must be unique (they become files in one folder). */
static int
check_unique (const cspec_t *s, const fct_entry_t *e, size_t n, fct_proto_reason_t *reason,
              fct_err_t *err)
{
  if (n < 2)
    return 0;
  const fct_entry_t **v = malloc (n * sizeof *v);
  if (!v)
    return fct_err_set (err, FCT_ENOMEM, "%s.manifest: no memory to check %zu names", s->name, n);
  for (size_t i = 0; i < n; i++)
    v[i] = &e[i];
  qsort (v, n, sizeof *v, cmp_names);
  int rc = 0;
  for (size_t i = 1; i < n; i++)
    if (strcmp (v[i - 1]->name, v[i]->name) == 0)
      {
        if (reason)
          *reason = FCT_BAD_FIELD;
        rc = fct_err_set (err, FCT_EPROTO, "%s.manifest: name \"%s\" appears twice", s->name,
                          v[i]->name);
        break;
      }
  free (v);
  return rc;
}

static int
cross_check (const cspec_t *s, const fct_msg_t *m, size_t data_len, fct_proto_reason_t *reason,
             fct_err_t *err)
{
  switch (s->cmd)
    {
    case FCT_CMD_WELCOME:
      if (m->window < m->chunk_max)
        return field_err (s, F_WINDOW, FCT_BAD_FIELD, reason, err, "smaller than chunk_max");
      break;
    case FCT_CMD_PUT_STATE:
      if (m->status == FCT_PUT_SEND
          && (m->chunk_max < FCT_PROTO_CHUNK_MIN || m->window < m->chunk_max))
        return field_err (s, F_WINDOW, FCT_BAD_FIELD, reason, err,
                          "status send needs chunk_max >= 4096 and window >= chunk_max");
      break;
    case FCT_CMD_PUT_CHUNK:
      if (data_len < 1 || data_len > FCT_PROTO_CHUNK_MAX)
        return field_err (s, F_OFFSET, FCT_BAD_SIZE, reason, err,
                          "data frame must hold 1..4194304 bytes");
      if (m->offset + data_len > FCT_PROTO_BLOB_MAX)
        return field_err (s, F_OFFSET, FCT_BAD_FIELD, reason, err, "chunk ends beyond 64 GiB");
      break;
    case FCT_CMD_CHUNK:
      if (data_len > FCT_PROTO_CHUNK_MAX)
        return field_err (s, F_OFFSET, FCT_BAD_SIZE, reason, err, "data frame over 4194304 bytes");
      if (m->status != FCT_CHUNK_OK && data_len)
        return field_err (s, F_STATUS8, FCT_BAD_FIELD, reason, err, "error status with data");
      if (m->status == FCT_CHUNK_OK && (m->offset > m->size || data_len > m->size - m->offset))
        return field_err (s, F_OFFSET, FCT_BAD_FIELD, reason, err,
                          "chunk ends beyond the blob size");
      break;
    case FCT_CMD_STATUS:
    case FCT_CMD_CANCEL:
    case FCT_CMD_RETRY:
    case FCT_CMD_FORGET:
      {
        bool has_id = m->id[0] != 0, has_tile = m->tile[0] != 0;
        bool ok = m->scope == FCT_SCOPE_FARM   ? !has_id && !has_tile
                  : m->scope == FCT_SCOPE_TILE ? has_id && has_tile
                                               : has_id && !has_tile;
        if (!ok)
          return field_err (s, F_SCOPE, FCT_BAD_FIELD, reason, err,
                            "scope farm takes no id, tile takes id and tile, others an id only");
        break;
      }
    default: break;
    }
  if (m->nentries && check_unique (s, m->entries, m->nentries, reason, err))
    return -1;
  return 0;
}

/* ---------- encoder ---------- */

static int
grow (fct_buf_t *b, size_t more, fct_err_t *err)
{
  if (b->len + more <= b->cap)
    return 0;
  if (b->len + more > FCT_PROTO_BODY_MAX)
    return fct_err_set (err, FCT_ERANGE, "message body would exceed %u bytes", FCT_PROTO_BODY_MAX);
  size_t cap = b->cap ? b->cap : 256;
  while (cap < b->len + more)
    cap *= 2;
  uint8_t *p = realloc (b->buf, cap);
  if (!p)
    return fct_err_set (err, FCT_ENOMEM, "no memory for a %zu-byte message body", cap);
  b->buf = p;
  b->cap = cap;
  return 0;
}

static int
put_be (fct_buf_t *b, uint64_t v, int bytes, fct_err_t *err)
{
  if (grow (b, (size_t)bytes, err))
    return -1;
  for (int i = bytes - 1; i >= 0; i--)
    b->buf[b->len++] = (uint8_t)(v >> (8 * i));
  return 0;
}

static int
put_bytes (fct_buf_t *b, const void *p, size_t n, fct_err_t *err)
{
  if (grow (b, n, err))
    return -1;
  if (n)
    memcpy (b->buf + b->len, p, n);
  b->len += n;
  return 0;
}

static int
put_str (fct_buf_t *b, const char *s, int lenbytes, fct_err_t *err)
{
  size_t n = strlen (s);
  return put_be (b, n, lenbytes, err) || put_bytes (b, s, n, err) ? -1 : 0;
}

static int
enc_field (const cspec_t *s, const fspec_t *fs, fct_msg_t *m, fct_buf_t *b, fct_err_t *err)
{
  fid_t f = fs->f;
  uint64_t v;
  if (u64_of (m, f) || u32_of (m, f) || u16_of (m, f) || u8_of (m, f) || f == F_STATUS8)
    {
      int bytes;
      if (u64_of (m, f))
        {
          v = *u64_of (m, f);
          bytes = 8;
        }
      else if (u32_of (m, f))
        {
          v = *u32_of (m, f);
          bytes = 4;
        }
      else if (u16_of (m, f))
        {
          v = *u16_of (m, f);
          bytes = 2;
        }
      else
        {
          v = f == F_STATUS8 ? m->status : *u8_of (m, f);
          bytes = 1;
        }
      if (v < fs->min || v > fs->max)
        return range_err (s, fs, v, NULL, err);
      return put_be (b, v, bytes, err);
    }
  if (f == F_SHA)
    return put_bytes (b, m->sha, FCT_SHA_LEN, err);
  if (is_id (f) || is_kind (f) || f == F_TEXT)
    {
      const char *str = str_of (m, f);
      size_t n = strnlen (str, FCT_PROTO_TEXT_MAX + 1);
      bool ok = f == F_TEXT   ? n <= FCT_PROTO_TEXT_MAX && valid_text ((const uint8_t *)str, n)
                : is_kind (f) ? fct_proto_valid_kind (str, n)
                              : (n == 0 && fs->min == 0) || fct_proto_valid_id (str, n);
      if (!ok)
        return field_err (s, f, FCT_BAD_FIELD, NULL, err, "not a valid value for its type");
      return put_str (b, str, f == F_TEXT ? 2 : 1, err);
    }
  switch (f)
    {
    case F_KINDS:
      if (m->nkinds < fs->min || m->nkinds > fs->max)
        return range_err (s, fs, m->nkinds, NULL, err);
      if (put_be (b, m->nkinds, 2, err))
        return -1;
      for (size_t i = 0; i < m->nkinds; i++)
        {
          size_t n = strnlen (m->kinds[i], FCT_PROTO_KIND_MAX + 1);
          if (!fct_proto_valid_kind (m->kinds[i], n))
            return field_err (s, f, FCT_BAD_FIELD, NULL, err, "a kind is not [a-z][a-z0-9_]{0,31}");
          if (put_str (b, m->kinds[i], 1, err))
            return -1;
        }
      return 0;
    case F_REFS:
      if (m->nrefs < fs->min || m->nrefs > fs->max)
        return range_err (s, fs, m->nrefs, NULL, err);
      if (put_be (b, m->nrefs, 2, err))
        return -1;
      for (size_t i = 0; i < m->nrefs; i++)
        {
          const fct_ref_t *r = &m->refs[i];
          if (!fct_proto_valid_id (r->job, strnlen (r->job, FCT_PROTO_ID_MAX + 1)) || r->attempt < 1
              || r->permille > 1000)
            return field_err (s, f, FCT_BAD_FIELD, NULL, err, "a job ref is invalid");
          if (put_str (b, r->job, 1, err) || put_be (b, r->attempt, 4, err)
              || put_be (b, r->permille, 2, err))
            return -1;
        }
      return 0;
    case F_MANIFEST:
      if (m->nentries < fs->min || m->nentries > fs->max)
        return range_err (s, fs, m->nentries, NULL, err);
      if (put_be (b, m->nentries, 2, err))
        return -1;
      for (size_t i = 0; i < m->nentries; i++)
        {
          const fct_entry_t *e = &m->entries[i];
          size_t n = strnlen (e->name, FCT_PROTO_PATH_MAX + 1);
          if (!fct_proto_valid_path (e->name, n) || e->size > FCT_PROTO_BLOB_MAX)
            return field_err (s, f, FCT_BAD_FIELD, NULL, err, "an entry's name or size is invalid");
          if (put_str (b, e->name, 2, err) || put_be (b, e->size, 8, err)
              || put_bytes (b, e->sha, FCT_SHA_LEN, err))
            return -1;
        }
      return 0;
    case F_HASHES:
      if (m->nhashes < fs->min || m->nhashes > fs->max)
        return range_err (s, fs, m->nhashes, NULL, err);
      return put_be (b, m->nhashes, 2, err)
                     || put_bytes (b, m->hashes, m->nhashes * FCT_SHA_LEN, err)
                 ? -1
                 : 0;
    case F_PRESENT:
      if (m->npresent < fs->min || m->npresent > fs->max)
        return range_err (s, fs, m->npresent, NULL, err);
      for (size_t i = 0; i < m->npresent; i++)
        if (m->present[i] > 1)
          return field_err (s, f, FCT_BAD_FIELD, NULL, err, "values must be 0 or 1");
      return put_be (b, m->npresent, 2, err) || put_bytes (b, m->present, m->npresent, err) ? -1
                                                                                            : 0;
    case F_JSON:
    case F_JSONBIG:
      {
        size_t max = f == F_JSON ? FCT_PROTO_JSON_MAX : FCT_PROTO_REPLY_JSON_MAX;
        if (m->json_len > max || (m->json_len && !m->json)
            || !valid_text ((const uint8_t *)m->json, m->json_len))
          return field_err (s, f, FCT_BAD_FIELD, NULL, err,
                            "JSON text too long, or not UTF-8 without NUL");
        return put_be (b, m->json_len, 4, err) || put_bytes (b, m->json, m->json_len, err) ? -1 : 0;
      }
    default:
      return fct_err_set (err, FCT_EINTERNAL, "%s: field %d has no encoder", s->name, (int)f);
    }
}

int
fct_proto_encode (const fct_msg_t *m, uint8_t header[FCT_PROTO_HEADER_LEN], fct_buf_t *body,
                  fct_err_t *err)
{
  const cspec_t *s = spec_of (m->cmd);
  if (!s)
    return fct_err_set (err, FCT_EINVAL, "encode: unknown command %d", (int)m->cmd);
  size_t start = body->len;
  fct_msg_t *mm = (fct_msg_t *)m; /* the accessors are shared with decode; encode only reads */
  for (int i = 0; i < s->n; i++)
    if (enc_field (s, &s->f[i], mm, body, err))
      {
        body->len = start;
        if (err)
          err->code = FCT_EINVAL;
        return -1;
      }
  size_t dlen = s->data ? m->data_len : 0;
  if (cross_check (s, m, dlen, NULL, err))
    {
      body->len = start;
      if (err)
        err->code = FCT_EINVAL;
      return -1;
    }
  header[0] = 'F';
  header[1] = 'C';
  header[2] = 'T';
  header[3] = 'P';
  header[4] = FCT_PROTO_VERSION;
  header[5] = (uint8_t)m->cmd;
  header[6] = header[7] = 0;
  return 0;
}

/* ---------- decoder ---------- */

typedef struct
{
  const uint8_t *p;
  size_t len, pos;
} rd_t;

static bool
get_be (rd_t *r, int bytes, uint64_t *v)
{
  if (r->len - r->pos < (size_t)bytes)
    return false;
  uint64_t x = 0;
  for (int i = 0; i < bytes; i++)
    x = (x << 8) | r->p[r->pos++];
  *v = x;
  return true;
}

static bool
get_bytes (rd_t *r, size_t n, const uint8_t **p)
{
  if (r->len - r->pos < n)
    return false;
  *p = r->p + r->pos;
  r->pos += n;
  return true;
}

/* Reads a length-prefixed string into out (cap includes the NUL). */
static bool
get_str (rd_t *r, int lenbytes, char *out, size_t cap, size_t *n_out)
{
  uint64_t n;
  const uint8_t *p;
  if (!get_be (r, lenbytes, &n) || n >= cap || !get_bytes (r, (size_t)n, &p))
    return false;
  memcpy (out, p, (size_t)n);
  out[n] = 0;
  *n_out = (size_t)n;
  return true;
}

#define TRUNC(f) field_err (s, (f), FCT_BAD_FIELD, reason, err, "truncated or too long")

static int
dec_field (const cspec_t *s, const fspec_t *fs, fct_msg_t *m, rd_t *r, fct_proto_reason_t *reason,
           fct_err_t *err)
{
  fid_t f = fs->f;
  uint64_t v;
  int bytes = u64_of (m, f)                      ? 8
              : u32_of (m, f)                    ? 4
              : u16_of (m, f)                    ? 2
              : (u8_of (m, f) || f == F_STATUS8) ? 1
                                                 : 0;
  if (bytes)
    {
      if (!get_be (r, bytes, &v))
        return TRUNC (f);
      if (v < fs->min || v > fs->max)
        return range_err (s, fs, v, reason, err);
      if (bytes == 8)
        *u64_of (m, f) = v;
      else if (bytes == 4)
        *u32_of (m, f) = (uint32_t)v;
      else if (bytes == 2)
        *u16_of (m, f) = (uint16_t)v;
      else if (f == F_STATUS8)
        m->status = (uint16_t)v;
      else
        *u8_of (m, f) = (uint8_t)v;
      return 0;
    }
  if (f == F_SHA)
    {
      const uint8_t *p;
      if (!get_bytes (r, FCT_SHA_LEN, &p))
        return TRUNC (f);
      memcpy (m->sha, p, FCT_SHA_LEN);
      return 0;
    }
  if (is_id (f) || is_kind (f) || f == F_TEXT)
    {
      char *out = str_of (m, f);
      size_t cap = f == F_TEXT   ? FCT_PROTO_TEXT_MAX + 1
                   : is_kind (f) ? FCT_PROTO_KIND_MAX + 1
                                 : FCT_PROTO_ID_MAX + 1;
      size_t n;
      if (!get_str (r, f == F_TEXT ? 2 : 1, out, cap, &n))
        return TRUNC (f);
      bool ok = f == F_TEXT   ? valid_text ((const uint8_t *)out, n)
                : is_kind (f) ? fct_proto_valid_kind (out, n)
                              : (n == 0 && fs->min == 0) || fct_proto_valid_id (out, n);
      if (!ok)
        {
          out[0] = 0;
          return field_err (s, f, FCT_BAD_FIELD, reason, err,
                            f == F_TEXT   ? "not UTF-8 without NUL"
                            : is_kind (f) ? "not [a-z][a-z0-9_]{0,31}"
                                          : "not an id ([A-Za-z0-9][A-Za-z0-9._:@+=-]{0,127})");
        }
      return 0;
    }
  /* Lists: read the count, cap it, then allocate. */
  if (f == F_JSON || f == F_JSONBIG)
    {
      size_t max = f == F_JSON ? FCT_PROTO_JSON_MAX : FCT_PROTO_REPLY_JSON_MAX;
      const uint8_t *p;
      if (!get_be (r, 4, &v))
        return TRUNC (f);
      if (v > max)
        return field_err (s, f, FCT_BAD_SIZE, reason, err, "JSON text over its limit");
      if (!get_bytes (r, (size_t)v, &p))
        return TRUNC (f);
      if (!valid_text (p, (size_t)v))
        return field_err (s, f, FCT_BAD_FIELD, reason, err, "JSON text not UTF-8 without NUL");
      m->json = (const char *)p;
      m->json_len = (size_t)v;
      return 0;
    }
  if (!get_be (r, 2, &v))
    return TRUNC (f);
  if (v < fs->min || v > fs->max)
    {
      if (reason)
        *reason = FCT_BAD_SIZE;
      return fct_err_set (err, FCT_EPROTO, "%s.%s: %llu items, accepted %llu..%llu", s->name,
                          FNAME[f], (unsigned long long)v, (unsigned long long)fs->min,
                          (unsigned long long)fs->max);
    }
  size_t n = (size_t)v;
  switch (f)
    {
    case F_KINDS:
      for (size_t i = 0; i < n; i++)
        {
          size_t len;
          if (!get_str (r, 1, m->kinds[i], sizeof m->kinds[i], &len))
            return TRUNC (f);
          if (!fct_proto_valid_kind (m->kinds[i], len))
            return field_err (s, f, FCT_BAD_FIELD, reason, err,
                              "a kind is not [a-z][a-z0-9_]{0,31}");
          m->nkinds = i + 1;
        }
      return 0;
    case F_REFS:
      if (n && !(m->refs = calloc (n, sizeof *m->refs)))
        return field_err (s, f, FCT_BAD_SIZE, reason, err, "no memory");
      for (size_t i = 0; i < n; i++)
        {
          fct_ref_t *x = &m->refs[i];
          size_t len;
          uint64_t a, pm;
          if (!get_str (r, 1, x->job, sizeof x->job, &len) || !get_be (r, 4, &a)
              || !get_be (r, 2, &pm))
            return TRUNC (f);
          if (!fct_proto_valid_id (x->job, len) || a < 1 || pm > 1000)
            return field_err (s, f, FCT_BAD_FIELD, reason, err,
                              "a job ref needs an id, attempt >= 1 and permille <= 1000");
          x->attempt = (uint32_t)a;
          x->permille = (uint16_t)pm;
          m->nrefs = i + 1;
        }
      return 0;
    case F_MANIFEST:
      if (n && !(m->entries = calloc (n, sizeof *m->entries)))
        return field_err (s, f, FCT_BAD_SIZE, reason, err, "no memory");
      for (size_t i = 0; i < n; i++)
        {
          fct_entry_t *e = &m->entries[i];
          size_t len;
          const uint8_t *p;
          if (!get_str (r, 2, e->name, sizeof e->name, &len) || !get_be (r, 8, &e->size)
              || !get_bytes (r, FCT_SHA_LEN, &p))
            return TRUNC (f);
          memcpy (e->sha, p, FCT_SHA_LEN);
          m->nentries = i + 1;
          if (!fct_proto_valid_path (e->name, len))
            return field_err (s, f, FCT_BAD_FIELD, reason, err,
                              "an entry name is not a relative path of ids");
          if (e->size > FCT_PROTO_BLOB_MAX)
            return field_err (s, f, FCT_BAD_FIELD, reason, err, "an entry is over 64 GiB");
        }
      return 0;
    case F_HASHES:
      {
        const uint8_t *p;
        if (!get_bytes (r, n * FCT_SHA_LEN, &p))
          return TRUNC (f);
        if (!(m->hashes = malloc (n * FCT_SHA_LEN)))
          return field_err (s, f, FCT_BAD_SIZE, reason, err, "no memory");
        memcpy (m->hashes, p, n * FCT_SHA_LEN);
        m->nhashes = n;
        return 0;
      }
    case F_PRESENT:
      {
        const uint8_t *p;
        if (!get_bytes (r, n, &p))
          return TRUNC (f);
        for (size_t i = 0; i < n; i++)
          if (p[i] > 1)
            return field_err (s, f, FCT_BAD_FIELD, reason, err, "values must be 0 or 1");
        if (!(m->present = malloc (n)))
          return field_err (s, f, FCT_BAD_SIZE, reason, err, "no memory");
        memcpy (m->present, p, n);
        m->npresent = n;
        return 0;
      }
    default:
      return fct_err_set (err, FCT_EINTERNAL, "%s: field %d has no decoder", s->name, (int)f);
    }
}

static int
refuse (fct_msg_t *m, fct_proto_reason_t *reason, fct_proto_reason_t r, fct_err_t *err,
        const char *what, int cmd)
{
  if (reason)
    *reason = r;
  fct_msg_clear (m);
  if (cmd >= 0)
    m->cmd = (fct_cmd_t)cmd;
  return fct_err_set (err, FCT_EPROTO, "%s", what);
}

int
fct_proto_decode (const fct_frame_t *frames, size_t n, fct_msg_t *m, fct_proto_reason_t *reason,
                  fct_err_t *err)
{
  /* *m is output only: never read (callers may pass an uninitialised
   * struct), so a reused message must be cleared by its owner first. */
  fct_msg_init (m, FCT_CMD_NONE);
  if (reason)
    *reason = FCT_BAD_NONE;
  if (n < 1 || !frames)
    return refuse (m, reason, FCT_BAD_FRAMES, err, "message without frames", -1);
  const uint8_t *h = frames[0].data;
  if (frames[0].len != FCT_PROTO_HEADER_LEN || memcmp (h, "FCTP", 4) != 0)
    return refuse (m, reason, FCT_BAD_SIGNATURE, err,
                   "header is not 8 bytes starting with \"FCTP\"", -1);
  if (h[4] != FCT_PROTO_VERSION)
    {
      char what[96];
      snprintf (what, sizeof what, "protocol version %u; this program speaks FCTP version %d", h[4],
                FCT_PROTO_VERSION);
      int rc = refuse (m, reason, FCT_BAD_VERSION, err, what, -1);
      m->version = h[4];
      return rc;
    }
  const cspec_t *s = spec_of (h[5]);
  if (!s || h[6] || h[7])
    {
      char what[96];
      if (s)
        snprintf (what, sizeof what, "%s: header flags must be 0", s->name);
      else
        snprintf (what, sizeof what, "unknown command 0x%02x", h[5]);
      return refuse (m, reason, FCT_BAD_COMMAND, err, what, -1);
    }
  size_t want = s->data ? 3 : 2;
  if (n != want)
    {
      char what[96];
      snprintf (what, sizeof what, "%s: %zu frames, expected %zu", s->name, n, want);
      return refuse (m, reason, FCT_BAD_FRAMES, err, what, -1);
    }
  if (frames[1].len > FCT_PROTO_BODY_MAX || (s->data && frames[2].len > FCT_PROTO_CHUNK_MAX))
    {
      char what[96];
      snprintf (what, sizeof what, "%s: frame over its size limit", s->name);
      return refuse (m, reason, FCT_BAD_SIZE, err, what, -1);
    }
  m->cmd = s->cmd;
  m->version = FCT_PROTO_VERSION;
  m->owned_ = true;
  rd_t r = { frames[1].data, frames[1].len, 0 };
  if (r.len && !r.p)
    return refuse (m, reason, FCT_BAD_FRAMES, err, "body frame without data", -1);
  for (int i = 0; i < s->n; i++)
    if (dec_field (s, &s->f[i], m, &r, reason, err))
      {
        fct_msg_clear (m);
        return -1;
      }
  if (r.pos != r.len)
    {
      char what[96];
      snprintf (what, sizeof what, "%s: %zu bytes left over after the last field", s->name,
                r.len - r.pos);
      return refuse (m, reason, FCT_BAD_FIELD, err, what, -1);
    }
  if (s->data)
    {
      m->data = frames[2].data;
      m->data_len = frames[2].len;
    }
  if (cross_check (s, m, m->data_len, reason, err))
    {
      fct_msg_clear (m);
      return -1;
    }
  return 0;
}

/* ---------- ZeroMQ ---------- */

int
fct_proto_wire (const fct_msg_t *m, const fct_peer_t *peer, fct_wire_t *w, fct_err_t *err)
{
  memset (w, 0, sizeof *w);
  if (fct_proto_encode (m, w->header, &w->body, err))
    {
      fct_buf_free (&w->body);
      return -1;
    }
  w->cmd = m->cmd;
  if (peer)
    {
      w->peer = *peer;
      w->has_peer = true;
    }
  if (spec_of (m->cmd)->data && m->data_len)
    {
      w->data = malloc (m->data_len);
      if (!w->data)
        {
          fct_buf_free (&w->body);
          return fct_err_set (err, FCT_ENOMEM, "no memory for a %zu-byte data frame", m->data_len);
        }
      memcpy (w->data, m->data, m->data_len);
      w->data_len = m->data_len;
    }
  return 0;
}

void
fct_wire_free (fct_wire_t *w)
{
  if (!w)
    return;
  fct_buf_free (&w->body);
  free (w->data);
  w->data = NULL;
  w->data_len = 0;
}

int
fct_proto_send_wire (void *sock, const fct_wire_t *w, int zmq_flags, fct_err_t *err)
{
  const cspec_t *s = spec_of (w->cmd);
  if (!s)
    return fct_err_set (err, FCT_EINVAL, "send: not an encoded message");
  int more = ZMQ_SNDMORE | zmq_flags;
  int rc = 0;
  if (w->has_peer && zmq_send (sock, w->peer.id, w->peer.len, more) < 0)
    rc = -1;
  else if (zmq_send (sock, w->header, FCT_PROTO_HEADER_LEN, more) < 0)
    rc = -1;
  else if (zmq_send (sock, w->body.buf ? (const void *)w->body.buf : (const void *)w->header,
                     w->body.len, s->data ? more : zmq_flags)
           < 0)
    rc = -1;
  else if (s->data
           && zmq_send (sock, w->data_len ? (const void *)w->data : (const void *)w->header,
                        w->data_len, zmq_flags)
                  < 0)
    rc = -1;
  if (rc)
    {
      int e = errno;
      fct_err_set (err, FCT_EIO, "send %s: %s", s->name, zmq_strerror (e));
      errno = e;
      return -1;
    }
  return 0;
}

int
fct_proto_send (void *sock, const fct_peer_t *peer, const fct_msg_t *m, int zmq_flags,
                fct_err_t *err)
{
  uint8_t header[FCT_PROTO_HEADER_LEN];
  fct_buf_t body = { 0 };
  if (fct_proto_encode (m, header, &body, err))
    {
      fct_buf_free (&body);
      return -1;
    }
  fct_wire_t w = { .has_peer = peer != NULL,
                   .cmd = m->cmd,
                   .body = body,
                   .data = (uint8_t *)m->data,
                   .data_len = m->data_len };
  if (peer)
    w.peer = *peer;
  memcpy (w.header, header, sizeof header);
  if (!spec_of (m->cmd)->data)
    w.data_len = 0;
  int rc = fct_proto_send_wire (sock, &w, zmq_flags, err);
  int e = errno;
  fct_buf_free (&body);
  errno = e;
  return rc;
}

int
fct_proto_send_zc (void *sock, const fct_peer_t *peer, const fct_msg_t *m, int zmq_flags,
                   void (*data_free) (void *data, void *hint), void *hint, fct_err_t *err)
{
  void *data = (void *)m->data;
  const cspec_t *s = spec_of (m->cmd);
  if (!s || !s->data || !m->data_len)
    {
      data_free (data, hint);
      return fct_err_set (err, FCT_EINVAL, "send: zero-copy needs a message with a data frame");
    }
  uint8_t header[FCT_PROTO_HEADER_LEN];
  fct_buf_t body = { 0 };
  int rc = fct_proto_encode (m, header, &body, err);
  int more = ZMQ_SNDMORE | zmq_flags;
  if (rc == 0
      && ((peer && zmq_send (sock, peer->id, peer->len, more) < 0)
          || zmq_send (sock, header, FCT_PROTO_HEADER_LEN, more) < 0
          || zmq_send (sock, body.buf ? (const void *)body.buf : (const void *)header, body.len,
                       more)
                 < 0))
    rc = -1;
  int e = errno;
  fct_buf_free (&body);
  if (rc != 0)
    {
      data_free (data, hint);
      if (err && !err->code)
        fct_err_set (err, FCT_EIO, "send %s: %s", s->name, zmq_strerror (e));
      errno = e;
      return -1;
    }
  zmq_msg_t dm;
  if (zmq_msg_init_data (&dm, data, m->data_len, data_free, hint) != 0)
    {
      e = errno;
      data_free (data, hint);
      fct_err_set (err, FCT_ENOMEM, "send %s: %s", s->name, zmq_strerror (e));
      errno = e;
      return -1;
    }
  if (zmq_msg_send (&dm, sock, zmq_flags) < 0)
    {
      e = errno;
      zmq_msg_close (&dm); /* calls data_free */
      fct_err_set (err, FCT_EIO, "send %s: %s", s->name, zmq_strerror (e));
      errno = e;
      return -1;
    }
  return 0;
}

int
fct_proto_recv (void *sock, fct_peer_t *peer, fct_msg_t *m, int zmq_flags,
                fct_proto_reason_t *reason, fct_err_t *err)
{
  fct_msg_init (m, FCT_CMD_NONE); /* output only, as in fct_proto_decode */
  if (reason)
    *reason = FCT_BAD_NONE;
  if (peer)
    {
      peer->len = 0;
      peer->user[0] = 0;
      peer->role[0] = 0;
    }
  hold_t *h = calloc (1, sizeof *h);
  if (!h)
    return fct_err_set (err, FCT_ENOMEM, "recv: no memory");
  zmq_msg_t part;
  int idx = 0, rc = 0, total = 0;
  bool bad_frames = false, first = true;
  for (;;)
    {
      zmq_msg_init (&part);
      /* Only the first frame may be absent: the rest of a multipart message
       * arrives with it, so later frames are read without DONTWAIT. */
      if (zmq_msg_recv (&part, sock, first ? zmq_flags : 0) < 0)
        {
          int e = errno;
          zmq_msg_close (&part);
          if (first && e == EAGAIN)
            {
              free (h);
              return 1;
            }
          for (int i = 0; i < h->n; i++)
            zmq_msg_close (&h->frames[i]);
          free (h);
          errno = e;
          return fct_err_set (err, FCT_EIO, "recv: %s", zmq_strerror (e));
        }
      first = false;
      int more = zmq_msg_more (&part);
      total++;
      if (peer && idx == 0 && total == 1)
        {
          /* The routing id the ROUTER prepends. */
          size_t len = zmq_msg_size (&part);
          if (len >= 1 && len <= FCT_PROTO_PEER_MAX)
            {
              memcpy (peer->id, zmq_msg_data (&part), len);
              peer->len = len;
            }
          else
            bad_frames = true;
          zmq_msg_close (&part);
        }
      else if (h->n < 3)
        {
          if (h->n == 0)
            {
              const char *user = zmq_msg_gets (&part, "User-Id");
              if (peer && user && fct_proto_valid_id (user, strlen (user)))
                snprintf (peer->user, sizeof peer->user, "%s", user);
              const char *role = peer ? zmq_msg_gets (&part, "X-Role") : NULL;
              if (role && fct_proto_valid_kind (role, strnlen (role, sizeof peer->role)))
                snprintf (peer->role, sizeof peer->role, "%s", role);
            }
          h->frames[h->n++] = part;
        }
      else
        {
          bad_frames = true;
          zmq_msg_close (&part);
        }
      if (!more)
        break;
    }
  fct_frame_t frames[3];
  for (int i = 0; i < h->n; i++)
    {
      frames[i].data = zmq_msg_data (&h->frames[i]);
      frames[i].len = zmq_msg_size (&h->frames[i]);
    }
  if (bad_frames || (peer && peer->len == 0))
    {
      for (int i = 0; i < h->n; i++)
        zmq_msg_close (&h->frames[i]);
      free (h);
      if (reason)
        *reason = FCT_BAD_FRAMES;
      return fct_err_set (err, FCT_EPROTO, "message with %d frames or a bad routing id", total);
    }
  rc = fct_proto_decode (frames, (size_t)h->n, m, reason, err);
  if (rc)
    {
      uint8_t version = m->version;
      fct_cmd_t cmd = m->cmd;
      for (int i = 0; i < h->n; i++)
        zmq_msg_close (&h->frames[i]);
      free (h);
      m->version = version;
      m->cmd = cmd;
      return -1;
    }
  m->hold_ = h;
  return 0;
}

/* ---------- hex and digests ---------- */

void
fct_proto_hex (const uint8_t sha[FCT_SHA_LEN], char hex[2 * FCT_SHA_LEN + 1])
{
  static const char D[] = "0123456789abcdef";
  for (int i = 0; i < FCT_SHA_LEN; i++)
    {
      hex[2 * i] = D[sha[i] >> 4];
      hex[2 * i + 1] = D[sha[i] & 15];
    }
  hex[2 * FCT_SHA_LEN] = 0;
}

static int
nibble (char c)
{
  if (c >= '0' && c <= '9')
    return c - '0';
  if (c >= 'a' && c <= 'f')
    return c - 'a' + 10;
  if (c >= 'A' && c <= 'F')
    return c - 'A' + 10;
  return -1;
}

int
fct_proto_unhex (const char *s, uint8_t sha[FCT_SHA_LEN])
{
  if (!s || strnlen (s, 2 * FCT_SHA_LEN + 1) != 2 * FCT_SHA_LEN)
    return -1;
  for (int i = 0; i < FCT_SHA_LEN; i++)
    {
      int a = nibble (s[2 * i]), b = nibble (s[2 * i + 1]);
      if (a < 0 || b < 0)
        return -1;
      sha[i] = (uint8_t)(a << 4 | b);
    }
  return 0;
}

int
fct_proto_submit_digest (const fct_msg_t *submit, uint8_t out[FCT_SHA_LEN], fct_err_t *err)
{
  if (submit->cmd != FCT_CMD_SUBMIT)
    return fct_err_set (err, FCT_EINVAL, "submit digest of a %s message",
                        fct_proto_cmd_name (submit->cmd) ? fct_proto_cmd_name (submit->cmd) : "?");
  fct_msg_t copy = *submit;
  copy.req = 0;
  uint8_t header[FCT_PROTO_HEADER_LEN];
  fct_buf_t body = { 0 };
  int rc = fct_proto_encode (&copy, header, &body, err);
  if (!rc)
    rc = fct_sha256 (body.buf, body.len, out, err);
  fct_buf_free (&body);
  return rc;
}
