// Compile-only probes of API misuse: each case, selected by a -D, must fail
// to compile with the diagnostic tests/CMakeLists.txt names (and the file
// with no case selected must compile).
// The span and HAL cases include only what they probe (no Eigen: each
// compile takes a tenth of a second instead of seconds).
#if defined(MISUSE_SPAN_TO_BASE) || defined(MISUSE_SPAN_DROPS_CONST)
#include "planecal/span.h"
#elif !defined(MISUSE_MATH_INCLUDES_HAL)
#include "planecal/engine.h"
#include "planecal/span.h"
#include "planecal/status.h"
#endif

namespace {
struct Base {
  int a;
};
struct Derived : Base {
  int b;
};
}  // namespace

#if defined(MISUSE_DROPPED_STATUS)
void DropStatus(planecal::Engine<double>& engine, planecal::Calibration<double>* out) { engine.Solve(out); }
#elif defined(MISUSE_DROPPED_RESULT)
void DropResult(const planecal::Moments<double>& m) { planecal::FitLine(m); }
#elif defined(MISUSE_SPAN_TO_BASE)
planecal::Span<const Base> ToBase(planecal::Span<Derived> d) { return d; }
#elif defined(MISUSE_SPAN_DROPS_CONST)
planecal::Span<int> DropConst(planecal::Span<const int> d) { return d; }
#elif defined(MISUSE_MATH_INCLUDES_HAL)
#include "planecal/hal.h"
#else
// Allowed: adding const, and a deliberate drop.
planecal::Span<const Derived> AddConst(planecal::Span<Derived> d) { return d; }
void DeliberateDrop(planecal::Engine<double>& engine, planecal::Calibration<double>* out) {
  static_cast<void>(engine.Solve(out));
}
#endif
