/* The checker's own test: histories with a lost job, a duplicated result,
 * an unexpected result and a recovered job must each be reported, and a
 * clean history must pass.  A checker that cannot fail would make every
 * fault test pass vacuously. */
#include <stdio.h>
#include <string.h>

#include "check.h"
#include "harness.h"

static fct_checker_t ck;

int
main (void)
{
  fct_ck_report_t r;

  /* Clean: two jobs submitted, acknowledged, stored once, done. */
  fct_ck_init (&ck);
  fct_ck_submit (&ck, "p.r00_c00");
  fct_ck_ack (&ck, "p.r00_c00");
  fct_ck_submit (&ck, "p.r00_c01");
  fct_ck_ack (&ck, "p.r00_c01");
  fct_ck_stored (&ck, "p.r00_c00");
  fct_ck_stored (&ck, "p.r00_c01");
  fct_ck_done (&ck, "p.r00_c00");
  fct_ck_done (&ck, "p.r00_c01");
  fct_ck_check (&ck, &r);
  CHECK (fct_ck_ok (&r) && r.acked == 2 && r.done == 2);

  /* Lost: acknowledged but never done. */
  fct_ck_submit (&ck, "p.lost");
  fct_ck_ack (&ck, "p.lost");
  fct_ck_check (&ck, &r);
  CHECK (!fct_ck_ok (&r) && r.lost == 1);
  fct_ck_held (&ck, "p.lost"); /* held with its reason counts as accounted for */
  fct_ck_check (&ck, &r);
  CHECK (fct_ck_ok (&r) && r.held == 1);

  /* Duplicated: stored twice. */
  fct_ck_stored (&ck, "p.r00_c00");
  fct_ck_check (&ck, &r);
  CHECK (!fct_ck_ok (&r) && r.duplicated == 1);

  /* Unexpected: a result nobody submitted. */
  fct_ck_init (&ck);
  fct_ck_submit (&ck, "a");
  fct_ck_ack (&ck, "a");
  fct_ck_done (&ck, "a");
  fct_ck_stored (&ck, "ghost");
  fct_ck_check (&ck, &r);
  CHECK (!fct_ck_ok (&r) && r.unexpected == 1);

  /* Recovered: the ack was lost (agent killed) but the job ran: allowed. */
  fct_ck_init (&ck);
  fct_ck_submit (&ck, "a");
  fct_ck_ack (&ck, "a");
  fct_ck_done (&ck, "a");
  fct_ck_submit (&ck, "b");
  fct_ck_done (&ck, "b");
  fct_ck_check (&ck, &r);
  CHECK (fct_ck_ok (&r) && r.recovered == 1);

  /* Log scanning: the lines the agent and workers print. */
  char path[] = "/tmp/fct-ck-XXXXXX";
  int fd = mkstemp (path);
  REQUIRE (fd >= 0);
  FILE *f = fdopen (fd, "w");
  fprintf (f,
           "2026-12-13T07:00:00Z facture-capture INFO SUBMIT job=p.t1 status=201 tiles=1\n"
           "2026-12-13T07:00:00Z facture-capture INFO SUBMIT job=p.t2 status=503\n"
           "2026-12-13T07:00:01Z facture-worker INFO RESULT job=p.t1 attempt=1 outcome=stored\n"
           "2026-12-13T07:00:01Z facture-worker INFO RESULT job=p.t1 attempt=2 outcome=duplicate\n"
           "noise SUBMIT without fields\n");
  fclose (f);
  fct_ck_init (&ck);
  CHECK (fct_ck_scan_log (&ck, path) == 3);
  fct_ck_done (&ck, "p.t1");
  fct_ck_check (&ck, &r);
  CHECK (r.acked == 1 && r.lost == 0 && r.duplicated == 0 && ck.n == 2);
  remove (path);
  return fct_check_done ();
}
