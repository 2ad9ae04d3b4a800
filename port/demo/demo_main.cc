// The demo firmware: hal_sim's cell behind the HAL (laser head, pose feed,
// clock), the session, the engine; the same source on the host and on the
// Cortex-M images. It calibrates the scenario `planecal simulate --scenario
// seed --seed 1` describes, in float and in double, then a sweep session
// (calibration from motion with the profiler-to-robot time offset) in
// float, and prints the results beside the truth (and, on target, its
// static RAM and stack high-water).
#include <cmath>
#include <cstdio>
#include <new>

#include "planecal/record.h"
#include "planecal/session.h"
#include "planecal_sim/cell.h"
#include "planecal_sim/scripted.h"
#include "planecal_sim/sweep_sim.h"

#if defined(__arm__)
#include "planecal_port/cortex_m.h"
#endif

namespace {

constexpr double kRadToDeg = 57.29577951308232;
constexpr std::uint64_t kSeed = 1;  // planecal simulate's default seed

planecal::sim::Scene g_scene;
planecal::sim::CellConfig g_config;
planecal::ProfilePoint<float> g_buf_f[640];
planecal::ProfilePoint<double> g_buf_d[640];
planecal::PendingProfile<float> g_pending_f[32];
planecal::PendingProfile<double> g_pending_d[32];
alignas(planecal::Session<float>) unsigned char g_session_f[sizeof(planecal::Session<float>)];
alignas(planecal::Session<double>) unsigned char g_session_d[sizeof(planecal::Session<double>)];
std::uint8_t g_flash[1024];  // two 512-byte sectors of simulated flash
planecal::sim::SweepScene g_sweeps;

// Keeps the calibration as firmware would: a record in the A/B store, read
// back after a simulated reboot (a new RecordStore over the same flash).
template <typename S>
int Store(const char* label, const planecal::Calibration<S>& cal, const planecal::SessionCounts& counts) {
  using planecal::Status;
  planecal::sim::SimNvStore flash(planecal::Span<std::uint8_t>(g_flash), 512);
  planecal::CalibrationRecord record = planecal::MakeRecord(cal, static_cast<std::uint32_t>(counts.used),
                                                            static_cast<std::uint32_t>(counts.rejected));
  if (planecal::RecordStore(flash).Save(&record) != Status::kOk) return 1;
  const planecal::Result<planecal::CalibrationRecord> back = planecal::RecordStore(flash).Load();
  if (!back.ok() || *back != record) {
    std::printf("%s: the stored record did not read back\n", label);
    return 1;
  }
  std::printf("%s: record sequence %u saved and read back (%u bytes, CRC-32)\n", label,
              static_cast<unsigned>(back->sequence), static_cast<unsigned>(planecal::kRecordBytes));
  return 0;
}

template <typename S>
int Calibrate(const char* label, planecal::Session<S>* session, planecal::Span<planecal::ProfilePoint<S>> buffer) {
  using planecal::Status;
  planecal::sim::SimCell cell(g_scene, g_config, kSeed);
  const Status run = planecal::sim::RunCell<S>(cell, session, buffer);
  if (run != Status::kOk) {
    std::printf("%s: session failed: %s\n", label, planecal::StatusName(run));
    return 1;
  }
  planecal::Calibration<S> cal;
  const Status st = session->Solve(&cal);
  if (st != Status::kOk) {
    std::printf("%s: calibration failed: %s\n", label, planecal::StatusName(st));
    return 1;
  }
  const planecal::Transform<double>& truth = g_scene.flange_T_sensor;
  auto rot_err = [&](const planecal::Transform<S>& t) {
    return kRadToDeg * planecal::RotationAngle<double>(t.rotation.template cast<double>(), truth.rotation);
  };
  auto trans_err = [&](const planecal::Transform<S>& t) {
    return (t.translation.template cast<double>() - truth.translation).norm();
  };
  const auto& t = cal.flange_T_sensor.translation;
  std::printf("%s: profiles used %u, rejected %u; %u captures, %u stations, %u iterations\n", label,
              static_cast<unsigned>(session->counts().used), static_cast<unsigned>(session->counts().rejected),
              static_cast<unsigned>(cal.captures), static_cast<unsigned>(cal.station_count),
              static_cast<unsigned>(cal.iterations));
  std::printf("%s: translation (%.4f, %.4f, %.4f) mm, truth (%.4f, %.4f, %.4f) mm\n", label,
              static_cast<double>(t.x()), static_cast<double>(t.y()), static_cast<double>(t.z()), truth.translation.x(),
              truth.translation.y(), truth.translation.z());
  std::printf("%s: error %.5f deg / %.5f mm (1-sigma %.5f deg / %.5f mm); closed form error %.5f deg / %.5f mm\n",
              label, rot_err(cal.flange_T_sensor), trans_err(cal.flange_T_sensor),
              kRadToDeg * static_cast<double>(cal.rotation_sigma.norm()), static_cast<double>(cal.translation_sigma.norm()),
              rot_err(cal.closed_form), trans_err(cal.closed_form));
  // The demo is also a test: this scenario's errors are 0.0026 deg / 0.007 mm.
  if (!(rot_err(cal.flange_T_sensor) < 0.02 && trans_err(cal.flange_T_sensor) < 0.05)) {
    std::printf("%s: error above the demo's bound (0.02 deg / 0.05 mm)\n", label);
    return 1;
  }
  return Store(label, cal, session->counts());
}

// The sweep session: 2 plates x 3 wrist orientations x 4 sweeps at
// 50 mm/s with ramps, a 1 kHz pose feed with jitter, 100-point profiles
// at 250 Hz whose clock lags the feed by 3 ms; float, samples and profiles
// fed in time order as they would stream in.
int CalibrateSweeps(planecal::Session<float>* session, planecal::Span<planecal::ProfilePoint<float>> buffer) {
  if constexpr (!planecal::kSweepsCompiled) {
    // Calibration from motion compiled out: the session must refuse it.
    const planecal::ProfilePoint<float> point[1] = {{0.0f, 100.0f}};
    const planecal::Status st = session->AddProfile(0, planecal::Span<const planecal::ProfilePoint<float>>(point));
    std::printf("sweeps: compiled out (PLANECAL_MAX_SWEEPS 0), a sweep session's profile is refused: %s\n",
                planecal::StatusName(st));
    return st == planecal::Status::kCapacityExceeded ? 0 : 1;
  }
  using namespace planecal;
  sim::Rng rng(kSeed);
  sim::SweepConfig config;
  config.noise.points = 100;
  config.profile_period_us = 4000;
  config.pose_period_us = 1000;  // the goal's fastest feed: the still test's 12 ms either side take 25 samples
  config.pose_jitter_us = 400;
  config.ripple = 0.002;
  config.path_bow_mm = 0.005;
  if (sim::MakeSweepScene(rng, 2, 3, config.length_mm, &g_sweeps) != Status::kOk) return 1;
  const sim::SweepCell cell(g_sweeps, config, kSeed);
  if (cell.status() != Status::kOk) return 1;
  const Status fed = sim::FeedSweeps<float>(cell, session, buffer);
  if (fed != Status::kOk) {
    std::printf("sweeps: session failed: %s\n", StatusName(fed));
    return 1;
  }
  Calibration<float> cal;
  const Status st = session->Solve(&cal);
  if (st != Status::kOk) {
    std::printf("sweeps: calibration failed: %s\n", StatusName(st));
    return 1;
  }
  const Transform<double>& truth = g_sweeps.cell.flange_T_sensor;
  Mat3<double> r = cal.flange_T_sensor.rotation.cast<double>();
  const double rot_err = kRadToDeg * RotationAngle<double>(r, truth.rotation);
  const double trans_err = (cal.flange_T_sensor.translation.cast<double>() - truth.translation).norm();
  const double tau_us = 1e6 * static_cast<double>(cal.time_offset);
  std::printf("sweeps: %u sweeps from %u profiles (%u accelerating); time offset %.1f us (1-sigma %.1f us), truth %.1f us\n",
              static_cast<unsigned>(cal.sweeps), static_cast<unsigned>(session->counts().used),
              static_cast<unsigned>(session->counts().by_outcome[static_cast<int>(ProfileOutcome::kAccelerating)]),
              tau_us, 1e6 * static_cast<double>(cal.time_offset_sigma), config.time_offset_us);
  std::printf("sweeps: error %.5f deg / %.5f mm (1-sigma %.5f deg / %.5f mm)\n", rot_err, trans_err,
              kRadToDeg * static_cast<double>(cal.rotation_sigma.norm()),
              static_cast<double>(cal.translation_sigma.norm()));
  // The demo is also a test: the offset within 20 us, the hand eye as the still demo's bound.
  if (!(std::abs(tau_us - config.time_offset_us) < 20.0 && rot_err < 0.02 && trans_err < 0.05)) {
    std::printf("sweeps: error above the demo's bound (20 us, 0.02 deg / 0.05 mm)\n");
    return 1;
  }
  return 0;
}

}  // namespace

int main() {
  using namespace planecal;
  sim::Rng rng(kSeed);
  if (sim::MakeScenario("seed", rng, &g_scene, &g_config) != Status::kOk) return 1;
  std::printf("scenario seed, seed %u: %u captures at %u plates, %u profiles of %u points a capture, pose feed %u Hz\n",
              static_cast<unsigned>(kSeed), static_cast<unsigned>(g_scene.capture_count),
              static_cast<unsigned>(g_scene.station_count), static_cast<unsigned>(g_config.profiles_per_capture),
              static_cast<unsigned>(g_config.points), static_cast<unsigned>(1000000 / g_config.pose_period_us));
  auto* session_f = new (g_session_f) Session<float>(Span<PendingProfile<float>>(g_pending_f));
  auto* session_d = new (g_session_d) Session<double>(Span<PendingProfile<double>>(g_pending_d));
  int failures = Calibrate<float>("float ", session_f, Span<ProfilePoint<float>>(g_buf_f));
  failures += Calibrate<double>("double", session_d, Span<ProfilePoint<double>>(g_buf_d));
  // The float session's storage again, for the sweeps.
  SessionConfig<float> sweeps;
  sweeps.sweeps = true;
  session_f->~Session<float>();
  session_f = new (g_session_f) Session<float>(Span<PendingProfile<float>>(g_pending_f), sweeps);
  failures += CalibrateSweeps(session_f, Span<ProfilePoint<float>>(g_buf_f));
  std::printf("session object: %u bytes (float), %u bytes (double)\n", static_cast<unsigned>(sizeof(Session<float>)),
              static_cast<unsigned>(sizeof(Session<double>)));
#if defined(__arm__)
  std::printf("static RAM %u bytes; stack high-water %u of %u bytes\n",
              static_cast<unsigned>(port::StaticRamBytes()), static_cast<unsigned>(port::StackHighWaterBytes()),
              static_cast<unsigned>(port::StackSizeBytes()));
#endif
  return failures == 0 ? 0 : 1;
}
