// Host proof of "no heap": counts every allocation made while library calls
// run and expects zero. malloc and friends are wrapped at link time
// (-Wl,--wrap) and the global operator new is replaced.
#include <gtest/gtest.h>

#include <cstddef>
#include <cstdlib>
#include <new>

#include "planecal/geometry.h"

namespace {
bool g_counting = false;
void* volatile g_escape = nullptr;
std::size_t g_allocations = 0;
void Count() {
  if (g_counting) ++g_allocations;
}
}  // namespace

extern "C" {
void* __real_malloc(std::size_t size);
void* __real_calloc(std::size_t n, std::size_t size);
void* __real_realloc(void* p, std::size_t size);
void* __wrap_malloc(std::size_t size) {
  Count();
  return __real_malloc(size);
}
void* __wrap_calloc(std::size_t n, std::size_t size) {
  Count();
  return __real_calloc(n, size);
}
void* __wrap_realloc(void* p, std::size_t size) {
  Count();
  return __real_realloc(p, size);
}
}

// Replacing the global operators with malloc and free is the point of this
// file; GCC at -O1 and above inlines them into gtest's `new TestClass` and
// then reports the pairing it cannot see through as mismatched.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
void* operator new(std::size_t size) {
  Count();
  void* p = __real_malloc(size == 0 ? 1 : size);
  if (p == nullptr) throw std::bad_alloc();
  return p;
}
void* operator new[](std::size_t size) { return operator new(size); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
#pragma GCC diagnostic pop

namespace planecal {
namespace {

struct CountScope {
  CountScope() {
    g_allocations = 0;
    g_counting = true;
  }
  ~CountScope() { g_counting = false; }
};

TEST(NoHeap, CounterSeesAnAllocation) {
  // The counter itself must work, or a zero below proves nothing.
  CountScope scope;
  // The allocations escape to a global, so the optimiser cannot elide them.
  g_escape = std::malloc(8);
  std::free(g_escape);
  g_escape = new int(3);
  delete static_cast<int*>(g_escape);
  EXPECT_EQ(g_allocations, 2u);
}

template <typename S>
void GeometryCalls() {
  const Vec3<S> w(S(0.2), S(-0.4), S(0.1));
  const Mat3<S> r = ExpSO3(w);
  volatile S sink = LogSO3(r).norm() + NearestRotation<S>(r * S(1.01)).determinant();
  const Result<Quat<S>> q = QuaternionFromWxyz(S(1), S(0), S(0), S(0));
  sink = sink + Slerp(*q, Quat<S>(r), S(0.3)).w();
  const DhJoint<S> joints[2] = {{S(100), S(0.5), S(10), S(0)}, {S(50), S(0), S(0), S(0.1)}};
  const S angles[2] = {S(0.3), S(-0.2)};
  sink = sink + ForwardKinematics<S>(joints, angles)->translation.norm();
  (void)sink;
}

TEST(NoHeap, GeometryAllocatesNothing) {
  CountScope scope;
  GeometryCalls<float>();
  GeometryCalls<double>();
  EXPECT_EQ(g_allocations, 0u);
}

}  // namespace
}  // namespace planecal
