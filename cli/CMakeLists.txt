# The `facture` CLI: thin verbs over the libraries.
add_executable(facture
  facture.c
  cmd_keygen.c
  cmd_fit.c
)
target_compile_definitions(facture PRIVATE FCT_VERSION="${PROJECT_VERSION}")
target_link_libraries(facture PRIVATE fct_common)
target_link_libraries(facture PRIVATE fct_worker)
# facture run (farm-edge): the embedded farm — coordinator, worker threads
# and the import agent in one process.
target_sources(facture PRIVATE cmd_run.c)
target_link_libraries(facture PRIVATE fct_coord fct_daemon fct_agent)
# RTI verbs (rti): rti, relight, normals.
target_sources(facture PRIVATE cmd_rti.c cmd_relight.c cmd_normals.c)
