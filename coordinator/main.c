/* facture-coordinator: the farm's coordinator daemon (docs/coordinator.md).
 * Parses the command line and the config file, then runs the loop of
 * facture/coord.h until SIGINT or SIGTERM. */
#include <signal.h>
#include <stdio.h>
#include <string.h>

#include "facture/coord.h"

static volatile sig_atomic_t stop;

static void
on_signal (int sig)
{
  (void)sig;
  stop = 1;
}

static void
usage (FILE *out)
{
  fprintf (out,
           "usage: facture-coordinator [--config FILE] [--bind ENDPOINT] [--state DIR]\n"
           "                           [--endpoint-file FILE] [--set KEY=VALUE]...\n"
           "Serves the farm protocol (docs/protocol.md) on ENDPOINT (default %s),\n"
           "with its journal and blob store in DIR.  Options apply after the config\n"
           "file, in order.  Keys: docs/coordinator.md.\n",
           FCT_COORD_DEFAULT_BIND);
}

int
main (int argc, char **argv)
{
  fct_coord_config_t cfg;
  fct_coord_config_default (&cfg);
  fct_err_t err;
  fct_err_clear (&err);
  /* The config file first, so that options override it. */
  for (int i = 1; i < argc; i++)
    if (!strcmp (argv[i], "--config") && i + 1 < argc
        && fct_coord_config_read (argv[i + 1], &cfg, &err))
      {
        fprintf (stderr, "facture-coordinator: %s\n", err.msg);
        return fct_code_exit_status (err.code);
      }
  for (int i = 1; i < argc; i++)
    {
      const char *a = argv[i];
      if (!strcmp (a, "--help") || !strcmp (a, "-h"))
        {
          usage (stdout);
          return 0;
        }
      if (i + 1 >= argc)
        {
          fprintf (stderr, "facture-coordinator: %s needs a value (or is unknown)\n", a);
          usage (stderr);
          return 2;
        }
      const char *v = argv[++i];
      int rc = 0;
      if (!strcmp (a, "--config"))
        continue;
      else if (!strcmp (a, "--bind"))
        rc = fct_coord_config_set (&cfg, "bind", v, "--bind", &err);
      else if (!strcmp (a, "--state"))
        rc = fct_coord_config_set (&cfg, "state_dir", v, "--state", &err);
      else if (!strcmp (a, "--endpoint-file"))
        rc = fct_coord_config_set (&cfg, "endpoint_file", v, "--endpoint-file", &err);
      else if (!strcmp (a, "--set"))
        {
          char key[128];
          const char *eq = strchr (v, '=');
          if (!eq || (size_t)(eq - v) >= sizeof key)
            {
              fprintf (stderr, "facture-coordinator: --set %s: expected KEY=VALUE\n", v);
              return 2;
            }
          memcpy (key, v, (size_t)(eq - v));
          key[eq - v] = 0;
          rc = fct_coord_config_set (&cfg, key, eq + 1, "--set", &err);
        }
      else
        {
          fprintf (stderr, "facture-coordinator: unknown option %s\n", a);
          usage (stderr);
          return 2;
        }
      if (rc)
        {
          fprintf (stderr, "facture-coordinator: %s\n", err.msg);
          return 2;
        }
    }
  fct_log_t log = { NULL, cfg.log_level, "coordinator" };
  struct sigaction sa;
  memset (&sa, 0, sizeof sa);
  sa.sa_handler = on_signal;
  sigaction (SIGINT, &sa, NULL);
  sigaction (SIGTERM, &sa, NULL);
  signal (SIGPIPE, SIG_IGN);
  /* A file size limit (ulimit -f) makes writes fail with EFBIG, which the
   * journal and the store report, instead of killing the daemon. */
  signal (SIGXFSZ, SIG_IGN);
  fct_coord_t *c = NULL;
  if (fct_coord_new (&cfg, &log, &c, &err))
    {
      fprintf (stderr, "facture-coordinator: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  int rc = fct_coord_run (c, &stop, &err);
  fct_coord_destroy (&c);
  if (rc)
    {
      fprintf (stderr, "facture-coordinator: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  return 0;
}
