// Every analytic Jacobian of the engine (engine_terms.h) against a central
// finite difference of the perturbation it is defined for: the capture
// residual's hand-eye block (right perturbation, sensor side) and plate block
// (tangent plane), in the point-weighted and the pose-weighted form, and the
// line's Jacobian with respect to the robot pose (left perturbation, base
// side). Float and double, with the tolerances each resolves.
#include <cmath>

#include "engine_terms.h"
#include "ptest.h"

namespace planecal {
namespace {

using detail::CaptureTerms;
using detail::LineWeight;

// A capture that sees the plate z = -5 (normal +z) from a tilted sensor, its
// moments from 41 points on the line the truth gives, with a +-0.02 mm
// alternating offset (so the residual scatter, and its row, are not zero).
template <typename S>
struct JacobianScene {
  Transform<S> flange_T_sensor;
  Transform<S> base_T_flange;
  Plane<S> plane;
  Capture<S> capture;
  bool ok = false;

  JacobianScene() {
    flange_T_sensor.rotation = ExpSO3<S>(Vec3<S>(S(0.2), S(-0.1), S(0.3)));
    flange_T_sensor.translation = Vec3<S>(S(10), S(-20), S(80));
    base_T_flange.rotation = ExpSO3<S>(Vec3<S>(S(3.0), S(0.25), S(-0.15)));
    base_T_flange.translation = Vec3<S>(S(400), S(50), S(300));
    plane.normal = Vec3<S>(S(0.1), S(-0.05), S(1)).normalized();
    plane.offset = S(-5);
    // The truth's line in the sensor frame, a0 x + a1 z + a2 = 0, moved off
    // by a small amount so the residual is not zero at the evaluation point.
    const Vec3<S> x_base = base_T_flange.rotation * flange_T_sensor.rotation.col(0);
    const Vec3<S> z_base = base_T_flange.rotation * flange_T_sensor.rotation.col(2);
    const Vec3<S> o = base_T_flange.rotation * flange_T_sensor.translation + base_T_flange.translation;
    const S a0 = plane.normal.dot(x_base), a1 = plane.normal.dot(z_base);
    const S a2 = plane.normal.dot(o) + plane.offset + S(0.3);
    Moments<S> m;
    for (int i = 0; i <= 40; ++i) {
      const S x = S(-20) + S(i);
      m.Add(x, -(a0 * x + a2) / a1 + (i % 2 == 0 ? S(0.02) : S(-0.02)));
    }
    const Result<Capture<S>> made = Capture<S>::Make(base_T_flange, m, 0);
    ok = made.ok();
    if (ok) capture = *made;
  }
};

// Largest |finite difference - analytic| over a column, relative to
// max(1, |analytic column|).
template <int R>
double ColumnError(const Eigen::Matrix<double, R, 1>& fd, const Eigen::Matrix<double, R, 1>& analytic) {
  const double scale = std::max(1.0, analytic.norm());
  return (fd - analytic).norm() / scale;
}

// The finite differences are taken in double (step 1e-6, which resolves
// about 1e-8 here) on the same scene; the float instance's analytic
// Jacobian is held to them within what float's 24 bits give through the
// chain of products and its own rounding of the scene (measured worst
// 2.5e-4 relative, the pose-weighted hand-eye block).
template <typename S>
constexpr double Tolerance() {
  return sizeof(S) == 8 ? 1e-6 : 1e-3;
}
template <typename S>
Eigen::Matrix<double, 3, 1> Cast(const Vec3<S>& v) {
  return v.template cast<double>();
}
template <typename S>
Eigen::Matrix<double, 2, 1> Cast(const Vec2<S>& v) {
  return v.template cast<double>();
}

template <typename S>
LineWeight<double> ToDouble(const LineWeight<S>& w) {
  LineWeight<double> d;
  d.l00 = static_cast<double>(w.l00);
  d.l10 = static_cast<double>(w.l10);
  d.l11 = static_cast<double>(w.l11);
  return d;
}

// The largest column error of one analytic block of the capture residual
// (block(terms), Cols columns) against central differences in double, where
// perturb(k, h, &flange_T_sensor, &plane) moves a copy of the scene's state
// by h along column k of the perturbation the block is defined for.
template <typename S, int Cols, typename Block, typename Perturb>
double CaptureBlockError(const LineWeight<S>* weight, Block block, Perturb perturb) {
  JacobianScene<S> s;
  JacobianScene<double> sd;
  if (!s.ok || !sd.ok) return 1e9;
  const CaptureTerms<S> at = detail::EvaluateCapture(s.capture, s.flange_T_sensor, s.plane, weight);
  if (!at.ok) return 1e9;
  const LineWeight<double> wd = weight != nullptr ? ToDouble(*weight) : LineWeight<double>();
  const LineWeight<double>* weight_d = weight != nullptr ? &wd : nullptr;
  double worst = 0.0;
  for (int k = 0; k < Cols; ++k) {
    Transform<double> x_plus = sd.flange_T_sensor, x_minus = sd.flange_T_sensor;
    Plane<double> p_plus = sd.plane, p_minus = sd.plane;
    perturb(k, 1e-6, &x_plus, &p_plus);
    perturb(k, -1e-6, &x_minus, &p_minus);
    const CaptureTerms<double> p = detail::EvaluateCapture(sd.capture, x_plus, p_plus, weight_d);
    const CaptureTerms<double> m = detail::EvaluateCapture(sd.capture, x_minus, p_minus, weight_d);
    const Vec3<double> fd = (p.r - m.r) / 2e-6;
    worst = std::max(worst, ColumnError<3>(fd, Cast<S>(Vec3<S>(block(at).col(k)))));
  }
  return worst;
}

// The hand eye perturbed on the right (sensor side), as the engine steps it.
void HandEyeRight(int k, double h, Transform<double>* x, Plane<double>*) {
  Vec3<double> d = Vec3<double>::Zero();
  d(k % 3) = h;
  if (k < 3) {
    x->rotation = x->rotation * ExpSO3<double>(d);
  } else {
    x->translation += d;
  }
}

template <typename S>
double HandEyeRightError(const LineWeight<S>* weight) {
  return CaptureBlockError<S, 6>(
      weight, [](const CaptureTerms<S>& t) { return t.J_r_wrt_hand_eye_right; }, HandEyeRight);
}

template <typename S>
double PlaneTangentError(const LineWeight<S>* weight) {
  return CaptureBlockError<S, 3>(
      weight, [](const CaptureTerms<S>& t) { return t.J_r_wrt_plane_tangent; },
      [](int k, double h, Transform<double>*, Plane<double>* p) {
        if (k < 2) {
          p->normal = (p->normal + h * detail::TangentBasis(p->normal).col(k)).normalized();
        } else {
          p->offset += h;
        }
      });
}

template <typename S>
double PoseLeftError() {
  JacobianScene<S> s;
  JacobianScene<double> sd;
  if (!s.ok || !sd.ok) return 1e9;
  Eigen::Matrix<S, 2, 6> jac;
  Vec2<S> b;
  if (!detail::PoseJacobianLeft(s.capture, s.flange_T_sensor, s.plane, &jac, &b)) return 1e9;
  const Moments<double> moments = sd.capture.moments();
  double worst = 0.0;
  for (int k = 0; k < 6; ++k) {
    Transform<double> plus = sd.base_T_flange, minus = sd.base_T_flange;
    Vec3<double> d = Vec3<double>::Zero();
    d(k % 3) = 1e-6;
    if (k < 3) {
      plus.translation += d;
      minus.translation -= d;
    } else {
      plus.rotation = ExpSO3<double>(d) * sd.base_T_flange.rotation;
      minus.rotation = ExpSO3<double>(Vec3<double>(-d)) * sd.base_T_flange.rotation;
    }
    const Result<Capture<double>> cp = Capture<double>::Make(plus, moments, 0);
    const Result<Capture<double>> cm = Capture<double>::Make(minus, moments, 0);
    if (!cp.ok() || !cm.ok()) return 1e9;
    Eigen::Matrix<double, 2, 6> unused;
    Vec2<double> bp, bm;
    if (!detail::PoseJacobianLeft(*cp, sd.flange_T_sensor, sd.plane, &unused, &bp)) return 1e9;
    if (!detail::PoseJacobianLeft(*cm, sd.flange_T_sensor, sd.plane, &unused, &bm)) return 1e9;
    const Vec2<double> fd = (bp - bm) / 2e-6;
    const Vec2<S> col = jac.col(k);
    worst = std::max(worst, ColumnError<2>(fd, Cast<S>(col)));
  }
  return worst;
}

template <typename S>
LineWeight<S> SomeWeight() {
  LineWeight<S> w;
  w.l00 = S(3);
  w.l10 = S(-0.7);
  w.l11 = S(40);
  return w;
}

PTEST(EngineJacobian, CaptureWrtHandEyeRightDouble) {
  PEXPECT_LT(HandEyeRightError<double>(nullptr), Tolerance<double>());
  const LineWeight<double> w = SomeWeight<double>();
  PEXPECT_LT(HandEyeRightError<double>(&w), Tolerance<double>());
}
PTEST(EngineJacobian, CaptureWrtHandEyeRightFloat) {
  PEXPECT_LT(HandEyeRightError<float>(nullptr), Tolerance<float>());
  const LineWeight<float> w = SomeWeight<float>();
  PEXPECT_LT(HandEyeRightError<float>(&w), Tolerance<float>());
}
PTEST(EngineJacobian, CaptureWrtPlaneTangentDouble) {
  PEXPECT_LT(PlaneTangentError<double>(nullptr), Tolerance<double>());
  const LineWeight<double> w = SomeWeight<double>();
  PEXPECT_LT(PlaneTangentError<double>(&w), Tolerance<double>());
}
PTEST(EngineJacobian, CaptureWrtPlaneTangentFloat) {
  PEXPECT_LT(PlaneTangentError<float>(nullptr), Tolerance<float>());
  const LineWeight<float> w = SomeWeight<float>();
  PEXPECT_LT(PlaneTangentError<float>(&w), Tolerance<float>());
}
PTEST(EngineJacobian, LineWrtPoseLeftDouble) { PEXPECT_LT(PoseLeftError<double>(), Tolerance<double>()); }
PTEST(EngineJacobian, LineWrtPoseLeftFloat) { PEXPECT_LT(PoseLeftError<float>(), Tolerance<float>()); }

// The check can fail: a Jacobian of the wrong side (the hand-eye perturbed on
// the left, flange side) does not pass as the right one.
PTEST(EngineJacobian, WrongSideIsCaught) {
  const double worst = CaptureBlockError<double, 6>(
      nullptr, [](const CaptureTerms<double>& t) { return t.J_r_wrt_hand_eye_right; },
      [](int k, double h, Transform<double>* x, Plane<double>* p) {
        if (k >= 3) return HandEyeRight(k, h, x, p);
        Vec3<double> d = Vec3<double>::Zero();
        d(k) = h;
        x->rotation = ExpSO3<double>(d) * x->rotation;  // the left (flange) side
      });
  PEXPECT_GT(worst, 1e-2);
}


// A sweep's terms: the three rows with the time offset and the drift row,
// against central differences in every parameter: hand eye (right, 6),
// plate (tangent, 3) and the time offset (1).
template <typename S>
double SweepError(const LineWeight<S>* weight) {
  JacobianScene<S> s;
  JacobianScene<double> sd;
  if (!s.ok || !sd.ok) return 1e9;
  SweepPart<S> part{};  // no speed or sideways moments: their terms' derivatives are left out
  SweepPart<double> part_d{};
  const double v[3] = {30.0, -20.0, 40.0};
  for (int i = 0; i < 3; ++i) {
    part.velocity[i] = static_cast<S>(v[i]);
    part_d.velocity[i] = v[i];
  }
  part.scatter_tt = S(5);
  part_d.scatter_tt = 5.0;
  part.slope[0] = S(0.3);
  part_d.slope[0] = 0.3;
  part.slope[1] = S(-1.2);
  part_d.slope[1] = -1.2;
  const double tau = 0.004;
  LineWeight<double> wd = weight != nullptr ? ToDouble(*weight) : LineWeight<double>();
  const double scale = weight != nullptr ? 25.0 : 1.0;  // the drift row's 1 / sigma when pose-weighted
  const LineWeight<double>* weight_d = weight != nullptr ? &wd : nullptr;
  const CaptureTerms<S> at = detail::EvaluateCapture(s.capture, s.flange_T_sensor, s.plane, weight, &part, S(tau));
  const detail::DriftTerms<S> drift =
      detail::EvaluateDrift(s.capture, s.flange_T_sensor, s.plane, part, static_cast<S>(scale));
  if (!at.ok || !at.sweep || !drift.ok) return 1e9;
  auto rows = [&](const Transform<double>& x, const Plane<double>& p, double t) {
    const CaptureTerms<double> c = detail::EvaluateCapture(sd.capture, x, p, weight_d, &part_d, t);
    Eigen::Matrix<double, 4, 1> r;
    r << c.r, detail::EvaluateDrift(sd.capture, x, p, part_d, scale).r_t;
    return r;
  };
  double worst = 0.0;
  for (int k = 0; k < 10; ++k) {
    Transform<double> xp = sd.flange_T_sensor, xm = sd.flange_T_sensor;
    Plane<double> pp = sd.plane, pm = sd.plane;
    double tp = tau, tm = tau;
    const double h = 1e-6;
    if (k < 6) {
      HandEyeRight(k, h, &xp, &pp);
      HandEyeRight(k, -h, &xm, &pm);
    } else if (k < 9) {
      auto move = [&](double step, Plane<double>* p) {
        if (k < 8) {
          p->normal = (p->normal + step * detail::TangentBasis(p->normal).col(k - 6)).normalized();
        } else {
          p->offset += step;
        }
      };
      move(h, &pp);
      move(-h, &pm);
    } else {
      tp += h;
      tm -= h;
    }
    const Eigen::Matrix<double, 4, 1> fd = (rows(xp, pp, tp) - rows(xm, pm, tm)) / (2 * h);
    Eigen::Matrix<double, 4, 1> analytic;
    if (k < 6) {
      analytic << at.J_r_wrt_hand_eye_right.col(k).template cast<double>(),
          static_cast<double>(drift.J_rt_wrt_hand_eye_right(k));
    } else if (k < 9) {
      analytic << at.J_r_wrt_plane_tangent.col(k - 6).template cast<double>(),
          static_cast<double>(drift.J_rt_wrt_plane_tangent(k - 6));
    } else {
      analytic << at.J_r_wrt_tau().template cast<double>(), 0.0;
    }
    worst = std::max(worst, ColumnError<4>(fd, analytic));
  }
  return worst;
}

PTEST(EngineJacobian, SweepTermsDouble) {
  PEXPECT_LT(SweepError<double>(nullptr), Tolerance<double>());
  const LineWeight<double> w = SomeWeight<double>();
  PEXPECT_LT(SweepError<double>(&w), Tolerance<double>());
}
PTEST(EngineJacobian, SweepTermsFloat) {
  PEXPECT_LT(SweepError<float>(nullptr), Tolerance<float>());
  const LineWeight<float> w = SomeWeight<float>();
  PEXPECT_LT(SweepError<float>(&w), Tolerance<float>());
}

}  // namespace
}  // namespace planecal
