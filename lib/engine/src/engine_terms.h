// Internal to lib/src: what the engine's translation units share: the
// per-capture residual and Jacobians of method.md's moment form, the robot
// pose Jacobian, small numerical helpers and the rank thresholds.
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>

#include "planecal/engine.h"
#include "planecal/internal/small_geometry.h"
#include "small_matrix.h"

namespace planecal {
namespace detail {

// Eigenvalues of a symmetric 3x3 in ascending order and, when asked, the
// unit eigenvectors in the same order (columns), by the Jacobi routine of
// small_matrix.h in S (its rotations keep a positive semi-definite
// matrix's small eigenvalues to their relative accuracy, so float's rank
// tests see what double's do of a float matrix). A non-finite matrix gives
// NaN throughout, so every comparison downstream fails.
template <typename S>
Vec3<S> SymmetricEigen3(const Mat3<S>& a, Mat3<S>* vectors = nullptr) {
  Mat3<S> work = a;
  Mat3<S> v;
  Vec3<S> descending;
  if (!SymmetricEigen<S>(work.data(), 3, vectors != nullptr ? v.data() : nullptr, descending.data())) {
    if (vectors != nullptr) vectors->setConstant(std::numeric_limits<S>::quiet_NaN());
    return Vec3<S>::Constant(std::numeric_limits<S>::quiet_NaN());
  }
  if (vectors != nullptr) *vectors = v.rowwise().reverse();
  return descending.reverse();
}

// x with a x = b for a symmetric positive definite a (damped normal
// equations, systems whose conditioning was checked): a Cholesky solve; NaN
// throughout when a is not positive definite, so finiteness checks catch it.
template <typename S, int N, int C>
Eigen::Matrix<S, N, C> SolveSpd(const Eigen::Matrix<S, N, N>& a, const Eigen::Matrix<S, N, C>& b) {
  Eigen::Matrix<S, N, N> factor = a;
  Eigen::Matrix<S, N, C> x = b;
  if (!CholeskySolve<S>(factor.data(), N, x.data(), C)) x.setConstant(std::numeric_limits<S>::quiet_NaN());
  return x;
}

// The rotation of the Cayley map of w, (I - W/2)^-1 (I + W/2) with W =
// hat(w): a rotation for every w, equal to exp(W) to second order, without
// trigonometry (the line-direction initialiser's local steps; a float
// firmware then links no double sine or cosine).
template <typename S>
Mat3<S> CayleySO3(const Vec3<S>& w) {
  const Vec3<S> v = S(0.5) * w;
  const Mat3<S> h = Hat(v);
  return Mat3<S>::Identity() + (S(2) / (S(1) + v.squaredNorm())) * (h + h * h);
}

// Smallest over largest eigenvalue of a symmetric 3x3 (0 for a zero or
// non-finite matrix); the eigenvalues (ascending) and unit eigenvectors
// (columns, same order) when asked: the rank tests report the direction
// they found missing from them.
template <typename S>
S ConditionRatio(const Mat3<S>& a, Vec3<S>* values = nullptr, Mat3<S>* vectors = nullptr) {
  const Vec3<S> ev = SymmetricEigen3(a, vectors);
  if (values != nullptr) *values = ev;
  return ev(2) > S(0) ? ev(0) / ev(2) : S(0);
}

// Degrees of freedom the captures' line residuals keep after the fit: two
// a capture, less the hand eye (6) and three a station.
template <typename S>
S ResidualDof(std::size_t captures, std::size_t stations, std::size_t sweeps = 0) {
  // A sweep adds its drift row, and sweeps the time offset.
  const S extra = sweeps > 0 ? static_cast<S>(sweeps) - S(1) : S(0);
  return S(2) * static_cast<S>(captures) - S(6) - S(3) * static_cast<S>(stations) + extra;
}

template <typename S>
bool FiniteTransform(const Transform<S>& t) {
  return AllFinite(t.rotation) && AllFinite(t.translation);
}

// A sweep's sideways velocity over the offset (SweepMoments::sideways): a
// point of a profile taken tau after its stamp satisfies its plane's
// equation with g tau l beside it, g = n . e / a1 (e the sideways
// direction, l the profile's sideways velocity along it). Left out of the
// moments' line at one instant, it shifts the line's b0 by g tau gamma
// (and b2 by -g tau gamma m_x), gamma = (S_xl - s_x S_tl) / S_xx the
// regression of l on x at one instant; and the drift by g tau S_tl / S_tt
// (method.md, "Sweeps"). Returns g tau: zero without sideways moments.
template <typename S>
S SidewaysTerm(const SweepPart<S>& sweep, const Vec3<S>& n_base, S a1, S tau) {
  if (sweep.sideways[0] == 0 && sweep.sideways[1] == 0) return S(0);
  const Vec3<S> v(sweep.velocity[0], sweep.velocity[1], sweep.velocity[2]);
  const S speed = v.norm();
  if (!(speed > S(0))) return S(0);
  const Eigen::Matrix<S, 3, 2> b = TangentBasis(Vec3<S>(v / speed));
  // n . e with e = b (cos, sin), the pair in units of 1 / 32767.
  const S ne = n_base.dot(b.col(0)) * static_cast<S>(sweep.sideways[0]) +
               n_base.dot(b.col(1)) * static_cast<S>(sweep.sideways[1]);
  return ne / (S(32767) * a1) * tau;
}
// How far along its velocity (in time) a sweep's flange is at offset tau:
// tau (1 + tau mean_a / 2), the mean speed's change over the offset
// (SweepMoments::mean_a); tau without a sweep, and with sweeps compiled
// out.
template <typename S>
S SweepTau(const SweepPart<S>* sweep, S tau) {
  if (!kSweepsCompiled || sweep == nullptr) return tau;
  return tau + S(0.5) * tau * tau * static_cast<S>(sweep->mean_a);
}

// The shift of a sweep's line b = (b0, b2) by SidewaysTerm: (gamma g tau,
// -gamma g tau m_x); zero when not a sweep or without sideways moments,
// and with sweeps compiled out.
template <typename S>
Vec2<S> SidewaysLineShift(const Capture<S>& c, const SweepPart<S>* sweep, const Vec3<S>& n_base, S a1, S tau) {
  if (!kSweepsCompiled || sweep == nullptr) return Vec2<S>::Zero();
  const S g_tau = SidewaysTerm(*sweep, n_base, a1, tau);
  if (g_tau == S(0)) return Vec2<S>::Zero();
  const Vec2<S> a = c.axis();
  const S sxx = a.x() * a.x() * c.scatter_along() + a.y() * a.y() * c.scatter_across();
  if (!(sxx > S(0))) return Vec2<S>::Zero();
  const S s_xl = static_cast<S>(sweep->cross_sideways[0]) - sweep->slope[0] * static_cast<S>(sweep->cross_sideways[1]);
  const S shift = g_tau * s_xl / sxx;
  return Vec2<S>(shift, -shift * c.mean().x());
}

// The sensor's x and z axes crossed with a vector, written out (Eigen's
// cross product of a unit column is an instantiation of its own).
template <typename S>
Vec3<S> UnitXCross(const Vec3<S>& n) {
  return Vec3<S>(S(0), -n.z(), n.y());
}
template <typename S>
Vec3<S> UnitZCross(const Vec3<S>& n) {
  return Vec3<S>(-n.y(), n.x(), S(0));
}

// Relative thresholds of the rank tests.
template <typename S>
inline constexpr S kRankRatio = S(1e-6);
inline constexpr double kMinTranslationSpreadMm = 0.5;
// The line-direction initialiser's lifted 18x18 system: rank test and the
// least gap between its two smallest singular values.
inline constexpr double kLiftedRankRatio = 1e-10;
inline constexpr double kLiftedGap = 0.25;  // RMS of a group's translation spread, smallest axis

// A capture's line in the form b0 x + z + b2 = 0, b_hat = (b0, b2), from its
// total-least-squares fit (unbiased when x is noisy too, where a regression
// of z on x is not), the covariance factor (H^T H)^-1 of the regressors
// (x, 1), and the noise along z its own residuals show: the variance
// across the line scaled to z, (1 + b0^2) across / (n - 2), which carries
// the x noise of a steep line as well as the z noise.
template <typename S>
struct ObservedLine {
  Vec2<S> b;
  Mat2<S> inv_hth;
  S rss;    // residual sum of squares along z
  S var_z;  // the capture's own noise variance along z, mm^2
};

template <typename S>
ObservedLine<S> ObserveLine(const Capture<S>& c) {
  // The scatter in the sensor frame from its diagonal form in the line's.
  const Vec2<S> a = c.axis();
  const S along = c.scatter_along();
  const S across = c.scatter_across();
  const S sxx = a.x() * a.x() * along + a.y() * a.y() * across;
  const S n = static_cast<S>(c.count());
  const Vec2<S> mean = c.mean();
  const S mx = mean.x();
  ObservedLine<S> o;
  // The TLS line's direction is the axis: slope a.y / a.x, through the mean.
  const S b0 = -a.y() / a.x();
  o.b = Vec2<S>(b0, -(mean.y() + b0 * mx));
  o.inv_hth << S(1) / sxx, -mx / sxx, -mx / sxx, S(1) / n + mx * mx / sxx;
  const S stretch = S(1) + b0 * b0;
  o.rss = std::max(across * stretch, S(0));
  o.var_z = n > S(2) ? o.rss / (n - S(2)) : S(0);
  return o;
}

// A capture's point noise along z for its weight: its own residual
// variance, shrunk towards the pooled level point_var by 20 degrees of
// freedom (so a capture of few points does not get an extreme weight).
template <typename S>
S ShrunkVarZ(const Capture<S>& c, const ObservedLine<S>& seen, S point_var) {
  const S own_dof = static_cast<S>(c.count()) - S(2);
  return (seen.rss + S(20) * point_var * (S(1) + seen.b(0) * seen.b(0))) / (own_dof + S(20));
}

// The square root L (W = L L^T, lower triangular) of a line's information
// W: the pose-weighted residual's weight.
template <typename S>
LineWeight<S> SquareRootWeight(const Mat2<S>& w) {
  LineWeight<S> lw;
  lw.l00 = std::sqrt(std::max(w(0, 0), S(0)));
  lw.l10 = lw.l00 > S(0) ? w(1, 0) / lw.l00 : S(0);
  lw.l11 = std::sqrt(std::max(w(1, 1) - lw.l10 * lw.l10, S(0)));
  return lw;
}

// Never inlined: the line-direction initialiser calls it once, and inlined
// there its 784-byte frame (double, M4F) added to the initialiser's own on
// the deepest chain of Solve.
//
// A sweep (sweep not null) moves the flange by velocity (tau + t) at time t
// from its points' mean: a2 gains (n . v) tau (its drift row:
// EvaluateDrift; method.md, "Sweeps").
//
// With a pivot (Refine: the mean of the sensor's positions at the
// station), plane.offset is the plate's offset at the pivot, d' = d +
// n . pivot, and positions enter relative to it: the sensor's origin is
// R t + (flange - pivot), the plate's tangent columns turn its normal about
// the pivot. Both are then of the size of the station's spread rather than
// of the distance from the base origin (about a metre), which float
// resolves to 1e-4 mm, the size of a pooled line's noise: a float cost
// about the base origin moves by that much from one state to the next,
// and its iterations do not converge on a near-degenerate wrist
// (Engine.FloatSigmaMatchesDoubleNearlyDegenerate). Without a pivot,
// plane.offset is d, about the base origin.
template <typename S>
[[gnu::noinline]] CaptureTerms<S> EvaluateCapture(const Capture<S>& c, const Transform<S>& flange_T_sensor,
                                                  const Plane<S>& plane, const LineWeight<S>* weight = nullptr,
                                                  const SweepPart<S>* sweep = nullptr, S tau = S(0),
                                                  const Vec3<S>* pivot = nullptr) {
  CaptureTerms<S> out;
  const Mat3<S> base_R_flange = c.rotation();
  const Vec3<S>& n_base = plane.normal;
  const Vec3<S> x_base = base_R_flange * flange_T_sensor.rotation.col(0);
  const Vec3<S> z_base = base_R_flange * flange_T_sensor.rotation.col(2);
  const Vec3<S> sensor_origin_base =
      base_R_flange * flange_T_sensor.translation +
      (pivot != nullptr ? Vec3<S>(c.translation() - *pivot) : c.translation());
  const S a0 = n_base.dot(x_base);
  const S a1 = n_base.dot(z_base);
  Vec3<S> velocity = Vec3<S>::Zero();
  S nv = S(0);
  if (sweep != nullptr) {
    velocity = Vec3<S>(sweep->velocity[0], sweep->velocity[1], sweep->velocity[2]);
    nv = n_base.dot(velocity);
  }
  const S a2 = n_base.dot(sensor_origin_base) + plane.offset + nv * SweepTau(sweep, tau);
  out.ok = std::abs(a1) > S(1e-3);
  if (!out.ok) return out;
  // A sweep's line shifted by its sideways velocity (SidewaysTerm); the
  // shift's derivatives, of its size, are left out.
  const Vec2<S> shift = SidewaysLineShift(c, sweep, n_base, a1, tau);
  const S b0 = a0 / a1 + shift.x();
  const S b2 = a2 / a1 + shift.y();
  // d (b0, b2) / d (a0, a1, a2)
  Eigen::Matrix<S, 2, 3> J_b_wrt_a;
  J_b_wrt_a << S(1) / a1, -a0 / (a1 * a1), S(0), S(0), -a2 / (a1 * a1), S(1) / a1;
  // d a / d params; the plate normal in the sensor frame
  const Vec3<S> n_sensor = flange_T_sensor.rotation.transpose() * (base_R_flange.transpose() * n_base);
  Eigen::Matrix<S, 3, 6> J_a_wrt_hand_eye_right = Eigen::Matrix<S, 3, 6>::Zero();
  J_a_wrt_hand_eye_right.template block<1, 3>(0, 0) = UnitXCross(n_sensor).transpose();
  J_a_wrt_hand_eye_right.template block<1, 3>(1, 0) = UnitZCross(n_sensor).transpose();
  J_a_wrt_hand_eye_right.template block<1, 3>(2, 3) = (base_R_flange.transpose() * n_base).transpose();
  const Eigen::Matrix<S, 3, 2> tb = TangentBasis(n_base);
  Eigen::Matrix<S, 3, 3> J_a_wrt_plane_tangent;
  J_a_wrt_plane_tangent.template block<1, 2>(0, 0) = x_base.transpose() * tb;
  J_a_wrt_plane_tangent.template block<1, 2>(1, 0) = z_base.transpose() * tb;
  J_a_wrt_plane_tangent.template block<1, 2>(2, 0) = sensor_origin_base.transpose() * tb;
  J_a_wrt_plane_tangent(0, 2) = S(0);
  J_a_wrt_plane_tangent(1, 2) = S(0);
  J_a_wrt_plane_tangent(2, 2) = S(1);
  // The mean speed's change over the offset (SweepTau) is left out of the
  // derivatives: a part in tau mean_a, about 1e-3.
  if (sweep != nullptr) J_a_wrt_plane_tangent.template block<1, 2>(2, 0) += tau * (velocity.transpose() * tb);
  if (sweep != nullptr) {
    out.sweep = true;
    out.nv = nv;
  }
  if (weight != nullptr) {
    // Pose-weighted form: r = L^T (b - b_hat), one zero row to keep the shape.
    const ObservedLine<S> seen = ObserveLine(c);
    Eigen::Matrix<S, 3, 2> lt = Eigen::Matrix<S, 3, 2>::Zero();
    lt << weight->l00, weight->l10, S(0), weight->l11, S(0), S(0);
    out.r = lt * (Vec2<S>(b0, b2) - seen.b);
    const Eigen::Matrix<S, 3, 3> J_r_wrt_a = lt * J_b_wrt_a;
    out.J_r_wrt_hand_eye_right = J_r_wrt_a * J_a_wrt_hand_eye_right;
    out.J_r_wrt_plane_tangent = J_r_wrt_a * J_a_wrt_plane_tangent;
    return out;
  }
  // Moments in the capture's line frame, where the scatter is diagonal:
  // its Cholesky factor is the square roots of the diagonal.
  const Vec2<S> ax = c.axis();
  const Vec2<S> mean = c.mean();
  const S l00 = std::sqrt(std::max(c.scatter_along(), S(0)));
  const S l10 = S(0);
  const S l11 = std::sqrt(std::max(c.scatter_across(), S(0)));
  const S sqrt_n = std::sqrt(static_cast<S>(c.count()));
  const S wu = ax.x() * b0 + ax.y();
  const S wv = -ax.y() * b0 + ax.x();
  out.r = Vec3<S>(sqrt_n * (b0 * mean.x() + mean.y() + b2), l00 * wu + l10 * wv, l11 * wv);
  // d r / d (b0, b2)
  Eigen::Matrix<S, 3, 2> J_r_wrt_b;
  J_r_wrt_b << sqrt_n * mean.x(), sqrt_n, l00 * ax.x() - l10 * ax.y(), S(0), -l11 * ax.y(), S(0);
  const Eigen::Matrix<S, 3, 3> J_r_wrt_a = J_r_wrt_b * J_b_wrt_a;
  out.J_r_wrt_hand_eye_right = J_r_wrt_a * J_a_wrt_hand_eye_right;
  out.J_r_wrt_plane_tangent = J_r_wrt_a * J_a_wrt_plane_tangent;
  return out;
}

// A sweep's drift row r_t = k (b3 + b0 slope_x + slope_z), b3 = (n . v) / a1,
// k = scale sqrt(S_tt) (scale: one over the capture's point sigma in the
// pose-weighted form, else 1), and its Jacobians; not ok when the line is
// edge-on.
template <typename S>
[[gnu::noinline]] DriftTerms<S> EvaluateDrift(const Capture<S>& c, const Transform<S>& flange_T_sensor,
                                              const Plane<S>& plane, const SweepPart<S>& sweep, S scale = S(1),
                                              S tau = S(0)) {
  DriftTerms<S> out;
  const Mat3<S> base_R_flange = c.rotation();
  const Vec3<S>& n_base = plane.normal;
  const Vec3<S> x_base = base_R_flange * flange_T_sensor.rotation.col(0);
  const Vec3<S> z_base = base_R_flange * flange_T_sensor.rotation.col(2);
  const S a0 = n_base.dot(x_base);
  const S a1 = n_base.dot(z_base);
  out.ok = std::abs(a1) > S(1e-3);
  if (!out.ok) return out;
  const Vec3<S> velocity(sweep.velocity[0], sweep.velocity[1], sweep.velocity[2]);
  const S nv = n_base.dot(velocity);
  const S k = scale * std::sqrt(std::max(sweep.scatter_tt, S(0)));
  const S slope_x = sweep.slope[0];
  const S slope_z = sweep.slope[1];
  S sideways = S(0);  // SidewaysTerm's drift, its derivatives left out
  if constexpr (kSweepsCompiled) {
    const S g_tau = SidewaysTerm(sweep, n_base, a1, tau);
    if (g_tau != S(0) && sweep.scatter_tt > S(0)) {
      sideways = g_tau * static_cast<S>(sweep.cross_sideways[1]) / sweep.scatter_tt;
    }
  }
  out.r_t = k * (nv / a1 + (a0 / a1) * slope_x + slope_z + sideways);
  // d r_t / d (a0, a1), then (a0, a1) by the hand eye and the plate, as in
  // EvaluateCapture; and d r_t / d (n . v) = k / a1 by the plate.
  const S d0 = k * slope_x / a1;
  const S d1 = -k * (nv + slope_x * a0) / (a1 * a1);
  const Vec3<S> n_sensor = flange_T_sensor.rotation.transpose() * (base_R_flange.transpose() * n_base);
  out.J_rt_wrt_hand_eye_right.template head<3>() =
      d0 * UnitXCross(n_sensor).transpose() + d1 * UnitZCross(n_sensor).transpose();
  out.J_rt_wrt_hand_eye_right.template tail<3>().setZero();
  const Eigen::Matrix<S, 3, 2> tb = TangentBasis(n_base);
  out.J_rt_wrt_plane_tangent.template head<2>() =
      d0 * (x_base.transpose() * tb) + d1 * (z_base.transpose() * tb) + (k / a1) * (velocity.transpose() * tb);
  out.J_rt_wrt_plane_tangent(2) = S(0);
  return out;
}

// d b / d (robot pose error) of a capture, the pose perturbed on the left
// (the base side): base_R_flange -> Exp(w) base_R_flange, base_t_flange ->
// base_t_flange + v, columns [v (3), w (3)]: how the robot's pose error moves
// the line the sensor sees; and b itself. False when the line is edge-on.
// A sweep's (sweep not null) line includes its shift by the time offset tau.
template <typename S>
bool PoseJacobianLeft(const Capture<S>& c, const Transform<S>& flange_T_sensor, const Plane<S>& plane,
                      Eigen::Matrix<S, 2, 6>* J_b_wrt_pose_left, Vec2<S>* b, const SweepPart<S>* sweep = nullptr,
                      S tau = S(0), const Vec3<S>* pivot = nullptr) {
  const Mat3<S> base_R_flange = c.rotation();
  const Vec3<S>& n_base = plane.normal;
  const Vec3<S> x_base = base_R_flange * flange_T_sensor.rotation.col(0);
  const Vec3<S> z_base = base_R_flange * flange_T_sensor.rotation.col(2);
  const Vec3<S> lever_base = base_R_flange * flange_T_sensor.translation;
  const S a0 = n_base.dot(x_base);
  const S a1 = n_base.dot(z_base);
  // plane.offset about the pivot when there is one (EvaluateCapture).
  S a2 = n_base.dot(lever_base + (pivot != nullptr ? Vec3<S>(c.translation() - *pivot) : c.translation())) + plane.offset;
  if (sweep != nullptr) {
    a2 += SweepTau(sweep, tau) * n_base.dot(Vec3<S>(sweep->velocity[0], sweep->velocity[1], sweep->velocity[2]));
  }
  if (!(std::abs(a1) > S(1e-3))) return false;
  Eigen::Matrix<S, 2, 3> J_b_wrt_a;
  J_b_wrt_a << S(1) / a1, -a0 / (a1 * a1), S(0), S(0), -a2 / (a1 * a1), S(1) / a1;
  Eigen::Matrix<S, 3, 6> J_a_wrt_pose_left = Eigen::Matrix<S, 3, 6>::Zero();
  J_a_wrt_pose_left.template block<1, 3>(0, 3) = x_base.cross(n_base).transpose();
  J_a_wrt_pose_left.template block<1, 3>(1, 3) = z_base.cross(n_base).transpose();
  J_a_wrt_pose_left.template block<1, 3>(2, 0) = n_base.transpose();
  J_a_wrt_pose_left.template block<1, 3>(2, 3) = lever_base.cross(n_base).transpose();
  *J_b_wrt_pose_left = J_b_wrt_a * J_a_wrt_pose_left;
  *b = Vec2<S>(a0 / a1, a2 / a1) + SidewaysLineShift(c, sweep, n_base, a1, tau);
  return true;
}

}  // namespace detail
}  // namespace planecal
