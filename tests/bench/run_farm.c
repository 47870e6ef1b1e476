/* run_farm.c: what the embedded farm (`facture run`) costs over the fits it
 * runs, and against another build's `facture run`, side by side.
 *
 *   run_farm --capture CAP [--against OTHER_FACTURE] [--rounds R] [--dir DIR]
 *
 * Each round (default 3), on the same cores, one after the other:
 *   1. fits: `facture fit` of every tile of CAP in turn, all cores, the flat
 *      model from the capture's cache (a first fit outside the clock builds
 *      it): the same fits with no farm at all;
 *   2. `facture run CAP --out DIR/run` of this build (OUT removed first,
 *      outside the clock);
 *   3. with --against, the same `facture run` of the other build.
 * It prints each leg's wall time per round, the best of each, RUN_OVER_FITS
 * (this build's run / the fits), with --against RATIO other / this (> 1:
 * this build is faster), each run's peak RSS (wait4) and the bytes its OUT
 * takes on disk (blocks of each inode once: hard links count once).
 * The capture's photographs and flats stay in the page cache between legs
 * (each leg reads them once first), so every leg reads them from memory.
 * Exit status 0 when it ran (the figures are reported, not judged). */
#define _XOPEN_SOURCE 700
#include <errno.h>
#include <ftw.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "bench.h"
#include "facture/fs.h"
#include "facture/pool.h"

/* Runs argv with stdout and stderr to log; *secs wall, *rss_kb peak RSS
 * (may be NULL). */
static int
run (char *const argv[], const char *log, double *secs, long *rss_kb)
{
  fct_bench_child_t c = { 0 };
  int rc = fct_bench_run (argv, log, NULL, &c);
  *secs = c.secs;
  if (rss_kb)
    *rss_kb = c.rss_kb;
  return rc;
}

/* Bytes on disk under a folder, each inode once (nftw has no context
 * argument: the walk is single-threaded, so file-scope state will do). */
#define MAX_INODES 65536
static struct
{
  dev_t dev;
  ino_t ino;
} seen[MAX_INODES];
static size_t nseen;
static unsigned long long disk_bytes;

static int
count_one (const char *path, const struct stat *st, int flag, struct FTW *ftw)
{
  (void)path;
  (void)ftw;
  if (flag != FTW_F)
    return 0;
  for (size_t i = 0; i < nseen; i++)
    if (seen[i].dev == st->st_dev && seen[i].ino == st->st_ino)
      return 0;
  if (nseen < MAX_INODES)
    {
      seen[nseen].dev = st->st_dev;
      seen[nseen].ino = st->st_ino;
      nseen++;
    }
  disk_bytes += (unsigned long long)st->st_blocks * 512;
  return 0;
}

static double
disk_mb (const char *dir)
{
  nseen = 0;
  disk_bytes = 0;
  if (nftw (dir, count_one, 32, FTW_PHYS) != 0)
    return -1;
  return disk_bytes / 1e6;
}

typedef struct
{
  const char *name;
  double best, worst;
  long rss_kb;
  double disk;
} leg_t;

static void
keep (leg_t *l, double t)
{
  if (l->best < 0 || t < l->best)
    l->best = t;
  if (t > l->worst)
    l->worst = t;
}

int
main (int argc, char **argv)
{
  const char *cap = NULL, *other = NULL;
  char dir[1024] = "";
  int rounds = 3;
  for (int i = 1; i < argc; i++)
    {
      if (!strcmp (argv[i], "--capture") && i + 1 < argc)
        cap = argv[++i];
      else if (!strcmp (argv[i], "--against") && i + 1 < argc)
        other = argv[++i];
      else if (!strcmp (argv[i], "--rounds") && i + 1 < argc)
        rounds = atoi (argv[++i]);
      else if (!strcmp (argv[i], "--dir") && i + 1 < argc)
        snprintf (dir, sizeof dir, "%s", argv[++i]);
      else
        {
          fprintf (stderr, "usage: run_farm --capture CAP [--against OTHER_FACTURE] [--rounds R] "
                           "[--dir DIR]\n");
          return 2;
        }
    }
  if (!cap || rounds < 1 || rounds > 20)
    {
      fprintf (stderr, "run_farm: --capture CAP is needed, --rounds 1..20\n");
      return 2;
    }
  char facture[1100];
  if (fct_bench_sibling (facture, sizeof facture, "facture") != 0)
    return 1;
  if (!dir[0])
    {
      snprintf (dir, sizeof dir, "/tmp/fct-bench-run-XXXXXX");
      if (!mkdtemp (dir))
        return 1;
    }
  fct_err_t err;
  fct_err_clear (&err);
  char tilesdir[1100], log[1100], out[1100], fitout[1100];
  snprintf (tilesdir, sizeof tilesdir, "%s/tiles", cap);
  snprintf (log, sizeof log, "%s/legs.log", dir);
  snprintf (out, sizeof out, "%s/run", dir);
  snprintf (fitout, sizeof fitout, "%s/fit", dir);
  char **tiles = NULL;
  size_t ntiles = 0;
  if (fct_list_dirs (tilesdir, &tiles, &ntiles, &err) != 0 || ntiles == 0)
    {
      fprintf (stderr, "run_farm: %s: %s\n", tilesdir, ntiles ? err.msg : "no tiles");
      return 1;
    }
  setvbuf (stdout, NULL, _IOLBF, 0);
  printf ("run_farm: capture %s (%zu tiles), %d cores, in %s%s%s\n", cap, ntiles, fct_cpu_count (),
          dir, other ? ", against " : "", other ? other : "");
  /* The flat model's cache and the page cache, outside the clock. */
  {
    char tile[2200];
    snprintf (tile, sizeof tile, "%s/%s", tilesdir, tiles[0]);
    char *argv_fit[] = { facture, "fit", tile, "--out", fitout, "--log", "warn", NULL };
    double s;
    if (run (argv_fit, log, &s, NULL) != 0)
      {
        fprintf (stderr, "run_farm: the first fit failed (see %s)\n", log);
        return 1;
      }
  }
  leg_t fits = { "fits, no farm", -1, 0, 0, 0 }, mine = { "facture run (this build)", -1, 0, 0, 0 },
        theirs = { "facture run (other build)", -1, 0, 0, 0 };
  int status = 0;
  for (int r = 0; r < rounds && status == 0; r++)
    {
      double t = 0;
      for (size_t i = 0; i < ntiles && status == 0; i++)
        {
          char tile[2200];
          snprintf (tile, sizeof tile, "%s/%s", tilesdir, tiles[i]);
          char *argv_fit[] = { facture, "fit", tile, "--out", fitout, "--log", "warn", NULL };
          double s;
          long rss;
          if (run (argv_fit, log, &s, &rss) != 0)
            status = 1;
          t += s;
          if (rss > fits.rss_kb)
            fits.rss_kb = rss;
        }
      if (status)
        break;
      keep (&fits, t);
      printf ("  round %d: fits %.2f s", r + 1, t);
      leg_t *legs[2] = { &mine, &theirs };
      const char *bins[2] = { facture, other };
      for (int k = 0; k < (other ? 2 : 1) && status == 0; k++)
        {
          if (fct_is_dir (out) && fct_rm_rf (out, &err) != 0)
            {
              fprintf (stderr, "run_farm: %s\n", err.msg);
              status = 1;
              break;
            }
          char *argv_run[] = { (char *)bins[k], "run", (char *)cap, "--out", out, NULL };
          double s;
          long rss;
          if (run (argv_run, log, &s, &rss) != 0)
            {
              fprintf (stderr, "run_farm: %s run failed (see %s)\n", bins[k], log);
              status = 1;
              break;
            }
          keep (legs[k], s);
          if (rss > legs[k]->rss_kb)
            legs[k]->rss_kb = rss;
          legs[k]->disk = disk_mb (out);
          printf (", %s %.2f s", k ? "other's run" : "run", s);
        }
      printf ("\n");
    }
  if (status == 0)
    {
      const leg_t *all[3] = { &fits, &mine, &theirs };
      for (int k = 0; k < (other ? 3 : 2); k++)
        {
          printf ("  %-26s %7.2f s (best of %d; worst %.2f s), peak RSS %ld MiB", all[k]->name,
                  all[k]->best, rounds, all[k]->worst, all[k]->rss_kb / 1024);
          if (k)
            printf (", OUT on disk %.0f MB", all[k]->disk);
          printf ("\n");
        }
      printf ("RUN_OVER_FITS = %.2f (this build's facture run / the same fits without a farm)\n",
              mine.best / fits.best);
      if (other)
        printf ("RATIO other / this = %.2f (> 1: this build's facture run is faster); OUT on "
                "disk %.0f MB against %.0f MB\n",
                theirs.best / mine.best, mine.disk, theirs.disk);
    }
  fct_strv_free (&tiles, ntiles);
  if (fct_rm_rf (dir, &err) != 0)
    fprintf (stderr, "run_farm: %s\n", err.msg);
  return status;
}
