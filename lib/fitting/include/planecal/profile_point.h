/// \file
/// The point type of a laser profile, shared by the line fitter and the HAL
/// (so a laser-head backend need not include the fitter).
#pragma once

namespace planecal {

/// One profile point in the sensor frame (mm). A point without a return is
/// NaN (any non-finite coordinate marks it invalid).
template <typename S>
struct ProfilePoint {
  S x;  ///< along the laser line, mm
  S z;  ///< range, mm
};

}  // namespace planecal
