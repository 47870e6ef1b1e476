/* rti_kernels.c: the four inner loops of the RTI fit (rti_fit_internal.h)
 * in portable C and AVX2 + FMA + F16C (x86-64-v3) versions, and AVX-512
 * ones for the accumulation and the solve, picked once per fit by
 * fct_rti_kernels_pick from what the CPU reports.
 *
 *   accumulate  B = A' I over the K lights for the pixels of a tile: the
 *               bulk of the fit (~4 000 multiply-adds per pixel for HSH3 +
 *               PTM with 90 lights).  AVX2: 16 pixels (two vectors) by 5
 *               terms in 10 accumulators, one pass over the lights per
 *               group of 5 terms (the weights are padded with zero columns
 *               to a multiple of 5, f->A5); the tile's samples (90 cache
 *               lines per channel) stay in L1 between the passes.
 *               AVX-512 (where the CPU has F, BW and VL): 16 pixels by all
 *               terms in one pass, the same bits as AVX2.  The
 *               portable version: 4 pixels by all terms (SSE width).
 *   solve       a tile's coefficients from B with the shared inverses (and
 *               LRGB's normalisation): one body compiled three times (see
 *               solve_body); AVX2 and AVX-512 give the same bits.
 *   store       a tile's planes to half floats plus the running min/max of
 *               what is stored.  F16C converts 8 values per instruction;
 *               both versions round to nearest even, so they store the same
 *               bits for the same input.
 *   quantise    halves of one plane to the format's bytes with the same
 *               float arithmetic as fct_rti_quantise (rtibasis.h):
 *               (v - bias) * inv rounded to nearest even, clamped 0..255,
 *               NaN to 0.  Both versions give the same bytes.
 * The accumulations differ only by rounding (FMA, order of the sums): a
 * few units in the last place of float, far below the half store's 2^-12.
 *
 * Why run-time dispatch and not target_clones: the sanitizer runtimes
 * cannot run an ifunc resolver at start-up (see normals.c); a call through
 * a pointer chosen after main has started works in every build.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "facture/cpu.h"
#include "rti_fit_internal.h"

#if defined(__x86_64__) && defined(__GNUC__)
#define RTI_X86 1
#include <immintrin.h>
#define AVX2 __attribute__ ((target ("avx2,fma,f16c")))
#define AVX512 __attribute__ ((target ("avx512f,avx512bw,avx512vl,avx2,fma,f16c")))
#else
#define RTI_X86 0
#endif

/* --- portable versions --- */

/* --- the tile solve (all versions) ---
 *
 * The far-light, unmasked fit of a tile from B: the products with the
 * shared inverses and the LRGB normalisation, over all TILE_X lanes
 * (fixed trip counts, so that the compiler vectorises them; lanes past the
 * tile's width hold stale but finite values and are never stored), into
 * the records R [rec][TILE_X].  Same results as pixel_outputs (rti_fit.c)
 * up to float rounding (the inverses are float).  One body, inlined into
 * a portable, an AVX2 + FMA and an AVX-512 function, so that the compiler
 * vectorises it for each (the portable build is SSE2: 4 floats, 2 doubles
 * a vector).  The AVX2 and AVX-512 versions do the same operations per
 * lane (elementwise loops, no reductions across lanes, FMA in both). */
/* HSH2 from the HSH3 system's leading block, when HSH2 is written while
 * the HSH3 system is fitted (for the leave-one-out); not at all else */
static inline bool
solve_h2 (const fct_rti_fit_t *f)
{
  bool h2 = false;
  for (int o = 0; o < f->nout; o++)
    h2 |= f->out_basis[o] == FCT_RTI_HSH2;
  return h2 && f->need_hsh && f->Th == 9;
}

/* The products with the inverses: C[c][t] = sum_j inv[t][j] B[c][j] per
 * lane, each product rounded and then added, j in increasing order, from
 * 0 (the order every version keeps: the same bits). */
static inline __attribute__ ((always_inline)) void
solve_products (const fct_rti_fit_t *f, const float *restrict B, float C[3][MAX_T][TILE_X],
                float C2[3][4][TILE_X], bool h2)
{
  const int Th = f->Th, oh = f->off_h;
  for (int c = 0; c < 3; c++)
    {
      const float *Bc = B + (size_t)c * MAX_T * TILE_X;
      if (f->need_ptm)
        for (int i = 0; i < PTM_T; i++)
          {
            float *o = C[c][i];
            memset (o, 0, sizeof (float) * TILE_X);
            for (int j = 0; j < PTM_T; j++)
              {
                float a = f->Pinv[i * PTM_T + j];
                const float *b = Bc + (size_t)j * TILE_X;
                for (size_t x = 0; x < TILE_X; x++)
                  o[x] += a * b[x];
              }
          }
      if (f->need_hsh)
        for (int i = 0; i < Th; i++)
          {
            float *o = C[c][oh + i];
            memset (o, 0, sizeof (float) * TILE_X);
            for (int j = 0; j < Th; j++)
              {
                float a = f->Hinv[i * Th + j];
                const float *b = Bc + (size_t)(oh + j) * TILE_X;
                for (size_t x = 0; x < TILE_X; x++)
                  o[x] += a * b[x];
              }
          }
      if (h2)
        for (int i = 0; i < 4; i++)
          {
            float *o = C2[c][i];
            memset (o, 0, sizeof (float) * TILE_X);
            for (int j = 0; j < 4; j++)
              {
                float a = f->Hinv2[i * 4 + j];
                const float *b = Bc + (size_t)(oh + j) * TILE_X;
                for (size_t x = 0; x < TILE_X; x++)
                  o[x] += a * b[x];
              }
          }
    }
}

/* The records from the products (and B, for LRGB's albedo). */
static inline __attribute__ ((always_inline)) void
solve_outputs (const fct_rti_fit_t *f, const float *restrict B, float C[3][MAX_T][TILE_X],
               float C2[3][4][TILE_X], bool h2, float *restrict R)
{
  const int oh = f->off_h;
  for (int o = 0; o < f->nout; o++)
    {
      float *r = R + (size_t)f->out_off[o] * TILE_X;
      switch (f->out_basis[o])
        {
        case FCT_RTI_HSH3:
          for (int c = 0; c < 3; c++)
            for (int t = 0; t < 9; t++)
              memcpy (r + (size_t)(c * 9 + t) * TILE_X, C[c][oh + t], sizeof C[c][0]);
          break;
        case FCT_RTI_HSH2:
          for (int c = 0; c < 3; c++)
            for (int t = 0; t < 4; t++)
              memcpy (r + (size_t)(c * 4 + t) * TILE_X, h2 ? C2[c][t] : C[c][oh + t],
                      sizeof C[c][0]);
          break;
        case FCT_RTI_PTM_RGB:
          for (int c = 0; c < 3; c++)
            for (int i = 0; i < PTM_T; i++)
              memcpy (r + (size_t)(c * 6 + i) * TILE_X, C[c][i], sizeof C[c][0]);
          break;
        case FCT_RTI_PTM_LRGB:
          {
            /* in double, as pixel_outputs: a = mean of the channel fits,
             * rho_c = <a, B_c> / <a, mean B>, rescaled so max rho is 1 */
            double den[TILE_X] = { 0 }, num[3][TILE_X] = { { 0 } }, m[TILE_X];
            for (int i = 0; i < PTM_T; i++)
              for (size_t x = 0; x < TILE_X; x++)
                {
                  double b0 = B[(size_t)i * TILE_X + x];
                  double b1 = B[((size_t)MAX_T + (size_t)i) * TILE_X + x];
                  double b2 = B[((size_t)2 * MAX_T + (size_t)i) * TILE_X + x];
                  double a = ((double)C[0][i][x] + C[1][i][x] + C[2][i][x]) / 3;
                  den[x] += a * ((b0 + b1 + b2) / 3);
                  num[0][x] += a * b0, num[1][x] += a * b1, num[2][x] += a * b2;
                }
            for (size_t x = 0; x < TILE_X; x++)
              {
                double mx = 0;
                for (int c = 0; c < 3; c++)
                  {
                    double rho = den[x] > 1e-30 && num[c][x] > 0 ? num[c][x] / den[x] : 0;
                    num[c][x] = rho;
                    mx = rho > mx ? rho : mx;
                  }
                m[x] = mx;
              }
            for (int i = 0; i < PTM_T; i++)
              for (size_t x = 0; x < TILE_X; x++)
                {
                  double a = ((double)C[0][i][x] + C[1][i][x] + C[2][i][x]) / 3;
                  r[(size_t)i * TILE_X + x] = m[x] > 0 ? (float)(a * m[x]) : 0.0f;
                }
            for (int c = 0; c < 3; c++)
              for (size_t x = 0; x < TILE_X; x++)
                r[(size_t)(6 + c) * TILE_X + x] = m[x] > 0 ? (float)(num[c][x] / m[x]) : 0.0f;
          }
          break;
        }
    }
}

static inline __attribute__ ((always_inline)) void
solve_body (const fct_rti_fit_t *f, const float *restrict B, float *restrict R)
{
  float C[3][MAX_T][TILE_X], C2[3][4][TILE_X];
  const bool h2 = solve_h2 (f);
  solve_products (f, B, C, C2, h2);
  solve_outputs (f, B, C, C2, h2, R);
}

static void
solve_generic (const fct_rti_fit_t *f, const float *B, float *R)
{
  solve_body (f, B, R);
}


typedef float v4sf __attribute__ ((vector_size (16)));

static inline __attribute__ ((always_inline)) void
acc_kernel (const int T, const float *restrict A, size_t K, const float *I0, size_t kstride,
            const uint8_t *u0, size_t ustride, size_t nx, float *restrict B)
{
  size_t x = 0;
  for (; x + 4 <= nx; x += 4)
    {
      v4sf acc[MAX_T];
      for (int t = 0; t < T; t++)
        acc[t] = (v4sf){ 0, 0, 0, 0 };
      for (size_t k = 0; k < K; k++)
        {
          v4sf v;
          const float *pk = I0 + k * kstride + x;
          __builtin_prefetch (pk + 16);
          memcpy (&v, pk, sizeof v);
          if (u0)
            {
              const uint8_t *u = u0 + k * ustride + x;
              v4sf m = { u[0] ? 1.0f : 0.0f, u[1] ? 1.0f : 0.0f, u[2] ? 1.0f : 0.0f,
                         u[3] ? 1.0f : 0.0f };
              v *= m;
            }
          const float *a = A + k * (size_t)T;
          for (int t = 0; t < T; t++)
            acc[t] += a[t] * v;
        }
      for (int t = 0; t < T; t++)
        memcpy (B + (size_t)t * TILE_X + x, &acc[t], sizeof acc[t]);
    }
  for (; x < nx; x++) /* the tail, one pixel at a time */
    {
      float acc[MAX_T] = { 0 };
      for (size_t k = 0; k < K; k++)
        {
          float v = I0[k * kstride + x];
          if (u0 && !u0[k * ustride + x])
            continue;
          for (int t = 0; t < T; t++)
            acc[t] += A[k * (size_t)T + (size_t)t] * v;
        }
      for (int t = 0; t < T; t++)
        B[(size_t)t * TILE_X + x] = acc[t];
    }
}

static void
acc_generic (const fct_rti_fit_t *f, const float *I0, size_t kstride, const uint8_t *u0,
             size_t ustride, size_t nx, float *B)
{
  switch (f->Tall)
    {
#define ACC_CASE(T)                                                                                \
  case T:                                                                                          \
    if (u0)                                                                                        \
      acc_kernel (T, f->A, f->K, I0, kstride, u0, ustride, nx, B);                                 \
    else                                                                                           \
      acc_kernel (T, f->A, f->K, I0, kstride, NULL, ustride, nx, B);                               \
    break;
      ACC_CASE (4)
      ACC_CASE (6)
      ACC_CASE (9)
      ACC_CASE (10)
      ACC_CASE (15)
#undef ACC_CASE
    default:
      acc_kernel (f->Tall, f->A, f->K, I0, kstride, u0, ustride, nx, B);
    }
}

/* A range end of 0 as +0: which signed zero a minimum keeps depends on
 * the order the lanes are folded in, which differs between the versions;
 * the quantised bytes do not depend on it, the header's printed bias
 * would. */
static inline float
range_zero (float v)
{
  return v == 0 ? 0.0f : v;
}

static inline float
clamp_half (float v)
{
  return v > HALF_CLAMP ? HALF_CLAMP : (v < -HALF_CLAMP ? -HALF_CLAMP : v);
}

static void
store_generic (const float *R, int rec, size_t nx, uint16_t *dst, float *lo, float *hi)
{
  for (int p = 0; p < rec; p++)
    {
      const float *r = R + (size_t)p * TILE_X;
      uint16_t *d = dst + (size_t)p * nx;
      float l = lo[p], h = hi[p];
      for (size_t i = 0; i < nx; i++)
        {
          d[i] = f2h (clamp_half (r[i]));
          float s = h2f (d[i]); /* the ranges follow what is stored */
          l = s < l ? s : l;    /* NaN compares false: skipped */
          h = s > h ? s : h;
        }
      lo[p] = range_zero (l), hi[p] = range_zero (h);
    }
}

static inline uint8_t
quant_byte (float v, float bias, float inv)
{
  float q = (v - bias) * inv;
  return !(q > 0) ? 0 : (q >= 255 ? 255 : (uint8_t)lrintf (q));
}

static void
quant_generic (const uint16_t *src, size_t nx, float bias, float inv, uint8_t *out, size_t P)
{
  for (size_t i = 0; i < nx; i++)
    out[i * P] = quant_byte (h2f (src[i]), bias, inv);
}

/* --- AVX2 + FMA + F16C --- */

#if RTI_X86

/* 16 pixels x 5 terms (G = 5 term groups), see the file comment. */
AVX2 static void
acc_avx2 (const fct_rti_fit_t *f, const float *I0, size_t kstride, const uint8_t *u0,
          size_t ustride, size_t nx, float *B)
{
  const size_t K = f->K, Tp = (size_t)f->Tpad;
  const float *A5 = f->A5;
  size_t x = 0;
  for (; x + 16 <= nx; x += 16)
    for (size_t t0 = 0; t0 < Tp; t0 += 5)
      {
        __m256 a0 = _mm256_setzero_ps (), a1 = a0, a2 = a0, a3 = a0, a4 = a0;
        __m256 b0 = a0, b1 = a0, b2 = a0, b3 = a0, b4 = a0;
        const float *pk = I0 + x;
        const float *ak = A5 + t0;
        const uint8_t *uk = u0 ? u0 + x : NULL;
        for (size_t k = 0; k < K; k++, pk += kstride, ak += Tp)
          {
            if (t0 == 0)
              _mm_prefetch ((const char *)(pk + TILE_X), _MM_HINT_T0); /* the next tile */
            __m256 v0 = _mm256_loadu_ps (pk), v1 = _mm256_loadu_ps (pk + 8);
            if (uk)
              {
                __m128i u = _mm_loadu_si128 ((const __m128i *)uk);
                __m256i m0 = _mm256_cmpgt_epi32 (_mm256_cvtepu8_epi32 (u), _mm256_setzero_si256 ());
                __m256i m1 = _mm256_cmpgt_epi32 (_mm256_cvtepu8_epi32 (_mm_srli_si128 (u, 8)),
                                                 _mm256_setzero_si256 ());
                v0 = _mm256_and_ps (v0, _mm256_castsi256_ps (m0));
                v1 = _mm256_and_ps (v1, _mm256_castsi256_ps (m1));
                uk += ustride;
              }
            __m256 w;
            w = _mm256_broadcast_ss (ak + 0);
            a0 = _mm256_fmadd_ps (w, v0, a0), b0 = _mm256_fmadd_ps (w, v1, b0);
            w = _mm256_broadcast_ss (ak + 1);
            a1 = _mm256_fmadd_ps (w, v0, a1), b1 = _mm256_fmadd_ps (w, v1, b1);
            w = _mm256_broadcast_ss (ak + 2);
            a2 = _mm256_fmadd_ps (w, v0, a2), b2 = _mm256_fmadd_ps (w, v1, b2);
            w = _mm256_broadcast_ss (ak + 3);
            a3 = _mm256_fmadd_ps (w, v0, a3), b3 = _mm256_fmadd_ps (w, v1, b3);
            w = _mm256_broadcast_ss (ak + 4);
            a4 = _mm256_fmadd_ps (w, v0, a4), b4 = _mm256_fmadd_ps (w, v1, b4);
          }
        float *o = B + t0 * TILE_X + x;
        _mm256_storeu_ps (o, a0), _mm256_storeu_ps (o + 8, b0);
        _mm256_storeu_ps (o + TILE_X, a1), _mm256_storeu_ps (o + TILE_X + 8, b1);
        _mm256_storeu_ps (o + 2 * TILE_X, a2), _mm256_storeu_ps (o + 2 * TILE_X + 8, b2);
        _mm256_storeu_ps (o + 3 * TILE_X, a3), _mm256_storeu_ps (o + 3 * TILE_X + 8, b3);
        _mm256_storeu_ps (o + 4 * TILE_X, a4), _mm256_storeu_ps (o + 4 * TILE_X + 8, b4);
      }
  for (; x < nx; x++) /* the tail, one pixel at a time */
    {
      float acc[15] = { 0 };
      for (size_t k = 0; k < K; k++)
        {
          if (u0 && !u0[k * ustride + x])
            continue;
          float v = I0[k * kstride + x];
          for (size_t t = 0; t < Tp; t++)
            acc[t] += A5[k * Tp + t] * v;
        }
      for (size_t t = 0; t < Tp; t++)
        B[t * TILE_X + x] = acc[t];
    }
}

AVX2 static void
store_avx2 (const float *R, int rec, size_t nx, uint16_t *dst, float *lo, float *hi)
{
  const __m256 cmax = _mm256_set1_ps (HALF_CLAMP), cmin = _mm256_set1_ps (-HALF_CLAMP);
  for (int p = 0; p < rec; p++)
    {
      const float *r = R + (size_t)p * TILE_X;
      uint16_t *d = dst + (size_t)p * nx;
      /* min/max (a, b) return b when either is NaN: NaN passes the clamp
       * (as in the portable clamp) and is skipped by the ranges */
      __m256 l = _mm256_set1_ps (lo[p]), h = _mm256_set1_ps (hi[p]);
      size_t i = 0;
      for (; i + 8 <= nx; i += 8)
        {
          __m256 v = _mm256_max_ps (cmin, _mm256_min_ps (cmax, _mm256_loadu_ps (r + i)));
          __m128i hv = _mm256_cvtps_ph (v, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
          _mm_storeu_si128 ((__m128i *)(d + i), hv);
          __m256 s = _mm256_cvtph_ps (hv);
          l = _mm256_min_ps (s, l);
          h = _mm256_max_ps (s, h);
        }
      float lv[8], hv8[8];
      _mm256_storeu_ps (lv, l), _mm256_storeu_ps (hv8, h);
      float lm = lv[0], hm = hv8[0];
      for (int j = 1; j < 8; j++)
        lm = lv[j] < lm ? lv[j] : lm, hm = hv8[j] > hm ? hv8[j] : hm;
      for (; i < nx; i++)
        {
          d[i] = f2h (clamp_half (r[i]));
          float s = h2f (d[i]);
          lm = s < lm ? s : lm;
          hm = s > hm ? s : hm;
        }
      lo[p] = range_zero (lm), hi[p] = range_zero (hm);
    }
}

AVX2 static void
quant_avx2 (const uint16_t *src, size_t nx, float bias, float inv, uint8_t *out, size_t P)
{
  const __m256 vb = _mm256_set1_ps (bias), vi = _mm256_set1_ps (inv);
  const __m256 zero = _mm256_setzero_ps (), top = _mm256_set1_ps (255.0f);
  size_t i = 0;
  for (; i + 8 <= nx; i += 8)
    {
      __m256 v = _mm256_cvtph_ps (_mm_loadu_si128 ((const __m128i *)(src + i)));
      __m256 q = _mm256_mul_ps (_mm256_sub_ps (v, vb), vi);
      q = _mm256_max_ps (q, zero); /* NaN -> 0 (max returns the second operand) */
      q = _mm256_min_ps (q, top);
      __m256i c = _mm256_cvtps_epi32 (q); /* rounds to nearest even, as lrintf */
      int cc[8];
      _mm256_storeu_si256 ((__m256i *)cc, c);
      for (int j = 0; j < 8; j++)
        out[(i + (size_t)j) * P] = (uint8_t)cc[j];
    }
  for (; i < nx; i++)
    out[i * P] = quant_byte (h2f (src[i]), bias, inv);
}

/* AVX-512: 16 pixels (one register) by all T terms in T accumulators, one
 * pass over the lights per 16 pixels: one load of the samples and T
 * multiply-adds with the weight as a broadcast memory operand per light,
 * against two loads, five broadcasts and ten multiply-adds per light and
 * group of five terms (three passes for HSH3 + PTM) in acc_avx2.  A
 * narrow tile's last lanes and the masked samples are zeros of a masked
 * load, so the per-lane sums are those of acc_avx2 (the same multiply-adds
 * in the same order: the same bits).  Measured on this machine's AMD EPYC
 * (full 512-bit datapath), a strip of 64 x 4896 pixels x 90 lights x 3
 * channels, standalone: 32-48 against 17-19 G multiply-adds per second
 * from memory (docs/rti.md). */
static inline __attribute__ ((always_inline)) AVX512 void
acc512_kernel (const int T, const float *restrict A, size_t K, const float *I0, size_t kstride,
               const uint8_t *u0, size_t ustride, size_t nx, float *restrict B)
{
  for (size_t x = 0; x < nx; x += 16)
    {
      const __mmask16 lanes = nx - x >= 16 ? (__mmask16)0xffff : (__mmask16)((1u << (nx - x)) - 1);
      __m512 c[MAX_T];
      for (int t = 0; t < T; t++)
        c[t] = _mm512_setzero_ps ();
      const float *pk = I0 + x, *ak = A;
      const uint8_t *uk = u0 ? u0 + x : NULL;
      for (size_t k = 0; k < K; k++, pk += kstride, ak += T)
        {
          _mm_prefetch ((const char *)(pk + TILE_X), _MM_HINT_T0); /* the next tile */
          __mmask16 m = lanes;
          if (uk)
            {
              __m128i u = _mm_maskz_loadu_epi8 (lanes, uk);
              m = _mm_mask_test_epi8_mask (lanes, u, u);
              uk += ustride;
            }
          __m512 v = _mm512_maskz_loadu_ps (m, pk);
          for (int t = 0; t < T; t++)
            c[t] = _mm512_fmadd_ps (_mm512_set1_ps (ak[t]), v, c[t]);
        }
      for (int t = 0; t < T; t++)
        _mm512_storeu_ps (B + (size_t)t * TILE_X + x, c[t]);
    }
}

AVX512 static void
acc_avx512 (const fct_rti_fit_t *f, const float *I0, size_t kstride, const uint8_t *u0,
            size_t ustride, size_t nx, float *B)
{
  switch (f->Tall)
    {
#define ACC512_CASE(T)                                                                             \
  case T:                                                                                          \
    acc512_kernel (T, f->A, f->K, I0, kstride, u0, ustride, nx, B);                                \
    break;
      ACC512_CASE (4)
      ACC512_CASE (6)
      ACC512_CASE (9)
      ACC512_CASE (10)
      ACC512_CASE (15)
#undef ACC512_CASE
    default:
      acc512_kernel (f->Tall, f->A, f->K, I0, kstride, u0, ustride, nx, B);
    }
}

AVX2 static void
solve_avx2 (const fct_rti_fit_t *f, const float *B, float *R)
{
  solve_body (f, B, R);
}

/* The products of solve_products for PTM (6 terms) and HSH order 3 (9)
 * with the 15 right-hand sides of 16 lanes in registers (the loops of
 * solve_products load and store each output once per term): each product
 * rounded, then added, from 0, in the same order, so the same bits (no
 * FMA, as solve_products compiles without contraction, -std=c17). */
static inline __attribute__ ((always_inline)) AVX512 void
products512_ptm_hsh3 (const fct_rti_fit_t *f, const float *restrict B, float C[3][MAX_T][TILE_X])
{
  for (int c = 0; c < 3; c++)
    {
      const float *Bc = B + (size_t)c * MAX_T * TILE_X;
      for (size_t x = 0; x < TILE_X; x += 16)
        {
          __m512 b[PTM_T + 9];
          for (int j = 0; j < PTM_T + 9; j++)
            b[j] = _mm512_loadu_ps (Bc + (size_t)j * TILE_X + x);
          for (int i = 0; i < PTM_T; i++)
            {
              __m512 o = _mm512_setzero_ps ();
              for (int j = 0; j < PTM_T; j++)
                o = _mm512_add_ps (o, _mm512_mul_ps (_mm512_set1_ps (f->Pinv[i * PTM_T + j]), b[j]));
              _mm512_storeu_ps (C[c][i] + x, o);
            }
          for (int i = 0; i < 9; i++)
            {
              __m512 o = _mm512_setzero_ps ();
              for (int j = 0; j < 9; j++)
                o = _mm512_add_ps (o, _mm512_mul_ps (_mm512_set1_ps (f->Hinv[i * 9 + j]),
                                                     b[PTM_T + j]));
              _mm512_storeu_ps (C[c][PTM_T + i] + x, o);
            }
        }
    }
}

AVX512 static void
solve_avx512 (const fct_rti_fit_t *f, const float *B, float *R)
{
  float C[3][MAX_T][TILE_X], C2[3][4][TILE_X];
  const bool h2 = solve_h2 (f);
  if (f->need_ptm && f->need_hsh && f->Th == 9 && f->off_h == PTM_T && !h2)
    products512_ptm_hsh3 (f, B, C); /* HSH3 + PTM: the default products */
  else
    solve_products (f, B, C, C2, h2);
  solve_outputs (f, B, C, C2, h2, R);
}

/* store_avx2 with 16 lanes (the same conversion and clamps; the ranges
 * fold only the tile's lanes and end as the portable order would: see
 * range_zero). */
AVX512 static void
store_avx512 (const float *R, int rec, size_t nx, uint16_t *dst, float *lo, float *hi)
{
  const __m512 cmax = _mm512_set1_ps (HALF_CLAMP), cmin = _mm512_set1_ps (-HALF_CLAMP);
  for (int p = 0; p < rec; p++)
    {
      const float *r = R + (size_t)p * TILE_X;
      uint16_t *d = dst + (size_t)p * nx;
      __m512 l = _mm512_set1_ps (lo[p]), h = _mm512_set1_ps (hi[p]);
      for (size_t i = 0; i < nx; i += 16)
        {
          const __mmask16 m = nx - i >= 16 ? (__mmask16)0xffff : (__mmask16)((1u << (nx - i)) - 1);
          __m512 v = _mm512_max_ps (cmin, _mm512_min_ps (cmax, _mm512_maskz_loadu_ps (m, r + i)));
          __m256i hv = _mm512_cvtps_ph (v, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
          _mm256_mask_storeu_epi16 (d + i, m, hv);
          __m512 sv = _mm512_cvtph_ps (hv);
          l = _mm512_mask_min_ps (l, m, sv, l); /* NaN: the second operand, skipped */
          h = _mm512_mask_max_ps (h, m, sv, h);
        }
      float lv[16], hv16[16];
      _mm512_storeu_ps (lv, l), _mm512_storeu_ps (hv16, h);
      float lm = lv[0], hm = hv16[0];
      for (int j = 1; j < 16; j++)
        lm = lv[j] < lm ? lv[j] : lm, hm = hv16[j] > hm ? hv16[j] : hm;
      lo[p] = range_zero (lm), hi[p] = range_zero (hm);
    }
}

#endif

void
fct_rti_kernels_pick (fct_rti_fit_t *f)
{
  const char *e = getenv ("FCT_RTI_KERNEL");
  bool generic = e && !strcmp (e, "generic"), avx2_only = e && !strcmp (e, "avx2");
  f->simd = false;
  f->kernel = "generic";
  f->solve = solve_generic;
  f->acc = acc_generic, f->store = store_generic, f->quant = quant_generic;
#if RTI_X86
  __builtin_cpu_init ();
  if (!generic && __builtin_cpu_supports ("avx2") && __builtin_cpu_supports ("fma")
      && fct_cpu_has_f16c ())
    {
      f->simd = true;
      f->acc = acc_avx2, f->store = store_avx2, f->quant = quant_avx2;
      f->solve = solve_avx2;
      f->kernel = "avx2";
      if (!avx2_only && __builtin_cpu_supports ("avx512f") && __builtin_cpu_supports ("avx512bw")
          && __builtin_cpu_supports ("avx512vl"))
        f->acc = acc_avx512, f->solve = solve_avx512, f->store = store_avx512,
        f->kernel = "avx512";
    }
#else
  (void)generic, (void)avx2_only;
#endif
}
