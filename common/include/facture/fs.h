/* fs.h: the few file-system operations Facture needs, with errors that name
 * the path. */
#ifndef FACTURE_FS_H
#define FACTURE_FS_H

#include <stdbool.h>
#include <stddef.h>

#include "facture/err.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_PATH_MAX 4096

  /* mkdir -p. */
  int fct_mkdir_p (const char *path, fct_err_t *err);

  /* rm -rf of a directory tree Facture made (refuses "/" and ""). */
  int fct_rm_rf (const char *path, fct_err_t *err);

  bool fct_is_dir (const char *path);
  bool fct_is_file (const char *path);

  /* out = a + "/" + b (no doubled slash); FCT_ERANGE if it does not fit. */
  int fct_path_join (char *out, size_t cap, const char *a, const char *b, fct_err_t *err);

  /* The parent directory of path into out ("a/b/c" -> "a/b", "c" -> "."). */
  int fct_path_dirname (char *out, size_t cap, const char *path, fct_err_t *err);

  /* Regular files in dir whose extension (case-insensitive, without the dot)
   * is in the NULL-terminated list exts (NULL: all files), sorted by name
   * (bytewise).  Hidden files are skipped.  Caller owns *names and each
   * string; free with fct_strv_free. */
  int fct_list_files (const char *dir, const char *const *exts, char ***names, size_t *count,
                      fct_err_t *err);

  /* Subdirectories of dir, sorted by name.  Same ownership. */
  int fct_list_dirs (const char *dir, char ***names, size_t *count, fct_err_t *err);

  void fct_strv_free (char ***v_p, size_t count);

  /* Reads a whole file (at most max bytes; FCT_ERANGE beyond) into a
   * NUL-terminated buffer.  Caller owns *data; free with free(). */
  int fct_read_file (const char *path, size_t max, char **data, size_t *len, fct_err_t *err);

  /* Writes len bytes to path through "path.tmp" + fsync + rename. */
  int fct_write_file (const char *path, const void *data, size_t len, fct_err_t *err);

  /* The extension of path's last component: what follows its last '.',
   * or "" when it has none (or only a leading one, as in ".hidden").
   * Borrowed from path. */
  const char *fct_path_ext (const char *path);
  /* Whether that extension is one of exts (NULL-terminated; case is
   * ignored). */
  bool fct_path_ext_in (const char *path, const char *const *exts);

  /* fsync of a file, or (dir true) of a folder, by its path: 0, or -1
   * with errno set; callers decide whether that is an error. */
  int fct_fsync_path (const char *path, bool dir);

  /* Best-effort fsync of the folder that holds path (after a rename into
   * it; some file systems refuse a folder's fsync). */
  void fct_fsync_parent (const char *path);

  /* Writes all n bytes of p to fd: at offset off (pwrite), or at the file
   * position when off < 0; in calls of at most piece bytes (0: no limit),
   * going on after short writes and EINTR.  A call that writes nothing is
   * ENOSPC.  The message names `what` (the file). */
  int fct_write_full (int fd, const void *p, size_t n, long long off, size_t piece,
                      const char *what, fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
