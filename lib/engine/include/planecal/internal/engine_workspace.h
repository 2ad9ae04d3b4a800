/// \file
/// Internal: the scratch memory of the engine's solves, held in the Engine
/// object instead of on the stack (so that Solve needs a few KB of stack
/// whatever the capacities). The closed form, the line-direction
/// initialiser and the refinement run one after another and share one
/// buffer; each constructs its part in place. Not part of the API.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>
#include <new>

#include "planecal/config.h"
#include "planecal/geometry.h"

namespace planecal {

namespace detail {

template <typename S>
using Vec6 = Eigen::Matrix<S, 6, 1>;
template <typename S>
using Mat6 = Eigen::Matrix<S, 6, 6>;
template <typename S>
using Mat63 = Eigen::Matrix<S, 6, 3>;

// Per-capture residual r (3) of method.md's moment form and its Jacobians.
// Hand eye, perturbed on the right (the sensor side): flange_R_sensor Exp(w),
// flange_t_sensor + v, columns [w (3), v (3)]. The capture's plate, perturbed
// in its tangent plane: normal + TangentBasis(normal) u renormalised,
// offset + e, columns [u (2), e (1)]. Tested against finite perturbations
// (tests/lib/engine_jacobian_test.cc).
// A sweep's capture adds the time offset tau (s) as a parameter of its
// three rows: their derivative is the plate offset's times n . v (a_2 has
// (n . v) tau beside the offset); a still capture leaves sweep false.
template <typename S>
struct CaptureTerms {
  Vec3<S> r;
  Eigen::Matrix<S, 3, 6> J_r_wrt_hand_eye_right;
  Eigen::Matrix<S, 3, 3> J_r_wrt_plane_tangent;
  bool ok;
  bool sweep = false;
  S nv = S(0);  // a sweep's n . v, mm/s
  Vec3<S> J_r_wrt_tau() const { return J_r_wrt_plane_tangent.col(2) * nv; }
};

// A sweep's fourth row, its drift in time (no tau term), and its
// Jacobians: a separate evaluation, so that a still capture's terms (and
// every frame that holds them) stay as small as before sweeps.
template <typename S>
struct DriftTerms {
  S r_t;
  Eigen::Matrix<S, 1, 6> J_rt_wrt_hand_eye_right;
  Eigen::Matrix<S, 1, 3> J_rt_wrt_plane_tangent;
  bool ok;
};

// The time offset's row and column of a reduced information matrix
// (StationInformation::Reduce).
template <typename T>
struct TauBlock {
  Vec6<T> h_ct;  // coupling with the hand eye
  T h_tt;
};

// The square root of a capture's information about its line b = (b0, b2)
// (W = L L^T, L lower triangular), for the pose-weighted residual L^T (b - b_hat).
template <typename S>
struct LineWeight {
  S l00 = S(0);
  S l10 = S(0);
  S l11 = S(0);
};

// One station's information (J^T J of its captures' weighted rows): the
// hand eye's block, the plate's, their coupling and the time offset's rows.
// Accumulated in T from terms evaluated in S (Engine::Predict: T = double
// whatever the engine's scalar).
template <typename T>
struct StationInformation {
  Mat6<T> h_cc;
  Mat63<T> h_cs;
  Mat3<T> h_ss;
  TauBlock<T> tau;  // the time offset's (zero without sweeps)
  Vec3<T> h_st;     // the time offset's coupling with the plate

  void Clear() {
    h_cc.setZero();
    h_cs.setZero();
    h_ss.setZero();
    tau.h_ct.setZero();
    tau.h_tt = T(0);
    h_st.setZero();
  }

  template <typename S>
  void Add(const CaptureTerms<S>& t, T w) {
    const Eigen::Matrix<T, 3, 6> jc = t.J_r_wrt_hand_eye_right.template cast<T>();
    const Eigen::Matrix<T, 3, 3> js = t.J_r_wrt_plane_tangent.template cast<T>();
    h_cc += w * jc.transpose() * jc;
    h_cs += w * jc.transpose() * js;
    h_ss += w * js.transpose() * js;
    if (!t.sweep) return;
    const Vec3<T> jt = t.J_r_wrt_tau().template cast<T>();
    tau.h_ct += w * jc.transpose() * jt;
    tau.h_tt += w * jt.squaredNorm();
    h_st += w * js.transpose() * jt;
  }

  // A sweep's drift row (no tau term).
  template <typename S>
  void AddDrift(const DriftTerms<S>& d, T w) {
    const Eigen::Matrix<T, 1, 6> jc1 = d.J_rt_wrt_hand_eye_right.template cast<T>();
    const Eigen::Matrix<T, 1, 3> js1 = d.J_rt_wrt_plane_tangent.template cast<T>();
    h_cc += w * jc1.transpose() * jc1;
    h_cs += w * jc1.transpose() * js1;
    h_ss += w * js1.transpose() * js1;
  }

  // The plate eliminated by a Schur complement: the hand eye's reduced
  // block and the time offset's. Not finite when the plate's block is not
  // positive definite. Defined in engine_predict.cc, its user.
  void Reduce(Mat6<T>* h_red, TauBlock<T>* tau_red) const;
};

// The translation step shared by both initialisers: per station sums from
// which the plate offsets are eliminated.
template <typename S>
struct TranslationWork {
  Mat3<S> gg[kMaxStations];
  Vec3<S> g_sum[kMaxStations];
  Vec3<S> g_rhs[kMaxStations];
  S rhs_sum[kMaxStations];
  S n_s[kMaxStations];
};

template <typename S>
struct ClosedFormWork {
  std::uint16_t group_of[kMaxCaptures];
  Vec3<S> station_normal_sum[kMaxStations];
  Vec3<S> normals[kMaxStations];
  Vec3<S> weakest_translation[kMaxStations];
  S best_spread[kMaxStations];
  TranslationWork<S> translation;
};

constexpr std::size_t MaxOf(std::size_t a, std::size_t b) { return a > b ? a : b; }

// Where row i of an upper-triangular n x n factor packed by rows starts:
// row i holds columns i..n-1.
constexpr int PackedRowStart(int i, int n) { return i * n - i * (i - 1) / 2; }

// Rotates the row x[0..n) (x[0..first) zero) into rows first..rows-1 of
// the upper-triangular n x n factor r packed by rows (TriangularFactor) by
// Givens rotations; x is overwritten, and what it holds past column
// rows-1 is the part the rows did not take (rows < n: r holds only its
// first rows). One routine per scalar for every size (engine_refine.cc).
template <typename S>
void AddRowToFactor(S* r, int n, S* x, int first, int rows);

// An upper-triangular n x n factor R, packed by rows (row i holds columns
// i..n-1), whose R^T R is the information of the rows rotated into it
// (AddRow): the square-root form of the normal equations. Its condition
// number is the square root of theirs, which is what lets the covariance
// run in float where the normal equations needed double.
template <typename S, int N>
struct TriangularFactor {
  S r[N * (N + 1) / 2];

  static constexpr int Index(int i, int j) { return PackedRowStart(i, N) + (j - i); }
  S& operator()(int i, int j) { return r[Index(i, j)]; }
  S operator()(int i, int j) const { return r[Index(i, j)]; }
  void Clear() {
    for (S& v : r) v = S(0);
  }
  // Rotates the row x (x[0..first) zero) into R by Givens rotations; x is
  // overwritten.
  void AddRow(S* x, int first) { AddRowToFactor(r, N, x, first, N); }
  // Adds the squared norm of column j (diag(J^T J)_j of the rows rotated
  // in) to *sum, term by term.
  void AddColumnSquaredNorm(int j, S* sum) const {
    for (int i = 0; i <= j; ++i) *sum += (*this)(i, j) * (*this)(i, j);
  }
};

// The line-direction initialiser, in S. Its two phases share bytes: the
// lifted linear systems (one station at a time), then the direction fit
// and the translation step.
template <typename S>
struct LineDirectionsWork {
  static constexpr int kLifted = 18;
  using MatL = Eigen::Matrix<S, kLifted, kLifted>;
  struct Lifted {
    MatL lifted;                                 // one station's factor, dense; overwritten by its SVD
    MatL lifted_vectors;                         // the factor, packed (TriangularFactor); then its right singular vectors
    Eigen::Matrix<S, kLifted, 1> lifted_values;  // and singular values, descending
    S phi[kLifted];                              // one capture's row of the lifted system
  };
  struct Directions {
    Vec3<S> direction_normals[7][kMaxStations];  // per evaluation of the cost
    Vec3<S> normals[kMaxStations];
    TranslationWork<S> translation;
  };
  Eigen::Matrix<S, kLifted, 1> best;  // the best station's null vector
  Mat6<S> rank1;                      // Y^T Y, diagonalised in place
  Mat6<S> rank1_vectors;
  Vec6<S> rank1_values;
  Mat3<S> lifted_start;  // the direction fit's start from it

  template <typename Phase>
  Phase* Begin() {
    static_assert(sizeof(Phase) <= sizeof(phase_) && alignof(Phase) <= alignof(double), "phase storage too small");
    return new (static_cast<void*>(phase_)) Phase;
  }

 private:
  alignas(double) unsigned char phase_[MaxOf(sizeof(Lifted), sizeof(Directions))];
};

// The refinement's Levenberg-Marquardt iterations.
template <typename S>
struct RefineSteps {
  // The step's parameters: the time offset's (with sweeps compiled in; held
  // at zero by a unit row when a solve has no sweeps), then the hand eye's.
  static constexpr int kParams = kSweepsCompiled ? 7 : 6;
  // A station's columns: its plate's three, the parameters, the residual.
  static constexpr int kColumns = 3 + kParams + 1;
  // Each station's weighted rows [J_plate J_params r] rotated into a
  // triangular factor at the current state: the iterations' normal
  // equations in the square-root form, whose condition number is the
  // square root of theirs. Formed in float, the normal equations' Schur
  // complement loses the weak direction of a near-degenerate geometry, and
  // float iterations on them wander along it by several sigmas
  // (EngineFloat.NearlyDegenerateWobbleIsRefusedOrRight).
  TriangularFactor<S, kColumns> stations[kMaxStations];
  Plane<S> planes_new[kMaxStations];
  S sorted[kMaxCaptures];  // the capture costs, reordered by the median's selection
};

// The covariance after them, of P parameters in the order the square-root
// form eliminates them: the time offset first (P = 7, with sweeps), then
// the hand eye. Each station's factor holds its plate's three columns
// ahead of the P, so its bottom rows are the P parameters' information
// with the plate eliminated; stacked into `reduced` they give the
// information of all P with every plate eliminated, and the hand eye's
// block of that the hand eye's with the time offset eliminated as well.
template <typename S, int P>
struct RefineCovariance {
  using MatP = Eigen::Matrix<S, P, P>;
  // Then K = A^-1 B in place of the plate's rows B beside its triangle A:
  // hss^-1 h_sc, the plate's share of a capture's reduced Jacobian.
  TriangularFactor<S, 3 + P> stations[kMaxStations];
  TriangularFactor<S, P> reduced;
  MatP r_inv;  // reduced's inverse (upper triangular)
  MatP meat;   // the sandwich's meat, whitened by r_inv; then the hand eye's covariance about the flange axes
  MatP cov;    // then the hand eye's block of r_inv r_inv^T, diagonalised
  S row[3 + P];  // a row on its way into a factor
};

template <typename S>
struct RefineWork {
  Plane<S> planes[kMaxStations];
  Vec3<S> pivots[kMaxStations];  // each plate's pivot (EvaluateCapture)
  S weights[kMaxCaptures];
  S scratch[kMaxCaptures];
  LineWeight<S> line_weight[kMaxCaptures];
  S sweep_lt[kSweepSlots];  // a sweep's drift row: one over its point sigma along z (pose-weighted)

  // The iterations' terms, then the covariance's in the same bytes.
  template <typename Phase>
  Phase* Begin() {
    static_assert(sizeof(Phase) <= sizeof(phase_) && alignof(Phase) <= alignof(double), "phase storage too small");
    return new (static_cast<void*>(phase_)) Phase;
  }

 private:
  alignas(double) unsigned char phase_[MaxOf(sizeof(RefineSteps<S>), sizeof(RefineCovariance<S, kSweepsCompiled ? 7 : 6>))];
};

// Engine::Predict: one station's information at a time (double), reduced
// into the hand eye's and the time offset's blocks.
struct PredictWork {
  StationInformation<double> station;  // one station at a time
  Mat3<double> plane_scatter;      // its lines' end points in the base frame
  Mat6<double> info;               // all stations, plates eliminated; then about the flange axes, scaled
  TauBlock<double> tau;            // the time offset's reduced blocks, all stations
  Mat6<double> vectors;            // the information's eigenvectors
  Vec6<double> values;             // and eigenvalues, descending
  Mat6<double> cov;                // the (pseudo-)inverse
};

// Raw storage for whichever phase runs; Begin constructs it in place.
template <typename S>
class EngineWorkspace {
 public:
  template <typename Work>
  Work* Begin() {
    static_assert(sizeof(Work) <= kBytes && alignof(Work) <= kAlign, "the workspace is too small");
    return new (static_cast<void*>(bytes_)) Work;
  }

 private:
  static constexpr std::size_t kAlign = alignof(double) > alignof(S) ? alignof(double) : alignof(S);
  static constexpr std::size_t kBytes =
      MaxOf(MaxOf(sizeof(ClosedFormWork<S>), sizeof(PredictWork)), MaxOf(sizeof(LineDirectionsWork<S>), sizeof(RefineWork<S>)));
  alignas(kAlign) unsigned char bytes_[kBytes];
};

}  // namespace detail
}  // namespace planecal
