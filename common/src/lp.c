/* lp.c: LP light files (facture/lp.h), rules from reference/rti-formats.md
 * 2.3 (relight's parser and writer, RTIBuilder's files).
 *
 *   N                           1 <= N <= FCT_LP_MAX
 *   <filename> <lx> <ly> <lz>   N lines
 *
 * The parser works on a bounded buffer, line by line:
 *   - line ends are "\n" or "\r\n" (a lone "\r" at the end of a line is
 *     dropped, so files written on Windows read the same);
 *   - blank lines (only spaces/tabs) are skipped anywhere;
 *   - tokens are split on runs of spaces and tabs; the last three are the
 *     vector, the leading ones, joined by single spaces, the file name
 *     (relight's rule for names with spaces);
 *   - numbers must look like decimal numbers ([+-] digits [. digits]
 *     [e [+-] digits]) and be finite: "nan", "inf" and hex floats are
 *     refused rather than trusted; strtod converts them (Facture never
 *     changes LC_NUMERIC, so the decimal point is '.');
 *   - the count must match exactly: fewer or more entries than N is an
 *     error, since either means a capture and its LP file disagree;
 *   - a vector of length 0 (or below 1e-12), NaN or infinite is an error
 *     naming the line; others are normalised.
 * Every error names the source and the 1-based line: "dome.lp:17: ...".
 * Sizes: a line is capped at FCT_LP_LINE_MAX bytes, a file at
 * FCT_LP_FILE_MAX; a 1000-light LP with long Windows paths is ~100 KB.
 */
#include "facture/lp.h"

#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "facture/fs.h"

#define FCT_LP_LINE_MAX 8192
#define FCT_LP_FILE_MAX ((size_t)4 << 20)
#define MAX_TOKENS 256

void
fct_lp_free (fct_lp_t *lp)
{
  if (!lp)
    return;
  for (size_t i = 0; i < lp->count; i++)
    free (lp->entries[i].name);
  free (lp->entries);
  lp->entries = NULL;
  lp->count = 0;
}

const char *
fct_lp_basename (const char *name)
{
  if (!name)
    return "";
  const char *b = name;
  for (const char *p = name; *p; p++)
    if (*p == '/' || *p == '\\')
      b = p + 1;
  return b;
}

/* true if [s, s+n) is a decimal number in the grammar above. */
static bool
is_decimal (const char *s, size_t n)
{
  size_t i = 0;
  if (i < n && (s[i] == '+' || s[i] == '-'))
    i++;
  size_t digits = 0;
  while (i < n && isdigit ((unsigned char)s[i]))
    i++, digits++;
  if (i < n && s[i] == '.')
    {
      i++;
      while (i < n && isdigit ((unsigned char)s[i]))
        i++, digits++;
    }
  if (digits == 0)
    return false;
  if (i < n && (s[i] == 'e' || s[i] == 'E'))
    {
      i++;
      if (i < n && (s[i] == '+' || s[i] == '-'))
        i++;
      size_t ed = 0;
      while (i < n && isdigit ((unsigned char)s[i]))
        i++, ed++;
      if (ed == 0)
        return false;
    }
  return i == n;
}

typedef struct
{
  const char *p;
  size_t n;
} tok_t;

/* Parses a token as a finite double. */
static int
tok_double (tok_t t, double *out)
{
  char buf[64];
  if (t.n >= sizeof buf || !is_decimal (t.p, t.n))
    return -1;
  memcpy (buf, t.p, t.n);
  buf[t.n] = '\0';
  errno = 0;
  char *end;
  double v = strtod (buf, &end);
  if (*end != '\0' || !isfinite (v))
    return -1;
  *out = v;
  return 0;
}

static size_t
split (const char *line, size_t len, tok_t *toks, size_t max, bool *too_many)
{
  size_t n = 0, i = 0;
  *too_many = false;
  while (i < len)
    {
      while (i < len && (line[i] == ' ' || line[i] == '\t'))
        i++;
      if (i >= len)
        break;
      size_t b = i;
      while (i < len && line[i] != ' ' && line[i] != '\t')
        i++;
      if (n == max)
        {
          *too_many = true;
          return n;
        }
      toks[n].p = line + b;
      toks[n].n = i - b;
      n++;
    }
  return n;
}

/* A short printable excerpt of a token for messages. */
static void
excerpt (char *out, size_t cap, tok_t t)
{
  size_t n = t.n < cap - 4 ? t.n : cap - 4;
  size_t j = 0;
  for (size_t i = 0; i < n; i++)
    out[j++] = isprint ((unsigned char)t.p[i]) ? t.p[i] : '?';
  if (n < t.n)
    {
      out[j++] = '.';
      out[j++] = '.';
      out[j++] = '.';
    }
  out[j] = '\0';
}

int
fct_lp_parse (const char *text, size_t len, const char *what, fct_lp_t *lp, fct_err_t *err)
{
  if (!lp)
    return fct_err_set (err, FCT_EINVAL, "lp_parse: NULL result");
  lp->count = 0;
  lp->entries = NULL;
  if (!what)
    what = "LP file";
  if (!text && len)
    return fct_err_set (err, FCT_EINVAL, "%s: NULL text", what);
  if (len > FCT_LP_FILE_MAX)
    return fct_err_set (err, FCT_ERANGE, "%s: %zu bytes, an LP file is at most %zu", what, len,
                        FCT_LP_FILE_MAX);
  fct_lp_t out = { 0, NULL };
  size_t declared = 0;
  bool have_count = false;
  size_t pos = 0, lineno = 0, last_line = 0;
  tok_t toks[MAX_TOKENS];
  while (pos < len)
    {
      size_t b = pos;
      while (pos < len && text[pos] != '\n')
        pos++;
      size_t e = pos;
      if (pos < len)
        pos++; /* the '\n' */
      lineno++;
      if (e > b && text[e - 1] == '\r')
        e--;
      size_t ll = e - b;
      const char *line = text + b;
      if (ll > FCT_LP_LINE_MAX)
        {
          fct_err_set (err, FCT_ERANGE, "%s:%zu: line of %zu bytes, at most %d expected", what,
                       lineno, ll, FCT_LP_LINE_MAX);
          goto fail;
        }
      if (memchr (line, '\0', ll) || memchr (line, '\r', ll))
        {
          fct_err_set (err, FCT_EFORMAT,
                       "%s:%zu: control character in the line; an LP file is "
                       "plain text",
                       what, lineno);
          goto fail;
        }
      bool too_many;
      size_t nt = split (line, ll, toks, MAX_TOKENS, &too_many);
      if (too_many)
        {
          fct_err_set (err, FCT_EFORMAT, "%s:%zu: more than %d tokens", what, lineno, MAX_TOKENS);
          goto fail;
        }
      if (nt == 0)
        continue; /* blank line */
      last_line = lineno;
      if (!have_count)
        {
          char ex[40];
          excerpt (ex, sizeof ex, toks[0]);
          double v;
          if (nt != 1 || tok_double (toks[0], &v) != 0 || v != floor (v))
            {
              fct_err_set (
                  err, FCT_EFORMAT,
                  "%s:%zu: expected the number of lights on the first line, found \"%s\"%s", what,
                  lineno, ex, nt != 1 ? " and more" : "");
              goto fail;
            }
          if (v < 1 || v > FCT_LP_MAX)
            {
              fct_err_set (err, FCT_ERANGE, "%s:%zu: %.0f lights declared, expected 1..%d", what,
                           lineno, v, FCT_LP_MAX);
              goto fail;
            }
          declared = (size_t)v;
          have_count = true;
          out.entries = fct_calloc_array (declared, sizeof *out.entries, "LP entries", err);
          if (!out.entries)
            goto fail;
          continue;
        }
      if (out.count == declared)
        {
          fct_err_set (
              err, FCT_EFORMAT,
              "%s:%zu: more entries than the %zu declared on the first line; fix the count "
              "or remove the extra lines",
              what, lineno, declared);
          goto fail;
        }
      if (nt < 4)
        {
          fct_err_set (err, FCT_EFORMAT,
                       "%s:%zu: expected \"<filename> <lx> <ly> <lz>\", found %zu token%s", what,
                       lineno, nt, nt == 1 ? "" : "s");
          goto fail;
        }
      double v[3];
      for (int k = 0; k < 3; k++)
        {
          tok_t t = toks[nt - 3 + (size_t)k];
          if (tok_double (t, &v[k]) != 0)
            {
              char ex[40];
              excerpt (ex, sizeof ex, t);
              fct_err_set (err, FCT_EFORMAT, "%s:%zu: l%c is \"%s\", not a finite decimal number",
                           what, lineno, "xyz"[k], ex);
              goto fail;
            }
        }
      fct_vec3_t d = fct_vec3 (v[0], v[1], v[2]);
      double l = fct_vec3_len (d);
      if (!(l > 1e-12) || !isfinite (l))
        {
          fct_err_set (err, FCT_EFORMAT, "%s:%zu: zero light vector; fix or remove the line", what,
                       lineno);
          goto fail;
        }
      /* Name: the leading tokens joined by single spaces. */
      size_t nlen = 0;
      for (size_t k = 0; k + 3 < nt; k++)
        nlen += toks[k].n + (k ? 1 : 0);
      if (nlen >= FCT_PATH_MAX)
        {
          fct_err_set (err, FCT_ERANGE, "%s:%zu: file name of %zu bytes, at most %d", what, lineno,
                       nlen, FCT_PATH_MAX - 1);
          goto fail;
        }
      char *name = malloc (nlen + 1);
      if (!name)
        {
          fct_err_set (err, FCT_ENOMEM, "%s:%zu: out of memory", what, lineno);
          goto fail;
        }
      size_t j = 0;
      for (size_t k = 0; k + 3 < nt; k++)
        {
          if (k)
            name[j++] = ' ';
          memcpy (name + j, toks[k].p, toks[k].n);
          j += toks[k].n;
        }
      name[j] = '\0';
      out.entries[out.count].name = name;
      out.entries[out.count].dir = fct_vec3_scale (d, 1.0 / l);
      out.count++;
    }
  if (!have_count)
    {
      fct_err_set (err, FCT_EFORMAT,
                   "%s: empty; expected the number of lights, then one line "
                   "per light",
                   what);
      goto fail;
    }
  if (out.count != declared)
    {
      fct_err_set (err, FCT_EFORMAT,
                   "%s:%zu: %zu lights declared on the first line but %zu entries found; fix the "
                   "count or add the missing lines",
                   what, last_line, declared, out.count);
      goto fail;
    }
  *lp = out;
  return 0;
fail:
  fct_lp_free (&out);
  return -1;
}

int
fct_lp_read (const char *path, fct_lp_t *lp, fct_err_t *err)
{
  if (!lp)
    return fct_err_set (err, FCT_EINVAL, "lp_read: NULL result");
  lp->count = 0;
  lp->entries = NULL;
  char *text = NULL;
  size_t len = 0;
  if (fct_read_file (path, FCT_LP_FILE_MAX, &text, &len, err) != 0)
    return -1;
  int rc = fct_lp_parse (text, len, path, lp, err);
  free (text);
  return rc;
}

int
fct_lp_write (const char *path, const fct_lp_t *lp, fct_err_t *err)
{
  if (!path || !lp)
    return fct_err_set (err, FCT_EINVAL, "lp_write: NULL argument");
  if (lp->count < 1 || lp->count > FCT_LP_MAX)
    return fct_err_set (err, FCT_ERANGE, "%s: %zu lights, an LP file holds 1..%d", path, lp->count,
                        FCT_LP_MAX);
  size_t cap = 16;
  for (size_t i = 0; i < lp->count; i++)
    {
      const fct_lp_entry_t *e = &lp->entries[i];
      size_t nl = e->name ? strlen (e->name) : 0;
      if (nl == 0 || nl >= FCT_PATH_MAX)
        return fct_err_set (err, FCT_EINVAL, "%s: light %zu has an empty or overlong name", path,
                            i + 1);
      if (strpbrk (e->name, "\n\r\t") || e->name[0] == ' ' || e->name[nl - 1] == ' '
          || strstr (e->name, "  "))
        return fct_err_set (err, FCT_EINVAL,
                            "%s: light %zu name \"%s\" has a tab, line break, or leading, "
                            "trailing or doubled space, which an LP file cannot carry",
                            path, i + 1, e->name);
      if (!isfinite (e->dir.x) || !isfinite (e->dir.y) || !isfinite (e->dir.z)
          || !(fct_vec3_len (e->dir) > 1e-12))
        return fct_err_set (err, FCT_EINVAL, "%s: light %zu (%s) has a zero or non-finite vector",
                            path, i + 1, e->name);
      cap += nl + 3 * 32 + 4;
    }
  char *buf = fct_alloc_array (cap, 1, "LP text", err);
  if (!buf)
    return -1;
  size_t n = (size_t)snprintf (buf, cap, "%zu\n", lp->count);
  for (size_t i = 0; i < lp->count; i++)
    {
      const fct_lp_entry_t *e = &lp->entries[i];
      fct_vec3_t d = fct_vec3_normalize (e->dir);
      /* A direction component is in [-1, 1]: "%.6f" is at most 9 bytes. */
      n += (size_t)snprintf (buf + n, cap - n, "%s %.6f %.6f %.6f\n", e->name, d.x, d.y, d.z);
    }
  int rc = fct_write_file (path, buf, n, err);
  free (buf);
  return rc;
}
