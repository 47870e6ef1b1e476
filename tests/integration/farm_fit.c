/* farm.fit: a 2x2 virtual painting through the farm, and through
 * `facture run`, against `facture fit` alone.
 *
 * `facture synth` makes a small capture (2x2 tiles of 160x120, 24 lights);
 * a coordinator, two workers (the second with --prefetch 1: it takes a
 * second job while it computes one) and `facture-capture import` process it;
 * every tile must be done and its outputs, fetched back through the blob
 * protocol, must be the very files `facture fit` writes on the capture:
 * the same names, PNGs byte for byte, EXR pixels bit for bit (tolerance 0:
 * the same code on the same bytes; EXR headers carry a DateTime, so the
 * files themselves are compared by pixels), and a report.json.  A second
 * import must submit nothing new (every SUBMIT 208) and upload no blob,
 * and the first must have uploaded each distinct file exactly once.
 * Then `facture run` on the same capture must give the same files again.
 * While the workers compute, their threads are sampled from /proc: a fit
 * must run 10 above the test's nice (the default `--nice`) while each
 * worker's main thread, its socket loop, stays at the test's.
 * Bounded: 120 s (synth and four fits on a shared 2-core machine). */
#include <dirent.h>
#include <errno.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/pool.h"
#include "facture/proto.h"
#include "facture/sha256.h"
#include "farm_common.h"

static const char *TILES[4] = { "r00_c00", "r00_c01", "r01_c00", "r01_c01" };

/* The nice value of thread tid of process pid, or -100 when it cannot be
 * read (the thread has ended). */
static int
thread_nice (int pid, const char *tid)
{
  char path[384];
  snprintf (path, sizeof path, "/proc/%d/task/%.256s/stat", pid, tid);
  fct_h_stat_t st;
  return fct_h_read_stat (path, &st) == 0 ? st.nice : -100;
}

typedef struct
{
  int pid[2];
  atomic_int stop;
  int max_nice, main_nice; /* the largest seen in any thread; the main threads' largest */
} nice_watch_t;

/* Samples every thread of both workers each millisecond until stop. */
static void *
watch_nice (void *arg)
{
  nice_watch_t *w = arg;
  w->max_nice = w->main_nice = -100;
  while (!atomic_load (&w->stop))
    {
      for (int i = 0; i < 2; i++)
        {
          char dir[64];
          snprintf (dir, sizeof dir, "/proc/%d/task", w->pid[i]);
          DIR *d = opendir (dir);
          if (!d)
            continue;
          struct dirent *e;
          while ((e = readdir (d)))
            if (e->d_name[0] != '.')
              {
                int v = thread_nice (w->pid[i], e->d_name);
                if (v > w->max_nice)
                  w->max_nice = v;
                if (atoi (e->d_name) == w->pid[i] && v > w->main_nice)
                  w->main_nice = v;
              }
          closedir (d);
        }
      usleep (1000);
    }
  return NULL;
}

/* 0 when dir b holds the same products as dir a; prints what differs. */
static int
same_products (const char *a, const char *b)
{
  char **fa = NULL, **fb = NULL;
  size_t na = 0, nb = 0;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_list_files (a, NULL, &fa, &na, &err) || fct_list_files (b, NULL, &fb, &nb, &err))
    {
      fprintf (stderr, "%s\n", err.msg);
      return -1;
    }
  int bad = 0;
  if (na != nb)
    {
      fprintf (stderr, "%s has %zu files, %s has %zu\n", a, na, b, nb);
      bad++;
    }
  for (size_t i = 0; i < na && i < nb; i++)
    {
      if (strcmp (fa[i], fb[i]) != 0)
        {
          fprintf (stderr, "file %zu: %s vs %s\n", i, fa[i], fb[i]);
          bad++;
          continue;
        }
      char pa[2048], pb[2048];
      snprintf (pa, sizeof pa, "%s/%s", a, fa[i]);
      snprintf (pb, sizeof pb, "%s/%s", b, fb[i]);
      size_t len = strlen (fa[i]);
      if (len > 4 && !strcmp (fa[i] + len - 4, ".exr"))
        {
          fct_image_t ia = { 0 }, ib = { 0 };
          if (fct_image_read (pa, 0, &ia, &err) || fct_image_read (pb, 0, &ib, &err))
            {
              fprintf (stderr, "%s\n", err.msg);
              bad++;
            }
          else if (ia.width != ib.width || ia.height != ib.height || ia.channels != ib.channels
                   || memcmp (ia.data, ib.data,
                              sizeof (float) * (size_t)ia.width * ia.height * ia.channels))
            {
              fprintf (stderr, "%s: pixels differ\n", pb);
              bad++;
            }
          fct_image_free (&ia);
          fct_image_free (&ib);
        }
      else if (strcmp (fa[i], "report.json") != 0)
        {
          char *da = NULL, *db = NULL;
          size_t la = 0, lb = 0;
          if (fct_read_file (pa, 1 << 28, &da, &la, &err)
              || fct_read_file (pb, 1 << 28, &db, &lb, &err) || la != lb
              || memcmp (da, db, la) != 0)
            {
              fprintf (stderr, "%s: bytes differ\n", pb);
              bad++;
            }
          free (da);
          free (db);
        }
    }
  fct_strv_free (&fa, na);
  fct_strv_free (&fb, nb);
  return bad ? -1 : 0;
}

/* How many of the four tiles of OUT/tiles differ from facture fit's in
 * ref/ (same_products). */
static int
run_tiles_differ (fct_h_t *h, const char *out)
{
  int bad = 0;
  for (int i = 0; i < 4; i++)
    {
      char a[1100], b[1200], rel[64];
      snprintf (rel, sizeof rel, "ref/%s", TILES[i]);
      snprintf (a, sizeof a, "%s", fct_h_path (h, rel));
      snprintf (b, sizeof b, "%s/tiles/%s", out, TILES[i]);
      if (same_products (a, b) != 0)
        {
          fprintf (stderr, "tile %s of %s differs from facture fit's\n", TILES[i], out);
          bad++;
        }
    }
  return bad;
}

/* Every file of OUT/tiles/<tile>/ for the four tiles: with `linked`, a
 * read-only hard link to the object of its SHA-256 in the run's blob store
 * (OUT/.farm/coordinator/blobs), the same inode; without, a file of its
 * own (downloaded: one link, writable).  The number of files that are not
 * so. */
/* The path of the first photograph of a tile folder. */
static void
first_photo (fct_h_t *h, const char *tile_dir, char *out, size_t cap)
{
  char **names = NULL;
  size_t n = 0;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_list_files (tile_dir, NULL, &names, &n, &err) != 0 || n == 0)
    fct_h_fail (h, "%s: no photographs (%s)", tile_dir, err.msg);
  snprintf (out, cap, "%s/%s", tile_dir, names[0]);
  fct_strv_free (&names, n);
}

/* Whether OUT's farm store holds a copy of the file (an object named by
 * its digest); -1 when the file cannot be read. */
static int
store_has_copy (const char *out, const char *file)
{
  uint8_t sha[FCT_SHA256_LEN];
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_sha256_file (file, sha, NULL, &err) != 0)
    return -1;
  char hex[2 * FCT_SHA_LEN + 1], obj[2400];
  fct_proto_hex (sha, hex);
  snprintf (obj, sizeof obj, "%s/.farm/coordinator/blobs/objects/%.2s/%s", out, hex, hex);
  struct stat st;
  return stat (obj, &st) == 0;
}

static int
check_links (const char *out, bool linked)
{
  int bad = 0;
  for (int i = 0; i < 4; i++)
    {
      char dir[1200];
      snprintf (dir, sizeof dir, "%s/tiles/%s", out, TILES[i]);
      char **names = NULL;
      size_t n = 0;
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_list_files (dir, NULL, &names, &n, &err) != 0 || n == 0)
        {
          fprintf (stderr, "%s: no files (%s)\n", dir, err.msg);
          bad++;
          continue;
        }
      for (size_t k = 0; k < n; k++)
        {
          char path[2400], obj[2400], hex[65];
          snprintf (path, sizeof path, "%s/%s", dir, names[k]);
          uint8_t sha[FCT_SHA256_LEN];
          struct stat sf, so;
          if (fct_sha256_file (path, sha, NULL, &err) != 0 || stat (path, &sf) != 0)
            {
              fprintf (stderr, "%s: %s\n", path, err.msg);
              bad++;
              continue;
            }
          for (int b = 0; b < FCT_SHA256_LEN; b++)
            snprintf (hex + 2 * b, 3, "%02x", sha[b]);
          snprintf (obj, sizeof obj, "%s/.farm/coordinator/blobs/objects/%.2s/%s", out, hex, hex);
          bool same = stat (obj, &so) == 0 && so.st_ino == sf.st_ino && so.st_dev == sf.st_dev;
          bool ok = linked ? same && sf.st_nlink >= 2 && (sf.st_mode & 0222) == 0
                           : !same && sf.st_nlink == 1 && (sf.st_mode & 0200) != 0;
          if (!ok)
            {
              fprintf (stderr, "%s: %s (links %lu, mode %o)\n", path,
                       linked ? "not a read-only link to its blob" : "not a file of its own",
                       (unsigned long)sf.st_nlink, (unsigned)(sf.st_mode & 0777));
              bad++;
            }
        }
      fct_strv_free (&names, n);
    }
  return bad;
}

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-fit");
  if (!fct_h_have_bin (&h, "facture-capture"))
    SKIP ("facture-capture not built");
  static char cap[1024];
  snprintf (cap, sizeof cap, "%s", fct_h_path (&h, "capture"));
  char *sargv[] = { (char *)fct_h_binpath (&h, "facture"),
                    "synth",
                    cap,
                    "--tiles",
                    "2x2",
                    "--tile-size",
                    "160x120",
                    "--lights",
                    "24",
                    "--seed",
                    "3",
                    "--quiet",
                    "--no-painting-truth",
                    "--no-ir",
                    "--threads",
                    "2",
                    NULL };
  if (fct_h_run (&h, "synth", sargv, 60000) != 0)
    fct_h_fail (&h, "facture synth failed");

  farm_start_coordinator (&h, fct_h_free_port (), NULL);
  fct_proc_t *w1 = farm_start_worker (&h, "worker-1", "1", "1");
  farm_worker_prefetch = "1"; /* worker-2 takes a second job while it computes */
  fct_proc_t *w2 = farm_start_worker (&h, "worker-2", "1", "1");
  farm_worker_prefetch = NULL;
  static nice_watch_t nw;
  nw.pid[0] = (int)w1->pid;
  nw.pid[1] = (int)w2->pid;
  pthread_t nwt;
  if (pthread_create (&nwt, NULL, watch_nice, &nw) != 0)
    fct_h_fail (&h, "cannot start the thread that samples the workers' nice values");
  char *aargv[] = { (char *)fct_h_binpath (&h, "facture-capture"),
                    "import",
                    cap,
                    "--coordinator",
                    farm_endpoint,
                    NULL };
  if (fct_h_run (&h, "agent", aargv, 60000) != 0)
    fct_h_fail (&h, "facture-capture import failed");
  fct_proc_t *agent = &h.procs[h.nprocs - 1];

  fct_hc_t hc;
  if (fct_hc_open (&hc, farm_endpoint, 10) != 0)
    fct_h_fail (&h, "client");
  static char jobn[4][64];
  const char *jobs[4];
  for (int i = 0; i < 4; i++)
    {
      snprintf (jobn[i], sizeof jobn[i], "synth-3.%s", TILES[i]);
      jobs[i] = jobn[i];
    }
  farm_wait_t wt = { &hc, jobs, 4, 0 };
  if (!fct_h_wait_until (farm_all_finished, &wt, 60000, 200))
    fct_h_fail (&h, "only %zu of 4 tiles finished", wt.finished);
  atomic_store (&nw.stop, 1);
  pthread_join (nwt, NULL);
  /* Exact: the workers start at this test's nice, and the default --nice
   * adds 10 (capped at 19) to their fits' threads. */
  int base = getpriority (PRIO_PROCESS, 0), want = base + 10 > 19 ? 19 : base + 10;
  if (nw.max_nice != want || nw.main_nice != base)
    fct_h_fail (&h, "workers' threads: highest nice %d (want %d), main threads' %d (want %d)",
                nw.max_nice, want, nw.main_nice, base);
  static fct_checker_t ck;
  fct_ck_init (&ck);
  farm_collect (&h, &hc, &ck, jobs, 4);
  fct_ck_report_t r;
  fct_ck_check (&ck, &r);
  if (!fct_ck_ok (&r) || r.done != 4)
    fct_h_fail (&h, "checker: %zu of 4 done", r.done);
  if (fct_h_log_count (w2, "+ 1 prefetched") != 1)
    fct_h_fail (&h, "worker-2 did not start with --prefetch 1");
  /* Whether worker-2 held a job waiting while it computed another depends
   * on the order of the leases; the results below must not. */
  printf ("worker-2 (--prefetch 1): a job waited for its compute slot %zu time(s)\n",
          fct_h_log_count (w2, "waiting for a compute slot"));

  /* Each distinct file uploaded once: 4 shared (painting.json, dome.lp,
   * dome.json, truth/synth.json) + the flat-field model the agent built
   * once from the 24 flats (sent in their place) + 4 x 24 photographs. */
  if (fct_h_log_count (agent, "101 blobs uploaded") != 1
      || fct_h_log_count (agent, "flat-field model of 24 flats for 160x120 tiles built") != 1)
    fct_h_fail (&h, "the first import did not build one flat-field model and upload exactly "
                    "101 blobs");
  /* Again: nothing new, nothing uploaded, the model found in the state. */
  if (fct_h_run (&h, "agent", aargv, 60000) != 0)
    fct_h_fail (&h, "second import failed");
  if (fct_h_log_count (agent, "status=208") != 4
      || fct_h_log_count (agent, " 0 blobs uploaded") != 1
      || fct_h_log_count (agent, "flat-field model of 24 flats for 160x120 tiles found") != 1)
    fct_h_fail (&h, "the second import was not a no-op (208 x4, 0 blobs, the model found)");

  int bad = 0;
  for (int i = 0; i < 4; i++)
    {
      char farm_dir[128], ref_dir[128], tile_dir[1100];
      snprintf (farm_dir, sizeof farm_dir, "farm/%s", TILES[i]);
      snprintf (ref_dir, sizeof ref_dir, "ref/%s", TILES[i]);
      static char fd[1024], rd[1024];
      snprintf (fd, sizeof fd, "%s", fct_h_path (&h, farm_dir));
      snprintf (rd, sizeof rd, "%s", fct_h_path (&h, ref_dir));
      if (fct_hc_fetch (&hc, jobs[i], fd) <= 0)
        fct_h_fail (&h, "fetching %s", jobs[i]);
      snprintf (tile_dir, sizeof tile_dir, "%s/tiles/%s", cap, TILES[i]);
      char *fargv[] = { (char *)fct_h_binpath (&h, "facture"),
                        "fit",
                        tile_dir,
                        "--out",
                        rd,
                        "--threads",
                        "1",
                        "--log",
                        "warn",
                        NULL };
      if (fct_h_run (&h, "fit", fargv, 60000) != 0)
        fct_h_fail (&h, "facture fit %s failed", TILES[i]);
      if (same_products (rd, fd) != 0)
        {
          fprintf (stderr, "tile %s: the farm's products differ from facture fit's\n", TILES[i]);
          bad++;
        }
    }
  fct_hc_close (&hc);
  if (bad)
    fct_h_fail (&h, "%d tile(s) differ", bad);

  /* The embedded farm gives the same files. */
  static char out[1024];
  snprintf (out, sizeof out, "%s", fct_h_path (&h, "run"));
  char *rargv[] = { (char *)fct_h_binpath (&h, "facture"),
                    "run",
                    cap,
                    "--out",
                    out,
                    "--workers",
                    "2",
                    "--threads",
                    "2",
                    "--log",
                    "info",
                    NULL };
  fct_proc_t *runp = fct_h_spawn (&h, "run", rargv);
  if (fct_h_wait (runp, 90000) != 0)
    fct_h_fail (&h, "facture run failed");
  /* --threads is a limit on the cores in all: split between the two. */
  size_t split = fct_h_log_count (runp, "1 slot(s) + 0 prefetched, 1 thread(s) per job");
  if (split != 2)
    fct_h_fail (&h, "facture run --workers 2 --threads 2: %zu of 2 workers with 1 thread", split);
  if (run_tiles_differ (&h, out) != 0)
    fct_h_fail (&h, "facture run: a tile differs from facture fit");
  /* The run's results are hard links to its blob store's objects (one
   * copy on disk), read-only as the objects are. */
  if (check_links (out, true) != 0)
    fct_h_fail (&h, "facture run: the results are not links to the blob store");
  /* Every tile done: the workers' folders (their blob caches) are gone. */
  for (int i = 1; i <= 2; i++)
    {
      char wdir[1200];
      snprintf (wdir, sizeof wdir, "%s/.farm/run-w%d", out, i);
      if (fct_is_dir (wdir))
        fct_h_fail (&h, "facture run: %s (a worker's cache) is left behind", wdir);
    }
  /* Every tile done: the store's copies of the capture's photographs are
   * deleted (the capture keeps them); the results are still there. */
  char photo[1400], tdir[1100];
  snprintf (tdir, sizeof tdir, "%s/tiles/%s", cap, TILES[0]);
  first_photo (&h, tdir, photo, sizeof photo);
  if (store_has_copy (out, photo) != 0 || fct_h_log_count (runp, "input copies") != 1)
    fct_h_fail (&h, "facture run: the store still holds a copy of %s when every tile is done",
                photo);
  /* Run again on the same OUT, with the defaults: nothing left to fit,
   * every tile's folder put in place again, the same files; without
   * --threads each of the two workers may use every core. */
  {
    char *dargv[] = {
      (char *)fct_h_binpath (&h, "facture"), "run", cap, "--out", out, "--log", "info", NULL
    };
    fct_proc_t *ap = fct_h_spawn (&h, "run-again", dargv);
    if (fct_h_wait (ap, 90000) != 0)
      fct_h_fail (&h, "facture run (again, on the same OUT) failed");
    char every[96];
    snprintf (every, sizeof every, "1 slot(s) + 0 prefetched, %d thread(s) per job",
              fct_cpu_count ());
    size_t n = fct_h_log_count (ap, every);
    if (n != 2)
      fct_h_fail (&h, "facture run by default: %zu of 2 workers with every core (%s)", n, every);
  }
  if (run_tiles_differ (&h, out) != 0)
    fct_h_fail (&h, "facture run again: a tile differs from facture fit");
  if (check_links (out, true) != 0)
    fct_h_fail (&h, "facture run again: the results are not links to the blob store");
  /* OUT/tiles on another file system (tmpfs): no link can cross it, so
   * the results are downloaded through the blob protocol instead, with
   * the same content. */
  {
    static char out2[1024], shm[64] = "/dev/shm/facture-farm-fit-XXXXXX";
    snprintf (out2, sizeof out2, "%s", fct_h_path (&h, "run-xfs"));
    struct stat s1, s2;
    fct_err_t err;
    fct_err_clear (&err);
    if (fct_mkdir_p (out2, &err) != 0)
      fct_h_fail (&h, "%s", err.msg);
    if (stat (out2, &s1) != 0 || !mkdtemp (shm) || stat (shm, &s2) != 0 || s1.st_dev == s2.st_dev)
      fprintf (stderr, "SKIP part: no /dev/shm on another file system; the download path of "
                       "facture run is not tested\n");
    else
      {
        char tiles[1100];
        snprintf (tiles, sizeof tiles, "%s/tiles", out2);
        if (symlink (shm, tiles) != 0)
          fct_h_fail (&h, "symlink %s: %s", tiles, strerror (errno));
        char *xargv[] = { (char *)fct_h_binpath (&h, "facture"), "run", cap, "--out", out2, NULL };
        int rc = fct_h_run (&h, "run-xfs", xargv, 90000);
        int wrong = rc != 0 || run_tiles_differ (&h, out2) != 0;
        wrong += !wrong && check_links (out2, false) != 0;
        fct_rm_rf (shm, &err);
        if (wrong)
          fct_h_fail (&h, "facture run with OUT/tiles on tmpfs: %s",
                      rc ? "failed" : "wrong results");
      }
  }
  /* A capture of one tile runs one worker with every core (a second
   * worker would hold a core that nothing uses). */
  {
    static char cap1[1024], out1[1024];
    snprintf (cap1, sizeof cap1, "%s", fct_h_path (&h, "cap1"));
    snprintf (out1, sizeof out1, "%s", fct_h_path (&h, "run1"));
    farm_synth (&h, cap1, "1x1", "4");
    char *oargv[] = { (char *)fct_h_binpath (&h, "facture"),
                      "run",
                      cap1,
                      "--out",
                      out1,
                      "--threads",
                      "2",
                      "--keep-inputs",
                      "--log",
                      "info",
                      NULL };
    fct_proc_t *p = fct_h_spawn (&h, "run1", oargv);
    if (fct_h_wait (p, 90000) != 0)
      fct_h_fail (&h, "facture run of a one-tile capture failed");
    size_t one = fct_h_log_count (p, "worker run-w1: 1 slot(s) + 0 prefetched, 2 thread(s)");
    size_t two = fct_h_log_count (p, "worker run-w2");
    fprintf (stderr, "one-tile run: %zu worker run-w1 with 2 threads, %zu lines of run-w2\n", one,
             two);
    if (one != 1 || two != 0)
      fct_h_fail (&h, "facture run of one tile: not one worker with both cores");
    /* --keep-inputs: the copies stay. */
    char photo1[1400], tdir1[1100];
    snprintf (tdir1, sizeof tdir1, "%s/tiles/r00_c00", cap1);
    first_photo (&h, tdir1, photo1, sizeof photo1);
    if (store_has_copy (out1, photo1) != 1)
      fct_h_fail (&h, "facture run --keep-inputs: the store's copy of %s is gone", photo1);
  }
  /* The flat-field model is built once for the capture by the import
   * step and shipped: every tile's fit was given it, none read the flats. */
  int given = 0;
  for (int i = 0; i < 4; i++)
    {
      char rp[1200];
      snprintf (rp, sizeof rp, "%s/tiles/%s/report.json", out, TILES[i]);
      char *txt = NULL;
      size_t len = 0;
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_read_file (rp, 1 << 24, &txt, &len, &err) != 0)
        fct_h_fail (&h, "%s", err.msg);
      given += strstr (txt, "\"flat_dir\": \"(given by the caller)\"") != NULL
               && strstr (txt, "\"albedo_calibrated\": true") != NULL;
      free (txt);
    }
  fprintf (stderr, "facture run: %d of 4 tiles were given the capture's flat-field model\n", given);
  if (given != 4)
    fct_h_fail (&h, "facture run: %d of 4 tiles were given the flat-field model", given);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
