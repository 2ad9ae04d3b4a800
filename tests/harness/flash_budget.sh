#!/bin/sh
# The default configuration's footprint image (port/cortex_m/footprint_main.cc,
# calibration from motion compiled out) configured afresh in BUILD_DIR with
# the given extra CMake arguments, built, and its library flash (as
# scripts/footprint counts it: .text + .ARM.exidx + .init_array + .data,
# less the empty image's) held to BUDGET bytes.
# Usage: flash_budget.sh SOURCE_DIR BUILD_DIR TOOLCHAIN BUDGET [CMAKE_ARG...]
set -eu
src=$1 dir=$2 toolchain=$3 budget=$4
shift 4

cmake -S "$src" -B "$dir" -G Ninja -DCMAKE_TOOLCHAIN_FILE="$toolchain" -DCMAKE_BUILD_TYPE=MinSizeRel \
  -DBUILD_TESTING=OFF "$@" >/dev/null
cmake --build "$dir" --target footprint_main footprint_empty

flash() {
  arm-none-eabi-size -A "$1" | awk '
    $1 == ".text" || $1 == ".ARM.exidx" || $1 == ".init_array" || $1 == ".data" { flash += $2 }
    END { print flash }'
}
main=$(flash "$dir/port/cortex_m/footprint_main.elf")
empty=$(flash "$dir/port/cortex_m/footprint_empty.elf")
lib=$((main - empty))
echo "flash: library $lib B (footprint_main $main B - footprint_empty $empty B), budget $budget B"
if [ "$lib" -gt "$budget" ]; then
  echo "flash: $lib B exceeds the budget of $budget B"
  exit 1
fi
