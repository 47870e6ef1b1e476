/* rti_fit.h: PTM and HSH least-squares fitting of the linear, flat-fielded
 * stack, as a strip sink of the tile fit (facture/fit.h), and the
 * leave-one-out relighting test.
 *
 * The fit engine decodes the photographs once and hands every strip to
 * each registered sink; this one fits, per pixel and per channel, the
 * coefficients c minimising sum_k (I_k - w(l_k) . c)^2 over the lights k
 * (optionally only those the normal fit kept: the strip's `used` mask), for
 * the bases asked for (rtibasis.h), and writes at the end:
 *   OUT/tile.rti        HSH order 2 or 3 (CHI .rti, hsh.h)
 *   OUT/tile.ptm        PTM 1.2 LRGB, or RGB when only RGB is asked for;
 *   OUT/tile-rgb.ptm    RGB when both are asked for (ptm.h)
 *   OUT/web-hsh/, OUT/web-ptm/   web RTIs (webrti.h) with the viewer page
 *                       index.html, for HSH and PTM-LRGB
 * LRGB: the luminance polynomial is fitted to the mean of R, G, B and the
 * albedo is the least-squares ratio rho_c = <I_c, L> / <L, L>, rescaled so
 * that its largest channel is 1 (full use of the 8-bit albedo bytes), L
 * taking the scale.
 *
 * Memory: the quantisation ranges are only known once every pixel is
 * fitted, and the coefficients of a full tile (4896 x 3263 x 27 floats for
 * HSH3 alone = 1.7 GB) must not be held.  Each strip's coefficients go to
 * an anonymous temporary file as IEEE half floats (2 bytes; relative error
 * 2^-11, at most 1/16 of one 8-bit code of the final files, see
 * rti_fit.c), with running per-plane min/max; end() quantises in a second,
 * sequential pass over that file and streams the rows into the writers.
 * Resident memory is a few chunk buffers (64 rows x width x planes): 23 MB
 * while fitting, under 70 MB in the final pass, for a full tile with HSH3 +
 * PTM-LRGB (measured: +14 MB peak RSS at 1224 x 816); the temporary file is
 * width x height x 2 bytes x planes (1.15 GB for that case), an unlinked
 * file in tmp_dir (FCT_RTI_TEMP=memory: a memfd instead, when that is at
 * most a quarter of MemAvailable and opts.tmp_dir is not given).
 *
 * Leave-one-out (eval_lights > 0): for a spread of held-out lights i
 * (farthest-point sampling on the light directions), every basis
 * (PTM-LRGB, PTM-RGB, HSH2, HSH3) is refitted without light i, relit at
 * light i and compared with photograph i, both clamped to [0, 1] and
 * encoded to sRGB: PSNR over all pixels and channels, and SSIM (8x8
 * windows, stride 4, on sRGB luma, C1 = 0.01^2, C2 = 0.03^2) inside 8-row
 * blocks of each strip.  The refit is exact (the normal equations minus
 * light i), not approximated, and uses the unquantised coefficients.
 *
 * Thread rules: one fit object per tile; the sink's callbacks are called
 * by the fit engine in order and use the pool for the rows of a strip.
 */
#ifndef FACTURE_RTI_FIT_H
#define FACTURE_RTI_FIT_H

#include <stdbool.h>
#include <stddef.h>

#include "facture/err.h"
#include "facture/fit.h"
#include "facture/json.h"
#include "facture/rtibasis.h"

#ifdef __cplusplus
extern "C" {
#endif

#define FCT_RTI_EVAL_MAX 64

typedef struct
{
  bool hsh;            /* write tile.rti */
  int hsh_order;       /* 2 or 3 */
  bool ptm_lrgb;       /* write tile.ptm as LRGB */
  bool ptm_rgb;        /* write an RGB PTM (tile.ptm, or tile-rgb.ptm beside an LRGB one) */
  bool web;            /* web RTIs for HSH and PTM-LRGB (those that are written) */
  int web_quality;     /* JPEG quality of the web planes; 0: 90 */
  bool use_mask;       /* fit only the samples the normal fit kept (strip->used) */
  int eval_lights;     /* > 0: leave-one-out over this many held-out lights */
  const char *out_dir; /* NULL: the out_dir the fit engine passes to end() */
  const char *tmp_dir; /* NULL: $TMPDIR, then /tmp */
} fct_rti_fit_opts_t;

/* HSH order 3, PTM-LRGB, web RTIs, no mask, no leave-one-out. */
void fct_rti_fit_opts_default (fct_rti_fit_opts_t *opts);

typedef struct fct_rti_fit fct_rti_fit_t;

/* Copies its input (the strings too).  Caller owns the result; free with
 * fct_rti_fit_destroy. */
int fct_rti_fit_new (const fct_rti_fit_opts_t *opts, fct_rti_fit_t **fit, fct_err_t *err);

/* The sink to put in fct_fit_opts_t.sinks; its ctx is fit, which must
 * outlive the fit run. */
fct_strip_sink_t fct_rti_fit_sink (fct_rti_fit_t *fit);

/* Leave-one-out figures of one basis, after end(). */
typedef struct
{
  fct_rti_basis_t basis;
  double psnr_db;     /* over every held-out light, pixel and channel */
  double ssim;        /* mean over windows and held-out lights; NAN if no window fitted */
  double psnr_min_db; /* of the worst held-out light */
} fct_rti_eval_t;

/* Number of held-out lights actually used (0 without eval) and the
 * per-basis figures (FCT_RTI_BASES entries, indexed by fct_rti_basis_t).
 * Borrowed, valid until the fit is destroyed. */
size_t fct_rti_fit_eval (const fct_rti_fit_t *fit, const fct_rti_eval_t **per_basis);

/* Appends the RTI part of a report as the members of the current JSON
 * object: files written, bases, mask, quantisation ranges, time spent in
 * this sink, temporary bytes, and the leave-one-out figures (held-out
 * light indices and directions, per basis and per light). */
void fct_rti_fit_report (const fct_rti_fit_t *fit, fct_jw_t *w);

/* Seconds spent in this sink's callbacks (fitting, temporary I/O, final
 * quantisation and writing): what the RTI products add to a tile fit. */
double fct_rti_fit_seconds (const fct_rti_fit_t *fit);

void fct_rti_fit_destroy (fct_rti_fit_t **fit_p);

/* Writes the viewer page (worker/web/rti-viewer.html, embedded at build
 * time) as dir/index.html. */
int fct_rti_write_viewer (const char *dir, fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
