/* normals_kernel.h: the body of the photometric-stereo kernel, included by
 * normals.c once per instruction set (private to normals.c; see there and
 * normals.h for the method).
 *
 * Why a file included three times: GCC optimises an always_inline helper in
 * the target it is defined for before inlining it, so helpers defined once
 * for the baseline and inlined into an AVX-512 function arrive with their
 * 16-lane vector comparisons already split into scalar code (GCC 12: 1 000+
 * scalar compares in the hot loops).  Defined after `#pragma GCC target`,
 * every helper is compiled for the instruction set of the kernel that
 * inlines it.  Before including, normals.c defines KNAME (name) to give
 * each copy its own names, and B, the lanes of one vector register.
 */
#define vf KNAME (vf)
#define vi KNAME (vi)
#define vu8 KNAME (vu8)
#define nacc_t KNAME (nacc_t)
#define blk_t KNAME (blk_t)
#define pstat_t KNAME (pstat_t)
#define vsel KNAME (vsel)
#define vsplat KNAME (vsplat)
#define vmin KNAME (vmin)
#define vmax KNAME (vmax)
#define pack_put KNAME (pack_put)
#define visplat KNAME (visplat)
#define nacc_zero KNAME (nacc_zero)
#define nacc_add KNAME (nacc_add)
#define nacc_add_far KNAME (nacc_add_far)
#define nacc_add_far_in KNAME (nacc_add_far_in)
#define nacc_solve KNAME (nacc_solve)
#define inv_len KNAME (inv_len)
#define vsqrt KNAME (vsqrt)
#define pack KNAME (pack)
#define pack_codes KNAME (pack_codes)
#define pstat_init KNAME (pstat_init)
#define light KNAME (light)
#define trim_bounds KNAME (trim_bounds)
#define kernel KNAME (kernel)
#define fit_row KNAME (fit_row)
#define cnt_le KNAME (cnt_le)
#define vq8 KNAME (vq8)
#define vq8u KNAME (vq8u)
#define vseli KNAME (vseli)
#define qput KNAME (qput)
#define qpad KNAME (qpad)
#define qcount KNAME (qcount)
#define qselect KNAME (qselect)
#define grid KNAME (grid)
#define store3 KNAME (store3)
#define srgb_enc KNAME (srgb_enc)


typedef float vf __attribute__ ((vector_size (B * sizeof (float))));
typedef int32_t vi __attribute__ ((vector_size (B * sizeof (int32_t))));
typedef uint8_t vu8 __attribute__ ((vector_size (B)));
/* 8-bit codes of 4 lights x B lanes (one register): the selections' counts. */
typedef int8_t vq8 __attribute__ ((vector_size (4 * B)));
typedef uint8_t vq8u __attribute__ ((vector_size (4 * B)));

/* Normal equations of B pixels: A = sum w l l^T, r = sum w y l. */
typedef struct {
  vf a00, a01, a02, a11, a12, a22, r0, r1, r2;
} nacc_t;

/* The packed block in the scratch (64-byte aligned), K vectors each. */
typedef struct {
  vf *lum;  /* [k] */
  vi *used; /* [k] lane mask: the sample is usable (in), kept (out) */
  vf *rgb;  /* [c * K + k] */
  vf *e;    /* [k] |residual| of the lit samples, FLT_MAX elsewhere */
  vf *dir;  /* [3 * k + a], per-pixel directions only */
  uint8_t *q[3]; /* [k * B + lane]: 8-bit codes of a selection's values (qput), K padded
                    to a multiple of 4 with codes that count nowhere */
} blk_t;

/* Per-pixel extremes and sums over the lights, gathered by the packing:
 * luminance min and max (trimmed fit), RGB min, max and sum (median). */
typedef struct {
  vf ylo, yhi, clo[3], chi[3], csum[3];
} pstat_t;

/* Lane-wise a where m, else b (m: all ones or zero per lane). */
ALWAYS_INLINE vf
vsel (vi m, vf a, vf b)
{
  return (vf) (((vi) a & m) | ((vi) b & ~m));
}

/* a < b ? a : b and a > b ? a : b per lane: the definition of the x86
 * min and max instructions, so one instruction each, where GCC made a
 * compare and a two-instruction blend of the vsel form (same results). */
ALWAYS_INLINE vf
vmin (vf a, vf b)
{
#if B == 16 && defined(__AVX512F__)
  return (vf) _mm512_min_ps ((__m512) a, (__m512) b);
#elif B == 8 && defined(__AVX__)
  return (vf) _mm256_min_ps ((__m256) a, (__m256) b);
#elif B == 4 && defined(__SSE__)
  return (vf) _mm_min_ps ((__m128) a, (__m128) b);
#else
  return vsel (a < b, a, b);
#endif
}

ALWAYS_INLINE vf
vmax (vf a, vf b)
{
#if B == 16 && defined(__AVX512F__)
  return (vf) _mm512_max_ps ((__m512) a, (__m512) b);
#elif B == 8 && defined(__AVX__)
  return (vf) _mm256_max_ps ((__m256) a, (__m256) b);
#elif B == 4 && defined(__SSE__)
  return (vf) _mm_max_ps ((__m128) a, (__m128) b);
#else
  return vsel (a > b, a, b);
#endif
}

ALWAYS_INLINE vf
vsplat (float x)
{
  /* Not (vf) {} + x: that is an addition GCC must keep (-0 + 0 is +0). */
#if B == 16
  return (vf) { x, x, x, x, x, x, x, x, x, x, x, x, x, x, x, x };
#elif B == 8
  return (vf) { x, x, x, x, x, x, x, x };
#elif B == 4
  return (vf) { x, x, x, x };
#else
#error "vsplat: B must be 4, 8 or 16"
#endif
}

ALWAYS_INLINE vi
visplat (int32_t x)
{
  return (vi) {} + x;
}

/* c + 1 in the lanes where v <= t.  GCC turns the generic form, for
 * AVX-512, into a compare to a mask register, a zero-masked move of -1 and
 * a subtraction; the masked add is one instruction less of the three in
 * the count loops (trim, MAD and median bisections), which are about half
 * of the kernel's instructions.  Integer counts: the same in every version. */
ALWAYS_INLINE vi
cnt_le (vi c, vf v, vf t)
{
#if B == 16 && defined(__AVX512F__)
  const __mmask16 m = _mm512_cmp_ps_mask ((__m512) v, (__m512) t, _CMP_LE_OQ);
  return (vi) _mm512_mask_add_epi32 ((__m512i) c, m, (__m512i) c, _mm512_set1_epi32 (1));
#else
  return c - (v <= t);
#endif
}

/* ---------- selections (quantiles) on 8-bit codes ----------
 *
 * The trim quantiles, the MAD and the median are bisections on the count
 * of samples below a threshold.  A float bisection step costs a compare
 * and an add per sample.  Here a selection quantises its values once, to
 * the 256 cells of its bracket [lo, hi] (code = floor((v - lo) 256 / (hi -
 * lo)), at most 255), and then each step counts codes below a cell
 * boundary: 4 lights of B lanes in one byte vector, so one compare and
 * one add for 4 samples.  8 steps find the cell of the quantile on the
 * same 256-cell grid of the same bracket as 8 float steps did, so the
 * precision is the same (the results are not bit-identical to the float
 * bisection's: its midpoints were rounded floats, a sample next to a
 * boundary may fall on the other side).  Every version stores and counts
 * the same codes, so the versions agree exactly. */

/* Lane-wise a where m, else b, for integers. */
ALWAYS_INLINE vi
vseli (vi m, vi a, vi b)
{
  return (a & m) | (b & ~m);
}

/* Stores the code of x = (v - lo) * 256 / (hi - lo) >= 0 (or NaN) for
 * the B lanes at q: trunc(x), 255 for x >= 255 or NaN.  AVX-512: a
 * truncating conversion (x >= 2^31 and NaN give 0x80000000) and an
 * unsigned saturating narrowing; elsewhere min(x, 255) first, the same
 * codes. */
ALWAYS_INLINE void
qput (vf x, uint8_t *q)
{
#if B == 16 && defined(__AVX512F__)
  _mm_store_si128 ((__m128i *) q, _mm512_cvtusepi32_epi8 (_mm512_cvttps_epi32 ((__m512) x)));
#else
  vi c = __builtin_convertvector (vmin (x, vsplat (255.f)), vi);
  /* The count below is a signed byte compare: codes stored - 128. */
#if B == 8 && defined(__AVX2__)
  const __m128i w = _mm_packus_epi32 (_mm256_castsi256_si128 ((__m256i) c),
                                      _mm256_extracti128_si256 ((__m256i) c, 1));
  const __m128i b = _mm_xor_si128 (_mm_packus_epi16 (w, w), _mm_set1_epi8 ((char) 0x80));
  _mm_storel_epi64 ((__m128i *) q, b);
#elif B == 4 && defined(__SSE2__)
  const __m128i w = _mm_packs_epi32 ((__m128i) c, (__m128i) c);
  const __m128i b = _mm_xor_si128 (_mm_packus_epi16 (w, w), _mm_set1_epi8 ((char) 0x80));
  const int32_t b4 = _mm_cvtsi128_si32 (b);
  memcpy (q, &b4, sizeof b4);
#else
  vu8 b = __builtin_convertvector (c, vu8);
  b ^= (vu8) {} + 0x80;
  memcpy (q, &b, sizeof b);
#endif
#endif
}

/* Pads lights [K, 4 ceil(K / 4)) of q with codes that no count includes. */
ALWAYS_INLINE void
qpad (uint8_t *q, size_t K)
{
#if B == 16 && defined(__AVX512F__)
  const uint8_t never = 255;
#else
  const uint8_t never = 255 ^ 0x80;
#endif
  for (size_t k = K; k % 4; k++)
    memset (q + k * B, never, B);
}

/* For n (1 to 3) code arrays q[j]: per lane, how many of the K codes are
 * below t[j] (t in [0, 255]), into c[j].  Byte counters for up to 255
 * groups of 4 lights, then summed into the 32-bit counts. */
ALWAYS_INLINE void
qcount (uint8_t *const *q, const vi *t, vi *c, int n, size_t K)
{
  const size_t G = (K + 3) / 4;
  for (int j = 0; j < n; j++)
    c[j] = visplat (0);
#if B == 16 && defined(__AVX512BW__)
  __m512i tq[3];
  const __m512i mone = _mm512_set1_epi8 (-1);
  for (int j = 0; j < n; j++)
    tq[j] = _mm512_broadcast_i32x4 (_mm512_cvtepi32_epi8 ((__m512i) t[j]));
  for (size_t g0 = 0; g0 < G; g0 += 255)
    {
      const size_t g1 = G - g0 < 255 ? G : g0 + 255;
      /* Two counters per array (even and odd groups), so that the adds
       * do not wait on each other; the masked add in place by hand: GCC 12
       * copied the counter around _mm512_mask_add_epi8 (two moves on the
       * loop's dependency chain), and kept counters in arrays in memory. */
      const __m512i z = _mm512_setzero_si512 ();
      __m512i a0 = z, a1 = z, a2 = z, b0 = z, b1 = z, b2 = z;
#define QADD(acc, m) __asm__ ("vpsubb %2, %0, %0%{%1%}" : "+v"(acc) : "Yk"(m), "v"(mone))
#define QCMP(j, g) _mm512_cmplt_epu8_mask (_mm512_load_si512 ((const __m512i *) (q[j] + 64 * (g))), tq[j])
      size_t g = g0;
      for (; g + 2 <= g1; g += 2)
        {
          QADD (a0, QCMP (0, g));
          QADD (b0, QCMP (0, g + 1));
          if (n > 1)
            {
              QADD (a1, QCMP (1, g));
              QADD (b1, QCMP (1, g + 1));
            }
          if (n > 2)
            {
              QADD (a2, QCMP (2, g));
              QADD (b2, QCMP (2, g + 1));
            }
        }
      if (g < g1)
        {
          QADD (a0, QCMP (0, g));
          if (n > 1)
            QADD (a1, QCMP (1, g));
          if (n > 2)
            QADD (a2, QCMP (2, g));
        }
#undef QADD
#undef QCMP
      /* Each <= 255: a chunk has at most 255 groups. */
      const __m512i a[3] = { _mm512_add_epi8 (a0, b0), _mm512_add_epi8 (a1, b1),
                             _mm512_add_epi8 (a2, b2) };
      for (int j = 0; j < n; j++)
        {
          __m512i s = _mm512_add_epi32 (_mm512_cvtepu8_epi32 (_mm512_castsi512_si128 (a[j])),
                                        _mm512_cvtepu8_epi32 (_mm512_extracti32x4_epi32 (a[j], 1)));
          s = _mm512_add_epi32 (s, _mm512_cvtepu8_epi32 (_mm512_extracti32x4_epi32 (a[j], 2)));
          s = _mm512_add_epi32 (s, _mm512_cvtepu8_epi32 (_mm512_extracti32x4_epi32 (a[j], 3)));
          c[j] += (vi) s;
        }
    }
#else
  /* Thresholds: t - 128 as bytes, repeated for the 4 lights of a group. */
  vq8 tq[3];
  for (int j = 0; j < n; j++)
    {
#if B == 8 && defined(__AVX2__)
      const __m256i ti = (__m256i) t[j];
      const __m128i w = _mm_packus_epi32 (_mm256_castsi256_si128 (ti), _mm256_extracti128_si256 (ti, 1));
      const __m128i b = _mm_xor_si128 (_mm_packus_epi16 (w, w), _mm_set1_epi8 ((char) 0x80));
      tq[j] = (vq8) _mm256_broadcastq_epi64 (b);
#elif B == 4 && defined(__SSE2__)
      const __m128i w = _mm_packs_epi32 ((__m128i) t[j], (__m128i) t[j]);
      const __m128i b = _mm_xor_si128 (_mm_packus_epi16 (w, w), _mm_set1_epi8 ((char) 0x80));
      tq[j] = (vq8) _mm_shuffle_epi32 (b, 0);
#else
      vu8 t8 = __builtin_convertvector (t[j], vu8) ^ ((vu8) {} + 0x80);
      uint8_t rep[4 * B];
      for (int p = 0; p < 4; p++)
        memcpy (rep + p * B, &t8, B);
      memcpy (&tq[j], rep, sizeof rep);
#endif
    }
  for (size_t g0 = 0; g0 < G; g0 += 255)
    {
      const size_t g1 = G - g0 < 255 ? G : g0 + 255;
      /* Unsigned counters: a count past 127 wraps as it should. */
      vq8u a[3] = { { 0 }, { 0 }, { 0 } };
      for (size_t g = g0; g < g1; g++)
        for (int j = 0; j < n; j++)
          {
            vq8 v;
            memcpy (&v, q[j] + 4 * B * g, sizeof v);
            a[j] -= (vq8u) (tq[j] > v);
          }
      /* The 4 groups' byte counts summed per lane, in 16 bits. */
      for (int j = 0; j < n; j++)
        {
#if B == 8 && defined(__AVX2__)
          const __m256i w = _mm256_add_epi16 (
            _mm256_cvtepu8_epi16 (_mm256_castsi256_si128 ((__m256i) a[j])),
            _mm256_cvtepu8_epi16 (_mm256_extracti128_si256 ((__m256i) a[j], 1)));
          const __m128i h = _mm_add_epi16 (_mm256_castsi256_si128 (w), _mm256_extracti128_si256 (w, 1));
          c[j] += (vi) _mm256_cvtepu16_epi32 (h);
#elif B == 4 && defined(__SSE2__)
          const __m128i z = _mm_setzero_si128 ();
          __m128i w = _mm_add_epi16 (_mm_unpacklo_epi8 ((__m128i) a[j], z),
                                     _mm_unpackhi_epi8 ((__m128i) a[j], z));
          w = _mm_add_epi16 (w, _mm_unpackhi_epi64 (w, w));
          c[j] += (vi) _mm_unpacklo_epi16 (w, z);
#else
          uint8_t cnt[4 * B];
          memcpy (cnt, &a[j], sizeof cnt);
          for (int p = 0; p < 4; p++)
            {
              vu8 part;
              memcpy (&part, cnt + p * B, B);
              c[j] += __builtin_convertvector (part, vi);
            }
#endif
        }
    }
#endif
}

/* For each of n code arrays q[j]: the smallest cell boundary m in [1, 256]
 * with count(code < m) >= target[j] (256 when none below 256 reaches it),
 * by 8 bisection steps. */
ALWAYS_INLINE void
qselect (uint8_t *const *q, const vi *target, vi *m, int n, size_t K)
{
#if B == 16 && defined(__AVX512BW__)
  /* With K <= 255 a lane's count fits a byte: the whole bisection in
   * bytes, the cell bounds lo kept in all 4 groups of a register, so that a
   * step is the count, two shuffles and adds (the groups' sum, in every
   * group), a compare and a blend — no widening of the counts and no
   * broadcast of the thresholds, which were most of a step's latency (the
   * 8 steps wait on each other).  The same counts, so the same results as
   * the general path below. */
  if (K <= 255)
    {
      const size_t G = (K + 3) / 4;
      const __m512i z = _mm512_setzero_si512 (), mone = _mm512_set1_epi8 (-1);
      __m512i l0 = z, l1 = z, l2 = z;
      const __m512i t0 = _mm512_broadcast_i32x4 (_mm512_cvtepi32_epi8 ((__m512i) target[0]));
      const __m512i t1 = n > 1 ? _mm512_broadcast_i32x4 (_mm512_cvtepi32_epi8 ((__m512i) target[1])) : z;
      const __m512i t2 = n > 2 ? _mm512_broadcast_i32x4 (_mm512_cvtepi32_epi8 ((__m512i) target[2])) : z;
#define QADD(acc, msk) __asm__ ("vpsubb %2, %0, %0%{%1%}" : "+v"(acc) : "Yk"(msk), "v"(mone))
#define QCMP(j, g, mid) \
  _mm512_cmplt_epu8_mask (_mm512_load_si512 ((const __m512i *) (q[j] + 64 * (g))), mid)
#define QSUM(c) \
  (c = _mm512_add_epi8 (c, _mm512_shuffle_i64x2 (c, c, 0x4e)), \
   _mm512_add_epi8 (c, _mm512_shuffle_i64x2 (c, c, 0xb1)))
      for (int h = 128; h >= 1; h >>= 1)
        {
          const __m512i hv = _mm512_set1_epi8 ((char) h);
          const __m512i m0 = _mm512_add_epi8 (l0, hv), m1 = _mm512_add_epi8 (l1, hv),
                        m2 = _mm512_add_epi8 (l2, hv);
          __m512i a0 = z, a1 = z, a2 = z, b0 = z, b1 = z, b2 = z;
          size_t g = 0;
          for (; g + 2 <= G; g += 2)
            {
              QADD (a0, QCMP (0, g, m0));
              QADD (b0, QCMP (0, g + 1, m0));
              if (n > 1)
                {
                  QADD (a1, QCMP (1, g, m1));
                  QADD (b1, QCMP (1, g + 1, m1));
                }
              if (n > 2)
                {
                  QADD (a2, QCMP (2, g, m2));
                  QADD (b2, QCMP (2, g + 1, m2));
                }
            }
          if (g < G)
            {
              QADD (a0, QCMP (0, g, m0));
              if (n > 1)
                QADD (a1, QCMP (1, g, m1));
              if (n > 2)
                QADD (a2, QCMP (2, g, m2));
            }
          /* lo stays where the count reaches the target, else moves to mid. */
          a0 = _mm512_add_epi8 (a0, b0);
          l0 = _mm512_mask_blend_epi8 (_mm512_cmpge_epu8_mask (QSUM (a0), t0), m0, l0);
          if (n > 1)
            {
              a1 = _mm512_add_epi8 (a1, b1);
              l1 = _mm512_mask_blend_epi8 (_mm512_cmpge_epu8_mask (QSUM (a1), t1), m1, l1);
            }
          if (n > 2)
            {
              a2 = _mm512_add_epi8 (a2, b2);
              l2 = _mm512_mask_blend_epi8 (_mm512_cmpge_epu8_mask (QSUM (a2), t2), m2, l2);
            }
        }
#undef QADD
#undef QCMP
#undef QSUM
      const __m512i one = _mm512_set1_epi32 (1);
      m[0] = (vi) _mm512_add_epi32 (_mm512_cvtepu8_epi32 (_mm512_castsi512_si128 (l0)), one);
      if (n > 1)
        m[1] = (vi) _mm512_add_epi32 (_mm512_cvtepu8_epi32 (_mm512_castsi512_si128 (l1)), one);
      if (n > 2)
        m[2] = (vi) _mm512_add_epi32 (_mm512_cvtepu8_epi32 (_mm512_castsi512_si128 (l2)), one);
      return;
    }
#elif B == 8 && defined(__AVX2__)
  /* The same in bytes for AVX2 (codes stored - 128, so a signed compare;
   * the groups' sum by a swap of the 128-bit halves and of the 64-bit
   * halves, an unsigned >= by max and equal). */
  if (K <= 255)
    {
      const size_t G = (K + 3) / 4;
      const __m256i z = _mm256_setzero_si256 (), bias = _mm256_set1_epi8 ((char) 0x80);
      __m256i l0 = z, l1 = z, l2 = z, tg[3] = { z, z, z };
      for (int j = 0; j < n; j++)
        {
          const __m256i ti = (__m256i) target[j];
          const __m128i w = _mm_packus_epi32 (_mm256_castsi256_si128 (ti), _mm256_extracti128_si256 (ti, 1));
          tg[j] = _mm256_broadcastq_epi64 (_mm_packus_epi16 (w, w));
        }
#define QCNT(acc, j, g, mb) \
  acc = _mm256_sub_epi8 (acc, _mm256_cmpgt_epi8 (mb, _mm256_load_si256 ((const __m256i *) (q[j] + 32 * (g)))))
#define QSTEP(l, a, b, mid, t) \
  do \
    { \
      __m256i c_ = _mm256_add_epi8 (a, b); \
      c_ = _mm256_add_epi8 (c_, _mm256_permute4x64_epi64 (c_, 0x4e)); \
      c_ = _mm256_add_epi8 (c_, _mm256_shuffle_epi32 (c_, 0x4e)); \
      const __m256i ge_ = _mm256_cmpeq_epi8 (_mm256_max_epu8 (c_, t), c_); \
      l = _mm256_blendv_epi8 (mid, l, ge_); \
    } \
  while (0)
      for (int h = 128; h >= 1; h >>= 1)
        {
          const __m256i hv = _mm256_set1_epi8 ((char) h);
          const __m256i m0 = _mm256_add_epi8 (l0, hv), m1 = _mm256_add_epi8 (l1, hv),
                        m2 = _mm256_add_epi8 (l2, hv);
          const __m256i b0 = _mm256_xor_si256 (m0, bias), b1 = _mm256_xor_si256 (m1, bias),
                        b2 = _mm256_xor_si256 (m2, bias);
          __m256i a0 = z, a1 = z, a2 = z, c0 = z, c1 = z, c2 = z;
          size_t g = 0;
          for (; g + 2 <= G; g += 2)
            {
              QCNT (a0, 0, g, b0);
              QCNT (c0, 0, g + 1, b0);
              if (n > 1)
                {
                  QCNT (a1, 1, g, b1);
                  QCNT (c1, 1, g + 1, b1);
                }
              if (n > 2)
                {
                  QCNT (a2, 2, g, b2);
                  QCNT (c2, 2, g + 1, b2);
                }
            }
          if (g < G)
            {
              QCNT (a0, 0, g, b0);
              if (n > 1)
                QCNT (a1, 1, g, b1);
              if (n > 2)
                QCNT (a2, 2, g, b2);
            }
          QSTEP (l0, a0, c0, m0, tg[0]);
          if (n > 1)
            QSTEP (l1, a1, c1, m1, tg[1]);
          if (n > 2)
            QSTEP (l2, a2, c2, m2, tg[2]);
        }
#undef QCNT
#undef QSTEP
      const __m256i one = _mm256_set1_epi32 (1);
      m[0] = (vi) _mm256_add_epi32 (_mm256_cvtepu8_epi32 (_mm256_castsi256_si128 (l0)), one);
      if (n > 1)
        m[1] = (vi) _mm256_add_epi32 (_mm256_cvtepu8_epi32 (_mm256_castsi256_si128 (l1)), one);
      if (n > 2)
        m[2] = (vi) _mm256_add_epi32 (_mm256_cvtepu8_epi32 (_mm256_castsi256_si128 (l2)), one);
      return;
    }
#endif
  vi lo[3] = { visplat (0), visplat (0), visplat (0) };
  for (int h = 128; h >= 1; h >>= 1)
    {
      vi mid[3], c[3];
      for (int j = 0; j < n; j++)
        mid[j] = lo[j] + h;
      qcount (q, mid, c, n, K);
      for (int j = 0; j < n; j++)
        lo[j] = vseli (c[j] >= target[j], lo[j], mid[j]);
    }
  for (int j = 0; j < n; j++)
    m[j] = lo[j] + 1;
}

/* Point m of the grid of `cells` cells on [lo, hi]: lo + m (hi - lo) /
 * cells, and hi itself for m = cells. */
ALWAYS_INLINE vf
grid (vf lo, vf hi, vi m, float cells)
{
  vf at = lo + (hi - lo) * (1.f / cells) * __builtin_convertvector (m, vf);
  return vsel (m >= (int32_t) cells, hi, at);
}

/* dst[3 i + c] = the i-th lane of a, b, c (c = 0, 1, 2) for lanes i < n:
 * a map's interleaved pixels.  AVX-512, full block: two permutes (normals.c,
 * INTERLEAVE3) and a store per 16 floats instead of 48 lane stores. */
ALWAYS_INLINE void
store3 (float *dst, vf a, vf b, vf c, size_t n)
{
#if B == 16 && defined(__AVX512F__)
  if (n == B)
    {
      for (int j = 0; j < 3; j++)
        {
          __m512 t = _mm512_permutex2var_ps ((__m512) a, _mm512_loadu_si512 (INTERLEAVE3[j][0]),
                                             (__m512) b);
          t = _mm512_permutex2var_ps (t, _mm512_loadu_si512 (INTERLEAVE3[j][1]), (__m512) c);
          _mm512_storeu_ps (dst + 16 * j, t);
        }
      return;
    }
#endif
  for (size_t i = 0; i < n; i++)
    {
      dst[3 * i] = a[i];
      dst[3 * i + 1] = b[i];
      dst[3 * i + 2] = c[i];
    }
}

/* The sRGB encoding of linear m in [0, 1] lane-wise, for the published
 * specular: 12.92 m up to 0.0031308, else 1.055 m^(1 / 2.4) - 0.055, the
 * power as 2^(log2 m / 2.4): log2 m = e + ln f / ln 2 with f in [1/sqrt 2,
 * sqrt 2) and ln f = 2 atanh u, u = (f - 1) / (f + 1) (|u| < 0.172: the
 * odd series to u^9 is exact to 1e-9), then 2^r for |r| <= 1/2 by the
 * Taylor series to degree 7 (4e-9) and 2^n into the exponent.  Float
 * arithmetic, within 4e-7 of fct_linear_to_srgb's double pow (unit.normals);
 * the same operations in every version. */
ALWAYS_INLINE vf
srgb_enc (vf m)
{
  const vi bits = (vi) m;
  vi e = ((bits >> 23) & 0xff) - 127;
  vf f = (vf) ((bits & 0x007fffff) | 0x3f800000);
  const vi big = f > 1.41421356f;
  f = vsel (big, f * 0.5f, f);
  e -= big;
  const vf u = (f - 1.f) / (f + 1.f), u2 = u * u;
  const vf lnf
    = 2.f * u * (1.f + u2 * (1.f / 3.f + u2 * (1.f / 5.f + u2 * (1.f / 7.f + u2 * (1.f / 9.f)))));
  const vf y = (__builtin_convertvector (e, vf) + lnf * 1.44269504f) * (1.f / 2.4f);
  /* y in [-2.1, 0] here: n = y - 1/2 truncated toward zero, r in (-1/2, 1/2]. */
  const vi n = __builtin_convertvector (y - 0.5f, vi);
  const vf t = (y - __builtin_convertvector (n, vf)) * 0.693147181f;
  const vf p = 1.f + t * (1.f + t * (0.5f + t * (1.f / 6.f + t * (1.f / 24.f + t * (1.f / 120.f
                + t * (1.f / 720.f + t * (1.f / 5040.f)))))));
  const vf pw = (vf) ((vi) p + (n << 23));
  return vsel (m <= 0.0031308f, 12.92f * m, 1.055f * pw - 0.055f);
}

ALWAYS_INLINE void
nacc_zero (nacc_t *A)
{
  A->a00 = A->a01 = A->a02 = A->a11 = A->a12 = A->a22 = vsplat (0.f);
  A->r0 = A->r1 = A->r2 = vsplat (0.f);
}

ALWAYS_INLINE void
nacc_add (nacc_t *A, vf w, vf lx, vf ly, vf lz, vf y)
{
  A->a00 += w * (lx * lx);
  A->a01 += w * (lx * ly);
  A->a02 += w * (lx * lz);
  A->a11 += w * (ly * ly);
  A->a12 += w * (ly * lz);
  A->a22 += w * (lz * lz);
  vf wy = w * y;
  A->r0 += wy * lx;
  A->r1 += wy * ly;
  A->r2 += wy * lz;
}

/* The same for a far light, whose products lx lx, lx ly, ... come from the
 * table of fct_ps_new (t: lx, ly, lz, lxx, lxy, lxz, lyy, lyz, lzz; the
 * same float products, so the same sums). */
ALWAYS_INLINE void
nacc_add_far (nacc_t *A, vf w, const float *t, vf y)
{
  A->a00 += w * t[3];
  A->a01 += w * t[4];
  A->a02 += w * t[5];
  A->a11 += w * t[6];
  A->a12 += w * t[7];
  A->a22 += w * t[8];
  vf wy = w * y;
  A->r0 += wy * t[0];
  A->r1 += wy * t[1];
  A->r2 += wy * t[2];
}

/* nacc_add_far with the weight 1 in the lanes of m, 0 elsewhere: the
 * lanes of m add the products, the others keep their sums (the values of
 * w * t + a for w = 1 and 0: 1 * t is t, and a sum that starts at +0 stays
 * as it was when 0 * t = -0 is added), in one masked add per product. */
ALWAYS_INLINE void
nacc_add_far_in (nacc_t *A, vi m, const float *t, vf y)
{
#if B == 16 && defined(__AVX512DQ__)
  const __mmask16 k = _mm512_movepi32_mask ((__m512i) m);
#define MADD(acc, v) acc = (vf) _mm512_mask_add_ps ((__m512) acc, k, (__m512) acc, (__m512) (v))
  MADD (A->a00, vsplat (t[3]));
  MADD (A->a01, vsplat (t[4]));
  MADD (A->a02, vsplat (t[5]));
  MADD (A->a11, vsplat (t[6]));
  MADD (A->a12, vsplat (t[7]));
  MADD (A->a22, vsplat (t[8]));
  MADD (A->r0, y * t[0]);
  MADD (A->r1, y * t[1]);
  MADD (A->r2, y * t[2]);
#undef MADD
  return;
#endif
  A->a00 = vsel (m, A->a00 + t[3], A->a00);
  A->a01 = vsel (m, A->a01 + t[4], A->a01);
  A->a02 = vsel (m, A->a02 + t[5], A->a02);
  A->a11 = vsel (m, A->a11 + t[6], A->a11);
  A->a12 = vsel (m, A->a12 + t[7], A->a12);
  A->a22 = vsel (m, A->a22 + t[8], A->a22);
  A->r0 = vsel (m, A->r0 + y * t[0], A->r0);
  A->r1 = vsel (m, A->r1 + y * t[1], A->r1);
  A->r2 = vsel (m, A->r2 + y * t[2], A->r2);
}

/* Solves the 3x3 symmetric systems by cofactors; initial: a singular pixel
 * fails, otherwise it keeps its previous b. */
ALWAYS_INLINE void
nacc_solve (const nacc_t *A, vf *bx, vf *by, vf *bz, vi *fail, bool initial)
{
  vf a00 = A->a00, a01 = A->a01, a02 = A->a02, a11 = A->a11, a12 = A->a12, a22 = A->a22;
  vf c00 = a11 * a22 - a12 * a12;
  vf c01 = a02 * a12 - a01 * a22;
  vf c02 = a01 * a12 - a02 * a11;
  vf c11 = a00 * a22 - a02 * a02;
  vf c12 = a01 * a02 - a00 * a12;
  vf c22 = a00 * a11 - a01 * a01;
  vf det = a00 * c00 + a01 * c01 + a02 * c02;
  vf tr = (a00 + a11 + a22) * (1.f / 3.f);
  vi ok = (det > 1e-6f * tr * tr * tr) & (tr > 0.f);
  vf inv = vsel (ok, 1.f / vsel (ok, det, vsplat (1.f)), vsplat (0.f));
  vf x = (c00 * A->r0 + c01 * A->r1 + c02 * A->r2) * inv;
  vf y = (c01 * A->r0 + c11 * A->r1 + c12 * A->r2) * inv;
  vf z = (c02 * A->r0 + c12 * A->r1 + c22 * A->r2) * inv;
  if (initial)
    {
      *bx = x;
      *by = y;
      *bz = z;
      *fail = ~ok;
    }
  else
    {
      *bx = vsel (ok, x, *bx);
      *by = vsel (ok, y, *by);
      *bz = vsel (ok, z, *bz);
    }
}

/* Lane-wise square root. */
ALWAYS_INLINE vf
vsqrt (vf x)
{
  /* A loop over a plain array, which GCC turns into vsqrtps (the file is
   * built with -fno-math-errno); a loop over vector lanes it leaves scalar. */
  float a[B];
  memcpy (a, &x, sizeof a);
  for (int i = 0; i < B; i++)
    a[i] = sqrtf (a[i]);
  memcpy (&x, a, sizeof a);
  return x;
}

/* 1 / |b| per lane, 0 where |b| = 0. */
ALWAYS_INLINE vf
inv_len (vf bx, vf by, vf bz)
{
  vf rho = vsqrt (bx * bx + by * by + bz * bz);
  vi pos = rho > 0.f;
  return vsel (pos, 1.f / vsel (pos, rho, vsplat (1.f)), vsplat (0.f));
}

/* Stores light k's vectors in the block and folds them into the extremes
 * and sums. */
ALWAYS_INLINE void
pack_put (const blk_t *P, size_t K, size_t k, vf l, const vf *v, vi u, pstat_t *st)
{
  P->lum[k] = l;
  P->used[k] = u;
  st->ylo = vmin (l, st->ylo);
  st->yhi = vmax (l, st->yhi);
  for (size_t c = 0; c < 3; c++)
    {
      P->rgb[c * K + k] = v[c];
      st->clo[c] = vmin (v[c], st->clo[c]);
      st->chi[c] = vmax (v[c], st->chi[c]);
      st->csum[c] += v[c];
    }
}

ALWAYS_INLINE void
pstat_init (pstat_t *st)
{
  st->ylo = vsplat (FLT_MAX);
  st->yhi = vsplat (-FLT_MAX);
  for (size_t c = 0; c < 3; c++)
    {
      st->clo[c] = vsplat (FLT_MAX);
      st->chi[c] = vsplat (-FLT_MAX);
      st->csum[c] = vsplat (0.f);
    }
}

/* pack for a row of the compact form (fit.h, fct_strip_codes_t): light k's
 * 3 B code bytes become, in registers, the planar form's values
 * lut[code] * ((a + d t) g), its luminance (the same sum, left to right)
 * and its lane mask (no code 255), bit for bit what stack.c would have
 * written to the strip; then as pack.  So the block is built from 3 bytes
 * per sample of the strip instead of 17.  AVX-512 with vec16 (the fit's
 * case): in the VBMI copy (_v4b) the table values and the flags of the
 * 48 bytes by byte permutes (codes_vbmi.h; tabs: its tables, built per
 * row by fit_row), in the plain AVX-512 one the bytes split into R, G and B
 * by two two-source permutes each and the table values by gathers (the
 * 1 KiB table stays in L1); in both the lanes' cells and steps by a
 * permute of the 16 cells from the block's first one (as stack.c's
 * row_u8_flat_v4).  Elsewhere, and for a partial block, a loop over the
 * lanes (lanes past nb: zero, used 0). */
ALWAYS_INLINE void
pack_codes (const fct_ps_row_t *row, size_t K, size_t x0, size_t nb, const blk_t *P, pstat_t *st,
            const void *tabs)
{
  const fct_strip_codes_t *cx = row->cx;
  const size_t S = row->stride, LK = row->line_kstride;
  pstat_init (st);
#if B == 16 && defined(__AVX512F__)
  if (nb == B && cx->vec16)
    {
      const __m512i p1[3] = { _mm512_loadu_si512 (CODES_DEINT1[0]),
                              _mm512_loadu_si512 (CODES_DEINT1[1]),
                              _mm512_loadu_si512 (CODES_DEINT1[2]) };
      const __m512i p2[3] = { _mm512_loadu_si512 (CODES_DEINT2[0]),
                              _mm512_loadu_si512 (CODES_DEINT2[1]),
                              _mm512_loadu_si512 (CODES_DEINT2[2]) };
      const __m512i c255 = _mm512_set1_epi32 (255), ones = _mm512_set1_epi32 (-1);
      const int32_t c0 = cx->cell[x0];
      const __m512i j = _mm512_sub_epi32 (_mm512_loadu_si512 (cx->cell + x0), _mm512_set1_epi32 (c0));
      const __m512 t = _mm512_loadu_ps (cx->t + x0);
      for (size_t k = 0; k < K; k++)
        {
          const uint8_t *q = row->codes + 3 * (k * S + x0);
          /* Four blocks ahead: each light's codes are a stream of their own
           * (ps_kernel RATIO_FORM without it 1.01; 2 to 8 blocks ahead
           * 1.17-1.20). */
          __builtin_prefetch (q + 4 * 48);
#if defined(__AVX512VBMI__)
          /* The table values by byte permutes (codes_vbmi.h). */
          __m512 tv[3];
          const __mmask16 sat = fct_codes_vbmi_lut ((const fct_codes_vbmi_t *) tabs, q, tv);
          (void) p1, (void) p2, (void) c255;
#else
          const __m512i w0 = _mm512_cvtepu8_epi32 (_mm_loadu_si128 ((const __m128i *) q));
          const __m512i w1 = _mm512_cvtepu8_epi32 (_mm_loadu_si128 ((const __m128i *) (q + 16)));
          const __m512i w2 = _mm512_cvtepu8_epi32 (_mm_loadu_si128 ((const __m128i *) (q + 32)));
          __mmask16 sat = 0;
          (void) tabs;
#endif
          vf v[3];
          for (size_t c = 0; c < 3; c++)
            {
#if defined(__AVX512VBMI__)
              const __m512 lv = tv[c];
#else
              __m512i code = _mm512_permutex2var_epi32 (w0, p1[c], w1);
              code = _mm512_permutex2var_epi32 (code, p2[c], w2);
              sat |= _mm512_cmpeq_epi32_mask (code, c255);
              const __m512 lv = _mm512_i32gather_ps (code, cx->lut, 4);
#endif
              const float *L = row->line + (k * 3 + c) * LK + c0;
              const __m512 l0 = _mm512_loadu_ps (L), l1 = _mm512_loadu_ps (L + 1);
              const __m512 a = _mm512_permutexvar_ps (j, l0);
              const __m512 d = _mm512_permutexvar_ps (j, _mm512_sub_ps (l1, l0));
              const __m512 m = _mm512_mul_ps (_mm512_add_ps (a, _mm512_mul_ps (d, t)),
                                              _mm512_set1_ps (cx->gain[k * 3 + c]));
              v[c] = (vf) _mm512_mul_ps (lv, m);
            }
          const vi u = (vi) _mm512_maskz_mov_epi32 ((__mmask16) ~sat, ones);
          const vf l = 0.2126f * v[0] + 0.7152f * v[1] + 0.0722f * v[2];
          pack_put (P, K, k, l, v, u, st);
        }
      return;
    }
#endif
  (void) tabs;
  for (size_t k = 0; k < K; k++)
    {
      const uint8_t *q = row->codes + 3 * (k * S + x0);
      float a[3][B];
      int32_t um[B];
      for (size_t i = 0; i < B; i++)
        {
          if (i >= nb)
            {
              a[0][i] = a[1][i] = a[2][i] = 0.f;
              um[i] = 0;
              continue;
            }
          const size_t x = x0 + i;
          const int32_t ci = cx->cell[x];
          const float t = cx->t[x];
          bool sat = false;
          for (size_t c = 0; c < 3; c++)
            {
              const float *L = row->line + (k * 3 + c) * LK;
              const unsigned code = q[3 * i + c];
              const float l0 = L[ci], d = L[ci + 1] - L[ci];
              a[c][i] = cx->lut[code] * ((l0 + d * t) * cx->gain[k * 3 + c]);
              sat |= code == 255;
            }
          um[i] = sat ? 0 : -1;
        }
      vf v[3];
      vi u;
      for (size_t c = 0; c < 3; c++)
        memcpy (&v[c], a[c], sizeof (vf));
      memcpy (&u, um, sizeof u);
      const vf l = 0.2126f * v[0] + 0.7152f * v[1] + 0.0722f * v[2];
      pack_put (P, K, k, l, v, u, st);
    }
}

/* Copies pixels [x0, x0 + nb) of the row into the block, and gathers the
 * per-pixel extremes and sums that the trimmed fit and the median bracket
 * need (the copy waits on memory, so these cost nothing here); lanes past
 * nb are zero with used = 0 (they are computed and thrown away). */
ALWAYS_INLINE void
pack (const fct_ps_row_t *row, size_t K, size_t x0, size_t nb, const blk_t *P, bool pp,
      pstat_t *st)
{
  const size_t S = row->stride;
  pstat_init (st);
  if (nb == B)
    /* Full blocks in a loop of their own: with the partial block's lane
     * stores in the same loop body, GCC kept l and v in memory (a store and
     * a reload per vector). */
    for (size_t k = 0; k < K; k++)
      {
        vf l, v[3];
        vi u;
        memcpy (&l, row->lum + k * S + x0, sizeof (vf));
        for (size_t c = 0; c < 3; c++)
          memcpy (&v[c], row->rgb + (k * 3 + c) * S + x0, sizeof (vf));
        /* A plain-array loop (vectorised to a zero-extension and a
         * compare); __builtin_convertvector stayed scalar. */
        uint8_t ub[B];
        int32_t um[B];
        memcpy (ub, row->used + k * S + x0, sizeof ub);
        for (int i = 0; i < B; i++)
          um[i] = ub[i] ? -1 : 0;
        memcpy (&u, um, sizeof u);
        if (pp)
          for (size_t a = 0; a < 3; a++)
            memcpy (&P->dir[3 * k + a], row->dirs + (k * 3 + a) * S + x0, sizeof (vf));
        pack_put (P, K, k, l, v, u, st);
      }
  else
    for (size_t k = 0; k < K; k++)
      {
        vf l = vsplat (0.f), v[3] = { l, l, l };
        vi u = visplat (0);
        vf d0 = l, d1 = l, d2 = vsplat (1.f);
        for (size_t i = 0; i < nb; i++)
          {
            l[i] = row->lum[k * S + x0 + i];
            for (size_t c = 0; c < 3; c++)
              v[c][i] = row->rgb[(k * 3 + c) * S + x0 + i];
            u[i] = row->used[k * S + x0 + i] ? -1 : 0;
            if (pp)
              {
                d0[i] = row->dirs[(k * 3 + 0) * S + x0 + i];
                d1[i] = row->dirs[(k * 3 + 1) * S + x0 + i];
                d2[i] = row->dirs[(k * 3 + 2) * S + x0 + i];
              }
          }
        if (pp)
          {
            P->dir[3 * k] = d0;
            P->dir[3 * k + 1] = d1;
            P->dir[3 * k + 2] = d2;
          }
        pack_put (P, K, k, l, v, u, st);
      }
}

/* Direction of light k for the block's lanes. */
ALWAYS_INLINE void
light (const fct_ps_t *ps, const blk_t *P, size_t k, bool pp, vf *lx, vf *ly, vf *lz)
{
  if (pp)
    {
      *lx = P->dir[3 * k];
      *ly = P->dir[3 * k + 1];
      *lz = P->dir[3 * k + 2];
    }
  else
    {
      *lx = vsplat (ps->dir[3 * k]);
      *ly = vsplat (ps->dir[3 * k + 1]);
      *lz = vsplat (ps->dir[3 * k + 2]);
    }
}

/* Per-pixel luminance quantiles trim_low and 1 - trim_high over the K
 * samples: both selections on the same codes of the bracket [min, max]. */
ALWAYS_INLINE void
trim_bounds (const fct_ps_t *ps, const blk_t *P, const pstat_t *pst, vf *tlo_out, vf *thi_out)
{
  const size_t K = ps->k;
  /* Targets: at least nlo samples below the low bound, nhi below the high one. */
  const vi nt[2] = { visplat ((int32_t) ceil (ps->p.trim_low * (double) K)),
                     visplat ((int32_t) floor ((1.0 - ps->p.trim_high) * (double) K)) };
  const vf lo = pst->ylo, hi = pst->yhi, span = hi - lo;
  const vi pos = span > 0.f;
  const vf s = vsel (pos, 256.f / vsel (pos, span, vsplat (1.f)), vsplat (0.f));
  for (size_t k = 0; k < K; k++)
    qput ((P->lum[k] - lo) * s, P->q[0] + k * B);
  qpad (P->q[0], K);
  uint8_t *const q[2] = { P->q[0], P->q[0] };
  vi m[2];
  qselect (q, nt, m, 2, K);
  /* Keep the samples from the bottom of the low quantile's cell to the
   * top of the high one's. */
  *tlo_out = grid (lo, hi, m[0] - 1, 256.f);
  *thi_out = grid (lo, hi, m[1], 256.f);
}

ALWAYS_INLINE void
kernel (const fct_ps_t *ps, const fct_ps_row_t *row, size_t x0, size_t nb,
        const fct_ps_out_t *out, fct_ps_stats_t *st, const blk_t *P, bool pp, const void *tabs)
{
  const size_t K = ps->k, S = row->stride;
  const fct_ps_params_t *p = &ps->p;
  const float cos_min = (float) p->cos_min;
  const bool robust = p->method == FCT_FIT_ROBUST;
  nacc_t A;
  vf bx, by, bz, inv_rho, inv_cs = vsplat (0.f);
  vi fail;

  pstat_t pst;
  if (row->codes)
    pack_codes (row, K, x0, nb, P, &pst, tabs);
  else
    pack (row, K, x0, nb, P, pp, &pst);
  if (row->block) /* the block's consumer (normals.h), while the block is in L1 */
    row->block (row->block_ctx, x0, nb, B, (const float *) P->rgb);

  /* Pass 1: least squares.  LSQ method: b = P y over every light.
   * Robust: over the unsaturated samples between the per-pixel trim_low and
   * (1 - trim_high) quantiles of luminance (found by bisection), so that
   * neither the shadows nor the highlights steer the starting point. */
  if (!robust && !pp)
    {
      bx = by = bz = vsplat (0.f);
      for (size_t k = 0; k < K; k++)
        {
          vf y = P->lum[k];
          bx += ps->pinv[k] * y;
          by += ps->pinv[K + k] * y;
          bz += ps->pinv[2 * K + k] * y;
        }
      fail = visplat (0);
    }
  else
    {
      vf tlo = vsplat (0.f), thi = vsplat (0.f);
      if (robust)
        trim_bounds (ps, P, &pst, &tlo, &thi);
      nacc_zero (&A);
      for (size_t k = 0; k < K; k++)
        {
          vf lx, ly, lz, y = P->lum[k];
          light (ps, P, k, pp, &lx, &ly, &lz);
          const vi in = robust ? P->used[k] & (y >= tlo) & (y <= thi) : visplat (-1);
          if (pp)
            nacc_add (&A, vsel (in, vsplat (1.f), vsplat (0.f)), lx, ly, lz, y);
          else
            nacc_add_far_in (&A, in, ps->lt + 9 * k, y);
        }
      nacc_solve (&A, &bx, &by, &bz, &fail, true);
    }

  /* IRLS passes with Tukey's biweight on the lit, unsaturated samples.
   * The first SCALE_ITERS passes re-estimate the scale: residuals of the
   * previous b (|e| kept in the block, gated-out samples set to FLT_MAX),
   * then sigma = 1.4826 MAD of the gated residuals by bisection, then the
   * weighted normal equations.  Later passes keep that scale and fuse the
   * residual and the accumulation into one pass. */
  if (robust)
    for (int it = 0; it < p->irls_iters; it++)
      {
        const bool rescale = it < SCALE_ITERS;
        const vf pbx = bx, pby = by, pbz = bz;
        inv_rho = inv_len (bx, by, bz);
        /* rho = |b| (0 where b = 0) and the gate n.l > cos_min as
         * b.l > cos_min rho: no product per sample. */
        const vi rpos = inv_rho > 0.f;
        const vf rho = vsel (rpos, 1.f / vsel (rpos, inv_rho, vsplat (1.f)), vsplat (0.f));
        const vf gate = cos_min * rho;
        if (rescale)
          {
            vi ng = visplat (0);
            vf emax = vsplat (0.f), se2 = vsplat (0.f);
            for (size_t k = 0; k < K; k++)
              {
                vf lx, ly, lz, y = P->lum[k];
                light (ps, P, k, pp, &lx, &ly, &lz);
                vf d = pbx * lx + pby * ly + pbz * lz;
                vi g = P->used[k] & (d > gate);
                vf ev = y - d;
                /* |ev| by the sign bit (-0 stays +0 here, which no later
                 * comparison or product tells apart). */
                vf ae = (vf) ((vi) ev & visplat (INT32_MAX));
                P->e[k] = vsel (g, ae, vsplat (FLT_MAX));
                ng -= g;
                se2 += vsel (g, ev * ev, vsplat (0.f));
                emax = vmax (vsel (g, ae, vsplat (0.f)), emax);
              }
            /* MAD by bisection on [0, hi]: count(|e| <= hi) >= ceil(ng/2)
             * holds for hi = max |e| and, by Markov's inequality, for
             * hi = sqrt(2) RMS; the smaller is the tighter bracket. */
            vi half = (ng + 1) >> 1, some = ng > 0;
            vf ngf = vsel (some, __builtin_convertvector (ng, vf), vsplat (1.f));
            vf rms2 = vsel (some, 1.415f * vsqrt (se2 / ngf), vsplat (0.f));
            const vf top = vmin (rms2, emax);
            const vi tpos = top > 0.f;
            const vf ts = vsel (tpos, 256.f / vsel (tpos, top, vsplat (1.f)), vsplat (0.f));
            /* Gated-out samples (FLT_MAX) get code 255, counted nowhere
             * (with ts = 0, top = 0 and the result is 0 whatever the count). */
            for (size_t k = 0; k < K; k++)
              qput (P->e[k] * ts, P->q[0] + k * B);
            qpad (P->q[0], K);
            vi m;
            qselect (P->q, &half, &m, 1, K);
            const vf mhi = grid (vsplat (0.f), top, m, 256.f);
            const float c = (float) p->tukey_c, fl = (float) p->sigma_floor;
            const float rel = (float) p->sigma_rel;
            vf sg = 1.4826f * mhi, smin = fl + rel * rho;
            sg = vmax (sg, smin);
            inv_cs = 1.f / (c * sg);
          }
        nacc_zero (&A);
        for (size_t k = 0; k < K; k++)
          {
            vf lx, ly, lz, y = P->lum[k];
            light (ps, P, k, pp, &lx, &ly, &lz);
            vf ev;
            if (rescale)
              ev = P->e[k];
            else
              {
                vf d = pbx * lx + pby * ly + pbz * lz;
                vi g = P->used[k] & (d > gate);
                ev = vsel (g, y - d, vsplat (FLT_MAX));
              }
            vf t = ev * inv_cs;
            t = 1.f - t * t; /* ev = FLT_MAX (gated out) gives -inf: weight 0 */
            vf w = vsel (t > 0.f, t * t, vsplat (0.f));
            if (pp)
              nacc_add (&A, w, lx, ly, lz, y);
            else
              nacc_add_far (&A, w, ps->lt + 9 * k, y);
          }
        nacc_solve (&A, &bx, &by, &bz, &fail, false);
      }

  /* Final pass: classify, keep, RGB albedo for the fixed normal, residual
   * and specular products. */
  inv_rho = inv_len (bx, by, bz);
  vf cs;
  for (int i = 0; i < B; i++)
    {
      float rho = inv_rho[i] > 0.f ? 1.f / inv_rho[i] : 0.f;
      /* Without IRLS passes, the outlier test uses the floor scale. */
      float sfl = (float) (p->tukey_c * (p->sigma_floor + p->sigma_rel * rho));
      cs[i] = !robust ? FLT_MAX : (p->irls_iters > 0 ? 1.f / inv_cs[i] : sfl);
    }
  const vf zero = vsplat (0.f);
  vi nsh = visplat (0), nhl = nsh, nsat = nsh, nkeep = nsh;
  vf se2 = zero, spec = zero, ymax = vsplat (-FLT_MAX), ss = zero, sr = zero, sg = zero,
     sb = zero;
  for (size_t k = 0; k < K; k++)
    {
      vf lx, ly, lz, y = P->lum[k];
      light (ps, P, k, pp, &lx, &ly, &lz);
      vf d = bx * lx + by * ly + bz * lz;
      vf s = d * inv_rho;
      vf e = y - d;
      vi lit = s > cos_min;
      vi sat = ~P->used[k];
      vi hl = sat | (lit & (e > cs));
      vi sh = ~sat & (~lit | (e < -cs));
      vi keep = robust ? ~(hl | sh) : visplat (-1);
      if (nb == B)
        {
          /* Straight into the row (failed pixels are cleared below). */
          vu8 b8 = __builtin_convertvector (keep & 1, vu8);
          memcpy (row->used + k * S + x0, &b8, sizeof b8);
        }
      else
        P->used[k] = keep;
      nsh -= sh;
      nhl -= hl;
      nsat -= sat;
      nkeep -= keep;
      se2 += vsel (keep, e * e, zero);
      vf er = vsel (lit, e, zero);
      spec = vmax (er, spec);
      ymax = vmax (y, ymax);
      vf ks = vsel (keep, s, zero);
      ss += ks * s;
      sr += ks * P->rgb[k];
      sg += ks * P->rgb[K + k];
      sb += ks * P->rgb[2 * K + k];
    }

  /* Per-pixel results, lane-wise: the same IEEE operations per lane as a
   * pixel at a time (division and square root are exactly rounded either
   * way), so the same values; the maps' pixels interleaved by store3.  Then
   * the statistics (in lane order: sum_rms is a double sum) and the
   * published specular (a double pow per pixel) one pixel at a time. */
  const float black = (float) p->spec_black;
  const vi failed_m = fail | (nkeep < 3) | ~(inv_rho > 0.f) | ~(ss > 0.f);
  const vi kpos = nkeep > 0;
  const vf nkf = __builtin_convertvector (nkeep, vf);
  const vf rms = vsel (kpos, vsqrt (se2 / vsel (kpos, nkf, vsplat (1.f))), zero);
  if (out->normal)
    store3 (out->normal + 3 * x0, vsel (failed_m, zero, bx * inv_rho),
            vsel (failed_m, zero, by * inv_rho), vsel (failed_m, vsplat (1.f), bz * inv_rho), nb);
  if (out->albedo)
    {
      const vf inv = vsel (failed_m, zero, 1.f / vsel (failed_m, vsplat (1.f), ss));
      store3 (out->albedo + 3 * x0, sr * inv, sg * inv, sb * inv, nb);
    }
  if (out->residual)
    store3 (out->residual + 3 * x0, rms, nkf / (float) K,
            __builtin_convertvector (nsh, vf) / (float) K, nb);
  if (out->spec_res)
    {
      const vf sp = vsel (failed_m, zero, spec);
      memcpy (out->spec_res + x0, &sp, nb * sizeof (float));
    }
  if (out->spec_max)
    {
      /* NaN or below the black point: 0 */
      const vf m = vsel (ymax > 1.f, vsplat (1.f), ymax);
      const vi on = m > ps->lin_black;
      vf g = (srgb_enc (vsel (on, m, vsplat (1.f))) - black) / (1.f - black);
      g = vsel (on, vmin (vmax (g, zero), vsplat (1.f)), zero);
      memcpy (out->spec_max + x0, &g, nb * sizeof (float));
    }
  for (size_t i = 0; i < nb; i++)
    {
      const bool failed = failed_m[i] != 0;
      st->pixels++;
      st->samples += K;
      st->shadow += (uint64_t) nsh[i];
      st->highlight += (uint64_t) nhl[i];
      st->saturated += (uint64_t) nsat[i];
      if (failed)
        st->failed++;
      else
        {
          st->sum_rms += rms[i];
          double hb = rms[i] / FCT_PS_HIST_STEP;
          size_t bin = hb < FCT_PS_HIST_BINS ? (size_t) hb : FCT_PS_HIST_BINS;
          st->hist[bin]++;
        }
    }
  /* A failed pixel keeps nothing: its flags cleared in the row (full
   * blocks wrote theirs in the final pass; a partial block writes here). */
  int32_t any_failed = 0;
  for (int i = 0; i < B; i++)
    any_failed |= failed_m[i];
  if (nb < B || any_failed)
    for (size_t k = 0; k < K; k++)
      {
        uint8_t *u = row->used + k * S + x0;
        for (size_t i = 0; i < nb; i++)
          if (failed_m[i])
            u[i] = 0;
          else if (nb < B)
            u[i] = (uint8_t) (P->used[k][i] & 1);
      }

  /* Median projection per channel, the three channels together: the cell
   * of the median among 256 of the bracket on codes (qselect), then
   * MEDIAN_STEPS - 8 float bisection steps inside it, on the grid of
   * 2^MEDIAN_STEPS cells of the bracket (the precision of MEDIAN_STEPS
   * float steps). */
  if (out->median)
    {
      const vi half = visplat ((int32_t) ((K + 1) / 2));
      const vi hv[3] = { half, half, half };
      const vf *v[3] = { P->rgb, P->rgb + K, P->rgb + 2 * K };
      vf lo[3], hi[3];
      for (size_t c = 0; c < 3; c++)
        {
          vf l = pst.clo[c], h = pst.chi[c], sum = pst.csum[c];
          /* For non-negative samples the median is at most twice the mean
           * (Markov), a much tighter bracket than the maximum when a
           * highlight is among them. */
          vf m2 = 2.f * sum / (float) K;
          vi nonneg = l >= 0.f;
          hi[c] = vsel (nonneg & (m2 < h), m2, h);
          lo[c] = vsel (nonneg, zero, l);
          const vf span = hi[c] - lo[c];
          const vi pos = span > 0.f;
          const vf s = vsel (pos, 256.f / vsel (pos, span, vsplat (1.f)), vsplat (0.f));
          for (size_t k = 0; k < K; k++)
            qput ((v[c][k] - lo[c]) * s, P->q[c] + k * B);
          qpad (P->q[c], K);
        }
      vi m[3];
      qselect (P->q, hv, m, 3, K);
      /* On the fine grid: the count reaches half at mhi, not at mlo. */
      const int fine = 1 << (MEDIAN_STEPS - 8);
      const float cells = (float) (256 * fine);
      vi mlo[3], mhi[3];
      for (size_t c = 0; c < 3; c++)
        {
          mhi[c] = m[c] * fine;
          mlo[c] = mhi[c] - fine;
        }
      for (int h = fine / 2; h >= 1; h >>= 1)
        {
          vi mid[3], cnt[3] = { visplat (0), visplat (0), visplat (0) };
          vf t[3];
          for (size_t c = 0; c < 3; c++)
            {
              mid[c] = mlo[c] + h;
              t[c] = grid (lo[c], hi[c], mid[c], cells);
            }
          for (size_t k = 0; k < K; k++)
            for (size_t c = 0; c < 3; c++)
              cnt[c] = cnt_le (cnt[c], v[c][k], t[c]);
          for (size_t c = 0; c < 3; c++)
            {
              vi up = cnt[c] >= half;
              mhi[c] = vseli (up, mid[c], mhi[c]);
              mlo[c] = vseli (up, mlo[c], mid[c]);
            }
        }
      for (size_t c = 0; c < 3; c++)
        {
          const vf med = grid (lo[c], hi[c], mhi[c], cells);
          for (size_t i = 0; i < nb; i++)
            out->median[3 * (x0 + i) + c] = med[i];
        }
    }
}

/* The row in blocks of B pixels. */
static void
fit_row (const fct_ps_t *ps, const fct_ps_row_t *row, const fct_ps_out_t *out, fct_ps_stats_t *st,
         float *scratch)
{
  const size_t K = ps->k;
  float *base = (float *) (((uintptr_t) scratch + 63) & ~(uintptr_t) 63);
  blk_t P = { (vf *) base, (vi *) (base + K * B), (vf *) (base + 2 * K * B),
              (vf *) (base + 5 * K * B), (vf *) (base + 6 * K * B), { NULL } };
  /* The code arrays after the 9 K vectors: (K + 3) / 4 groups of 4 B bytes
   * (B floats) each. */
  const size_t G = (K + 3) / 4;
  for (int j = 0; j < 3; j++)
    P.q[j] = (uint8_t *) (base + 9 * K * B + (size_t) j * G * B);
#if B == 16 && defined(__AVX512VBMI__)
  /* The byte-plane tables of the row's code table (1.4 KiB, built per row:
   * next to nothing beside the row's fit). */
  fct_codes_vbmi_t T;
  if (row->codes)
    fct_codes_vbmi_init (&T, row->cx->lut);
  const void *tabs = &T;
#else
  const void *tabs = NULL;
#endif
  for (size_t x0 = 0; x0 < row->n; x0 += B)
    {
      size_t nb = row->n - x0 < B ? row->n - x0 : B;
      if (row->dirs)
        kernel (ps, row, x0, nb, out, st, &P, true, tabs);
      else
        kernel (ps, row, x0, nb, out, st, &P, false, tabs);
    }
}

#undef vsel
#undef vsplat
#undef vmin
#undef vmax
#undef pack_put
#undef visplat
#undef nacc_zero
#undef nacc_add
#undef nacc_add_far
#undef nacc_add_far_in
#undef nacc_solve
#undef inv_len
#undef vsqrt
#undef pack
#undef pack_codes
#undef pstat_init
#undef light
#undef trim_bounds
#undef kernel
#undef fit_row
#undef cnt_le
#undef vq8
#undef vq8u
#undef vseli
#undef qput
#undef qpad
#undef qcount
#undef qselect
#undef grid
#undef store3
#undef srgb_enc
#undef vf
#undef vi
#undef vu8
#undef nacc_t
#undef blk_t
#undef pstat_t
