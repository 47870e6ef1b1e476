/* synth.h: the virtual painting — a synthetic RTI capture with its truth.
 *
 * `facture synth` is the ground truth of the whole project (DESIGN.md 9,
 * issue 2).  A procedural surface (support deformation, canvas weave, paint
 * strokes with impasto ridges, craquelure, painted colour regions, varnish
 * gloss) is defined continuously over the painting in millimetres, so that
 * any stage can be checked against it: the tiles' photographs sample it
 * through their true (offset, rotated) poses, the truth maps are evaluated
 * on the same pixel grids, and the depth map samples it at scanner
 * resolution.  The image formation is written out in docs/synth.md; the
 * fit must be able to invert exactly that.
 *
 * Layers of the implementation (one source per seam):
 *   synth_surface.c  the surface model: height, gradient, albedo, gloss
 *   synth_shadow.c   cast shadows: a maximum mipmap of the height grid and a
 *                    hierarchical march toward a near point light
 *   synth_render.c   one tile: pose-mapped sampling, the image formation
 *                    (near light, 1/r^2, Lambert + Blinn-Phong, shadows,
 *                    shot + read noise, encoding), the flat-field set
 *   synth_capture.c  the capture folder: layout, poses, painting.json,
 *                    dome files, depth map, truth maps, synth.json
 *
 * Determinism: every random draw comes from counter-based hashes of the
 * seed and the draw's identity (tile, light, pixel, channel), never from a
 * shared generator, so the output bytes do not depend on --threads.
 *
 * Frames: painting and tile pixels are image coordinates (origin top-left,
 * x right, y down, pixel centres at i + 0.5); normals and lights are in
 * the surface frame (x right, y up, z toward the camera), DESIGN.md 3.
 */
#ifndef FACTURE_SYNTH_H
#define FACTURE_SYNTH_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/log.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Limits on what a command line may ask for. */
#define FCT_SYNTH_MAX_TILES_SIDE 32  /* tiles per row or column */
#define FCT_SYNTH_MAX_TILE_DIM 16384 /* pixels per tile side */
#define FCT_SYNTH_MIN_TILE_DIM 16

typedef enum {
  FCT_SYNTH_JPEG,   /* sRGB-encoded 8-bit JPEG (the dome's usual output) */
  FCT_SYNTH_TIFF16, /* linear 16-bit TIFF, no sRGB encoding */
  FCT_SYNTH_PNG16   /* linear 16-bit PNG, no sRGB encoding */
} fct_synth_format_t;

/* Every parameter of a virtual painting (a plain value).  All of them are
 * recorded in truth/synth.json. */
typedef struct {
  uint64_t seed;
  int tiles_x, tiles_y;      /* grid: columns, rows */
  int tile_w, tile_h;        /* photograph size, px */
  int lights;                /* LEDs used, 1..90 (a spread subset when < 90) */
  double dpi;                /* capture resolution (660) */
  double scanner_dpi;        /* depth map resolution (254) */
  double overlap;            /* nominal overlap, fraction of the tile side (0.10) */
  fct_synth_format_t format;
  int quality;               /* JPEG quality 1..100 (92) */
  int threads;               /* 0: all cores */

  /* Photometry (docs/synth.md, "image formation"). */
  double gain;               /* linear value of a white Lambertian facing an LED at r = R (0.85) */
  double white_reflectance;  /* the flat-field target's reflectance (0.99) */
  double full_well_e;        /* electrons at linear value 1.0 (shot noise), 0: no shot noise */
  double read_noise_e;       /* read noise, electrons rms */
  double shininess;          /* Blinn-Phong exponent of the varnish lobe */

  /* Tile placement. */
  double max_offset_px;      /* true offsets uniform in +-this, per axis */
  double max_rotation_deg;   /* true rotations uniform in +-this */

  /* Depth scanner. */
  double depth_noise_mm;     /* Gaussian, rms */

  bool painting_truth;       /* write truth/{normal,albedo,specular,height}.exr */
  bool technical_ir;         /* write technical/ir.tif (underdrawing) */
  const fct_log_t *log;      /* progress; borrowed, may be NULL */
} fct_synth_params_t;

/* Fills *p with the defaults: 2x2 tiles of 640x427, 90 lights, seed 1,
 * JPEG q92, 660/254 DPI, 10 % overlap, gain 0.85, white 0.99, 20 000 e-
 * full well, 8 e- read noise, shininess 60, offsets +-4 px, rotations
 * +-0.5 deg, depth noise 0.01 mm, painting truth and IR on. */
void fct_synth_params_default (fct_synth_params_t *p);

/* Checks the parameters (sizes capped, ranges sane); the message names the
 * option ("--tile-size: 20000x427 exceeds 16384 px"). */
int fct_synth_params_check (const fct_synth_params_t *p, fct_err_t *err);

/* --- layout ------------------------------------------------------------ */

/* A tile's place: nominal (the grid) and true (what the photograph saw).
 * The true mapping from tile pixel coordinates t to painting pixel
 * coordinates P (both image coordinates, y down) is
 *   P = nominal + offset + c + R(rot) (t - c),   c = (tile_w / 2, tile_h / 2),
 *   R(a) = [cos a, -sin a; sin a, cos a]
 * (with y down, a positive angle turns the tile clockwise on screen). */
typedef struct {
  char id[24];          /* "r00_c01" */
  int row, col;
  double nominal_x, nominal_y; /* top-left corner, painting px */
  double offset_x, offset_y;   /* true offset, px */
  double rotation_deg;         /* true rotation */
} fct_synth_pose_t;

typedef struct {
  int painting_w, painting_h;  /* painting frame, px at dpi */
  double painting_w_mm, painting_h_mm;
  int overlap_x, overlap_y;    /* px */
  int ntiles;
  fct_synth_pose_t *tiles;     /* row-major, ntiles */
} fct_synth_layout_t;

/* The grid and the seeded true poses.  Caller owns layout->tiles; free with
 * fct_synth_layout_free. */
int fct_synth_layout_make (const fct_synth_params_t *p, fct_synth_layout_t *layout,
                           fct_err_t *err);
void fct_synth_layout_free (fct_synth_layout_t *layout);

/* Tile pixel coordinates (tx, ty) to painting pixel coordinates. */
void fct_synth_tile_to_painting (const fct_synth_pose_t *pose, int tile_w, int tile_h,
                                 double tx, double ty, double *px, double *py);

/* --- surface ----------------------------------------------------------- */

typedef struct fct_synth_surface fct_synth_surface_t;

/* What the surface is at one point. */
typedef struct {
  double height;        /* mm, toward the camera */
  double dh_du, dh_dv;  /* gradient in mm/mm along painting x (right) and y (DOWN) */
  float albedo[3];      /* diffuse reflectance rho, linear RGB, 0.05..0.85 */
  float specular;       /* Blinn-Phong strength ks (truth/specular.exr) */
} fct_synth_sample_t;

/* Builds the surface of a painting of w_mm x h_mm (strokes, cracks,
 * regions drawn from p->seed).  Immutable afterwards: evaluation is
 * thread-safe.  Caller owns the result; free with fct_synth_surface_destroy. */
int fct_synth_surface_new (const fct_synth_params_t *p, double w_mm, double h_mm,
                           fct_synth_surface_t **surf, fct_err_t *err);
void fct_synth_surface_destroy (fct_synth_surface_t **surf_p);

/* Height only (mm) at painting point (u, v) in mm (u right, v down). */
double fct_synth_surface_height (const fct_synth_surface_t *s, double u, double v);

/* Everything at (u, v); the gradient is a central difference of
 * fct_synth_surface_height with a step of FCT_SYNTH_GRAD_STEP_MM. */
void fct_synth_surface_eval (const fct_synth_surface_t *s, double u, double v,
                             fct_synth_sample_t *out);

/* Infrared reflectance (0..1) at (u, v): the ground seen through the paint
 * with the carbon underdrawing (technical/ir.tif). */
double fct_synth_surface_ir (const fct_synth_surface_t *s, double u, double v);

#define FCT_SYNTH_GRAD_STEP_MM 0.002

/* Figures of the built surface, for synth.json. */
typedef struct {
  int strokes, impasto_strokes;
  double deformation_mm;   /* amplitude of the support's deformation */
  double weave_mm;         /* canvas weave peak-to-peak */
  double weave_period_mm;
  double crack_depth_mm, crack_halfwidth_mm, crack_cell_mm;
  double relief_max_mm;    /* largest paint thickness a stroke stack can reach */
  double max_support_slope;/* bound on |grad| of the deformation */
  double ks_min, ks_max;
} fct_synth_surface_info_t;

void fct_synth_surface_info (const fct_synth_surface_t *s, fct_synth_surface_info_t *info);

/* --- cast shadows (public so that the tests can compare with a naive march) */

typedef struct fct_synth_hmap fct_synth_hmap_t;

/* A height grid of w x h samples (mm), sample (i, j) at grid coordinates
 * (i, j); pitch_mm between samples.  Copies its input and builds the
 * maximum mipmap.  Caller owns the result; free with fct_synth_hmap_destroy. */
int fct_synth_hmap_new (const float *heights, int w, int h, double pitch_mm,
                        fct_synth_hmap_t **hm, fct_err_t *err);
void fct_synth_hmap_destroy (fct_synth_hmap_t **hm_p);

/* True when the segment from the surface point at grid coordinates (gx, gy)
 * (its height taken from the grid, bilinear, plus bias_mm) to the light at
 * grid coordinates (lx, ly) and height lz_mm passes below the bilinear
 * surface somewhere within the grid.  Occluders outside the grid are not
 * seen.  Thread-safe. */
bool fct_synth_hmap_shadowed (const fct_synth_hmap_t *hm, double gx, double gy, double lx,
                              double ly, double lz_mm, double bias_mm);

/* Bilinear height at grid coordinates (clamped to the grid). */
double fct_synth_hmap_height (const fct_synth_hmap_t *hm, double gx, double gy);

/* --- the capture ------------------------------------------------------- */

/* Writes the capture folder `out_dir` (DESIGN.md 2, docs/synth.md):
 * painting.json, dome.lp, dome.json, flat/, tiles/<id>/, depth/depth.tif,
 * technical/ir.tif, truth/.  out_dir must not exist or be empty.
 * painting.json is written last, so a folder without it is not a capture.
 * Returns 0, or -1 with *err naming the file or option. */
int fct_synth_write_capture (const char *out_dir, const fct_synth_params_t *p, fct_err_t *err);

/* The file name of light k (0-based) in a tile folder: "img_001.jpg"... */
int fct_synth_image_name (const fct_synth_params_t *p, int k, char *out, size_t cap,
                          fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
