// A simulated calibration cell behind the HAL: a robot that moves between
// the scene's capture poses and dwells at each, a pose feed at a fixed rate
// with latency and pose noise (Cartesian, or joint angles through a 6-axis
// DH arm), and a profiler with a field of view, noise, a background beyond
// the plate edge, spikes and dropouts. Every sample and profile is a pure
// function of (seed, index), so any reading order gives the same data.
#pragma once

#include <cstddef>
#include <cstdint>

#include "planecal/hal.h"
#include "planecal/session.h"
#include "planecal_sim/scene.h"

namespace planecal::sim {

struct CellConfig {
  std::size_t profiles_per_capture = 5;
  std::size_t points = 640;               // per profile
  std::int64_t profile_period_us = 1000;  // 1 kHz while dwelling
  std::int64_t pose_period_us = 4000;     // 250 Hz pose feed
  std::int64_t pose_latency_us = 0;       // a sample reaches the controller this late
  std::int64_t move_us = 200000;          // between capture poses
  std::int64_t settle_us = 12000;         // dwell before the first profile
  bool profile_while_moving = true;       // one profile mid-move (the session must reject it)
  double pose_sigma_mm = 0.0;             // robot pose error, per capture pose and axis
  double pose_sigma_rad = 0.0;
  bool joint_feed = false;                // report joint angles of SimArmDh() instead of poses
  double x_min = -25.0, x_max = 25.0;     // field of view, mm
  double sigma_z = 0.02, sigma_x = 0.005; // mm
  double background_fraction = 0.15;      // beyond the plate edge, 20 mm behind it
  double spike_fraction = 0.02;
  double dropout_fraction = 0.02;
};

// The simulated arm for joint feeds (a UR10-like table, standard DH).
Span<const DhJoint<double>> SimArmDh();

// Joint angles q of SimArmDh() that reach base_T_flange: from q as given,
// then from a fixed set of arm configurations. Returns kBadInput when none
// converges (the pose is out of reach).
Status SimArmInverse(const Transform<double>& base_T_flange, double q[6]);

struct ProfileInfo {
  std::int64_t t_us = 0;
  std::size_t capture = 0;  // index into the scene
  std::uint32_t station = 0;
  bool moving = false;
};

class SimCell {
 public:
  SimCell(const Scene& scene, const CellConfig& config, std::uint64_t seed);

  std::size_t profile_count() const;
  ProfileInfo Profile(std::size_t i) const;
  // The points of profile i. Returns kBadInput when the laser misses the
  // plate or the range; kCapacityExceeded when out is smaller than points.
  template <typename S>
  Status RenderProfile(std::size_t i, Span<ProfilePoint<S>> out) const;

  std::size_t sample_count() const;
  // Sample k of the feed (time k * pose_period_us). Returns kBadInput when
  // the arm cannot reach the pose (joint feeds).
  Status Sample(std::size_t k, PoseSample<double>* out);

  // The pose the robot reports at capture j's dwell (truth plus its error).
  Transform<double> ReportedPose(std::size_t j) const;
  std::int64_t duration_us() const;
  const Scene& scene() const { return scene_; }
  const CellConfig& config() const { return config_; }

 private:
  std::int64_t SlotUs() const;
  Status JointsOf(std::size_t j, double q[6]);

  const Scene& scene_;
  CellConfig config_;
  std::uint64_t seed_;
  // Inverse kinematics of the last capture pose asked for (samples come in
  // time order, so each capture is solved once, from its predecessor).
  std::size_t ik_capture_ = static_cast<std::size_t>(-1);
  double ik_q_[6] = {0.0, -1.9, 1.9, -1.6, -1.5708, 0.0};
  std::size_t ik_prev_capture_ = static_cast<std::size_t>(-1);
  double ik_prev_q_[6] = {};
};

// HAL backends over a cell and a simulated clock that only moves when the
// caller advances it: profiles become ready at their time, pose samples
// pose_latency_us after theirs.
class SimClock final : public Clock {
 public:
  void Advance(std::int64_t dt_us) { now_us_ += dt_us; }
  std::int64_t now_us() const { return now_us_; }

 private:
  Status DoNow(std::int64_t* t_us) override {
    *t_us = now_us_;
    return Status::kOk;
  }
  std::int64_t now_us_ = 0;
};

template <typename S>
class SimLaserHead final : public LaserHead<S> {
 public:
  SimLaserHead(const SimCell& cell, const SimClock& clock) : cell_(cell), clock_(clock) {}
  // The station of the profile read last (what the operator would say).
  std::uint32_t last_station() const { return last_station_; }
  std::size_t next() const { return next_; }

 private:
  Status DoReadProfile(Span<ProfilePoint<S>> points, ProfileFrame* frame) override;
  const SimCell& cell_;
  const SimClock& clock_;
  std::size_t next_ = 0;
  std::uint32_t last_station_ = 0;
};

template <typename S>
class SimPoseFeed final : public PoseFeed<S> {
 public:
  SimPoseFeed(SimCell& cell, const SimClock& clock) : cell_(cell), clock_(clock) {}

 private:
  Status DoReadSample(PoseSample<S>* sample) override;
  SimCell& cell_;
  const SimClock& clock_;
  std::size_t next_ = 0;
};

}  // namespace planecal::sim

namespace planecal::sim {

// Runs the whole cell through a session the way firmware would: the clock
// advances step_us at a time, the session pumps both devices, and the
// station is set before the profiles of a new plate placement are read.
// Joint feeds get SimArmDh() as the session's kinematics. Returns the first
// failing status of the session or the devices; then session->Finish().
template <typename S>
Status RunCell(SimCell& cell, Session<S>* session, Span<ProfilePoint<S>> buffer, std::int64_t step_us = 1000);

}  // namespace planecal::sim

namespace planecal::sim {

// The named scenarios of `planecal simulate` and the firmware demo.
//   seed               the seed paper's protocol, 7 plate placements (default)
//   seed-noisy-robot   the same with robot pose noise 0.02 mm / 0.002 deg
//   seed-joints        the same through a joint feed of the 6-axis arm
//   fixed-plate        one plate, 6 wrist orientations x 5 translations
//   rich-orientations  one plate, 30 poses, no two share a rotation
//   no-rotation        translations only: the translation is undetermined
// Returns kNotFound for an unknown name, else the scene builder's status.
Status MakeScenario(const char* name, Rng& rng, Scene* scene, CellConfig* config);
// The scenario names, for help texts; null-terminated.
const char* const* ScenarioNames();

}  // namespace planecal::sim
