# libfacture-common: errors, logging, allocation, image I/O, colour, LP files,
# JSON, file system, thread pool, dome geometry, the virtual painting.
# Each module adds its sources in its own block.
add_library(fct_common STATIC
  src/err.c
  src/log.c
  src/alloc.c
  src/color.c
  src/fs.c
  src/pool.c
)
target_include_directories(fct_common PUBLIC include)
target_link_libraries(fct_common PUBLIC Threads::Threads m)

# Farm transport security (farm-edge): CURVE keys, allow-list, ZAP handler.
pkg_check_modules(ZMQ REQUIRED IMPORTED_TARGET libzmq)
target_sources(fct_common PRIVATE src/curve.c)
target_link_libraries(fct_common PUBLIC PkgConfig::ZMQ)
