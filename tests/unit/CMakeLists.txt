# One line per module: fct_unit_test(<module> <libraries>).
fct_unit_test(err fct_common)
fct_unit_test(args fct_common)
fct_unit_test(alloc fct_common)
fct_unit_test(color fct_common)
fct_unit_test(fs fct_common)
fct_unit_test(pool fct_common)
fct_unit_test(curve fct_common)
fct_unit_test(normals fct_worker)
fct_unit_test(blobcache fct_common)
fct_unit_test(image fct_common)
fct_unit_test(proto fct_common)
fct_unit_test(lp fct_common)
fct_unit_test(json fct_common)
fct_unit_test(dome fct_common)
fct_unit_test(rti fct_common)
fct_unit_test(flatten fct_worker)
fct_unit_test(flatfield fct_worker)
fct_unit_test(stack fct_worker)
fct_unit_test(rti_fit fct_worker)
fct_unit_test(journal fct_coord)
fct_unit_test(blobstore fct_coord)
# unit.image reads a truncated PNG on purpose; OpenImageIO leaks there (see
# lsan.supp).  The suppression matches a frame inside OIIO, which only the slow
# unwinder finds; the other options repeat ops/test.sh's.
set_property(TEST unit.image APPEND PROPERTY ENVIRONMENT
  "LSAN_OPTIONS=suppressions=${CMAKE_CURRENT_SOURCE_DIR}/lsan.supp:print_suppressions=0"
  "ASAN_OPTIONS=detect_leaks=1:abort_on_error=1:fast_unwind_on_malloc=0")
# RTI end to end (rti): facture rti / relight / normals as processes.
add_executable(test_rti_cli ${FCT_TESTS_DIR}/unit/test_rti_cli.c)
target_link_libraries(test_rti_cli PRIVATE fct_check fct_common)
fct_add_test(NAME integration.rti_cli LABELS integration COMMAND test_rti_cli real TIMEOUT 120)
fct_add_test(NAME integration.rti_virtual LABELS integration COMMAND test_rti_cli virtual TIMEOUT 180)
fct_unit_test(synth fct_common)
