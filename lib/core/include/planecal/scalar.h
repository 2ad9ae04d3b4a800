/// \file
/// Scalar-dependent constants and tolerances, in one traits class.
#pragma once

namespace planecal {

/// Tolerances and constants for the scalar type Scalar (float or double).
template <typename Scalar>
struct ScalarTraits;

/// Single precision: tolerances loose enough for 24-bit mantissas.
template <>
struct ScalarTraits<float> {
  static constexpr float kEpsilon = 1e-5f;      ///< general "equal" tolerance
  static constexpr float kSmallAngle = 1e-3f;   ///< below it, exp/log use series
  static constexpr float kPi = 3.14159265358979323846f;  ///< pi
};

/// Double precision.
template <>
struct ScalarTraits<double> {
  static constexpr double kEpsilon = 1e-10;   ///< general "equal" tolerance
  static constexpr double kSmallAngle = 1e-6;  ///< below it, exp/log use series
  static constexpr double kPi = 3.14159265358979323846;  ///< pi
};

}  // namespace planecal
