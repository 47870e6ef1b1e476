/* facture: one CLI for every user-facing verb (DESIGN.md 4).  This file only
 * dispatches; each verb is in cmd_<verb>.c. */
#include <stdio.h>
#include <string.h>

#include "commands.h"

const fct_command_t FCT_COMMANDS[] = {
  { "run", fct_cmd_run, "fit a whole capture on an embedded farm (coordinator + workers + agent)" },
  { "keygen", fct_cmd_keygen, "make a CURVE key pair for a farm peer (and allow-list it)" },
  { "fit", fct_cmd_fit, "fit one RTI tile: normals, albedo, specular" },
  { "rti", fct_cmd_rti, "write a tile's RTI files (HSH .rti, PTM, web RTI); --eval: leave-one-out" },
  { "relight", fct_cmd_relight, "render a .ptm, .rti or web RTI under a light" },
  { "normals", fct_cmd_normals, "normal map of a .ptm (polynomial peak) or .rti (HSH)" },
  { "submit", fct_cmd_submit, "queue a capture's tiles (or no-op jobs) on the farm" },
  { "status", fct_cmd_status, "what the farm, a collection, painting, tile or job is doing" },
  { "watch", fct_cmd_watch, "live progress bars until the jobs of a target are finished" },
  { "cancel", fct_cmd_cancel, "cancel the unfinished jobs of a target" },
  { "retry", fct_cmd_retry, "queue held or canceled jobs of a target again" },
  { "fetch", fct_cmd_fetch, "download the results of a target into a folder" },
  { "forget", fct_cmd_forget, "delete finished jobs of a target and the blobs only they used" },
  { "synth", fct_cmd_synth, "make a virtual painting (a synthetic capture with its truth)" },
  { NULL, NULL, NULL },
};

static void
usage (FILE *out)
{
  fprintf (out, "usage: facture <command> [options]\n\ncommands:\n");
  for (const fct_command_t *c = FCT_COMMANDS; c->name; c++)
    fprintf (out, "  %-10s %s\n", c->name, c->summary);
  fprintf (out, "\n'facture <command> --help' describes a command.\n");
}

int
main (int argc, char **argv)
{
  if (argc < 2)
    {
      usage (stderr);
      return 2;
    }
  if (strcmp (argv[1], "--help") == 0 || strcmp (argv[1], "-h") == 0)
    {
      usage (stdout);
      return 0;
    }
  if (strcmp (argv[1], "--version") == 0)
    {
      printf ("facture %s\n", FCT_VERSION);
      return 0;
    }
  for (const fct_command_t *c = FCT_COMMANDS; c->name; c++)
    if (strcmp (argv[1], c->name) == 0)
      return c->run (argc - 1, argv + 1);
  fprintf (stderr, "facture: unknown command '%s'; run 'facture --help'\n", argv[1]);
  return 2;
}
