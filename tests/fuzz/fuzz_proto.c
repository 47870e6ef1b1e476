/* fuzz_proto.c: libFuzzer target for the FCTP v1 decoder (facture/proto.h).
 *
 * Input layout: byte 0 picks the frame count (1..3); then each frame but
 * the last is a big-endian u16 length and that many bytes; the last frame
 * takes the rest.  The properties checked, beyond "no crash, no leak, no
 * out-of-bounds read" (ASan/UBSan): a decoded message re-encodes to exactly
 * the same header and body (the wire format is canonical), and a refused
 * message leaves the output cleared.
 *
 * Build: cmake -DFCT_FUZZ=ON -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++;
 * run: build/bin/fuzz_proto tests/fuzz/corpus_proto -max_total_time=60.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "facture/proto.h"

int LLVMFuzzerTestOneInput (const uint8_t *data, size_t size);

int
LLVMFuzzerTestOneInput (const uint8_t *data, size_t size)
{
  if (size < 1)
    return 0;
  size_t n = 1 + data[0] % 3, pos = 1;
  fct_frame_t fr[3];
  for (size_t i = 0; i < n; i++)
    {
      size_t len;
      if (i + 1 < n)
        {
          if (size - pos < 2)
            return 0;
          len = (size_t)data[pos] << 8 | data[pos + 1];
          pos += 2;
          if (len > size - pos)
            len = size - pos;
        }
      else
        len = size - pos;
      fr[i].data = data + pos;
      fr[i].len = len;
      pos += len;
    }
  fct_msg_t m;
  fct_proto_reason_t reason;
  fct_err_t err;
  fct_err_clear (&err);
  fct_msg_init (&m, FCT_CMD_NONE);
  if (fct_proto_decode (fr, n, &m, &reason, &err) == 0)
    {
      uint8_t header[FCT_PROTO_HEADER_LEN];
      fct_buf_t body = { 0 };
      fct_err_clear (&err);
      if (fct_proto_encode (&m, header, &body, &err) != 0)
        abort (); /* accepted but not encodable: the two directions disagree */
      if (memcmp (header, fr[0].data, FCT_PROTO_HEADER_LEN) != 0 || body.len != fr[1].len
          || (body.len && memcmp (body.buf, fr[1].data, body.len) != 0))
        abort (); /* not canonical */
      fct_buf_free (&body);
    }
  else if (m.entries || m.refs || m.hashes || m.present || m.json || m.data)
    {
      abort (); /* a refused message must leave nothing usable */
    }
  fct_msg_clear (&m);
  return 0;
}
