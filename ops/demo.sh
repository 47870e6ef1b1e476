#!/usr/bin/env bash
# The README's main-job command: builds Facture, makes a virtual painting and
# runs what the pipeline can do on it, printing where the results are.
#
#   ops/demo.sh [OUT_DIR]        default OUT_DIR: out/demo
#   FCT_DEMO_TILES=3x2 FCT_DEMO_TILE_SIZE=1224x816 ops/demo.sh   (bigger)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/demo}
tiles=${FCT_DEMO_TILES:-2x2}
size=${FCT_DEMO_TILE_SIZE:-640x427}

ops/install-deps.sh
cmake -S . -B build -G Ninja >/dev/null
cmake --build build -j "$(nproc)"
bin=build/bin

rm -rf "$out"
mkdir -p "$out"
echo "== facture synth: a ${tiles} virtual painting of ${size} tiles"
"$bin/facture" synth "$out/capture" --tiles "$tiles" --tile-size "$size" --lights 90 --seed 1

if "$bin/facture" run --help >/dev/null 2>&1; then
  echo "== facture run: coordinator, workers and import agent in one process"
  "$bin/facture" run "$out/capture" --out "$out/results"
else
  echo "== facture fit: every tile"
  for t in "$out"/capture/tiles/*/; do
    name=$(basename "$t")
    "$bin/facture" fit "$t" --out "$out/results/tiles/$name"
  done
fi

echo
echo "Results:"
echo "  capture (photographs, LP, flat set, depth, truth): $out/capture"
for t in "$out"/results/tiles/*/; do
  echo "  $(basename "$t"): $(ls "$t" | tr '\n' ' ')"
done
echo "Open $out/results/tiles/r00_c00/normal.png to see a normal map."
