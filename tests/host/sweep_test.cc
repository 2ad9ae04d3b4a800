// Sweeps: constant-velocity moves as captures and the time offset
// (method.md, "Sweeps"), through the session on the simulated sweep cell.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <vector>

#include "planecal/planecal_c.h"
#include "planecal/session.h"
#include "planecal_sim/sweep_sim.h"

namespace planecal {
namespace {

constexpr double kDegToRad = 3.14159265358979323846 / 180.0;

using sim::SweepCell;
using sim::SweepConfig;
using sim::SweepScene;

struct SweepRun {
  Status fed = Status::kOk;
  Status solved = Status::kOk;
  Calibration<double> cal;
  SessionCounts counts;
  std::size_t captures = 0;
  std::size_t sweeps = 0;
};

// Feeds the cell's samples and profiles in time order into a session.
void RunSweeps(const SweepCell& cell, const SessionConfig<double>& config, SweepRun* out,
               SessionObserver<double>* observer = nullptr) {
  static std::vector<PendingProfile<double>> pending(256);
  auto session = std::make_unique<Session<double>>(Span<PendingProfile<double>>(pending.data(), pending.size()), config);
  session->set_observer(observer);
  std::vector<ProfilePoint<double>> buffer(cell.config().noise.points);
  out->fed = sim::FeedSweeps<double>(cell, session.get(), Span<ProfilePoint<double>>(buffer.data(), buffer.size()));
  out->solved = session->Solve(&out->cal);
  out->counts = session->counts();
  out->captures = session->engine().capture_count();
  out->sweeps = session->engine().sweep_count();
}

}  // namespace
}  // namespace planecal

namespace planecal {
namespace {

struct Spread {
  double tau_err2 = 0, tau_z2 = 0, rot_z2[3] = {}, trans_z2[3] = {};
  double tau_z = 0;  // the offset's error over its sigma, summed with its sign
  // The Cramer-Rao comparison: squared errors and the bound's variances,
  // summed per axis over the seeds (their ratio is the efficiency).
  double rot_e2[3] = {}, trans_e2[3] = {}, rot_b2[3] = {}, trans_b2[3] = {};
  // The reported variances, summed the same way (their ratio to the bound's
  // says whether the solve's information is the data's).
  double rot_s2[3] = {}, trans_s2[3] = {};
  // The offset's bound and reported variance, summed (s^2).
  double tau_b2 = 0, tau_s2 = 0;
  // Per seed, each error in units of its own bound: e_a^2 / B_aa per axis
  // and e^T B^-1 e / 6, summed over the seeds (every geometry counts alike;
  // the sums above are ruled by the seeds with the largest bound).
  double rot_n2[3] = {}, trans_n2[3] = {}, maha = 0;
  // The pose noise the solves estimated, squared and summed (mm^2, rad^2).
  double pose_t2 = 0, pose_r2 = 0;
  double worst = 0;  // the largest error over sigma of an ok result, any axis or tau
  int beyond_5 = 0;  // ok results with one beyond 5 sigma
  int by_status[32] = {};
  int n = 0, ok = 0;
  // The solves that are ok or refused by name (inconsistent_data, weak_geometry).
  int Named() const {
    return by_status[static_cast<int>(Status::kOk)] + by_status[static_cast<int>(Status::kInconsistentData)] +
           by_status[static_cast<int>(Status::kWeakGeometry)];
  }
};

// The last outcome the session told of each profile.
class Outcomes final : public SessionObserver<double> {
 public:
  void OnProfile(std::uint32_t sequence, ProfileOutcome outcome, const LineFit<double>&, std::size_t) override {
    if (sequence >= last.size()) last.resize(sequence + 1, ProfileOutcome::kFitFailed);
    last[sequence] = outcome;
  }
  std::vector<ProfileOutcome> last;
};

// Line coefficients b = (a0 / a1, a2 / a1) of plate (n, d) seen from flange
// pose `pose` through hand eye he (the test's own, independent of the engine).
Eigen::Vector2d LineOf(const Transform<double>& pose, const Transform<double>& he, const Vec3<double>& n, double d) {
  const double a0 = n.dot(pose.rotation * he.rotation.col(0));
  const double a1 = n.dot(pose.rotation * he.rotation.col(2));
  const double a2 = n.dot(pose.rotation * he.translation + pose.translation) + d;
  return Eigen::Vector2d(a0 / a1, a2 / a1);
}

// The Cramer-Rao bound of the sweep data on the hand eye (rotation about the
// flange axes, rad; translation, mm), with the plates and the time offset as
// the other parameters: every profile the session used (used[i]) is a line
// whose b follows from the true flange pose at its true time (its stamp plus
// tau on the pose feed's clock, with the cell's ripple and bow), the hand eye
// and its plate; its points' x positions and the point noise
// (sigma_z^2 + b0^2 sigma_x^2) give its information. The pose feed is
// taken as exact; derivatives by central differences.
// tau_var: the time offset's bound too (s^2).
Eigen::Matrix<double, 6, 6> SweepBound(const SweepCell& cell, const std::vector<bool>& used, double* tau_var = nullptr) {
  const sim::Scene& truth = cell.scene().cell;
  const int stations = static_cast<int>(truth.station_count);
  const int p = 6 + 3 * stations + 1;
  // Sized at run time within a fixed bound: the library's EIGEN_NO_MALLOC
  // holds in the tests too.
  constexpr int kMaxP = 6 + 3 * static_cast<int>(kMaxStations) + 1;
  using Params = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxP, 1>;
  using Square = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, kMaxP, kMaxP>;
  Square fisher = Square::Zero(p, p);
  const double tau = cell.config().time_offset_us * 1e-6;
  const sim::SensorNoise& noise = cell.config().noise;
  std::vector<ProfilePoint<double>> points(noise.points);
  const double h = 1e-6;
  for (std::size_t i = 0; i < used.size(); ++i) {
    if (!used[i]) continue;
    const sim::SweepProfileInfo info = cell.Profile(i);
    if (cell.RenderProfile<double>(i, Span<ProfilePoint<double>>(points.data(), points.size())) != Status::kOk) continue;
    double n = 0, sx = 0, sxx = 0;
    for (const ProfilePoint<double>& q : points) {
      if (!std::isfinite(q.x) || !std::isfinite(q.z)) continue;
      n += 1;
      sx += q.x;
      sxx += q.x * q.x;
    }
    const int s = static_cast<int>(info.station);
    const Vec3<double>& normal = truth.planes[s].normal;
    Eigen::Matrix<double, 3, 2> tangents;
    {
      Vec3<double> e = std::abs(normal.x()) > 0.8 ? Vec3<double>::UnitY() : Vec3<double>::UnitX();
      const Vec3<double> b1 = normal.cross(e).normalized();
      tangents << b1, normal.cross(b1);
    }
    auto b_at = [&](const Params& dp) {
      Transform<double> he = truth.flange_T_sensor;
      he.rotation = he.rotation * ExpSO3<double>(Vec3<double>(dp.head<3>()));
      he.translation += dp.segment<3>(3);
      const Vec3<double> nn = (normal + tangents * dp.segment<2>(6 + 3 * s)).normalized();
      const Transform<double> pose = cell.TruePose(static_cast<double>(info.t_us) * 1e-6 + tau + dp(p - 1));
      return LineOf(pose, he, nn, truth.planes[s].offset + dp(8 + 3 * s));
    };
    Eigen::Matrix<double, 2, Eigen::Dynamic, 0, 2, kMaxP> jb(2, p);
    for (int k = 0; k < p; ++k) {
      Params dp = Params::Zero(p);
      dp(k) = k == p - 1 ? 1e-7 : h;
      const Eigen::Vector2d plus = b_at(dp);
      dp(k) = -dp(k);
      jb.col(k) = (plus - b_at(dp)) / (2 * std::abs(dp(k)));
    }
    const Eigen::Vector2d b = b_at(Params::Zero(p));
    const double var = noise.sigma_z * noise.sigma_z + b(0) * b(0) * noise.sigma_x * noise.sigma_x;
    Eigen::Matrix2d hth;
    hth << sxx, sx, sx, n;
    fisher += jb.transpose() * (hth / var) * jb;
  }
  const Square full = fisher.inverse();
  Eigen::Matrix<double, 6, 6> out = full.topLeftCorner<6, 6>();
  if (tau_var != nullptr) *tau_var = full(p - 1, p - 1);
  Eigen::Matrix<double, 6, 6> t = Eigen::Matrix<double, 6, 6>::Identity();
  t.topLeftCorner<3, 3>() = truth.flange_T_sensor.rotation;
  return t * out * t.transpose();
}

// Whether the pose history spans the sweeps' still window (12 ms either
// side) at 1 kHz: PLANECAL_POSE_HISTORY 64, the host default; a build
// configured with 16 keeps to 250 and 500 Hz.
bool HistorySpansAThousandHertzWindow() {
  return static_cast<std::int64_t>(kPoseHistory) * 1000 >= 2 * kSweepStillWindowUs + 4000;
}

// A 1 kHz feed with 10 % jitter and 1 um of noise a sample and axis.
void NoisyThousandHertzFeed(SweepConfig* config) {
  config->pose_period_us = 1000;
  config->pose_jitter_us = 100;
  config->pose_sigma_mm = 0.001;
}

// How many of the engine's sweeps carry the speed's deviation moments.
std::size_t SweepsWithSpeedMoments(const Engine<double>& engine) {
  std::size_t with_speed = 0;
  for (std::size_t j = 0; j < engine.capture_count(); ++j) {
    if (engine.capture(j).is_sweep() && engine.sweep(engine.capture(j)).scatter_ee > 0.0) ++with_speed;
  }
  return with_speed;
}

// One seed of the goal's ranges: speed, pose rate, offset drawn per seed.
// The robot's path: the goal's speed ripple and bow by default; a straight
// path at constant speed (the engine's model) with clean = true; the arm's
// joint-space error (SweepConfig::joint_sigma_rad), rad per joint; fast:
// the speed drawn from 80-100 mm/s and the offset from 8-10 ms instead (the
// same draws, mapped); short_turns: sim::SweepLayout's.
struct SeedSetup {
  bool bound = false;        // the Cramer-Rao comparison too
  bool clean = false;        // a straight path at constant speed
  double joint_sigma_rad = 0.0;
  bool fast = false;
  bool short_turns = false;
  double held_sigma_mm = 0.0;   // SweepConfig::held_sigma_mm
  double held_sigma_rad = 0.0;  // SweepConfig::held_sigma_rad
  double tau_scale = 1.0;       // a factor on the drawn offset
  std::size_t plates = 3;       // the scene's plates (PLATES overrides)
};
bool OneSeed(std::uint64_t seed, std::size_t points, Spread* out, const SeedSetup& setup = SeedSetup()) {
  const bool bound = setup.bound, clean = setup.clean, fast = setup.fast, short_turns = setup.short_turns;
  auto scene = std::make_unique<SweepScene>();
  sim::Rng rng(seed);
  SweepConfig config;
  config.noise.points = points;
  config.speed_mm_s = rng.Uniform(20, 100);
  if (fast) config.speed_mm_s = 80 + (config.speed_mm_s - 20) / 4;
  // 1 kHz only where the pose history spans the sweeps' still window.
  const double rates[3] = {250, 500, 1000};
  const int choices = HistorySpansAThousandHertzWindow() ? 3 : 2;
  config.pose_period_us = static_cast<std::int64_t>(1e6 / rates[static_cast<int>(rng.Uniform(0, choices))]);
  config.pose_jitter_us = config.pose_period_us / 10;
  config.time_offset_us = rng.Uniform(0, 10000);
  if (fast) config.time_offset_us = 8000 + config.time_offset_us / 5;
  config.time_offset_us *= setup.tau_scale;
  if (const char* e = std::getenv("TAU_SCALE")) config.time_offset_us *= std::atof(e);
  config.ripple = clean ? 0.0 : 0.002;
  config.path_bow_mm = clean ? 0.0 : 0.005;
  config.joint_sigma_rad = setup.joint_sigma_rad;
  config.held_sigma_mm = setup.held_sigma_mm;
  config.held_sigma_rad = setup.held_sigma_rad;
  if (const char* e = std::getenv("RIPPLE")) config.ripple = std::atof(e);
  if (const char* e = std::getenv("BOW")) config.path_bow_mm = std::atof(e);
  if (const char* e = std::getenv("RIPPLE_PERIOD")) config.ripple_period_s = std::atof(e);
  if (const char* e = std::getenv("ACCEL")) config.accel_mm_s2 = std::atof(e);
  if (const char* e = std::getenv("JITTER")) config.pose_jitter_us = std::atoi(e);
  if (const char* e = std::getenv("POSE_SIGMA")) config.pose_sigma_mm = std::atof(e);
  if (const char* e = std::getenv("JOINT_DEG")) config.joint_sigma_rad = std::atof(e) * kDegToRad;
  if (const char* e = std::getenv("HELD_MM")) config.held_sigma_mm = std::atof(e);
  if (const char* e = std::getenv("HELD_DEG")) config.held_sigma_rad = std::atof(e) * kDegToRad;
  if (const char* e = std::getenv("HELD_PIVOT_MM")) config.held_pivot_mm = std::atof(e);
  sim::SweepLayout layout;
  layout.short_turns = short_turns || (std::getenv("SHORT_TURNS") != nullptr && std::atoi(std::getenv("SHORT_TURNS")) != 0);
  // PLATES, ORIENTATIONS: the study's plates and views a plate (3 and 3).
  const char* plates = std::getenv("PLATES");
  const char* views = std::getenv("ORIENTATIONS");
  if (sim::MakeSweepScene(rng, plates ? static_cast<std::size_t>(std::atoi(plates)) : setup.plates,
                          views ? static_cast<std::size_t>(std::atoi(views)) : 3, config.length_mm, scene.get(),
                          layout) != Status::kOk) {
    return false;
  }
  // CELLSEED: other noise draws on the same scene and path.
  const std::uint64_t cell_seed = std::getenv("CELLSEED") ? seed + std::strtoull(std::getenv("CELLSEED"), nullptr, 10) : seed;
  SweepCell cell(*scene, config, cell_seed);
  if (cell.status() != Status::kOk) return false;
  SessionConfig<double> sc;
  sc.sweeps = true;
  if (const char* e = std::getenv("TOL")) sc.sweep_path_tolerance = std::atof(e);
  if (std::getenv("IGNORE")) sc.engine.pose_noise = PoseNoise::kIgnore;
  SweepRun run;
  Outcomes outcomes;
  RunSweeps(cell, sc, &run, &outcomes);
  ++out->by_status[static_cast<int>(run.solved)];
  EXPECT_EQ(cell.joint_misses(), 0u) << "seed " << seed;
  ++out->n;
  if (run.solved != Status::kOk) {
    std::printf("seed %llu: %s  v %.0f feed %lld tau %.0f: captures %zu sweeps %zu used %zu accel %zu incons %zu\n",
                static_cast<unsigned long long>(seed), StatusName(run.solved), config.speed_mm_s,
                static_cast<long long>(config.pose_period_us), config.time_offset_us, run.captures, run.sweeps,
                run.counts.used, run.counts.by_outcome[static_cast<int>(ProfileOutcome::kAccelerating)],
                run.counts.by_outcome[static_cast<int>(ProfileOutcome::kInconsistent)]);
    if (std::getenv("VERBOSE")) {
      std::printf("  consistency %.3f, pose sigma %.4f mm / %.5f deg, point sigma %.4f mm, worst station %u\n",
                  run.cal.consistency, run.cal.pose_sigma_translation, run.cal.pose_sigma_rotation / kDegToRad,
                  run.cal.point_sigma, run.cal.worst_station_id);
    }
    return true;
  }
  ++out->ok;
  out->pose_t2 += run.cal.pose_sigma_translation * run.cal.pose_sigma_translation;
  out->pose_r2 += run.cal.pose_sigma_rotation * run.cal.pose_sigma_rotation;
  const Transform<double>& truth = scene->cell.flange_T_sensor;
  const double tau_err = run.cal.time_offset * 1e6 - config.time_offset_us;
  out->tau_err2 += tau_err * tau_err;
  if (std::getenv("VERBOSE")) {
    std::printf("seed %llu v %.0f feed %lld tau %.0f: err %.2f sigma %.2f us, sweeps %zu, pose sigma %.4f mm, consistency %.3f\n",
                static_cast<unsigned long long>(seed), config.speed_mm_s, static_cast<long long>(config.pose_period_us),
                config.time_offset_us, tau_err, 1e6 * run.cal.time_offset_sigma, run.sweeps,
                run.cal.pose_sigma_translation, run.cal.consistency);
  }
  out->tau_z2 += tau_err * tau_err / (1e12 * run.cal.time_offset_sigma * run.cal.time_offset_sigma);
  out->tau_z += tau_err / (1e6 * run.cal.time_offset_sigma);
  const Vec3<double> rot = LogSO3<double>(truth.rotation.transpose() * run.cal.flange_T_sensor.rotation);
  const Vec3<double> rot_flange = truth.rotation * rot;
  const Vec3<double> trans = run.cal.flange_T_sensor.translation - truth.translation;
  if (std::getenv("PERSEED")) {  // one line a seed: the weakest axes' error over sigma
    std::printf("perseed %llu v %.1f feed %lld used %zu ry_z %.3f tz_z %.3f ry_sig %.3g tz_sig %.3g tau %.0f tau_z %.3f\n",
                static_cast<unsigned long long>(seed), config.speed_mm_s, static_cast<long long>(config.pose_period_us),
                run.counts.used, rot_flange(1) / run.cal.rotation_sigma(1), trans(2) / run.cal.translation_sigma(2),
                run.cal.rotation_sigma(1), run.cal.translation_sigma(2), config.time_offset_us,
                tau_err / (run.cal.time_offset_sigma * 1e6));
  }
  double worst = std::abs(tau_err) / (1e6 * run.cal.time_offset_sigma);
  for (int a = 0; a < 3; ++a) {
    worst = std::max({worst, std::abs(rot_flange(a)) / run.cal.rotation_sigma(a),
                      std::abs(trans(a)) / run.cal.translation_sigma(a)});
    out->rot_z2[a] += rot_flange(a) * rot_flange(a) / (run.cal.rotation_sigma(a) * run.cal.rotation_sigma(a));
    out->trans_z2[a] += trans(a) * trans(a) / (run.cal.translation_sigma(a) * run.cal.translation_sigma(a));
  }
  out->worst = std::max(out->worst, worst);
  if (worst > 5.0) ++out->beyond_5;
  if (!bound) return true;
  std::vector<bool> used(outcomes.last.size());
  for (std::size_t i = 0; i < used.size(); ++i) used[i] = outcomes.last[i] == ProfileOutcome::kUsed;
  double tau_bound = 0;
  const Eigen::Matrix<double, 6, 6> b = SweepBound(cell, used, &tau_bound);
  out->tau_b2 += tau_bound;
  out->tau_s2 += run.cal.time_offset_sigma * run.cal.time_offset_sigma;
  for (int a = 0; a < 3; ++a) {
    out->rot_e2[a] += rot_flange(a) * rot_flange(a);
    out->trans_e2[a] += trans(a) * trans(a);
    out->rot_b2[a] += b(a, a);
    out->trans_b2[a] += b(3 + a, 3 + a);
    out->rot_s2[a] += run.cal.rotation_sigma(a) * run.cal.rotation_sigma(a);
    out->trans_s2[a] += run.cal.translation_sigma(a) * run.cal.translation_sigma(a);
    out->rot_n2[a] += rot_flange(a) * rot_flange(a) / b(a, a);
    out->trans_n2[a] += trans(a) * trans(a) / b(3 + a, 3 + a);
  }
  Eigen::Matrix<double, 6, 1> e6;
  e6 << rot_flange, trans;
  out->maha += e6.dot(b.inverse() * e6) / 6.0;
  return true;
}

// The goal's study (scripts/sweep-study runs it over 100 seeds), with the
// hand eye's error against the Cramer-Rao bound of the sweep data.
TEST(Sweeps, DISABLED_Study) {
  const char* e = std::getenv("SEEDS");
  const int seeds = e ? std::atoi(e) : 10;
  const char* first = std::getenv("FIRST");  // the first seed (1000)
  const std::uint64_t from = first ? std::strtoull(first, nullptr, 10) : 1000;
  Spread s;
  SeedSetup study;
  study.bound = true;
  study.fast = std::getenv("FAST") != nullptr;  // 80-100 mm/s, 8-10 ms
  for (int k = 0; k < seeds; ++k) {
    ASSERT_TRUE(OneSeed(from + static_cast<std::uint64_t>(k), 100, &s, study));
  }
  const double n = s.ok;
  std::printf("ok %d/%d tau rms %.2f us, tau err/sigma rms %.3f; rot %.3f %.3f %.3f trans %.3f %.3f %.3f\n", s.ok, s.n,
              std::sqrt(s.tau_err2 / n), std::sqrt(s.tau_z2 / n), std::sqrt(s.rot_z2[0] / n), std::sqrt(s.rot_z2[1] / n),
              std::sqrt(s.rot_z2[2] / n), std::sqrt(s.trans_z2[0] / n), std::sqrt(s.trans_z2[1] / n),
              std::sqrt(s.trans_z2[2] / n));
  std::printf("ok beyond 5 sigma (any axis or tau): %d, worst %.2f sigma\n", s.beyond_5, s.worst);
  std::printf("ok pose noise estimated (RMS): %.5f mm, %.6f deg\n", std::sqrt(s.pose_t2 / n),
              std::sqrt(s.pose_r2 / n) / kDegToRad);
  std::printf("ok error over the bound (RMS over RMS): rot %.3f %.3f %.3f trans %.3f %.3f %.3f\n",
              std::sqrt(s.rot_e2[0] / s.rot_b2[0]), std::sqrt(s.rot_e2[1] / s.rot_b2[1]), std::sqrt(s.rot_e2[2] / s.rot_b2[2]),
              std::sqrt(s.trans_e2[0] / s.trans_b2[0]), std::sqrt(s.trans_e2[1] / s.trans_b2[1]),
              std::sqrt(s.trans_e2[2] / s.trans_b2[2]));
  std::printf("ok error in units of the bound, per seed: rot %.3f %.3f %.3f trans %.3f %.3f %.3f, all six %.3f\n",
              std::sqrt(s.rot_n2[0] / n), std::sqrt(s.rot_n2[1] / n), std::sqrt(s.rot_n2[2] / n),
              std::sqrt(s.trans_n2[0] / n), std::sqrt(s.trans_n2[1] / n), std::sqrt(s.trans_n2[2] / n),
              std::sqrt(s.maha / n));
  std::printf("ok sigma over the bound (RMS over RMS): rot %.3f %.3f %.3f trans %.3f %.3f %.3f\n",
              std::sqrt(s.rot_s2[0] / s.rot_b2[0]), std::sqrt(s.rot_s2[1] / s.rot_b2[1]), std::sqrt(s.rot_s2[2] / s.rot_b2[2]),
              std::sqrt(s.trans_s2[0] / s.trans_b2[0]), std::sqrt(s.trans_s2[1] / s.trans_b2[1]),
              std::sqrt(s.trans_s2[2] / s.trans_b2[2]));
  std::printf("ok tau: sigma over the bound %.3f, error over the bound %.3f (RMS over RMS)\n",
              std::sqrt(s.tau_s2 / s.tau_b2), std::sqrt(s.tau_err2 * 1e-12 / s.tau_b2));
}

}  // namespace
}  // namespace planecal

namespace planecal {
namespace {

// Over 12 seeds of the goal's ranges (20-100 mm/s, 250 Hz-1 kHz feeds with
// 10 % jitter, 0-10 ms offsets, 0.2 % speed ripple, a 5 um bow): every
// solve ok, the offset within 3 us RMS (the goal: 20), and the hand eye's
// error over its sigma, pooled over the six axes, within [0.75, 1.30]
// (72 draws: a 15 % error in sigma lies 2.6 standard deviations out).
TEST(Sweeps, OffsetAndHandEyeOverSeeds) {
  Spread s;
  for (std::uint64_t seed = 2000; seed < 2012; ++seed) ASSERT_TRUE(OneSeed(seed, 100, &s));
  EXPECT_EQ(s.ok, s.n);
  const double n = s.ok;
  const double tau_rms = std::sqrt(s.tau_err2 / n);
  double pooled = 0;
  for (int a = 0; a < 3; ++a) pooled += s.rot_z2[a] + s.trans_z2[a];
  const double z = std::sqrt(pooled / (6 * n));
  std::printf("tau rms %.2f us, tau error/sigma %.2f, hand-eye error/sigma %.3f\n", tau_rms, std::sqrt(s.tau_z2 / n), z);
  EXPECT_LT(tau_rms, 3.0);
  EXPECT_GT(z, 0.75);
  EXPECT_LT(z, 1.30);
}

// Under the 0.2 % speed ripple at 80-100 mm/s with offsets of 8-10 ms (the
// goal's edge), the offset is unbiased and its sigma honest over 200
// seeds: its error over sigma averages within 0.25 of 0 (the mean of 200
// draws spreads by 0.07) and its RMS lies within [0.87, 1.13] (5 % spread
// of its own: a sigma 15 % off either way lies 3 spreads out). Measured
// mean 0.02 and RMS 0.96. Without the mean speed's change over the offset
// (SweepMoments::mean_a) the RMS is 1.24; with the sweep's velocity its
// line's own (not scaled to the points' mean speed) mean 2.37, RMS 3.29.
TEST(Sweeps, RippledSweepsGiveAnHonestOffsetSigma) {
  SeedSetup rippled;
  rippled.fast = true;
  Spread s;
  for (std::uint64_t seed = 5000; seed < 5200; ++seed) ASSERT_TRUE(OneSeed(seed, 100, &s, rippled));
  EXPECT_EQ(s.ok, s.n);
  const double z = std::sqrt(s.tau_z2 / s.ok);
  const double mean = s.tau_z / s.ok;
  std::printf("80-100 mm/s, 8-10 ms, 0.2 %% ripple: tau error/sigma mean %.3f, RMS %.3f over %d seeds\n", mean, z,
              s.ok);
  EXPECT_LT(std::abs(mean), 0.25);
  EXPECT_GT(z, 0.87);
  EXPECT_LT(z, 1.13);
}

// A bowed path (5 um across the sweep's line) in the short-turn layout at
// 80-100 mm/s and 8-10 ms, where a profile is its sideways velocity times
// the offset (up to 0.5 um) off the line, along the plate normal more than
// in the study's layout: over 16 seeds every solve ok, and the hand eye's
// error over its sigma, pooled over the six axes (96 draws), below 1.2.
// Measured 1.10; without the sideways velocity's moments 1.47.
TEST(Sweeps, BowedPathOverTheOffsetIsModelled) {
  SeedSetup bowed;
  bowed.fast = true;
  bowed.short_turns = true;
  Spread s;
  for (std::uint64_t seed = 3100; seed < 3116; ++seed) {
    ASSERT_TRUE(OneSeed(seed, 100, &s, bowed));
  }
  EXPECT_EQ(s.ok, s.n);
  const double n = s.ok;
  double pooled = 0;
  for (int a = 0; a < 3; ++a) pooled += s.rot_z2[a] + s.trans_z2[a];
  const double z = std::sqrt(pooled / (6 * n));
  std::printf("bowed path, short turns, 80-100 mm/s: hand-eye error/sigma %.3f\n", z);
  EXPECT_LT(z, 1.2);
}

// The arm's error in joint space, 0.0015 degrees a joint, held over each
// sweep (its kinematic error): its rotation turns the reported path, which
// the drift row's variance carries (engine_refine.cc). Every solve is ok or
// refused by name, and no ok result lies beyond 5 sigma. Over 800 seeds
// (JOINT_DEG=0.0015 SEEDS=400 ./scripts/sweep-study, and with FIRST=1400)
// 638 were ok, 161 weak_geometry and 1 inconsistent_data, none beyond 5
// sigma (worst 4.65).
TEST(Sweeps, JointSpaceErrorIsRefusedOrHonest) {
  SeedSetup joint;
  joint.joint_sigma_rad = 0.0015 * kDegToRad;
  Spread s;
  for (std::uint64_t seed = 2000; seed < 2012; ++seed) {
    ASSERT_TRUE(OneSeed(seed, 100, &s, joint));
  }
  const int named = s.Named();
  std::printf("joint-space error: %d ok, %d inconsistent_data, %d weak_geometry of %d; worst ok %.2f sigma\n",
              s.by_status[static_cast<int>(Status::kOk)], s.by_status[static_cast<int>(Status::kInconsistentData)],
              s.by_status[static_cast<int>(Status::kWeakGeometry)], s.n, s.worst);
  EXPECT_EQ(named, s.n);
  EXPECT_EQ(s.beyond_5, 0);
}

// The same error on five plates (docs/method.md, "Sweeps": honest on three
// and on five plates over 400 seeds and more, where blocks of 100 seeds
// scatter by up to 0.29 on one axis). 36 seeds: at least 30 ok, the others
// refused by name, none beyond 5 sigma, and the error over sigma pooled
// over the translation's three axes and over the rotation's and the
// offset's four each within [0.85, 1.15]. Measured
// (PLATES=5 JOINT_DEG=0.0015 SEEDS=36 FIRST=5000 ./scripts/sweep-study):
// 33 ok, translation 1.06, rotation and offset 1.00, worst 2.79 sigma.
// Without the pose error's weighting (IGNORE=1) no seed of the first 12 is
// ok (inconsistent_data). The same seeds on three plates give 1.12 and
// 1.11, inside the band. On these 36 seeds a sigma 15 % optimistic would
// give 1.22 and fail, but the scatter from seed block to seed block means
// another 36 seeds could hide it: the study's 400-seed rows are what show
// the sigma honest. A sigma 15 % conservative (0.92) passes here;
// SigmaIsTheBoundOnAStraightPath holds the sigma to the bound from below.
TEST(Sweeps, JointSpaceErrorOnFivePlatesIsHonest) {
  SeedSetup joint;
  joint.joint_sigma_rad = 0.0015 * kDegToRad;
  joint.plates = 5;
  Spread s;
  for (std::uint64_t seed = 5000; seed < 5036; ++seed) ASSERT_TRUE(OneSeed(seed, 100, &s, joint));
  const int named = s.Named();
  EXPECT_EQ(named, s.n);
  ASSERT_GE(s.ok, 30);
  EXPECT_EQ(s.beyond_5, 0);
  const double n = s.ok;
  const double trans = std::sqrt((s.trans_z2[0] + s.trans_z2[1] + s.trans_z2[2]) / (3 * n));
  const double rot_tau = std::sqrt((s.rot_z2[0] + s.rot_z2[1] + s.rot_z2[2] + s.tau_z2) / (4 * n));
  std::printf("joint-space error, five plates: %d ok of %d; error/sigma translation %.3f, rotation and offset %.3f\n",
              s.ok, s.n, trans, rot_tau);
  EXPECT_GT(trans, 0.85);
  EXPECT_LT(trans, 1.15);
  EXPECT_GT(rot_tau, 0.85);
  EXPECT_LT(rot_tau, 1.15);
}

// A pose error in the engine's own model (SweepConfig::held_sigma_*: 12 um
// and 0.0008 degrees per axis, held over each sweep, the rotation turning
// the path too): the solve estimates its levels and weighs the sweeps by
// them. Over 24 seeds each level is estimated within 10 % (RMS over the
// seeds), and the hand eye's and the offset's errors over their sigmas,
// pooled (168 draws), lie within [0.85, 1.15]; every solve is ok or
// weak_geometry. Measured over 400 seeds (HELD_MM=0.012 HELD_DEG=0.0008
// SEEDS=400 ./scripts/sweep-study): 378 ok, 22 weak_geometry; levels
// 0.01154 mm and 0.000802 degrees; error over sigma 0.90-1.04 per axis,
// tau's 0.99. A level that the solve under-estimates is caught by the
// goodness-of-fit scaling of the covariance, not by this test.
TEST(Sweeps, HeldPoseErrorIsEstimatedAndHonest) {
  SeedSetup held;
  held.held_sigma_mm = 0.012;
  held.held_sigma_rad = 0.0008 * kDegToRad;
  Spread s;
  for (std::uint64_t seed = 4000; seed < 4024; ++seed) ASSERT_TRUE(OneSeed(seed, 100, &s, held));
  const double n = s.ok;
  ASSERT_GE(s.ok, 18);
  EXPECT_EQ(s.ok + s.by_status[static_cast<int>(Status::kWeakGeometry)], s.n);
  const double level_t = std::sqrt(s.pose_t2 / n) / held.held_sigma_mm;
  const double level_r = std::sqrt(s.pose_r2 / n) / held.held_sigma_rad;
  double pooled = s.tau_z2;
  for (int a = 0; a < 3; ++a) pooled += s.rot_z2[a] + s.trans_z2[a];
  const double z = std::sqrt(pooled / (7 * n));
  std::printf("held pose error: %d ok of %d; levels over the truth %.3f %.3f; error/sigma pooled %.3f, tau %.3f\n",
              s.ok, s.n, level_t, level_r, z, std::sqrt(s.tau_z2 / n));
  EXPECT_GT(level_t, 0.90);
  EXPECT_LT(level_t, 1.10);
  EXPECT_GT(level_r, 0.90);
  EXPECT_LT(level_r, 1.10);
  EXPECT_GT(z, 0.85);
  EXPECT_LT(z, 1.15);
}

// On a straight path at constant speed (the engine's model) the reported
// sigma is the Cramer-Rao bound of the sweep data (SweepBound, independent
// of the engine) within a few per cent on every axis, over 24 seeds: a
// sigma 15 % off in either direction fails, whatever the draws; tau's sigma
// too (measured 1.08). The errors
// over their sigma, pooled over the six axes (144 draws, 6 % spread of
// their own), lie within [0.80, 1.20]. Measured over 400 seeds
// (scripts/sweep-study with RIPPLE=0 BOW=0 JITTER=0): sigma over the bound
// 1.03-1.07 per axis, error over sigma 0.97-1.09.
TEST(Sweeps, SigmaIsTheBoundOnAStraightPath) {
  SeedSetup straight;
  straight.bound = true;
  straight.clean = true;
  Spread s;
  for (std::uint64_t seed = 3000; seed < 3024; ++seed) ASSERT_TRUE(OneSeed(seed, 100, &s, straight));
  EXPECT_EQ(s.ok, s.n);
  const double n = s.ok;
  double pooled = 0;
  for (int a = 0; a < 3; ++a) {
    const double rot = std::sqrt(s.rot_s2[a] / s.rot_b2[a]);
    const double trans = std::sqrt(s.trans_s2[a] / s.trans_b2[a]);
    std::printf("axis %d: sigma over the bound rotation %.3f translation %.3f\n", a, rot, trans);
    EXPECT_GT(rot, 0.95);
    EXPECT_LT(rot, 1.12);
    EXPECT_GT(trans, 0.95);
    EXPECT_LT(trans, 1.12);
    pooled += s.rot_z2[a] + s.trans_z2[a];
  }
  const double z = std::sqrt(pooled / (6 * n));
  const double tau = std::sqrt(s.tau_s2 / s.tau_b2);
  std::printf("hand-eye error/sigma %.3f, tau rms %.2f us, tau sigma over the bound %.3f\n", z,
              std::sqrt(s.tau_err2 / n), tau);
  EXPECT_GT(tau, 0.95);
  EXPECT_LT(tau, 1.12);
  EXPECT_GT(z, 0.80);
  EXPECT_LT(z, 1.20);
  EXPECT_LT(std::sqrt(s.tau_err2 / n), 3.0);
}

// Sweeps that all move away from their plates cannot tell the offset from
// the plates' offsets: weak geometry, named as the time offset's.
TEST(Sweeps, OneDirectionIsWeakGeometry) {
  auto scene = std::make_unique<SweepScene>();
  sim::Rng rng(7);
  SweepConfig config;
  config.noise.points = 100;
  ASSERT_EQ(sim::MakeSweepScene(rng, 3, 3, config.length_mm, scene.get(), sim::SweepLayout{false}), Status::kOk);
  SweepCell cell(*scene, config, 7);
  SessionConfig<double> sc;
  sc.sweeps = true;
  SweepRun run;
  RunSweeps(cell, sc, &run);
  EXPECT_EQ(run.sweeps, 36u);
  EXPECT_EQ(run.solved, Status::kWeakGeometry) << StatusName(run.solved) << " after " << run.cal.iterations
                                               << " iterations, converged " << run.cal.converged << ", tau sigma "
                                               << run.cal.time_offset_sigma;
  EXPECT_TRUE(run.cal.time_offset_weak);
}

// Which profiles a session used: each used one must be a constant-velocity
// profile of the simulation (no ramp: the ramps are kAccelerating).
class UseRecorder final : public SessionObserver<double> {
 public:
  void OnProfile(std::uint32_t sequence, ProfileOutcome outcome, const LineFit<double>&, std::size_t) override {
    if (sequence >= outcome_.size()) outcome_.resize(sequence + 1, ProfileOutcome::kFitFailed);
    outcome_[sequence] = outcome;
  }
  std::vector<ProfileOutcome> outcome_;
};

TEST(Sweeps, RampsAreAcceleratingAndNeverUsed) {
  auto scene = std::make_unique<SweepScene>();
  sim::Rng rng(9);
  SweepConfig config;
  config.noise.points = 100;
  config.time_offset_us = 8000;  // the sweep's last 8 ms stamped in its constant phase were taken in the ramp
  ASSERT_EQ(sim::MakeSweepScene(rng, 3, 3, config.length_mm, scene.get()), Status::kOk);
  SweepCell cell(*scene, config, 9);
  SessionConfig<double> sc;
  sc.sweeps = true;
  SweepRun run;
  UseRecorder uses;
  RunSweeps(cell, sc, &run, &uses);
  ASSERT_EQ(uses.outcome_.size(), cell.profile_count());
  std::size_t used = 0, in_ramp_used = 0, accelerating = 0;
  for (std::size_t i = 0; i < cell.profile_count(); ++i) {
    const sim::SweepProfileInfo info = cell.Profile(i);
    if (uses.outcome_[i] == ProfileOutcome::kAccelerating) ++accelerating;
    if (uses.outcome_[i] != ProfileOutcome::kUsed) continue;
    ++used;
    if (!info.constant_velocity) ++in_ramp_used;  // taken (true time) in a ramp
  }
  EXPECT_EQ(in_ramp_used, 0u);
  EXPECT_GT(used, cell.profile_count() / 2);
  EXPECT_EQ(accelerating, run.counts.by_outcome[static_cast<int>(ProfileOutcome::kAccelerating)]);
  EXPECT_EQ(used + run.counts.rejected, cell.profile_count());
  EXPECT_EQ(run.solved, Status::kOk);
  EXPECT_NEAR(run.cal.time_offset * 1e6, config.time_offset_us, 5.0);
}

// Without sweeps on, the contract's motion rule holds: every moving profile
// is rejected as moving, nothing is pooled.
TEST(Sweeps, WithoutSweepsMovingProfilesAreRejected) {
  auto scene = std::make_unique<SweepScene>();
  sim::Rng rng(11);
  SweepConfig config;
  config.noise.points = 60;
  ASSERT_EQ(sim::MakeSweepScene(rng, 1, 1, config.length_mm, scene.get()), Status::kOk);
  SweepCell cell(*scene, config, 11);
  SweepRun run;
  RunSweeps(cell, SessionConfig<double>(), &run);
  EXPECT_EQ(run.sweeps, 0u);
  EXPECT_GT(run.counts.by_outcome[static_cast<int>(ProfileOutcome::kRobotMoving)], cell.profile_count() * 9 / 10);
  EXPECT_EQ(run.counts.by_outcome[static_cast<int>(ProfileOutcome::kAccelerating)], 0u);
}

// A sweep costs the engine one capture and its sweep part: less than two
// still captures, in float and double.
TEST(Sweeps, ASweepCostsLessThanTwoStillCaptures) {
  EXPECT_LE(sizeof(Capture<float>) + sizeof(SweepPart<float>), 2 * sizeof(Capture<float>));
  EXPECT_LE(sizeof(Capture<double>) + sizeof(SweepPart<double>), 2 * sizeof(Capture<double>));
  EXPECT_EQ(sizeof(Capture<float>), 60u);
}

// AddSweep refuses what it cannot hold and changes nothing then.
TEST(Sweeps, EngineRefusesBadSweeps) {
  auto engine = std::make_unique<Engine<double>>();
  Transform<double> pose;
  pose.rotation = Mat3<double>::Identity();
  pose.translation = Vec3<double>(500, 0, 300);
  SweepMoments m;
  Moments<double> profile;
  for (int i = 0; i < 20; ++i) profile.Add(i - 10.0, 100.0 + 0.1 * i + (i % 2 ? 0.01 : -0.01));
  m.AddProfile(profile, 0.0);
  EXPECT_EQ(engine->AddSweep(0, pose, Vec3<double>(10, 0, 0), m), Status::kBadInput);  // no spread in time
  m.AddProfile(profile, 0.01);
  EXPECT_EQ(engine->AddSweep(0, pose, Vec3<double>(NAN, 0, 0), m), Status::kBadInput);
  {
    SweepMoments along = m;  // a sideways direction along the velocity
    along.sideways = Vec3<double>(1, 0, 0);
    EXPECT_EQ(engine->AddSweep(0, pose, Vec3<double>(10, 0, 0), along), Status::kBadInput);
    along.sideways = Vec3<double>(0, NAN, 0);
    EXPECT_EQ(engine->AddSweep(0, pose, Vec3<double>(10, 0, 0), along), Status::kBadInput);
  }
  EXPECT_EQ(engine->capture_count(), 0u);
  for (std::size_t k = 0; k < kMaxSweeps; ++k) ASSERT_EQ(engine->AddSweep(0, pose, Vec3<double>(10, 0, 0), m), Status::kOk);
  EXPECT_EQ(engine->AddSweep(0, pose, Vec3<double>(10, 0, 0), m), Status::kCapacityExceeded);
  EXPECT_EQ(engine->capture_count(), kMaxSweeps);
  EXPECT_EQ(engine->sweep_count(), kMaxSweeps);
  EXPECT_TRUE(engine->capture(0).is_sweep());
}

// The cell's profiles through a float session: its solve ok, with the
// double solve's sweeps (sweeps), offset within half its sigma (plus 0.2
// us), the same offset sigma within 5 % and the hand eye within half its
// sigma.
void ExpectFloatMatches(const SweepCell& cell, const Calibration<double>& cal, std::size_t sweeps) {
  static std::vector<PendingProfile<float>> pending(256);
  SessionConfig<float> fc;
  fc.sweeps = true;
  auto session = std::make_unique<Session<float>>(Span<PendingProfile<float>>(pending.data(), pending.size()), fc);
  std::vector<ProfilePoint<float>> buffer(cell.config().noise.points);
  ASSERT_EQ(sim::FeedSweeps<float>(cell, session.get(), Span<ProfilePoint<float>>(buffer.data(), buffer.size())),
            Status::kOk);
  Calibration<float> cal_f;
  ASSERT_EQ(session->Solve(&cal_f), Status::kOk);
  EXPECT_EQ(session->engine().sweep_count(), sweeps);
  EXPECT_NEAR(cal_f.time_offset * 1e6, cal.time_offset * 1e6, 0.5 * cal.time_offset_sigma * 1e6 + 0.2);
  EXPECT_NEAR(cal_f.time_offset_sigma / cal.time_offset_sigma, 1.0, 0.05);
  EXPECT_LT(RotationAngle<double>(cal_f.flange_T_sensor.rotation.cast<double>(), cal.flange_T_sensor.rotation),
            0.5 * cal.rotation_sigma.norm());
  EXPECT_LT((cal_f.flange_T_sensor.translation.cast<double>() - cal.flange_T_sensor.translation).norm(),
            0.5 * cal.translation_sigma.norm());
}

// The float engine estimates the offset as the double one does.
TEST(Sweeps, FloatMatchesDouble) {
  auto scene = std::make_unique<SweepScene>();
  sim::Rng rng(13);
  SweepConfig config;
  config.noise.points = 100;
  ASSERT_EQ(sim::MakeSweepScene(rng, 3, 3, config.length_mm, scene.get()), Status::kOk);
  SweepCell cell(*scene, config, 13);
  SweepRun run;
  SessionConfig<double> sc;
  sc.sweeps = true;
  RunSweeps(cell, sc, &run);
  ASSERT_EQ(run.solved, Status::kOk);
  ExpectFloatMatches(cell, run.cal, run.sweeps);
}

}  // namespace
}  // namespace planecal

namespace planecal {
namespace {

// Robot time for the same sigma: the seed's stop-and-go protocol (7 plates
// x 10 still poses, 5 profiles of 640 points a pose) against a sweep
// protocol (plates x orientations x 4 sweeps of length_mm at 100 mm/s, 400
// points a profile at 500 Hz), both timed with the sweep simulation's
// motion: 200 mm/s or 1 rad/s between poses, 0.1 s still before and after
// each still pose, 0.02 s at each end of a sweep, profiles at 500 Hz. Means
// over the seeds of the robot time and of each solve's weakest sigmas, and
// the seeds whose sweep solve was refused or had a weakest sigma above the
// stop-and-go solve's of the same seed.
struct ProtocolTimes {
  double seed_time = 0, sweep_time = 0;
  double seed_rot = 0, seed_trans = 0, sweep_rot = 0, sweep_trans = 0;  // rad, mm
  int refused = 0, larger_sigma = 0;
  double worst_ratio = 0;  // the largest of a seed's sweep sigma over its stop-and-go sigma
};

ProtocolTimes MeasureProtocolTimes(int seeds, std::size_t plates, std::size_t orientations, double length_mm,
                                   bool short_turns) {
  ProtocolTimes out;
  for (int k = 0; k < seeds; ++k) {
    sim::Rng rng(500 + static_cast<std::uint64_t>(k));
    auto still = std::make_unique<sim::Scene>();
    EXPECT_EQ(sim::MakeSeedProtocolScene(rng, 7, still.get()), Status::kOk);
    sim::SensorNoise noise;
    noise.points = 640;
    std::vector<ProfilePoint<double>> buffer(noise.points);
    auto engine = std::make_unique<Engine<double>>();
    EXPECT_EQ(sim::FeedScene<double>(*still, noise, 5, rng, Span<ProfilePoint<double>>(buffer.data(), buffer.size()),
                                     engine.get()),
              Status::kOk);
    Calibration<double> cal;
    EXPECT_EQ(engine->Solve(&cal), Status::kOk);
    double t = 0.1;
    for (std::size_t j = 0; j < still->capture_count; ++j) {
      if (j > 0) {
        const Transform<double>& a = still->captures[j - 1].base_T_flange;
        const Transform<double>& b = still->captures[j].base_T_flange;
        t += std::max((b.translation - a.translation).norm() / 200.0, RotationAngle<double>(a.rotation, b.rotation)) +
             0.2;
      }
      t += 5 * 0.002;
    }
    out.seed_time += (t + 0.1) / seeds;
    out.seed_rot += cal.weakest_rotation_sigma / seeds;
    out.seed_trans += cal.weakest_translation_sigma / seeds;

    auto scene = std::make_unique<SweepScene>();
    SweepConfig config;
    config.noise.points = 400;
    config.speed_mm_s = 100;
    config.length_mm = length_mm;
    config.dwell_s = 0.02;  // a sweep needs no settling: its ramps are the profiler's to reject
    config.ripple = 0.002;
    config.path_bow_mm = 0.005;
    if (const char* e = std::getenv("RIPPLE")) config.ripple = std::atof(e);
    if (const char* e = std::getenv("BOW")) config.path_bow_mm = std::atof(e);
  if (const char* e = std::getenv("RIPPLE_PERIOD")) config.ripple_period_s = std::atof(e);
    if (const char* e = std::getenv("TAU")) config.time_offset_us = std::atof(e);
    EXPECT_EQ(sim::MakeSweepScene(rng, plates, orientations, config.length_mm, scene.get(),
                                  sim::SweepLayout{true, short_turns}),
              Status::kOk);
    SweepCell cell(*scene, config, 500 + static_cast<std::uint64_t>(k));
    SessionConfig<double> sc;
    sc.sweeps = true;
    SweepRun run;
    RunSweeps(cell, sc, &run);
    EXPECT_EQ(run.solved, Status::kOk) << StatusName(run.solved) << " sweeps " << run.sweeps;
    out.refused += run.solved == Status::kOk ? 0 : 1;
    out.larger_sigma += run.solved == Status::kOk && (run.cal.weakest_rotation_sigma > cal.weakest_rotation_sigma ||
                                                      run.cal.weakest_translation_sigma > cal.weakest_translation_sigma)
                            ? 1
                            : 0;
    out.sweep_time += cell.duration_s() / seeds;
    if (run.solved != Status::kOk) continue;
    out.sweep_rot += run.cal.weakest_rotation_sigma;
    out.sweep_trans += run.cal.weakest_translation_sigma;
    if (std::getenv("PERSEED")) {
      std::printf("perseed %d: weakest sigma of the sweeps over the stop-and-go's: rot %.3f trans %.3f\n", k,
                  run.cal.weakest_rotation_sigma / cal.weakest_rotation_sigma,
                  run.cal.weakest_translation_sigma / cal.weakest_translation_sigma);
    }
    out.worst_ratio = std::max({out.worst_ratio, run.cal.weakest_rotation_sigma / cal.weakest_rotation_sigma,
                                run.cal.weakest_translation_sigma / cal.weakest_translation_sigma});
  }
  if (seeds > out.refused) {
    out.sweep_rot /= seeds - out.refused;
    out.sweep_trans /= seeds - out.refused;
  }
  std::printf("stop-and-go: %.1f s robot time, weakest sigma %.5f deg / %.4f mm\n", out.seed_time,
              out.seed_rot / kDegToRad, out.seed_trans);
  std::printf("sweeps (%zu plates x %zu orientations%s x 4 of %.0f mm): %.1f s robot time, weakest sigma %.5f deg / "
              "%.4f mm; %d refused, %d with a larger sigma (at most %.2f times)\n",
              plates, orientations, short_turns ? " in short turns" : "", length_mm, out.sweep_time,
              out.sweep_rot / kDegToRad, out.sweep_trans, out.refused, out.larger_sigma, out.worst_ratio);
  return out;
}

// The goal: with a plate's orientations in short turns (sim::SweepLayout),
// 2 plates x 3 orientations x 4 sweeps of 20 mm take under a third of the
// stop-and-go protocol's robot time for a smaller weakest sigma. Over 100
// seeds (scripts/sweep-study, SHORT_TURNS=1 PLATES=2): 13.8 s of 43.8, the
// mean sigma under a third, one seed's translation sigma 1.11 times the
// stop-and-go one's; the random-roll layout of the same sweeps takes 0.39
// of the time and 2 seeds are refused. Here the means over five seeds.
TEST(Sweeps, ShortTurnsTakeAThirdOfTheStopAndGoTime) {
  const ProtocolTimes t = MeasureProtocolTimes(5, 2, 3, 20, true);
  EXPECT_LT(t.sweep_time, t.seed_time / 3);
  EXPECT_EQ(t.refused, 0);
  EXPECT_LT(t.sweep_rot, t.seed_rot);
  EXPECT_LT(t.sweep_trans, t.seed_trans);
}

// A sweep's profiles are stamped tau before they were taken, when the
// flange had moved (1 + e) |v| tau further, e its speed's deviation: with
// a 0.2 % speed ripple at 10 Hz and a 3 ms offset, sweeps of 15 mm at 100
// mm/s (one ripple period) were refused inconsistent_data in 100 of 100
// seeds while e was not modelled. Three seeds, every one ok now.
TEST(Sweeps, SpeedRippleOverTheOffsetIsModelled) {
  const ProtocolTimes t = MeasureProtocolTimes(3, 2, 3, 15, true);
  EXPECT_EQ(t.refused, 0);
}

// The session hands the engine a sweep's speed moments when the speed
// varies (a 0.2 % ripple at 10 Hz: every sweep), not when it is the pose
// feed's noise (0.5 um a sample on a constant-speed path: none); and the
// float solve, which then re-expresses its sweeps at its own offset, agrees
// with the double one.
TEST(Sweeps, SpeedMomentsOnlyForASmoothSpeed) {
  auto scene = std::make_unique<SweepScene>();
  sim::Rng rng(17);
  SweepConfig config;
  config.noise.points = 100;
  config.speed_mm_s = 100;
  ASSERT_EQ(sim::MakeSweepScene(rng, 3, 3, config.length_mm, scene.get()), Status::kOk);
  static std::vector<PendingProfile<double>> pending(256);
  std::vector<ProfilePoint<double>> buffer(config.noise.points);
  SessionConfig<double> sc;
  sc.sweeps = true;
  for (int noisy = 0; noisy < 2; ++noisy) {
    SweepConfig c = config;
    c.ripple = noisy ? 0.0 : 0.002;
    c.pose_sigma_mm = noisy ? 0.0005 : 0.0;
    SweepCell cell(*scene, c, 17);
    auto session = std::make_unique<Session<double>>(Span<PendingProfile<double>>(pending.data(), pending.size()), sc);
    ASSERT_EQ(sim::FeedSweeps<double>(cell, session.get(), Span<ProfilePoint<double>>(buffer.data(), buffer.size())),
              Status::kOk);
    const Engine<double>& engine = session->engine();
    EXPECT_GE(engine.sweep_count(), 30u) << noisy;
    EXPECT_EQ(SweepsWithSpeedMoments(engine), noisy ? 0u : engine.sweep_count()) << noisy;
    Calibration<double> cal;
    ASSERT_EQ(session->Solve(&cal), Status::kOk) << noisy;
    if (!noisy) ExpectFloatMatches(cell, cal, engine.sweep_count());
  }
}

// A 1 kHz pose feed with 1 um of noise a sample and axis: two neighbouring
// samples' velocity is 1.4 mm/s off, so a velocity from them made every
// profile of every seed kAccelerating (too_few_profiles); the least-squares
// velocity over the samples within kSweepVelocityHalfWidthUs makes the
// sweeps, and the offset and hand eye come out within their sigmas.
TEST(Sweeps, ANoisyThousandHertzFeedMakesSweeps) {
  if (!HistorySpansAThousandHertzWindow()) GTEST_SKIP() << "the pose history does not span the still window at 1 kHz";
  auto scene = std::make_unique<SweepScene>();
  sim::Rng rng(23);
  SweepConfig config;
  config.noise.points = 100;
  config.speed_mm_s = 80;
  NoisyThousandHertzFeed(&config);
  config.time_offset_us = 6000;
  ASSERT_EQ(sim::MakeSweepScene(rng, 3, 3, config.length_mm, scene.get()), Status::kOk);
  SweepCell cell(*scene, config, 23);
  SessionConfig<double> sc;
  sc.sweeps = true;
  SweepRun run;
  RunSweeps(cell, sc, &run);
  EXPECT_EQ(run.sweeps, 36u);
  ASSERT_EQ(run.solved, Status::kOk) << StatusName(run.solved);
  EXPECT_LT(std::abs(run.cal.time_offset * 1e6 - config.time_offset_us), 4.0 * run.cal.time_offset_sigma * 1e6);
  const Transform<double>& truth = scene->cell.flange_T_sensor;
  EXPECT_LT(RotationAngle<double>(run.cal.flange_T_sensor.rotation, truth.rotation),
            4.0 * run.cal.rotation_sigma.norm());
  EXPECT_LT((run.cal.flange_T_sensor.translation - truth.translation).norm(), 4.0 * run.cal.translation_sigma.norm());
}

// The speed's deviation under a noisy feed: a 0.2 % ripple at 100 mm/s
// and a 1 kHz feed with 1 um a sample. The velocity fits' own noise (about
// 0.05 mm/s) is below the ripple (0.2 mm/s), so every sweep carries the
// speed moments, and the solve is ok with the offset within 4 sigma.
TEST(Sweeps, SpeedMomentsThroughANoisyFeed) {
  if (!HistorySpansAThousandHertzWindow()) GTEST_SKIP() << "the pose history does not span the still window at 1 kHz";
  auto scene = std::make_unique<SweepScene>();
  sim::Rng rng(29);
  SweepConfig config;
  config.noise.points = 100;
  config.speed_mm_s = 100;
  config.ripple = 0.002;
  NoisyThousandHertzFeed(&config);
  ASSERT_EQ(sim::MakeSweepScene(rng, 3, 3, config.length_mm, scene.get()), Status::kOk);
  SweepCell cell(*scene, config, 29);
  static std::vector<PendingProfile<double>> pending(256);
  std::vector<ProfilePoint<double>> buffer(config.noise.points);
  SessionConfig<double> sc;
  sc.sweeps = true;
  auto session = std::make_unique<Session<double>>(Span<PendingProfile<double>>(pending.data(), pending.size()), sc);
  ASSERT_EQ(sim::FeedSweeps<double>(cell, session.get(), Span<ProfilePoint<double>>(buffer.data(), buffer.size())),
            Status::kOk);
  const Engine<double>& engine = session->engine();
  EXPECT_GE(engine.sweep_count(), 34u);  // of 36 (measured: 35)
  EXPECT_EQ(SweepsWithSpeedMoments(engine), engine.sweep_count());
  Calibration<double> cal;
  ASSERT_EQ(session->Solve(&cal), Status::kOk);
  EXPECT_LT(std::abs(cal.time_offset * 1e6 - config.time_offset_us), 4.0 * cal.time_offset_sigma * 1e6);
}

// scripts/sweep-study: SEEDS, and PLATES, ORIENTATIONS and LENGTH_MM the
// sweep protocol (3 x 3 x 4 sweeps of 20 mm unless set); SHORT_TURNS=1
// its orientations in short turns.
TEST(Sweeps, DISABLED_ProtocolTime) {
  const auto env = [](const char* name, double fallback) {
    return std::getenv(name) ? std::atof(std::getenv(name)) : fallback;
  };
  MeasureProtocolTimes(static_cast<int>(env("SEEDS", 10)), static_cast<std::size_t>(env("PLATES", 3)),
                       static_cast<std::size_t>(env("ORIENTATIONS", 3)),
                       env("LENGTH_MM", 20), env("SHORT_TURNS", 0) != 0);
}

}  // namespace
}  // namespace planecal

namespace planecal {
namespace {

// The C interface calibrates from sweeps too: the demo's kind of scene (2
// plates x 3 wrist orientations x 4 sweeps at 50 mm/s with ramps, 250 Hz
// poses with jitter, 100-point profiles at 250 Hz 3 ms behind the feed),
// fed sample by sample and profile by profile as firmware would.
TEST(Sweeps, CApiEstimatesTheTimeOffset) {
  auto scene = std::make_unique<SweepScene>();
  sim::Rng rng(11);
  SweepConfig config;
  config.noise.points = 100;
  config.profile_period_us = 4000;
  config.pose_jitter_us = 400;
  config.ripple = 0.002;
  ASSERT_EQ(sim::MakeSweepScene(rng, 2, 3, config.length_mm, scene.get()), Status::kOk);
  const SweepCell cell(*scene, config, 11);
  ASSERT_EQ(cell.status(), Status::kOk);

  planecal_config c;
  ASSERT_EQ(planecal_default_config(&c), PLANECAL_OK);
  c.sweeps = 1;
  std::vector<std::uint64_t> storage(planecal_session_storage_size() / 8 + 1);
  planecal_session* s = nullptr;
  ASSERT_EQ(planecal_session_init_config(storage.data(), storage.size() * 8, &c, &s), PLANECAL_OK);
  std::vector<ProfilePoint<float>> profile(config.noise.points);
  const Span<ProfilePoint<float>> out(profile.data(), profile.size());
  std::size_t k = 0, i = 0;
  std::uint32_t station = 0xFFFFFFFFu;
  while (k < cell.sample_count() || i < cell.profile_count()) {
    if (i >= cell.profile_count() || (k < cell.sample_count() && cell.Sample(k).t_us <= cell.Profile(i).t_us)) {
      const PoseSample<double> d = cell.Sample(k++);
      const Eigen::Quaterniond q(d.base_T_flange.rotation);
      const double wxyz[4] = {q.w(), q.x(), q.y(), q.z()};
      ASSERT_EQ(planecal_add_pose(s, d.t_us, d.base_T_flange.translation.data(), wxyz), PLANECAL_OK);
      continue;
    }
    const sim::SweepProfileInfo info = cell.Profile(i);
    if (info.station != station) {
      ASSERT_EQ(planecal_set_station(s, info.station), PLANECAL_OK);
      station = info.station;
    }
    ASSERT_EQ(cell.RenderProfile<float>(i++, out), Status::kOk);
    static_assert(sizeof(planecal_point) == sizeof(ProfilePoint<float>), "the C point is two floats");
    ASSERT_EQ(planecal_add_profile(s, info.t_us, reinterpret_cast<const planecal_point*>(profile.data()), profile.size()),
              PLANECAL_OK);
  }
  planecal_result r;
  ASSERT_EQ(planecal_solve(s, &r), PLANECAL_OK);
  EXPECT_EQ(r.sweeps, r.captures);  // every capture a sweep
  EXPECT_GE(r.sweeps, 12u);
  EXPECT_EQ(r.time_offset_weak, 0u);
  EXPECT_GT(r.time_offset_sigma_us, 0.0);
  EXPECT_LT(r.time_offset_sigma_us, 20.0);
  EXPECT_LT(std::abs(r.time_offset_us - config.time_offset_us), 4 * r.time_offset_sigma_us + 1.0);
  const Transform<double>& truth = scene->cell.flange_T_sensor;
  for (int a = 0; a < 3; ++a) {
    EXPECT_LT(std::abs(r.translation_mm[a] - truth.translation(a)), 5 * r.translation_sigma_mm[a] + 1e-3) << a;
  }
  std::printf("C API sweeps: %u sweeps, time offset %.1f us (1-sigma %.1f us), truth %.1f us\n", r.sweeps,
              r.time_offset_us, r.time_offset_sigma_us, config.time_offset_us);
}

}  // namespace
}  // namespace planecal
