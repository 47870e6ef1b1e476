/* bench.h: the little the benchmark programs share — a clock in seconds,
 * the path of a program of this build, and the decode leg that fit_tile
 * and stack_read both measure.  Header-only; benches only. */
#ifndef FACTURE_BENCH_H
#define FACTURE_BENCH_H

#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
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
