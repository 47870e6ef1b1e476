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
  src/image_oiio.cpp
  src/lp.c
  src/json.c
  src/dome.c
)
target_include_directories(fct_common PUBLIC include)
target_link_libraries(fct_common PUBLIC Threads::Threads m)
# OpenImageIO is reached only from src/image_oiio.cpp (the one C++ file).
target_link_libraries(fct_common PRIVATE PkgConfig::OIIO)

# Farm transport security: CURVE keys, allow-list, ZAP handler.
pkg_check_modules(ZMQ REQUIRED IMPORTED_TARGET libzmq)
target_sources(fct_common PRIVATE src/curve.c)
target_link_libraries(fct_common PUBLIC PkgConfig::ZMQ)

# Farm protocol codec and SHA-256: docs/protocol.md.
pkg_check_modules(CRYPTO REQUIRED IMPORTED_TARGET libcrypto)
target_sources(fct_common PRIVATE src/proto.c src/sha256.c)
target_link_libraries(fct_common PUBLIC PkgConfig::CRYPTO)

# Farm blob client and worker blob cache.
target_sources(fct_common PRIVATE src/blobclient.c)

# RTI files (rti): PTM, HSH .rti, web RTI, relighting and normals from
# coefficients (reference/rti-formats.md).
target_sources(fct_common PRIVATE src/rti_io.c src/rti_basis.c src/rti_ptm.c src/rti_hsh.c
  src/rti_web.c src/rti_file.c)
# The web RTI planes are written 4:4:4 through libjpeg itself (rti_web.c says why).
pkg_check_modules(JPEG REQUIRED IMPORTED_TARGET libjpeg)
target_link_libraries(fct_common PRIVATE PkgConfig::JPEG)

# The virtual painting (synth): surface model, cast shadows, renderer, capture
# writer (facture/synth.h, docs/synth.md).
target_sources(fct_common PRIVATE src/synth_surface.c src/synth_shadow.c src/synth_render.c
  src/synth_capture.c)

# PNG maps are written by Facture's own streaming encoder on zlib
# (src/png_write.c; docs/image-io.md has the measured reasons).
find_package(ZLIB REQUIRED)
target_sources(fct_common PRIVATE src/png_write.c)
target_link_libraries(fct_common PRIVATE ZLIB::ZLIB)
