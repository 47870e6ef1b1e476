/* facture watch: live progress of the farm, a collection, a painting, a
 * tile or a job, until every job in it is finished (docs/coordinator.md
 * "Client verbs").  Polls STATUS every --interval; on a terminal it redraws
 * progress bars in place, otherwise it prints a line whenever the counts
 * change (so logs stay readable).  Exit 0 when everything is done, 1 when
 * something ended held or canceled, 7 when the coordinator stopped
 * answering. */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "commands.h"
#include "facture/args.h"
#include "facture/client.h"
#include "facture/json.h"

static volatile sig_atomic_t interrupted;

static void
on_int (int sig)
{
  (void)sig;
  interrupted = 1;
}

static void
help (FILE *out)
{
  fprintf (out,
           "usage: facture watch [TARGET] [--interval MS] [--once] [options]\n"
           "TARGET: farm (default) | collection ID | painting ID | tile PAINTING/TILE | job ID\n"
           "  --interval MS      refresh period (default 500)\n"
           "  --once             print one progress report and exit\n" FCT_CLIENT_OPTIONS_HELP
           "Exit: 0 all done, 1 some held or canceled, 7 no answer, 8 not found.\n");
}

static double
num (const fct_json_t *o, const char *k)
{
  return fct_json_number (fct_json_get (o, k), 0);
}

static void
bar (char *out, size_t cap, double done, double total)
{
  const int W = 30;
  int fill = total > 0 ? (int)(W * done / total + 0.5) : 0;
  size_t k = 0;
  out[k++] = '[';
  for (int i = 0; i < W && k + 2 < cap; i++)
    out[k++] = i < fill ? '#' : '.';
  out[k++] = ']';
  out[k] = 0;
}

/* Counts of the target: from "jobs" (farm/collection/painting) or from the
 * job list (tile) or the job (job). */
static void
counts (const fct_json_t *body, double c[5])
{
  static const char *const S[5] = { "done", "leased", "queued", "held", "canceled" };
  memset (c, 0, 5 * sizeof *c);
  const fct_json_t *jobs = fct_json_get (body, "jobs");
  if (jobs)
    {
      for (int k = 0; k < 5; k++)
        c[k] = num (jobs, S[k]);
      return;
    }
  const fct_json_t *list = fct_json_get (body, "job_list");
  size_t n = list ? fct_json_len (list) : 1;
  for (size_t i = 0; i < n; i++)
    {
      const fct_json_t *j = list ? fct_json_at (list, i) : fct_json_get (body, "job");
      const char *st = fct_json_string (fct_json_get (j, "state"), "");
      for (int k = 0; k < 5; k++)
        if (!strcmp (st, S[k]))
          c[k]++;
    }
}

int
fct_cmd_watch (int argc, char **argv)
{
  fct_client_opts_t co = { 0 };
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  bool once = false, target = false;
  long interval = 500;
  fct_err_t err;
  fct_err_clear (&err);
  for (int i = 1; i < argc;)
    {
      int r = fct_cli_client_arg (argc, argv, &i, &co, "watch");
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
      if (!strcmp (a, "--once"))
        {
          once = true;
          i++;
        }
      else if (!strcmp (a, "--interval") && i + 1 < argc)
        {
          if (fct_arg_long (argv[i + 1], 50, 60000, &interval) != 0)
            {
              fprintf (stderr, "facture watch: --interval %s: expected 50..60000 ms\n",
                       argv[i + 1]);
              return FCT_EXIT_USAGE;
            }
          i += 2;
        }
      else if (a[0] == '-' || target)
        {
          fprintf (stderr, "facture watch: unexpected argument %s\n", a);
          help (stderr);
          return FCT_EXIT_USAGE;
        }
      else
        {
          if (fct_client_target (argc, argv, &i, &m, &err))
            {
              fprintf (stderr, "facture watch: %s\n", err.msg);
              return FCT_EXIT_USAGE;
            }
          target = true;
        }
    }
  fct_client_t *cl = NULL;
  if (fct_client_new (&co, &cl, &err))
    {
      fprintf (stderr, "facture watch: %s\n", err.msg);
      return FCT_EXIT_USAGE;
    }
  struct sigaction sa;
  memset (&sa, 0, sizeof sa);
  sa.sa_handler = on_int;
  sigaction (SIGINT, &sa, NULL);
  bool tty = isatty (STDOUT_FILENO);
  char last[512] = "";
  int rc = FCT_EXIT_OK;
  unsigned lines = 0;
  while (!interrupted)
    {
      int status;
      fct_json_t *body = NULL;
      char text[FCT_PROTO_TEXT_MAX + 1];
      if (fct_client_call (cl, &m, &status, &body, NULL, text, sizeof text, &err))
        {
          fprintf (stderr, "%sfacture watch: %s\n", tty ? "\n" : "", err.msg);
          rc = fct_client_exit_for_error (&err);
          break;
        }
      if (status != 200)
        {
          fprintf (stderr, "facture watch: %d %s\n", status, text);
          fct_json_free (&body);
          rc = fct_client_exit_for_status (status);
          break;
        }
      double c[5];
      counts (body, c);
      double total = c[0] + c[1] + c[2] + c[3] + c[4];
      char line[512], b[64];
      bar (b, sizeof b, c[0], total);
      snprintf (line, sizeof line,
                "%s %.0f/%.0f done, %.0f running, %.0f queued, %.0f held, %.0f canceled", b, c[0],
                total, c[1], c[2], c[3], c[4]);
      /* Per painting, when the target has several. */
      const fct_json_t *ps = fct_json_get (body, "paintings");
      if (tty)
        {
          for (unsigned k = 0; k < lines; k++)
            printf ("\033[1A\033[2K");
          lines = 0;
          printf ("%s\n", line);
          lines++;
          for (size_t i = 0; ps && fct_json_len (ps) > 1 && i < fct_json_len (ps) && i < 20; i++)
            {
              const fct_json_t *p = fct_json_at (ps, i);
              bar (b, sizeof b, num (p, "done"), num (p, "total"));
              printf ("  %-20s %s %.0f/%.0f%s\n",
                      fct_json_string (fct_json_get (p, "painting"), ""), b, num (p, "done"),
                      num (p, "total"), num (p, "held") > 0 ? "  (held jobs)" : "");
              lines++;
            }
          fflush (stdout);
        }
      else if (strcmp (line, last) != 0)
        {
          printf ("%s\n", line);
          fflush (stdout);
          snprintf (last, sizeof last, "%s", line);
        }
      fct_json_free (&body);
      if (total == 0) {
      /* Nothing to wait for: say so rather than wait forever. */
      printf ("no jobs in this target\n");
      rc = FCT_EXIT_OK;
      break;
    }
    bool finished = c[1] == 0 && c[2] == 0;
      if (finished)
        {
          rc = c[3] + c[4] > 0 ? FCT_EXIT_INCOMPLETE : FCT_EXIT_OK;
          break;
        }
      if (once)
        {
          rc = FCT_EXIT_OK;
          break;
        }
      struct timespec ts = { interval / 1000, (interval % 1000) * 1000000L };
      nanosleep (&ts, NULL);
    }
  if (interrupted)
    rc = 130;
  fct_client_destroy (&cl);
  return rc;
}
