/* rti_file.c: format dispatch for fct_rti_load (rtifile.h).  Sniffs the
 * first bytes rather than the extension. */
#include <errno.h>
#include <stdio.h>
#include <string.h>

#include "facture/fs.h"
#include "facture/hsh.h"
#include "facture/ptm.h"
#include "facture/rtifile.h"
#include "facture/webrti.h"

int
fct_rti_load (const char *path, fct_rti_t *rti, fct_err_t *err)
{
  memset (rti, 0, sizeof *rti);
  size_t n = strlen (path);
  if (fct_is_dir (path) || (n >= 5 && strcmp (path + n - 5, ".json") == 0))
    return fct_webrti_read (path, rti, err);
  FILE *f = fopen (path, "rb");
  if (!f)
    return fct_err_errno (err, errno, "%s: cannot open", path);
  char head[4] = { 0 };
  size_t got = fread (head, 1, sizeof head, f);
  fclose (f);
  if (got == 4 && memcmp (head, "PTM_", 4) == 0)
    return fct_ptm_read (path, rti, err);
  if (got >= 1 && head[0] == '#')
    return fct_hsh_read (path, rti, err);
  return fct_err_set (err, FCT_EFORMAT,
                      "%s: not a PTM (.ptm), an HSH .rti or a web RTI folder "
                      "(info.json); check the path",
                      path);
}
