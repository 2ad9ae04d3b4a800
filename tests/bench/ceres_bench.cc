// The solve beside the peer a PC tool would use: Ceres over every raw point
// of the seed's protocol (7 plates x 10 poses = 70 captures, 3 profiles of
// 800 points each: 168,000 points), against the engine's refinement from the
// same captures and the same closed-form start.
//
// Both minimise the same cost: the z-residual of each point against its
// plate, (a0 x + a2) / a1 + z (method.md), with the engine in point
// weighting (PoseNoise::kIgnore, no robust down-weighting), where its
// moment-based optimum is the point-level optimum. The benchmarks report
// each one's time, its heap peak, and how far the two optima are apart.
#undef EIGEN_NO_MALLOC  // Ceres is dynamic; the benchmark binary is host-only
#include <benchmark/benchmark.h>
#include <ceres/ceres.h>

#include <memory>
#include <vector>

#include "heap_meter.h"
#include "planecal/engine.h"
#include "planecal_sim/scene.h"
#include "seed_scene.h"

namespace {

using planecal::Calibration;
using planecal::Engine;
using planecal::Status;
using planecal::Transform;

struct RawCapture {
  Transform<double> pose;
  std::size_t station = 0;
  std::vector<planecal::ProfilePoint<double>> points;
};

struct Fixture {
  planecal::sim::Scene scene;
  std::vector<RawCapture> captures;
  std::unique_ptr<Engine<double>> engine;  // point weighting, no robust weights
  Calibration<double> start;               // the closed form both solvers start from
  Calibration<double> refined;             // the engine's optimum
  std::size_t points = 0;
  bool ok = false;
};

Fixture& GetFixture() {
  static std::unique_ptr<Fixture> f;
  if (f) return *f;
  f = std::make_unique<Fixture>();
  planecal::sim::Rng rng(5);
  if (planecal::bench::MakeSeventyCaptureScene(rng, &f->scene) != Status::kOk) return *f;
  planecal::EngineConfig<double> config;
  config.pose_noise = planecal::PoseNoise::kIgnore;
  config.capture_outlier_scale = 1e30;
  f->engine = std::make_unique<Engine<double>>(config);
  planecal::sim::SensorNoise noise;
  for (std::size_t j = 0; j < f->scene.capture_count; ++j) {
    RawCapture c;
    c.pose = f->scene.captures[j].base_T_flange;
    c.station = f->scene.captures[j].station;
    planecal::Moments<double> m;
    for (int profile = 0; profile < 3; ++profile) {
      std::vector<planecal::ProfilePoint<double>> pts(noise.points);
      if (planecal::sim::SimulateProfile<double>(f->scene, f->scene.captures[j], noise, rng,
                                                 planecal::Span<planecal::ProfilePoint<double>>(pts.data(), pts.size())) !=
          Status::kOk) {
        return *f;
      }
      m.AddPoints(planecal::Span<const planecal::ProfilePoint<double>>(pts.data(), pts.size()));
      c.points.insert(c.points.end(), pts.begin(), pts.end());
    }
    planecal::LineFit<double> fit;
    fit.moments = m;
    const planecal::Result<planecal::LineEstimate<double>> est = planecal::FitLine(m);
    if (!est.ok()) return *f;
    fit.line = est->line;
    if (f->engine->AddCapture(static_cast<std::uint32_t>(c.station), c.pose, fit) != Status::kOk) return *f;
    f->points += c.points.size();
    f->captures.push_back(std::move(c));
  }
  if (f->engine->ClosedForm(&f->start) != Status::kOk) return *f;
  f->refined = f->start;
  f->ok = f->engine->Refine(&f->refined) == Status::kOk;
  return *f;
}

// One point's z-residual; parameters: the hand-eye rotation (Eigen
// quaternion x y z w), its translation, the plate's unit normal and offset.
struct PointResidual {
  PointResidual(const Transform<double>& pose, double x, double z) : rb(pose.rotation), tb(pose.translation), x(x), z(z) {}

  template <typename T>
  bool operator()(const T* q, const T* t, const T* n, const T* d, T* r) const {
    const Eigen::Quaternion<T> he(q[3], q[0], q[1], q[2]);
    const Eigen::Matrix<T, 3, 3> rhe = he.toRotationMatrix();
    const Eigen::Matrix<T, 3, 1> nb(n[0], n[1], n[2]);
    const Eigen::Matrix<T, 3, 1> nf = rb.cast<T>().transpose() * nb;  // the normal in the flange frame
    const T a0 = nf.dot(rhe.col(0));
    const T a1 = nf.dot(rhe.col(2));
    const T a2 = nf.dot(Eigen::Matrix<T, 3, 1>(t[0], t[1], t[2])) + nb.dot(tb.cast<T>()) + d[0];
    r[0] = (a0 * T(x) + a2) / a1 + T(z);
    return true;
  }

  Eigen::Matrix3d rb;
  Eigen::Vector3d tb;
  double x, z;
};

struct CeresSolution {
  Transform<double> hand_eye;
  int iterations = 0;
  bool converged = false;
};

// Builds the point-level problem from the closed form and solves it, the way
// a PC tool would: one residual block per point, automatic derivatives,
// quaternion and sphere manifolds, dense normal equations, one thread.
CeresSolution SolveWithCeres(const Fixture& f) {
  const Eigen::Quaterniond q0(f.start.flange_T_sensor.rotation);
  double q[4] = {q0.x(), q0.y(), q0.z(), q0.w()};
  double t[3] = {f.start.flange_T_sensor.translation.x(), f.start.flange_T_sensor.translation.y(),
                 f.start.flange_T_sensor.translation.z()};
  std::vector<double> planes(4 * f.start.station_count);
  for (std::size_t s = 0; s < f.start.station_count; ++s) {
    for (int i = 0; i < 3; ++i) planes[4 * s + static_cast<std::size_t>(i)] = f.start.planes[s].normal(i);
    planes[4 * s + 3] = f.start.planes[s].offset;
  }
  ceres::Problem problem;
  problem.AddParameterBlock(q, 4, new ceres::EigenQuaternionManifold);
  problem.AddParameterBlock(t, 3);
  for (std::size_t s = 0; s < f.start.station_count; ++s) {
    problem.AddParameterBlock(&planes[4 * s], 3, new ceres::SphereManifold<3>);
    problem.AddParameterBlock(&planes[4 * s + 3], 1);
  }
  for (const RawCapture& c : f.captures) {
    for (const planecal::ProfilePoint<double>& p : c.points) {
      problem.AddResidualBlock(new ceres::AutoDiffCostFunction<PointResidual, 1, 4, 3, 3, 1>(new PointResidual(c.pose, p.x, p.z)),
                               nullptr, q, t, &planes[4 * c.station], &planes[4 * c.station + 3]);
    }
  }
  ceres::Solver::Options options;
  options.linear_solver_type = ceres::DENSE_NORMAL_CHOLESKY;
  options.num_threads = 1;
  options.function_tolerance = 1e-14;
  options.gradient_tolerance = 1e-14;
  options.parameter_tolerance = 1e-12;
  options.max_num_iterations = 100;
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  CeresSolution out;
  out.hand_eye.rotation = Eigen::Quaterniond(q[3], q[0], q[1], q[2]).normalized().toRotationMatrix();
  out.hand_eye.translation = Eigen::Vector3d(t[0], t[1], t[2]);
  out.iterations = static_cast<int>(summary.iterations.size()) - 1;
  out.converged = summary.termination_type == ceres::CONVERGENCE;
  return out;
}

// How far an optimum is from the engine's: rotation (rad) and translation
// relative to its length.
void ReportAgreement(benchmark::State& state, const Transform<double>& a, const Transform<double>& b) {
  const double rot = planecal::RotationAngle<double>(a.rotation, b.rotation);
  const double trans = (a.translation - b.translation).norm() / b.translation.norm();
  state.counters["rot_diff_rad"] = rot;
  state.counters["trans_diff_rel"] = trans;
  if (!(rot <= 1e-6 && trans <= 1e-6)) state.SkipWithError("optima differ by more than 1e-6");
}

void BM_CeresBatch(benchmark::State& state) {
  Fixture& f = GetFixture();
  if (!f.ok || static_cast<std::size_t>(state.range(0)) != f.captures.size()) {
    state.SkipWithError("fixture");
    return;
  }
  CeresSolution solution;
  std::size_t peak = 0;
  for (auto _ : state) {
    const std::size_t base = planecal::bench::HeapInUse();
    planecal::bench::ResetHeapPeak();
    solution = SolveWithCeres(f);
    peak = planecal::bench::HeapPeak() - base;
    benchmark::DoNotOptimize(solution);
  }
  state.counters["points"] = static_cast<double>(f.points);
  state.counters["iterations"] = solution.iterations;
  state.counters["heap_peak_bytes"] = static_cast<double>(peak);
  if (!solution.converged) state.SkipWithError("Ceres did not converge");
  ReportAgreement(state, solution.hand_eye, f.refined.flange_T_sensor);
}

// The engine's refinement on the same captures and cost, from the same start.
void BM_RefinePointWeighted(benchmark::State& state) {
  Fixture& f = GetFixture();
  if (!f.ok || static_cast<std::size_t>(state.range(0)) != f.captures.size()) {
    state.SkipWithError("fixture");
    return;
  }
  Calibration<double> cal;
  std::size_t peak = 0;
  for (auto _ : state) {
    const std::size_t base = planecal::bench::HeapInUse();
    planecal::bench::ResetHeapPeak();
    cal = f.start;
    benchmark::DoNotOptimize(f.engine->Refine(&cal));
    peak = planecal::bench::HeapPeak() - base;
  }
  state.counters["iterations"] = static_cast<double>(cal.iterations);
  state.counters["heap_peak_bytes"] = static_cast<double>(peak);
  state.counters["engine_bytes"] = static_cast<double>(sizeof(Engine<double>));
}

BENCHMARK(BM_CeresBatch)->Arg(70)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_RefinePointWeighted)->Arg(70)->Unit(benchmark::kMicrosecond);

}  // namespace
