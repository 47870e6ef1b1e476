/* Unit tests of facture/args.h: what strtol alone would let through. */
#include <limits.h>

#include "check.h"
#include "facture/args.h"

int
main (void)
{
  long v = 7;
  CHECK (fct_arg_long ("42", 0, 100, &v) == 0 && v == 42);
  CHECK (fct_arg_long ("-3", -5, 5, &v) == 0 && v == -3);
  CHECK (fct_arg_long ("+8", 0, 9, &v) == 0 && v == 8);
  CHECK (fct_arg_long ("0", 0, 0, &v) == 0 && v == 0);
  /* Bounds are inclusive. */
  CHECK (fct_arg_long ("100", 0, 100, &v) == 0 && v == 100);
  v = 7;
  CHECK (fct_arg_long ("101", 0, 100, &v) == -1 && v == 7);
  CHECK (fct_arg_long ("-1", 0, 100, &v) == -1 && v == 7);
  /* Not numbers, or not only numbers: *out stays. */
  CHECK (fct_arg_long (NULL, 0, 100, &v) == -1 && v == 7);
  CHECK (fct_arg_long ("", 0, 100, &v) == -1 && v == 7);
  CHECK (fct_arg_long (" 5", 0, 100, &v) == -1 && v == 7);
  CHECK (fct_arg_long ("5 ", 0, 100, &v) == -1 && v == 7);
  CHECK (fct_arg_long ("12x", 0, 100, &v) == -1 && v == 7);
  CHECK (fct_arg_long ("0x10", 0, 100, &v) == -1 && v == 7);
  CHECK (fct_arg_long ("1e3", 0, 10000, &v) == -1 && v == 7);
  /* Beyond a long: refused, not clamped to LONG_MAX. */
  CHECK (fct_arg_long ("99999999999999999999999", 0, LONG_MAX, &v) == -1 && v == 7);
  CHECK (fct_arg_long ("-99999999999999999999999", LONG_MIN, 0, &v) == -1 && v == 7);

  int n = 3;
  CHECK (fct_arg_int ("2048", 1, 4096, &n) == 0 && n == 2048);
  CHECK (fct_arg_int ("4097", 1, 4096, &n) == -1 && n == 2048);
  CHECK (fct_arg_int ("", 1, 4096, &n) == -1 && n == 2048);
  return fct_check_done ();
}
