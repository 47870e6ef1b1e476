# Integration and fault tests of the farm (farm-edge): real processes on
# loopback, driven by harness.{h,c}; each bounded in time.
add_library(fct_harness STATIC harness.c)
target_include_directories(fct_harness PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(fct_harness PUBLIC fct_check)

# fct_farm_test(name labels timeout [libs...]): farm_<name>.c -> test farm.<name>.
function(fct_farm_test name labels timeout)
  add_executable(farm_${name} farm_${name}.c)
  target_link_libraries(farm_${name} PRIVATE fct_harness ${ARGN})
  fct_add_test(NAME farm.${name} LABELS ${labels} COMMAND farm_${name} TIMEOUT ${timeout})
endfunction()

fct_farm_test(checker unit 10)
