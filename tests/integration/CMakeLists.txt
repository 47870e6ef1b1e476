# Integration and fault tests of the farm: real processes on
# loopback, driven by harness.{h,c}; each bounded in time.
add_library(fct_harness STATIC harness.c)
target_include_directories(fct_harness PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(fct_harness PUBLIC fct_check fct_common)

# fct_farm_test(name labels timeout [libs...]): farm_<name>.c -> test farm.<name>.
function(fct_farm_test name labels timeout)
  add_executable(farm_${name} farm_${name}.c)
  target_link_libraries(farm_${name} PRIVATE fct_harness Threads::Threads ${ARGN})
  fct_add_test(NAME farm.${name} LABELS ${labels} COMMAND farm_${name} TIMEOUT ${timeout})
endfunction()

fct_farm_test(checker unit 10)

# The tile fit (fit): `facture fit` as a process on prepared tiles.
# fct_fit_test(name labels timeout): fit_<name>.c -> test fit.<name>.
function(fct_fit_test name labels timeout)
  add_executable(fit_${name} fit_${name}.c)
  target_link_libraries(fit_${name} PRIVATE fct_check fct_common)
  add_dependencies(fit_${name} facture)
  fct_add_test(NAME fit.${name} LABELS ${labels} COMMAND fit_${name} TIMEOUT ${timeout})
endfunction()
fct_fit_test(bad_input integration 180)
fct_fit_test(real integration 120)
fct_fit_test(synth integration 300)
fct_fit_test(input integration 120)
fct_fit_test(write_fail integration 60)
target_link_libraries(fit_synth PRIVATE fct_worker)
fct_farm_test(noop integration 60)
fct_farm_test(blobs integration 60)
fct_farm_test(worker_kill "integration;fault" 60)
fct_farm_test(sigstop "integration;fault" 60)
fct_farm_test(coord_restart "integration;fault" 90)

# Coordinator tests: coord_<name>.c -> test coord.<name>.
function(fct_coord_test name labels timeout)
  add_executable(coord_${name} coord_${name}.c)
  target_link_libraries(coord_${name} PRIVATE fct_harness ${ARGN})
  fct_add_test(NAME coord.${name} LABELS ${labels} COMMAND coord_${name} TIMEOUT ${timeout})
endfunction()
fct_coord_test(protocol integration 60 fct_common)
fct_farm_test(security "integration;fault" 90)
fct_farm_test(fit integration 180)
fct_farm_test(run "integration;fault" 90)
fct_coord_test(crash "integration;fault" 90 fct_coord)
fct_farm_test(corrupt "integration;fault" 180)
fct_coord_test(rate integration 180 fct_common)
fct_coord_test(cli integration 240)

# The virtual painting (synth): facture synth as a process.
add_executable(synth_cli synth_cli.c)
target_link_libraries(synth_cli PRIVATE fct_check fct_common)
fct_add_test(NAME integration.synth_cli LABELS integration COMMAND synth_cli TIMEOUT 120)
fct_farm_test(sigterm "integration;fault" 60)
fct_farm_test(recall integration 60)
fct_farm_test(inputs integration 40)
fct_farm_test(forget integration 60)
fct_farm_test(disk_pause "integration;fault" 60)
fct_farm_test(journal_full "integration;fault" 60)
pkg_check_modules(TEST_SQLITE REQUIRED IMPORTED_TARGET sqlite3)
fct_farm_test(model_param integration 90 PkgConfig::TEST_SQLITE)
fct_farm_test(agent "integration;fault" 180)
