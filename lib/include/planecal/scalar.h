// Scalar-dependent constants and tolerances, in one traits class.
#pragma once

namespace planecal {

template <typename Scalar>
struct ScalarTraits;

template <>
struct ScalarTraits<float> {
  static constexpr float kEpsilon = 1e-5f;      // general "equal" tolerance
  static constexpr float kSmallAngle = 1e-3f;   // below it, exp/log use series
  static constexpr float kPi = 3.14159265358979323846f;
};

template <>
struct ScalarTraits<double> {
  static constexpr double kEpsilon = 1e-10;
  static constexpr double kSmallAngle = 1e-6;
  static constexpr double kPi = 3.14159265358979323846;
};

}  // namespace planecal
