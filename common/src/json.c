/* json.c: a small JSON (RFC 8259) DOM reader and a streaming writer
 * (facture/json.h).
 *
 * Reader.  Recursive descent over a bounded buffer; the input is hostile
 * (it arrives in protocol payloads and user files), so:
 *   - total size, nesting depth and node count are capped by
 *     fct_json_limits_t, checked before anything is allocated for them;
 *   - strings must be valid UTF-8 with no raw control characters; escapes
 *     are decoded, surrogate pairs joined, lone surrogates and \u0000
 *     refused (a C string cannot hold NUL);
 *   - numbers follow the JSON grammar exactly (no "NaN", "+1", ".5", hex),
 *     and a value that overflows a double is an error, not infinity;
 *   - nothing may follow the top-level value but white space; a UTF-8 byte
 *     order mark at the start is skipped.
 * Errors say where: "<what>:<line>:<column>: <problem>", line and column
 * 1-based, the column counted in bytes.
 * Duplicate keys keep the last (the earlier members are removed after the
 * object is parsed, in O(n log n), so that iteration and lookup agree).
 * Recursion depth is bounded by max_depth (default 64), so the C stack is
 * safe; freeing recurses to the same depth.
 *
 * Writer.  Appends to a buffer that grows by doubling up to w->max; on any
 * failure (allocation, max, nesting beyond 64, a key where a value belongs)
 * it sets w->failed and ignores further calls, and fct_jw_write_file
 * refuses to write, so a half-written document never reaches the disk.
 * Output is indented by two spaces per level.  Doubles are written with the
 * fewest digits (15, else 17) that read back to the same value; non-finite
 * numbers become null.  Invalid UTF-8 in a string is replaced by U+FFFD.
 */
#include "facture/json.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "facture/fs.h"

#define DEFAULT_MAX_BYTES ((size_t)64 << 20)
#define DEFAULT_MAX_DEPTH 64
#define DEFAULT_MAX_ITEMS ((size_t)4 << 20)
#define NUMBER_MAX_CHARS 400
#define JW_MAX_DEPTH 64

struct fct_json
{
  fct_json_type_t type;
  union
  {
    bool b;
    double num;
    struct
    {
      char *s;
      size_t len;
    } str;
    struct
    {
      fct_json_t **items;
      char **keys; /* objects only */
      size_t n, cap;
    } c;
  } u;
};

/* ------------------------------------------------------------- reader */

typedef struct
{
  const char *text;
  size_t len, pos;
  const char *what;
  fct_json_limits_t lim;
  size_t items;
  fct_err_t *err;
} parser_t;

static void
where (const parser_t *p, size_t at, size_t *line, size_t *col)
{
  size_t l = 1, c = 1;
  for (size_t i = 0; i < at && i < p->len; i++)
    {
      if (p->text[i] == '\n')
        {
          l++;
          c = 1;
        }
      else
        c++;
    }
  *line = l;
  *col = c;
}

static int
fail_at (parser_t *p, size_t at, fct_code_t code, const char *msg)
{
  size_t line, col;
  where (p, at, &line, &col);
  return fct_err_set (p->err, code, "%s:%zu:%zu: %s", p->what, line, col, msg);
}

static void
node_free (fct_json_t *n)
{
  if (!n)
    return;
  if (n->type == FCT_JSON_STRING)
    free (n->u.str.s);
  else if (n->type == FCT_JSON_ARRAY || n->type == FCT_JSON_OBJECT)
    {
      for (size_t i = 0; i < n->u.c.n; i++)
        {
          node_free (n->u.c.items[i]);
          if (n->u.c.keys)
            free (n->u.c.keys[i]);
        }
      free (n->u.c.items);
      free (n->u.c.keys);
    }
  free (n);
}

void
fct_json_free (fct_json_t **root_p)
{
  if (!root_p || !*root_p)
    return;
  node_free (*root_p);
  *root_p = NULL;
}

static fct_json_t *
new_node (parser_t *p, fct_json_type_t t)
{
  if (p->items >= p->lim.max_items)
    {
      fail_at (p, p->pos, FCT_ERANGE, "more values than the limit allows");
      return NULL;
    }
  fct_json_t *n = calloc (1, sizeof *n);
  if (!n)
    {
      fail_at (p, p->pos, FCT_ENOMEM, "out of memory");
      return NULL;
    }
  p->items++;
  n->type = t;
  return n;
}

static void
skip_ws (parser_t *p)
{
  while (p->pos < p->len)
    {
      char c = p->text[p->pos];
      if (c != ' ' && c != '\t' && c != '\n' && c != '\r')
        break;
      p->pos++;
    }
}

static int
hex4 (const char *s, uint32_t *out)
{
  uint32_t v = 0;
  for (int i = 0; i < 4; i++)
    {
      char c = s[i];
      v <<= 4;
      if (c >= '0' && c <= '9')
        v |= (uint32_t)(c - '0');
      else if (c >= 'a' && c <= 'f')
        v |= (uint32_t)(c - 'a' + 10);
      else if (c >= 'A' && c <= 'F')
        v |= (uint32_t)(c - 'A' + 10);
      else
        return -1;
    }
  *out = v;
  return 0;
}

/* Length of the valid UTF-8 sequence at s (at most n bytes), 0 if invalid. */
static size_t
utf8_len (const unsigned char *s, size_t n)
{
  unsigned char c = s[0];
  if (c < 0x80)
    return 1;
  size_t len;
  uint32_t cp, min;
  if (c >= 0xc2 && c <= 0xdf)
    {
      len = 2;
      cp = c & 0x1f;
      min = 0x80;
    }
  else if (c >= 0xe0 && c <= 0xef)
    {
      len = 3;
      cp = c & 0x0f;
      min = 0x800;
    }
  else if (c >= 0xf0 && c <= 0xf4)
    {
      len = 4;
      cp = c & 0x07;
      min = 0x10000;
    }
  else
    return 0;
  if (len > n)
    return 0;
  for (size_t i = 1; i < len; i++)
    {
      if ((s[i] & 0xc0) != 0x80)
        return 0;
      cp = (cp << 6) | (s[i] & 0x3f);
    }
  if (cp < min || cp > 0x10ffff || (cp >= 0xd800 && cp <= 0xdfff))
    return 0;
  return len;
}

static size_t
put_utf8 (char *out, uint32_t cp)
{
  if (cp < 0x80)
    {
      out[0] = (char)cp;
      return 1;
    }
  if (cp < 0x800)
    {
      out[0] = (char)(0xc0 | (cp >> 6));
      out[1] = (char)(0x80 | (cp & 0x3f));
      return 2;
    }
  if (cp < 0x10000)
    {
      out[0] = (char)(0xe0 | (cp >> 12));
      out[1] = (char)(0x80 | ((cp >> 6) & 0x3f));
      out[2] = (char)(0x80 | (cp & 0x3f));
      return 3;
    }
  out[0] = (char)(0xf0 | (cp >> 18));
  out[1] = (char)(0x80 | ((cp >> 12) & 0x3f));
  out[2] = (char)(0x80 | ((cp >> 6) & 0x3f));
  out[3] = (char)(0x80 | (cp & 0x3f));
  return 4;
}

/* Parses a string at p->pos (which holds '"') into a new NUL-terminated
 * buffer.  The decoded form is never longer than the source. */
static int
parse_string (parser_t *p, char **out, size_t *out_len)
{
  size_t start = p->pos;
  p->pos++; /* opening quote */
  /* Find the closing quote to size the buffer. */
  size_t scan = p->pos;
  while (scan < p->len && p->text[scan] != '"')
    {
      if (p->text[scan] == '\\')
        scan++;
      scan++;
    }
  if (scan >= p->len)
    return fail_at (p, start, FCT_EFORMAT, "unterminated string");
  char *buf = malloc (scan - p->pos + 1);
  if (!buf)
    return fail_at (p, start, FCT_ENOMEM, "out of memory for a string");
  size_t n = 0;
  while (p->pos < p->len)
    {
      unsigned char c = (unsigned char)p->text[p->pos];
      if (c == '"')
        {
          p->pos++;
          buf[n] = '\0';
          *out = buf;
          *out_len = n;
          return 0;
        }
      if (c < 0x20)
        {
          free (buf);
          return fail_at (p, p->pos, FCT_EFORMAT,
                          "control character in a string; escape it (\\n, \\t, \\u00XX)");
        }
      if (c == '\\')
        {
          if (p->pos + 1 >= p->len)
            break;
          char e = p->text[p->pos + 1];
          const char *simple = strchr ("\"\\/bfnrt", e);
          if (e && simple)
            {
              static const char map[] = "\"\\/\b\f\n\r\t";
              buf[n++] = map[simple - "\"\\/bfnrt"];
              p->pos += 2;
              continue;
            }
          if (e != 'u')
            {
              free (buf);
              return fail_at (p, p->pos, FCT_EFORMAT, "unknown escape in a string");
            }
          uint32_t cp;
          if (p->pos + 6 > p->len || hex4 (p->text + p->pos + 2, &cp) != 0)
            {
              free (buf);
              return fail_at (p, p->pos, FCT_EFORMAT, "\\u must be followed by 4 hex digits");
            }
          size_t esc_at = p->pos;
          p->pos += 6;
          if (cp >= 0xd800 && cp <= 0xdbff)
            {
              uint32_t lo;
              if (p->pos + 6 > p->len || p->text[p->pos] != '\\' || p->text[p->pos + 1] != 'u'
                  || hex4 (p->text + p->pos + 2, &lo) != 0 || lo < 0xdc00 || lo > 0xdfff)
                {
                  free (buf);
                  return fail_at (p, esc_at, FCT_EFORMAT,
                                  "unpaired UTF-16 surrogate in \\u escape");
                }
              p->pos += 6;
              cp = 0x10000 + ((cp - 0xd800) << 10) + (lo - 0xdc00);
            }
          else if (cp >= 0xdc00 && cp <= 0xdfff)
            {
              free (buf);
              return fail_at (p, esc_at, FCT_EFORMAT, "unpaired UTF-16 surrogate in \\u escape");
            }
          if (cp == 0)
            {
              free (buf);
              return fail_at (p, esc_at, FCT_EFORMAT, "\\u0000 (NUL) is not accepted in strings");
            }
          n += put_utf8 (buf + n, cp);
          continue;
        }
      size_t l = utf8_len ((const unsigned char *)p->text + p->pos, p->len - p->pos);
      if (l == 0)
        {
          free (buf);
          return fail_at (p, p->pos, FCT_EFORMAT, "invalid UTF-8 in a string");
        }
      memcpy (buf + n, p->text + p->pos, l);
      n += l;
      p->pos += l;
    }
  free (buf);
  return fail_at (p, start, FCT_EFORMAT, "unterminated string");
}

static int
parse_number (parser_t *p, double *out)
{
  size_t b = p->pos, i = p->pos;
  const char *s = p->text;
  size_t n = p->len;
  if (i < n && s[i] == '-')
    i++;
  if (i < n && s[i] == '0')
    i++;
  else if (i < n && s[i] >= '1' && s[i] <= '9')
    while (i < n && s[i] >= '0' && s[i] <= '9')
      i++;
  else
    return fail_at (p, b, FCT_EFORMAT, "expected a value");
  if (i < n && s[i] == '.')
    {
      i++;
      size_t d = i;
      while (i < n && s[i] >= '0' && s[i] <= '9')
        i++;
      if (i == d)
        return fail_at (p, i, FCT_EFORMAT, "expected digits after the decimal point");
    }
  if (i < n && (s[i] == 'e' || s[i] == 'E'))
    {
      i++;
      if (i < n && (s[i] == '+' || s[i] == '-'))
        i++;
      size_t d = i;
      while (i < n && s[i] >= '0' && s[i] <= '9')
        i++;
      if (i == d)
        return fail_at (p, i, FCT_EFORMAT, "expected digits in the exponent");
    }
  if (i - b > NUMBER_MAX_CHARS)
    return fail_at (p, b, FCT_ERANGE, "number longer than 400 characters");
  char buf[NUMBER_MAX_CHARS + 1];
  memcpy (buf, s + b, i - b);
  buf[i - b] = '\0';
  double v = strtod (buf, NULL);
  if (!isfinite (v))
    return fail_at (p, b, FCT_ERANGE, "number too large for a double");
  *out = v;
  p->pos = i;
  return 0;
}

static int
literal (parser_t *p, const char *word)
{
  size_t l = strlen (word);
  if (p->len - p->pos < l || memcmp (p->text + p->pos, word, l) != 0)
    return fail_at (p, p->pos, FCT_EFORMAT, "expected a value");
  p->pos += l;
  return 0;
}

static int
push (parser_t *p, fct_json_t *c, fct_json_t *v, char *key)
{
  if (c->u.c.n == c->u.c.cap)
    {
      size_t ncap = c->u.c.cap ? c->u.c.cap * 2 : 4;
      fct_json_t **ni = realloc (c->u.c.items, ncap * sizeof *ni);
      if (!ni)
        return fail_at (p, p->pos, FCT_ENOMEM, "out of memory");
      c->u.c.items = ni;
      if (c->type == FCT_JSON_OBJECT)
        {
          char **nk = realloc (c->u.c.keys, ncap * sizeof *nk);
          if (!nk)
            return fail_at (p, p->pos, FCT_ENOMEM, "out of memory");
          c->u.c.keys = nk;
        }
      c->u.c.cap = ncap;
    }
  c->u.c.items[c->u.c.n] = v;
  if (c->type == FCT_JSON_OBJECT)
    c->u.c.keys[c->u.c.n] = key;
  c->u.c.n++;
  return 0;
}

typedef struct
{
  const char *key;
  size_t idx;
} keyidx_t;

static int
cmp_keyidx (const void *a, const void *b)
{
  const keyidx_t *x = a, *y = b;
  int c = strcmp (x->key, y->key);
  if (c)
    return c;
  return x->idx < y->idx ? -1 : (x->idx > y->idx ? 1 : 0);
}

/* Removes all but the last member of each duplicated key, keeping order. */
static int
dedupe (parser_t *p, fct_json_t *o)
{
  size_t n = o->u.c.n;
  if (n < 2)
    return 0;
  keyidx_t *k = malloc (n * sizeof *k);
  bool *drop = calloc (n, sizeof *drop);
  if (!k || !drop)
    {
      free (k);
      free (drop);
      return fail_at (p, p->pos, FCT_ENOMEM, "out of memory");
    }
  for (size_t i = 0; i < n; i++)
    {
      k[i].key = o->u.c.keys[i];
      k[i].idx = i;
    }
  qsort (k, n, sizeof *k, cmp_keyidx);
  bool any = false;
  for (size_t i = 0; i + 1 < n; i++)
    if (!strcmp (k[i].key, k[i + 1].key))
      {
        drop[k[i].idx] = true;
        any = true;
      }
  if (any)
    {
      size_t j = 0;
      for (size_t i = 0; i < n; i++)
        {
          if (drop[i])
            {
              node_free (o->u.c.items[i]);
              free (o->u.c.keys[i]);
              continue;
            }
          o->u.c.items[j] = o->u.c.items[i];
          o->u.c.keys[j] = o->u.c.keys[i];
          j++;
        }
      o->u.c.n = j;
    }
  free (k);
  free (drop);
  return 0;
}

static int parse_value (parser_t *p, int depth, fct_json_t **out);

static int
parse_container (parser_t *p, int depth, bool is_obj, fct_json_t **out)
{
  size_t open_at = p->pos;
  if (depth >= p->lim.max_depth)
    return fail_at (p, p->pos, FCT_ERANGE, "nested deeper than the limit allows");
  fct_json_t *c = new_node (p, is_obj ? FCT_JSON_OBJECT : FCT_JSON_ARRAY);
  if (!c)
    return -1;
  p->pos++; /* '{' or '[' */
  skip_ws (p);
  char close = is_obj ? '}' : ']';
  if (p->pos < p->len && p->text[p->pos] == close)
    {
      p->pos++;
      *out = c;
      return 0;
    }
  for (;;)
    {
      char *key = NULL;
      if (is_obj)
        {
          skip_ws (p);
          if (p->pos >= p->len || p->text[p->pos] != '"')
            {
              node_free (c);
              return fail_at (p, p->pos, FCT_EFORMAT,
                              p->pos >= p->len ? "unexpected end of input in an object"
                                               : "expected a string key");
            }
          size_t klen;
          if (parse_string (p, &key, &klen) != 0)
            {
              node_free (c);
              return -1;
            }
          skip_ws (p);
          if (p->pos >= p->len || p->text[p->pos] != ':')
            {
              free (key);
              node_free (c);
              return fail_at (p, p->pos, FCT_EFORMAT, "expected ':' after the key");
            }
          p->pos++;
        }
      fct_json_t *v = NULL;
      if (parse_value (p, depth + 1, &v) != 0)
        {
          free (key);
          node_free (c);
          return -1;
        }
      if (push (p, c, v, key) != 0)
        {
          free (key);
          node_free (v);
          node_free (c);
          return -1;
        }
      skip_ws (p);
      if (p->pos >= p->len)
        {
          node_free (c);
          size_t line, col;
          where (p, open_at, &line, &col);
          char msg[96];
          snprintf (msg, sizeof msg,
                    "unexpected end of input; the %s opened at %zu:%zu is not closed",
                    is_obj ? "object" : "array", line, col);
          return fail_at (p, p->pos, FCT_EFORMAT, msg);
        }
      char ch = p->text[p->pos];
      if (ch == ',')
        {
          p->pos++;
          continue;
        }
      if (ch == close)
        {
          p->pos++;
          break;
        }
      node_free (c);
      return fail_at (p, p->pos, FCT_EFORMAT,
                      is_obj ? "expected ',' or '}'" : "expected ',' or ']'");
    }
  if (is_obj && dedupe (p, c) != 0)
    {
      node_free (c);
      return -1;
    }
  *out = c;
  return 0;
}

static int
parse_value (parser_t *p, int depth, fct_json_t **out)
{
  skip_ws (p);
  if (p->pos >= p->len)
    return fail_at (p, p->pos, FCT_EFORMAT, "unexpected end of input, expected a value");
  char c = p->text[p->pos];
  fct_json_t *n;
  switch (c)
    {
    case '{': return parse_container (p, depth, true, out);
    case '[': return parse_container (p, depth, false, out);
    case '"':
      {
        char *s;
        size_t l;
        if (!(n = new_node (p, FCT_JSON_STRING)))
          return -1;
        if (parse_string (p, &s, &l) != 0)
          {
            node_free (n);
            return -1;
          }
        n->u.str.s = s;
        n->u.str.len = l;
        *out = n;
        return 0;
      }
    case 't':
    case 'f':
      if (literal (p, c == 't' ? "true" : "false") != 0)
        return -1;
      if (!(n = new_node (p, FCT_JSON_BOOL)))
        return -1;
      n->u.b = c == 't';
      *out = n;
      return 0;
    case 'n':
      if (literal (p, "null") != 0)
        return -1;
      if (!(n = new_node (p, FCT_JSON_NULL)))
        return -1;
      *out = n;
      return 0;
    default:
      {
        double v;
        if (parse_number (p, &v) != 0)
          return -1;
        if (!(n = new_node (p, FCT_JSON_NUMBER)))
          return -1;
        n->u.num = v;
        *out = n;
        return 0;
      }
    }
}

int
fct_json_parse (const char *text, size_t len, const fct_json_limits_t *limits, const char *what,
                fct_json_t **root, fct_err_t *err)
{
  if (!root)
    return fct_err_set (err, FCT_EINVAL, "json_parse: NULL result");
  *root = NULL;
  parser_t p = { text, len, 0, what ? what : "JSON", { 0, 0, 0 }, 0, err };
  p.lim.max_bytes = limits && limits->max_bytes ? limits->max_bytes : DEFAULT_MAX_BYTES;
  p.lim.max_depth = limits && limits->max_depth > 0 ? limits->max_depth : DEFAULT_MAX_DEPTH;
  p.lim.max_items = limits && limits->max_items ? limits->max_items : DEFAULT_MAX_ITEMS;
  if (!text && len)
    return fct_err_set (err, FCT_EINVAL, "%s: NULL text", p.what);
  if (len > p.lim.max_bytes)
    return fct_err_set (err, FCT_ERANGE, "%s: %zu bytes, more than the limit of %zu", p.what, len,
                        p.lim.max_bytes);
  if (len >= 3 && (unsigned char)text[0] == 0xef && (unsigned char)text[1] == 0xbb
      && (unsigned char)text[2] == 0xbf)
    p.pos = 3;
  fct_json_t *v = NULL;
  if (parse_value (&p, 0, &v) != 0)
    return -1;
  skip_ws (&p);
  if (p.pos < p.len)
    {
      node_free (v);
      return fail_at (&p, p.pos, FCT_EFORMAT, "unexpected text after the JSON value");
    }
  *root = v;
  return 0;
}

int
fct_json_read_file (const char *path, fct_json_t **root, fct_err_t *err)
{
  if (!root)
    return fct_err_set (err, FCT_EINVAL, "json_read_file: NULL result");
  *root = NULL;
  char *text = NULL;
  size_t len = 0;
  if (fct_read_file (path, DEFAULT_MAX_BYTES, &text, &len, err) != 0)
    return -1;
  int rc = fct_json_parse (text, len, NULL, path, root, err);
  free (text);
  return rc;
}

/* ----------------------------------------------------------- accessors */

fct_json_type_t
fct_json_type (const fct_json_t *node)
{
  return node ? node->type : FCT_JSON_NULL;
}

const fct_json_t *
fct_json_get (const fct_json_t *node, const char *key)
{
  if (!node || node->type != FCT_JSON_OBJECT || !key)
    return NULL;
  for (size_t i = node->u.c.n; i-- > 0;)
    if (!strcmp (node->u.c.keys[i], key))
      return node->u.c.items[i];
  return NULL;
}

size_t
fct_json_len (const fct_json_t *node)
{
  if (!node || (node->type != FCT_JSON_ARRAY && node->type != FCT_JSON_OBJECT))
    return 0;
  return node->u.c.n;
}

const fct_json_t *
fct_json_at (const fct_json_t *node, size_t i)
{
  if (i >= fct_json_len (node))
    return NULL;
  return node->u.c.items[i];
}

const char *
fct_json_key_at (const fct_json_t *node, size_t i)
{
  if (!node || node->type != FCT_JSON_OBJECT || i >= node->u.c.n)
    return NULL;
  return node->u.c.keys[i];
}

double
fct_json_number (const fct_json_t *node, double fallback)
{
  return node && node->type == FCT_JSON_NUMBER ? node->u.num : fallback;
}

bool
fct_json_bool (const fct_json_t *node, bool fallback)
{
  return node && node->type == FCT_JSON_BOOL ? node->u.b : fallback;
}

const char *
fct_json_string (const fct_json_t *node, const char *fallback)
{
  return node && node->type == FCT_JSON_STRING ? node->u.str.s : fallback;
}

static const char *
type_name (fct_json_type_t t)
{
  static const char *names[]
      = { "null", "a boolean", "a number", "a string", "an array", "an object" };
  return (unsigned)t < 6 ? names[t] : "unknown";
}

int
fct_json_req_number (const fct_json_t *obj, const char *key, const char *what, double *out,
                     fct_err_t *err)
{
  const fct_json_t *v = fct_json_get (obj, key);
  if (!v)
    return fct_err_set (err, FCT_EFORMAT, "%s: field \"%s\" is missing; it must be a number",
                        what ? what : "JSON", key);
  if (v->type != FCT_JSON_NUMBER)
    return fct_err_set (err, FCT_EFORMAT, "%s: field \"%s\" must be a number, found %s",
                        what ? what : "JSON", key, type_name (v->type));
  *out = v->u.num;
  return 0;
}

int
fct_json_req_string (const fct_json_t *obj, const char *key, const char *what, const char **out,
                     fct_err_t *err)
{
  const fct_json_t *v = fct_json_get (obj, key);
  if (!v)
    return fct_err_set (err, FCT_EFORMAT, "%s: field \"%s\" is missing; it must be a string",
                        what ? what : "JSON", key);
  if (v->type != FCT_JSON_STRING)
    return fct_err_set (err, FCT_EFORMAT, "%s: field \"%s\" must be a string, found %s",
                        what ? what : "JSON", key, type_name (v->type));
  *out = v->u.str.s;
  return 0;
}

/* -------------------------------------------------------------- writer */

void
fct_jw_init (fct_jw_t *w)
{
  memset (w, 0, sizeof *w);
}

void
fct_jw_free (fct_jw_t *w)
{
  if (!w)
    return;
  free (w->buf);
  fct_jw_init (w);
}

static void
put (fct_jw_t *w, const char *s, size_t n)
{
  if (w->failed)
    return;
  size_t max = w->max ? w->max : DEFAULT_MAX_BYTES;
  if (n > max || w->len > max - n)
    {
      w->failed = true;
      return;
    }
  if (w->len + n + 1 > w->cap)
    {
      size_t ncap = w->cap ? w->cap : 256;
      while (ncap < w->len + n + 1)
        ncap *= 2;
      char *nb = realloc (w->buf, ncap);
      if (!nb)
        {
          w->failed = true;
          return;
        }
      w->buf = nb;
      w->cap = ncap;
    }
  memcpy (w->buf + w->len, s, n);
  w->len += n;
  w->buf[w->len] = '\0';
}

static void
puts_ (fct_jw_t *w, const char *s)
{
  put (w, s, strlen (s));
}

static void
newline_indent (fct_jw_t *w, int depth)
{
  static const char spaces[] = "                                                                ";
  put (w, "\n", 1);
  for (int i = 0; i < depth; i++)
    put (w, spaces, 2);
}

/* Before any value: a comma and a new line inside containers, nothing after a key. */
static void
pre_value (fct_jw_t *w)
{
  if (w->failed)
    return;
  if (w->after_key)
    {
      w->after_key = false;
      return;
    }
  if (w->depth > 0 && w->in_object[w->depth])
    {
      w->failed = true; /* a value in an object needs a key first */
      return;
    }
  if (w->depth == 0 && w->len > 0)
    {
      w->failed = true; /* one top-level value only */
      return;
    }
  if (w->need_comma[w->depth])
    put (w, ",", 1);
  w->need_comma[w->depth] = true;
  if (w->depth > 0)
    newline_indent (w, w->depth);
}

static void
begin (fct_jw_t *w, bool obj)
{
  pre_value (w);
  if (w->failed)
    return;
  if (w->depth + 1 >= JW_MAX_DEPTH)
    {
      w->failed = true;
      return;
    }
  put (w, obj ? "{" : "[", 1);
  w->depth++;
  w->need_comma[w->depth] = false;
  w->in_object[w->depth] = obj;
}

static void
end (fct_jw_t *w, bool obj)
{
  if (w->failed)
    return;
  if (w->depth == 0 || w->in_object[w->depth] != obj || w->after_key)
    {
      w->failed = true;
      return;
    }
  bool nonempty = w->need_comma[w->depth];
  w->depth--;
  if (nonempty)
    newline_indent (w, w->depth);
  put (w, obj ? "}" : "]", 1);
}

void
fct_jw_object_begin (fct_jw_t *w)
{
  begin (w, true);
}

void
fct_jw_object_end (fct_jw_t *w)
{
  end (w, true);
}

void
fct_jw_array_begin (fct_jw_t *w)
{
  begin (w, false);
}

void
fct_jw_array_end (fct_jw_t *w)
{
  end (w, false);
}

static void
put_string (fct_jw_t *w, const char *s)
{
  if (!s)
    {
      puts_ (w, "null");
      return;
    }
  put (w, "\"", 1);
  const unsigned char *p = (const unsigned char *)s;
  size_t n = strlen (s);
  size_t i = 0;
  while (i < n && !w->failed)
    {
      unsigned char c = p[i];
      if (c == '"' || c == '\\')
        {
          char e[2] = { '\\', (char)c };
          put (w, e, 2);
          i++;
        }
      else if (c < 0x20)
        {
          char e[8];
          switch (c)
            {
            case '\n': strcpy (e, "\\n"); break;
            case '\r': strcpy (e, "\\r"); break;
            case '\t': strcpy (e, "\\t"); break;
            case '\b': strcpy (e, "\\b"); break;
            case '\f': strcpy (e, "\\f"); break;
            default: snprintf (e, sizeof e, "\\u%04x", c);
            }
          puts_ (w, e);
          i++;
        }
      else
        {
          size_t l = utf8_len (p + i, n - i);
          if (l == 0)
            {
              puts_ (w, "\\ufffd");
              i++;
            }
          else
            {
              put (w, s + i, l);
              i += l;
            }
        }
    }
  put (w, "\"", 1);
}

void
fct_jw_key (fct_jw_t *w, const char *key)
{
  if (w->failed)
    return;
  if (w->depth == 0 || !w->in_object[w->depth] || w->after_key || !key)
    {
      w->failed = true;
      return;
    }
  if (w->need_comma[w->depth])
    put (w, ",", 1);
  w->need_comma[w->depth] = true;
  newline_indent (w, w->depth);
  put_string (w, key);
  put (w, ": ", 2);
  w->after_key = true;
}

void
fct_jw_string (fct_jw_t *w, const char *s)
{
  pre_value (w);
  put_string (w, s);
}

void
fct_jw_number (fct_jw_t *w, double v)
{
  pre_value (w);
  if (!isfinite (v))
    {
      puts_ (w, "null");
      return;
    }
  char buf[40];
  snprintf (buf, sizeof buf, "%.15g", v);
  if (strtod (buf, NULL) != v)
    snprintf (buf, sizeof buf, "%.17g", v);
  puts_ (w, buf);
}

void
fct_jw_int (fct_jw_t *w, long long v)
{
  pre_value (w);
  char buf[32];
  snprintf (buf, sizeof buf, "%lld", v);
  puts_ (w, buf);
}

void
fct_jw_bool (fct_jw_t *w, bool v)
{
  pre_value (w);
  puts_ (w, v ? "true" : "false");
}

void
fct_jw_null (fct_jw_t *w)
{
  pre_value (w);
  puts_ (w, "null");
}

int
fct_jw_write_file (fct_jw_t *w, const char *path, fct_err_t *err)
{
  if (!w || !path)
    return fct_err_set (err, FCT_EINVAL, "jw_write_file: NULL argument");
  if (w->failed)
    return fct_err_set (err, FCT_ENOMEM,
                        "%s: the JSON text could not be built (size limit, memory or misuse of "
                        "the writer); nothing was written",
                        path);
  if (w->depth != 0 || w->after_key || w->len == 0)
    return fct_err_set (err, FCT_EINTERNAL,
                        "%s: the JSON document is incomplete; nothing was "
                        "written",
                        path);
  if (w->buf[w->len - 1] != '\n')
    put (w, "\n", 1);
  if (w->failed)
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory finishing the JSON text", path);
  return fct_write_file (path, w->buf, w->len, err);
}
