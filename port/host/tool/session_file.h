// Reading `planecal-session 1` files (docs/session-format.md) as a stream,
// record by record, and running them through the library's Session in
// memory that does not grow with the file.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "byte_stream.h"
#include "planecal/session.h"

namespace planecal::tool {

struct Record {
  enum class Kind { kStation, kPose, kJoints, kProfile };
  Kind kind = Kind::kStation;
  std::size_t line = 0;
  std::int64_t t_us = 0;
  std::uint32_t station = 0;
  Transform<double> pose;
};

// What the reader learns on the way: the DH table, counts, and the truth
// `planecal simulate` writes as a comment.
struct SessionMeta {
  std::vector<DhJoint<double>> dh;
  std::size_t profiles = 0;
  std::size_t points = 0;
  bool has_truth = false;
  Transform<double> truth_flange_T_sensor;
};

// Why a file could not be read: the 1-based line (0: the file itself).
struct ReadError {
  std::size_t line = 0;
  std::string message;
};

// The longest line the reader holds (a 4,096-point profile needs about
// 100 kB): beyond it the file is refused at that line.
inline constexpr std::size_t kMaxLineBytes = std::size_t{8} << 20;

class RecordSink {
 public:
  virtual ~RecordSink() = default;
  // One record in file order; points (profiles) and joints (joint records)
  // are valid during the call. Returning false stops the reading (the sink
  // keeps its own reason).
  virtual bool OnRecord(const Record& r, const SessionMeta& meta, Span<const ProfilePoint<double>> points,
                        Span<const double> joints) = 0;
};

// Reads the whole source strictly, handing each record to sink. Returns
// false and fills *error for the first offence: a missing header, an
// unknown record, a wrong field count, a number that does not parse or is
// not finite where it must be, a time that goes backwards, a quaternion off
// unit norm by more than 1e-3, mixed pose and joint feeds, a joint count
// that differs from the DH table, a line longer than kMaxLineBytes, bytes
// that cannot be read or decompressed. A sink that stops is not an error.
bool StreamSession(ByteSource& in, RecordSink& sink, SessionMeta* meta, ReadError* error);

// What became of each profile (by its order in the file).
struct ProfileUse {
  ProfileOutcome outcome = ProfileOutcome::kFitFailed;
  Line<double> line;  // the line its inliers were gated against
  double band = 0.0;
  std::size_t capture = 0;
};

// Profiles the session may hold while they wait for the pose sample after
// them (the host's pending storage); more between two pose records is
// capacity_exceeded.
inline constexpr std::size_t kPendingProfiles = 4096;

// A session after all records went through the library. RunSession may be
// given the same run again: it reuses the storage.
struct SessionRun {
  std::unique_ptr<Session<double>> session;
  std::vector<PendingProfile<double>> pending;
  std::vector<ProfileUse> uses;  // with keep_uses: one a profile
  SessionMeta meta;
  Status status = Status::kOk;
  std::size_t failed_line = 0;  // the record that returned status, 0 when none
};

// Streams every record into a Session<double> (with config) and finishes
// it. Returns false (and *error) when the bytes are not a session; true
// otherwise, with run->status how the run went. keep_uses records each
// profile's outcome and gate (16 + 40 bytes a profile) for
// ForEachUsedPoint.
bool RunSession(ByteSource& in, SessionRun* run, ReadError* error,
                const SessionConfig<double>& config = SessionConfig<double>(), bool keep_uses = false);

// The inlier points of a capture (from its moments, no second reading) in
// the base frame under flange_T_sensor: their count, mean and scatter
// about the mean.
struct PointCloudSums {
  double count = 0.0;
  Vec3<double> mean = Vec3<double>::Zero();
  Mat3<double> scatter = Mat3<double>::Zero();
  void Add(const PointCloudSums& other);  // pools two sets
};
PointCloudSums CaptureSums(const Capture<double>& capture, const Transform<double>& flange_T_sensor);
// Records as `simulate` writes them: the truth's hand eye (its
// quaternion and translation, then its rotation matrix) and a station's
// plate as `# truth` comments; a pose (6 decimals of mm, 12 of the
// quaternion) and a profile (0.1 um; nan nan for no return).
void WriteTruthHandEye(ByteSink* out, const Transform<double>& flange_T_sensor);
void WriteTruthStation(ByteSink* out, std::uint32_t id, const Plane<double>& plate);
void WritePose(ByteSink* out, std::int64_t t_us, const Transform<double>& base_T_flange);
void WriteProfile(ByteSink* out, std::int64_t t_us, const std::vector<ProfilePoint<double>>& points);

// Sum over the capture's inliers of the squared distance to plane (the
// points moved by shift in the base frame: a sweep's by its time offset).
double CaptureSquares(const Capture<double>& capture, const Transform<double>& flange_T_sensor,
                      const Plane<double>& plane, const Vec3<double>& shift = Vec3<double>::Zero());

// The plane through pooled points and their RMS distance to it.
struct PlaneFit {
  Plane<double> plane;
  double rms = 0.0;
};
PlaneFit FitPlane(const PointCloudSums& sums);

// Reads the source again and calls visit(capture, point) for each inlier
// point of each used profile, in the base frame under flange_T_sensor (run
// from RunSession with keep_uses, on the same bytes).
bool ForEachUsedPoint(ByteSource& in, const SessionRun& run, const Transform<double>& flange_T_sensor,
                      const std::function<void(std::size_t, const Vec3<double>&)>& visit, ReadError* error);

}  // namespace planecal::tool
