// A simulated calibration cell: the true hand-eye transform, the plate
// placements, and the flange poses of a capture protocol. Fixed memory.
#pragma once

#include <cstddef>
#include <cstdint>

#include "planecal/config.h"
#include "planecal/engine.h"
#include "planecal/geometry.h"
#include "planecal/line_fit.h"
#include "planecal/span.h"
#include "planecal_sim/random.h"

namespace planecal::sim {

struct SceneCapture {
  std::uint32_t station = 0;
  Transform<double> base_T_flange;  // true pose
};

struct Scene {
  Transform<double> flange_T_sensor;  // the truth
  Plane<double> planes[kMaxStations];
  std::size_t station_count = 0;
  SceneCapture captures[kMaxCaptures];
  std::size_t capture_count = 0;
};

struct SensorNoise {
  std::size_t points = 800;   // per profile
  double x_min = -25.0;       // field of view, mm
  double x_max = 25.0;
  double sigma_z = 0.02;      // mm
  double sigma_x = 0.005;     // mm
  // The robot's pose error, one draw per capture and axis (the reported pose
  // is the truth perturbed in the base frame); 0: poses are exact.
  double pose_sigma_mm = 0.0;
  double pose_sigma_rad = 0.0;
  // The robot's error in joint space instead (not the engine's noise model:
  // correlated, pose-dependent Cartesian errors): the reported pose is the
  // forward kinematics of SimArmDh() at the truth's joint angles, each
  // perturbed by this one-sigma (rad) once a capture. 0: none.
  double joint_sigma_rad = 0.0;
  // Outliers: the last background_fraction of the field of view sees a
  // surface background_offset_mm behind the plate, and spike_fraction of
  // the points are wild (0.5-8 mm off the line, either side).
  double background_fraction = 0.0;
  double background_offset_mm = 20.0;
  double spike_fraction = 0.0;
};

// The seed paper's hand-eye result (section 4, r22 sign corrected, made
// orthonormal) with t = (34.913, 0.147, 199.985) mm.
Transform<double> SeedHandEye();

// Building blocks of the scenes: a plate normal within max_tilt_rad of
// +z (random axis); the sensor kStandoffMm from point `at` of a plate with
// this normal, its view tilted by tilt_rad about a random axis and its line
// turned at random (base_T_sensor); a random unit vector in the plate; a
// random unit vector (uniform on the sphere).
inline constexpr double kStandoffMm = 150.0;
Vec3<double> RandomPlateNormal(Rng& rng, double max_tilt_rad);
Transform<double> RandomViewingSensor(Rng& rng, const Vec3<double>& at, const Vec3<double>& normal, double tilt_rad);
Vec3<double> RandomInPlane(Rng& rng, const Vec3<double>& normal);
Vec3<double> RandomDirection(Rng& rng);

// The seed's protocol: `stations` plate placements, each a base pose, five
// non-coplanar translations and five rotations of 10-25 degrees about the
// viewed point. Returns kCapacityExceeded when it does not fit.
Status MakeSeedProtocolScene(Rng& rng, std::size_t stations, Scene* scene);

// One fixed plate and robot-only motion: `orientations` wrist orientations,
// each with a base pose and four non-coplanar translations.
Status MakeFixedPlateScene(Rng& rng, std::size_t orientations, Scene* scene);

// The seed protocol with its five wrist turns a station replaced by turns
// of 10-25 degrees about the sensor's viewing axis (through the point it
// sees), each tilted by a wobble of wobble_rad about a random axis: with no
// wobble the translation along the viewing axis is undetermined; a small
// wobble determines it weakly.
Status MakeViewAxisTurnScene(Rng& rng, std::size_t stations, double wobble_rad, Scene* scene);

// `stations` plates (default one), each seen from `poses` wrist
// orientations, every one different and at its own translation: no
// orientation group, so the seed's closed form cannot start and
// LineDirections must.
Status MakeRichOrientationScene(Rng& rng, std::size_t poses, Scene* scene, std::size_t stations = 1);

// The robot's reported pose: pose perturbed in the base frame by one draw
// per axis, translation (sigma_mm) first, then rotation (sigma_rad). Draws
// six numbers whatever the sigmas.
void PerturbPose(Rng& rng, double sigma_mm, double sigma_rad, Transform<double>* pose);

// One noisy profile of a capture seen from its true pose. Returns kBadInput
// when the laser line misses the plate or lies along the range axis.
template <typename S>
Status SimulateProfile(const Scene& scene, const SceneCapture& capture, const SensorNoise& noise, Rng& rng,
                       Span<ProfilePoint<S>> out);

// Runs every capture of the scene through the line fitter into the engine
// (after engine->Reset()): `profiles` noisy profiles a capture, each
// buffer.size() points, poses as the truth. A profile the fitter refuses is
// left out of its capture. Returns the first failing status of the
// simulation or the engine, or the fitter's last status for a capture where
// no profile gave a line.
template <typename S>
Status FeedScene(const Scene& scene, const SensorNoise& noise, std::size_t profiles, Rng& rng,
                 Span<ProfilePoint<S>> buffer, Engine<S>* engine);

}  // namespace planecal::sim
