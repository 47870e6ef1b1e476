/* codes_vbmi.h (private to worker/src: stack.c and normals.c): the table
 * lookups of the compact strip's 8-bit codes (fit.h, fct_strip_codes_t)
 * for AVX-512 CPUs with VBMI, by byte permutes instead of gathers.
 *
 * Why: converting a code is lut[code] (a float of a 256-entry table) times
 * the flat-field multiplier.  With gathers, 16 lookups cost one
 * vgatherdps (16 loads): in the kernel's block copy they were most of the
 * conversion, which then cost as much as the copy of the float strip from
 * memory it replaced (ps_kernel: 5.39 against 5.31 ns per sample).  VBMI's
 * two-source byte permute (vpermi2b) looks up 64 bytes in a 128-byte
 * table per instruction: the table is kept as 4 byte planes (byte j of
 * every float), so the 48 codes of 16 pixels (RGB interleaved, one 48-byte
 * load) get all 4 bytes of their 48 floats in 8 permutes and 4 blends (the
 * code's top bit picks the upper or lower 128 entries), and 6 more
 * permutes and 3 blends put each channel's 16 floats together, lane p
 * = pixel p.  The saturation flag (a code of 255 in any channel) comes
 * from one byte compare of the same load.  The values are the table's
 * bits, so the results are those of the gather path exactly.
 *
 * The tables (1.4 KiB: planes and the channel picks) are built once per
 * table by codes_vbmi_init in portable C; codes_vbmi_lut is inlined into
 * functions compiled for "arch=x86-64-v4,avx512vbmi" (a caller without
 * VBMI in its target cannot inline it) and must run only where
 * __builtin_cpu_supports ("avx512vbmi") says so.
 */
#ifndef FACTURE_CODES_VBMI_H
#define FACTURE_CODES_VBMI_H

#include <stdint.h>
#include <string.h>

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#include <immintrin.h>
#define FCT_HAVE_CODES_VBMI 1

/* The compact strip's 48 interleaved codes of 16 pixels (RGB), widened to
 * 32-bit lanes in three AVX-512 registers w0, w1, w2: channel c's 16 lanes
 * (pixel p = lane p) are permutex2var (permutex2var (w0, CODES_DEINT1[c],
 * w1), CODES_DEINT2[c], w2) — lanes 3p + c, first from registers 0 and 1,
 * then the rest from 2.  Shared by the read pass (stack.c) and the
 * kernel's block copy (normals_kernel.h); load with _mm512_loadu_si512. */
static const int32_t CODES_DEINT1[3][16] = {
  { 0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 0, 0, 0, 0, 0 },
  { 1, 4, 7, 10, 13, 16, 19, 22, 25, 28, 31, 0, 0, 0, 0, 0 },
  { 2, 5, 8, 11, 14, 17, 20, 23, 26, 29, 0, 0, 0, 0, 0, 0 },
};
static const int32_t CODES_DEINT2[3][16] = {
  { 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 17, 20, 23, 26, 29 },
  { 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 18, 21, 24, 27, 30 },
  { 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 16, 19, 22, 25, 28, 31 },
};

#define FCT_VBMI_TARGET "arch=x86-64-v4,avx512vbmi"

typedef struct {
  uint8_t plane[4][256] __attribute__ ((aligned (64))); /* byte j of lut[i] */
  /* channel c: bytes 4p, 4p + 1 of lane p from planes 0, 1 (pick[c][0]),
   * bytes 4p + 2, 4p + 3 from planes 2, 3 (pick[c][1]); index 3p + c is
   * the code of pixel p, channel c; + 64 selects the second source */
  uint8_t pick[3][2][64] __attribute__ ((aligned (64)));
} fct_codes_vbmi_t;

static inline void
fct_codes_vbmi_init (fct_codes_vbmi_t *T, const float *lut)
{
  for (int i = 0; i < 256; i++)
    {
      uint32_t u;
      memcpy (&u, &lut[i], sizeof u);
      for (int j = 0; j < 4; j++)
        T->plane[j][i] = (uint8_t) (u >> (8 * j));
    }
  memset (T->pick, 0, sizeof T->pick);
  for (int c = 0; c < 3; c++)
    for (int p = 0; p < 16; p++)
      {
        T->pick[c][0][4 * p] = (uint8_t) (3 * p + c);
        T->pick[c][0][4 * p + 1] = (uint8_t) (64 + 3 * p + c);
        T->pick[c][1][4 * p + 2] = (uint8_t) (3 * p + c);
        T->pick[c][1][4 * p + 3] = (uint8_t) (64 + 3 * p + c);
      }
}

/* out[c] lane p = lut[q[3p + c]] for the 16 pixels of the 48 code bytes at
 * q (exactly 48 bytes are read); returns the mask of pixels with a code
 * 255 in some channel. */
static inline __attribute__ ((always_inline, target (FCT_VBMI_TARGET))) __mmask16
fct_codes_vbmi_lut (const fct_codes_vbmi_t *T, const uint8_t *q, __m512 out[3])
{
  const __m512i raw = _mm512_maskz_loadu_epi8 ((__mmask64) 0xffffffffffffull, q);
  const __mmask64 top = _mm512_movepi8_mask (raw);
  __m512i b[4];
  for (int j = 0; j < 4; j++)
    {
      const __m512i *P = (const __m512i *) T->plane[j];
      const __m512i lo = _mm512_permutex2var_epi8 (_mm512_load_si512 (P), raw,
                                                   _mm512_load_si512 (P + 1));
      const __m512i hi = _mm512_permutex2var_epi8 (_mm512_load_si512 (P + 2), raw,
                                                   _mm512_load_si512 (P + 3));
      b[j] = _mm512_mask_blend_epi8 (top, lo, hi);
    }
  for (int c = 0; c < 3; c++)
    {
      const __m512i v01 = _mm512_permutex2var_epi8 (
        b[0], _mm512_load_si512 ((const __m512i *) T->pick[c][0]), b[1]);
      const __m512i v23 = _mm512_permutex2var_epi8 (
        b[2], _mm512_load_si512 ((const __m512i *) T->pick[c][1]), b[3]);
      out[c] = _mm512_castsi512_ps (
        _mm512_mask_blend_epi8 ((__mmask64) 0xccccccccccccccccull, v01, v23));
    }
  uint64_t s = _mm512_cmpeq_epi8_mask (raw, _mm512_set1_epi8 ((char) 0xff));
  s |= (s >> 1) | (s >> 2);
  return (__mmask16) _pext_u64 (s, 0x249249249249ull);
}
#endif

#endif
