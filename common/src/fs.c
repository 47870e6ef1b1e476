/* fs.c: the few file-system operations Facture needs (facture/fs.h).
 *
 * Every error names the path and says what failed.  Paths are bounded by
 * FCT_PATH_MAX; anything longer is FCT_ERANGE, never truncated silently.
 * Directory listings are sorted bytewise (strcmp) so that the order of
 * tiles and images never depends on the file system.  Writes go through
 * "path.tmp", fsync, rename and an fsync of the directory, so a reader sees
 * either the old file or the whole new one, never a partial file.
 * fct_rm_rf walks with lstat and never follows symbolic links out of the
 * tree it was asked to remove.
 */
#include "facture/fs.h"

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <unistd.h>

#include "facture/alloc.h"

/* Listings are capped: a tile folder holds ~100 files, a capture a few
 * hundred tiles.  A million entries means something is wrong. */
#define LIST_MAX 1000000

bool
fct_is_dir (const char *path)
{
  struct stat st;
  return path && stat (path, &st) == 0 && S_ISDIR (st.st_mode);
}

bool
fct_is_file (const char *path)
{
  struct stat st;
  return path && stat (path, &st) == 0 && S_ISREG (st.st_mode);
}

int
fct_mkdir_p (const char *path, fct_err_t *err)
{
  if (!path || !*path)
    return fct_err_set (err, FCT_EINVAL, "mkdir: empty path");
  size_t len = strlen (path);
  if (len >= FCT_PATH_MAX)
    return fct_err_set (err, FCT_ERANGE, "%.64s...: path longer than %d bytes", path,
                        FCT_PATH_MAX - 1);
  char buf[FCT_PATH_MAX];
  memcpy (buf, path, len + 1);
  /* Create each prefix ending before a '/', then the whole path. */
  for (size_t i = 1; i <= len; i++)
    {
      if (buf[i] != '/' && buf[i] != '\0')
        continue;
      if (buf[i - 1] == '/')
        continue; /* doubled slash */
      char save = buf[i];
      buf[i] = '\0';
      if (mkdir (buf, 0777) != 0)
        {
          int e = errno;
          if (e != EEXIST)
            return fct_err_errno (err, e, "%s: cannot create directory", buf);
          if (!fct_is_dir (buf))
            return fct_err_set (err, FCT_EIO, "%s: exists and is not a directory", buf);
        }
      buf[i] = save;
    }
  return 0;
}

static int
rm_tree (char *path, size_t len, fct_err_t *err)
{
  struct stat st;
  if (lstat (path, &st) != 0)
    {
      if (errno == ENOENT)
        return 0;
      return fct_err_errno (err, errno, "%s: cannot stat", path);
    }
  if (S_ISDIR (st.st_mode))
    {
      DIR *d = opendir (path);
      if (!d)
        return fct_err_errno (err, errno, "%s: cannot open directory", path);
      struct dirent *de;
      int rc = 0;
      while (rc == 0 && (errno = 0, de = readdir (d)) != NULL)
        {
          if (!strcmp (de->d_name, ".") || !strcmp (de->d_name, ".."))
            continue;
          size_t nlen = strlen (de->d_name);
          if (len + 1 + nlen >= FCT_PATH_MAX)
            {
              rc = fct_err_set (err, FCT_ERANGE, "%s/%s: path too long to remove", path,
                                de->d_name);
              break;
            }
          path[len] = '/';
          memcpy (path + len + 1, de->d_name, nlen + 1);
          rc = rm_tree (path, len + 1 + nlen, err);
          path[len] = '\0';
        }
      closedir (d);
      if (rc != 0)
        return rc;
      if (rmdir (path) != 0)
        return fct_err_errno (err, errno, "%s: cannot remove directory", path);
      return 0;
    }
  if (unlink (path) != 0)
    return fct_err_errno (err, errno, "%s: cannot remove", path);
  return 0;
}

int
fct_rm_rf (const char *path, fct_err_t *err)
{
  if (!path || !*path)
    return fct_err_set (err, FCT_EINVAL, "rm -rf: refusing an empty path");
  size_t len = strlen (path);
  while (len > 1 && path[len - 1] == '/')
    len--;
  bool all_slash = true;
  for (size_t i = 0; i < len; i++)
    all_slash &= path[i] == '/';
  if (all_slash)
    return fct_err_set (err, FCT_EINVAL, "rm -rf: refusing to remove \"/\"");
  if (len >= FCT_PATH_MAX)
    return fct_err_set (err, FCT_ERANGE, "%.64s...: path too long to remove", path);
  char buf[FCT_PATH_MAX];
  memcpy (buf, path, len);
  buf[len] = '\0';
  return rm_tree (buf, len, err);
}

int
fct_path_join (char *out, size_t cap, const char *a, const char *b, fct_err_t *err)
{
  if (!out || cap == 0 || !a || !b)
    return fct_err_set (err, FCT_EINVAL, "path_join: NULL argument");
  size_t la = strlen (a), lb = strlen (b);
  while (la > 0 && a[la - 1] == '/' && !(la == 1))
    la--;
  while (lb > 0 && b[0] == '/')
    {
      b++;
      lb--;
    }
  bool sep = la > 0 && lb > 0 && a[la - 1] != '/';
  size_t total = la + (sep ? 1 : 0) + lb;
  if (total + 1 > cap)
    return fct_err_set (err, FCT_ERANGE, "%s/%s: joined path longer than %zu bytes", a, b, cap - 1);
  memmove (out, a, la);
  if (sep)
    out[la] = '/';
  memmove (out + la + (sep ? 1 : 0), b, lb);
  out[total] = '\0';
  return 0;
}

int
fct_path_dirname (char *out, size_t cap, const char *path, fct_err_t *err)
{
  if (!out || cap == 0 || !path)
    return fct_err_set (err, FCT_EINVAL, "path_dirname: NULL argument");
  size_t len = strlen (path);
  while (len > 1 && path[len - 1] == '/')
    len--; /* "a/b/" -> "a/b" */
  size_t cut = len;
  while (cut > 0 && path[cut - 1] != '/')
    cut--;
  const char *res;
  size_t rlen;
  if (cut == 0)
    {
      res = ".";
      rlen = 1;
    }
  else
    {
      while (cut > 1 && path[cut - 1] == '/')
        cut--; /* "a//b" -> "a", "/b" -> "/" */
      res = path;
      rlen = cut;
    }
  if (rlen + 1 > cap)
    return fct_err_set (err, FCT_ERANGE, "%s: parent path longer than %zu bytes", path, cap - 1);
  memmove (out, res, rlen);
  out[rlen] = '\0';
  return 0;
}

void
fct_strv_free (char ***v_p, size_t count)
{
  if (!v_p || !*v_p)
    return;
  for (size_t i = 0; i < count; i++)
    free ((*v_p)[i]);
  free (*v_p);
  *v_p = NULL;
}

static int
cmp_str (const void *a, const void *b)
{
  return strcmp (*(char *const *)a, *(char *const *)b);
}

const char *
fct_path_ext (const char *path)
{
  const char *slash = strrchr (path, '/');
  const char *base = slash ? slash + 1 : path;
  const char *dot = strrchr (base, '.');
  return dot && dot != base ? dot + 1 : "";
}

bool
fct_path_ext_in (const char *path, const char *const *exts)
{
  const char *e = fct_path_ext (path);
  for (size_t i = 0; *e && exts[i]; i++)
    if (strcasecmp (e, exts[i]) == 0)
      return true;
  return false;
}

/* want_dirs: list subdirectories, else regular files filtered by exts. */
static int
list (const char *dir, bool want_dirs, const char *const *exts, char ***names, size_t *count,
      fct_err_t *err)
{
  if (!dir || !names || !count)
    return fct_err_set (err, FCT_EINVAL, "list: NULL argument");
  *names = NULL;
  *count = 0;
  DIR *d = opendir (dir);
  if (!d)
    return fct_err_errno (err, errno, "%s: cannot open directory", dir);
  char **v = NULL;
  size_t n = 0, cap = 0;
  int rc = 0;
  struct dirent *de;
  while ((errno = 0, de = readdir (d)) != NULL)
    {
      const char *nm = de->d_name;
      if (nm[0] == '.')
        continue; /* hidden, "." and ".." */
      char full[FCT_PATH_MAX];
      if (fct_path_join (full, sizeof full, dir, nm, err) != 0)
        {
          rc = -1;
          break;
        }
      bool keep = want_dirs ? fct_is_dir (full) : (fct_is_file (full) && (!exts || fct_path_ext_in (nm, exts)));
      if (!keep)
        continue;
      if (n == cap)
        {
          if (cap >= LIST_MAX)
            {
              rc = fct_err_set (err, FCT_ERANGE, "%s: more than %d entries", dir, LIST_MAX);
              break;
            }
          size_t ncap = cap ? cap * 2 : 32;
          char **nv = realloc (v, ncap * sizeof *nv);
          if (!nv)
            {
              rc = fct_err_set (err, FCT_ENOMEM, "%s: out of memory listing", dir);
              break;
            }
          v = nv;
          cap = ncap;
        }
      v[n] = strdup (nm);
      if (!v[n])
        {
          rc = fct_err_set (err, FCT_ENOMEM, "%s: out of memory listing", dir);
          break;
        }
      n++;
    }
  if (rc == 0 && errno != 0)
    rc = fct_err_errno (err, errno, "%s: cannot read directory", dir);
  closedir (d);
  if (rc != 0)
    {
      fct_strv_free (&v, n);
      return -1;
    }
  if (n > 1)
    qsort (v, n, sizeof *v, cmp_str);
  *names = v;
  *count = n;
  return 0;
}

int
fct_list_files (const char *dir, const char *const *exts, char ***names, size_t *count,
                fct_err_t *err)
{
  return list (dir, false, exts, names, count, err);
}

int
fct_list_dirs (const char *dir, char ***names, size_t *count, fct_err_t *err)
{
  return list (dir, true, NULL, names, count, err);
}

int
fct_read_file (const char *path, size_t max, char **data, size_t *len, fct_err_t *err)
{
  if (!path || !data)
    return fct_err_set (err, FCT_EINVAL, "read_file: NULL argument");
  *data = NULL;
  if (len)
    *len = 0;
  int fd = open (path, O_RDONLY | O_CLOEXEC);
  if (fd < 0)
    return fct_err_errno (err, errno, "%s: cannot open", path);
  struct stat st;
  if (fstat (fd, &st) != 0)
    {
      int e = errno;
      close (fd);
      return fct_err_errno (err, e, "%s: cannot stat", path);
    }
  if (S_ISDIR (st.st_mode))
    {
      close (fd);
      return fct_err_set (err, FCT_EINVAL, "%s: is a directory, expected a file", path);
    }
  if (max == SIZE_MAX)
    max = SIZE_MAX - 1;
  /* Read in chunks up to max + 1 so a file that grows or reports no size
   * (a pipe) is still bounded. */
  size_t cap = S_ISREG (st.st_mode) && (uintmax_t)st.st_size <= max ? (size_t)st.st_size + 1 : 4096;
  if (cap > max + 1)
    cap = max + 1;
  char *buf = malloc (cap + 1);
  if (!buf)
    {
      close (fd);
      return fct_err_set (err, FCT_ENOMEM, "%s: cannot allocate %zu bytes to read it", path,
                          cap + 1);
    }
  size_t n = 0;
  for (;;)
    {
      if (n == cap)
        {
          if (cap > max)
            break;
          size_t ncap = cap > (max + 1) / 2 ? max + 1 : cap * 2;
          char *nb = realloc (buf, ncap + 1);
          if (!nb)
            {
              free (buf);
              close (fd);
              return fct_err_set (err, FCT_ENOMEM, "%s: cannot allocate %zu bytes to read it", path,
                                  ncap + 1);
            }
          buf = nb;
          cap = ncap;
        }
      ssize_t r = read (fd, buf + n, cap - n);
      if (r < 0)
        {
          if (errno == EINTR)
            continue;
          int e = errno;
          free (buf);
          close (fd);
          return fct_err_errno (err, e, "%s: read failed", path);
        }
      if (r == 0)
        break;
      n += (size_t)r;
    }
  close (fd);
  if (n > max)
    {
      free (buf);
      return fct_err_set (err, FCT_ERANGE, "%s: larger than the limit of %zu bytes", path, max);
    }
  buf[n] = '\0';
  *data = buf;
  if (len)
    *len = n;
  return 0;
}

int
fct_fsync_path (const char *path, bool dir)
{
  int fd = open (path, O_RDONLY | O_CLOEXEC | (dir ? O_DIRECTORY : 0));
  if (fd < 0)
    return -1;
  int rc = fsync (fd);
  int e = errno;
  close (fd);
  errno = e;
  return rc;
}

void
fct_fsync_parent (const char *path)
{
  char dir[FCT_PATH_MAX];
  if (fct_path_dirname (dir, sizeof dir, path, NULL) == 0)
    (void)fct_fsync_path (dir, true); /* best effort: some file systems refuse */
}

int
fct_write_file (const char *path, const void *data, size_t len, fct_err_t *err)
{
  if (!path || (!data && len))
    return fct_err_set (err, FCT_EINVAL, "write_file: NULL argument");
  char tmp[FCT_PATH_MAX];
  int n = snprintf (tmp, sizeof tmp, "%s.tmp", path);
  if (n < 0 || (size_t)n >= sizeof tmp)
    return fct_err_set (err, FCT_ERANGE, "%.64s...: path too long", path);
  int fd = open (tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0666);
  if (fd < 0)
    return fct_err_errno (err, errno, "%s: cannot create", tmp);
  const char *p = data;
  size_t left = len;
  while (left > 0)
    {
      ssize_t w = write (fd, p, left);
      if (w < 0)
        {
          if (errno == EINTR)
            continue;
          int e = errno;
          close (fd);
          unlink (tmp);
          return fct_err_errno (err, e, "%s: write failed", tmp);
        }
      p += w;
      left -= (size_t)w;
    }
  if (fsync (fd) != 0)
    {
      int e = errno;
      close (fd);
      unlink (tmp);
      return fct_err_errno (err, e, "%s: fsync failed", tmp);
    }
  if (close (fd) != 0)
    {
      int e = errno;
      unlink (tmp);
      return fct_err_errno (err, e, "%s: close failed", tmp);
    }
  if (rename (tmp, path) != 0)
    {
      int e = errno;
      unlink (tmp);
      return fct_err_errno (err, e, "%s: cannot rename %s into place", path, tmp);
    }
  fct_fsync_parent (path);
  return 0;
}

int
fct_write_full (int fd, const void *p, size_t n, long long off, size_t piece, const char *what,
                fct_err_t *err)
{
  const unsigned char *b = p;
  size_t done = 0;
  while (done < n)
    {
      size_t len = n - done;
      if (piece > 0 && len > piece)
        len = piece;
      ssize_t w = off < 0 ? write (fd, b + done, len)
                          : pwrite (fd, b + done, len, (off_t)(off + (long long)done));
      if (w < 0 && errno == EINTR)
        continue;
      if (w <= 0)
        return fct_err_errno (err, w < 0 ? errno : ENOSPC, "%s: write failed", what);
      done += (size_t)w;
    }
  return 0;
}
