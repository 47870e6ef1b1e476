# Tests.  Tiers are ctest labels: unit, integration, firmware, browser,
# fault, slow.  A test program exits 0 to pass, 77 to skip (saying why),
# anything else to fail.  Benchmarks (tests/bench) are programs, not tests.
set(FCT_TESTS_DIR ${CMAKE_CURRENT_SOURCE_DIR})
add_library(fct_check INTERFACE)
target_include_directories(fct_check INTERFACE ${CMAKE_CURRENT_SOURCE_DIR})

# fct_unit_test(module [libs...]): builds unit/test_<module>.c as test_<module>,
# registered as unit.<module>.
function(fct_unit_test module)
  add_executable(test_${module} ${FCT_TESTS_DIR}/unit/test_${module}.c)
  target_link_libraries(test_${module} PRIVATE fct_check ${ARGN})
  fct_add_test(NAME unit.${module} LABELS unit COMMAND test_${module})
endfunction()

add_subdirectory(unit)
add_subdirectory(integration)
add_subdirectory(bench)
add_subdirectory(browser)
add_subdirectory(fuzz/rti)

option(FCT_FUZZ "Build the libFuzzer targets in tests/fuzz (needs clang)" OFF)
if(FCT_FUZZ)
  add_subdirectory(fuzz)
endif()
