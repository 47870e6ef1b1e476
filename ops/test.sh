#!/usr/bin/env bash
# The README's test command: installs what is missing, configures, builds
# into build/ (binaries in build/bin/) and runs ctest.
#
#   ops/test.sh                 dev build (-Werror), every tier but slow
#   ops/test.sh --asan          the same under ASan+UBSan, in build-asan/
#   ops/test.sh --tsan          the same under TSan, in build-tsan/
#   ops/test.sh --release       release build, in build-release/
#   ops/test.sh --label L       only the ctest label L (unit, integration, ...)
#   ops/test.sh --slow          include the slow tier
#   ops/test.sh --no-deps       skip the package check
set -euo pipefail
cd "$(dirname "$0")/.."

type=Dev dir=build label= exclude=slow deps=1
while [ $# -gt 0 ]; do
  case "$1" in
    --asan) type=Asan dir=build-asan ;;
    --tsan) type=Tsan dir=build-tsan ;;
    --release) type=Release dir=build-release ;;
    --label) label="$2"; shift ;;
    --slow) exclude= ;;
    --no-deps) deps=0 ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) echo "ops/test.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
  esac
  shift
done

[ "$deps" = 1 ] && ops/install-deps.sh
# The browser tests' driver (playwright-core, tests/browser/package.json).
if [ "$deps" = 1 ] && [ ! -d tests/browser/node_modules/playwright-core ] && command -v npm >/dev/null; then
  (cd tests/browser && npm install --no-audit --no-fund --silent) || echo "test.sh: npm install failed; the browser tests will skip" >&2
fi

cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE="$type" >/dev/null
cmake --build "$dir" -j "$(nproc)"

args=(--test-dir "$dir" --output-on-failure -j "$(nproc)")
[ -n "$label" ] && args+=(-L "$label")
[ -n "$exclude" ] && args+=(-LE "$exclude")
if [ "$type" = Asan ]; then
  export ASAN_OPTIONS=detect_leaks=1:abort_on_error=1
  export UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1
fi
if [ "$type" = Tsan ]; then
  export TSAN_OPTIONS="halt_on_error=1 suppressions=$PWD/tests/tsan.supp"
fi
ctest "${args[@]}"
