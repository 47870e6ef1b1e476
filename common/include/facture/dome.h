/* dome.h: the geometry of the 90-LED dome and per-pixel light directions.
 *
 * Dome frame: origin at the dome's centre on the painting plane, x right,
 * y toward the image top, z toward the camera, millimetres.  The camera sits
 * on the z axis looking down; the tile under the dome is centred on the
 * origin.  The default dome (DESIGN.md 8, issue 2) has 90 LEDs in 6 tiers of
 * 15 on a 700 mm diameter hemisphere (radius 350 mm), tiers at elevations
 * 10, 25, 40, 55, 70 and 85 degrees, each tier offset by half a step in
 * azimuth from the one below; LP order is tier by tier from the lowest,
 * azimuth increasing counter-clockwise from +x.
 *
 * dome.json (written by `facture synth`, read by `facture fit --per-pixel`):
 *   { "radius_mm": 350, "leds": [[x, y, z], ...] }   positions in mm.
 */
#ifndef FACTURE_DOME_H
#define FACTURE_DOME_H

#include <stddef.h>

#include "facture/err.h"
#include "facture/lp.h"
#include "facture/vec.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_DOME_MAX_LEDS 1000

  typedef struct
  {
    size_t count;
    double radius_mm;
    fct_vec3_t led_mm[FCT_DOME_MAX_LEDS];
  } fct_dome_t;

  /* Fills *dome with the default 90-LED, 6-tier, 350 mm-radius dome. */
  void fct_dome_default (fct_dome_t *dome);

  int fct_dome_read_json (const char *path, fct_dome_t *dome, fct_err_t *err);
  int fct_dome_write_json (const char *path, const fct_dome_t *dome, fct_err_t *err);

  /* The far-light LP of the dome: unit directions from the origin to each LED,
   * named name_fmt with the 1-based index (e.g. "img_%03zu.jpg").  name_fmt
   * must hold exactly one %zu (with an optional 0 flag and width) and may hold
   * %%; it is interpreted by dome.c, never passed to printf (FCT_EINVAL else).
   * Caller owns *lp; free with fct_lp_free. */
  int fct_dome_to_lp (const fct_dome_t *dome, const char *name_fmt, fct_lp_t *lp, fct_err_t *err);

  /* Unit direction from surface point p (mm, dome frame) to LED i, and the
   * squared distance (mm^2) for 1/r^2 fall-off (dist2 may be NULL).
   * i < dome->count is the caller's duty (asserted). */
  fct_vec3_t fct_dome_dir (const fct_dome_t *dome, size_t i, fct_vec3_t p, double *dist2);

  /* The centre of pixel (px, py) (image indices: x right, y down; the pixel
   * covers [px, px+1) x [py, py+1), so its centre is px + 0.5, py + 0.5) of
   * a width x height tile at `dpi`, centred under the dome, on the painting
   * plane in mm (dome frame: x right, y up, z = 0). */
  fct_vec3_t fct_dome_pixel_mm (double px, double py, int width, int height, double dpi);

#ifdef __cplusplus
}
#endif
#endif
