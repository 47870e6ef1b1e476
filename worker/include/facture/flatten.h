/* flatten.h: low-frequency removal of a normal map (the published
 * workflow's Knald step, `facture fit --flatten N`).
 *
 * A normal field n is turned into its gradient field p = -nx/nz,
 * q = -ny/nz (the slopes of the surface it describes); a Gaussian low-pass
 * of (p, q) with standard deviation sigma = FCT_FLATTEN_SCALE / N pixels is
 * subtracted, and the normal is rebuilt as normalize(-p', -q', 1).  This is
 * a high-pass of the height field: bulges of the support, the tilt of a
 * tile and the residual bias of far-light directions go, while the
 * structure narrower than the cutoff stays.  The Gaussian's response
 * exp(-2 pi^2 sigma^2 f^2) falls to 1/2 at the wavelength
 * lambda_half = pi sigma / sqrt(ln 2 / 2) ~= 5.34 sigma: features narrower
 * than that are kept more than half, wider ones removed more than half.
 * N = 30 (default, impasto): sigma = 136.5 px, lambda_half = 729 px =
 * 28 mm at 660 DPI.  N = 3 (gilding): sigma = 1365 px.  docs/fit.md has
 * the table.
 *
 * Cost: the low-pass is computed on a grid of blocks of g = max(1, sigma/4)
 * pixels (block means, then a normalised Gaussian of sigma/g cells), and
 * bilinearly upsampled; the block box adds only sigma_box = g/sqrt(12)
 * ~= 0.07 sigma of extra blur.  Borders use normalised convolution (the
 * weights of pixels outside the tile are zero), so edges are not pulled
 * toward flat.  Memory: two floats per grid cell.
 *
 * Slopes are clamped at |nz| >= 0.05 (87 degrees of tilt): beyond that the
 * gradient is meaningless for a painting.
 */
#ifndef FACTURE_FLATTEN_H
#define FACTURE_FLATTEN_H

#include "facture/err.h"
#include "facture/pool.h"

#ifdef __cplusplus
extern "C" {
#endif

#define FCT_FLATTEN_SCALE 4096.0
#define FCT_FLATTEN_DEFAULT 30
#define FCT_FLATTEN_MAX 4096

/* sigma in pixels of the low-pass for strength n >= 1. */
double fct_flatten_sigma_px (int n);

/* Flattens the width x height map of interleaved unit normals in place
 * (3 floats per pixel, rows top first, frame x right / y up / z to camera).
 * n = 0 leaves it unchanged; n in 1..FCT_FLATTEN_MAX.  pool may be NULL
 * (then it runs on the calling thread).  Returns 0, or -1 (FCT_EINVAL for
 * n, FCT_ENOMEM). */
int fct_flatten_normals (float *normal, int width, int height, int n, fct_pool_t *pool,
                         fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
