// Line-fit benchmarks: planecal's plain and robust fits beside OpenCV's
// cv::fitLine (when built with OpenCV), on the same generated profiles
// (25 % outliers: background beyond the plate edge plus spikes). Each reports
// its angle and offset error against the true line as counters.
#include <benchmark/benchmark.h>

#include <cmath>
#include <map>
#include <vector>

#include "planecal/line_fit.h"
#include "planecal_sim/profile_sim.h"

#if defined(PLANECAL_BENCH_OPENCV)
#include <opencv2/imgproc.hpp>
#endif

namespace {

using planecal::Line;
using planecal::ProfilePoint;

struct Profiles {
  static constexpr int kCount = 64;  // distinct profiles, cycled
  std::vector<std::vector<ProfilePoint<float>>> points;
  Line<double> truth;
};

const Profiles& GetProfiles(std::size_t n) {
  static std::map<std::size_t, Profiles> cache;
  Profiles& p = cache[n];
  if (p.points.empty()) {
    planecal::sim::ProfileSpec spec;
    spec.slope = 0.2;
    spec.sigma_z = 0.02;
    spec.sigma_x = 0.005;
    spec.background_fraction = 0.22;
    spec.spike_fraction = 0.03;
    p.truth = planecal::sim::TrueLine<double>(spec);
    planecal::sim::Rng rng(42);
    for (int i = 0; i < Profiles::kCount; ++i) {
      std::vector<ProfilePoint<float>> pts(n);
      planecal::sim::GenerateProfile<float>(spec, rng, planecal::Span<ProfilePoint<float>>(pts.data(), n));
      p.points.push_back(std::move(pts));
    }
  }
  return p;
}

// Angle (rad) and z-at-x=0 (mm) errors of a line given as normal (nx, nz), offset.
void ReportErrors(benchmark::State& state, double sum_angle_sq, double sum_z_sq, int fits) {
  state.counters["angle_err_rms_urad"] = 1e6 * std::sqrt(sum_angle_sq / fits);
  state.counters["z0_err_rms_um"] = 1e3 * std::sqrt(sum_z_sq / fits);
  // kIsRate | kInvert turns the value into time / value: nanoseconds per point.
  state.counters["ns_per_point"] = benchmark::Counter(
      1e-9 * static_cast<double>(state.iterations()) * static_cast<double>(state.range(0)),
      benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}

void Accumulate(const Line<double>& truth, double nx, double nz, double offset, double* angle_sq, double* z_sq) {
  if (nz < 0) {
    nx = -nx;
    nz = -nz;
    offset = -offset;
  }
  const double cross = nx * truth.normal.y() - nz * truth.normal.x();
  const double dz = -offset / nz + truth.offset / truth.normal.y();
  *angle_sq += cross * cross;
  *z_sq += dz * dz;
}

// A fitted line as normal (nx, nz) and offset; ok is false for no line.
struct FittedLine {
  bool ok = false;
  double nx = 0, nz = 1, offset = 0;
};

// Times fit over the cycled profiles of state.range(0) points and reports
// the error of the first 10,000 fits against the true line.
template <typename Fit>
void RunFits(benchmark::State& state, Fit fit) {
  const Profiles& p = GetProfiles(static_cast<std::size_t>(state.range(0)));
  double a2 = 0, z2 = 0;
  int fits = 0, i = 0;
  for (auto _ : state) {
    const auto& pts = p.points[static_cast<std::size_t>(i++ % Profiles::kCount)];
    const FittedLine line = fit(planecal::Span<const ProfilePoint<float>>(pts.data(), pts.size()));
    benchmark::DoNotOptimize(line);
    if (line.ok && fits < 10000) {
      Accumulate(p.truth, line.nx, line.nz, line.offset, &a2, &z2);
      ++fits;
    }
  }
  ReportErrors(state, a2, z2, fits > 0 ? fits : 1);
  state.SetComplexityN(state.range(0));
}

template <typename Estimate>
FittedLine FromPlanecal(const planecal::Result<Estimate>& fit) {
  FittedLine out;
  out.ok = fit.ok();
  if (out.ok) {
    out.nx = fit->line.normal.x();
    out.nz = fit->line.normal.y();
    out.offset = fit->line.offset;
  }
  return out;
}

void BM_LineFitPlain(benchmark::State& state) {
  RunFits(state, [](planecal::Span<const ProfilePoint<float>> pts) {
    planecal::Moments<float> m;
    m.AddPoints(pts);
    return FromPlanecal(planecal::FitLine(m));
  });
}

void BM_LineFitRobust(benchmark::State& state) {
  RunFits(state, [](planecal::Span<const ProfilePoint<float>> pts) {
    return FromPlanecal(planecal::FitLineRobust<float>(pts));
  });
}

BENCHMARK(BM_LineFitPlain)->Arg(800)->Arg(3200);
BENCHMARK(BM_LineFitRobust)->Arg(800)->Arg(3200);
// Scaling in the profile length: time against points, with a fitted slope.
void BM_LineFitRobustScaling(benchmark::State& state) { BM_LineFitRobust(state); }
BENCHMARK(BM_LineFitRobustScaling)
    ->Arg(100)->Arg(200)->Arg(400)->Arg(800)->Arg(1600)->Arg(3200)->Arg(4096)
    ->Complexity(benchmark::oN);

#if defined(PLANECAL_BENCH_OPENCV)
// cv::fitLine wants finite points: the caller removes dropouts first, as a
// PC tool would; that copy is part of the measured time.
void CvFit(benchmark::State& state, int distance) {
  std::vector<cv::Point2f> buf;
  RunFits(state, [&](planecal::Span<const ProfilePoint<float>> pts) {
    buf.clear();
    for (const auto& q : pts) {
      if (std::isfinite(q.x) && std::isfinite(q.z)) buf.emplace_back(q.x, q.z);
    }
    cv::Vec4f line;
    cv::fitLine(buf, line, distance, 0, 0.01, 0.01);
    // Direction (vx, vz) through (x0, z0): normal (-vz, vx).
    FittedLine out;
    out.ok = true;
    out.nx = -line[1];
    out.nz = line[0];
    out.offset = -(out.nx * line[2] + out.nz * line[3]);
    return out;
  });
}
void BM_CvFitLineL2(benchmark::State& state) { CvFit(state, cv::DIST_L2); }
void BM_CvFitLineHuber(benchmark::State& state) { CvFit(state, cv::DIST_HUBER); }
BENCHMARK(BM_CvFitLineL2)->Arg(800)->Arg(3200);
BENCHMARK(BM_CvFitLineHuber)->Arg(800)->Arg(3200);
#endif

}  // namespace

BENCHMARK_MAIN();
