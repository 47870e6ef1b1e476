/* normals.h: per-pixel photometric stereo on one strip of a linear stack —
 * normals, RGB albedo, the specular estimates, the median projection and the
 * residual map.
 *
 * The model is Lambertian: the luminance of pixel p under light k is
 * y_k = b . l_k with b = rho * n (Woodham 1980).  Two methods:
 *
 *  - FCT_FIT_LSQ: plain least squares over every light, b = P y with the
 *    3 x K pseudo-inverse P = (L^T L)^-1 L^T precomputed once for far lights.
 *  - FCT_FIT_ROBUST: (1) least squares over the samples that are not
 *    saturated; (2) `irls_iters` passes of iteratively reweighted least
 *    squares (Holland & Welsch 1977) with Tukey's biweight
 *    w = (1 - (e / c sigma)^2)^2 for |e| < c sigma, else 0, c = 3.5
 *    (Beaton & Tukey 1974), on the samples whose predicted cosine n.l is
 *    above `cos_min` (attached shadows and the terminator, where the clamped
 *    Lambertian model does not hold, are gated out).  Cast shadows (large
 *    negative residuals) and highlights (large positive residuals) get zero
 *    weight.  This is the "trimmed fit, then IRLS" recipe of
 *    reference/rti-formats.md 5, with a redescending weight so that outliers
 *    stop pulling entirely.  The first fit is trimmed: least squares over
 *    the samples between the per-pixel trim_low and 1 - trim_high
 *    luminance quantiles.  Every IRLS pass (up to 4; later ones keep the
 *    4th scale) re-estimates the scale robustly, sigma = 1.4826 MAD of the
 *    gated residuals (the median absolute residual, consistent for
 *    Gaussian noise; 8 bisection steps on [0, sqrt(2) RMS], counting 8-bit
 *    codes of the residuals on that bracket's 256 cells), never below
 *    sigma_floor + sigma_rel * rho.  Re-estimating each pass is what lets
 *    the fit shed shadows and highlights: freezing the scale after two
 *    passes tripled the error of the unit test's glossy sphere.
 *
 * After the fit, a final pass classifies every sample (shadow: gated out or
 * e < -c sigma; highlight: saturated or e > c sigma), writes the `used` mask,
 * and fits the RGB albedo for the fixed normal: rho_c = sum s I_c / sum s^2
 * over the kept samples, s = n . l_k.  So albedo is "from the same fit".
 *
 * Published-workflow products from the same strip: the median projection
 * (per-channel median over the lights, as Fiji's Z-project; found by 10
 * bisection steps on [0, min(max, 2 mean)] — the median of non-negative
 * samples is at most twice their mean — so exact to mean / 512; the first
 * 8 steps count 8-bit codes of the samples on that bracket's 256 cells, the
 * last 2 the floats) and the thresholded maximum projection for specular
 * (greyscale, raised black point, maximum: spec = clamp((g - B) / (1 - B)),
 * g = sRGB-encoded maximum luminance over the lights).  The residual
 * estimate of specular is the largest positive residual e = y - b.l over
 * the lit samples: what the Lambertian fit cannot explain.
 *
 * Layout: the strip is planar with x innermost.  The kernel copies 16
 * pixels x K lights at a time into the caller's scratch, contiguous (35 KB
 * for 90 far lights: inside L1), and runs every pass over that block with
 * 16-lane vectors, one per pixel quantity (AVX-512, AVX2 + FMA and baseline
 * x86-64 versions, picked once per fct_ps_t by the CPU's features).  All
 * three compute the same float operations in the same order, so their
 * results are identical (the unit test checks it).
 *
 * Cost (K = 90, measured): the passes over the block's samples, each a
 * few instructions per 16 samples; the quantile selections (trim, MAD,
 * median) count 8-bit codes of their values, 64 per compare (about 4.1 ns
 * per sample on one AVX-512 core from the compact strip, 13 Dec 2026
 * evening; see normals.c).  The copy from the strip was about a quarter
 * of the time in the last profile, the MAD's four selections a fifth
 * before their count loop was reworked (knocked out: 0.8 of 4.2 ns), the
 * IRLS accumulations and the residual passes most of the rest.
 * From the compact strip (3 code bytes per sample, converted in the copy:
 * the 8-bit case) ps_kernel measures 4.39 against 5.14 ns per sample with
 * VBMI's byte permutes for the table, 5.18 with gathers (AVX-512 without
 * VBMI: no gain, the gathers cost what the memory traffic did).  See normals.c for the
 * figures and for the cuts that were measured and not taken because they
 * change results.  The versions' outputs are bit-identical to a7d0728's
 * kernel (03a868e, 422cfe5 changed instructions, not results).
 *
 * Thread rules: a fct_ps_t is immutable after fct_ps_new and may be shared
 * by any number of threads; each call of fct_ps_fit_row uses only its
 * arguments (the caller gives each thread its own stats).
 */
#ifndef FACTURE_NORMALS_H
#define FACTURE_NORMALS_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/fit.h"
#include "facture/vec.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Upper bound of fct_ps_scratch_floats in units of lights (a caller may
 * size the scratch as lights x FCT_PS_CHUNK floats without asking). */
#define FCT_PS_CHUNK 256
/* Residual histogram: bins of FCT_PS_HIST_STEP in linear luminance. */
#define FCT_PS_HIST_BINS 2048
#define FCT_PS_HIST_STEP 1e-4

/* Which version of the kernel runs (they give identical results). */
typedef enum {
  FCT_PS_ISA_AUTO = 0, /* the widest this CPU has (default) */
  FCT_PS_ISA_BASE,     /* baseline x86-64 (SSE2), or portable C elsewhere */
  FCT_PS_ISA_V3,       /* x86-64-v3: AVX2 + FMA */
  FCT_PS_ISA_V4,       /* x86-64-v4: AVX-512; with VBMI where the CPU has it (the compact
                          strip's table lookups by byte permutes instead of gathers) */
  FCT_PS_ISA_V4_GATHER /* x86-64-v4 without VBMI (gathers), for tests and benchmarks */
} fct_ps_isa_t;

typedef struct {
  fct_fit_method_t method;
  int irls_iters;        /* robust passes after the initial fit; default 4 */
  double trim_low;       /* initial fit drops the darkest fraction; default 0.25 */
  double trim_high;      /* and the brightest fraction; default 0.1 */
  double tukey_c;        /* default 3.5 (about 85 % Gaussian efficiency; 4.685 gives 95 %
                            but converges more slowly through shadows and highlights) */
  double cos_min;        /* attached-shadow gate on n.l; default 0.1 */
  double sigma_floor;    /* absolute scale floor (linear); default 0.002 */
  double sigma_rel;      /* scale floor relative to rho; default 0.01 */
  double spec_black;     /* black point B of the published specular; default 0.8 */
  fct_ps_isa_t isa;      /* default FCT_PS_ISA_AUTO; the others are for tests and benchmarks */
} fct_ps_params_t;

void fct_ps_params_default (fct_ps_params_t *p);

typedef struct fct_ps fct_ps_t;

/* Precomputes the per-light tables for `lights` far-light unit directions
 * (copies its input).  Fails with FCT_EINVAL when lights < 3, when a
 * direction is not finite or not unit, or when the directions do not span
 * 3-D (then no pseudo-inverse exists), and when params->isa names a kernel
 * this CPU cannot run.  Caller owns *ps; free with
 * fct_ps_destroy. */
int fct_ps_new (size_t lights, const fct_vec3_t *dirs, const fct_ps_params_t *params,
                fct_ps_t **ps, fct_err_t *err);

/* fct_ps_new with the default parameters and kernel version isa (what the
 * tests and benches that compare the versions build). */
int fct_ps_new_isa (size_t lights, const fct_vec3_t *dirs, fct_ps_isa_t isa, fct_ps_t **ps,
                    fct_err_t *err);

void fct_ps_destroy (fct_ps_t **ps_p);

/* One row of n pixels of a planar strip.  For light k and pixel x:
 *   lum[k * stride + x], rgb[(k * 3 + c) * stride + x],
 *   dirs[(k * 3 + a) * stride + x] (NULL: the far directions of fct_ps_new),
 *   used[k * stride + x]: in, 1 where the sample is not saturated; out, 1
 *   where the final fit kept it (LSQ: every sample).
 * Or, from a strip in the compact form (fit.h, fct_strip_codes_t; far
 * lights only: dirs NULL), codes is set and lum, rgb are not read: the
 * row is pixels [0, n) of one strip row, light k's codes at codes[3 * (k *
 * stride + x) + c], its channel c line at line + (k * 3 + c) * line_kstride
 * (the strip's lines of this row: line_kstride = line_stride), the
 * table, gains, cells and t from cx; used is then an output only
 * (saturation comes from the codes).  The kernel converts the codes as the
 * strip's comment says, so both forms give the same results.
 * Borrowed for the call. */
typedef struct {
  size_t n, stride;
  const float *lum, *rgb, *dirs;
  uint8_t *used;
  const uint8_t *codes;
  const float *line;
  size_t line_kstride;
  const fct_strip_codes_t *cx;
  /* Optional (NULL: none): a consumer of the kernel's packed blocks (the
   * RTI fit, so that the samples are converted and read once for both).
   * Called for every block of the row, in increasing x0 from 0 by `lanes`
   * (the kernel's vector width: 16, 8 or 4), right after the block is
   * packed and before its fit, with its linear RGB: light k, channel c,
   * pixel x0 + i at rgb[(c * K + k) * lanes + i] (i < nb; lanes past nb
   * are 0), the planar form's floats bit for bit (fct_strip_rgb's).
   * rgb is borrowed for the call. */
  void (*block) (void *block_ctx, size_t x0, size_t nb, size_t lanes, const float *rgb);
  void *block_ctx;
} fct_ps_row_t;

/* Outputs for the n pixels of the row, interleaved as the map files are.
 * Any pointer may be NULL (that product is skipped). */
typedef struct {
  float *normal;   /* 3 per pixel, unit; (0,0,1) where the fit failed */
  float *albedo;   /* 3 per pixel, linear RGB */
  float *median;   /* 3 per pixel, linear, median over the lights */
  float *spec_res; /* 1 per pixel, largest positive residual (linear) */
  float *spec_max; /* 1 per pixel, published thresholded max projection, [0,1] */
  float *residual; /* 3 per pixel: RMS residual of kept samples, fraction kept,
                      fraction rejected as shadow */
} fct_ps_out_t;

typedef struct {
  uint64_t pixels, samples;
  uint64_t shadow, highlight, saturated; /* samples */
  uint64_t failed;                       /* pixels with < 3 kept samples or singular */
  double sum_rms;
  uint64_t hist[FCT_PS_HIST_BINS + 1];   /* per-pixel RMS residual; last bin: beyond */
} fct_ps_stats_t;

/* Floats of scratch that fct_ps_fit_row needs: 9 x 16 x lights + 48 x
 * ceil(lights / 4) + 16 (the packed block, the selections' codes and the
 * 64-byte alignment), at most lights x FCT_PS_CHUNK. */
size_t fct_ps_scratch_floats (const fct_ps_t *ps);

/* The lanes of the kernel's blocks (16, 8 or 4: its vector width; the
 * `lanes` that fct_ps_row_t.block receives). */
size_t fct_ps_lanes (const fct_ps_t *ps);

/* Fits one row.  scratch: fct_ps_scratch_floats floats owned by the calling
 * thread.  Never fails: a pixel that cannot be fitted gets the normal
 * (0,0,1), albedo 0 and counts in stats->failed. */
void fct_ps_fit_row (const fct_ps_t *ps, const fct_ps_row_t *row, const fct_ps_out_t *out,
                     fct_ps_stats_t *stats, float *scratch);

/* Adds b into a. */
void fct_ps_stats_add (fct_ps_stats_t *a, const fct_ps_stats_t *b);

/* Quantile q in [0,1] of the per-pixel RMS residual from the histogram
 * (bin centre; resolution FCT_PS_HIST_STEP). */
double fct_ps_stats_quantile (const fct_ps_stats_t *s, double q);

#ifdef __cplusplus
}
#endif
#endif
