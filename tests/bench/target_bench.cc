// Instruction counts on the Cortex-M images (scripts/target-bench). Run
// under QEMU with -icount shift=0, the virtual clock advances one
// nanosecond an instruction, and SysTick, clocked from it, counts a fixed
// number of instructions a tick; a loop of a known instruction count
// measures that number, so the image reports instructions, not ticks.
// Prints one "bench <scalar> <name> <size> <instructions>" line a result.
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <new>

#include "planecal/engine.h"
#include "planecal/line_fit.h"
#include "planecal/session.h"
#include "planecal_sim/profile_sim.h"
#include "planecal_sim/scene.h"

namespace {

using namespace planecal;

volatile std::uint32_t* const kSystCsr = reinterpret_cast<volatile std::uint32_t*>(0xE000E010u);
volatile std::uint32_t* const kSystRvr = reinterpret_cast<volatile std::uint32_t*>(0xE000E014u);
volatile std::uint32_t* const kSystCvr = reinterpret_cast<volatile std::uint32_t*>(0xE000E018u);
constexpr std::uint32_t kReload = 0x00FFFFFFu;

volatile std::uint32_t g_wraps = 0;

// Ticks since StartTimer, wraps included (SysTick counts down).
std::uint64_t Ticks() {
  for (;;) {
    const std::uint32_t before = g_wraps;
    const std::uint32_t value = *kSystCvr;
    if (g_wraps == before) return static_cast<std::uint64_t>(before) * (kReload + 1u) + (kReload - value);
  }
}

void StartTimer() {
  *kSystRvr = kReload;
  *kSystCvr = 0;
  *kSystCsr = 0x7u;  // enable, interrupt on wrap, processor clock
  // The first tick loads the reload value into the counter: from then on a
  // wrap is a wrap.
  while (*kSystCvr == 0) {
  }
  g_wraps = 0;
}

// 2 n instructions: subs and bne a turn.
__attribute__((noinline)) void Spin(std::uint32_t n) {
  __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n) : : "cc");
}

double g_instructions_per_tick = 0.0;

void Calibrate() {
  constexpr std::uint32_t kTurns = 4000000;
  const std::uint64_t t0 = Ticks();
  Spin(kTurns);
  const std::uint64_t t1 = Ticks();
  g_instructions_per_tick = 2.0 * kTurns / static_cast<double>(t1 - t0);
  std::printf("bench - instructions_per_tick 0 %.4f\n", g_instructions_per_tick);
}

// Instructions of f(), less the empty call's.
template <typename F>
double Measure(F f) {
  const std::uint64_t e0 = Ticks();
  const std::uint64_t e1 = Ticks();
  const std::uint64_t t0 = Ticks();
  f();
  const std::uint64_t t1 = Ticks();
  const double ticks = static_cast<double>(t1 - t0) - static_cast<double>(e1 - e0);
  return ticks * g_instructions_per_tick;
}

constexpr int kProfiles = 4;  // distinct profiles a size, each fitted once
ProfilePoint<float> g_points_f[kProfiles][3200];
ProfilePoint<double> g_points_d[kProfiles][3200];
template <typename S>
ProfilePoint<S> (&Points())[kProfiles][3200];
template <>
ProfilePoint<float> (&Points<float>())[kProfiles][3200] { return g_points_f; }
template <>
ProfilePoint<double> (&Points<double>())[kProfiles][3200] { return g_points_d; }

sim::Scene g_scene;
Engine<float> g_engine_f;
Engine<double> g_engine_d;
Engine<float>& EngineOf(float) { return g_engine_f; }
Engine<double>& EngineOf(double) { return g_engine_d; }

template <typename S>
const char* Name() {
  return sizeof(S) == 4 ? "float" : "double";
}

// The host benchmark's profiles: slope 0.2, 0.02 mm z and 0.005 mm x noise,
// 22 % background 20 mm behind, 3 % spikes.
#if defined(PLANECAL_BENCH_PROFILE_FIT)
constexpr std::size_t kFitSizes[] = {3200};
#else
constexpr std::size_t kFitSizes[] = {800, 3200};
#endif

// FNV-1a over the bits of the bench profiles' fits (the lines, the gates,
// sigma, band, inliers): a kernel change that is to leave the results
// unchanged to the bit leaves this unchanged (scripts/target_bench.py
// prints it beside the counts).
template <typename S>
std::uint32_t FitDigest(std::size_t n) {
  std::uint32_t h = 2166136261u;
  const auto mix = [&h](S value) {
    unsigned char bytes[sizeof(S)];
    std::memcpy(bytes, &value, sizeof(S));
    for (unsigned char b : bytes) {
      h ^= b;
      h *= 16777619u;
    }
  };
  for (int k = 0; k < kProfiles; ++k) {
    const Result<LineFit<S>> fit = FitLineRobust<S>(Span<const ProfilePoint<S>>(Points<S>()[k], n));
    if (!fit.ok()) return 0;
    const LineFit<S>& f = fit.value();
    mix(f.line.normal.x());
    mix(f.line.normal.y());
    mix(f.line.offset);
    mix(f.sigma);
    mix(f.band);
    mix(f.gate.normal.x());
    mix(f.gate.normal.y());
    mix(f.gate.offset);
    mix(static_cast<S>(f.counts.inliers));
  }
  return h;
}

// The profiles' fits, measured: name "fit" for the host benchmark's
// profiles, "fit_dropouts" for the same with 30 % of the points without a
// return (NaN), as a profiler gives them off a dark or steep surface.
template <typename S>
int BenchFitOf(const char* name, double dropout_fraction) {
  for (std::size_t n : kFitSizes) {
    sim::ProfileSpec spec;
    spec.slope = 0.2;
    spec.sigma_z = 0.02;
    spec.sigma_x = 0.005;
    spec.background_fraction = 0.22;
    spec.spike_fraction = 0.03;
    spec.dropout_fraction = dropout_fraction;
    sim::Rng rng(42);
    for (int k = 0; k < kProfiles; ++k) sim::GenerateProfile<S>(spec, rng, Span<ProfilePoint<S>>(Points<S>()[k], n));
    int failed = 0;
    const double instructions = Measure([&] {
      for (int k = 0; k < kProfiles; ++k) {
        failed += FitLineRobust<S>(Span<const ProfilePoint<S>>(Points<S>()[k], n)).ok() ? 0 : 1;
      }
    });
    if (failed != 0) return 1;
#if !defined(PLANECAL_BENCH_PROFILE_FIT)  // the profile image counts the measured fits alone
    std::printf("digest %s %s %u %08lx\n", Name<S>(), name, static_cast<unsigned>(n),
                static_cast<unsigned long>(FitDigest<S>(n)));
#endif
    std::printf("bench %s %s_instructions_per_point %u %.2f\n", Name<S>(), name, static_cast<unsigned>(n),
                instructions / (kProfiles * static_cast<double>(n)));
  }
  return 0;
}

template <typename S>
int BenchFit() {
#if defined(PLANECAL_BENCH_PROFILE_FIT)
  return BenchFitOf<S>("fit", 0.0);
#else
  // The dropouts first: the capture close below reads the last profiles.
  return BenchFitOf<S>("fit_dropouts", 0.3) != 0 || BenchFitOf<S>("fit", 0.0) != 0 ? 1 : 0;
#endif
}

PendingProfile<float> g_pending_f[4];
PendingProfile<double> g_pending_d[4];
Span<PendingProfile<float>> PendingOf(float) { return Span<PendingProfile<float>>(g_pending_f); }
Span<PendingProfile<double>> PendingOf(double) { return Span<PendingProfile<double>>(g_pending_d); }
alignas(Session<double>) unsigned char g_session_storage[sizeof(Session<double>)];

// Closing a capture: a session holding one open capture of two profiles,
// then Finish, which closes it (pose average, line refit, the engine's
// AddCapture).
template <typename S>
int BenchCaptureClose() {
  static_assert(sizeof(Session<S>) <= sizeof(g_session_storage), "storage");
  Session<S>* session = new (g_session_storage) Session<S>(PendingOf(S(0)));
  Transform<S> pose;
  pose.rotation = RotX<S>(S(0.3));
  pose.translation = Vec3<S>(S(500), S(20), S(300));
  if (session->AddPose(0, pose) != Status::kOk ||
      session->AddProfile(500, Span<const ProfilePoint<S>>(Points<S>()[0], 800)) != Status::kOk ||
      session->AddProfile(600, Span<const ProfilePoint<S>>(Points<S>()[0], 800)) != Status::kOk ||
      session->AddPose(1000, pose) != Status::kOk || session->counts().used != 2) {
    return 1;
  }
  Status finished = Status::kOk;
  const double close = Measure([&] { finished = session->Finish(); });
  if (finished != Status::kOk || session->engine().capture_count() != 1) return 1;
  std::printf("bench %s capture_close_instructions 2 %.0f\n", Name<S>(), close);
  session->~Session<S>();
  return 0;
}

// The seed protocol's 77 captures (one 200-point profile each): adding the
// captures, the closed form, the whole solve and the prediction.
template <typename S>
int BenchSolve() {
  sim::Rng rng(41);
  if (sim::MakeSeedProtocolScene(rng, 7, &g_scene) != Status::kOk) return 1;
  Engine<S>& engine = EngineOf(S(0));
  sim::SensorNoise noise;
  noise.points = 200;
  sim::Rng feed(43);
  // Each capture from its outlier-free profile's plain moments, not the
  // robust fit: the solve's input, and so its count, does not move when
  // a change to the fit moves the lines at rounding level.
  engine.Reset();
  const Span<ProfilePoint<S>> profile(Points<S>()[0], noise.points);
  for (std::size_t j = 0; j < g_scene.capture_count; ++j) {
    if (sim::SimulateProfile<S>(g_scene, g_scene.captures[j], noise, feed, profile) != Status::kOk) return 1;
    LineFit<S> fit;
    fit.moments.AddPoints(Span<const ProfilePoint<S>>(profile.data(), profile.size()));
    Transform<S> pose;
    pose.rotation = g_scene.captures[j].base_T_flange.rotation.template cast<S>();
    pose.translation = g_scene.captures[j].base_T_flange.translation.template cast<S>();
    if (engine.AddCapture(g_scene.captures[j].station, pose, fit) != Status::kOk) return 1;
  }
  // Adding the captures again: the engine's share of closing a capture.
  Capture<S> saved[77];
  std::uint32_t stations[77];
  const std::size_t count = engine.capture_count();
  if (count != 77) return 1;
  LineFit<S> fits[77];
  for (std::size_t j = 0; j < count; ++j) {
    saved[j] = engine.capture(j);
    stations[j] = engine.station_id(saved[j].station());
    fits[j].moments = saved[j].moments();
  }
  engine.Reset();
  int failed = 0;
  const double add = Measure([&] {
    for (std::size_t j = 0; j < count; ++j) {
      failed += engine.AddCapture(stations[j], saved[j].base_T_flange(), fits[j]) == Status::kOk ? 0 : 1;
    }
  });
  if (failed != 0) return 1;
  std::printf("bench %s capture_add_instructions 77 %.0f\n", Name<S>(), add / 77.0);
  Calibration<S> cal;
  Status closed = Status::kOk;
  const double closed_form = Measure([&] { closed = engine.ClosedForm(&cal); });
  if (closed != Status::kOk) return 1;
  std::printf("bench %s closed_form_instructions 77 %.0f\n", Name<S>(), closed_form);
  Status solved = Status::kOk;
  const double solve = Measure([&] { solved = engine.Solve(&cal); });
  if (solved != Status::kOk) return 1;
  std::printf("bench %s solve_instructions 77 %.0f\n", Name<S>(), solve);
  // The per-capture prediction (Engine::Predict) over the same 77 captures.
  Prediction<S> predicted;
  Status prediction = Status::kOk;
  const double predict = Measure([&] { prediction = engine.Predict(cal.flange_T_sensor, &predicted); });
  if (prediction != Status::kOk || predicted.undetermined != 0) return 1;
  std::printf("bench %s predict_instructions 77 %.0f\n", Name<S>(), predict);
  return 0;
}

}  // namespace

int main() {
  StartTimer();
#if defined(PLANECAL_BENCH_PROFILE_FIT)
  // scripts/target-profile: QEMU logs every block executed, so the image
  // does only the float fits (no calibration loop of eight million
  // instructions; the counts it prints are 0).
  const int fitted = BenchFit<float>();
  std::printf(fitted == 0 ? "bench done\n" : "bench failed: a fit\n");
  return fitted;
#endif
  Calibrate();
  if (BenchFit<float>() != 0 || BenchFit<double>() != 0) {
    std::printf("bench failed: a fit\n");
    return 1;
  }
  if (BenchCaptureClose<float>() != 0 || BenchCaptureClose<double>() != 0) {
    std::printf("bench failed: the capture close\n");
    return 1;
  }
  if (BenchSolve<float>() != 0 || BenchSolve<double>() != 0) {
    std::printf("bench failed: the solve\n");
    return 1;
  }
  std::printf("bench done\n");
  return 0;
}

extern "C" void planecal_systick_handler(void) { g_wraps = g_wraps + 1u; }
