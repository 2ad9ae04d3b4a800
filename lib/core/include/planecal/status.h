/// \file
/// Status codes and Result<T>: the one error vocabulary of planecal.
#pragma once

#include <cstdint>

#include "planecal/assert.h"

namespace planecal {

/// Every fallible call returns one of these. The names of the calibration
/// outcomes match the error codes of the session-format contract. The type
/// is [[nodiscard]]: no call site drops a status by accident; a deliberate
/// drop says so with static_cast<void>(...).
enum class [[nodiscard]] Status : std::uint8_t {
  kOk = 0,
  kBadInput,                ///< malformed or non-finite input
  kTooFewPoints,            ///< a profile has too few valid points for a line
  kTooFewInliers,           ///< a robust fit left too few points on the line
  kTooFewProfiles,          ///< not enough accepted data to calibrate
  kDegenerateTranslations,  ///< translations at an orientation group are too few or coplanar
  kDegenerateOrientations,  ///< plate normals in the flange frame span < 3 directions
  kDegenerateRotations,     ///< the wrist never rotated enough to fix the translation
  kCapacityExceeded,        ///< a compile-time capacity ran out
  kNotConverged,            ///< the refinement stopped at its iteration cap or diverged
  kDeviceError,             ///< a HAL backend failed
  kUnavailable,             ///< no data right now (try again later)
  kNotFound,                ///< nothing stored
  kWeakGeometry,            ///< the motion determines the result, but a one-sigma exceeds its tolerance
  kInconsistentData,        ///< the captures disagree far beyond the noise their own line fits show
  kAmbiguous,               ///< a profile shows two competing lines (or a line plus a step), none dominant
};

/// The contract's snake_case name of a status ("ok", "bad_input", ...).
/// Never returns null.
const char* StatusName(Status status);

/// A value or the status that explains why there is none. T must be default
/// constructible (a failed result holds a default T that is never handed
/// out). Misuse is a programmer error, asserted in debug builds: building a
/// failed result from Status::kOk, and reading the value of a failed one.
template <typename T>
class [[nodiscard]] Result {
 public:
  /// A successful result holding value.
  Result(const T& value) : status_(Status::kOk), value_(value) {}  // NOLINT: implicit by design
  /// A failed result; status is not Status::kOk (asserted in debug builds).
  Result(Status status) : status_(status), value_() {  // NOLINT: implicit by design
    PLANECAL_DEBUG_ASSERT(status != Status::kOk);
  }

  /// True when the result holds a value.
  bool ok() const { return status_ == Status::kOk; }
  /// Status::kOk, or why there is no value.
  Status status() const { return status_; }
  /// The value; ok() (asserted in debug builds).
  const T& value() const {
    PLANECAL_DEBUG_ASSERT(ok());
    return value_;
  }
  /// The value, writable; ok() (asserted in debug builds).
  T& value() {
    PLANECAL_DEBUG_ASSERT(ok());
    return value_;
  }
  /// The value when ok(), otherwise fallback.
  T value_or(const T& fallback) const { return ok() ? value_ : fallback; }
  /// The value, as value().
  const T& operator*() const { return value(); }
  /// Member access to the value, as value().
  const T* operator->() const { return &value(); }

 private:
  Status status_;
  T value_;
};

}  // namespace planecal
