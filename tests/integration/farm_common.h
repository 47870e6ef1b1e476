/* farm_common.h: the pieces every farm test starts with — a coordinator
 * process on a free loopback port with fast timers, and worker processes.
 * Header-only (static functions) so each test stays one file. */
#ifndef FACTURE_TESTS_FARM_COMMON_H
#define FACTURE_TESTS_FARM_COMMON_H

#include <stdio.h>
#include <string.h>

#include "harness.h"

/* Fast timers so that faults are detected within a second or two:
 * heartbeat 200 ms x liveness 3 = a lost worker after 0.6 s; lease 2 s;
 * back-off 100 ms doubling to 400 ms; 3 attempts before a hold. */
#define FARM_HB_MS "200"

static char farm_endpoint[128];
/* NULL: workers at their default --nice; else the value farm_start_worker
 * passes (bench_farm --worker-nice). */
static const char *farm_worker_nice;
/* --prefetch for the workers farm_start_worker starts (NULL: the default). */
static const char *farm_worker_prefetch;
/* --transfer-streams for them (NULL: the default). */
static const char *farm_worker_streams;

static inline fct_proc_t *
farm_start_coordinator (fct_h_t *h, int port, const char *extra_set)
{
  /* A restart on the same port leaves the endpoint as it is: a client
   * thread of the test may be reading it meanwhile. */
  char ep[sizeof farm_endpoint];
  snprintf (ep, sizeof ep, "tcp://127.0.0.1:%d", port);
  if (strcmp (ep, farm_endpoint) != 0)
    memcpy (farm_endpoint, ep, sizeof ep);
  static char state[1024];
  snprintf (state, sizeof state, "%s", fct_h_path (h, "coord"));
  char *argv[32];
  int n = 0;
  argv[n++] = (char *)fct_h_binpath (h, "facture-coordinator");
  argv[n++] = "--bind";
  argv[n++] = farm_endpoint;
  argv[n++] = "--state";
  argv[n++] = state;
  argv[n++] = "--set";
  argv[n++] = "heartbeat_ms=" FARM_HB_MS;
  argv[n++] = "--set";
  argv[n++] = "liveness=3";
  argv[n++] = "--set";
  argv[n++] = "lease_ms=2000";
  argv[n++] = "--set";
  argv[n++] = "backoff_base_ms=100";
  argv[n++] = "--set";
  argv[n++] = "backoff_max_ms=400";
  argv[n++] = "--set";
  argv[n++] = "max_attempts=3";
  if (extra_set)
    {
      argv[n++] = "--set";
      argv[n++] = (char *)extra_set;
    }
  argv[n] = NULL;
  return fct_h_spawn (h, "coordinator", argv);
}

static inline fct_proc_t *
farm_start_worker (fct_h_t *h, const char *name, const char *slots, const char *threads)
{
  static char work[8][1024];
  static int next;
  char *w = work[next++ % 8];
  char rel[128];
  snprintf (rel, sizeof rel, "work-%s", name);
  snprintf (w, 1024, "%s", fct_h_path (h, rel));
  char *argv[20];
  int n = 0;
  argv[n++] = (char *)fct_h_binpath (h, "facture-worker");
  argv[n++] = "--coordinator";
  argv[n++] = farm_endpoint;
  argv[n++] = "--name";
  argv[n++] = (char *)name;
  argv[n++] = "--work";
  argv[n++] = w;
  argv[n++] = "--slots";
  argv[n++] = (char *)slots;
  argv[n++] = "--threads";
  argv[n++] = (char *)threads;
  argv[n++] = "--heartbeat-ms";
  argv[n++] = FARM_HB_MS;
  if (farm_worker_nice)
    {
      argv[n++] = "--nice";
      argv[n++] = (char *)farm_worker_nice;
    }
  if (farm_worker_prefetch)
    {
      argv[n++] = "--prefetch";
      argv[n++] = (char *)farm_worker_prefetch;
    }
  if (farm_worker_streams)
    {
      argv[n++] = "--transfer-streams";
      argv[n++] = (char *)farm_worker_streams;
    }
  argv[n] = NULL;
  return fct_h_spawn (h, name, argv);
}

/* A small virtual painting of `tiles` (e.g. "2x2") 160x120 tiles under 24
 * lights in dir (facture synth; no painting truth, no technical images). */
static inline void
farm_synth (fct_h_t *h, const char *dir, const char *tiles, const char *seed)
{
  char *argv[] = { (char *)fct_h_binpath (h, "facture"),
                   "synth",
                   (char *)dir,
                   "--tiles",
                   (char *)tiles,
                   "--tile-size",
                   "160x120",
                   "--lights",
                   "24",
                   "--seed",
                   (char *)seed,
                   "--quiet",
                   "--no-painting-truth",
                   "--no-ir",
                   "--threads",
                   "2",
                   NULL };
  if (fct_h_run (h, "synth", argv, 60000) != 0)
    fct_h_fail (h, "facture synth failed");
}

typedef struct
{
  fct_hc_t *hc;
  const char *const *jobs;
  size_t n;
  size_t finished;
} farm_wait_t;

/* true when every job is done or held. */
static inline bool
farm_all_finished (void *arg)
{
  farm_wait_t *w = arg;
  w->finished = 0;
  for (size_t i = 0; i < w->n; i++)
    {
      char state[32];
      if (fct_hc_job_state (w->hc, w->jobs[i], state, sizeof state, NULL, 0, NULL) != 200)
        return false;
      if (!strcmp (state, "done") || !strcmp (state, "held"))
        w->finished++;
    }
  return w->finished == w->n;
}

/* Fills the checker's done/held from STATUS and its stored counts from
 * every worker log. */
static inline void
farm_collect (fct_h_t *h, fct_hc_t *hc, fct_checker_t *ck, const char *const *jobs, size_t n)
{
  for (size_t i = 0; i < n; i++)
    {
      char state[32];
      if (fct_hc_job_state (hc, jobs[i], state, sizeof state, NULL, 0, NULL) == 200)
        {
          if (!strcmp (state, "done"))
            fct_ck_done (ck, jobs[i]);
          else if (!strcmp (state, "held"))
            fct_ck_held (ck, jobs[i]);
        }
    }
  for (size_t i = 0; i < h->nprocs; i++)
    if (strncmp (h->procs[i].name, "worker", 6) == 0 || strncmp (h->procs[i].name, "agent", 5) == 0)
      fct_ck_scan_log (ck, h->procs[i].log);
}

/* Submits n noop jobs named prefix%03d with params; records them in ck. */
static inline void
farm_submit_noops (fct_h_t *h, fct_hc_t *hc, fct_checker_t *ck, char (*names)[64],
                   const char **jobs, size_t from, size_t n, const char *painting,
                   const char *params)
{
  for (size_t i = from; i < from + n; i++)
    {
      snprintf (names[i], 64, "%s.n%03zu", painting, i);
      jobs[i] = names[i];
      fct_ck_submit (ck, jobs[i]);
      int st = fct_hc_submit_noop (hc, jobs[i], painting, params);
      if (st == 201 || st == 208)
        fct_ck_ack (ck, jobs[i]);
      else
        fct_h_fail (h, "SUBMIT %s answered %d", jobs[i], st);
    }
}

/* The first job (of n) leased to `worker`, or NULL. */
static inline const char *
farm_job_on (fct_hc_t *hc, const char **jobs, size_t n, const char *worker)
{
  for (size_t i = 0; i < n; i++)
    {
      char state[32], w[128];
      fct_hc_job_string (hc, jobs[i], "state", state, sizeof state);
      fct_hc_job_string (hc, jobs[i], "worker", w, sizeof w);
      if (!strcmp (state, "leased") && !strcmp (w, worker))
        return jobs[i];
    }
  return NULL;
}

#endif
