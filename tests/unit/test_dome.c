/* Unit tests of facture/dome.h: the default dome's layout, dome.json round
 * trip and bad files, the LP it gives, per-point directions and pixel
 * positions. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "check.h"
#include "facture/dome.h"
#include "facture/fs.h"

static fct_dome_t dome, back;

static void
bad_json (const char *dir, const char *text, fct_code_t code, const char *needle)
{
  char path[1024];
  snprintf (path, sizeof path, "%s/bad.json", dir);
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_write_file (path, text, strlen (text), &err) == 0);
  fct_err_clear (&err);
  int rc = fct_dome_read_json (path, &back, &err);
  CHECK_MSG (rc == -1 && err.code == code, "<<%s>>: rc %d code %d %s", text, rc, (int)err.code,
             err.msg);
  CHECK_MSG (strstr (err.msg, needle) && strstr (err.msg, "bad.json"),
             "<<%s>>: message \"%s\" lacks \"%s\"", text, err.msg, needle);
}

int
main (void)
{
  fct_err_t err;
  fct_err_clear (&err);
  fct_dome_default (&dome);
  CHECK (dome.count == 90 && dome.radius_mm == 350);
  /* Every LED on the 350 mm sphere (1e-9 mm: double rounding of r cos sin),
   * tier elevations 10..85 deg, 24 deg azimuth steps, odd tiers offset 12. */
  int on_sphere = 1, elev_ok = 1, az_ok = 1;
  for (size_t k = 0; k < 90; k++)
    {
      fct_vec3_t p = dome.led_mm[k];
      on_sphere &= fabs (fct_vec3_len (p) - 350) < 1e-9;
      int tier = (int)k / 15, j = (int)k % 15;
      double el = asin (p.z / 350) * 180 / M_PI;
      elev_ok &= fabs (el - (10 + 15 * tier)) < 1e-9;
      double az = atan2 (p.y, p.x) * 180 / M_PI;
      double want = 24.0 * j + 12.0 * (tier % 2);
      double diff = fmod (az - want + 720, 360);
      az_ok &= diff < 1e-9 || diff > 360 - 1e-9;
    }
  CHECK (on_sphere && elev_ok && az_ok);
  /* LED 1 is at azimuth 0 (+x), lowest tier; LED 16 starts the second tier
   * half a step round, counter-clockwise (toward +y). */
  CHECK_NEAR (dome.led_mm[0].y, 0, 1e-12);
  CHECK (dome.led_mm[0].x > 0);
  CHECK (dome.led_mm[15].y > 0 && dome.led_mm[15].x > 0);
  CHECK (dome.led_mm[1].y > 0); /* CCW: second LED toward +y */

  /* LP. */
  fct_lp_t lp = { 0 };
  REQUIRE (fct_dome_to_lp (&dome, "img_%03zu.jpg", &lp, &err) == 0);
  CHECK (lp.count == 90);
  CHECK (!strcmp (lp.entries[0].name, "img_001.jpg")
         && !strcmp (lp.entries[89].name, "img_090.jpg"));
  CHECK_NEAR (lp.entries[0].dir.z, sin (10 * M_PI / 180), 1e-12);
  CHECK_NEAR (fct_vec3_len (lp.entries[44].dir), 1, 1e-12);
  fct_lp_free (&lp);
  REQUIRE (fct_dome_to_lp (&dome, "%zu%%.png", &lp, &err) == 0);
  CHECK (!strcmp (lp.entries[9].name, "10%.png"));
  fct_lp_free (&lp);
  const char *bad_fmts[] = { "img.jpg", "%s.jpg", "%d.jpg", "%zu_%zu.jpg", "%n", "%zd", "%999zu" };
  for (size_t i = 0; i < sizeof bad_fmts / sizeof bad_fmts[0]; i++)
    {
      fct_err_clear (&err);
      CHECK_MSG (fct_dome_to_lp (&dome, bad_fmts[i], &lp, &err) == -1 && err.code == FCT_EINVAL
                     && lp.entries == NULL,
                 "format %s accepted", bad_fmts[i]);
    }

  /* Directions: from the centre, the far-light LP direction; from a point,
   * toward the LED with the right squared distance. */
  double d2;
  fct_vec3_t d0 = fct_dome_dir (&dome, 7, fct_vec3 (0, 0, 0), &d2);
  CHECK_NEAR (d2, 350.0 * 350.0, 1e-6);
  CHECK_NEAR (fct_vec3_dot (d0, fct_vec3_normalize (dome.led_mm[7])), 1, 1e-12);
  fct_vec3_t p = fct_vec3 (50, -30, 0);
  fct_vec3_t d1 = fct_dome_dir (&dome, 7, p, &d2);
  fct_vec3_t v = fct_vec3_sub (dome.led_mm[7], p);
  CHECK_NEAR (d2, fct_vec3_dot (v, v), 1e-6);
  CHECK_NEAR (fct_vec3_len (d1), 1, 1e-12);
  /* p + sqrt(d2) * d1 lands on the LED (1e-9 mm). */
  fct_vec3_t hit = fct_vec3 (p.x + sqrt (d2) * d1.x, p.y + sqrt (d2) * d1.y, sqrt (d2) * d1.z);
  CHECK_NEAR (fct_vec3_len (fct_vec3_sub (hit, dome.led_mm[7])), 0, 1e-9);
  (void)fct_dome_dir (&dome, 0, p, NULL); /* dist2 may be NULL */

  /* Pixel positions: 254 DPI is 0.1 mm per pixel.  In a 100 x 50 tile the
   * centre of pixel (0, 0) is at (-4.95, +2.45) mm (top-left, y up) and
   * pixel (99, 49) at (+4.95, -2.45); tolerances: double rounding. */
  fct_vec3_t a = fct_dome_pixel_mm (0, 0, 100, 50, 254);
  CHECK_NEAR (a.x, -4.95, 1e-12);
  CHECK_NEAR (a.y, 2.45, 1e-12);
  CHECK (a.z == 0);
  fct_vec3_t b = fct_dome_pixel_mm (99, 49, 100, 50, 254);
  CHECK_NEAR (b.x, 4.95, 1e-12);
  CHECK_NEAR (b.y, -2.45, 1e-12);
  fct_vec3_t c = fct_dome_pixel_mm (49.5, 24.5, 100, 50, 254);
  CHECK_NEAR (c.x, 0, 1e-12);
  CHECK_NEAR (c.y, 0, 1e-12);

  /* dome.json round trip: 17-digit numbers, so positions come back exactly. */
  char dir[512], path[1024];
  snprintf (dir, sizeof dir, "%s/fct_test_dome_XXXXXX",
            getenv ("TMPDIR") ? getenv ("TMPDIR") : "/tmp");
  REQUIRE (mkdtemp (dir));
  snprintf (path, sizeof path, "%s/dome.json", dir);
  REQUIRE (fct_dome_write_json (path, &dome, &err) == 0);
  REQUIRE (fct_dome_read_json (path, &back, &err) == 0);
  CHECK (back.count == 90 && back.radius_mm == 350);
  CHECK (memcmp (back.led_mm, dome.led_mm, 90 * sizeof (fct_vec3_t)) == 0);

  /* A hand-written dome. */
  snprintf (path, sizeof path, "%s/small.json", dir);
  const char *small
      = "{\"radius_mm\": 100, \"leds\": [[0, 0, 100], [50, 0, 86.6]], \"note\": \"x\"}";
  REQUIRE (fct_write_file (path, small, strlen (small), &err) == 0);
  REQUIRE (fct_dome_read_json (path, &back, &err) == 0);
  CHECK (back.count == 2 && back.led_mm[1].x == 50);

  /* Bad dome files. */
  bad_json (dir, "[]", FCT_EFORMAT, "expected an object");
  bad_json (dir, "{\"leds\": [[0,0,1]]}", FCT_EFORMAT, "\"radius_mm\" is missing");
  bad_json (dir, "{\"radius_mm\": \"350\", \"leds\": [[0,0,1]]}", FCT_EFORMAT, "must be a number");
  bad_json (dir, "{\"radius_mm\": -1, \"leds\": [[0,0,1]]}", FCT_ERANGE, "radius_mm");
  bad_json (dir, "{\"radius_mm\": 350}", FCT_EFORMAT, "\"leds\"");
  bad_json (dir, "{\"radius_mm\": 350, \"leds\": []}", FCT_ERANGE, "0 entries");
  bad_json (dir, "{\"radius_mm\": 350, \"leds\": [[0,0,1], [0,1]]}", FCT_EFORMAT, "leds[1]");
  bad_json (dir, "{\"radius_mm\": 350, \"leds\": [[0,0,1], [0,1,\"z\"]]}", FCT_EFORMAT, "leds[1]");
  bad_json (dir, "{\"radius_mm\": 350, \"leds\": [[0,0,-5]]}", FCT_ERANGE, "leds[0] has z = -5");
  bad_json (dir, "{\"radius_mm\": 350, \"leds\": [[0,0,0]]}", FCT_ERANGE, "above the painting");
  bad_json (dir, "{\"radius_mm\": 350, \"leds\": [[0,0,350000]]}", FCT_ERANGE, "units");
  bad_json (dir, "{\"radius_mm\": 350, \"leds\": [[0,0,1]", FCT_EFORMAT, ":1:");
  {
    /* 1001 LEDs. */
    size_t cap = 20 + 1001 * 10;
    char *t = malloc (cap);
    REQUIRE (t);
    size_t n = (size_t)snprintf (t, cap, "{\"radius_mm\": 350, \"leds\": [");
    for (int i = 0; i < 1001; i++)
      n += (size_t)snprintf (t + n, cap - n, "%s[0,0,1]", i ? "," : "");
    snprintf (t + n, cap - n, "]}");
    bad_json (dir, t, FCT_ERANGE, "1001 entries");
    free (t);
  }
  fct_err_clear (&err);
  snprintf (path, sizeof path, "%s/none.json", dir);
  CHECK (fct_dome_read_json (path, &back, &err) == -1 && err.code == FCT_ENOENT);
  fct_dome_t empty;
  memset (&empty, 0, sizeof empty);
  fct_err_clear (&err);
  CHECK (fct_dome_write_json (path, &empty, &err) == -1 && !fct_is_file (path));
  fct_err_clear (&err);
  CHECK (fct_rm_rf (dir, &err) == 0);
  return fct_check_done ();
}
