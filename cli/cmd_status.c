/* facture status: what the farm, a collection, a painting, a tile or a job
 * is doing (docs/coordinator.md "Client verbs").  Reads the coordinator's
 * journal through STATUS; --json prints the reply body as it came. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "commands.h"
#include "facture/client.h"
#include "facture/json.h"

static void
help (FILE *out)
{
  fprintf (out,
           "usage: facture status [TARGET] [--jobs] [--json] [options]\n"
           "TARGET: farm (default) | collection ID | painting ID | tile PAINTING/TILE | job ID\n"
           "  --jobs             list every job of the target\n"
           "  --json             print the coordinator's JSON document\n" FCT_CLIENT_OPTIONS_HELP
           "Exit: 0 ok, 7 no answer, 8 not found (docs/coordinator.md lists every code).\n");
}

static double
num (const fct_json_t *o, const char *k)
{
  return fct_json_number (fct_json_get (o, k), 0);
}

static const char *
str (const fct_json_t *o, const char *k)
{
  return fct_json_string (fct_json_get (o, k), "");
}

static void
print_counts (const fct_json_t *jobs)
{
  printf ("jobs: %.0f total, %.0f done, %.0f leased, %.0f queued, %.0f held, %.0f canceled\n",
          num (jobs, "total"), num (jobs, "done"), num (jobs, "leased"), num (jobs, "queued"),
          num (jobs, "held"), num (jobs, "canceled"));
}

static void
print_job (const fct_json_t *j, bool detail)
{
  printf ("%-24s %-9s %-8s attempt %.0f/%.0f", str (j, "id"), str (j, "kind"), str (j, "state"),
          num (j, "attempt"), num (j, "max_attempts"));
  if (str (j, "tile")[0])
    printf ("  tile %s/%s", str (j, "painting"), str (j, "tile"));
  if (!strcmp (str (j, "state"), "leased"))
    printf ("  on %s (%.0f%%, lease %.1f s)", str (j, "worker"), num (j, "permille") / 10,
            num (j, "lease_left_ms") / 1000);
  if (!strcmp (str (j, "state"), "queued") && num (j, "not_before_ms") > 0)
    printf ("  retry in %.1f s", num (j, "not_before_ms") / 1000);
  if (str (j, "reason")[0])
    printf ("\n    reason: %s", str (j, "reason"));
  printf ("\n");
  if (!detail)
    return;
  const fct_json_t *outs = fct_json_get (j, "outputs");
  for (size_t i = 0; i < fct_json_len (outs); i++)
    {
      const fct_json_t *o = fct_json_at (outs, i);
      printf ("    output %-28s %12.0f bytes  %.16s\n", str (o, "name"), num (o, "size"),
              str (o, "sha256"));
    }
  const fct_json_t *ev = fct_json_get (j, "events");
  for (size_t i = 0; i < fct_json_len (ev); i++)
    {
      const fct_json_t *e = fct_json_at (ev, i);
      printf ("    event  %-10s attempt %.0f %s %s\n", str (e, "what"), num (e, "attempt"),
              str (e, "worker"), str (e, "text"));
    }
}

int
fct_cmd_status (int argc, char **argv)
{
  fct_client_opts_t co = { 0 };
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  bool json = false, target = false;
  fct_err_t err;
  fct_err_clear (&err);
  for (int i = 1; i < argc;)
    {
      int r = fct_cli_client_arg (argc, argv, &i, &co, "status");
      if (r < 0)
        return FCT_EXIT_USAGE;
      if (r == FCT_CLI_CONN)
        continue;
      if (r == FCT_CLI_HELP)
        {
          help (stdout);
          return 0;
        }
      if (!strcmp (argv[i], "--jobs"))
        {
          m.flags |= FCT_STATUS_JOBS;
          i++;
        }
      else if (!strcmp (argv[i], "--json"))
        {
          json = true;
          i++;
        }
      else if (argv[i][0] == '-' || target)
        {
          fprintf (stderr, "facture status: unexpected argument %s\n", argv[i]);
          help (stderr);
          return FCT_EXIT_USAGE;
        }
      else
        {
          if (fct_client_target (argc, argv, &i, &m, &err))
            {
              fprintf (stderr, "facture status: %s\n", err.msg);
              return FCT_EXIT_USAGE;
            }
          target = true;
        }
    }
  fct_client_t *cl = NULL;
  if (fct_client_new (&co, &cl, &err))
    {
      fprintf (stderr, "facture status: %s\n", err.msg);
      return FCT_EXIT_USAGE;
    }
  int status;
  fct_json_t *body = NULL;
  char *raw = NULL;
  char text[FCT_PROTO_TEXT_MAX + 1];
  if (fct_client_call (cl, &m, &status, &body, json ? &raw : NULL, text, sizeof text, &err))
    {
      fprintf (stderr, "facture status: %s\n", err.msg);
      fct_client_destroy (&cl);
      return fct_client_exit_for_error (&err);
    }
  int rc = fct_client_exit_for_status (status);
  if (status != 200)
    fprintf (stderr, "facture status: %d %s\n", status, text);
  else if (json)
    printf ("%s\n", raw);
  free (raw);
  if (status == 200 && !json)
    {
      if (m.scope == FCT_SCOPE_FARM)
        {
          printf ("coordinator %s (session %s)\n", fct_client_endpoint (cl), str (body, "session"));
          if (fct_json_get (body, "store_free_mb"))
            printf ("blob store: %.0f MB free on the coordinator's disk\n",
                    num (body, "store_free_mb"));
          if (fct_json_get (body, "paused"))
            printf ("PAUSED: %s; free some space there (facture forget)\n", str (body, "paused"));
          const fct_json_t *ws = fct_json_get (body, "workers");
          printf ("workers: %zu\n", fct_json_len (ws));
          for (size_t i = 0; i < fct_json_len (ws); i++)
            {
              const fct_json_t *w = fct_json_at (ws, i);
              printf ("  %-20s %.0f/%.0f busy, %.0f threads, seen %.1f s ago\n", str (w, "name"),
                      num (w, "busy"), num (w, "slots"), num (w, "threads"),
                      num (w, "last_seen_ms") / 1000);
            }
          /* Peers refused for an unknown key: what to add to the
           * allow-list once they are known (docs/farm.md, Keys). */
          const fct_json_t *rk = fct_json_get (body, "refused_keys");
          if (fct_json_len (rk))
            printf ("refused keys (to admit one, add \"<key> <name> <role>\" to the "
                    "allow-list):\n");
          for (size_t i = 0; i < fct_json_len (rk); i++)
            {
              const fct_json_t *k = fct_json_at (rk, i);
              printf ("  %s from %s, %.0f attempts\n", str (k, "public_key"), str (k, "address"),
                      num (k, "attempts"));
            }
        }
      if (m.scope <= FCT_SCOPE_PAINTING)
        {
          print_counts (fct_json_get (body, "jobs"));
          const fct_json_t *ps = fct_json_get (body, "paintings");
          for (size_t i = 0; i < fct_json_len (ps); i++)
            {
              const fct_json_t *p = fct_json_at (ps, i);
              printf ("  painting %-16s %-16s priority %.0f: %.0f/%.0f done, %.0f leased, %.0f held"
                      "%s\n",
                      str (p, "painting"), str (p, "collection"), num (p, "priority"),
                      num (p, "done"), num (p, "total"), num (p, "leased"), num (p, "held"),
                      num (p, "tiles_expected") > 0 ? " (tiles declared)" : "");
            }
        }
      if (fct_json_get (body, "store_bytes"))
        printf ("  its jobs list %.1f MB of blobs in the store (forget frees what no other job "
                "lists)\n",
                num (body, "store_bytes") / 1e6);
      const fct_json_t *jl = fct_json_get (body, "job_list");
      for (size_t i = 0; i < fct_json_len (jl); i++)
        print_job (fct_json_at (jl, i), m.scope >= FCT_SCOPE_TILE);
      if (fct_json_get (body, "job"))
        print_job (fct_json_get (body, "job"), true);
    }
  fct_json_free (&body);
  fct_client_destroy (&cl);
  return rc;
}
