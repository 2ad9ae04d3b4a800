/// \file
/// Streaming, robust total-least-squares fitting of one laser line.
///
/// A profile is a span of (x, z) points in the sensor's laser plane, in caller
/// memory; nothing here copies it or allocates. Moments are kept centred and
/// expressed in a frame aligned with the line, so that float keeps the
/// micrometre digits: raw sums of x^2 at 150 mm range would lose them.
#pragma once

#include <algorithm>
#include <cstddef>

#include "planecal/config.h"
#include "planecal/geometry.h"
#include "planecal/profile_point.h"
#include "planecal/span.h"
#include "planecal/status.h"

namespace planecal {

/// A line normal . (x, z) + offset = 0 with a unit normal. Sign convention:
/// normal.z > 0 (the range axis), so a line and its fit compare directly.
template <typename S>
struct Line {
  Vec2<S> normal = Vec2<S>(S(0), S(1));  ///< unit, normal.y() (z) > 0
  S offset = S(0);                       ///< mm

  /// Signed distance of (x, z) from the line, mm.
  S Distance(S x, S z) const { return normal.x() * x + normal.y() * z + offset; }
};

/// Count, mean and centred scatter of a point set. The scatter is held in a
/// frame (u along axis(), v along its left normal) that the caller may align
/// with the line: then the small residual scatter is not a difference of
/// large numbers. Two accumulators merge exactly (to rounding).
template <typename S>
class Moments {
 public:
  Moments() = default;  ///< empty, frame along x
  /// An empty accumulator whose frame has the unit direction axis.
  explicit Moments(const Vec2<S>& axis) : axis_(axis) {}
  /// Builds moments from their parts (frame scatter about the mean).
  static Moments FromParts(std::size_t count, const Vec2<S>& mean, const Vec2<S>& axis,
                           const Mat2<S>& frame_scatter);

  /// Adds one point (Welford's update). The caller skips invalid points.
  void Add(S x, S z);
  /// Adds the finite points of a chunk; returns how many were skipped as
  /// non-finite.
  std::size_t AddPoints(Span<const ProfilePoint<S>> points);
  /// Adds another accumulator's points (any frame) to this one.
  void Merge(const Moments& other);

  std::size_t count() const { return count_; }  ///< points added
  const Vec2<S>& mean() const { return mean_; }  ///< their mean (x, z), mm
  const Vec2<S>& axis() const { return axis_; }  ///< the unit direction u of the scatter's frame
  /// Centred scatter in the (u, v) frame of axis().
  const Mat2<S>& frame_scatter() const { return scatter_; }
  /// Centred scatter in the sensor (x, z) frame: sum of (p - mean)(p - mean)^T.
  Mat2<S> Scatter() const;

 private:
  std::size_t count_ = 0;
  Vec2<S> mean_ = Vec2<S>::Zero();
  Vec2<S> axis_ = Vec2<S>(S(1), S(0));
  Mat2<S> scatter_ = Mat2<S>::Zero();
};

/// The total-least-squares line of a point set and its residual statistics.
template <typename S>
struct LineEstimate {
  Line<S> line;                ///< the fitted line
  S residual_variance = S(0);  ///< smallest scatter eigenvalue / count, mm^2
};

/// Fits the TLS line to moments.
/// @returns
/// - the line and its residual variance.
/// - kTooFewPoints: fewer than two points, or points that are all the same.
/// - kBadInput: a line within about 6 degrees of the range (z) axis
///   (collinear along z: the plate would be edge-on to the sensor and the
///   line's z-intercept undefined).
template <typename S>
Result<LineEstimate<S>> FitLine(const Moments<S>& moments);

/// Settings of the robust fit.
template <typename S>
struct RobustFitConfig {
  S band_sigmas = S(3);              ///< inliers lie within this many robust sigmas
  S min_band = S(1e-3);              ///< smallest inlier half-width, mm
  S max_band = S(2);                 ///< largest: no plate line is noisier than this, mm
  std::size_t min_inliers = 10;      ///< fewer inliers than this: kTooFewInliers
  S min_inlier_fraction = S(0.5);    ///< of the valid points; below: kTooFewInliers
  /// A second line off the first one's band that holds at least this
  /// fraction of the first one's points makes the profile kAmbiguous (two
  /// surfaces, neither dominant); 1 or more: never.
  S competitor_ratio = S(0.5);
  /// A final noise estimate more than this many times the consensus' robust
  /// one makes the profile kAmbiguous (a second surface inside the band: a
  /// small step, a chamfer); 0: never.
  S max_scale_ratio = S(1.5);
  /// The lines of the profile's two halves (in point order) that disagree
  /// where they meet, in position or angle, by more than this many standard
  /// deviations of the difference make the profile kAmbiguous (a step or a
  /// kink beside the plate); 0: never.
  S max_break_sigmas = S(5);
  /// ... and by more than this many noise sigmas in position (for the angle:
  /// across the shorter half), so a sensor's linearity error below the
  /// noise does not reject every profile of a long, quiet line.
  S break_floor_sigmas = S(0.5);
  std::size_t max_passes = 4;        ///< gate and refit passes over the profile, at most (at least 1)
  /// A step beside the plate (a chamfer, a tape edge a few sigma high): a
  /// stretch of the profile whose residuals, at 256 places through it, sum
  /// to 10 sigmas more than one a place on one side (Kadane's scan,
  /// docs/line-fitting.md), spanning at least this many places. The
  /// stretch is left out and the passes run again; a stretch longer than
  /// half the profile is kAmbiguous. 0: never.
  std::size_t min_step_points = 6;
};

/// Counts of one pass over a profile or chunk.
struct PointCounts {
  std::size_t valid = 0;    ///< finite points (one whose distance from the gate overflows the scalar counts as not)
  std::size_t invalid = 0;  ///< non-finite points, skipped
  std::size_t inliers = 0;  ///< valid points inside the band

  /// Adds other's counts field by field.
  PointCounts& operator+=(const PointCounts& other) {
    valid += other.valid;
    invalid += other.invalid;
    inliers += other.inliers;
    return *this;
  }
};

/// True when counts hold enough inliers for a line under config: at least
/// min_inliers and min_inlier_fraction of the valid points.
template <typename S>
bool EnoughInliers(const PointCounts& counts, const RobustFitConfig<S>& config) {
  const S needed = std::max(static_cast<S>(config.min_inliers),
                            config.min_inlier_fraction * static_cast<S>(counts.valid));
  return static_cast<S>(counts.inliers) >= needed;
}

/// The result of fitting one profile (or one capture) robustly.
template <typename S>
struct LineFit {
  Line<S> line;         ///< the refit of the inliers
  Moments<S> moments;   ///< of the inliers, in a frame aligned with the line
  S sigma = S(0);       ///< noise estimate of the inliers (truncation corrected), mm
  S band = S(0);        ///< inlier half-width that was used, mm
  Line<S> gate;         ///< the line the inliers were selected against (within band)
  PointCounts counts;   ///< valid, invalid and inlier points
};

/// One pass: adds the valid points within band of line to *inliers (whose
/// frame should be aligned with line), and counts. anchor is any point near
/// the data; it keeps the sums small.
template <typename S>
PointCounts GateIntoMoments(Span<const ProfilePoint<S>> points, const Line<S>& line, const Vec2<S>& anchor,
                            S band, Moments<S>* inliers);

/// Robust fit of a whole profile: a bounded consensus search (least median of
/// squares over kRobustHypotheses point pairs from a kRobustSubsample-point
/// subsample placed by a low-discrepancy sequence, so no period in the
/// profile aliases with it), a second search among the subsample points off
/// the first line for a competing surface, then passes over all points that
/// keep those within band_sigmas sigmas of the line and refit them, until the
/// line and band settle (at most max_passes). Deterministic; no copy of the
/// profile.
/// @returns
/// - the fit.
/// - kTooFewPoints: fewer than two valid points, or all the same.
/// - kBadInput: a line along the range axis.
/// - kTooFewInliers: the inliers are fewer than min_inliers or
///   min_inlier_fraction of the valid points.
/// - kAmbiguous: a second line holds competitor_ratio of the first one's
///   points, the final sigma exceeds max_scale_ratio times the robust one
///   (a surface inside the band), the two halves' lines break apart
///   (max_break_sigmas: a step or a kink), or a step beside the plate
///   (min_step_points) spans more than half the profile.
/// - kCapacityExceeded: a span of 2^32 points or more.
template <typename S>
Result<LineFit<S>> FitLineRobust(Span<const ProfilePoint<S>> points,
                                 const RobustFitConfig<S>& config = RobustFitConfig<S>());

/// The line of one capture, built from several profiles, each whole or in
/// chunks, in O(1) memory. The first chunk is fitted robustly and must hold
/// enough of the line; every later chunk is gated in one pass against the
/// capture's current line. A later profile is merged at EndProfile only when
/// enough of its points lie on the line, so a profile that hit something else
/// does not pollute the capture.
template <typename S>
class CaptureLine {
 public:
  /// An empty capture fitted with config.
  explicit CaptureLine(const RobustFitConfig<S>& config = RobustFitConfig<S>()) : config_(config) {}

  /// Adds a whole profile: AddChunk then EndProfile.
  /// @returns as AddChunk, then as EndProfile.
  Status AddProfile(Span<const ProfilePoint<S>> points);
  /// Adds a chunk of the current profile. Before the capture has a line it
  /// is fitted robustly (and nothing is kept on failure); afterwards it is
  /// gated against the capture's line, so the capture decides between
  /// competing surfaces.
  /// @returns
  /// - kOk: the chunk is taken.
  /// - FitLineRobust's statuses for the capture's first chunk.
  Status AddChunk(Span<const ProfilePoint<S>> points);
  /// Ends the current profile. The profile is dropped when fewer than
  /// min_inliers or min_inlier_fraction of its valid points are on the line
  /// (the first profile: the capture starts over).
  /// @returns
  /// - kOk: merged, or a profile with no valid point.
  /// - kTooFewInliers: dropped.
  Status EndProfile();

  bool has_line() const { return has_fit_; }  ///< a first profile has been accepted
  /// The capture's fit over its accepted profiles; meaningful once has_line().
  const LineFit<S>& fit() const { return fit_; }
  std::size_t accepted_profiles() const { return accepted_profiles_; }  ///< merged into the fit
  std::size_t rejected_profiles() const { return rejected_profiles_; }  ///< dropped by EndProfile
  /// Starts a new capture (keeps the configuration).
  void Reset();

 private:
  void Refit();

  RobustFitConfig<S> config_;
  LineFit<S> fit_;
  Moments<S> pending_;       ///< chunks of the current profile, not yet merged
  PointCounts profile_counts_;
  bool has_fit_ = false;
  bool in_first_profile_ = false;
  std::size_t accepted_profiles_ = 0;
  std::size_t rejected_profiles_ = 0;
};

}  // namespace planecal
