/* stack_read.c: the fit's read stage against bare decoding, side by side.
 *
 *   stack_read --capture CAP [--tile NAME] [--threads N] [--rows R] [--repeat N] [--float]
 *
 * On the photographs of CAP/tiles/NAME (default r00_c00) and on all cores,
 * alternating the legs `repeat` times (default 2) so that a busy machine
 * weighs on both alike:
 *   decode  every JPEG read whole through the image adapter as 8-bit codes
 *           (fct_image_reader_read_rows_u8, strips of R rows), in parallel
 *           over the images: the fastest decode of those files that the
 *           adapter offers, and what fit_tile's "decode only" leg does;
 *   compact what `facture fit` does in its read stage for 8-bit photographs:
 *           fct_stack_read of every strip of R rows (default 64, the
 *           fit's) in the compact form (fit.h: the decoder's codes straight
 *           into the strip, plus the lines of the model of CAP/flat);
 *   stack   the float form of the same read: the planar linear RGB,
 *           luminance and saturation planes, flat-fielded with the model
 *           and per-light gains (the fit's read stage before the compact
 *           form, and still its read of 16-bit, float and RAW files);
 *   float   (--float) the adapter's float rows instead of codes, the decode
 *           leg of the earlier sessions, for comparison;
 *   strips  (--strips) 8-bit decode in the stack's order: every image open
 *           at once, strip by strip, all images of a strip before the next
 *           (what the stack does, without its conversion): the cost of
 *           streaming 90 decoders instead of one at a time.
 * It prints each leg's best wall time and its CPU time (user + system of
 * this process), and the ratios compact / decode and stack / decode (the
 * read stage's target is <= 1.1).  The flat model is built once before timing (a capture's tiles
 * reuse it) and the output planes are touched once before timing (the
 * fit's strip buffers are reused from strip to strip).  Exit 0 when it ran, 1 when something failed.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>

#include "bench.h"
#include "facture/alloc.h"
#include "facture/flatfield.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/pool.h"
#include "facture/stack.h"

static double
cpu_now (void)
{
  struct rusage ru;
  getrusage (RUSAGE_SELF, &ru);
  return ru.ru_utime.tv_sec + ru.ru_stime.tv_sec + 1e-6 * (ru.ru_utime.tv_usec + ru.ru_stime.tv_usec);
}

typedef struct {
  fct_bench_decode_t leg;  /* the whole-image legs; buf per thread: rows x width x 3 floats */
  fct_image_reader_t **rd; /* strips leg: all open */
  int y0, h;
} dec_t;

static int
strip_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  dec_t *d = vctx;
  int y1 = d->y0 + d->leg.rows < d->h ? d->y0 + d->leg.rows : d->h;
  for (size_t k = begin; k < end; k++)
    if (fct_image_reader_read_rows_u8 (d->rd[k], d->y0, y1, 3, d->leg.buf[thread], err) != 0)
      return -1;
  return 0;
}

int
main (int argc, char **argv)
{
  const char *cap = NULL, *tile_name = "r00_c00";
  int threads = 0, rows = 64, repeat = 2;
  bool with_float = false, with_strips = false;
  for (int i = 1; i < argc; i++)
    {
      if (!strcmp (argv[i], "--capture") && i + 1 < argc)
        cap = argv[++i];
      else if (!strcmp (argv[i], "--tile") && i + 1 < argc)
        tile_name = argv[++i];
      else if (!strcmp (argv[i], "--threads") && i + 1 < argc)
        threads = atoi (argv[++i]);
      else if (!strcmp (argv[i], "--rows") && i + 1 < argc)
        rows = atoi (argv[++i]);
      else if (!strcmp (argv[i], "--repeat") && i + 1 < argc)
        repeat = atoi (argv[++i]);
      else if (!strcmp (argv[i], "--float"))
        with_float = true;
      else if (!strcmp (argv[i], "--strips"))
        with_strips = true;
      else
        cap = NULL, i = argc;
    }
  if (!cap || rows < 1 || rows > 1024 || repeat < 1 || repeat > 20)
    {
      fprintf (stderr, "usage: stack_read --capture CAP [--tile NAME] [--threads N] [--rows 1..1024] "
                       "[--repeat 1..20] [--float] [--strips]\n");
      return 2;
    }
  setvbuf (stdout, NULL, _IOLBF, 0);
  fct_err_t err;
  fct_err_clear (&err);
  char tile[1100], flat_dir[1100];
  snprintf (tile, sizeof tile, "%s/tiles/%s", cap, tile_name);
  snprintf (flat_dir, sizeof flat_dir, "%s/flat", cap);
  static const char *const exts[] = { "jpg", "jpeg", NULL };
  char **names = NULL, **flat_names = NULL;
  size_t n = 0, nflat = 0;
  int status = 1;
  fct_pool_t *pool = NULL;
  fct_stack_t *st = NULL;
  fct_flat_t *flat = NULL;
  dec_t d = { .leg = { .rows = rows } };
  float *rgb = NULL, *lum = NULL, *gain = NULL, *line = NULL;
  uint8_t *unsat = NULL, *codes = NULL;
  if (fct_list_files (tile, exts, &names, &n, &err) != 0 || n == 0)
    {
      fprintf (stderr, "stack_read: %s: no JPEGs (%s)\n", tile, err.msg);
      goto done;
    }
  if (fct_pool_new (threads, &pool, &err) != 0
      || fct_stack_open (tile, names, n, FCT_INPUT_AUTO, &st, &err) != 0)
    goto fail;
  const int w = fct_stack_width (st), h = fct_stack_height (st);
  const int nt = fct_pool_threads (pool);
  if (fct_list_files (flat_dir, exts, &flat_names, &nflat, &err) != 0 || nflat != n)
    {
      fprintf (stderr, "stack_read: %s: expected %zu flat-field JPEGs (%s)\n", flat_dir, n, err.msg);
      goto done;
    }
  bool cached = false;
  if (fct_flat_load_or_build (flat_dir, flat_names, nflat, w, h, FCT_INPUT_AUTO, NULL, pool, NULL,
                              &flat, &cached, &err)
      != 0)
    goto fail;
  size_t plane = (size_t) rows * w;
  rgb = fct_alloc_array (n * 3, plane * sizeof (float), "RGB planes", &err);
  lum = rgb ? fct_alloc_array (n, plane * sizeof (float), "luminance planes", &err) : NULL;
  unsat = lum ? fct_alloc_array (n, plane, "saturation planes", &err) : NULL;
  gain = unsat ? fct_alloc_array (n * 3, sizeof (float), "gains", &err) : NULL;
  size_t nline = fct_stack_line_floats (st, flat, rows);
  codes = gain ? fct_alloc_array (n * 3, plane, "code planes", &err) : NULL;
  line = codes && nline ? fct_alloc_array (nline, sizeof (float), "flat lines", &err) : NULL;
  d.leg.paths = calloc (n, sizeof *d.leg.paths);
  d.leg.buf = calloc ((size_t) nt, sizeof *d.leg.buf);
  if (!gain || !codes || !line || !d.leg.paths || !d.leg.buf)
    goto fail;
  /* First touch before timing: the fit pays it once, for its first strip
   * (in huge pages, fit.c), not per strip; on this project's VM a fresh
   * 480 MB costs ~2 s of CPU in page faults, which would swamp the legs. */
  memset (rgb, 0, n * 3 * plane * sizeof (float));
  memset (lum, 0, n * plane * sizeof (float));
  memset (unsat, 0, n * plane);
  memset (codes, 0, n * 3 * plane);
  memset (line, 0, nline * sizeof (float));
  for (size_t k = 0; k < n * 3; k++)
    gain[k] = (float) (0.99 * 0.7 / fct_flat_mean (flat, k / 3, (int) (k % 3)));
  for (size_t k = 0; k < n; k++)
    if (!(d.leg.paths[k] = strdup (fct_stack_path (st, k))))
      goto fail;
  d.leg.cap = plane * 3 * sizeof (float);
  for (int t = 0; t < nt; t++)
    if (!(d.leg.buf[t] = fct_alloc_array (plane * 3, sizeof (float), "decode buffer", &err)))
      goto fail;
  fct_stack_destroy (&st);
  printf ("stack_read: %s, %zu JPEGs of %dx%d, %d threads, strips of %d rows\n", tile, n, w, h, nt,
          rows);

  double best[5] = { 1e30, 1e30, 1e30, 1e30, 1e30 }, cpu[5] = { 1e30, 1e30, 1e30, 1e30, 1e30 };
  for (int rep = 0; rep < repeat; rep++)
    for (int leg = 0; leg < 5; leg++)
      {
        if ((leg == 2 && !with_float) || (leg == 3 && !with_strips))
          continue;
        double t0 = fct_bench_clock (CLOCK_MONOTONIC), c0 = cpu_now ();
        if (leg == 1 || leg == 4)
          {
            if (fct_stack_open (tile, names, n, FCT_INPUT_AUTO, &st, &err) != 0)
              goto fail;
            fct_strip_codes_t cx;
            fct_stack_dest_t dest = { .rgb = rgb, .lum = lum, .unsat = unsat, .flat = flat,
                                      .gain = gain };
            if (leg == 4)
              {
                if (!fct_stack_compact (st, flat))
                  {
                    fprintf (stderr, "stack_read: %s: not a stack of 8-bit files of one "
                                     "encoding (no compact form)\n", tile);
                    goto done;
                  }
                dest = (fct_stack_dest_t){ .flat = flat, .gain = gain, .codes = codes,
                                           .line = line, .compact = &cx };
              }
            for (int y0 = 0; y0 < h; y0 += rows)
              if (fct_stack_read (st, pool, y0, h - y0 < rows ? h - y0 : rows, &dest, &err) != 0)
                goto fail;
            fct_stack_destroy (&st);
          }
        else if (leg == 3)
          {
            d.rd = calloc (n, sizeof *d.rd);
            int rc = d.rd ? 0 : -1;
            for (size_t k = 0; rc == 0 && k < n; k++)
              rc = fct_image_reader_open (d.leg.paths[k], &d.rd[k], &err);
            d.h = h;
            for (int y0 = 0; rc == 0 && y0 < h; y0 += rows)
              {
                d.y0 = y0;
                rc = fct_pool_for (pool, n, 1, strip_task, &d, &err);
              }
            for (size_t k = 0; d.rd && k < n; k++)
              fct_image_reader_destroy (&d.rd[k]);
            free (d.rd);
            d.rd = NULL;
            if (rc != 0)
              goto fail;
          }
        else
          {
            d.leg.as_float = leg == 2;
            if (fct_pool_for (pool, n, 1, fct_bench_decode_task, &d.leg, &err) != 0)
              goto fail;
          }
        double t = fct_bench_clock (CLOCK_MONOTONIC) - t0, c = cpu_now () - c0;
        static const char *const what[5] = { "decode (8-bit codes)", "stack read, float form",
                                             "decode (float rows)", "decode (8-bit, by strips)",
                                             "stack read, compact (the fit's)" };
        printf ("  %-30s %7.2f s wall, %7.2f s CPU\n", what[leg], t, c);
        if (t < best[leg])
          best[leg] = t;
        if (c < cpu[leg])
          cpu[leg] = c;
      }
  printf ("READ_RATIO compact/decode = %.2f wall (best of %d), %.2f CPU (target <= 1.1)\n",
          best[4] / best[0], repeat, cpu[4] / cpu[0]);
  printf ("  float form / decode = %.2f wall, %.2f CPU; float form / compact = %.2f wall, %.2f CPU\n",
          best[1] / best[0], cpu[1] / cpu[0], best[1] / best[4], cpu[1] / cpu[4]);
  if (with_float)
    printf ("  float decode / 8-bit decode = %.2f wall, %.2f CPU\n", best[2] / best[0],
            cpu[2] / cpu[0]);
  if (with_strips)
    printf ("  by strips / 8-bit decode = %.2f wall, %.2f CPU; stack / by strips = %.2f wall, "
            "%.2f CPU\n",
            best[3] / best[0], cpu[3] / cpu[0], best[1] / best[3], cpu[1] / cpu[3]);
  status = 0;
  goto done;
fail:
  fprintf (stderr, "stack_read: %s\n", err.msg);
done:
  for (size_t k = 0; d.leg.paths && k < n; k++)
    free (d.leg.paths[k]);
  for (int t = 0; d.leg.buf && pool && t < fct_pool_threads (pool); t++)
    free (d.leg.buf[t]);
  free (d.leg.paths);
  free (d.leg.buf);
  free (rgb);
  free (lum);
  free (unsat);
  free (gain);
  free (codes);
  free (line);
  fct_stack_destroy (&st);
  fct_flat_destroy (&flat);
  fct_pool_destroy (&pool);
  fct_strv_free (&names, n);
  fct_strv_free (&flat_names, nflat);
  return status;
}
