// Planned captures: refusals, and the prediction in float against double
// (the Monte Carlo check of the prediction is in tests/host/engine_crlb_test.cc).
#include "planecal/plan.h"

#include <cmath>
#include <limits>

#include "planecal_sim/scene.h"
#include "ptest.h"

namespace planecal {
namespace {

sim::Scene g_plan_scene;
Engine<float> g_plan_f{PlanningConfig<float>()};
Engine<double> g_plan_d{PlanningConfig<double>()};

template <typename S>
Transform<S> Cast(const Transform<double>& t) {
  Transform<S> out;
  out.rotation = t.rotation.cast<S>();
  out.translation = t.translation.cast<S>();
  return out;
}

template <typename S>
Plane<S> Cast(const Plane<double>& p) {
  Plane<S> out;
  out.normal = p.normal.cast<S>();
  out.offset = static_cast<S>(p.offset);
  return out;
}

template <typename S>
Status PlanSeedProtocol(Engine<S>* engine, Calibration<S>* out) {
  engine->Reset();
  for (std::size_t j = 0; j < g_plan_scene.capture_count; ++j) {
    PlannedCapture<S> planned;
    planned.station = g_plan_scene.captures[j].station;
    planned.base_T_flange = Cast<S>(g_plan_scene.captures[j].base_T_flange);
    planned.points = 8000;
    const Status st = AddPlannedCapture(planned, Cast<S>(g_plan_scene.flange_T_sensor),
                                        Cast<S>(g_plan_scene.planes[planned.station]), engine);
    if (st != Status::kOk) return st;
  }
  return engine->Solve(out);
}

PTEST(Plan, FloatPredictsWhatDoubleDoes) {
  sim::Rng rng(5);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 7, &g_plan_scene) == Status::kOk);
  Calibration<double> d;
  Calibration<float> f;
  PASSERT_TRUE(PlanSeedProtocol(&g_plan_d, &d) == Status::kOk);
  PASSERT_TRUE(PlanSeedProtocol(&g_plan_f, &f) == Status::kOk);
  for (int i = 0; i < 3; ++i) {
    PEXPECT_NEAR(static_cast<double>(f.rotation_sigma(i)) / d.rotation_sigma(i), 1.0, 0.02);
    PEXPECT_NEAR(static_cast<double>(f.translation_sigma(i)) / d.translation_sigma(i), 1.0, 0.02);
  }
  // The plan's data are exact: the solve returns the nominal.
  PEXPECT_LT((d.flange_T_sensor.translation - g_plan_scene.flange_T_sensor.translation).norm(), 1e-6);
}

PTEST(Plan, RefusesWhatNoProfilerWouldSee) {
  sim::Rng rng(6);
  PASSERT_TRUE(sim::MakeSeedProtocolScene(rng, 1, &g_plan_scene) == Status::kOk);
  const Transform<double>& he = g_plan_scene.flange_T_sensor;
  const Plane<double>& plate = g_plan_scene.planes[0];
  PlannedCapture<double> planned;
  planned.base_T_flange = g_plan_scene.captures[0].base_T_flange;
  g_plan_d.Reset();
  PEXPECT_EQ(AddPlannedCapture(planned, he, plate, &g_plan_d), Status::kOk);
  PlannedCapture<double> bad = planned;
  bad.points = 2;
  PEXPECT_EQ(AddPlannedCapture(bad, he, plate, &g_plan_d), Status::kBadInput);
  bad = planned;
  bad.x_max = bad.x_min;
  PEXPECT_EQ(AddPlannedCapture(bad, he, plate, &g_plan_d), Status::kBadInput);
  bad = planned;
  bad.sigma_z = std::numeric_limits<double>::quiet_NaN();
  PEXPECT_EQ(AddPlannedCapture(bad, he, plate, &g_plan_d), Status::kBadInput);
  // The plate behind the sensor.
  Transform<double> away = planned.base_T_flange;
  away.translation += 1000.0 * (planned.base_T_flange * he).rotation.col(2);  // the plate now lies behind
  bad = planned;
  bad.base_T_flange = away;
  PEXPECT_EQ(AddPlannedCapture(bad, he, plate, &g_plan_d), Status::kBadInput);
  // Edge-on: the laser plane's range axis parallel to the plate.
  Plane<double> edge_on;
  const Transform<double> sensor = planned.base_T_flange * he;
  edge_on.normal = sensor.rotation.col(0);
  edge_on.offset = -edge_on.normal.dot(sensor.translation + 150.0 * sensor.rotation.col(2)) + 10.0;
  PEXPECT_EQ(AddPlannedCapture(planned, he, edge_on, &g_plan_d), Status::kBadInput);
  PEXPECT_EQ(g_plan_d.capture_count(), 1u);  // the refusals added nothing
}

}  // namespace
}  // namespace planecal
