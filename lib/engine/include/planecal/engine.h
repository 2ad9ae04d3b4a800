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

/// The centred scatter of moments in the sensor (x, z) frame, turned from
/// their line-aligned frame in double: in float the small residual across
/// the line would not survive the turn (Moments::Scatter does it in S).
template <typename S>
Mat2<double> SensorScatter(const Moments<S>& m) {
  const Vec2<double> a = m.axis().template cast<double>();
  Mat2<double> r;
  r << a.x(), -a.y(), a.y(), a.x();
  return r * m.frame_scatter().template cast<double>() * r.transpose();
}

/// Count, mean and centred scatter of the points of a sweep in (x, z, t):
/// x, z in the sensor frame (mm), t the profile's time (s, from any origin
/// the caller keeps for the whole sweep). Always double, whatever the
/// engine's scalar: the motion spreads z over millimetres while the noise
/// is micrometres, and the engine takes the small residual from the
/// difference (it runs once a profile, not once a point).
struct SweepMoments {
  std::size_t count = 0;  ///< points
  Vec3<double> mean = Vec3<double>::Zero();     ///< x, z (mm), t (s)
  Mat3<double> scatter = Mat3<double>::Zero();  ///< sum of (p - mean)(p - mean)^T
  /// Optional (zero: none): the flange's speed at each profile relative to
  /// the sweep's, e = speed / |velocity| - 1, as the sum over the points of
  /// (p - mean)(e - mean e). A profile stamped t was taken at t + tau, a
  /// distance (1 + e) |velocity| tau along: with these moments the solve
  /// takes each profile's time as t + tau e (method.md, "Sweeps").
  Vec3<double> cross_e = Vec3<double>::Zero();
  double scatter_ee = 0.0;  ///< optional (0: none): the sum over the points of (e - mean e)^2
  /// Optional (with cross_e): the mean over the points of the speed's rate
  /// of change at their profile, a = de/dt (1/s). Over tau a profile's
  /// flange covers (1 + e + a tau / 2) |velocity| tau; the centred moments
  /// carry e's part, this the mean of a's, which moves the sweep's line by
  /// (n . velocity) tau^2 mean_a / 2 (method.md, "Sweeps").
  double mean_a = 0.0;
  /// Optional (zero: none): a unit direction across the velocity (base
  /// frame) and the flange's sideways velocity along it at each profile,
  /// l = sideways . u (mm/s, u its velocity), as the sum over the points of
  /// (p - mean)(l - mean l). A profile taken tau after its stamp is l tau
  /// off the sweep's line along it (a bowed path): with these moments the
  /// solve takes that into account (method.md, "Sweeps").
  Vec3<double> sideways = Vec3<double>::Zero();
  Vec3<double> cross_sideways = Vec3<double>::Zero();  ///< the moments of l with x, z and t (with sideways)
  /// Adds one profile's inliers: their 2-D moments, all taken at time t_s.
  template <typename S>
  void AddProfile(const Moments<S>& profile, double t_s) {
    const std::size_t n = profile.count();
    if (n == 0) return;
    const Mat2<double> s2 = SensorScatter(profile);
    const Vec3<double> m(static_cast<double>(profile.mean().x()), static_cast<double>(profile.mean().y()), t_s);
    const double na = static_cast<double>(count);
    const double nb = static_cast<double>(n);
    const double total = na + nb;
    const Vec3<double> d = m - mean;
    scatter.block<2, 2>(0, 0) += s2;
    scatter += (na * nb / total) * d * d.transpose();
    mean += (nb / total) * d;
    count += n;
  }
};

/// What a sweep capture adds to its Capture (Engine::AddSweep): the
/// flange's constant velocity, how its points spread in time and with the
/// flange's speed and sideways velocity. 60 bytes in float (104 in
/// double): with its capture, within the RAM of two still captures.
template <typename S>
struct SweepPart {
  S velocity[3];  ///< of the flange origin in the base frame, mm/s
  S scatter_tt;   ///< sum over the points of (t - mean t)^2, s^2
  S slope[2];     ///< scatter of (x, z) with t over scatter_tt: (x, z) drift, mm/s
  S cross_e[3];   ///< the speed deviation's cross moments with x, z and t (SweepMoments::cross_e)
  S scatter_ee;   ///< and its own (SweepMoments::scatter_ee); 0: no speed moments
  float mean_a;   ///< SweepMoments::mean_a (1/s; 0: none)
  /// SweepMoments::sideways as its coordinates in detail::TangentBasis of
  /// the velocity's direction (the cosine and sine of its angle about it),
  /// in units of 1 / 32767; (0, 0): none. These and the fields around them
  /// are small and in float (or 16 bits) for either scalar (corrections of
  /// micrometres): with its capture, a sweep stays within the RAM of two
  /// still captures in float and in double.
  std::int16_t sideways[2];
  float cross_sideways[2];  ///< SweepMoments::cross_sideways' x and t entries (z's is not needed)
  /// The time offset (s) at which t + tau_at e is the time that scatter_tt,
  /// slope, cross_e's t entry and the capture's moments are of.
  S tau_at;
};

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
  /// From a pose and the inliers' moments.
  /// @returns
  /// - the capture.
  /// - kBadInput: a non-finite pose or a matrix that is no rotation (its
  ///   quaternion does not give it back to 1e-3 in every entry: scaled,
  ///   sheared, a reflection).
  /// - kTooFewPoints, kBadInput: as FitLine, for the moments.
  /// - kCapacityExceeded: more than 2^32 - 1 points.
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
  /// A sweep's capture (Engine::AddSweep): the pose is the flange's at the
  /// points' mean time, the moments those of the line at any one instant.
  bool is_sweep() const { return kSweepsCompiled && sweep_ != kNoSweep; }
  std::uint16_t sweep() const { return sweep_; }  ///< index into the engine's sweeps (is_sweep())

  static constexpr std::uint16_t kNoSweep = 0xFFFF;  ///< sweep() of a still capture

 private:
  template <typename>
  friend class Engine;  // renumbers stations while it leaves some out of a solve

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
  std::uint16_t sweep_;  // in the padding after station_: a capture stays 60 bytes in float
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
  std::size_t max_iterations = 50;  ///< cap on refinement (LM) iterations; reaching it is kNotConverged
  /// The refinement has converged when its last step moved the estimate by
  /// less than this many of its own standard deviations (the step's
  /// Mahalanobis length under the reduced information matrix) with the
  /// noise levels and capture weights settled.
  S step_tolerance_sigma = S(1e-3);
  /// Tolerances on the reported one-sigma: a solve whose largest rotation or
  /// translation sigma (its weakest direction) exceeds them is
  /// kWeakGeometry. 0 turns a test off. Defaults: 0.1 degrees, 0.5 mm.
  S max_rotation_sigma = S(1.7453293e-3);
  S max_translation_sigma = S(0.5);  ///< mm; see max_rotation_sigma
  /// With sweeps: a solve whose time-offset sigma exceeds this is
  /// kWeakGeometry (Calibration::time_offset_weak). s; 0 turns it off.
  /// Default 100 microseconds (10 um of path at 100 mm/s).
  S max_time_offset_sigma = S(1e-4);
  /// With sweeps: the time offset the refinement starts from (s).
  S initial_time_offset = S(0);
  /// Goodness of fit: a solve whose captures' residuals exceed the noise
  /// their line fits measured (with the estimated pose noise, itself held to
  /// max_pose_sigma_*) by more than a chi-square upper tail of probability
  /// about 1e-6 is kInconsistentData. This many standard deviations of the
  /// chi-square above its degrees of freedom; 0 turns the test off.
  S consistency_sigmas = S(5);
  /// The largest robot pose noise the estimate may explain residuals with
  /// (per axis): beyond it the data are inconsistent, not noisy.
  S max_pose_sigma_translation = S(1);      ///< mm
  S max_pose_sigma_rotation = S(1.7453293e-3);  ///< rad (0.1 degrees)
  /// A station with fewer captures than this cannot fix its plate: it is
  /// left out of the solve and reported (Calibration::unused_station_ids).
  std::size_t min_station_captures = 3;
  /// Fewest redundant equations (two a capture, less the 6 + 3 x stations
  /// unknowns) a solve accepts: with fewer, a wrong solution can fit the
  /// data as well as the right one and nothing can tell them apart
  /// (measured: 3 random poses on each of 3 plates, 3 redundant equations,
  /// ok results up to 1,500 sigma off), so the solve is kTooFewProfiles.
  std::size_t min_redundancy = 6;
  /// Robust loss on whole captures: a capture whose cost exceeds this many
  /// times the median capture cost is down-weighted (quadratic core, Cauchy
  /// tail: its weight is the scale over its cost).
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
  std::size_t captures = 0;                      ///< captures used (set by Solve, also when it refuses)
  /// Redundant equations of the solve: 2 x captures - 6 - 3 x stations
  /// (used ones); set by Solve, also when it refuses for too few.
  long redundancy = 0;
  std::size_t iterations = 0;                    ///< refinement iterations taken
  bool converged = false;                        ///< the refinement met its stopping rule
  /// The least determined direction of the rotation (a unit small-rotation
  /// axis in the flange frame) and its one-sigma (rad); likewise of the
  /// translation (mm). Filled by Refine, also when Solve refuses the result
  /// as kWeakGeometry.
  Vec3<S> weakest_rotation_axis = Vec3<S>(S(1), S(0), S(0));
  S weakest_rotation_sigma = S(0);  ///< rad, along weakest_rotation_axis
  Vec3<S> weakest_translation_axis = Vec3<S>(S(1), S(0), S(0));  ///< flange frame
  S weakest_translation_sigma = S(0);                   ///< mm
  /// The 6x6 covariance of [rotation (rad, about the flange axes),
  /// translation (mm)], whose diagonal gives rotation_sigma and
  /// translation_sigma.
  Eigen::Matrix<S, 6, 6> covariance = Eigen::Matrix<S, 6, 6>::Zero();
  /// For the degenerate statuses, the direction the data leave
  /// undetermined: kDegenerateTranslations, the base-frame direction no
  /// translation of an orientation group moved along; kDegenerateOrientations,
  /// the flange-frame direction no plate normal (seen from the flange) has a
  /// component along; kDegenerateRotations, the flange-frame direction of the
  /// hand-eye translation that no wrist rotation reveals.
  Vec3<S> undetermined_axis = Vec3<S>::Zero();
  /// Stations left out because they had fewer than
  /// EngineConfig::min_station_captures captures (caller's ids).
  std::uint32_t unused_station_ids[kMaxStations] = {};
  std::size_t unused_station_count = 0;  ///< valid entries of unused_station_ids
  /// Goodness of fit: the captures' squared residuals over what their noise
  /// explains, per degree of freedom (about 1 when the model holds).
  S consistency = S(0);
  /// For kInconsistentData: the station (caller's id) whose captures misfit
  /// most, and its worst captures (engine indices, up to three; count in
  /// worst_capture_count).
  std::uint32_t worst_station_id = 0;
  std::size_t worst_captures[3] = {};  ///< engine indices of the worst-fitting captures, worst first
  std::size_t worst_capture_count = 0;  ///< valid entries of worst_captures
  S residual_rms = S(0);                ///< RMS point-to-plane distance along the sensor z, mm
  S weakest_direction_eigenvalue = S(0);  ///< of the reduced 6x6 normal matrix
  S point_sigma = S(0);                   ///< pooled line-fit noise along z, mm (pose-weighted modes)
  S pose_sigma_translation = S(0);        ///< robot pose noise per axis used, mm (estimated or given)
  S pose_sigma_rotation = S(0);           ///< rad
  /// Sweeps among the captures used: the solve then estimated the time
  /// offset tau (s) between the profiler's clock and the pose feed's (a
  /// profile stamped t was taken when the feed read t + tau) with its
  /// one-sigma; rotation_sigma, translation_sigma and covariance include
  /// its uncertainty.
  std::size_t sweeps = 0;
  S time_offset = S(0);        ///< s, when sweeps > 0
  S time_offset_sigma = S(0);  ///< s, when sweeps > 0
  /// kWeakGeometry because of time_offset_sigma (EngineConfig::
  /// max_time_offset_sigma): the sweeps do not move towards and away from
  /// the plates in opposite directions enough to tell the offset from the
  /// hand-eye translation.
  bool time_offset_weak = false;
};

/// What the captures held so far will give (Engine::Predict): the hand-eye
/// uncertainty at a given hand-eye, from the captures' own noise and the
/// configured robot pose noise, without a solve. The same units and flange
/// axes as Calibration's. A direction the captures leave undetermined has
/// an infinite sigma on every axis it touches.
template <typename S>
struct Prediction {
  Vec3<S> rotation_sigma = Vec3<S>::Zero();     ///< rad, small rotation about the flange axes
  Vec3<S> translation_sigma = Vec3<S>::Zero();  ///< mm
  /// The least determined direction of the rotation (a unit axis in the
  /// flange frame) and its one-sigma (rad); likewise of the translation
  /// (mm). Infinite sigma along a direction the captures leave undetermined.
  Vec3<S> weakest_rotation_axis = Vec3<S>(S(1), S(0), S(0));
  S weakest_rotation_sigma = S(0);                      ///< rad, along weakest_rotation_axis
  Vec3<S> weakest_translation_axis = Vec3<S>(S(1), S(0), S(0));  ///< flange frame
  S weakest_translation_sigma = S(0);                   ///< mm
  /// Of the six hand-eye directions, how many the captures leave
  /// undetermined (0 when every sigma is finite).
  std::size_t undetermined = 6;
  /// The least determined direction: a unit 6-vector [rotation (rad) x
  /// kPredictionLength, translation (mm)] in the flange frame, so its two
  /// halves compare (a rotation of 1 rad moves a point kPredictionLength mm
  /// away by that many mm).
  Eigen::Matrix<S, 6, 1> weakest_direction = Eigen::Matrix<S, 6, 1>::Zero();
  std::size_t captures = 0;  ///< captures that counted: at a station whose plate they fix
  std::size_t stations = 0;  ///< stations whose plate their captures fix (min_station_captures or more)
};

/// The length (mm) that puts rotation and translation on one scale in
/// Prediction::weakest_direction and in the test for an undetermined
/// direction: a typical lever from the flange to the plate.
inline constexpr double kPredictionLength = 100.0;

/// A capture the engine does not hold (yet), for Engine::Predict: a
/// session's open capture.
template <typename S>
struct ExtraCapture {
  std::uint32_t station_id = 0;  ///< the caller's station id
  Transform<S> base_T_flange;    ///< its flange pose
  Moments<S> moments;            ///< its inliers' moments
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
  /// own line is the capture's line; fit.line is not read). A failed call
  /// changes nothing.
  /// @returns
  /// - kOk: the capture is held.
  /// - kBadInput: a pose that is not a finite rotation and translation, or
  ///   moments without a line (FitLine fails).
  /// - kCapacityExceeded: kMaxCaptures captures or kMaxStations stations
  ///   are already held, or the fit has more than 2^32 - 1 inliers.
  Status AddCapture(std::uint32_t station_id, const Transform<S>& base_T_flange, const LineFit<S>& fit);

  /// Adds a sweep: profiles taken while the flange moved at constant
  /// velocity with a constant orientation, pooled into the moments of
  /// their inliers in (x, z, t) (method.md, "Sweeps"). base_T_flange is the
  /// flange pose the pose feed gives at the points' mean time
  /// (moments.mean t); velocity is the flange origin's, mm/s, base frame.
  /// The sweep is one capture (capture_count() counts it) plus its
  /// SweepPart; a solve with sweeps also estimates the time offset. A
  /// failed call changes nothing.
  /// @returns
  /// - kOk: held.
  /// - kBadInput: a pose or velocity that is not finite, a rotation that is
  ///   none, moments without spread in time, or whose line at one instant
  ///   cannot be fitted.
  /// - kCapacityExceeded: kMaxCaptures captures, kMaxSweeps sweeps or
  ///   kMaxStations stations are held, or more than 2^32 - 1 points; always
  ///   when sweeps are compiled out (PLANECAL_MAX_SWEEPS 0).
  Status AddSweep(std::uint32_t station_id, const Transform<S>& base_T_flange, const Vec3<S>& velocity,
                  const SweepMoments& moments);

  /// The closed form alone.
  /// @returns
  /// - kOk: out holds the closed-form hand-eye and planes.
  /// - kTooFewProfiles: fewer than six captures.
  /// - kDegenerateTranslations: a station has no orientation group with
  ///   three non-coplanar translations.
  /// - kDegenerateOrientations: the plate normals seen from the flange span
  ///   fewer than three directions.
  /// - kDegenerateRotations: the captures do not fix the translation.
  Status ClosedForm(Calibration<S>* out) const;

  /// The initialiser for captures without translation groups: every plate
  /// normal is orthogonal to every line it shows. The rotation is fitted to
  /// the lines' directions alone (plates eliminated) from bounded starts:
  /// the lifted linear solution where one station has 17 distinct
  /// orientations, and the 24 axis-aligned mounts; then the translation and
  /// offsets as in the closed form.
  /// @returns
  /// - kOk: out holds the initial hand-eye and planes.
  /// - kTooFewProfiles: fewer than six captures.
  /// - kDegenerateOrientations: the directions do not fix the rotation (or
  ///   no start fits them).
  /// - kDegenerateRotations: the captures do not fix the translation.
  Status LineDirections(Calibration<S>* out) const;

  /// ClosedForm where the data have its structure; when it fails for want of
  /// translation groups (kDegenerateTranslations, kDegenerateOrientations),
  /// LineDirections.
  /// @returns
  /// - kOk: out holds the initial hand-eye and planes.
  /// - ClosedForm's status when both fail.
  Status Initialise(Calibration<S>* out) const;

  /// Leaves out the stations with fewer than min_station_captures captures
  /// (reported in out->unused_station_ids), then Initialise, the refinement
  /// and the checks that make kOk a promise.
  /// @returns
  /// - kOk: converged, consistent, and every sigma within its tolerance.
  /// - kTooFewProfiles: fewer than min_redundancy redundant equations
  ///   (out->redundancy), or as Initialise.
  /// - kDegenerateTranslations, kDegenerateOrientations,
  ///   kDegenerateRotations: as Initialise (out->undetermined_axis says
  ///   which direction is missing).
  /// - kNotConverged: the refinement reached max_iterations or diverged
  ///   (out holds its last state).
  /// - kInconsistentData: the residuals exceed the noise (out names the
  ///   worst station and captures).
  /// - kWeakGeometry: a one-sigma exceeds max_rotation_sigma or
  ///   max_translation_sigma (out holds the result and its weakest
  ///   directions).
  /// The engine's captures are unchanged (their order and station indices
  /// are restored after the solve).
  Status Solve(Calibration<S>* out);

  /// Solve, and each capture's robust weight in the final refinement
  /// (capture i's at capture_weights[i]: 1 for a capture within the robust
  /// loss's core, less for one down-weighted as an outlier, 0 for one of a
  /// station left out). Written when the refinement ran (kOk and the
  /// statuses after it); otherwise every weight is 0.
  /// @returns
  /// - kBadInput: capture_weights holds fewer than capture_count() entries
  ///   (nothing is solved).
  /// - as Solve(out) otherwise.
  Status Solve(Calibration<S>* out, Span<S> capture_weights);

  /// The uncertainty the captures held (and extra, when not null) would
  /// give a solve whose result is near flange_T_sensor (the nominal mount,
  /// or the last solve's result), without solving: each station's plate is
  /// the plane through its captures' lines seen through flange_T_sensor,
  /// each capture weighted by its own point noise (its residual scatter,
  /// shrunk towards the pooled level as in the solve) and the configured
  /// robot pose noise (pose_sigma_translation, pose_sigma_rotation, in every
  /// pose-noise mode), the plates eliminated as in the solve, a sweep with
  /// the time offset (initial_time_offset) as a parameter. A station with
  /// fewer captures than min_station_captures (or than two), or whose lines
  /// are collinear, fixes no plate and its captures do not count, as in the
  /// solve. Cost: one evaluation of each capture,
  /// no iteration (docs/performance.md). Once a solve is ok, its sigma and
  /// this one agree to the noise of the point-noise estimate when
  /// flange_T_sensor is the solve's result and the pose noise is given.
  /// @returns
  /// - kOk: *out filled (infinite sigmas where undetermined).
  /// - kBadInput: flange_T_sensor is not a finite rotation and translation,
  ///   or extra's moments have no line or its pose is no rotation (nothing
  ///   is predicted).
  Status Predict(const Transform<S>& flange_T_sensor, Prediction<S>* out,
                 const ExtraCapture<S>* extra = nullptr) const;

  /// Refines *cal in place from its flange_T_sensor and planes (as left by
  /// ClosedForm) and fills in the uncertainty, the weakest directions and
  /// the goodness of fit.
  /// @returns
  /// - kOk: converged.
  /// - kNotConverged: the iteration cap was reached or the result is not
  ///   finite.
  Status Refine(Calibration<S>* cal) const { return Refine(cal, nullptr); }

  std::size_t capture_count() const { return count_; }          ///< captures held
  std::size_t sweep_count() const { return sweep_count_; }      ///< of them, sweeps
  /// The sweep part of capture c (c.is_sweep()).
  const SweepPart<S>& sweep(const Capture<S>& c) const { return sweeps_[c.sweep()]; }
  std::size_t station_count() const { return station_count_; }  ///< stations seen
  /// The caller's id of station index s (< station_count()).
  std::uint32_t station_id(std::size_t s) const { return station_ids_[s]; }
  /// Capture i (< capture_count()).
  const Capture<S>& capture(std::size_t i) const { return captures_[i]; }
  /// Forgets every capture and station.
  void Reset() {
    count_ = 0;
    station_count_ = 0;
    sweep_count_ = 0;
  }
  /// The configuration (Session and the C API adjust tolerances through it).
  const EngineConfig<S>& config() const { return config_; }
  /// Replaces the configuration; the captures stay.
  void set_config(const EngineConfig<S>& config) { config_ = config; }

 private:
  /// Refine, writing capture j's final robust weight to
  /// capture_weights[order_[j]] when capture_weights is not null.
  Status Refine(Calibration<S>* cal, S* capture_weights) const;
  /// Solve, with the weights written as Refine(cal, capture_weights).
  Status SolveInto(Calibration<S>* out, S* capture_weights);
  /// The closed form where the groups' plate normals (seen from the flange)
  /// span only a plane: each rotation the groups allow along the missing
  /// direction, kept when the captures outside the groups fit it far better
  /// than every other. kDegenerateOrientations otherwise.
  Status ClosedFormInPlane(const Vec3<S>& values, const Mat3<S>& vectors, const Vec3<S>& mk_x, const Vec3<S>& mk_z,
                           const Vec3<S>* normals, detail::TranslationWork<S>* work, Calibration<S>* out) const;
  /// Step 3 of the closed form: t and the plate offsets from the rotation
  /// and the plate normals; fills *out. kDegenerateRotations when the
  /// captures do not fix t.
  Status TranslationStep(const Mat3<S>& rot, const Vec3<S>* normals, detail::TranslationWork<S>* work,
                         Calibration<S>* out) const;

  /// Moves the captures of stations with too few captures behind the others
  /// and renumbers the stations so the used ones come first; count_ and
  /// station_count_ then cover the used ones. Undone by RestoreOrder.
  void LeaveOutSparseStations(Calibration<S>* out);
  void RestoreOrder();
  /// Re-expresses each sweep with speed moments at time offset tau: its
  /// capture's moments and its SweepPart those of the points at time
  /// t + tau e (method.md, "Sweeps"). False when no sweep has them.
  bool ExpressSweepsAt(S tau);

  EngineConfig<S> config_;
  Capture<S> captures_[kMaxCaptures];
  // Solve's bookkeeping while stations are left out: each capture's
  // position before, each station's index before, and the full counts.
  std::uint16_t order_[kMaxCaptures];
  std::uint8_t station_order_[kMaxStations];
  std::size_t all_count_ = 0;
  std::size_t all_station_count_ = 0;
  // Scratch of ClosedForm, LineDirections and Refine (not on the stack).
  mutable detail::EngineWorkspace<S> ws_;
  std::uint32_t station_ids_[kMaxStations] = {};
  std::size_t count_ = 0;
  std::size_t station_count_ = 0;
  SweepPart<S> sweeps_[kSweepSlots];
  std::size_t sweep_count_ = 0;
};

}  // namespace planecal
