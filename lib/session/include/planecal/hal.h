/// \file
/// The hardware abstraction: laser head, robot pose feed, clock, flash store.
///
/// Each interface is a small class in the non-virtual-interface form: the
/// public call is what firmware and the session use, the private Do* is what
/// a backend implements. Every call returns a Status; backends map their own
/// failures onto kDeviceError (the device failed) or kUnavailable (nothing
/// ready yet, try again). The destructors are protected and non-virtual: the
/// session never owns or deletes a device.
#pragma once

#include <cstddef>
#include <cstdint>

#include "planecal/config.h"
#include "planecal/geometry.h"
#include "planecal/profile_point.h"
#include "planecal/span.h"
#include "planecal/status.h"

namespace planecal {

/// What a laser head says about the profile it wrote.
struct ProfileFrame {
  std::int64_t t_us = 0;    ///< exposure time on the clock the pose feed uses
  std::size_t count = 0;    ///< points written to the caller's span
};

/// The laser line profiler, as the session reads it. A port implements the
/// private DoReadProfile; calls come from the thread that runs the session.
template <typename S>
class LaserHead {
 public:
  /// Reads the next profile into points (invalid points as NaN).
  /// @returns
  /// - kOk: *frame filled.
  /// - kUnavailable: no profile is ready.
  /// - kCapacityExceeded: the profile has more points than the span (it is
  ///   dropped, nothing is written past the span).
  /// - kDeviceError: the device failed.
  [[nodiscard]] Status ReadProfile(Span<ProfilePoint<S>> points, ProfileFrame* frame) {
    return DoReadProfile(points, frame);
  }

 protected:
  LaserHead() = default;
  ~LaserHead() = default;
  LaserHead(const LaserHead&) = default;  ///< implementations only
  LaserHead& operator=(const LaserHead&) = default;  ///< implementations only

 private:
  virtual Status DoReadProfile(Span<ProfilePoint<S>> points, ProfileFrame* frame) = 0;
};

/// One sample of the robot's pose stream: a Cartesian flange pose or the
/// joint angles (rad) that the session turns into one through its DH table.
enum class PoseKind : std::uint8_t { kCartesian, kJoints };

/// One timestamped sample of the robot's pose stream.
template <typename S>
struct PoseSample {
  std::int64_t t_us = 0;                 ///< on the clock that stamps profiles
  PoseKind kind = PoseKind::kCartesian;  ///< which of the two fields below holds the sample
  Transform<S> base_T_flange;      ///< kCartesian
  S joints[kMaxDhJoints] = {};     ///< kJoints: joint_count angles
  std::size_t joint_count = 0;     ///< kJoints: angles in joints, at most kMaxDhJoints
};

/// The robot controller's pose stream, as the session reads it. A port
/// implements the private DoReadSample.
template <typename S>
class PoseFeed {
 public:
  /// Reads the next sample.
  /// @returns
  /// - kOk: *sample filled.
  /// - kUnavailable: none is ready.
  /// - kDeviceError: the device failed.
  [[nodiscard]] Status ReadSample(PoseSample<S>* sample) { return DoReadSample(sample); }

 protected:
  PoseFeed() = default;
  ~PoseFeed() = default;
  PoseFeed(const PoseFeed&) = default;  ///< implementations only
  PoseFeed& operator=(const PoseFeed&) = default;  ///< implementations only

 private:
  virtual Status DoReadSample(PoseSample<S>* sample) = 0;
};

/// The time base shared by the laser head and the pose feed.
class Clock {
 public:
  /// Microseconds on the clock that stamps profiles and poses.
  /// @returns
  /// - kOk: *t_us set.
  /// - kDeviceError: the clock failed.
  [[nodiscard]] Status Now(std::int64_t* t_us) { return DoNow(t_us); }

 protected:
  Clock() = default;
  ~Clock() = default;
  Clock(const Clock&) = default;  ///< implementations only
  Clock& operator=(const Clock&) = default;  ///< implementations only

 private:
  virtual Status DoNow(std::int64_t* t_us) = 0;
};

/// A region of NOR flash: erased bytes read 0xFF, programming only clears
/// bits, erasing works on whole sectors.
class NvStore {
 public:
  std::size_t size() const { return DoSize(); }                ///< bytes in the region
  std::size_t sector_size() const { return DoSectorSize(); }  ///< bytes an Erase clears
  /// Reads out.size() bytes at offset.
  /// @returns
  /// - kOk: out filled.
  /// - kBadInput: the range leaves the region.
  /// - kDeviceError: the device failed.
  [[nodiscard]] Status Read(std::size_t offset, Span<std::uint8_t> out) { return DoRead(offset, out); }
  /// Erases the sector that starts at offset.
  /// @returns
  /// - kOk: the sector reads 0xFF.
  /// - kBadInput: an offset that is not a sector start inside the region.
  /// - kDeviceError: the device failed.
  [[nodiscard]] Status Erase(std::size_t offset) { return DoErase(offset); }
  /// Programs data at offset (bits can only go from 1 to 0).
  /// @returns
  /// - kOk: programmed.
  /// - kBadInput: the range leaves the region.
  /// - kDeviceError: the device failed.
  [[nodiscard]] Status Program(std::size_t offset, Span<const std::uint8_t> data) { return DoProgram(offset, data); }

 protected:
  NvStore() = default;
  ~NvStore() = default;
  NvStore(const NvStore&) = default;  ///< implementations only
  NvStore& operator=(const NvStore&) = default;  ///< implementations only

 private:
  virtual std::size_t DoSize() const = 0;
  virtual std::size_t DoSectorSize() const = 0;
  virtual Status DoRead(std::size_t offset, Span<std::uint8_t> out) = 0;
  virtual Status DoErase(std::size_t offset) = 0;
  virtual Status DoProgram(std::size_t offset, Span<const std::uint8_t> data) = 0;
};

}  // namespace planecal
