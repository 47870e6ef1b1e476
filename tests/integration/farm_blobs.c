/* farm.blobs: the blob client against the real coordinator's store.
 * A 5 MB random file goes up in 64 KiB chunks with a 256 KiB window (so
 * the credit loop turns ~80 times), comes back byte-identical, a second
 * upload is answered "present" without sending a byte, BLOB_HAVE tells
 * stored from unknown, a download of an unknown blob fails with
 * FCT_ENOENT, and a download whose manifest size is wrong is refused.
 * The worker's blob cache is exercised end to end in farm.fit. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <zmq.h>

#include "facture/blobclient.h"
#include "facture/curve.h"
#include "facture/fs.h"
#include "facture/sha256.h"
#include "farm_common.h"

int
main (void)
{
  fct_h_t h;
  fct_h_init (&h, "farm-blobs");
  farm_start_coordinator (&h, fct_h_free_port (), NULL);

  size_t size = 5u << 20;
  unsigned char *data = malloc (size), *back = malloc (size);
  if (!data || !back)
    fct_h_fail (&h, "no memory");
  uint64_t x = 0x9e3779b97f4a7c15ull;
  for (size_t i = 0; i < size; i++)
    {
      x ^= x << 13, x ^= x >> 7, x ^= x << 17;
      data[i] = (unsigned char)x;
    }
  const char *src = fct_h_path (&h, "blob.bin");
  FILE *f = fopen (src, "wb");
  if (!f || fwrite (data, 1, size, f) != size || fclose (f) != 0)
    fct_h_fail (&h, "cannot write %s", src);

  void *ctx = zmq_ctx_new ();
  void *sock = NULL;
  fct_err_t err;
  fct_err_clear (&err);
  if (fct_curve_dealer (ctx, farm_endpoint, NULL, NULL, &sock, &err) != 0)
    fct_h_fail (&h, "%s", err.msg);
  fct_blobclient_opts_t bo = { 64u << 10, 256u << 10, 5000, 1 };
  fct_blobclient_t *bc = NULL;
  if (fct_blobclient_new (sock, &bo, &bc, &err) != 0)
    fct_h_fail (&h, "%s", err.msg);

  uint8_t sha[FCT_SHA_LEN];
  bool present = true;
  int64_t t0 = fct_h_now_ms ();
  if (fct_blob_put_file (bc, src, NULL, sha, &present, &err) != 0)
    fct_h_fail (&h, "upload: %s", err.msg);
  int64_t t1 = fct_h_now_ms ();
  fct_blobclient_stats_t st;
  fct_blobclient_stats (bc, &st);
  if (present || st.bytes_sent != size || st.uploads != 1)
    fct_h_fail (&h, "first upload: present %d, %llu bytes sent", present,
                (unsigned long long)st.bytes_sent);

  /* Again: present, nothing sent. */
  if (fct_blob_put_file (bc, src, sha, NULL, &present, &err) != 0 || !present)
    fct_h_fail (&h, "second upload was not 'present': %s", err.msg);
  fct_blobclient_stats (bc, &st);
  if (st.bytes_sent != size)
    fct_h_fail (&h, "second upload sent bytes");

  /* BLOB_HAVE: ours is stored, a made-up one is not. */
  uint8_t two[2][FCT_SHA_LEN];
  memcpy (two[0], sha, FCT_SHA_LEN);
  memset (two[1], 0xab, FCT_SHA_LEN);
  uint8_t have[2] = { 9, 9 };
  if (fct_blob_have (bc, (const uint8_t (*)[FCT_SHA_LEN])two, 2, have, &err) != 0 || have[0] != 1
      || have[1] != 0)
    fct_h_fail (&h, "BLOB_HAVE: %d %d %s", have[0], have[1], err.msg);

  /* Download to memory and to a file; both byte-identical. */
  int64_t t2 = fct_h_now_ms ();
  if (fct_blob_get_mem (bc, sha, size, back, &err) != 0)
    fct_h_fail (&h, "download: %s", err.msg);
  int64_t t3 = fct_h_now_ms ();
  if (memcmp (back, data, size) != 0)
    fct_h_fail (&h, "downloaded bytes differ");
  const char *dst = fct_h_path (&h, "back.bin");
  if (fct_blob_get_file (bc, sha, size, dst, &err) != 0)
    fct_h_fail (&h, "download to file: %s", err.msg);
  uint8_t sha2[FCT_SHA_LEN];
  if (fct_sha256_file (dst, sha2, NULL, &err) != 0 || memcmp (sha, sha2, FCT_SHA_LEN) != 0)
    fct_h_fail (&h, "downloaded file does not hash back");

  /* Unknown blob: FCT_ENOENT, nothing left behind. */
  fct_err_clear (&err);
  const char *none = fct_h_path (&h, "none.bin");
  if (fct_blob_get_file (bc, two[1], 100, none, &err) == 0 || err.code != FCT_ENOENT)
    fct_h_fail (&h, "unknown blob: expected not-found, got '%s'", err.msg);
  if (fct_is_file (none))
    fct_h_fail (&h, "a failed download left %s", none);
  /* A manifest that lies about the size is caught. */
  fct_err_clear (&err);
  if (fct_blob_get_mem (bc, sha, size - 1, back, &err) == 0 || err.code != FCT_EFORMAT)
    fct_h_fail (&h, "wrong size: expected a format error, got '%s'", err.msg);
  fct_blobclient_stats (bc, &st);
  fprintf (stderr,
           "5 MiB in 64 KiB chunks: up %.0f MB/s, down %.0f MB/s; %llu stray replies "
           "dropped\n",
           size / 1e3 / (double)(t1 - t0 + 1), size / 1e3 / (double)(t3 - t2 + 1),
           (unsigned long long)st.dropped);

  fct_blobclient_destroy (&bc);
  zmq_close (sock);
  zmq_ctx_term (ctx);
  free (data);
  free (back);
  fct_h_cleanup (&h);
  fprintf (stderr, "PASS\n");
  return 0;
}
