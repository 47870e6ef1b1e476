# libfacture-worker: tile-level science (flat-field, normals, albedo,
# specular, normal filtering) and, later, the worker daemon.
add_library(fct_worker STATIC
  src/normals.c
  src/flatten.c
  src/stack.c
  src/flatfield.c
  src/fit.c
)
target_include_directories(fct_worker PUBLIC include)
target_link_libraries(fct_worker PUBLIC fct_common)

# The worker daemon: socket loop + job threads, and the
# facture-worker binary (docs/farm.md).
add_library(fct_daemon STATIC src/daemon.c src/daemon_job.c)
target_include_directories(fct_daemon PUBLIC include)
target_link_libraries(fct_daemon PUBLIC fct_worker fct_common)
# Linked only once the tile fit and the JSON reader it calls exist.
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/src/fit.c AND EXISTS ${PROJECT_SOURCE_DIR}/common/src/json.c)
  add_executable(facture-worker daemon_main.c)
  target_link_libraries(facture-worker PRIVATE fct_daemon)
endif()

# RTI fitting (rti): PTM/HSH least squares as a strip sink of the tile fit,
# leave-one-out test; the web RTI viewer page is embedded at build time.
set(FCT_VIEWER_C ${CMAKE_CURRENT_BINARY_DIR}/rti_viewer_html.c)
add_custom_command(OUTPUT ${FCT_VIEWER_C}
  COMMAND ${CMAKE_COMMAND} -DIN=${CMAKE_CURRENT_SOURCE_DIR}/web/rti-viewer.html
          -DOUT=${FCT_VIEWER_C} -DNAME=fct_rti_viewer_html -P ${CMAKE_CURRENT_SOURCE_DIR}/web/embed.cmake
  DEPENDS web/rti-viewer.html web/embed.cmake
  COMMENT "Embedding the RTI viewer page")
target_sources(fct_worker PRIVATE src/rti_fit.c src/rti_kernels.c src/rti_out.c ${FCT_VIEWER_C})
# -O3: GCC vectorises the per-pixel products only there (see the fit's note).
set_source_files_properties(src/rti_fit.c src/rti_kernels.c PROPERTIES COMPILE_OPTIONS "-O3;-fno-trapping-math;-fno-math-errno")

# The per-pixel kernels (fit): -O3 so GCC vectorises the loops over pixels
# (at -O2 its cheap cost model vectorises none of them), and no errno /
# trapping-math so conditional selects can be if-converted.  IEEE results
# are unchanged (no -ffast-math).
set_source_files_properties(src/normals.c src/stack.c src/flatten.c src/flatfield.c
  PROPERTIES COMPILE_OPTIONS "-O3;-fno-trapping-math;-fno-math-errno")
