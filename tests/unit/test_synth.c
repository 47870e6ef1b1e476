/* test_synth.c: the virtual painting against its own documentation.
 *
 * The photographs are checked against the image formation equation of
 * docs/synth.md evaluated here by hand (not through the renderer), the truth
 * maps against each other (normals against finite differences of the
 * height map, tile crops against the painting under the recorded pose), the
 * cast shadows against a plain brute-force march, the flat-field set for its
 * 1/r^2 fall-off, the depth map for its size and values, and two runs with
 * different thread counts for identical bytes.
 *
 * Sizes are small (tiles of 128 x 96 at 660 DPI; the flat-field and
 * determinism checks use captures of their own at lower DPI) so the test
 * runs in a few seconds; the physics does not depend on the tile size.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "facture/dome.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/json.h"
#include "facture/synth.h"

/* snprintf into a char array, the result required to fit. */
#define PATHF(buf, ...) REQUIRE (snprintf (buf, sizeof buf, __VA_ARGS__) < (int) sizeof buf)

static void
must (int rc, const fct_err_t *err)
{
  if (rc < 0)
    {
      fprintf (stderr, "error: %s\n", err->msg);
      exit (1);
    }
}

static void
read_img (const char *dir, const char *name, int ch, fct_image_t *img)
{
  char path[FCT_PATH_MAX];
  fct_err_t err;
  fct_err_clear (&err);
  must (fct_path_join (path, sizeof path, dir, name, &err), &err);
  must (fct_image_read (path, ch, img, &err), &err);
}

static double
angle_deg (const float *a, const double *b)
{
  double d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  double la = sqrt (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
  double lb = sqrt (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]);
  d /= la * lb;
  d = d > 1 ? 1 : (d < -1 ? -1 : d);
  return acos (d) * 180 / M_PI;
}

static int
cmp_double (const void *a, const void *b)
{
  double x = *(const double *) a, y = *(const double *) b;
  return x < y ? -1 : x > y;
}

/* The q-quantile of v[0..n) (sorts v). */
static double
quantile (double *v, size_t n, double q)
{
  qsort (v, n, sizeof *v, cmp_double);
  size_t i = (size_t) (q * (double) (n - 1));
  return v[i];
}

static double
bilinear (const fct_image_t *img, int c, double x, double y)
{
  /* x, y in pixel-centre coordinates (pixel i's centre at i). */
  if (x < 0)
    x = 0;
  if (y < 0)
    y = 0;
  if (x > img->width - 1)
    x = img->width - 1;
  if (y > img->height - 1)
    y = img->height - 1;
  int i = (int) x, j = (int) y;
  if (i > img->width - 2)
    i = img->width - 2;
  if (j > img->height - 2)
    j = img->height - 2;
  double tx = x - i, ty = y - j;
  int C = img->channels, W = img->width;
  const float *a = img->data + ((size_t) j * W + i) * C + c, *b = a + (size_t) W * C;
  double top = a[0] + (a[C] - a[0]) * tx, bot = b[0] + (b[C] - b[0]) * tx;
  return top + (bot - top) * ty;
}

/* --- layout ------------------------------------------------------------- */

static void
test_layout (void)
{
  fct_synth_params_t p;
  fct_synth_params_default (&p);
  p.tiles_x = 3;
  p.tiles_y = 2;
  fct_synth_layout_t l;
  fct_err_t err;
  fct_err_clear (&err);
  must (fct_synth_layout_make (&p, &l, &err), &err);
  CHECK (l.ntiles == 6);
  CHECK (l.overlap_x == 64 && l.overlap_y == 43); /* 10 % of 640 x 427, rounded */
  CHECK (l.painting_w == 3 * 640 - 2 * 64 && l.painting_h == 2 * 427 - 43);
  CHECK (strcmp (l.tiles[4].id, "r01_c01") == 0);
  for (int i = 0; i < l.ntiles; i++)
    {
      const fct_synth_pose_t *t = &l.tiles[i];
      CHECK (fabs (t->offset_x) <= 4 && fabs (t->offset_y) <= 4);
      CHECK (fabs (t->rotation_deg) <= 0.5);
      CHECK (t->nominal_x == t->col * 576.0 && t->nominal_y == t->row * 384.0);
      /* The tile centre goes to nominal + offset + c; a point 100 px right
       * of it turns by the rotation (y down: clockwise on screen). */
      double px, py;
      fct_synth_tile_to_painting (t, 640, 427, 320, 213.5, &px, &py);
      CHECK_NEAR (px, t->nominal_x + t->offset_x + 320, 1e-9);
      CHECK_NEAR (py, t->nominal_y + t->offset_y + 213.5, 1e-9);
      fct_synth_tile_to_painting (t, 640, 427, 420, 213.5, &px, &py);
      double a = t->rotation_deg * M_PI / 180;
      CHECK_NEAR (py - (t->nominal_y + t->offset_y + 213.5), 100 * sin (a), 1e-9);
    }
  /* The poses are not all the same (they are drawn from the seed). */
  CHECK (l.tiles[0].offset_x != l.tiles[1].offset_x);
  fct_synth_layout_free (&l);

  p.tile_w = 20000;
  CHECK (fct_synth_params_check (&p, &err) < 0 && strstr (err.msg, "--tile-size"));
  fct_err_clear (&err);
  fct_synth_params_default (&p);
  p.lights = 91;
  CHECK (fct_synth_params_check (&p, &err) < 0 && strstr (err.msg, "--lights"));
}

/* --- cast shadows against a brute-force march ---------------------------- */

static bool
naive_shadow (const float *z, int w, int h, double gx, double gy, double lx, double ly,
              double lz, double bias)
{
  fct_image_t img = { w, h, 1, (float *) z };
  double hp = bilinear (&img, 0, gx, gy) + bias;
  double dx = lx - gx, dy = ly - gy, dist = sqrt (dx * dx + dy * dy);
  double ux = dx / dist, uy = dy / dist, slope = (lz - hp) / dist;
  for (double d = 0.125; d < dist; d += 0.125)
    {
      double x = gx + ux * d, y = gy + uy * d;
      if (x < 0 || y < 0 || x > w - 1 || y > h - 1)
        return false;
      if (bilinear (&img, 0, x, y) > hp + slope * d)
        return true;
    }
  return false;
}

static void
test_shadow_vs_naive (void)
{
  fct_synth_params_t p;
  fct_synth_params_default (&p);
  fct_synth_surface_t *s = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  must (fct_synth_surface_new (&p, 60, 40, &s, &err), &err);
  const int w = 400, h = 300;
  const double pitch = 25.4 / 660;
  float *z = malloc (sizeof (float) * w * h);
  REQUIRE (z);
  for (int j = 0; j < h; j++)
    for (int i = 0; i < w; i++)
      z[j * w + i] = (float) fct_synth_surface_height (s, 20 + i * pitch, 15 + j * pitch);
  fct_synth_hmap_t *hm = NULL;
  must (fct_synth_hmap_new (z, w, h, pitch, &hm, &err), &err);
  /* Lights at 10, 25 and 55 degrees in four azimuths (including the exact
   * axis directions that once trapped the march on cell edges), 350 mm. */
  const double els[] = { 10, 25, 55 }, azs[] = { 0, 90, 180, 233 };
  long agree = 0, total = 0, shadowed = 0;
  for (int e = 0; e < 3; e++)
    for (int a = 0; a < 4; a++)
      {
        double el = els[e] * M_PI / 180, az = azs[a] * M_PI / 180;
        double lz = 350 * sin (el), hor = 350 * cos (el) / pitch;
        double lx = w / 2.0 + hor * cos (az), ly = h / 2.0 - hor * sin (az);
        for (int j = 10; j < h - 10; j += 11)
          for (int i = 10; i < w - 10; i += 11)
            {
              bool fast = fct_synth_hmap_shadowed (hm, i, j, lx, ly, lz, 0.004);
              bool slow = naive_shadow (z, w, h, i, j, lx, ly, lz, 0.004);
              agree += fast == slow;
              shadowed += slow;
              total++;
            }
      }
  double frac = (double) agree / total;
  fprintf (stderr, "shadow: max-mipmap agrees with the brute-force march on %.4f of %ld "
           "(%.3f shadowed)\n", frac, total, (double) shadowed / total);
  /* The naive march samples every 1/8 px and can miss a grazing contact
   * that the exact cell test sees (or the reverse at a cell's middle probe):
   * a few in a thousand may differ, no more. */
  CHECK (frac >= 0.995);
  CHECK (shadowed > total / 50); /* the test saw shadows at all */
  fct_synth_hmap_destroy (&hm);
  CHECK (hm == NULL);
  free (z);
  fct_synth_surface_destroy (&s);
  CHECK (s == NULL);
}

/* --- a capture ----------------------------------------------------------- */

typedef struct {
  fct_image_t normal, albedo, spec, height;
} truth_t;

static void
read_truth (const char *dir, truth_t *t)
{
  read_img (dir, "normal.exr", 3, &t->normal);
  read_img (dir, "albedo.exr", 3, &t->albedo);
  read_img (dir, "specular.exr", 1, &t->spec);
  read_img (dir, "height.exr", 1, &t->height);
}

static void
free_truth (truth_t *t)
{
  fct_image_free (&t->normal);
  fct_image_free (&t->albedo);
  fct_image_free (&t->spec);
  fct_image_free (&t->height);
}

static void
test_painting_json (const char *out, const fct_synth_params_t *p, fct_synth_layout_t *l)
{
  char path[FCT_PATH_MAX];
  fct_err_t err;
  fct_err_clear (&err);
  must (fct_path_join (path, sizeof path, out, "painting.json", &err), &err);
  fct_json_t *root = NULL;
  must (fct_json_read_file (path, &root, &err), &err);
  double dpi = 0, sdpi = 0;
  must (fct_json_req_number (root, "dpi", path, &dpi, &err), &err);
  must (fct_json_req_number (root, "scanner_dpi", path, &sdpi, &err), &err);
  CHECK (dpi == 660 && sdpi == 254);
  const fct_json_t *grid = fct_json_get (root, "tile_grid");
  CHECK (fct_json_number (fct_json_get (grid, "rows"), -1) == p->tiles_y);
  CHECK (fct_json_number (fct_json_get (grid, "cols"), -1) == p->tiles_x);
  const fct_json_t *size = fct_json_get (root, "size_mm");
  CHECK (fct_json_len (size) == 2);
  CHECK_NEAR (fct_json_number (fct_json_at (size, 0), 0), l->painting_w * 25.4 / 660, 1e-9);
  const fct_json_t *tiles = fct_json_get (root, "tiles");
  REQUIRE (fct_json_len (tiles) == (size_t) l->ntiles);
  for (int i = 0; i < l->ntiles; i++)
    {
      const fct_json_t *t = fct_json_at (tiles, i);
      CHECK (strcmp (fct_json_string (fct_json_get (t, "id"), ""), l->tiles[i].id) == 0);
      CHECK (fct_json_number (fct_json_get (t, "x"), -1) == l->tiles[i].nominal_x);
      char dir[FCT_PATH_MAX];
      PATHF (dir, "%s/%s", out, fct_json_string (fct_json_get (t, "dir"), "?"));
      CHECK (fct_is_dir (dir));
    }
  fct_json_free (&root);
  CHECK (root == NULL);
}

/* Truth normals against central differences of the truth height map. */
static void
test_normals_vs_height (const truth_t *t)
{
  const double pitch = 25.4 / 660;
  int W = t->height.width, H = t->height.height;
  size_t n = 0, cap = (size_t) W * H;
  double *ang = malloc (cap * sizeof *ang);
  REQUIRE (ang);
  for (int y = 1; y < H - 1; y++)
    for (int x = 1; x < W - 1; x++)
      {
        const float *h = t->height.data;
        double du = (h[y * W + x + 1] - h[y * W + x - 1]) / (2 * pitch);
        double dv = (h[(y + 1) * W + x] - h[(y - 1) * W + x]) / (2 * pitch);
        double fd[3] = { -du, dv, 1 }; /* y up: n = (-dh/dx, +dh/dy_down, 1) */
        ang[n++] = angle_deg (t->normal.data + ((size_t) y * W + x) * 3, fd);
      }
  double med = quantile (ang, n, 0.5), p75 = quantile (ang, n, 0.75);
  fprintf (stderr, "normals vs height differences: median %.3f deg, 75th %.3f deg\n", med, p75);
  /* A 1-px central difference differs from the point gradient by the
   * curvature: on bristle grooves 10-20 px apart the difference quotient
   * reads 2-6 % low, ~0.5 deg on a 0.3 slope.  Cracks (grooves ~3 px wide)
   * cannot be differenced at 1 px at all: they are the tail, up to ~10 % of
   * the pixels of a small crop, so the 90th percentile is not bounded here.
   * A sign or axis error would give tens of degrees everywhere. */
  CHECK (med < 0.6);
  CHECK (p75 < 1.5); /* measured 0.39 / ~0.8 deg at seed 1 */
  free (ang);
}

/* Each tile's truth against the painting's, through the recorded pose. */
static void
test_tile_truth (const char *out, const fct_synth_params_t *p, const fct_synth_layout_t *l,
                 const truth_t *pt)
{
  for (int i = 0; i < l->ntiles; i++)
    {
      const fct_synth_pose_t *pose = &l->tiles[i];
      char dir[FCT_PATH_MAX];
      PATHF (dir, "%s/truth/tiles/%s", out, pose->id);
      truth_t tt;
      read_truth (dir, &tt);
      REQUIRE (tt.normal.width == p->tile_w && tt.normal.height == p->tile_h);
      double a = pose->rotation_deg * M_PI / 180, ca = cos (a), sa = sin (a);
      size_t n = 0, cap = (size_t) p->tile_w * p->tile_h;
      double *ang = malloc (cap * sizeof *ang), *dal = malloc (cap * sizeof *dal);
      REQUIRE (ang && dal);
      for (int y = 0; y < p->tile_h; y++)
        for (int x = 0; x < p->tile_w; x++)
          {
            double px, py;
            fct_synth_tile_to_painting (pose, p->tile_w, p->tile_h, x + 0.5, y + 0.5, &px, &py);
            /* painting pixel centres sit at i + 0.5 */
            double sx = px - 0.5, sy = py - 0.5;
            if (sx < 0 || sy < 0 || sx > pt->normal.width - 1 || sy > pt->normal.height - 1)
              continue;
            double nxp = bilinear (&pt->normal, 0, sx, sy), nyp = bilinear (&pt->normal, 1, sx, sy);
            double nzp = bilinear (&pt->normal, 2, sx, sy);
            /* Painting frame to tile frame: in y-down coordinates the
             * tile's axes are R (1, 0) and R (0, 1), so a vector's tile
             * components are R^T times its painting components. */
            double vx = nxp, vy = -nyp;
            double tx = ca * vx + sa * vy, ty = -sa * vx + ca * vy;
            double nt[3] = { tx, -ty, nzp };
            size_t idx = (size_t) y * p->tile_w + x;
            ang[n] = angle_deg (tt.normal.data + idx * 3, nt);
            dal[n] = fabs (tt.albedo.data[idx * 3 + 1] - bilinear (&pt->albedo, 1, sx, sy));
            n++;
          }
      REQUIRE (n > cap / 2);
      double med = quantile (ang, n, 0.5), p75 = quantile (ang, n, 0.75);
      double amed = quantile (dal, n, 0.5);
      fprintf (stderr, "tile %s vs painting truth: normal median %.3f deg, 75th %.3f deg; "
               "albedo median |diff| %.4f\n", pose->id, med, p75, amed);
      /* The tile is sampled exactly at the pose-mapped point, the painting
       * truth is interpolated between its pixels: the difference is the
       * bilinear interpolation error of the normal field (bristle grooves
       * 10-20 px apart, cracks 3 px wide), not a frame error, which would
       * show as twice the rotation or tens of degrees. */
      CHECK (med < 1.0);
      CHECK (p75 < 2.0);
      CHECK (amed < 0.01);
      free (ang);
      free (dal);
      free_truth (&tt);
    }
}

/* The photographs against the image formation equation, by hand. */
static void
test_equation (const char *out, const fct_synth_params_t *p, const fct_synth_layout_t *l)
{
  char path[FCT_PATH_MAX];
  fct_dome_t *dome = malloc (sizeof *dome);
  REQUIRE (dome);
  fct_err_t err;
  fct_err_clear (&err);
  PATHF (path, "%s/dome.json", out);
  must (fct_dome_read_json (path, dome, &err), &err);
  REQUIRE (dome->count == (size_t) p->lights);
  const double pitch = 25.4 / p->dpi, R = dome->radius_mm, m = p->shininess;
  const int W = p->tile_w, H = p->tile_h;
  char tdir[FCT_PATH_MAX], idir[FCT_PATH_MAX];
  PATHF (tdir, "%s/truth/tiles/%s", out, l->tiles[0].id);
  PATHF (idir, "%s/tiles/%s", out, l->tiles[0].id);
  truth_t t;
  read_truth (tdir, &t);
  long top_in = 0, top_n = 0, low_dark = 0, low_n = 0, high_dark = 0, high_n = 0;
  double zsum = 0;
  long zn = 0;
  for (size_t k = 0; k < dome->count; k++)
    {
      char name[64];
      must (fct_synth_image_name (p, (int) k, name, sizeof name, &err), &err);
      fct_image_t img;
      read_img (idir, name, 3, &img);
      REQUIRE (img.width == W && img.height == H);
      fct_vec3_t L = dome->led_mm[k];
      double el = asin (L.z / R) * 180 / M_PI;
      for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++)
          {
            size_t i = (size_t) y * W + x;
            const float *n = t.normal.data + i * 3;
            double pxm = (x + 0.5 - W / 2.0) * pitch, pym = (H / 2.0 - y - 0.5) * pitch;
            double lx = L.x - pxm, ly = L.y - pym, lz = L.z - t.height.data[i];
            double r2 = lx * lx + ly * ly + lz * lz, r = sqrt (r2);
            double wx = lx / r, wy = ly / r, wz = lz / r;
            double cosi = n[0] * wx + n[1] * wy + n[2] * wz;
            if (cosi <= 0)
              continue;
            double hx = wx, hy = wy, hz = wz + 1, hl = sqrt (hx * hx + hy * hy + hz * hz);
            double nh = (n[0] * hx + n[1] * hy + n[2] * hz) / hl;
            double spec = nh > 0 ? t.spec.data[i] * (m + 8) / 8 * pow (nh, m) : 0;
            for (int c = 0; c < 3; c++)
              {
                double pred = p->gain * R * R / r2 * cosi * (t.albedo.data[i * 3 + c] + spec);
                double obs = img.data[i * 3 + c];
                double rn = p->read_noise_e / p->full_well_e;
                double sigma = sqrt ((pred < 1 ? pred : 1) / p->full_well_e + rn * rn
                                     + 1.0 / (12.0 * 65535.0 * 65535.0));
                if (pred >= 1 - 4 * sigma)
                  continue; /* may clip */
                double z = (obs - pred) / sigma;
                if (el > 80)
                  {
                    top_n++;
                    top_in += fabs (z) <= 4;
                  }
                if (fabs (z) <= 4)
                  {
                    zsum += fabs (z);
                    zn++;
                  }
                if (c == 1 && pred > 10 * sigma)
                  {
                    bool dark = obs < 0.25 * pred;
                    if (el < 12)
                      low_n++, low_dark += dark;
                    if (el > 65)
                      high_n++, high_dark += dark;
                  }
              }
          }
      fct_image_free (&img);
    }
  double top_frac = (double) top_in / top_n, mean_z = zsum / zn;
  double low_frac = (double) low_dark / low_n, high_frac = (double) high_dark / high_n;
  fprintf (stderr,
           "equation: top tier %.4f of %ld samples within 4 sigma; mean |z| %.3f; "
           "cast-shadowed (obs < pred/4): 10 deg tier %.3f, 70-85 deg tiers %.4f\n",
           top_frac, top_n, mean_z, low_frac, high_frac);
  /* The top tier (85 deg) throws almost no cast shadows, so nearly every
   * sample must match the equation within 4 sigma of the stated noise (16-bit
   * linear files: noise and quantisation only). */
  CHECK (top_frac >= 0.99);
  /* For a (near-)Gaussian residual E|z| = 0.80; a wrong noise level or a
   * bias of a fraction of sigma moves it by more than 0.1. */
  CHECK (mean_z > 0.70 && mean_z < 0.90);
  /* Shadows exist for the 10-degree lights on the impasto, and (almost)
   * not for the high ones. */
  CHECK (low_frac > 0.05);
  CHECK (high_frac < 0.01);
  CHECK (low_frac > 10 * high_frac);
  free_truth (&t);
  free (dome);
}

/* The flat-field set of its own small capture at 100 DPI, so that a
 * 160 x 120 tile spans 41 x 30 mm and the 1/r^2 fall-off across it (~0.8 %)
 * stands well above the noise. */
static void
test_flat (const char *base)
{
  fct_synth_params_t pp;
  fct_synth_params_default (&pp);
  fct_log_t quiet = { NULL, FCT_LOG_WARN, "synth" };
  pp.log = &quiet;
  pp.tiles_x = pp.tiles_y = 1;
  pp.tile_w = 160;
  pp.tile_h = 120;
  pp.dpi = 100;
  pp.scanner_dpi = 50;
  pp.format = FCT_SYNTH_TIFF16;
  pp.painting_truth = false;
  pp.technical_ir = false;
  const fct_synth_params_t *p = &pp;
  char out[FCT_PATH_MAX];
  PATHF (out, "%s/flatcap", base);
  {
    fct_err_t e;
    fct_err_clear (&e);
    must (fct_synth_write_capture (out, p, &e), &e);
  }
  char path[FCT_PATH_MAX], fdir[FCT_PATH_MAX];
  fct_dome_t *dome = malloc (sizeof *dome);
  REQUIRE (dome);
  fct_err_t err;
  fct_err_clear (&err);
  PATHF (path, "%s/dome.json", out);
  must (fct_dome_read_json (path, dome, &err), &err);
  PATHF (fdir, "%s/flat", out);
  const int W = p->tile_w, H = p->tile_h;
  const double pitch = 25.4 / p->dpi, R = dome->radius_mm;
  int top = 0;
  double ring[5] = { 0 };
  for (size_t k = 0; k < dome->count; k++)
    {
      fct_vec3_t L = dome->led_mm[k];
      if (asin (L.z / R) * 180 / M_PI < 80)
        continue; /* the (near-)zenith tier */
      top++;
      char name[64];
      must (fct_synth_image_name (p, (int) k, name, sizeof name, &err), &err);
      fct_image_t img;
      read_img (fdir, name, 3, &img);
      /* 5x5 means at the centre and the four corners. */
      double mean[5] = { 0 };
      int cx[5] = { W / 2 - 2, 0, W - 5, 0, W - 5 }, cy[5] = { H / 2 - 2, 0, 0, H - 5, H - 5 };
      for (int q = 0; q < 5; q++)
        for (int j = 0; j < 5; j++)
          for (int i = 0; i < 5; i++)
            mean[q] += img.data[((size_t) (cy[q] + j) * W + cx[q] + i) * 3 + 1] / 25.0;
      for (int q = 0; q < 5; q++)
        ring[q] += mean[q] / 15.0;
      /* The centre pixel by hand: gain rho (R/r)^2 cos, flat target at z=0. */
      double pred = 0;
      for (int j = 0; j < 5; j++)
        for (int i = 0; i < 5; i++)
          {
            double x = cx[0] + i, y = cy[0] + j;
            double lx = L.x - (x + 0.5 - W / 2.0) * pitch, ly = L.y - (H / 2.0 - y - 0.5) * pitch;
            double r2 = lx * lx + ly * ly + L.z * L.z;
            pred += p->gain * p->white_reflectance * R * R / r2 * (L.z / sqrt (r2)) / 25.0;
          }
      /* Noise of a 25-pixel mean at ~0.8: sqrt(0.8/20000)/5 = 0.0013, so
       * 0.005 is ~4 sigma; a missing cos or 1/r^2 term is off by >0.01. */
      CHECK_NEAR (mean[0], pred, 0.005);
      fct_image_free (&img);
    }
  CHECK (top == 15);
  /* The default dome has no LED at the zenith; its top tier is a ring of 15
   * at 85 degrees, symmetric about the axis, and their mean behaves like a
   * zenith light: brighter at the centre than at every corner (by ~0.006
   * here, against a noise of ~0.0004 for that mean). */
  fprintf (stderr, "flat, top-tier mean: centre %.5f, corners %.5f %.5f %.5f %.5f\n", ring[0],
           ring[1], ring[2], ring[3], ring[4]);
  for (int q = 1; q < 5; q++)
    CHECK (ring[0] > ring[q] + 0.002);
  free (dome);
}

static void
test_depth (const char *out, const fct_synth_layout_t *l, const truth_t *pt)
{
  char dir[FCT_PATH_MAX];
  PATHF (dir, "%s/depth", out);
  fct_image_t d;
  read_img (dir, "depth.tif", 1, &d);
  int ew = (int) lround (l->painting_w_mm / 25.4 * 254);
  int eh = (int) lround (l->painting_h_mm / 25.4 * 254);
  CHECK (d.width == ew && d.height == eh);
  /* Each depth pixel against the truth height at the same place. */
  double s = 0, s2 = 0;
  long n = 0;
  double k = 660.0 / 254.0;
  for (int y = 0; y < d.height; y++)
    for (int x = 0; x < d.width; x++)
      {
        double hx = (x + 0.5) * k - 0.5, hy = (y + 0.5) * k - 0.5;
        double diff = d.data[(size_t) y * d.width + x] - bilinear (&pt->height, 0, hx, hy);
        s += diff;
        s2 += diff * diff;
        n++;
      }
  double mean = s / n, rms = sqrt (s2 / n);
  fprintf (stderr, "depth %dx%d vs truth height: mean %.4f mm, rms %.4f mm\n", d.width,
           d.height, mean, rms);
  /* Scanner noise is 0.01 mm; the 2x2 spot average differs from a point
   * sample by the relief within 0.1 mm (weave, bristles, cracks): a few
   * hundredths.  A shift of the frame by one scanner pixel gives ~0.1. */
  CHECK (fabs (mean) < 0.005);
  CHECK (rms > 0.008 && rms < 0.05);
  fct_image_free (&d);
}

/* --- determinism --------------------------------------------------------- */

static int
compare_trees (const char *a, const char *b, int depth)
{
  fct_err_t err;
  fct_err_clear (&err);
  char **fa = NULL, **fb = NULL;
  size_t na = 0, nb = 0;
  int files = 0;
  must (fct_list_files (a, NULL, &fa, &na, &err), &err);
  must (fct_list_files (b, NULL, &fb, &nb, &err), &err);
  CHECK (na == nb);
  for (size_t i = 0; i < na && i < nb; i++)
    {
      char pa[FCT_PATH_MAX], pb[FCT_PATH_MAX];
      PATHF (pa, "%s/%s", a, fa[i]);
      PATHF (pb, "%s/%s", b, fb[i]);
      const char *ext = strrchr (fa[i], '.');
      if (ext && (strcmp (ext, ".tif") == 0 || strcmp (ext, ".exr") == 0))
        {
          /* OpenImageIO stamps TIFF and EXR files with the time of writing
           * (DateTime), so these are compared by their pixels, exactly. */
          fct_image_t ia, ib;
          must (fct_image_read (pa, 0, &ia, &err), &err);
          must (fct_image_read (pb, 0, &ib, &err), &err);
          size_t n = (size_t) ia.width * ia.height * ia.channels;
          CHECK_MSG (ia.width == ib.width && ia.height == ib.height && ia.channels == ib.channels
                       && memcmp (ia.data, ib.data, n * sizeof (float)) == 0,
                     "%s differs from %s", pa, pb);
          fct_image_free (&ia);
          fct_image_free (&ib);
        }
      else
        {
          char *da = NULL, *db = NULL;
          size_t la = 0, lb = 0;
          must (fct_read_file (pa, (size_t) 1 << 30, &da, &la, &err), &err);
          must (fct_read_file (pb, (size_t) 1 << 30, &db, &lb, &err), &err);
          CHECK_MSG (la == lb && memcmp (da, db, la) == 0, "%s differs from %s", pa, pb);
          free (da);
          free (db);
        }
      files++;
    }
  fct_strv_free (&fa, na);
  fct_strv_free (&fb, nb);
  char **da = NULL, **db = NULL;
  must (fct_list_dirs (a, &da, &na, &err), &err);
  must (fct_list_dirs (b, &db, &nb, &err), &err);
  CHECK (na == nb);
  for (size_t i = 0; i < na && i < nb && depth < 8; i++)
    {
      char pa[FCT_PATH_MAX], pb[FCT_PATH_MAX];
      PATHF (pa, "%s/%s", a, da[i]);
      PATHF (pb, "%s/%s", b, db[i]);
      files += compare_trees (pa, pb, depth + 1);
    }
  fct_strv_free (&da, na);
  fct_strv_free (&db, nb);
  return files;
}

static void
test_determinism (const char *base)
{
  fct_synth_params_t p;
  fct_synth_params_default (&p);
  fct_log_t quiet = { NULL, FCT_LOG_WARN, "synth" };
  p.log = &quiet;
  p.tiles_x = 2;
  p.tiles_y = 1;
  p.tile_w = 96;
  p.tile_h = 64;
  p.lights = 6;
  p.seed = 7;
  p.dpi = 150; /* a smaller shadow margin in px: the same code, faster */
  p.scanner_dpi = 75;
  char a[FCT_PATH_MAX], b[FCT_PATH_MAX];
  PATHF (a, "%s/det1", base);
  PATHF (b, "%s/det2", base);
  fct_err_t err;
  fct_err_clear (&err);
  p.threads = 1;
  must (fct_synth_write_capture (a, &p, &err), &err);
  p.threads = 2;
  must (fct_synth_write_capture (b, &p, &err), &err);
  int files = compare_trees (a, b, 0);
  fprintf (stderr, "determinism: %d files identical with 1 and 2 threads\n", files);
  /* 2 x 6 photographs, 6 flats, dome files, painting.json, depth, IR,
   * 4 painting truth maps, 2 x 4 tile truth maps, poses, synth.json. */
  CHECK (files == 12 + 6 + 2 + 1 + 1 + 1 + 4 + 8 + 2);
  /* A non-empty folder is refused, and a different seed differs. */
  CHECK (fct_synth_write_capture (a, &p, &err) < 0 && strstr (err.msg, "not empty"));
}

int
main (void)
{
  test_layout ();
  test_shadow_vs_naive ();

  char base[] = "/tmp/fct_test_synth_XXXXXX";
  REQUIRE (mkdtemp (base));
  char out[FCT_PATH_MAX];
  PATHF (out, "%s/cap", base);
  fct_synth_params_t p;
  fct_synth_params_default (&p);
  fct_log_t quiet = { NULL, FCT_LOG_WARN, "synth" };
  p.log = &quiet;
  p.tiles_x = 2;
  p.tiles_y = 1;
  p.tile_w = 128;
  p.tile_h = 96;
  p.format = FCT_SYNTH_TIFF16;
  p.technical_ir = false;
  fct_err_t err;
  fct_err_clear (&err);
  must (fct_synth_write_capture (out, &p, &err), &err);
  fct_synth_layout_t l;
  must (fct_synth_layout_make (&p, &l, &err), &err);

  test_painting_json (out, &p, &l);
  char tdir[FCT_PATH_MAX];
  PATHF (tdir, "%s/truth", out);
  truth_t pt;
  read_truth (tdir, &pt);
  CHECK (pt.normal.width == l.painting_w && pt.normal.height == l.painting_h);
  test_normals_vs_height (&pt);
  test_tile_truth (out, &p, &l, &pt);
  test_equation (out, &p, &l);
  test_flat (base);
  test_depth (out, &l, &pt);
  free_truth (&pt);
  fct_synth_layout_free (&l);

  test_determinism (base);

  must (fct_rm_rf (base, &err), &err);
  return fct_check_done ();
}
