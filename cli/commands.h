/* commands.h: the verbs of the `facture` CLI.  Each verb lives in
 * cmd_<verb>.c, parses its own arguments and calls a library; it returns the
 * process exit status (fct_code_exit_status of the error, 0 on success). */
#ifndef FACTURE_CLI_COMMANDS_H
#define FACTURE_CLI_COMMANDS_H

typedef struct {
  const char *name;
  int (*run) (int argc, char **argv); /* argv[0] is the verb */
  const char *summary;
} fct_command_t;

/* The table, terminated by a {NULL} entry (facture.c). */
extern const fct_command_t FCT_COMMANDS[];

int fct_cmd_keygen (int argc, char **argv);
int fct_cmd_run (int argc, char **argv);
int fct_cmd_fit (int argc, char **argv);

#endif
