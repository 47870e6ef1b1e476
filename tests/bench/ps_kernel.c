/* ps_kernel.c: the photometric-stereo kernel's versions side by side.
 *
 *   ps_kernel [--rows R] [--width W] [--repeat N]
 *
 * Builds a synthetic strip laid out as `facture fit` lays it out (R rows of
 * W pixels, 90 far lights of the default dome's pattern, planes R x W floats
 * apart: R = 64 and W = 1632 are /tmp/mid's strip), a Lambertian surface
 * with cast shadows, a Blinn-Phong highlight that saturates, and noise,
 * stored as 8-bit sRGB codes with a flat-field multiplier at the
 * resolution of 32-pixel cells: in both of the strip's forms (fit.h), the
 * compact one (the codes, 3 bytes per sample) and the planar floats made
 * from it by fct_strip_rgb (RGB, Y, flag: 17 bytes per sample).
 * Then, in the same process on one thread, best of N: every version of the
 * kernel this CPU runs (fct_ps_params_t.isa: baseline, AVX2, AVX-512 with
 * VBMI where the CPU has it, AVX-512 without: gathers for the codes) over
 * the whole strip with all six products, from each form, and a read floor
 * for each: one pass summing the same bytes in the kernel's block order,
 * the memory traffic the kernel cannot avoid.  Prints ns per sample (wall
 * and thread CPU), the ratios to the baseline, to the read floor and
 * RATIO_FORM = float form / compact form of the same version, and whether
 * the outputs (the six products and the kept flags) of every version and
 * form are identical to the baseline's from floats (they must be).
 * Exit status 0 when it ran and the outputs agree, 1 otherwise.
 *
 *   ps_kernel --only base|v3|v4|v4g [--dump FILE] ...
 * runs one version (its float form is then the reference of its codes
 * form), prints a line `NS <version> <form> <CPU ns per sample>` per form
 * and with --dump writes the codes form's normals (R x W x 3 floats);
 * --codes-only skips the float form (for profiles; nothing is compared).
 *
 *   ps_kernel --against OTHER [--only V] [--rounds N] ...
 * is the side-by-side comparison of two builds of the kernel (OTHER: the
 * ps_kernel of another build, which has --only and --dump): N rounds
 * (default 3) alternate OTHER and this program, each a fresh process with
 * --only V (default v4: VBMI where the CPU has it) on the same strip, and it
 * prints each round's CPU ns per sample from codes, the best of each, RATIO
 * = OTHER / this (above 1: this build is faster), and how far this build's
 * normals are from OTHER's (max and mean angle, degrees).  Exit 0 when
 * both ran and each build's versions agreed.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "facture/color.h"
#include "facture/fit.h"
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

#define CELL_PX 32 /* pixels per cell of the synthetic flat-field model */

typedef struct {
  size_t R, W, S;
  float *lum, *rgb;
  uint8_t *used0, *used;
  fct_vec3_t L[K];
  /* the compact form */
  uint8_t *codes;
  float *line, gain[K * 3], lut[256], *t;
  int32_t *cell;
  fct_strip_codes_t cx;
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
  const size_t cells = (s->W + CELL_PX - 1) / CELL_PX, ls = cells + 17;
  s->codes = malloc (K * s->S * 3);
  s->line = calloc (K * 3 * s->R * ls, sizeof (float));
  s->t = malloc (s->W * sizeof (float));
  s->cell = malloc (s->W * sizeof (int32_t));
  if (!s->lum || !s->rgb || !s->used0 || !s->used || !s->codes || !s->line || !s->t || !s->cell)
    return -1;
  for (int i = 0; i < 256; i++)
    s->lut[i] = fct_srgb_to_linear (i / 255.f);
  for (size_t x = 0; x < s->W; x++)
    {
      s->cell[x] = (int32_t) (x / CELL_PX);
      s->t[x] = ((float) (x % CELL_PX) + 0.5f) / CELL_PX;
    }
  for (int k = 0; k < K; k++)
    for (int c = 0; c < 3; c++)
      {
        s->gain[k * 3 + c] = 1.f + 0.002f * (float) (k + c);
        for (size_t y = 0; y < s->R; y++)
          for (size_t i = 0; i <= cells; i++)
            s->line[((y * K + k) * 3 + c) * ls + i]
              = (float) (1.0 + 0.08 * sin (0.3 * (double) i + k + c + 0.01 * (double) y));
      }
  s->cx = (fct_strip_codes_t){ .codes = s->codes, .lut = s->lut, .gain = s->gain,
                               .line = s->line, .line_stride = ls, .cells = (int) cells,
                               .cell = s->cell, .t = s->t, .vec16 = true };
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
            for (int c = 0; c < 3; c++)
              {
                double v = a[c] * sh + sp + 0.003 * noise (&seed);
                v = v < 0 ? 0 : (v > 1 ? 1 : v);
                s->codes[(k * s->S + at) * 3 + c]
                  = (uint8_t) lrint (255.0 * fct_linear_to_srgb ((float) v));
              }
          }
      }
  /* The planar floats from the codes, as the stack's float path makes them. */
  fct_strip_t st = { .width = (int) s->W, .height = (int) s->R, .y0 = 0, .rows = (int) s->R,
                     .lights = K, .codes = &s->cx };
  for (size_t k = 0; k < K; k++)
    for (size_t y = 0; y < s->R; y++)
      {
        size_t off = y * s->W;
        float *r = s->rgb + (k * 3) * s->S + off, *g = r + s->S, *b = g + s->S;
        fct_strip_rgb (&st, k, (int) y, 0, s->W, r, g, b);
        const uint8_t *q = s->codes + (k * s->S + off) * 3;
        for (size_t x = 0; x < s->W; x++)
          {
            s->lum[k * s->S + off + x] = 0.2126f * r[x] + 0.7152f * g[x] + 0.0722f * b[x];
            s->used0[k * s->S + off + x] = q[3 * x] != 255 && q[3 * x + 1] != 255 && q[3 * x + 2] != 255;
          }
      }
  return 0;
}

/* The read floor of the compact form: the codes in the kernel's order. */
static double
read_floor_codes (const strip_t *s)
{
  double total = 0;
  for (size_t y = 0; y < s->R; y++)
    for (size_t x0 = 0; x0 < s->W; x0 += 16)
      {
        size_t nb = s->W - x0 < 16 ? s->W - x0 : 16;
        uint32_t acc[48] = { 0 };
        size_t off = y * s->W + x0;
        for (size_t k = 0; k < K; k++)
          {
            const uint8_t *q = s->codes + (k * s->S + off) * 3;
            for (size_t i = 0; i < 3 * nb; i++)
              acc[i] += q[i];
          }
        for (size_t i = 0; i < 3 * nb; i++)
          total += acc[i];
      }
  return total;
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

static const char *const ISA_ARG[] = { "", "base", "v3", "v4", "v4g" };

/* One run of prog --only isa on the strip: its codes form's CPU ns per
 * sample into *ns and its normals into dump.  Returns 0, or -1 when it
 * failed or printed no figure. */
static int
run_child (const char *prog, const char *isa, size_t R, size_t W, int repeat, const char *dump,
           double *ns)
{
  char cmd[4096];
  int n = snprintf (cmd, sizeof cmd, "'%s' --only %s --rows %zu --width %zu --repeat %d --dump '%s'",
                    prog, isa, R, W, repeat, dump);
  if (n < 0 || (size_t) n >= sizeof cmd || strchr (prog, '\'') || strchr (dump, '\''))
    return -1;
  FILE *f = popen (cmd, "r");
  if (!f)
    return -1;
  char line[512], want[64];
  snprintf (want, sizeof want, "NS %s codes ", isa);
  *ns = -1;
  while (fgets (line, sizeof line, f))
    if (!strncmp (line, want, strlen (want)))
      *ns = atof (line + strlen (want));
  int rc = pclose (f);
  return rc == 0 && *ns > 0 ? 0 : -1;
}

/* Reads n floats of path into a. */
static int
read_dump (const char *path, float *a, size_t n)
{
  FILE *f = fopen (path, "rb");
  if (!f)
    return -1;
  size_t got = fread (a, sizeof (float), n, f);
  fclose (f);
  return got == n ? 0 : -1;
}

/* --against: OTHER and this build alternating, rounds times. */
static int
against (const char *other, const char *isa, size_t R, size_t W, int repeat, int rounds)
{
  char self[1024];
  ssize_t len = readlink ("/proc/self/exe", self, sizeof self - 1);
  if (len <= 0)
    return 1;
  self[len] = '\0';
  char da[256], db[256];
  snprintf (da, sizeof da, "/tmp/ps_kernel-%d-other.bin", (int) getpid ());
  snprintf (db, sizeof db, "/tmp/ps_kernel-%d-this.bin", (int) getpid ());
  printf ("ps_kernel --against %s: %zu x %zu strip, version %s from codes, %d rounds of best of "
          "%d\n", other, R, W, isa, rounds, repeat);
  double best_o = 1e30, best_t = 1e30;
  for (int r = 0; r < rounds; r++)
    {
      double o, t;
      if (run_child (other, isa, R, W, repeat, da, &o) != 0
          || run_child (self, isa, R, W, repeat, db, &t) != 0)
        {
          fprintf (stderr, "ps_kernel: a run failed (does %s have --only and --dump, and "
                   "did each build's outputs agree?)\n", other);
          return 1;
        }
      printf ("  round %d: other %.3f, this %.3f ns/sample CPU, other / this %.3f\n", r + 1, o, t,
              o / t);
      best_o = o < best_o ? o : best_o;
      best_t = t < best_t ? t : best_t;
    }
  const size_t n = R * W * 3;
  float *a = malloc (n * sizeof (float)), *b = malloc (n * sizeof (float));
  if (!a || !b || read_dump (da, a, n) != 0 || read_dump (db, b, n) != 0)
    return 1;
  double amax = 0, asum = 0;
  size_t differ = 0;
  for (size_t i = 0; i < R * W; i++)
    {
      differ += memcmp (a + 3 * i, b + 3 * i, 3 * sizeof (float)) != 0;
      /* The angle between the unit normals from their chord (acos of the
       * dot product loses the small angles). */
      double ch = 0;
      for (int c = 0; c < 3; c++)
        ch += ((double) a[3 * i + c] - b[3 * i + c]) * ((double) a[3 * i + c] - b[3 * i + c]);
      double ang = 2 * asin (fmin (sqrt (ch) / 2, 1.0)) * 180 / M_PI;
      amax = ang > amax ? ang : amax;
      asum += ang;
    }
  printf ("  best: other %.3f, this %.3f ns/sample CPU: RATIO other / this = %.3f\n", best_o, best_t,
          best_o / best_t);
  printf ("  normals: %zu of %zu pixels differ; angle to other's max %.4f, mean %.6f deg\n", differ,
          R * W, amax, asum / (double) (R * W));
  remove (da);
  remove (db);
  free (a);
  free (b);
  return 0;
}

int
main (int argc, char **argv)
{
  strip_t s = { .R = 64, .W = 1632 };
  int repeat = 3, only = 0, rounds = 3, codes_only = 0;
  const char *dump = NULL, *other = NULL, *only_arg = "v4";
  for (int i = 1; i < argc; i++)
    {
      if (!strcmp (argv[i], "--rows") && i + 1 < argc)
        s.R = (size_t) atol (argv[++i]);
      else if (!strcmp (argv[i], "--width") && i + 1 < argc)
        s.W = (size_t) atol (argv[++i]);
      else if (!strcmp (argv[i], "--repeat") && i + 1 < argc)
        repeat = atoi (argv[++i]);
      else if (!strcmp (argv[i], "--rounds") && i + 1 < argc)
        rounds = atoi (argv[++i]);
      else if (!strcmp (argv[i], "--codes-only"))
        codes_only = 1;
      else if (!strcmp (argv[i], "--dump") && i + 1 < argc)
        dump = argv[++i];
      else if (!strcmp (argv[i], "--against") && i + 1 < argc)
        other = argv[++i];
      else if (!strcmp (argv[i], "--only") && i + 1 < argc)
        {
          only_arg = argv[++i];
          for (int v = FCT_PS_ISA_BASE; v <= FCT_PS_ISA_V4_GATHER; v++)
            if (!strcmp (only_arg, ISA_ARG[v]))
              only = v;
          if (!only)
            {
              fprintf (stderr, "ps_kernel: --only base, v3, v4 or v4g\n");
              return 1;
            }
        }
      else
        {
          fprintf (stderr, "usage: ps_kernel [--rows R] [--width W] [--repeat N] "
                   "[--only base|v3|v4|v4g [--codes-only]] [--dump FILE] [--against OTHER [--rounds N]]\n");
          return 1;
        }
    }
  if (s.R < 1 || s.R > 256 || s.W < 1 || s.W > 8192 || repeat < 1 || repeat > 20 || rounds < 1
      || rounds > 20)
    {
      fprintf (stderr, "ps_kernel: --rows 1..256, --width 1..8192, --repeat 1..20, --rounds 1..20\n");
      return 1;
    }
  if (codes_only && !only)
    {
      fprintf (stderr, "ps_kernel: --codes-only goes with --only\n");
      return 1;
    }
  if (other)
    return against (other, only_arg, s.R, s.W, repeat, rounds);
  if (make_strip (&s) != 0)
    {
      fprintf (stderr, "ps_kernel: out of memory for the strip\n");
      return 1;
    }
  const double samples = (double) s.S * K;
  printf ("ps_kernel: %zu x %zu strip, %d lights, one thread, best of %d\n", s.R, s.W, K, repeat);

  double fw[2] = { 1e30, 1e30 }, fcs[2] = { 1e30, 1e30 }, sink = 0;
  for (int r = 0; r < repeat; r++)
    for (int form = 0; form < 2; form++)
      {
        double w0 = clock_s (CLOCK_MONOTONIC), c0 = clock_s (CLOCK_THREAD_CPUTIME_ID);
        sink += form ? read_floor_codes (&s) : read_floor (&s);
        double w = clock_s (CLOCK_MONOTONIC) - w0, c = clock_s (CLOCK_THREAD_CPUTIME_ID) - c0;
        fw[form] = w < fw[form] ? w : fw[form];
        fcs[form] = c < fcs[form] ? c : fcs[form];
      }
  static const char *forms[] = { "floats", "codes" };
  for (int form = 0; form < 2; form++)
    printf ("  read floor, %-6s %6.2f ns/sample wall, %6.2f CPU\n", forms[form],
            fw[form] * 1e9 / samples, fcs[form] * 1e9 / samples);
  printf ("  (checksum %.6g)\n", sink);

  static const char *names[] = { "", "baseline (SSE2)", "x86-64-v3 (AVX2)", "x86-64-v4 (AVX-512)",
                                 "v4 without VBMI" };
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
  const int first = only ? only : FCT_PS_ISA_BASE, last = only ? only : FCT_PS_ISA_V4_GATHER;
  for (int isa = first; isa <= last; isa++)
    {
      fct_ps_t *ps = NULL;
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_ps_new_isa (K, s.L, (fct_ps_isa_t) isa, &ps, &err) != 0)
        {
          printf ("  %-19s not available on this CPU\n", names[isa]);
          if (only)
            return 1;
          continue;
        }
      float *scratch = malloc (fct_ps_scratch_floats (ps) * sizeof (float));
      fct_ps_stats_t *st = calloc (1, sizeof *st);
      if (!scratch || !st)
        return 1;
      double bw[2] = { 1e30, 1e30 }, bc[2] = { 1e30, 1e30 };
      bool same[2] = { true, true };
      uint64_t failed[2] = { 0, 0 };
      for (int r = 0; r < repeat; r++)
        for (int form = codes_only; form < 2; form++)
          {
            /* the baseline's float run is the reference of every other
             * (with --only, the version's own float run) */
            const bool is_ref = isa == first && form == 0;
            float **o = is_ref ? ref : got;
            memcpy (s.used, s.used0, K * s.S);
            memset (st, 0, sizeof *st);
            double w0 = clock_s (CLOCK_MONOTONIC), c0 = clock_s (CLOCK_THREAD_CPUTIME_ID);
            for (size_t y = 0; y < s.R; y++)
              {
                size_t off = y * s.W;
                fct_ps_row_t row = { .n = s.W, .stride = s.S, .used = s.used + off };
                if (form)
                  {
                    row.codes = s.codes + 3 * off;
                    row.cx = &s.cx;
                    row.line = s.line + y * K * 3 * s.cx.line_stride;
                    row.line_kstride = s.cx.line_stride;
                  }
                else
                  {
                    row.lum = s.lum + off;
                    row.rgb = s.rgb + off;
                  }
                fct_ps_out_t out = { .normal = o[0] + 3 * off, .albedo = o[1] + 3 * off,
                                     .median = o[2] + 3 * off, .spec_res = o[3] + off,
                                     .spec_max = o[4] + off, .residual = o[5] + 3 * off };
                fct_ps_fit_row (ps, &row, &out, st, scratch);
              }
            double w = clock_s (CLOCK_MONOTONIC) - w0, c = clock_s (CLOCK_THREAD_CPUTIME_ID) - c0;
            bw[form] = w < bw[form] ? w : bw[form];
            bc[form] = c < bc[form] ? c : bc[form];
            failed[form] = st->failed;
            if (is_ref)
              memcpy (uref, s.used, K * s.S);
            else if (!codes_only)
              {
                for (int j = 0; j < NPROD; j++)
                  same[form] = same[form]
                               && memcmp (ref[j], got[j], s.S * width[j] * sizeof (float)) == 0;
                same[form] = same[form] && memcmp (uref, s.used, K * s.S) == 0; /* kept flags */
              }
          }
      if (isa == FCT_PS_ISA_BASE)
        base_c = bc[0];
      for (int form = codes_only; form < 2; form++)
        {
          printf ("  %-19s %-6s %6.2f ns/sample wall, %6.2f CPU; CPU / read floor %.2f", names[isa],
                  forms[form], bw[form] * 1e9 / samples, bc[form] * 1e9 / samples,
                  bc[form] / fcs[form]);
          if (isa != first || form)
            {
              if (base_c > 0)
                printf (", baseline floats / this %.2f", base_c / bc[form]);
              printf (", outputs %s",
                      codes_only ? "not compared" : same[form] ? "identical" : "DIFFER");
            }
          printf (" (failed %llu)\n", (unsigned long long) failed[form]);
          if (!same[form])
            status = 1;
        }
      if (!codes_only)
        printf ("  %-19s RATIO_FORM CPU floats / codes = %.3f, wall %.3f\n", names[isa],
                bc[0] / bc[1], bw[0] / bw[1]);
      if (only)
        {
          if (!codes_only)
            printf ("NS %s floats %.4f\n", ISA_ARG[isa], bc[0] * 1e9 / samples);
          printf ("NS %s codes %.4f\n", ISA_ARG[isa], bc[1] * 1e9 / samples);
          FILE *f = dump ? fopen (dump, "wb") : NULL;
          if (dump && (!f || fwrite (got[0], sizeof (float), 3 * s.S, f) != 3 * s.S))
            status = 1;
          if (f && fclose (f) != 0)
            status = 1;
        }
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
  free (s.codes);
  free (s.line);
  free (s.t);
  free (s.cell);
  return status;
}
