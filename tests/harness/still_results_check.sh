#!/bin/sh
# Still-only sessions calibrate to exactly the recorded results (every
# digit): the sweeps' time offset leaves the still path untouched.
# Usage: still_results_check.sh PLANECAL_TOOL RESULTS_DIR
set -eu
tool=$1
dir=$2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for expected in "$dir"/*.json; do
  name=$(basename "$expected" .json)
  scenario=${name%-*}
  seed=${name##*-}
  "$tool" simulate --scenario "$scenario" --seed "$seed" --out "$work/session.txt"
  "$tool" calibrate --json "$work/session.txt" > "$work/result.json" 2>/dev/null || true
  if ! cmp -s "$expected" "$work/result.json"; then
    echo "$name: the result differs from $expected"
    diff "$expected" "$work/result.json" | head -20
    exit 1
  fi
  echo "$name: identical"
done
