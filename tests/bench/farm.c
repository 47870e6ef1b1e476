/* bench_farm: the farm's three figures, each measured side by side in one
 * run (issue 4):
 *   (a) no-op jobs per second through one coordinator with 1, 2, 4 and 8
 *       worker processes (target >= 2000/s);
 *   (b) a blob through the chunked, credit-controlled protocol against a
 *       raw TCP copy of the same bytes on loopback (target >= 70 % of raw);
 *   (c) an 8-tile virtual painting with one single-threaded worker against
 *       two (target >= 1.8x on 2 cores).
 * Not a ctest test: run it by hand, on an otherwise idle machine:
 *   FCT_BIN=build/bin build/bin/bench_farm [--jobs N] [--slots S] [--mb M] [--rounds R]
 *                                          [--tile-size WxH] [--lights K] [--only a|b|c]
 *                                          [--capture DIR] [--worker-nice N]
 *                                          [--painting-rounds N] [--compare-flats]
 *                                          [--compare-prefetch] [--compare-sync]
 *                                          [--compare-streams] [--prefetch N]
 *                                          [--compare-coordinator PATH]
 * (--only b: the blob legs alone, R rounds of them, default 5.  --capture:
 * (c) on that capture instead of making one; it must be what
 * `facture synth DIR --tiles 4x2 --seed 5` writes, with the size and
 * lights of the other options.  --worker-nice, --prefetch: the workers'
 * --nice and --prefetch.)
 * It prints each figure and its target; the exit status is 0 whatever the
 * figures (they depend on the machine).
 *
 * (a) The jobs are submitted before the workers start (pipelined, 64
 * SUBMITs in flight so the coordinator's group commit is what limits the
 * submission, not round trips), then the clock runs from the workers'
 * start until STATUS reports every job done.  That clock includes each
 * worker's process start (about 15 ms of CPU since OpenImageIO is loaded
 * on the first image call, not at start: 0.4 s before).  A second set of runs starts the
 * workers first, waits until STATUS lists them all, then submits and times
 * from the first SUBMIT: lease -> RESULT -> durable commit -> JOB_ACK, the
 * steady state of a farm (there submission, at 64 in flight, can itself be
 * the limit, so that figure is a lower bound).  Each
 * worker takes --slots jobs at once (default 32): with one slot every job
 * costs a full round trip plus one fsync of the journal, so a worker is
 * bounded by 1 / fsync latency; with more slots the coordinator's group
 * commit stores many results per fsync.
 * (b) Both sides write what they receive to a file and fsync it: the blob
 * store must (a stored blob is durable), so the raw copy does too.  Rounds
 * of raw copy, upload and download, interleaved; the figure is the median
 * of the per-round ratios, with their range (the cores are shared, so a
 * single pair of runs can be off by 2x either way).  Each round also
 * uploads two new blobs at once on two connections, as two workers' maps
 * arrive, and prints their bytes per second together against one
 * upload's and the cores the coordinator kept busy (its blob store's
 * threads write and hash uploads side by side; before 14 Dec 2026 its one
 * loop thread did every chunk, and two uploads came in no faster than
 * one).  With
 * --compare-coordinator PATH (another build's facture-coordinator) each
 * round also runs one upload and two at once against that coordinator,
 * and prints this build's speed against it; (c) then runs it as one more
 * variant.
 * (c) Inputs are uploaded before the clock starts; the clock runs from the
 * workers' start to the last tile's "done" event in the journal (its
 * RESULT), blob fetches included; STATUS is asked only every 250 ms so as
 * not to load the cores being measured.  Each run prints the CPU-s of the
 * coordinator and workers and the cores they kept busy, and the summary
 * writes the speed-up as 2 x (share of the cores busy with two workers) /
 * (cores busy with one) x (CPU-s of the one-worker run / the two-worker
 * run's): which of the three keeps it from 1.8x.  Tiles of
 * 1224x816 x 90 lights by default (--tile-size, --lights): a sixteenth of
 * a full tile's area.  The import ships the flat-field model the agent
 * built once (facture/agent.h) instead of the 90 flats; with
 * --compare-flats each round also runs the painting imported with
 * --no-flat-model, where each worker fetches the flats and builds the
 * model on its first tile (~1.2 s a worker, paid in parallel by both
 * workers of the two-worker run); with --compare-prefetch, with workers
 * that take a second job while they compute (--prefetch 1: its inputs
 * fetched, the last one's outputs uploaded meanwhile); with --compare-sync,
 * with the coordinator's blob store receiving one upload at a time
 * (sync_threads = 1) instead of four; with --compare-streams, with workers
 * that fetch a job's inputs and upload its outputs one file at a time
 * (--transfer-streams 1) instead of three at once.  --painting-rounds N (default 2)
 * alternates the runs N times and reports the best of each, since the
 * machine's speed wanders between runs minutes apart.  Tiles much
 * smaller than the default measure fixed costs, not the farm's scaling:
 * 640x427 x 45 gave 1.2x once the fit took 0.26 s a tile.  Full-size
 * tiles (--tile-size 4896x3263, with --capture of a synth made once: ~30
 * minutes on 2 cores, 6 GB) measure what a real painting gives: a round
 * takes ~13 minutes and a run's store ~17 GB, deleted after it.  The
 * ratio also measures the machine's other load, which takes its share of
 * the two-worker run but only the idle core of the one-worker run
 * (docs/farm.md has a run where the fit stage alone took 1.8x longer per
 * tile with two workers): run it on an idle machine.  Each round then
 * runs the control: the same 8 fits without the farm, in this process as
 * a warm worker runs them (fct_fit_tile, one thread, the flat model read
 * once), one at a time and two at a time.  Its
 * speed-up is what this machine gives the same work on its two cores at
 * that time (this VM's two cores each run at half speed now and then,
 * minutes at a time, as the host's other load comes and goes; a pinned
 * busy loop shows it), and the farm's speed-up is printed as a share of
 * it: what the farm loses to its own work.
 */
#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>
#include <zmq.h>

#include "facture/blobclient.h"
#include "facture/curve.h"
#include "facture/fit.h"
#include "facture/flatfield.h"
#include "facture/fs.h"
#include "facture/json.h"
#include "facture/proto.h"
#include "facture/sha256.h"
#include "farm_common.h"

/* STATUS of one scope, its body parsed into *root (caller frees); -1 when
 * the request fails or the answer is not 200 with a JSON body. */
static int
status_json (fct_hc_t *hc, int scope, const char *id, fct_json_t **root)
{
  *root = NULL;
  fct_msg_t m, r;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = (uint8_t)scope;
  snprintf (m.id, sizeof m.id, "%s", id ? id : "");
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_farmlink_request (hc->link, &m, &r, &err) != 0)
    return -1;
  int rc = r.status == 200 && fct_json_parse (r.json, r.json_len, NULL, "STATUS", root, &err) == 0
               ? 0
               : -1;
  fct_msg_clear (&r);
  return rc;
}

/* Done count of a painting (STATUS scope painting), -1 on error. */
static long
painting_done (fct_hc_t *hc, const char *painting)
{
  fct_json_t *root = NULL;
  long done = -1;
  if (status_json (hc, FCT_SCOPE_PAINTING, painting, &root) == 0)
    done = (long)fct_json_number (fct_json_get (fct_json_get (root, "jobs"), "done"), -1);
  fct_json_free (&root);
  return done;
}

/* Workers the coordinator lists (STATUS scope farm), -1 on error. */
static long
workers_connected (fct_hc_t *hc)
{
  fct_json_t *root = NULL;
  long n = -1;
  if (status_json (hc, FCT_SCOPE_FARM, NULL, &root) == 0)
    n = (long)fct_json_len (fct_json_get (root, "workers"));
  fct_json_free (&root);
  return n;
}

/* SUBMITs n noop jobs named <painting>.j<i>, 64 in flight. */
static int
submit_pipelined (const char *endpoint, const char *painting, long n)
{
  void *ctx = zmq_ctx_new (), *s = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_curve_dealer (ctx, endpoint, NULL, NULL, &s, &err) != 0)
    return -1;
  long sent = 0, answered = 0, ok = 0;
  int64_t deadline = fct_h_now_ms () + 300000;
  while (answered < n && fct_h_now_ms () < deadline)
    {
      while (sent < n && sent - answered < 64)
        {
          fct_msg_t m;
          fct_msg_init (&m, FCT_CMD_SUBMIT);
          m.req = (uint64_t)sent + 1;
          snprintf (m.job, sizeof m.job, "%s.j%06ld", painting, sent);
          snprintf (m.kind, sizeof m.kind, "noop");
          snprintf (m.painting, sizeof m.painting, "%s", painting);
          m.json = "{}";
          m.json_len = 2;
          if (fct_proto_send (s, NULL, &m, 0, &err) != 0)
            break;
          sent++;
        }
      zmq_pollitem_t it = { s, 0, ZMQ_POLLIN, 0 };
      if (zmq_poll (&it, 1, 5000) <= 0)
        break;
      fct_msg_t r;
      fct_proto_reason_t why;
      while (fct_proto_recv (s, NULL, &r, ZMQ_DONTWAIT, &why, &err) == 0)
        {
          if (r.cmd == FCT_CMD_REPLY)
            {
              answered++;
              ok += r.status == 201 || r.status == 208;
            }
          fct_msg_clear (&r);
        }
    }
  zmq_close (s);
  zmq_ctx_term (ctx);
  return ok == n ? 0 : -1;
}

static void
bench_noop (fct_h_t *h, long jobs, const char *slots)
{
  static const int counts[4] = { 1, 2, 4, 8 };
  printf ("(a) no-op jobs through one coordinator (%ld jobs per run, %s slots per worker; "
          "target >= 2000/s)\n",
          jobs, slots);
  for (int run = 0; run < 8; run++)
    {
      int k = counts[run % 4];
      /* Runs 0-3 as before: submit, then start the workers, so the clock
       * includes each worker's process start (about 0.4 s of CPU: it loads
       * some 260 shared libraries through OpenImageIO).  Runs 4-7: start
       * the workers, wait until the coordinator lists all of them, then
       * submit and time from the first SUBMIT: the steady state alone. */
      bool warm = run >= 4;
      if (run == 4)
        printf ("    workers connected before the jobs are submitted (steady state):\n");
      char state[64];
      snprintf (state, sizeof state, "coord-a%d%s", k, warm ? "w" : "");
      int port = fct_h_free_port ();
      snprintf (farm_endpoint, sizeof farm_endpoint, "tcp://127.0.0.1:%d", port);
      char *cargv[] = { (char *)fct_h_binpath (h, "facture-coordinator"),
                        "--bind",
                        farm_endpoint,
                        "--state",
                        (char *)fct_h_path (h, state),
                        NULL };
      fct_proc_t *coord = fct_h_spawn (h, state, cargv);
      fct_hc_t hc;
      char painting[32];
      snprintf (painting, sizeof painting, "noop%d%s", k, warm ? "w" : "");
      if (fct_hc_open (&hc, farm_endpoint, 10) != 0 || fct_hc_declare (&hc, painting, 0) / 100 != 2)
        fct_h_fail (h, "coordinator did not answer");
      fct_proc_t *ws[8];
      int64_t t0 = 0, s0, s1;
      if (warm)
        {
          for (int i = 0; i < k; i++)
            {
              char name[32];
              snprintf (name, sizeof name, "worker-a%dw-%d", k, i);
              ws[i] = farm_start_worker (h, name, slots, "1");
            }
          int64_t w0 = fct_h_now_ms ();
          while (workers_connected (&hc) < k && fct_h_now_ms () - w0 < 60000)
            fct_h_sleep_ms (20);
          if (workers_connected (&hc) < k)
            fct_h_fail (h, "%d workers did not connect within 60 s", k);
          t0 = fct_h_now_ms ();
        }
      s0 = fct_h_now_ms ();
      if (submit_pipelined (farm_endpoint, painting, jobs) != 0)
        fct_h_fail (h, "submission failed");
      s1 = fct_h_now_ms ();
      if (!warm)
        {
          t0 = fct_h_now_ms ();
          for (int i = 0; i < k; i++)
            {
              char name[32];
              snprintf (name, sizeof name, "worker-a%d-%d", k, i);
              ws[i] = farm_start_worker (h, name, slots, "1");
            }
        }
      long done = 0;
      while (done < jobs && fct_h_now_ms () - t0 < 300000)
        {
          fct_h_sleep_ms (20);
          done = painting_done (&hc, painting);
        }
      int64_t t1 = fct_h_now_ms ();
      printf ("    %d worker(s): %7.0f jobs/s  (%ld jobs in %.2f s; submission %.0f/s)\n", k,
              done * 1000.0 / (double)(t1 - t0), done, (t1 - t0) / 1000.0,
              jobs * 1000.0 / (double)(s1 - s0 + 1));
      fflush (stdout);
      fct_hc_close (&hc);
      for (int i = 0; i < k; i++)
        fct_h_kill9 (ws[i]);
      fct_h_kill9 (coord);
    }
}

/* CPU seconds (user + system) a running process has used so far and its
 * minor page faults (fct_h_read_stat); cpu -1 when unreadable. */
typedef struct
{
  double cpu;
  unsigned long faults;
} proc_use_t;

static proc_use_t
proc_use (pid_t pid)
{
  char path[64];
  snprintf (path, sizeof path, "/proc/%d/stat", (int)pid);
  fct_h_stat_t st;
  if (fct_h_read_stat (path, &st) != 0)
    return (proc_use_t){ -1, 0 };
  return (proc_use_t){ st.cpu_s, st.minflt };
}

static double
tv_s (struct timeval t)
{
  return (double)t.tv_sec + t.tv_usec / 1e6;
}

/* This process's CPU seconds (user + system, every thread). */
static double
self_cpu (void)
{
  struct rusage ru;
  getrusage (RUSAGE_SELF, &ru);
  return tv_s (ru.ru_utime) + tv_s (ru.ru_stime);
}

/* A raw TCP copy of buf to a child that writes it to path and fsyncs;
 * *child_cpu: the CPU seconds the child used. */
static double
raw_tcp_seconds (const unsigned char *buf, size_t n, const char *path, double *child_cpu)
{
  int ls = socket (AF_INET, SOCK_STREAM, 0);
  struct sockaddr_in a = { 0 };
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl (INADDR_LOOPBACK);
  socklen_t al = sizeof a;
  if (ls < 0 || bind (ls, (struct sockaddr *)&a, sizeof a) || listen (ls, 1)
      || getsockname (ls, (struct sockaddr *)&a, &al))
    return -1;
  int64_t t0 = fct_h_now_ms ();
  pid_t pid = fork ();
  if (pid == 0)
    {
      int c = accept (ls, NULL, NULL);
      int fd = open (path, O_WRONLY | O_CREAT | O_TRUNC, 0644);
      static unsigned char rb[1 << 20];
      ssize_t r;
      /* Written in the pieces the blob code uses (FCT_BLOB_WRITE_PIECE),
       * so the raw copy has the same advantage in this VM: the faster
       * baseline. */
      while ((r = read (c, rb, sizeof rb)) > 0)
        for (ssize_t w = 0; w < r; w += (ssize_t)FCT_BLOB_WRITE_PIECE)
          {
            size_t piece
                = (size_t)(r - w) < FCT_BLOB_WRITE_PIECE ? (size_t)(r - w) : FCT_BLOB_WRITE_PIECE;
            if (write (fd, rb + w, piece) != (ssize_t)piece)
              _exit (1);
          }
      fsync (fd);
      close (fd);
      _exit (0);
    }
  int s = socket (AF_INET, SOCK_STREAM, 0);
  if (connect (s, (struct sockaddr *)&a, sizeof a) != 0)
    return -1;
  size_t off = 0;
  while (off < n)
    {
      ssize_t w = write (s, buf + off, n - off > (1 << 20) ? (1 << 20) : n - off);
      if (w <= 0)
        return -1;
      off += (size_t)w;
    }
  close (s);
  int st;
  struct rusage ru;
  wait4 (pid, &st, 0, &ru);
  *child_cpu = tv_s (ru.ru_utime) + tv_s (ru.ru_stime);
  close (ls);
  return (fct_h_now_ms () - t0) / 1000.0;
}

/* Prints a phase boundary on CLOCK_MONOTONIC (what `perf record -k
 * CLOCK_MONOTONIC` stamps samples with), so that a profile can be cut to
 * one leg with `perf report --time A,B`; only with FCT_BENCH_TRACE set. */
static void
trace (const char *what)
{
  if (getenv ("FCT_BENCH_TRACE"))
    fprintf (stderr, "trace %.3f %s\n", fct_h_now_ms () / 1000.0, what);
}

static int
by_value (const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return x < y ? -1 : x > y;
}

/* One of the concurrent uploads of (b): its own socket and client. */
typedef struct
{
  void *ctx;
  const char *endpoint;
  const unsigned char *buf;
  size_t n;
  uint8_t sha[FCT_SHA_LEN];
  int rc;
  fct_err_t err;
} upload_t;

static void *
upload_main (void *arg)
{
  upload_t *u = arg;
  void *s = NULL;
  fct_blobclient_t *bc = NULL;
  fct_blobclient_opts_t bo = { .timeout_ms = 30000, .first_req = 1 };
  fct_err_clear (&u->err);
  u->rc = fct_curve_dealer (u->ctx, u->endpoint, NULL, NULL, &s, &u->err) != 0
                  || fct_blobclient_new (s, &bo, &bc, &u->err) != 0
                  || fct_blob_put_mem (bc, u->buf, u->n, u->sha, NULL, NULL, &u->err) != 0
              ? -1
              : 0;
  fct_blobclient_destroy (&bc);
  if (s)
    zmq_close (s);
  return NULL;
}

/* --compare-coordinator: another build's facture-coordinator, run beside
 * this build's in (b) and as a variant of (c), for a before/after in one
 * run. */
static const char *compare_coord;

/* Uploads `k` new blobs at once, each on its own connection to endpoint
 * (as k workers' maps arrive); their first bytes become salt + i.  Returns
 * the seconds; *busy gets the cores the coordinator `pid` kept busy. */
static double
uploads_at_once (fct_h_t *h, void *ctx, const char *endpoint, pid_t pid, unsigned char **bufs,
                 int k, size_t n, int salt, double *busy, double *faults_mb)
{
  upload_t u[2];
  pthread_t th[2];
  fct_err_t err;
  for (int i = 0; i < k; i++)
    {
      u[i] = (upload_t){ .ctx = ctx, .endpoint = endpoint, .buf = bufs[i], .n = n };
      bufs[i][0] = (unsigned char)(salt + i);
      fct_sha256 (bufs[i], n, u[i].sha, &err); /* the uploader's job anyway: not timed */
    }
  proc_use_t k0 = proc_use (pid);
  int64_t t0 = fct_h_now_ms ();
  for (int i = 0; i < k; i++)
    if (pthread_create (&th[i], NULL, upload_main, &u[i]) != 0)
      fct_h_fail (h, "cannot start an upload thread");
  for (int i = 0; i < k; i++)
    pthread_join (th[i], NULL);
  double secs = (fct_h_now_ms () - t0) / 1000.0;
  proc_use_t k1 = proc_use (pid);
  for (int i = 0; i < k; i++)
    if (u[i].rc != 0)
      fct_h_fail (h, "upload at once: %s", u[i].err.msg);
  *busy = (k1.cpu - k0.cpu) / secs;
  *faults_mb = (double)(k1.faults - k0.faults) / (double)(k * (n >> 20));
  return secs;
}

static void
bench_blob (fct_h_t *h, size_t mb, int rounds)
{
  size_t n = mb << 20;
  unsigned char *buf = malloc (n);
  if (!buf)
    fct_h_fail (h, "no memory for %zu MB", mb);
  uint64_t x = 88172645463325252ull;
  for (size_t i = 0; i < n; i += 8)
    {
      x ^= x << 13, x ^= x >> 7, x ^= x << 17;
      memcpy (buf + i, &x, n - i < 8 ? n - i : 8);
    }
  int port = fct_h_free_port ();
  snprintf (farm_endpoint, sizeof farm_endpoint, "tcp://127.0.0.1:%d", port);
  char *cargv[] = { (char *)fct_h_binpath (h, "facture-coordinator"),
                    "--bind",
                    farm_endpoint,
                    "--state",
                    (char *)fct_h_path (h, "coord-b"),
                    NULL };
  fct_proc_t *coord = fct_h_spawn (h, "coord-b", cargv);
  fct_h_sleep_ms (300);
  void *ctx = zmq_ctx_new (), *s = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  fct_blobclient_t *bc = NULL;
  /* 1 MiB chunks, 16 MiB window */
  fct_blobclient_opts_t bo = { .timeout_ms = 30000, .first_req = 1 };
  if (fct_curve_dealer (ctx, farm_endpoint, NULL, NULL, &s, &err) != 0
      || fct_blobclient_new (s, &bo, &bc, &err) != 0)
    fct_h_fail (h, "%s", err.msg);
  /* Each round: a raw TCP copy, the upload of a blob not yet stored (its
   * first byte is the round's number, so its digest differs), the download
   * of that blob.  Rounds interleave the three legs, so a change of the
   * machine's load between them (2 shared cores) hits all three alike; the
   * ratios are per round, each blob leg against its own round's raw copy.
   * Every leg writes a new file that stays until the end, so each one
   * writes into page cache the kernel has to take from free memory.  (When
   * the files were deleted after each round, the raw copy and the upload
   * reused the pages just freed and the download alone took cold ones: in
   * this VM, whose balloon hands free memory back to the host, its pwrite
   * cost 10-20x more CPU per byte than theirs, in perf, for the same
   * code.) */
  double raw[16], up[16], down[16], rup[16], rdown[16], up2[16], busy2[16];
  double up_b[16], up2_b[16], busy_b[16], busy2_b[16], ab1[16], ab2[16];
  /* the coordinators' minor page faults per MB received: [this, other] x [one, two at once] */
  double flt[2][2][16];
  fct_proc_t *coord_b = NULL;
  char endpoint_b[64];
  if (compare_coord)
    {
      snprintf (endpoint_b, sizeof endpoint_b, "tcp://127.0.0.1:%d", fct_h_free_port ());
      char *bargv[] = { (char *)compare_coord,
                        "--bind",
                        endpoint_b,
                        "--state",
                        (char *)fct_h_path (h, "coord-b-other"),
                        NULL };
      coord_b = fct_h_spawn (h, "coord-b-other", bargv);
    }
  /* The two-at-once leg's second blob: the same bytes, its last one
   * changed per round. */
  unsigned char *buf2 = malloc (n);
  if (!buf2)
    fct_h_fail (h, "no memory for %zu MB", mb);
  memcpy (buf2, buf, n);
  /* CPU seconds per leg, summed over the rounds: [raw, upload, download]
   * x [this process (the sender, or the downloader), the other end (the
   * raw copy's child, or the coordinator)] */
  double cpu[3][2] = { { 0 } };
  if (rounds > 16)
    rounds = 16;
  printf ("(b) %zu MB blob, 1 MiB chunks, 16 MiB credit, %d rounds (target >= 70 %% of raw TCP)\n",
          mb, rounds);
  for (int r = 0; r < rounds; r++)
    {
      buf[0] = (unsigned char)r;
      /* The digest is the uploader's job anyway (it names the blob): not timed. */
      uint8_t sha[FCT_SHA_LEN];
      fct_sha256 (buf, n, sha, &err);
      char rawp[32], downp[32];
      snprintf (rawp, sizeof rawp, "raw%d.bin", r);
      snprintf (downp, sizeof downp, "down%d.bin", r);
      trace ("raw");
      double c0 = self_cpu (), child = 0;
      raw[r] = raw_tcp_seconds (buf, n, fct_h_path (h, rawp), &child);
      double c1 = self_cpu ();
      cpu[0][0] += c1 - c0, cpu[0][1] += child;
      trace ("upload");
      proc_use_t k0 = proc_use (coord->pid);
      int64_t t0 = fct_h_now_ms ();
      bool present = false;
      if (fct_blob_put_mem (bc, buf, n, sha, NULL, &present, &err) != 0)
        fct_h_fail (h, "upload: %s", err.msg);
      if (present)
        fct_h_fail (h, "upload: the blob of round %d was already stored", r);
      up[r] = (fct_h_now_ms () - t0) / 1000.0;
      double c2 = self_cpu ();
      proc_use_t k1 = proc_use (coord->pid);
      cpu[1][0] += c2 - c1, cpu[1][1] += k1.cpu - k0.cpu;
      flt[0][0][r] = (double)(k1.faults - k0.faults) / (double)mb;
      trace ("download");
      t0 = fct_h_now_ms ();
      if (fct_blob_get_file (bc, sha, n, fct_h_path (h, downp), &err) != 0)
        fct_h_fail (h, "download: %s", err.msg);
      down[r] = (fct_h_now_ms () - t0) / 1000.0;
      proc_use_t k2 = proc_use (coord->pid);
      cpu[2][0] += self_cpu () - c2, cpu[2][1] += k2.cpu - k1.cpu;
      /* Two new blobs uploaded at once, each on its own connection (as
       * two workers' maps arrive): their bytes per second together
       * against one upload's, and how many cores the coordinator kept
       * busy (each upload on one of its blob store's threads). */
      trace ("upload x2");
      unsigned char *two[2] = { buf, buf2 };
      up2[r] = uploads_at_once (h, ctx, farm_endpoint, coord->pid, two, 2, n, 64 + 2 * r, &busy2[r],
                                &flt[0][1][r]);
      if (coord_b)
        {
          /* The same legs against the other build's coordinator (its own
           * store: the same bytes are new there). */
          trace ("other coordinator");
          up_b[r] = uploads_at_once (h, ctx, endpoint_b, coord_b->pid, two, 1, n, 128 + r,
                                     &busy_b[r], &flt[1][0][r]);
          up2_b[r] = uploads_at_once (h, ctx, endpoint_b, coord_b->pid, two, 2, n, 160 + 2 * r,
                                      &busy2_b[r], &flt[1][1][r]);
        }
      trace ("end");
      rup[r] = 100.0 * raw[r] / up[r];
      rdown[r] = 100.0 * raw[r] / down[r];
      printf ("    round %d: raw TCP copy + fsync %6.0f MB/s; upload %6.0f MB/s = %3.0f %%; "
              "download %6.0f MB/s = %3.0f %%; two uploads at once %6.0f MB/s together "
              "(%.2fx one), the coordinator %.2f cores busy\n",
              r + 1, mb / raw[r], mb / up[r], rup[r], mb / down[r], rdown[r], 2 * mb / up2[r],
              up[r] * 2 / up2[r], busy2[r]);
      if (coord_b)
        {
          ab1[r] = up_b[r] / up[r];
          ab2[r] = up2_b[r] / up2[r];
          printf ("             %s: upload %6.0f MB/s, two at once %6.0f MB/s together (the "
                  "coordinator %.2f cores busy); this build / that one: one upload %.2fx, two at "
                  "once %.2fx; coordinators' page faults per MB, one upload / two at once: this "
                  "%.0f / %.0f, that %.0f / %.0f\n",
                  compare_coord, mb / up_b[r], 2 * mb / up2_b[r], busy2_b[r], ab1[r], ab2[r],
                  flt[0][0][r], flt[0][1][r], flt[1][0][r], flt[1][1][r]);
        }
      fflush (stdout);
    }
  double x2[16];
  for (int r = 0; r < rounds; r++)
    x2[r] = up[r] * 2 / up2[r];
  qsort (x2, (size_t)rounds, sizeof *x2, by_value);
  qsort (busy2, (size_t)rounds, sizeof *busy2, by_value);
  qsort (rup, (size_t)rounds, sizeof *rup, by_value);
  qsort (rdown, (size_t)rounds, sizeof *rdown, by_value);
  printf (
      "    upload   (PUT, hash-verified, fsynced): median %3.0f %% of raw (range %.0f-%.0f %%)\n",
      rup[rounds / 2], rup[0], rup[rounds - 1]);
  printf (
      "    download (GET, hash-verified, fsynced): median %3.0f %% of raw (range %.0f-%.0f %%)\n",
      rdown[rounds / 2], rdown[0], rdown[rounds - 1]);
  printf ("    two uploads at once: median %.2fx the bytes per second of one (range "
          "%.2f-%.2f), the coordinator %.2f cores busy (range %.2f-%.2f)\n",
          x2[rounds / 2], x2[0], x2[rounds - 1], busy2[rounds / 2], busy2[0], busy2[rounds - 1]);
  if (coord_b)
    {
      qsort (ab1, (size_t)rounds, sizeof *ab1, by_value);
      qsort (ab2, (size_t)rounds, sizeof *ab2, by_value);
      qsort (busy2_b, (size_t)rounds, sizeof *busy2_b, by_value);
      printf ("    this build against %s: one upload median %.2fx as fast (range %.2f-%.2f); two "
              "at once median %.2fx (range %.2f-%.2f), that coordinator %.2f cores busy\n",
              compare_coord, ab1[rounds / 2], ab1[0], ab1[rounds - 1], ab2[rounds / 2], ab2[0],
              ab2[rounds - 1], busy2_b[rounds / 2]);
      fct_h_kill9 (coord_b);
    }
  /* CPU per MB moved, the CPU a farm spends beside its jobs: it competes
   * with the fits wherever the coordinator and workers share cores. */
  const double per = 1000.0 / ((double)mb * rounds);
  printf ("    CPU ms per MB (this end + other end): raw %.2f + %.2f = %.2f; upload %.2f + "
          "%.2f (coordinator) = %.2f; download %.2f + %.2f (coordinator) = %.2f\n",
          cpu[0][0] * per, cpu[0][1] * per, (cpu[0][0] + cpu[0][1]) * per, cpu[1][0] * per,
          cpu[1][1] * per, (cpu[1][0] + cpu[1][1]) * per, cpu[2][0] * per, cpu[2][1] * per,
          (cpu[2][0] + cpu[2][1]) * per);
  fflush (stdout);
  fct_blobclient_destroy (&bc);
  zmq_close (s);
  zmq_ctx_term (ctx);
  fct_h_kill9 (coord);
  free (buf);
  free (buf2);
}

/* Where one tile's time went, from STATUS scope job: the lease and done
 * events' times (wall-clock ms) and the RESULT report's "seconds" (inputs
 * fetched + fit) and time_s.total (the fit).  0 on success. */
typedef struct
{
  char worker[64];
  double start, end, fetch, fit, upload; /* start, end: s after t0_ms */
} tile_time_t;

static int
tile_time (fct_hc_t *hc, const char *job, int64_t t0_ms, tile_time_t *t)
{
  fct_json_t *root = NULL, *rep = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  int rc = -1;
  if (status_json (hc, FCT_SCOPE_JOB, job, &root) == 0)
    {
      const fct_json_t *j = fct_json_get (root, "job"), *ev = fct_json_get (j, "events");
      const char *report = fct_json_string (fct_json_get (j, "report"), NULL);
      double leased = -1, done = -1;
      for (size_t i = 0; i < fct_json_len (ev); i++)
        {
          const fct_json_t *e = fct_json_at (ev, i);
          const char *what = fct_json_string (fct_json_get (e, "what"), "");
          double at = fct_json_number (fct_json_get (e, "t"), -1);
          if (!strcmp (what, "leased"))
            leased = at;
          else if (!strcmp (what, "done"))
            done = at;
        }
      if (report && leased >= 0 && done >= leased
          && fct_json_parse (report, strlen (report), NULL, "report", &rep, &err) == 0)
        {
          double secs = fct_json_number (fct_json_get (rep, "seconds"), -1);
          double fit = fct_json_number (fct_json_get (fct_json_get (rep, "time_s"), "total"), -1);
          snprintf (t->worker, sizeof t->worker, "%s",
                    fct_json_string (fct_json_get (j, "result_worker"), "?"));
          t->start = (leased - (double)t0_ms) / 1000.0;
          t->end = (done - (double)t0_ms) / 1000.0;
          t->fetch = secs - fit;
          t->fit = fit;
          t->upload = (done - leased) / 1000.0 - secs;
          rc = secs >= 0 && fit >= 0 ? 0 : -1;
        }
    }
  fct_json_free (&rep);
  fct_json_free (&root);
  return rc;
}


/* The painting run's variant: the default, the flats listed instead of
 * the model (--compare-flats), workers with --prefetch 1
 * (--compare-prefetch), the coordinator with one ingest thread
 * (--compare-sync). */
enum
{
  V_DEFAULT,
  V_FLATS,
  V_PREFETCH,
  V_SYNC1,
  V_STREAMS1,
  V_COORD,
  V_COUNT
};
static const char *const V_TAG[V_COUNT]
    = { "", "-flats", "-prefetch", "-sync1", "-streams1", "-coord" };
static const char *const V_WHAT[V_COUNT]
    = { "",
        "flats listed (--no-flat-model)",
        "workers with --prefetch 1",
        "coordinator with sync_threads = 1",
        "workers with --transfer-streams 1",
        "the other build's coordinator (--compare-coordinator)" };

static void
remove_tree (fct_h_t *h, const char *rel)
{
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_rm_rf (fct_h_path (h, rel), &err) != 0)
    fprintf (stderr, "bench_farm: %s\n", err.msg);
}

static double
painting_run (fct_h_t *h, const char *cap, int workers, int round, int variant, double *cpu)
{
  bool flats = variant == V_FLATS;
  char state[64];
  snprintf (state, sizeof state, "coord-c%d-%d%s", workers, round, V_TAG[variant]);
  int port = fct_h_free_port ();
  snprintf (farm_endpoint, sizeof farm_endpoint, "tcp://127.0.0.1:%d", port);
  char *cargv[] = { variant == V_COORD ? (char *)compare_coord
                                       : (char *)fct_h_binpath (h, "facture-coordinator"),
                    "--bind",
                    farm_endpoint,
                    "--state",
                    (char *)fct_h_path (h, state),
                    variant == V_SYNC1 ? "--set" : NULL,
                    "sync_threads=1",
                    NULL };
  fct_proc_t *coord = fct_h_spawn (h, state, cargv);
  char agent[64];
  snprintf (agent, sizeof agent, "agent-c%d-%d%s", workers, round, V_TAG[variant]);
  char *aargv[] = { (char *)fct_h_binpath (h, "facture-capture"),
                    "import",
                    (char *)cap,
                    "--coordinator",
                    farm_endpoint,
                    "--state",
                    (char *)fct_h_path (h, agent),
                    flats ? "--no-flat-model" : NULL,
                    NULL };
  if (fct_h_run (h, agent, aargv, 120000) != 0)
    fct_h_fail (h, "import failed");
  fct_hc_t hc;
  fct_hc_open (&hc, farm_endpoint, 10);
  proc_use_t coord0 = proc_use (coord->pid);
  trace (workers == 1 ? "painting 1 worker" : "painting 2 workers");
  printf ("    round %d, %d worker%s%s%s:\n", round + 1, workers, workers > 1 ? "s" : "",
          variant ? ", " : "", V_WHAT[variant]);
  int64_t t0 = fct_h_now_ms ();
  struct timespec wall; /* the journal's event times are wall-clock ms */
  clock_gettime (CLOCK_REALTIME, &wall);
  int64_t t0_wall = (int64_t)wall.tv_sec * 1000 + wall.tv_nsec / 1000000;
  fct_proc_t *ws[2];
  for (int i = 0; i < workers; i++)
    {
      char name[64];
      snprintf (name, sizeof name, "worker-c%d-%d-r%d%s", workers, i, round, V_TAG[variant]);
      const char *keep = farm_worker_prefetch, *keep_streams = farm_worker_streams;
      if (variant == V_PREFETCH)
        farm_worker_prefetch = "1";
      if (variant == V_STREAMS1)
        farm_worker_streams = "1";
      ws[i] = farm_start_worker (h, name, "1", "1");
      farm_worker_prefetch = keep;
      farm_worker_streams = keep_streams;
    }
  /* The run ends at the last tile's "done" event (the journal's time of
   * its RESULT); the bench only asks every 250 ms whether it came, as a
   * STATUS costs the coordinator ~1-2 ms of the two cores the run is
   * measured on (20 a second would be 2-4 % of one core). */
  long done = 0;
  while (done < 8 && fct_h_now_ms () - t0 < 600000)
    {
      fct_h_sleep_ms (250);
      done = painting_done (&hc, "synth-5");
    }
  double s = (fct_h_now_ms () - t0) / 1000.0;
  proc_use_t cu = proc_use (coord->pid), wu[2];
  for (int i = 0; i < workers; i++)
    wu[i] = proc_use (ws[i]->pid);
  trace ("painting end");
  /* Each tile, in lease order: the first tile of each worker carries the
   * worker's fixed costs (flats fetched, flat model built, image library
   * loaded), paid once per worker in both runs. */
  if (done == 8)
    {
      tile_time_t tt[8];
      int n = 0;
      for (int r = 0; r < 2; r++)
        for (int c = 0; c < 4; c++)
          {
            char job[64];
            snprintf (job, sizeof job, "synth-5.r%02d_c%02d", r, c);
            if (tile_time (&hc, job, t0_wall, &tt[n]) == 0)
              n++;
          }
      for (int a = 0; a < n; a++) /* by start: 8 entries */
        for (int b = a + 1; b < n; b++)
          if (tt[b].start < tt[a].start)
            {
              tile_time_t x = tt[a];
              tt[a] = tt[b];
              tt[b] = x;
            }
      double end = 0;
      for (int i = 0; i < n; i++)
        {
          printf ("      tile %d %-14s leased at %5.2f s: fetch %.2f, fit %.2f, upload + result "
                  "%.2f s\n",
                  i + 1, tt[i].worker, tt[i].start, tt[i].fetch, tt[i].fit, tt[i].upload);
          if (tt[i].end > end)
            end = tt[i].end;
        }
      if (n == 8 && end > 0 && end <= s)
        s = end;
    }
  fct_hc_close (&hc);
  /* Where the CPU went while the clock ran: what the two-worker run has
   * to share between its two cores. */
  *cpu = cu.cpu - coord0.cpu;
  printf ("    %d worker%s: %.2f s; CPU s (minor page faults): coordinator %.2f (%lu)", workers,
          workers > 1 ? "s" : "", s, cu.cpu - coord0.cpu, cu.faults - coord0.faults);
  for (int i = 0; i < workers; i++)
    {
      printf (", worker %d %.2f (%lu)", i + 1, wu[i].cpu, wu[i].faults);
      *cpu += wu[i].cpu;
    }
  printf ("; %.2f cores busy\n", *cpu / s);
  fflush (stdout);
  for (int i = 0; i < workers; i++)
    fct_h_kill9 (ws[i]);
  fct_h_kill9 (coord);
  /* The run's store, agent state and worker folders (logs stay): with
   * full-size tiles a run leaves ~17 GB. */
  char rel[96];
  remove_tree (h, state);
  remove_tree (h, agent);
  for (int i = 0; i < workers; i++)
    {
      snprintf (rel, sizeof rel, "work-worker-c%d-%d-r%d%s", workers, i, round, V_TAG[variant]);
      remove_tree (h, rel);
    }
  return done == 8 ? s : -1;
}

/* The control of (c): the same 8 fits without the farm, in this process,
 * as a warm worker runs them (the capture's flat model read once
 * beforehand; fct_fit_tile with one thread, the maps
 * written as a worker writes them, scratch_outputs), by `streams` threads
 * at a time, each fitting its tiles one after the other.  One thread
 * against two is what this machine gives the fits themselves on its two
 * cores at that moment, with nothing fetched, uploaded or coordinated. */
typedef struct
{
  fct_h_t *h;
  const char *cap;
  const fct_flat_t *model;
  int first, step, failed;
} control_t;

static void *
control_main (void *arg)
{
  control_t *c = arg;
  for (int i = c->first; i < 8 && !c->failed; i += c->step)
    {
      char tile[1200], out[64];
      snprintf (tile, sizeof tile, "%s/tiles/r%02d_c%02d", c->cap, i / 4, i % 4);
      snprintf (out, sizeof out, "control-%d-%d", c->step, i);
      fct_fit_opts_t o;
      fct_fit_opts_default (&o);
      static const fct_log_t quiet = { NULL, FCT_LOG_WARN, "control" };
      o.threads = 1;
      o.log = &quiet;
      o.flat_model = c->model;
      o.scratch_outputs = true;
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_fit_tile (tile, fct_h_path (c->h, out), &o, &err) != 0)
        {
          fprintf (stderr, "bench_farm: control fit of %s: %s\n", tile, err.msg);
          c->failed = 1;
        }
    }
  return NULL;
}

static double
control_run (fct_h_t *h, const char *cap, const fct_flat_t *model, int streams)
{
  control_t c[2];
  pthread_t th[2];
  int started = 0;
  double t0 = fct_h_now_ms ();
  for (int s = 0; s < streams; s++)
    {
      c[s] = (control_t){ .h = h, .cap = cap, .model = model, .first = s, .step = streams };
      pthread_attr_t attr;
      pthread_attr_init (&attr);
      pthread_attr_setstacksize (&attr, (size_t)8 << 20);
      if (pthread_create (&th[s], &attr, control_main, &c[s]) == 0)
        started++;
      pthread_attr_destroy (&attr);
    }
  int failed = started != streams;
  for (int s = 0; s < started; s++)
    {
      pthread_join (th[s], NULL);
      failed |= c[s].failed;
    }
  double secs = (fct_h_now_ms () - t0) / 1000.0;
  for (int i = 0; i < 8; i++)
    {
      char out[64];
      snprintf (out, sizeof out, "control-%d-%d", streams, i);
      remove_tree (h, out);
    }
  printf ("    control, %d fit%s at a time in one process (no farm): %.2f s\n", streams,
          streams > 1 ? "s" : "", secs);
  fflush (stdout);
  return failed ? -1 : secs;
}

static void
bench_painting (fct_h_t *h, const char *size, const char *lights, const char *reuse, int rounds,
                const bool want[V_COUNT])
{
  static char cap[1024];
  snprintf (cap, sizeof cap, "%s", reuse ? reuse : fct_h_path (h, "capture8"));
  char *sargv[] = { (char *)fct_h_binpath (h, "facture"),
                    "synth",
                    cap,
                    "--tiles",
                    "4x2",
                    "--tile-size",
                    (char *)size,
                    "--lights",
                    (char *)lights,
                    "--seed",
                    "5",
                    "--quiet",
                    "--no-painting-truth",
                    "--no-ir",
                    NULL };
  if (!reuse && fct_h_run (h, "synth", sargv, 600000) != 0)
    fct_h_fail (h, "facture synth failed");
  /* The control's flat model: built by a first fit outside the clock
   * (the capture's cache), read once. */
  fct_flat_t *model = NULL;
  {
    char first[1200], cache[1200];
    snprintf (first, sizeof first, "%s/tiles/r00_c00", cap);
    char *argv[] = { (char *)fct_h_binpath (h, "facture"),
                     "fit",
                     first,
                     "--out",
                     (char *)fct_h_path (h, "control-first"),
                     "--threads",
                     "1",
                     "--log",
                     "warn",
                     NULL };
    if (fct_h_run (h, "control-first", argv, 120000) != 0)
      fct_h_fail (h, "the control's first fit failed");
    snprintf (cache, sizeof cache, "%s/.facture-cache/flat-%s.bin", cap, size);
    fct_err_t err;
    fct_err_clear (&err);
    if (fct_flat_load (cache, &model, &err) != 0)
      fct_h_fail (h, "control: %s", err.msg);
  }
  /* Best of each, the legs alternating: 1, 2 (then the same with the
   * flats listed), then the control's 1 and 2, per round. */
  double best[V_COUNT][2], best_cpu[2] = { 0, 0 }; /* [variant][workers - 1] */
  for (int v = 0; v < V_COUNT; v++)
    best[v][0] = best[v][1] = -1;
  double ctl[2] = { -1, -1 };
  for (int r = 0; r < rounds; r++)
    {
      for (int v = 0; v < V_COUNT; v++)
        for (int w = 1; w <= 2; w++)
          {
            if (!want[v])
              continue;
            double cpu = 0, t = painting_run (h, cap, w, r, v, &cpu);
            if (t > 0 && (best[v][w - 1] < 0 || t < best[v][w - 1]))
              {
                best[v][w - 1] = t;
                if (v == V_DEFAULT)
                  best_cpu[w - 1] = cpu;
              }
          }
      for (int w = 1; w <= 2; w++)
        {
          double t = control_run (h, cap, model, w);
          if (t > 0 && (ctl[w - 1] < 0 || t < ctl[w - 1]))
            ctl[w - 1] = t;
        }
    }
  printf ("(c) 8 tiles of %s x %s lights, single-threaded workers%s%s, best of %d (target >= "
          "1.8x)\n",
          size, lights, farm_worker_prefetch ? ", --prefetch " : "",
          farm_worker_prefetch ? farm_worker_prefetch : "", rounds);
  printf ("    1 worker: %.2f s   2 workers: %.2f s   speed-up %.2fx\n", best[0][0], best[0][1],
          best[0][0] / best[0][1]);
  printf ("    control, the same fits without the farm: 1 at a time %.2f s, 2 at a time %.2f s: "
          "the machine's own speed-up %.2fx; the farm's is %.0f %% of it\n",
          ctl[0], ctl[1], ctl[0] / ctl[1], 100 * (best[0][0] / best[0][1]) / (ctl[0] / ctl[1]));
  /* The speed-up is exactly 2 * e2 / u1 * C1 / C2, with C the CPU-s the
   * farm's processes used, u1 = C1 / T1 the cores the one-worker run kept
   * busy (above 1: its worker's map writer, transfers and the coordinator
   * run beside the fit on the second core) and e2 = C2 / (2 T2) the share
   * of the two cores the two-worker run kept busy. */
  if (best[0][0] > 0 && best[0][1] > 0 && best_cpu[0] > 0 && best_cpu[1] > 0)
    printf ("    = 2 x %.2f (share of the 2 cores busy, 2 workers) / %.2f (cores busy, 1 worker) x "
            "%.2f (CPU-s of 1 worker's run / 2 workers', %.2f / %.2f); with no core idle at all "
            "it would be %.2fx\n",
            best_cpu[1] / (2 * best[0][1]), best_cpu[0] / best[0][0], best_cpu[0] / best_cpu[1],
            best_cpu[0], best_cpu[1], 2 * best[0][0] / best_cpu[1]);
  fct_flat_destroy (&model);
  /* Each variant against the default: > 1 means the variant is faster. */
  for (int v = 1; v < V_COUNT; v++)
    if (want[v])
      printf ("    %s: 1 worker: %.2f s   2 workers: %.2f s   speed-up %.2fx; default / variant: "
              "1 worker %.2f, 2 workers %.2f\n",
              V_WHAT[v], best[v][0], best[v][1], best[v][0] / best[v][1],
              best[0][0] / best[v][0], best[0][1] / best[v][1]);
  fflush (stdout);
}

int
main (int argc, char **argv)
{
  long jobs = 2000;
  size_t mb = 256;
  const char *only = NULL, *slots = "32", *tile_size = "1224x816", *lights = "90";
  const char *capture = NULL;
  int rounds = 5, painting_rounds = 2;
  bool want[V_COUNT] = { true, false, false, false, false, false };
  for (int i = 1; i < argc; i++)
    {
      static const char *const FLAG[V_COUNT]
          = { NULL, "--compare-flats", "--compare-prefetch", "--compare-sync", "--compare-streams",
              NULL };
      bool flag = false;
      for (int v = 1; v < V_COUNT; v++)
        if (FLAG[v] && !strcmp (argv[i], FLAG[v]))
          want[v] = flag = true;
      if (flag)
        continue;
      if (i + 1 == argc)
        break;
      if (!strcmp (argv[i], "--jobs"))
        jobs = atol (argv[i + 1]);
      else if (!strcmp (argv[i], "--mb"))
        mb = (size_t)atol (argv[i + 1]);
      else if (!strcmp (argv[i], "--slots"))
        slots = argv[i + 1];
      else if (!strcmp (argv[i], "--only"))
        only = argv[i + 1];
      else if (!strcmp (argv[i], "--rounds"))
        rounds = atoi (argv[i + 1]);
      else if (!strcmp (argv[i], "--tile-size"))
        tile_size = argv[i + 1];
      else if (!strcmp (argv[i], "--lights"))
        lights = argv[i + 1];
      else if (!strcmp (argv[i], "--capture"))
        capture = argv[i + 1];
      else if (!strcmp (argv[i], "--worker-nice"))
        farm_worker_nice = argv[i + 1];
      else if (!strcmp (argv[i], "--prefetch"))
        farm_worker_prefetch = argv[i + 1];
      else if (!strcmp (argv[i], "--painting-rounds"))
        painting_rounds = atoi (argv[i + 1]);
      else if (!strcmp (argv[i], "--compare-coordinator"))
        want[V_COORD] = (compare_coord = argv[i + 1]) != NULL;
      i++;
    }
  fct_h_t h;
  fct_h_init (&h, "bench-farm");
  if (!only || strchr (only, 'a'))
    bench_noop (&h, jobs > 0 ? jobs : 2000, slots);
  if (!only || strchr (only, 'b'))
    bench_blob (&h, mb > 0 ? mb : 256, rounds > 0 ? rounds : 5);
  if (!only || strchr (only, 'c'))
    bench_painting (&h, tile_size, lights, capture,
                    painting_rounds < 1 ? 1 : (painting_rounds > 8 ? 8 : painting_rounds),
                    want);
  fct_h_cleanup (&h);
  return 0;
}
