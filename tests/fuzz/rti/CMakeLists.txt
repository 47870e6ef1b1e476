# libFuzzer targets for the RTI readers (fuzz_rti.c) and their short runs in
# the default tests (label fuzz, a few seconds each).
#
# libFuzzer needs clang.  With -DFCT_FUZZ=ON and clang as the compiler the
# targets are built in the main build; otherwise, when clang is installed
# (ops/install-deps.sh installs it), this folder is configured again as a
# small project of its own with clang (ExternalProject), so that the
# default gcc build still builds and runs them.  The targets compile the
# reader sources directly: libFuzzer instruments what it fuzzes.
set(FCT_FUZZ_RTI_STANDALONE OFF)
if(CMAKE_SOURCE_DIR STREQUAL CMAKE_CURRENT_SOURCE_DIR)
  # --- the clang sub-build ---
  cmake_minimum_required(VERSION 3.25)
  project(fct_fuzz_rti C)
  set(FCT_FUZZ_RTI_STANDALONE ON)
  set(CMAKE_C_STANDARD 17)
  set(CMAKE_C_EXTENSIONS OFF)
  set(FCT_ROOT ${CMAKE_CURRENT_SOURCE_DIR}/../../..)
  add_compile_options(-Wall -Wextra -Werror -Wno-unused-parameter -g -O1)
  add_compile_definitions(_POSIX_C_SOURCE=200809L _DEFAULT_SOURCE)
else()
  set(FCT_ROOT ${CMAKE_SOURCE_DIR})
endif()
set(FCT_FUZZ_RTI_SRC ${FCT_ROOT}/common/src)

function(fct_rti_fuzzer name id)
  add_executable(${name} ${CMAKE_CURRENT_SOURCE_DIR}/fuzz_rti.c ${FCT_FUZZ_RTI_SRC}/err.c
                 ${FCT_FUZZ_RTI_SRC}/alloc.c ${FCT_FUZZ_RTI_SRC}/rti_io.c
                 ${FCT_FUZZ_RTI_SRC}/rti_basis.c ${ARGN})
  target_compile_definitions(${name} PRIVATE FCT_FUZZ_TARGET=${id})
  target_include_directories(${name} PRIVATE ${FCT_ROOT}/common/include ${FCT_FUZZ_RTI_SRC})
  target_compile_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined
                         -fno-sanitize-recover=undefined)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(${name} PRIVATE m)
endfunction()

if(FCT_FUZZ_RTI_STANDALONE OR (FCT_FUZZ AND CMAKE_C_COMPILER_ID MATCHES "Clang"))
  fct_rti_fuzzer(fuzz_ptm 1 ${FCT_FUZZ_RTI_SRC}/rti_ptm.c)
  fct_rti_fuzzer(fuzz_hsh 2 ${FCT_FUZZ_RTI_SRC}/rti_hsh.c)
  fct_rti_fuzzer(fuzz_webrti 3 ${FCT_FUZZ_RTI_SRC}/rti_web.c ${FCT_FUZZ_RTI_SRC}/jpeg_err.c
                 ${FCT_FUZZ_RTI_SRC}/json.c ${FCT_FUZZ_RTI_SRC}/fs.c)
  target_link_libraries(fuzz_webrti PRIVATE jpeg)
  if(FCT_FUZZ_RTI_STANDALONE)
    return()
  endif()
  set(FCT_FUZZ_RTI_BIN ${CMAKE_BINARY_DIR}/bin)
else()
  find_program(FCT_CLANG NAMES clang clang-14)
  if(NOT FCT_CLANG)
    message(STATUS "clang not found: the RTI fuzz targets are not built")
    return()
  endif()
  execute_process(COMMAND ${FCT_CLANG} --print-runtime-dir OUTPUT_VARIABLE FCT_CLANG_RT
                  OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
  file(GLOB FCT_LIBFUZZER "${FCT_CLANG_RT}/libclang_rt.fuzzer*.a")
  if(NOT FCT_LIBFUZZER)
    message(STATUS "clang has no libFuzzer runtime (libclang-rt-14-dev): the RTI fuzz targets are not built")
    return()
  endif()
  include(ExternalProject)
  set(FCT_FUZZ_RTI_BIN ${CMAKE_CURRENT_BINARY_DIR}/sub)
  ExternalProject_Add(fct_fuzz_rti
    SOURCE_DIR ${CMAKE_CURRENT_SOURCE_DIR}
    BINARY_DIR ${FCT_FUZZ_RTI_BIN}
    CMAKE_ARGS -DCMAKE_C_COMPILER=${FCT_CLANG}
    CMAKE_GENERATOR ${CMAKE_GENERATOR}
    BUILD_ALWAYS ON
    INSTALL_COMMAND ""
    BUILD_BYPRODUCTS ${FCT_FUZZ_RTI_BIN}/fuzz_ptm ${FCT_FUZZ_RTI_BIN}/fuzz_hsh
                     ${FCT_FUZZ_RTI_BIN}/fuzz_webrti)
endif()

# Short runs: 4 s each from the seeds; new inputs go to the build tree.
foreach(t ptm hsh webrti)
  set(run ${CMAKE_CURRENT_BINARY_DIR}/corpus_${t}_run)
  file(MAKE_DIRECTORY ${run})
  fct_add_test(NAME fuzz.rti_${t} LABELS fuzz
    COMMAND ${FCT_FUZZ_RTI_BIN}/fuzz_${t} -max_total_time=4 -timeout=5 -rss_limit_mb=2048
            -print_final_stats=1 ${run} ${CMAKE_CURRENT_SOURCE_DIR}/corpus_${t}
    TIMEOUT 60)
endforeach()
