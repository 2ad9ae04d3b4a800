/// \file
/// A minimal non-owning view of caller memory (C++17 has no std::span).
#pragma once

#include <cstddef>

namespace planecal {

/// size() elements of T at data(), owned by the caller; T may be const.
template <typename T>
class Span {
 public:
  /// An empty span.
  constexpr Span() : data_(nullptr), size_(0) {}
  /// size elements at data.
  constexpr Span(T* data, std::size_t size) : data_(data), size_(size) {}
  /// All N elements of an array.
  template <std::size_t N>
  constexpr Span(T (&array)[N]) : data_(array), size_(N) {}  // NOLINT: implicit by design

  /// A Span<T> converts to a Span<const T>.
  template <typename U>
  constexpr Span(const Span<U>& other) : data_(other.data()), size_(other.size()) {}  // NOLINT

  constexpr T* data() const { return data_; }                        ///< the first element
  constexpr std::size_t size() const { return size_; }               ///< number of elements
  constexpr bool empty() const { return size_ == 0; }                ///< size() == 0
  constexpr T& operator[](std::size_t i) const { return data_[i]; }  ///< element i (unchecked)
  constexpr T* begin() const { return data_; }                       ///< for range-for
  constexpr T* end() const { return data_ + size_; }                 ///< one past the last
  /// Elements [offset, offset + count), clipped to the span.
  constexpr Span subspan(std::size_t offset, std::size_t count) const {
    if (offset > size_) offset = size_;
    if (count > size_ - offset) count = size_ - offset;
    return Span(data_ + offset, count);
  }

 private:
  T* data_;
  std::size_t size_;
};

}  // namespace planecal
