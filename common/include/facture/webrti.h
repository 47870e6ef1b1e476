/* webrti.h: the relight / OpenLIME web RTI format: a folder with info.json
 * and plane_k.jpg (reference/rti-formats.md 2.4).
 *
 * info.json: width, height, "format": "jpg", "type": "ptm" | "hsh",
 * "colorspace": "lrgb" | "rgb", nplanes, quality, and one material with
 * per-plane "scale" and "bias"; a plane texel c (0..255) dequantises as
 * v = (c / 255 - bias) * scale.  Facture adds "lights" (the fitting lights,
 * x y z flattened) and, for linear-light fits (fct_rti_t.transfer),
 * "transfer": "linear": a viewer then encodes the relit value to sRGB.
 * plane_k.jpg (k = 0 .. nplanes/3 - 1) is an RGB JPEG, rows top first,
 * holding planes 3k, 3k+1, 3k+2 in R, G, B:
 *   ptm + lrgb  (9): plane 0-2 RGB albedo; 3-5 coefficients of (1, lx, ly);
 *                    6-8 of (lx², lx·ly, ly²).  Output = L · RGB.
 *   ptm + rgb  (18): planes 3j+c: coefficient j of (1, lx, ly, lx², lxly, ly²)
 *                    for channel c.
 *   hsh + rgb (12/27): planes 3t+c: HSH term t for channel c.
 * The JPEGs are written 4:4:4 (no chroma subsampling: the three channels
 * are unrelated coefficient planes, and averaging them would mix terms).
 */
#ifndef FACTURE_WEBRTI_H
#define FACTURE_WEBRTI_H

#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"
#include "facture/rtibasis.h"
#include "facture/vec.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Largest info.json accepted (bytes). */
#define FCT_WEBRTI_INFO_MAX (1u << 20)

/* The web plane index that holds canonical plane p of basis (rtibasis.h). */
int fct_webrti_plane_of (fct_rti_basis_t basis, int p);

/* Parses info.json text into the header fields of *hdr (data stays NULL).
 * Errors name `what` and the field. */
int fct_webrti_parse_info (const char *text, size_t len, const char *what, fct_rti_t *hdr,
                           fct_err_t *err);

/* Reads a web RTI: path is the folder or its info.json.  Caller owns
 * rti->data; free with fct_rti_free. */
int fct_webrti_read (const char *path, fct_rti_t *rti, fct_err_t *err);

typedef struct fct_webrti_writer fct_webrti_writer_t;

/* Opens dir (created if needed) for an RTI of hdr's basis (ptm-lrgb,
 * ptm-rgb, hsh2, hsh3), JPEG quality 1..100 (0: 90), and the fitting
 * lights (may be NULL).  Planes are written as rows arrive; info.json is
 * written last, by close, so a folder without it is not a web RTI.
 * Caller owns the result; close or destroy it. */
int fct_webrti_writer_open (const char *dir, const fct_rti_t *hdr, int quality,
                            const fct_vec3_t *lights, size_t nlights, fct_webrti_writer_t **w,
                            fct_err_t *err);
/* Canonical bytes of rows [y0, y0 + rows), top first, in order. */
int fct_webrti_writer_rows (fct_webrti_writer_t *w, int y0, int rows, const uint8_t *px,
                            fct_err_t *err);
/* The same for plane file k only (0 .. fct_webrti_writer_files - 1): the
 * files are independent JPEG encoders, so different k may be fed from
 * different threads at the same time (one thread per k at a time); each
 * file takes its rows in order.  fct_webrti_writer_rows = every k. */
int fct_webrti_writer_files (const fct_webrti_writer_t *w);
int fct_webrti_writer_file_rows (fct_webrti_writer_t *w, int k, int y0, int rows,
                                 const uint8_t *px, fct_err_t *err);
int fct_webrti_writer_close (fct_webrti_writer_t **w_p, fct_err_t *err);
/* Abandons: removes the planes written so far.  Accepts NULL. */
void fct_webrti_writer_destroy (fct_webrti_writer_t **w_p);

int fct_webrti_write (const char *dir, const fct_rti_t *rti, int quality, const fct_vec3_t *lights,
                      size_t nlights, fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
