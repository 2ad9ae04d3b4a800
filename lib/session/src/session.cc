// The calibration session: pose association, motion rejection, captures.
#include "planecal/session.h"

#include <cmath>

namespace planecal {
namespace {

template <typename S>
bool FinitePose(const Transform<S>& t) {
  return AllFinite(t.rotation) && AllFinite(t.translation);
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
  if (any_pose_) {
    const Sample& last = history_[(history_head_ + history_count_ - 1) % kPoseHistory];
    if (t_us < last.t_us) return Status::kBadInput;
  } else {
    any_pose_ = true;
    first_pose_t_us_ = t_us;
  }
  if (history_count_ == kPoseHistory) {
    history_head_ = (history_head_ + 1) % kPoseHistory;
    --history_count_;
  }
  history_[(history_head_ + history_count_) % kPoseHistory] = Sample{t_us, base_T_flange};
  ++history_count_;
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
  if (any_profile_ && t_us < last_profile_t_us_) return Status::kBadInput;
  if (pending_count_ == pending_.size()) return Status::kCapacityExceeded;
  any_profile_ = true;
  last_profile_t_us_ = t_us;
  PendingProfile<S>& p = pending_[(pending_head_ + pending_count_) % pending_.size()];
  p.t_us = t_us;
  p.sequence = sequence_++;
  p.station = station_;
  const Result<LineFit<S>> fit = FitLineRobust<S>(points, config_.fit);
  p.fit_status = fit.status();
  p.fit = fit.value_or(LineFit<S>());  // a failed fit is counted by its status
  ++pending_count_;
  finished_ = false;
  return ResolvePending(false);
}

template <typename S>
bool Session<S>::Bracket(std::int64_t t_us, bool final, ProfileOutcome* outcome, Transform<S>* pose) const {
  // prev: the latest sample at or before t; next: the first one after it.
  const Sample* prev = nullptr;
  const Sample* next = nullptr;
  for (std::size_t i = 0; i < history_count_; ++i) {
    const Sample& s = history_[(history_head_ + i) % kPoseHistory];
    if (s.t_us <= t_us) {
      prev = &s;
    } else {
      next = &s;
      break;
    }
  }
  if (next == nullptr) {
    if (!final) return false;  // the sample after it may still come
    if (prev != nullptr && prev->t_us == t_us) {
      *outcome = ProfileOutcome::kUsed;
      *pose = prev->pose;
    } else {
      *outcome = any_pose_ ? ProfileOutcome::kAfterLastPose : ProfileOutcome::kBeforeFirstPose;
    }
    return true;
  }
  if (prev == nullptr) {
    *outcome = t_us < first_pose_t_us_ ? ProfileOutcome::kBeforeFirstPose : ProfileOutcome::kPoseHistoryLost;
    return true;
  }
  const std::int64_t span_us = next->t_us - prev->t_us;
  if (config_.max_pose_gap_us > 0 && span_us > config_.max_pose_gap_us) {
    *outcome = ProfileOutcome::kPoseGap;
    return true;
  }
  const S moved = (next->pose.translation - prev->pose.translation).norm();
  const S turned = RotationAngle<S>(prev->pose.rotation, next->pose.rotation);
  if (!(moved <= config_.motion_translation) || !(turned <= config_.motion_rotation)) {
    *outcome = ProfileOutcome::kRobotMoving;
    return true;
  }
  const S fraction = static_cast<S>(static_cast<double>(t_us - prev->t_us) / static_cast<double>(span_us));
  *outcome = ProfileOutcome::kUsed;
  *pose = Interpolate<S>(prev->pose, next->pose, fraction);
  return true;
}

template <typename S>
Status Session<S>::ResolvePending(bool final) {
  while (pending_count_ > 0) {
    const PendingProfile<S>& p = pending_[pending_head_];
    ProfileOutcome outcome = ProfileOutcome::kUsed;
    Transform<S> pose;
    if (!Bracket(p.t_us, final, &outcome, &pose)) return Status::kOk;  // FIFO: later ones wait too
    if (outcome == ProfileOutcome::kUsed && p.fit_status != Status::kOk) {
      outcome = p.fit_status == Status::kAmbiguous ? ProfileOutcome::kAmbiguous : ProfileOutcome::kFitFailed;
    }
    const Status st = Accept(p, outcome, pose);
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
  // Same station and the same pose (within the motion thresholds) as the
  // open capture: pool; otherwise the open capture is complete.
  if (open_.open) {
    const bool same = open_.station == p.station &&
                      (pose.translation - open_.first_pose.translation).norm() <= config_.motion_translation &&
                      RotationAngle<S>(pose.rotation, open_.first_pose.rotation) <= config_.motion_rotation;
    if (!same) {
      const Status st = CloseCapture();
      if (st != Status::kOk) return st;
    }
  }
  if (!open_.open) {
    open_.open = true;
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
Status Session<S>::CloseCapture() {
  if (!open_.open) return Status::kOk;
  open_.open = false;
  const Result<LineEstimate<S>> estimate = FitLine<S>(open_.moments);
  if (!estimate.ok()) return estimate.status();
  LineFit<S> fit;
  fit.line = estimate->line;
  fit.moments = open_.moments;
  fit.sigma = open_.sigma;
  fit.band = open_.band;
  fit.counts = open_.counts;
  Transform<S> pose;
  pose.rotation = NearestRotation<S>(open_.rotation_sum / static_cast<S>(open_.profiles));
  pose.translation = open_.translation_sum / static_cast<S>(open_.profiles);
  return engine_.AddCapture(open_.station, pose, fit);
}

template <typename S>
Status Session<S>::Pump(LaserHead<S>& head, PoseFeed<S>& feed, Span<ProfilePoint<S>> buffer) {
  for (;;) {
    PoseSample<S> sample;
    const Status st = feed.ReadSample(&sample);
    if (st == Status::kUnavailable) break;
    if (st != Status::kOk) return st;
    const Status added = AddSample(sample);
    if (added != Status::kOk) return added;
  }
  for (;;) {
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
    const Status added = AddProfile(frame.t_us, Span<const ProfilePoint<S>>(buffer.data(), frame.count));
    if (added != Status::kOk) return added;
  }
  return Status::kOk;
}

template <typename S>
Status Session<S>::Finish() {
  if (finished_) return Status::kOk;
  const Status resolved = ResolvePending(true);
  if (resolved != Status::kOk) return resolved;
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

template class Session<float>;
template class Session<double>;

}  // namespace planecal
