/* rti_io.h (private to common/src/rti_*.c): the byte plumbing the RTI
 * readers and writers share.
 *
 * Input comes either from memory (what the fuzz targets feed) or from a
 * FILE, through one reader that knows how much is left and says
 * "truncated" with the offset when a read runs short, so that the format
 * code is written once for both.  Output goes to "path.tmp" and is renamed
 * into place only when complete (fsync first), so a failed write never
 * leaves a file that looks finished.
 */
#ifndef FACTURE_RTI_IO_H
#define FACTURE_RTI_IO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "facture/err.h"

#define FCT_RTIIO_PATH_MAX 4096
/* Longest header line accepted by the RTI readers. */
#define FCT_RTIIO_LINE_MAX 512
/* Largest write(2) the sinks make (see fct_rtiio_out_write); a multiple of
 * 4 KiB, so that pieces also suit O_DIRECT. */
#define FCT_RTIIO_PIECE ((size_t)256 << 10)

typedef struct
{
  const uint8_t *mem; /* memory source, or NULL */
  size_t len;         /* memory: total bytes; file: file size */
  size_t pos;         /* bytes consumed so far */
  FILE *f;            /* file source, or NULL */
  const char *what;   /* the name used in messages */
} fct_rtiio_in_t;

/* Opens a file source (its size is known from the start).  Caller closes
 * with fct_rtiio_in_close. */
int fct_rtiio_in_file (fct_rtiio_in_t *in, const char *path, fct_err_t *err);
void fct_rtiio_in_mem (fct_rtiio_in_t *in, const void *data, size_t len, const char *what);
void fct_rtiio_in_close (fct_rtiio_in_t *in);

/* Bytes not yet consumed. */
size_t fct_rtiio_in_left (const fct_rtiio_in_t *in);

/* Reads exactly n bytes, or fails with "truncated" naming the offset. */
int fct_rtiio_in_read (fct_rtiio_in_t *in, void *buf, size_t n, fct_err_t *err);

/* Reads one text line (without "\n" or "\r\n") into line[cap]; fails on a
 * NUL byte, a line longer than cap - 1 or the end of input. */
int fct_rtiio_in_line (fct_rtiio_in_t *in, char *line, size_t cap, fct_err_t *err);

typedef struct
{
  FILE *f;
  size_t unsynced; /* bytes written since the last writeback was started */
  char path[FCT_RTIIO_PATH_MAX];
  char tmp[FCT_RTIIO_PATH_MAX + 8];
} fct_rtiio_out_t;

int fct_rtiio_out_open (fct_rtiio_out_t *out, const char *path, fct_err_t *err);
/* Writes n bytes at byte offset off (off < 0: at the current end).  Every
 * 32 MB it starts the kernel's writeback of what is written (Linux), so
 * that the fsync of close finds little left to do. */
int fct_rtiio_out_write (fct_rtiio_out_t *out, long long off, const void *buf, size_t n,
                         fct_err_t *err);
/* Flushes, fsyncs and renames the file into place. */
int fct_rtiio_out_close (fct_rtiio_out_t *out, fct_err_t *err);
/* Removes the temporary file; safe on a closed or never-opened out. */
void fct_rtiio_out_abandon (fct_rtiio_out_t *out);

#endif
