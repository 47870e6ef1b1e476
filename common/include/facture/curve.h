/* curve.h: transport security of the farm — CURVE keys, the allow-list of
 * peers, and the ZAP handler that refuses unknown keys.
 *
 * CurveZMQ (RFC 25/26) encrypts and authenticates every connection; on its
 * own it does not decide *who* may connect.  That is the job of the ZAP
 * handler (RFC 27): libzmq asks it, during each handshake, whether the
 * client's long-term public key may in, and it answers from an allow-list
 * file.  Design notes (../shared/reference/jobfarm.md 2):
 *
 * - Keys are 32 bytes, kept as 40-character Z85 text.  A key pair lives in
 *   two files written by `facture keygen NAME`: NAME.key (secret + public,
 *   mode 0600, refused when group/other can read it) and NAME.pub (public).
 *     # comment lines
 *     public-key <z85>
 *     secret-key <z85>          (NAME.key only)
 * - The allow-list is a text file, one peer a line:
 *     <public key z85> <name> <role>        role: worker | agent | client
 *   A line whose first non-blank character is '#' is a comment (Z85 keys
 *   may contain '#', so there are no trailing comments).  The handler re-reads the file when its
 * size or modification time changes, so a key is admitted without a restart; a file that no longer
 * parses keeps the last good list (and says so in the log).  Removing a key blocks new connections
 * only (ZAP runs at the handshake); the coordinator must also ignore a revoked User-Id.
 * - Accepted peers get ZAP user id = their allow-list name and the metadata
 *   property "X-Role" = their role; every message received on that
 *   connection then carries them (fct_curve_msg_peer).
 * - The server side sets ZMQ_ZAP_DOMAIN and ZMQ_ZAP_ENFORCE_DOMAIN=1, so
 *   that a missing or dead handler fails closed (libzmq 4.3.4 would
 *   otherwise accept every CURVE client when no handler is bound).
 * - The NULL mechanism (no CURVE, only for loopback binds) is answered 200
 *   only when the handler was started with allow_null; PLAIN is refused.
 * - CURVE is on by default for any endpoint that is not loopback
 *   (fct_curve_endpoint_is_local).
 *
 * One ZAP handler per ZeroMQ context (inproc://zeromq.zap.01 is bound once
 * per context); it runs in its own thread and owns its sockets.  Counters
 * are read with fct_zap_stats from any thread.
 */
#ifndef FACTURE_CURVE_H
#define FACTURE_CURVE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/log.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_CURVE_Z85_LEN 40                /* characters of a Z85 key */
#define FCT_CURVE_NAME_MAX 64               /* longest peer name (bytes) */
#define FCT_CURVE_ALLOW_MAX 100000          /* most lines in an allow-list */
#define FCT_CURVE_KEYFILE_MAX 4096          /* largest key file read (bytes) */
#define FCT_CURVE_ALLOWFILE_MAX (16u << 20) /* largest allow-list file (bytes) */
#define FCT_ZAP_REFUSED_MAX 64              /* refused keys remembered (oldest dropped) */
#define FCT_ZAP_DOMAIN "facture"

  typedef struct
  {
    char public_z85[FCT_CURVE_Z85_LEN + 1];
    char secret_z85[FCT_CURVE_Z85_LEN + 1]; /* "" when only the public key is known */
  } fct_curve_keypair_t;

  /* true when this libzmq was built with CURVE (zmq_has("curve")). */
  bool fct_curve_available (void);

  /* A fresh key pair.  FCT_EINTERNAL when libzmq has no CURVE. */
  int fct_curve_keypair_new (fct_curve_keypair_t *kp, fct_err_t *err);

  /* Writes base.key (mode 0600, created exclusively unless overwrite) and
   * base.pub.  Refuses to replace existing files unless overwrite is true.
   * Each file is written to a temporary name, fsynced and renamed. */
  int fct_curve_keypair_save (const char *base, const fct_curve_keypair_t *kp, bool overwrite,
                              fct_err_t *err);

  /* Reads a key file: a .key file gives both keys (the public key is checked
   * against the one derived from the secret), a .pub file the public key only
   * (secret_z85 = "").  A .key file readable by group or others is refused
   * with a message saying to chmod 600 it. */
  int fct_curve_keypair_load (const char *path, fct_curve_keypair_t *kp, fct_err_t *err);

  /* true when s is 40 characters of the Z85 alphabet that decode to 32 bytes. */
  bool fct_curve_key_valid (const char *s);

  /* true for endpoints that never leave this machine: inproc://, ipc://,
   * tcp://127.x.y.z:..., tcp://localhost:..., tcp://[::1]:..., tcp://lo:...
   * Everything else (a wildcard host, tcp://0.0.0.0:..., a LAN address) is not. */
  bool fct_curve_endpoint_is_local (const char *endpoint);

  /* Server side (coordinator), before zmq_bind: CURVE_SERVER=1, the secret
   * key, ZAP domain FCT_ZAP_DOMAIN and ZAP_ENFORCE_DOMAIN=1. */
  int fct_curve_setup_server (void *socket, const fct_curve_keypair_t *server, fct_err_t *err);

  /* Server side without CURVE (loopback only): NULL mechanism, but the ZAP
   * domain is still set so the handler sees (and may refuse) every peer. */
  int fct_curve_setup_null_server (void *socket, fct_err_t *err);

  /* Client side (worker, agent, CLI), before zmq_connect: our key pair and
   * the server's public key. */
  int fct_curve_setup_client (void *socket, const fct_curve_keypair_t *client,
                              const char *server_public_z85, fct_err_t *err);

  /* A DEALER connected to `endpoint` with the farm's socket options
   * (LINGER 0, IMMEDIATE 1, MAXMSGSIZE FCT_PROTO_MSG_MAX, reconnect back-off
   * up to 30 s) and, when kp is not NULL, CURVE as a client of
   * server_public.  A non-local endpoint without kp is refused: CURVE is on
   * by default off this machine.  Caller owns *sock; close with zmq_close. */
  int fct_curve_dealer (void *ctx, const char *endpoint, const fct_curve_keypair_t *kp,
                        const char *server_public_z85, void **sock, fct_err_t *err);

  /* The authenticated peer of a received message part: the ZAP user id
   * (allow-list name) and the role ("worker", "agent", "client"), copied into
   * the caller's buffers; "" when the connection carried none.  msg is a
   * zmq_msg_t * (void * so that this header does not pull in zmq.h). */
  void fct_curve_msg_peer (void *msg, char *name, size_t name_cap, char *role, size_t role_cap);

  /* --- allow-list --- */

  typedef struct
  {
    char public_z85[FCT_CURVE_Z85_LEN + 1];
    char name[FCT_CURVE_NAME_MAX + 1];
    char role[16];
  } fct_curve_peer_t;

  typedef struct
  {
    size_t count;
    fct_curve_peer_t *peers;
  } fct_curve_allow_t;

  /* Parses an allow-list file.  Errors name the file and line ("allow.txt:4:
   * role \"wrker\" is not worker, agent or client; fix the line").  Duplicate
   * keys and duplicate names are errors.  Caller owns *list; free with
   * fct_curve_allow_free. */
  int fct_curve_allow_read (const char *path, fct_curve_allow_t *list, fct_err_t *err);
  int fct_curve_allow_parse (const char *text, size_t len, const char *what,
                             fct_curve_allow_t *list, fct_err_t *err);
  /* Borrowed pointer into list, or NULL. */
  const fct_curve_peer_t *fct_curve_allow_find (const fct_curve_allow_t *list, const char *z85);
  void fct_curve_allow_free (fct_curve_allow_t *list);

  /* Appends a line for (kp public key, name, role) to an allow-list file
   * (created when absent).  For `facture keygen --allow FILE`. */
  int fct_curve_allow_append (const char *path, const char *public_z85, const char *name,
                              const char *role, fct_err_t *err);

  /* --- the ZAP handler --- */

  typedef struct fct_zap fct_zap_t;

  typedef struct
  {
    uint64_t accepted;  /* handshakes answered 200 */
    uint64_t refused;   /* answered 400: unknown key, PLAIN, NULL when not allowed */
    uint64_t malformed; /* requests that broke RFC 27 (answered 500 or dropped) */
    uint64_t reloads;   /* times the allow-list file was re-read successfully */
  } fct_zap_stats_t;

  typedef struct
  {
    char public_z85[FCT_CURVE_Z85_LEN + 1];
    char address[64]; /* the peer's IP address as libzmq gave it */
    uint64_t attempts;
  } fct_zap_refused_t;

  /* Starts the ZAP handler of zmq_ctx: binds inproc://zeromq.zap.01 in the
   * caller's thread (so it is in place before the caller binds its server
   * socket) and serves it from a thread of its own.  allow_path may be NULL
   * (refuse every CURVE client).  allow_null answers the NULL mechanism with
   * 200 (user id "local", role "local"): only for loopback binds.  log may be
   * NULL; it must outlive the handler.  Caller owns *zap; free with
   * fct_zap_destroy. */
  int fct_zap_new (void *zmq_ctx, const char *allow_path, bool allow_null, const fct_log_t *log,
                   fct_zap_t **zap, fct_err_t *err);

  void fct_zap_stats (const fct_zap_t *zap, fct_zap_stats_t *stats);

  /* Copies up to cap of the most recently refused keys (newest first) into
   * out; returns how many.  For the dashboard's "pending keys". */
  size_t fct_zap_refused (const fct_zap_t *zap, fct_zap_refused_t *out, size_t cap);

  /* Stops the thread and closes its sockets.  Accepts NULL.  Call before
   * zmq_ctx_term of its context. */
  void fct_zap_destroy (fct_zap_t **zap_p);

#ifdef __cplusplus
}
#endif
#endif
