// Internal: sine and cosine for the library's own use. In float they do not
// call libm: newlib's sinf and cosf carry an argument reduction for angles
// up to 2^127 (the Payne-Hanek tables, about 4 KB of a Cortex-M's flash),
// while planecal's angles are joint angles, rotation angles and line
// directions. Here the reduction by the nearest multiple of pi/2 is done in
// float by fused multiply-adds (pi/2 in three parts; the Cortex-M4F and M7
// have the instruction) and the reduced angle, |r| <= pi/4, goes through Taylor
// polynomials whose truncation is below 2e-9 (sine, degree 9) and 2e-10
// (cosine, degree 10), under float's 6e-8. Angles of 2^30 rad and more, and
// non-finite ones, give NaN: no such angle is meaningful, and NaN is caught
// by every finiteness check downstream. In double the standard functions.
#pragma once

#include <cmath>
#include <cstdint>
#include <limits>

namespace planecal {
namespace detail {

inline void SinCos(double x, double* s, double* c) {
  *s = std::sin(x);
  *c = std::cos(x);
}

inline void SinCos(float x, float* s, float* c) {
  if (!(std::fabs(x) < 1073741824.0f)) {  // 2^30, and NaN
    *s = std::numeric_limits<float>::quiet_NaN();
    *c = *s;
    return;
  }
  // pi/2 as the sum of three floats; each fused multiply-add's product is
  // exact, so the reduced angle carries a few of its own rounding units.
  constexpr float kTwoOverPi = 0.636619747f;
  constexpr float kHalfPi1 = 1.57079637f;
  constexpr float kHalfPi2 = -4.37113883e-8f;
  constexpr float kHalfPi3 = -1.71512451e-15f;
  const float scaled = x * kTwoOverPi;
  const std::int32_t k = static_cast<std::int32_t>(scaled < 0.0f ? scaled - 0.5f : scaled + 0.5f);
  const float kf = static_cast<float>(k);
  const float r = std::fma(-kf, kHalfPi3, std::fma(-kf, kHalfPi2, std::fma(-kf, kHalfPi1, x)));
  const float r2 = r * r;
  const float sin_r =
      r + r * r2 * (-1.0f / 6.0f + r2 * (1.0f / 120.0f + r2 * (-1.0f / 5040.0f + r2 * (1.0f / 362880.0f))));
  const float cos_r =
      1.0f + r2 * (-0.5f + r2 * (1.0f / 24.0f + r2 * (-1.0f / 720.0f + r2 * (1.0f / 40320.0f +
                                                                              r2 * (-1.0f / 3628800.0f)))));
  switch (static_cast<std::uint32_t>(k) & 3u) {
    case 0:
      *s = sin_r;
      *c = cos_r;
      break;
    case 1:
      *s = cos_r;
      *c = -sin_r;
      break;
    case 2:
      *s = -sin_r;
      *c = -cos_r;
      break;
    default:
      *s = -cos_r;
      *c = sin_r;
      break;
  }
}

// atan2 in float without libm's (its atan2f and atanf, about 800 B of a
// Cortex-M's flash): the angle of the smaller over the larger of |y| and
// |x|, a ratio in [0, 1], taken past tan(pi/8) to (a - 1) / (a + 1) about
// pi/4, through an odd polynomial in it (Cephes' coefficients for
// |a| <= tan(pi/8), a few rounding units of float), then placed in its
// octant by the signs. NaN in, NaN out; atan2(0, 0) is 0. In double the
// standard function.
inline double Atan2(double y, double x) { return std::atan2(y, x); }

inline float Atan2(float y, float x) {
  if (std::isnan(x) || std::isnan(y)) return x + y;
  const float ax = std::fabs(x);
  const float ay = std::fabs(y);
  const float big = ax > ay ? ax : ay;
  const float small = ax > ay ? ay : ax;
  float a = big > 0.0f ? small / big : 0.0f;
  if (!(a <= 1.0f)) a = 1.0f;  // both infinite
  constexpr float kQuarterPi = 0.785398163f;
  constexpr float kHalfPi = 1.57079633f;
  constexpr float kPi = 3.14159265f;
  float offset = 0.0f;
  if (a > 0.414213562f) {
    a = (a - 1.0f) / (a + 1.0f);
    offset = kQuarterPi;
  }
  const float z = a * a;
  float r = offset + (a + a * z * (-3.33329491539e-1f + z * (1.99777106478e-1f + z * (-1.38776856032e-1f +
                                                                                       z * 8.05374449538e-2f))));
  if (ay > ax) r = kHalfPi - r;
  if (std::signbit(x)) r = kPi - r;
  return std::signbit(y) ? -r : r;
}

template <typename S>
S Sin(S x) {
  S s, c;
  SinCos(x, &s, &c);
  return s;
}

}  // namespace detail
}  // namespace planecal
