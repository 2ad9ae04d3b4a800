// The engine against simulation with known truth: the seed's protocol and a
// fixed plate, closed form and refinement, float and double, and each named
// degeneracy.
#include "planecal/engine.h"

#include <cmath>

#include "planecal_sim/scene.h"
#include "ptest.h"

namespace planecal {
namespace {

using sim::Scene;
using sim::SensorNoise;

constexpr double kRadToDeg = 57.29577951308232;

Scene g_scene;
Engine<double> g_engine_d;
Engine<float> g_engine_f;
ProfilePoint<double> g_profile_d[800];
ProfilePoint<float> g_profile_f[800];

template <typename S>
ProfilePoint<S>* Buffer();
template <>
ProfilePoint<double>* Buffer<double>() { return g_profile_d; }
template <>
ProfilePoint<float>* Buffer<float>() { return g_profile_f; }

// Feeds every capture of the scene through the line fitter into the engine.
template <typename S>
Status Feed(const Scene& scene, const SensorNoise& noise, std::size_t profiles, std::uint64_t seed, Engine<S>* engine) {
  sim::Rng rng(seed);
  return sim::FeedScene<S>(scene, noise, profiles, rng, Span<ProfilePoint<S>>(Buffer<S>(), noise.points), engine);
}

// Feeds one 200-point profile a capture and solves (into *out when given);
// the feed must succeed, so the status is the engine's verdict on the motion.
Status FeedAndSolve(const Scene& scene, std::uint64_t seed, Calibration<double>* out = nullptr) {
  SensorNoise noise;
  noise.points = 200;
  const Status fed = Feed<double>(scene, noise, 1, seed, &g_engine_d);
  if (fed != Status::kOk) return fed;
  Calibration<double> cal;
  return g_engine_d.Solve(out != nullptr ? out : &cal);
}

template <typename S>
double RotationErrorDeg(const Transform<S>& estimate, const Transform<double>& truth) {
  return kRadToDeg * RotationAngle<double>(estimate.rotation.template cast<double>(), truth.rotation);
}
template <typename S>
double TranslationErrorMm(const Transform<S>& estimate, const Transform<double>& truth) {
  return (estimate.translation.template cast<double>() - truth.translation).norm();
}

PTEST(Engine, SeedProtocolRecoversTruthDouble) {
  sim::Rng rng(1);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 7, &g_scene) == Status::kOk);
  SensorNoise noise;
#if !defined(PTEST_HOST)
  noise.points = 200;  // a reduced scenario on the emulated cores
#endif
  PASSERT_TRUE(Feed<double>(g_scene, noise, 3, 11, &g_engine_d) == Status::kOk);
  Calibration<double> cal;
  PASSERT_TRUE(g_engine_d.Solve(&cal) == Status::kOk);
  PEXPECT_EQ(cal.captures, 77u);
  PEXPECT_EQ(cal.station_count, 7u);
  // Within four sigma of the engine's own uncertainty, and within absolute
  // bounds for this data (host: 3 x 800 points a capture, measured 0.0015
  // deg / 0.003 mm; target: 3 x 200, measured 0.011 deg / 0.027 mm).
#if defined(PTEST_HOST)
  const double max_rot_deg = 0.01, max_trans_mm = 0.05;
#else
  const double max_rot_deg = 0.03, max_trans_mm = 0.1;
#endif
  const double rot_err = RotationErrorDeg(cal.flange_T_sensor, g_scene.flange_T_sensor);
  const double trans_err = TranslationErrorMm(cal.flange_T_sensor, g_scene.flange_T_sensor);
  PEXPECT_LT(rot_err, max_rot_deg);
  PEXPECT_LT(trans_err, max_trans_mm);
  PEXPECT_LT(rot_err, 4 * kRadToDeg * cal.rotation_sigma.norm());
  PEXPECT_LT(trans_err, 4 * cal.translation_sigma.norm());
  PEXPECT_LT(RotationErrorDeg(cal.closed_form, g_scene.flange_T_sensor), 10 * max_rot_deg);
  PEXPECT_LT(TranslationErrorMm(cal.closed_form, g_scene.flange_T_sensor), 10 * max_trans_mm);
  // The residual is the point noise along z.
  PEXPECT_NEAR(cal.residual_rms, 0.02, 0.004);
  // Planes recovered.
  for (std::size_t s = 0; s < cal.station_count; ++s) {
    const std::size_t id = cal.station_ids[s];
    const double dot = cal.planes[s].normal.dot(g_scene.planes[id].normal);
    PEXPECT_GT(std::abs(dot), 1.0 - 1e-6);
    // The offset carries the normal error times the ~650 mm lever arm.
    PEXPECT_NEAR(dot > 0 ? cal.planes[s].offset : -cal.planes[s].offset, g_scene.planes[id].offset, 0.2);
  }
  // Sigmas are finite and small but not zero.
  for (int i = 0; i < 3; ++i) {
    PEXPECT_GT(cal.rotation_sigma(i), 0.0);
    PEXPECT_LT(cal.rotation_sigma(i) * kRadToDeg, max_rot_deg);
    PEXPECT_GT(cal.translation_sigma(i), 0.0);
    PEXPECT_LT(cal.translation_sigma(i), max_trans_mm);
  }
}

PTEST(Engine, SeedProtocolFloat) {
  sim::Rng rng(2);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 7, &g_scene) == Status::kOk);
  SensorNoise noise;
  noise.points = 400;
  PASSERT_TRUE(Feed<float>(g_scene, noise, 2, 12, &g_engine_f) == Status::kOk);
  Calibration<float> cal;
  PASSERT_TRUE(g_engine_f.Solve(&cal) == Status::kOk);
  PEXPECT_LT(RotationErrorDeg(cal.flange_T_sensor, g_scene.flange_T_sensor), 0.02);
  PEXPECT_LT(TranslationErrorMm(cal.flange_T_sensor, g_scene.flange_T_sensor), 0.1);
}

PTEST(Engine, FixedPlateRobotOnlyMotion) {
  sim::Rng rng(3);
  PASSERT_TRUE(sim::MakeFixedPlateScene(rng, 6, &g_scene) == Status::kOk);
  SensorNoise noise;
  noise.points = 400;
  PASSERT_TRUE(Feed<double>(g_scene, noise, 2, 13, &g_engine_d) == Status::kOk);
  Calibration<double> cal;
  PASSERT_TRUE(g_engine_d.Solve(&cal) == Status::kOk);
  PEXPECT_EQ(cal.station_count, 1u);
  PEXPECT_LT(RotationErrorDeg(cal.flange_T_sensor, g_scene.flange_T_sensor), 0.02);
  PEXPECT_LT(TranslationErrorMm(cal.flange_T_sensor, g_scene.flange_T_sensor), 0.1);
}

// No two captures share a rotation: the seed's closed form cannot start, the
// line-direction initialiser does, and the refinement finishes the job.
template <typename S>
void RichOrientations(std::uint64_t seed, Engine<S>* engine) {
  sim::Rng rng(seed);
  PASSERT_TRUE(sim::MakeRichOrientationScene(rng, 30, &g_scene) == Status::kOk);
  SensorNoise noise;
  noise.points = 400;
  PASSERT_TRUE(Feed<S>(g_scene, noise, 2, seed + 10, engine) == Status::kOk);
  Calibration<S> cal;
  PEXPECT_EQ(engine->ClosedForm(&cal), Status::kDegenerateTranslations);
  PEXPECT_EQ(engine->Solve(&cal), Status::kOk);
  PEXPECT_TRUE(cal.method == InitMethod::kLineDirections);
  // The initialiser is algebraic (measured 0.05 deg / 0.3 mm); the
  // refinement reaches the noise level (measured 0.003 deg / 0.01 mm).
  PEXPECT_LT(RotationErrorDeg(cal.closed_form, g_scene.flange_T_sensor), 1.0);
  PEXPECT_LT(TranslationErrorMm(cal.closed_form, g_scene.flange_T_sensor), 5.0);
  PEXPECT_LT(RotationErrorDeg(cal.flange_T_sensor, g_scene.flange_T_sensor), 0.03);
  PEXPECT_LT(TranslationErrorMm(cal.flange_T_sensor, g_scene.flange_T_sensor), 0.1);
}

PTEST(Engine, RichOrientationsWithoutTranslationGroupsDouble) { RichOrientations<double>(21, &g_engine_d); }
PTEST(Engine, RichOrientationsWithoutTranslationGroupsFloat) { RichOrientations<float>(22, &g_engine_f); }

// The example: three plates seen from ten unrelated poses each (no
// station has enough orientations for the lifted solve alone).
PTEST(Engine, ThreePlatesTenUnrelatedPosesEach) {
  sim::Rng rng(24);
  PASSERT_TRUE(sim::MakeRichOrientationScene(rng, 10, &g_scene, 3) == Status::kOk);
  SensorNoise noise;
  noise.points = 200;
  PASSERT_TRUE(Feed<double>(g_scene, noise, 2, 34, &g_engine_d) == Status::kOk);
  Calibration<double> cal;
  PASSERT_TRUE(g_engine_d.Solve(&cal) == Status::kOk);
  PEXPECT_TRUE(cal.method == InitMethod::kLineDirections);
  PEXPECT_LT(RotationErrorDeg(cal.flange_T_sensor, g_scene.flange_T_sensor), 0.05);
  PEXPECT_LT(TranslationErrorMm(cal.flange_T_sensor, g_scene.flange_T_sensor), 0.2);
}

PTEST(Engine, LineDirectionsAgreesWithClosedFormWhereBothApply) {
  // 20 wrist orientations with four translations each: both initialisers apply.
  sim::Rng rng(23);
  PASSERT_TRUE(sim::MakeFixedPlateScene(rng, 20, &g_scene) == Status::kOk);
  SensorNoise noise;
  noise.points = 200;
  PASSERT_TRUE(Feed<double>(g_scene, noise, 1, 33, &g_engine_d) == Status::kOk);
  Calibration<double> cal;
  PASSERT_TRUE(g_engine_d.LineDirections(&cal) == Status::kOk);
  PEXPECT_TRUE(cal.method == InitMethod::kLineDirections);
  PEXPECT_LT(RotationErrorDeg(cal.closed_form, g_scene.flange_T_sensor), 1.0);
  PEXPECT_LT(TranslationErrorMm(cal.closed_form, g_scene.flange_T_sensor), 5.0);
}

// Keeps only the captures for which keep(index within station block) holds.
template <typename Keep>
void Filter(Scene* scene, Keep keep) {
  std::size_t out = 0;
  for (std::size_t j = 0; j < scene->capture_count; ++j) {
    if (keep(j)) scene->captures[out++] = scene->captures[j];
  }
  scene->capture_count = out;
}

PTEST(Engine, RotationsAboutTheViewedPointAloneAreDegenerateTranslations) {
  sim::Rng rng(4);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 4, &g_scene) == Status::kOk);
  // Keep the base pose and the five rotations of each station: no translation
  // group, and every capture views one point of its plate, so the sensor
  // half-turned on the far side of the plate fits as well (t off by twice
  // the standoff): the translations are missing.
  Filter(&g_scene, [](std::size_t j) { const std::size_t k = j % 11; return k == 0 || k >= 6; });
  PEXPECT_EQ(FeedAndSolve(g_scene, 14), Status::kDegenerateTranslations);
}

PTEST(Engine, TooFewTranslationsAndOrientationsIsDegenerateTranslations) {
  sim::Rng rng(4);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 1, &g_scene) == Status::kOk);
  // The base pose, two translations, one rotation, and the first two again:
  // two orientations, and no group with three translations.
  const std::size_t keep[6] = {0, 1, 2, 6, 0, 1};
  sim::SceneCapture kept[6];
  for (std::size_t i = 0; i < 6; ++i) kept[i] = g_scene.captures[keep[i]];
  for (std::size_t i = 0; i < 6; ++i) g_scene.captures[i] = kept[i];
  g_scene.capture_count = 6;
  PEXPECT_EQ(FeedAndSolve(g_scene, 14), Status::kDegenerateTranslations);
}

PTEST(Engine, OneOrientationIsDegenerateOrientations) {
  sim::Rng rng(5);
  PASSERT_TRUE(sim::MakeFixedPlateScene(rng, 3, &g_scene) == Status::kOk);
  g_scene.capture_count = 5;  // one orientation group only
  // Repeat it so there are enough captures.
  for (std::size_t j = 0; j < 5; ++j) g_scene.captures[5 + j] = g_scene.captures[j];
  g_scene.capture_count = 10;
  PEXPECT_EQ(FeedAndSolve(g_scene, 15), Status::kDegenerateOrientations);
}

// Three plates at different tilts, one flange orientation, translations only.
Status MakeNoWristRotationScene() {
  sim::Rng rng(6);
  const Status made = sim::MakeSeedProtocolScene(rng, 3, &g_scene);
  const Mat3<double> common = g_scene.captures[0].base_T_flange.rotation;
  Filter(&g_scene, [](std::size_t j) { return j % 11 < 6; });
  for (std::size_t j = 0; j < g_scene.capture_count; ++j) g_scene.captures[j].base_T_flange.rotation = common;
  return made;
}

PTEST(Engine, NoWristRotationIsDegenerateRotations) {
  PASSERT_TRUE(MakeNoWristRotationScene() == Status::kOk);
  Calibration<double> cal;
  PEXPECT_EQ(FeedAndSolve(g_scene, 16, &cal), Status::kDegenerateRotations);
  // The undetermined translation direction is a unit vector (the tool's
  // advice is derived from it).
  PEXPECT_NEAR(cal.undetermined_axis.norm(), 1.0, 1e-6);
}

PTEST(Engine, TooFewAndCapacity) {
  Calibration<double> cal;
  g_engine_d.Reset();
  PEXPECT_EQ(g_engine_d.Solve(&cal), Status::kTooFewProfiles);
  LineFit<double> fit;
  fit.moments.Add(0, 150);
  fit.moments.Add(1, 151);
  Transform<double> pose;
  for (std::uint32_t s = 0; s < kMaxStations; ++s) PEXPECT_EQ(g_engine_d.AddCapture(s, pose, fit), Status::kOk);
  PEXPECT_EQ(g_engine_d.AddCapture(kMaxStations, pose, fit), Status::kCapacityExceeded);
  while (g_engine_d.capture_count() < kMaxCaptures) PEXPECT_EQ(g_engine_d.AddCapture(0, pose, fit), Status::kOk);
  PEXPECT_EQ(g_engine_d.AddCapture(0, pose, fit), Status::kCapacityExceeded);
  Transform<double> bad;
  bad.translation.x() = std::numeric_limits<double>::quiet_NaN();
  g_engine_d.Reset();
  PEXPECT_EQ(g_engine_d.AddCapture(0, bad, fit), Status::kBadInput);
}

// The compact capture gives back its pose, line and moments, and refuses a
// matrix that is no rotation rather than storing another one.
template <typename S>
void CheckCaptureStorage(double tolerance) {
  Moments<S> moments(Vec2<S>(S(0.97), S(0.243)).normalized());
  sim::Rng rng(77);
  for (int i = 0; i < 400; ++i) {
    const double x = -25.0 + 0.125 * i;
    moments.Add(static_cast<S>(x), static_cast<S>(150.0 + 0.25 * x + 0.01 * rng.Gaussian()));
  }
  Transform<S> pose;
  pose.rotation = (ExpSO3<double>(Vec3<double>(0.4, -1.1, 2.5)).template cast<S>());
  pose.translation = Vec3<S>(S(812.5), S(-130.25), S(1204.0));
  const Result<Capture<S>> c = Capture<S>::Make(pose, moments, 3);
  PASSERT_TRUE(c.ok());
  PEXPECT_LT(static_cast<double>((c->rotation() - pose.rotation).cwiseAbs().maxCoeff()), tolerance);
  PEXPECT_TRUE(c->translation() == pose.translation);
  PEXPECT_EQ(c->count(), 400u);
  PEXPECT_EQ(c->station(), 3u);
  const Result<LineEstimate<S>> direct = FitLine(moments);
  const Result<LineEstimate<S>> stored = FitLine(c->moments());
  PASSERT_TRUE(direct.ok() && stored.ok());
  PEXPECT_LT(static_cast<double>((c->line().normal - direct->line.normal).cwiseAbs().maxCoeff()), tolerance);
  PEXPECT_LT(std::abs(static_cast<double>(c->line().offset - direct->line.offset)), 150 * tolerance);
  PEXPECT_LT(static_cast<double>((stored->line.normal - direct->line.normal).cwiseAbs().maxCoeff()), tolerance);
  PEXPECT_NEAR(static_cast<double>(stored->residual_variance), static_cast<double>(direct->residual_variance),
               1e-3 * static_cast<double>(direct->residual_variance));
  // No rotation: scaled, a reflection, sheared; and moments without a line.
  Transform<S> scaled = pose;
  scaled.rotation *= S(1.01);
  PEXPECT_EQ(Capture<S>::Make(scaled, moments, 0).status(), Status::kBadInput);
  Transform<S> reflected = pose;
  reflected.rotation.col(2) = -reflected.rotation.col(2);
  PEXPECT_EQ(Capture<S>::Make(reflected, moments, 0).status(), Status::kBadInput);
  Transform<S> sheared = pose;
  sheared.rotation(0, 1) += S(0.01);
  PEXPECT_EQ(Capture<S>::Make(sheared, moments, 0).status(), Status::kBadInput);
  Moments<S> one;
  one.Add(S(1), S(150));
  PEXPECT_EQ(Capture<S>::Make(pose, one, 0).status(), Status::kTooFewPoints);
  g_engine_d.Reset();
  LineFit<double> fit;
  fit.moments.Add(0, 150);
  fit.moments.Add(1, 151);
  Transform<double> mirror;
  mirror.rotation(2, 2) = -1.0;
  PEXPECT_EQ(g_engine_d.AddCapture(0, mirror, fit), Status::kBadInput);
  PEXPECT_EQ(g_engine_d.capture_count(), 0u);
}
PTEST(Engine, CaptureStorageFloat) { CheckCaptureStorage<float>(2e-6); }
PTEST(Engine, CaptureStorageDouble) { CheckCaptureStorage<double>(1e-14); }

}  // namespace
}  // namespace planecal

namespace planecal {
namespace {

// Feeds the seed protocol (200-point profiles) and returns the engine ready
// to solve.
Status FeedSeed(std::size_t stations, std::uint64_t seed) {
  sim::Rng rng(seed);
  const Status made = sim::MakeSeedProtocolScene(rng, stations, &g_scene);
  if (made != Status::kOk) return made;
  SensorNoise noise;
  noise.points = 200;
  return Feed<double>(g_scene, noise, 1, seed + 100, &g_engine_d);
}

PTEST(EngineHonest, IterationCapIsNotConverged) {
  PASSERT_TRUE(FeedSeed(3, 21) == Status::kOk);
  EngineConfig<double> config;
  config.max_iterations = 1;
  Engine<double>* engine = &g_engine_d;
  engine->set_config(config);
  Calibration<double> cal;
  PEXPECT_EQ(engine->Solve(&cal), Status::kNotConverged);
  PEXPECT_FALSE(cal.converged);
  engine->set_config(EngineConfig<double>());
  PEXPECT_EQ(engine->Solve(&cal), Status::kOk);
  PEXPECT_TRUE(cal.converged);
  PEXPECT_LT(cal.iterations, config.max_iterations + 49);
}

PTEST(EngineHonest, FewUnrelatedPosesNeverOkWithZeroSigma) {
  // 3 plates x 3 unrelated poses: 9 captures for 15 parameters.
  for (std::uint64_t seed = 0; seed < 4; ++seed) {
    sim::Rng rng(300 + seed);
    PASSERT_TRUE(sim::MakeRichOrientationScene(rng, 3, &g_scene, 3) == Status::kOk);
    SensorNoise noise;
    noise.points = 200;
    if (Feed<double>(g_scene, noise, 1, 400 + seed, &g_engine_d) != Status::kOk) continue;
    Calibration<double> cal;
    if (g_engine_d.Solve(&cal) != Status::kOk) continue;
    for (int i = 0; i < 3; ++i) {
      PEXPECT_GT(cal.rotation_sigma(i), 0.0);
      PEXPECT_GT(cal.translation_sigma(i), 0.0);
    }
  }
}

PTEST(EngineHonest, StrayCaptureAtItsOwnStationIsLeftOut) {
  PASSERT_TRUE(FeedSeed(7, 22) == Status::kOk);
  // One more capture, a copy of the first, at a station of its own.
  const Capture<double> first = g_engine_d.capture(0);
  LineFit<double> fit;
  fit.moments = first.moments();
  PASSERT_TRUE(g_engine_d.AddCapture(99, first.base_T_flange(), fit) == Status::kOk);
  const std::size_t stations = g_engine_d.station_count();
  Calibration<double> cal;
  PEXPECT_EQ(g_engine_d.Solve(&cal), Status::kOk);
  PEXPECT_EQ(cal.unused_station_count, 1u);
  PEXPECT_EQ(cal.unused_station_ids[0], 99u);
  PEXPECT_EQ(cal.station_count, stations - 1);
  PEXPECT_LT(TranslationErrorMm(cal.flange_T_sensor, g_scene.flange_T_sensor), 0.1);
  // The engine is as it was: the stray capture last, at its station.
  PEXPECT_EQ(g_engine_d.station_count(), stations);
  PEXPECT_EQ(g_engine_d.station_id(g_engine_d.capture(g_engine_d.capture_count() - 1).station()), 99u);
  PEXPECT_EQ(g_engine_d.capture(0).translation().x(), first.translation().x());
  // The left-out capture's weight is 0 and in its own place (the last).
  static double weights[kMaxCaptures];
  const std::size_t n = g_engine_d.capture_count();
  PEXPECT_EQ(g_engine_d.Solve(&cal, Span<double>(weights, n)), Status::kOk);
  PEXPECT_EQ(weights[n - 1], 0.0);
  PEXPECT_GT(weights[0], 0.0);
}

PTEST(EngineHonest, CapacityRefusalRegistersNoStation) {
  PASSERT_TRUE(FeedSeed(1, 23) == Status::kOk);
  const Capture<double> first = g_engine_d.capture(0);
  LineFit<double> fit;
  fit.moments = first.moments();
  while (g_engine_d.capture_count() < kMaxCaptures) {
    PASSERT_TRUE(g_engine_d.AddCapture(0, first.base_T_flange(), fit) == Status::kOk);
  }
  const std::size_t stations = g_engine_d.station_count();
  PEXPECT_EQ(g_engine_d.AddCapture(1234, first.base_T_flange(), fit), Status::kCapacityExceeded);
  PEXPECT_EQ(g_engine_d.station_count(), stations);
}

// Some captures of a one-plate session see a surface 30 mm behind the plate:
// far beyond the noise, so not ok (and the worst station is named).
PTEST(EngineHonest, CapturesOfAnotherSurfaceAreInconsistent) {
  sim::Rng rng(31);
  PASSERT_TRUE(sim::MakeFixedPlateScene(rng, 6, &g_scene) == Status::kOk);
  g_scene.planes[1] = g_scene.planes[0];
  g_scene.planes[1].offset += 30.0;
  g_scene.station_count = 2;
  SensorNoise noise;
  noise.points = 200;
  sim::Rng feed(32);
  g_engine_d.Reset();
  std::size_t added = 0;
  for (std::size_t j = 0; j < g_scene.capture_count; ++j) {
    sim::SceneCapture c = g_scene.captures[j];
    if (j % 3 == 1) c.station = 1;  // simulated on the far surface, recorded as the plate
    Span<ProfilePoint<double>> buffer(Buffer<double>(), noise.points);
    if (sim::SimulateProfile<double>(g_scene, c, noise, feed, buffer) != Status::kOk) continue;
    CaptureLine<double> line;
    if (line.AddProfile(buffer) != Status::kOk) continue;
    PASSERT_TRUE(g_engine_d.AddCapture(0, c.base_T_flange, line.fit()) == Status::kOk);
    ++added;
  }
  PASSERT_TRUE(added > 12);
  Calibration<double> cal;
  const Status st = g_engine_d.Solve(&cal);
  PEXPECT_NE(st, Status::kOk);
  if (st == Status::kInconsistentData) {
    PEXPECT_EQ(cal.worst_station_id, 0u);
    PEXPECT_GT(cal.worst_capture_count, 0u);
  }
}

// A capture whose pose is 20 mm off does not drag the result: the robust
// weights set it aside (the estimate stays within its sigma of the truth).
PTEST(EngineHonest, CaptureTwentyMillimetresOffIsDownWeighted) {
  sim::Rng rng(41);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 7, &g_scene) == Status::kOk);
  SensorNoise noise;
  noise.points = 200;
  sim::Rng feed(42);
  g_engine_d.Reset();
  for (std::size_t j = 0; j < g_scene.capture_count; ++j) {
    Span<ProfilePoint<double>> buffer(Buffer<double>(), noise.points);
    PASSERT_TRUE(sim::SimulateProfile<double>(g_scene, g_scene.captures[j], noise, feed, buffer) == Status::kOk);
    CaptureLine<double> line;
    PASSERT_TRUE(line.AddProfile(buffer) == Status::kOk);
    Transform<double> pose = g_scene.captures[j].base_T_flange;
    if (j == 13) pose.translation += Vec3<double>(0.0, 0.0, 20.0);
    PASSERT_TRUE(g_engine_d.AddCapture(g_scene.captures[j].station, pose, line.fit()) == Status::kOk);
  }
  EngineConfig<double> config;
  config.consistency_sigmas = 0.0;  // the test is of the weights, not of the verdict
  g_engine_d.set_config(config);
  Calibration<double> cal;
  static double weights[kMaxCaptures];
  const std::size_t n = g_engine_d.capture_count();
  // Storage for fewer weights than captures is refused before any solve.
  PEXPECT_EQ(g_engine_d.Solve(&cal, Span<double>(weights, n - 1)), Status::kBadInput);
  const Status st = g_engine_d.Solve(&cal, Span<double>(weights, n));
  g_engine_d.set_config(EngineConfig<double>());
  PASSERT_TRUE(st == Status::kOk);
  const Vec3<double> e_t = cal.flange_T_sensor.translation - g_scene.flange_T_sensor.translation;
  for (int i = 0; i < 3; ++i) PEXPECT_LT(std::abs(e_t(i)), 5.0 * cal.translation_sigma(i) + 1e-3);
  // The weights say which capture was set aside: capture 13 far below 1,
  // nearly every other one at 1.
  PEXPECT_LT(weights[13], 0.1);
  std::size_t full = 0;
  for (std::size_t j = 0; j < n; ++j) full += (j != 13 && weights[j] > 0.99) ? 1 : 0;
  PEXPECT_GT(full, n * 9 / 10);
}

// One plate, three wrist orientations 6-9 degrees apart (tilted about two
// axes), each moved only along one line parallel to the plate: the wrist
// did rotate about two axes; what is missing is a move off the plate's plane
// (or another orientation, or a second plate). The refusal must name a
// direction the translations never took, not ask for more wrist rotation.
PTEST(EngineHonest, TranslationsAlongOneLineNameTheMissingMove) {
  g_scene = sim::Scene();
  g_scene.flange_T_sensor = sim::SeedHandEye();
  g_scene.station_count = 1;
  g_scene.planes[0].normal = Vec3<double>(0, 0, 1);
  g_scene.planes[0].offset = 0.0;
  Mat3<double> down;  // sensor x along base x, range axis down
  down << 1, 0, 0, 0, -1, 0, 0, 0, -1;
  const double deg = 1.0 / kRadToDeg;
  const Vec3<double> tilts[3] = {{0, 0, 0}, {6 * deg, 0, 0}, {3 * deg, 8 * deg, 0}};
  for (const Vec3<double>& tilt : tilts) {
    Transform<double> sensor;
    sensor.rotation = ExpSO3<double>(tilt) * down;
    for (int k = 0; k < 4; ++k) {
      const Vec3<double> seen(0.0, -15.0 + 10.0 * k, 0.0);  // moves along base y only
      sensor.translation = seen - 150.0 * sensor.rotation.col(2);
      sim::SceneCapture& c = g_scene.captures[g_scene.capture_count++];
      c.station = 0;
      c.base_T_flange = sensor * g_scene.flange_T_sensor.Inverse();
    }
  }
  Calibration<double> cal;
  const Status st = FeedAndSolve(g_scene, 51, &cal);
  PEXPECT_TRUE(st == Status::kDegenerateTranslations);
  // The undetermined direction is one the translations never took: it has
  // no component along the line they moved on (base y).
  PEXPECT_GT(cal.undetermined_axis.norm(), 0.5);
  PEXPECT_LT(std::abs(cal.undetermined_axis.y()), 1e-6);
}


// Plates tilted about one axis seen from one wrist orientation: the plate
// normals seen from the flange span a plane, and alone they are
// kDegenerateOrientations; three captures at other orientations decide the
// rotation the groups leave open (ClosedFormInPlane) and fix the
// translation, float and double.
template <typename S>
void OneOrientationOverPlatesTiltedAboutOneAxis(Engine<S>* engine, std::uint64_t seed) {
  g_scene = sim::Scene();
  g_scene.flange_T_sensor = sim::SeedHandEye();
  g_scene.station_count = 3;
  const double deg = 1.0 / kRadToDeg;
  for (int k = 0; k < 3; ++k) {
    const double t = 15.0 * k * deg;
    g_scene.planes[k].normal = Vec3<double>(std::sin(t), 0.0, std::cos(t));
    g_scene.planes[k].offset = -g_scene.planes[k].normal.dot(Vec3<double>(500.0, -200.0 + 200.0 * k, 0.0));
  }
  Mat3<double> down;  // sensor x along base x, view axis down
  down << 1, 0, 0, 0, -1, 0, 0, 0, -1;
  auto add = [&](int k, const Vec3<double>& offset, double range, const Mat3<double>& r) {
    Transform<double> sensor;
    sensor.rotation = r;
    sensor.translation = Vec3<double>(500.0, -200.0 + 200.0 * k, 0.0) + offset - range * r.col(2);
    sim::SceneCapture& c = g_scene.captures[g_scene.capture_count++];
    c.station = static_cast<std::uint32_t>(k);
    c.base_T_flange = sensor * g_scene.flange_T_sensor.Inverse();
  };
  const Vec3<double> offsets[5] = {{0, 0, 0}, {20, 0, 0}, {0, 20, 0}, {0, 0, 0}, {-15, -10, 0}};
  const double ranges[5] = {150, 150, 150, 170, 140};
  for (int k = 0; k < 3; ++k) {
    for (int m = 0; m < 5; ++m) add(k, offsets[m], ranges[m], down);
  }
  SensorNoise noise;
  noise.points = 400;
  Calibration<S> cal;
  PASSERT_TRUE(Feed<S>(g_scene, noise, 1, seed, engine) == Status::kOk);
  PEXPECT_EQ(engine->Solve(&cal), Status::kDegenerateOrientations);
  add(0, Vec3<double>(0, 0, 0), 150, ExpSO3<double>(Vec3<double>(0.2, 0.1, 0.0)) * down);
  add(1, Vec3<double>(-5, 0, 0), 160, ExpSO3<double>(Vec3<double>(0.0, -0.2, 0.4)) * down);
  add(2, Vec3<double>(5, 5, 0), 150, ExpSO3<double>(Vec3<double>(-0.1, 0.25, 0.3)) * down);
  PASSERT_TRUE(Feed<S>(g_scene, noise, 1, seed, engine) == Status::kOk);
  PEXPECT_EQ(engine->ClosedForm(&cal), Status::kOk);
  PEXPECT_LT(RotationErrorDeg(cal.closed_form, g_scene.flange_T_sensor), 2.0);
  PEXPECT_EQ(engine->Solve(&cal), Status::kOk);
  // Within four of its reported sigmas (a weak but sound geometry).
  PEXPECT_LT(RotationErrorDeg(cal.flange_T_sensor, g_scene.flange_T_sensor),
             4.0 * kRadToDeg * static_cast<double>(cal.rotation_sigma.norm()));
  PEXPECT_LT(TranslationErrorMm(cal.flange_T_sensor, g_scene.flange_T_sensor),
             4.0 * static_cast<double>(cal.translation_sigma.norm()));
}

PTEST(Engine, OneOrientationOverTiltedPlatesDecidedByThreeMoreDouble) {
  OneOrientationOverPlatesTiltedAboutOneAxis<double>(&g_engine_d, 61);
}
PTEST(Engine, OneOrientationOverTiltedPlatesDecidedByThreeMoreFloat) {
  OneOrientationOverPlatesTiltedAboutOneAxis<float>(&g_engine_f, 62);
}

// The prediction (Engine::Predict) ----------------------------------------

// The nominal a firmware would hold: the truth turned by about a degree and
// moved by 3 mm (a CAD mount).
Transform<double> OffNominal(const Transform<double>& truth) {
  Transform<double> t = truth;
  t.rotation = truth.rotation * ExpSO3<double>(Vec3<double>(0.012, -0.010, 0.008));
  t.translation += Vec3<double>(2.0, -1.5, 1.7);
  return t;
}

template <typename S>
Transform<S> CastTransform(const Transform<double>& t) {
  Transform<S> out;
  out.rotation = t.rotation.cast<S>();
  out.translation = t.translation.cast<S>();
  return out;
}

// Once the solve is ok, the prediction at its result gives the sigma the
// solve reports to 2 %, and at a nominal 1 degree / 3 mm off to 8 %
// (measured 5.4 %: the information depends on the state) (pose noise given as 0: the solve's
// covariance is the model's, times its goodness of fit where that exceeds
// one, which the prediction does not know).
// With robot pose noise given (0.02 mm / 0.002 degrees), both carry it.
template <typename S>
void PredictionMatchesTheSolve(Engine<S>* engine, std::uint64_t seed, bool pose_noise) {
  sim::Rng rng(seed);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 7, &g_scene) == Status::kOk);
  EngineConfig<S> config;
  config.pose_noise = PoseNoise::kGiven;
  if (pose_noise) {
    config.pose_sigma_translation = S(0.02);
    config.pose_sigma_rotation = S(0.002 / kRadToDeg);
  }
  engine->set_config(config);
  SensorNoise noise;
  noise.points = 400;
  PASSERT_TRUE(Feed<S>(g_scene, noise, 1, seed + 1, engine) == Status::kOk);
  Calibration<S> cal;
  PASSERT_TRUE(engine->Solve(&cal) == Status::kOk);
  const S unit = std::sqrt(std::max(cal.consistency, S(1)));
  Prediction<S> at_result, at_nominal;
  PASSERT_TRUE(engine->Predict(cal.flange_T_sensor, &at_result) == Status::kOk);
  PASSERT_TRUE(engine->Predict(CastTransform<S>(OffNominal(g_scene.flange_T_sensor)), &at_nominal) == Status::kOk);
  PEXPECT_EQ(at_result.undetermined, 0u);
  PEXPECT_EQ(at_result.captures, g_scene.capture_count);
  PEXPECT_EQ(at_result.stations, 7u);
  for (int i = 0; i < 3; ++i) {
    PEXPECT_NEAR(static_cast<double>(at_result.rotation_sigma(i) * unit / cal.rotation_sigma(i)), 1.0, 0.02);
    PEXPECT_NEAR(static_cast<double>(at_result.translation_sigma(i) * unit / cal.translation_sigma(i)), 1.0, 0.02);
    PEXPECT_NEAR(static_cast<double>(at_nominal.rotation_sigma(i) * unit / cal.rotation_sigma(i)), 1.0, 0.08);
    PEXPECT_NEAR(static_cast<double>(at_nominal.translation_sigma(i) * unit / cal.translation_sigma(i)), 1.0, 0.08);
  }
  PEXPECT_NEAR(static_cast<double>(at_result.weakest_translation_sigma * unit / cal.weakest_translation_sigma), 1.0,
               0.02);
  PEXPECT_GT(std::abs(static_cast<double>(at_result.weakest_translation_axis.dot(cal.weakest_translation_axis))),
             0.95);
  engine->set_config(EngineConfig<S>());
}

PTEST(EnginePredict, MatchesTheSolveDouble) { PredictionMatchesTheSolve<double>(&g_engine_d, 31, false); }
PTEST(EnginePredict, MatchesTheSolveFloat) { PredictionMatchesTheSolve<float>(&g_engine_f, 32, false); }
PTEST(EnginePredict, MatchesTheSolveWithPoseNoiseDouble) { PredictionMatchesTheSolve<double>(&g_engine_d, 35, true); }
PTEST(EnginePredict, MatchesTheSolveWithPoseNoiseFloat) { PredictionMatchesTheSolve<float>(&g_engine_f, 36, true); }

template <typename S>
Capture<S> g_held[kMaxCaptures];
std::uint32_t g_held_station[kMaxCaptures];

// Capture by capture through the seed protocol: every direction is
// undetermined at first, then all are; from there the weakest sigma only
// shrinks (information adds up), and the extra capture counts as if held.
template <typename S>
void PredictionCaptureByCapture(Engine<S>* engine, std::uint64_t seed) {
  sim::Rng rng(seed);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 3, &g_scene) == Status::kOk);
  SensorNoise noise;
  noise.points = 400;
  // The noisy captures, kept, then fed again one at a time.
  PASSERT_TRUE(Feed<S>(g_scene, noise, 1, seed + 1, engine) == Status::kOk);
  const std::size_t count = engine->capture_count();
  for (std::size_t j = 0; j < count; ++j) {
    g_held<S>[j] = engine->capture(j);
    g_held_station[j] = engine->station_id(engine->capture(j).station());
  }
  const Transform<S> nominal = CastTransform<S>(OffNominal(g_scene.flange_T_sensor));
  engine->Reset();
  Prediction<S> p;
  PASSERT_TRUE(engine->Predict(nominal, &p) == Status::kOk);
  PEXPECT_EQ(p.undetermined, 6u);
  PEXPECT_TRUE(std::isinf(p.weakest_translation_sigma));
  double last = std::numeric_limits<double>::infinity();
  std::size_t first_determined = 0;
  for (std::size_t j = 0; j < count; ++j) {
    const Capture<S>& c = g_held<S>[j];
    LineFit<S> fit;
    fit.moments = c.moments();
    // As the next capture's extra, then held.
    ExtraCapture<S> extra;
    extra.station_id = g_held_station[j];
    extra.base_T_flange = c.base_T_flange();
    extra.moments = c.moments();
    Prediction<S> with_extra;
    PASSERT_TRUE(engine->Predict(nominal, &with_extra, &extra) == Status::kOk);
    PASSERT_TRUE(engine->AddCapture(extra.station_id, c.base_T_flange(), fit) == Status::kOk);
    PASSERT_TRUE(engine->Predict(nominal, &p) == Status::kOk);
    if (j + 1 < 3) {
      PEXPECT_EQ(p.captures, 0u);  // no station has its three captures yet
    }
    if (with_extra.stations == p.stations) {  // a new station's first capture is no extra
      PEXPECT_EQ(with_extra.captures, p.captures);
      PEXPECT_EQ(with_extra.undetermined, p.undetermined);
      if (p.undetermined == 0) {
        PEXPECT_NEAR(static_cast<double>(with_extra.weakest_translation_sigma / p.weakest_translation_sigma), 1.0,
                     1e-3);
      }
    }
    if (p.undetermined > 0) {
      PEXPECT_TRUE(std::isinf(std::max(p.weakest_rotation_sigma, p.weakest_translation_sigma)));
      PEXPECT_EQ(first_determined, 0u);  // once determined, it stays so
      continue;
    }
    if (first_determined == 0) first_determined = j + 1;
    const double weakest = static_cast<double>(p.weakest_translation_sigma);
    // The plates are refitted with every capture: a step may lose a little.
    PEXPECT_LT(weakest, last * 1.01);
    last = std::min(last, weakest);
  }
  PEXPECT_GT(first_determined, 6u);
  PEXPECT_EQ(p.captures, count);
  PEXPECT_EQ(p.stations, 3u);
  PEXPECT_LT(last, 0.05);
}

PTEST(EnginePredict, CaptureByCaptureDouble) { PredictionCaptureByCapture<double>(&g_engine_d, 33); }
PTEST(EnginePredict, CaptureByCaptureFloat) { PredictionCaptureByCapture<float>(&g_engine_f, 34); }

// Without a wrist rotation the translation is undetermined: the prediction
// says so (infinite translation sigma, finite rotation sigma), as the solve
// refuses it.
PTEST(EnginePredict, NoWristRotationLeavesTheTranslationUndetermined) {
  PASSERT_TRUE(MakeNoWristRotationScene() == Status::kOk);
  Calibration<double> cal;
  PEXPECT_EQ(FeedAndSolve(g_scene, 16, &cal), Status::kDegenerateRotations);
  Prediction<double> p;
  PASSERT_TRUE(g_engine_d.Predict(OffNominal(g_scene.flange_T_sensor), &p) == Status::kOk);
  PEXPECT_EQ(p.undetermined, 3u);
  PEXPECT_TRUE(std::isinf(p.weakest_translation_sigma));
  for (int i = 0; i < 3; ++i) {
    PEXPECT_TRUE(std::isinf(p.translation_sigma(i)));
    PEXPECT_TRUE(std::isfinite(p.rotation_sigma(i)));
  }
  PEXPECT_LT(p.weakest_direction.head<3>().norm(), 1e-3);  // a pure translation
  // The same in float.
  Prediction<float> pf;
  PASSERT_TRUE(Feed<float>(g_scene, SensorNoise(), 1, 17, &g_engine_f) == Status::kOk);
  PASSERT_TRUE(g_engine_f.Predict(CastTransform<float>(OffNominal(g_scene.flange_T_sensor)), &pf) == Status::kOk);
  PEXPECT_EQ(pf.undetermined, 3u);
  PEXPECT_TRUE(std::isfinite(pf.weakest_rotation_sigma));
}

PTEST(EnginePredict, BadInput) {
  Prediction<double> p;
  Transform<double> bad = sim::SeedHandEye();
  bad.rotation *= 2.0;
  PEXPECT_EQ(g_engine_d.Predict(bad, &p), Status::kBadInput);
  bad = sim::SeedHandEye();
  bad.translation.x() = std::numeric_limits<double>::quiet_NaN();
  PEXPECT_EQ(g_engine_d.Predict(bad, &p), Status::kBadInput);
  ExtraCapture<double> extra;  // moments without a line
  PEXPECT_EQ(g_engine_d.Predict(sim::SeedHandEye(), &p, &extra), Status::kBadInput);
}

// The float engine against the double one on the same scene, feed and
// seed: both ok (the float iterations converge where the double ones do),
// every sigma within `tolerance` and the solution within `shift` of the
// double's weakest sigma. The float solve's rounding moves where the
// pose-noise estimate and the capture weights settle, and the solution
// along a weak direction: measured on these scenes, up to 2.0 % and 0.18
// sigma in the host's release and sanitizer builds (-O3 and -Og, other
// float code), the near-degenerate wrist within 2.0 % and 0.05 sigma;
// tests/host/engine_crlb_test.cc has the study over seeds. The errors this
// is for: float iterations at the cap, a float covariance 1.5 to 4 times
// off, and float iterations whose normal equations lose the weak
// direction (the near-degenerate wrist 5.8 % and 0.35 sigma off in the
// release build, 25 % and 1.1 sigma in the sanitizer build, before the
// iterations' square-root form). The scenes are the solve's hard cases: one plate (most of
// the hand eye's information cancels against the plate's), the
// line-direction initialiser's rich orientations, a near-degenerate wrist
// (its weakest direction many times the others), each pose-weighted (the
// default) and point-weighted with its empirical sandwich.
void FloatSigmaMatchesDouble(const Scene& scene, std::uint64_t seed, PoseNoise mode, double tolerance = 0.03,
                             double shift = 0.25) {
  EngineConfig<double> config_d;
  EngineConfig<float> config_f;
  config_d.pose_noise = mode;
  config_f.pose_noise = mode;
  config_d.max_rotation_sigma = 0.0;  // the sigmas themselves, however weak
  config_d.max_translation_sigma = 0.0;
  config_f.max_rotation_sigma = 0.0F;
  config_f.max_translation_sigma = 0.0F;
  g_engine_d.set_config(config_d);
  g_engine_f.set_config(config_f);
  SensorNoise noise;
  noise.points = 200;
  PASSERT_TRUE(Feed<double>(scene, noise, 1, seed, &g_engine_d) == Status::kOk);
  PASSERT_TRUE(Feed<float>(scene, noise, 1, seed, &g_engine_f) == Status::kOk);
  Calibration<double> cal_d;
  Calibration<float> cal_f;
  PEXPECT_TRUE(g_engine_d.Solve(&cal_d) == Status::kOk);
  PEXPECT_TRUE(g_engine_f.Solve(&cal_f) == Status::kOk);
  for (int i = 0; i < 3; ++i) {
    PEXPECT_NEAR(static_cast<double>(cal_f.rotation_sigma(i)) / cal_d.rotation_sigma(i), 1.0, tolerance);
    PEXPECT_NEAR(static_cast<double>(cal_f.translation_sigma(i)) / cal_d.translation_sigma(i), 1.0, tolerance);
  }
  PEXPECT_NEAR(static_cast<double>(cal_f.weakest_rotation_sigma) / cal_d.weakest_rotation_sigma, 1.0, tolerance);
  PEXPECT_NEAR(static_cast<double>(cal_f.weakest_translation_sigma) / cal_d.weakest_translation_sigma, 1.0, tolerance);
  PEXPECT_NEAR(static_cast<double>(cal_f.weakest_direction_eigenvalue) / cal_d.weakest_direction_eigenvalue, 1.0,
               2.0 * tolerance);
  PEXPECT_LT(RotationErrorDeg(cal_f.flange_T_sensor, cal_d.flange_T_sensor),
             shift * kRadToDeg * cal_d.weakest_rotation_sigma);
  PEXPECT_LT(TranslationErrorMm(cal_f.flange_T_sensor, cal_d.flange_T_sensor), shift * cal_d.weakest_translation_sigma);
  g_engine_d.set_config(EngineConfig<double>());
  g_engine_f.set_config(EngineConfig<float>());
}

PTEST(Engine, FloatSigmaMatchesDoubleSeedProtocol) {
  sim::Rng rng(41);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 7, &g_scene) == Status::kOk);
  FloatSigmaMatchesDouble(g_scene, 42, PoseNoise::kEstimate);
  FloatSigmaMatchesDouble(g_scene, 43, PoseNoise::kIgnore);
}

PTEST(Engine, FloatSigmaMatchesDoubleOnePlate) {
  sim::Rng rng(44);
  PASSERT_TRUE(sim::MakeFixedPlateScene(rng, 6, &g_scene) == Status::kOk);
  FloatSigmaMatchesDouble(g_scene, 45, PoseNoise::kEstimate);
  FloatSigmaMatchesDouble(g_scene, 46, PoseNoise::kIgnore);
}

PTEST(Engine, FloatSigmaMatchesDoubleRichOrientations) {
  sim::Rng rng(47);
  PASSERT_TRUE(sim::MakeRichOrientationScene(rng, 24, &g_scene, 3) == Status::kOk);
  FloatSigmaMatchesDouble(g_scene, 48, PoseNoise::kEstimate);
  FloatSigmaMatchesDouble(g_scene, 49, PoseNoise::kIgnore);
}

PTEST(Engine, FloatSigmaMatchesDoubleNearlyDegenerate) {
  sim::Rng rng(50);
  PASSERT_TRUE(sim::MakeViewAxisTurnScene(rng, 3, 0.5 / kRadToDeg, &g_scene) == Status::kOk);
  FloatSigmaMatchesDouble(g_scene, 51, PoseNoise::kEstimate);
  FloatSigmaMatchesDouble(g_scene, 52, PoseNoise::kIgnore);
}

}  // namespace
}  // namespace planecal
