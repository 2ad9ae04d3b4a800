// Engine benchmarks on the seed's protocol (7 plates x 10 poses = 70
// captures, 3 profiles of 800 points each): the closed form alone and the
// refinement alone, from the same captures.
#include <benchmark/benchmark.h>

#include <map>
#include <memory>

#include "planecal/engine.h"
#include "planecal_sim/scene.h"
#include "seed_scene.h"

namespace {

using planecal::Calibration;
using planecal::Engine;
using planecal::Status;

struct Fixture {
  planecal::sim::Scene scene;
  Engine<double> engine;
  Calibration<double> closed_form;
  Status status = Status::kOk;
  bool ok = false;
};

Fixture& GetFixture() {
  static std::unique_ptr<Fixture> f;
  if (f) return *f;
  f = std::make_unique<Fixture>();
  planecal::sim::Rng rng(5);
  if (planecal::bench::MakeSeventyCaptureScene(rng, &f->scene) != Status::kOk) return *f;
  planecal::sim::SensorNoise noise;
  static planecal::ProfilePoint<double> buf[800];
  if (planecal::sim::FeedScene<double>(f->scene, noise, 3, rng, planecal::Span<planecal::ProfilePoint<double>>(buf, 800),
                                       &f->engine) != Status::kOk) {
    return *f;
  }
  f->ok = f->engine.ClosedForm(&f->closed_form) == Status::kOk;
  return *f;
}

void BM_ClosedForm(benchmark::State& state) {
  Fixture& f = GetFixture();
  if (!f.ok || static_cast<std::size_t>(state.range(0)) != f.engine.capture_count()) {
    state.SkipWithError("fixture");
    return;
  }
  for (auto _ : state) {
    Calibration<double> cal;
    benchmark::DoNotOptimize(f.engine.ClosedForm(&cal));
    benchmark::DoNotOptimize(cal);
  }
}

void BM_Refine(benchmark::State& state) {
  Fixture& f = GetFixture();
  if (!f.ok || static_cast<std::size_t>(state.range(0)) != f.engine.capture_count()) {
    state.SkipWithError("fixture");
    return;
  }
  std::size_t iterations = 0;
  for (auto _ : state) {
    Calibration<double> cal = f.closed_form;
    benchmark::DoNotOptimize(f.engine.Refine(&cal));
    iterations = cal.iterations;
    benchmark::DoNotOptimize(cal);
  }
  state.counters["lm_iterations"] = static_cast<double>(iterations);
}

// Scaling in the number of captures: a fixed plate seen from N/5
// orientations, five translations each (one 800-point profile a capture),
// refined from its closed form. The engine holds the captures in its own
// fixed storage: sizeof(Capture) bytes each, whatever N is; the benchmark
// build raises PLANECAL_MAX_CAPTURES to 1040 for this (1024 captures and
// the scene's last, partly used orientation group).
void BM_RefineCaptures(benchmark::State& state) {
  const std::size_t n = static_cast<std::size_t>(state.range(0));
  static std::map<std::size_t, std::unique_ptr<Fixture>> cache;
  std::unique_ptr<Fixture>& f = cache[n];
  if (!f) {
    f = std::make_unique<Fixture>();
    if (n > planecal::kMaxCaptures) {
      state.SkipWithError("capacity: build with PLANECAL_MAX_CAPTURES >= 1040");
      return;
    }
    // The first scene seed from 9 on whose captures initialise (with few
    // orientations a random plate can leave the translation undetermined).
    for (std::uint64_t seed = 9; seed < 40 && !f->ok; ++seed) {
      planecal::sim::Rng rng(seed);
      f->status = planecal::sim::MakeFixedPlateScene(rng, (n + 4) / 5, &f->scene);
      if (f->status != Status::kOk) break;
      f->scene.capture_count = n;
      planecal::sim::SensorNoise noise;
      static planecal::ProfilePoint<double> buf[800];
      f->status = planecal::sim::FeedScene<double>(f->scene, noise, 1, rng,
                                                   planecal::Span<planecal::ProfilePoint<double>>(buf, 800), &f->engine);
      if (f->status == Status::kOk) f->status = f->engine.Initialise(&f->closed_form);
      f->ok = f->status == Status::kOk;
    }
  }
  if (!f->ok) {
    state.SkipWithError(planecal::StatusName(f->status));
    return;
  }
  std::size_t iterations = 0;
  for (auto _ : state) {
    Calibration<double> cal = f->closed_form;
    benchmark::DoNotOptimize(f->engine.Refine(&cal));
    iterations = cal.iterations;
  }
  state.counters["lm_iterations"] = static_cast<double>(iterations);
  state.counters["bytes_per_capture"] = static_cast<double>(sizeof(planecal::Capture<double>));
  state.counters["us_per_capture_iteration"] = benchmark::Counter(
      1e-6 * static_cast<double>(state.iterations()) * static_cast<double>(n) * static_cast<double>(iterations),
      benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
  state.SetComplexityN(state.range(0));
}

BENCHMARK(BM_ClosedForm)->Arg(70)->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_RefineCaptures)->RangeMultiplier(2)->Range(16, 1024)->Unit(benchmark::kMicrosecond)
    ->Complexity(benchmark::oN);
BENCHMARK(BM_Refine)->Arg(70)->Unit(benchmark::kMicrosecond);

}  // namespace
