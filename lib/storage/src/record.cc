// The calibration record: encoding, CRC-32 and the A/B slot store.
#include "planecal/record.h"

#include "planecal/assert.h"

#include <cmath>
#include <cstring>

namespace planecal {
namespace {

constexpr std::uint32_t kMagic = 0x4C414350u;  // "PCAL" little-endian
constexpr std::size_t kCrcOffset = kRecordBytes - 4;

// The CRC-32 table for four bits at a time, built at compile time (no
// static constructor): 64 bytes of flash instead of a byte table's 1,024,
// two lookups a byte (records are 152 bytes and rarely written).
struct CrcTable {
  std::uint32_t entry[16];
};
constexpr CrcTable MakeCrcTable() {
  CrcTable t{};
  for (std::uint32_t i = 0; i < 16; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 4; ++k) c = (c & 1u) != 0 ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    t.entry[i] = c;
  }
  return t;
}
constexpr CrcTable kCrcTable = MakeCrcTable();

// Little-endian writing and reading at a moving offset.
class Writer {
 public:
  explicit Writer(std::uint8_t* out) : out_(out) {}
  void U8(std::uint8_t v) { out_[at_++] = v; }
  void U16(std::uint16_t v) {
    for (int i = 0; i < 2; ++i) U8(static_cast<std::uint8_t>(v >> (8 * i)));
  }
  void U32(std::uint32_t v) {
    for (int i = 0; i < 4; ++i) U8(static_cast<std::uint8_t>(v >> (8 * i)));
  }
  void F64(double v) {
    std::uint64_t bits = 0;
    static_assert(sizeof bits == sizeof v, "IEEE 754 binary64 expected");
    std::memcpy(&bits, &v, sizeof bits);
    for (int i = 0; i < 8; ++i) U8(static_cast<std::uint8_t>(bits >> (8 * i)));
  }
  std::size_t at() const { return at_; }

 private:
  std::uint8_t* out_;
  std::size_t at_ = 0;
};

class Reader {
 public:
  explicit Reader(const std::uint8_t* in) : in_(in) {}
  std::uint8_t U8() { return in_[at_++]; }
  std::uint16_t U16() {
    std::uint16_t v = 0;
    for (int i = 0; i < 2; ++i) v = static_cast<std::uint16_t>(v | (static_cast<std::uint16_t>(U8()) << (8 * i)));
    return v;
  }
  std::uint32_t U32() {
    std::uint32_t v = 0;
    for (int i = 0; i < 4; ++i) v |= static_cast<std::uint32_t>(U8()) << (8 * i);
    return v;
  }
  double F64() {
    std::uint64_t bits = 0;
    for (int i = 0; i < 8; ++i) bits |= static_cast<std::uint64_t>(U8()) << (8 * i);
    double v = 0.0;
    std::memcpy(&v, &bits, sizeof v);
    return v;
  }

 private:
  const std::uint8_t* in_;
  std::size_t at_ = 0;
};

// The checks read a double's bits, and the quaternion's norm is taken in
// float: a float firmware links no double arithmetic for its records.
std::uint64_t BitsOf(double v) {
  std::uint64_t bits = 0;
  std::memcpy(&bits, &v, sizeof bits);
  return bits;
}
bool Finite(double v) { return ((BitsOf(v) >> 52) & 0x7FFu) != 0x7FFu; }
bool NonNegative(const double* v, int n) {
  for (int i = 0; i < n; ++i) {
    const std::uint64_t bits = BitsOf(v[i]);
    if (!Finite(v[i]) || ((bits >> 63) != 0 && (bits << 1) != 0)) return false;  // -0 passes, as 0 does
  }
  return true;
}

// A float's value as a double, from its bits: exact, as the conversion is,
// without the software double routines a Cortex-M links for it (their
// library object is a kilobyte of additions besides).
double DoubleOf(float f) {
  std::uint32_t b = 0;
  std::memcpy(&b, &f, sizeof b);
  const std::uint64_t sign = static_cast<std::uint64_t>(b >> 31) << 63;
  const std::uint32_t exponent = (b >> 23) & 0xFFu;
  std::uint64_t mantissa = b & 0x7FFFFFu;
  std::uint64_t bits = sign;
  if (exponent == 0xFFu) {
    bits |= (std::uint64_t{0x7FF} << 52) | (mantissa << 29);  // infinity, NaN
  } else if (exponent != 0) {
    bits |= (static_cast<std::uint64_t>(exponent + 896u) << 52) | (mantissa << 29);
  } else if (mantissa != 0) {  // subnormal: normalised, as double can
    std::uint64_t shift = 0;
    for (; (mantissa & 0x800000u) == 0; mantissa <<= 1) ++shift;
    bits |= ((897u - shift) << 52) | ((mantissa & 0x7FFFFFu) << 29);
  }
  double d = 0.0;
  std::memcpy(&d, &bits, sizeof d);
  return d;
}

// A value of S for the record's double fields (double: itself).
double RecordValue(float v) { return DoubleOf(v); }
double RecordValue(double v) { return v; }

// The checks EncodeRecord and DecodeRecord share. The quaternion's norm
// within 2e-6 of 1 (its components rounded to float move it by at most
// 5e-7).
bool Valid(const CalibrationRecord& r) {
  if (r.scalar != ScalarKind::kFloat && r.scalar != ScalarKind::kDouble) return false;
  float norm2 = 0.0f;
  for (double q : r.quaternion_wxyz) {
    if (!Finite(q)) return false;
    const float qf = static_cast<float>(q);
    norm2 += qf * qf;
  }
  if (!(std::fabs(norm2 - 1.0f) <= 2e-6f)) return false;
  for (double t : r.translation_mm) {
    if (!Finite(t)) return false;
  }
  return NonNegative(r.rotation_sigma_rad, 3) && NonNegative(r.translation_sigma_mm, 3) &&
         NonNegative(&r.residual_rms_mm, 1) && r.stations <= r.captures;
}

bool Erased(const std::uint8_t* bytes, std::size_t count) {
  for (std::size_t i = 0; i < count; ++i) {
    if (bytes[i] != 0xFF) return false;
  }
  return true;
}

bool Same(const double* a, const double* b, int n) {
  for (int i = 0; i < n; ++i) {
    if (!(a[i] == b[i])) return false;
  }
  return true;
}

// Newer in serial-number arithmetic (wraps after 2^32 saves).
bool Newer(std::uint32_t a, std::uint32_t b) { return static_cast<std::int32_t>(a - b) > 0; }

}  // namespace

bool operator==(const CalibrationRecord& a, const CalibrationRecord& b) {
  return a.sequence == b.sequence && a.scalar == b.scalar && Same(a.quaternion_wxyz, b.quaternion_wxyz, 4) &&
         Same(a.translation_mm, b.translation_mm, 3) && Same(a.rotation_sigma_rad, b.rotation_sigma_rad, 3) &&
         Same(a.translation_sigma_mm, b.translation_sigma_mm, 3) && a.residual_rms_mm == b.residual_rms_mm &&
         a.captures == b.captures && a.stations == b.stations && a.iterations == b.iterations &&
         a.profiles_used == b.profiles_used && a.profiles_rejected == b.profiles_rejected;
}

template <typename S>
CalibrationRecord MakeRecord(const Calibration<S>& c, std::uint32_t profiles_used, std::uint32_t profiles_rejected) {
  CalibrationRecord r;
  r.scalar = sizeof(S) == sizeof(float) ? ScalarKind::kFloat : ScalarKind::kDouble;
  // The quaternion in S (a float firmware then links one conversion from a
  // matrix, the engine's), normalised in S: a unit norm to S's rounding,
  // within the record's check.
  const Quat<S> q = Quat<S>(c.flange_T_sensor.rotation).normalized();
  r.quaternion_wxyz[0] = RecordValue(q.w());
  r.quaternion_wxyz[1] = RecordValue(q.x());
  r.quaternion_wxyz[2] = RecordValue(q.y());
  r.quaternion_wxyz[3] = RecordValue(q.z());
  for (int i = 0; i < 3; ++i) {
    r.translation_mm[i] = RecordValue(c.flange_T_sensor.translation[i]);
    r.rotation_sigma_rad[i] = RecordValue(c.rotation_sigma[i]);
    r.translation_sigma_mm[i] = RecordValue(c.translation_sigma[i]);
  }
  r.residual_rms_mm = RecordValue(c.residual_rms);
  r.captures = static_cast<std::uint32_t>(c.captures);
  r.stations = static_cast<std::uint32_t>(c.station_count);
  r.iterations = static_cast<std::uint32_t>(c.iterations);
  r.profiles_used = profiles_used;
  r.profiles_rejected = profiles_rejected;
  return r;
}

template <typename S>
Transform<S> RecordTransform(const CalibrationRecord& r) {
  const Quat<S> q(static_cast<S>(r.quaternion_wxyz[0]), static_cast<S>(r.quaternion_wxyz[1]),
                  static_cast<S>(r.quaternion_wxyz[2]), static_cast<S>(r.quaternion_wxyz[3]));
  Transform<S> t;
  t.rotation = q.normalized().toRotationMatrix();
  for (int i = 0; i < 3; ++i) t.translation(i) = static_cast<S>(r.translation_mm[i]);
  return t;
}

std::uint32_t Crc32(Span<const std::uint8_t> data, std::uint32_t crc) {
  crc = ~crc;
  for (std::uint8_t byte : data) {
    crc = kCrcTable.entry[(crc ^ byte) & 0xFu] ^ (crc >> 4);
    crc = kCrcTable.entry[(crc ^ (static_cast<std::uint32_t>(byte) >> 4)) & 0xFu] ^ (crc >> 4);
  }
  return ~crc;
}

Status EncodeRecord(const CalibrationRecord& r, Span<std::uint8_t> out) {
  if (out.size() < kRecordBytes || !Valid(r)) return Status::kBadInput;
  Writer w(out.data());
  w.U32(kMagic);
  w.U16(kRecordFormat);
  w.U16(static_cast<std::uint16_t>(kRecordBytes));
  w.U32(r.sequence);
  w.U8(static_cast<std::uint8_t>(r.scalar));
  for (int i = 0; i < 3; ++i) w.U8(0);
  for (double v : r.quaternion_wxyz) w.F64(v);
  for (double v : r.translation_mm) w.F64(v);
  for (double v : r.rotation_sigma_rad) w.F64(v);
  for (double v : r.translation_sigma_mm) w.F64(v);
  w.F64(r.residual_rms_mm);
  w.U32(r.captures);
  w.U32(r.stations);
  w.U32(r.iterations);
  w.U32(r.profiles_used);
  w.U32(r.profiles_rejected);
  PLANECAL_ASSERT(w.at() == kCrcOffset);
  w.U32(Crc32(Span<const std::uint8_t>(out.data(), kCrcOffset)));
  return Status::kOk;
}

Result<CalibrationRecord> DecodeRecord(Span<const std::uint8_t> in) {
  if (in.size() < kRecordBytes) return Status::kBadInput;
  if (Erased(in.data(), kRecordBytes)) return Status::kNotFound;
  Reader rd(in.data());
  if (rd.U32() != kMagic || rd.U16() != kRecordFormat || rd.U16() != kRecordBytes) return Status::kBadInput;
  Reader crc_reader(in.data() + kCrcOffset);
  if (crc_reader.U32() != Crc32(Span<const std::uint8_t>(in.data(), kCrcOffset))) return Status::kBadInput;
  CalibrationRecord r;
  r.sequence = rd.U32();
  r.scalar = static_cast<ScalarKind>(rd.U8());
  for (int i = 0; i < 3; ++i) {
    if (rd.U8() != 0) return Status::kBadInput;
  }
  for (double& v : r.quaternion_wxyz) v = rd.F64();
  for (double& v : r.translation_mm) v = rd.F64();
  for (double& v : r.rotation_sigma_rad) v = rd.F64();
  for (double& v : r.translation_sigma_mm) v = rd.F64();
  r.residual_rms_mm = rd.F64();
  r.captures = rd.U32();
  r.stations = rd.U32();
  r.iterations = rd.U32();
  r.profiles_used = rd.U32();
  r.profiles_rejected = rd.U32();
  if (!Valid(r)) return Status::kBadInput;
  return r;
}

std::size_t RecordStore::slot_bytes() const {
  const std::size_t sector = store_.sector_size();
  if (sector == 0) return 0;
  const std::size_t slot = (kRecordBytes + sector - 1) / sector * sector;
  return store_.size() / 2 >= slot ? slot : 0;
}

// The newest valid record and its slot. Returns kOk, kNotFound, kDeviceError.
Status RecordStore::Newest(std::size_t slot, CalibrationRecord* newest, std::size_t* index) {
  bool have = false;
  for (std::size_t s = 0; s < 2; ++s) {
    std::uint8_t bytes[kRecordBytes];
    if (store_.Read(s * slot, Span<std::uint8_t>(bytes)) != Status::kOk) return Status::kDeviceError;
    const Result<CalibrationRecord> r = DecodeRecord(Span<const std::uint8_t>(bytes));
    if (!r.ok()) continue;
    if (!have || Newer(r->sequence, newest->sequence)) {
      *newest = *r;
      *index = s;
    }
    have = true;
  }
  return have ? Status::kOk : Status::kNotFound;
}

Result<CalibrationRecord> RecordStore::Load() {
  const std::size_t slot = slot_bytes();
  if (slot == 0) return Status::kBadInput;
  CalibrationRecord newest;
  std::size_t index = 0;
  const Status st = Newest(slot, &newest, &index);
  if (st != Status::kOk) return st;
  return newest;
}

Status RecordStore::Save(CalibrationRecord* record) {
  const std::size_t slot = slot_bytes();
  if (slot == 0) return Status::kBadInput;
  // The target is the slot that does not hold the newest valid record.
  CalibrationRecord newest;
  std::size_t index = 1;
  const Status st = Newest(slot, &newest, &index);
  if (st == Status::kDeviceError) return st;
  const std::uint32_t sequence = st == Status::kOk ? newest.sequence + 1 : 1;
  const std::size_t target = 1 - index;
  CalibrationRecord out = *record;
  out.sequence = sequence;
  std::uint8_t bytes[kRecordBytes];
  if (EncodeRecord(out, Span<std::uint8_t>(bytes)) != Status::kOk) return Status::kBadInput;
  const std::size_t base = target * slot;
  for (std::size_t offset = 0; offset < slot; offset += store_.sector_size()) {
    if (store_.Erase(base + offset) != Status::kOk) return Status::kDeviceError;
  }
  if (store_.Program(base, Span<const std::uint8_t>(bytes)) != Status::kOk) return Status::kDeviceError;
  std::uint8_t check[kRecordBytes];
  if (store_.Read(base, Span<std::uint8_t>(check)) != Status::kOk ||
      std::memcmp(check, bytes, kRecordBytes) != 0) {
    return Status::kDeviceError;
  }
  record->sequence = sequence;
  return Status::kOk;
}

template CalibrationRecord MakeRecord<float>(const Calibration<float>&, std::uint32_t, std::uint32_t);
template CalibrationRecord MakeRecord<double>(const Calibration<double>&, std::uint32_t, std::uint32_t);
template Transform<float> RecordTransform<float>(const CalibrationRecord&);
template Transform<double> RecordTransform<double>(const CalibrationRecord&);

}  // namespace planecal
