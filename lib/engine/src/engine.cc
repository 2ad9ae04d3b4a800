// The calibration engine: captures, the closed form from orientation groups
// and the translation step both initialisers share. The line-direction
// initialiser and the refinement have translation units of their own
// (engine_line_directions.cc, engine_refine.cc), which compile in parallel.
#include "planecal/engine.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "engine_terms.h"
#include "planecal/scalar.h"

namespace planecal {

// The engine's internals: engine_terms.h and engine_workspace.h.
using namespace detail;

template <typename S>
Result<Capture<S>> Capture<S>::Make(const Transform<S>& base_T_flange, const Moments<S>& moments,
                                    std::uint8_t station) {
  if (!FiniteTransform(base_T_flange)) return Status::kBadInput;
  if (moments.count() > 0xFFFFFFFFu) return Status::kCapacityExceeded;
  const Result<LineEstimate<S>> fit = FitLine(moments);
  if (!fit.ok()) return fit.status();
  Capture c;
  const Quat<S> q(base_T_flange.rotation);
  const S inverse_norm = S(1) / std::sqrt(q.coeffs().squaredNorm());
  for (int i = 0; i < 4; ++i) c.q_[i] = q.coeffs()((i + 3) % 4) * inverse_norm;  // coeffs are x, y, z, w
  // It must give the rotation back: otherwise the matrix was none (not
  // orthonormal, or a reflection) and the quaternion would silently stand
  // for another one.
  const Mat3<S> back = c.rotation();
  for (int i = 0; i < 9; ++i) {
    if (!(std::abs(back(i) - base_T_flange.rotation(i)) < S(1e-3))) return Status::kBadInput;
  }
  for (int i = 0; i < 3; ++i) c.t_[i] = base_T_flange.translation(i);
  c.mean_[0] = moments.mean().x();
  c.mean_[1] = moments.mean().y();
  // The line's direction (its normal is the direction's left normal), and
  // the scatter's eigenvalues: the small one as FitLine found it (no
  // cancellation), the large one from the trace.
  const Vec2<S>& n = fit->line.normal;
  c.axis_[0] = n.y();
  c.axis_[1] = -n.x();
  const S count = static_cast<S>(moments.count());
  c.across_ = fit->residual_variance * count;
  c.along_ = std::max(moments.frame_scatter().trace() - c.across_, S(0));
  c.count_ = static_cast<std::uint32_t>(moments.count());
  c.station_ = station;
  return c;
}

template <typename S>
Status Engine<S>::AddCapture(std::uint32_t station_id, const Transform<S>& base_T_flange, const LineFit<S>& fit) {
  std::size_t station = 0;
  while (station < station_count_ && station_ids_[station] != station_id) ++station;
  const Result<Capture<S>> made =
      Capture<S>::Make(base_T_flange, fit.moments, static_cast<std::uint8_t>(station < kMaxStations ? station : 0));
  if (!made.ok()) return made.status() == Status::kCapacityExceeded ? made.status() : Status::kBadInput;
  if (station == station_count_) {
    if (station_count_ == kMaxStations) return Status::kCapacityExceeded;
    station_ids_[station_count_++] = station_id;
  }
  if (count_ == kMaxCaptures) return Status::kCapacityExceeded;
  captures_[count_++] = *made;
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
    const Mat3<S> r_rotation = r.rotation();
    const std::uint16_t g = static_cast<std::uint16_t>(groups++);
    Vec2<S> normal_sum = Vec2<S>::Zero();
    std::size_t members = 0;
    for (std::size_t j = ref; j < count_; ++j) {
      const Capture<S>& c = captures_[j];
      if (group_of[j] != 0xFFFF || c.station() != r.station()) continue;
      if (RotationAngle(r_rotation, c.rotation()) > config_.group_rotation_tolerance) continue;
      group_of[j] = g;
      normal_sum += static_cast<S>(c.count()) * c.line().normal;
      ++members;
    }
    if (members < 4) continue;  // three translations need four captures
    const Vec2<S> l = normal_sum.normalized();
    // (t_j - t_ref) . u = o_j - o_ref, with o_j through each capture's mean.
    Mat3<S> a = Mat3<S>::Zero();
    Vec3<S> b = Vec3<S>::Zero();
    const S o_ref = -l.dot(r.mean());
    for (std::size_t j = ref + 1; j < count_; ++j) {
      if (group_of[j] != g) continue;
      const Capture<S>& c = captures_[j];
      const Vec3<S> dt = c.translation() - r.translation();
      const S d_o = -l.dot(c.mean()) - o_ref;
      a += dt * dt.transpose();
      b += dt * d_o;
    }
    S smallest = S(0);
    const S ratio = ConditionRatio(a, &smallest);
    const S min_spread = static_cast<S>(kMinTranslationSpreadMm);
    if (ratio < kRankRatio<S> || smallest < min_spread * min_spread) continue;
    const Vec3<S> u = SolveSpd(a, b);
    const S u_norm = u.norm();
    if (!(u_norm > S(0)) || !std::isfinite(u_norm)) continue;
    const Vec3<S> n = u / u_norm;
    const S lambda = S(1) / u_norm;
    const Vec3<S> m = r_rotation.transpose() * n;
    const Vec2<S> k = lambda * l;
    mtm += m * m.transpose();
    mk_x += m * k.x();
    mk_z += m * k.y();
    // The sign of n follows the line's sign convention; align per station.
    Vec3<S>& sum = station_normal_sum[r.station()];
    sum += (sum.dot(n) < S(0) ? -n : n) * static_cast<S>(members);
    ++useful_groups;
  }
  for (std::size_t s = 0; s < station_count_; ++s) {
    if (station_normal_sum[s].squaredNorm() == S(0)) return Status::kDegenerateTranslations;
  }
  if (useful_groups < 3 || ConditionRatio(mtm) < kRankRatio<S>) return Status::kDegenerateOrientations;
  Eigen::Matrix<S, 3, 2> rhs;
  rhs << mk_x, mk_z;
  const Eigen::Matrix<S, 3, 2> r13 = SolveSpd(mtm, rhs);
  const Vec3<S> r1 = r13.col(0);
  const Vec3<S> r3 = r13.col(1);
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
    const Vec3<S>& n = normals[c.station()];
    const Mat3<S> rj = c.rotation();
    const Line<S> line = c.line();
    const Vec2<S> a01(n.dot(rj * rot.col(0)), n.dot(rj * rot.col(2)));
    const S lambda_j = a01.dot(line.normal);
    const Vec3<S> g = rj.transpose() * n;
    const S rhs = lambda_j * line.offset - n.dot(c.translation());
    gg[c.station()] += g * g.transpose();
    g_sum[c.station()] += g;
    g_rhs[c.station()] += g * rhs;
    rhs_sum[c.station()] += rhs;
    n_s[c.station()] += S(1);
  }
  Mat3<S> a = Mat3<S>::Zero();
  Vec3<S> b = Vec3<S>::Zero();
  for (std::size_t s = 0; s < station_count_; ++s) {
    a += gg[s] - g_sum[s] * g_sum[s].transpose() / n_s[s];
    b += g_rhs[s] - g_sum[s] * (rhs_sum[s] / n_s[s]);
  }
  if (ConditionRatio(a) < kRankRatio<S>) return Status::kDegenerateRotations;
  const Vec3<S> t = SolveSpd(a, b);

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

template <typename S>
Status Engine<S>::Initialise(Calibration<S>* out) const {
  const Status cf = ClosedForm(out);
  if (cf != Status::kDegenerateTranslations && cf != Status::kDegenerateOrientations) return cf;
  return LineDirections(out) == Status::kOk ? Status::kOk : cf;
}

template <typename S>
Status Engine<S>::Solve(Calibration<S>* out) const {
  const Status init = Initialise(out);
  if (init != Status::kOk) return init;
  return Refine(out);
}

// Instantiates the members defined here; LineDirections and Refine are
// instantiated in their own files.
template class Capture<float>;
template class Capture<double>;
template class Engine<float>;
template class Engine<double>;

}  // namespace planecal
