// The engine against the Cramer-Rao bound of its own measurement model, by
// Monte Carlo over seeds: (a) the seed's protocol, (b) one fixed plate with
// robot-only motion. The bound is derived here independently of the engine
// (numerical derivatives of the line coefficients), with point noise only
// or with robot pose noise added to each capture's line covariance.
#undef EIGEN_NO_MALLOC  // a host test: the bound uses dynamic-size matrices
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>
#include <vector>

#include "planecal/engine.h"
#include "planecal/plan.h"
#include "planecal_sim/scene.h"
#include "tangents.h"

namespace planecal {
namespace {

constexpr double kRadToDeg = 57.29577951308232;

// Line coefficients a = (n.Rj R e1, n.Rj R e3, n.(Rj t + tj) + d) of a
// capture seen through hand-eye he and plane (n, d), as z-form b = (a0/a1, a2/a1).
Eigen::Vector2d LineB(const Transform<double>& pose, const Transform<double>& he, const Vec3<double>& n, double d) {
  const double a0 = n.dot(pose.rotation * he.rotation.col(0));
  const double a1 = n.dot(pose.rotation * he.rotation.col(2));
  const double a2 = n.dot(pose.rotation * he.translation + pose.translation) + d;
  return Eigen::Vector2d(a0 / a1, a2 / a1);
}


struct Noise {
  double sigma_z, sigma_x, pose_mm, pose_rad;
  double joint_rad = 0.0;  // robot error in joint space (not in the bound: see JointSpace below)
  double background = 0.0;  // fraction of the field of view on a surface 20 mm behind
  double spikes = 0.0;      // fraction of wild points
  double x_min = -25.0, x_max = 25.0;  // field of view, mm
};

// What the engine's lines themselves allow: the best linear estimate from
// them (one Gauss-Newton step from the truth under the bound's noise model,
// which is the efficient estimate to first order), and how far the lines
// are from the truth against that model.
struct LinearEstimate {
  Eigen::Matrix<double, 6, 1> error = Eigen::Matrix<double, 6, 1>::Zero();  // hand-eye error, as the bound's parameters
  double lines_chi2 = 0;  // sum over captures of e^T C^-1 e, 2 a capture when the model holds
  int lines = 0;
};

// The bound on [hand-eye rotation about the flange axes (rad), translation
// (mm)] for the scene's true geometry and the engine's captured point sets;
// with linear, also that estimate.
Eigen::Matrix<double, 6, 6> CramerRao(const sim::Scene& scene, const Engine<double>& engine, const Noise& noise,
                                      LinearEstimate* linear = nullptr) {
  const int stations = static_cast<int>(scene.station_count);
  const int p = 6 + 3 * stations;
  Eigen::MatrixXd fisher = Eigen::MatrixXd::Zero(p, p);
  Eigen::VectorXd gradient = Eigen::VectorXd::Zero(p);
  const Transform<double>& he = scene.flange_T_sensor;
  const double h = 1e-6;
  for (std::size_t j = 0; j < engine.capture_count(); ++j) {
    const Capture<double>& c = engine.capture(j);
    const std::uint32_t sid = engine.station_id(c.station());
    const int s = static_cast<int>(c.station());
    const Transform<double>& pose = scene.captures[j].base_T_flange;
    const Vec3<double>& n = scene.planes[sid].normal;
    const double d = scene.planes[sid].offset;
    auto b_at = [&](const Eigen::VectorXd& dp) {
      Transform<double> x = he;
      x.rotation = he.rotation * ExpSO3<double>(Vec3<double>(dp.head<3>()));
      x.translation = he.translation + dp.segment<3>(3);
      const Vec3<double> nn = (n + Tangents(n) * dp.segment<2>(6 + 3 * s)).normalized();
      return LineB(pose, x, nn, d + dp(8 + 3 * s));
    };
    Eigen::MatrixXd jb(2, p);
    for (int k = 0; k < p; ++k) {
      Eigen::VectorXd dp = Eigen::VectorXd::Zero(p);
      dp(k) = h;
      const Eigen::Vector2d plus = b_at(dp);
      dp(k) = -h;
      jb.col(k) = (plus - b_at(dp)) / (2 * h);
    }
    // Point noise: b-hat is the least-squares z-line of the capture's points.
    const std::size_t count = c.count();
    const Mat2<double> sc = c.moments().Scatter();
    const double mx = c.mean().x();
    Eigen::Matrix2d hth;
    hth << sc(0, 0) + static_cast<double>(count) * mx * mx, static_cast<double>(count) * mx,
        static_cast<double>(count) * mx, static_cast<double>(count);
    const Eigen::Vector2d b = LineB(pose, he, n, d);
    const double var = noise.sigma_z * noise.sigma_z + b(0) * b(0) * noise.sigma_x * noise.sigma_x;
    Eigen::Matrix2d cov = var * hth.inverse();
    if (noise.pose_mm > 0 || noise.pose_rad > 0) {
      Eigen::Matrix<double, 2, 6> jp;
      for (int k = 0; k < 6; ++k) {
        Transform<double> plus = pose, minus = pose;
        Vec3<double> dv = Vec3<double>::Zero();
        dv(k % 3) = h;
        if (k < 3) {
          plus.translation += dv;
          minus.translation -= dv;
        } else {
          plus.rotation = ExpSO3<double>(dv) * pose.rotation;
          minus.rotation = ExpSO3<double>(Vec3<double>(-dv)) * pose.rotation;
        }
        jp.col(k) = (LineB(plus, he, n, d) - LineB(minus, he, n, d)) / (2 * h);
      }
      Eigen::Matrix<double, 6, 1> sigma2;
      sigma2 << Vec3<double>::Constant(noise.pose_mm * noise.pose_mm), Vec3<double>::Constant(noise.pose_rad * noise.pose_rad);
      cov += jp * sigma2.asDiagonal() * jp.transpose();
    }
    const Eigen::Matrix2d info = cov.inverse();
    fisher += jb.transpose() * info * jb;
    if (linear != nullptr) {
      // The capture's line (its TLS fit, as the engine reads it) against the
      // true one at the pose the engine was given.
      Transform<double> reported;
      reported.rotation = c.rotation();
      reported.translation = c.translation();
      const double b0 = -c.axis().y() / c.axis().x();
      const Eigen::Vector2d seen(b0, -(c.mean().y() + b0 * mx));
      const Eigen::Vector2d e = seen - LineB(reported, he, n, d);
      gradient += jb.transpose() * info * e;
      linear->lines_chi2 += e.dot(info * e);
      ++linear->lines;
    }
  }
  const Eigen::MatrixXd full = fisher.inverse();
  Eigen::Matrix<double, 6, 6> out = full.topLeftCorner<6, 6>();
  // Rotation perturbation is about the sensor axes; express about the flange's.
  Eigen::Matrix<double, 6, 6> t = Eigen::Matrix<double, 6, 6>::Identity();
  t.topLeftCorner<3, 3>() = he.rotation;
  if (linear != nullptr) linear->error = t * Eigen::Matrix<double, 6, 1>((full * gradient).head<6>());
  return t * out * t.transpose();
}

struct Tally {
  double err_rot = 0, err_t = 0, cf_rot = 0, cf_t = 0, crlb_rot = 0, crlb_t = 0;
  double cov_rot = 0, cov_t = 0;  // the reported covariance's traces, summed
  std::vector<double> cov_over_crlb;  // per seed, rotation and translation traces together
  // Per seed, e^T B^-1 e / 6 (B the bound, e the hand-eye error): the error
  // in units of the bound, which weighs every geometry alike (a trace
  // ratio is ruled by the weakest seeds), for the engine and for the best
  // linear estimate from the same lines; and the lines' chi-square.
  double maha_engine = 0, maha_linear = 0, maha_diff2 = 0, lines_chi2 = 0;
  int lines = 0;
  bool bound_is_model = true;  // false when the robot errs in joint space, which the bound leaves out
  double z[6] = {};
  double pose_t = 0, pose_r = 0;  // sums of the engine's pose-noise estimates
  int seeds = 0;       // results ok (the statistics are over these)
  int refused = 0;     // results with another status
  int beyond_5 = 0;    // ok results with an axis error beyond 5 reported sigmas
  double worst = 0;    // the largest error / sigma of an ok result
  int iterations_min = 1 << 30, iterations_max = 0;
  double iterations_sum = 0;
  int by_status[16] = {};
  void Print(const char* label) const {
    std::printf("%s, %d seeds: CRLB %.5f deg / %.5f mm, refined %.5f deg / %.5f mm (x%.3f / x%.3f), "
                "closed form %.5f deg / %.5f mm\n",
                label, seeds, kRadToDeg * std::sqrt(crlb_rot / seeds), std::sqrt(crlb_t / seeds),
                kRadToDeg * std::sqrt(err_rot / seeds), std::sqrt(err_t / seeds), RatioRot(), RatioT(),
                kRadToDeg * std::sqrt(cf_rot / seeds), std::sqrt(cf_t / seeds));
    std::printf("%s: error/sigma RMS rot %.2f %.2f %.2f, trans %.2f %.2f %.2f\n", label, Z(0), Z(1), Z(2), Z(3), Z(4),
                Z(5));
    if (!bound_is_model || seeds == 0) return;
    std::printf("%s: error in units of the bound (per seed) x%.3f, best linear estimate from the same lines x%.3f "
                "(engine over it x%.3f +- %.3f), lines' noise over the model x%.3f\n",
                label, std::sqrt(MahaEngine()), std::sqrt(MahaLinear()), std::sqrt(MahaEngine() / MahaLinear()),
                0.5 * PairedSe() / MahaLinear(), std::sqrt(lines_chi2 / (2.0 * lines)));
  }
  double MahaEngine() const { return maha_engine / seeds; }
  double MahaLinear() const { return maha_linear / seeds; }
  // Standard error of the mean per-seed difference engine - linear.
  double PairedSe() const {
    const double m = (maha_engine - maha_linear) / seeds;
    return std::sqrt(std::max(maha_diff2 / seeds - m * m, 0.0) / seeds);
  }
  double RatioRot() const { return std::sqrt(err_rot / crlb_rot); }
  double RatioT() const { return std::sqrt(err_t / crlb_t); }
  double Z(int i) const { return std::sqrt(z[i] / seeds); }
  void PrintOutcomes(const char* label) const {
    std::printf("%s: %d ok, %d refused (", label, seeds, refused);
    for (int k = 0; k < 16; ++k) {
      if (by_status[k] != 0 && k != 0) std::printf(" %s %d", StatusName(static_cast<Status>(k)), by_status[k]);
    }
    std::printf(" ); ok beyond 5 sigma %d, worst %.2f sigma; iterations %d-%d (mean %.1f)\n", beyond_5, worst,
                iterations_min, iterations_max, seeds > 0 ? iterations_sum / seeds : 0.0);
  }
};

sim::Scene g_scene;
Engine<double> g_engine;
ProfilePoint<double> g_buf[800];

// The protocol: 10 profiles of 800 points per pose, 100 seeds. The
// sanitizer build (Debug) would take minutes and is skipped: these are
// statistical accuracy tests, run by the host-release preset.
constexpr int kSeeds = 100;
// PLANECAL_MC_SEEDS=N runs N seeds instead (a longer statistical run:
// 100 seeds give a ratio to the bound within about 7 % at one sigma).
int SeedCount() {
  const char* env = std::getenv("PLANECAL_MC_SEEDS");
  const int n = env != nullptr ? std::atoi(env) : 0;
  return n > 0 ? n : kSeeds;
}
constexpr std::size_t kPoints = 800, kProfiles = 10;
#if defined(NDEBUG)
#define PLANECAL_SKIP_IN_DEBUG() (void)0
#else
#define PLANECAL_SKIP_IN_DEBUG() GTEST_SKIP() << "statistical test: runs in the host-release preset"
#endif

// The simulated sensor and robot of a Noise row.
sim::SensorNoise SensorOf(const Noise& noise) {
  sim::SensorNoise sn;
  sn.points = kPoints;
  sn.sigma_z = noise.sigma_z;
  sn.sigma_x = noise.sigma_x;
  sn.pose_sigma_mm = noise.pose_mm;
  sn.pose_sigma_rad = noise.pose_rad;
  sn.joint_sigma_rad = noise.joint_rad;
  sn.background_fraction = noise.background;
  sn.spike_fraction = noise.spikes;
  sn.x_min = noise.x_min;
  sn.x_max = noise.x_max;
  return sn;
}

// Runs SeedCount() scenes; require_ok: every solve must return kOk (otherwise
// refusals are counted and the statistics cover the ok results).
template <typename MakeScene>
Tally RunMonteCarlo(MakeScene make, const Noise& noise, EngineConfig<double> config = EngineConfig<double>(),
                    bool require_ok = true, int seeds = SeedCount()) {
  Tally tally;
  tally.bound_is_model = noise.joint_rad == 0.0;
  g_engine = Engine<double>(config);
  // FIXED_SCENE=k: every seed on seed k's scene, each with its own noise
  // (how honest the sigma is for one geometry); PERSEED=1: a line a seed.
  const char* fixed_scene = std::getenv("FIXED_SCENE");
  const bool per_seed = std::getenv("PERSEED") != nullptr;
  for (int seed = 0; seed < seeds; ++seed) {
    const int scene_seed = fixed_scene != nullptr ? std::atoi(fixed_scene) : seed;
    sim::Rng scene_rng(300 + static_cast<std::uint64_t>(scene_seed));
    EXPECT_EQ(make(scene_rng, &g_scene), Status::kOk);
    const sim::SensorNoise sn = SensorOf(noise);
    sim::Rng rng(7000 + static_cast<std::uint64_t>(seed));
    EXPECT_EQ(sim::FeedScene<double>(g_scene, sn, kProfiles, rng, Span<ProfilePoint<double>>(g_buf, kPoints), &g_engine),
              Status::kOk);
    Calibration<double> cal;
    const Status solved = g_engine.Solve(&cal);
    ++tally.by_status[static_cast<int>(solved)];
    if (require_ok) {
      EXPECT_EQ(solved, Status::kOk);
    }
    if (solved != Status::kOk) {
      ++tally.refused;
      continue;
    }
    tally.iterations_min = std::min(tally.iterations_min, static_cast<int>(cal.iterations));
    tally.iterations_max = std::max(tally.iterations_max, static_cast<int>(cal.iterations));
    tally.iterations_sum += static_cast<double>(cal.iterations);
    const Transform<double>& truth = g_scene.flange_T_sensor;
    const Vec3<double> e_rot = truth.rotation * LogSO3<double>(truth.rotation.transpose() * cal.flange_T_sensor.rotation);
    const Vec3<double> e_cf = truth.rotation * LogSO3<double>(truth.rotation.transpose() * cal.closed_form.rotation);
    const Vec3<double> e_t = cal.flange_T_sensor.translation - truth.translation;
    LinearEstimate linear;
    const Eigen::Matrix<double, 6, 6> bound = CramerRao(g_scene, g_engine, noise, &linear);
    {
      Eigen::Matrix<double, 6, 1> e;
      e << e_rot, e_t;
      const Eigen::Matrix<double, 6, 6> info = bound.inverse();
      const double me = e.dot(info * e) / 6.0;
      const double ml = linear.error.dot(info * linear.error) / 6.0;
      tally.maha_engine += me;
      tally.maha_linear += ml;
      tally.maha_diff2 += (me - ml) * (me - ml);
      tally.lines_chi2 += linear.lines_chi2;
      tally.lines += linear.lines;
    }
    tally.err_rot += e_rot.squaredNorm();
    tally.err_t += e_t.squaredNorm();
    tally.cf_rot += e_cf.squaredNorm();
    tally.cf_t += (cal.closed_form.translation - truth.translation).squaredNorm();
    tally.crlb_rot += bound.topLeftCorner<3, 3>().trace();
    tally.crlb_t += bound.bottomRightCorner<3, 3>().trace();
    tally.cov_rot += cal.covariance.topLeftCorner<3, 3>().trace();
    tally.cov_t += cal.covariance.bottomRightCorner<3, 3>().trace();
    tally.cov_over_crlb.push_back(std::sqrt(cal.covariance.bottomRightCorner<3, 3>().trace() /
                                            bound.bottomRightCorner<3, 3>().trace()));
    double worst = 0;
    for (int i = 0; i < 3; ++i) {
      tally.z[i] += std::pow(e_rot(i) / cal.rotation_sigma(i), 2);
      tally.z[3 + i] += std::pow(e_t(i) / cal.translation_sigma(i), 2);
      worst = std::max({worst, std::abs(e_rot(i)) / cal.rotation_sigma(i), std::abs(e_t(i)) / cal.translation_sigma(i)});
    }
    tally.worst = std::max(tally.worst, worst);
    if (worst > 5.0) ++tally.beyond_5;
    if (per_seed) {
      std::printf("perseed %d scene %d error/sigma", seed, scene_seed);
      for (int i = 0; i < 3; ++i) std::printf(" %.3f", e_rot(i) / cal.rotation_sigma(i));
      for (int i = 0; i < 3; ++i) std::printf(" %.3f", e_t(i) / cal.translation_sigma(i));
      std::printf("\n");
    }
    tally.pose_t += cal.pose_sigma_translation;
    tally.pose_r += cal.pose_sigma_rotation;
    ++tally.seeds;
  }
  return tally;
}

Status SeedProtocol(sim::Rng& rng, sim::Scene* scene) { return sim::MakeSeedProtocolScene(rng, 7, scene); }
Status FixedPlate(sim::Rng& rng, sim::Scene* scene) { return sim::MakeFixedPlateScene(rng, 8, scene); }

// error/sigma RMS per axis within [1 - band, 1 + band]. 0.15 catches a
// sigma 15 % off wherever the measured ratios sit within about 0.1 of 1
// (the seeds are fixed, so the figures are repeatable); 0.5 where the
// engine is known to be further off (docs/method.md lists those rows).
constexpr double kTightBand = 0.15;
constexpr double kWideBand = 0.5;
void ExpectHonestSigma(const Tally& t, double band = kTightBand) {
  for (int i = 0; i < 6; ++i) {
    EXPECT_GT(t.Z(i), 1.0 - band) << "axis " << i;
    EXPECT_LT(t.Z(i), 1.0 + band) << "axis " << i;
  }
}

// Efficiency: the error in units of the bound (per seed, so that every
// geometry counts alike) at most 1.10, which 100 seeds resolve to about
// 3 %, and within 3 % of the best linear estimate from the same lines
// (nearly the same draw as the engine's, so their ratio resolves to well
// under 1 %): what the engine could lose, the lines' own noise aside.
void ExpectEfficient(const Tally& t, const char* label) {
  ASSERT_GT(t.seeds, 0) << label;
  EXPECT_LT(std::sqrt(t.MahaEngine()), 1.10) << label;
  EXPECT_NEAR(std::sqrt(t.MahaEngine() / t.MahaLinear()), 1.0, 0.03) << label;
}

const Noise kPointNoise{0.02, 0.005, 0.0, 0.0};
// The point noise with the robot's error drawn in the arm's joints instead
// of the engine's pose model: deg degrees on each joint of the simulated
// 6-axis arm (SimArmDh()).
Noise JointSpaceNoise(double deg = 0.0015) {
  Noise noise = kPointNoise;
  noise.joint_rad = deg / kRadToDeg;
  return noise;
}

void ExpectPointNoiseReachesTheBound(Status (*make)(sim::Rng&, sim::Scene*), const char* label) {
  const Tally t = RunMonteCarlo(make, kPointNoise);
  t.Print(label);
  t.PrintOutcomes(label);
  EXPECT_EQ(t.beyond_5, 0);
  EXPECT_NEAR(t.RatioRot(), 1.0, 0.1);
  EXPECT_NEAR(t.RatioT(), 1.0, 0.1);
  EXPECT_LT(t.err_rot, t.cf_rot);
  EXPECT_LT(t.err_t, t.cf_t);
  ExpectHonestSigma(t);
  ExpectEfficient(t, label);
}

TEST(EngineCrlb, SeedProtocolPointNoiseReachesTheBound) {
  PLANECAL_SKIP_IN_DEBUG();
  ExpectPointNoiseReachesTheBound(SeedProtocol, "seed protocol, point noise");
}

TEST(EngineCrlb, FixedPlatePointNoiseReachesTheBound) {
  PLANECAL_SKIP_IN_DEBUG();
  ExpectPointNoiseReachesTheBound(FixedPlate, "fixed plate, point noise");
}

}  // namespace
}  // namespace planecal
namespace planecal {
namespace {

// Robot pose noise 0.02 mm / 0.002 degrees per axis and capture.
const Noise kPoseNoise{0.02, 0.005, 0.02, 0.002 / kRadToDeg};

void ExpectPoseWeightingReachesTheBound(Status (*make)(sim::Rng&, sim::Scene*), const char* label,
                                        double points_band, int seeds = SeedCount()) {
  EngineConfig<double> ignore;
  ignore.pose_noise = PoseNoise::kIgnore;
  ignore.consistency_sigmas = 0.0;  // point noise alone cannot explain the pose noise: no test
  ignore.max_rotation_sigma = 0.0;  // point weighting is 9x less efficient here: no tolerances
  ignore.max_translation_sigma = 0.0;
  const Tally points = RunMonteCarlo(make, kPoseNoise, ignore, true, seeds);
  points.Print((std::string(label) + ", pose noise, point weighting").c_str());
  const Tally weighted = RunMonteCarlo(make, kPoseNoise, EngineConfig<double>(), true, seeds);
  weighted.Print((std::string(label) + ", pose noise, estimated pose weighting").c_str());
  weighted.PrintOutcomes((std::string(label) + ", pose noise, estimated pose weighting").c_str());
  EXPECT_EQ(weighted.beyond_5, 0);
  std::printf("%s: estimated pose noise %.4f mm / %.5f deg (true 0.02 / 0.002)\n", label,
              weighted.pose_t / weighted.seeds, kRadToDeg * weighted.pose_r / weighted.seeds);
  EXPECT_NEAR(weighted.RatioRot(), 1.0, 0.25);
  EXPECT_NEAR(weighted.RatioT(), 1.0, 0.25);
  EXPECT_LT(weighted.err_rot, points.err_rot);
  EXPECT_LT(weighted.err_t, points.err_t);
  ExpectHonestSigma(weighted);
  ExpectEfficient(weighted, label);
  // The sandwich keeps point weighting honest too, if not efficient.
  ExpectHonestSigma(points, points_band);
  EXPECT_NEAR(weighted.pose_t / weighted.seeds, 0.02, 0.006);
  EXPECT_NEAR(kRadToDeg * weighted.pose_r / weighted.seeds, 0.002, 0.0006);
}

TEST(EngineCrlb, SeedProtocolPoseNoiseWeightedReachesTheBound) {
  PLANECAL_SKIP_IN_DEBUG();
  // Point weighting: rx 0.83 over 100 seeds, 0.85 over 400: the wide band.
  ExpectPoseWeightingReachesTheBound(SeedProtocol, "seed protocol", kWideBand);
}
TEST(EngineCrlb, FixedPlatePoseNoiseWeightedReachesTheBound) {
  PLANECAL_SKIP_IN_DEBUG();
  // 400 seeds: over the first 100 the pose-weighted tz is 1.16 (sampling);
  // over 400 every axis of both weightings is within 0.92-1.07.
  ExpectPoseWeightingReachesTheBound(FixedPlate, "fixed plate", kTightBand, std::max(SeedCount(), 400));
}

}  // namespace
}  // namespace planecal

namespace planecal {
namespace {

// Robot error drawn in joint space (0.0015 degrees per joint of the 6-axis
// arm, about 0.02 mm at the flange): pose errors correlated across axes and
// varying with the arm's configuration, which the engine's model (isotropic
// translation and rotation noise, two levels) does not describe. The
// reported sigma must stay honest anyway. The bound printed is the point
// noise's alone (the joint noise is not in it), so only honesty is tested.
TEST(EngineCrlb, SeedProtocolJointSpaceNoiseSigmaIsHonest) {
  PLANECAL_SKIP_IN_DEBUG();
  const Noise joint = JointSpaceNoise();
  const Tally t = RunMonteCarlo(SeedProtocol, joint);
  t.Print("seed protocol, joint-space noise 0.0015 deg, estimated pose weighting");
  t.PrintOutcomes("seed protocol, joint-space noise");
  EXPECT_EQ(t.beyond_5, 0);
  std::printf("seed protocol, joint-space noise: estimated pose noise %.4f mm / %.5f deg\n", t.pose_t / t.seeds,
              kRadToDeg * t.pose_r / t.seeds);
  ExpectHonestSigma(t);
}

}  // namespace
}  // namespace planecal

namespace planecal {
namespace {

// Scenes a real cell produces beyond the happy path: every ok result must be
// honest (error/sigma RMS per axis in the band) and none may be off by more
// than 5 reported sigmas; refusals are counted and must be named.
void ExpectOkIsHonest(const Tally& t, const char* label, double band, int min_ok) {
  t.PrintOutcomes(label);
  if (t.seeds > 0) t.Print(label);
  EXPECT_EQ(t.beyond_5, 0) << label;
  EXPECT_GE(t.seeds, min_ok) << label;
  if (t.seeds >= 30) {
    ExpectHonestSigma(t, band);
    if (t.bound_is_model) ExpectEfficient(t, label);
  }
}

// A quarter of every line on a surface 20 mm behind the plate, 1 % spikes.
TEST(EngineScenarios, SeedProtocolBackgroundAndSpikes) {
  PLANECAL_SKIP_IN_DEBUG();
  Noise noise = kPointNoise;
  noise.background = 0.25;
  noise.spikes = 0.01;
  const Tally t = RunMonteCarlo(SeedProtocol, noise, EngineConfig<double>(), false);
  ExpectOkIsHonest(t, "seed protocol, 25 % background + 1 % spikes", kTightBand, 100);
  // Measured 1.10 / 1.10 on these 100 seeds, 1.00 / 0.99 on 400
  // (PLANECAL_MC_SEEDS=400): the 100-seed figure is sampling noise of about
  // 7 %. Held below 1.15 here.
  EXPECT_LT(t.RatioRot(), 1.15);
  EXPECT_LT(t.RatioT(), 1.15);
}

// Unrelated random poses (each its own orientation and point) on 3 plates.
void RunRandomPoses(std::size_t poses, double band, int min_ok) {
  const auto make = [poses](sim::Rng& rng, sim::Scene* scene) {
    return sim::MakeRichOrientationScene(rng, poses, scene, 3);
  };
  const Tally t = RunMonteCarlo(make, kPointNoise, EngineConfig<double>(), false);
  const std::string label = std::to_string(poses) + " random poses on each of 3 plates";
  ExpectOkIsHonest(t, label.c_str(), band, min_ok);
}
TEST(EngineScenarios, RandomPoses3OnThreePlates) { PLANECAL_SKIP_IN_DEBUG(); RunRandomPoses(3, kTightBand, 0); }
TEST(EngineScenarios, RandomPoses4OnThreePlates) { PLANECAL_SKIP_IN_DEBUG(); RunRandomPoses(4, kTightBand, 0); }
TEST(EngineScenarios, RandomPoses5OnThreePlates) { PLANECAL_SKIP_IN_DEBUG(); RunRandomPoses(5, kTightBand, 0); }
TEST(EngineScenarios, RandomPoses20OnThreePlates) { PLANECAL_SKIP_IN_DEBUG(); RunRandomPoses(20, kTightBand, 100); }

// Still captures on 3 plates, 20 unrelated poses each, with the arm's error
// drawn in its joints (0.0015 degrees a joint, about 0.02 mm at the flange,
// one draw a capture): pose errors correlated between translation and
// rotation through the joints' levers and varying with the arm's
// configuration, which the engine's model (isotropic translation and
// rotation, two levels) does not describe. Here the error over sigma
// scatters from seed to seed far more than under the model's own noise:
// the first 100 seeds give up to 1.32 on one axis, all 400 at most 1.11
// (docs/method.md, "Measured accuracy"), so the test takes 400 seeds.
TEST(EngineScenarios, JointSpaceErrorOnThreePlatesOfRandomPosesIsHonest) {
  PLANECAL_SKIP_IN_DEBUG();
  const auto make = [](sim::Rng& rng, sim::Scene* scene) { return sim::MakeRichOrientationScene(rng, 20, scene, 3); };
  const Noise joint = JointSpaceNoise();
  const int seeds = std::max(SeedCount(), 400);
  const Tally t = RunMonteCarlo(make, joint, EngineConfig<double>(), false, seeds);
  ExpectOkIsHonest(t, "20 random poses on each of 3 plates, joint-space error", kTightBand, seeds);
}

// A study (--gtest_also_run_disabled_tests): the same scenes with PLATES
// plates of POSES poses (3, 20), JOINT_DEG degrees a joint (0.0015), over
// PLANECAL_MC_SEEDS seeds (100: the test's first quarter); FIXED_PLATE=1
// the fixed plate's scene (one plate, 8 orientations of 5 poses) instead; and
// RunMonteCarlo's FIXED_SCENE and PERSEED.
TEST(EngineScenarios, DISABLED_RandomPosesJointSpaceStudy) {
  const auto env = [](const char* name, double fallback) {
    const char* v = std::getenv(name);
    return v != nullptr ? std::atof(v) : fallback;
  };
  const auto poses = static_cast<std::size_t>(env("POSES", 20));
  const auto plates = static_cast<std::size_t>(env("PLATES", 3));
  const auto make = [poses, plates](sim::Rng& rng, sim::Scene* scene) {
    return sim::MakeRichOrientationScene(rng, poses, scene, plates);
  };
  const Noise joint = JointSpaceNoise(env("JOINT_DEG", 0.0015));
  const bool fixed = env("FIXED_PLATE", 0) != 0;
  const Tally t = fixed ? RunMonteCarlo(FixedPlate, joint, EngineConfig<double>(), false)
                        : RunMonteCarlo(make, joint, EngineConfig<double>(), false);
  const std::string label = fixed ? std::string("fixed plate, joint-space error")
                                  : std::to_string(poses) + " random poses on each of " + std::to_string(plates) +
                                        " plates, joint-space error";
  t.PrintOutcomes(label.c_str());
  if (t.seeds > 0) t.Print(label.c_str());
}

// A study, not a check (run with --gtest_also_run_disabled_tests and
// PLANECAL_MC_SEEDS=400): 5 random poses on each of 3 plates at the point
// noise scaled by 1, 1/3 and 1/10. The bound scales with the noise; if the
// error over the bound falls towards 1 as the noise shrinks, the excess at
// full noise is the problem's nonlinearity at 15 captures, not information
// the solve throws away.
TEST(EngineScenarios, DISABLED_RandomPoses5NoiseScaling) {
  const auto make = [](sim::Rng& rng, sim::Scene* scene) { return sim::MakeRichOrientationScene(rng, 5, scene, 3); };
  for (const double scale : {1.0, 1.0 / 3.0, 0.1}) {
    Noise noise = kPointNoise;
    noise.sigma_z *= scale;
    noise.sigma_x *= scale;
    const Tally t = RunMonteCarlo(make, noise, EngineConfig<double>(), false);
    const std::string label = "5 random poses on each of 3 plates, point noise x " + std::to_string(scale);
    t.Print(label.c_str());
    std::vector<double> r = t.cov_over_crlb;
    std::sort(r.begin(), r.end());
    if (!r.empty()) {
      std::printf("  reported sigma over the bound: rot %.3f trans %.3f (RMS); translation per seed min %.3f median %.3f "
                  "90 %% %.3f max %.3f\n",
                  std::sqrt(t.cov_rot / t.crlb_rot), std::sqrt(t.cov_t / t.crlb_t), r.front(), r[r.size() / 2],
                  r[r.size() * 9 / 10], r.back());
    }
    if (scale == 1.0) {
      for (const PoseNoise mode : {PoseNoise::kIgnore, PoseNoise::kGiven}) {
        EngineConfig<double> config;
        config.pose_noise = mode;
        const Tally tm = RunMonteCarlo(make, noise, config, false);
        tm.Print(mode == PoseNoise::kIgnore ? "  pose noise kIgnore" : "  pose noise kGiven 0");
      }
      EngineConfig<double> flat;
      flat.capture_outlier_scale = 1e30;  // no capture down-weighted
      RunMonteCarlo(make, noise, flat, false).Print("  capture weights off");
    }
  }
}

// Long lines (200 mm of field of view) at the random poses' slopes, 0.5 mm
// of noise on x and on z: a steep line's z residual carries b0^2 sigma_x^2.
TEST(EngineScenarios, LongSteepLinesWithXNoise) {
  PLANECAL_SKIP_IN_DEBUG();
  Noise noise{0.5, 0.5, 0.0, 0.0};
  noise.x_min = -100.0;
  noise.x_max = 100.0;
  const auto make = [](sim::Rng& rng, sim::Scene* scene) { return sim::MakeRichOrientationScene(rng, 20, scene, 3); };
  EngineConfig<double> config;
  config.max_rotation_sigma = 0.0;  // 0.5 mm noise: the tolerances are not the question here
  config.max_translation_sigma = 0.0;
  const Tally t = RunMonteCarlo(make, noise, config, false);
  ExpectOkIsHonest(t, "long lines, 0.5 mm noise on x and z", kTightBand, 100);
}

// Wrist turns about the viewing axis only, with a small wobble: weakly
// determined translation. ok must still be right within 5 sigma.
void RunViewAxisTurns(double wobble_deg) {
  const auto make = [wobble_deg](sim::Rng& rng, sim::Scene* scene) {
    return sim::MakeViewAxisTurnScene(rng, 7, wobble_deg / kRadToDeg, scene);
  };
  const Tally t = RunMonteCarlo(make, kPointNoise, EngineConfig<double>(), false);
  const std::string label = "turns about the viewing axis, wobble " + std::to_string(wobble_deg) + " deg";
  ExpectOkIsHonest(t, label.c_str(), kTightBand, 0);
}
// No wobble: the translation along the viewing axis is undetermined, and
// every seed must say so by name (one in 50 once ended not_converged).
TEST(EngineScenarios, ViewAxisTurnsOnlyAreDegenerateRotations) {
  PLANECAL_SKIP_IN_DEBUG();
  const auto make = [](sim::Rng& rng, sim::Scene* scene) { return sim::MakeViewAxisTurnScene(rng, 7, 0.0, scene); };
  const Tally t = RunMonteCarlo(make, kPointNoise, EngineConfig<double>(), false);
  t.PrintOutcomes("turns about the viewing axis, no wobble");
  EXPECT_EQ(t.by_status[static_cast<int>(Status::kDegenerateRotations)], SeedCount());
}
TEST(EngineScenarios, ViewAxisTurnsWobble0p02) { PLANECAL_SKIP_IN_DEBUG(); RunViewAxisTurns(0.02); }
TEST(EngineScenarios, ViewAxisTurnsWobble0p1) { PLANECAL_SKIP_IN_DEBUG(); RunViewAxisTurns(0.1); }
TEST(EngineScenarios, ViewAxisTurnsWobble0p5) { PLANECAL_SKIP_IN_DEBUG(); RunViewAxisTurns(0.5); }

}  // namespace
}  // namespace planecal

namespace planecal {
namespace {

Engine<double> g_plan;

// Planning: the sigma predicted from the plan alone (the scene's poses and
// plates, the nominal hand-eye, the expected points and noise) against the
// errors of the solve of the simulated recording, seed by seed: error over
// predicted sigma, RMS over 200 seeds, per axis, within [0.85, 1.15].
// planned: the noise the plan assumes, when it is not the recording's (a
// joint-space robot error planned as the isotropic pose noise it shows).
void ExpectPredictionMatches(const Noise& noise, const Transform<double>& nominal_offset, const char* label,
                             const Noise* planned = nullptr) {
  EngineConfig<double> plan_config = PlanningConfig<double>();
  const Noise& assumed = planned != nullptr ? *planned : noise;
  if (assumed.pose_mm > 0.0) {
    plan_config.pose_noise = PoseNoise::kGiven;
    plan_config.pose_sigma_translation = assumed.pose_mm;
    plan_config.pose_sigma_rotation = assumed.pose_rad;
  }
  const int seeds = std::max(SeedCount(), 200);
  double z[6] = {};
  int counted = 0;
  double predicted_rot = 0.0, predicted_t = 0.0, err_rot = 0.0, err_t = 0.0;
  for (int seed = 0; seed < seeds; ++seed) {
    sim::Rng scene_rng(300 + static_cast<std::uint64_t>(seed));
    ASSERT_EQ(SeedProtocol(scene_rng, &g_scene), Status::kOk);
    // The plan: the nominal hand-eye (the truth moved by nominal_offset, as
    // a CAD mount is off the real one) and the true plates and poses.
    Transform<double> nominal = g_scene.flange_T_sensor * nominal_offset;
    g_plan = Engine<double>(plan_config);
    for (std::size_t j = 0; j < g_scene.capture_count; ++j) {
      PlannedCapture<double> planned;
      planned.station = g_scene.captures[j].station;
      planned.base_T_flange = g_scene.captures[j].base_T_flange;
      planned.points = kPoints * kProfiles;
      planned.sigma_z = noise.sigma_z;
      planned.sigma_x = noise.sigma_x;
      ASSERT_EQ(AddPlannedCapture(planned, nominal, g_scene.planes[planned.station], &g_plan), Status::kOk);
    }
    Calibration<double> predicted;
    ASSERT_EQ(g_plan.Solve(&predicted), Status::kOk);
    // The recording.
    const sim::SensorNoise sn = SensorOf(noise);
    sim::Rng rng(7000 + static_cast<std::uint64_t>(seed));
    g_engine = Engine<double>();
    ASSERT_EQ(sim::FeedScene<double>(g_scene, sn, kProfiles, rng, Span<ProfilePoint<double>>(g_buf, kPoints), &g_engine),
              Status::kOk);
    Calibration<double> cal;
    ASSERT_EQ(g_engine.Solve(&cal), Status::kOk);
    const Transform<double>& truth = g_scene.flange_T_sensor;
    const Vec3<double> e_rot = truth.rotation * LogSO3<double>(truth.rotation.transpose() * cal.flange_T_sensor.rotation);
    const Vec3<double> e_t = cal.flange_T_sensor.translation - truth.translation;
    for (int i = 0; i < 3; ++i) {
      z[i] += std::pow(e_rot(i) / predicted.rotation_sigma(i), 2);
      z[3 + i] += std::pow(e_t(i) / predicted.translation_sigma(i), 2);
    }
    predicted_rot += predicted.rotation_sigma.squaredNorm();
    predicted_t += predicted.translation_sigma.squaredNorm();
    err_rot += e_rot.squaredNorm();
    err_t += e_t.squaredNorm();
    ++counted;
  }
  std::printf("%s, %d seeds: predicted %.5f deg / %.5f mm, refined RMS %.5f deg / %.5f mm\n", label, counted,
              kRadToDeg * std::sqrt(predicted_rot / counted), std::sqrt(predicted_t / counted),
              kRadToDeg * std::sqrt(err_rot / counted), std::sqrt(err_t / counted));
  std::printf("%s: error/predicted sigma RMS rot %.2f %.2f %.2f, trans %.2f %.2f %.2f\n", label,
              std::sqrt(z[0] / counted), std::sqrt(z[1] / counted), std::sqrt(z[2] / counted),
              std::sqrt(z[3] / counted), std::sqrt(z[4] / counted), std::sqrt(z[5] / counted));
  for (int i = 0; i < 6; ++i) {
    EXPECT_GT(std::sqrt(z[i] / counted), 1.0 - kTightBand) << "axis " << i;
    EXPECT_LT(std::sqrt(z[i] / counted), 1.0 + kTightBand) << "axis " << i;
  }
}

TEST(EnginePlan, PredictedSigmaMatchesTheRecordingsError) {
  PLANECAL_SKIP_IN_DEBUG();
  ExpectPredictionMatches(kPointNoise, Transform<double>(), "plan, seed protocol, point noise");
}
TEST(EnginePlan, PredictedSigmaWithPoseNoise) {
  PLANECAL_SKIP_IN_DEBUG();
  ExpectPredictionMatches(kPoseNoise, Transform<double>(), "plan, seed protocol, pose noise");
}
// Robot error drawn in joint space (0.0015 degrees a joint through the
// simulated arm's DH table: anisotropic, pose-dependent, not the engine's
// model), planned the way an integrator would: as the isotropic pose noise
// per axis that the solves of 50 other recordings of that robot estimated.
TEST(EnginePlan, PredictionUnderJointSpaceNoise) {
  PLANECAL_SKIP_IN_DEBUG();
  const Noise joint = JointSpaceNoise();
  double pose_mm = 0.0, pose_rad = 0.0;
  const int calibrations = 50;
  for (int seed = 0; seed < calibrations; ++seed) {
    sim::Rng scene_rng(900 + static_cast<std::uint64_t>(seed));
    ASSERT_EQ(SeedProtocol(scene_rng, &g_scene), Status::kOk);
    sim::Rng rng(9900 + static_cast<std::uint64_t>(seed));
    g_engine = Engine<double>();
    ASSERT_EQ(sim::FeedScene<double>(g_scene, SensorOf(joint), kProfiles, rng, Span<ProfilePoint<double>>(g_buf, kPoints),
                                     &g_engine),
              Status::kOk);
    Calibration<double> cal;
    ASSERT_EQ(g_engine.Solve(&cal), Status::kOk);
    pose_mm += cal.pose_sigma_translation / calibrations;
    pose_rad += cal.pose_sigma_rotation / calibrations;
  }
  std::printf("joint-space noise: planned as %.4f mm / %.5f deg of pose noise\n", pose_mm, kRadToDeg * pose_rad);
  const Noise planned{joint.sigma_z, joint.sigma_x, pose_mm, pose_rad};
  ExpectPredictionMatches(joint, Transform<double>(), "plan, seed protocol, joint-space noise", &planned);
}

// A nominal hand-eye 1 degree and 3 mm off the real one (a CAD mount): the
// prediction hardly moves.
TEST(EnginePlan, PredictionFromAnOffNominal) {
  PLANECAL_SKIP_IN_DEBUG();
  Transform<double> offset;
  offset.rotation = ExpSO3<double>(Vec3<double>(0.01, -0.01, 0.0107));
  offset.translation = Vec3<double>(2.0, -1.5, 1.5);
  ExpectPredictionMatches(kPointNoise, offset, "plan from a nominal 1 deg / 3 mm off, point noise");
}

}  // namespace
}  // namespace planecal

namespace planecal {
namespace {

// The float engine (the Cortex-M4F's) against the double one on the same
// scenes and seeds, each fed its own scalar's line fits: how often the two
// disagree on the status, and where both are ok, how far apart their
// sigmas and solutions are.
struct FloatTally {
  int pairs = 0;             // seeds solved by both
  int both_ok = 0;
  int status_differs = 0;    // seeds whose two statuses differ
  int float_capped = 0;      // double ok, float not_converged
  double worst_sigma = 0.0;  // largest |sigma_float / sigma_double - 1| over the axes, both ok
  double worst_shift = 0.0;  // largest solution difference in the double's sigmas, both ok
  double z_float[6] = {};    // the float result's error/sigma, squared, summed
  int by_pair[16][16] = {};
  int cast_differs = 0;         // the float solve of the double fits (cast): status differs from double's
  double cast_worst_sigma = 0.0;  // and its sigmas' and solution's distance from double's
  double cast_worst_shift = 0.0;
  int beyond_5 = 0;  // float ok with an axis error beyond 5 of its sigmas
  void Print(const char* label) const {
    std::printf("%s, float against double, %d seeds: %d both ok, %d statuses differ (%d float not_converged), "
                "sigma within %.2f %%, solutions within %.3f sigma; float error/sigma RMS %.2f %.2f %.2f, %.2f %.2f "
                "%.2f\n",
                label, pairs, both_ok, status_differs, float_capped, 100.0 * worst_sigma, worst_shift, Z(0), Z(1),
                Z(2), Z(3), Z(4), Z(5));
    std::printf("  float ok beyond 5 sigma: %d; the float solve of the double's fits: %d statuses differ, sigma "
                "within %.2f %%, solutions within %.3f sigma\n",
                beyond_5, cast_differs, 100.0 * cast_worst_sigma, cast_worst_shift);
    for (int a = 0; a < 16; ++a) {
      for (int b = 0; b < 16; ++b) {
        if (a != b && by_pair[a][b] != 0) {
          std::printf("  double %s, float %s: %d\n", StatusName(static_cast<Status>(a)),
                      StatusName(static_cast<Status>(b)), by_pair[a][b]);
        }
      }
    }
  }
  double Z(int i) const { return both_ok > 0 ? std::sqrt(z_float[i] / both_ok) : 0.0; }
};

Engine<float> g_engine_f;
Engine<float> g_engine_cast;
ProfilePoint<float> g_buf_f[800];

// The largest relative sigma difference and solution distance (in the
// double's weakest sigmas) of a float result from a double one.
void Distance(const Calibration<double>& d, const Calibration<float>& f, double* sigma, double* shift) {
  for (int i = 0; i < 3; ++i) {
    *sigma = std::max({*sigma, std::abs(static_cast<double>(f.rotation_sigma(i)) / d.rotation_sigma(i) - 1.0),
                       std::abs(static_cast<double>(f.translation_sigma(i)) / d.translation_sigma(i) - 1.0)});
  }
  const double rot = RotationAngle<double>(f.flange_T_sensor.rotation.cast<double>(), d.flange_T_sensor.rotation);
  const double trans = (f.flange_T_sensor.translation.cast<double>() - d.flange_T_sensor.translation).norm();
  *shift = std::max({*shift, rot / d.weakest_rotation_sigma, trans / d.weakest_translation_sigma});
}

template <typename MakeScene>
FloatTally CompareFloat(MakeScene make, const Noise& noise, int seeds, const EngineConfig<double>& config_d) {
  FloatTally tally;
  EngineConfig<float> config_f;
  config_f.pose_noise = config_d.pose_noise;
  config_f.max_rotation_sigma = static_cast<float>(config_d.max_rotation_sigma);
  config_f.max_translation_sigma = static_cast<float>(config_d.max_translation_sigma);
  g_engine = Engine<double>(config_d);
  g_engine_f = Engine<float>(config_f);
  g_engine_cast = Engine<float>(config_f);
  for (int seed = 0; seed < seeds; ++seed) {
    sim::Rng scene_rng(300 + static_cast<std::uint64_t>(seed));
    EXPECT_EQ(make(scene_rng, &g_scene), Status::kOk);
    const sim::SensorNoise sn = SensorOf(noise);
    sim::Rng rng_d(7000 + static_cast<std::uint64_t>(seed));
    sim::Rng rng_f(7000 + static_cast<std::uint64_t>(seed));
    const Status fed_d =
        sim::FeedScene<double>(g_scene, sn, kProfiles, rng_d, Span<ProfilePoint<double>>(g_buf, kPoints), &g_engine);
    const Status fed_f =
        sim::FeedScene<float>(g_scene, sn, kProfiles, rng_f, Span<ProfilePoint<float>>(g_buf_f, kPoints), &g_engine_f);
    if (fed_d != Status::kOk || fed_f != Status::kOk) continue;
    Calibration<double> cal_d;
    Calibration<float> cal_f;
    const Status sd = g_engine.Solve(&cal_d);
    const Status sf = g_engine_f.Solve(&cal_f);
    g_engine_cast.Reset();
    for (std::size_t j = 0; j < g_engine.capture_count(); ++j) {
      const Capture<double>& c = g_engine.capture(j);
      const Moments<double> m = c.moments();
      LineFit<float> fit;
      fit.moments = Moments<float>::FromParts(m.count(), m.mean().cast<float>(), m.axis().cast<float>(),
                                              m.frame_scatter().cast<float>());
      const Transform<double> pose = c.base_T_flange();
      Transform<float> pose_f;
      pose_f.rotation = pose.rotation.cast<float>();
      pose_f.translation = pose.translation.cast<float>();
      EXPECT_EQ(g_engine_cast.AddCapture(g_engine.station_id(c.station()), pose_f, fit), Status::kOk);
    }
    Calibration<float> cal_c;
    const Status sc = g_engine_cast.Solve(&cal_c);
    if (sc != sd) ++tally.cast_differs;
    if (sc == Status::kOk && sd == Status::kOk) Distance(cal_d, cal_c, &tally.cast_worst_sigma, &tally.cast_worst_shift);
    ++tally.pairs;
    ++tally.by_pair[static_cast<int>(sd)][static_cast<int>(sf)];
    if (sd != sf) ++tally.status_differs;
    if (sd == Status::kOk && sf == Status::kNotConverged) ++tally.float_capped;
    if (sd != Status::kOk || sf != Status::kOk) continue;
    ++tally.both_ok;
    Distance(cal_d, cal_f, &tally.worst_sigma, &tally.worst_shift);
    Transform<double> he_f;
    he_f.rotation = cal_f.flange_T_sensor.rotation.cast<double>();
    he_f.translation = cal_f.flange_T_sensor.translation.cast<double>();
    const Transform<double>& truth = g_scene.flange_T_sensor;
    const Vec3<double> e_rot = truth.rotation * LogSO3<double>(truth.rotation.transpose() * he_f.rotation);
    const Vec3<double> e_t = he_f.translation - truth.translation;
    double worst = 0.0;
    for (int i = 0; i < 3; ++i) {
      const double zr = e_rot(i) / static_cast<double>(cal_f.rotation_sigma(i));
      const double zt = e_t(i) / static_cast<double>(cal_f.translation_sigma(i));
      tally.z_float[i] += zr * zr;
      tally.z_float[3 + i] += zt * zt;
      worst = std::max({worst, std::abs(zr), std::abs(zt)});
    }
    if (worst > 5.0) ++tally.beyond_5;
  }
  return tally;
}

// A study (--gtest_also_run_disabled_tests, PLANECAL_MC_SEEDS): the
// scenarios of the honest-answer tests above, float against double.
TEST(EngineFloat, DISABLED_AgainstDoubleOverScenarios) {
  const int seeds = SeedCount();
  EngineConfig<double> defaults;
  EngineConfig<double> no_tolerance;
  no_tolerance.max_rotation_sigma = 0.0;
  no_tolerance.max_translation_sigma = 0.0;
  Noise background = kPointNoise;
  background.background = 0.25;
  background.spikes = 0.01;
  const Noise joint = JointSpaceNoise();
  Noise long_lines{0.5, 0.5, 0.0, 0.0};
  long_lines.x_min = -100.0;
  long_lines.x_max = 100.0;
  const auto random = [](std::size_t poses) {
    return [poses](sim::Rng& rng, sim::Scene* scene) { return sim::MakeRichOrientationScene(rng, poses, scene, 3); };
  };
  const auto view_axis = [](double wobble_deg) {
    return [wobble_deg](sim::Rng& rng, sim::Scene* scene) {
      return sim::MakeViewAxisTurnScene(rng, 7, wobble_deg / kRadToDeg, scene);
    };
  };
  CompareFloat(SeedProtocol, kPointNoise, seeds, defaults).Print("seed protocol");
  CompareFloat(FixedPlate, kPointNoise, seeds, defaults).Print("fixed plate");
  CompareFloat(SeedProtocol, background, seeds, defaults).Print("seed protocol, background + spikes");
  CompareFloat(SeedProtocol, kPoseNoise, seeds, defaults).Print("seed protocol, pose noise");
  CompareFloat(SeedProtocol, joint, seeds, defaults).Print("seed protocol, joint-space noise");
  CompareFloat(random(5), kPointNoise, seeds, defaults).Print("5 random poses on 3 plates");
  CompareFloat(random(20), kPointNoise, seeds, defaults).Print("20 random poses on 3 plates");
  CompareFloat(random(20), long_lines, seeds, no_tolerance).Print("long lines, x noise");
  CompareFloat(view_axis(0.1), kPointNoise, seeds, defaults).Print("view-axis turns, wobble 0.1 deg");
  CompareFloat(view_axis(0.5), kPointNoise, seeds, defaults).Print("view-axis turns, wobble 0.5 deg");
}

}  // namespace
}  // namespace planecal

namespace planecal {
namespace {

// The check of the study above on 30 seeds of three of its scenarios:
// the float engine gives the double one's status, never an ok result
// beyond 5 of its sigmas, and where both are ok, the same sigmas and
// solution to a small part of a sigma (measured on these 30 seeds: within
// 0.22 %, 3.8 % and 3.1 % and 0.06, 0.91 and 0.44 sigma; the fixed plate's
// 0.91 is one seed, the others within 0.27).
void ExpectFloatAgrees(const FloatTally& t, double sigma, double shift) {
  EXPECT_EQ(t.status_differs, 0);
  EXPECT_EQ(t.beyond_5, 0);
  EXPECT_LT(t.worst_sigma, sigma);
  EXPECT_LT(t.worst_shift, shift);
}
TEST(EngineFloat, AgreesWithDouble) {
  PLANECAL_SKIP_IN_DEBUG();
  constexpr int kSeeds = 30;
  const FloatTally pose = CompareFloat(SeedProtocol, kPoseNoise, kSeeds, EngineConfig<double>());
  pose.Print("seed protocol, pose noise");
  ExpectFloatAgrees(pose, 0.05, 1.0);
  const FloatTally plate = CompareFloat(FixedPlate, kPointNoise, kSeeds, EngineConfig<double>());
  plate.Print("fixed plate");
  ExpectFloatAgrees(plate, 0.05, 1.0);
  const auto wobble = [](sim::Rng& rng, sim::Scene* scene) {
    return sim::MakeViewAxisTurnScene(rng, 7, 0.5 / kRadToDeg, scene);
  };
  const FloatTally weak = CompareFloat(wobble, kPointNoise, kSeeds, EngineConfig<double>());
  weak.Print("view-axis turns, wobble 0.5 deg");
  ExpectFloatAgrees(weak, 0.06, 1.0);
}

// Turns about the view axis with a 0.1-degree wobble, whose translation
// along the axis the data barely fix (sigma 0.13-0.24 mm in double): the
// float engine may refuse what double accepts, but what it calls ok is
// the double's answer and honest. With the iterations' normal equations
// formed in float, 4 of 50 seeds were float ok, their translation error
// over sigma RMS 3.8-4.2, one beyond 5 sigma, 2.8 mm (14 double sigmas)
// from double's; in the square-root form 27 are ok, within 0.34 sigma of
// double's, error over sigma 0.87-1.08 per axis; the other 23 are float
// degenerate_rotations (the same 50 seeds).
TEST(EngineFloat, NearlyDegenerateWobbleIsRefusedOrRight) {
  PLANECAL_SKIP_IN_DEBUG();
  constexpr int kSeeds = 50;
  const auto wobble = [](sim::Rng& rng, sim::Scene* scene) {
    return sim::MakeViewAxisTurnScene(rng, 7, 0.1 / kRadToDeg, scene);
  };
  const FloatTally t = CompareFloat(wobble, kPointNoise, kSeeds, EngineConfig<double>());
  t.Print("view-axis turns, wobble 0.1 deg");
  EXPECT_GE(t.both_ok, 20);  // measured 27
  EXPECT_EQ(t.beyond_5, 0);
  EXPECT_LT(t.worst_shift, 1.0);  // double's sigmas; measured 0.34 over 50 seeds
  double pooled = 0.0;
  for (int i = 0; i < 6; ++i) pooled += t.Z(i) * t.Z(i) / 6.0;
  EXPECT_LT(std::sqrt(pooled), 1.3);
  // Where the two differ, float refuses; it never calls ok what double refuses.
  for (int a = 0; a < 16; ++a) EXPECT_EQ(t.by_pair[a][static_cast<int>(Status::kOk)], a == 0 ? t.both_ok : 0);
}

}  // namespace
}  // namespace planecal
