// Heap bytes in use and their peak, for the benchmarks' memory counters: the
// benchmark binary replaces malloc and friends (heap_meter.cc) with glibc's
// own allocator plus accounting. Host benchmark binary only.
#pragma once

#include <cstddef>

namespace planecal::bench {

// Bytes currently allocated through malloc, calloc, realloc, the aligned
// allocators and (through them) operator new.
std::size_t HeapInUse();
// The largest HeapInUse() since the last ResetHeapPeak().
std::size_t HeapPeak();
void ResetHeapPeak();

}  // namespace planecal::bench
