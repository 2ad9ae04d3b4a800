// Geometry against hand-computed values, in float and double.
#include "planecal/geometry.h"

#include <Eigen/SVD>
#include <cmath>
#include <limits>

#include "planecal/internal/small_geometry.h"
#include "planecal/scalar.h"
#include "ptest.h"

namespace planecal {
namespace {

template <typename S>
S Tol() {
  return S(20) * ScalarTraits<S>::kEpsilon;  // float 2e-4, double 2e-9
}

template <typename S>
double MaxAbsDiff(const Mat3<S>& a, const Mat3<S>& b) {
  return static_cast<double>((a - b).cwiseAbs().maxCoeff());
}

template <typename S>
void CheckHatIsCrossProduct() {
  const Vec3<S> w(S(1), S(-2), S(3));
  const Vec3<S> v(S(0.5), S(4), S(-1));
  PEXPECT_NEAR((Hat(w) * v - w.cross(v)).norm(), 0, Tol<S>());
}

template <typename S>
void CheckExpQuarterTurnAboutZ() {
  const S half_pi = ScalarTraits<S>::kPi / S(2);
  Mat3<S> expected;  // written out by hand
  expected << S(0), S(-1), S(0), S(1), S(0), S(0), S(0), S(0), S(1);
  PEXPECT_NEAR(MaxAbsDiff(ExpSO3(Vec3<S>(S(0), S(0), half_pi)), expected), 0, Tol<S>());
  PEXPECT_NEAR(MaxAbsDiff(RotZ(half_pi), expected), 0, Tol<S>());
  Mat3<S> rx;
  rx << S(1), S(0), S(0), S(0), S(0), S(-1), S(0), S(1), S(0);
  PEXPECT_NEAR(MaxAbsDiff(RotX(half_pi), rx), 0, Tol<S>());
}

template <typename S>
void CheckLogInvertsExp() {
  const Vec3<S> cases[] = {
      Vec3<S>(S(1e-7), S(-2e-7), S(3e-8)),  // series branch
      Vec3<S>(S(0.1), S(-0.2), S(0.3)),
      Vec3<S>(S(1.0), S(0.5), S(-1.2)),
      Vec3<S>(S(0), S(3.1), S(0)),            // near pi
      Vec3<S>(S(-1.7), S(1.7), S(1.0)),
  };
  for (const Vec3<S>& w : cases) {
    const Vec3<S> back = LogSO3(ExpSO3(w));
    PEXPECT_NEAR((back - w).norm(), 0, S(5) * Tol<S>());
  }
  // Exactly pi about x: either sign of the axis is the same rotation.
  const Mat3<S> flip = RotX(ScalarTraits<S>::kPi);
  PEXPECT_NEAR(MaxAbsDiff(ExpSO3(LogSO3(flip)), flip), 0, S(5) * Tol<S>());
}

template <typename S>
void CheckNearestRotationOfSeedResult() {
  // method.md: the seed's printed rotation with the sign slip of r22 fixed.
  Mat3<S> printed;
  printed << S(0.0916), S(-0.1551), S(-0.9836), S(-0.9633), S(-0.2642), S(-0.0481), S(-0.2524),
      S(0.9519), S(-0.1736);
  const Mat3<S> r = NearestRotation(printed);
  PEXPECT_NEAR(MaxAbsDiff<S>(r.transpose() * r, Mat3<S>::Identity()), 0, Tol<S>());
  PEXPECT_NEAR(r.determinant(), 1, Tol<S>());
  PEXPECT_LT(MaxAbsDiff(r, printed), S(1e-3));  // printed to four decimals
  // A reflection is mapped to a proper rotation, never returned as is.
  Mat3<S> reflect = Mat3<S>::Identity();
  reflect(2, 2) = S(-1);
  PEXPECT_NEAR(NearestRotation(reflect).determinant(), 1, Tol<S>());
  // Against the polar factor by SVD, U V^T, on a rotation with 5 % of noise
  // in every entry (singular values 0.9 to 1.1, determinant positive).
  Mat3<S> noisy = ExpSO3(Vec3<S>(S(0.3), S(-1.1), S(2.0)));
  for (int i = 0; i < 9; ++i) noisy(i) += S(0.05) * std::sin(S(3.7) * S(i + 1));
  const Eigen::JacobiSVD<Mat3<double>> svd(noisy.template cast<double>(), Eigen::ComputeFullU | Eigen::ComputeFullV);
  PEXPECT_GT((svd.matrixU() * svd.matrixV().transpose()).determinant(), 0.0);
  const Mat3<double> polar = svd.matrixU() * svd.matrixV().transpose();
  PEXPECT_NEAR(MaxAbsDiff<double>(NearestRotation(noisy).template cast<double>(), polar), 0, 4 * Tol<S>());
  // Not finite in, not finite out.
  Mat3<S> bad = Mat3<S>::Identity();
  bad(1, 2) = std::numeric_limits<S>::quiet_NaN();
  PEXPECT_FALSE(std::isfinite(NearestRotation(bad)(0, 0)));
}

template <typename S>
void CheckQuaternionReader() {
  const Result<Quat<S>> identity = QuaternionFromWxyz(S(1), S(0), S(0), S(0));
  PASSERT_TRUE(identity.ok());
  PEXPECT_NEAR(MaxAbsDiff<S>(identity->toRotationMatrix(), Mat3<S>::Identity()), 0, Tol<S>());
  // 90 degrees about z, written as cos 45, 0, 0, sin 45 to 7 digits.
  const Result<Quat<S>> qz = QuaternionFromWxyz(S(0.7071068), S(0), S(0), S(0.7071068));
  PASSERT_TRUE(qz.ok());
  PEXPECT_NEAR(MaxAbsDiff(qz->toRotationMatrix(), RotZ(ScalarTraits<S>::kPi / S(2))), 0, Tol<S>());
  PEXPECT_NEAR(qz->norm(), 1, Tol<S>());
  // Norm off by up to 1e-3 is normalised; more is rejected.
  PEXPECT_TRUE(QuaternionFromWxyz(S(1.0009), S(0), S(0), S(0)).ok());
  PEXPECT_EQ(QuaternionFromWxyz(S(2), S(0), S(0), S(0)).status(), Status::kBadInput);
  PEXPECT_EQ(QuaternionFromWxyz(S(0), S(0), S(0), S(0)).status(), Status::kBadInput);
  PEXPECT_EQ(QuaternionFromWxyz(std::numeric_limits<S>::quiet_NaN(), S(0), S(0), S(0)).status(),
             Status::kBadInput);
  PEXPECT_EQ(QuaternionFromWxyz(std::numeric_limits<S>::infinity(), S(0), S(0), S(0)).status(),
             Status::kBadInput);
}

template <typename S>
void CheckSlerp() {
  const S pi = ScalarTraits<S>::kPi;
  const Quat<S> q0 = Quat<S>::Identity();
  const Quat<S> q1(RotZ(pi / S(2)));
  const Quat<S> mid = Slerp(q0, q1, S(0.5));
  PEXPECT_NEAR(MaxAbsDiff(mid.toRotationMatrix(), RotZ(pi / S(4))), 0, Tol<S>());
  // -q1 is the same rotation: slerp must still take the short way.
  const Quat<S> q1_neg(-q1.w(), -q1.x(), -q1.y(), -q1.z());
  const Quat<S> mid_neg = Slerp(q0, q1_neg, S(0.5));
  PEXPECT_NEAR(MaxAbsDiff(mid_neg.toRotationMatrix(), RotZ(pi / S(4))), 0, Tol<S>());
  // End points.
  PEXPECT_NEAR(MaxAbsDiff(Slerp(q0, q1, S(1)).toRotationMatrix(), RotZ(pi / S(2))), 0, Tol<S>());

  Transform<S> a;
  a.translation = Vec3<S>(S(100), S(0), S(10));
  Transform<S> b;
  b.rotation = RotX(pi / S(3));
  b.translation = Vec3<S>(S(200), S(-40), S(10));
  const Transform<S> m = Interpolate(a, b, S(0.25));
  PEXPECT_NEAR((m.translation - Vec3<S>(S(125), S(-10), S(10))).norm(), 0, S(100) * Tol<S>());
  PEXPECT_NEAR(MaxAbsDiff(m.rotation, RotX(pi / S(12))), 0, Tol<S>());
}

template <typename S>
void CheckTransformAlgebra() {
  Transform<S> flange_T_sensor;
  flange_T_sensor.rotation = ExpSO3(Vec3<S>(S(0.3), S(-0.1), S(0.7)));
  flange_T_sensor.translation = Vec3<S>(S(34.9), S(0.15), S(200));
  const Vec3<S> p_sensor(S(10), S(0), S(150));
  const Vec3<S> p_flange = flange_T_sensor * p_sensor;
  PEXPECT_NEAR((flange_T_sensor.Inverse() * p_flange - p_sensor).norm(), 0, S(1000) * Tol<S>());
  const Transform<S> identity = flange_T_sensor * flange_T_sensor.Inverse();
  PEXPECT_NEAR(MaxAbsDiff<S>(identity.rotation, Mat3<S>::Identity()), 0, Tol<S>());
  PEXPECT_NEAR(identity.translation.norm(), 0, S(1000) * Tol<S>());
}

template <typename S>
void CheckDhHandComputed() {
  const S pi = ScalarTraits<S>::kPi;
  // Two-link planar arm, 100 mm links, q = (90, -90) degrees: the tip is at
  // (0,100) + (100,0) = (100, 100, 0) with the base orientation.
  const DhJoint<S> planar[2] = {{S(100), S(0), S(0), S(0)}, {S(100), S(0), S(0), S(0)}};
  const S q_planar[2] = {pi / S(2), -pi / S(2)};
  const Result<Transform<S>> tip = ForwardKinematics<S>(planar, q_planar);
  PASSERT_TRUE(tip.ok());
  PEXPECT_NEAR((tip->translation - Vec3<S>(S(100), S(100), S(0))).norm(), 0, S(1000) * Tol<S>());
  PEXPECT_NEAR(MaxAbsDiff<S>(tip->rotation, Mat3<S>::Identity()), 0, Tol<S>());

  // Joint 1 (a 0, alpha 90 deg, d 10), joint 2 (a 20): at q = (0, 0)
  // T = Tz(10) Rx(90) Tx(20): t = (20, 0, 10), R = Rx(90). At q1 = 90 deg
  // the whole arm turns about z: t = (0, 20, 10), R = Rz(90) Rx(90).
  const DhJoint<S> spatial[2] = {{S(0), pi / S(2), S(10), S(0)}, {S(20), S(0), S(0), S(0)}};
  const S q0[2] = {S(0), S(0)};
  const Result<Transform<S>> t0 = ForwardKinematics<S>(spatial, q0);
  PASSERT_TRUE(t0.ok());
  PEXPECT_NEAR((t0->translation - Vec3<S>(S(20), S(0), S(10))).norm(), 0, S(100) * Tol<S>());
  PEXPECT_NEAR(MaxAbsDiff(t0->rotation, RotX(pi / S(2))), 0, Tol<S>());
  const S q1[2] = {pi / S(2), S(0)};
  const Result<Transform<S>> t1 = ForwardKinematics<S>(spatial, q1);
  PASSERT_TRUE(t1.ok());
  PEXPECT_NEAR((t1->translation - Vec3<S>(S(0), S(20), S(10))).norm(), 0, S(100) * Tol<S>());
  Mat3<S> r1;  // Rz(90) Rx(90) by hand
  r1 << S(0), S(0), S(1), S(1), S(0), S(0), S(0), S(1), S(0);
  PEXPECT_NEAR(MaxAbsDiff(t1->rotation, r1), 0, Tol<S>());

  // The offset is added to the joint angle.
  const DhJoint<S> offset_joint[1] = {{S(50), S(0), S(0), pi / S(2)}};
  const S q_zero[1] = {S(0)};
  const Result<Transform<S>> t_off = ForwardKinematics<S>(offset_joint, q_zero);
  PASSERT_TRUE(t_off.ok());
  PEXPECT_NEAR((t_off->translation - Vec3<S>(S(0), S(50), S(0))).norm(), 0, S(100) * Tol<S>());
}

template <typename S>
void CheckDhRejectsBadInput() {
  const DhJoint<S> joints[2] = {{S(100), S(0), S(0), S(0)}, {S(100), S(0), S(0), S(0)}};
  const S one[1] = {S(0)};
  const S two_nan[2] = {S(0), std::numeric_limits<S>::quiet_NaN()};
  PEXPECT_EQ((ForwardKinematics<S>(joints, one).status()), Status::kBadInput);
  PEXPECT_EQ((ForwardKinematics<S>(joints, two_nan).status()), Status::kBadInput);
  PEXPECT_EQ((ForwardKinematics<S>(Span<const DhJoint<S>>(), Span<const S>()).status()), Status::kBadInput);
}

}  // namespace

PTEST(Geometry, HatIsCrossProductFloat) { CheckHatIsCrossProduct<float>(); }
PTEST(Geometry, HatIsCrossProductDouble) { CheckHatIsCrossProduct<double>(); }
PTEST(Geometry, ExpQuarterTurnFloat) { CheckExpQuarterTurnAboutZ<float>(); }
PTEST(Geometry, ExpQuarterTurnDouble) { CheckExpQuarterTurnAboutZ<double>(); }
PTEST(Geometry, LogInvertsExpFloat) { CheckLogInvertsExp<float>(); }
PTEST(Geometry, LogInvertsExpDouble) { CheckLogInvertsExp<double>(); }
PTEST(Geometry, NearestRotationFloat) { CheckNearestRotationOfSeedResult<float>(); }
PTEST(Geometry, NearestRotationDouble) { CheckNearestRotationOfSeedResult<double>(); }
PTEST(Geometry, QuaternionReaderFloat) { CheckQuaternionReader<float>(); }
PTEST(Geometry, QuaternionReaderDouble) { CheckQuaternionReader<double>(); }
PTEST(Geometry, SlerpFloat) { CheckSlerp<float>(); }
PTEST(Geometry, SlerpDouble) { CheckSlerp<double>(); }
PTEST(Geometry, TransformAlgebraFloat) { CheckTransformAlgebra<float>(); }
PTEST(Geometry, TransformAlgebraDouble) { CheckTransformAlgebra<double>(); }
PTEST(Geometry, DhHandComputedFloat) { CheckDhHandComputed<float>(); }
PTEST(Geometry, DhHandComputedDouble) { CheckDhHandComputed<double>(); }
PTEST(Geometry, DhRejectsBadInputFloat) { CheckDhRejectsBadInput<float>(); }
PTEST(Geometry, DhRejectsBadInputDouble) { CheckDhRejectsBadInput<double>(); }

// A time count in float: what the 64-bit conversion gives where it fits
// 32 bits, and within a rounding unit of it beyond, on either side.
PTEST(Geometry, MicrosecondsInFloat) {
  const std::int64_t counts[] = {0,           1,           -1,          999999,        -2147483647 - 1, 2147483647,
                                 2147483648LL, -2147483649LL, 5000000003LL, -5000000003LL, 1LL << 40,
                                 (1LL << 62) + 12345, -(1LL << 62) - 777};
  for (const std::int64_t us : counts) {
    const double got = static_cast<double>(detail::Microseconds<float>(us));
    const double want = static_cast<double>(static_cast<float>(us));
    if (us >= -2147483647 - 1 && us <= 2147483647) {
      PEXPECT_EQ(got, want);
    } else {
      PEXPECT_LE(std::fabs(got - want), 1.2e-7 * std::fabs(want));
    }
  }
  PEXPECT_EQ(detail::Microseconds<double>(5000000003LL), 5000000003.0);
}

}  // namespace planecal
