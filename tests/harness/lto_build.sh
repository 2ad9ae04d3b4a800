#!/bin/sh
# The library built and linked with link-time optimisation (-flto), as a
# firmware that uses it would: the default configuration (sweeps compiled
# out) configured afresh with CMAKE_INTERPROCEDURAL_OPTIMIZATION, its
# footprint image linked and held to a flash and a stack budget, and its
# demo firmware run under QEMU. Fails when the link fails (an -flto link
# against the archives must find every member), when the demo fails, when
# the image's flash (as scripts/footprint counts it) exceeds the budget, or
# when the deepest chain from the image's main (into which the link inlines
# Session::Solve) exceeds the stack budget (scripts/stack_bound.py on the
# call graph the link writes).
# Usage: lto_build.sh SOURCE_DIR BUILD_DIR TOOLCHAIN RUNNER MACHINE CPU FLASH_BUDGET STACK_BUDGET
set -eu
src=$1 dir=$2 toolchain=$3 runner=$4 machine=$5 cpu=$6 budget=$7 stack_budget=$8

# Linked afresh each run, so that the call graph is this link's; LDFLAGS
# joins the toolchain's linker flags (a CMAKE_EXE_LINKER_FLAGS given here
# would replace them).
rm -f "$dir"/port/cortex_m/footprint_main.elf "$dir"/port/cortex_m/footprint_main.elf*.ci
LDFLAGS=-fcallgraph-info=su "$src/tests/harness/flash_budget.sh" "$src" "$dir" "$toolchain" "$budget" \
  -DCMAKE_INTERPROCEDURAL_OPTIMIZATION=ON
cmake --build "$dir" --target planecal_demo

out=$("$runner" "$machine" "$cpu" 300 "$dir/port/demo/planecal_demo.elf" 2>&1) || {
  printf '%s\n' "$out"
  echo "lto: the demo firmware failed"
  exit 1
}
printf '%s\n' "$out"
if ! printf '%s\n' "$out" | grep -Eq '^sweeps: compiled out .* refused: capacity_exceeded'; then
  echo "lto: the demo firmware's output lacks its last session"
  exit 1
fi
python3 "$src/scripts/stack_bound.py" "$dir" --ci "$dir"/port/cortex_m/footprint_main.elf.ltrans*.ci \
  --root main --budget "$stack_budget"
