// The small dense routines of lib/core/src/small_matrix.h: the Jacobi
// eigen-decomposition against matrices built from known eigenpairs and by
// its residuals (a full orthonormal set of eigenvectors, each A v = lambda v
// to the tolerance, fixes the whole spectrum), the Cholesky solve against
// known solutions.
#include "small_matrix.h"

#include "engine_terms.h"
#include "trig.h"

#include <Eigen/Core>
#include <algorithm>
#include <cmath>
#include <type_traits>
#include <cstdint>
#include <cstdio>
#include <limits>

#include "ptest.h"

namespace planecal {
namespace {

template <int N>
using Mat = Eigen::Matrix<double, N, N>;
template <int N>
using Vec = Eigen::Matrix<double, N, 1>;

// A deterministic orthogonal matrix: the product of three Householder
// reflections.
template <int N>
Mat<N> Orthogonal() {
  Mat<N> q = Mat<N>::Identity();
  for (int r = 0; r < 3; ++r) {
    Vec<N> w;
    for (int i = 0; i < N; ++i) w(i) = std::sin(1.7 * (i + 1) + 2.3 * r) + 0.1 * r;
    q = q * (Mat<N>::Identity() - (2.0 / w.squaredNorm()) * w * w.transpose());
  }
  return q;
}

template <int N>
void CheckDecomposition(const Mat<N>& a, const Vec<N>& values, const Mat<N>& v, double tol) {
  for (int k = 0; k + 1 < N; ++k) PEXPECT_GE(values(k), values(k + 1));
  PEXPECT_NEAR((v.transpose() * v - Mat<N>::Identity()).cwiseAbs().maxCoeff(), 0.0, 1e-14 * N);
  const double scale = a.cwiseAbs().maxCoeff();
  for (int k = 0; k < N; ++k) {
    PEXPECT_NEAR((a * v.col(k) - values(k) * v.col(k)).norm() / scale, 0.0, tol);
  }
}

PTEST(SymmetricEigen, KnownSpectrumWithTinyAndZeroEigenvalues) {
  const Mat<5> q = Orthogonal<5>();
  Vec<5> truth;
  truth << 1e-9, 10.0, 0.0, 3.0, 1.0;  // unsorted on purpose
  const Mat<5> a = q * truth.asDiagonal() * q.transpose();
  Mat<5> work = a;
  Mat<5> v;
  Vec<5> values;
  PEXPECT_TRUE(detail::SymmetricEigen(work.data(), 5, v.data(), values.data()));
  const double expected[5] = {10.0, 3.0, 1.0, 1e-9, 0.0};
  for (int k = 0; k < 5; ++k) PEXPECT_NEAR(values(k), expected[k], 1e-14 * 10.0);
  CheckDecomposition<5>(a, values, v, 1e-14);
  // The eigenvector of 10 is q's column 1, up to sign.
  PEXPECT_NEAR(std::fabs(v.col(0).dot(q.col(1))), 1.0, 1e-13);
}

PTEST(SymmetricEigen, FloatKnownSpectrum) {
  const Mat<4> q = Orthogonal<4>();
  Vec<4> truth;
  truth << 2.0, -1.0, 3.0, 0.5;
  const Eigen::Matrix4f a = (q * truth.asDiagonal() * q.transpose()).cast<float>();
  Eigen::Matrix4f work = a;
  Eigen::Matrix4f v;
  Eigen::Vector4f values;
  PEXPECT_TRUE(detail::SymmetricEigen(work.data(), 4, v.data(), values.data()));
  const float expected[4] = {3.0f, 2.0f, 0.5f, -1.0f};
  for (int k = 0; k < 4; ++k) PEXPECT_NEAR(values(k), expected[k], 2e-6f);
  PEXPECT_NEAR((v.transpose() * v - Eigen::Matrix4f::Identity()).cwiseAbs().maxCoeff(), 0.0f, 1e-6f);
  for (int k = 0; k < 4; ++k) PEXPECT_NEAR((a * v.col(k) - values(k) * v.col(k)).norm(), 0.0f, 3e-6f);
}

PTEST(SymmetricEigen, LiftedSizeWithAnExactNullVector) {
  // The line-direction initialiser's case: 18 x 18, a sum of outer products
  // of rank 17 (one exact null vector), singular values spanning decades.
  constexpr int kN = 18;
  Vec<kN> null;
  for (int i = 0; i < kN; ++i) null(i) = std::cos(0.9 * i + 0.3);
  null.normalize();
  Mat<kN> a = Mat<kN>::Zero();
  for (int j = 0; j < 40; ++j) {
    Vec<kN> phi;
    for (int i = 0; i < kN; ++i) phi(i) = std::sin(0.37 * (i + 1) * (j + 1) + 0.11 * j) * std::pow(10.0, -(i % 4));
    phi -= phi.dot(null) * null;
    a += phi * phi.transpose();
  }
  Mat<kN> work = a;
  Mat<kN> v;
  Vec<kN> values;
  PEXPECT_TRUE(detail::SymmetricEigen(work.data(), kN, v.data(), values.data()));
  // Orthonormal vectors with residuals within 1e-14 of the largest entry:
  // each value is that close to an eigenvalue and together they are the
  // spectrum (an 18 x 18 JacobiSVD as a second opinion cost a quarter of
  // this file's compile time in every preset).
  CheckDecomposition<kN>(a, values, v, 1e-14);
  PEXPECT_LT(std::fabs(values(kN - 1)), 1e-14 * values(0));
  PEXPECT_NEAR(std::fabs(v.col(kN - 1).dot(null)), 1.0, 1e-10);
  // Without vectors: the same values, digit for digit.
  Mat<kN> again = a;
  Vec<kN> values_only;
  PEXPECT_TRUE(detail::SymmetricEigen(again.data(), kN, static_cast<double*>(nullptr), values_only.data()));
  for (int k = 0; k < kN; ++k) PEXPECT_EQ(values_only(k), values(k));
}

// The square-root form of a lifted system like the one above, its columns
// spanning 4.5 decades (its Gram matrix's eigenvalues 9): the rows rotated
// into a triangular factor (AddRowToFactor) and its singular values by
// one-sided Jacobi. R^T R is the rows' Gram matrix; the values are the
// square roots of its eigenvalues to float's rounding of the largest
// (2e-6 of it; in double 2e-13, the double Gram reference's own limit),
// the smallest below that, and the null vector found. The Gram matrix's
// eigenvalues in float miss the smaller values by far more (measured, a
// scratch program: 36 times the tolerance, and a null vector 53 degrees
// off; over the first test's 3 decades, 0.89 of it, which is why this one
// spans more).
template <typename T>
void LiftedSquareRoot(double value_tol, double null_tol) {
  constexpr int kN = 18;
  Vec<kN> null;
  for (int i = 0; i < kN; ++i) null(i) = std::cos(0.9 * i + 0.3);
  null.normalize();
  Mat<kN> gram = Mat<kN>::Zero();
  detail::TriangularFactor<T, kN> factor;
  factor.Clear();
  for (int j = 0; j < 40; ++j) {
    Vec<kN> phi;
    for (int i = 0; i < kN; ++i) phi(i) = std::sin(0.37 * (i + 1) * (j + 1) + 0.11 * j) * std::pow(10.0, -1.5 * (i % 4));
    phi -= phi.dot(null) * null;
    gram += phi * phi.transpose();
    T row[kN];
    for (int i = 0; i < kN; ++i) row[i] = static_cast<T>(phi(i));
    factor.AddRow(row, 0);
  }
  Eigen::Matrix<T, kN, kN> r = Eigen::Matrix<T, kN, kN>::Zero();
  for (int col = 0; col < kN; ++col) {
    for (int row = 0; row <= col; ++row) r(row, col) = factor(row, col);
  }
  const Mat<kN> rd = r.template cast<double>();
  PEXPECT_LT((rd.transpose() * rd - gram).cwiseAbs().maxCoeff(), 50.0 * value_tol * gram.cwiseAbs().maxCoeff());
  Mat<kN> work = gram;
  Mat<kN> v;
  Vec<kN> eigen;
  PASSERT_TRUE(detail::SymmetricEigen(work.data(), kN, v.data(), eigen.data()));
  Eigen::Matrix<T, kN, kN> vectors;
  Eigen::Matrix<T, kN, 1> values;
  PASSERT_TRUE(detail::SingularValues(r.data(), kN, kN, vectors.data(), values.data()));
  const double largest = std::sqrt(eigen(0));
  for (int k = 0; k + 1 < kN; ++k) {
    PEXPECT_GE(values(k), values(k + 1));
    PEXPECT_NEAR(static_cast<double>(values(k)) / std::sqrt(eigen(k)), 1.0, value_tol * largest / std::sqrt(eigen(k)));
  }
  PEXPECT_LT(static_cast<double>(values(kN - 1)), 20.0 * value_tol * largest);
  PEXPECT_NEAR(std::fabs(vectors.col(kN - 1).template cast<double>().dot(null)), 1.0, null_tol);
  T bad[4] = {T(1), std::numeric_limits<T>::quiet_NaN(), T(0), T(1)};
  T bad_v[4];
  T bad_values[2];
  PEXPECT_FALSE(detail::SingularValues(bad, 2, 2, bad_v, bad_values));
}

PTEST(SingularValues, LiftedFactorFloat) { LiftedSquareRoot<float>(2e-6, 2e-6); }
PTEST(SingularValues, LiftedFactorDouble) { LiftedSquareRoot<double>(2e-13, 1e-10); }

PTEST(SymmetricEigen, DiagonalAndOneByOne) {
  Mat<3> d = Mat<3>::Zero();
  d.diagonal() << -2.0, 5.0, 1.0;
  Mat<3> v;
  Vec<3> values;
  PEXPECT_TRUE(detail::SymmetricEigen(d.data(), 3, v.data(), values.data()));
  PEXPECT_EQ(values(0), 5.0);
  PEXPECT_EQ(values(1), 1.0);
  PEXPECT_EQ(values(2), -2.0);
  PEXPECT_EQ(v(1, 0), 1.0);
  PEXPECT_EQ(v(2, 1), 1.0);
  PEXPECT_EQ(v(0, 2), 1.0);
  double one = 4.0;
  double one_v = 0.0;
  double one_value = 0.0;
  PEXPECT_TRUE(detail::SymmetricEigen(&one, 1, &one_v, &one_value));
  PEXPECT_EQ(one_value, 4.0);
  PEXPECT_EQ(one_v, 1.0);
}

PTEST(SymmetricEigen, NonFiniteInputIsRefused) {
  Mat<3> a = Mat<3>::Identity();
  a(0, 2) = a(2, 0) = std::numeric_limits<double>::quiet_NaN();
  Mat<3> v;
  Vec<3> values;
  PEXPECT_FALSE(detail::SymmetricEigen(a.data(), 3, v.data(), values.data()));
  Mat<3> b = Mat<3>::Identity();
  b(1, 1) = std::numeric_limits<double>::infinity();
  PEXPECT_FALSE(detail::SymmetricEigen(b.data(), 3, v.data(), values.data()));
}

PTEST(SymmetricEigen, NegativeDefiniteAndIndefinite) {
  const Mat<4> q = Orthogonal<4>();
  Vec<4> truth;
  truth << -1e3, 2.0, -0.5, 7.0;
  const Mat<4> a = q * truth.asDiagonal() * q.transpose();
  Mat<4> work = a;
  Mat<4> v;
  Vec<4> values;
  PEXPECT_TRUE(detail::SymmetricEigen(work.data(), 4, v.data(), values.data()));
  const double expected[4] = {7.0, 2.0, -0.5, -1e3};
  for (int k = 0; k < 4; ++k) PEXPECT_NEAR(values(k), expected[k], 1e-12);
  CheckDecomposition<4>(a, values, v, 1e-14);
}

PTEST(CayleySO3, IsARotationAboutTheAxisByTwiceTheArctangent) {
  for (const double scale : {1e-4, 0.1, 1.0, 5.0}) {
    const Vec<3> w = scale * Vec<3>(0.3, -0.8, 0.52);
    const Mat<3> r = detail::CayleySO3<double>(w);
    PEXPECT_NEAR((r.transpose() * r - Mat<3>::Identity()).cwiseAbs().maxCoeff(), 0.0, 1e-15);
    PEXPECT_NEAR(r.determinant(), 1.0, 1e-15);
    // A rotation about w's axis by 2 atan(|w| / 2).
    PEXPECT_NEAR((r - ExpSO3<double>((2.0 * std::atan(w.norm() / 2.0) / w.norm()) * w)).cwiseAbs().maxCoeff(), 0.0,
                 1e-15);
    // exp(w) to second order: the difference shrinks as |w|^3.
    PEXPECT_LT((r - ExpSO3<double>(w)).cwiseAbs().maxCoeff(), 0.1 * std::pow(w.norm(), 3) + 1e-15);
  }
}

// The float atan2 against the double one at the same float arguments, in
// rounding units of the result (float's, 2^-24 relative): every 0.0005 rad
// around the circle at three radii, near the axes and the diagonals, the
// signed zeros and infinities, and NaN.
PTEST(Trig, FloatAtan2AgainstDouble) {
  double worst = 0.0;
  const auto check = [&](float y, float x) {
    const double want = std::atan2(static_cast<double>(y), static_cast<double>(x));
    const double got = static_cast<double>(detail::Atan2(y, x));
    const double unit = std::max(std::fabs(want), 1e-38) * 5.9604645e-8;
    worst = std::max(worst, std::fabs(got - want) / unit);
  };
  for (int i = -6284; i <= 6284; ++i) {
    const double theta = i * 0.0005;
    for (const double radius : {1e-30, 1.0, 1e30}) {
      check(static_cast<float>(radius * std::sin(theta)), static_cast<float>(radius * std::cos(theta)));
    }
  }
  for (const float small : {1e-7f, 1e-20f, 0.41421354f, 0.41421357f, 0.999999f, 1.0f}) {
    for (const float sy : {1.0f, -1.0f}) {
      for (const float sx : {1.0f, -1.0f}) {
        check(sy * small, sx);
        check(sy, sx * small);
      }
    }
  }
  constexpr float kInf = std::numeric_limits<float>::infinity();
  for (const float y : {0.0f, -0.0f, 1.0f, -1.0f, kInf, -kInf}) {
    for (const float x : {0.0f, -0.0f, 1.0f, -1.0f, kInf, -kInf}) check(y, x);
  }
  std::printf("float atan2: worst %.2f rounding units\n", worst);
  PEXPECT_LT(worst, 4.0);
  PEXPECT_TRUE(std::isnan(detail::Atan2(std::numeric_limits<float>::quiet_NaN(), 1.0f)));
  PEXPECT_TRUE(std::isnan(detail::Atan2(1.0f, std::numeric_limits<float>::quiet_NaN())));
}

PTEST(Trig, FloatSinCosAgainstDouble) {
  // Every 0.001 rad over +-20 rad, then a sweep up to 1e6 rad: within two
  // float ulps of 1 of the double value at the same (float) angle.
  double worst = 0.0;
  for (int i = -20000; i <= 20000; ++i) {
    const float x = static_cast<float>(i) * 0.001f;
    float s = 0.0f, c = 0.0f;
    detail::SinCos(x, &s, &c);
    worst = std::max(worst, std::fabs(static_cast<double>(s) - std::sin(static_cast<double>(x))));
    worst = std::max(worst, std::fabs(static_cast<double>(c) - std::cos(static_cast<double>(x))));
  }
  for (float x = 20.0f; x < 1e6f; x *= 1.37f) {
    for (const float y : {x, -x}) {
      float s = 0.0f, c = 0.0f;
      detail::SinCos(y, &s, &c);
      worst = std::max(worst, std::fabs(static_cast<double>(s) - std::sin(static_cast<double>(y))));
      worst = std::max(worst, std::fabs(static_cast<double>(c) - std::cos(static_cast<double>(y))));
    }
  }
  PEXPECT_LT(worst, 1.2e-7);
  float s = 0.0f, c = 0.0f;
  detail::SinCos(1.1e9f, &s, &c);
  PEXPECT_FALSE(std::isfinite(s));
  detail::SinCos(std::numeric_limits<float>::infinity(), &s, &c);
  PEXPECT_FALSE(std::isfinite(c));
  detail::SinCos(std::numeric_limits<float>::quiet_NaN(), &s, &c);
  PEXPECT_FALSE(std::isfinite(s));
  detail::SinCos(0.0f, &s, &c);
  PEXPECT_EQ(s, 0.0f);
  PEXPECT_EQ(c, 1.0f);
}

template <typename T>
void CheckSelectKthAgainstSorting() {
  // Ties, runs and a pseudo-random spread, every k, for sizes around the
  // insertion-sort cut-off and beyond.
  for (std::uint32_t n : {1u, 2u, 7u, 8u, 9u, 33u, 128u}) {
    T values[128];
    for (std::uint32_t i = 0; i < n; ++i) {
      const double v = std::floor(8.0 * std::sin(2.1 * i + 0.3));
      // Unsigned: the bit patterns of non-negative floats, some of them
      // +inf's (0x7F800000) and NaN's (0x7FC00000) and above.
      values[i] = std::is_unsigned_v<T> ? static_cast<T>(v + 8.0) + (i % 5 == 0 ? T(0x7F800000u) : T(0)) +
                                              (i % 7 == 0 ? T(0x00400000u) : T(0))
                                        : static_cast<T>(v);
    }
    T sorted[128];
    for (std::uint32_t i = 0; i < n; ++i) sorted[i] = values[i];
    for (std::uint32_t i = 1; i < n; ++i) {
      for (std::uint32_t j = i; j > 0 && sorted[j - 1] > sorted[j]; --j) {
        const T t = sorted[j];
        sorted[j] = sorted[j - 1];
        sorted[j - 1] = t;
      }
    }
    for (std::uint32_t k = 0; k < n; ++k) {
      T work[128];
      for (std::uint32_t i = 0; i < n; ++i) work[i] = values[i];
      PEXPECT_EQ(detail::SelectKth<T>(work, n, k), sorted[k]);
    }
  }
}

PTEST(SelectKth, MatchesSortingFloat) { CheckSelectKthAgainstSorting<float>(); }
PTEST(SelectKth, MatchesSortingDouble) { CheckSelectKthAgainstSorting<double>(); }
PTEST(SelectKth, MatchesSortingBits) { CheckSelectKthAgainstSorting<std::uint32_t>(); }

PTEST(CholeskySolve, KnownSolutionsOfAWellAndAPoorlyConditionedSystem) {
  const Mat<6> q = Orthogonal<6>();
  for (const double spread : {10.0, 1e8}) {
    Vec<6> eigen_values;
    for (int i = 0; i < 6; ++i) eigen_values(i) = std::pow(spread, -i / 5.0);
    const Mat<6> a = q * eigen_values.asDiagonal() * q.transpose();
    Eigen::Matrix<double, 6, 2> x;
    for (int i = 0; i < 6; ++i) {
      x(i, 0) = 1.0 + i;
      x(i, 1) = std::cos(0.7 * i);
    }
    Mat<6> factor = a;
    Eigen::Matrix<double, 6, 2> b = a * x;
    PEXPECT_TRUE(detail::CholeskySolve(factor.data(), 6, b.data(), 2));
    // Forward error within the condition number times rounding.
    PEXPECT_NEAR((b - x).cwiseAbs().maxCoeff() / x.cwiseAbs().maxCoeff(), 0.0, 20.0 * spread * 2.2e-16);
  }
}

PTEST(CholeskySolve, FloatSolve) {
  Eigen::Matrix3f a;
  a << 4.0f, 1.0f, 0.5f, 1.0f, 3.0f, -0.2f, 0.5f, -0.2f, 2.0f;
  const Eigen::Vector3f x(1.0f, -2.0f, 0.25f);
  Eigen::Vector3f b = a * x;
  Eigen::Matrix3f factor = a;
  PEXPECT_TRUE(detail::CholeskySolve(factor.data(), 3, b.data(), 1));
  PEXPECT_NEAR((b - x).cwiseAbs().maxCoeff(), 0.0f, 1e-6f);
}

PTEST(CholeskySolve, RefusesWhatIsNotPositiveDefinite) {
  Mat<3> indefinite = Mat<3>::Identity();
  indefinite(2, 2) = -1.0;
  Vec<3> b = Vec<3>::Ones();
  PEXPECT_FALSE(detail::CholeskySolve(indefinite.data(), 3, b.data(), 1));
  Mat<3> singular = Mat<3>::Ones();  // rank one
  b = Vec<3>::Ones();
  PEXPECT_FALSE(detail::CholeskySolve(singular.data(), 3, b.data(), 1));
  Mat<3> bad = Mat<3>::Identity();
  bad(1, 1) = std::numeric_limits<double>::quiet_NaN();
  b = Vec<3>::Ones();
  PEXPECT_FALSE(detail::CholeskySolve(bad.data(), 3, b.data(), 1));
}

}  // namespace
}  // namespace planecal
