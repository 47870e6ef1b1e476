/* Unit tests of facture/pool.h: coverage of every item exactly once, the
 * calling thread takes part, thread ids are unique among concurrent calls,
 * errors stop the loop and are reported, nested use is refused. */
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "check.h"
#include "facture/pool.h"

typedef struct
{
  int threads;
  atomic_int *hits;      /* per item */
  atomic_int active[64]; /* calls running per thread id */
  atomic_int overlap;    /* times an id was used twice at once */
  atomic_int bad_id;
  atomic_int used[64]; /* calls per id */
  pthread_t caller;
  atomic_int caller_ran;
} cover_t;

static void
spin (int us)
{
  struct timespec ts = { 0, us * 1000L };
  nanosleep (&ts, NULL);
}

static int
cover_fn (void *ctx, size_t b, size_t e, int thread, fct_err_t *err)
{
  cover_t *c = ctx;
  if (thread < 0 || thread >= c->threads || thread >= 64)
    {
      atomic_fetch_add (&c->bad_id, 1);
      return 0;
    }
  if (atomic_fetch_add (&c->active[thread], 1) != 0)
    atomic_fetch_add (&c->overlap, 1);
  if (pthread_equal (pthread_self (), c->caller))
    atomic_store (&c->caller_ran, 1);
  atomic_fetch_add (&c->used[thread], 1);
  for (size_t i = b; i < e; i++)
    atomic_fetch_add (&c->hits[i], 1);
  spin (200); /* long enough that the other threads get chunks too */
  atomic_fetch_sub (&c->active[thread], 1);
  return 0;
}

typedef struct
{
  size_t fail_at;
  atomic_size_t calls_after;
  atomic_int stopped_seen;
} fail_t;

static int
fail_fn (void *ctx, size_t b, size_t e, int thread, fct_err_t *err)
{
  fail_t *f = ctx;
  if (f->fail_at >= b && f->fail_at < e)
    return fct_err_set (err, FCT_EFORMAT, "item %zu is bad", f->fail_at);
  atomic_fetch_add (&f->calls_after, 1);
  /* Each good item takes a little while (and yields the core), so that a
   * failing thread descheduled on a loaded machine cannot be overtaken by
   * the whole loop: without this, the others ran the 100000 trivial items
   * in the few ms it waited (once, under ASan in CI). */
  spin (20);
  return 0;
}

static int
silent_fail_fn (void *ctx, size_t b, size_t e, int thread, fct_err_t *err)
{
  return -1; /* forgets to set err */
}

typedef struct
{
  fct_pool_t *pool;
  atomic_int nested_rc;
  atomic_int nested_code;
} nest_t;

static int
noop_fn (void *ctx, size_t b, size_t e, int thread, fct_err_t *err)
{
  return 0;
}

static int
nest_fn (void *ctx, size_t b, size_t e, int thread, fct_err_t *err)
{
  nest_t *n = ctx;
  fct_err_t e2;
  fct_err_clear (&e2);
  int rc = fct_pool_for (n->pool, 10, 1, noop_fn, NULL, &e2);
  atomic_store (&n->nested_rc, rc);
  atomic_store (&n->nested_code, (int)e2.code);
  return 0;
}

static void
run_cover (int threads, size_t n, size_t grain)
{
  fct_err_t err;
  fct_err_clear (&err);
  fct_pool_t *pool = NULL;
  REQUIRE (fct_pool_new (threads, &pool, &err) == 0);
  CHECK (fct_pool_threads (pool) == threads);
  cover_t *c = calloc (1, sizeof *c);
  REQUIRE (c);
  c->threads = threads;
  c->hits = calloc (n ? n : 1, sizeof *c->hits);
  REQUIRE (c->hits);
  c->caller = pthread_self ();
  /* Two loops on one pool: the pool is reusable. */
  for (int rep = 0; rep < 2; rep++)
    CHECK (fct_pool_for (pool, n, grain, cover_fn, c, &err) == 0);
  int all_twice = 1;
  for (size_t i = 0; i < n; i++)
    all_twice &= atomic_load (&c->hits[i]) == 2;
  CHECK_MSG (all_twice, "threads %d n %zu grain %zu: an item was missed or repeated", threads, n,
             grain);
  CHECK (atomic_load (&c->overlap) == 0);
  CHECK (atomic_load (&c->bad_id) == 0);
  if (threads == 1 && n > 0)
    CHECK (atomic_load (&c->caller_ran) == 1); /* with no workers, only the caller */
  free (c->hits);
  free (c);
  fct_pool_destroy (&pool);
  CHECK (pool == NULL);
}

/* Participation and distinct ids, proven without timing luck: a pool of T
 * (T - 1 workers + the caller) runs T items of grain 1, and each item
 * waits until all T have started.  That can only happen if every
 * participant, the caller included, holds one item at the same time, so
 * the T ids seen must be distinct and cover 0..T-1.  If a participant were
 * missing, the wait would time out (5 s, far above any scheduling delay)
 * and the checks fail. */
typedef struct
{
  int n;
  atomic_int started;
  atomic_int met;
  atomic_int by_caller;
  atomic_int id_seen[16];
  pthread_t caller;
} meet_t;

static int
meet_fn (void *ctx, size_t b, size_t e, int thread, fct_err_t *err)
{
  meet_t *m = ctx;
  if (pthread_equal (pthread_self (), m->caller))
    atomic_fetch_add (&m->by_caller, 1);
  if (thread >= 0 && thread < 16)
    atomic_fetch_add (&m->id_seen[thread], 1);
  atomic_fetch_add (&m->started, 1);
  struct timespec t0, t;
  clock_gettime (CLOCK_MONOTONIC, &t0);
  for (;;)
    {
      if (atomic_load (&m->started) >= m->n)
        {
          atomic_fetch_add (&m->met, 1);
          return 0;
        }
      clock_gettime (CLOCK_MONOTONIC, &t);
      if (t.tv_sec - t0.tv_sec > 5)
        return 0;
      spin (50);
    }
}

static void
test_all_participate (int threads)
{
  fct_err_t err;
  fct_err_clear (&err);
  fct_pool_t *pool = NULL;
  REQUIRE (fct_pool_new (threads, &pool, &err) == 0);
  for (int rep = 0; rep < 3; rep++)
    {
      meet_t m;
      memset (&m, 0, sizeof m);
      m.n = threads;
      m.caller = pthread_self ();
      CHECK (fct_pool_for (pool, (size_t)threads, 1, meet_fn, &m, &err) == 0);
      CHECK_MSG (atomic_load (&m.met) == threads, "pool of %d: only %d met", threads,
                 atomic_load (&m.met));
      CHECK (atomic_load (&m.by_caller) == 1);
      int distinct = 1;
      for (int t = 0; t < threads; t++)
        distinct &= atomic_load (&m.id_seen[t]) == 1;
      CHECK_MSG (distinct, "pool of %d: thread ids not distinct among concurrent calls", threads);
    }
  fct_pool_destroy (&pool);
}

int
main (void)
{
  test_all_participate (2);
  test_all_participate (4);
  CHECK (fct_cpu_count () >= 1);
  run_cover (1, 100, 0);
  run_cover (4, 1000, 0);
  run_cover (4, 1000, 7);
  run_cover (3, 5, 100); /* grain larger than n */
  run_cover (8, 3, 1);   /* more threads than items */
  run_cover (2, 0, 0);   /* nothing to do */

  fct_err_t err;
  fct_err_clear (&err);
  fct_pool_t *pool = NULL;
  REQUIRE (fct_pool_new (0, &pool, &err) == 0);
  CHECK (fct_pool_threads (pool) == fct_cpu_count ());
  fct_pool_destroy (&pool);
  fct_pool_destroy (&pool); /* NULL is fine */

  REQUIRE (fct_pool_new (4, &pool, &err) == 0);
  /* An error stops the loop and reaches the caller with its message. */
  fail_t f = { .fail_at = 3 };
  atomic_init (&f.calls_after, 0);
  fct_err_clear (&err);
  CHECK (fct_pool_for (pool, 100000, 1, fail_fn, &f, &err) == -1);
  CHECK (err.code == FCT_EFORMAT && strstr (err.msg, "item 3 is bad"));
  /* Stopped early: far fewer than 100000 chunks ran (other threads stop
   * taking chunks once the flag is set; 99000 leaves ample slack). */
  CHECK (atomic_load (&f.calls_after) < 99000);
  /* A failing fn that sets no message still yields an error. */
  fct_err_clear (&err);
  CHECK (fct_pool_for (pool, 10, 1, silent_fail_fn, NULL, &err) == -1 && err.code != FCT_OK);
  /* The pool still works after errors. */
  fct_err_clear (&err);
  CHECK (fct_pool_for (pool, 10, 1, noop_fn, NULL, &err) == 0);
  /* Nested use of the same pool is refused, not a deadlock. */
  nest_t nt = { .pool = pool };
  atomic_init (&nt.nested_rc, 0);
  CHECK (fct_pool_for (pool, 1, 1, nest_fn, &nt, &err) == 0);
  CHECK (atomic_load (&nt.nested_rc) == -1 && atomic_load (&nt.nested_code) == FCT_EINVAL);
  fct_err_clear (&err);
  CHECK (fct_pool_for (NULL, 10, 1, noop_fn, NULL, &err) == -1 && err.code == FCT_EINVAL);
  fct_pool_destroy (&pool);

  fct_err_clear (&err);
  CHECK (fct_pool_new (100000, &pool, &err) == -1 && err.code == FCT_ERANGE && pool == NULL);
  return fct_check_done ();
}
