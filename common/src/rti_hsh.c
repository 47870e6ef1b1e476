/* rti_hsh.c: .rti (HSH, type 3) reader and writer, see hsh.h.
 *
 * Rows are top first in the file and in memory: no flip here (the opposite
 * of PTM).  The reader caps the number of comment lines and the line
 * length, range-checks every header number, requires finite scales and
 * biases, and requires the data to be exactly H*W*3*T bytes.  The writer
 * uses CHI's "\r\n" line ends, which RTIViewer and relight both accept.
 */
#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "facture/hsh.h"
#include "rti_io.h"

#define MAX_COMMENT_LINES 1000

static void
printable (const char *s, char *out, size_t cap)
{
  size_t n = 0;
  for (; *s && n + 1 < cap; s++)
    out[n++] = isprint ((unsigned char)*s) ? *s : '?';
  out[n] = 0;
}

static int
ints (const char *line, int n, long *v, const char *what, const char *field, fct_err_t *err)
{
  const char *p = line;
  for (int i = 0; i < n; i++)
    {
      char *end;
      errno = 0;
      v[i] = strtol (p, &end, 10);
      if (end == p || errno == ERANGE)
        return fct_err_set (err, FCT_EFORMAT,
                            "%s: %s line: expected %d integers, found %d; the "
                            "header is corrupt",
                            what, field, n, i);
      p = end;
    }
  while (*p == ' ' || *p == '\t')
    p++;
  if (*p)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: %s line: unexpected text after %d integers; the "
                        "header is corrupt",
                        what, field, n);
  return 0;
}

static float
le_float (const uint8_t *b)
{
  uint32_t u = (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24;
  float f;
  memcpy (&f, &u, sizeof f);
  return f;
}

static void
put_le_float (uint8_t *b, float f)
{
  uint32_t u;
  memcpy (&u, &f, sizeof u);
  b[0] = (uint8_t)u, b[1] = (uint8_t)(u >> 8), b[2] = (uint8_t)(u >> 16), b[3] = (uint8_t)(u >> 24);
}

static int
read_hsh (fct_rtiio_in_t *in, fct_rti_t *rti, fct_err_t *err)
{
  const char *what = in->what;
  char line[FCT_RTIIO_LINE_MAX], shown[48];
  memset (rti, 0, sizeof *rti);
  int comments = 0;
  bool linear = false;
  for (;;)
    {
      if (fct_rtiio_in_line (in, line, sizeof line, err) < 0)
        return fct_err_set (err, FCT_EFORMAT, "%s: not an .rti file", what);
      if (line[0] != '#')
        break;
      if (strncmp (line, "#FACTURE_TRANSFER linear", 24) == 0)
        linear = true;
      if (++comments > MAX_COMMENT_LINES)
        return fct_err_set (err, FCT_EFORMAT, "%s: more than %d comment lines; not an .rti file",
                            what, MAX_COMMENT_LINES);
    }
  long type;
  fct_err_t probe;
  fct_err_clear (&probe);
  if (ints (line, 1, &type, what, "RTI type", &probe) < 0)
    {
      printable (line, shown, sizeof shown);
      return fct_err_set (err, FCT_EFORMAT,
                          "%s: not an .rti file (expected the RTI type after "
                          "the '#' lines, found \"%s\")",
                          what, shown);
    }
  if (type != 3)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: RTI type %ld is not supported; only HSH (type 3) "
                        "is (1 = PTM: use a .ptm file, 2 = SH, 4 = adaptive basis)",
                        what, type);
  long whc[3], tbe[3];
  if (fct_rtiio_in_line (in, line, sizeof line, err) < 0
      || ints (line, 3, whc, what, "\"width height channels\"", err) < 0)
    return -1;
  if (whc[0] < 1 || whc[1] < 1 || whc[0] > FCT_MAX_DIM || whc[1] > FCT_MAX_DIM)
    return fct_err_set (err, FCT_ERANGE,
                        "%s: size %ldx%ld is outside 1..%d per side; the header "
                        "is corrupt",
                        what, whc[0], whc[1], FCT_MAX_DIM);
  if (whc[2] != 3)
    return fct_err_set (err, FCT_EFORMAT, "%s: %ld colour channels; only 3 (RGB) are supported",
                        what, whc[2]);
  if (fct_rtiio_in_line (in, line, sizeof line, err) < 0
      || ints (line, 3, tbe, what, "\"terms basis-type element-size\"", err) < 0)
    return -1;
  long terms = tbe[0] == 1 ? 4 : (tbe[0] == 2 ? 9 : tbe[0]);
  if (terms == 16)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: 16-term (order 4) HSH is not supported: RTIViewer "
                        "and the CHI fitter disagree on its basis; refit with order 2 or 3",
                        what);
  if (terms != 4 && terms != 9)
    return fct_err_set (err, FCT_EFORMAT, "%s: %ld HSH terms; only 4 or 9 are valid", what, terms);
  if (tbe[1] != 2)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: basis type %ld; only 2 (RGB separate) is "
                        "supported",
                        what, tbe[1]);
  if (tbe[2] != 1)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: element size %ld; only 1 (bytes) is supported "
                        "(a float intermediate file of the HSH fitter cannot be viewed)",
                        what, tbe[2]);
  rti->basis = terms == 4 ? FCT_RTI_HSH2 : FCT_RTI_HSH3;
  rti->transfer = linear ? FCT_RTI_TRANSFER_LINEAR : FCT_RTI_TRANSFER_DISPLAY;
  rti->width = (int)whc[0], rti->height = (int)whc[1];
  rti->nplanes = 3 * (int)terms;
  uint8_t sb[2 * 9 * 4];
  if (fct_rtiio_in_read (in, sb, (size_t)(8 * terms), err) < 0)
    return -1;
  for (int t = 0; t < terms; t++)
    {
      float s = le_float (sb + 4 * t), b = le_float (sb + 4 * (terms + t));
      if (!isfinite (s) || !isfinite (b) || fabsf (s) > 1e30f || fabsf (b) > 1e30f)
        return fct_err_set (err, FCT_EFORMAT,
                            "%s: scale or bias of term %d is not a usable "
                            "number; the file is corrupt",
                            what, t);
      for (int c = 0; c < 3; c++)
        rti->scale[c * terms + t] = s, rti->bias[c * terms + t] = b;
    }
  size_t W = (size_t)rti->width, H = (size_t)rti->height, need;
  if (!fct_size_mul3 (W, H, (size_t)rti->nplanes, &need) || W * H > FCT_RTI_MAX_PIXELS)
    return fct_err_set (err, FCT_ERANGE, "%s: %zux%zu pixels is beyond the limit", what, W, H);
  size_t left = fct_rtiio_in_left (in);
  if (left < need)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: truncated: the header promises %zux%zu pixels "
                        "(%zu bytes of data) but only %zu bytes follow; re-copy the file",
                        what, W, H, need, left);
  if (left > need)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: %zu bytes after the %zu bytes of data that the "
                        "header describes; the header does not match the data",
                        what, left - need, need);
  if (fct_rti_alloc (rti, err) < 0)
    return -1;
  if (fct_rtiio_in_read (in, rti->data, need, err) < 0)
    {
      fct_rti_free (rti);
      return -1;
    }
  return 0;
}

int
fct_hsh_read (const char *path, fct_rti_t *rti, fct_err_t *err)
{
  fct_rtiio_in_t in;
  memset (rti, 0, sizeof *rti);
  if (fct_rtiio_in_file (&in, path, err) < 0)
    return -1;
  int rc = read_hsh (&in, rti, err);
  fct_rtiio_in_close (&in);
  return rc;
}

int
fct_hsh_parse (const void *data, size_t len, const char *what, fct_rti_t *rti, fct_err_t *err)
{
  fct_rtiio_in_t in;
  fct_rtiio_in_mem (&in, data, len, what);
  return read_hsh (&in, rti, err);
}

struct fct_hsh_writer
{
  fct_rtiio_out_t out;
  int width, height, next, nplanes;
};

int
fct_hsh_writer_open (const char *path, const fct_rti_t *hdr, fct_hsh_writer_t **w_p, fct_err_t *err)
{
  *w_p = NULL;
  if (hdr->basis != FCT_RTI_HSH2 && hdr->basis != FCT_RTI_HSH3)
    return fct_err_set (err, FCT_EINVAL, "%s: an .rti holds hsh2 or hsh3, not %s", path,
                        fct_rti_basis_name (hdr->basis));
  if (fct_rti_check (hdr, path, err) < 0)
    return -1;
  int T = fct_rti_terms (hdr->basis);
  for (int t = 0; t < T; t++)
    for (int c = 1; c < 3; c++)
      if (hdr->scale[c * T + t] != hdr->scale[t] || hdr->bias[c * T + t] != hdr->bias[t])
        return fct_err_set (err, FCT_EINVAL,
                            "%s: term %d has different scale/bias per channel; "
                            "an .rti stores one per term",
                            path, t);
  fct_hsh_writer_t *w = calloc (1, sizeof *w);
  if (!w)
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory", path);
  w->width = hdr->width, w->height = hdr->height, w->nplanes = hdr->nplanes;
  char head[256];
  int n = snprintf (head, sizeof head, "#HSH1.2\r\n%s3\r\n%d %d 3\r\n%d 2 1\r\n",
                    hdr->transfer == FCT_RTI_TRANSFER_LINEAR ? "#FACTURE_TRANSFER linear\r\n" : "",
                    hdr->width, hdr->height, T);
  uint8_t sb[2 * 9 * 4];
  for (int t = 0; t < T; t++)
    put_le_float (sb + 4 * t, hdr->scale[t]), put_le_float (sb + 4 * (T + t), hdr->bias[t]);
  if (fct_rtiio_out_open (&w->out, path, err) < 0
      || fct_rtiio_out_write (&w->out, -1, head, (size_t)n, err) < 0
      || fct_rtiio_out_write (&w->out, -1, sb, (size_t)(8 * T), err) < 0)
    {
      fct_hsh_writer_destroy (&w);
      return -1;
    }
  *w_p = w;
  return 0;
}

int
fct_hsh_writer_rows (fct_hsh_writer_t *w, int y0, int rows, const uint8_t *px, fct_err_t *err)
{
  if (y0 != w->next || rows < 0 || y0 + rows > w->height)
    return fct_err_set (err, FCT_EINTERNAL, "%s: rows %d..%d written out of order (next %d)",
                        w->out.path, y0, y0 + rows, w->next);
  if (fct_rtiio_out_write (&w->out, -1, px, (size_t)rows * (size_t)w->width * (size_t)w->nplanes,
                           err)
      < 0)
    return -1;
  w->next += rows;
  return 0;
}

int
fct_hsh_writer_close (fct_hsh_writer_t **w_p, fct_err_t *err)
{
  fct_hsh_writer_t *w = *w_p;
  if (!w)
    return fct_err_set (err, FCT_EINTERNAL, "HSH writer closed twice");
  int rc;
  if (w->next != w->height)
    rc = fct_err_set (err, FCT_EINTERNAL, "%s: only %d of %d rows were written", w->out.path,
                      w->next, w->height);
  else
    rc = fct_rtiio_out_close (&w->out, err);
  fct_hsh_writer_destroy (w_p);
  return rc;
}

void
fct_hsh_writer_destroy (fct_hsh_writer_t **w_p)
{
  if (!w_p || !*w_p)
    return;
  fct_rtiio_out_abandon (&(*w_p)->out);
  free (*w_p);
  *w_p = NULL;
}

int
fct_hsh_write (const char *path, const fct_rti_t *rti, fct_err_t *err)
{
  fct_hsh_writer_t *w;
  if (fct_hsh_writer_open (path, rti, &w, err) < 0)
    return -1;
  if (fct_hsh_writer_rows (w, 0, rti->height, rti->data, err) < 0)
    {
      fct_hsh_writer_destroy (&w);
      return -1;
    }
  return fct_hsh_writer_close (&w, err);
}
