#!/bin/sh
# Runs a command and passes only when it exits with EXPECTED and its output
# matches REGEX: proves that a failure mode of the target harness is caught.
# Usage: expect_exit.sh EXPECTED REGEX COMMAND...
set -u
expected=$1 regex=$2
shift 2
out=$("$@" 2>&1)
rc=$?
printf '%s\n' "$out"
if [ "$rc" -ne "$expected" ]; then
  echo "harness: expected exit $expected, got $rc"
  exit 1
fi
if ! printf '%s\n' "$out" | grep -Eq "$regex"; then
  echo "harness: output does not match /$regex/"
  exit 1
fi
echo "harness: exit $rc and /$regex/ as expected"
