/* cmd_normals.c: `facture normals FILE --out N.exr|N.png` derives the
 * normal map of a PTM (peak of the luminance polynomial, reference
 * rti-formats.md 4.2) or an HSH .rti / web RTI (three virtual lights, 4.3)
 * through fct_rti_normals.  docs/rti.md is the user's page. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "commands.h"
#include "facture/image.h"
#include "facture/rtibasis.h"
#include "facture/rtifile.h"

static int
fail (const fct_err_t *err)
{
  fprintf (stderr, "facture normals: %s\n", err->msg);
  return fct_code_exit_status (err->code);
}

int
fct_cmd_normals (int argc, char **argv)
{
  const char *in = NULL, *out = NULL;
  for (int i = 1; i < argc; i++)
    {
      const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
      if (!strcmp (a, "--help") || !strcmp (a, "-h"))
        {
          printf ("usage: facture normals FILE --out N.exr|N.png\n"
                  "  FILE        tile.ptm (peak of the luminance polynomial, Malzbender 2001),\n"
                  "              tile.rti or a web RTI (HSH: photometric stereo on three virtual\n"
                  "              lights at 45 degrees), see docs/rti.md\n"
                  "  --out N     .exr: float unit vectors; .png: 16-bit 0.5 + 0.5 n\n"
                  "              frame: x right, y toward the image top, z toward the camera\n");
          return 0;
        }
      else if (!strcmp (a, "--out") && v)
        out = argv[++i];
      else if (a[0] == '-')
        {
          fprintf (stderr, "facture normals: unknown option or missing value: %s; see --help\n", a);
          return 2;
        }
      else if (!in)
        in = a;
      else
        {
          fprintf (stderr, "facture normals: one FILE only\n");
          return 2;
        }
    }
  if (!in || !out)
    {
      fprintf (stderr, "usage: facture normals FILE --out N.exr|N.png (see --help)\n");
      return 2;
    }
  const char *dot = strrchr (out, '.'), *ext = dot ? dot + 1 : "";
  bool exr = !strcasecmp (ext, "exr");
  if (!exr && strcasecmp (ext, "png"))
    {
      fprintf (stderr, "facture normals: --out %s: use .exr or .png\n", out);
      return 2;
    }
  fct_err_t err;
  fct_err_clear (&err);
  fct_rti_t rti;
  if (fct_rti_load (in, &rti, &err) < 0)
    return fail (&err);
  float *xyz;
  if (fct_rti_normals (&rti, &xyz, &err) < 0)
    {
      fct_rti_free (&rti);
      return fail (&err);
    }
  size_t n = (size_t)rti.width * (size_t)rti.height * 3;
  if (!exr)
    for (size_t i = 0; i < n; i++)
      xyz[i] = 0.5f + 0.5f * xyz[i];
  fct_image_t img = { rti.width, rti.height, 3, xyz };
  fct_image_write_opts_t wo = { exr ? FCT_PIX_F32 : FCT_PIX_U16, 0, NULL };
  int rc = fct_image_write (out, &img, &wo, &err);
  free (xyz);
  fct_rti_free (&rti);
  return rc < 0 ? fail (&err) : 0;
}
