// The calibration record and its A/B store under every single fault the
// simulated flash can inject: a program or erase cut at any byte (and at any
// bit of that byte), a bit flipped anywhere, a slot of all 0xFF or 0x00.
#include "planecal/record.h"

#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <utility>

#include "planecal_sim/scripted.h"
#include "ptest.h"

namespace planecal {
namespace {

constexpr std::size_t kSector = 64;  // a slot is three sectors: a save erases three times
constexpr std::size_t kMemory = 512;

CalibrationRecord Sample(int k) {
  CalibrationRecord r;
  r.scalar = k % 2 == 0 ? ScalarKind::kDouble : ScalarKind::kFloat;
  const double half = 0.1 * k;
  r.quaternion_wxyz[0] = std::cos(half);
  r.quaternion_wxyz[3] = std::sin(half);
  r.translation_mm[0] = 12.5 * k;
  r.translation_mm[1] = -40.25;
  r.translation_mm[2] = 101.0 + k;
  r.rotation_sigma_rad[0] = 1e-5 * k;
  r.translation_sigma_mm[2] = 0.003;
  r.residual_rms_mm = 0.01;
  r.captures = 70u + static_cast<std::uint32_t>(k);
  r.stations = 1;
  r.iterations = 9;
  r.profiles_used = 700;
  r.profiles_rejected = 3;
  return r;
}

// r with the sequence number it was stored under.
CalibrationRecord WithSequence(CalibrationRecord r, std::uint32_t sequence) {
  r.sequence = sequence;
  return r;
}

PTEST(Record, Crc32MatchesTheStandardCheckValue) {
  const std::uint8_t text[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  PEXPECT_EQ(Crc32(Span<const std::uint8_t>(text)), 0xCBF43926u);
  // Continuing a CRC over a split input gives the same value.
  const std::uint32_t head = Crc32(Span<const std::uint8_t>(text, 4));
  PEXPECT_EQ(Crc32(Span<const std::uint8_t>(text + 4, 5), head), 0xCBF43926u);
}

PTEST(Record, EncodeDecodeRoundTrip) {
  std::uint8_t bytes[kRecordBytes];
  const CalibrationRecord r = WithSequence(Sample(3), 77);
  PEXPECT_EQ(EncodeRecord(r, Span<std::uint8_t>(bytes)), Status::kOk);
  PEXPECT_EQ(bytes[0], 'P');
  PEXPECT_EQ(bytes[3], 'L');
  const Result<CalibrationRecord> back = DecodeRecord(Span<const std::uint8_t>(bytes));
  PASSERT_TRUE(back.ok());
  PEXPECT_TRUE(*back == r);
  // The transform comes back as the calibration's.
  const Transform<double> t = RecordTransform<double>(*back);
  PEXPECT_NEAR(t.translation.x(), 37.5, 1e-12);
  PEXPECT_NEAR(t.rotation(0, 0), std::cos(0.6), 1e-12);
}

PTEST(Record, MakeRecordKeepsTheCalibration) {
  Calibration<float> c;
  c.flange_T_sensor.rotation = Eigen::AngleAxisf(0.3f, Vec3<float>(0, 1, 0)).toRotationMatrix();
  c.flange_T_sensor.translation = Vec3<float>(1, 2, 3);
  c.rotation_sigma = Vec3<float>(1e-5f, 2e-5f, 3e-5f);
  c.captures = 70;
  c.station_count = 2;
  const CalibrationRecord r = MakeRecord(c, 700, 5);
  PEXPECT_TRUE(r.scalar == ScalarKind::kFloat);
  PEXPECT_EQ(r.stations, 2u);
  PEXPECT_EQ(r.profiles_rejected, 5u);
  const Transform<float> t = RecordTransform<float>(r);
  PEXPECT_NEAR(static_cast<double>(t.rotation(0, 2)), std::sin(0.3), 1e-6);
  PEXPECT_NEAR(static_cast<double>(t.translation.z()), 3.0, 1e-6);
}

// A float calibration's values reach the record's doubles exactly, as the
// conversion gives them: zeros of either sign, subnormals, the largest
// float, infinity, NaN.
PTEST(Record, MakeRecordFromFloatIsExact) {
  const float values[] = {0.0f, -0.0f, 1e-40f, -1e-45f, 1.17549435e-38f, 3.4028235e38f, -2.5f, 1e-7f,
                          std::numeric_limits<float>::infinity(), std::numeric_limits<float>::quiet_NaN()};
  for (const float v : values) {
    Calibration<float> c;
    c.flange_T_sensor.translation = Vec3<float>(v, -v, 1.0f);
    c.rotation_sigma = Vec3<float>(v, 0.5f, 0.25f);
    c.residual_rms = v;
    const CalibrationRecord r = MakeRecord(c, 1, 0);
    for (const auto& [got, want] : {std::pair<double, float>{r.translation_mm[0], v}, {r.translation_mm[1], -v},
                                    {r.rotation_sigma_rad[0], v}, {r.residual_rms_mm, v}}) {
      const double expected = static_cast<double>(want);
      std::uint64_t a = 0, b = 0;
      std::memcpy(&a, &got, sizeof a);
      std::memcpy(&b, &expected, sizeof b);
      PEXPECT_EQ(a, b);
    }
  }
}

PTEST(Record, EncodeRefusesInvalidRecords) {
  std::uint8_t bytes[kRecordBytes];
  std::uint8_t short_buffer[kRecordBytes - 1];
  PEXPECT_EQ(EncodeRecord(Sample(1), Span<std::uint8_t>(short_buffer)), Status::kBadInput);
  CalibrationRecord r = Sample(1);
  r.translation_mm[1] = std::nan("");
  PEXPECT_EQ(EncodeRecord(r, Span<std::uint8_t>(bytes)), Status::kBadInput);
  r = Sample(1);
  r.quaternion_wxyz[0] = 2.0;
  PEXPECT_EQ(EncodeRecord(r, Span<std::uint8_t>(bytes)), Status::kBadInput);
  r = Sample(1);
  r.translation_sigma_mm[0] = -1.0;
  PEXPECT_EQ(EncodeRecord(r, Span<std::uint8_t>(bytes)), Status::kBadInput);
  r = Sample(1);
  r.translation_sigma_mm[0] = -1e-310;  // below zero, however little
  PEXPECT_EQ(EncodeRecord(r, Span<std::uint8_t>(bytes)), Status::kBadInput);
  r.translation_sigma_mm[0] = -0.0;  // zero
  PEXPECT_EQ(EncodeRecord(r, Span<std::uint8_t>(bytes)), Status::kOk);
  r.translation_mm[0] = 1e308;  // finite, far beyond float
  PEXPECT_EQ(EncodeRecord(r, Span<std::uint8_t>(bytes)), Status::kOk);
  r = Sample(1);
  r.residual_rms_mm = HUGE_VAL;
  PEXPECT_EQ(EncodeRecord(r, Span<std::uint8_t>(bytes)), Status::kBadInput);
  r = Sample(1);
  r.scalar = static_cast<ScalarKind>(2);
  PEXPECT_EQ(EncodeRecord(r, Span<std::uint8_t>(bytes)), Status::kBadInput);
  r = Sample(1);
  r.stations = r.captures + 1;
  PEXPECT_EQ(EncodeRecord(r, Span<std::uint8_t>(bytes)), Status::kBadInput);
}

// Rewrites the CRC so that only the field under test is wrong.
void Reseal(std::uint8_t* bytes) {
  const std::uint32_t crc = Crc32(Span<const std::uint8_t>(bytes, kRecordBytes - 4));
  for (int i = 0; i < 4; ++i) bytes[kRecordBytes - 4 + i] = static_cast<std::uint8_t>(crc >> (8 * i));
}

PTEST(Record, DecodeRefusesAnythingButAValidRecord) {
  std::uint8_t good[kRecordBytes];
  PEXPECT_EQ(EncodeRecord(Sample(2), Span<std::uint8_t>(good)), Status::kOk);
  std::uint8_t bytes[kRecordBytes];
  PEXPECT_EQ(DecodeRecord(Span<const std::uint8_t>(good, kRecordBytes - 1)).status(), Status::kBadInput);
  std::memset(bytes, 0xFF, sizeof bytes);
  PEXPECT_EQ(DecodeRecord(Span<const std::uint8_t>(bytes)).status(), Status::kNotFound);
  std::memset(bytes, 0x00, sizeof bytes);
  PEXPECT_EQ(DecodeRecord(Span<const std::uint8_t>(bytes)).status(), Status::kBadInput);
  // Each header field, the reserved bytes and the values, resealed.
  const struct {
    std::size_t offset;
    std::uint8_t value;
  } edits[] = {{0, 'X'}, {4, 2}, {6, 151}, {12, 5}, {13, 1}, {23, 0x7F} /* quaternion w huge */,
               {79, 0xBF} /* rotation sigma negative */, {127, 0xFF} /* residual negative */};
  for (const auto& e : edits) {
    std::memcpy(bytes, good, sizeof bytes);
    bytes[e.offset] = e.value;
    Reseal(bytes);
    PEXPECT_EQ(DecodeRecord(Span<const std::uint8_t>(bytes)).status(), Status::kBadInput);
  }
  // stations > captures.
  std::memcpy(bytes, good, sizeof bytes);
  bytes[132] = 0xFF;
  Reseal(bytes);
  PEXPECT_EQ(DecodeRecord(Span<const std::uint8_t>(bytes)).status(), Status::kBadInput);
  // A CRC that does not match.
  std::memcpy(bytes, good, sizeof bytes);
  bytes[kRecordBytes - 1] ^= 0x01;
  PEXPECT_EQ(DecodeRecord(Span<const std::uint8_t>(bytes)).status(), Status::kBadInput);
}

PTEST(RecordStore, SavesAlternateSlotsAndLoadTheNewest) {
  std::uint8_t memory[kMemory];
  sim::SimNvStore flash(Span<std::uint8_t>(memory), kSector);
  RecordStore store(flash);
  PEXPECT_EQ(store.slot_bytes(), 3 * kSector);
  PEXPECT_EQ(store.Load().status(), Status::kNotFound);
  for (int k = 1; k <= 5; ++k) {
    CalibrationRecord r = Sample(k);
    PEXPECT_EQ(store.Save(&r), Status::kOk);
    PEXPECT_EQ(r.sequence, static_cast<std::uint32_t>(k));
    const Result<CalibrationRecord> back = store.Load();
    PASSERT_TRUE(back.ok());
    PEXPECT_TRUE(*back == r);
    // Odd saves land in slot A, even ones in slot B.
    PEXPECT_EQ(DecodeRecord(Span<const std::uint8_t>(memory + (k % 2 == 1 ? 0 : 3 * kSector), kRecordBytes))
                   ->sequence,
               static_cast<std::uint32_t>(k));
  }
  // A store too small for two slots is refused.
  std::uint8_t tiny[256];
  sim::SimNvStore small_flash(Span<std::uint8_t>(tiny), 128);
  RecordStore small_store(small_flash);
  CalibrationRecord r = Sample(1);
  PEXPECT_EQ(small_store.slot_bytes(), 0u);
  PEXPECT_EQ(small_store.Save(&r), Status::kBadInput);
  PEXPECT_EQ(small_store.Load().status(), Status::kBadInput);
  // A record Encode refuses is not written.
  r.quaternion_wxyz[1] = 1.0;
  PEXPECT_EQ(store.Save(&r), Status::kBadInput);
  PEXPECT_EQ(store.Load()->sequence, 5u);
}

PTEST(RecordStore, SequenceNumbersWrapAround) {
  std::uint8_t memory[kMemory];
  sim::SimNvStore flash(Span<std::uint8_t>(memory), kSector);
  std::uint8_t bytes[kRecordBytes];
  PEXPECT_EQ(EncodeRecord(WithSequence(Sample(1), 0xFFFFFFFFu), Span<std::uint8_t>(bytes)), Status::kOk);
  PEXPECT_EQ(flash.Program(0, Span<const std::uint8_t>(bytes)), Status::kOk);
  RecordStore store(flash);
  CalibrationRecord r = Sample(2);
  PEXPECT_EQ(store.Save(&r), Status::kOk);
  PEXPECT_EQ(r.sequence, 0u);
  PEXPECT_EQ(store.Load()->sequence, 0u);
  PEXPECT_TRUE(*store.Load() == r);
}

// What Load may return after a fault: exactly one of the allowed records
// (or none where no record was allowed), never anything else.
bool LoadsOneOf(RecordStore& store, const CalibrationRecord* a, const CalibrationRecord* b) {
  const Result<CalibrationRecord> got = store.Load();
  if (!got.ok()) return got.status() == Status::kNotFound && (a == nullptr || b == nullptr);
  return (a != nullptr && *got == *a) || (b != nullptr && *got == *b);
}

// After a fault the next save must succeed and be the one loaded.
bool Recovers(RecordStore& store, int k) {
  CalibrationRecord r = Sample(k);
  if (store.Save(&r) != Status::kOk) return false;
  const Result<CalibrationRecord> got = store.Load();
  return got.ok() && *got == r;
}

// Every point at which power can fail during the save that follows
// `existing` saves: each of the slot's erases cut at every byte, the program
// cut at every byte and, inside that byte, after every bit.
std::size_t TearEverywhere(int existing) {
  std::uint8_t memory[kMemory];
  std::uint8_t snapshot[kMemory];
  sim::SimNvStore flash(Span<std::uint8_t>(memory), kSector);
  RecordStore store(flash);
  CalibrationRecord previous;
  for (int k = 1; k <= existing; ++k) {
    previous = Sample(k);
    PEXPECT_EQ(store.Save(&previous), Status::kOk);
  }
  std::memcpy(snapshot, memory, kMemory);
  const CalibrationRecord* before = existing > 0 ? &previous : nullptr;
  const CalibrationRecord next = WithSequence(Sample(existing + 1), static_cast<std::uint32_t>(existing + 1));
  const std::size_t erases = store.slot_bytes() / kSector;
  std::size_t cases = 0;
  std::size_t failures = 0;
  for (std::size_t op = 0; op <= erases; ++op) {
    const bool is_program = op == erases;
    const std::size_t bytes = is_program ? kRecordBytes : kSector;
    for (std::size_t at = 0; at < bytes; ++at) {
      for (int bits = 0; bits < (is_program ? 8 : 1); ++bits) {
        std::memcpy(memory, snapshot, kMemory);
        flash.TearAfter(op, at, static_cast<std::uint8_t>((1u << bits) - 1u));
        CalibrationRecord attempt = Sample(existing + 1);
        const Status st = store.Save(&attempt);
        const bool ok = st == Status::kDeviceError && LoadsOneOf(store, before, &next) &&
                        Recovers(store, existing + 2);
        if (!ok) ++failures;
        ++cases;
      }
    }
  }
  PEXPECT_EQ(failures, 0u);
  return cases;
}

PTEST(RecordStore, PowerLossAtAnyByteOfAnySaveKeepsAValidRecord) {
  std::size_t cases = 0;
  for (int existing = 0; existing <= 2; ++existing) cases += TearEverywhere(existing);
  std::printf("record store: %u torn-save cases (erase and program, first, second and third save)\n",
              static_cast<unsigned>(cases));
  PEXPECT_EQ(cases, 3u * (3 * kSector + 8 * kRecordBytes));
}

// A store holding two saved records (first in slot A, second in slot B) and
// a snapshot of its flash to restore before each fault.
struct TwoRecords {
  std::uint8_t memory[kMemory];
  std::uint8_t snapshot[kMemory];
  sim::SimNvStore flash{Span<std::uint8_t>(memory), kSector};
  RecordStore store{flash};
  CalibrationRecord first = Sample(1);
  CalibrationRecord second = Sample(2);
  std::size_t slot = 0;

  TwoRecords() {
    PEXPECT_EQ(store.Save(&first), Status::kOk);
    PEXPECT_EQ(store.Save(&second), Status::kOk);
    std::memcpy(snapshot, memory, kMemory);
    slot = store.slot_bytes();
  }
  void Restore() { std::memcpy(memory, snapshot, kMemory); }
};

PTEST(RecordStore, AnySingleBitFlipLoadsTheNewOrThePreviousRecord) {
  TwoRecords t;
  const std::size_t slot = t.slot;
  std::size_t cases = 0;
  std::size_t failures = 0;
  for (std::size_t offset = 0; offset < 2 * slot; ++offset) {
    for (int bit = 0; bit < 8; ++bit) {
      t.Restore();
      t.flash.FlipBit(offset, bit);
      // A flip inside the newest record (slot B) must fall back to the first.
      const bool in_newest = offset >= slot && offset < slot + kRecordBytes;
      const CalibrationRecord& expected = in_newest ? t.first : t.second;
      if (!LoadsOneOf(t.store, &expected, &expected) || !Recovers(t.store, 3)) ++failures;
      ++cases;
    }
  }
  std::printf("record store: %u single-bit-flip cases\n", static_cast<unsigned>(cases));
  PEXPECT_EQ(failures, 0u);
  PEXPECT_EQ(cases, 2 * slot * 8);
}

PTEST(RecordStore, BlankOrZeroedSlotsFallBackOrReportNone) {
  TwoRecords t;
  const std::size_t slot = t.slot;
  for (std::uint8_t fill : {std::uint8_t{0xFF}, std::uint8_t{0x00}}) {
    for (int which = 0; which < 3; ++which) {  // slot A, slot B, both
      t.Restore();
      if (which != 1) t.flash.Fill(0, slot, fill);
      if (which != 0) t.flash.Fill(slot, slot, fill);
      const Result<CalibrationRecord> got = t.store.Load();
      if (which == 2) {
        PEXPECT_EQ(got.status(), Status::kNotFound);
      } else {
        PEXPECT_TRUE(got.ok() && *got == (which == 0 ? t.second : t.first));
      }
      PEXPECT_TRUE(Recovers(t.store, 3));
    }
  }
}

}  // namespace
}  // namespace planecal
