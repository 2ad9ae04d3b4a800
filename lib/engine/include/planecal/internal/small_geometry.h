/// \file
/// Internal: small closed-form geometry shared by the engine and the
/// session (a basis across a direction, the major axis of a 2 x 2
/// scatter) and a time count in S. Not part of the API.
#pragma once

#include <cmath>
#include <cstdint>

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

// A count of microseconds in S. In float, through 32 bits where it fits
// (a Cortex-M converts those in hardware; converting 64 bits links a
// software routine), else from its two halves (off by at most a rounding
// unit of S).
template <typename S>
S Microseconds(std::int64_t us) {
  if constexpr (sizeof(S) == sizeof(float)) {
    if (us >= INT32_MIN && us <= INT32_MAX) return static_cast<S>(static_cast<std::int32_t>(us));
    return static_cast<S>(static_cast<std::int32_t>(us >> 32)) * S(4294967296.0f) +
           static_cast<S>(static_cast<std::uint32_t>(us));
  } else {
    return static_cast<S>(us);
  }
}

}  // namespace detail
}  // namespace planecal
