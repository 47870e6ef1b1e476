/* flatfield.c: the smoothed white-image model and its cache (flatfield.h).
 *
 * Grid: cell (i, j) covers pixels [i f, (i+1) f) x [j f, (j+1) f); its
 * centre is at ((i + 0.5) f - 0.5, (j + 0.5) f - 0.5) in pixel coordinates.
 * The builder keeps double sums and counts per cell; finish turns them into
 * means, applies a 3x3 median then a normalised Gaussian (sigma 1 cell,
 * radius 3), stores the smoothed value F and its inverse.
 *
 * Reduced reads (flatfield.h): a reduced pixel of side s covers full-size
 * columns [p s, min ((p + 1) s, w)); its value goes to every cell that range
 * meets, times the overlap, and likewise for rows, so each cell's sum is
 * the full-size sum of a field that is constant over each s x s block, and
 * the counts (cnt) stay the full-size pixel counts.  The whole image is
 * decoded at once (1/4 of 4896 x 3263: 1224 x 816 x 3 floats, 12 MB per
 * thread) and fed to the builder in planar strips of 16 reduced rows.
 * Decoding and summing run one flat per pool thread.
 *
 * Model file, the cache's and the one the capture agent ships to workers
 * (fct_flat_save / fct_flat_load), little-endian IEEE-754:
 *   "FCTFLAT2" | u64 key | i32 width height f gw gh reduction | u64 lights |
 *   f64 means[lights*3] | f32 grid[lights*3*gw*gh]
 * The key is FNV-1a 64 over the format version ("fctflat-v2"), the tile
 * size, the reduction the flats were read at and, per flat file, its name,
 * size and mtime (s, ns).  A file with another magic (a version-1 cache
 * built from full-resolution reads is "FCTFLAT1"), another key or a wrong
 * length is ignored and rewritten.
 */
#include "facture/flatfield.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "facture/alloc.h"
#include "facture/color.h"
#include "facture/fs.h"
#include "facture/image.h"
#include "facture/stack.h"

struct fct_flat_builder {
  int w, h, f, gw, gh;
  size_t k;
  double *sum; /* k * 3 * cells */
  double *cnt; /* cells (the same for every light) */
};

struct fct_flat {
  int w, h, f, gw, gh;
  int reduce;    /* the flats were read at 1/reduce (1: full size) */
  size_t k;
  double *mean;  /* k * 3 */
  float *grid;   /* k * 3 * cells: smoothed F */
  float *inv;    /* k * 3 * cells: mean / F */
  int *xi;       /* per pixel x: left cell */
  float *xt;     /* per pixel x: weight of the right cell */
  int *xrun;     /* gw + 1: pixels [xrun[i], xrun[i + 1]) have xi == i */
};

static int
grid_factor (int w, int h)
{
  int m = w > h ? w : h;
  return (m + FCT_FLAT_MAX_CELLS - 1) / FCT_FLAT_MAX_CELLS;
}

int
fct_flat_builder_new (int width, int height, size_t lights, fct_flat_builder_t **out,
                      fct_err_t *err)
{
  *out = NULL;
  if (width < 1 || height < 1 || width > FCT_MAX_DIM || height > FCT_MAX_DIM || lights < 1
      || lights > FCT_STACK_MAX_IMAGES)
    return fct_err_set (err, FCT_ERANGE, "flat-field: bad size %dx%d x %zu lights", width,
                        height, lights);
  fct_flat_builder_t *b = calloc (1, sizeof *b);
  if (!b)
    return fct_err_set (err, FCT_ENOMEM, "flat-field builder: out of memory");
  b->w = width;
  b->h = height;
  b->f = grid_factor (width, height);
  b->gw = (width + b->f - 1) / b->f;
  b->gh = (height + b->f - 1) / b->f;
  b->k = lights;
  size_t cells = (size_t) b->gw * b->gh;
  b->sum = fct_calloc_array (lights * 3 * cells, sizeof (double), "flat-field sums", err);
  b->cnt = fct_calloc_array (cells, sizeof (double), "flat-field counts", err);
  if (!b->sum || !b->cnt)
    {
      fct_flat_builder_destroy (&b);
      return -1;
    }
  for (int y = 0; y < height; y++)
    for (int x = 0; x < width; x++)
      b->cnt[(size_t) (y / b->f) * b->gw + x / b->f] += 1.0;
  *out = b;
  return 0;
}

void
fct_flat_builder_destroy (fct_flat_builder_t **b_p)
{
  if (!b_p || !*b_p)
    return;
  free ((*b_p)->sum);
  free ((*b_p)->cnt);
  free (*b_p);
  *b_p = NULL;
}

void
fct_flat_builder_add (fct_flat_builder_t *b, size_t k, int y0, int rows, const float *rgb,
                      size_t chan_stride)
{
  size_t cells = (size_t) b->gw * b->gh;
  for (int c = 0; c < 3; c++)
    {
      double *g = b->sum + (k * 3 + c) * cells;
      for (int r = 0; r < rows; r++)
        {
          int y = y0 + r;
          const float *row = rgb + c * chan_stride + (size_t) r * b->w;
          double *gr = g + (size_t) (y / b->f) * b->gw;
          for (int x0 = 0; x0 < b->w; x0 += b->f)
            {
              int x1 = x0 + b->f < b->w ? x0 + b->f : b->w;
              double s = 0;
              for (int x = x0; x < x1; x++)
                s += row[x];
              gr[x0 / b->f] += s;
            }
        }
    }
}

void
fct_flat_builder_add_reduced (fct_flat_builder_t *b, size_t k, int scale, int y0, int rows,
                              const float *rgb, size_t chan_stride)
{
  if (scale == 1)
    {
      fct_flat_builder_add (b, k, y0, rows, rgb, chan_stride);
      return;
    }
  size_t cells = (size_t) b->gw * b->gh;
  int sw = (b->w + scale - 1) / scale, f = b->f;
  double acc[3][FCT_FLAT_MAX_CELLS];
  for (int r = 0; r < rows; r++)
    {
      /* One reduced row: per cell column, the sum of value x the number of
       * full-size columns each reduced pixel shares with it.  Pixels and
       * cells are walked together (no division); a pixel meets one cell,
       * or more where a cell border crosses it. */
      memset (acc, 0, sizeof acc);
      const float *row0 = rgb + (size_t) r * sw, *row1 = row0 + chan_stride,
                  *row2 = row1 + chan_stride;
      int c = 0, e = f;
      for (int p = 0; p < sw; p++)
        {
          int a = p * scale, z = a + scale < b->w ? a + scale : b->w;
          while (a < z)
            {
              int t = z < e ? z : e;
              double n = t - a;
              acc[0][c] += row0[p] * n;
              acc[1][c] += row1[p] * n;
              acc[2][c] += row2[p] * n;
              a = t;
              if (a == e)
                c++, e += f;
            }
        }
      /* Then spread over the cell rows its full-size rows meet. */
      int ya = (y0 + r) * scale, ye = ya + scale < b->h ? ya + scale : b->h;
      while (ya < ye)
        {
          int j = ya / f;
          int yn = (j + 1) * f < ye ? (j + 1) * f : ye;
          for (int ch = 0; ch < 3; ch++)
            {
              double *gr = b->sum + (k * 3 + ch) * cells + (size_t) j * b->gw;
              for (int i = 0; i < b->gw; i++)
                gr[i] += acc[ch][i] * (yn - ya);
            }
          ya = yn;
        }
    }
}

/* Sorts m <= 9 floats ascending, for the clipped windows of the border
 * cells (insertion: for so few values cheaper than qsort's calls through
 * a comparator). */
static inline void
sort9 (float *v, int m)
{
  for (int i = 1; i < m; i++)
    {
      float x = v[i];
      int j = i - 1;
      while (j >= 0 && v[j] > x)
        {
          v[j + 1] = v[j];
          j--;
        }
      v[j + 1] = x;
    }
}

static inline float
fmin2 (float a, float b)
{
  return a < b ? a : b;
}

static inline float
fmax2 (float a, float b)
{
  return a < b ? b : a;
}

static inline float
med3 (float a, float b, float c)
{
  return fmax2 (fmin2 (a, b), fmin2 (fmax2 (a, b), c));
}

/* Medians of the full 3x3 windows centred on cells 1 .. n of a row, the
 * rows above, at and below it being a, b, c (n + 2 cells each), into
 * out[0 .. n).  Without a sort: with each window row's min, median and
 * max, the window's median is the median of (the largest row min, the
 * median of the row medians, the smallest row max) (Paeth, Graphics Gems,
 * "median finding on a 3x3 grid"), the same value as sorting the nine.
 * Branch-free, so the loop runs in vector lanes across cells (minps /
 * maxps; -O2 alone leaves it scalar, hence the attribute).  Flat values
 * are finite, so lanes and the scalar ternaries agree. */
__attribute__ ((optimize ("tree-vectorize"))) static void
med9_row (const float *restrict a, const float *restrict b, const float *restrict c,
          float *restrict out, int n)
{
  for (int i = 0; i < n; i++)
    {
      float a0 = a[i], a1 = a[i + 1], a2 = a[i + 2];
      float b0 = b[i], b1 = b[i + 1], b2 = b[i + 2];
      float c0 = c[i], c1 = c[i + 1], c2 = c[i + 2];
      float lo = fmax2 (fmin2 (a0, fmin2 (a1, a2)),
                        fmax2 (fmin2 (b0, fmin2 (b1, b2)), fmin2 (c0, fmin2 (c1, c2))));
      float hi = fmin2 (fmax2 (a0, fmax2 (a1, a2)),
                        fmin2 (fmax2 (b0, fmax2 (b1, b2)), fmax2 (c0, fmax2 (c1, c2))));
      float md = med3 (med3 (a0, a1, a2), med3 (b0, b1, b2), med3 (c0, c1, c2));
      out[i] = med3 (lo, md, hi);
    }
}

/* 3x3 median (window clipped at the border), then normalised Gaussian. */
static void
smooth (float *g, float *tmp, int gw, int gh)
{
  for (int j = 0; j < gh; j++)
    for (int i = 0; i < gw; i++)
      {
        if (i == 1 && j > 0 && j < gh - 1 && gw > 2)
          {
            /* The full windows of this row at once. */
            const float *r = g + (size_t) j * gw;
            med9_row (r - gw, r, r + gw, tmp + (size_t) j * gw + 1, gw - 2);
            i = gw - 2;
            continue;
          }
        float v[9];
        int m = 0;
        for (int dj = -1; dj <= 1; dj++)
          for (int di = -1; di <= 1; di++)
            {
              int a = i + di, b = j + dj;
              if (a >= 0 && a < gw && b >= 0 && b < gh)
                v[m++] = g[(size_t) b * gw + a];
            }
        sort9 (v, m);
        tmp[(size_t) j * gw + i] = (m % 2) ? v[m / 2] : 0.5f * (v[m / 2 - 1] + v[m / 2]);
      }
  static const double kern[7] = { 0.011109, 0.135335, 0.606531, 1.0, 0.606531, 0.135335, 0.011109 };
  /* horizontal: tmp -> g; vertical: g -> tmp -> copy */
  for (int j = 0; j < gh; j++)
    for (int i = 0; i < gw; i++)
      {
        double s = 0, ws = 0;
        for (int t = -3; t <= 3; t++)
          if (i + t >= 0 && i + t < gw)
            {
              s += kern[t + 3] * tmp[(size_t) j * gw + i + t];
              ws += kern[t + 3];
            }
        g[(size_t) j * gw + i] = (float) (s / ws);
      }
  for (int j = 0; j < gh; j++)
    for (int i = 0; i < gw; i++)
      {
        double s = 0, ws = 0;
        for (int t = -3; t <= 3; t++)
          if (j + t >= 0 && j + t < gh)
            {
              s += kern[t + 3] * g[(size_t) (j + t) * gw + i];
              ws += kern[t + 3];
            }
        tmp[(size_t) j * gw + i] = (float) (s / ws);
      }
  memcpy (g, tmp, (size_t) gw * gh * sizeof *g);
}

static int
flat_alloc (int w, int h, size_t k, fct_flat_t **out, fct_err_t *err)
{
  fct_flat_t *f = calloc (1, sizeof *f);
  if (!f)
    return fct_err_set (err, FCT_ENOMEM, "flat-field model: out of memory");
  f->w = w;
  f->h = h;
  f->k = k;
  f->f = grid_factor (w, h);
  f->reduce = 1;
  f->gw = (w + f->f - 1) / f->f;
  f->gh = (h + f->f - 1) / f->f;
  size_t cells = (size_t) f->gw * f->gh;
  f->mean = fct_calloc_array (k * 3, sizeof (double), "flat-field means", err);
  f->grid = fct_alloc_array (k * 3 * cells, sizeof (float), "flat-field grid", err);
  f->inv = fct_alloc_array (k * 3 * cells, sizeof (float), "flat-field inverse", err);
  f->xi = fct_alloc_array ((size_t) w, sizeof (int), "flat-field index", err);
  f->xt = fct_alloc_array ((size_t) w, sizeof (float), "flat-field weights", err);
  f->xrun = fct_alloc_array ((size_t) f->gw + 1, sizeof (int), "flat-field runs", err);
  if (!f->mean || !f->grid || !f->inv || !f->xi || !f->xt || !f->xrun)
    {
      fct_flat_destroy (&f);
      return -1;
    }
  for (int x = 0; x < w; x++)
    {
      double u = (x + 0.5) / f->f - 0.5;
      int i0 = (int) floor (u);
      double t = u - i0;
      if (i0 < 0)
        i0 = 0, t = 0;
      if (i0 >= f->gw - 1)
        i0 = f->gw - 1, t = 0;
      f->xi[x] = i0;
      f->xt[x] = (float) t;
    }
  /* xi is non-decreasing in x: cell i's pixels are one run. */
  for (int i = 0, x = 0; i <= f->gw; i++)
    {
      while (x < w && f->xi[x] < i)
        x++;
      f->xrun[i] = x;
    }
  *out = f;
  return 0;
}

/* Means and inverse grids from f->grid; checks every light is lit. */
static int
flat_finish_inverse (fct_flat_t *f, fct_err_t *err)
{
  size_t cells = (size_t) f->gw * f->gh;
  for (size_t k = 0; k < f->k; k++)
    for (int c = 0; c < 3; c++)
      {
        const float *g = f->grid + (k * 3 + c) * cells;
        float *iv = f->inv + (k * 3 + c) * cells;
        double m = f->mean[k * 3 + c];
        if (!(m > 1e-6) || !isfinite (m))
          return fct_err_set (err, FCT_EFORMAT,
                              "flat-field image %zu: channel %d is black (mean %g); the white "
                              "target must be lit by every light",
                              k + 1, c, m);
        /* Cells darker than 1 % of the mean are clamped there so a dark
         * corner cannot blow the correction up. */
        for (size_t i = 0; i < cells; i++)
          {
            double v = g[i] > 0.01 * m ? g[i] : 0.01 * m;
            iv[i] = (float) (m / v);
          }
      }
  return 0;
}

int
fct_flat_builder_finish (fct_flat_builder_t **b_p, fct_flat_t **out, fct_err_t *err)
{
  *out = NULL;
  fct_flat_builder_t *b = *b_p;
  fct_flat_t *f = NULL;
  if (flat_alloc (b->w, b->h, b->k, &f, err) != 0)
    {
      fct_flat_builder_destroy (b_p);
      return -1;
    }
  size_t cells = (size_t) f->gw * f->gh;
  float *tmp = fct_alloc_array (cells, sizeof (float), "flat-field scratch", err);
  if (!tmp)
    {
      fct_flat_destroy (&f);
      fct_flat_builder_destroy (b_p);
      return -1;
    }
  double npx = (double) b->w * b->h;
  for (size_t k = 0; k < b->k; k++)
    for (int c = 0; c < 3; c++)
      {
        const double *s = b->sum + (k * 3 + c) * cells;
        float *g = f->grid + (k * 3 + c) * cells;
        double tot = 0;
        for (size_t i = 0; i < cells; i++)
          {
            tot += s[i];
            g[i] = (float) (s[i] / b->cnt[i]);
          }
        f->mean[k * 3 + c] = tot / npx;
        smooth (g, tmp, f->gw, f->gh);
      }
  free (tmp);
  fct_flat_builder_destroy (b_p);
  if (flat_finish_inverse (f, err) != 0)
    {
      fct_flat_destroy (&f);
      return -1;
    }
  *out = f;
  return 0;
}

void
fct_flat_destroy (fct_flat_t **f_p)
{
  if (!f_p || !*f_p)
    return;
  fct_flat_t *f = *f_p;
  free (f->mean);
  free (f->grid);
  free (f->inv);
  free (f->xi);
  free (f->xt);
  free (f->xrun);
  free (f);
  *f_p = NULL;
}

size_t
fct_flat_lights (const fct_flat_t *f)
{
  return f->k;
}

int
fct_flat_width (const fct_flat_t *f)
{
  return f->w;
}

int
fct_flat_height (const fct_flat_t *f)
{
  return f->h;
}

double
fct_flat_mean (const fct_flat_t *f, size_t k, int c)
{
  return f->mean[k * 3 + c];
}

static inline void
row_weights (const fct_flat_t *f, double y, int *j0, int *j1, float *t)
{
  double v = (y + 0.5) / f->f - 0.5;
  int j = (int) floor (v);
  double tv = v - j;
  if (j < 0)
    j = 0, tv = 0;
  if (j >= f->gh - 1)
    j = f->gh - 1, tv = 0;
  *j0 = j;
  *j1 = j + 1 < f->gh ? j + 1 : j;
  *t = (float) tv;
}

double
fct_flat_value (const fct_flat_t *f, size_t k, int c, double x, double y)
{
  const float *g = f->grid + (k * 3 + c) * (size_t) f->gw * f->gh;
  int j0, j1;
  float tv;
  row_weights (f, y, &j0, &j1, &tv);
  double u = (x + 0.5) / f->f - 0.5;
  int i0 = (int) floor (u);
  double tu = u - i0;
  if (i0 < 0)
    i0 = 0, tu = 0;
  if (i0 >= f->gw - 1)
    i0 = f->gw - 1, tu = 0;
  int i1 = i0 + 1 < f->gw ? i0 + 1 : i0;
  double a = g[(size_t) j0 * f->gw + i0] * (1 - tu) + g[(size_t) j0 * f->gw + i1] * tu;
  double b = g[(size_t) j1 * f->gw + i0] * (1 - tu) + g[(size_t) j1 * f->gw + i1] * tu;
  return a * (1 - tv) + b * tv;
}

void
fct_flat_line (const fct_flat_t *f, size_t k, int c, int y, float *line)
{
  const float *g = f->inv + (k * 3 + c) * (size_t) f->gw * f->gh;
  int j0, j1;
  float tv;
  row_weights (f, y, &j0, &j1, &tv);
  for (int i = 0; i < f->gw; i++)
    line[i] = g[(size_t) j0 * f->gw + i] * (1.f - tv) + g[(size_t) j1 * f->gw + i] * tv;
  line[f->gw] = line[f->gw - 1];
}

void
fct_flat_xmap (const fct_flat_t *f, fct_flat_xmap_t *m)
{
  m->cells = f->gw;
  m->run = f->xrun;
  m->t = f->xt;
}

/* The row of mean / F, interpolated between cell centres, times gain.
 * Per run of pixels between two centres the left value a and the step d
 * are constants, so the inner loop is a plain vector loop (no gather of
 * line[xi[x]]) and gives the same value a + d * xt[x] as a per-pixel
 * lookup would.  With gain 1 the product is exact: fct_flat_inv_row. */
static void
gain_row (const fct_flat_t *f, size_t k, int c, int y, float gain, float *restrict out)
{
  float line[FCT_FLAT_MAX_CELLS + 1];
  fct_flat_line (f, k, c, y, line);
  const float *restrict xt = f->xt;
  for (int i = 0; i < f->gw; i++)
    {
      const float a = line[i], d = line[i + 1] - line[i];
      for (int x = f->xrun[i]; x < f->xrun[i + 1]; x++)
        out[x] = (a + d * xt[x]) * gain;
    }
}

void
fct_flat_inv_row (const fct_flat_t *f, size_t k, int c, int y, float *out)
{
  gain_row (f, k, c, y, 1.f, out);
}

void
fct_flat_gain_row (const fct_flat_t *f, size_t k, int c, int y, float gain, float *out)
{
  gain_row (f, k, c, y, gain, out);
}

/* ---- cache ---- */

static uint64_t
fnv (uint64_t h, const void *data, size_t n)
{
  const unsigned char *p = data;
  for (size_t i = 0; i < n; i++)
    {
      h ^= p[i];
      h *= 1099511628211ULL;
    }
  return h;
}

static int
flat_key (const char *dir, char *const *names, size_t n, int w, int h, uint64_t *key,
          fct_err_t *err)
{
  uint64_t k = 14695981039346656037ULL;
  const char ver[] = "fctflat-v2";
  k = fnv (k, ver, sizeof ver);
  k = fnv (k, &w, sizeof w);
  k = fnv (k, &h, sizeof h);
  for (size_t i = 0; i < n; i++)
    {
      char path[FCT_PATH_MAX];
      if (fct_path_join (path, sizeof path, dir, names[i], err) != 0)
        return -1;
      struct stat st;
      if (stat (path, &st) != 0)
        return fct_err_errno (err, errno, "%s: cannot read the flat-field image", path);
      int64_t v[3] = { (int64_t) st.st_size, (int64_t) st.st_mtim.tv_sec,
                       (int64_t) st.st_mtim.tv_nsec };
      k = fnv (k, names[i], strlen (names[i]) + 1);
      k = fnv (k, v, sizeof v);
    }
  *key = k;
  return 0;
}

typedef struct {
  char magic[8];
  uint64_t key;
  int32_t w, h, f, gw, gh, reduce;
  uint64_t lights;
} cache_head_t;

/* Reads a model file.  want (NULL: any model) names the key, size, light
 * count and reduction a cache must have; a file that does not match is
 * FCT_EINVAL (rebuild it), one that is damaged FCT_EFORMAT.  Every field is
 * checked against what flat_alloc derives from the tile size, the length
 * is exact and the grid finite, so a file from elsewhere (a shipped model)
 * cannot index out of its arrays. */
static int
model_read (const char *path, const cache_head_t *want, fct_flat_t **out, int *reduce,
            fct_err_t *err)
{
  *out = NULL;
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
  (void) want;
  (void) reduce;
  return fct_err_set (err, FCT_EFORMAT, "%s: flat-field model files are little-endian; this "
                      "build cannot read them", path);
#else
  FILE *fp = fopen (path, "rb");
  if (!fp)
    return fct_err_errno (err, errno, "%s: cannot read the flat-field model", path);
  cache_head_t hd;
  fct_flat_t *f = NULL;
  int rc = -1;
  if (fread (&hd, sizeof hd, 1, fp) != 1 || memcmp (hd.magic, "FCTFLAT2", 8) != 0)
    {
      fct_err_set (err, FCT_EFORMAT, "%s: not a flat-field model (no FCTFLAT2 header)", path);
      goto done;
    }
  if (want && (hd.key != want->key || hd.w != want->w || hd.h != want->h
               || hd.lights != want->lights || hd.reduce != want->reduce))
    {
      fct_err_set (err, FCT_EINVAL, "%s: a model of other flats or another tile size", path);
      goto done;
    }
  if (hd.w < 1 || hd.w > FCT_MAX_DIM || hd.h < 1 || hd.h > FCT_MAX_DIM || hd.lights < 1
      || hd.lights > FCT_STACK_MAX_IMAGES
      || (hd.reduce != 1 && hd.reduce != 2 && hd.reduce != 4 && hd.reduce != 8))
    {
      fct_err_set (err, FCT_EFORMAT, "%s: flat-field model header out of range (%dx%d, %llu "
                   "lights, reduction %d)", path, hd.w, hd.h, (unsigned long long) hd.lights,
                   hd.reduce);
      goto done;
    }
  size_t n = (size_t) hd.lights;
  if (flat_alloc (hd.w, hd.h, n, &f, err) != 0)
    goto done;
  if (hd.f != f->f || hd.gw != f->gw || hd.gh != f->gh)
    {
      fct_err_set (err, FCT_EFORMAT, "%s: flat-field model grid %dx%d of %d px does not belong "
                   "to a %dx%d tile (%dx%d of %d)", path, hd.gw, hd.gh, hd.f, hd.w, hd.h, f->gw,
                   f->gh, f->f);
      goto done;
    }
  size_t cells = (size_t) f->gw * f->gh;
  if (fread (f->mean, sizeof (double), n * 3, fp) != n * 3
      || fread (f->grid, sizeof (float), n * 3 * cells, fp) != n * 3 * cells || fgetc (fp) != EOF)
    {
      fct_err_set (err, FCT_EFORMAT, "%s: flat-field model truncated or too long (%zu lights "
                   "of %zu cells expected)", path, n, cells);
      goto done;
    }
  for (size_t i = 0; i < n * 3 * cells; i++)
    if (!isfinite (f->grid[i]))
      {
        fct_err_set (err, FCT_EFORMAT, "%s: flat-field model has a non-finite cell (light %zu)",
                     path, i / (3 * cells) + 1);
        goto done;
      }
  if (flat_finish_inverse (f, err) != 0)
    {
      fct_err_prefix (err, "%s", path);
      goto done;
    }
  *out = f;
  f = NULL;
  if (reduce)
    *reduce = hd.reduce;
  rc = 0;
done:
  fct_flat_destroy (&f);
  fclose (fp);
  return rc;
#endif
}

static int
cache_load (const char *path, uint64_t key, int w, int h, size_t n, int reduce, fct_flat_t **out)
{
  cache_head_t want = { .key = key, .w = w, .h = h, .lights = n, .reduce = reduce };
  fct_err_t e;
  fct_err_clear (&e);
  return model_read (path, &want, out, NULL, &e);
}

/* Writes the model (tmp + rename, so a reader never sees half a file). */
static int
model_write (const char *path, uint64_t key, const fct_flat_t *f, int reduce, fct_err_t *err)
{
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
  (void) key;
  (void) f;
  (void) reduce;
  return fct_err_set (err, FCT_EFORMAT, "%s: flat-field model files are little-endian; this "
                      "build cannot write them", path);
#else
  /* A unique temporary name (mkstemp): jobs in threads of one worker
   * process may save the same model at the same time. */
  char tmp[FCT_PATH_MAX];
  if (snprintf (tmp, sizeof tmp, "%s.tmpXXXXXX", path) >= (int) sizeof tmp)
    return fct_err_set (err, FCT_ERANGE, "%s: path too long", path);
  char dir[FCT_PATH_MAX];
  if (fct_path_dirname (dir, sizeof dir, path, err) != 0 || fct_mkdir_p (dir, err) != 0)
    return -1;
  int fd = mkstemp (tmp);
  FILE *fp = fd < 0 ? NULL : fdopen (fd, "wb");
  if (!fp)
    {
      int e = errno;
      if (fd >= 0)
        {
          close (fd);
          unlink (tmp);
        }
      return fct_err_errno (err, e, "%s: cannot write the flat-field model", tmp);
    }
  cache_head_t hd;
  memset (&hd, 0, sizeof hd);
  memcpy (hd.magic, "FCTFLAT2", 8);
  hd.reduce = reduce;
  hd.key = key;
  hd.w = f->w;
  hd.h = f->h;
  hd.f = f->f;
  hd.gw = f->gw;
  hd.gh = f->gh;
  hd.lights = f->k;
  size_t cells = (size_t) f->gw * f->gh;
  bool ok = fwrite (&hd, sizeof hd, 1, fp) == 1
            && fwrite (f->mean, sizeof (double), f->k * 3, fp) == f->k * 3
            && fwrite (f->grid, sizeof (float), f->k * 3 * cells, fp) == f->k * 3 * cells;
  ok = (fclose (fp) == 0) && ok;
  if (!ok || rename (tmp, path) != 0)
    {
      int e = errno;
      unlink (tmp);
      return fct_err_errno (err, e, "%s: cannot write the flat-field model", path);
    }
  return 0;
#endif
}

int
fct_flat_save (const fct_flat_t *f, const char *path, fct_err_t *err)
{
  return model_write (path, 0, f, f->reduce, err);
}

int
fct_flat_load (const char *path, fct_flat_t **flat, fct_err_t *err)
{
  int reduce = 1;
  if (model_read (path, NULL, flat, &reduce, err) != 0)
    return -1;
  (*flat)->reduce = reduce;
  return 0;
}

typedef struct {
  fct_flat_builder_t *b;
  const float *rgb;
  int y0, rows;
  size_t plane;
} add_ctx_t;

static int
add_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  add_ctx_t *c = vctx;
  for (size_t k = begin; k < end; k++)
    fct_flat_builder_add (c->b, k, c->y0, c->rows, c->rgb + k * 3 * c->plane, c->plane);
  return 0;
}

/* Full resolution through the stack (any format). */
static int
build_full (const char *dir, char *const *names, size_t n, int width, int height,
            fct_input_color_t input, fct_pool_t *pool, fct_flat_t **flat, fct_err_t *err)
{
  fct_stack_t *st = NULL;
  fct_flat_builder_t *b = NULL;
  float *rgb = NULL;
  int rc = -1;
  if (fct_stack_open (dir, names, n, input, &st, err) != 0)
    return -1;
  if (fct_stack_width (st) != width || fct_stack_height (st) != height)
    {
      fct_err_set (err, FCT_EFORMAT,
                   "%s: flat-field image is %dx%d but the tile's photographs are %dx%d; use the "
                   "flat set of this camera set-up or --no-flat",
                   fct_stack_path (st, 0), fct_stack_width (st), fct_stack_height (st), width,
                   height);
      goto done;
    }
  if (fct_flat_builder_new (width, height, n, &b, err) != 0)
    goto done;
  /* Strips of 16 rows (a multiple of nothing in particular: the block sums
   * accept any row range). */
  int rows = 16 < height ? 16 : height;
  size_t plane = (size_t) rows * width;
  rgb = fct_alloc_array (n * 3, plane * sizeof (float), "flat-field strip", err);
  if (!rgb)
    goto done;
  for (int y0 = 0; y0 < height; y0 += rows)
    {
      int r = height - y0 < rows ? height - y0 : rows;
      /* A short last strip is written with stride r * width; the builder
       * is told that stride. */
      fct_stack_dest_t d = { .rgb = rgb };
      if (fct_stack_read (st, pool, y0, r, &d, err) != 0)
        goto done;
      add_ctx_t ac = { .b = b, .rgb = rgb, .y0 = y0, .rows = r, .plane = (size_t) r * width };
      if ((pool ? fct_pool_for (pool, n, 1, add_task, &ac, err) : add_task (&ac, 0, n, 0, err)) != 0)
        goto done;
    }
  if (fct_flat_builder_finish (&b, flat, err) != 0)
    goto done;
  rc = 0;
done:
  free (rgb);
  fct_flat_builder_destroy (&b);
  fct_stack_destroy (&st);
  return rc;
}

typedef struct {
  fct_flat_builder_t *b;
  const char *dir;
  char *const *names;
  int w, h, scale;
  bool linear; /* FCT_INPUT_LINEAR: codes / 255 as they are; else sRGB */
} red_ctx_t;

/* Flats [begin, end): decoded at 1/scale, linearised, added. */
static int
red_task (void *vctx, size_t begin, size_t end, int thread, fct_err_t *err)
{
  (void) thread;
  const red_ctx_t *c = vctx;
  int s = c->scale, sw = (c->w + s - 1) / s, sh = (c->h + s - 1) / s;
  /* The codes' linear values: the stack's own table (stack.c: sRGB for an
   * 8-bit file unless the input is declared linear). */
  float lut[256];
  for (int i = 0; i < 256; i++)
    lut[i] = c->linear ? (float) i / 255.0f : fct_srgb_to_linear (i / 255.f);
  const int rows = 16;
  float *strip = fct_alloc_array ((size_t) 3 * rows, (size_t) sw * sizeof (float),
                                  "flat-field reduced strip", err);
  if (!strip)
    return -1;
  int rc = 0;
  for (size_t k = begin; k < end && rc == 0; k++)
    {
      char path[FCT_PATH_MAX];
      unsigned char *img = NULL;
      int iw = 0, ih = 0;
      fct_image_info_t info;
      if (fct_path_join (path, sizeof path, c->dir, c->names[k], err) != 0
          || fct_image_read_jpeg_scaled (path, s, &img, &iw, &ih, &info, err) != 0)
        {
          rc = -1;
          break;
        }
      if (info.width != c->w || info.height != c->h)
        rc = fct_err_set (err, FCT_EFORMAT,
                          "%s: flat-field image is %dx%d but the tile's photographs are %dx%d; "
                          "use the flat set of this camera set-up or --no-flat",
                          path, info.width, info.height, c->w, c->h);
      else if (iw != sw || ih != sh)
        rc = fct_err_set (err, FCT_EINTERNAL, "%s: libjpeg decoded 1/%d as %dx%d, expected %dx%d",
                          path, s, iw, ih, sw, sh);
      for (int y0 = 0; rc == 0 && y0 < sh; y0 += rows)
        {
          int r = sh - y0 < rows ? sh - y0 : rows;
          size_t plane = (size_t) r * sw;
          const unsigned char *src = img + (size_t) y0 * sw * 3;
          for (size_t i = 0; i < plane; i++)
            {
              strip[i] = lut[src[i * 3]];
              strip[plane + i] = lut[src[i * 3 + 1]];
              strip[2 * plane + i] = lut[src[i * 3 + 2]];
            }
          fct_flat_builder_add_reduced (c->b, k, s, y0, r, strip, plane);
        }
      free (img);
    }
  free (strip);
  return rc;
}

int
fct_flat_jpeg_reduction (int width, int height)
{
  int f = grid_factor (width, height);
  for (int s = 8; s > 1; s /= 2)
    if (f >= 4 * s)
      return s;
  return 1;
}

/* The reduction to use: `reduce` if forced (checking the flats are JPEG
 * when it is > 1), else the JPEG reduction when every flat is a JPEG. */
static int
choose_reduction (const char *dir, char *const *names, size_t n, int width, int height,
                  int reduce, int *used, fct_err_t *err)
{
  if (reduce != 0 && reduce != 1 && reduce != 2 && reduce != 4 && reduce != 8)
    return fct_err_set (err, FCT_EINVAL, "flat-field: reduction 1/%d (use 0, 1, 2, 4 or 8)",
                        reduce);
  *used = 1;
  if (reduce == 1)
    return 0;
  int want = reduce ? reduce : fct_flat_jpeg_reduction (width, height);
  if (want == 1)
    return 0;
  for (size_t i = 0; i < n; i++)
    {
      char path[FCT_PATH_MAX];
      bool jpeg = false;
      if (fct_path_join (path, sizeof path, dir, names[i], err) != 0
          || fct_image_is_jpeg (path, &jpeg, err) != 0)
        return -1;
      if (!jpeg)
        {
          if (reduce)
            return fct_err_set (err, FCT_EINVAL,
                                "%s: not a JPEG; only JPEG flats can be read at 1/%d", path,
                                reduce);
          return 0;
        }
    }
  *used = want;
  return 0;
}

static int
build_reduced (const char *dir, char *const *names, size_t n, int width, int height,
               fct_input_color_t input, int scale, fct_pool_t *pool, fct_flat_t **flat,
               fct_err_t *err)
{
  if (n < 1 || n > FCT_STACK_MAX_IMAGES)
    return fct_err_set (err, FCT_ERANGE, "flat-field: %zu images (1..%d)", n,
                        FCT_STACK_MAX_IMAGES);
  fct_flat_builder_t *b = NULL;
  if (fct_flat_builder_new (width, height, n, &b, err) != 0)
    return -1;
  red_ctx_t rc = { .b = b, .dir = dir, .names = names, .w = width, .h = height, .scale = scale,
                   .linear = input == FCT_INPUT_LINEAR };
  if ((pool ? fct_pool_for (pool, n, 1, red_task, &rc, err) : red_task (&rc, 0, n, 0, err)) != 0)
    {
      fct_flat_builder_destroy (&b);
      return -1;
    }
  return fct_flat_builder_finish (&b, flat, err);
}

static int
build_with (const char *dir, char *const *names, size_t n, int width, int height,
            fct_input_color_t input, int scale, fct_pool_t *pool, fct_flat_t **flat,
            fct_err_t *err)
{
  if (scale == 1)
    return build_full (dir, names, n, width, height, input, pool, flat, err);
  if (build_reduced (dir, names, n, width, height, input, scale, pool, flat, err) != 0)
    return -1;
  (*flat)->reduce = scale;
  return 0;
}

int
fct_flat_build (const char *dir, char *const *names, size_t n, int width, int height,
                fct_input_color_t input, int reduce, fct_pool_t *pool, fct_flat_t **flat,
                int *used, fct_err_t *err)
{
  *flat = NULL;
  int s = 1;
  if (choose_reduction (dir, names, n, width, height, reduce, &s, err) != 0)
    return -1;
  if (used)
    *used = s;
  return build_with (dir, names, n, width, height, input, s, pool, flat, err);
}

int
fct_flat_load_or_build (const char *dir, char *const *names, size_t n, int width, int height,
                        fct_input_color_t input, const char *cache_path, fct_pool_t *pool,
                        const fct_log_t *log, fct_flat_t **flat, bool *from_cache,
                        fct_err_t *err)
{
  *flat = NULL;
  *from_cache = false;
  uint64_t key = 0;
  int s = 1;
  if (flat_key (dir, names, n, width, height, &key, err) != 0
      || choose_reduction (dir, names, n, width, height, 0, &s, err) != 0)
    return -1;
  key = fnv (key, &s, sizeof s);
  if (cache_path && cache_load (cache_path, key, width, height, n, s, flat) == 0)
    {
      (*flat)->reduce = s;
      *from_cache = true;
      return 0;
    }
  if (build_with (dir, names, n, width, height, input, s, pool, flat, err) != 0)
    return -1;
  fct_log (log, FCT_LOG_DEBUG, "flat-field model built from %zu flats read at 1/%d", n, s);
  if (cache_path)
    {
      fct_err_t ce;
      fct_err_clear (&ce);
      if (model_write (cache_path, key, *flat, s, &ce) != 0)
        fct_log (log, FCT_LOG_WARN, "flat-field cache not written (%s); the next tile decodes the flats again", ce.msg);
    }
  return 0;
}
