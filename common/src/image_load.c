/* image_load.c: the image front end (facture/image.h): offers each open
 * to Facture's own backend first (image_native.c: JPEG reading, PNG and
 * uncompressed EXR writing) and otherwise to the OpenImageIO adapter,
 * which it loads on first use; every later call on a handle goes to the
 * backend that opened it.
 *
 * Why.  Debian's libOpenImageIO pulls in about 260 shared libraries
 * (OpenVDB, FFmpeg, OpenCV, ...) whose loading, relocation and static
 * constructors cost 0.4-0.7 s of CPU before main in every process that
 * links it.  Most processes never touch an image: `facture --version`,
 * `facture status`, the coordinator, a worker that has not yet been given a
 * tile, every farm test that spawns them.  So the adapter (image_oiio.cpp)
 * is built as a module, libfct_image_oiio.so, and only a process that reads
 * or writes an image pays for it, once, on its first image call.
 * docs/dependencies.md has the measured figures.
 *
 * Where the module is looked for, in order:
 *   1. $FCT_IMAGE_MODULE if set and not empty (and then nowhere else): a
 *      path to the module file, for tests and unusual installs;
 *   2. <dir of /proc/self/exe>/../lib/facture/libfct_image_oiio.so: the
 *      build tree (build/bin next to build/lib/facture) and any install
 *      that keeps bin/ and lib/facture/ under one prefix;
 *   3. FCT_IMAGE_MODULE_INSTALLED, the install path compiled in by CMake.
 * A module that cannot be found, loaded or recognised gives an fct_err_t
 * that names the path(s) and says what to do, on every call that needed it
 * (the first failure is kept and reported again: the process does not try
 * again on each call, and no call proceeds with half a module).
 *
 * State.  The only process-wide state is the result of the one load:
 * `loaded` (the module's constant table) or `load_err`, written once inside
 * pthread_once and read-only afterwards, so it is safe from any thread.
 * A module that passes the checks is never unloaded (no dlclose): readers,
 * writers and OpenImageIO's own globals live in it until exit; one that
 * fails them is closed again, so a foreign library does not stay mapped.
 *
 * fct_image_preload runs the same load at a time of the caller's choosing
 * (the worker starts it in a thread while a job's inputs are fetched).
 *
 * fct_image_alloc and fct_image_free are in image_buf.c: no module needed;
 * nor do the reduced JPEG reads of image_jpeg.c, which use libjpeg.
 * fct_image_reader_destroy, fct_image_writer_destroy on NULL handles return
 * at once, so the cleanup path of a process that never opened an image does
 * not load the module either.
 *
 * Cost per call once loaded: one pthread_once fast path (an acquire load)
 * and one indirect call, nothing beside a strip decode.
 */
#include <dlfcn.h>
#include <limits.h>
#include <stdbool.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "facture/err.h"
#include "facture/image.h"
#include "image_module.h"
#include "image_native.h"

#ifndef FCT_IMAGE_MODULE_INSTALLED
#error "FCT_IMAGE_MODULE_INSTALLED (the installed module path) must be set by the build"
#endif

static pthread_once_t load_once = PTHREAD_ONCE_INIT;
static const fct_image_ops_t *loaded; /* written once in load () */
static fct_err_t load_err;            /* written once in load () when it fails */

/* "<dir of the running binary>/../lib/facture/<module>" into out;
 * false if /proc/self/exe cannot be read or the path does not fit. */
static bool
beside_exe (char *out, size_t cap)
{
  char exe[PATH_MAX];
  ssize_t n = readlink ("/proc/self/exe", exe, sizeof exe - 1);
  if (n <= 0 || (size_t)n >= sizeof exe - 1)
    return false;
  exe[n] = '\0';
  char *slash = strrchr (exe, '/');
  if (!slash)
    return false;
  *slash = '\0';
  int w = snprintf (out, cap, "%s/../lib/facture/%s", exe, FCT_IMAGE_MODULE_FILE);
  return w > 0 && (size_t)w < cap;
}

/* Opens `path` and checks that it is an image module of this build. */
static const fct_image_ops_t *
open_module (const char *path, fct_err_t *err)
{
  /* Kept open for the life of the process when it passes the checks below
   * (never dlclosed), closed again when it does not. */
  void *h = dlopen (path, RTLD_NOW | RTLD_LOCAL);
  if (!h)
    {
      const char *why = dlerror ();
      fct_err_set (err, FCT_EIO,
                   "image module %s: cannot be loaded (%s); reinstall Facture, or rebuild the "
                   "target fct_image_oiio, or set FCT_IMAGE_MODULE to a working copy",
                   path, why ? why : "unknown dlopen error");
      return NULL;
    }
  const fct_image_ops_t *(*entry) (void);
  /* POSIX's way from dlsym's void * to a function pointer. */
  *(void **)&entry = dlsym (h, FCT_IMAGE_MODULE_ENTRY);
  if (!entry)
    {
      fct_err_set (err, FCT_EFORMAT,
                   "image module %s: not a Facture image module (no %s); point FCT_IMAGE_MODULE at "
                   "lib/facture/%s",
                   path, FCT_IMAGE_MODULE_ENTRY, FCT_IMAGE_MODULE_FILE);
      dlclose (h);
      return NULL;
    }
  const fct_image_ops_t *ops = entry ();
  if (!ops || ops->abi != FCT_IMAGE_MODULE_ABI || ops->size != sizeof (fct_image_ops_t))
    {
      fct_err_set (err, FCT_EFORMAT,
                   "image module %s: from another build of Facture (interface %d/%zu bytes, this "
                   "binary expects %d/%zu); install the module built with this binary",
                   path, ops ? ops->abi : -1, ops ? ops->size : (size_t)0, FCT_IMAGE_MODULE_ABI,
                   sizeof (fct_image_ops_t));
      dlclose (h);
      return NULL;
    }
  return ops;
}

static void
load (void)
{
  fct_err_clear (&load_err);
  const char *env = getenv ("FCT_IMAGE_MODULE");
  if (env && *env)
    {
      if (access (env, F_OK) != 0)
        {
          fct_err_set (&load_err, FCT_ENOENT,
                       "image module %s (from FCT_IMAGE_MODULE): no such file; set "
                       "FCT_IMAGE_MODULE to the path of %s, or unset it",
                       env, FCT_IMAGE_MODULE_FILE);
          return;
        }
      loaded = open_module (env, &load_err);
      return;
    }
  char near[PATH_MAX + 64];
  bool have_near = beside_exe (near, sizeof near);
  if (have_near && access (near, F_OK) == 0)
    {
      loaded = open_module (near, &load_err);
      return;
    }
  if (access (FCT_IMAGE_MODULE_INSTALLED, F_OK) == 0)
    {
      loaded = open_module (FCT_IMAGE_MODULE_INSTALLED, &load_err);
      return;
    }
  fct_err_set (&load_err, FCT_ENOENT,
               "image module %s not found (looked for %s and %s); build the target "
               "fct_image_oiio, install Facture, or set FCT_IMAGE_MODULE to the module's path",
               FCT_IMAGE_MODULE_FILE, have_near ? near : "<dir of this binary>/../lib/facture",
               FCT_IMAGE_MODULE_INSTALLED);
}

/* The module's table, loading it on the first call; NULL with the load's
 * message in err if it could not be loaded. */
static const fct_image_ops_t *
module (fct_err_t *err)
{
  pthread_once (&load_once, load);
  if (!loaded)
    fct_err_set (err, load_err.code, "%s", load_err.msg);
  return loaded;
}

int
fct_image_preload (fct_err_t *err)
{
  return module (err) ? 0 : -1;
}

/* The front end's handles: the backend that opened the file (image_native.c
 * or the module) and that backend's own handle, whose struct only the
 * backend knows (it travels as the image.h pointer type, cast back by the
 * backend). */
struct fct_image_reader
{
  const fct_image_ops_t *ops;
  void *h;
};

struct fct_image_writer
{
  const fct_image_ops_t *ops;
  void *h;
};

#define BACKEND_READER(r) ((fct_image_reader_t *)(r)->h)
#define BACKEND_WRITER(w) ((fct_image_writer_t *)(w)->h)

int
fct_image_reader_open (const char *path, fct_image_reader_t **reader, fct_err_t *err)
{
  if (reader)
    *reader = NULL;
  if (!path || !reader)
    return fct_err_set (err, FCT_EINVAL, "image_reader_open: NULL argument");
  fct_image_reader_t *r = calloc (1, sizeof *r);
  if (!r)
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory opening the image", path);
  const fct_image_ops_t *ops = fct_image_native_ops ();
  fct_image_reader_t *h = NULL;
  int rc = ops->reader_open (path, &h, err);
  if (rc == FCT_NATIVE_NOT_MINE)
    rc = (ops = module (err)) ? ops->reader_open (path, &h, err) : -1;
  if (rc != 0)
    {
      free (r);
      return -1;
    }
  r->ops = ops;
  r->h = h;
  *reader = r;
  return 0;
}

const fct_image_info_t *
fct_image_reader_info (const fct_image_reader_t *reader)
{
  return reader ? reader->ops->reader_info (BACKEND_READER (reader)) : NULL;
}

int
fct_image_reader_read_rows (fct_image_reader_t *reader, int y0, int y1, int channels, float *out,
                            fct_err_t *err)
{
  if (!reader)
    return fct_err_set (err, FCT_EINVAL, "image_reader_read_rows: NULL argument");
  return reader->ops->reader_read_rows (BACKEND_READER (reader), y0, y1, channels, out, err);
}

int
fct_image_reader_read_rows_u8 (fct_image_reader_t *reader, int y0, int y1, int channels,
                               unsigned char *out, fct_err_t *err)
{
  if (!reader)
    return fct_err_set (err, FCT_EINVAL, "image_reader_read_rows_u8: NULL argument");
  return reader->ops->reader_read_rows_u8 (BACKEND_READER (reader), y0, y1, channels, out, err);
}

void
fct_image_reader_destroy (fct_image_reader_t **reader_p)
{
  if (!reader_p || !*reader_p)
    return;
  fct_image_reader_t *r = *reader_p;
  fct_image_reader_t *h = BACKEND_READER (r);
  r->ops->reader_destroy (&h);
  free (r);
  *reader_p = NULL;
}

int
fct_image_read (const char *path, int channels, fct_image_t *img, fct_err_t *err)
{
  if (!img)
    return fct_err_set (err, FCT_EINVAL, "image_read: NULL image");
  *img = (fct_image_t){ 0 };
  fct_image_reader_t *r = NULL;
  if (fct_image_reader_open (path, &r, err) != 0)
    return -1;
  const fct_image_info_t *info = fct_image_reader_info (r);
  int want = channels > 0 ? channels : info->channels;
  fct_image_t tmp;
  if (fct_image_alloc (&tmp, info->width, info->height, want, err) != 0)
    {
      fct_err_prefix (err, "%s", path);
      fct_image_reader_destroy (&r);
      return -1;
    }
  int rc = fct_image_reader_read_rows (r, 0, info->height, want, tmp.data, err);
  fct_image_reader_destroy (&r);
  if (rc != 0)
    {
      fct_image_free (&tmp);
      return -1;
    }
  *img = tmp;
  return 0;
}

int
fct_image_writer_open_tiled (const char *path, int width, int height, int channels,
                             const fct_image_write_opts_t *opts, int tile,
                             fct_image_writer_t **writer, fct_err_t *err)
{
  if (writer)
    *writer = NULL;
  if (!path || !writer)
    return fct_err_set (err, FCT_EINVAL, "image_writer_open: NULL argument");
  fct_image_writer_t *w = calloc (1, sizeof *w);
  if (!w)
    return fct_err_set (err, FCT_ENOMEM, "%s: out of memory opening the image", path);
  const fct_image_ops_t *ops = fct_image_native_ops ();
  fct_image_writer_t *h = NULL;
  int rc = ops->writer_open_tiled (path, width, height, channels, opts, tile, &h, err);
  if (rc == FCT_NATIVE_NOT_MINE)
    rc = (ops = module (err))
             ? ops->writer_open_tiled (path, width, height, channels, opts, tile, &h, err)
             : -1;
  if (rc != 0)
    {
      free (w);
      return -1;
    }
  w->ops = ops;
  w->h = h;
  *writer = w;
  return 0;
}

int
fct_image_writer_open (const char *path, int width, int height, int channels,
                       const fct_image_write_opts_t *opts, fct_image_writer_t **writer,
                       fct_err_t *err)
{
  return fct_image_writer_open_tiled (path, width, height, channels, opts, 0, writer, err);
}

int
fct_image_writer_set_srgb (fct_image_writer_t *writer, fct_err_t *err)
{
  if (!writer)
    return fct_err_set (err, FCT_EINVAL, "image_writer_set_srgb: NULL writer");
  return writer->ops->writer_set_srgb (BACKEND_WRITER (writer), err);
}

int
fct_image_writer_set_scratch (fct_image_writer_t *writer, fct_err_t *err)
{
  if (!writer)
    return fct_err_set (err, FCT_EINVAL, "image_writer_set_scratch: NULL writer");
  return writer->ops->writer_set_scratch (BACKEND_WRITER (writer), err);
}

int
fct_image_writer_write_rows (fct_image_writer_t *writer, int y0, int y1, const float *rows,
                             fct_err_t *err)
{
  if (!writer)
    return fct_err_set (err, FCT_EINVAL, "image_writer_write_rows: NULL argument");
  return writer->ops->writer_write_rows (BACKEND_WRITER (writer), y0, y1, rows, err);
}

int
fct_image_writer_close (fct_image_writer_t **writer_p, fct_err_t *err)
{
  if (!writer_p || !*writer_p)
    return fct_err_set (err, FCT_EINVAL, "image_writer_close: NULL writer");
  fct_image_writer_t *w = *writer_p;
  fct_image_writer_t *h = BACKEND_WRITER (w);
  int rc = w->ops->writer_close (&h, err); /* frees h whatever happens */
  free (w);
  *writer_p = NULL;
  return rc;
}

void
fct_image_writer_destroy (fct_image_writer_t **writer_p)
{
  if (!writer_p || !*writer_p)
    return;
  fct_image_writer_t *w = *writer_p;
  fct_image_writer_t *h = BACKEND_WRITER (w);
  w->ops->writer_destroy (&h);
  free (w);
  *writer_p = NULL;
}

int
fct_image_write (const char *path, const fct_image_t *img, const fct_image_write_opts_t *opts,
                 fct_err_t *err)
{
  if (!path || !img || !img->data)
    return fct_err_set (err, FCT_EINVAL, "image_write: NULL argument");
  fct_image_writer_t *w = NULL;
  if (fct_image_writer_open (path, img->width, img->height, img->channels, opts, &w, err) != 0)
    return -1;
  if (fct_image_writer_write_rows (w, 0, img->height, img->data, err) != 0)
    {
      fct_image_writer_destroy (&w);
      return -1;
    }
  return fct_image_writer_close (&w, err);
}
