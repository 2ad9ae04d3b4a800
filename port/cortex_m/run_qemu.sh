#!/bin/sh
# Runs a Cortex-M image under qemu-system-arm with semihosting; the image's
# exit status becomes ours. A hang ends after TIMEOUT seconds with status 124.
# Usage: run_qemu.sh MACHINE CPU TIMEOUT_S IMAGE.elf [QEMU OPTION...]
set -u
machine=$1 cpu=$2 timeout_s=$3 image=$4
shift 4
timeout --kill-after=2 "$timeout_s" qemu-system-arm -M "$machine" -cpu "$cpu" -nographic \
  -monitor none -serial none -semihosting-config enable=on,target=native -kernel "$image" "$@"
rc=$?
if [ "$rc" -eq 124 ]; then
  echo "TIMEOUT: $image did not finish within ${timeout_s} s" >&2
fi
exit "$rc"
