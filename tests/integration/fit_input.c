/* fit_input.c: the colour rules of `facture fit` (DESIGN.md 3).
 *
 * One Lambertian scene (a bumpy surface with known normals, 12 lights) is
 * written four ways and fitted with --no-flat --flatten 0:
 *   a. 16-bit PNG of linear values          (default: linear)     -> exact
 *   b. 8-bit PNG of sRGB-encoded values     (8-bit: always sRGB)  -> exact
 *   c. 16-bit PNG of sRGB-encoded values, --input srgb            -> exact
 *   d. the same files as c without --input  (taken as linear)     -> wrong
 * "Exact" is within the quantisation: mean angular error below 0.3 deg
 * (8-bit codes are 1/255 steps of the sRGB curve: about 0.5 % of a mid
 * value, which moves a 12-light normal by ~0.1 deg); d must be at least 5x
 * worse, so the rule is not a no-op.
 */
#include "fit_common.h"

#include "facture/color.h"

#define TW 48
#define TH 32
#define NL 12

static double dirs[NL][3];

static void
normal_at (int x, int y, float *n)
{
  double hx = 0.25 * cos (x * 0.4), hy = 0.2 * sin (y * 0.5);
  double l = sqrt (hx * hx + hy * hy + 1);
  n[0] = (float) (-hx / l);
  n[1] = (float) (-hy / l);
  n[2] = (float) (1 / l);
}

/* Writes the scene into dir as img_NNN.png: type u8/u16, values sRGB or linear. */
static void
write_tile (const char *dir, fct_pixtype_t type, bool srgb)
{
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_mkdir_p (dir, &err) == 0);
  for (int k = 0; k < NL; k++)
    {
      fct_image_t img;
      REQUIRE (fct_image_alloc (&img, TW, TH, 3, &err) == 0);
      for (int y = 0; y < TH; y++)
        for (int x = 0; x < TW; x++)
          {
            float n[3];
            normal_at (x, y, n);
            double s = n[0] * dirs[k][0] + n[1] * dirs[k][1] + n[2] * dirs[k][2];
            s = s > 0 ? s : 0;
            for (int c = 0; c < 3; c++)
              {
                float v = (float) ((0.3 + 0.2 * c) * s);
                img.data[((size_t) y * TW + x) * 3 + c] = srgb ? fct_linear_to_srgb (v) : v;
              }
          }
      char p[1200];
      snprintf (p, sizeof p, "%s/img_%03d.png", dir, k + 1);
      fct_image_write_opts_t o = { .type = type };
      REQUIRE (fct_image_write (p, &img, &o, &err) == 0);
      fct_image_free (&img);
    }
}

static double
fit_error (fit_env_t *e, const char *tile, const char *out, const char *opts)
{
  int rc = fit_run (e, "fit '%s' --lp '%s' --out '%s' --no-flat --flatten 0 %s", tile,
                    fit_path (e, "dome.lp"), out, opts);
  CHECK_MSG (rc == 0, "%s: exit %d\n%s", tile, rc, fit_log (e));
  if (rc != 0)
    return 1e9;
  char p[1200];
  snprintf (p, sizeof p, "%s/normal.exr", out);
  fct_image_t n;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_image_read (p, 3, &n, &err) == 0);
  double s = 0;
  for (int y = 0; y < TH; y++)
    for (int x = 0; x < TW; x++)
      {
        float t[3];
        normal_at (x, y, t);
        s += fit_angle (n.data + 3 * ((size_t) y * TW + x), t);
      }
  fct_image_free (&n);
  return s / (TW * TH);
}

int
main (void)
{
  fit_env_t e;
  fit_env_init (&e, "fitinput");
  FILE *fp = fopen (fit_path (&e, "dome.lp"), "w");
  REQUIRE (fp);
  fprintf (fp, "%d\n", NL);
  for (int k = 0; k < NL; k++)
    {
      double el = (k < 6 ? 35 : 65) * M_PI / 180, az = (k * 60 + (k < 6 ? 0 : 30)) * M_PI / 180;
      dirs[k][0] = cos (el) * cos (az);
      dirs[k][1] = cos (el) * sin (az);
      dirs[k][2] = sin (el);
      fprintf (fp, "img_%03d.png %.6f %.6f %.6f\n", k + 1, dirs[k][0], dirs[k][1], dirs[k][2]);
    }
  fclose (fp);
  char a[1100], b[1100], c[1100];
  snprintf (a, sizeof a, "%s", fit_path (&e, "lin16"));
  snprintf (b, sizeof b, "%s", fit_path (&e, "srgb8"));
  snprintf (c, sizeof c, "%s", fit_path (&e, "srgb16"));
  write_tile (a, FCT_PIX_U16, false);
  write_tile (b, FCT_PIX_U8, true);
  write_tile (c, FCT_PIX_U16, true);
  double ea = fit_error (&e, a, fit_path (&e, "oa"), "");
  double eb = fit_error (&e, b, fit_path (&e, "ob"), "");
  double ec = fit_error (&e, c, fit_path (&e, "oc"), "--input srgb");
  double ed = fit_error (&e, c, fit_path (&e, "od"), "");
  fprintf (stderr, "mean angle: linear16 %.4f, srgb8 %.4f, srgb16 --input srgb %.4f, "
           "srgb16 as linear %.4f deg\n", ea, eb, ec, ed);
  CHECK (ea < 0.3);
  CHECK (eb < 0.3);
  CHECK (ec < 0.3);
  CHECK (ed > 5 * fmax (ea, fmax (eb, ec)));
  /* --input linear on the linear files is the default's answer. */
  double ea2 = fit_error (&e, a, fit_path (&e, "oa2"), "--input linear");
  CHECK_NEAR (ea2, ea, 1e-12);
  fit_env_done (&e);
  return fct_check_done ();
}
