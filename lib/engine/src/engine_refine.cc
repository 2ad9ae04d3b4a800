// The refinement: Levenberg-Marquardt on per-capture moments with the
// stations eliminated by a Schur complement, pose-noise weighting and the
// cluster-robust covariance.
#include "planecal/engine.h"

#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <limits>
#include <new>
#include <type_traits>

#include "engine_terms.h"
#include "small_matrix.h"
#include "planecal/scalar.h"

namespace planecal {

// The engine's internals: engine_terms.h and engine_workspace.h.
using namespace detail;

template <typename T>
void detail::AddRowToFactor(T* r, int n, T* x, int first, int rows) {
  for (int i = first; i < rows; ++i) {
    if (x[i] == T(0)) continue;
    T* row = r + PackedRowStart(i, n);
    const T h = std::sqrt(row[0] * row[0] + x[i] * x[i]);
    if (h == T(0)) continue;  // both below the square's range (NaN goes on, for the finiteness checks)
    const T c = row[0] / h;
    const T s = x[i] / h;
    row[0] = h;
    for (int j = i + 1; j < n; ++j) {
      const T a = row[j - i];
      row[j - i] = c * a + s * x[j];
      x[j] = c * x[j] - s * a;
    }
  }
}

template void detail::AddRowToFactor<float>(float*, int, float*, int, int);
template void detail::AddRowToFactor<double>(double*, int, double*, int, int);

namespace {

// Row i < 3 of a capture's terms, weighted by sw, into x: the plate's three
// columns, the time offset's (P = 7), the hand eye's six. Returns the
// row's residual, unweighted.
template <typename S, int P>
S LoadLineRow(const CaptureTerms<S>& t, int i, S sw, S* x) {
  for (int k = 0; k < 3; ++k) x[k] = sw * t.J_r_wrt_plane_tangent(i, k);
  if constexpr (P == 7) x[3] = t.sweep ? sw * t.J_r_wrt_tau()(i) : S(0);
  for (int k = 0; k < 6; ++k) x[P - 3 + k] = sw * t.J_r_wrt_hand_eye_right(i, k);
  return t.r(i);
}
// The same for a sweep's drift row, which has no time-offset term.
template <typename S, int P>
S LoadDriftRow(const DriftTerms<S>& d, S sw, S* x) {
  for (int k = 0; k < 3; ++k) x[k] = sw * d.J_rt_wrt_plane_tangent(k);
  if constexpr (P == 7) x[3] = S(0);
  for (int k = 0; k < 6; ++k) x[P - 3 + k] = sw * d.J_rt_wrt_hand_eye_right(k);
  return d.r_t;
}

// The damped Gauss-Newton step from the stations' factors (RefineSteps):
// Marquardt's damping mu (diag(J^T J) + 1e-9) as rows sqrt(that) e_k
// rotated in, each plate eliminated, the parameters' reduced factor solved
// by back-substitution, then each plate's step from its rows. Minimises
// |J delta + r|: with [J r] = Q [R d], delta = -R^-1 d. The parameters'
// step goes to delta (the time offset's first when there is a column for
// it), the plates' new planes to planes_new. False when a step is not
// finite (a plate never seen: a zero pivot).
// Out of line, so that its frame is not part of the iterations'.
template <typename S>
[[gnu::noinline]] bool DampedStep(const RefineSteps<S>& steps, std::size_t station_count, S mu, bool has_tau,
                                  const Plane<S>* planes, S* delta, Plane<S>* planes_new) {
  constexpr int P = RefineSteps<S>::kParams;
  constexpr int N = RefineSteps<S>::kColumns;
  // The damping of the parameters: the columns' squared norms over the
  // stations (an orthogonal rotation keeps them).
  S damp[P];
  for (int k = 0; k < P; ++k) damp[k] = S(0);
  for (std::size_t s = 0; s < station_count; ++s) {
    for (int k = 0; k < P; ++k) steps.stations[s].AddColumnSquaredNorm(k + 3, &damp[k]);
  }
  // A station's three plate rows with the plate's damping rows rotated in,
  // into `a` (the factor's first three rows, packed); what each damping row
  // leaves past the plate's columns goes to `reduced` when it is given.
  // Made again for the plate's step once the parameters' step is known,
  // rather than kept for every station.
  S a[PackedRowStart(3, N)];
  S x[N];
  auto damped_plate = [&](const TriangularFactor<S, N>& f, TriangularFactor<S, P + 1>* reduced) {
    for (int i = 0; i < PackedRowStart(3, N); ++i) a[i] = f.r[i];
    for (int k = 0; k < 3; ++k) {
      S d = S(0);
      f.AddColumnSquaredNorm(k, &d);
      for (int j = 0; j < N; ++j) x[j] = S(0);
      x[k] = std::sqrt(mu * (d + S(1e-9)));
      AddRowToFactor(a, N, x, k, 3);
      if (reduced != nullptr) reduced->AddRow(x + 3, 0);
    }
  };
  auto a_at = [&](int i, int j) { return a[PackedRowStart(i, N) + (j - i)]; };
  TriangularFactor<S, P + 1> reduced;
  reduced.Clear();
  for (std::size_t s = 0; s < station_count; ++s) {
    const TriangularFactor<S, N>& f = steps.stations[s];
    damped_plate(f, &reduced);
    for (int i = 3; i < N; ++i) {
      for (int k = 0; k <= P; ++k) x[k] = k + 3 < i ? S(0) : f(i, k + 3);
      reduced.AddRow(x, i - 3);
    }
  }
  for (int k = 0; k < P; ++k) {
    for (int j = 0; j <= P; ++j) x[j] = S(0);
    // Without sweeps the time offset's column is empty: a unit row holds
    // its step at zero.
    x[k] = P == 7 && k == 0 && !has_tau ? S(1) : std::sqrt(mu * (damp[k] + S(1e-9)));
    reduced.AddRow(x, k);
  }
  for (int i = P - 1; i >= 0; --i) {
    S v = -reduced(i, P);
    for (int k = i + 1; k < P; ++k) v -= reduced(i, k) * delta[k];
    delta[i] = v / reduced(i, i);
    if (!std::isfinite(delta[i])) return false;
  }
  for (std::size_t s = 0; s < station_count; ++s) {
    damped_plate(steps.stations[s], nullptr);
    S ds[3];
    for (int i = 2; i >= 0; --i) {
      S v = -a_at(i, N - 1);
      for (int k = 0; k < P; ++k) v -= a_at(i, k + 3) * delta[k];
      for (int k = i + 1; k < 3; ++k) v -= a_at(i, k) * ds[k];
      ds[i] = v / a_at(i, i);
    }
    if (!std::isfinite(ds[0]) || !std::isfinite(ds[1]) || !std::isfinite(ds[2])) return false;
    planes_new[s].normal = (planes[s].normal + TangentBasis(planes[s].normal) * Vec2<S>(ds[0], ds[1])).normalized();
    planes_new[s].offset = planes[s].offset + ds[2];
  }
  return true;
}

}  // namespace

template <typename S>
Status Engine<S>::Refine(Calibration<S>* cal, S* capture_weights) const {
  detail::RefineWork<S>& work = *ws_.template Begin<detail::RefineWork<S>>();
  Transform<S> flange_T_sensor = cal->flange_T_sensor;
  Plane<S>* planes = work.planes;
  for (std::size_t s = 0; s < station_count_; ++s) planes[s] = cal->planes[s];
  // Each plate's pivot: the mean of the sensor's positions at its station at
  // the start (EvaluateCapture: the plate's tangent columns turn about it).
  Vec3<S>* pivots = work.pivots;
  for (std::size_t s = 0; s < station_count_; ++s) {
    Vec3<S> sum = Vec3<S>::Zero();
    S seen = S(0);
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      if (c.station() != s) continue;
      sum += c.rotation() * flange_T_sensor.translation + c.translation();
      seen += S(1);
    }
    pivots[s] = seen > S(0) ? Vec3<S>(sum / seen) : sum;
    // The plate's offset about its pivot while the refinement runs.
    planes[s].offset += planes[s].normal.dot(pivots[s]);
  }
  S* weights = work.weights;
  S* scratch = work.scratch;
  RefineSteps<S>& steps = *work.template Begin<RefineSteps<S>>();
  // Sweeps among the captures: the time offset is a parameter.
  std::size_t sweeps = 0;
  for (std::size_t j = 0; j < count_; ++j) sweeps += captures_[j].is_sweep() ? 1 : 0;
  const bool has_tau = kSweepsCompiled && sweeps > 0;
  S tau = has_tau ? config_.initial_time_offset : S(0);
  auto sweep_of = [&](const Capture<S>& c) -> const SweepPart<S>* {
    return c.is_sweep() ? &sweeps_[c.sweep()] : nullptr;
  };
  const S observations = S(2) * static_cast<S>(count_) + static_cast<S>(sweeps);
  const S dof = ResidualDof<S>(count_, station_count_, sweeps);
  const S params = observations - dof;

  // Pose-noise weighting (method.md): each capture's line b carries its own
  // point noise var_z (H^T H)^-1 plus the robot's pose error projected onto
  // it, J_pose Sigma_pose J_pose^T, and is weighted by the inverse: the
  // residuals are then in units of their standard deviation.
  const bool pose_weighted = config_.pose_noise != PoseNoise::kIgnore;
  LineWeight<S>* line_weight = work.line_weight;
  auto weight_of = [&](std::size_t j) -> const LineWeight<S>* { return pose_weighted ? &line_weight[j] : nullptr; };
  // A sweep's drift row over its point sigma when pose-weighted (1 otherwise).
  S* sweep_lt = work.sweep_lt;
  auto drift_of = [&](std::size_t j) -> S {
    const Capture<S>& c = captures_[j];
    return pose_weighted && c.is_sweep() ? sweep_lt[c.sweep()] : S(1);
  };
  // Capture j's residual rows and Jacobians at a state (its plate's
  // columns about the station's pivot).
  auto terms_at = [&](std::size_t j, const Transform<S>& x, const Plane<S>* p, S tau_at) -> CaptureTerms<S> {
    const Capture<S>& c = captures_[j];
    return EvaluateCapture(c, x, p[c.station()], weight_of(j), sweep_of(c), tau_at, &pivots[c.station()]);
  };
  // A capture's squared residual at a state: its rows, and a sweep's drift
  // row (infinite when either cannot be evaluated).
  auto squares = [&](const Capture<S>& c, const CaptureTerms<S>& t, const Transform<S>& x, const Plane<S>& p,
                     S drift_scale, S tau_at) -> S {
    if (!t.ok) return std::numeric_limits<S>::infinity();
    S sum = t.r.squaredNorm();
    if (c.is_sweep()) {
      const DriftTerms<S> d = EvaluateDrift(c, x, p, sweeps_[c.sweep()], drift_scale, tau_at);
      sum = d.ok ? sum + d.r_t * d.r_t : std::numeric_limits<S>::infinity();
    }
    return sum;
  };
  // The pooled point noise (the point-weighted cost's unit, and a floor for
  // captures whose own estimate rests on few points).
  S point_var = S(0);
  {
    S rss = S(0);
    S point_dof = S(0);
    for (std::size_t j = 0; j < count_; ++j) {
      rss += ObserveLine(captures_[j]).rss;
      point_dof += static_cast<S>(captures_[j].count()) - S(2);
    }
    point_var = point_dof > S(0) ? rss / point_dof : S(0);
  }
  const bool estimate = config_.pose_noise == PoseNoise::kEstimate;
  const S max_var_t = config_.max_pose_sigma_translation * config_.max_pose_sigma_translation;
  const S max_var_r = config_.max_pose_sigma_rotation * config_.max_pose_sigma_rotation;
  S var_t = estimate ? S(1e-4) : config_.pose_sigma_translation * config_.pose_sigma_translation;
  S var_r = estimate ? S(3e-10) : config_.pose_sigma_rotation * config_.pose_sigma_rotation;
  // The covariance of capture j's line at the current state: its own point
  // noise (shrunk towards the pooled level by 20 degrees of freedom, so a
  // capture of few points does not get an extreme weight) and the pose
  // terms' shapes.
  auto line_cov = [&](std::size_t j, Mat2<S>* c0, Mat2<S>* a_t, Mat2<S>* a_r, Vec2<S>* e, S* var_z_out = nullptr) -> bool {
    const Capture<S>& c = captures_[j];
    Eigen::Matrix<S, 2, 6> J_b_wrt_pose_left;
    Vec2<S> b;
    if (!PoseJacobianLeft(c, flange_T_sensor, planes[c.station()], &J_b_wrt_pose_left, &b, sweep_of(c), tau,
                          &pivots[c.station()])) {
      return false;
    }
    const ObservedLine<S> seen = ObserveLine(c);
    *e = b - seen.b;
    const S var_z = ShrunkVarZ(c, seen, point_var);
    *c0 = var_z * seen.inv_hth;
    if (var_z_out != nullptr) *var_z_out = var_z;
    *a_t = J_b_wrt_pose_left.template leftCols<3>() * J_b_wrt_pose_left.template leftCols<3>().transpose();
    *a_r = J_b_wrt_pose_left.template rightCols<3>() * J_b_wrt_pose_left.template rightCols<3>().transpose();
    return true;
  };
  // Sigma_pose by a variance-component (REML-like fixed-point) estimate from
  // the between-capture residuals, held to the configured maxima; then each
  // capture's weight. Returns the largest relative change of a level.
  auto update_line_weights = [&]() __attribute__((noinline)) -> S {
    if (!pose_weighted) return S(0);
    const S dof_factor = dof > S(0) ? observations / dof : S(1);
    const S old_t = var_t, old_r = var_r;
    Mat2<S> c0, a_t, a_r;
    Vec2<S> e;
    // Warm-started from the previous iteration's level, a few rounds suffice.
    for (int round = 0; round < (estimate ? 3 : 0); ++round) {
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
      if (den_t > S(0)) var_t = std::min(var_t * dof_factor * num_t / den_t, max_var_t);
      if (den_r > S(0)) var_r = std::min(var_r * dof_factor * num_r / den_r, max_var_r);
      if (!(var_t >= S(0))) var_t = S(0);
      if (!(var_r >= S(0))) var_r = S(0);
    }
    for (std::size_t j = 0; j < count_; ++j) {
      LineWeight<S>& lw = line_weight[j];
      lw = LineWeight<S>();
      S var_z = S(0);
      if (!line_cov(j, &c0, &a_t, &a_r, &e, &var_z)) continue;
      const Mat2<S> w = (c0 + var_t * a_t + var_r * a_r).inverse();
      if (captures_[j].is_sweep()) {
        // The drift row's noise: the points' (var_z over the sweep's S_tt),
        // and the robot's rotation error, which turns the reported path:
        // the drift's n . v is off by w . (v x n) / a1 for a rotation
        // error w (the translation error moves the path, not its speed).
        // The sensor's own turn (through a0 and a1) is left to the line
        // rows, which share w: counted here as well it made the sigmas
        // worse (docs/method.md, "Sweeps").
        const Capture<S>& c = captures_[j];
        const SweepPart<S>& part = sweeps_[c.sweep()];
        const Vec3<S>& n = planes[c.station()].normal;
        const Vec3<S> v(part.velocity[0], part.velocity[1], part.velocity[2]);
        const S a1 = n.dot(c.rotation() * flange_T_sensor.rotation.col(2));
        const S turn = a1 != S(0) ? v.cross(n).squaredNorm() / (a1 * a1) : S(0);
        const S drift_var = var_z + std::max(part.scatter_tt, S(0)) * var_r * turn;
        sweep_lt[c.sweep()] = drift_var > S(0) ? S(1) / std::sqrt(drift_var) : S(0);
      }
      lw = SquareRootWeight(w);
    }
    // Levels below 1e-6 of their cap count as settled at zero.
    auto change = [](S now, S before, S cap) {
      return std::abs(now - before) / std::max(std::max(now, before), S(1e-6) * cap);
    };
    return std::max(change(var_t, old_t, max_var_t), change(var_r, old_r, max_var_r));
  };

  // The iteration's steps are out of line (noinline), as the covariance
  // below: each frame is on the stack only while it runs, which keeps
  // Solve in double within the M4F's 4 KiB.
  // Weighted cost at a trial state (the weights stay those of the current one).
  auto cost_at = [&](const Transform<S>& x, const Plane<S>* p, S tau_at, const S* w) __attribute__((noinline)) -> S {
    S total = S(0);
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const CaptureTerms<S> t = terms_at(j, x, p, tau_at);
      const S sq = squares(c, t, x, p[c.station()], drift_of(j), tau_at);
      if (!std::isfinite(sq)) return std::numeric_limits<S>::infinity();
      total += w[j] * sq;
    }
    return total;
  };
  // Robust weights on whole captures from their cost at the current state
  // (per point, or per capture when pose-weighted), against the median.
  // Returns the largest change of a weight.
  for (std::size_t j = 0; j < count_; ++j) weights[j] = S(1);
  auto update_weights = [&]() __attribute__((noinline)) -> S {
    S change = update_line_weights();
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const CaptureTerms<S> t = terms_at(j, flange_T_sensor, planes, tau);
      const S per = pose_weighted ? S(1) : static_cast<S>(c.count());
      scratch[j] = t.ok ? squares(c, t, flange_T_sensor, planes[c.station()], drift_of(j), tau) / per : S(0);
      // NaN ranks last for the median (the selection needs ordered values).
      if (!(scratch[j] <= std::numeric_limits<S>::max())) scratch[j] = std::numeric_limits<S>::infinity();
    }
    // The median of a copy: scratch keeps each capture's cost in order.
    S* sorted = steps.sorted;
    for (std::size_t j = 0; j < count_; ++j) sorted[j] = scratch[j];
    const S median = SelectKth<S>(sorted, static_cast<std::uint32_t>(count_), static_cast<std::uint32_t>(count_ / 2));
    const S scale = config_.capture_outlier_scale * (median > S(0) ? median : S(1));
    for (std::size_t j = 0; j < count_; ++j) {
      // Quadratic core, logarithmic (Cauchy) tail: a capture within the
      // scale keeps its full weight (so the estimate stays efficient and the
      // model covariance exact for it), one beyond contributes at most the
      // scale to the cost.
      const S w = scratch[j] <= scale ? S(1) : scale / scratch[j];
      change = std::max(change, std::abs(w - weights[j]));
      weights[j] = w;
    }
    return change;
  };
  // The stations' factors (RefineSteps) and the weighted cost at the
  // current state, from one evaluation of each capture; infinite when a
  // capture cannot be evaluated.
  auto build = [&]() __attribute__((noinline)) -> S {
    constexpr int P = RefineSteps<S>::kParams;
    S total = S(0);
    for (std::size_t s = 0; s < station_count_; ++s) steps.stations[s].Clear();
    S x[RefineSteps<S>::kColumns];
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const CaptureTerms<S> t = terms_at(j, flange_T_sensor, planes, tau);
      if (!t.ok) return std::numeric_limits<S>::infinity();
      const S w = weights[j];
      const S sw = std::sqrt(w);
      total += w * t.r.squaredNorm();
      TriangularFactor<S, RefineSteps<S>::kColumns>& f = steps.stations[c.station()];
      for (int i = 0; i < 3; ++i) {
        x[3 + P] = sw * LoadLineRow<S, P>(t, i, sw, x);
        f.AddRow(x, 0);
      }
      if (c.is_sweep()) {
        const DriftTerms<S> d = EvaluateDrift(c, flange_T_sensor, planes[c.station()], sweeps_[c.sweep()], drift_of(j), tau);
        if (!d.ok) return std::numeric_limits<S>::infinity();
        total += w * d.r_t * d.r_t;
        x[3 + P] = sw * LoadDriftRow<S, P>(d, sw, x);
        f.AddRow(x, 0);
      }
    }
    return total;
  };

  // Stopping rule: a step shorter than step_tolerance_sigma standard
  // deviations (its cost decrease, in the units of the cost's noise, is the
  // square of its Mahalanobis length), taken with weights that the step
  // before left unchanged to 1e-3. The capture weights stay 1 until a step
  // is within a tenth of a sigma of the unweighted minimum (at most
  // kUnweightedIterations iterations): at the initialiser's start the
  // capture that alone fixes a direction misfits most, and a weight taken
  // there would drop it for good. The weights and the variance components
  // then follow the state up to iteration kWeightIterations (the capture
  // weights for at least kMinWeightedIterations) and are frozen, so the
  // objective settles whatever the variance-component estimate does.
  constexpr std::size_t kUnweightedIterations = 10;
  constexpr std::size_t kWeightIterations = 12;
  constexpr std::size_t kMinWeightedIterations = 4;
  const S cost_unit = pose_weighted ? S(1) : std::max(point_var, std::numeric_limits<S>::min());
  const S step_tolerance = config_.step_tolerance_sigma * config_.step_tolerance_sigma;
  S mu = S(1e-4);
  std::size_t iter = 0;
  bool converged = false;
  bool frozen = false;
  bool unweighted = true;
  std::size_t weighted = 0;  // iterations that updated the weights
  // The iterations, out of line: their frame is not on the stack while the
  // covariance below runs. False when a state cannot be evaluated.
  auto iterate = [&]() __attribute__((noinline)) -> bool {
    for (; iter < config_.max_iterations && !converged; ++iter) {
      if (iter >= kUnweightedIterations) unweighted = false;
      // Unweighted, the variance components still follow the state.
      const S weights_moved = frozen ? S(0) : unweighted ? update_line_weights() : update_weights();
      const bool weights_settled = !unweighted && (frozen || weights_moved < S(1e-3));
      if (!unweighted) ++weighted;
      if (iter + 1 >= kWeightIterations && weighted >= kMinWeightedIterations) frozen = true;
      const S cost = build();
      if (!std::isfinite(cost)) return false;
      bool accepted = false;
      for (int attempt = 0; attempt < 12 && !accepted; ++attempt) {
        // The damped step, in the square-root form.
        constexpr int kHandEye = RefineSteps<S>::kParams - 6;
        S delta[RefineSteps<S>::kParams];
        Plane<S>* planes_new = steps.planes_new;
        if (!DampedStep(steps, station_count_, mu, has_tau, planes, delta, planes_new)) {
          mu *= S(10);
          continue;
        }
        const Vec6<S> dc(delta[kHandEye], delta[kHandEye + 1], delta[kHandEye + 2], delta[kHandEye + 3],
                         delta[kHandEye + 4], delta[kHandEye + 5]);
        const S dtau = kHandEye == 1 ? delta[0] : S(0);
        Transform<S> flange_T_sensor_new = flange_T_sensor;
        flange_T_sensor_new.rotation = flange_T_sensor.rotation * ExpSO3<S>(dc.template head<3>());
        flange_T_sensor_new.translation = flange_T_sensor.translation + dc.template tail<3>();
        const S new_cost = cost_at(flange_T_sensor_new, planes_new, tau + dtau, weights);
        if (std::isfinite(new_cost) && new_cost <= cost) {
          const S decrease = cost - new_cost;
          flange_T_sensor = flange_T_sensor_new;
          tau += dtau;
          for (std::size_t s = 0; s < station_count_; ++s) planes[s] = planes_new[s];
          mu = std::max(mu / S(3), S(1e-12));
          accepted = true;
          const bool short_step = decrease <= step_tolerance * cost_unit ||
                                  decrease <= S(8) * ScalarTraits<S>::kEpsilon * cost ||
                                  dc.norm() < ScalarTraits<S>::kEpsilon * S(1e-3);
          // Within a tenth of a sigma of the unweighted minimum: the
          // residuals can judge the captures.
          if (unweighted && decrease <= S(0.01) * cost_unit) unweighted = false;
          if (short_step && weights_settled) converged = true;
        } else {
          mu *= S(4);
        }
      }
      // No step improves: at the minimum to rounding, once the weights rest
      // (unweighted, it is where they start).
      if (!accepted && weights_settled) converged = true;
      if (!accepted) unweighted = false;
    }
    return true;
  };
  if (!iterate()) return Status::kNotConverged;

  // Uncertainty from the reduced information at the solution, in the
  // square-root form (each station's rows rotated into a triangular factor,
  // then the stations' reduced factors into one) and in S. Its condition
  // number is the square root of the normal equations'; those, formed and
  // solved in float, put the sigmas 1.5 to 4.4 times off on the
  // near-degenerate wrist (measured with the plates' pivots, the
  // FloatSigmaMatchesDouble scenes), whose weakest direction is the small
  // difference of the captures' terms and the plates' share of them. Over
  // P parameters: the time offset (P = 7, with sweeps) and the hand eye.
  // The iterations' factors are dead from here: `steps` must not be used below.
  // Fills cal's uncertainty, goodness of fit and residual; false when the
  // covariance or its eigenvalues are not finite.
  // Not inlined: each instance's frame is on the stack only while it runs
  // (inlined, both added to the refinement's, past the M4F's 4 KiB budget).
  auto covariance_of = [&](auto parameters_tag) __attribute__((noinline)) -> bool {
    constexpr int P = decltype(parameters_tag)::value;
    constexpr int kHandEye = P - 6;  // the hand eye's first column (the time offset's is 0)
    constexpr int N = 3 + P;         // a station's columns: its plate's, then the P
    using MatP = Eigen::Matrix<S, P, P>;
    RefineCovariance<S, P>& covariance = *work.template Begin<RefineCovariance<S, P>>();
    for (std::size_t s = 0; s < station_count_; ++s) covariance.stations[s].Clear();
    S* x = covariance.row;
    auto load_row = [&](const CaptureTerms<S>& t, const DriftTerms<S>* d, int i, S sw) {
      return i < 3 ? LoadLineRow<S, P>(t, i, sw, x) : LoadDriftRow<S, P>(*d, sw, x);
    };
    S chi2 = S(0);
    S point_cost = S(0);
    S points = S(0);
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const CaptureTerms<S> t = terms_at(j, flange_T_sensor, planes, tau);
      if (!t.ok) continue;
      const S w = weights[j];
      const S sw = std::sqrt(w);
      TriangularFactor<S, N>& f = covariance.stations[c.station()];
      for (int i = 0; i < 3; ++i) {
        static_cast<void>(load_row(t, nullptr, i, sw));
        f.AddRow(x, 0);
      }
      S r2 = t.r.squaredNorm();
      if (c.is_sweep()) {
        const DriftTerms<S> d = EvaluateDrift(c, flange_T_sensor, planes[c.station()], sweeps_[c.sweep()], drift_of(j), tau);
        static_cast<void>(load_row(t, &d, 3, sw));
        f.AddRow(x, 0);
        r2 += d.r_t * d.r_t;
      }
      // Each capture's misfit in units of its noise, for the consistency test.
      S misfit = S(0);
      if (pose_weighted) {
        misfit = r2;
        const CaptureTerms<S> pt = EvaluateCapture<S>(c, flange_T_sensor, planes[c.station()], nullptr, sweep_of(c), tau,
                                                      &pivots[c.station()]);
        point_cost += squares(c, pt, flange_T_sensor, planes[c.station()], S(1), tau);
      } else {
        misfit = (r2 - ObserveLine(c).rss) / cost_unit;
        point_cost += r2;
      }
      scratch[j] = misfit;
      chi2 += w * misfit;
      points += static_cast<S>(c.count());
    }
    // Each plate eliminated: K = A^-1 B in place of B (A its triangle, B
    // its rows' other columns), and the rows below them into `reduced`.
    TriangularFactor<S, P>& reduced = covariance.reduced;
    reduced.Clear();
    for (std::size_t s = 0; s < station_count_; ++s) {
      TriangularFactor<S, N>& f = covariance.stations[s];
      for (int col = 3; col < N; ++col) {
        for (int i = 2; i >= 0; --i) {
          S v = f(i, col);
          for (int k = i + 1; k < 3; ++k) v -= f(i, k) * f(k, col);
          f(i, col) = v / f(i, i);  // a plate never seen: not finite, caught below
        }
      }
      for (int i = 3; i < N; ++i) {
        for (int k = 0; k < P; ++k) x[k] = k + 3 < i ? S(0) : f(i, k + 3);
        reduced.AddRow(x, i - 3);
      }
    }
    // Its inverse, by columns (an undetermined direction: a zero pivot, and
    // a covariance that is not finite, caught below).
    MatP& r_inv = covariance.r_inv;
    r_inv.setZero();
    for (int col = 0; col < P; ++col) {
      r_inv(col, col) = S(1) / reduced(col, col);
      for (int i = col - 1; i >= 0; --i) {
        S v = S(0);
        for (int k = i + 1; k <= col; ++k) v += reduced(i, k) * r_inv(k, col);
        r_inv(i, col) = -v / reduced(i, i);
      }
    }
    // Scaled by the goodness of fit where it exceeds 1 (the noise levels hit
    // their caps or the point noise is not what the lines showed), never
    // below the model.
    const S consistency = dof > S(0) ? chi2 / dof : S(1);
    const S unit = (pose_weighted ? S(1) : cost_unit) * std::max(consistency, S(1));
    // The weighted-squares sandwich H_w^-1 M H_w^-1 with the model's meat
    // M = sum w^2 J~^T J~, J~ = J_c - J_s (H_cs H_ss^-1)^T each capture's
    // Jacobian with its plate eliminated: the covariance the noise model
    // predicts for these weights (H^-1 when every weight is 1). Point
    // weighting ignores the pose error that all points of a capture share,
    // so its model understates the scatter between captures: there the
    // cluster-robust sandwich (meat sum g g^T, g = w J~^T r, CR1 small-sample
    // factor) is the estimate, where it has the captures to stand on (more
    // than twice as many as parameters); the model, scaled by the misfit,
    // below that. With H_w^-1 = R^-1 R^-T, the meat is taken whitened,
    // R^-T M R^-1, from the rows y = J~ R^-1, and the covariance is
    // R^-1 (R^-T M R^-1) R^-T.
    const S clusters = static_cast<S>(count_);
    const bool empirical = !pose_weighted && clusters > S(2) * params;
    MatP& meat = covariance.meat;
    meat.setZero();
    Eigen::Matrix<S, P, 1> y, score;
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const CaptureTerms<S> t = terms_at(j, flange_T_sensor, planes, tau);
      if (!t.ok) continue;
      const S w = weights[j];
      const TriangularFactor<S, N>& f = covariance.stations[c.station()];
      const int rows = c.is_sweep() ? 4 : 3;
      DriftTerms<S> d;  // read only for a sweep's fourth row
      d.r_t = S(0);
      d.J_rt_wrt_hand_eye_right.setZero();
      d.J_rt_wrt_plane_tangent.setZero();
      if (rows == 4) d = EvaluateDrift(c, flange_T_sensor, planes[c.station()], sweeps_[c.sweep()], drift_of(j), tau);
      score.setZero();
      for (int i = 0; i < rows; ++i) {
        const S r = load_row(t, &d, i, S(1));
        // The row with its plate eliminated, then whitened.
        for (int k = 0; k < P; ++k) x[3 + k] -= x[0] * f(0, 3 + k) + x[1] * f(1, 3 + k) + x[2] * f(2, 3 + k);
        for (int k = 0; k < P; ++k) {
          S v = S(0);
          for (int m = 0; m <= k; ++m) v += x[3 + m] * r_inv(m, k);
          y(k) = v;
        }
        if (empirical) {
          score += (w * r) * y;
        } else {
          meat.noalias() += (w * w) * y * y.transpose();
        }
      }
      if (empirical) meat.noalias() += score * score.transpose();
    }
    const S scale = empirical ? clusters / (clusters - params) : unit;
    MatP& cov = covariance.cov;
    cov.noalias() = r_inv * meat * r_inv.transpose();
    cov *= scale;
    S tau_var = S(0);
    if constexpr (P == 7) tau_var = cov(0, 0);
    // The hand eye's block, symmetric, with the rotation perturbation (about
    // the sensor axes) reported about the flange axes; in the meat's bytes,
    // dead from here.
    Mat6<S>& cov_flange = *new (static_cast<void*>(meat.data())) Mat6<S>;
    cov_flange = S(0.5) * (cov.template block<6, 6>(kHandEye, kHandEye) +
                           cov.template block<6, 6>(kHandEye, kHandEye).transpose());
    const Mat3<S>& flange_R_sensor = flange_T_sensor.rotation;
    cov_flange.template block<3, 3>(0, 0) =
        (flange_R_sensor * cov_flange.template block<3, 3>(0, 0) * flange_R_sensor.transpose()).eval();
    cov_flange.template block<3, 3>(0, 3) = (flange_R_sensor * cov_flange.template block<3, 3>(0, 3)).eval();
    cov_flange.template block<3, 3>(3, 0) = cov_flange.template block<3, 3>(0, 3).transpose();
    // The weakest direction of each block: the eigenvector of its largest
    // variance.
    Mat3<S> rot_vectors, trans_vectors;
    const Vec3<S> rot_values = SymmetricEigen3(Mat3<S>(cov_flange.template block<3, 3>(0, 0)), &rot_vectors);
    const Vec3<S> trans_values = SymmetricEigen3(Mat3<S>(cov_flange.template block<3, 3>(3, 3)), &trans_vectors);
    // The hand eye's own information (the plates and the time offset
    // eliminated) is R_h^T R_h, R_h the hand eye's block of `reduced`: its
    // smallest eigenvalue is one over the largest of R_h^-1 R_h^-T, the
    // hand eye's block of r_inv's (an upper-triangular inverse's diagonal
    // block is the block's inverse), which keeps its relative accuracy.
    Mat6<S>& weakest = *new (static_cast<void*>(cov.data())) Mat6<S>;  // cov is dead from here
    weakest.noalias() = r_inv.template block<6, 6>(kHandEye, kHandEye) *
                        r_inv.template block<6, 6>(kHandEye, kHandEye).transpose();
    Vec6<S> values;
    const bool eigen_ok = SymmetricEigen(weakest.data(), 6, static_cast<S*>(nullptr), values.data());
    cal->covariance = cov_flange;
    cal->rotation_sigma = cov_flange.template block<3, 3>(0, 0).diagonal().cwiseMax(S(0)).cwiseSqrt();
    cal->translation_sigma = cov_flange.template block<3, 3>(3, 3).diagonal().cwiseMax(S(0)).cwiseSqrt();
    cal->weakest_rotation_axis = rot_vectors.col(2);
    cal->weakest_rotation_sigma = std::sqrt(std::max(rot_values(2), S(0)));
    cal->weakest_translation_axis = trans_vectors.col(2);
    cal->weakest_translation_sigma = std::sqrt(std::max(trans_values(2), S(0)));
    cal->consistency = consistency;
    cal->residual_rms = points > S(0) ? std::sqrt(point_cost / points) : S(0);
    cal->weakest_direction_eigenvalue = values(0) > S(0) ? S(1) / values(0) : S(0);
    cal->time_offset_sigma = std::sqrt(std::max(tau_var, S(0)));
    const bool sigma_ok = AllFinite(cal->rotation_sigma) && AllFinite(cal->translation_sigma) &&
                          std::isfinite(tau_var) && rot_values(0) > S(0) && trans_values(0) > S(0);
    return eigen_ok && sigma_ok;
  };
  bool covariance_ok = false;
  cal->sweeps = sweeps;
  cal->time_offset = tau;
  cal->time_offset_weak = false;
  if constexpr (!kSweepsCompiled) {
    covariance_ok = covariance_of(std::integral_constant<int, 6>());
  } else if (has_tau) {
    covariance_ok = covariance_of(std::integral_constant<int, 7>());
    if (!covariance_ok) {
      // The time offset undetermined (sweeps that never move towards and
      // away from a plate): the hand eye's uncertainty with the offset held,
      // and an infinite one for it.
      covariance_ok = covariance_of(std::integral_constant<int, 6>());
      cal->time_offset_sigma = std::numeric_limits<S>::infinity();
    }
  } else {
    covariance_ok = covariance_of(std::integral_constant<int, 6>());
  }

  // The worst station and captures by misfit, for kInconsistentData.
  {
    S worst = S(-1);
    std::size_t worst_s = 0;
    for (std::size_t s = 0; s < station_count_; ++s) {
      S sum = S(0);
      S n = S(0);
      for (std::size_t j = 0; j < count_; ++j) {
        if (captures_[j].station() != s) continue;
        sum += scratch[j];
        n += S(1);
      }
      if (n > S(0) && sum / n > worst) {
        worst = sum / n;
        worst_s = s;
      }
    }
    cal->worst_station_id = station_ids_[worst_s];
    // The three largest misfits at that station, largest first (insertion
    // into three slots; an earlier capture stays ahead of an equal one).
    cal->worst_capture_count = 0;
    for (std::size_t j = 0; j < count_; ++j) {
      if (captures_[j].station() != worst_s) continue;
      std::size_t k = cal->worst_capture_count < 3 ? cal->worst_capture_count++ : 3;
      for (; k > 0 && scratch[cal->worst_captures[k - 1]] < scratch[j]; --k) {
        if (k < 3) cal->worst_captures[k] = cal->worst_captures[k - 1];
      }
      if (k < 3) cal->worst_captures[k] = j;
    }
  }

  if (capture_weights != nullptr) {
    for (std::size_t j = 0; j < count_; ++j) capture_weights[order_[j]] = weights[j];
  }
  cal->flange_T_sensor = flange_T_sensor;
  for (std::size_t s = 0; s < station_count_; ++s) {
    cal->planes[s] = planes[s];
    cal->planes[s].offset -= planes[s].normal.dot(pivots[s]);  // back about the base origin
  }
  cal->iterations = iter;
  cal->converged = converged;
  cal->point_sigma = std::sqrt(point_var);
  cal->pose_sigma_translation = pose_weighted ? std::sqrt(var_t) : S(0);
  cal->pose_sigma_rotation = pose_weighted ? std::sqrt(var_r) : S(0);
  if (!covariance_ok || !FiniteTransform(flange_T_sensor) || !std::isfinite(tau) || !converged) {
    return Status::kNotConverged;
  }
  return Status::kOk;
}

template Status Engine<float>::Refine(Calibration<float>*, float*) const;
template Status Engine<double>::Refine(Calibration<double>*, double*) const;

}  // namespace planecal
