/* bench.h: the little the benchmark programs share — a clock in seconds,
 * the path of a program of this build, a child run and timed, and the
 * decode leg that fit_tile and stack_read both measure.  Header-only;
 * benches only. */
#ifndef FACTURE_BENCH_H
#define FACTURE_BENCH_H

#include <errno.h>
#include <fcntl.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "facture/err.h"
#include "facture/image.h"

/* Seconds on clock id (CLOCK_MONOTONIC: wall; CLOCK_THREAD_CPUTIME_ID). */
static inline double
fct_bench_clock (clockid_t id)
{
  struct timespec ts;
  clock_gettime (id, &ts);
  return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

/* out = $FCT_BIN/name, else name beside this program (build/bin).
 * Returns 0, or -1 when the program's own path is unknown or too long. */
static inline int
fct_bench_sibling (char *out, size_t cap, const char *name)
{
  const char *bin = getenv ("FCT_BIN");
  char self[1024];
  if (!bin)
    {
      ssize_t n = readlink ("/proc/self/exe", self, sizeof self - 1);
      if (n <= 0)
        return -1;
      self[n] = '\0';
      char *slash = strrchr (self, '/');
      if (slash)
        *slash = '\0';
      bin = self;
    }
  int k = snprintf (out, cap, "%s/%s", bin, name);
  return k > 0 && (size_t)k < cap ? 0 : -1;
}

/* What fct_bench_run measured of a child. */
typedef struct
{
  double secs; /* wall time */
  double cpu;  /* user + system seconds (wait4) */
  long rss_kb; /* peak RSS */
} fct_bench_child_t;

/* Runs argv as a child and waits for it: its stdout and stderr appended to
 * log (NULL: this program's), and env (NULL, or name, value pairs ending
 * with a NULL name; a NULL value unsets) set in it first.  Returns its exit
 * status, -1 when it could not run or was killed; *out what it took. */
static inline int
fct_bench_run (char *const argv[], const char *log, const char *const *env, fct_bench_child_t *out)
{
  double t0 = fct_bench_clock (CLOCK_MONOTONIC);
  pid_t pid = fork ();
  if (pid < 0)
    return -1;
  if (pid == 0)
    {
      int fd = log ? open (log, O_WRONLY | O_CREAT | O_APPEND, 0644) : -1;
      if (fd >= 0)
        {
          dup2 (fd, 1);
          dup2 (fd, 2);
        }
      for (size_t i = 0; env && env[i]; i += 2)
        {
          if (env[i + 1])
            setenv (env[i], env[i + 1], 1);
          else
            unsetenv (env[i]);
        }
      execv (argv[0], argv);
      fprintf (stderr, "cannot run %s: %s\n", argv[0], strerror (errno));
      _exit (127);
    }
  int st = 0;
  struct rusage ru;
  memset (&ru, 0, sizeof ru);
  if (wait4 (pid, &st, 0, &ru) < 0)
    return -1;
  out->secs = fct_bench_clock (CLOCK_MONOTONIC) - t0;
  out->cpu = (double)ru.ru_utime.tv_sec + ru.ru_utime.tv_usec * 1e-6 + (double)ru.ru_stime.tv_sec
             + ru.ru_stime.tv_usec * 1e-6;
  out->rss_kb = ru.ru_maxrss;
  return WIFEXITED (st) ? WEXITSTATUS (st) : -1;
}

/* The decode leg: each image of paths read whole through the image
 * adapter, in strips of `rows` rows, into buf[thread] (cap bytes each),
 * as 8-bit codes (fct_image_reader_read_rows_u8, what the fit reads its
 * 8-bit photographs with), or as float rows with as_float. */
typedef struct
{
  char **paths;
  void **buf;
  size_t cap;
  int rows;
  bool as_float;
} fct_bench_decode_t;

/* A task for fct_pool_for over the images (vctx: fct_bench_decode_t). */
static inline int
fct_bench_decode_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  const fct_bench_decode_t *d = vctx;
  for (size_t k = begin; k < end; k++)
    {
      fct_image_reader_t *r = NULL;
      if (fct_image_reader_open (d->paths[k], &r, err) != 0)
        return -1;
      const fct_image_info_t *info = fct_image_reader_info (r);
      int rc = 0;
      if ((size_t)info->width * (size_t)d->rows * 3 * (d->as_float ? sizeof (float) : 1) > d->cap)
        rc = fct_err_set (err, FCT_ERANGE, "%s: wider than the decode buffer", d->paths[k]);
      for (int y = 0; rc == 0 && y < info->height; y += d->rows)
        {
          int y1 = y + d->rows < info->height ? y + d->rows : info->height;
          rc = d->as_float ? fct_image_reader_read_rows (r, y, y1, 3, d->buf[thread], err)
                           : fct_image_reader_read_rows_u8 (r, y, y1, 3, d->buf[thread], err);
        }
      fct_image_reader_destroy (&r);
      if (rc != 0)
        return -1;
    }
  return 0;
}

#endif
