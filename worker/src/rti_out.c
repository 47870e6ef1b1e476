/* rti_out.c: the output side of the RTI fit (rti_fit_internal.h): the
 * second, sequential pass over the temporary file that quantises every
 * record with the ranges found during the fit and streams the rows into the
 * writers of tile.rti, tile.ptm / tile-rgb.ptm and the web RTIs; the
 * report; the embedded viewer page.
 *
 * Memory: two chunks of END_ROWS rows of records (in the fitting side's
 * buffers of CHUNK_ROWS rows, 23 MB each), the floats of one basis (34 MB) and the bytes of
 * each (11 MB): under 70 MB for a full 4896-pixel-wide tile with HSH3 +
 * PTM-LRGB.  Every file goes through its
 * writer's tmp-then-rename, so a failure leaves nothing that looks complete.
 */
#define _GNU_SOURCE /* fallocate */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "facture/alloc.h"
#include "facture/fs.h"
#include "facture/hsh.h"
#include "facture/pool.h"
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

/* One stream of output bytes: a file writer, or one plane file of a web RTI. */
typedef struct
{
  int o;    /* output basis (index into f->out_basis) */
  int kind; /* 0 .rti, 1 .ptm, 2 web plane file */
  int k;    /* web: plane file */
} stream_t;

enum { MAX_STREAMS = MAX_OUT * 2 + 9 + 3 };

typedef struct
{
  fct_rti_fit_t *f;
  int y0, n; /* the chunk's rows */
  uint8_t *bytes[MAX_OUT];
  float inv[MAX_OUT][FCT_RTI_MAX_PLANES];
  fct_hsh_writer_t *hw;
  fct_ptm_writer_t *pw[2];
  fct_webrti_writer_t *ww[2];
  stream_t st[MAX_STREAMS];
  int nst;
  uint16_t *cur, *next; /* the chunk being written; the one being read */
  double (*t_th)[4]; /* [nth] per thread: quantise, files, web (wall); CPU of all tasks */
  int nth;           /* the end pass's pool threads (= f->threads) */
} out_t;

/* The calling task's row of t_th; NULL (and err set) for a thread index
 * outside the pool, which would be our bug, reported rather than dropped. */
static double *
thread_times (out_t *c, int thread, fct_err_t *err)
{
  if (thread < 0 || thread >= c->nth)
    {
      fct_err_set (err, FCT_EINTERNAL, "RTI end pass: task on thread %d of a pool of %d", thread,
                   c->nth);
      return NULL;
    }
  return c->t_th[thread];
}

/* Rows of records read back and quantised at a time (<= CHUNK_ROWS, the
 * buffers' size): 8 rows are 2.8 MB at full width with HSH3 + PTM-LRGB, so
 * that the chunk read into one buffer (and the other being read) stay in
 * the cache for the quantisation, where 64 rows (23 MB) went to memory
 * and back.  rti_speed --capture /tmp/mid --no-web, 5 alternating pairs
 * against 64 rows: end-pass CPU 0.14-0.17 -> 0.09-0.11 s (temp_read
 * 0.05-0.11 -> 0.03, quantise 0.05-0.08 -> 0.02-0.03 s). */
#ifndef END_ROWS
#define END_ROWS 8
#endif
_Static_assert (END_ROWS <= CHUNK_ROWS, "the end pass reads into the chunk buffers");

/* Reads the temporary rows [y0, y0 + END_ROWS) (fewer at the bottom)
 * into buf, then gives their disk blocks / pages back (the outputs' page
 * cache reuses them).  y0 >= H: nothing. */
static int
read_chunk (fct_rti_fit_t *f, int y0, uint16_t *buf, fct_err_t *err)
{
  if (y0 >= f->H)
    return 0;
  double t0 = fct_rti_now ();
  int n = f->H - y0 < END_ROWS ? f->H - y0 : END_ROWS;
  size_t nbytes = (size_t)n * f->rstride * sizeof (uint16_t); /* a multiple of TEMP_ALIGN */
  off_t off = (off_t)((size_t)y0 * f->rstride * sizeof (uint16_t));
  size_t done = 0;
  char *p = (char *)buf;
  while (done < nbytes)
    {
      ssize_t r = pread (f->tfd, p + done, nbytes - done, off + (off_t)done);
      if (r < 0 && errno == EINTR)
        continue;
      if (r <= 0)
        return fct_err_errno (err, r < 0 ? errno : EIO,
                              "%s: reading the RTI fit's temporary file failed", f->tmp_dir);
      done += (size_t)r;
    }
#ifdef FALLOC_FL_PUNCH_HOLE
  (void)fallocate (f->tfd, FALLOC_FL_PUNCH_HOLE | FALLOC_FL_KEEP_SIZE, off, (off_t)nbytes);
#endif
  f->t_temp_read += fct_rti_now () - t0; /* one reader at a time: no race */
  return 0;
}

/* Rows [begin, end) of the chunk: halves to each output's bytes. */
static int
quant_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  out_t *c = vctx;
  fct_rti_fit_t *f = c->f;
  double t0 = fct_rti_now (), c0 = fct_rti_cpu ();
  double *tt = thread_times (c, thread, err);
  if (!tt)
    return -1;
  const size_t W = (size_t)f->W, rec = (size_t)f->rec;
  for (size_t r = begin; r < end; r++)
    {
      const uint16_t *row = c->cur + r * f->rstride;
      for (size_t x0 = 0; x0 < W; x0 += TILE_X)
        {
          size_t nx = W - x0 < TILE_X ? W - x0 : TILE_X;
          const uint16_t *tile = row + x0 * rec;
          for (int o = 0; o < f->nout; o++)
            {
              size_t P = (size_t)fct_rti_planes (f->out_basis[o]);
              uint8_t *dst = c->bytes[o] + (r * W + x0) * P;
              for (size_t q = 0; q < P; q++)
                f->quant (tile + ((size_t)f->out_off[o] + q) * nx, nx, f->out_hdr[o].bias[q],
                          c->inv[o][q], dst + q, P);
            }
        }
    }
  tt[0] += fct_rti_now () - t0, tt[3] += fct_rti_cpu () - c0;
  return 0;
}

/* Items [begin, end): item 0 reads the next chunk into the other buffer,
 * item j >= 1 feeds the chunk to stream j - 1 (a writer or web plane file). */
static int
stream_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  out_t *c = vctx;
  double c0 = fct_rti_cpu ();
  double *tt = thread_times (c, thread, err);
  if (!tt)
    return -1;
  for (size_t jj = begin; jj < end; jj++)
    {
      if (jj == 0) /* the next chunk, into the other buffer */
        {
          if (read_chunk (c->f, c->y0 + END_ROWS, c->next, err) < 0)
            return -1;
          continue;
        }
      const stream_t *s = &c->st[jj - 1];
      double t0 = fct_rti_now ();
      const uint8_t *px = c->bytes[s->o];
      fct_rti_basis_t b = c->f->out_basis[s->o];
      int rc;
      if (s->kind == 0)
        rc = fct_hsh_writer_rows (c->hw, c->y0, c->n, px, err);
      else if (s->kind == 1)
        rc = fct_ptm_writer_rows (c->pw[b == FCT_RTI_PTM_RGB], c->y0, c->n, px, err);
      else
        rc = fct_webrti_writer_file_rows (c->ww[b == FCT_RTI_PTM_LRGB], s->k, c->y0, c->n, px, err);
      if (rc < 0)
        return -1;
      tt[s->kind == 2 ? 2 : 1] += fct_rti_now () - t0;
    }
  tt[3] += fct_rti_cpu () - c0;
  return 0;
}

/* Closes (fsync, rename) the writers in parallel: item 0 the .rti, 1-2 the
 * PTMs, 3-4 the web RTIs (their planes, info.json and viewer page). */
typedef struct
{
  out_t *c;
  const char *dir;
} close_t;

static int
close_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  close_t *cl = vctx;
  out_t *c = cl->c;
  double c0 = fct_rti_cpu ();
  double *tt = thread_times (c, thread, err);
  if (!tt)
    return -1;
  for (size_t j = begin; j < end; j++)
    {
      if (j == 0 && c->hw && fct_hsh_writer_close (&c->hw, err) < 0)
        return -1;
      if ((j == 1 || j == 2) && c->pw[j - 1] && fct_ptm_writer_close (&c->pw[j - 1], err) < 0)
        return -1;
      if ((j == 3 || j == 4) && c->ww[j - 3])
        {
          char path[FCT_PATH_MAX + 64];
          snprintf (path, sizeof path, "%s/%s", cl->dir, j == 4 ? "web-ptm" : "web-hsh");
          if (fct_webrti_writer_close (&c->ww[j - 3], err) < 0
              || fct_rti_write_viewer (path, err) < 0)
            return -1;
        }
    }
  tt[3] += fct_rti_cpu () - c0;
  return 0;
}

int
fct_rti_fit_write (fct_rti_fit_t *f, const char *out_dir, fct_err_t *err)
{
  const char *dir = f->o.out_dir ? f->o.out_dir : out_dir;
  if (!dir)
    return fct_err_set (err, FCT_EINVAL, "RTI fit: no output folder");
  if (fct_mkdir_p (dir, err) < 0)
    return -1;
  /* ranges: the stored values' min/max of every thread */
  for (int o = 0; o < f->nout; o++)
    {
      fct_rti_quant_t q;
      fct_rti_quant_init (&q, f->out_basis[o]);
      int P = fct_rti_planes (f->out_basis[o]);
      for (int t = 0; t < f->threads; t++)
        {
          fct_rti_quant_t qt;
          fct_rti_quant_init (&qt, f->out_basis[o]);
          for (int p = 0; p < P; p++)
            if (f->scr[t].rlo[f->out_off[o] + p] <= f->scr[t].rhi[f->out_off[o] + p])
              qt.lo[p] = f->scr[t].rlo[f->out_off[o] + p], qt.hi[p] = f->scr[t].rhi[f->out_off[o] + p];
          fct_rti_quant_merge (&q, &qt);
        }
      fct_rti_t *h = &f->out_hdr[o];
      memset (h, 0, sizeof *h);
      h->width = f->W, h->height = f->H;
      fct_rti_quant_finish (&q, h);
      h->transfer = FCT_RTI_TRANSFER_LINEAR; /* fitted on the linear stack */
    }
  out_t *c = calloc (1, sizeof *c);
  if (!c)
    return fct_err_set (err, FCT_ENOMEM, "RTI fit: out of memory");
  c->f = f;
  fct_pool_t *pool = NULL;
  int rc = -1;
  f->nfiles = 0;
  if (fct_pool_new (f->threads, &pool, err) < 0)
    goto fail;
  c->nth = fct_pool_threads (pool);
  c->t_th = fct_calloc_array ((size_t)c->nth, sizeof *c->t_th, "RTI end-pass timers", err);
  if (!c->t_th)
    goto fail;
  for (int o = 0; o < f->nout; o++)
    {
      fct_rti_basis_t b = f->out_basis[o];
      const fct_rti_t *h = &f->out_hdr[o];
      for (int p = 0; p < h->nplanes; p++) /* as fct_rti_quantise */
        c->inv[o][p] = h->scale[p] != 0 ? 255.0f / h->scale[p] : 0.0f;
      char path[FCT_PATH_MAX + 64];
      snprintf (path, sizeof path, "%s/%s", dir, out_name (f, b));
      c->bytes[o] = fct_alloc_array ((size_t)CHUNK_ROWS * (size_t)f->W, (size_t)fct_rti_planes (b),
                                     "RTI output rows", err);
      if (!c->bytes[o])
        goto fail;
      if (b == FCT_RTI_HSH2 || b == FCT_RTI_HSH3)
        {
          if (fct_hsh_writer_open (path, h, &c->hw, err) < 0)
            goto fail;
          c->st[c->nst++] = (stream_t){ o, 0, 0 };
        }
      else
        {
          if (fct_ptm_writer_open (path, h, &c->pw[b == FCT_RTI_PTM_RGB], err) < 0)
            goto fail;
          c->st[c->nst++] = (stream_t){ o, 1, 0 };
        }
      snprintf (f->files[f->nfiles++], sizeof f->files[0], "%s", out_name (f, b));
      if (f->o.web && b != FCT_RTI_PTM_RGB)
        {
          bool isw = b == FCT_RTI_PTM_LRGB;
          snprintf (path, sizeof path, "%s/%s", dir, isw ? "web-ptm" : "web-hsh");
          if (fct_webrti_writer_open (path, h, f->o.web_quality, f->dirs, f->K, &c->ww[isw], err)
              < 0)
            goto fail;
          for (int k = 0; k < fct_webrti_writer_files (c->ww[isw]); k++)
            c->st[c->nst++] = (stream_t){ o, 2, k };
          snprintf (f->files[f->nfiles++], sizeof f->files[0], "%s/", isw ? "web-ptm" : "web-hsh");
        }
    }
  /* chunk i is quantised from one buffer while chunk i + 1 is read into
   * the other by the first task of chunk i's stream loop */
  c->cur = f->chunk, c->next = f->chunk2;
  if (read_chunk (f, 0, c->cur, err) < 0)
    goto fail;
  for (int y0 = 0; y0 < f->H; y0 += END_ROWS)
    {
      c->y0 = y0, c->n = f->H - y0 < END_ROWS ? f->H - y0 : END_ROWS;
      if (fct_pool_for (pool, (size_t)c->n, 1, quant_task, c, err) < 0
          || fct_pool_for (pool, (size_t)c->nst + 1, 1, stream_task, c, err) < 0)
        goto fail;
      uint16_t *t = c->cur;
      c->cur = c->next, c->next = t;
    }
  {
    close_t cl = { c, dir };
    double t0 = fct_rti_now ();
    if (fct_pool_for (pool, 5, 1, close_task, &cl, err) < 0)
      goto fail;
    f->t_close += fct_rti_now () - t0;
  }
  rc = 0;
fail:
  for (int t = 0; c->t_th && t < c->nth; t++)
    f->t_quant += c->t_th[t][0], f->t_files += c->t_th[t][1], f->t_web += c->t_th[t][2],
        f->cpu_end += c->t_th[t][3];
  free (c->t_th);
  fct_hsh_writer_destroy (&c->hw);
  for (int i = 0; i < 2; i++)
    fct_ptm_writer_destroy (&c->pw[i]), fct_webrti_writer_destroy (&c->ww[i]);
  for (int o = 0; o < MAX_OUT; o++)
    free (c->bytes[o]);
  free (c);
  fct_pool_destroy (&pool);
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
  fct_jw_key (w, "kernel"), fct_jw_string (w, f->kernel ? f->kernel : "none");
  /* strips accumulated from the normal fit's packed blocks (rti_fit.c), of all */
  fct_jw_key (w, "strips_from_blocks"), fct_jw_int (w, f->blk_strips);
  fct_jw_key (w, "seconds"), fct_jw_number (w, f->seconds);
  fct_jw_key (w, "temp_bytes"), fct_jw_int (w, (long long)f->temp_bytes);
  fct_jw_key (w, "temp_in"), fct_jw_string (w, f->temp_in_memory ? "memory" : "file");
  fct_jw_key (w, "time_s");
  fct_jw_object_begin (w);
  fct_jw_key (w, "fit"), fct_jw_number (w, f->t_fit);
  fct_jw_key (w, "blocks"), fct_jw_number (w, f->t_blocks); /* thread-summed, inside the fit's tasks */
  fct_jw_key (w, "temp_write"), fct_jw_number (w, f->t_temp_write);
  fct_jw_key (w, "temp_read"), fct_jw_number (w, f->t_temp_read);
  fct_jw_key (w, "quantise"), fct_jw_number (w, f->t_quant);
  fct_jw_key (w, "rti_ptm_files"), fct_jw_number (w, f->t_files);
  fct_jw_key (w, "web"), fct_jw_number (w, f->t_web);
  fct_jw_key (w, "close"), fct_jw_number (w, f->t_close);
  fct_jw_object_end (w);
  fct_jw_key (w, "cpu_s");
  fct_jw_object_begin (w);
  fct_jw_key (w, "fit"), fct_jw_number (w, f->cpu_fit);
  fct_jw_key (w, "end"), fct_jw_number (w, f->cpu_end);
  fct_jw_object_end (w);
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
