#!/usr/bin/env bash
# Installs every Debian 12 package that Facture's build and tests need.
# Idempotent: installs only what is missing.  Runs as root or through sudo.
# Why each library was chosen: docs/dependencies.md.
set -euo pipefail

PACKAGES=(
  build-essential cmake ninja-build pkg-config git
  libopenimageio-dev openimageio-tools libopenexr-dev
  libzmq3-dev libsqlite3-dev sqlite3 libmicrohttpd-dev
  libopenmesh-dev libfftw3-dev libssl-dev
  clang libclang-rt-14-dev
  libjpeg-dev libjpeg62-turbo-dev libjpeg-turbo-progs zlib1g-dev libpng-dev chromium
)

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
# node + npm drive the browser tests (tests/browser); a node from another
# source (nodesource) already brings npm, so ask Debian only when absent.
command -v npm >/dev/null || missing+=(nodejs npm)
[ ${#missing[@]} -eq 0 ] && exit 0

SUDO=
[ "$(id -u)" -eq 0 ] || SUDO=sudo
echo "install-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
