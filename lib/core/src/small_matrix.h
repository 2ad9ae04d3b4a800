// Internal: small dense symmetric routines on raw column-major storage, so
// that one routine per scalar type serves every size (Eigen instantiates its
// decompositions once per size and type, and JacobiSVD keeps three matrices
// of workspace beside its input). Not part of the API.
#pragma once

#include <cstdint>

namespace planecal {
namespace detail {

// Diagonalises the symmetric n x n matrix `a` (column-major, overwritten) by
// Jacobi rotations: on return values[0..n) holds the eigenvalues in
// descending order and column k of `v` (column-major, n x n) the unit
// eigenvector of values[k]; v = nullptr gives the eigenvalues alone (the
// same values, the rotations not accumulated). A rotation is skipped once
// its element is negligible against the geometric mean of its two diagonal
// entries, so small eigenvalues of a positive semi-definite matrix keep
// their relative accuracy. Work is bounded (at most kJacobiMaxSweeps sweeps). Returns false,
// with the outputs unspecified, when `a` holds a non-finite value or the
// sweeps run out.
// Instantiated for float and double.
inline constexpr int kJacobiMaxSweeps = 60;
template <typename T>
bool SymmetricEigen(T* a, int n, T* v, T* values);

// The singular values of the m x n matrix `a` (column-major, m >= n,
// overwritten) in descending order in values[0..n), and in the columns of
// `v` (column-major, n x n) the right singular vectors in the same order,
// by one-sided Jacobi rotations (Hestenes): a's columns are turned until
// they are orthogonal, and their norms are the values. Each value keeps
// the relative accuracy of a's columns, so the small ones of a triangular
// factor are resolved where the eigenvalues of its square (the normal
// equations) would be lost. Work is bounded (kJacobiMaxSweeps sweeps).
// Returns false, with the outputs unspecified, when `a` holds a non-finite
// value or the sweeps run out. Instantiated for float and double.
template <typename T>
bool SingularValues(T* a, int m, int n, T* v, T* values);

// Solves a x = b for a symmetric positive definite n x n `a` (column-major,
// overwritten by its Cholesky factor) and `nrhs` right-hand sides `b`
// (column-major n x nrhs, overwritten by x). Returns false, with b
// unspecified, when a pivot is not positive and finite (a is not positive
// definite to working precision, or not finite). Instantiated for float and
// double.
template <typename T>
bool CholeskySolve(T* a, int n, T* b, int nrhs);

// The k-th smallest of a[0, n) (k < n, no NaN), a reordered. Quickselect
// with a branch-free partition (std::nth_element's partition mispredicts
// about every other comparison on random data) and a median-of-three
// pivot; bounded work. Instantiated for float, double and std::uint32_t
// (the bit patterns of non-negative floats).
template <typename T>
T SelectKth(T* a, std::uint32_t n, std::uint32_t k);

}  // namespace detail
}  // namespace planecal
