#include "symmetric_eigen.h"

#include <cmath>
#include <limits>

namespace planecal {
namespace detail {

bool SymmetricEigen(double* a, int n, double* v, double* values) {
  const auto at = [n](int row, int col) { return row + col * n; };
  for (int i = 0; i < n * n; ++i) {
    if (!std::isfinite(a[i])) return false;
  }
  for (int col = 0; col < n; ++col) {
    for (int row = 0; row < n; ++row) v[at(row, col)] = row == col ? 1.0 : 0.0;
  }
  constexpr double kEps = std::numeric_limits<double>::epsilon();
  constexpr double kTiny = std::numeric_limits<double>::min();
  bool converged = false;
  for (int sweep = 0; sweep < kJacobiMaxSweeps && !converged; ++sweep) {
    converged = true;
    for (int p = 0; p + 1 < n; ++p) {
      for (int q = p + 1; q < n; ++q) {
        const double apq = a[at(p, q)];
        const double app = a[at(p, p)];
        const double aqq = a[at(q, q)];
        if (!(std::fabs(apq) > kEps * std::sqrt(std::fabs(app) * std::fabs(aqq))) || std::fabs(apq) < kTiny) {
          a[at(p, q)] = 0.0;
          a[at(q, p)] = 0.0;
          continue;
        }
        converged = false;
        // The rotation (c, s) that zeroes a(p, q): t = tan of its angle, the
        // smaller root of t^2 + 2 theta t - 1 = 0.
        const double theta = (aqq - app) / (2.0 * apq);
        const double abs_theta = std::fabs(theta);
        double t = abs_theta > 1e150 ? 0.5 / abs_theta : 1.0 / (abs_theta + std::sqrt(abs_theta * abs_theta + 1.0));
        if (theta < 0.0) t = -t;
        const double c = 1.0 / std::sqrt(t * t + 1.0);
        const double s = t * c;
        for (int k = 0; k < n; ++k) {  // a <- a J
          const double kp = a[at(k, p)];
          const double kq = a[at(k, q)];
          a[at(k, p)] = c * kp - s * kq;
          a[at(k, q)] = s * kp + c * kq;
        }
        for (int k = 0; k < n; ++k) {  // a <- J^T a
          const double pk = a[at(p, k)];
          const double qk = a[at(q, k)];
          a[at(p, k)] = c * pk - s * qk;
          a[at(q, k)] = s * pk + c * qk;
        }
        a[at(p, q)] = 0.0;
        a[at(q, p)] = 0.0;
        for (int k = 0; k < n; ++k) {  // v <- v J
          const double kp = v[at(k, p)];
          const double kq = v[at(k, q)];
          v[at(k, p)] = c * kp - s * kq;
          v[at(k, q)] = s * kp + c * kq;
        }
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
    const double value = values[i];
    values[i] = values[top];
    values[top] = value;
    for (int k = 0; k < n; ++k) {
      const double x = v[at(k, i)];
      v[at(k, i)] = v[at(k, top)];
      v[at(k, top)] = x;
    }
  }
  return true;
}

}  // namespace detail
}  // namespace planecal
