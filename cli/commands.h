/* commands.h: the verbs of the `facture` CLI.  Each verb lives in
 * cmd_<verb>.c, parses its own arguments and calls a library; it returns the
 * process exit status (fct_code_exit_status of the error, 0 on success). */
#ifndef FACTURE_CLI_COMMANDS_H
#define FACTURE_CLI_COMMANDS_H

#include "facture/client.h"
#include "facture/rti_fit.h"

typedef struct {
  const char *name;
  int (*run) (int argc, char **argv); /* argv[0] is the verb */
  const char *summary;
} fct_command_t;

/* The table, terminated by a {NULL} entry (facture.c). */
extern const fct_command_t FCT_COMMANDS[];

int fct_cmd_keygen (int argc, char **argv);
int fct_cmd_synth (int argc, char **argv);
int fct_cmd_run (int argc, char **argv);
int fct_cmd_fit (int argc, char **argv);

int fct_cmd_rti (int argc, char **argv);
int fct_cmd_relight (int argc, char **argv);
int fct_cmd_normals (int argc, char **argv);

/* Farm client verbs: cmd_{submit,status,watch,cancel,retry,fetch}.c */
int fct_cmd_submit (int argc, char **argv);
int fct_cmd_status (int argc, char **argv);
int fct_cmd_watch (int argc, char **argv);
int fct_cmd_cancel (int argc, char **argv);
int fct_cmd_retry (int argc, char **argv);
int fct_cmd_forget (int argc, char **argv);
int fct_cmd_fetch (int argc, char **argv);

/* The arguments every farm client verb shares (client_args.c): returns
 * FCT_CLI_CONN when argv[*i] was a connection option (fct_client_option
 * applied it to *co and moved *i past it), FCT_CLI_HELP for --help or -h
 * (*i unchanged), 0 when it is the verb's own, and -1 after
 * "facture VERB: <what is wrong>" on stderr for a missing or bad value. */
enum { FCT_CLI_CONN = 1, FCT_CLI_HELP = 2 };
int fct_cli_client_arg (int argc, char **argv, int *i, fct_client_opts_t *co, const char *verb);

/* The RTI options shared by `facture rti` and `facture fit` (cmd_rti.c):
 * if argv[*i] is one, applies it to *o (advancing *i past its value) and
 * returns 1; 0 if it is not an RTI option; -1 after a message on a bad
 * value.  fct_cli_rti_help is their help text. */
int fct_cli_rti_option (int argc, char **argv, int *i, fct_rti_fit_opts_t *o);
const char *fct_cli_rti_help (void);

#endif
