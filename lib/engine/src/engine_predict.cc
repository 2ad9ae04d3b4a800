// The prediction: the information the captures held carry about the hand
// eye at a given hand eye, without a solve (Engine::Predict).
#include <cmath>
#include <limits>

#include "engine_terms.h"
#include "planecal/engine.h"
#include "small_matrix.h"

namespace planecal {

using namespace detail;

namespace {

// Eigenvalues below this fraction of the largest (of the information with
// rotation scaled by kPredictionLength) are undetermined directions (a
// sigma 300 times, in double 10^4 times, the best one's). The plates'
// elimination leaves an exactly undetermined direction an eigenvalue of
// 1e-11 to 1e-10 of the largest in both scalars (measured on the tests'
// scenes without a wrist rotation); a float capture's terms carry errors of
// about 1e-7.
template <typename S>
constexpr double kUndeterminedRatio = sizeof(S) == sizeof(float) ? 1e-5 : 1e-8;

// Components of an undetermined direction smaller than this are rounding.
constexpr double kComponentFloor = 1e-3;

}  // namespace

template <typename T>
void detail::StationInformation<T>::Reduce(Mat6<T>* h_red, TauBlock<T>* tau_red) const {
  // A plate's block is positive definite once it was seen (NaN otherwise,
  // which the caller's finiteness check catches).
  const Mat3<T> hss_inv = SolveSpd(h_ss, Mat3<T>::Identity().eval());
  const Mat63<T> k = h_cs * hss_inv;
  *h_red = h_cc;
  *h_red -= k * h_cs.transpose();
  const Vec3<T> kt = hss_inv * h_st;
  *tau_red = tau;
  tau_red->h_ct -= h_cs * kt;
  tau_red->h_tt -= h_st.dot(kt);
}

template <typename S>
Status Engine<S>::Predict(const Transform<S>& flange_T_sensor, Prediction<S>* out,
                          const ExtraCapture<S>* extra) const {
  if (!FiniteTransform(flange_T_sensor)) return Status::kBadInput;
  const Mat3<double> flange_R_sensor = flange_T_sensor.rotation.template cast<double>();
  if (!((flange_R_sensor.transpose() * flange_R_sensor - Mat3<double>::Identity()).cwiseAbs().maxCoeff() <= 1e-3)) {
    return Status::kBadInput;
  }
  // The extra capture counts only at a station the engine knows: alone at
  // a station of its own it fixes no plate.
  Capture<S> extra_capture;
  bool has_extra = false;
  if (extra != nullptr) {
    std::size_t s = 0;
    while (s < station_count_ && station_ids_[s] != extra->station_id) ++s;
    const Result<Capture<S>> made =
        Capture<S>::Make(extra->base_T_flange, extra->moments, static_cast<std::uint8_t>(s < station_count_ ? s : 0));
    if (!made.ok()) return Status::kBadInput;
    has_extra = s < station_count_;
    if (has_extra) extra_capture = *made;
  }
  *out = Prediction<S>();
  const std::size_t total = count_ + (has_extra ? 1 : 0);
  auto capture = [&](std::size_t j) -> const Capture<S>& { return j < count_ ? captures_[j] : extra_capture; };
  auto sweep_of = [&](const Capture<S>& c) -> const SweepPart<S>* {
    return c.is_sweep() ? &sweeps_[c.sweep()] : nullptr;
  };
  const S tau = config_.initial_time_offset;
  const S var_t = config_.pose_sigma_translation * config_.pose_sigma_translation;
  const S var_r = config_.pose_sigma_rotation * config_.pose_sigma_rotation;

  // The pooled point noise, as the solve's.
  S point_var = S(0);
  {
    S rss = S(0);
    S point_dof = S(0);
    for (std::size_t j = 0; j < total; ++j) {
      rss += ObserveLine(capture(j)).rss;
      point_dof += static_cast<S>(capture(j).count()) - S(2);
    }
    point_var = point_dof > S(0) ? rss / point_dof : S(0);
  }

  PredictWork& work = *ws_.template Begin<PredictWork>();
  work.info.setZero();
  work.tau.h_ct.setZero();
  work.tau.h_tt = 0.0;
  bool any_sweep = false;
  for (std::size_t s = 0; s < station_count_; ++s) {
    // The plate: the plane through the end points of the station's lines
    // (each a uniform segment: its ends sqrt(3) of its spread from its
    // mean), in the base frame through flange_T_sensor.
    std::size_t at_station = 0;
    double weight = 0.0;
    Vec3<double> origin = Vec3<double>::Zero();
    Vec3<double> sum = Vec3<double>::Zero();
    work.plane_scatter.setZero();
    Vec3<double> z_base_first = Vec3<double>::Zero();
    for (std::size_t j = 0; j < total; ++j) {
      const Capture<S>& c = capture(j);
      if (c.station() != s) continue;
      const Mat3<double> base_R_flange = c.rotation().template cast<double>();
      const Vec3<double> base_t_flange = c.translation().template cast<double>();
      const Vec2<double> mean = c.mean().template cast<double>();
      const Vec2<double> axis = c.axis().template cast<double>();
      const double n = static_cast<double>(c.count());
      const double half = std::sqrt(3.0 * std::max(static_cast<double>(c.scatter_along()), 0.0) / n);
      if (at_station == 0) z_base_first = base_R_flange * flange_R_sensor.col(2);
      for (int end = 0; end < 2; ++end) {
        const double side = end == 0 ? -1.0 : 1.0;
        const Vec3<double> p_sensor(mean.x() + side * half * axis.x(), 0.0, mean.y() + side * half * axis.y());
        const Vec3<double> p_base =
            base_R_flange * (flange_R_sensor * p_sensor + flange_T_sensor.translation.template cast<double>()) +
            base_t_flange;
        if (weight == 0.0) origin = p_base;  // differences from it keep the scatter's precision
        const Vec3<double> d = p_base - origin;
        weight += 0.5 * n;
        sum += 0.5 * n * d;
        work.plane_scatter.noalias() += 0.5 * n * d * d.transpose();
      }
      ++at_station;
    }
    if (at_station < config_.min_station_captures || at_station < 2) continue;
    const Vec3<double> mean = sum / weight;
    work.plane_scatter.noalias() -= weight * mean * mean.transpose();
    Mat3<double> plane_vectors;
    const Vec3<double> spread = SymmetricEigen3(work.plane_scatter, &plane_vectors);  // ascending
    // Collinear lines (or one line seen again) leave the plate free to turn about them.
    if (!(spread(1) > 1e-6 * spread(2))) continue;
    Vec3<double> normal = plane_vectors.col(0);
    if (normal.dot(z_base_first) > 0.0) normal = -normal;  // towards the sensor
    Plane<S> plane;
    plane.normal = normal.template cast<S>();
    plane.offset = static_cast<S>(-normal.dot(origin + mean));

    // The station's information: each capture's line weighted by the
    // inverse of its covariance (its point noise and the pose noise), in
    // double, one station at a time.
    StationInformation<double>& information = work.station;
    information.Clear();
    std::size_t used = 0;
    bool station_sweep = false;
    for (std::size_t j = 0; j < total; ++j) {
      const Capture<S>& c = capture(j);
      if (c.station() != s) continue;
      Eigen::Matrix<S, 2, 6> J_b_wrt_pose_left;
      Vec2<S> b;
      if (!PoseJacobianLeft(c, flange_T_sensor, plane, &J_b_wrt_pose_left, &b, sweep_of(c), tau)) continue;
      const ObservedLine<S> seen = ObserveLine(c);
      const S var_z = ShrunkVarZ(c, seen, point_var);
      const Mat2<S> a_t = J_b_wrt_pose_left.template leftCols<3>() * J_b_wrt_pose_left.template leftCols<3>().transpose();
      const Mat2<S> a_r =
          J_b_wrt_pose_left.template rightCols<3>() * J_b_wrt_pose_left.template rightCols<3>().transpose();
      const LineWeight<S> lw = SquareRootWeight<S>((var_z * seen.inv_hth + var_t * a_t + var_r * a_r).inverse());
      const CaptureTerms<S> t = EvaluateCapture(c, flange_T_sensor, plane, &lw, sweep_of(c), tau);
      if (!t.ok || !AllFinite(t.J_r_wrt_hand_eye_right) || !AllFinite(t.J_r_wrt_plane_tangent)) continue;
      information.Add(t, 1.0);
      if (c.is_sweep()) {
        const S scale = var_z > S(0) ? S(1) / std::sqrt(var_z) : S(0);
        const DriftTerms<S> d = EvaluateDrift(c, flange_T_sensor, plane, sweeps_[c.sweep()], scale);
        if (d.ok) information.AddDrift(d, 1.0);
        station_sweep = true;
      }
      ++used;
    }
    if (used < config_.min_station_captures || used < 2) continue;
    // The plate eliminated (a plate block that is not positive definite:
    // the captures do not fix it, and they do not count).
    Mat6<double> h_red;
    TauBlock<double> tau_red;
    information.Reduce(&h_red, &tau_red);
    if (!AllFinite(h_red) || !AllFinite(tau_red.h_ct) || !std::isfinite(tau_red.h_tt)) continue;
    work.info += h_red;
    work.tau.h_ct += tau_red.h_ct;
    work.tau.h_tt += tau_red.h_tt;
    any_sweep = any_sweep || station_sweep;
    out->captures += used;
    ++out->stations;
  }

  // The hand eye's own information: the time offset's Schur complement
  // taken out; then about the flange axes (the rotation is perturbed about
  // the sensor's) and with the rotation scaled by the lever.
  Mat6<double>& info = work.info;
  if (any_sweep && work.tau.h_tt > 0.0) info -= work.tau.h_ct * work.tau.h_ct.transpose() / work.tau.h_tt;
  Mat6<double> turn = Mat6<double>::Identity();
  turn.template topLeftCorner<3, 3>() = flange_R_sensor;
  Vec6<double> scale;
  scale << kPredictionLength, kPredictionLength, kPredictionLength, 1.0, 1.0, 1.0;
  work.cov.noalias() = turn * info * turn.transpose();
  info = scale.cwiseInverse().asDiagonal() * work.cov * scale.cwiseInverse().asDiagonal();
  info = 0.5 * (info + info.transpose()).eval();
  Mat6<double> eigen_input = info;
  if (!SymmetricEigen<double>(eigen_input.data(), 6, work.vectors.data(), work.values.data())) {
    // Not finite (a degenerate pose in the captures): nothing determined.
    work.values.setZero();
    work.vectors.setIdentity();
  }
  const double largest = work.values(0);
  const double floor = largest > 0.0 ? kUndeterminedRatio<S> * largest : std::numeric_limits<double>::infinity();
  // The pseudo-inverse over the determined directions, unscaled.
  work.cov.setZero();
  std::size_t undetermined = 0;
  for (int k = 0; k < 6; ++k) {
    if (work.values(k) > floor) {
      work.cov.noalias() += work.vectors.col(k) * work.vectors.col(k).transpose() / work.values(k);
    } else {
      ++undetermined;
    }
  }
  work.cov = scale.cwiseInverse().asDiagonal() * work.cov * scale.cwiseInverse().asDiagonal();
  out->undetermined = undetermined;
  out->weakest_direction = work.vectors.col(5).template cast<S>();
  Vec6<double> sigma = work.cov.diagonal().cwiseMax(0.0).cwiseSqrt();
  constexpr double kInf = std::numeric_limits<double>::infinity();
  // Each block's weakest: along the undetermined direction with the largest
  // part in it, else its covariance block's largest eigenvalue.
  auto weakest = [&](int block, Vec3<S>* axis, S* sigma_out) {
    double best = 0.0;
    Vec3<double> best_axis = Vec3<double>::UnitX();
    for (int k = 6 - static_cast<int>(undetermined); k < 6; ++k) {
      const Vec3<double> part = work.vectors.col(k).template segment<3>(block);
      for (int i = 0; i < 3; ++i) {
        if (std::abs(part(i)) > kComponentFloor) sigma(block + i) = kInf;
      }
      if (part.norm() > best) {
        best = part.norm();
        best_axis = part.normalized();
      }
    }
    if (best > kComponentFloor) {
      *axis = best_axis.template cast<S>();
      *sigma_out = std::numeric_limits<S>::infinity();
      return;
    }
    Mat3<double> vectors;
    const Vec3<double> values = SymmetricEigen3(Mat3<double>(work.cov.template block<3, 3>(block, block)), &vectors);
    *axis = vectors.col(2).template cast<S>();
    *sigma_out = static_cast<S>(std::sqrt(std::max(values(2), 0.0)));
  };
  weakest(0, &out->weakest_rotation_axis, &out->weakest_rotation_sigma);
  weakest(3, &out->weakest_translation_axis, &out->weakest_translation_sigma);
  out->rotation_sigma = sigma.template head<3>().template cast<S>();
  out->translation_sigma = sigma.template tail<3>().template cast<S>();
  return Status::kOk;
}

template Status Engine<float>::Predict(const Transform<float>&, Prediction<float>*, const ExtraCapture<float>*) const;
template Status Engine<double>::Predict(const Transform<double>&, Prediction<double>*,
                                        const ExtraCapture<double>*) const;

}  // namespace planecal
