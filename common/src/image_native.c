/* image_native.c: the image files Facture reads and writes itself, without
 * the OpenImageIO module (image_native.h; image_load.c tries it first).
 *
 * Why.  Loading the module costs every process ~0.46 s of CPU (OpenImageIO
 * and its ~260 libraries: relocations and static constructors, measured by
 * dlopen in a fresh process), serial at the start of `facture fit` and of
 * a worker's first tile, and ~100 MB of mappings.  A tile fit of JPEG
 * photographs needs none of it: the photographs are baseline JPEG, which
 * libjpeg decodes (the module's JPEG reader is libjpeg too), and its maps
 * are PNG, already Facture's own encoder (png_write.c), and uncompressed
 * scanline EXR, which OpenEXR's C library (OpenEXRCore, zlib its only
 * dependency) writes.  So those go here, and everything else (PNG, TIFF,
 * EXR and RAW reading, compressed or tiled EXR, TIFF and JPEG writing)
 * still goes to the module.  FCT_IMAGE_NATIVE=0 in the environment sends
 * everything to the module (A/B comparisons, tests).
 *
 * Reading: JPEG with 1 or 3 components (grey, YCbCr, RGB; not CMYK),
 * decoded by libjpeg with its defaults (integer IDCT, fancy upsampling),
 * which is what OpenImageIO's JPEG reader asks for: the codes are the same
 * (unit.image compares the two readers on the same files).  Rows stream in
 * increasing order; a row already passed restarts the decode from the top.
 * Every libjpeg warning is an error (a truncated file is only a warning to
 * libjpeg, which pads it with grey), and a reader that failed once stays
 * failed, with the module's messages.
 *
 * Writing: PNG (8/16-bit, 1-4 channels, any zlib level) and EXR scanline
 * files of 1, 3 or 4 half or float channels (Y; B G R; A B G R, as
 * OpenImageIO names them) with compression "none".  Values go through the
 * module's own conversions (image_conv.c), so a map is the same whichever
 * backend writes it (the EXR header differs only in attribute order).
 * Files are written as the module writes them: to "<path>.tmp", with the
 * kernel asked every 16 MiB to start writing back, then fsync, rename and
 * fsync of the folder; with fct_image_writer_set_scratch no write-back and
 * no syncs.  EXR output goes through a 1 MiB buffer of our own (OpenEXRCore
 * writes each scanline as a chunk of its own).
 *
 * Thread rules as image.h: one handle, one thread; no state outside the
 * handles (getenv is read at each open).
 */
#define _GNU_SOURCE /* sync_file_range */
#include "image_native.h"

#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <jpeglib.h>
#include <openexr.h>

#include "facture/alloc.h"
#include "facture/fs.h"
#include "image_conv.h"
#include "jpeg_err.h"
#include "png_write.h"

/* Rows per jpeg_read_scanlines batch and per conversion chunk. */
#define CHUNK_ROWS 32
/* Early write-back every this many bytes (as the module). */
#define SYNC_EVERY ((size_t)16 << 20)
/* The EXR output buffer. */
#define OBUF_BYTES ((size_t)1 << 20)

static bool
native_enabled (void)
{
  const char *e = getenv ("FCT_IMAGE_NATIVE");
  return !(e && e[0] == '0' && !e[1]);
}

/* ---------------------------------------------------------------- reader */

typedef struct
{
  char path[FCT_PATH_MAX];
  fct_image_info_t info;
  FILE *fp;
  struct jpeg_decompress_struct ci;
  fct_jpeg_err_t je;
  bool created;  /* ci holds a decompressor */
  bool started;  /* jpeg_start_decompress done */
  bool failed;   /* sticky: every later read returns fail */
  fct_err_t fail;
  unsigned char *rows; /* CHUNK_ROWS rows of codes, for picking channels */
} nreader_t;

static void
jpeg_end (nreader_t *r)
{
  if (r->created)
    jpeg_destroy_decompress (&r->ci); /* safe in any state, after a longjmp too */
  r->created = r->started = false;
}

/* Creates the decompressor over r->fp (from its start) and reads the
 * header.  1: not a JPEG for this backend (CMYK, 4 components); -1 with
 * libjpeg's message.  May longjmp back to its own setjmp only; after the
 * jump it reads nothing but its parameters. */
static int
jpeg_begin (nreader_t *r, fct_err_t *err)
{
  jpeg_end (r);
  rewind (r->fp);
  fct_jpeg_err_init (&r->je, &r->ci.err);
  jpeg_create_decompress (&r->ci);
  r->created = true;
  jpeg_stdio_src (&r->ci, r->fp);
  if (setjmp (r->je.jb))
    return fct_err_set (err, FCT_EFORMAT, "%s: not a readable image (%s)", r->path, r->je.msg);
  jpeg_read_header (&r->ci, TRUE);
  if (r->ci.jpeg_color_space == JCS_CMYK || r->ci.jpeg_color_space == JCS_YCCK
      || (r->ci.num_components != 1 && r->ci.num_components != 3))
    return FCT_NATIVE_NOT_MINE;
  r->ci.out_color_space = r->ci.num_components == 1 ? JCS_GRAYSCALE : JCS_RGB;
  jpeg_start_decompress (&r->ci);
  r->started = true;
  return 0;
}

static int
reader_open (const char *path, fct_image_reader_t **reader, fct_err_t *err)
{
  if (!path || !reader)
    return fct_err_set (err, FCT_EINVAL, "image_reader_open: NULL argument");
  *reader = NULL;
  if (!native_enabled ())
    return FCT_NATIVE_NOT_MINE;
  if (fct_conv_check_image_file (path, err) != 0)
    return -1;
  if (strlen (path) >= FCT_PATH_MAX)
    return fct_err_set (err, FCT_ERANGE, "%.64s...: path too long", path);
  nreader_t *r = calloc (1, sizeof *r);
  if (!r)
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory opening the image", path);
  snprintf (r->path, sizeof r->path, "%s", path);
  r->fp = fopen (path, "rb");
  if (!r->fp)
    {
      free (r);
      return fct_err_errno (err, errno, "%s: cannot open image", path);
    }
  /* JPEG's SOI marker and the next marker's first byte: anything else is
   * the module's. */
  unsigned char m[3];
  int rc = fread (m, 1, sizeof m, r->fp) == sizeof m && m[0] == 0xFF && m[1] == 0xD8
                   && m[2] == 0xFF
               ? jpeg_begin (r, err)
               : FCT_NATIVE_NOT_MINE;
  if (rc == 0
      && (r->ci.output_width > FCT_MAX_DIM || r->ci.output_height > FCT_MAX_DIM
          || r->ci.output_width < 1 || r->ci.output_height < 1))
    rc = fct_err_set (err, FCT_ERANGE,
                      "%s: %u x %u pixels is beyond the limit of %d per side; corrupt header "
                      "or an image that must be split first",
                      path, r->ci.output_width, r->ci.output_height, FCT_MAX_DIM);
  if (rc == 0 && r->ci.output_components != r->ci.num_components)
    rc = FCT_NATIVE_NOT_MINE;
  if (rc != 0)
    {
      jpeg_end (r);
      fclose (r->fp);
      free (r);
      return rc;
    }
  r->info.width = (int)r->ci.output_width;
  r->info.height = (int)r->ci.output_height;
  r->info.channels = r->ci.output_components;
  r->info.type = FCT_PIX_U8;
  r->info.is_raw = false;
  snprintf (r->info.format, sizeof r->info.format, "jpeg");
  fct_err_clear (&r->fail);
  *reader = (fct_image_reader_t *)r;
  return 0;
}

static const fct_image_info_t *
reader_info (const fct_image_reader_t *reader)
{
  return reader ? &((const nreader_t *)reader)->info : NULL;
}

/* Decodes the next n rows into dst (rows `stride` bytes apart).  After a
 * longjmp it reads only its parameters and r's fields. */
static int
jpeg_rows (nreader_t *r, int n, unsigned char *dst, size_t stride, fct_err_t *err)
{
  if (setjmp (r->je.jb))
    return fct_err_set (err, FCT_EFORMAT, "%s", r->je.msg);
  for (int i = 0; i < n;)
    {
      JSAMPROW rows[CHUNK_ROWS];
      int k = n - i < CHUNK_ROWS ? n - i : CHUNK_ROWS;
      for (int j = 0; j < k; j++)
        rows[j] = dst + (size_t)(i + j) * stride;
      JDIMENSION got = jpeg_read_scanlines (&r->ci, rows, (JDIMENSION)k);
      if (got == 0)
        return fct_err_set (err, FCT_EFORMAT, "no rows came out of the decoder");
      i += (int)got;
    }
  return 0;
}

/* How the file's channels feed `want` output channels (the module's rule):
 * the first `want` channels, or a grey image replicated. */
static int
channel_plan (const nreader_t *r, int want, bool *replicate, fct_err_t *err)
{
  int have = r->info.channels;
  if (want <= 0 || want > FCT_IMAGE_MAX_CHANNELS)
    return fct_err_set (err, FCT_EINVAL, "%s: %d channels asked for, expected 1..%d", r->path,
                        want, FCT_IMAGE_MAX_CHANNELS);
  *replicate = have == 1 && want > 1;
  if (want > have && !*replicate)
    return fct_err_set (err, FCT_EINVAL, "%s: %d channels asked for but the image has %d",
                        r->path, want, have);
  return 0;
}

/* Rows [y0, y1) as floats (outf) or codes (out8), one of them non-NULL. */
static int
read_rows (nreader_t *r, int y0, int y1, int want, float *outf, unsigned char *out8,
           fct_err_t *err)
{
  if (r->failed)
    {
      if (err && err->code == FCT_OK)
        *err = r->fail;
      return -1;
    }
  if (y0 < 0 || y1 > r->info.height || y0 >= y1)
    return fct_err_set (err, FCT_EINVAL, "%s: rows [%d, %d) asked for, the image has %d", r->path,
                        y0, y1, r->info.height);
  bool replicate = false;
  if (channel_plan (r, want, &replicate, err) != 0)
    return -1;
  const size_t w = (size_t)r->info.width, fch = (size_t)r->info.channels;
  const size_t row_bytes = w * fch;
  const bool direct = out8 && (size_t)want == fch;
  fct_err_t e2;
  fct_err_clear (&e2);
  int rc = 0;
  /* A row already passed: decode again from the top. */
  if (!r->started || (int)r->ci.output_scanline > y0)
    rc = jpeg_begin (r, &e2);
  const bool skip = rc == 0 && (int)r->ci.output_scanline < y0;
  if ((!direct || skip) && !r->rows
      && !(r->rows = fct_alloc_array ((size_t)CHUNK_ROWS * row_bytes, 1, "image rows", err)))
    return -1;
  while (rc == 0 && (int)r->ci.output_scanline < y0) /* rows skipped */
    {
      int k = y0 - (int)r->ci.output_scanline;
      rc = jpeg_rows (r, k < CHUNK_ROWS ? k : CHUNK_ROWS, r->rows, row_bytes, &e2);
    }
  /* k / 255.0f exactly, as the module (fct_srgb_to_linear_n recognises
   * these values as 8-bit codes); a product with 1 / 255 differs in the
   * last bit for some codes. */
  float u8f[256];
  for (int k = 0; k < 256; k++)
    u8f[k] = (float)k / 255.0f;
  for (int y = y0; rc == 0 && y < y1;)
    {
      int n = y1 - y < CHUNK_ROWS ? y1 - y : CHUNK_ROWS;
      if (direct)
        {
          rc = jpeg_rows (r, n, out8 + (size_t)(y - y0) * row_bytes, row_bytes, &e2);
          y += n;
          continue;
        }
      rc = jpeg_rows (r, n, r->rows, row_bytes, &e2);
      if (rc != 0)
        break;
      const size_t npix = (size_t)n * w;
      const unsigned char *s = r->rows;
      if (out8)
        {
          unsigned char *d = out8 + (size_t)(y - y0) * w * (size_t)want;
          for (size_t p = 0; p < npix; p++)
            for (int c = 0; c < want; c++)
              d[p * (size_t)want + (size_t)c] = s[p * fch + (replicate ? 0 : (size_t)c)];
        }
      else
        {
          float *d = outf + (size_t)(y - y0) * w * (size_t)want;
          if ((size_t)want == fch)
            for (size_t i = 0; i < npix * fch; i++)
              d[i] = u8f[s[i]];
          else
            for (size_t p = 0; p < npix; p++)
              for (int c = 0; c < want; c++)
                d[p * (size_t)want + (size_t)c] = u8f[s[p * fch + (replicate ? 0 : (size_t)c)]];
        }
      y += n;
    }
  if (rc == 0)
    return 0;
  /* The decoder's failure: sticky, in the module's words. */
  r->failed = true;
  fct_err_clear (&r->fail);
  fct_err_set (&r->fail, FCT_EFORMAT,
               "%s: cannot decode rows %d..%d (%s); the file is truncated or corrupt, re-copy it",
               r->path, y0, y1 - 1, e2.msg);
  jpeg_end (r);
  if (err && err->code == FCT_OK)
    *err = r->fail;
  return -1;
}

static int
reader_read_rows (fct_image_reader_t *reader, int y0, int y1, int channels, float *out,
                  fct_err_t *err)
{
  if (!reader || !out)
    return fct_err_set (err, FCT_EINVAL, "image_reader_read_rows: NULL argument");
  return read_rows ((nreader_t *)reader, y0, y1, channels, out, NULL, err);
}

static int
reader_read_rows_u8 (fct_image_reader_t *reader, int y0, int y1, int channels,
                     unsigned char *out, fct_err_t *err)
{
  if (!reader || !out)
    return fct_err_set (err, FCT_EINVAL, "image_reader_read_rows_u8: NULL argument");
  return read_rows ((nreader_t *)reader, y0, y1, channels, NULL, out, err);
}

static void
reader_destroy (fct_image_reader_t **reader_p)
{
  if (!reader_p || !*reader_p)
    return;
  nreader_t *r = (nreader_t *)*reader_p;
  jpeg_end (r);
  if (r->fp)
    fclose (r->fp);
  free (r->rows);
  free (r);
  *reader_p = NULL;
}

/* ---------------------------------------------------------------- writer */

typedef enum
{
  W_PNG,
  W_EXR
} wkind_t;

typedef struct
{
  wkind_t kind;
  char path[FCT_PATH_MAX], tmp[FCT_PATH_MAX];
  bool tmp_made; /* tmp exists and is ours to remove */
  int width, height, channels;
  fct_pixtype_t type;
  int next_y;
  bool failed, no_sync, f16c;
  int fd;
  size_t unsynced; /* bytes since the last write-back kick */
  size_t row_bytes; /* one row in the file's type */
  float *srgb;      /* fct_image_writer_set_srgb's table, NULL if not asked */
  size_t srgb_len;
  unsigned char *scratch; /* one row in the file's layout (EXR) or CHUNK_ROWS rows (PNG) */
  fct_pngw_t *png;
  exr_context_t exr;
  bool exr_header; /* exr_write_header done */
  unsigned char *obuf; /* EXR output buffer: olen bytes for file offset ooff */
  size_t olen;
  uint64_t ooff;
  bool werr;       /* a write failed: wfail says why */
  fct_err_t wfail;
  char emsg[256]; /* OpenEXRCore's last message */
} nwriter_t;

static void
kick_writeback (nwriter_t *w, size_t bytes)
{
  w->unsynced += bytes;
  if (w->no_sync || w->unsynced < SYNC_EVERY)
    return;
  w->unsynced = 0;
  (void)sync_file_range (w->fd, 0, 0, SYNC_FILE_RANGE_WRITE);
}

/* Writes n bytes at off; a failure is kept in w->wfail (w->werr set). */
static int
out_write (nwriter_t *w, const void *buf, size_t n, uint64_t off)
{
  if (fct_write_full (w->fd, buf, n, (long long)off, 0, w->tmp, &w->wfail) != 0)
    {
      w->werr = true;
      return -1;
    }
  kick_writeback (w, n);
  return 0;
}

static int
obuf_flush (nwriter_t *w)
{
  if (w->olen == 0)
    return 0;
  int rc = out_write (w, w->obuf, w->olen, w->ooff);
  w->ooff += w->olen;
  w->olen = 0;
  return rc;
}

/* OpenEXRCore's output: appended to the buffer while it runs on, else
 * written where it goes (the chunk table at the end goes back to the
 * start). */
static int64_t
exr_out (exr_const_context_t ctx, void *user, const void *buf, uint64_t sz, uint64_t off,
         exr_stream_error_func_ptr_t error_cb)
{
  (void)ctx;
  (void)error_cb;
  nwriter_t *w = user;
  if (w->werr)
    return -1;
  if (off == w->ooff + w->olen && w->olen + sz <= OBUF_BYTES)
    {
      memcpy (w->obuf + w->olen, buf, (size_t)sz);
      w->olen += (size_t)sz;
      return (int64_t)sz;
    }
  if (obuf_flush (w) != 0)
    return -1;
  if (sz >= OBUF_BYTES)
    {
      if (out_write (w, buf, (size_t)sz, off) != 0)
        return -1;
      w->ooff = off + sz;
      return (int64_t)sz;
    }
  w->ooff = off;
  memcpy (w->obuf, buf, (size_t)sz);
  w->olen = (size_t)sz;
  return (int64_t)sz;
}

static void
exr_message (exr_const_context_t ctx, exr_result_t code, const char *msg)
{
  nwriter_t *w = NULL;
  if (exr_get_user_data (ctx, (void **)&w) == EXR_ERR_SUCCESS && w)
    snprintf (w->emsg, sizeof w->emsg, "%s (%s)", msg ? msg : "?", exr_get_default_error_message (code));
}

/* The EXR failure `rc` of step `what`, in words. */
static int
exr_fail (nwriter_t *w, exr_result_t rc, const char *what, fct_err_t *err)
{
  w->failed = true;
  if (w->werr) /* the system's reason, naming the file */
    {
      if (err)
        *err = w->wfail;
      return -1;
    }
  return fct_err_set (err, FCT_EIO, "%s: cannot write the image (%s: %s)", w->tmp, what,
                      w->emsg[0] ? w->emsg : exr_get_default_error_message (rc));
}

/* Whether this backend writes the file; the module does the rest and
 * keeps its messages for bad requests. */
static bool
mine (const char *path, int channels, const fct_image_write_opts_t *o, int tile, wkind_t *kind)
{
  const char *e = fct_path_ext (path);
  if (tile != 0 || !native_enabled ())
    return false;
  if (!strcasecmp (e, "png"))
    {
      *kind = W_PNG;
      const char *c = o->compression;
      return (o->type == FCT_PIX_U8 || o->type == FCT_PIX_U16) && channels >= 1 && channels <= 4
             && (!c || (c[0] >= '0' && c[0] <= '9' && !c[1]));
    }
  if (!strcasecmp (e, "exr"))
    {
      *kind = W_EXR;
      return (o->type == FCT_PIX_F16 || o->type == FCT_PIX_F32)
             && (channels == 1 || channels == 3 || channels == 4) && o->compression
             && !strcmp (o->compression, "none");
    }
  return false;
}

static int
exr_start (nwriter_t *w, fct_err_t *err)
{
  if (!(w->obuf = malloc (OBUF_BYTES)))
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory", w->path);
  exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
  init.user_data = w;
  init.write_fn = exr_out;
  init.error_handler_fn = exr_message;
  exr_result_t rc = exr_start_write (&w->exr, w->tmp, EXR_WRITE_FILE_DIRECTLY, &init);
  if (rc != EXR_ERR_SUCCESS)
    {
      w->exr = NULL;
      return exr_fail (w, rc, "start", err);
    }
  int part = 0;
  if ((rc = exr_add_part (w->exr, "", EXR_STORAGE_SCANLINE, &part)) != EXR_ERR_SUCCESS)
    return exr_fail (w, rc, "part", err);
  if ((rc = exr_initialize_required_attr_simple (w->exr, part, w->width, w->height,
                                                 EXR_COMPRESSION_NONE))
      != EXR_ERR_SUCCESS)
    return exr_fail (w, rc, "header", err);
  /* Channels in the file's (alphabetical) order. */
  static const char *const names[5][4] = { { NULL }, { "Y" }, { NULL }, { "B", "G", "R" },
                                           { "A", "B", "G", "R" } };
  exr_pixel_type_t pt = w->type == FCT_PIX_F16 ? EXR_PIXEL_HALF : EXR_PIXEL_FLOAT;
  for (int c = 0; c < w->channels; c++)
    if (exr_add_channel (w->exr, part, names[w->channels][c], pt, EXR_PERCEPTUALLY_LOGARITHMIC, 1, 1)
        != EXR_ERR_SUCCESS)
      return exr_fail (w, EXR_ERR_INVALID_ARGUMENT, "channels", err);
  /* The capture date, as OpenImageIO stores its DateTime. */
  time_t now = time (NULL);
  struct tm tm;
  char date[32];
  if (localtime_r (&now, &tm) && strftime (date, sizeof date, "%Y:%m:%d %H:%M:%S", &tm) > 0)
    (void)exr_attr_set_string (w->exr, part, "capDate", date);
  if ((rc = exr_write_header (w->exr)) != EXR_ERR_SUCCESS)
    return exr_fail (w, rc, "header", err);
  w->exr_header = true;
  return 0;
}

static int
writer_open_tiled (const char *path, int width, int height, int channels,
                   const fct_image_write_opts_t *opts, int tile, fct_image_writer_t **writer,
                   fct_err_t *err)
{
  if (!path || !writer)
    return fct_err_set (err, FCT_EINVAL, "image_writer_open: NULL argument");
  *writer = NULL;
  fct_image_write_opts_t o = { FCT_PIX_F32, 0, NULL };
  if (opts)
    o = *opts;
  wkind_t kind;
  if (!mine (path, channels, &o, tile, &kind))
    return FCT_NATIVE_NOT_MINE;
  if (width <= 0 || height <= 0 || width > FCT_MAX_DIM || height > FCT_MAX_DIM)
    return fct_err_set (err, FCT_ERANGE, "%s: cannot write %d x %d pixels (sides 1..%d)", path,
                        width, height, FCT_MAX_DIM);
  nwriter_t *w = calloc (1, sizeof *w);
  if (!w)
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory opening the image", path);
  w->fd = -1;
  w->kind = kind;
  if (snprintf (w->path, sizeof w->path, "%s", path) >= (int)sizeof w->path
      || snprintf (w->tmp, sizeof w->tmp, "%s.tmp", path) >= (int)sizeof w->tmp)
    {
      free (w);
      return fct_err_set (err, FCT_ERANGE, "%.64s...: path too long", path);
    }
  w->width = width;
  w->height = height;
  w->channels = channels;
  w->type = o.type;
  size_t esize = o.type == FCT_PIX_U8 ? 1 : o.type == FCT_PIX_F32 ? 4 : 2;
  w->row_bytes = (size_t)width * (size_t)channels * esize;
  w->f16c = o.type == FCT_PIX_F16 && fct_conv_have_f16c ();
  size_t scratch_rows = kind == W_PNG ? CHUNK_ROWS : 1;
  fct_image_writer_t *h = (fct_image_writer_t *)w;
  if (!(w->scratch = fct_alloc_array (scratch_rows, w->row_bytes, "image rows", err)))
    {
      free (w);
      return -1;
    }
  w->fd = open (w->tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (w->fd < 0)
    {
      int e = errno;
      free (w->scratch);
      free (w);
      return fct_err_errno (err, e, "%s: cannot create the image", path);
    }
  w->tmp_made = true;
  int rc;
  if (kind == W_PNG)
    rc = fct_pngw_open (w->fd, w->tmp, width, height, channels, o.type == FCT_PIX_U8 ? 8 : 16,
                        o.compression ? o.compression[0] - '0' : 3, &w->png, err);
  else
    rc = exr_start (w, err);
  if (rc != 0)
    {
      fct_image_native_ops ()->writer_destroy (&h);
      return -1;
    }
  *writer = h;
  return 0;
}

static int
writer_open (const char *path, int width, int height, int channels,
             const fct_image_write_opts_t *opts, fct_image_writer_t **writer, fct_err_t *err)
{
  return writer_open_tiled (path, width, height, channels, opts, 0, writer, err);
}

static int
writer_set_srgb (fct_image_writer_t *writer, fct_err_t *err)
{
  nwriter_t *w = (nwriter_t *)writer;
  if (!w)
    return fct_err_set (err, FCT_EINVAL, "image_writer_set_srgb: NULL writer");
  if (w->type != FCT_PIX_U8 && w->type != FCT_PIX_U16)
    return fct_err_set (err, FCT_EINVAL,
                        "%s: sRGB encoding is for 8- and 16-bit outputs; float files stay "
                        "linear",
                        w->path);
  if (w->next_y != 0)
    return fct_err_set (err, FCT_EINVAL, "%s: sRGB encoding asked for after the first rows",
                        w->path);
  if (!w->srgb && fct_conv_srgb_table (&w->srgb, &w->srgb_len, err) != 0)
    {
      fct_err_prefix (err, "%s", w->path);
      return -1;
    }
  return 0;
}

static int
writer_set_scratch (fct_image_writer_t *writer, fct_err_t *err)
{
  nwriter_t *w = (nwriter_t *)writer;
  if (!w)
    return fct_err_set (err, FCT_EINVAL, "image_writer_set_scratch: NULL writer");
  if (w->next_y != 0)
    return fct_err_set (err, FCT_EINVAL, "%s: scratch asked for after the first rows", w->path);
  w->no_sync = true;
  return 0;
}

/* PNG rows [y, y + n) from src: big-endian 16-bit or 8-bit codes. */
static int
png_rows (nwriter_t *w, const float *src, int n, fct_err_t *err)
{
  const size_t nv = (size_t)n * (size_t)w->width * (size_t)w->channels;
  const float *t = w->srgb;
  unsigned char *d = w->scratch;
  if (w->type == FCT_PIX_U16)
    {
      if (t)
        for (size_t i = 0; i < nv; i++)
          {
            unsigned v = fct_conv_code (fct_conv_srgb (t, fct_conv_clamp01 (src[i])) * 65535.0f);
            d[2 * i] = (unsigned char)(v >> 8);
            d[2 * i + 1] = (unsigned char)v;
          }
      else
        for (size_t i = 0; i < nv; i++) /* vectorised */
          {
            unsigned v = fct_conv_code (fct_conv_clamp01 (src[i]) * 65535.0f);
            d[2 * i] = (unsigned char)(v >> 8);
            d[2 * i + 1] = (unsigned char)v;
          }
    }
  else
    for (size_t i = 0; i < nv; i++)
      {
        float f = fct_conv_clamp01 (src[i]);
        d[i] = (unsigned char)fct_conv_code ((t ? fct_conv_srgb (t, f) : f) * 255.0f);
      }
  if (fct_pngw_rows (w->png, d, n, err) != 0)
    return -1;
  kick_writeback (w, (size_t)n * w->row_bytes);
  return 0;
}

/* One EXR scanline from interleaved floats: each channel's values in the
 * file's channel order (R G B A interleaved -> B G R or A B G R planes). */
static int
exr_row (nwriter_t *w, int y, const float *src, fct_err_t *err)
{
  static const int order[5][4] = { { 0 }, { 0 }, { 0 }, { 2, 1, 0 }, { 3, 2, 1, 0 } };
  const size_t W = (size_t)w->width, C = (size_t)w->channels;
  float plane[1024];
  unsigned char *d = w->scratch;
  for (size_t k = 0; k < C; k++)
    {
      const size_t c = (size_t)order[C][k];
      for (size_t x0 = 0; x0 < W; x0 += 1024)
        {
          size_t m = W - x0 < 1024 ? W - x0 : 1024;
          for (size_t x = 0; x < m; x++)
            plane[x] = src[(x0 + x) * C + c];
          if (w->type == FCT_PIX_F16)
            fct_conv_half (w->f16c, plane, (uint16_t *)(void *)(d + 2 * (k * W + x0)), m);
          else
            memcpy (d + 4 * (k * W + x0), plane, m * sizeof (float));
        }
    }
  exr_result_t rc = exr_write_scanline_chunk (w->exr, 0, y, d, w->row_bytes);
  return rc == EXR_ERR_SUCCESS ? 0 : exr_fail (w, rc, "rows", err);
}

static int
writer_write_rows (fct_image_writer_t *writer, int y0, int y1, const float *rows, fct_err_t *err)
{
  nwriter_t *w = (nwriter_t *)writer;
  if (!w || !rows)
    return fct_err_set (err, FCT_EINVAL, "image_writer_write_rows: NULL argument");
  if (w->failed)
    return fct_err_set (err, FCT_EINVAL, "%s: an earlier write failed; the file is abandoned",
                        w->path);
  if (y0 != w->next_y || y1 <= y0 || y1 > w->height)
    return fct_err_set (err, FCT_EINVAL,
                        "%s: rows [%d, %d) written, expected rows from %d (height %d)", w->path, y0,
                        y1, w->next_y, w->height);
  const size_t row_vals = (size_t)w->width * (size_t)w->channels;
  for (int y = y0; y < y1;)
    {
      const float *src = rows + (size_t)(y - y0) * row_vals;
      int n = w->kind == W_PNG ? (y1 - y < CHUNK_ROWS ? y1 - y : CHUNK_ROWS) : 1;
      int rc = w->kind == W_PNG ? png_rows (w, src, n, err) : exr_row (w, y, src, err);
      if (rc != 0)
        {
          w->failed = true;
          return -1;
        }
      y += n;
    }
  w->next_y = y1;
  return 0;
}

static void
writer_destroy (fct_image_writer_t **writer_p)
{
  if (!writer_p || !*writer_p)
    return;
  nwriter_t *w = (nwriter_t *)*writer_p;
  fct_pngw_destroy (&w->png);
  if (w->exr)
    exr_finish (&w->exr);
  if (w->fd >= 0)
    close (w->fd);
  if (w->tmp_made)
    unlink (w->tmp);
  free (w->obuf);
  free (w->scratch);
  free (w->srgb);
  free (w);
  *writer_p = NULL;
}

static int
writer_finish (nwriter_t *w, fct_err_t *err)
{
  if (w->failed)
    return fct_err_set (err, FCT_EINVAL, "%s: an earlier write failed; nothing was written",
                        w->path);
  if (w->next_y != w->height)
    return fct_err_set (err, FCT_EINVAL,
                        "%s: closed after %d of %d rows; the image is incomplete and was not "
                        "written",
                        w->path, w->next_y, w->height);
  if (w->kind == W_PNG)
    {
      if (fct_pngw_finish (w->png, err) != 0)
        return -1;
    }
  else
    {
      exr_result_t rc = exr_finish (&w->exr); /* writes the chunk table */
      w->exr = NULL;
      if (rc != EXR_ERR_SUCCESS || w->werr)
        return exr_fail (w, rc, "chunk table", err);
      if (obuf_flush (w) != 0)
        return exr_fail (w, EXR_ERR_WRITE_IO, "flush", err);
    }
  int fd = w->fd;
  w->fd = -1;
  if (!w->no_sync && fsync (fd) != 0)
    {
      int e = errno;
      close (fd);
      return fct_err_errno (err, e, "%s: fsync failed", w->tmp);
    }
  if (close (fd) != 0)
    return fct_err_errno (err, errno, "%s: cannot finish the image", w->tmp);
  if (rename (w->tmp, w->path) != 0)
    return fct_err_errno (err, errno, "%s: cannot rename %s into place", w->path, w->tmp);
  w->tmp_made = false;
  if (!w->no_sync)
    fct_fsync_parent (w->path);
  return 0;
}

static int
writer_close (fct_image_writer_t **writer_p, fct_err_t *err)
{
  if (!writer_p || !*writer_p)
    return fct_err_set (err, FCT_EINVAL, "image_writer_close: NULL writer");
  int rc = writer_finish ((nwriter_t *)*writer_p, err);
  writer_destroy (writer_p);
  return rc;
}

const fct_image_ops_t *
fct_image_native_ops (void)
{
  static const fct_image_ops_t ops = {
    .abi = FCT_IMAGE_MODULE_ABI,
    .size = sizeof (fct_image_ops_t),
    .reader_open = reader_open,
    .reader_info = reader_info,
    .reader_read_rows = reader_read_rows,
    .reader_destroy = reader_destroy,
    .writer_open = writer_open,
    .writer_open_tiled = writer_open_tiled,
    .writer_write_rows = writer_write_rows,
    .writer_close = writer_close,
    .writer_destroy = writer_destroy,
    .writer_set_srgb = writer_set_srgb,
    .writer_set_scratch = writer_set_scratch,
    .reader_read_rows_u8 = reader_read_rows_u8,
  };
  return &ops;
}
