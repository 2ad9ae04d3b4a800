// Line fitting against simulated profiles with known lines: accuracy within
// what the noise allows, outliers up to 45 %, chunked equals whole, float
// against double, and every bad input.
#include "planecal/line_fit.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <type_traits>

#include "planecal_sim/profile_sim.h"
#include "ptest.h"

namespace planecal {
namespace {

using sim::ProfileSpec;
using sim::Rng;

#if defined(PTEST_HOST)
constexpr int kSeeds = 40;
#else
constexpr int kSeeds = 12;  // the same statistics, fewer samples on the emulated core
#endif

ProfilePoint<double> g_points_d[4096];
ProfilePoint<float> g_points_f[4096];
ProfilePoint<float>* PointsOf(float) { return g_points_f; }
ProfilePoint<double>* PointsOf(double) { return g_points_d; }

// Angle between two unit normals, rad.
template <typename S>
double AngleError(const Line<S>& fit, const Line<double>& truth) {
  const double cross = static_cast<double>(fit.normal.x()) * truth.normal.y() -
                       static_cast<double>(fit.normal.y()) * truth.normal.x();
  return std::abs(std::asin(cross));
}

// Distance error of the fitted line from the true one, at x = 0 along z.
template <typename S>
double ZAtZeroError(const Line<S>& fit, const Line<double>& truth) {
  const double z_fit = -static_cast<double>(fit.offset) / static_cast<double>(fit.normal.y());
  const double z_true = -truth.offset / truth.normal.y();
  return std::abs(z_fit - z_true);
}

// Cramer-Rao-like prediction for the TLS angle: the noise across the line
// over the spread of the inliers along it.
double PredictedAngleSigma(const ProfileSpec& spec, std::size_t inliers, double plate_fraction) {
  const double cos_t = 1.0 / std::sqrt(1.0 + spec.slope * spec.slope);
  const double sigma_perp = spec.sigma_z * cos_t;
  const double length = (spec.x_max - spec.x_min) * plate_fraction / cos_t;
  return sigma_perp / std::sqrt(static_cast<double>(inliers) * length * length / 12.0);
}

PTEST(Moments, PointByPointChunkedAndMergedAgree) {
  ProfileSpec spec;
  spec.dropout_fraction = 0.05;
  Rng rng(7);
  Span<ProfilePoint<double>> pts(g_points_d, 1000);
  sim::GenerateProfile(spec, rng, pts);
  Moments<double> by_point;
  for (const auto& p : pts) {
    if (std::isfinite(p.x)) by_point.Add(p.x, p.z);
  }
  Moments<double> whole;
  const std::size_t skipped = whole.AddPoints(pts);
  Moments<double> chunked(Vec2<double>(0.6, 0.8));  // another frame
  for (std::size_t i = 0; i < pts.size(); i += 77) chunked.AddPoints(pts.subspan(i, std::min<std::size_t>(77, pts.size() - i)));
  Moments<double> a, b;
  a.AddPoints(pts.subspan(0, 333));
  b.AddPoints(pts.subspan(333));
  a.Merge(b);
  PEXPECT_EQ(skipped, 1000 - by_point.count());
  for (const Moments<double>* m : {&whole, &chunked, &a}) {
    PEXPECT_EQ(m->count(), by_point.count());
    PEXPECT_NEAR((m->mean() - by_point.mean()).norm(), 0, 1e-10);
    const double scale = by_point.Scatter().norm();
    PEXPECT_NEAR((m->Scatter() - by_point.Scatter()).norm() / scale, 0, 1e-12);
  }
}

template <typename S>
void CheckExactLine() {
  // Points exactly on z = 150 + 0.3 x, in both orders: the same normal sign.
  Moments<S> up, down;
  for (int i = 0; i <= 20; ++i) {
    const S x = S(-10) + S(i);
    up.Add(x, S(150) + S(0.3) * x);
    const S x2 = S(10) - S(i);
    down.Add(x2, S(150) + S(0.3) * x2);
  }
  const Result<LineEstimate<S>> fu = FitLine(up);
  const Result<LineEstimate<S>> fd = FitLine(down);
  PASSERT_TRUE(fu.ok());
  PASSERT_TRUE(fd.ok());
  const S norm = std::sqrt(S(1.09));
  PEXPECT_NEAR(fu->line.normal.x(), S(-0.3) / norm, S(1e-5));
  PEXPECT_NEAR(fu->line.normal.y(), S(1) / norm, S(1e-5));
  PEXPECT_NEAR(fu->line.offset, S(-150) / norm, S(2e-3));
  PEXPECT_NEAR(fd->line.normal.x(), fu->line.normal.x(), S(1e-5));
  PEXPECT_NEAR(fd->line.offset, fu->line.offset, S(2e-3));
  PEXPECT_LT(fu->residual_variance, S(1e-6));
}
PTEST(LineFit, ExactLineFloat) { CheckExactLine<float>(); }
PTEST(LineFit, ExactLineDouble) { CheckExactLine<double>(); }

// The TLS normal for lines at every slope the fit accepts, summed in frames
// at every angle to them (the moments' axis anywhere from along the line to
// across it, where the half-angle formulas switch branch): the true normal,
// and in double the small eigenvalue the points' offsets across the line
// give (float keeps it only in a frame along the line, which the fits use).
template <typename S>
void CheckNormalInEveryFrame(double tolerance) {
  const double kPi = 3.14159265358979323846;
  for (int line_deg = -80; line_deg <= 80; line_deg += 8) {
    const double phi = line_deg * kPi / 180.0;
    const double dx = std::cos(phi), dz = std::sin(phi);  // the line's direction
    for (int frame_deg = 0; frame_deg < 360; frame_deg += 15) {
      const double alpha = (line_deg + frame_deg) * kPi / 180.0;
      Moments<S> m(Vec2<S>(static_cast<S>(std::cos(alpha)), static_cast<S>(std::sin(alpha))));
      // Points t along the line and +-0.01 mm across it; the variance
      // expected is that of the offsets about their own regression on t.
      double st = 0, sa = 0, stt = 0, sta = 0, saa = 0;
      for (int i = 0; i <= 40; ++i) {
        const double t = -20.0 + i;
        const double across = (i % 2 == 0 ? 0.01 : -0.01);
        m.Add(static_cast<S>(3.0 + t * dx - across * dz), static_cast<S>(150.0 + t * dz + across * dx));
        st += t, sa += across, stt += t * t, sta += t * across, saa += across * across;
      }
      const double ctt = stt - st * st / 41, cta = sta - st * sa / 41, caa = saa - sa * sa / 41;
      const double expected_variance = (caa - cta * cta / ctt) / 41;
      const Result<LineEstimate<S>> fit = FitLine(m);
      PASSERT_TRUE(fit.ok());
      PEXPECT_NEAR(static_cast<double>(fit->line.normal.x()), -dz, tolerance);
      PEXPECT_NEAR(static_cast<double>(fit->line.normal.y()), dx, tolerance);
      if (std::is_same_v<S, double>) {
        PEXPECT_NEAR(static_cast<double>(fit->residual_variance), expected_variance, 1e-12);
      }
    }
  }
}
PTEST(LineFit, NormalInEveryFrameFloat) { CheckNormalInEveryFrame<float>(2e-6); }
PTEST(LineFit, NormalInEveryFrameDouble) { CheckNormalInEveryFrame<double>(1e-13); }

// Robust fit with outliers: the error statistic is the RMS over seeds of the
// angle error, which must stay within 1.5x of the noise prediction for the
// plate points (0.8x-1.25x expected from sampling at 40 seeds).
// A run of the last tail_gap of the points without a return (inside the
// background: the plate points are all kept) empties whole subsample slots.
// The band is k robust sigmas of the subsample (some 90 plate points: their
// sigma spreads by about 8 %), so it keeps 98.5-99.9 % of the plate, and
// the sigma of few points spreads more: the floors are parameters.
void CheckRobustAccuracy(double background, double spikes, double dropouts, std::size_t points = 800,
                         double tail_gap = 0.0, double inlier_floor = 0.985, double sigma_tolerance = 0.25) {
  PASSERT_TRUE(tail_gap <= background);
  ProfileSpec spec;
  spec.slope = 0.25;
  spec.sigma_z = 0.02;
  spec.sigma_x = 0.005;
  spec.background_fraction = background;
  spec.background_offset = 25.0;
  spec.spike_fraction = spikes;
  spec.dropout_fraction = dropouts;
  const Line<double> truth = sim::TrueLine<double>(spec);
  double sum_sq = 0;
  double sum_sq_z = 0;
  double predicted_sq = 0;
  double predicted_z_sq = 0;
  for (int seed = 0; seed < kSeeds; ++seed) {
    Rng rng(1000 + static_cast<std::uint64_t>(seed));
    Span<ProfilePoint<double>> pts(g_points_d, points);
    const std::size_t on_plate = sim::GenerateProfile(spec, rng, pts);
    const auto gap = static_cast<std::size_t>(tail_gap * static_cast<double>(points));
    for (std::size_t i = points - gap; i < points; ++i) {
      pts[i] = {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::quiet_NaN()};
    }
    const Result<LineFit<double>> fit = FitLineRobust<double>(pts);
    PASSERT_TRUE(fit.ok());
    // Nearly all plate points are inliers (3 sigma keeps 99.7 %), almost no outlier.
    PEXPECT_GE(static_cast<double>(fit->counts.inliers), inlier_floor * static_cast<double>(on_plate));
    PEXPECT_LE(static_cast<double>(fit->counts.inliers), 1.01 * static_cast<double>(on_plate) + 2);
    PEXPECT_NEAR(fit->sigma, spec.sigma_z / std::sqrt(1 + spec.slope * spec.slope), sigma_tolerance * spec.sigma_z);
    const double e = AngleError(fit->line, truth);
    sum_sq += e * e;
    const double ez = ZAtZeroError(fit->line, truth);
    sum_sq_z += ez * ez;
    const double ps = PredictedAngleSigma(spec, on_plate, 1.0 - background);
    predicted_sq += ps * ps;
    // z at x = 0: the centroid term plus the lever arm of the angle error.
    const double centroid_x = 0.5 * (spec.x_min + spec.x_min + (spec.x_max - spec.x_min) * (1.0 - background));
    const double lever = centroid_x * (1 + spec.slope * spec.slope);
    predicted_z_sq += spec.sigma_z * spec.sigma_z / static_cast<double>(on_plate) + lever * lever * ps * ps;
  }
  const double ratio = std::sqrt(sum_sq / predicted_sq);
  const double ratio_z = std::sqrt(sum_sq_z / predicted_z_sq);
  PEXPECT_LT(ratio, 1.5);
  PEXPECT_GT(ratio, 0.5);
  PEXPECT_LT(ratio_z, 1.5);
}
PTEST(LineFit, RobustNoOutliers) { CheckRobustAccuracy(0.0, 0.0, 0.0); }
PTEST(LineFit, RobustBackground20Spikes1) { CheckRobustAccuracy(0.20, 0.01, 0.02); }
PTEST(LineFit, RobustBackground30Spikes5) { CheckRobustAccuracy(0.30, 0.05, 0.05); }
// A background that holds 40 % of the points against the plate's 55 %: two
// competing surfaces, and the fit says so instead of choosing one.
PTEST(LineFit, RobustBackground40IsAmbiguous) {
  ProfileSpec spec;
  spec.slope = 0.25;
  spec.sigma_z = 0.02;
  spec.background_fraction = 0.40;
  spec.background_offset = 25.0;
  spec.spike_fraction = 0.05;
  for (int seed = 0; seed < kSeeds; ++seed) {
    Rng rng(1000 + static_cast<std::uint64_t>(seed));
    Span<ProfilePoint<double>> pts(g_points_d, 800);
    sim::GenerateProfile(spec, rng, pts);
    PEXPECT_EQ(FitLineRobust<double>(pts).status(), Status::kAmbiguous);
  }
}
// Fewer points than the subsample has slots (100 of 128): 65 plate points,
// whose sigma alone spreads by 9 % (one plate point lost is 1.5 %).
PTEST(LineFit, RobustShortProfile) { CheckRobustAccuracy(0.30, 0.05, 0.0, 100, 0.0, 0.95, 0.35); }
// 3,200 points whose last 640 have no return: 25 of the 128 slots are empty.
// At this length the band of two seeds in 40 is 2.3 sigma, not 3: their 86
// subsample plate points happen to scatter by 0.76 sigma (checked against
// the true line, with or without the gap), so 97 % of the plate is kept.
PTEST(LineFit, RobustDropoutRun) { CheckRobustAccuracy(0.30, 0.05, 0.0, 3200, 0.20, 0.965); }

// Float keeps the micrometre digits: 3,200 points at 100-200 mm range with
// 0.01 mm noise; the float error against truth stays within twice the
// double error (RMS over seeds), for angle and range at x = 0.
PTEST(LineFit, FloatWithinTwiceDoubleError) {
  double sq_d = 0, sq_f = 0, sqz_d = 0, sqz_f = 0;
  for (int seed = 0; seed < kSeeds; ++seed) {
    Rng rng(5000 + static_cast<std::uint64_t>(seed));
    ProfileSpec spec;
    spec.z0 = rng.Uniform(100.0, 200.0);
    spec.slope = rng.Uniform(-0.5, 0.5);
    spec.sigma_z = 0.01;
    spec.background_fraction = 0.25;
    spec.spike_fraction = 0.02;
    const Line<double> truth = sim::TrueLine<double>(spec);
    Span<ProfilePoint<double>> pd(g_points_d, 3200);
    sim::GenerateProfile(spec, rng, pd);
    for (std::size_t i = 0; i < pd.size(); ++i) {
      g_points_f[i].x = static_cast<float>(pd[i].x);
      g_points_f[i].z = static_cast<float>(pd[i].z);
    }
    const Result<LineFit<double>> fd = FitLineRobust<double>(pd);
    const Result<LineFit<float>> ff = FitLineRobust<float>(Span<const ProfilePoint<float>>(g_points_f, 3200));
    PASSERT_TRUE(fd.ok());
    PASSERT_TRUE(ff.ok());
    const double ed = AngleError(fd->line, truth), ef = AngleError(ff->line, truth);
    const double zd = ZAtZeroError(fd->line, truth), zf = ZAtZeroError(ff->line, truth);
    sq_d += ed * ed;
    sq_f += ef * ef;
    sqz_d += zd * zd;
    sqz_f += zf * zf;
    // The residual scale survives float too.
    PEXPECT_NEAR(static_cast<double>(ff->sigma), fd->sigma, 0.1 * fd->sigma);
  }
  PEXPECT_LE(std::sqrt(sq_f), 2.0 * std::sqrt(sq_d));
  PEXPECT_LE(std::sqrt(sqz_f), 2.0 * std::sqrt(sqz_d));
}

// A fit's squared errors in units of its own sigma, summed: in position at
// its inliers' centre (sigma / sqrt(n)) and in angle (sigma / sqrt(S_uu)).
template <typename S>
double SquaredErrorsOverSigma(const LineFit<S>& fit, const Line<double>& truth) {
  const double sigma = static_cast<double>(fit.sigma);
  const Vec2<S>& centre = fit.moments.mean();
  const double offset = truth.Distance(static_cast<double>(centre.x()), static_cast<double>(centre.y()));
  const double z_offset = offset / (sigma / std::sqrt(static_cast<double>(fit.moments.count())));
  const double z_angle =
      AngleError(fit.line, truth) / (sigma / std::sqrt(static_cast<double>(fit.moments.frame_scatter()(0, 0))));
  return z_offset * z_offset + z_angle * z_angle;
}

// Half or nearly half the profile spikes (0.5-8 mm off the plate), where
// the consensus' median residual can lie among them and the band, widened
// to that scale, takes in the spikes nearest the plate: a fit whose noise
// is the spikes' (the plate's 0.02 mm times 5 to 30) is no fit of the
// plate, whatever its own sigma says. With 45 % spikes (55 % plate) the
// plate's fit, within 5 times its noise, at least 95 % of the time; with
// 50 % spikes and 10 % background (45 % plate, under the inliers' floor)
// no fit of that kind either, and next to none at all; at 45 % the ok
// fits' sigma honest (below). 20,000 profiles of
// 800 points measured: 329 such fits at 45 % and 530 at 50 % before
// FitLineRobust's step 5c; 0 after.
template <typename S>
void CheckSpikesNearTheFloor() {
#if defined(PTEST_HOST)
  constexpr int kProfiles = 400;
#else
  constexpr int kProfiles = 60;
#endif
  ProfilePoint<S>* const points = PointsOf(S(0));
  const Span<ProfilePoint<S>> profile(points, 800);
  for (const double background : {0.0, 0.1}) {
    ProfileSpec spec;
    spec.sigma_z = 0.02;
    spec.sigma_x = 0.005;
    spec.spike_fraction = background == 0.0 ? 0.45 : 0.5;
    spec.background_fraction = background;
    const Line<double> truth = sim::TrueLine<double>(spec);
    Rng rng(background == 0.0 ? 515 : 516);
    int ok = 0;
    int spread = 0;  // ok with a noise over 5 times the plate's
    double z2 = 0.0;
    for (int k = 0; k < kProfiles; ++k) {
      sim::GenerateProfile(spec, rng, profile);
      const Result<LineFit<S>> fit = FitLineRobust<S>(Span<const ProfilePoint<S>>(profile.data(), profile.size()));
      if (!fit.ok()) continue;
      ++ok;
      spread += fit->sigma > S(5 * spec.sigma_z) ? 1 : 0;
      z2 += SquaredErrorsOverSigma(fit.value(), truth);
    }
    PEXPECT_EQ(spread, 0);
    if (background == 0.0) {
      PEXPECT_GE(ok, kProfiles * 95 / 100);
#if defined(PTEST_HOST)
      // The ok fits' sigma honest: error over sigma, pooled over position
      // and angle (792 draws, spread about 2.5 %), within [0.90, 1.10],
      // which a sigma 15 % too small (1.20) or too large (0.88) leaves.
      // Measured 1.016 in float and in double.
      const double rms = std::sqrt(z2 / (2.0 * ok));
      PEXPECT_GT(rms, 0.90);
      PEXPECT_LT(rms, 1.10);
#endif
    } else {
      PEXPECT_LE(ok, kProfiles / 50);
    }
  }
}
PTEST(LineFit, SpikesNearTheFloorFloat) { CheckSpikesNearTheFloor<float>(); }
PTEST(LineFit, SpikesNearTheFloorDouble) { CheckSpikesNearTheFloor<double>(); }

#if defined(PTEST_HOST)
// The measurement behind SpikesNearTheFloor and docs/line-fitting.md
// ("Half the profile off the plate"): PLANECAL_SPIKE_STUDY=N fits N
// profiles (float) a row of spike and background shares at 800 and 3,200
// points and prints, of the ok fits, those whose noise is over 5 times the
// plate's, and the error over the fit's own sigma (RMS, in position at the
// inliers' centre and in angle, pooled). Without the variable, nothing.
PTEST(LineFit, SpikeStudy) {
  const char* count = std::getenv("PLANECAL_SPIKE_STUDY");
  if (count == nullptr) return;
  const int profiles = std::atoi(count);
  for (const std::size_t n : {std::size_t{800}, std::size_t{3200}}) {
    for (const double spikes : {0.3, 0.4, 0.45, 0.5}) {
      for (const double background : {0.0, 0.1, 0.2}) {
        ProfileSpec spec;
        spec.sigma_z = 0.02;
        spec.sigma_x = 0.005;
        spec.spike_fraction = spikes;
        spec.background_fraction = background;
        const Line<double> truth = sim::TrueLine<double>(spec);
        Rng rng(7);
        const Span<ProfilePoint<float>> profile(g_points_f, n);
        int ok = 0, spread = 0, too_few = 0, ambiguous = 0;
        double z2 = 0.0;
        for (int k = 0; k < profiles; ++k) {
          sim::GenerateProfile(spec, rng, profile);
          const Result<LineFit<float>> fit = FitLineRobust<float>(Span<const ProfilePoint<float>>(g_points_f, n));
          if (!fit.ok()) {
            too_few += fit.status() == Status::kTooFewInliers ? 1 : 0;
            ambiguous += fit.status() == Status::kAmbiguous ? 1 : 0;
            continue;
          }
          ++ok;
          spread += static_cast<double>(fit->sigma) > 5.0 * spec.sigma_z ? 1 : 0;
          z2 += SquaredErrorsOverSigma(fit.value(), truth);
        }
        std::printf("spikes %.2f background %.2f n %zu: ok %d (noise over 5 x the plate's %d), too_few_inliers %d, "
                    "ambiguous %d; error/sigma %.3f\n",
                    spikes, background, n, ok, spread, too_few, ambiguous, ok > 0 ? std::sqrt(z2 / (2.0 * ok)) : 0.0);
      }
    }
  }
}
#endif

// The gate's pass point by point, on a level line z = 5 (GateIntoMoments,
// whose moments' frame is the line's: the robust fit's kernel), where a
// point's distance is its z less 5, exact in either scalar. Inliers lie
// strictly inside the band (the largest z short of its edges in), points
// on the edges outside; a NaN or infinite coordinate is invalid; finite
// points far off are valid, and their distances' sum overflows (the block
// is counted again) with or without signs. Every length from 1 to 41
// points (the Cortex-M kernels take four and eight at a time, the rest
// apart) and one over three blocks (256 points a block on a Cortex-M).
template <typename S>
void CheckGateCountsEveryPoint() {
  constexpr S kInf = std::numeric_limits<S>::infinity();
  constexpr S kNaN = std::numeric_limits<S>::quiet_NaN();
  const S band = S(0.25);
  const S big = std::numeric_limits<S>::max() / S(3);
  const S kZ[] = {S(5),  S(5.1), S(4.9), std::nextafter(S(5.25), S(0)), std::nextafter(S(4.75), S(10)),
                  S(5.25), S(4.75), S(6), S(3), big, big, S(5.2), big, -big, big, kNaN, kInf, -kInf, big, S(5),
                  S(5), S(5.01), S(4.8)};
  constexpr std::size_t kPattern = sizeof(kZ) / sizeof(kZ[0]);
  ProfilePoint<S>* const points = PointsOf(S(0));
  constexpr std::size_t kLong = 700;
  for (std::size_t i = 0; i < kLong; ++i) {
    const std::size_t k = (i * 7) % kPattern;  // the kinds at every place of a group of four or eight
    points[i].z = kZ[k];
    points[i].x = k == 19 ? kNaN : (k == 20 ? -kInf : S(-10) + S(0.03) * static_cast<S>(i % 600));
  }
  Line<S> line;
  line.normal = Vec2<S>(S(0), S(1));
  line.offset = S(-5);
  std::size_t lengths[42];
  for (std::size_t n = 1; n <= 41; ++n) lengths[n - 1] = n;
  lengths[41] = kLong;
  for (std::size_t n : lengths) {
    std::size_t valid = 0, inliers = 0;
    double sum_x = 0.0, sum_z = 0.0;
    for (std::size_t i = 0; i < n; ++i) {
      const double x = static_cast<double>(points[i].x);
      const double dz = static_cast<double>(points[i].z) - 5.0;
      if (!std::isfinite(x) || !std::isfinite(dz)) continue;
      ++valid;
      if (std::abs(dz) < static_cast<double>(band)) {
        ++inliers;
        sum_x += x;
        sum_z += static_cast<double>(points[i].z);
      }
    }
    Moments<S> moments(Vec2<S>(S(1), S(0)));
    const PointCounts counts = GateIntoMoments<S>(Span<const ProfilePoint<S>>(points, n), line,
                                                  Vec2<S>(S(0), S(5)), band, &moments);
    PEXPECT_EQ(counts.valid, valid);
    PEXPECT_EQ(counts.invalid, n - valid);
    PEXPECT_EQ(counts.inliers, inliers);
    PEXPECT_EQ(moments.count(), inliers);
    if (inliers > 0) {
      PEXPECT_NEAR(static_cast<double>(moments.mean().x()), sum_x / static_cast<double>(inliers), 1e-4);
      PEXPECT_NEAR(static_cast<double>(moments.mean().y()), sum_z / static_cast<double>(inliers), 1e-5);
    }
  }
  // A band that is not positive passes nothing; +inf passes every finite point.
  const Span<const ProfilePoint<S>> all(points, kLong);
  for (S no_band : {S(0), -band, kNaN}) {
    Moments<S> none(Vec2<S>(S(1), S(0)));
    PEXPECT_EQ(GateIntoMoments<S>(all, line, Vec2<S>(S(0), S(5)), no_band, &none).inliers, 0u);
  }
  Moments<S> every(Vec2<S>(S(1), S(0)));
  const PointCounts wide = GateIntoMoments<S>(all, line, Vec2<S>(S(0), S(5)), kInf, &every);
  PEXPECT_EQ(wide.inliers, wide.valid);
}

PTEST(LineFit, GateCountsEveryPointFloat) { CheckGateCountsEveryPoint<float>(); }
PTEST(LineFit, GateCountsEveryPointDouble) { CheckGateCountsEveryPoint<double>(); }

PTEST(LineFit, ChunkedCaptureMatchesWhole) {
  ProfileSpec spec;
  spec.sigma_z = 0.02;
  spec.background_fraction = 0.3;
  spec.spike_fraction = 0.03;
  const Line<double> truth = sim::TrueLine<double>(spec);
  Rng rng(99);
  // Ten profiles of one capture, 800 points each.
  CaptureLine<double> whole, chunked;
  for (int profile = 0; profile < 10; ++profile) {
    Span<ProfilePoint<double>> pts(g_points_d, 800);
    sim::GenerateProfile(spec, rng, pts);
    PEXPECT_EQ(whole.AddProfile(pts), Status::kOk);
    for (std::size_t i = 0; i < pts.size(); i += 200) PEXPECT_EQ(chunked.AddChunk(pts.subspan(i, 200)), Status::kOk);
    PEXPECT_EQ(chunked.EndProfile(), Status::kOk);
  }
  PASSERT_TRUE(whole.has_line() && chunked.has_line());
  PEXPECT_EQ(whole.accepted_profiles(), 10u);
  PEXPECT_EQ(chunked.accepted_profiles(), 10u);
  const double predicted = PredictedAngleSigma(spec, whole.fit().counts.inliers, 0.7);
  // The two differ only in which boundary points pass the band.
  PEXPECT_LT(AngleError(chunked.fit().line, Line<double>{whole.fit().line.normal, whole.fit().line.offset}),
             0.2 * predicted);
  PEXPECT_LT(AngleError(whole.fit().line, truth), 4.0 * predicted);
  const double n_whole = static_cast<double>(whole.fit().counts.inliers);
  PEXPECT_NEAR(static_cast<double>(chunked.fit().counts.inliers), n_whole, 0.005 * n_whole);
  PEXPECT_EQ(chunked.fit().moments.count(), chunked.fit().counts.inliers);
}

PTEST(LineFit, CaptureRejectsAProfileOffItsLine) {
  ProfileSpec spec;
  Rng rng(3);
  CaptureLine<float> capture;
  Span<ProfilePoint<float>> pts(g_points_f, 400);
  sim::GenerateProfile(spec, rng, pts);
  PEXPECT_EQ(capture.AddProfile(pts), Status::kOk);
  const std::size_t before = capture.fit().moments.count();
  ProfileSpec moved = spec;
  moved.z0 += 2.0;  // the robot moved, or the plate did
  sim::GenerateProfile(moved, rng, pts);
  PEXPECT_EQ(capture.AddProfile(pts), Status::kTooFewInliers);
  PEXPECT_EQ(capture.fit().moments.count(), before);
  PEXPECT_EQ(capture.rejected_profiles(), 1u);
  PEXPECT_EQ(capture.accepted_profiles(), 1u);
}

template <typename S>
void CheckBadInput() {
  ProfilePoint<S> pts[64];
  const S nan = std::numeric_limits<S>::quiet_NaN();
  const S inf = std::numeric_limits<S>::infinity();
  // Empty and all invalid.
  PEXPECT_EQ(FitLineRobust<S>(Span<const ProfilePoint<S>>()).status(), Status::kTooFewPoints);
  for (auto& p : pts) p = {nan, nan};
  PEXPECT_EQ(FitLineRobust<S>(pts).status(), Status::kTooFewPoints);
  // One valid point.
  pts[10] = {S(1), S(150)};
  PEXPECT_EQ(FitLineRobust<S>(pts).status(), Status::kTooFewPoints);
  // All identical.
  for (auto& p : pts) p = {S(3), S(120)};
  PEXPECT_EQ(FitLineRobust<S>(pts).status(), Status::kTooFewPoints);
  Moments<S> same;
  same.AddPoints(pts);
  PEXPECT_EQ(FitLine(same).status(), Status::kTooFewPoints);
  // Collinear along z only: x constant.
  for (int i = 0; i < 64; ++i) pts[i] = {S(5), S(100) + S(i)};
  PEXPECT_EQ(FitLineRobust<S>(pts).status(), Status::kBadInput);
  // Mostly random points: too few inliers for any line.
  Rng rng(11);
  for (auto& p : pts) p = {static_cast<S>(rng.Uniform(-20, 20)), static_cast<S>(rng.Uniform(100, 200))};
  PEXPECT_EQ(FitLineRobust<S>(pts).status(), Status::kTooFewInliers);
  // NaN and Inf points are skipped and counted; the rest still fit.
  for (int i = 0; i < 64; ++i) pts[i] = {S(i) - S(32), S(150) + S(0.1) * (S(i) - S(32))};
  pts[3] = {nan, S(150)};
  pts[7] = {S(1), inf};
  pts[9] = {-inf, nan};
  const Result<LineFit<S>> fit = FitLineRobust<S>(pts);
  PASSERT_TRUE(fit.ok());
  PEXPECT_EQ(fit->counts.invalid, 3u);
  PEXPECT_EQ(fit->counts.valid, 61u);
  PEXPECT_EQ(fit->counts.inliers, 61u);
  PEXPECT_TRUE(std::isfinite(fit->line.offset) && std::isfinite(fit->sigma));
  // Finite points far off the line, whose distances overflow a sum of
  // them (a Cortex-M's pass counts them again) and whose pairs' lengths
  // overflow (the consensus once took their zero normal as its best line):
  // valid, not inliers.
  const S far = std::numeric_limits<S>::max() / S(4);
  pts[3] = {S(-29), far};
  pts[7] = {S(-25), far};
  pts[9] = {S(-23), -far};
  pts[11] = {S(-21), -far};
  pts[13] = {S(-19), far};
  const Result<LineFit<S>> far_fit = FitLineRobust<S>(pts);
  PASSERT_TRUE(far_fit.ok());
  PEXPECT_EQ(far_fit->counts.invalid, 0u);
  PEXPECT_EQ(far_fit->counts.valid, 64u);
  PEXPECT_EQ(far_fit->counts.inliers, 59u);
}
PTEST(LineFit, BadInputFloat) { CheckBadInput<float>(); }

// Double points beyond float's range: the consensus ranks in float, where
// they become infinite; the fit must end with a status (it once could have
// looped in the median selection on NaN residuals).
PTEST(LineFit, HugeDoublePointsEndWithAStatus) {
  ProfilePoint<double> pts[64];
  for (int i = 0; i < 64; ++i) pts[i] = {1e300 * (i % 3 == 0 ? -1.0 : 1.0), 1e300 + 1e298 * i};
  const Status all_huge = FitLineRobust<double>(pts).status();
  PEXPECT_TRUE(all_huge != Status::kOk);
  // Half of them huge: the other half still lie on one line.
  for (int i = 0; i < 64; i += 2) pts[i] = {double(i) - 32.0, 150.0 + 0.1 * (double(i) - 32.0)};
  const Result<LineFit<double>> half = FitLineRobust<double>(pts);
  if (half.ok()) {
    PEXPECT_TRUE(std::isfinite(half->line.offset));
  }
}
PTEST(LineFit, BadInputDouble) { CheckBadInput<double>(); }

// Half of a 256-point subsample beyond float's range, fewer than half of
// the screen's (one point of each two-point slot is drawn; even slots make
// the screen): the screen's consensus is finite, the median over the whole
// subsample +inf, which is kTooFewPoints on every platform. (The
// Cortex-M's scoring of the whole once stopped early here, at half the
// subsample at +inf, and the median then read the residuals it had not set;
// with that half at +inf they could not change it, so this test pins the
// status, not that read.)
PTEST(LineFit, HugeDoublePointsInHalfTheSubsample) {
  static ProfilePoint<double> pts[256];
  for (int slot = 0; slot < 128; ++slot) {
    const bool huge = slot % 2 == 0 ? slot / 2 < 31 : (slot - 1) / 2 < 33;
    for (int k = 0; k < 2; ++k) {
      const int i = 2 * slot + k;
      const double x = 0.25 * (i - 128);
      pts[i] = huge ? ProfilePoint<double>{x, 1e300} : ProfilePoint<double>{x, 150.0 + 0.1 * x};
    }
  }
  PEXPECT_EQ(FitLineRobust<double>(pts).status(), Status::kTooFewPoints);
}

}  // namespace
}  // namespace planecal
