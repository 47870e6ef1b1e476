/* fit_tile.c: the tile-fit benchmark of issue 2.
 *
 *   fit_tile [--size WxH] [--threads N] [--dir DIR] [--keep] [--capture CAP] [--rounds R]
 *            [--against OTHER_FACTURE]
 *
 * --capture CAP uses an existing capture folder (its tiles/r00_c00 and
 * flat/) instead of making one; --size is then ignored.
 * Makes a one-tile virtual painting (default full size, 4896x3263, 90 JPEGs)
 * with `facture synth`, then in the same run, on the same cores:
 *   1. decode only: every JPEG of the tile read whole through the same
 *      image adapter in 64-row strips, in parallel over the images on a
 *      pool of all cores, as 8-bit RGB codes (fct_image_reader_read_rows_u8:
 *      libjpeg writes straight into the buffer).  The fit reads its 8-bit
 *      photographs the same way, so this is the fastest decode of the same
 *      JPEGs through the same adapter; until the fit did, this leg read
 *      float RGB (fct_image_reader_read_rows), a slower baseline;
 *   2. `facture fit` of the tile, twice: the first run builds the capture's
 *      flat-field model (decoding the 90 flats too) and caches it, the
 *      second reads the cache — the steady state of a capture's many tiles;
 *   3. the same warm fit with `--rti --no-web` (HSH3 .rti + PTM-LRGB: what
 *      issue 3 measures, RTI_ADDS, target <= 25 %) and with `--rti` (the
 *      web RTIs too: RTI_WEB_ADDS);
 *   4. the floor under the ratio: the same warm fit with `--method lsq`
 *      (plain least squares, the cheapest photometric stereo there is, every
 *      map still written: RATIO_LSQ), and the best warm fit's wall time less
 *      its kernel stage (time_s.fit of its report: what the ratio would be
 *      if the photometric-stereo kernel cost nothing, RATIO_NO_KERNEL).
 * With --against, another build's `facture fit` (its warm fit, the same
 * arguments) is a fifth leg of the rounds: RATIO other / this.
 * The decode leg and the warm runs are repeated --rounds times (default
 * 3; the fits interleaved: fit, --rti --no-web, --rti, --method lsq, fit, ...) and each
 * figure is the best of its rounds, printed with the worst.
 * It prints the wall times, the ratios fit / decode (the target is
 * <= 1.5 for the steady state) and the fit's peak RSS (target <= 2 GiB),
 * measured by wait4 on the fit process, and the fit's own stage times.
 * Exit status 0 when it ran (the figures are reported, not judged), 1 when
 * something failed.
 */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "bench.h"
#include "facture/alloc.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/json.h"
#include "facture/pool.h"

/* Runs argv, waits; *secs wall time, *rss_kb (may be NULL) peak RSS of the
 * child. */
static int
run (char *const argv[], double *secs, long *rss_kb)
{
  fct_bench_child_t c = { 0 };
  int rc = fct_bench_run (argv, NULL, NULL, &c);
  *secs = c.secs;
  if (rss_kb)
    *rss_kb = c.rss_kb;
  return rc;
}

static void
print_stage_times (const char *report)
{
  char *text = NULL;
  size_t len = 0;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_read_file (report, 1 << 24, &text, &len, &err) != 0)
    return;
  const char *t = strstr (text, "\"time_s\"");
  if (t)
    {
      const char *e = strchr (t, '}');
      printf ("  fit stages: %.*s\n", (int)(e ? e - t + 1 : 200), t);
    }
  const char *m = strstr (text, "\"memory\"");
  if (m)
    {
      const char *e = strchr (m, '}');
      printf ("  fit memory: %.*s\n", (int)(e ? e - m + 1 : 200), m);
    }
  free (text);
}

/* One stage time (seconds) of a fit's report.json; -1 when absent. */
static double
stage_time (const char *report, const char *stage)
{
  char *text = NULL;
  size_t len = 0;
  fct_json_t *root = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  double v = -1;
  if (fct_read_file (report, 1 << 24, &text, &len, &err) == 0
      && fct_json_parse (text, len, NULL, report, &root, &err) == 0)
    v = fct_json_number (fct_json_get (fct_json_get (root, "time_s"), stage), -1);
  fct_json_free (&root);
  free (text);
  return v;
}

int
main (int argc, char **argv)
{
  int w = 4896, h = 3263, threads = 0, rounds = 3;
  bool keep = false;
  char dir[1024] = "", given[1024] = "", against[1024] = "";
  for (int i = 1; i < argc; i++)
    {
      if (!strcmp (argv[i], "--size") && i + 1 < argc && sscanf (argv[i + 1], "%dx%d", &w, &h) == 2)
        i++;
      else if (!strcmp (argv[i], "--threads") && i + 1 < argc)
        threads = atoi (argv[++i]);
      else if (!strcmp (argv[i], "--dir") && i + 1 < argc)
        snprintf (dir, sizeof dir, "%s", argv[++i]);
      else if (!strcmp (argv[i], "--keep"))
        keep = true;
      else if (!strcmp (argv[i], "--capture") && i + 1 < argc)
        snprintf (given, sizeof given, "%s", argv[++i]);
      else if (!strcmp (argv[i], "--rounds") && i + 1 < argc)
        rounds = atoi (argv[++i]);
      else if (!strcmp (argv[i], "--against") && i + 1 < argc)
        snprintf (against, sizeof against, "%s", argv[++i]);
      else
        {
          fprintf (stderr, "usage: fit_tile [--size WxH] [--threads N] [--dir DIR] [--keep] "
                           "[--capture CAP] [--rounds R] [--against OTHER_FACTURE]\n");
          return 2;
        }
    }
  if (w < 16 || h < 16 || w > 20000 || h > 20000)
    {
      fprintf (stderr, "fit_tile: --size %dx%d is outside 16..20000\n", w, h);
      return 2;
    }
  if (rounds < 1 || rounds > 20)
    {
      fprintf (stderr, "fit_tile: --rounds %d is outside 1..20\n", rounds);
      return 2;
    }
  char facture[1100];
  if (fct_bench_sibling (facture, sizeof facture, "facture") != 0)
    return 1;
  if (!dir[0])
    {
      snprintf (dir, sizeof dir, "/tmp/fct-bench-XXXXXX");
      if (!mkdtemp (dir))
        return 1;
    }
  char cap[1100], tile[1200], out1[1100], out2[1100], sz[32], th[16];
  if (given[0])
    snprintf (cap, sizeof cap, "%s", given);
  else
    snprintf (cap, sizeof cap, "%s/cap", dir);
  snprintf (tile, sizeof tile, "%s/tiles/r00_c00", cap);
  snprintf (out1, sizeof out1, "%s/fit1", dir);
  snprintf (out2, sizeof out2, "%s/fit2", dir);
  snprintf (sz, sizeof sz, "%dx%d", w, h);
  snprintf (th, sizeof th, "%d", threads);
  fct_err_t err;
  fct_err_clear (&err);
  int status = 1;
  double t_synth = 0, t_dec = 0, t_fit1 = 0, t_fit2 = 0;
  long rss1 = 0, rss2 = 0;
  char **names = NULL;
  size_t count = 0;

  setvbuf (stdout, NULL, _IOLBF, 0);
  if (given[0])
    printf ("fit_tile: capture %s, %d cores, in %s\n", cap,
            threads > 0 ? threads : fct_cpu_count (), dir);
  else
    {
      printf ("fit_tile: %dx%d, %d cores, in %s\n", w, h, threads > 0 ? threads : fct_cpu_count (),
              dir);
      char *synth_argv[] = { facture,       "synth", cap,       "--tiles", "1x1",
                             "--tile-size", sz,      "--quiet", "--no-ir", "--no-painting-truth",
                             "--threads",   th,      NULL };
      if (run (synth_argv, &t_synth, NULL) != 0)
        {
          fprintf (stderr, "fit_tile: facture synth failed\n");
          goto done;
        }
      printf ("  synth: %.2f s\n", t_synth);
    }

  /* 1. Decode only. */
  static const char *const exts[] = { "jpg", "jpeg", NULL };
  if (fct_list_files (tile, exts, &names, &count, &err) != 0 || count == 0)
    {
      fprintf (stderr, "fit_tile: %s: no JPEGs (%s)\n", tile, err.msg);
      goto done;
    }
  {
    fct_pool_t *pool = NULL;
    if (fct_pool_new (threads, &pool, &err) != 0)
      goto done;
    int nt = fct_pool_threads (pool);
    fct_bench_decode_t d = { .rows = 64, .cap = (size_t)64 * w * 3 };
    d.paths = calloc (count, sizeof *d.paths);
    d.buf = calloc ((size_t)nt, sizeof *d.buf);
    bool ok = d.paths && d.buf;
    for (size_t k = 0; ok && k < count; k++)
      {
        char p[1400];
        snprintf (p, sizeof p, "%s/%s", tile, names[k]);
        ok = (d.paths[k] = strdup (p)) != NULL;
      }
    for (int t = 0; ok && t < nt; t++)
      ok = (d.buf[t] = fct_alloc_array ((size_t)d.rows * w * 3, 1, "decode buffer", &err)) != NULL;
    t_dec = 1e30;
    for (int r = 0; ok && r < rounds; r++)
      {
        double t0 = fct_bench_clock (CLOCK_MONOTONIC);
        ok = fct_pool_for (pool, count, 1, fct_bench_decode_task, &d, &err) == 0;
        double t = fct_bench_clock (CLOCK_MONOTONIC) - t0;
        t_dec = t < t_dec ? t : t_dec;
      }
    for (size_t k = 0; d.paths && k < count; k++)
      free (d.paths[k]);
    for (int t = 0; d.buf && t < nt; t++)
      free (d.buf[t]);
    free (d.paths);
    free (d.buf);
    fct_pool_destroy (&pool);
    if (!ok)
      {
        fprintf (stderr, "fit_tile: decode failed: %s\n", err.msg);
        goto done;
      }
  }
  printf ("  decode only (%zu JPEGs, same adapter, 8-bit codes, all cores): %.2f s (best of %d)\n",
          count, t_dec, rounds);

  /* 2. The fit, cold (builds and caches the flat model) and warm.  The
   * cache of an earlier run goes first, so that the first fit is cold. */
  {
    char cache[1200];
    snprintf (cache, sizeof cache, "%s/.facture-cache", cap);
    if (fct_is_dir (cache))
      fct_rm_rf (cache, &err);
    fct_err_clear (&err);
  }
  /* Then rounds of the warm fit and the two RTI runs, interleaved, each
   * figure the best of its rounds (this VM's speed wanders by 10-30 %
   * between runs a minute apart; the best is the least disturbed):
   *   fit --rti --no-web: HSH3 .rti + PTM-LRGB, what issue 3 measures
   *     ("what fitting HSH3 + PTM adds", RTI_ADDS, <= 25 %);
   *   fit --rti: the web RTIs too, the command's default (RTI_WEB_ADDS). */
  char *fit1[] = { facture, "fit", tile, "--out", out1, "--threads", th, "--log", "warn", NULL };
  if (run (fit1, &t_fit1, &rss1) != 0)
    {
      fprintf (stderr, "fit_tile: facture fit failed\n");
      goto done;
    }
  printf ("  fit, flat model built and cached: %.2f s, peak RSS %.0f MiB\n", t_fit1, rss1 / 1024.0);
  enum
  {
    LEGS = 5
  };
  static const char *const what[LEGS]
      = { "fit, flat model from the cache", "fit --rti --no-web (HSH3 .rti + PTM-LRGB)",
          "fit --rti (HSH3 .rti + PTM-LRGB + web RTIs)", "fit --method lsq (plain least squares)",
          "the other build's fit (--against)" };
  static const char *const extra[LEGS][3] = { { NULL },
                                              { "--rti", "--no-web", NULL },
                                              { "--rti", NULL },
                                              { "--method", "lsq", NULL },
                                              { NULL } };
  double best[LEGS] = { 1e30, 1e30, 1e30, 1e30, 1e30 }, worst[LEGS] = { 0 };
  long rss_other = 0;
  for (int r = 0; r < rounds; r++)
    for (int leg = 0; leg < (against[0] ? LEGS : LEGS - 1); leg++)
      {
        char *argv3[] = { leg == 4 ? against : facture,
                          "fit",
                          tile,
                          "--out",
                          out2,
                          "--threads",
                          th,
                          "--log",
                          "warn",
                          (char *)extra[leg][0],
                          (char *)extra[leg][1],
                          NULL };
        double t = 0;
        long rss = 0;
        if (run (argv3, &t, &rss) != 0)
          {
            fprintf (stderr, "fit_tile: %s failed\n", what[leg]);
            goto done;
          }
        if (leg == 0 && t < best[0])
          {
            /* the stage times of the best warm fit */
            char from[1200], to[1200];
            snprintf (from, sizeof from, "%s/report.json", out2);
            snprintf (to, sizeof to, "%s/report-best.json", dir);
            (void)rename (from, to);
          }
        best[leg] = t < best[leg] ? t : best[leg];
        worst[leg] = t > worst[leg] ? t : worst[leg];
        if (leg == 4)
          rss_other = rss > rss_other ? rss : rss_other;
        else
          rss2 = rss > rss2 ? rss : rss2;
      }
  t_fit2 = best[0];
  for (int leg = 0; leg < (against[0] ? LEGS : LEGS - 1); leg++)
    printf ("  %-44s %.2f s (best of %d; worst %.2f s)\n", what[leg], best[leg], rounds,
            worst[leg]);
  char rep[1200];
  snprintf (rep, sizeof rep, "%s/report-best.json", dir);
  print_stage_times (rep);
  double kernel = stage_time (rep, "fit"), read = stage_time (rep, "read_decode");
  printf ("RATIO fit/decode = %.2f (steady state, target <= 1.5); first tile of a capture %.2f\n",
          t_fit2 / t_dec, t_fit1 / t_dec);
  printf ("RATIO_LSQ = %.2f (fit --method lsq / decode: the cheapest photometric stereo, every map "
          "written)\n",
          best[3] / t_dec);
  if (kernel >= 0 && read >= 0)
    printf ("RATIO_NO_KERNEL = %.2f (the best fit less its kernel stage of %.2f s, / decode); read "
            "stage / decode = %.2f\n",
            (t_fit2 - kernel) / t_dec, kernel, read / t_dec);
  printf ("RTI_ADDS = %.0f %% of the fit time (HSH3 + PTM: fit --rti --no-web / fit - 1, target "
          "<= 25 %%)\n",
          100 * (best[1] / t_fit2 - 1));
  printf ("RTI_WEB_ADDS = %.0f %% (with the web RTIs as well: fit --rti / fit - 1)\n",
          100 * (best[2] / t_fit2 - 1));
  printf ("PEAK_RSS = %.0f MiB (target <= 2048)\n", (rss1 > rss2 ? rss1 : rss2) / 1024.0);
  if (against[0])
    printf ("RATIO other / this = %.2f (the warm fit of %s against this build's, best of %d "
            "each, interleaved; > 1: this build is faster); the other's peak RSS %.0f MiB\n",
            best[4] / t_fit2, against, rounds, rss_other / 1024.0);
  status = 0;
done:
  fct_strv_free (&names, count);
  if (!keep)
    fct_rm_rf (dir, &err);
  else
    printf ("kept %s\n", dir);
  return status;
}
