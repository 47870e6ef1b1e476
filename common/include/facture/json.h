/* json.h: a small JSON reader (DOM) and writer, for painting.json, dome.json,
 * report.json and (later) protocol payloads.
 *
 * The reader is for hostile input: depth, string length, element count and
 * total size are capped (fct_json_limits_t); numbers are doubles; duplicate
 * keys keep the last.  Errors give line and column.
 * The writer appends to a growable buffer with a maximum, escapes strings,
 * and writes non-finite numbers as null.
 */
#ifndef FACTURE_JSON_H
#define FACTURE_JSON_H

#include <stdbool.h>
#include <stddef.h>

#include "facture/err.h"

#ifdef __cplusplus
extern "C"
{
#endif

  typedef enum
  {
    FCT_JSON_NULL,
    FCT_JSON_BOOL,
    FCT_JSON_NUMBER,
    FCT_JSON_STRING,
    FCT_JSON_ARRAY,
    FCT_JSON_OBJECT
  } fct_json_type_t;

  typedef struct fct_json fct_json_t; /* a node of a parsed document */

  typedef struct
  {
    size_t max_bytes; /* default 64 MiB */
    int max_depth;    /* default 64 */
    size_t max_items; /* total nodes, default 4 M */
  } fct_json_limits_t;

  /* Parses text (len bytes).  limits may be NULL for the defaults.  `what`
   * names the input in messages ("painting.json:3:14: expected ','").
   * Caller owns *root; free with fct_json_free. */
  int fct_json_parse (const char *text, size_t len, const fct_json_limits_t *limits,
                      const char *what, fct_json_t **root, fct_err_t *err);

  /* Reads and parses a file. */
  int fct_json_read_file (const char *path, fct_json_t **root, fct_err_t *err);

  void fct_json_free (fct_json_t **root_p);

  fct_json_type_t fct_json_type (const fct_json_t *node);
  /* Member of an object, or NULL (also when node is not an object). Borrowed. */
  const fct_json_t *fct_json_get (const fct_json_t *node, const char *key);
  /* Array length or object member count, 0 otherwise. */
  size_t fct_json_len (const fct_json_t *node);
  /* Array element or object member i (its value), or NULL. Borrowed. */
  const fct_json_t *fct_json_at (const fct_json_t *node, size_t i);
  /* Key of object member i, or NULL. Borrowed. */
  const char *fct_json_key_at (const fct_json_t *node, size_t i);
  /* Value accessors: return the fallback when the node is NULL or of another type. */
  double fct_json_number (const fct_json_t *node, double fallback);
  bool fct_json_bool (const fct_json_t *node, bool fallback);
  const char *fct_json_string (const fct_json_t *node, const char *fallback);

  /* Typed lookups for required fields: fail with a message naming the input
   * and the key ("painting.json: field \"dpi\" must be a number > 0"). */
  int fct_json_req_number (const fct_json_t *obj, const char *key, const char *what, double *out,
                           fct_err_t *err);
  int fct_json_req_string (const fct_json_t *obj, const char *key, const char *what,
                           const char **out, fct_err_t *err);

  /* --- writer --- */
  /* A writer is a plain value: fct_jw_init, calls in document order, then
   * fct_jw_write_file (or read buf/len directly: buf is NUL-terminated JSON
   * text once the document is complete and !failed), then fct_jw_free.
   * Misuse (a value in an object without a key, unbalanced ends, nesting
   * beyond 63, a second top-level value) sets failed like an allocation
   * failure does. */
  typedef struct
  {
    char *buf;
    size_t len, cap, max; /* max 0 means 64 MiB */
    int depth;
    bool need_comma[64];
    bool failed;        /* set when max was hit or allocation failed */
    bool after_key;     /* a key was written, its value is due */
    bool in_object[64]; /* the container at each depth is an object */
  } fct_jw_t;

  void fct_jw_init (fct_jw_t *w);
  void fct_jw_object_begin (fct_jw_t *w);
  void fct_jw_object_end (fct_jw_t *w);
  void fct_jw_array_begin (fct_jw_t *w);
  void fct_jw_array_end (fct_jw_t *w);
  void fct_jw_key (fct_jw_t *w, const char *key);
  void fct_jw_string (fct_jw_t *w, const char *s);
  void fct_jw_number (fct_jw_t *w, double v);
  void fct_jw_int (fct_jw_t *w, long long v);
  void fct_jw_bool (fct_jw_t *w, bool v);
  void fct_jw_null (fct_jw_t *w);
  /* Writes w's text to path (tmp + rename); fails if w->failed. */
  int fct_jw_write_file (fct_jw_t *w, const char *path, fct_err_t *err);
  void fct_jw_free (fct_jw_t *w);

#ifdef __cplusplus
}
#endif
#endif
