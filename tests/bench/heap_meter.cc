// malloc interposition for the benchmarks' peak-memory counters (glibc):
// every allocation goes to __libc_* and its usable size is counted.
#include "heap_meter.h"

#include <malloc.h>

#include <atomic>
#include <cerrno>
#include <cstdlib>

extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* __libc_memalign(std::size_t, std::size_t);
void __libc_free(void*);
}

namespace {

std::atomic<std::size_t> g_in_use{0};
std::atomic<std::size_t> g_peak{0};

void* Count(void* p) {
  if (p != nullptr) {
    const std::size_t now = g_in_use.fetch_add(malloc_usable_size(p)) + malloc_usable_size(p);
    std::size_t peak = g_peak.load();
    while (now > peak && !g_peak.compare_exchange_weak(peak, now)) {
    }
  }
  return p;
}

void Uncount(void* p) {
  if (p != nullptr) g_in_use.fetch_sub(malloc_usable_size(p));
}

}  // namespace

extern "C" {

void* malloc(std::size_t size) { return Count(__libc_malloc(size)); }
void* calloc(std::size_t n, std::size_t size) { return Count(__libc_calloc(n, size)); }
void free(void* p) {
  Uncount(p);
  __libc_free(p);
}
void* realloc(void* p, std::size_t size) {
  const std::size_t old = p != nullptr ? malloc_usable_size(p) : 0;
  void* q = __libc_realloc(p, size);
  if (q == nullptr && size != 0) return nullptr;  // p is untouched and still counted
  g_in_use.fetch_sub(old);
  return Count(q);
}
void* memalign(std::size_t alignment, std::size_t size) { return Count(__libc_memalign(alignment, size)); }
void* aligned_alloc(std::size_t alignment, std::size_t size) { return Count(__libc_memalign(alignment, size)); }
int posix_memalign(void** out, std::size_t alignment, std::size_t size) {
  void* p = Count(__libc_memalign(alignment, size));
  if (p == nullptr) return ENOMEM;
  *out = p;
  return 0;
}

}  // extern "C"

namespace planecal::bench {

std::size_t HeapInUse() { return g_in_use.load(); }
std::size_t HeapPeak() { return g_peak.load(); }
void ResetHeapPeak() { g_peak.store(g_in_use.load()); }

}  // namespace planecal::bench
