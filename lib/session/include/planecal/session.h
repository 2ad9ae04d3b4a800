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
#include <type_traits>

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
  /// The motion rule as velocities, independent of the feed rate: a profile
  /// is rejected when between any two consecutive samples in the window
  /// [t - motion_window_us, t + motion_window_us] around its time the
  /// flange moved faster than max_speed or turned faster than
  /// max_angular_speed. The window covers the exposure and the uncertainty
  /// of the offset between the profiler's and the robot's clocks (half the
  /// exposure plus that margin). 0: no velocity test (the speeds) or the
  /// bracketing samples alone (the window).
  S max_speed = S(0);                  ///< mm/s
  S max_angular_speed = S(0);          ///< rad/s
  std::int64_t motion_window_us = 0;   ///< half-width, us
  /// Calibration from motion (method.md, "Sweeps"): profiles taken while
  /// the flange moved in a straight line at constant velocity without
  /// turning are pooled into sweep captures instead of being rejected, and
  /// the solve estimates the time offset. A profile is moving when its
  /// velocity (the least-squares slope of the pose samples within
  /// kSweepVelocityHalfWidthUs) reaches sweep_min_speed, or over
  /// kSweepStillWindowUs either side of it a sample leaves the motion
  /// thresholds of its pose or the flange turns faster than
  /// max_angular_speed. It joins the open sweep when it is at the same
  /// station, its flange rotation is within motion_rotation of the sweep's
  /// first, its flange position lies within sweep_path_tolerance of the
  /// sweep's straight line (fitted to the positions so far, or the first
  /// profile's velocity) and its window's velocity is the
  /// line's within sweep_speed_tolerance, it follows the previous profile by no
  /// more than sweep_max_gap_us, and its line agrees with the sweep's plane
  /// in (x, z, t) within its band; otherwise the open sweep ends and a new
  /// one starts. A sweep of fewer than sweep_min_profiles profiles was no
  /// constant-velocity move (acceleration, deceleration, a curve): its
  /// profiles are counted as kAccelerating. Needs PLANECAL_MAX_SWEEPS > 0:
  /// with sweeps compiled out, AddProfile refuses every profile
  /// (kCapacityExceeded).
  bool sweeps = false;
  S sweep_min_speed = S(1);          ///< mm/s
  S sweep_path_tolerance = S(0.01);  ///< mm
  /// A profile's window velocity may differ from the sweep's by this
  /// fraction of its speed, plus a fifth of sweep_min_speed.
  S sweep_speed_tolerance = S(0.02);
  std::size_t sweep_min_profiles = 16;  ///< at most kSweepRecall
  std::int64_t sweep_max_gap_us = 50000;  ///< us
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
  kAmbiguous,         ///< two competing lines or a second surface inside the band (the fit's kAmbiguous), and no open capture at its pose whose line decides
  kOutOfOrder,        ///< stamped earlier than the profile before it (since the last Rebase)
  kEngineFull,        ///< its capture did not fit in the engine (kMaxCaptures or kMaxStations)
  kAccelerating,      ///< sweeps: taken while moving, but not in a constant-velocity move (a ramp, a curve, a sweep too short)
};
/// Number of ProfileOutcome values (the size of SessionCounts::by_outcome).
inline constexpr std::size_t kProfileOutcomeCount = static_cast<std::size_t>(ProfileOutcome::kAccelerating) + 1;
/// The most profiles a sweep must have (SessionConfig::sweep_min_profiles):
/// the session remembers this many of an open sweep, to tell the observer
/// when they turn out to be kAccelerating.
inline constexpr std::size_t kSweepRecall = 32;
/// With sweeps, a still profile is one around whose time the flange moved
/// slower than SessionConfig::sweep_min_speed over at least this half-width
/// (us; or motion_window_us when larger): a time offset up to it cannot
/// put a still profile in motion.
inline constexpr std::int64_t kSweepStillWindowUs = 12000;
/// With sweeps, a profile's velocity is the least-squares slope of the pose
/// samples within this many us of it (and its bracketing two): us.
inline constexpr std::int64_t kSweepVelocityHalfWidthUs = 8000;

/// Counts of the profiles and pose samples so far.
struct SessionCounts {
  std::size_t used = 0;            ///< profiles in a capture
  std::size_t rejected = 0;        ///< every outcome but kUsed
  std::size_t by_outcome[kProfileOutcomeCount] = {};  ///< indexed by ProfileOutcome
  std::size_t invalid_points = 0;  ///< NaN/Inf points skipped in the used profiles
  std::size_t samples = 0;                ///< pose samples taken into the history
  std::size_t samples_out_of_order = 0;   ///< skipped: stamped earlier than the sample before
  std::size_t samples_conflicting = 0;    ///< skipped: the previous sample's time, another pose
  std::size_t samples_duplicate = 0;      ///< skipped: the previous sample again
  std::size_t rebases = 0;                ///< Rebase calls
};

/// A profile waiting for the pose sample after it. Caller storage only.
template <typename S>
struct PendingProfile {
  std::int64_t t_us = 0;            ///< the profile's timestamp
  std::uint32_t sequence = 0;       ///< its number in arrival order
  std::uint32_t station = 0;        ///< the station id current at its arrival
  Status fit_status = Status::kOk;  ///< of its robust line fit
  /// Its own fit was kAmbiguous and the open capture's line decided
  /// (fit is the profile gated against it): it may join that capture only.
  bool decided_by_capture = false;
  std::uint32_t capture_serial = 0;  ///< the capture that decided (OpenCapture::serial)
  LineFit<S> fit;                   ///< valid when fit_status is kOk
};

/// Told about every profile once its outcome is known (host tools use it to
/// find the points a calibration used). capture is the engine index of the
/// capture a used profile joined. With sweeps, a profile told kUsed may be
/// told again, kAccelerating, when its sweep ends too short.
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
  /// @returns
  /// - kOk: set.
  /// - kBadInput: an empty table or a non-finite parameter, or samples have
  ///   already arrived.
  /// - kCapacityExceeded: more than kMaxDhJoints joints.
  [[nodiscard]] Status SetKinematics(Span<const DhJoint<S>> joints);
  /// The plate placement that the following profiles see.
  /// @returns kOk.
  [[nodiscard]] Status SetStation(std::uint32_t id);

  /// Adds a flange pose sample. A sample stamped earlier than the one
  /// before it, or at the same time with another pose, is skipped and
  /// counted (SessionCounts), not an error; the same sample again is
  /// skipped.
  /// @returns
  /// - kOk: taken, or skipped and counted.
  /// - kBadInput: a non-finite pose.
  /// - kCapacityExceeded: a capture that this sample completes does not fit
  ///   in the engine (its profiles are counted as kEngineFull).
  [[nodiscard]] Status AddPose(std::int64_t t_us, const Transform<S>& base_T_flange);
  /// Adds a joint-angle sample through the DH table.
  /// @returns
  /// - kBadInput: no table, a count that differs from it, or a non-finite
  ///   angle.
  /// - otherwise as AddPose.
  [[nodiscard]] Status AddJoints(std::int64_t t_us, Span<const S> q);
  /// Adds a HAL sample (either kind).
  /// @returns as AddPose / AddJoints.
  [[nodiscard]] Status AddSample(const PoseSample<S>& sample);

  /// Adds a profile at the current station. A profile that cannot be used
  /// is counted by its outcome, not an error, with the two exceptions below.
  /// @returns
  /// - kOk: taken (used, waiting for its later sample, or counted as
  ///   rejected).
  /// - kCapacityExceeded: SessionConfig::sweeps set while sweeps are
  ///   compiled out (PLANECAL_MAX_SWEEPS 0), or the pending storage is full (the profile is not
  ///   taken, not counted); or its earlier sample has already left the
  ///   history (counted as kPoseHistoryLost: PLANECAL_POSE_HISTORY is too
  ///   short for the laser head's lag behind the pose feed); or a capture
  ///   does not fit in the engine (counted as kEngineFull).
  [[nodiscard]] Status AddProfile(std::int64_t t_us, Span<const ProfilePoint<S>> points);

  /// Drains both devices once, in timestamp order: each ready profile (read
  /// into buffer) after the ready samples stamped up to its time, then the
  /// remaining samples. While the pending storage is full, samples are
  /// taken to resolve the oldest profile and the rest wait in the laser
  /// head. The laser head's kCapacityExceeded for an oversize profile counts
  /// it as kFitFailed and goes on.
  /// @returns
  /// - kOk: both devices ran dry, or the pending storage is full and the
  ///   feed dry.
  /// - kCapacityExceeded: a profile was lost to the history or a capture to
  ///   the engine during this call (counted; the drain went on).
  /// - kDeviceError: a device failed (what was read before is kept).
  /// - kBadInput: a non-finite sample or one the DH table cannot take.
  [[nodiscard]] Status Pump(LaserHead<S>& head, PoseFeed<S>& feed, Span<ProfilePoint<S>> buffer);

  /// A clock discontinuity (a 32-bit counter that wrapped, a controller
  /// reboot, a PTP step): resolves the waiting profiles with the samples so
  /// far, closes the open capture and forgets the pose history and the last
  /// times, so the next sample and profile may carry any time. The captures
  /// and counts stay.
  /// @returns
  /// - kOk: rebased.
  /// - kCapacityExceeded: the capture it closed did not fit in the engine
  ///   (counted as kEngineFull; the session is rebased all the same).
  [[nodiscard]] Status Rebase();

  /// No more input: resolves the waiting profiles and closes the last
  /// capture. Idempotent.
  /// @returns
  /// - kOk: done.
  /// - kCapacityExceeded: the last capture did not fit in the engine.
  [[nodiscard]] Status Finish();

  /// Finish, then the engine's Solve.
  /// @returns
  /// - kCapacityExceeded: as Finish.
  /// - otherwise the engine's Solve statuses (kTooFewProfiles for fewer
  ///   than six captures).
  [[nodiscard]] Status Solve(Calibration<S>* out);

  /// Finish, then the engine's Solve with each capture's robust weight
  /// (Engine::Solve(out, capture_weights); capture i as engine().capture(i)).
  /// @returns
  /// - kCapacityExceeded: as Finish.
  /// - otherwise the engine's Solve(out, capture_weights) statuses.
  [[nodiscard]] Status Solve(Calibration<S>* out, Span<S> capture_weights);

  /// What the captures so far would give a solve near flange_T_sensor
  /// (the nominal mount, or the last result), the open capture included:
  /// Engine::Predict, no solve; cheap enough to call after every capture on
  /// a Cortex-M4F (docs/performance.md). Firmware tells the operator
  /// "enough" when the sigmas reach a target, or shows the weakest
  /// direction. The open sweep is not included.
  /// @returns as Engine::Predict.
  [[nodiscard]] Status Predict(const Transform<S>& flange_T_sensor, Prediction<S>* out) const;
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
    std::uint32_t serial = 0;  ///< counts the captures opened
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
  /// The open sweep: its profiles' times (s from the first) and flange
  /// positions summed for their straight line; the moments of their
  /// inliers in (x, z, d, w), d the flange's displacement from the first
  /// profile (mm, base frame), which its close projects onto the line's
  /// direction (the points' time along the line: a speed ripple is no
  /// error then), w the flange's speed along the first profile's direction
  /// of motion at each profile (its bracketing samples'), which gives the
  /// engine the speed's deviation over the time offset (method.md,
  /// "Sweeps"); and the first kSweepRecall profiles' numbers.
  struct OpenSweep {
    bool open = false;
    std::uint32_t station = 0;
    std::int64_t first_t_us = 0;
    std::int64_t last_t_us = 0;
    Mat3<S> rotation;           ///< the first profile's flange rotation
    Vec3<double> first_position;
    Vec3<double> first_velocity;  ///< of its bracketing samples, mm/s
    double n = 0, st = 0, stt = 0;
    Vec3<double> sp = Vec3<double>::Zero(), stp = Vec3<double>::Zero();  ///< positions less first_position
    std::size_t count = 0;  ///< inlier points
    Vec3<double> direction = Vec3<double>::Zero();  ///< the first profile's direction of motion
    /// The profiles' speeds, unweighted: their sum, sum of squares and the
    /// sum of their noise variances, to tell a varying speed from the pose
    /// feed's noise (CloseSweep).
    double speed_sum = 0, speed_sum2 = 0, speed_noise = 0;
    /// The acceleration along the first direction (a quadratic over each
    /// profile's velocity window), summed over the points (their number is
    /// `count`).
    double accel_sum = 0;
    /// The points' moments in (x, z, d, w, u): d the displacement, w the
    /// speed along the first direction and u the velocity at their profile.
    Eigen::Matrix<double, 9, 1> mean = Eigen::Matrix<double, 9, 1>::Zero();
    Eigen::Matrix<double, 9, 9> scatter = Eigen::Matrix<double, 9, 9>::Zero();
    std::size_t profiles = 0;
    S band = S(0);
    std::uint32_t recall[kSweepRecall] = {};
    /// The position on the line at time t_s (s from the first profile).
    Vec3<double> Predict(double t_s) const;
    /// The line's velocity (the first profile's until there are two), mm/s.
    Vec3<double> Velocity() const;
    /// Adds a profile's inliers, taken at displacement d, speed w and velocity u.
    void AddPoints(const Moments<S>& profile, const Vec3<double>& d, double w, const Vec3<double>& u);
    /// The (x, z, t) moments with t = v . d / |v|^2 (time along the line),
    /// and, with speed, the speed deviation's, e = w / |v| - 1; with a
    /// sideways direction (non-zero), the sideways velocity's along it.
    SweepMoments Project(const Vec3<double>& v, bool speed = false,
                         const Vec3<double>& sideways = Vec3<double>::Zero()) const;
  };

  Status ResolvePending(bool final);
  /// True when resolved (*outcome set), false when it must wait for a later sample.
  /// A moving profile's pose, velocity (kSweepVelocityHalfWidthUs), that
  /// velocity's noise variance along an axis and the acceleration over the
  /// same window are set too, when sweeps are on.
  bool Bracket(std::int64_t t_us, bool final, ProfileOutcome* outcome, Transform<S>* pose,
               Vec3<S>* velocity = nullptr, S* velocity_noise = nullptr, Vec3<S>* acceleration = nullptr) const;
  /// True when poses a and b differ by no more than the motion thresholds
  /// (a NaN difference is not within them).
  bool WithinMotion(const Transform<S>& a, const Transform<S>& b) const;
  /// True when the flange moved or turned faster than the limits between
  /// two consecutive history samples i, i + 1 with first <= i < last.
  bool TooFast(std::size_t first, std::size_t last, S max_speed) const;
  const Sample& History(std::size_t i) const { return history_[(history_head_ + i) % kPoseHistory]; }
  /// Reads the next pose sample into lookahead_ unless one is held there.
  /// False when the feed has none ready (*status kOk) or failed (*status).
  bool PeekSample(PoseFeed<S>& feed, Status* status);
  Status Accept(const PendingProfile<S>& p, ProfileOutcome outcome, const Transform<S>& pose);
  Status CloseCapture();
  /// The open capture's pose: the mean of its profiles' poses.
  Transform<S> OpenPose() const;
  /// profiles counted as used move to the outcome lost (a capture or sweep
  /// the engine refused, a sweep too short).
  void Recount(std::size_t profiles, ProfileOutcome lost);
  /// A moving profile, sweeps on: joins or starts a sweep.
  /// velocity: the profile's (kSweepVelocityHalfWidthUs), and its noise
  /// variance along an axis (infinite when unknown).
  Status AcceptSweep(const PendingProfile<S>& p, const Transform<S>& pose, const Vec3<S>& velocity,
                     S velocity_noise, const Vec3<S>& acceleration);
  /// Ends the open sweep: to the engine, or its profiles kAccelerating.
  Status CloseSweep();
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
  bool any_pose_ = false;   ///< a sample ever arrived (the DH table is fixed then)
  bool have_pose_ = false;  ///< a sample arrived since the last Rebase
  std::int64_t first_pose_t_us_ = 0;  ///< of the first sample since the last Rebase
  std::int64_t last_profile_t_us_ = 0;
  bool any_profile_ = false;
  std::uint32_t sequence_ = 0;
  std::uint32_t station_ = 0;
  DhJoint<S> dh_[kMaxDhJoints];
  std::size_t dh_count_ = 0;
  OpenCapture open_;
  /// Without sweeps compiled in, only the flag the still path reads.
  struct NoSweep {
    bool open = false;
  };
  std::conditional_t<kSweepsCompiled, OpenSweep, NoSweep> sweep_;
  bool SweepsOn() const { return kSweepsCompiled && config_.sweeps; }
  SessionCounts counts_;
  SessionObserver<S>* observer_ = nullptr;
  bool finished_ = false;
  PoseSample<S> lookahead_;       ///< a sample read by Pump ahead of a profile
  bool has_lookahead_ = false;
};

}  // namespace planecal
