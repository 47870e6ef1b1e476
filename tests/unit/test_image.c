/* Unit tests of facture/image.h (the OpenImageIO adapter).
 *
 * Round trips for every written format and type, strip reads against whole
 * reads, channel mapping, bad files (missing, empty, wrong magic, truncated
 * JPEG and PNG, absurd header sizes, unsupported extension), the
 * tmp-then-rename contract, Facture's own PNG encoder read back by libpng,
 * and a memory figure showing that strip reading
 * and writing of a large JPEG stream instead of holding the image.
 * The loader (image_load.c): no OpenImageIO in the process before the first
 * image call, and a module that is missing, foreign or broken gives the
 * clear error on every call (in child processes, FCT_IMAGE_MODULE set).
 */
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "../../common/src/image_conv.h" /* the backends' conversions, private */
#include "check.h"
#include "facture/alloc.h"
#include "facture/color.h"
#include "facture/fs.h"
#include "facture/image.h"

static char root[512];

#if defined(__SANITIZE_ADDRESS__)
/* OpenImageIO 2.4's PNG reader, on a truncated or corrupt PNG, formats the
 * error into a std::string in its libpng read callback and then lets libpng
 * longjmp out past that string's destructor: 31 bytes per failed read,
 * which the bad-file tests cause on purpose.  The suppression names that
 * callback, so the stack of every allocation is unwound in full (the fast
 * unwinder stops in libstdc++) in this test; ASAN_OPTIONS in the
 * environment still sets everything else. */
const char *__asan_default_options (void);
const char *__lsan_default_suppressions (void);
const char *
__asan_default_options (void)
{
  return "fast_unwind_on_malloc=0";
}
const char *
__lsan_default_suppressions (void)
{
  return "leak:OpenImageIO_v2_4::PNGInput::PngReadCallback\n";
}
#endif

static void
path_in (char *out, size_t cap, const char *name)
{
  snprintf (out, cap, "%s/%s", root, name);
}

/* Deterministic pseudo-random floats in [0, 1). */
static uint32_t rng_state = 12345;
static float
frand (void)
{
  rng_state = rng_state * 1664525u + 1013904223u;
  return (float)(rng_state >> 8) / 16777216.0f;
}

static void
fill_smooth (fct_image_t *img)
{
  for (int y = 0; y < img->height; y++)
    for (int x = 0; x < img->width; x++)
      for (int c = 0; c < img->channels; c++)
        img->data[((size_t)y * img->width + x) * img->channels + c]
            = 0.5f + 0.4f * sinf (0.05f * x + 0.9f * c) * cosf (0.07f * y);
}

static void
truncate_file (const char *path, double frac)
{
  struct stat st;
  REQUIRE (stat (path, &st) == 0);
  REQUIRE (truncate (path, (off_t)(st.st_size * frac)) == 0);
}

static void
write_bytes (const char *path, const void *data, size_t n)
{
  FILE *f = fopen (path, "wb");
  REQUIRE (f);
  REQUIRE (fwrite (data, 1, n, f) == n);
  fclose (f);
}

static off_t
file_size (const char *path)
{
  struct stat st;
  return stat (path, &st) == 0 ? st.st_size : -1;
}

/* Writes img with opts to name, reads it back with the same channel count. */
static int
round_trip (const char *name, const fct_image_t *img, fct_pixtype_t type, fct_image_t *back)
{
  char p[1024];
  path_in (p, sizeof p, name);
  fct_err_t err;
  fct_err_clear (&err);
  fct_image_write_opts_t o = { type, 0, NULL };
  if (fct_image_write (p, img, &o, &err) != 0)
    {
      fprintf (stderr, "%s: write failed: %s\n", name, err.msg);
      return -1;
    }
  char tmp[1100];
  snprintf (tmp, sizeof tmp, "%s.tmp", p);
  CHECK_MSG (!fct_is_file (tmp), "%s: tmp file left behind", name);
  if (fct_image_read (p, img->channels, back, &err) != 0)
    {
      fprintf (stderr, "%s: read failed: %s\n", name, err.msg);
      return -1;
    }
  if (back->width != img->width || back->height != img->height || back->channels != img->channels)
    {
      fprintf (stderr, "%s: read back %dx%dx%d\n", name, back->width, back->height, back->channels);
      return -1;
    }
  return 0;
}

static double
max_abs_diff (const fct_image_t *a, const fct_image_t *b)
{
  size_t n = (size_t)a->width * a->height * a->channels;
  double m = 0;
  for (size_t i = 0; i < n; i++)
    m = fmax (m, fabs ((double)a->data[i] - b->data[i]));
  return m;
}

static void
test_round_trips (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  const int W = 37, H = 23; /* odd sizes: no reliance on multiples of 8 */

  /* Float data with awkward values: bit-exact through float EXR and TIFF. */
  fct_image_t f;
  REQUIRE (fct_image_alloc (&f, W, H, 3, &err) == 0);
  for (size_t i = 0; i < (size_t)W * H * 3; i++)
    f.data[i] = (frand () - 0.3f) * 1000.0f;
  f.data[0] = 1e-30f;
  f.data[1] = -0.0f;
  f.data[2] = 3.4e38f;
  const char *float_files[] = { "f32.exr", "f32.tif" };
  for (int k = 0; k < 2; k++)
    {
      fct_image_t b = { 0 };
      if (round_trip (float_files[k], &f, FCT_PIX_F32, &b) == 0)
        CHECK_MSG (memcmp (b.data, f.data, sizeof (float) * W * H * 3) == 0, "%s not bit-exact",
                   float_files[k]);
      else
        CHECK_MSG (0, "%s round trip failed", float_files[k]);
      fct_image_free (&b);
    }
  /* The file says what it stores. */
  {
    char p[1024];
    path_in (p, sizeof p, "f32.exr");
    fct_image_reader_t *r = NULL;
    REQUIRE (fct_image_reader_open (p, &r, &err) == 0);
    const fct_image_info_t *info = fct_image_reader_info (r);
    CHECK (info->type == FCT_PIX_F32 && !strcmp (info->format, "openexr") && !info->is_raw);
    CHECK (info->width == W && info->height == H && info->channels == 3);
    fct_image_reader_destroy (&r);
    CHECK (r == NULL);
  }

  /* Half EXR: values k/1024 in [-2, 2) have 11 significant bits, exactly
   * representable in half, so the trip is exact; other values round to
   * half precision (relative 2^-11). */
  fct_image_t h;
  REQUIRE (fct_image_alloc (&h, W, H, 4, &err) == 0);
  for (size_t i = 0; i < (size_t)W * H * 4; i++)
    h.data[i] = (float)((int)(frand () * 4096) - 2048) / 1024.0f;
  {
    fct_image_t b = { 0 };
    if (round_trip ("f16.exr", &h, FCT_PIX_F16, &b) == 0)
      CHECK (memcmp (b.data, h.data, sizeof (float) * W * H * 4) == 0);
    else
      CHECK_MSG (0, "f16.exr round trip failed");
    fct_image_free (&b);
    h.data[5] = 0.1f; /* not representable: nearest half is within 2^-11 relative */
    if (round_trip ("f16b.exr", &h, FCT_PIX_F16, &b) == 0)
      CHECK_NEAR (b.data[5], 0.1, 0.1 * 0x1p-11);
    fct_image_free (&b);
  }

  /* 16-bit PNG and TIFF: values k / 65535 come back exactly. */
  fct_image_t u16;
  REQUIRE (fct_image_alloc (&u16, W, H, 3, &err) == 0);
  for (size_t i = 0; i < (size_t)W * H * 3; i++)
    u16.data[i] = (float)(int)(frand () * 65536) / 65535.0f;
  u16.data[0] = 0.0f;
  u16.data[1] = 1.0f;
  const char *u16_files[] = { "u16.png", "u16.tif" };
  for (int k = 0; k < 2; k++)
    {
      fct_image_t b = { 0 };
      if (round_trip (u16_files[k], &u16, FCT_PIX_U16, &b) == 0)
        CHECK_MSG (memcmp (b.data, u16.data, sizeof (float) * W * H * 3) == 0, "%s not exact",
                   u16_files[k]);
      else
        CHECK_MSG (0, "%s round trip failed", u16_files[k]);
      fct_image_free (&b);
    }
  /* Any float in [0,1] through 16 bits: within half a code, 0.5/65535
   * (rounding to nearest), plus float rounding 1e-7. */
  {
    fct_image_t any;
    REQUIRE (fct_image_alloc (&any, W, H, 1, &err) == 0);
    for (size_t i = 0; i < (size_t)W * H; i++)
      any.data[i] = frand ();
    fct_image_t b = { 0 };
    if (round_trip ("any16.png", &any, FCT_PIX_U16, &b) == 0)
      CHECK_NEAR (max_abs_diff (&any, &b), 0.0, 0.5 / 65535 + 1e-7);
    fct_image_free (&b);
    fct_image_free (&any);
  }

  /* 8-bit PNG and TIFF (3 and 4 channels, alpha kept unassociated): any
   * float comes back within half a code, 0.5/255 (+1e-7 float rounding),
   * well inside the 1/255 the spec allows; codes k/255 come back exactly;
   * out-of-range values clamp and NaN becomes 0. */
  for (int ch = 3; ch <= 4; ch++)
    {
      fct_image_t u8;
      REQUIRE (fct_image_alloc (&u8, W, H, ch, &err) == 0);
      for (size_t i = 0; i < (size_t)W * H * ch; i++)
        u8.data[i] = frand ();
      const char *names3[] = { "u8.png", "u8.tif" };
      const char *names4[] = { "u8a.png", "u8a.tif" };
      for (int k = 0; k < 2; k++)
        {
          const char *nm = ch == 3 ? names3[k] : names4[k];
          fct_image_t b = { 0 };
          if (round_trip (nm, &u8, FCT_PIX_U8, &b) == 0)
            {
              CHECK_NEAR (max_abs_diff (&u8, &b), 0.0, 0.5 / 255 + 1e-7);
              int codes_exact = 1;
              for (size_t i = 0; i < (size_t)W * H * ch; i++)
                {
                  float v = b.data[i];
                  codes_exact &= (float)lrintf (v * 255.0f) / 255.0f == v;
                }
              CHECK_MSG (codes_exact, "%s: 8-bit values are not exactly k/255", nm);
            }
          else
            CHECK_MSG (0, "%s round trip failed", nm);
          fct_image_free (&b);
        }
      fct_image_free (&u8);
    }
  {
    fct_image_t c;
    REQUIRE (fct_image_alloc (&c, 4, 1, 1, &err) == 0);
    c.data[0] = -0.5f;
    c.data[1] = 1.7f;
    c.data[2] = NAN;
    c.data[3] = 0.5f;
    fct_image_t b = { 0 };
    if (round_trip ("clamp.png", &c, FCT_PIX_U8, &b) == 0)
      {
        CHECK (b.data[0] == 0.0f && b.data[1] == 1.0f && b.data[2] == 0.0f);
        CHECK (b.data[3] == 128.0f / 255.0f); /* 127.5 rounds to even-or-up: lrintf -> 128 */
      }
    fct_image_free (&b);
    fct_image_free (&c);
  }

  /* JPEG: lossy.  A smooth image at quality 95 comes back with a mean error
   * under 1/255 (measured 0.76 codes) and a worst pixel under 10/255
   * (measured 6 codes, from 4:2:0 chroma subsampling of channels whose
   * phases differ; the margin covers libjpeg versions); quality 30 makes a
   * smaller file than quality 95. */
  {
    fct_image_t s;
    REQUIRE (fct_image_alloc (&s, 96, 64, 3, &err) == 0);
    fill_smooth (&s);
    char p95[1024], p30[1024];
    path_in (p95, sizeof p95, "q95.jpg");
    path_in (p30, sizeof p30, "q30.jpeg");
    fct_image_write_opts_t o95 = { FCT_PIX_U8, 95, NULL }, o30 = { FCT_PIX_U8, 30, NULL };
    CHECK (fct_image_write (p95, &s, &o95, &err) == 0);
    CHECK (fct_image_write (p30, &s, &o30, &err) == 0);
    CHECK (file_size (p30) > 0 && file_size (p30) < file_size (p95));
    fct_image_t b = { 0 };
    REQUIRE (fct_image_read (p95, 3, &b, &err) == 0);
    double d = max_abs_diff (&s, &b), mean = 0;
    for (size_t i = 0; i < (size_t)96 * 64 * 3; i++)
      mean += fabs ((double)s.data[i] - b.data[i]) / (96 * 64 * 3);
    printf ("jpeg q95 error mean %.2f max %.2f codes; sizes q95 %lld q30 %lld bytes\n", mean * 255,
            d * 255, (long long)file_size (p95), (long long)file_size (p30));
    CHECK_NEAR (mean, 0.0, 1.0 / 255);
    CHECK_NEAR (d, 0.0, 10.0 / 255);
    fct_image_free (&b);
    /* Grey JPEG. */
    fct_image_t g;
    REQUIRE (fct_image_alloc (&g, 40, 30, 1, &err) == 0);
    fill_smooth (&g);
    char pg[1024];
    path_in (pg, sizeof pg, "grey.jpg");
    CHECK (fct_image_write (pg, &g, &o95, &err) == 0);
    REQUIRE (fct_image_read (pg, 0, &b, &err) == 0);
    CHECK (b.channels == 1);
    /* Grey has no chroma subsampling: worst pixel within 3/255. */
    printf ("grey jpeg q95 max error %.2f codes\n", max_abs_diff (&g, &b) * 255);
    CHECK_NEAR (max_abs_diff (&g, &b), 0.0, 3.0 / 255);
    fct_image_free (&b);
    fct_image_free (&g);
    fct_image_free (&s);
  }
  CHECK (err.code == FCT_OK);
  fct_image_free (&f);
  fct_image_free (&h);
  fct_image_free (&u16);
}

/* Strip reads, in order and with odd strip heights, equal one whole read. */
static void
test_strips (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  const int W = 53, H = 97; /* H > the adapter's 32-row chunk, not a multiple */
  fct_image_t img;
  REQUIRE (fct_image_alloc (&img, W, H, 3, &err) == 0);
  fill_smooth (&img);
  struct
  {
    const char *name;
    fct_pixtype_t type;
  } files[] = { { "s.jpg", FCT_PIX_U8 },
                { "s.png", FCT_PIX_U16 },
                { "s.tif", FCT_PIX_U8 },
                { "s.exr", FCT_PIX_F16 } };
  for (size_t k = 0; k < sizeof files / sizeof files[0]; k++)
    {
      char p[1024];
      path_in (p, sizeof p, files[k].name);
      fct_image_write_opts_t o = { files[k].type, 0, NULL };
      REQUIRE (fct_image_write (p, &img, &o, &err) == 0);
      fct_image_t whole = { 0 };
      REQUIRE (fct_image_read (p, 3, &whole, &err) == 0);
      int heights[] = { 1, 7, 32, 40, 97 };
      for (int hi = 0; hi < 5; hi++)
        {
          fct_image_reader_t *r = NULL;
          REQUIRE (fct_image_reader_open (p, &r, &err) == 0);
          float *strip = malloc (sizeof (float) * W * 3 * heights[hi]);
          REQUIRE (strip);
          int same = 1;
          for (int y = 0; y < H; y += heights[hi])
            {
              int ye = y + heights[hi] < H ? y + heights[hi] : H;
              if (fct_image_reader_read_rows (r, y, ye, 3, strip, &err) != 0)
                {
                  fprintf (stderr, "%s\n", err.msg);
                  same = 0;
                  break;
                }
              same &= memcmp (strip, whole.data + (size_t)y * W * 3,
                              sizeof (float) * W * 3 * (ye - y))
                      == 0;
            }
          CHECK_MSG (same, "%s: strips of %d rows differ from the whole read", files[k].name,
                     heights[hi]);
          /* Going back to earlier rows works (re-decodes from the top). */
          REQUIRE (fct_image_reader_read_rows (r, 2, 3, 3, strip, &err) == 0);
          CHECK (memcmp (strip, whole.data + (size_t)2 * W * 3, sizeof (float) * W * 3) == 0);
          /* Bad row ranges. */
          fct_err_t e2;
          fct_err_clear (&e2);
          CHECK (fct_image_reader_read_rows (r, 5, 5, 3, strip, &e2) == -1
                 && e2.code == FCT_EINVAL);
          fct_err_clear (&e2);
          CHECK (fct_image_reader_read_rows (r, 90, 98, 3, strip, &e2) == -1
                 && e2.code == FCT_EINVAL);
          fct_err_clear (&e2);
          CHECK (fct_image_reader_read_rows (r, 0, 1, 5, strip, &e2) == -1
                 && e2.code == FCT_EINVAL);
          CHECK (strstr (e2.msg, files[k].name) != NULL);
          free (strip);
          fct_image_reader_destroy (&r);
        }
      fct_image_free (&whole);
    }
  fct_image_free (&img);
}

/* 8-bit rows (fct_image_reader_read_rows_u8): the codes of every 8-bit
 * format and channel layout equal the float rows times 255 exactly (the
 * float rows are code / 255), in strips of any height; other types are
 * refused; a truncated JPEG fails as the float rows do, and stays failed
 * for both. */
static void
test_u8_rows (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  const int W = 61, H = 83;
  struct
  {
    const char *name;
    int channels; /* of the file */
    bool tiled;
  } files[] = { { "u8.jpg", 3, false },  { "u8.png", 3, false },  { "u8g.png", 1, false },
                { "u8a.png", 4, false }, { "u8s.tif", 3, false }, { "u8t.tif", 3, true } };
  for (size_t k = 0; k < sizeof files / sizeof files[0]; k++)
    {
      char p[1024];
      path_in (p, sizeof p, files[k].name);
      fct_image_t img;
      REQUIRE (fct_image_alloc (&img, W, H, files[k].channels, &err) == 0);
      fill_smooth (&img);
      img.data[0] = 1.0f; /* a saturated code */
      fct_image_write_opts_t o = { FCT_PIX_U8, 90, NULL };
      if (files[k].tiled)
        {
          fct_image_writer_t *w = NULL;
          REQUIRE (fct_image_writer_open_tiled (p, W, H, 3, &o, 16, &w, &err) == 0);
          REQUIRE (fct_image_writer_write_rows (w, 0, H, img.data, &err) == 0);
          REQUIRE (fct_image_writer_close (&w, &err) == 0);
        }
      else
        REQUIRE (fct_image_write (p, &img, &o, &err) == 0);
      fct_image_free (&img);
      for (int want = 1; want <= 4; want++)
        {
          if (want > files[k].channels && files[k].channels != 1)
            continue;
          fct_image_t whole = { 0 };
          REQUIRE (fct_image_read (p, want, &whole, &err) == 0);
          int heights[] = { 1, 7, 40, H };
          for (int hi = 0; hi < 4; hi++)
            {
              fct_image_reader_t *r = NULL;
              REQUIRE (fct_image_reader_open (p, &r, &err) == 0);
              CHECK (fct_image_reader_info (r)->type == FCT_PIX_U8);
              unsigned char *strip = malloc ((size_t)W * want * heights[hi]);
              REQUIRE (strip);
              size_t bad = 0;
              for (int y = 0; y < H; y += heights[hi])
                {
                  int ye = y + heights[hi] < H ? y + heights[hi] : H;
                  if (fct_image_reader_read_rows_u8 (r, y, ye, want, strip, &err) != 0)
                    {
                      fprintf (stderr, "%s\n", err.msg);
                      bad++;
                      break;
                    }
                  const float *f = whole.data + (size_t)y * W * want;
                  for (size_t i = 0; i < (size_t)(ye - y) * W * want; i++)
                    bad += (float)strip[i] / 255.0f != f[i];
                }
              CHECK_MSG (bad == 0, "%s: %d of %d channels in strips of %d: %zu codes differ",
                         files[k].name, want, files[k].channels, heights[hi], bad);
              free (strip);
              fct_image_reader_destroy (&r);
            }
          fct_image_free (&whole);
        }
    }
  /* Other types are refused, naming the file. */
  char p[1024];
  path_in (p, sizeof p, "u16.png");
  fct_image_t img;
  REQUIRE (fct_image_alloc (&img, W, H, 3, &err) == 0);
  fill_smooth (&img);
  fct_image_write_opts_t o16 = { FCT_PIX_U16, 0, NULL };
  REQUIRE (fct_image_write (p, &img, &o16, &err) == 0);
  fct_image_reader_t *r = NULL;
  REQUIRE (fct_image_reader_open (p, &r, &err) == 0);
  unsigned char *rows = malloc ((size_t)200 * 3 * 150);
  REQUIRE (rows);
  CHECK (fct_image_reader_read_rows_u8 (r, 0, 1, 3, rows, &err) == -1 && err.code == FCT_EINVAL
         && strstr (err.msg, "u16.png"));
  fct_image_reader_destroy (&r);
  fct_image_free (&img);
  /* Truncated JPEG: the 8-bit rows fail too, then both kinds stay failed. */
  REQUIRE (fct_image_alloc (&img, 200, 150, 3, &err) == 0);
  for (size_t i = 0; i < (size_t)200 * 150 * 3; i++)
    img.data[i] = frand ();
  path_in (p, sizeof p, "u8trunc.jpg");
  fct_image_write_opts_t o8 = { FCT_PIX_U8, 90, NULL };
  fct_err_clear (&err);
  REQUIRE (fct_image_write (p, &img, &o8, &err) == 0);
  truncate_file (p, 0.6);
  REQUIRE (fct_image_reader_open (p, &r, &err) == 0);
  int rc = 0;
  for (int y = 0; y < 150 && rc == 0; y += 10)
    rc = fct_image_reader_read_rows_u8 (r, y, y + 10, 3, rows, &err);
  CHECK_MSG (rc == -1 && err.code == FCT_EFORMAT && strstr (err.msg, "u8trunc.jpg")
                 && strstr (err.msg, "Premature end"),
             "got: %s", err.msg);
  fct_err_clear (&err);
  CHECK (fct_image_reader_read_rows_u8 (r, 0, 10, 3, rows, &err) == -1 && err.code == FCT_EFORMAT);
  fct_err_clear (&err);
  float fl[200 * 3];
  CHECK (fct_image_reader_read_rows (r, 0, 1, 3, fl, &err) == -1 && err.code == FCT_EFORMAT);
  fct_image_reader_destroy (&r);
  free (rows);
  fct_image_free (&img);
}

static void
test_channels (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  /* 1 -> 3 replication. */
  fct_image_t g;
  REQUIRE (fct_image_alloc (&g, 20, 10, 1, &err) == 0);
  for (int i = 0; i < 200; i++)
    g.data[i] = (float)(i % 256) / 255.0f;
  char p[1024];
  path_in (p, sizeof p, "grey.png");
  fct_image_write_opts_t o8 = { FCT_PIX_U8, 0, NULL };
  REQUIRE (fct_image_write (p, &g, &o8, &err) == 0);
  fct_image_t b = { 0 };
  REQUIRE (fct_image_read (p, 3, &b, &err) == 0);
  int rep = b.channels == 3;
  for (int i = 0; i < 200 && rep; i++)
    rep = b.data[3 * i] == g.data[i] && b.data[3 * i + 1] == g.data[i]
          && b.data[3 * i + 2] == g.data[i];
  CHECK (rep);
  fct_image_free (&b);

  /* RGBA asked for 3: alpha dropped, colour not premultiplied. */
  fct_image_t a;
  REQUIRE (fct_image_alloc (&a, 8, 8, 4, &err) == 0);
  for (int i = 0; i < 64; i++)
    {
      a.data[4 * i] = 200.0f / 255;
      a.data[4 * i + 1] = 100.0f / 255;
      a.data[4 * i + 2] = 50.0f / 255;
      a.data[4 * i + 3] = (float)(i * 4) / 255; /* includes alpha 0 */
    }
  path_in (p, sizeof p, "rgba.png");
  REQUIRE (fct_image_write (p, &a, &o8, &err) == 0);
  REQUIRE (fct_image_read (p, 3, &b, &err) == 0);
  int unassoc = b.channels == 3;
  for (int i = 0; i < 64 && unassoc; i++)
    unassoc = b.data[3 * i] == 200.0f / 255 && b.data[3 * i + 1] == 100.0f / 255
              && b.data[3 * i + 2] == 50.0f / 255;
  CHECK (unassoc);
  fct_image_free (&b);
  /* RGBA asked for 1: the first channel. */
  REQUIRE (fct_image_read (p, 1, &b, &err) == 0);
  CHECK (b.channels == 1 && b.data[10] == 200.0f / 255);
  fct_image_free (&b);
  /* RGB asked for 4: refused. */
  path_in (p, sizeof p, "u8.png");
  fct_err_clear (&err);
  CHECK (fct_image_read (p, 4, &b, &err) == -1 && err.code == FCT_EINVAL);
  CHECK (b.data == NULL && strstr (err.msg, "u8.png"));
  fct_image_free (&g);
  fct_image_free (&a);
}

static uint32_t
crc32_png (const unsigned char *p, size_t n)
{
  uint32_t c = 0xffffffffu;
  for (size_t i = 0; i < n; i++)
    {
      c ^= p[i];
      for (int k = 0; k < 8; k++)
        c = (c >> 1) ^ (0xedb88320u & (0u - (c & 1u)));
    }
  return c ^ 0xffffffffu;
}

static void
put32 (unsigned char *p, uint32_t v)
{
  p[0] = (unsigned char)(v >> 24);
  p[1] = (unsigned char)(v >> 16);
  p[2] = (unsigned char)(v >> 8);
  p[3] = (unsigned char)v;
}

static void
test_bad_files (void)
{
  fct_err_t err;
  char p[1024];
  fct_image_reader_t *r = NULL;
  fct_image_t b = { 0 };

  /* Missing. */
  path_in (p, sizeof p, "missing.jpg");
  fct_err_clear (&err);
  CHECK (fct_image_reader_open (p, &r, &err) == -1 && err.code == FCT_ENOENT && r == NULL);
  CHECK (strstr (err.msg, "missing.jpg") != NULL);
  /* Empty. */
  path_in (p, sizeof p, "empty.jpg");
  write_bytes (p, "", 0);
  fct_err_clear (&err);
  CHECK (fct_image_reader_open (p, &r, &err) == -1 && err.code == FCT_EFORMAT);
  CHECK (strstr (err.msg, "empty.jpg") != NULL);
  /* Wrong magic. */
  path_in (p, sizeof p, "text.jpg");
  write_bytes (p, "this is not a JPEG at all\n", 26);
  fct_err_clear (&err);
  CHECK (fct_image_reader_open (p, &r, &err) == -1 && err.code == FCT_EFORMAT);
  CHECK (strstr (err.msg, "text.jpg") != NULL);
  /* A directory. */
  fct_err_clear (&err);
  CHECK (fct_image_reader_open (root, &r, &err) == -1 && err.code != FCT_OK);

  /* Truncated JPEG: the header opens, the decode must fail with
   * FCT_EFORMAT naming the file and libjpeg's warning, not return grey. */
  fct_image_t n;
  fct_err_clear (&err);
  REQUIRE (fct_image_alloc (&n, 200, 150, 3, &err) == 0);
  for (size_t i = 0; i < (size_t)200 * 150 * 3; i++)
    n.data[i] = frand (); /* noise: the compressed data spans the whole file */
  path_in (p, sizeof p, "trunc.jpg");
  fct_image_write_opts_t o8 = { FCT_PIX_U8, 90, NULL };
  REQUIRE (fct_image_write (p, &n, &o8, &err) == 0);
  truncate_file (p, 0.6);
  REQUIRE (fct_image_reader_open (p, &r, &err) == 0);
  float *rows = malloc (sizeof (float) * 200 * 3 * 150);
  REQUIRE (rows);
  int rc = 0;
  for (int y = 0; y < 150 && rc == 0; y += 10)
    rc = fct_image_reader_read_rows (r, y, y + 10, 3, rows, &err);
  CHECK (rc == -1 && err.code == FCT_EFORMAT);
  CHECK_MSG (strstr (err.msg, "trunc.jpg") && strstr (err.msg, "Premature end"), "got: %s",
             err.msg);
  /* Sticky: reading on (even rows before the failure) still fails. */
  fct_err_clear (&err);
  CHECK (fct_image_reader_read_rows (r, 140, 150, 3, rows, &err) == -1 && err.code == FCT_EFORMAT);
  fct_image_reader_destroy (&r);
  fct_err_clear (&err);
  CHECK (fct_image_read (p, 3, &b, &err) == -1 && err.code == FCT_EFORMAT && b.data == NULL);
  /* Cut inside the header: fails at open. */
  truncate_file (p, 0.001);
  fct_err_clear (&err);
  CHECK (fct_image_reader_open (p, &r, &err) == -1 && err.code == FCT_EFORMAT);

  /* Truncated PNG. */
  path_in (p, sizeof p, "trunc.png");
  fct_image_write_opts_t o16 = { FCT_PIX_U16, 0, NULL };
  fct_err_clear (&err);
  REQUIRE (fct_image_write (p, &n, &o16, &err) == 0);
  truncate_file (p, 0.5);
  fct_err_clear (&err);
  CHECK (fct_image_read (p, 3, &b, &err) == -1 && err.code == FCT_EFORMAT && b.data == NULL);
  CHECK (strstr (err.msg, "trunc.png") != NULL);
  free (rows);
  fct_image_free (&n);

  /* Absurd header sizes: a PGM that claims 70000 columns, and a PNG whose
   * IHDR (with a valid CRC) claims 70000 x 70000. */
  path_in (p, sizeof p, "huge.pgm");
  const char pgm[] = "P5\n70000 10\n255\n\x01\x02\x03";
  write_bytes (p, pgm, sizeof pgm - 1);
  fct_err_clear (&err);
  CHECK (fct_image_reader_open (p, &r, &err) == -1 && err.code == FCT_ERANGE);
  CHECK (strstr (err.msg, "huge.pgm") && strstr (err.msg, "70000"));
  /* The PNG: IHDR, a 3-byte IDAT (libpng reads the header up to the first
   * IDAT), IEND; CRCs computed. */
  for (int big = 0; big < 2; big++)
    {
      unsigned char png[8 + 25 + 15 + 12];
      memcpy (png, "\x89PNG\r\n\x1a\n", 8);
      put32 (png + 8, 13);
      memcpy (png + 12, "IHDR", 4);
      put32 (png + 16, big ? 70000 : 60000);
      put32 (png + 20, big ? 70000 : 60000);
      png[24] = big ? 8 : 16; /* bit depth */
      png[25] = big ? 2 : 6;  /* RGB, or RGBA */
      png[26] = png[27] = png[28] = 0;
      put32 (png + 29, crc32_png (png + 12, 17));
      put32 (png + 33, 3);
      memcpy (png + 37, "IDAT\x78\x9c\x00", 7);
      put32 (png + 44, crc32_png (png + 37, 7));
      put32 (png + 48, 0);
      memcpy (png + 52, "IEND", 4);
      put32 (png + 56, crc32_png (png + 52, 4));
      path_in (p, sizeof p, big ? "huge.png" : "hollow.png");
      write_bytes (p, png, sizeof png);
      fct_err_clear (&err);
      if (big)
        {
          /* 70000 x 70000: refused from the header. */
          CHECK_MSG (fct_image_reader_open (p, &r, &err) == -1 && err.code == FCT_ERANGE, "%s",
                     err.msg);
          CHECK (strstr (err.msg, "huge.png") && strstr (err.msg, "70000"));
        }
      else
        {
          /* 60000 x 60000 x 4 x 16-bit (28 GB) within the limits but with no
           * data: opens (nothing image-sized is allocated), and the first
           * strip fails cleanly. */
          REQUIRE (fct_image_reader_open (p, &r, &err) == 0);
          float *two = malloc (sizeof (float) * 60000 * 4 * 2);
          REQUIRE (two);
          CHECK (fct_image_reader_read_rows (r, 0, 2, 4, two, &err) == -1 && err.code == FCT_EFORMAT
                 && strstr (err.msg, "hollow.png"));
          free (two);
          fct_image_reader_destroy (&r);
        }
    }

  /* Writing: unsupported extension and type/format mismatches. */
  fct_image_t s;
  fct_err_clear (&err);
  REQUIRE (fct_image_alloc (&s, 4, 4, 3, &err) == 0);
  struct
  {
    const char *name;
    fct_pixtype_t type;
  } bad[] = { { "out.bmp", FCT_PIX_U8 },  { "noext", FCT_PIX_U8 },    { "out.exr", FCT_PIX_U8 },
              { "out.png", FCT_PIX_F32 }, { "out.jpg", FCT_PIX_U16 }, { "out.tif", FCT_PIX_F16 } };
  for (size_t k = 0; k < sizeof bad / sizeof bad[0]; k++)
    {
      path_in (p, sizeof p, bad[k].name);
      fct_image_write_opts_t o = { bad[k].type, 0, NULL };
      fct_err_clear (&err);
      CHECK_MSG (fct_image_write (p, &s, &o, &err) == -1 && err.code == FCT_EINVAL, "%s",
                 bad[k].name);
      CHECK (strstr (err.msg, bad[k].name) != NULL);
      CHECK (!fct_is_file (p));
    }
  fct_image_write_opts_t q = { FCT_PIX_U8, 101, NULL };
  path_in (p, sizeof p, "q.jpg");
  fct_err_clear (&err);
  CHECK (fct_image_write (p, &s, &q, &err) == -1 && err.code == FCT_EINVAL);
  /* Into a missing directory. */
  path_in (p, sizeof p, "nodir/out.png");
  fct_err_clear (&err);
  CHECK (fct_image_write (p, &s, &o8, &err) == -1 && err.code != FCT_OK);
  CHECK (strstr (err.msg, "out.png") != NULL);
  /* Bad sizes for alloc. */
  fct_image_t z;
  fct_err_clear (&err);
  CHECK (fct_image_alloc (&z, 0, 5, 3, &err) == -1 && z.data == NULL);
  fct_err_clear (&err);
  CHECK (fct_image_alloc (&z, FCT_MAX_DIM + 1, 5, 3, &err) == -1 && err.code == FCT_ERANGE);
  fct_image_free (&s);
}

/* The writer: rows in order, tmp-then-rename, abandoning leaves the old file. */
static void
test_writer (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  char p[1024], tmp[1100];
  path_in (p, sizeof p, "stream.exr");
  snprintf (tmp, sizeof tmp, "%s.tmp", p);
  const int W = 16, H = 50;
  float row[16 * 2 * 10];
  fct_image_writer_t *w = NULL;
  fct_image_write_opts_t o = { FCT_PIX_F32, 0, NULL };
  REQUIRE (fct_image_writer_open (p, W, H, 2, &o, &w, &err) == 0);
  CHECK (fct_is_file (tmp) && !fct_is_file (p));
  for (int y = 0; y < H; y += 10)
    {
      for (int i = 0; i < W * 2 * 10; i++)
        row[i] = (float)(y * 1000 + i);
      CHECK (fct_image_writer_write_rows (w, y, y + 10, row, &err) == 0);
    }
  fct_err_t e2;
  fct_err_clear (&e2);
  CHECK (fct_image_writer_write_rows (w, 0, 1, row, &e2) == -1 && e2.code == FCT_EINVAL);
  CHECK (fct_image_writer_close (&w, &err) == 0 && w == NULL);
  CHECK (fct_is_file (p) && !fct_is_file (tmp));
  fct_image_t b = { 0 };
  REQUIRE (fct_image_read (p, 0, &b, &err) == 0);
  CHECK (b.channels == 2 && b.data[(size_t)49 * W * 2 + 3] == (float)(40000 + 9 * W * 2 + 3));
  fct_image_free (&b);

  /* Out of order rows are refused. */
  REQUIRE (fct_image_writer_open (p, W, H, 2, &o, &w, &err) == 0);
  fct_err_clear (&e2);
  CHECK (fct_image_writer_write_rows (w, 10, 20, row, &e2) == -1 && e2.code == FCT_EINVAL);
  /* Closing an incomplete image fails and leaves the old file intact. */
  CHECK (fct_image_writer_write_rows (w, 0, 10, row, &err) == 0);
  fct_err_clear (&e2);
  CHECK (fct_image_writer_close (&w, &e2) == -1 && e2.code == FCT_EINVAL && w == NULL);
  CHECK (strstr (e2.msg, "10 of 50") != NULL);
  CHECK (!fct_is_file (tmp));
  REQUIRE (fct_image_read (p, 0, &b, &err) == 0);
  CHECK (b.data[(size_t)49 * W * 2 + 3] == (float)(40000 + 9 * W * 2 + 3));
  fct_image_free (&b);
  /* Destroy abandons the tmp file. */
  REQUIRE (fct_image_writer_open (p, W, H, 2, &o, &w, &err) == 0);
  CHECK (fct_image_writer_write_rows (w, 0, 10, row, &err) == 0);
  fct_image_writer_destroy (&w);
  CHECK (w == NULL && !fct_is_file (tmp) && fct_is_file (p));
  fct_image_writer_destroy (&w); /* NULL is fine */
  CHECK (err.code == FCT_OK);
}

/* A 4000 x 3000 RGB JPEG (36 MB as 8-bit, 144 MB as float) written and read
 * in 32-row strips: the peak RSS may grow by at most 12 MB, a third of the
 * 8-bit image, so decoding or buffering the whole image would fail this.
 * Measured here: a few MB.  Skipped under AddressSanitizer, whose shadow
 * memory and quarantine make RSS meaningless. */
static void
test_streaming_memory (void)
{
#if defined(__SANITIZE_ADDRESS__)
  printf ("streaming memory check skipped under AddressSanitizer\n");
  return;
#else
  fct_err_t err;
  fct_err_clear (&err);
  const int W = 4000, H = 3000, S = 32;
  char p[1024];
  path_in (p, sizeof p, "big.jpg");
  float *strip = malloc (sizeof (float) * W * 3 * S);
  REQUIRE (strip);
  for (size_t i = 0; i < (size_t)W * 3 * S; i++)
    strip[i] = 0.5f;
  /* JPEG writing goes through the image module, whose first use loads
   * OpenImageIO's libraries (~120 MB of RSS): load them before the
   * baseline so that only the streaming is measured. */
  CHECK (fct_image_preload (&err) == 0);
  fct_err_clear (&err);
  size_t base = fct_peak_rss_bytes ();
  fct_image_writer_t *w = NULL;
  fct_image_write_opts_t o = { FCT_PIX_U8, 85, NULL };
  REQUIRE (fct_image_writer_open (p, W, H, 3, &o, &w, &err) == 0);
  for (int y = 0; y < H; y += S)
    {
      int ye = y + S < H ? y + S : H;
      for (int i = 0; i < W * 3 * (ye - y); i += 3)
        {
          int x = (i / 3) % W, yy = y + (i / 3) / W;
          strip[i] = (float)((x ^ yy) & 255) / 255.0f;
          strip[i + 1] = (float)(x % 256) / 255.0f;
          strip[i + 2] = (float)(yy % 256) / 255.0f;
        }
      REQUIRE (fct_image_writer_write_rows (w, y, ye, strip, &err) == 0);
    }
  REQUIRE (fct_image_writer_close (&w, &err) == 0);
  size_t after_write = fct_peak_rss_bytes ();
  fct_image_reader_t *r = NULL;
  REQUIRE (fct_image_reader_open (p, &r, &err) == 0);
  double sum = 0;
  for (int y = 0; y < H; y += S)
    {
      int ye = y + S < H ? y + S : H;
      REQUIRE (fct_image_reader_read_rows (r, y, ye, 3, strip, &err) == 0);
      sum += strip[0];
    }
  fct_image_reader_destroy (&r);
  size_t after_read = fct_peak_rss_bytes ();
  free (strip);
  printf ("streaming 4000x3000 JPEG: peak RSS +%.1f MB writing, +%.1f MB reading "
          "(8-bit image is 36 MB)\n",
          (after_write - base) / 1048576.0, (after_read - after_write) / 1048576.0);
  if (base == 0)
    SKIP ("no VmHWM in /proc/self/status");
  CHECK (after_write - base < (size_t)12 << 20);
  CHECK (after_read - base < (size_t)12 << 20);
  CHECK (sum > 0);
#endif
}

/* Tiled TIFF and EXR (common from other imaging software) cannot be read by
 * scanline; the adapter reads bands of tiles.  The tiled files come from our
 * own tiled writer, fed in 50-row strips that do not line up with the
 * 64-row bands; 300 x 200 with 64 x 64 tiles leaves partial tiles at the
 * right and bottom.  That the files really are tiled is checked in their
 * bytes (TIFF tag 322 TileWidth; the EXR "tiles" attribute).  Whole and
 * strip reads must equal the scanline file's exactly: same numbers, other
 * layout. */
static bool
is_tiled_file (const char *path, bool exr)
{
  FILE *f = fopen (path, "rb");
  if (!f)
    return false;
  unsigned char buf[4096];
  size_t n = fread (buf, 1, sizeof buf, f);
  fclose (f);
  if (exr)
    {
      const char key[] = "tiles\0tiledesc"; /* attribute name, then type name */
      for (size_t i = 0; i + sizeof key - 1 <= n; i++)
        if (!memcmp (buf + i, key, sizeof key - 1))
          return true;
      return false;
    }
  if (n < 8 || memcmp (buf, "II*\0", 4) != 0)
    return false; /* our writer makes little-endian TIFF on x86 */
  size_t ifd = buf[4] | buf[5] << 8 | (size_t)buf[6] << 16 | (size_t)buf[7] << 24;
  if (ifd + 2 > n)
    return false;
  size_t count = buf[ifd] | buf[ifd + 1] << 8;
  for (size_t i = 0; i < count && ifd + 2 + 12 * i + 2 <= n; i++)
    {
      const unsigned char *e = buf + ifd + 2 + 12 * i;
      if ((e[0] | e[1] << 8) == 322)
        return true;
    }
  return false;
}

/* Moves the data window of an uncompressed scanline EXR of `height` lines
 * by (dx, dy), in place.  Returns false if the layout is not the expected
 * one (which fails the test rather than testing nothing). */
static bool
shift_exr_window (const char *path, int dx, int dy, int height)
{
  char *d = NULL;
  size_t n = 0;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_read_file (path, 1 << 24, &d, &n, &err) != 0)
    return false;
  bool ok = false;
  const char key[] = "dataWindow\0box2i\0";
  size_t at = 0;
  for (size_t i = 8; i + sizeof key - 1 + 20 <= n; i++)
    if (!memcmp (d + i, key, sizeof key - 1))
      {
        at = i + sizeof key - 1 + 4; /* after the attribute size */
        break;
      }
  /* The header ends with a NUL after the last attribute; the offset table
   * (height uint64) follows.  Find it as the byte after "\0\0" that ends
   * the last attribute: simplest is to search for the first offset, which
   * points just past the table. */
  if (at)
    {
      int32_t box[4];
      memcpy (box, d + at, 16);
      box[0] += dx, box[1] += dy, box[2] += dx, box[3] += dy;
      memcpy (d + at, box, 16);
      for (size_t t = at + 16; t + 8 * (size_t)height <= n; t++)
        {
          uint64_t first;
          memcpy (&first, d + t, 8);
          if (d[t - 1] == '\0' && first == t + 8 * (size_t)height)
            {
              ok = true;
              for (int y = 0; y < height && ok; y++)
                {
                  uint64_t off;
                  memcpy (&off, d + t + 8 * (size_t)y, 8);
                  if (off + 4 > n)
                    {
                      ok = false;
                      break;
                    }
                  int32_t line;
                  memcpy (&line, d + off, 4);
                  ok = line == y;
                  line += dy;
                  memcpy (d + off, &line, 4);
                }
              break;
            }
        }
    }
  if (ok)
    ok = fct_write_file (path, d, n, &err) == 0;
  free (d);
  return ok;
}

static void
test_tiled (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  fct_image_t img;
  REQUIRE (fct_image_alloc (&img, 300, 200, 3, &err) == 0);
  fill_smooth (&img);
  struct
  {
    const char *scan, *tiled;
    fct_pixtype_t type;
  } files[] = { { "scan16.tif", "tiled16.tif", FCT_PIX_U16 },
                { "scanh.exr", "tiledh.exr", FCT_PIX_F16 } };
  for (size_t k = 0; k < 2; k++)
    {
      char ps[1024], pt[1024];
      path_in (ps, sizeof ps, files[k].scan);
      path_in (pt, sizeof pt, files[k].tiled);
      fct_image_write_opts_t o = { files[k].type, 0, NULL };
      REQUIRE (fct_image_write (ps, &img, &o, &err) == 0);
      fct_image_writer_t *w = NULL;
      REQUIRE (fct_image_writer_open_tiled (pt, 300, 200, 3, &o, 64, &w, &err) == 0);
      for (int y = 0; y < 200; y += 50)
        REQUIRE (fct_image_writer_write_rows (w, y, y + 50, img.data + (size_t)y * 300 * 3, &err)
                 == 0);
      REQUIRE (fct_image_writer_close (&w, &err) == 0);
      CHECK_MSG (is_tiled_file (pt, k == 1), "%s is not tiled", pt);
      CHECK (!is_tiled_file (ps, k == 1));
      fct_image_t a = { 0 }, b = { 0 };
      REQUIRE (fct_image_read (ps, 3, &a, &err) == 0);
      if (fct_image_read (pt, 3, &b, &err) != 0)
        {
          CHECK_MSG (0, "%s: %s", files[k].tiled, err.msg);
          fct_image_free (&a);
          continue;
        }
      CHECK_MSG (memcmp (a.data, b.data, sizeof (float) * 300 * 200 * 3) == 0, "%s differs from %s",
                 files[k].tiled, files[k].scan);
      /* Strips of 7 rows cross the 64-row bands at odd places. */
      fct_image_reader_t *r = NULL;
      REQUIRE (fct_image_reader_open (pt, &r, &err) == 0);
      float strip[300 * 3 * 7];
      int same = 1;
      for (int y = 0; y < 200 && same; y += 7)
        {
          int ye = y + 7 < 200 ? y + 7 : 200;
          REQUIRE (fct_image_reader_read_rows (r, y, ye, 3, strip, &err) == 0);
          same = memcmp (strip, a.data + (size_t)y * 300 * 3, sizeof (float) * 300 * 3 * (ye - y))
                 == 0;
        }
      CHECK_MSG (same, "%s: strips differ", files[k].tiled);
      /* Back to an earlier band, then one row of the last (partial) band. */
      REQUIRE (fct_image_reader_read_rows (r, 3, 4, 3, strip, &err) == 0);
      CHECK (memcmp (strip, a.data + (size_t)3 * 300 * 3, sizeof (float) * 300 * 3) == 0);
      REQUIRE (fct_image_reader_read_rows (r, 199, 200, 3, strip, &err) == 0);
      CHECK (memcmp (strip, a.data + (size_t)199 * 300 * 3, sizeof (float) * 300 * 3) == 0);
      fct_image_reader_destroy (&r);
      /* A data window that does not start at (0, 0): EXR carries one (the
       * usual case for renders); the data window is the image, so the
       * pixels equal the original's.  The file is our own uncompressed
       * scanline EXR with its dataWindow moved by (+10, +20) in place
       * (OpenEXR 2.0 layout: the box2i attribute, and the y that starts
       * each one-line block listed in the offset table). */
      if (k == 1)
        {
          char po[1024];
          path_in (po, sizeof po, "origin.exr");
          fct_image_write_opts_t raw_exr = { FCT_PIX_F16, 0, "none" };
          REQUIRE (fct_image_write (po, &img, &raw_exr, &err) == 0);
          REQUIRE (shift_exr_window (po, 10, 20, 200));
          fct_image_t og = { 0 };
          if (fct_image_read (po, 3, &og, &err) == 0)
            CHECK_MSG (og.width == 300 && og.height == 200
                           && memcmp (og.data, a.data, sizeof (float) * 300 * 200 * 3) == 0,
                       "%s: data window with an origin read wrong", po);
          else
            CHECK_MSG (0, "%s: %s", po, err.msg);
          fct_image_free (&og);
        }
      fct_image_free (&a);
      fct_image_free (&b);
    }
  /* Tiles only for TIFF and EXR, sides a multiple of 16. */
  char p[1024];
  fct_image_writer_t *w = NULL;
  fct_image_write_opts_t o8 = { FCT_PIX_U8, 0, NULL };
  path_in (p, sizeof p, "tiled.png");
  fct_err_clear (&err);
  CHECK (fct_image_writer_open_tiled (p, 300, 200, 3, &o8, 64, &w, &err) == -1
         && err.code == FCT_EINVAL && w == NULL);
  path_in (p, sizeof p, "tiled.tif");
  fct_err_clear (&err);
  CHECK (fct_image_writer_open_tiled (p, 300, 200, 3, &o8, 40, &w, &err) == -1
         && err.code == FCT_EINVAL && strstr (err.msg, "multiple of 16"));
  fct_image_free (&img);
}

/* PNG through Facture's own encoder (common/src/png_write.c), read back by
 * OpenImageIO's PNG reader (libpng, which checks every chunk's CRC and the
 * zlib stream's Adler-32): exact codes for 8 and 16 bits, 1-4 channels,
 * odd sizes, zlib levels 0 (stored), 1 and 9 (Up filter + deflate).  A
 * 300 x 1200 RGBA 16-bit image spans several 1 MiB IDAT chunks and several
 * deflate batches.  Level 0 must store (file at least the raw size), level
 * 9 must compress a smooth image below half of it. */
static void
test_png_encoder (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  const struct
  {
    int w, h;
  } sizes[] = { { 1, 1 }, { 37, 23 }, { 300, 1200 } };
  const char *levels[] = { "0", "1", "9" };
  int files = 0;
  for (size_t s = 0; s < sizeof sizes / sizeof sizes[0]; s++)
    for (int ch = 1; ch <= 4; ch++)
      for (int bits = 8; bits <= 16; bits += 8)
        for (size_t l = 0; l < 3; l++)
          {
            int W = sizes[s].w, H = sizes[s].h;
            if (W == 300 && (ch != 4 || bits != 16)) /* the big one once per level */
              continue;
            fct_image_t img = { 0 }, back = { 0 };
            REQUIRE (fct_image_alloc (&img, W, H, ch, &err) == 0);
            size_t n = (size_t)W * H * ch;
            if (l == 2)
              fill_smooth (&img);
            else
              for (size_t i = 0; i < n; i++)
                img.data[i] = 1.2f * frand () - 0.1f; /* outside [0, 1] clamps */
            char name[64], p[1024];
            snprintf (name, sizeof name, "enc_%dx%d_%d_%d_%s.png", W, H, ch, bits, levels[l]);
            path_in (p, sizeof p, name);
            fct_image_write_opts_t o = { bits == 8 ? FCT_PIX_U8 : FCT_PIX_U16, 0, levels[l] };
            if (fct_image_write (p, &img, &o, &err) != 0)
              {
                CHECK_MSG (0, "%s: %s", name, err.msg);
                fct_image_free (&img);
                continue;
              }
            const float q = bits == 8 ? 255.0f : 65535.0f;
            if (fct_image_read (p, 0, &back, &err) != 0)
              CHECK_MSG (0, "%s: read back: %s", name, err.msg);
            else if (back.width != W || back.height != H || back.channels != ch)
              CHECK_MSG (0, "%s: read back as %dx%dx%d", name, back.width, back.height,
                         back.channels);
            else
              {
                /* The reader hands grey + alpha over as grey in every
                 * channel (image.h): there only channel 0 is compared, and
                 * alpha is checked by the RGBA files. */
                size_t bad = 0;
                for (size_t i = 0; i < n; i++)
                  {
                    if (ch == 2 && i % 2 == 1)
                      continue;
                    float v = img.data[i] > 0.0f ? (img.data[i] < 1.0f ? img.data[i] : 1.0f) : 0.0f;
                    if (back.data[i] != (float)lrintf (v * q) / q)
                      bad++;
                  }
                CHECK_MSG (bad == 0, "%s: %zu of %zu samples differ", name, bad, n);
              }
            off_t raw = (off_t)n * (bits / 8);
            if (l == 0)
              CHECK_MSG (file_size (p) > raw, "%s: %lld bytes for %lld raw: not stored", name,
                         (long long)file_size (p), (long long)raw);
            /* Bounds from measured sizes on fill_smooth: 8-bit 0.2-0.3 of
             * raw; 16-bit 0.6-0.85 on the small images (the low bytes of
             * a sine are not smooth at this scale), so only the large one
             * is held to 0.8. */
            if (l == 2 && n >= (bits == 8 ? 1000u : 100000u))
              CHECK_MSG (file_size (p) < (bits == 8 ? raw / 2 : raw * 4 / 5),
                         "%s: %lld bytes for %lld raw: not deflated", name,
                         (long long)file_size (p), (long long)raw);
            files++;
            fct_image_free (&img);
            fct_image_free (&back);
          }
  CHECK (files == 2 * 4 * 2 * 3 + 3);
  printf ("png encoder: %d files read back\n", files);

  /* A level that is not one digit is refused before any file exists. */
  fct_image_t s = { 0 };
  REQUIRE (fct_image_alloc (&s, 8, 8, 3, &err) == 0);
  char p[1024], tmp[1100];
  path_in (p, sizeof p, "enc_bad_level.png");
  const char *bad[] = { "fast", "10", "", "-1" };
  for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++)
    {
      fct_image_write_opts_t o = { FCT_PIX_U16, 0, bad[i] };
      fct_err_clear (&err);
      CHECK_MSG (fct_image_write (p, &s, &o, &err) == -1 && err.code == FCT_EINVAL
                     && strstr (err.msg, "zlib level") && !fct_is_file (p),
                 "compression \"%s\": %s", bad[i], err.msg);
    }
  /* Abandoned after some rows: neither the file nor its tmp remain. */
  snprintf (tmp, sizeof tmp, "%s.tmp", p);
  fct_image_writer_t *w = NULL;
  fct_image_write_opts_t o16 = { FCT_PIX_U16, 0, "0" };
  REQUIRE (fct_image_writer_open (p, 8, 8, 3, &o16, &w, &err) == 0);
  CHECK (fct_is_file (tmp));
  CHECK (fct_image_writer_write_rows (w, 0, 4, s.data, &err) == 0);
  fct_err_t e2;
  fct_err_clear (&e2);
  CHECK (fct_image_writer_close (&w, &e2) == -1 && e2.code == FCT_EINVAL && w == NULL);
  CHECK (!fct_is_file (p) && !fct_is_file (tmp));
  fct_image_free (&s);
}

/* fct_image_writer_set_srgb: linear values stored as sRGB codes through the
 * writer's table, against the exact curve (fct_linear_to_srgb, rounded).
 * Values: a ramp over [0, 1] dense near black (where the curve is steep),
 * random values, the knee (0.0031308), and out-of-range / NaN values that
 * clamp.  Tolerance: at most one code anywhere, and at most 0.2 % of the
 * values one code off: the table's interpolation error is below 0.005 of a
 * 16-bit code (image_oiio.cpp), so only values within 0.005 of a half-code
 * can round the other way (1 % at the very most; measured far fewer). */
static void
test_srgb_writer (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  const int W = 512, H = 64;
  fct_image_t img = { 0 };
  REQUIRE (fct_image_alloc (&img, W, H, 1, &err) == 0);
  size_t n = (size_t)W * H;
  for (size_t i = 0; i < n; i++)
    {
      float t = (float)i / (float)(n - 1);
      img.data[i] = i % 2 ? frand () : t * t * t; /* t^3: dense near 0 */
    }
  const float special[] = { 0.0f,  1.0f,  0.0031308f, 0.0031307f, 1e-9f,     4.7e-7f,
                            6e-7f, -0.5f, 2.0f,       NAN,        0.999999f, 0.5f };
  for (size_t i = 0; i < sizeof special / sizeof special[0]; i++)
    img.data[i * 7] = special[i];
  for (int bits = 8; bits <= 16; bits += 8)
    {
      char p[1024];
      path_in (p, sizeof p, bits == 8 ? "srgb8.png" : "srgb16.png");
      fct_image_write_opts_t o = { bits == 8 ? FCT_PIX_U8 : FCT_PIX_U16, 0, "0" };
      fct_image_writer_t *w = NULL;
      REQUIRE (fct_image_writer_open (p, W, H, 1, &o, &w, &err) == 0);
      REQUIRE (fct_image_writer_set_srgb (w, &err) == 0);
      REQUIRE (fct_image_writer_write_rows (w, 0, H, img.data, &err) == 0);
      fct_err_t e2;
      fct_err_clear (&e2);
      CHECK (fct_image_writer_set_srgb (w, &e2) == -1 && e2.code == FCT_EINVAL);
      REQUIRE (fct_image_writer_close (&w, &err) == 0);
      fct_image_t back = { 0 };
      REQUIRE (fct_image_read (p, 1, &back, &err) == 0);
      const float q = bits == 8 ? 255.0f : 65535.0f;
      size_t off = 0;
      long worst = 0;
      for (size_t i = 0; i < n; i++)
        {
          float v = img.data[i];
          v = v > 0.0f ? (v < 1.0f ? v : 1.0f) : 0.0f;
          long want = lrintf (fct_linear_to_srgb (v) * q);
          long got = lrintf (back.data[i] * q);
          long d = labs (got - want);
          worst = d > worst ? d : worst;
          off += d != 0;
        }
      CHECK_MSG (worst <= 1, "%d-bit sRGB: a code %ld off", bits, worst);
      CHECK_MSG (off * 500 <= n, "%d-bit sRGB: %zu of %zu codes off by one", bits, off, n);
      CHECK (lrintf (back.data[0] * q) == 0 && lrintf (back.data[7] * q) == (long)q);
      printf ("srgb %d-bit: %zu of %zu codes one off the exact curve\n", bits, off, n);
      fct_image_free (&back);
    }
  /* Float outputs stay linear. */
  char p[1024];
  path_in (p, sizeof p, "srgb.exr");
  fct_image_write_opts_t of = { FCT_PIX_F32, 0, NULL };
  fct_image_writer_t *w = NULL;
  REQUIRE (fct_image_writer_open (p, W, H, 1, &of, &w, &err) == 0);
  fct_err_clear (&err);
  CHECK (fct_image_writer_set_srgb (w, &err) == -1 && err.code == FCT_EINVAL);
  fct_image_writer_destroy (&w);
  fct_image_free (&img);
}

/* Half-float EXR stores the nearest half, ties to even (OpenEXR's rule;
 * the writer converts with F16C where the CPU has it): values across the
 * whole half range and beyond, exact ties, subnormals, signed zeros,
 * infinities and NaN, written uncompressed and read back, against a
 * reference rounding done here in float arithmetic (exact: the scale is a
 * power of two and nearbyintf rounds ties to even).  Bit-exact: no
 * tolerance. */
static float
ref_half (float f)
{
  if (isnan (f) || isinf (f))
    return f;
  float a = fabsf (f);
  if (a >= 65520.0f) /* half-way from 65504 to 65536 and beyond: infinity */
    return copysignf (INFINITY, f);
  int e;
  (void)frexpf (a, &e);                                       /* a in [2^(e-1), 2^e) */
  float q = a >= 0x1p-14f ? ldexpf (1.0f, e - 11) : 0x1p-24f; /* 11 bits, or subnormal step */
  return copysignf (nearbyintf (a / q) * q, f);
}

/* Zeroes the value of an EXR header's capDate attribute (name, type
 * "string", 4-byte little-endian size, then the value), if there is one. */
static void
blank_cap_date (char *b, size_t n)
{
  static const char key[] = "capDate\0string\0";
  const size_t k = sizeof key - 1;
  for (size_t i = 0; i + k + 4 <= n; i++)
    if (!memcmp (b + i, key, k))
      {
        const unsigned char *z = (const unsigned char *)b + i + k;
        size_t v = (size_t)z[0] | (size_t)z[1] << 8 | (size_t)z[2] << 16 | (size_t)z[3] << 24;
        if (i + k + 4 + v <= n)
          memset (b + i + k + 4, 0, v);
        return;
      }
}

/* fct_image_writer_set_scratch: the same bytes as a durable write (only
 * the fsyncs go), renamed into place with no .tmp left, and refused after
 * the first rows.  That the fsyncs really go is what bench_farm (c)
 * measures (docs/farm.md); a test here could only count system calls. */
static void
test_scratch_writer (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  const int W = 96, H = 40;
  fct_image_t img = { 0 };
  REQUIRE (fct_image_alloc (&img, W, H, 3, &err) == 0);
  for (size_t i = 0; i < (size_t)W * H * 3; i++)
    img.data[i] = frand ();
  const char *names[2] = { "scratch.exr", "scratch.png" };
  for (int f = 0; f < 2; f++)
    {
      fct_image_write_opts_t o = { f ? FCT_PIX_U16 : FCT_PIX_F16, 0, f ? "0" : "none" };
      char *bytes[2] = { NULL, NULL };
      size_t len[2] = { 0, 0 };
      for (int scratch = 0; scratch < 2; scratch++)
        {
          char p[1024], tmp[1100];
          path_in (p, sizeof p, names[f]);
          snprintf (tmp, sizeof tmp, "%s.tmp", p);
          fct_image_writer_t *w = NULL;
          REQUIRE (fct_image_writer_open (p, W, H, 3, &o, &w, &err) == 0);
          if (scratch)
            REQUIRE (fct_image_writer_set_scratch (w, &err) == 0);
          REQUIRE (fct_image_writer_write_rows (w, 0, H / 2, img.data, &err) == 0);
          fct_err_t e2;
          fct_err_clear (&e2);
          CHECK (fct_image_writer_set_scratch (w, &e2) == -1 && e2.code == FCT_EINVAL
                 && strstr (e2.msg, names[f]));
          REQUIRE (
              fct_image_writer_write_rows (w, H / 2, H, img.data + (size_t)W * 3 * (H / 2), &err)
              == 0);
          REQUIRE (fct_image_writer_close (&w, &err) == 0);
          CHECK (access (tmp, F_OK) != 0);
          REQUIRE (fct_read_file (p, 1 << 24, &bytes[scratch], &len[scratch], &err) == 0);
        }
      /* An EXR header holds the time of writing to the second (capDate):
       * two writes a second boundary apart differ there and nowhere else. */
      for (int k = 0; k < 2 && !f; k++)
        blank_cap_date (bytes[k], len[k]);
      CHECK_MSG (len[0] == len[1] && len[0] > 0 && !memcmp (bytes[0], bytes[1], len[0]),
                 "%s: the scratch write differs from the durable one", names[f]);
      free (bytes[0]);
      free (bytes[1]);
    }
  fct_err_t e3;
  fct_err_clear (&e3);
  CHECK (fct_image_writer_set_scratch (NULL, &e3) == -1 && e3.code == FCT_EINVAL);
  fct_image_free (&img);
}

static void
test_half_rounding (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  const int W = 257, H = 8; /* a width that is not a multiple of 8: the tail path */
  fct_image_t img = { 0 }, back = { 0 };
  REQUIRE (fct_image_alloc (&img, W, H, 1, &err) == 0);
  size_t n = (size_t)W * H, k = 0;
  const float special[]
      = { 0.0f,       -0.0f,    65504.0f,        65519.99f,       65520.0f, 1e6f,
          -1e6f,      INFINITY, -INFINITY,       0x1p-14f,        0x1p-24f, 0x1p-25f,
          0x1.8p-25f, 0x1p-26f, 1.0f + 0x1p-11f, 1.0f + 0x3p-11f, 2048.5f,  2049.5f,
          1e-30f };
  for (size_t i = 0; i < sizeof special / sizeof special[0]; i++)
    img.data[k++] = special[i];
  for (; k < n; k++)
    {
      /* magnitudes 2^-30 .. 2^17, either sign; every third an exact tie */
      float m = 1.0f + frand ();
      int e = (int)(frand () * 48.0f) - 30;
      float v = ldexpf (m, e);
      if (k % 3 == 0 && fabsf (v) >= 0x1p-14f && fabsf (v) < 65504.0f)
        {
          int ee;
          (void)frexpf (v, &ee);
          float q = ldexpf (1.0f, ee - 11);
          v = (floorf (v / q) + 0.5f) * q; /* half-way between two halves */
        }
      img.data[k] = k % 2 ? -v : v;
    }
  img.data[n - 1] = NAN;
  char p[1024];
  path_in (p, sizeof p, "half_rounding.exr");
  fct_image_write_opts_t o = { FCT_PIX_F16, 0, "none" };
  REQUIRE (fct_image_write (p, &img, &o, &err) == 0);
  REQUIRE (fct_image_read (p, 1, &back, &err) == 0);
  size_t bad = 0;
  for (size_t i = 0; i < n; i++)
    {
      float want = ref_half (img.data[i]), got = back.data[i];
      bool same = isnan (want) ? isnan (got) : (got == want && signbit (got) == signbit (want));
      if (!same && bad++ < 5)
        fprintf (stderr, "half of %a: got %a, want %a\n", img.data[i], got, want);
    }
  CHECK_MSG (bad == 0, "half EXR: %zu of %zu values not the nearest half (ties to even)", bad, n);
  fct_image_free (&img);
  fct_image_free (&back);
}

/* ------------------------------------------------------ the own backend */

/* All rows of path as 8-bit codes (want channels) by one backend:
 * FCT_IMAGE_NATIVE=0 sends every call to the module.  Caller frees. */
static unsigned char *
codes_of (const char *path, int want, bool module, int *w, int *h, fct_image_info_t *info)
{
  fct_err_t err;
  fct_err_clear (&err);
  if (module)
    setenv ("FCT_IMAGE_NATIVE", "0", 1);
  fct_image_reader_t *r = NULL;
  REQUIRE_MSG (fct_image_reader_open (path, &r, &err) == 0, "%s", err.msg);
  unsetenv ("FCT_IMAGE_NATIVE");
  *info = *fct_image_reader_info (r);
  *w = info->width;
  *h = info->height;
  unsigned char *c = malloc ((size_t)*w * *h * want);
  REQUIRE (c);
  for (int y = 0; y < *h; y += 13) /* strips of 13 rows */
    {
      int ye = y + 13 < *h ? y + 13 : *h;
      REQUIRE_MSG (fct_image_reader_read_rows_u8 (r, y, ye, want, c + (size_t)y * *w * want, &err)
                       == 0,
                   "%s", err.msg);
    }
  fct_image_reader_destroy (&r);
  return c;
}

static bool
same_files (const char *a, const char *b)
{
  fct_err_t err;
  fct_err_clear (&err);
  char *x = NULL, *y = NULL;
  size_t nx = 0, ny = 0;
  REQUIRE (fct_read_file (a, 1 << 26, &x, &nx, &err) == 0);
  REQUIRE (fct_read_file (b, 1 << 26, &y, &ny, &err) == 0);
  bool same = nx == ny && memcmp (x, y, nx) == 0;
  free (x);
  free (y);
  return same;
}

/* Facture's own backend (image_native.c) against the module on the same
 * files, the module's answers the reference: JPEG decoded to the same
 * codes (colour and grey, all channel counts, strips, a restart), PNG maps
 * byte for byte, uncompressed EXR maps to the same values, and the scalar
 * half conversion equal to F16C's (or to the reference rounding). */
static void
test_native_backend (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  const int W = 301, H = 203; /* odd sizes: partial MCUs and 8-value tails */
  const struct
  {
    const char *name;
    int channels;
  } jp[] = { { "nat_rgb.jpg", 3 }, { "nat_grey.jpg", 1 } };
  for (size_t k = 0; k < 2; k++)
    {
      char p[1024];
      path_in (p, sizeof p, jp[k].name);
      fct_image_t img;
      REQUIRE (fct_image_alloc (&img, W, H, jp[k].channels, &err) == 0);
      fill_smooth (&img);
      for (size_t i = 0; i < (size_t)W * H * jp[k].channels; i++)
        img.data[i] = fct_conv_clamp01 (img.data[i] + 0.2f * (frand () - 0.5f)); /* texture */
      fct_image_write_opts_t o = { FCT_PIX_U8, 90, NULL };
      REQUIRE (fct_image_write (p, &img, &o, &err) == 0);
      fct_image_free (&img);
      for (int want = 1; want <= 3; want++)
        {
          int w1, h1, w2, h2;
          fct_image_info_t i1, i2;
          unsigned char *a = codes_of (p, want, true, &w1, &h1, &i1);
          unsigned char *b = codes_of (p, want, false, &w2, &h2, &i2);
          CHECK (w1 == w2 && h1 == h2 && i1.channels == i2.channels && i1.type == i2.type
                 && !strcmp (i1.format, i2.format) && i1.is_raw == i2.is_raw);
          CHECK_MSG (w1 == w2 && h1 == h2 && memcmp (a, b, (size_t)w1 * h1 * want) == 0,
                     "%s, %d channels: the own reader's codes differ from the module's", jp[k].name,
                     want);
          /* A restart (rows already passed) and a skip. */
          fct_image_reader_t *r = NULL;
          REQUIRE (fct_image_reader_open (p, &r, &err) == 0);
          unsigned char row[301 * 3 * 10];
          const int starts[] = { 100, 0, 150, 20 };
          for (int s = 0; s < 4; s++)
            {
              REQUIRE (fct_image_reader_read_rows_u8 (r, starts[s], starts[s] + 10, want, row, &err)
                       == 0);
              CHECK_MSG (memcmp (row, a + (size_t)starts[s] * W * want, (size_t)W * want * 10) == 0,
                         "%s: rows from %d after a restart or skip", jp[k].name, starts[s]);
            }
          fct_image_reader_destroy (&r);
          free (a);
          free (b);
        }
    }

  /* The JPEG variants cameras and tools write, made from nat_rgb.jpg by
   * libjpeg-turbo's own tools (libjpeg-turbo-progs; skipped, saying so,
   * without them): progressive, restart markers, grey, a crop that ends
   * inside an MCU, 4:4:4 and 4:2:2 sampling, arithmetic coding. */
  if (system ("command -v jpegtran >/dev/null && command -v cjpeg >/dev/null && command -v "
              "djpeg >/dev/null")
      != 0)
    printf ("own backend: JPEG variants skipped (no jpegtran/cjpeg/djpeg: install "
            "libjpeg-turbo-progs)\n");
  else
    {
      /* name, the command before the source, the command after it */
      static const char *const variant[][3] = {
        { "nat_prog.jpg", "jpegtran -progressive", "" },
        { "nat_rst.jpg", "jpegtran -restart 2", "" },
        { "nat_gray.jpg", "jpegtran -grayscale", "" },
        { "nat_crop.jpg", "jpegtran -crop 133x71+5+7", "" },
        { "nat_444.jpg", "djpeg -ppm", "| cjpeg -sample 1x1 -quality 95" },
        { "nat_422.jpg", "djpeg -ppm", "| cjpeg -sample 2x1" },
        { "nat_arith.jpg", "djpeg -ppm", "| cjpeg -arithmetic" },
      };
      char src[1024];
      path_in (src, sizeof src, "nat_rgb.jpg");
      for (size_t v = 0; v < sizeof variant / sizeof variant[0]; v++)
        {
          char p[1024], cmd[3000];
          path_in (p, sizeof p, variant[v][0]);
          snprintf (cmd, sizeof cmd, "%s '%s' %s > '%s'", variant[v][1], src, variant[v][2], p);
          REQUIRE_MSG (system (cmd) == 0, "%s", cmd);
          int w1, h1, w2, h2;
          fct_image_info_t i1, i2;
          unsigned char *a = codes_of (p, 1, true, &w1, &h1, &i1);
          unsigned char *b = codes_of (p, 1, false, &w2, &h2, &i2);
          CHECK_MSG (w1 == w2 && h1 == h2 && i1.channels == i2.channels
                         && memcmp (a, b, (size_t)w1 * h1) == 0,
                     "%s: the own reader differs from the module", variant[v][0]);
          free (a);
          free (b);
        }
    }

  /* Maps written by each backend. */
  const int MW = 67, MH = 41;
  for (int ch = 1; ch <= 4; ch++)
    {
      if (ch == 2)
        continue; /* two-channel EXR goes to the module */
      fct_image_t img;
      REQUIRE (fct_image_alloc (&img, MW, MH, ch, &err) == 0);
      for (size_t i = 0; i < (size_t)MW * MH * ch; i++)
        img.data[i] = 1.2f * frand () - 0.1f; /* beyond [0, 1] both ways */
      img.data[0] = NAN;
      for (int t = 0; t < 4; t++)
        {
          static const char *const ext[4] = { "png", "png", "exr", "exr" };
          static const fct_pixtype_t ty[4] = { FCT_PIX_U8, FCT_PIX_U16, FCT_PIX_F16, FCT_PIX_F32 };
          for (int srgb = 0; srgb <= (t < 2); srgb++)
            {
              char pa[1024], pb[1024], na[64], nb[64];
              snprintf (na, sizeof na, "nat_%d_%d_%d.%s", ch, t, srgb, ext[t]);
              snprintf (nb, sizeof nb, "mod_%d_%d_%d.%s", ch, t, srgb, ext[t]);
              path_in (pa, sizeof pa, na);
              path_in (pb, sizeof pb, nb);
              for (int m = 0; m < 2; m++)
                {
                  if (m)
                    setenv ("FCT_IMAGE_NATIVE", "0", 1);
                  fct_image_write_opts_t o = { ty[t], 0, t < 2 ? "0" : "none" };
                  fct_image_writer_t *w = NULL;
                  REQUIRE_MSG (fct_image_writer_open (m ? pb : pa, MW, MH, ch, &o, &w, &err) == 0,
                               "%s", err.msg);
                  if (srgb)
                    REQUIRE (fct_image_writer_set_srgb (w, &err) == 0);
                  REQUIRE (fct_image_writer_write_rows (w, 0, 17, img.data, &err) == 0);
                  REQUIRE (
                      fct_image_writer_write_rows (w, 17, MH, img.data + (size_t)17 * MW * ch, &err)
                      == 0);
                  REQUIRE_MSG (fct_image_writer_close (&w, &err) == 0, "%s", err.msg);
                  unsetenv ("FCT_IMAGE_NATIVE");
                }
              if (t < 2)
                CHECK_MSG (same_files (pa, pb), "%s: not the module's bytes", na);
              else
                {
                  fct_image_t a = { 0 }, b = { 0 };
                  REQUIRE_MSG (fct_image_read (pa, ch, &a, &err) == 0, "%s", err.msg);
                  REQUIRE (fct_image_read (pb, ch, &b, &err) == 0);
                  size_t bad = 0;
                  for (size_t i = 0; i < (size_t)MW * MH * ch; i++)
                    bad += !(a.data[i] == b.data[i] || (isnan (a.data[i]) && isnan (b.data[i])));
                  CHECK_MSG (bad == 0, "%s: %zu values differ from the module's file", na, bad);
                  fct_image_reader_t *r = NULL;
                  REQUIRE (fct_image_reader_open (pa, &r, &err) == 0);
                  CHECK (fct_image_reader_info (r)->type == ty[t]
                         && fct_image_reader_info (r)->channels == ch);
                  fct_image_reader_destroy (&r);
                  fct_image_free (&a);
                  fct_image_free (&b);
                }
            }
        }
      fct_image_free (&img);
    }

  /* The scalar half conversion against F16C (or the reference) over a
   * sweep of float bit patterns, every sign, exponent and NaN included. */
  bool f16c = fct_conv_have_f16c ();
  size_t bad = 0, n = 0;
  for (uint64_t u = 0; u <= 0xffffffffu; u += 251)
    {
      uint32_t bits = (uint32_t)u;
      float f;
      memcpy (&f, &bits, sizeof f);
      uint16_t s = fct_conv_half1 (f), v;
      if (f16c)
        fct_conv_half (true, &f, &v, 1);
      else
        {
          float want = ref_half (f);
          uint16_t vv;
          fct_conv_half (false, &want, &vv, 1); /* exact: want is a half */
          v = isnan (f) ? s : vv;
        }
      bad += s != v;
      n++;
    }
  CHECK_MSG (bad == 0, "scalar half conversion: %zu of %zu differ from %s", bad, n,
             f16c ? "F16C" : "the reference");
}

/* ------------------------------------------------------------ camera RAW */

/* A minimal DNG written from the DNG 1.4 specification: one IFD with a
 * 16-bit uncompressed Bayer (RGGB) strip of a constant value, identity
 * ColorMatrix1, neutral AsShotNeutral, black 0, white 65535.  LibRaw
 * (through OIIO's raw plugin) reads it like a camera file. */
typedef struct
{
  uint16_t tag, type;
  uint32_t count;
  uint32_t value;   /* inline value, or ignored when blob */
  const void *blob; /* data longer than 4 bytes */
  size_t blob_len;
} tiff_ent_t;

static void
le16 (unsigned char *p, uint16_t v)
{
  p[0] = (unsigned char)v;
  p[1] = (unsigned char)(v >> 8);
}

static void
le32 (unsigned char *p, uint32_t v)
{
  le16 (p, (uint16_t)v);
  le16 (p + 2, (uint16_t)(v >> 16));
}

static void
write_dng (const char *path, int w, int h, uint16_t value)
{
  static const char make[] = "Facture", model[] = "Facture test";
  unsigned char cfa_dim[4], cm[72], neutral[24];
  le16 (cfa_dim, 2);
  le16 (cfa_dim + 2, 2);
  for (int i = 0; i < 9; i++)
    {
      le32 (cm + 8 * i, i % 4 == 0 ? 10000 : 0); /* diagonal of a 3x3: 1 */
      le32 (cm + 8 * i + 4, 10000);
    }
  for (int i = 0; i < 3; i++)
    {
      le32 (neutral + 8 * i, 1);
      le32 (neutral + 8 * i + 4, 1);
    }
  size_t data_len = (size_t)w * h * 2;
  tiff_ent_t e[] = {
    { 254, 4, 1, 0, NULL, 0 },
    { 256, 4, 1, (uint32_t)w, NULL, 0 },
    { 257, 4, 1, (uint32_t)h, NULL, 0 },
    { 258, 3, 1, 16, NULL, 0 },
    { 259, 3, 1, 1, NULL, 0 },
    { 262, 3, 1, 32803, NULL, 0 }, /* CFA */
    { 271, 2, sizeof make, 0, make, sizeof make },
    { 272, 2, sizeof model, 0, model, sizeof model },
    { 273, 4, 1, 0, NULL, 0 }, /* strip offset, filled below */
    { 274, 3, 1, 1, NULL, 0 },
    { 277, 3, 1, 1, NULL, 0 },
    { 278, 4, 1, (uint32_t)h, NULL, 0 },
    { 279, 4, 1, (uint32_t)data_len, NULL, 0 },
    { 284, 3, 1, 1, NULL, 0 },
    { 33421, 3, 2, 0, cfa_dim, 4 },
    { 33422, 1, 4, 0, "\x00\x01\x01\x02", 4 },
    { 50706, 1, 4, 0, "\x01\x04\x00\x00", 4 },
    { 50708, 2, sizeof model, 0, model, sizeof model },
    { 50714, 4, 1, 0, NULL, 0 },
    { 50717, 4, 1, 65535, NULL, 0 },
    { 50721, 10, 9, 0, cm, sizeof cm },
    { 50728, 5, 3, 0, neutral, sizeof neutral },
    { 50778, 3, 1, 21, NULL, 0 },
  };
  const size_t n = sizeof e / sizeof e[0];
  size_t ifd = 8, extra = ifd + 2 + 12 * n + 4, extra_len = 0;
  for (size_t i = 0; i < n; i++)
    if (e[i].blob_len > 4)
      extra_len += (e[i].blob_len + 1) & ~(size_t)1;
  size_t data_off = extra + extra_len, total = data_off + data_len;
  unsigned char *f = calloc (1, total);
  REQUIRE (f);
  memcpy (f, "II*\0", 4);
  le32 (f + 4, (uint32_t)ifd);
  le16 (f + ifd, (uint16_t)n);
  size_t x = extra;
  for (size_t i = 0; i < n; i++)
    {
      unsigned char *d = f + ifd + 2 + 12 * i;
      le16 (d, e[i].tag);
      le16 (d + 2, e[i].type);
      le32 (d + 4, e[i].count);
      if (e[i].tag == 273)
        le32 (d + 8, (uint32_t)data_off);
      else if (e[i].blob_len > 4)
        {
          le32 (d + 8, (uint32_t)x);
          memcpy (f + x, e[i].blob, e[i].blob_len);
          x += (e[i].blob_len + 1) & ~(size_t)1;
        }
      else if (e[i].blob)
        memcpy (d + 8, e[i].blob, e[i].blob_len);
      else if (e[i].type == 3)
        le16 (d + 8, (uint16_t)e[i].value);
      else
        le32 (d + 8, e[i].value);
    }
  for (size_t i = 0; i < (size_t)w * h; i++)
    le16 (f + data_off + 2 * i, value);
  write_bytes (path, f, total);
  free (f);
}

/* RAW is decoded linear: DNGs of constant 8000 and 16000 (of 65535) read
 * back as 8000/65535 and twice that.  Tolerances: 2/65535 absolute (LibRaw's
 * integer pipeline was measured 1 code off), ratio 2 within 1e-3.  An sRGB
 * decode would give a ratio of about 1.38 and fail. */
static void
test_raw (void)
{
  char pa[1024], pb[1024];
  path_in (pa, sizeof pa, "a.dng");
  path_in (pb, sizeof pb, "b.dng");
  write_dng (pa, 64, 48, 8000);
  write_dng (pb, 64, 48, 16000);
  fct_err_t err;
  fct_err_clear (&err);
  fct_image_reader_t *r = NULL;
  /* Debian 12's OpenImageIO is built with LibRaw; a failure here is a
   * failure, not a skip, so that a regression cannot hide as "no plugin". */
  if (fct_image_reader_open (pa, &r, &err) != 0)
    {
      CHECK_MSG (0, "crafted DNG refused: %s", err.msg);
      return;
    }
  const fct_image_info_t *info = fct_image_reader_info (r);
  CHECK (info->is_raw && !strcmp (info->format, "raw"));
  CHECK (info->width == 64 && info->height == 48 && info->channels == 3);
  fct_image_reader_destroy (&r);
  fct_image_t a = { 0 }, b = { 0 };
  REQUIRE (fct_image_read (pa, 3, &a, &err) == 0);
  REQUIRE (fct_image_read (pb, 3, &b, &err) == 0);
  /* Centre pixel, away from demosaicing borders. */
  size_t c = ((size_t)24 * 64 + 32) * 3;
  for (int ch = 0; ch < 3; ch++)
    {
      CHECK_NEAR (a.data[c + ch], 8000.0 / 65535, 2.0 / 65535);
      CHECK_NEAR (b.data[c + ch] / a.data[c + ch], 2.0, 1e-3);
    }
  printf ("raw: 8000 -> %.1f, 16000 -> %.1f (of 65535)\n", a.data[c] * 65535.0,
          b.data[c] * 65535.0);
  fct_image_free (&a);
  fct_image_free (&b);
}

/* ---------------------------------------------------------------- loader */

/* Whether a mapping of the process names `lib` (a substring of its path);
 * with `path`, copies that path out. */
static bool
mapped (const char *lib, char *path, size_t cap)
{
  FILE *f = fopen ("/proc/self/maps", "r");
  REQUIRE (f);
  char line[4096];
  bool found = false;
  while (!found && fgets (line, sizeof line, f))
    {
      char *at = strchr (line, '/');
      if (at && strstr (at, lib))
        {
          found = true;
          at[strcspn (at, "\n")] = '\0';
          if (path)
            snprintf (path, cap, "%s", at);
        }
    }
  fclose (f);
  return found;
}

/* Runs before any other image call: nothing of OpenImageIO is in the
 * process, and the calls that need no decoder keep it so. */
static void
test_loader_lazy (void)
{
  CHECK (!mapped ("libOpenImageIO", NULL, 0));
  CHECK (!mapped ("libfct_image_oiio", NULL, 0));
  fct_err_t err;
  fct_err_clear (&err);
  fct_image_t img;
  CHECK (fct_image_alloc (&img, 8, 4, 3, &err) == 0 && img.data && img.channels == 3);
  fct_image_free (&img);
  CHECK (!img.data);
  fct_image_reader_t *r = NULL;
  fct_image_writer_t *w = NULL;
  fct_image_reader_destroy (&r);
  fct_image_writer_destroy (&w);
  fct_image_reader_destroy (NULL);
  CHECK (fct_image_writer_close (&w, &err) == -1 && err.code == FCT_EINVAL);
  CHECK (!mapped ("libOpenImageIO", NULL, 0));
  CHECK (!mapped ("libfct_image_oiio", NULL, 0));
}

/* The first module calls of the process come from four threads at once,
 * reading a PNG (which Facture's own backend writes but only the module
 * reads): the module is loaded once and every thread finds it loaded (the
 * TSan build checks how the load is published), each reading the file
 * right.  Writing the PNG loads nothing. */
static void *
read_png (void *arg)
{
  fct_err_t *err = arg;
  char p[1024];
  path_in (p, sizeof p, "first.png");
  fct_image_t img = { 0 };
  if (fct_image_read (p, 1, &img, err) == 0
      && !(img.width == 16 && img.height == 8 && img.data[0] == 1.0f && img.data[127] == 0.0f))
    fct_err_set (err, FCT_EINTERNAL, "%s read wrong", p);
  fct_image_free (&img);
  return NULL;
}

static void
test_loader_threads (void)
{
  CHECK (!mapped ("libfct_image_oiio", NULL, 0));
  char p[1024];
  path_in (p, sizeof p, "first.png");
  fct_err_t err;
  fct_err_clear (&err);
  fct_image_t img;
  REQUIRE (fct_image_alloc (&img, 16, 8, 1, &err) == 0);
  img.data[0] = 1.0f;
  fct_image_write_opts_t o = { FCT_PIX_U8, 0, NULL };
  REQUIRE_MSG (fct_image_write (p, &img, &o, &err) == 0, "%s", err.msg);
  fct_image_free (&img);
  CHECK (!mapped ("libfct_image_oiio", NULL, 0));
  pthread_t t[4];
  fct_err_t errs[4];
  for (int i = 0; i < 4; i++)
    {
      fct_err_clear (&errs[i]);
      REQUIRE (pthread_create (&t[i], NULL, read_png, &errs[i]) == 0);
    }
  for (int i = 0; i < 4; i++)
    {
      REQUIRE (pthread_join (t[i], NULL) == 0);
      CHECK_MSG (errs[i].code == FCT_OK, "thread %d: %s", i, errs[i].msg);
    }
  CHECK (mapped ("libfct_image_oiio.so", NULL, 0));
}

/* Runs after the other parts: the module and OpenImageIO are loaded now. */
static void
test_loader_loaded (void)
{
  CHECK (mapped ("libfct_image_oiio.so", NULL, 0));
  CHECK (mapped ("libOpenImageIO", NULL, 0));
  fct_err_t err;
  fct_err_clear (&err);
  CHECK (fct_image_preload (&err) == 0); /* loaded already: at once */
}

/* The child side (argv[1] "loader-child", FCT_IMAGE_MODULE set by the
 * parent to something that is not a working module): every image call
 * that needs the module fails with `code` and a message that names the
 * module path and says what to do, the second time as the first; the
 * calls that need no module still work. */
static int
loader_child (const char *code_name)
{
  const char *module = getenv ("FCT_IMAGE_MODULE");
  REQUIRE (module && *module);
  /* What only the module reads and writes: a file that is not a JPEG
   * (Facture's own reader takes JPEG), a TIFF to write. */
  char in_path[1024], img_path[1024];
  snprintf (in_path, sizeof in_path, "%s/x-in.tif", root);
  snprintf (img_path, sizeof img_path, "%s/x.tif", root);
  FILE *f = fopen (in_path, "w");
  REQUIRE (f && fputs ("II*\n", f) >= 0 && fclose (f) == 0);
  for (int round = 0; round < 2; round++)
    {
      fct_err_t err;
      fct_err_clear (&err);
      fct_image_reader_t *r = (fct_image_reader_t *)&err; /* must be reset to NULL */
      CHECK (fct_image_reader_open (in_path, &r, &err) == -1);
      CHECK (!r);
      CHECK_MSG (strcmp (fct_code_name (err.code), code_name) == 0, "code %s, expected %s: %s",
                 fct_code_name (err.code), code_name, err.msg);
      CHECK_MSG (strstr (err.msg, module) != NULL, "message does not name %s: %s", module, err.msg);
      CHECK_MSG (strstr (err.msg, "FCT_IMAGE_MODULE") != NULL, "message says nothing to do: %s",
                 err.msg);
      fct_err_clear (&err);
      fct_image_t img = { 3, 3, 3, (float *)&err };
      CHECK (fct_image_read (in_path, 3, &img, &err) == -1 && !img.data && img.width == 0);
      CHECK (strstr (err.msg, module) != NULL);
      fct_err_clear (&err);
      fct_image_t small;
      REQUIRE (fct_image_alloc (&small, 4, 4, 1, &err) == 0);
      CHECK (fct_image_write (img_path, &small, NULL, &err) == -1 && strstr (err.msg, module));
      fct_err_clear (&err);
      fct_image_writer_t *w = (fct_image_writer_t *)&err;
      CHECK (fct_image_writer_open (img_path, 4, 4, 1, NULL, &w, &err) == -1 && !w);
      CHECK (strstr (err.msg, module) != NULL);
      fct_image_free (&small);
      CHECK (access (img_path, F_OK) != 0); /* nothing written */
      fct_err_clear (&err);
      CHECK (fct_image_preload (&err) == -1 && strstr (err.msg, module));
    }
  /* The reduced JPEG reads and Facture's own backend need no module
   * (test_jpeg_scaled leaves a JPEG in root before it runs a child): JPEG
   * reading, PNG and uncompressed EXR writing. */
  char jpg[1024];
  snprintf (jpg, sizeof jpg, "%s/scaled.jpg", root);
  if (access (jpg, F_OK) == 0)
    {
      fct_err_t err;
      fct_err_clear (&err);
      unsigned char *rgb = NULL;
      int w = 0, h = 0;
      CHECK_MSG (fct_image_read_jpeg_scaled (jpg, 4, &rgb, &w, &h, NULL, &err) == 0 && rgb
                     && w == 51 && h == 30,
                 "reduced read without the module: %s", err.msg);
      free (rgb);
      fct_image_t img = { 0 };
      CHECK_MSG (fct_image_read (jpg, 3, &img, &err) == 0 && img.width == 203 && img.height == 117,
                 "JPEG read without the module: %s", err.msg);
      char png[1100], exr[1100];
      snprintf (png, sizeof png, "%s/native.png", root);
      snprintf (exr, sizeof exr, "%s/native.exr", root);
      fct_image_write_opts_t op = { FCT_PIX_U16, 0, "0" }, oe = { FCT_PIX_F16, 0, "none" };
      CHECK_MSG (img.data && fct_image_write (png, &img, &op, &err) == 0 && fct_is_file (png),
                 "PNG written without the module: %s", err.msg);
      CHECK_MSG (img.data && fct_image_write (exr, &img, &oe, &err) == 0 && fct_is_file (exr),
                 "EXR written without the module: %s", err.msg);
      fct_image_free (&img);
    }
  CHECK (!mapped ("libOpenImageIO", NULL, 0));
  CHECK (!mapped ("libfct_image_oiio", NULL, 0));
  return fct_check_done ();
}

/* Runs this program again as loader_child with FCT_IMAGE_MODULE=module;
 * returns the child's exit status (-1 if it did not exit). */
static int
run_loader_child (const char *module, const char *code_name)
{
  extern char **environ;
  size_t n = 0;
  while (environ[n])
    n++;
  char **envp = calloc (n + 2, sizeof *envp);
  REQUIRE (envp);
  char var[1200];
  snprintf (var, sizeof var, "FCT_IMAGE_MODULE=%s", module);
  size_t k = 0;
  for (size_t i = 0; i < n; i++)
    if (strncmp (environ[i], "FCT_IMAGE_MODULE=", 17) != 0)
      envp[k++] = environ[i];
  envp[k++] = var;
  envp[k] = NULL;
  char *argv[] = { "test_image", "loader-child", (char *)code_name, root, NULL };
  pid_t pid = fork ();
  REQUIRE (pid >= 0);
  if (pid == 0)
    {
      execve ("/proc/self/exe", argv, envp);
      _exit (127);
    }
  free (envp);
  int st;
  REQUIRE (waitpid (pid, &st, 0) == pid);
  return WIFEXITED (st) ? WEXITSTATUS (st) : -1;
}

/* A missing module file, a shared library that is not a Facture module
 * (libm, found in our own maps), and a file that is not a library at all. */
static void
test_loader_errors (void)
{
  char p[1024];
  path_in (p, sizeof p, "no-such-module.so");
  CHECK_MSG (run_loader_child (p, "not-found") == 0, "missing module");
  char libm[1024];
  if (mapped ("/libm.so", libm, sizeof libm) || mapped ("/libm-", libm, sizeof libm))
    CHECK_MSG (run_loader_child (libm, "format") == 0, "foreign library %s", libm);
  else
    printf ("loader: libm not mapped by path, foreign-library case not run\n");
  path_in (p, sizeof p, "not-a-library.so");
  write_bytes (p, "not an ELF file\n", 16);
  CHECK_MSG (run_loader_child (p, "io") == 0, "broken module");
}

/* fct_image_read_jpeg_scaled and fct_image_is_jpeg (image_jpeg.c): an odd
 * size (neither side a multiple of 8), every reduction against the full
 * decode of the adapter, and the bad files. */
static void
test_jpeg_scaled (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  const int W = 203, H = 117;
  fct_image_t img;
  REQUIRE (fct_image_alloc (&img, W, H, 3, &err) == 0);
  fill_smooth (&img);
  char p[1024];
  path_in (p, sizeof p, "scaled.jpg");
  fct_image_write_opts_t o = { FCT_PIX_U8, 95, NULL };
  REQUIRE (fct_image_write (p, &img, &o, &err) == 0);
  fct_image_free (&img);
  fct_image_t ref;
  REQUIRE (fct_image_read (p, 3, &ref, &err) == 0);
  bool jpeg = false;
  CHECK (fct_image_is_jpeg (p, &jpeg, &err) == 0 && jpeg);
  for (int s = 1; s <= 8; s *= 2)
    {
      unsigned char *r = NULL;
      int rw = 0, rh = 0;
      fct_image_info_t info;
      REQUIRE (fct_image_read_jpeg_scaled (p, s, &r, &rw, &rh, &info, &err) == 0);
      CHECK (info.width == W && info.height == H && info.type == FCT_PIX_U8
             && strcmp (info.format, "jpeg") == 0);
      CHECK_MSG (rw == (W + s - 1) / s && rh == (H + s - 1) / s, "1/%d: %dx%d", s, rw, rh);
      /* Each reduced pixel against the mean of the full decode over its
       * block (clipped at the right and bottom edges). */
      double worst = 0, worst_edge = 0, sum = 0;
      size_t cnt = 0;
      for (int j = 0; j < rh; j++)
        for (int i = 0; i < rw; i++)
          for (int c = 0; c < 3; c++)
            {
              double m = 0;
              int np = 0;
              for (int y = j * s; y < (j + 1) * s && y < H; y++)
                for (int x = i * s; x < (i + 1) * s && x < W; x++, np++)
                  m += ref.data[((size_t)y * W + x) * 3 + c];
              double d = fabs (r[((size_t)j * rw + i) * 3 + c] - m / np * 255);
              /* The last MCU column and row (16 px in 4:2:0) are padded by
               * the encoder beyond the image: a reduced pixel there also
               * averages the padding. */
              if ((i + 1) * s <= W / 16 * 16 && (j + 1) * s <= H / 16 * 16)
                worst = fmax (worst, d);
              else
                worst_edge = fmax (worst_edge, d);
              sum += d;
              cnt++;
            }
      printf ("jpeg 1/%d: reduced pixel - block mean of the full decode: max %.2f (edge MCUs "
              "%.2f) mean %.3f codes\n",
              s, worst, worst_edge, sum / (double)cnt);
      if (s == 1)
        /* The same libjpeg with the same settings as the adapter's full
         * decode: the same codes (1e-6: float normalisation only). */
        CHECK_MSG (worst < 1e-3, "1/1 differs from the full decode by %.3f codes", worst);
      else
        /* A reduced IDCT is a block mean only up to the block's higher
         * frequencies and the chroma (4:2:0) reconstruction; this field
         * swings 0.1-0.9 with periods of ~90-125 px, rounding adds 0.5.
         * Measured: mean 0.49-0.72, interior max 1.8-2.5, edge MCUs
         * 4.0-7.2 codes.  Limits: mean 1, interior 4, edge 10 codes (a
         * decode that mixed up blocks or rows would be off by tens). */
        CHECK_MSG (sum / (double)cnt < 1.0 && worst < 4.0 && worst_edge < 10.0,
                   "1/%d: max %.2f edge %.2f mean %.3f", s, worst, worst_edge, sum / (double)cnt);
      free (r);
    }
  fct_image_free (&ref);

  unsigned char *r = NULL;
  int rw, rh;
  /* Reductions other than 1, 2, 4, 8. */
  fct_err_clear (&err);
  CHECK (fct_image_read_jpeg_scaled (p, 3, &r, &rw, &rh, NULL, &err) == -1 && err.code == FCT_EINVAL
         && strstr (err.msg, "scaled.jpg") && !r);
  /* Truncated: an error naming the file, no image. */
  char q[1024];
  path_in (q, sizeof q, "scaled-cut.jpg");
  {
    FILE *a = fopen (p, "rb"), *b = fopen (q, "wb");
    REQUIRE (a && b);
    char buf[4096];
    size_t n;
    while ((n = fread (buf, 1, sizeof buf, a)) > 0)
      fwrite (buf, 1, n, b);
    fclose (a);
    fclose (b);
  }
  truncate_file (q, 0.5);
  for (int s = 1; s <= 8; s *= 2)
    {
      fct_err_clear (&err);
      CHECK_MSG (fct_image_read_jpeg_scaled (q, s, &r, &rw, &rh, NULL, &err) == -1
                     && err.code == FCT_EFORMAT && strstr (err.msg, "scaled-cut.jpg")
                     && strstr (err.msg, "truncated") && !r,
                 "1/%d truncated: %s", s, err.msg);
    }
  printf ("truncated JPEG: %s\n", err.msg);
  /* Header only (cut inside the header). */
  truncate_file (q, 0.02);
  fct_err_clear (&err);
  CHECK (fct_image_read_jpeg_scaled (q, 4, &r, &rw, &rh, NULL, &err) == -1
         && err.code == FCT_EFORMAT && strstr (err.msg, "scaled-cut.jpg") && !r);
  /* Not a JPEG: a PNG, a 2-byte file, a missing file. */
  fct_image_t png;
  REQUIRE (fct_image_alloc (&png, 16, 8, 3, &err) == 0);
  fill_smooth (&png);
  path_in (q, sizeof q, "scaled.png");
  REQUIRE (fct_image_write (q, &png, &o, &err) == 0);
  fct_image_free (&png);
  fct_err_clear (&err);
  CHECK (fct_image_is_jpeg (q, &jpeg, &err) == 0 && !jpeg);
  CHECK (fct_image_read_jpeg_scaled (q, 2, &r, &rw, &rh, NULL, &err) == -1
         && err.code == FCT_EFORMAT && strstr (err.msg, "scaled.png")
         && strstr (err.msg, "not a JPEG") && !r);
  path_in (q, sizeof q, "short.jpg");
  write_bytes (q, "\xff\xd8", 2);
  fct_err_clear (&err);
  CHECK (fct_image_is_jpeg (q, &jpeg, &err) == 0 && !jpeg);
  path_in (q, sizeof q, "missing.jpg");
  fct_err_clear (&err);
  CHECK (fct_image_is_jpeg (q, &jpeg, &err) == -1 && err.code == FCT_ENOENT
         && strstr (err.msg, "missing.jpg"));
  fct_err_clear (&err);
  CHECK (fct_image_read_jpeg_scaled (q, 2, &r, &rw, &rh, NULL, &err) == -1 && err.code == FCT_ENOENT
         && strstr (err.msg, "missing.jpg") && !r);
  /* In a process whose module is missing, the reduced read still works
   * and maps no OpenImageIO (loader_child checks it on scaled.jpg). */
  path_in (q, sizeof q, "no-such-module.so");
  CHECK_MSG (run_loader_child (q, "not-found") == 0, "reduced read without the module");
}

int
main (int argc, char **argv)
{
  if (argc == 4 && strcmp (argv[1], "loader-child") == 0)
    {
      snprintf (root, sizeof root, "%s", argv[3]);
      return loader_child (argv[2]);
    }
  test_loader_lazy (); /* first: before any image call */
  const char *tmpdir = getenv ("TMPDIR");
  snprintf (root, sizeof root, "%s/fct_test_image_XXXXXX", tmpdir ? tmpdir : "/tmp");
  REQUIRE (mkdtemp (root));
  /* Each part is timed (printed, not asserted) to keep the test fast. */
  struct
  {
    const char *name;
    void (*fn) (void);
  } parts[] = { { "loader errors", test_loader_errors },
                { "loader threads", test_loader_threads }, /* the first image calls */
                { "streaming", test_streaming_memory },    /* peak RSS still low */
                { "round trips", test_round_trips },
                { "strips", test_strips },
                { "channels", test_channels },
                { "u8 rows", test_u8_rows },
                { "bad files", test_bad_files },
                { "writer", test_writer },
                { "png encoder", test_png_encoder },
                { "srgb writer", test_srgb_writer },
                { "scratch writer", test_scratch_writer },
                { "half", test_half_rounding },
                { "own backend", test_native_backend },
                { "raw", test_raw },
                { "tiled", test_tiled },
                { "jpeg scaled", test_jpeg_scaled } };
  for (size_t i = 0; i < sizeof parts / sizeof parts[0]; i++)
    {
      struct timespec t0, t1;
      clock_gettime (CLOCK_MONOTONIC, &t0);
      parts[i].fn ();
      clock_gettime (CLOCK_MONOTONIC, &t1);
      printf ("%-12s %.2f s\n", parts[i].name,
              (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec));
    }
  test_loader_loaded ();
  fct_err_t err;
  fct_err_clear (&err);
  CHECK (fct_rm_rf (root, &err) == 0);
  return fct_check_done ();
}
