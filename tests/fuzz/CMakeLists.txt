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
