// The calibration session: pose association, motion rejection, captures.
#include "planecal/session.h"

#include <cmath>
#include <cstdint>
#include <limits>

#include "planecal/internal/small_geometry.h"

namespace planecal {
namespace {

template <typename S>
bool FinitePose(const Transform<S>& t) {
  return AllFinite(t.rotation) && AllFinite(t.translation);
}

// The outcome of the profiles of a capture the engine refused.
ProfileOutcome LostCaptureOutcome(Status refused) {
  return refused == Status::kCapacityExceeded ? ProfileOutcome::kEngineFull : ProfileOutcome::kFitFailed;
}

}  // namespace

template <typename S>
Status Session<S>::SetKinematics(Span<const DhJoint<S>> joints) {
  if (joints.size() > kMaxDhJoints) return Status::kCapacityExceeded;
  if (joints.empty() || any_pose_) return Status::kBadInput;
  for (const DhJoint<S>& j : joints) {
    if (!std::isfinite(j.a) || !std::isfinite(j.alpha) || !std::isfinite(j.d) || !std::isfinite(j.theta_offset)) {
      return Status::kBadInput;
    }
  }
  for (std::size_t i = 0; i < joints.size(); ++i) dh_[i] = joints[i];
  dh_count_ = joints.size();
  return Status::kOk;
}

template <typename S>
Status Session<S>::SetStation(std::uint32_t id) {
  station_ = id;
  return Status::kOk;
}

template <typename S>
Status Session<S>::AddPose(std::int64_t t_us, const Transform<S>& base_T_flange) {
  if (!FinitePose(base_T_flange)) return Status::kBadInput;
  if (history_count_ > 0) {
    const Sample& last = History(history_count_ - 1);
    if (t_us < last.t_us) {
      ++counts_.samples_out_of_order;
      return Status::kOk;
    }
    if (t_us == last.t_us) {
      ++(WithinMotion(base_T_flange, last.pose) ? counts_.samples_duplicate : counts_.samples_conflicting);
      return Status::kOk;
    }
  } else if (!have_pose_) {
    have_pose_ = true;
    first_pose_t_us_ = t_us;
  }
  any_pose_ = true;
  if (history_count_ == kPoseHistory) {
    history_head_ = (history_head_ + 1) % kPoseHistory;
    --history_count_;
  }
  history_[(history_head_ + history_count_) % kPoseHistory] = Sample{t_us, base_T_flange};
  ++history_count_;
  ++counts_.samples;
  return ResolvePending(false);
}

template <typename S>
Status Session<S>::AddJoints(std::int64_t t_us, Span<const S> q) {
  if (dh_count_ == 0 || q.size() != dh_count_) return Status::kBadInput;
  const Result<Transform<S>> pose = ForwardKinematics<S>(Span<const DhJoint<S>>(dh_, dh_count_), q);
  if (!pose.ok()) return pose.status();
  return AddPose(t_us, pose.value());
}

template <typename S>
Status Session<S>::AddSample(const PoseSample<S>& sample) {
  if (sample.kind == PoseKind::kJoints) {
    if (sample.joint_count > kMaxDhJoints) return Status::kBadInput;
    return AddJoints(sample.t_us, Span<const S>(sample.joints, sample.joint_count));
  }
  return AddPose(sample.t_us, sample.base_T_flange);
}

template <typename S>
Status Session<S>::AddProfile(std::int64_t t_us, Span<const ProfilePoint<S>> points) {
  if (pending_count_ == pending_.size()) return Status::kCapacityExceeded;
  if (!kSweepsCompiled && config_.sweeps) return Status::kCapacityExceeded;  // PLANECAL_MAX_SWEEPS 0
  if (any_profile_ && t_us < last_profile_t_us_) {
    PendingProfile<S> late;
    late.t_us = t_us;
    late.sequence = sequence_++;
    late.station = station_;
    late.fit_status = Status::kBadInput;
    Report(late, ProfileOutcome::kOutOfOrder);
    return Status::kOk;
  }
  any_profile_ = true;
  last_profile_t_us_ = t_us;
  PendingProfile<S>& p = pending_[(pending_head_ + pending_count_) % pending_.size()];
  p.t_us = t_us;
  p.sequence = sequence_++;
  p.station = station_;
  const Result<LineFit<S>> fit = FitLineRobust<S>(points, config_.fit);
  p.fit_status = fit.status();
  p.fit = fit.value_or(LineFit<S>());  // a failed fit is counted by its status
  p.decided_by_capture = false;
  if (p.fit_status == Status::kAmbiguous && open_.open && open_.station == station_) {
    // Two surfaces in this profile: the open capture's line says which is
    // the plate, if the profile joins that capture (checked in Accept).
    LineFit<S> gated;
    gated.moments = Moments<S>(Vec2<S>(open_.line.normal.y(), -open_.line.normal.x()));  // along the line
    gated.counts = GateIntoMoments(points, open_.line, open_.moments.mean(), open_.band, &gated.moments);
    const Result<LineEstimate<S>> line = FitLine<S>(gated.moments);
    if (EnoughInliers(gated.counts, config_.fit) && line.ok()) {
      gated.line = line->line;
      gated.sigma = open_.sigma;
      gated.band = open_.band;
      gated.gate = open_.line;
      p.fit = gated;
      p.fit_status = Status::kOk;
      p.decided_by_capture = true;
      p.capture_serial = open_.serial;
    }
  }
  ++pending_count_;
  finished_ = false;
  const std::size_t lost_before = counts_.by_outcome[static_cast<std::size_t>(ProfileOutcome::kPoseHistoryLost)];
  const Status resolved = ResolvePending(false);
  if (resolved != Status::kOk) return resolved;
  if (counts_.by_outcome[static_cast<std::size_t>(ProfileOutcome::kPoseHistoryLost)] != lost_before) {
    return Status::kCapacityExceeded;
  }
  return Status::kOk;
}

template <typename S>
bool Session<S>::WithinMotion(const Transform<S>& a, const Transform<S>& b) const {
  return (a.translation - b.translation).norm() <= config_.motion_translation &&
         RotationAngle<S>(a.rotation, b.rotation) <= config_.motion_rotation;
}

template <typename S>
bool Session<S>::TooFast(std::size_t first, std::size_t last, S max_speed) const {
  for (std::size_t i = first; i < last; ++i) {
    const Sample& a = History(i);
    const Sample& b = History(i + 1);
    const S dt = detail::Microseconds<S>(b.t_us - a.t_us) * S(1e-6);
    if (!(dt > S(0))) continue;
    const S speed = (b.pose.translation - a.pose.translation).norm() / dt;
    const S turn_rate = RotationAngle<S>(a.pose.rotation, b.pose.rotation) / dt;
    if (max_speed > S(0) && !(speed <= max_speed)) return true;
    if (config_.max_angular_speed > S(0) && !(turn_rate <= config_.max_angular_speed)) return true;
  }
  return false;
}

template <typename S>
bool Session<S>::Bracket(std::int64_t t_us, bool final, ProfileOutcome* outcome, Transform<S>* pose,
                         Vec3<S>* velocity_out, S* velocity_noise_out, Vec3<S>* acceleration_out) const {
  // prev: the latest sample at or before t; next: the first one after it.
  std::size_t next = history_count_;
  for (std::size_t i = 0; i < history_count_; ++i) {
    if (History(i).t_us > t_us) {
      next = i;
      break;
    }
  }
  const bool has_prev = next > 0;
  if (next == history_count_) {
    if (!final) return false;  // the sample after it may still come
    if (has_prev && History(next - 1).t_us == t_us) {
      *outcome = ProfileOutcome::kUsed;
      *pose = History(next - 1).pose;
    } else {
      *outcome = have_pose_ ? ProfileOutcome::kAfterLastPose : ProfileOutcome::kBeforeFirstPose;
    }
    return true;
  }
  if (!has_prev) {
    *outcome = t_us < first_pose_t_us_ ? ProfileOutcome::kBeforeFirstPose : ProfileOutcome::kPoseHistoryLost;
    return true;
  }
  const Sample& before = History(next - 1);
  const Sample& after = History(next);
  // The velocity test's window: from the last sample at or before
  // t - window to the first at or after t + window.
  // With sweeps, still means still over a window that covers any time
  // offset: a profile stamped t was taken at t + tau, when the robot may
  // already (or still) move.
  const S max_speed = SweepsOn() && !(config_.max_speed > S(0) && config_.max_speed < config_.sweep_min_speed)
                          ? config_.sweep_min_speed
                          : config_.max_speed;
  const std::int64_t window_us = SweepsOn() && config_.motion_window_us < kSweepStillWindowUs
                                     ? kSweepStillWindowUs
                                     : config_.motion_window_us;
  const bool velocity = max_speed > S(0) || config_.max_angular_speed > S(0);
  std::size_t window_first = next - 1;
  std::size_t window_last = next;
  if (velocity && window_us > 0) {
    const std::int64_t from = t_us - window_us;
    const std::int64_t to = t_us + window_us;
    while (window_last + 1 < history_count_ && History(window_last).t_us < to) ++window_last;
    if (History(window_last).t_us < to && !final) return false;  // the window's end may still come
    while (window_first > 0 && History(window_first).t_us > from) --window_first;
    if (History(window_first).t_us > from && first_pose_t_us_ < History(0).t_us) {
      *outcome = ProfileOutcome::kPoseHistoryLost;  // the window's start has left the history
      return true;
    }
  }
  const std::int64_t span_us = after.t_us - before.t_us;
  if (config_.max_pose_gap_us > 0 && span_us > config_.max_pose_gap_us) {
    *outcome = ProfileOutcome::kPoseGap;
    return true;
  }
  const S fraction = detail::Microseconds<S>(t_us - before.t_us) / detail::Microseconds<S>(span_us);
  Vec3<S> window_velocity =
      (after.pose.translation - before.pose.translation) / (detail::Microseconds<S>(span_us) * S(1e-6));
  Transform<S> window_pose;  // with sweeps: the interpolated pose, its position on the velocity's line
  Vec3<S> window_position = Vec3<S>::Zero();
  Vec3<S> window_acceleration = Vec3<S>::Zero();
  S velocity_noise = std::numeric_limits<S>::infinity();  // unknown from two samples
  bool moving = !WithinMotion(before.pose, after.pose);
  if (SweepsOn()) {
    // The velocity at the profile: the least-squares slope of the samples'
    // positions over their times within kSweepVelocityHalfWidthUs of it
    // (and the bracketing two), which averages the feed's noise (with 1 um
    // a sample at 1 kHz, two neighbours' difference is 1.4 mm/s off: more
    // than sweep_min_speed, and over the window more than the path
    // tolerance) and, the samples being about symmetric, is the velocity at
    // the profile under a constant acceleration too (so that a ramp still
    // leaves the window's line). Still: that velocity below the threshold,
    // every sample of the window within sweep_path_tolerance and
    // motion_rotation of the profile's pose (a move that starts within the
    // window and could be under the profile), and no turn faster than
    // max_angular_speed.
    const Vec3<S> origin = before.pose.translation;
    window_pose = Interpolate<S>(before.pose, after.pose, fraction);
    window_position = window_pose.translation;
    // The fit's samples: the bracketing two and the window's within the
    // half-width.
    const auto in_fit = [&](std::size_t i) {
      const std::int64_t from_t = History(i).t_us - t_us;
      return i == next - 1 || i == next ||
             (from_t <= kSweepVelocityHalfWidthUs && -from_t <= kSweepVelocityHalfWidthUs);
    };
    S n = S(0), st = S(0), stt = S(0);
    Vec3<S> sp = Vec3<S>::Zero(), stp = Vec3<S>::Zero();
    for (std::size_t i = window_first; i <= window_last; ++i) {
      const Sample& k = History(i);
      if (!in_fit(i)) continue;
      const S dt = static_cast<S>(static_cast<double>(k.t_us - before.t_us) * 1e-6);
      const Vec3<S> dp = k.pose.translation - origin;
      n += S(1);
      st += dt;
      stt += dt * dt;
      sp += dp;
      stp += dt * dp;
    }
    const S spread = stt - st * st / n;
    if (n > S(2) && spread > S(0)) {
      const Vec3<S> mean = sp / n;
      const S t_mean = st / n;
      window_velocity = (stp - sp * t_mean) / spread;
      // The profile's position on that line, which averages the feed's
      // noise as well.
      const S t_rel = static_cast<S>(static_cast<double>(t_us - before.t_us) * 1e-6);
      window_position = origin + mean + window_velocity * (t_rel - t_mean);
      // One pass over the residuals r about that line, for two things:
      // - the velocity's noise variance along one axis: their scatter per
      //   axis and degree of freedom, over the spread;
      // - the acceleration: r regressed on q = u^2 - mean(u^2) - beta u,
      //   the square of the centred time u made orthogonal to the line's
      //   own terms (a quadratic's leading coefficient, twice). With the
      //   sums of u^k and of u^k r, sum q r and sum q^2 follow in closed
      //   form.
      S rss = S(0);
      const double tm = static_cast<double>(t_mean);
      double s1 = 0.0, s2 = 0.0, s3 = 0.0, s4 = 0.0;
      Vec3<double> r0 = Vec3<double>::Zero(), r1 = Vec3<double>::Zero(), r2 = Vec3<double>::Zero();
      for (std::size_t i = window_first; i <= window_last; ++i) {
        const Sample& k = History(i);
        if (!in_fit(i)) continue;
        const double dt_s = static_cast<double>(k.t_us - before.t_us) * 1e-6;
        const S dt = static_cast<S>(dt_s);
        const Vec3<S> r = k.pose.translation - origin - mean - window_velocity * (dt - t_mean);
        rss += r.squaredNorm();
        const double u = dt_s - tm;
        const double uu = u * u;
        const Vec3<double> rd = r.template cast<double>();
        s1 += u;
        s2 += uu;
        s3 += uu * u;
        s4 += uu * uu;
        r0 += rd;
        r1 += u * rd;
        r2 += uu * rd;
      }
      velocity_noise = rss / (S(3) * (n - S(2))) / spread;
      if (n > S(3) && s2 > 0.0) {
        const double count = static_cast<double>(n);
        const double qm = s2 / count;
        const double beta = s3 / s2;
        // sum q^2 and sum q r, expanded in the sums above.
        const double qq = s4 - s2 * s2 / count - beta * s3 + 2.0 * qm * beta * s1;
        const Vec3<double> qr = r2 - qm * r0 - beta * r1;
        if (qq > 0.0) window_acceleration = (2.0 * qr / qq).template cast<S>();
      }
    }
    if (velocity && max_speed > S(0) && !(window_velocity.norm() < max_speed)) moving = true;
    for (std::size_t i = window_first; i <= window_last && !moving; ++i) {
      const Transform<S>& k = History(i).pose;
      moving = !((k.translation - window_pose.translation).norm() <= config_.sweep_path_tolerance) ||
               !(RotationAngle<S>(k.rotation, window_pose.rotation) <= config_.motion_rotation);
    }
    if (velocity && config_.max_angular_speed > S(0) && TooFast(window_first, window_last, S(0))) moving = true;
  } else {
    moving = moving || (velocity && TooFast(window_first, window_last, max_speed));
  }
  if (moving) {
    *outcome = ProfileOutcome::kRobotMoving;
    if (SweepsOn() && velocity_out != nullptr) {
      *pose = window_pose;
      pose->translation = window_position;
      *velocity_out = window_velocity;
      if (velocity_noise_out != nullptr) *velocity_noise_out = velocity_noise;
      if (acceleration_out != nullptr) *acceleration_out = window_acceleration;
      // A sweep's profile: the flange on one straight line at one velocity
      // over the whole window, since the profile may have been taken up to
      // the window's half-width before or after its stamp says.
      const Vec3<double> p0 = pose->translation.template cast<double>();
      const Vec3<double> v = window_velocity.template cast<double>();
      for (std::size_t i = window_first; i <= window_last; ++i) {
        const Sample& k = History(i);
        const Vec3<double> on_line = p0 + v * (static_cast<double>(k.t_us - t_us) * 1e-6);
        if (!((k.pose.translation.template cast<double>() - on_line).norm() <=
              static_cast<double>(config_.sweep_path_tolerance)) ||
            !(RotationAngle<S>(k.pose.rotation, pose->rotation) <= config_.motion_rotation)) {
          *outcome = ProfileOutcome::kAccelerating;
          break;
        }
      }
    }
    return true;
  }
  *outcome = ProfileOutcome::kUsed;
  *pose = Interpolate<S>(before.pose, after.pose, fraction);
  return true;
}

template <typename S>
Status Session<S>::ResolvePending(bool final) {
  while (pending_count_ > 0) {
    const PendingProfile<S>& p = pending_[pending_head_];
    ProfileOutcome outcome = ProfileOutcome::kUsed;
    Transform<S> pose;
    Vec3<S> velocity = Vec3<S>::Constant(std::numeric_limits<S>::quiet_NaN());
    S velocity_noise = std::numeric_limits<S>::infinity();
    Vec3<S> acceleration = Vec3<S>::Zero();
    if (!Bracket(p.t_us, final, &outcome, &pose, &velocity, &velocity_noise, &acceleration)) {
      return Status::kOk;  // FIFO: later ones wait too
    }
    const bool sweep = SweepsOn() && outcome == ProfileOutcome::kRobotMoving && AllFinite(velocity) &&
                       p.fit_status == Status::kOk && !p.decided_by_capture;
    if (outcome == ProfileOutcome::kUsed && p.fit_status != Status::kOk) {
      outcome = p.fit_status == Status::kAmbiguous ? ProfileOutcome::kAmbiguous : ProfileOutcome::kFitFailed;
    }
    const Status st = sweep ? AcceptSweep(p, pose, velocity, velocity_noise, acceleration) : Accept(p, outcome, pose);
    pending_head_ = (pending_head_ + 1) % pending_.size();
    --pending_count_;
    if (st != Status::kOk) return st;
  }
  return Status::kOk;
}

template <typename S>
void Session<S>::Count(ProfileOutcome outcome) {
  if (outcome == ProfileOutcome::kUsed) {
    ++counts_.used;
  } else {
    ++counts_.rejected;
  }
  ++counts_.by_outcome[static_cast<std::size_t>(outcome)];
}

template <typename S>
void Session<S>::Report(const PendingProfile<S>& p, ProfileOutcome outcome) {
  Count(outcome);
  // The open capture (or the next one) will have the engine's next index.
  if (observer_ != nullptr) observer_->OnProfile(p.sequence, outcome, p.fit, engine_.capture_count());
}

template <typename S>
Status Session<S>::Accept(const PendingProfile<S>& p, ProfileOutcome outcome, const Transform<S>& pose) {
  if (outcome != ProfileOutcome::kUsed) {
    Report(p, outcome);
    return Status::kOk;
  }
  if (sweep_.open) {
    const Status st = CloseSweep();
    if (st != Status::kOk) {
      Report(p, LostCaptureOutcome(st));
      return st;
    }
  }
  // Same station and the same pose (within the motion thresholds) as the
  // open capture: pool; otherwise the open capture is complete. A profile
  // the open capture's line decided may join only that capture.
  const bool same = open_.open && open_.station == p.station && WithinMotion(pose, open_.first_pose);
  if (p.decided_by_capture && !(same && open_.serial == p.capture_serial)) {
    Report(p, ProfileOutcome::kAmbiguous);
    return Status::kOk;
  }
  if (open_.open && !same) {
    const Status st = CloseCapture();
    if (st != Status::kOk) {
      Report(p, LostCaptureOutcome(st));
      return st;
    }
  }
  if (!open_.open) {
    open_.open = true;
    ++open_.serial;
    open_.station = p.station;
    open_.first_pose = pose;
    open_.rotation_sum = pose.rotation;
    open_.translation_sum = pose.translation;
    open_.profiles = 1;
    open_.moments = p.fit.moments;
    open_.line = p.fit.line;
    open_.sigma = p.fit.sigma;
    open_.band = p.fit.band;
    open_.counts = p.fit.counts;
  } else {
    // The profile's inliers must lie on the capture's line: their RMS
    // distance from it, exact from their moments, within the band.
    const Moments<S>& m = p.fit.moments;
    const Vec2<S>& l = open_.line.normal;
    const S centre = open_.line.Distance(m.mean().x(), m.mean().y());
    const S spread = l.dot(m.Scatter() * l);
    const S count = static_cast<S>(m.count());
    const S rms = std::sqrt((count * centre * centre + spread) / count);
    if (!(rms <= open_.band)) {
      Report(p, ProfileOutcome::kInconsistent);
      return Status::kOk;
    }
    open_.moments.Merge(m);
    open_.rotation_sum += pose.rotation;
    open_.translation_sum += pose.translation;
    ++open_.profiles;
    open_.counts += p.fit.counts;
    const Result<LineEstimate<S>> refit = FitLine<S>(open_.moments);
    if (refit.ok()) open_.line = refit->line;
  }
  counts_.invalid_points += p.fit.counts.invalid;
  Report(p, ProfileOutcome::kUsed);
  return Status::kOk;
}

template <typename S>
Transform<S> Session<S>::OpenPose() const {
  Transform<S> pose;
  // The profiles of a capture turned by at most the motion threshold
  // (0.005 degrees) against each other, so their mean rotation matrix is
  // orthonormal to about that angle squared: two Newton-Schulz steps of
  // the polar decomposition, M (3 I - M^T M) / 2, give its rotation to
  // rounding, in S (NearestRotation's eigenproblem runs in double, which
  // a Cortex-M4F executes in software: 25 k instructions a capture).
  Mat3<S> mean = open_.rotation_sum / static_cast<S>(open_.profiles);
  if (open_.profiles > 1) {  // one profile: its own pose, unchanged
    for (int step = 0; step < 2; ++step) {
      mean = mean * (S(3) * Mat3<S>::Identity() - mean.transpose() * mean) * S(0.5);
    }
  }
  pose.rotation = mean;
  pose.translation = open_.translation_sum / static_cast<S>(open_.profiles);
  return pose;
}

template <typename S>
Status Session<S>::Predict(const Transform<S>& flange_T_sensor, Prediction<S>* out) const {
  if (!open_.open || open_.profiles == 0 || !FitLine<S>(open_.moments).ok()) {
    return engine_.Predict(flange_T_sensor, out);
  }
  ExtraCapture<S> extra;
  extra.station_id = open_.station;
  extra.base_T_flange = OpenPose();
  extra.moments = open_.moments;
  return engine_.Predict(flange_T_sensor, out, &extra);
}

template <typename S>
Status Session<S>::CloseCapture() {
  if (!open_.open) return Status::kOk;
  open_.open = false;
  Status added = Status::kOk;
  const Result<LineEstimate<S>> estimate = FitLine<S>(open_.moments);
  if (estimate.ok()) {
    LineFit<S> fit;
    fit.line = estimate->line;
    fit.moments = open_.moments;
    fit.sigma = open_.sigma;
    fit.band = open_.band;
    fit.counts = open_.counts;
    added = engine_.AddCapture(open_.station, OpenPose(), fit);
  } else {
    added = estimate.status();
  }
  if (added != Status::kOk) Recount(open_.profiles, LostCaptureOutcome(added));
  return added;
}

template <typename S>
void Session<S>::Recount(std::size_t profiles, ProfileOutcome lost) {
  // They were counted as used when they joined their capture: they are not.
  counts_.used -= profiles;
  counts_.by_outcome[static_cast<std::size_t>(ProfileOutcome::kUsed)] -= profiles;
  counts_.rejected += profiles;
  counts_.by_outcome[static_cast<std::size_t>(lost)] += profiles;
}

template <typename S>
Vec3<double> Session<S>::OpenSweep::Velocity() const {
  const double spread = stt - st * st / n;
  return n >= 2.0 && spread > 0.0 ? Vec3<double>((stp - sp * (st / n)) / spread) : first_velocity;
}

template <typename S>
Vec3<double> Session<S>::OpenSweep::Predict(double t_s) const {
  const double spread = stt - st * st / n;
  if (n >= 2.0 && spread > 0.0) return first_position + sp / n + Velocity() * (t_s - st / n);
  return first_position + first_velocity * t_s;
}

template <typename S>
void Session<S>::OpenSweep::AddPoints(const Moments<S>& profile, const Vec3<double>& d, double w,
                                      const Vec3<double>& u) {
  const std::size_t k = profile.count();
  if (k == 0) return;
  Eigen::Matrix<double, 9, 1> m;
  m << static_cast<double>(profile.mean().x()), static_cast<double>(profile.mean().y()), d, w, u;
  const double na = static_cast<double>(count);
  const double nb = static_cast<double>(k);
  const double total = na + nb;
  const Eigen::Matrix<double, 9, 1> delta = m - mean;
  scatter.template topLeftCorner<2, 2>() += SensorScatter(profile);
  scatter += (na * nb / total) * delta * delta.transpose();
  mean += (nb / total) * delta;
  count += k;
}

template <typename S>
SweepMoments Session<S>::OpenSweep::Project(const Vec3<double>& v, bool speed_moments,
                                            const Vec3<double>& sideways) const {
  const double speed2 = v.squaredNorm();
  Eigen::Matrix<double, 3, 9> p = Eigen::Matrix<double, 3, 9>::Zero();
  p(0, 0) = 1.0;
  p(1, 1) = 1.0;
  p.template block<1, 3>(2, 2) = v.transpose() / speed2;
  SweepMoments m;
  m.count = count;
  m.mean = p * mean;
  // Coefficient-based products (a 3 x 9 by 9 x 9 product would take
  // Eigen's blocked one, which allocates).
  m.scatter = p.lazyProduct(scatter).lazyProduct(p.transpose());
  if (sideways.squaredNorm() > 0.0) {
    m.sideways = sideways;
    m.cross_sideways = p * scatter.template block<9, 3>(0, 6) * sideways;
  }
  if (!speed_moments) return m;
  const double speed = std::sqrt(speed2);
  m.cross_e = p * scatter.col(5) / speed;
  m.scatter_ee = scatter(5, 5) / speed2;
  return m;
}

template <typename S>
Status Session<S>::AcceptSweep(const PendingProfile<S>& p, const Transform<S>& pose, const Vec3<S>& velocity,
                               S velocity_noise, const Vec3<S>& acceleration) {
  if constexpr (!kSweepsCompiled) {
    return Status::kCapacityExceeded;  // AddProfile refuses before a profile gets here
  } else {
    if (open_.open) {
      const Status st = CloseCapture();
      if (st != Status::kOk) {
        Report(p, LostCaptureOutcome(st));
        return st;
      }
    }
    OpenSweep& w = sweep_;
    const double t_s = static_cast<double>(p.t_us - w.first_t_us) * 1e-6;
    const Vec3<double> position = pose.translation.template cast<double>();
    bool joins = w.open && w.station == p.station && p.t_us - w.last_t_us <= config_.sweep_max_gap_us &&
                 RotationAngle<S>(pose.rotation, w.rotation) <= config_.motion_rotation;
    Vec3<double> v = Vec3<double>::Zero();
    if (joins) {
      // On the sweep's line: across it within the path tolerance (along it a
      // speed ripple is no error: the close measures time along the line),
      // and at the sweep's velocity within its tolerance (a ramp's first
      // profiles still lie on the line but already move at another speed).
      v = w.Velocity();
      const double speed = v.norm();
      const Vec3<double> off = position - w.Predict(t_s);
      const Vec3<double> along = speed > 0.0 ? Vec3<double>(v / speed) : Vec3<double>::Zero();
      const double tolerance = static_cast<double>(config_.sweep_path_tolerance);
      const double speed_tolerance = static_cast<double>(config_.sweep_speed_tolerance) * speed +
                                     static_cast<double>(config_.sweep_min_speed) * 0.2;
      joins = (off - along * along.dot(off)).norm() <= tolerance && std::abs(along.dot(off)) <= 10.0 * tolerance &&
              (velocity.template cast<double>() - v).norm() <= speed_tolerance;
    }
    if (joins && w.profiles >= 3 && v.squaredNorm() > 0.0) {
      // Its inliers must lie on the sweep's plane z = z0 + c1 x + c2 t at
      // their time along the line: RMS distance along z from their moments,
      // within the band.
      const SweepMoments sm = w.Project(v);
      const Mat3<double>& m = sm.scatter;
      const double det = m(0, 0) * m(2, 2) - m(0, 2) * m(0, 2);
      if (det > 0.0) {
        const double c1 = (m(0, 1) * m(2, 2) - m(1, 2) * m(0, 2)) / det;
        const double c2 = (m(0, 0) * m(1, 2) - m(0, 2) * m(0, 1)) / det;
        const Moments<S>& pm = p.fit.moments;
        const Vec3<double>& mean = sm.mean;
        const double t_line = v.dot(position - w.first_position) / v.squaredNorm();
        const double mx = static_cast<double>(pm.mean().x());
        const double centre =
            static_cast<double>(pm.mean().y()) - (mean.y() + c1 * (mx - mean.x()) + c2 * (t_line - mean.z()));
        const Mat2<double> sc = pm.Scatter().template cast<double>();
        const Vec2<double> d(-c1, 1.0);
        const double count = static_cast<double>(pm.count());
        const double rms2 = centre * centre + d.dot(sc * d) / count;
        const double band = static_cast<double>(w.band);
        if (!(rms2 <= band * band * (1.0 + c1 * c1))) {
          Report(p, ProfileOutcome::kInconsistent);
          return Status::kOk;
        }
      }
    }
    if (w.open && !joins) {
      const Status st = CloseSweep();
      if (st != Status::kOk) {
        Report(p, LostCaptureOutcome(st));
        return st;
      }
    }
    if (!w.open) {
      w.open = true;
      w.station = p.station;
      w.first_t_us = p.t_us;
      w.rotation = pose.rotation;
      w.first_position = position;
      w.first_velocity = velocity.template cast<double>();
      const double first_speed = w.first_velocity.norm();
      w.direction = first_speed > 0.0 ? Vec3<double>(w.first_velocity / first_speed) : Vec3<double>::Zero();
      w.n = w.st = w.stt = 0.0;
      w.speed_sum = w.speed_sum2 = w.speed_noise = 0.0;
      w.accel_sum = 0.0;
      w.sp.setZero();
      w.stp.setZero();
      w.count = 0;
      w.mean.setZero();
      w.scatter.setZero();
      w.profiles = 0;
      w.band = p.fit.band;
    }
    const double t = static_cast<double>(p.t_us - w.first_t_us) * 1e-6;
    const Vec3<double> dp = position - w.first_position;
    w.n += 1.0;
    w.st += t;
    w.stt += t * t;
    w.sp += dp;
    w.stp += t * dp;
    const double speed = w.direction.dot(velocity.template cast<double>());
    w.speed_sum += speed;
    w.speed_sum2 += speed * speed;
    w.speed_noise += static_cast<double>(velocity_noise);
    w.accel_sum += static_cast<double>(p.fit.moments.count()) * w.direction.dot(acceleration.template cast<double>());
    w.AddPoints(p.fit.moments, dp, speed, velocity.template cast<double>());
    w.last_t_us = p.t_us;
    if (w.profiles < kSweepRecall) w.recall[w.profiles] = p.sequence;
    ++w.profiles;
    counts_.invalid_points += p.fit.counts.invalid;
    Report(p, ProfileOutcome::kUsed);
    return Status::kOk;
  }
}

namespace {

// The principal direction, across v, of the sideways velocity of a sweep's
// profiles (their velocities' scatter over the points, the 9 x 9 moments'
// last three), or zero when it varies by no more than twice the noise
// variance of a profile's velocity (noise: the profiles' mean).
[[maybe_unused]] Vec3<double> SidewaysOf(const Eigen::Matrix<double, 9, 9>& scatter, std::size_t points,
                                         const Vec3<double>& v, double noise) {
  const double speed = v.norm();
  if (!(speed > 0.0) || points == 0) return Vec3<double>::Zero();
  const Eigen::Matrix<double, 3, 2> across = detail::TangentBasis(Vec3<double>(v / speed));
  const Mat2<double> s = across.transpose() * scatter.template block<3, 3>(6, 6) * across;
  double largest = 0.0;
  const Vec2<double> e = detail::MajorAxis(s(0, 0), s(0, 1), s(1, 1), &largest);
  if (!(largest / static_cast<double>(points) > 2.0 * noise)) return Vec3<double>::Zero();
  const double length = e.norm();
  if (!(length > 0.0)) return Vec3<double>::Zero();
  return across * e / length;
}

}  // namespace

template <typename S>
Status Session<S>::CloseSweep() {
  if constexpr (!kSweepsCompiled) {
    return Status::kOk;
  } else {
    OpenSweep& w = sweep_;
    if (!w.open) return Status::kOk;
    w.open = false;
    const std::size_t min_profiles =
        config_.sweep_min_profiles < kSweepRecall ? config_.sweep_min_profiles : kSweepRecall;
    // The line's velocity, scaled to the points' mean speed along it: the
    // speed's deviation e is then zero on average over the points, as the
    // solve takes it (from their centred moments). With the line's own
    // speed, a ripple over a part of its period leaves a mean e of order
    // 1e-4 and the time offset off by tau times it (about a sigma above
    // 60 mm/s).
    Vec3<double> v = w.Velocity();
    const double along = w.direction.dot(v);
    if (along > 0.0 && w.count > 0 && w.mean(5) > 0.0) v *= w.mean(5) / along;
    Status added = Status::kOk;
    ProfileOutcome lost = ProfileOutcome::kAccelerating;
    if (w.profiles < min_profiles || w.profiles < 2 || !(v.squaredNorm() > 0.0)) {
      added = Status::kNotFound;  // not a sweep: no status to return
    } else {
      // The points' time along the line, t = v . d / |v|^2, and the flange at
      // their mean displacement.
      // The speed's deviation goes to the engine only when it is a signal
      // (a ripple, the ends of the constant phase) rather than the pose
      // feed's noise, which it would turn into time noise: when the
      // profiles' speeds vary more than twice what their own noise (each
      // velocity fit's, from its samples' scatter) explains.
      const double count = static_cast<double>(w.profiles);
      const double variance = (w.speed_sum2 - w.speed_sum * w.speed_sum / count) / (count - 1.0);
      const bool smooth = variance > 0.0 && variance > 2.0 * w.speed_noise / count;
      // The sideways velocity (a bowed path's): a profile taken tau after
      // its stamp is its velocity times tau off the sweep's line, across it.
      // Its principal direction across v goes to the engine, with its
      // moments, when it varies more than twice its noise (as the speed).
      SweepMoments moments = w.Project(v, smooth, SidewaysOf(w.scatter, w.count, v, w.speed_noise / count));
      // With the speed's moments, the mean of its rate of change too: the
      // centred moments leave out the mean speed's change over the offset,
      // a shift of the whole sweep by tau^2 mean_a / 2 (tau 15 % optimistic
      // at 80-100 mm/s and 8-10 ms under a 0.2 % ripple without it).
      if (smooth && w.count > 0) moments.mean_a = w.accel_sum / static_cast<double>(w.count) / v.norm();
      Transform<S> pose;
      pose.rotation = w.rotation;
      pose.translation = (w.first_position + w.mean.template segment<3>(2)).template cast<S>();
      added = engine_.AddSweep(w.station, pose, v.template cast<S>(), moments);
      if (added != Status::kOk) lost = LostCaptureOutcome(added);
    }
    if (added == Status::kOk) return Status::kOk;
    Recount(w.profiles, lost);
    if (observer_ != nullptr) {
      const std::size_t told = w.profiles < kSweepRecall ? w.profiles : kSweepRecall;
      for (std::size_t i = 0; i < told; ++i) {
        observer_->OnProfile(w.recall[i], lost, LineFit<S>(), engine_.capture_count());
      }
    }
    return added == Status::kNotFound ? Status::kOk : added;
  }
}

template <typename S>
bool Session<S>::PeekSample(PoseFeed<S>& feed, Status* status) {
  *status = Status::kOk;
  if (has_lookahead_) return true;
  const Status st = feed.ReadSample(&lookahead_);
  if (st == Status::kUnavailable) return false;
  if (st != Status::kOk) {
    *status = st;
    return false;
  }
  has_lookahead_ = true;
  return true;
}

template <typename S>
Status Session<S>::Pump(LaserHead<S>& head, PoseFeed<S>& feed, Span<ProfilePoint<S>> buffer) {
  bool lost = false;  // a profile or capture lost for capacity during this call
  // Takes the held sample; capacity losses are noted, other failures end the call.
  const auto take_sample = [&]() {
    has_lookahead_ = false;
    const Status added = AddSample(lookahead_);
    if (added == Status::kCapacityExceeded) {
      lost = true;
      return Status::kOk;
    }
    return added;
  };
  Status fed = Status::kOk;
  for (;;) {
    if (pending_count_ == pending_.size()) {
      // No room for a profile: the next sample may resolve the oldest.
      if (!PeekSample(feed, &fed)) break;
      const Status taken = take_sample();
      if (taken != Status::kOk) return taken;
      continue;
    }
    ProfileFrame frame;
    const Status st = head.ReadProfile(buffer, &frame);
    if (st == Status::kUnavailable) break;
    if (st == Status::kCapacityExceeded) {
      Count(ProfileOutcome::kFitFailed);
      ++sequence_;
      continue;
    }
    if (st != Status::kOk) return st;
    if (frame.count > buffer.size()) return Status::kDeviceError;  // a backend that broke its contract
    // The samples stamped up to the profile's time go first.
    while (PeekSample(feed, &fed) && lookahead_.t_us <= frame.t_us) {
      const Status taken = take_sample();
      if (taken != Status::kOk) return taken;
    }
    if (fed != Status::kOk) return fed;
    const Status added = AddProfile(frame.t_us, Span<const ProfilePoint<S>>(buffer.data(), frame.count));
    if (added == Status::kCapacityExceeded) {
      lost = true;
    } else if (added != Status::kOk) {
      return added;
    }
  }
  while (PeekSample(feed, &fed)) {
    const Status taken = take_sample();
    if (taken != Status::kOk) return taken;
  }
  if (fed != Status::kOk) return fed;
  return lost ? Status::kCapacityExceeded : Status::kOk;
}

template <typename S>
Status Session<S>::Rebase() {
  const Status resolved = ResolvePending(true);
  const Status swept = CloseSweep();
  const Status closed = CloseCapture();
  history_head_ = 0;
  history_count_ = 0;
  have_pose_ = false;
  any_profile_ = false;
  ++counts_.rebases;
  return resolved != Status::kOk ? resolved : swept != Status::kOk ? swept : closed;
}

template <typename S>
Status Session<S>::Finish() {
  if (finished_) return Status::kOk;
  const Status resolved = ResolvePending(true);
  if (resolved != Status::kOk) return resolved;
  const Status swept = CloseSweep();
  if (swept != Status::kOk) return swept;
  const Status closed = CloseCapture();
  if (closed != Status::kOk) return closed;
  finished_ = true;
  return Status::kOk;
}

template <typename S>
Status Session<S>::Solve(Calibration<S>* out) {
  const Status finished = Finish();
  if (finished != Status::kOk) return finished;
  return engine_.Solve(out);
}

template <typename S>
Status Session<S>::Solve(Calibration<S>* out, Span<S> capture_weights) {
  const Status finished = Finish();
  if (finished != Status::kOk) return finished;
  return engine_.Solve(out, capture_weights);
}

template class Session<float>;
template class Session<double>;

}  // namespace planecal
