// Simulated sweeps (sweep_sim.h).
#include "planecal_sim/sweep_sim.h"

#include <cmath>

#include "planecal/geometry.h"
#include "planecal_sim/cell.h"

namespace planecal::sim {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDegree = kPi / 180.0;

std::uint64_t SweepMix(std::uint64_t seed, std::uint64_t stream, std::uint64_t index) {
  return seed * 0x9E3779B97F4A7C15ull ^ (stream << 56) ^ (index * 0xD1B54A32D192ED03ull) ^ 0x5EEDull;
}

}  // namespace

Status MakeSweepScene(Rng& rng, std::size_t stations, std::size_t orientations, double length_mm,
                      SweepScene* scene, const SweepLayout& layout) {
  if (stations == 0 || stations > kMaxStations || stations * orientations * 4 > kMaxSimSweeps) {
    return Status::kCapacityExceeded;
  }
  Scene& cell = scene->cell;
  cell.flange_T_sensor = SeedHandEye();
  cell.station_count = stations;
  cell.capture_count = 0;
  scene->count = 0;
  const Transform<double> sensor_T_flange = cell.flange_T_sensor.Inverse();
  for (std::size_t s = 0; s < stations; ++s) {
    const Vec3<double> n = RandomPlateNormal(rng, stations == 1 ? 10 * kDegree : 35 * kDegree);
    Vec3<double> c(600, 0, 0);
    if (stations > 1) {
      c += Vec3<double>(rng.Uniform(-100, 100), rng.Uniform(-200, 200), rng.Uniform(-50, 50));
    }
    cell.planes[s].normal = n;
    cell.planes[s].offset = -n.dot(c);
    Mat3<double> first_rotation = Mat3<double>::Identity();  // a plate's first orientation (short turns)
    Vec3<double> first_axis = Vec3<double>::Zero();          // and the axis of its first turn
    for (std::size_t o = 0; o < orientations; ++o) {
      const Vec3<double> shift(rng.Uniform(-20, 20), rng.Uniform(-20, 20), rng.Uniform(-20, 20));
      const Vec3<double> at = c + shift - n * n.dot(shift);
      Transform<double> base_T_sensor;
      if (!layout.short_turns || o == 0) {
        base_T_sensor = RandomViewingSensor(rng, at, n, rng.Uniform(5, layout.short_turns ? 20 : 35) * kDegree);
        first_rotation = base_T_sensor.rotation;
      } else {
        // The first orientation turned 40-60 degrees about a random axis
        // (the second turn's axis orthogonal to the first's), redrawn until
        // the view (the sensor's z axis) is within 40 degrees of -n; the
        // sensor views `at` from the standoff.
        Mat3<double> r;
        do {
          Vec3<double> axis = RandomDirection(rng);
          if (o >= 2) axis = (axis - first_axis * first_axis.dot(axis)).normalized();
          if (o == 1) first_axis = axis;
          r = ExpSO3<double>(rng.Uniform(40, 60) * kDegree * axis) * first_rotation;
        } while (-n.dot(r.col(2)) < std::cos(40 * kDegree));
        base_T_sensor.rotation = r;
        base_T_sensor.translation = at - kStandoffMm * r.col(2);
      }
      const Transform<double> base_T_flange = base_T_sensor * sensor_T_flange;
      const Vec3<double> u1 = RandomInPlane(rng, n);
      const Vec3<double> u2 = n.cross(u1);
      // Two sweeps away from the plate, two towards it; their midpoints
      // span three directions.
      const double back = layout.both_ways ? -0.8 : 0.8;
      const Vec3<double> directions[4] = {(0.6 * u1 + 0.8 * n), (0.6 * u2 + back * n), (-0.6 * u1 + back * n),
                                          (-0.6 * u2 + 0.8 * n)};
      const Vec3<double> midpoints[4] = {Vec3<double>::Zero(), 6.0 * u1, 6.0 * u2, 6.0 * n};
      for (int k = 0; k < 4; ++k) {
        SweepPath& p = scene->paths[scene->count++];
        p.station = static_cast<std::uint32_t>(s);
        p.direction = directions[k].normalized();
        p.start = base_T_flange;
        p.start.translation += midpoints[k] - 0.5 * length_mm * p.direction;
      }
    }
  }
  return Status::kOk;
}

SweepCell::SweepCell(const SweepScene& scene, const SweepConfig& config, std::uint64_t seed)
    : scene_(scene), config_(config), seed_(seed) {
  const double v = config_.speed_mm_s;
  const double a = config_.accel_mm_s2;
  if (!(v > 0.0) || !(a > 0.0) || !(config_.profile_period_us > 0) || !(config_.pose_period_us > 0) ||
      !(config_.transit_speed_mm_s > 0.0) || scene.count == 0) {
    status_ = Status::kBadInput;
    return;
  }
  ramp_s_ = v / a;
  constant_s_ = (config_.length_mm - v * ramp_s_) / v;  // the two ramps cover v^2 / a
  if (!(constant_s_ > 0.0)) {
    status_ = Status::kBadInput;
    return;
  }
  sweep_s_ = 2.0 * ramp_s_ + constant_s_;
  const double period = static_cast<double>(config_.profile_period_us) * 1e-6;
  const std::size_t per_sweep = static_cast<std::size_t>(std::floor(sweep_s_ / period)) + 1;
  double t = config_.dwell_s;
  for (std::size_t k = 0; k < scene.count; ++k) {
    if (k > 0) {
      const Transform<double> from = OnSweep(k - 1, sweep_s_);
      const Transform<double>& to = scene.paths[k].start;
      const double travel = (to.translation - from.translation).norm() / config_.transit_speed_mm_s;
      const double turn = RotationAngle<double>(from.rotation, to.rotation);  // at 1 rad/s
      t += 2.0 * config_.dwell_s + (travel > turn ? travel : turn);
    }
    start_s_[k] = t;
    first_profile_[k] = profile_total_;
    profile_total_ += per_sweep;
    t += sweep_s_;
  }
  first_profile_[scene.count] = profile_total_;
  duration_s_ = t + config_.dwell_s;
  if (config_.joint_sigma_rad > 0.0) {
    for (std::size_t k = 0; k < scene.count; ++k) {
      // Out of the arm's reach at a sweep's start: no joint error to give.
      if (SimArmInverse(scene.paths[k].start, start_q_[k]) != Status::kOk) {
        status_ = Status::kBadInput;
        return;
      }
      Rng rng(SweepMix(seed_, 3, k));
      for (int i = 0; i < 6; ++i) joint_error_[k][i] = config_.joint_sigma_rad * rng.Gaussian();
    }
  }
  if (config_.held_sigma_mm > 0.0 || config_.held_sigma_rad > 0.0) {
    for (std::size_t k = 0; k < scene.count; ++k) {
      Rng rng(SweepMix(seed_, 4, k));
      for (int i = 0; i < 6; ++i) held_error_[k][i] = (i < 3 ? config_.held_sigma_mm : config_.held_sigma_rad) * rng.Gaussian();
    }
  }
}

std::size_t SweepCell::HeldAt(const double (&table)[kMaxSimSweeps][6], double t_s, double out[6]) const {
  std::size_t k = 0;
  while (k + 1 < scene_.count && t_s >= TransitArrive(k)) ++k;
  for (int i = 0; i < 6; ++i) out[i] = table[k][i];
  if (k + 1 < scene_.count) {
    const double leave = TransitLeave(k);
    const double arrive = TransitArrive(k);
    if (t_s > leave && arrive > leave) {
      const double f = (t_s - leave) / (arrive - leave);
      for (int i = 0; i < 6; ++i) out[i] += f * (table[k + 1][i] - table[k][i]);
    }
  }
  return k;
}

Transform<double> SweepCell::WithHeldError(const Transform<double>& pose, double t_s) const {
  double error[6];
  const std::size_t k = HeldAt(held_error_, t_s, error);
  const Mat3<double> turn = ExpSO3<double>(Vec3<double>(error[3], error[4], error[5]));
  Vec3<double> pivot = scene_.paths[k].start.translation;
  if (config_.held_pivot_mm > 0.0 && pivot.norm() > 0.0) pivot -= config_.held_pivot_mm * pivot.normalized();
  Transform<double> out;
  out.rotation = turn * pose.rotation;
  out.translation = pivot + turn * (pose.translation - pivot) + Vec3<double>(error[0], error[1], error[2]);
  return out;
}

Transform<double> SweepCell::WithJointError(const Transform<double>& pose, double t_s) const {
  double error[6];
  const std::size_t k = HeldAt(joint_error_, t_s, error);
  double q[6];
  for (int i = 0; i < 6; ++i) q[i] = start_q_[k][i];  // a start near the answer
  if (SimArmInverse(pose, q) != Status::kOk) {
    ++joint_misses_;
    return pose;
  }
  for (int i = 0; i < 6; ++i) q[i] += error[i];
  const Result<Transform<double>> moved = ForwardKinematics<double>(SimArmDh(), Span<const double>(q, 6));
  if (!moved.ok()) {
    ++joint_misses_;
    return pose;
  }
  return moved.value();
}

double SweepCell::Distance(double u) const {
  const double v = config_.speed_mm_s;
  const double a = config_.accel_mm_s2;
  const double ramp = 0.5 * a * ramp_s_ * ramp_s_;
  const double w_period = config_.ripple_period_s;
  auto ripple = [&](double w) {
    return w_period > 0.0 ? v * config_.ripple * w_period / (2.0 * kPi) * (1.0 - std::cos(2.0 * kPi * w / w_period))
                          : 0.0;
  };
  if (u <= 0.0) return 0.0;
  if (u < ramp_s_) return 0.5 * a * u * u;
  if (u < ramp_s_ + constant_s_) return ramp + v * (u - ramp_s_) + ripple(u - ramp_s_);
  const double w = u - ramp_s_ - constant_s_;
  const double end = w < ramp_s_ ? w : ramp_s_;
  return ramp + v * constant_s_ + ripple(constant_s_) + v * end - 0.5 * a * end * end;
}

Transform<double> SweepCell::OnSweep(std::size_t k, double u) const {
  const SweepPath& p = scene_.paths[k];
  const double s = Distance(u);
  Transform<double> pose = p.start;
  // The bow: sideways, in the plane of the motion and the sensor's view.
  Vec3<double> side = p.direction.cross(p.start.rotation.col(2));
  if (side.norm() < 1e-6) side = p.direction.cross(Vec3<double>::UnitX());
  side.normalize();
  pose.translation += s * p.direction + config_.path_bow_mm * std::sin(kPi * s / config_.length_mm) * side;
  return pose;
}

Transform<double> SweepCell::TruePose(double t_s) const {
  const std::size_t n = scene_.count;
  if (t_s <= start_s_[0]) return scene_.paths[0].start;
  for (std::size_t k = 0; k < n; ++k) {
    if (t_s < start_s_[k]) {
      // Between sweep k - 1 and k: dwell, a straight transit, dwell.
      const Transform<double> from = OnSweep(k - 1, sweep_s_);
      const Transform<double>& to = scene_.paths[k].start;
      const double leave = TransitLeave(k - 1);
      const double arrive = TransitArrive(k - 1);
      if (t_s <= leave) return from;
      if (t_s >= arrive) return to;
      return Interpolate<double>(from, to, (t_s - leave) / (arrive - leave));
    }
    if (t_s <= start_s_[k] + sweep_s_) return OnSweep(k, t_s - start_s_[k]);
  }
  return OnSweep(n - 1, sweep_s_);
}

SweepProfileInfo SweepCell::Profile(std::size_t i) const {
  SweepProfileInfo info;
  std::size_t k = 0;
  while (k + 1 < scene_.count && first_profile_[k + 1] <= i) ++k;
  const double u = static_cast<double>(i - first_profile_[k]) * static_cast<double>(config_.profile_period_us) * 1e-6;
  info.sweep = k;
  info.station = scene_.paths[k].station;
  info.true_time_s = start_s_[k] + u;
  info.t_us = static_cast<std::int64_t>(std::llround(info.true_time_s * 1e6 - config_.time_offset_us));
  info.constant_velocity = u >= ramp_s_ && u <= ramp_s_ + constant_s_;
  return info;
}

template <typename S>
Status SweepCell::RenderProfile(std::size_t i, Span<ProfilePoint<S>> out) const {
  const SweepProfileInfo info = Profile(i);
  SceneCapture at;
  at.station = info.station;
  at.base_T_flange = TruePose(info.true_time_s);
  Rng rng(SweepMix(seed_, 2, i));
  return SimulateProfile<S>(scene_.cell, at, config_.noise, rng, out);
}

std::size_t SweepCell::sample_count() const {
  return static_cast<std::size_t>(duration_s_ * 1e6 / static_cast<double>(config_.pose_period_us)) + 1;
}

PoseSample<double> SweepCell::Sample(std::size_t k) const {
  Rng rng(SweepMix(seed_, 1, k));
  std::int64_t t_us = static_cast<std::int64_t>(k) * config_.pose_period_us;
  if (config_.pose_jitter_us > 0) {
    const double j = rng.Uniform(-1.0, 1.0) * static_cast<double>(config_.pose_jitter_us);
    t_us += static_cast<std::int64_t>(std::llround(j));
  }
  PoseSample<double> s;
  s.t_us = t_us;
  s.kind = PoseKind::kCartesian;
  s.base_T_flange = TruePose(static_cast<double>(t_us) * 1e-6);
  if (config_.joint_sigma_rad > 0.0) s.base_T_flange = WithJointError(s.base_T_flange, static_cast<double>(t_us) * 1e-6);
  if (config_.held_sigma_mm > 0.0 || config_.held_sigma_rad > 0.0) {
    s.base_T_flange = WithHeldError(s.base_T_flange, static_cast<double>(t_us) * 1e-6);
  }
  for (int a = 0; a < 3; ++a) s.base_T_flange.translation(a) += config_.pose_sigma_mm * rng.Gaussian();
  return s;
}

template <typename S>
Status FeedSweeps(const SweepCell& cell, Session<S>* session, Span<ProfilePoint<S>> buffer) {
  const std::size_t points = cell.config().noise.points;
  if (buffer.size() < points) return Status::kCapacityExceeded;
  const Span<ProfilePoint<S>> profile(buffer.data(), points);
  std::size_t k = 0, i = 0;
  std::uint32_t station = 0xFFFFFFFFu;
  while (k < cell.sample_count() || i < cell.profile_count()) {
    if (i >= cell.profile_count() || (k < cell.sample_count() && cell.Sample(k).t_us <= cell.Profile(i).t_us)) {
      const PoseSample<double> d = cell.Sample(k++);
      Transform<S> pose;
      pose.rotation = d.base_T_flange.rotation.template cast<S>();
      pose.translation = d.base_T_flange.translation.template cast<S>();
      const Status added = session->AddPose(d.t_us, pose);
      if (added != Status::kOk) return added;
      continue;
    }
    const SweepProfileInfo info = cell.Profile(i);
    if (info.station != station) {
      const Status set = session->SetStation(info.station);
      if (set != Status::kOk) return set;
      station = info.station;
    }
    if (cell.RenderProfile<S>(i++, profile) != Status::kOk) return Status::kBadInput;
    const Status added = session->AddProfile(info.t_us, Span<const ProfilePoint<S>>(profile.data(), profile.size()));
    if (added != Status::kOk) return added;
  }
  return Status::kOk;
}

template Status FeedSweeps<float>(const SweepCell&, Session<float>*, Span<ProfilePoint<float>>);
template Status FeedSweeps<double>(const SweepCell&, Session<double>*, Span<ProfilePoint<double>>);
template Status SweepCell::RenderProfile<float>(std::size_t, Span<ProfilePoint<float>>) const;
template Status SweepCell::RenderProfile<double>(std::size_t, Span<ProfilePoint<double>>) const;

}  // namespace planecal::sim
