/* sha256.h: SHA-256 for the content-addressed blob store and the farm
 * protocol (blobs are named by the digest of their bytes).
 *
 * A thin wrapper over OpenSSL libcrypto's EVP interface, the system's
 * vetted and hardware-accelerated implementation (docs/dependencies.md).
 * Streaming use: new, update as bytes arrive (chunks of an upload), final.
 * Files are hashed in 1 MiB reads, so memory stays constant.
 *
 * Threads: a context belongs to one thread; the one-shot functions are
 * reentrant.
 */
#ifndef FACTURE_SHA256_H
#define FACTURE_SHA256_H

#include <stddef.h>
#include <stdint.h>

#include "facture/err.h"

#ifdef __cplusplus
extern "C"
{
#endif

#define FCT_SHA256_LEN 32

  typedef struct fct_sha256 fct_sha256_t;

  /* A fresh context.  Caller owns *ctx; free with fct_sha256_destroy. */
  int fct_sha256_new (fct_sha256_t **ctx, fct_err_t *err);
  /* Adds len bytes.  Fails only if libcrypto does. */
  int fct_sha256_update (fct_sha256_t *ctx, const void *data, size_t len, fct_err_t *err);
  /* Writes the digest and resets the context for a new message. */
  int fct_sha256_final (fct_sha256_t *ctx, uint8_t out[FCT_SHA256_LEN], fct_err_t *err);
  void fct_sha256_destroy (fct_sha256_t **ctx_p);

  /* One-shot digest of a buffer. */
  int fct_sha256 (const void *data, size_t len, uint8_t out[FCT_SHA256_LEN], fct_err_t *err);

  /* Digest of a whole file; *size (may be NULL) receives its length.
   * Errors name the path. */
  int fct_sha256_file (const char *path, uint8_t out[FCT_SHA256_LEN], uint64_t *size,
                       fct_err_t *err);

#ifdef __cplusplus
}
#endif
#endif
