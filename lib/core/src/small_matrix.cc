#include "small_matrix.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

namespace planecal {
namespace detail {

namespace {

// The Jacobi rotation (c, s) for theta = (a_qq - a_pp) / (2 a_pq) (or the
// columns' (beta - alpha) / (2 gamma)): t = tan of its angle, the smaller
// root of t^2 + 2 theta t - 1 = 0.
template <typename T>
void JacobiRotation(T theta, T* c, T* s) {
  constexpr T kHuge = T(1) / std::numeric_limits<T>::epsilon();  // beyond it theta^2 + 1 rounds to theta^2
  const T abs_theta = std::fabs(theta);
  T t = abs_theta > kHuge ? T(0.5) / abs_theta : T(1) / (abs_theta + std::sqrt(abs_theta * abs_theta + T(1)));
  if (theta < T(0)) t = -t;
  *c = T(1) / std::sqrt(t * t + T(1));
  *s = t * *c;
}

// Columns p and q of the column-major x (`rows` rows) turned by (c, s):
// x <- x J.
template <typename T>
void RotateColumns(T* x, int rows, int p, int q, T c, T s) {
  T* xp = x + p * rows;
  T* xq = x + q * rows;
  for (int k = 0; k < rows; ++k) {
    const T kp = xp[k];
    const T kq = xq[k];
    xp[k] = c * kp - s * kq;
    xq[k] = s * kp + c * kq;
  }
}

}  // namespace

template <typename T>
bool SymmetricEigen(T* a, int n, T* v, T* values) {
  const auto at = [n](int row, int col) { return row + col * n; };
  for (int i = 0; i < n * n; ++i) {
    if (!std::isfinite(a[i])) return false;
  }
  if (v != nullptr) {
    for (int col = 0; col < n; ++col) {
      for (int row = 0; row < n; ++row) v[at(row, col)] = row == col ? T(1) : T(0);
    }
  }
  constexpr T kEps = std::numeric_limits<T>::epsilon();
  constexpr T kTiny = std::numeric_limits<T>::min();
  bool converged = false;
  for (int sweep = 0; sweep < kJacobiMaxSweeps && !converged; ++sweep) {
    converged = true;
    for (int p = 0; p + 1 < n; ++p) {
      for (int q = p + 1; q < n; ++q) {
        const T apq = a[at(p, q)];
        const T app = a[at(p, p)];
        const T aqq = a[at(q, q)];
        if (!(std::fabs(apq) > kEps * std::sqrt(std::fabs(app) * std::fabs(aqq))) || std::fabs(apq) < kTiny) {
          a[at(p, q)] = T(0);
          a[at(q, p)] = T(0);
          continue;
        }
        converged = false;
        // The rotation (c, s) that zeroes a(p, q).
        T c, s;
        JacobiRotation((aqq - app) / (T(2) * apq), &c, &s);
        RotateColumns(a, n, p, q, c, s);  // a <- a J
        for (int k = 0; k < n; ++k) {  // a <- J^T a
          const T pk = a[at(p, k)];
          const T qk = a[at(q, k)];
          a[at(p, k)] = c * pk - s * qk;
          a[at(q, k)] = s * pk + c * qk;
        }
        a[at(p, q)] = T(0);
        a[at(q, p)] = T(0);
        if (v != nullptr) RotateColumns(v, n, p, q, c, s);  // v <- v J
      }
    }
  }
  if (!converged) return false;
  for (int i = 0; i < n; ++i) values[i] = a[at(i, i)];
  for (int i = 0; i + 1 < n; ++i) {  // selection sort, descending, vectors along
    int top = i;
    for (int k = i + 1; k < n; ++k) {
      if (values[k] > values[top]) top = k;
    }
    if (top == i) continue;
    const T value = values[i];
    values[i] = values[top];
    values[top] = value;
    for (int k = 0; v != nullptr && k < n; ++k) {
      const T x = v[at(k, i)];
      v[at(k, i)] = v[at(k, top)];
      v[at(k, top)] = x;
    }
  }
  return true;
}

template <typename T>
bool CholeskySolve(T* a, int n, T* b, int nrhs) {
  const auto at = [n](int row, int col) { return row + col * n; };
  // a = L L^T, L in the lower triangle (column by column).
  for (int j = 0; j < n; ++j) {
    T d = a[at(j, j)];
    for (int k = 0; k < j; ++k) d -= a[at(j, k)] * a[at(j, k)];
    if (!(d > T(0)) || !std::isfinite(d)) return false;
    const T l = std::sqrt(d);
    a[at(j, j)] = l;
    for (int i = j + 1; i < n; ++i) {
      T s = a[at(i, j)];
      for (int k = 0; k < j; ++k) s -= a[at(i, k)] * a[at(j, k)];
      a[at(i, j)] = s / l;
    }
  }
  for (int c = 0; c < nrhs; ++c) {
    T* x = b + c * n;
    for (int i = 0; i < n; ++i) {  // L y = b
      T s = x[i];
      for (int k = 0; k < i; ++k) s -= a[at(i, k)] * x[k];
      x[i] = s / a[at(i, i)];
    }
    for (int i = n - 1; i >= 0; --i) {  // L^T x = y
      T s = x[i];
      for (int k = i + 1; k < n; ++k) s -= a[at(k, i)] * x[k];
      x[i] = s / a[at(i, i)];
    }
  }
  return true;
}

template <typename T>
T SelectKth(T* a, std::uint32_t n, std::uint32_t k) {
  std::uint32_t lo = 0;
  std::uint32_t hi = n;  // k lies in [lo, hi)
  while (hi - lo > 8) {
    // Median of three as the pivot: an element of the range, so each round
    // removes at least that element.
    const T p0 = a[lo];
    const T p1 = a[lo + (hi - lo) / 2];
    const T p2 = a[hi - 1];
    const T pivot = std::max(std::min(p0, p1), std::min(std::max(p0, p1), p2));
    std::uint32_t store = lo;  // [lo, store) < pivot, [store, i) >= pivot
    for (std::uint32_t i = lo; i < hi; ++i) {
      const T v = a[i];
      a[i] = a[store];
      a[store] = v;
      store += v < pivot ? 1u : 0u;
    }
    if (k < store) {
      hi = store;
      continue;
    }
    std::uint32_t equal = store;  // then [store, equal) == pivot
    for (std::uint32_t i = store; i < hi; ++i) {
      const T v = a[i];
      a[i] = a[equal];
      a[equal] = v;
      equal += v <= pivot ? 1u : 0u;
    }
    if (k < equal) return pivot;
    lo = equal;
  }
  // Few left: insertion sort.
  for (std::uint32_t i = lo + 1; i < hi; ++i) {
    const T v = a[i];
    std::uint32_t j = i;
    for (; j > lo && a[j - 1] > v; --j) a[j] = a[j - 1];
    a[j] = v;
  }
  return a[k];
}

template <typename T>
bool SingularValues(T* a, int m, int n, T* v, T* values) {
  const auto at = [m](int row, int col) { return row + col * m; };
  for (int i = 0; i < m * n; ++i) {
    if (!std::isfinite(a[i])) return false;
  }
  for (int col = 0; col < n; ++col) {
    for (int row = 0; row < n; ++row) v[row + col * n] = row == col ? T(1) : T(0);
  }
  // Columns orthogonal to m rounding units of their norms: what their dot
  // product can resolve.
  const T tolerance = static_cast<T>(m) * std::numeric_limits<T>::epsilon();
  bool converged = false;
  for (int sweep = 0; sweep < kJacobiMaxSweeps && !converged; ++sweep) {
    converged = true;
    for (int p = 0; p + 1 < n; ++p) {
      for (int q = p + 1; q < n; ++q) {
        T alpha = T(0), beta = T(0), gamma = T(0);
        for (int k = 0; k < m; ++k) {
          alpha += a[at(k, p)] * a[at(k, p)];
          beta += a[at(k, q)] * a[at(k, q)];
          gamma += a[at(k, p)] * a[at(k, q)];
        }
        if (!(std::fabs(gamma) > tolerance * std::sqrt(alpha * beta))) continue;
        converged = false;
        // The rotation that makes columns p and q orthogonal.
        T c, s;
        JacobiRotation((beta - alpha) / (T(2) * gamma), &c, &s);
        RotateColumns(a, m, p, q, c, s);
        RotateColumns(v, n, p, q, c, s);
      }
    }
  }
  if (!converged) return false;
  for (int col = 0; col < n; ++col) {
    T sum = T(0);
    for (int k = 0; k < m; ++k) sum += a[at(k, col)] * a[at(k, col)];
    values[col] = std::sqrt(sum);
  }
  // Descending, v's columns with them (selection: n is small).
  for (int i = 0; i + 1 < n; ++i) {
    int top = i;
    for (int k = i + 1; k < n; ++k) top = values[k] > values[top] ? k : top;
    if (top == i) continue;
    std::swap(values[i], values[top]);
    for (int k = 0; k < n; ++k) std::swap(v[k + i * n], v[k + top * n]);
  }
  return true;
}

template bool SymmetricEigen<float>(float*, int, float*, float*);
template bool SingularValues<float>(float*, int, int, float*, float*);
template bool SingularValues<double>(double*, int, int, double*, double*);
template bool SymmetricEigen<double>(double*, int, double*, double*);
template bool CholeskySolve<float>(float*, int, float*, int);
template bool CholeskySolve<double>(double*, int, double*, int);
template float SelectKth<float>(float*, std::uint32_t, std::uint32_t);
template double SelectKth<double>(double*, std::uint32_t, std::uint32_t);
template std::uint32_t SelectKth<std::uint32_t>(std::uint32_t*, std::uint32_t, std::uint32_t);

}  // namespace detail
}  // namespace planecal
