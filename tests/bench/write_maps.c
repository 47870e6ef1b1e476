/* write_maps.c: the cost of writing a tile fit's eleven maps, before and
 * after the write pass of issue 2, side by side in one run.
 *
 *   write_maps [--maps FIT_OUT] [--size WxH] [--dir DIR] [--keep] [--codecs]
 *
 * --maps takes the maps of an earlier `facture fit` (normal.exr,
 * albedo.exr, specular.exr, residual.exr; real, noisy data: what decides
 * how anything compresses); without it, maps of --size (default 1632x1088)
 * are made up: smooth fields plus noise at the fit's level.
 * Each of the fit's outputs is then written twice, on one thread, one file
 * at a time, into DIR (default a fresh folder under $TMPDIR):
 *   before  the settings of the last session: EXR PIZ; 16-bit PNG through
 *           libpng at zlib level 3 with libpng's adaptive filters (what
 *           OpenImageIO's PNG writer does), sRGB by fct_linear_to_srgb_n;
 *   after   what worker/src/fit.c writes now (AFTER below; keep in sync):
 *           EXR without compression, PNG stored by Facture's encoder, sRGB
 *           by the writer's table.
 * It prints per map the CPU seconds of the writing thread (user + system,
 * CLOCK_THREAD_CPUTIME_ID: conversions, encoding, write(2) into the page
 * cache; the fsync wait is not CPU and is shown as wall time) and the
 * bytes, then the totals and the ratio before / after.  Exit status 0 when
 * it ran (figures are reported, not judged), 1 when something failed.
 *
 * --codecs instead writes three representative maps (float normals, half
 * albedo, 16-bit sRGB albedo PNG) with every lossless choice: EXR none,
 * rle, zips, zip, piz; PNG through Facture's encoder at levels 0, 1, 3, 6,
 * 9 and through libpng (adaptive filters) at 3: CPU seconds and size
 * against the raw samples (docs/image-io.md's table).
 */
#include <math.h>
#include <png.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "bench.h"
#include "facture/alloc.h"
#include "facture/color.h"
#include "facture/fs.h"
#include "facture/image.h"

enum { SRC_NORMAL, SRC_NORMAL_PNG, SRC_ALBEDO, SRC_SPECULAR, SRC_RESIDUAL };

/* The fit's outputs (worker/src/fit.c OUT_NAMES): source map, stored type,
 * sRGB or not, and the compression each run uses. */
typedef struct
{
  const char *name;
  int src;
  fct_pixtype_t type;
  bool srgb;
  const char *after; /* compression now */
} map_t;

static const map_t MAPS[] = {
  { "normal_raw.exr", SRC_NORMAL, FCT_PIX_F32, false, "none" },
  { "albedo.exr", SRC_ALBEDO, FCT_PIX_F16, false, "none" },
  { "albedo.png", SRC_ALBEDO, FCT_PIX_U16, true, "0" },
  { "albedo_median.png", SRC_ALBEDO, FCT_PIX_U16, true, "0" },
  { "specular.exr", SRC_SPECULAR, FCT_PIX_F16, false, "none" },
  { "specular.png", SRC_SPECULAR, FCT_PIX_U16, true, "0" },
  { "specular_max.exr", SRC_SPECULAR, FCT_PIX_F16, false, "none" },
  { "specular_max.png", SRC_SPECULAR, FCT_PIX_U16, false, "0" },
  { "residual.exr", SRC_RESIDUAL, FCT_PIX_F16, false, "none" },
  { "normal.exr", SRC_NORMAL, FCT_PIX_F32, false, "none" },
  { "normal.png", SRC_NORMAL_PNG, FCT_PIX_U16, false, "0" },
};
#define NMAPS (sizeof MAPS / sizeof MAPS[0])
#define STRIP 64 /* rows per write call, as the fit's strips */

static long long
file_bytes (const char *path)
{
  struct stat st;
  return stat (path, &st) == 0 ? (long long) st.st_size : -1;
}

/* The last session's PNG path: libpng, level 3, its default (adaptive)
 * filters, 16-bit samples converted as the old writer did, sRGB by the
 * exact curve.  Written to path.tmp, fsynced and renamed like the rest. */
static int
png_before (const char *path, const fct_image_t *img, bool srgb)
{
  char tmp[FCT_PATH_MAX + 8];
  snprintf (tmp, sizeof tmp, "%s.tmp", path);
  FILE *f = fopen (tmp, "wb");
  if (!f)
    return -1;
  png_structp png = png_create_write_struct (PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
  png_infop info = png ? png_create_info_struct (png) : NULL;
  size_t rowv = (size_t) img->width * img->channels;
  uint16_t *row = malloc (rowv * sizeof *row);
  float *conv = malloc (rowv * sizeof *conv);
  int rc = -1;
  if (!png || !info || !row || !conv)
    goto out;
  if (setjmp (png_jmpbuf (png)))
    goto out;
  png_init_io (png, f);
  static const int ctype[5] = { 0, PNG_COLOR_TYPE_GRAY, PNG_COLOR_TYPE_GRAY_ALPHA,
                                PNG_COLOR_TYPE_RGB, PNG_COLOR_TYPE_RGB_ALPHA };
  png_set_IHDR (png, info, (png_uint_32) img->width, (png_uint_32) img->height, 16,
                ctype[img->channels], PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT,
                PNG_FILTER_TYPE_DEFAULT);
  png_set_compression_level (png, 3);
  png_write_info (png, info);
  png_set_swap (png); /* host little-endian rows */
  for (int y = 0; y < img->height; y++)
    {
      const float *s = img->data + (size_t) y * rowv;
      for (size_t i = 0; i < rowv; i++)
        conv[i] = s[i] > 0.f ? (s[i] < 1.f ? s[i] : 1.f) : 0.f;
      if (srgb)
        fct_linear_to_srgb_n (conv, rowv);
      for (size_t i = 0; i < rowv; i++)
        row[i] = (uint16_t) lrintf (conv[i] * 65535.0f);
      png_write_row (png, (png_const_bytep) row);
    }
  png_write_end (png, info);
  rc = 0;
out:
  png_destroy_write_struct (&png, &info);
  free (row);
  free (conv);
  if (fflush (f) != 0 || fsync (fileno (f)) != 0)
    rc = -1;
  fclose (f);
  if (rc == 0 && rename (tmp, path) != 0)
    rc = -1;
  if (rc != 0)
    unlink (tmp);
  return rc;
}

/* Through the image writer in strips, as the fit does. */
static int
write_ours (const char *path, const fct_image_t *img, const map_t *m, const char *compression,
            bool table_srgb, fct_err_t *err)
{
  fct_image_write_opts_t o = { m->type, 0, compression };
  fct_image_writer_t *w = NULL;
  if (fct_image_writer_open (path, img->width, img->height, img->channels, &o, &w, err) != 0)
    return -1;
  float *conv = NULL;
  if (m->srgb && table_srgb && fct_image_writer_set_srgb (w, err) != 0)
    goto fail;
  size_t rowv = (size_t) img->width * img->channels;
  if (m->srgb && !table_srgb
      && !(conv = fct_alloc_array ((size_t) STRIP * rowv, sizeof (float), "rows", err)))
    goto fail;
  for (int y = 0; y < img->height; y += STRIP)
    {
      int ye = y + STRIP < img->height ? y + STRIP : img->height;
      const float *src = img->data + (size_t) y * rowv;
      if (conv)
        {
          size_t n = (size_t) (ye - y) * rowv;
          for (size_t i = 0; i < n; i++)
            conv[i] = src[i] > 0.f ? (src[i] < 1.f ? src[i] : 1.f) : 0.f;
          fct_linear_to_srgb_n (conv, n);
          src = conv;
        }
      if (fct_image_writer_write_rows (w, y, ye, src, err) != 0)
        goto fail;
    }
  free (conv);
  return fct_image_writer_close (&w, err);
fail:
  free (conv);
  fct_image_writer_destroy (&w);
  return -1;
}

/* --codecs: every lossless choice for three representative maps. */
static int
run_codecs (const char *base, const fct_image_t *src, fct_err_t *err)
{
  static const map_t cases[] = {
    { "normal.exr (float)", SRC_NORMAL, FCT_PIX_F32, false, NULL },
    { "albedo.exr (half)", SRC_ALBEDO, FCT_PIX_F16, false, NULL },
    { "albedo.png (16-bit)", SRC_ALBEDO, FCT_PIX_U16, true, NULL },
  };
  static const char *const exr[] = { "none", "rle", "zips", "zip", "piz" };
  static const char *const png[] = { "0", "1", "3", "6", "9", "libpng-3" };
  printf ("%-20s %-9s %8s %8s %7s\n", "map", "codec", "cpu s", "MB", "of raw");
  for (size_t c = 0; c < sizeof cases / sizeof cases[0]; c++)
    {
      const fct_image_t *img = &src[cases[c].src];
      bool is_png = cases[c].type == FCT_PIX_U16;
      size_t n = is_png ? sizeof png / sizeof png[0] : sizeof exr / sizeof exr[0];
      double raw = (double) img->width * img->height * img->channels
                   * (cases[c].type == FCT_PIX_F32 ? 4 : 2);
      for (size_t k = 0; k < n; k++)
        {
          const char *codec = is_png ? png[k] : exr[k];
          char name[64], p[FCT_PATH_MAX];
          snprintf (name, sizeof name, "codec-%zu-%zu.%s", c, k, is_png ? "png" : "exr");
          if (fct_path_join (p, sizeof p, base, name, err) != 0)
            return 1;
          double c0 = fct_bench_clock (CLOCK_THREAD_CPUTIME_ID);
          int r = !strcmp (codec, "libpng-3") ? png_before (p, img, true)
                                              : write_ours (p, img, &cases[c], codec, true, err);
          double cpu = fct_bench_clock (CLOCK_THREAD_CPUTIME_ID) - c0;
          if (r != 0)
            {
              fprintf (stderr, "write_maps: %s: %s\n", p, err->msg);
              return 1;
            }
          long long b = file_bytes (p);
          printf ("%-20s %-9s %8.3f %8.1f %6.1f%%\n", cases[c].name, codec, cpu, b / 1e6,
                  100.0 * (double) b / raw);
          unlink (p);
        }
    }
  return 0;
}

static void
make_maps (fct_image_t src[5], int W, int H, fct_err_t *err)
{
  int ch[5] = { 3, 0, 3, 1, 3 }; /* SRC_NORMAL_PNG is made from the normals in main */
  for (int k = 0; k < 5; k++)
    if (ch[k] && fct_image_alloc (&src[k], W, H, ch[k], err) != 0)
      exit (1);
  uint32_t s = 1;
  for (int y = 0; y < H; y++)
    for (int x = 0; x < W; x++)
      {
        size_t p = (size_t) y * W + x;
        float r[4];
        for (int i = 0; i < 4; i++)
          {
            s = s * 1664525u + 1013904223u;
            r[i] = ((float) (s >> 8) / 16777216.0f - 0.5f) * 2e-3f; /* the fit's noise */
          }
        float nx = 0.2f * sinf (0.03f * x) + r[0], ny = 0.2f * cosf (0.021f * y) + r[1];
        float nz = sqrtf (fmaxf (0.f, 1.f - nx * nx - ny * ny));
        float *n = src[SRC_NORMAL].data + 3 * p;
        n[0] = nx, n[1] = ny, n[2] = nz;
        for (int c = 0; c < 3; c++)
          {
            src[SRC_ALBEDO].data[3 * p + c] = 0.4f + 0.2f * sinf (0.002f * x * (c + 1)) + r[2];
            src[SRC_RESIDUAL].data[3 * p + c] = fabsf (r[3]) * (c + 1);
          }
        src[SRC_SPECULAR].data[p] = 0.1f + 0.05f * cosf (0.004f * y) + r[3];
      }
}

int
main (int argc, char **argv)
{
  const char *maps = NULL, *dir = NULL;
  int W = 1632, H = 1088;
  bool keep = false, codecs = false;
  for (int i = 1; i < argc; i++)
    {
      if (!strcmp (argv[i], "--maps") && i + 1 < argc)
        maps = argv[++i];
      else if (!strcmp (argv[i], "--dir") && i + 1 < argc)
        dir = argv[++i];
      else if (!strcmp (argv[i], "--size") && i + 1 < argc)
        {
          if (sscanf (argv[++i], "%dx%d", &W, &H) != 2 || W < 1 || H < 1 || W > FCT_MAX_DIM
              || H > FCT_MAX_DIM)
            {
              fprintf (stderr, "write_maps: --size %s: expected WxH, sides 1..%d\n", argv[i],
                       FCT_MAX_DIM);
              return 1;
            }
        }
      else if (!strcmp (argv[i], "--keep"))
        keep = true;
      else if (!strcmp (argv[i], "--codecs"))
        codecs = true;
      else
        {
          fprintf (stderr, "usage: write_maps [--maps FIT_OUT] [--size WxH] [--dir DIR] [--keep] "
                           "[--codecs]\n");
          return 1;
        }
    }
  fct_err_t err;
  fct_err_clear (&err);
  fct_image_t src[5] = { { 0 } };
  if (maps)
    {
      const char *names[5] = { "normal.exr", NULL, "albedo.exr", "specular.exr", "residual.exr" };
      for (int k = 0; k < 5; k++)
        {
          if (!names[k])
            continue;
          char p[FCT_PATH_MAX];
          if (fct_path_join (p, sizeof p, maps, names[k], &err) != 0
              || fct_image_read (p, k == SRC_SPECULAR ? 1 : 3, &src[k], &err) != 0)
            {
              fprintf (stderr, "write_maps: %s\n", err.msg);
              return 1;
            }
        }
      W = src[SRC_NORMAL].width;
      H = src[SRC_NORMAL].height;
    }
  else
    make_maps (src, W, H, &err);
  /* normal.png holds 0.5 + 0.5 n, as the fit encodes it. */
  if (fct_image_alloc (&src[SRC_NORMAL_PNG], W, H, 3, &err) != 0)
    return 1;
  for (size_t i = 0; i < (size_t) W * H * 3; i++)
    src[SRC_NORMAL_PNG].data[i] = 0.5f + 0.5f * src[SRC_NORMAL].data[i];

  char base[FCT_PATH_MAX];
  if (dir)
    {
      snprintf (base, sizeof base, "%s", dir);
      if (fct_mkdir_p (base, &err) != 0)
        {
          fprintf (stderr, "write_maps: %s\n", err.msg);
          return 1;
        }
    }
  else
    {
      const char *t = getenv ("TMPDIR");
      snprintf (base, sizeof base, "%s/fct_write_maps_XXXXXX", t ? t : "/tmp");
      if (!mkdtemp (base))
        {
          perror ("write_maps: mkdtemp");
          return 1;
        }
    }
  printf ("write_maps: %d x %d, %s, one thread, one file at a time, in %s\n", W, H,
          maps ? maps : "made-up maps", base);
  if (codecs)
    {
      int rc = run_codecs (base, src, &err);
      for (int k = 0; k < 5; k++)
        fct_image_free (&src[k]);
      if (!keep && !dir)
        fct_rm_rf (base, &err);
      return rc;
    }
  printf ("%-18s %8s %8s %9s | %8s %8s %9s | %6s\n", "map", "cpu s", "wall s", "MB", "cpu s",
          "wall s", "MB", "ratio");
  printf ("%-18s %27s | %27s |\n", "", "before (PIZ, libpng 3)", "after (as fit.c)");
  double tot[2][2] = { { 0 } };
  long long bytes[2] = { 0 };
  int rc = 0;
  for (size_t m = 0; m < NMAPS && rc == 0; m++)
    {
      double c[2], w[2];
      long long b[2];
      for (int run = 0; run < 2 && rc == 0; run++)
        {
          char p[FCT_PATH_MAX], name[128];
          snprintf (name, sizeof name, "%s-%s", run ? "after" : "before", MAPS[m].name);
          if (fct_path_join (p, sizeof p, base, name, &err) != 0)
            return 1;
          const fct_image_t *img = &src[MAPS[m].src];
          bool png = strstr (MAPS[m].name, ".png") != NULL;
          double c0 = fct_bench_clock (CLOCK_THREAD_CPUTIME_ID), w0 = fct_bench_clock (CLOCK_MONOTONIC);
          int r;
          if (run == 0 && png)
            r = png_before (p, img, MAPS[m].srgb);
          else
            r = write_ours (p, img, &MAPS[m], run ? MAPS[m].after : "piz", run == 1, &err);
          c[run] = fct_bench_clock (CLOCK_THREAD_CPUTIME_ID) - c0;
          w[run] = fct_bench_clock (CLOCK_MONOTONIC) - w0;
          b[run] = file_bytes (p);
          if (r != 0)
            {
              fprintf (stderr, "write_maps: %s: %s\n", p, err.msg[0] ? err.msg : "libpng failed");
              rc = 1;
            }
          tot[run][0] += c[run];
          tot[run][1] += w[run];
          bytes[run] += b[run];
        }
      if (rc == 0)
        printf ("%-18s %8.3f %8.3f %9.1f | %8.3f %8.3f %9.1f | %6.1f\n", MAPS[m].name, c[0], w[0],
                b[0] / 1e6, c[1], w[1], b[1] / 1e6, c[1] > 0 ? c[0] / c[1] : 0);
    }
  if (rc == 0)
    {
      printf ("%-18s %8.3f %8.3f %9.1f | %8.3f %8.3f %9.1f | %6.1f\n", "total", tot[0][0],
              tot[0][1], bytes[0] / 1e6, tot[1][0], tot[1][1], bytes[1] / 1e6,
              tot[1][0] > 0 ? tot[0][0] / tot[1][0] : 0);
      printf ("write_maps: CPU before / after = %.2f, bytes after / before = %.2f\n",
              tot[0][0] / tot[1][0], (double) bytes[1] / (double) bytes[0]);
    }
  for (int k = 0; k < 5; k++)
    fct_image_free (&src[k]);
  if (!keep && !dir)
    {
      if (fct_rm_rf (base, &err) != 0)
        fprintf (stderr, "write_maps: %s\n", err.msg);
    }
  return rc;
}
