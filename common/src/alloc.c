/* alloc.c: checked allocation (facture/alloc.h). */
#include "facture/alloc.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>

/* Buffers of at least this many bytes are asked for on 2 MiB boundaries
 * and advised as transparent huge pages (docs/fit.md, "Huge pages for
 * large buffers"): one page fault per 2 MiB instead of one per 4 KiB. */
#define HUGE_MIN ((size_t)4 << 20)
#define HUGE_PAGE ((size_t)2 << 20)

static void *
alloc_bytes (size_t bytes)
{
#ifdef MADV_HUGEPAGE
  if (bytes >= HUGE_MIN)
    {
      void *p = NULL;
      if (posix_memalign (&p, HUGE_PAGE, bytes) != 0)
        return NULL;
      /* Advice only: where the kernel has no huge pages it is ignored. */
      (void)madvise (p, bytes & ~(HUGE_PAGE - 1), MADV_HUGEPAGE);
      return p;
    }
#endif
  return malloc (bytes ? bytes : 1);
}

static int
checked_size (size_t n, size_t size, const char *what, size_t *bytes, fct_err_t *err)
{
  if (!fct_size_mul (n, size, bytes) || *bytes > FCT_MAX_ALLOC)
    return fct_err_set (err, FCT_ENOMEM,
                        "%s: %zu x %zu bytes exceeds the %zu GiB allocation cap",
                        what ? what : "buffer", n, size, FCT_MAX_ALLOC >> 30);
  return 0;
}

void *
fct_alloc_array (size_t n, size_t size, const char *what, fct_err_t *err)
{
  size_t bytes;
  if (checked_size (n, size, what, &bytes, err) < 0)
    return NULL;
  void *p = alloc_bytes (bytes);
  if (!p)
    fct_err_set (err, FCT_ENOMEM, "%s: out of memory allocating %.1f MiB",
                 what ? what : "buffer", bytes / 1048576.0);
  return p;
}

void *
fct_calloc_array (size_t n, size_t size, const char *what, fct_err_t *err)
{
  size_t bytes;
  if (checked_size (n, size, what, &bytes, err) < 0)
    return NULL;
  void *p;
#ifdef MADV_HUGEPAGE
  if (bytes >= HUGE_MIN)
    {
      p = alloc_bytes (bytes);
      if (p)
        memset (p, 0, bytes);
    }
  else
#endif
    p = calloc (n ? n : 1, size ? size : 1);
  if (!p)
    fct_err_set (err, FCT_ENOMEM, "%s: out of memory allocating %.1f MiB",
                 what ? what : "buffer", bytes / 1048576.0);
  return p;
}

size_t
fct_peak_rss_bytes (void)
{
  FILE *f = fopen ("/proc/self/status", "r");
  if (!f)
    return 0;
  char line[256];
  size_t kb = 0;
  while (fgets (line, sizeof line, f))
    if (strncmp (line, "VmHWM:", 6) == 0)
      {
        kb = strtoull (line + 6, NULL, 10);
        break;
      }
  fclose (f);
  return kb * 1024;
}
