/* pool.c: a fixed pool of threads running parallel-for loops (facture/pool.h).
 *
 * A pool of T threads starts T - 1 pthreads; the thread that calls
 * fct_pool_for is the T-th participant, so a pool of 1 runs loops inline
 * with no thread at all.  Participant ids are fixed: the caller is 0, the
 * workers 1..T-1.  Each participant takes chunks one after another from a
 * shared atomic cursor, so at any moment at most one fn call runs per id:
 * ids are unique among concurrent calls, as per-thread scratch needs.
 *
 * Scheduling is dynamic (an atomic fetch-add of the next chunk), which
 * balances uneven rows (shadows, masked pixels) without a work-stealing
 * queue.  The automatic grain gives ~8 chunks per thread.
 *
 * Errors: the first fn that returns -1 stops the loop (other participants
 * stop taking new chunks; calls already running finish) and its message is
 * kept.  A nested or concurrent fct_pool_for on the same pool is refused
 * with FCT_EINVAL instead of deadlocking.
 *
 * Synchronisation: one mutex and two condition variables; a generation
 * counter wakes the workers for a new loop, a count of finished workers
 * wakes the caller.  The loop description lives in the pool and is written
 * only while no worker is inside a loop.
 */
#include "facture/pool.h"

#include <pthread.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* More threads than this is a configuration mistake. */
#define POOL_MAX_THREADS 1024

struct fct_pool;

typedef struct
{
  struct fct_pool *pool;
  int id;
  pthread_t tid;
} worker_t;

struct fct_pool
{
  int threads;       /* participants, including the caller */
  worker_t *workers; /* threads - 1 of them */
  int started;       /* workers actually created */

  pthread_mutex_t mu;
  pthread_cond_t wake; /* a new loop or shutdown */
  pthread_cond_t done; /* a worker finished its share */
  unsigned long generation;
  int finished; /* workers done with the current generation */
  bool shutdown;
  atomic_bool busy; /* a loop is running */

  /* The current loop (written by the caller before bumping generation). */
  fct_pool_fn fn;
  void *ctx;
  size_t n, grain;
  atomic_size_t next;
  atomic_bool stop;
  fct_err_t first; /* first error, guarded by mu */
};

int
fct_cpu_count (void)
{
  long n = sysconf (_SC_NPROCESSORS_ONLN);
  if (n < 1)
    return 1;
  return n > POOL_MAX_THREADS ? POOL_MAX_THREADS : (int)n;
}

/* Runs chunks of the current loop until none are left or the loop stops. */
static void
run_share (fct_pool_t *p, int id)
{
  fct_err_t err;
  fct_err_clear (&err);
  while (!atomic_load_explicit (&p->stop, memory_order_relaxed))
    {
      size_t b = atomic_fetch_add_explicit (&p->next, p->grain, memory_order_relaxed);
      if (b >= p->n)
        break;
      size_t e = p->n - b < p->grain ? p->n : b + p->grain;
      if (p->fn (p->ctx, b, e, id, &err) != 0)
        {
          atomic_store (&p->stop, true);
          pthread_mutex_lock (&p->mu);
          if (err.code == FCT_OK)
            fct_err_set (&err, FCT_EINTERNAL, "a parallel task failed without saying why");
          if (p->first.code == FCT_OK)
            p->first = err;
          pthread_mutex_unlock (&p->mu);
          break;
        }
    }
}

static void *
worker_main (void *arg)
{
  worker_t *w = arg;
  fct_pool_t *p = w->pool;
  unsigned long seen = 0;
  pthread_mutex_lock (&p->mu);
  for (;;)
    {
      while (!p->shutdown && p->generation == seen)
        pthread_cond_wait (&p->wake, &p->mu);
      if (p->shutdown)
        break;
      seen = p->generation;
      pthread_mutex_unlock (&p->mu);
      run_share (p, w->id);
      pthread_mutex_lock (&p->mu);
      p->finished++;
      pthread_cond_signal (&p->done);
    }
  pthread_mutex_unlock (&p->mu);
  return NULL;
}

int
fct_pool_new (int threads, fct_pool_t **pool, fct_err_t *err)
{
  if (!pool)
    return fct_err_set (err, FCT_EINVAL, "pool_new: NULL result pointer");
  *pool = NULL;
  if (threads <= 0)
    threads = fct_cpu_count ();
  if (threads > POOL_MAX_THREADS)
    return fct_err_set (err, FCT_ERANGE, "thread pool: %d threads asked, at most %d", threads,
                        POOL_MAX_THREADS);
  fct_pool_t *p = calloc (1, sizeof *p);
  if (!p)
    return fct_err_set (err, FCT_ENOMEM, "thread pool: out of memory");
  p->threads = threads;
  pthread_mutex_init (&p->mu, NULL);
  pthread_cond_init (&p->wake, NULL);
  pthread_cond_init (&p->done, NULL);
  atomic_init (&p->busy, false);
  atomic_init (&p->next, 0);
  atomic_init (&p->stop, false);
  fct_err_clear (&p->first);
  if (threads > 1)
    {
      p->workers = calloc ((size_t)threads - 1, sizeof *p->workers);
      if (!p->workers)
        {
          fct_pool_destroy (&p);
          return fct_err_set (err, FCT_ENOMEM, "thread pool: out of memory");
        }
      for (int i = 0; i < threads - 1; i++)
        {
          p->workers[i].pool = p;
          p->workers[i].id = i + 1;
          int rc = pthread_create (&p->workers[i].tid, NULL, worker_main, &p->workers[i]);
          if (rc != 0)
            {
              fct_pool_destroy (&p);
              return fct_err_errno (err, rc, "thread pool: cannot start thread %d of %d", i + 1,
                                    threads);
            }
          p->started++;
        }
    }
  *pool = p;
  return 0;
}

int
fct_pool_threads (const fct_pool_t *pool)
{
  return pool ? pool->threads : 1;
}

int
fct_pool_for (fct_pool_t *pool, size_t n, size_t grain, fct_pool_fn fn, void *ctx, fct_err_t *err)
{
  if (!pool || !fn)
    return fct_err_set (err, FCT_EINVAL, "pool_for: NULL pool or function");
  if (n == 0)
    return 0;
  if (n > SIZE_MAX / 4)
    return fct_err_set (err, FCT_ERANGE, "pool_for: %zu items is beyond any real loop", n);
  bool expect = false;
  if (!atomic_compare_exchange_strong (&pool->busy, &expect, true))
    return fct_err_set (err, FCT_EINVAL,
                        "pool_for: the pool is already running a loop (nested or concurrent "
                        "use of one pool); give each caller its own pool");
  if (grain > n)
    grain = n;
  if (grain == 0)
    {
      grain = n / ((size_t)pool->threads * 8);
      if (grain == 0)
        grain = 1;
    }
  /* No worker is inside a loop here (the previous call waited for all). */
  pool->fn = fn;
  pool->ctx = ctx;
  pool->n = n;
  pool->grain = grain;
  atomic_store (&pool->next, 0);
  atomic_store (&pool->stop, false);
  fct_err_clear (&pool->first);

  int workers = pool->started;
  if (workers > 0)
    {
      pthread_mutex_lock (&pool->mu);
      pool->finished = 0;
      pool->generation++;
      pthread_cond_broadcast (&pool->wake);
      pthread_mutex_unlock (&pool->mu);
    }
  run_share (pool, 0);
  pthread_mutex_lock (&pool->mu);
  while (pool->finished < workers)
    pthread_cond_wait (&pool->done, &pool->mu);
  fct_err_t first = pool->first;
  pthread_mutex_unlock (&pool->mu);
  atomic_store (&pool->busy, false);
  if (first.code != FCT_OK)
    {
      if (err && err->code == FCT_OK)
        *err = first;
      return -1;
    }
  return 0;
}

void
fct_pool_destroy (fct_pool_t **pool_p)
{
  if (!pool_p || !*pool_p)
    return;
  fct_pool_t *p = *pool_p;
  pthread_mutex_lock (&p->mu);
  p->shutdown = true;
  pthread_cond_broadcast (&p->wake);
  pthread_mutex_unlock (&p->mu);
  for (int i = 0; i < p->started; i++)
    pthread_join (p->workers[i].tid, NULL);
  free (p->workers);
  pthread_mutex_destroy (&p->mu);
  pthread_cond_destroy (&p->wake);
  pthread_cond_destroy (&p->done);
  free (p);
  *pool_p = NULL;
}
