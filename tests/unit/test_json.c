/* Unit tests of facture/json.h: the reader on valid and hostile input
 * (with line:column errors and every limit), and the writer's escaping,
 * number round trips, misuse detection and file output. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"
#include "facture/json.h"

static fct_json_t *
parse_ok (const char *text)
{
  fct_json_t *root = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  int rc = fct_json_parse (text, strlen (text), NULL, "t.json", &root, &err);
  CHECK_MSG (rc == 0, "<<%s>>: %s", text, err.msg);
  return root;
}

static void
parse_bad (const char *text, const fct_json_limits_t *lim, fct_code_t code, const char *needle)
{
  fct_json_t *root = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  int rc = fct_json_parse (text, strlen (text), lim, "t.json", &root, &err);
  CHECK_MSG (rc == -1 && root == NULL && err.code == code, "<<%.60s>> rc %d code %d msg %s", text,
             rc, (int)err.code, err.msg);
  CHECK_MSG (strstr (err.msg, needle) != NULL, "<<%.60s>>: message \"%s\" lacks \"%s\"", text,
             err.msg, needle);
}

int
main (void)
{
  fct_err_t err;
  fct_err_clear (&err);

  /* A document with every type. */
  fct_json_t *r = parse_ok ("\xef\xbb\xbf { \"id\": \"p1\", \"dpi\": 660.5, \"n\": -12e-1,\n"
                            "  \"ok\": true, \"no\": false, \"nil\": null,\n"
                            "  \"grid\": [1, [2, 3], {}], \"empty\": [],\n"
                            "  \"esc\": \"a\\\"b\\\\c\\/d\\b\\f\\n\\r\\t\\u00e9\\ud83d\\ude00\",\n"
                            "  \"utf8\": \"L\xc3\xb6wenkopf\", \"dup\": 1, \"dup\": 2 }\n");
  REQUIRE (r);
  CHECK (fct_json_type (r) == FCT_JSON_OBJECT);
  CHECK (!strcmp (fct_json_string (fct_json_get (r, "id"), ""), "p1"));
  CHECK (fct_json_number (fct_json_get (r, "dpi"), 0) == 660.5);
  CHECK (fct_json_number (fct_json_get (r, "n"), 0) == -1.2);
  CHECK (fct_json_bool (fct_json_get (r, "ok"), false) == true);
  CHECK (fct_json_bool (fct_json_get (r, "no"), true) == false);
  CHECK (fct_json_type (fct_json_get (r, "nil")) == FCT_JSON_NULL && fct_json_get (r, "nil"));
  const fct_json_t *g = fct_json_get (r, "grid");
  CHECK (fct_json_len (g) == 3 && fct_json_number (fct_json_at (g, 0), 0) == 1);
  CHECK (fct_json_number (fct_json_at (fct_json_at (g, 1), 1), 0) == 3);
  CHECK (fct_json_type (fct_json_at (g, 2)) == FCT_JSON_OBJECT
         && fct_json_len (fct_json_at (g, 2)) == 0);
  CHECK (fct_json_at (g, 3) == NULL);
  CHECK (fct_json_len (fct_json_get (r, "empty")) == 0);
  CHECK (!strcmp (fct_json_string (fct_json_get (r, "esc"), ""),
                  "a\"b\\c/d\b\f\n\r\t\xc3\xa9\xf0\x9f\x98\x80"));
  CHECK (!strcmp (fct_json_string (fct_json_get (r, "utf8"), ""), "L\xc3\xb6wenkopf"));
  /* Duplicates: the last wins, and iteration shows it once. */
  CHECK (fct_json_number (fct_json_get (r, "dup"), 0) == 2);
  size_t dups = 0;
  for (size_t i = 0; i < fct_json_len (r); i++)
    dups += !strcmp (fct_json_key_at (r, i), "dup");
  CHECK (dups == 1);
  CHECK (fct_json_len (r) == 11);
  CHECK (!strcmp (fct_json_key_at (r, 0), "id") && fct_json_key_at (r, 99) == NULL);
  CHECK (fct_json_key_at (g, 0) == NULL); /* not an object */
  /* Fallbacks. */
  CHECK (fct_json_number (fct_json_get (r, "id"), -5) == -5);
  CHECK (fct_json_get (r, "missing") == NULL && fct_json_get (g, "x") == NULL);
  CHECK (fct_json_string (NULL, "fb")[0] == 'f');
  /* Required fields. */
  double d;
  const char *s;
  CHECK (fct_json_req_number (r, "dpi", "t.json", &d, &err) == 0 && d == 660.5);
  CHECK (fct_json_req_string (r, "id", "t.json", &s, &err) == 0 && !strcmp (s, "p1"));
  fct_err_clear (&err);
  CHECK (fct_json_req_number (r, "id", "painting.json", &d, &err) == -1 && err.code == FCT_EFORMAT);
  CHECK (strstr (err.msg, "painting.json: field \"id\" must be a number, found a string"));
  fct_err_clear (&err);
  CHECK (fct_json_req_string (r, "width", "painting.json", &s, &err) == -1);
  CHECK (strstr (err.msg, "painting.json: field \"width\" is missing"));
  fct_json_free (&r);
  CHECK (r == NULL);
  fct_json_free (&r);

  /* Scalars at top level; numbers at the edges of the grammar. */
  r = parse_ok ("  42  ");
  CHECK (fct_json_number (r, 0) == 42);
  fct_json_free (&r);
  r = parse_ok ("-0.0e+00");
  CHECK (fct_json_type (r) == FCT_JSON_NUMBER && fct_json_number (r, 1) == 0);
  fct_json_free (&r);
  r = parse_ok ("1.7976931348623157e308");
  CHECK (fct_json_number (r, 0) == 1.7976931348623157e308);
  fct_json_free (&r);
  r = parse_ok ("\"\"");
  CHECK (!strcmp (fct_json_string (r, "x"), ""));
  fct_json_free (&r);

  /* Errors with line:column. */
  parse_bad ("", NULL, FCT_EFORMAT, "t.json:1:1: unexpected end of input");
  parse_bad ("{\"a\": 1,\n \"b\" 2}", NULL, FCT_EFORMAT, "t.json:2:6: expected ':'");
  parse_bad ("{\"a\": 1\n\n   \"b\": 2}", NULL, FCT_EFORMAT, "t.json:3:4: expected ',' or '}'");
  parse_bad ("[1, 2", NULL, FCT_EFORMAT, "the array opened at 1:1 is not closed");
  parse_bad ("[1, 2,]", NULL, FCT_EFORMAT, "t.json:1:7: expected a value");
  parse_bad ("{,}", NULL, FCT_EFORMAT, "t.json:1:2: expected a string key");
  parse_bad ("{\"a\":1,}", NULL, FCT_EFORMAT, "expected a string key");
  parse_bad ("{a: 1}", NULL, FCT_EFORMAT, "expected a string key");
  parse_bad ("[1] [2]", NULL, FCT_EFORMAT, "t.json:1:5: unexpected text after");
  parse_bad ("nul", NULL, FCT_EFORMAT, "expected a value");
  parse_bad ("truex", NULL, FCT_EFORMAT, "unexpected text after");
  parse_bad ("NaN", NULL, FCT_EFORMAT, "expected a value");
  parse_bad ("[Infinity]", NULL, FCT_EFORMAT, "expected a value");
  parse_bad ("+1", NULL, FCT_EFORMAT, "expected a value");
  parse_bad (".5", NULL, FCT_EFORMAT, "expected a value");
  parse_bad ("01", NULL, FCT_EFORMAT, "unexpected text after");
  parse_bad ("1.", NULL, FCT_EFORMAT, "digits after the decimal point");
  parse_bad ("1e", NULL, FCT_EFORMAT, "digits in the exponent");
  parse_bad ("-", NULL, FCT_EFORMAT, "expected a value");
  parse_bad ("1e999", NULL, FCT_ERANGE, "too large");
  parse_bad ("\"abc", NULL, FCT_EFORMAT, "t.json:1:1: unterminated string");
  parse_bad ("\"a\\", NULL, FCT_EFORMAT, "unterminated string");
  parse_bad ("\"a\nb\"", NULL, FCT_EFORMAT, "t.json:1:3: control character");
  parse_bad ("\"\\x\"", NULL, FCT_EFORMAT, "unknown escape");
  parse_bad ("\"\\u12\"", NULL, FCT_EFORMAT, "4 hex digits");
  parse_bad ("\"\\ud83d\"", NULL, FCT_EFORMAT, "unpaired UTF-16 surrogate");
  parse_bad ("\"\\ude00\"", NULL, FCT_EFORMAT, "unpaired UTF-16 surrogate");
  parse_bad ("\"\\u0000\"", NULL, FCT_EFORMAT, "NUL");
  parse_bad ("\"\xc3\"", NULL, FCT_EFORMAT, "invalid UTF-8");
  parse_bad ("\"\xc0\xaf\"", NULL, FCT_EFORMAT, "invalid UTF-8");         /* overlong */
  parse_bad ("\"\xed\xa0\x80\"", NULL, FCT_EFORMAT, "invalid UTF-8");     /* surrogate */
  parse_bad ("\"\xf4\x90\x80\x80\"", NULL, FCT_EFORMAT, "invalid UTF-8"); /* > U+10FFFF */
  {
    const char t[] = "[1,\0 2]";
    fct_json_t *x = NULL;
    fct_err_clear (&err);
    CHECK (fct_json_parse (t, sizeof t - 1, NULL, "t.json", &x, &err) == -1 && x == NULL);
    CHECK (strstr (err.msg, "t.json:1:4:") != NULL);
  }
  {
    /* A long number is refused before it is copied. */
    char t[600];
    memset (t, '1', 500);
    t[500] = '\0';
    parse_bad (t, NULL, FCT_ERANGE, "longer than 400");
  }

  /* Limits: depth, items, bytes. */
  fct_json_limits_t lim = { 0, 4, 0 };
  r = NULL;
  fct_err_clear (&err);
  CHECK (fct_json_parse ("[[[[1]]]]", 9, &lim, "t.json", &r, &err) == 0);
  fct_json_free (&r);
  parse_bad ("[[[[[1]]]]]", &lim, FCT_ERANGE, "t.json:1:5: nested deeper");
  {
    /* 100 000 nested arrays under the default limit of 64: refused at
     * depth 65 without exhausting the stack. */
    size_t n = 100000;
    char *t = malloc (2 * n + 1);
    REQUIRE (t);
    memset (t, '[', n);
    memset (t + n, ']', n);
    t[2 * n] = '\0';
    parse_bad (t, NULL, FCT_ERANGE, "nested deeper");
    free (t);
  }
  fct_json_limits_t lim2 = { 0, 0, 5 };
  fct_err_clear (&err);
  CHECK (fct_json_parse ("[1,2,3,4]", 9, &lim2, "t.json", &r, &err) == 0);
  fct_json_free (&r);
  parse_bad ("[1,2,3,4,5]", &lim2, FCT_ERANGE, "more values than the limit");
  fct_json_limits_t lim3 = { 8, 0, 0 };
  parse_bad ("[1, 2, 3]", &lim3, FCT_ERANGE, "9 bytes, more than the limit of 8");

  /* Writer. */
  fct_jw_t w;
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  fct_jw_key (&w, "name");
  fct_jw_string (&w, "q\"b\\s\n\t\x01 L\xc3\xb6we \xff end");
  fct_jw_key (&w, "pi");
  fct_jw_number (&w, 3.141592653589793);
  fct_jw_key (&w, "tenth");
  fct_jw_number (&w, 0.1);
  fct_jw_key (&w, "third");
  fct_jw_number (&w, 1.0 / 3.0);
  fct_jw_key (&w, "tiny");
  fct_jw_number (&w, 5e-324);
  fct_jw_key (&w, "nan");
  fct_jw_number (&w, NAN);
  fct_jw_key (&w, "inf");
  fct_jw_number (&w, -INFINITY);
  fct_jw_key (&w, "big");
  fct_jw_int (&w, -9007199254740993LL);
  fct_jw_key (&w, "list");
  fct_jw_array_begin (&w);
  fct_jw_bool (&w, true);
  fct_jw_null (&w);
  fct_jw_array_begin (&w);
  fct_jw_array_end (&w);
  fct_jw_object_begin (&w);
  fct_jw_object_end (&w);
  fct_jw_array_end (&w);
  fct_jw_object_end (&w);
  REQUIRE (!w.failed && w.depth == 0);
  CHECK (strstr (w.buf, "\"tenth\": 0.1,") != NULL); /* shortest digits */
  CHECK (strstr (w.buf, "\"nan\": null") && strstr (w.buf, "\"inf\": null"));
  CHECK (strstr (w.buf, "\\u0001") && strstr (w.buf, "\\ufffd"));
  /* What was written parses back to the same values. */
  r = NULL;
  fct_err_clear (&err);
  REQUIRE (fct_json_parse (w.buf, w.len, NULL, "written", &r, &err) == 0);
  CHECK (!strcmp (fct_json_string (fct_json_get (r, "name"), ""),
                  "q\"b\\s\n\t\x01 L\xc3\xb6we \xef\xbf\xbd end"));
  CHECK (fct_json_number (fct_json_get (r, "pi"), 0) == 3.141592653589793);
  CHECK (fct_json_number (fct_json_get (r, "third"), 0) == 1.0 / 3.0); /* 17 digits round-trip */
  CHECK (fct_json_number (fct_json_get (r, "tiny"), 0) == 5e-324);
  CHECK (fct_json_type (fct_json_get (r, "nan")) == FCT_JSON_NULL);
  /* -9007199254740993 is not a double: it reads back as the nearest one. */
  CHECK (fct_json_number (fct_json_get (r, "big"), 0) == -9007199254740992.0);
  CHECK (fct_json_len (fct_json_get (r, "list")) == 4);
  fct_json_free (&r);

  char dir[512], path[1024];
  snprintf (dir, sizeof dir, "%s/fct_test_json_XXXXXX",
            getenv ("TMPDIR") ? getenv ("TMPDIR") : "/tmp");
  REQUIRE (mkdtemp (dir));
  snprintf (path, sizeof path, "%s/out.json", dir);
  CHECK (fct_jw_write_file (&w, path, &err) == 0);
  r = NULL;
  CHECK (fct_json_read_file (path, &r, &err) == 0 && fct_json_len (r) == 9);
  fct_json_free (&r);
  fct_jw_free (&w);
  CHECK (w.buf == NULL);

  /* Misuse and limits make the writer fail, and nothing is written. */
  struct
  {
    int kind;
  } cases[] = { { 0 }, { 1 }, { 2 }, { 3 }, { 4 }, { 5 } };
  for (size_t k = 0; k < sizeof cases / sizeof cases[0]; k++)
    {
      fct_jw_init (&w);
      switch (cases[k].kind)
        {
        case 0: /* value without a key */
          fct_jw_object_begin (&w);
          fct_jw_int (&w, 1);
          fct_jw_object_end (&w);
          break;
        case 1: /* mismatched end */
          fct_jw_array_begin (&w);
          fct_jw_object_end (&w);
          break;
        case 2: /* key outside an object */
          fct_jw_array_begin (&w);
          fct_jw_key (&w, "k");
          fct_jw_array_end (&w);
          break;
        case 3: /* too deep */
          for (int i = 0; i < 70; i++)
            fct_jw_array_begin (&w);
          for (int i = 0; i < 70; i++)
            fct_jw_array_end (&w);
          break;
        case 4: /* over max */
          w.max = 100;
          fct_jw_array_begin (&w);
          for (int i = 0; i < 100; i++)
            fct_jw_string (&w, "abcdef");
          fct_jw_array_end (&w);
          break;
        case 5: /* two top-level values */
          fct_jw_int (&w, 1);
          fct_jw_int (&w, 2);
          break;
        }
      CHECK_MSG (w.failed, "writer misuse case %d not detected", cases[k].kind);
      snprintf (path, sizeof path, "%s/bad%zu.json", dir, k);
      fct_err_clear (&err);
      CHECK (fct_jw_write_file (&w, path, &err) == -1 && !fct_is_file (path));
      fct_jw_free (&w);
    }
  /* An unfinished document is refused too. */
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  fct_err_clear (&err);
  CHECK (fct_jw_write_file (&w, path, &err) == -1 && err.code == FCT_EINTERNAL);
  fct_jw_free (&w);

  /* A file that is not JSON names itself. */
  snprintf (path, sizeof path, "%s/bad.json", dir);
  CHECK (fct_write_file (path, "{\n  \"a\": tru\n}", 14, &err) == 0);
  fct_err_clear (&err);
  CHECK (fct_json_read_file (path, &r, &err) == -1 && strstr (err.msg, "bad.json:2:8:"));
  fct_err_clear (&err);
  CHECK (fct_rm_rf (dir, &err) == 0);
  return fct_check_done ();
}
