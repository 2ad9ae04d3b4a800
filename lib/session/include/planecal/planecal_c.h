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
} planecal_result;

/** Bytes of storage a session needs. */
size_t planecal_session_storage_size(void);

/** Builds a session in storage. Returns PLANECAL_BAD_INPUT for a null
 * pointer, storage smaller than planecal_session_storage_size() or not
 * aligned to 8. */
int planecal_session_init(void* storage, size_t storage_size, planecal_session** session);

/** The plate placement the following profiles see. Returns
 * PLANECAL_BAD_INPUT for a null session. */
int planecal_set_station(planecal_session* session, uint32_t id);

/** A flange pose sample: position in mm, unit quaternion w x y z (the norm
 * may be off by 1e-3). Returns PLANECAL_BAD_INPUT for a bad quaternion, a
 * non-finite value or a time earlier than the previous sample. */
int planecal_add_pose(planecal_session* session, int64_t t_us, const double position_mm[3],
                      const double quaternion_wxyz[4]);

/** The DH table for joint feeds: joints rows of (a_mm, alpha_rad, d_mm,
 * theta_offset_rad). Returns PLANECAL_CAPACITY_EXCEEDED above 7 joints. */
int planecal_set_kinematics(planecal_session* session, const double* dh_rows, size_t joints);

/** A joint sample (rad, count angles, one per DH row) at t_us. Returns
 * PLANECAL_BAD_INPUT for a count that differs from the DH table, no table,
 * a non-finite angle or a time earlier than the previous sample. */
int planecal_add_joints(planecal_session* session, int64_t t_us, const double* q_rad, size_t count);

/** A profile at the current station. A profile that cannot be used is
 * counted, not an error. Returns PLANECAL_BAD_INPUT for a null pointer or
 * a time earlier than the previous profile's; PLANECAL_CAPACITY_EXCEEDED
 * when the pending storage (32 profiles) is full and when a capture cannot
 * be stored. */
int planecal_add_profile(planecal_session* session, int64_t t_us, const planecal_point* points, size_t count);

/** Finishes the session and calibrates. Returns the engine's status. */
int planecal_solve(planecal_session* session, planecal_result* result);

/** Profiles used and rejected so far. Returns PLANECAL_BAD_INPUT for a
 * null pointer. */
int planecal_counts(const planecal_session* session, size_t* used, size_t* rejected);

/** The contract's name of a status ("ok", "degenerate_rotations", ...). */
const char* planecal_status_name(int status);

#ifdef __cplusplus
}
#endif

#endif /* PLANECAL_PLANECAL_C_H_ */
