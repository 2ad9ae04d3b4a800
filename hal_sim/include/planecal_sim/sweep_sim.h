// Simulated sweeps: a robot that scans each plate in straight lines at
// constant velocity (with acceleration and deceleration ramps, velocity
// ripple and a slightly bowed path), a pose feed with jittered sample
// instants, and a profiler whose clock lags the feed's by a time offset.
// Every sample and profile is a pure function of (seed, index). Fixed
// memory: it builds for the host and the target.
#pragma once

#include <cstddef>
#include <cstdint>

#include "planecal/hal.h"
#include "planecal/session.h"
#include "planecal_sim/scene.h"

namespace planecal::sim {

inline constexpr std::size_t kMaxSimSweeps = 64;

struct SweepConfig {
  double speed_mm_s = 50.0;       // constant-velocity phase
  double accel_mm_s2 = 2000.0;    // ramps at both ends of each sweep (the profiler is on during them)
  double length_mm = 30.0;        // of each sweep, ramps included
  std::int64_t profile_period_us = 2000;  // 500 Hz
  std::int64_t pose_period_us = 4000;     // 250 Hz
  std::int64_t pose_jitter_us = 0;        // each sample's instant uniform within +- this of its slot
  // tau: a profile stamped t was taken when the pose feed read t + tau.
  double time_offset_us = 3000.0;
  double ripple = 0.0;            // relative velocity ripple amplitude in the constant phase
  double ripple_period_s = 0.1;
  double path_bow_mm = 0.0;       // sideways deviation from the straight line, largest mid-sweep
  double pose_sigma_mm = 0.0;     // noise of each pose sample, per axis
  // The arm's error in joint space (SimArmDh()), rad per joint: drawn once a
  // sweep and held over it and its dwells, blended across the transits (a
  // kinematic error that varies with the arm's configuration, not from
  // sample to sample); the reported pose is the forward kinematics of the
  // true joint angles plus it.
  double joint_sigma_rad = 0.0;
  // A pose error in the engine's own model, held and blended as the joint
  // error: a translation (mm per base axis) added to the flange's position
  // and a rotation (rad per base axis) that turns the flange and its path
  // about the sweep's start; drawn independently per axis and sweep.
  double held_sigma_mm = 0.0;
  double held_sigma_rad = 0.0;
  // When above 0, the held rotation turns the flange about a point this far
  // from the sweep's start towards the base frame's origin instead (as an
  // arm's joint error does, about an axis far from the flange): the
  // flange's translation error is then correlated with its rotation error,
  // which the engine's model takes as independent.
  double held_pivot_mm = 0.0;
  double transit_speed_mm_s = 200.0;  // between sweeps (the profiler is off)
  double dwell_s = 0.1;               // still before and after each sweep
  SensorNoise noise;              // the profiler (points, field of view, noise)
};

// One sweep: the flange's orientation and start, and the unit direction it
// moves along for length_mm.
struct SweepPath {
  std::uint32_t station = 0;
  Transform<double> start;  // flange in base at the start
  Vec3<double> direction = Vec3<double>::UnitX();
};

struct SweepScene {
  Scene cell;  // the truth: hand-eye and plates (its captures are unused)
  SweepPath paths[kMaxSimSweeps];
  std::size_t count = 0;
};

// How MakeSweepScene lays out a plate's orientations and sweeps.
struct SweepLayout {
  // false: all four sweeps of an orientation move away from the plate (the
  // time offset is then undetermined).
  bool both_ways = true;
  // false: each orientation a view of its own, tilted 5-35 degrees from the
  // plate's normal about a random axis, at a random roll about the viewing
  // axis (the turns between them reach 180 degrees). true: a plate's first
  // orientation tilted 5-20 degrees, the others it turned 40-60 degrees
  // about random axes (the second's orthogonal to the first's), their views
  // kept within 40 degrees of the normal: a robot's short turns.
  bool short_turns = false;
};

// `stations` plates, each seen from `orientations` wrist orientations; at
// each orientation four sweeps of length_mm through points that span three
// directions, two moving away from the plate and two towards it (each at 37
// degrees to the plate), so that the time offset separates from the
// hand-eye translation and the seed's closed form finds orientation groups.
// kCapacityExceeded beyond kMaxSimSweeps sweeps or kMaxStations plates.
Status MakeSweepScene(Rng& rng, std::size_t stations, std::size_t orientations, double length_mm,
                      SweepScene* scene, const SweepLayout& layout = SweepLayout());

struct SweepProfileInfo {
  std::int64_t t_us = 0;     // the profiler's stamp (true time less tau)
  double true_time_s = 0.0;  // on the pose feed's clock
  std::size_t sweep = 0;
  std::uint32_t station = 0;
  bool constant_velocity = false;  // outside the ramps (the truth, for tests)
};

class SweepCell {
 public:
  // scene must outlive the cell. kBadInput (status()) for a speed,
  // acceleration or length that leaves no constant-velocity phase.
  SweepCell(const SweepScene& scene, const SweepConfig& config, std::uint64_t seed);
  Status status() const { return status_; }

  std::size_t profile_count() const { return profile_total_; }
  SweepProfileInfo Profile(std::size_t i) const;
  // The points of profile i; kBadInput when the line misses the range.
  template <typename S>
  Status RenderProfile(std::size_t i, Span<ProfilePoint<S>> out) const;

  std::size_t sample_count() const;
  PoseSample<double> Sample(std::size_t k) const;

  // The true flange pose at time t_s of the pose feed's clock.
  Transform<double> TruePose(double t_s) const;
  // Robot time of the whole protocol, s.
  double duration_s() const { return duration_s_; }
  // Pose samples that went out without the joint error because the inverse
  // kinematics failed for them (0 is expected; a study checks it).
  std::size_t joint_misses() const { return joint_misses_; }
  const SweepScene& scene() const { return scene_; }
  const SweepConfig& config() const { return config_; }

 private:
  // Where sweep k is at time u (s from its start): distance along it.
  double Distance(double u) const;
  Transform<double> OnSweep(std::size_t k, double u) const;
  // The transit from sweep k to k + 1 (k + 1 < count): when it leaves sweep
  // k's end (after the dwell) and arrives at sweep k + 1's start (before
  // its dwell), s.
  double TransitLeave(std::size_t k) const { return start_s_[k] + sweep_s_ + config_.dwell_s; }
  double TransitArrive(std::size_t k) const { return start_s_[k + 1] - config_.dwell_s; }
  // The held error (6 numbers a sweep, table[k]) at t_s: sweep k's, and
  // across a transit the blend of k's and k + 1's; returns k.
  std::size_t HeldAt(const double (&table)[kMaxSimSweeps][6], double t_s, double out[6]) const;
  // The reported pose at t_s of true pose `pose` under the joint error.
  Transform<double> WithJointError(const Transform<double>& pose, double t_s) const;
  // ... and under the held Cartesian error (held_sigma_*).
  Transform<double> WithHeldError(const Transform<double>& pose, double t_s) const;

  const SweepScene& scene_;
  SweepConfig config_;
  std::uint64_t seed_;
  Status status_ = Status::kOk;
  double ramp_s_ = 0.0;      // each ramp's duration
  double constant_s_ = 0.0;  // the constant phase's
  double sweep_s_ = 0.0;     // a whole sweep's
  double start_s_[kMaxSimSweeps] = {};  // each sweep's start
  std::size_t first_profile_[kMaxSimSweeps + 1] = {};
  double start_q_[kMaxSimSweeps][6] = {};  // joint angles at each sweep's start (joint_sigma_rad > 0)
  double joint_error_[kMaxSimSweeps][6] = {};
  double held_error_[kMaxSimSweeps][6] = {};  // translation, then rotation (held_sigma_*)
  mutable std::size_t joint_misses_ = 0;  // samples reported without it (inverse kinematics failed)
  std::size_t profile_total_ = 0;
  double duration_s_ = 0.0;
};

// Feeds the cell's pose samples and profiles to a session in time order (a
// sample first when it is stamped at or before the profile), setting the
// station before each plate's profiles, as firmware would see them stream
// in; buffer holds at least the profiles' points. Returns the first failing
// status of the session, or kBadInput for a profile the simulation cannot
// render; the caller solves.
template <typename S>
Status FeedSweeps(const SweepCell& cell, Session<S>* session, Span<ProfilePoint<S>> buffer);

}  // namespace planecal::sim
