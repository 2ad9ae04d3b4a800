// The host tool through its outside interface (docs/session-format.md):
// exit codes, one JSON object on stdout, line numbers in errors, accuracy
// against the simulation's truth.
#include <gtest/gtest.h>
#include <sys/wait.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <memory>
#include <string>
#include <vector>

#include "planecal/geometry.h"
#include "planecal/session.h"
#include "planecal_sim/cell.h"

namespace {

using nlohmann::json;
using planecal::Mat3;
using planecal::Vec3;

struct ToolRun {
  int exit_code = -1;
  std::string out;
};

ToolRun Tool(const std::string& args) {
  ToolRun r;
  const std::string command = std::string(PLANECAL_TOOL) + " " + args + " 2>/dev/null";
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

}  // namespace
