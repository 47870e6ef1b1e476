/* args.c: option values (facture/args.h).  strtol alone takes "" as 0,
 * skips leading blanks and clamps on overflow; these checks refuse all
 * three. */
#include "facture/args.h"

#include <ctype.h>
#include <errno.h>
#include <stdlib.h>

int
fct_arg_long (const char *s, long lo, long hi, long *out)
{
  if (!s || !*s || isspace ((unsigned char)*s))
    return -1;
  char *end = NULL;
  errno = 0;
  long v = strtol (s, &end, 10);
  if (errno != 0 || *end != '\0' || v < lo || v > hi)
    return -1;
  *out = v;
  return 0;
}

int
fct_arg_int (const char *s, int lo, int hi, int *out)
{
  long v;
  if (fct_arg_long (s, lo, hi, &v) != 0)
    return -1;
  *out = (int)v;
  return 0;
}
