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
