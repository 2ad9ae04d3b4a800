/// \file
/// Internal: small closed-form geometry shared by the engine and the
/// session (a basis across a direction, the major axis of a 2 x 2
/// scatter). Not part of the API.
#pragma once

#include <cmath>

#include "planecal/geometry.h"

namespace planecal {
namespace detail {

// Two unit vectors spanning the plane orthogonal to unit n.
template <typename S>
Eigen::Matrix<S, 3, 2> TangentBasis(const Vec3<S>& n) {
  Vec3<S> e = Vec3<S>::Zero();
  int i = 0;
  n.cwiseAbs().minCoeff(&i);
  e(i) = S(1);
  const Vec3<S> b1 = n.cross(e).normalized();
  Eigen::Matrix<S, 3, 2> b;
  b.col(0) = b1;
  b.col(1) = n.cross(b1);
  return b;
}

// The major axis of the symmetric [[a, b], [b, c]], not normalised (zero
// when the matrix is a multiple of the identity), without trigonometry:
// (lambda - c, b) or (b, lambda - a), lambda the larger eigenvalue, which
// *largest receives when not null.
template <typename S>
Vec2<S> MajorAxis(S a, S b, S c, S* largest = nullptr) {
  const S lambda = S(0.5) * (a + c) + std::sqrt(S(0.25) * (a - c) * (a - c) + b * b);
  if (largest != nullptr) *largest = lambda;
  return a >= c ? Vec2<S>(lambda - c, b) : Vec2<S>(b, lambda - a);
}

}  // namespace detail
}  // namespace planecal
