/* config.c: the coordinator's configuration (facture/coord.h,
 * docs/coordinator.md, sample in ops/coordinator.conf).
 *
 * Format: one `key = value` per line; blank lines and lines whose first
 * non-blank character is '#' are ignored, and so is a trailing comment
 * that starts with whitespace then '#' (so a value cannot contain " #").  Every key has a default,
 * every number a range; an unknown key or a value out of range is an error that names the file, the
 * line and the accepted values (a typo must not silently fall back to a default).
 */
#include "facture/coord.h"

#include <ctype.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define CONFIG_MAX (1u << 20)

void
fct_coord_config_default (fct_coord_config_t *cfg)
{
  memset (cfg, 0, sizeof *cfg);
  snprintf (cfg->bind, sizeof cfg->bind, "%s", FCT_COORD_DEFAULT_BIND);
  snprintf (cfg->state_dir, sizeof cfg->state_dir, "facture-state");
  cfg->heartbeat_ms = 1000;
  cfg->liveness = 3;
  fct_journal_policy_default (&cfg->policy);
  cfg->chunk_max = 1u << 20;
  cfg->window = 16u << 20;
  cfg->max_uploads = 64;
  cfg->sync_threads = 4;
  cfg->disk_reserve_mb = 256;
  cfg->forget_grace_s = 3600;
  cfg->dispatch_reserve_mb = 1024;
  cfg->forget_budget_ms = 500;
  snprintf (cfg->curve, sizeof cfg->curve, "auto");
  cfg->log_level = FCT_LOG_INFO;
}

static int
num (const char *value, const char *key, const char *what, uint64_t lo, uint64_t hi, uint64_t *out,
     fct_err_t *err)
{
  char *end = NULL;
  errno = 0;
  if (!isdigit ((unsigned char)value[0]))
    goto bad;
  unsigned long long v = strtoull (value, &end, 10);
  if (errno || !end || *end || v < lo || v > hi)
    goto bad;
  *out = v;
  return 0;
bad:
  return fct_err_set (err, FCT_EINVAL, "%s: %s = \"%s\": expected an integer in %llu..%llu", what,
                      key, value, (unsigned long long)lo, (unsigned long long)hi);
}

static int
str (char *dst, size_t cap, const char *value, const char *key, const char *what, fct_err_t *err)
{
  if (strlen (value) >= cap)
    return fct_err_set (err, FCT_ERANGE, "%s: %s is longer than %zu bytes", what, key, cap - 1);
  snprintf (dst, cap, "%s", value);
  return 0;
}

int
fct_coord_config_set (fct_coord_config_t *cfg, const char *key, const char *value, const char *what,
                      fct_err_t *err)
{
  uint64_t v = 0;
  if (!strcmp (key, "bind"))
    {
      if (strncmp (value, "tcp://", 6) && strncmp (value, "ipc://", 6)
          && strncmp (value, "inproc://", 9))
        return fct_err_set (
            err, FCT_EINVAL,
            "%s: bind = \"%s\": expected tcp://HOST:PORT, ipc://PATH or inproc://NAME", what,
            value);
      return str (cfg->bind, sizeof cfg->bind, value, key, what, err);
    }
  if (!strcmp (key, "state_dir"))
    return str (cfg->state_dir, sizeof cfg->state_dir, value, key, what, err);
  if (!strcmp (key, "endpoint_file"))
    return str (cfg->endpoint_file, sizeof cfg->endpoint_file, value, key, what, err);
  if (!strcmp (key, "secret_key"))
    return str (cfg->secret_key, sizeof cfg->secret_key, value, key, what, err);
  if (!strcmp (key, "allow_list"))
    return str (cfg->allow_list, sizeof cfg->allow_list, value, key, what, err);
  if (!strcmp (key, "curve"))
    {
      if (strcmp (value, "auto") && strcmp (value, "on") && strcmp (value, "off"))
        return fct_err_set (err, FCT_EINVAL, "%s: curve = \"%s\": expected auto, on or off", what,
                            value);
      return str (cfg->curve, sizeof cfg->curve, value, key, what, err);
    }
  if (!strcmp (key, "log_level"))
    {
      if (fct_log_level_parse (value, &cfg->log_level))
        return fct_err_set (err, FCT_EINVAL,
                            "%s: log_level = \"%s\": expected error, warn, info or debug", what,
                            value);
      return 0;
    }
  struct
  {
    const char *key;
    uint64_t lo, hi;
  } const N[] = {
    { "heartbeat_ms", 100, 60000 },
    { "liveness", 2, 10 },
    { "max_attempts", 1, 1000 },
    { "backoff_base_ms", 0, 3600000 },
    { "backoff_max_ms", 0, 86400000 },
    { "lease_ms", 1000, 86400000 },
    { "max_run_ms", 1000, 7 * 86400000ull },
    { "chunk_max", 4096, 4u << 20 },
    { "window", 4096, 256u << 20 },
    { "max_uploads", 1, 4096 },
    { "disk_reserve_mb", 0, 1u << 30 },
    { "seed", 0, UINT64_MAX },
    { "sync_threads", 1, 64 },
    { "forget_grace_s", 0, 30 * 86400 },
    { "dispatch_reserve_mb", 0, 1u << 30 },
    { "forget_budget_ms", 1, 60000 },
  };
  for (size_t i = 0; i < sizeof N / sizeof N[0]; i++)
    {
      if (strcmp (key, N[i].key))
        continue;
      if (num (value, key, what, N[i].lo, N[i].hi, &v, err))
        return -1;
      switch (i)
        {
        case 0: cfg->heartbeat_ms = (uint32_t)v; break;
        case 1: cfg->liveness = (uint32_t)v; break;
        case 2: cfg->policy.max_attempts = (uint32_t)v; break;
        case 3: cfg->policy.backoff_base_ms = (int64_t)v; break;
        case 4: cfg->policy.backoff_max_ms = (int64_t)v; break;
        case 5: cfg->policy.lease_ms = (int64_t)v; break;
        case 6: cfg->policy.max_run_ms = (int64_t)v; break;
        case 7: cfg->chunk_max = (uint32_t)v; break;
        case 8: cfg->window = (uint32_t)v; break;
        case 9: cfg->max_uploads = (uint32_t)v; break;
        case 10: cfg->disk_reserve_mb = v; break;
        case 11: cfg->policy.seed = v; break;
        case 12: cfg->sync_threads = (uint32_t)v; break;
        case 13: cfg->forget_grace_s = (uint32_t)v; break;
        case 14: cfg->dispatch_reserve_mb = v; break;
        case 15: cfg->forget_budget_ms = (uint32_t)v; break;
        }
      return 0;
    }
  return fct_err_set (err, FCT_EINVAL, "%s: unknown key \"%s\"; docs/coordinator.md lists the keys",
                      what, key);
}

static char *
trim (char *s)
{
  while (isspace ((unsigned char)*s))
    s++;
  size_t n = strlen (s);
  while (n && isspace ((unsigned char)s[n - 1]))
    s[--n] = 0;
  return s;
}

int
fct_coord_config_read (const char *path, fct_coord_config_t *cfg, fct_err_t *err)
{
  FILE *f = fopen (path, "r");
  if (!f)
    return fct_err_errno (err, errno, "%s: cannot open the config file", path);
  char line[8192];
  int lineno = 0, rc = 0;
  size_t total = 0;
  while (!rc && fgets (line, sizeof line, f))
    {
      lineno++;
      total += strlen (line);
      char what[FCT_PATH_MAX + 32];
      snprintf (what, sizeof what, "%s:%d", path, lineno);
      if (total > CONFIG_MAX)
        {
          rc = fct_err_set (err, FCT_ERANGE, "%s: config file over %u bytes", what, CONFIG_MAX);
          break;
        }
      if (!strchr (line, '\n') && !feof (f))
        {
          rc = fct_err_set (err, FCT_ERANGE, "%s: line longer than %zu bytes", what,
                            sizeof line - 2);
          break;
        }
      char *s = trim (line);
      if (!*s || *s == '#')
        continue;
      char *eq = strchr (s, '=');
      if (!eq)
        {
          rc = fct_err_set (err, FCT_EFORMAT, "%s: expected `key = value`", what);
          break;
        }
      *eq = 0;
      char *value = eq + 1;
      for (char *h = strchr (value, '#'); h; h = strchr (h + 1, '#'))
        if (h > value && isspace ((unsigned char)h[-1]))
          {
            *h = 0;
            break;
          }
      rc = fct_coord_config_set (cfg, trim (s), trim (value), what, err);
    }
  if (!rc && ferror (f))
    rc = fct_err_errno (err, errno, "%s: read failed", path);
  fclose (f);
  return rc;
}
