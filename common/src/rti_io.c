/* rti_io.c: byte sources and tmp-then-rename sinks for the RTI formats
 * (see rti_io.h).  Reads are exact-length: a short read is the caller's
 * "truncated file" error, with the offset where the data ran out. */
#define _GNU_SOURCE /* sync_file_range */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "rti_io.h"

int
fct_rtiio_in_file (fct_rtiio_in_t *in, const char *path, fct_err_t *err)
{
  memset (in, 0, sizeof *in);
  in->what = path;
  in->f = fopen (path, "rb");
  if (!in->f)
    return fct_err_errno (err, errno, "%s: cannot open", path);
  struct stat st;
  if (fstat (fileno (in->f), &st) < 0 || !S_ISREG (st.st_mode))
    {
      fclose (in->f);
      in->f = NULL;
      return fct_err_set (err, FCT_EIO, "%s: not a regular file", path);
    }
  in->len = (size_t)st.st_size;
  return 0;
}

void
fct_rtiio_in_mem (fct_rtiio_in_t *in, const void *data, size_t len, const char *what)
{
  memset (in, 0, sizeof *in);
  in->mem = data;
  in->len = len;
  in->what = what;
}

void
fct_rtiio_in_close (fct_rtiio_in_t *in)
{
  if (in->f)
    fclose (in->f);
  in->f = NULL;
}

size_t
fct_rtiio_in_left (const fct_rtiio_in_t *in)
{
  return in->pos <= in->len ? in->len - in->pos : 0;
}

int
fct_rtiio_in_read (fct_rtiio_in_t *in, void *buf, size_t n, fct_err_t *err)
{
  if (n > fct_rtiio_in_left (in))
    return fct_err_set (err, FCT_EFORMAT,
                        "%s: truncated: %zu bytes needed at offset %zu but the file has %zu; "
                        "re-copy or re-export the file",
                        in->what, n, in->pos, in->len);
  if (in->mem)
    memcpy (buf, in->mem + in->pos, n);
  else if (fread (buf, 1, n, in->f) != n)
    return fct_err_set (err, FCT_EIO, "%s: read failed at offset %zu", in->what, in->pos);
  in->pos += n;
  return 0;
}

int
fct_rtiio_in_line (fct_rtiio_in_t *in, char *line, size_t cap, fct_err_t *err)
{
  size_t n = 0, start = in->pos;
  for (;;)
    {
      uint8_t ch;
      if (fct_rtiio_in_left (in) == 0)
        return fct_err_set (err, FCT_EFORMAT,
                            "%s: the header ends early (offset %zu); the file "
                            "is truncated or not in this format",
                            in->what, start);
      if (fct_rtiio_in_read (in, &ch, 1, err) < 0)
        return -1;
      if (ch == '\n')
        break;
      if (ch == 0)
        return fct_err_set (err, FCT_EFORMAT,
                            "%s: binary data in the header at offset %zu; "
                            "not a file of this format",
                            in->what, in->pos - 1);
      if (n + 1 >= cap)
        return fct_err_set (err, FCT_EFORMAT,
                            "%s: header line at offset %zu is longer than %zu "
                            "bytes; not a file of this format",
                            in->what, start, cap - 1);
      line[n++] = (char)ch;
    }
  if (n > 0 && line[n - 1] == '\r')
    n--;
  line[n] = 0;
  return 0;
}

int
fct_rtiio_out_open (fct_rtiio_out_t *out, const char *path, fct_err_t *err)
{
  memset (out, 0, sizeof *out);
  size_t n = strlen (path);
  if (n == 0 || n >= sizeof out->path)
    return fct_err_set (err, FCT_EINVAL, "output path of %zu bytes is empty or too long", n);
  memcpy (out->path, path, n + 1);
  snprintf (out->tmp, sizeof out->tmp, "%s.tmp", path);
  out->f = fopen (out->tmp, "wb");
  if (!out->f)
    return fct_err_errno (err, errno, "%s: cannot create", out->tmp);
  return 0;
}

int
fct_rtiio_out_write (fct_rtiio_out_t *out, long long off, const void *buf, size_t n, fct_err_t *err)
{
  if (!out->f)
    return fct_err_set (err, FCT_EINTERNAL, "%s: write after close", out->path);
  if (off >= 0 && fseeko (out->f, (off_t)off, SEEK_SET) < 0)
    return fct_err_errno (err, errno, "%s: seek to %lld failed", out->tmp, off);
  if (off < 0 && fseeko (out->f, 0, SEEK_END) < 0)
    return fct_err_errno (err, errno, "%s: seek to end failed", out->tmp);
  /* In pieces of at most FCT_RTIIO_PIECE bytes: the page cache's folio for
   * a fresh range follows the size of the write that creates it, and on
   * this VM the large (2 MB) folios of multi-megabyte writes cost ten
   * times more to allocate than small ones (600 MB into ext4: 1.17 s of
   * CPU in 2 MB writes, 0.09-0.12 s in 64-256 KB ones, 0.50 s in 4 KB
   * ones; docs/rti.md) */
  const char *p = buf;
  for (size_t done = 0; done < n;)
    {
      size_t k = n - done < FCT_RTIIO_PIECE ? n - done : FCT_RTIIO_PIECE;
      if (fwrite (p + done, 1, k, out->f) != k)
        return fct_err_errno (err, errno, "%s: write failed (disk full?)", out->tmp);
      done += k;
    }
  out->unsynced += n;
#ifdef SYNC_FILE_RANGE_WRITE
  if (out->unsynced >= ((size_t)32 << 20))
    {
      /* start writing back (does not wait for it): a hint, errors show at close */
      if (fflush (out->f) != 0)
        return fct_err_errno (err, errno, "%s: write failed (disk full?)", out->tmp);
      (void)sync_file_range (fileno (out->f), 0, 0, SYNC_FILE_RANGE_WRITE);
      out->unsynced = 0;
    }
#endif
  return 0;
}

int
fct_rtiio_out_close (fct_rtiio_out_t *out, fct_err_t *err)
{
  if (!out->f)
    return fct_err_set (err, FCT_EINTERNAL, "%s: closed twice", out->path);
  int bad = fflush (out->f) != 0 || fsync (fileno (out->f)) != 0;
  int e = errno;
  if (fclose (out->f) != 0)
    bad = 1, e = errno;
  out->f = NULL;
  if (bad)
    {
      unlink (out->tmp);
      return fct_err_errno (err, e, "%s: write failed (disk full?)", out->tmp);
    }
  if (rename (out->tmp, out->path) < 0)
    {
      e = errno;
      unlink (out->tmp);
      return fct_err_errno (err, e, "%s: cannot rename into place", out->path);
    }
  out->tmp[0] = 0;
  return 0;
}

void
fct_rtiio_out_abandon (fct_rtiio_out_t *out)
{
  if (out->f)
    fclose (out->f);
  out->f = NULL;
  if (out->tmp[0])
    unlink (out->tmp);
  out->tmp[0] = 0;
}
