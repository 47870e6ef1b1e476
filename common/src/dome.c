/* dome.c: dome geometry, dome.json, the far-light LP and per-point light
 * directions (facture/dome.h).
 *
 * The default dome follows DESIGN.md 8 and issue 2: 90 LEDs, 6 tiers of 15
 * on a hemisphere of radius 350 mm, tier elevations 10, 25, 40, 55, 70, 85
 * degrees; within a tier the azimuth steps by 24 degrees counter-clockwise
 * from +x, and odd tiers start half a step (12 degrees) round so that the
 * LEDs of neighbouring tiers interleave.  LED k (0-based) is tier k / 15,
 * position k % 15:
 *   az = 24 (k % 15) + 12 (tier % 2),  el = 10 + 15 tier  (degrees)
 *   p  = r (cos el cos az, cos el sin az, sin el)
 *
 * Near lights: a surface point p (mm, z = 0 on the painting plane) sees
 * LED i along (led_i - p) / |led_i - p| with fall-off 1 / |led_i - p|^2;
 * the LP's far-light directions are the same with p = 0.  At the edge of a
 * 186 mm tile (660 DPI x 4896 px) the two differ by up to ~15 degrees for
 * the low tiers, which is why per-pixel directions exist.
 *
 * dome.json: { "radius_mm": r, "leds": [[x, y, z], ...] } in mm.  On read
 * every field is checked: r finite and in (0, 100 m], 1..FCT_DOME_MAX_LEDS
 * LEDs, each exactly three finite numbers with z > 0 (an LED on or below
 * the painting plane cannot light it) and within 10 r of the centre.
 * The radius is descriptive; LED positions are what the science uses.
 */
#include "facture/dome.h"

#include <assert.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "facture/fs.h"
#include "facture/json.h"

#define DOME_TIERS 6
#define DOME_PER_TIER 15
#define DOME_RADIUS_MM 350.0
#define DOME_MAX_RADIUS_MM 100000.0

static double
deg (double d)
{
  return d * (M_PI / 180.0);
}

void
fct_dome_default (fct_dome_t *dome)
{
  memset (dome, 0, sizeof *dome);
  dome->radius_mm = DOME_RADIUS_MM;
  for (int t = 0; t < DOME_TIERS; t++)
    {
      double el = deg (10.0 + 15.0 * t);
      for (int j = 0; j < DOME_PER_TIER; j++)
        {
          double az = deg (24.0 * j + 12.0 * (t % 2));
          dome->led_mm[dome->count++]
              = fct_vec3 (DOME_RADIUS_MM * cos (el) * cos (az),
                          DOME_RADIUS_MM * cos (el) * sin (az), DOME_RADIUS_MM * sin (el));
        }
    }
}

int
fct_dome_read_json (const char *path, fct_dome_t *dome, fct_err_t *err)
{
  if (!path || !dome)
    return fct_err_set (err, FCT_EINVAL, "dome_read_json: NULL argument");
  fct_json_t *root = NULL;
  if (fct_json_read_file (path, &root, err) != 0)
    return -1;
  int rc = -1;
  fct_dome_t d;
  memset (&d, 0, sizeof d);
  if (fct_json_type (root) != FCT_JSON_OBJECT)
    {
      fct_err_set (err, FCT_EFORMAT, "%s: expected an object {\"radius_mm\": ..., \"leds\": [...]}",
                   path);
      goto done;
    }
  if (fct_json_req_number (root, "radius_mm", path, &d.radius_mm, err) != 0)
    goto done;
  if (!(d.radius_mm > 0 && d.radius_mm <= DOME_MAX_RADIUS_MM))
    {
      fct_err_set (err, FCT_ERANGE, "%s: field \"radius_mm\" is %g, expected a number in (0, %g]",
                   path, d.radius_mm, DOME_MAX_RADIUS_MM);
      goto done;
    }
  const fct_json_t *leds = fct_json_get (root, "leds");
  if (fct_json_type (leds) != FCT_JSON_ARRAY)
    {
      fct_err_set (err, FCT_EFORMAT, "%s: field \"leds\" must be an array of [x, y, z] in mm",
                   path);
      goto done;
    }
  size_t n = fct_json_len (leds);
  if (n < 1 || n > FCT_DOME_MAX_LEDS)
    {
      fct_err_set (err, FCT_ERANGE, "%s: field \"leds\" has %zu entries, expected 1..%d", path, n,
                   FCT_DOME_MAX_LEDS);
      goto done;
    }
  for (size_t i = 0; i < n; i++)
    {
      const fct_json_t *e = fct_json_at (leds, i);
      double v[3];
      bool ok = fct_json_type (e) == FCT_JSON_ARRAY && fct_json_len (e) == 3;
      for (size_t k = 0; ok && k < 3; k++)
        {
          const fct_json_t *c = fct_json_at (e, k);
          ok = fct_json_type (c) == FCT_JSON_NUMBER;
          v[k] = fct_json_number (c, NAN);
          ok = ok && isfinite (v[k]);
        }
      if (!ok)
        {
          fct_err_set (err, FCT_EFORMAT, "%s: leds[%zu] must be [x, y, z], three numbers in mm",
                       path, i);
          goto done;
        }
      fct_vec3_t p = fct_vec3 (v[0], v[1], v[2]);
      if (!(p.z > 0))
        {
          fct_err_set (
              err, FCT_ERANGE,
              "%s: leds[%zu] has z = %g mm; an LED must be above the painting plane (z > 0)", path,
              i, p.z);
          goto done;
        }
      if (fct_vec3_len (p) > 10 * d.radius_mm)
        {
          fct_err_set (
              err, FCT_ERANGE,
              "%s: leds[%zu] is %g mm from the centre, more than 10 x radius_mm (%g); check "
              "the units (mm)",
              path, i, fct_vec3_len (p), d.radius_mm);
          goto done;
        }
      d.led_mm[i] = p;
    }
  d.count = n;
  *dome = d;
  rc = 0;
done:
  fct_json_free (&root);
  return rc;
}

int
fct_dome_write_json (const char *path, const fct_dome_t *dome, fct_err_t *err)
{
  if (!path || !dome)
    return fct_err_set (err, FCT_EINVAL, "dome_write_json: NULL argument");
  if (dome->count < 1 || dome->count > FCT_DOME_MAX_LEDS)
    return fct_err_set (err, FCT_ERANGE, "%s: a dome of %zu LEDs, expected 1..%d", path,
                        dome->count, FCT_DOME_MAX_LEDS);
  fct_jw_t w;
  fct_jw_init (&w);
  fct_jw_object_begin (&w);
  fct_jw_key (&w, "radius_mm");
  fct_jw_number (&w, dome->radius_mm);
  fct_jw_key (&w, "leds");
  fct_jw_array_begin (&w);
  for (size_t i = 0; i < dome->count; i++)
    {
      fct_jw_array_begin (&w);
      fct_jw_number (&w, dome->led_mm[i].x);
      fct_jw_number (&w, dome->led_mm[i].y);
      fct_jw_number (&w, dome->led_mm[i].z);
      fct_jw_array_end (&w);
    }
  fct_jw_array_end (&w);
  fct_jw_object_end (&w);
  int rc = fct_jw_write_file (&w, path, err);
  fct_jw_free (&w);
  return rc;
}

/* name_fmt must hold exactly one "%zu" conversion, optionally with a '0'
 * flag and a width ("%03zu"), and may hold "%%".  It is interpreted here,
 * never handed to printf, so a caller's string cannot be a format attack. */
static int
format_name (const char *fmt, size_t index, char *out, size_t cap, fct_err_t *err)
{
  size_t n = 0;
  int conversions = 0;
  for (const char *p = fmt; *p; p++)
    {
      char piece[64];
      size_t pl;
      if (*p != '%')
        {
          piece[0] = *p;
          pl = 1;
        }
      else if (p[1] == '%')
        {
          piece[0] = '%';
          pl = 1;
          p++;
        }
      else
        {
          const char *q = p + 1;
          bool zero = false;
          if (*q == '0')
            {
              zero = true;
              q++;
            }
          int width = 0;
          while (*q >= '0' && *q <= '9' && width < 100)
            width = width * 10 + (*q++ - '0');
          if (q[0] != 'z' || q[1] != 'u' || width >= 40)
            return fct_err_set (
                err, FCT_EINVAL,
                "LP name format \"%s\": only %%zu (e.g. \"img_%%03zu.jpg\") and %%%% "
                "are accepted",
                fmt);
          conversions++;
          int k = zero ? snprintf (piece, sizeof piece, "%0*zu", width, index)
                       : snprintf (piece, sizeof piece, "%*zu", width, index);
          pl = (size_t)k;
          p = q + 1;
        }
      if (n + pl >= cap)
        return fct_err_set (err, FCT_ERANGE, "LP name format \"%s\": name too long", fmt);
      memcpy (out + n, piece, pl);
      n += pl;
    }
  out[n] = '\0';
  if (conversions != 1)
    return fct_err_set (err, FCT_EINVAL,
                        "LP name format \"%s\": needs exactly one %%zu for the image number", fmt);
  return 0;
}

int
fct_dome_to_lp (const fct_dome_t *dome, const char *name_fmt, fct_lp_t *lp, fct_err_t *err)
{
  if (!dome || !name_fmt || !lp)
    return fct_err_set (err, FCT_EINVAL, "dome_to_lp: NULL argument");
  lp->count = 0;
  lp->entries = NULL;
  if (dome->count < 1 || dome->count > FCT_DOME_MAX_LEDS)
    return fct_err_set (err, FCT_ERANGE, "dome of %zu LEDs, expected 1..%d", dome->count,
                        FCT_DOME_MAX_LEDS);
  char name[FCT_PATH_MAX];
  if (format_name (name_fmt, 1, name, sizeof name, err) != 0)
    return -1;
  fct_lp_t out = { 0, NULL };
  out.entries = calloc (dome->count, sizeof *out.entries);
  if (!out.entries)
    return fct_err_set (err, FCT_ENOMEM, "dome_to_lp: out of memory");
  for (size_t i = 0; i < dome->count; i++)
    {
      fct_vec3_t d = fct_vec3_normalize (dome->led_mm[i]);
      if (fct_vec3_len (d) == 0 || !isfinite (d.x) || !isfinite (d.y) || !isfinite (d.z))
        {
          fct_lp_free (&out);
          return fct_err_set (err, FCT_EINVAL, "dome LED %zu is at the centre or not finite",
                              i + 1);
        }
      if (format_name (name_fmt, i + 1, name, sizeof name, err) != 0)
        {
          fct_lp_free (&out);
          return -1;
        }
      out.entries[i].name = strdup (name);
      if (!out.entries[i].name)
        {
          fct_lp_free (&out);
          return fct_err_set (err, FCT_ENOMEM, "dome_to_lp: out of memory");
        }
      out.entries[i].dir = d;
      out.count = i + 1;
    }
  *lp = out;
  return 0;
}

fct_vec3_t
fct_dome_dir (const fct_dome_t *dome, size_t i, fct_vec3_t p, double *dist2)
{
  assert (dome && i < dome->count); /* an index from our own loop */
  fct_vec3_t v = fct_vec3_sub (dome->led_mm[i], p);
  double d2 = fct_vec3_dot (v, v);
  if (dist2)
    *dist2 = d2;
  return fct_vec3_normalize (v);
}

fct_vec3_t
fct_dome_pixel_mm (double px, double py, int width, int height, double dpi)
{
  double mm_per_px = 25.4 / dpi;
  return fct_vec3 ((px + 0.5 - 0.5 * width) * mm_per_px, (0.5 * height - (py + 0.5)) * mm_per_px,
                   0.0);
}
