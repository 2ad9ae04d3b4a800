/// \file
/// Rigid-body geometry of method.md: rotations, quaternions, slerp, standard DH.
///
/// Naming: a_T_b maps points from frame b into frame a (p_a = a_T_b * p_b);
/// compose only where the inner letters match: base_T_sensor =
/// base_T_flange * flange_T_sensor.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "planecal/span.h"
#include "planecal/status.h"

namespace planecal {

/// A fixed-size column 2-vector.
template <typename S>
using Vec2 = Eigen::Matrix<S, 2, 1>;
/// A fixed-size column 3-vector.
template <typename S>
using Vec3 = Eigen::Matrix<S, 3, 1>;
/// A fixed-size 2x2 matrix.
template <typename S>
using Mat2 = Eigen::Matrix<S, 2, 2>;
/// A fixed-size 3x3 matrix.
template <typename S>
using Mat3 = Eigen::Matrix<S, 3, 3>;
/// A quaternion (Eigen's w, x, y, z).
template <typename S>
using Quat = Eigen::Quaternion<S>;

/// A rigid transform p_a = rotation * p_b + translation.
template <typename S>
struct Transform {
  Mat3<S> rotation = Mat3<S>::Identity();  ///< orthonormal, det +1
  Vec3<S> translation = Vec3<S>::Zero();   ///< mm

  /// The point p of frame b in frame a.
  Vec3<S> operator*(const Vec3<S>& p) const { return rotation * p + translation; }
  /// The composition a_T_c = (*this) a_T_b * b_T_c (other).
  Transform operator*(const Transform& other) const {
    Transform out;
    out.rotation = rotation * other.rotation;
    out.translation = rotation * other.translation + translation;
    return out;
  }
  /// b_T_a of this a_T_b.
  Transform Inverse() const {
    Transform out;
    out.rotation = rotation.transpose();
    out.translation = -(out.rotation * translation);
    return out;
  }
};

/// A plate placement n . p_base + offset = 0, |n| = 1.
template <typename S>
struct Plane {
  Vec3<S> normal = Vec3<S>(S(0), S(0), S(1));  ///< unit normal, base frame
  S offset = S(0);                              ///< mm
};

/// The skew-symmetric matrix with Hat(w) * v == w.cross(v).
template <typename S>
Mat3<S> Hat(const Vec3<S>& w);

/// Rotation matrix of the rotation vector w (axis * angle, radians); a series
/// is used near zero so small angles keep full precision.
template <typename S>
Mat3<S> ExpSO3(const Vec3<S>& w);

/// Rotation vector of a rotation matrix, angle in [0, pi]. rotation must be
/// orthonormal with det +1.
template <typename S>
Vec3<S> LogSO3(const Mat3<S>& rotation);

/// The rotation nearest to m in the Frobenius norm (SVD, det forced to +1).
template <typename S>
Mat3<S> NearestRotation(const Mat3<S>& m);

/// Angle in radians of the rotation that takes a to b.
template <typename S>
S RotationAngle(const Mat3<S>& a, const Mat3<S>& b);

/// Elementary rotation about x (radians).
template <typename S>
Mat3<S> RotX(S angle);
/// Elementary rotation about z (radians).
template <typename S>
Mat3<S> RotZ(S angle);

/// A unit quaternion from w x y z.
/// @returns
/// - the normalised quaternion.
/// - kBadInput: a component is not finite or the norm differs from 1 by more
///   than 1e-3 (the contract's rule).
template <typename S>
Result<Quat<S>> QuaternionFromWxyz(S w, S x, S y, S z);

/// Spherical linear interpolation on the shorter arc, fraction in [0, 1].
template <typename S>
Quat<S> Slerp(const Quat<S>& q0, const Quat<S>& q1, S fraction);

/// Interpolates a transform: linear in translation, slerp in rotation.
template <typename S>
Transform<S> Interpolate(const Transform<S>& a, const Transform<S>& b, S fraction);

/// One standard Denavit-Hartenberg joint (seed eq. 1):
/// A = Rz(theta) Tz(d) Tx(a) Rx(alpha), theta = q + theta_offset.
template <typename S>
struct DhJoint {
  S a = S(0);             ///< link length, mm
  S alpha = S(0);         ///< link twist, rad
  S d = S(0);             ///< link offset, mm
  S theta_offset = S(0);  ///< joint angle offset, rad
};

/// The transform of one DH link at joint angle q.
template <typename S>
Transform<S> DhLink(const DhJoint<S>& joint, S q);

/// base_T_flange = A_1 ... A_N for joint angles q.
/// @returns
/// - the flange pose.
/// - kBadInput: the table is empty, the counts differ, or an angle or
///   parameter is not finite.
template <typename S>
Result<Transform<S>> ForwardKinematics(Span<const DhJoint<S>> joints, Span<const S> q);

/// True when every element is finite.
template <typename Derived>
bool AllFinite(const Eigen::MatrixBase<Derived>& m) {
  return ((m - m).array() == (m - m).array()).all();
}

}  // namespace planecal
