#!/bin/sh
# The consumer test: installs a configured planecal build into a prefix,
# builds tests/consumer against the package (and, for the host, once more
# with the source vendored by add_subdirectory), and runs the result, under
# QEMU for a Cortex-M toolchain.
# Usage: run.sh PLANECAL_BUILD_DIR WORK_DIR [TOOLCHAIN_FILE QEMU_RUNNER MACHINE CPU]
set -eu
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
  # The vendored build proves add_subdirectory works; it compiles the whole
  # library once more, so unoptimised (-O0 compiles the engine in a third of
  # the time).
  cmake -S "$here" -B "$work/vendored" -G Ninja -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG=-O0 \
    -DPLANECAL_SOURCE_DIR="$source_dir"
  cmake --build "$work/vendored" --target consumer
  run "$work/vendored/consumer"
fi
