/* client.c: the farm client of the `facture` verbs (facture/client.h).
 *
 * Everything on the wire goes through fct_farmlink (common/blobclient.c),
 * which owns the DEALER socket, reconnects and retries; this file only
 * chooses the endpoint and keys, builds targets, parses REPLY bodies with
 * facture/json.h and maps results to exit codes.
 */
#include "facture/args.h"
#include "facture/client.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <zmq.h>

#include "facture/blobclient.h"
#include "facture/coord.h"
#include "facture/curve.h"

struct fct_client
{
  void *ctx;
  fct_farmlink_t *link;
  char endpoint[256];
  uint64_t next_req;
};

int
fct_client_new (const fct_client_opts_t *opts, fct_client_t **clp, fct_err_t *err)
{
  *clp = NULL;
  fct_client_t *cl = calloc (1, sizeof *cl);
  if (!cl)
    return fct_err_set (err, FCT_ENOMEM, "no memory for the client");
  const char *ep = opts && opts->endpoint ? opts->endpoint : getenv ("FCT_COORDINATOR");
  snprintf (cl->endpoint, sizeof cl->endpoint, "%s", ep && *ep ? ep : FCT_COORD_DEFAULT_BIND);
  const char *key = opts && opts->key_path ? opts->key_path : getenv ("FCT_KEY");
  const char *srv
      = opts && opts->server_key_path ? opts->server_key_path : getenv ("FCT_SERVER_KEY");
  fct_curve_keypair_t kp, sk;
  bool curve = key && *key;
  if (!curve && !fct_curve_endpoint_is_local (cl->endpoint))
    {
      free (cl);
      return fct_err_set (
          err, FCT_EINVAL,
          "%s is not on this machine: give --key (this client's .key) and "
          "--server-key (the coordinator's .pub), or set FCT_KEY and FCT_SERVER_KEY",
          cl->endpoint);
    }
  if (curve)
    {
      if (!srv || !*srv)
        {
          free (cl);
          return fct_err_set (err, FCT_EINVAL, "--key needs --server-key (the coordinator's .pub)");
        }
      if (fct_curve_keypair_load (key, &kp, err) || fct_curve_keypair_load (srv, &sk, err))
        {
          free (cl);
          return -1;
        }
    }
  cl->ctx = zmq_ctx_new ();
  if (!cl->ctx)
    {
      free (cl);
      return fct_err_set (err, FCT_EIO, "zmq_ctx_new failed");
    }
  fct_farmlink_opts_t lo;
  memset (&lo, 0, sizeof lo);
  lo.zmq_ctx = cl->ctx;
  lo.endpoint = cl->endpoint;
  lo.keypair = curve ? &kp : NULL;
  lo.server_public = curve ? sk.public_z85 : NULL;
  lo.timeout_ms = opts && opts->timeout_ms ? opts->timeout_ms : 5000;
  lo.tries = opts && opts->tries ? opts->tries : 3;
  int rc = fct_farmlink_new (&lo, &cl->link, err);
  memset (&kp, 0, sizeof kp);
  if (rc)
    {
      zmq_ctx_term (cl->ctx);
      free (cl);
      return -1;
    }
  cl->next_req = 1;
  *clp = cl;
  return 0;
}

void
fct_client_destroy (fct_client_t **clp)
{
  if (!clp || !*clp)
    return;
  fct_client_t *cl = *clp;
  fct_farmlink_destroy (&cl->link);
  if (cl->ctx)
    zmq_ctx_term (cl->ctx);
  free (cl);
  *clp = NULL;
}

const char *
fct_client_endpoint (const fct_client_t *cl)
{
  return cl->endpoint;
}

int
fct_client_option (int argc, char **argv, int *i, fct_client_opts_t *o, fct_err_t *err)
{
  const char *a = argv[*i];
  bool known = !strcmp (a, "--coordinator") || !strcmp (a, "--key") || !strcmp (a, "--server-key")
               || !strcmp (a, "--timeout");
  if (!known)
    return 0;
  if (*i + 1 >= argc)
    return fct_err_set (err, FCT_EINVAL, "%s needs a value", a);
  const char *v = argv[++*i];
  (*i)++;
  if (!strcmp (a, "--coordinator"))
    o->endpoint = v;
  else if (!strcmp (a, "--key"))
    o->key_path = v;
  else if (!strcmp (a, "--server-key"))
    o->server_key_path = v;
  else
    {
      long t;
      if (fct_arg_long (v, 10, 600000, &t) != 0)
        return fct_err_set (err, FCT_EINVAL, "--timeout %s: expected milliseconds in 10..600000",
                            v);
      o->timeout_ms = (int)t;
    }
  return 1;
}

static int
set_id (char *dst, const char *s, const char *what, fct_err_t *err)
{
  if (!fct_proto_valid_id (s, strlen (s)))
    return fct_err_set (err, FCT_EINVAL,
                        "%s \"%s\" is not an id (letters, digits and ._:@+=- , at most 128)", what,
                        s);
  snprintf (dst, FCT_PROTO_ID_MAX + 1, "%s", s);
  return 0;
}

int
fct_client_target (int argc, char **argv, int *i, fct_msg_t *m, fct_err_t *err)
{
  m->id[0] = m->tile[0] = 0;
  if (*i >= argc || !strcmp (argv[*i], "farm"))
    {
      m->scope = FCT_SCOPE_FARM;
      if (*i < argc)
        (*i)++;
      return 0;
    }
  const char *w = argv[*i];
  int scope = !strcmp (w, "collection") ? FCT_SCOPE_COLLECTION
              : !strcmp (w, "painting") ? FCT_SCOPE_PAINTING
              : !strcmp (w, "tile")     ? FCT_SCOPE_TILE
              : !strcmp (w, "job")      ? FCT_SCOPE_JOB
                                        : -1;
  if (scope < 0)
    { /* a bare id is a job */
      (*i)++;
      m->scope = FCT_SCOPE_JOB;
      return set_id (m->id, w, "job", err);
    }
  (*i)++;
  if (*i >= argc)
    return fct_err_set (err, FCT_EINVAL, "%s needs an id", w);
  m->scope = (uint8_t)scope;
  const char *a = argv[(*i)++];
  if (scope != FCT_SCOPE_TILE)
    return set_id (m->id, a, w, err);
  const char *slash = strchr (a, '/');
  char painting[FCT_PROTO_ID_MAX + 2];
  if (slash)
    {
      size_t n = (size_t)(slash - a);
      if (n >= sizeof painting)
        return fct_err_set (err, FCT_EINVAL, "tile %s: painting id too long", a);
      memcpy (painting, a, n);
      painting[n] = 0;
      return set_id (m->id, painting, "painting", err) || set_id (m->tile, slash + 1, "tile", err)
                 ? -1
                 : 0;
    }
  if (*i >= argc)
    return fct_err_set (err, FCT_EINVAL, "tile needs PAINTING/TILE (or PAINTING TILE)");
  return set_id (m->id, a, "painting", err) || set_id (m->tile, argv[(*i)++], "tile", err) ? -1 : 0;
}

int
fct_client_call (fct_client_t *cl, fct_msg_t *request, int *status, fct_json_t **body, char **raw,
                 char *msg, size_t msg_cap, fct_err_t *err)
{
  if (body)
    *body = NULL;
  if (raw)
    *raw = NULL;
  if (msg && msg_cap)
    msg[0] = 0;
  request->req = cl->next_req++;
  fct_msg_t rep;
  fct_msg_init (&rep, FCT_CMD_NONE);
  if (fct_farmlink_request (cl->link, request, &rep, err))
    {
      fct_err_prefix (err, "%s", cl->endpoint);
      fct_msg_clear (&rep);
      return -1;
    }
  *status = rep.status;
  if (msg && msg_cap)
    snprintf (msg, msg_cap, "%s", rep.text);
  int rc = 0;
  if (body && rep.json_len)
    rc = fct_json_parse (rep.json, rep.json_len, NULL, "reply", body, err);
  if (!rc && raw)
    {
      *raw = malloc (rep.json_len + 1);
      if (!*raw)
        rc = fct_err_set (err, FCT_ENOMEM, "no memory for a %zu-byte reply", rep.json_len);
      else
        {
          memcpy (*raw, rep.json ? rep.json : "", rep.json_len);
          (*raw)[rep.json_len] = 0;
        }
    }
  fct_msg_clear (&rep);
  return rc;
}

int
fct_client_get_file (fct_client_t *cl, const uint8_t sha[FCT_SHA_LEN], uint64_t size,
                     const char *path, fct_err_t *err)
{
  return fct_farmlink_get_file (cl->link, sha, size, path, err);
}

int
fct_client_exit_for_status (int status)
{
  if (status >= 200 && status < 300)
    return FCT_EXIT_OK;
  if (status == 404)
    return FCT_EXIT_NOT_FOUND;
  if (status == 409)
    return FCT_EXIT_CONFLICT;
  if (status == 400)
    return FCT_EXIT_REFUSED;
  if (status == 503)
    return FCT_EXIT_UNREACHABLE;
  return FCT_EXIT_INTERNAL;
}

int
fct_client_exit_for_error (const fct_err_t *err)
{
  switch (err->code)
    {
    case FCT_ECONN: return FCT_EXIT_UNREACHABLE;
    case FCT_EIO: return FCT_EXIT_IO;
    case FCT_EBUSY: return FCT_EXIT_REFUSED;
    case FCT_EPROTO: return FCT_EXIT_PROTO;
    case FCT_EINVAL: return FCT_EXIT_USAGE;
    case FCT_ENOENT: return FCT_EXIT_NOT_FOUND;
    case FCT_EFORMAT: return FCT_EXIT_REFUSED;
    default: return FCT_EXIT_INTERNAL;
    }
}
