/* Unit tests of facture/alloc.h. */
#include <stdint.h>
#include <stdlib.h>

#include "check.h"
#include "facture/alloc.h"

int
main (void)
{
  size_t out;
  CHECK (fct_size_mul (3, 4, &out) && out == 12);
  CHECK (!fct_size_mul (SIZE_MAX / 2 + 1, 2, &out));
  CHECK (fct_size_mul3 (4896, 3263, 90, &out) && out == (size_t) 4896 * 3263 * 90);
  CHECK (!fct_size_mul3 (SIZE_MAX / 4, 4, 4, &out));

  fct_err_t err;
  fct_err_clear (&err);
  void *p = fct_alloc_array (SIZE_MAX / 8, 16, "huge", &err);
  CHECK (p == NULL && err.code == FCT_ENOMEM);

  fct_err_clear (&err);
  p = fct_alloc_array (FCT_MAX_ALLOC / 4 + 1, 4, "over cap", &err);
  CHECK (p == NULL && err.code == FCT_ENOMEM);

  fct_err_clear (&err);
  unsigned char *z = fct_calloc_array (1000, 3, "small", &err);
  REQUIRE (z);
  int all_zero = 1;
  for (int i = 0; i < 3000; i++)
    all_zero &= z[i] == 0;
  CHECK (all_zero);
  free (z);

  /* Large buffers take the huge-page path (alloc.c): still zero-filled
   * when the memory is a freed dirty block handed out again (after a
   * larger block was freed, glibc serves blocks of this size from its
   * heap and reuses them), and usable to their last byte. */
  free (fct_alloc_array ((size_t)20 << 20, 1, "larger", &err));
  size_t big = ((size_t)5 << 20) + 12345;
  for (int round = 0; round < 3; round++)
    {
      fct_err_clear (&err);
      unsigned char *d = fct_alloc_array (big, 1, "large", &err);
      REQUIRE (d);
      volatile unsigned char *dirty = d; /* volatile: no store is left out */
      for (size_t i = 0; i < big; i++)
        dirty[i] = 0xa5;
      free (d);
      unsigned char *c = fct_calloc_array (big / 3 + 1, 3, "large zeroed", &err);
      REQUIRE (c);
      size_t nonzero = 0;
      for (size_t i = 0; i < big; i++)
        nonzero += c[i] != 0;
      CHECK_MSG (nonzero == 0, "round %d: %zu bytes of a large calloc are not zero", round,
                 nonzero);
      c[big - 1] = 1;
      free (c);
    }

  CHECK (fct_peak_rss_bytes () > 0);
  return fct_check_done ();
}
