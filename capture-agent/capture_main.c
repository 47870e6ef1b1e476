/* facture-capture: the capture agent's command line (facture/agent.h).
 *   facture-capture import CAPTURE_DIR [options]
 *   facture-capture watch DIR [options]
 * SIGTERM/SIGINT stop `watch` through a signalfd. */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/signalfd.h>
#include <unistd.h>

#include "facture/agent.h"
#include "facture/args.h"

static void
usage (FILE *out)
{
  fprintf (
      out,
      "usage: facture-capture import CAPTURE_DIR [options]\n"
      "       facture-capture watch DIR [options]\n"
      "  --coordinator EP    coordinator endpoint (default tcp://127.0.0.1:5570)\n"
      "  --key FILE.key      our CURVE key pair (role agent); required off loopback\n"
      "  --server-key F.pub  the coordinator's public key\n"
      "  --collection ID     collection of the painting\n"
      "  --priority N        painting priority 0..9 (default 5)\n"
      "  --params JSON       fit options for every tile (docs/fit.md), e.g. '{\"flatten\":20}'\n"
      "  --state DIR         digest memo and flat-field models (default\n"
      "                      CAPTURE_DIR/.facture-agent)\n"
      "  --no-flat-model     send the flats with every tile instead of the flat-field\n"
      "                      model built once here (each worker then builds it)\n"
      "  --timeout-ms N      silence before a request is resent (default 5000)\n"
      "  --upload-streams N  a tile's files uploaded on N links at once (default 3, at most 8)\n"
      "  --stable-ms N       watch: a tile must be unchanged this long (default 2000)\n"
      "  --poll-ms N         watch: scan interval (default 500)\n"
      "  --idle-exit-ms N    watch: exit when everything is submitted and idle this long\n"
      "  --log-level L       error, warn, info (default) or debug\n"
      "Exit status: 0 every tile stored; 3 a tile is incomplete or unreadable; 4 the\n"
      "coordinator could not be reached; 6 the coordinator refused something.\n");
}

static int
num (const char *opt, const char *v, long lo, long hi, int *out)
{
  if (fct_arg_int (v, (int)lo, (int)hi, out) != 0)
    {
      fprintf (stderr, "facture-capture: %s %s: expected an integer %ld..%ld\n", opt, v, lo, hi);
      return -1;
    }
  return 0;
}

int
main (int argc, char **argv)
{
  if (argc < 2 || strcmp (argv[1], "--help") == 0 || strcmp (argv[1], "-h") == 0)
    {
      usage (argc < 2 ? stderr : stdout);
      return argc < 2 ? 2 : 0;
    }
  const char *verb = argv[1], *dir = NULL;
  if (strcmp (verb, "import") != 0 && strcmp (verb, "watch") != 0)
    {
      fprintf (stderr, "facture-capture: unknown command '%s' (import or watch)\n", verb);
      return 2;
    }
  fct_agent_opts_t o;
  fct_agent_opts_default (&o);
  fct_log_t log = { NULL, FCT_LOG_INFO, "facture-capture" };
  o.log = &log;
  for (int i = 2; i < argc; i++)
    {
      const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
      if (a[0] != '-')
        {
          if (dir)
            {
              fprintf (stderr, "facture-capture: one folder only (got '%s' too)\n", a);
              return 2;
            }
          dir = a;
          continue;
        }
      if (strcmp (a, "--no-flat-model") == 0)
        {
          o.no_flat_model = true;
          continue;
        }
      if (!v)
        {
          fprintf (stderr, "facture-capture: %s needs a value\n", a);
          return 2;
        }
      i++;
      if (strcmp (a, "--coordinator") == 0)
        o.endpoint = v;
      else if (strcmp (a, "--key") == 0)
        o.key_path = v;
      else if (strcmp (a, "--server-key") == 0)
        o.server_key_path = v;
      else if (strcmp (a, "--collection") == 0)
        o.collection = v;
      else if (strcmp (a, "--params") == 0)
        o.params_json = v;
      else if (strcmp (a, "--state") == 0)
        o.state_dir = v;
      else if (strcmp (a, "--priority") == 0)
        {
          if (num (a, v, 0, 9, &o.priority))
            return 2;
        }
      else if (strcmp (a, "--timeout-ms") == 0)
        {
          if (num (a, v, 100, 600000, &o.timeout_ms))
            return 2;
        }
      else if (strcmp (a, "--upload-streams") == 0)
        {
          if (num (a, v, 1, FCT_AGENT_MAX_STREAMS, &o.upload_streams))
            return 2;
        }
      else if (strcmp (a, "--stable-ms") == 0)
        {
          if (num (a, v, 0, 3600000, &o.stable_ms))
            return 2;
        }
      else if (strcmp (a, "--poll-ms") == 0)
        {
          if (num (a, v, 10, 600000, &o.poll_ms))
            return 2;
        }
      else if (strcmp (a, "--idle-exit-ms") == 0)
        {
          if (num (a, v, 1, 1 << 30, &o.idle_exit_ms))
            return 2;
        }
      else if (strcmp (a, "--log-level") == 0)
        {
          if (fct_log_level_parse (v, &log.level) != 0)
            {
              fprintf (stderr, "facture-capture: --log-level %s: error, warn, info or debug\n", v);
              return 2;
            }
        }
      else
        {
          fprintf (stderr, "facture-capture: unknown option %s\n", a);
          usage (stderr);
          return 2;
        }
    }
  if (!dir)
    {
      usage (stderr);
      return 2;
    }
  sigset_t set;
  sigemptyset (&set);
  sigaddset (&set, SIGTERM);
  sigaddset (&set, SIGINT);
  sigprocmask (SIG_BLOCK, &set, NULL);
  signal (SIGPIPE, SIG_IGN);
  o.stop_fd = signalfd (-1, &set, SFD_NONBLOCK | SFD_CLOEXEC);
  fct_err_t err;
  fct_err_clear (&err);
  fct_agent_stats_t st;
  int rc = strcmp (verb, "import") == 0 ? fct_agent_import (dir, &o, &st, &err)
                                        : fct_agent_watch (dir, &o, &st, &err);
  if (o.stop_fd >= 0)
    close (o.stop_fd);
  if (rc != 0)
    {
      fprintf (stderr, "facture-capture: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  return 0;
}
