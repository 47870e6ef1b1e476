/* synth_internal.h: what the synth_*.c files share and nothing else sees.
 *
 * Randomness is counter-based: a draw is a hash of the seed and of the
 * draw's identity (which stroke, which pixel, which light), so results never
 * depend on the order in which threads run.  splitmix64's finaliser is the
 * mixing function (Steele, Lea, Flood, "Fast splittable pseudorandom number
 * generators", OOPSLA 2014); it passes BigCrush as a counter-based
 * generator when keys are distinct.
 */
#ifndef FACTURE_SYNTH_INTERNAL_H
#define FACTURE_SYNTH_INTERNAL_H

#include <math.h>
#include <stdint.h>

#include "facture/synth.h"

/* Stream identities (the first key of every hash). */
enum {
  SYN_STREAM_LAYOUT = 1,
  SYN_STREAM_STROKES,
  SYN_STREAM_REGIONS,
  SYN_STREAM_CRACKS,
  SYN_STREAM_NOISE_FIELDS,
  SYN_STREAM_PHOTO_NOISE,
  SYN_STREAM_FLAT_NOISE,
  SYN_STREAM_DEPTH_NOISE,
  SYN_STREAM_DEFORM,
  SYN_STREAM_UNDERDRAWING
};

static inline uint64_t
syn_mix (uint64_t z)
{
  z += 0x9e3779b97f4a7c15ULL;
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

static inline uint64_t
syn_hash4 (uint64_t a, uint64_t b, uint64_t c, uint64_t d)
{
  return syn_mix (syn_mix (syn_mix (syn_mix (a) ^ b) ^ c) ^ d);
}

/* Uniform in [0, 1) from the top 53 bits. */
static inline double
syn_unit (uint64_t h)
{
  return (double) (h >> 11) * (1.0 / 9007199254740992.0);
}

/* A standard normal from one 64-bit hash (Box-Muller on two 32-bit halves;
 * u1 in (0, 1] so the log is finite). */
static inline double
syn_gauss (uint64_t h)
{
  double u1 = ((double) (h >> 32) + 1.0) * (1.0 / 4294967296.0);
  double u2 = (double) (h & 0xffffffffu) * (1.0 / 4294967296.0);
  return sqrt (-2.0 * log (u1)) * cos (2.0 * M_PI * u2);
}

/* A cheap, nearly normal deviate (mean 0, variance 1) from one 64-bit hash:
 * the Irwin-Hall sum of four 16-bit uniforms, scaled.  Its tails stop at
 * +-3.46 sigma and its kurtosis is 2.7 instead of 3; for sensor noise that
 * is invisible, and it costs no log or cos (the photographs draw ~4 10^9). */
static inline double
syn_gauss_fast (uint64_t h)
{
  double sum = (double) (h & 0xffff) + (double) ((h >> 16) & 0xffff)
               + (double) ((h >> 32) & 0xffff) + (double) (h >> 48);
  return (sum * (1.0 / 65535.0) - 2.0) * 1.7320508075688772;
}

/* A sequential generator for building the surface (one thread). */
typedef struct {
  uint64_t key, n;
} syn_rng_t;

static inline double
syn_rng_unit (syn_rng_t *r)
{
  return syn_unit (syn_hash4 (r->key, r->n++, 0, 0));
}

static inline double
syn_rng_range (syn_rng_t *r, double lo, double hi)
{
  return lo + (hi - lo) * syn_rng_unit (r);
}

static inline double
syn_clamp (double x, double lo, double hi)
{
  return x < lo ? lo : (x > hi ? hi : x);
}

static inline double
syn_smoothstep (double e0, double e1, double x)
{
  double t = syn_clamp ((x - e0) / (e1 - e0), 0.0, 1.0);
  return t * t * (3.0 - 2.0 * t);
}

/* mm per pixel at dpi. */
static inline double
syn_pitch_mm (double dpi)
{
  return 25.4 / dpi;
}

/* --- shared by synth_render.c and synth_capture.c ---------------------- */

#include "facture/dome.h"
#include "facture/pool.h"

#define SYN_SRGB_LUT 4096

/* What a run shares between its stages (immutable during the pool loops). */
typedef struct {
  const fct_synth_params_t *p;
  const fct_synth_surface_t *surf;
  fct_synth_surface_info_t info;
  const fct_dome_t *dome; /* the LEDs in use, LP order */
  fct_pool_t *pool;
  double pitch_mm;        /* capture pixel pitch */
  int margin_px;          /* shadow margin around a tile's height grid */
  double bias_mm;         /* shadow ray start bias */
  double inv_full_well;   /* 1 / full_well_e, 0: no noise */
  double read_var;        /* (read_noise_e / full_well_e)^2 */
  float srgb_lut[SYN_SRGB_LUT + 1];
} syn_ctx_t;

/* A tile's truth on its own pixel grid (tile frame). */
typedef struct {
  int w, h;
  float *normal; /* w * h * 3, unit, tile surface frame */
  float *albedo; /* w * h * 3 */
  float *spec;   /* w * h */
  float *height; /* w * h, mm */
  fct_synth_hmap_t *hmap; /* (w + 2 margin) x (h + 2 margin) */
} syn_tile_t;

/* Fills ctx->srgb_lut and ctx->margin_px, ctx->bias_mm. */
void syn_ctx_prepare (syn_ctx_t *ctx);

/* Samples the surface through the tile's true pose. */
int syn_tile_make (const syn_ctx_t *ctx, const fct_synth_pose_t *pose, syn_tile_t *tile,
                   fct_err_t *err);
void syn_tile_free (syn_tile_t *tile);

/* Renders every light of tile `tile_index` into dir/img_NNN.ext. */
int syn_tile_render (const syn_ctx_t *ctx, const syn_tile_t *tile, int tile_index,
                     const char *dir, fct_err_t *err);

/* The flat-field set into dir. */
int syn_flat_render (const syn_ctx_t *ctx, const char *dir, fct_err_t *err);

/* Tile pixel (x, y) centre on the painting plane, dome frame mm. */
fct_vec3_t syn_pixel_mm (const syn_ctx_t *ctx, int x, int y);

#endif
