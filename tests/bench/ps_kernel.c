/* ps_kernel.c: the photometric-stereo kernel's versions side by side.
 *
 *   ps_kernel [--rows R] [--width W] [--repeat N]
 *
 * Builds a synthetic strip laid out as `facture fit` lays it out (R rows of
 * W pixels, 90 far lights of the default dome's pattern, planes R x W floats
 * apart: R = 64 and W = 1632 are /tmp/mid's strip), a Lambertian surface
 * with cast shadows, a Blinn-Phong highlight that saturates, and noise.
 * Then, in the same process on one thread, best of N: every version of the
 * kernel this CPU runs (fct_ps_params_t.isa: baseline, AVX2, AVX-512) over
 * the whole strip with all six products, and a read floor: one pass summing
 * the same bytes (Y, RGB, flag) in the kernel's block order, the memory
 * traffic the kernel cannot avoid.  Prints ns per sample (wall and thread
 * CPU), the ratios to the baseline and to the read floor, and whether the
 * versions' outputs (the six products and the kept flags) are identical
 * (they must be).
 * Exit status 0 when it ran and the outputs agree, 1 otherwise.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "facture/normals.h"

#define K 90
#define NPROD 6

static double
clock_s (clockid_t id)
{
  struct timespec ts;
  clock_gettime (id, &ts);
  return ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* A small LCG: the same strip on every run. */
static double
noise (uint64_t *s)
{
  *s = *s * 6364136223846793005ull + 1442695040888963407ull;
  return (double) (*s >> 11) / 9007199254740992.0 - 0.5;
}

typedef struct {
  size_t R, W, S;
  float *lum, *rgb;
  uint8_t *used0, *used;
  fct_vec3_t L[K];
} strip_t;

static int
make_strip (strip_t *s)
{
  static const double elev[6] = { 10, 25, 40, 55, 70, 85 };
  for (int t = 0; t < 6; t++)
    for (int i = 0; i < 15; i++)
      {
        double az = (i + 0.5 * (t % 2)) * 2 * M_PI / 15, el = elev[t] * M_PI / 180;
        s->L[t * 15 + i] = fct_vec3 (cos (el) * cos (az), cos (el) * sin (az), sin (el));
      }
  s->S = s->R * s->W;
  s->lum = malloc (K * s->S * sizeof (float));
  s->rgb = malloc (3 * K * s->S * sizeof (float));
  s->used0 = malloc (K * s->S);
  s->used = malloc (K * s->S);
  if (!s->lum || !s->rgb || !s->used0 || !s->used)
    return -1;
  uint64_t seed = 1;
  for (size_t y = 0; y < s->R; y++)
    for (size_t x = 0; x < s->W; x++)
      {
        size_t at = y * s->W + x;
        double nx = 0.4 * sin (x * 0.01 + y * 0.1), ny = 0.3 * cos (x * 0.013);
        double nz = sqrt (1 - nx * nx - ny * ny);
        double a[3] = { 0.3 + 0.4 * (x % 97) / 97.0, 0.5, 0.4 };
        for (int k = 0; k < K; k++)
          {
            const fct_vec3_t l = s->L[k];
            double sh = nx * l.x + ny * l.y + nz * l.z;
            sh = sh > 0 ? sh : 0;
            if (k < 30 && x % 7 < 3 && l.x < -0.2)
              sh *= 0.1; /* cast shadow */
            double hx = l.x, hy = l.y, hz = l.z + 1, hl = sqrt (hx * hx + hy * hy + hz * hz);
            double nh = (nx * hx + ny * hy + nz * hz) / hl;
            double sp = nh > 0 && sh > 0 ? 0.6 * pow (nh, 200) : 0;
            int sat = 0;
            float c3[3];
            for (int c = 0; c < 3; c++)
              {
                double v = a[c] * sh + sp + 0.003 * noise (&seed);
                v = v < 0 ? 0 : v;
                if (v >= 1)
                  v = 1, sat = 1;
                c3[c] = (float) v;
                s->rgb[(k * 3 + c) * s->S + at] = c3[c];
              }
            s->lum[k * s->S + at] = 0.2126f * c3[0] + 0.7152f * c3[1] + 0.0722f * c3[2];
            s->used0[k * s->S + at] = !sat;
          }
      }
  return 0;
}

/* One pass over the strip's bytes in the kernel's order (16-pixel blocks,
 * every light), summing them: the read floor. */
static double
read_floor (const strip_t *s)
{
  double total = 0;
  for (size_t y = 0; y < s->R; y++)
    for (size_t x0 = 0; x0 < s->W; x0 += 16)
      {
        size_t nb = s->W - x0 < 16 ? s->W - x0 : 16;
        float acc[16] = { 0 };
        size_t off = y * s->W + x0;
        for (size_t k = 0; k < K; k++)
          {
            const float *l = s->lum + k * s->S + off, *r = s->rgb + (k * 3) * s->S + off;
            const float *g = r + s->S, *b = g + s->S;
            const uint8_t *u = s->used0 + k * s->S + off;
            for (size_t i = 0; i < nb; i++)
              acc[i] += l[i] + r[i] + g[i] + b[i] + u[i];
          }
        for (size_t i = 0; i < nb; i++)
          total += acc[i];
      }
  return total;
}

int
main (int argc, char **argv)
{
  strip_t s = { .R = 64, .W = 1632 };
  int repeat = 3;
  for (int i = 1; i < argc; i++)
    {
      if (!strcmp (argv[i], "--rows") && i + 1 < argc)
        s.R = (size_t) atol (argv[++i]);
      else if (!strcmp (argv[i], "--width") && i + 1 < argc)
        s.W = (size_t) atol (argv[++i]);
      else if (!strcmp (argv[i], "--repeat") && i + 1 < argc)
        repeat = atoi (argv[++i]);
      else
        {
          fprintf (stderr, "usage: ps_kernel [--rows R] [--width W] [--repeat N]\n");
          return 1;
        }
    }
  if (s.R < 1 || s.R > 256 || s.W < 1 || s.W > 8192 || repeat < 1 || repeat > 20)
    {
      fprintf (stderr, "ps_kernel: --rows 1..256, --width 1..8192, --repeat 1..20\n");
      return 1;
    }
  if (make_strip (&s) != 0)
    {
      fprintf (stderr, "ps_kernel: out of memory for the strip\n");
      return 1;
    }
  const double samples = (double) s.S * K;
  printf ("ps_kernel: %zu x %zu strip, %d lights, one thread, best of %d\n", s.R, s.W, K, repeat);

  double fw = 1e30, fc = 1e30, sink = 0;
  for (int r = 0; r < repeat; r++)
    {
      double w0 = clock_s (CLOCK_MONOTONIC), c0 = clock_s (CLOCK_THREAD_CPUTIME_ID);
      sink += read_floor (&s);
      double w = clock_s (CLOCK_MONOTONIC) - w0, c = clock_s (CLOCK_THREAD_CPUTIME_ID) - c0;
      fw = w < fw ? w : fw;
      fc = c < fc ? c : fc;
    }
  printf ("  read floor        %6.2f ns/sample wall, %6.2f CPU (checksum %.6g)\n",
          fw * 1e9 / samples, fc * 1e9 / samples, sink);

  static const char *names[] = { "", "baseline (SSE2)", "x86-64-v3 (AVX2)", "x86-64-v4 (AVX-512)" };
  float *ref[NPROD] = { NULL }, *got[NPROD];
  const int width[NPROD] = { 3, 3, 3, 1, 1, 3 };
  for (int j = 0; j < NPROD; j++)
    {
      ref[j] = malloc (s.S * width[j] * sizeof (float));
      got[j] = malloc (s.S * width[j] * sizeof (float));
      if (!ref[j] || !got[j])
        return 1;
    }
  double base_c = 0;
  int status = 0;
  uint8_t *uref = malloc (K * s.S);
  if (!uref)
    return 1;
  for (int isa = FCT_PS_ISA_BASE; isa <= FCT_PS_ISA_V4; isa++)
    {
      fct_ps_params_t p;
      fct_ps_params_default (&p);
      p.isa = (fct_ps_isa_t) isa;
      fct_ps_t *ps = NULL;
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_ps_new (K, s.L, &p, &ps, &err) != 0)
        {
          printf ("  %-19s not available on this CPU\n", names[isa]);
          continue;
        }
      float *scratch = malloc (fct_ps_scratch_floats (ps) * sizeof (float));
      fct_ps_stats_t *st = calloc (1, sizeof *st);
      if (!scratch || !st)
        return 1;
      float **o = isa == FCT_PS_ISA_BASE ? ref : got;
      double bw = 1e30, bc = 1e30;
      for (int r = 0; r < repeat; r++)
        {
          memcpy (s.used, s.used0, K * s.S);
          memset (st, 0, sizeof *st);
          double w0 = clock_s (CLOCK_MONOTONIC), c0 = clock_s (CLOCK_THREAD_CPUTIME_ID);
          for (size_t y = 0; y < s.R; y++)
            {
              size_t off = y * s.W;
              fct_ps_row_t row = { .n = s.W, .stride = s.S, .lum = s.lum + off,
                                   .rgb = s.rgb + off, .used = s.used + off };
              fct_ps_out_t out = { .normal = o[0] + 3 * off, .albedo = o[1] + 3 * off,
                                   .median = o[2] + 3 * off, .spec_res = o[3] + off,
                                   .spec_max = o[4] + off, .residual = o[5] + 3 * off };
              fct_ps_fit_row (ps, &row, &out, st, scratch);
            }
          double w = clock_s (CLOCK_MONOTONIC) - w0, c = clock_s (CLOCK_THREAD_CPUTIME_ID) - c0;
          bw = w < bw ? w : bw;
          bc = c < bc ? c : bc;
        }
      if (isa == FCT_PS_ISA_BASE)
        {
          base_c = bc;
          memcpy (uref, s.used, K * s.S);
        }
      bool same = true;
      if (isa != FCT_PS_ISA_BASE)
        {
          for (int j = 0; j < NPROD; j++)
            same = same && memcmp (ref[j], got[j], s.S * width[j] * sizeof (float)) == 0;
          same = same && memcmp (uref, s.used, K * s.S) == 0; /* the kept flags too */
        }
      printf ("  %-19s %6.2f ns/sample wall, %6.2f CPU; RATIO CPU to read floor %.2f", names[isa],
              bw * 1e9 / samples, bc * 1e9 / samples, bc / fc);
      if (isa != FCT_PS_ISA_BASE)
        printf (", baseline / this %.2f, outputs %s", base_c / bc, same ? "identical" : "DIFFER");
      printf (" (failed %llu)\n", (unsigned long long) st->failed);
      if (!same)
        status = 1;
      free (scratch);
      free (st);
      fct_ps_destroy (&ps);
    }
  for (int j = 0; j < NPROD; j++)
    {
      free (ref[j]);
      free (got[j]);
    }
  free (uref);
  free (s.lum);
  free (s.rgb);
  free (s.used0);
  free (s.used);
  return status;
}
