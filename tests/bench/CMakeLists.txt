# Benchmarks: programs that print ratios measured side by side in one run
# (DESIGN.md 9), not timed tests.

# bench_farm (farm): jobs/s, blob throughput against raw TCP, scaling.
# (Restored by fit after an accidental overwrite: check it is as you had it.)
add_executable(bench_farm farm.c)
target_link_libraries(bench_farm PRIVATE fct_harness fct_worker fct_common)

# fit_tile (fit): full-size tile fit against decode-only of the same JPEGs;
# a tiny smoke run under the `slow` label keeps it working.
add_executable(fit_tile fit_tile.c)
target_link_libraries(fit_tile PRIVATE fct_common)
add_dependencies(fit_tile facture)
fct_add_test(NAME bench.fit_tile_smoke LABELS slow
  COMMAND fit_tile --size 160x107 TIMEOUT 120)

# write_maps: the CPU of writing a fit's eleven maps with the settings of
# ff0a18c (EXR PIZ, libpng level 3) against the fit's current
# ones, side by side; a small smoke run under `slow` keeps it working.
pkg_check_modules(PNG REQUIRED IMPORTED_TARGET libpng)
add_executable(write_maps write_maps.c)
target_link_libraries(write_maps PRIVATE fct_common PkgConfig::PNG m)
fct_add_test(NAME bench.write_maps_smoke LABELS slow
  COMMAND write_maps --size 200x150 TIMEOUT 60)

# stack_read: the fit's read stage (fct_stack_read with flat-field,
# luminance, saturation) against 8-bit decoding of the same JPEGs, side by
# side: stack_read --capture /tmp/mid (a few seconds) or a full-size capture.
add_executable(stack_read stack_read.c)
target_link_libraries(stack_read PRIVATE fct_worker fct_common)

# rti_speed: the RTI sink's seconds of `facture rti` for a baseline
# (--baseline FACTURE, or this build's portable kernels) against this
# build, alternating, with a byte comparison of the files:
#   rti_speed --capture /tmp/mid [--baseline build/bin/facture]
add_executable(rti_speed rti_speed.c)
target_link_libraries(rti_speed PRIVATE fct_common)
add_dependencies(rti_speed facture)

# ps_kernel: the photometric-stereo kernel's versions (baseline,
# AVX2, AVX-512) side by side on a synthetic strip, against a read floor;
# checks that their outputs are identical.  A tiny smoke run under `slow`.
add_executable(ps_kernel ps_kernel.c)
target_link_libraries(ps_kernel PRIVATE fct_worker fct_common m)
fct_add_test(NAME bench.ps_kernel_smoke LABELS slow
  COMMAND ps_kernel --rows 3 --width 101 --repeat 1 TIMEOUT 60)

# run_farm: `facture run` (the embedded farm) against the same fits without
# a farm, and against another build's `facture run`, side by side:
#   run_farm --capture /tmp/full [--against OTHER/bin/facture]
add_executable(run_farm run_farm.c)
target_link_libraries(run_farm PRIVATE fct_common)
add_dependencies(run_farm facture)
