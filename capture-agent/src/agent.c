/* agent.c: capture folder -> fit_tile jobs (facture/agent.h).
 *
 * Per tile: build the manifest (names relative to the capture, sizes,
 * digests — from the digest memo when the file's size and mtime are
 * unchanged), ask BLOB_HAVE, upload what is missing, SUBMIT, log the
 * outcome.  Everything on the wire goes through one fct_farmlink_t, which
 * reconnects by itself (Lazy Pirate), so an agent rides over a coordinator
 * restart: a request that timed out is resent on a new socket, and the
 * coordinator's idempotency (docs/protocol.md §6) makes the resend safe.
 *
 * Why the whole manifest per tile and not once per capture: a job must be
 * self-contained (a worker materialises exactly its inputs), and the
 * shared files cost one BLOB_HAVE entry each after their first upload.
 *
 * Sizes: a tile is ~90 images; the manifest is capped at
 * FCT_PROTO_MANIFEST_MAX entries and the digest memo at AGENT_MEMO_MAX.
 */
#include "facture/agent.h"

#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <poll.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>
#include <zmq.h>

#include "facture/blobclient.h"
#include "facture/curve.h"
#include "facture/flatfield.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/json.h"
#include "facture/lp.h"
#include "facture/pool.h"
#include "facture/proto.h"
#include "facture/sha256.h"

#define AGENT_MEMO_MAX 200000
#define AGENT_TILES_MAX 100000
#define AGENT_MODELS_MAX 8 /* flat-field models (tile sizes) per capture */

static const char *const IMAGE_EXTS[] = { "jpg", "jpeg", "tif", "tiff", "png", "exr", "cr2", "cr3",
                                          "nef", "arw",  "dng", "orf",  "raf", "rw2", NULL };

void
fct_agent_opts_default (fct_agent_opts_t *o)
{
  memset (o, 0, sizeof *o);
  o->endpoint = "tcp://127.0.0.1:5570";
  o->priority = -1;
  o->stop_fd = -1;
}

typedef struct
{
  char *path; /* relative to the capture */
  uint64_t size;
  int64_t mtime_ns;
  uint8_t sha[FCT_SHA_LEN];
} memo_t;

/* A flat-field model of the capture for one tile size: built (or found
 * in the state folder) once, then listed in every tile of that size. */
typedef struct
{
  uint8_t key[FCT_SHA_LEN];
  bool ok;                 /* false: it could not be made; the flats are listed */
  char path[FCT_PATH_MAX]; /* STATE_DIR/flat-models/<key>.bin */
  fct_entry_t entry;       /* FCT_FLAT_MODEL_NAME, its size and digest */
} model_t;

typedef struct
{
  const fct_agent_opts_t *o;
  const fct_log_t *log;
  const char *capture;
  void *ctx;
  bool own_ctx;
  fct_curve_keypair_t kp;
  char server_pub[FCT_CURVE_Z85_LEN + 1];
  bool curve;
  fct_farmlink_t *link;
  fct_farmlink_t *up[FCT_AGENT_MAX_STREAMS]; /* upload links 1.. (stream 0 is link), made
                                                at the first upload that needs them */
  int streams;
  fct_farmlink_opts_t lo;
  fct_agent_stats_t *st;
  char painting[FCT_PROTO_ID_MAX + 1];
  char *painting_json;
  size_t painting_json_len;
  size_t lights;
  size_t tiles_expected;
  bool declared;
  /* digest memo */
  memo_t *memo;
  size_t nmemo, cap_memo;
  FILE *memo_out;
  char state_dir[FCT_PATH_MAX];
  /* flat-field models */
  model_t models[AGENT_MODELS_MAX];
  size_t nmodels;
  fct_input_color_t input; /* the params' "input" */
  bool no_flat;            /* the params' "no_flat" */
  /* The params of a tile that lists the flat-field model: the user's with
   * "flat_model": true added (NULL: the user's own, which name it or are
   * not an object; read_params). */
  char *params_model;
} agent_t;

static int64_t
mono_ms (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* --- digest memo --- */

static memo_t *
memo_find (agent_t *A, const char *rel, uint64_t size, int64_t mtime)
{
  for (size_t i = A->nmemo; i > 0; i--) /* newest first */
    {
      memo_t *m = &A->memo[i - 1];
      if (m->size == size && m->mtime_ns == mtime && strcmp (m->path, rel) == 0)
        return m;
    }
  return NULL;
}

static int
memo_add (agent_t *A, const char *rel, uint64_t size, int64_t mtime, const uint8_t sha[32],
          bool persist)
{
  if (A->nmemo == AGENT_MEMO_MAX)
    return 0; /* a memo, not a record: stop remembering */
  if (A->nmemo == A->cap_memo)
    {
      size_t ncap = A->cap_memo ? A->cap_memo * 2 : 1024;
      memo_t *nm = realloc (A->memo, ncap * sizeof *nm);
      if (!nm)
        return -1;
      A->memo = nm;
      A->cap_memo = ncap;
    }
  memo_t *m = &A->memo[A->nmemo];
  m->path = strdup (rel);
  if (!m->path)
    return -1;
  m->size = size;
  m->mtime_ns = mtime;
  memcpy (m->sha, sha, FCT_SHA_LEN);
  A->nmemo++;
  if (persist && A->memo_out)
    {
      char hex[65];
      fct_proto_hex (sha, hex);
      fprintf (A->memo_out, "%s %" PRIu64 " %" PRId64 " %s\n", hex, size, mtime, rel);
    }
  return 0;
}

static void
memo_open (agent_t *A)
{
  if (A->o->state_dir)
    snprintf (A->state_dir, sizeof A->state_dir, "%s", A->o->state_dir);
  else
    snprintf (A->state_dir, sizeof A->state_dir, "%.4000s/.facture-agent", A->capture);
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_mkdir_p (A->state_dir, &err) != 0)
    {
      fct_log (A->log, FCT_LOG_WARN, "%s; digests will not be remembered (pass --state DIR)",
               err.msg);
      return;
    }
  char path[FCT_PATH_MAX + 16];
  snprintf (path, sizeof path, "%s/digests", A->state_dir);
  FILE *f = fopen (path, "r");
  if (f)
    {
      char line[FCT_PATH_MAX + 128];
      while (fgets (line, sizeof line, f))
        {
          char hex[65], rel[FCT_PATH_MAX];
          uint64_t size;
          int64_t mtime;
          uint8_t sha[FCT_SHA_LEN];
          /* A torn last line (crash mid-write) simply fails to parse. */
          if (sscanf (line, "%64s %" SCNu64 " %" SCNd64 " %4095[^\n]", hex, &size, &mtime, rel) == 4
              && fct_proto_unhex (hex, sha) == 0)
            memo_add (A, rel, size, mtime, sha, false);
        }
      fclose (f);
    }
  A->memo_out = fopen (path, "a");
  if (!A->memo_out)
    fct_log (A->log, FCT_LOG_WARN, "%s: cannot append (%s); digests will not be remembered", path,
             strerror (errno));
}

static void
memo_sync (agent_t *A)
{
  if (A->memo_out)
    {
      fflush (A->memo_out);
      fsync (fileno (A->memo_out));
    }
}

/* Digest of CAPTURE/rel, through the memo. */
static int
digest (agent_t *A, const char *rel, fct_entry_t *e, fct_err_t *err)
{
  char path[FCT_PATH_MAX];
  if (fct_path_join (path, sizeof path, A->capture, rel, err) != 0)
    return -1;
  struct stat st;
  if (stat (path, &st) != 0)
    return fct_err_errno (err, errno, "%s", path);
  if (!S_ISREG (st.st_mode))
    return fct_err_set (err, FCT_EINVAL, "%s: not a regular file", path);
  if (strlen (rel) > FCT_PROTO_PATH_MAX || !fct_proto_valid_path (rel, strlen (rel)))
    return fct_err_set (err, FCT_EINVAL,
                        "%s: the name is not usable on the farm (letters, digits "
                        "and ._:@+=- only, no leading dot); rename the file",
                        path);
  int64_t mtime = (int64_t)st.st_mtim.tv_sec * 1000000000 + st.st_mtim.tv_nsec;
  memset (e, 0, sizeof *e);
  snprintf (e->name, sizeof e->name, "%s", rel);
  e->size = (uint64_t)st.st_size;
  memo_t *m = memo_find (A, rel, e->size, mtime);
  if (m)
    {
      memcpy (e->sha, m->sha, FCT_SHA_LEN);
      return 0;
    }
  uint64_t size = 0;
  if (fct_sha256_file (path, e->sha, &size, err) != 0)
    return -1;
  if (size != e->size)
    return fct_err_set (err, FCT_EIO, "%s: changed while being read; wait until it is written",
                        path);
  A->st->bytes_hashed += size;
  if (memo_add (A, rel, e->size, mtime, e->sha, true) != 0)
    return fct_err_set (err, FCT_ENOMEM, "no memory for the digest memo");
  return 0;
}

/* --- the capture --- */

static int
load_capture (agent_t *A, fct_err_t *err)
{
  char path[FCT_PATH_MAX];
  if (fct_path_join (path, sizeof path, A->capture, "painting.json", err) != 0)
    return -1;
  if (!fct_is_file (path))
    return fct_err_set (err, FCT_ENOENT, "%s: no painting.json; is this a capture folder?",
                        A->capture);
  free (A->painting_json);
  A->painting_json = NULL;
  if (fct_read_file (path, FCT_PROTO_JSON_MAX, &A->painting_json, &A->painting_json_len, err) != 0)
    return -1;
  fct_json_t *root = NULL;
  if (fct_json_parse (A->painting_json, A->painting_json_len, NULL, path, &root, err) != 0)
    return -1;
  const char *id = NULL;
  int rc = fct_json_req_string (root, "id", path, &id, err);
  if (rc == 0 && !fct_proto_valid_id (id, strlen (id)))
    rc = fct_err_set (err, FCT_EFORMAT,
                      "%s: field \"id\" (\"%s\") must be 1-128 letters, digits "
                      "or ._:@+=- starting with a letter or digit",
                      path, id);
  if (rc == 0)
    {
      snprintf (A->painting, sizeof A->painting, "%s", id);
      const fct_json_t *tiles = fct_json_get (root, "tiles");
      A->tiles_expected = fct_json_type (tiles) == FCT_JSON_ARRAY ? fct_json_len (tiles) : 0;
    }
  fct_json_free (&root);
  if (rc != 0)
    return -1;
  if (fct_path_join (path, sizeof path, A->capture, "dome.lp", err) != 0)
    return -1;
  fct_lp_t lp = { 0 };
  if (fct_lp_read (path, &lp, err) != 0)
    return -1;
  A->lights = lp.count;
  fct_lp_free (&lp);
  return 0;
}

/* Appends "dir/<image>" entries for every image in CAPTURE/dir. */
static int
add_images (agent_t *A, const char *dir, fct_entry_t *ents, size_t *n, size_t *count,
            fct_err_t *err)
{
  char path[FCT_PATH_MAX];
  if (fct_path_join (path, sizeof path, A->capture, dir, err) != 0)
    return -1;
  char **files = NULL;
  size_t nf = 0;
  if (fct_list_files (path, IMAGE_EXTS, &files, &nf, err) != 0)
    return -1;
  int rc = 0;
  for (size_t i = 0; i < nf && rc == 0; i++)
    {
      if (*n == FCT_PROTO_MANIFEST_MAX)
        {
          rc = fct_err_set (err, FCT_ERANGE, "%s: more than %d files in one tile's manifest", path,
                            FCT_PROTO_MANIFEST_MAX);
          break;
        }
      char rel[FCT_PATH_MAX];
      snprintf (rel, sizeof rel, "%s/%s", dir, files[i]);
      rc = digest (A, rel, &ents[(*n)++], err);
    }
  *count = nf;
  fct_strv_free (&files, nf);
  return rc;
}

/* --- the flat-field model (facture/agent.h) --- */

/* The params' "input" and "no_flat", which decide the model as they decide
 * the fit, and the params a tile that lists the model is submitted with:
 * with the model listed instead of the flats they say so ("flat_model":
 * true), so that a worker that predates the model refuses the unknown
 * member and the job fails with that message, where it would otherwise
 * fit without any flat-field correction.  Params that name "flat_model"
 * themselves are sent as they are.  Params the coordinator or worker would
 * refuse are theirs to report, so a parse error here leaves the defaults.
 * 0, or -1 without memory. */
static int
read_params (agent_t *A, fct_err_t *err)
{
  A->input = FCT_INPUT_AUTO;
  A->no_flat = false;
  A->params_model = NULL;
  const char *js = A->o->params_json ? A->o->params_json : "{}";
  fct_json_t *root = NULL;
  fct_err_t e;
  fct_err_clear (&e);
  if (fct_json_parse (js, strlen (js), NULL, "params", &root, &e) != 0)
    return 0;
  (void)fct_input_color_parse (fct_json_string (fct_json_get (root, "input"), "auto"), &A->input);
  A->no_flat = fct_json_bool (fct_json_get (root, "no_flat"), false);
  bool splice = fct_json_type (root) == FCT_JSON_OBJECT && !fct_json_get (root, "flat_model");
  bool empty = fct_json_len (root) == 0;
  fct_json_free (&root);
  if (!splice)
    return 0;
  /* "{" + the member + (", " + the rest after the user's "{" | "}") */
  size_t len = strlen (js) + 32;
  if (!(A->params_model = malloc (len)))
    return fct_err_set (err, FCT_ENOMEM, "no memory for the tiles' params");
  snprintf (A->params_model, len, "{\"flat_model\": true%s%s", empty ? "}" : ", ",
            empty ? "" : strchr (js, '{') + 1);
  return 0;
}

/* Makes (or finds in the state folder) the model of the flats
 * ents[0..n) for tiles of the size of `first` (a photograph of the tile);
 * *out is the model, ok or not. */
static int
flat_model (agent_t *A, const char *first, const fct_entry_t *ents, size_t n, model_t **out,
            fct_err_t *err)
{
  *out = NULL;
  fct_image_reader_t *rd = NULL;
  char path[FCT_PATH_MAX];
  if (fct_path_join (path, sizeof path, A->capture, first, err) != 0
      || fct_image_reader_open (path, &rd, err) != 0)
    return -1;
  const fct_image_info_t *info = fct_image_reader_info (rd);
  int32_t wh[3] = { info->width, info->height, (int32_t)A->input };
  fct_image_reader_destroy (&rd);
  fct_sha256_t *h = NULL;
  if (fct_sha256_new (&h, err) != 0)
    return -1;
  const char tag[] = "facture flat-field model 1";
  int hr = fct_sha256_update (h, tag, sizeof tag, err) | fct_sha256_update (h, wh, sizeof wh, err);
  for (size_t i = 0; i < n; i++)
    hr |= fct_sha256_update (h, ents[i].name, strlen (ents[i].name) + 1, err)
          | fct_sha256_update (h, ents[i].sha, FCT_SHA_LEN, err);
  uint8_t key[FCT_SHA_LEN];
  hr |= fct_sha256_final (h, key, err);
  fct_sha256_destroy (&h);
  if (hr != 0)
    return -1;
  for (size_t i = 0; i < A->nmodels; i++)
    if (memcmp (A->models[i].key, key, FCT_SHA_LEN) == 0)
      {
        *out = &A->models[i];
        return 0;
      }
  if (A->nmodels == AGENT_MODELS_MAX)
    return fct_err_set (err, FCT_ERANGE, "more than %d tile sizes in one capture",
                        AGENT_MODELS_MAX);
  model_t *m = &A->models[A->nmodels++];
  memset (m, 0, sizeof *m);
  memcpy (m->key, key, FCT_SHA_LEN);
  *out = m;
  char hex[2 * FCT_SHA_LEN + 1];
  fct_proto_hex (key, hex);
  snprintf (m->path, sizeof m->path, "%.3900s/flat-models/%s.bin", A->state_dir, hex);
  snprintf (m->entry.name, sizeof m->entry.name, "%s", FCT_FLAT_MODEL_NAME);
  /* Found: a model file of these flats made by an earlier run (it is
   * checked as a worker would check it). */
  fct_flat_t *flat = NULL;
  fct_err_t e;
  fct_err_clear (&e);
  bool built = false;
  double t0 = (double)mono_ms ();
  int rc = fct_is_file (m->path) ? fct_flat_load (m->path, &flat, &e) : -1;
  if (rc == 0
      && (fct_flat_width (flat) != wh[0] || fct_flat_height (flat) != wh[1]
          || fct_flat_lights (flat) != n))
    {
      rc = -1;
      fct_flat_destroy (&flat);
    }
  if (rc != 0)
    {
      char dir[FCT_PATH_MAX];
      char **names = calloc (n, sizeof *names);
      fct_pool_t *pool = NULL;
      rc = names && fct_path_join (dir, sizeof dir, A->capture, "flat", &e) == 0
                   && fct_pool_new (0, &pool, &e) == 0
               ? 0
               : -1;
      if (!names)
        fct_err_set (&e, FCT_ENOMEM, "no memory for the flats' names");
      for (size_t i = 0; i < n && rc == 0; i++)
        names[i] = (char *)ents[i].name + strlen ("flat/");
      if (rc == 0)
        rc = fct_flat_build (dir, names, n, wh[0], wh[1], A->input, 0, pool, &flat, NULL, &e);
      if (rc == 0)
        rc = fct_flat_save (flat, m->path, &e);
      fct_pool_destroy (&pool);
      free (names);
      built = true;
    }
  fct_flat_destroy (&flat);
  if (rc == 0)
    rc = fct_sha256_file (m->path, m->entry.sha, &m->entry.size, &e);
  m->ok = rc == 0;
  if (m->ok)
    fct_log (A->log, FCT_LOG_INFO,
             "flat-field model of %zu flats for %dx%d tiles %s in %.2f s: %s (%.1f MB), sent "
             "instead of the flats",
             n, wh[0], wh[1], built ? "built" : "found", (mono_ms () - t0) / 1000.0, m->path,
             m->entry.size / 1e6);
  else
    fct_log (A->log, FCT_LOG_WARN,
             "flat-field model not made (%s); the jobs list the %zu flats and each worker "
             "builds the model itself",
             e.msg, n);
  return 0;
}

/* The file behind a manifest entry: CAPTURE/name, or the model file. */
static int
entry_path (agent_t *A, const fct_entry_t *e, char *path, size_t cap, fct_err_t *err)
{
  if (strcmp (e->name, FCT_FLAT_MODEL_NAME) == 0)
    for (size_t i = 0; i < A->nmodels; i++)
      if (A->models[i].ok && memcmp (A->models[i].entry.sha, e->sha, FCT_SHA_LEN) == 0)
        {
          snprintf (path, cap, "%s", A->models[i].path);
          return 0;
        }
  return fct_path_join (path, cap, A->capture, e->name, err);
}

static int
declare (agent_t *A, fct_err_t *err)
{
  fct_msg_t m, r;
  fct_msg_init (&m, FCT_CMD_DECLARE);
  if (A->o->collection)
    snprintf (m.collection, sizeof m.collection, "%s", A->o->collection);
  snprintf (m.painting, sizeof m.painting, "%s", A->painting);
  m.tiles_expected = (uint32_t)(A->tiles_expected > 100000 ? 0 : A->tiles_expected);
  m.priority = (uint8_t)(A->o->priority >= 0 ? A->o->priority : 5);
  m.json = A->painting_json;
  m.json_len = A->painting_json_len;
  if (fct_farmlink_request (A->link, &m, &r, err) != 0)
    return -1;
  int rc = 0;
  if (r.status / 100 != 2)
    rc = fct_err_set (err, FCT_EPROTO, "DECLARE %s: the coordinator answered %u: %s", A->painting,
                      (unsigned)r.status, r.text);
  fct_msg_clear (&r);
  if (rc == 0)
    A->declared = true;
  return rc;
}

/* Submits one tile.  Returns 0 when stored (201/208). */

/* Uploads ents[todo[0..ntodo)] on up to A->streams links at once, each
 * stream taking the next blob; the first failure stops the others (its
 * message is the one returned).  The coordinator makes each blob durable
 * on its own sync threads, so while one blob is fsynced there the others
 * are sent. */
typedef struct
{
  agent_t *A;
  const fct_entry_t *ents;
  const size_t *todo;
  size_t ntodo;
  _Atomic size_t next;
  _Atomic bool failed;
  pthread_mutex_t mu; /* the stats and err */
  fct_err_t err;
} upload_t;

typedef struct
{
  upload_t *u;
  fct_farmlink_t *link;
} upload_stream_t;

static void *
upload_main (void *arg)
{
  upload_stream_t *s = arg;
  upload_t *u = s->u;
  for (;;)
    {
      size_t k = atomic_fetch_add (&u->next, 1);
      if (k >= u->ntodo || atomic_load (&u->failed))
        break;
      const fct_entry_t *e = &u->ents[u->todo[k]];
      char path[FCT_PATH_MAX];
      bool was = false;
      fct_err_t e2;
      fct_err_clear (&e2);
      if (entry_path (u->A, e, path, sizeof path, &e2) != 0
          || fct_farmlink_put_file (s->link, path, e->sha, &was, &e2) != 0)
        {
          pthread_mutex_lock (&u->mu);
          if (!atomic_exchange (&u->failed, true))
            u->err = e2;
          pthread_mutex_unlock (&u->mu);
          break;
        }
      pthread_mutex_lock (&u->mu);
      if (was)
        u->A->st->blobs_present++;
      else
        {
          u->A->st->blobs_uploaded++;
          u->A->st->bytes_uploaded += e->size;
        }
      pthread_mutex_unlock (&u->mu);
    }
  return NULL;
}

static int
upload (agent_t *A, const fct_entry_t *ents, const size_t *todo, size_t ntodo, fct_err_t *err)
{
  int streams = A->streams < (int)ntodo ? A->streams : (int)ntodo;
  for (int i = 1; i < streams; i++)
    if (!A->up[i] && fct_farmlink_new (&A->lo, &A->up[i], err) != 0)
      return -1;
  upload_t u = { .A = A, .ents = ents, .todo = todo, .ntodo = ntodo };
  pthread_mutex_init (&u.mu, NULL);
  fct_err_clear (&u.err);
  upload_stream_t s[FCT_AGENT_MAX_STREAMS];
  pthread_t th[FCT_AGENT_MAX_STREAMS];
  bool started[FCT_AGENT_MAX_STREAMS] = { false };
  for (int i = 1; i < streams; i++)
    {
      s[i] = (upload_stream_t){ &u, A->up[i] };
      started[i] = pthread_create (&th[i], NULL, upload_main, &s[i]) == 0;
    }
  s[0] = (upload_stream_t){ &u, A->link };
  upload_main (&s[0]); /* this thread is stream 0; a stream that did not start leaves
                          its blobs to the others */
  for (int i = 1; i < streams; i++)
    if (started[i])
      pthread_join (th[i], NULL);
  pthread_mutex_destroy (&u.mu);
  if (atomic_load (&u.failed))
    {
      if (err)
        *err = u.err;
      return -1;
    }
  return 0;
}

static int
submit_tile (agent_t *A, const char *tile, fct_err_t *err)
{
  fct_entry_t *ents = calloc (FCT_PROTO_MANIFEST_MAX, sizeof *ents);
  uint8_t (*shas)[FCT_SHA_LEN] = calloc (FCT_PROTO_MANIFEST_MAX, FCT_SHA_LEN);
  uint8_t *present = calloc (FCT_PROTO_MANIFEST_MAX, 1);
  int rc = 0;
  size_t n = 0, count = 0;
  char job[FCT_PROTO_ID_MAX + 2], dir[FCT_PATH_MAX];
  if (!ents || !shas || !present)
    {
      rc = fct_err_set (err, FCT_ENOMEM, "no memory for a manifest");
      goto out;
    }
  if (snprintf (job, sizeof job, "%s.%s", A->painting, tile) > FCT_PROTO_ID_MAX
      || !fct_proto_valid_id (job, strlen (job)))
    {
      rc = fct_err_set (err, FCT_EINVAL, "tiles/%s: job id \"%s\" is too long or not an id", tile,
                        job);
      goto out;
    }
  /* Shared files first. */
  const char *shared[] = { "painting.json", "dome.lp", "dome.json", "truth/synth.json" };
  for (size_t i = 0; i < 4 && rc == 0; i++)
    {
      char path[FCT_PATH_MAX];
      if (fct_path_join (path, sizeof path, A->capture, shared[i], err) != 0)
        rc = -1;
      else if (i < 2 || fct_is_file (path))
        rc = digest (A, shared[i], &ents[n++], err);
    }
  char flat[FCT_PATH_MAX];
  size_t f0 = n, nflat = 0;
  if (rc == 0 && fct_path_join (flat, sizeof flat, A->capture, "flat", err) == 0
      && fct_is_dir (flat))
    rc = add_images (A, "flat", ents, &n, &nflat, err);
  snprintf (dir, sizeof dir, "tiles/%s", tile);
  if (rc == 0)
    rc = add_images (A, dir, ents, &n, &count, err);
  if (rc == 0 && count != A->lights)
    rc = fct_err_set (err, FCT_EFORMAT,
                      "%s/%s: %zu images but dome.lp has %zu lights; the tile "
                      "is incomplete",
                      A->capture, dir, count, A->lights);
  memo_sync (A);
  /* One model file instead of the flats (facture/agent.h). */
  model_t *model = NULL;
  if (rc == 0 && nflat == A->lights && nflat > 0 && !A->no_flat && !A->o->no_flat_model)
    rc = flat_model (A, ents[f0 + nflat].name, ents + f0, nflat, &model, err);
  if (rc == 0 && model && model->ok)
    {
      ents[f0] = model->entry;
      memmove (ents + f0 + 1, ents + f0 + nflat, (n - f0 - nflat) * sizeof *ents);
      n -= nflat - 1;
    }
  if (rc != 0)
    goto out;
  if (!A->declared && declare (A, err) != 0)
    {
      rc = -1;
      goto out;
    }
  for (size_t i = 0; i < n; i++)
    memcpy (shas[i], ents[i].sha, FCT_SHA_LEN);
  if (fct_farmlink_have (A->link, (const uint8_t (*)[FCT_SHA_LEN])shas, n, present, err) != 0)
    {
      rc = -1;
      goto out;
    }
  /* The blobs to send: not present, each digest once (two identical files
   * are one blob). */
  size_t *todo = calloc (n ? n : 1, sizeof *todo), ntodo = 0;
  if (!todo)
    {
      rc = fct_err_set (err, FCT_ENOMEM, "out of memory");
      goto out;
    }
  for (size_t i = 0; i < n; i++)
    {
      bool dup = false;
      for (size_t k = 0; k < i && !dup; k++)
        dup = memcmp (shas[k], shas[i], FCT_SHA_LEN) == 0 && !present[k];
      if (present[i])
        A->st->blobs_present++;
      else if (!dup)
        todo[ntodo++] = i;
    }
  rc = upload (A, ents, todo, ntodo, err);
  free (todo);
  if (rc != 0)
    goto out;
  fct_msg_t m, r;
  fct_msg_init (&m, FCT_CMD_SUBMIT);
  snprintf (m.job, sizeof m.job, "%s", job);
  snprintf (m.kind, sizeof m.kind, "fit_tile");
  if (A->o->collection)
    snprintf (m.collection, sizeof m.collection, "%s", A->o->collection);
  snprintf (m.painting, sizeof m.painting, "%s", A->painting);
  snprintf (m.tile, sizeof m.tile, "%s", tile);
  const char *params = A->o->params_json ? A->o->params_json : "{}";
  if (model && model->ok && A->params_model)
    params = A->params_model; /* read_params */
  m.json = params;
  m.json_len = strlen (m.json);
  m.entries = ents;
  m.nentries = n;
  A->st->tiles_submitted++;
  if (fct_farmlink_request (A->link, &m, &r, err) != 0)
    {
      fct_log (A->log, FCT_LOG_WARN, "SUBMIT job=%s status=none (%s)", job, err->msg);
      rc = -1;
      goto out;
    }
  fct_log (A->log, FCT_LOG_INFO, "SUBMIT job=%s status=%u files=%zu%s%s", job, (unsigned)r.status,
           n, r.text[0] ? " note=" : "", r.text);
  if (r.status == 201)
    A->st->tiles_new++;
  else if (r.status == 208)
    A->st->tiles_already++;
  else
    rc = fct_err_set (err,
                      r.status == 409   ? FCT_EINVAL
                      : r.status == 503 ? FCT_EBUSY /* its journal failed: retried, as silence is */
                                        : FCT_EPROTO,
                      "SUBMIT %s: the coordinator answered %u: %s", job, (unsigned)r.status,
                      r.text);
  fct_msg_clear (&r);
out:
  free (ents);
  free (shas);
  free (present);
  return rc;
}

static int
agent_open (agent_t *A, const char *capture, const fct_agent_opts_t *o, fct_agent_stats_t *st,
            fct_err_t *err)
{
  memset (A, 0, sizeof *A);
  memset (st, 0, sizeof *st);
  A->o = o;
  A->log = o->log;
  A->capture = capture;
  A->st = st;
  if (!fct_is_dir (capture))
    return fct_err_set (err, FCT_ENOENT, "%s: not a folder", capture);
  if (o->key_path)
    {
      fct_curve_keypair_t srv;
      if (!o->server_key_path)
        return fct_err_set (err, FCT_EINVAL, "--key needs --server-key (the coordinator's .pub)");
      if (fct_curve_keypair_load (o->key_path, &A->kp, err) != 0
          || fct_curve_keypair_load (o->server_key_path, &srv, err) != 0)
        return -1;
      memcpy (A->server_pub, srv.public_z85, sizeof A->server_pub);
      A->curve = true;
    }
  A->ctx = o->zmq_ctx;
  if (!A->ctx)
    {
      A->ctx = zmq_ctx_new ();
      A->own_ctx = true;
    }
  fct_farmlink_opts_t lo = { 0 };
  lo.zmq_ctx = A->ctx;
  lo.endpoint = o->endpoint;
  lo.keypair = A->curve ? &A->kp : NULL;
  lo.server_public = A->server_pub;
  lo.timeout_ms = o->timeout_ms > 0 ? o->timeout_ms : 5000;
  lo.tries = o->tries > 0 ? o->tries : 12;
  if (fct_farmlink_new (&lo, &A->link, err) != 0)
    return -1;
  A->lo = lo;
  A->streams = o->upload_streams > 0 ? o->upload_streams : FCT_AGENT_STREAMS;
  if (A->streams > FCT_AGENT_MAX_STREAMS)
    return fct_err_set (err, FCT_EINVAL, "upload streams %d: at most %d", A->streams,
                        FCT_AGENT_MAX_STREAMS);
  memo_open (A);
  return read_params (A, err);
}

static void
agent_close (agent_t *A)
{
  for (int i = 1; i < FCT_AGENT_MAX_STREAMS; i++)
    fct_farmlink_destroy (&A->up[i]);
  fct_farmlink_destroy (&A->link);
  if (A->own_ctx && A->ctx)
    zmq_ctx_term (A->ctx);
  if (A->memo_out)
    fclose (A->memo_out);
  for (size_t i = 0; i < A->nmemo; i++)
    free (A->memo[i].path);
  free (A->memo);
  free (A->painting_json);
  free (A->params_model);
}

int
fct_agent_import (const char *capture, const fct_agent_opts_t *o, fct_agent_stats_t *st,
                  fct_err_t *err)
{
  agent_t A;
  if (agent_open (&A, capture, o, st, err) != 0 || load_capture (&A, err) != 0)
    {
      agent_close (&A);
      return -1;
    }
  char tiles[FCT_PATH_MAX];
  char **names = NULL;
  size_t nt = 0;
  if (fct_path_join (tiles, sizeof tiles, capture, "tiles", err) != 0
      || fct_list_dirs (tiles, &names, &nt, err) != 0)
    {
      agent_close (&A);
      return -1;
    }
  if (A.tiles_expected == 0)
    A.tiles_expected = nt;
  int rc = 0;
  for (size_t i = 0; i < nt; i++)
    {
      st->tiles_seen++;
      fct_err_t e;
      fct_err_clear (&e);
      if (submit_tile (&A, names[i], &e) != 0)
        {
          st->tiles_failed++;
          fct_log (A.log, FCT_LOG_ERROR, "tile %s: %s", names[i], e.msg);
          if (rc == 0)
            {
              *err = e;
              rc = -1;
            }
          /* Without the coordinator no other tile can go either. */
          if (e.code == FCT_ECONN)
            break;
        }
    }
  fct_strv_free (&names, nt);
  fct_log (A.log, FCT_LOG_INFO,
           "import %s: %zu tiles, %zu new, %zu already stored, %zu failed; "
           "%zu blobs uploaded (%.1f MB), %zu already stored",
           capture, st->tiles_seen, st->tiles_new, st->tiles_already, st->tiles_failed,
           st->blobs_uploaded, st->bytes_uploaded / 1e6, st->blobs_present);
  agent_close (&A);
  return rc;
}

/* --- watch --- */

typedef struct
{
  char name[FCT_PROTO_ID_MAX + 1];
  uint64_t sig_size;
  int64_t sig_mtime;
  size_t sig_count;
  int64_t stable_since;
  bool submitted;
} wtile_t;

/* Count, total size and newest mtime of the images in dir. */
static void
signature (const char *dir, size_t *count, uint64_t *size, int64_t *mtime)
{
  *count = 0;
  *size = 0;
  *mtime = 0;
  char **files = NULL;
  size_t nf = 0;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_list_files (dir, IMAGE_EXTS, &files, &nf, &err) != 0)
    return;
  for (size_t i = 0; i < nf; i++)
    {
      char path[FCT_PATH_MAX];
      snprintf (path, sizeof path, "%.3800s/%s", dir, files[i]);
      struct stat st;
      if (stat (path, &st) != 0)
        continue;
      (*count)++;
      *size += (uint64_t)st.st_size;
      int64_t m = (int64_t)st.st_mtim.tv_sec * 1000000000 + st.st_mtim.tv_nsec;
      if (m > *mtime)
        *mtime = m;
    }
  fct_strv_free (&files, nf);
}

int
fct_agent_watch (const char *capture, const fct_agent_opts_t *o, fct_agent_stats_t *st,
                 fct_err_t *err)
{
  agent_t A;
  if (agent_open (&A, capture, o, st, err) != 0)
    {
      agent_close (&A);
      return -1;
    }
  int stable_ms = o->stable_ms > 0 ? o->stable_ms : 2000;
  int poll_ms = o->poll_ms > 0 ? o->poll_ms : 500;
  wtile_t *tiles = NULL;
  size_t nt = 0, cap = 0;
  bool loaded = false;
  int64_t last_change = mono_ms ();
  int rc = 0;
  fct_log (A.log, FCT_LOG_INFO,
           "watching %s (a tile is submitted once it has one image per "
           "light, unchanged for %d ms)",
           capture, stable_ms);
  for (;;)
    {
      struct pollfd pfd = { o->stop_fd, POLLIN, 0 };
      if (o->stop_fd >= 0 && poll (&pfd, 1, poll_ms) > 0)
        break;
      if (o->stop_fd < 0)
        {
          struct timespec ts = { poll_ms / 1000, (long)(poll_ms % 1000) * 1000000L };
          nanosleep (&ts, NULL);
        }
      int64_t now = mono_ms ();
      if (!loaded)
        {
          fct_err_t e;
          fct_err_clear (&e);
          if (load_capture (&A, &e) != 0)
            {
              if (e.code != FCT_ENOENT)
                fct_log (A.log, FCT_LOG_DEBUG, "not yet a capture: %s", e.msg);
              continue;
            }
          loaded = true;
          last_change = now;
        }
      char tdir[FCT_PATH_MAX];
      snprintf (tdir, sizeof tdir, "%.4000s/tiles", capture);
      char **names = NULL;
      size_t nn = 0;
      fct_err_t e;
      fct_err_clear (&e);
      if (fct_is_dir (tdir) && fct_list_dirs (tdir, &names, &nn, &e) == 0)
        {
          for (size_t i = 0; i < nn; i++)
            {
              wtile_t *t = NULL;
              for (size_t k = 0; k < nt && !t; k++)
                if (strcmp (tiles[k].name, names[i]) == 0)
                  t = &tiles[k];
              if (!t)
                {
                  if (nt == AGENT_TILES_MAX || !fct_proto_valid_id (names[i], strlen (names[i])))
                    continue;
                  if (nt == cap)
                    {
                      size_t ncap = cap ? cap * 2 : 64;
                      wtile_t *ntl = realloc (tiles, ncap * sizeof *ntl);
                      if (!ntl)
                        continue;
                      tiles = ntl;
                      cap = ncap;
                    }
                  t = &tiles[nt++];
                  memset (t, 0, sizeof *t);
                  snprintf (t->name, sizeof t->name, "%s", names[i]);
                  t->stable_since = now;
                  last_change = now;
                }
              if (t->submitted)
                continue;
              char dir[FCT_PATH_MAX];
              snprintf (dir, sizeof dir, "%.3900s/%s", tdir, t->name);
              size_t count;
              uint64_t size;
              int64_t mtime;
              signature (dir, &count, &size, &mtime);
              if (count != t->sig_count || size != t->sig_size || mtime != t->sig_mtime)
                {
                  t->sig_count = count;
                  t->sig_size = size;
                  t->sig_mtime = mtime;
                  t->stable_since = now;
                  last_change = now;
                  continue;
                }
              if (count != A.lights || now - t->stable_since < stable_ms)
                continue;
              st->tiles_seen++;
              fct_err_clear (&e);
              if (submit_tile (&A, t->name, &e) == 0)
                t->submitted = true;
              else
                {
                  fct_log (A.log, FCT_LOG_ERROR, "tile %s: %s; will retry", t->name, e.msg);
                  t->stable_since = now; /* retry after another stable period */
                  /* Retried: the coordinator away or busy, or a file or
                   * store that could not be read or written (it may be
                   * mid-copy, a disk may be freed); anything else stays. */
                  if (e.code != FCT_ECONN && e.code != FCT_EIO && e.code != FCT_EBUSY)
                    {
                      st->tiles_failed++;
                      t->submitted = true; /* not retryable as it stands */
                    }
                }
              last_change = now;
            }
          fct_strv_free (&names, nn);
        }
      bool all = nt > 0;
      for (size_t k = 0; k < nt; k++)
        all = all && tiles[k].submitted;
      if (o->idle_exit_ms > 0 && all && now - last_change >= o->idle_exit_ms)
        break;
    }
  free (tiles);
  fct_log (A.log, FCT_LOG_INFO, "watch %s: %zu tiles submitted (%zu new, %zu already), %zu failed",
           capture, st->tiles_submitted, st->tiles_new, st->tiles_already, st->tiles_failed);
  if (st->tiles_failed && rc == 0)
    rc = fct_err_set (err, FCT_EFORMAT, "%zu tile(s) could not be submitted; see the log",
                      st->tiles_failed);
  agent_close (&A);
  return rc;
}
