/* fuzz_json.c: libFuzzer target for the JSON reader and writer
 * (facture/json.h).
 *
 * Property beyond "no crash, no leak, no out-of-bounds access": a document
 * the reader accepts is written back with the writer, the text is parsed
 * again, and the two trees must be equal (same types, keys in order,
 * strings byte for byte, numbers ==).  This ties the reader's escapes,
 * UTF-8 rules and duplicate-key handling to the writer's.  Small limits
 * (depth 32, 100 000 nodes) keep each run fast; a refused input must
 * leave *root NULL with a message.
 *
 * Build: cmake -DFCT_FUZZ=ON -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++;
 * run: build/bin/fuzz_json tests/fuzz/corpus_json -max_total_time=60.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "facture/json.h"

int LLVMFuzzerTestOneInput (const uint8_t *data, size_t size);

static void
emit (fct_jw_t *w, const fct_json_t *n)
{
  switch (fct_json_type (n))
    {
    case FCT_JSON_NULL: fct_jw_null (w); break;
    case FCT_JSON_BOOL: fct_jw_bool (w, fct_json_bool (n, false)); break;
    case FCT_JSON_NUMBER: fct_jw_number (w, fct_json_number (n, 0)); break;
    case FCT_JSON_STRING: fct_jw_string (w, fct_json_string (n, "")); break;
    case FCT_JSON_ARRAY:
      fct_jw_array_begin (w);
      for (size_t i = 0; i < fct_json_len (n); i++)
        emit (w, fct_json_at (n, i));
      fct_jw_array_end (w);
      break;
    case FCT_JSON_OBJECT:
      fct_jw_object_begin (w);
      for (size_t i = 0; i < fct_json_len (n); i++)
        {
          fct_jw_key (w, fct_json_key_at (n, i));
          emit (w, fct_json_at (n, i));
        }
      fct_jw_object_end (w);
      break;
    }
}

static int
same (const fct_json_t *a, const fct_json_t *b)
{
  if (fct_json_type (a) != fct_json_type (b))
    return 0;
  switch (fct_json_type (a))
    {
    case FCT_JSON_NULL: return 1;
    case FCT_JSON_BOOL: return fct_json_bool (a, false) == fct_json_bool (b, false);
    case FCT_JSON_NUMBER: return fct_json_number (a, 0) == fct_json_number (b, 1);
    case FCT_JSON_STRING: return !strcmp (fct_json_string (a, ""), fct_json_string (b, "x"));
    case FCT_JSON_ARRAY:
    case FCT_JSON_OBJECT:
      if (fct_json_len (a) != fct_json_len (b))
        return 0;
      for (size_t i = 0; i < fct_json_len (a); i++)
        {
          if (fct_json_type (a) == FCT_JSON_OBJECT
              && strcmp (fct_json_key_at (a, i), fct_json_key_at (b, i)))
            return 0;
          if (!same (fct_json_at (a, i), fct_json_at (b, i)))
            return 0;
        }
      return 1;
    }
  return 0;
}

int
LLVMFuzzerTestOneInput (const uint8_t *data, size_t size)
{
  fct_json_limits_t lim = { 1 << 20, 32, 100000 };
  fct_json_t *root = (fct_json_t *)1; /* must be reset by the parser */
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_json_parse ((const char *)data, size, &lim, "fuzz.json", &root, &err) != 0)
    {
      if (root != NULL || err.code == FCT_OK)
        abort ();
      return 0;
    }
  fct_jw_t w;
  fct_jw_init (&w);
  emit (&w, root);
  if (w.failed || w.depth != 0)
    abort (); /* depth 32 < the writer's 63 and 1 MiB of input fits 64 MiB */
  fct_json_limits_t lim2 = { 0, 33, 100000 };
  fct_json_t *again = NULL;
  fct_err_clear (&err);
  if (fct_json_parse (w.buf, w.len, &lim2, "rewritten", &again, &err) != 0)
    abort ();
  if (!same (root, again))
    abort ();
  fct_json_free (&again);
  fct_jw_free (&w);
  fct_json_free (&root);
  return 0;
}
