/* png_write.c: a streaming PNG encoder on zlib (png_write.h).
 *
 * Why not libpng through OpenImageIO: a tile fit writes five 16-bit PNG
 * maps of 16 Mpx (about 350 MB of samples), and libpng's adaptive filter
 * choice plus deflate cost about 7 s of one core per map even at zlib
 * level 1 (docs/image-io.md).  The maps are noisy in their low bytes: every
 * filter and level leaves them at 85-88 % of their raw size, so the CPU
 * buys little.  This encoder lets the caller choose: level 0 stores the
 * rows (filter type None, deflate "stored" blocks: the cost is one copy,
 * an Adler-32 and a CRC-32), levels 1-9 use one fixed filter (Up, the
 * cheapest, within 1 % of Paeth on these maps) and zlib's deflate.
 *
 * The format (PNG specification, ISO/IEC 15948, W3C second edition):
 * the 8-byte signature; IHDR (width, height, bit depth, colour type 0/4/2/6
 * for 1/2/3/4 channels, compression 0, filter method 0, no interlace);
 * IDAT chunks whose concatenated data is one zlib stream of the filtered
 * scanlines, each scanline prefixed with its filter-type byte; IEND.  Every
 * chunk is length (4 bytes, big-endian), type, data, CRC-32 of type + data.
 * Samples are big-endian; the caller hands rows in that order already.
 *
 * Memory: one IDAT buffer (1 MiB), one batch of filtered rows (at most
 * BATCH_BYTES, at least one row), the previous row for Up, and zlib's
 * state (~256 KiB at the default memLevel).  The file is written with
 * plain write(2) calls of whole chunks.
 *
 * Invariants: rows_done <= height; once `failed` is set every call fails
 * with the same kind of error and nothing more is written.
 */
#include "png_write.h"

#include <errno.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <zlib.h>

#include "facture/alloc.h"
#include "facture/fs.h"

#define IDAT_MAX ((size_t) 1 << 20) /* bytes of zlib data per IDAT chunk */
#define BATCH_BYTES ((size_t) 1 << 20) /* filtered rows handed to deflate at once */
#define FILTER_NONE 0
#define FILTER_UP 2

struct fct_pngw
{
  int fd;
  char name[512];
  int width, height, channels, bits, level;
  size_t row_bytes; /* scanline bytes without the filter byte */
  int rows_done;
  int batch_rows;   /* rows per deflate call */
  bool failed, finished, z_ready;
  z_stream z;
  unsigned char *prev;  /* previous scanline (Up filter), row_bytes */
  unsigned char *batch; /* filtered rows, batch_rows * (row_bytes + 1) */
  unsigned char *chunk; /* 8 header bytes + IDAT_MAX data + 4 CRC bytes */
};

static void
put32 (unsigned char *p, uint32_t v)
{
  p[0] = (unsigned char) (v >> 24);
  p[1] = (unsigned char) (v >> 16);
  p[2] = (unsigned char) (v >> 8);
  p[3] = (unsigned char) v;
}

static int
write_all (fct_pngw_t *e, const unsigned char *p, size_t n, fct_err_t *err)
{
  if (fct_write_full (e->fd, p, n, -1, 0, e->name, err) != 0)
    {
      e->failed = true;
      return -1;
    }
  return 0;
}

/* Writes one chunk whose data already sits at buf + 8 (len bytes), with
 * room for the CRC after it. */
static int
emit (fct_pngw_t *e, unsigned char *buf, const char type[4], size_t len, fct_err_t *err)
{
  put32 (buf, (uint32_t) len);
  memcpy (buf + 4, type, 4);
  uLong crc = crc32 (0L, Z_NULL, 0);
  crc = crc32 (crc, buf + 4, (uInt) (len + 4));
  put32 (buf + 8 + len, (uint32_t) crc);
  return write_all (e, buf, len + 12, err);
}

/* Emits the IDAT data collected in e->chunk and resets the zlib output. */
static int
flush_idat (fct_pngw_t *e, fct_err_t *err)
{
  size_t len = IDAT_MAX - e->z.avail_out;
  if (len > 0 && emit (e, e->chunk, "IDAT", len, err) != 0)
    return -1;
  e->z.next_out = e->chunk + 8;
  e->z.avail_out = (uInt) IDAT_MAX;
  return 0;
}

/* Runs deflate over the whole input given, emitting full chunks. */
static int
pump (fct_pngw_t *e, int flush, fct_err_t *err)
{
  for (;;)
    {
      int zr = deflate (&e->z, flush);
      if (zr == Z_STREAM_ERROR)
        {
          e->failed = true;
          return fct_err_set (err, FCT_EINTERNAL, "%s: zlib deflate failed (%s)", e->name,
                              e->z.msg ? e->z.msg : "stream error");
        }
      if (e->z.avail_out == 0)
        {
          if (flush_idat (e, err) != 0)
            return -1;
          continue;
        }
      if (flush == Z_FINISH ? zr == Z_STREAM_END : e->z.avail_in == 0)
        return 0;
    }
}

int
fct_pngw_open (int fd, const char *name, int width, int height, int channels, int bits,
               int level, fct_pngw_t **enc, fct_err_t *err)
{
  if (!enc || !name)
    return fct_err_set (err, FCT_EINVAL, "png_write: NULL argument");
  *enc = NULL;
  if (width <= 0 || height <= 0 || width > FCT_MAX_DIM || height > FCT_MAX_DIM)
    return fct_err_set (err, FCT_ERANGE, "%s: cannot write %d x %d pixels as PNG (sides 1..%d)",
                        name, width, height, FCT_MAX_DIM);
  if (channels < 1 || channels > 4 || (bits != 8 && bits != 16) || level < 0 || level > 9)
    return fct_err_set (err, FCT_EINVAL,
                        "%s: PNG of %d channels, %d bits, zlib level %d: expected 1..4 channels, "
                        "8 or 16 bits, level 0..9",
                        name, channels, bits, level);
  fct_pngw_t *e = calloc (1, sizeof *e);
  if (!e)
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory for the PNG encoder", name);
  e->fd = fd;
  snprintf (e->name, sizeof e->name, "%s", name);
  e->width = width;
  e->height = height;
  e->channels = channels;
  e->bits = bits;
  e->level = level;
  /* width <= 65536, channels <= 4, 2 bytes: row_bytes <= 512 KiB */
  e->row_bytes = (size_t) width * (size_t) channels * (size_t) (bits / 8);
  size_t per_row = e->row_bytes + 1;
  e->batch_rows = (int) (BATCH_BYTES / per_row);
  if (e->batch_rows < 1)
    e->batch_rows = 1;
  if (e->batch_rows > height)
    e->batch_rows = height;
  e->prev = calloc (e->row_bytes, 1);
  e->batch = fct_alloc_array ((size_t) e->batch_rows, per_row, "PNG rows", err);
  e->chunk = malloc (IDAT_MAX + 12);
  if (!e->prev || !e->batch || !e->chunk)
    {
      fct_pngw_destroy (&e);
      return fct_err_set (err, FCT_ENOMEM, "%s: out of memory for the PNG encoder", name);
    }
  if (deflateInit2 (&e->z, level, Z_DEFLATED, 15, 8, Z_DEFAULT_STRATEGY) != Z_OK)
    {
      fct_pngw_destroy (&e);
      return fct_err_set (err, FCT_ENOMEM, "%s: zlib cannot start a stream", name);
    }
  e->z_ready = true;
  e->z.next_out = e->chunk + 8;
  e->z.avail_out = (uInt) IDAT_MAX;

  static const unsigned char sig[8] = { 0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n' };
  static const unsigned char ctype[5] = { 0, 0, 4, 2, 6 };
  unsigned char ihdr[8 + 13 + 4];
  put32 (ihdr + 8, (uint32_t) width);
  put32 (ihdr + 12, (uint32_t) height);
  ihdr[16] = (unsigned char) bits;
  ihdr[17] = ctype[channels];
  ihdr[18] = 0; /* deflate */
  ihdr[19] = 0; /* adaptive filtering method (per-row filter byte) */
  ihdr[20] = 0; /* no interlace */
  if (write_all (e, sig, sizeof sig, err) != 0 || emit (e, ihdr, "IHDR", 13, err) != 0)
    {
      fct_pngw_destroy (&e);
      return -1;
    }
  *enc = e;
  return 0;
}

int
fct_pngw_rows (fct_pngw_t *e, const unsigned char *rows, int n, fct_err_t *err)
{
  if (!e || (!rows && n > 0))
    return fct_err_set (err, FCT_EINVAL, "png_write: NULL argument");
  if (e->failed || e->finished)
    return fct_err_set (err, FCT_EINVAL, "%s: the PNG stream is %s", e->name,
                        e->failed ? "abandoned after an error" : "already finished");
  if (n < 0 || n > e->height - e->rows_done)
    {
      e->failed = true;
      return fct_err_set (err, FCT_EINVAL, "%s: %d more rows given after %d of %d", e->name, n,
                          e->rows_done, e->height);
    }
  const size_t rb = e->row_bytes, per_row = rb + 1;
  for (int r = 0; r < n;)
    {
      int m = n - r < e->batch_rows ? n - r : e->batch_rows;
      for (int i = 0; i < m; i++)
        {
          const unsigned char *src = rows + (size_t) (r + i) * rb;
          unsigned char *dst = e->batch + (size_t) i * per_row;
          if (e->level == 0)
            {
              dst[0] = FILTER_NONE;
              memcpy (dst + 1, src, rb);
            }
          else
            {
              /* Up: Raw(x) - Prior(x) mod 256; the row above the first is
               * zero (PNG spec 9.2).  The loop vectorises. */
              dst[0] = FILTER_UP;
              const unsigned char *up = e->prev;
              for (size_t x = 0; x < rb; x++)
                dst[1 + x] = (unsigned char) (src[x] - up[x]);
              memcpy (e->prev, src, rb);
            }
        }
      e->z.next_in = e->batch;
      e->z.avail_in = (uInt) ((size_t) m * per_row);
      if (pump (e, Z_NO_FLUSH, err) != 0)
        return -1;
      r += m;
      e->rows_done += m;
    }
  return 0;
}

int
fct_pngw_finish (fct_pngw_t *e, fct_err_t *err)
{
  if (!e)
    return fct_err_set (err, FCT_EINVAL, "png_write: NULL encoder");
  if (e->failed || e->finished)
    return fct_err_set (err, FCT_EINVAL, "%s: the PNG stream is %s", e->name,
                        e->failed ? "abandoned after an error" : "already finished");
  if (e->rows_done != e->height)
    {
      e->failed = true;
      return fct_err_set (err, FCT_EINVAL, "%s: finished after %d of %d rows", e->name,
                          e->rows_done, e->height);
    }
  e->z.next_in = NULL;
  e->z.avail_in = 0;
  if (pump (e, Z_FINISH, err) != 0 || flush_idat (e, err) != 0)
    return -1;
  unsigned char iend[12];
  if (emit (e, iend, "IEND", 0, err) != 0)
    return -1;
  e->finished = true;
  return 0;
}

void
fct_pngw_destroy (fct_pngw_t **enc_p)
{
  if (!enc_p || !*enc_p)
    return;
  fct_pngw_t *e = *enc_p;
  if (e->z_ready)
    deflateEnd (&e->z);
  free (e->prev);
  free (e->batch);
  free (e->chunk);
  free (e);
  *enc_p = NULL;
}
