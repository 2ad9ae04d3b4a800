// Monte Carlo over seeds of the seed protocol: the refined estimate beats the
// closed form, and its reported sigma is honest (error / sigma RMS near 1).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "planecal/engine.h"
#include "planecal_sim/scene.h"

namespace planecal {
namespace {

constexpr double kRadToDeg = 57.29577951308232;

sim::Scene g_scene;
Engine<double> g_engine;
ProfilePoint<double> g_buf[400];

TEST(EngineMonteCarlo, RefinedBeatsClosedFormAndSigmaIsHonest) {
  constexpr int kSeeds = 48;
  double sq_ref[6] = {}, sq_cf[6] = {}, sq_z[6] = {};
  for (int seed = 0; seed < kSeeds; ++seed) {
    sim::Rng scene_rng(100 + static_cast<std::uint64_t>(seed));
    ASSERT_EQ(sim::MakeSeedProtocolScene(scene_rng, 7, &g_scene), Status::kOk);
    sim::SensorNoise noise;
    noise.points = 400;
    sim::Rng rng(900 + static_cast<std::uint64_t>(seed));
    ASSERT_EQ(sim::FeedScene<double>(g_scene, noise, 3, rng, Span<ProfilePoint<double>>(g_buf, noise.points), &g_engine),
              Status::kOk);
    Calibration<double> cal;
    ASSERT_EQ(g_engine.Solve(&cal), Status::kOk);
    const Transform<double>& truth = g_scene.flange_T_sensor;
    // Rotation error as a small rotation about the flange axes.
    const Vec3<double> e_rot = truth.rotation * LogSO3<double>(truth.rotation.transpose() * cal.flange_T_sensor.rotation);
    const Vec3<double> e_rot_cf = truth.rotation * LogSO3<double>(truth.rotation.transpose() * cal.closed_form.rotation);
    const Vec3<double> e_t = cal.flange_T_sensor.translation - truth.translation;
    const Vec3<double> e_t_cf = cal.closed_form.translation - truth.translation;
    for (int i = 0; i < 3; ++i) {
      sq_ref[i] += e_rot(i) * e_rot(i);
      sq_cf[i] += e_rot_cf(i) * e_rot_cf(i);
      sq_z[i] += std::pow(e_rot(i) / cal.rotation_sigma(i), 2);
      sq_ref[3 + i] += e_t(i) * e_t(i);
      sq_cf[3 + i] += e_t_cf(i) * e_t_cf(i);
      sq_z[3 + i] += std::pow(e_t(i) / cal.translation_sigma(i), 2);
    }
  }
  double ref_rot = 0, cf_rot = 0, ref_t = 0, cf_t = 0;
  for (int i = 0; i < 3; ++i) {
    ref_rot += sq_ref[i];
    cf_rot += sq_cf[i];
    ref_t += sq_ref[3 + i];
    cf_t += sq_cf[3 + i];
  }
  std::printf("RMS error over %d seeds: refined %.5f deg / %.5f mm, closed form %.5f deg / %.5f mm\n", kSeeds,
              kRadToDeg * std::sqrt(ref_rot / kSeeds), std::sqrt(ref_t / kSeeds), kRadToDeg * std::sqrt(cf_rot / kSeeds),
              std::sqrt(cf_t / kSeeds));
  std::printf("error/sigma RMS per axis: rot %.2f %.2f %.2f, trans %.2f %.2f %.2f\n", std::sqrt(sq_z[0] / kSeeds),
              std::sqrt(sq_z[1] / kSeeds), std::sqrt(sq_z[2] / kSeeds), std::sqrt(sq_z[3] / kSeeds),
              std::sqrt(sq_z[4] / kSeeds), std::sqrt(sq_z[5] / kSeeds));
  EXPECT_LT(ref_rot, cf_rot);
  EXPECT_LT(ref_t, cf_t);
  for (int i = 0; i < 6; ++i) {
    const double z = std::sqrt(sq_z[i] / kSeeds);
    EXPECT_GT(z, 0.7) << "axis " << i;
    EXPECT_LT(z, 1.5) << "axis " << i;
  }
}

}  // namespace
}  // namespace planecal
