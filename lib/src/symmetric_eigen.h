// Internal: the eigen-decomposition of a small symmetric matrix by cyclic
// Jacobi rotations, on raw column-major storage so that one routine serves
// every size (Eigen's JacobiSVD is one instantiation per size, with three
// matrices of workspace beside its input). Not part of the API.
#pragma once

namespace planecal {
namespace detail {

// Diagonalises the symmetric n x n matrix `a` (column-major, overwritten) by
// Jacobi rotations: on return values[0..n) holds the eigenvalues in
// descending order and column k of `v` (column-major, n x n) the unit
// eigenvector of values[k]. A rotation is skipped once its element is
// negligible against the geometric mean of its two diagonal entries, so
// small eigenvalues of a positive semi-definite matrix keep their relative
// accuracy. Work is bounded (at most kJacobiMaxSweeps sweeps). Returns false,
// with the outputs unspecified, when `a` holds a non-finite value or the
// sweeps run out.
// Instantiated for float and double.
inline constexpr int kJacobiMaxSweeps = 60;
template <typename T>
bool SymmetricEigen(T* a, int n, T* v, T* values);

}  // namespace detail
}  // namespace planecal
