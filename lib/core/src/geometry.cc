// Rigid-body geometry: implementations, instantiated for float and double.
#include "planecal/geometry.h"

#include <cmath>
#include <limits>
#include <type_traits>

#include "planecal/scalar.h"
#include "small_matrix.h"
#include "trig.h"

namespace planecal {

template <typename S>
Mat3<S> Hat(const Vec3<S>& w) {
  Mat3<S> m;
  m << S(0), -w.z(), w.y(), w.z(), S(0), -w.x(), -w.y(), w.x(), S(0);
  return m;
}

template <typename S>
Mat3<S> ExpSO3(const Vec3<S>& w) {
  const S theta2 = w.squaredNorm();
  const S theta = std::sqrt(theta2);
  const Mat3<S> k = Hat(w);
  S a;  // sin(theta) / theta
  S b;  // (1 - cos(theta)) / theta^2
  if (theta < ScalarTraits<S>::kSmallAngle) {
    a = S(1) - theta2 / S(6);
    b = S(0.5) - theta2 / S(24);
  } else {
    S sin_theta, cos_theta;
    detail::SinCos(theta, &sin_theta, &cos_theta);
    a = sin_theta / theta;
    b = (S(1) - cos_theta) / theta2;
  }
  return Mat3<S>::Identity() + a * k + b * (k * k);
}

template <typename S>
Vec3<S> LogSO3(const Mat3<S>& r) {
  const Vec3<S> vee(r(2, 1) - r(1, 2), r(0, 2) - r(2, 0), r(1, 0) - r(0, 1));
  // vee = 2 sin(theta) axis and trace = 1 + 2 cos(theta): the angle by
  // atan2, accurate near 0 and pi alike (acos loses half the digits there).
  const S c = (r.trace() - S(1)) / S(2);
  const S half_vee = vee.norm() / S(2);
  const S theta = detail::Atan2(half_vee, c);
  if (theta < ScalarTraits<S>::kSmallAngle) {
    return (S(0.5) + theta * theta / S(12)) * vee;
  }
  if (ScalarTraits<S>::kPi - theta < S(1e-2)) {
    // Near pi the antisymmetric part vanishes; take the axis from the
    // symmetric part, R + R^T = 2 cos(theta) I + 2 (1 - cos(theta)) a a^T.
    const Mat3<S> b = (r + r.transpose() - S(2) * c * Mat3<S>::Identity()) / (S(2) * (S(1) - c));
    int col = 0;
    b.diagonal().maxCoeff(&col);
    Vec3<S> axis = b.col(col) / std::sqrt(b(col, col));
    if (axis.dot(vee) < S(0)) axis = -axis;
    return theta * axis.normalized();
  }
  return (theta / (S(2) * half_vee)) * vee;
}

template <typename S>
Mat3<S> NearestRotation(const Mat3<S>& m) {
  // The rotation R maximising trace(R^T m), which is the nearest in the
  // Frobenius norm: with R the rotation of the unit quaternion q, the trace
  // is q^T K q for a symmetric 4x4 K of m's entries, so q is K's top
  // eigenvector (Horn 1987): the Jacobi routine the engine uses, not an SVD.
  Eigen::Matrix<S, 4, 4> k;
  k(0, 0) = m(0, 0) + m(1, 1) + m(2, 2);
  k(1, 1) = m(0, 0) - m(1, 1) - m(2, 2);
  k(2, 2) = -m(0, 0) + m(1, 1) - m(2, 2);
  k(3, 3) = -m(0, 0) - m(1, 1) + m(2, 2);
  k(0, 1) = k(1, 0) = m(2, 1) - m(1, 2);
  k(0, 2) = k(2, 0) = m(0, 2) - m(2, 0);
  k(0, 3) = k(3, 0) = m(1, 0) - m(0, 1);
  k(1, 2) = k(2, 1) = m(0, 1) + m(1, 0);
  k(1, 3) = k(3, 1) = m(0, 2) + m(2, 0);
  k(2, 3) = k(3, 2) = m(1, 2) + m(2, 1);
  Eigen::Matrix<S, 4, 4> vectors;
  Eigen::Matrix<S, 4, 1> values;
  if (!detail::SymmetricEigen<S>(k.data(), 4, vectors.data(), values.data())) {
    return Mat3<S>::Constant(std::numeric_limits<S>::quiet_NaN());  // m was not finite
  }
  const Eigen::Quaternion<S> q(vectors(0, 0), vectors(1, 0), vectors(2, 0), vectors(3, 0));
  return q.normalized().toRotationMatrix();
}

template <typename S>
S RotationAngle(const Mat3<S>& a, const Mat3<S>& b) {
  return LogSO3<S>(a.transpose() * b).norm();
}

template <typename S>
Mat3<S> RotX(S angle) {
  S s, c;
  detail::SinCos(angle, &s, &c);
  Mat3<S> m;
  m << S(1), S(0), S(0), S(0), c, -s, S(0), s, c;
  return m;
}

template <typename S>
Mat3<S> RotZ(S angle) {
  S s, c;
  detail::SinCos(angle, &s, &c);
  Mat3<S> m;
  m << c, -s, S(0), s, c, S(0), S(0), S(0), S(1);
  return m;
}

template <typename S>
Result<Quat<S>> QuaternionFromWxyz(S w, S x, S y, S z) {
  const Eigen::Matrix<S, 4, 1> v(w, x, y, z);
  if (!AllFinite(v)) return Status::kBadInput;
  const S norm = v.norm();
  if (std::abs(norm - S(1)) > S(1e-3)) return Status::kBadInput;
  return Quat<S>(w / norm, x / norm, y / norm, z / norm);
}

template <typename S>
Quat<S> Slerp(const Quat<S>& q0, const Quat<S>& q1, S fraction) {
  // The shorter arc (q and -q are one rotation); the angle by atan2 and the
  // library's sine (Eigen's slerp calls acos and sin).
  S d = q0.dot(q1);
  const S sign = d < S(0) ? S(-1) : S(1);
  d = std::abs(d);
  S scale0 = S(1) - fraction;
  S scale1 = fraction;
  if (d < S(1) - std::numeric_limits<S>::epsilon()) {
    const S sin_theta = std::sqrt(S(1) - d * d);
    const S theta = detail::Atan2(sin_theta, d);
    scale0 = detail::Sin((S(1) - fraction) * theta) / sin_theta;
    scale1 = detail::Sin(fraction * theta) / sin_theta;
  }
  Quat<S> out;
  out.coeffs() = scale0 * q0.coeffs() + (sign * scale1) * q1.coeffs();
  return out;
}

template <typename S>
Transform<S> Interpolate(const Transform<S>& a, const Transform<S>& b, S fraction) {
  Transform<S> out;
  out.translation = a.translation + fraction * (b.translation - a.translation);
  const Quat<S> qa(a.rotation);
  const Quat<S> qb(b.rotation);
  out.rotation = Slerp(qa, qb, fraction).toRotationMatrix();
  return out;
}

template <typename S>
Transform<S> DhLink(const DhJoint<S>& joint, S q) {
  const S theta = q + joint.theta_offset;
  Transform<S> out;
  out.rotation = RotZ(theta) * RotX(joint.alpha);
  S sin_theta, cos_theta;
  detail::SinCos(theta, &sin_theta, &cos_theta);
  out.translation = Vec3<S>(joint.a * cos_theta, joint.a * sin_theta, joint.d);
  return out;
}

template <typename S>
Result<Transform<S>> ForwardKinematics(Span<const DhJoint<S>> joints, Span<const S> q) {
  if (joints.empty() || joints.size() != q.size()) return Status::kBadInput;
  Transform<S> base_T_link;
  for (std::size_t i = 0; i < joints.size(); ++i) {
    const DhJoint<S>& j = joints[i];
    if (!std::isfinite(q[i]) || !std::isfinite(j.a) || !std::isfinite(j.alpha) || !std::isfinite(j.d) ||
        !std::isfinite(j.theta_offset)) {
      return Status::kBadInput;
    }
    base_T_link = base_T_link * DhLink(j, q[i]);
  }
  return base_T_link;
}

#define PLANECAL_INSTANTIATE_GEOMETRY(S)                                                  \
  template Mat3<S> Hat<S>(const Vec3<S>&);                                                \
  template Mat3<S> ExpSO3<S>(const Vec3<S>&);                                             \
  template Vec3<S> LogSO3<S>(const Mat3<S>&);                                             \
  template Mat3<S> NearestRotation<S>(const Mat3<S>&);                                    \
  template S RotationAngle<S>(const Mat3<S>&, const Mat3<S>&);                            \
  template Mat3<S> RotX<S>(S);                                                            \
  template Mat3<S> RotZ<S>(S);                                                            \
  template Result<Quat<S>> QuaternionFromWxyz<S>(S, S, S, S);                             \
  template Quat<S> Slerp<S>(const Quat<S>&, const Quat<S>&, S);                           \
  template Transform<S> Interpolate<S>(const Transform<S>&, const Transform<S>&, S);      \
  template Transform<S> DhLink<S>(const DhJoint<S>&, S);                                  \
  template Result<Transform<S>> ForwardKinematics<S>(Span<const DhJoint<S>>, Span<const S>);

PLANECAL_INSTANTIATE_GEOMETRY(float)
PLANECAL_INSTANTIATE_GEOMETRY(double)

}  // namespace planecal
