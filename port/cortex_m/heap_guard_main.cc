// The no-heap proof image: lib/ linked whole under the allocator wrap guard.
// It only has to link (and run); the guard is in the link flags.
#include "planecal/geometry.h"

int main() {
  const planecal::Vec3<float> w(0.1f, 0.2f, 0.3f);
  const planecal::Mat3<float> r = planecal::ExpSO3(w);
  return (planecal::LogSO3(r) - w).norm() < 1e-4f ? 0 : 1;
}
