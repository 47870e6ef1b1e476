/* daemon_job.c: one job of the worker, in its own thread.
 *
 * Phases (permille in HEARTBEAT shows them): inputs fetched into the blob
 * cache and linked into SCRATCH/in/<name> (0-300); the kind run (300-900);
 * every file of SCRATCH/out uploaded and listed in the RESULT manifest
 * (900-1000).  The scratch tree mirrors the capture folder (docs/protocol.md
 * §7), so fct_fit_tile (SCRATCH/in/tiles/<tile>, ...) finds ../../dome.lp
 * and ../../flat exactly as `facture fit` does on the capture itself.
 *
 * Blob transfers go through a farm link of the thread's own
 * (facture/blobclient.h): a transfer that fails for want of the
 * coordinator is retried on a fresh socket with back-off (0.25 s doubling
 * to 4 s, 8 tries, about 16 s plus the 5 s timeouts), which rides over a
 * coordinator restart; other errors (a blob missing from the store, a hash
 * mismatch) fail the attempt with their message.
 *
 * Error messages that name scratch files are rewritten relative to the
 * capture ("tiles/r00_c01/img_042.jpg: ..."), so a held job's reason reads
 * the same as `facture fit` would have said on the capture.
 */
#include <errno.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>
#include <zmq.h>

#include "daemon_internal.h"
#include "facture/fit.h"
#include "facture/flatfield.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/json.h"
#include "facture/rti_fit.h"
#include "facture/sha256.h"

#define BLOB_TRIES 8
#define BLOB_TIMEOUT_MS 5000

void
fct_wd_code (fct_code_t code, char out[FCT_PROTO_KIND_MAX + 1])
{
  snprintf (out, FCT_PROTO_KIND_MAX + 1, "%s", fct_code_name (code));
  for (char *p = out; *p; p++)
    if (*p == '-')
      *p = '_';
}

void
fct_wd_job_free (wjob_t *j)
{
  if (!j)
    return;
  free (j->params);
  free (j->inputs);
  free (j->report);
  free (j->outputs);
  free (j);
}

static double
now_s (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void
sleep_ms (int ms)
{
  struct timespec ts = { ms / 1000, (long)(ms % 1000) * 1000000L };
  while (nanosleep (&ts, &ts) != 0 && errno == EINTR)
    ;
}

/* A farm link of the job's own (it reconnects by itself, and stops
 * retrying when the job is handed back). */
static int
open_link (wjob_t *j, fct_farmlink_t **link, fct_err_t *err)
{
  fct_wd_t *wd = j->wd;
  fct_farmlink_opts_t lo = { 0 };
  lo.zmq_ctx = wd->ctx;
  lo.endpoint = wd->o.endpoint;
  lo.keypair = wd->curve ? &wd->kp : NULL;
  lo.server_public = wd->server_pub;
  lo.timeout_ms = BLOB_TIMEOUT_MS;
  lo.tries = BLOB_TRIES;
  lo.cancel = &j->cancel;
  lo.chunk_max = atomic_load (&wd->chunk_max);
  lo.window = atomic_load (&wd->window);
  lo.no_fsync = true; /* into the blob cache, which checks itself after a crash */
  return fct_farmlink_new (&lo, link, err);
}

/* --- transfers on several links at once --- */

/* A job's transfers (its missing inputs, its outputs) run on
 * --transfer-streams links at once, each taking the next item: one blob's
 * round trips and, for an upload, the coordinator's fsync before its last
 * PUT_ACK are waited out while the other streams move theirs (the
 * coordinator syncs several at once, coordinator.md sync_threads).  The
 * first failure stops the others and is the job's error. */
typedef int (*stream_fn) (wjob_t *j, fct_farmlink_t *link, size_t i, void *ctx, fct_err_t *err);

typedef struct
{
  wjob_t *j;
  fct_farmlink_t *link;
  size_t n;
  stream_fn fn;
  void *ctx;
  const char *what;
  _Atomic size_t *next;
  _Atomic int *stop; /* set by the first stream that fails */
  int rc;
  fct_err_t err;
} stream_t;

static void *
stream_main (void *arg)
{
  stream_t *u = arg;
  while (u->rc == 0 && !atomic_load (u->stop))
    {
      if (atomic_load (&u->j->cancel))
        {
          u->rc = fct_err_set (&u->err, FCT_ECANCELED, "job handed back while %s", u->what);
          break;
        }
      size_t i = atomic_fetch_add (u->next, 1);
      if (i >= u->n)
        break;
      u->rc = u->fn (u->j, u->link, i, u->ctx, &u->err);
    }
  if (u->rc != 0)
    atomic_store (u->stop, 1);
  return NULL;
}

/* fn (j, link, i, ctx) for i in [0, n): stream 0 in this thread on the
 * job's link, the others on links and threads of their own (fewer
 * streams when those cannot be made). */
static int
run_streams (wjob_t *j, fct_farmlink_t *link, size_t n, stream_fn fn, void *ctx, const char *what,
             fct_err_t *err)
{
  _Atomic size_t next = 0;
  _Atomic int stop = 0;
  stream_t u[FCT_DAEMON_MAX_STREAMS];
  pthread_t th[FCT_DAEMON_MAX_STREAMS];
  bool started[FCT_DAEMON_MAX_STREAMS] = { false };
  size_t streams = (size_t)j->wd->o.transfer_streams;
  if (streams > n)
    streams = n;
  for (size_t i = 0; i < streams || i == 0; i++)
    {
      u[i] = (stream_t){
        .j = j, .n = n, .fn = fn, .ctx = ctx, .what = what, .next = &next, .stop = &stop
      };
      fct_err_clear (&u[i].err);
    }
  u[0].link = link;
  for (size_t i = 1; i < streams; i++)
    {
      fct_err_t e;
      fct_err_clear (&e);
      if (open_link (j, &u[i].link, &e) != 0)
        break;
      if (pthread_create (&th[i], NULL, stream_main, &u[i]) != 0)
        {
          fct_farmlink_destroy (&u[i].link);
          break;
        }
      started[i] = true;
    }
  stream_main (&u[0]);
  int rc = u[0].rc;
  if (rc != 0)
    *err = u[0].err;
  for (size_t i = 1; i < streams; i++)
    if (started[i])
      {
        pthread_join (th[i], NULL);
        if (u[i].rc != 0 && rc == 0)
          {
            rc = u[i].rc;
            *err = u[i].err;
          }
        fct_farmlink_destroy (&u[i].link);
      }
  return rc;
}

/* --- phases --- */

/* What the fetch's streams share. */
typedef struct
{
  const uint8_t (*pins)[FCT_SHA_LEN]; /* every input's digest: kept from eviction */
  const char *dl;                     /* scratch/dl: downloads in progress */
  const size_t *todo;                 /* the inputs to download, by index */
  size_t ntodo;
  _Atomic size_t done; /* downloads finished: the job's progress */
} fetch_t;

/* Downloads input e into the blob cache (checked against its digest by
 * the download, moved in whole). */
static int
fetch_blob (wjob_t *j, fct_farmlink_t *link, const fct_entry_t *e, const fetch_t *f, fct_err_t *err)
{
  fct_wd_t *wd = j->wd;
  char cpath[FCT_PATH_MAX], tmp[FCT_PATH_MAX], hex[2 * FCT_SHA_LEN + 1];
  if (fct_blobcache_path (wd->cache, e->sha, cpath, sizeof cpath, err) != 0)
    return -1;
  fct_proto_hex (e->sha, hex);
  snprintf (tmp, sizeof tmp, "%.4000s/%s", f->dl, hex);
  if (fct_farmlink_get_file (link, e->sha, e->size, tmp, err) != 0)
    {
      fct_err_prefix (err, "input %s", e->name);
      return -1;
    }
  /* Same file system: the cache sees the blob appear whole. */
  if (rename (tmp, cpath) != 0)
    return fct_err_errno (err, errno, "%s: move into the blob cache", cpath);
  return fct_blobcache_added (wd->cache, e->sha, e->size, f->pins, j->ninputs, err);
}

/* Download k of the fetch, and the job's progress (up to 290 of 1000). */
static int
fetch_one (wjob_t *j, fct_farmlink_t *link, size_t k, void *ctx, fct_err_t *err)
{
  fetch_t *f = ctx;
  if (fetch_blob (j, link, &j->inputs[f->todo[k]], f, err) != 0)
    return -1;
  atomic_store (&j->permille, (unsigned)(290 * (atomic_fetch_add (&f->done, 1) + 1) / f->ntodo));
  return 0;
}

/* Before the downloads: cached blobs evicted while the work folder's disk
 * would keep less than --disk-free-mb after them; a warning when even that
 * is not enough (the job may then fail for want of space, and says so). */
static void
make_room (wjob_t *j, const size_t *todo, size_t ntodo, const uint8_t (*pins)[FCT_SHA_LEN])
{
  fct_wd_t *wd = j->wd;
  uint64_t need = 0, avail = 0;
  for (size_t k = 0; k < ntodo; k++)
    need += j->inputs[todo[k]].size;
  size_t evicted
      = fct_blobcache_make_room (wd->cache, need, wd->o.disk_free, pins, j->ninputs, &avail);
  if (evicted)
    fct_log (wd->log, FCT_LOG_INFO,
             "job %s: %zu cached blob(s) evicted to keep %llu MB free on the disk of %s (%llu MB "
             "available, %llu MB to fetch)",
             j->job, evicted, (unsigned long long)(wd->o.disk_free >> 20), wd->work,
             (unsigned long long)(avail >> 20), (unsigned long long)(need >> 20));
  if (avail != UINT64_MAX && avail < need + wd->o.disk_free)
    fct_log (wd->log, FCT_LOG_WARN,
             "job %s: %llu MB available on the disk of %s, its inputs need %llu MB and %llu MB "
             "are to stay free: it may fail for want of space (free some, or lower "
             "--disk-free-mb)",
             j->job, (unsigned long long)(avail >> 20), wd->work, (unsigned long long)(need >> 20),
             (unsigned long long)(wd->o.disk_free >> 20));
}

/* The inputs not in the cache are downloaded on the job's streams (each
 * digest once), then every input is linked into scratch/in/ with its
 * name; one evicted meanwhile by another job is fetched again here. */
static int
fetch_inputs (wjob_t *j, fct_farmlink_t *link, fct_err_t *err)
{
  fct_wd_t *wd = j->wd;
  if (!j->ninputs)
    return 0;
  uint8_t (*pins)[FCT_SHA_LEN] = calloc (j->ninputs, FCT_SHA_LEN);
  size_t *todo = calloc (j->ninputs, sizeof *todo), ntodo = 0;
  if (!pins || !todo)
    {
      free (pins);
      free (todo);
      return fct_err_set (err, FCT_ENOMEM, "no memory for %zu input names", j->ninputs);
    }
  for (size_t i = 0; i < j->ninputs; i++)
    memcpy (pins[i], j->inputs[i].sha, FCT_SHA_LEN);
  char dl[FCT_PATH_MAX], dest[FCT_PATH_MAX];
  snprintf (dl, sizeof dl, "%.4000s/dl", j->scratch);
  fetch_t f = { .pins = (const uint8_t (*)[FCT_SHA_LEN])pins, .dl = dl, .todo = todo };
  int rc = fct_mkdir_p (dl, err);
  for (size_t i = 0; i < j->ninputs && rc == 0; i++)
    {
      bool seen = false; /* the same digest twice: one download */
      for (size_t k = 0; k < ntodo && !seen; k++)
        seen = memcmp (pins[todo[k]], pins[i], FCT_SHA_LEN) == 0;
      if (!seen && !fct_blobcache_lookup (wd->cache, pins[i]))
        todo[ntodo++] = i;
    }
  f.ntodo = ntodo;
  if (rc == 0 && wd->o.disk_free && ntodo)
    make_room (j, todo, ntodo, (const uint8_t (*)[FCT_SHA_LEN])pins);
  if (rc == 0)
    rc = run_streams (j, link, ntodo, fetch_one, &f, "fetching inputs", err);
  for (size_t i = 0; i < j->ninputs && rc == 0; i++)
    {
      const fct_entry_t *e = &j->inputs[i];
      if (atomic_load (&j->cancel))
        {
          rc = fct_err_set (err, FCT_ECANCELED, "job handed back while fetching inputs");
          break;
        }
      if (!fct_blobcache_lookup (wd->cache, e->sha) && fetch_blob (j, link, e, &f, err) != 0)
        rc = -1;
      else if (snprintf (dest, sizeof dest, "%.3800s/in/%s", j->scratch, e->name)
               >= (int)sizeof dest)
        rc = fct_err_set (err, FCT_ERANGE, "%s: scratch path too long", e->name);
      else if (fct_blobcache_materialize (wd->cache, e->sha, dest, err) != 0)
        rc = -1;
    }
  if (rc == 0)
    atomic_store (&j->permille, 300);
  free (pins);
  free (todo);
  return rc;
}

static int
parse_params (wjob_t *j, fct_json_t **root, fct_err_t *err)
{
  *root = NULL;
  const char *text = j->params_len ? j->params : "{}";
  size_t len = j->params_len ? j->params_len : 2;
  if (fct_json_parse (text, len, NULL, "JOB.params", root, err) != 0)
    return -1;
  if (fct_json_type (*root) != FCT_JSON_OBJECT)
    {
      fct_json_free (root);
      return fct_err_set (err, FCT_EINVAL, "JOB.params: must be a JSON object");
    }
  return 0;
}

/* Whether j is the first (smallest seq) of the jobs waiting for a slot. */
static bool
first_waiting (const fct_wd_t *wd, const wjob_t *j)
{
  for (size_t i = 0; i < wd->nwaiting; i++)
    if (wd->waiting[i] < j->seq)
      return false;
  return true;
}

/* Takes one of the worker's compute slots, waiting while the others'
 * fits hold them all (a prefetched job has its inputs by then) or a job
 * that arrived earlier waits for one too; a job handed back or aborted
 * meanwhile stops waiting (FCT_ECANCELED). */
static int
compute_acquire (wjob_t *j, fct_err_t *err)
{
  fct_wd_t *wd = j->wd;
  pthread_mutex_lock (&wd->compute_mu);
  if (wd->compute_free == 0)
    fct_log (wd->log, FCT_LOG_INFO, "job %s: inputs fetched, waiting for a compute slot", j->job);
  /* At most slots + prefetch jobs run, each waits once: room for all
   * (a superseded attempt winding down may add one; past the room a job
   * waits unordered). */
  const size_t room = sizeof wd->waiting / sizeof wd->waiting[0];
  if (wd->nwaiting < room)
    wd->waiting[wd->nwaiting++] = j->seq;
  while ((wd->compute_free == 0 || !first_waiting (wd, j)) && !atomic_load (&j->cancel))
    {
      struct timespec ts;
      clock_gettime (CLOCK_REALTIME, &ts);
      ts.tv_nsec += 100 * 1000000L; /* the cancel flag is polled every 0.1 s */
      if (ts.tv_nsec >= 1000000000L)
        {
          ts.tv_sec++;
          ts.tv_nsec -= 1000000000L;
        }
      (void)pthread_cond_timedwait (&wd->compute_cv, &wd->compute_mu, &ts);
    }
  bool got = wd->compute_free > 0 && !atomic_load (&j->cancel);
  if (got)
    {
      wd->compute_free--;
      j->computing = true; /* from here on a RECALL leaves the job alone */
    }
  for (size_t i = 0; i < wd->nwaiting; i++)
    if (wd->waiting[i] == j->seq)
      {
        wd->waiting[i] = wd->waiting[--wd->nwaiting];
        break;
      }
  pthread_cond_broadcast (&wd->compute_cv); /* the next in line */
  pthread_mutex_unlock (&wd->compute_mu);
  return got ? 0 : fct_err_set (err, FCT_ECANCELED, "job handed back while waiting for a slot");
}

static void
compute_release (fct_wd_t *wd)
{
  pthread_mutex_lock (&wd->compute_mu);
  wd->compute_free++;
  pthread_cond_broadcast (&wd->compute_cv); /* the first in line takes it */
  pthread_mutex_unlock (&wd->compute_mu);
}

static int
run_noop (wjob_t *j, fct_err_t *err)
{
  fct_json_t *root;
  if (parse_params (j, &root, err) != 0)
    return -1;
  double ms = fct_json_number (fct_json_get (root, "sleep_ms"), 0);
  const char *fail = fct_json_string (fct_json_get (root, "fail"), NULL);
  int rc = 0;
  if (!(ms >= 0 && ms <= 60000))
    rc = fct_err_set (err, FCT_EINVAL, "JOB.params: sleep_ms must be 0..60000");
  /* A noop stands in for a computing job: it takes a compute slot too. */
  bool slot = rc == 0 && (rc = compute_acquire (j, err)) == 0;
  for (int waited = 0; rc == 0 && waited < (int)ms; waited += 10)
    {
      if (atomic_load (&j->cancel))
        rc = fct_err_set (err, FCT_ECANCELED, "noop handed back");
      else
        sleep_ms ((int)ms - waited < 10 ? (int)ms - waited : 10);
      atomic_store (&j->permille, (unsigned)(300 + 600 * waited / (ms > 0 ? ms : 1)));
    }
  if (slot)
    compute_release (j->wd);
  if (rc == 0 && fail)
    rc = fct_err_set (err, FCT_EINVAL, "%s", fail);
  fct_json_free (&root);
  return rc;
}

/* The fit options of docs/fit.md from JOB.params; unknown members are
 * refused so that a typo does not silently run the default. */
static int
fit_options (wjob_t *j, fct_fit_opts_t *o, bool *rti, fct_err_t *err)
{
  fct_json_t *root;
  if (parse_params (j, &root, err) != 0)
    return -1;
  int rc = 0;
  for (size_t i = 0; i < fct_json_len (root) && rc == 0; i++)
    {
      const char *k = fct_json_key_at (root, i);
      const fct_json_t *v = fct_json_at (root, i);
      fct_json_type_t t = fct_json_type (v);
      if (strcmp (k, "method") == 0 && t == FCT_JSON_STRING)
        {
          const char *s = fct_json_string (v, "");
          if (strcmp (s, "robust") == 0)
            o->method = FCT_FIT_ROBUST;
          else if (strcmp (s, "lsq") == 0)
            o->method = FCT_FIT_LSQ;
          else
            rc = fct_err_set (err, FCT_EINVAL, "JOB.params.method: \"%s\" is not robust or lsq", s);
        }
      else if (strcmp (k, "input") == 0 && t == FCT_JSON_STRING)
        {
          const char *s = fct_json_string (v, "");
          if (fct_input_color_parse (s, &o->input) != 0)
            rc = fct_err_set (err, FCT_EINVAL,
                              "JOB.params.input: \"%s\" is not auto, srgb or "
                              "linear",
                              s);
        }
      else if (strcmp (k, "flatten") == 0 && t == FCT_JSON_NUMBER)
        {
          double n = fct_json_number (v, -1);
          if (!(n >= 0 && n <= 4096 && n == (int)n))
            rc = fct_err_set (err, FCT_EINVAL, "JOB.params.flatten: must be an integer 0..4096");
          else
            o->flatten = (int)n;
        }
      else if (strcmp (k, "flat_model") == 0 && t == FCT_JSON_BOOL)
        {
          /* Set by the capture agent when it lists the model instead of
           * the flats: the model must be there (it is used by
           * run_fit). */
          bool listed = false;
          for (size_t e = 0; e < j->ninputs && !listed; e++)
            listed = strcmp (j->inputs[e].name, FCT_FLAT_MODEL_NAME) == 0;
          if (fct_json_bool (v, false) && !listed)
            rc = fct_err_set (err, FCT_EINVAL,
                              "JOB.params.flat_model is true but the inputs list no %s; "
                              "import the capture again",
                              FCT_FLAT_MODEL_NAME);
        }
      else if (strcmp (k, "no_flat") == 0 && t == FCT_JSON_BOOL)
        o->no_flat = fct_json_bool (v, false);
      else if (strcmp (k, "rti") == 0 && t == FCT_JSON_BOOL)
        *rti = fct_json_bool (v, false); /* `facture fit --rti`, default RTI options */
      else if (strcmp (k, "per_pixel") == 0 && t == FCT_JSON_BOOL)
        o->per_pixel = fct_json_bool (v, false);
      else if (strcmp (k, "dpi") == 0 && t == FCT_JSON_NUMBER)
        {
          double d = fct_json_number (v, -1);
          if (!(d > 0 && d < 1e6))
            rc = fct_err_set (err, FCT_EINVAL, "JOB.params.dpi: must be > 0");
          else
            o->dpi = d;
        }
      else if (strcmp (k, "white") == 0 && t == FCT_JSON_NUMBER)
        {
          double d = fct_json_number (v, -1);
          if (!(d >= 1e-3 && d <= 1.0))
            rc = fct_err_set (err, FCT_EINVAL, "JOB.params.white: must be 0.001..1");
          else
            o->white = d;
        }
      else if (strcmp (k, "spec_black") == 0 && t == FCT_JSON_NUMBER)
        {
          double d = fct_json_number (v, -1);
          if (!(d >= 0.01 && d <= 0.99))
            rc = fct_err_set (err, FCT_EINVAL, "JOB.params.spec_black: must be 0.01..0.99");
          else
            o->spec_black = d;
        }
      else
        rc = fct_err_set (err, FCT_EINVAL,
                          "JOB.params: member \"%s\" is unknown or of the wrong "
                          "type (docs/fit.md lists the options)",
                          k);
    }
  fct_json_free (&root);
  return rc;
}

/* The fit in a thread of its own whose nice value is raised by `nice`
 * first: on Linux the nice value belongs to a thread, and the threads it
 * creates (the fit's pool, its map writer) inherit it, while the job
 * thread that fetched the inputs and uploads the results, the socket loop
 * and libzmq's I/O thread keep theirs.  So on a machine whose cores are
 * all computing, a heartbeat, a transfer, a coordinator on the same
 * machine or the lab PC's user is served before the fit. */
typedef struct
{
  const char *tile_dir, *out_dir;
  const fct_fit_opts_t *o;
  int nice, rc;
  fct_err_t err;
} fit_thread_t;

static void *
fit_thread (void *arg)
{
  fit_thread_t *t = arg;
  if (t->nice > 0)
    {
      id_t tid = (id_t)syscall (SYS_gettid);
      errno = 0;
      int cur = getpriority (PRIO_PROCESS, tid);
      if (cur != -1 || errno == 0)
        (void)setpriority (PRIO_PROCESS, tid, cur + t->nice > 19 ? 19 : cur + t->nice);
    }
  t->rc = fct_fit_tile (t->tile_dir, t->out_dir, t->o, &t->err);
  return NULL;
}

/* fct_fit_tile at the worker's nice (in this thread when none is asked or
 * no thread can be made). */
static int
fit_niced (wjob_t *j, const char *tile_dir, const char *out_dir, const fct_fit_opts_t *o,
           fct_err_t *err)
{
  fit_thread_t t = { .tile_dir = tile_dir, .out_dir = out_dir, .o = o, .nice = j->wd->o.nice };
  fct_err_clear (&t.err);
  pthread_attr_t attr;
  pthread_t th;
  bool started = false;
  if (t.nice > 0 && pthread_attr_init (&attr) == 0)
    {
      pthread_attr_setstacksize (&attr, FCT_WD_JOB_STACK);
      started = pthread_create (&th, &attr, fit_thread, &t) == 0;
      pthread_attr_destroy (&attr);
    }
  if (!started)
    return fct_fit_tile (tile_dir, out_dir, o, err);
  pthread_join (th, NULL);
  if (t.rc != 0 && err)
    *err = t.err;
  return t.rc;
}

/* The job's flat-model.bin, if it lists one: the worker's kept model when
 * it is the same blob, else loaded from the scratch copy (and kept when no
 * other job holds the kept one).  *model NULL: no model among the inputs. */
static int
model_acquire (wjob_t *j, fct_flat_t **model, fct_err_t *err)
{
  *model = NULL;
  const fct_entry_t *e = NULL;
  for (size_t i = 0; i < j->ninputs && !e; i++)
    if (strcmp (j->inputs[i].name, FCT_FLAT_MODEL_NAME) == 0)
      e = &j->inputs[i];
  if (!e)
    return 0;
  fct_wd_t *wd = j->wd;
  pthread_mutex_lock (&wd->model_mu);
  if (wd->model && memcmp (wd->model_sha, e->sha, FCT_SHA_LEN) == 0)
    {
      wd->model_users++;
      *model = wd->model;
    }
  pthread_mutex_unlock (&wd->model_mu);
  if (*model)
    return 0;
  char path[FCT_PATH_MAX];
  snprintf (path, sizeof path, "%.3800s/in/%s", j->scratch, FCT_FLAT_MODEL_NAME);
  fct_flat_t *m = NULL;
  if (fct_flat_load (path, &m, err) != 0)
    return -1;
  pthread_mutex_lock (&wd->model_mu);
  if (wd->model_users == 0)
    {
      fct_flat_destroy (&wd->model);
      wd->model = m;
      memcpy (wd->model_sha, e->sha, FCT_SHA_LEN);
      wd->model_users = 1;
    }
  pthread_mutex_unlock (&wd->model_mu);
  *model = m; /* kept, or this job's own when another job holds the kept one */
  return 0;
}

static void
model_release (fct_wd_t *wd, fct_flat_t *model)
{
  if (!model)
    return;
  pthread_mutex_lock (&wd->model_mu);
  bool kept = model == wd->model;
  if (kept)
    wd->model_users--;
  pthread_mutex_unlock (&wd->model_mu);
  if (!kept)
    fct_flat_destroy (&model);
}

static int
run_fit (wjob_t *j, const char *out_dir, fct_err_t *err)
{
  if (!j->tile[0])
    return fct_err_set (err, FCT_EINVAL, "fit_tile job %s has no tile id", j->job);
  char tile_dir[FCT_PATH_MAX];
  snprintf (tile_dir, sizeof tile_dir, "%.3800s/in/tiles/%s", j->scratch, j->tile);
  if (!fct_is_dir (tile_dir))
    return fct_err_set (err, FCT_EINVAL,
                        "fit_tile job %s lists no tiles/%s/ inputs; resubmit "
                        "the capture",
                        j->job, j->tile);
  fct_fit_opts_t o;
  fct_fit_opts_default (&o);
  bool rti = false;
  if (fit_options (j, &o, &rti, err) != 0)
    return -1;
  o.threads = j->wd->threads_per_job;
  o.log = j->wd->log;
  /* The flat-field model is per capture, but each job has its own scratch
   * folder: keep the model in the worker's work folder, per painting, so
   * the 90 flats are decoded once per worker and not once per tile.  The
   * inputs are hard links into the blob cache, so their sizes and mtimes
   * (the model's key) are the same for every tile of a painting. */
  char flat_cache[FCT_PATH_MAX];
  snprintf (flat_cache, sizeof flat_cache, "%.3000s/flat-cache/%s.bin", j->wd->work, j->painting);
  o.flat_cache = flat_cache;
  /* A capture agent ships the model it built once for the capture in
   * place of the flats (facture/agent.h): then nothing is decoded here. */
  fct_flat_t *model = NULL;
  if (!o.no_flat && model_acquire (j, &model, err) != 0)
    return -1;
  o.flat_model = model;
  /* The outputs are uploaded, fsynced by the blob store before it answers
   * stored, and the scratch folder is removed: an fsync here would only
   * wait for a disk write of a copy nobody keeps. */
  o.scratch_outputs = true;
  atomic_store (&j->permille, 300);
  /* The same sink `facture fit --rti` adds, so the products match. */
  fct_rti_fit_t *rfit = NULL;
  if (rti)
    {
      fct_rti_fit_opts_t ro;
      fct_rti_fit_opts_default (&ro);
      if (fct_rti_fit_new (&ro, &rfit, err) != 0)
        {
          model_release (j->wd, model);
          return -1;
        }
      o.sinks[o.nsinks++] = fct_rti_fit_sink (rfit);
    }
  int rc = compute_acquire (j, err);
  if (rc == 0)
    {
      rc = fit_niced (j, tile_dir, out_dir, &o, err);
      compute_release (j->wd);
    }
  fct_rti_fit_destroy (&rfit);
  model_release (j->wd, model);
  return rc;
}

/* Lists every file under root/rel into the outputs manifest (names
 * relative to root; sizes and digests come with the upload). */
static int
list_outputs (wjob_t *j, const char *root, const char *rel, size_t *cap, fct_err_t *err)
{
  char dir[FCT_PATH_MAX];
  snprintf (dir, sizeof dir, "%.3000s%s%.1000s", root, rel[0] ? "/" : "", rel);
  char **files = NULL, **dirs = NULL;
  size_t nf = 0, nd = 0;
  if (fct_list_files (dir, NULL, &files, &nf, err) != 0)
    return -1;
  int rc = 0;
  for (size_t i = 0; i < nf && rc == 0; i++)
    {
      char name[FCT_PROTO_PATH_MAX + 2];
      if (snprintf (name, sizeof name, "%s%s%s", rel, rel[0] ? "/" : "", files[i])
              > FCT_PROTO_PATH_MAX
          || !fct_proto_valid_path (name, strlen (name)))
        {
          rc = fct_err_set (err, FCT_EINVAL, "output %s%s%s: not a valid manifest name", rel,
                            rel[0] ? "/" : "", files[i]);
          break;
        }
      if (j->noutputs == FCT_PROTO_MANIFEST_MAX)
        {
          rc = fct_err_set (err, FCT_ERANGE, "more than %d output files", FCT_PROTO_MANIFEST_MAX);
          break;
        }
      if (j->noutputs == *cap)
        {
          size_t ncap = *cap ? *cap * 2 : 32;
          fct_entry_t *ne = realloc (j->outputs, ncap * sizeof *ne);
          if (!ne)
            {
              rc = fct_err_set (err, FCT_ENOMEM, "no memory for the output manifest");
              break;
            }
          j->outputs = ne;
          *cap = ncap;
        }
      fct_entry_t *e = &j->outputs[j->noutputs++];
      memset (e, 0, sizeof *e);
      snprintf (e->name, sizeof e->name, "%s", name);
    }
  fct_strv_free (&files, nf);
  if (rc == 0 && fct_list_dirs (dir, &dirs, &nd, err) != 0)
    return -1;
  for (size_t i = 0; i < nd && rc == 0; i++)
    {
      char sub[1100];
      snprintf (sub, sizeof sub, "%s%s%.255s", rel, rel[0] ? "/" : "", dirs[i]);
      rc = list_outputs (j, root, sub, cap, err);
    }
  fct_strv_free (&dirs, nd);
  return rc;
}

/* Output i: its digest, then the upload. */
static int
upload_one (wjob_t *j, fct_farmlink_t *link, size_t i, void *ctx, fct_err_t *err)
{
  const char *root = ctx;
  fct_entry_t *e = &j->outputs[i];
  char path[FCT_PATH_MAX];
  snprintf (path, sizeof path, "%.3800s/%s", root, e->name);
  if (fct_sha256_file (path, e->sha, &e->size, err) != 0
      || fct_farmlink_put_file (link, path, e->sha, NULL, err) != 0)
    {
      fct_err_prefix (err, "output %s", e->name);
      return -1;
    }
  return 0;
}

/* Uploads every file under root and fills the outputs manifest. */
static int
upload_outputs (wjob_t *j, fct_farmlink_t *link, const char *root, fct_err_t *err)
{
  size_t cap = 0;
  if (list_outputs (j, root, "", &cap, err) != 0)
    return -1;
  return run_streams (j, link, j->noutputs, upload_one, (void *)root, "uploading", err);
}

/* RESULT.report: {"kind", "seconds"} and, for fit_tile, the members of the
 * fit's report.json spliced in. */
static int
make_report (wjob_t *j, const char *out_dir, fct_err_t *err)
{
  char *inner = NULL;
  size_t inner_len = 0;
  char rpath[FCT_PATH_MAX];
  snprintf (rpath, sizeof rpath, "%.4000s/report.json", out_dir);
  if (strcmp (j->kind, "fit_tile") == 0 && fct_is_file (rpath))
    {
      char *text;
      size_t len;
      if (fct_read_file (rpath, FCT_PROTO_JSON_MAX - 256, &text, &len, err) != 0)
        return -1;
      char *open = memchr (text, '{', len);
      char *close = NULL;
      for (size_t k = len; k > 0 && !close; k--)
        if (text[k - 1] == '}')
          close = &text[k - 1];
      if (open && close && close > open)
        {
          inner = open + 1;
          inner_len = (size_t)(close - inner);
          while (inner_len
                 && (inner[0] == ' ' || inner[0] == '\n' || inner[0] == '\t' || inner[0] == '\r'))
            inner++, inner_len--;
        }
      size_t cap = inner_len + 256;
      j->report = malloc (cap);
      if (!j->report)
        {
          free (text);
          return fct_err_set (err, FCT_ENOMEM, "no memory for the report");
        }
      int n = snprintf (j->report, cap, "{\"kind\":\"%s\",\"seconds\":%.3f%s%.*s}", j->kind,
                        j->seconds, inner_len ? "," : "", (int)inner_len, inner ? inner : "");
      j->report_len = (size_t)n;
      free (text);
    }
  else
    {
      j->report = malloc (128);
      if (!j->report)
        return fct_err_set (err, FCT_ENOMEM, "no memory for the report");
      j->report_len = (size_t)snprintf (j->report, 128, "{\"kind\":\"%s\",\"seconds\":%.3f}",
                                        j->kind, j->seconds);
    }
  /* Check it is JSON at all: a malformed report.json would be refused. */
  fct_json_t *root = NULL;
  if (fct_json_parse (j->report, j->report_len, NULL, "report.json", &root, err) != 0)
    {
      free (j->report);
      j->report = NULL;
      j->report_len = 0;
      return -1;
    }
  fct_json_free (&root);
  return 0;
}

/* The image module loads here, in a thread of its own started at the
 * beginning of a fit job whose inputs the module must read, while they are
 * fetched: OpenImageIO's ~260 libraries cost ~0.46 s of CPU on a worker's
 * first such job, time the job otherwise spends waiting for blobs.  A
 * capture of JPEG photographs needs no module at all (Facture's own
 * backend reads JPEG and writes the maps: image_native.c), so then nothing
 * is loaded.  A load that fails leaves its message with the loader, and
 * the fit's first image call reports it. */
static void *
preload_main (void *arg)
{
  (void)arg;
  fct_err_t e;
  fct_err_clear (&e);
  (void)fct_image_preload (&e);
  return NULL;
}

/* Whether an input of the job is an image that only the module reads:
 * anything but JPEG and the files that are no images (LP, JSON, the flat
 * model). */
static bool
needs_module (const wjob_t *j)
{
  static const char *const own[] = { "jpg", "jpeg", "lp", "json", "bin", "txt", NULL };
  for (size_t i = 0; i < j->ninputs; i++)
    if (!fct_path_ext_in (j->inputs[i].name, own))
      return true;
  return false;
}

/* Rewrites "<scratch>/in/" out of a message, in place. */
static void
relative_message (wjob_t *j, char *msg)
{
  char prefix[FCT_PATH_MAX];
  int n = snprintf (prefix, sizeof prefix, "%.4000s/in/", j->scratch);
  if (n <= 0)
    return;
  char *p;
  while ((p = strstr (msg, prefix)))
    memmove (p, p + n, strlen (p + n) + 1);
}

static int
run (wjob_t *j, fct_err_t *err)
{
  char out_dir[FCT_PATH_MAX];
  snprintf (out_dir, sizeof out_dir, "%.4000s/out", j->scratch);
  fct_farmlink_t *link = NULL;
  if (open_link (j, &link, err) != 0)
    return -1;
  int rc = 0;
  double t0 = now_s ();
  if (!j->upload_only)
    {
      j->noutputs = 0;
      /* A noop without inputs touches no file (the bench measures the
       * protocol, not mkdir). */
      bool files = j->ninputs > 0 || strcmp (j->kind, "noop") != 0;
      pthread_t pre;
      bool preloading = strcmp (j->kind, "fit_tile") == 0 && needs_module (j)
                        && pthread_create (&pre, NULL, preload_main, NULL) == 0;
      if ((files && fct_mkdir_p (out_dir, err) != 0) || fetch_inputs (j, link, err) != 0)
        rc = -1;
      if (preloading)
        pthread_join (pre, NULL);
      if (rc == 0 && strcmp (j->kind, "fit_tile") == 0)
        rc = run_fit (j, out_dir, err);
      else if (rc == 0 && strcmp (j->kind, "noop") == 0)
        rc = run_noop (j, err);
      else if (rc == 0)
        rc = fct_err_set (err, FCT_EINVAL, "job kind %s is not run by this worker", j->kind);
      j->seconds = now_s () - t0;
    }
  atomic_store (&j->permille, 900);
  if (rc == 0)
    {
      free (j->outputs);
      j->outputs = NULL;
      j->noutputs = 0;
      if (fct_is_dir (out_dir))
        rc = upload_outputs (j, link, out_dir, err);
      free (j->report);
      j->report = NULL;
      if (rc == 0)
        rc = make_report (j, out_dir, err);
    }
  fct_farmlink_destroy (&link);
  atomic_store (&j->permille, 1000);
  return rc;
}

void *
fct_wd_job_main (void *arg)
{
  wjob_t *j = arg;
  fct_err_t err;
  fct_err_clear (&err);
  j->failed = false;
  if (run (j, &err) != 0)
    {
      j->failed = true;
      fct_wd_code (err.code, j->code);
      relative_message (j, err.msg);
      snprintf (j->message, sizeof j->message, "%s", err.msg);
    }
  /* Hand the job back to the socket loop: a pointer is one atomic pipe
   * write (< PIPE_BUF). */
  ssize_t w;
  do
    w = write (j->wd->done_pipe[1], &j, sizeof j);
  while (w < 0 && errno == EINTR);
  return NULL;
}
