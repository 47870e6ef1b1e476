/* check.h: the assertions of Facture's test programs.
 *
 * CHECK(cond) records a failure with file and line and goes on;
 * REQUIRE(cond) stops the test.  CHECK_NEAR states its tolerance at the call.
 * A test program ends with `return fct_check_done ();`: exit 0 when nothing
 * failed, 1 otherwise.  SKIP(why) exits 77, which ctest reports as skipped.
 */
#ifndef FACTURE_TESTS_CHECK_H
#define FACTURE_TESTS_CHECK_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>

static int fct_check_failures_;

#define CHECK(cond)                                                            \
  do {                                                                         \
    if (!(cond)) {                                                             \
      fprintf (stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
      fct_check_failures_++;                                                   \
    }                                                                          \
  } while (0)

#define CHECK_MSG(cond, ...)                                                   \
  do {                                                                         \
    if (!(cond)) {                                                             \
      fprintf (stderr, "%s:%d: CHECK failed: %s: ", __FILE__, __LINE__, #cond); \
      fprintf (stderr, __VA_ARGS__);                                           \
      fputc ('\n', stderr);                                                    \
      fct_check_failures_++;                                                   \
    }                                                                          \
  } while (0)

#define REQUIRE(cond)                                                          \
  do {                                                                         \
    if (!(cond)) {                                                             \
      fprintf (stderr, "%s:%d: REQUIRE failed: %s\n", __FILE__, __LINE__, #cond); \
      exit (1);                                                                \
    }                                                                          \
  } while (0)

/* REQUIRE with a message (printf arguments), e.g. the error's text. */
#define REQUIRE_MSG(cond, ...)                                                 \
  do {                                                                         \
    if (!(cond)) {                                                             \
      fprintf (stderr, "%s:%d: REQUIRE failed: %s: ", __FILE__, __LINE__, #cond); \
      fprintf (stderr, __VA_ARGS__);                                           \
      fputc ('\n', stderr);                                                    \
      exit (1);                                                                \
    }                                                                          \
  } while (0)

#define CHECK_NEAR(a, b, tol)                                                  \
  do {                                                                         \
    double a_ = (a), b_ = (b), t_ = (tol);                                     \
    if (!(fabs (a_ - b_) <= t_)) {                                             \
      fprintf (stderr, "%s:%d: CHECK_NEAR failed: %s = %.9g, %s = %.9g, tol %.3g\n", \
               __FILE__, __LINE__, #a, a_, #b, b_, t_);                        \
      fct_check_failures_++;                                                   \
    }                                                                          \
  } while (0)

#define SKIP(...)                                                              \
  do {                                                                         \
    fprintf (stderr, "SKIP: ");                                                \
    fprintf (stderr, __VA_ARGS__);                                             \
    fputc ('\n', stderr);                                                      \
    exit (77);                                                                 \
  } while (0)

static inline int
fct_check_done (void)
{
  if (fct_check_failures_)
    fprintf (stderr, "%d check(s) failed\n", fct_check_failures_);
  return fct_check_failures_ ? 1 : 0;
}

#endif
