/* test_stack.c: the strip reader of a photograph stack (stack.h) against a
 * plain reference built from whole float reads.
 *
 * Five lights of one size, in every kind of file the fit meets: an sRGB
 * JPEG, an 8-bit RGBA PNG, an 8-bit grey PNG, a 16-bit PNG and a float
 * TIFF, some pixels at full scale.  For each, the reference is the
 * adapter's float image (fct_image_read), linearised by fct_srgb_to_linear
 * (8-bit: sRGB; others: linear, or sRGB when --input srgb), multiplied by
 * fct_flat_inv_row times the gain (or by the per-pixel lz / far_lz), and
 * Y = 0.2126 R + 0.7152 G + 0.0722 B from the products; a sample is
 * saturated when an integer channel is >= 0.998 of full scale.  The stack
 * must give exactly these floats (no tolerance: it must do the same
 * operations in the same order, whatever path a file type takes), in
 * strips of any height, on 1 or 2 threads.  Bad input: a truncated JPEG
 * fails the strip naming the file; a photograph of another size fails the
 * open naming both files.
 *
 * The compact form (fit.h, fct_strip_codes_t), on stacks of 8-bit files
 * only (JPEG, RGBA PNG, grey PNG) of widths 97, 11 (narrower than a
 * 16-pixel vector) and 64, with and without a flat model and gains: the
 * codes are the decoder's (those of fct_image_read, times 255); the flat
 * lines and cell map rebuild fct_flat_gain_row's multiplier bit for bit at
 * every pixel; fct_strip_rgb over whole rows and over ranges that start
 * off a multiple of 16 gives exactly the planar read's floats, Y summed
 * from them its luminance and "no code 255" its flag; and the normal
 * kernel (every version this CPU runs) fits the same maps, kept flags and
 * statistics from either form.  fct_stack_compact says no for the mixed
 * stack, and a compact read of it fails.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "check.h"
#include "facture/color.h"
#include "facture/flatfield.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/normals.h"
#include "facture/pool.h"
#include "facture/stack.h"

#define W 97 /* not a multiple of the flat's cells or of a vector */
#define H 45
#define K 5

static char root[512];

static uint32_t rng = 777;
static float
frand (void)
{
  rng = rng * 1664525u + 1013904223u;
  return (float) (rng >> 8) / 16777216.0f;
}

static const char *const NAMES[K] = { "a.jpg", "b.png", "c.png", "d.png", "e.tif" };
static const int FILE_CH[K] = { 3, 4, 1, 3, 3 };
static const fct_pixtype_t FILE_TYPE[K] = { FCT_PIX_U8, FCT_PIX_U8, FCT_PIX_U8, FCT_PIX_U16,
                                            FCT_PIX_F32 };

static void
write_images (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  for (int k = 0; k < K; k++)
    {
      fct_image_t img;
      REQUIRE (fct_image_alloc (&img, W, H, FILE_CH[k], &err) == 0);
      for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++)
          for (int c = 0; c < FILE_CH[k]; c++)
            {
              float v = 0.5f + 0.45f * sinf (0.11f * x + 0.7f * c + k) * cosf (0.13f * y);
              v += 0.05f * (frand () - 0.5f);
              if ((x * 7 + y * 3 + c) % 23 == 0)
                v = 1.0f; /* full scale: saturated in integer files */
              img.data[((size_t) y * W + x) * FILE_CH[k] + c] = v;
            }
      char p[1024];
      snprintf (p, sizeof p, "%s/%s", root, NAMES[k]);
      fct_image_write_opts_t o = { FILE_TYPE[k], 95, NULL };
      REQUIRE (fct_image_write (p, &img, &o, &err) == 0);
      fct_image_free (&img);
    }
}

/* A smooth white image per light, block-averaged into a model. */
static fct_flat_t *
make_flat_wh (int w, int h)
{
  fct_err_t err;
  fct_err_clear (&err);
  fct_flat_builder_t *b = NULL;
  REQUIRE (fct_flat_builder_new (w, h, K, &b, &err) == 0);
  float *rgb = malloc (sizeof (float) * 3 * (size_t) w * h);
  REQUIRE (rgb);
  for (int k = 0; k < K; k++)
    {
      for (int c = 0; c < 3; c++)
        for (int y = 0; y < h; y++)
          for (int x = 0; x < w; x++)
            rgb[((size_t) c * h + y) * w + x]
              = (0.4f + 0.1f * c) * (1 + 0.3f * x / w - 0.2f * y / h + 0.05f * k);
      fct_flat_builder_add (b, (size_t) k, 0, h, rgb, (size_t) w * h);
    }
  free (rgb);
  fct_flat_t *f = NULL;
  REQUIRE (fct_flat_builder_finish (&b, &f, &err) == 0);
  return f;
}

static fct_flat_t *
make_flat (void)
{
  return make_flat_wh (W, H);
}

typedef struct {
  float *rgb, *lum;
  uint8_t *unsat;
} planes_t;

static void
planes_alloc (planes_t *p, size_t rows)
{
  p->rgb = malloc (sizeof (float) * K * 3 * rows * W);
  p->lum = malloc (sizeof (float) * K * rows * W);
  p->unsat = malloc ((size_t) K * rows * W);
  REQUIRE (p->rgb && p->lum && p->unsat);
}

static void
planes_free (planes_t *p)
{
  free (p->rgb);
  free (p->lum);
  free (p->unsat);
}

/* The whole tile as the reference computes it (rows = H). */
static void
reference (const fct_image_t *img, fct_input_color_t input, const fct_flat_t *flat,
           const size_t *flat_of, const float *gain, const float *dirs, const float *far_lz,
           planes_t *out)
{
  const size_t plane = (size_t) H * W;
  float m[3][W];
  for (size_t k = 0; k < K; k++)
    {
      bool srgb = input == FCT_INPUT_SRGB || (input == FCT_INPUT_AUTO && FILE_TYPE[k] == FCT_PIX_U8);
      if (input == FCT_INPUT_LINEAR)
        srgb = false;
      bool integer = FILE_TYPE[k] != FCT_PIX_F32;
      for (int y = 0; y < H; y++)
        {
          for (int c = 0; c < 3; c++)
            {
              if (flat)
                fct_flat_inv_row (flat, flat_of ? flat_of[k] : k, c, y, m[c]);
              else
                for (int x = 0; x < W; x++)
                  m[c][x] = 1.f;
              float g = gain ? gain[k * 3 + c] : 1.f;
              for (int x = 0; x < W; x++)
                {
                  if (dirs)
                    m[c][x] *= g * dirs[((k * 3 + 2) * H + y) * W + x] * (1.f / far_lz[k]);
                  else
                    m[c][x] *= g;
                }
            }
          for (int x = 0; x < W; x++)
            {
              const float *px = img[k].data + ((size_t) y * W + x) * 3;
              float v[3];
              bool sat = false;
              for (int c = 0; c < 3; c++)
                {
                  v[c] = srgb ? fct_srgb_to_linear (px[c]) : px[c];
                  v[c] *= m[c][x];
                  sat |= integer && px[c] >= FCT_STACK_SAT_LEVEL;
                }
              size_t at = (size_t) y * W + x;
              for (int c = 0; c < 3; c++)
                out->rgb[(k * 3 + c) * plane + at] = v[c];
              out->lum[k * plane + at] = 0.2126f * v[0] + 0.7152f * v[1] + 0.0722f * v[2];
              out->unsat[k * plane + at] = !sat;
            }
        }
    }
}

/* Reads the stack in strips of `rows` and compares every output value of
 * every strip with the reference; returns the number of differences. */
static size_t
compare (fct_stack_t *st, fct_pool_t *pool, int rows, const fct_stack_dest_t *tmpl,
         const planes_t *ref, bool all_outputs, const float *dirs_full)
{
  fct_err_t err;
  fct_err_clear (&err);
  planes_t got;
  planes_alloc (&got, (size_t) rows);
  float *dirs = dirs_full ? malloc (sizeof (float) * K * 3 * rows * W) : NULL;
  size_t bad = 0;
  for (int y0 = 0; y0 < H; y0 += rows)
    {
      int r = H - y0 < rows ? H - y0 : rows;
      size_t plane = (size_t) r * W, full = (size_t) H * W;
      if (dirs)
        for (size_t j = 0; j < K * 3; j++)
          memcpy (dirs + j * plane, dirs_full + j * full + (size_t) y0 * W,
                  sizeof (float) * plane);
      fct_stack_dest_t d = *tmpl;
      d.rgb = got.rgb;
      d.lum = all_outputs ? got.lum : NULL;
      d.unsat = all_outputs ? got.unsat : NULL;
      d.dirs = dirs;
      if (fct_stack_read (st, pool, y0, r, &d, &err) != 0)
        {
          fprintf (stderr, "stack read: %s\n", err.msg);
          bad++;
          break;
        }
      for (size_t k = 0; k < K; k++)
        for (size_t i = 0; i < plane; i++)
          {
            size_t at = (size_t) y0 * W + i;
            for (int c = 0; c < 3; c++)
              bad += got.rgb[(k * 3 + c) * plane + i] != ref->rgb[(k * 3 + c) * full + at];
            if (all_outputs)
              {
                bad += got.lum[k * plane + i] != ref->lum[k * full + at];
                bad += got.unsat[k * plane + i] != ref->unsat[k * full + at];
              }
          }
    }
  free (dirs);
  planes_free (&got);
  return bad;
}

/* ---------- the compact form ---------- */

#define KC 3 /* 8-bit files only: JPEG, RGBA PNG, grey PNG */
static const char *const NAMES8[KC] = { "a.jpg", "b.png", "c.png" };
static const int FILE_CH8[KC] = { 3, 4, 1 };

/* Writes the 8-bit stack of width w into dir (saturated samples included)
 * and reads its images back whole (3 channels, as the stack maps them). */
static void
write_images8 (const char *dir, int w, fct_image_t *img)
{
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (mkdir (dir, 0700) == 0);
  for (int k = 0; k < KC; k++)
    {
      fct_image_t im;
      REQUIRE (fct_image_alloc (&im, w, H, FILE_CH8[k], &err) == 0);
      for (int y = 0; y < H; y++)
        for (int x = 0; x < w; x++)
          for (int c = 0; c < FILE_CH8[k]; c++)
            {
              float v = 0.5f + 0.45f * sinf (0.21f * x + 0.7f * c + k) * cosf (0.13f * y);
              v += 0.05f * (frand () - 0.5f);
              if ((x * 5 + y * 3 + c) % 17 == 0)
                v = 1.0f;
              im.data[((size_t) y * w + x) * FILE_CH8[k] + c] = v < 0 ? 0 : (v > 1 ? 1 : v);
            }
      char p[1024];
      snprintf (p, sizeof p, "%.600s/%s", dir, NAMES8[k]);
      fct_image_write_opts_t o = { FCT_PIX_U8, 95, NULL };
      REQUIRE (fct_image_write (p, &im, &o, &err) == 0);
      fct_image_free (&im);
      REQUIRE (fct_image_read (p, 3, &img[k], &err) == 0);
    }
}

/* The normal kernel over one strip row from both forms, every version:
 * returns the number of differing outputs, flags and statistics. */
static size_t
kernel_both (const fct_vec3_t *L, size_t w, size_t rows, int r, const float *rgb, const float *lum,
             const uint8_t *unsat, const fct_strip_codes_t *cx)
{
  size_t bad = 0, plane = rows * w;
  int ran = 0;
  float *o[2][6];
  uint8_t *used[2];
  for (int f = 0; f < 2; f++)
    {
      for (int j = 0; j < 6; j++)
        REQUIRE ((o[f][j] = calloc (3 * w, sizeof (float))));
      REQUIRE ((used[f] = malloc (KC * plane)));
    }
  for (int isa = FCT_PS_ISA_BASE; isa <= FCT_PS_ISA_V4_GATHER; isa++)
    {
      fct_ps_t *ps = NULL;
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_ps_new_isa (KC, L, (fct_ps_isa_t) isa, &ps, &err) != 0)
        {
          CHECK_MSG (isa != FCT_PS_ISA_BASE, "fct_ps_new: %s", err.msg);
          continue; /* this CPU lacks the version */
        }
      ran++;
      float *scratch = malloc (fct_ps_scratch_floats (ps) * sizeof (float));
      REQUIRE (scratch);
      fct_ps_stats_t st[2];
      for (int f = 0; f < 2; f++)
        {
          memcpy (used[f], unsat, KC * plane);
          memset (&st[f], 0, sizeof st[f]);
          size_t off = (size_t) r * w;
          fct_ps_row_t row = { .n = w, .stride = plane, .used = used[f] + off };
          if (f)
            {
              row.codes = cx->codes + 3 * off;
              row.cx = cx;
              row.line = cx->line + (size_t) r * KC * 3 * cx->line_stride;
              row.line_kstride = cx->line_stride;
            }
          else
            {
              row.rgb = rgb + off;
              row.lum = lum + off;
            }
          fct_ps_out_t out = { o[f][0], o[f][1], o[f][2], o[f][3], o[f][4], o[f][5] };
          fct_ps_fit_row (ps, &row, &out, &st[f], scratch);
        }
      for (int j = 0; j < 6; j++)
        bad += memcmp (o[0][j], o[1][j], 3 * w * sizeof (float)) != 0;
      for (size_t k = 0; k < KC; k++)
        bad += memcmp (used[0] + k * plane + (size_t) r * w, used[1] + k * plane + (size_t) r * w, w)
               != 0;
      bad += st[0].shadow != st[1].shadow || st[0].highlight != st[1].highlight
             || st[0].saturated != st[1].saturated || st[0].failed != st[1].failed
             || st[0].sum_rms != st[1].sum_rms;
      free (scratch);
      fct_ps_destroy (&ps);
    }
  for (int f = 0; f < 2; f++)
    {
      for (int j = 0; j < 6; j++)
        free (o[f][j]);
      free (used[f]);
    }
  return bad + (ran == 0);
}

static void
test_compact (fct_pool_t *pool)
{
  static const int widths[] = { 97, 11, 64 };
  fct_vec3_t L[KC] = { { 0.5, 0.1, 0.86 }, { -0.4, 0.5, 0.77 }, { 0.1, -0.6, 0.79 } };
  for (int k = 0; k < KC; k++)
    L[k] = fct_vec3_normalize (L[k]);
  char *names[KC];
  for (int k = 0; k < KC; k++)
    names[k] = (char *) NAMES8[k];
  for (size_t wi = 0; wi < sizeof widths / sizeof widths[0]; wi++)
    {
      const int w = widths[wi];
      char dir[1024];
      snprintf (dir, sizeof dir, "%s/w%d", root, w);
      fct_image_t img[KC];
      write_images8 (dir, w, img);
      fct_flat_t *flat = make_flat_wh (w, H);
      float gain[KC * 3];
      for (int i = 0; i < KC * 3; i++)
        gain[i] = 0.7f + 0.6f * frand ();
      const size_t flat_of[KC] = { 2, 0, 1 };
      fct_err_t err;
      fct_err_clear (&err);
      fct_stack_t *st = NULL;
      REQUIRE (fct_stack_open (dir, names, KC, FCT_INPUT_AUTO, &st, &err) == 0);
      CHECK (fct_stack_compact (st, NULL) && fct_stack_compact (st, flat));
      for (int cse = 0; cse < 3; cse++)
        {
          const fct_flat_t *fl = cse == 2 ? NULL : flat;
          const float *gn = cse == 0 ? gain : NULL;
          int heights[] = { 1, 13, H };
          for (int hi = 0; hi < 3; hi++)
            {
              const int rows = heights[hi];
              const size_t plane = (size_t) rows * w;
              planes_t f;
              f.rgb = malloc (sizeof (float) * KC * 3 * plane);
              f.lum = malloc (sizeof (float) * KC * plane);
              f.unsat = malloc (KC * plane);
              uint8_t *codes = malloc (KC * plane * 3);
              size_t nline = fct_stack_line_floats (st, fl, rows);
              float *line = malloc (nline * sizeof (float));
              float *R = malloc (3 * (size_t) w * sizeof (float)), *G = R + w, *B = G + w;
              float *m = malloc ((size_t) w * sizeof (float));
              REQUIRE (f.rgb && f.lum && f.unsat && codes && nline > 0 && line && R && m);
              size_t bad_codes = 0, bad_mult = 0, bad_rgb = 0, bad_y = 0, bad_sat = 0,
                     bad_fit = 0;
              for (int y0 = 0; y0 < H; y0 += rows)
                {
                  const int r = H - y0 < rows ? H - y0 : rows;
                  const size_t pl = (size_t) r * w; /* this strip's plane */
                  fct_stack_dest_t d = { .rgb = f.rgb, .lum = f.lum, .unsat = f.unsat,
                                         .flat = fl, .flat_of = fl ? flat_of : NULL,
                                         .gain = gn };
                  REQUIRE (fct_stack_read (st, pool, y0, r, &d, &err) == 0);
                  fct_strip_codes_t cx;
                  fct_stack_dest_t dc = { .flat = fl, .flat_of = fl ? flat_of : NULL, .gain = gn,
                                          .codes = codes, .line = line, .compact = &cx };
                  int rc = fct_stack_read (st, pool, y0, r, &dc, &err);
                  CHECK_MSG (rc == 0, "compact read: %s", err.msg);
                  REQUIRE (rc == 0);
                  CHECK (cx.codes == codes && cx.line == line && cx.line_stride >= (size_t) cx.cells + 17);
                  fct_strip_t strip = { .width = w, .height = H, .y0 = y0, .rows = r,
                                        .lights = KC, .codes = &cx };
                  for (size_t k = 0; k < KC; k++)
                    for (int rr = 0; rr < r; rr++)
                      {
                        const uint8_t *q = codes + (k * pl + (size_t) rr * w) * 3;
                        const float *px = img[k].data + (size_t) (y0 + rr) * w * 3;
                        for (int i = 0; i < 3 * w; i++)
                          bad_codes += q[i] != (uint8_t) lrintf (px[i] * 255.f);
                        /* the multiplier from the lines and cells = fct_flat_gain_row */
                        for (int c = 0; c < 3 && fl; c++)
                          {
                            const float g = gn ? gn[k * 3 + c] : 1.f;
                            fct_flat_gain_row (fl, flat_of[k], c, y0 + rr, g, m);
                            const float *Ln = cx.line + (((size_t) rr * KC + k) * 3 + c) * cx.line_stride;
                            for (int x = 0; x < w; x++)
                              {
                                int ci = cx.cell[x];
                                float mm = (Ln[ci] + (Ln[ci + 1] - Ln[ci]) * cx.t[x]) * cx.gain[k * 3 + c];
                                bad_mult += mm != m[x] || ci < 0 || ci >= cx.cells;
                              }
                          }
                        /* whole rows, then ranges that start off and on a multiple of 16 */
                        const size_t from[] = { 0, 3, 16 };
                        for (int fi = 0; fi < 3; fi++)
                          {
                            const size_t x0 = from[fi];
                            if (x0 >= (size_t) w)
                              continue;
                            const size_t n = (size_t) w - x0;
                            fct_strip_rgb (&strip, k, rr, x0, n, R, G, B);
                            const float *const out[3] = { R, G, B };
                            for (size_t i = 0; i < n; i++)
                              {
                                const size_t at = (size_t) rr * w + x0 + i;
                                for (int c = 0; c < 3; c++)
                                  bad_rgb += out[c][i] != f.rgb[(k * 3 + c) * pl + at];
                                float Y = 0.2126f * R[i] + 0.7152f * G[i] + 0.0722f * B[i];
                                bad_y += Y != f.lum[k * pl + at];
                                const uint8_t *qq = q + 3 * (x0 + i);
                                bad_sat += (qq[0] != 255 && qq[1] != 255 && qq[2] != 255)
                                           != f.unsat[k * pl + at];
                              }
                          }
                      }
                  for (int rr = 0; rr < r; rr += 5)
                    bad_fit += kernel_both (L, (size_t) w, (size_t) r, rr, f.rgb, f.lum, f.unsat, &cx);
                }
              CHECK_MSG (bad_codes + bad_mult + bad_rgb + bad_y + bad_sat + bad_fit == 0,
                         "compact, width %d, case %d, strips of %d: codes %zu, multipliers %zu, "
                         "rgb %zu, Y %zu, flags %zu, fits %zu differ",
                         w, cse, rows, bad_codes, bad_mult, bad_rgb, bad_y, bad_sat, bad_fit);
              planes_free (&f);
              free (codes);
              free (line);
              free (R);
              free (m);
            }
        }
      /* the saturated samples are there (a check of the test itself) */
      size_t sat = 0;
      for (size_t i = 0; i < (size_t) w * H * 3; i++)
        sat += img[1].data[i] >= 1.f;
      CHECK_MSG (sat > (size_t) w * H * 3 / 30, "width %d: %zu full-scale samples", w, sat);
      fct_stack_destroy (&st);
      fct_flat_destroy (&flat);
      for (int k = 0; k < KC; k++)
        fct_image_free (&img[k]);
    }
}

int
main (void)
{
  const char *tmpdir = getenv ("TMPDIR");
  snprintf (root, sizeof root, "%s/fct_test_stack_XXXXXX", tmpdir ? tmpdir : "/tmp");
  REQUIRE (mkdtemp (root));
  fct_err_t err;
  fct_err_clear (&err);
  write_images ();
  fct_image_t img[K];
  for (int k = 0; k < K; k++)
    {
      char p[1024];
      snprintf (p, sizeof p, "%s/%s", root, NAMES[k]);
      REQUIRE (fct_image_read (p, 3, &img[k], &err) == 0);
    }
  fct_flat_t *flat = make_flat ();
  float gain[K * 3], far_lz[K];
  size_t flat_of[K];
  for (int i = 0; i < K * 3; i++)
    gain[i] = 0.7f + 0.6f * frand ();
  for (int k = 0; k < K; k++)
    {
      far_lz[k] = 0.3f + 0.6f * frand ();
      flat_of[k] = (size_t) (K - 1 - k); /* a light need not use its own index */
    }
  float *dirs = malloc (sizeof (float) * K * 3 * H * W);
  REQUIRE (dirs);
  for (size_t i = 0; i < (size_t) K * 3 * H * W; i++)
    dirs[i] = 0.2f + 0.8f * frand ();
  fct_pool_t *pool = NULL;
  REQUIRE (fct_pool_new (2, &pool, &err) == 0);
  char *names[K];
  for (int k = 0; k < K; k++)
    names[k] = (char *) NAMES[k];

  struct {
    const char *what;
    fct_input_color_t input;
    bool flat, gain, dirs, all;
  } cases[] = {
    { "fit: flat + gain, all outputs", FCT_INPUT_AUTO, true, true, false, true },
    { "flat set: RGB only", FCT_INPUT_AUTO, false, false, false, false },
    { "per-pixel: flat + gain + dirs", FCT_INPUT_AUTO, true, true, true, true },
    { "gain without flat", FCT_INPUT_AUTO, false, true, false, true },
    { "dirs without flat, --input srgb", FCT_INPUT_SRGB, false, true, true, true },
    { "--input linear, RGB and flat", FCT_INPUT_LINEAR, true, true, false, false },
  };
  planes_t ref;
  planes_alloc (&ref, H);
  for (size_t ci = 0; ci < sizeof cases / sizeof cases[0]; ci++)
    {
      fct_stack_t *st = NULL;
      REQUIRE (fct_stack_open (root, names, K, cases[ci].input, &st, &err) == 0);
      CHECK (fct_stack_width (st) == W && fct_stack_height (st) == H && fct_stack_count (st) == K);
      fct_stack_dest_t d = { .flat = cases[ci].flat ? flat : NULL,
                             .flat_of = cases[ci].flat ? flat_of : NULL,
                             .gain = cases[ci].gain ? gain : NULL,
                             .far_lz = cases[ci].dirs ? far_lz : NULL };
      reference (img, cases[ci].input, d.flat, d.flat_of, d.gain, cases[ci].dirs ? dirs : NULL,
                 far_lz, &ref);
      int heights[] = { 1, 4, 13, H };
      for (int hi = 0; hi < 4; hi++)
        for (int threaded = 0; threaded < 2; threaded++)
          {
            size_t bad = compare (st, threaded ? pool : NULL, heights[hi], &d, &ref,
                                  cases[ci].all, cases[ci].dirs ? dirs : NULL);
            CHECK_MSG (bad == 0, "%s, strips of %d rows, %d thread(s): %zu values differ",
                       cases[ci].what, heights[hi], threaded ? 2 : 1, bad);
          }
      if (ci == 0)
        {
          /* A mixed stack (16-bit and float files) has no compact form; asking
           * for it anyway is a bug of the caller, refused. */
          CHECK (!fct_stack_compact (st, NULL) && !fct_stack_compact (st, flat));
          uint8_t codes[K * 3 * W];
          float line[4096];
          fct_strip_codes_t cx;
          fct_stack_dest_t dc = { .codes = codes, .line = line, .compact = &cx };
          CHECK (fct_stack_read (st, NULL, 0, 1, &dc, &err) == -1 && err.code == FCT_EINTERNAL);
        }
      fct_stack_destroy (&st);
      CHECK (st == NULL);
    }
  planes_free (&ref);
  test_compact (pool);

  /* Full-scale samples are there to be flagged (a check of the test
   * itself): the lossless 8-bit and 16-bit PNGs keep the 1 in 23 put in. */
  for (int k = 1; k <= 3; k += 2)
    {
      size_t sat = 0;
      for (size_t i = 0; i < (size_t) W * H * 3; i++)
        sat += img[k].data[i] >= FCT_STACK_SAT_LEVEL;
      CHECK_MSG (sat > (size_t) W * H * 3 / 40, "%s: %zu full-scale samples", NAMES[k], sat);
    }

  /* A truncated JPEG fails the strip that reaches the cut, naming it. */
  {
    char p[1024];
    snprintf (p, sizeof p, "%s/a.jpg", root);
    struct stat sb;
    REQUIRE (stat (p, &sb) == 0);
    REQUIRE (truncate (p, sb.st_size / 2) == 0);
    fct_err_clear (&err);
    fct_stack_t *st = NULL;
    REQUIRE (fct_stack_open (root, names, K, FCT_INPUT_AUTO, &st, &err) == 0);
    planes_t got;
    planes_alloc (&got, H);
    fct_stack_dest_t d = { .rgb = got.rgb, .lum = got.lum, .unsat = got.unsat };
    int rc = 0;
    for (int y0 = 0; y0 < H && rc == 0; y0 += 8)
      rc = fct_stack_read (st, pool, y0, H - y0 < 8 ? H - y0 : 8, &d, &err);
    CHECK_MSG (rc == -1 && err.code == FCT_EFORMAT && strstr (err.msg, "a.jpg"), "rc %d, got: %s", rc,
               err.msg);
    planes_free (&got);
    fct_stack_destroy (&st);
  }
  /* Another size: the open fails naming both files. */
  {
    fct_image_t small;
    REQUIRE (fct_image_alloc (&small, W - 1, H, 3, &err) == 0);
    char p[1024];
    snprintf (p, sizeof p, "%s/b.png", root);
    fct_image_write_opts_t o = { FCT_PIX_U8, 0, NULL };
    REQUIRE (fct_image_write (p, &small, &o, &err) == 0);
    fct_image_free (&small);
    fct_stack_t *st = NULL;
    fct_err_clear (&err);
    CHECK (fct_stack_open (root, names, K, FCT_INPUT_AUTO, &st, &err) == -1 && st == NULL);
    CHECK_MSG (err.code == FCT_EFORMAT && strstr (err.msg, "b.png") && strstr (err.msg, "a.jpg"),
               "got: %s", err.msg);
  }

  for (int k = 0; k < K; k++)
    fct_image_free (&img[k]);
  free (dirs);
  fct_flat_destroy (&flat);
  fct_pool_destroy (&pool);
  fct_err_clear (&err);
  CHECK (fct_rm_rf (root, &err) == 0);
  return fct_check_done ();
}
