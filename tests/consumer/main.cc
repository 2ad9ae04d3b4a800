// A minimal firmware main, as a team would write it against planecal's
// installed headers: scripted HAL doubles (a laser head and a pose feed that
// play back a simulated seed protocol), the session pumping them, the
// calibration checked against the simulation's truth, the record stored.
#include <cstdio>

#include "planecal/record.h"
#include "planecal/session.h"
#include "planecal/version.h"
#include "planecal_sim/scene.h"
#include "planecal_sim/scripted.h"

namespace {

using namespace planecal;

constexpr std::size_t kPoints = 800;
constexpr std::size_t kMaxScript = 64;

sim::Scene g_scene;
ProfilePoint<float> g_points[kMaxScript][kPoints];
sim::ScriptedProfile<float> g_profiles[kMaxScript];
sim::ScriptedSample<float> g_samples[2 * kMaxScript];
PendingProfile<float> g_pending[8];
ProfilePoint<float> g_buffer[kPoints];
std::uint8_t g_flash[1024];

}  // namespace

int main() {
  sim::Rng rng(7);
  if (sim::MakeSeedProtocolScene(rng, 2, &g_scene) != Status::kOk || g_scene.capture_count > kMaxScript) return 1;
  sim::SensorNoise noise;
  noise.points = kPoints;
  // One profile per capture between two equal pose samples.
  for (std::size_t c = 0; c < g_scene.capture_count; ++c) {
    const std::int64_t t = 10000 * static_cast<std::int64_t>(c);
    if (sim::SimulateProfile<float>(g_scene, g_scene.captures[c], noise, rng,
                                    Span<ProfilePoint<float>>(g_points[c])) != Status::kOk) {
      return 1;
    }
    g_profiles[c].t_us = t + 5;
    g_profiles[c].points = Span<const ProfilePoint<float>>(g_points[c]);
    for (int k = 0; k < 2; ++k) {
      PoseSample<float>& s = g_samples[2 * c + static_cast<std::size_t>(k)].sample;
      s.t_us = t + 10 * k;
      s.base_T_flange.rotation = g_scene.captures[c].base_T_flange.rotation.cast<float>();
      s.base_T_flange.translation = g_scene.captures[c].base_T_flange.translation.cast<float>();
    }
  }
  sim::ScriptedLaserHead<float> head(Span<const sim::ScriptedProfile<float>>(g_profiles, g_scene.capture_count));
  sim::ScriptedPoseFeed<float> feed(Span<const sim::ScriptedSample<float>>(g_samples, 2 * g_scene.capture_count));
  static Session<float> session{Span<PendingProfile<float>>(g_pending)};
  for (std::size_t c = 0; c < g_scene.capture_count; ++c) {
    if (session.SetStation(g_scene.captures[c].station) != Status::kOk) return 1;
    head.Release(1);
    feed.Release(2);
    if (session.Pump(head, feed, Span<ProfilePoint<float>>(g_buffer)) != Status::kOk) return 1;
  }
  Calibration<float> cal;
  const Status st = session.Solve(&cal);
  if (st != Status::kOk) {
    std::printf("consumer: calibration failed: %s\n", StatusName(st));
    return 1;
  }
  const double angle = RotationAngle<double>(cal.flange_T_sensor.rotation.cast<double>(),
                                             g_scene.flange_T_sensor.rotation) * 57.29577951308232;
  const double offset = (cal.flange_T_sensor.translation.cast<double>() - g_scene.flange_T_sensor.translation).norm();
  sim::SimNvStore flash(Span<std::uint8_t>(g_flash), 512);
  CalibrationRecord record = MakeRecord(cal, static_cast<std::uint32_t>(session.counts().used),
                                        static_cast<std::uint32_t>(session.counts().rejected));
  const bool stored = RecordStore(flash).Save(&record) == Status::kOk && RecordStore(flash).Load().ok();
  std::printf("consumer: planecal %s, %u captures, error %.4f deg / %.4f mm, record %s\n", PLANECAL_VERSION_STRING,
              static_cast<unsigned>(cal.captures), angle, offset, stored ? "stored" : "NOT stored");
  return angle < 0.05 && offset < 0.2 && stored ? 0 : 1;
}
