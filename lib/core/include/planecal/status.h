/// \file
/// Status codes and Result<T>: the one error vocabulary of planecal.
#pragma once

#include <cstdint>

namespace planecal {

/// Every fallible call returns one of these. The names of the calibration
/// outcomes match the error codes of the session-format contract.
enum class Status : std::uint8_t {
  kOk = 0,
  kBadInput,                ///< malformed or non-finite input
  kTooFewPoints,            ///< a profile has too few valid points for a line
  kTooFewInliers,           ///< a robust fit left too few points on the line
  kTooFewProfiles,          ///< not enough accepted data to calibrate
  kDegenerateTranslations,  ///< translations at an orientation group are too few or coplanar
  kDegenerateOrientations,  ///< plate normals in the flange frame span < 3 directions
  kDegenerateRotations,     ///< the wrist never rotated enough to fix the translation
  kCapacityExceeded,        ///< a compile-time capacity ran out
  kNotConverged,            ///< an iterative solve hit its iteration cap
  kDeviceError,             ///< a HAL backend failed
  kUnavailable,             ///< no data right now (try again later)
  kNotFound,                ///< nothing stored
};

/// The contract's snake_case name of a status ("ok", "bad_input", ...).
/// Never returns null.
const char* StatusName(Status status);

/// A value or the status that explains why there is none. T must be default
/// constructible; value() of a failed result is the default value.
template <typename T>
class [[nodiscard]] Result {
 public:
  /// A successful result holding value.
  Result(const T& value) : status_(Status::kOk), value_(value) {}  // NOLINT: implicit by design
  /// A failed result; status should not be Status::kOk.
  Result(Status status) : status_(status), value_() {}            // NOLINT: implicit by design

  /// True when the result holds a value.
  bool ok() const { return status_ == Status::kOk; }
  /// Status::kOk, or why there is no value.
  Status status() const { return status_; }
  /// The value (the default value of T when !ok()).
  const T& value() const { return value_; }
  /// The value, writable.
  T& value() { return value_; }
  /// The value, as value().
  const T& operator*() const { return value_; }
  /// Member access to the value.
  const T* operator->() const { return &value_; }

 private:
  Status status_;
  T value_;
};

}  // namespace planecal
