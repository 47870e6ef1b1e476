/* facture-worker: the farm worker daemon (facture/daemon.h).  Parses the
 * command line, turns SIGTERM/SIGINT into the daemon's stop fd (a
 * signalfd, so no handler and no global flag), and runs it. */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/signalfd.h>
#include <unistd.h>

#include "facture/args.h"
#include "facture/daemon.h"

static void
usage (FILE *out)
{
  fprintf (out,
           "usage: facture-worker [options]\n"
           "  --coordinator EP    coordinator endpoint (default tcp://127.0.0.1:5570)\n"
           "  --name NAME         worker name (default: the key's base name, else host-pid)\n"
           "  --slots N           jobs computed at once (default 1)\n"
           "  --prefetch N        jobs taken beyond the slots, to fetch and upload while\n"
           "                      the slots compute (default 0; 1 hides the transfers)\n"
           "  --transfer-streams N\n"
           "                      a job's inputs fetched and outputs uploaded on N links\n"
           "                      at once (default 3)\n"
           "  --threads N         cores to compute with, split between slots (default: all)\n"
           "  --mem-mb N          memory to announce (default: MemTotal)\n"
           "  --work DIR          cache/ and scratch/ (default /tmp/facture-worker-NAME)\n"
           "  --cache-mb N        blob cache limit (default 8192)\n"
           "  --disk-free-mb N    keep N MB free on the work folder's disk: cached blobs\n"
           "                      are evicted before a job's inputs are fetched (default\n"
           "                      2048; 0: off)\n"
           "  --key FILE.key      our CURVE key pair (facture keygen); required off loopback\n"
           "  --server-key F.pub  the coordinator's public key\n"
           "  --heartbeat-ms N    heartbeat offered before WELCOME (default 1000)\n"
           "  --kinds LIST        job kinds, comma-separated (default fit_tile,noop)\n"
           "  --finish-on-term    on SIGTERM finish running jobs (default: hand them back)\n"
           "  --max-jobs N        exit after N jobs are answered (benches)\n"
           "  --nice N            added to the computing threads' nice value, 0..19 (default 10)\n"
           "  --log-level L       error, warn, info (default) or debug\n");
}

static int
num (const char *opt, const char *v, long lo, long hi, long *out)
{
  if (fct_arg_long (v, lo, hi, out) != 0)
    {
      fprintf (stderr, "facture-worker: %s %s: expected an integer %ld..%ld\n", opt, v, lo, hi);
      return -1;
    }
  return 0;
}

int
main (int argc, char **argv)
{
  fct_daemon_opts_t o;
  fct_daemon_opts_default (&o);
  fct_log_t log = { NULL, FCT_LOG_INFO, "facture-worker" };
  o.log = &log;
  for (int i = 1; i < argc; i++)
    {
      const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
      long n;
      if (strcmp (a, "--help") == 0 || strcmp (a, "-h") == 0)
        {
          usage (stdout);
          return 0;
        }
      if (strcmp (a, "--finish-on-term") == 0)
        {
          o.finish_on_stop = true;
          continue;
        }
      if (!v || a[0] != '-')
        {
          fprintf (stderr, "facture-worker: unknown argument or missing value: %s\n", a);
          usage (stderr);
          return 2;
        }
      i++;
      if (strcmp (a, "--coordinator") == 0)
        o.endpoint = v;
      else if (strcmp (a, "--name") == 0)
        o.name = v;
      else if (strcmp (a, "--work") == 0)
        o.work_dir = v;
      else if (strcmp (a, "--key") == 0)
        o.key_path = v;
      else if (strcmp (a, "--server-key") == 0)
        o.server_key_path = v;
      else if (strcmp (a, "--kinds") == 0)
        o.kinds = v;
      else if (strcmp (a, "--log-level") == 0)
        {
          if (fct_log_level_parse (v, &log.level) != 0)
            {
              fprintf (stderr, "facture-worker: --log-level %s: use error, warn, info or debug\n",
                       v);
              return 2;
            }
        }
      else if (strcmp (a, "--slots") == 0)
        {
          if (num (a, v, 1, FCT_DAEMON_MAX_SLOTS, &n))
            return 2;
          o.slots = (int)n;
        }
      else if (strcmp (a, "--prefetch") == 0)
        {
          if (num (a, v, 0, FCT_DAEMON_MAX_SLOTS, &n))
            return 2;
          o.prefetch = (int)n;
        }
      else if (strcmp (a, "--transfer-streams") == 0)
        {
          if (num (a, v, 1, FCT_DAEMON_MAX_STREAMS, &n))
            return 2;
          o.transfer_streams = (int)n;
        }
      else if (strcmp (a, "--threads") == 0)
        {
          if (num (a, v, 1, 4096, &n))
            return 2;
          o.threads = (int)n;
        }
      else if (strcmp (a, "--mem-mb") == 0)
        {
          if (num (a, v, 1, 1L << 30, &n))
            return 2;
          o.mem_mb = (uint32_t)n;
        }
      else if (strcmp (a, "--cache-mb") == 0)
        {
          if (num (a, v, 1, 1L << 30, &n))
            return 2;
          o.cache_max = (uint64_t)n << 20;
        }
      else if (strcmp (a, "--disk-free-mb") == 0)
        {
          if (num (a, v, 0, 1L << 30, &n))
            return 2;
          o.disk_free = (uint64_t)n << 20;
        }
      else if (strcmp (a, "--heartbeat-ms") == 0)
        {
          if (num (a, v, 100, 60000, &n))
            return 2;
          o.heartbeat_ms = (uint32_t)n;
        }
      else if (strcmp (a, "--max-jobs") == 0)
        {
          if (num (a, v, 1, 1L << 30, &n))
            return 2;
          o.max_jobs = (int)n;
        }
      else if (strcmp (a, "--nice") == 0)
        {
          if (num (a, v, 0, 19, &n))
            return 2;
          o.nice = (int)n;
        }
      else
        {
          fprintf (stderr, "facture-worker: unknown option %s\n", a);
          usage (stderr);
          return 2;
        }
    }
  sigset_t set;
  sigemptyset (&set);
  sigaddset (&set, SIGTERM);
  sigaddset (&set, SIGINT);
  sigprocmask (SIG_BLOCK, &set, NULL); /* before any thread starts: all inherit it */
  signal (SIGPIPE, SIG_IGN);
  o.stop_fd = signalfd (-1, &set, SFD_NONBLOCK | SFD_CLOEXEC);
  if (o.stop_fd < 0)
    {
      perror ("facture-worker: signalfd");
      return 4;
    }
  fct_err_t err;
  fct_err_clear (&err);
  int rc = fct_daemon_run (&o, &err);
  close (o.stop_fd);
  if (rc != 0)
    {
      fprintf (stderr, "facture-worker: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  return 0;
}
