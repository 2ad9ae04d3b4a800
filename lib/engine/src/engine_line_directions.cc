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
  // singular values span 1e3 at 10-30 degree tilts, its normal equations'
  // eigenvalues 1e6), so it is solved in the square-root form: each
  // station's rows rotated into a triangular factor, whose singular values
  // one-sided Jacobi resolves in S.
  detail::LineDirectionsWork<S>& work = *ws_.template Begin<detail::LineDirectionsWork<S>>();
  constexpr int kLifted = detail::LineDirectionsWork<S>::kLifted;
  using VecL = Eigen::Matrix<S, kLifted, 1>;
  S best_separation = S(0);
  VecL& best = work.best;
  best.setZero();
  using Work = detail::LineDirectionsWork<S>;
  typename Work::Lifted& lifted = *work.template Begin<typename Work::Lifted>();
  for (std::size_t s = 0; s < station_count_; ++s) {
    // The factor in the singular vectors' bytes, which it leaves before
    // they are written.
    static_assert(sizeof(TriangularFactor<S, kLifted>) <= sizeof(lifted.lifted_vectors), "factor storage");
    TriangularFactor<S, kLifted>& factor = *new (static_cast<void*>(lifted.lifted_vectors.data())) TriangularFactor<S, kLifted>;
    factor.Clear();
    std::size_t members = 0;
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      if (c.station() != s) continue;
      const Vec2<S> u = -c.axis();  // the line normal turned clockwise
      const Mat3<S>& base_R_flange = c.rotation();
      S* phi = lifted.phi;
      for (int i = 0; i < 3; ++i) {
        for (int k = 0; k < 3; ++k) {
          phi[i * 6 + k * 2] = base_R_flange(i, k) * u.x();
          phi[i * 6 + k * 2 + 1] = base_R_flange(i, k) * u.y();
        }
      }
      factor.AddRow(phi, 0);
      ++members;
    }
    if (members < kLifted - 1) continue;
    auto& a = lifted.lifted;
    for (int col = 0; col < kLifted; ++col) {
      for (int row = 0; row < kLifted; ++row) a(row, col) = row <= col ? factor(row, col) : S(0);
    }
    if (!SingularValues(a.data(), kLifted, kLifted, lifted.lifted_vectors.data(), lifted.lifted_values.data())) continue;
    // The tests on the squares of the singular values: the eigenvalues of
    // the lifted normal equations.
    const VecL sv = lifted.lifted_values.cwiseProduct(lifted.lifted_values);
    if (!(sv(0) > S(0))) continue;
    // A null space of one dimension: the second-smallest singular value is
    // resolvable and well above the smallest (which noise lifts off zero).
    const S separation = sv(kLifted - 2) / sv(0);
    if (separation > S(kLiftedRankRatio) && sv(kLifted - 1) < S(kLiftedGap) * sv(kLifted - 2) &&
        separation > best_separation) {
      best_separation = separation;
      best = lifted.lifted_vectors.col(kLifted - 1);
    }
  }
  // Starts for the direction fit below: the lifted solution where a station
  // had enough orientations, then the 24 axis-aligned mounts (made when
  // tried, not stored).
  bool lifted_start = false;
  if (best_separation > S(0)) {
    Eigen::Matrix<S, 3, 6> y;
    for (int i = 0; i < 3; ++i) y.row(i) = best.template segment<6>(i * 6).transpose();
    // Y's right factor is the top eigenvector of Y^T Y.
    work.rank1.noalias() = y.transpose() * y;
    if (SymmetricEigen(work.rank1.data(), 6, work.rank1_vectors.data(), work.rank1_values.data())) {
      Vec6<S> xd = work.rank1_vectors.col(0);
      xd *= std::sqrt(S(2)) / xd.norm();
      const Vec3<S> r1(xd(0), xd(2), xd(4));
      const Vec3<S> r3(xd(1), xd(3), xd(5));
      Mat3<S> approx;
      approx.col(0) = r1;
      approx.col(1) = r3.cross(r1);
      approx.col(2) = r3;
      work.lifted_start = NearestRotation<S>(approx);
      lifted_start = true;
    }
  }
  const std::size_t start_count = (lifted_start ? 1 : 0) + 24;
  const auto start = [&](std::size_t k) -> Mat3<S> {
    if (lifted_start) {
      if (k == 0) return work.lifted_start;
      --k;
    }
    const int axis = static_cast<int>(k / 4);  // the sensor's z along +-x, +-y, +-z of the flange
    const int turn = static_cast<int>(k % 4);  // and its x along the next axes, both signs
    Vec3<S> z = Vec3<S>::Zero();
    z(axis % 3) = axis < 3 ? S(1) : S(-1);
    Vec3<S> x = Vec3<S>::Zero();
    x((axis + 1 + turn % 2) % 3) = turn < 2 ? S(1) : S(-1);
    Mat3<S> m;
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
  // bounded: 25 starts, 30 iterations each. The limits that rounding sets
  // on the differences, the stopping rule and the rank test are S's.
  constexpr bool kFloat = sizeof(S) == sizeof(float);
  auto direction_cost = [&](const Mat3<S>& rot, Mat3<S>* jtj, Vec3<S>* jtr) -> S {
    // The cost and, when asked, its Gauss-Newton terms by central
    // differences (a step near the cube root of S's rounding unit).
    const S kStep = kFloat ? S(1e-3) : S(1e-6);
    Mat3<S> rots[7];
    rots[0] = rot;
    for (int k = 0; k < 6; ++k) {
      Vec3<S> d = Vec3<S>::Zero();
      d(k / 2) = (k % 2 == 0) ? kStep : -kStep;
      rots[1 + k] = rot * CayleySO3<S>(d);
    }
    const int evaluations = jtj != nullptr ? 7 : 1;
    auto& normals = fit.direction_normals;
    for (int e = 0; e < evaluations; ++e) {
      for (std::size_t st = 0; st < station_count_; ++st) {
        Mat3<S> scatter = Mat3<S>::Zero();
        for (std::size_t j = 0; j < count_; ++j) {
          const Capture<S>& c = captures_[j];
          if (c.station() != st) continue;
          const Vec3<S> u(-c.axis().x(), S(0), -c.axis().y());
          const Vec3<S> d = c.rotation() * (rots[e] * u);
          scatter += d * d.transpose();
        }
        Mat3<S> vectors;
        SymmetricEigen3(scatter, &vectors);
        normals[e][st] = vectors.col(0);
      }
    }
    S cost = S(0);
    if (jtj != nullptr) {
      jtj->setZero();
      jtr->setZero();
    }
    for (std::size_t j = 0; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      const Vec3<S> u(-c.axis().x(), S(0), -c.axis().y());
      const Mat3<S>& base_R_flange = c.rotation();
      auto residual = [&](int e) { return normals[e][c.station()].dot(base_R_flange * (rots[e] * u)); };
      const S r = residual(0);
      cost += r * r;
      if (jtj == nullptr) continue;
      Vec3<S> g;
      for (int k = 0; k < 3; ++k) {
        // The normal's sign is arbitrary per evaluation; align it to r's.
        S plus = residual(1 + 2 * k);
        S minus = residual(2 + 2 * k);
        if (normals[1 + 2 * k][c.station()].dot(normals[0][c.station()]) < S(0)) plus = -plus;
        if (normals[2 + 2 * k][c.station()].dot(normals[0][c.station()]) < S(0)) minus = -minus;
        g(k) = (plus - minus) / (S(2) * kStep);
      }
      *jtj += g * g.transpose();
      *jtr += g * r;
    }
    return cost;
  };
  const S min_step = kFloat ? S(1e-6) : S(1e-10);
  const S min_decrease = kFloat ? S(1e-6) : S(1e-15);
  Mat3<S> best_rot = Mat3<S>::Identity();
  S best_direction_cost = std::numeric_limits<S>::infinity();
  Mat3<S> best_jtj = Mat3<S>::Zero();
  for (std::size_t k = 0; k < start_count; ++k) {
    Mat3<S> rot = start(k);
    S mu = S(1e-3);
    Mat3<S> jtj;
    Vec3<S> jtr;
    S cost = direction_cost(rot, &jtj, &jtr);
    for (int iter = 0; iter < 30; ++iter) {
      Mat3<S> h = jtj;
      h.diagonal() += mu * (jtj.diagonal().array() + S(1e-12)).matrix();
      const Vec3<S> step = -SolveSpd(h, jtr);
      if (!AllFinite(step)) break;
      const Mat3<S> trial = rot * CayleySO3<S>(step);
      const S trial_cost = direction_cost(trial, nullptr, nullptr);
      if (trial_cost < cost) {
        rot = trial;
        mu = std::max(mu / S(3), S(1e-12));
        const S before = cost;
        cost = direction_cost(rot, &jtj, &jtr);
        if (step.norm() < min_step || before - cost < min_decrease * before) break;
      } else {
        mu *= S(10);
        if (mu > S(1e8)) break;
      }
    }
    if (cost < best_direction_cost) {
      best_direction_cost = cost;
      best_rot = rot;
      best_jtj = jtj;
    }
  }
  // The directions must fix all three rotation axes (to what S resolves of
  // them), and fit to the noise (a wrong basin leaves degrees of misfit:
  // RMS above 0.5 degrees).
  const Vec3<S> jev = SymmetricEigen3(best_jtj);
  const S rms = std::sqrt(best_direction_cost / static_cast<S>(count_));
  const S min_ratio = kFloat ? kRankRatio<S> : S(1e-8);
  if (!(jev(2) > S(0)) || jev(0) / jev(2) < min_ratio || !(rms < S(8.7e-3))) return Status::kDegenerateOrientations;
  // R and R turned half a turn about the sensor's y axis fit the directions
  // alike; the offsets tell them apart.
  Status status = Status::kDegenerateOrientations;
  S best_cost = std::numeric_limits<S>::infinity();
  S other_cost = std::numeric_limits<S>::infinity();
  for (int sign = 0; sign < 2; ++sign) {
    Mat3<S> flip = Mat3<S>::Identity();
    if (sign == 1) flip.diagonal() = Vec3<S>(S(-1), S(1), S(-1));
    const Mat3<S> rot = best_rot * flip;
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
