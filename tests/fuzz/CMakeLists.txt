# libFuzzer targets (option FCT_FUZZ; needs clang).  Each fuzz_<x>.c is a
# program in build/bin; the corpus beside it seeds it.  Crashing inputs go
# into the corpus with the fix (STYLE.md 13).
if(NOT CMAKE_C_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "FCT_FUZZ needs clang: -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++")
endif()
# proto.c is compiled in again so that libFuzzer instruments it for coverage.
add_executable(fuzz_proto fuzz_proto.c ${CMAKE_SOURCE_DIR}/common/src/proto.c)
target_compile_options(fuzz_proto PRIVATE -fsanitize=fuzzer,address,undefined)
target_link_options(fuzz_proto PRIVATE -fsanitize=fuzzer,address,undefined)
target_link_libraries(fuzz_proto PRIVATE fct_common)

# LP and JSON parsers (owner: common).  Each gets a short deterministic run
# in ctest (label unit): 20 000 inputs from its seed corpus, new units going
# to a scratch folder in the build tree, never into the checked-in corpus.
foreach(t lp json)
  add_executable(fuzz_${t} fuzz_${t}.c ${CMAKE_SOURCE_DIR}/common/src/${t}.c)
  target_compile_options(fuzz_${t} PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_options(fuzz_${t} PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(fuzz_${t} PRIVATE fct_common)
  file(MAKE_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/work_${t})
  fct_add_test(NAME unit.fuzz_${t} LABELS unit TIMEOUT 120
    COMMAND fuzz_${t} -runs=20000 -seed=1 -max_len=4096
            ${CMAKE_CURRENT_BINARY_DIR}/work_${t} ${CMAKE_CURRENT_SOURCE_DIR}/corpus_${t})
endforeach()
