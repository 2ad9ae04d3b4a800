// libFuzzer target: the calibration record decoder and the A/B store
// reader over arbitrary flash contents. A record that decodes must encode
// back to the same bytes; the store returns a record that decodes, or none.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>

#include "planecal/record.h"
#include "planecal_sim/scripted.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace planecal;
  const Result<CalibrationRecord> r = DecodeRecord(Span<const std::uint8_t>(data, size));
  if (r.ok()) {
    std::uint8_t again[kRecordBytes];
    if (EncodeRecord(*r, Span<std::uint8_t>(again)) != Status::kOk) std::abort();
    if (std::memcmp(again, data, kRecordBytes) != 0) std::abort();
  } else if (r.status() != Status::kBadInput && r.status() != Status::kNotFound) {
    std::abort();
  }
  // The same bytes as the contents of a two-slot flash.
  static std::uint8_t memory[2 * 256];
  sim::SimNvStore flash(Span<std::uint8_t>(memory), 256);
  std::memcpy(memory, data, size < sizeof memory ? size : sizeof memory);
  RecordStore store(flash);
  const Result<CalibrationRecord> loaded = store.Load();
  if (loaded.ok()) {
    std::uint8_t bytes[kRecordBytes];
    if (EncodeRecord(*loaded, Span<std::uint8_t>(bytes)) != Status::kOk) std::abort();
    CalibrationRecord next = *loaded;
    if (store.Save(&next) != Status::kOk) std::abort();
    const Result<CalibrationRecord> again = store.Load();
    if (!again.ok() || *again != next) std::abort();
  } else if (loaded.status() != Status::kNotFound) {
    std::abort();
  }
  return 0;
}
