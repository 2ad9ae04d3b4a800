// The footprint image: what a float firmware that uses planecal links in.
// A session (the static object a firmware would declare), its pending
// storage and a profile buffer; every entry point a firmware calls (poses,
// joints, profiles, solve, the record store) is reachable, fed from volatile
// data so that nothing is folded away. Only its size matters
// (scripts/footprint subtracts footprint_empty); it is not run. Built again
// with PLANECAL_FOOTPRINT_PREDICT as footprint_predict: the same image with
// the per-capture prediction (Session::Predict).
#include <cstdint>

#include "planecal/record.h"
#include "planecal/session.h"

namespace {

using namespace planecal;

PendingProfile<float> g_pending[32];
ProfilePoint<float> g_profile[640];
volatile float g_input = 1.0f;
volatile std::int64_t g_time = 0;

// A flash device the firmware would provide: here a RAM stand-in.
class RamFlash final : public NvStore {
 public:
  std::uint8_t bytes[1024];

 private:
  std::size_t DoSize() const override { return sizeof bytes; }
  std::size_t DoSectorSize() const override { return 512; }
  Status DoRead(std::size_t offset, Span<std::uint8_t> out) override {
    for (std::size_t i = 0; i < out.size(); ++i) out[i] = bytes[offset + i];
    return Status::kOk;
  }
  Status DoErase(std::size_t offset) override {
    for (std::size_t i = 0; i < 512; ++i) bytes[offset + i] = 0xFF;
    return Status::kOk;
  }
  Status DoProgram(std::size_t offset, Span<const std::uint8_t> data) override {
    for (std::size_t i = 0; i < data.size(); ++i) bytes[offset + i] &= data[i];
    return Status::kOk;
  }
};

Session<float> g_session{Span<PendingProfile<float>>(g_pending)};
RamFlash g_flash;

}  // namespace

int main() {
  for (ProfilePoint<float>& p : g_profile) p = {g_input, g_input};
  Transform<float> pose;
  pose.translation.x() = g_input;
  const DhJoint<float> dh[1] = {{g_input, g_input, g_input, g_input}};
  const float q[1] = {g_input};
  int failures = 0;
  failures += g_session.SetStation(1) != Status::kOk;
  failures += g_session.AddPose(g_time, pose) != Status::kOk;
  failures += g_session.AddProfile(g_time, Span<const ProfilePoint<float>>(g_profile)) != Status::kOk;
  failures += g_session.SetKinematics(Span<const DhJoint<float>>(dh)) != Status::kOk;
  failures += g_session.AddJoints(g_time, Span<const float>(q)) != Status::kOk;
#if defined(PLANECAL_FOOTPRINT_PREDICT)
  Prediction<float> predicted;
  failures += g_session.Predict(pose, &predicted) != Status::kOk;
#endif
  Calibration<float> cal;
  if (g_session.Solve(&cal) == Status::kOk) {
    CalibrationRecord record = MakeRecord(cal, 0, 0);
    RecordStore store(g_flash);
    failures += store.Save(&record) != Status::kOk;
    failures += !store.Load().ok();
  }
  return failures;
}
