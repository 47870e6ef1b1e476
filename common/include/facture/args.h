/* args.h: the values of command-line options, parsed one way for every
 * program (the CLI verbs and the daemons), so that "", "12x", " 5" and
 * numbers beyond the type are refused everywhere alike.  The caller names
 * the option in its own message. */
#ifndef FACTURE_ARGS_H
#define FACTURE_ARGS_H

#include <stdbool.h>

#ifdef __cplusplus
extern "C"
{
#endif

  /* A whole decimal integer in [lo, hi] into *out: 0, or -1 (and *out
   * untouched) for NULL, an empty string, leading blanks, trailing
   * characters, a value out of range or beyond a long. */
  int fct_arg_long (const char *s, long lo, long hi, long *out);

  /* As fct_arg_long, for an int (lo and hi within int). */
  int fct_arg_int (const char *s, int lo, int hi, int *out);

#ifdef __cplusplus
}
#endif

#endif
