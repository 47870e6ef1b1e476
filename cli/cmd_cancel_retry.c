/* facture cancel / facture retry: the two verbs that change the state of
 * every job of a TARGET (docs/coordinator.md "Client verbs").  They differ
 * only in the command sent and the words printed, so one function runs both
 * from a small description.  Both are idempotent: a second run changes
 * nothing and says so.
 *   cancel: the queued, leased and held jobs of TARGET (a leased job's
 *           worker is told to stop);
 *   retry:  the held and canceled jobs of TARGET are queued again, with
 *           their failure count reset. */
#include <stdio.h>
#include <string.h>

#include "commands.h"
#include "facture/client.h"
#include "facture/json.h"

typedef struct {
  const char *verb;    /* "cancel" */
  fct_cmd_t command;   /* FCT_CMD_CANCEL */
  const char *what;    /* one line for the help */
  const char *done;    /* printed after the count of changed jobs */
} target_verb_t;

static const target_verb_t CANCEL = {
  "cancel", FCT_CMD_CANCEL,
  "Cancels the queued, leased and held jobs of TARGET (a leased job's worker is told to stop).",
  "canceled"
};

static const target_verb_t RETRY = {
  "retry", FCT_CMD_RETRY,
  "Queues the held and canceled jobs of TARGET again, with their failure count reset.",
  "queued again"
};

static void
help (const target_verb_t *v, FILE *out)
{
  fprintf (out,
           "usage: facture %s TARGET [options]\n%s\n"
           "TARGET: collection ID | painting ID | tile PAINTING/TILE | job ID | farm\n"
           FCT_CLIENT_OPTIONS_HELP
           "Exit: 0 done, 7 no answer, 8 not found, 9 conflict (docs/coordinator.md).\n",
           v->verb, v->what);
}

static int
run_target_verb (const target_verb_t *v, int argc, char **argv)
{
  fct_client_opts_t co = { 0 };
  fct_msg_t m;
  fct_msg_init (&m, v->command);
  bool target = false;
  fct_err_t err;
  fct_err_clear (&err);
  for (int i = 1; i < argc;)
    {
      int r = fct_cli_client_arg (argc, argv, &i, &co, v->verb);
      if (r < 0)
        return FCT_EXIT_USAGE;
      if (r == FCT_CLI_CONN)
        continue;
      if (r == FCT_CLI_HELP)
        {
          help (v, stdout);
          return 0;
        }
      if (argv[i][0] == '-' || target)
        {
          fprintf (stderr, "facture %s: unexpected argument %s\n", v->verb, argv[i]);
          help (v, stderr);
          return FCT_EXIT_USAGE;
        }
      if (fct_client_target (argc, argv, &i, &m, &err))
        {
          fprintf (stderr, "facture %s: %s\n", v->verb, err.msg);
          return FCT_EXIT_USAGE;
        }
      target = true;
    }
  if (!target)
    {
      fprintf (stderr, "facture %s: which jobs? give a TARGET (\"farm\" for all of them)\n",
               v->verb);
      help (v, stderr);
      return FCT_EXIT_USAGE;
    }
  fct_client_t *cl = NULL;
  if (fct_client_new (&co, &cl, &err))
    {
      fprintf (stderr, "facture %s: %s\n", v->verb, err.msg);
      return FCT_EXIT_USAGE;
    }
  int status;
  fct_json_t *body = NULL;
  char text[FCT_PROTO_TEXT_MAX + 1];
  int rc;
  if (fct_client_call (cl, &m, &status, &body, NULL, text, sizeof text, &err))
    {
      fprintf (stderr, "facture %s: %s\n", v->verb, err.msg);
      rc = fct_client_exit_for_error (&err);
    }
  else
    {
      rc = fct_client_exit_for_status (status);
      if (status == 200)
        printf ("%.0f job(s) %s\n", fct_json_number (fct_json_get (body, "changed"), 0), v->done);
      else
        fprintf (stderr, "facture %s: %d %s\n", v->verb, status, text);
    }
  fct_json_free (&body);
  fct_client_destroy (&cl);
  return rc;
}

int
fct_cmd_cancel (int argc, char **argv)
{
  return run_target_verb (&CANCEL, argc, argv);
}

int
fct_cmd_retry (int argc, char **argv)
{
  return run_target_verb (&RETRY, argc, argv);
}
