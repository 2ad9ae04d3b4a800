// The host tool through its outside interface (docs/session-format.md):
// exit codes, one JSON object on stdout, line numbers in errors, accuracy
// against the simulation's truth.
#include <gtest/gtest.h>
#include <fcntl.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <iomanip>
#include <map>
#include <set>
#include <memory>
#include <cstdlib>
#include <iterator>
#include <string>
#include <vector>

#include "planecal/geometry.h"
#include "planecal/plan.h"
#include "planecal/session.h"
#include "planecal_sim/cell.h"
#include "planecal_sim/scene.h"

namespace {

using nlohmann::json;
using planecal::Mat3;
using planecal::Vec3;

struct ToolRun {
  int exit_code = -1;
  std::string out;
};

// stderr is dropped, or merged into out with merge_stderr.
ToolRun Tool(const std::string& args, bool merge_stderr = false) {
  ToolRun r;
  const std::string command = std::string(PLANECAL_TOOL) + " " + args + (merge_stderr ? " 2>&1" : " 2>/dev/null");
  std::FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return r;
  char buf[4096];
  std::size_t n = 0;
  while ((n = std::fread(buf, 1, sizeof buf, pipe)) > 0) r.out.append(buf, n);
  const int status = pclose(pipe);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

// A file name unique to the running test: ctest runs tests in parallel.
std::string TempPath(const std::string& name) {
  const ::testing::TestInfo* info = ::testing::UnitTest::GetInstance()->current_test_info();
  std::string test = std::string(info->test_suite_name()) + "." + info->name();
  for (char& ch : test) {
    if (ch == '/') ch = '_';
  }
  return ::testing::TempDir() + "planecal_tool_" + test + "_" + name;
}

void Write(const std::string& path, const std::string& text) { std::ofstream(path) << text; }

// The truth comment lines that `simulate` writes.
struct Truth {
  Mat3<double> rotation;
  Vec3<double> translation;
};
Truth ReadTruth(const std::string& path) {
  Truth t;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream s(line);
    std::string hash, truth, what, kind;
    s >> hash >> truth >> what >> kind;
    if (truth != "truth" || what != "hand_eye") continue;
    if (kind == "rotation") {
      for (int i = 0; i < 9; ++i) s >> t.rotation(i / 3, i % 3);
    } else if (kind == "quaternion_wxyz") {
      double q[4];
      std::string label;
      s >> q[0] >> q[1] >> q[2] >> q[3] >> label >> t.translation.x() >> t.translation.y() >> t.translation.z();
    }
  }
  return t;
}

Mat3<double> RotationOf(const json& rows) {
  Mat3<double> r;
  for (int i = 0; i < 3; ++i) {
    for (int k = 0; k < 3; ++k) r(i, k) = rows.at(i).at(k).get<double>();
  }
  return r;
}
Vec3<double> VectorOf(const json& v) { return Vec3<double>(v.at(0), v.at(1), v.at(2)); }

TEST(Tool, SimulateCalibrateVerifySeedProtocol) {
  const std::string session = TempPath("seed.txt");
  ASSERT_EQ(Tool("simulate --scenario seed --seed 5 --out " + session).exit_code, 0);
  const ToolRun cal = Tool("calibrate --json " + session);
  ASSERT_EQ(cal.exit_code, 0) << cal.out;
  const json j = json::parse(cal.out);  // exactly one object: parse fails on trailing text
  EXPECT_EQ(j.at("status"), "ok");
  const Truth truth = ReadTruth(session);
  const Mat3<double> r = RotationOf(j.at("hand_eye").at("rotation"));
  const Vec3<double> t = VectorOf(j.at("hand_eye").at("translation_mm"));
  EXPECT_LT((r.transpose() * r - Mat3<double>::Identity()).norm(), 1e-9);
  // Measured 0.002 deg / 0.005 mm for this seed.
  EXPECT_LT(planecal::RotationAngle<double>(r, truth.rotation) * 57.2958, 0.01);
  EXPECT_LT((t - truth.translation).norm(), 0.05);
  const json& q = j.at("hand_eye").at("quaternion_wxyz");
  const planecal::Quat<double> quat(q.at(0).get<double>(), q.at(1).get<double>(), q.at(2).get<double>(),
                                    q.at(3).get<double>());
  EXPECT_LT((quat.toRotationMatrix() - r).norm(), 1e-9);
  for (int i = 0; i < 3; ++i) {
    EXPECT_GT(j.at("std").at("rotation_deg").at(i).get<double>(), 0.0);
    EXPECT_GT(j.at("std").at("translation_mm").at(i).get<double>(), 0.0);
  }
  EXPECT_EQ(j.at("closed_form").at("method"), "seed_closed_form");
  EXPECT_EQ(j.at("captures"), 77);
  EXPECT_EQ(j.at("profiles").at("used"), 386);  // 77 x 5 dwell profiles and the first, resting "move" one
  EXPECT_EQ(j.at("profiles").at("rejected"), 76);  // one mid-move profile between captures
  EXPECT_NEAR(j.at("residual_rms_mm").get<double>(), 0.02, 0.003);
  ASSERT_EQ(j.at("stations").size(), 7u);
  for (const json& s : j.at("stations")) EXPECT_NEAR(VectorOf(s.at("normal")).norm(), 1.0, 1e-12);

  const std::string result = TempPath("seed.json");
  Write(result, cal.out);
  const ToolRun verify = Tool("verify --calibration " + result + " " + session);
  ASSERT_EQ(verify.exit_code, 0) << verify.out;
  const json v = json::parse(verify.out);
  EXPECT_EQ(v.at("status"), "ok");
  ASSERT_EQ(v.at("stations").size(), 7u);
  for (const json& s : v.at("stations")) {
    EXPECT_GT(s.at("points").get<int>(), 10000);
    EXPECT_NEAR(s.at("plane_rms_mm").get<double>(), 0.02, 0.004);  // the range noise
    EXPECT_LT(s.at("plane_max_mm").get<double>(), 0.2);
  }
  // A wrong calibration shows: 1 degree off makes the plates bend.
  json off = j;
  off["hand_eye"].erase("rotation");
  off["hand_eye"]["quaternion_wxyz"] = {0.99996192306, 0.0087265354983, 0.0, 0.0};
  Write(result, off.dump());
  const json bent = json::parse(Tool("verify --calibration " + result + " " + session).out);
  EXPECT_GT(bent.at("stations").at(0).at("plane_rms_mm").get<double>(), 0.1);
}

// The firmware path (hal_sim behind the HAL, pumped into a session, as the
// demo firmware runs on target) and the tool on the file `simulate` writes of
// the same seed agree; they differ only by the file's printed digits
// (0.1 um in points, 1 nm and 1e-12 in poses).
TEST(Tool, HostToolAndFirmwarePathAgreeOnOneSeed) {
  const std::string session = TempPath("agree.txt");
  ASSERT_EQ(Tool("simulate --scenario seed --seed 1 --out " + session).exit_code, 0);
  const ToolRun cal = Tool("calibrate --json " + session);
  ASSERT_EQ(cal.exit_code, 0) << cal.out;
  const json j = json::parse(cal.out);

  auto scene = std::make_unique<planecal::sim::Scene>();
  planecal::sim::CellConfig config;
  planecal::sim::Rng rng(1);
  ASSERT_EQ(planecal::sim::MakeScenario("seed", rng, scene.get(), &config), planecal::Status::kOk);
  planecal::sim::SimCell cell(*scene, config, 1);
  std::vector<planecal::PendingProfile<double>> pending(32);
  auto firmware = std::make_unique<planecal::Session<double>>(
      planecal::Span<planecal::PendingProfile<double>>(pending.data(), pending.size()));
  std::vector<planecal::ProfilePoint<double>> buffer(config.points);
  ASSERT_EQ(planecal::sim::RunCell<double>(
                cell, firmware.get(), planecal::Span<planecal::ProfilePoint<double>>(buffer.data(), buffer.size())),
            planecal::Status::kOk);
  planecal::Calibration<double> result;
  ASSERT_EQ(firmware->Solve(&result), planecal::Status::kOk);
  EXPECT_EQ(j.at("profiles").at("used").get<std::size_t>(), firmware->counts().used);
  EXPECT_EQ(j.at("profiles").at("rejected").get<std::size_t>(), firmware->counts().rejected);
  EXPECT_LT(planecal::RotationAngle<double>(RotationOf(j.at("hand_eye").at("rotation")),
                                            result.flange_T_sensor.rotation) * 57.2958,
            1e-4);
  EXPECT_LT((VectorOf(j.at("hand_eye").at("translation_mm")) - result.flange_T_sensor.translation).norm(), 1e-3);
}

// Simulates a scenario, calibrates it, and checks the result against the
// file's truth; returns the JSON result.
json CalibratesToTruth(const std::string& scenario, int seed, double max_rot_deg, double max_trans_mm) {
  const std::string session = TempPath(scenario + ".txt");
  EXPECT_EQ(Tool("simulate --scenario " + scenario + " --seed " + std::to_string(seed) + " --out " + session).exit_code,
            0);
  const ToolRun cal = Tool("calibrate --json " + session);
  EXPECT_EQ(cal.exit_code, 0) << cal.out;
  const json j = json::parse(cal.out);
  const Truth truth = ReadTruth(session);
  EXPECT_LT(planecal::RotationAngle<double>(RotationOf(j.at("hand_eye").at("rotation")), truth.rotation) * 57.2958,
            max_rot_deg);
  EXPECT_LT((VectorOf(j.at("hand_eye").at("translation_mm")) - truth.translation).norm(), max_trans_mm);
  return j;
}

TEST(Tool, RichOrientationsNeedNoTranslationGroups) {
  const json j = CalibratesToTruth("rich-orientations", 2, 0.02, 0.1);
  EXPECT_EQ(j.at("closed_form").at("method"), "line_directions");
}

TEST(Tool, JointFeedMatchesTruth) { CalibratesToTruth("seed-joints", 4, 0.01, 0.05); }

TEST(Tool, DegenerateMotionExitsThree) {
  const std::string session = TempPath("norot.txt");
  ASSERT_EQ(Tool("simulate --scenario no-rotation --seed 1 --out " + session).exit_code, 0);
  const ToolRun cal = Tool("calibrate --json " + session);
  EXPECT_EQ(cal.exit_code, 3);
  const json j = json::parse(cal.out);
  EXPECT_EQ(j.at("status"), "error");
  EXPECT_EQ(j.at("code"), "degenerate_rotations");
  EXPECT_FALSE(j.at("message").get<std::string>().empty());
}

TEST(Tool, TooFewProfilesExitsThree) {
  const std::string session = TempPath("few.txt");
  Write(session,
        "planecal-session 1\npose 0 0 0 0 1 0 0 0\nprofile 5 3 0 150 1 150 2 150\npose 10 0 0 0 1 0 0 0\n");
  const ToolRun cal = Tool("calibrate --json " + session);
  EXPECT_EQ(cal.exit_code, 3);
  EXPECT_EQ(json::parse(cal.out).at("code"), "too_few_profiles");
}

// A session of `captures` captures, each one profile of 20 points between
// two equal pose records, with a new station every `per_station` captures.
std::string ManyCaptures(int captures, int per_station) {
  std::ostringstream s;
  s << "planecal-session 1\n";
  for (int c = 0; c < captures; ++c) {
    if (c % per_station == 0) s << "station " << c / per_station << "\n";
    const long t = 100L * c;
    const std::string pose = " " + std::to_string(c) + " 0 500 1 0 0 0\n";
    s << "pose " << t << pose << "profile " << t + 1 << " 20";
    for (int i = 0; i < 20; ++i) s << " " << i - 10 << " " << 150.0 + 0.02 * i + 0.001 * ((i * 7) % 5 - 2);
    s << "\npose " << t + 2 << pose;
  }
  return s.str();
}

// Hostile and malformed sessions: exit 2 (bad_input, naming the line) or 3
// (capacity_exceeded, too_few_profiles), one JSON object, never a crash.
TEST(Tool, HostileSessionsExitWithTheirCodeAndLine) {
  const std::string good_pose = "pose 0 1 2 3 1 0 0 0\n";
  const std::string huge_token(10 * 1000 * 1000, '7');
  std::string eight_dh = "planecal-session 1\n";
  for (int i = 0; i < 8; ++i) eight_dh += "dh 0 0 0 0\n";
  const struct {
    const char* what;
    std::string text;
    int exit_code;
    const char* code;
    int line;  // 0: no line number expected
  } cases[] = {
      {"empty file", "", 2, "bad_input", 1},
      {"comments only", "# only a comment\nstation 0\n", 2, "bad_input", 2},
      {"wrong header", "planecal-session 2\n", 2, "bad_input", 1},
      {"unknown record", "planecal-session 1\n" + good_pose + "bogus 1 2\n", 2, "bad_input", 3},
      {"short pose", "planecal-session 1\npose 0 1 2 3 1 0 0\n", 2, "bad_input", 2},
      {"quaternion of norm 2", "planecal-session 1\npose 0 1 2 3 2 0 0 0\n", 2, "bad_input", 2},
      {"quaternion slightly off", "planecal-session 1\npose 0 1 2 3 1.01 0 0 0\n", 2, "bad_input", 2},
      {"non-numeric field", "planecal-session 1\npose 0 1 2 x 1 0 0 0\n", 2, "bad_input", 2},
      {"NaN in a pose", "planecal-session 1\npose 0 1 2 nan 1 0 0 0\n", 2, "bad_input", 2},
      {"Inf in a pose", "planecal-session 1\npose 0 1 2 3 1 0 0 -inf\n", 2, "bad_input", 2},
      {"decreasing timestamps", "planecal-session 1\npose 10 1 2 3 1 0 0 0\npose 5 1 2 3 1 0 0 0\n", 2,
       "bad_input", 3},
      {"negative timestamp", "planecal-session 1\npose -1 1 2 3 1 0 0 0\n", 2, "bad_input", 2},
      {"truncated profile", "planecal-session 1\n" + good_pose + "profile 1 3 0 150 1 150\n", 2, "bad_input", 3},
      {"profile count too small", "planecal-session 1\n" + good_pose + "profile 1 2 0 150\n", 2, "bad_input", 3},
      {"fractional time", "planecal-session 1\n" + good_pose + "profile 1.5 1 0 150\n", 2, "bad_input", 3},
      {"negative station", "planecal-session 1\nstation -1\n", 2, "bad_input", 2},
      {"station id beyond 32 bits", "planecal-session 1\nstation 4294967296\n", 2, "bad_input", 2},
      {"joints without dh", "planecal-session 1\n\n# gap\njoints 0 0.1\n", 2, "bad_input", 4},
      {"pose and joints mixed", "planecal-session 1\ndh 0 0 0 0\n" + good_pose + "joints 1 0.1\n", 2, "bad_input", 4},
      {"joints then pose", "planecal-session 1\ndh 0 0 0 0\njoints 1 0.1\n" + good_pose, 2, "bad_input", 4},
      {"more joints than dh lines", "planecal-session 1\ndh 0 0 0 0\njoints 1 0.1 0.2\n", 2, "bad_input", 3},
      {"eight dh lines", eight_dh, 2, "bad_input", 9},
      {"10 MB token", "planecal-session 1\n" + good_pose + "profile 1 1 " + huge_token + " 150\n", 2, "bad_input", 3},
      {"10 MB comment", "planecal-session 1\n#" + huge_token + "\n" + good_pose, 3, "too_few_profiles", 0},
      {"invalid UTF-8 in a record", "planecal-session 1\n" + good_pose + "bo\xff\xfegus 1 2\n", 2, "bad_input", 3},
      {"invalid UTF-8 in a number", "planecal-session 1\npose 0 1 2 \xc3\x28 1 0 0 0\n", 2, "bad_input", 2},
      {"a lone continuation byte header", "\x80planecal-session 1\n", 2, "bad_input", 1},
      {"more stations than capacity", ManyCaptures(static_cast<int>(planecal::kMaxStations) + 1, 1), 3,
       "capacity_exceeded", 0},
      {"more captures than capacity", ManyCaptures(static_cast<int>(planecal::kMaxCaptures) + 1, 1000), 3,
       "capacity_exceeded", 0},
  };
  const std::string session = TempPath("bad.txt");
  for (const auto& c : cases) {
    Write(session, c.text);
    const ToolRun cal = Tool("calibrate --json " + session);
    EXPECT_EQ(cal.exit_code, c.exit_code) << c.what;
    const json j = json::parse(cal.out, nullptr, false);
    ASSERT_FALSE(j.is_discarded()) << c.what << ": not one JSON object";
    EXPECT_EQ(j.at("status"), "error") << c.what;
    EXPECT_EQ(j.at("code"), c.code) << c.what << " -> " << j.at("message");
    const std::string message = j.at("message").get<std::string>();
    EXPECT_LT(message.size(), 300u) << c.what;
    if (c.line > 0) {
      EXPECT_NE(message.find("line " + std::to_string(c.line) + ":"), std::string::npos) << c.what << " -> " << message;
    }
  }
  std::printf("tool: %zu hostile sessions\n", sizeof cases / sizeof cases[0]);
  EXPECT_EQ(Tool("calibrate --json /nonexistent/session.txt").exit_code, 2);
  EXPECT_EQ(Tool("calibrate").exit_code, 2);
  EXPECT_EQ(Tool("simulate --scenario nonesuch").exit_code, 2);
  EXPECT_EQ(Tool("verify --calibration /nonexistent.json " + session).exit_code, 2);
}

// The second round's result fields: converged, iterations, weakest,
// profiles.rejected_by adding up to rejected; --max-std-* turn a good
// session into weak_geometry with the weakest directions.
TEST(Tool, ResultCarriesConvergenceWeakestAndRejectionReasons) {
  const std::string session = TempPath("seed.session");
  ASSERT_EQ(Tool("simulate --scenario seed --seed 3 --out " + session).exit_code, 0);
  const ToolRun ok = Tool("calibrate --json " + session);
  ASSERT_EQ(ok.exit_code, 0) << ok.out;
  const json j = json::parse(ok.out);
  EXPECT_TRUE(j.at("converged").get<bool>());
  EXPECT_GT(j.at("iterations").get<int>(), 0);
  const json& w = j.at("weakest");
  double norm = 0.0;
  for (const auto& v : w.at("rotation").at("axis_flange")) norm += v.get<double>() * v.get<double>();
  EXPECT_NEAR(norm, 1.0, 1e-9);
  double largest = 0.0;
  for (const auto& v : j.at("std").at("rotation_deg")) largest = std::max(largest, v.get<double>());
  EXPECT_GE(w.at("rotation").at("std_deg").get<double>(), largest * (1.0 - 1e-9));
  std::size_t by = 0;
  for (const auto& kv : j.at("profiles").at("rejected_by").items()) by += kv.value().get<std::size_t>();
  EXPECT_EQ(by, j.at("profiles").at("rejected").get<std::size_t>());
  EXPECT_GT(j.at("profiles").at("rejected_by").at("moving").get<std::size_t>(), 0u);
  const ToolRun weak = Tool("calibrate --json --max-std-mm 0.0001 " + session);
  EXPECT_EQ(weak.exit_code, 3);
  const json k = json::parse(weak.out);
  EXPECT_EQ(k.at("code"), "weak_geometry");
  EXPECT_TRUE(k.contains("weakest"));
  EXPECT_NE(k.at("message").get<std::string>().find("flange direction"), std::string::npos);
  EXPECT_EQ(Tool("calibrate --json --max-std-mm 0 --max-std-deg 0 " + session).exit_code, 0);
  EXPECT_EQ(Tool("calibrate --json --max-std-mm -1 " + session).exit_code, 2);
}

// The capacity session is itself sound: within capacity it calibrates far
// enough to fail only for lack of rotation, not for its format.
TEST(Tool, CapacitySessionsAreWellFormed) {
  const std::string session = TempPath("cap.txt");
  Write(session, ManyCaptures(static_cast<int>(planecal::kMaxStations), 1));
  const ToolRun cal = Tool("calibrate --json " + session);
  EXPECT_EQ(cal.exit_code, 3);
  EXPECT_NE(json::parse(cal.out).at("code"), "capacity_exceeded");
}

TEST(Tool, InvalidPointsAndCommentsAreAccepted) {
  // nan points are skipped, comments and tabs are fine; too few captures still.
  const std::string session = TempPath("nan.txt");
  Write(session, "# header next\nplanecal-session 1  # trailing comment\n\tpose 0 0 0 0 1 0 0 0\n"
                 "profile 5 4 nan nan 0 150 1 150.2 2 150.4\npose 10 0 0 0 1 0 0 0\n");
  const ToolRun cal = Tool("calibrate --json " + session);
  EXPECT_EQ(cal.exit_code, 3);
  EXPECT_EQ(json::parse(cal.out).at("code"), "too_few_profiles");
}

// ---------------------------------------------------------------------------
// import and report (docs/import.md, docs/report.md): a simulated recording
// written in each vendor's convention by this test's own formulas.

// A profile taken standing still (its pose samples before and after equal),
// with its pose and station.
struct StillProfile {
  std::uint32_t station = 0;
  std::vector<double> pose;  // x y z qw qx qy qz as the session writes it
  std::vector<std::string> points;  // x z x z ... as written (nan kept)
};

std::vector<StillProfile> StillProfiles(const std::string& session, bool one_a_capture) {
  std::vector<StillProfile> out;
  std::ifstream in(session);
  std::string line;
  std::uint32_t station = 0;
  std::vector<double> last;
  std::vector<StillProfile> pending;  // the profiles since the last pose sample
  while (std::getline(in, line)) {
    std::istringstream s(line);
    std::string kind;
    s >> kind;
    if (kind == "station") {
      s >> station;
    } else if (kind == "pose") {
      long long t = 0;
      s >> t;
      std::vector<double> pose(7);
      for (double& v : pose) s >> v;
      for (const StillProfile& p : pending) {
        if (p.pose != pose) continue;
        const bool same_capture = !out.empty() && out.back().pose == pose && out.back().station == p.station;
        if (!(one_a_capture && same_capture)) out.push_back(p);
      }
      pending.clear();
      last = pose;
    } else if (kind == "profile" && !last.empty()) {
      long long t = 0;
      std::size_t n = 0;
      s >> t >> n;
      StillProfile p;
      p.station = station;
      p.pose = last;
      p.points.resize(2 * n);
      for (std::string& v : p.points) s >> v;
      pending.push_back(std::move(p));
    }
  }
  return out;
}

planecal::Transform<double> PoseOf(const std::vector<double>& f) {
  planecal::Transform<double> t;
  t.rotation = planecal::Quat<double>(f[3], f[4], f[5], f[6]).normalized().toRotationMatrix();
  t.translation = Vec3<double>(f[0], f[1], f[2]);
  return t;
}

// One pose line in a vendor's convention, from each vendor's definition:
// Fanuc/Yaskawa R = Rz(c) Ry(b) Rx(a) with fields a b c (fixed x, y, z);
// KUKA R = Rz(A) Ry(B) Rx(C); Staubli R = Rx(a) Ry(b) Rz(c).
std::string VendorLine(const std::string& format, const planecal::Transform<double>& pose) {
  const Mat3<double>& r = pose.rotation;
  const Vec3<double>& p = pose.translation;
  const double deg = 57.29577951308232;
  std::vector<double> f = {p.x(), p.y(), p.z()};
  if (format == "fanuc-xyzwpr" || format == "yaskawa-rxryrz" || format == "kuka-xyzabc") {
    const double x = std::atan2(r(2, 1), r(2, 2));
    const double y = std::atan2(-r(2, 0), std::hypot(r(0, 0), r(1, 0)));
    const double z = std::atan2(r(1, 0), r(0, 0));
    if (format == "kuka-xyzabc") {
      f.insert(f.end(), {deg * z, deg * y, deg * x});
    } else {
      f.insert(f.end(), {deg * x, deg * y, deg * z});
    }
  } else if (format == "staubli-rxryrz") {
    f.insert(f.end(), {deg * std::atan2(-r(1, 2), r(2, 2)), deg * std::atan2(r(0, 2), std::hypot(r(0, 0), r(0, 1))),
                       deg * std::atan2(-r(0, 1), r(0, 0))});
  } else if (format == "abb-quaternion") {
    const planecal::Quat<double> q(r);
    f.insert(f.end(), {q.w(), q.x(), q.y(), q.z()});
  } else if (format == "ur-rotvec") {
    const Eigen::AngleAxis<double> aa(r);
    const Vec3<double> v = aa.angle() * aa.axis();
    f = {p.x() / 1000.0, p.y() / 1000.0, p.z() / 1000.0, v.x(), v.y(), v.z()};
  } else if (format == "matrix4x4") {
    f = {r(0, 0), r(0, 1), r(0, 2), p.x(), r(1, 0), r(1, 1), r(1, 2), p.y(),
         r(2, 0), r(2, 1), r(2, 2), p.z(), 0, 0, 0, 1};
  }
  std::string line;
  char buf[40];
  for (const double v : f) {
    std::snprintf(buf, sizeof buf, "%s%.10g", line.empty() ? "" : ", ", v);
    line += buf;
  }
  return line + "\n";
}

// Writes the recording (a pose list a station, profiles in profile_format)
// and returns the import command's arguments.
std::string WriteRecording(const std::vector<StillProfile>& profiles, const std::string& pose_format,
                           const std::string& profile_format, const std::string& dir,
                           const planecal::Transform<double>* flange_T_tool = nullptr) {
  std::map<std::uint32_t, std::vector<const StillProfile*>> stations;
  for (const StillProfile& p : profiles) stations[p.station].push_back(&p);
  std::string args = "--pose-format " + pose_format + " --profile-format " + profile_format;
  for (const auto& [id, list] : stations) {
    const std::string poses = dir + "poses" + std::to_string(id) + ".txt";
    std::ofstream pose_file(poses);
    pose_file << "# " << pose_format << "\n";
    args += " --poses " + poses + " --profiles";
    std::ofstream rows;
    if (profile_format == "csv-rows") {
      rows.open(dir + "rows" + std::to_string(id) + ".csv");
      args += " " + dir + "rows" + std::to_string(id) + ".csv";
    }
    for (std::size_t k = 0; k < list.size(); ++k) {
      planecal::Transform<double> pose = PoseOf(list[k]->pose);
      if (flange_T_tool != nullptr) pose = pose * *flange_T_tool;
      pose_file << VendorLine(pose_format, pose);
      const std::vector<std::string>& pts = list[k]->points;
      const std::string name = dir + "p" + std::to_string(id) + "_" + std::to_string(k);
      if (profile_format == "csv-rows") {
        for (std::size_t i = 0; i < pts.size(); ++i) rows << (i > 0 ? " " : "") << pts[i];
        rows << "\n";
      } else if (profile_format == "csv-xz") {
        std::ofstream f(name + ".csv");
        f << "x z\n";
        for (std::size_t i = 0; i + 1 < pts.size(); i += 2) f << pts[i] << " " << pts[i + 1] << "\n";
        args += " " + name + ".csv";
      } else if (profile_format == "opencv-yaml" || profile_format == "opencv-json") {
        // OpenCV's FileStorage matrix of x y z triples, .Nan for no return.
        const bool yaml = profile_format == "opencv-yaml";
        const std::string file = name + (yaml ? ".yml" : ".json");
        std::ofstream f(file);
        const std::string rows = std::to_string(pts.size() / 2);
        f << (yaml ? "%YAML:1.0\n---\nprofile: !!opencv-matrix\n   rows: " + rows + "\n   cols: 1\n   dt: \"3f\"\n   data: ["
                   : "{\"profile\": {\"type_id\": \"opencv-matrix\", \"rows\": " + rows +
                         ", \"cols\": 1, \"dt\": \"3f\", \"data\": [");
        for (std::size_t i = 0; i + 1 < pts.size(); i += 2) {
          const bool nan = pts[i] == "nan";
          f << (i > 0 ? ", " : "") << (nan ? ".Nan" : pts[i]) << ", 0.0, " << (nan ? ".Nan" : pts[i + 1]);
        }
        f << (yaml ? " ]\n" : "]}}\n");
        args += " " + file;
      }
    }
  }
  return args;
}

struct Solved {
  int exit_code = -1;
  Mat3<double> rotation = Mat3<double>::Identity();
  Vec3<double> translation = Vec3<double>::Zero();
  std::string out;
};
Solved Calibrate(const std::string& session) {
  Solved s;
  const ToolRun run = Tool("calibrate --json " + session);
  s.exit_code = run.exit_code;
  s.out = run.out;
  if (run.exit_code == 0) {
    const json j = json::parse(run.out);
    s.rotation = RotationOf(j.at("hand_eye").at("rotation"));
    s.translation = VectorOf(j.at("hand_eye").at("translation_mm"));
  }
  return s;
}

class ToolImport : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    // One file a process: ctest runs each test of the suite in its own, in parallel.
    session_ = new std::string(::testing::TempDir() + "planecal_import_seed_" + std::to_string(getpid()) + ".txt");
    ASSERT_EQ(Tool("simulate --scenario seed --seed 5 --out " + *session_).exit_code, 0);
    truth_ = new Truth(ReadTruth(*session_));
  }
  static void TearDownTestSuite() {
    delete session_;
    delete truth_;
  }
  static std::string* session_;
  static Truth* truth_;
};
std::string* ToolImport::session_ = nullptr;
Truth* ToolImport::truth_ = nullptr;

// Every vendor convention, with each profile format: import, then calibrate
// to the simulation's truth (the direct session gives 0.002 deg / 0.005 mm).
TEST_F(ToolImport, VendorRecordingsCalibrateToTruth) {
  const std::vector<StillProfile> all = StillProfiles(*session_, false);
  const std::vector<StillProfile> one = StillProfiles(*session_, true);
  ASSERT_EQ(one.size(), 77u);
  ASSERT_GT(all.size(), 300u);
  const std::pair<const char*, const char*> cases[] = {
      {"fanuc-xyzwpr", "csv-xz"},        {"kuka-xyzabc", "opencv-yaml"}, {"abb-quaternion", "csv-rows"},
      {"ur-rotvec", "opencv-json"},      {"yaskawa-rxryrz", "csv-rows"}, {"staubli-rxryrz", "csv-rows"},
      {"matrix4x4", "csv-rows"}};
  for (const auto& [pose_format, profile_format] : cases) {
    const bool rows = std::string(profile_format) == "csv-rows";
    const std::string dir = TempPath(std::string(pose_format) + "_");
    const std::string args = WriteRecording(rows ? all : one, pose_format, profile_format, dir);
    const std::string imported = dir + "session.txt";
    const ToolRun import = Tool("import " + args + " --out " + imported, true);
    ASSERT_EQ(import.exit_code, 0) << pose_format << ": " << import.out;
    const Solved s = Calibrate(imported);
    ASSERT_EQ(s.exit_code, 0) << pose_format << ": " << s.out;
    EXPECT_LT(planecal::RotationAngle<double>(s.rotation, truth_->rotation) * 57.2958, 0.02) << pose_format;
    EXPECT_LT((s.translation - truth_->translation).norm(), 0.1) << pose_format;
  }
}

// The same numbers read in another vendor's convention give poses that no
// hand-eye transform fits: not ok, never a plausible wrong answer.
TEST_F(ToolImport, WrongConventionIsNotOk) {
  const std::vector<StillProfile> one = StillProfiles(*session_, true);
  const std::string dir = TempPath("");
  const std::string args = WriteRecording(one, "fanuc-xyzwpr", "csv-xz", dir);
  for (const char* wrong : {"kuka-xyzabc", "staubli-rxryrz", "euler-xyz-moving", "euler-zyz-moving"}) {
    std::string swapped = args;
    swapped.replace(swapped.find("fanuc-xyzwpr"), 12, wrong);
    const std::string imported = dir + wrong + ".txt";
    ASSERT_EQ(Tool("import " + swapped + " --out " + imported).exit_code, 0) << wrong;
    const Solved s = Calibrate(imported);
    EXPECT_EQ(s.exit_code, 3) << wrong << ": " << s.out;
  }
}

// Poses of a tool frame (the robot's TCP set to a tool) with --tool-pose
// give the flange's calibration.
TEST_F(ToolImport, ToolFrameIsRemoved) {
  const std::vector<StillProfile> one = StillProfiles(*session_, true);
  planecal::Transform<double> tool;
  tool.rotation = Eigen::AngleAxis<double>(0.3, Vec3<double>(1, 2, 3).normalized()).toRotationMatrix();
  tool.translation = Vec3<double>(12.0, -40.0, 250.0);
  const std::string dir = TempPath("");
  std::string tool_fields = VendorLine("kuka-xyzabc", tool);
  tool_fields.pop_back();  // the newline
  const std::string args = WriteRecording(one, "kuka-xyzabc", "csv-xz", dir, &tool);
  const std::string with = dir + "with.txt", without = dir + "without.txt";
  ASSERT_EQ(Tool("import " + args + " --tool-pose \"" + tool_fields + "\" --out " + with).exit_code, 0);
  ASSERT_EQ(Tool("import " + args + " --out " + without).exit_code, 0);
  const Solved a = Calibrate(with);
  ASSERT_EQ(a.exit_code, 0) << a.out;
  EXPECT_LT(planecal::RotationAngle<double>(a.rotation, truth_->rotation) * 57.2958, 0.02);
  EXPECT_LT((a.translation - truth_->translation).norm(), 0.1);
  // Without the tool transform the poses are the tool's: not the flange's result.
  const Solved b = Calibrate(without);
  EXPECT_TRUE(b.exit_code != 0 || (b.translation - truth_->translation).norm() > 10.0) << b.out;
}

TEST_F(ToolImport, ErrorsNameTheFileAndLine) {
  const std::string dir = TempPath("");
  const std::string poses = dir + "poses.txt", profile = dir + "p.csv";
  Write(poses, "500 0 300 180 0 0\n510 0 300 180 0 0\n");
  Write(profile, "0 150\n1 150\n");
  const std::string base = "import --pose-format fanuc-xyzwpr --out " + dir + "s.txt --poses " + poses;
  ToolRun r = Tool(base + " --profiles " + profile, true);  // 2 poses, 1 profile
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.out.find(poses + ": 2 poses for 1 profiles"), std::string::npos) << r.out;
  EXPECT_EQ(Tool(base + " --profiles " + profile + " " + profile).exit_code, 0);
  Write(dir + "q.csv", "0 150\n1 15O\n");
  r = Tool(base + " --profiles " + profile + " " + dir + "q.csv", true);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.out.find(dir + "q.csv:2:"), std::string::npos) << r.out;
  Write(poses, "500 0 300 180 0 0\n510 0 300 190 0 0\n");
  r = Tool(base + " --profiles " + profile + " " + profile, true);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.out.find(poses + ":2:"), std::string::npos) << r.out;
  EXPECT_EQ(Tool("import --pose-format fanuc --poses " + poses + " --profiles " + profile).exit_code, 2);
  EXPECT_EQ(Tool(base + " --profiles " + profile + " --station 1 --station 2").exit_code, 2);
  EXPECT_EQ(Tool(base + " --profiles " + profile + " --profile-format csv-xyz").exit_code, 2);
  EXPECT_EQ(Tool(base + " --profiles " + dir + "missing.csv").exit_code, 2);
}

// The report renders with a real SVG renderer, and every number it draws is
// the JSON's: the calibration's sigma and weakest directions, verify's
// flatness, calibrate's rejection counts, each capture's residual and weight.
TEST_F(ToolImport, ReportRendersTheJsonNumbers) {
  const std::string result = TempPath("result.json"), svg = TempPath("report.svg"), html = TempPath("report.html");
  const ToolRun cal = Tool("calibrate --json " + *session_);
  ASSERT_EQ(cal.exit_code, 0);
  Write(result, cal.out);
  const json c = json::parse(cal.out);
  const ToolRun rep = Tool("report --calibration " + result + " " + *session_ + " --out " + svg);
  ASSERT_EQ(rep.exit_code, 0) << rep.out;
  const json r = json::parse(rep.out);
  const std::string png = TempPath("report.png");
  ASSERT_EQ(std::system(("rsvg-convert -o " + png + " " + svg).c_str()), 0) << "rsvg-convert (librsvg2-bin) failed";
  std::ifstream png_in(png, std::ios::binary | std::ios::ate);
  EXPECT_GT(static_cast<long>(png_in.tellg()), 20000);
  // The drawn numbers: <text class="num" id="ID" ...>VALUE</text>.
  std::ifstream in(svg);
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::map<std::string, double> drawn;
  for (std::size_t at = text.find("class=\"num\""); at != std::string::npos; at = text.find("class=\"num\"", at + 1)) {
    const std::size_t id = text.find("id=\"", at) + 4;
    const std::string name = text.substr(id, text.find('"', id) - id);
    const std::size_t open = text.find('>', at) + 1;
    drawn[name] = std::stod(text.substr(open, text.find('<', open) - open));
  }
  const json& numbers = r.at("numbers");
  ASSERT_EQ(drawn.size(), numbers.size());
  auto near = [](double shown, double value) { return std::abs(shown - value) <= 5e-4 * std::abs(value) + 1e-12; };
  for (const auto& [name, value] : drawn) {
    ASSERT_TRUE(numbers.contains(name)) << name;
    EXPECT_TRUE(near(value, numbers.at(name).get<double>())) << name << ": " << value;
  }
  const char* axes = "xyz";
  for (int i = 0; i < 3; ++i) {
    EXPECT_TRUE(near(drawn.at(std::string("std-rotation-deg-") + axes[i]), c["std"]["rotation_deg"][i]));
    EXPECT_TRUE(near(drawn.at(std::string("std-translation-mm-") + axes[i]), c["std"]["translation_mm"][i]));
    EXPECT_TRUE(near(drawn.at(std::string("translation-mm-") + axes[i]), c["hand_eye"]["translation_mm"][i]));
    EXPECT_TRUE(near(drawn.at(std::string("weakest-rotation-axis-") + axes[i]),
                     c["weakest"]["rotation"]["axis_flange"][i]));
  }
  EXPECT_TRUE(near(drawn.at("weakest-translation-std"), c["weakest"]["translation"]["std_mm"]));
  EXPECT_EQ(drawn.at("profiles-used"), c["profiles"]["used"].get<double>());
  for (const auto& item : c["profiles"]["rejected_by"].items()) {
    EXPECT_EQ(drawn.at("rejected-" + item.key()), item.value().get<double>()) << item.key();
  }
  // Flatness as verify reports it.
  const json v = json::parse(Tool("verify --calibration " + result + " " + *session_).out);
  for (const json& s : v.at("stations")) {
    const std::string id = std::to_string(s.at("id").get<int>());
    EXPECT_TRUE(near(drawn.at("station-" + id + "-plane-rms-mm"), s.at("plane_rms_mm")));
    EXPECT_TRUE(near(drawn.at("station-" + id + "-plane-max-mm"), s.at("plane_max_mm")));
    EXPECT_EQ(drawn.at("station-" + id + "-points"), s.at("points").get<double>());
  }
  // Each capture's residual, about the result's residual RMS, and its weight.
  ASSERT_EQ(r.at("captures").size(), 77u);
  double sum = 0.0;
  for (const json& k : r.at("captures")) {
    sum += k.at("residual_rms_mm").get<double>();
    EXPECT_GT(k.at("weight").get<double>(), 0.0);
  }
  EXPECT_NEAR(sum / 77.0, c.at("residual_rms_mm").get<double>(), 0.003);
  // The HTML form holds the same SVG inline.
  ASSERT_EQ(Tool("report --calibration " + result + " " + *session_ + " --out " + html).exit_code, 0);
  std::ifstream hin(html);
  const std::string page((std::istreambuf_iterator<char>(hin)), std::istreambuf_iterator<char>());
  EXPECT_EQ(page.rfind("<!DOCTYPE html>", 0), 0u);
  EXPECT_NE(page.find("<svg"), std::string::npos);
  EXPECT_EQ(Tool("report --calibration " + result + " " + *session_ + " --out " + TempPath("r.png")).exit_code, 2);
}

// A capture the robust weights set aside is drawn with its weight.
TEST_F(ToolImport, ReportShowsADownWeightedCapture) {
  // Capture 20's profiles moved 3 mm along the range axis (another surface).
  const std::vector<StillProfile> one = StillProfiles(*session_, true);
  std::vector<StillProfile> shifted = one;
  for (std::size_t i = 1; i < shifted[20].points.size(); i += 2) {
    if (shifted[20].points[i] != "nan") shifted[20].points[i] = std::to_string(std::stod(shifted[20].points[i]) + 3.0);
  }
  const std::string dir = TempPath("");
  const std::string args = WriteRecording(shifted, "abb-quaternion", "csv-rows", dir);
  const std::string session = dir + "s.txt", result = dir + "r.json", svg = dir + "r.svg";
  ASSERT_EQ(Tool("import " + args + " --out " + session).exit_code, 0);
  const ToolRun cal = Tool("calibrate --json " + session);
  Write(result, cal.out);
  ASSERT_EQ(cal.exit_code, 0) << "one capture 3 mm off is down-weighted, not fatal: " << cal.out;
  const ToolRun rep = Tool("report --calibration " + result + " " + session + " --out " + svg);
  ASSERT_EQ(rep.exit_code, 0) << rep.out;
  const json r = json::parse(rep.out);
  EXPECT_LT(r.at("captures").at(20).at("weight").get<double>(), 0.5);
  EXPECT_TRUE(r.at("numbers").contains("weight-20"));
}

// gzip and zstd sessions (written by simulate and import, chosen by the
// name) read as the plain text does: the same JSON to the last digit; a
// cut or corrupt stream is bad input, not a crash.
TEST(Tool, CompressedSessionsReadAsPlainText) {
  const std::string plain = TempPath("s.txt"), gz = TempPath("s.txt.gz"), zst = TempPath("s.txt.zst");
  for (const std::string& f : {plain, gz, zst}) {
    ASSERT_EQ(Tool("simulate --scenario fixed-plate --seed 3 --out " + f).exit_code, 0) << f;
  }
  std::ifstream p(plain, std::ios::binary | std::ios::ate), g(gz, std::ios::binary | std::ios::ate),
      z(zst, std::ios::binary | std::ios::ate);
  EXPECT_LT(static_cast<long>(g.tellg()) * 2, static_cast<long>(p.tellg())) << "gzip compresses";
  EXPECT_LT(static_cast<long>(z.tellg()) * 2, static_cast<long>(p.tellg())) << "zstd compresses";
  const ToolRun a = Tool("calibrate --json " + plain), b = Tool("calibrate --json " + gz), c = Tool("calibrate --json " + zst);
  ASSERT_EQ(a.exit_code, 0) << a.out;
  EXPECT_EQ(a.out, b.out);
  EXPECT_EQ(a.out, c.out);
  // Cut streams: half of each compressed file.
  for (const std::string& f : {gz, zst}) {
    std::ifstream in(f, std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    const std::string cut = f + ".cut";
    Write(cut, bytes.substr(0, bytes.size() / 2));
    const ToolRun r = Tool("calibrate --json " + cut);
    EXPECT_EQ(r.exit_code, 2) << f << ": " << r.out;
    EXPECT_EQ(json::parse(r.out).at("code"), "bad_input");
    std::string corrupt = bytes;
    for (std::size_t i = 64; i < corrupt.size(); i += 97) corrupt[i] = static_cast<char>(corrupt[i] ^ 0x5a);
    Write(cut, corrupt);
    const ToolRun k = Tool("calibrate --json " + cut);
    EXPECT_TRUE(k.exit_code == 2 || k.exit_code == 3) << f << ": " << k.out;
  }
  // verify and report read them too.
  const std::string result = TempPath("r.json");
  Write(result, a.out);
  EXPECT_EQ(Tool("verify --calibration " + result + " " + plain).out, Tool("verify --calibration " + result + " " + zst).out);
  EXPECT_EQ(Tool("report --calibration " + result + " " + gz + " --out " + TempPath("r.svg")).exit_code, 0);
}

// The tool's own peak resident memory (wait4 on the tool itself, not a shell).
long ToolPeakKb(const std::vector<std::string>& args) {
  std::vector<char*> argv;
  std::string tool = PLANECAL_TOOL;
  argv.push_back(tool.data());
  std::vector<std::string> copy = args;
  for (std::string& a : copy) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 1, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_addopen(&actions, 2, "/dev/null", O_WRONLY, 0);
  pid_t pid = 0;
  const int spawned = posix_spawn(&pid, tool.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (spawned != 0) return -1;
  int status = 0;
  struct rusage usage {};
  if (wait4(pid, &status, 0, &usage) != pid || !WIFEXITED(status) || WEXITSTATUS(status) != 0) return -1;
  return usage.ru_maxrss;
}

// The streaming reader's memory does not grow with the file: a session
// eight times longer (more profiles at the same poses) peaks within 2 MB
// of the short one, and below 64 MB (without the sanitizers' shadow).
// scripts/session_bench.py measures up to 2 GB.
TEST(Tool, MemoryDoesNotGrowWithTheSession) {
  const std::string small = TempPath("small.txt"), large = TempPath("large.txt");
  ASSERT_EQ(Tool("simulate --scenario seed --profiles-per-capture 5 --out " + small).exit_code, 0);
  ASSERT_EQ(Tool("simulate --scenario seed --profiles-per-capture 40 --out " + large).exit_code, 0);
  const long a = ToolPeakKb({"calibrate", "--json", small});
  const long b = ToolPeakKb({"calibrate", "--json", large});
  ASSERT_GT(a, 0);
  ASSERT_GT(b, 0);
  std::ifstream f(large, std::ios::binary | std::ios::ate);
  EXPECT_GT(static_cast<long>(f.tellg()), 30000000L);
  EXPECT_LT(b, a + 2048) << "peak " << a << " kB for the short session, " << b << " kB for the long one";
#if !defined(__SANITIZE_ADDRESS__)
  EXPECT_LT(b, 64 * 1024);
#endif
  // verify reads the session twice and keeps 56 bytes a profile.
  const std::string result = TempPath("r.json");
  Write(result, Tool("calibrate --json " + large).out);
  const long v = ToolPeakKb({"verify", "--calibration", result, large});
  ASSERT_GT(v, 0);
  EXPECT_LT(v, a + 2048);
}

// ---------------------------------------------------------------------------
// verify --spheres (docs/validation.md).

struct TruthBall {
  int station = 0;
  int ball = 0;
  Vec3<double> centre;
};
std::vector<TruthBall> ReadBalls(const std::string& path) {
  std::vector<TruthBall> balls;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream s(line);
    std::string hash, truth, sphere, st, ball, centre;
    s >> hash >> truth >> sphere;
    if (truth != "truth" || sphere != "sphere") continue;
    TruthBall b;
    s >> st >> b.station >> ball >> b.ball >> centre >> b.centre.x() >> b.centre.y() >> b.centre.z();
    balls.push_back(b);
  }
  return balls;
}

// The true distances between different balls and 'same' lines for revisits.
std::string DistancesFile(const std::vector<TruthBall>& balls) {
  std::ostringstream f;
  f << "# station_a station_b true_mm\n";
  std::map<int, std::vector<int>> visits;
  for (const TruthBall& b : balls) visits[b.ball].push_back(b.station);
  std::map<int, int> first;  // each ball's first station
  for (const auto& [ball, st] : visits) first[ball] = st.front();
  for (auto a = first.begin(); a != first.end(); ++a) {
    for (auto b = std::next(a); b != first.end(); ++b) {
      f << a->second << " " << b->second << " " << std::setprecision(10) << (balls[a->second].centre - balls[b->second].centre).norm() << "\n";
    }
  }
  for (const auto& [ball, st] : visits) {
    if (st.size() < 2) continue;
    f << "same";
    for (int s : st) f << " " << s;
    f << "\n";
  }
  return f.str();
}

// A simulated ball session with its true distances file written beside it.
struct BallSession {
  std::string session, distances;
  std::vector<TruthBall> balls;  // empty when the simulation failed
};
BallSession SimulateBalls(const std::string& scenario, int seed) {
  BallSession b;
  b.session = TempPath(scenario + ".txt");
  b.distances = TempPath(scenario + ".dist");
  if (Tool("simulate --scenario " + scenario + " --seed " + std::to_string(seed) + " --out " + b.session).exit_code !=
      0) {
    return b;
  }
  b.balls = ReadBalls(b.session);
  Write(b.distances, DistancesFile(b.balls));
  return b;
}
ToolRun VerifyBalls(const BallSession& b, const std::string& calibration, const std::string& radius_mm) {
  return Tool("verify --calibration " + calibration + " --spheres " + radius_mm + " --distances " + b.distances + " " +
              b.session);
}

class ToolSpheres : public ::testing::Test {
 protected:
  // A plate calibration of the seed scenario (the same hand-eye as the
  // sphere scenes), written once a process.
  static void SetUpTestSuite() {
    const std::string dir = ::testing::TempDir() + "planecal_spheres_" + std::to_string(getpid()) + "_";
    result_ = new std::string(dir + "result.json");
    plates_ = new std::string(dir + "plates.txt");
    const std::string& session = *plates_;
    ASSERT_EQ(Tool("simulate --scenario seed-noisy-robot --seed 4 --out " + session).exit_code, 0);
    const ToolRun cal = Tool("calibrate --json " + session);
    ASSERT_EQ(cal.exit_code, 0) << cal.out;
    Write(*result_, cal.out);
  }
  static void TearDownTestSuite() {
    delete result_;
    delete plates_;
  }
  static std::string* result_;
  static std::string* plates_;
};
std::string* ToolSpheres::result_ = nullptr;
std::string* ToolSpheres::plates_ = nullptr;

TEST_F(ToolSpheres, BallBarDistancesWithinTheirSigma) {
  const BallSession bar = SimulateBalls("ball-bar", 9);
  const std::vector<TruthBall>& balls = bar.balls;
  ASSERT_EQ(balls.size(), 5u);
  const ToolRun run = VerifyBalls(bar, *result_, "12.7");
  ASSERT_EQ(run.exit_code, 0) << run.out;
  const json v = json::parse(run.out);
  ASSERT_EQ(v.at("stations").size(), 5u);
  for (const json& s : v.at("stations")) {
    EXPECT_NEAR(s.at("radius_mm").get<double>(), 12.7, 0.05) << s.dump();
    EXPECT_LT(s.at("rms_mm").get<double>(), 0.05);
    const Vec3<double> c = VectorOf(s.at("center_mm"));
    EXPECT_LT((c - balls[s.at("id").get<int>()].centre).norm(), 0.5) << s.dump();
  }
  ASSERT_EQ(v.at("distances").size(), 10u);
  for (const json& d : v.at("distances")) {
    const double sd = d.at("std_mm").get<double>();
    EXPECT_GT(sd, 0.0);
    EXPECT_LT(std::abs(d.at("error_mm").get<double>()), 5.0 * sd + 1e-4) << d.dump();
  }
  EXPECT_TRUE(v.contains("distance_rms_error_mm"));
  EXPECT_FALSE(v.contains("std_note"));
}

TEST_F(ToolSpheres, SeedExperimentRepeatabilityAndDistances) {
  const BallSession fixture = SimulateBalls("seed-validation", 2);
  ASSERT_EQ(fixture.balls.size(), 14u);
  const ToolRun run = VerifyBalls(fixture, *result_, "6.35");
  ASSERT_EQ(run.exit_code, 0) << run.out;
  const json v = json::parse(run.out);
  ASSERT_EQ(v.at("repeatability").size(), 1u);
  const json& rep = v.at("repeatability").at(0);
  EXPECT_EQ(rep.at("stations").size(), 11u);
  for (int i = 0; i < 3; ++i) {
    EXPECT_GT(rep.at("three_sigma_mm").at(i).get<double>(), 0.0);
    EXPECT_LT(rep.at("three_sigma_mm").at(i).get<double>(), 0.2);
  }
  int with_truth = 0;
  for (const json& d : v.at("distances")) with_truth += d.contains("true_mm") && d.at("true_mm").get<double>() > 0.0;
  EXPECT_EQ(with_truth, 6);
  EXPECT_LT(v.at("distance_rms_error_mm").get<double>(), 0.1);
}

// A calibration 1 mm off in translation, along each flange axis: the balls
// show it, a distance or a radius beyond 3 sigma.
TEST_F(ToolSpheres, OneMillimetreOffIsDetected) {
  const std::string off = TempPath("off.json");
  const BallSession bar = SimulateBalls("ball-bar", 9);
  ASSERT_EQ(bar.balls.size(), 5u);
  std::ifstream in(*result_);
  json r = json::parse(in);
  for (int axis = 0; axis < 3; ++axis) {
    json moved = r;
    moved["hand_eye"]["translation_mm"][axis] = moved["hand_eye"]["translation_mm"][axis].get<double>() + 1.0;
    Write(off, moved.dump());
    const ToolRun run = VerifyBalls(bar, off, "12.7");
    ASSERT_EQ(run.exit_code, 0) << run.out;
    const json v = json::parse(run.out);
    double worst = 0.0;
    for (const json& d : v.at("distances")) {
      worst = std::max(worst, std::abs(d.at("error_mm").get<double>()) / d.at("std_mm").get<double>());
    }
    for (const json& s : v.at("stations")) {
      worst = std::max(worst, std::abs(s.at("radius_error_mm").get<double>()) / s.at("radius_std_mm").get<double>());
    }
    EXPECT_GT(worst, 3.0) << "translation axis " << axis;
  }
}

// ---------------------------------------------------------------------------
// plan (docs/planning.md).

json SeedHandEyeJson() {
  return {{"quaternion_wxyz", {0.404300188066, 0.618348600353, -0.452159903547, -0.499737719204}},
          {"translation_mm", {34.913, 0.147, 199.985}}};
}

// Three 150 mm plates tilted 0, 15 and 30 degrees, a workspace box.
json ThreePlateCell() {
  json plates = json::array();
  const double tilts[3] = {0.0, 15.0, 30.0};
  for (int k = 0; k < 3; ++k) {
    const double t = tilts[k] * 3.14159265358979 / 180.0;
    const Vec3<double> n(std::sin(t), 0.0, std::cos(t));
    const Vec3<double> c(500.0, -200.0 + 200.0 * k, 0.0);
    plates.push_back({{"id", k}, {"normal", {n.x(), n.y(), n.z()}}, {"offset_mm", -n.dot(c)},
                      {"center_mm", {c.x(), c.y(), c.z()}}, {"size_mm", {150, 150}}});
  }
  return {{"plates", plates},
          {"sensor", {{"standoff_mm", 150}, {"range_mm", {100, 200}}, {"line_length_mm", 50}, {"points", 800},
                      {"noise_z_mm", 0.02}, {"noise_x_mm", 0.005}}},
          {"hand_eye_nominal", SeedHandEyeJson()},
          {"robot", {{"workspace_mm", {{200, -700, -100}, {900, 700, 900}}}}},
          {"max_tilt_deg", 30}};
}

// Each planned pose keeps the whole line on its plate and in range, with
// the flange in the workspace (checked here from the cell, not the tool).
void ExpectPosesFitTheCell(const json& cell, const json& plan) {
  const json he = cell["hand_eye_nominal"];
  planecal::Transform<double> f_T_s;
  f_T_s.rotation = planecal::Quat<double>(he["quaternion_wxyz"][0], he["quaternion_wxyz"][1], he["quaternion_wxyz"][2],
                                          he["quaternion_wxyz"][3]).normalized().toRotationMatrix();
  f_T_s.translation = VectorOf(he["translation_mm"]);
  for (const json& p : plan.at("poses")) {
    planecal::Transform<double> f;
    const json& q = p.at("quaternion_wxyz");
    f.rotation = planecal::Quat<double>(q[0], q[1], q[2], q[3]).toRotationMatrix();
    f.translation = VectorOf(p.at("translation_mm"));
    const planecal::Transform<double> s = f * f_T_s;
    const json* plate = nullptr;
    for (const json& pl : cell["plates"]) {
      if (pl["id"] == p.at("station")) plate = &pl;
    }
    ASSERT_NE(plate, nullptr);
    const Vec3<double> n = VectorOf((*plate)["normal"]).normalized();
    const Vec3<double> c = VectorOf((*plate)["center_mm"]);
    for (const double x : {-25.0, 25.0}) {
      // The ray at x along the sensor's z meets the plate at range z.
      const Vec3<double> o = s.translation + x * s.rotation.col(0);
      const double z = n.dot(c - o) / n.dot(s.rotation.col(2));
      EXPECT_GT(z, 100.0);
      EXPECT_LT(z, 200.0);
      const Vec3<double> hit = o + z * s.rotation.col(2);
      EXPECT_LT((hit - c).cwiseAbs().maxCoeff(), 75.0 * 1.001 + 1e-9) << "off the plate";
    }
    EXPECT_GT(n.dot(f.translation - c), 0.0) << "the flange on the sensor's side";
    const json& box = cell["robot"]["workspace_mm"];
    for (int i = 0; i < 3; ++i) {
      EXPECT_GE(f.translation(i), box[0][i].get<double>());
      EXPECT_LE(f.translation(i), box[1][i].get<double>());
    }
  }
}

TEST(ToolPlan, PosesFitTheCellAndPredictSigma) {
  const json cell = ThreePlateCell();
  const std::string cell_path = TempPath("cell.json"), out = TempPath("plan.json"), svg = TempPath("plan.svg");
  Write(cell_path, cell.dump());
  const ToolRun run = Tool("plan --cell " + cell_path + " --poses 16 --out " + out + " --svg " + svg);
  ASSERT_EQ(run.exit_code, 0) << run.out;
  const json plan = json::parse(run.out);
  std::ifstream in(out);
  EXPECT_EQ(json::parse(in), plan) << "PLAN.json holds what was printed";
  ASSERT_EQ(plan.at("poses").size(), 16u);
  ExpectPosesFitTheCell(cell, plan);
  std::set<int> stations;
  for (const json& p : plan.at("poses")) stations.insert(p.at("station").get<int>());
  EXPECT_EQ(stations.size(), 3u) << "every plate is used";
  for (int i = 0; i < 3; ++i) {
    EXPECT_GT(plan["predicted_std"]["rotation_deg"][i].get<double>(), 0.0);
    EXPECT_LT(plan["predicted_std"]["rotation_deg"][i].get<double>(), 0.1);
    EXPECT_GT(plan["predicted_std"]["translation_mm"][i].get<double>(), 0.0);
    EXPECT_LT(plan["predicted_std"]["translation_mm"][i].get<double>(), 0.5);
  }
  EXPECT_EQ(std::system(("rsvg-convert -o " + TempPath("plan.png") + " " + svg).c_str()), 0);
}

TEST(ToolPlan, TargetsAreMetOrRefused) {
  const json cell = ThreePlateCell();
  const std::string cell_path = TempPath("cell.json"), out = TempPath("plan.json");
  Write(cell_path, cell.dump());
  const ToolRun run = Tool("plan --cell " + cell_path + " --target-std-deg 0.01 --target-std-mm 0.02 --out " + out);
  ASSERT_EQ(run.exit_code, 0) << run.out;
  const json plan = json::parse(run.out);
  EXPECT_LE(plan["weakest"]["rotation"]["std_deg"].get<double>(), 0.01);
  EXPECT_LE(plan["weakest"]["translation"]["std_mm"].get<double>(), 0.02);
  ExpectPosesFitTheCell(cell, plan);
  const ToolRun tight = Tool("plan --cell " + cell_path + " --poses 20 --target-std-mm 0.0001 --out " + out);
  EXPECT_EQ(tight.exit_code, 3) << tight.out;
  EXPECT_EQ(json::parse(tight.out).at("code"), "weak_geometry");
}

TEST(ToolPlan, BadCellsNameTheField) {
  const std::string cell_path = TempPath("cell.json"), out = TempPath("plan.json");
  json cell = ThreePlateCell();
  cell.erase("sensor");
  Write(cell_path, cell.dump());
  ToolRun r = Tool("plan --cell " + cell_path + " --out " + out);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(json::parse(r.out).at("message").get<std::string>().find("sensor"), std::string::npos) << r.out;
  cell = ThreePlateCell();
  cell["plates"][1]["size_mm"] = {10, 10};  // smaller than the line: no candidates there
  cell["plates"][0]["normal"] = {0, 0, 0};
  Write(cell_path, cell.dump());
  r = Tool("plan --cell " + cell_path + " --out " + out);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(json::parse(r.out).at("message").get<std::string>().find("normal"), std::string::npos) << r.out;
  Write(cell_path, "{not json");
  EXPECT_EQ(Tool("plan --cell " + cell_path + " --out " + out).exit_code, 2);
  // Plates smaller than the line: no pose keeps it on a plate.
  cell = ThreePlateCell();
  for (json& p : cell["plates"]) p["size_mm"] = {30, 30};
  Write(cell_path, cell.dump());
  r = Tool("plan --cell " + cell_path + " --out " + out);
  EXPECT_EQ(r.exit_code, 3) << r.out;
}

// A DH table with joint limits: every pose comes with its joints, and the
// forward kinematics of the joints is the pose.
TEST(ToolPlan, DhCellsGiveJoints) {
  const planecal::Span<const planecal::DhJoint<double>> dh = planecal::sim::SimArmDh();
  // A comfortable arm configuration, and plates where its sensor looks.
  const double q0[6] = {0.1, -0.4, 0.6, 0.2, 0.5, -0.3};
  const planecal::Result<planecal::Transform<double>> f0 =
      planecal::ForwardKinematics<double>(dh, planecal::Span<const double>(q0, 6));
  ASSERT_TRUE(f0.ok());
  json cell = ThreePlateCell();
  planecal::Transform<double> he;
  he.rotation = planecal::Quat<double>(0.404300188066, 0.618348600353, -0.452159903547, -0.499737719204)
                    .normalized().toRotationMatrix();
  he.translation = Vec3<double>(34.913, 0.147, 199.985);
  const planecal::Transform<double> s0 = *f0 * he;
  json plates = json::array();
  for (int k = 0; k < 2; ++k) {
    const Vec3<double> n = -(s0.rotation.col(2) + 0.3 * k * s0.rotation.col(0)).normalized();
    const Vec3<double> c = s0.translation + 150.0 * s0.rotation.col(2) + 60.0 * k * s0.rotation.col(1);
    plates.push_back({{"id", k}, {"normal", {n.x(), n.y(), n.z()}}, {"offset_mm", -n.dot(c)},
                      {"center_mm", {c.x(), c.y(), c.z()}}, {"size_mm", {120, 120}}});
  }
  cell["plates"] = plates;
  json rows = json::array(), limits = json::array();
  for (const planecal::DhJoint<double>& j : dh) {
    rows.push_back({j.a, j.alpha, j.d, j.theta_offset});
    limits.push_back({-3.0, 3.0});
  }
  cell["robot"] = {{"dh", rows}, {"joint_limits_rad", limits}};
  const std::string cell_path = TempPath("cell.json"), out = TempPath("plan.json");
  Write(cell_path, cell.dump());
  const ToolRun run = Tool("plan --cell " + cell_path + " --poses 12 --out " + out);
  ASSERT_EQ(run.exit_code, 0) << run.out;
  const json plan = json::parse(run.out);
  ASSERT_EQ(plan.at("poses").size(), 12u);
  for (const json& p : plan.at("poses")) {
    ASSERT_TRUE(p.contains("joints_rad"));
    std::vector<double> q = p.at("joints_rad").get<std::vector<double>>();
    ASSERT_EQ(q.size(), 6u);
    for (const double v : q) {
      EXPECT_GE(v, -3.0);
      EXPECT_LE(v, 3.0);
    }
    const planecal::Result<planecal::Transform<double>> f =
        planecal::ForwardKinematics<double>(dh, planecal::Span<const double>(q.data(), q.size()));
    ASSERT_TRUE(f.ok());
    EXPECT_LT((f->translation - VectorOf(p.at("translation_mm"))).norm(), 1e-3);
  }
}

}  // namespace

namespace {

// `# truth time_offset_us <tau>`, as simulate --scenario sweeps writes it.
double TruthTimeOffset(const std::string& path) {
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream s(line);
    std::string hash, truth, what;
    double tau = 0;
    if (s >> hash >> truth >> what >> tau && truth == "truth" && what == "time_offset_us") return tau;
  }
  return NAN;
}

// calibrate --sweeps on the sweep scenario: the offset within 20 us of the
// truth (the goal's band; the engine's is about 1 us) with its sigma, the
// hand eye near the truth, the ramps counted as accelerating; without the
// flag every moving profile is rejected and nothing calibrates.
TEST(ToolSweeps, CalibrateSweepsEstimatesTheTimeOffset) {
  const std::string session = TempPath("sweeps.txt");
  ASSERT_EQ(Tool("simulate --scenario sweeps --seed 3 --points 120 --time-offset-us 6500 --speed-mm-s 80 "
                 "--pose-rate-hz 500 --out " + session)
                .exit_code,
            0);
  EXPECT_EQ(TruthTimeOffset(session), 6500.0);
  const ToolRun cal = Tool("calibrate --json --sweeps " + session);
  ASSERT_EQ(cal.exit_code, 0) << cal.out;
  const json j = json::parse(cal.out);
  EXPECT_EQ(j.at("sweeps"), 36);
  EXPECT_NEAR(j.at("time_offset_us").get<double>(), 6500.0, 20.0);
  const double tau_std = j.at("std").at("time_offset_us").get<double>();
  EXPECT_GT(tau_std, 0.0);
  EXPECT_LT(std::abs(j.at("time_offset_us").get<double>() - 6500.0), 5.0 * tau_std + 1.0);
  const Truth truth = ReadTruth(session);
  EXPECT_LT(planecal::RotationAngle<double>(RotationOf(j.at("hand_eye").at("rotation")), truth.rotation) * 57.29578, 0.01);
  EXPECT_LT((VectorOf(j.at("hand_eye").at("translation_mm")) - truth.translation).norm(), 0.02);
  EXPECT_GT(j.at("profiles").at("rejected_by").at("accelerating").get<int>(), 0);
  EXPECT_LT(j.at("residual_rms_mm").get<double>(), 0.05);

  // Without the flag the contract's motion rule: the moving profiles are
  // rejected; what calibrates is the ramps' slowest few profiles, far less
  // precise.
  const ToolRun still = Tool("calibrate --json " + session);
  const json s = json::parse(still.out);
  if (still.exit_code == 0) {
    EXPECT_GT(s.at("profiles").at("rejected_by").at("moving").get<double>(),
              0.9 * (s.at("profiles").at("used").get<double>() + s.at("profiles").at("rejected").get<double>()));
    EXPECT_EQ(s.count("time_offset_us"), 0u);
    EXPECT_GT(VectorOf(s.at("std").at("translation_mm")).norm(),
              10.0 * VectorOf(j.at("std").at("translation_mm")).norm());
  } else {
    EXPECT_EQ(still.exit_code, 3);
  }
}

// Sweeps all moving away from their plates: weak_geometry, and the message
// says what to sweep.
TEST(ToolSweeps, OneWaySweepsAreWeakGeometry) {
  const std::string session = TempPath("oneway.txt");
  ASSERT_EQ(Tool("simulate --scenario sweeps-one-way --seed 4 --points 80 --out " + session).exit_code, 0);
  const ToolRun cal = Tool("calibrate --json --sweeps " + session);
  EXPECT_EQ(cal.exit_code, 3);
  const json j = json::parse(cal.out);
  EXPECT_EQ(j.at("code"), "weak_geometry");
  EXPECT_NE(j.at("message").get<std::string>().find("time offset"), std::string::npos);
  EXPECT_NE(j.at("message").get<std::string>().find("opposite directions"), std::string::npos);
}

TEST(ToolSweeps, BadSweepOptionsExitTwo) {
  EXPECT_EQ(Tool("simulate --scenario sweeps --speed-mm-s 0 --out -").exit_code, 2);
  EXPECT_EQ(Tool("simulate --scenario sweeps --pose-rate-hz 1 --out -").exit_code, 2);
}

}  // namespace

namespace {

// simulate --plan records the plan in its cell (the nominal hand eye as the
// truth); calibrating 8 recordings: their reported std over the plan's
// predicted_std, averaged over recordings and the 6 axes, in [0.88, 1.15]
// (measured 1.017: a prediction 15 % too large or too small fails), and
// their errors over the predicted sigma, pooled, RMS in [0.7, 1.35] (48
// draws: a gross check; EnginePlan.* holds the errors to 15 % over 200).
TEST(ToolPlan, SimulatedPlanMeetsItsPrediction) {
  const json cell = ThreePlateCell();
  const std::string cell_path = TempPath("cell.json"), plan_path = TempPath("plan.json");
  Write(cell_path, cell.dump());
  const ToolRun run = Tool("plan --cell " + cell_path + " --poses 24 --out " + plan_path);
  ASSERT_EQ(run.exit_code, 0) << run.out;
  const json plan = json::parse(run.out);
  ASSERT_TRUE(plan.contains("cell"));
  double z2 = 0, ratio = 0;
  int n = 0;
  for (int seed = 1; seed <= 8; ++seed) {
    const std::string session = TempPath("rec" + std::to_string(seed) + ".txt");
    ASSERT_EQ(Tool("simulate --plan " + plan_path + " --seed " + std::to_string(seed) + " --out " + session).exit_code,
              0);
    const ToolRun cal = Tool("calibrate --json " + session);
    ASSERT_EQ(cal.exit_code, 0) << cal.out;
    const json j = json::parse(cal.out);
    const Truth truth = ReadTruth(session);
    const Mat3<double> r = RotationOf(j.at("hand_eye").at("rotation"));
    Eigen::AngleAxisd aa(truth.rotation.transpose() * r);
    const Vec3<double> rot_err = truth.rotation * (aa.angle() * aa.axis()) * 57.29577951308232;  // flange axes, deg
    const Vec3<double> t_err = VectorOf(j.at("hand_eye").at("translation_mm")) - truth.translation;
    for (int a = 0; a < 3; ++a) {
      const double pr = plan["predicted_std"]["rotation_deg"][a].get<double>();
      const double pt = plan["predicted_std"]["translation_mm"][a].get<double>();
      ratio += j["std"]["rotation_deg"][a].get<double>() / pr + j["std"]["translation_mm"][a].get<double>() / pt;
      z2 += rot_err(a) * rot_err(a) / (pr * pr) + t_err(a) * t_err(a) / (pt * pt);
      n += 2;
    }
  }
  const double z = std::sqrt(z2 / n);
  ratio /= n;
  std::printf("reported over predicted sigma %.3f, error over predicted sigma %.3f\n", ratio, z);
  // The solve scales its sigma by its own goodness of fit where that
  // exceeds 1 (about 0.2 spread at this redundancy): a mean ratio a little
  // above 1.
  EXPECT_GT(ratio, 0.88);
  EXPECT_LT(ratio, 1.15);
  EXPECT_GT(z, 0.7);
  EXPECT_LT(z, 1.35);
}

TEST(ToolPlan, SimulatePlanRefusesBadPlans) {
  const std::string bad = TempPath("bad.json");
  Write(bad, "{\"status\": \"ok\", \"poses\": []}");
  EXPECT_EQ(Tool("simulate --plan " + bad + " --out -").exit_code, 2);
  EXPECT_EQ(Tool("simulate --plan " + TempPath("missing.json") + " --out -").exit_code, 2);
  EXPECT_EQ(Tool("simulate --plan " + bad + " --scenario seed --out -").exit_code, 2);
}

}  // namespace

namespace {

// plan --next: a session of a plan's first 8 poses is refused (too few
// equations); the 3 poses plan --next proposes make it calibrate, with
// about the sigma it predicted.
TEST(ToolPlan, NextRepairsARefusedSession) {
  const json cell = ThreePlateCell();
  const std::string cell_path = TempPath("cell.json"), full = TempPath("full.json"), part = TempPath("part.json"),
                    session = TempPath("part.txt"), next = TempPath("next.json"), joined = TempPath("joined.json"),
                    repaired = TempPath("joined.txt");
  Write(cell_path, cell.dump());
  ASSERT_EQ(Tool("plan --cell " + cell_path + " --poses 24 --out " + full).exit_code, 0);
  json plan;
  {
    std::ifstream in(full);
    plan = json::parse(in);
  }
  json first = plan;
  first["poses"] = json::array();
  for (int k = 0; k < 8; ++k) first["poses"].push_back(plan["poses"][k]);
  Write(part, first.dump());
  ASSERT_EQ(Tool("simulate --plan " + part + " --seed 2 --out " + session).exit_code, 0);
  const ToolRun refused = Tool("calibrate --json " + session);
  ASSERT_EQ(refused.exit_code, 3) << refused.out;

  const ToolRun proposed = Tool("plan --next " + session + " --cell " + cell_path + " --poses 3 --out " + next);
  ASSERT_EQ(proposed.exit_code, 0) << proposed.out;
  const json added = json::parse(proposed.out);
  ASSERT_EQ(added.at("poses").size(), 3u);
  EXPECT_EQ(added.at("session").at("captures"), 8);
  EXPECT_NE(added.at("session").at("status"), "ok");
  ExpectPosesFitTheCell(cell, added);

  json both = first;
  for (const json& p : added["poses"]) both["poses"].push_back(p);
  Write(joined, both.dump());
  ASSERT_EQ(Tool("simulate --plan " + joined + " --seed 2 --out " + repaired).exit_code, 0);
  const ToolRun cal = Tool("calibrate --json " + repaired);
  ASSERT_EQ(cal.exit_code, 0) << cal.out;
  const json j = json::parse(cal.out);
  for (int a = 0; a < 3; ++a) {
    EXPECT_LT(j["std"]["rotation_deg"][a].get<double>(), 2.0 * added["predicted_std"]["rotation_deg"][a].get<double>());
    EXPECT_LT(j["std"]["translation_mm"][a].get<double>(), 2.0 * added["predicted_std"]["translation_mm"][a].get<double>());
  }
  // Without a cell: from the session's own first estimate (its initialiser;
  // the solve refused), poses that fit the real cell.
  const ToolRun no_cell = Tool("plan --next " + session + " --out " + next);
  ASSERT_EQ(no_cell.exit_code, 0) << no_cell.out;
  const json derived = json::parse(no_cell.out);
  EXPECT_EQ(derived.at("cell").at("from_session"), "initialiser");
  ExpectPosesFitTheCell(cell, derived);
}


// A flange pose of the cell's nominal mount whose sensor, turned by
// base_R_sensor, sees plate `plate` at `offset` (base frame) from its centre
// from `range` mm along its view axis.
json PoseViewing(const json& cell, int plate, const Vec3<double>& offset, double range, const Mat3<double>& base_R_sensor) {
  const json he = cell["hand_eye_nominal"];
  planecal::Transform<double> f_T_s;
  f_T_s.rotation = planecal::Quat<double>(he["quaternion_wxyz"][0], he["quaternion_wxyz"][1], he["quaternion_wxyz"][2],
                                          he["quaternion_wxyz"][3]).normalized().toRotationMatrix();
  f_T_s.translation = VectorOf(he["translation_mm"]);
  planecal::Transform<double> b_T_s;
  b_T_s.rotation = base_R_sensor;
  b_T_s.translation = VectorOf(cell["plates"][plate]["center_mm"]) + offset - range * base_R_sensor.col(2);
  const planecal::Transform<double> b_T_f = b_T_s * f_T_s.Inverse();
  const planecal::Quat<double> q(b_T_f.rotation);
  return {{"station", plate},
          {"translation_mm", {b_T_f.translation.x(), b_T_f.translation.y(), b_T_f.translation.z()}},
          {"quaternion_wxyz", {q.w(), q.x(), q.y(), q.z()}}};
}

// The issue's repairs: a session refused for each reason is made ok by the
// poses plan --next proposes (with the cell, three), checked by recording
// session and proposal together and calibrating. Without the cell, the
// plan starts from the session's own estimate where it has one, and names
// --cell where it has none.
TEST(ToolPlan, NextRepairsEachRefusal) {
  const json cell = ThreePlateCell();
  const std::string cell_path = TempPath("repair_cell.json");
  Write(cell_path, cell.dump());
  Mat3<double> down;  // sensor x along base x, view axis down
  down << 1, 0, 0, 0, -1, 0, 0, 0, -1;
  const double deg = 3.14159265358979 / 180.0;
  struct Case {
    const char* name;
    const char* refusal;
    json poses;
    bool repairable = true;  // by the poses asked for
    int ask = 3;             // --poses
  };
  std::vector<Case> cases;
  const std::vector<std::pair<Vec3<double>, double>> moves = {
      {{0, 0, 0}, 150}, {{20, 0, 0}, 150}, {{0, 20, 0}, 150}, {{0, 0, 0}, 170}, {{-15, -10, 0}, 140}};
  {  // Three plates tilted about one axis, one wrist orientation: the
     // plate normals seen from the flange span a plane.
    json poses = json::array();
    for (int k = 0; k < 3; ++k) {
      for (const auto& [offset, range] : moves) poses.push_back(PoseViewing(cell, k, offset, range, down));
    }
    cases.push_back({"one_orientation_three_plates", "degenerate_orientations", poses});
  }
  {  // One plate, three orientations turned about one axis (between the
     // sensor's x and its view axis): no wrist turn reveals the translation
     // along it.
    json poses = json::array();
    const Vec3<double> axis = Vec3<double>(1, 0, 1).normalized();
    for (const double turn : {-12.0, 0.0, 12.0}) {
      const Mat3<double> r = down * planecal::ExpSO3<double>(turn * deg * axis);
      for (int m = 0; m < 4; ++m) poses.push_back(PoseViewing(cell, 0, moves[m].first, moves[m].second, r));
    }
    cases.push_back({"turns_about_one_axis", "degenerate_rotations", poses});
  }
  {  // One plate, one orientation, its translations twice: two orientation
     // groups are missing (four poses each); three poses cannot repair it,
     // and the plan says so.
    json poses = json::array();
    for (int twice = 0; twice < 2; ++twice) {
      for (const auto& [offset, range] : moves) poses.push_back(PoseViewing(cell, 0, offset, range, down));
    }
    cases.push_back({"one_orientation_one_plate", "degenerate_orientations", poses, false});
  }
  {  // Three plates, each seen from a base pose and five turns about the
     // point it views: no orientation group has a translation.
    json poses = json::array();
    const Vec3<double> turns[5] = {{0.3, 0, 0}, {0, 0.3, 0}, {-0.2, 0.2, 0}, {0.15, -0.25, 0.2}, {-0.3, 0, 0.25}};
    for (int k = 0; k < 3; ++k) {
      poses.push_back(PoseViewing(cell, k, Vec3<double>::Zero(), 150, down));
      for (const Vec3<double>& turn : turns) {
        poses.push_back(PoseViewing(cell, k, Vec3<double>::Zero(), 150, planecal::ExpSO3<double>(turn) * down));
      }
    }
    cases.push_back({"turns_about_the_viewed_points", "degenerate_translations", poses});
  }
  {  // One plate, three orientations each translated along base y only:
     // three poses cannot complete the orientation groups the closed form
     // needs, so they must make the line-direction initialiser start on
     // noisy captures, not only on the planning engine's exact ones.
    json poses = json::array();
    const Vec3<double> tilts[3] = {{0, 0, 0}, {6 * deg, 0, 0}, {3 * deg, 8 * deg, 0}};
    for (const Vec3<double>& tilt : tilts) {
      for (const double y : {-15.0, -5.0, 5.0, 15.0}) {
        poses.push_back(PoseViewing(cell, 0, Vec3<double>(0, y, 0), 150, planecal::ExpSO3<double>(tilt) * down));
      }
    }
    cases.push_back({"translations_along_one_line", "degenerate_translations", poses});
  }
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    const std::string base = TempPath(std::string("repair_") + c.name);
    Write(base + ".json", json({{"status", "ok"}, {"poses", c.poses}, {"cell", cell}}).dump());
    ASSERT_EQ(Tool("simulate --plan " + base + ".json --seed 4 --out " + base + ".txt").exit_code, 0);
    const ToolRun refused = Tool("calibrate --json " + base + ".txt");
    ASSERT_EQ(refused.exit_code, 3) << refused.out;
    EXPECT_EQ(json::parse(refused.out).at("code"), c.refusal);
    const ToolRun proposed = Tool("plan --next " + base + ".txt --cell " + cell_path + " --poses " + std::to_string(c.ask) +
                                  " --out " + base + "_next.json");
    if (!c.repairable) {
      EXPECT_EQ(proposed.exit_code, 3) << proposed.out;
      continue;
    }
    ASSERT_EQ(proposed.exit_code, 0) << proposed.out;
    const json added = json::parse(proposed.out);
    ASSERT_GE(added.at("poses").size(), 1u);  // fewer when no further pose helps
    ASSERT_LE(added.at("poses").size(), static_cast<std::size_t>(c.ask));
    EXPECT_EQ(added.at("session").at("status"), c.refusal);
    ExpectPosesFitTheCell(cell, added);
    json both = {{"status", "ok"}, {"poses", c.poses}, {"cell", cell}};
    for (const json& p : added["poses"]) both["poses"].push_back(p);
    Write(base + "_joined.json", both.dump());
    // Recorded ten times, the session's poses with fresh noise too: the
    // repair must not hang on one draw of it.
    for (int seed = 1; seed <= 10; ++seed) {
      SCOPED_TRACE(seed);
      const std::string joined = base + "_joined" + std::to_string(seed) + ".txt";
      const std::string simulate = "simulate --plan " + base + "_joined.json --seed " + std::to_string(seed);
      ASSERT_EQ(Tool(simulate + " --out " + joined).exit_code, 0);
      const ToolRun repaired = Tool("calibrate --json " + joined);
      EXPECT_EQ(repaired.exit_code, 0) << repaired.out;
    }
    // Without the cell: these refusals leave no estimate to start from.
    const ToolRun no_cell = Tool("plan --next " + base + ".txt --out " + base + "_nocell.json");
    if (no_cell.exit_code != 0) {
      EXPECT_EQ(no_cell.exit_code, 3) << no_cell.out;
      EXPECT_NE(json::parse(no_cell.out).at("message").get<std::string>().find("--cell"), std::string::npos);
    }
    std::printf("%s: %zu poses proposed; without --cell exit %d\n", c.name, added["poses"].size(), no_cell.exit_code);
  }
}

// A partial session that calibrates: without a cell, plan --next proposes
// poses inside what the session's lines covered, and they shrink its
// weakest sigma.
TEST(ToolPlan, NextWithoutACellFromTheSessionAlone) {
  const json cell = ThreePlateCell();
  const std::string cell_path = TempPath("partial_cell.json"), full = TempPath("partial_full.json"),
                    session = TempPath("partial.txt"), next = TempPath("partial_next.json"),
                    joined = TempPath("partial_joined.json"), recorded = TempPath("partial_joined.txt");
  Write(cell_path, cell.dump());
  ASSERT_EQ(Tool("plan --cell " + cell_path + " --poses 12 --out " + full).exit_code, 0);
  ASSERT_EQ(Tool("simulate --plan " + full + " --seed 3 --out " + session).exit_code, 0);
  const ToolRun before = Tool("calibrate --json " + session);
  ASSERT_EQ(before.exit_code, 0) << before.out;
  const ToolRun proposed = Tool("plan --next " + session + " --poses 3 --out " + next);
  ASSERT_EQ(proposed.exit_code, 0) << proposed.out;
  const json added = json::parse(proposed.out);
  ASSERT_EQ(added.at("poses").size(), 3u);
  EXPECT_EQ(added.at("cell").at("from_session"), "ok");
  // The session's cell lies inside the real one: its poses fit the real cell.
  ExpectPosesFitTheCell(cell, added);
  json plan;
  {
    std::ifstream in(full);
    plan = json::parse(in);
  }
  for (const json& p : added["poses"]) plan["poses"].push_back(p);
  Write(joined, plan.dump());
  ASSERT_EQ(Tool("simulate --plan " + joined + " --seed 3 --out " + recorded).exit_code, 0);
  const ToolRun after = Tool("calibrate --json " + recorded);
  ASSERT_EQ(after.exit_code, 0) << after.out;
  const json b = json::parse(before.out), a = json::parse(after.out);
  double worst_before = 0.0, worst_after = 0.0;
  for (int i = 0; i < 3; ++i) {
    worst_before = std::max(worst_before, b["std"]["translation_mm"][i].get<double>());
    worst_after = std::max(worst_after, a["std"]["translation_mm"][i].get<double>());
  }
  EXPECT_LT(worst_after, 0.9 * worst_before);
}


// The issue's comparison on the seed protocol's own cell: its seven plates
// (150 mm squares centred where the protocol looks), its sensor (150 mm
// standoff, a 100 mm range, 50 mm lines of 800 points, 0.02 / 0.005 mm
// noise) and its nominal mount. The protocol's sigma is predicted by the
// planning engine from its 77 poses; a plan must reach it with at most 40 %
// of the captures (31), or halve it with 77. Both figures are printed.
TEST(ToolPlan, BeatsTheSeedProtocolOnItsCell) {
  planecal::sim::Rng rng(41);
  planecal::sim::Scene scene;
  ASSERT_EQ(planecal::sim::MakeSeedProtocolScene(rng, 7, &scene), planecal::Status::kOk);
  // The protocol's sigma, as the planning engine predicts it.
  auto engine = std::make_unique<planecal::Engine<double>>(planecal::PlanningConfig<double>());
  for (std::size_t j = 0; j < scene.capture_count; ++j) {
    planecal::PlannedCapture<double> pc;
    pc.station = scene.captures[j].station;
    pc.base_T_flange = scene.captures[j].base_T_flange;
    ASSERT_EQ(planecal::AddPlannedCapture(pc, scene.flange_T_sensor, scene.planes[pc.station], engine.get()),
              planecal::Status::kOk);
  }
  planecal::Calibration<double> seed;
  ASSERT_EQ(engine->Solve(&seed), planecal::Status::kOk);
  const double seed_deg = seed.weakest_rotation_sigma * 180.0 / 3.14159265358979;
  const double seed_mm = seed.weakest_translation_sigma;
  json plates = json::array();
  for (std::size_t s = 0; s < scene.station_count; ++s) {
    const planecal::Transform<double> sensor = scene.captures[11 * s].base_T_flange * scene.flange_T_sensor;
    const Vec3<double> c = sensor.translation + 150.0 * sensor.rotation.col(2);
    const Vec3<double>& n = scene.planes[s].normal;
    plates.push_back({{"id", s}, {"normal", {n.x(), n.y(), n.z()}}, {"offset_mm", scene.planes[s].offset},
                      {"center_mm", {c.x(), c.y(), c.z()}}, {"size_mm", {150, 150}}});
  }
  const planecal::Quat<double> q(scene.flange_T_sensor.rotation);
  const Vec3<double>& t = scene.flange_T_sensor.translation;
  const json cell = {
      {"plates", plates},
      {"sensor", {{"standoff_mm", 150}, {"range_mm", {100, 200}}, {"line_length_mm", 50}, {"points", 800},
                  {"noise_z_mm", 0.02}, {"noise_x_mm", 0.005}}},
      {"hand_eye_nominal", {{"quaternion_wxyz", {q.w(), q.x(), q.y(), q.z()}}, {"translation_mm", {t.x(), t.y(), t.z()}}}},
      {"robot", {{"workspace_mm", {{0, -800, -300}, {1200, 800, 900}}}}},
      {"max_tilt_deg", 35}};
  const std::string cell_path = TempPath("seed_cell.json"), reach = TempPath("reach.json"), same = TempPath("same.json");
  Write(cell_path, cell.dump());
  std::ostringstream targets;
  targets << std::setprecision(9) << " --target-std-deg " << seed_deg << " --target-std-mm " << seed_mm;
  const ToolRun reached = Tool("plan --cell " + cell_path + targets.str() + " --out " + reach);
  ASSERT_EQ(reached.exit_code, 0) << reached.out;
  const std::size_t needed = json::parse(reached.out).at("poses").size();
  const ToolRun full = Tool("plan --cell " + cell_path + " --poses 77 --out " + same);
  ASSERT_EQ(full.exit_code, 0) << full.out;
  const json w = json::parse(full.out).at("weakest");
  const double plan_deg = w.at("rotation").at("std_deg").get<double>();
  const double plan_mm = w.at("translation").at("std_mm").get<double>();
  std::printf("seed protocol: 77 captures, weakest sigma %.5f deg / %.5f mm; plan reaching it: %zu poses; plan of 77: "
              "%.5f deg / %.5f mm (%.2f / %.2f of the seed's)\n",
              seed_deg, seed_mm, needed, plan_deg, plan_mm, plan_deg / seed_deg, plan_mm / seed_mm);
  EXPECT_LE(needed, 31u);
  EXPECT_LT(plan_deg, 0.5 * seed_deg);
  EXPECT_LT(plan_mm, 0.5 * seed_mm);
}

}  // namespace
