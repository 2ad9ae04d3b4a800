// The refinement from per-capture moments reaches the optimum of the
// point-level problem: a batch Gauss-Newton over every raw point (dynamic
// Eigen, host only) started from the engine's answer does not move it.
#undef EIGEN_NO_MALLOC  // a host test: the batch problem is dynamic-size
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <vector>

#include "planecal/engine.h"
#include "planecal_sim/scene.h"
#include "tangents.h"

namespace planecal {
namespace {

struct BatchCapture {
  Transform<double> pose;
  std::size_t station;
  std::vector<ProfilePoint<double>> points;
};


// Residuals b0 x + z + b2 of every point (the engine's z-residual) at the
// state (he, planes) perturbed by dp.
Eigen::VectorXd Residuals(const std::vector<BatchCapture>& caps, const Transform<double>& he,
                          const std::vector<Plane<double>>& planes, const Eigen::VectorXd& dp, std::size_t total) {
  Transform<double> x = he;
  x.rotation = he.rotation * ExpSO3<double>(Vec3<double>(dp.head<3>()));
  x.translation = he.translation + dp.segment<3>(3);
  Eigen::VectorXd r(static_cast<Eigen::Index>(total));
  Eigen::Index k = 0;
  for (const BatchCapture& c : caps) {
    const Plane<double>& pl = planes[c.station];
    const int s = static_cast<int>(c.station);
    const Vec3<double> n = (pl.normal + Tangents(pl.normal) * dp.segment<2>(6 + 3 * s)).normalized();
    const double d = pl.offset + dp(8 + 3 * s);
    const double a0 = n.dot(c.pose.rotation * x.rotation.col(0));
    const double a1 = n.dot(c.pose.rotation * x.rotation.col(2));
    const double a2 = n.dot(c.pose.rotation * x.translation + c.pose.translation) + d;
    for (const ProfilePoint<double>& p : c.points) r(k++) = (a0 * p.x + a2) / a1 + p.z;
  }
  return r;
}

TEST(EngineBatch, MomentRefinementIsThePointLevelOptimum) {
  static sim::Scene scene;
  sim::Rng scene_rng(77);
  ASSERT_EQ(sim::MakeSeedProtocolScene(scene_rng, 3, &scene), Status::kOk);
  sim::SensorNoise noise;
  noise.points = 200;
  sim::Rng rng(78);
  EngineConfig<double> config;
  config.pose_noise = PoseNoise::kIgnore;   // the point-level cost itself
  config.capture_outlier_scale = 1e30;      // no robust down-weighting
  static Engine<double> engine(config);
  std::vector<BatchCapture> caps;
  std::size_t total = 0;
  for (std::size_t j = 0; j < scene.capture_count; ++j) {
    BatchCapture c;
    c.pose = scene.captures[j].base_T_flange;
    c.station = scene.captures[j].station;
    Moments<double> m;
    for (int profile = 0; profile < 2; ++profile) {
      std::vector<ProfilePoint<double>> pts(noise.points);
      ASSERT_EQ(sim::SimulateProfile<double>(scene, scene.captures[j], noise, rng,
                                             Span<ProfilePoint<double>>(pts.data(), pts.size())),
                Status::kOk);
      m.AddPoints(Span<const ProfilePoint<double>>(pts.data(), pts.size()));
      c.points.insert(c.points.end(), pts.begin(), pts.end());
    }
    LineFit<double> fit;
    fit.moments = m;
    const Result<LineEstimate<double>> est = FitLine(m);
    ASSERT_TRUE(est.ok());
    fit.line = est->line;
    ASSERT_EQ(engine.AddCapture(scene.captures[j].station, c.pose, fit), Status::kOk);
    total += c.points.size();
    caps.push_back(std::move(c));
  }
  Calibration<double> cal;
  ASSERT_EQ(engine.Solve(&cal), Status::kOk);

  // Batch Gauss-Newton over every point from the engine's answer.
  Transform<double> he = cal.flange_T_sensor;
  std::vector<Plane<double>> planes(cal.planes, cal.planes + cal.station_count);
  const int p = 6 + 3 * static_cast<int>(cal.station_count);
  for (int iter = 0; iter < 5; ++iter) {
    const Eigen::VectorXd zero = Eigen::VectorXd::Zero(p);
    const Eigen::VectorXd r0 = Residuals(caps, he, planes, zero, total);
    Eigen::MatrixXd jac(r0.size(), p);
    for (int k = 0; k < p; ++k) {
      Eigen::VectorXd dp = zero;
      dp(k) = 1e-6;
      const Eigen::VectorXd plus = Residuals(caps, he, planes, dp, total);
      dp(k) = -1e-6;
      jac.col(k) = (plus - Residuals(caps, he, planes, dp, total)) / 2e-6;
    }
    const Eigen::VectorXd step = -(jac.transpose() * jac).ldlt().solve(jac.transpose() * r0);
    he.rotation = he.rotation * ExpSO3<double>(Vec3<double>(step.head<3>()));
    he.translation += step.segment<3>(3);
    for (std::size_t s = 0; s < planes.size(); ++s) {
      const int o = 6 + 3 * static_cast<int>(s);
      planes[s].normal = (planes[s].normal + Tangents(planes[s].normal) * step.segment<2>(o)).normalized();
      planes[s].offset += step(o + 2);
    }
  }
  // Agreement to 1e-6 relative (the estimate's own error is ~1e-4 of it).
  const double rotation_gap = RotationAngle<double>(he.rotation, cal.flange_T_sensor.rotation);
  const double translation_gap = (he.translation - cal.flange_T_sensor.translation).norm() / he.translation.norm();
  std::printf("batch vs moments: rotation %.3g rad, translation %.3g relative\n", rotation_gap, translation_gap);
  EXPECT_LT(rotation_gap, 1e-6);
  EXPECT_LT(translation_gap, 1e-6);
  for (std::size_t s = 0; s < planes.size(); ++s) {
    EXPECT_LT((planes[s].normal - cal.planes[s].normal).norm(), 1e-6);
    EXPECT_LT(std::abs(planes[s].offset - cal.planes[s].offset) / std::abs(planes[s].offset), 1e-6);
  }
}

}  // namespace
}  // namespace planecal
