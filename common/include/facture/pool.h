/* pool.h: a fixed pool of worker threads running parallel-for loops.
 *
 * fct_pool_for splits [0, n) into chunks and runs fn on them on every
 * thread of the pool plus the calling thread, returning when all are done.
 * Threads share only what fn's ctx points to; fn must not call
 * fct_pool_for on the same pool.  One loop at a time per pool.
 */
#ifndef FACTURE_POOL_H
#define FACTURE_POOL_H

#include <stddef.h>

#include "facture/err.h"

#ifdef __cplusplus
extern "C"
{
#endif

  typedef struct fct_pool fct_pool_t;

  /* fn runs items [begin, end); `thread` is 0..threads-1, unique among the
   * calls running at the same time (for per-thread scratch buffers).
   * Returns 0, or -1 to stop the loop (the first error is kept). */
  typedef int (*fct_pool_fn) (void *ctx, size_t begin, size_t end, int thread, fct_err_t *err);

  /* threads <= 0 means the number of online CPUs.  Caller owns the result;
   * free with fct_pool_destroy. */
  int fct_pool_new (int threads, fct_pool_t **pool, fct_err_t *err);

  /* Total threads that run a loop (the pool's plus the caller). */
  int fct_pool_threads (const fct_pool_t *pool);

  /* Runs fn over [0, n) in chunks of about `grain` items (grain 0: automatic).
   * Returns 0, or -1 with the first error any call reported. */
  int fct_pool_for (fct_pool_t *pool, size_t n, size_t grain, fct_pool_fn fn, void *ctx,
                    fct_err_t *err);

  void fct_pool_destroy (fct_pool_t **pool_p);

  /* Online CPUs (sysconf), at least 1. */
  int fct_cpu_count (void);

#ifdef __cplusplus
}
#endif
#endif
