// The calibration engine: closed form from orientation groups, then
// Levenberg-Marquardt on per-capture moments with stations eliminated.
#include "planecal/engine.h"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <limits>

#include "planecal/scalar.h"

namespace planecal {
namespace {

using detail::CaptureTerms;
using detail::LineWeight;
using detail::Mat6;
using detail::Mat63;
using detail::NormalEquations;
using detail::Vec6;

// Smallest over largest eigenvalue of a symmetric 3x3 (0 for a zero matrix).
template <typename S>
S ConditionRatio(const Mat3<S>& a, S* smallest = nullptr) {
  Eigen::SelfAdjointEigenSolver<Mat3<S>> es;
  es.computeDirect(a, Eigen::EigenvaluesOnly);
  const Vec3<S> ev = es.eigenvalues();
  if (smallest != nullptr) *smallest = ev(0);
  return ev(2) > S(0) ? ev(0) / ev(2) : S(0);
}

template <typename S>
bool FiniteTransform(const Transform<S>& t) {
  return AllFinite(t.rotation) && AllFinite(t.translation);
}

// Two unit vectors spanning the plane orthogonal to unit n.
template <typename S>
Eigen::Matrix<S, 3, 2> TangentBasis(const Vec3<S>& n) {
  Vec3<S> e = Vec3<S>::Zero();
  int i = 0;
  n.cwiseAbs().minCoeff(&i);
  e(i) = S(1);
  const Vec3<S> b1 = n.cross(e).normalized();
  Eigen::Matrix<S, 3, 2> b;
  b.col(0) = b1;
  b.col(1) = n.cross(b1);
  return b;
}

// Relative thresholds of the rank tests.
template <typename S>
constexpr S kRankRatio = S(1e-6);
constexpr double kMinTranslationSpreadMm = 0.5;
// The line-direction initialiser's lifted 18x18 system: rank test and the
// least gap between its two smallest singular values.
constexpr double kLiftedRankRatio = 1e-10;
constexpr double kLiftedGap = 0.25;  // RMS of a group's translation spread, smallest axis

}  // namespace

template <typename S>
Status Engine<S>::AddCapture(std::uint32_t station_id, const Transform<S>& base_T_flange, const LineFit<S>& fit) {
  if (!FiniteTransform(base_T_flange) || fit.moments.count() < 2 || !AllFinite(fit.line.normal) ||
      !std::isfinite(fit.line.offset)) {
    return Status::kBadInput;
  }
  std::size_t station = 0;
  while (station < station_count_ && station_ids_[station] != station_id) ++station;
  if (station == station_count_) {
    if (station_count_ == kMaxStations) return Status::kCapacityExceeded;
    station_ids_[station_count_++] = station_id;
  }
  if (count_ == kMaxCaptures) return Status::kCapacityExceeded;
  Capture<S>& c = captures_[count_++];
  c.base_T_flange = base_T_flange;
  c.moments = fit.moments;
  c.line = fit.line;
  c.station = static_cast<std::uint8_t>(station);
  return Status::kOk;
}

template <typename S>
Status Engine<S>::ClosedForm(Calibration<S>* out) const {
  if (count_ < 6) return Status::kTooFewProfiles;
  // Steps 1 and 2: orientation groups give plate normals (station) and
  // constraints r1 . m_g = k_x, r3 . m_g = k_z (m_g in the flange frame).
  detail::ClosedFormWork<S>& work = *ws_.template Begin<detail::ClosedFormWork<S>>();
  std::uint16_t* group_of = work.group_of;
  for (std::size_t i = 0; i < count_; ++i) group_of[i] = 0xFFFF;
  Vec3<S>* station_normal_sum = work.station_normal_sum;
  for (std::size_t s = 0; s < station_count_; ++s) station_normal_sum[s].setZero();
  Mat3<S> mtm = Mat3<S>::Zero();
  Vec3<S> mk_x = Vec3<S>::Zero();
  Vec3<S> mk_z = Vec3<S>::Zero();
  std::size_t groups = 0;
  std::size_t useful_groups = 0;
  for (std::size_t ref = 0; ref < count_; ++ref) {
    if (group_of[ref] != 0xFFFF) continue;
    const Capture<S>& r = captures_[ref];
    const std::uint16_t g = static_cast<std::uint16_t>(groups++);
    Vec2<S> normal_sum = Vec2<S>::Zero();
    std::size_t members = 0;
    for (std::size_t j = ref; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      if (group_of[j] != 0xFFFF || c.station != r.station) continue;
      if (RotationAngle(r.base_T_flange.rotation, c.base_T_flange.rotation) > config_.group_rotation_tolerance) continue;
      group_of[j] = g;
      normal_sum += static_cast<S>(c.moments.count()) * c.line.normal;
      ++members;
    }
    if (members < 4) continue;  // three translations need four captures
    const Vec2<S> l = normal_sum.normalized();
    // (t_j - t_ref) . u = o_j - o_ref, with o_j through each capture's mean.
    Mat3<S> a = Mat3<S>::Zero();
    Vec3<S> b = Vec3<S>::Zero();
    const S o_ref = -l.dot(r.moments.mean());
    for (std::size_t j = ref + 1; j < count_; ++j) {
      if (group_of[j] != g) continue;
      const Capture<S>& c = captures_[j];
      const Vec3<S> dt = c.base_T_flange.translation - r.base_T_flange.translation;
      const S d_o = -l.dot(c.moments.mean()) - o_ref;
      a += dt * dt.transpose();
      b += dt * d_o;
    }
    S smallest = S(0);
    const S ratio = ConditionRatio(a, &smallest);
    const S min_spread = static_cast<S>(kMinTranslationSpreadMm);
    if (ratio < kRankRatio<S> || smallest < min_spread * min_spread) continue;
    const Vec3<S> u = a.ldlt().solve(b);
    const S u_norm = u.norm();
    if (!(u_norm > S(0)) || !std::isfinite(u_norm)) continue;
    const Vec3<S> n = u / u_norm;
    const S lambda = S(1) / u_norm;
    const Vec3<S> m = r.base_T_flange.rotation.transpose() * n;
    const Vec2<S> k = lambda * l;
    mtm += m * m.transpose();
    mk_x += m * k.x();
    mk_z += m * k.y();
    // The sign of n follows the line's sign convention; align per station.
    Vec3<S>& sum = station_normal_sum[r.station];
    sum += (sum.dot(n) < S(0) ? -n : n) * static_cast<S>(members);
    ++useful_groups;
  }
  for (std::size_t s = 0; s < station_count_; ++s) {
    if (station_normal_sum[s].squaredNorm() == S(0)) return Status::kDegenerateTranslations;
  }
  if (useful_groups < 3 || ConditionRatio(mtm) < kRankRatio<S>) return Status::kDegenerateOrientations;
  const Eigen::LDLT<Mat3<S>> mtm_ldlt(mtm);
  const Vec3<S> r1 = mtm_ldlt.solve(mk_x);
  const Vec3<S> r3 = mtm_ldlt.solve(mk_z);
  Mat3<S> approx;
  approx.col(0) = r1;
  approx.col(1) = r3.cross(r1);
  approx.col(2) = r3;
  const Mat3<S> rot = NearestRotation(approx);

  Vec3<S>* normals = work.normals;
  for (std::size_t s = 0; s < station_count_; ++s) normals[s] = station_normal_sum[s].normalized();
  out->method = InitMethod::kSeedClosedForm;
  return TranslationStep(rot, normals, &work.translation, out);
}

template <typename S>
Status Engine<S>::TranslationStep(const Mat3<S>& rot, const Vec3<S>* normals, detail::TranslationWork<S>* work,
                                   Calibration<S>* out) const {
  // Every capture gives (R_j^T n_s) . t + d_s = lambda_j o_j - n_s . t_j.
  // The offsets d_s are eliminated per station as they are accumulated.
  Mat3<S>* gg = work->gg;
  Vec3<S>* g_sum = work->g_sum;
  Vec3<S>* g_rhs = work->g_rhs;
  S* rhs_sum = work->rhs_sum;
  S* n_s = work->n_s;
  for (std::size_t s = 0; s < station_count_; ++s) {
    gg[s].setZero();
    g_sum[s].setZero();
    g_rhs[s].setZero();
    rhs_sum[s] = S(0);
    n_s[s] = S(0);
  }
  for (std::size_t j = 0; j < count_; ++j) {
    const Capture<S>& c = captures_[j];
    const Vec3<S>& n = normals[c.station];
    const Mat3<S>& rj = c.base_T_flange.rotation;
    const Vec2<S> a01(n.dot(rj * rot.col(0)), n.dot(rj * rot.col(2)));
    const S lambda_j = a01.dot(c.line.normal);
    const Vec3<S> g = rj.transpose() * n;
    const S rhs = lambda_j * c.line.offset - n.dot(c.base_T_flange.translation);
    gg[c.station] += g * g.transpose();
    g_sum[c.station] += g;
    g_rhs[c.station] += g * rhs;
    rhs_sum[c.station] += rhs;
    n_s[c.station] += S(1);
  }
  Mat3<S> a = Mat3<S>::Zero();
  Vec3<S> b = Vec3<S>::Zero();
  for (std::size_t s = 0; s < station_count_; ++s) {
    a += gg[s] - g_sum[s] * g_sum[s].transpose() / n_s[s];
    b += g_rhs[s] - g_sum[s] * (rhs_sum[s] / n_s[s]);
  }
  if (ConditionRatio(a) < kRankRatio<S>) return Status::kDegenerateRotations;
  const Vec3<S> t = a.ldlt().solve(b);

  out->closed_form.rotation = rot;
  out->closed_form.translation = t;
  out->flange_T_sensor = out->closed_form;
  out->station_count = station_count_;
  out->captures = count_;
  for (std::size_t s = 0; s < station_count_; ++s) {
    out->station_ids[s] = station_ids_[s];
    out->planes[s].normal = normals[s];
    out->planes[s].offset = (rhs_sum[s] - g_sum[s].dot(t)) / n_s[s];
  }
  if (!AllFinite(rot) || !AllFinite(t)) return Status::kDegenerateRotations;
  return Status::kOk;
}

namespace {

// The least-squares z-line of a capture's points, b_hat = (b0, b2) with
// b0 x + z + b2 = 0, and (H^T H)^-1 of its regressors (x, 1).
template <typename S>
struct ObservedLine {
  Vec2<S> b;
  Mat2<S> inv_hth;
  S rss;  // residual sum of squares along z
};

template <typename S>
ObservedLine<S> ObserveLine(const Moments<S>& m) {
  const Mat2<S> sc = m.Scatter();
  const S n = static_cast<S>(m.count());
  const S mx = m.mean().x();
  ObservedLine<S> o;
  const S b0 = -sc(0, 1) / sc(0, 0);
  o.b = Vec2<S>(b0, -(m.mean().y() + b0 * mx));
  o.inv_hth << S(1) / sc(0, 0), -mx / sc(0, 0), -mx / sc(0, 0), S(1) / n + mx * mx / sc(0, 0);
  o.rss = std::max(sc(1, 1) - sc(0, 1) * sc(0, 1) / sc(0, 0), S(0));
  return o;
}

template <typename S>
CaptureTerms<S> EvaluateCapture(const Capture<S>& c, const Transform<S>& he, const Plane<S>& plane,
                                const LineWeight<S>* weight = nullptr) {
  CaptureTerms<S> out;
  const Mat3<S>& rj = c.base_T_flange.rotation;
  const Vec3<S>& n = plane.normal;
  const Vec3<S> e1 = rj * he.rotation.col(0);
  const Vec3<S> e3 = rj * he.rotation.col(2);
  const Vec3<S> origin = rj * he.translation + c.base_T_flange.translation;
  const S a0 = n.dot(e1);
  const S a1 = n.dot(e3);
  const S a2 = n.dot(origin) + plane.offset;
  out.ok = std::abs(a1) > S(1e-3);
  if (!out.ok) return out;
  const S b0 = a0 / a1;
  const S b2 = a2 / a1;
  // d (b0, b2) / d (a0, a1, a2)
  Eigen::Matrix<S, 2, 3> db_da;
  db_da << S(1) / a1, -a0 / (a1 * a1), S(0), S(0), -a2 / (a1 * a1), S(1) / a1;
  // d a / d params
  const Vec3<S> q = he.rotation.transpose() * (rj.transpose() * n);  // n in the sensor frame
  Eigen::Matrix<S, 3, 6> da_dc = Eigen::Matrix<S, 3, 6>::Zero();
  da_dc.template block<1, 3>(0, 0) = Vec3<S>::UnitX().cross(q).transpose();
  da_dc.template block<1, 3>(1, 0) = Vec3<S>::UnitZ().cross(q).transpose();
  da_dc.template block<1, 3>(2, 3) = (rj.transpose() * n).transpose();
  const Eigen::Matrix<S, 3, 2> tb = TangentBasis(n);
  Eigen::Matrix<S, 3, 3> da_ds;
  da_ds.template block<1, 2>(0, 0) = e1.transpose() * tb;
  da_ds.template block<1, 2>(1, 0) = e3.transpose() * tb;
  da_ds.template block<1, 2>(2, 0) = origin.transpose() * tb;
  da_ds(0, 2) = S(0);
  da_ds(1, 2) = S(0);
  da_ds(2, 2) = S(1);
  if (weight != nullptr) {
    // Pose-weighted form: r = L^T (b - b_hat), one zero row to keep the shape.
    const ObservedLine<S> seen = ObserveLine(c.moments);
    Eigen::Matrix<S, 3, 2> lt = Eigen::Matrix<S, 3, 2>::Zero();
    lt << weight->l00, weight->l10, S(0), weight->l11, S(0), S(0);
    out.r = lt * (Vec2<S>(b0, b2) - seen.b);
    const Eigen::Matrix<S, 3, 3> dr_da = lt * db_da;
    out.j_c = dr_da * da_dc;
    out.j_s = dr_da * da_ds;
    return out;
  }
  // Moments in the capture's line frame.
  const Mat2<S>& cm = c.moments.frame_scatter();
  const Vec2<S>& ax = c.moments.axis();
  const Vec2<S>& mean = c.moments.mean();
  const S l00 = std::sqrt(std::max(cm(0, 0), S(0)));
  const S l10 = l00 > S(0) ? cm(0, 1) / l00 : S(0);
  const S l11 = std::sqrt(std::max(cm(1, 1) - l10 * l10, S(0)));
  const S sqrt_n = std::sqrt(static_cast<S>(c.moments.count()));
  const S wu = ax.x() * b0 + ax.y();
  const S wv = -ax.y() * b0 + ax.x();
  out.r = Vec3<S>(sqrt_n * (b0 * mean.x() + mean.y() + b2), l00 * wu + l10 * wv, l11 * wv);
  // d r / d (b0, b2)
  Eigen::Matrix<S, 3, 2> dr_db;
  dr_db << sqrt_n * mean.x(), sqrt_n, l00 * ax.x() - l10 * ax.y(), S(0), -l11 * ax.y(), S(0);
  const Eigen::Matrix<S, 3, 3> dr_da = dr_db * db_da;
  out.j_c = dr_da * da_dc;
  out.j_s = dr_da * da_ds;
  return out;
}

// d b / d (robot pose error: base-frame translation (3), base-frame rotation
// (3)) of a capture: how the robot's pose error moves the line the sensor
// sees; and b itself. False when the line is edge-on.
template <typename S>
bool PoseJacobian(const Capture<S>& c, const Transform<S>& he, const Plane<S>& plane, Eigen::Matrix<S, 2, 6>* jp,
                  Vec2<S>* b) {
  const Mat3<S>& rj = c.base_T_flange.rotation;
  const Vec3<S>& n = plane.normal;
  const Vec3<S> e1 = rj * he.rotation.col(0);
  const Vec3<S> e3 = rj * he.rotation.col(2);
  const Vec3<S> lever = rj * he.translation;
  const S a0 = n.dot(e1);
  const S a1 = n.dot(e3);
  const S a2 = n.dot(lever + c.base_T_flange.translation) + plane.offset;
  if (!(std::abs(a1) > S(1e-3))) return false;
  Eigen::Matrix<S, 2, 3> db_da;
  db_da << S(1) / a1, -a0 / (a1 * a1), S(0), S(0), -a2 / (a1 * a1), S(1) / a1;
  Eigen::Matrix<S, 3, 6> da_dp = Eigen::Matrix<S, 3, 6>::Zero();
  da_dp.template block<1, 3>(0, 3) = e1.cross(n).transpose();
  da_dp.template block<1, 3>(1, 3) = e3.cross(n).transpose();
  da_dp.template block<1, 3>(2, 0) = n.transpose();
  da_dp.template block<1, 3>(2, 3) = lever.cross(n).transpose();
  *jp = db_da * da_dp;
  *b = Vec2<S>(a0 / a1, a2 / a1);
  return true;
}

}  // namespace

template <typename S>
Status Engine<S>::LineDirections(Calibration<S>* out) const {
  if (count_ < 6) return Status::kTooFewProfiles;
  // n_s . R_j X u_j = 0 for every capture, X = [r1 r3] and u_j the line's
  // direction in the sensor's (x, z): bilinear in (n_s, X), linear in the
  // 18 products Y = n_s vec(X)^T. The station whose null vector is best
  // separated gives X. The lifted system is poorly conditioned (its
  // singular values span 1e6 at 10-30 degree tilts), so it is solved in
  // double whatever S is.
  detail::LineDirectionsWork<S>& work = *ws_.template Begin<detail::LineDirectionsWork<S>>();
  constexpr int kLifted = detail::LineDirectionsWork<S>::kLifted;
  using VecL = Eigen::Matrix<double, kLifted, 1>;
  double best_separation = 0.0;
  VecL& best = work.best;
  best.setZero();
  for (std::size_t s = 0; s < station_count_; ++s) {
    auto& a = work.lifted;
    a.setZero();
    std::size_t members = 0;
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      if (c.station != s) continue;
      const Vec2<double> u(-static_cast<double>(c.line.normal.y()), static_cast<double>(c.line.normal.x()));
      const Mat3<double> rj = c.base_T_flange.rotation.template cast<double>();
      VecL& phi = work.phi;
      for (int i = 0; i < 3; ++i) {
        for (int k = 0; k < 3; ++k) {
          phi(i * 6 + k * 2) = rj(i, k) * u.x();
          phi(i * 6 + k * 2 + 1) = rj(i, k) * u.y();
        }
      }
      a.noalias() += phi * phi.transpose();  // no 18x18 temporary on the stack
      ++members;
    }
    if (members < kLifted - 1) continue;
    const auto& svd = work.lifted_svd.compute(a, Eigen::ComputeFullV);
    const auto& sv = svd.singularValues();
    if (!(sv(0) > 0.0)) continue;
    // A null space of one dimension: the second-smallest singular value is
    // resolvable and well above the smallest (which noise lifts off zero).
    const double separation = sv(kLifted - 2) / sv(0);
    if (separation > kLiftedRankRatio && sv(kLifted - 1) < kLiftedGap * sv(kLifted - 2) &&
        separation > best_separation) {
      best_separation = separation;
      best = svd.matrixV().col(kLifted - 1);
    }
  }
  // Starts for the direction fit below: the lifted solution where a station
  // had enough orientations, and the 24 axis-aligned mounts.
  Mat3<double>* starts = work.starts;
  std::size_t start_count = 0;
  if (best_separation > 0.0) {
    Eigen::Matrix<double, 3, 6> y;
    for (int i = 0; i < 3; ++i) y.row(i) = best.template segment<6>(i * 6).transpose();
    // Y's right factor is the top singular vector of Y^T Y (square: a
    // non-square JacobiSVD takes a QR preconditioner that allocates).
    const Mat6<double> yty = y.transpose() * y;
    const auto& rank1 = work.rank1_svd.compute(yty, Eigen::ComputeFullV);
    Vec6<double> xd = rank1.matrixV().col(0);
    xd *= std::sqrt(2.0) / xd.norm();
    const Vec3<double> r1(xd(0), xd(2), xd(4));
    const Vec3<double> r3(xd(1), xd(3), xd(5));
    Mat3<double> approx;
    approx.col(0) = r1;
    approx.col(1) = r3.cross(r1);
    approx.col(2) = r3;
    starts[start_count++] = NearestRotation<double>(approx);
  }
  for (int axis = 0; axis < 6; ++axis) {
    Vec3<double> z = Vec3<double>::Zero();
    z(axis % 3) = axis < 3 ? 1.0 : -1.0;
    for (int turn = 0; turn < 4; ++turn) {
      Vec3<double> x = Vec3<double>::Zero();
      x((axis + 1 + turn % 2) % 3) = turn < 2 ? 1.0 : -1.0;
      starts[start_count].col(0) = x;
      starts[start_count].col(1) = z.cross(x);
      starts[start_count].col(2) = z;
      ++start_count;
    }
  }
  // Fit R to the line directions alone: every plate normal (the smallest
  // eigenvector of its lines' direction scatter) orthogonal to every line it
  // shows. Levenberg-Marquardt over a rotation increment, plates eliminated;
  // bounded: 25 starts, 30 iterations each.
  auto direction_cost = [&](const Mat3<double>& rot, Mat3<double>* jtj, Vec3<double>* jtr) -> double {
    // The cost and, when asked, its Gauss-Newton terms by central differences.
    constexpr double kStep = 1e-6;
    Mat3<double> rots[7];
    rots[0] = rot;
    for (int k = 0; k < 6; ++k) {
      Vec3<double> d = Vec3<double>::Zero();
      d(k / 2) = (k % 2 == 0) ? kStep : -kStep;
      rots[1 + k] = rot * ExpSO3<double>(d);
    }
    const int evaluations = jtj != nullptr ? 7 : 1;
    auto& normals = work.direction_normals;
    for (int e = 0; e < evaluations; ++e) {
      for (std::size_t st = 0; st < station_count_; ++st) {
        Mat3<double> scatter = Mat3<double>::Zero();
        for (std::size_t j = 0; j < count_; ++j) {
          const Capture<S>& c = captures_[j];
          if (c.station != st) continue;
          const Vec3<double> u(-static_cast<double>(c.line.normal.y()), 0.0, static_cast<double>(c.line.normal.x()));
          const Vec3<double> d = c.base_T_flange.rotation.template cast<double>() * (rots[e] * u);
          scatter += d * d.transpose();
        }
        Eigen::SelfAdjointEigenSolver<Mat3<double>> es;
        es.computeDirect(scatter);
        normals[e][st] = es.eigenvectors().col(0);
      }
    }
    double cost = 0.0;
    if (jtj != nullptr) {
      jtj->setZero();
      jtr->setZero();
    }
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const Vec3<double> u(-static_cast<double>(c.line.normal.y()), 0.0, static_cast<double>(c.line.normal.x()));
      const Mat3<double> rj = c.base_T_flange.rotation.template cast<double>();
      auto residual = [&](int e) { return normals[e][c.station].dot(rj * (rots[e] * u)); };
      const double r = residual(0);
      cost += r * r;
      if (jtj == nullptr) continue;
      Vec3<double> g;
      for (int k = 0; k < 3; ++k) {
        // The normal's sign is arbitrary per evaluation; align it to r's.
        double plus = residual(1 + 2 * k);
        double minus = residual(2 + 2 * k);
        if (normals[1 + 2 * k][c.station].dot(normals[0][c.station]) < 0.0) plus = -plus;
        if (normals[2 + 2 * k][c.station].dot(normals[0][c.station]) < 0.0) minus = -minus;
        g(k) = (plus - minus) / (2 * kStep);
      }
      *jtj += g * g.transpose();
      *jtr += g * r;
    }
    return cost;
  };
  Mat3<double> best_rot = Mat3<double>::Identity();
  double best_direction_cost = std::numeric_limits<double>::infinity();
  Mat3<double> best_jtj = Mat3<double>::Zero();
  for (std::size_t k = 0; k < start_count; ++k) {
    Mat3<double> rot = starts[k];
    double mu = 1e-3;
    Mat3<double> jtj;
    Vec3<double> jtr;
    double cost = direction_cost(rot, &jtj, &jtr);
    for (int iter = 0; iter < 30; ++iter) {
      Mat3<double> h = jtj;
      h.diagonal() += mu * (jtj.diagonal().array() + 1e-12).matrix();
      const Vec3<double> step = -h.ldlt().solve(jtr);
      if (!AllFinite(step)) break;
      const Mat3<double> trial = rot * ExpSO3<double>(step);
      const double trial_cost = direction_cost(trial, nullptr, nullptr);
      if (trial_cost < cost) {
        rot = trial;
        mu = std::max(mu / 3.0, 1e-12);
        const double before = cost;
        cost = direction_cost(rot, &jtj, &jtr);
        if (step.norm() < 1e-10 || before - cost < 1e-15 * before) break;
      } else {
        mu *= 10.0;
        if (mu > 1e8) break;
      }
    }
    if (cost < best_direction_cost) {
      best_direction_cost = cost;
      best_rot = rot;
      best_jtj = jtj;
    }
  }
  // The directions must fix all three rotation axes, and fit to the noise
  // (a wrong basin leaves degrees of misfit: RMS above 0.5 degrees).
  Eigen::SelfAdjointEigenSolver<Mat3<double>> jtj_es;
  jtj_es.computeDirect(best_jtj, Eigen::EigenvaluesOnly);
  const Vec3<double> jev = jtj_es.eigenvalues();
  const double rms = std::sqrt(best_direction_cost / static_cast<double>(count_));
  if (!(jev(2) > 0.0) || jev(0) / jev(2) < 1e-8 || !(rms < 8.7e-3)) return Status::kDegenerateOrientations;
  // R and R turned half a turn about the sensor's y axis fit the directions
  // alike; the offsets tell them apart.
  Status status = Status::kDegenerateOrientations;
  S best_cost = std::numeric_limits<S>::infinity();
  S other_cost = std::numeric_limits<S>::infinity();
  for (int sign = 0; sign < 2; ++sign) {
    Mat3<double> flip = Mat3<double>::Identity();
    if (sign == 1) flip.diagonal() = Vec3<double>(-1.0, 1.0, -1.0);
    const Mat3<S> rot = (best_rot * flip).template cast<S>();
    // Each plate's normal is orthogonal to every line it showed, now in the
    // base frame.
    Vec3<S>* normals = work.normals;
    bool planar = true;
    for (std::size_t s = 0; s < station_count_ && planar; ++s) {
      Mat3<S> scatter = Mat3<S>::Zero();
      for (std::size_t j = 0; j < count_; ++j) {
        const Capture<S>& c = captures_[j];
        if (c.station != s) continue;
        const Vec3<S> d = c.base_T_flange.rotation * rot * Vec3<S>(-c.line.normal.y(), S(0), c.line.normal.x());
        scatter += d * d.transpose();
      }
      Eigen::SelfAdjointEigenSolver<Mat3<S>> es;
      es.computeDirect(scatter);
      const Vec3<S> ev = es.eigenvalues();
      planar = ev(2) > S(0) && ev(1) / ev(2) >= kRankRatio<S>;
      normals[s] = es.eigenvectors().col(0);
    }
    if (!planar) continue;
    Calibration<S> trial;
    const Status st = TranslationStep(rot, normals, &work.translation, &trial);
    if (st != Status::kOk) {
      if (status == Status::kDegenerateOrientations) status = st;
      continue;
    }
    S cost = S(0);
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const CaptureTerms<S> t = EvaluateCapture(c, trial.flange_T_sensor, trial.planes[c.station]);
      cost += t.ok ? t.r.squaredNorm() : std::numeric_limits<S>::infinity();
    }
    if (status != Status::kOk || cost < best_cost) {
      other_cost = best_cost;
      best_cost = cost;
      *out = trial;
      status = Status::kOk;
    } else {
      other_cost = cost;
    }
  }
  // When every capture views one point of its plate (wrist rotations about
  // the viewed point and no translations), the half-turned sensor on the far
  // side of the plate (the point reflection through it) fits the data
  // exactly as well: the translation is ambiguous by twice the standoff.
  if (status == Status::kOk && !(other_cost > S(4) * best_cost)) return Status::kDegenerateOrientations;
  out->method = InitMethod::kLineDirections;
  return status;
}

template <typename S>
Status Engine<S>::Initialise(Calibration<S>* out) const {
  const Status cf = ClosedForm(out);
  if (cf != Status::kDegenerateTranslations && cf != Status::kDegenerateOrientations) return cf;
  return LineDirections(out) == Status::kOk ? Status::kOk : cf;
}

template <typename S>
Status Engine<S>::Refine(Calibration<S>* cal) const {
  detail::RefineWork<S>& work = *ws_.template Begin<detail::RefineWork<S>>();
  Transform<S> he = cal->flange_T_sensor;
  Plane<S>* planes = work.planes;
  for (std::size_t s = 0; s < station_count_; ++s) planes[s] = cal->planes[s];
  S* weights = work.weights;
  S* scratch = work.scratch;
  NormalEquations<S>& normal = work.normal;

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
      rss += ObserveLine(captures_[j].moments).rss;
      dof += static_cast<S>(captures_[j].moments.count()) - S(2);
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
    Eigen::Matrix<S, 2, 6> jp;
    Vec2<S> b;
    if (!PoseJacobian(c, he, planes[c.station], &jp, &b)) return false;
    const ObservedLine<S> seen = ObserveLine(c.moments);
    *e = b - seen.b;
    *c0 = point_var * seen.inv_hth;
    *a_t = jp.template leftCols<3>() * jp.template leftCols<3>().transpose();
    *a_r = jp.template rightCols<3>() * jp.template rightCols<3>().transpose();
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
      const CaptureTerms<S> t = EvaluateCapture(captures_[j], x, p[captures_[j].station], weight_of(j));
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
      const CaptureTerms<S> t = EvaluateCapture(captures_[j], he, planes[captures_[j].station], weight_of(j));
      const S per = pose_weighted ? S(1) : static_cast<S>(captures_[j].moments.count());
      scratch[j] = t.ok ? t.r.squaredNorm() / per : S(0);
      weights[j] = scratch[j];
    }
    std::nth_element(scratch, scratch + count_ / 2, scratch + count_);
    const S median = scratch[count_ / 2];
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
      const CaptureTerms<S> t = EvaluateCapture(c, he, planes[c.station], weight_of(j));
      if (!t.ok) return std::numeric_limits<S>::infinity();
      total += weights[j] * t.r.squaredNorm();
      normal.Add(t, c.station, weights[j]);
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
      Mat3<S>* hss_inv = work.hss_inv;
      normal.Reduce(mu, station_count_, &h_red, &g_red, hss_inv);
      const Vec6<S> dc = -h_red.ldlt().solve(g_red);
      if (!AllFinite(dc)) {
        mu *= S(10);
        continue;
      }
      Transform<S> he_new = he;
      he_new.rotation = he.rotation * ExpSO3<S>(dc.template head<3>());
      he_new.translation = he.translation + dc.template tail<3>();
      Plane<S>* planes_new = work.planes_new;
      for (std::size_t s = 0; s < station_count_; ++s) {
        const Vec3<S> ds = -hss_inv[s] * (normal.stations[s].g_s + normal.stations[s].h_cs.transpose() * dc);
        planes_new[s].normal = (planes[s].normal + TangentBasis(planes[s].normal) * ds.template head<2>()).normalized();
        planes_new[s].offset = planes[s].offset + ds(2);
      }
      const S new_cost = cost_at(he_new, planes_new, weights);
      if (std::isfinite(new_cost) && new_cost <= cost) {
        const S decrease = cost - new_cost;
        he = he_new;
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
  NormalEquations<double>& normal_d = work.normal_d;
  normal_d.Clear(station_count_);
  for (std::size_t j = 0; j < count_; ++j) {
    const Capture<S>& c = captures_[j];
    const CaptureTerms<S> t = EvaluateCapture(c, he, planes[c.station], weight_of(j));
    if (t.ok) normal_d.Add(t, c.station, static_cast<double>(weights[j]));
  }
  Mat6<double> h_red;
  Vec6<double> g_red;
  Mat3<double>* hss_inv = work.hss_inv_d;
  normal_d.Reduce(0.0, station_count_, &h_red, &g_red, hss_inv);
  Mat6<double> meat = Mat6<double>::Zero();
  double point_cost = 0.0;
  double points = 0.0;
  for (std::size_t j = 0; j < count_; ++j) {
    const Capture<S>& c = captures_[j];
    const CaptureTerms<S> t = EvaluateCapture(c, he, planes[c.station], weight_of(j));
    if (!t.ok) continue;
    const Vec3<double> r = t.r.template cast<double>();
    // The residual in millimetres (moment form) for the reported RMS.
    const Vec3<double> r_mm =
        pose_weighted ? EvaluateCapture(c, he, planes[c.station]).r.template cast<double>() : r;
    const Vec6<double> gj =
        static_cast<double>(weights[j]) *
        (t.j_c.template cast<double>().transpose() * r -
         normal_d.stations[c.station].h_cs * (hss_inv[c.station] * (t.j_s.template cast<double>().transpose() * r)));
    meat += gj * gj.transpose();
    point_cost += r_mm.squaredNorm();
    points += static_cast<double>(c.moments.count());
  }
  const Eigen::LDLT<Mat6<double>> h_ldlt(h_red);
  // Column by column: a matrix right-hand side takes Eigen's blocked
  // triangular solver, which allocates its workspace.
  Mat6<double> h_inv;
  for (int i = 0; i < 6; ++i) h_inv.col(i) = h_ldlt.solve(Vec6<double>::Unit(i));
  // CR1 small-sample correction: the captures' residuals have given up
  // 6 + 3 per station degrees of freedom to the fit, which the plain
  // sandwich ignores (it then understates sigma by 20-30 % at 77 captures).
  const double clusters = static_cast<double>(count_);
  const double params = 6.0 + 3.0 * static_cast<double>(station_count_);
  const double small_sample = clusters > params ? clusters / (clusters - params) : 1.0;
  const Mat6<double> cov = small_sample * (h_inv * meat * h_inv);
  // Rotation perturbation is about the sensor axes; report about the flange axes.
  const Mat3<double> he_rot = he.rotation.template cast<double>();
  const Mat3<double> cov_rot = he_rot * cov.template block<3, 3>(0, 0) * he_rot.transpose();
  // Singular values of the symmetric positive semi-definite reduced matrix
  // are its eigenvalues (JacobiSVD is heap-free at fixed size; the iterative
  // SelfAdjointEigenSolver is not at every optimisation level).
  const auto& svd = work.svd.compute(h_red);

  cal->flange_T_sensor = he;
  for (std::size_t s = 0; s < station_count_; ++s) cal->planes[s] = planes[s];
  cal->rotation_sigma = cov_rot.diagonal().cwiseMax(0.0).cwiseSqrt().template cast<S>();
  cal->translation_sigma = cov.template block<3, 3>(3, 3).diagonal().cwiseMax(0.0).cwiseSqrt().template cast<S>();
  cal->residual_rms = static_cast<S>(points > 0.0 ? std::sqrt(point_cost / points) : 0.0);
  cal->iterations = iter;
  cal->point_sigma = std::sqrt(point_var);
  cal->pose_sigma_translation = pose_weighted ? std::sqrt(var_t) : S(0);
  cal->pose_sigma_rotation = pose_weighted ? std::sqrt(var_r) : S(0);
  cal->weakest_direction_eigenvalue = static_cast<S>(svd.singularValues()(5));
  if (!FiniteTransform(he) || !AllFinite(cal->rotation_sigma) || !AllFinite(cal->translation_sigma)) {
    return Status::kNotConverged;
  }
  return Status::kOk;
}

template <typename S>
Status Engine<S>::Solve(Calibration<S>* out) const {
  const Status init = Initialise(out);
  if (init != Status::kOk) return init;
  return Refine(out);
}

template class Engine<float>;
template class Engine<double>;

}  // namespace planecal
