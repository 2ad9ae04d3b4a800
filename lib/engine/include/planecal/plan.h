/// \file
/// Planning: the calibration a set of planned captures will give, before
/// any profile exists. A planned capture becomes the capture it would be
/// without noise (the exact line the plate shows through the nominal
/// hand-eye, with the moments its points would have, their noise in the
/// residual scatter); the engine's own Solve over such captures then
/// reports exactly the uncertainty, weakest directions and verdict the
/// solve of the recorded captures will report, to the noise of the
/// estimate. Build the planning engine with PlanningConfig(). Freestanding,
/// float and double.
#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>

#include "planecal/engine.h"
#include "planecal/geometry.h"
#include "planecal/status.h"

namespace planecal {

/// One planned capture: where the flange will stand, which plate it sees,
/// and what the profiler will deliver there.
template <typename S>
struct PlannedCapture {
  std::uint32_t station = 0;        ///< the plate's id (as Session::SetStation)
  Transform<S> base_T_flange;       ///< the planned flange pose
  std::size_t points = 800;         ///< inlier points over all the capture's profiles
  S x_min = S(-25);                 ///< visible segment of the laser line along sensor x, mm
  S x_max = S(25);                  ///< (its other end), mm
  S sigma_z = S(0.02);              ///< range noise of a point, mm
  S sigma_x = S(0.005);             ///< noise along the line, mm
};

/// The configuration of a planning engine: base (the tolerances and pose
/// noise the recording's solve will use; for robot pose noise, kGiven with
/// its levels) without the robust capture weights, which on noise-free
/// captures would act on rounding.
template <typename S>
EngineConfig<S> PlanningConfig(EngineConfig<S> base = EngineConfig<S>()) {
  base.capture_outlier_scale = std::numeric_limits<S>::infinity();
  return base;
}

/// The line fit that planned would give without noise, seen through
/// flange_T_sensor (the nominal hand-eye) on plate (base frame): its moments
/// hold the scatter the noise would leave, its line none of the noise.
/// @returns kOk, or kBadInput as AddPlannedCapture (then *fit is unchanged).
template <typename S>
Status PlannedLineFit(const PlannedCapture<S>& planned, const Transform<S>& flange_T_sensor, const Plane<S>& plate,
                      LineFit<S>* fit);

/// Adds to *engine the capture that planned would be without noise, seen
/// through flange_T_sensor (the nominal hand-eye, such as the CAD mount) on
/// plate (base frame). A failed call changes nothing.
/// @returns
/// - kOk: added.
/// - kBadInput: the laser plane does not cross the plate in front of the
///   sensor, the line is edge-on (within about 6 degrees of the range axis),
///   fewer than three points, an empty or reversed segment, a negative or
///   non-finite noise, or a pose that is no rotation.
/// - kCapacityExceeded: as Engine::AddCapture.
template <typename S>
Status AddPlannedCapture(const PlannedCapture<S>& planned, const Transform<S>& flange_T_sensor, const Plane<S>& plate,
                         Engine<S>* engine);

}  // namespace planecal
