#!/bin/sh
# Fails when a linked image holds heap or exception machinery.
# Usage: check_no_heap.sh NM IMAGE.elf
set -u
nm_tool=$1 image=$2
forbidden='^(malloc|_malloc_r|free|_free_r|calloc|_calloc_r|realloc|_realloc_r|_sbrk|_sbrk_r|_Znwj|_Znaj|_ZdlPv|_ZdaPv|_ZdlPvj|_ZdaPvj|__cxa_throw|__cxa_allocate_exception|__cxa_guard_acquire|__cxa_atexit|__wrap_.*)$'
symbols=$("$nm_tool" "$image" | awk '{print $NF}') || { echo "cannot read $image"; exit 2; }
total=$(printf '%s\n' "$symbols" | wc -l)
hits=$(printf '%s\n' "$symbols" | grep -E "$forbidden" | sort -u)
if [ -n "$hits" ]; then
  echo "heap or exception symbols in $image:"
  printf '  %s\n' $hits
  exit 1
fi
echo "no heap: $total symbols in $(basename "$image"), none of malloc/free/new/delete/__cxa_throw/__cxa_allocate_exception/__cxa_guard_acquire"
