/* rti_speed.c: what the RTI products cost, two ways side by side in one run.
 *
 *   rti_speed --capture CAP [--baseline FACTURE] [--reps N] [--threads N] [--no-web] [--keep]
 *
 * Runs `facture rti CAP/tiles/r00_c00` (HSH3 .rti, PTM-LRGB .ptm, both web
 * RTIs) alternately with two configurations, N times each (default 2):
 *   A  the baseline: --baseline FACTURE (for instance the last session's
 *      build/bin/facture), or else this build with FCT_RTI_KERNEL=generic
 *      (the portable kernels);
 *   B  this build (facture beside this program, or $FCT_BIN/facture).
 * For each run it reads report.json's "rti" object: "seconds" is the time
 * spent in the RTI sink (fitting, temporary file, quantisation, writers);
 * with a build that reports them, the stage times and the CPU seconds of
 * the sink's threads too.  It prints the medians, RATIO = A / B of the
 * sink's wall seconds and, when both report CPU seconds, RATIO_CPU = A / B
 * of those (less sensitive to other load on the machine; it does not count
 * waiting for the disk), and checks that the two
 * configurations wrote the same files: the bytes of tile.rti and tile.ptm
 * (count of differing bytes, largest difference; FMA rounding may move a
 * value across a code boundary, so a few one-code differences are
 * expected, never more than one code) and the web RTIs' info.json.
 * Whole-run wall and CPU seconds (wait4) are printed too, and RATIO_RUN:
 * since `facture rti` writes no maps, both builds do the same normal fit,
 * and the whole runs compare the RTI work wherever it runs (since the
 * accumulation reads the normal fit's blocks, inside the fit's tasks,
 * where the sink's own seconds are the hook's time stamps).  --no-web:
 * without the web RTIs (what issue 3's RTI_ADDS measures).
 * Exit status 0 when it ran and the files agree within one code, 1 otherwise.
 *
 *   rti_speed --io MB [--dir DIR]
 *
 * measures instead, side by side in one run, the CPU seconds of writing MB
 * megabytes as the RTI fit's temporary file and output files are written
 * (pwrite of 2 MiB blocks, then pread + punch of each block): into a file
 * in DIR (default $TMPDIR, then /tmp) in 2 MiB writes, the same in
 * 256 KiB pieces (what the writers do now), and into a memfd (where the
 * temporary records go now when they fit); each configuration three times,
 * alternating, medians and RATIO_IO lines printed.
 */
#define _GNU_SOURCE /* memfd_create, fallocate */
#include <fcntl.h>
#include <sys/mman.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "bench.h"
#include "facture/fs.h"
#include "facture/json.h"

#define MAX_REPS 9

/* One --io configuration: 0 file in 2 MiB writes, 1 file in 256 KiB
 * pieces, 2 memfd in 256 KiB pieces.  *wcpu, *rcpu: CPU seconds of the
 * writes and of the read-back with hole punching. */
static int
io_once (int kind, const char *dir, size_t bytes, char *buf, double *wcpu, double *rcpu)
{
  const size_t block = (size_t)2 << 20, piece = kind == 0 ? block : (size_t)256 << 10;
  int fd;
  if (kind == 2)
    fd = memfd_create ("rti-speed", MFD_CLOEXEC);
  else
    {
      char t[1200];
      snprintf (t, sizeof t, "%s/rti-speed-XXXXXX", dir);
      fd = mkstemp (t);
      if (fd >= 0)
        unlink (t);
    }
  if (fd < 0)
    {
      fprintf (stderr, "rti_speed --io: cannot create a file in %s: %s\n", dir, strerror (errno));
      return -1;
    }
  double c0 = fct_bench_clock (CLOCK_PROCESS_CPUTIME_ID);
  for (size_t off = 0; off < bytes; off += block)
    for (size_t d = 0; d < block; d += piece)
      if (pwrite (fd, buf + d, piece, (off_t)(off + d)) != (ssize_t)piece)
        {
          fprintf (stderr, "rti_speed --io: write failed: %s\n", strerror (errno));
          close (fd);
          return -1;
        }
  double c1 = fct_bench_clock (CLOCK_PROCESS_CPUTIME_ID);
  for (size_t off = 0; off < bytes; off += block)
    {
      if (pread (fd, buf, block, (off_t)off) != (ssize_t)block)
        {
          fprintf (stderr, "rti_speed --io: read failed: %s\n", strerror (errno));
          close (fd);
          return -1;
        }
      (void)fallocate (fd, FALLOC_FL_PUNCH_HOLE | FALLOC_FL_KEEP_SIZE, (off_t)off, (off_t)block);
    }
  double c2 = fct_bench_clock (CLOCK_PROCESS_CPUTIME_ID);
  close (fd);
  *wcpu = c1 - c0, *rcpu = c2 - c1;
  return 0;
}

static double median (double *v, int n);

static int
io_bench (long mb, const char *dir)
{
  size_t bytes = (size_t)mb << 20;
  bytes = (bytes + ((size_t)2 << 20) - 1) / ((size_t)2 << 20) * ((size_t)2 << 20);
  char *buf = malloc ((size_t)2 << 20);
  if (!buf)
    return 1;
  memset (buf, 0x5a, (size_t)2 << 20);
  static const char *const NAME[3] = { "file, 2 MiB writes", "file, 256 KiB pieces",
                                       "memfd, 256 KiB pieces" };
  double w[3][3], r[3][3];
  printf ("rti_speed --io: %zu MiB, file in %s, 3 runs of each, alternating\n", bytes >> 20, dir);
  for (int rep = 0; rep < 3; rep++)
    for (int k = 0; k < 3; k++)
      {
        if (io_once (k, dir, bytes, buf, &w[k][rep], &r[k][rep]) < 0)
          {
            free (buf);
            return 1;
          }
        printf ("  run %d %-22s write %.3f CPU-s, read + punch %.3f CPU-s\n", rep + 1, NAME[k],
                w[k][rep], r[k][rep]);
        sleep (1); /* let the freed pages settle between configurations */
      }
  double mw[3], mr[3];
  for (int k = 0; k < 3; k++)
    mw[k] = median (w[k], 3), mr[k] = median (r[k], 3);
  printf ("  medians: write %.3f / %.3f / %.3f CPU-s, read + punch %.3f / %.3f / %.3f\n", mw[0],
          mw[1], mw[2], mr[0], mr[1], mr[2]);
  printf ("RATIO_IO write, file 2 MiB / file 256 KiB pieces = %.2f\n", mw[1] > 0 ? mw[0] / mw[1] : 0);
  printf ("RATIO_IO write + read, file 2 MiB / memfd = %.2f\n",
          mw[2] + mr[2] > 0 ? (mw[0] + mr[0]) / (mw[2] + mr[2]) : 0);
  free (buf);
  return 0;
}

/* Runs argv (with FCT_RTI_KERNEL=generic when generic), waits; wall time,
 * and *cpu the child's user + system CPU seconds (wait4). */
static int
run (char *const argv[], bool generic, double *secs, double *cpu)
{
  const char *env[] = { "FCT_RTI_KERNEL", generic ? "generic" : NULL, NULL };
  fct_bench_child_t c = { 0 };
  int rc = fct_bench_run (argv, NULL, env, &c);
  *secs = c.secs;
  *cpu = c.cpu;
  return rc;
}

static const char *const STAGES[] = { "fit", "blocks", "temp_write", "temp_read", "quantise",
                                      "rti_ptm_files", "web", "close", NULL };

/* The sink's seconds from dir/report.json; prints the stages it has;
 * *cpu the CPU seconds of its threads when the build reports them, else -1. */
static double
sink_seconds (const char *dir, const char *label, double *cpu)
{
  *cpu = -1;
  char path[1200];
  snprintf (path, sizeof path, "%s/report.json", dir);
  fct_json_t *root = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_json_read_file (path, &root, &err) != 0)
    {
      fprintf (stderr, "rti_speed: %s\n", err.msg);
      return -1;
    }
  const fct_json_t *rti = fct_json_get (root, "rti");
  double s = fct_json_number (fct_json_get (rti, "seconds"), -1);
  const fct_json_t *ts = fct_json_get (rti, "time_s");
  printf ("    %s: sink %.2f s", label, s);
  if (ts)
    for (int i = 0; STAGES[i]; i++)
      printf (", %s %.2f", STAGES[i], fct_json_number (fct_json_get (ts, STAGES[i]), 0));
  const fct_json_t *cs = fct_json_get (rti, "cpu_s");
  if (cs)
    {
      double a = fct_json_number (fct_json_get (cs, "fit"), 0);
      double b = fct_json_number (fct_json_get (cs, "end"), 0);
      printf ("; CPU s: strips %.2f, end %.2f", a, b);
      *cpu = a + b;
    }
  printf ("\n");
  fct_json_free (&root);
  return s;
}

static int
cmp_double (const void *a, const void *b)
{
  double x = *(const double *)a, y = *(const double *)b;
  return x < y ? -1 : x > y;
}

static double
median (double *v, int n)
{
  qsort (v, (size_t)n, sizeof *v, cmp_double);
  return n % 2 ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2;
}

/* Byte comparison of dA/name and dB/name: 0 when the same size and every
 * byte within one code. */
static int
compare (const char *da, const char *db, const char *name)
{
  char pa[1200], pb[1200];
  snprintf (pa, sizeof pa, "%s/%s", da, name);
  snprintf (pb, sizeof pb, "%s/%s", db, name);
  char *a = NULL, *b = NULL;
  size_t na = 0, nb = 0;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_read_file (pa, (size_t)4 << 30, &a, &na, &err) != 0
      || fct_read_file (pb, (size_t)4 << 30, &b, &nb, &err) != 0)
    {
      fprintf (stderr, "rti_speed: %s\n", err.msg);
      free (a);
      return -1;
    }
  int rc = 0;
  if (na != nb)
    {
      printf ("  %s: sizes differ (%zu, %zu bytes)\n", name, na, nb);
      rc = -1;
    }
  else
    {
      size_t diff = 0;
      int worst = 0;
      for (size_t i = 0; i < na; i++)
        if (a[i] != b[i])
          {
            int d = abs ((int)(unsigned char)a[i] - (int)(unsigned char)b[i]);
            diff++;
            worst = d > worst ? d : worst;
          }
      printf ("  %s: %zu bytes, %zu differ (%.2g %%), largest difference %d\n", name, na, diff,
              na ? 100.0 * (double)diff / (double)na : 0.0, worst);
      /* text files (info.json) must be identical; binary ones within a code */
      if (strstr (name, ".json") ? diff > 0 : worst > 1)
        rc = -1;
    }
  free (a);
  free (b);
  return rc;
}

int
main (int argc, char **argv)
{
  const char *cap = NULL, *baseline = NULL, *iodir = NULL;
  long io_mb = 0;
  int reps = 2, threads = 0;
  bool keep = false, no_web = false;
  for (int i = 1; i < argc; i++)
    {
      if (!strcmp (argv[i], "--capture") && i + 1 < argc)
        cap = argv[++i];
      else if (!strcmp (argv[i], "--baseline") && i + 1 < argc)
        baseline = argv[++i];
      else if (!strcmp (argv[i], "--reps") && i + 1 < argc)
        reps = atoi (argv[++i]);
      else if (!strcmp (argv[i], "--threads") && i + 1 < argc)
        threads = atoi (argv[++i]);
      else if (!strcmp (argv[i], "--keep"))
        keep = true;
      else if (!strcmp (argv[i], "--no-web"))
        no_web = true;
      else if (!strcmp (argv[i], "--io") && i + 1 < argc)
        io_mb = atol (argv[++i]);
      else if (!strcmp (argv[i], "--dir") && i + 1 < argc)
        iodir = argv[++i];
      else
        {
          fprintf (stderr, "usage: rti_speed --capture CAP [--baseline FACTURE] [--reps N] "
                           "[--threads N] [--no-web] [--keep]\n       rti_speed --io MB [--dir DIR]\n");
          return 2;
        }
    }
  if (io_mb < 0 || io_mb > 16384)
    {
      fprintf (stderr, "rti_speed: --io MB must be 1..16384\n");
      return 2;
    }
  if (io_mb > 0)
    {
      const char *t = getenv ("TMPDIR");
      return io_bench (io_mb, iodir ? iodir : (t && *t ? t : "/tmp"));
    }
  if (!cap || reps < 1 || reps > MAX_REPS || threads < 0 || threads > 1024)
    {
      fprintf (stderr, "rti_speed: --capture CAP is needed; --reps 1..%d\n", MAX_REPS);
      return 2;
    }
  char facture[1100];
  if (fct_bench_sibling (facture, sizeof facture, "facture") != 0)
    return 1;
  char dir[64] = "/tmp/fct-rti-speed-XXXXXX";
  if (!mkdtemp (dir))
    return 1;
  char tile[1200], da[1100], db[1100], th[16];
  snprintf (tile, sizeof tile, "%s/tiles/r00_c00", cap);
  snprintf (da, sizeof da, "%s/a", dir);
  snprintf (db, sizeof db, "%s/b", dir);
  snprintf (th, sizeof th, "%d", threads);
  char *argv_a[] = { (char *)(baseline ? baseline : facture), "rti", tile, "--out", da,
                     "--threads", th, "--log", "warn", no_web ? "--no-web" : NULL, NULL };
  char *argv_b[] = { facture, "rti", tile, "--out", db, "--threads", th, "--log", "warn",
                     no_web ? "--no-web" : NULL, NULL };
  setvbuf (stdout, NULL, _IOLBF, 0);
  printf ("rti_speed: %s, A = %s, B = %s, %d runs each, alternating\n", tile,
          baseline ? baseline : "this build, FCT_RTI_KERNEL=generic", facture, reps);
  double sa[MAX_REPS], sb[MAX_REPS], wa[MAX_REPS], wb[MAX_REPS], ca[MAX_REPS], cb[MAX_REPS];
  double ua[MAX_REPS], ub[MAX_REPS];
  int status = 1;
  for (int r = 0; r < reps; r++)
    {
      if (run (argv_a, baseline == NULL, &wa[r], &ua[r]) != 0 || (sa[r] = sink_seconds (da, "A", &ca[r])) < 0)
        {
          fprintf (stderr, "rti_speed: run A failed\n");
          goto done;
        }
      if (run (argv_b, false, &wb[r], &ub[r]) != 0 || (sb[r] = sink_seconds (db, "B", &cb[r])) < 0)
        {
          fprintf (stderr, "rti_speed: run B failed\n");
          goto done;
        }
      printf ("  run %d: A %.2f s wall / %.2f CPU-s, B %.2f s wall / %.2f CPU-s\n", r + 1, wa[r],
              ua[r], wb[r], ub[r]);
    }
  double ma = median (sa, reps), mb = median (sb, reps);
  printf ("  median sink seconds: A %.2f, B %.2f; whole runs A %.2f, B %.2f s wall\n", ma, mb,
          median (wa, reps), median (wb, reps));
  printf ("RATIO rti sink A/B = %.2f (wall seconds: depends on what else runs)\n",
          mb > 0 ? ma / mb : 0);
  if (ca[0] >= 0 && cb[0] >= 0)
    {
      double xa = median (ca, reps), xb = median (cb, reps);
      printf ("RATIO_CPU rti sink A/B = %.2f (CPU seconds of the sink's threads: %.2f, %.2f)\n",
              xb > 0 ? xa / xb : 0, xa, xb);
    }
  /* Whole runs: `facture rti` of both builds does the same normal fit
   * (no maps) beside the RTI work, so the difference of whole runs is what
   * the RTI work costs in each, also where one does it inside the normal
   * fit's tasks (the kernel's blocks), which the sink's own seconds
   * cannot show side by side. */
  {
    double xa = median (ua, reps), xb = median (ub, reps);
    double ya = median (wa, reps), yb = median (wb, reps);
    printf ("RATIO_RUN facture rti A/B = %.2f wall (%.2f, %.2f s), %.2f CPU (%.2f, %.2f CPU-s)\n",
            yb > 0 ? ya / yb : 0, ya, yb, xb > 0 ? xa / xb : 0, xa, xb);
  }
  int bad = 0;
  bad |= compare (da, db, "tile.rti");
  bad |= compare (da, db, "tile.ptm");
  if (!no_web)
    {
      bad |= compare (da, db, "web-hsh/info.json");
      bad |= compare (da, db, "web-ptm/info.json");
    }
  printf ("FILES %s\n", bad ? "DIFFER by more than one code" : "agree within one code");
  status = bad ? 1 : 0;
done:
  {
    fct_err_t err;
    fct_err_clear (&err);
    if (!keep)
      fct_rm_rf (dir, &err);
    else
      printf ("kept %s\n", dir);
  }
  return status;
}
