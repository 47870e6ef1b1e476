/* rti_web.c: web RTI folders (info.json + plane_k.jpg), see webrti.h.
 *
 * Why libjpeg directly and not the image adapter: the planes are data
 * textures, three unrelated coefficient planes per JPEG.  OpenImageIO's
 * JPEG writer subsamples chroma 4:2:0 by default and the adapter has no
 * option for it; that would average neighbouring coefficients of planes
 * 1 and 2 of every file.  Here every JPEG is 4:4:4 and the bytes go to and
 * from the canonical fct_rti_t planes without passing through floats.
 * libjpeg's warnings (a truncated file is only a warning to it, filled with
 * grey) are errors here.
 *
 * Plane order is the one place where this format differs from the others:
 * fct_webrti_plane_of maps canonical planes (rtibasis.h) to web planes, and
 * both directions use it, so the mapping is written once.
 *
 * Memory: the writer holds one compressor per plane file (9 for HSH3, a
 * few hundred KB each) and one row per file (files can be fed from
 * different threads); the reader the quantised RTI and a row.
 */
#include <errno.h>
#include <math.h>
#include <setjmp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <jpeglib.h>

#include "facture/alloc.h"
#include "facture/fs.h"
#include "facture/json.h"
#include "facture/webrti.h"
#include "jpeg_err.h"

/* Web coefficient j of a PTM has light weight (1, u, v, u², uv, v²)[j];
 * it is PTM coefficient PTM_ORDER[j] (reference 2.1, "relight order"). */
static const int PTM_ORDER[6] = { 5, 3, 4, 0, 2, 1 };

int
fct_webrti_plane_of (fct_rti_basis_t basis, int p)
{
  switch (basis)
    {
    case FCT_RTI_PTM_LRGB:
      if (p >= 6)
        return p - 6;
      for (int j = 0; j < 6; j++)
        if (PTM_ORDER[j] == p)
          return 3 + j;
      return -1;
    case FCT_RTI_PTM_RGB:
      {
        int c = p / 6, i = p % 6;
        for (int j = 0; j < 6; j++)
          if (PTM_ORDER[j] == i)
            return 3 * j + c;
        return -1;
      }
    case FCT_RTI_HSH2:
    case FCT_RTI_HSH3:
      {
        int T = fct_rti_terms (basis);
        return 3 * (p % T) + p / T;
      }
    }
  return -1;
}

/* --- info.json --- */

static int
req_int (const fct_json_t *root, const char *key, const char *what, long lo, long hi, long *out,
         fct_err_t *err)
{
  const fct_json_t *v = fct_json_get (root, key);
  double d = fct_json_number (v, NAN);
  if (!v || fct_json_type (v) != FCT_JSON_NUMBER || !(d >= (double)lo && d <= (double)hi)
      || d != floor (d))
    return fct_err_set (err, FCT_EFORMAT, "%s: field \"%s\" must be an integer in %ld..%ld", what,
                        key, lo, hi);
  *out = (long)d;
  return 0;
}

int
fct_webrti_parse_info (const char *text, size_t len, const char *what, fct_rti_t *hdr,
                       fct_err_t *err)
{
  memset (hdr, 0, sizeof *hdr);
  if (len > FCT_WEBRTI_INFO_MAX)
    return fct_err_set (err, FCT_ERANGE, "%s: %zu bytes is too large for an info.json", what, len);
  fct_json_limits_t lim = { FCT_WEBRTI_INFO_MAX, 16, 100000 };
  fct_json_t *root = NULL;
  if (fct_json_parse (text, len, &lim, what, &root, err) < 0)
    return -1;
  int rc = -1;
  long w, h, np;
  const char *type, *cs, *fmt;
  if (fct_json_type (root) != FCT_JSON_OBJECT)
    {
      fct_err_set (err, FCT_EFORMAT, "%s: not a JSON object; not a web RTI info.json", what);
      goto done;
    }
  if (req_int (root, "width", what, 1, FCT_MAX_DIM, &w, err) < 0
      || req_int (root, "height", what, 1, FCT_MAX_DIM, &h, err) < 0
      || req_int (root, "nplanes", what, 1, 1000, &np, err) < 0
      || fct_json_req_string (root, "type", what, &type, err) < 0
      || fct_json_req_string (root, "colorspace", what, &cs, err) < 0)
    goto done;
  fmt = fct_json_string (fct_json_get (root, "format"), "jpg");
  if (strcmp (fmt, "jpg") != 0)
    {
      fct_err_set (err, FCT_EFORMAT,
                   "%s: field \"format\" is \"%.32s\"; only \"jpg\" planes are "
                   "supported",
                   what, fmt);
      goto done;
    }
  if (strcmp (type, "ptm") == 0 && strcmp (cs, "lrgb") == 0)
    hdr->basis = FCT_RTI_PTM_LRGB;
  else if (strcmp (type, "ptm") == 0 && strcmp (cs, "rgb") == 0)
    hdr->basis = FCT_RTI_PTM_RGB;
  else if (strcmp (type, "hsh") == 0 && strcmp (cs, "rgb") == 0 && np == 12)
    hdr->basis = FCT_RTI_HSH2;
  else if (strcmp (type, "hsh") == 0 && strcmp (cs, "rgb") == 0 && np == 27)
    hdr->basis = FCT_RTI_HSH3;
  else
    {
      fct_err_set (err, FCT_EFORMAT,
                   "%s: type \"%.32s\" with colorspace \"%.32s\" and %ld planes "
                   "is not supported (ptm+lrgb 9, ptm+rgb 18, hsh+rgb 12 or 27)",
                   what, type, cs, np);
      goto done;
    }
  if (np != fct_rti_planes (hdr->basis))
    {
      fct_err_set (err, FCT_EFORMAT, "%s: field \"nplanes\" is %ld; %s+%s has %d", what, np, type,
                   cs, fct_rti_planes (hdr->basis));
      goto done;
    }
  hdr->width = (int)w, hdr->height = (int)h, hdr->nplanes = (int)np;
  hdr->transfer = strcmp (fct_json_string (fct_json_get (root, "transfer"), ""), "linear") == 0
                      ? FCT_RTI_TRANSFER_LINEAR
                      : FCT_RTI_TRANSFER_DISPLAY;
  if ((size_t)w * (size_t)h > FCT_RTI_MAX_PIXELS)
    {
      fct_err_set (err, FCT_ERANGE, "%s: %ldx%ld pixels is beyond the limit", what, w, h);
      goto done;
    }
  const fct_json_t *mats = fct_json_get (root, "materials");
  const fct_json_t *m = fct_json_at (mats, 0);
  if (fct_json_type (mats) != FCT_JSON_ARRAY || fct_json_len (mats) != 1
      || fct_json_type (m) != FCT_JSON_OBJECT)
    {
      fct_err_set (err, FCT_EFORMAT,
                   "%s: field \"materials\" must be an array of exactly one "
                   "object",
                   what);
      goto done;
    }
  const fct_json_t *sc = fct_json_get (m, "scale"), *bi = fct_json_get (m, "bias");
  if (fct_json_type (sc) != FCT_JSON_ARRAY || fct_json_type (bi) != FCT_JSON_ARRAY
      || fct_json_len (sc) != (size_t)np || fct_json_len (bi) != (size_t)np)
    {
      fct_err_set (err, FCT_EFORMAT,
                   "%s: materials[0] needs \"scale\" and \"bias\" arrays of %ld "
                   "numbers",
                   what, np);
      goto done;
    }
  for (int p = 0; p < hdr->nplanes; p++)
    {
      int wp = fct_webrti_plane_of (hdr->basis, p);
      const fct_json_t *sv = fct_json_at (sc, (size_t)wp), *bv = fct_json_at (bi, (size_t)wp);
      double s = fct_json_number (sv, NAN), b = fct_json_number (bv, NAN);
      if (fct_json_type (sv) != FCT_JSON_NUMBER || fct_json_type (bv) != FCT_JSON_NUMBER
          || !isfinite (s) || !isfinite (b) || fabs (s) > 1e30 || fabs (b) > 1e30)
        {
          fct_err_set (err, FCT_EFORMAT,
                       "%s: materials[0] scale/bias of plane %d is not a usable "
                       "number",
                       what, wp);
          goto done;
        }
      hdr->scale[p] = (float)s;
      hdr->bias[p] = (float)(-b * s);
    }
  rc = 0;
done:
  fct_json_free (&root);
  return rc;
}

/* --- libjpeg plumbing --- */


typedef struct
{
  struct jpeg_compress_struct ci;
  fct_jpeg_err_t je;
  FILE *f;
  bool started;
  int next;     /* rows written */
  uint8_t *row; /* one RGB row (each file its own, so files can be fed in parallel) */
  char path[FCT_PATH_MAX + 32], tmp[FCT_PATH_MAX + 40];
} jout_t;

struct fct_webrti_writer
{
  fct_rti_t hdr;
  int quality, nfiles;
  char dir[FCT_PATH_MAX];
  jout_t *files;
  int canon[FCT_RTI_MAX_PLANES]; /* canonical plane of web plane wp */
  fct_vec3_t *lights;
  size_t nlights;
};

static int
jout_start (jout_t *o, int width, int height, int quality, fct_err_t *err)
{
  o->f = fopen (o->tmp, "wb");
  if (!o->f)
    return fct_err_errno (err, errno, "%s: cannot create", o->tmp);
  o->ci.err = NULL;
  fct_jpeg_err_init (&o->je, &o->ci.err);
  if (setjmp (o->je.jb))
    return fct_err_set (err, FCT_EIO, "%s: JPEG encoder: %s", o->tmp, o->je.msg);
  jpeg_create_compress (&o->ci);
  o->started = true;
  jpeg_stdio_dest (&o->ci, o->f);
  o->ci.image_width = (JDIMENSION)width;
  o->ci.image_height = (JDIMENSION)height;
  o->ci.input_components = 3;
  o->ci.in_color_space = JCS_RGB;
  jpeg_set_defaults (&o->ci);
  jpeg_set_quality (&o->ci, quality, TRUE);
  for (int c = 0; c < 3; c++)
    o->ci.comp_info[c].h_samp_factor = 1, o->ci.comp_info[c].v_samp_factor = 1;
  jpeg_start_compress (&o->ci, TRUE);
  return 0;
}

static int
jout_row (jout_t *o, uint8_t *row, fct_err_t *err)
{
  if (setjmp (o->je.jb))
    return fct_err_set (err, FCT_EIO, "%s: JPEG encoder: %s", o->tmp, o->je.msg);
  JSAMPROW r = row;
  jpeg_write_scanlines (&o->ci, &r, 1);
  return 0;
}

static int
jout_finish (jout_t *o, fct_err_t *err)
{
  if (setjmp (o->je.jb))
    return fct_err_set (err, FCT_EIO, "%s: JPEG encoder: %s", o->tmp, o->je.msg);
  jpeg_finish_compress (&o->ci);
  jpeg_destroy_compress (&o->ci);
  o->started = false;
  int bad = fflush (o->f) != 0 || fsync (fileno (o->f)) != 0;
  bad |= fclose (o->f) != 0;
  o->f = NULL;
  if (bad)
    return fct_err_errno (err, errno, "%s: write failed (disk full?)", o->tmp);
  return 0;
}

static void
jout_abandon (jout_t *o)
{
  if (o->started)
    jpeg_destroy_compress (&o->ci);
  o->started = false;
  if (o->f)
    fclose (o->f);
  o->f = NULL;
  if (o->tmp[0])
    unlink (o->tmp);
  free (o->row);
  o->row = NULL;
}

int
fct_webrti_writer_open (const char *dir, const fct_rti_t *hdr, int quality,
                        const fct_vec3_t *lights, size_t nlights, fct_webrti_writer_t **w_p,
                        fct_err_t *err)
{
  *w_p = NULL;
  if (fct_rti_check (hdr, dir, err) < 0)
    return -1;
  if (quality < 0 || quality > 100)
    return fct_err_set (err, FCT_EINVAL, "%s: JPEG quality %d, expected 1..100", dir, quality);
  for (int p = 0; p < hdr->nplanes; p++)
    if (!(hdr->scale[p] > 0))
      return fct_err_set (err, FCT_EINVAL,
                          "%s: plane %d has scale %g; the web format needs "
                          "scale > 0",
                          dir, p, hdr->scale[p]);
  if (strlen (dir) + 32 >= FCT_PATH_MAX)
    return fct_err_set (err, FCT_EINVAL, "%s: path too long", dir);
  if (fct_mkdir_p (dir, err) < 0)
    return -1;
  fct_webrti_writer_t *w = calloc (1, sizeof *w);
  if (!w)
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory", dir);
  w->hdr = *hdr;
  w->hdr.data = NULL;
  w->quality = quality ? quality : 90;
  w->nfiles = hdr->nplanes / 3;
  snprintf (w->dir, sizeof w->dir, "%s", dir);
  w->files = calloc ((size_t)w->nfiles, sizeof *w->files);
  for (int p = 0; p < hdr->nplanes; p++)
    w->canon[fct_webrti_plane_of (hdr->basis, p)] = p;
  bool rows_ok = w->files != NULL;
  for (int k = 0; rows_ok && k < w->nfiles; k++)
    rows_ok = (w->files[k].row = fct_alloc_array ((size_t)hdr->width, 3, "web RTI row", err))
              != NULL;
  if (nlights && lights)
    {
      w->lights = fct_alloc_array (nlights, sizeof *lights, "light list", err);
      if (w->lights)
        memcpy (w->lights, lights, nlights * sizeof *lights), w->nlights = nlights;
    }
  if (!rows_ok || (nlights && lights && !w->lights))
    {
      fct_err_set (err, FCT_ENOMEM, "%s: out of memory", dir);
      fct_webrti_writer_destroy (&w);
      return -1;
    }
  for (int k = 0; k < w->nfiles; k++)
    {
      jout_t *o = &w->files[k];
      snprintf (o->path, sizeof o->path, "%s/plane_%d.jpg", dir, k);
      snprintf (o->tmp, sizeof o->tmp, "%s.tmp", o->path);
      if (jout_start (o, hdr->width, hdr->height, w->quality, err) < 0)
        {
          fct_webrti_writer_destroy (&w);
          return -1;
        }
    }
  *w_p = w;
  return 0;
}

int
fct_webrti_writer_files (const fct_webrti_writer_t *w)
{
  return w->nfiles;
}

int
fct_webrti_writer_file_rows (fct_webrti_writer_t *w, int k, int y0, int rows, const uint8_t *px,
                             fct_err_t *err)
{
  if (k < 0 || k >= w->nfiles)
    return fct_err_set (err, FCT_EINTERNAL, "%s: plane file %d of %d", w->dir, k, w->nfiles);
  jout_t *o = &w->files[k];
  if (y0 != o->next || rows < 0 || y0 + rows > w->hdr.height)
    return fct_err_set (err, FCT_EINTERNAL,
                        "%s: plane file %d: rows %d..%d written out of order (next %d)", w->dir, k,
                        y0, y0 + rows, o->next);
  size_t W = (size_t)w->hdr.width, P = (size_t)w->hdr.nplanes;
  const size_t c0 = (size_t)w->canon[3 * k], c1 = (size_t)w->canon[3 * k + 1],
               c2 = (size_t)w->canon[3 * k + 2];
  for (int r = 0; r < rows; r++)
    {
      const uint8_t *src = px + (size_t)r * W * P;
      for (size_t x = 0; x < W; x++)
        {
          o->row[x * 3] = src[x * P + c0];
          o->row[x * 3 + 1] = src[x * P + c1];
          o->row[x * 3 + 2] = src[x * P + c2];
        }
      if (jout_row (o, o->row, err) < 0)
        return -1;
      o->next++;
    }
  return 0;
}

int
fct_webrti_writer_rows (fct_webrti_writer_t *w, int y0, int rows, const uint8_t *px, fct_err_t *err)
{
  for (int k = 0; k < w->nfiles; k++)
    if (fct_webrti_writer_file_rows (w, k, y0, rows, px, err) < 0)
      return -1;
  return 0;
}

static int
write_info (const fct_webrti_writer_t *w, fct_err_t *err)
{
  const fct_rti_t *h = &w->hdr;
  bool hsh = h->basis == FCT_RTI_HSH2 || h->basis == FCT_RTI_HSH3;
  double ws[FCT_RTI_MAX_PLANES], wb[FCT_RTI_MAX_PLANES];
  for (int p = 0; p < h->nplanes; p++)
    {
      int wp = fct_webrti_plane_of (h->basis, p);
      ws[wp] = h->scale[p];
      wb[wp] = -(double)h->bias[p] / h->scale[p];
    }
  fct_jw_t j;
  fct_jw_init (&j);
  fct_jw_object_begin (&j);
  fct_jw_key (&j, "width"), fct_jw_int (&j, h->width);
  fct_jw_key (&j, "height"), fct_jw_int (&j, h->height);
  fct_jw_key (&j, "format"), fct_jw_string (&j, "jpg");
  fct_jw_key (&j, "type"), fct_jw_string (&j, hsh ? "hsh" : "ptm");
  fct_jw_key (&j, "colorspace"), fct_jw_string (&j, h->basis == FCT_RTI_PTM_LRGB ? "lrgb" : "rgb");
  fct_jw_key (&j, "nplanes"), fct_jw_int (&j, h->nplanes);
  fct_jw_key (&j, "quality"), fct_jw_int (&j, w->quality);
  if (h->transfer == FCT_RTI_TRANSFER_LINEAR)
    fct_jw_key (&j, "transfer"), fct_jw_string (&j, "linear");
  if (w->nlights)
    {
      fct_jw_key (&j, "lights");
      fct_jw_array_begin (&j);
      for (size_t i = 0; i < w->nlights; i++)
        {
          fct_jw_number (&j, round (w->lights[i].x * 1000) / 1000);
          fct_jw_number (&j, round (w->lights[i].y * 1000) / 1000);
          fct_jw_number (&j, round (w->lights[i].z * 1000) / 1000);
        }
      fct_jw_array_end (&j);
    }
  fct_jw_key (&j, "materials");
  fct_jw_array_begin (&j);
  fct_jw_object_begin (&j);
  fct_jw_key (&j, "scale");
  fct_jw_array_begin (&j);
  for (int p = 0; p < h->nplanes; p++)
    fct_jw_number (&j, ws[p]);
  fct_jw_array_end (&j);
  fct_jw_key (&j, "bias");
  fct_jw_array_begin (&j);
  for (int p = 0; p < h->nplanes; p++)
    fct_jw_number (&j, wb[p]);
  fct_jw_array_end (&j);
  fct_jw_object_end (&j);
  fct_jw_array_end (&j);
  fct_jw_object_end (&j);
  char path[FCT_PATH_MAX + 16];
  snprintf (path, sizeof path, "%s/info.json", w->dir);
  int rc = fct_jw_write_file (&j, path, err);
  fct_jw_free (&j);
  return rc;
}

int
fct_webrti_writer_close (fct_webrti_writer_t **w_p, fct_err_t *err)
{
  fct_webrti_writer_t *w = *w_p;
  if (!w)
    return fct_err_set (err, FCT_EINTERNAL, "web RTI writer closed twice");
  for (int k = 0; k < w->nfiles; k++)
    if (w->files[k].next != w->hdr.height)
      {
        fct_err_set (err, FCT_EINTERNAL, "%s: plane file %d: only %d of %d rows were written",
                     w->dir, k, w->files[k].next, w->hdr.height);
        fct_webrti_writer_destroy (w_p);
        return -1;
      }
  for (int k = 0; k < w->nfiles; k++)
    if (jout_finish (&w->files[k], err) < 0)
      {
        fct_webrti_writer_destroy (w_p);
        return -1;
      }
  for (int k = 0; k < w->nfiles; k++)
    {
      if (rename (w->files[k].tmp, w->files[k].path) < 0)
        {
          fct_err_errno (err, errno, "%s: cannot rename into place", w->files[k].path);
          for (int j = 0; j < k; j++)
            unlink (w->files[j].path);
          fct_webrti_writer_destroy (w_p);
          return -1;
        }
      w->files[k].tmp[0] = 0;
    }
  if (write_info (w, err) < 0)
    {
      for (int k = 0; k < w->nfiles; k++)
        unlink (w->files[k].path);
      fct_webrti_writer_destroy (w_p);
      return -1;
    }
  fct_webrti_writer_destroy (w_p);
  return 0;
}

void
fct_webrti_writer_destroy (fct_webrti_writer_t **w_p)
{
  if (!w_p || !*w_p)
    return;
  fct_webrti_writer_t *w = *w_p;
  if (w->files)
    for (int k = 0; k < w->nfiles; k++)
      jout_abandon (&w->files[k]);
  free (w->files);
  free (w->lights);
  free (w);
  *w_p = NULL;
}

int
fct_webrti_write (const char *dir, const fct_rti_t *rti, int quality, const fct_vec3_t *lights,
                  size_t nlights, fct_err_t *err)
{
  fct_webrti_writer_t *w;
  if (fct_webrti_writer_open (dir, rti, quality, lights, nlights, &w, err) < 0)
    return -1;
  if (fct_webrti_writer_rows (w, 0, rti->height, rti->data, err) < 0)
    {
      fct_webrti_writer_destroy (&w);
      return -1;
    }
  return fct_webrti_writer_close (&w, err);
}

/* --- reader --- */

typedef struct
{
  struct jpeg_decompress_struct di;
  fct_jpeg_err_t je;
  FILE *f;
  uint8_t *row;
} jin_t;

/* Reads plane file k into rti's canonical planes. */
static int
read_plane (const char *path, int k, fct_rti_t *rti, const int *canon, fct_err_t *err)
{
  jin_t *in = calloc (1, sizeof *in);
  if (!in)
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory", path);
  int rc = -1;
  bool created = false;
  in->f = fopen (path, "rb");
  if (!in->f)
    {
      fct_err_errno (err, errno, "%s: cannot open (a plane of the web RTI)", path);
      goto out;
    }
  in->row = fct_alloc_array ((size_t)rti->width, 3, "web RTI row", err);
  if (!in->row)
    goto out;
  fct_jpeg_err_init (&in->je, &in->di.err);
  if (setjmp (in->je.jb))
    {
      fct_err_set (err, FCT_EFORMAT, "%s: bad JPEG: %s; re-copy the web RTI folder", path,
                   in->je.msg);
      goto out;
    }
  jpeg_create_decompress (&in->di);
  created = true;
  jpeg_stdio_src (&in->di, in->f);
  jpeg_read_header (&in->di, TRUE);
  if ((int)in->di.image_width != rti->width || (int)in->di.image_height != rti->height)
    {
      fct_err_set (err, FCT_EFORMAT, "%s: plane is %ux%u but info.json says %dx%d", path,
                   in->di.image_width, in->di.image_height, rti->width, rti->height);
      goto out;
    }
  in->di.out_color_space = JCS_RGB;
  jpeg_start_decompress (&in->di);
  if (in->di.output_components != 3)
    {
      fct_err_set (err, FCT_EFORMAT, "%s: %d colour components, expected RGB", path,
                   in->di.output_components);
      goto out;
    }
  size_t W = (size_t)rti->width, P = (size_t)rti->nplanes;
  while (in->di.output_scanline < in->di.output_height)
    {
      size_t y = in->di.output_scanline;
      JSAMPROW r = in->row;
      jpeg_read_scanlines (&in->di, &r, 1);
      uint8_t *dst = rti->data + y * W * P;
      for (size_t x = 0; x < W; x++)
        for (int c = 0; c < 3; c++)
          dst[x * P + (size_t)canon[3 * k + c]] = in->row[x * 3 + (size_t)c];
    }
  jpeg_finish_decompress (&in->di);
  rc = 0;
out:
  if (created)
    jpeg_destroy_decompress (&in->di);
  if (in->f)
    fclose (in->f);
  free (in->row);
  free (in);
  return rc;
}

int
fct_webrti_read (const char *path, fct_rti_t *rti, fct_err_t *err)
{
  memset (rti, 0, sizeof *rti);
  char dir[FCT_PATH_MAX], info[FCT_PATH_MAX];
  if (fct_is_dir (path))
    {
      snprintf (dir, sizeof dir, "%s", path);
      if (fct_path_join (info, sizeof info, path, "info.json", err) < 0)
        return -1;
    }
  else
    {
      snprintf (info, sizeof info, "%s", path);
      if (fct_path_dirname (dir, sizeof dir, path, err) < 0)
        return -1;
    }
  char *text = NULL;
  size_t len = 0;
  if (fct_read_file (info, FCT_WEBRTI_INFO_MAX, &text, &len, err) < 0)
    return -1;
  int rc = fct_webrti_parse_info (text, len, info, rti, err);
  free (text);
  if (rc < 0 || fct_rti_alloc (rti, err) < 0)
    return -1;
  int canon[FCT_RTI_MAX_PLANES];
  for (int p = 0; p < rti->nplanes; p++)
    canon[fct_webrti_plane_of (rti->basis, p)] = p;
  for (int k = 0; k < rti->nplanes / 3; k++)
    {
      char plane[FCT_PATH_MAX + 32];
      snprintf (plane, sizeof plane, "%s/plane_%d.jpg", dir, k);
      if (read_plane (plane, k, rti, canon, err) < 0)
        {
          fct_rti_free (rti);
          return -1;
        }
    }
  return 0;
}
