/* fit_real.c: `facture fit` on the real 240-light capture in
 * $FCT_DATA_DIR/rti-loewenkopf-240 (a carved lion head, 64x43 JPEGs; its
 * README.md).  It must fit without error, and its normals must point as
 * the README's own check says for the frame x right, y up, z to camera:
 * on the object, mean nx < 0 in the left quarter and > 0 in the right
 * quarter, mean ny > 0 in the top rows and < 0 in the bottom rows.
 *
 * "On the object": pixels whose median-projection luminance is above half
 * of the image's 90th percentile (the background cloth is dark).  The fit
 * is compared unflattened (normal_raw.exr) and, with the default
 * flattening, normal.exr as well: flattening must not flip the signs.
 */
#include "fit_common.h"

static int
cmp_float (const void *a, const void *b)
{
  float x = *(const float *) a, y = *(const float *) b;
  return x < y ? -1 : x > y;
}

static void
check_signs (const char *path, const fct_image_t *med, const char *what)
{
  fct_image_t n;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_image_read (path, 3, &n, &err) == 0);
  REQUIRE (n.width == med->width && n.height == med->height);
  int w = n.width, h = n.height;
  size_t np = (size_t) w * h;
  float *lum = malloc (np * sizeof (float)), *sorted = malloc (np * sizeof (float));
  REQUIRE (lum && sorted);
  for (size_t i = 0; i < np; i++)
    lum[i] = sorted[i] = 0.2126f * med->data[3 * i] + 0.7152f * med->data[3 * i + 1]
                         + 0.0722f * med->data[3 * i + 2];
  qsort (sorted, np, sizeof *sorted, cmp_float);
  float thr = 0.5f * sorted[(size_t) (0.9 * (np - 1))];
  double sl = 0, sr = 0, st = 0, sb = 0;
  int cl = 0, cr = 0, ct = 0, cb = 0, bad = 0;
  for (int y = 0; y < h; y++)
    for (int x = 0; x < w; x++)
      {
        size_t i = (size_t) y * w + x;
        const float *v = n.data + 3 * i;
        double len = sqrt (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        if (!(fabs (len - 1) < 1e-3) || !(v[2] > 0))
          bad++;
        if (lum[i] < thr)
          continue;
        if (x < w / 4)
          sl += v[0], cl++;
        if (x >= w - w / 4)
          sr += v[0], cr++;
        if (y < h / 4)
          st += v[1], ct++;
        if (y >= h - h / 4)
          sb += v[1], cb++;
      }
  REQUIRE (cl > 10 && cr > 10 && ct > 10 && cb > 10);
  fprintf (stderr, "%s: object mean nx left %.3f right %.3f, ny top %.3f bottom %.3f (%d/%d/%d/%d px)\n",
           what, sl / cl, sr / cr, st / ct, sb / cb, cl, cr, ct, cb);
  CHECK (sl / cl < 0);
  CHECK (sr / cr > 0);
  CHECK (st / ct > 0);
  CHECK (sb / cb < 0);
  /* Every stored normal is a unit vector facing the camera. */
  CHECK_MSG (bad == 0, "%s: %d normals not unit or facing away", what, bad);
  free (lum);
  free (sorted);
  fct_image_free (&n);
}

int
main (void)
{
  const char *data = getenv ("FCT_DATA_DIR");
  char dir[1024];
  snprintf (dir, sizeof dir, "%s/rti-loewenkopf-240", data ? data : "../shared/data");
  char lp[1100], jpg[1100];
  snprintf (lp, sizeof lp, "%s/dirs.lp", dir);
  snprintf (jpg, sizeof jpg, "%s/jpg", dir);
  if (!fit_exists (lp) || !fit_exists (jpg))
    SKIP ("%s is absent (real capture not available on this machine)", dir);
  fit_env_t e;
  fit_env_init (&e, "fitreal");
  const char *out = fit_path (&e, "out");
  int rc = fit_run (&e, "fit '%s' --lp '%s' --out '%s' --threads 2", jpg, lp, out);
  CHECK_MSG (rc == 0, "exit %d\n%s", rc, fit_log (&e));
  REQUIRE (rc == 0);
  /* No flat set above the folder: it says so and goes on. */
  CHECK (strstr (fit_log (&e), "no flat-field set") != NULL);
  fct_image_t med;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_image_read (fit_path (&e, "out/albedo_median.png"), 3, &med, &err) == 0);
  check_signs (fit_path (&e, "out/normal_raw.exr"), &med, "robust, raw");
  check_signs (fit_path (&e, "out/normal.exr"), &med, "robust, flattened");
  /* Plain least squares gives the same orientation. */
  rc = fit_run (&e, "fit '%s' --lp '%s' --out '%s' --method lsq --flatten 0", jpg, lp,
                fit_path (&e, "lsq"));
  CHECK_MSG (rc == 0, "lsq: exit %d\n%s", rc, fit_log (&e));
  if (rc == 0)
    check_signs (fit_path (&e, "lsq/normal.exr"), &med, "lsq");
  /* Every product is there; report.json names 240 lights, all used. */
  static const char *const files[] = { "normal.exr", "normal_raw.exr", "normal.png", "albedo.exr",
                                       "albedo.png", "albedo_median.png", "specular.exr",
                                       "specular.png", "specular_max.exr", "specular_max.png",
                                       "residual.exr", "report.json" };
  for (size_t i = 0; i < sizeof files / sizeof *files; i++)
    {
      char p[1200];
      snprintf (p, sizeof p, "out/%s", files[i]);
      CHECK_MSG (fit_exists (fit_path (&e, p)), "missing %s", files[i]);
    }
  char *rep = NULL;
  size_t len = 0;
  REQUIRE (fct_read_file (fit_path (&e, "out/report.json"), 1 << 24, &rep, &len, &err) == 0);
  CHECK (strstr (rep, "\"count\": 240") || strstr (rep, "\"count\":240"));
  CHECK (strstr (rep, "\"used\": 240") || strstr (rep, "\"used\":240"));
  free (rep);
  fct_image_free (&med);
  fit_env_done (&e);
  return fct_check_done ();
}
