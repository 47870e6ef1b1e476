/* stack.c: strip reading of a photograph stack (see stack.h).
 *
 * Parallel over images: task k reads rows [y0, y0 + rows) of image k into
 * the thread's interleaved buffer and converts them to planar linear
 * (+ flat-field, + luminance, + saturation) in the output, so each decoded
 * row is touched once while it is in cache.  Conversion of 8-bit and 16-bit
 * values goes through 256 / 65536-entry tables built at open (the adapter
 * hands integer files over as code / full-scale floats, so the index is
 * exact); float files use the formula.  The fit's 8-bit case (flat-field
 * multiplier, Y and flag fused into the same pass) has an AVX-512 version,
 * chosen at open by the CPU's features; both give the same floats.
 *
 * The compact form (stack.h; what the fit uses for 8-bit photographs under
 * far lights): task k has the decoder write image k's rows straight into
 * the caller's strip and adds the flat model's lines of those rows, nothing
 * else; fct_strip_rgb converts such a strip's samples for a consumer (the
 * RTI fit's 64-pixel tiles) with the same float operations as the fused
 * pass, the table values by VBMI byte permutes (codes_vbmi.h) or AVX-512
 * gathers or a scalar loop.  Cost, /tmp/full (90 x 4896 x 3263 JPEGs, 2
 * cores): the read stage went from ~2.2 s above the bare decode to ~0.5 s
 * above it (3.6 against 3.1 s; the rest is the flat lines, the strips'
 * first-touch faults and the pool's waits), and the 480 MB float strip to
 * 113 MB (peak RSS 885 -> 540 MB); see docs/fit.md for the figures.
 */
#include "facture/stack.h"

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#include <immintrin.h>
#define HAVE_ROW_V4 1
#endif
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "facture/alloc.h"
#include "facture/color.h"
#include "facture/fs.h"
#include "facture/image.h"

#include "codes_vbmi.h"

typedef enum { ENC_LINEAR, ENC_SRGB } enc_t;

struct fct_stack {
  size_t n;
  int w, h;
  fct_image_reader_t **rd;
  char **paths;
  enc_t *enc;
  fct_pixtype_t *type;
  float lut8[256];  /* sRGB code -> linear */
  float lin8[256];  /* linear 8-bit code -> code / 255 (as the adapter's floats) */
  bool any_float;   /* some image goes through the adapter's float rows */
  float *lut16;     /* 65536, built when some 16-bit file is sRGB */
  bool v4;          /* the CPU runs row_u8_flat_v4 */
  int32_t *cell;    /* w: the flat model's cell of pixel x (fused v4 path, compact form) */
  bool cell_ok;     /* cell is filled and no 16 aligned pixels span > 16 cells */
  bool all_u8;      /* every image is 8-bit with the encoding enc[0] (compact form) */
  float *tzero;     /* w zeros: the compact form's t without a flat model */
  float *ones;      /* n x 3 ones: its gain without one */
  void *vbmi;       /* fct_codes_vbmi_t of the compact form's table, where the CPU has VBMI */
  /* per-thread buffers */
  int threads;
  size_t buf_floats;
  float **buf;
};

void
fct_stack_destroy (fct_stack_t **s_p)
{
  if (!s_p || !*s_p)
    return;
  fct_stack_t *s = *s_p;
  for (size_t k = 0; k < s->n; k++)
    {
      if (s->rd)
        fct_image_reader_destroy (&s->rd[k]);
      if (s->paths)
        free (s->paths[k]);
    }
  if (s->buf)
    for (int t = 0; t < s->threads; t++)
      free (s->buf[t]);
  free (s->buf);
  free (s->rd);
  free (s->paths);
  free (s->enc);
  free (s->type);
  free (s->lut16);
  free (s->cell);
  free (s->tzero);
  free (s->ones);
  free (s->vbmi);
  free (s);
  *s_p = NULL;
}

int
fct_stack_open (const char *dir, char *const *names, size_t n, fct_input_color_t input,
                fct_stack_t **out, fct_err_t *err)
{
  *out = NULL;
  if (n == 0)
    return fct_err_set (err, FCT_ENOENT, "%s: no photographs to read", dir);
  if (n > FCT_STACK_MAX_IMAGES)
    return fct_err_set (err, FCT_ERANGE, "%s: %zu photographs is beyond the limit of %d", dir, n,
                        FCT_STACK_MAX_IMAGES);
  fct_stack_t *s = calloc (1, sizeof *s);
  if (!s)
    return fct_err_set (err, FCT_ENOMEM, "stack: out of memory");
  s->n = n;
  s->rd = calloc (n, sizeof *s->rd);
  s->paths = calloc (n, sizeof *s->paths);
  s->enc = calloc (n, sizeof *s->enc);
  s->type = calloc (n, sizeof *s->type);
  if (!s->rd || !s->paths || !s->enc || !s->type)
    {
      fct_stack_destroy (&s);
      return fct_err_set (err, FCT_ENOMEM, "stack: out of memory");
    }
  for (int i = 0; i < 256; i++)
    {
      s->lut8[i] = fct_srgb_to_linear (i / 255.f);
      s->lin8[i] = (float) i / 255.0f;
    }
#ifdef HAVE_ROW_V4
  s->v4 = __builtin_cpu_supports ("x86-64-v4");
#endif
  bool need16 = false;
  for (size_t k = 0; k < n; k++)
    {
      char path[FCT_PATH_MAX];
      if (fct_path_join (path, sizeof path, dir, names[k], err) != 0)
        goto fail;
      s->paths[k] = strdup (path);
      if (!s->paths[k])
        {
          fct_err_set (err, FCT_ENOMEM, "stack: out of memory");
          goto fail;
        }
      if (fct_image_reader_open (path, &s->rd[k], err) != 0)
        goto fail;
      const fct_image_info_t *info = fct_image_reader_info (s->rd[k]);
      if (k == 0)
        {
          s->w = info->width;
          s->h = info->height;
        }
      else if (info->width != s->w || info->height != s->h)
        {
          fct_err_set (err, FCT_EFORMAT,
                       "%s: image is %dx%d but %s is %dx%d; every photograph of a tile must "
                       "have the same size",
                       path, info->width, info->height, s->paths[0], s->w, s->h);
          goto fail;
        }
      if (info->channels < 1)
        {
          fct_err_set (err, FCT_EFORMAT, "%s: image has no channels", path);
          goto fail;
        }
      s->type[k] = info->type;
      if (info->type != FCT_PIX_U8)
        s->any_float = true;
      if (info->is_raw)
        s->enc[k] = ENC_LINEAR;
      else if (input == FCT_INPUT_SRGB)
        s->enc[k] = ENC_SRGB;
      else if (input == FCT_INPUT_LINEAR)
        s->enc[k] = ENC_LINEAR;
      else
        s->enc[k] = info->type == FCT_PIX_U8 ? ENC_SRGB : ENC_LINEAR;
      if (s->enc[k] == ENC_SRGB && info->type == FCT_PIX_U16)
        need16 = true;
    }
  s->all_u8 = true;
  for (size_t k = 0; k < n; k++)
    s->all_u8 = s->all_u8 && s->type[k] == FCT_PIX_U8 && s->enc[k] == s->enc[0];
  if (need16)
    {
      s->lut16 = fct_alloc_array (65536, sizeof (float), "16-bit sRGB table", err);
      if (!s->lut16)
        goto fail;
      for (int i = 0; i < 65536; i++)
        s->lut16[i] = fct_srgb_to_linear (i / 65535.f);
    }
  *out = s;
  return 0;
fail:
  fct_stack_destroy (&s);
  return -1;
}

int
fct_stack_width (const fct_stack_t *s)
{
  return s->w;
}

int
fct_stack_height (const fct_stack_t *s)
{
  return s->h;
}

size_t
fct_stack_count (const fct_stack_t *s)
{
  return s->n;
}

const char *
fct_stack_path (const fct_stack_t *s, size_t k)
{
  return k < s->n ? s->paths[k] : NULL;
}

const char *
fct_stack_encoding (const fct_stack_t *s, size_t k)
{
  return k < s->n && s->enc[k] == ENC_SRGB ? "srgb" : "linear";
}

/* The flat model's cells cover [0, w) in order: the layout that the fused
 * path and the compact form assume. */
static bool
flat_layout_ok (const fct_stack_t *s, const fct_flat_t *flat, fct_flat_xmap_t *map)
{
  fct_flat_xmap (flat, map);
  if (map->cells < 1 || map->cells > FCT_FLAT_MAX_CELLS || map->run[0] != 0
      || map->run[map->cells] != s->w)
    return false;
  for (int i = 0; i < map->cells; i++)
    if (map->run[i + 1] < map->run[i])
      return false;
  return true;
}

bool
fct_stack_compact (const fct_stack_t *s, const fct_flat_t *flat)
{
  fct_flat_xmap_t map;
  return s->all_u8 && (!flat || flat_layout_ok (s, flat, &map));
}

/* Floats per line of the compact form: the cells' values, one more, and 16
 * zeros for a vector load from the last cell. */
static size_t
line_stride (const fct_flat_t *flat)
{
  fct_flat_xmap_t map = { .cells = 1 };
  if (flat)
    fct_flat_xmap (flat, &map);
  return (size_t) map.cells + 17;
}

size_t
fct_stack_line_floats (const fct_stack_t *s, const fct_flat_t *flat, int rows)
{
  size_t n;
  if (rows < 1 || !fct_size_mul3 (s->n * 3, (size_t) rows, line_stride (flat), &n))
    return 0;
  return n;
}

typedef struct {
  fct_stack_t *s;
  int y0, rows;
  const fct_stack_dest_t *d;
  size_t ls; /* compact form: floats per line */
} read_ctx_t;

static inline float
decode (const fct_stack_t *s, size_t k, float v)
{
  if (s->enc[k] == ENC_LINEAR)
    return v;
  if (s->type[k] == FCT_PIX_U16)
    {
      int i = (int) (v * 65535.f + 0.5f);
      return s->lut16[i < 0 ? 0 : (i > 65535 ? 65535 : i)];
    }
  return fct_srgb_to_linear (v);
}

/* Rec. 709 luminance of linear RGB (stack.h); one expression, so every
 * path rounds it alike (unit.stack compares them without tolerance).  A
 * macro, not an inline function: GCC compiles inline helpers of a
 * target_clones function for the baseline (see docs/fit.md). */
#define LUMA(r, g, b) (0.2126f * (r) + 0.7152f * (g) + 0.0722f * (b))

/* target_clones dispatches through an ifunc resolver, which the sanitizer
 * runtimes cannot run before they are initialised: the sanitizer builds
 * use the baseline code only. */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)                     \
    && !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
#define CLONES __attribute__ ((target_clones ("arch=x86-64-v3", "default")))
#else
#define CLONES
#endif

/* One row of 8-bit RGB codes to planar linear, times the multiplier rows,
 * with luminance and the saturation flag: every output of the row in one
 * pass over the codes.  The same operations, in the same order, as the
 * float path (code -> table value, times multiplier, then Y from the
 * products), so the values are bit-identical to it. */
CLONES static void
row_u8_full (const uint8_t *restrict in, size_t w, const float *restrict lut,
             const float *restrict mR, const float *restrict mG, const float *restrict mB,
             float *restrict oR, float *restrict oG, float *restrict oB, float *restrict oL,
             uint8_t *restrict un)
{
  for (size_t x = 0; x < w; x++)
    {
      const unsigned r = in[3 * x], g = in[3 * x + 1], b = in[3 * x + 2];
      const float R = lut[r] * mR[x], G = lut[g] * mG[x], B = lut[b] * mB[x];
      oR[x] = R;
      oG[x] = G;
      oB[x] = B;
      oL[x] = LUMA (R, G, B);
      un[x] = (uint8_t) ((r != 255) & (g != 255) & (b != 255));
    }
}

/* The fit's case: row_u8_full with the flat-field multiplier computed in
 * the same pass, per run of pixels between two cell centres (flatfield.h:
 * m = (a + d t[x]) g, rounded as fct_flat_gain_row rounds it), so the
 * multiplier rows are never stored and read back.  Pixels from x_from on,
 * cells from i_from on (the cell of x_from).  Scalar on purpose: GCC's
 * vector code for the 8-bit table lookups (emulated gathers) is no faster
 * than this loop, which takes ~55 % of the time of the two vector passes
 * (multiplier rows, then row_u8_full).  On AVX-512 CPUs the hand-written
 * row_u8_flat_v4 below does the first w - w mod 16 pixels (stack_read's
 * conversion CPU above the bare decode -26 %, 260e538) and this loop the
 * rest. */
__attribute__ ((optimize ("no-tree-vectorize"))) static void
row_u8_flat (const uint8_t *restrict in, const float *restrict lut, const fct_flat_xmap_t *map,
             const float *lR, const float *lG, const float *lB, const float *g,
             float *restrict oR, float *restrict oG, float *restrict oB, float *restrict oL,
             uint8_t *restrict un, int x_from, int i_from)
{
  const float *restrict xt = map->t;
  const float gR = g[0], gG = g[1], gB = g[2];
  for (int i = i_from; i < map->cells; i++)
    {
      const float aR = lR[i], dR = lR[i + 1] - lR[i];
      const float aG = lG[i], dG = lG[i + 1] - lG[i];
      const float aB = lB[i], dB = lB[i + 1] - lB[i];
      for (int x = map->run[i] > x_from ? map->run[i] : x_from; x < map->run[i + 1]; x++)
        {
          const float t = xt[x];
          const unsigned r = in[3 * x], gc = in[3 * x + 1], b = in[3 * x + 2];
          const float R = lut[r] * ((aR + dR * t) * gR);
          const float G = lut[gc] * ((aG + dG * t) * gG);
          const float B = lut[b] * ((aB + dB * t) * gB);
          oR[x] = R;
          oG[x] = G;
          oB[x] = B;
          oL[x] = LUMA (R, G, B);
          un[x] = (uint8_t) ((r != 255) & (gc != 255) & (b != 255));
        }
    }
}

#ifdef HAVE_ROW_V4
/* row_u8_flat for AVX-512 (x86-64-v4), 16 pixels at a time, with the same
 * float operations in the same order (unit.stack compares the fused path
 * with its reference without tolerance).  Per vector: the 48 code bytes
 * zero-extended to 32 bits and split into R, G and B by two two-source
 * permutes each; the three table values by gathers (the 1 KiB table is
 * in L1); each lane's cell a and step d by a permute of the 16 cells from
 * the vector's first one (cell[x] - cell[x0] < 16: the caller checks), so
 * a vector may straddle cell boundaries; the flags by integer compares.
 * The scalar loop makes ~25 instructions per pixel; this ~95 per 16.
 * line[c] must hold 16 readable floats past the last cell + 1 (the
 * caller pads them).  Pixels from x = n16 on go through the scalar loop. */
__attribute__ ((target ("arch=x86-64-v4"), always_inline)) static inline void
flat_v4_body (const uint8_t *restrict in, size_t n16, const float *restrict lut,
              const int32_t *restrict cell, const float *restrict xt, const float *const line[3],
              const float *g, float *restrict oR, float *restrict oG, float *restrict oB,
              float *restrict oL, uint8_t *restrict un, const bool full)
{
  /* Lanes 3j + c of the 48 interleaved codes (codes_vbmi.h). */
  const __m512i p1[3] = { _mm512_loadu_si512 (CODES_DEINT1[0]), _mm512_loadu_si512 (CODES_DEINT1[1]),
                          _mm512_loadu_si512 (CODES_DEINT1[2]) };
  const __m512i p2[3] = { _mm512_loadu_si512 (CODES_DEINT2[0]), _mm512_loadu_si512 (CODES_DEINT2[1]),
                          _mm512_loadu_si512 (CODES_DEINT2[2]) };
  const __m512i c255 = _mm512_set1_epi32 (255);
  const __m512 gR = _mm512_set1_ps (g[0]), gG = _mm512_set1_ps (g[1]), gB = _mm512_set1_ps (g[2]);
  const __m512 cR = _mm512_set1_ps (0.2126f), cG = _mm512_set1_ps (0.7152f);
  const __m512 cB = _mm512_set1_ps (0.0722f);
  const __m128i one8 = _mm_set1_epi8 (1);
  float *const out[3] = { oR, oG, oB };
  const __m512 gc[3] = { gR, gG, gB };
  for (size_t x = 0; x < n16; x += 16)
    {
      const uint8_t *q = in + 3 * x;
      __m512i w0 = _mm512_cvtepu8_epi32 (_mm_loadu_si128 ((const __m128i *) q));
      __m512i w1 = _mm512_cvtepu8_epi32 (_mm_loadu_si128 ((const __m128i *) (q + 16)));
      __m512i w2 = _mm512_cvtepu8_epi32 (_mm_loadu_si128 ((const __m128i *) (q + 32)));
      const int32_t c0 = cell[x];
      const __m512i j = _mm512_sub_epi32 (_mm512_loadu_si512 (cell + x), _mm512_set1_epi32 (c0));
      const __m512 t = _mm512_loadu_ps (xt + x);
      __m512 v[3];
      __mmask16 sat = 0;
      for (int c = 0; c < 3; c++)
        {
          __m512i code = _mm512_permutex2var_epi32 (w0, p1[c], w1);
          code = _mm512_permutex2var_epi32 (code, p2[c], w2);
          sat |= _mm512_cmpeq_epi32_mask (code, c255);
          const __m512 l0 = _mm512_loadu_ps (line[c] + c0);
          const __m512 l1 = _mm512_loadu_ps (line[c] + c0 + 1);
          const __m512 a = _mm512_permutexvar_ps (j, l0);
          const __m512 d = _mm512_permutexvar_ps (j, _mm512_sub_ps (l1, l0));
          /* lut[code] * ((a + d * t) * g), as the scalar loop. */
          const __m512 m = _mm512_mul_ps (_mm512_add_ps (a, _mm512_mul_ps (d, t)), gc[c]);
          v[c] = _mm512_mul_ps (_mm512_i32gather_ps (code, lut, 4), m);
          _mm512_storeu_ps (out[c] + x, v[c]);
        }
      if (!full)
        continue;
      const __m512 Y = _mm512_add_ps (_mm512_add_ps (_mm512_mul_ps (cR, v[0]), _mm512_mul_ps (cG, v[1])),
                                      _mm512_mul_ps (cB, v[2]));
      _mm512_storeu_ps (oL + x, Y);
      _mm_storeu_si128 ((__m128i *) (un + x), _mm_maskz_mov_epi8 ((__mmask16) ~sat, one8));
    }
}

__attribute__ ((target ("arch=x86-64-v4"))) static void
row_u8_flat_v4 (const uint8_t *restrict in, size_t n16, const float *restrict lut,
                const int32_t *restrict cell, const float *restrict xt,
                const float *const line[3], const float *g, float *restrict oR,
                float *restrict oG, float *restrict oB, float *restrict oL,
                uint8_t *restrict un)
{
  flat_v4_body (in, n16, lut, cell, xt, line, g, oR, oG, oB, oL, un, true);
}

#ifdef FCT_HAVE_CODES_VBMI
/* The values only (fct_strip_rgb's conversion of the compact form), the
 * table values by byte permutes (codes_vbmi.h) where the CPU has VBMI: the
 * same floats as row_codes_v4, whose gathers were most of its time. */
__attribute__ ((target (FCT_VBMI_TARGET))) static void
row_codes_vbmi (const fct_codes_vbmi_t *T, const uint8_t *restrict in, size_t n16,
                const int32_t *restrict cell, const float *restrict xt, const float *const line[3],
                const float *g, float *restrict oR, float *restrict oG, float *restrict oB)
{
  float *const out[3] = { oR, oG, oB };
  for (size_t x = 0; x < n16; x += 16)
    {
      __m512 lv[3];
      (void) fct_codes_vbmi_lut (T, in + 3 * x, lv);
      const int32_t c0 = cell[x];
      const __m512i j = _mm512_sub_epi32 (_mm512_loadu_si512 (cell + x), _mm512_set1_epi32 (c0));
      const __m512 t = _mm512_loadu_ps (xt + x);
      for (int c = 0; c < 3; c++)
        {
          const __m512 l0 = _mm512_loadu_ps (line[c] + c0);
          const __m512 l1 = _mm512_loadu_ps (line[c] + c0 + 1);
          const __m512 a = _mm512_permutexvar_ps (j, l0);
          const __m512 d = _mm512_permutexvar_ps (j, _mm512_sub_ps (l1, l0));
          const __m512 m = _mm512_mul_ps (_mm512_add_ps (a, _mm512_mul_ps (d, t)),
                                          _mm512_set1_ps (g[c]));
          _mm512_storeu_ps (out[c] + x, _mm512_mul_ps (lv[c], m));
        }
    }
}
#endif

/* The values only (fct_strip_rgb's conversion of the compact form). */
__attribute__ ((target ("arch=x86-64-v4"))) static void
row_codes_v4 (const uint8_t *restrict in, size_t n16, const float *restrict lut,
              const int32_t *restrict cell, const float *restrict xt, const float *const line[3],
              const float *g, float *restrict oR, float *restrict oG, float *restrict oB)
{
  flat_v4_body (in, n16, lut, cell, xt, line, g, oR, oG, oB, NULL, NULL, false);
}
#endif

void
fct_strip_rgb (const fct_strip_t *s, size_t k, int r, size_t x0, size_t n, float *R, float *G,
               float *B)
{
  const size_t W = (size_t) s->width, rows = (size_t) s->rows;
  float *const out[3] = { R, G, B };
  if (!s->codes)
    {
      for (size_t c = 0; c < 3; c++)
        memcpy (out[c], s->rgb + ((k * 3 + c) * rows + (size_t) r) * W + x0, n * sizeof (float));
      return;
    }
  const fct_strip_codes_t *cx = s->codes;
  const uint8_t *in = cx->codes + (k * rows + (size_t) r) * W * 3;
  const float *L[3];
  float g[3];
  for (size_t c = 0; c < 3; c++)
    {
      L[c] = cx->line + (((size_t) r * s->lights + k) * 3 + c) * cx->line_stride;
      g[c] = cx->gain[k * 3 + c];
    }
  /* This light's codes two calls ahead (pixels x0 + 2n on, for a consumer
   * going along a row in pieces of n): it reads one stream per light (90),
   * more than the hardware prefetchers follow.  rti_speed /tmp/mid, sink
   * CPU against the float strip: no prefetch 0.83, one piece ahead 0.90,
   * two 1.05, four 0.94 (one run each, noisy). */
  for (size_t o = 0; o < 3 * n; o += 64)
    __builtin_prefetch (in + 3 * (x0 + 2 * n) + o);
  /* and its lines there (one cache line holds 16 cells, ~500 pixels) */
  const size_t xa = x0 + 2 * n < W ? x0 + 2 * n : W - 1;
  for (size_t c = 0; c < 3; c++)
    __builtin_prefetch (L[c] + cx->cell[xa]);
  size_t done = 0;
#ifdef FCT_HAVE_CODES_VBMI
  if (cx->vec16 && x0 % 16 == 0 && n >= 16 && cx->priv)
    {
      done = n & ~(size_t) 15;
      row_codes_vbmi (cx->priv, in + 3 * x0, done, cx->cell + x0, cx->t + x0, L, g, R, G, B);
    }
  else
#endif
#ifdef HAVE_ROW_V4
  if (cx->vec16 && x0 % 16 == 0 && n >= 16 && __builtin_cpu_supports ("x86-64-v4"))
    {
      done = n & ~(size_t) 15;
      row_codes_v4 (in + 3 * x0, done, cx->lut, cx->cell + x0, cx->t + x0, L, g, R, G, B);
    }
#endif
  for (size_t i = done; i < n; i++)
    {
      const size_t x = x0 + i;
      const int32_t ci = cx->cell[x];
      const float t = cx->t[x];
      for (size_t c = 0; c < 3; c++)
        {
          const float a = L[c][ci], d = L[c][ci + 1] - L[c][ci];
          out[c][i] = cx->lut[in[3 * x + c]] * ((a + d * t) * g[c]);
        }
    }
}

/* The same without multipliers, luminance or flags (the flat-field set). */
CLONES static void
row_u8_rgb (const uint8_t *restrict in, size_t w, const float *restrict lut, float *restrict oR,
            float *restrict oG, float *restrict oB)
{
  for (size_t x = 0; x < w; x++)
    {
      oR[x] = lut[in[3 * x]];
      oG[x] = lut[in[3 * x + 1]];
      oB[x] = lut[in[3 * x + 2]];
    }
}

/* The multiplier rows of light k at image row y (strip row r): 3 x w
 * floats, gain[k*3+c] / F_kc (flat), times lz / far_lz (dirs).  Returns
 * false when there is nothing to multiply by. */
static bool
mult_rows (const fct_stack_t *s, const fct_stack_dest_t *d, size_t k, int y, int r, int rows,
           float *mult)
{
  const size_t w = (size_t) s->w;
  if (!d->flat && !d->gain && !d->dirs)
    return false;
  for (int ch = 0; ch < 3; ch++)
    {
      float *m = mult + (size_t) ch * w;
      float g = d->gain ? d->gain[k * 3 + ch] : 1.f;
      size_t fk = d->flat_of ? d->flat_of[k] : k;
      if (d->dirs)
        {
          /* m = (1 / F) * ((g * lz) / far_lz), in that order. */
          if (d->flat)
            fct_flat_inv_row (d->flat, fk, ch, y, m);
          else
            for (size_t x = 0; x < w; x++)
              m[x] = 1.f;
          const float *lz = d->dirs + ((k * 3 + 2) * rows + r) * w;
          float inv = 1.f / d->far_lz[k];
          for (size_t x = 0; x < w; x++)
            m[x] *= g * lz[x] * inv;
        }
      else if (d->flat)
        fct_flat_gain_row (d->flat, fk, ch, y, g, m);
      else
        for (size_t x = 0; x < w; x++)
          m[x] = g;
    }
  return true;
}

/* Rows of image k decoded at a time by the 8-bit path: a few rows of codes
 * stay in the core's cache between the decoder and the conversion. */
#define U8_CHUNK_ROWS 4

static int
read_image_u8 (fct_stack_t *s, size_t k, int y0, int rows, const fct_stack_dest_t *d, void *buf,
               float *mult, fct_err_t *err)
{
  const size_t w = (size_t) s->w, plane = (size_t) rows * w;
  const float *lut = s->enc[k] == ENC_SRGB ? s->lut8 : s->lin8;
  uint8_t *codes = buf;
  /* The fit's case, fused (row_u8_flat). */
  const bool fused = d->flat && !d->dirs && d->lum && d->unsat;
  fct_flat_xmap_t map = { 0 };
  float g[3] = { 1.f, 1.f, 1.f };
  if (fused)
    {
      fct_flat_xmap (d->flat, &map);
      for (int ch = 0; ch < 3; ch++)
        g[ch] = d->gain ? d->gain[k * 3 + ch] : 1.f;
    }
  const size_t fk = d->flat_of ? d->flat_of[k] : k;
  for (int c0 = 0; c0 < rows; c0 += U8_CHUNK_ROWS)
    {
      int n = rows - c0 < U8_CHUNK_ROWS ? rows - c0 : U8_CHUNK_ROWS;
      if (fct_image_reader_read_rows_u8 (s->rd[k], y0 + c0, y0 + c0 + n, 3, codes, err) != 0)
        return -1;
      for (int i = 0; i < n; i++)
        {
          const int r = c0 + i;
          const uint8_t *in = codes + (size_t) i * w * 3;
          float *oR = d->rgb + (k * 3 + 0) * plane + (size_t) r * w;
          float *oG = d->rgb + (k * 3 + 1) * plane + (size_t) r * w;
          float *oB = d->rgb + (k * 3 + 2) * plane + (size_t) r * w;
          float *oL = d->lum ? d->lum + k * plane + (size_t) r * w : NULL;
          uint8_t *un = d->unsat ? d->unsat + k * plane + (size_t) r * w : NULL;
          if (fused)
            {
              /* 16 floats of padding: the vector path loads 16 cells
               * from a vector's first one (and the next 16). */
              float lines[3][FCT_FLAT_MAX_CELLS + 1 + 16];
              int x_from = 0, i_from = 0;
              for (int ch = 0; ch < 3; ch++)
                fct_flat_line (d->flat, fk, ch, y0 + r, lines[ch]);
#ifdef HAVE_ROW_V4
              if (s->cell_ok)
                {
                  for (int ch = 0; ch < 3; ch++)
                    memset (lines[ch] + map.cells + 1, 0, 16 * sizeof (float));
                  const float *lp[3] = { lines[0], lines[1], lines[2] };
                  x_from = (int) (w & ~(size_t) 15);
                  row_u8_flat_v4 (in, (size_t) x_from, lut, s->cell, map.t, lp, g, oR, oG, oB,
                                  oL, un);
                  if ((size_t) x_from == w)
                    continue;
                  i_from = s->cell[x_from]; /* the tail's first cell */
                }
#endif
              row_u8_flat (in, lut, &map, lines[0], lines[1], lines[2], g, oR, oG, oB, oL, un,
                           x_from, i_from);
              continue;
            }
          bool any_mult = mult_rows (s, d, k, y0 + r, r, rows, mult);
          if (oL && un)
            {
              if (!any_mult)
                for (size_t x = 0; x < 3 * w; x++)
                  mult[x] = 1.f; /* exact: the products are the table values */
              row_u8_full (in, w, lut, mult, mult + w, mult + 2 * w, oR, oG, oB, oL, un);
              continue;
            }
          /* Fewer outputs asked for (the flat-field set asks for RGB only). */
          row_u8_rgb (in, w, lut, oR, oG, oB);
          if (any_mult)
            for (size_t x = 0; x < w; x++)
              {
                oR[x] *= mult[x];
                oG[x] *= mult[w + x];
                oB[x] *= mult[2 * w + x];
              }
          if (un)
            for (size_t x = 0; x < w; x++)
              un[x] = in[3 * x] != 255 && in[3 * x + 1] != 255 && in[3 * x + 2] != 255;
          if (oL)
            for (size_t x = 0; x < w; x++)
              oL[x] = LUMA (oR[x], oG[x], oB[x]);
        }
    }
  return 0;
}

/* The compact form (stack.h): the decoder writes image k's rows straight
 * into the strip; then the flat model's lines of those rows. */
static int
read_image_codes (fct_stack_t *s, size_t k, int y0, int rows, const fct_stack_dest_t *d,
                  size_t ls, fct_err_t *err)
{
  const size_t w = (size_t) s->w;
  if (fct_image_reader_read_rows_u8 (s->rd[k], y0, y0 + rows, 3,
                                     d->codes + k * (size_t) rows * w * 3, err) != 0)
    return -1;
  const size_t fk = d->flat_of ? d->flat_of[k] : k;
  const size_t cells = ls - 17;
  for (int c = 0; c < 3; c++)
    for (int r = 0; r < rows; r++)
      {
        float *L = d->line + (((size_t) r * s->n + k) * 3 + (size_t) c) * ls;
        if (d->flat)
          fct_flat_line (d->flat, fk, c, y0 + r, L);
        else
          L[0] = L[1] = 1.f;
        memset (L + cells + 1, 0, 16 * sizeof (float));
      }
  return 0;
}

/* 16-bit and float files: through the adapter's float rows. */
static int
read_image_float (fct_stack_t *s, size_t k, int y0, int rows, const fct_stack_dest_t *d,
                  float *buf, float *mult, fct_err_t *err)
{
  const size_t w = (size_t) s->w, plane = (size_t) rows * w;
  if (fct_image_reader_read_rows (s->rd[k], y0, y0 + rows, 3, buf, err) != 0)
    return -1;
  const bool integer = s->type[k] == FCT_PIX_U16;
  for (int r = 0; r < rows; r++)
    {
      const float *in = buf + (size_t) r * w * 3;
      bool any_mult = mult_rows (s, d, k, y0 + r, r, rows, mult);
      float *oR = d->rgb + (k * 3 + 0) * plane + (size_t) r * w;
      float *oG = d->rgb + (k * 3 + 1) * plane + (size_t) r * w;
      float *oB = d->rgb + (k * 3 + 2) * plane + (size_t) r * w;
      uint8_t *un = d->unsat ? d->unsat + k * plane + (size_t) r * w : NULL;
      if (un)
        for (size_t x = 0; x < w; x++)
          {
            bool sat = integer
                       && (in[3 * x] >= FCT_STACK_SAT_LEVEL || in[3 * x + 1] >= FCT_STACK_SAT_LEVEL
                           || in[3 * x + 2] >= FCT_STACK_SAT_LEVEL);
            un[x] = !sat;
          }
      for (size_t x = 0; x < w; x++)
        {
          oR[x] = decode (s, k, in[3 * x]);
          oG[x] = decode (s, k, in[3 * x + 1]);
          oB[x] = decode (s, k, in[3 * x + 2]);
        }
      if (any_mult)
        for (size_t x = 0; x < w; x++)
          {
            oR[x] *= mult[x];
            oG[x] *= mult[w + x];
            oB[x] *= mult[2 * w + x];
          }
      if (d->lum)
        {
          float *ol = d->lum + k * plane + (size_t) r * w;
          for (size_t x = 0; x < w; x++)
            ol[x] = LUMA (oR[x], oG[x], oB[x]);
        }
    }
  return 0;
}

static int
read_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  read_ctx_t *c = vctx;
  fct_stack_t *s = c->s;
  float *buf = s->buf[thread];
  float *mult = buf + s->buf_floats - (size_t) s->w * 3; /* the last 3 rows */
  for (size_t k = begin; k < end; k++)
    {
      int rc = c->d->codes ? read_image_codes (s, k, c->y0, c->rows, c->d, c->ls, err)
               : s->type[k] == FCT_PIX_U8
                 ? read_image_u8 (s, k, c->y0, c->rows, c->d, buf, mult, err)
                 : read_image_float (s, k, c->y0, c->rows, c->d, buf, mult, err);
      if (rc != 0)
        return -1;
    }
  return 0;
}

/* Per-thread buffers for strips of `rows`: the decoded rows (a whole strip
 * of floats when some image needs the float path, else U8_CHUNK_ROWS rows
 * of codes) and, last, 3 multiplier rows. */
static int
ensure_buffers (fct_stack_t *s, int threads, int rows, fct_err_t *err)
{
  const size_t w = (size_t) s->w;
  size_t dec;
  if (s->any_float)
    {
      if (!fct_size_mul3 ((size_t) rows, w, 3, &dec))
        return fct_err_set (err, FCT_ERANGE, "stack strip buffer size overflows");
    }
  else
    dec = (U8_CHUNK_ROWS * w * 3 + sizeof (float) - 1) / sizeof (float);
  size_t need = dec + w * 3;
  if (s->buf && threads <= s->threads && need <= s->buf_floats)
    return 0;
  if (s->buf)
    for (int t = 0; t < s->threads; t++)
      free (s->buf[t]);
  free (s->buf);
  s->threads = 0;
  s->buf_floats = 0;
  s->buf = calloc ((size_t) threads, sizeof *s->buf);
  if (!s->buf)
    return fct_err_set (err, FCT_ENOMEM, "stack buffers: out of memory");
  s->threads = threads;
  for (int t = 0; t < threads; t++)
    if (!(s->buf[t] = fct_alloc_array (need, sizeof (float), "stack strip buffer", err)))
      return -1;
  s->buf_floats = need;
  return 0;
}

/* The per-pixel cell index of the flat model, for the fused 8-bit case on
 * an AVX-512 CPU and for the compact form: cell[x] = i for x in [run[i],
 * run[i+1]) (all 0 without a model, whose t is then s->tzero).  cell_ok is
 * false when some aligned 16 pixels span more than 16 cells, which one
 * vector permute cannot reach (then the scalar loops run). */
static int
ensure_cells (fct_stack_t *s, const fct_stack_dest_t *d, fct_err_t *err)
{
  s->cell_ok = false;
  const bool fused = s->v4 && d->flat && !d->dirs && d->lum && d->unsat;
  if (!fused && !d->codes)
    return 0;
  const size_t w = (size_t) s->w;
  if (!s->cell && !(s->cell = fct_alloc_array (w, sizeof (int32_t), "flat cell map", err)))
    return -1;
  if (!d->flat)
    {
      if (!s->tzero && !(s->tzero = fct_alloc_array (w, sizeof (float), "stack cell map", err)))
        return -1;
      memset (s->tzero, 0, w * sizeof (float));
      memset (s->cell, 0, w * sizeof (int32_t));
      s->cell_ok = true;
      return 0;
    }
  fct_flat_xmap_t map;
  if (!flat_layout_ok (s, d->flat, &map))
    return 0; /* not the layout the vector path assumes: the scalar loop */
  for (int i = 0; i < map.cells; i++)
    for (int x = map.run[i]; x < map.run[i + 1]; x++)
      s->cell[x] = i;
  for (size_t x0 = 0; x0 + 16 <= w; x0 += 16)
    if (s->cell[x0 + 15] - s->cell[x0] > 15)
      return 0;
  s->cell_ok = true;
  return 0;
}

/* Checks a compact read and describes it in *d->compact. */
static int
setup_compact (fct_stack_t *s, const fct_stack_dest_t *d, size_t *ls, fct_err_t *err)
{
  if (!d->line || !d->compact || d->dirs || !fct_stack_compact (s, d->flat))
    return fct_err_set (err, FCT_EINTERNAL,
                        "stack_read: the compact form needs line and compact, far lights, "
                        "8-bit images of one encoding and a flat model covering the width");
  if (!d->gain && !s->ones)
    {
      if (!(s->ones = fct_alloc_array (s->n * 3, sizeof (float), "stack gains", err)))
        return -1;
      for (size_t i = 0; i < s->n * 3; i++)
        s->ones[i] = 1.f;
    }
  const float *lut = s->enc[0] == ENC_SRGB ? s->lut8 : s->lin8;
#ifdef FCT_HAVE_CODES_VBMI
  if (!s->vbmi && s->v4 && __builtin_cpu_supports ("avx512vbmi"))
    {
      if (posix_memalign (&s->vbmi, 64, sizeof (fct_codes_vbmi_t)) != 0)
        {
          s->vbmi = NULL;
          return fct_err_set (err, FCT_ENOMEM, "stack tables: out of memory");
        }
      fct_codes_vbmi_init (s->vbmi, lut);
    }
#endif
  *ls = line_stride (d->flat);
  fct_flat_xmap_t map = { .cells = 1 };
  if (d->flat)
    fct_flat_xmap (d->flat, &map);
  *d->compact = (fct_strip_codes_t){ .codes = d->codes,
                                     .lut = lut,
                                     .gain = d->gain ? d->gain : s->ones,
                                     .line = d->line,
                                     .line_stride = *ls,
                                     .cells = map.cells,
                                     .cell = s->cell,
                                     .t = d->flat ? map.t : s->tzero,
                                     .vec16 = s->cell_ok,
                                     .priv = s->vbmi };
  return 0;
}

int
fct_stack_read (fct_stack_t *s, fct_pool_t *pool, int y0, int rows, const fct_stack_dest_t *dest,
                fct_err_t *err)
{
  if (rows < 1 || y0 < 0 || y0 + rows > s->h)
    return fct_err_set (err, FCT_EINTERNAL, "stack_read: rows [%d, %d) outside 0..%d", y0,
                        y0 + rows, s->h);
  if (dest->dirs && !dest->far_lz)
    return fct_err_set (err, FCT_EINTERNAL, "stack_read: dirs without far_lz");
  int threads = pool ? fct_pool_threads (pool) : 1;
  if (ensure_buffers (s, threads, rows, err) != 0)
    return -1;
  if (ensure_cells (s, dest, err) != 0)
    return -1;
  size_t ls = 0;
  if (dest->codes && setup_compact (s, dest, &ls, err) != 0)
    return -1;
  read_ctx_t c = { .s = s, .y0 = y0, .rows = rows, .d = dest, .ls = ls };
  if (pool)
    return fct_pool_for (pool, s->n, 1, read_task, &c, err);
  return read_task (&c, 0, s->n, 0, err);
}
