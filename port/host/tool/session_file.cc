// Strict streaming reader of session files and the bridge to the library's
// Session: one line in memory at a time, each record handed on as it is read.
#include "session_file.h"

#include <Eigen/Eigenvalues>
#include <charconv>
#include <cmath>
#include <cstring>
#include <memory>
#include <new>
#include <string_view>

namespace planecal::tool {
namespace {

// The fields of one line, comments stripped, into fields (reused: its
// capacity stays from line to line).
void Fields(std::string_view line, std::vector<std::string_view>* fields) {
  fields->clear();
  const std::size_t hash = line.find('#');
  if (hash != std::string_view::npos) line = line.substr(0, hash);
  const char* p = line.data();
  const char* const end = p + line.size();
  while (p < end) {
    while (p < end && (*p == ' ' || *p == '\t' || *p == '\r')) ++p;
    const char* start = p;
    while (p < end && *p != ' ' && *p != '\t' && *p != '\r') ++p;
    if (p > start) fields->emplace_back(start, static_cast<std::size_t>(p - start));
  }
}

// A field quoted for a message, cut to 32 characters (a line can be megabytes).
std::string Quoted(std::string_view field) {
  constexpr std::size_t kShown = 32;
  if (field.size() <= kShown) return "'" + std::string(field) + "'";
  return "'" + std::string(field.substr(0, kShown)) + "...' (" + std::to_string(field.size()) + " characters)";
}

bool ToDouble(std::string_view s, double* out) {
  const char* end = s.data() + s.size();
  const auto r = std::from_chars(s.data(), end, *out);
  return r.ec == std::errc() && r.ptr == end;
}

bool ToInt(std::string_view s, std::int64_t* out) {
  const char* end = s.data() + s.size();
  const auto r = std::from_chars(s.data(), end, *out);
  return r.ec == std::errc() && r.ptr == end;
}

class Reader {
 public:
  Reader(RecordSink* sink, SessionMeta* meta, ReadError* error) : sink_(sink), out_(meta), error_(error) {}
  bool stopped() const { return stopped_; }

  bool Fail(std::size_t line, const std::string& message) {
    error_->line = line;
    error_->message = message;
    return false;
  }

  bool Finite(std::size_t line, std::string_view field, const char* what, double* value) {
    if (!ToDouble(field, value) || !std::isfinite(*value)) {
      return Fail(line, std::string(what) + " " + Quoted(field) + " is not a finite number");
    }
    return true;
  }

  bool Time(std::size_t line, std::string_view field, std::int64_t* t) {
    if (!ToInt(field, t) || *t < 0) {
      return Fail(line, "timestamp " + Quoted(field) + " is not a non-negative integer of microseconds");
    }
    if (*t < last_t_) return Fail(line, "timestamp " + Quoted(field) + " is earlier than the previous record's");
    last_t_ = *t;
    return true;
  }

  bool Line(std::size_t n, const std::vector<std::string_view>& f) {
    const std::string_view kind = f[0];
    if (!header_) {
      if (f.size() != 2 || kind != "planecal-session" || f[1] != "1") {
        return Fail(n, "the first record must be the header 'planecal-session 1'");
      }
      header_ = true;
      return true;
    }
    Record r;
    r.line = n;
    if (kind == "station") {
      std::int64_t id = 0;
      if (f.size() != 2) return Fail(n, "'station' takes one field, the plate placement id");
      if (!ToInt(f[1], &id) || id < 0 || id > 0xFFFFFFFFll) {
        return Fail(n, "station id " + Quoted(f[1]) + " is not an integer >= 0");
      }
      r.kind = Record::Kind::kStation;
      r.station = static_cast<std::uint32_t>(id);
    } else if (kind == "pose") {
      if (f.size() != 9) return Fail(n, "'pose' takes 8 fields: t_us x y z qw qx qy qz");
      if (joints_seen_) return Fail(n, "a session uses pose records or joints records, not both");
      pose_seen_ = true;
      if (!Time(n, f[1], &r.t_us)) return false;
      double v[7];
      for (int i = 0; i < 7; ++i) {
        if (!Finite(n, f[2 + i], i < 3 ? "position" : "quaternion component", &v[i])) return false;
      }
      const Result<Quat<double>> q = QuaternionFromWxyz<double>(v[3], v[4], v[5], v[6]);
      if (!q.ok()) return Fail(n, "the quaternion's norm is off 1 by more than 1e-3");
      r.kind = Record::Kind::kPose;
      r.pose.rotation = q->toRotationMatrix();
      r.pose.translation = Vec3<double>(v[0], v[1], v[2]);
    } else if (kind == "dh") {
      if (f.size() != 5) return Fail(n, "'dh' takes 4 fields: a_mm alpha_rad d_mm theta_offset_rad");
      if (joints_seen_) return Fail(n, "'dh' lines must come before the first joints record");
      if (out_->dh.size() == kMaxDhJoints) return Fail(n, "more than 7 dh lines");
      DhJoint<double> j;
      if (!Finite(n, f[1], "a", &j.a) || !Finite(n, f[2], "alpha", &j.alpha) || !Finite(n, f[3], "d", &j.d) ||
          !Finite(n, f[4], "theta offset", &j.theta_offset)) {
        return false;
      }
      out_->dh.push_back(j);
      return true;
    } else if (kind == "joints") {
      if (pose_seen_) return Fail(n, "a session uses pose records or joints records, not both");
      if (out_->dh.empty()) return Fail(n, "a joints record needs the dh lines before it");
      if (f.size() != 2 + out_->dh.size()) {
        return Fail(n, "'joints' has " + std::to_string(f.size() - 2) + " angles, the dh table " +
                           std::to_string(out_->dh.size()) + " joints");
      }
      joints_seen_ = true;
      if (!Time(n, f[1], &r.t_us)) return false;
      r.kind = Record::Kind::kJoints;
      joints_.clear();
      for (std::size_t i = 0; i < out_->dh.size(); ++i) {
        double q = 0;
        if (!Finite(n, f[2 + i], "joint angle", &q)) return false;
        joints_.push_back(q);
      }
    } else if (kind == "profile") {
      std::int64_t count = 0;
      if (f.size() < 3) return Fail(n, "'profile' takes t_us, n and n point pairs");
      if (!Time(n, f[1], &r.t_us)) return false;
      if (!ToInt(f[2], &count) || count < 0) return Fail(n, "point count " + Quoted(f[2]) + " is not an integer >= 0");
      const std::size_t coordinates = f.size() - 3;
      if (coordinates % 2 != 0 || static_cast<std::uint64_t>(count) != coordinates / 2) {
        return Fail(n, "'profile' announces " + std::to_string(count) + " points but has " +
                           std::to_string(coordinates) + " coordinates");
      }
      r.kind = Record::Kind::kProfile;
      points_.resize(static_cast<std::size_t>(count));
      for (std::size_t i = 0; i < points_.size(); ++i) {
        ProfilePoint<double>& p = points_[i];
        // NaN (or infinite) coordinates mark a point without a return.
        if (!ToDouble(f[3 + 2 * i], &p.x) || !ToDouble(f[4 + 2 * i], &p.z)) {
          return Fail(n, "point " + std::to_string(i + 1) + " (" + Quoted(f[3 + 2 * i]) + " " +
                             Quoted(f[4 + 2 * i]) + ") is not two numbers");
        }
      }
      ++out_->profiles;
      out_->points += points_.size();
    } else {
      return Fail(n, "unknown record " + Quoted(kind));
    }
    const bool profile = r.kind == Record::Kind::kProfile;
    const bool joints = r.kind == Record::Kind::kJoints;
    if (!sink_->OnRecord(r, *out_,
                         profile ? Span<const ProfilePoint<double>>(points_.data(), points_.size())
                                 : Span<const ProfilePoint<double>>(),
                         joints ? Span<const double>(joints_.data(), joints_.size()) : Span<const double>())) {
      stopped_ = true;
      return false;
    }
    return true;
  }

  bool Finish(std::size_t lines) {
    if (!header_) return Fail(lines == 0 ? 1 : lines, "no 'planecal-session 1' header");
    return true;
  }

 private:
  RecordSink* sink_;
  SessionMeta* out_;
  ReadError* error_;
  bool stopped_ = false;
  std::vector<ProfilePoint<double>> points_;
  std::vector<double> joints_;
  bool header_ = false;
  bool pose_seen_ = false;
  bool joints_seen_ = false;
  std::int64_t last_t_ = 0;
};

class UseRecorder final : public SessionObserver<double> {
 public:
  explicit UseRecorder(std::vector<ProfileUse>* uses) : uses_(uses) {}
  void OnProfile(std::uint32_t sequence, ProfileOutcome outcome, const LineFit<double>& fit,
                 std::size_t capture) override {
    if (sequence >= uses_->size()) uses_->resize(std::size_t{sequence} + 1);
    ProfileUse& u = (*uses_)[sequence];
    u.outcome = outcome;
    u.line = fit.gate;
    u.band = fit.band;
    u.capture = capture;
  }

 private:
  std::vector<ProfileUse>* uses_;
};

// `# truth hand_eye quaternion_wxyz w x y z translation_mm x y z`, as
// simulate writes it: a comment to the format, a reference to the tool.
void ReadTruth(std::string_view line, SessionMeta* out) {
  constexpr std::string_view kPrefix = "# truth hand_eye quaternion_wxyz ";
  if (line.substr(0, kPrefix.size()) != kPrefix) return;
  std::vector<std::string_view> f;
  Fields(line.substr(1), &f);
  double v[7];
  if (f.size() != 11 || f[7] != "translation_mm") return;
  for (int i = 0; i < 7; ++i) {
    if (!ToDouble(f[i < 4 ? 3 + i : 4 + i], &v[i])) return;
  }
  const Result<Quat<double>> q = QuaternionFromWxyz<double>(v[0], v[1], v[2], v[3]);
  if (!q.ok()) return;
  out->has_truth = true;
  out->truth_flange_T_sensor.rotation = q->toRotationMatrix();
  out->truth_flange_T_sensor.translation = Vec3<double>(v[4], v[5], v[6]);
}

}  // namespace

bool StreamSession(ByteSource& in, RecordSink& sink, SessionMeta* meta, ReadError* error) {
  *meta = SessionMeta();
  *error = ReadError();
  Reader reader(&sink, meta, error);
  std::vector<std::string_view> fields;
  std::vector<char> buf(std::size_t{1} << 16);  // grows to the longest line
  std::size_t begin = 0, end = 0, n = 0;
  bool eof = false;
  bool skipping = false;  // inside a comment too long to hold
  for (;;) {
    const char* nl = static_cast<const char*>(std::memchr(buf.data() + begin, '\n', end - begin));
    if (nl == nullptr && !eof) {
      // No whole line in the buffer: keep the partial one, read more.
      if (!skipping && end - begin >= kMaxLineBytes) {
        // A long comment is dropped as it streams by; data that long is refused.
        const void* hash = std::memchr(buf.data() + begin, '#', end - begin);
        if (hash == nullptr) {
          error->line = n + 1;
          error->message = "the line is longer than " + std::to_string(kMaxLineBytes >> 20) + " MiB";
          return false;
        }
        end = static_cast<std::size_t>(static_cast<const char*>(hash) - buf.data());
        skipping = true;
      }
      std::memmove(buf.data(), buf.data() + begin, end - begin);
      end -= begin;
      begin = 0;
      if (end == buf.size()) buf.resize(std::min(buf.size() * 2, kMaxLineBytes + (std::size_t{1} << 16)));
      const long got = in.Read(buf.data() + end, buf.size() - end);
      if (got < 0) {
        error->line = 0;
        error->message = in.error();
        return false;
      }
      if (got == 0) eof = true;
      std::size_t kept = static_cast<std::size_t>(got);
      if (skipping) {  // drop the comment's bytes up to its newline
        const void* stop = std::memchr(buf.data() + end, '\n', kept);
        if (stop == nullptr) {
          kept = 0;
        } else {
          const std::size_t from = static_cast<std::size_t>(static_cast<const char*>(stop) - buf.data());
          kept = end + kept - from;
          std::memmove(buf.data() + end, buf.data() + from, kept);
          skipping = false;
        }
      }
      end += kept;
      continue;
    }
    const std::size_t stop = nl != nullptr ? static_cast<std::size_t>(nl - buf.data()) : end;
    if (nl == nullptr && stop == begin) break;  // the end, no partial line
    ++n;
    const std::string_view line(buf.data() + begin, stop - begin);
    if (!line.empty() && line[0] == '#') ReadTruth(line, meta);
    Fields(line, &fields);
    if (!fields.empty() && !reader.Line(n, fields)) return reader.stopped();
    begin = nl != nullptr ? stop + 1 : end;
  }
  return reader.Finish(n);
}

namespace {

// Feeds each record to the library's session as it is read.
class SessionFeeder final : public RecordSink {
 public:
  explicit SessionFeeder(SessionRun* run) : run_(run) {}
  bool OnRecord(const Record& r, const SessionMeta& meta, Span<const ProfilePoint<double>> points,
                Span<const double> joints) override {
    Session<double>& s = *run_->session;
    Status st = Status::kOk;
    switch (r.kind) {
      case Record::Kind::kStation:
        st = s.SetStation(r.station);
        break;
      case Record::Kind::kPose:
        st = s.AddPose(r.t_us, r.pose);
        break;
      case Record::Kind::kJoints:
        if (!kinematics_set_) {
          st = s.SetKinematics(Span<const DhJoint<double>>(meta.dh.data(), meta.dh.size()));
          kinematics_set_ = true;
        }
        if (st == Status::kOk) st = s.AddJoints(r.t_us, joints);
        break;
      case Record::Kind::kProfile:
        st = points.size() > kMaxProfilePoints ? Status::kCapacityExceeded : s.AddProfile(r.t_us, points);
        break;
    }
    if (st != Status::kOk) {
      run_->status = st;
      run_->failed_line = r.line;
      return false;
    }
    return true;
  }

 private:
  SessionRun* run_;
  bool kinematics_set_ = false;
};

}  // namespace

bool RunSession(ByteSource& in, SessionRun* run, ReadError* error, const SessionConfig<double>& config,
                bool keep_uses) {
  // A run used again (the fuzz targets run thousands a second) keeps its
  // storage: the session writes every field of a pending slot before it
  // reads one, so the slots need no clearing, and the new session is built
  // where the last one was.
  if (run->pending.size() != kPendingProfiles) run->pending.assign(kPendingProfiles, PendingProfile<double>());
  run->uses.clear();
  const Span<PendingProfile<double>> slots(run->pending.data(), run->pending.size());
  if (run->session == nullptr) {
    run->session = std::make_unique<Session<double>>(slots, config);
  } else {
    Session<double>* const storage = run->session.get();
    storage->~Session<double>();
    ::new (static_cast<void*>(storage)) Session<double>(slots, config);
  }
  UseRecorder recorder(&run->uses);
  Session<double>& s = *run->session;
  if (keep_uses) s.set_observer(&recorder);
  run->status = Status::kOk;
  run->failed_line = 0;
  SessionFeeder feeder(run);
  const bool read = StreamSession(in, feeder, &run->meta, error);
  if (read && run->status == Status::kOk) run->status = s.Finish();
  s.set_observer(nullptr);
  return read;
}

void PointCloudSums::Add(const PointCloudSums& o) {
  if (o.count <= 0.0) return;
  const double n = count + o.count;
  const Vec3<double> d = o.mean - mean;
  scatter += o.scatter + (count * o.count / n) * d * d.transpose();
  mean += (o.count / n) * d;
  count = n;
}

PointCloudSums CaptureSums(const Capture<double>& c, const Transform<double>& flange_T_sensor) {
  const Transform<double> base_T_sensor = c.base_T_flange() * flange_T_sensor;
  // The sensor-frame scatter from the line frame: along the axis, across it.
  const Vec2<double> a = c.axis();
  const Vec2<double> nrm(-a.y(), a.x());
  const Mat2<double> s2 = c.scatter_along() * a * a.transpose() + c.scatter_across() * nrm * nrm.transpose();
  Mat3<double> s3 = Mat3<double>::Zero();  // (x, 0, z)
  s3(0, 0) = s2(0, 0);
  s3(0, 2) = s3(2, 0) = s2(0, 1);
  s3(2, 2) = s2(1, 1);
  PointCloudSums out;
  out.count = static_cast<double>(c.count());
  out.mean = base_T_sensor * Vec3<double>(c.mean().x(), 0.0, c.mean().y());
  out.scatter = base_T_sensor.rotation * s3 * base_T_sensor.rotation.transpose();
  return out;
}

void WriteTruthHandEye(ByteSink* out, const Transform<double>& he) {
  const Quat<double> q(he.rotation);
  out->Printf("# truth hand_eye quaternion_wxyz %.12f %.12f %.12f %.12f translation_mm %.6f %.6f %.6f\n", q.w(), q.x(),
              q.y(), q.z(), he.translation.x(), he.translation.y(), he.translation.z());
  out->Printf("# truth hand_eye rotation");
  for (int i = 0; i < 3; ++i) {
    for (int k = 0; k < 3; ++k) out->Printf(" %.12f", he.rotation(i, k));
  }
  out->Printf("\n");
}

void WriteTruthStation(ByteSink* out, std::uint32_t id, const Plane<double>& p) {
  out->Printf("# truth station %u normal %.12f %.12f %.12f offset_mm %.6f\n", id, p.normal.x(), p.normal.y(),
              p.normal.z(), p.offset);
}

void WritePose(ByteSink* out, std::int64_t t_us, const Transform<double>& pose) {
  const Quat<double> q(pose.rotation);
  const Vec3<double>& t = pose.translation;
  out->Printf("pose %lld %.6f %.6f %.6f %.12f %.12f %.12f %.12f\n", static_cast<long long>(t_us), t.x(), t.y(), t.z(),
              q.w(), q.x(), q.y(), q.z());
}

void WriteProfile(ByteSink* out, std::int64_t t_us, const std::vector<ProfilePoint<double>>& points) {
  out->Printf("profile %lld %zu", static_cast<long long>(t_us), points.size());
  for (const ProfilePoint<double>& p : points) {
    if (std::isfinite(p.x) && std::isfinite(p.z)) {
      out->Printf(" %.4f %.4f", p.x, p.z);
    } else {
      out->Printf(" nan nan");
    }
  }
  out->Printf("\n");
}

double CaptureSquares(const Capture<double>& c, const Transform<double>& flange_T_sensor, const Plane<double>& plane,
                      const Vec3<double>& shift) {
  const PointCloudSums p = CaptureSums(c, flange_T_sensor);
  const double d = plane.normal.dot(p.mean + shift) + plane.offset;
  return p.count * d * d + plane.normal.dot(p.scatter * plane.normal);
}

PlaneFit FitPlane(const PointCloudSums& sums) {
  Eigen::SelfAdjointEigenSolver<Mat3<double>> es;
  es.computeDirect(sums.scatter);
  PlaneFit f;
  f.plane.normal = es.eigenvectors().col(0).normalized();
  f.plane.offset = -f.plane.normal.dot(sums.mean);
  f.rms = sums.count > 0.0 ? std::sqrt(std::max(f.plane.normal.dot(sums.scatter * f.plane.normal), 0.0) / sums.count)
                           : 0.0;
  return f;
}

namespace {

class UsedPointVisitor final : public RecordSink {
 public:
  UsedPointVisitor(const SessionRun& run, const Transform<double>& he,
                   const std::function<void(std::size_t, const Vec3<double>&)>& visit)
      : run_(run), he_(he), visit_(visit) {}
  bool OnRecord(const Record& r, const SessionMeta&, Span<const ProfilePoint<double>> points,
                Span<const double>) override {
    if (r.kind != Record::Kind::kProfile) return true;
    const std::size_t k = profile_++;
    if (k >= run_.uses.size()) return true;
    const ProfileUse& use = run_.uses[k];
    const Engine<double>& engine = run_.session->engine();
    if (use.outcome != ProfileOutcome::kUsed || use.capture >= engine.capture_count()) return true;
    const Transform<double> base_T_sensor = engine.capture(use.capture).base_T_flange() * he_;
    for (const ProfilePoint<double>& p : points) {
      if (!std::isfinite(p.x) || !std::isfinite(p.z)) continue;
      if (!(std::abs(use.line.Distance(p.x, p.z)) < use.band)) continue;  // the fit's own gate
      visit_(use.capture, base_T_sensor.rotation * Vec3<double>(p.x, 0.0, p.z) + base_T_sensor.translation);
    }
    return true;
  }

 private:
  const SessionRun& run_;
  const Transform<double>& he_;
  const std::function<void(std::size_t, const Vec3<double>&)>& visit_;
  std::size_t profile_ = 0;
};

}  // namespace

bool ForEachUsedPoint(ByteSource& in, const SessionRun& run, const Transform<double>& flange_T_sensor,
                      const std::function<void(std::size_t, const Vec3<double>&)>& visit, ReadError* error) {
  UsedPointVisitor visitor(run, flange_T_sensor, visit);
  SessionMeta meta;
  return StreamSession(in, visitor, &meta, error);
}

}  // namespace planecal::tool
