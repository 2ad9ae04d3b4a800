// What every fuzz target checks of a calibration that reports success.
#pragma once

#include <cmath>
#include <cstdlib>

#include "planecal/engine.h"

namespace planecal::fuzz {

// Aborts (a finding) when a calibration with status ok holds a NaN or Inf.
template <typename S>
void RequireFinite(const Calibration<S>& c) {
  const bool finite = c.flange_T_sensor.rotation.allFinite() && c.flange_T_sensor.translation.allFinite() &&
                      c.rotation_sigma.allFinite() && c.translation_sigma.allFinite() &&
                      std::isfinite(static_cast<double>(c.residual_rms));
  if (!finite) std::abort();
  for (std::size_t s = 0; s < c.station_count; ++s) {
    if (!c.planes[s].normal.allFinite() || !std::isfinite(static_cast<double>(c.planes[s].offset))) std::abort();
  }
}

}  // namespace planecal::fuzz
