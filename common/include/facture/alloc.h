/* alloc.h: bounded, checked allocation.
 *
 * Every size that comes from outside (an image header, a frame, a file) is
 * capped and every product is checked before memory is asked for
 * (STYLE.md 8).  Image-sized allocations can fail; they surface as
 * FCT_ENOMEM with a message naming what was being allocated (STYLE.md 9).
 */
#ifndef FACTURE_ALLOC_H
#define FACTURE_ALLOC_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Largest image side accepted anywhere (pixels). */
#define FCT_MAX_DIM 65536
/* Largest single allocation (bytes): 16 GiB.  Configuration may lower it. */
#define FCT_MAX_ALLOC ((size_t) 16 << 30)

/* *out = a * b; returns false on overflow. */
static inline bool
fct_size_mul (size_t a, size_t b, size_t *out)
{
  return !__builtin_mul_overflow (a, b, out);
}

/* *out = a * b * c; returns false on overflow. */
static inline bool
fct_size_mul3 (size_t a, size_t b, size_t c, size_t *out)
{
  size_t ab;
  return fct_size_mul (a, b, &ab) && fct_size_mul (ab, c, out);
}

/* malloc(n * size) with the product checked against FCT_MAX_ALLOC.
 * `what` names the buffer for the message ("strip of 90 images").
 * Caller owns the result; free with free().  NULL with *err set on failure. */
void *fct_alloc_array (size_t n, size_t size, const char *what, fct_err_t *err);

/* As fct_alloc_array, zero-filled. */
void *fct_calloc_array (size_t n, size_t size, const char *what, fct_err_t *err);

/* Bytes of peak resident memory of this process so far (VmHWM), 0 if unknown. */
size_t fct_peak_rss_bytes (void);

#ifdef __cplusplus
}
#endif
#endif
