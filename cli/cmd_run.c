/* cmd_run.c: `facture run CAPTURE --out OUT` — the embedded farm.
 *
 * The coordinator, N worker threads and the import agent in one process,
 * through the same code paths as the separate daemons (DESIGN.md 5): the
 * coordinator binds tcp://127.0.0.1:<free port> with its journal and blob
 * store in OUT/.farm/, each worker is fct_daemon_run in a thread of its own,
 * the agent is fct_agent_import, and the results come back through the
 * blob protocol (STATUS + GET), exactly as `facture fetch` would get them.
 * OUT/tiles/<tile>/ then holds what the worker's fct_fit_tile wrote, which
 * is what `facture fit` writes.  A tile's folder appears only when all its
 * files are in (downloaded into OUT/tiles/.<tile>.part/ and renamed).
 *
 * Running it again on the same OUT resumes: the journal in OUT/.farm knows
 * which tiles are done (the agent's SUBMITs answer 208), so only what is
 * missing is computed.
 *
 * Threads: the coordinator loop runs in a thread and stops on an atomic
 * flag; workers stop when a byte arrives on their own pipe.
 */
#include <errno.h>
#include <inttypes.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>
#include <zmq.h>

#include "commands.h"
#include "facture/agent.h"
#include "facture/args.h"
#include "facture/blobclient.h"
#include "facture/coord.h"
#include "facture/daemon.h"
#include "facture/fs.h"
#include "facture/json.h"
#include "facture/pool.h"
#include "facture/proto.h"

#define RUN_MAX_WORKERS 64

static void
usage (FILE *out)
{
  fprintf (out,
           "usage: facture run CAPTURE --out OUT [options]\n"
           "  Fits every tile of CAPTURE on an embedded farm (coordinator, workers and the\n"
           "  import agent in this process); OUT/tiles/<tile>/ holds what `facture fit` writes.\n"
           "  --workers N     worker threads (default 2; never more than the tiles or the cores)\n"
           "  --threads N     use at most N cores in all, split between the workers (default:\n"
           "                  every core, which each worker's fits may use: a tile left alone\n"
           "                  at the end of the run has them all)\n"
           "  --params JSON   fit options for every tile (docs/fit.md), e.g. '{\"flatten\":20}'\n"
           "  --timeout S     give up after S seconds (default 86400)\n"
           "  --log LEVEL     error|warn|info|debug (default warn)\n"
           "  --keep-inputs   keep the farm's copy of the capture's files in OUT/.farm when every\n"
           "                  tile is done (by default it is deleted: the capture has them, and\n"
           "                  a later run uploads again what it needs)\n"
           "Exit status: 0 every tile done; 3 some tile held (its reason is printed);\n"
           "4 the farm could not run.\n");
}

typedef struct
{
  fct_coord_t *coord;
  _Atomic int stop;
  fct_err_t err;
  int rc;
} coord_thread_t;

static bool
coord_stopped (void *arg)
{
  return atomic_load (&((coord_thread_t *)arg)->stop) != 0;
}

/* The coordinator's loop as the daemon runs it: a step that fails (its
 * journal cannot commit: disk full, ...) is rolled back and logged, and
 * the loop goes on serving. */
static void *
coord_main (void *arg)
{
  coord_thread_t *ct = arg;
  fct_err_clear (&ct->err);
  ct->rc = fct_coord_serve (ct->coord, coord_stopped, ct, &ct->err);
  return NULL;
}

typedef struct
{
  fct_daemon_opts_t o;
  char name[32], work[FCT_PATH_MAX];
  int pipe[2];
  pthread_t thr;
  bool started;
  _Atomic bool exited; /* fct_daemon_run returned (rc, err say why) */
  fct_err_t err;
  int rc;
} worker_thread_t;

static void *
worker_main (void *arg)
{
  worker_thread_t *w = arg;
  fct_err_clear (&w->err);
  w->rc = fct_daemon_run (&w->o, &w->err);
  atomic_store (&w->exited, true);
  return NULL;
}

typedef struct
{
  char tile[FCT_PROTO_ID_MAX + 1];
  char job[FCT_PROTO_ID_MAX + 1];
  int state;     /* 0 pending, 1 done (fetched), 2 held, 3 canceled */
  bool was_held; /* held or canceled when this run began */
  char reason[FCT_PROTO_TEXT_MAX + 1];
} tile_t;

/* Puts a done job's outputs into OUT/tiles/<tile>/.  Each output is a
 * hard link to its object in the embedded coordinator's blob store (one
 * copy on disk: the store fsynced it and checked its SHA-256 when the
 * worker uploaded it, and objects never change); where the store is on
 * another file system, or the link fails for any other reason, it is
 * downloaded by GET like `facture fetch` does (hashed, fsynced).  *linked
 * and *fetched count the files each way. */
static int
fetch_outputs (fct_farmlink_t *fl, const fct_coord_t *coord, const fct_json_t *job, const char *out,
               const char *tile, size_t *linked, size_t *fetched, fct_err_t *err)
{
  char part[FCT_PATH_MAX], dest[FCT_PATH_MAX], file[FCT_PATH_MAX], blob[FCT_PATH_MAX];
  snprintf (part, sizeof part, "%.3800s/tiles/.%s.part", out, tile);
  snprintf (dest, sizeof dest, "%.3800s/tiles/%s", out, tile);
  if (fct_is_dir (part) && fct_rm_rf (part, err) != 0)
    return -1;
  if (fct_mkdir_p (part, err) != 0)
    return -1;
  const fct_json_t *outs = fct_json_get (job, "outputs");
  if (fct_json_type (outs) != FCT_JSON_ARRAY)
    return fct_err_set (err, FCT_EPROTO, "job %s: STATUS has no outputs list", tile);
  for (size_t i = 0; i < fct_json_len (outs); i++)
    {
      const fct_json_t *o = fct_json_at (outs, i);
      const char *name = fct_json_string (fct_json_get (o, "name"), NULL);
      const char *hex = fct_json_string (fct_json_get (o, "sha256"), NULL);
      double size = fct_json_number (fct_json_get (o, "size"), -1);
      uint8_t sha[FCT_SHA_LEN];
      if (!name || !fct_proto_valid_path (name, strlen (name)) || !hex
          || fct_proto_unhex (hex, sha) != 0 || !(size >= 0))
        return fct_err_set (err, FCT_EPROTO, "job %s: output %zu is malformed in STATUS", tile, i);
      snprintf (file, sizeof file, "%.3800s/%s", part, name);
      char parent[FCT_PATH_MAX];
      if (fct_path_dirname (parent, sizeof parent, file, err) != 0
          || fct_mkdir_p (parent, err) != 0)
        return -1;
      struct stat st;
      if (fct_coord_blob_path (coord, sha, blob, sizeof blob, NULL) == 0 && link (blob, file) == 0)
        {
          if (stat (file, &st) == 0 && S_ISREG (st.st_mode) && (double)st.st_size == size)
            {
              (*linked)++;
              continue;
            }
          unlink (file); /* not the blob STATUS describes: fetch it instead */
        }
      if (fct_farmlink_get_file (fl, sha, (uint64_t)size, file, err) != 0)
        return -1;
      (*fetched)++;
    }
  /* The folder's entries durable before it is renamed into place. */
  if (fct_fsync_path (part, true) != 0)
    return fct_err_errno (err, errno, "%s: fsync", part);
  if (fct_is_dir (dest) && fct_rm_rf (dest, err) != 0)
    return -1;
  if (rename (part, dest) != 0)
    return fct_err_errno (err, errno, "%s: rename into place", dest);
  fct_fsync_parent (dest);
  return 0;
}

/* STATUS of one job; *state_out: "queued", "leased", "done", "held", ... */
static int
job_status (fct_farmlink_t *link, const char *job, fct_json_t **root, fct_err_t *err)
{
  fct_msg_t m, r;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = FCT_SCOPE_JOB;
  snprintf (m.id, sizeof m.id, "%s", job);
  if (fct_farmlink_request (link, &m, &r, err) != 0)
    return -1;
  int rc = 0;
  if (r.status != 200)
    rc = fct_err_set (err, FCT_EPROTO, "STATUS %s: %u %s", job, (unsigned)r.status, r.text);
  else
    rc = fct_json_parse (r.json ? r.json : "{}", r.json ? r.json_len : 2, NULL, "STATUS reply",
                         root, err);
  fct_msg_clear (&r);
  return rc;
}

/* A job of the painting's list (borrowed from the STATUS reply). */
typedef struct
{
  const char *id, *state, *reason;
} job_brief_t;

static int
brief_cmp (const void *a, const void *b)
{
  return strcmp (((const job_brief_t *)a)->id, ((const job_brief_t *)b)->id);
}

/* STATUS of the painting with its job list: *brief (sorted by id, caller
 * frees; the strings live in *root, which the caller frees too).  -1 when
 * there is no such painting yet or the list is cut at its cap: then ask
 * per job. */
static int
painting_jobs (fct_farmlink_t *link, const char *painting, fct_json_t **root, job_brief_t **brief,
               size_t *n, fct_err_t *err)
{
  fct_msg_t m, r;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = FCT_SCOPE_PAINTING;
  m.flags = FCT_STATUS_JOBS;
  snprintf (m.id, sizeof m.id, "%s", painting);
  if (fct_farmlink_request (link, &m, &r, err) != 0)
    return -1;
  int rc = 0;
  if (r.status != 200)
    rc = fct_err_set (err, FCT_EPROTO, "STATUS painting %s: %u %s", painting, (unsigned)r.status,
                      r.text);
  else
    rc = fct_json_parse (r.json ? r.json : "{}", r.json ? r.json_len : 2, NULL, "STATUS reply",
                         root, err);
  fct_msg_clear (&r);
  const fct_json_t *list = rc == 0 ? fct_json_get (*root, "job_list") : NULL;
  if (rc == 0
      && (fct_json_type (list) != FCT_JSON_ARRAY || fct_json_get (*root, "truncated") != NULL))
    rc = fct_err_set (err, FCT_EPROTO, "STATUS painting %s: no complete job list", painting);
  size_t len = rc == 0 ? fct_json_len (list) : 0;
  if (rc == 0 && !(*brief = calloc (len ? len : 1, sizeof **brief)))
    rc = fct_err_set (err, FCT_ENOMEM, "out of memory");
  for (size_t i = 0; rc == 0 && i < len; i++)
    {
      const fct_json_t *o = fct_json_at (list, i);
      job_brief_t b = { fct_json_string (fct_json_get (o, "id"), NULL),
                        fct_json_string (fct_json_get (o, "state"), ""),
                        fct_json_string (fct_json_get (o, "reason"), NULL) };
      if (b.id)
        (*brief)[(*n)++] = b;
    }
  if (rc != 0)
    {
      free (*brief);
      *brief = NULL;
      *n = 0;
      fct_json_free (root);
      return -1;
    }
  qsort (*brief, *n, sizeof **brief, brief_cmp);
  return 0;
}

/* Marks the tiles whose job is held or canceled now (was_held). */
static void
mark_held (fct_farmlink_t *link, const char *painting, tile_t *tiles, size_t ntiles)
{
  fct_json_t *root = NULL;
  job_brief_t *brief = NULL;
  size_t n = 0;
  fct_err_t err;
  fct_err_clear (&err);
  if (painting_jobs (link, painting, &root, &brief, &n, &err) != 0)
    return; /* a first run: no painting yet */
  for (size_t i = 0; i < ntiles; i++)
    {
      job_brief_t key = { .id = tiles[i].job };
      const job_brief_t *b = bsearch (&key, brief, n, sizeof *brief, brief_cmp);
      tiles[i].was_held = b && (!strcmp (b->state, "held") || !strcmp (b->state, "canceled"));
    }
  free (brief);
  fct_json_free (&root);
}

/* RETRY of each tile marked by mark_held (a job the import replaced is
 * queued already and stays as it is); says how many were queued again. */
static void
retry_held (fct_farmlink_t *link, const tile_t *tiles, size_t ntiles)
{
  double again = 0;
  for (size_t i = 0; i < ntiles; i++)
    {
      if (!tiles[i].was_held)
        continue;
      fct_msg_t m, r;
      fct_msg_init (&m, FCT_CMD_RETRY);
      m.scope = FCT_SCOPE_JOB;
      snprintf (m.id, sizeof m.id, "%s", tiles[i].job);
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_farmlink_request (link, &m, &r, &err) != 0)
        {
          fprintf (stderr, "facture run: RETRY %s: %s\n", tiles[i].job, err.msg);
          return;
        }
      fct_json_t *body = NULL;
      if (r.status == 200 && r.json
          && fct_json_parse (r.json, r.json_len, NULL, "RETRY reply", &body, &err) == 0)
        again += fct_json_number (fct_json_get (body, "changed"), 0);
      else if (r.status != 200)
        fprintf (stderr, "facture run: RETRY %s: %u %s\n", tiles[i].job, (unsigned)r.status,
                 r.text);
      fct_json_free (&body);
      fct_msg_clear (&r);
    }
  if (again > 0)
    fprintf (stderr,
             "facture run: %.0f tile(s) an earlier run left held or canceled are queued "
             "again\n",
             again);
}

static int64_t
now_ms (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

int
fct_cmd_run (int argc, char **argv)
{
  const char *capture = NULL, *out = NULL, *params = NULL;
  int nworkers = 2, threads = 0;
  bool keep_inputs = false;
  long timeout_s = 86400;
  fct_log_t log = { NULL, FCT_LOG_WARN, "run" };
  for (int i = 1; i < argc; i++)
    {
      const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
      if (!strcmp (a, "--help") || !strcmp (a, "-h"))
        {
          usage (stdout);
          return 0;
        }
      if (!strcmp (a, "--keep-inputs"))
        {
          keep_inputs = true;
          continue;
        }
      if (a[0] != '-')
        {
          if (capture)
            {
              fprintf (stderr, "facture run: one CAPTURE only (got '%s' too)\n", a);
              return 2;
            }
          capture = a;
          continue;
        }
      if (!v)
        {
          fprintf (stderr, "facture run: %s needs a value\n", a);
          return 2;
        }
      i++;
      if (!strcmp (a, "--out"))
        out = v;
      else if (!strcmp (a, "--params"))
        params = v;
      else if (!strcmp (a, "--workers") && fct_arg_int (v, 1, RUN_MAX_WORKERS, &nworkers) == 0)
        ;
      else if (!strcmp (a, "--threads") && fct_arg_int (v, 1, 4096, &threads) == 0)
        ;
      else if (!strcmp (a, "--timeout") && fct_arg_long (v, 1, 366L * 86400, &timeout_s) == 0)
        ;
      else if (!strcmp (a, "--log") && fct_log_level_parse (v, &log.level) == 0)
        ;
      else
        {
          fprintf (stderr, "facture run: bad option or value: %s %s\n", a, v);
          usage (stderr);
          return 2;
        }
    }
  if (!capture || !out)
    {
      usage (stderr);
      return 2;
    }
  bool capped = threads > 0; /* --threads: a limit, so split between the workers */
  if (threads <= 0)
    threads = fct_cpu_count ();

  fct_err_t err;
  fct_err_clear (&err);
  char farm[FCT_PATH_MAX], path[FCT_PATH_MAX], painting[FCT_PROTO_ID_MAX + 1] = "";
  snprintf (farm, sizeof farm, "%.4000s/.farm", out);
  /* The capture must be readable before anything starts. */
  fct_json_t *pj = NULL;
  snprintf (path, sizeof path, "%.4000s/painting.json", capture);
  if (fct_json_read_file (path, &pj, &err) != 0)
    {
      fprintf (stderr, "facture run: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  snprintf (painting, sizeof painting, "%s", fct_json_string (fct_json_get (pj, "id"), ""));
  fct_json_free (&pj);
  char **tiles_dirs = NULL;
  size_t ntiles = 0;
  snprintf (path, sizeof path, "%.4000s/tiles", capture);
  if (fct_list_dirs (path, &tiles_dirs, &ntiles, &err) != 0 || fct_mkdir_p (farm, &err) != 0)
    {
      fprintf (stderr, "facture run: %s\n", err.msg);
      fct_strv_free (&tiles_dirs, ntiles);
      return fct_code_exit_status (err.code);
    }
  /* No more workers than tiles or than cores. */
  if ((size_t)nworkers > ntiles && ntiles > 0)
    nworkers = (int)ntiles;
  if (nworkers > threads)
    nworkers = threads;

  /* The coordinator. */
  fct_coord_config_t cfg;
  fct_coord_config_default (&cfg);
  snprintf (path, sizeof path, "%.4000s/coordinator", farm);
  const char *lvl = log.level == FCT_LOG_DEBUG  ? "debug"
                    : log.level == FCT_LOG_INFO ? "info"
                    : log.level == FCT_LOG_WARN ? "warn"
                                                : "error";
  if (fct_coord_config_set (&cfg, "bind", "tcp://127.0.0.1:0", "facture run", &err) != 0
      || fct_coord_config_set (&cfg, "state_dir", path, "facture run", &err) != 0
      || fct_coord_config_set (&cfg, "curve", "off", "facture run", &err) != 0
      || fct_coord_config_set (&cfg, "log_level", lvl, "facture run", &err) != 0
      /* Nobody would free space during the run: a tile whose maps cannot be
       * stored is held with the store's "disk full" message, and the run
       * ends with status 3, rather than waiting for space. */
      || fct_coord_config_set (&cfg, "dispatch_reserve_mb", "0", "facture run", &err) != 0)
    {
      fprintf (stderr, "facture run: %s\n", err.msg);
      fct_strv_free (&tiles_dirs, ntiles);
      return 70;
    }
  fct_log_t clog = { NULL, log.level, "run/coordinator" };
  coord_thread_t ct = { 0 };
  if (fct_coord_new (&cfg, &clog, &ct.coord, &err) != 0)
    {
      fprintf (stderr, "facture run: %s\n", err.msg);
      fct_strv_free (&tiles_dirs, ntiles);
      return fct_code_exit_status (err.code);
    }
  char endpoint[256];
  snprintf (endpoint, sizeof endpoint, "%s", fct_coord_endpoint (ct.coord));
  pthread_t cthr;
  if (pthread_create (&cthr, NULL, coord_main, &ct) != 0)
    {
      fprintf (stderr, "facture run: cannot start the coordinator thread\n");
      fct_coord_destroy (&ct.coord);
      fct_strv_free (&tiles_dirs, ntiles);
      return 4;
    }

  /* The workers. */
  fct_log_t wlog = { NULL, log.level, "run/worker" };
  worker_thread_t *ws = calloc ((size_t)nworkers, sizeof *ws);
  int status = 0;
  for (int i = 0; ws && i < nworkers; i++)
    {
      worker_thread_t *w = &ws[i];
      fct_daemon_opts_default (&w->o);
      snprintf (w->name, sizeof w->name, "run-w%d", i + 1);
      snprintf (w->work, sizeof w->work, "%.4000s/%s", farm, w->name);
      if (pipe (w->pipe) != 0)
        break;
      w->o.endpoint = endpoint;
      w->o.name = w->name;
      w->o.work_dir = w->work;
      /* By default every worker's fits may use every core: while two run
       * they share the cores, and the last tile of a run, alone, has them
       * all (with the cores split, it ran on half of them while the other
       * worker idled).  --threads N is a limit on the machine's cores, so
       * it is split. */
      w->o.threads = capped ? (threads / nworkers > 0 ? threads / nworkers : 1) : threads;
      w->o.stop_fd = w->pipe[0];
      w->o.finish_on_stop = false;
      w->o.log = &wlog;
      w->started = pthread_create (&w->thr, NULL, worker_main, w) == 0;
    }

  /* The run's own link to the coordinator (STATUS, RETRY, GET). */
  void *ctx = zmq_ctx_new ();
  fct_farmlink_t *link = NULL;
  fct_farmlink_opts_t lo = { 0 };
  lo.zmq_ctx = ctx;
  lo.endpoint = endpoint;
  lo.tries = 3;
  if (fct_farmlink_new (&lo, &link, &err) != 0)
    fprintf (stderr, "facture run: %s\n", err.msg);
  tile_t *tiles = calloc (ntiles ? ntiles : 1, sizeof *tiles);
  if (!tiles || !link)
    status = 4;
  size_t pending = 0, done = 0, held = 0, linked = 0, fetched = 0;
  for (size_t i = 0; tiles && i < ntiles; i++)
    {
      snprintf (tiles[i].tile, sizeof tiles[i].tile, "%s", tiles_dirs[i]);
      snprintf (tiles[i].job, sizeof tiles[i].job, "%s.%s", painting, tiles_dirs[i]);
      pending++;
    }
  /* Running again asks for the whole capture: the tiles an earlier run
   * left held (their reasons were printed then) or canceled are tried
   * again.  Before the import, which of them they are; the import then
   * submits each tile again, and a tile whose photographs or params were
   * mended replaces its held job (protocol.md §6); the rest are queued
   * again by RETRY after it, their failures cleared: a full disk freed, a
   * worker that kept failing mended. */
  if (status == 0)
    mark_held (link, painting, tiles, ntiles);

  /* The agent. */
  fct_agent_opts_t ao;
  fct_agent_opts_default (&ao);
  fct_log_t alog = { NULL, log.level, "run/agent" };
  ao.endpoint = endpoint;
  ao.log = &alog;
  ao.params_json = params;
  snprintf (path, sizeof path, "%.4000s/agent", farm);
  ao.state_dir = path;
  fct_agent_stats_t ast;
  fct_err_t aerr;
  fct_err_clear (&aerr);
  int arc = fct_agent_import (capture, &ao, &ast, &aerr);
  if (arc != 0)
    fprintf (stderr, "facture run: import: %s\n", aerr.msg);
  if (status == 0)
    retry_held (link, tiles, ntiles);

  /* Wait for every submitted tile, fetching each as it is done. */
  int64_t deadline = now_ms () + timeout_s * 1000;
  int64_t first_ms = 0; /* when the first tile was done (the pace is taken from there) */
  size_t first_done = 0;
  int64_t last_print = 0;
  while (status == 0 && pending > 0)
    {
      /* One STATUS of the painting a round (its jobs' states), then the
       * detail of each job just done; per job only when the list cannot
       * say (no painting yet, or a list cut at its cap). */
      fct_json_t *proot = NULL;
      job_brief_t *brief = NULL;
      size_t nbrief = 0;
      fct_err_clear (&err);
      bool listed = painting_jobs (link, painting, &proot, &brief, &nbrief, &err) == 0;
      for (size_t i = 0; i < ntiles && status == 0; i++)
        {
          tile_t *t = &tiles[i];
          if (t->state != 0)
            continue;
          const char *state = NULL, *reason = NULL;
          if (listed)
            {
              job_brief_t key = { .id = t->job };
              const job_brief_t *b = bsearch (&key, brief, nbrief, sizeof *brief, brief_cmp);
              if (!b)
                {
                  /* the import has returned: never submitted (it refused the tile) */
                  t->state = 3;
                  snprintf (t->reason, sizeof t->reason, "not submitted");
                  pending--;
                  continue;
                }
              state = b->state;
              reason = b->reason;
              if (strcmp (state, "done") && strcmp (state, "held") && strcmp (state, "canceled"))
                continue;
            }
          fct_json_t *root = NULL;
          const fct_json_t *job = NULL;
          if (!listed || !strcmp (state, "done"))
            {
              fct_err_clear (&err);
              if (job_status (link, t->job, &root, &err) != 0)
                {
                  if (!listed && err.code == FCT_EPROTO && strstr (err.msg, " 404 "))
                    {
                      t->state = 3; /* never submitted (the import refused it) */
                      snprintf (t->reason, sizeof t->reason, "not submitted");
                      pending--;
                      continue;
                    }
                  fprintf (stderr, "facture run: %s\n", err.msg);
                  status = 4;
                  break;
                }
              job = fct_json_get (root, "job");
              state = fct_json_string (fct_json_get (job, "state"), "");
              reason = fct_json_string (fct_json_get (job, "reason"), NULL);
            }
          if (!strcmp (state, "done"))
            {
              fct_err_clear (&err);
              if (fetch_outputs (link, ct.coord, job, out, t->tile, &linked, &fetched, &err) != 0)
                {
                  fprintf (stderr, "facture run: tile %s: %s\n", t->tile, err.msg);
                  status = 4;
                }
              else
                {
                  t->state = 1;
                  done++;
                  pending--;
                  if (!first_ms)
                    first_ms = now_ms (), first_done = done;
                }
            }
          else if (!strcmp (state, "held") || !strcmp (state, "canceled"))
            {
              t->state = state[0] == 'h' ? 2 : 3;
              snprintf (t->reason, sizeof t->reason, "%s", reason && *reason ? reason : state);
              held++;
              pending--;
            }
          fct_json_free (&root);
        }
      free (brief);
      fct_json_free (&proot);
      if (status || pending == 0)
        break;
      int alive = 0;
      for (int i = 0; ws && i < nworkers; i++)
        alive += ws[i].started && !atomic_load (&ws[i].exited);
      if (alive == 0)
        {
          fprintf (stderr,
                   "facture run: no worker is running, %zu tile(s) not done (the workers' "
                   "errors follow)\n",
                   pending);
          status = 4;
          break;
        }
      if (now_ms () > deadline)
        {
          fprintf (stderr,
                   "facture run: %zu tile(s) still pending after %ld s; giving up (run "
                   "again to resume)\n",
                   pending, timeout_s);
          status = 4;
          break;
        }
      if (now_ms () - last_print > 5000)
        {
          /* The pace since the first tile came back (the import and the
           * first fits are not in it). */
          char eta[64] = "";
          if (first_ms && done > first_done)
            snprintf (eta, sizeof eta, ", about %.0f s left",
                      (double)pending * (double)(now_ms () - first_ms) / (double)(done - first_done)
                          / 1000.0);
          fprintf (stderr, "facture run: %zu/%zu tiles done, %zu held%s\n", done, ntiles, held,
                   eta);
          last_print = now_ms ();
        }
      /* 200 ms between rounds, up to 1 s for large paintings: a round's
       * job list grows with the tiles (~300 bytes each). */
      long pause_ms = 200 + (long)(pending < 800 ? pending : 800);
      struct timespec ts = { 0, pause_ms * 1000000L };
      nanosleep (&ts, NULL);
    }
  fct_farmlink_destroy (&link);
  zmq_ctx_term (ctx);

  /* Stop everything: workers first (they say DISCONNECT), then the coordinator. */
  for (int i = 0; ws && i < nworkers; i++)
    if (ws[i].started)
      {
        if (write (ws[i].pipe[1], "x", 1) != 1)
          fprintf (stderr, "facture run: cannot stop worker %d\n", i + 1);
      }
  for (int i = 0; ws && i < nworkers; i++)
    {
      if (ws[i].started)
        {
          pthread_join (ws[i].thr, NULL);
          if (ws[i].rc != 0)
            fprintf (stderr, "facture run: worker %s: %s\n", ws[i].name, ws[i].err.msg);
        }
      if (ws[i].pipe[0] > 0)
        {
          close (ws[i].pipe[0]);
          close (ws[i].pipe[1]);
        }
      /* Every tile done or held: the worker's folder is only a cache now
       * (inputs, the flat model; up to --cache-mb each), so it goes.  A
       * later run fetches again what it needs; an interrupted run keeps
       * it for its resume. */
      fct_err_t rerr;
      fct_err_clear (&rerr);
      if (status == 0 && pending == 0 && ws[i].started && ws[i].rc == 0 && fct_is_dir (ws[i].work)
          && fct_rm_rf (ws[i].work, &rerr) != 0)
        fprintf (stderr, "facture run: %s\n", rerr.msg);
    }
  free (ws);
  atomic_store (&ct.stop, 1);
  pthread_join (cthr, NULL);
  if (ct.rc != 0)
    fprintf (stderr, "facture run: coordinator: %s\n", ct.err.msg);
  /* Every tile done: the store's copies of the photographs and the flat
   * model are read by nothing any more (the results are links to their
   * own objects), so OUT holds the results only. */
  if (status == 0 && pending == 0 && !keep_inputs)
    {
      size_t dropped = 0;
      uint64_t dropped_bytes = 0;
      fct_err_t derr;
      fct_err_clear (&derr);
      if (fct_coord_drop_done_inputs (ct.coord, &dropped, &dropped_bytes, &derr) != 0)
        fprintf (stderr, "facture run: %s\n", derr.msg);
      else
        fct_log (&log, FCT_LOG_INFO,
                 "%zu input copies (%.1f MB) deleted from the farm's store; the capture keeps "
                 "the originals (--keep-inputs keeps them)",
                 dropped, dropped_bytes / 1e6);
    }
  fct_coord_destroy (&ct.coord);

  for (size_t i = 0; tiles && i < ntiles; i++)
    if (tiles[i].state >= 2)
      fprintf (stderr, "facture run: tile %s %s: %s\n", tiles[i].tile,
               tiles[i].state == 2 ? "held" : "not done", tiles[i].reason);
  fct_log (&log, FCT_LOG_INFO,
           "%zu result files hard-linked from the farm's blob store (one copy on disk), %zu "
           "downloaded",
           linked, fetched);
  printf ("facture run: %zu of %zu tiles done, %zu held or failed; results in %s/tiles/\n", done,
          ntiles, ntiles - done, out);
  free (tiles);
  fct_strv_free (&tiles_dirs, ntiles);
  if (status)
    return status;
  return done == ntiles && arc == 0 ? 0 : 3;
}
