/* rtifile.h: opening an RTI of any of Facture's three formats by path.
 *
 * A folder or a .json path is a web RTI (webrti.h); otherwise the first
 * bytes decide: "PTM_" is a PTM (ptm.h), '#' an .rti (hsh.h).  The
 * extension is not trusted, so a renamed file still opens and a wrong one
 * gets the reader's own message.
 */
#ifndef FACTURE_RTIFILE_H
#define FACTURE_RTIFILE_H

#include "facture/err.h"
#include "facture/rtibasis.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Caller owns rti->data; free with fct_rti_free. */
int fct_rti_load (const char *path, fct_rti_t *rti, fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
