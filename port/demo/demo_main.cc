// The demo: a simulated calibration end to end (profiles -> robust line fits
// -> captures -> closed form -> refinement), the same source on the host and
// on the Cortex-M images, printing the result beside the truth.
#include <cstdio>

#include "planecal/engine.h"
#include "planecal_sim/scene.h"

#if defined(__arm__)
#include "planecal_port/cortex_m.h"
#endif

namespace {

constexpr double kRadToDeg = 57.29577951308232;

planecal::sim::Scene g_scene;
planecal::Engine<float> g_engine_f;
planecal::Engine<double> g_engine_d;
planecal::ProfilePoint<float> g_buf_f[400];
planecal::ProfilePoint<double> g_buf_d[400];

template <typename S>
planecal::ProfilePoint<S>* Buffer();
template <>
planecal::ProfilePoint<float>* Buffer<float>() { return g_buf_f; }
template <>
planecal::ProfilePoint<double>* Buffer<double>() { return g_buf_d; }

template <typename S>
int Calibrate(const char* label, planecal::Engine<S>* engine) {
  using planecal::Status;
  planecal::sim::SensorNoise noise;
  noise.points = 400;
  planecal::sim::Rng rng(2024);
  planecal::Span<planecal::ProfilePoint<S>> buf(Buffer<S>(), noise.points);
  constexpr std::size_t kProfilesPerCapture = 3;
  if (planecal::sim::FeedScene<S>(g_scene, noise, kProfilesPerCapture, rng, buf, engine) != Status::kOk) return 1;
  const std::size_t profiles = kProfilesPerCapture * g_scene.capture_count;
  planecal::Calibration<S> cal;
  const Status st = engine->Solve(&cal);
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
  std::printf("%s: %u profiles, %u captures, %u stations, %u iterations\n", label, static_cast<unsigned>(profiles),
              static_cast<unsigned>(cal.captures), static_cast<unsigned>(cal.station_count),
              static_cast<unsigned>(cal.iterations));
  std::printf("%s: translation (%.4f, %.4f, %.4f) mm, truth (%.4f, %.4f, %.4f) mm\n", label,
              static_cast<double>(t.x()), static_cast<double>(t.y()), static_cast<double>(t.z()), truth.translation.x(),
              truth.translation.y(), truth.translation.z());
  std::printf("%s: refined error %.5f deg / %.5f mm (1-sigma %.5f deg / %.5f mm); closed form error %.5f deg / %.5f mm\n",
              label, rot_err(cal.flange_T_sensor), trans_err(cal.flange_T_sensor),
              kRadToDeg * static_cast<double>(cal.rotation_sigma.norm()), static_cast<double>(cal.translation_sigma.norm()),
              rot_err(cal.closed_form), trans_err(cal.closed_form));
  std::printf("%s: residual RMS %.4f mm (simulated z noise 0.02 mm)\n", label, static_cast<double>(cal.residual_rms));
  return 0;
}

}  // namespace

int main() {
  planecal::sim::Rng rng(7);
  if (planecal::sim::MakeSeedProtocolScene(rng, 7, &g_scene) != planecal::Status::kOk) return 1;
  std::printf("scene: the seed protocol, 7 plates x (base + 5 translations + 5 rotations), 3 profiles of 400 points each\n");
  int failures = Calibrate<float>("float ", &g_engine_f);
  failures += Calibrate<double>("double", &g_engine_d);
#if defined(__arm__)
  std::printf("engine object: %u bytes (float), %u bytes (double); stack high-water %u of %u bytes\n",
              static_cast<unsigned>(sizeof(g_engine_f)), static_cast<unsigned>(sizeof(g_engine_d)),
              static_cast<unsigned>(planecal::port::StackHighWaterBytes()),
              static_cast<unsigned>(planecal::port::StackSizeBytes()));
#endif
  return failures == 0 ? 0 : 1;
}
