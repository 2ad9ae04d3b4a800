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
  c.sweep_ = kNoSweep;
  return c;
}

template <typename S>
Status Engine<S>::AddCapture(std::uint32_t station_id, const Transform<S>& base_T_flange, const LineFit<S>& fit) {
  std::size_t station = 0;
  while (station < station_count_ && station_ids_[station] != station_id) ++station;
  const Result<Capture<S>> made =
      Capture<S>::Make(base_T_flange, fit.moments, static_cast<std::uint8_t>(station < kMaxStations ? station : 0));
  if (!made.ok()) return made.status() == Status::kCapacityExceeded ? made.status() : Status::kBadInput;
  // Both capacities are checked before anything changes: a refused capture
  // leaves no station behind.
  if (count_ == kMaxCaptures) return Status::kCapacityExceeded;
  if (station == station_count_) {
    if (station_count_ == kMaxStations) return Status::kCapacityExceeded;
    station_ids_[station_count_++] = station_id;
  }
  captures_[count_++] = *made;
  return Status::kOk;
}

namespace {

// The moments of a sweep's line at one instant: count and mean, and the
// (x, z) scatter with the drift along t removed (cond), taken into its own
// principal frame in double, where the small residual scatter is not a
// difference of large numbers (detail::MajorAxis).
template <typename S>
Moments<S> InstantMoments(std::size_t count, const Vec2<double>& mean, const Mat2<double>& cond) {
  Vec2<double> axis = detail::MajorAxis(cond(0, 0), cond(0, 1), cond(1, 1));
  const double length = axis.norm();
  axis = length > 0.0 ? Vec2<double>(axis / length) : Vec2<double>(1.0, 0.0);
  Mat2<double> frame;
  frame.col(0) = axis;
  frame.col(1) = Vec2<double>(-axis.y(), axis.x());
  const Mat2<double> frame_scatter = frame.transpose() * cond * frame;
  return Moments<S>::FromParts(count, mean.template cast<S>(), axis.template cast<S>(), frame_scatter.template cast<S>());
}

}  // namespace

template <typename S>
Status Engine<S>::AddSweep(std::uint32_t station_id, const Transform<S>& base_T_flange, const Vec3<S>& velocity,
                           const SweepMoments& moments) {
  if constexpr (!kSweepsCompiled) return Status::kCapacityExceeded;
  if (!AllFinite(velocity) || !AllFinite(moments.mean) || !AllFinite(moments.scatter)) return Status::kBadInput;
  const double tt = moments.scatter(2, 2);
  if (!(tt > 0.0)) return Status::kBadInput;
  // The line at one instant: the (x, z) scatter with the drift along t
  // removed, S_uu - S_ut S_ut^T / S_tt (method.md, "Sweeps").
  if (!AllFinite(moments.cross_e) || !std::isfinite(moments.scatter_ee) || moments.scatter_ee < 0.0 ||
      !std::isfinite(moments.mean_a) ||
      !AllFinite(moments.sideways) || !AllFinite(moments.cross_sideways)) {
    return Status::kBadInput;
  }
  // The sideways direction as (cos, sin) of its angle about the velocity
  // (detail::TangentBasis of its direction, as SidewaysTerm reads it): it
  // must lie across the velocity.
  std::int16_t sideways[2] = {0, 0};
  if (moments.sideways.squaredNorm() > 0.0) {
    const double speed = velocity.template cast<double>().norm();
    if (!(speed > 0.0)) return Status::kBadInput;
    const Eigen::Matrix<double, 3, 2> b = detail::TangentBasis(Vec3<double>(velocity.template cast<double>() / speed));
    const Vec2<double> e = b.transpose() * moments.sideways;
    const double length = e.norm();
    if (!(length > 0.5 * moments.sideways.norm())) return Status::kBadInput;
    // To the nearest unit of 1 / 32767 (no libm call: the value is within +-32767).
    const auto units = [](double x) { return static_cast<std::int16_t>(x >= 0.0 ? x + 0.5 : x - 0.5); };
    sideways[0] = units(32767.0 * e.x() / length);
    sideways[1] = units(32767.0 * e.y() / length);
  }
  const Vec2<double> ut = moments.scatter.block<2, 1>(0, 2);
  const Mat2<double> cond = moments.scatter.block<2, 2>(0, 0) - ut * ut.transpose() / tt;
  LineFit<S> fit;
  fit.moments = InstantMoments<S>(moments.count, Vec2<double>(moments.mean.x(), moments.mean.y()), cond);
  if (sweep_count_ == kMaxSweeps) return Status::kCapacityExceeded;
  const Status added = AddCapture(station_id, base_T_flange, fit);
  if (added != Status::kOk) return added;
  SweepPart<S>& part = sweeps_[sweep_count_];
  for (int i = 0; i < 3; ++i) part.velocity[i] = velocity(i);
  part.scatter_tt = static_cast<S>(tt);
  part.slope[0] = static_cast<S>(ut.x() / tt);
  part.slope[1] = static_cast<S>(ut.y() / tt);
  for (int i = 0; i < 3; ++i) part.cross_e[i] = static_cast<S>(moments.cross_e(i));
  part.scatter_ee = static_cast<S>(moments.scatter_ee);
  part.mean_a = static_cast<float>(moments.mean_a);
  part.sideways[0] = sideways[0];
  part.sideways[1] = sideways[1];
  const bool with_sideways = sideways[0] != 0 || sideways[1] != 0;
  part.cross_sideways[0] = with_sideways ? static_cast<float>(moments.cross_sideways.x()) : 0.0f;
  part.cross_sideways[1] = with_sideways ? static_cast<float>(moments.cross_sideways.z()) : 0.0f;
  part.tau_at = S(0);
  captures_[count_ - 1].sweep_ = static_cast<std::uint16_t>(sweep_count_++);
  return Status::kOk;
}

template <typename S>
bool Engine<S>::ExpressSweepsAt(S tau) {
  bool any = false;
  for (std::size_t j = 0; j < count_; ++j) {
    Capture<S>& c = captures_[j];
    if (!c.is_sweep()) continue;
    SweepPart<S>& part = sweeps_[c.sweep()];
    if (!(part.scatter_ee > S(0))) continue;
    // The time t' = t + tau_at e moves to t' + delta e: its scatter and its
    // cross terms with (x, z) and e follow (method.md, "Sweeps"), and the
    // line at one instant, S_uu - S_ut' S_ut'^T / S_t't', with them.
    const double delta = static_cast<double>(tau) - static_cast<double>(part.tau_at);
    const double tt = static_cast<double>(part.scatter_tt);
    const Vec2<double> ut = Vec2<double>(static_cast<double>(part.slope[0]), static_cast<double>(part.slope[1])) * tt;
    const Vec2<double> ue(static_cast<double>(part.cross_e[0]), static_cast<double>(part.cross_e[1]));
    const double te = static_cast<double>(part.cross_e[2]);
    const double ee = static_cast<double>(part.scatter_ee);
    const Vec2<double> ut_new = ut + delta * ue;
    const double tt_new = tt + 2.0 * delta * te + delta * delta * ee;
    if (!(tt_new > 0.0)) continue;
    const Mat2<double> cond = SensorScatter(c.moments()) + ut * ut.transpose() / tt - ut_new * ut_new.transpose() / tt_new;
    const Result<Capture<S>> remade = Capture<S>::Make(
        c.base_T_flange(), InstantMoments<S>(c.count(), c.mean().template cast<double>(), cond), c.station());
    if (!remade.ok()) continue;
    const std::uint16_t sweep = c.sweep_;
    c = *remade;
    c.sweep_ = sweep;
    any = true;
    part.scatter_tt = static_cast<S>(tt_new);
    part.slope[0] = static_cast<S>(ut_new.x() / tt_new);
    part.slope[1] = static_cast<S>(ut_new.y() / tt_new);
    part.cross_e[2] = static_cast<S>(te + delta * ee);  // those with x and z do not depend on the time
    part.tau_at = tau;
  }
  return any;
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
  // Per station, the base direction its best group translated least along
  // (for the advice of kDegenerateTranslations), and that group's spread.
  S* best_spread = work.best_spread;
  for (std::size_t s = 0; s < station_count_; ++s) {
    station_normal_sum[s].setZero();
    work.weakest_translation[s] = Vec3<S>(S(0), S(0), S(1));
    best_spread[s] = S(-1);
  }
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
    if (members < 4) {  // three translations need four captures
      if (best_spread[r.station()] < S(0)) {
        // Too few members to speak of a spread: the viewing direction is the
        // one a translation must add.
        work.weakest_translation[r.station()] = r_rotation.col(2).normalized();
        best_spread[r.station()] = S(0);
      }
      continue;
    }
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
    Vec3<S> spread;
    Mat3<S> spread_vectors;
    const S ratio = ConditionRatio(a, &spread, &spread_vectors);
    const S smallest = spread(0);
    if (spread(1) > best_spread[r.station()]) {
      best_spread[r.station()] = spread(1);
      work.weakest_translation[r.station()] = spread_vectors.col(0);
    }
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
    if (station_normal_sum[s].squaredNorm() == S(0)) {
      out->undetermined_axis = work.weakest_translation[s];
      return Status::kDegenerateTranslations;
    }
  }
  Mat3<S> mtm_vectors;
  Vec3<S> mtm_values;
  if (ConditionRatio<S>(mtm, &mtm_values, &mtm_vectors) < kRankRatio<S> || useful_groups < 3) {
    // Normals that span a plane (one wrist orientation over plates tilted
    // about one axis): the captures outside the groups may still decide.
    if (useful_groups >= 2 && mtm_values(1) >= kRankRatio<S> * mtm_values(2)) {
      Vec3<S>* normals = work.normals;
      for (std::size_t s = 0; s < station_count_; ++s) normals[s] = station_normal_sum[s].normalized();
      if (ClosedFormInPlane(mtm_values, mtm_vectors, mk_x, mk_z, normals, &work.translation, out) == Status::kOk) {
        return Status::kOk;
      }
    }
    out->undetermined_axis = mtm_vectors.col(0);
    return Status::kDegenerateOrientations;
  }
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
Status Engine<S>::ClosedFormInPlane(const Vec3<S>& values, const Mat3<S>& vectors, const Vec3<S>& mk_x,
                                    const Vec3<S>& mk_z, const Vec3<S>* normals, detail::TranslationWork<S>* work,
                                    Calibration<S>* out) const {
  // Within the normals' plane r1 and r3 follow from the groups as before
  // (the pseudo-inverse of mtm on its two determined directions); along the
  // missing direction e only their size: r = r_0 +- sqrt(1 - |r_0|^2) e.
  // Each of the (at most four) sign choices gives a rotation, and the
  // translation step its translation and plates; the captures outside the
  // groups (other wrist orientations) must prefer one choice by far.
  Mat3<S> pinv = Mat3<S>::Zero();
  for (int k = 1; k < 3; ++k) pinv += vectors.col(k) * vectors.col(k).transpose() / values(k);
  const Vec3<S> r1_0 = pinv * mk_x;
  const Vec3<S> r3_0 = pinv * mk_z;
  const Vec3<S> e = vectors.col(0);
  const S alpha = std::sqrt(std::max(S(1) - r1_0.squaredNorm(), S(0)));
  const S beta = std::sqrt(std::max(S(1) - r3_0.squaredNorm(), S(0)));
  // The misfit a right choice leaves: the residual scatter of the lines and
  // their noise (the pooled point variance per equation).
  S floor = S(0);
  S rss = S(0);
  S point_dof = S(0);
  for (std::size_t j = 0; j < count_; ++j) {
    floor += captures_[j].scatter_across();
    rss += ObserveLine(captures_[j]).rss;
    point_dof += static_cast<S>(captures_[j].count()) - S(2);
  }
  floor += S(2) * static_cast<S>(count_) * (point_dof > S(0) ? rss / point_dof : S(0));
  Mat3<S> rotations[4];
  S misfits[4];
  int choices = 0;
  for (int choice = 0; choice < 4; ++choice) {
    const S sa = (choice & 1) != 0 ? S(1) : S(-1);
    const S sb = (choice & 2) != 0 ? S(1) : S(-1);
    if ((alpha == S(0) && sa > S(0)) || (beta == S(0) && sb > S(0))) continue;  // the same choice again
    const Vec3<S> r1 = r1_0 + sa * alpha * e;
    const Vec3<S> r3 = r3_0 + sb * beta * e;
    Mat3<S> approx;
    approx.col(0) = r1;
    approx.col(1) = r3.cross(r1);
    approx.col(2) = r3;
    const Mat3<S> rot = NearestRotation(approx);
    if (!AllFinite(rot) || TranslationStep(rot, normals, work, out) != Status::kOk) continue;
    S misfit = S(0);
    for (std::size_t j = 0; j < count_ && std::isfinite(misfit); ++j) {
      const Capture<S>& c = captures_[j];
      const CaptureTerms<S> t = EvaluateCapture(c, out->flange_T_sensor, out->planes[c.station()]);
      misfit = t.ok ? misfit + t.r.squaredNorm() : std::numeric_limits<S>::infinity();
    }
    rotations[choices] = rot;
    misfits[choices++] = misfit;
  }
  int best = -1;
  for (int k = 0; k < choices; ++k) {
    if (std::isfinite(misfits[k]) && (best < 0 || misfits[k] < misfits[best])) best = k;
  }
  if (best < 0) return Status::kDegenerateOrientations;
  // A rival is a choice that is another rotation, 0.05 rad (3 degrees) or
  // more away: where the sensor's x and z axes lie near the normals' plane
  // the choices nearly coincide, the groups decide alone and the refinement
  // starts close enough from either.
  for (int k = 0; k < choices; ++k) {
    if (k == best || RotationAngle(rotations[k], rotations[best]) < S(0.05)) continue;
    if (!(misfits[k] > S(25) * std::max(misfits[best], floor))) return Status::kDegenerateOrientations;
  }
  out->method = InitMethod::kSeedClosedForm;
  return TranslationStep(rotations[best], normals, work, out);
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
    const Mat3<S> base_R_flange = c.rotation();
    const Line<S> line = c.line();
    const Vec2<S> a01(n.dot(base_R_flange * rot.col(0)), n.dot(base_R_flange * rot.col(2)));
    const S lambda_j = a01.dot(line.normal);
    const Vec3<S> g = base_R_flange.transpose() * n;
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
  // The ratio alone is scale-free: captures at one wrist orientation leave
  // a matrix of rounding, whose ratio can be anything. Each capture adds a
  // unit g g^T less its station's mean, so the largest eigenvalue must also
  // stand above the rounding of that many unit terms.
  Mat3<S> a_vectors;
  Vec3<S> a_values;
  const S rounding = S(100) * std::numeric_limits<S>::epsilon() * static_cast<S>(count_);
  if (ConditionRatio<S>(a, &a_values, &a_vectors) < kRankRatio<S> || !(a_values(2) > rounding)) {
    out->undetermined_axis = a_vectors.col(0);
    return Status::kDegenerateRotations;
  }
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
  // The refusal is the closed form's, so is the direction it names (the
  // line-direction initialiser's would describe another test).
  const Vec3<S> undetermined = out->undetermined_axis;
  if (LineDirections(out) == Status::kOk) return Status::kOk;
  out->undetermined_axis = undetermined;
  return cf;
}

template <typename S>
void Engine<S>::LeaveOutSparseStations(Calibration<S>* out) {
  all_count_ = count_;
  all_station_count_ = station_count_;
  out->unused_station_count = 0;
  // Captures per station (the workspace is free before the solve starts).
  std::uint16_t per_station[kMaxStations] = {};
  for (std::size_t j = 0; j < count_; ++j) ++per_station[captures_[j].station()];
  std::uint8_t new_index[kMaxStations];
  std::size_t used = 0;
  for (std::size_t s = 0; s < station_count_; ++s) {
    if (per_station[s] >= config_.min_station_captures) new_index[s] = static_cast<std::uint8_t>(used++);
  }
  std::size_t unused = used;
  for (std::size_t s = 0; s < station_count_; ++s) {
    if (per_station[s] < config_.min_station_captures) {
      out->unused_station_ids[out->unused_station_count++] = station_ids_[s];
      new_index[s] = static_cast<std::uint8_t>(unused++);
    }
  }
  for (std::size_t j = 0; j < count_; ++j) order_[j] = static_cast<std::uint16_t>(j);
  for (std::size_t s = 0; s < station_count_; ++s) station_order_[new_index[s]] = static_cast<std::uint8_t>(s);
  if (used == station_count_) return;
  // Renumber the stations, then move the left-out captures to the end
  // keeping the order of both parts (a stable partition by insertion: a
  // few captures move, each past the used ones after it).
  std::uint32_t ids[kMaxStations];
  for (std::size_t s = 0; s < station_count_; ++s) ids[new_index[s]] = station_ids_[s];
  for (std::size_t s = 0; s < station_count_; ++s) station_ids_[s] = ids[s];
  for (std::size_t j = 0; j < count_; ++j) captures_[j].station_ = new_index[captures_[j].station_];
  std::size_t kept = 0;
  for (std::size_t j = 0; j < count_; ++j) {
    if (captures_[j].station_ >= used) continue;
    const Capture<S> c = captures_[j];
    const std::uint16_t o = order_[j];
    for (std::size_t k = j; k > kept; --k) {
      captures_[k] = captures_[k - 1];
      order_[k] = order_[k - 1];
    }
    captures_[kept] = c;
    order_[kept] = o;
    ++kept;
  }
  count_ = kept;
  station_count_ = used;
}

template <typename S>
void Engine<S>::RestoreOrder() {
  count_ = all_count_;
  station_count_ = all_station_count_;
  // Captures back to their positions (insertion sort on order_: the
  // partition left two sorted runs).
  for (std::size_t j = 1; j < count_; ++j) {
    const Capture<S> c = captures_[j];
    const std::uint16_t o = order_[j];
    std::size_t k = j;
    for (; k > 0 && order_[k - 1] > o; --k) {
      captures_[k] = captures_[k - 1];
      order_[k] = order_[k - 1];
    }
    captures_[k] = c;
    order_[k] = o;
  }
  std::uint32_t ids[kMaxStations];
  for (std::size_t s = 0; s < station_count_; ++s) ids[station_order_[s]] = station_ids_[s];
  for (std::size_t s = 0; s < station_count_; ++s) station_ids_[s] = ids[s];
  for (std::size_t j = 0; j < count_; ++j) captures_[j].station_ = station_order_[captures_[j].station_];
}

template <typename S>
Status Engine<S>::Solve(Calibration<S>* out) {
  return SolveInto(out, nullptr);
}

template <typename S>
Status Engine<S>::Solve(Calibration<S>* out, Span<S> capture_weights) {
  if (capture_weights.size() < count_) return Status::kBadInput;
  for (std::size_t j = 0; j < count_; ++j) capture_weights[j] = S(0);
  return SolveInto(out, capture_weights.data());
}

template <typename S>
Status Engine<S>::SolveInto(Calibration<S>* out, S* capture_weights) {
  LeaveOutSparseStations(out);
  out->worst_capture_count = 0;
  Status status = Initialise(out);  // may start *out afresh
  out->captures = count_;
  std::size_t sweeps = 0;
  for (std::size_t j = 0; j < count_; ++j) sweeps += captures_[j].is_sweep() ? 1 : 0;
  out->sweeps = sweeps;
  out->time_offset_weak = false;
  // A sweep adds its drift equation; sweeps add the time offset.
  out->redundancy = 2 * static_cast<long>(count_) - 6 - 3 * static_cast<long>(station_count_) +
                    (sweeps > 0 ? static_cast<long>(sweeps) - 1 : 0);
  if (status == Status::kOk && out->redundancy < static_cast<long>(config_.min_redundancy)) {
    status = Status::kTooFewProfiles;
  }
  if (status == Status::kOk) status = Refine(out, capture_weights);
  // Sweeps with speed moments: their profiles' times are t + tau e, so the
  // refinement runs again with the sweeps expressed at its offset, until
  // the offset moves by less than a hundredth of its sigma (at most three
  // times).
  for (int pass = 0; pass < 3 && status == Status::kOk && sweeps > 0 && std::isfinite(out->time_offset); ++pass) {
    const S tau = out->time_offset;
    if (!ExpressSweepsAt(tau)) break;
    status = Refine(out, capture_weights);
    if (!(std::abs(out->time_offset - tau) > S(0.01) * out->time_offset_sigma)) break;
  }
  // Sweeps whose offset the data cannot fix (all of a plate's sweeps
  // moving the same way along its normal): the refinement wanders along
  // the offset and need not converge; the answer is the weak offset.
  if (status == Status::kNotConverged && sweeps > 0 &&
      (!std::isfinite(out->time_offset_sigma) ||
       (config_.max_time_offset_sigma > S(0) && !(out->time_offset_sigma <= config_.max_time_offset_sigma)))) {
    out->time_offset_weak = true;
    status = Status::kWeakGeometry;
  }
  if (status == Status::kOk && config_.consistency_sigmas > S(0)) {
    const S dof = ResidualDof<S>(count_, station_count_, sweeps);
    if (dof > S(0) && out->consistency > S(1) + config_.consistency_sigmas * std::sqrt(S(2) / dof)) {
      status = Status::kInconsistentData;
    }
  }
  if (status == Status::kOk) {
    const bool rotation_weak =
        config_.max_rotation_sigma > S(0) && !(out->weakest_rotation_sigma <= config_.max_rotation_sigma);
    const bool translation_weak =
        config_.max_translation_sigma > S(0) && !(out->weakest_translation_sigma <= config_.max_translation_sigma);
    // An undetermined offset (infinite sigma) is weak whatever the tolerance.
    out->time_offset_weak =
        sweeps > 0 && (!std::isfinite(out->time_offset_sigma) ||
                       (config_.max_time_offset_sigma > S(0) && !(out->time_offset_sigma <= config_.max_time_offset_sigma)));
    if (rotation_weak || translation_weak || out->time_offset_weak) status = Status::kWeakGeometry;
  }
  // The refinement indexed the captures after the partition; name the
  // worst ones by their index in the engine.
  for (std::size_t k = 0; k < out->worst_capture_count; ++k) out->worst_captures[k] = order_[out->worst_captures[k]];
  RestoreOrder();
  return status;
}

// Instantiates the members defined here, one by one: the class's explicit
// instantiation would leave its references to LineDirections and Refine
// (instantiated in their own files) weak in GCC's link-time symbol table,
// and an -flto link against the archive would then not extract their
// objects (the lto_build test).
template class Capture<float>;
template class Capture<double>;
#define PLANECAL_ENGINE_MEMBERS(S)                                                                                \
  template Status Engine<S>::AddCapture(std::uint32_t, const Transform<S>&, const LineFit<S>&);                  \
  template Status Engine<S>::AddSweep(std::uint32_t, const Transform<S>&, const Vec3<S>&, const SweepMoments&);  \
  template bool Engine<S>::ExpressSweepsAt(S);                                                                   \
  template Status Engine<S>::ClosedForm(Calibration<S>*) const;                                                  \
  template Status Engine<S>::ClosedFormInPlane(const Vec3<S>&, const Mat3<S>&, const Vec3<S>&, const Vec3<S>&,   \
                                               const Vec3<S>*, detail::TranslationWork<S>*, Calibration<S>*) const; \
  template Status Engine<S>::TranslationStep(const Mat3<S>&, const Vec3<S>*, detail::TranslationWork<S>*,        \
                                             Calibration<S>*) const;                                             \
  template Status Engine<S>::Initialise(Calibration<S>*) const;                                                  \
  template void Engine<S>::LeaveOutSparseStations(Calibration<S>*);                                              \
  template void Engine<S>::RestoreOrder();                                                                       \
  template Status Engine<S>::Solve(Calibration<S>*);                                                             \
  template Status Engine<S>::Solve(Calibration<S>*, Span<S>);                                                    \
  template Status Engine<S>::SolveInto(Calibration<S>*, S*);
PLANECAL_ENGINE_MEMBERS(float)
PLANECAL_ENGINE_MEMBERS(double)
#undef PLANECAL_ENGINE_MEMBERS

}  // namespace planecal
