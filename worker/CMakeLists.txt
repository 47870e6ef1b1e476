# libfacture-worker: tile-level science (flat-field, normals, albedo,
# specular, normal filtering) and, later, the worker daemon.
add_library(fct_worker STATIC
  src/normals.c
  src/flatten.c
)
target_include_directories(fct_worker PUBLIC include)
target_link_libraries(fct_worker PUBLIC fct_common)
