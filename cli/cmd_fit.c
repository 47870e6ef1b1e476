/* cmd_fit.c: `facture fit TILE_DIR ... --out OUT` — parses arguments and
 * calls fct_fit_tile (worker/include/facture/fit.h).  docs/fit.md is the
 * user's page. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "commands.h"
#include "facture/args.h"
#include "facture/err.h"
#include "facture/fit.h"
#include "facture/log.h"

static void
usage (FILE *out)
{
  fprintf (out,
           "usage: facture fit TILE_DIR --out OUT [options]\n"
           "  --lp FILE           light directions (default: CAPTURE/dome.lp above the tile)\n"
           "  --flat DIR          flat-field set (default: CAPTURE/flat when present)\n"
           "  --no-flat           no flat-field correction (albedo in camera units)\n"
           "  --flat-cache FILE   flat model cache (default CAPTURE/.facture-cache/flat-WxH.bin;\n"
           "                      'none' for no cache)\n"
           "  --white R           white-target reflectance (default: truth/synth.json, else 0.99)\n"
           "  --per-pixel         per-pixel light directions from the dome geometry\n"
           "  --dome FILE         dome.json (default: beside the LP file)\n"
           "  --dpi D             capture DPI (default: painting.json)\n"
           "  --input linear|srgb colour of 16-bit and float images (default auto:\n"
           "                      linear; 8-bit files are sRGB, RAW is linear)\n"
           "  --method robust|lsq photometric stereo (default robust)\n"
           "  --flatten N         low-frequency removal strength, 0 = off (default 30;\n"
           "                      sigma = 4096/N px, see docs/fit.md)\n"
           "  --spec-black B      black point of the published specular (default 0.8)\n"
           "  --threads N         threads (default: all cores)\n"
           "  --strip-rows N      rows per strip (default: automatic, at most 64)\n"
           "  --mem-limit MIB     strip memory budget (default 1024)\n"
           "  --log LEVEL         error|warn|info|debug (default info)\n"
           "  --rti               also write the RTI files (tile.rti, tile.ptm, web RTIs;\n"
           "                      docs/rti.md); any option below implies it:\n");
  fputs (fct_cli_rti_help (), out);
}

static int
parse_int (const char *opt, const char *v, long lo, long hi, long *out)
{
  if (fct_arg_long (v, lo, hi, out) != 0)
    {
      fprintf (stderr, "facture fit: %s needs an integer in %ld..%ld (got '%s')\n", opt, lo, hi,
               v ? v : "");
      return -1;
    }
  return 0;
}

static int
parse_double (const char *opt, const char *v, double lo, double hi, double *out)
{
  char *end = NULL;
  double x = v ? strtod (v, &end) : 0;
  if (!v || !*v || *end || !(x >= lo && x <= hi))
    {
      fprintf (stderr, "facture fit: %s needs a number in %g..%g (got '%s')\n", opt, lo, hi,
               v ? v : "");
      return -1;
    }
  *out = x;
  return 0;
}

int
fct_cmd_fit (int argc, char **argv)
{
  fct_fit_opts_t o;
  fct_fit_opts_default (&o);
  fct_log_t log = { .stream = stderr, .level = FCT_LOG_INFO, .tag = "fit" };
  const char *tile = NULL, *out = NULL;
  fct_rti_fit_opts_t rti_o; /* RTI sink (cmd_rti.c, worker/include/facture/rti_fit.h) */
  fct_rti_fit_opts_default (&rti_o);
  bool rti = false;
  for (int i = 1; i < argc; i++)
    {
      const char *a = argv[i];
      const char *v = i + 1 < argc ? argv[i + 1] : NULL;
      long n;
      double d;
      int r;
      if (!strcmp (a, "--help") || !strcmp (a, "-h"))
        {
          usage (stdout);
          return 0;
        }
      else if (!strcmp (a, "--no-flat"))
        o.no_flat = true;
      else if (!strcmp (a, "--per-pixel"))
        o.per_pixel = true;
      else if (!strcmp (a, "--rti"))
        rti = true;
      else if ((r = fct_cli_rti_option (argc, argv, &i, &rti_o)) != 0)
        {
          if (r < 0)
            return 2;
          rti = true;
        }
      else if (a[0] == '-' && a[1] == '-' && !v)
        {
          fprintf (stderr, "facture fit: %s needs a value\n", a);
          return 2;
        }
      else if (!strcmp (a, "--out"))
        out = argv[++i];
      else if (!strcmp (a, "--lp"))
        o.lp_path = argv[++i];
      else if (!strcmp (a, "--flat"))
        o.flat_dir = argv[++i];
      else if (!strcmp (a, "--flat-cache"))
        {
          o.flat_cache = argv[++i];
          if (!strcmp (o.flat_cache, "none"))
            o.flat_cache = "";
        }
      else if (!strcmp (a, "--dome"))
        o.dome_path = argv[++i];
      else if (!strcmp (a, "--white"))
        {
          if (parse_double (a, argv[++i], 1e-3, 1.0, &d) != 0)
            return 2;
          o.white = d;
        }
      else if (!strcmp (a, "--spec-black"))
        {
          if (parse_double (a, argv[++i], 0.01, 0.99, &d) != 0)
            return 2;
          o.spec_black = d;
        }
      else if (!strcmp (a, "--dpi"))
        {
          if (parse_double (a, argv[++i], 1, 100000, &d) != 0)
            return 2;
          o.dpi = d;
        }
      else if (!strcmp (a, "--input"))
        {
          i++;
          if (fct_input_color_parse (v, &o.input) != 0)
            {
              fprintf (stderr, "facture fit: --input is linear, srgb or auto (got '%s')\n", v);
              return 2;
            }
        }
      else if (!strcmp (a, "--method"))
        {
          i++;
          if (!strcmp (v, "robust"))
            o.method = FCT_FIT_ROBUST;
          else if (!strcmp (v, "lsq"))
            o.method = FCT_FIT_LSQ;
          else
            {
              fprintf (stderr, "facture fit: --method is robust or lsq (got '%s')\n", v);
              return 2;
            }
        }
      else if (!strcmp (a, "--flatten"))
        {
          if (parse_int (a, argv[++i], 0, 4096, &n) != 0)
            return 2;
          o.flatten = (int) n;
        }
      else if (!strcmp (a, "--threads"))
        {
          if (parse_int (a, argv[++i], 0, 1024, &n) != 0)
            return 2;
          o.threads = (int) n;
        }
      else if (!strcmp (a, "--strip-rows"))
        {
          if (parse_int (a, argv[++i], 1, 65536, &n) != 0)
            return 2;
          o.strip_rows = (int) n;
        }
      else if (!strcmp (a, "--mem-limit"))
        {
          if (parse_int (a, argv[++i], 16, 1 << 20, &n) != 0)
            return 2;
          o.mem_limit = (size_t) n << 20;
        }
      else if (!strcmp (a, "--log"))
        {
          if (fct_log_level_parse (argv[++i], &log.level) != 0)
            {
              fprintf (stderr, "facture fit: --log is error, warn, info or debug\n");
              return 2;
            }
        }
      else if (a[0] == '-')
        {
          fprintf (stderr, "facture fit: unknown option %s; see 'facture fit --help'\n", a);
          return 2;
        }
      else if (!tile)
        tile = a;
      else
        {
          fprintf (stderr, "facture fit: one TILE_DIR only (got '%s' and '%s')\n", tile, a);
          return 2;
        }
    }
  if (!tile || !out)
    {
      usage (stderr);
      return 2;
    }
  o.log = &log;
  fct_err_t err;
  fct_err_clear (&err);
  fct_rti_fit_t *rfit = NULL;
  if (rti && fct_rti_fit_new (&rti_o, &rfit, &err) == 0)
    o.sinks[o.nsinks++] = fct_rti_fit_sink (rfit);
  if (err.code != FCT_OK || fct_fit_tile (tile, out, &o, &err) != 0)
    {
      fct_rti_fit_destroy (&rfit);
      fprintf (stderr, "facture fit: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  fct_rti_fit_destroy (&rfit);
  return 0;
}
