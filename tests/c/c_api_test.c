/* The C interface, compiled as C: a noise-free fixed-plate session (six
 * wrist orientations, five translations each) must give back the hand-eye
 * transform it was made with; bad calls get statuses. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "planecal/planecal_c.h"

static int failures = 0;
#define CHECK(cond)                                              \
  do {                                                           \
    if (!(cond)) {                                               \
      printf("%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
      ++failures;                                                \
    }                                                            \
  } while (0)

static _Alignas(8) unsigned char storage[80 * 1024];

/* Rotation matrix (row-major) of angle about a unit axis. */
static void AxisAngle(const double axis[3], double angle, double r[9]) {
  const double c = cos(angle), s = sin(angle), t = 1 - c;
  const double x = axis[0], y = axis[1], z = axis[2];
  const double m[9] = {t * x * x + c,     t * x * y - s * z, t * x * z + s * y, t * x * y + s * z, t * y * y + c,
                       t * y * z - s * x, t * x * z - s * y, t * y * z + s * x, t * z * z + c};
  memcpy(r, m, sizeof m);
}

static void Multiply(const double a[9], const double b[9], double out[9]) {
  for (int i = 0; i < 3; ++i)
    for (int k = 0; k < 3; ++k) out[3 * i + k] = a[3 * i] * b[k] + a[3 * i + 1] * b[3 + k] + a[3 * i + 2] * b[6 + k];
}

/* Shepperd's method: divide by the largest of the four components. */
static void Quaternion(const double r[9], double q[4]) {
  const double tr = r[0] + r[4] + r[8];
  if (tr > r[0] && tr > r[4] && tr > r[8]) {
    q[0] = 0.5 * sqrt(1 + tr);
    q[1] = (r[7] - r[5]) / (4 * q[0]);
    q[2] = (r[2] - r[6]) / (4 * q[0]);
    q[3] = (r[3] - r[1]) / (4 * q[0]);
  } else if (r[0] > r[4] && r[0] > r[8]) {
    q[1] = 0.5 * sqrt(1 + r[0] - r[4] - r[8]);
    q[0] = (r[7] - r[5]) / (4 * q[1]);
    q[2] = (r[1] + r[3]) / (4 * q[1]);
    q[3] = (r[2] + r[6]) / (4 * q[1]);
  } else if (r[4] > r[8]) {
    q[2] = 0.5 * sqrt(1 - r[0] + r[4] - r[8]);
    q[0] = (r[2] - r[6]) / (4 * q[2]);
    q[1] = (r[1] + r[3]) / (4 * q[2]);
    q[3] = (r[5] + r[7]) / (4 * q[2]);
  } else {
    q[3] = 0.5 * sqrt(1 - r[0] - r[4] + r[8]);
    q[0] = (r[3] - r[1]) / (4 * q[3]);
    q[1] = (r[2] + r[6]) / (4 * q[3]);
    q[2] = (r[5] + r[7]) / (4 * q[3]);
  }
}

int main(void) {
  planecal_session* s = NULL;
  CHECK(planecal_session_storage_size() <= sizeof storage);
  CHECK(planecal_session_init(storage, 16, &s) == PLANECAL_BAD_INPUT);
  CHECK(planecal_session_init(storage + 1, sizeof storage - 1, &s) == PLANECAL_BAD_INPUT);
  CHECK(planecal_session_init(storage, sizeof storage, &s) == PLANECAL_OK);
  CHECK(strcmp(planecal_status_name(PLANECAL_DEGENERATE_ROTATIONS), "degenerate_rotations") == 0);
  const double bad_q[4] = {1.1, 0, 0, 0}, origin[3] = {0, 0, 0};
  CHECK(planecal_add_pose(s, 0, origin, bad_q) == PLANECAL_BAD_INPUT);

  /* The settings: the contract's defaults, and values out of range refused. */
  planecal_config config;
  CHECK(planecal_default_config(NULL) == PLANECAL_BAD_INPUT);
  CHECK(planecal_default_config(&config) == PLANECAL_OK);
  CHECK(fabs(config.motion_translation_mm - 0.05) < 1e-6 && fabs(config.motion_rotation_deg - 0.005) < 1e-6);
  CHECK(fabs(config.max_rotation_sigma_deg - 0.1) < 1e-6 && fabs(config.max_translation_sigma_mm - 0.5) < 1e-6);
  CHECK(config.pose_noise == PLANECAL_POSE_NOISE_ESTIMATE);
  config.max_speed_mm_s = -1;
  CHECK(planecal_session_init_config(storage, sizeof storage, &config, &s) == PLANECAL_BAD_INPUT);
  config.max_speed_mm_s = NAN;
  CHECK(planecal_session_init_config(storage, sizeof storage, &config, &s) == PLANECAL_BAD_INPUT);
  config.max_speed_mm_s = 5;
  config.pose_noise = 7;
  CHECK(planecal_session_init_config(storage, sizeof storage, &config, &s) == PLANECAL_BAD_INPUT);
  config.pose_noise = PLANECAL_POSE_NOISE_ESTIMATE;
  /* Sweeps: off by default, the session's tolerances; out of range refused;
   * on, a session where the library has them (PLANECAL_MAX_SWEEPS > 0). */
  CHECK(config.sweeps == 0 && config.sweep_min_profiles == 16 && config.sweep_max_gap_us == 50000);
  CHECK(fabs(config.sweep_min_speed_mm_s - 1) < 1e-9 && fabs(config.sweep_path_tolerance_mm - 0.01) < 1e-9 &&
        fabs(config.sweep_speed_tolerance - 0.02) < 1e-9 && fabs(config.max_time_offset_sigma_us - 100) < 1e-6);
  config.sweeps = 2;
  CHECK(planecal_session_init_config(storage, sizeof storage, &config, &s) == PLANECAL_BAD_INPUT);
  config.sweeps = 1;
  config.sweep_min_profiles = 33;
  CHECK(planecal_session_init_config(storage, sizeof storage, &config, &s) == PLANECAL_BAD_INPUT);
  config.sweep_min_profiles = 1;
  CHECK(planecal_session_init_config(storage, sizeof storage, &config, &s) == PLANECAL_BAD_INPUT);
  config.sweep_min_profiles = 16;
  config.sweep_path_tolerance_mm = -0.01;
  CHECK(planecal_session_init_config(storage, sizeof storage, &config, &s) == PLANECAL_BAD_INPUT);
  config.sweep_path_tolerance_mm = 0.01;
#if PLANECAL_MAX_SWEEPS > 0
  CHECK(planecal_session_init_config(storage, sizeof storage, &config, &s) == PLANECAL_OK);
#else
  CHECK(planecal_session_init_config(storage, sizeof storage, &config, &s) == PLANECAL_CAPACITY_EXCEEDED);
#endif
  config.sweeps = 0;
  CHECK(planecal_session_init_config(storage, sizeof storage, NULL, &s) == PLANECAL_BAD_INPUT);
  CHECK(planecal_session_init_config(storage, sizeof storage, &config, &s) == PLANECAL_OK);
  CHECK(planecal_rebase(NULL) == PLANECAL_BAD_INPUT);
  CHECK(strcmp(planecal_status_name(PLANECAL_AMBIGUOUS), "ambiguous") == 0);
  CHECK(strcmp(planecal_status_name(PLANECAL_WEAK_GEOMETRY), "weak_geometry") == 0);

  /* Plate z = 0; hand-eye R = I, t = (10, 5, 100); the flange looks down
   * from 250 mm, so the sensor sees the plate from 150 mm. */
  const double he_t[3] = {10, 5, 100};
  const double down_axis[3] = {1, 0, 0};
  double down[9];
  AxisAngle(down_axis, 3.14159265358979323846, down);
  const double tilt_axes[6][3] = {{0, 1, 0}, {1, 0, 0}, {0.7071, 0.7071, 0}, {0.7071, -0.7071, 0}, {0, 0, 1}, {0.6, 0.8, 0}};
  const double tilt_deg[6] = {15, 20, -18, 12, 40, -22};
  const double moves[5][3] = {{0, 0, 0}, {10, 0, 0}, {0, 10, 0}, {0, 0, 8}, {7, -7, 3}};
  planecal_point points[101];
  int64_t t = 0;
  for (int o = 0; o < 6; ++o) {
    double tilt[9], r[9], q[4];
    AxisAngle(tilt_axes[o], tilt_deg[o] * 3.14159265358979323846 / 180, tilt);
    Multiply(tilt, down, r);
    /* Tilted captures also turn about the plate-normal (z) axis a little. */
    Quaternion(r, q);
    for (int m = 0; m < 5; ++m) {
      const double p[3] = {moves[m][0], moves[m][1], 250 + moves[m][2]};
      /* The sensor line: a0 x + a1 z + a2 = 0 with n = e_z, d = 0. */
      const double a0 = r[6], a1 = r[8];
      const double a2 = r[6] * he_t[0] + r[7] * he_t[1] + r[8] * he_t[2] + p[2];
      for (int i = 0; i < 101; ++i) {
        const double x = -20 + 0.4 * i;
        points[i].x = (float)x;
        points[i].z = (float)(-(a0 * x + a2) / a1);
      }
      points[50].x = NAN; /* a point without a return is skipped */
      points[50].z = NAN;
      CHECK(planecal_add_pose(s, t, p, q) == PLANECAL_OK);
      CHECK(planecal_add_profile(s, t + 500, points, 101) == PLANECAL_OK);
      CHECK(planecal_add_pose(s, t + 1000, p, q) == PLANECAL_OK);
      t += 100000;
    }
    if (o == 0) {
      /* One orientation: the prediction names undetermined directions. */
      const double quat_id[4] = {1, 0, 0, 0};
      planecal_prediction pr;
      CHECK(planecal_predict(s, he_t, quat_id, &pr) == PLANECAL_OK);
      CHECK(pr.captures == 5 && pr.stations == 1 && pr.undetermined > 0);
      CHECK(isinf(pr.weakest_rotation_sigma_deg) || isinf(pr.weakest_translation_sigma_mm));
    }
    /* The controller's clock restarts after each orientation. */
    CHECK(planecal_rebase(s) == PLANECAL_OK);
    t = 0;
  }
  size_t used = 0, rejected = 0;
  CHECK(planecal_counts(s, &used, &rejected) == PLANECAL_OK);
  CHECK(used == 30 && rejected == 0);
  /* Before the solve: the prediction at a nominal 2 mm off counts every
   * capture (the last still open) and finds every direction determined. */
  const double nominal_t[3] = {12, 4, 101};
  const double quat_id[4] = {1, 0, 0, 0};
  const double quat_bad[4] = {0, 0, 0, 0};
  planecal_prediction pr;
  CHECK(planecal_predict(s, nominal_t, quat_bad, &pr) == PLANECAL_BAD_INPUT);
  CHECK(planecal_predict(NULL, nominal_t, quat_id, &pr) == PLANECAL_BAD_INPUT);
  CHECK(planecal_predict(s, nominal_t, quat_id, NULL) == PLANECAL_BAD_INPUT);
  CHECK(planecal_predict(s, nominal_t, quat_id, &pr) == PLANECAL_OK);
  CHECK(pr.captures == 30 && pr.stations == 1 && pr.undetermined == 0);
  CHECK(isfinite(pr.weakest_rotation_sigma_deg) && isfinite(pr.weakest_translation_sigma_mm));
  CHECK(pr.weakest_translation_sigma_mm >= pr.translation_sigma_mm[0] && pr.weakest_translation_sigma_mm < 0.5);
  planecal_result result;
  const int st = planecal_solve(s, &result);
  CHECK(st == PLANECAL_OK);
  if (st == PLANECAL_OK) {
    CHECK(result.captures == 30 && result.stations == 1);
    CHECK(result.converged == 1 && result.iterations >= 1 && result.stations_unused == 0);
    CHECK(result.sweeps == 0 && result.time_offset_us == 0 && result.time_offset_weak == 0);
    CHECK(fabs(result.weakest_translation_axis[0] * result.weakest_translation_axis[0] +
               result.weakest_translation_axis[1] * result.weakest_translation_axis[1] +
               result.weakest_translation_axis[2] * result.weakest_translation_axis[2] - 1.0) < 1e-6);
    CHECK(result.weakest_rotation_sigma_deg >= result.rotation_sigma_deg[0] &&
          result.weakest_translation_sigma_mm >= result.translation_sigma_mm[0]);
    for (int i = 0; i < 9; ++i) CHECK(fabs(result.rotation[i] - (i % 4 == 0 ? 1.0 : 0.0)) < 1e-4);
    for (int i = 0; i < 3; ++i) CHECK(fabs(result.translation_mm[i] - he_t[i]) < 0.01);
  } else {
    printf("solve: %s\n", planecal_status_name(st));
  }
  printf("%d failed\n", failures);
  return failures == 0 ? 0 : 1;
}
