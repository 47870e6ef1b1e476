/* cmd_keygen.c: `facture keygen BASE` — a CURVE key pair for a farm peer.
 *
 * Writes BASE.key (secret, mode 0600) and BASE.pub (public) in the format
 * of facture/curve.h and prints the public key.  With --allow FILE it also
 * appends "<public key> <name> <role>" to an allow-list, which is how a lab
 * admits a new worker (the coordinator re-reads the file at each handshake).
 */
#include <stdio.h>
#include <string.h>

#include "commands.h"
#include "facture/curve.h"

static void
usage (FILE *out)
{
  fprintf (out, "usage: facture keygen BASE [--force] [--allow FILE --name NAME --role ROLE]\n"
                "  Writes BASE.key (secret, mode 0600) and BASE.pub, prints the public key.\n"
                "  --force        replace existing BASE.key / BASE.pub\n"
                "  --allow FILE   also add the key to the allow-list FILE\n"
                "  --name NAME    the peer's name in the allow-list (default: BASE's file name)\n"
                "  --role ROLE    worker, agent or client (default worker)\n");
}

int
fct_cmd_keygen (int argc, char **argv)
{
  const char *base = NULL, *allow = NULL, *name = NULL, *role = "worker";
  bool force = false;
  for (int i = 1; i < argc; i++)
    {
      const char *a = argv[i];
      if (strcmp (a, "--help") == 0 || strcmp (a, "-h") == 0)
        {
          usage (stdout);
          return 0;
        }
      else if (strcmp (a, "--force") == 0)
        force = true;
      else if ((strcmp (a, "--allow") == 0 || strcmp (a, "--name") == 0
                || strcmp (a, "--role") == 0)
               && i + 1 < argc)
        {
          const char *v = argv[++i];
          if (a[2] == 'a')
            allow = v;
          else if (a[2] == 'n')
            name = v;
          else
            role = v;
        }
      else if (a[0] == '-')
        {
          fprintf (stderr, "facture keygen: unknown option or missing value: %s\n", a);
          usage (stderr);
          return 2;
        }
      else if (!base)
        base = a;
      else
        {
          fprintf (stderr, "facture keygen: one BASE only (got '%s' too)\n", a);
          return 2;
        }
    }
  if (!base)
    {
      usage (stderr);
      return 2;
    }
  if (!name)
    {
      const char *slash = strrchr (base, '/');
      name = slash ? slash + 1 : base;
    }
  fct_err_t err;
  fct_err_clear (&err);
  fct_curve_keypair_t kp;
  if (fct_curve_keypair_new (&kp, &err) != 0
      || fct_curve_keypair_save (base, &kp, force, &err) != 0)
    {
      fprintf (stderr, "facture keygen: %s\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  if (allow && fct_curve_allow_append (allow, kp.public_z85, name, role, &err) != 0)
    {
      fprintf (stderr, "facture keygen: %s (the key files were written)\n", err.msg);
      return fct_code_exit_status (err.code);
    }
  printf ("%s\n", kp.public_z85);
  return 0;
}
