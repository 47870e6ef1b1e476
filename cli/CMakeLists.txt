# The `facture` CLI: thin verbs over the libraries.
add_executable(facture
  facture.c
  cmd_keygen.c
)
target_compile_definitions(facture PRIVATE FCT_VERSION="${PROJECT_VERSION}")
target_link_libraries(facture PRIVATE fct_common)
