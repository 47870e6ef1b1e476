/* fuzz_lp.c: libFuzzer target for the LP parser (facture/lp.h).
 *
 * Beyond "no crash, no leak, no out-of-bounds access" (ASan/UBSan), the
 * properties checked on every accepted input: 1..FCT_LP_MAX entries, every
 * direction of unit length and finite, every name non-empty with no tab or
 * line break and no doubled, leading or trailing space (names are joined
 * from tokens by single spaces); a refused input leaves the result empty
 * and an error message set.
 *
 * Build: cmake -DFCT_FUZZ=ON -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++;
 * run: build/bin/fuzz_lp tests/fuzz/corpus_lp -max_total_time=60.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "facture/lp.h"

int LLVMFuzzerTestOneInput (const uint8_t *data, size_t size);

int
LLVMFuzzerTestOneInput (const uint8_t *data, size_t size)
{
  fct_lp_t lp = { 0 };
  fct_err_t err;
  fct_err_clear (&err);
  int rc = fct_lp_parse ((const char *)data, size, "fuzz.lp", &lp, &err);
  if (rc != 0)
    {
      if (lp.count != 0 || lp.entries != NULL || err.code == FCT_OK || err.msg[0] == '\0')
        abort ();
      return 0;
    }
  if (lp.count < 1 || lp.count > FCT_LP_MAX || !lp.entries)
    abort ();
  for (size_t i = 0; i < lp.count; i++)
    {
      const fct_lp_entry_t *e = &lp.entries[i];
      double l = fct_vec3_len (e->dir);
      if (!isfinite (l) || fabs (l - 1) > 1e-9)
        abort ();
      size_t n = strlen (e->name);
      if (n == 0 || strpbrk (e->name, "\t\r\n") || e->name[0] == ' ' || e->name[n - 1] == ' '
          || strstr (e->name, "  "))
        abort ();
      (void)fct_lp_basename (e->name);
    }
  fct_lp_free (&lp);
  return 0;
}
