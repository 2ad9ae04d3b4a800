// End to end through the HAL: the simulated cell (robot timeline, pose feed
// with latency, profiler with background, spikes and dropouts) pumped into
// a session, Cartesian and joint feeds, float and double.
#include <cmath>
#include <limits>
#include <new>

#include "planecal/session.h"
#include "planecal_sim/cell.h"
#include "ptest.h"

namespace planecal {
namespace {

constexpr double kDegreesPerRadian = 57.29577951308232;

sim::Scene g_cell_scene;
ProfilePoint<double> g_buf_d[640];
ProfilePoint<float> g_buf_f[640];
PendingProfile<double> g_pend_d[32];
PendingProfile<float> g_pend_f[32];
alignas(Session<double>) unsigned char g_session_d[sizeof(Session<double>)];
alignas(Session<float>) unsigned char g_session_f[sizeof(Session<float>)];

template <typename S>
struct Buffers;
template <>
struct Buffers<double> {
  static Span<ProfilePoint<double>> profile() { return Span<ProfilePoint<double>>(g_buf_d); }
  static Session<double>* session() {
    return new (g_session_d) Session<double>(Span<PendingProfile<double>>(g_pend_d));
  }
};
template <>
struct Buffers<float> {
  static Span<ProfilePoint<float>> profile() { return Span<ProfilePoint<float>>(g_buf_f); }
  static Session<float>* session() { return new (g_session_f) Session<float>(Span<PendingProfile<float>>(g_pend_f)); }
};

template <typename S>
void RunSeedCell(bool joints, std::int64_t latency_us, double max_rot_deg, double max_trans_mm) {
  sim::Rng rng(41);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 7, &g_cell_scene) == Status::kOk);
  sim::CellConfig config;
  config.joint_feed = joints;
  config.pose_latency_us = latency_us;
#if !defined(PTEST_HOST)
  config.points = 200;  // a reduced scenario on the emulated cores
  config.profiles_per_capture = 2;
#endif
  sim::SimCell cell(g_cell_scene, config, 42);
  Session<S>* session = Buffers<S>::session();
  PASSERT_TRUE(sim::RunCell<S>(cell, session, Buffers<S>::profile()) == Status::kOk);
  // Every dwell profile used, every mid-move profile rejected as moving (the
  // first capture's "move" profile sees a robot at rest and is used).
  PEXPECT_EQ(session->counts().used, 77u * config.profiles_per_capture + 1u);
  PEXPECT_EQ(session->counts().by_outcome[static_cast<int>(ProfileOutcome::kRobotMoving)], 76u);
  PEXPECT_EQ(session->engine().capture_count(), 77u);
  Calibration<S> cal;
  PASSERT_TRUE(session->Solve(&cal) == Status::kOk);
  const double rot = kDegreesPerRadian * RotationAngle<double>(cal.flange_T_sensor.rotation.template cast<double>(),
                                                       g_cell_scene.flange_T_sensor.rotation);
  const double trans =
      (cal.flange_T_sensor.translation.template cast<double>() - g_cell_scene.flange_T_sensor.translation).norm();
  PEXPECT_LT(rot, max_rot_deg);
  PEXPECT_LT(trans, max_trans_mm);
  session->~Session<S>();
}

#if defined(PTEST_HOST)
ProfilePoint<double> g_big_buf[3200];

// A 1 kHz pose feed, a 3,200-point profiler at 500 Hz and a 50 ms pump
// period: no profile lost to the 16-sample pose history.
PTEST(CellSession, FastFeedSlowPumpLosesNoProfile) {
  sim::Rng rng(41);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 7, &g_cell_scene) == Status::kOk);
  sim::CellConfig config;
  config.points = 3200;
  config.pose_period_us = 1000;
  config.profile_period_us = 2000;
  sim::SimCell cell(g_cell_scene, config, 42);
  Session<double>* session = Buffers<double>::session();
  PASSERT_TRUE(sim::RunCell<double>(cell, session, Span<ProfilePoint<double>>(g_big_buf), 50000) == Status::kOk);
  PEXPECT_EQ(session->counts().by_outcome[static_cast<int>(ProfileOutcome::kPoseHistoryLost)], 0u);
  PEXPECT_EQ(session->counts().used, 77u * config.profiles_per_capture + 1u);
  PEXPECT_EQ(session->engine().capture_count(), 77u);
  session->~Session<double>();
}
#endif

// The per-capture prediction while the cell runs (Session::Predict at a
// nominal 1 degree / 3 mm off, after every pump): it counts the open
// capture (77 before Finish, while the engine holds 76), its weakest
// translation sigma never grows by more than the plates' refit allows, and
// at the end it is the solve's to 10 % (the solve estimates the pose noise).
template <typename S>
void PredictWhileTheCellRuns() {
  sim::Rng rng(41);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 7, &g_cell_scene) == Status::kOk);
  sim::CellConfig config;
#if !defined(PTEST_HOST)
  config.points = 200;
  config.profiles_per_capture = 2;
#endif
  sim::SimCell cell(g_cell_scene, config, 43);
  Session<S>* session = Buffers<S>::session();
  Transform<S> nominal;
  nominal.rotation = (g_cell_scene.flange_T_sensor.rotation * ExpSO3<double>(Vec3<double>(0.012, -0.010, 0.008)))
                         .template cast<S>();
  nominal.translation = (g_cell_scene.flange_T_sensor.translation + Vec3<double>(2.0, -1.5, 1.7)).template cast<S>();
  sim::SimClock clock;
  sim::SimLaserHead<S> head(cell, clock);
  sim::SimPoseFeed<S> feed(cell, clock);
  const std::int64_t step_us = 20000;
  const std::int64_t end = cell.duration_us() + cell.config().pose_latency_us + step_us;
  double last = std::numeric_limits<double>::infinity();
  std::size_t predictions = 0;
  Prediction<S> p;
  while (clock.now_us() <= end) {
    clock.Advance(step_us);
    if (head.next() < cell.profile_count()) {
      PASSERT_TRUE(session->SetStation(cell.Profile(head.next()).station) == Status::kOk);
    }
    PASSERT_TRUE(session->Pump(head, feed, Buffers<S>::profile()) == Status::kOk);
    PASSERT_TRUE(session->Predict(nominal, &p) == Status::kOk);
    ++predictions;
    if (p.undetermined > 0) continue;
    const double weakest = static_cast<double>(p.weakest_translation_sigma);
    PEXPECT_LT(weakest, last * 1.01);
    last = std::min(last, weakest);
  }
  PEXPECT_GT(predictions, 77u);
  PEXPECT_EQ(session->engine().capture_count(), 76u);  // the last capture is open
  PEXPECT_EQ(p.captures, 77u);
  PEXPECT_EQ(p.undetermined, 0u);
  Calibration<S> cal;
  PASSERT_TRUE(session->Solve(&cal) == Status::kOk);
  Prediction<S> final_p;
  PASSERT_TRUE(session->Predict(nominal, &final_p) == Status::kOk);
  PEXPECT_EQ(final_p.captures, 77u);
  PEXPECT_NEAR(static_cast<double>(final_p.weakest_translation_sigma / p.weakest_translation_sigma), 1.0, 1e-3);
  PEXPECT_NEAR(static_cast<double>(final_p.weakest_translation_sigma / cal.weakest_translation_sigma), 1.0, 0.10);
  PEXPECT_NEAR(static_cast<double>(final_p.weakest_rotation_sigma / cal.weakest_rotation_sigma), 1.0, 0.10);
  session->~Session<S>();
}

PTEST(CellSession, PredictWhileTheCellRunsDouble) { PredictWhileTheCellRuns<double>(); }
PTEST(CellSession, PredictWhileTheCellRunsFloat) { PredictWhileTheCellRuns<float>(); }

PTEST(CellSession, SeedProtocolCartesianFeedDouble) { RunSeedCell<double>(false, 0, 0.02, 0.05); }
PTEST(CellSession, SeedProtocolLaggingFeedFloat) { RunSeedCell<float>(false, 9000, 0.03, 0.08); }
PTEST(CellSession, SeedProtocolJointFeedDouble) { RunSeedCell<double>(true, 4000, 0.02, 0.05); }

}  // namespace
}  // namespace planecal
