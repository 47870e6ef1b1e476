/* cmd_relight.c: `facture relight FILE --light x,y,z --out IMG` renders a
 * PTM, an HSH .rti or a web RTI under one light with RTIViewer's equations
 * (common/src/rti_basis.c).  It parses arguments and calls the library;
 * docs/rti.md is the user's page.
 *
 * Colour: Facture's RTIs hold linear light (marked in .rti and web files;
 * a PTM cannot say, and is taken as linear unless --space display).  An
 * 8/16-bit output (.png .jpg .tif) is sRGB-encoded from linear values;
 * display-referred RTIs (other fitters) are written as they relight, the
 * way RTIViewer shows them.  EXR output is linear in both cases.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "commands.h"
#include "facture/color.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/rtibasis.h"
#include "facture/rtifile.h"

static int
fail (const char *verb, const fct_err_t *err)
{
  fprintf (stderr, "facture %s: %s\n", verb, err->msg);
  return fct_code_exit_status (err->code);
}

static int
parse_light (const char *s, fct_vec3_t *l)
{
  double v[3];
  char *end;
  const char *p = s;
  for (int i = 0; i < 3; i++)
    {
      v[i] = strtod (p, &end);
      if (end == p || !isfinite (v[i]))
        return -1;
      p = end;
      if (i < 2)
        {
          if (*p != ',')
            return -1;
          p++;
        }
    }
  if (*p)
    return -1;
  *l = fct_vec3 (v[0], v[1], v[2]);
  return fct_vec3_len (*l) > 0 && v[2] >= 0 ? 0 : -1;
}

typedef enum
{
  SPACE_AUTO,
  SPACE_LINEAR,
  SPACE_DISPLAY
} space_t;

static int
parse_space (const char *v, space_t *s)
{
  if (!v)
    return -1;
  if (!strcmp (v, "auto"))
    *s = SPACE_AUTO;
  else if (!strcmp (v, "linear"))
    *s = SPACE_LINEAR;
  else if (!strcmp (v, "display"))
    *s = SPACE_DISPLAY;
  else
    return -1;
  return 0;
}

int
fct_cmd_relight (int argc, char **argv)
{
  const char *in = NULL, *out = NULL, *light = NULL;
  space_t space = SPACE_AUTO;
  int depth = 8;
  for (int i = 1; i < argc; i++)
    {
      const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
      if (!strcmp (a, "--help") || !strcmp (a, "-h"))
        {
          printf ("usage: facture relight FILE --light x,y,z --out IMG [options]\n"
                  "  FILE              tile.ptm, tile.rti, or a web RTI folder / its info.json\n"
                  "  --light x,y,z     light direction: x right, y toward the image top, z toward\n"
                  "                    the camera (normalised; z >= 0)\n"
                  "  --out IMG         .png .jpg .tif (sRGB) or .exr (linear float)\n"
                  "  --depth 8|16      bits of a PNG/TIFF output (default 8)\n"
                  "  --space auto|linear|display  what the RTI's values are (default auto: from\n"
                  "                    the file; a PTM is taken as linear, Facture's own)\n");
          return 0;
        }
      else if (!strcmp (a, "--light") && v)
        light = argv[++i];
      else if (!strcmp (a, "--out") && v)
        out = argv[++i];
      else if (!strcmp (a, "--depth") && v)
        {
          depth = atoi (argv[++i]);
          if (depth != 8 && depth != 16)
            {
              fprintf (stderr, "facture relight: --depth is 8 or 16\n");
              return 2;
            }
        }
      else if (!strcmp (a, "--space") && v)
        {
          if (parse_space (argv[++i], &space) < 0)
            {
              fprintf (stderr, "facture relight: --space is auto, linear or display\n");
              return 2;
            }
        }
      else if (a[0] == '-')
        {
          fprintf (stderr, "facture relight: unknown option or missing value: %s; see --help\n", a);
          return 2;
        }
      else if (!in)
        in = a;
      else
        {
          fprintf (stderr, "facture relight: one FILE only\n");
          return 2;
        }
    }
  fct_vec3_t l;
  if (!in || !out || !light)
    {
      fprintf (stderr, "usage: facture relight FILE --light x,y,z --out IMG (see --help)\n");
      return 2;
    }
  if (parse_light (light, &l) < 0)
    {
      fprintf (stderr,
               "facture relight: --light '%s': expected three numbers x,y,z with z >= 0 "
               "and not all zero (e.g. 0,0.7,0.7 for light from the image top)\n",
               light);
      return 2;
    }
  const char *ext = fct_path_ext (out);
  bool exr = !strcasecmp (ext, "exr");
  if (!exr && strcasecmp (ext, "png") && strcasecmp (ext, "jpg") && strcasecmp (ext, "jpeg")
      && strcasecmp (ext, "tif") && strcasecmp (ext, "tiff"))
    {
      fprintf (stderr, "facture relight: --out %s: use .png, .jpg, .tif or .exr\n", out);
      return 2;
    }
  fct_err_t err;
  fct_err_clear (&err);
  fct_rti_t rti;
  if (fct_rti_load (in, &rti, &err) < 0)
    return fail ("relight", &err);
  bool linear
      = space == SPACE_LINEAR || (space == SPACE_AUTO && rti.transfer != FCT_RTI_TRANSFER_DISPLAY);
  float *rgb;
  if (fct_rti_relight (&rti, l, &rgb, &err) < 0)
    {
      fct_rti_free (&rti);
      return fail ("relight", &err);
    }
  size_t n = (size_t)rti.width * (size_t)rti.height * 3;
  if (exr && !linear)
    for (size_t i = 0; i < n; i++)
      rgb[i] = fct_srgb_to_linear (rgb[i]);
  else if (!exr && linear)
    fct_linear_to_srgb_n (rgb, n);
  fct_image_t img = { rti.width, rti.height, 3, rgb };
  fct_image_write_opts_t wo
      = { exr ? FCT_PIX_F32
              : (depth == 16 && strcasecmp (ext, "jpg") && strcasecmp (ext, "jpeg") ? FCT_PIX_U16
                                                                                    : FCT_PIX_U8),
          95, NULL };
  int rc = fct_image_write (out, &img, &wo, &err);
  free (rgb);
  fct_rti_free (&rti);
  if (rc < 0)
    return fail ("relight", &err);
  return 0;
}
