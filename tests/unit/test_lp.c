/* Unit tests of facture/lp.h: the real 240-light LP file (skipped, saying
 * so, when the shared data is absent), and every malformed case the rules
 * name: count mismatch, N = 0, N > 1000, zero / NaN vectors, missing
 * tokens, CRLF endings, names with spaces, Windows paths. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"
#include "facture/lp.h"

static int
parse (const char *text, fct_lp_t *lp, fct_err_t *err)
{
  fct_err_clear (err);
  return fct_lp_parse (text, strlen (text), "t.lp", lp, err);
}

static void
expect_fail (const char *text, fct_code_t code, const char *needle)
{
  fct_lp_t lp = { 0 };
  fct_err_t err;
  int rc = parse (text, &lp, &err);
  CHECK_MSG (rc == -1 && err.code == code && lp.count == 0 && lp.entries == NULL,
             "text <<%s>> rc %d code %d", text, rc, (int)err.code);
  CHECK_MSG (strstr (err.msg, needle) != NULL, "message \"%s\" lacks \"%s\"", err.msg, needle);
}

static void
test_real_file (void)
{
  const char *data = getenv ("FCT_DATA_DIR");
  char p[4096];
  snprintf (p, sizeof p, "%s/rti-loewenkopf-240/dirs.lp", data ? data : "../shared/data");
  if (!fct_is_file (p))
    {
      printf ("real LP check skipped: %s is absent\n", p);
      return;
    }
  fct_lp_t lp = { 0 };
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_lp_read (p, &lp, &err) == 0);
  CHECK (lp.count == 240);
  CHECK (!strcmp (lp.entries[0].name, "jpg/Loewenkopf_klein_0001.jpg"));
  CHECK (!strcmp (fct_lp_basename (lp.entries[239].name), "Loewenkopf_klein_0240.jpg"));
  /* First line of the file: -0.0019356994 -0.14720464 0.98910415, length
   * 1.000 to 8 digits; after normalisation equal within 1e-7. */
  CHECK_NEAR (lp.entries[0].dir.x, -0.0019356994, 1e-7);
  CHECK_NEAR (lp.entries[0].dir.y, -0.14720464, 1e-7);
  CHECK_NEAR (lp.entries[0].dir.z, 0.98910415, 1e-7);
  int unit = 1, upper = 1;
  double zmin = 1;
  for (size_t i = 0; i < lp.count; i++)
    {
      unit &= fabs (fct_vec3_len (lp.entries[i].dir) - 1) < 1e-12; /* double rounding */
      upper &= lp.entries[i].dir.z > 0;
      zmin = fmin (zmin, lp.entries[i].dir.z);
    }
  CHECK (unit && upper);
  /* The README: elevations reach grazing, lz about 0.02. */
  CHECK (zmin < 0.1);
  /* Write it back and read again: 6 decimals, so within 1e-6 per component
   * (5e-7 rounding, plus renormalisation). */
  char tmpdir[512], out[1024];
  snprintf (tmpdir, sizeof tmpdir, "%s/fct_test_lp_XXXXXX",
            getenv ("TMPDIR") ? getenv ("TMPDIR") : "/tmp");
  REQUIRE (mkdtemp (tmpdir));
  snprintf (out, sizeof out, "%s/copy.lp", tmpdir);
  REQUIRE (fct_lp_write (out, &lp, &err) == 0);
  fct_lp_t back = { 0 };
  REQUIRE (fct_lp_read (out, &back, &err) == 0);
  CHECK (back.count == lp.count);
  double worst = 0;
  int names = 1;
  for (size_t i = 0; i < lp.count && i < back.count; i++)
    {
      worst = fmax (worst, fabs (back.entries[i].dir.x - lp.entries[i].dir.x));
      worst = fmax (worst, fabs (back.entries[i].dir.y - lp.entries[i].dir.y));
      worst = fmax (worst, fabs (back.entries[i].dir.z - lp.entries[i].dir.z));
      names &= !strcmp (back.entries[i].name, lp.entries[i].name);
    }
  CHECK (names);
  CHECK_NEAR (worst, 0.0, 1e-6);
  fct_lp_free (&back);
  fct_lp_free (&lp);
  CHECK (lp.entries == NULL && lp.count == 0);
  CHECK (fct_rm_rf (tmpdir, &err) == 0);
}

int
main (void)
{
  test_real_file ();

  fct_lp_t lp = { 0 };
  fct_err_t err;

  /* A good file with CRLF endings, blank lines, tabs, a name with spaces,
   * a Windows path, an unnormalised vector and exponents. */
  const char *good = "3\r\n"
                     "\r\n"
                     "C:\\capture\\img_001.jpg 0 0 2\r\n"
                     "my photo  two.jpg\t1e0  0 0\r\n"
                     "  three.JPG -3 4 0.0E+00   \r\n";
  REQUIRE (parse (good, &lp, &err) == 0);
  CHECK (lp.count == 3);
  CHECK (!strcmp (lp.entries[0].name, "C:\\capture\\img_001.jpg"));
  CHECK (!strcmp (fct_lp_basename (lp.entries[0].name), "img_001.jpg"));
  CHECK (!strcmp (lp.entries[1].name, "my photo two.jpg")); /* joined by one space */
  CHECK (!strcmp (lp.entries[2].name, "three.JPG"));
  CHECK (lp.entries[0].dir.x == 0 && lp.entries[0].dir.z == 1);
  CHECK (lp.entries[1].dir.x == 1);
  CHECK_NEAR (lp.entries[2].dir.x, -0.6, 1e-15); /* 3-4-5 triangle, double rounding */
  CHECK_NEAR (lp.entries[2].dir.y, 0.8, 1e-15);
  fct_lp_free (&lp);
  /* No final newline, LF only. */
  REQUIRE (parse ("1\nx.jpg 0.1 0.2 0.9", &lp, &err) == 0);
  CHECK (lp.count == 1);
  fct_lp_free (&lp);
  CHECK (!strcmp (fct_lp_basename ("a/b\\c.jpg"), "c.jpg"));
  CHECK (!strcmp (fct_lp_basename ("plain.jpg"), "plain.jpg"));
  CHECK (!strcmp (fct_lp_basename ("dir/"), ""));

  /* Bad files.  Each message names the file and, where there is one, the line. */
  expect_fail ("", FCT_EFORMAT, "t.lp: empty");
  expect_fail ("\n  \n", FCT_EFORMAT, "t.lp: empty");
  expect_fail ("0\n", FCT_ERANGE, "t.lp:1: 0 lights");
  expect_fail ("1001\n", FCT_ERANGE, "1001 lights");
  expect_fail ("-3\n", FCT_ERANGE, "t.lp:1:");
  expect_fail ("2.5\na 0 0 1\n", FCT_EFORMAT, "t.lp:1: expected the number of lights");
  expect_fail ("lights\n", FCT_EFORMAT, "t.lp:1:");
  expect_fail ("2 3\n", FCT_EFORMAT, "t.lp:1:");
  expect_fail ("3\na 0 0 1\nb 0 1 0\n", FCT_EFORMAT, "3 lights declared on the first line but 2");
  expect_fail ("1\na 0 0 1\nb 0 1 0\n", FCT_EFORMAT, "t.lp:3: more entries than the 1 declared");
  expect_fail ("2\na 0 0 1\nb 0 0 0\n", FCT_EFORMAT, "t.lp:3: zero light vector");
  expect_fail ("1\na 1e-200 0 0\n", FCT_EFORMAT, "t.lp:2: zero light vector");
  expect_fail ("1\na nan 0 1\n", FCT_EFORMAT, "t.lp:2: lx is \"nan\"");
  expect_fail ("1\na 0 inf 1\n", FCT_EFORMAT, "t.lp:2: ly is \"inf\"");
  expect_fail ("1\na 0 0 0x1p0\n", FCT_EFORMAT, "t.lp:2: lz");
  expect_fail ("1\na 0 0 1e999\n", FCT_EFORMAT, "t.lp:2: lz");
  expect_fail ("1\na 0 0 1.\n.5\n", FCT_EFORMAT, "t.lp:3:"); /* "1." is fine, extra line not */
  expect_fail ("1\na 0 1\n", FCT_EFORMAT,
               "t.lp:2: expected \"<filename> <lx> <ly> <lz>\", found 3 tokens");
  expect_fail ("1\n0 0 1\n", FCT_EFORMAT, "found 3 tokens");
  expect_fail ("1\na 0 0 1e\n", FCT_EFORMAT, "t.lp:2: lz");
  expect_fail ("1\na 0 - 1\n", FCT_EFORMAT, "t.lp:2: ly");
  {
    /* A NUL inside the text. */
    const char t[] = "1\na\0b 0 0 1\n";
    fct_err_clear (&err);
    CHECK (fct_lp_parse (t, sizeof t - 1, "t.lp", &lp, &err) == -1 && err.code == FCT_EFORMAT);
    CHECK (strstr (err.msg, "t.lp:2:") != NULL);
  }
  {
    /* An overlong line. */
    size_t n = 20000;
    char *t = malloc (n + 16);
    REQUIRE (t);
    strcpy (t, "1\n");
    memset (t + 2, 'a', n);
    strcpy (t + 2 + n, " 0 0 1\n");
    fct_err_clear (&err);
    CHECK (fct_lp_parse (t, strlen (t), "t.lp", &lp, &err) == -1 && err.code == FCT_ERANGE);
    free (t);
  }
  /* Missing file. */
  fct_err_clear (&err);
  CHECK (fct_lp_read ("/nonexistent/dome.lp", &lp, &err) == -1 && err.code == FCT_ENOENT);
  CHECK (strstr (err.msg, "dome.lp") != NULL);
  fct_lp_free (NULL);

  /* Writer refusals. */
  char tmpdir[512], out[1024];
  snprintf (tmpdir, sizeof tmpdir, "%s/fct_test_lp_XXXXXX",
            getenv ("TMPDIR") ? getenv ("TMPDIR") : "/tmp");
  REQUIRE (mkdtemp (tmpdir));
  snprintf (out, sizeof out, "%s/w.lp", tmpdir);
  fct_lp_entry_t e[2] = { { "ok name.jpg", { 0, 0, 2 } }, { "tab\there.jpg", { 0, 0, 1 } } };
  fct_lp_t w = { 2, e };
  fct_err_clear (&err);
  CHECK (fct_lp_write (out, &w, &err) == -1 && err.code == FCT_EINVAL && !fct_is_file (out));
  e[1].name = "b.jpg";
  e[1].dir = fct_vec3 (0, 0, 0);
  fct_err_clear (&err);
  CHECK (fct_lp_write (out, &w, &err) == -1 && err.code == FCT_EINVAL);
  e[1].dir = fct_vec3 (1, 1, 0);
  fct_err_clear (&err);
  REQUIRE (fct_lp_write (out, &w, &err) == 0);
  char *text = NULL;
  size_t len;
  REQUIRE (fct_read_file (out, 1000, &text, &len, &err) == 0);
  CHECK (!strcmp (text,
                  "2\nok name.jpg 0.000000 0.000000 1.000000\nb.jpg 0.707107 0.707107 0.000000\n"));
  free (text);
  REQUIRE (fct_lp_read (out, &lp, &err) == 0);
  CHECK (lp.count == 2 && !strcmp (lp.entries[0].name, "ok name.jpg"));
  fct_lp_free (&lp);
  fct_lp_t empty = { 0, NULL };
  fct_err_clear (&err);
  CHECK (fct_lp_write (out, &empty, &err) == -1 && err.code == FCT_ERANGE);
  CHECK (fct_rm_rf (tmpdir, &err) == 0);
  return fct_check_done ();
}
