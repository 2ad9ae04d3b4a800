// Scripted test doubles of the HAL: each plays back a caller-owned span of
// expected transactions and reports kUnavailable once it runs out, so a test
// states every interleaving and timing edge explicitly.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>

#include "planecal/hal.h"

namespace planecal::sim {

// One scripted profile: its timestamp and points, or the status the head
// reports instead (kDeviceError, kCapacityExceeded, kUnavailable).
template <typename S>
struct ScriptedProfile {
  std::int64_t t_us = 0;
  Span<const ProfilePoint<S>> points;
  Status status = Status::kOk;
};

template <typename S>
class ScriptedLaserHead final : public LaserHead<S> {
 public:
  explicit ScriptedLaserHead(Span<const ScriptedProfile<S>> script) : script_(script) {}
  // Lets the next `count` entries through (a test releases them step by step).
  void Release(std::size_t count) { released_ += count; }
  void ReleaseAll() { released_ = script_.size(); }
  std::size_t consumed() const { return next_; }

 private:
  Status DoReadProfile(Span<ProfilePoint<S>> points, ProfileFrame* frame) override {
    if (next_ >= script_.size() || next_ >= released_) return Status::kUnavailable;
    const ScriptedProfile<S>& entry = script_[next_++];
    if (entry.status != Status::kOk) return entry.status;
    if (entry.points.size() > points.size()) return Status::kCapacityExceeded;
    for (std::size_t i = 0; i < entry.points.size(); ++i) points[i] = entry.points[i];
    frame->t_us = entry.t_us;
    frame->count = entry.points.size();
    return Status::kOk;
  }

  Span<const ScriptedProfile<S>> script_;
  std::size_t next_ = 0;
  std::size_t released_ = 0;
};

// One scripted pose sample, or the status the feed reports instead.
template <typename S>
struct ScriptedSample {
  PoseSample<S> sample;
  Status status = Status::kOk;
};

template <typename S>
class ScriptedPoseFeed final : public PoseFeed<S> {
 public:
  explicit ScriptedPoseFeed(Span<const ScriptedSample<S>> script) : script_(script) {}
  void Release(std::size_t count) { released_ += count; }
  void ReleaseAll() { released_ = script_.size(); }
  std::size_t consumed() const { return next_; }

 private:
  Status DoReadSample(PoseSample<S>* sample) override {
    if (next_ >= script_.size() || next_ >= released_) return Status::kUnavailable;
    const ScriptedSample<S>& entry = script_[next_++];
    if (entry.status != Status::kOk) return entry.status;
    *sample = entry.sample;
    return Status::kOk;
  }

  Span<const ScriptedSample<S>> script_;
  std::size_t next_ = 0;
  std::size_t released_ = 0;
};

// A clock that moves only when the test advances it.
class ManualClock final : public Clock {
 public:
  void Advance(std::int64_t dt_us) { now_us_ += dt_us; }
  void Set(std::int64_t t_us) { now_us_ = t_us; }
  std::int64_t now_us() const { return now_us_; }

 private:
  Status DoNow(std::int64_t* t_us) override {
    *t_us = now_us_;
    return Status::kOk;
  }
  std::int64_t now_us_ = 0;
};

// NOR flash in caller RAM: erase sets a sector to 0xFF, programming ANDs
// bits in (it can only clear them), as real flash does; faults are injected
// on request (TearAfter, FlipBit, Fill).
class SimNvStore final : public NvStore {
 public:
  SimNvStore(Span<std::uint8_t> memory, std::size_t sector_size) : memory_(memory), sector_size_(sector_size) {
    std::memset(memory_.data(), 0xFF, memory_.size());
  }

  // Power fails during the erase or program that comes `operations` calls
  // from now (0: the next one): an erase clears only its first `bytes`
  // bytes; a program writes only its first `bytes` bytes, and of the byte
  // after them only the bits in `partial_bits` (a bit cut mid-programming).
  // That call returns kDeviceError; later calls work again (the reboot).
  void TearAfter(std::size_t operations, std::size_t bytes, std::uint8_t partial_bits = 0) {
    tear_countdown_ = operations + 1;
    tear_bytes_ = bytes;
    tear_bits_ = partial_bits;
  }
  // Faults of the stored bits themselves, at any time.
  void FlipBit(std::size_t offset, int bit) { memory_[offset] = static_cast<std::uint8_t>(memory_[offset] ^ (1u << bit)); }
  void Fill(std::size_t offset, std::size_t count, std::uint8_t value) {
    std::memset(memory_.data() + offset, value, count);
  }
  std::size_t writes() const { return writes_; }

 private:
  std::size_t DoSize() const override { return memory_.size(); }
  std::size_t DoSectorSize() const override { return sector_size_; }
  bool InRange(std::size_t offset, std::size_t count) const {
    return offset <= memory_.size() && count <= memory_.size() - offset;
  }
  // Counts a program or erase; true when power fails during this one.
  bool Torn() {
    ++writes_;
    if (tear_countdown_ == 0) return false;
    return --tear_countdown_ == 0;
  }
  Status DoRead(std::size_t offset, Span<std::uint8_t> out) override {
    if (!InRange(offset, out.size())) return Status::kBadInput;
    std::memcpy(out.data(), memory_.data() + offset, out.size());
    return Status::kOk;
  }
  Status DoErase(std::size_t offset) override {
    if (sector_size_ == 0 || offset % sector_size_ != 0 || !InRange(offset, sector_size_)) return Status::kBadInput;
    const bool torn = Torn();
    std::memset(memory_.data() + offset, 0xFF, torn && tear_bytes_ < sector_size_ ? tear_bytes_ : sector_size_);
    return torn ? Status::kDeviceError : Status::kOk;
  }
  Status DoProgram(std::size_t offset, Span<const std::uint8_t> data) override {
    if (!InRange(offset, data.size())) return Status::kBadInput;
    const bool torn = Torn();
    const std::size_t count = torn && tear_bytes_ < data.size() ? tear_bytes_ : data.size();
    for (std::size_t i = 0; i < count; ++i) memory_[offset + i] &= data[i];
    if (torn && count < data.size()) {
      memory_[offset + count] &= static_cast<std::uint8_t>(data[count] | static_cast<std::uint8_t>(~tear_bits_));
    }
    return torn ? Status::kDeviceError : Status::kOk;
  }

  Span<std::uint8_t> memory_;
  std::size_t sector_size_;
  std::size_t writes_ = 0;
  std::size_t tear_countdown_ = 0;
  std::size_t tear_bytes_ = 0;
  std::uint8_t tear_bits_ = 0;
};

}  // namespace planecal::sim
