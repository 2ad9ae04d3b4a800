#!/bin/sh
# The consumer tests: "package" installs a configured planecal build into a
# prefix, builds tests/consumer against the package and runs the result,
# under QEMU for a Cortex-M toolchain; "vendored" (host) builds and runs it
# with the source added by add_subdirectory instead, compiling the library
# and the simulation once more (2 minutes and 230 CPU seconds on the 2-core
# build machine); "vendored-compile" configures that build and compiles the
# consumer's source against the vendored targets (their names, include
# directories, definitions and warnings), without building the library: the
# consumer_vendored test (4 s).
# Usage: run.sh package|vendored|vendored-compile PLANECAL_BUILD_DIR WORK_DIR [TOOLCHAIN_FILE QEMU_RUNNER MACHINE CPU]
set -eu
mode=$1
shift
build=$1 work=$2
# Runs the consumer; passes only with its report line and exit status 0.
run() {
  out=$("$@") || { printf '%s\n' "$out"; echo "consumer: exit status $?" >&2; exit 1; }
  printf '%s\n' "$out"
  printf '%s\n' "$out" | grep -q '^consumer: planecal .* record stored$' || { echo "consumer: no report" >&2; exit 1; }
}
toolchain=${3:-}
here=$(cd "$(dirname "$0")" && pwd)
source_dir=$(cd "$here/../.." && pwd)
rm -rf "$work"
if [ "$mode" = vendored ] || [ "$mode" = vendored-compile ]; then
  # Unoptimised: -O0 compiles the engine in a third of the time.
  cmake -S "$here" -B "$work/vendored" -G Ninja -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG=-O0 \
    -DPLANECAL_SOURCE_DIR="$source_dir"
  if [ "$mode" = vendored-compile ]; then
    cmake --build "$work/vendored" --target CMakeFiles/consumer.dir/main.cc.o
    exit 0
  fi
  cmake --build "$work/vendored" --target consumer
  run "$work/vendored/consumer"
  exit 0
fi
[ "$mode" = package ] || { echo "consumer: mode must be package, vendored or vendored-compile, not $mode" >&2; exit 2; }
cmake --install "$build" --prefix "$work/prefix" >/dev/null
if [ -n "$toolchain" ]; then
  runner=$4 machine=$5 cpu=$6
  cmake -S "$here" -B "$work/package" -G Ninja -DCMAKE_BUILD_TYPE=MinSizeRel \
    -DCMAKE_TOOLCHAIN_FILE="$toolchain" -DCMAKE_PREFIX_PATH="$work/prefix"
  cmake --build "$work/package"
  run "$runner" "$machine" "$cpu" 120 "$work/package/consumer.elf"
else
  cmake -S "$here" -B "$work/package" -G Ninja -DCMAKE_BUILD_TYPE=Release -DCMAKE_PREFIX_PATH="$work/prefix"
  cmake --build "$work/package"
  run "$work/package/consumer"
fi
