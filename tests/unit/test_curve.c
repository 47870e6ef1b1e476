/* Unit tests of facture/curve.h with real sockets on loopback: a known key
 * connects and is named by its allow-list entry, an unknown key is refused
 * and counted, a key added to the file is admitted without a restart, a
 * server whose context has no ZAP handler fails closed, and the key and
 * allow-list files reject what they should. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zmq.h>

#include "check.h"
#include "facture/curve.h"

static char dir[256];

static void
path_in (char *out, size_t cap, const char *name)
{
  snprintf (out, cap, "%s/%s", dir, name);
}

static void
write_text (const char *path, const char *text)
{
  FILE *f = fopen (path, "w");
  REQUIRE (f);
  fputs (text, f);
  fclose (f);
}

/* A bound CURVE ROUTER on an ephemeral loopback port; returns its endpoint. */
static void *
server (void *ctx, const fct_curve_keypair_t *kp, char *ep, size_t cap)
{
  fct_err_t err;
  fct_err_clear (&err);
  void *s = zmq_socket (ctx, ZMQ_ROUTER);
  REQUIRE (s);
  /* 800 ms: a loopback CURVE handshake takes a few ms; the negative cases
   * (nothing must arrive) each wait this long. */
  int zero = 0, t = 800;
  zmq_setsockopt (s, ZMQ_LINGER, &zero, sizeof zero);
  zmq_setsockopt (s, ZMQ_RCVTIMEO, &t, sizeof t);
  REQUIRE (fct_curve_setup_server (s, kp, &err) == 0);
  REQUIRE (zmq_bind (s, "tcp://127.0.0.1:*") == 0);
  size_t n = cap;
  zmq_getsockopt (s, ZMQ_LAST_ENDPOINT, ep, &n);
  return s;
}

static void *
client (void *ctx, const fct_curve_keypair_t *kp, const char *server_pub, const char *ep)
{
  fct_err_t err;
  fct_err_clear (&err);
  void *c = zmq_socket (ctx, ZMQ_DEALER);
  REQUIRE (c);
  int zero = 0;
  zmq_setsockopt (c, ZMQ_LINGER, &zero, sizeof zero);
  REQUIRE (fct_curve_setup_client (c, kp, server_pub, &err) == 0);
  REQUIRE (zmq_connect (c, ep) == 0);
  return c;
}

/* Receives [routing id][payload] within the server's RCVTIMEO; returns 1
 * and the peer's name/role when a payload arrived, 0 on timeout. */
static int
recv_named (void *s, char *name, size_t ncap, char *role, size_t rcap)
{
  zmq_msg_t id, body;
  zmq_msg_init (&id);
  zmq_msg_init (&body);
  int got = 0;
  if (zmq_msg_recv (&id, s, 0) >= 0 && zmq_msg_recv (&body, s, 0) >= 0)
    {
      fct_curve_msg_peer (&body, name, ncap, role, rcap);
      got = 1;
    }
  zmq_msg_close (&id);
  zmq_msg_close (&body);
  return got;
}

int
main (void)
{
  if (!fct_curve_available ())
    SKIP ("libzmq without CURVE: nothing to test");
  snprintf (dir, sizeof dir, "/tmp/fct-test-curve-XXXXXX");
  REQUIRE (mkdtemp (dir));
  fct_err_t err;
  fct_err_clear (&err);

  /* --- key files --- */
  fct_curve_keypair_t srv, a, b, loaded;
  REQUIRE (fct_curve_keypair_new (&srv, &err) == 0);
  REQUIRE (fct_curve_keypair_new (&a, &err) == 0);
  REQUIRE (fct_curve_keypair_new (&b, &err) == 0);
  CHECK (fct_curve_key_valid (a.public_z85) && fct_curve_key_valid (a.secret_z85));
  CHECK (strcmp (a.public_z85, b.public_z85) != 0);
  CHECK (!fct_curve_key_valid ("short"));
  CHECK (!fct_curve_key_valid ("                                        ")); /* 40 blanks */

  char base[300], keyf[320], pubf[320];
  path_in (base, sizeof base, "worker-a");
  snprintf (keyf, sizeof keyf, "%s.key", base);
  snprintf (pubf, sizeof pubf, "%s.pub", base);
  REQUIRE (fct_curve_keypair_save (base, &a, false, &err) == 0);
  struct stat st;
  REQUIRE (stat (keyf, &st) == 0);
  CHECK ((st.st_mode & 0777) == 0600);
  CHECK (fct_curve_keypair_load (keyf, &loaded, &err) == 0);
  CHECK (strcmp (loaded.public_z85, a.public_z85) == 0);
  CHECK (strcmp (loaded.secret_z85, a.secret_z85) == 0);
  CHECK (fct_curve_keypair_load (pubf, &loaded, &err) == 0);
  CHECK (strcmp (loaded.public_z85, a.public_z85) == 0 && loaded.secret_z85[0] == '\0');
  /* No silent overwrite. */
  fct_err_clear (&err);
  CHECK (fct_curve_keypair_save (base, &b, false, &err) == -1 && strstr (err.msg, "--force"));
  /* A secret readable by others is refused, naming chmod. */
  chmod (keyf, 0644);
  fct_err_clear (&err);
  CHECK (fct_curve_keypair_load (keyf, &loaded, &err) == -1 && strstr (err.msg, "chmod 600"));
  chmod (keyf, 0600);
  /* A public key that does not match the secret is refused. */
  char bad[320], text[512];
  path_in (bad, sizeof bad, "tampered.key");
  snprintf (text, sizeof text, "public-key %s\nsecret-key %s\n", b.public_z85, a.secret_z85);
  write_text (bad, text);
  chmod (bad, 0600);
  fct_err_clear (&err);
  CHECK (fct_curve_keypair_load (bad, &loaded, &err) == -1 && strstr (err.msg, "does not belong"));

  /* --- allow-list parsing --- */
  fct_curve_allow_t list;
  snprintf (text, sizeof text, "# lab\n%s worker-a worker\n\n%s agent-1 agent\n  # dome\n",
            a.public_z85, b.public_z85);
  CHECK (fct_curve_allow_parse (text, strlen (text), "allow.txt", &list, &err) == 0);
  CHECK (list.count == 2);
  const fct_curve_peer_t *p = fct_curve_allow_find (&list, b.public_z85);
  CHECK (p && strcmp (p->name, "agent-1") == 0 && strcmp (p->role, "agent") == 0);
  fct_curve_allow_free (&list);
  /* Each case: the text after the key on line 1, an optional second line
   * with the same key, and the message expected. */
  const char *bads[][3] = {
    { " worker-a wrker\n", "", "allow.txt:1: the role" },
    { " worker-a\n", "", "allow.txt:1: expected" },
    { " w/a worker\n", "", "allow.txt:1: the name" },
    { " w1 worker\n", " w2 worker\n", "allow.txt:2: this key is listed twice" },
  };
  for (size_t i = 0; i < sizeof bads / sizeof bads[0]; i++)
    {
      snprintf (text, sizeof text, "%s%s%s%s", a.public_z85, bads[i][0],
                bads[i][1][0] ? a.public_z85 : "", bads[i][1]);
      fct_err_clear (&err);
      CHECK_MSG (fct_curve_allow_parse (text, strlen (text), "allow.txt", &list, &err) == -1
                     && strstr (err.msg, bads[i][2]),
                 "case %zu: %s", i, err.msg);
    }
  snprintf (text, sizeof text, "notakey worker-a worker\n");
  fct_err_clear (&err);
  CHECK (fct_curve_allow_parse (text, strlen (text), "allow.txt", &list, &err) == -1
         && strstr (err.msg, "Z85"));

  /* --- endpoints --- */
  CHECK (fct_curve_endpoint_is_local ("tcp://127.0.0.1:5555"));
  CHECK (fct_curve_endpoint_is_local ("tcp://localhost:5555"));
  CHECK (fct_curve_endpoint_is_local ("tcp://[::1]:5555"));
  CHECK (fct_curve_endpoint_is_local ("ipc:///tmp/x"));
  CHECK (fct_curve_endpoint_is_local ("inproc://x"));
  CHECK (!fct_curve_endpoint_is_local ("tcp://*:5555"));
  CHECK (!fct_curve_endpoint_is_local ("tcp://0.0.0.0:5555"));
  CHECK (!fct_curve_endpoint_is_local ("tcp://192.168.1.4:5555"));
  CHECK (!fct_curve_endpoint_is_local ("tcp://127.0.0.1;10.0.0.2:5555"));

  /* --- the handler, with real sockets --- */
  char allow[320];
  path_in (allow, sizeof allow, "allow.txt");
  REQUIRE (fct_curve_allow_append (allow, a.public_z85, "worker-a", "worker", &err) == 0);
  fct_err_clear (&err);
  CHECK (fct_curve_allow_append (allow, a.public_z85, "again", "worker", &err) == -1);
  fct_err_clear (&err);

  void *ctx = zmq_ctx_new ();
  fct_log_t quiet = { NULL, FCT_LOG_ERROR, "test" };
  fct_zap_t *zap = NULL;
  REQUIRE (fct_zap_new (ctx, allow, false, &quiet, &zap, &err) == 0);
  fct_zap_t *second = NULL;
  CHECK (fct_zap_new (ctx, allow, false, &quiet, &second, &err) == -1 && !second);
  fct_err_clear (&err);

  char ep[128];
  void *s = server (ctx, &srv, ep, sizeof ep);

  /* Known key: delivered, named and roled by the allow-list. */
  void *ca = client (ctx, &a, srv.public_z85, ep);
  zmq_send (ca, "hello", 5, 0);
  char name[80] = "", role[16] = "";
  CHECK (recv_named (s, name, sizeof name, role, sizeof role) == 1);
  CHECK_MSG (strcmp (name, "worker-a") == 0, "User-Id %s", name);
  CHECK_MSG (strcmp (role, "worker") == 0, "X-Role %s", role);

  /* Unknown key: nothing delivered within 800 ms (RCVTIMEO), refusal counted. */
  void *cb = client (ctx, &b, srv.public_z85, ep);
  zmq_send (cb, "intruder", 8, ZMQ_DONTWAIT);
  CHECK (recv_named (s, name, sizeof name, role, sizeof role) == 0);
  fct_zap_stats_t zs;
  fct_zap_stats (zap, &zs);
  CHECK_MSG (zs.refused >= 1 && zs.accepted == 1, "accepted %llu refused %llu",
             (unsigned long long)zs.accepted, (unsigned long long)zs.refused);
  fct_zap_refused_t ref[4];
  size_t nref = fct_zap_refused (zap, ref, 4);
  CHECK (nref == 1 && strcmp (ref[0].public_z85, b.public_z85) == 0
         && strcmp (ref[0].address, "127.0.0.1") == 0);
  zmq_close (cb);

  /* Admitted by editing the file, no restart: a fresh connection gets in. */
  REQUIRE (fct_curve_allow_append (allow, b.public_z85, "agent-1", "agent", &err) == 0);
  cb = client (ctx, &b, srv.public_z85, ep);
  zmq_send (cb, "now ok", 6, 0);
  CHECK (recv_named (s, name, sizeof name, role, sizeof role) == 1);
  CHECK (strcmp (name, "agent-1") == 0 && strcmp (role, "agent") == 0);
  fct_zap_stats (zap, &zs);
  CHECK (zs.reloads == 1 && zs.accepted == 2);

  /* A client without CURVE never reaches the application. */
  void *plain = zmq_socket (ctx, ZMQ_DEALER);
  int zero = 0;
  zmq_setsockopt (plain, ZMQ_LINGER, &zero, sizeof zero);
  zmq_connect (plain, ep);
  zmq_send (plain, "plain", 5, ZMQ_DONTWAIT);
  CHECK (recv_named (s, name, sizeof name, role, sizeof role) == 0);

  /* A malformed ZAP request (a REQ of our own on the handler's endpoint)
   * gets a 500, is counted, and the handler keeps serving. */
  void *req = zmq_socket (ctx, ZMQ_REQ);
  zmq_setsockopt (req, ZMQ_LINGER, &zero, sizeof zero);
  int t = 2000;
  zmq_setsockopt (req, ZMQ_RCVTIMEO, &t, sizeof t);
  REQUIRE (zmq_connect (req, "inproc://zeromq.zap.01") == 0);
  zmq_send (req, "9.9", 3, 0);
  char rep[8][64];
  int parts = 0, more = 1;
  while (more && parts < 8)
    {
      int n = zmq_recv (req, rep[parts], sizeof rep[parts] - 1, 0);
      if (n < 0)
        break;
      rep[parts][n < 63 ? n : 63] = '\0';
      parts++;
      size_t ml = sizeof more;
      zmq_getsockopt (req, ZMQ_RCVMORE, &more, &ml);
    }
  CHECK (parts == 6 && strcmp (rep[2], "500") == 0);
  fct_zap_stats (zap, &zs);
  CHECK (zs.malformed == 1);
  zmq_close (req);
  zmq_send (ca, "still here", 10, 0);
  CHECK (recv_named (s, name, sizeof name, role, sizeof role) == 1);

  zmq_close (plain);
  zmq_close (ca);
  zmq_close (cb);
  zmq_close (s);
  fct_zap_destroy (&zap);
  CHECK (zap == NULL);
  fct_zap_destroy (&zap); /* accepts NULL */
  zmq_ctx_term (ctx);

  /* Fail closed: a CURVE server in a context without a ZAP handler refuses
   * even a key that would be allowed (ZAP_ENFORCE_DOMAIN). */
  void *ctx2 = zmq_ctx_new ();
  s = server (ctx2, &srv, ep, sizeof ep);
  ca = client (ctx2, &a, srv.public_z85, ep);
  zmq_send (ca, "hello", 5, ZMQ_DONTWAIT);
  CHECK (recv_named (s, name, sizeof name, role, sizeof role) == 0);
  zmq_close (ca);
  zmq_close (s);
  zmq_ctx_term (ctx2);

  char cmd[400];
  snprintf (cmd, sizeof cmd, "rm -rf %s", dir);
  CHECK (system (cmd) == 0);
  return fct_check_done ();
}
