# The `facture` CLI: thin verbs over the libraries.
add_executable(facture
  facture.c
  cmd_keygen.c
  cmd_fit.c
)
target_compile_definitions(facture PRIVATE FCT_VERSION="${PROJECT_VERSION}")
target_link_libraries(facture PRIVATE fct_common)
target_link_libraries(facture PRIVATE fct_worker)
# facture run: the embedded farm — coordinator, worker threads
# and the import agent in one process.
target_sources(facture PRIVATE cmd_run.c)
target_link_libraries(facture PRIVATE fct_coord fct_daemon fct_agent)
# RTI verbs (rti): rti, relight, normals.
target_sources(facture PRIVATE cmd_rti.c cmd_relight.c cmd_normals.c)
# Farm client verbs: submit, status, watch, cancel, retry, fetch.
target_sources(facture PRIVATE cmd_submit.c cmd_status.c cmd_watch.c cmd_cancel_retry.c
  cmd_fetch.c client_args.c)
target_link_libraries(facture PRIVATE fct_coord fct_agent)
# The virtual painting (synth).
target_sources(facture PRIVATE cmd_synth.c)
