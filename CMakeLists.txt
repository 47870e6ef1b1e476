# Facture: one build for every component; ctest runs every tier.
#
# Build variants (CMAKE_BUILD_TYPE):
#   Dev      -O1 -g, warnings are errors (the default)
#   Asan     Dev + AddressSanitizer + UndefinedBehaviorSanitizer
#   Tsan     Dev + ThreadSanitizer
#   Release  -O2, asserts off
# Test tiers are ctest labels: unit, integration, firmware, browser, fault,
# slow.  `ops/test.sh` is the one entry point.
cmake_minimum_required(VERSION 3.25)
project(facture VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_C_STANDARD 17)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_ARCHIVE_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)

if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Dev CACHE STRING "Dev, Asan, Tsan or Release" FORCE)
endif()

set(FCT_WARN -Wall -Wextra -Wshadow -Wvla -Wformat=2 -Wno-unused-parameter)
set(FCT_SAN_ASAN "-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined")
set(FCT_SAN_TSAN "-fsanitize=thread -fno-omit-frame-pointer")
foreach(lang C CXX)
  set(CMAKE_${lang}_FLAGS_DEV     "-O2 -g")
  set(CMAKE_${lang}_FLAGS_ASAN    "-O1 -g ${FCT_SAN_ASAN}")
  set(CMAKE_${lang}_FLAGS_TSAN    "-O1 -g ${FCT_SAN_TSAN}")
  set(CMAKE_${lang}_FLAGS_RELEASE "-O2 -DNDEBUG")
endforeach()
set(CMAKE_EXE_LINKER_FLAGS_ASAN "${FCT_SAN_ASAN}")
set(CMAKE_EXE_LINKER_FLAGS_TSAN "${FCT_SAN_TSAN}")
set(CMAKE_SHARED_LINKER_FLAGS_ASAN "${FCT_SAN_ASAN}")
set(CMAKE_SHARED_LINKER_FLAGS_TSAN "${FCT_SAN_TSAN}")

add_compile_options(${FCT_WARN})
if(NOT CMAKE_BUILD_TYPE STREQUAL "Release")
  add_compile_options(-Werror)
endif()
# GCC's truncation and overflow heuristics depend on the optimisation level:
# the sanitizer builds (-O1) see "may be truncated" paths that the dev build
# (-O2) proves impossible.  The dev build keeps them as errors.
if(CMAKE_BUILD_TYPE MATCHES "^(Asan|Tsan)$" AND CMAKE_C_COMPILER_ID STREQUAL "GNU")
  add_compile_options(-Wno-error=format-truncation -Wno-error=stringop-truncation
                      -Wno-error=stringop-overflow -Wno-error=maybe-uninitialized)
endif()
add_compile_definitions(_POSIX_C_SOURCE=200809L _DEFAULT_SOURCE)

find_package(PkgConfig REQUIRED)
find_package(Threads REQUIRED)
pkg_check_modules(OIIO REQUIRED IMPORTED_TARGET OpenImageIO)
pkg_check_modules(OPENEXR REQUIRED IMPORTED_TARGET OpenEXR)

enable_testing()
set(FCT_DATA_DIR "${CMAKE_SOURCE_DIR}/../shared/data" CACHE PATH
    "Real captures made by others; tests that need them skip when absent")

# fct_add_test(NAME name LABELS l... COMMAND cmd... [TIMEOUT s])
function(fct_add_test)
  cmake_parse_arguments(T "" "NAME;TIMEOUT" "LABELS;COMMAND" ${ARGN})
  add_test(NAME ${T_NAME} COMMAND ${T_COMMAND})
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 120)
  endif()
  set_tests_properties(${T_NAME} PROPERTIES LABELS "${T_LABELS}"
    TIMEOUT ${T_TIMEOUT} SKIP_RETURN_CODE 77
    ENVIRONMENT "FCT_DATA_DIR=${FCT_DATA_DIR};FCT_BIN=${CMAKE_BINARY_DIR}/bin;FCT_SRC=${CMAKE_SOURCE_DIR}")
endfunction()

add_subdirectory(common)
add_subdirectory(worker)
add_subdirectory(coordinator)
add_subdirectory(capture-agent)
add_subdirectory(cli)
add_subdirectory(tests)
