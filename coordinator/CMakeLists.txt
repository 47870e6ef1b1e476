# The coordinator: journal (SQLite), blob store, scheduler and
# the ROUTER loop in libfct_coord; facture-coordinator is a thin main.
pkg_check_modules(SQLITE REQUIRED IMPORTED_TARGET sqlite3)
add_library(fct_coord STATIC
  src/journal.c
  src/journal_status.c
  src/blobstore.c
  src/config.c
  src/coord.c
  src/coord_handlers.c
  src/client.c
)
target_include_directories(fct_coord PUBLIC include)
target_link_libraries(fct_coord PUBLIC fct_common PkgConfig::SQLITE)

add_executable(facture-coordinator main.c)
target_link_libraries(facture-coordinator PRIVATE fct_coord)
