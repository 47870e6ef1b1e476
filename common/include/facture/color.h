/* color.h: sRGB <-> linear light (IEC 61966-2-1 piecewise curve).
 *
 * Photometry is done in linear light (DESIGN.md 3): JPEG/PNG8 inputs are
 * sRGB and are linearised on read; display outputs are encoded back.
 */
#ifndef FACTURE_COLOR_H
#define FACTURE_COLOR_H

#include <stddef.h>

#ifdef __cplusplus
extern "C"
{
#endif

  float fct_srgb_to_linear (float v);
  float fct_linear_to_srgb (float v);

  /* In place over n values.  fct_srgb_to_linear_n is exact for values that
   * came from 8-bit codes (it uses a 256-entry table for those) and falls back
   * to the formula otherwise. */
  void fct_srgb_to_linear_n (float *v, size_t n);
  void fct_linear_to_srgb_n (float *v, size_t n);

#ifdef __cplusplus
}
#endif
#endif
