/* client_args.c: the arguments every farm client verb shares
 * (commands.h, fct_cli_client_arg), so that each verb's loop handles only
 * its own options. */
#include <stdio.h>
#include <string.h>

#include "commands.h"

int
fct_cli_client_arg (int argc, char **argv, int *i, fct_client_opts_t *co, const char *verb)
{
  fct_err_t err;
  fct_err_clear (&err);
  int r = fct_client_option (argc, argv, i, co, &err);
  if (r < 0)
    {
      fprintf (stderr, "facture %s: %s\n", verb, err.msg);
      return -1;
    }
  if (r)
    return FCT_CLI_CONN;
  if (!strcmp (argv[*i], "--help") || !strcmp (argv[*i], "-h"))
    return FCT_CLI_HELP;
  return 0;
}
