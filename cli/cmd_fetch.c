/* facture fetch: download the results of a job, a tile, a painting or a
 * collection into a folder (docs/coordinator.md "Client verbs").
 * Layout: OUT/<painting>/<tile>/<output name> (a job without a tile uses
 * its job id in place of the tile), so a painting's tiles land as
 * OUT/P1/r00_c00/normal.exr ...  Every file is checked (size and SHA-256)
 * before it takes its name; a file already there with the right digest is
 * not downloaded again, so an interrupted fetch resumes.  Exit 0 when every
 * job of the target is done and fetched, 1 when some are not done yet (what
 * is done is still fetched). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "commands.h"
#include "facture/client.h"
#include "facture/fs.h"
#include "facture/json.h"
#include "facture/sha256.h"

static void
help (FILE *out)
{
  fprintf (out,
           "usage: facture fetch TARGET --out DIR [options]\n"
           "TARGET: collection ID | painting ID | tile PAINTING/TILE | job ID\n"
           "  --out DIR          where results go: "
           "DIR/<painting>/<tile>/<file>\n" FCT_CLIENT_OPTIONS_HELP
           "Exit: 0 all fetched, 1 some jobs not done, 4 local I/O, 7 no answer, 8 not found.\n");
}

static const char *
str (const fct_json_t *o, const char *k)
{
  return fct_json_string (fct_json_get (o, k), "");
}

/* Fetches the outputs of one job (its detailed status object). */
static int
fetch_job (fct_client_t *cl, const fct_json_t *job, const char *out, size_t *files, size_t *skipped,
           fct_err_t *err)
{
  char dir[FCT_PATH_MAX], sub[FCT_PATH_MAX];
  const char *tile = str (job, "tile");
  if (fct_path_join (sub, sizeof sub, str (job, "painting"), tile[0] ? tile : str (job, "id"), err)
      || fct_path_join (dir, sizeof dir, out, sub, err) || fct_mkdir_p (dir, err))
    return -1;
  const fct_json_t *outs = fct_json_get (job, "outputs");
  for (size_t i = 0; i < fct_json_len (outs); i++)
    {
      const fct_json_t *o = fct_json_at (outs, i);
      const char *name = str (o, "name");
      uint8_t sha[FCT_SHA_LEN], have[FCT_SHA_LEN];
      double size = fct_json_number (fct_json_get (o, "size"), -1);
      /* Names and digests come from the coordinator: check them as input. */
      if (!fct_proto_valid_path (name, strlen (name)) || fct_proto_unhex (str (o, "sha256"), sha)
          || size < 0 || size > (double)FCT_PROTO_BLOB_MAX)
        return fct_err_set (err, FCT_EPROTO, "job %s: output entry %zu is malformed",
                            str (job, "id"), i);
      char path[FCT_PATH_MAX], parent[FCT_PATH_MAX];
      if (fct_path_join (path, sizeof path, dir, name, err)
          || fct_path_dirname (parent, sizeof parent, path, err) || fct_mkdir_p (parent, err))
        return -1;
      uint64_t got;
      if (fct_is_file (path) && fct_sha256_file (path, have, &got, NULL) == 0
          && got == (uint64_t)size && !memcmp (have, sha, FCT_SHA_LEN))
        {
          (*skipped)++;
          continue;
        }
      if (fct_client_get_file (cl, sha, (uint64_t)size, path, err))
        {
          fct_err_prefix (err, "%s", path);
          return -1;
        }
      (*files)++;
    }
  return 0;
}

int
fct_cmd_fetch (int argc, char **argv)
{
  fct_client_opts_t co = { 0 };
  fct_msg_t m;
  fct_msg_init (&m, FCT_CMD_STATUS);
  const char *out = NULL;
  bool target = false;
  fct_err_t err;
  fct_err_clear (&err);
  for (int i = 1; i < argc;)
    {
      int r = fct_cli_client_arg (argc, argv, &i, &co, "fetch");
      if (r < 0)
        return FCT_EXIT_USAGE;
      if (r == FCT_CLI_CONN)
        continue;
      if (r == FCT_CLI_HELP)
        {
          help (stdout);
          return 0;
        }
      const char *a = argv[i];
      if (!strcmp (a, "--out") && i + 1 < argc)
        {
          out = argv[i + 1];
          i += 2;
        }
      else if (a[0] == '-' || target)
        {
          fprintf (stderr, "facture fetch: unexpected argument %s\n", a);
          help (stderr);
          return FCT_EXIT_USAGE;
        }
      else
        {
          if (fct_client_target (argc, argv, &i, &m, &err))
            {
              fprintf (stderr, "facture fetch: %s\n", err.msg);
              return FCT_EXIT_USAGE;
            }
          target = true;
        }
    }
  if (!target || !out || m.scope == FCT_SCOPE_FARM)
    {
      fprintf (stderr, "facture fetch: give a TARGET (not farm) and --out DIR\n");
      help (stderr);
      return FCT_EXIT_USAGE;
    }
  fct_client_t *cl = NULL;
  if (fct_client_new (&co, &cl, &err))
    {
      fprintf (stderr, "facture fetch: %s\n", err.msg);
      return FCT_EXIT_USAGE;
    }
  if (m.scope == FCT_SCOPE_COLLECTION || m.scope == FCT_SCOPE_PAINTING)
    m.flags = FCT_STATUS_JOBS;
  int status, rc = FCT_EXIT_OK;
  fct_json_t *body = NULL;
  char text[FCT_PROTO_TEXT_MAX + 1];
  size_t files = 0, skipped = 0, pending = 0, done = 0;
  if (fct_client_call (cl, &m, &status, &body, NULL, text, sizeof text, &err))
    {
      fprintf (stderr, "facture fetch: %s\n", err.msg);
      fct_client_destroy (&cl);
      return fct_client_exit_for_error (&err);
    }
  if (status != 200)
    {
      fprintf (stderr, "facture fetch: %d %s\n", status, text);
      fct_json_free (&body);
      fct_client_destroy (&cl);
      return fct_client_exit_for_status (status);
    }
  const fct_json_t *list = fct_json_get (body, "job_list");
  size_t n = list ? fct_json_len (list) : 1;
  for (size_t i = 0; i < n && rc == FCT_EXIT_OK; i++)
    {
      const fct_json_t *j = list ? fct_json_at (list, i) : fct_json_get (body, "job");
      if (strcmp (str (j, "state"), "done") != 0)
        {
          pending++;
          continue;
        }
      done++;
      fct_json_t *detail = NULL;
      const fct_json_t *use = j;
      if (!fct_json_get (j, "outputs"))
        {
          /* Lists carry no file lists: ask for the job itself. */
          fct_msg_t q;
          fct_msg_init (&q, FCT_CMD_STATUS);
          q.scope = FCT_SCOPE_JOB;
          snprintf (q.id, sizeof q.id, "%s", str (j, "id"));
          if (fct_client_call (cl, &q, &status, &detail, NULL, text, sizeof text, &err)
              || status != 200)
            {
              fprintf (stderr, "facture fetch: job %s: %s\n", q.id, err.code ? err.msg : text);
              rc = err.code ? fct_client_exit_for_error (&err)
                            : fct_client_exit_for_status (status);
              fct_json_free (&detail);
              break;
            }
          use = fct_json_get (detail, "job");
        }
      if (fetch_job (cl, use, out, &files, &skipped, &err))
        {
          fprintf (stderr, "facture fetch: %s\n", err.msg);
          rc = err.code == FCT_EIO || err.code == FCT_ENOENT ? FCT_EXIT_IO
                                                             : fct_client_exit_for_error (&err);
        }
      fct_json_free (&detail);
    }
  printf ("%zu job(s) done, %zu not done; %zu file(s) fetched, %zu already there, into %s\n", done,
          pending, files, skipped, out);
  if (rc == FCT_EXIT_OK && pending)
    rc = FCT_EXIT_INCOMPLETE;
  fct_json_free (&body);
  fct_client_destroy (&cl);
  return rc;
}
