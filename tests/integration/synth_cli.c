/* synth_cli.c: `facture synth` as a process — the help, bad arguments, a
 * JPEG capture checked file by file and against the image formation of
 * docs/synth.md through the sRGB curve and JPEG, and the same bytes from 1
 * and 2 threads.  Needs FCT_BIN (set by ctest). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "check.h"
#include "facture/color.h"
#include "facture/dome.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/json.h"
#include "facture/lp.h"

#define PATHF(buf, ...) REQUIRE (snprintf (buf, sizeof buf, __VA_ARGS__) < (int) sizeof buf)

static char facture[FCT_PATH_MAX];

/* Runs a shell command line, returns its exit status; stderr to errfile. */
static int
run (const char *args, const char *errfile)
{
  char cmd[3 * FCT_PATH_MAX];
  PATHF (cmd, "%s %s >/dev/null 2>%s", facture, args, errfile ? errfile : "/dev/null");
  int st = system (cmd);
  return WIFEXITED (st) ? WEXITSTATUS (st) : -1;
}

static int
file_contains (const char *path, const char *needle)
{
  char *text = NULL;
  size_t len = 0;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_read_file (path, 1 << 20, &text, &len, &err) < 0)
    return 0;
  int found = strstr (text, needle) != NULL;
  free (text);
  return found;
}

static void
must (int rc, const fct_err_t *err)
{
  if (rc < 0)
    {
      fprintf (stderr, "error: %s\n", err->msg);
      exit (1);
    }
}

static int
cmp_double (const void *a, const void *b)
{
  double x = *(const double *) a, y = *(const double *) b;
  return x < y ? -1 : x > y;
}

static void
test_usage (const char *base)
{
  char err[FCT_PATH_MAX], args[2 * FCT_PATH_MAX], out[FCT_PATH_MAX];
  PATHF (err, "%s/stderr.txt", base);
  char cmd[2 * FCT_PATH_MAX];
  PATHF (cmd, "%s synth --help | grep -q 'usage: facture synth OUT'", facture);
  CHECK (system (cmd) == 0);
  PATHF (cmd, "%s --help | grep -q 'synth'", facture);
  CHECK (system (cmd) == 0);
  PATHF (out, "%s/bad", base);
  PATHF (args, "synth %s --tiles 0x2", out);
  CHECK (run (args, err) == 2 && file_contains (err, "--tiles"));
  PATHF (args, "synth %s --format bmp", out);
  CHECK (run (args, err) == 2 && file_contains (err, "--format"));
  PATHF (args, "synth %s --lights 500", out);
  CHECK (run (args, err) == 2 && file_contains (err, "--lights"));
  PATHF (args, "synth %s --tile-size 640", out);
  CHECK (run (args, err) == 2 && file_contains (err, "--tile-size"));
  CHECK (run ("synth --seed 3", err) == 2 && file_contains (err, "OUT"));
  CHECK (!fct_is_dir (out));
  /* A folder that is not empty is refused, and nothing is written. */
  fct_err_t e;
  fct_err_clear (&e);
  must (fct_mkdir_p (out, &e), &e);
  char keep[FCT_PATH_MAX];
  PATHF (keep, "%s/keep.txt", out);
  must (fct_write_file (keep, "x", 1, &e), &e);
  PATHF (args, "synth %s --tile-size 32x32 --lights 3", out);
  CHECK (run (args, err) != 0 && file_contains (err, "not empty"));
  char pj[FCT_PATH_MAX];
  PATHF (pj, "%s/painting.json", out);
  CHECK (!fct_is_file (pj));
}

/* The top-tier photographs of tile r00_c00 against the equation by hand,
 * in 8-bit sRGB codes. */
static void
test_jpeg_equation (const char *out)
{
  char path[FCT_PATH_MAX];
  fct_err_t err;
  fct_err_clear (&err);
  fct_dome_t *dome = malloc (sizeof *dome);
  REQUIRE (dome);
  PATHF (path, "%s/dome.json", out);
  must (fct_dome_read_json (path, dome, &err), &err);
  fct_image_t nrm, alb, spc, hgt;
  PATHF (path, "%s/truth/tiles/r00_c00/normal.exr", out);
  must (fct_image_read (path, 3, &nrm, &err), &err);
  PATHF (path, "%s/truth/tiles/r00_c00/albedo.exr", out);
  must (fct_image_read (path, 3, &alb, &err), &err);
  PATHF (path, "%s/truth/tiles/r00_c00/specular.exr", out);
  must (fct_image_read (path, 1, &spc, &err), &err);
  PATHF (path, "%s/truth/tiles/r00_c00/height.exr", out);
  must (fct_image_read (path, 1, &hgt, &err), &err);
  const int W = nrm.width, H = nrm.height;
  const double gain = 0.85, m = 60, pitch = 25.4 / 660, R = dome->radius_mm;
  size_t cap = (size_t) W * H * 3 * 15, n = 0;
  double *dn = malloc (cap * sizeof *dn), bias = 0;
  REQUIRE (dn);
  for (size_t k = 75; k < 90; k++)
    {
      fct_image_t img;
      PATHF (path, "%s/tiles/r00_c00/img_%03zu.jpg", out, k + 1);
      must (fct_image_read (path, 3, &img, &err), &err);
      fct_vec3_t L = dome->led_mm[k];
      for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++)
          {
            size_t i = (size_t) y * W + x;
            const float *nn = nrm.data + i * 3;
            double lx = L.x - (x + 0.5 - W / 2.0) * pitch, ly = L.y - (H / 2.0 - y - 0.5) * pitch;
            double lz = L.z - hgt.data[i];
            double r2 = lx * lx + ly * ly + lz * lz, r = sqrt (r2);
            double wx = lx / r, wy = ly / r, wz = lz / r;
            double cosi = nn[0] * wx + nn[1] * wy + nn[2] * wz;
            double hl = sqrt (wx * wx + wy * wy + (wz + 1) * (wz + 1));
            double nh = (nn[0] * wx + nn[1] * wy + nn[2] * (wz + 1)) / hl;
            double spec = nh > 0 ? spc.data[i] * (m + 8) / 8 * pow (nh, m) : 0;
            for (int c = 0; c < 3; c++)
              {
                double pred = cosi > 0 ? gain * R * R / r2 * cosi * (alb.data[i * 3 + c] + spec) : 0;
                if (pred > 0.98)
                  continue; /* clipped highlights */
                double code = 255.0 * fct_linear_to_srgb ((float) pred);
                double dv = 255.0 * img.data[i * 3 + c] - code;
                bias += dv;
                dn[n++] = fabs (dv);
              }
          }
      fct_image_free (&img);
    }
  qsort (dn, n, sizeof *dn, cmp_double);
  double med = dn[n / 2], p99 = dn[(size_t) (0.99 * (n - 1))];
  bias /= (double) n;
  fprintf (stderr, "jpeg vs equation (top tier, r00_c00): |diff| median %.2f, 99th %.2f, mean "
           "signed %.3f codes over %zu samples\n", med, p99, bias, n);
  /* Noise at value 0.4 is sqrt(0.4/20000) = 0.0045 linear = ~1.1 sRGB codes
   * there; JPEG q92 adds ~2 codes on this textured 160 x 107 image, more at
   * stroke edges and cracks (measured: median 2.2, 99th 9.8).  A wrong
   * curve, gain or fall-off is off by 5-50 codes. */
  CHECK (med <= 3.0);
  CHECK (p99 <= 12.0);
  /* Noise and JPEG errors average out; a wrong curve or gain does not. */
  CHECK (fabs (bias) < 0.3);
  free (dn);
  fct_image_free (&nrm);
  fct_image_free (&alb);
  fct_image_free (&spc);
  fct_image_free (&hgt);
  free (dome);
}

static void
test_capture (const char *out)
{
  char path[FCT_PATH_MAX];
  fct_err_t err;
  fct_err_clear (&err);
  PATHF (path, "%s/painting.json", out);
  fct_json_t *pj = NULL;
  must (fct_json_read_file (path, &pj, &err), &err);
  const fct_json_t *tiles = fct_json_get (pj, "tiles");
  CHECK (fct_json_len (tiles) == 4);
  CHECK (fct_json_number (fct_json_get (pj, "dpi"), 0) == 660);
  CHECK (strcmp (fct_json_string (fct_json_get (pj, "color"), ""), "srgb") == 0);
  double wmm = fct_json_number (fct_json_at (fct_json_get (pj, "size_mm"), 0), 0);
  double hmm = fct_json_number (fct_json_at (fct_json_get (pj, "size_mm"), 1), 0);
  fct_lp_t lp = { 0 };
  PATHF (path, "%s/dome.lp", out);
  must (fct_lp_read (path, &lp, &err), &err);
  CHECK (lp.count == 90);
  for (size_t t = 0; t < fct_json_len (tiles); t++)
    {
      const char *dir = fct_json_string (fct_json_get (fct_json_at (tiles, t), "dir"), "?");
      char tdir[FCT_PATH_MAX];
      PATHF (tdir, "%s/%s", out, dir);
      char **names = NULL;
      size_t nn = 0;
      const char *exts[] = { "jpg", NULL };
      must (fct_list_files (tdir, exts, &names, &nn, &err), &err);
      CHECK (nn == 90);
      /* LP names match the images, in order. */
      for (size_t k = 0; k < nn && k < lp.count; k++)
        CHECK (strcmp (fct_lp_basename (lp.entries[k].name), names[k]) == 0);
      fct_strv_free (&names, nn);
    }
  char **flats = NULL;
  size_t nf = 0;
  PATHF (path, "%s/flat", out);
  must (fct_list_files (path, NULL, &flats, &nf, &err), &err);
  CHECK (nf == 90);
  fct_strv_free (&flats, nf);
  fct_lp_free (&lp);
  /* The depth map at 254 DPI covers the painting. */
  fct_image_t d;
  PATHF (path, "%s/depth/depth.tif", out);
  must (fct_image_read (path, 0, &d, &err), &err);
  CHECK (d.channels == 1);
  CHECK (d.width == (int) lround (wmm / 25.4 * 254) && d.height == (int) lround (hmm / 25.4 * 254));
  fct_image_free (&d);
  const char *truth[] = { "truth/normal.exr", "truth/albedo.exr", "truth/specular.exr",
                          "truth/height.exr", "truth/poses.json", "truth/synth.json",
                          "truth/tiles/r01_c01/normal.exr", "technical/ir.tif", NULL };
  for (int i = 0; truth[i]; i++)
    {
      PATHF (path, "%s/%s", out, truth[i]);
      CHECK_MSG (fct_is_file (path), "missing %s", path);
    }
  /* Poses within their bounds. */
  fct_json_t *poses = NULL;
  PATHF (path, "%s/truth/poses.json", out);
  must (fct_json_read_file (path, &poses, &err), &err);
  const fct_json_t *pt = fct_json_get (poses, "tiles");
  CHECK (fct_json_len (pt) == 4);
  for (size_t t = 0; t < fct_json_len (pt); t++)
    {
      const fct_json_t *o = fct_json_at (pt, t);
      double rot = fct_json_number (fct_json_get (o, "rotation_deg"), 99);
      double dx = fct_json_number (fct_json_at (fct_json_get (o, "offset_px"), 0), 99);
      CHECK (fabs (rot) <= 0.5 && fabs (dx) <= 4);
    }
  fct_json_free (&poses);
  /* synth.json carries what a fit needs. */
  fct_json_t *sj = NULL;
  PATHF (path, "%s/truth/synth.json", out);
  must (fct_json_read_file (path, &sj, &err), &err);
  CHECK (fct_json_number (fct_json_get (sj, "white_reflectance"), 0) == 0.99);
  CHECK (fct_json_number (fct_json_get (fct_json_get (sj, "photometry"), "gain"), 0) == 0.85);
  fct_json_free (&sj);
  fct_json_free (&pj);
}

int
main (void)
{
  const char *bin = getenv ("FCT_BIN");
  if (!bin)
    SKIP ("FCT_BIN is not set (run through ctest)");
  PATHF (facture, "%s/facture", bin);
  if (access (facture, X_OK) != 0)
    SKIP ("%s is not built", facture);
  char base[] = "/tmp/fct_synth_cli_XXXXXX";
  REQUIRE (mkdtemp (base));
  test_usage (base);

  char out1[FCT_PATH_MAX], out2[FCT_PATH_MAX], args[3 * FCT_PATH_MAX], errf[FCT_PATH_MAX];
  PATHF (out1, "%s/cap1", base);
  PATHF (out2, "%s/cap2", base);
  PATHF (errf, "%s/stderr.txt", base);
  const char *common = "--tiles 2x2 --tile-size 160x107 --lights 90 --seed 1 --quiet";
  PATHF (args, "synth %s %s --threads 2", out1, common);
  REQUIRE (run (args, errf) == 0);
  test_capture (out1);
  test_jpeg_equation (out1);

  /* Same arguments with one thread: the same bytes (photographs, LP, JSON). */
  PATHF (args, "synth %s %s --threads 1 --no-painting-truth --no-ir", out2, common);
  REQUIRE (run (args, errf) == 0);
  char cmd[4 * FCT_PATH_MAX];
  PATHF (cmd, "cmp -s %s/tiles/r01_c00/img_007.jpg %s/tiles/r01_c00/img_007.jpg && "
              "cmp -s %s/flat/img_090.jpg %s/flat/img_090.jpg && "
              "cmp -s %s/dome.lp %s/dome.lp && "
              "cmp -s %s/truth/poses.json %s/truth/poses.json",
         out1, out2, out1, out2, out1, out2, out1, out2);
  CHECK (system (cmd) == 0);
  PATHF (cmd, "for f in %s/tiles/*/*.jpg; do cmp -s \"$f\" \"%s/${f#%s/}\" || exit 1; done", out1,
         out2, out1);
  CHECK (system (cmd) == 0);

  fct_err_t err;
  fct_err_clear (&err);
  must (fct_rm_rf (base, &err), &err);
  return fct_check_done ();
}
