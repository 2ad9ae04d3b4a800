// The robust line fit against profiles built to fool it: two surfaces at
// every split (parallel and tilted), small steps beside the plate, and
// spikes that repeat with a period. The rule under test: a fit that returns
// ok has found the surface that holds most of the points, to within 5 of its
// own reported sigmas in angle and in position; where no surface dominates
// (the smaller holds 40 % or more of the two) it must not return ok.
#include <cmath>
#include <cstdio>
#include <cstdlib>

#include "planecal/line_fit.h"
#include "planecal_sim/random.h"
#include "ptest.h"

namespace planecal {
namespace {

using sim::Rng;

#if defined(PTEST_HOST)
// PLANECAL_LINE_SEEDS=200 for the measurement in docs/line-fitting.md.
const int kSurfaceSeeds = std::getenv("PLANECAL_LINE_SEEDS") != nullptr ? std::atoi(std::getenv("PLANECAL_LINE_SEEDS")) : 20;
#else
constexpr int kSurfaceSeeds = 3;  // the same corpus, fewer draws on the emulated core
#endif

ProfilePoint<double> g_surface_d[3200];
ProfilePoint<float> g_surface_f[3200];

// A profile: the plate z = 150 + slope x over x in [-25, 25] with noise
// sigma, except the last `share` of it, which is a second surface starting
// at the edge, offset by `offset` and tilted by `tilt` (dz/dx) from the
// plate's line; every `period`-th point (0: none) is a spike of 0.5-8 mm.
struct SurfaceScene {
  std::size_t points = 800;
  double slope = 0.25;
  double sigma = 0.02;
  double share = 0.0;
  double offset = 0.0;
  double tilt = 0.0;
  std::size_t period = 0;
};

struct TrueLines {
  double plate_slope, plate_z0;  // z = z0 + slope x
  double other_slope, other_z0;
};

template <typename S>
TrueLines Generate(const SurfaceScene& scene, Rng& rng, Span<ProfilePoint<S>> out) {
  const double edge = 25.0 - 50.0 * scene.share;
  TrueLines t{scene.slope, 150.0, scene.slope + scene.tilt, 150.0 + scene.offset - scene.tilt * edge};
  for (std::size_t i = 0; i < out.size(); ++i) {
    const double x = -25.0 + 50.0 * static_cast<double>(i) / static_cast<double>(out.size() - 1);
    const bool other = x > edge;
    double z = other ? t.other_z0 + t.other_slope * x : t.plate_z0 + t.plate_slope * x;
    z += scene.sigma * rng.Gaussian();
    if (scene.period != 0 && i % scene.period == scene.period / 2) {
      const double sign = rng.Uniform() < 0.5 ? -1.0 : 1.0;
      z += sign * rng.Uniform(0.5, 8.0);
    }
    out[i] = {static_cast<S>(x), static_cast<S>(z)};
  }
  return t;
}

// Errors of a fit against the line z = z0 + slope x, in units of the fit's
// own sigmas: angle (sigma / sqrt(scatter along the line)) and the distance
// of the fit's centroid from the line (sigma / sqrt(n)).
template <typename S>
double WorstSigmas(const LineFit<S>& fit, double slope, double z0) {
  const double norm = std::sqrt(1.0 + slope * slope);
  const double tnx = -slope / norm, tnz = 1.0 / norm, toff = -z0 / norm;
  const double nx = static_cast<double>(fit.line.normal.x());
  const double nz = static_cast<double>(fit.line.normal.y());
  const double angle = std::abs(std::asin(nx * tnz - nz * tnx));
  const double n = static_cast<double>(fit.moments.count());
  const double sigma = static_cast<double>(fit.sigma);
  const double angle_sigma = sigma / std::sqrt(static_cast<double>(fit.moments.frame_scatter()(0, 0)));
  const double mx = static_cast<double>(fit.moments.mean().x());
  const double mz = static_cast<double>(fit.moments.mean().y());
  const double distance = std::abs(tnx * mx + tnz * mz + toff);
  return std::fmax(angle / angle_sigma, distance / (sigma / std::sqrt(n)));
}

struct Tally {
  int ok_right = 0;
  int ok_wrong = 0;
  int refused = 0;
  double worst = 0.0;  // of the ok fits, in sigmas
};

template <typename S>
Tally Run(const SurfaceScene& scene, ProfilePoint<S>* storage, std::uint64_t seed0) {
  Tally tally;
  // The surface that holds most points (spikes aside) is the right answer.
  const bool other_wins = scene.share > 0.5;
  for (int seed = 0; seed < kSurfaceSeeds; ++seed) {
    Rng rng(seed0 + static_cast<std::uint64_t>(seed));
    Span<ProfilePoint<S>> pts(storage, scene.points);
    const TrueLines t = Generate(scene, rng, pts);
    const Result<LineFit<S>> fit = FitLineRobust<S>(pts);
    if (!fit.ok()) {
      ++tally.refused;
      continue;
    }
    const double e = other_wins ? WorstSigmas(*fit, t.other_slope, t.other_z0)
                                : WorstSigmas(*fit, t.plate_slope, t.plate_z0);
    tally.worst = std::fmax(tally.worst, e);
    if (e > 5.0) {
      if (std::getenv("PLANECAL_VERBOSE") != nullptr) {
        std::printf("  wrong: seed %d inliers %zu valid %zu band %g sigma %g\n", seed, fit->counts.inliers,
                    fit->counts.valid, static_cast<double>(fit->band), static_cast<double>(fit->sigma));
      }
      ++tally.ok_wrong;
    } else {
      ++tally.ok_right;
    }
  }
  if (std::getenv("PLANECAL_VERBOSE") != nullptr) {
    std::printf("share %.2f offset %.3f tilt %.2f period %zu n %zu: right %d wrong %d refused %d worst %.2f\n",
                scene.share, scene.offset, scene.tilt, scene.period, scene.points, tally.ok_right, tally.ok_wrong,
                tally.refused, tally.worst);
  }
  return tally;
}

template <typename S>
void CheckScene(const SurfaceScene& scene, ProfilePoint<S>* storage, std::uint64_t seed0) {
  const Tally t = Run<S>(scene, storage, seed0);
  PEXPECT_EQ(t.ok_wrong, 0);
  const double minority = scene.share < 0.5 ? scene.share : 1.0 - scene.share;
  if (minority >= 0.4 && minority * scene.offset != 0.0) {
    PEXPECT_EQ(t.ok_right + t.ok_wrong, 0);
  }
}

template <typename S>
void CheckTwoSurfaces(ProfilePoint<S>* storage) {
  for (int split = 1; split <= 9; ++split) {
    SurfaceScene parallel;
    parallel.share = 0.1 * split;
    parallel.offset = 25.0;
    CheckScene<S>(parallel, storage, 100u * static_cast<std::uint64_t>(split));
    SurfaceScene tilted = parallel;
    tilted.offset = 3.0;
    tilted.tilt = -0.4;
    CheckScene<S>(tilted, storage, 7000u + 100u * static_cast<std::uint64_t>(split));
  }
}
PTEST(LineFitAdversarial, TwoSurfacesDouble) { CheckTwoSurfaces<double>(g_surface_d); }
PTEST(LineFitAdversarial, TwoSurfacesFloat) { CheckTwoSurfaces<float>(g_surface_f); }

// A step of 3-20 sigma beside the plate over 5-40 % of the profile, at 800
// and 3,200 points.
template <typename S>
void CheckSteps(ProfilePoint<S>* storage) {
  const double steps[] = {3, 4, 5, 6, 8, 12, 20};
  const double shares[] = {0.05, 0.1, 0.25, 0.4};
  std::uint64_t seed = 20000;
  for (const std::size_t points : {800, 3200}) {
    for (double h : steps) {
      for (double share : shares) {
        SurfaceScene scene;
        scene.points = points;
        scene.share = share;
        scene.offset = h * scene.sigma;
        CheckScene<S>(scene, storage, seed);
        seed += 1000;
      }
    }
  }
}
PTEST(LineFitAdversarial, StepsDouble) { CheckSteps<double>(g_surface_d); }

// The step check changes nothing on a clean profile: the same inliers with
// it and without it.
template <typename S>
void CheckCleanUntouched(ProfilePoint<S>* storage) {
  RobustFitConfig<S> off;
  off.min_step_points = 0;
  int same = 0, fits = 0;
  for (int seed = 0; seed < 10 * kSurfaceSeeds; ++seed) {
    Rng rng(90000u + static_cast<std::uint64_t>(seed));
    SurfaceScene scene;
    scene.slope = rng.Uniform(-1.0, 1.0);
    Span<ProfilePoint<S>> pts(storage, scene.points);
    Generate(scene, rng, pts);
    const Result<LineFit<S>> with = FitLineRobust<S>(pts);
    const Result<LineFit<S>> without = FitLineRobust<S>(pts, off);
    if (!with.ok() || !without.ok()) continue;
    ++fits;
    same += with->counts.inliers == without->counts.inliers ? 1 : 0;
  }
  PEXPECT_EQ(same, fits);
  PEXPECT_GT(fits, 9 * kSurfaceSeeds);
}
// Clean profiles (800 points, slopes in [-1, 1]) are all fitted: a noise
// scale from the consensus biased low, or spread wide, sends some to
// kAmbiguous through the scale test (sigma0 from the 64-point screen's own
// median did so to 50 of 10,000).
template <typename S>
void CheckCleanAllFitted(ProfilePoint<S>* storage) {
#if defined(PTEST_HOST)
  constexpr int kDraws = 10000;
#else
  constexpr int kDraws = 100;
#endif
  int refused = 0;
  for (int seed = 0; seed < kDraws; ++seed) {
    Rng rng(95000u + static_cast<std::uint64_t>(seed));
    SurfaceScene scene;
    scene.slope = rng.Uniform(-1.0, 1.0);
    Span<ProfilePoint<S>> pts(storage, scene.points);
    Generate(scene, rng, pts);
    refused += FitLineRobust<S>(pts).ok() ? 0 : 1;
  }
  PEXPECT_EQ(refused, 0);
}
PTEST(LineFitAdversarial, CleanProfilesAreAllFittedDouble) { CheckCleanAllFitted<double>(g_surface_d); }
PTEST(LineFitAdversarial, CleanProfilesAreAllFittedFloat) { CheckCleanAllFitted<float>(g_surface_f); }

PTEST(LineFitAdversarial, StepCheckLeavesCleanProfilesAloneDouble) { CheckCleanUntouched<double>(g_surface_d); }
PTEST(LineFitAdversarial, StepCheckLeavesCleanProfilesAloneFloat) { CheckCleanUntouched<float>(g_surface_f); }
PTEST(LineFitAdversarial, StepsFloat) { CheckSteps<float>(g_surface_f); }

// A spike on every p-th point, p = 2..64, on 3,200 points (where the old
// fixed subsample stride, 25, aliased with p = 25) and on 800: right or
// refused, and from p = 3 on (a third or fewer spikes) always right.
template <typename S>
void CheckPeriodicSpikes(ProfilePoint<S>* storage) {
  const std::size_t periods[] = {2, 3, 4, 5, 6, 7, 8, 10, 12, 16, 20, 24, 25, 32, 50, 64};
  for (std::size_t n : {std::size_t{800}, std::size_t{3200}}) {
    for (std::size_t p : periods) {
      SurfaceScene scene;
      scene.points = n;
      scene.period = p;
      const Tally t = Run<S>(scene, storage, 30000 + 10 * p + n);
      PEXPECT_EQ(t.ok_wrong, 0);
      if (p >= 3) {
        PEXPECT_EQ(t.refused, 0);
      }
    }
  }
}
PTEST(LineFitAdversarial, PeriodicSpikesDouble) { CheckPeriodicSpikes<double>(g_surface_d); }
PTEST(LineFitAdversarial, PeriodicSpikesFloat) { CheckPeriodicSpikes<float>(g_surface_f); }

}  // namespace
}  // namespace planecal
