/* fuzz_rti.c: libFuzzer targets for Facture's RTI readers.  One source,
 * three programs, chosen at compile time by FCT_FUZZ_TARGET:
 *   1 fuzz_ptm     fct_ptm_parse    (PTM 1.2 / 1.1, LRGB and RGB)
 *   2 fuzz_hsh     fct_hsh_parse    (.rti HSH)
 *   3 fuzz_webrti  fct_webrti_parse_info (info.json of a web RTI)
 * Beyond "no crash, no leak, no out-of-bounds or undefined behaviour"
 * (ASan/UBSan), each checks what a reader promises: on success the header
 * passes fct_rti_check and, for the binary formats, every pixel relights
 * and yields a unit normal; on failure the error has a message naming the
 * input and rti->data is NULL.
 *
 * Built by tests/fuzz/rti/CMakeLists.txt with clang (in a sub-build when
 * the main build uses gcc); ctest runs each for a few seconds (label fuzz)
 * from the seeds in corpus_<target>/.  Crashing inputs go into that corpus
 * with the fix (STYLE.md 13).
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "facture/hsh.h"
#include "facture/ptm.h"
#include "facture/rtibasis.h"
#include "facture/webrti.h"

int LLVMFuzzerTestOneInput (const uint8_t *data, size_t size);

static void
exercise (const fct_rti_t *r)
{
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_rti_check (r, "fuzz", &err) != 0)
    abort (); /* a reader returned an RTI its own checker refuses */
  if (!r->data || (size_t)r->width * (size_t)r->height > 4096)
    return; /* keep each run fast: relight only small images */
  float *rgb = NULL, *n = NULL;
  if (fct_rti_relight (r, fct_vec3 (0.3, 0.4, 0.8), &rgb, &err) != 0)
    abort ();
  if (fct_rti_normals (r, &n, &err) != 0)
    abort ();
  for (size_t i = 0; i < (size_t)r->width * (size_t)r->height; i++)
    {
      if (!(rgb[3 * i] >= 0 && rgb[3 * i] <= 1))
        abort (); /* relit values are clamped to [0, 1], never NaN */
      double len = sqrt ((double)n[3 * i] * n[3 * i] + (double)n[3 * i + 1] * n[3 * i + 1]
                         + (double)n[3 * i + 2] * n[3 * i + 2]);
      if (!(fabs (len - 1) < 1e-3))
        abort (); /* normals are unit vectors, never NaN */
    }
  free (rgb);
  free (n);
}

int
LLVMFuzzerTestOneInput (const uint8_t *data, size_t size)
{
  fct_rti_t r;
  fct_err_t err;
  fct_err_clear (&err);
  int rc;
#if FCT_FUZZ_TARGET == 1
  rc = fct_ptm_parse (data, size, "fuzz.ptm", &r, &err);
#elif FCT_FUZZ_TARGET == 2
  rc = fct_hsh_parse (data, size, "fuzz.rti", &r, &err);
#else
  rc = fct_webrti_parse_info ((const char *)data, size, "info.json", &r, &err);
#endif
  if (rc == 0)
    {
      exercise (&r);
      fct_rti_free (&r);
    }
  else if (!err.msg[0] || r.data)
    abort (); /* a failure must say why and hand nothing back */
  return 0;
}
