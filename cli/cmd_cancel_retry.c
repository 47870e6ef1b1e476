/* facture cancel / retry / forget: the verbs that act on every job of a
 * TARGET (docs/coordinator.md "Client verbs").  They differ only in the
 * command sent and the words printed, so one function runs them from a
 * small description.  All are idempotent: a second run changes nothing and
 * says so.
 *   cancel: the queued, leased and held jobs of TARGET (a leased job's
 *           worker is told to stop);
 *   retry:  the held and canceled jobs of TARGET are queued again, with
 *           their failure count reset;
 *   forget: the finished jobs of TARGET leave the journal and the blobs
 *           only they listed leave the store (docs/protocol.md §3). */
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
  bool blobs;          /* the reply counts deleted blobs too */
} target_verb_t;

static const target_verb_t CANCEL = {
  "cancel", FCT_CMD_CANCEL,
  "Cancels the queued, leased and held jobs of TARGET (a leased job's worker is told to stop).",
  "canceled", false
};

static const target_verb_t RETRY = {
  "retry", FCT_CMD_RETRY,
  "Queues the held and canceled jobs of TARGET again, with their failure count reset.",
  "queued again", false
};

static const target_verb_t FORGET = {
  "forget", FCT_CMD_FORGET,
  "Deletes the finished jobs of TARGET (and a painting's or collection's record) from the farm,\n"
  "and the stored blobs that only they used; fetch the results first. No job may be queued or\n"
  "leased. \"forget farm\" deletes the blobs no job uses (uploads that never became jobs).",
  "forgotten", true
};

static void
help (const target_verb_t *v, FILE *out)
{
  fprintf (out,
           "usage: facture %s TARGET [options]\n%s\n"
           "TARGET: collection ID | painting ID | tile PAINTING/TILE | job ID | farm\n"
           FCT_CLIENT_OPTIONS_HELP
           "Exit: 0 done, 1 (forget) some blob could not be deleted, 7 no answer, 8 not found,\n"
           "9 conflict (docs/coordinator.md).\n",
           v->verb, v->what);
}

/* FORGET's answer: the coordinator deletes blobs for at most half a second
 * per request and says "more" when some are left; those are no longer
 * listed, so FORGET farm, asked until it says no more, deletes them.
 * Exit 1 when some blob could not be deleted (the coordinator's log says
 * why). */
static int
forget_rest (const target_verb_t *v, fct_client_t *cl, fct_json_t *first, char *text,
             size_t text_cap)
{
  double jobs = fct_json_number (fct_json_get (first, "changed"), 0);
  double deleted = 0, bytes = 0, recent = 0, failed = 0;
  fct_json_t *body = first;
  int rc = 0;
  for (;;)
    {
      deleted += fct_json_number (fct_json_get (body, "blobs_deleted"), 0);
      bytes += fct_json_number (fct_json_get (body, "bytes_freed"), 0);
      recent += fct_json_number (fct_json_get (body, "blobs_kept_recent"), 0);
      failed += fct_json_number (fct_json_get (body, "blobs_failed"), 0);
      bool more = fct_json_bool (fct_json_get (body, "more"), false);
      if (body != first)
        fct_json_free (&body);
      if (!more)
        break;
      fct_msg_t m;
      fct_msg_init (&m, FCT_CMD_FORGET);
      m.scope = FCT_SCOPE_FARM;
      int status;
      fct_err_t err;
      fct_err_clear (&err);
      body = NULL;
      if (fct_client_call (cl, &m, &status, &body, NULL, text, text_cap, &err) || status != 200)
        {
          fprintf (stderr, "facture %s: deleting the rest of the blobs: %s\n", v->verb,
                   err.msg[0] ? err.msg : text);
          fct_json_free (&body);
          rc = err.msg[0] ? fct_client_exit_for_error (&err) : fct_client_exit_for_status (status);
          break;
        }
    }
  printf ("%.0f job(s) %s; %.0f blob(s) deleted, %.1f MB freed; %.0f kept (used within the "
          "coordinator's forget_grace_s)\n",
          jobs, v->done, deleted, bytes / 1e6, recent);
  if (failed > 0)
    {
      fprintf (stderr,
               "facture %s: %.0f blob(s) could not be deleted; the coordinator's log says why, "
               "and \"facture forget farm\" deletes them once that is mended\n",
               v->verb, failed);
      return rc ? rc : 1;
    }
  return rc;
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
      if (status == 200 && v->blobs)
        rc = forget_rest (v, cl, body, text, sizeof text);
      else if (status == 200)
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

int
fct_cmd_forget (int argc, char **argv)
{
  return run_target_verb (&FORGET, argc, argv);
}
