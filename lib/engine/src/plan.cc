// Planned captures as the noise-free captures they would be.
#include "planecal/plan.h"

#include <cmath>

#include "planecal/line_fit.h"

namespace planecal {

template <typename S>
Status PlannedLineFit(const PlannedCapture<S>& planned, const Transform<S>& flange_T_sensor, const Plane<S>& plate,
                      LineFit<S>* out) {
  if (planned.points < 3 || !(planned.x_max > planned.x_min) || !(planned.sigma_z >= S(0)) ||
      !(planned.sigma_x >= S(0)) || !std::isfinite(planned.sigma_z) || !std::isfinite(planned.sigma_x) ||
      !std::isfinite(planned.x_min) || !std::isfinite(planned.x_max)) {
    return Status::kBadInput;
  }
  // The plate in the sensor frame: a0 x + a1 z + a2 = 0 on the laser plane y = 0.
  const Transform<S> base_T_sensor = planned.base_T_flange * flange_T_sensor;
  const S a0 = plate.normal.dot(base_T_sensor.rotation.col(0));
  const S a1 = plate.normal.dot(base_T_sensor.rotation.col(2));
  const S a2 = plate.normal.dot(base_T_sensor.translation) + plate.offset;
  if (!(std::abs(a1) > S(0.1) * std::sqrt(a0 * a0 + a1 * a1))) return Status::kBadInput;  // edge-on
  const S slope = -a0 / a1;
  const S intercept = -a2 / a1;
  const S x_mid = (planned.x_min + planned.x_max) / S(2);
  const S z_mid = intercept + slope * x_mid;
  // In front of the sensor at both ends of the segment.
  if (!(intercept + slope * planned.x_min > S(0)) || !(intercept + slope * planned.x_max > S(0))) {
    return Status::kBadInput;
  }
  // Moments of `points` evenly spread points on the line: along it the
  // spread of a uniform segment; across it the scatter their noise leaves
  // after a line fit, (n - 2) sigma_perp^2, where sigma_perp^2 is the
  // range and along-line noise projected on the line's normal.
  const S n = static_cast<S>(planned.points);
  const S length = planned.x_max - planned.x_min;
  const S grade = S(1) + slope * slope;
  const S along = n * length * length * grade / S(12) * (n + S(1)) / (n - S(1));
  const S sigma_perp2 =
      (planned.sigma_z * planned.sigma_z + slope * slope * planned.sigma_x * planned.sigma_x) / grade;
  Mat2<S> frame_scatter;
  frame_scatter << along, S(0), S(0), (n - S(2)) * sigma_perp2;
  const S norm = std::sqrt(grade);
  const Vec2<S> axis(S(1) / norm, slope / norm);
  LineFit<S> fit;
  fit.moments = Moments<S>::FromParts(planned.points, Vec2<S>(x_mid, z_mid), axis, frame_scatter);
  fit.sigma = std::sqrt(sigma_perp2);
  fit.counts.valid = planned.points;
  fit.counts.inliers = planned.points;
  *out = fit;
  return Status::kOk;
}

template <typename S>
Status AddPlannedCapture(const PlannedCapture<S>& planned, const Transform<S>& flange_T_sensor, const Plane<S>& plate,
                         Engine<S>* engine) {
  LineFit<S> fit;
  const Status status = PlannedLineFit(planned, flange_T_sensor, plate, &fit);
  if (status != Status::kOk) return status;
  return engine->AddCapture(planned.station, planned.base_T_flange, fit);
}

template Status PlannedLineFit<float>(const PlannedCapture<float>&, const Transform<float>&, const Plane<float>&,
                                      LineFit<float>*);
template Status PlannedLineFit<double>(const PlannedCapture<double>&, const Transform<double>&, const Plane<double>&,
                                       LineFit<double>*);
template Status AddPlannedCapture<float>(const PlannedCapture<float>&, const Transform<float>&, const Plane<float>&,
                                         Engine<float>*);
template Status AddPlannedCapture<double>(const PlannedCapture<double>&, const Transform<double>&,
                                          const Plane<double>&, Engine<double>*);

}  // namespace planecal
