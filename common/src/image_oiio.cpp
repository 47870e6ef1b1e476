/* image_oiio.cpp: the one adapter between Facture and OpenImageIO 2.4
 * (facture/image.h).  The only C++ in libfacture-common; no C++ type or
 * exception crosses the extern "C" boundary: every entry point catches
 * std::bad_alloc (FCT_ENOMEM) and anything else (FCT_EINTERNAL).
 * It is built as the module lib/facture/libfct_image_oiio.so, which
 * image_load.c loads on the first image call (image_module.h), so that
 * only processes that touch images pay for OpenImageIO's libraries.
 *
 * Reading streams.  A reader keeps one ImageInput open and asks it for
 * rows with read_scanlines in increasing y.  OIIO 2.4's JPEG reader decodes
 * scanline by scanline through libjpeg (jpeg_read_scanlines) and only
 * restarts from the top when asked for a row it has already passed; the PNG
 * reader does the same for non-interlaced files (interlaced PNG is decoded
 * whole by libpng, unavoidably); TIFF decodes one strip at a time; EXR
 * reads scanline blocks.  Tiled TIFF and EXR cannot be read by scanline:
 * for them we read one band of tiles (tile height x full width) with
 * read_tiles and serve rows from it.  unit.image measures this: peak RSS
 * while strip-reading a large JPEG stays far below the decoded image size.
 * Camera RAW (LibRaw) is decoded whole by LibRaw on the first read; that is
 * LibRaw's design, and a RAW frame (~24 Mpx) is the exception we accept.
 * Internally rows go through a scratch buffer of at most CHUNK_ROWS rows
 * (or one tile band) in the file's own type, so memory is bounded by the
 * strip or band, never by the image.  OIIO is always asked for native data
 * (TypeDesc::UNKNOWN) and all channels: any other request makes OIIO 2.4
 * allocate a ~64 MB staging buffer per call (see read_rows).
 *
 * Normalisation is done here, not by OIIO: an 8-bit code k becomes exactly
 * (float) k / 255.0f and a 16-bit code k / 65535.0f, so that
 * fct_srgb_to_linear_n recognises 8-bit codes and takes its exact table path.
 * Half and float data are asked of OIIO as float and pass through.
 * fct_image_reader_read_rows_u8 hands 8-bit files over as their codes:
 * with all the file's channels OIIO decodes straight into the caller's
 * buffer (no scratch, no float step), which is how a JPEG stack is read.
 *
 * Truncated files: libjpeg treats a missing tail as a *warning* ("Premature
 * end of JPEG file") and fills the rest with grey; OIIO 2.4 records that
 * warning in the ImageInput's error queue but read_scanlines still returns
 * true.  We therefore check has_error() after every read and turn any
 * message into FCT_EFORMAT; a reader that failed once stays failed, so a
 * caller can never read on into grey rows.  PNG, TIFF and EXR truncation
 * make read_scanlines fail outright.
 *
 * Threads: OIIO is told once, process-wide, to use one thread of its own
 * ("threads" = 1) and no OpenEXR thread pool ("exr_threads" = -1, which
 * OIIO maps to Imf::setGlobalThreadCount (0)): Facture parallelises over
 * images and strips with its own pool (facture/pool.h), and nested pools
 * only oversubscribe the cores.  The decision is made in oiio_setup(),
 * called through std::call_once by every entry point.  This is OIIO's
 * global state, set to one constant value; we hold no mutable globals.
 *
 * Alpha: OIIO associates (premultiplies) alpha on read and divides it out
 * on write unless told "oiio:UnassociatedAlpha" = 1; we always say so,
 * so channel values are the file's values.
 *
 * Writing goes to "<path>.tmp" with the plugin chosen from <path>'s
 * extension, then fsync, rename, fsync of the directory: a reader never
 * sees a partial file under the final name.  PNG is the exception to
 * "through OIIO": it goes through our own streaming encoder on zlib
 * (png_write.c), because libpng's adaptive filtering made a 16-bit map
 * cost seconds of CPU for a few percent of size (docs/image-io.md).
 * Conversions before a write are ours and cheap: integer codes by a
 * vectorisable round-to-even, sRGB by a table (fct_image_writer_set_srgb),
 * half floats by F16C when the CPU has it (else OIIO's converter; the same
 * nearest-even rule).  Every 16 MiB written, the kernel is asked to start
 * writing the file back (kick_writeback), so that the fsync at close does
 * not meet a whole tile's maps at once.  Integer outputs are clamped to
 * [0, 1] and rounded to nearest here (NaN -> 0) so that the result does not
 * depend on OIIO's conversion rules.
 */
#include "facture/image.h"

#include <OpenImageIO/imageio.h>

#include <fcntl.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstdint>
#include <cstring>
#include <memory>
#include <mutex>
#include <new>
#include <string>
#include <vector>

#include "facture/alloc.h"
#include "facture/color.h"
#include "facture/cpu.h"
#include "facture/fs.h"
#include "image_conv.h"
#include "png_write.h"

namespace
{

/* Rows per internal read_scanlines call: large enough to amortise the call,
 * small enough that the scratch buffer stays a few MB for a 8k-wide image. */
constexpr int CHUNK_ROWS = 32;
/* More channels than this in an image file is a corrupt header. */
constexpr int MAX_CHANNELS = 64;

constexpr std::array<float, 256>
make_u8_table ()
{
  std::array<float, 256> t{};
  for (int k = 0; k < 256; k++)
    t[k] = (float)k / 255.0f;
  return t;
}
constexpr std::array<float, 256> U8_TO_FLOAT = make_u8_table ();

std::once_flag oiio_once;

void
oiio_setup ()
{
  OIIO::attribute ("threads", 1);
  OIIO::attribute ("exr_threads", -1);
}

void
setup ()
{
  std::call_once (oiio_once, oiio_setup);
}

/* OIIO messages may hold several lines; flatten them for one-line errors. */
std::string
flatten (std::string s)
{
  while (!s.empty () && (s.back () == '\n' || s.back () == ' '))
    s.pop_back ();
  for (size_t i = 0; i < s.size (); i++)
    if (s[i] == '\n')
      s.replace (i, 1, "; ");
  if (s.empty ())
    s = "no detail given by the decoder";
  return s;
}

fct_pixtype_t
pixtype_of (OIIO::TypeDesc t)
{
  if (t == OIIO::TypeDesc::UINT8)
    return FCT_PIX_U8;
  if (t == OIIO::TypeDesc::UINT16)
    return FCT_PIX_U16;
  if (t == OIIO::TypeDesc::HALF)
    return FCT_PIX_F16;
  return FCT_PIX_F32; /* float, double and other integer widths read as float */
}

const char *
pixtype_name (fct_pixtype_t t)
{
  switch (t)
    {
    case FCT_PIX_U8: return "8-bit";
    case FCT_PIX_U16: return "16-bit";
    case FCT_PIX_F16: return "half float";
    case FCT_PIX_F32: return "float";
    }
  return "unknown";
}

} // namespace

/* ---------------------------------------------------------------- reader */

struct fct_image_reader
{
  std::unique_ptr<OIIO::ImageInput> in;
  std::string path;
  fct_image_info_t info{};
  int y_origin = 0; /* the data window's first row (EXR) */
  int alpha = -1;   /* alpha channel index, -1 if none */
  /* What read_scanlines is asked for: the file's own type and all its
   * channels whenever possible (see read_rows for why). */
  OIIO::TypeDesc scratch_type = OIIO::TypeDesc::FLOAT;
  bool per_channel = false;           /* channels of different types: read as float */
  std::vector<unsigned char> scratch; /* CHUNK_ROWS rows (or one tile band) as read */
  std::vector<float> fscratch;        /* the same rows converted to float */
  int x_origin = 0, z_origin = 0;
  int tile_h = 0;   /* tile height of a tiled file, 0 for scanline files */
  int band_y0 = -1; /* first row of the tile band held in scratch, -1: none */
  bool failed = false;
  fct_err_t fail{}; /* the sticky error of a failed reader */
};

static int
reader_open (const char *path, fct_image_reader_t **reader, fct_err_t *err)
{
  setup ();
  if (fct_conv_check_image_file (path, err) != 0)
    return -1;

  OIIO::ImageSpec config;
  config.attribute ("oiio:UnassociatedAlpha", 1);
  config.attribute ("raw:ColorSpace", "linear"); /* linear transfer, sRGB primaries */
  config.attribute ("raw:auto_bright", 0);
  config.attribute ("raw:use_camera_wb", 1);
  auto in = OIIO::ImageInput::open (path, &config);
  if (!in)
    {
      std::string m = flatten (OIIO::geterror ());
      return fct_err_set (err, FCT_EFORMAT, "%s: not a readable image (%s)", path, m.c_str ());
    }
  const OIIO::ImageSpec &s = in->spec ();
  if (s.width <= 0 || s.height <= 0 || s.nchannels <= 0)
    return fct_err_set (err, FCT_EFORMAT, "%s: header gives an empty image (%d x %d, %d channels)",
                        path, s.width, s.height, s.nchannels);
  if (s.width > FCT_MAX_DIM || s.height > FCT_MAX_DIM)
    return fct_err_set (err, FCT_ERANGE,
                        "%s: %d x %d pixels is beyond the limit of %d per side; corrupt header "
                        "or an image that must be split first",
                        path, s.width, s.height, FCT_MAX_DIM);
  if (s.nchannels > MAX_CHANNELS)
    return fct_err_set (err, FCT_ERANGE, "%s: %d channels, at most %d accepted", path, s.nchannels,
                        MAX_CHANNELS);
  if (s.depth > 1 || s.deep)
    return fct_err_set (err, FCT_EFORMAT, "%s: volume or deep image, expected a flat 2D image",
                        path);

  auto *r = new fct_image_reader ();
  std::unique_ptr<fct_image_reader> guard (r);
  r->path = path;
  r->info.width = s.width;
  r->info.height = s.height;
  r->info.channels = s.nchannels;
  r->info.type = pixtype_of (s.format);
  std::string fmt = in->format_name ();
  r->info.is_raw = fmt == "raw";
  snprintf (r->info.format, sizeof r->info.format, "%s", fmt.c_str ());
  r->y_origin = s.y;
  r->x_origin = s.x;
  r->z_origin = s.z;
  r->tile_h = s.tile_width > 0 ? std::max (1, s.tile_height) : 0;
  r->alpha = s.alpha_channel;
  /* Mixed per-channel types (some EXRs): OIIO converts to float, through
   * its large staging buffer; rare enough to accept. */
  r->per_channel = !s.channelformats.empty ();
  r->scratch_type = r->per_channel ? OIIO::TypeDesc::FLOAT : s.format;
  r->in = std::move (in);
  fct_err_clear (&r->fail);
  *reader = guard.release ();
  return 0;
}

extern "C" int
fct_image_reader_open (const char *path, fct_image_reader_t **reader, fct_err_t *err)
{
  if (!path || !reader)
    return fct_err_set (err, FCT_EINVAL, "image_reader_open: NULL argument");
  *reader = NULL;
  try
    {
      return reader_open (path, reader, err);
    }
  catch (const std::bad_alloc &)
    {
      return fct_err_set (err, FCT_ENOMEM, "%s: out of memory opening the image", path);
    }
  catch (const std::exception &e)
    {
      return fct_err_set (err, FCT_EINTERNAL, "%s: unexpected error opening the image: %s", path,
                          e.what ());
    }
  catch (...)
    {
      return fct_err_set (err, FCT_EINTERNAL, "%s: unexpected error opening the image", path);
    }
}

extern "C" const fct_image_info_t *
fct_image_reader_info (const fct_image_reader_t *reader)
{
  return reader ? &reader->info : NULL;
}

/* How the file's channels feed the `want` output channels: read `nread`
 * file channels [0, nread) and, if `replicate`, copy channel 0 into all. */
static int
channel_plan (const fct_image_reader_t *r, int want, int *nread, bool *replicate, fct_err_t *err)
{
  int have = r->info.channels;
  /* A grey image, or grey + alpha, feeds any number of channels. */
  bool grey = have == 1 || (have == 2 && r->alpha == 1);
  if (want <= 0 || want > MAX_CHANNELS)
    return fct_err_set (err, FCT_EINVAL, "%s: %d channels asked for, expected 1..%d",
                        r->path.c_str (), want, MAX_CHANNELS);
  if (want == 1 || (want <= have && !(grey && want > 1)))
    {
      *nread = want;
      *replicate = false;
      return 0;
    }
  if (grey)
    {
      *nread = 1;
      *replicate = true;
      return 0;
    }
  return fct_err_set (err, FCT_EINVAL, "%s: %d channels asked for but the image has %d",
                      r->path.c_str (), want, have);
}

/* Rows [y0, y1) into out: floats (outf) or, for 8-bit files, the codes
 * themselves (out8); exactly one of the two is non-NULL. */
static int
read_rows (fct_image_reader_t *r, int y0, int y1, int want, float *outf, uint8_t *out8,
           fct_err_t *err)
{
  const char *path = r->path.c_str ();
  if (r->failed)
    {
      if (err && err->code == FCT_OK)
        *err = r->fail;
      return -1;
    }
  if (y0 < 0 || y1 > r->info.height || y0 >= y1)
    return fct_err_set (err, FCT_EINVAL, "%s: rows [%d, %d) asked for, the image has %d", path, y0,
                        y1, r->info.height);
  if (out8 && r->scratch_type != OIIO::TypeDesc::UINT8)
    return fct_err_set (err, FCT_EINVAL, "%s: 8-bit rows asked for but the file holds %s values",
                        path, pixtype_name (r->info.type));
  int nread = 0;
  bool replicate = false;
  if (channel_plan (r, want, &nread, &replicate, err) != 0)
    return -1;
  /* OIIO 2.4.7's ImageInput::read_scanlines reads straight into the
   * caller's buffer only when asked for TypeDesc::UNKNOWN (native) and all
   * channels; for anything else, even the file's own type named
   * explicitly, it allocates a staging buffer of ~64 MB (imageinput.cpp,
   * "try to use around 64 MB") on every call.  Measured: unit.image under
   * ASan went from 36 s to 2 s when we switched.  So we always ask for
   * native data and every channel, and convert and pick channels here.
   *
   * Tiled files (TIFF, EXR) cannot be read by scanline at all ("Can not
   * read scanlines from a tiled image"): for them we read one band of tiles
   * (tile_height rows, the full width) with read_tiles and serve rows from
   * it, so that each tile is decoded once when rows are asked in order.
   *
   * 8-bit codes asked for with all the file's channels, from a scanline
   * file, need no conversion at all: OIIO decodes straight into out8 (the
   * JPEG path of a stack, where any extra copy costs a measurable share of
   * the decode itself). */
  const size_t w = (size_t)r->info.width;
  const size_t fch = (size_t)r->info.channels; /* channels read from the file */
  const size_t esize = r->scratch_type.size ();
  const size_t max_rows = r->tile_h > 0 ? (size_t)r->tile_h : (size_t)CHUNK_ROWS;
  const bool direct8 = out8 && r->tile_h == 0 && (size_t)want == fch && !replicate;
  size_t chunk_vals, chunk_bytes;
  if (!fct_size_mul3 (w, fch, max_rows, &chunk_vals)
      || !fct_size_mul (chunk_vals, esize > 4 ? esize : 4, &chunk_bytes)
      || chunk_bytes > FCT_MAX_ALLOC)
    return fct_err_set (err, FCT_ENOMEM, "%s: row buffer of %zu rows too large", path, max_rows);
  if (!direct8 && r->scratch.size () < chunk_vals * esize)
    r->scratch.resize (chunk_vals * esize);
  const bool direct_float = r->scratch_type == OIIO::TypeDesc::FLOAT;
  const bool u8 = r->scratch_type == OIIO::TypeDesc::UINT8;
  const bool u16 = r->scratch_type == OIIO::TypeDesc::UINT16;
  const bool convert = !u8 && !u16 && !direct_float;
  if (convert && r->fscratch.size () < chunk_vals)
    r->fscratch.resize (chunk_vals);
  /* TypeDesc::UNKNOWN means "native": the request OIIO serves without
   * staging. */
  const OIIO::TypeDesc ask = r->per_channel ? OIIO::TypeDesc::FLOAT : OIIO::TypeDesc::UNKNOWN;
  const size_t row_vals = w * fch;
  /* Every file channel kept in order: the per-value loops below, not a
   * per-pixel copy. */
  const bool same = !replicate && (size_t)nread == fch && want == nread;

  int y = y0;
  while (y < y1)
    {
      int ye;          /* rows [y, ye) come from this fetch */
      size_t off_rows; /* row y's position in scratch */
      bool ok = true;
      int fail_y0, fail_y1;
      if (r->tile_h > 0)
        {
          int b = y - y % r->tile_h;
          if (r->band_y0 != b)
            {
              int rows = std::min (r->tile_h, r->info.height - b);
              r->band_y0 = -1;
              ok = r->in->read_tiles (0, 0, r->x_origin, r->x_origin + r->info.width,
                                      b + r->y_origin, b + r->y_origin + rows, r->z_origin,
                                      r->z_origin + 1, 0, (int)fch, ask, r->scratch.data ());
              if (ok && convert)
                ok = OIIO::convert_pixel_values (r->scratch_type, r->scratch.data (),
                                                 OIIO::TypeDesc::FLOAT, r->fscratch.data (),
                                                 (int)((size_t)rows * row_vals));
              if (ok && !r->in->has_error ())
                r->band_y0 = b;
            }
          ye = std::min (y1, b + r->tile_h);
          off_rows = (size_t)(y - b);
          fail_y0 = b;
          fail_y1 = b + r->tile_h;
        }
      else
        {
          ye = std::min (y1, y + CHUNK_ROWS);
          off_rows = 0;
          void *into = direct8 ? (void *)(out8 + (size_t)(y - y0) * row_vals)
                               : (void *)r->scratch.data ();
          ok = r->in->read_scanlines (0, 0, y + r->y_origin, ye + r->y_origin, 0, 0, (int)fch, ask,
                                      into);
          if (ok && convert)
            ok = OIIO::convert_pixel_values (r->scratch_type, r->scratch.data (),
                                             OIIO::TypeDesc::FLOAT, r->fscratch.data (),
                                             (int)((size_t)(ye - y) * row_vals));
          fail_y0 = y;
          fail_y1 = ye;
        }
      if (!ok || r->in->has_error ())
        {
          std::string m = flatten (r->in->geterror ());
          r->failed = true;
          fct_err_clear (&r->fail);
          fct_err_set (&r->fail, FCT_EFORMAT,
                       "%s: cannot decode rows %d..%d (%s); the file is truncated or corrupt, "
                       "re-copy it",
                       path, fail_y0, std::min (fail_y1, r->info.height) - 1, m.c_str ());
          if (err && err->code == FCT_OK)
            *err = r->fail;
          return -1;
        }
      if (direct8)
        {
          y = ye;
          continue;
        }
      /* Normalise, pick channels and scatter into out. */
      const size_t first = off_rows * row_vals;
      const float *fs = (direct_float ? reinterpret_cast<const float *> (r->scratch.data ())
                                      : r->fscratch.data ())
                        + first;
      const uint8_t *s8 = r->scratch.data () + first;
      const uint16_t *s16 = reinterpret_cast<const uint16_t *> (r->scratch.data ()) + first;
      const size_t npix = (size_t)(ye - y) * w;
      if (out8)
        {
          uint8_t *dst = out8 + (size_t)(y - y0) * w * (size_t)want;
          if (same)
            memcpy (dst, s8, npix * fch);
          else
            for (size_t p = 0; p < npix; p++)
              for (int c = 0; c < want; c++)
                dst[p * (size_t)want + (size_t)c] = s8[p * fch + (size_t)(replicate ? 0 : c)];
          y = ye;
          continue;
        }
      float *dst = outf + (size_t)(y - y0) * w * (size_t)want;
      if (same)
        {
          const size_t nv = npix * fch;
          if (u8)
            for (size_t i = 0; i < nv; i++)
              dst[i] = U8_TO_FLOAT[s8[i]];
          else if (u16)
            for (size_t i = 0; i < nv; i++)
              dst[i] = (float)s16[i] / 65535.0f;
          else
            memcpy (dst, fs, nv * sizeof (float));
          y = ye;
          continue;
        }
      for (size_t p = 0; p < npix; p++)
        {
          float v[MAX_CHANNELS];
          size_t base = p * fch;
          if (u8)
            for (int c = 0; c < nread; c++)
              v[c] = U8_TO_FLOAT[s8[base + (size_t)c]];
          else if (u16)
            for (int c = 0; c < nread; c++)
              v[c] = (float)s16[base + (size_t)c] / 65535.0f;
          else
            for (int c = 0; c < nread; c++)
              v[c] = fs[base + (size_t)c];
          float *d = dst + p * (size_t)want;
          if (replicate)
            for (int c = 0; c < want; c++)
              d[c] = v[0];
          else
            for (int c = 0; c < want; c++)
              d[c] = v[c];
        }
      y = ye;
    }
  return 0;
}

extern "C" int
fct_image_reader_read_rows (fct_image_reader_t *reader, int y0, int y1, int channels, float *out,
                            fct_err_t *err)
{
  if (!reader || !out)
    return fct_err_set (err, FCT_EINVAL, "image_reader_read_rows: NULL argument");
  try
    {
      return read_rows (reader, y0, y1, channels, out, NULL, err);
    }
  catch (const std::bad_alloc &)
    {
      return fct_err_set (err, FCT_ENOMEM, "%s: out of memory reading rows", reader->path.c_str ());
    }
  catch (...)
    {
      return fct_err_set (err, FCT_EINTERNAL, "%s: unexpected error reading rows",
                          reader->path.c_str ());
    }
}

extern "C" int
fct_image_reader_read_rows_u8 (fct_image_reader_t *reader, int y0, int y1, int channels,
                               unsigned char *out, fct_err_t *err)
{
  if (!reader || !out)
    return fct_err_set (err, FCT_EINVAL, "image_reader_read_rows_u8: NULL argument");
  try
    {
      return read_rows (reader, y0, y1, channels, NULL, out, err);
    }
  catch (const std::bad_alloc &)
    {
      return fct_err_set (err, FCT_ENOMEM, "%s: out of memory reading rows", reader->path.c_str ());
    }
  catch (...)
    {
      return fct_err_set (err, FCT_EINTERNAL, "%s: unexpected error reading rows",
                          reader->path.c_str ());
    }
}

extern "C" void
fct_image_reader_destroy (fct_image_reader_t **reader_p)
{
  if (!reader_p || !*reader_p)
    return;
  try
    {
      if ((*reader_p)->in)
        (*reader_p)->in->close ();
    }
  catch (...)
    {
    }
  delete *reader_p;
  *reader_p = NULL;
}

/* Whole-image reads and writes are composed by the front end
 * (image_load.c) from the streaming calls, for either backend.
 * fct_image_alloc and fct_image_free are in image_buf.c. */

/* ---------------------------------------------------------------- writer */

struct fct_image_writer
{
  std::unique_ptr<OIIO::ImageOutput> out;
  std::string path, tmp;
  int width = 0, height = 0, channels = 0;
  fct_pixtype_t type = FCT_PIX_F32;
  int next_y = 0;
  bool failed = false;
  std::vector<unsigned char> scratch;
  int tile = 0;                    /* tile side, 0 for scanline files */
  size_t row_bytes = 0;            /* one row in the file's type */
  std::vector<unsigned char> band; /* tile rows of a tiled file, filled in order */
  OIIO::TypeDesc file_type;        /* the type stored, for write_tiles */
  /* PNG goes through our own encoder (png_write.c), not OIIO: out stays
   * empty, fd is the open tmp file. */
  fct_pngw_t *png = nullptr;
  int fd = -1;
  std::vector<float> srgb; /* fct_image_writer_set_srgb's table, empty if not asked */
  bool f16c = false;       /* the CPU converts float to half itself */
  int sync_fd = -1;        /* a read-only fd on tmp for kick_writeback (OIIO formats) */
  bool no_sync = false;    /* fct_image_writer_set_scratch: no write-back, no fsync */
  size_t unsynced = 0;     /* bytes written since the last kick */
};

/* Starts the kernel's write-back of what has been written so far, every
 * SYNC_EVERY bytes, so that the fsync at close finds little left to do: a
 * tile fit's maps are about 1 GB, below the kernel's dirty-page
 * thresholds, and would otherwise all go to the disk at the closes, on the
 * fit's critical path.  SYNC_FILE_RANGE_WRITE only queues the pages; best
 * effort: the fsync at close is what reports errors. */
constexpr size_t SYNC_EVERY = (size_t)16 << 20;

static void
kick_writeback (fct_image_writer *w, size_t bytes)
{
  w->unsynced += bytes;
  int fd = w->png ? w->fd : w->sync_fd;
  if (fd < 0 || w->no_sync || w->unsynced < SYNC_EVERY)
    return;
  w->unsynced = 0;
  (void)sync_file_range (fd, 0, 0, SYNC_FILE_RANGE_WRITE);
}

/* The value conversions (sRGB table, codes, halves) are image_conv.c's,
 * shared with Facture's own writers (image_native.c): the same map comes
 * out with the same codes whichever writes it. */

enum class fmt_kind
{
  NONE,
  EXR,
  PNG,
  TIFF,
  JPEG
};

static fmt_kind
kind_of (const char *path)
{
  const char *e = fct_path_ext (path);
  if (!strcasecmp (e, "exr"))
    return fmt_kind::EXR;
  if (!strcasecmp (e, "png"))
    return fmt_kind::PNG;
  if (!strcasecmp (e, "tif") || !strcasecmp (e, "tiff"))
    return fmt_kind::TIFF;
  if (!strcasecmp (e, "jpg") || !strcasecmp (e, "jpeg"))
    return fmt_kind::JPEG;
  return fmt_kind::NONE;
}

static int
writer_open (const char *path, int width, int height, int channels,
             const fct_image_write_opts_t *opts, int tile, fct_image_writer_t **writer,
             fct_err_t *err)
{
  setup ();
  fct_image_write_opts_t o = { FCT_PIX_F32, 0, NULL };
  if (opts)
    o = *opts;
  fmt_kind k = kind_of (path);
  if (k == fmt_kind::NONE)
    return fct_err_set (err, FCT_EINVAL,
                        "%s: cannot tell the image format from the extension \".%s\"; use .exr, "
                        ".png, .tif, .tiff, .jpg or .jpeg",
                        path, fct_path_ext (path));
  if (width <= 0 || height <= 0 || width > FCT_MAX_DIM || height > FCT_MAX_DIM)
    return fct_err_set (err, FCT_ERANGE, "%s: cannot write %d x %d pixels (sides 1..%d)", path,
                        width, height, FCT_MAX_DIM);
  if (channels <= 0 || channels > MAX_CHANNELS)
    return fct_err_set (err, FCT_EINVAL, "%s: cannot write %d channels (1..%d)", path, channels,
                        MAX_CHANNELS);
  if ((int)o.type < FCT_PIX_U8 || (int)o.type > FCT_PIX_F32)
    return fct_err_set (err, FCT_EINVAL, "%s: unknown pixel type %d", path, (int)o.type);
  const char *tname = pixtype_name (o.type);
  OIIO::TypeDesc td;
  switch (o.type)
    {
    case FCT_PIX_U8: td = OIIO::TypeDesc::UINT8; break;
    case FCT_PIX_U16: td = OIIO::TypeDesc::UINT16; break;
    case FCT_PIX_F16: td = OIIO::TypeDesc::HALF; break;
    case FCT_PIX_F32: td = OIIO::TypeDesc::FLOAT; break;
    }
  const char *compression = o.compression;
  switch (k)
    {
    case fmt_kind::EXR:
      if (o.type != FCT_PIX_F16 && o.type != FCT_PIX_F32)
        return fct_err_set (err, FCT_EINVAL,
                            "%s: EXR stores half or float, not %s; choose "
                            "FCT_PIX_F16 or FCT_PIX_F32",
                            path, tname);
      if (!compression)
        compression = "piz"; /* lossless; 1.8x faster to write than zip on
                                full-size float maps, 5 % larger (docs/image-io.md) */
      break;
    case fmt_kind::PNG:
      if (o.type != FCT_PIX_U8 && o.type != FCT_PIX_U16)
        return fct_err_set (err, FCT_EINVAL,
                            "%s: PNG stores 8 or 16 bits, not %s; write EXR or "
                            "TIFF for float data",
                            path, tname);
      if (channels > 4)
        return fct_err_set (err, FCT_EINVAL, "%s: PNG holds 1 to 4 channels, not %d", path,
                            channels);
      if (compression && !(compression[0] >= '0' && compression[0] <= '9' && !compression[1]))
        return fct_err_set (err, FCT_EINVAL,
                            "%s: PNG compression \"%s\": expected a zlib level \"0\".."
                            "\"9\" (0: stored, fastest)",
                            path, compression);
      break;
    case fmt_kind::TIFF:
      if (o.type == FCT_PIX_F16)
        return fct_err_set (err, FCT_EINVAL,
                            "%s: half-float TIFF is not portable; write float "
                            "(FCT_PIX_F32) or EXR",
                            path);
      if (!compression)
        compression = "lzw";
      break;
    case fmt_kind::JPEG:
      if (o.type != FCT_PIX_U8)
        return fct_err_set (err, FCT_EINVAL, "%s: JPEG stores 8 bits, not %s", path, tname);
      if (channels != 1 && channels != 3)
        return fct_err_set (err, FCT_EINVAL, "%s: JPEG holds 1 or 3 channels, not %d", path,
                            channels);
      if (o.quality < 0 || o.quality > 100)
        return fct_err_set (err, FCT_EINVAL, "%s: JPEG quality %d, expected 1..100 (0: 92)", path,
                            o.quality);
      break;
    case fmt_kind::NONE: break;
    }

  if (tile != 0)
    {
      if (k != fmt_kind::TIFF && k != fmt_kind::EXR)
        return fct_err_set (err, FCT_EINVAL, "%s: tiles are for TIFF and EXR only", path);
      if (tile < 16 || tile > 4096 || tile % 16 != 0)
        return fct_err_set (err, FCT_EINVAL,
                            "%s: tile side %d, expected a multiple of 16 in 16..4096", path, tile);
    }

  auto *w = new fct_image_writer ();
  std::unique_ptr<fct_image_writer> guard (w);
  w->path = path;
  w->tmp = w->path + ".tmp";
  if (w->tmp.size () >= FCT_PATH_MAX)
    return fct_err_set (err, FCT_ERANGE, "%.64s...: path too long", path);
  w->width = width;
  w->height = height;
  w->channels = channels;
  w->type = o.type;
  w->row_bytes = (size_t)width * (size_t)channels * (o.type == FCT_PIX_U8 ? 1 : 2);
  w->f16c = o.type == FCT_PIX_F16 && fct_conv_have_f16c ();

  if (k == fmt_kind::PNG)
    {
      w->fd = open (w->tmp.c_str (), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
      if (w->fd < 0)
        return fct_err_errno (err, errno, "%s: cannot create the image", w->tmp.c_str ());
      int level = compression ? compression[0] - '0' : 3;
      if (fct_pngw_open (w->fd, w->tmp.c_str (), width, height, channels,
                         o.type == FCT_PIX_U8 ? 8 : 16, level, &w->png, err)
          != 0)
        {
          close (w->fd);
          unlink (w->tmp.c_str ());
          return -1;
        }
      *writer = guard.release ();
      return 0;
    }

  w->out = OIIO::ImageOutput::create (w->path);
  if (!w->out)
    {
      std::string m = flatten (OIIO::geterror ());
      return fct_err_set (err, FCT_EINTERNAL, "%s: no image writer for this format (%s)", path,
                          m.c_str ());
    }
  OIIO::ImageSpec spec (width, height, channels, td);
  w->row_bytes = (size_t)width * (size_t)channels * td.size ();
  w->file_type = td;
  if (tile)
    {
      spec.tile_width = spec.tile_height = tile;
      spec.tile_depth = 1;
      w->tile = tile;
      size_t band_bytes;
      if (!fct_size_mul (w->row_bytes, (size_t)tile, &band_bytes) || band_bytes > FCT_MAX_ALLOC)
        return fct_err_set (err, FCT_ENOMEM, "%s: tile band too large", path);
      w->band.resize (band_bytes);
    }
  spec.attribute ("oiio:UnassociatedAlpha", 1);
  if (k == fmt_kind::JPEG)
    {
      int q = o.quality ? o.quality : 92;
      spec.attribute ("Compression", "jpeg:" + std::to_string (q));
      spec.attribute ("CompressionQuality", q);
    }
  else if (compression)
    {
      spec.attribute ("Compression", compression);
    }
  if (!w->out->open (w->tmp, spec))
    {
      std::string m = flatten (w->out->geterror ());
      unlink (w->tmp.c_str ());
      return fct_err_set (err, FCT_EIO, "%s: cannot create the image (%s)", w->tmp.c_str (),
                          m.c_str ());
    }
  w->sync_fd = open (w->tmp.c_str (), O_RDONLY | O_CLOEXEC); /* -1: no early write-back */
  *writer = guard.release ();
  return 0;
}

extern "C" int
fct_image_writer_open_tiled (const char *path, int width, int height, int channels,
                             const fct_image_write_opts_t *opts, int tile,
                             fct_image_writer_t **writer, fct_err_t *err)
{
  if (!path || !writer)
    return fct_err_set (err, FCT_EINVAL, "image_writer_open: NULL argument");
  *writer = NULL;
  try
    {
      return writer_open (path, width, height, channels, opts, tile, writer, err);
    }
  catch (const std::bad_alloc &)
    {
      return fct_err_set (err, FCT_ENOMEM, "%s: out of memory opening the image", path);
    }
  catch (...)
    {
      return fct_err_set (err, FCT_EINTERNAL, "%s: unexpected error creating the image", path);
    }
}

extern "C" int
fct_image_writer_open (const char *path, int width, int height, int channels,
                       const fct_image_write_opts_t *opts, fct_image_writer_t **writer,
                       fct_err_t *err)
{
  return fct_image_writer_open_tiled (path, width, height, channels, opts, 0, writer, err);
}

static int
write_rows (fct_image_writer_t *w, int y0, int y1, const float *rows, fct_err_t *err)
{
  const char *path = w->path.c_str ();
  if (w->failed)
    return fct_err_set (err, FCT_EINVAL, "%s: an earlier write failed; the file is abandoned",
                        path);
  if (y0 != w->next_y || y1 <= y0 || y1 > w->height)
    return fct_err_set (err, FCT_EINVAL,
                        "%s: rows [%d, %d) written, expected rows from %d (height %d)", path, y0,
                        y1, w->next_y, w->height);
  const size_t row_vals = (size_t)w->width * (size_t)w->channels;
  for (int y = y0, ye; y < y1; y = ye)
    {
      ye = std::min (y1, y + CHUNK_ROWS);
      if (w->tile)
        ye = std::min (ye, y - y % w->tile + w->tile); /* stay inside one band */
      const float *src = rows + (size_t)(y - y0) * row_vals;
      size_t n = (size_t)(ye - y) * row_vals;
      const void *data = src;
      const float *tab = w->srgb.empty () ? nullptr : w->srgb.data ();
      if (w->png && w->type == FCT_PIX_U16)
        {
          /* PNG samples are big-endian: swap while converting. */
          w->scratch.resize (n * 2);
          uint8_t *d = w->scratch.data ();
          if (tab)
            for (size_t i = 0; i < n; i++)
              {
                unsigned v = fct_conv_code (fct_conv_srgb (tab, fct_conv_clamp01 (src[i])) * 65535.0f);
                d[2 * i] = (uint8_t)(v >> 8);
                d[2 * i + 1] = (uint8_t)v;
              }
          else
            for (size_t i = 0; i < n; i++) /* vectorised */
              {
                unsigned v = fct_conv_code (fct_conv_clamp01 (src[i]) * 65535.0f);
                d[2 * i] = (uint8_t)(v >> 8);
                d[2 * i + 1] = (uint8_t)v;
              }
          data = d;
        }
      else if (w->type == FCT_PIX_U8)
        {
          w->scratch.resize (n);
          uint8_t *d = w->scratch.data ();
          for (size_t i = 0; i < n; i++)
            {
              float f = fct_conv_clamp01 (src[i]);
              d[i] = (uint8_t)fct_conv_code ((tab ? fct_conv_srgb (tab, f) : f) * 255.0f);
            }
          data = d;
        }
      else if (w->type == FCT_PIX_U16)
        {
          w->scratch.resize (n * 2);
          uint16_t *d = reinterpret_cast<uint16_t *> (w->scratch.data ());
          for (size_t i = 0; i < n; i++)
            {
              float f = fct_conv_clamp01 (src[i]);
              d[i] = (uint16_t)fct_conv_code ((tab ? fct_conv_srgb (tab, f) : f) * 65535.0f);
            }
          data = d;
        }
      else if (w->type == FCT_PIX_F16)
        {
          /* Convert here so that OIIO gets its native type and needs no
           * staging buffer of its own. */
          w->scratch.resize (n * 2);
          fct_conv_half (w->f16c, src, reinterpret_cast<uint16_t *> (w->scratch.data ()), n);
          data = w->scratch.data ();
        }
      /* data is in the file's type by now: say "native" (UNKNOWN) so that
       * OIIO converts nothing and stages nothing. */
      bool ok;
      if (w->png)
        {
          if (fct_pngw_rows (w->png, static_cast<const unsigned char *> (data), ye - y, err) != 0)
            {
              w->failed = true;
              return -1;
            }
          kick_writeback (w, (size_t)(ye - y) * w->row_bytes);
          continue;
        }
      /* OIIO's messages lose the system's reason ("File output failed."):
       * errno, when the failing write(2) left one, says it (disk full, file
       * too large). */
      errno = 0;
      if (w->tile)
        {
          /* Collect the band; write it when its last row is in.  OIIO 2.4's
           * generic write_tiles (TIFF) garbles the partial tiles at the
           * right and bottom edges when told "native" (UNKNOWN); naming the
           * stored type with explicit strides writes them right (unit.image
           * compares a tiled file with a scanline one). */
          int b = y - y % w->tile;
          memcpy (w->band.data () + (size_t)(y - b) * w->row_bytes, data,
                  (size_t)(ye - y) * w->row_bytes);
          ok = true;
          if (ye == b + w->tile || ye == w->height)
            ok = w->out->write_tiles (0, w->width, b, ye, 0, 1, w->file_type, w->band.data (),
                                      (OIIO::stride_t) (w->row_bytes / w->width),
                                      (OIIO::stride_t)w->row_bytes,
                                      (OIIO::stride_t) (w->row_bytes * (size_t)(ye - b)));
        }
      else
        ok = w->out->write_scanlines (y, ye, 0, OIIO::TypeDesc::UNKNOWN, data);
      if (!ok)
        {
          int e = errno;
          std::string m = flatten (w->out->geterror ());
          if (e != 0)
            m += std::string ("; ") + strerror (e);
          w->failed = true;
          return fct_err_set (err, FCT_EIO, "%s: cannot write rows %d..%d (%s)", w->tmp.c_str (), y,
                              ye - 1, m.c_str ());
        }
      kick_writeback (w, (size_t)(ye - y) * w->row_bytes);
    }
  w->next_y = y1;
  return 0;
}

extern "C" int
fct_image_writer_set_scratch (fct_image_writer_t *writer, fct_err_t *err)
{
  if (!writer)
    return fct_err_set (err, FCT_EINVAL, "image_writer_set_scratch: NULL writer");
  if (writer->next_y != 0)
    return fct_err_set (err, FCT_EINVAL, "%s: scratch asked for after the first rows",
                        writer->path.c_str ());
  writer->no_sync = true;
  return 0;
}

extern "C" int
fct_image_writer_set_srgb (fct_image_writer_t *writer, fct_err_t *err)
{
  if (!writer)
    return fct_err_set (err, FCT_EINVAL, "image_writer_set_srgb: NULL writer");
  if (writer->type != FCT_PIX_U8 && writer->type != FCT_PIX_U16)
    return fct_err_set (err, FCT_EINVAL,
                        "%s: sRGB encoding is for 8- and 16-bit outputs; float files stay "
                        "linear",
                        writer->path.c_str ());
  if (writer->next_y != 0)
    return fct_err_set (err, FCT_EINVAL, "%s: sRGB encoding asked for after the first rows",
                        writer->path.c_str ());
  float *t = NULL;
  size_t n = 0;
  if (fct_conv_srgb_table (&t, &n, err) != 0)
    {
      fct_err_prefix (err, "%s", writer->path.c_str ());
      return -1;
    }
  try
    {
      writer->srgb.assign (t, t + n);
    }
  catch (const std::bad_alloc &)
    {
      free (t);
      return fct_err_set (err, FCT_ENOMEM, "%s: out of memory", writer->path.c_str ());
    }
  free (t);
  return 0;
}

extern "C" int
fct_image_writer_write_rows (fct_image_writer_t *writer, int y0, int y1, const float *rows,
                             fct_err_t *err)
{
  if (!writer || !rows)
    return fct_err_set (err, FCT_EINVAL, "image_writer_write_rows: NULL argument");
  try
    {
      return write_rows (writer, y0, y1, rows, err);
    }
  catch (const std::bad_alloc &)
    {
      writer->failed = true;
      return fct_err_set (err, FCT_ENOMEM, "%s: out of memory writing rows", writer->path.c_str ());
    }
  catch (...)
    {
      writer->failed = true;
      return fct_err_set (err, FCT_EINTERNAL, "%s: unexpected error writing rows",
                          writer->path.c_str ());
    }
}

static int
writer_close (fct_image_writer_t *w, fct_err_t *err)
{
  const char *path = w->path.c_str ();
  if (w->failed)
    return fct_err_set (err, FCT_EINVAL, "%s: an earlier write failed; nothing was written", path);
  if (w->next_y != w->height)
    return fct_err_set (err, FCT_EINVAL,
                        "%s: closed after %d of %d rows; the image is incomplete and was not "
                        "written",
                        path, w->next_y, w->height);
  if (w->png)
    {
      if (fct_pngw_finish (w->png, err) != 0)
        return -1;
      fct_pngw_destroy (&w->png);
      int fd = w->fd;
      w->fd = -1;
      if (!w->no_sync && fsync (fd) != 0)
        {
          int e = errno;
          close (fd);
          return fct_err_errno (err, e, "%s: fsync failed", w->tmp.c_str ());
        }
      if (close (fd) != 0)
        return fct_err_errno (err, errno, "%s: cannot finish the image", w->tmp.c_str ());
    }
  else
    {
      bool ok = w->out->close ();
      std::string m = ok ? std::string () : flatten (w->out->geterror ());
      w->out.reset ();
      if (!ok)
        return fct_err_set (err, FCT_EIO, "%s: cannot finish the image (%s)", w->tmp.c_str (),
                            m.c_str ());
      if (!w->no_sync && fct_fsync_path (w->tmp.c_str (), false) != 0)
        return fct_err_errno (err, errno, "%s: fsync failed", w->tmp.c_str ());
    }
  if (rename (w->tmp.c_str (), path) != 0)
    return fct_err_errno (err, errno, "%s: cannot rename %s into place", path, w->tmp.c_str ());
  if (!w->no_sync)
    fct_fsync_parent (path);
  w->tmp.clear ();                /* nothing left to remove */
  return 0;
}

extern "C" int
fct_image_writer_close (fct_image_writer_t **writer_p, fct_err_t *err)
{
  if (!writer_p || !*writer_p)
    return fct_err_set (err, FCT_EINVAL, "image_writer_close: NULL writer");
  int rc;
  try
    {
      rc = writer_close (*writer_p, err);
    }
  catch (const std::bad_alloc &)
    {
      rc = fct_err_set (err, FCT_ENOMEM, "%s: out of memory finishing the image",
                        (*writer_p)->path.c_str ());
    }
  catch (...)
    {
      rc = fct_err_set (err, FCT_EINTERNAL, "%s: unexpected error finishing the image",
                        (*writer_p)->path.c_str ());
    }
  fct_image_writer_destroy (writer_p);
  return rc;
}

extern "C" void
fct_image_writer_destroy (fct_image_writer_t **writer_p)
{
  if (!writer_p || !*writer_p)
    return;
  fct_image_writer_t *w = *writer_p;
  try
    {
      if (w->out)
        w->out->close ();
      w->out.reset ();
    }
  catch (...)
    {
    }
  fct_pngw_destroy (&w->png);
  if (w->fd >= 0)
    close (w->fd);
  if (w->sync_fd >= 0)
    close (w->sync_fd);
  if (!w->tmp.empty ())
    unlink (w->tmp.c_str ());
  delete w;
  *writer_p = NULL;
}
