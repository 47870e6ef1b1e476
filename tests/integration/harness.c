/* harness.c: processes, folders, ports and the checker for the farm's
 * integration tests (harness.h).
 *
 * Processes are forked into their own process group (setpgid) so that a
 * signal reaches the process and anything it started, and so that the
 * test's own terminal signals do not.  Output goes to a log file opened
 * O_APPEND, so restarts of one process name append to one log.
 */
#include "harness.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

static fct_h_t *cleanup_target;

static void
at_exit_cleanup (void)
{
  if (cleanup_target)
    fct_h_cleanup (cleanup_target);
}

int64_t
fct_h_now_ms (void)
{
  struct timespec ts;
  clock_gettime (CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

void
fct_h_sleep_ms (int ms)
{
  struct timespec ts = { ms / 1000, (long)(ms % 1000) * 1000000L };
  while (nanosleep (&ts, &ts) != 0 && errno == EINTR)
    ;
}

void
fct_h_init (fct_h_t *h, const char *tag)
{
  memset (h, 0, sizeof *h);
  const char *bin = getenv ("FCT_BIN"), *src = getenv ("FCT_SRC");
  if (!bin || !*bin)
    {
      fprintf (stderr, "SKIP: FCT_BIN is not set; run through ctest\n");
      exit (77);
    }
  snprintf (h->bin, sizeof h->bin, "%s", bin);
  snprintf (h->src, sizeof h->src, "%s", src ? src : ".");
  snprintf (h->dir, sizeof h->dir, "/tmp/fct-%s-XXXXXX", tag);
  if (!mkdtemp (h->dir))
    {
      perror ("mkdtemp");
      exit (1);
    }
  const char *keep = getenv ("FCT_KEEP");
  h->keep = keep && *keep && strcmp (keep, "0") != 0;
  signal (SIGPIPE, SIG_IGN);
  cleanup_target = h;
  atexit (at_exit_cleanup);
  fprintf (stderr, "harness: test folder %s\n", h->dir);
}

const char *
fct_h_path (fct_h_t *h, const char *rel)
{
  static char ring[8][1024];
  static int next;
  char *out = ring[next++ % 8];
  snprintf (out, 1024, "%s/%s", h->dir, rel);
  return out;
}

const char *
fct_h_binpath (fct_h_t *h, const char *name)
{
  static char ring[8][1024];
  static int next;
  char *out = ring[next++ % 8];
  snprintf (out, 1024, "%s/%s", h->bin, name);
  return out;
}

bool
fct_h_have_bin (fct_h_t *h, const char *name)
{
  return access (fct_h_binpath (h, name), X_OK) == 0;
}

int
fct_h_read_stat (const char *path, fct_h_stat_t *st)
{
  char buf[1024];
  FILE *f = fopen (path, "r");
  if (!f)
    return -1;
  size_t n = fread (buf, 1, sizeof buf - 1, f);
  fclose (f);
  buf[n] = 0;
  /* Fields 10 (minflt), 14-15 (utime, stime in clock ticks) and 19 (nice),
   * counted after the command name, which may hold spaces. */
  const char *p = strrchr (buf, ')');
  unsigned long flt, ut, stime;
  int nice;
  if (!p
      || sscanf (p + 2, "%*c %*d %*d %*d %*d %*d %*u %lu %*u %*u %*u %lu %lu %*d %*d %*d %d", &flt,
                 &ut, &stime, &nice)
             != 4)
    return -1;
  st->minflt = flt;
  st->cpu_s = (double)(ut + stime) / (double)sysconf (_SC_CLK_TCK);
  st->nice = nice;
  return 0;
}

int
fct_h_free_port (void)
{
  int fd = socket (AF_INET, SOCK_STREAM, 0);
  if (fd < 0)
    return -1;
  struct sockaddr_in a;
  memset (&a, 0, sizeof a);
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl (INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof a;
  int port = -1;
  if (bind (fd, (struct sockaddr *)&a, sizeof a) == 0
      && getsockname (fd, (struct sockaddr *)&a, &len) == 0)
    port = ntohs (a.sin_port);
  close (fd);
  return port;
}

static fct_proc_t *
slot_for (fct_h_t *h, const char *name)
{
  for (size_t i = 0; i < h->nprocs; i++)
    if (strcmp (h->procs[i].name, name) == 0)
      return &h->procs[i];
  if (h->nprocs == FCT_H_MAX_PROCS)
    return NULL;
  fct_proc_t *p = &h->procs[h->nprocs++];
  memset (p, 0, sizeof *p);
  char log[sizeof p->log];
  snprintf (log, sizeof log, "%s/%.63s.log", h->dir, name);
  snprintf (p->name, sizeof p->name, "%.63s", name);
  memcpy (p->log, log, sizeof log);
  return p;
}

fct_proc_t *
fct_h_spawn (fct_h_t *h, const char *name, char *const argv[])
{
  fct_proc_t *p = slot_for (h, name);
  if (!p)
    fct_h_fail (h, "harness: more than %d processes", FCT_H_MAX_PROCS);
  if (p->pid && fct_h_alive (p))
    fct_h_fail (h, "harness: %s is already running", name);
  int fd = open (p->log, O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0)
    fct_h_fail (h, "harness: %s: %s", p->log, strerror (errno));
  char line[2048];
  int n = snprintf (line, sizeof line, "=== harness: start");
  for (size_t i = 0; argv[i] && n < (int)sizeof line - 2; i++)
    n += snprintf (line + n, sizeof line - (size_t)n, " %s", argv[i]);
  if (n > (int)sizeof line - 2)
    n = (int)sizeof line - 2;
  line[n++] = '\n';
  if (write (fd, line, (size_t)n) < 0)
    fct_h_fail (h, "harness: %s: %s", p->log, strerror (errno));
  fflush (NULL);
  pid_t pid = fork ();
  if (pid < 0)
    fct_h_fail (h, "harness: fork: %s", strerror (errno));
  if (pid == 0)
    {
      setpgid (0, 0);
      dup2 (fd, 1);
      dup2 (fd, 2);
      int devnull = open ("/dev/null", O_RDONLY);
      if (devnull >= 0)
        dup2 (devnull, 0);
      signal (SIGPIPE, SIG_DFL);
      execv (argv[0], argv);
      fprintf (stderr, "harness: exec %s: %s\n", argv[0], strerror (errno));
      _exit (127);
    }
  setpgid (pid, pid); /* also from the parent: no race with an early signal */
  close (fd);
  p->pid = pid;
  p->stopped = false;
  p->status = 0;
  return p;
}

int
fct_h_signal (fct_proc_t *p, int sig)
{
  if (!p->pid)
    return -1;
  int rc = kill (-p->pid, sig);
  if (rc != 0)
    rc = kill (p->pid, sig);
  if (rc == 0 && sig == SIGSTOP)
    p->stopped = true;
  if (rc == 0 && sig == SIGCONT)
    p->stopped = false;
  return rc;
}

static int
decode (int status)
{
  if (WIFEXITED (status))
    return WEXITSTATUS (status);
  if (WIFSIGNALED (status))
    return 128 + WTERMSIG (status);
  return -1;
}

bool
fct_h_alive (fct_proc_t *p)
{
  if (!p->pid)
    return false;
  int status;
  pid_t r = waitpid (p->pid, &status, WNOHANG);
  if (r == p->pid)
    {
      p->status = status;
      p->pid = 0;
      return false;
    }
  return true;
}

int
fct_h_wait (fct_proc_t *p, int timeout_ms)
{
  if (!p->pid)
    return decode (p->status);
  int64_t deadline = fct_h_now_ms () + timeout_ms;
  for (;;)
    {
      int status;
      pid_t r = waitpid (p->pid, &status, WNOHANG);
      if (r == p->pid)
        {
          p->status = status;
          p->pid = 0;
          /* Whatever the process started dies with it. */
          return decode (status);
        }
      if (fct_h_now_ms () >= deadline)
        return -1;
      fct_h_sleep_ms (10);
    }
}

void
fct_h_kill9 (fct_proc_t *p)
{
  if (!p->pid)
    return;
  pid_t pid = p->pid;
  kill (-pid, SIGKILL);
  kill (pid, SIGKILL);
  int status;
  while (waitpid (pid, &status, 0) < 0 && errno == EINTR)
    ;
  p->status = status;
  p->pid = 0;
  p->stopped = false;
}

int
fct_h_run (fct_h_t *h, const char *name, char *const argv[], int timeout_ms)
{
  fct_proc_t *p = fct_h_spawn (h, name, argv);
  int rc = fct_h_wait (p, timeout_ms);
  if (rc < 0)
    {
      fprintf (stderr, "harness: %s did not finish within %d ms; killed\n", name, timeout_ms);
      fct_h_kill9 (p);
    }
  return rc;
}

bool
fct_h_wait_until (bool (*pred) (void *ctx), void *ctx, int timeout_ms, int poll_ms)
{
  int64_t deadline = fct_h_now_ms () + timeout_ms;
  for (;;)
    {
      if (pred (ctx))
        return true;
      if (fct_h_now_ms () >= deadline)
        return false;
      fct_h_sleep_ms (poll_ms);
    }
}

size_t
fct_h_log_count (const fct_proc_t *p, const char *needle)
{
  FILE *f = fopen (p->log, "r");
  if (!f)
    return 0;
  char line[8192];
  size_t n = 0;
  while (fgets (line, sizeof line, f))
    if (strstr (line, needle))
      n++;
  fclose (f);
  return n;
}

void
fct_h_dump_logs (fct_h_t *h, size_t max_bytes)
{
  for (size_t i = 0; i < h->nprocs; i++)
    {
      FILE *f = fopen (h->procs[i].log, "r");
      if (!f)
        continue;
      fseek (f, 0, SEEK_END);
      long size = ftell (f);
      long from = size > (long)max_bytes ? size - (long)max_bytes : 0;
      fseek (f, from, SEEK_SET);
      fprintf (stderr, "----- %s (last %ld bytes of %s) -----\n", h->procs[i].name, size - from,
               h->procs[i].log);
      char buf[4096];
      size_t r;
      while ((r = fread (buf, 1, sizeof buf, f)) > 0)
        fwrite (buf, 1, r, stderr);
      fclose (f);
    }
}

void
fct_h_cleanup (fct_h_t *h)
{
  /* Once cleaned up, the exit hook must not touch h again: it may be a
   * local of main () that is gone by then. */
  if (cleanup_target == h)
    cleanup_target = NULL;
  for (size_t i = 0; i < h->nprocs; i++)
    if (h->procs[i].pid)
      {
        if (h->procs[i].stopped)
          fct_h_signal (&h->procs[i], SIGCONT);
        fct_h_kill9 (&h->procs[i]);
      }
  if (h->dir[0] && !h->keep)
    {
      char cmd[400];
      snprintf (cmd, sizeof cmd, "rm -rf '%s'", h->dir);
      if (system (cmd) != 0)
        fprintf (stderr, "harness: could not remove %s\n", h->dir);
      h->dir[0] = '\0';
    }
}

void
fct_h_fail (fct_h_t *h, const char *fmt, ...)
{
  va_list ap;
  va_start (ap, fmt);
  fprintf (stderr, "FAIL: ");
  vfprintf (stderr, fmt, ap);
  fputc ('\n', stderr);
  va_end (ap);
  fct_h_dump_logs (h, 6000);
  fct_h_cleanup (h);
  exit (1);
}

/* --- the checker --- */

void
fct_ck_init (fct_checker_t *ck)
{
  memset (ck, 0, sizeof *ck);
}

static fct_ck_job_t *
ck_job (fct_checker_t *ck, const char *job)
{
  for (size_t i = 0; i < ck->n; i++)
    if (strcmp (ck->jobs[i].job, job) == 0)
      return &ck->jobs[i];
  if (ck->n == FCT_CK_MAX_JOBS || strlen (job) > 128)
    {
      fprintf (stderr, "checker: cannot track job '%.40s' (%zu jobs)\n", job, ck->n);
      exit (1);
    }
  fct_ck_job_t *j = &ck->jobs[ck->n++];
  memset (j, 0, sizeof *j);
  snprintf (j->job, sizeof j->job, "%s", job);
  return j;
}

void
fct_ck_submit (fct_checker_t *ck, const char *job)
{
  ck_job (ck, job)->submits++;
}

void
fct_ck_ack (fct_checker_t *ck, const char *job)
{
  ck_job (ck, job)->acks++;
}

void
fct_ck_stored (fct_checker_t *ck, const char *job)
{
  ck_job (ck, job)->stored++;
}

void
fct_ck_done (fct_checker_t *ck, const char *job)
{
  ck_job (ck, job)->done++;
}

void
fct_ck_held (fct_checker_t *ck, const char *job)
{
  ck_job (ck, job)->held++;
}

/* Copies the value of " key=" in line (up to a blank) into out. */
static bool
field (const char *line, const char *key, char *out, size_t cap)
{
  char pat[40];
  snprintf (pat, sizeof pat, " %s=", key);
  const char *p = strstr (line, pat);
  if (!p)
    return false;
  p += strlen (pat);
  size_t n = strcspn (p, " \t\r\n");
  if (n == 0 || n >= cap)
    return false;
  memcpy (out, p, n);
  out[n] = '\0';
  return true;
}

size_t
fct_ck_scan_log (fct_checker_t *ck, const char *path)
{
  FILE *f = fopen (path, "r");
  if (!f)
    return 0;
  char line[8192], job[200], v[64];
  size_t n = 0;
  while (fgets (line, sizeof line, f))
    {
      const char *s = strstr (line, "SUBMIT job=");
      const char *r = strstr (line, "RESULT job=");
      if (s && field (s - 1, "job", job, sizeof job) && field (s - 1, "status", v, sizeof v))
        {
          fct_ck_submit (ck, job);
          if (v[0] == '2')
            fct_ck_ack (ck, job);
          n++;
        }
      else if (r && field (r - 1, "job", job, sizeof job) && field (r - 1, "outcome", v, sizeof v)
               && strcmp (v, "stored") == 0)
        {
          fct_ck_stored (ck, job);
          n++;
        }
    }
  fclose (f);
  return n;
}

void
fct_ck_check (const fct_checker_t *ck, fct_ck_report_t *r)
{
  memset (r, 0, sizeof *r);
  for (size_t i = 0; i < ck->n; i++)
    {
      const fct_ck_job_t *j = &ck->jobs[i];
      bool finished = j->done > 0 || j->held > 0;
      if (j->acks > 0)
        r->acked++;
      if (j->acks > 0 && !finished)
        {
          r->lost++;
          fprintf (stderr, "checker: LOST %s (acknowledged, neither done nor held)\n", j->job);
        }
      if (j->submits == 0 && (j->stored > 0 || j->done > 0))
        {
          r->unexpected++;
          fprintf (stderr, "checker: UNEXPECTED %s (a result without a submission)\n", j->job);
        }
      if (j->stored > 1)
        {
          r->duplicated++;
          fprintf (stderr, "checker: DUPLICATED %s (stored %d times)\n", j->job, j->stored);
        }
      if (j->submits > 0 && j->acks == 0 && j->done > 0)
        r->recovered++;
      if (j->done)
        r->done++;
      if (j->held)
        r->held++;
    }
  fprintf (stderr,
           "checker: %zu jobs, %zu acknowledged, %zu done, %zu held; lost %zu, "
           "unexpected %zu, duplicated %zu, recovered %zu\n",
           ck->n, r->acked, r->done, r->held, r->lost, r->unexpected, r->duplicated, r->recovered);
}

bool
fct_ck_ok (const fct_ck_report_t *r)
{
  return r->lost == 0 && r->unexpected == 0 && r->duplicated == 0 && r->acked > 0;
}

/* --- the test client --- */

#include <zmq.h>

#include "facture/blobclient.h"
#include "facture/curve.h"
#include "facture/json.h"
#include "facture/proto.h"
#include "facture/sha256.h"

int
fct_hc_open (fct_hc_t *hc, const char *endpoint, int tries)
{
  return fct_hc_open_curve (hc, endpoint, tries, NULL, NULL);
}

int
fct_hc_open_curve (fct_hc_t *hc, const char *endpoint, int tries, const char *key_path,
                   const char *server_key_path)
{
  memset (hc, 0, sizeof *hc);
  hc->ctx = zmq_ctx_new ();
  fct_farmlink_opts_t lo = { 0 };
  lo.zmq_ctx = hc->ctx;
  lo.endpoint = endpoint;
  lo.tries = tries > 0 ? tries : 3;
  lo.timeout_ms = 3000;
  fct_err_t err;
  fct_err_clear (&err);
  fct_curve_keypair_t kp, srv;
  if (key_path)
    {
      if (fct_curve_keypair_load (key_path, &kp, &err) != 0
          || fct_curve_keypair_load (server_key_path, &srv, &err) != 0)
        {
          fprintf (stderr, "harness: %s\n", err.msg);
          return -1;
        }
      lo.keypair = &kp;
      lo.server_public = srv.public_z85;
    }
  fct_farmlink_t *l = NULL;
  if (fct_farmlink_new (&lo, &l, &err) != 0)
    {
      fprintf (stderr, "harness: %s\n", err.msg);
      return -1;
    }
  hc->link = l;
  return 0;
}

void
fct_hc_close (fct_hc_t *hc)
{
  fct_farmlink_t *l = hc->link;
  fct_farmlink_destroy (&l);
  hc->link = NULL;
  if (hc->ctx)
    zmq_ctx_term (hc->ctx);
  hc->ctx = NULL;
}

static int
hc_request (fct_hc_t *hc, fct_msg_t *m, char **json, size_t *json_len, char *text, size_t tcap)
{
  fct_msg_t r;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_farmlink_request (hc->link, m, &r, &err) != 0)
    {
      fprintf (stderr, "harness: %s: %s\n", fct_proto_cmd_name (m->cmd), err.msg);
      return -1;
    }
  int status = r.status;
  if (text && tcap)
    snprintf (text, tcap, "%s", r.text);
  if (json)
    {
      *json = malloc (r.json_len + 1);
      if (*json)
        {
          memcpy (*json, r.json ? r.json : "", r.json_len);
          (*json)[r.json_len] = '\0';
          *json_len = r.json_len;
        }
    }
  fct_msg_clear (&r);
  return status;
}

int
fct_hc_declare (fct_hc_t *hc, const char *painting, unsigned tiles_expected)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_DECLARE);
  snprintf (m.painting, sizeof m.painting, "%s", painting);
  m.tiles_expected = tiles_expected;
  m.priority = 5;
  m.json = "{}";
  m.json_len = 2;
  return hc_request (hc, &m, NULL, NULL, NULL, 0);
}

int
fct_hc_submit_noop (fct_hc_t *hc, const char *job, const char *painting, const char *params)
{
  return fct_hc_submit_noop_files (hc, job, painting, params, NULL, NULL, 0);
}

int
fct_hc_submit_noop_files (fct_hc_t *hc, const char *job, const char *painting, const char *params,
                          const char *const *names, const char *const *paths, size_t n)
{
  fct_entry_t e[16];
  if (n > sizeof e / sizeof e[0])
    return -1;
  fct_err_t err;
  fct_err_clear (&err);
  for (size_t i = 0; i < n; i++)
    {
      memset (&e[i], 0, sizeof e[i]);
      snprintf (e[i].name, sizeof e[i].name, "%s", names[i]);
      if (fct_sha256_file (paths[i], e[i].sha, &e[i].size, &err) != 0
          || fct_farmlink_put_file (hc->link, paths[i], e[i].sha, NULL, &err) != 0)
        return -1;
    }
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_SUBMIT);
  snprintf (m.job, sizeof m.job, "%s", job);
  snprintf (m.kind, sizeof m.kind, "noop");
  snprintf (m.painting, sizeof m.painting, "%s", painting);
  m.json = params ? params : "{}";
  m.json_len = strlen (m.json);
  m.entries = e;
  m.nentries = n;
  return hc_request (hc, &m, NULL, NULL, NULL, 0);
}

int
fct_hc_job_state (fct_hc_t *hc, const char *job, char *state, size_t scap, char *reason,
                  size_t rcap, int *attempt)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = FCT_SCOPE_JOB;
  snprintf (m.id, sizeof m.id, "%s", job);
  char *json = NULL;
  size_t len = 0;
  if (scap)
    state[0] = '\0';
  if (rcap)
    reason[0] = '\0';
  int st = hc_request (hc, &m, &json, &len, NULL, 0);
  if (st == 200 && json)
    {
      fct_json_t *root = NULL;
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_json_parse (json, len, NULL, "STATUS", &root, &err) == 0)
        {
          const fct_json_t *j = fct_json_get (root, "job");
          if (scap)
            snprintf (state, scap, "%s", fct_json_string (fct_json_get (j, "state"), ""));
          if (rcap)
            snprintf (reason, rcap, "%s", fct_json_string (fct_json_get (j, "reason"), ""));
          if (attempt)
            *attempt = (int)fct_json_number (fct_json_get (j, "attempt"), -1);
          fct_json_free (&root);
        }
    }
  free (json);
  return st;
}

fct_json_t *
fct_hc_farm_status (fct_hc_t *hc)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = FCT_SCOPE_FARM;
  char *json = NULL;
  size_t len = 0;
  fct_json_t *root = NULL;
  if (hc_request (hc, &m, &json, &len, NULL, 0) == 200 && json)
    {
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_json_parse (json, len, NULL, "STATUS", &root, &err) != 0)
        root = NULL;
    }
  free (json);
  return root;
}

long long
fct_hc_counter (fct_hc_t *hc, const char *name)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = FCT_SCOPE_FARM;
  char *json = NULL;
  size_t len = 0;
  long long v = -1;
  if (hc_request (hc, &m, &json, &len, NULL, 0) == 200 && json)
    {
      fct_json_t *root = NULL;
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_json_parse (json, len, NULL, "STATUS", &root, &err) == 0)
        {
          const fct_json_t *c = fct_json_get (fct_json_get (root, "counters"), name);
          if (fct_json_type (c) == FCT_JSON_NUMBER)
            v = (long long)fct_json_number (c, -1);
          fct_json_free (&root);
        }
    }
  free (json);
  return v;
}

int
fct_hc_job_string (fct_hc_t *hc, const char *job, const char *key, char *out, size_t cap)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = FCT_SCOPE_JOB;
  snprintf (m.id, sizeof m.id, "%s", job);
  char *json = NULL;
  size_t len = 0;
  out[0] = '\0';
  int st = hc_request (hc, &m, &json, &len, NULL, 0);
  if (st == 200 && json)
    {
      fct_json_t *root = NULL;
      fct_err_t err;
      fct_err_clear (&err);
      if (fct_json_parse (json, len, NULL, "STATUS", &root, &err) == 0)
        {
          snprintf (out, cap, "%s",
                    fct_json_string (fct_json_get (fct_json_get (root, "job"), key), ""));
          fct_json_free (&root);
        }
    }
  free (json);
  return st;
}

#include "facture/fs.h"

int
fct_hc_fetch (fct_hc_t *hc, const char *job, const char *dest_dir)
{
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  m.scope = FCT_SCOPE_JOB;
  snprintf (m.id, sizeof m.id, "%s", job);
  char *json = NULL;
  size_t len = 0;
  if (hc_request (hc, &m, &json, &len, NULL, 0) != 200 || !json)
    {
      free (json);
      return -1;
    }
  fct_json_t *root = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  int n = -1;
  if (fct_json_parse (json, len, NULL, "STATUS", &root, &err) == 0
      && fct_mkdir_p (dest_dir, &err) == 0)
    {
      const fct_json_t *outs = fct_json_get (fct_json_get (root, "job"), "outputs");
      n = 0;
      for (size_t i = 0; i < fct_json_len (outs) && n >= 0; i++)
        {
          const fct_json_t *o = fct_json_at (outs, i);
          const char *name = fct_json_string (fct_json_get (o, "name"), "");
          uint8_t sha[FCT_SHA_LEN];
          char path[2048];
          snprintf (path, sizeof path, "%s/%s", dest_dir, name);
          if (fct_proto_unhex (fct_json_string (fct_json_get (o, "sha256"), ""), sha) != 0
              || fct_farmlink_get_file (hc->link, sha,
                                        (uint64_t)fct_json_number (fct_json_get (o, "size"), 0),
                                        path, &err)
                     != 0)
            {
              fprintf (stderr, "harness: fetch %s/%s: %s\n", job, name, err.msg);
              n = -1;
            }
          else
            n++;
        }
    }
  else
    fprintf (stderr, "harness: fetch %s: %s\n", job, err.msg);
  fct_json_free (&root);
  free (json);
  return n;
}
