/** \file
 * planecal's C interface: a calibration session (float precision) for
 * firmware written in C. The session lives in caller-provided storage of
 * planecal_session_storage_size() bytes, aligned to 8; nothing allocates.
 * Every call returns a planecal status (PLANECAL_OK = 0). */
#ifndef PLANECAL_PLANECAL_C_H_
#define PLANECAL_PLANECAL_C_H_

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/** The values of planecal::Status; planecal_status_name gives the contract's
 * snake_case name. */
enum {
  PLANECAL_OK = 0, /**< success */
  PLANECAL_BAD_INPUT = 1, /**< malformed or non-finite input */
  PLANECAL_TOO_FEW_POINTS = 2, /**< a profile has too few valid points */
  PLANECAL_TOO_FEW_INLIERS = 3, /**< a robust fit left too few points on the line */
  PLANECAL_TOO_FEW_PROFILES = 4, /**< fewer than six captures */
  PLANECAL_DEGENERATE_TRANSLATIONS = 5, /**< no orientation group fixes the plate normal */
  PLANECAL_DEGENERATE_ORIENTATIONS = 6, /**< plate normals span fewer than three directions */
  PLANECAL_DEGENERATE_ROTATIONS = 7, /**< the captures do not fix the translation */
  PLANECAL_CAPACITY_EXCEEDED = 8, /**< a compile-time capacity ran out */
  PLANECAL_NOT_CONVERGED = 9, /**< the refinement reached its iteration cap or diverged */
  PLANECAL_DEVICE_ERROR = 10, /**< a HAL backend failed */
  PLANECAL_UNAVAILABLE = 11, /**< no data right now */
  PLANECAL_NOT_FOUND = 12, /**< nothing stored */
  PLANECAL_WEAK_GEOMETRY = 13, /**< a one-sigma of the result exceeds its tolerance */
  PLANECAL_INCONSISTENT_DATA = 14, /**< the captures disagree far beyond their noise */
  PLANECAL_AMBIGUOUS = 15 /**< a profile shows two competing lines */
};

/** A session, opaque to C; built by planecal_session_init in caller storage. */
typedef struct planecal_session planecal_session;

/** One profile point in the sensor frame, mm; NaN marks no return. */
typedef struct {
  float x; /**< along the laser line, mm */
  float z; /**< range, mm */
} planecal_point;

/** The calibration, as planecal_solve returns it. */
typedef struct {
  double rotation[9];             /**< flange_R_sensor, row-major */
  double translation_mm[3];       /**< p_flange = R p_sensor + t */
  double rotation_sigma_deg[3];   /**< one sigma, small rotation about the flange axes */
  double translation_sigma_mm[3]; /**< one sigma */
  double residual_rms_mm;         /**< along the sensor's range axis */
  uint32_t captures;              /**< captures used */
  uint32_t stations;              /**< plate placements */
  uint32_t converged;             /**< 1: the refinement met its stopping rule */
  uint32_t iterations;            /**< refinement iterations */
  double weakest_rotation_axis[3];      /**< least determined rotation axis, flange frame (unit) */
  double weakest_rotation_sigma_deg;    /**< its one sigma */
  double weakest_translation_axis[3];   /**< least determined translation direction, flange frame (unit) */
  double weakest_translation_sigma_mm;  /**< its one sigma */
  double consistency;             /**< residuals over the noise the line fits show, per degree of freedom */
  uint32_t stations_unused;       /**< stations left out for too few captures */
  uint32_t sweeps;                /**< of the captures, sweeps: the time offset was estimated (config.sweeps) */
  double time_offset_us;          /**< profiler clock behind the pose feed's: a profile stamped t was taken at feed time t + this (sweeps > 0) */
  double time_offset_sigma_us;    /**< its one sigma (infinite when the sweeps cannot fix it) */
  uint32_t time_offset_weak;      /**< 1: weak_geometry because of the time offset: sweep towards and away from a plate */
} planecal_result;

/** What the captures so far would give (planecal_predict): sigmas are
 * infinite along a direction the captures leave undetermined. */
typedef struct {
  double rotation_sigma_deg[3];        /**< about the flange axes */
  double translation_sigma_mm[3];      /**< flange frame */
  double weakest_rotation_axis[3];     /**< unit, flange frame */
  double weakest_rotation_sigma_deg;   /**< its one sigma */
  double weakest_translation_axis[3];  /**< unit, flange frame */
  double weakest_translation_sigma_mm; /**< its one sigma */
  uint32_t undetermined;               /**< hand-eye directions (of six) the captures leave undetermined */
  uint32_t captures;                   /**< captures that count (at a station with at least three) */
  uint32_t stations;                   /**< stations whose plate their captures fix */
} planecal_prediction;

/** How the refinement treats the robot's pose error. */
enum {
  PLANECAL_POSE_NOISE_IGNORE = 0,   /**< weight points only */
  PLANECAL_POSE_NOISE_ESTIMATE = 1, /**< estimate its level from the data (default) */
  PLANECAL_POSE_NOISE_GIVEN = 2     /**< take it from pose_sigma_mm / pose_sigma_deg */
};

/** A session's settings; planecal_default_config fills in the defaults
 * (the session-format contract's). A zero tolerance turns its test off. */
typedef struct {
  double motion_translation_mm;   /**< bracketing samples further apart: robot moving (0.05) */
  double motion_rotation_deg;     /**< ... or turned further (0.005) */
  int64_t max_pose_gap_us;        /**< bracketing samples further apart in time: rejected (0: no limit) */
  double max_speed_mm_s;          /**< velocity rule over the window (0: off) */
  double max_angular_speed_deg_s; /**< (0: off) */
  int64_t motion_window_us;       /**< half-width of the window: half the exposure plus the clock-offset margin */
  int pose_noise;                 /**< PLANECAL_POSE_NOISE_* */
  double pose_sigma_mm;           /**< PLANECAL_POSE_NOISE_GIVEN: per axis */
  double pose_sigma_deg;          /**< PLANECAL_POSE_NOISE_GIVEN: per axis */
  double max_rotation_sigma_deg;  /**< weak_geometry beyond this one sigma (0.1) */
  double max_translation_sigma_mm; /**< weak_geometry beyond this one sigma (0.5) */
  /** 1: calibrate from constant-velocity moves too (sweeps) and estimate the
   * time offset between the profiler's clock and the pose feed's; 0: still
   * captures only (default). Needs a library built with
   * PLANECAL_MAX_SWEEPS > 0. The tolerances below are SessionConfig's. */
  int sweeps;
  double sweep_min_speed_mm_s;     /**< a profile at least this fast is moving (1) */
  double sweep_path_tolerance_mm;  /**< further off the sweep's straight line: another sweep starts (0.01) */
  double sweep_speed_tolerance;    /**< velocity off the sweep's, as a fraction of its speed (0.02) */
  uint32_t sweep_min_profiles;     /**< a shorter sweep's profiles are rejected as accelerating (16; 2 to 32) */
  int64_t sweep_max_gap_us;        /**< profiles further apart in time: another sweep starts (50000) */
  double max_time_offset_sigma_us; /**< weak_geometry beyond this one sigma (100) */
} planecal_config;

/** Bytes of storage a session needs. */
size_t planecal_session_storage_size(void);

/** Writes the default settings into *config. Returns PLANECAL_BAD_INPUT for
 * a null pointer. */
int planecal_default_config(planecal_config* config);

/** Builds a session in storage with the default settings. Returns
 * PLANECAL_BAD_INPUT for a null pointer, storage smaller than
 * planecal_session_storage_size() or not aligned to 8. */
int planecal_session_init(void* storage, size_t storage_size, planecal_session** session);

/** Builds a session in storage with *config. Returns as
 * planecal_session_init, and PLANECAL_BAD_INPUT for a null config, a
 * negative or non-finite value, an unknown pose_noise, sweeps other than 0
 * or 1 or sweep_min_profiles outside 2 to 32; PLANECAL_CAPACITY_EXCEEDED
 * for sweeps 1 in a library built without them (PLANECAL_MAX_SWEEPS 0). */
int planecal_session_init_config(void* storage, size_t storage_size, const planecal_config* config,
                                 planecal_session** session);

/** A clock discontinuity (a wrapped counter, a reboot, a PTP step): the
 * waiting profiles are resolved, the open capture closed and the pose
 * history forgotten, so the next sample and profile may carry any time.
 * Returns PLANECAL_CAPACITY_EXCEEDED when the closed capture did not fit. */
int planecal_rebase(planecal_session* session);

/** The plate placement the following profiles see. Returns
 * PLANECAL_BAD_INPUT for a null session. */
int planecal_set_station(planecal_session* session, uint32_t id);

/** A flange pose sample: position in mm, unit quaternion w x y z (the norm
 * may be off by 1e-3). Returns PLANECAL_BAD_INPUT for a bad quaternion or a
 * non-finite value. A sample earlier than the previous one, or at its time
 * with another pose, is skipped and counted. */
int planecal_add_pose(planecal_session* session, int64_t t_us, const double position_mm[3],
                      const double quaternion_wxyz[4]);

/** The DH table for joint feeds: joints rows of (a_mm, alpha_rad, d_mm,
 * theta_offset_rad). Returns PLANECAL_CAPACITY_EXCEEDED above 7 joints. */
int planecal_set_kinematics(planecal_session* session, const double* dh_rows, size_t joints);

/** A joint sample (rad, count angles, one per DH row) at t_us. Returns
 * PLANECAL_BAD_INPUT for a count that differs from the DH table, no table or
 * a non-finite angle; otherwise as planecal_add_pose. */
int planecal_add_joints(planecal_session* session, int64_t t_us, const double* q_rad, size_t count);

/** A profile at the current station. A profile that cannot be used is
 * counted, not an error (also one earlier than the previous profile).
 * Returns PLANECAL_BAD_INPUT for a null pointer; PLANECAL_CAPACITY_EXCEEDED
 * when the pending storage (32 profiles) is full (not taken), when its
 * earlier pose sample has left the history, and when a capture cannot be
 * stored (both counted). */
int planecal_add_profile(planecal_session* session, int64_t t_us, const planecal_point* points, size_t count);

/** Finishes the session and calibrates. Returns the engine's status. On
 * PLANECAL_OK, and also on PLANECAL_WEAK_GEOMETRY, PLANECAL_NOT_CONVERGED
 * and PLANECAL_INCONSISTENT_DATA (for diagnosis, not for use), *result holds
 * the refined calibration; otherwise it is unchanged. */
int planecal_solve(planecal_session* session, planecal_result* result);

/** What the captures so far (the open one included) would give a solve
 * near the hand-eye (position_mm, quaternion_wxyz w x y z: the nominal
 * mount, or the last result), without solving: cheap enough to call after
 * every capture, to tell the operator when a target sigma is reached or
 * which direction is still missing. Robot pose noise counts at the
 * configured pose_sigma_mm / pose_sigma_deg. Returns PLANECAL_BAD_INPUT for
 * a null pointer, a bad quaternion or a non-finite value. */
int planecal_predict(const planecal_session* session, const double position_mm[3], const double quaternion_wxyz[4],
                     planecal_prediction* prediction);

/** Profiles used and rejected so far. Returns PLANECAL_BAD_INPUT for a
 * null pointer. */
int planecal_counts(const planecal_session* session, size_t* used, size_t* rejected);

/** The contract's name of a status ("ok", "degenerate_rotations", ...). */
const char* planecal_status_name(int status);

#ifdef __cplusplus
}
#endif

#endif /* PLANECAL_PLANECAL_C_H_ */
