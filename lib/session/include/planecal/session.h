/// \file
/// A calibration session: the one piece of planecal that talks to the HAL.
///
/// It takes profiles and flange-pose samples in any interleaving, gives each
/// profile the pose at its own timestamp (linear in position, slerp in
/// rotation between the samples just before and just after it), rejects and
/// counts profiles taken while the robot moved, pools consecutive accepted
/// profiles at one pose and station into one capture, and hands the captures
/// to the engine. A profile is line-fitted when it arrives (on the caller's
/// buffer, no copy); only its moments wait for the pose sample after it, in
/// caller-provided storage. The result does not depend on the interleaving.
#pragma once

#include <cstddef>
#include <cstdint>

#include "planecal/config.h"
#include "planecal/engine.h"
#include "planecal/geometry.h"
#include "planecal/hal.h"
#include "planecal/line_fit.h"
#include "planecal/span.h"
#include "planecal/status.h"

namespace planecal {

/// Thresholds of pose association and the settings passed on to the line fit
/// and the engine.
template <typename S>
struct SessionConfig {
  /// The contract's motion thresholds: a profile between two pose samples
  /// that differ by more than these was taken while the robot moved.
  S motion_translation = S(0.05);      ///< mm
  S motion_rotation = S(8.72665e-5);   ///< rad (0.005 degrees)
  /// A profile whose bracketing samples are further apart than this is
  /// rejected (the robot may have moved and come back); 0: no limit.
  std::int64_t max_pose_gap_us = 0;
  RobustFitConfig<S> fit;  ///< the robust line fit of each profile
  EngineConfig<S> engine;  ///< the engine the session feeds
};

/// What became of one profile.
enum class ProfileOutcome : std::uint8_t {
  kUsed,
  kBeforeFirstPose,   ///< earlier than every pose sample
  kAfterLastPose,     ///< later than every pose sample
  kRobotMoving,       ///< its bracketing samples differ by more than the thresholds
  kPoseGap,           ///< its bracketing samples are further apart than max_pose_gap_us
  kPoseHistoryLost,   ///< its earlier sample has left the history
  kFitFailed,         ///< too few valid points or inliers for a line
  kInconsistent,      ///< its line disagrees with its capture's line
  kAmbiguous,         ///< two competing lines, or a second surface inside the band (the fit's kAmbiguous)
};
/// Number of ProfileOutcome values (the size of SessionCounts::by_outcome).
inline constexpr std::size_t kProfileOutcomeCount = static_cast<std::size_t>(ProfileOutcome::kAmbiguous) + 1;

/// Counts of the profiles so far.
struct SessionCounts {
  std::size_t used = 0;            ///< profiles in a capture
  std::size_t rejected = 0;        ///< every outcome but kUsed
  std::size_t by_outcome[kProfileOutcomeCount] = {};  ///< indexed by ProfileOutcome
  std::size_t invalid_points = 0;  ///< NaN/Inf points skipped in the used profiles
};

/// A profile waiting for the pose sample after it. Caller storage only.
template <typename S>
struct PendingProfile {
  std::int64_t t_us = 0;            ///< the profile's timestamp
  std::uint32_t sequence = 0;       ///< its number in arrival order
  std::uint32_t station = 0;        ///< the station id current at its arrival
  Status fit_status = Status::kOk;  ///< of its robust line fit
  LineFit<S> fit;                   ///< valid when fit_status is kOk
};

/// Told about every profile once its outcome is known (host tools use it to
/// find the points a calibration used). capture is the engine index of the
/// capture a used profile joined.
template <typename S>
class SessionObserver {
 public:
  /// Called from the session's thread, inside the call that decided the
  /// outcome of profile sequence; must not call back into the session.
  virtual void OnProfile(std::uint32_t sequence, ProfileOutcome outcome, const LineFit<S>& fit,
                         std::size_t capture) = 0;

 protected:
  SessionObserver() = default;
  ~SessionObserver() = default;
  SessionObserver(const SessionObserver&) = default;  ///< implementations only
  SessionObserver& operator=(const SessionObserver&) = default;  ///< implementations only
};

/// The streaming front end: profiles and pose samples in, captures to the
/// engine, the calibration out. No heap: the object holds the engine, the
/// pose history and the open capture; pending profiles live in caller
/// storage. One thread at a time (see docs/integration.md).
template <typename S>
class Session {
 public:
  /// pending: storage for profiles that wait for their later pose sample; its
  /// size bounds how far the pose feed may lag the laser head.
  explicit Session(Span<PendingProfile<S>> pending, const SessionConfig<S>& config = SessionConfig<S>())
      : config_(config), engine_(config.engine), pending_(pending) {}

  /// Sets the DH table (base to flange) that turns joint samples into poses.
  /// Returns kBadInput for an empty table or a non-finite parameter, or once
  /// samples have arrived; kCapacityExceeded for more than kMaxDhJoints.
  [[nodiscard]] Status SetKinematics(Span<const DhJoint<S>> joints);
  /// The plate placement that the following profiles see. Returns kOk.
  [[nodiscard]] Status SetStation(std::uint32_t id);

  /// Adds a flange pose sample. Returns kBadInput for a non-finite pose or a
  /// time earlier than the previous sample; the engine's kCapacityExceeded
  /// when a capture that this sample completes does not fit.
  [[nodiscard]] Status AddPose(std::int64_t t_us, const Transform<S>& base_T_flange);
  /// Adds a joint-angle sample through the DH table. Returns kBadInput
  /// without a table, for a count that differs from it, or a non-finite
  /// angle; otherwise as AddPose.
  [[nodiscard]] Status AddJoints(std::int64_t t_us, Span<const S> q);
  /// Adds a HAL sample (either kind). Returns as AddPose / AddJoints.
  [[nodiscard]] Status AddSample(const PoseSample<S>& sample);

  /// Adds a profile at the current station. A profile that cannot be used
  /// is counted, not an error: the return is kOk. Returns kBadInput for a
  /// time earlier than the previous profile; kCapacityExceeded when the
  /// pending storage is full (the profile is not taken) or a capture does
  /// not fit in the engine.
  [[nodiscard]] Status AddProfile(std::int64_t t_us, Span<const ProfilePoint<S>> points);

  /// Drains both devices once: every ready pose sample, then every ready
  /// profile (read into buffer). Returns kOk when both ran dry; the first
  /// kDeviceError, kCapacityExceeded or kBadInput otherwise (the laser
  /// head's kCapacityExceeded for an oversize profile counts the profile as
  /// kFitFailed and goes on).
  [[nodiscard]] Status Pump(LaserHead<S>& head, PoseFeed<S>& feed, Span<ProfilePoint<S>> buffer);

  /// No more input: resolves the waiting profiles and closes the last
  /// capture. Returns kOk or kCapacityExceeded. Idempotent.
  [[nodiscard]] Status Finish();

  /// Finish, then the engine's Solve. Returns kTooFewProfiles when fewer
  /// than six captures were formed, otherwise the engine's statuses.
  [[nodiscard]] Status Solve(Calibration<S>* out);

  const SessionCounts& counts() const { return counts_; }  ///< profiles so far, by outcome
  const Engine<S>& engine() const { return engine_; }     ///< the captures formed so far
  /// Tells observer (or nobody, for nullptr) about every profile's outcome.
  void set_observer(SessionObserver<S>* observer) { observer_ = observer; }

 private:
  struct Sample {
    std::int64_t t_us;
    Transform<S> pose;
  };
  /// The open capture: pooled moments, summed poses, and how many.
  struct OpenCapture {
    bool open = false;
    std::uint32_t station = 0;
    Transform<S> first_pose;
    Mat3<S> rotation_sum;
    Vec3<S> translation_sum;
    std::size_t profiles = 0;
    Moments<S> moments;
    Line<S> line;
    S sigma = S(0);
    S band = S(0);
    PointCounts counts;
  };

  Status ResolvePending(bool final);
  /// True when resolved (*outcome set), false when it must wait for a later sample.
  bool Bracket(std::int64_t t_us, bool final, ProfileOutcome* outcome, Transform<S>* pose) const;
  Status Accept(const PendingProfile<S>& p, ProfileOutcome outcome, const Transform<S>& pose);
  Status CloseCapture();
  void Count(ProfileOutcome outcome);
  /// Counts a resolved profile and tells the observer.
  void Report(const PendingProfile<S>& p, ProfileOutcome outcome);

  SessionConfig<S> config_;
  Engine<S> engine_;
  Span<PendingProfile<S>> pending_;
  std::size_t pending_head_ = 0;
  std::size_t pending_count_ = 0;
  Sample history_[kPoseHistory];
  std::size_t history_head_ = 0;  ///< oldest
  std::size_t history_count_ = 0;
  bool any_pose_ = false;
  std::int64_t first_pose_t_us_ = 0;
  std::int64_t last_profile_t_us_ = 0;
  bool any_profile_ = false;
  std::uint32_t sequence_ = 0;
  std::uint32_t station_ = 0;
  DhJoint<S> dh_[kMaxDhJoints];
  std::size_t dh_count_ = 0;
  OpenCapture open_;
  SessionCounts counts_;
  SessionObserver<S>* observer_ = nullptr;
  bool finished_ = false;
};

}  // namespace planecal
