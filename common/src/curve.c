/* curve.c: CURVE key files, the allow-list and the ZAP handler of
 * facture/curve.h.
 *
 * The ZAP handler follows RFC 27 as libzmq 4.3.4 speaks it: a REP socket
 * bound to inproc://zeromq.zap.01 receives
 *   "1.0", request id, domain, address, routing id, mechanism, credentials...
 * and answers
 *   "1.0", request id, status ("200"/"400"/"500"), status text, user id,
 *   metadata (ZMTP property list: 1-byte name length, name, 4-byte
 *   big-endian value length, value).
 * Every request gets an answer — REP's state machine needs one, and a
 * request left unanswered would stall that peer's handshake until the
 * handshake timer fires.  Requests that break RFC 27 get "500" and are
 * counted as malformed.  The allow-list is checked afresh (stat of the
 * file) at each handshake; handshakes are rare (one per connection), so
 * the cost is a stat() per connection.
 *
 * Thread rules: the handler thread alone touches its sockets and its copy
 * of the allow-list; counters are atomics and the refused-key ring is under
 * a mutex, so fct_zap_stats / fct_zap_refused may be called from anywhere.
 */
#include "facture/curve.h"

#include <errno.h>
#include <fcntl.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zmq.h>

#ifndef ZMQ_ZAP_ENFORCE_DOMAIN
/* Stable in libzmq >= 4.3 but declared in the draft section of 4.3.4's
 * zmq.h; the option itself is always accepted (checked at start-up of the
 * unit test by setting it). */
#define ZMQ_ZAP_ENFORCE_DOMAIN 93
#endif

#define ZAP_ENDPOINT "inproc://zeromq.zap.01"
#define ZAP_MAX_PARTS 16       /* RFC 27 requests have 7 parts for CURVE */
#define ZAP_MAX_PART_BYTES 512 /* no legitimate part is longer */

bool
fct_curve_available (void)
{
  return zmq_has ("curve") != 0;
}

bool
fct_curve_key_valid (const char *s)
{
  if (!s || strlen (s) != FCT_CURVE_Z85_LEN)
    return false;
  uint8_t raw[32];
  return zmq_z85_decode (raw, s) != NULL;
}

int
fct_curve_keypair_new (fct_curve_keypair_t *kp, fct_err_t *err)
{
  memset (kp, 0, sizeof *kp);
  if (!fct_curve_available ())
    return fct_err_set (err, FCT_EINTERNAL,
                        "this libzmq was built without CURVE (zmq_has(\"curve\") is false); "
                        "install Debian's libzmq5, which links libsodium");
  if (zmq_curve_keypair (kp->public_z85, kp->secret_z85) != 0)
    return fct_err_set (err, FCT_EINTERNAL, "zmq_curve_keypair failed: %s",
                        zmq_strerror (zmq_errno ()));
  return 0;
}

/* Writes text to path through path.tmp (mode), fsync, rename. */
static int
write_private (const char *path, const char *text, mode_t mode, bool overwrite, fct_err_t *err)
{
  if (!overwrite && access (path, F_OK) == 0)
    return fct_err_set (err, FCT_EINVAL, "%s: already exists; pass --force to replace it", path);
  char tmp[4200];
  if (snprintf (tmp, sizeof tmp, "%s.tmp", path) >= (int)sizeof tmp)
    return fct_err_set (err, FCT_ERANGE, "%s: path too long", path);
  unlink (tmp);
  int fd = open (tmp, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, mode);
  if (fd < 0)
    return fct_err_errno (err, errno, "%s: cannot create", tmp);
  /* The umask may have widened nothing but may have narrowed; set exactly. */
  if (fchmod (fd, mode) != 0)
    {
      int e = errno;
      close (fd);
      unlink (tmp);
      return fct_err_errno (err, e, "%s: chmod", tmp);
    }
  size_t len = strlen (text), off = 0;
  while (off < len)
    {
      ssize_t n = write (fd, text + off, len - off);
      if (n < 0 && errno == EINTR)
        continue;
      if (n <= 0)
        {
          int e = errno;
          close (fd);
          unlink (tmp);
          return fct_err_errno (err, e, "%s: write", tmp);
        }
      off += (size_t)n;
    }
  if (fsync (fd) != 0 || close (fd) != 0)
    {
      int e = errno;
      unlink (tmp);
      return fct_err_errno (err, e, "%s: fsync/close", tmp);
    }
  if (rename (tmp, path) != 0)
    {
      int e = errno;
      unlink (tmp);
      return fct_err_errno (err, e, "%s: rename into place", path);
    }
  return 0;
}

int
fct_curve_keypair_save (const char *base, const fct_curve_keypair_t *kp, bool overwrite,
                        fct_err_t *err)
{
  if (!fct_curve_key_valid (kp->public_z85) || !fct_curve_key_valid (kp->secret_z85))
    return fct_err_set (err, FCT_EINVAL, "%s: key pair is not valid Z85", base);
  char keypath[4200], pubpath[4200];
  if (snprintf (keypath, sizeof keypath, "%s.key", base) >= (int)sizeof keypath
      || snprintf (pubpath, sizeof pubpath, "%s.pub", base) >= (int)sizeof pubpath)
    return fct_err_set (err, FCT_ERANGE, "%s: path too long", base);
  if (!overwrite && (access (keypath, F_OK) == 0 || access (pubpath, F_OK) == 0))
    return fct_err_set (err, FCT_EINVAL,
                        "%s.key or %s.pub already exists; pass --force to "
                        "replace them (peers that know the old key will be refused)",
                        base, base);
  char text[512];
  snprintf (text, sizeof text,
            "# Facture CURVE secret key: keep private (mode 0600); never copy it to another host\n"
            "public-key %s\nsecret-key %s\n",
            kp->public_z85, kp->secret_z85);
  if (write_private (keypath, text, 0600, true, err) != 0)
    return -1;
  snprintf (text, sizeof text,
            "# Facture CURVE public key: add it to the coordinator's allow-list\n"
            "public-key %s\n",
            kp->public_z85);
  return write_private (pubpath, text, 0644, true, err);
}

/* Reads at most max bytes of path into a NUL-terminated heap buffer. */
static int
slurp (const char *path, size_t max, char **out, size_t *len, struct stat *st, fct_err_t *err)
{
  *out = NULL;
  int fd = open (path, O_RDONLY | O_CLOEXEC);
  if (fd < 0)
    return fct_err_errno (err, errno, "%s: cannot open", path);
  if (fstat (fd, st) != 0)
    {
      int e = errno;
      close (fd);
      return fct_err_errno (err, e, "%s: stat", path);
    }
  if (!S_ISREG (st->st_mode))
    {
      close (fd);
      return fct_err_set (err, FCT_EINVAL, "%s: not a regular file", path);
    }
  if ((uint64_t)st->st_size > max)
    {
      close (fd);
      return fct_err_set (err, FCT_ERANGE, "%s: %lld bytes, more than the %zu accepted", path,
                          (long long)st->st_size, max);
    }
  char *buf = malloc ((size_t)st->st_size + 1);
  if (!buf)
    {
      close (fd);
      return fct_err_set (err, FCT_ENOMEM, "%s: no memory for %lld bytes", path,
                          (long long)st->st_size);
    }
  size_t off = 0;
  for (;;)
    {
      ssize_t n = read (fd, buf + off, (size_t)st->st_size - off);
      if (n < 0 && errno == EINTR)
        continue;
      if (n < 0)
        {
          int e = errno;
          free (buf);
          close (fd);
          return fct_err_errno (err, e, "%s: read", path);
        }
      if (n == 0 || off + (size_t)n == (size_t)st->st_size)
        {
          off += (size_t)n;
          break;
        }
      off += (size_t)n;
    }
  close (fd);
  buf[off] = '\0';
  *out = buf;
  *len = off;
  return 0;
}

/* Splits the next line of [*p, end) into at most max blank-separated
 * tokens (NUL-terminating them in place); comment and blank lines give 0
 * tokens.  Returns the token count, or max + 1 when there are more. */
static int
next_line (char **p, char *end, char **tok, int max)
{
  char *s = *p;
  char *nl = memchr (s, '\n', (size_t)(end - s));
  char *e = nl ? nl : end;
  *p = nl ? nl + 1 : end;
  *e = '\0';
  /* Z85 keys may hold '#', so only a line whose first non-blank character
   * is '#' is a comment. */
  const char *first = s + strspn (s, " \t\r");
  if (*first == '#')
    return 0;
  int n = 0;
  char *save = NULL;
  for (char *t = strtok_r (s, " \t\r", &save); t; t = strtok_r (NULL, " \t\r", &save))
    {
      if (n == max)
        return max + 1;
      tok[n++] = t;
    }
  return n;
}

int
fct_curve_keypair_load (const char *path, fct_curve_keypair_t *kp, fct_err_t *err)
{
  memset (kp, 0, sizeof *kp);
  char *text;
  size_t len;
  struct stat st;
  if (slurp (path, FCT_CURVE_KEYFILE_MAX, &text, &len, &st, err) != 0)
    return -1;
  char *p = text, *end = text + len;
  int line = 0;
  bool have_secret = false;
  while (p < end)
    {
      char *tok[3];
      line++;
      int n = next_line (&p, end, tok, 2);
      if (n == 0)
        continue;
      if (n != 2 || (strcmp (tok[0], "public-key") != 0 && strcmp (tok[0], "secret-key") != 0))
        {
          free (text);
          return fct_err_set (err, FCT_EFORMAT,
                              "%s:%d: expected 'public-key <z85>' or "
                              "'secret-key <z85>'; regenerate with facture keygen",
                              path, line);
        }
      if (!fct_curve_key_valid (tok[1]))
        {
          free (text);
          return fct_err_set (err, FCT_EFORMAT,
                              "%s:%d: not a 40-character Z85 key; "
                              "regenerate with facture keygen",
                              path, line);
        }
      if (tok[0][0] == 'p')
        memcpy (kp->public_z85, tok[1], FCT_CURVE_Z85_LEN + 1);
      else
        {
          memcpy (kp->secret_z85, tok[1], FCT_CURVE_Z85_LEN + 1);
          have_secret = true;
        }
    }
  free (text);
  if (have_secret)
    {
      if (st.st_mode & (S_IRWXG | S_IRWXO))
        {
          memset (kp, 0, sizeof *kp);
          return fct_err_set (err, FCT_EINVAL,
                              "%s: secret key readable by group or others "
                              "(mode %03o); run chmod 600 %s",
                              path, (unsigned)(st.st_mode & 0777), path);
        }
      char derived[FCT_CURVE_Z85_LEN + 1];
      if (zmq_curve_public (derived, kp->secret_z85) != 0)
        {
          memset (kp, 0, sizeof *kp);
          return fct_err_set (err, FCT_EINTERNAL, "%s: cannot derive the public key: %s", path,
                              zmq_strerror (zmq_errno ()));
        }
      if (kp->public_z85[0] && strcmp (derived, kp->public_z85) != 0)
        {
          memset (kp, 0, sizeof *kp);
          return fct_err_set (err, FCT_EFORMAT,
                              "%s: public-key does not belong to secret-key; "
                              "the file was edited: regenerate it",
                              path);
        }
      memcpy (kp->public_z85, derived, sizeof derived);
    }
  if (!kp->public_z85[0])
    return fct_err_set (err, FCT_EFORMAT, "%s: no public-key line", path);
  return 0;
}

bool
fct_curve_endpoint_is_local (const char *ep)
{
  if (!ep)
    return false;
  if (strncmp (ep, "inproc://", 9) == 0 || strncmp (ep, "ipc://", 6) == 0)
    return true;
  if (strncmp (ep, "tcp://", 6) != 0)
    return false;
  const char *h = ep + 6;
  /* tcp://source;host:port names a source address first: judge the host. */
  const char *semi = strchr (h, ';');
  if (semi)
    h = semi + 1;
  if (strncmp (h, "127.", 4) == 0)
    return true;
  if (strncmp (h, "localhost:", 10) == 0 || strncmp (h, "[::1]:", 6) == 0
      || strncmp (h, "lo:", 3) == 0)
    return true;
  return false;
}

static int
sockopt (void *s, int opt, const void *v, size_t n, const char *what, fct_err_t *err)
{
  if (zmq_setsockopt (s, opt, v, n) != 0)
    return fct_err_set (err, FCT_EINTERNAL, "zmq_setsockopt(%s): %s", what,
                        zmq_strerror (zmq_errno ()));
  return 0;
}

int
fct_curve_setup_server (void *s, const fct_curve_keypair_t *server, fct_err_t *err)
{
  if (!fct_curve_available ())
    return fct_err_set (err, FCT_EINTERNAL, "libzmq has no CURVE; cannot secure the bind");
  if (!fct_curve_key_valid (server->secret_z85))
    return fct_err_set (err, FCT_EINVAL,
                        "server secret key missing or invalid; load a .key "
                        "file made by facture keygen");
  int one = 1;
  if (sockopt (s, ZMQ_CURVE_SERVER, &one, sizeof one, "CURVE_SERVER", err)
      || sockopt (s, ZMQ_CURVE_SECRETKEY, server->secret_z85, FCT_CURVE_Z85_LEN, "CURVE_SECRETKEY",
                  err)
      || sockopt (s, ZMQ_ZAP_DOMAIN, FCT_ZAP_DOMAIN, strlen (FCT_ZAP_DOMAIN), "ZAP_DOMAIN", err)
      || sockopt (s, ZMQ_ZAP_ENFORCE_DOMAIN, &one, sizeof one, "ZAP_ENFORCE_DOMAIN", err))
    return -1;
  return 0;
}

int
fct_curve_setup_null_server (void *s, fct_err_t *err)
{
  int one = 1;
  if (sockopt (s, ZMQ_ZAP_DOMAIN, FCT_ZAP_DOMAIN, strlen (FCT_ZAP_DOMAIN), "ZAP_DOMAIN", err)
      || sockopt (s, ZMQ_ZAP_ENFORCE_DOMAIN, &one, sizeof one, "ZAP_ENFORCE_DOMAIN", err))
    return -1;
  return 0;
}

int
fct_curve_setup_client (void *s, const fct_curve_keypair_t *client, const char *server_public,
                        fct_err_t *err)
{
  if (!fct_curve_available ())
    return fct_err_set (err, FCT_EINTERNAL, "libzmq has no CURVE; cannot connect securely");
  if (!fct_curve_key_valid (client->public_z85) || !fct_curve_key_valid (client->secret_z85))
    return fct_err_set (err, FCT_EINVAL,
                        "our key pair is missing or invalid; pass --key "
                        "FILE.key made by facture keygen");
  if (!fct_curve_key_valid (server_public))
    return fct_err_set (err, FCT_EINVAL,
                        "the coordinator's public key is missing or invalid; "
                        "pass --server-key coordinator.pub");
  return sockopt (s, ZMQ_CURVE_SERVERKEY, server_public, FCT_CURVE_Z85_LEN, "CURVE_SERVERKEY", err)
                 || sockopt (s, ZMQ_CURVE_PUBLICKEY, client->public_z85, FCT_CURVE_Z85_LEN,
                             "CURVE_PUBLICKEY", err)
                 || sockopt (s, ZMQ_CURVE_SECRETKEY, client->secret_z85, FCT_CURVE_Z85_LEN,
                             "CURVE_SECRETKEY", err)
             ? -1
             : 0;
}

int
fct_curve_dealer (void *ctx, const char *endpoint, const fct_curve_keypair_t *kp,
                  const char *server_public, void **out, fct_err_t *err)
{
  *out = NULL;
  if (!kp && !fct_curve_endpoint_is_local (endpoint))
    return fct_err_set (err, FCT_EINVAL,
                        "%s is not on this machine: CURVE is required; pass "
                        "--key FILE.key and --server-key coordinator.pub",
                        endpoint);
  void *s = zmq_socket (ctx, ZMQ_DEALER);
  if (!s)
    return fct_err_set (err, FCT_EINTERNAL, "zmq_socket: %s", zmq_strerror (zmq_errno ()));
  int zero = 0, one = 1, ivl_max = 30000;
  int64_t maxmsg = 16 << 20; /* FCT_PROTO_MSG_MAX; curve.h does not pull in proto.h */
  if (sockopt (s, ZMQ_LINGER, &zero, sizeof zero, "LINGER", err)
      || sockopt (s, ZMQ_IMMEDIATE, &one, sizeof one, "IMMEDIATE", err)
      || sockopt (s, ZMQ_MAXMSGSIZE, &maxmsg, sizeof maxmsg, "MAXMSGSIZE", err)
      || sockopt (s, ZMQ_RECONNECT_IVL_MAX, &ivl_max, sizeof ivl_max, "RECONNECT_IVL_MAX", err)
      || (kp && fct_curve_setup_client (s, kp, server_public, err) != 0))
    {
      zmq_close (s);
      return -1;
    }
  if (zmq_connect (s, endpoint) != 0)
    {
      fct_err_set (err, FCT_EINVAL, "%s: cannot connect: %s", endpoint,
                   zmq_strerror (zmq_errno ()));
      zmq_close (s);
      return -1;
    }
  *out = s;
  return 0;
}

void
fct_curve_msg_peer (void *msg, char *name, size_t name_cap, char *role, size_t role_cap)
{
  const char *u = msg ? zmq_msg_gets ((zmq_msg_t *)msg, "User-Id") : NULL;
  const char *r = msg ? zmq_msg_gets ((zmq_msg_t *)msg, "X-Role") : NULL;
  if (name_cap)
    snprintf (name, name_cap, "%s", u ? u : "");
  if (role_cap)
    snprintf (role, role_cap, "%s", r ? r : "");
}

/* --- allow-list --- */

static bool
name_ok (const char *s)
{
  size_t n = strlen (s);
  if (n == 0 || n > FCT_CURVE_NAME_MAX)
    return false;
  for (size_t i = 0; i < n; i++)
    {
      char c = s[i];
      if (!((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '-'
            || c == '_' || c == '.'))
        return false;
    }
  return true;
}

static bool
role_ok (const char *s)
{
  return strcmp (s, "worker") == 0 || strcmp (s, "agent") == 0 || strcmp (s, "client") == 0;
}

void
fct_curve_allow_free (fct_curve_allow_t *list)
{
  if (!list)
    return;
  free (list->peers);
  list->peers = NULL;
  list->count = 0;
}

const fct_curve_peer_t *
fct_curve_allow_find (const fct_curve_allow_t *list, const char *z85)
{
  if (!list || !z85)
    return NULL;
  for (size_t i = 0; i < list->count; i++)
    if (strcmp (list->peers[i].public_z85, z85) == 0)
      return &list->peers[i];
  return NULL;
}

int
fct_curve_allow_parse (const char *text, size_t len, const char *what, fct_curve_allow_t *list,
                       fct_err_t *err)
{
  list->count = 0;
  list->peers = NULL;
  char *copy = malloc (len + 1);
  if (!copy)
    return fct_err_set (err, FCT_ENOMEM, "%s: no memory for %zu bytes", what, len);
  memcpy (copy, text, len);
  copy[len] = '\0';
  size_t cap = 0;
  char *p = copy, *end = copy + len;
  int line = 0;
  while (p < end)
    {
      char *tok[4];
      line++;
      int n = next_line (&p, end, tok, 3);
      if (n == 0)
        continue;
      const char *why = NULL;
      if (n != 3)
        why = "expected '<public key> <name> <role>'";
      else if (!fct_curve_key_valid (tok[0]))
        why = "the key is not 40 characters of Z85 (copy it from the peer's .pub file)";
      else if (!name_ok (tok[1]))
        why = "the name must be 1-64 characters of letters, digits, '-', '_', '.'";
      else if (!role_ok (tok[2]))
        why = "the role must be worker, agent or client";
      else if (fct_curve_allow_find (list, tok[0]))
        why = "this key is listed twice";
      else
        for (size_t i = 0; i < list->count && !why; i++)
          if (strcmp (list->peers[i].name, tok[1]) == 0)
            why = "this name is listed twice";
      if (!why && list->count == FCT_CURVE_ALLOW_MAX)
        why = "more peers than the 100000 accepted";
      if (why)
        {
          fct_curve_allow_free (list);
          free (copy);
          return fct_err_set (err, FCT_EFORMAT, "%s:%d: %s; fix the line", what, line, why);
        }
      if (list->count == cap)
        {
          size_t ncap = cap ? cap * 2 : 16;
          fct_curve_peer_t *np = realloc (list->peers, ncap * sizeof *np);
          if (!np)
            {
              fct_curve_allow_free (list);
              free (copy);
              return fct_err_set (err, FCT_ENOMEM, "%s: no memory for the allow-list", what);
            }
          list->peers = np;
          cap = ncap;
        }
      fct_curve_peer_t *peer = &list->peers[list->count++];
      memset (peer, 0, sizeof *peer);
      memcpy (peer->public_z85, tok[0], FCT_CURVE_Z85_LEN + 1);
      snprintf (peer->name, sizeof peer->name, "%s", tok[1]);
      snprintf (peer->role, sizeof peer->role, "%s", tok[2]);
    }
  free (copy);
  return 0;
}

int
fct_curve_allow_read (const char *path, fct_curve_allow_t *list, fct_err_t *err)
{
  char *text;
  size_t len;
  struct stat st;
  list->count = 0;
  list->peers = NULL;
  if (slurp (path, FCT_CURVE_ALLOWFILE_MAX, &text, &len, &st, err) != 0)
    return -1;
  int rc = fct_curve_allow_parse (text, len, path, list, err);
  free (text);
  return rc;
}

int
fct_curve_allow_append (const char *path, const char *public_z85, const char *name,
                        const char *role, fct_err_t *err)
{
  if (!fct_curve_key_valid (public_z85))
    return fct_err_set (err, FCT_EINVAL, "not a valid Z85 public key");
  if (!name_ok (name))
    return fct_err_set (err, FCT_EINVAL, "name \"%s\": use 1-64 letters, digits, '-', '_', '.'",
                        name);
  if (!role_ok (role))
    return fct_err_set (err, FCT_EINVAL, "role \"%s\": use worker, agent or client", role);
  fct_curve_allow_t list = { 0 };
  if (access (path, F_OK) == 0)
    {
      if (fct_curve_allow_read (path, &list, err) != 0)
        return -1;
      const fct_curve_peer_t *k = fct_curve_allow_find (&list, public_z85);
      bool dup_name = false;
      for (size_t i = 0; i < list.count; i++)
        dup_name |= strcmp (list.peers[i].name, name) == 0;
      fct_curve_allow_free (&list);
      if (k || dup_name)
        return fct_err_set (err, FCT_EINVAL, "%s: already lists %s; edit the file to change it",
                            path, k ? "this key" : "this name");
    }
  int fd = open (path, O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0)
    return fct_err_errno (err, errno, "%s: cannot open for append", path);
  char line[256];
  int n = snprintf (line, sizeof line, "%s %s %s\n", public_z85, name, role);
  ssize_t w = write (fd, line, (size_t)n);
  int e = errno;
  if (w != n || fsync (fd) != 0)
    {
      close (fd);
      return fct_err_errno (err, w != n ? e : errno, "%s: append", path);
    }
  close (fd);
  return 0;
}

/* --- the ZAP handler --- */

struct fct_zap
{
  void *ctx;
  void *rep;      /* inproc://zeromq.zap.01 */
  void *ctl_main; /* PAIR, the owner's end */
  void *ctl_thr;  /* PAIR, the thread's end */
  pthread_t thread;
  bool started;
  const fct_log_t *log;
  char *allow_path;
  bool allow_null;
  fct_curve_allow_t allow; /* thread-owned after start */
  struct stat allow_st;    /* what the list was read from */
  bool allow_loaded;
  _Atomic uint64_t accepted, refused, malformed, reloads;
  pthread_mutex_t lock; /* guards the refused ring */
  fct_zap_refused_t ring[FCT_ZAP_REFUSED_MAX];
  size_t ring_len, ring_head; /* head = next slot to write */
};

static void
note_refused (fct_zap_t *z, const char *key, const char *addr)
{
  pthread_mutex_lock (&z->lock);
  for (size_t i = 0; i < z->ring_len; i++)
    if (strcmp (z->ring[i].public_z85, key) == 0)
      {
        z->ring[i].attempts++;
        snprintf (z->ring[i].address, sizeof z->ring[i].address, "%.63s", addr);
        pthread_mutex_unlock (&z->lock);
        return;
      }
  fct_zap_refused_t *r = &z->ring[z->ring_head];
  snprintf (r->public_z85, sizeof r->public_z85, "%.40s", key);
  snprintf (r->address, sizeof r->address, "%.63s", addr);
  r->attempts = 1;
  z->ring_head = (z->ring_head + 1) % FCT_ZAP_REFUSED_MAX;
  if (z->ring_len < FCT_ZAP_REFUSED_MAX)
    z->ring_len++;
  pthread_mutex_unlock (&z->lock);
}

/* Re-reads the allow-list when the file changed; keeps the last good one. */
static void
refresh_allow (fct_zap_t *z)
{
  if (!z->allow_path)
    return;
  struct stat st;
  if (stat (z->allow_path, &st) != 0)
    {
      if (z->allow_loaded)
        fct_log (z->log, FCT_LOG_WARN, "%s: cannot stat (%s); keeping the last allow-list",
                 z->allow_path, strerror (errno));
      return;
    }
  if (z->allow_loaded && st.st_size == z->allow_st.st_size && st.st_ino == z->allow_st.st_ino
      && st.st_mtim.tv_sec == z->allow_st.st_mtim.tv_sec
      && st.st_mtim.tv_nsec == z->allow_st.st_mtim.tv_nsec)
    return;
  fct_curve_allow_t fresh;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_curve_allow_read (z->allow_path, &fresh, &err) != 0)
    {
      fct_log (z->log, FCT_LOG_WARN, "%s; keeping the last good allow-list", err.msg);
      z->allow_st = st; /* do not re-parse the same bad file at every handshake */
      return;
    }
  fct_curve_allow_free (&z->allow);
  z->allow = fresh;
  z->allow_st = st;
  if (z->allow_loaded)
    atomic_fetch_add (&z->reloads, 1);
  z->allow_loaded = true;
  fct_log (z->log, FCT_LOG_INFO, "%s: allow-list has %zu peers", z->allow_path, fresh.count);
}

static int
send_part (void *s, const void *data, size_t n, bool more)
{
  return zmq_send (s, data, n, more ? ZMQ_SNDMORE : 0) == (int)n ? 0 : -1;
}

static void
reply (fct_zap_t *z, const char *reqid, size_t reqid_len, const char *status, const char *text,
       const char *user, const char *role)
{
  uint8_t meta[128];
  size_t mlen = 0;
  if (role && role[0])
    {
      size_t rl = strlen (role);
      meta[mlen++] = 6;
      memcpy (meta + mlen, "X-Role", 6);
      mlen += 6;
      meta[mlen++] = 0;
      meta[mlen++] = 0;
      meta[mlen++] = (uint8_t)(rl >> 8);
      meta[mlen++] = (uint8_t)rl;
      memcpy (meta + mlen, role, rl);
      mlen += rl;
    }
  if (send_part (z->rep, "1.0", 3, true) || send_part (z->rep, reqid, reqid_len, true)
      || send_part (z->rep, status, 3, true) || send_part (z->rep, text, strlen (text), true)
      || send_part (z->rep, user, strlen (user), true) || send_part (z->rep, meta, mlen, false))
    fct_log (z->log, FCT_LOG_WARN, "ZAP: reply failed: %s", zmq_strerror (zmq_errno ()));
}

static void
serve_one (fct_zap_t *z)
{
  char part[ZAP_MAX_PARTS][ZAP_MAX_PART_BYTES + 1];
  size_t plen[ZAP_MAX_PARTS];
  int nparts = 0;
  bool oversized = false, more = true;
  while (more)
    {
      zmq_msg_t m;
      zmq_msg_init (&m);
      if (zmq_msg_recv (&m, z->rep, 0) < 0)
        {
          zmq_msg_close (&m);
          return; /* context terminating */
        }
      more = zmq_msg_more (&m);
      size_t n = zmq_msg_size (&m);
      if (nparts < ZAP_MAX_PARTS)
        {
          if (n > ZAP_MAX_PART_BYTES)
            oversized = true;
          size_t c = n > ZAP_MAX_PART_BYTES ? ZAP_MAX_PART_BYTES : n;
          memcpy (part[nparts], zmq_msg_data (&m), c);
          part[nparts][c] = '\0';
          plen[nparts] = c;
        }
      nparts++;
      zmq_msg_close (&m);
    }
  const char *reqid = nparts > 1 ? part[1] : "";
  size_t reqid_len = nparts > 1 ? plen[1] : 0;
  if (nparts < 6 || nparts > ZAP_MAX_PARTS || oversized || plen[0] != 3
      || memcmp (part[0], "1.0", 3) != 0)
    {
      atomic_fetch_add (&z->malformed, 1);
      fct_log (z->log, FCT_LOG_WARN, "ZAP: malformed request (%d parts); answered 500", nparts);
      reply (z, reqid, reqid_len, "500", "malformed ZAP request", "", NULL);
      return;
    }
  const char *address = part[3];
  const char *mech = part[5];
  refresh_allow (z);
  if (strcmp (mech, "CURVE") == 0)
    {
      if (nparts != 7 || plen[6] != 32)
        {
          atomic_fetch_add (&z->malformed, 1);
          reply (z, reqid, reqid_len, "500", "CURVE credentials must be one 32-byte key", "", NULL);
          return;
        }
      char z85[FCT_CURVE_Z85_LEN + 1];
      zmq_z85_encode (z85, (const uint8_t *)part[6], 32);
      const fct_curve_peer_t *peer = fct_curve_allow_find (&z->allow, z85);
      if (peer)
        {
          atomic_fetch_add (&z->accepted, 1);
          fct_log (z->log, FCT_LOG_DEBUG, "ZAP: %s (%s) from %s accepted", peer->name, peer->role,
                   address);
          reply (z, reqid, reqid_len, "200", "OK", peer->name, peer->role);
        }
      else
        {
          atomic_fetch_add (&z->refused, 1);
          note_refused (z, z85, address);
          fct_log (z->log, FCT_LOG_WARN,
                   "ZAP: refused unknown key %s from %s; add it to %s to "
                   "admit it",
                   z85, address, z->allow_path ? z->allow_path : "an allow-list");
          reply (z, reqid, reqid_len, "400", "key not in the allow-list", "", NULL);
        }
      return;
    }
  if (strcmp (mech, "NULL") == 0 && z->allow_null)
    {
      atomic_fetch_add (&z->accepted, 1);
      reply (z, reqid, reqid_len, "200", "OK", "local", "local");
      return;
    }
  atomic_fetch_add (&z->refused, 1);
  fct_log (z->log, FCT_LOG_WARN, "ZAP: refused mechanism %s from %s", mech, address);
  reply (z, reqid, reqid_len, "400", "mechanism not accepted", "", NULL);
}

static void *
zap_main (void *arg)
{
  fct_zap_t *z = arg;
  zmq_pollitem_t items[2] = { { z->rep, 0, ZMQ_POLLIN, 0 }, { z->ctl_thr, 0, ZMQ_POLLIN, 0 } };
  for (;;)
    {
      if (zmq_poll (items, 2, -1) < 0)
        {
          if (zmq_errno () == EINTR)
            continue;
          break;
        }
      if (items[1].revents & ZMQ_POLLIN)
        break;
      if (items[0].revents & ZMQ_POLLIN)
        serve_one (z);
    }
  return NULL;
}

static void
close_all (fct_zap_t *z)
{
  int zero = 0;
  void *socks[3] = { z->rep, z->ctl_main, z->ctl_thr };
  for (int i = 0; i < 3; i++)
    if (socks[i])
      {
        zmq_setsockopt (socks[i], ZMQ_LINGER, &zero, sizeof zero);
        zmq_close (socks[i]);
      }
  z->rep = z->ctl_main = z->ctl_thr = NULL;
}

int
fct_zap_new (void *ctx, const char *allow_path, bool allow_null, const fct_log_t *log,
             fct_zap_t **out, fct_err_t *err)
{
  *out = NULL;
  fct_zap_t *z = calloc (1, sizeof *z);
  if (!z)
    return fct_err_set (err, FCT_ENOMEM, "no memory for the ZAP handler");
  z->ctx = ctx;
  z->log = log;
  z->allow_null = allow_null;
  pthread_mutex_init (&z->lock, NULL);
  if (allow_path)
    {
      z->allow_path = strdup (allow_path);
      if (!z->allow_path)
        {
          fct_zap_destroy (&z);
          return fct_err_set (err, FCT_ENOMEM, "no memory for the ZAP handler");
        }
      /* The first read must succeed: start-up is where a bad file is fixed. */
      if (fct_curve_allow_read (allow_path, &z->allow, err) != 0
          || stat (allow_path, &z->allow_st) != 0)
        {
          fct_zap_destroy (&z);
          return fct_err_set (err, FCT_EIO, "%s: cannot stat", allow_path);
        }
      z->allow_loaded = true;
    }
  char ctl[64];
  snprintf (ctl, sizeof ctl, "inproc://fct-zap-ctl-%p", (void *)z);
  z->rep = zmq_socket (ctx, ZMQ_REP);
  z->ctl_thr = zmq_socket (ctx, ZMQ_PAIR);
  z->ctl_main = zmq_socket (ctx, ZMQ_PAIR);
  if (!z->rep || !z->ctl_thr || !z->ctl_main)
    {
      fct_err_set (err, FCT_EINTERNAL, "ZAP: zmq_socket: %s", zmq_strerror (zmq_errno ()));
      fct_zap_destroy (&z);
      return -1;
    }
  if (zmq_bind (z->rep, ZAP_ENDPOINT) != 0)
    {
      fct_err_set (err, FCT_EINTERNAL, "ZAP: bind %s: %s (one handler per context)", ZAP_ENDPOINT,
                   zmq_strerror (zmq_errno ()));
      fct_zap_destroy (&z);
      return -1;
    }
  if (zmq_bind (z->ctl_thr, ctl) != 0 || zmq_connect (z->ctl_main, ctl) != 0)
    {
      fct_err_set (err, FCT_EINTERNAL, "ZAP: control pipe: %s", zmq_strerror (zmq_errno ()));
      fct_zap_destroy (&z);
      return -1;
    }
  int rc = pthread_create (&z->thread, NULL, zap_main, z);
  if (rc != 0)
    {
      fct_err_errno (err, rc, "ZAP: cannot start its thread");
      fct_zap_destroy (&z);
      return -1;
    }
  z->started = true;
  *out = z;
  return 0;
}

void
fct_zap_stats (const fct_zap_t *z, fct_zap_stats_t *s)
{
  fct_zap_t *m = (fct_zap_t *)z; /* atomics are read-only here */
  s->accepted = atomic_load (&m->accepted);
  s->refused = atomic_load (&m->refused);
  s->malformed = atomic_load (&m->malformed);
  s->reloads = atomic_load (&m->reloads);
}

size_t
fct_zap_refused (const fct_zap_t *z, fct_zap_refused_t *out, size_t cap)
{
  fct_zap_t *m = (fct_zap_t *)z;
  pthread_mutex_lock (&m->lock);
  size_t n = m->ring_len < cap ? m->ring_len : cap;
  for (size_t i = 0; i < n; i++)
    out[i] = m->ring[(m->ring_head + FCT_ZAP_REFUSED_MAX - 1 - i) % FCT_ZAP_REFUSED_MAX];
  pthread_mutex_unlock (&m->lock);
  return n;
}

void
fct_zap_destroy (fct_zap_t **zp)
{
  if (!zp || !*zp)
    return;
  fct_zap_t *z = *zp;
  if (z->started)
    {
      zmq_send (z->ctl_main, "stop", 4, 0);
      pthread_join (z->thread, NULL);
    }
  close_all (z);
  fct_curve_allow_free (&z->allow);
  free (z->allow_path);
  pthread_mutex_destroy (&z->lock);
  free (z);
  *zp = NULL;
}
