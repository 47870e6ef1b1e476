/* Unit tests of facture/fs.h, in a fresh directory under $TMPDIR. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "check.h"
#include "facture/fs.h"

static void
touch (const char *dir, const char *name, const char *text)
{
  char p[FCT_PATH_MAX];
  snprintf (p, sizeof p, "%s/%s", dir, name);
  FILE *f = fopen (p, "w");
  REQUIRE (f);
  fputs (text, f);
  fclose (f);
}

int
main (void)
{
  fct_err_t err;
  char out[64];

  /* path_join */
  fct_err_clear (&err);
  CHECK (fct_path_join (out, sizeof out, "a/b", "c", &err) == 0 && !strcmp (out, "a/b/c"));
  CHECK (fct_path_join (out, sizeof out, "a/b/", "c", &err) == 0 && !strcmp (out, "a/b/c"));
  CHECK (fct_path_join (out, sizeof out, "a/b//", "/c", &err) == 0 && !strcmp (out, "a/b/c"));
  CHECK (fct_path_join (out, sizeof out, "/", "c", &err) == 0 && !strcmp (out, "/c"));
  CHECK (fct_path_join (out, sizeof out, "", "c", &err) == 0 && !strcmp (out, "c"));
  CHECK (fct_path_join (out, sizeof out, "a", "", &err) == 0 && !strcmp (out, "a"));
  CHECK (err.code == FCT_OK);
  char tiny[7]; /* "abc/de" + NUL fits exactly */
  CHECK (fct_path_join (tiny, sizeof tiny, "abc", "de", &err) == 0 && !strcmp (tiny, "abc/de"));
  fct_err_clear (&err);
  CHECK (fct_path_join (tiny, sizeof tiny, "abc", "def", &err) == -1 && err.code == FCT_ERANGE);
  CHECK (strstr (err.msg, "abc/def") != NULL);

  /* dirname */
  fct_err_clear (&err);
  CHECK (fct_path_dirname (out, sizeof out, "a/b/c", &err) == 0 && !strcmp (out, "a/b"));
  CHECK (fct_path_dirname (out, sizeof out, "c", &err) == 0 && !strcmp (out, "."));
  CHECK (fct_path_dirname (out, sizeof out, "/c", &err) == 0 && !strcmp (out, "/"));
  CHECK (fct_path_dirname (out, sizeof out, "a//c", &err) == 0 && !strcmp (out, "a"));
  CHECK (fct_path_dirname (out, sizeof out, "a/b/", &err) == 0 && !strcmp (out, "a"));
  CHECK (fct_path_dirname (out, sizeof out, "/", &err) == 0 && !strcmp (out, "/"));
  CHECK (err.code == FCT_OK);

  /* extensions: of the last component only, a leading dot is none */
  CHECK (!strcmp (fct_path_ext ("a/b/img_001.JPG"), "JPG"));
  CHECK (!strcmp (fct_path_ext ("tile.tar.gz"), "gz"));
  CHECK (!strcmp (fct_path_ext ("dir.v2/noext"), ""));
  CHECK (!strcmp (fct_path_ext ("a/.hidden"), ""));
  CHECK (!strcmp (fct_path_ext ("trailing."), ""));
  static const char *const imgs[] = { "jpg", "jpeg", NULL };
  CHECK (fct_path_ext_in ("tiles/r00_c00/img_001.JPG", imgs));
  CHECK (!fct_path_ext_in ("flat-model.bin", imgs) && !fct_path_ext_in ("x.jpg/readme", imgs));

  /* A scratch tree. */
  const char *tmpdir = getenv ("TMPDIR");
  char root[512];
  snprintf (root, sizeof root, "%s/fct_test_fs_XXXXXX", tmpdir ? tmpdir : "/tmp");
  REQUIRE (mkdtemp (root));

  char deep[FCT_PATH_MAX];
  snprintf (deep, sizeof deep, "%s/x/y//z/", root);
  fct_err_clear (&err);
  CHECK (fct_mkdir_p (deep, &err) == 0);
  CHECK (fct_mkdir_p (deep, &err) == 0); /* idempotent */
  CHECK (fct_is_dir (deep));
  CHECK (!fct_is_file (deep));

  touch (root, "b.JPG", "1");
  touch (root, "a.jpg", "22");
  touch (root, "c.png", "333");
  touch (root, ".hidden.jpg", "h");
  touch (root, "noext", "n");
  touch (root, "A.tif", "t");

  /* A file in the way of mkdir_p. */
  char blocked[FCT_PATH_MAX];
  snprintf (blocked, sizeof blocked, "%s/noext/sub", root);
  fct_err_clear (&err);
  CHECK (fct_mkdir_p (blocked, &err) == -1 && err.code != FCT_OK);
  CHECK (strstr (err.msg, "noext") != NULL);

  char **names = NULL;
  size_t n = 0;
  const char *jpg[] = { "jpg", NULL };
  fct_err_clear (&err);
  REQUIRE (fct_list_files (root, jpg, &names, &n, &err) == 0);
  CHECK (n == 2 && !strcmp (names[0], "a.jpg") && !strcmp (names[1], "b.JPG"));
  fct_strv_free (&names, n);
  CHECK (names == NULL);

  REQUIRE (fct_list_files (root, NULL, &names, &n, &err) == 0);
  /* bytewise: "A.tif" < "a.jpg" < "b.JPG" < "c.png" < "noext"; no dirs, no hidden */
  CHECK (n == 5);
  if (n == 5)
    CHECK (!strcmp (names[0], "A.tif") && !strcmp (names[4], "noext"));
  fct_strv_free (&names, n);

  REQUIRE (fct_list_dirs (root, &names, &n, &err) == 0);
  CHECK (n == 1 && !strcmp (names[0], "x"));
  fct_strv_free (&names, n);

  char missing[FCT_PATH_MAX];
  snprintf (missing, sizeof missing, "%s/nope", root);
  fct_err_clear (&err);
  CHECK (fct_list_files (missing, NULL, &names, &n, &err) == -1 && err.code == FCT_ENOENT);
  CHECK (strstr (err.msg, "nope") != NULL && names == NULL && n == 0);

  /* write/read round trip, atomic: no .tmp left behind. */
  char f[FCT_PATH_MAX], tmpf[FCT_PATH_MAX];
  snprintf (f, sizeof f, "%s/data.bin", root);
  snprintf (tmpf, sizeof tmpf, "%s/data.bin.tmp", root);
  char payload[3000];
  for (size_t i = 0; i < sizeof payload; i++)
    payload[i] = (char)(i * 7 + 1);
  payload[100] = '\0'; /* binary safe */
  fct_err_clear (&err);
  REQUIRE (fct_write_file (f, payload, sizeof payload, &err) == 0);
  CHECK (!fct_is_file (tmpf));
  char *data = NULL;
  size_t len = 0;
  REQUIRE (fct_read_file (f, 1 << 20, &data, &len, &err) == 0);
  CHECK (len == sizeof payload && memcmp (data, payload, len) == 0 && data[len] == '\0');
  free (data);
  /* Exactly at the limit is fine; one byte under is FCT_ERANGE. */
  CHECK (fct_read_file (f, sizeof payload, &data, &len, &err) == 0);
  free (data);
  data = NULL;
  CHECK (fct_read_file (f, sizeof payload - 1, &data, &len, &err) == -1 && err.code == FCT_ERANGE);
  CHECK (data == NULL && strstr (err.msg, "data.bin") != NULL);
  /* Overwrite with something shorter. */
  fct_err_clear (&err);
  REQUIRE (fct_write_file (f, "hi", 2, &err) == 0);
  REQUIRE (fct_read_file (f, 100, &data, &len, &err) == 0);
  CHECK (len == 2 && !strcmp (data, "hi"));
  free (data);
  /* Empty file. */
  REQUIRE (fct_write_file (f, NULL, 0, &err) == 0);
  REQUIRE (fct_read_file (f, 100, &data, &len, &err) == 0);
  CHECK (len == 0 && data[0] == '\0');
  free (data);
  /* Missing file, directory. */
  fct_err_clear (&err);
  CHECK (fct_read_file (missing, 100, &data, &len, &err) == -1 && err.code == FCT_ENOENT);
  fct_err_clear (&err);
  CHECK (fct_read_file (root, 100, &data, &len, &err) == -1 && err.code != FCT_OK);
  /* Writing into a missing directory fails and names the file. */
  char bad[FCT_PATH_MAX];
  snprintf (bad, sizeof bad, "%s/nope/out.txt", root);
  fct_err_clear (&err);
  CHECK (fct_write_file (bad, "x", 1, &err) == -1 && strstr (err.msg, "out.txt.tmp"));

  /* rm_rf refuses "/" and "", removes the tree, does not follow symlinks. */
  fct_err_clear (&err);
  CHECK (fct_rm_rf ("/", &err) == -1 && err.code == FCT_EINVAL);
  fct_err_clear (&err);
  CHECK (fct_rm_rf ("///", &err) == -1 && err.code == FCT_EINVAL);
  fct_err_clear (&err);
  CHECK (fct_rm_rf ("", &err) == -1 && err.code == FCT_EINVAL);

  char outside[1024];
  snprintf (outside, sizeof outside, "%s_outside", root);
  REQUIRE (mkdir (outside, 0777) == 0);
  touch (outside, "keep.txt", "k");
  char link[FCT_PATH_MAX];
  snprintf (link, sizeof link, "%s/x/link", root);
  REQUIRE (symlink (outside, link) == 0);
  fct_err_clear (&err);
  CHECK (fct_rm_rf (root, &err) == 0);
  CHECK (!fct_is_dir (root));
  char kept[FCT_PATH_MAX];
  snprintf (kept, sizeof kept, "%s/keep.txt", outside);
  CHECK (fct_is_file (kept));
  CHECK (fct_rm_rf (outside, &err) == 0 && !fct_is_dir (outside));
  CHECK (fct_rm_rf (root, &err) == 0); /* already gone: fine */
  return fct_check_done ();
}
