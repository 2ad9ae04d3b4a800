// The session against scripted HAL doubles: pose association, every timing
// edge, motion rejection, capture forming, joint feeds, and the HAL pump.
#include "planecal/session.h"

#include <cmath>
#include <new>

#include "planecal_sim/profile_sim.h"
#include "planecal_sim/scripted.h"
#include "ptest.h"

namespace planecal {
namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;

ProfilePoint<double> g_line_a[200];  // z = 150 + 0.2 x
ProfilePoint<double> g_line_b[200];  // the same line, 5 mm further
PendingProfile<double> g_pending[8];

void MakeProfiles() {
  sim::Rng rng(7);
  sim::ProfileSpec spec;
  sim::GenerateProfile<double>(spec, rng, Span<ProfilePoint<double>>(g_line_a));
  spec.z0 += 5.0;
  sim::GenerateProfile<double>(spec, rng, Span<ProfilePoint<double>>(g_line_b));
}

Transform<double> PoseAt(double x_mm, double turn_deg = 0.0) {
  Transform<double> t;
  t.rotation = RotZ<double>(turn_deg * kDeg) * RotX<double>(0.3);
  t.translation = Vec3<double>(500.0 + x_mm, 20.0, 300.0);
  return t;
}

// Records every outcome the session reports.
class Recorder final : public SessionObserver<double> {
 public:
  void OnProfile(std::uint32_t sequence, ProfileOutcome outcome, const LineFit<double>&, std::size_t capture) override {
    if (count < 16) {
      sequences[count] = sequence;
      outcomes[count] = outcome;
      captures[count] = capture;
    }
    ++count;
  }
  std::size_t count = 0;
  std::uint32_t sequences[16] = {};
  ProfileOutcome outcomes[16] = {};
  std::size_t captures[16] = {};
};

Session<double>* NewSession(const SessionConfig<double>& config = SessionConfig<double>()) {
  static Session<double>* session = nullptr;
  alignas(Session<double>) static unsigned char storage[sizeof(Session<double>)];
  if (session != nullptr) session->~Session<double>();
  session = new (storage) Session<double>(Span<PendingProfile<double>>(g_pending), config);
  return session;
}

PTEST(Session, ProfileBeforeItsLaterSampleWaits) {
  MakeProfiles();
  Session<double>& s = *NewSession();
  Recorder rec;
  s.set_observer(&rec);
  PEXPECT_EQ(s.AddPose(0, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(100, g_line_a), Status::kOk);
  PEXPECT_EQ(rec.count, 0u);  // waits for the sample after t = 100
  PEXPECT_EQ(s.AddPose(4000, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(rec.count, 1u);
  PEXPECT_TRUE(rec.outcomes[0] == ProfileOutcome::kUsed);
  PEXPECT_EQ(s.Finish(), Status::kOk);
  PEXPECT_EQ(s.engine().capture_count(), 1u);
  PEXPECT_EQ(s.counts().used, 1u);
}

PTEST(Session, InterleavingDoesNotChangeTheCapture) {
  MakeProfiles();
  Vec2<double> mean[2];
  Vec3<double> translation[2];
  for (int order = 0; order < 2; ++order) {
    Session<double>& s = *NewSession();
    if (order == 0) {
      PEXPECT_EQ(s.AddPose(0, PoseAt(0)), Status::kOk);
      PEXPECT_EQ(s.AddPose(1000, PoseAt(0.02)), Status::kOk);
      PEXPECT_EQ(s.AddProfile(250, g_line_a), Status::kOk);
      PEXPECT_EQ(s.AddProfile(750, g_line_a), Status::kOk);
    } else {
      PEXPECT_EQ(s.AddProfile(250, g_line_a), Status::kOk);
      PEXPECT_EQ(s.AddProfile(750, g_line_a), Status::kOk);
      PEXPECT_EQ(s.AddPose(0, PoseAt(0)), Status::kOk);
      PEXPECT_EQ(s.AddPose(1000, PoseAt(0.02)), Status::kOk);
    }
    PEXPECT_EQ(s.Finish(), Status::kOk);
    PASSERT_TRUE(s.engine().capture_count() == 1u);
    mean[order] = s.engine().capture(0).mean();
    translation[order] = s.engine().capture(0).translation();
    PEXPECT_GT(s.engine().capture(0).count(), 390u);  // two profiles' inliers
  }
  PEXPECT_EQ(mean[0].x(), mean[1].x());
  PEXPECT_EQ(mean[0].y(), mean[1].y());
  PEXPECT_EQ(translation[0].x(), translation[1].x());
  // Interpolated at 1/4 and 3/4 of 0.02 mm, pooled: the mean is 0.01 mm.
  PEXPECT_NEAR(translation[0].x(), 500.01, 1e-9);
}

PTEST(Session, MotionThresholds) {
  MakeProfiles();
  struct Case {
    double dx_mm, turn_deg;
    bool used;
  };
  const Case cases[] = {{0.049, 0, true}, {0.051, 0, false}, {0, 0.0049, true}, {0, 0.0051, false}};
  for (const Case& c : cases) {
    Session<double>& s = *NewSession();
    PEXPECT_EQ(s.AddPose(0, PoseAt(0)), Status::kOk);
    PEXPECT_EQ(s.AddProfile(500, g_line_a), Status::kOk);
    PEXPECT_EQ(s.AddPose(1000, PoseAt(c.dx_mm, c.turn_deg)), Status::kOk);
    PEXPECT_EQ(s.counts().used, c.used ? 1u : 0u);
    PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kRobotMoving)], c.used ? 0u : 1u);
  }
}

PTEST(Session, BeforeFirstAfterLastAndExactlyAtASample) {
  MakeProfiles();
  Session<double>& s = *NewSession();
  PEXPECT_EQ(s.AddProfile(0, g_line_a), Status::kOk);     // before the first sample
  PEXPECT_EQ(s.AddPose(10, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddPose(20, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(20, g_line_a), Status::kOk);    // exactly at the last sample
  PEXPECT_EQ(s.AddProfile(30, g_line_a), Status::kOk);    // after it
  PEXPECT_EQ(s.Finish(), Status::kOk);
  const SessionCounts& n = s.counts();
  PEXPECT_EQ(n.by_outcome[static_cast<int>(ProfileOutcome::kBeforeFirstPose)], 1u);
  PEXPECT_EQ(n.by_outcome[static_cast<int>(ProfileOutcome::kAfterLastPose)], 1u);
  PEXPECT_EQ(n.used, 1u);
  PEXPECT_EQ(n.rejected, 2u);
}

PTEST(Session, GapTooLongAndHistoryLost) {
  MakeProfiles();
  SessionConfig<double> config;
  config.max_pose_gap_us = 10000;
  Session<double>& s = *NewSession(config);
  PEXPECT_EQ(s.AddPose(0, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddPose(20000, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(10000, g_line_a), Status::kOk);  // between samples 20 ms apart
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kPoseGap)], 1u);
  // A profile so late that its earlier sample has left the history.
  for (std::int64_t k = 1; k <= static_cast<std::int64_t>(kPoseHistory); ++k) {
    PEXPECT_EQ(s.AddPose(20000 + 1000 * k, PoseAt(0)), Status::kOk);
  }
  // Counted, and the call says the history was too short.
  PEXPECT_EQ(s.AddProfile(20500, g_line_a), Status::kCapacityExceeded);
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kPoseHistoryLost)], 1u);
}

PTEST(Session, BadTimesAndFullPendingStorage) {
  MakeProfiles();
  Session<double>& s = *NewSession();
  PEXPECT_EQ(s.AddPose(100, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddPose(50, PoseAt(0)), Status::kOk);  // time runs backwards: skipped and counted
  PEXPECT_EQ(s.counts().samples_out_of_order, 1u);
  Transform<double> nan_pose = PoseAt(0);
  nan_pose.translation.y() = std::nan("");
  PEXPECT_EQ(s.AddPose(200, nan_pose), Status::kBadInput);
  for (std::size_t i = 0; i < 8; ++i) PEXPECT_EQ(s.AddProfile(1000, g_line_a), Status::kOk);
  PEXPECT_EQ(s.AddProfile(1000, g_line_a), Status::kCapacityExceeded);  // nothing dropped silently
  PEXPECT_EQ(s.AddPose(2000, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.counts().used, 8u);
  PEXPECT_EQ(s.AddProfile(999, g_line_a), Status::kOk);  // earlier than the last profile: counted
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kOutOfOrder)], 1u);
  PEXPECT_EQ(s.counts().rejected, 1u);
}

PTEST(Session, DuplicateAndConflictingSamplesAreSkippedAndCounted) {
  MakeProfiles();
  Session<double>& s = *NewSession();
  PEXPECT_EQ(s.AddPose(0, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddPose(0, PoseAt(0)), Status::kOk);      // the same sample again
  PEXPECT_EQ(s.AddPose(0, PoseAt(3.0)), Status::kOk);    // the same time, another pose
  PEXPECT_EQ(s.AddPose(1000, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.counts().samples, 2u);
  PEXPECT_EQ(s.counts().samples_duplicate, 1u);
  PEXPECT_EQ(s.counts().samples_conflicting, 1u);
  // The conflicting pose was not taken: a profile between the two is at rest.
  PEXPECT_EQ(s.AddProfile(500, g_line_a), Status::kOk);
  PEXPECT_EQ(s.counts().used, 1u);
}

// A clock step backwards (a reboot, a wrapped counter, a PTP step): without
// Rebase every later sample and profile is out of order; with it the
// session goes on, and what came before is kept.
PTEST(Session, RebaseAfterAClockStep) {
  MakeProfiles();
  Session<double>& s = *NewSession();
  PEXPECT_EQ(s.AddPose(5000000, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(5000500, g_line_a), Status::kOk);
  PEXPECT_EQ(s.AddPose(5001000, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.counts().used, 1u);
  PEXPECT_EQ(s.AddPose(100, PoseAt(10)), Status::kOk);
  PEXPECT_EQ(s.counts().samples_out_of_order, 1u);
  PEXPECT_EQ(s.Rebase(), Status::kOk);
  PEXPECT_EQ(s.engine().capture_count(), 1u);  // the open capture was closed
  PEXPECT_EQ(s.AddPose(100, PoseAt(10)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(50, g_line_a), Status::kOk);  // before the new epoch's first sample
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kBeforeFirstPose)], 1u);
  PEXPECT_EQ(s.AddProfile(600, g_line_b), Status::kOk);
  PEXPECT_EQ(s.AddPose(1100, PoseAt(10)), Status::kOk);
  PEXPECT_EQ(s.counts().used, 2u);
  PEXPECT_EQ(s.counts().rebases, 1u);
  PEXPECT_EQ(s.Finish(), Status::kOk);
  PEXPECT_EQ(s.engine().capture_count(), 2u);
}

// The velocity rule looks at every sample in the window around a profile,
// so a fast feed cannot hide motion between the two samples that bracket
// the profile: 1 kHz samples, the robot still at the bracketing pair but
// moving 3 ms before it.
PTEST(Session, VelocityRuleOverTheWindow) {
  MakeProfiles();
  SessionConfig<double> config;
  config.max_speed = 5.0;                       // mm/s
  config.max_angular_speed = 0.5 * kDeg;        // rad/s
  config.motion_window_us = 4000;
  Session<double>& s = *NewSession(config);
  // 0-5 ms: moving at 20 mm/s (0.02 mm a sample: within the contract's 0.05).
  for (int k = 0; k <= 5; ++k) PEXPECT_EQ(s.AddPose(1000 * k, PoseAt(0.02 * k)), Status::kOk);
  // 6 ms on: at rest.
  for (int k = 6; k <= 12; ++k) PEXPECT_EQ(s.AddPose(1000 * k, PoseAt(0.1)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(7500, g_line_a), Status::kOk);   // window 3.5-11.5 ms: sees the motion
  for (int k = 13; k <= 17; ++k) PEXPECT_EQ(s.AddPose(1000 * k, PoseAt(0.1)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(12500, g_line_a), Status::kOk);  // window 8.5-16.5 ms: at rest
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kRobotMoving)], 1u);
  PEXPECT_EQ(s.counts().used, 1u);
  // A profile whose window's end has not arrived yet waits for it.
  PEXPECT_EQ(s.AddProfile(17500, g_line_a), Status::kOk);
  for (int k = 18; k <= 21; ++k) PEXPECT_EQ(s.AddPose(1000 * k, PoseAt(0.1)), Status::kOk);
  PEXPECT_EQ(s.counts().used, 1u);
  PEXPECT_EQ(s.AddPose(22000, PoseAt(0.1)), Status::kOk);
  PEXPECT_EQ(s.AddPose(23000, PoseAt(0.1)), Status::kOk);
  PEXPECT_EQ(s.counts().used, 2u);
  // Turning: 1 deg/s between two samples in the window.
  PEXPECT_EQ(s.AddPose(24000, PoseAt(0.1, 0.001)), Status::kOk);
  for (int k = 25; k <= 30; ++k) PEXPECT_EQ(s.AddPose(1000 * k, PoseAt(0.1, 0.001)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(26000, g_line_a), Status::kOk);
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kRobotMoving)], 2u);
}

// The engine's capacity: the profile whose capture does not fit, and the
// profiles of that capture, are counted as kEngineFull, not lost unseen.
PTEST(Session, EngineFullIsCounted) {
  MakeProfiles();
  Session<double>& s = *NewSession();
  std::int64_t t = 0;
  Status last = Status::kOk;
  for (std::size_t j = 0; j <= kMaxCaptures + 1 && last == Status::kOk; ++j) {
    const double x = 0.2 * static_cast<double>(j);
    PEXPECT_EQ(s.AddPose(t, PoseAt(x)), Status::kOk);
    PEXPECT_EQ(s.AddProfile(t + 100, g_line_a), Status::kOk);
    last = s.AddPose(t + 200, PoseAt(x));
    t += 10000;
  }
  // Capture kMaxCaptures + 1 closes when the next one's profile arrives.
  if (last == Status::kOk) last = s.Finish();
  PEXPECT_EQ(last, Status::kCapacityExceeded);
  PEXPECT_EQ(s.engine().capture_count(), kMaxCaptures);
  PEXPECT_GE(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kEngineFull)], 1u);
  PEXPECT_EQ(s.counts().used + s.counts().rejected, static_cast<std::size_t>(t / 10000));
  PEXPECT_EQ(s.counts().used, kMaxCaptures);
}

PTEST(Session, CapturesSplitByPoseAndStationAndGateOtherLines) {
  MakeProfiles();
  Session<double>& s = *NewSession();
  Recorder rec;
  s.set_observer(&rec);
  PEXPECT_EQ(s.AddPose(0, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddPose(1000, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(100, g_line_a), Status::kOk);
  PEXPECT_EQ(s.AddProfile(200, g_line_b), Status::kOk);  // same pose, another line: not pooled
  PEXPECT_EQ(s.AddProfile(300, g_line_a), Status::kOk);
  PEXPECT_EQ(s.SetStation(4), Status::kOk);
  PEXPECT_EQ(s.AddProfile(400, g_line_a), Status::kOk);  // the plate moved: a new capture
  PEXPECT_EQ(s.AddPose(2000, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddPose(3000, PoseAt(10)), Status::kOk);
  PEXPECT_EQ(s.AddPose(4000, PoseAt(10)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(3500, g_line_a), Status::kOk);  // the robot moved: a new capture
  PEXPECT_EQ(s.Finish(), Status::kOk);
  PEXPECT_EQ(s.engine().capture_count(), 3u);
  PEXPECT_EQ(s.engine().station_count(), 2u);
  PEXPECT_GT(s.engine().capture(0).count(), 390u);
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kInconsistent)], 1u);
  PASSERT_TRUE(rec.count == 5u);
  const std::size_t expected_capture[5] = {0, 0, 0, 1, 2};
  for (std::size_t i = 0; i < 5; ++i) {
    PEXPECT_EQ(rec.sequences[i], static_cast<std::uint32_t>(i));
    PEXPECT_EQ(rec.captures[i], expected_capture[i]);
  }
  PEXPECT_TRUE(rec.outcomes[1] == ProfileOutcome::kInconsistent);
}

PTEST(Session, JointFeedThroughDh) {
  MakeProfiles();
  // A UR10-like table (standard DH).
  const DhJoint<double> table[6] = {{0, 1.5707963267948966, 127.3, 0}, {-612, 0, 0, 0},  {-572.3, 0, 0, 0},
                                    {0, 1.5707963267948966, 163.9, 0}, {0, -1.5707963267948966, 115.7, 0},
                                    {0, 0, 92.2, 0}};
  Session<double>& s = *NewSession();
  const double q[6] = {0.1, -1.2, 1.4, -0.3, 1.2, 0.4};
  PEXPECT_EQ(s.AddJoints(0, Span<const double>(q)), Status::kBadInput);  // no table yet
  PEXPECT_EQ(s.SetKinematics(Span<const DhJoint<double>>(table)), Status::kOk);
  PEXPECT_EQ(s.AddJoints(0, Span<const double>(q, 5)), Status::kBadInput);
  PEXPECT_EQ(s.AddJoints(0, Span<const double>(q)), Status::kOk);
  PEXPECT_EQ(s.AddJoints(1000, Span<const double>(q)), Status::kOk);
  PEXPECT_EQ(s.SetKinematics(Span<const DhJoint<double>>(table)), Status::kBadInput);  // too late
  PEXPECT_EQ(s.AddProfile(500, g_line_a), Status::kOk);
  PEXPECT_EQ(s.Finish(), Status::kOk);
  PASSERT_TRUE(s.engine().capture_count() == 1u);
  const Result<Transform<double>> fk =
      ForwardKinematics<double>(Span<const DhJoint<double>>(table), Span<const double>(q));
  PASSERT_TRUE(fk.ok());
  PEXPECT_LT((s.engine().capture(0).translation() - fk->translation).norm(), 1e-9);
  PEXPECT_LT(RotationAngle<double>(s.engine().capture(0).rotation(), fk->rotation), 1e-9);
}

PTEST(Session, PumpDrainsScriptedDevicesWithLatency) {
  MakeProfiles();
  sim::ScriptedSample<double> samples[3];
  for (int i = 0; i < 3; ++i) {
    samples[i].sample.t_us = 1000 * i;
    samples[i].sample.base_T_flange = PoseAt(0);
  }
  samples[2].status = Status::kDeviceError;
  sim::ScriptedProfile<double> profiles[3] = {{500, Span<const ProfilePoint<double>>(g_line_a), Status::kOk},
                                              {600, Span<const ProfilePoint<double>>(g_line_a), Status::kOk},
                                              {700, Span<const ProfilePoint<double>>(g_line_a), Status::kOk}};
  sim::ScriptedPoseFeed<double> feed{Span<const sim::ScriptedSample<double>>(samples)};
  sim::ScriptedLaserHead<double> head{Span<const sim::ScriptedProfile<double>>(profiles)};
  ProfilePoint<double> buffer[200];
  ProfilePoint<double> small[100];
  Session<double>& s = *NewSession();
  // The profiles arrive first; the pose feed lags.
  head.Release(2);
  feed.Release(1);
  PEXPECT_EQ(s.Pump(head, feed, Span<ProfilePoint<double>>(buffer)), Status::kOk);
  PEXPECT_EQ(s.counts().used, 0u);
  feed.Release(1);
  PEXPECT_EQ(s.Pump(head, feed, Span<ProfilePoint<double>>(buffer)), Status::kOk);
  PEXPECT_EQ(s.counts().used, 2u);
  // An oversize profile is counted, not written past the buffer.
  head.Release(1);
  PEXPECT_EQ(s.Pump(head, feed, Span<ProfilePoint<double>>(small)), Status::kOk);
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kFitFailed)], 1u);
  // A device error reaches the caller.
  feed.Release(1);
  PEXPECT_EQ(s.Pump(head, feed, Span<ProfilePoint<double>>(buffer)), Status::kDeviceError);
}

// A 1 kHz feed and a profile every 2 ms, 100 ms of both ready at one pump:
// samples and profiles go in timestamp order, so the 16-sample history
// never has to hold more than the samples around one profile.
PTEST(Session, PumpInTimestampOrderKeepsUpWithAFastFeed) {
  MakeProfiles();
  static sim::ScriptedSample<double> samples[101];
  static sim::ScriptedProfile<double> profiles[50];
  for (int k = 0; k <= 100; ++k) {
    samples[k].sample.t_us = 1000 * k;
    samples[k].sample.base_T_flange = PoseAt(0);
  }
  for (int i = 0; i < 50; ++i) profiles[i] = {2000 * i + 500, Span<const ProfilePoint<double>>(g_line_a), Status::kOk};
  sim::ScriptedPoseFeed<double> feed{Span<const sim::ScriptedSample<double>>(samples)};
  sim::ScriptedLaserHead<double> head{Span<const sim::ScriptedProfile<double>>(profiles)};
  ProfilePoint<double> buffer[200];
  Session<double>& s = *NewSession();
  feed.ReleaseAll();
  head.ReleaseAll();
  PEXPECT_EQ(s.Pump(head, feed, Span<ProfilePoint<double>>(buffer)), Status::kOk);
  PEXPECT_EQ(s.counts().used, 50u);
  PEXPECT_EQ(s.counts().rejected, 0u);
}

// With the pose feed behind, the pump reads profiles only while the pending
// storage has room (8 here): the rest wait in the laser head, none is lost.
PTEST(Session, PumpLeavesProfilesInTheHeadWhilePendingIsFull) {
  MakeProfiles();
  static sim::ScriptedSample<double> samples[30];
  static sim::ScriptedProfile<double> profiles[20];
  for (int k = 0; k < 30; ++k) {
    samples[k].sample.t_us = 1000 * k;
    samples[k].sample.base_T_flange = PoseAt(0);
  }
  for (int i = 0; i < 20; ++i) profiles[i] = {1000 * i + 500, Span<const ProfilePoint<double>>(g_line_a), Status::kOk};
  sim::ScriptedPoseFeed<double> feed{Span<const sim::ScriptedSample<double>>(samples)};
  sim::ScriptedLaserHead<double> head{Span<const sim::ScriptedProfile<double>>(profiles)};
  ProfilePoint<double> buffer[200];
  Session<double>& s = *NewSession();
  head.ReleaseAll();
  PEXPECT_EQ(s.Pump(head, feed, Span<ProfilePoint<double>>(buffer)), Status::kOk);
  PEXPECT_EQ(head.consumed(), 8u);
  feed.ReleaseAll();
  PEXPECT_EQ(s.Pump(head, feed, Span<ProfilePoint<double>>(buffer)), Status::kOk);
  PEXPECT_EQ(s.Pump(head, feed, Span<ProfilePoint<double>>(buffer)), Status::kOk);
  PEXPECT_EQ(s.counts().used, 20u);
}

// A capture's pose is the mean of its profiles' poses: with rotations a
// few thousandths of a degree apart (within the motion threshold) the
// session's float orthonormalisation agrees with the nearest rotation of
// the mean matrix to rounding, and is a rotation.
template <typename S>
void CheckCapturePoseAverage() {
  static PendingProfile<S> pending[4];
  static ProfilePoint<S> points[200];
  for (std::size_t i = 0; i < 200; ++i) points[i] = {static_cast<S>(g_line_a[i].x), static_cast<S>(g_line_a[i].z)};
  Session<S> session{Span<PendingProfile<S>>(pending)};
  Mat3<double> sum = Mat3<double>::Zero();
  for (int k = 0; k < 3; ++k) {
    Transform<S> pose;
    const Mat3<double> r = RotZ<double>(0.0015 * kDeg * k) * RotX<double>(0.3 + 0.001 * kDeg * k);
    pose.rotation = r.cast<S>();
    pose.translation = Vec3<S>(S(500), S(20), S(300));
    sum += r;
    PEXPECT_EQ(session.AddPose(1000 * (2 * k), pose), Status::kOk);
    PEXPECT_EQ(session.AddProfile(1000 * (2 * k) + 500, Span<const ProfilePoint<S>>(points)), Status::kOk);
    PEXPECT_EQ(session.AddPose(1000 * (2 * k) + 1000, pose), Status::kOk);
  }
  PEXPECT_EQ(session.Finish(), Status::kOk);
  PASSERT_TRUE(session.engine().capture_count() == 1u);
  const Mat3<double> got = session.engine().capture(0).rotation().template cast<double>();
  const Mat3<double> want = NearestRotation<double>(sum / 3.0);
  const double tolerance = sizeof(S) == 4 ? 1e-6 : 1e-12;
  PEXPECT_LT((got - want).cwiseAbs().maxCoeff(), tolerance);
  PEXPECT_LT((got.transpose() * got - Mat3<double>::Identity()).cwiseAbs().maxCoeff(), tolerance);
}
PTEST(Session, CapturePoseAverageFloat) {
  MakeProfiles();
  CheckCapturePoseAverage<float>();
}
PTEST(Session, CapturePoseAverageDouble) {
  MakeProfiles();
  CheckCapturePoseAverage<double>();
}

// A profile with two surfaces (45 % of it on a floor 20 mm behind) is
// ambiguous alone; inside a capture whose other profiles show the plate, the
// capture's line decides and the profile is used. Without such a capture
// (first of its pose, or at another pose) it is counted as ambiguous.
PTEST(Session, CaptureDecidesAnAmbiguousProfile) {
  MakeProfiles();
  static ProfilePoint<double> two_surfaces[200];
  sim::Rng rng(9);
  sim::ProfileSpec spec;
  spec.background_fraction = 0.45;
  sim::GenerateProfile<double>(spec, rng, Span<ProfilePoint<double>>(two_surfaces));
  PASSERT_TRUE(FitLineRobust<double>(Span<const ProfilePoint<double>>(two_surfaces)).status() == Status::kAmbiguous);
  Session<double>& s = *NewSession();
  PEXPECT_EQ(s.AddPose(0, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(100, two_surfaces), Status::kOk);  // first of its capture: nothing decides
  PEXPECT_EQ(s.AddPose(200, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(300, g_line_a), Status::kOk);
  PEXPECT_EQ(s.AddPose(400, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.AddProfile(500, two_surfaces), Status::kOk);  // the open capture decides
  PEXPECT_EQ(s.AddPose(600, PoseAt(0)), Status::kOk);
  PEXPECT_EQ(s.counts().used, 2u);
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kAmbiguous)], 1u);
  // At another pose the open capture's line is not this profile's.
  PEXPECT_EQ(s.AddProfile(700, two_surfaces), Status::kOk);
  PEXPECT_EQ(s.AddPose(800, PoseAt(5)), Status::kOk);
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kRobotMoving)], 1u);
  PEXPECT_EQ(s.AddProfile(900, two_surfaces), Status::kOk);
  PEXPECT_EQ(s.AddPose(1000, PoseAt(5)), Status::kOk);
  PEXPECT_EQ(s.counts().by_outcome[static_cast<int>(ProfileOutcome::kAmbiguous)], 2u);
  PEXPECT_EQ(s.counts().used, 2u);
  PEXPECT_EQ(s.Finish(), Status::kOk);
  PEXPECT_EQ(s.engine().capture_count(), 1u);
  // The capture's line is the plate's, not the floor's: its inliers are the
  // plate points of both kinds of profile.
  const Capture<double>& c = s.engine().capture(0);
  PEXPECT_GT(c.count(), 200u + 100u);
}

PTEST(Session, NvStoreDoubleHasFlashSemantics) {
  std::uint8_t memory[64];
  sim::SimNvStore store(Span<std::uint8_t>(memory), 16);
  const std::uint8_t a[2] = {0xF0, 0x0F};
  const std::uint8_t b[2] = {0x3C, 0xFF};
  std::uint8_t out[2];
  PEXPECT_EQ(store.Program(16, Span<const std::uint8_t>(a)), Status::kOk);
  PEXPECT_EQ(store.Program(16, Span<const std::uint8_t>(b)), Status::kOk);
  PEXPECT_EQ(store.Read(16, Span<std::uint8_t>(out)), Status::kOk);
  PEXPECT_EQ(out[0], 0x30);  // bits only clear
  PEXPECT_EQ(out[1], 0x0F);
  PEXPECT_EQ(store.Erase(8), Status::kBadInput);
  PEXPECT_EQ(store.Erase(16), Status::kOk);
  PEXPECT_EQ(store.Read(16, Span<std::uint8_t>(out)), Status::kOk);
  PEXPECT_EQ(out[0], 0xFF);
  PEXPECT_EQ(store.Read(63, Span<std::uint8_t>(out)), Status::kBadInput);
  store.TearAfter(0, 1);
  PEXPECT_EQ(store.Program(0, Span<const std::uint8_t>(a)), Status::kDeviceError);
}

}  // namespace
}  // namespace planecal
