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
#include "session_file.h"

namespace planecal::tool {
namespace {

using json = nlohmann::ordered_json;  // fields in the contract's order

constexpr double kRadToDeg = 57.29577951308232;
constexpr int kExitOk = 0;
constexpr int kExitBadInput = 2;
constexpr int kExitUndetermined = 3;

// What each failure means to the person holding the robot pendant.
const char* Explain(Status s) {
  switch (s) {
    case Status::kTooFewProfiles:
      return "too few captures were formed from the accepted profiles; a calibration needs at least six";
    case Status::kDegenerateTranslations:
      return "no wrist orientation has three non-coplanar translations, and the orientations alone do not "
             "determine the plate: translate the sensor along three directions at each orientation";
    case Status::kDegenerateOrientations:
      return "the plate normals seen from the flange span fewer than three directions: tilt the wrist or the "
             "plate about two different axes";
    case Status::kDegenerateRotations:
      return "the captures do not determine the translation: rotate the wrist about at least two axes";
    case Status::kCapacityExceeded:
      return "the session holds more captures, plate placements or points per profile than planecal's "
             "compile-time capacities";
    case Status::kNotConverged:
      return "the refinement did not converge to a finite result";
    default:
      return "the data cannot determine the hand-eye transform";
  }
}

int Fail(bool as_json, int exit_code, const std::string& code, const std::string& message) {
  if (as_json) {
    std::cout << json{{"status", "error"}, {"code", code}, {"message", message}}.dump() << "\n";
  } else {
    std::cerr << "planecal: " << code << ": " << message << "\n";
  }
  return exit_code;
}

int FailRead(bool as_json, const ReadError& e) {
  const std::string where = e.line > 0 ? "line " + std::to_string(e.line) + ": " : "";
  return Fail(as_json, kExitBadInput, "bad_input", where + e.message);
}

// A session run that stopped early: bad input (with its line) or capacity.
int FailRun(bool as_json, const SessionRun& run) {
  if (run.status == Status::kBadInput) {
    return Fail(as_json, kExitBadInput, "bad_input",
                "line " + std::to_string(run.failed_line) + ": the record was refused (" + StatusName(run.status) + ")");
  }
  std::string message = Explain(run.status);
  if (run.failed_line > 0) message = "line " + std::to_string(run.failed_line) + ": " + message;
  return Fail(as_json, kExitUndetermined, StatusName(run.status), message);
}

json Matrix(const Mat3<double>& m) {
  json rows = json::array();
  for (int i = 0; i < 3; ++i) rows.push_back({m(i, 0), m(i, 1), m(i, 2)});
  return rows;
}
json Vector(const Vec3<double>& v) { return {v.x(), v.y(), v.z()}; }

// RMS and largest distance of points to their own best-fit plane.
struct Flatness {
  double rms = 0.0;
  double max = 0.0;
};
Flatness FitPlane(const std::vector<Vec3<double>>& points) {
  Vec3<double> mean = Vec3<double>::Zero();
  for (const Vec3<double>& p : points) mean += p;
  mean /= static_cast<double>(points.size());
  Mat3<double> scatter = Mat3<double>::Zero();
  for (const Vec3<double>& p : points) scatter += (p - mean) * (p - mean).transpose();
  Eigen::SelfAdjointEigenSolver<Mat3<double>> es;
  es.computeDirect(scatter);
  const Vec3<double> n = es.eigenvectors().col(0).normalized();
  Flatness f;
  double sum = 0.0;
  for (const Vec3<double>& p : points) {
    const double d = std::abs(n.dot(p - mean));
    sum += d * d;
    f.max = std::max(f.max, d);
  }
  f.rms = std::sqrt(sum / static_cast<double>(points.size()));
  return f;
}

int Calibrate(const std::string& path, bool as_json) {
  SessionData data;
  ReadError error;
  if (!ReadSessionFile(path, &data, &error)) return FailRead(as_json, error);
  SessionRun run;
  RunSession(data, &run);
  if (run.status != Status::kOk) return FailRun(as_json, run);
  Session<double>& session = *run.session;
  std::cerr << "planecal: " << data.profiles << " profiles, " << session.counts().used << " used, "
            << session.counts().rejected << " rejected, " << session.engine().capture_count() << " captures at "
            << session.engine().station_count() << " stations\n";
  Calibration<double> cal;
  const Status st = session.Solve(&cal);
  if (st != Status::kOk) {
    std::string message = Explain(st);
    if (st == Status::kTooFewProfiles) {
      message += " (" + std::to_string(session.engine().capture_count()) + " captures from " +
                 std::to_string(session.counts().used) + " used profiles)";
    }
    return Fail(as_json, kExitUndetermined, StatusName(st), message);
  }
  // Point-to-plane RMS of the used points under the final estimate.
  const std::vector<std::vector<Vec3<double>>> points = UsedPointsInBase(data, run, cal.flange_T_sensor);
  double sum = 0.0;
  std::size_t count = 0;
  for (std::size_t s = 0; s < points.size(); ++s) {
    for (const Vec3<double>& p : points[s]) {
      const double d = cal.planes[s].normal.dot(p) + cal.planes[s].offset;
      sum += d * d;
      ++count;
    }
  }
  const double residual_rms = count > 0 ? std::sqrt(sum / static_cast<double>(count)) : 0.0;
  const Quat<double> q(cal.flange_T_sensor.rotation);
  json stations = json::array();
  for (std::size_t s = 0; s < cal.station_count; ++s) {
    stations.push_back({{"id", cal.station_ids[s]},
                        {"normal", Vector(cal.planes[s].normal)},
                        {"offset_mm", cal.planes[s].offset}});
  }
  const json result = {
      {"status", "ok"},
      {"hand_eye",
       {{"rotation", Matrix(cal.flange_T_sensor.rotation)},
        {"quaternion_wxyz", {q.w(), q.x(), q.y(), q.z()}},
        {"translation_mm", Vector(cal.flange_T_sensor.translation)}}},
      {"std", {{"rotation_deg", Vector(kRadToDeg * cal.rotation_sigma)}, {"translation_mm", Vector(cal.translation_sigma)}}},
      {"closed_form",
       {{"rotation", Matrix(cal.closed_form.rotation)},
        {"translation_mm", Vector(cal.closed_form.translation)},
        {"method", cal.method == InitMethod::kSeedClosedForm ? "seed_closed_form" : "line_directions"}}},
      {"residual_rms_mm", residual_rms},
      {"profiles", {{"used", session.counts().used}, {"rejected", session.counts().rejected}}},
      {"captures", cal.captures},
      {"stations", stations},
      {"iterations", cal.iterations},
      {"noise",
       {{"point_sigma_mm", cal.point_sigma},
        {"pose_sigma_mm", cal.pose_sigma_translation},
        {"pose_sigma_deg", kRadToDeg * cal.pose_sigma_rotation}}}};
  // Never print a NaN with status ok (the engine checks; this is the last gate).
  const std::string text = result.dump(2);
  if (text.find("null") != std::string::npos || !std::isfinite(residual_rms)) {
    return Fail(as_json, kExitUndetermined, "not_converged", Explain(Status::kNotConverged));
  }
  if (as_json) {
    std::cout << text << "\n";
  } else {
    const Mat3<double>& r = cal.flange_T_sensor.rotation;
    const Vec3<double>& t = cal.flange_T_sensor.translation;
    std::printf("hand-eye (p_flange = R p_sensor + t), from %zu captures at %zu stations:\n", cal.captures,
                cal.station_count);
    for (int i = 0; i < 3; ++i) {
      std::printf("  R[%d] = % .6f % .6f % .6f    t[%d] = % .4f mm\n", i, r(i, 0), r(i, 1), r(i, 2), i, t(i));
    }
    std::printf("  1-sigma: rotation %.4f %.4f %.4f deg, translation %.4f %.4f %.4f mm\n",
                kRadToDeg * cal.rotation_sigma.x(), kRadToDeg * cal.rotation_sigma.y(),
                kRadToDeg * cal.rotation_sigma.z(), cal.translation_sigma.x(), cal.translation_sigma.y(),
                cal.translation_sigma.z());
    std::printf("  residual RMS %.4f mm; profiles used %zu, rejected %zu\n", residual_rms, session.counts().used,
                session.counts().rejected);
    if (data.has_truth) {
      const Transform<double>& truth = data.truth_flange_T_sensor;
      std::printf("  error against the file's truth: %.5f deg / %.5f mm (closed form %.5f deg / %.5f mm)\n",
                  kRadToDeg * RotationAngle<double>(cal.flange_T_sensor.rotation, truth.rotation),
                  (cal.flange_T_sensor.translation - truth.translation).norm(),
                  kRadToDeg * RotationAngle<double>(cal.closed_form.rotation, truth.rotation),
                  (cal.closed_form.translation - truth.translation).norm());
    }
  }
  return kExitOk;
}

bool ReadCalibration(const std::string& path, Transform<double>* out, std::string* message) {
  std::ifstream in(path);
  if (!in) {
    *message = "cannot open calibration file '" + path + "'";
    return false;
  }
  const json j = json::parse(in, nullptr, false);
  if (j.is_discarded()) {
    *message = "calibration file '" + path + "' is not JSON";
    return false;
  }
  try {
    if (j.contains("status") && j.at("status") != "ok") {
      *message = "calibration file '" + path + "' holds no calibration (status is not ok)";
      return false;
    }
    const json& he = j.at("hand_eye");
    Mat3<double> r;
    if (he.contains("rotation")) {
      const json& rows = he.at("rotation");
      if (!rows.is_array() || rows.size() != 3) throw std::runtime_error("rotation is not 3x3");
      for (int i = 0; i < 3; ++i) {
        if (!rows[i].is_array() || rows[i].size() != 3) throw std::runtime_error("rotation is not 3x3");
        for (int k = 0; k < 3; ++k) r(i, k) = rows[i][k].get<double>();
      }
    } else {
      const json& qj = he.at("quaternion_wxyz");
      if (!qj.is_array() || qj.size() != 4) throw std::runtime_error("quaternion_wxyz is not 4 numbers");
      const Result<Quat<double>> q =
          QuaternionFromWxyz<double>(qj[0].get<double>(), qj[1].get<double>(), qj[2].get<double>(), qj[3].get<double>());
      if (!q.ok()) throw std::runtime_error("quaternion_wxyz is not of unit norm");
      r = q->toRotationMatrix();
    }
    const json& tj = he.at("translation_mm");
    if (!tj.is_array() || tj.size() != 3) throw std::runtime_error("translation_mm is not 3 numbers");
    const Vec3<double> t(tj[0].get<double>(), tj[1].get<double>(), tj[2].get<double>());
    if (!AllFinite(r) || !AllFinite(t)) throw std::runtime_error("a value is not finite");
    if ((r.transpose() * r - Mat3<double>::Identity()).norm() > 1e-3 || r.determinant() < 0.0) {
      throw std::runtime_error("rotation is not a rotation matrix");
    }
    out->rotation = NearestRotation<double>(r);
    out->translation = t;
  } catch (const std::exception& e) {
    *message = "calibration file '" + path + "': " + e.what();
    return false;
  }
  return true;
}

int Verify(const std::string& calibration_path, const std::string& session_path) {
  Transform<double> he;
  std::string message;
  if (!ReadCalibration(calibration_path, &he, &message)) return Fail(true, kExitBadInput, "bad_input", message);
  SessionData data;
  ReadError error;
  if (!ReadSessionFile(session_path, &data, &error)) return FailRead(true, error);
  SessionRun run;
  RunSession(data, &run);
  if (run.status != Status::kOk) return FailRun(true, run);
  const std::vector<std::vector<Vec3<double>>> points = UsedPointsInBase(data, run, he);
  json stations = json::array();
  for (std::size_t s = 0; s < points.size(); ++s) {
    if (points[s].size() < 3) continue;  // no plane to speak of
    const Flatness f = FitPlane(points[s]);
    stations.push_back({{"id", run.session->engine().station_id(s)},
                        {"points", points[s].size()},
                        {"plane_rms_mm", f.rms},
                        {"plane_max_mm", f.max}});
  }
  if (stations.empty()) {
    return Fail(true, kExitUndetermined, "too_few_profiles", "no station has used points to verify against");
  }
  std::cout << json{{"status", "ok"}, {"stations", stations}}.dump(2) << "\n";
  return kExitOk;
}

int Simulate(const std::string& scenario, std::uint64_t seed, const std::string& out_path) {
  auto scene = std::make_unique<sim::Scene>();
  sim::CellConfig config;
  sim::Rng rng(seed);
  const Status made = sim::MakeScenario(scenario.c_str(), rng, scene.get(), &config);
  if (made == Status::kNotFound) {
    std::string names;
    for (const char* const* n = sim::ScenarioNames(); *n != nullptr; ++n) names += std::string(" ") + *n;
    return Fail(false, kExitBadInput, "bad_input", "unknown scenario '" + scenario + "'; known:" + names);
  }
  if (made != Status::kOk) return Fail(false, 1, StatusName(made), "the scenario could not be built");
  sim::SimCell cell(*scene, config, seed);
  std::FILE* out = stdout;
  if (out_path != "-") {
    out = std::fopen(out_path.c_str(), "w");
    if (out == nullptr) return Fail(false, kExitBadInput, "bad_input", "cannot write '" + out_path + "'");
  }
  const Transform<double>& he = scene->flange_T_sensor;
  const Quat<double> q(he.rotation);
  std::fprintf(out, "# planecal simulate --scenario %s --seed %llu\n", scenario.c_str(),
               static_cast<unsigned long long>(seed));
  std::fprintf(out, "# truth hand_eye quaternion_wxyz %.12f %.12f %.12f %.12f translation_mm %.6f %.6f %.6f\n", q.w(),
               q.x(), q.y(), q.z(), he.translation.x(), he.translation.y(), he.translation.z());
  std::fprintf(out, "# truth hand_eye rotation");
  for (int i = 0; i < 3; ++i) {
    for (int k = 0; k < 3; ++k) std::fprintf(out, " %.12f", he.rotation(i, k));
  }
  std::fprintf(out, "\n");
  for (std::size_t s = 0; s < scene->station_count; ++s) {
    const Plane<double>& p = scene->planes[s];
    std::fprintf(out, "# truth station %zu normal %.12f %.12f %.12f offset_mm %.6f\n", s, p.normal.x(), p.normal.y(),
                 p.normal.z(), p.offset);
  }
  std::fprintf(out, "# truth pose_noise_mm %g pose_noise_deg %g\n", config.pose_sigma_mm,
               config.pose_sigma_rad * kRadToDeg);
  std::fprintf(out, "planecal-session 1\n");
  if (config.joint_feed) {
    for (const DhJoint<double>& j : sim::SimArmDh()) {
      std::fprintf(out, "dh %.6f %.12f %.6f %.12f\n", j.a, j.alpha, j.d, j.theta_offset);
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
      if (cell.Sample(k++, &s) != Status::kOk) return Fail(false, 1, "simulation", "the arm cannot reach a pose");
      if (s.kind == PoseKind::kJoints) {
        std::fprintf(out, "joints %lld", static_cast<long long>(s.t_us));
        for (std::size_t a = 0; a < s.joint_count; ++a) std::fprintf(out, " %.12f", s.joints[a]);
        std::fprintf(out, "\n");
      } else {
        const Quat<double> sq(s.base_T_flange.rotation);
        const Vec3<double>& t = s.base_T_flange.translation;
        std::fprintf(out, "pose %lld %.6f %.6f %.6f %.12f %.12f %.12f %.12f\n", static_cast<long long>(s.t_us), t.x(),
                     t.y(), t.z(), sq.w(), sq.x(), sq.y(), sq.z());
      }
      continue;
    }
    const sim::ProfileInfo info = cell.Profile(i);
    if (!have_station || info.station != station) {
      std::fprintf(out, "station %u\n", info.station);
      station = info.station;
      have_station = true;
    }
    if (cell.RenderProfile<double>(i++, Span<ProfilePoint<double>>(buffer.data(), buffer.size())) != Status::kOk) {
      return Fail(false, 1, "simulation", "a simulated laser line misses the plate or the measuring range");
    }
    std::fprintf(out, "profile %lld %zu", static_cast<long long>(info.t_us), buffer.size());
    for (const ProfilePoint<double>& p : buffer) {
      if (std::isfinite(p.x) && std::isfinite(p.z)) {
        std::fprintf(out, " %.4f %.4f", p.x, p.z);
      } else {
        std::fprintf(out, " nan nan");
      }
    }
    std::fprintf(out, "\n");
  }
  if (out != stdout && std::fclose(out) != 0) {
    return Fail(false, kExitBadInput, "bad_input", "cannot write '" + out_path + "'");
  }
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
  bool as_json = false;
  CLI::App* simulate = app.add_subcommand("simulate", "write a simulated session with its truth");
  simulate->add_option("--scenario", scenario, "seed, seed-noisy-robot, seed-joints, fixed-plate, rich-orientations, no-rotation");
  simulate->add_option("--seed", seed, "random seed");
  simulate->add_option("--out", out_path, "output file ('-': standard output)");
  CLI::App* calibrate = app.add_subcommand("calibrate", "calibrate a recorded session");
  calibrate->add_flag("--json", as_json, "print one JSON object");
  calibrate->add_option("SESSION_FILE", session_path, "session file")->required();
  CLI::App* verify = app.add_subcommand("verify", "how flat each plate comes out under a calibration");
  verify->add_option("--calibration", calibration_path, "calibrate --json output")->required();
  verify->add_option("SESSION_FILE", session_path, "session file")->required();
  try {
    app.parse(argc, argv);
  } catch (const CLI::Success& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    const bool wants_json = (calibrate->parsed() && as_json) || verify->parsed();
    return Fail(wants_json, 2, "bad_input", e.what());
  }
  if (simulate->parsed()) return Simulate(scenario, seed, out_path);
  if (calibrate->parsed()) return Calibrate(session_path, as_json);
  return Verify(calibration_path, session_path);
}
