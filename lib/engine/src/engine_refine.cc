// The refinement: Levenberg-Marquardt on per-capture moments with the
// stations eliminated by a Schur complement, pose-noise weighting and the
// cluster-robust covariance.
#include "planecal/engine.h"

#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <limits>

#include "engine_terms.h"
#include "small_matrix.h"
#include "planecal/scalar.h"

namespace planecal {

// The engine's internals: engine_terms.h and engine_workspace.h.
using namespace detail;

template <typename T>
void detail::NormalEquations<T>::Reduce(T mu, std::size_t station_count, Mat6<T>* h_red, Vec6<T>* g_red,
                                        Mat3<T>* hss_inv) const {
  *h_red = h_cc;
  h_red->diagonal() += mu * (h_cc.diagonal().array() + T(1e-9)).matrix();
  *g_red = g_c;
  for (std::size_t s = 0; s < station_count; ++s) {
    Mat3<T> hss = stations[s].h_ss;
    hss.diagonal() += mu * (stations[s].h_ss.diagonal().array() + T(1e-9)).matrix();
    // A plate's block is positive definite once it was seen (NaN otherwise,
    // which the finiteness checks of the step and the covariance catch).
    hss_inv[s] = SolveSpd(hss, Mat3<T>::Identity().eval());
    const Mat63<T> k = stations[s].h_cs * hss_inv[s];
    *h_red -= k * stations[s].h_cs.transpose();
    *g_red -= k * stations[s].g_s;
  }
}

template <typename S>
Status Engine<S>::Refine(Calibration<S>* cal) const {
  detail::RefineWork<S>& work = *ws_.template Begin<detail::RefineWork<S>>();
  Transform<S> flange_T_sensor = cal->flange_T_sensor;
  Plane<S>* planes = work.planes;
  for (std::size_t s = 0; s < station_count_; ++s) planes[s] = cal->planes[s];
  S* weights = work.weights;
  S* scratch = work.scratch;
  RefineSteps<S>& steps = *work.template Begin<RefineSteps<S>>();
  NormalEquations<S>& normal = steps.normal;

  // Pose-noise weighting (method.md): each capture's line b carries the
  // point noise sigma_pt^2 (H^T H)^-1 plus the robot's pose error projected
  // onto it, J_pose Sigma_pose J_pose^T, and is weighted by the inverse.
  const bool pose_weighted = config_.pose_noise != PoseNoise::kIgnore;
  LineWeight<S>* line_weight = work.line_weight;
  auto weight_of = [&](std::size_t j) -> const LineWeight<S>* { return pose_weighted ? &line_weight[j] : nullptr; };
  S point_var = S(0);
  if (pose_weighted) {
    S rss = S(0);
    S dof = S(0);
    for (std::size_t j = 0; j < count_; ++j) {
      rss += ObserveLine(captures_[j]).rss;
      dof += static_cast<S>(captures_[j].count()) - S(2);
    }
    point_var = dof > S(0) ? rss / dof : S(0);
  }
  S var_t = config_.pose_noise == PoseNoise::kGiven ? config_.pose_sigma_translation * config_.pose_sigma_translation
                                                    : S(1e-4);   // (0.01 mm)^2 to start the estimate
  S var_r = config_.pose_noise == PoseNoise::kGiven ? config_.pose_sigma_rotation * config_.pose_sigma_rotation
                                                    : S(3e-10);  // (0.001 deg)^2
  // The covariance of capture j's line at the current state.
  auto line_cov = [&](std::size_t j, Mat2<S>* c0, Mat2<S>* a_t, Mat2<S>* a_r, Vec2<S>* e) -> bool {
    const Capture<S>& c = captures_[j];
    Eigen::Matrix<S, 2, 6> J_b_wrt_pose_left;
    Vec2<S> b;
    if (!PoseJacobianLeft(c, flange_T_sensor, planes[c.station()], &J_b_wrt_pose_left, &b)) return false;
    const ObservedLine<S> seen = ObserveLine(c);
    *e = b - seen.b;
    *c0 = point_var * seen.inv_hth;
    *a_t = J_b_wrt_pose_left.template leftCols<3>() * J_b_wrt_pose_left.template leftCols<3>().transpose();
    *a_r = J_b_wrt_pose_left.template rightCols<3>() * J_b_wrt_pose_left.template rightCols<3>().transpose();
    return true;
  };
  // Sigma_pose by a variance-component (REML-like fixed-point) estimate from
  // the between-capture residuals, then each capture's weight.
  auto update_line_weights = [&]() {
    if (!pose_weighted) return;
    const S observations = S(2) * static_cast<S>(count_);
    const S params = S(6) + S(3) * static_cast<S>(station_count_);
    const S dof_factor = observations > params ? observations / (observations - params) : S(1);
    Mat2<S> c0, a_t, a_r;
    Vec2<S> e;
    // Warm-started from the previous iteration's level, a few rounds suffice.
    for (int round = 0; round < (config_.pose_noise == PoseNoise::kEstimate ? 3 : 0); ++round) {
      S num_t = S(0), den_t = S(0), num_r = S(0), den_r = S(0);
      for (std::size_t j = 0; j < count_; ++j) {
        if (!line_cov(j, &c0, &a_t, &a_r, &e)) continue;
        const Mat2<S> w = (c0 + var_t * a_t + var_r * a_r).inverse();
        const Vec2<S> we = w * e;
        const S cw = weights[j];
        num_t += cw * we.dot(a_t * we);
        den_t += cw * (w * a_t).trace();
        num_r += cw * we.dot(a_r * we);
        den_r += cw * (w * a_r).trace();
      }
      if (den_t > S(0)) var_t = std::min(var_t * dof_factor * num_t / den_t, S(100));
      if (den_r > S(0)) var_r = std::min(var_r * dof_factor * num_r / den_r, S(3e-4));
      if (!(var_t >= S(0))) var_t = S(0);
      if (!(var_r >= S(0))) var_r = S(0);
    }
    for (std::size_t j = 0; j < count_; ++j) {
      LineWeight<S>& lw = line_weight[j];
      lw = LineWeight<S>();
      if (!line_cov(j, &c0, &a_t, &a_r, &e)) continue;
      const Mat2<S> w = (c0 + var_t * a_t + var_r * a_r).inverse();
      lw.l00 = std::sqrt(std::max(w(0, 0), S(0)));
      lw.l10 = lw.l00 > S(0) ? w(1, 0) / lw.l00 : S(0);
      lw.l11 = std::sqrt(std::max(w(1, 1) - lw.l10 * lw.l10, S(0)));
    }
  };

  // Weighted cost at a trial state (the weights stay those of the current one).
  auto cost_at = [&](const Transform<S>& x, const Plane<S>* p, const S* w) -> S {
    S total = S(0);
    for (std::size_t j = 0; j < count_; ++j) {
      const CaptureTerms<S> t = EvaluateCapture(captures_[j], x, p[captures_[j].station()], weight_of(j));
      if (!t.ok) return std::numeric_limits<S>::infinity();
      total += w[j] * t.r.squaredNorm();
    }
    return total;
  };
  // Cauchy weights on whole captures from their cost at the current state
  // (per point, or per capture when pose-weighted), against the median.
  for (std::size_t j = 0; j < count_; ++j) weights[j] = S(1);
  auto update_weights = [&]() {
    update_line_weights();
    for (std::size_t j = 0; j < count_; ++j) {
      const CaptureTerms<S> t = EvaluateCapture(captures_[j], flange_T_sensor, planes[captures_[j].station()], weight_of(j));
      const S per = pose_weighted ? S(1) : static_cast<S>(captures_[j].count());
      scratch[j] = t.ok ? t.r.squaredNorm() / per : S(0);
      weights[j] = scratch[j];
      // NaN ranks last for the median (the selection needs ordered values).
      if (!(scratch[j] <= std::numeric_limits<S>::max())) scratch[j] = std::numeric_limits<S>::infinity();
    }
    const S median = SelectKth<S>(scratch, static_cast<std::uint32_t>(count_), static_cast<std::uint32_t>(count_ / 2));
    const S scale = config_.capture_outlier_scale * (median > S(0) ? median : S(1));
    for (std::size_t j = 0; j < count_; ++j) weights[j] = S(1) / (S(1) + weights[j] / scale);
  };
  // Normal equations and the weighted cost at the current state, from one
  // evaluation of each capture; infinite when a capture cannot be evaluated.
  auto build = [&]() -> S {
    S total = S(0);
    normal.Clear(station_count_);
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const CaptureTerms<S> t = EvaluateCapture(c, flange_T_sensor, planes[c.station()], weight_of(j));
      if (!t.ok) return std::numeric_limits<S>::infinity();
      total += weights[j] * t.r.squaredNorm();
      normal.Add(t, c.station(), weights[j]);
    }
    return total;
  };

  S mu = S(1e-4);
  std::size_t iter = 0;
  bool converged = false;
  for (; iter < config_.max_iterations && !converged; ++iter) {
    update_weights();
    const S cost = build();
    if (!std::isfinite(cost)) return Status::kNotConverged;
    bool accepted = false;
    for (int attempt = 0; attempt < 12 && !accepted; ++attempt) {
      // Damped, Schur-reduced system.
      Mat6<S> h_red;
      Vec6<S> g_red;
      Mat3<S>* hss_inv = steps.hss_inv;
      normal.Reduce(mu, station_count_, &h_red, &g_red, hss_inv);
      const Vec6<S> dc = -SolveSpd(h_red, g_red);
      if (!AllFinite(dc)) {
        mu *= S(10);
        continue;
      }
      Transform<S> flange_T_sensor_new = flange_T_sensor;
      flange_T_sensor_new.rotation = flange_T_sensor.rotation * ExpSO3<S>(dc.template head<3>());
      flange_T_sensor_new.translation = flange_T_sensor.translation + dc.template tail<3>();
      Plane<S>* planes_new = steps.planes_new;
      for (std::size_t s = 0; s < station_count_; ++s) {
        const Vec3<S> ds = -hss_inv[s] * (normal.stations[s].g_s + normal.stations[s].h_cs.transpose() * dc);
        planes_new[s].normal = (planes[s].normal + TangentBasis(planes[s].normal) * ds.template head<2>()).normalized();
        planes_new[s].offset = planes[s].offset + ds(2);
      }
      const S new_cost = cost_at(flange_T_sensor_new, planes_new, weights);
      if (std::isfinite(new_cost) && new_cost <= cost) {
        const S decrease = cost - new_cost;
        flange_T_sensor = flange_T_sensor_new;
        for (std::size_t s = 0; s < station_count_; ++s) planes[s] = planes_new[s];
        mu = std::max(mu / S(3), S(1e-12));
        accepted = true;
        if (decrease <= ScalarTraits<S>::kEpsilon * S(1e-2) * cost || dc.norm() < ScalarTraits<S>::kEpsilon * S(1e-3)) {
          converged = true;
        }
      } else {
        mu *= S(4);
      }
    }
    if (!accepted) converged = true;  // no step improves: at the minimum to rounding
  }

  // Uncertainty: cluster-robust sandwich of the Schur-reduced problem, one
  // cluster per capture (all points of a capture share one pose error).
  // Accumulated in double whatever S is: each capture's reduced gradient is
  // a difference of nearly equal terms, which float does not resolve.
  update_weights();
  // The iterations' terms are dead from here: `normal` and `steps` must not be used below.
  RefineCovariance& covariance = *work.template Begin<RefineCovariance>();
  NormalEquations<double>& normal_d = covariance.normal;
  normal_d.Clear(station_count_);
  for (std::size_t j = 0; j < count_; ++j) {
    const Capture<S>& c = captures_[j];
    const CaptureTerms<S> t = EvaluateCapture(c, flange_T_sensor, planes[c.station()], weight_of(j));
    if (t.ok) normal_d.Add(t, c.station(), static_cast<double>(weights[j]));
  }
  Mat6<double> h_red;
  Vec6<double> g_red;
  Mat3<double>* hss_inv = covariance.hss_inv;
  normal_d.Reduce(0.0, station_count_, &h_red, &g_red, hss_inv);
  Mat6<double> meat = Mat6<double>::Zero();
  double point_cost = 0.0;
  double points = 0.0;
  for (std::size_t j = 0; j < count_; ++j) {
    const Capture<S>& c = captures_[j];
    const CaptureTerms<S> t = EvaluateCapture(c, flange_T_sensor, planes[c.station()], weight_of(j));
    if (!t.ok) continue;
    const Vec3<double> r = t.r.template cast<double>();
    // The residual in millimetres (moment form) for the reported RMS.
    const Vec3<double> r_mm =
        pose_weighted ? EvaluateCapture(c, flange_T_sensor, planes[c.station()]).r.template cast<double>() : r;
    const Vec6<double> gj =
        static_cast<double>(weights[j]) *
        (t.J_r_wrt_hand_eye_right.template cast<double>().transpose() * r -
         normal_d.stations[c.station()].h_cs * (hss_inv[c.station()] * (t.J_r_wrt_plane_tangent.template cast<double>().transpose() * r)));
    meat += gj * gj.transpose();
    point_cost += r_mm.squaredNorm();
    points += static_cast<double>(c.count());
  }
  // Not positive definite (an undetermined direction): NaN, caught below.
  const Mat6<double> h_inv = SolveSpd(h_red, Mat6<double>::Identity().eval());
  // CR1 small-sample correction: the captures' residuals have given up
  // 6 + 3 per station degrees of freedom to the fit, which the plain
  // sandwich ignores (it then understates sigma by 20-30 % at 77 captures).
  const double clusters = static_cast<double>(count_);
  const double params = 6.0 + 3.0 * static_cast<double>(station_count_);
  const double small_sample = clusters > params ? clusters / (clusters - params) : 1.0;
  const Mat6<double> cov = small_sample * (h_inv * meat * h_inv);
  // Rotation perturbation is about the sensor axes; report about the flange axes.
  const Mat3<double> flange_R_sensor = flange_T_sensor.rotation.template cast<double>();
  const Mat3<double> cov_rot = flange_R_sensor * cov.template block<3, 3>(0, 0) * flange_R_sensor.transpose();
  // The reduced matrix's weakest direction (Eigen's iterative
  // SelfAdjointEigenSolver is not heap-free at every optimisation level).
  covariance.reduced = h_red;
  const bool eigen_ok = SymmetricEigen(covariance.reduced.data(), 6, static_cast<double*>(nullptr),
                                       covariance.reduced_values.data());

  cal->flange_T_sensor = flange_T_sensor;
  for (std::size_t s = 0; s < station_count_; ++s) cal->planes[s] = planes[s];
  cal->rotation_sigma = cov_rot.diagonal().cwiseMax(0.0).cwiseSqrt().template cast<S>();
  cal->translation_sigma = cov.template block<3, 3>(3, 3).diagonal().cwiseMax(0.0).cwiseSqrt().template cast<S>();
  cal->residual_rms = static_cast<S>(points > 0.0 ? std::sqrt(point_cost / points) : 0.0);
  cal->iterations = iter;
  cal->point_sigma = std::sqrt(point_var);
  cal->pose_sigma_translation = pose_weighted ? std::sqrt(var_t) : S(0);
  cal->pose_sigma_rotation = pose_weighted ? std::sqrt(var_r) : S(0);
  // Positive semi-definite: a negative eigenvalue is rounding.
  cal->weakest_direction_eigenvalue = static_cast<S>(std::max(covariance.reduced_values(5), 0.0));
  if (!eigen_ok || !FiniteTransform(flange_T_sensor) || !AllFinite(cal->rotation_sigma) || !AllFinite(cal->translation_sigma)) {
    return Status::kNotConverged;
  }
  return Status::kOk;
}

template Status Engine<float>::Refine(Calibration<float>*) const;
template Status Engine<double>::Refine(Calibration<double>*) const;

}  // namespace planecal
