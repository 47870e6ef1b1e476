/* lp.h: LP light files (RTIBuilder / relight format).
 *
 *   N
 *   <filename> <lx> <ly> <lz>     (N lines)
 *
 * Rules (reference/rti-formats.md 2.3): 1 <= N <= 1000; tokens separated by
 * runs of blanks; a line of more than 4 tokens has a file name with spaces
 * (the leading tokens joined by single spaces); vectors are normalised on
 * read and a zero, NaN or infinite vector is an error naming the line.
 * Directions are in the surface frame: x right, y toward the image top,
 * z toward the camera.  Names are informational; match images by basename
 * (fct_lp_basename), and keep LP lines in the images' sorted order.
 */
#ifndef FACTURE_LP_H
#define FACTURE_LP_H

#include <stddef.h>

#include "facture/err.h"
#include "facture/vec.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_LP_MAX 1000

  typedef struct
  {
    char *name;     /* as written in the file (may hold a Windows path) */
    fct_vec3_t dir; /* unit vector */
  } fct_lp_entry_t;

  typedef struct
  {
    size_t count;
    fct_lp_entry_t *entries;
  } fct_lp_t;

  /* Reads path into *lp.  Errors name the file and line:
   * "dome.lp:17: zero light vector; fix or remove the line".
   * Caller owns *lp; free with fct_lp_free. */
  int fct_lp_read (const char *path, fct_lp_t *lp, fct_err_t *err);

  /* Parses an LP held in memory (`what` names it in messages). */
  int fct_lp_parse (const char *text, size_t len, const char *what, fct_lp_t *lp, fct_err_t *err);

  /* Writes *lp to path (tmp then rename); directions with 6 decimals. */
  int fct_lp_write (const char *path, const fct_lp_t *lp, fct_err_t *err);

  /* Frees the entries and zeroes *lp.  Accepts a zeroed or NULL lp. */
  void fct_lp_free (fct_lp_t *lp);

  /* The basename of an entry's name, '/' and '\\' both taken as separators.
   * Borrowed, points into name. */
  const char *fct_lp_basename (const char *name);

#ifdef __cplusplus
}
#endif
#endif
