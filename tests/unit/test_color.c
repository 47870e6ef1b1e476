/* Unit tests of facture/color.h: the sRGB curve against known values, the
 * 8-bit table against the formula, round trips, and a timing figure for the
 * table path (printed, not asserted: timing on a shared machine is noise). */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "check.h"
#include "facture/color.h"

/* The IEC 61966-2-1 decode in double, written independently of color.c. */
static double
ref_decode (double c)
{
  return c <= 0.04045 ? c / 12.92 : pow ((c + 0.055) / 1.055, 2.4);
}

static double
now_s (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int
main (void)
{
  /* Known values.  0.5 sRGB = 0.214041 linear (published tables); the
   * tolerance 1e-5 is the precision of the published figure. */
  CHECK_NEAR (fct_srgb_to_linear (0.5f), 0.21404, 1e-5);
  CHECK_NEAR (fct_srgb_to_linear (0.0f), 0.0, 0.0);
  CHECK_NEAR (fct_srgb_to_linear (1.0f), 1.0, 1e-7); /* float rounding of 1.0 */
  /* Linear segment: 0.04 / 12.92; float relative precision ~6e-8. */
  CHECK_NEAR (fct_srgb_to_linear (0.04f), 0.04 / 12.92, 1e-9);
  /* 18% grey encodes to ~0.4614 (published); 1e-4 is that figure's precision. */
  CHECK_NEAR (fct_linear_to_srgb (0.18f), 0.46135, 1e-4);
  CHECK_NEAR (fct_linear_to_srgb (0.002f), 0.002 * 12.92, 1e-8);
  /* Continuity at the knee: both pieces meet to within 1e-6 there (the
   * standard's constants are rounded, the gap is ~3e-8 for decode). */
  CHECK_NEAR (fct_srgb_to_linear (0.040449f), fct_srgb_to_linear (0.040451f), 1e-6);
  CHECK (isnan (fct_srgb_to_linear (NAN)));
  CHECK (fct_srgb_to_linear (-0.5f) == -fct_srgb_to_linear (0.5f));

  /* Every 8-bit code through the _n path equals the scalar formula bit for
   * bit (the table is the formula, stored), and the reference within one
   * float rounding (relative 1.2e-7). */
  float v[256];
  for (int k = 0; k < 256; k++)
    v[k] = (float)k / 255.0f;
  fct_srgb_to_linear_n (v, 256);
  int table_exact = 1;
  for (int k = 0; k < 256; k++)
    {
      float s = fct_srgb_to_linear ((float)k / 255.0f);
      if (memcmp (&s, &v[k], sizeof s) != 0)
        {
          fprintf (stderr, "code %d: table %.9g, formula %.9g\n", k, v[k], s);
          table_exact = 0;
        }
      CHECK_NEAR (v[k], ref_decode ((float)k / 255.0f),
                  1.2e-7 * ref_decode ((float)k / 255.0f) + 1e-12);
    }
  CHECK (table_exact);

  /* Non-code values take the formula: equal to the scalar function. */
  float w[5] = { 0.1234567f, 0.5f + 1e-6f, 1.5f, -0.25f, 0.99999f };
  float w0[5];
  memcpy (w0, w, sizeof w);
  fct_srgb_to_linear_n (w, 5);
  for (int i = 0; i < 5; i++)
    CHECK (w[i] == fct_srgb_to_linear (w0[i]));
  float nanv = NAN;
  fct_srgb_to_linear_n (&nanv, 1);
  CHECK (isnan (nanv));

  /* Round trip over [0,1]: decode(encode(x)) == x within 2e-6 absolute
   * (two float roundings through a power law with slope up to 12.92). */
  double worst = 0;
  for (int i = 0; i <= 10000; i++)
    {
      float x = (float)i / 10000.0f;
      float y = fct_srgb_to_linear (fct_linear_to_srgb (x));
      worst = fmax (worst, fabs ((double)y - x));
    }
  CHECK_NEAR (worst, 0.0, 2e-6);
  /* The _n encode matches the scalar one. */
  float e[3] = { 0.0f, 0.214f, 1.0f };
  fct_linear_to_srgb_n (e, 3);
  CHECK (e[1] == fct_linear_to_srgb (0.214f));
  CHECK_NEAR (e[2], 1.0, 1e-7);
  /* 8-bit round trip: encode(table(k)) * 255 rounds back to k. */
  int codes_ok = 1;
  for (int k = 0; k < 256; k++)
    codes_ok &= lrintf (fct_linear_to_srgb (v[k]) * 255.0f) == k;
  CHECK (codes_ok);

  /* Speed figure: 8-bit codes through the table vs the formula. */
  enum
  {
    N = 1 << 20
  };
  static float a[N], b[N];
  for (size_t i = 0; i < N; i++)
    a[i] = b[i] = (float)(i * 2654435761u % 256) / 255.0f;
  double t0 = now_s ();
  fct_srgb_to_linear_n (a, N);
  double t1 = now_s ();
  for (size_t i = 0; i < N; i++)
    b[i] = fct_srgb_to_linear (b[i]);
  double t2 = now_s ();
  CHECK (memcmp (a, b, sizeof a) == 0);
  printf ("srgb_to_linear_n on 8-bit codes: %.2f ns/value (table), %.2f ns/value "
          "(formula), x%.1f\n",
          1e9 * (t1 - t0) / N, 1e9 * (t2 - t1) / N, (t2 - t1) / (t1 - t0 + 1e-12));
  return fct_check_done ();
}
