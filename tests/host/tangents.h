// A tangent basis of a plate normal for the host tests' own plane
// parametrisation (independent of the engine's).
#pragma once

#include <Eigen/Core>
#include <cmath>

#include "planecal/geometry.h"

namespace planecal {

inline Eigen::Matrix<double, 3, 2> Tangents(const Vec3<double>& n) {
  Vec3<double> e = Vec3<double>::UnitX();
  if (std::abs(n.x()) > 0.8) e = Vec3<double>::UnitY();
  const Vec3<double> b1 = n.cross(e).normalized();
  Eigen::Matrix<double, 3, 2> b;
  b << b1, n.cross(b1);
  return b;
}

}  // namespace planecal
