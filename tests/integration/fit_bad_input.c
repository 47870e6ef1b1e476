/* fit_bad_input.c: `facture fit` on broken tiles.
 *
 * A small good tile (6 JPEGs of 32x24 of a lit textured plane, an LP file)
 * is made, fitted once (it must succeed and write report.json), then broken
 * one way at a time.  Each case must exit non-zero, print a message that
 * names the file and the problem, and leave no report.json and no
 * temporary file in OUT.  The first failing case reuses the good run's
 * OUT, so it also checks that an old report.json is removed.  The last
 * case is the capture's painting.json white_reflectance, good and bad.
 */
#include "fit_common.h"

#include <math.h>

#include "facture/json.h"

#define TW 32
#define TH 24
#define NL 6

static const double DIRS[NL][3] = {
  { 0.5, 0.0, 0.866 }, { -0.5, 0.0, 0.866 }, { 0.0, 0.5, 0.866 },
  { 0.0, -0.5, 0.866 }, { 0.35, 0.35, 0.866 }, { 0.0, 0.0, 1.0 },
};

static void
write_image (const char *path, int w, int h, int k)
{
  fct_image_t img;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_image_alloc (&img, w, h, 3, &err) == 0);
  for (int y = 0; y < h; y++)
    for (int x = 0; x < w; x++)
      for (int c = 0; c < 3; c++)
        {
          double a = 0.3 + 0.2 * sin (x * 0.7 + c) * cos (y * 0.5);
          img.data[((size_t) y * w + x) * 3 + c] = (float) (a * DIRS[k][2]);
        }
  fct_image_write_opts_t o = { .type = FCT_PIX_U8, .quality = 95 };
  REQUIRE (fct_image_write (path, &img, &o, &err) == 0);
  fct_image_free (&img);
}

static void
write_lp (const char *path, int n, const char *override_line, int at)
{
  FILE *fp = fopen (path, "w");
  REQUIRE (fp);
  fprintf (fp, "%d\n", n);
  for (int k = 0; k < n; k++)
    {
      if (override_line && k == at)
        fprintf (fp, "%s\n", override_line);
      else
        fprintf (fp, "img_%03d.jpg %.6f %.6f %.6f\n", k + 1, DIRS[k % NL][0], DIRS[k % NL][1],
                 DIRS[k % NL][2]);
    }
  fclose (fp);
}

/* A fresh capture cap<i>/ with tiles/t/ of NL images and dome.lp. */
static const char *
make_capture (fit_env_t *e, int i)
{
  static char tile[1024];
  char rel[64];
  snprintf (rel, sizeof rel, "cap%d/tiles/t", i);
  snprintf (tile, sizeof tile, "%s", fit_path (e, rel));
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_mkdir_p (tile, &err) == 0);
  for (int k = 0; k < NL; k++)
    {
      char p[1100];
      snprintf (p, sizeof p, "%s/img_%03d.jpg", tile, k + 1);
      write_image (p, TW, TH, k);
    }
  snprintf (rel, sizeof rel, "cap%d/dome.lp", i);
  write_lp (fit_path (e, rel), NL, NULL, 0);
  return tile;
}

/* A flat-field folder of n white images named img_NNN.jpg. */
static void
write_flats (const char *dir, int n)
{
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_mkdir_p (dir, &err) == 0);
  for (int k = 0; k < n; k++)
    {
      char p[1200];
      snprintf (p, sizeof p, "%s/img_%03d.jpg", dir, k + 1);
      write_image (p, TW, TH, k % NL);
    }
}

static int ncase;

/* Runs the fit of tile into out and checks the failure. */
static void
expect_fail (fit_env_t *e, const char *what, const char *tile, const char *out,
             const char *extra, const char *must1, const char *must2)
{
  ncase++;
  /* extra replaces the default --no-flat */
  int rc = fit_run (e, "fit '%s' --out '%s' --threads 2 %s", tile, out, extra ? extra : "--no-flat");
  const char *log = fit_log (e);
  char rp[1200];
  snprintf (rp, sizeof rp, "%s/report.json", out);
  CHECK_MSG (rc > 0 && rc != 77, "%s: exit status %d\n%s", what, rc, log);
  CHECK_MSG (must1 == NULL || strstr (log, must1), "%s: message lacks \"%s\":\n%s", what, must1, log);
  CHECK_MSG (must2 == NULL || strstr (log, must2), "%s: message lacks \"%s\":\n%s", what, must2, log);
  CHECK_MSG (!fit_exists (rp), "%s: report.json left in %s", what, out);
  CHECK_MSG (!fit_has_tmp (out), "%s: temporary files left in %s", what, out);
  fprintf (stderr, "case %-22s exit %d: %s", what, rc, strstr (log, "facture fit:") ? strstr (log, "facture fit:") : log);
}

int
main (void)
{
  fit_env_t e;
  fit_env_init (&e, "fitbad");

  /* The good tile fits. */
  const char *tile = make_capture (&e, 0);
  char out0[1024];
  snprintf (out0, sizeof out0, "%s", fit_path (&e, "out0"));
  int rc = fit_run (&e, "fit '%s' --out '%s' --no-flat --threads 2", tile, out0);
  CHECK_MSG (rc == 0, "good tile: exit %d\n%s", rc, fit_log (&e));
  char rp[1200];
  snprintf (rp, sizeof rp, "%s/report.json", out0);
  CHECK (fit_exists (rp));

  /* 1. Unreadable image (not an image at all), into the good run's OUT. */
  {
    const char *t = make_capture (&e, 1);
    char p[1100];
    snprintf (p, sizeof p, "%s/img_002.jpg", t);
    FILE *fp = fopen (p, "w");
    REQUIRE (fp);
    fputs ("this is not a JPEG file\n", fp);
    fclose (fp);
    expect_fail (&e, "unreadable image", t, out0, NULL, "img_002.jpg", NULL);
  }
  /* 2. Truncated JPEG: the header decodes, the rows do not. */
  {
    const char *t = make_capture (&e, 2);
    char p[1100];
    snprintf (p, sizeof p, "%s/img_004.jpg", t);
    struct stat st;
    REQUIRE (stat (p, &st) == 0);
    /* Cut at 85 %: past the headers, inside the entropy-coded rows. */
    REQUIRE (truncate (p, st.st_size * 85 / 100) == 0);
    expect_fail (&e, "truncated JPEG", t, fit_path (&e, "out2"), NULL, "img_004.jpg", NULL);
    CHECK_MSG (strstr (fit_log (&e), "truncated") || strstr (fit_log (&e), "Premature end"),
               "truncated JPEG: the message does not say so:\n%s", fit_log (&e));
  }
  /* 3. An image of another size. */
  {
    const char *t = make_capture (&e, 3);
    char p[1100];
    snprintf (p, sizeof p, "%s/img_005.jpg", t);
    write_image (p, TW + 8, TH, 4);
    expect_fail (&e, "different sizes", t, fit_path (&e, "out3"), NULL, "img_005.jpg", "40x24");
  }
  /* 4. LP count != images (a photograph is missing). */
  {
    const char *t = make_capture (&e, 4);
    char p[1100];
    snprintf (p, sizeof p, "%s/img_006.jpg", t);
    REQUIRE (unlink (p) == 0);
    expect_fail (&e, "missing image", t, fit_path (&e, "out4"), NULL, "dome.lp",
                 "lists 6 lights but");
  }
  /* 5. Zero light vector. */
  {
    const char *t = make_capture (&e, 5);
    write_lp (fit_path (&e, "cap5/dome.lp"), NL, "img_003.jpg 0 0 0", 2);
    expect_fail (&e, "zero light vector", t, fit_path (&e, "out5"), NULL, "dome.lp:4", "zero");
  }
  /* 6. NaN light vector. */
  {
    const char *t = make_capture (&e, 6);
    write_lp (fit_path (&e, "cap6/dome.lp"), NL, "img_002.jpg nan 0.1 0.9", 1);
    expect_fail (&e, "NaN light vector", t, fit_path (&e, "out6"), NULL, "dome.lp:3", NULL);
  }
  /* 7. Fewer than 3 usable lights: 4 of the 6 below the painting plane. */
  {
    const char *t = make_capture (&e, 7);
    FILE *fp = fopen (fit_path (&e, "cap7/dome.lp"), "w");
    REQUIRE (fp);
    fprintf (fp, "6\n");
    for (int k = 0; k < NL; k++)
      fprintf (fp, "img_%03d.jpg 0.6 %.1f %s\n", k + 1, 0.1 * k, k < 2 ? "0.8" : "-0.2");
    fclose (fp);
    expect_fail (&e, "2 usable lights", t, fit_path (&e, "out7"), NULL, "only 2 usable lights",
                 "at least 3");
  }
  /* 8. Lights that do not span 3-D (all in one vertical plane). */
  {
    const char *t = make_capture (&e, 8);
    FILE *fp = fopen (fit_path (&e, "cap8/dome.lp"), "w");
    REQUIRE (fp);
    fprintf (fp, "6\n");
    for (int k = 0; k < NL; k++)
      fprintf (fp, "img_%03d.jpg %.4f 0 %.4f\n", k + 1, cos (0.3 + 0.2 * k), sin (0.3 + 0.2 * k));
    fclose (fp);
    expect_fail (&e, "coplanar lights", t, fit_path (&e, "out8"), NULL, "dome.lp", "coplanar");
  }
  /* 9. No LP anywhere, and a missing tile folder. */
  {
    const char *t = make_capture (&e, 9);
    REQUIRE (unlink (fit_path (&e, "cap9/dome.lp")) == 0);
    expect_fail (&e, "no LP file", t, fit_path (&e, "out9"), NULL, "no dome.lp found", "--lp");
    expect_fail (&e, "missing tile folder", fit_path (&e, "nowhere/tiles/t"), fit_path (&e, "out9b"),
                 NULL, "nowhere/tiles/t", "not found");
  }
  /* 10. A flat set with the wrong number of images, and a missing --flat. */
  {
    const char *t = make_capture (&e, 10);
    write_flats (fit_path (&e, "cap10/flat"), NL - 1);
    ncase++;
    rc = fit_run (&e, "fit '%s' --out '%s'", t, fit_path (&e, "out10"));
    CHECK_MSG (rc > 0 && strstr (fit_log (&e), "5 flat-field images for 6"), "flat count: %d\n%s",
               rc, fit_log (&e));
    CHECK (!fit_exists (fit_path (&e, "out10/report.json")));
    expect_fail (&e, "missing --flat folder", t, fit_path (&e, "out10b"), "--flat /nonexistent/flat",
                 "/nonexistent/flat", "not found");
  }
  /* 11. painting.json's white_reflectance: used when it is a reflectance
   * (report.json says where the value came from), an error naming the
   * file and the member when it is not, and an error when the file is not
   * JSON. */
  {
    const char *t = make_capture (&e, 11);
    write_flats (fit_path (&e, "cap11/flat"), NL);
    fct_err_t err;
    fct_err_clear (&err);
    const char *pj = fit_path (&e, "cap11/painting.json");
    FILE *fp = fopen (pj, "w");
    REQUIRE (fp);
    fputs ("{\"id\": \"p\", \"white_reflectance\": 0.5}\n", fp);
    fclose (fp);
    rc = fit_run (&e, "fit '%s' --out '%s' --threads 2", t, fit_path (&e, "out11"));
    CHECK_MSG (rc == 0, "white from painting.json: exit %d\n%s", rc, fit_log (&e));
    fct_json_t *rep = NULL;
    if (rc == 0 && fct_json_read_file (fit_path (&e, "out11/report.json"), &rep, &err) == 0)
      {
        const fct_json_t *in = fct_json_get (rep, "inputs");
        CHECK (fct_json_number (fct_json_get (in, "white_reflectance"), 0) == 0.5);
        CHECK (strcmp (fct_json_string (fct_json_get (in, "white_reflectance_from"), ""),
                       "painting.json") == 0);
        fct_json_free (&rep);
      }
    else
      CHECK_MSG (false, "out11/report.json: %s", err.msg);
    fp = fopen (pj, "w");
    REQUIRE (fp);
    fputs ("{\"id\": \"p\", \"white_reflectance\": 1.5}\n", fp);
    fclose (fp);
    expect_fail (&e, "white_reflectance 1.5", t, fit_path (&e, "out11b"), "", "painting.json",
                 "white_reflectance");
    fp = fopen (pj, "w");
    REQUIRE (fp);
    fputs ("{\"id\": \"p\", \"white_reflectance\": }\n", fp);
    fclose (fp);
    expect_fail (&e, "painting.json not JSON", t, fit_path (&e, "out11c"), "", "painting.json",
                 NULL);
  }
  fprintf (stderr, "%d failure cases checked\n", ncase);
  fit_env_done (&e);
  return fct_check_done ();
}
