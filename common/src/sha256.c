/* sha256.c: SHA-256 through OpenSSL libcrypto's EVP API (facture/sha256.h).
 *
 * EVP is the supported interface (the low-level SHA256_* functions are
 * deprecated in OpenSSL 3).  A context wraps one EVP_MD_CTX; final resets it
 * so a context can hash message after message.  Files are read in 1 MiB
 * pieces with read(2), retrying on EINTR; nothing is mapped.
 */
#include "facture/sha256.h"

#include <errno.h>
#include <fcntl.h>
#include <openssl/evp.h>
#include <stdlib.h>
#include <unistd.h>

#define READ_CHUNK (1u << 20)

struct fct_sha256
{
  EVP_MD_CTX *md;
};

int
fct_sha256_new (fct_sha256_t **ctx, fct_err_t *err)
{
  *ctx = NULL;
  fct_sha256_t *c = calloc (1, sizeof *c);
  if (!c)
    return fct_err_set (err, FCT_ENOMEM, "sha256: no memory for a context");
  c->md = EVP_MD_CTX_new ();
  if (!c->md || EVP_DigestInit_ex (c->md, EVP_sha256 (), NULL) != 1)
    {
      EVP_MD_CTX_free (c->md);
      free (c);
      return fct_err_set (err, FCT_EINTERNAL, "sha256: libcrypto could not start a digest");
    }
  *ctx = c;
  return 0;
}

int
fct_sha256_update (fct_sha256_t *ctx, const void *data, size_t len, fct_err_t *err)
{
  if (len && EVP_DigestUpdate (ctx->md, data, len) != 1)
    return fct_err_set (err, FCT_EINTERNAL, "sha256: libcrypto update failed");
  return 0;
}

int
fct_sha256_final (fct_sha256_t *ctx, uint8_t out[FCT_SHA256_LEN], fct_err_t *err)
{
  unsigned int n = 0;
  if (EVP_DigestFinal_ex (ctx->md, out, &n) != 1 || n != FCT_SHA256_LEN
      || EVP_DigestInit_ex (ctx->md, EVP_sha256 (), NULL) != 1)
    return fct_err_set (err, FCT_EINTERNAL, "sha256: libcrypto final failed");
  return 0;
}

void
fct_sha256_destroy (fct_sha256_t **ctx_p)
{
  if (!ctx_p || !*ctx_p)
    return;
  EVP_MD_CTX_free ((*ctx_p)->md);
  free (*ctx_p);
  *ctx_p = NULL;
}

int
fct_sha256 (const void *data, size_t len, uint8_t out[FCT_SHA256_LEN], fct_err_t *err)
{
  unsigned int n = 0;
  if (EVP_Digest (data ? data : (const void *)"", len, out, &n, EVP_sha256 (), NULL) != 1
      || n != FCT_SHA256_LEN)
    return fct_err_set (err, FCT_EINTERNAL, "sha256: libcrypto digest failed");
  return 0;
}

int
fct_sha256_file (const char *path, uint8_t out[FCT_SHA256_LEN], uint64_t *size, fct_err_t *err)
{
  int fd = open (path, O_RDONLY | O_CLOEXEC);
  if (fd < 0)
    return fct_err_errno (err, errno, "%s: cannot open to hash", path);
  uint8_t *buf = malloc (READ_CHUNK);
  fct_sha256_t *ctx = NULL;
  if (!buf)
    {
      close (fd);
      return fct_err_set (err, FCT_ENOMEM, "%s: no memory to hash", path);
    }
  int rc = fct_sha256_new (&ctx, err);
  uint64_t total = 0;
  while (!rc)
    {
      ssize_t n = read (fd, buf, READ_CHUNK);
      if (n < 0 && errno == EINTR)
        continue;
      if (n < 0)
        {
          rc = fct_err_errno (err, errno, "%s: read failed at byte %llu", path,
                              (unsigned long long)total);
          break;
        }
      if (n == 0)
        break;
      total += (uint64_t)n;
      rc = fct_sha256_update (ctx, buf, (size_t)n, err);
    }
  if (!rc)
    rc = fct_sha256_final (ctx, out, err);
  if (!rc && size)
    *size = total;
  fct_sha256_destroy (&ctx);
  free (buf);
  close (fd);
  return rc;
}
