/* test_normals.c: the photometric-stereo kernel on stacks built in memory.
 *
 * Scene: a Lambertian sphere (and its flat surround) under 90 far lights in
 * 6 tiers (10..85 degrees elevation, the default dome's pattern), RGB albedo
 * varying across the image.  Variants add cast shadows (a band of samples
 * darkened to 10 %) and a specular lobe (Blinn-Phong, exponent 200, strength
 * 0.6, clipped at 1 and flagged as saturated there).  Truth is known
 * exactly, so the tests compare angles and albedo against it.
 *
 * The compact strip (fit.h, fct_strip_codes_t): the scene's rows as 8-bit
 * sRGB codes with a flat-field multiplier per 24-pixel cell and gains; the
 * kernel must fit exactly what it fits from the planar floats of the same
 * strip (fct_strip_rgb, Y from them, flag "no code 255"), every version,
 * on rows of 96 pixels, of 91 (a partial block) and of 11 (narrower than a
 * block), with the vector path's permute (vec16) and without it.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "facture/color.h"
#include "facture/normals.h"

#define W 96
#define H 64
#define K 90

typedef struct {
  float lum[K * W], rgb[K * 3 * W], dirs[K * 3 * W];
  uint8_t used[K * W];
  float tn[3 * W], ta[3 * W];
} row_t;

static fct_vec3_t lights[K];
static float scratch[K * FCT_PS_CHUNK];

static void
make_lights (void)
{
  static const double elev[6] = { 10, 25, 40, 55, 70, 85 };
  for (int t = 0; t < 6; t++)
    for (int i = 0; i < 15; i++)
      {
        double az = (i + 0.5 * (t % 2)) * 2 * M_PI / 15, el = elev[t] * M_PI / 180;
        lights[t * 15 + i] = fct_vec3 (cos (el) * cos (az), cos (el) * sin (az), sin (el));
      }
}

/* Truth normal and albedo at pixel (x, y): a sphere of radius 28 centred in
 * the image, flat (0,0,1) outside. */
static void
truth_at (int x, int y, float *n, float *a)
{
  double cx = W / 2.0, cy = H / 2.0, r = 28;
  double dx = (x + 0.5 - cx) / r, dy = -(y + 0.5 - cy) / r;
  double d2 = dx * dx + dy * dy;
  if (d2 < 0.95 * 0.95)
    {
      n[0] = (float) dx;
      n[1] = (float) dy;
      n[2] = (float) sqrt (1 - d2);
    }
  else
    n[0] = n[1] = 0, n[2] = 1;
  a[0] = 0.2f + 0.6f * x / W;
  a[1] = 0.5f;
  a[2] = 0.3f + 0.5f * y / H;
}

enum { CLEAN = 0, SHADOWS = 1, HIGHLIGHTS = 2 };

static void
make_row (row_t *r, int y, int flags, const fct_vec3_t *L)
{
  for (int x = 0; x < W; x++)
    {
      float n[3], a[3];
      truth_at (x, y, n, a);
      memcpy (r->tn + 3 * x, n, sizeof n);
      memcpy (r->ta + 3 * x, a, sizeof a);
      for (int k = 0; k < K; k++)
        {
          double s = n[0] * L[k].x + n[1] * L[k].y + n[2] * L[k].z;
          s = s > 0 ? s : 0;
          /* Cast shadow: grazing lights (the 10 and 25 degree tiers) from the left are
           * blocked over a band of pixels. */
          if ((flags & SHADOWS) && k < 30 && L[k].x < -0.2 && (x % 7) < 3)
            s *= 0.1;
          double spec = 0;
          if (flags & HIGHLIGHTS)
            {
              double hx = L[k].x, hy = L[k].y, hz = L[k].z + 1, hl = sqrt (hx * hx + hy * hy + hz * hz);
              double nh = (n[0] * hx + n[1] * hy + n[2] * hz) / hl;
              spec = nh > 0 && s > 0 ? 0.6 * pow (nh, 200) : 0;
            }
          bool sat = false;
          float lum = 0;
          for (int c = 0; c < 3; c++)
            {
              double v = a[c] * s + spec;
              if (v >= 1)
                v = 1, sat = true;
              r->rgb[(k * 3 + c) * W + x] = (float) v;
            }
          lum = 0.2126f * r->rgb[(k * 3) * W + x] + 0.7152f * r->rgb[(k * 3 + 1) * W + x]
                + 0.0722f * r->rgb[(k * 3 + 2) * W + x];
          r->lum[k * W + x] = lum;
          r->used[k * W + x] = !sat;
          r->dirs[(k * 3 + 0) * W + x] = (float) L[k].x;
          r->dirs[(k * 3 + 1) * W + x] = (float) L[k].y;
          r->dirs[(k * 3 + 2) * W + x] = (float) L[k].z;
        }
    }
}

static double
angle (const float *a, const float *b)
{
  /* atan2 of |a x b| and a.b: accurate for tiny angles, unlike acos. */
  double cx = a[1] * b[2] - a[2] * b[1], cy = a[2] * b[0] - a[0] * b[2];
  double cz = a[0] * b[1] - a[1] * b[0];
  double d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  return atan2 (sqrt (cx * cx + cy * cy + cz * cz), d) * 180 / M_PI;
}

static int
cmp_double (const void *a, const void *b)
{
  double x = *(const double *) a, y = *(const double *) b;
  return x < y ? -1 : x > y;
}

typedef struct {
  double mean, p95, max, albedo_mean_rel;
  fct_ps_stats_t st;
} result_t;

static result_t
run_scene (fct_fit_method_t method, int flags, bool per_pixel)
{
  static row_t r;
  static double errs[W * H];
  fct_ps_params_t p;
  fct_ps_params_default (&p);
  p.method = method;
  fct_ps_t *ps = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_ps_new (K, lights, &p, &ps, &err) == 0);
  result_t res;
  memset (&res, 0, sizeof res);
  float normal[3 * W], albedo[3 * W];
  double asum = 0;
  size_t m = 0;
  for (int y = 0; y < H; y++)
    {
      make_row (&r, y, flags, lights);
      fct_ps_row_t in = { .n = W, .stride = W, .lum = r.lum, .rgb = r.rgb,
                          .dirs = per_pixel ? r.dirs : NULL, .used = r.used };
      fct_ps_out_t out = { .normal = normal, .albedo = albedo };
      fct_ps_fit_row (ps, &in, &out, &res.st, scratch);
      for (int x = 0; x < W; x++)
        {
          errs[m++] = angle (normal + 3 * x, r.tn + 3 * x);
          for (int c = 0; c < 3; c++)
            asum += fabs (albedo[3 * x + c] - r.ta[3 * x + c]) / r.ta[3 * x + c];
        }
    }
  double s = 0;
  for (size_t i = 0; i < m; i++)
    s += errs[i];
  qsort (errs, m, sizeof *errs, cmp_double);
  res.mean = s / m;
  res.p95 = errs[(size_t) (0.95 * (m - 1))];
  res.max = errs[m - 1];
  res.albedo_mean_rel = asum / (3.0 * m);
  fct_ps_destroy (&ps);
  CHECK (ps == NULL);
  return res;
}

static void
test_errors (void)
{
  fct_ps_params_t p;
  fct_ps_params_default (&p);
  fct_ps_t *ps = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  CHECK (fct_ps_new (2, lights, &p, &ps, &err) == -1 && err.code == FCT_EINVAL);
  CHECK (strstr (err.msg, "at least 3") != NULL);
  /* Coplanar: every light in the x-z plane. */
  fct_vec3_t flat[5];
  for (int i = 0; i < 5; i++)
    flat[i] = fct_vec3 (cos (0.3 * i + 0.2), 0, sin (0.3 * i + 0.2));
  fct_err_clear (&err);
  CHECK (fct_ps_new (5, flat, &p, &ps, &err) == -1 && strstr (err.msg, "coplanar"));
  fct_vec3_t bad[3] = { { 1, 0, 0 }, { 0, 1, 0 }, { 0, 0, 2 } };
  fct_err_clear (&err);
  CHECK (fct_ps_new (3, bad, &p, &ps, &err) == -1 && strstr (err.msg, "light 3"));
  CHECK (ps == NULL);
}

/* Every sample lit (lights above 55 degrees, a gentle field): plain least
 * squares is exact, so both methods must recover the truth to float
 * rounding: 0.01 degree (float32 normal equations over 45 lights give about
 * 1e-4 degree; 0.01 leaves room). */
static void
test_exact_when_all_lit (void)
{
  static row_t r;
  fct_vec3_t high[K];
  for (int k = 0; k < K; k++)
    high[k] = lights[k];
  /* Use only tiers 4..6 (55..85 degrees): 45 lights. */
  size_t nl = 45;
  fct_ps_params_t p;
  fct_ps_params_default (&p);
  for (int m = 0; m < 2; m++)
    {
      p.method = m ? FCT_FIT_LSQ : FCT_FIT_ROBUST;
      fct_ps_t *ps = NULL;
      fct_err_t err;
      fct_err_clear (&err);
      REQUIRE (fct_ps_new (nl, high + 45, &p, &ps, &err) == 0);
      double worst = 0, aworst = 0;
      for (int y = 20; y < 44; y++)
        {
          /* Build the row with the 45 high lights only. */
          for (int x = 0; x < W; x++)
            {
              float n[3] = { 0.2f * sinf (x * 0.3f), 0.15f * cosf (y * 0.2f), 1 }, a[3];
              float l = sqrtf (n[0] * n[0] + n[1] * n[1] + 1);
              for (int c = 0; c < 3; c++)
                n[c] /= l;
              a[0] = 0.3f, a[1] = 0.6f, a[2] = 0.9f;
              memcpy (r.tn + 3 * x, n, sizeof n);
              memcpy (r.ta + 3 * x, a, sizeof a);
              for (size_t k = 0; k < nl; k++)
                {
                  fct_vec3_t L = high[45 + k];
                  float s = (float) (n[0] * L.x + n[1] * L.y + n[2] * L.z);
                  for (int c = 0; c < 3; c++)
                    r.rgb[(k * 3 + c) * W + x] = a[c] * s;
                  r.lum[k * W + x] = (0.2126f * a[0] + 0.7152f * a[1] + 0.0722f * a[2]) * s;
                  r.used[k * W + x] = 1;
                }
            }
          float normal[3 * W], albedo[3 * W];
          fct_ps_stats_t st;
          memset (&st, 0, sizeof st);
          fct_ps_row_t in = { .n = W, .stride = W, .lum = r.lum, .rgb = r.rgb, .used = r.used };
          fct_ps_out_t out = { .normal = normal, .albedo = albedo };
          fct_ps_fit_row (ps, &in, &out, &st, scratch);
          CHECK (st.failed == 0);
          for (int x = 0; x < W; x++)
            {
              double e = angle (normal + 3 * x, r.tn + 3 * x);
              worst = e > worst ? e : worst;
              for (int c = 0; c < 3; c++)
                {
                  double ae = fabs (albedo[3 * x + c] - r.ta[3 * x + c]);
                  aworst = ae > aworst ? ae : aworst;
                }
            }
        }
      CHECK_MSG (worst < 0.01, "method %d: worst angle %g deg", m, worst);
      /* Albedo to 1e-4 absolute: float rounding of sums of 45 terms. */
      CHECK_MSG (aworst < 1e-4, "method %d: worst albedo error %g", m, aworst);
      fct_ps_destroy (&ps);
    }
}


/* A pixel that cannot be fitted keeps nothing: every one of its `used`
 * flags is cleared, whichever way it failed and wherever it sits (inside a
 * full block or in the partial one), its normal is (0,0,1), and the other
 * pixels' flags and normals are those of the same row without the failed
 * pixels (pixels are independent).  Failures: all samples 0 (b = 0), all
 * samples saturated (no sample for the first fit), and a pixel that fits
 * but keeps 2 samples (4 usable lights of the 55-degree tier, one at half
 * its value: the final pass keeps fewer than 3) — the one failure whose
 * flags the final pass would otherwise leave set.  Every version. */
/* The kernel for one instruction set with the default parameters: false
 * (and *ps NULL) when this CPU lacks it, which only a version above the
 * baseline may do. */
static bool
ps_for_isa (int isa, fct_ps_t **ps)
{
  fct_err_t err;
  fct_err_clear (&err);
  *ps = NULL;
  if (fct_ps_new_isa (K, lights, (fct_ps_isa_t) isa, ps, &err) == 0)
    return true;
  CHECK_MSG (err.code == FCT_EINVAL && isa != FCT_PS_ISA_BASE, "kernel version %d: %s", isa,
             err.msg);
  return false;
}

static void
test_failed_keep_nothing (void)
{
  static row_t r, r0;
  static uint8_t uref[K * W];
  const size_t n = W - 5; /* a partial last block */
  const size_t dead[] = { 3, 17, 40, n - 1 }, satd[] = { 21, n - 3 }, few = 50;
  float nref[3 * W], nout[3 * W];
  make_row (&r0, 30, SHADOWS | HIGHLIGHTS, lights);
  for (int isa = FCT_PS_ISA_BASE; isa <= FCT_PS_ISA_V4; isa++)
    {
      fct_ps_t *ps = NULL;
      if (!ps_for_isa (isa, &ps))
        continue;
      /* Reference: the intact row. */
      r = r0;
      fct_ps_stats_t st;
      memset (&st, 0, sizeof st);
      fct_ps_row_t in = { .n = n, .stride = W, .lum = r.lum, .rgb = r.rgb, .used = r.used };
      fct_ps_out_t out = { .normal = nref };
      fct_ps_fit_row (ps, &in, &out, &st, scratch);
      CHECK (st.failed == 0);
      memcpy (uref, r.used, sizeof uref);
      /* The same row with the failing pixels. */
      r = r0;
      for (size_t k = 0; k < K; k++)
        {
          for (size_t i = 0; i < sizeof dead / sizeof dead[0]; i++)
            {
              r.lum[k * W + dead[i]] = 0.f;
              for (int c = 0; c < 3; c++)
                r.rgb[(k * 3 + c) * W + dead[i]] = 0.f;
            }
          for (size_t i = 0; i < sizeof satd / sizeof satd[0]; i++)
            r.used[k * W + satd[i]] = 0;
          const double nx = 0.2, ny = 0.1, nz = sqrt (1 - nx * nx - ny * ny);
          double sh = nx * lights[k].x + ny * lights[k].y + nz * lights[k].z;
          sh = sh > 0 ? sh : 0;
          if (k == 45)
            sh *= 0.5;
          r.lum[k * W + few] = (float) (0.5 * sh);
          for (int c = 0; c < 3; c++)
            r.rgb[(k * 3 + c) * W + few] = (float) (0.5 * sh);
          r.used[k * W + few] = k == 45 || k == 47 || k == 49 || k == 51;
        }
      memset (&st, 0, sizeof st);
      out.normal = nout;
      fct_ps_fit_row (ps, &in, &out, &st, scratch);
      fct_ps_destroy (&ps);
      CHECK_MSG (st.failed == 7, "isa %d: %llu pixels failed, expected 7", isa,
                 (unsigned long long) st.failed);
      for (size_t x = 0; x < n; x++)
        {
          bool bad = x == few;
          for (size_t i = 0; i < sizeof dead / sizeof dead[0]; i++)
            bad = bad || x == dead[i];
          for (size_t i = 0; i < sizeof satd / sizeof satd[0]; i++)
            bad = bad || x == satd[i];
          size_t kept = 0, same = 0;
          for (size_t k = 0; k < K; k++)
            {
              kept += r.used[k * W + x];
              same += r.used[k * W + x] == uref[k * W + x];
            }
          if (bad)
            {
              CHECK_MSG (kept == 0, "isa %d, failed pixel %zu keeps %zu samples", isa, x, kept);
              CHECK (nout[3 * x] == 0.f && nout[3 * x + 1] == 0.f && nout[3 * x + 2] == 1.f);
            }
          else
            {
              CHECK_MSG (same == K, "isa %d, pixel %zu: %zu flags differ from the intact row", isa,
                         x, K - same);
              CHECK (memcmp (nout + 3 * x, nref + 3 * x, 3 * sizeof (float)) == 0);
            }
        }
    }
}

/* The kernel's versions (baseline, AVX2, AVX-512) compute the same float
 * operations in the same order: every product, the kept mask and the
 * statistics must be identical (no tolerance), for far and per-pixel
 * lights, on rows whose length is not a multiple of the 16-pixel block.
 * A version this CPU lacks is skipped (fct_ps_new refuses it). */
static void
test_isa_identical (void)
{
  static row_t r;
  static uint8_t used0[K * W];
  const size_t n = W - 5; /* 91 pixels: five full blocks and a partial one */
  float ref[6][3 * W], got[6][3 * W];
  static uint8_t uref[K * W];
  for (int pp = 0; pp < 2; pp++)
    for (int y = 10; y < H; y += 17)
      {
        make_row (&r, y, SHADOWS | HIGHLIGHTS, lights);
        memcpy (used0, r.used, sizeof used0);
        fct_ps_stats_t sref;
        int ran = 0;
        for (int isa = FCT_PS_ISA_BASE; isa <= FCT_PS_ISA_V4; isa++)
          {
            fct_ps_t *ps = NULL;
            if (!ps_for_isa (isa, &ps))
              continue;
            float(*o)[3 * W] = isa == FCT_PS_ISA_BASE ? ref : got;
            for (int j = 0; j < 6; j++)
              for (int i = 0; i < 3 * W; i++)
                o[j][i] = -7.f; /* past n must stay untouched */
            memcpy (r.used, used0, sizeof used0);
            fct_ps_stats_t st;
            memset (&st, 0, sizeof st);
            fct_ps_row_t in = { .n = n, .stride = W, .lum = r.lum, .rgb = r.rgb,
                                .dirs = pp ? r.dirs : NULL, .used = r.used };
            fct_ps_out_t out = { .normal = o[0], .albedo = o[1], .median = o[2],
                                 .spec_res = o[3], .spec_max = o[4], .residual = o[5] };
            fct_ps_fit_row (ps, &in, &out, &st, scratch);
            fct_ps_destroy (&ps);
            ran++;
            if (isa == FCT_PS_ISA_BASE)
              {
                sref = st;
                memcpy (uref, r.used, sizeof uref);
                CHECK (o[0][3 * n] == -7.f && o[3][n] == -7.f);
                continue;
              }
            CHECK_MSG (memcmp (ref, got, sizeof ref) == 0, "isa %d, row %d, per-pixel %d: maps differ",
                       isa, y, pp);
            CHECK_MSG (memcmp (uref, r.used, sizeof uref) == 0, "isa %d: kept masks differ", isa);
            CHECK (st.pixels == sref.pixels && st.shadow == sref.shadow
                   && st.highlight == sref.highlight && st.failed == sref.failed
                   && st.sum_rms == sref.sum_rms
                   && memcmp (st.hist, sref.hist, sizeof st.hist) == 0);
          }
        CHECK (ran >= 1);
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
        /* GCC builds compile the AVX2 version: on such a CPU at least two
         * versions must have run, or nothing was compared. */
        if (__builtin_cpu_supports ("avx2") && __builtin_cpu_supports ("fma"))
          CHECK_MSG (ran >= 2, "only %d kernel version(s) ran: nothing compared", ran);
#endif
      }
}

/* The compact form against the planar one, as the file's opening says. */
static void
test_compact_form (void)
{
  enum { CELL = 24, CELLS = (W + CELL - 1) / CELL, LS = CELLS + 17 };
  static row_t r;
  static uint8_t codes[K * W * 3], used0[K * W], uf[K * W], uc[K * W];
  static float line[K * 3 * LS], rgb[K * 3 * W], lum[K * W];
  float lut[256], gain[K * 3], t[W];
  int32_t cell[W];
  for (int i = 0; i < 256; i++)
    lut[i] = fct_srgb_to_linear (i / 255.f);
  for (int x = 0; x < W; x++)
    {
      cell[x] = x / CELL;
      t[x] = ((float) (x % CELL) + 0.5f) / CELL;
    }
  for (int k = 0; k < K; k++)
    for (int c = 0; c < 3; c++)
      {
        gain[k * 3 + c] = 0.9f + 0.002f * (float) (k + c);
        for (int i = 0; i < LS; i++)
          line[(k * 3 + c) * LS + i] = i <= CELLS ? 1.f + 0.1f * sinf (0.7f * i + k + c) : 0.f;
      }
  for (int vec16 = 0; vec16 < 2; vec16++)
    for (int y = 5; y < H; y += 19)
      {
        make_row (&r, y, SHADOWS | HIGHLIGHTS, lights);
        for (int k = 0; k < K; k++)
          for (int x = 0; x < W; x++)
            for (int c = 0; c < 3; c++)
              {
                float v = r.rgb[(k * 3 + c) * W + x];
                codes[((size_t) k * W + x) * 3 + c]
                  = (uint8_t) lrintf (255.f * fct_linear_to_srgb (v < 0 ? 0 : (v > 1 ? 1 : v)));
              }
        /* a strip of one row: rows = 1, so the line of (k, c) is line + (k * 3 + c) * LS */
        fct_strip_codes_t cx = { .codes = codes, .lut = lut, .gain = gain, .line = line,
                                 .line_stride = LS, .cells = CELLS, .cell = cell, .t = t,
                                 .vec16 = vec16 };
        fct_strip_t st = { .width = W, .height = 1, .y0 = 0, .rows = 1, .lights = K, .codes = &cx };
        for (int k = 0; k < K; k++)
          {
            float *R = rgb + (k * 3) * W, *G = R + W, *B = G + W;
            fct_strip_rgb (&st, (size_t) k, 0, 0, W, R, G, B);
            for (int x = 0; x < W; x++)
              {
                const uint8_t *q = codes + ((size_t) k * W + x) * 3;
                lum[k * W + x] = 0.2126f * R[x] + 0.7152f * G[x] + 0.0722f * B[x];
                used0[k * W + x] = q[0] != 255 && q[1] != 255 && q[2] != 255;
              }
          }
        size_t sat = 0;
        for (size_t i = 0; i < sizeof used0; i++)
          sat += !used0[i];
        CHECK (sat > 0); /* the highlight saturates: the flags are tested */
        const size_t lens[] = { W, W - 5, 11 };
        for (int li = 0; li < 3; li++)
          for (int isa = FCT_PS_ISA_BASE; isa <= FCT_PS_ISA_V4_GATHER; isa++)
            {
              fct_ps_t *ps = NULL;
              if (!ps_for_isa (isa, &ps))
                continue;
              const size_t n = lens[li];
              float of[6][3 * W], oc[6][3 * W];
              fct_ps_stats_t sf, sc;
              memset (&sf, 0, sizeof sf);
              memset (&sc, 0, sizeof sc);
              memset (of, 0, sizeof of);
              memset (oc, 0, sizeof oc);
              memcpy (uf, used0, sizeof uf);
              memcpy (uc, used0, sizeof uc);
              fct_ps_row_t rf = { .n = n, .stride = W, .lum = lum, .rgb = rgb, .used = uf };
              fct_ps_row_t rc = { .n = n, .stride = W, .used = uc, .codes = codes, .line = line,
                                  .line_kstride = LS, .cx = &cx };
              fct_ps_out_t of_ = { of[0], of[1], of[2], of[3], of[4], of[5] };
              fct_ps_out_t oc_ = { oc[0], oc[1], oc[2], oc[3], oc[4], oc[5] };
              fct_ps_fit_row (ps, &rf, &of_, &sf, scratch);
              fct_ps_fit_row (ps, &rc, &oc_, &sc, scratch);
              fct_ps_destroy (&ps);
              CHECK_MSG (memcmp (of, oc, sizeof of) == 0 && memcmp (uf, uc, sizeof uf) == 0,
                         "compact form, isa %d, row %d, %zu pixels, vec16 %d: outputs differ", isa,
                         y, n, vec16);
              CHECK (sf.shadow == sc.shadow && sf.highlight == sc.highlight
                     && sf.saturated == sc.saturated && sf.failed == sc.failed
                     && sf.sum_rms == sc.sum_rms && memcmp (sf.hist, sc.hist, sizeof sf.hist) == 0);
            }
      }
}

static int
cmp_float (const void *a, const void *b)
{
  float x = *(const float *) a, y = *(const float *) b;
  return x < y ? -1 : x > y;
}

/* The median projection against a sort: the lower median m* (the 45th of
 * 90 samples) <= median <= m* + mean / 512 per channel, the documented
 * precision (10 bisection steps on [0, 2 mean]); 1e-6 of slack for the
 * float rounding of the mean. */
static void
test_median (void)
{
  static row_t r;
  fct_ps_params_t p;
  fct_ps_params_default (&p);
  fct_ps_t *ps = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_ps_new (K, lights, &p, &ps, &err) == 0);
  double worst = 0;
  for (int y = 0; y < H; y += 9)
    {
      make_row (&r, y, SHADOWS | HIGHLIGHTS, lights);
      float med[3 * W];
      fct_ps_stats_t st;
      memset (&st, 0, sizeof st);
      fct_ps_row_t in = { .n = W, .stride = W, .lum = r.lum, .rgb = r.rgb, .used = r.used };
      fct_ps_out_t out = { .median = med };
      fct_ps_fit_row (ps, &in, &out, &st, scratch);
      for (int x = 0; x < W; x++)
        for (int c = 0; c < 3; c++)
          {
            float v[K];
            double mean = 0;
            for (int k = 0; k < K; k++)
              mean += v[k] = r.rgb[(k * 3 + c) * W + x];
            mean /= K;
            qsort (v, K, sizeof *v, cmp_float);
            double exact = v[(K + 1) / 2 - 1], m = med[3 * x + c];
            CHECK_MSG (m >= exact - 1e-6 && m <= exact + mean / 512 + 1e-6,
                       "x %d c %d: median %g, sorted %g, mean %g", x, c, m, exact, mean);
            double e = mean > 0 ? (m - exact) / mean : 0;
            worst = e > worst ? e : worst;
          }
    }
  fprintf (stderr, "median: worst (median - sorted) / mean %.2e (bound %.2e)\n", worst, 1.0 / 512);
  fct_ps_destroy (&ps);
}

/* Many lights: the selections count in bytes per group of 4 lights, and
 * the AVX-512 version counts whole selections in bytes only up to 255
 * lights; beyond, the counts are summed in 32 bits, by chunks of 255 groups
 * past 1020 lights.  For 300 and 1100 lights on a spiral over the
 * hemisphere, a row of 37 pixels (two full blocks of 16 and a partial one)
 * of a tilted Lambertian surface with a cast shadow over a quarter of the
 * lights and a saturated highlight: every version gives the same maps and
 * flags as the baseline (no tolerance), the normals are the truth within
 * 0.05 deg (the shadowed and highlighted samples are rejected; the noise-
 * free fit is exact up to float rounding, ~1e-4 deg, and the gate's edge),
 * and the median is the sorted one within mean / 512. */
static void
test_many_lights (void)
{
  enum { NW = 37 };
  static const size_t counts[2] = { 300, 1100 };
  for (int t = 0; t < 2; t++)
    {
      const size_t nk = counts[t];
      fct_vec3_t *L = malloc (nk * sizeof *L);
      float *lum = malloc (nk * NW * sizeof (float)), *rgb = malloc (3 * nk * NW * sizeof (float));
      uint8_t *used = malloc (nk * NW), *used0 = malloc (nk * NW), *uref = malloc (nk * NW);
      float *scr = malloc (nk * FCT_PS_CHUNK * sizeof (float)), *sorted = malloc (nk * sizeof (float));
      REQUIRE (L && lum && rgb && used && used0 && uref && scr && sorted);
      for (size_t k = 0; k < nk; k++)
        {
          /* elevations 10-85 deg, golden-angle azimuths */
          double el = (10 + 75 * (k + 0.5) / nk) * M_PI / 180, az = 2.399963 * k;
          L[k] = fct_vec3 (cos (el) * cos (az), cos (el) * sin (az), sin (el));
        }
      for (size_t x = 0; x < NW; x++)
        {
          double nx = 0.3 * sin (0.2 * x), ny = 0.2 * cos (0.3 * x), nz = sqrt (1 - nx * nx - ny * ny);
          double a[3] = { 0.3 + 0.01 * x, 0.5, 0.4 };
          for (size_t k = 0; k < nk; k++)
            {
              double s = nx * L[k].x + ny * L[k].y + nz * L[k].z;
              s = s > 0 ? s : 0;
              if (k % 4 == 1 && x % 3 == 0)
                s *= 0.2; /* cast shadow */
              const bool hl = k % 17 == 5 && x % 2 == 0; /* saturated highlight */
              float v[3];
              for (int c = 0; c < 3; c++)
                {
                  v[c] = hl ? 1.f : (float) (a[c] * s);
                  rgb[(k * 3 + c) * NW + x] = v[c];
                }
              lum[k * NW + x] = 0.2126f * v[0] + 0.7152f * v[1] + 0.0722f * v[2];
              used0[k * NW + x] = !hl;
            }
        }
      float ref[6][3 * NW], got[6][3 * NW];
      for (int isa = FCT_PS_ISA_BASE; isa <= FCT_PS_ISA_V4; isa++)
        {
          fct_ps_t *ps = NULL;
          fct_err_t err;
          fct_err_clear (&err);
          if (fct_ps_new_isa (nk, L, (fct_ps_isa_t) isa, &ps, &err) != 0)
            {
              CHECK_MSG (isa != FCT_PS_ISA_BASE, "%zu lights: %s", nk, err.msg);
              continue;
            }
          float(*o)[3 * NW] = isa == FCT_PS_ISA_BASE ? ref : got;
          memcpy (used, used0, nk * NW);
          fct_ps_stats_t st;
          memset (&st, 0, sizeof st);
          fct_ps_row_t in = { .n = NW, .stride = NW, .lum = lum, .rgb = rgb, .used = used };
          fct_ps_out_t out = { .normal = o[0], .albedo = o[1], .median = o[2],
                               .spec_res = o[3], .spec_max = o[4], .residual = o[5] };
          fct_ps_fit_row (ps, &in, &out, &st, scr);
          fct_ps_destroy (&ps);
          CHECK_MSG (st.failed == 0, "%zu lights, isa %d: %llu pixels failed", nk, isa,
                     (unsigned long long) st.failed);
          if (isa == FCT_PS_ISA_BASE)
            {
              memcpy (uref, used, nk * NW);
              for (size_t x = 0; x < NW; x++)
                {
                  double nx = 0.3 * sin (0.2 * x), ny = 0.2 * cos (0.3 * x);
                  double nz = sqrt (1 - nx * nx - ny * ny);
                  double dot = nx * o[0][3 * x] + ny * o[0][3 * x + 1] + nz * o[0][3 * x + 2];
                  double ang = acos (dot > 1 ? 1 : dot) * 180 / M_PI;
                  CHECK_MSG (ang < 0.05, "%zu lights, pixel %zu: normal %.4f deg off", nk, x, ang);
                  for (int c = 0; c < 3; c++)
                    {
                      double mean = 0;
                      for (size_t k = 0; k < nk; k++)
                        {
                          sorted[k] = rgb[(k * 3 + c) * NW + x];
                          mean += sorted[k];
                        }
                      mean /= (double) nk;
                      qsort (sorted, nk, sizeof (float), cmp_float);
                      const double exact = sorted[(nk + 1) / 2 - 1], m = o[2][3 * x + c];
                      CHECK_MSG (m >= exact - 1e-6 && m <= exact + mean / 512 + 1e-6,
                                 "%zu lights, x %zu c %d: median %g, sorted %g", nk, x, c, m, exact);
                    }
                }
              continue;
            }
          CHECK_MSG (memcmp (ref, got, sizeof ref) == 0, "%zu lights, isa %d: maps differ", nk, isa);
          CHECK_MSG (memcmp (uref, used, nk * NW) == 0, "%zu lights, isa %d: kept flags differ", nk,
                     isa);
        }
      free (L), free (lum), free (rgb), free (used), free (used0), free (uref), free (scr);
      free (sorted);
    }
}

/* The published specular's sRGB encoding is computed lane-wise in float
 * (normals_kernel.h, srgb_enc): on pixels whose brightest sample sweeps
 * 0.5 .. 1.1 (linear; default black point 0.8 sRGB = 0.604 linear), every
 * version's spec_max is clamp((fct_linear_to_srgb (min (y, 1)) - 0.8) /
 * 0.2) within 2e-6 (the encoding within 4e-7 of the double pow, divided
 * by 1 - 0.8), 0 below the black point, 1 from y = 1. */
static void
test_spec_max (void)
{
  enum { NW = 200 };
  static float lum[K * NW], rgb[3 * K * NW], smax[NW];
  static uint8_t used[K * NW];
  for (int x = 0; x < NW; x++)
    {
      const float y = 0.5f + 0.6f * (float) x / (NW - 1);
      for (int k = 0; k < K; k++)
        {
          /* the brightest sample y, the others below it */
          const float v = k == 7 ? y : y * (0.2f + 0.7f * (float) k / K);
          lum[k * NW + x] = v;
          for (int c = 0; c < 3; c++)
            rgb[(k * 3 + c) * NW + x] = v;
          used[k * NW + x] = 1;
        }
    }
  double worst = 0;
  for (int isa = FCT_PS_ISA_BASE; isa <= FCT_PS_ISA_V4; isa++)
    {
      fct_ps_t *ps = NULL;
      if (!ps_for_isa (isa, &ps))
        continue;
      fct_ps_stats_t st;
      memset (&st, 0, sizeof st);
      fct_ps_row_t in = { .n = NW, .stride = NW, .lum = lum, .rgb = rgb, .used = used };
      fct_ps_out_t out = { .spec_max = smax };
      fct_ps_fit_row (ps, &in, &out, &st, scratch);
      fct_ps_destroy (&ps);
      for (int x = 0; x < NW; x++)
        {
          const float y = lum[7 * NW + x], m = y > 1.f ? 1.f : y;
          double g = (fct_linear_to_srgb (m) - 0.8) / 0.2;
          g = m > fct_srgb_to_linear (0.8f) ? (g < 0 ? 0 : (g > 1 ? 1 : g)) : 0;
          const double d = fabs (smax[x] - g);
          worst = d > worst ? d : worst;
          CHECK_MSG (d <= 2e-6, "isa %d, y %.6f: spec_max %.8f, expected %.8f", isa, y, smax[x], g);
        }
    }
  fprintf (stderr, "spec_max: worst difference to the double pow %.2e (bound 2e-6)\n", worst);
}

int
main (void)
{
  make_lights ();
  test_many_lights ();
  test_spec_max ();
  test_errors ();
  test_exact_when_all_lit ();
  test_isa_identical ();
  test_compact_form ();
  test_failed_keep_nothing ();
  test_median ();

  /* Clean sphere with attached shadows: the robust fit gates the unlit
   * samples and is exact up to the gate's edge.  Bound: mean 0.05 deg,
   * max 0.5 deg (float rounding is ~1e-4 deg; the margin covers pixels
   * where a sample sits just above the cos_min gate). */
  result_t rc = run_scene (FCT_FIT_ROBUST, CLEAN, false);
  fprintf (stderr, "clean robust: mean %.4f p95 %.4f max %.4f deg, albedo %.4f%%\n", rc.mean,
           rc.p95, rc.max, 100 * rc.albedo_mean_rel);
  CHECK (rc.mean < 0.05);
  CHECK (rc.max < 0.5);
  CHECK (rc.albedo_mean_rel < 0.002); /* 0.2 %: same reasoning */
  CHECK (rc.st.failed == 0);

  /* LSQ on the same data is biased by the clamped (attached-shadow)
   * samples on the tilted part of the sphere: it must be clearly worse. */
  result_t lc = run_scene (FCT_FIT_LSQ, CLEAN, false);
  fprintf (stderr, "clean lsq: mean %.4f p95 %.4f max %.4f deg\n", lc.mean, lc.p95, lc.max);
  CHECK (lc.mean > 5 * rc.mean);

  /* Shadows and highlights: robust must beat LSQ by a wide margin and stay
   * within 0.5 deg mean / 1.5 deg p95 (measured 0.19 / 0.28; the outliers
   * are cast shadows at 10 % on up to 12 of the 30 grazing lights and a
   * Blinn-Phong lobe that saturates near the mirror direction; what is left
   * comes from the lobe's low tail, which no outlier test can separate from
   * shading, so the bound is loose by 2.5-5x, not tight). */
  result_t rs = run_scene (FCT_FIT_ROBUST, SHADOWS | HIGHLIGHTS, false);
  result_t ls = run_scene (FCT_FIT_LSQ, SHADOWS | HIGHLIGHTS, false);
  fprintf (stderr, "outliers robust: mean %.3f p95 %.3f deg albedo %.2f%% | lsq mean %.3f p95 %.3f deg albedo %.2f%%\n",
           rs.mean, rs.p95, 100 * rs.albedo_mean_rel, ls.mean, ls.p95, 100 * ls.albedo_mean_rel);
  CHECK (rs.mean < 0.5);
  CHECK (rs.p95 < 1.5);
  CHECK (ls.mean > 5 * rs.mean);
  CHECK (rs.albedo_mean_rel < ls.albedo_mean_rel);
  CHECK (rs.st.highlight > 0 && rs.st.shadow > 0 && rs.st.saturated > 0);
  CHECK (rs.st.highlight < rs.st.samples / 4);

  /* Per-pixel directions equal to the far ones: the same answer (the two
   * kernels differ only in where l comes from; 1e-3 deg allows for FMA
   * contraction differences). */
  result_t rp = run_scene (FCT_FIT_ROBUST, SHADOWS | HIGHLIGHTS, true);
  CHECK_NEAR (rp.mean, rs.mean, 1e-3);
  return fct_check_done ();
}
