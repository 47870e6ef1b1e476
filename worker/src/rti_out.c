/* rti_out.c: the output side of the RTI fit (rti_fit_internal.h): the
 * second, sequential pass over the temporary file that quantises every
 * record with the ranges found during the fit and streams the rows into the
 * writers of tile.rti, tile.ptm / tile-rgb.ptm and the web RTIs; the
 * report; the embedded viewer page.
 *
 * Memory: one chunk of CHUNK_ROWS rows of records (shared with the fitting
 * side's buffer, 23 MB), the floats of one basis (34 MB) and the bytes of
 * each (11 MB): under 70 MB for a full 4896-pixel-wide tile with HSH3 +
 * PTM-LRGB.  Every file goes through its
 * writer's tmp-then-rename, so a failure leaves nothing that looks complete.
 */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "facture/alloc.h"
#include "facture/fs.h"
#include "facture/hsh.h"
#include "facture/ptm.h"
#include "facture/webrti.h"
#include "rti_fit_internal.h"

static const char *
out_name (const fct_rti_fit_t *f, fct_rti_basis_t b)
{
  if (b == FCT_RTI_HSH2 || b == FCT_RTI_HSH3)
    return "tile.rti";
  if (b == FCT_RTI_PTM_RGB && f->o.ptm_lrgb)
    return "tile-rgb.ptm";
  return "tile.ptm";
}

int
fct_rti_fit_write (fct_rti_fit_t *f, const char *out_dir, fct_err_t *err)
{
  const char *dir = f->o.out_dir ? f->o.out_dir : out_dir;
  if (!dir)
    return fct_err_set (err, FCT_EINVAL, "RTI fit: no output folder");
  if (fct_mkdir_p (dir, err) < 0)
    return -1;
  /* ranges */
  for (int o = 0; o < f->nout; o++)
    {
      fct_rti_quant_t q;
      fct_rti_quant_init (&q, f->out_basis[o]);
      for (int t = 0; t < f->threads; t++)
        fct_rti_quant_merge (&q, &f->scr[t].quant[o]);
      fct_rti_t *h = &f->out_hdr[o];
      memset (h, 0, sizeof *h);
      h->width = f->W, h->height = f->H;
      fct_rti_quant_finish (&q, h);
      h->transfer = FCT_RTI_TRANSFER_LINEAR; /* fitted on the linear stack */
    }
  fct_hsh_writer_t *hw = NULL;
  fct_ptm_writer_t *pw[2] = { NULL, NULL };
  fct_webrti_writer_t *ww[2] = { NULL, NULL };
  int rc = -1;
  float *vals = NULL;
  uint8_t *bytes[MAX_OUT] = { NULL, NULL, NULL };
  f->nfiles = 0;
  for (int o = 0; o < f->nout; o++)
    {
      fct_rti_basis_t b = f->out_basis[o];
      char path[FCT_PATH_MAX + 64];
      snprintf (path, sizeof path, "%s/%s", dir, out_name (f, b));
      bytes[o] = fct_alloc_array ((size_t)CHUNK_ROWS * (size_t)f->W, (size_t)fct_rti_planes (b),
                                  "RTI output rows", err);
      if (!bytes[o])
        goto fail;
      if (b == FCT_RTI_HSH2 || b == FCT_RTI_HSH3)
        {
          if (fct_hsh_writer_open (path, &f->out_hdr[o], &hw, err) < 0)
            goto fail;
        }
      else if (fct_ptm_writer_open (path, &f->out_hdr[o], &pw[b == FCT_RTI_PTM_RGB], err) < 0)
        goto fail;
      snprintf (f->files[f->nfiles++], sizeof f->files[0], "%s", out_name (f, b));
      if (f->o.web && b != FCT_RTI_PTM_RGB)
        {
          bool isw = b == FCT_RTI_PTM_LRGB;
          snprintf (path, sizeof path, "%s/%s", dir, isw ? "web-ptm" : "web-hsh");
          if (fct_webrti_writer_open (path, &f->out_hdr[o], f->o.web_quality, f->dirs, f->K,
                                      &ww[isw], err)
              < 0)
            goto fail;
          snprintf (f->files[f->nfiles++], sizeof f->files[0], "%s/", isw ? "web-ptm" : "web-hsh");
        }
    }
  int maxp = 0; /* vals holds one basis at a time */
  for (int o = 0; o < f->nout; o++)
    maxp = fct_rti_planes (f->out_basis[o]) > maxp ? fct_rti_planes (f->out_basis[o]) : maxp;
  vals = fct_alloc_array ((size_t)CHUNK_ROWS * (size_t)f->W, (size_t)maxp * sizeof (float),
                          "RTI dequantised rows", err);
  if (!vals)
    goto fail;
  for (int y0 = 0; y0 < f->H; y0 += CHUNK_ROWS)
    {
      int n = f->H - y0 < CHUNK_ROWS ? f->H - y0 : CHUNK_ROWS;
      size_t npx = (size_t)n * (size_t)f->W;
      size_t nbytes = npx * (size_t)f->rec * sizeof (uint16_t);
      off_t off = (off_t)((size_t)y0 * (size_t)f->W * (size_t)f->rec * sizeof (uint16_t));
      size_t done = 0;
      char *p = (char *)f->chunk;
      while (done < nbytes)
        {
          ssize_t r = pread (f->tfd, p + done, nbytes - done, off + (off_t)done);
          if (r < 0 && errno == EINTR)
            continue;
          if (r <= 0)
            {
              fct_err_errno (err, errno, "reading the RTI fit's temporary file failed");
              goto fail;
            }
          done += (size_t)r;
        }
      for (int o = 0; o < f->nout; o++)
        {
          fct_rti_basis_t b = f->out_basis[o];
          int P = fct_rti_planes (b);
          for (size_t i = 0; i < npx; i++)
            for (int q = 0; q < P; q++)
              vals[i * (size_t)P + (size_t)q]
                  = h2f (f->chunk[i * (size_t)f->rec + (size_t)(f->out_off[o] + q)]);
          fct_rti_quantise (&f->out_hdr[o], vals, npx, bytes[o]);
          int r2;
          if (b == FCT_RTI_HSH2 || b == FCT_RTI_HSH3)
            r2 = fct_hsh_writer_rows (hw, y0, n, bytes[o], err);
          else
            r2 = fct_ptm_writer_rows (pw[b == FCT_RTI_PTM_RGB], y0, n, bytes[o], err);
          if (r2 == 0 && f->o.web && b != FCT_RTI_PTM_RGB)
            r2 = fct_webrti_writer_rows (ww[b == FCT_RTI_PTM_LRGB], y0, n, bytes[o], err);
          if (r2 < 0)
            goto fail;
        }
    }
  if (hw && fct_hsh_writer_close (&hw, err) < 0)
    goto fail;
  for (int i = 0; i < 2; i++)
    if (pw[i] && fct_ptm_writer_close (&pw[i], err) < 0)
      goto fail;
  for (int i = 0; i < 2; i++)
    if (ww[i])
      {
        char path[FCT_PATH_MAX + 64];
        snprintf (path, sizeof path, "%s/%s", dir, i ? "web-ptm" : "web-hsh");
        if (fct_webrti_writer_close (&ww[i], err) < 0 || fct_rti_write_viewer (path, err) < 0)
          goto fail;
      }
  rc = 0;
fail:
  fct_hsh_writer_destroy (&hw);
  for (int i = 0; i < 2; i++)
    fct_ptm_writer_destroy (&pw[i]), fct_webrti_writer_destroy (&ww[i]);
  for (int o = 0; o < MAX_OUT; o++)
    free (bytes[o]);
  free (vals);
  return rc;
}

void
fct_rti_fit_report (const fct_rti_fit_t *f, fct_jw_t *w)
{
  fct_jw_key (w, "rti");
  fct_jw_object_begin (w);
  fct_jw_key (w, "files");
  fct_jw_array_begin (w);
  for (int i = 0; i < f->nfiles; i++)
    fct_jw_string (w, f->files[i]);
  fct_jw_array_end (w);
  fct_jw_key (w, "space"), fct_jw_string (w, "linear");
  fct_jw_key (w, "mask"), fct_jw_bool (w, f->o.use_mask);
  fct_jw_key (w, "lights"), fct_jw_int (w, (long long)f->K);
  fct_jw_key (w, "seconds"), fct_jw_number (w, f->seconds);
  fct_jw_key (w, "temp_bytes"), fct_jw_int (w, (long long)f->temp_bytes);
  fct_jw_key (w, "quantisation");
  fct_jw_object_begin (w);
  for (int o = 0; o < f->nout; o++)
    {
      const fct_rti_t *h = &f->out_hdr[o];
      fct_jw_key (w, fct_rti_basis_name (f->out_basis[o]));
      fct_jw_object_begin (w);
      fct_jw_key (w, "scale");
      fct_jw_array_begin (w);
      for (int p = 0; p < h->nplanes; p++)
        fct_jw_number (w, h->scale[p]);
      fct_jw_array_end (w);
      fct_jw_key (w, "bias");
      fct_jw_array_begin (w);
      for (int p = 0; p < h->nplanes; p++)
        fct_jw_number (w, h->bias[p]);
      fct_jw_array_end (w);
      fct_jw_object_end (w);
    }
  fct_jw_object_end (w);
  if (f->E > 0)
    {
      fct_jw_key (w, "leave_one_out");
      fct_jw_object_begin (w);
      fct_jw_key (w, "metric");
      fct_jw_string (w, "refit without light i, relight at light i, compare with photograph i; "
                        "values clamped to [0,1] and sRGB-encoded; PSNR over pixels and channels "
                        "(peak 1); SSIM on luma, 8x8 windows stride 4 inside 8-row blocks");
      fct_jw_key (w, "held_out");
      fct_jw_array_begin (w);
      for (int e = 0; e < f->E; e++)
        {
          fct_vec3_t l = f->dirs[f->eval_idx[e]];
          fct_jw_object_begin (w);
          fct_jw_key (w, "light"), fct_jw_int (w, f->eval_idx[e] + 1);
          fct_jw_key (w, "dir");
          fct_jw_array_begin (w);
          fct_jw_number (w, l.x), fct_jw_number (w, l.y), fct_jw_number (w, l.z);
          fct_jw_array_end (w);
          fct_jw_key (w, "psnr_db");
          fct_jw_object_begin (w);
          for (int b = 0; b < FCT_RTI_BASES; b++)
            fct_jw_key (w, fct_rti_basis_name ((fct_rti_basis_t)b)),
                fct_jw_number (w, f->eval_light_psnr[e][b]);
          fct_jw_object_end (w);
          fct_jw_object_end (w);
        }
      fct_jw_array_end (w);
      fct_jw_key (w, "bases");
      fct_jw_object_begin (w);
      for (int b = 0; b < FCT_RTI_BASES; b++)
        {
          fct_jw_key (w, fct_rti_basis_name ((fct_rti_basis_t)b));
          fct_jw_object_begin (w);
          fct_jw_key (w, "psnr_db"), fct_jw_number (w, f->eval[b].psnr_db);
          fct_jw_key (w, "psnr_min_db"), fct_jw_number (w, f->eval[b].psnr_min_db);
          fct_jw_key (w, "ssim"), fct_jw_number (w, f->eval[b].ssim);
          fct_jw_object_end (w);
        }
      fct_jw_object_end (w);
      fct_jw_object_end (w);
    }
  fct_jw_object_end (w);
}

/* The viewer page, embedded at build time (worker/web/embed.cmake). */
extern const unsigned char fct_rti_viewer_html[];
extern const size_t fct_rti_viewer_html_len;

int
fct_rti_write_viewer (const char *dir, fct_err_t *err)
{
  char path[FCT_PATH_MAX + 16];
  if (strlen (dir) >= FCT_PATH_MAX)
    return fct_err_set (err, FCT_EINVAL, "%s: path too long", dir);
  snprintf (path, sizeof path, "%.4095s/index.html", dir);
  return fct_write_file (path, fct_rti_viewer_html, fct_rti_viewer_html_len, err);
}
