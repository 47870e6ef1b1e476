/* bench.h: the little the benchmark programs share — a clock in seconds
 * and the path of a program of this build.  Header-only; benches only. */
#ifndef FACTURE_BENCH_H
#define FACTURE_BENCH_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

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

#endif
