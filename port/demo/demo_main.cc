// The demo: what the library can do end to end, the same source on the host
// and on the Cortex-M images (printf reaches the host by semihosting there).
#include <cstdio>

#include "planecal/geometry.h"

namespace {

// A 6-axis arm in standard DH (lengths in mm), sized like a 3 kg payload robot.
template <typename S>
void PrintFlangePose(const char* label) {
  const planecal::DhJoint<S> arm[6] = {
      {S(0), S(-1.5707963), S(330), S(0)}, {S(260), S(0), S(0), S(-1.5707963)},
      {S(25), S(-1.5707963), S(0), S(0)},  {S(0), S(1.5707963), S(290), S(0)},
      {S(0), S(-1.5707963), S(0), S(0)},   {S(0), S(0), S(90), S(0)},
  };
  const S q[6] = {S(0.1), S(-0.3), S(0.2), S(0.05), S(0.6), S(-0.4)};
  const planecal::Result<planecal::Transform<S>> base_T_flange = planecal::ForwardKinematics<S>(arm, q);
  if (!base_T_flange.ok()) {
    std::printf("%s: forward kinematics failed: %s\n", label, planecal::StatusName(base_T_flange.status()));
    return;
  }
  const planecal::Vec3<S>& t = base_T_flange->translation;
  const planecal::Vec3<S> w = planecal::LogSO3(base_T_flange->rotation);
  std::printf("%s: flange at (%.4f, %.4f, %.4f) mm, rotation vector (%.6f, %.6f, %.6f) rad\n", label,
              static_cast<double>(t.x()), static_cast<double>(t.y()), static_cast<double>(t.z()),
              static_cast<double>(w.x()), static_cast<double>(w.y()), static_cast<double>(w.z()));
}

}  // namespace

int main() {
  PrintFlangePose<float>("float ");
  PrintFlangePose<double>("double");
  return 0;
}
