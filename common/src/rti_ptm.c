/* rti_ptm.c: PTM 1.2 reader and writer (LRGB and RGB raw), see ptm.h.
 *
 * The classic bug is the row order: PTM blocks are stored bottom row first
 * (image row H-1 first), so that "up" in the file grid is +v = +ly.  The
 * reader flips into the top-first fct_rti_t and the writer flips back, each
 * in exactly one place (file_row below).
 *
 * The reader trusts nothing: the header is read line by line with a line
 * cap, each number is range-checked, the data size W*H*bpp is computed with
 * overflow checks and must equal what the file holds (a short file is
 * "truncated", a longer one has trailing bytes: both are errors, since
 * either means the header does not describe the data).
 *
 * Memory: the reader holds the quantised RTI (9 or 18 bytes per pixel) and
 * one file row; the writer one row.
 */
#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "facture/ptm.h"
#include "rti_io.h"

typedef struct
{
  fct_rti_basis_t basis;
  bool interleaved; /* LRGB of version 1.1 */
  int width, height;
  double scale[6];
  long bias[6];
} ptm_header_t;

/* The file row that holds image row y. */
static size_t
file_row (int height, int y)
{
  return (size_t)(height - 1 - y);
}

static void
printable (const char *s, char *out, size_t cap)
{
  size_t n = 0;
  for (; *s && n + 1 < cap; s++)
    out[n++] = isprint ((unsigned char)*s) ? *s : '?';
  out[n] = 0;
}

static void
trim (char *s)
{
  size_t n = strlen (s);
  while (n > 0 && (s[n - 1] == ' ' || s[n - 1] == '\t'))
    s[--n] = 0;
}

/* Parses exactly n numbers from line (doubles, or longs when ints is set). */
static int
parse_numbers (const char *line, int n, bool ints, double *d, long *l, const char *what,
               const char *field, fct_err_t *err)
{
  const char *p = line;
  for (int i = 0; i < n; i++)
    {
      char *end;
      errno = 0;
      if (ints)
        l[i] = strtol (p, &end, 10);
      else
        d[i] = strtod (p, &end);
      if (end == p || errno == ERANGE || (!ints && !isfinite (d[i])))
        return fct_err_set (err, FCT_EFORMAT,
                            "%s: %s: expected %d %s, found only %d usable; the "
                            "header is corrupt",
                            what, field, n, ints ? "integers" : "numbers", i);
      p = end;
    }
  while (*p == ' ' || *p == '\t')
    p++;
  if (*p)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: %s: unexpected text after %d values; the header "
                        "is corrupt",
                        what, field, n);
  return 0;
}

static int
read_header (fct_rtiio_in_t *in, ptm_header_t *h, fct_err_t *err)
{
  char line[FCT_RTIIO_LINE_MAX], shown[48];
  const char *what = in->what;
  if (fct_rtiio_in_line (in, line, sizeof line, err) < 0)
    return fct_err_set (err, FCT_EFORMAT, "%s: not a PTM file", what);
  trim (line);
  int version;
  if (strcmp (line, "PTM_1.2") == 0)
    version = 12;
  else if (strcmp (line, "PTM_1.1") == 0 || strcmp (line, "PTM_1.0") == 0)
    version = 11;
  else
    {
      printable (line, shown, sizeof shown);
      return fct_err_set (err, FCT_EFORMAT,
                          "%s: not a PTM file (first line \"%s\", expected "
                          "\"PTM_1.2\")",
                          what, shown);
    }
  if (fct_rtiio_in_line (in, line, sizeof line, err) < 0)
    return -1;
  trim (line);
  if (strcmp (line, "PTM_FORMAT_LRGB") == 0)
    h->basis = FCT_RTI_PTM_LRGB;
  else if (strcmp (line, "PTM_FORMAT_RGB") == 0)
    h->basis = FCT_RTI_PTM_RGB;
  else
    {
      printable (line, shown, sizeof shown);
      return fct_err_set (err, FCT_EFORMAT,
                          "%s: PTM format \"%s\" is not supported (only "
                          "PTM_FORMAT_LRGB and PTM_FORMAT_RGB); re-export the PTM as LRGB or RGB "
                          "without JPEG compression",
                          what, shown);
    }
  h->interleaved = h->basis == FCT_RTI_PTM_LRGB && version == 11;
  /* Width and height: two lines (what RTIViewer writes and reads), or one
   * line with both (the HP spec allows it). */
  long wh[2];
  if (fct_rtiio_in_line (in, line, sizeof line, err) < 0)
    return -1;
  fct_err_t probe;
  fct_err_clear (&probe);
  if (parse_numbers (line, 2, true, NULL, wh, what, "width and height", &probe) < 0)
    {
      if (parse_numbers (line, 1, true, NULL, wh, what, "width (line 3)", err) < 0)
        return -1;
      if (fct_rtiio_in_line (in, line, sizeof line, err) < 0)
        return -1;
      if (parse_numbers (line, 1, true, NULL, wh + 1, what, "height (line 4)", err) < 0)
        return -1;
    }
  if (wh[0] < 1 || wh[1] < 1 || wh[0] > FCT_MAX_DIM || wh[1] > FCT_MAX_DIM)
    return fct_err_set (err, FCT_ERANGE,
                        "%s: PTM size %ldx%ld is outside 1..%d per side; the "
                        "header is corrupt",
                        what, wh[0], wh[1], FCT_MAX_DIM);
  h->width = (int)wh[0], h->height = (int)wh[1];
  if (fct_rtiio_in_line (in, line, sizeof line, err) < 0
      || parse_numbers (line, 6, false, h->scale, NULL, what, "scale line", err) < 0)
    return -1;
  if (fct_rtiio_in_line (in, line, sizeof line, err) < 0
      || parse_numbers (line, 6, true, NULL, h->bias, what, "bias line", err) < 0)
    return -1;
  for (int i = 0; i < 6; i++)
    {
      if (h->bias[i] < 0 || h->bias[i] > 255)
        return fct_err_set (err, FCT_EFORMAT,
                            "%s: bias %d is %ld, outside 0..255; the header is "
                            "corrupt",
                            what, i, h->bias[i]);
      if (fabs (h->scale[i]) > 1e30)
        return fct_err_set (err, FCT_EFORMAT,
                            "%s: scale %d is %g, beyond any real PTM; the "
                            "header is corrupt",
                            what, i, h->scale[i]);
    }
  return 0;
}

static int
read_ptm (fct_rtiio_in_t *in, fct_rti_t *rti, fct_err_t *err)
{
  ptm_header_t h;
  memset (rti, 0, sizeof *rti);
  if (read_header (in, &h, err) < 0)
    return -1;
  size_t W = (size_t)h.width, H = (size_t)h.height, bpp = h.basis == FCT_RTI_PTM_RGB ? 18 : 9;
  size_t need;
  if (!fct_size_mul3 (W, H, bpp, &need) || W * H > FCT_RTI_MAX_PIXELS)
    return fct_err_set (err, FCT_ERANGE, "%s: %zux%zu pixels is beyond the limit", in->what, W, H);
  size_t left = fct_rtiio_in_left (in);
  if (left < need)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: truncated: the header promises %zux%zu pixels "
                        "(%zu bytes of data) but only %zu bytes follow; re-copy the file",
                        in->what, W, H, need, left);
  if (left > need)
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: %zu bytes after the %zu bytes of data that the "
                        "header describes; the header does not match the data",
                        in->what, left - need, need);
  rti->basis = h.basis;
  rti->width = h.width, rti->height = h.height;
  rti->nplanes = fct_rti_planes (h.basis);
  int nc = h.basis == FCT_RTI_PTM_RGB ? 3 : 1;
  for (int c = 0; c < nc; c++)
    for (int i = 0; i < 6; i++)
      {
        rti->scale[c * 6 + i] = (float)h.scale[i];
        rti->bias[c * 6 + i] = (float)(-(double)h.bias[i] * h.scale[i] / 255);
      }
  if (h.basis == FCT_RTI_PTM_LRGB)
    for (int c = 0; c < 3; c++)
      rti->scale[6 + c] = 1, rti->bias[6 + c] = 0;
  if (fct_rti_alloc (rti, err) < 0)
    return -1;
  uint8_t *row = fct_alloc_array (W, 9, "PTM row", err);
  if (!row)
    {
      fct_rti_free (rti);
      return -1;
    }
  int P = rti->nplanes;
  /* blocks: (bytes per pixel in the block, first canonical plane), per format */
  struct
  {
    int bs, plane0;
  } blocks[3];
  int nblocks;
  if (h.basis == FCT_RTI_PTM_RGB)
    nblocks = 3, blocks[0].bs = blocks[1].bs = blocks[2].bs = 6, blocks[0].plane0 = 0,
    blocks[1].plane0 = 6, blocks[2].plane0 = 12;
  else if (h.interleaved)
    nblocks = 1, blocks[0].bs = 9, blocks[0].plane0 = 0;
  else
    nblocks = 2, blocks[0].bs = 6, blocks[0].plane0 = 0, blocks[1].bs = 3, blocks[1].plane0 = 6;
  for (int b = 0; b < nblocks; b++)
    for (size_t fr = 0; fr < H; fr++)
      {
        size_t bs = (size_t)blocks[b].bs;
        if (fct_rtiio_in_read (in, row, W * bs, err) < 0)
          {
            free (row);
            fct_rti_free (rti);
            return -1;
          }
        size_t y = H - 1 - fr; /* bottom row first */
        uint8_t *dst = rti->data + y * W * (size_t)P + (size_t)blocks[b].plane0;
        for (size_t x = 0; x < W; x++)
          memcpy (dst + x * (size_t)P, row + x * bs, bs);
      }
  free (row);
  return 0;
}

int
fct_ptm_read (const char *path, fct_rti_t *rti, fct_err_t *err)
{
  fct_rtiio_in_t in;
  memset (rti, 0, sizeof *rti);
  if (fct_rtiio_in_file (&in, path, err) < 0)
    return -1;
  int rc = read_ptm (&in, rti, err);
  fct_rtiio_in_close (&in);
  return rc;
}

int
fct_ptm_parse (const void *data, size_t len, const char *what, fct_rti_t *rti, fct_err_t *err)
{
  fct_rtiio_in_t in;
  fct_rtiio_in_mem (&in, data, len, what);
  return read_ptm (&in, rti, err);
}

/* --- writer --- */

struct fct_ptm_writer
{
  fct_rtiio_out_t out;
  fct_rti_basis_t basis;
  int width, height, next;
  long long data_off;
  uint8_t *row;
};

/* Native (S, B) of canonical plane p, or an error if not representable. */
static int
native (const fct_rti_t *rti, int p, double *S, long *B, fct_err_t *err)
{
  double s = rti->scale[p], b = rti->bias[p];
  if (!isfinite (s) || !isfinite (b))
    return fct_err_set (err, FCT_EINVAL, "PTM plane %d: scale or bias is not finite", p);
  if (s == 0)
    {
      if (b != 0)
        return fct_err_set (err, FCT_EINVAL, "PTM plane %d: a constant plane needs scale > 0", p);
      *S = 0, *B = 0;
      return 0;
    }
  double Bd = -b * 255 / s;
  long Bi = lround (Bd);
  if (Bi < 0 || Bi > 255 || fabs (Bd - (double)Bi) > 1e-3)
    return fct_err_set (err, FCT_EINVAL,
                        "PTM plane %d: bias %g with scale %g is not an integer "
                        "byte bias; quantise with fct_rti_quant_finish for a PTM basis",
                        p, b, s);
  *S = s, *B = Bi;
  return 0;
}

int
fct_ptm_writer_open (const char *path, const fct_rti_t *hdr, fct_ptm_writer_t **w_p, fct_err_t *err)
{
  *w_p = NULL;
  if (hdr->basis != FCT_RTI_PTM_LRGB && hdr->basis != FCT_RTI_PTM_RGB)
    return fct_err_set (err, FCT_EINVAL, "%s: a PTM holds ptm-lrgb or ptm-rgb, not %s", path,
                        fct_rti_basis_name (hdr->basis));
  if (fct_rti_check (hdr, path, err) < 0)
    return -1;
  double S[6];
  long B[6];
  int nc = hdr->basis == FCT_RTI_PTM_RGB ? 3 : 1;
  for (int i = 0; i < 6; i++)
    {
      if (native (hdr, i, &S[i], &B[i], err) < 0)
        return -1;
      for (int c = 1; c < nc; c++)
        if (hdr->scale[c * 6 + i] != hdr->scale[i] || hdr->bias[c * 6 + i] != hdr->bias[i])
          return fct_err_set (err, FCT_EINVAL,
                              "%s: coefficient %d has different scale/bias per "
                              "channel; a PTM stores one per coefficient",
                              path, i);
    }
  if (hdr->basis == FCT_RTI_PTM_LRGB)
    for (int c = 0; c < 3; c++)
      if (hdr->scale[6 + c] != 1 || hdr->bias[6 + c] != 0)
        return fct_err_set (err, FCT_EINVAL, "%s: LRGB albedo planes must have scale 1, bias 0",
                            path);
  fct_ptm_writer_t *w = calloc (1, sizeof *w);
  if (!w)
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory", path);
  w->basis = hdr->basis;
  w->width = hdr->width, w->height = hdr->height;
  w->row = fct_alloc_array ((size_t)hdr->width, 18, "PTM row", err);
  char head[1024];
  int n = snprintf (head, sizeof head,
                    "PTM_1.2\n%s\n%d\n%d\n%.9g %.9g %.9g %.9g %.9g %.9g\n"
                    "%ld %ld %ld %ld %ld %ld\n",
                    hdr->basis == FCT_RTI_PTM_RGB ? "PTM_FORMAT_RGB" : "PTM_FORMAT_LRGB",
                    hdr->width, hdr->height, S[0], S[1], S[2], S[3], S[4], S[5], B[0], B[1], B[2],
                    B[3], B[4], B[5]);
  if (!w->row || fct_rtiio_out_open (&w->out, path, err) < 0
      || fct_rtiio_out_write (&w->out, 0, head, (size_t)n, err) < 0)
    {
      fct_ptm_writer_destroy (&w);
      return -1;
    }
  w->data_off = n;
  *w_p = w;
  return 0;
}

int
fct_ptm_writer_rows (fct_ptm_writer_t *w, int y0, int rows, const uint8_t *px, fct_err_t *err)
{
  if (y0 != w->next || rows < 0 || y0 + rows > w->height)
    return fct_err_set (err, FCT_EINTERNAL, "%s: rows %d..%d written out of order (next %d)",
                        w->out.path, y0, y0 + rows, w->next);
  size_t W = (size_t)w->width, H = (size_t)w->height;
  int P = fct_rti_planes (w->basis);
  struct
  {
    int bs, plane0;
    long long base;
  } blocks[3];
  int nblocks;
  if (w->basis == FCT_RTI_PTM_RGB)
    {
      nblocks = 3;
      for (int b = 0; b < 3; b++)
        blocks[b].bs = 6, blocks[b].plane0 = 6 * b,
        blocks[b].base = w->data_off + (long long)(b * W * H * 6);
    }
  else
    {
      nblocks = 2;
      blocks[0].bs = 6, blocks[0].plane0 = 0, blocks[0].base = w->data_off;
      blocks[1].bs = 3, blocks[1].plane0 = 6, blocks[1].base = w->data_off + (long long)(W * H * 6);
    }
  for (int r = 0; r < rows; r++)
    {
      const uint8_t *src = px + (size_t)r * W * (size_t)P;
      size_t fr = file_row (w->height, y0 + r);
      for (int b = 0; b < nblocks; b++)
        {
          size_t bs = (size_t)blocks[b].bs;
          for (size_t x = 0; x < W; x++)
            memcpy (w->row + x * bs, src + x * (size_t)P + (size_t)blocks[b].plane0, bs);
          if (fct_rtiio_out_write (&w->out, blocks[b].base + (long long)(fr * W * bs), w->row,
                                   W * bs, err)
              < 0)
            return -1;
        }
    }
  w->next += rows;
  return 0;
}

int
fct_ptm_writer_close (fct_ptm_writer_t **w_p, fct_err_t *err)
{
  fct_ptm_writer_t *w = *w_p;
  if (!w)
    return fct_err_set (err, FCT_EINTERNAL, "PTM writer closed twice");
  int rc = 0;
  if (w->next != w->height)
    rc = fct_err_set (err, FCT_EINTERNAL, "%s: only %d of %d rows were written", w->out.path,
                      w->next, w->height);
  else
    rc = fct_rtiio_out_close (&w->out, err);
  fct_ptm_writer_destroy (w_p);
  return rc;
}

void
fct_ptm_writer_destroy (fct_ptm_writer_t **w_p)
{
  if (!w_p || !*w_p)
    return;
  fct_rtiio_out_abandon (&(*w_p)->out);
  free ((*w_p)->row);
  free (*w_p);
  *w_p = NULL;
}

int
fct_ptm_write (const char *path, const fct_rti_t *rti, fct_err_t *err)
{
  fct_ptm_writer_t *w;
  if (fct_ptm_writer_open (path, rti, &w, err) < 0)
    return -1;
  if (fct_ptm_writer_rows (w, 0, rti->height, rti->data, err) < 0)
    {
      fct_ptm_writer_destroy (&w);
      return -1;
    }
  return fct_ptm_writer_close (&w, err);
}
