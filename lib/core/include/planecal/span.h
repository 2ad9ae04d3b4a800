/// \file
/// A minimal non-owning view of caller memory (C++17 has no std::span), with
/// std::span's conversion rules and checked preconditions.
#pragma once

#include <cstddef>
#include <type_traits>

#include "planecal/assert.h"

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

  /// A span of U converts to a span of T only where an array of U converts to
  /// an array of T: adding const (or volatile) to the same element type. A
  /// span of a derived type does not convert to one of its base (the
  /// elements' strides differ).
  template <typename U, typename = std::enable_if_t<std::is_convertible_v<U (*)[], T (*)[]>>>
  constexpr Span(const Span<U>& other) : data_(other.data()), size_(other.size()) {}  // NOLINT

  constexpr T* data() const { return data_; }           ///< the first element
  constexpr std::size_t size() const { return size_; }  ///< number of elements
  constexpr bool empty() const { return size_ == 0; }   ///< size() == 0
  /// Element i; i < size() (asserted in debug builds).
  constexpr T& operator[](std::size_t i) const {
    PLANECAL_DEBUG_ASSERT(i < size_);
    return data_[i];
  }
  constexpr T* begin() const { return data_; }          ///< for range-for
  constexpr T* end() const { return data_ + size_; }    ///< one past the last
  /// Elements [offset, offset + count); offset <= size() and count <= size()
  /// - offset (asserted in debug builds, as std::span requires).
  constexpr Span subspan(std::size_t offset, std::size_t count) const {
    PLANECAL_DEBUG_ASSERT(offset <= size_ && count <= size_ - offset);
    return Span(data_ + offset, count);
  }
  /// Elements [offset, size()); offset <= size() (asserted in debug builds).
  constexpr Span subspan(std::size_t offset) const {
    PLANECAL_DEBUG_ASSERT(offset <= size_);
    return Span(data_ + offset, size_ - offset);
  }
  /// The first count elements; count <= size() (asserted in debug builds).
  constexpr Span first(std::size_t count) const { return subspan(0, count); }

 private:
  T* data_;
  std::size_t size_;
};

}  // namespace planecal
