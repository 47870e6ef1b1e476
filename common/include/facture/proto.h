/* proto.h: the farm protocol codec (FCTP version 1, docs/protocol.md).
 *
 * This module is the only code that touches raw ZeroMQ frames.  A message is
 * a fct_msg_t: one flat struct holding every field any command can carry;
 * each command uses the subset docs/protocol.md §3 lists, in that order.
 * One table per command drives both the encoder and the decoder, so the two
 * cannot disagree.  The decoder checks the signature, version, flags,
 * command, frame count, every field's type and range, list counts, name
 * uniqueness in manifests and that no byte is left over; a message that
 * fails is refused as a whole (fct_proto_reason_t says why, so the caller can
 * count it) and nothing of it may be used.  The encoder applies the same
 * checks, so we never send what we would refuse.
 *
 * Sizes: header 8 bytes; body <= FCT_PROTO_BODY_MAX; data frame <=
 * FCT_PROTO_CHUNK_MAX.  Decoding allocates only the variable lists
 * (manifest entries, job refs, hashes), each capped.
 *
 * Threads: a fct_msg_t belongs to one thread; the functions keep no state.
 */
#ifndef FACTURE_PROTO_H
#define FACTURE_PROTO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_PROTO_VERSION 1
#define FCT_PROTO_HEADER_LEN 8
#define FCT_PROTO_ID_MAX 128                /* id fields, bytes */
#define FCT_PROTO_KIND_MAX 32               /* kind fields, bytes */
#define FCT_PROTO_PATH_MAX 255              /* manifest names, bytes */
#define FCT_PROTO_PATH_PARTS 8              /* components of a manifest name */
#define FCT_PROTO_TEXT_MAX 4096             /* text fields, bytes */
#define FCT_PROTO_JSON_MAX (1u << 20)       /* json fields, bytes */
#define FCT_PROTO_REPLY_JSON_MAX (8u << 20) /* REPLY.body, bytes */
#define FCT_PROTO_MANIFEST_MAX 4096         /* manifest entries */
#define FCT_PROTO_REFS_MAX 1024             /* jobs listed by READY/HEARTBEAT */
#define FCT_PROTO_KINDS_MAX 16              /* kinds listed by READY */
#define FCT_PROTO_HASHES_MAX 4096           /* blobs in one BLOB_HAVE */
#define FCT_PROTO_CHUNK_MIN 4096u           /* smallest chunk_max allowed */
#define FCT_PROTO_CHUNK_MAX (4u << 20)      /* data frame, bytes */
#define FCT_PROTO_WINDOW_MAX (256u << 20)   /* credit window, bytes */
#define FCT_PROTO_BODY_MAX (9u << 20)       /* body frame, bytes */
#define FCT_PROTO_MSG_MAX (16 << 20)        /* ZMQ_MAXMSGSIZE to set on sockets */
#define FCT_PROTO_BLOB_MAX (64ull << 30)    /* one blob, bytes */
#define FCT_PROTO_PEER_MAX 255              /* ZeroMQ routing id, bytes */
#define FCT_SHA_LEN 32

  typedef enum
  {
    FCT_CMD_NONE = 0,
    /* worker session */
    FCT_CMD_READY = 0x01,
    FCT_CMD_WELCOME = 0x02,
    FCT_CMD_HEARTBEAT = 0x03,
    FCT_CMD_DISCONNECT = 0x04,
    FCT_CMD_JOB = 0x05,
    FCT_CMD_PROGRESS = 0x06,
    FCT_CMD_RESULT = 0x07,
    FCT_CMD_FAIL = 0x08,
    FCT_CMD_RELEASE = 0x09,
    FCT_CMD_JOB_ACK = 0x0A,
    FCT_CMD_ABORT = 0x0B,
    FCT_CMD_RECALL = 0x0C,
    /* blob store */
    FCT_CMD_BLOB_HAVE = 0x20,
    FCT_CMD_BLOB_HAVE_REP = 0x21,
    FCT_CMD_PUT_BEGIN = 0x22,
    FCT_CMD_PUT_STATE = 0x23,
    FCT_CMD_PUT_CHUNK = 0x24,
    FCT_CMD_PUT_ACK = 0x25,
    FCT_CMD_GET = 0x26,
    FCT_CMD_CHUNK = 0x27,
    /* producer and client requests */
    FCT_CMD_SUBMIT = 0x40,
    FCT_CMD_DECLARE = 0x41,
    FCT_CMD_STATUS = 0x42,
    FCT_CMD_CANCEL = 0x43,
    FCT_CMD_RETRY = 0x44,
    FCT_CMD_PRIORITY = 0x45,
    FCT_CMD_REPLY = 0x46,
    FCT_CMD_FORGET = 0x47,
  } fct_cmd_t;

  /* JOB_ACK.outcome */
  enum
  {
    FCT_OUTCOME_STORED = 0,
    FCT_OUTCOME_DUPLICATE = 1,
    FCT_OUTCOME_STALE = 2,
    FCT_OUTCOME_MISSING = 3,
    FCT_OUTCOME_REQUEUED = 4,
    FCT_OUTCOME_HELD = 5,
    FCT_OUTCOME_INVALID = 6,
  };
  /* PUT_STATE.status */
  enum
  {
    FCT_PUT_SEND = 0,
    FCT_PUT_PRESENT = 1,
    FCT_PUT_REFUSED = 2,
    FCT_PUT_BUSY = 3 /* another connection uploads this blob, or every slot is taken: try again */
  };
  /* PUT_ACK.status */
  enum
  {
    FCT_PUTACK_MORE = 0,
    FCT_PUTACK_STORED = 1,
    FCT_PUTACK_BAD_HASH = 2,
    FCT_PUTACK_RESYNC = 3,
    FCT_PUTACK_IO = 4
  };
  /* CHUNK.status */
  enum
  {
    FCT_CHUNK_OK = 0,
    FCT_CHUNK_NOT_FOUND = 1,
    FCT_CHUNK_RANGE = 2,
    FCT_CHUNK_IO = 3
  };
  /* STATUS/CANCEL/RETRY scope */
  enum
  {
    FCT_SCOPE_FARM = 0,
    FCT_SCOPE_COLLECTION = 1,
    FCT_SCOPE_PAINTING = 2,
    FCT_SCOPE_TILE = 3,
    FCT_SCOPE_JOB = 4
  };
  /* STATUS.flags */
  enum
  {
    FCT_STATUS_JOBS = 1,
    FCT_STATUS_WORKERS = 2
  };

  /* Why a message was refused (for the bad_frames_<reason> counters). */
  typedef enum
  {
    FCT_BAD_NONE = 0,
    FCT_BAD_FRAMES,    /* wrong number of frames, or a missing routing id */
    FCT_BAD_SIGNATURE, /* header not 8 bytes or not "FCTP" */
    FCT_BAD_VERSION,   /* another protocol version (the header was otherwise sane) */
    FCT_BAD_COMMAND,   /* unknown command or non-zero flags */
    FCT_BAD_FIELD,     /* a field out of its type or range, or bytes left over */
    FCT_BAD_SIZE,      /* a frame or list beyond its limit */
    FCT_BAD_COUNT_     /* number of reasons; not a reason */
  } fct_proto_reason_t;

  /* A stable name for a reason ("signature", "field", ...). */
  const char *fct_proto_reason_name (fct_proto_reason_t reason);
  /* The command's name as in docs/protocol.md ("READY"), or NULL if unknown. */
  const char *fct_proto_cmd_name (int cmd);

  /* One manifest entry: a file by relative name, size and SHA-256. */
  typedef struct
  {
    char name[FCT_PROTO_PATH_MAX + 1];
    uint64_t size;
    uint8_t sha[FCT_SHA_LEN];
  } fct_entry_t;

  /* A job a worker holds: READY.jobs, HEARTBEAT.jobs. */
  typedef struct
  {
    char job[FCT_PROTO_ID_MAX + 1];
    uint32_t attempt;
    uint16_t permille;
  } fct_ref_t;

  /* Every field of every command.  Strings are NUL-terminated.  Fields a
   * command does not carry are ignored by the encoder and zeroed by the
   * decoder. */
  typedef struct
  {
    fct_cmd_t cmd;
    uint8_t version; /* filled by the decoder; the encoder always writes 1 */

    uint64_t req, session, offset, size;
    uint32_t attempt, lease_ms, heartbeat_ms, mem_mb, chunk_max, window, length, tiles_expected;
    uint16_t slots, threads, permille;
    uint16_t status; /* REPLY.status, PUT_STATE/PUT_ACK/CHUNK.status */
    uint8_t outcome; /* JOB_ACK */
    uint8_t liveness, priority, scope, flags;
    uint8_t sha[FCT_SHA_LEN]; /* PUT_*, GET, CHUNK: the blob */

    char worker[FCT_PROTO_ID_MAX + 1];
    char job[FCT_PROTO_ID_MAX + 1];
    char collection[FCT_PROTO_ID_MAX + 1];
    char painting[FCT_PROTO_ID_MAX + 1];
    char tile[FCT_PROTO_ID_MAX + 1];
    char id[FCT_PROTO_ID_MAX + 1];     /* STATUS/CANCEL/RETRY target */
    char kind[FCT_PROTO_KIND_MAX + 1]; /* JOB, SUBMIT */
    char code[FCT_PROTO_KIND_MAX + 1]; /* FAIL: an fct_code_name */
    char text[FCT_PROTO_TEXT_MAX + 1]; /* reason / note / message */

    char kinds[FCT_PROTO_KINDS_MAX][FCT_PROTO_KIND_MAX + 1]; /* READY */
    size_t nkinds;

    /* Variable lists.  After decode the message owns them (fct_msg_clear
     * frees); for encode they are borrowed from the caller. */
    fct_entry_t *entries; /* manifest: JOB/SUBMIT inputs, RESULT outputs */
    size_t nentries;
    fct_ref_t *refs; /* READY/HEARTBEAT jobs */
    size_t nrefs;
    uint8_t (*hashes)[FCT_SHA_LEN]; /* BLOB_HAVE */
    size_t nhashes;
    uint8_t *present; /* BLOB_HAVE_REP, npresent bytes of 0/1 */
    size_t npresent;

    /* Borrowed: after decode they point into the frames decoded (or the
     * frames fct_proto_recv keeps in the message); for encode, into the
     * caller's memory.  json is not NUL-terminated. */
    const char *json; /* JOB/SUBMIT params, RESULT report, DECLARE info, REPLY body */
    size_t json_len;
    const uint8_t *data; /* PUT_CHUNK, CHUNK */
    size_t data_len;

    void *hold_; /* private: frames kept by fct_proto_recv */
    bool owned_; /* private: lists allocated by the decoder */
  } fct_msg_t;

  /* Zeroes *m and sets its command.  A fct_msg_t is about 6 KB; it may live on the stack. */
  void fct_msg_init (fct_msg_t *m, fct_cmd_t cmd);
  /* Frees what decode/recv allocated or kept and zeroes *m.  Safe on a
   * message that was only initialised.  Does not free the struct itself. */
  void fct_msg_clear (fct_msg_t *m);
  /* Takes the frames fct_proto_recv kept in *m away from it, so that
   * m->data (and json) stay valid after fct_msg_clear, until
   * fct_msg_hold_free of the result, which any one thread may call: a
   * received chunk handed to another thread without a copy.  NULL when the
   * message holds no frames (decoded from the caller's memory). */
  void *fct_msg_detach (fct_msg_t *m);
  void fct_msg_hold_free (void *hold);

  /* A raw frame, for the codec without ZeroMQ (tests, the fuzzer). */
  typedef struct
  {
    const uint8_t *data;
    size_t len;
  } fct_frame_t;

  /* A growable byte buffer for encoded bodies.  Caller owns buf; free with
   * fct_buf_free. */
  typedef struct
  {
    uint8_t *buf;
    size_t len, cap;
  } fct_buf_t;
  void fct_buf_free (fct_buf_t *b);

  /* Decodes frames[0..n) (header, body, optional data; no routing id) into
   * *m.  *m is output only: its previous contents are neither read nor freed
   * (it may be uninitialised), so clear a message before reusing it.  On failure returns -1,
   * *reason (may be NULL) says why, *err describes the first bad field ("JOB.lease_ms: 12 is out of
   * range 1000..86400000"), and *m is cleared.  m->json and m->data borrow
   * from the frames; m owns the lists (fct_msg_clear). */
  int fct_proto_decode (const fct_frame_t *frames, size_t n, fct_msg_t *m,
                        fct_proto_reason_t *reason, fct_err_t *err);

  /* Encodes *m: header[8] and the body (appended to *body, which the caller
   * owns and frees with fct_buf_free).  The data frame, if the command has
   * one, is m->data itself.  Fails with FCT_EINVAL naming the field if *m
   * would not pass fct_proto_decode. */
  int fct_proto_encode (const fct_msg_t *m, uint8_t header[FCT_PROTO_HEADER_LEN], fct_buf_t *body,
                        fct_err_t *err);

  /* The peer of a ROUTER message: its routing id and, when the connection is
   * authenticated by ZAP (CURVE), the User-Id property. */
  typedef struct
  {
    uint8_t id[FCT_PROTO_PEER_MAX];
    size_t len;
    char user[FCT_PROTO_ID_MAX + 1]; /* "" without ZAP */
    char role[16]; /* ZAP metadata X-Role ("worker", "agent", "client"); "" without */
  } fct_peer_t;

  /* Encodes and sends *m on a ZeroMQ socket.  peer: the destination when sock
   * is a ROUTER, NULL for a DEALER.  zmq_flags: 0 or ZMQ_DONTWAIT.  Returns 0,
   * or -1 with *err set and errno left as libzmq set it (EAGAIN: the peer is at
   * its high-water mark; EHOSTUNREACH: unknown peer with ROUTER_MANDATORY). */
  int fct_proto_send (void *sock, const fct_peer_t *peer, const fct_msg_t *m, int zmq_flags,
                      fct_err_t *err);

  /* As fct_proto_send, but the data frame (m->data, m->data_len > 0) goes to
   * libzmq without a copy (zmq_msg_init_data): takes ownership of m->data,
   * which must stay valid until data_free (m->data, hint) is called.  That
   * happens exactly once: from libzmq's I/O thread once the frame is written
   * or dropped, or before this returns when the send fails.  For the blob
   * transfer's pooled chunk buffers (facture/blobclient.h). */
  int fct_proto_send_zc (void *sock, const fct_peer_t *peer, const fct_msg_t *m, int zmq_flags,
                         void (*data_free) (void *data, void *hint), void *hint, fct_err_t *err);

  /* Receives one whole message from a ZeroMQ socket into *m (output only, as
   * for fct_proto_decode: clear a message before reusing it).
   * peer: filled with the routing id when sock is a ROUTER, NULL for a DEALER.
   * zmq_flags: 0 (block) or ZMQ_DONTWAIT.
   * Returns 0 with a valid message; 1 when ZMQ_DONTWAIT found nothing; -1 on
   * failure: err->code FCT_EPROTO for a refused message (all its frames were
   * consumed and dropped; *reason says why, and peer is filled when known, so
   * a caller can count it and answer a version mismatch) or FCT_EIO for a
   * socket error (errno as libzmq set it, e.g. EINTR or ETERM).
   * m->json and m->data stay valid until fct_msg_clear (m). */
  int fct_proto_recv (void *sock, fct_peer_t *peer, fct_msg_t *m, int zmq_flags,
                      fct_proto_reason_t *reason, fct_err_t *err);

  /* A message encoded for sending later (an outbox that is flushed after a
   * journal commit).  Caller owns it; free with fct_wire_free. */
  typedef struct
  {
    fct_peer_t peer;
    bool has_peer;
    int cmd;
    uint8_t header[FCT_PROTO_HEADER_LEN];
    fct_buf_t body;
    uint8_t *data; /* a copy of m->data */
    size_t data_len;
  } fct_wire_t;

  /* Encodes *m for peer (NULL: DEALER) into *w; copies everything it needs,
   * so *m may go away.  Fails like fct_proto_encode. */
  int fct_proto_wire (const fct_msg_t *m, const fct_peer_t *peer, fct_wire_t *w, fct_err_t *err);
  /* Sends an encoded message; returns and sets errno like fct_proto_send. */
  int fct_proto_send_wire (void *sock, const fct_wire_t *w, int zmq_flags, fct_err_t *err);
  void fct_wire_free (fct_wire_t *w);

  /* Lower-case hex of a SHA-256 (65 bytes with the NUL). */
  void fct_proto_hex (const uint8_t sha[FCT_SHA_LEN], char hex[2 * FCT_SHA_LEN + 1]);
  /* Parses 64 hex digits (either case); -1 if s is anything else. */
  int fct_proto_unhex (const char *s, uint8_t sha[FCT_SHA_LEN]);

  /* Field checks the codec uses, for code that takes ids from elsewhere
   * (command lines, config): true when s is a valid id / kind / path. */
  bool fct_proto_valid_id (const char *s, size_t len);
  bool fct_proto_valid_kind (const char *s, size_t len);
  bool fct_proto_valid_path (const char *s, size_t len);

  /* The content digest of a SUBMIT (all fields but req), used to tell an
   * identical resubmission (208) from a conflicting one (409).  Fails like
   * fct_proto_encode. */
  int fct_proto_submit_digest (const fct_msg_t *submit, uint8_t out[FCT_SHA_LEN], fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
