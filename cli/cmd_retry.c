/* facture retry: Queues the held and canceled jobs of TARGET again, with their failure count reset.
 * (docs/coordinator.md "Client verbs").  Idempotent: a second run changes
 * nothing and says so. */
#include <stdio.h>
#include <string.h>

#include "commands.h"
#include "facture/client.h"
#include "facture/json.h"

static void
help (FILE *out)
{
  fprintf (out,
           "usage: facture retry TARGET [options]\n"
           "Queues the held and canceled jobs of TARGET again, with their failure count reset.\n"
           "TARGET: collection ID | painting ID | tile PAINTING/TILE | job ID | "
           "farm\n" FCT_CLIENT_OPTIONS_HELP
           "Exit: 0 done, 7 no answer, 8 not found, 9 conflict (docs/coordinator.md).\n");
}

int
fct_cmd_retry (int argc, char **argv)
{
  fct_client_opts_t co = { 0 };
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_RETRY);
  bool target = false;
  fct_err_t err;
  fct_err_clear (&err);
  for (int i = 1; i < argc;)
    {
      int r = fct_client_option (argc, argv, &i, &co, &err);
      if (r < 0)
        {
          fprintf (stderr, "facture retry: %s\n", err.msg);
          return FCT_EXIT_USAGE;
        }
      if (r)
        continue;
      if (!strcmp (argv[i], "--help") || !strcmp (argv[i], "-h"))
        {
          help (stdout);
          return 0;
        }
      if (argv[i][0] == '-' || target)
        {
          fprintf (stderr, "facture retry: unexpected argument %s\n", argv[i]);
          help (stderr);
          return FCT_EXIT_USAGE;
        }
      if (fct_client_target (argc, argv, &i, &m, &err))
        {
          fprintf (stderr, "facture retry: %s\n", err.msg);
          return FCT_EXIT_USAGE;
        }
      target = true;
    }
  if (!target)
    {
      fprintf (stderr, "facture retry: which jobs? give a TARGET (\"farm\" for all of them)\n");
      help (stderr);
      return FCT_EXIT_USAGE;
    }
  fct_client_t *cl = NULL;
  if (fct_client_new (&co, &cl, &err))
    {
      fprintf (stderr, "facture retry: %s\n", err.msg);
      return FCT_EXIT_USAGE;
    }
  int status;
  fct_json_t *body = NULL;
  char text[FCT_PROTO_TEXT_MAX + 1];
  int rc;
  if (fct_client_call (cl, &m, &status, &body, NULL, text, sizeof text, &err))
    {
      fprintf (stderr, "facture retry: %s\n", err.msg);
      rc = fct_client_exit_for_error (&err);
    }
  else
    {
      rc = fct_client_exit_for_status (status);
      if (status == 200)
        printf ("%.0f job(s) queued again\n", fct_json_number (fct_json_get (body, "changed"), 0));
      else
        fprintf (stderr, "facture retry: %d %s\n", status, text);
    }
  fct_json_free (&body);
  fct_client_destroy (&cl);
  return rc;
}
