// libFuzzer target: the session's ingest, fed by firmware-like calls whose
// arguments are raw bits from the input, so NaN, Inf, huge and denormal
// values and any timestamps reach it. Nothing may crash or overflow, and a
// calibration reported ok must be finite. Runs Session<float> and
// Session<double> on the same bytes.
#include <cstddef>
#include <cstdint>
#include <cstring>

#include "fuzz_support.h"
#include "planecal/session.h"

namespace {

class Bytes {
 public:
  Bytes(const std::uint8_t* data, std::size_t size) : data_(data), size_(size) {}
  bool empty() const { return at_ >= size_; }
  template <typename T>
  T Take() {
    T v{};
    std::uint8_t raw[sizeof(T)] = {};
    for (std::size_t i = 0; i < sizeof(T) && at_ < size_; ++i) raw[i] = data_[at_++];
    std::memcpy(&v, raw, sizeof(T));
    return v;
  }

 private:
  const std::uint8_t* data_;
  std::size_t size_;
  std::size_t at_ = 0;
};

template <typename S>
void Run(const std::uint8_t* data, std::size_t size) {
  using namespace planecal;
  static PendingProfile<S> pending[8];
  static ProfilePoint<S> points[256];
  Session<S> session{Span<PendingProfile<S>>(pending)};
  Bytes in(data, size);
  while (!in.empty()) {
    const std::uint8_t op = in.Take<std::uint8_t>();
    const std::int64_t t = in.Take<std::int32_t>();
    switch (op % 5) {
      case 0: {  // a pose: raw translation and quaternion components
        S v[7];
        for (S& x : v) x = in.Take<S>();
        Transform<S> pose;
        pose.translation = Vec3<S>(v[0], v[1], v[2]);
        const Quat<S> q(v[3], v[4], v[5], v[6]);
        pose.rotation = q.toRotationMatrix();
        (void)session.AddPose(t, pose);
        break;
      }
      case 1: {  // a profile: raw points, up to 256
        const std::size_t n = in.Take<std::uint8_t>();
        for (std::size_t i = 0; i < n; ++i) {
          points[i].x = in.Take<S>();
          points[i].z = in.Take<S>();
        }
        (void)session.AddProfile(t, Span<const ProfilePoint<S>>(points, n));
        break;
      }
      case 2: {  // a profile on a line, so that later stages are reached
        const std::size_t n = 16 + in.Take<std::uint8_t>() % 200;
        const S slope = static_cast<S>(in.Take<std::int8_t>()) / S(64);
        const S offset = S(150) + static_cast<S>(in.Take<std::int8_t>());
        for (std::size_t i = 0; i < n; ++i) {
          const S x = static_cast<S>(i) - static_cast<S>(n / 2);
          points[i] = {x, offset + slope * x + static_cast<S>((i * 7) % 5) * S(0.002)};
        }
        (void)session.AddProfile(t, Span<const ProfilePoint<S>>(points, n));
        break;
      }
      case 3:
        // A station change, or (one time in eight) a clock discontinuity.
        if (op % 40 == 3) {
          (void)session.Rebase();
        } else {
          (void)session.SetStation(in.Take<std::uint8_t>());
        }
        break;
      default: {  // a pose near a plausible one: small steps, any rotation
        Transform<S> pose;
        const S a = static_cast<S>(in.Take<std::int8_t>()) / S(50);
        pose.rotation = Eigen::AngleAxis<S>(a, Vec3<S>(S(0.3), S(0.5), S(0.8)).normalized()).toRotationMatrix();
        pose.translation = Vec3<S>(static_cast<S>(in.Take<std::int8_t>()), static_cast<S>(in.Take<std::int8_t>()),
                                   S(500));
        (void)session.AddPose(t, pose);
        break;
      }
    }
  }
  // Every profile has exactly one outcome.
  const SessionCounts& counts = session.counts();
  std::size_t outcomes = 0;
  for (std::size_t k = 0; k < kProfileOutcomeCount; ++k) outcomes += counts.by_outcome[k];
  if (outcomes != counts.used + counts.rejected) __builtin_trap();
  if (session.Finish() != Status::kOk) return;
  Calibration<S> cal;
  if (session.Solve(&cal) == Status::kOk) planecal::fuzz::RequireFinite(cal);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  Run<float>(data, size);
  Run<double>(data, size);
  return 0;
}
