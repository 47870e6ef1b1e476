/* coord_priv.h: what coord.c (loop, outbox, sessions, timers, dispatch,
 * life cycle) and coord_handlers.c (one handler per command) share: the
 * coordinator's state and the helpers both sides call.  Private to the
 * coordinator library. */
#ifndef FACTURE_COORD_PRIV_H
#define FACTURE_COORD_PRIV_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/blobstore.h"
#include "facture/coord.h"
#include "facture/curve.h"
#include "facture/json.h"
#include "facture/proto.h"

#define BATCH 256
#define OUTBOX_MAX (32u << 20)
#define SESSIONS_MAX 4096
#define EXPIRY_EVERY_MS 250
#define RESYNC_EVERY_MS 2000

typedef struct
{
  bool used;
  fct_peer_t peer;
  char name[FCT_PROTO_ID_MAX + 1];
  uint32_t slots, busy, threads, mem_mb;
  char kinds[FCT_PROTO_KINDS_MAX][FCT_PROTO_KIND_MAX + 1];
  size_t nkinds;
  int64_t last_recv, last_sent, given_work; /* monotonic ms */
  bool skip;                                /* no job of its kinds this round */
  bool gone; /* a send found its connection gone: no more JOBs until it is lost or reconnects */
  /* the last RECALL sent to it: not asked again while it is its newest lease */
  char recalled[FCT_PROTO_ID_MAX + 1];
  uint32_t recalled_attempt;
} session_t;

typedef struct
{
  fct_wire_t w;
  bool is_job; /* a JOB: release the lease if it cannot be sent */
  bool is_reply; /* a REPLY (req): answered 503 instead when the commit fails */
  uint64_t req;
  fct_peer_t peer;
  char job[FCT_PROTO_ID_MAX + 1];
  uint32_t attempt;
  char worker[FCT_PROTO_ID_MAX + 1];
} out_t;

struct fct_coord
{
  fct_coord_config_t cfg;
  fct_log_t log;
  void *ctx, *sock;
  fct_zap_t *zap;
  char endpoint[256];
  uint64_t session_id;
  fct_journal_t *journal;
  fct_blobstore_t *blobs;
  int blob_done_fd; /* readable: PUT_ACKs of the blob store's ingest threads wait */
  session_t *sess;
  size_t nsess;
  out_t *out;
  size_t nout, capout, outbytes;
  fct_coord_counters_t n;
  int64_t mono, wall;
  int64_t next_expiry, next_resync, next_ready;
  bool may_dispatch;
  /* No leases while the store's disk is under dispatch_reserve_mb: the
   * results could not be stored.  paused_mb: the free space then. */
  bool paused;
  uint64_t paused_mb;
  int64_t paused_logged; /* monotonic ms */
  int sweep_prefix;      /* FORGET farm: the objects/ folder it goes on from */
  uint8_t *chunk_buf;
};

/* coord.c: outbox (answers sent after the commit), sessions, journal. */
out_t *co_enqueue (fct_coord_t *c, const fct_peer_t *peer, const fct_msg_t *m);
void co_reply (fct_coord_t *c, const fct_peer_t *peer, uint64_t req, int status, const char *text,
               const char *json, size_t json_len);
void co_disconnect (fct_coord_t *c, const fct_peer_t *peer, const char *why);
void co_job_ack (fct_coord_t *c, const fct_peer_t *peer, const char *job, uint32_t attempt,
                 int outcome, const char *note);
void co_abort_job (fct_coord_t *c, const fct_peer_t *peer, const char *job, uint32_t attempt,
                   const char *why);
session_t *co_by_peer (fct_coord_t *c, const fct_peer_t *p);
/* Counts a send's outcome rc (0 or -1 with errno): messages_out, or
 * send_eagain / send_fail, and marks p's session gone on EHOSTUNREACH
 * (p may be NULL).  Leaves errno as it found it. */
/* Sends the PUT_ACKs of the uploads the blob store's sync thread has
 * finished (coord_handlers.c). */
void co_blob_done (fct_coord_t *c);
void co_count_send (fct_coord_t *c, const fct_peer_t *p, int rc);
session_t *co_by_name (fct_coord_t *c, const char *name);
session_t *co_new_session (fct_coord_t *c);
void co_drop_session (fct_coord_t *c, session_t *s);
void co_busy_dec (fct_coord_t *c, const char *worker);
int co_txn (fct_coord_t *c, fct_err_t *err);
/* CLOCK_MONOTONIC in ms (c->mono is the loop iteration's). */
int64_t co_mono_ms (void);
/* Commits the batch and sends its outbox now (a handler that must act
 * only on what is durable: FORGET); after a failed commit nothing is sent. */
int co_flush (fct_coord_t *c, fct_err_t *err);
int co_fail_leases_of (fct_coord_t *c, const char *worker, const char *what, const char *message,
                       fct_err_t *err);
/* coord_handlers.c: one received, valid message. */
int co_handle (fct_coord_t *c, const fct_peer_t *p, fct_msg_t *m, fct_err_t *err);

#endif
