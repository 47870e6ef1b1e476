/* image_conv.c: what the two image backends share (image_conv.h says what
 * and why).  Stateless: it is in fct_common_core, of which the binaries
 * and the image module each have a copy. */
#include "image_conv.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <sys/stat.h>

#include "facture/color.h"
#include "facture/cpu.h"

static uint32_t
f2u (float f)
{
  uint32_t u;
  memcpy (&u, &f, sizeof u);
  return u;
}

static float
u2f (uint32_t u)
{
  float f;
  memcpy (&f, &u, sizeof f);
  return f;
}

int
fct_conv_check_image_file (const char *path, fct_err_t *err)
{
  struct stat st;
  if (stat (path, &st) != 0)
    return fct_err_errno (err, errno, "%s: cannot open image", path);
  if (!S_ISREG (st.st_mode))
    return fct_err_set (err, FCT_EINVAL, "%s: not a regular file, expected an image", path);
  if (st.st_size == 0)
    return fct_err_set (err, FCT_EFORMAT, "%s: empty file, expected an image; re-copy it", path);
  return 0;
}

int
fct_conv_srgb_table (float **table, size_t *len, fct_err_t *err)
{
  const uint32_t base = f2u (ldexpf (1.0f, -FCT_CONV_SRGB_EXP0)) >> FCT_CONV_SRGB_SHIFT;
  const uint32_t top = f2u (1.0f) >> FCT_CONV_SRGB_SHIFT;
  size_t n = (size_t)(top - base + 2);
  float *t = malloc (n * sizeof *t);
  if (!t)
    return fct_err_set (err, FCT_ENOMEM, "no memory for the sRGB table");
  for (size_t i = 0; i < n; i++)
    {
      float v = u2f ((base + (uint32_t)i) << FCT_CONV_SRGB_SHIFT);
      t[i] = fct_linear_to_srgb (v < 1.0f ? v : 1.0f);
    }
  *table = t;
  *len = n;
  return 0;
}

uint16_t
fct_conv_half1 (float f)
{
  const uint32_t x = f2u (f);
  const uint16_t sign = (uint16_t)((x >> 16) & 0x8000u);
  const uint32_t ax = x & 0x7fffffffu;
  if (ax >= 0x7f800000u) /* inf, or NaN made quiet with its payload's top bits (F16C's rule) */
    return (uint16_t)(sign | 0x7c00u | (ax > 0x7f800000u ? 0x200u | ((ax >> 13) & 0x3ffu) : 0));
  if (ax >= 0x477ff000u) /* 65520 and up round to inf */
    return (uint16_t)(sign | 0x7c00u);
  if (ax >= 0x38800000u) /* a normal half: rebias the exponent, round 13 bits away */
    {
      uint32_t r = ax - 0x38000000u;
      r += 0xfffu + ((r >> 13) & 1u);
      return (uint16_t)(sign | (r >> 13));
    }
  if (ax < 0x33000000u) /* below 2^-25: 0 (2^-25 itself is the tie, below) */
    return sign;
  /* A subnormal half: the value in units of 2^-24, rounded to even. */
  const uint32_t m = (ax & 0x7fffffu) | 0x800000u;
  const int shift = 126 - (int)(ax >> 23); /* 14..24 */
  const uint32_t half = 1u << (shift - 1), rem = m & ((1u << shift) - 1u);
  uint32_t q = m >> shift;
  if (rem > half || (rem == half && (q & 1u)))
    q++;
  return (uint16_t)(sign | q);
}

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
__attribute__ ((target ("avx,f16c"))) static void
half_f16c (const float *src, uint16_t *dst, size_t n)
{
  size_t i = 0;
  for (; i + 8 <= n; i += 8)
    _mm_storeu_si128 ((__m128i *)(void *)(dst + i),
                      _mm256_cvtps_ph (_mm256_loadu_ps (src + i), _MM_FROUND_TO_NEAREST_INT));
  for (; i < n; i++)
    dst[i] = (uint16_t)_mm_extract_epi16 (
        _mm_cvtps_ph (_mm_set_ss (src[i]), _MM_FROUND_TO_NEAREST_INT), 0);
}
#define HAVE_F16C_PATH 1
#endif

bool
fct_conv_have_f16c (void)
{
  return fct_cpu_has_f16c ();
}

void
fct_conv_half (bool f16c, const float *src, uint16_t *dst, size_t n)
{
#ifdef HAVE_F16C_PATH
  if (f16c)
    {
      half_f16c (src, dst, n);
      return;
    }
#else
  (void)f16c;
#endif
  for (size_t i = 0; i < n; i++)
    dst[i] = fct_conv_half1 (src[i]);
}
