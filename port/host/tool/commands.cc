// The host tool's commands that read sessions (calibrate, verify): the
// result as one JSON object (or text), written to the caller's streams so
// the fuzz target runs exactly what the tool prints.
#include "commands.h"

#include <Eigen/Eigenvalues>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <memory>
#include <string>

namespace planecal::tool {
namespace {

using json = nlohmann::ordered_json;  // fields in the contract's order

// Text for the user: invalid UTF-8 (a hostile file's bytes quoted in a
// message) is replaced, so the writer never throws.
std::string Dump(const json& j, int indent) { return j.dump(indent, ' ', false, json::error_handler_t::replace); }

std::string Format(const char* fmt, double a, double b = 0.0, double c = 0.0) {
  char buf[160];
  std::snprintf(buf, sizeof buf, fmt, a, b, c);
  return buf;
}

// A flange-frame direction, with the nearest flange axis when it is close.
std::string Direction(const Vec3<double>& v, const char* frame) {
  std::string s = std::string(frame) + " direction (" + Format("%.2f, %.2f, %.2f", v.x(), v.y(), v.z()) + ")";
  int i = 0;
  const double m = v.cwiseAbs().maxCoeff(&i);
  if (m > 0.9) s += std::string(" (about ") + (v(i) < 0 ? "-" : "+") + "xyz"[i] + ")";
  return s;
}

// What each refusal means to the person holding the robot pendant, with
// the advice derived from the direction the data leave undetermined.
std::string Explain(Status s, const Calibration<double>* cal = nullptr) {
  const bool axis = cal != nullptr && cal->undetermined_axis.norm() > 0.5;
  switch (s) {
    case Status::kTooFewProfiles:
      if (cal != nullptr && cal->captures >= 6) {
        const long missing = (static_cast<long>(EngineConfig<double>().min_redundancy) - cal->redundancy + 1) / 2;
        return "too few captures for the unknowns: " + std::to_string(cal->redundancy) +
               " redundant equations (two a capture, less 6 + 3 a plate placement), and at least " +
               std::to_string(EngineConfig<double>().min_redundancy) +
               " are needed to tell the right solution from a wrong one; add " + std::to_string(missing) +
               " or more captures at the plate placements already used";
      }
      return "too few captures were formed from the accepted profiles; a calibration needs at least six";
    case Status::kDegenerateTranslations:
      return "no wrist orientation has three non-coplanar translations, and the orientations alone do not "
             "determine the plate" +
             (axis ? ": the translations at an orientation never moved along " +
                         Direction(cal->undetermined_axis, "base") +
                         "; translate along three non-coplanar directions at one orientation (include a move off "
                         "the plate's plane), or add wrist orientations or a second plate placement"
                   : std::string(": translate the sensor along three directions at each orientation"));
    case Status::kDegenerateOrientations:
      return "the plate normals seen from the flange span fewer than three directions" +
             (axis ? ": none leans along " + Direction(cal->undetermined_axis, "flange") +
                         "; tilt the wrist or the plate by 10-30 degrees about an axis perpendicular to it"
                   : std::string(": tilt the wrist or the plate about two different axes"));
    case Status::kDegenerateRotations:
      return "the captures do not determine the translation" +
             (axis ? " along " + Direction(cal->undetermined_axis, "flange") +
                         ": rotate the wrist by 10-30 degrees about an axis perpendicular to it (rotations about "
                         "it and pure translations do not help)"
                   : std::string(": rotate the wrist about at least two axes"));
    case Status::kCapacityExceeded:
      return "the session holds more captures, plate placements or points per profile than planecal's "
             "compile-time capacities";
    case Status::kNotConverged:
      return cal != nullptr && cal->iterations > 0
                 ? "the refinement did not converge within " + std::to_string(cal->iterations) +
                       " iterations; check that the poses are the flange in the robot base frame and the plate "
                       "did not move within a station"
                 : "the refinement did not converge to a finite result";
    case Status::kInconsistentData: {
      std::string m = "the captures disagree far beyond the noise their own lines show";
      if (cal != nullptr) {
        m += Format(" (misfit %.1f times the noise)", cal->consistency);
        m += "; station " + std::to_string(cal->worst_station_id) + " fits worst";
        if (cal->worst_capture_count > 0) {
          m += " (captures";
          for (std::size_t k = 0; k < cal->worst_capture_count; ++k) m += " " + std::to_string(cal->worst_captures[k]);
          m += ")";
        }
      }
      return m + ": check that the plate did not move within a station, that no capture saw another surface, "
                 "and that the poses are the flange in the robot base frame";
    }
    case Status::kWeakGeometry: {
      if (cal == nullptr) return "a one-sigma of the result exceeds its tolerance";
      if (cal->time_offset_weak) {
        return (std::isfinite(cal->time_offset_sigma)
                    ? Format("the sweeps determine the time offset between the profiler and the pose feed only to "
                             "a one-sigma of %.3g us",
                             1e6 * cal->time_offset_sigma)
                    : std::string("the sweeps do not determine the time offset between the profiler and the pose "
                                  "feed")) +
               ": sweep towards and away from each plate (opposite directions with a component along its normal), "
               "or add still captures at the same orientations";
      }
      return "the motion determines the hand-eye transform only weakly: the rotation about " +
             Direction(cal->weakest_rotation_axis, "flange") +
             Format(" has a one-sigma of %.3g degrees", kRadToDeg * cal->weakest_rotation_sigma) +
             ", the translation along " + Direction(cal->weakest_translation_axis, "flange") +
             Format(" one of %.3g mm", cal->weakest_translation_sigma) + "; add wrist orientations tilted by 10-30 degrees about axes perpendicular to these directions "
                 "(rotations about them and pure translations do not help), or a plate placement at another tilt";
    }
    default:
      return "the data cannot determine the hand-eye transform";
  }
}

}  // namespace

namespace {

// Fail, with extra fields in the JSON object (weak_geometry's "weakest").
int FailWith(std::ostream& out, bool as_json, int exit_code, const std::string& code, const std::string& message,
             const json& extra) {
  if (as_json) {
    json j{{"status", "error"}, {"code", code}, {"message", message}};
    for (const auto& field : extra.items()) j[field.key()] = field.value();
    out << Dump(j, -1) << "\n";
  } else {
    std::cerr << "planecal: " << code << ": " << message << "\n";
  }
  return exit_code;
}

}  // namespace

std::vector<std::pair<std::string, std::size_t>> RejectedCounts(const SessionCounts& counts) {
  auto n = [&](ProfileOutcome o) { return counts.by_outcome[static_cast<std::size_t>(o)]; };
  return {{"moving", n(ProfileOutcome::kRobotMoving)},
          {"outside_pose_feed", n(ProfileOutcome::kBeforeFirstPose) + n(ProfileOutcome::kAfterLastPose)},
          {"pose_gap", n(ProfileOutcome::kPoseGap)},
          {"pose_history_lost", n(ProfileOutcome::kPoseHistoryLost)},
          {"fit_failed", n(ProfileOutcome::kFitFailed)},
          {"ambiguous", n(ProfileOutcome::kAmbiguous)},
          {"inconsistent", n(ProfileOutcome::kInconsistent)},
          {"out_of_order", n(ProfileOutcome::kOutOfOrder)},
          {"engine_full", n(ProfileOutcome::kEngineFull)},
          {"accelerating", n(ProfileOutcome::kAccelerating)}};
}

int Fail(std::ostream& out, bool as_json, int exit_code, const std::string& code, const std::string& message) {
  return FailWith(out, as_json, exit_code, code, message, json::object());
}


int FailRead(std::ostream& out, bool as_json, const ReadError& e) {
  const std::string where = e.line > 0 ? "line " + std::to_string(e.line) + ": " : "";
  return Fail(out, as_json, kExitBadInput, "bad_input", where + e.message);
}

// A session run that stopped early: bad input (with its line) or capacity.
int FailRun(std::ostream& out, bool as_json, const SessionRun& run) {
  if (run.status == Status::kBadInput) {
    return Fail(out, as_json, kExitBadInput, "bad_input",
                "line " + std::to_string(run.failed_line) + ": the record was refused (" + StatusName(run.status) + ")");
  }
  std::string message = Explain(run.status);
  if (run.failed_line > 0) message = "line " + std::to_string(run.failed_line) + ": " + message;
  return Fail(out, as_json, kExitUndetermined, StatusName(run.status), message);
}

namespace {

json Matrix(const Mat3<double>& m) {
  json rows = json::array();
  for (int i = 0; i < 3; ++i) rows.push_back({m(i, 0), m(i, 1), m(i, 2)});
  return rows;
}
json Vector(const Vec3<double>& v) { return {v.x(), v.y(), v.z()}; }
json Covariance(const Eigen::Matrix<double, 6, 6>& c) {
  json rows = json::array();
  for (int i = 0; i < 6; ++i) {
    json row = json::array();
    for (int k = 0; k < 6; ++k) row.push_back(c(i, k));
    rows.push_back(row);
  }
  return rows;
}

json Weakest(const Calibration<double>& cal) {
  return {{"rotation", {{"axis_flange", Vector(cal.weakest_rotation_axis)},
                        {"std_deg", kRadToDeg * cal.weakest_rotation_sigma}}},
          {"translation", {{"axis_flange", Vector(cal.weakest_translation_axis)},
                           {"std_mm", cal.weakest_translation_sigma}}}};
}

json RejectedBy(const SessionCounts& counts) {
  json j = json::object();
  for (const auto& [reason, n] : RejectedCounts(counts)) j[reason] = n;
  return j;
}

json StationsUnused(const Calibration<double>& cal) {
  json ids = json::array();
  for (std::size_t k = 0; k < cal.unused_station_count; ++k) ids.push_back(cal.unused_station_ids[k]);
  return ids;
}

}  // namespace

int Calibrate(const std::string& path, const CalibrateOptions& options, std::ostream& out) {
  std::string message;
  const std::unique_ptr<ByteSource> in = OpenByteFile(path, &message);
  if (in == nullptr) {
    return Fail(out, options.as_json, kExitBadInput, "bad_input", "cannot open session file '" + path + "'");
  }
  return CalibrateSource(*in, options, out);
}

int CalibrateSource(ByteSource& in, const CalibrateOptions& options, std::ostream& out, SessionRun* scratch) {
  const bool as_json = options.as_json;
  if (!(options.max_std_deg >= 0.0) || !(options.max_std_mm >= 0.0)) {
    return Fail(out, as_json, kExitBadInput, "bad_input", "--max-std-deg and --max-std-mm must be 0 or more");
  }
  SessionRun own;
  SessionRun& run = scratch != nullptr ? *scratch : own;
  SessionConfig<double> config;
  config.engine.max_rotation_sigma = options.max_std_deg / kRadToDeg;
  config.engine.max_translation_sigma = options.max_std_mm;
  config.sweeps = options.sweeps;
  ReadError error;
  if (!RunSession(in, &run, &error, config)) return FailRead(out, as_json, error);
  if (run.status != Status::kOk) return FailRun(out, as_json, run);
  Session<double>& session = *run.session;
  const SessionMeta& data = run.meta;
  if (options.log) {
    std::cerr << "planecal: " << data.profiles << " profiles, " << session.counts().used << " used, "
              << session.counts().rejected << " rejected, " << session.engine().capture_count() << " captures at "
              << session.engine().station_count() << " stations\n";
  }
  Calibration<double> cal;
  const Status st = session.Solve(&cal);
  if (st == Status::kWeakGeometry) {
    json extra = {{"weakest", Weakest(cal)}};
    if (cal.sweeps > 0 && std::isfinite(cal.time_offset_sigma)) extra["time_offset_std_us"] = 1e6 * cal.time_offset_sigma;
    return FailWith(out, as_json, kExitUndetermined, StatusName(st), Explain(st, &cal), extra);
  } else if (st != Status::kOk) {
    std::string message = Explain(st, &cal);
    if (st == Status::kTooFewProfiles) {
      message += " (" + std::to_string(session.engine().capture_count()) + " captures from " +
                 std::to_string(session.counts().used) + " used profiles)";
    }
    return Fail(out, as_json, kExitUndetermined, StatusName(st), message);
  }
  // Point-to-plane RMS of the used points under the final estimate, from
  // each capture's inlier moments (exact: the points' sums of squares).
  const Engine<double>& engine = session.engine();
  double sum = 0.0;
  double count = 0.0;
  for (std::size_t j = 0; j < engine.capture_count(); ++j) {
    const Capture<double>& c = engine.capture(j);
    // The calibration's planes are its used stations', in its own order.
    const std::uint32_t id = engine.station_id(c.station());
    std::size_t k = 0;
    while (k < cal.station_count && cal.station_ids[k] != id) ++k;
    if (k == cal.station_count) continue;
    // A sweep's line sits where the flange was tau later than the feed said.
    Vec3<double> shift = Vec3<double>::Zero();
    if (c.is_sweep()) {
      const SweepPart<double>& part = engine.sweep(c);
      shift = cal.time_offset * Vec3<double>(part.velocity[0], part.velocity[1], part.velocity[2]);
    }
    sum += CaptureSquares(c, cal.flange_T_sensor, cal.planes[k], shift);
    count += static_cast<double>(c.count());
  }
  const double residual_rms = count > 0.0 ? std::sqrt(std::max(sum, 0.0) / count) : 0.0;
  const Quat<double> q(cal.flange_T_sensor.rotation);
  json stations = json::array();
  for (std::size_t s = 0; s < cal.station_count; ++s) {
    stations.push_back({{"id", cal.station_ids[s]},
                        {"normal", Vector(cal.planes[s].normal)},
                        {"offset_mm", cal.planes[s].offset}});
  }
  const SessionCounts& counts = session.counts();
  json result = {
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
      {"profiles", {{"used", counts.used}, {"rejected", counts.rejected}, {"rejected_by", RejectedBy(counts)}}},
      {"captures", cal.captures},
      {"stations", stations},
      {"converged", cal.converged},
      {"iterations", cal.iterations},
      {"weakest", Weakest(cal)},
      {"consistency", cal.consistency},
      {"covariance_rad_mm", Covariance(cal.covariance)},
      {"noise",
       {{"point_sigma_mm", cal.point_sigma},
        {"pose_sigma_mm", cal.pose_sigma_translation},
        {"pose_sigma_deg", kRadToDeg * cal.pose_sigma_rotation}}}};
  if (cal.unused_station_count > 0) result["stations_unused"] = StationsUnused(cal);
  if (options.sweeps) {
    // The offset only when sweeps estimated it (still captures alone say nothing of it).
    result["sweeps"] = cal.sweeps;
    if (cal.sweeps > 0) {
      result["time_offset_us"] = 1e6 * cal.time_offset;
      result["std"]["time_offset_us"] = 1e6 * cal.time_offset_sigma;
    }
  }
  // Never print a NaN with status ok (the engine checks; this is the last gate).
  const std::string text = Dump(result, 2);
  if (text.find("null") != std::string::npos || !std::isfinite(residual_rms)) {
    return Fail(out, as_json, kExitUndetermined, "not_converged", Explain(Status::kNotConverged));
  }
  if (as_json) {
    out << text << "\n";
  } else {
    const Mat3<double>& r = cal.flange_T_sensor.rotation;
    const Vec3<double>& t = cal.flange_T_sensor.translation;
    char line[200];
    std::snprintf(line, sizeof line, "hand-eye (p_flange = R p_sensor + t), from %zu captures at %zu stations:\n",
                  cal.captures, cal.station_count);
    out << line;
    for (int i = 0; i < 3; ++i) {
      std::snprintf(line, sizeof line, "  R[%d] = % .6f % .6f % .6f    t[%d] = % .4f mm\n", i, r(i, 0), r(i, 1),
                    r(i, 2), i, t(i));
      out << line;
    }
    std::snprintf(line, sizeof line, "  1-sigma: rotation %.4f %.4f %.4f deg, translation %.4f %.4f %.4f mm\n",
                  kRadToDeg * cal.rotation_sigma.x(), kRadToDeg * cal.rotation_sigma.y(),
                  kRadToDeg * cal.rotation_sigma.z(), cal.translation_sigma.x(), cal.translation_sigma.y(),
                  cal.translation_sigma.z());
    out << line;
    std::snprintf(line, sizeof line, "  residual RMS %.4f mm; profiles used %zu, rejected %zu; %zu iterations\n",
                  residual_rms, counts.used, counts.rejected, cal.iterations);
    out << line;
    if (cal.sweeps > 0) {
      std::snprintf(line, sizeof line, "  time offset %.1f us (1-sigma %.1f us) from %zu sweeps\n", 1e6 * cal.time_offset,
                    1e6 * cal.time_offset_sigma, cal.sweeps);
      out << line;
    }
    if (data.has_truth) {
      const Transform<double>& truth = data.truth_flange_T_sensor;
      std::snprintf(line, sizeof line,
                    "  error against the file's truth: %.5f deg / %.5f mm (closed form %.5f deg / %.5f mm)\n",
                    kRadToDeg * RotationAngle<double>(cal.flange_T_sensor.rotation, truth.rotation),
                    (cal.flange_T_sensor.translation - truth.translation).norm(),
                    kRadToDeg * RotationAngle<double>(cal.closed_form.rotation, truth.rotation),
                    (cal.closed_form.translation - truth.translation).norm());
      out << line;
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

int RunSessionFile(const std::string& session_path, SessionRun* run, std::ostream& out) {
  std::string message;
  const std::unique_ptr<ByteSource> in = OpenByteFile(session_path, &message);
  if (in == nullptr) {
    return Fail(out, true, kExitBadInput, "bad_input", "cannot open session file '" + session_path + "'");
  }
  ReadError error;
  if (!RunSession(*in, run, &error, SessionConfig<double>(), true)) return FailRead(out, true, error);
  if (run->status != Status::kOk) return FailRun(out, true, *run);
  return kExitOk;
}

std::vector<StationFlatness> Flatness(const std::string& session_path, const SessionRun& run,
                                     const Transform<double>& he, ReadError* error) {
  const Engine<double>& engine = run.session->engine();
  std::vector<StationFlatness> stations(engine.station_count());
  std::vector<PointCloudSums> sums(engine.station_count());
  for (std::size_t j = 0; j < engine.capture_count(); ++j) {
    const Capture<double>& c = engine.capture(j);
    sums[c.station()].Add(CaptureSums(c, he));
  }
  for (std::size_t s = 0; s < stations.size(); ++s) {
    stations[s].id = engine.station_id(s);
    stations[s].points = static_cast<std::size_t>(sums[s].count);
    const PlaneFit f = FitPlane(sums[s]);
    stations[s].plane = f.plane;
    stations[s].rms = f.rms;
  }
  // The largest distance: a second reading of the session.
  std::string message;
  const std::unique_ptr<ByteSource> in = OpenByteFile(session_path, &message);
  if (in == nullptr) {
    error->line = 0;
    error->message = "cannot open session file '" + session_path + "'";
    return {};
  }
  const auto visit = [&](std::size_t capture, const Vec3<double>& p) {
    StationFlatness& f = stations[engine.capture(capture).station()];
    f.max = std::max(f.max, std::abs(f.plane.normal.dot(p) + f.plane.offset));
  };
  if (!ForEachUsedPoint(*in, run, he, visit, error)) return {};
  return stations;
}

int Verify(const std::string& calibration_path, const std::string& session_path, std::ostream& out) {
  Transform<double> he;
  std::string message;
  if (!ReadCalibration(calibration_path, &he, &message)) return Fail(out, true, kExitBadInput, "bad_input", message);
  SessionRun run;
  const int ran = RunSessionFile(session_path, &run, out);
  if (ran != kExitOk) return ran;
  ReadError error;
  const std::vector<StationFlatness> flat = Flatness(session_path, run, he, &error);
  if (!error.message.empty()) return FailRead(out, true, error);
  json stations = json::array();
  for (const StationFlatness& f : flat) {
    if (f.points < 3) continue;  // no plane to speak of
    stations.push_back({{"id", f.id}, {"points", f.points}, {"plane_rms_mm", f.rms}, {"plane_max_mm", f.max}});
  }
  if (stations.empty()) {
    return Fail(out, true, kExitUndetermined, "too_few_profiles", "no station has used points to verify against");
  }
  out << Dump(json{{"status", "ok"}, {"stations", stations}}, 2) << "\n";
  return kExitOk;
}

}  // namespace planecal::tool
