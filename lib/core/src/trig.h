// Internal: sine and cosine for the library's own use. In float they do not
// call libm: newlib's sinf and cosf carry an argument reduction for angles
// up to 2^127 (the Payne-Hanek tables, about 4 KB of a Cortex-M's flash),
// while planecal's angles are joint angles, rotation angles and line
// directions. Here the reduction by the nearest multiple of pi/2 is done in
// double (pi/2 in two parts, the first of 33 bits, so k * hi is exact for
// |k| < 2^20) and the reduced angle, |r| <= pi/4, goes through Taylor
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
  constexpr double kTwoOverPi = 0.6366197723675814;
  constexpr double kHalfPiHi = 1.5707963267341256;  // 33 significant bits
  constexpr double kHalfPiLo = 6.077100506506192e-11;
  const double xd = static_cast<double>(x);
  const double scaled = xd * kTwoOverPi;
  const std::int32_t k = static_cast<std::int32_t>(scaled < 0.0 ? scaled - 0.5 : scaled + 0.5);
  const double kd = static_cast<double>(k);
  const float r = static_cast<float>((xd - kd * kHalfPiHi) - kd * kHalfPiLo);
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

template <typename S>
S Sin(S x) {
  S s, c;
  SinCos(x, &s, &c);
  return s;
}

}  // namespace detail
}  // namespace planecal
