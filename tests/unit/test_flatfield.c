/* test_flatfield.c: the smoothed white-image model, built in memory.
 *
 * Two lights; light 0's white image is a smooth fall-off field times
 * (1 + uniform noise of +-4 %) with a dark 3x3 speck of dust; light 1 is a
 * different field without noise.  The model must follow the smooth field,
 * ignore the noise and the speck, keep the exact means, and its inverse row
 * must be mean / F.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "facture/flatfield.h"

#define W 320
#define H 200

static double
field (int k, double x, double y)
{
  if (k == 0)
    return 0.5 * (1 + 0.3 * x / W) * (1 - 0.2 * pow ((y - H / 2.0) / H, 2));
  double dx = (x - 0.3 * W) / W, dy = (y - 0.6 * H) / H;
  return 0.8 / (1 + 0.8 * (dx * dx + dy * dy));
}

static uint32_t rng = 12345;
static double
noise (void)
{
  rng = rng * 1664525u + 1013904223u;
  return ((rng >> 8) / 16777216.0) * 2 - 1;
}

int
main (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  fct_flat_builder_t *b = NULL;
  REQUIRE (fct_flat_builder_new (W, H, 2, &b, &err) == 0);
  /* Feed strips of 7 rows (not a multiple of the block size). */
  float *strip = malloc ((size_t) 3 * 7 * W * sizeof (float));
  REQUIRE (strip);
  double sum[2][3] = { { 0 } };
  for (int k = 0; k < 2; k++)
    for (int y0 = 0; y0 < H; y0 += 7)
      {
        int rows = H - y0 < 7 ? H - y0 : 7;
        size_t plane = (size_t) rows * W;
        for (int r = 0; r < rows; r++)
          for (int x = 0; x < W; x++)
            {
              int y = y0 + r;
              double v = field (k, x, y);
              if (k == 0)
                v *= 1 + 0.04 * noise ();
              if (k == 0 && x >= 100 && x < 103 && y >= 50 && y < 53)
                v *= 0.2; /* dust */
              for (int c = 0; c < 3; c++)
                {
                  double vc = v * (1 + 0.1 * c);
                  strip[c * plane + (size_t) r * W + x] = (float) vc;
                  sum[k][c] += (float) vc;
                }
            }
        fct_flat_builder_add (b, (size_t) k, y0, rows, strip, plane);
      }
  fct_flat_t *f = NULL;
  REQUIRE (fct_flat_builder_finish (&b, &f, &err) == 0);
  CHECK (b == NULL);
  CHECK (fct_flat_lights (f) == 2 && fct_flat_width (f) == W && fct_flat_height (f) == H);
  /* Means are exact sums (double accumulation): 1e-6 relative. */
  for (int k = 0; k < 2; k++)
    for (int c = 0; c < 3; c++)
      CHECK_NEAR (fct_flat_mean (f, (size_t) k, c) / (sum[k][c] / (W * H)), 1.0, 1e-6);
  /* Follows the smooth field.  Interior (beyond 8 px of the border): 2 %
   * for light 0 (uniform noise of +-4 % is 2.3 % RMS; averaged over 2x2-px
   * cells, median-filtered and smoothed over ~3 cells it leaves ~0.35 %
   * RMS, and the worst of 57 000 pixels is ~4 RMS: measured 1.27 %) and
   * 0.5 % for the noiseless light 1 (only the smoothing's curvature bias;
   * measured 0.02 %).  Whole image: 3 % (the outer half-cell is
   * extrapolated as a constant; measured 1.3 %). */
  double worst_in[2] = { 0, 0 }, worst_all[2] = { 0, 0 };
  for (int k = 0; k < 2; k++)
    for (int y = 0; y < H; y++)
      for (int x = 0; x < W; x++)
        {
          double e = fabs (fct_flat_value (f, (size_t) k, 0, x, y) / field (k, x, y) - 1);
          bool inner = x >= 8 && x < W - 8 && y >= 8 && y < H - 8;
          if (inner)
            worst_in[k] = fmax (worst_in[k], e);
          worst_all[k] = fmax (worst_all[k], e);
        }
  fprintf (stderr, "flat model: interior worst %.4f / %.4f, whole %.4f / %.4f\n", worst_in[0],
           worst_in[1], worst_all[0], worst_all[1]);
  CHECK (worst_in[0] < 0.02);
  CHECK (worst_in[1] < 0.005);
  CHECK (worst_all[0] < 0.03 && worst_all[1] < 0.03);
  /* Inverse rows: mean / F, to float rounding plus the interpolation of the
   * inverse instead of the value (0.1 % for a field this smooth). */
  float inv[W];
  for (int y = 0; y < H; y += 13)
    {
      fct_flat_inv_row (f, 1, 2, y, inv);
      for (int x = 0; x < W; x += 7)
        CHECK_NEAR (inv[x] * fct_flat_value (f, 1, 2, x, y) / fct_flat_mean (f, 1, 2), 1.0, 1e-3);
    }
  fct_flat_destroy (&f);
  CHECK (f == NULL);

  /* A black flat (an LED that did not fire) is an error naming the light. */
  REQUIRE (fct_flat_builder_new (16, 8, 2, &b, &err) == 0);
  float z[3 * 8 * 16];
  for (int i = 0; i < 3 * 8 * 16; i++)
    z[i] = 0.5f;
  fct_flat_builder_add (b, 0, 0, 8, z, 8 * 16);
  memset (z, 0, sizeof z);
  fct_flat_builder_add (b, 1, 0, 8, z, 8 * 16);
  CHECK (fct_flat_builder_finish (&b, &f, &err) == -1);
  CHECK (err.code == FCT_EFORMAT && strstr (err.msg, "flat-field image 2") && strstr (err.msg, "black"));
  CHECK (f == NULL && b == NULL);
  /* Absurd sizes are refused before any allocation. */
  fct_err_clear (&err);
  CHECK (fct_flat_builder_new (100000, 10, 2, &b, &err) == -1 && err.code == FCT_ERANGE);
  free (strip);
  return fct_check_done ();
}
