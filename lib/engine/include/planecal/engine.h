/// \file
/// The calibration engine: captures, the closed form (method.md, after the
/// seed paper), and the Levenberg-Marquardt refinement from per-capture
/// moments with the stations eliminated by a Schur complement.
#pragma once

#include <cstddef>
#include <cstdint>

#include "planecal/config.h"
#include "planecal/internal/engine_workspace.h"
#include "planecal/geometry.h"
#include "planecal/line_fit.h"
#include "planecal/status.h"

namespace planecal {

/// One capture: one flange pose at one station, and the moments of its
/// inlier points, stored compactly (60 bytes in float, 112 in double, where
/// the pose matrix and the line alone took 84 and 168): the pose's rotation
/// as a unit quaternion, the moments in the frame of their own
/// total-least-squares line, where the scatter is diagonal and the line is
/// the frame (so it is not stored twice). The accessors rebuild the rest.
template <typename S>
class Capture {
 public:
  Capture() = default;
  /// From a pose and the inliers' moments. kBadInput for a non-finite pose
  /// or a matrix that is no rotation (its quaternion does not give it back
  /// to 1e-3 in every entry: scaled, sheared, a reflection), the statuses of
  /// FitLine for the moments, kCapacityExceeded for more than 2^32 - 1
  /// points.
  static Result<Capture> Make(const Transform<S>& base_T_flange, const Moments<S>& moments, std::uint8_t station);

  Mat3<S> rotation() const { return Quat<S>(q_[0], q_[1], q_[2], q_[3]).toRotationMatrix(); }  ///< flange in base
  Vec3<S> translation() const { return Vec3<S>(t_[0], t_[1], t_[2]); }  ///< flange origin in base, mm
  /// The robot's flange pose of the capture.
  Transform<S> base_T_flange() const {
    Transform<S> t;
    t.rotation = rotation();
    t.translation = translation();
    return t;
  }
  std::size_t count() const { return count_; }                       ///< inlier points
  Vec2<S> mean() const { return Vec2<S>(mean_[0], mean_[1]); }        ///< their mean (x, z), mm
  Vec2<S> axis() const { return Vec2<S>(axis_[0], axis_[1]); }        ///< the line's unit direction
  S scatter_along() const { return along_; }    ///< the inliers' scatter along the line, mm^2
  S scatter_across() const { return across_; }  ///< and across it (the residual scatter), mm^2
  /// The moments of the inliers, sensor frame (x, z), in the line's frame.
  Moments<S> moments() const {
    Mat2<S> scatter = Mat2<S>::Zero();
    scatter(0, 0) = along_;
    scatter(1, 1) = across_;
    return Moments<S>::FromParts(count_, mean(), axis(), scatter);
  }
  /// Their total-least-squares line (normal.z > 0).
  Line<S> line() const {
    Line<S> l;
    l.normal = Vec2<S>(-axis_[1], axis_[0]);
    l.offset = -(l.normal.x() * mean_[0] + l.normal.y() * mean_[1]);
    return l;
  }
  std::uint8_t station() const { return station_; }  ///< index into the engine's station table

 private:
  // No initialisers: the engine's array of captures needs no start-up code
  // (it is written before it is read; Make sets every member).
  S q_[4];  // w, x, y, z
  S t_[3];
  S mean_[2];
  S axis_[2];
  S along_;   // scatter along the line
  S across_;  // and across it: the residual scatter
  std::uint32_t count_;
  std::uint8_t station_;
};

/// How the refinement treats the robot's pose error (method.md, "Robot pose
/// noise"): ignore it (weight points; the exact point-level optimum), estimate
/// its level from the data, or take it from the configuration.
enum class PoseNoise : std::uint8_t { kIgnore, kEstimate, kGiven };

/// Tolerances and choices of the engine; the defaults suit the contract.
template <typename S>
struct EngineConfig {
  /// Captures at one station whose flange rotations differ by less than this
  /// form one orientation group (rad; 0.05 degrees).
  S group_rotation_tolerance = S(8.7266e-4);
  std::size_t max_iterations = 50;  ///< cap on refinement (LM) iterations
  /// Robust loss on whole captures: a capture whose cost exceeds this many
  /// times the median capture cost is down-weighted (Cauchy).
  S capture_outlier_scale = S(9);
  PoseNoise pose_noise = PoseNoise::kEstimate;  ///< how pose error is weighted
  /// kGiven: one-sigma pose error per axis, translation (mm).
  S pose_sigma_translation = S(0);
  S pose_sigma_rotation = S(0);  ///< kGiven: one-sigma pose error per axis, rotation (rad)
};

/// Which initialiser produced Calibration::closed_form.
enum class InitMethod : std::uint8_t {
  kSeedClosedForm,  ///< the seed paper's closed form (orientation groups with translations)
  kLineDirections,  ///< the lifted linear solve on line directions (no translation groups needed)
};

/// The result of a calibration: the hand-eye transform, its uncertainty, the
/// plates, and what the solve did.
template <typename S>
struct Calibration {
  Transform<S> flange_T_sensor;       ///< refined
  Transform<S> closed_form;           ///< before refinement
  InitMethod method = InitMethod::kSeedClosedForm;  ///< which initialiser gave closed_form
  Vec3<S> rotation_sigma = Vec3<S>::Zero();     ///< rad, small rotation about the flange axes
  Vec3<S> translation_sigma = Vec3<S>::Zero();  ///< mm
  Plane<S> planes[kMaxStations];                ///< each station's plate, base frame
  std::uint32_t station_ids[kMaxStations] = {};  ///< the caller's id of each station
  std::size_t station_count = 0;                 ///< valid entries of planes and station_ids
  std::size_t captures = 0;                      ///< captures used
  std::size_t iterations = 0;                    ///< refinement iterations taken
  S residual_rms = S(0);                ///< RMS point-to-plane distance along the sensor z, mm
  S weakest_direction_eigenvalue = S(0);  ///< of the reduced 6x6 normal matrix
  S point_sigma = S(0);                   ///< pooled line-fit noise along z, mm (pose-weighted modes)
  S pose_sigma_translation = S(0);        ///< robot pose noise per axis used, mm (estimated or given)
  S pose_sigma_rotation = S(0);           ///< rad
};

/// The calibration engine: a fixed-capacity store of captures and the
/// closed form, initialiser and refinement over them. No heap; one object
/// holds everything (its size is set by PLANECAL_MAX_CAPTURES and
/// PLANECAL_MAX_STATIONS). Not safe for concurrent use.
template <typename S>
class Engine {
 public:
  /// An empty engine with the given configuration.
  explicit Engine(const EngineConfig<S>& config = EngineConfig<S>()) : config_(config) {}

  /// Adds a capture: the pose and the moments of the fit's inliers (their
  /// own line is the capture's line; fit.line is not read). Returns
  /// kBadInput for a pose that is not a finite rotation and translation or
  /// moments without a line (FitLine fails), kCapacityExceeded when
  /// kMaxCaptures captures or kMaxStations stations are already held or the
  /// fit has more than 2^32 - 1 inliers.
  Status AddCapture(std::uint32_t station_id, const Transform<S>& base_T_flange, const LineFit<S>& fit);

  /// The closed form alone. Returns kTooFewProfiles for fewer than six
  /// captures; kDegenerateTranslations when a station has no orientation
  /// group with three non-coplanar translations; kDegenerateOrientations when
  /// the plate normals seen from the flange span fewer than three directions;
  /// kDegenerateRotations when the captures do not fix the translation.
  Status ClosedForm(Calibration<S>* out) const;

  /// The initialiser for captures without translation groups: every plate
  /// normal is orthogonal to every line it shows. The rotation is fitted to
  /// the lines' directions alone (plates eliminated) from bounded starts:
  /// the lifted linear solution where one station has 17 distinct
  /// orientations, and the 24 axis-aligned mounts; then the translation and
  /// offsets as in the closed form. Returns kTooFewProfiles for fewer than
  /// six captures; kDegenerateOrientations when the directions do not fix
  /// the rotation (or no start fits them); kDegenerateRotations when the
  /// captures do not fix the translation.
  Status LineDirections(Calibration<S>* out) const;

  /// ClosedForm where the data have its structure; when it fails for want of
  /// translation groups (kDegenerateTranslations, kDegenerateOrientations),
  /// LineDirections. Returns ClosedForm's status when both fail.
  Status Initialise(Calibration<S>* out) const;

  /// Initialise, then refinement and uncertainty. The statuses of
  /// Initialise, and kNotConverged when the refinement diverged.
  Status Solve(Calibration<S>* out) const;

  /// Refines *cal in place from its flange_T_sensor and planes (as left by
  /// ClosedForm) and fills in the uncertainty. Returns kNotConverged when the
  /// result is not finite.
  Status Refine(Calibration<S>* cal) const;

  std::size_t capture_count() const { return count_; }          ///< captures held
  std::size_t station_count() const { return station_count_; }  ///< stations seen
  /// The caller's id of station index s (< station_count()).
  std::uint32_t station_id(std::size_t s) const { return station_ids_[s]; }
  /// Capture i (< capture_count()).
  const Capture<S>& capture(std::size_t i) const { return captures_[i]; }
  /// Forgets every capture and station.
  void Reset() {
    count_ = 0;
    station_count_ = 0;
  }

 private:
  /// Step 3 of the closed form: t and the plate offsets from the rotation
  /// and the plate normals; fills *out. kDegenerateRotations when the
  /// captures do not fix t.
  Status TranslationStep(const Mat3<S>& rot, const Vec3<S>* normals, detail::TranslationWork<S>* work,
                         Calibration<S>* out) const;

  EngineConfig<S> config_;
  Capture<S> captures_[kMaxCaptures];
  // Scratch of ClosedForm, LineDirections and Refine (not on the stack).
  mutable detail::EngineWorkspace<S> ws_;
  std::uint32_t station_ids_[kMaxStations] = {};
  std::size_t count_ = 0;
  std::size_t station_count_ = 0;
};

}  // namespace planecal
