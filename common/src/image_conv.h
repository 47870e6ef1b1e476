/* image_conv.h: what the two image backends share, the OpenImageIO
 * adapter (image_oiio.cpp) and Facture's own (image_native.c): the
 * writers' value conversions, so that a map comes out with the same codes
 * whichever of the two writes it.  Private to libfacture-common; the code is in
 * image_conv.c (fct_common_core: stateless, linked into the binaries and
 * into the image module alike).
 *
 * Integer outputs: a value is clamped to [0, 1] (NaN -> 0), scaled and
 * rounded to the nearest code, ties to even (fct_conv_code).  sRGB
 * outputs go through a table on the float's bits (fct_conv_srgb_table,
 * fct_conv_srgb): SRGB_BINS bins per power of two from 2^-21 to 1 hold the
 * exact curve (fct_linear_to_srgb) at their lower edges, and a value is
 * interpolated linearly between its bin's edges (the mantissa is linear
 * within a binade).  The interpolation error is below 0.005 of a 16-bit
 * code everywhere (curvature term f'' h^2 / 8 with h = v / 2048, and the
 * small slope change at the curve's knee at 0.0031308), so the stored code
 * is the nearest one except for values within 0.005 of a half-code, which
 * may round to the other neighbour.  Below 2^-21 every code is 0 (65535 *
 * 12.92 * 2^-21 = 0.40).  43 009 floats, ~2 ns a value instead of a pow.
 *
 * And the checks both backends' readers make before the format is known.
 *
 * Half floats: rounding to nearest even, OpenEXR's (Imath's) rule, by the
 * F16C instruction 8 values at a time where the CPU has it (every x86-64
 * since 2012), else by a scalar conversion with the same results
 * (unit.image compares the two over a sweep of float bit patterns).
 */
#ifndef FACTURE_IMAGE_CONV_H
#define FACTURE_IMAGE_CONV_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "facture/err.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_CONV_SRGB_EXP0 21
#define FCT_CONV_SRGB_SHIFT 12 /* 23 - 12 = 11 mantissa bits: 2048 bins a binade */

  /* The sRGB table (see above), *len floats.  Caller owns *table (free). */
  int fct_conv_srgb_table (float **table, size_t *len, fct_err_t *err);

  /* Whether fct_conv_half may use F16C on this CPU (a CPUID query: ask
   * once per writer, not per call). */
  bool fct_conv_have_f16c (void);
  /* n floats to halves, nearest even: by F16C when f16c (which must come
   * from fct_conv_have_f16c), else by fct_conv_half1. */
  void fct_conv_half (bool f16c, const float *src, uint16_t *dst, size_t n);
  /* The scalar conversion (what fct_conv_half does without F16C). */
  uint16_t fct_conv_half1 (float f);

  static inline float
  fct_conv_clamp01 (float v)
  {
    return v > 0.0f ? (v < 1.0f ? v : 1.0f) : 0.0f; /* NaN -> 0 */
  }

  /* The nearest integer code of x in [0, 65535], ties to even: what lrintf
   * gives in the default rounding mode, by adding and removing 1.5 * 2^23
   * (the sum's ulp is 1), which the compiler can vectorise where it cannot
   * vectorise lrintf.  Exact: x has at most 16 integer bits. */
  static inline unsigned
  fct_conv_code (float x)
  {
    const float magic = 12582912.0f;
    return (unsigned)((x + magic) - magic);
  }

  /* Linear v, already in [0, 1], to its sRGB value through the table. */
  static inline float
  fct_conv_srgb (const float *t, float v)
  {
    const float lo = 1.0f / (float)(1 << FCT_CONV_SRGB_EXP0); /* 2^-21 */
    if (v < lo)
      return 0.0f;
    uint32_t b, l;
    memcpy (&b, &v, sizeof b);
    memcpy (&l, &lo, sizeof l);
    const uint32_t i = (b >> FCT_CONV_SRGB_SHIFT) - (l >> FCT_CONV_SRGB_SHIFT);
    const float frac = (float)(b & ((1u << FCT_CONV_SRGB_SHIFT) - 1))
                       * (1.0f / (float)(1u << FCT_CONV_SRGB_SHIFT));
    return t[i] + (t[i + 1] - t[i]) * frac;
  }

  /* The checks of both backends' readers before the format is known:
   * the file exists (FCT_ENOENT...), is a regular file (FCT_EINVAL) and is
   * not empty (FCT_EFORMAT), with messages naming it. */
  int fct_conv_check_image_file (const char *path, fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
