// Capture protocols with known truth for the engine tests and the demo.
#include "planecal_sim/scene.h"

#include "planecal_sim/cell.h"

#include <cmath>

namespace planecal::sim {
namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;

// Three draws in a fixed order (function arguments are evaluated in an
// unspecified order, which differs between compilers and targets).
Vec3<double> Draw3(Rng& rng, double lo, double hi) {
  Vec3<double> v;
  for (int i = 0; i < 3; ++i) v(i) = rng.Uniform(lo, hi);
  return v;
}

Vec3<double> RandomUnit(Rng& rng) {
  Vec3<double> v;
  for (int i = 0; i < 3; ++i) v(i) = rng.Gaussian();
  return v.normalized();
}

// A unit vector orthogonal to n, in a random direction.
Vec3<double> RandomOrthogonal(Rng& rng, const Vec3<double>& n) {
  Vec3<double> v = RandomUnit(rng);
  v -= n * n.dot(v);
  return v.normalized();
}

// A sensor pose that views point c on a plate with normal n from the
// standoff, its optical (z) axis tilted from -n by `tilt`.
Transform<double> ViewingSensor(Rng& rng, const Vec3<double>& c, const Vec3<double>& n, double tilt) {
  const Vec3<double> axis = RandomOrthogonal(rng, n);
  const Vec3<double> z = -(ExpSO3<double>(tilt * axis) * n);
  Vec3<double> x = RandomOrthogonal(rng, z);
  Transform<double> base_T_sensor;
  base_T_sensor.rotation.col(0) = x;
  base_T_sensor.rotation.col(1) = z.cross(x);
  base_T_sensor.rotation.col(2) = z;
  base_T_sensor.translation = c - kStandoffMm * z;
  return base_T_sensor;
}

Status AddCapture(Scene* scene, std::uint32_t station, const Transform<double>& base_T_sensor) {
  if (scene->capture_count == kMaxCaptures) return Status::kCapacityExceeded;
  SceneCapture& c = scene->captures[scene->capture_count++];
  c.station = station;
  c.base_T_flange = base_T_sensor * scene->flange_T_sensor.Inverse();
  return Status::kOk;
}

// Five translations that span 3-D, about 10 mm each, in random order of sign.
void Translations(Rng& rng, Vec3<double> out[5]) {
  const Vec3<double> base[5] = {{10, 0, 0}, {0, 10, 0}, {0, 0, 8}, {7, -7, 3}, {-6, 5, -5}};
  for (int i = 0; i < 5; ++i) {
    out[i] = base[i] + Draw3(rng, -2, 2);
  }
}

Vec3<double> PlateNormal(Rng& rng, double max_tilt) {
  const Vec3<double> up(0, 0, 1);
  const Vec3<double> axis = RandomOrthogonal(rng, up);
  return ExpSO3<double>(rng.Uniform(0.0, max_tilt) * axis) * up;
}

}  // namespace

Vec3<double> RandomPlateNormal(Rng& rng, double max_tilt_rad) { return PlateNormal(rng, max_tilt_rad); }

Transform<double> RandomViewingSensor(Rng& rng, const Vec3<double>& at, const Vec3<double>& normal, double tilt_rad) {
  return ViewingSensor(rng, at, normal, tilt_rad);
}

Vec3<double> RandomInPlane(Rng& rng, const Vec3<double>& normal) { return RandomOrthogonal(rng, normal); }

Vec3<double> RandomDirection(Rng& rng) { return RandomUnit(rng); }

Transform<double> SeedHandEye() {
  Mat3<double> printed;
  printed << 0.0916, -0.1551, -0.9836, -0.9633, -0.2642, -0.0481, -0.2524, 0.9519, -0.1736;
  Transform<double> t;
  t.rotation = NearestRotation(printed);
  t.translation = Vec3<double>(34.913, 0.147, 199.985);
  return t;
}

Status MakeSeedProtocolScene(Rng& rng, std::size_t stations, Scene* scene) {
  if (stations > kMaxStations || stations * 11 > kMaxCaptures) return Status::kCapacityExceeded;
  scene->flange_T_sensor = SeedHandEye();
  scene->station_count = stations;
  scene->capture_count = 0;
  for (std::size_t s = 0; s < stations; ++s) {
    const Vec3<double> n = PlateNormal(rng, 35 * kDeg);
    const Vec3<double> c = Vec3<double>(600, 0, 0) + Draw3(rng, -1, 1).cwiseProduct(Vec3<double>(100, 200, 50));
    scene->planes[s].normal = n;
    scene->planes[s].offset = -n.dot(c);
    const Transform<double> base = ViewingSensor(rng, c, n, rng.Uniform(5, 20) * kDeg);
    const std::uint32_t id = static_cast<std::uint32_t>(s);
    Status st = AddCapture(scene, id, base);
    Vec3<double> moves[5];
    Translations(rng, moves);
    for (const Vec3<double>& m : moves) {
      Transform<double> moved = base;
      moved.translation += m;
      if (st == Status::kOk) st = AddCapture(scene, id, moved);
    }
    for (int k = 0; k < 5; ++k) {
      // Turn the sensor about the viewed point, 10-25 degrees.
      Transform<double> turn;
      const double angle = rng.Uniform(10, 25) * kDeg;
      turn.rotation = ExpSO3<double>(angle * RandomUnit(rng));
      turn.translation = c - turn.rotation * c;
      if (st == Status::kOk) st = AddCapture(scene, id, turn * base);
    }
    if (st != Status::kOk) return st;
  }
  return Status::kOk;
}

Status MakeViewAxisTurnScene(Rng& rng, std::size_t stations, double wobble_rad, Scene* scene) {
  const Status made = MakeSeedProtocolScene(rng, stations, scene);
  if (made != Status::kOk) return made;
  // Each station's captures 6-10 are its turns (after the base pose and
  // five translations): replace them by turns about the sensor's viewing
  // axis through the viewed point, each with a wobble about a random axis.
  for (std::size_t s = 0; s < stations; ++s) {
    const Transform<double> base = scene->captures[s * 11].base_T_flange;
    const Transform<double> base_T_sensor = base * scene->flange_T_sensor;
    const Vec3<double> view = base_T_sensor.rotation.col(2);
    const Plane<double>& plane = scene->planes[s];
    // Where the viewing axis meets the plate.
    const double along = -(plane.normal.dot(base_T_sensor.translation) + plane.offset) / plane.normal.dot(view);
    const Vec3<double> c = base_T_sensor.translation + along * view;
    for (int k = 0; k < 5; ++k) {
      Transform<double> turn;
      const double angle = rng.Uniform(10, 25) * kDeg * (rng.Uniform() < 0.5 ? -1.0 : 1.0);
      turn.rotation = ExpSO3<double>(wobble_rad * RandomUnit(rng)) * ExpSO3<double>(angle * view);
      turn.translation = c - turn.rotation * c;
      scene->captures[s * 11 + 6 + static_cast<std::size_t>(k)].base_T_flange = turn * base;
    }
  }
  return Status::kOk;
}

Status MakeFixedPlateScene(Rng& rng, std::size_t orientations, Scene* scene) {
  if (orientations * 5 > kMaxCaptures) return Status::kCapacityExceeded;
  scene->flange_T_sensor = SeedHandEye();
  scene->station_count = 1;
  scene->capture_count = 0;
  const Vec3<double> n = PlateNormal(rng, 10 * kDeg);
  const Vec3<double> c(650, 0, 0);
  scene->planes[0].normal = n;
  scene->planes[0].offset = -n.dot(c);
  for (std::size_t o = 0; o < orientations; ++o) {
    // Wrist orientations tilted 10-30 degrees from the plate normal.
    const Transform<double> base = ViewingSensor(rng, c, n, rng.Uniform(10, 30) * kDeg);
    Status st = AddCapture(scene, 0, base);
    Vec3<double> moves[5];
    Translations(rng, moves);
    for (int k = 0; k < 4; ++k) {
      Transform<double> moved = base;
      moved.translation += moves[k];
      if (st == Status::kOk) st = AddCapture(scene, 0, moved);
    }
    if (st != Status::kOk) return st;
  }
  return Status::kOk;
}

Status MakeRichOrientationScene(Rng& rng, std::size_t poses, Scene* scene, std::size_t stations) {
  if (stations == 0 || stations > kMaxStations || poses * stations > kMaxCaptures) return Status::kCapacityExceeded;
  scene->flange_T_sensor = SeedHandEye();
  scene->station_count = stations;
  scene->capture_count = 0;
  for (std::size_t s = 0; s < stations; ++s) {
    const Vec3<double> n = PlateNormal(rng, stations == 1 ? 10 * kDeg : 35 * kDeg);
    const Vec3<double> c =
        stations == 1 ? Vec3<double>(650, 0, 0)
                      : Vec3<double>(600, 0, 0) + Draw3(rng, -1, 1).cwiseProduct(Vec3<double>(100, 200, 50));
    scene->planes[s].normal = n;
    scene->planes[s].offset = -n.dot(c);
    for (std::size_t k = 0; k < poses; ++k) {
      // Every pose its own wrist orientation, 5-35 degrees from the normal,
      // and its own point on the plate: no two captures share a rotation.
      const Vec3<double> shift = Draw3(rng, -30, 30);
      const Vec3<double> at = c + shift - n * n.dot(shift);
      Transform<double> view = ViewingSensor(rng, at, n, rng.Uniform(5, 35) * kDeg);
      view.translation += n * rng.Uniform(-20, 20);
      const Status st = AddCapture(scene, static_cast<std::uint32_t>(s), view);
      if (st != Status::kOk) return st;
    }
  }
  return Status::kOk;
}

void PerturbPose(Rng& rng, double sigma_mm, double sigma_rad, Transform<double>* pose) {
  Vec3<double> dt, dr;
  for (int i = 0; i < 3; ++i) dt(i) = sigma_mm * rng.Gaussian();
  for (int i = 0; i < 3; ++i) dr(i) = sigma_rad * rng.Gaussian();
  pose->translation += dt;
  pose->rotation = ExpSO3<double>(dr) * pose->rotation;
}

template <typename S>
Status SimulateProfile(const Scene& scene, const SceneCapture& capture, const SensorNoise& noise, Rng& rng,
                       Span<ProfilePoint<S>> out) {
  const Transform<double> base_T_sensor = capture.base_T_flange * scene.flange_T_sensor;
  const Plane<double>& plane = scene.planes[capture.station];
  const double a0 = plane.normal.dot(base_T_sensor.rotation.col(0));
  const double a1 = plane.normal.dot(base_T_sensor.rotation.col(2));
  const double a2 = plane.normal.dot(base_T_sensor.translation) + plane.offset;
  if (std::abs(a1) < 0.1) return Status::kBadInput;
  const std::size_t n = out.size();
  const double step = n > 1 ? (noise.x_max - noise.x_min) / static_cast<double>(n - 1) : 0.0;
  const double edge = noise.x_max - noise.background_fraction * (noise.x_max - noise.x_min);
  for (std::size_t i = 0; i < n; ++i) {
    const double x = noise.x_min + step * static_cast<double>(i);
    const double z = -(a0 * x + a2) / a1;
    if (!(z > 20.0 && z < 400.0)) return Status::kBadInput;  // outside any measuring range
    out[i].x = static_cast<S>(x + noise.sigma_x * rng.Gaussian());
    double z_seen = z + noise.sigma_z * rng.Gaussian();
    if (x > edge) z_seen += noise.background_offset_mm;
    if (noise.spike_fraction > 0.0 && rng.Uniform() < noise.spike_fraction) {
      // One draw per statement: host and target must see the same profile.
      const double sign = rng.Uniform() < 0.5 ? -1.0 : 1.0;
      z_seen += sign * rng.Uniform(0.5, 8.0);
    }
    out[i].z = static_cast<S>(z_seen);
  }
  return Status::kOk;
}

template <typename S>
Status FeedScene(const Scene& scene, const SensorNoise& noise, std::size_t profiles, Rng& rng,
                 Span<ProfilePoint<S>> buffer, Engine<S>* engine) {
  engine->Reset();
  for (std::size_t j = 0; j < scene.capture_count; ++j) {
    CaptureLine<S> line;
    Status fit = Status::kOk;
    for (std::size_t p = 0; p < profiles; ++p) {
      const Status sim = SimulateProfile<S>(scene, scene.captures[j], noise, rng, buffer);
      if (sim != Status::kOk) return sim;
      // A profile the fit refuses (a rare false kAmbiguous on clean data)
      // is left out, as a session leaves it out.
      const Status added = line.AddProfile(buffer);
      if (added != Status::kOk) fit = added;
    }
    if (!line.has_line()) return fit;
    Transform<double> reported = scene.captures[j].base_T_flange;
    if (noise.joint_sigma_rad > 0.0) {
      double q[6] = {};
      const Status reached = SimArmInverse(reported, q);
      if (reached != Status::kOk) return reached;
      for (int i = 0; i < 6; ++i) q[i] += noise.joint_sigma_rad * rng.Gaussian();
      const Result<Transform<double>> moved = ForwardKinematics<double>(SimArmDh(), Span<const double>(q, 6));
      if (!moved.ok()) return moved.status();
      reported = moved.value();
    }
    if (noise.pose_sigma_mm > 0.0 || noise.pose_sigma_rad > 0.0) {
      PerturbPose(rng, noise.pose_sigma_mm, noise.pose_sigma_rad, &reported);
    }
    Transform<S> pose;
    pose.rotation = reported.rotation.cast<S>();
    pose.translation = reported.translation.cast<S>();
    const Status add = engine->AddCapture(scene.captures[j].station, pose, line.fit());
    if (add != Status::kOk) return add;
  }
  return Status::kOk;
}

template Status FeedScene<float>(const Scene&, const SensorNoise&, std::size_t, Rng&, Span<ProfilePoint<float>>,
                                 Engine<float>*);
template Status FeedScene<double>(const Scene&, const SensorNoise&, std::size_t, Rng&, Span<ProfilePoint<double>>,
                                  Engine<double>*);
template Status SimulateProfile<float>(const Scene&, const SceneCapture&, const SensorNoise&, Rng&,
                                       Span<ProfilePoint<float>>);
template Status SimulateProfile<double>(const Scene&, const SceneCapture&, const SensorNoise&, Rng&,
                                        Span<ProfilePoint<double>>);

}  // namespace planecal::sim
