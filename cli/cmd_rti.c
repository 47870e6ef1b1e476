/* cmd_rti.c: `facture rti TILE_DIR --out OUT` writes only the RTI products
 * of a tile (tile.rti, tile.ptm, web RTIs with their viewer page) and,
 * with --eval, the leave-one-out relighting figures, into OUT/report.json.
 * It runs the tile fit (fct_fit_tile) with the RTI sink of
 * worker/include/facture/rti_fit.h, so the photographs are decoded,
 * linearised and flat-fielded exactly as for `facture fit`, with
 * fct_fit_opts_t.no_maps: the normal fit runs (its shadow/highlight
 * exclusions feed --rti-mask) but writes no map; its own report.json goes
 * to a scratch folder inside OUT that is removed.  Also here: the RTI
 * options shared with `facture fit` (fct_cli_rti_option).  docs/rti.md is
 * the user's page.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "commands.h"
#include "facture/args.h"
#include "facture/fit.h"
#include "facture/fs.h"
#include "facture/json.h"
#include "facture/log.h"
#include "facture/rti_fit.h"

static const char RTI_OPTS_HELP[]
    = "  --hsh 2|3|none      HSH order of tile.rti (default 3; order 4 is never written)\n"
      "  --ptm lrgb|rgb|both|none  PTM 1.2 format of tile.ptm (default lrgb; both: tile.ptm\n"
      "                      is LRGB and tile-rgb.ptm RGB)\n"
      "  --no-web            no web RTI folders (web-hsh/, web-ptm/ with index.html)\n"
      "  --web-quality Q     JPEG quality of the web planes (default 90)\n"
      "  --rti-mask          fit only the samples the normal fit kept (no shadows or\n"
      "                      highlights)\n"
      "  --rti-tmp DIR       folder for the coefficient scratch file (default $TMPDIR, /tmp)\n";

int
fct_cli_rti_option (int argc, char **argv, int *i, fct_rti_fit_opts_t *o)
{
  const char *a = argv[*i], *v = *i + 1 < argc ? argv[*i + 1] : NULL;
  if (!strcmp (a, "--no-web"))
    {
      o->web = false;
      return 1;
    }
  if (!strcmp (a, "--rti-mask"))
    {
      o->use_mask = true;
      return 1;
    }
  bool takes = !strcmp (a, "--hsh") || !strcmp (a, "--ptm") || !strcmp (a, "--web-quality")
               || !strcmp (a, "--rti-tmp");
  if (!takes)
    return 0;
  if (!v)
    {
      fprintf (stderr, "facture: %s needs a value\n", a);
      return -1;
    }
  (*i)++;
  if (!strcmp (a, "--hsh"))
    {
      if (!strcmp (v, "none"))
        o->hsh = false;
      else if (!strcmp (v, "2") || !strcmp (v, "3"))
        o->hsh = true, o->hsh_order = v[0] - '0';
      else
        {
          fprintf (stderr,
                   "facture: --hsh is 2, 3 or none (got '%s'; order 4 is not written: "
                   "RTIViewer mis-evaluates it)\n",
                   v);
          return -1;
        }
    }
  else if (!strcmp (a, "--ptm"))
    {
      if (!strcmp (v, "lrgb"))
        o->ptm_lrgb = true, o->ptm_rgb = false;
      else if (!strcmp (v, "rgb"))
        o->ptm_lrgb = false, o->ptm_rgb = true;
      else if (!strcmp (v, "both"))
        o->ptm_lrgb = o->ptm_rgb = true;
      else if (!strcmp (v, "none"))
        o->ptm_lrgb = o->ptm_rgb = false;
      else
        {
          fprintf (stderr, "facture: --ptm is lrgb, rgb, both or none (got '%s')\n", v);
          return -1;
        }
    }
  else if (!strcmp (a, "--web-quality"))
    {
      int q;
      if (fct_arg_int (v, 1, 100, &q) != 0)
        {
          fprintf (stderr, "facture: --web-quality is 1..100 (got '%s')\n", v);
          return -1;
        }
      o->web_quality = q;
    }
  else
    o->tmp_dir = v;
  return 1;
}

const char *
fct_cli_rti_help (void)
{
  return RTI_OPTS_HELP;
}

static void
usage (FILE *out)
{
  fprintf (out,
           "usage: facture rti TILE_DIR --out OUT [options]\n"
           "Writes OUT/tile.rti (HSH), OUT/tile.ptm (PTM 1.2), OUT/web-hsh/ and OUT/web-ptm/\n"
           "(web RTIs with a viewer page, index.html) and OUT/report.json.\n"
           "%s"
           "  --eval              leave-one-out test: refit without each of a spread of\n"
           "                      held-out lights, relight there, compare with the photograph\n"
           "                      (PSNR, SSIM per basis: ptm-lrgb, ptm-rgb, hsh2, hsh3)\n"
           "  --eval-lights N     held-out lights (default 8, at most a quarter of the lights)\n"
           "  --eval-only         the figures only, no RTI files\n"
           "Tile options, as for 'facture fit': --lp FILE --flat DIR --no-flat --per-pixel\n"
           "  --dome FILE --input linear|srgb --threads N --strip-rows N --mem-limit MIB\n"
           "  --log LEVEL\n",
           RTI_OPTS_HELP);
}

int
fct_cmd_rti (int argc, char **argv)
{
  fct_rti_fit_opts_t ro;
  fct_rti_fit_opts_default (&ro);
  fct_fit_opts_t fo;
  fct_fit_opts_default (&fo);
  fo.flatten = 0;    /* no normal map is written: skip its low-frequency removal */
  fo.no_maps = true; /* only the RTI products */
  fct_log_t log = { .stream = stderr, .level = FCT_LOG_WARN, .tag = "rti" };
  const char *tile = NULL, *out = NULL;
  bool eval = false, eval_only = false;
  int eval_lights = 8;
  for (int i = 1; i < argc; i++)
    {
      const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
      int r = fct_cli_rti_option (argc, argv, &i, &ro);
      if (r < 0)
        return 2;
      if (r > 0)
        continue;
      if (!strcmp (a, "--help") || !strcmp (a, "-h"))
        {
          usage (stdout);
          return 0;
        }
      else if (!strcmp (a, "--eval"))
        eval = true;
      else if (!strcmp (a, "--eval-only"))
        eval = eval_only = true;
      else if (!strcmp (a, "--no-flat"))
        fo.no_flat = true;
      else if (!strcmp (a, "--per-pixel"))
        fo.per_pixel = true;
      else if (a[0] == '-' && !v)
        {
          fprintf (stderr, "facture rti: %s needs a value (or is unknown); see --help\n", a);
          return 2;
        }
      else if (!strcmp (a, "--out"))
        out = argv[++i];
      else if (!strcmp (a, "--lp"))
        fo.lp_path = argv[++i];
      else if (!strcmp (a, "--flat"))
        fo.flat_dir = argv[++i];
      else if (!strcmp (a, "--dome"))
        fo.dome_path = argv[++i];
      else if (!strcmp (a, "--input"))
        {
          i++;
          if (fct_input_color_parse (v, &fo.input) != 0)
            {
              fprintf (stderr, "facture rti: --input is linear, srgb or auto (got '%s')\n", v);
              return 2;
            }
        }
      else if (!strcmp (a, "--threads") || !strcmp (a, "--strip-rows") || !strcmp (a, "--mem-limit")
               || !strcmp (a, "--eval-lights"))
        {
          long n;
          if (fct_arg_long (argv[++i], 0, 1 << 20, &n) != 0)
            {
              fprintf (stderr, "facture rti: %s needs a non-negative integer (got '%s')\n", a, v);
              return 2;
            }
          if (!strcmp (a, "--threads"))
            fo.threads = (int)n;
          else if (!strcmp (a, "--strip-rows"))
            fo.strip_rows = (int)n;
          else if (!strcmp (a, "--mem-limit"))
            fo.mem_limit = (size_t)n << 20;
          else if (n < 1 || n > FCT_RTI_EVAL_MAX)
            {
              fprintf (stderr, "facture rti: --eval-lights is 1..%d\n", FCT_RTI_EVAL_MAX);
              return 2;
            }
          else
            eval_lights = (int)n, eval = true;
        }
      else if (!strcmp (a, "--log"))
        {
          if (fct_log_level_parse (argv[++i], &log.level) != 0)
            {
              fprintf (stderr, "facture rti: --log is error, warn, info or debug\n");
              return 2;
            }
        }
      else if (a[0] == '-')
        {
          fprintf (stderr, "facture rti: unknown option %s; see 'facture rti --help'\n", a);
          return 2;
        }
      else if (!tile)
        tile = a;
      else
        {
          fprintf (stderr, "facture rti: one TILE_DIR only (got '%s' and '%s')\n", tile, a);
          return 2;
        }
    }
  if (!tile || !out)
    {
      usage (stderr);
      return 2;
    }
  if (eval)
    ro.eval_lights = eval_lights;
  if (eval_only)
    ro.hsh = ro.ptm_lrgb = ro.ptm_rgb = ro.web = false;
  if (!ro.hsh && !ro.ptm_lrgb && !ro.ptm_rgb && !eval)
    {
      fprintf (stderr, "facture rti: nothing to write (--hsh none --ptm none without --eval)\n");
      return 2;
    }
  fct_err_t err;
  fct_err_clear (&err);
  char report[FCT_PATH_MAX], scratch[FCT_PATH_MAX], name[64];
  snprintf (name, sizeof name, ".rti-maps-%d", (int)getpid ());
  if (fct_mkdir_p (out, &err) < 0
      || fct_path_join (report, sizeof report, out, "report.json", &err) < 0
      || fct_path_join (scratch, sizeof scratch, out, name, &err) < 0)
    {
      fprintf (stderr, "facture rti: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  unlink (report); /* an old report must not vouch for this run's files */
  ro.out_dir = out;
  fct_rti_fit_t *fit;
  if (fct_rti_fit_new (&ro, &fit, &err) < 0)
    {
      fprintf (stderr, "facture rti: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  fo.sinks[0] = fct_rti_fit_sink (fit);
  fo.nsinks = 1;
  fo.log = &log;
  int rc = fct_fit_tile (tile, scratch, &fo, &err);
  fct_err_t e2;
  fct_err_clear (&e2);
  /* from the fit's own report: the maps it wrote (none), its time and peak memory */
  fct_json_t *fit_rep = NULL;
  char fit_path[FCT_PATH_MAX + 16];
  snprintf (fit_path, sizeof fit_path, "%s/report.json", scratch);
  if (rc == 0 && fct_json_read_file (fit_path, &fit_rep, &e2) != 0)
    fit_rep = NULL;
  fct_err_clear (&e2);
  if (fct_is_dir (scratch))
    fct_rm_rf (scratch, &e2);
  if (rc == 0)
    {
      fct_jw_t w;
      fct_jw_init (&w);
      fct_jw_object_begin (&w);
      fct_jw_key (&w, "tile"), fct_jw_string (&w, tile);
      if (fit_rep)
        {
          fct_jw_key (&w, "fit");
          fct_jw_object_begin (&w);
          fct_jw_key (&w, "maps_written");
          fct_jw_int (&w, (long long)fct_json_len (fct_json_get (fit_rep, "outputs")));
          fct_jw_key (&w, "seconds");
          fct_jw_number (&w, fct_json_number (
                                 fct_json_get (fct_json_get (fit_rep, "time_s"), "total"), 0));
          fct_jw_key (&w, "peak_rss_bytes");
          fct_jw_number (&w, fct_json_number (fct_json_get (fct_json_get (fit_rep, "memory"),
                                                            "peak_rss_bytes"),
                                              0));
          fct_jw_object_end (&w);
          fct_json_free (&fit_rep);
        }
      fct_rti_fit_report (fit, &w);
      fct_jw_object_end (&w);
      rc = fct_jw_write_file (&w, report, &err);
      fct_jw_free (&w);
    }
  if (rc == 0 && eval)
    {
      const fct_rti_eval_t *ev;
      size_t E = fct_rti_fit_eval (fit, &ev);
      printf ("leave-one-out over %zu held-out lights (PSNR over pixels and channels, sRGB):\n", E);
      for (int b = 0; b < FCT_RTI_BASES; b++)
        printf ("  %-9s PSNR %6.2f dB (worst light %6.2f dB)  SSIM %.4f\n",
                fct_rti_basis_name ((fct_rti_basis_t)b), ev[b].psnr_db, ev[b].psnr_min_db,
                ev[b].ssim);
    }
  fct_rti_fit_destroy (&fit);
  if (rc != 0)
    {
      fprintf (stderr, "facture rti: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  return 0;
}
