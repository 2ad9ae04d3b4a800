/// \file
/// The calibration record: what firmware keeps of a calibration across power
/// cycles, in a versioned little-endian layout with a CRC-32, stored in two
/// slots (A/B) of an NvStore so that a write cut short by power loss never
/// costs the previous record.
///
/// Layout of format 1 (kRecordBytes = 152, all fields little-endian):
///   0  u32  magic "PCAL" (0x4C414350)
///   4  u16  format version (1)
///   6  u16  record length in bytes, CRC included (152)
///   8  u32  sequence number (serial arithmetic: newer when (int32)(a - b) > 0)
///  12  u8   scalar the solve ran in: 4 = float, 8 = double
///  13  u8x3 reserved, zero
///  16  f64x4 flange_T_sensor rotation as a unit quaternion w, x, y, z
///  48  f64x3 flange_T_sensor translation, mm
///  72  f64x3 rotation one-sigma, rad (small rotation about the flange axes)
///  96  f64x3 translation one-sigma, mm
/// 120  f64  residual RMS, mm
/// 128  u32x5 captures, stations, iterations, profiles used, profiles rejected
/// 148  u32  CRC-32 (IEEE 802.3, reflected, as zlib's crc32) of bytes 0..147
#pragma once

#include <cstddef>
#include <cstdint>

#include "planecal/engine.h"
#include "planecal/hal.h"
#include "planecal/span.h"
#include "planecal/status.h"

namespace planecal {

inline constexpr std::size_t kRecordBytes = 152;   ///< bytes of an encoded record, CRC included
inline constexpr std::uint16_t kRecordFormat = 1;  ///< the layout version this library writes and reads

/// The scalar type a calibration was computed in.
enum class ScalarKind : std::uint8_t { kFloat = 4, kDouble = 8 };

/// What a record holds, decoded (see the layout above).
struct CalibrationRecord {
  std::uint32_t sequence = 0;                        ///< assigned by RecordStore::Save
  ScalarKind scalar = ScalarKind::kDouble;           ///< the scalar the solve ran in
  double quaternion_wxyz[4] = {1.0, 0.0, 0.0, 0.0};  ///< flange_T_sensor rotation, unit
  double translation_mm[3] = {};                     ///< flange_T_sensor translation
  double rotation_sigma_rad[3] = {};                 ///< one sigma, small rotation about the flange axes
  double translation_sigma_mm[3] = {};               ///< one sigma
  double residual_rms_mm = 0.0;                      ///< point-to-plane RMS of the solve
  std::uint32_t captures = 0;                        ///< captures used
  std::uint32_t stations = 0;                        ///< plate placements (<= captures)
  std::uint32_t iterations = 0;                      ///< refinement iterations
  std::uint32_t profiles_used = 0;                   ///< the session's used profiles
  std::uint32_t profiles_rejected = 0;               ///< the session's rejected profiles
};

/// Field by field equality (exact, bit for bit on the doubles' values).
bool operator==(const CalibrationRecord& a, const CalibrationRecord& b);
/// Not operator==.
inline bool operator!=(const CalibrationRecord& a, const CalibrationRecord& b) { return !(a == b); }

/// The record of a calibration; the profile counts are the session's.
template <typename S>
CalibrationRecord MakeRecord(const Calibration<S>& calibration, std::uint32_t profiles_used,
                             std::uint32_t profiles_rejected);

/// flange_T_sensor of a record (a record that decoded is always valid).
template <typename S>
Transform<S> RecordTransform(const CalibrationRecord& record);

/// CRC-32 of data, continuing from crc (0 to start).
std::uint32_t Crc32(Span<const std::uint8_t> data, std::uint32_t crc = 0);

/// Writes the record's kRecordBytes into out.
/// @returns
/// - kOk: out starts with the encoded record.
/// - kBadInput: out is shorter than kRecordBytes, a value is not finite, a
///   sigma or the RMS is negative, the quaternion is off unit norm by more
///   than 1e-6, the scalar is neither float nor double, or stations exceed
///   captures.
Status EncodeRecord(const CalibrationRecord& record, Span<std::uint8_t> out);

/// Reads a record from the first kRecordBytes of in.
/// @returns
/// - the record.
/// - kNotFound: those bytes are all 0xFF (an erased slot).
/// - kBadInput: anything else that is not a valid format-1 record (too
///   short, wrong magic, version or length, CRC mismatch, nonzero reserved
///   bytes, or a value EncodeRecord would refuse).
Result<CalibrationRecord> DecodeRecord(Span<const std::uint8_t> in);

/// Two record slots at the start of an NvStore: slot A at offset 0, slot B
/// right after it, each a whole number of sectors holding kRecordBytes. A
/// save goes to the slot that does not hold the newest valid record, so the
/// newest valid record is never erased before its successor is complete.
class RecordStore {
 public:
  /// A store over the start of store (which must outlive it).
  explicit RecordStore(NvStore& store) : store_(store) {}

  /// Bytes of one slot (whole sectors); 0 when the store cannot hold two.
  std::size_t slot_bytes() const;

  /// The newest valid record.
  /// @returns
  /// - the record.
  /// - kNotFound: neither slot holds one.
  /// - kBadInput: the store is too small for two slots.
  /// - kDeviceError: a read failed.
  Result<CalibrationRecord> Load();

  /// Writes record with sequence = (newest valid sequence) + 1 (1 when there
  /// is none) into the other slot, reads it back and compares; on success
  /// record->sequence holds the new number.
  /// @returns
  /// - kOk: saved and read back.
  /// - kBadInput: a record EncodeRecord refuses, or a store too small for
  ///   two slots.
  /// - kDeviceError: an erase or program failed or the read-back differs
  ///   (the previous record is still the one Load returns).
  Status Save(CalibrationRecord* record);

 private:
  Status Newest(std::size_t slot, CalibrationRecord* newest, std::size_t* index);

  NvStore& store_;
};

}  // namespace planecal
