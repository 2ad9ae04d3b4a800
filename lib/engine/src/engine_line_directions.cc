// The line-direction initialiser (method.md): the hand-eye rotation from
// the directions of the captures' lines when there are no translation groups.
#include "planecal/engine.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "engine_terms.h"
#include "small_matrix.h"
#include "planecal/scalar.h"

namespace planecal {

// The engine's internals: engine_terms.h and engine_workspace.h.
using namespace detail;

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
  using Work = detail::LineDirectionsWork<S>;
  typename Work::Lifted& lifted = *work.template Begin<typename Work::Lifted>();
  for (std::size_t s = 0; s < station_count_; ++s) {
    auto& a = lifted.lifted;
    a.setZero();
    std::size_t members = 0;
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      if (c.station() != s) continue;
      const Vec2<double> u = -c.axis().template cast<double>();  // the line normal turned clockwise
      const Mat3<double> base_R_flange = c.rotation().template cast<double>();
      VecL& phi = lifted.phi;
      for (int i = 0; i < 3; ++i) {
        for (int k = 0; k < 3; ++k) {
          phi(i * 6 + k * 2) = base_R_flange(i, k) * u.x();
          phi(i * 6 + k * 2 + 1) = base_R_flange(i, k) * u.y();
        }
      }
      a.noalias() += phi * phi.transpose();  // no 18x18 temporary on the stack
      ++members;
    }
    if (members < kLifted - 1) continue;
    // a is symmetric positive semi-definite: its eigenvalues are its
    // singular values (a negative one is rounding and counts as zero).
    if (!SymmetricEigen(a.data(), kLifted, lifted.lifted_vectors.data(), lifted.lifted_values.data())) continue;
    const VecL sv = lifted.lifted_values.cwiseMax(0.0);
    if (!(sv(0) > 0.0)) continue;
    // A null space of one dimension: the second-smallest singular value is
    // resolvable and well above the smallest (which noise lifts off zero).
    const double separation = sv(kLifted - 2) / sv(0);
    if (separation > kLiftedRankRatio && sv(kLifted - 1) < kLiftedGap * sv(kLifted - 2) &&
        separation > best_separation) {
      best_separation = separation;
      best = lifted.lifted_vectors.col(kLifted - 1);
    }
  }
  // Starts for the direction fit below: the lifted solution where a station
  // had enough orientations, then the 24 axis-aligned mounts (made when
  // tried, not stored).
  bool lifted_start = false;
  if (best_separation > 0.0) {
    Eigen::Matrix<double, 3, 6> y;
    for (int i = 0; i < 3; ++i) y.row(i) = best.template segment<6>(i * 6).transpose();
    // Y's right factor is the top eigenvector of Y^T Y.
    work.rank1.noalias() = y.transpose() * y;
    if (SymmetricEigen(work.rank1.data(), 6, work.rank1_vectors.data(), work.rank1_values.data())) {
      Vec6<double> xd = work.rank1_vectors.col(0);
      xd *= std::sqrt(2.0) / xd.norm();
      const Vec3<double> r1(xd(0), xd(2), xd(4));
      const Vec3<double> r3(xd(1), xd(3), xd(5));
      Mat3<double> approx;
      approx.col(0) = r1;
      approx.col(1) = r3.cross(r1);
      approx.col(2) = r3;
      work.lifted_start = NearestRotation<double>(approx);
      lifted_start = true;
    }
  }
  const std::size_t start_count = (lifted_start ? 1 : 0) + 24;
  const auto start = [&](std::size_t k) -> Mat3<double> {
    if (lifted_start) {
      if (k == 0) return work.lifted_start;
      --k;
    }
    const int axis = static_cast<int>(k / 4);  // the sensor's z along +-x, +-y, +-z of the flange
    const int turn = static_cast<int>(k % 4);  // and its x along the next axes, both signs
    Vec3<double> z = Vec3<double>::Zero();
    z(axis % 3) = axis < 3 ? 1.0 : -1.0;
    Vec3<double> x = Vec3<double>::Zero();
    x((axis + 1 + turn % 2) % 3) = turn < 2 ? 1.0 : -1.0;
    Mat3<double> m;
    m.col(0) = x;
    m.col(1) = z.cross(x);
    m.col(2) = z;
    return m;
  };
  // The lifted systems are done: their bytes hold the fit's from here on.
  typename Work::Directions& fit = *work.template Begin<typename Work::Directions>();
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
      rots[1 + k] = rot * CayleySO3<double>(d);
    }
    const int evaluations = jtj != nullptr ? 7 : 1;
    auto& normals = fit.direction_normals;
    for (int e = 0; e < evaluations; ++e) {
      for (std::size_t st = 0; st < station_count_; ++st) {
        Mat3<double> scatter = Mat3<double>::Zero();
        for (std::size_t j = 0; j < count_; ++j) {
          const Capture<S>& c = captures_[j];
          if (c.station() != st) continue;
          const Vec3<double> u(-static_cast<double>(c.axis().x()), 0.0, -static_cast<double>(c.axis().y()));
          const Vec3<double> d = c.rotation().template cast<double>() * (rots[e] * u);
          scatter += d * d.transpose();
        }
        Mat3<double> vectors;
        SymmetricEigen3(scatter, &vectors);
        normals[e][st] = vectors.col(0);
      }
    }
    double cost = 0.0;
    if (jtj != nullptr) {
      jtj->setZero();
      jtr->setZero();
    }
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const Vec3<double> u(-static_cast<double>(c.axis().x()), 0.0, -static_cast<double>(c.axis().y()));
      const Mat3<double> base_R_flange = c.rotation().template cast<double>();
      auto residual = [&](int e) { return normals[e][c.station()].dot(base_R_flange * (rots[e] * u)); };
      const double r = residual(0);
      cost += r * r;
      if (jtj == nullptr) continue;
      Vec3<double> g;
      for (int k = 0; k < 3; ++k) {
        // The normal's sign is arbitrary per evaluation; align it to r's.
        double plus = residual(1 + 2 * k);
        double minus = residual(2 + 2 * k);
        if (normals[1 + 2 * k][c.station()].dot(normals[0][c.station()]) < 0.0) plus = -plus;
        if (normals[2 + 2 * k][c.station()].dot(normals[0][c.station()]) < 0.0) minus = -minus;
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
    Mat3<double> rot = start(k);
    double mu = 1e-3;
    Mat3<double> jtj;
    Vec3<double> jtr;
    double cost = direction_cost(rot, &jtj, &jtr);
    for (int iter = 0; iter < 30; ++iter) {
      Mat3<double> h = jtj;
      h.diagonal() += mu * (jtj.diagonal().array() + 1e-12).matrix();
      const Vec3<double> step = -SolveSpd(h, jtr);
      if (!AllFinite(step)) break;
      const Mat3<double> trial = rot * CayleySO3<double>(step);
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
  const Vec3<double> jev = SymmetricEigen3(best_jtj);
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
    Vec3<S>* normals = fit.normals;
    bool planar = true;
    for (std::size_t s = 0; s < station_count_ && planar; ++s) {
      Mat3<S> scatter = Mat3<S>::Zero();
      for (std::size_t j = 0; j < count_; ++j) {
        const Capture<S>& c = captures_[j];
        if (c.station() != s) continue;
        const Vec3<S> d = c.rotation() * rot * Vec3<S>(-c.axis().x(), S(0), -c.axis().y());
        scatter += d * d.transpose();
      }
      Mat3<S> vectors;
      const Vec3<S> ev = SymmetricEigen3(scatter, &vectors);
      planar = ev(2) > S(0) && ev(1) / ev(2) >= kRankRatio<S>;
      normals[s] = vectors.col(0);
    }
    if (!planar) continue;
    Calibration<S> trial;
    const Status st = TranslationStep(rot, normals, &fit.translation, &trial);
    if (st != Status::kOk) {
      if (status == Status::kDegenerateOrientations) {
        status = st;
        out->undetermined_axis = trial.undetermined_axis;
      }
      continue;
    }
    S cost = S(0);
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const CaptureTerms<S> t = EvaluateCapture(c, trial.flange_T_sensor, trial.planes[c.station()]);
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

template Status Engine<float>::LineDirections(Calibration<float>*) const;
template Status Engine<double>::LineDirections(Calibration<double>*) const;

}  // namespace planecal
