# The `facture` CLI: thin verbs over the libraries.
add_executable(facture
  facture.c
  cmd_keygen.c
  cmd_fit.c
)
target_compile_definitions(facture PRIVATE FCT_VERSION="${PROJECT_VERSION}")
target_link_libraries(facture PRIVATE fct_common)
target_link_libraries(facture PRIVATE fct_worker)
