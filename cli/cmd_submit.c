/* facture submit: queue work on the farm (docs/coordinator.md "Client
 * verbs").
 *   facture submit CAPTURE_DIR      every tile of a capture, through the
 *                                   capture agent's import (blobs uploaded
 *                                   once, idempotent, resumable)
 *   facture submit --noop N --painting P   N no-op jobs (benchmarks, tests)
 * Submission is idempotent: a job id already stored with the same content
 * is reported as already there. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "commands.h"
#include "facture/args.h"
#include "facture/agent.h"
#include "facture/client.h"
#include "facture/json.h"

static void
help (FILE *out)
{
  fprintf (
      out,
      "usage: facture submit CAPTURE_DIR [--collection C] [--priority 0-9] [--params JSON]\n"
      "       facture submit --noop N --painting P [--collection C] [--priority 0-9]\n"
      "                      [--sleep-ms MS] [--fail MESSAGE] [--prefix ID]\n"
      "  --params JSON      fit options for every tile (docs/fit.md), e.g. '{\"flatten\": 20}'\n"
      "  --sleep-ms MS      each no-op job sleeps MS on its worker\n"
      "  --fail MESSAGE     each no-op job fails with MESSAGE (tests of holding)\n"
      "  --prefix ID        no-op job ids are ID.000000, ID.000001, ... (default "
      "P.noop)\n" FCT_CLIENT_OPTIONS_HELP
      "Exit: 0 all stored, 3 refused, 7 no answer, 9 conflict (docs/coordinator.md).\n");
}

static int
submit_noop (fct_client_opts_t *co, long n, const char *painting, const char *collection,
             long priority, long sleep_ms, const char *fail, const char *prefix)
{
  fct_err_t err;
  fct_err_clear (&err);
  fct_client_t *cl = NULL;
  if (fct_client_new (co, &cl, &err))
    {
      fprintf (stderr, "facture submit: %s\n", err.msg);
      return FCT_EXIT_USAGE;
    }
  int rc = FCT_EXIT_OK, status;
  char text[FCT_PROTO_TEXT_MAX + 1];
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_DECLARE);
  snprintf (m.collection, sizeof m.collection, "%s", collection ? collection : "");
  snprintf (m.painting, sizeof m.painting, "%s", painting);
  m.priority = (uint8_t)(priority < 0 ? 5 : priority);
  if (fct_client_call (cl, &m, &status, NULL, NULL, text, sizeof text, &err))
    {
      fprintf (stderr, "facture submit: %s\n", err.msg);
      fct_client_destroy (&cl);
      return fct_client_exit_for_error (&err);
    }
  if (status != 200)
    {
      fprintf (stderr, "facture submit: painting %s: %d %s\n", painting, status, text);
      fct_client_destroy (&cl);
      return fct_client_exit_for_status (status);
    }
  fct_jw_t w;
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  fct_jw_key (&w, "sleep_ms");
  fct_jw_int (&w, sleep_ms);
  if (fail)
    {
      fct_jw_key (&w, "fail");
      fct_jw_string (&w, fail);
    }
  fct_jw_object_end (&w);
  size_t stored = 0, already = 0;
  for (long k = 0; k < n && rc == FCT_EXIT_OK; k++)
    {
      fct_msg_init (&m, FCT_CMD_SUBMIT);
      snprintf (m.job, sizeof m.job, "%.112s.%06u", prefix, (unsigned)k); /* k < 10^7 */
      snprintf (m.kind, sizeof m.kind, "noop");
      snprintf (m.collection, sizeof m.collection, "%s", collection ? collection : "");
      snprintf (m.painting, sizeof m.painting, "%s", painting);
      m.json = w.buf;
      m.json_len = w.len;
      if (!fct_proto_valid_id (m.job, strlen (m.job)))
        {
          fprintf (stderr, "facture submit: job id %s is not valid; choose another --prefix\n",
                   m.job);
          rc = FCT_EXIT_USAGE;
          break;
        }
      if (fct_client_call (cl, &m, &status, NULL, NULL, text, sizeof text, &err))
        {
          fprintf (stderr, "facture submit: %s\n", err.msg);
          rc = fct_client_exit_for_error (&err);
          break;
        }
      if (status == 201)
        stored++;
      else if (status == 208)
        already++;
      else
        {
          fprintf (stderr, "facture submit: %s: %d %s\n", m.job, status, text);
          rc = fct_client_exit_for_status (status);
        }
    }
  fct_jw_free (&w);
  printf ("%zu job(s) stored, %zu already there\n", stored, already);
  fct_client_destroy (&cl);
  return rc;
}

int
fct_cmd_submit (int argc, char **argv)
{
  fct_client_opts_t co = { 0 };
  const char *capture = NULL, *collection = NULL, *painting = NULL, *params = NULL, *fail = NULL,
             *prefix = NULL;
  long noop = -1, priority = -1, sleep_ms = 0;
  fct_err_t err;
  fct_err_clear (&err);
  for (int i = 1; i < argc;)
    {
      int r = fct_cli_client_arg (argc, argv, &i, &co, "submit");
      if (r < 0)
        return FCT_EXIT_USAGE;
      if (r == FCT_CLI_CONN)
        continue;
      if (r == FCT_CLI_HELP)
        {
          help (stdout);
          return 0;
        }
      const char *a = argv[i];
      if (a[0] != '-')
        {
          if (capture)
            {
              fprintf (stderr, "facture submit: one capture at a time (%s and %s)\n", capture, a);
              return FCT_EXIT_USAGE;
            }
          capture = a;
          i++;
          continue;
        }
      if (i + 1 >= argc)
        {
          fprintf (stderr, "facture submit: %s needs a value (or is unknown)\n", a);
          help (stderr);
          return FCT_EXIT_USAGE;
        }
      const char *v = argv[i + 1];
      i += 2;
      bool bad = false;
      if (!strcmp (a, "--collection"))
        collection = v;
      else if (!strcmp (a, "--painting"))
        painting = v;
      else if (!strcmp (a, "--params"))
        params = v;
      else if (!strcmp (a, "--fail"))
        fail = v;
      else if (!strcmp (a, "--prefix"))
        prefix = v;
      else if (!strcmp (a, "--priority"))
        bad = fct_arg_long (v, 0, 9, &priority) != 0;
      else if (!strcmp (a, "--noop"))
        bad = fct_arg_long (v, 1, 10000000, &noop) != 0;
      else if (!strcmp (a, "--sleep-ms"))
        bad = fct_arg_long (v, 0, 60000, &sleep_ms) != 0;
      else
        {
          fprintf (stderr, "facture submit: unknown option %s\n", a);
          help (stderr);
          return FCT_EXIT_USAGE;
        }
      if (bad)
        {
          fprintf (stderr, "facture submit: %s %s: out of range (see --help)\n", a, v);
          return FCT_EXIT_USAGE;
        }
    }
  if (collection && !fct_proto_valid_id (collection, strlen (collection)))
    {
      fprintf (stderr, "facture submit: --collection %s is not an id\n", collection);
      return FCT_EXIT_USAGE;
    }
  if (noop > 0)
    {
      if (capture || !painting || !fct_proto_valid_id (painting, strlen (painting)))
        {
          fprintf (stderr, "facture submit: --noop needs --painting ID and no capture folder\n");
          return FCT_EXIT_USAGE;
        }
      char pre[FCT_PROTO_ID_MAX + 1];
      snprintf (pre, sizeof pre, "%s", prefix ? prefix : painting);
      if (!prefix)
        snprintf (pre, sizeof pre, "%.100s.noop", painting);
      return submit_noop (&co, noop, painting, collection, priority, sleep_ms, fail, pre);
    }
  if (!capture)
    {
      fprintf (stderr, "facture submit: give a capture folder, or --noop N --painting P\n");
      help (stderr);
      return FCT_EXIT_USAGE;
    }
  if (params)
    {
      fct_json_t *root = NULL;
      if (fct_json_parse (params, strlen (params), NULL, "--params", &root, &err)
          || fct_json_type (root) != FCT_JSON_OBJECT)
        {
          fprintf (stderr, "facture submit: %s\n",
                   err.code ? err.msg : "--params must be an object");
          fct_json_free (&root);
          return FCT_EXIT_USAGE;
        }
      fct_json_free (&root);
    }
  fct_agent_opts_t ao;
  fct_agent_opts_default (&ao);
  ao.endpoint = co.endpoint ? co.endpoint : getenv ("FCT_COORDINATOR");
  ao.key_path = co.key_path ? co.key_path : getenv ("FCT_KEY");
  ao.server_key_path = co.server_key_path ? co.server_key_path : getenv ("FCT_SERVER_KEY");
  ao.collection = collection;
  ao.priority = (int)priority;
  ao.params_json = params;
  if (co.timeout_ms)
    ao.timeout_ms = co.timeout_ms;
  fct_agent_stats_t st;
  memset (&st, 0, sizeof st);
  int rc = fct_agent_import (capture, &ao, &st, &err);
  printf ("%zu tile(s): %zu stored, %zu already there, %zu failed; %zu blob(s) uploaded "
          "(%.1f MB), %zu already present\n",
          st.tiles_seen, st.tiles_new, st.tiles_already, st.tiles_failed, st.blobs_uploaded,
          (double)st.bytes_uploaded / 1e6, st.blobs_present);
  if (rc)
    {
      fprintf (stderr, "facture submit: %s\n", err.msg);
      return err.code == FCT_ECONN                               ? FCT_EXIT_UNREACHABLE
             : err.code == FCT_ENOENT || err.code == FCT_EFORMAT ? FCT_EXIT_REFUSED
                                                                 : fct_client_exit_for_error (&err);
    }
  return FCT_EXIT_OK;
}
