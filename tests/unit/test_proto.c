/* test_proto.c: the FCTP v1 codec (facture/proto.h) and SHA-256.
 *
 * What is shown: every command survives encode -> decode with every field
 * equal; every prefix of a valid body, one extra byte, each out-of-range
 * field, bad alphabets, bad UTF-8, duplicate manifest names, oversized lists
 * and wrong frame counts are refused with the right reason; the encoder
 * refuses what the decoder would; a decoded message re-encodes to the same
 * bytes (canonical form), checked over 20 000 random mutations; the ZeroMQ
 * path drops garbage and keeps serving; SHA-256 matches FIPS 180-2 vectors.
 * All comparisons are exact (bytes and integers): no tolerance applies.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <zmq.h>

#include "check.h"
#include "facture/proto.h"
#include "facture/sha256.h"

typedef struct
{
  uint8_t header[8];
  fct_buf_t body;
  const uint8_t *data;
  size_t data_len;
} wire_t;

static void
wire_free (wire_t *w)
{
  fct_buf_free (&w->body);
}

static int
encode (const fct_msg_t *m, wire_t *w)
{
  memset (w, 0, sizeof *w);
  fct_err_t err;
  fct_err_clear (&err);
  int rc = fct_proto_encode (m, w->header, &w->body, &err);
  if (rc && getenv ("FCT_TEST_VERBOSE"))
    fprintf (stderr, "encode: %s\n", err.msg);
  w->data = m->data;
  w->data_len = m->data_len;
  return rc;
}

static int
decode_bytes (const uint8_t *header, size_t hlen, const uint8_t *body, size_t blen,
              const uint8_t *data, size_t dlen, int nframes, fct_msg_t *out,
              fct_proto_reason_t *reason)
{
  static const uint8_t empty[1];
  fct_frame_t fr[3]
      = { { header, hlen }, { body ? body : empty, blen }, { data ? data : empty, dlen } };
  fct_err_t err;
  fct_err_clear (&err);
  return fct_proto_decode (fr, (size_t)nframes, out, reason, &err);
}

static int
decode_wire (const wire_t *w, int nframes, fct_msg_t *out, fct_proto_reason_t *reason)
{
  return decode_bytes (w->header, 8, w->body.buf, w->body.len, w->data, w->data_len, nframes, out,
                       reason);
}

static void
fill_sha (uint8_t sha[32], int seed)
{
  for (int i = 0; i < 32; i++)
    sha[i] = (uint8_t)(seed * 31 + i * 7);
}

static fct_entry_t ENTRIES[3];
static fct_ref_t REFS[2];
static uint8_t HASHES[3][32];
static uint8_t PRESENT[3] = { 1, 0, 1 };
static const uint8_t DATA[5000];

/* A fully populated, valid message of each command. */
static void
sample (fct_cmd_t cmd, fct_msg_t *m)
{
  fct_msg_init (m, cmd);
  snprintf (ENTRIES[0].name, sizeof ENTRIES[0].name, "dome.lp");
  snprintf (ENTRIES[1].name, sizeof ENTRIES[1].name, "tiles/r00_c01/img_001.jpg");
  snprintf (ENTRIES[2].name, sizeof ENTRIES[2].name, "flat/img_001.jpg");
  for (int i = 0; i < 3; i++)
    {
      ENTRIES[i].size = 1000u + (uint64_t)i * 8000000u;
      fill_sha (ENTRIES[i].sha, i);
      fill_sha (HASHES[i], 10 + i);
    }
  snprintf (REFS[0].job, sizeof REFS[0].job, "P1.r00_c00");
  REFS[0].attempt = 2;
  REFS[0].permille = 500;
  snprintf (REFS[1].job, sizeof REFS[1].job, "P1.r00_c01");
  REFS[1].attempt = 1;
  REFS[1].permille = 0;
  static const char params[] = "{\"method\": \"robust\", \"flatten\": 20, \"t\": \"\xc3\xa9\"}";
  switch (cmd)
    {
    case FCT_CMD_READY:
      snprintf (m->worker, sizeof m->worker, "lab-pc-07");
      m->slots = 1;
      m->threads = 8;
      m->mem_mb = 16000;
      m->heartbeat_ms = 1000;
      snprintf (m->kinds[0], sizeof m->kinds[0], "fit_tile");
      snprintf (m->kinds[1], sizeof m->kinds[1], "noop");
      m->nkinds = 2;
      m->refs = REFS;
      m->nrefs = 2;
      break;
    case FCT_CMD_WELCOME:
      m->session = 0x0123456789abcdefull;
      m->heartbeat_ms = 1000;
      m->liveness = 3;
      m->chunk_max = 1 << 20;
      m->window = 16 << 20;
      break;
    case FCT_CMD_HEARTBEAT:
      m->refs = REFS;
      m->nrefs = 1;
      break;
    case FCT_CMD_DISCONNECT: snprintf (m->text, sizeof m->text, "no session; send READY"); break;
    case FCT_CMD_JOB:
    case FCT_CMD_SUBMIT:
      snprintf (m->job, sizeof m->job, "P1.r00_c01");
      m->attempt = 1;
      m->lease_ms = 30000;
      snprintf (m->kind, sizeof m->kind, "fit_tile");
      snprintf (m->collection, sizeof m->collection, "rijks-2026");
      snprintf (m->painting, sizeof m->painting, "P1");
      snprintf (m->tile, sizeof m->tile, "r00_c01");
      m->priority = 7;
      m->json = params;
      m->json_len = strlen (params);
      m->entries = ENTRIES;
      m->nentries = 3;
      m->req = 99;
      break;
    case FCT_CMD_PROGRESS:
      snprintf (m->job, sizeof m->job, "P1.r00_c01");
      m->attempt = 3;
      m->permille = 1000;
      snprintf (m->text, sizeof m->text, "strip 12/12");
      break;
    case FCT_CMD_RESULT:
      snprintf (m->job, sizeof m->job, "P1.r00_c01");
      m->attempt = 1;
      m->json = "{\"seconds\": 1.5}";
      m->json_len = strlen (m->json);
      m->entries = ENTRIES;
      m->nentries = 2;
      break;
    case FCT_CMD_FAIL:
      snprintf (m->job, sizeof m->job, "P1.r00_c01");
      m->attempt = 2;
      snprintf (m->code, sizeof m->code, "format");
      snprintf (m->text, sizeof m->text, "tiles/r00_c01/img_042.jpg: truncated JPEG");
      break;
    case FCT_CMD_RELEASE:
    case FCT_CMD_ABORT:
    case FCT_CMD_RECALL:
      snprintf (m->job, sizeof m->job, "P1.r00_c01");
      m->attempt = 4;
      snprintf (m->text, sizeof m->text, "SIGTERM");
      break;
    case FCT_CMD_JOB_ACK:
      snprintf (m->job, sizeof m->job, "P1.r00_c01");
      m->attempt = 4;
      m->outcome = FCT_OUTCOME_DUPLICATE;
      break;
    case FCT_CMD_BLOB_HAVE:
      m->req = 1;
      m->hashes = HASHES;
      m->nhashes = 3;
      break;
    case FCT_CMD_BLOB_HAVE_REP:
      m->req = 1;
      m->present = PRESENT;
      m->npresent = 3;
      break;
    case FCT_CMD_PUT_BEGIN:
      m->req = 2;
      fill_sha (m->sha, 5);
      m->size = 8123456;
      break;
    case FCT_CMD_PUT_STATE:
      m->req = 2;
      fill_sha (m->sha, 5);
      m->status = FCT_PUT_SEND;
      m->offset = 1 << 20;
      m->window = 16 << 20;
      m->chunk_max = 1 << 20;
      break;
    case FCT_CMD_PUT_CHUNK:
      m->req = 3;
      fill_sha (m->sha, 5);
      m->offset = 4096;
      m->data = DATA;
      m->data_len = sizeof DATA;
      break;
    case FCT_CMD_PUT_ACK:
      m->req = 3;
      fill_sha (m->sha, 5);
      m->status = FCT_PUTACK_MORE;
      m->offset = 9096;
      break;
    case FCT_CMD_GET:
      m->req = 4;
      fill_sha (m->sha, 6);
      m->offset = 0;
      m->length = 1 << 20;
      break;
    case FCT_CMD_CHUNK:
      m->req = 4;
      fill_sha (m->sha, 6);
      m->status = FCT_CHUNK_OK;
      m->offset = 100;
      m->size = 100 + sizeof DATA;
      m->data = DATA;
      m->data_len = sizeof DATA;
      break;
    case FCT_CMD_DECLARE:
      m->req = 5;
      snprintf (m->collection, sizeof m->collection, "rijks-2026");
      snprintf (m->painting, sizeof m->painting, "P1");
      m->tiles_expected = 4;
      m->priority = 9;
      m->json = "{\"title\": \"Still life\"}";
      m->json_len = strlen (m->json);
      break;
    case FCT_CMD_STATUS:
      m->req = 6;
      m->scope = FCT_SCOPE_TILE;
      snprintf (m->id, sizeof m->id, "P1");
      snprintf (m->tile, sizeof m->tile, "r00_c01");
      m->flags = FCT_STATUS_JOBS;
      break;
    case FCT_CMD_CANCEL:
    case FCT_CMD_RETRY:
    case FCT_CMD_FORGET:
      m->req = 7;
      m->scope = FCT_SCOPE_PAINTING;
      snprintf (m->id, sizeof m->id, "P1");
      break;
    case FCT_CMD_PRIORITY:
      m->req = 8;
      snprintf (m->painting, sizeof m->painting, "P1");
      m->priority = 0;
      break;
    case FCT_CMD_REPLY:
      m->req = 9;
      m->status = 201;
      snprintf (m->text, sizeof m->text, "stored");
      m->json = "{\"job\": \"P1.r00_c01\"}";
      m->json_len = strlen (m->json);
      break;
    default: break;
    }
}

static const fct_cmd_t ALL[] = {
  FCT_CMD_READY,         FCT_CMD_WELCOME,   FCT_CMD_HEARTBEAT, FCT_CMD_DISCONNECT,
  FCT_CMD_JOB,           FCT_CMD_PROGRESS,  FCT_CMD_RESULT,    FCT_CMD_FAIL,
  FCT_CMD_RELEASE,       FCT_CMD_JOB_ACK,   FCT_CMD_ABORT,     FCT_CMD_BLOB_HAVE,
  FCT_CMD_BLOB_HAVE_REP, FCT_CMD_PUT_BEGIN, FCT_CMD_PUT_STATE, FCT_CMD_PUT_CHUNK,
  FCT_CMD_PUT_ACK,       FCT_CMD_GET,       FCT_CMD_CHUNK,     FCT_CMD_SUBMIT,
  FCT_CMD_DECLARE,       FCT_CMD_STATUS,    FCT_CMD_CANCEL,    FCT_CMD_RETRY,
  FCT_CMD_PRIORITY,      FCT_CMD_REPLY,     FCT_CMD_RECALL,    FCT_CMD_FORGET,
};
#define NALL (sizeof ALL / sizeof ALL[0])

static int
nframes_of (fct_cmd_t c)
{
  return c == FCT_CMD_PUT_CHUNK || c == FCT_CMD_CHUNK ? 3 : 2;
}

/* Every field the decoder fills must equal the one encoded: compare the
 * re-encoding, plus the list contents and borrowed pointers directly. */
static void
test_roundtrip (void)
{
  for (size_t i = 0; i < NALL; i++)
    {
      fct_msg_t m, d;
      sample (ALL[i], &m);
      wire_t w, w2;
      REQUIRE (encode (&m, &w) == 0);
      fct_proto_reason_t reason;
      fct_msg_init (&d, FCT_CMD_NONE);
      int rc = decode_wire (&w, nframes_of (ALL[i]), &d, &reason);
      CHECK_MSG (rc == 0, "%s: reason %s", fct_proto_cmd_name (ALL[i]),
                 fct_proto_reason_name (reason));
      if (rc)
        continue;
      CHECK (d.cmd == ALL[i]);
      CHECK (strcmp (d.job, m.job) == 0);
      CHECK (d.nentries == m.nentries);
      for (size_t k = 0; k < d.nentries && k < m.nentries; k++)
        {
          CHECK (strcmp (d.entries[k].name, m.entries[k].name) == 0);
          CHECK (d.entries[k].size == m.entries[k].size);
          CHECK (memcmp (d.entries[k].sha, m.entries[k].sha, 32) == 0);
        }
      CHECK (d.nrefs == m.nrefs);
      for (size_t k = 0; k < d.nrefs && k < m.nrefs; k++)
        CHECK (strcmp (d.refs[k].job, m.refs[k].job) == 0 && d.refs[k].attempt == m.refs[k].attempt
               && d.refs[k].permille == m.refs[k].permille);
      CHECK (d.nhashes == m.nhashes
             && (!d.nhashes || memcmp (d.hashes, m.hashes, 32 * d.nhashes) == 0));
      CHECK (d.npresent == m.npresent
             && (!d.npresent || memcmp (d.present, m.present, d.npresent) == 0));
      CHECK (d.json_len == m.json_len && (!d.json_len || memcmp (d.json, m.json, d.json_len) == 0));
      CHECK (d.data_len == m.data_len && (!d.data_len || memcmp (d.data, m.data, d.data_len) == 0));
      CHECK (d.nkinds == m.nkinds);
      REQUIRE (encode (&d, &w2) == 0);
      CHECK_MSG (w2.body.len == w.body.len && memcmp (w2.body.buf, w.body.buf, w.body.len) == 0,
                 "%s re-encodes differently", fct_proto_cmd_name (ALL[i]));
      CHECK (memcmp (w.header, w2.header, 8) == 0);
      if (ALL[i] == FCT_CMD_READY)
        CHECK (strcmp (d.worker, "lab-pc-07") == 0 && d.slots == 1 && d.threads == 8
               && d.mem_mb == 16000 && d.heartbeat_ms == 1000 && strcmp (d.kinds[1], "noop") == 0);
      if (ALL[i] == FCT_CMD_WELCOME)
        CHECK (d.session == 0x0123456789abcdefull && d.liveness == 3 && d.window == 16u << 20);
      if (ALL[i] == FCT_CMD_JOB)
        CHECK (d.attempt == 1 && d.lease_ms == 30000 && d.priority == 7
               && strcmp (d.painting, "P1") == 0 && strcmp (d.tile, "r00_c01") == 0
               && strcmp (d.collection, "rijks-2026") == 0 && strcmp (d.kind, "fit_tile") == 0);
      if (ALL[i] == FCT_CMD_FAIL)
        CHECK (strcmp (d.code, "format") == 0 && strstr (d.text, "truncated JPEG"));
      if (ALL[i] == FCT_CMD_CHUNK)
        CHECK (d.offset == 100 && d.size == 100 + sizeof DATA && d.req == 4);
      if (ALL[i] == FCT_CMD_REPLY)
        CHECK (d.status == 201 && d.req == 9 && strcmp (d.text, "stored") == 0);
      wire_free (&w);
      wire_free (&w2);
      fct_msg_clear (&d);
    }
}

/* Every strict prefix of every body is refused, and so is one extra byte. */
static void
test_truncation (void)
{
  size_t refused = 0, total = 0;
  for (size_t i = 0; i < NALL; i++)
    {
      fct_msg_t m, d;
      sample (ALL[i], &m);
      wire_t w;
      REQUIRE (encode (&m, &w) == 0);
      fct_msg_init (&d, FCT_CMD_NONE);
      for (size_t len = 0; len < w.body.len; len++)
        {
          fct_proto_reason_t reason = FCT_BAD_NONE;
          total++;
          if (decode_bytes (w.header, 8, w.body.buf, len, w.data, w.data_len, nframes_of (ALL[i]),
                            &d, &reason)
              != 0)
            {
              refused++;
              CHECK (reason == FCT_BAD_FIELD || reason == FCT_BAD_SIZE);
              CHECK (d.cmd == FCT_CMD_NONE && d.entries == NULL && d.refs == NULL);
            }
          else
            fprintf (stderr, "%s: prefix of %zu/%zu bytes accepted\n", fct_proto_cmd_name (ALL[i]),
                     len, w.body.len);
          fct_msg_clear (&d);
        }
      uint8_t *longer = malloc (w.body.len + 1);
      memcpy (longer, w.body.buf, w.body.len);
      longer[w.body.len] = 0;
      fct_proto_reason_t reason = FCT_BAD_NONE;
      CHECK (decode_bytes (w.header, 8, longer, w.body.len + 1, w.data, w.data_len,
                           nframes_of (ALL[i]), &d, &reason)
             != 0);
      CHECK (reason == FCT_BAD_FIELD);
      free (longer);
      wire_free (&w);
    }
  CHECK (refused == total);
}

static fct_proto_reason_t
reason_of (const fct_msg_t *m)
{
  /* Encode without checks is not possible, so build the wire by hand where
   * the encoder would refuse: callers use raw_* helpers below. */
  wire_t w;
  fct_msg_t d;
  fct_proto_reason_t reason = FCT_BAD_NONE;
  if (encode (m, &w) != 0)
    {
      wire_free (&w);
      return FCT_BAD_COUNT_;
    }
  fct_msg_init (&d, FCT_CMD_NONE);
  if (decode_wire (&w, nframes_of (m->cmd), &d, &reason) == 0)
    reason = FCT_BAD_NONE;
  fct_msg_clear (&d);
  wire_free (&w);
  return reason;
}

/* Patch byte `at` of the body of a valid sample and decode it. */
static fct_proto_reason_t
patched (fct_cmd_t cmd, size_t at, uint8_t value)
{
  fct_msg_t m, d;
  sample (cmd, &m);
  wire_t w;
  REQUIRE (encode (&m, &w) == 0);
  REQUIRE (at < w.body.len);
  w.body.buf[at] = value;
  fct_proto_reason_t reason = FCT_BAD_NONE;
  fct_msg_init (&d, FCT_CMD_NONE);
  if (decode_wire (&w, nframes_of (cmd), &d, &reason) == 0)
    reason = FCT_BAD_NONE;
  fct_msg_clear (&d);
  wire_free (&w);
  return reason;
}

static void
test_fields (void)
{
  fct_msg_t m;
  fct_err_t err;
  uint8_t h[8];
  fct_buf_t b = { 0 };

  /* The encoder refuses out-of-range values (so does the decoder: patched). */
  sample (FCT_CMD_READY, &m);
  m.slots = 0;
  fct_err_clear (&err);
  CHECK (fct_proto_encode (&m, h, &b, &err) == -1 && strstr (err.msg, "READY.slots"));
  CHECK (b.len == 0);
  fct_buf_free (&b);
  sample (FCT_CMD_JOB, &m);
  m.lease_ms = 999;
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_JOB, &m);
  snprintf (m.tile, sizeof m.tile, "r00/c01");
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_SUBMIT, &m);
  snprintf (ENTRIES[1].name, sizeof ENTRIES[1].name, "tiles/../../etc/passwd");
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_SUBMIT, &m);
  snprintf (ENTRIES[1].name, sizeof ENTRIES[1].name, "/abs");
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_SUBMIT, &m);
  snprintf (ENTRIES[1].name, sizeof ENTRIES[1].name, "dome.lp"); /* duplicate of [0] */
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_SUBMIT, &m);
  m.painting[0] = 0; /* required id */
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_SUBMIT, &m);
  m.collection[0] = 0; /* optional id */
  CHECK (reason_of (&m) == FCT_BAD_NONE);
  sample (FCT_CMD_STATUS, &m);
  m.tile[0] = 0; /* scope tile needs a tile */
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_STATUS, &m);
  m.scope = FCT_SCOPE_FARM;
  m.id[0] = m.tile[0] = 0;
  CHECK (reason_of (&m) == FCT_BAD_NONE);
  sample (FCT_CMD_CHUNK, &m);
  m.status = FCT_CHUNK_NOT_FOUND; /* error with data */
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_CHUNK, &m);
  m.size = 100; /* data beyond the blob */
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_PUT_CHUNK, &m);
  m.data_len = 0;
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_WELCOME, &m);
  m.window = m.chunk_max - 1;
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_FAIL, &m);
  snprintf (m.text, sizeof m.text, "bad \xc0\xaf overlong");
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_FAIL, &m);
  snprintf (m.text, sizeof m.text, "surrogate \xed\xa0\x80");
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  sample (FCT_CMD_FAIL, &m);
  snprintf (m.text, sizeof m.text, "ok \xe2\x82\xac \xf0\x9f\x8e\xa8");
  CHECK (reason_of (&m) == FCT_BAD_NONE);
  sample (FCT_CMD_FAIL, &m);
  snprintf (m.code, sizeof m.code, "Format");
  CHECK (reason_of (&m) == FCT_BAD_COUNT_);
  fct_buf_free (&b);

  /* Decoder side, on patched bytes of valid messages. */
  /* READY body: u8 len "lab-pc-07"(9) then slots u16 at 10..11. */
  CHECK (patched (FCT_CMD_READY, 10, 1) == FCT_BAD_NONE);     /* slots 0x0101 = 257: valid */
  CHECK (patched (FCT_CMD_READY, 11, 0) == FCT_BAD_FIELD);    /* slots 0 */
  CHECK (patched (FCT_CMD_READY, 10, 0x10) == FCT_BAD_FIELD); /* slots 4097 > 1024 */
  CHECK (patched (FCT_CMD_READY, 3, '/') == FCT_BAD_FIELD);   /* worker id with '/' */
  CHECK (patched (FCT_CMD_READY, 1, '.') == FCT_BAD_FIELD);   /* id starting with '.' */
  CHECK (patched (FCT_CMD_READY, 0, 200) == FCT_BAD_FIELD);   /* id length over 128 */
  /* BLOB_HAVE_REP: req u64, count u16, then 0/1 bytes. */
  CHECK (patched (FCT_CMD_BLOB_HAVE_REP, 10, 2) == FCT_BAD_FIELD);
  /* BLOB_HAVE count 0xffff > 4096 */
  CHECK (patched (FCT_CMD_BLOB_HAVE, 8, 0xff) == FCT_BAD_SIZE);
  /* JSON length over 1 MiB in DECLARE: req 8, coll 11, painting 3, tiles 4, prio 1 -> json len
   * at 27. */
  CHECK (patched (FCT_CMD_DECLARE, 27, 0x7f) == FCT_BAD_SIZE);

  /* Header checks. */
  fct_msg_t d;
  fct_msg_init (&d, FCT_CMD_NONE);
  sample (FCT_CMD_HEARTBEAT, &m);
  wire_t w;
  REQUIRE (encode (&m, &w) == 0);
  fct_proto_reason_t reason;
  uint8_t hh[9];
  memcpy (hh, w.header, 8);
  hh[0] = 'X';
  CHECK (decode_bytes (hh, 8, w.body.buf, w.body.len, NULL, 0, 2, &d, &reason) == -1
         && reason == FCT_BAD_SIGNATURE);
  CHECK (decode_bytes (w.header, 7, w.body.buf, w.body.len, NULL, 0, 2, &d, &reason) == -1
         && reason == FCT_BAD_SIGNATURE);
  memcpy (hh, w.header, 8);
  hh[4] = 2;
  CHECK (decode_bytes (hh, 8, w.body.buf, w.body.len, NULL, 0, 2, &d, &reason) == -1
         && reason == FCT_BAD_VERSION && d.version == 2);
  fct_msg_clear (&d);
  memcpy (hh, w.header, 8);
  hh[5] = 0x77;
  CHECK (decode_bytes (hh, 8, w.body.buf, w.body.len, NULL, 0, 2, &d, &reason) == -1
         && reason == FCT_BAD_COMMAND);
  memcpy (hh, w.header, 8);
  hh[7] = 1;
  CHECK (decode_bytes (hh, 8, w.body.buf, w.body.len, NULL, 0, 2, &d, &reason) == -1
         && reason == FCT_BAD_COMMAND);
  CHECK (decode_bytes (w.header, 8, w.body.buf, w.body.len, NULL, 0, 1, &d, &reason) == -1
         && reason == FCT_BAD_FRAMES);
  CHECK (decode_bytes (w.header, 8, w.body.buf, w.body.len, NULL, 0, 3, &d, &reason) == -1
         && reason == FCT_BAD_FRAMES);
  wire_free (&w);

  /* Names, hex, validity helpers. */
  CHECK (fct_proto_valid_path ("tiles/r00_c00/img.jpg", 21));
  CHECK (!fct_proto_valid_path ("a//b", 4));
  CHECK (!fct_proto_valid_path ("a/b/", 4));
  CHECK (!fct_proto_valid_path ("a/b/c/d/e/f/g/h/i", 17)); /* 9 components */
  CHECK (!fct_proto_valid_path ("tiles/.hidden", 13));
  CHECK (fct_proto_valid_id ("a", 1) && !fct_proto_valid_id ("", 0)
         && !fct_proto_valid_id ("a b", 3));
  uint8_t sha[32], back[32];
  char hex[65];
  fill_sha (sha, 3);
  fct_proto_hex (sha, hex);
  CHECK (strlen (hex) == 64 && fct_proto_unhex (hex, back) == 0 && memcmp (sha, back, 32) == 0);
  hex[10] = 'g';
  CHECK (fct_proto_unhex (hex, back) == -1);
  CHECK (fct_proto_unhex ("abc", back) == -1);
}

/* A decoded message re-encodes to the same bytes: mutate valid encodings at
 * random and check that whatever is accepted is canonical.  Under ASan this
 * also shows that no mutation reads out of bounds. */
static void
test_mutations (void)
{
  uint64_t seed = 0x9e3779b97f4a7c15ull;
  size_t accepted = 0;
  for (int it = 0; it < 20000; it++)
    {
      fct_cmd_t cmd = ALL[it % NALL];
      fct_msg_t m, d;
      sample (cmd, &m);
      wire_t w;
      REQUIRE (encode (&m, &w) == 0);
      int flips = 1 + (int)(seed % 3);
      for (int k = 0; k < flips && w.body.len; k++)
        {
          seed = seed * 6364136223846793005ull + 1442695040888963407ull;
          size_t at = (size_t)(seed >> 33) % w.body.len;
          w.body.buf[at] ^= (uint8_t)(1u << ((seed >> 20) & 7));
        }
      fct_proto_reason_t reason;
      fct_msg_init (&d, FCT_CMD_NONE);
      if (decode_wire (&w, nframes_of (cmd), &d, &reason) == 0)
        {
          accepted++;
          wire_t w2;
          REQUIRE (encode (&d, &w2) == 0);
          CHECK (w2.body.len == w.body.len && memcmp (w2.body.buf, w.body.buf, w.body.len) == 0);
          wire_free (&w2);
        }
      fct_msg_clear (&d);
      wire_free (&w);
    }
  /* Many single-bit flips land in hashes, sizes or text and stay valid. */
  fprintf (stderr, "mutations: %zu of 20000 accepted, each re-encoded identically\n", accepted);
  CHECK (accepted > 1000 && accepted < 20000);
}

static void
test_sha256 (void)
{
  uint8_t out[32];
  char hex[65];
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_sha256 ("abc", 3, out, &err) == 0);
  fct_proto_hex (out, hex);
  CHECK (strcmp (hex, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad") == 0);
  REQUIRE (fct_sha256 (NULL, 0, out, &err) == 0);
  fct_proto_hex (out, hex);
  CHECK (strcmp (hex, "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855") == 0);
  /* Streaming in odd pieces gives the one-shot digest ("abcdbcde..." 448-bit vector). */
  const char *v = "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
  fct_sha256_t *ctx = NULL;
  REQUIRE (fct_sha256_new (&ctx, &err) == 0);
  size_t n = strlen (v);
  for (size_t i = 0; i < n; i += 5)
    fct_sha256_update (ctx, v + i, n - i < 5 ? n - i : 5, &err);
  REQUIRE (fct_sha256_final (ctx, out, &err) == 0);
  fct_proto_hex (out, hex);
  CHECK (strcmp (hex, "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1") == 0);
  fct_sha256_destroy (&ctx);
  CHECK (ctx == NULL);
  char path[] = "/tmp/fct_sha_XXXXXX";
  int fd = mkstemp (path);
  REQUIRE (fd >= 0);
  REQUIRE (write (fd, "abc", 3) == 3);
  close (fd);
  uint64_t size = 0;
  REQUIRE (fct_sha256_file (path, out, &size, &err) == 0);
  fct_proto_hex (out, hex);
  CHECK (size == 3 && strncmp (hex, "ba7816bf", 8) == 0);
  unlink (path);
  CHECK (fct_sha256_file ("/nonexistent/x", out, NULL, &err) == -1
         && strstr (err.msg, "/nonexistent/x"));
}

static void
test_submit_digest (void)
{
  fct_msg_t a, b;
  uint8_t da[32], db[32];
  fct_err_t err;
  fct_err_clear (&err);
  sample (FCT_CMD_SUBMIT, &a);
  sample (FCT_CMD_SUBMIT, &b);
  b.req = 12345;
  REQUIRE (fct_proto_submit_digest (&a, da, &err) == 0);
  REQUIRE (fct_proto_submit_digest (&b, db, &err) == 0);
  CHECK (memcmp (da, db, 32) == 0); /* req is not content */
  b.json = "{}";
  b.json_len = 2;
  REQUIRE (fct_proto_submit_digest (&b, db, &err) == 0);
  CHECK (memcmp (da, db, 32) != 0);
}

/* The ZeroMQ path: a ROUTER receives from a DEALER over inproc; garbage is
 * refused with its reason and the next valid message still arrives. */
static void
test_zmq (void)
{
  void *ctx = zmq_ctx_new ();
  void *router = zmq_socket (ctx, ZMQ_ROUTER);
  void *dealer = zmq_socket (ctx, ZMQ_DEALER);
  int zero = 0;
  zmq_setsockopt (router, ZMQ_LINGER, &zero, sizeof zero);
  zmq_setsockopt (dealer, ZMQ_LINGER, &zero, sizeof zero);
  REQUIRE (zmq_bind (router, "inproc://proto-test") == 0);
  REQUIRE (zmq_connect (dealer, "inproc://proto-test") == 0);
  fct_err_t err;
  fct_err_clear (&err);
  fct_msg_t m, d;
  fct_peer_t peer;
  fct_proto_reason_t reason;
  fct_msg_init (&d, FCT_CMD_NONE);

  /* Nothing yet. */
  CHECK (fct_proto_recv (router, &peer, &d, ZMQ_DONTWAIT, &reason, &err) == 1);

  /* Garbage: one frame, random bytes. */
  zmq_send (dealer, "hello", 5, 0);
  /* Four frames with a valid header. */
  sample (FCT_CMD_HEARTBEAT, &m);
  wire_t w;
  REQUIRE (encode (&m, &w) == 0);
  zmq_send (dealer, w.header, 8, ZMQ_SNDMORE);
  zmq_send (dealer, w.body.buf, w.body.len, ZMQ_SNDMORE);
  zmq_send (dealer, "x", 1, ZMQ_SNDMORE);
  zmq_send (dealer, "y", 1, 0);
  wire_free (&w);
  /* Then a valid PUT_CHUNK with its data frame. */
  sample (FCT_CMD_PUT_CHUNK, &m);
  REQUIRE (fct_proto_send (dealer, NULL, &m, 0, &err) == 0);

  fct_err_clear (&err);
  CHECK (fct_proto_recv (router, &peer, &d, 0, &reason, &err) == -1 && err.code == FCT_EPROTO
         && reason == FCT_BAD_SIGNATURE && peer.len > 0);
  fct_err_clear (&err);
  CHECK (fct_proto_recv (router, &peer, &d, 0, &reason, &err) == -1 && reason == FCT_BAD_FRAMES);
  fct_err_clear (&err);
  REQUIRE (fct_proto_recv (router, &peer, &d, 0, &reason, &err) == 0);
  CHECK (d.cmd == FCT_CMD_PUT_CHUNK && d.data_len == sizeof DATA && d.offset == 4096);
  fct_peer_t back = peer;
  fct_msg_clear (&d);

  /* Reply through the ROUTER to that peer. */
  sample (FCT_CMD_PUT_ACK, &m);
  REQUIRE (fct_proto_send (router, &back, &m, ZMQ_DONTWAIT, &err) == 0);
  REQUIRE (fct_proto_recv (dealer, NULL, &d, 0, &reason, &err) == 0);
  CHECK (d.cmd == FCT_CMD_PUT_ACK && d.offset == 9096);
  fct_msg_clear (&d);

  /* An invalid message is never sent. */
  sample (FCT_CMD_READY, &m);
  m.nkinds = 0;
  fct_err_clear (&err);
  CHECK (fct_proto_send (dealer, NULL, &m, 0, &err) == -1 && err.code == FCT_EINVAL);

  zmq_close (dealer);
  zmq_close (router);
  zmq_ctx_term (ctx);
}

/* FCT_WRITE_CORPUS=dir writes every sample in the layout of
 * tests/fuzz/fuzz_proto.c, to seed the fuzzer's corpus. */
static void
write_corpus (const char *dir)
{
  for (size_t i = 0; i < NALL; i++)
    {
      fct_msg_t m;
      sample (ALL[i], &m);
      wire_t w;
      REQUIRE (encode (&m, &w) == 0);
      char path[512];
      snprintf (path, sizeof path, "%s/%s", dir, fct_proto_cmd_name (ALL[i]));
      FILE *f = fopen (path, "wb");
      REQUIRE (f);
      int n = nframes_of (ALL[i]);
      fputc (n - 1, f);
      fputc (0, f);
      fputc (8, f);
      fwrite (w.header, 1, 8, f);
      if (n == 3)
        {
          fputc ((int)(w.body.len >> 8), f);
          fputc ((int)(w.body.len & 255), f);
        }
      fwrite (w.body.buf, 1, w.body.len, f);
      if (n == 3)
        fwrite (w.data, 1, w.data_len > 64 ? 64 : w.data_len, f);
      fclose (f);
      wire_free (&w);
    }
}

int
main (void)
{
  if (getenv ("FCT_WRITE_CORPUS"))
    {
      write_corpus (getenv ("FCT_WRITE_CORPUS"));
      return 0;
    }
  test_roundtrip ();
  test_truncation ();
  test_fields ();
  test_mutations ();
  test_sha256 ();
  test_submit_digest ();
  test_zmq ();
  return fct_check_done ();
}
