// `planecal plan`: candidates that keep the laser line on a plate and in the
// measuring range with the flange in reach, then a greedy choice on the
// predicted covariance (the library's planning engine: the same solve and
// the same sigma the recording will give), then a short travel order.
#include "plan_command.h"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <fstream>
#include <iomanip>
#include <memory>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <stdexcept>
#include <vector>

#include "byte_stream.h"
#include "commands.h"
#include "session_file.h"
#include "planecal_sim/scene.h"
#include "planecal/plan.h"

namespace planecal::tool {
namespace {

using json = nlohmann::ordered_json;
constexpr double kPi = 3.14159265358979323846;

struct CellPlate {
  std::uint32_t id = 0;
  Plane<double> plane;
  Vec3<double> centre;
  Vec3<double> u, v;  // in-plane axes
  double width = 0.0, height = 0.0;
};

struct Cell {
  std::vector<CellPlate> plates;
  double standoff = 0.0, z_min = 0.0, z_max = 0.0, line_length = 0.0;
  std::size_t points = 0;
  double noise_z = 0.0, noise_x = 0.0;
  Transform<double> flange_T_sensor;
  bool have_box = false;
  Vec3<double> box_min, box_max;
  std::vector<DhJoint<double>> dh;
  std::vector<std::pair<double, double>> limits;
  double max_tilt = 30.0 * kPi / 180.0;
  double pose_mm = 0.0, pose_rad = 0.0;
};

// Reading the cell: every problem is an exception naming the field.
double Number(const json& j, const char* field) {
  if (!j.contains(field) || !j[field].is_number()) throw std::runtime_error(std::string(field) + " is not a number");
  const double v = j[field].get<double>();
  if (!std::isfinite(v)) throw std::runtime_error(std::string(field) + " is not finite");
  return v;
}
// The rotation of object j's "quaternion_wxyz" (unit norm to 1e-3); where
// names the object in the messages.
Mat3<double> Rotation(const json& j, const std::string& where) {
  const std::string field = where + ".quaternion_wxyz";
  if (!j.contains("quaternion_wxyz") || !j["quaternion_wxyz"].is_array() || j["quaternion_wxyz"].size() != 4) {
    throw std::runtime_error(field + " is not four numbers");
  }
  double q[4];
  for (int i = 0; i < 4; ++i) {
    if (!j["quaternion_wxyz"][i].is_number()) throw std::runtime_error(field + " is not four numbers");
    q[i] = j["quaternion_wxyz"][i].get<double>();
  }
  const Result<Quat<double>> quat = QuaternionFromWxyz<double>(q[0], q[1], q[2], q[3]);
  if (!quat.ok()) throw std::runtime_error(field + " is not of unit norm (to 1e-3)");
  return quat->toRotationMatrix();
}

Vec3<double> Vector3(const json& j, const char* field) {
  if (!j.contains(field) || !j[field].is_array() || j[field].size() != 3) {
    throw std::runtime_error(std::string(field) + " is not three numbers");
  }
  Vec3<double> v;
  for (int i = 0; i < 3; ++i) {
    if (!j[field][i].is_number()) throw std::runtime_error(std::string(field) + " is not three numbers");
    v(i) = j[field][i].get<double>();
  }
  if (!AllFinite(v)) throw std::runtime_error(std::string(field) + " is not finite");
  return v;
}

json ReadJsonFile(const std::string& path, const char* what) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(std::string("cannot open ") + what + " file '" + path + "'");
  json j = json::parse(in, nullptr, false);
  if (j.is_discarded() || !j.is_object()) {
    throw std::runtime_error(std::string(what) + " file '" + path + "' is not a JSON object");
  }
  return j;
}

Cell CellFromJson(const json& j) {
  Cell c;
  if (!j.contains("plates") || !j["plates"].is_array() || j["plates"].empty()) {
    throw std::runtime_error("plates: one or more plates are needed");
  }
  for (const json& p : j["plates"]) {
    CellPlate plate;
    if (!p.contains("id") || !p["id"].is_number_unsigned()) throw std::runtime_error("plates[].id is not an integer >= 0");
    plate.id = p["id"].get<std::uint32_t>();
    const Vec3<double> n = Vector3(p, "normal");
    if (!(n.norm() > 1e-6)) throw std::runtime_error("plates[].normal is zero");
    plate.plane.normal = n.normalized();
    plate.plane.offset = Number(p, "offset_mm") / n.norm();
    const Vec3<double> centre = Vector3(p, "center_mm");
    // The centre onto the plane.
    plate.centre = centre - (plate.plane.normal.dot(centre) + plate.plane.offset) * plate.plane.normal;
    if (!p.contains("size_mm") || !p["size_mm"].is_array() || p["size_mm"].size() != 2 ||
        !p["size_mm"][0].is_number() || !p["size_mm"][1].is_number()) {
      throw std::runtime_error("plates[].size_mm is not two numbers");
    }
    plate.width = p["size_mm"][0].get<double>();
    plate.height = p["size_mm"][1].get<double>();
    if (!(plate.width > 0.0) || !(plate.height > 0.0)) throw std::runtime_error("plates[].size_mm must be > 0");
    plate.u = plate.plane.normal.unitOrthogonal();
    plate.v = plate.plane.normal.cross(plate.u);
    for (const CellPlate& other : c.plates) {
      if (other.id == plate.id) throw std::runtime_error("plates[].id " + std::to_string(plate.id) + " given twice");
    }
    c.plates.push_back(plate);
  }
  if (!j.contains("sensor") || !j["sensor"].is_object()) throw std::runtime_error("sensor is missing");
  const json& s = j["sensor"];
  c.standoff = Number(s, "standoff_mm");
  if (!s.contains("range_mm") || !s["range_mm"].is_array() || s["range_mm"].size() != 2 ||
      !s["range_mm"][0].is_number() || !s["range_mm"][1].is_number()) {
    throw std::runtime_error("sensor.range_mm is not two numbers");
  }
  c.z_min = s["range_mm"][0].get<double>();
  c.z_max = s["range_mm"][1].get<double>();
  if (!(c.z_min > 0.0 && c.z_min < c.standoff && c.standoff < c.z_max)) {
    throw std::runtime_error("sensor.range_mm must hold the standoff: 0 < zmin < standoff_mm < zmax");
  }
  c.line_length = Number(s, "line_length_mm");
  if (!(c.line_length > 0.0)) throw std::runtime_error("sensor.line_length_mm must be > 0");
  const double points = Number(s, "points");
  if (!(points >= 3.0 && points <= 1e7)) throw std::runtime_error("sensor.points must be 3 or more");
  c.points = static_cast<std::size_t>(points);
  c.noise_z = Number(s, "noise_z_mm");
  c.noise_x = s.contains("noise_x_mm") ? Number(s, "noise_x_mm") : 0.0;
  if (!(c.noise_z > 0.0) || c.noise_x < 0.0) throw std::runtime_error("sensor.noise_z_mm must be > 0, noise_x_mm >= 0");
  if (!j.contains("hand_eye_nominal") || !j["hand_eye_nominal"].is_object()) {
    throw std::runtime_error("hand_eye_nominal is missing");
  }
  const json& he = j["hand_eye_nominal"];
  c.flange_T_sensor.rotation = Rotation(he, "hand_eye_nominal");
  c.flange_T_sensor.translation = Vector3(he, "translation_mm");
  if (!j.contains("robot") || !j["robot"].is_object()) throw std::runtime_error("robot is missing");
  const json& r = j["robot"];
  if (r.contains("workspace_mm")) {
    const json& w = r["workspace_mm"];
    if (!w.is_array() || w.size() != 2) throw std::runtime_error("robot.workspace_mm is not [[min], [max]]");
    json lo = {{"v", w[0]}}, hi = {{"v", w[1]}};
    c.box_min = Vector3(lo, "v");
    c.box_max = Vector3(hi, "v");
    if (!(c.box_min.array() < c.box_max.array()).all()) throw std::runtime_error("robot.workspace_mm: min must be below max");
    c.have_box = true;
  }
  if (r.contains("dh")) {
    if (!r["dh"].is_array() || r["dh"].empty() || r["dh"].size() > kMaxDhJoints) {
      throw std::runtime_error("robot.dh is not 1 to 7 rows of [a_mm, alpha_rad, d_mm, theta_offset_rad]");
    }
    for (const json& row : r["dh"]) {
      if (!row.is_array() || row.size() != 4) throw std::runtime_error("robot.dh rows are [a_mm, alpha_rad, d_mm, theta_offset_rad]");
      DhJoint<double> d;
      double v[4];
      for (int i = 0; i < 4; ++i) {
        if (!row[i].is_number()) throw std::runtime_error("robot.dh holds a value that is not a number");
        v[i] = row[i].get<double>();
      }
      d.a = v[0];
      d.alpha = v[1];
      d.d = v[2];
      d.theta_offset = v[3];
      c.dh.push_back(d);
    }
    if (!r.contains("joint_limits_rad") || !r["joint_limits_rad"].is_array() ||
        r["joint_limits_rad"].size() != c.dh.size()) {
      throw std::runtime_error("robot.joint_limits_rad must give [lo, hi] for each dh row");
    }
    for (const json& l : r["joint_limits_rad"]) {
      if (!l.is_array() || l.size() != 2 || !l[0].is_number() || !l[1].is_number() ||
          !(l[0].get<double>() < l[1].get<double>())) {
        throw std::runtime_error("robot.joint_limits_rad rows are [lo, hi] with lo < hi");
      }
      c.limits.emplace_back(l[0].get<double>(), l[1].get<double>());
    }
  }
  if (!c.have_box && c.dh.empty()) throw std::runtime_error("robot needs workspace_mm, dh with joint_limits_rad, or both");
  if (j.contains("max_tilt_deg")) {
    const double t = Number(j, "max_tilt_deg");
    if (!(t > 0.0 && t <= 80.0)) throw std::runtime_error("max_tilt_deg must be in (0, 80]");
    c.max_tilt = t * kPi / 180.0;
  }
  if (j.contains("pose_noise")) {
    c.pose_mm = Number(j["pose_noise"], "mm");
    c.pose_rad = Number(j["pose_noise"], "deg") * kPi / 180.0;
    if (c.pose_mm < 0.0 || c.pose_rad < 0.0) throw std::runtime_error("pose_noise must be >= 0");
  }
  return c;
}

Cell ReadCell(const std::string& path, json* raw = nullptr) {
  const json j = ReadJsonFile(path, "cell");
  if (raw != nullptr) *raw = j;
  return CellFromJson(j);
}

// plan --next without --cell: the cell the session itself shows, in the
// contract's CELL.json form (written into PLAN.json's "cell"). The hand eye
// and plates are the session's solve (ok, weak or inconsistent) or, where
// it refuses before refining, its initialiser's; each plate is the
// rectangle (in the planner's in-plane axes) its recorded lines covered;
// the sensor's range, line length, points and noise are those the lines
// showed; the workspace is the box of the recorded flange positions
// widened by kSessionReachMm; the tilt the largest recorded one plus 5
// degrees. Returns null, with *why, when the session gives no hand eye.
constexpr double kSessionReachMm = 50.0;

json CellFromSession(const Engine<double>& recording, std::string* why) {
  auto engine = std::make_unique<Engine<double>>(recording);
  Calibration<double> cal;
  const Status solved = engine->Solve(&cal);
  const bool refined =
      solved == Status::kOk || solved == Status::kWeakGeometry || solved == Status::kInconsistentData;
  if (!refined) {
    cal = Calibration<double>();
    const Status init = engine->Initialise(&cal);
    if (init != Status::kOk) {
      *why = std::string("without --cell the plan starts from the session's own estimate of the hand eye and its "
                         "plates, and this session gives none (") +
             StatusName(init) +
             "): give --cell CELL.json with the plates and hand_eye_nominal (the CAD mount will do)";
      return json();
    }
  }
  const Transform<double>& he = cal.flange_T_sensor;
  json plates = json::array();
  for (std::size_t k = 0; k < cal.station_count; ++k) {
    const Plane<double>& plane = cal.planes[k];
    const Vec3<double> u = plane.normal.unitOrthogonal();
    const Vec3<double> v = plane.normal.cross(u);
    Eigen::Vector2d lo = Eigen::Vector2d::Constant(1e300), hi = Eigen::Vector2d::Constant(-1e300);
    for (std::size_t j = 0; j < recording.capture_count(); ++j) {
      const Capture<double>& c = recording.capture(j);
      if (recording.station_id(c.station()) != cal.station_ids[k]) continue;
      const double half = std::sqrt(3.0 * c.scatter_along() / static_cast<double>(c.count()));
      for (const double side : {-1.0, 1.0}) {
        const Vec2<double> p = c.mean() + side * half * c.axis();
        const Vec3<double> q = c.base_T_flange() * (he * Vec3<double>(p.x(), 0.0, p.y()));
        const Eigen::Vector2d in_plane(u.dot(q), v.dot(q));
        lo = lo.cwiseMin(in_plane);
        hi = hi.cwiseMax(in_plane);
      }
    }
    if (!(hi.x() >= lo.x())) continue;
    const Eigen::Vector2d mid = 0.5 * (lo + hi);
    const Vec3<double> centre = -plane.offset * plane.normal + mid.x() * u + mid.y() * v;
    plates.push_back({{"id", cal.station_ids[k]},
                      {"normal", {plane.normal.x(), plane.normal.y(), plane.normal.z()}},
                      {"offset_mm", plane.offset},
                      {"center_mm", {centre.x(), centre.y(), centre.z()}},
                      {"size_mm", {std::max(hi.x() - lo.x(), 1.0), std::max(hi.y() - lo.y(), 1.0)}}});
  }
  std::vector<double> standoffs, lengths, counts;
  double z_min = 1e300, z_max = -1e300, rss = 0.0, dof = 0.0, tilt = 0.0;
  Vec3<double> box_min = Vec3<double>::Constant(1e300), box_max = Vec3<double>::Constant(-1e300);
  for (std::size_t j = 0; j < recording.capture_count(); ++j) {
    const Capture<double>& c = recording.capture(j);
    const double half = std::sqrt(3.0 * c.scatter_along() / static_cast<double>(c.count()));
    standoffs.push_back(c.mean().y());
    lengths.push_back(2.0 * half * std::abs(c.axis().x()));
    counts.push_back(static_cast<double>(c.count()));
    z_min = std::min(z_min, c.mean().y() - half * std::abs(c.axis().y()));
    z_max = std::max(z_max, c.mean().y() + half * std::abs(c.axis().y()));
    rss += c.scatter_across() * (1.0 + (c.axis().y() / c.axis().x()) * (c.axis().y() / c.axis().x()));
    dof += static_cast<double>(c.count()) - 2.0;
    box_min = box_min.cwiseMin(c.translation());
    box_max = box_max.cwiseMax(c.translation());
    for (std::size_t k = 0; k < cal.station_count; ++k) {
      if (recording.station_id(c.station()) != cal.station_ids[k]) continue;
      const Vec3<double> view = c.rotation() * he.rotation.col(2);
      tilt = std::max(tilt, std::acos(std::min(std::abs(view.dot(cal.planes[k].normal)), 1.0)));
    }
  }
  auto median = [](std::vector<double> x) {
    std::nth_element(x.begin(), x.begin() + static_cast<std::ptrdiff_t>(x.size() / 2), x.end());
    return x[x.size() / 2];
  };
  const double standoff = median(standoffs);
  const Quat<double> q(he.rotation);
  const Vec3<double> lo = box_min.array() - kSessionReachMm, hi = box_max.array() + kSessionReachMm;
  json cell = {
      {"plates", plates},
      {"sensor",
       {{"standoff_mm", standoff},
        {"range_mm", {std::min(z_min, standoff - 1.0), std::max(z_max, standoff + 1.0)}},
        {"line_length_mm", median(lengths)},
        {"points", std::max(3.0, std::floor(median(counts)))},
        {"noise_z_mm", std::max(std::sqrt(dof > 0.0 ? rss / dof : 0.0), 1e-6)},
        {"noise_x_mm", 0.0}}},
      {"hand_eye_nominal",
       {{"quaternion_wxyz", {q.w(), q.x(), q.y(), q.z()}},
        {"translation_mm", {he.translation.x(), he.translation.y(), he.translation.z()}}}},
      {"robot", {{"workspace_mm", {{lo.x(), lo.y(), lo.z()}, {hi.x(), hi.y(), hi.z()}}}}},
      {"max_tilt_deg", std::min(std::max(tilt * 180.0 / kPi + 5.0, 5.0), 80.0)},
      {"pose_noise", {{"mm", refined ? cal.pose_sigma_translation : 0.0},
                      {"deg", refined ? cal.pose_sigma_rotation * 180.0 / kPi : 0.0}}},
      // Where the estimate came from: the solve's status, or the initialiser.
      {"from_session", refined ? StatusName(solved) : "initialiser"}};
  if (plates.empty()) {
    *why = "the session's estimate fixes no plate: give --cell CELL.json";
    return json();
  }
  return cell;
}

struct Candidate {
  std::size_t plate = 0;
  Transform<double> base_T_flange;
  std::vector<double> joints;
};

// Inverse kinematics by damped least squares from a start, the joints
// within their limits. False when it does not reach the pose to 1e-4.
bool SolveJoints(const Cell& c, const Transform<double>& target, std::vector<double> q, std::vector<double>* out) {
  const Span<const DhJoint<double>> dh(c.dh.data(), c.dh.size());
  const std::size_t n = c.dh.size();
  for (int it = 0; it < 100; ++it) {
    const Result<Transform<double>> fk = ForwardKinematics<double>(dh, Span<const double>(q.data(), n));
    if (!fk.ok()) return false;
    Eigen::Matrix<double, 6, 1> e;
    e.head<3>() = target.translation - fk->translation;
    const Eigen::AngleAxis<double> aa(target.rotation * fk->rotation.transpose());
    e.tail<3>() = 100.0 * aa.angle() * aa.axis();  // 1 rad weighs as 100 mm
    if (e.head<3>().norm() < 1e-5 && aa.angle() < 1e-7) {
      for (std::size_t i = 0; i < n; ++i) {
        if (q[i] < c.limits[i].first || q[i] > c.limits[i].second) return false;
      }
      *out = q;
      return true;
    }
    // Bounded sizes: the library's Eigen is built without heap allocation.
    Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, kMaxDhJoints> jac(6, static_cast<Eigen::Index>(n));
    for (std::size_t i = 0; i < n; ++i) {
      std::vector<double> dq = q;
      dq[i] += 1e-6;
      const Result<Transform<double>> f2 = ForwardKinematics<double>(dh, Span<const double>(dq.data(), n));
      if (!f2.ok()) return false;
      jac.block<3, 1>(0, static_cast<Eigen::Index>(i)) = (f2->translation - fk->translation) / 1e-6;
      const Eigen::AngleAxis<double> d(f2->rotation * fk->rotation.transpose());
      jac.block<3, 1>(3, static_cast<Eigen::Index>(i)) = 100.0 * d.angle() * d.axis() / 1e-6;
    }
    const Eigen::Matrix<double, 6, 6> jjt = jac * jac.transpose() + 1e-4 * Eigen::Matrix<double, 6, 6>::Identity();
    const Eigen::Matrix<double, Eigen::Dynamic, 1, 0, kMaxDhJoints, 1> step = jac.transpose() * jjt.ldlt().solve(e);
    for (std::size_t i = 0; i < n; ++i) q[i] += step(static_cast<Eigen::Index>(i));
  }
  return false;
}

// With a DH table: the joints of a candidate from the limits' middle or
// five random starts (seeded by the candidate's index, so that a plan is
// reproducible). Only the candidates the selection takes are solved.
bool Reach(const Cell& c, std::size_t index, Candidate* cand) {
  if (c.dh.empty() || !cand->joints.empty()) return true;
  std::mt19937_64 rng(index + 1);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  for (int start = 0; start < 6; ++start) {
    std::vector<double> q0(c.dh.size());
    for (std::size_t i = 0; i < q0.size(); ++i) {
      const double f = start == 0 ? 0.5 : unit(rng);
      q0[i] = c.limits[i].first + f * (c.limits[i].second - c.limits[i].first);
    }
    if (SolveJoints(c, cand->base_T_flange, q0, &cand->joints)) return true;
  }
  return false;
}

// A view of plate k from base_T_sensor, kept when both ends of the line
// are on the plate and in range and the flange is on the sensor's side of
// the plate and in the workspace box.
bool Admit(const Cell& c, std::size_t k, const Transform<double>& base_T_sensor, Candidate* out) {
  const CellPlate& p = c.plates[k];
  const Vec3<double>& n = p.plane.normal;
  const Vec3<double> x = base_T_sensor.rotation.col(0), z = base_T_sensor.rotation.col(2);
  const double nz = n.dot(z);
  if (!(std::abs(nz) > 1e-3)) return false;
  for (const double end : {-0.5 * c.line_length, 0.5 * c.line_length}) {
    const double zz = -(n.dot(base_T_sensor.translation) + p.plane.offset + end * n.dot(x)) / nz;
    const Vec3<double> q = base_T_sensor.translation + end * x + zz * z;
    if (!(zz > c.z_min && zz < c.z_max && std::abs(p.u.dot(q - p.centre)) <= 0.5 * p.width &&
          std::abs(p.v.dot(q - p.centre)) <= 0.5 * p.height)) {
      return false;
    }
  }
  Candidate cand;
  cand.plate = k;
  cand.base_T_flange = base_T_sensor * c.flange_T_sensor.Inverse();
  const Vec3<double>& t = cand.base_T_flange.translation;
  if (n.dot(t) + p.plane.offset <= 0.0) return false;  // the flange behind the plate
  if (c.have_box && !((t.array() >= c.box_min.array()).all() && (t.array() <= c.box_max.array()).all())) return false;
  *out = cand;
  return true;
}

// Every candidate view of every plate the cell allows (reach by the DH
// table is checked when one is taken: Reach).
std::vector<Candidate> Candidates(const Cell& c) {
  std::vector<Candidate> out;
  for (std::size_t k = 0; k < c.plates.size(); ++k) {
    const CellPlate& p = c.plates[k];
    const Vec3<double>& n = p.plane.normal;
    for (const double fu : {-0.3, 0.0, 0.3}) {
      for (const double fv : {-0.3, 0.0, 0.3}) {
        const Vec3<double> spot = p.centre + fu * p.width * p.u + fv * p.height * p.v;
        for (const double tilt_frac : {0.0, 0.5, 1.0}) {
          for (int az = 0; az < (tilt_frac == 0.0 ? 1 : 8); ++az) {
            const double tilt = tilt_frac * c.max_tilt, a = az * kPi / 4.0;
            const Vec3<double> d = std::cos(tilt) * n + std::sin(tilt) * (std::cos(a) * p.u + std::sin(a) * p.v);
            for (const double range_frac : {-0.25, 0.0, 0.25}) {
              const double range = c.standoff + range_frac * (c.z_max - c.z_min);
              for (const double psi : {0.0, kPi / 3.0, 2.0 * kPi / 3.0}) {
                const Vec3<double> z = -d;
                const Vec3<double> x0 = (p.u - p.u.dot(z) * z).normalized();
                const Vec3<double> x = std::cos(psi) * x0 + std::sin(psi) * z.cross(x0);
                Transform<double> base_T_sensor;
                base_T_sensor.rotation.col(0) = x;
                base_T_sensor.rotation.col(1) = z.cross(x);
                base_T_sensor.rotation.col(2) = z;
                base_T_sensor.translation = spot + range * d;
                Candidate cand;
                if (Admit(c, k, base_T_sensor, &cand)) out.push_back(cand);
              }
            }
          }
        }
      }
    }
  }
  return out;
}

// --next: moves of the recorded poses. Each recorded wrist orientation,
// translated along the plate's axes and its normal: what completes an
// orientation group whose translations did not span three directions.
void AddRecordedMoves(const Cell& c, const Engine<double>& recording, std::vector<Candidate>* out) {
  for (std::size_t j = 0; j < recording.capture_count(); ++j) {
    const Capture<double>& cap = recording.capture(j);
    const std::uint32_t id = recording.station_id(cap.station());
    std::size_t k = 0;
    while (k < c.plates.size() && c.plates[k].id != id) ++k;
    if (k == c.plates.size()) continue;
    const CellPlate& p = c.plates[k];
    const Transform<double> base_T_sensor = cap.base_T_flange() * c.flange_T_sensor;
    const Vec3<double> directions[3] = {p.u, p.v, p.plane.normal};
    for (const Vec3<double>& d : directions) {
      for (const double step : {-20.0, -10.0, 10.0, 20.0}) {
        Transform<double> moved = base_T_sensor;
        moved.translation += step * d;
        Candidate cand;
        if (Admit(c, k, moved, &cand)) out->push_back(cand);
      }
    }
  }
}

struct PlanPrediction {
  Status status = Status::kTooFewProfiles;
  Calibration<double> cal;
  // The ranking of a refused solve: Engine::Predict at the nominal (how
  // many directions are undetermined, the sum of the determined axes'
  // sigma over their units), and the orientation groups the closed form
  // can use (UsefulGroups).
  std::size_t undetermined = 6;
  std::size_t useful_groups = 0;
  double determined_sum = 0.0;
};

// The orientation groups the seed closed form can use, counted as it does
// (docs/method.md): captures at one station whose rotations differ by less
// than the engine's tolerance, at least four, their translations spanning
// three directions by more than 0.5 mm each. A refused session whose
// groups' translations lie on a line needs exactly the poses that add one.
std::size_t UsefulGroups(const Engine<double>& e) {
  const double tolerance = e.config().group_rotation_tolerance;
  std::vector<bool> grouped(e.capture_count(), false);
  std::size_t useful = 0;
  for (std::size_t ref = 0; ref < e.capture_count(); ++ref) {
    if (grouped[ref]) continue;
    const Capture<double>& r = e.capture(ref);
    Mat3<double> spread = Mat3<double>::Zero();
    std::size_t members = 0;
    for (std::size_t j = ref; j < e.capture_count(); ++j) {
      const Capture<double>& c = e.capture(j);
      if (grouped[j] || c.station() != r.station() || RotationAngle(r.rotation(), c.rotation()) > tolerance) continue;
      grouped[j] = true;
      const Vec3<double> d = c.translation() - r.translation();
      spread += d * d.transpose();
      ++members;
    }
    if (members < 4) continue;
    const Eigen::SelfAdjointEigenSolver<Mat3<double>> eig(spread);
    if (eig.eigenvalues()(0) > 0.25 && eig.eigenvalues()(0) > 1e-6 * eig.eigenvalues()(2)) ++useful;
  }
  return useful;
}

// The line fit a capture gives, drawn with its noise: the fitted line's
// offset and angle move by their sampling error (the points' noise across
// the line, over their count and their spread along it).
LineFit<double> WithNoise(LineFit<double> fit, std::mt19937_64* rng) {
  const Moments<double>& m = fit.moments;
  const std::size_t n = m.count();
  const Mat2<double>& scatter = m.frame_scatter();
  if (n < 3 || !(scatter(0, 0) > 0.0)) return fit;
  const double across2 = scatter(1, 1) / static_cast<double>(n - 2);
  std::normal_distribution<double> gauss(0.0, 1.0);
  const double turn = gauss(*rng) * std::sqrt(across2 / scatter(0, 0));
  const double shift = gauss(*rng) * std::sqrt(across2 / static_cast<double>(n));
  const Vec2<double> u = m.axis();
  const Vec2<double> normal(-u.y(), u.x());
  const double c = std::cos(turn), s = std::sin(turn);
  const Vec2<double> axis(c * u.x() - s * u.y(), s * u.x() + c * u.y());
  fit.moments = Moments<double>::FromParts(n, m.mean() + shift * normal, axis, scatter);
  return fit;
}

// The robot's reading of a pose, drawn with the cell's pose noise.
Transform<double> WithNoise(Transform<double> pose, const Cell& c, std::mt19937_64* rng) {
  std::normal_distribution<double> gauss(0.0, 1.0);
  if (c.pose_rad > 0.0) {
    const Vec3<double> turn(gauss(*rng), gauss(*rng), gauss(*rng));
    pose.rotation = pose.rotation * ExpSO3<double>(c.pose_rad * turn);
  }
  if (c.pose_mm > 0.0) {
    for (int i = 0; i < 3; ++i) pose.translation(i) += c.pose_mm * gauss(*rng);
  }
  return pose;
}

}  // namespace

int Plan(const PlanOptions& o, std::ostream& out) {
  const bool next = !o.next_session.empty();
  if (o.cell_path.empty() && !next) return Fail(out, true, kExitBadInput, "bad_input", "plan needs --cell CELL.json");
  // --next: the recorded session, read once.
  SessionRun run;
  if (next) {
    ReadError error;
    std::string message;
    const std::unique_ptr<ByteSource> in = OpenByteFile(o.next_session, &message);
    if (in == nullptr) return Fail(out, true, kExitBadInput, "bad_input", "cannot open session file '" + o.next_session + "'");
    if (!RunSession(*in, &run, &error, SessionConfig<double>())) return FailRead(out, true, error);
    if (run.status != Status::kOk && run.status != Status::kCapacityExceeded) return FailRun(out, true, run);
    if (run.session->engine().capture_count() == 0) {
      return Fail(out, true, kExitUndetermined, "too_few_profiles", "the session formed no capture");
    }
  }
  Cell cell;
  json cell_json;
  const bool derived = o.cell_path.empty();
  if (derived) {
    std::string why;
    cell_json = CellFromSession(run.session->engine(), &why);
    if (cell_json.is_null()) return Fail(out, true, kExitUndetermined, "too_few_profiles", why);
  }
  try {
    cell = derived ? CellFromJson(cell_json) : ReadCell(o.cell_path, &cell_json);
  } catch (const std::exception& e) {
    return Fail(out, true, kExitBadInput, "bad_input", std::string(derived ? "the session's cell: " : "cell: ") + e.what());
  }
  if (o.target_std_deg < 0.0 || o.target_std_mm < 0.0) {
    return Fail(out, true, kExitBadInput, "bad_input", "--target-std-deg and --target-std-mm must be 0 or more");
  }
  const bool targets = o.target_std_deg > 0.0 || o.target_std_mm > 0.0;
  std::size_t most = o.poses > 0 ? o.poses : (next ? 3 : (targets ? 120 : 30));
  if (most > kMaxCaptures) {
    return Fail(out, true, kExitBadInput, "bad_input", "--poses is more than " + std::to_string(kMaxCaptures));
  }
  std::vector<Candidate> candidates = Candidates(cell);
  // --next: the recorded orientations' moves follow the cell's candidates;
  // every one of them is tried at each step (they complete groups).
  const std::size_t first_move = candidates.size();
  if (next) AddRecordedMoves(cell, run.session->engine(), &candidates);
  if (candidates.empty()) {
    return Fail(out, true, kExitUndetermined, "weak_geometry",
                "no candidate pose keeps the laser line on a plate and in range with the flange in reach: check the "
                "plates' size against line_length_mm, the range and the robot's workspace");
  }
  EngineConfig<double> base;
  base.max_rotation_sigma = 0.0;  // the plan reports sigma; the verdict is its own
  base.max_translation_sigma = 0.0;
  base.consistency_sigmas = 0.0;
  if (cell.pose_mm > 0.0 || cell.pose_rad > 0.0) {
    base.pose_noise = PoseNoise::kGiven;
    base.pose_sigma_translation = cell.pose_mm;
    base.pose_sigma_rotation = cell.pose_rad;
  }
  const EngineConfig<double> config = PlanningConfig<double>(base);
  // The criterion: the larger of the weakest rotation and translation
  // sigma, each over its target (0.01 degrees and 0.02 mm when no target).
  const double unit_rot = (o.target_std_deg > 0.0 ? o.target_std_deg : 0.01) * kPi / 180.0;
  const double unit_t = o.target_std_mm > 0.0 ? o.target_std_mm : 0.02;
  constexpr double kRefused = 1e100;  // the least score of a solve that does not stand
  auto score = [&](const PlanPrediction& p) {
    // A solve that does not stand ranks below every one that does: fewer
    // undetermined directions first, then more orientation groups the
    // closed form can use, then the smaller sigmas of the determined axes
    // (what --next needs to repair a refused session: one pose may fix some
    // of the missing directions, or complete one group, not all).
    if (p.status != Status::kOk) {
      return kRefused * (1.0 + static_cast<double>(p.undetermined)) -
             1e-10 * kRefused * static_cast<double>(p.useful_groups) + p.determined_sum;
    }
    return std::max(p.cal.weakest_rotation_sigma / unit_rot, p.cal.weakest_translation_sigma / unit_t);
  };
  auto planned = [&](const Candidate& c) {
    PlannedCapture<double> pc;
    pc.station = cell.plates[c.plate].id;
    pc.base_T_flange = c.base_T_flange;
    pc.points = cell.points;
    pc.x_min = -0.5 * cell.line_length;
    pc.x_max = 0.5 * cell.line_length;
    pc.sigma_z = cell.noise_z;
    pc.sigma_x = cell.noise_x;
    return pc;
  };
  auto engine = std::make_unique<Engine<double>>(config);
  auto trial = std::make_unique<Engine<double>>(config);
  // The refinement from the nominal alone (the planned captures are exact,
  // so the solve would start there): the covariance without the
  // initialisers' cost. The final plan is checked by the full Solve.
  const std::size_t min_redundancy = config.min_redundancy;
  // Only a solve that does not stand gets the ranking terms (score uses
  // them for nothing else).
  // check_start false leaves out --next's initialiser check (the caller
  // makes it where it matters).
  auto predict = [&](Engine<double>* e, bool check_start = true) {
    PlanPrediction p;
    const long redundancy = 2 * static_cast<long>(e->capture_count()) - 6 - 3 * static_cast<long>(e->station_count());
    if (redundancy >= static_cast<long>(min_redundancy)) {
      p.cal.flange_T_sensor = cell.flange_T_sensor;
      for (std::size_t st = 0; st < e->station_count(); ++st) {
        for (const CellPlate& plate : cell.plates) {
          if (plate.id == e->station_id(st)) p.cal.planes[st] = plate.plane;
        }
      }
      p.status = e->Refine(&p.cal);
      // --next: the recorded captures are real, so the recording's solve
      // must also start; where its initialisers cannot, it does not stand.
      if (next && check_start && p.status == Status::kOk) {
        Calibration<double> start;
        const Status init = e->Initialise(&start);
        if (init != Status::kOk) p.status = init;
      }
      if (p.status == Status::kOk) return p;
    }
    p.useful_groups = UsefulGroups(*e);
    planecal::Prediction<double> at_nominal;
    if (e->Predict(cell.flange_T_sensor, &at_nominal) == Status::kOk) {
      p.undetermined = at_nominal.undetermined;
      for (int i = 0; i < 3; ++i) {
        if (std::isfinite(at_nominal.rotation_sigma(i))) p.determined_sum += at_nominal.rotation_sigma(i) / unit_rot;
        if (std::isfinite(at_nominal.translation_sigma(i))) p.determined_sum += at_nominal.translation_sigma(i) / unit_t;
      }
    }
    return p;
  };
  std::vector<std::size_t> chosen;
  std::vector<bool> used(candidates.size(), false);
  std::mt19937_64 rng(o.seed);
  std::vector<std::size_t> order(candidates.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::shuffle(order.begin(), order.end(), rng);
  PlanPrediction current;
  // --next: the session's own captures come first (real lines, their
  // noise), then up to `most` new poses.
  PlanPrediction before;
  std::size_t recorded = 0;
  Transform<double> last_recorded;
  if (next) {
    const Engine<double>& recording = run.session->engine();
    for (std::size_t j = 0; j < recording.capture_count(); ++j) {
      const Capture<double>& c = recording.capture(j);
      const std::uint32_t id = recording.station_id(c.station());
      bool known = false;
      for (const CellPlate& plate : cell.plates) known = known || plate.id == id;
      // A derived cell holds the plates the session's solve fixed; a
      // station it left out (too few captures) stays out here too.
      if (!known && derived) continue;
      if (!known) {
        return Fail(out, true, kExitBadInput, "bad_input",
                    "the session's station " + std::to_string(id) + " is no plate of the cell: give each plate its station's id");
      }
      LineFit<double> fit;
      fit.moments = c.moments();
      if (engine->AddCapture(id, c.base_T_flange(), fit) != Status::kOk) {
        return Fail(out, true, kExitBadInput, "capacity_exceeded", "the session holds more captures than planecal plans with");
      }
      last_recorded = c.base_T_flange();
    }
    recorded = engine->capture_count();
    before.status = engine->Solve(&before.cal);
    current = predict(engine.get());
  }
  // Start: candidates in random order until the solve stands.
  for (const std::size_t i : order) {
    if (next) break;
    if (chosen.size() >= most) break;
    if (!Reach(cell, i, &candidates[i])) {
      used[i] = true;
      continue;
    }
    if (AddPlannedCapture<double>(planned(candidates[i]), cell.flange_T_sensor, cell.plates[candidates[i].plate].plane,
                                  engine.get()) != Status::kOk) {
      continue;
    }
    chosen.push_back(i);
    used[i] = true;
    if (chosen.size() >= 8) {
      current = predict(engine.get());
      if (current.status == Status::kOk) break;
    }
  }
  // Greedy: the candidate of a random subset that lowers the criterion most.
  // Targets are met when the full solve says so (it leaves out a plate
  // seen by fewer than three captures; the refinement alone does not).
  auto met = [&]() {
    if (!targets || score(current) > 1.0) return false;
    PlanPrediction full;
    full.status = engine->Solve(&full.cal);
    return score(full) <= 1.0;
  };
  // --next: noise-free captures can start an initialiser that real ones
  // cannot (one conditioned just enough for exact lines), so a trial the
  // prediction accepts stands only when the recording's solve is ok on each
  // of kReplicas draws of the planned captures' line and pose noise, the
  // session's captures as recorded. The draws depend on the seed and the
  // replica only, so every candidate of a step meets the same noise.
  constexpr int kReplicas = 3;
  const std::unique_ptr<Engine<double>> recorded_only = next ? std::make_unique<Engine<double>>(*engine) : nullptr;
  auto stands_with_noise = [&](std::size_t candidate) {
    std::vector<std::size_t> added(chosen);
    added.push_back(candidate);
    for (int r = 0; r < kReplicas; ++r) {
      std::mt19937_64 draw(o.seed * 1000003u + static_cast<std::uint64_t>(r));
      *trial = *recorded_only;
      for (const std::size_t i : added) {
        LineFit<double> fit;
        const Candidate& c = candidates[i];
        if (PlannedLineFit<double>(planned(c), cell.flange_T_sensor, cell.plates[c.plate].plane, &fit) != Status::kOk) {
          return false;
        }
        // The line's draws first, then the pose's.
        const LineFit<double> drawn = WithNoise(fit, &draw);
        const Transform<double> read = WithNoise(c.base_T_flange, cell, &draw);
        if (trial->AddCapture(cell.plates[c.plate].id, read, drawn) != Status::kOk) return false;
      }
      Calibration<double> cal;
      if (trial->Solve(&cal) != Status::kOk) return false;
    }
    return true;
  };
  while (chosen.size() < most && (next || current.status == Status::kOk) && !met()) {
    const double now = score(current);
    std::vector<std::pair<double, std::size_t>> better;  // (score, candidate), those that lower it
    std::shuffle(order.begin(), order.end(), rng);
    // Of the cell's candidates, 60 drawn at random (--next: 240, for its few
    // steps); with --next, every move of a recorded orientation as well.
    const std::size_t draws = next ? 240 : 60;
    // --next with a solve that stands: whether the recording's solve can
    // start (its initialisers: nine tenths of the time when made for every
    // candidate) is checked only for the candidates the walk below reaches.
    // One that cannot start scores as refused, above `now`, so it would not
    // be among the better ones: skipping it there is the same plan.
    const bool defer_start = next && current.status == Status::kOk;
    // trial: the plan so far and candidate i.
    auto trial_with = [&](std::size_t i) {
      *trial = *engine;
      return AddPlannedCapture<double>(planned(candidates[i]), cell.flange_T_sensor,
                                       cell.plates[candidates[i].plate].plane, trial.get()) == Status::kOk;
    };
    auto starts = [&](std::size_t i) {
      Calibration<double> start;
      return trial_with(i) && trial->Initialise(&start) == Status::kOk;
    };
    std::size_t tried = 0;
    for (std::size_t k = 0; k < order.size(); ++k) {
      const std::size_t i = order[k];
      if (used[i]) continue;
      if (i < first_move && ++tried > draws) continue;
      if (!trial_with(i)) continue;
      const double s = score(predict(trial.get(), !defer_start));
      if (s < now) better.emplace_back(s, i);
    }
    // The best that the arm reaches (and, with --next, that stands with
    // noise where it claims a solve); ties keep the shuffled order.
    std::stable_sort(better.begin(), better.end(),
                     [](const auto& a, const auto& b) { return a.first < b.first; });
    std::size_t best_i = candidates.size();
    for (const auto& [s, i] : better) {
      if (defer_start && s < 0.5 * kRefused && !starts(i)) continue;
      if (!Reach(cell, i, &candidates[i])) {
        used[i] = true;
        continue;
      }
      if (next && s < 0.5 * kRefused && !stands_with_noise(i)) continue;
      best_i = i;
      break;
    }
    if (best_i == candidates.size()) break;  // nothing helps any more
    const Status added = AddPlannedCapture<double>(planned(candidates[best_i]), cell.flange_T_sensor,
                                                   cell.plates[candidates[best_i].plate].plane, engine.get());
    if (added != Status::kOk) break;
    chosen.push_back(best_i);
    used[best_i] = true;
    current = predict(engine.get());
  }
  if (current.status == Status::kOk) {
    // What the recording's solve will say of these captures.
    current.status = engine->Solve(&current.cal);
  }
  if (current.status != Status::kOk) {
    return Fail(out, true, kExitUndetermined, StatusName(current.status),
                "the candidate poses do not determine the hand-eye transform: add plates at other tilts or widen "
                "max_tilt_deg and the workspace");
  }
  if (chosen.empty()) {
    return Fail(out, true, kExitUndetermined, "weak_geometry", "no candidate pose improves the session");
  }
  // Travel: nearest neighbour from the first (--next: from the session's
  // last pose), 1 rad of wrist turn as 200 mm.
  std::vector<std::size_t> tour;
  std::vector<bool> placed(chosen.size(), false);
  if (!next) {
    tour.push_back(chosen.front());
    placed[0] = true;
  }
  for (std::size_t step = tour.size(); step < chosen.size(); ++step) {
    const Transform<double>& from = tour.empty() ? last_recorded : candidates[tour.back()].base_T_flange;
    double best = 1e300;
    std::size_t best_k = 0;
    for (std::size_t k = 0; k < chosen.size(); ++k) {
      if (placed[k]) continue;
      const Transform<double>& to = candidates[chosen[k]].base_T_flange;
      const double cost = (to.translation - from.translation).norm() +
                          200.0 * RotationAngle<double>(to.rotation, from.rotation);
      if (cost < best) {
        best = cost;
        best_k = k;
      }
    }
    placed[best_k] = true;
    tour.push_back(chosen[best_k]);
  }
  json poses = json::array();
  for (const std::size_t i : tour) {
    const Candidate& c = candidates[i];
    const Quat<double> q(c.base_T_flange.rotation);
    const Vec3<double>& t = c.base_T_flange.translation;
    json p = {{"station", cell.plates[c.plate].id},
              {"translation_mm", {t.x(), t.y(), t.z()}},
              {"quaternion_wxyz", {q.w(), q.x(), q.y(), q.z()}}};
    if (!c.joints.empty()) p["joints_rad"] = c.joints;
    poses.push_back(p);
  }
  const Calibration<double>& cal = current.cal;
  const Vec3<double> rot = cal.rotation_sigma * 180.0 / kPi;
  json plan = {{"status", "ok"},
               {"poses", poses},
               {"predicted_std",
                {{"rotation_deg", {rot.x(), rot.y(), rot.z()}},
                 {"translation_mm", {cal.translation_sigma.x(), cal.translation_sigma.y(), cal.translation_sigma.z()}}}},
               {"weakest",
                {{"rotation", {{"axis_flange", {cal.weakest_rotation_axis.x(), cal.weakest_rotation_axis.y(),
                                                cal.weakest_rotation_axis.z()}},
                               {"std_deg", cal.weakest_rotation_sigma * 180.0 / kPi}}},
                 {"translation", {{"axis_flange", {cal.weakest_translation_axis.x(), cal.weakest_translation_axis.y(),
                                                   cal.weakest_translation_axis.z()}},
                                  {"std_mm", cal.weakest_translation_sigma}}}}},
               {"candidates", candidates.size()},
               // The cell itself, so that `simulate --plan` can record the plan.
               {"cell", cell_json}};
  if (next) {
    // What the session says without the new poses.
    json session = {{"captures", recorded}, {"status", before.status == Status::kOk ? "ok" : StatusName(before.status)}};
    if (before.status == Status::kOk || before.status == Status::kWeakGeometry) {
      session["weakest"] = {{"rotation_std_deg", before.cal.weakest_rotation_sigma * 180.0 / kPi},
                            {"translation_std_mm", before.cal.weakest_translation_sigma}};
    }
    plan["session"] = session;
  }
  if (targets && score(current) > 1.0) {
    json extra = {{"predicted_std", plan["predicted_std"]}, {"weakest", plan["weakest"]}};
    std::ostringstream m;
    m << "the targets are out of reach with " << chosen.size()
      << " poses of these candidates (weakest one-sigma " << cal.weakest_rotation_sigma * 180.0 / kPi << " deg, "
      << cal.weakest_translation_sigma << " mm): allow more --poses, more tilt, or more plates";
    return Fail(out, true, kExitUndetermined, "weak_geometry", m.str());
  }
  const std::string text = plan.dump(2);
  std::ofstream file(o.out_path);
  file << text << "\n";
  file.close();
  if (!file) return Fail(out, true, kExitBadInput, "bad_input", "cannot write '" + o.out_path + "'");
  if (!o.svg_path.empty()) {
    // Top view: plates' outlines, the poses in order with the sensor's view.
    Vec3<double> lo = Vec3<double>::Constant(1e300), hi = Vec3<double>::Constant(-1e300);
    for (const CellPlate& p : cell.plates) {
      lo = lo.cwiseMin(p.centre);
      hi = hi.cwiseMax(p.centre);
    }
    for (const std::size_t i : tour) {
      lo = lo.cwiseMin(candidates[i].base_T_flange.translation);
      hi = hi.cwiseMax(candidates[i].base_T_flange.translation);
    }
    const double span = std::max((hi - lo).head<2>().maxCoeff(), 100.0) * 1.3, size = 600.0;
    const Vec3<double> mid = 0.5 * (lo + hi);
    auto px = [&](const Vec3<double>& p) { return size / 2 + size * (p.x() - mid.x()) / span; };
    auto py = [&](const Vec3<double>& p) { return 40 + size / 2 - size * (p.y() - mid.y()) / span; };
    std::ofstream svg(o.svg_path);
    svg << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << size
        << "\" height=\"" << size + 60 << "\" font-family=\"sans-serif\" font-size=\"11\">\n"
        << "<rect width=\"100%\" height=\"100%\" fill=\"#fff\"/>\n<text x=\"10\" y=\"20\" font-size=\"14\">planecal plan: "
        << tour.size() << " poses, top view (base x right, y up); predicted 1-sigma " << std::setprecision(3)
        << cal.weakest_rotation_sigma * 180.0 / kPi << " deg / " << cal.weakest_translation_sigma << " mm</text>\n";
    for (const CellPlate& p : cell.plates) {
      svg << "<polygon fill=\"#dde\" stroke=\"#446\" points=\"";
      for (const auto& [a, b] : {std::pair<double, double>{-1, -1}, {1, -1}, {1, 1}, {-1, 1}}) {
        const Vec3<double> corner = p.centre + 0.5 * a * p.width * p.u + 0.5 * b * p.height * p.v;
        svg << px(corner) << "," << py(corner) << " ";
      }
      svg << "\"/>\n";
    }
    for (std::size_t k = 0; k < tour.size(); ++k) {
      const Transform<double>& f = candidates[tour[k]].base_T_flange;
      const Vec3<double> view = f.translation + 40.0 * (f.rotation * cell.flange_T_sensor.rotation.col(2));
      if (k > 0) {
        const Vec3<double>& prev = candidates[tour[k - 1]].base_T_flange.translation;
        svg << "<line x1=\"" << px(prev) << "\" y1=\"" << py(prev) << "\" x2=\"" << px(f.translation) << "\" y2=\""
            << py(f.translation) << "\" stroke=\"#bbb\"/>\n";
      }
      svg << "<line x1=\"" << px(f.translation) << "\" y1=\"" << py(f.translation) << "\" x2=\"" << px(view)
          << "\" y2=\"" << py(view) << "\" stroke=\"#d62728\"/>\n<circle cx=\"" << px(f.translation) << "\" cy=\""
          << py(f.translation) << "\" r=\"3\" fill=\"#1f77b4\"/>\n<text x=\"" << px(f.translation) + 4 << "\" y=\""
          << py(f.translation) - 4 << "\">" << k + 1 << "</text>\n";
    }
    svg << "</svg>\n";
    if (!svg) return Fail(out, true, kExitBadInput, "bad_input", "cannot write '" + o.svg_path + "'");
  }
  out << text << "\n";
  return kExitOk;
}

int SimulatePlan(const std::string& plan_path, std::uint64_t seed, std::size_t profiles, const std::string& out_path) {
  Cell cell;
  std::vector<std::pair<std::uint32_t, Transform<double>>> poses;
  try {
    const json plan = ReadJsonFile(plan_path, "plan");
    if (!plan.contains("cell") || !plan["cell"].is_object()) {
      throw std::runtime_error("it has no \"cell\" (written by planecal plan, which records its cell there)");
    }
    cell = CellFromJson(plan["cell"]);
    if (!plan.contains("poses") || !plan["poses"].is_array() || plan["poses"].empty()) {
      throw std::runtime_error("poses: one or more poses are needed");
    }
    for (const json& p : plan["poses"]) {
      if (!p.contains("station") || !p["station"].is_number_unsigned()) {
        throw std::runtime_error("poses[].station is not an integer >= 0");
      }
      Transform<double> f;
      f.translation = Vector3(p, "translation_mm");
      f.rotation = Rotation(p, "poses[]");
      poses.emplace_back(p["station"].get<std::uint32_t>(), f);
    }
  } catch (const std::exception& e) {
    return Fail(std::cerr, false, kExitBadInput, "bad_input", std::string("plan: ") + e.what());
  }
  // The truth is the cell's nominal hand eye: the plan was made for it.
  auto scene = std::make_unique<sim::Scene>();
  scene->flange_T_sensor = cell.flange_T_sensor;
  scene->station_count = cell.plates.size();
  if (scene->station_count > kMaxStations || poses.size() > kMaxCaptures) {
    return Fail(std::cerr, false, kExitBadInput, "bad_input", "plan: more plates or poses than planecal holds");
  }
  for (std::size_t k = 0; k < cell.plates.size(); ++k) scene->planes[k] = cell.plates[k].plane;
  scene->capture_count = 0;
  for (const auto& [id, f] : poses) {
    std::size_t k = 0;
    while (k < cell.plates.size() && cell.plates[k].id != id) ++k;
    if (k == cell.plates.size()) {
      return Fail(std::cerr, false, kExitBadInput, "bad_input", "plan: a pose names station " + std::to_string(id) +
                                                                     ", which is no plate of its cell");
    }
    sim::SceneCapture& c = scene->captures[scene->capture_count++];
    c.station = static_cast<std::uint32_t>(k);
    c.base_T_flange = f;
  }
  // sensor.points are a capture's (the plan's prediction): spread over its
  // profiles.
  sim::SensorNoise noise;
  noise.points = std::max<std::size_t>(cell.points / profiles, 2);
  noise.x_min = -0.5 * cell.line_length;
  noise.x_max = 0.5 * cell.line_length;
  noise.sigma_z = cell.noise_z;
  noise.sigma_x = cell.noise_x;
  std::string message;
  const std::unique_ptr<ByteSink> out = CreateByteFile(out_path, &message);
  if (out == nullptr) return Fail(std::cerr, false, kExitBadInput, "bad_input", message);
  out->Printf("# planecal simulate --plan %s --seed %llu\n", plan_path.c_str(), static_cast<unsigned long long>(seed));
  WriteTruthHandEye(out.get(), scene->flange_T_sensor);
  for (const CellPlate& p : cell.plates) WriteTruthStation(out.get(), p.id, p.plane);
  out->Printf("# truth pose_noise_mm %g pose_noise_deg %g\n", cell.pose_mm, cell.pose_rad * 180.0 / kPi);
  out->Printf("planecal-session 1\n");
  sim::Rng rng(seed);
  std::vector<ProfilePoint<double>> buffer(noise.points);
  std::int64_t t = 100000;
  std::uint32_t station = 0xFFFFFFFFu;
  for (std::size_t j = 0; j < scene->capture_count; ++j) {
    const sim::SceneCapture& c = scene->captures[j];
    const std::uint32_t id = cell.plates[c.station].id;
    if (id != station) {
      out->Printf("station %u\n", id);
      station = id;
    }
    // The robot reports its pose with the cell's pose noise, once a pose.
    Transform<double> reported = c.base_T_flange;
    sim::PerturbPose(rng, cell.pose_mm, cell.pose_rad, &reported);
    WritePose(out.get(), t - 1000, reported);
    for (std::size_t k = 0; k < profiles; ++k) {
      if (sim::SimulateProfile<double>(*scene, c, noise, rng, Span<ProfilePoint<double>>(buffer.data(), buffer.size())) !=
          Status::kOk) {
        return Fail(std::cerr, false, 1, "simulation", "pose " + std::to_string(j) + " of the plan misses its plate");
      }
      WriteProfile(out.get(), t + 1000 * static_cast<std::int64_t>(k), buffer);
    }
    WritePose(out.get(), t + 1000 * static_cast<std::int64_t>(profiles), reported);
    t += 200000;
  }
  if (!out->Close()) return Fail(std::cerr, false, kExitBadInput, "bad_input", "cannot write '" + out_path + "'");
  return kExitOk;
}

}  // namespace planecal::tool
