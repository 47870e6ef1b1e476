/* image.h: image files, through one adapter over OpenImageIO, with
 * Facture's own backend in front of it for what a tile fit of JPEG
 * photographs needs (JPEG reading on libjpeg, PNG and uncompressed
 * scanline EXR writing: common/src/image_native.c, which gives the same
 * codes and values; FCT_IMAGE_NATIVE=0 turns it off).
 *
 * OpenImageIO is a C++ library; it is reached only through
 * common/src/image_oiio.cpp (extern "C") and no C++ type crosses this header
 * (DESIGN.md 4).  Pixel values cross it as 32-bit floats: integer formats
 * are normalised to [0, 1] (8-bit 255 -> 1.0, 16-bit 65535 -> 1.0), float
 * formats pass through.  No colour conversion happens on reading: the
 * caller decides whether the values are sRGB or linear (facture/color.h);
 * a writer encodes linear values to sRGB only when asked
 * (fct_image_writer_set_srgb).
 *
 * Reading is by strips of rows, in increasing order, so that a stack of 90
 * full-size photographs never has to be held whole: a reader keeps one
 * decoder open and hands out rows [y0, y1) as they are asked for.
 * Formats: JPEG, PNG (8/16), TIFF (8/16/32-bit float), OpenEXR, and camera
 * RAW where OpenImageIO's LibRaw plugin reads it (RAW is decoded linear).
 *
 * One exception to "one adapter": fct_image_read_jpeg_scaled (below) reads
 * JPEG at reduced resolution through libjpeg itself, which OpenImageIO's
 * reader does not offer.
 *
 * Thread rules: a reader or writer is used by one thread at a time; distinct
 * readers may be used from distinct threads at once.
 */
#ifndef FACTURE_IMAGE_H
#define FACTURE_IMAGE_H

#include <stdbool.h>
#include <stddef.h>

#include "facture/err.h"

#ifdef __cplusplus
extern "C"
{
#endif

  typedef enum
  {
    FCT_PIX_U8,  /* 8-bit unsigned, normalised */
    FCT_PIX_U16, /* 16-bit unsigned, normalised */
    FCT_PIX_F16, /* half float (EXR) */
    FCT_PIX_F32  /* 32-bit float */
  } fct_pixtype_t;

  typedef struct
  {
    int width, height, channels;
    fct_pixtype_t type; /* the type stored in the file */
    bool is_raw;        /* a camera RAW file: values are linear */
    char format[32];    /* OpenImageIO's format name: "jpeg", "png", "tiff", "openexr", "raw" */
  } fct_image_info_t;

  /* A whole image in memory, interleaved float channels, rows top first.
   * A plain value: data is owned by whoever holds the struct. */
  typedef struct
  {
    int width, height, channels;
    float *data; /* width * height * channels floats */
  } fct_image_t;

  typedef struct fct_image_reader fct_image_reader_t;

  /* Opens `path` and reads its header.  Fails (FCT_ENOENT, FCT_EFORMAT,
   * FCT_ERANGE for sides beyond FCT_MAX_DIM) with a message naming the file.
   * Caller owns the result; free with fct_image_reader_destroy. */
  int fct_image_reader_open (const char *path, fct_image_reader_t **reader, fct_err_t *err);

  /* Borrowed, valid until the reader is destroyed. */
  const fct_image_info_t *fct_image_reader_info (const fct_image_reader_t *reader);

  /* Reads rows [y0, y1) into out, `channels` floats per pixel interleaved
   * (out holds (y1 - y0) * width * channels floats).  Channel mapping: a
   * grey file (1 channel, or grey + alpha) asked for more channels has its
   * grey value replicated into each; extra channels (alpha) are dropped;
   * asking for more channels than exist otherwise is FCT_EINVAL.
   * Strips should be asked for in increasing y; asking for earlier rows works
   * but may re-decode from the top.  Tiled TIFF/EXR files are decoded one
   * band of tiles at a time; an EXR data window is the image (row 0 is its
   * first row).  A truncated or corrupt file gives FCT_EFORMAT with the
   * decoder's message and the file name, and the reader stays failed: later
   * calls return the same error. */
  int fct_image_reader_read_rows (fct_image_reader_t *reader, int y0, int y1, int channels,
                                  float *out, fct_err_t *err);

  /* As fct_image_reader_read_rows for 8-bit files (info->type FCT_PIX_U8;
   * any other type is FCT_EINVAL): the stored codes 0..255 themselves,
   * `channels` bytes per pixel interleaved (out holds (y1 - y0) * width *
   * channels bytes), the same channel mapping, order and failure rules.
   * When `channels` is the file's channel count the decoder writes straight
   * into out; this is the fast path of an 8-bit stack (no float step). */
  int fct_image_reader_read_rows_u8 (fct_image_reader_t *reader, int y0, int y1, int channels,
                                     unsigned char *out, fct_err_t *err);

  void fct_image_reader_destroy (fct_image_reader_t **reader_p);

  /* Reads a whole image with its own channel count (channels <= 0) or the
   * given one (mapping as above).  For small images and tests.
   * Caller owns img->data; free with fct_image_free. */
  int fct_image_read (const char *path, int channels, fct_image_t *img, fct_err_t *err);

  /* Loads the image module now (image_load.c) instead of on the first
   * image call, so that a caller can pay its ~0.4 s of CPU at a moment of
   * its choosing, e.g. in a thread while it waits for its inputs to
   * arrive.  Returns 0, or -1 with the loader's message (the same one every
   * later image call gives).  Thread-safe; calls after the first return at
   * once; an image call made while another thread loads waits for it. */
  int fct_image_preload (fct_err_t *err);

  /* Reduced-resolution JPEG reads (common/src/image_jpeg.c, on libjpeg
   * directly: no image module is loaded for them).  For consumers that only
   * want block means of an image, such as the flat-field model: libjpeg's
   * DCT scaling decodes each 8x8 block from its lowest coefficients only,
   * several times cheaper than a full decode and never holding the
   * full-size image.
   *
   * fct_image_is_jpeg sets *is_jpeg to whether `path` starts with a JPEG
   * SOI marker (FF D8 FF); fails (FCT_ENOENT, FCT_EIO) naming the file when
   * it cannot be opened or read.  A file shorter than 3 bytes is not a JPEG. */
  int fct_image_is_jpeg (const char *path, bool *is_jpeg, fct_err_t *err);

  /* Decodes the JPEG `path` at 1/scale of each side (scale 1, 2, 4 or 8;
   * anything else is FCT_EINVAL) into *rgb: the stored 8-bit codes
   * themselves (as fct_image_reader_read_rows_u8 gives them, no colour
   * conversion), 3 per pixel interleaved (a grey file is replicated), rows
   * top first, *width x *height pixels with *width = ceil(W / scale),
   * *height = ceil(H / scale) (libjpeg's rounding).  Reduced pixel (i, j)
   * approximates the mean of the stored, gamma-encoded codes over the
   * full-size pixels [i scale, (i + 1) scale) x [j scale, (j + 1) scale),
   * clipped to the image (the last column and row cover what is left, and
   * also average the encoder's padding beyond it), rounded to a code.
   * *info (may be NULL) gets the file's full-size header as
   * fct_image_reader_info gives it (type FCT_PIX_U8, format "jpeg").
   * Fails naming the file: FCT_ENOENT (missing), FCT_EFORMAT (not a JPEG,
   * truncated or corrupt, CMYK: any libjpeg warning is an error),
   * FCT_ERANGE (sides beyond FCT_MAX_DIM), FCT_ENOMEM; *rgb is then NULL.
   * Thread rules: distinct calls may run in distinct threads at once.
   * Caller owns *rgb; free with free (). */
  int fct_image_read_jpeg_scaled (const char *path, int scale, unsigned char **rgb, int *width,
                                  int *height, fct_image_info_t *info, fct_err_t *err);

  /* Allocates a zeroed width x height x channels image (bounded, checked).
   * Caller owns img->data; free with fct_image_free. */
  int fct_image_alloc (fct_image_t *img, int width, int height, int channels, fct_err_t *err);

  void fct_image_free (fct_image_t *img);

  typedef struct
  {
    fct_pixtype_t type;      /* stored type; integer types clamp to [0, 1] first */
    int quality;             /* JPEG quality 1-100; 0 means 92 */
    const char *compression; /* OpenImageIO compression name or NULL for the format's default
                                ("piz" for EXR, "lzw" for TIFF); for PNG a zlib
                                level "0".."9", default "3" */
  } fct_image_write_opts_t;

  /* Writes img to path; the format follows the extension (.exr .png .tif
   * .tiff .jpg .jpeg).  Writes to "path.tmp" and renames, so a failed write
   * never leaves a partial file that looks complete. */
  int fct_image_write (const char *path, const fct_image_t *img, const fct_image_write_opts_t *opts,
                       fct_err_t *err);

  /* A writer that takes rows in order, for outputs too big to hold whole.
   * Same format rules and the same tmp-then-rename on close. */
  typedef struct fct_image_writer fct_image_writer_t;

  int fct_image_writer_open (const char *path, int width, int height, int channels,
                             const fct_image_write_opts_t *opts, fct_image_writer_t **writer,
                             fct_err_t *err);

  /* As fct_image_writer_open, for TIFF or EXR in square tiles of side `tile`
   * (a multiple of 16, 16..4096) instead of scanlines; tile 0 means
   * scanlines.  Rows are still given in order; the writer holds one band of
   * tiles (tile rows x width). */
  int fct_image_writer_open_tiled (const char *path, int width, int height, int channels,
                                   const fct_image_write_opts_t *opts, int tile,
                                   fct_image_writer_t **writer, fct_err_t *err);

  /* For 8- and 16-bit outputs: the rows given are linear light, and are
   * stored as sRGB codes (IEC 61966-2-1, after clamping to [0, 1]).  The
   * curve is tabulated: each code is the nearest to the exact curve except
   * for values within 0.005 of a 16-bit half-code, which may take the other
   * neighbour.  Call before the first rows; FCT_EINVAL for float outputs. */
  int fct_image_writer_set_srgb (fct_image_writer_t *writer, fct_err_t *err);

  /* The file is a working copy that someone else makes durable (a worker's
   * outputs: uploaded to the coordinator's blob store, which fsyncs them,
   * then deleted): no early write-back and no fsync of the file or its
   * folder at close.  It is still written to path.tmp and renamed.  Call
   * before the first rows; FCT_EINVAL after them. */
  int fct_image_writer_set_scratch (fct_image_writer_t *writer, fct_err_t *err);

  /* Appends rows [y0, y1); y0 must equal the number of rows written so far. */
  int fct_image_writer_write_rows (fct_image_writer_t *writer, int y0, int y1, const float *rows,
                                   fct_err_t *err);

  /* Finishes the file and renames it into place; 0 on success. */
  int fct_image_writer_close (fct_image_writer_t **writer_p, fct_err_t *err);

  /* Abandons the file (removes the tmp file).  Accepts NULL. */
  void fct_image_writer_destroy (fct_image_writer_t **writer_p);

#ifdef __cplusplus
}
#endif
#endif
