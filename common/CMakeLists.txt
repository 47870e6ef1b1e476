# libfacture-common: errors, logging, allocation, image I/O, colour, LP files,
# JSON, file system, thread pool, dome geometry, the virtual painting.
# Each module adds its sources in its own block.
add_library(fct_common STATIC
  src/log.c
  src/pool.c
  src/image_load.c
  src/lp.c
  src/json.c
  src/dome.c
)
target_include_directories(fct_common PUBLIC include)
target_link_libraries(fct_common PUBLIC Threads::Threads m)

# Image I/O (docs/dependencies.md, "OpenImageIO out of start-up").
# OpenImageIO is reached only from src/image_oiio.cpp, built as a module,
# lib/facture/libfct_image_oiio.so (next to bin/ as ../lib/facture), that
# src/image_load.c loads on the first image call: a process that never
# reads or writes an image never loads OpenImageIO's ~260 libraries.
# fct_common_core holds the stateless foundations that both the binaries
# and the module link (their own copies in the module, made local by the
# version script): position-independent for that reason.  Whatever the
# adapter calls must be here (the module's link with -z defs says so); a
# file with mutable state must never be (it would exist twice).
add_library(fct_common_core STATIC src/err.c src/alloc.c src/fs.c src/color.c src/image_buf.c
  src/image_conv.c
  src/args.c)
set_target_properties(fct_common_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_compile_options(fct_common_core PRIVATE -fno-semantic-interposition)
target_include_directories(fct_common_core PUBLIC include)
target_link_libraries(fct_common_core PUBLIC m)
target_link_libraries(fct_common PUBLIC fct_common_core)

add_library(fct_image_oiio MODULE src/image_oiio.cpp src/image_entry.c)
target_link_libraries(fct_image_oiio PRIVATE fct_common_core PkgConfig::OIIO)
set(FCT_IMAGE_MAP ${CMAKE_CURRENT_SOURCE_DIR}/src/image_module.map)
set_target_properties(fct_image_oiio PROPERTIES
  LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib/facture
  LINK_DEPENDS ${FCT_IMAGE_MAP})
# One exported symbol; internal calls bound inside the module; no
# DT_NEEDED for libraries it does not use; no undefined symbol left for
# dlopen to find (except in the sanitizer builds, whose runtimes the
# binaries bring).
target_link_options(fct_image_oiio PRIVATE -Wl,--version-script=${FCT_IMAGE_MAP}
  -Wl,-Bsymbolic -Wl,--as-needed $<$<CONFIG:Dev,Release>:-Wl,-z,defs>)
set(CMAKE_MODULE_LINKER_FLAGS_ASAN "${FCT_SAN_ASAN}")
set(CMAKE_MODULE_LINKER_FLAGS_TSAN "${FCT_SAN_TSAN}")
install(TARGETS fct_image_oiio LIBRARY DESTINATION lib/facture)
target_compile_definitions(fct_common PRIVATE
  FCT_IMAGE_MODULE_INSTALLED="${CMAKE_INSTALL_PREFIX}/lib/facture/libfct_image_oiio.so")
target_link_libraries(fct_common PRIVATE ${CMAKE_DL_LIBS})
# Every binary that links fct_common gets the module built with it.
add_library(fct_image_module INTERFACE)
add_dependencies(fct_image_module fct_image_oiio)
target_link_libraries(fct_common PUBLIC fct_image_module)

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
  src/rti_web.c src/rti_file.c src/jpeg_err.c)
# The web RTI planes are written 4:4:4 through libjpeg itself (rti_web.c says why).
pkg_check_modules(JPEG REQUIRED IMPORTED_TARGET libjpeg)
target_link_libraries(fct_common PRIVATE PkgConfig::JPEG)
# Reduced-resolution JPEG reads (DCT scaling) for the flat-field model, on
# the same libjpeg and without the image module (image_jpeg.c says why).
target_sources(fct_common PRIVATE src/image_jpeg.c)

# The virtual painting (synth): surface model, cast shadows, renderer, capture
# writer (facture/synth.h, docs/synth.md).
target_sources(fct_common PRIVATE src/synth_surface.c src/synth_shadow.c src/synth_render.c
  src/synth_capture.c)

# PNG maps are written by Facture's own streaming encoder on zlib
# (src/png_write.c; docs/image-io.md has the measured reasons).
# Both backends use it: the module (for FCT_IMAGE_NATIVE=0) and
# Facture's own (below); it is stateless, so two copies are only code.
find_package(ZLIB REQUIRED)
target_sources(fct_image_oiio PRIVATE src/png_write.c)
target_link_libraries(fct_image_oiio PRIVATE ZLIB::ZLIB)

# Facture's own image backend (src/image_native.c says why): JPEG reads on
# libjpeg, PNG maps on png_write.c and uncompressed scanline EXR maps on
# OpenEXR's C library, OpenEXRCore (zlib its only dependency), so that a
# tile fit of JPEG photographs never loads the OpenImageIO module.
pkg_check_modules(OPENEXR REQUIRED IMPORTED_TARGET OpenEXR)
find_library(FCT_OPENEXR_CORE NAMES OpenEXRCore-3_1 OpenEXRCore REQUIRED)
target_sources(fct_common PRIVATE src/image_native.c src/png_write.c)
target_include_directories(fct_common PRIVATE ${OPENEXR_INCLUDE_DIRS})
target_link_libraries(fct_common PRIVATE ${FCT_OPENEXR_CORE} ZLIB::ZLIB)
