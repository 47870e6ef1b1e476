/* cmd_synth.c: `facture synth OUT [options]` — make a virtual painting, a
 * synthetic capture folder with its ground truth (facture/synth.h,
 * docs/synth.md).  Parses arguments and calls fct_synth_write_capture;
 * nothing else. */
#include <errno.h>
#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "commands.h"
#include "facture/args.h"
#include "facture/err.h"
#include "facture/log.h"
#include "facture/synth.h"

static void
help (FILE *out)
{
  fprintf (out,
           "usage: facture synth OUT [options]\n"
           "\n"
           "Writes a virtual painting to the new (or empty) folder OUT: a capture folder\n"
           "(painting.json, dome.lp, dome.json, flat/, tiles/<rRR_cCC>/, depth/depth.tif,\n"
           "technical/ir.tif) and its ground truth in truth/ (normal, albedo, specular and\n"
           "height maps of the painting and of every tile, the tiles' true poses, every\n"
           "parameter).  Same arguments, same bytes, whatever --threads.  See docs/synth.md.\n"
           "\n"
           "options:\n"
           "  --tiles CxR          tile grid, columns x rows (2x2)\n"
           "  --tile-size WxH      photograph size in px (640x427; full size 4896x3263)\n"
           "  --lights N           LEDs used, 1..90, spread over the dome (90)\n"
           "  --seed N             random seed (1)\n"
           "  --format F           jpeg (sRGB, 8-bit) | tiff16 | png16 (linear, 16-bit) (jpeg)\n"
           "  --quality Q          JPEG quality 1..100 (92)\n"
           "  --dpi D              capture resolution (660)\n"
           "  --scanner-dpi D      depth map resolution (254)\n"
           "  --overlap F          nominal tile overlap, fraction of the side (0.10)\n"
           "  --threads N          threads, 0 = all cores (0)\n"
           "  --gain G             value of a white Lambertian facing an LED at r = R (0.85)\n"
           "  --white RHO          flat-field target reflectance (0.99)\n"
           "  --full-well E        electrons at value 1.0; 0 turns sensor noise off (20000)\n"
           "  --read-noise E       read noise, electrons rms (8)\n"
           "  --shininess M        Blinn-Phong exponent of the varnish (60)\n"
           "  --max-offset PX      true tile offsets within +-PX (4)\n"
           "  --max-rotation DEG   true tile rotations within +-DEG (0.5)\n"
           "  --depth-noise MM     scanner noise, rms (0.01)\n"
           "  --no-painting-truth  skip truth/{normal,albedo,specular,height}.exr\n"
           "  --no-ir              skip technical/ir.tif\n"
           "  --quiet              no progress lines\n");
}

static int usage_error (const char *fmt, ...) __attribute__ ((format (printf, 1, 2)));

static int
usage_error (const char *fmt, ...)
{
  va_list ap;
  va_start (ap, fmt);
  fprintf (stderr, "facture synth: ");
  vfprintf (stderr, fmt, ap);
  fprintf (stderr, "; run 'facture synth --help'\n");
  va_end (ap);
  return 2;
}

static int
parse_double (const char *s, double *out)
{
  char *end;
  errno = 0;
  double v = strtod (s, &end);
  if (errno || end == s || *end)
    return -1;
  *out = v;
  return 0;
}

static int
parse_pair (const char *s, int *a, int *b)
{
  char buf[64];
  if (strlen (s) >= sizeof buf)
    return -1;
  strcpy (buf, s);
  char *x = strchr (buf, 'x');
  if (!x)
    return -1;
  *x = '\0';
  return fct_arg_int (buf, 1, 1000000, a) < 0 || fct_arg_int (x + 1, 1, 1000000, b) < 0 ? -1 : 0;
}

int
fct_cmd_synth (int argc, char **argv)
{
  fct_synth_params_t p;
  fct_synth_params_default (&p);
  fct_log_t log = { NULL, FCT_LOG_INFO, "synth" };
  const char *out = NULL;
  for (int i = 1; i < argc; i++)
    {
      const char *a = argv[i];
      const char *v = i + 1 < argc ? argv[i + 1] : NULL;
      if (strcmp (a, "--help") == 0 || strcmp (a, "-h") == 0)
        {
          help (stdout);
          return 0;
        }
      if (strcmp (a, "--no-painting-truth") == 0)
        {
          p.painting_truth = false;
          continue;
        }
      if (strcmp (a, "--no-ir") == 0)
        {
          p.technical_ir = false;
          continue;
        }
      if (strcmp (a, "--quiet") == 0)
        {
          log.level = FCT_LOG_WARN;
          continue;
        }
      if (a[0] != '-')
        {
          if (out)
            return usage_error ("unexpected argument '%s' (OUT is already given)", a);
          out = a;
          continue;
        }
      if (!v)
        return usage_error ("%s needs a value", a);
      int bad = 0;
      double d;
      if (strcmp (a, "--tiles") == 0)
        bad = parse_pair (v, &p.tiles_x, &p.tiles_y);
      else if (strcmp (a, "--tile-size") == 0)
        bad = parse_pair (v, &p.tile_w, &p.tile_h);
      else if (strcmp (a, "--lights") == 0)
        bad = fct_arg_int (v, 1, 100000, &p.lights);
      else if (strcmp (a, "--seed") == 0)
        {
          char *end;
          errno = 0;
          unsigned long long s = strtoull (v, &end, 10);
          bad = errno || end == v || *end || v[0] == '-';
          p.seed = (uint64_t) s;
        }
      else if (strcmp (a, "--format") == 0)
        {
          if (strcmp (v, "jpeg") == 0 || strcmp (v, "jpg") == 0)
            p.format = FCT_SYNTH_JPEG;
          else if (strcmp (v, "tiff16") == 0)
            p.format = FCT_SYNTH_TIFF16;
          else if (strcmp (v, "png16") == 0)
            p.format = FCT_SYNTH_PNG16;
          else
            return usage_error ("--format: '%s' is not jpeg, tiff16 or png16", v);
        }
      else if (strcmp (a, "--quality") == 0)
        bad = fct_arg_int (v, 1, 100, &p.quality);
      else if (strcmp (a, "--threads") == 0)
        bad = fct_arg_int (v, 0, 1024, &p.threads);
      else if (parse_double (v, &d) < 0)
        bad = 1;
      else if (strcmp (a, "--dpi") == 0)
        p.dpi = d;
      else if (strcmp (a, "--scanner-dpi") == 0)
        p.scanner_dpi = d;
      else if (strcmp (a, "--overlap") == 0)
        p.overlap = d;
      else if (strcmp (a, "--gain") == 0)
        p.gain = d;
      else if (strcmp (a, "--white") == 0)
        p.white_reflectance = d;
      else if (strcmp (a, "--full-well") == 0)
        p.full_well_e = d;
      else if (strcmp (a, "--read-noise") == 0)
        p.read_noise_e = d;
      else if (strcmp (a, "--shininess") == 0)
        p.shininess = d;
      else if (strcmp (a, "--max-offset") == 0)
        p.max_offset_px = d;
      else if (strcmp (a, "--max-rotation") == 0)
        p.max_rotation_deg = d;
      else if (strcmp (a, "--depth-noise") == 0)
        p.depth_noise_mm = d;
      else
        return usage_error ("unknown option '%s'", a);
      if (bad)
        {
          fprintf (stderr, "facture synth: %s: bad value '%s'; run 'facture synth --help'\n", a,
                   v);
          return 2;
        }
      i++;
    }
  if (!out)
    return usage_error ("%s", "missing OUT folder");
  p.log = &log;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_synth_params_check (&p, &err) < 0)
    {
      fprintf (stderr, "facture synth: %s\n", err.msg);
      return 2;
    }
  if (fct_synth_write_capture (out, &p, &err) < 0)
    {
      fprintf (stderr, "facture synth: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  fct_log (&log, FCT_LOG_INFO, "synth: wrote %s", out);
  return 0;
}
