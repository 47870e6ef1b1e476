/* client.h: the farm client used by the `facture` verbs submit, status,
 * watch, cancel, retry and fetch (docs/coordinator.md "Client verbs").
 *
 * A thin layer over the reconnecting link of facture/blobclient.h
 * (fct_farmlink_t: Lazy Pirate retries, blob transfer): it finds the
 * coordinator (option, then $FCT_COORDINATOR, then the default endpoint),
 * sets up CURVE from key files when given, turns a target such as
 * "painting P1" into a scope, sends a request and parses the REPLY body.
 * It also maps outcomes to the documented exit codes, so every verb exits
 * the same way for the same situation.
 *
 * Threads: a client belongs to one thread.
 */
#ifndef FACTURE_CLIENT_H
#define FACTURE_CLIENT_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/json.h"
#include "facture/proto.h"

#ifdef __cplusplus
extern "C"
{
#endif

  /* Exit codes of the client verbs (docs/coordinator.md). */
  enum
  {
    FCT_EXIT_OK = 0,
    FCT_EXIT_INCOMPLETE = 1, /* ran fine, but some jobs are held or canceled (watch, fetch) */
    FCT_EXIT_USAGE = 2,
    FCT_EXIT_REFUSED = 3, /* the coordinator refused the request (400) or bad local input */
    FCT_EXIT_IO = 4,      /* local file system */
    FCT_EXIT_PROTO = 6,
    FCT_EXIT_UNREACHABLE = 7, /* no answer from the coordinator */
    FCT_EXIT_NOT_FOUND = 8,   /* 404 */
    FCT_EXIT_CONFLICT = 9,    /* 409 */
    FCT_EXIT_INTERNAL = 70,
  };

  typedef struct
  {
    const char *endpoint;        /* NULL: $FCT_COORDINATOR, then tcp://127.0.0.1:5570 */
    const char *key_path;        /* CURVE .key of this client, or NULL ($FCT_KEY) */
    const char *server_key_path; /* the coordinator's .pub ($FCT_SERVER_KEY) */
    int timeout_ms;              /* per try; 0: 5000 */
    int tries;                   /* 0: 3 */
  } fct_client_opts_t;

  typedef struct fct_client fct_client_t;

  /* If argv[*i] is a connection option (--coordinator EP, --key FILE,
   * --server-key FILE, --timeout MS), applies it, advances *i past its value
   * and returns 1; 0 when it is not one; -1 (with *err) on a missing or bad
   * value.  FCT_CLIENT_OPTIONS_HELP describes them. */
  int fct_client_option (int argc, char **argv, int *i, fct_client_opts_t *o, fct_err_t *err);
#define FCT_CLIENT_OPTIONS_HELP                                                                    \
  "  --coordinator EP   the coordinator (default $FCT_COORDINATOR, else tcp://127.0.0.1:5570)\n"   \
  "  --key FILE         this client's CURVE .key (needed off loopback; $FCT_KEY)\n"                \
  "  --server-key FILE  the coordinator's .pub ($FCT_SERVER_KEY)\n"                                \
  "  --timeout MS       wait per try before retrying (default 5000; 3 tries)\n"

  /* Caller owns the result; free with fct_client_destroy. */
  int fct_client_new (const fct_client_opts_t *opts, fct_client_t **cl, fct_err_t *err);
  void fct_client_destroy (fct_client_t **cl_p);
  /* The endpoint in use (borrowed). */
  const char *fct_client_endpoint (const fct_client_t *cl);

  /* Parses a target from argv: "farm" | "collection ID" | "painting ID" |
   * "tile PAINTING/TILE" (or "tile PAINTING TILE") | "job ID"; a bare ID is
   * taken as a job.  Advances *i past what it used.  Fills m->scope, m->id,
   * m->tile. */
  int fct_client_target (int argc, char **argv, int *i, fct_msg_t *m, fct_err_t *err);

  /* Sends a request (SUBMIT, DECLARE, STATUS, CANCEL, RETRY, PRIORITY) and
   * waits for the REPLY.  *status is REPLY.status; *body (may be NULL) the
   * parsed JSON body (caller frees with fct_json_free; NULL when empty);
   * *raw (may be NULL) a NUL-terminated copy of the body text (caller frees
   * with free()); msg (may be NULL, cap FCT_PROTO_TEXT_MAX + 1) the text. */
  int fct_client_call (fct_client_t *cl, fct_msg_t *request, int *status, fct_json_t **body,
                       char **raw, char *msg, size_t msg_cap, fct_err_t *err);

  /* Downloads a blob to path, checking size and SHA-256. */
  int fct_client_get_file (fct_client_t *cl, const uint8_t sha[FCT_SHA_LEN], uint64_t size,
                           const char *path, fct_err_t *err);

  /* Exit code for a REPLY status (200..299 -> 0). */
  int fct_client_exit_for_status (int status);
  /* Exit code for a failed call (*err): unreachable, I/O, protocol... */
  int fct_client_exit_for_error (const fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
