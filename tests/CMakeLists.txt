# Tests.  Tiers are ctest labels: unit, integration, firmware, browser,
# fault, slow.  Each unit test is one program tests/unit/test_<module>.c
# built against the library it tests; exit 0 pass, 77 skip, else fail.
add_library(fct_check INTERFACE)
target_include_directories(fct_check INTERFACE ${CMAKE_CURRENT_SOURCE_DIR})

# fct_unit_test(module [libs...]): builds unit/test_<module>.c as test_<module>.
function(fct_unit_test module)
  add_executable(test_${module} unit/test_${module}.c)
  target_link_libraries(test_${module} PRIVATE fct_check ${ARGN})
  fct_add_test(NAME unit.${module} LABELS unit COMMAND test_${module})
endfunction()

fct_unit_test(err fct_common)
fct_unit_test(alloc fct_common)
