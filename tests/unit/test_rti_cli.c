/* test_rti_cli.c (integration.rti_cli): `facture rti`, `relight` and
 * `normals` end to end, as processes, on the real capture
 * FCT_DATA_DIR/rti-loewenkopf-240 (240 lights, 64x43 JPEGs; skipped when
 * absent; argument "real", the default) and on a virtual painting made by
 * `facture synth` (argument "virtual").
 *
 * Checks:
 *  - `facture rti --eval` succeeds and report.json holds the leave-one-out
 *    PSNR and SSIM of the four bases (printed: they go in the notes);
 *  - orientation on real data, for every file written: the data's README
 *    measured mean nx -0.24 in the left quarter and +0.49 in the right,
 *    mean ny +0.43 in the top rows and -0.45 in the bottom rows; normals
 *    from our PTM and HSH files must have those signs with a margin of 0.1
 *    (measured: .rti and web HSH -0.30 / +0.36 / +0.36 / -0.49, both PTMs
 *    about -0.19 / +0.33 / +0.28 / -0.39),
 *    and relighting from the top must brighten the top rows more than
 *    relighting from the bottom;
 *  - HSH and PTM relit at a fitting light agree with each other;
 *  - bad input: missing and truncated files, bad options, a corrupt
 *    photograph: a non-zero exit, a message naming the problem, and no
 *    report.json that would vouch for partial output.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/json.h"
#include "facture/rtibasis.h"
#include "facture/rtifile.h"

static char bin[4096], tmp[512];

/* Runs a shell command line; returns the exit status, stderr in *msg. */
static int run (char *msg, size_t cap, const char *fmt, ...)
    __attribute__ ((format (printf, 3, 4)));
static int
run (char *msg, size_t cap, const char *fmt, ...)
{
  char cmd[8192];
  va_list ap;
  va_start (ap, fmt);
  vsnprintf (cmd, sizeof cmd, fmt, ap);
  va_end (ap);
  char full[8800];
  snprintf (full, sizeof full, "%s 2>%s/stderr.txt", cmd, tmp);
  int st = system (full);
  if (msg)
    {
      char p[600];
      snprintf (p, sizeof p, "%s/stderr.txt", tmp);
      FILE *f = fopen (p, "r");
      size_t n = f ? fread (msg, 1, cap - 1, f) : 0;
      msg[n] = 0;
      if (f)
        fclose (f);
    }
  return WIFEXITED (st) ? WEXITSTATUS (st) : 128;
}

static double
quarter_mean (const fct_image_t *img, int c, int which)
{
  /* which: 0 left quarter, 1 right quarter, 2 top rows, 3 bottom rows */
  double s = 0;
  int n = 0;
  for (int y = 0; y < img->height; y++)
    for (int x = 0; x < img->width; x++)
      {
        bool in = which == 0   ? x < img->width / 4
                  : which == 1 ? x >= img->width * 3 / 4
                  : which == 2 ? y < img->height / 4
                               : y >= img->height * 3 / 4;
        if (in)
          s += img->data[((size_t)y * (size_t)img->width + (size_t)x) * 3 + (size_t)c], n++;
      }
  return s / n;
}

static void
real_capture (const char *data)
{
  char out[600], msg[4096], path[800];
  snprintf (out, sizeof out, "%s/loew", tmp);
  int rc = run (msg, sizeof msg,
                "%s rti %s/jpg --lp %s/dirs.lp --no-flat --ptm both --eval --out %s > %s/eval.txt",
                bin, data, data, out, tmp);
  CHECK_MSG (rc == 0, "facture rti: exit %d: %s", rc, msg);
  if (rc != 0)
    return;
  snprintf (path, sizeof path, "%s/eval.txt", tmp);
  char *text;
  size_t len;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_read_file (path, 1 << 16, &text, &len, &err) == 0)
    {
      printf ("real capture (240 lights, 64x43), %s", text);
      free (text);
    }
  /* report.json: the leave-one-out figures of the four bases */
  snprintf (path, sizeof path, "%s/report.json", out);
  fct_json_t *rep = NULL;
  REQUIRE (fct_json_read_file (path, &rep, &err) == 0);
  const fct_json_t *bases
      = fct_json_get (fct_json_get (fct_json_get (rep, "rti"), "leave_one_out"), "bases");
  const char *names[4] = { "ptm-lrgb", "ptm-rgb", "hsh2", "hsh3" };
  for (int b = 0; b < 4; b++)
    {
      const fct_json_t *o = fct_json_get (bases, names[b]);
      double p = fct_json_number (fct_json_get (o, "psnr_db"), NAN);
      double s = fct_json_number (fct_json_get (o, "ssim"), NAN);
      /* Measured 24.6 / 24.6 / 23.5 / 23.1 dB and SSIM 0.74 / 0.75 / 0.66 /
       * 0.61 (the held-out spread includes four grazing lights, lz < 0.07,
       * where the low-order bases extrapolate).  Floors 20 dB and 0.5: a
       * mis-ordered light or a flipped image falls well below them. */
      CHECK_MSG (p > 20 && s > 0.5, "%s: leave-one-out PSNR %.2f dB, SSIM %.3f", names[b], p, s);
    }
  fct_json_free (&rep);
  /* orientation of the normals of every format written */
  const char *files[4] = { "tile.rti", "tile.ptm", "tile-rgb.ptm", "web-hsh" };
  for (int f = 0; f < 4; f++)
    {
      /* the first file through the CLI (normals, relight: PNG and EXR
       * writing, sRGB encoding), the others in-process through the library
       * the CLI calls (each process start costs over a second here) */
      bool cli = f == 0;
      fct_image_t n = { 0 };
      fct_rti_t rti = { 0 };
      if (cli)
        {
          snprintf (path, sizeof path, "%s/n.exr", tmp);
          rc = run (msg, sizeof msg, "%s normals %s/%s --out %s", bin, out, files[f], path);
          CHECK_MSG (rc == 0, "facture normals %s: %s", files[f], msg);
          fct_err_clear (&err);
          REQUIRE (fct_image_read (path, 3, &n, &err) == 0);
        }
      else
        {
          snprintf (path, sizeof path, "%s/%s", out, files[f]);
          fct_err_clear (&err);
          REQUIRE (fct_rti_load (path, &rti, &err) == 0);
          n.width = rti.width, n.height = rti.height, n.channels = 3;
          REQUIRE (fct_rti_normals (&rti, &n.data, &err) == 0);
        }
      CHECK (n.width == 64 && n.height == 43);
      double l = quarter_mean (&n, 0, 0), r = quarter_mean (&n, 0, 1), t = quarter_mean (&n, 1, 2),
             b = quarter_mean (&n, 1, 3);
      printf ("%-13s normals: left nx %+.2f, right nx %+.2f, top ny %+.2f, bottom ny %+.2f\n",
              files[f], l, r, t, b);
      CHECK_MSG (l < -0.1 && r > 0.1 && t > 0.1 && b < -0.1, "%s: normals point the wrong way",
                 files[f]);
      fct_image_free (&n);
      /* relit from the top vs from the bottom: the top rows */
      double top[2];
      for (int s = 0; s < 2; s++)
        {
          fct_image_t im = { 0 };
          if (cli)
            {
              snprintf (path, sizeof path, "%s/relit%d.png", tmp, s);
              rc = run (msg, sizeof msg, "%s relight %s/%s --light 0,%s0.7,0.7 --out %s", bin, out,
                        files[f], s ? "-" : "", path);
              CHECK_MSG (rc == 0, "facture relight %s: %s", files[f], msg);
              REQUIRE (fct_image_read (path, 3, &im, &err) == 0);
            }
          else
            {
              im.width = rti.width, im.height = rti.height, im.channels = 3;
              REQUIRE (fct_rti_relight (&rti, fct_vec3 (0, s ? -0.7 : 0.7, 0.7), &im.data, &err)
                       == 0);
            }
          top[s] = quarter_mean (&im, 1, 2);
          fct_image_free (&im);
        }
      CHECK_MSG (top[0] > top[1] + 0.02,
                 "%s: top rows relit from the top %.3f, from the bottom %.3f", files[f], top[0],
                 top[1]);
      fct_rti_free (&rti);
    }
  /* HSH vs PTM relit at a fitting light (light 1, near the zenith) */
  {
    char a[700], b[700];
    snprintf (a, sizeof a, "%s/h.png", tmp);
    snprintf (b, sizeof b, "%s/p.png", tmp);
    const char *l = "-0.0019356994,-0.14720464,0.98910415";
    CHECK (run (NULL, 0, "%s relight %s/tile.rti --light %s --out %s", bin, out, l, a) == 0);
    CHECK (run (NULL, 0, "%s relight %s/tile.ptm --light %s --out %s", bin, out, l, b) == 0);
    fct_image_t ia, ib;
    REQUIRE (fct_image_read (a, 3, &ia, &err) == 0 && fct_image_read (b, 3, &ib, &err) == 0);
    double sse = 0;
    size_t n = (size_t)ia.width * (size_t)ia.height * 3;
    for (size_t i = 0; i < n; i++)
      sse += (ia.data[i] - ib.data[i]) * (ia.data[i] - ib.data[i]);
    double psnr = 10 * log10 (n / sse);
    printf ("HSH3 vs PTM-LRGB relit at light 1: %.1f dB\n", psnr);
    /* measured 35.4 dB; floor 30 */
    CHECK_MSG (psnr > 30, "HSH vs PTM at light 1: %.1f dB", psnr);
    fct_image_free (&ia), fct_image_free (&ib);
  }
  /* `facture rti` leaves no scratch maps behind */
  CHECK_MSG (run (NULL, 0, "ls -a %s | grep -q rti-maps", out) != 0, "scratch maps left in %s",
             out);
  /* `facture fit --rti` writes the RTI files beside the maps, in one run */
  {
    char fo[700], a[800], b[800];
    snprintf (fo, sizeof fo, "%s/fitrti", tmp);
    rc = run (msg, sizeof msg,
              "%s fit %s/jpg --lp %s/dirs.lp --no-flat --out %s --rti --hsh 2 --no-web --log warn",
              bin, data, data, fo);
    CHECK_MSG (rc == 0, "facture fit --rti: exit %d: %s", rc, msg);
    snprintf (a, sizeof a, "%s/normal.exr", fo);
    snprintf (b, sizeof b, "%s/tile.rti", fo);
    CHECK (fct_is_file (a) && fct_is_file (b));
    fct_rti_t h;
    fct_err_clear (&err);
    CHECK (fct_rti_load (b, &h, &err) == 0 && h.basis == FCT_RTI_HSH2);
    fct_rti_free (&h);
    snprintf (a, sizeof a, "%s/web-hsh", fo);
    CHECK (!fct_is_dir (a)); /* --no-web */
  }
  /* bad input */
  rc = run (msg, sizeof msg, "%s relight %s/nothing.ptm --light 0,0,1 --out %s/x.png", bin, out,
            tmp);
  CHECK_MSG (rc != 0 && strstr (msg, "nothing.ptm"), "missing file: exit %d, %s", rc, msg);
  snprintf (path, sizeof path, "%s/cut.ptm", tmp);
  CHECK (run (NULL, 0, "head -c 20000 %s/tile.ptm > %s", out, path) == 0);
  rc = run (msg, sizeof msg, "%s relight %s --light 0,0,1 --out %s/x.png", bin, path, tmp);
  CHECK_MSG (rc == 3 && strstr (msg, "truncated"), "truncated PTM: exit %d, %s", rc, msg);
  snprintf (path, sizeof path, "%s/x.png", tmp);
  CHECK (!fct_is_file (path));
  rc = run (msg, sizeof msg, "%s relight %s/tile.rti --light 0,0,0 --out %s/x.png", bin, out, tmp);
  CHECK_MSG (rc == 2 && strstr (msg, "--light"), "zero light: exit %d, %s", rc, msg);
  rc = run (msg, sizeof msg, "%s normals %s/tile.rti --out %s/n.bmp", bin, out, tmp);
  CHECK_MSG (rc == 2, "normals to .bmp: exit %d, %s", rc, msg);
  rc = run (msg, sizeof msg, "%s rti %s/jpg --lp %s/dirs.lp --hsh 4 --out %s/h4", bin, data, data,
            tmp);
  CHECK_MSG (rc == 2 && strstr (msg, "order 4"), "--hsh 4: exit %d, %s", rc, msg);
  /* a corrupt photograph: failure, and nothing that looks complete */
  char bad[600];
  snprintf (bad, sizeof bad, "%s/badtile", tmp);
  CHECK (run (NULL, 0,
              "mkdir -p %s && cp %s/jpg/*.jpg %s/ && head -c 700 %s/jpg/Loewenkopf_klein_0100.jpg "
              "> %s/Loewenkopf_klein_0100.jpg",
              bad, data, bad, data, bad)
         == 0);
  snprintf (out, sizeof out, "%s/badout", tmp);
  rc = run (msg, sizeof msg, "%s rti %s --lp %s/dirs.lp --no-flat --out %s", bin, bad, data, out);
  CHECK_MSG (rc != 0 && strstr (msg, "0100"), "corrupt photograph: exit %d, %s", rc, msg);
  snprintf (path, sizeof path, "%s/report.json", out);
  CHECK (!fct_is_file (path));
  snprintf (path, sizeof path, "%s/tile.rti", out);
  CHECK (!fct_is_file (path));
}

/* PSNR (peak 1) between two 8-bit images read as [0, 1] floats. */
static double
psnr_files (const char *a, const char *b)
{
  fct_image_t ia, ib;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_image_read (a, 3, &ia, &err) == 0);
  REQUIRE (fct_image_read (b, 3, &ib, &err) == 0);
  REQUIRE (ia.width == ib.width && ia.height == ib.height);
  double sse = 0;
  size_t n = (size_t)ia.width * (size_t)ia.height * 3;
  for (size_t i = 0; i < n; i++)
    sse += (ia.data[i] - ib.data[i]) * (ia.data[i] - ib.data[i]);
  fct_image_free (&ia), fct_image_free (&ib);
  return 10 * log10 ((double)n / sse);
}

/* Reads "img_NNN.jpg x y z" of dome.lp for 1-based light k. */
static void
lp_light (const char *lp, int k, char *out, size_t cap)
{
  FILE *f = fopen (lp, "r");
  REQUIRE (f);
  char line[512];
  int i = -1;
  out[0] = 0;
  while (fgets (line, sizeof line, f))
    if (i++ == k - 1)
      {
        char name[256];
        double x, y, z;
        if (sscanf (line, "%255s %lf %lf %lf", name, &x, &y, &z) == 4)
          snprintf (out, cap, "%.6f,%.6f,%.6f", x, y, z);
        break;
      }
  fclose (f);
  REQUIRE (out[0]);
}

/* Bytes of a and b: *ndiff differing bytes, *worst the largest difference;
 * false when a file is missing or the sizes differ. */
static bool
bytes_compare (const char *a, const char *b, size_t *ndiff, int *worst, size_t *len)
{
  char *x = NULL, *y = NULL;
  size_t nx = 0, ny = 0;
  fct_err_t err;
  fct_err_clear (&err);
  bool ok = fct_read_file (a, (size_t)1 << 30, &x, &nx, &err) == 0
            && fct_read_file (b, (size_t)1 << 30, &y, &ny, &err) == 0 && nx == ny;
  *ndiff = 0, *worst = 0, *len = nx;
  for (size_t i = 0; ok && i < nx; i++)
    if (x[i] != y[i])
      {
        int d = abs ((int)(unsigned char)x[i] - (int)(unsigned char)y[i]);
        (*ndiff)++;
        *worst = d > *worst ? d : *worst;
      }
  free (x);
  free (y);
  return ok;
}

/* `facture rti` writes only the RTI products (fct_fit_opts_t.no_maps), the
 * same bytes as `facture fit --rti`; and the portable kernels
 * (FCT_RTI_KERNEL=generic) give the same files as the default (AVX2 where
 * the CPU has it) within one code. */
static void
rti_only (const char *tile)
{
  char a[700], b[700], g[700], msg[4096], pa[900], pb[900];
  snprintf (a, sizeof a, "%s/only-rti", tmp);
  snprintf (b, sizeof b, "%s/only-fit", tmp);
  snprintf (g, sizeof g, "%s/only-generic", tmp);
  int rc = run (msg, sizeof msg, "%s rti %s --out %s", bin, tile, a);
  CHECK_MSG (rc == 0, "facture rti: %s", msg);
  rc = run (msg, sizeof msg, "%s fit %s --rti --out %s", bin, tile, b);
  CHECK_MSG (rc == 0, "facture fit --rti: %s", msg);
  rc = run (msg, sizeof msg, "FCT_RTI_KERNEL=generic %s rti %s --out %s", bin, tile, g);
  CHECK_MSG (rc == 0, "FCT_RTI_KERNEL=generic facture rti: %s", msg);
  if (rc != 0)
    return;
  /* no map, no leftover temporary or scratch folder in the rti output */
  char **names = NULL;
  size_t count = 0;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_list_files (a, NULL, &names, &count, &err) == 0);
  for (size_t i = 0; i < count; i++)
    CHECK_MSG (!strcmp (names[i], "tile.rti") || !strcmp (names[i], "tile.ptm")
                   || !strcmp (names[i], "report.json"),
               "facture rti wrote %s", names[i]);
  fct_strv_free (&names, count);
  /* the fit behind it wrote no map at all (not even to a scratch folder) */
  snprintf (pa, sizeof pa, "%s/report.json", a);
  fct_json_t *rep = NULL;
  REQUIRE (fct_json_read_file (pa, &rep, &err) == 0);
  const fct_json_t *fit = fct_json_get (rep, "fit");
  CHECK_MSG (fit && fct_json_len (fct_json_get (rep, "fit")) > 0
                 && fct_json_number (fct_json_get (fit, "maps_written"), -1) == 0,
             "facture rti: report.json fit.maps_written is %g, expected 0",
             fct_json_number (fct_json_get (fit, "maps_written"), -1));
  fct_json_free (&rep);
  const char *maps[] = { "normal.exr", "normal.png", "albedo.png", "specular.exr", NULL };
  for (int i = 0; maps[i]; i++)
    {
      snprintf (pa, sizeof pa, "%s/%s", a, maps[i]);
      snprintf (pb, sizeof pb, "%s/%s", b, maps[i]);
      CHECK_MSG (!fct_is_file (pa), "facture rti wrote %s", maps[i]);
      CHECK_MSG (fct_is_file (pb), "facture fit --rti did not write %s", maps[i]);
    }
  const char *files[] = { "tile.rti",           "tile.ptm",           "web-hsh/info.json",
                          "web-hsh/plane_0.jpg", "web-hsh/plane_8.jpg", "web-hsh/index.html",
                          "web-ptm/info.json",  "web-ptm/plane_0.jpg", "web-ptm/plane_2.jpg",
                          NULL };
  for (int i = 0; files[i]; i++)
    {
      size_t nd, len;
      int worst;
      snprintf (pa, sizeof pa, "%s/%s", a, files[i]);
      snprintf (pb, sizeof pb, "%s/%s", b, files[i]);
      /* the same sink on the same strips: identical bytes */
      CHECK_MSG (bytes_compare (pa, pb, &nd, &worst, &len) && nd == 0,
                 "%s: facture rti and facture fit --rti differ (%zu bytes)", files[i], nd);
    }
  for (int i = 0; i < 2; i++)
    {
      size_t nd, len;
      int worst;
      snprintf (pa, sizeof pa, "%s/%s", a, files[i]);
      snprintf (pb, sizeof pb, "%s/%s", g, files[i]);
      /* Tolerance: the kernels differ only by float rounding (FMA, order
       * of the sums), ~1e-7 relative, which moves a coefficient across a
       * code boundary now and then: at most one code, and rarely (measured
       * 225 of 48 M .rti bytes and 16 of 16 M .ptm bytes on a 1632 x 1088
       * capture, 0 here at 320 x 214); bound 1 in 1000 bytes.  The headers
       * (scales, biases) hold the same ranges, so a changed header shows
       * as far more. */
      bool same = bytes_compare (pa, pb, &nd, &worst, &len);
      CHECK_MSG (same && worst <= 1 && nd * 1000 <= len,
                 "%s: portable and default kernels: %zu of %zu bytes differ, by up to %d",
                 files[i], nd, len, worst);
    }
  /* The AVX-512 accumulation (default where the CPU has it) against the
   * AVX2 one: the same multiply-adds in the same order per lane, so the
   * same bytes (no tolerance).  On a CPU without AVX-512 both runs use
   * AVX2 and the report says so. */
  char v[700];
  snprintf (v, sizeof v, "%s/only-avx2", tmp);
  rc = run (msg, sizeof msg, "FCT_RTI_KERNEL=avx2 %s rti %s --out %s", bin, tile, v);
  CHECK_MSG (rc == 0, "FCT_RTI_KERNEL=avx2 facture rti: %s", msg);
  if (rc != 0)
    return;
  char kd[64] = "", kv[64] = "";
  const char *dirs[2] = { a, v };
  char *kinds[2] = { kd, kv };
  for (int d = 0; d < 2; d++)
    {
      snprintf (pa, sizeof pa, "%s/report.json", dirs[d]);
      REQUIRE (fct_json_read_file (pa, &rep, &err) == 0);
      const char *k = fct_json_string (fct_json_get (fct_json_get (rep, "rti"), "kernel"), NULL);
      snprintf (kinds[d], 64, "%s", k ? k : "?");
      fct_json_free (&rep);
    }
  printf ("RTI accumulation: default %s, FCT_RTI_KERNEL=avx2 %s\n", kd, kv);
  CHECK_MSG (!strcmp (kv, "avx2") || !strcmp (kv, "generic"),
             "FCT_RTI_KERNEL=avx2 ran the %s accumulation", kv);
  for (int i = 0; i < 2; i++)
    {
      size_t nd, len;
      int worst;
      snprintf (pa, sizeof pa, "%s/%s", a, files[i]);
      snprintf (pb, sizeof pb, "%s/%s", v, files[i]);
      CHECK_MSG (bytes_compare (pa, pb, &nd, &worst, &len) && nd == 0,
                 "%s: %s and avx2 accumulations differ in %zu of %zu bytes (by up to %d)",
                 files[i], kd, nd, len, worst);
    }
  /* The accumulation from the normal fit's packed blocks (the default
   * where the kernel's blocks are 16 pixels wide: AVX-512) against the
   * strip path (FCT_RTI_BLOCKS=0): the same floats, the same per-lane
   * multiply-adds, so the same bytes (no tolerance); the report says how
   * many strips came from blocks (all of them, or none on a CPU whose
   * kernel has narrower blocks: then both runs took the strip path). */
  char sp[700];
  snprintf (sp, sizeof sp, "%s/only-strips", tmp);
  rc = run (msg, sizeof msg, "FCT_RTI_BLOCKS=0 %s rti %s --out %s", bin, tile, sp);
  CHECK_MSG (rc == 0, "FCT_RTI_BLOCKS=0 facture rti: %s", msg);
  if (rc != 0)
    return;
  double nblk[2] = { -1, -1 };
  const char *bd[2] = { a, sp };
  for (int d = 0; d < 2; d++)
    {
      snprintf (pa, sizeof pa, "%s/report.json", bd[d]);
      REQUIRE (fct_json_read_file (pa, &rep, &err) == 0);
      nblk[d] = fct_json_number (
          fct_json_get (fct_json_get (rep, "rti"), "strips_from_blocks"), -1);
      fct_json_free (&rep);
    }
  printf ("RTI strips from the kernel's blocks: default %g, FCT_RTI_BLOCKS=0 %g\n", nblk[0],
          nblk[1]);
  CHECK_MSG (nblk[1] == 0, "FCT_RTI_BLOCKS=0: %g strips from blocks", nblk[1]);
  CHECK_MSG (nblk[0] >= 0, "report.json has no rti.strips_from_blocks");
  if (!strcmp (kd, "avx512"))
    CHECK_MSG (nblk[0] > 0, "AVX-512 CPU: no strip was fitted from the kernel's blocks");
  for (int i = 0; i < 2; i++)
    {
      size_t nd, len;
      int worst;
      snprintf (pa, sizeof pa, "%s/%s", a, files[i]);
      snprintf (pb, sizeof pb, "%s/%s", sp, files[i]);
      CHECK_MSG (bytes_compare (pa, pb, &nd, &worst, &len) && nd == 0,
                 "%s: blocks and strips differ in %zu of %zu bytes (by up to %d)", files[i], nd,
                 len, worst);
    }
}

static void
virtual_painting (void)
{
  char cap[600], msg[4096], path[900], out[700];
  snprintf (cap, sizeof cap, "%s/vp", tmp);
  int rc = run (msg, sizeof msg, "%s synth %s --tiles 1x1 --tile-size 320x214 --seed 3 --quiet",
                bin, cap);
  REQUIRE (rc == 0);
  char tile[700];
  snprintf (tile, sizeof tile, "%s/tiles/r00_c00", cap);
  rti_only (tile);
  /* 1. leave-one-out on the flat-fielded stack (the figures for the notes) */
  snprintf (out, sizeof out, "%s/vpo", tmp);
  rc = run (msg, sizeof msg, "%s rti %s --ptm both --eval --out %s > %s/veval.txt", bin, tile, out,
            tmp);
  CHECK_MSG (rc == 0, "facture rti --eval on the virtual painting: %s", msg);
  if (rc != 0)
    return;
  snprintf (path, sizeof path, "%s/veval.txt", tmp);
  char *text;
  size_t len;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_read_file (path, 1 << 16, &text, &len, &err) == 0)
    {
      printf ("virtual painting (90 lights, 320x214, seed 3), %s", text);
      free (text);
    }
  snprintf (path, sizeof path, "%s/report.json", out);
  fct_json_t *rep = NULL;
  REQUIRE (fct_json_read_file (path, &rep, &err) == 0);
  const fct_json_t *bases
      = fct_json_get (fct_json_get (fct_json_get (rep, "rti"), "leave_one_out"), "bases");
  const char *names[4] = { "ptm-lrgb", "ptm-rgb", "hsh2", "hsh3" };
  for (int b = 0; b < 4; b++)
    {
      double p = fct_json_number (fct_json_get (fct_json_get (bases, names[b]), "psnr_db"), NAN);
      double ss = fct_json_number (fct_json_get (fct_json_get (bases, names[b]), "ssim"), NAN);
      /* Measured 16.0 / 16.0 / 16.9 / 17.5 dB, SSIM 0.67 / 0.67 / 0.62 /
       * 0.60: four of the eight held-out lights are at 10 degrees, where
       * the impasto's cast shadows and the varnish are out of reach of any
       * of these bases (34.6 dB for HSH3 at the zenith light).  Floors
       * 13 dB and 0.45. */
      CHECK_MSG (p > 13 && ss > 0.45, "virtual %s: leave-one-out PSNR %.2f dB, SSIM %.3f", names[b],
                 p, ss);
    }
  fct_json_free (&rep);
  /* 2. orientation against the truth normals, every format: relit from the
   * top over relit from the bottom is > 1 where the truth faces up and < 1
   * where it faces down (the albedo cancels in the ratio); likewise right
   * over left. */
  snprintf (path, sizeof path, "%s/truth/tiles/r00_c00/normal.exr", cap);
  fct_image_t truth;
  REQUIRE (fct_image_read (path, 3, &truth, &err) == 0);
  const char *files[5] = { "tile.rti", "tile.ptm", "tile-rgb.ptm", "web-hsh", "web-ptm" };
  for (int f = 0; f < 5; f++)
    {
      /* in-process through the library the CLI calls (process start-up
       * costs more than the relighting; the CLI itself is run above and in
       * the real-capture test) */
      fct_rti_t rti;
      snprintf (path, sizeof path, "%s/%s", out, files[f]);
      REQUIRE (fct_rti_load (path, &rti, &err) == 0);
      fct_image_t im[4];
      const fct_vec3_t L[4]
          = { { 0, 0.8, 0.6 }, { 0, -0.8, 0.6 }, { 0.8, 0, 0.6 }, { -0.8, 0, 0.6 } };
      for (int l = 0; l < 4; l++)
        {
          im[l].width = rti.width, im[l].height = rti.height, im[l].channels = 3;
          REQUIRE (fct_rti_relight (&rti, L[l], &im[l].data, &err) == 0);
        }
      double acc[4] = { 0 };
      int cnt[4] = { 0 };
      for (size_t i = 0; i < (size_t)truth.width * (size_t)truth.height; i++)
        {
          double nx = truth.data[3 * i], ny = truth.data[3 * i + 1];
          double y[4];
          for (int l = 0; l < 4; l++)
            y[l] = im[l].data[3 * i] + im[l].data[3 * i + 1] + im[l].data[3 * i + 2] + 1e-4;
          if (ny > 0.15)
            acc[0] += log (y[0] / y[1]), cnt[0]++;
          if (ny < -0.15)
            acc[1] += log (y[0] / y[1]), cnt[1]++;
          if (nx > 0.15)
            acc[2] += log (y[2] / y[3]), cnt[2]++;
          if (nx < -0.15)
            acc[3] += log (y[2] / y[3]), cnt[3]++;
        }
      for (int q = 0; q < 4; q++)
        acc[q] /= cnt[q] ? cnt[q] : 1;
      printf ("%-13s mean log(top/bottom): up-facing %+.2f, down-facing %+.2f; log(right/left): "
              "right-facing %+.2f, left-facing %+.2f\n",
              files[f], acc[0], acc[1], acc[2], acc[3]);
      /* a swapped axis or flipped rows reverses the signs; margin 0.1 */
      CHECK_MSG (acc[0] > 0.1 && acc[1] < -0.1 && acc[2] > 0.1 && acc[3] < -0.1,
                 "%s: relighting orientation is wrong", files[f]);
      for (int l = 0; l < 4; l++)
        fct_image_free (&im[l]);
      /* normals of the file against the truth */
      fct_image_t n = { rti.width, rti.height, 3, NULL };
      REQUIRE (fct_rti_normals (&rti, &n.data, &err) == 0);
      fct_rti_free (&rti);
      double sum = 0, sxy[2] = { 0 }, sxx[2] = { 0 }, syy[2] = { 0 };
      size_t np = (size_t)n.width * (size_t)n.height;
      for (size_t i = 0; i < np; i++)
        {
          double d = 0;
          for (int c = 0; c < 3; c++)
            d += (double)n.data[3 * i + c] * truth.data[3 * i + c];
          sum += acos (d > 1 ? 1 : (d < -1 ? -1 : d)) * 180 / M_PI;
          for (int c = 0; c < 2; c++)
            sxy[c] += n.data[3 * i + c] * truth.data[3 * i + c],
                sxx[c] += n.data[3 * i + c] * n.data[3 * i + c],
                syy[c] += truth.data[3 * i + c] * truth.data[3 * i + c];
        }
      double cx = sxy[0] / sqrt (sxx[0] * syy[0]), cy = sxy[1] / sqrt (sxx[1] * syy[1]);
      printf ("%-13s normals vs truth: mean %.1f deg, correlation nx %.2f, ny %.2f\n", files[f],
              sum / (double)np, cx, cy);
      /* Not a measurement tool (docs/rti.md): the bar is the orientation,
       * correlation > 0.5 per axis (a flip gives a negative one). */
      CHECK_MSG (cx > 0.5 && cy > 0.5, "%s: normals vs truth correlation %.2f / %.2f", files[f], cx,
                 cy);
      fct_image_free (&n);
    }
  fct_image_free (&truth);
  /* 3. relit files vs the photographs at fitting lights: fitted without the
   * flat field, so that the RTI models the photographs themselves */
  snprintf (out, sizeof out, "%s/vpn", tmp);
  rc = run (msg, sizeof msg, "%s rti %s --no-flat --ptm lrgb --no-web --out %s", bin, tile, out);
  REQUIRE (rc == 0);
  char lp[800], l[128], h[800], p[800], photo[800];
  snprintf (lp, sizeof lp, "%s/dome.lp", cap);
  const int ks[3] = { 45, 79, 90 }; /* 40, 85 and 85 degrees elevation */
  double ph = 0, pp = 0, hp = 0;
  for (int i = 0; i < 3; i++)
    {
      lp_light (lp, ks[i], l, sizeof l);
      snprintf (h, sizeof h, "%s/h.png", tmp);
      snprintf (p, sizeof p, "%s/p.png", tmp);
      snprintf (photo, sizeof photo, "%s/img_%03d.jpg", tile, ks[i]);
      CHECK (run (NULL, 0, "%s relight %s/tile.rti --light %s --out %s", bin, out, l, h) == 0);
      CHECK (run (NULL, 0, "%s relight %s/tile.ptm --light %s --out %s", bin, out, l, p) == 0);
      double a = psnr_files (h, photo), b = psnr_files (p, photo), c = psnr_files (h, p);
      printf (
          "light %d (%s): HSH3 vs photo %.1f dB, PTM-LRGB vs photo %.1f dB, HSH3 vs PTM %.1f dB\n",
          ks[i], l, a, b, c);
      ph += a / 3, pp += b / 3, hp += c / 3;
    }
  /* Measured means: HSH3 30.6, PTM-LRGB 27.4, HSH3 vs PTM 31.8 dB (at 10
   * degrees elevation the photographs' cast shadows bring both to ~17.5
   * dB, which is why these lights are high).  Floors 2.5 dB below. */
  CHECK_MSG (ph > 28 && pp > 24.9 && hp > 29.2,
             "relit vs photos: HSH %.1f, PTM %.1f, HSH vs PTM %.1f dB", ph, pp, hp);
}

int
main (int argc, char **argv)
{
  const char *b = getenv ("FCT_BIN"), *d = getenv ("FCT_DATA_DIR");
  if (!b)
    SKIP ("FCT_BIN is not set (run through ctest)");
  bool virt = argc > 1 && !strcmp (argv[1], "virtual");
  snprintf (bin, sizeof bin, "%s/facture", b);
  snprintf (tmp, sizeof tmp, "/tmp/test_rti_cli_%d", (int)getpid ());
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_mkdir_p (tmp, &err) == 0);
  if (virt)
    virtual_painting ();
  else
    {
      char data[4096], lp[4200];
      snprintf (data, sizeof data, "%s/rti-loewenkopf-240", d ? d : "../shared/data");
      snprintf (lp, sizeof lp, "%s/dirs.lp", data);
      if (!fct_is_file (lp))
        {
          fct_rm_rf (tmp, &err);
          SKIP ("%s is absent", data);
        }
      real_capture (data);
    }
  fct_err_clear (&err);
  fct_rm_rf (tmp, &err);
  return fct_check_done ();
}
