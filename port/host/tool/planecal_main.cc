// planecal: the host tool of docs/session-format.md (simulate, calibrate,
// verify). One JSON object on stdout with --json; logs on stderr; exit 0
// when calibrated, 2 for input that cannot be read, 3 when the data cannot
// determine the hand-eye transform.
#include <CLI/CLI.hpp>
#include <Eigen/Eigenvalues>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>

#include "planecal/session.h"
#include "planecal_sim/cell.h"
#include "byte_stream.h"
#include "commands.h"
#include "import.h"
#include "plan_command.h"
#include "report.h"
#include "spheres.h"
#include "planecal_sim/sphere_sim.h"
#include "planecal_sim/sweep_sim.h"
#include "session_file.h"

namespace planecal::tool {
namespace {

// The sphere scenes (docs/validation.md): balls seen from still poses,
// with the seed scenarios' hand-eye transform and an HP3-class robot
// (0.01 mm / 0.001 degrees a pose).
int SimulateSpheres(const std::string& scenario, std::uint64_t seed, std::size_t points, std::size_t per_capture,
                    double noise_mm, double noise_deg, const std::string& out_path) {
  auto scene = std::make_unique<sim::SphereScene>();
  sim::Rng rng(seed);
  const std::size_t poses = 10;
  const Status made = scenario == "ball-bar"
                          ? sim::MakeBallBarScene(rng, sim::SeedHandEye(), 5, 400.0, poses, scene.get())
                          : sim::MakeSeedValidationScene(rng, sim::SeedHandEye(), poses, scene.get());
  if (made != Status::kOk) return Fail(std::cerr, false, 1, StatusName(made), "the scenario could not be built");
  sim::SensorNoise noise;
  noise.points = points > 0 ? points : 640;
  noise.spike_fraction = 0.02;
  const double pose_mm = noise_mm >= 0.0 ? noise_mm : 0.01;
  const double pose_rad = (noise_deg >= 0.0 ? noise_deg : 0.001) / kRadToDeg;
  const std::size_t profiles = per_capture > 0 ? per_capture : 5;
  std::string message;
  const std::unique_ptr<ByteSink> out = CreateByteFile(out_path, &message);
  if (out == nullptr) return Fail(std::cerr, false, kExitBadInput, "bad_input", message);
  const Transform<double>& he = scene->flange_T_sensor;
  const Quat<double> q(he.rotation);
  out->Printf("# planecal simulate --scenario %s --seed %llu\n", scenario.c_str(), static_cast<unsigned long long>(seed));
  out->Printf("# truth hand_eye quaternion_wxyz %.12f %.12f %.12f %.12f translation_mm %.6f %.6f %.6f\n", q.w(), q.x(),
              q.y(), q.z(), he.translation.x(), he.translation.y(), he.translation.z());
  for (std::size_t s = 0; s < scene->station_count; ++s) {
    const Vec3<double>& c = scene->centres[scene->sphere_of[s]];
    out->Printf("# truth sphere station %zu ball %u center_mm %.6f %.6f %.6f radius_mm %.4f\n", s, scene->sphere_of[s],
                c.x(), c.y(), c.z(), scene->radius);
  }
  out->Printf("# truth pose_noise_mm %g pose_noise_deg %g\n", pose_mm, pose_rad * kRadToDeg);
  out->Printf("planecal-session 1\n");
  std::vector<ProfilePoint<double>> buffer(noise.points);
  std::int64_t t = 100000;
  std::uint32_t station = 0xFFFFFFFFu;
  for (std::size_t j = 0; j < scene->capture_count; ++j) {
    const sim::SceneCapture& c = scene->captures[j];
    if (c.station != station) {
      out->Printf("station %u\n", c.station);
      station = c.station;
    }
    Transform<double> reported = c.base_T_flange;
    sim::PerturbPose(rng, pose_mm, pose_rad, &reported);
    const Quat<double> pq(reported.rotation);
    char pose[200];
    std::snprintf(pose, sizeof pose, "%.6f %.6f %.6f %.12f %.12f %.12f %.12f", reported.translation.x(),
                  reported.translation.y(), reported.translation.z(), pq.w(), pq.x(), pq.y(), pq.z());
    out->Printf("pose %lld %s\n", static_cast<long long>(t - 1000), pose);
    for (std::size_t k = 0; k < profiles; ++k) {
      const Status rendered = sim::SimulateSphereProfile<double>(
          *scene, c, noise, rng, Span<ProfilePoint<double>>(buffer.data(), buffer.size()));
      if (rendered != Status::kOk) return Fail(std::cerr, false, 1, "simulation", "a view misses its ball");
      WriteProfile(out.get(), t + 1000 * static_cast<std::int64_t>(k), buffer);
    }
    out->Printf("pose %lld %s\n", static_cast<long long>(t + 1000 * static_cast<std::int64_t>(profiles)), pose);
    t += 200000;
  }
  if (!out->Close()) return Fail(std::cerr, false, kExitBadInput, "bad_input", "cannot write '" + out_path + "'");
  return kExitOk;
}

// The sweep scenes (docs/method.md, "Sweeps"): three plates, each scanned
// at three wrist orientations by four constant-velocity sweeps with ramps,
// a pose feed and a profiler whose clocks differ by a time offset.
struct SweepOptions {
  double speed_mm_s = 50.0;
  double time_offset_us = 3000.0;
  double pose_rate_hz = 250.0;
};

int SimulateSweeps(const std::string& scenario, std::uint64_t seed, std::size_t points, const SweepOptions& options,
                   const std::string& out_path) {
  if (!(options.speed_mm_s >= 5.0 && options.speed_mm_s <= 500.0) || !(options.pose_rate_hz >= 10.0) ||
      !(options.pose_rate_hz <= 100000.0) || !(std::abs(options.time_offset_us) <= 1e6)) {
    return Fail(std::cerr, false, kExitBadInput, "bad_input",
                "--speed-mm-s must be 5 to 500, --pose-rate-hz 10 to 100000, |--time-offset-us| at most 1e6");
  }
  auto scene = std::make_unique<sim::SweepScene>();
  sim::Rng rng(seed);
  sim::SweepConfig config;
  config.speed_mm_s = options.speed_mm_s;
  config.time_offset_us = options.time_offset_us;
  config.pose_period_us = static_cast<std::int64_t>(std::llround(1e6 / options.pose_rate_hz));
  config.pose_jitter_us = config.pose_period_us / 10;
  // A robot's path as the tests assume it (docs/method.md, "Sweeps"): 0.2 %
  // speed ripple at 10 Hz, a 5 um bow.
  config.ripple = 0.002;
  config.path_bow_mm = 0.005;
  config.noise.points = points > 0 ? points : 400;
  const Status made = sim::MakeSweepScene(rng, 3, 3, config.length_mm, scene.get(),
                                           sim::SweepLayout{scenario != "sweeps-one-way"});
  if (made != Status::kOk) return Fail(std::cerr, false, 1, StatusName(made), "the scenario could not be built");
  sim::SweepCell cell(*scene, config, seed);
  if (cell.status() != Status::kOk) {
    return Fail(std::cerr, false, kExitBadInput, "bad_input", "the sweep speed leaves no constant-velocity phase");
  }
  std::string message;
  const std::unique_ptr<ByteSink> out = CreateByteFile(out_path, &message);
  if (out == nullptr) return Fail(std::cerr, false, kExitBadInput, "bad_input", message);
  const Transform<double>& he = scene->cell.flange_T_sensor;
  out->Printf("# planecal simulate --scenario %s --seed %llu\n", scenario.c_str(), static_cast<unsigned long long>(seed));
  WriteTruthHandEye(out.get(), he);
  for (std::size_t s = 0; s < scene->cell.station_count; ++s) {
    WriteTruthStation(out.get(), static_cast<std::uint32_t>(s), scene->cell.planes[s]);
  }
  out->Printf("# truth time_offset_us %.3f\n", config.time_offset_us);
  out->Printf("# truth sweeps %zu speed_mm_s %g pose_rate_hz %g robot_time_s %.3f\n", scene->count, config.speed_mm_s,
              options.pose_rate_hz, cell.duration_s());
  out->Printf("planecal-session 1\n");
  std::vector<ProfilePoint<double>> buffer(config.noise.points);
  std::size_t k = 0, i = 0;
  std::uint32_t station = 0xFFFFFFFFu;
  while (k < cell.sample_count() || i < cell.profile_count()) {
    const bool take_sample =
        i >= cell.profile_count() || (k < cell.sample_count() && cell.Sample(k).t_us <= cell.Profile(i).t_us);
    if (take_sample) {
      const PoseSample<double> s = cell.Sample(k++);
      WritePose(out.get(), s.t_us, s.base_T_flange);
      continue;
    }
    const sim::SweepProfileInfo info = cell.Profile(i);
    if (info.station != station) {
      out->Printf("station %u\n", info.station);
      station = info.station;
    }
    if (cell.RenderProfile<double>(i++, Span<ProfilePoint<double>>(buffer.data(), buffer.size())) != Status::kOk) {
      return Fail(std::cerr, false, 1, "simulation", "a simulated laser line misses the plate or the measuring range");
    }
    WriteProfile(out.get(), info.t_us, buffer);
  }
  if (!out->Close()) return Fail(std::cerr, false, kExitBadInput, "bad_input", "cannot write '" + out_path + "'");
  return kExitOk;
}

int Simulate(const std::string& scenario, std::uint64_t seed, std::size_t points, std::size_t per_capture,
             double noise_mm, double noise_deg, const SweepOptions& sweep, const std::string& out_path) {
  if (scenario == "sweeps" || scenario == "sweeps-one-way") return SimulateSweeps(scenario, seed, points, sweep, out_path);
  if ((noise_mm < 0.0 && noise_mm != -1.0) || (noise_deg < 0.0 && noise_deg != -1.0)) {
    return Fail(std::cerr, false, kExitBadInput, "bad_input", "--pose-noise-mm and --pose-noise-deg must be 0 or more");
  }
  if (scenario == "ball-bar" || scenario == "seed-validation") {
    return SimulateSpheres(scenario, seed, points, per_capture, noise_mm, noise_deg, out_path);
  }
  auto scene = std::make_unique<sim::Scene>();
  sim::CellConfig config;
  sim::Rng rng(seed);
  const Status made = sim::MakeScenario(scenario.c_str(), rng, scene.get(), &config);
  if (made == Status::kNotFound) {
    std::string names;
    for (const char* const* n = sim::ScenarioNames(); *n != nullptr; ++n) names += std::string(" ") + *n;
    return Fail(std::cerr, false, kExitBadInput, "bad_input",
                "unknown scenario '" + scenario + "'; known:" + names + " ball-bar seed-validation sweeps sweeps-one-way");
  }
  if (made != Status::kOk) return Fail(std::cerr, false, 1, StatusName(made), "the scenario could not be built");
  if (points > 0) {
    if (points < 2 || points > kMaxProfilePoints) {
      return Fail(std::cerr, false, kExitBadInput, "bad_input",
                  "--points must be 2 to " + std::to_string(kMaxProfilePoints));
    }
    config.points = points;
  }
  if (per_capture > 0) config.profiles_per_capture = per_capture;
  if (noise_mm >= 0.0) config.pose_sigma_mm = noise_mm;
  if (noise_deg >= 0.0) config.pose_sigma_rad = noise_deg / kRadToDeg;
  sim::SimCell cell(*scene, config, seed);
  std::string message;
  const std::unique_ptr<ByteSink> out = CreateByteFile(out_path, &message);
  if (out == nullptr) return Fail(std::cerr, false, kExitBadInput, "bad_input", message);
  out->Printf("# planecal simulate --scenario %s --seed %llu\n", scenario.c_str(),
               static_cast<unsigned long long>(seed));
  WriteTruthHandEye(out.get(), scene->flange_T_sensor);
  for (std::size_t s = 0; s < scene->station_count; ++s) {
    WriteTruthStation(out.get(), static_cast<std::uint32_t>(s), scene->planes[s]);
  }
  out->Printf("# truth pose_noise_mm %g pose_noise_deg %g\n", config.pose_sigma_mm,
               config.pose_sigma_rad * kRadToDeg);
  out->Printf("planecal-session 1\n");
  if (config.joint_feed) {
    for (const DhJoint<double>& j : sim::SimArmDh()) {
      out->Printf("dh %.6f %.12f %.6f %.12f\n", j.a, j.alpha, j.d, j.theta_offset);
    }
  }
  std::vector<ProfilePoint<double>> buffer(config.points);
  std::size_t k = 0, i = 0;
  bool have_station = false;
  std::uint32_t station = 0;
  while (k < cell.sample_count() || i < cell.profile_count()) {
    const bool take_sample =
        i >= cell.profile_count() ||
        (k < cell.sample_count() &&
         static_cast<std::int64_t>(k) * config.pose_period_us <= cell.Profile(i).t_us);
    if (take_sample) {
      PoseSample<double> s;
      if (cell.Sample(k++, &s) != Status::kOk) return Fail(std::cerr, false, 1, "simulation", "the arm cannot reach a pose");
      if (s.kind == PoseKind::kJoints) {
        out->Printf("joints %lld", static_cast<long long>(s.t_us));
        for (std::size_t a = 0; a < s.joint_count; ++a) out->Printf(" %.12f", s.joints[a]);
        out->Printf("\n");
      } else {
        WritePose(out.get(), s.t_us, s.base_T_flange);
      }
      continue;
    }
    const sim::ProfileInfo info = cell.Profile(i);
    if (!have_station || info.station != station) {
      out->Printf("station %u\n", info.station);
      station = info.station;
      have_station = true;
    }
    if (cell.RenderProfile<double>(i++, Span<ProfilePoint<double>>(buffer.data(), buffer.size())) != Status::kOk) {
      return Fail(std::cerr, false, 1, "simulation", "a simulated laser line misses the plate or the measuring range");
    }
    WriteProfile(out.get(), info.t_us, buffer);
  }
  if (!out->Close()) return Fail(std::cerr, false, kExitBadInput, "bad_input", "cannot write '" + out_path + "'");
  return kExitOk;
}

}  // namespace
}  // namespace planecal::tool

int main(int argc, char** argv) {
  using namespace planecal::tool;
  CLI::App app{"planecal: hand-eye calibration of a laser line profiler from a flat plate"};
  app.require_subcommand(1);
  std::string scenario = "seed", out_path = "-", session_path, calibration_path;
  std::uint64_t seed = 1;
  std::size_t points = 0;
  std::size_t per_capture = 0;
  double noise_mm = -1.0, noise_deg = -1.0;  // -1: the scenario's
  bool as_json = false;
  CalibrateOptions options;
  CLI::App* simulate = app.add_subcommand("simulate", "write a simulated session with its truth");
  simulate->add_option("--scenario", scenario, "seed, seed-noisy-robot, seed-joints, fixed-plate, rich-orientations, no-rotation, ball-bar, seed-validation (spheres), sweeps, sweeps-one-way (moving)");
  simulate->add_option("--seed", seed, "random seed");
  std::string plan_path;
  simulate->add_option("--plan", plan_path, "record a plan's poses in its cell (PLAN.json from planecal plan)");
  simulate->add_option("--points", points, "points a profile (default: the scenario's)");
  simulate->add_option("--profiles-per-capture", per_capture, "profiles at each still pose (default: the scenario's)");
  simulate->add_option("--pose-noise-mm", noise_mm, "robot pose error per pose and axis, mm (default: the scenario's)");
  simulate->add_option("--pose-noise-deg", noise_deg, "robot pose error per pose and axis, degrees (default: the scenario's)");
  SweepOptions sweep;
  simulate->add_option("--speed-mm-s", sweep.speed_mm_s, "sweeps: speed of the constant-velocity phase (default 50)");
  simulate->add_option("--time-offset-us", sweep.time_offset_us,
                       "sweeps: the profiler's clock behind the pose feed's, us (default 3000)");
  simulate->add_option("--pose-rate-hz", sweep.pose_rate_hz, "sweeps: pose feed rate (default 250)");
  simulate->add_option("--out", out_path, "output file ('-': standard output; .gz or .zst compressed)");
  CLI::App* calibrate = app.add_subcommand("calibrate", "calibrate a recorded session");
  calibrate->add_flag("--json", as_json, "print one JSON object");
  calibrate->add_option("--max-std-deg", options.max_std_deg,
                        "weak_geometry when a rotation one-sigma exceeds this (degrees; 0: off)");
  calibrate->add_option("--max-std-mm", options.max_std_mm,
                        "weak_geometry when a translation one-sigma exceeds this (mm; 0: off)");
  calibrate->add_flag("--sweeps", options.sweeps,
                      "use profiles taken while the robot moved at constant velocity (sweeps) and estimate the time "
                      "offset between the profiler and the pose feed");
  calibrate->add_option("SESSION_FILE", session_path, "session file")->required();
  CLI::App* verify = app.add_subcommand("verify", "how flat each plate (or round each ball) comes out under a calibration");
  verify->add_option("--calibration", calibration_path, "calibrate --json output")->required();
  double sphere_radius = 0.0;
  std::string distances_path;
  CLI::Option* spheres_option =
      verify->add_option("--spheres", sphere_radius, "the stations are balls of this nominal radius (mm)");
  verify->add_option("--distances", distances_path, "true distances between stations ('a b mm' lines, 'same a b ...')")
      ->needs(spheres_option);
  verify->add_option("SESSION_FILE", session_path, "session file")->required();
  ImportOptions import_options;
  CLI::App* import = app.add_subcommand("import", "a robot's pose list and profile dump files to a session file");
  import->add_option("--poses", import_options.pose_files, "pose list (one a station; one pose a profile, in order)")
      ->required();
  import->add_option("--pose-format", import_options.pose_format, PoseFormatNames())->required();
  import->add_option("--profiles", import_options.profile_files,
                     "profile files (a list after each --poses file)")->required();
  import->add_option("--profile-format", import_options.profile_format, ProfileFormatNames() + " (default csv-xz)");
  import->add_option("--station", import_options.stations, "station id of each pose file (default 0, 1, ...)");
  import->add_option("--axis-map", import_options.axis_map,
                     "source columns of the sensor's x and z, with signs (default x,z; e.g. -y,x)");
  import->add_option("--tool-pose", import_options.tool_pose,
                     "the poses are a tool frame's: its pose in the flange frame, in --pose-format's numbers");
  import->add_option("--out", import_options.out, "session file to write ('-': standard output)");
  PlanOptions plan_options;
  CLI::App* plan = app.add_subcommand("plan", "a pose set for a cell, with the one-sigma it will give");
  plan->add_option("--cell", plan_options.cell_path, "CELL.json (docs/planning.md); with --next, optional (the session's own cell)");
  plan->add_option("--next", plan_options.next_session,
                   "SESSION_FILE: propose --poses (default 3) poses to add to a recorded session");
  plan->add_option("--poses", plan_options.poses, "how many poses (default 30; with targets, at most 120; --next: 3)");
  plan->add_option("--target-std-deg", plan_options.target_std_deg, "stop when the weakest rotation one-sigma is this (degrees)");
  plan->add_option("--target-std-mm", plan_options.target_std_mm, "stop when the weakest translation one-sigma is this (mm)");
  plan->add_option("--seed", plan_options.seed, "the candidate subsets' random order");
  plan->add_option("--out", plan_options.out_path, "PLAN.json")->required();
  plan->add_option("--svg", plan_options.svg_path, "a top view of the plates and the poses in order");
  std::string report_path;
  CLI::App* report = app.add_subcommand("report", "an SVG (or HTML) picture of a calibration and its session");
  report->add_option("--calibration", calibration_path, "calibrate --json output")->required();
  report->add_option("--out", report_path, "REPORT.svg or REPORT.html")->required();
  report->add_option("SESSION_FILE", session_path, "session file")->required();
  try {
    app.parse(argc, argv);
  } catch (const CLI::Success& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    const bool wants_json = (calibrate->parsed() && as_json) || verify->parsed() || report->parsed() || plan->parsed();
    return Fail(std::cout, wants_json, kExitBadInput, "bad_input", e.what());
  }
  if (simulate->parsed() && !plan_path.empty()) {
    if (simulate->count("--scenario") > 0) {
      return Fail(std::cerr, false, kExitBadInput, "bad_input", "--plan and --scenario exclude each other");
    }
    return SimulatePlan(plan_path, seed, per_capture > 0 ? per_capture : 1, out_path);
  }
  if (simulate->parsed()) return Simulate(scenario, seed, points, per_capture, noise_mm, noise_deg, sweep, out_path);
  if (import->parsed()) {
    for (int k = 0; k < argc; ++k) import_options.command_line += std::string(k > 0 ? " " : "") + argv[k];
    return Import(import_options, std::cerr);
  }
  if (report->parsed()) return Report(calibration_path, session_path, report_path, std::cout);
  if (plan->parsed()) return Plan(plan_options, std::cout);
  options.as_json = as_json;
  if (calibrate->parsed()) return Calibrate(session_path, options, std::cout);
  if (spheres_option->count() > 0) {
    return VerifySpheres(calibration_path, session_path, sphere_radius, distances_path, std::cout);
  }
  return Verify(calibration_path, session_path, std::cout);
}
