/* fit_write_fail.c: `facture fit` when writing a map fails part-way.
 *
 * The streamed maps are written by the fit's writer thread while the next
 * strips are read and fitted; a write that fails there must still stop the
 * fit with a message naming the map, a non-zero exit, and no report.json,
 * no map under its final name and no temporary file in OUT.
 *
 * The failure is real, not simulated: the fit runs under a file-size limit
 * (RLIMIT_FSIZE through the shell's `ulimit -f`, with SIGXFSZ ignored so
 * that write(2) fails with EFBIG instead of killing the process).  The tile
 * is 160 x 400 px, fitted in strips of 40 rows; the uncompressed float
 * normal_raw.exr needs 768 KB, so a 256 KB limit is crossed in its fourth
 * strip, well after the writer thread started.  The same tile without the
 * limit must fit (the control that makes the failing case mean something).
 */
#include "fit_common.h"

#include <math.h>

#define TW 160
#define TH 400
#define NL 6

static const double DIRS[NL][3] = {
  { 0.5, 0.0, 0.866 }, { -0.5, 0.0, 0.866 }, { 0.0, 0.5, 0.866 },
  { 0.0, -0.5, 0.866 }, { 0.35, 0.35, 0.866 }, { 0.0, 0.0, 1.0 },
};

static void
make_tile (fit_env_t *e, char *tile, size_t cap)
{
  snprintf (tile, cap, "%s", fit_path (e, "cap/tiles/t"));
  fct_err_t err;
  fct_err_clear (&err);
  REQUIRE (fct_mkdir_p (tile, &err) == 0);
  fct_image_t img;
  REQUIRE (fct_image_alloc (&img, TW, TH, 3, &err) == 0);
  for (int k = 0; k < NL; k++)
    {
      for (int y = 0; y < TH; y++)
        for (int x = 0; x < TW; x++)
          for (int c = 0; c < 3; c++)
            {
              double a = 0.3 + 0.2 * sin (x * 0.3 + c) * cos (y * 0.2);
              img.data[((size_t) y * TW + x) * 3 + c] = (float) (a * DIRS[k][2]);
            }
      char p[1200];
      snprintf (p, sizeof p, "%s/img_%03d.jpg", tile, k + 1);
      fct_image_write_opts_t o = { .type = FCT_PIX_U8, .quality = 95 };
      REQUIRE (fct_image_write (p, &img, &o, &err) == 0);
    }
  fct_image_free (&img);
  FILE *fp = fopen (fit_path (e, "cap/dome.lp"), "w");
  REQUIRE (fp);
  fprintf (fp, "%d\n", NL);
  for (int k = 0; k < NL; k++)
    fprintf (fp, "img_%03d.jpg %.6f %.6f %.6f\n", k + 1, DIRS[k][0], DIRS[k][1], DIRS[k][2]);
  fclose (fp);
}

int
main (void)
{
  fit_env_t e;
  fit_env_init (&e, "fitwrite");
  char tile[1024];
  make_tile (&e, tile, sizeof tile);

  /* Control: without a limit the tile fits. */
  const char *ok = fit_path (&e, "ok");
  int rc = fit_run (&e, "fit '%s' --out '%s' --no-flat --threads 2 --strip-rows 40", tile, ok);
  CHECK_MSG (rc == 0, "unlimited fit: exit %d\n%s", rc, fit_log (&e));
  char rp[1200];
  snprintf (rp, sizeof rp, "%s/report.json", ok);
  CHECK (fit_exists (rp));

  /* "ulimit -f 512": 256 KB per file in dash (/bin/sh on Debian, 512-byte
   * blocks), 512 KB in bash (1024-byte blocks); both are below the 768 KB
   * of normal_raw.exr and far above the first strip of any map. */
  const char *out = fit_path (&e, "limited");
  char cmd[4096];
  snprintf (cmd, sizeof cmd,
            "sh -c \"trap '' XFSZ; ulimit -f 512; exec '%s/facture' fit '%s' --out '%s' "
            "--no-flat --threads 2 --strip-rows 40\" > '%s' 2>&1",
            e.bin, tile, out, e.log);
  int st = system (cmd);
  rc = (st != -1 && WIFEXITED (st)) ? WEXITSTATUS (st) : -1;
  const char *log = fit_log (&e);
  CHECK_MSG (rc > 0 && rc != 77, "limited fit: exit status %d (a signal: %d)\n%s", rc,
             st != -1 && WIFSIGNALED (st), log);
  CHECK_MSG (strstr (log, "normal_raw.exr") || strstr (log, "albedo") || strstr (log, "residual")
                 || strstr (log, "specular"),
             "limited fit: the message names no map:\n%s", log);
  CHECK_MSG (strstr (log, "File too large") || strstr (log, "EFBIG"),
             "limited fit: the message does not say why:\n%s", log);
  snprintf (rp, sizeof rp, "%s/report.json", out);
  CHECK_MSG (!fit_exists (rp), "limited fit: report.json left in %s", out);
  static const char *const maps[]
      = { "normal.exr",   "normal.png",       "normal_raw.exr",   "albedo.exr",
          "albedo.png",   "albedo_median.png", "specular.exr",     "specular.png",
          "specular_max.exr", "specular_max.png", "residual.exr" };
  for (size_t i = 0; i < sizeof maps / sizeof maps[0]; i++)
    {
      char p[1200];
      snprintf (p, sizeof p, "%s/%s", out, maps[i]);
      CHECK_MSG (!fit_exists (p), "limited fit: %s left under its final name", maps[i]);
    }
  CHECK_MSG (!fit_has_tmp (out), "limited fit: temporary files left in %s", out);
  fprintf (stderr, "limited fit: exit %d: %s", rc,
           strstr (log, "facture fit:") ? strstr (log, "facture fit:") : log);
  fit_env_done (&e);
  return fct_check_done ();
}
