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

  CHECK (fct_peak_rss_bytes () > 0);
  return fct_check_done ();
}
