// The C interface over Session<float>.
#include "planecal/planecal_c.h"

#include <cmath>
#include <cstdint>
#include <new>

#include "planecal/session.h"

struct planecal_session {
  planecal::Session<float> session;
  planecal::PendingProfile<float> pending[planecal::kCPendingProfiles];
  explicit planecal_session(const planecal::SessionConfig<float>& config)
      : session(planecal::Span<planecal::PendingProfile<float>>(pending), config) {}
};

namespace {

using planecal::Status;

static_assert(sizeof(planecal_point) == sizeof(planecal::ProfilePoint<float>), "point layouts must match");
static_assert(alignof(planecal_session) <= 8, "the documented storage alignment is 8");

static_assert(static_cast<int>(Status::kDegenerateRotations) == PLANECAL_DEGENERATE_ROTATIONS &&
                  static_cast<int>(Status::kCapacityExceeded) == PLANECAL_CAPACITY_EXCEEDED &&
                  static_cast<int>(Status::kNotFound) == PLANECAL_NOT_FOUND &&
                  static_cast<int>(Status::kAmbiguous) == PLANECAL_AMBIGUOUS,
              "the C status values are planecal::Status's");

int Code(Status s) { return static_cast<int>(s); }

// A pose from the C API's position (mm) and quaternion (w x y z, the norm
// within 1e-3 of 1). kBadInput for a bad quaternion.
Status TransformOf(const double position_mm[3], const double quaternion_wxyz[4], planecal::Transform<float>* out) {
  const planecal::Result<planecal::Quat<double>> q = planecal::QuaternionFromWxyz<double>(
      quaternion_wxyz[0], quaternion_wxyz[1], quaternion_wxyz[2], quaternion_wxyz[3]);
  if (!q.ok()) return q.status();
  out->rotation = q->toRotationMatrix().cast<float>();
  out->translation = planecal::Vec3<double>(position_mm[0], position_mm[1], position_mm[2]).cast<float>();
  return Status::kOk;
}

constexpr double kRadToDeg = 57.29577951308232;

bool NonNegative(double v) { return std::isfinite(v) && v >= 0.0; }

// The C settings as the session's; false for a value out of range.
bool ToSessionConfig(const planecal_config& c, planecal::SessionConfig<float>* out) {
  if (!NonNegative(c.motion_translation_mm) || !NonNegative(c.motion_rotation_deg) || c.max_pose_gap_us < 0 ||
      !NonNegative(c.max_speed_mm_s) || !NonNegative(c.max_angular_speed_deg_s) || c.motion_window_us < 0 ||
      !NonNegative(c.pose_sigma_mm) || !NonNegative(c.pose_sigma_deg) || !NonNegative(c.max_rotation_sigma_deg) ||
      !NonNegative(c.max_translation_sigma_mm) || (c.sweeps != 0 && c.sweeps != 1) ||
      !NonNegative(c.sweep_min_speed_mm_s) || !NonNegative(c.sweep_path_tolerance_mm) ||
      !NonNegative(c.sweep_speed_tolerance) || c.sweep_min_profiles < 2 ||
      c.sweep_min_profiles > planecal::kSweepRecall || c.sweep_max_gap_us < 0 ||
      !NonNegative(c.max_time_offset_sigma_us)) {
    return false;
  }
  planecal::SessionConfig<float> s;
  s.motion_translation = static_cast<float>(c.motion_translation_mm);
  s.motion_rotation = static_cast<float>(c.motion_rotation_deg / kRadToDeg);
  s.max_pose_gap_us = c.max_pose_gap_us;
  s.max_speed = static_cast<float>(c.max_speed_mm_s);
  s.max_angular_speed = static_cast<float>(c.max_angular_speed_deg_s / kRadToDeg);
  s.motion_window_us = c.motion_window_us;
  switch (c.pose_noise) {
    case PLANECAL_POSE_NOISE_IGNORE: s.engine.pose_noise = planecal::PoseNoise::kIgnore; break;
    case PLANECAL_POSE_NOISE_ESTIMATE: s.engine.pose_noise = planecal::PoseNoise::kEstimate; break;
    case PLANECAL_POSE_NOISE_GIVEN: s.engine.pose_noise = planecal::PoseNoise::kGiven; break;
    default: return false;
  }
  s.engine.pose_sigma_translation = static_cast<float>(c.pose_sigma_mm);
  s.engine.pose_sigma_rotation = static_cast<float>(c.pose_sigma_deg / kRadToDeg);
  s.engine.max_rotation_sigma = static_cast<float>(c.max_rotation_sigma_deg / kRadToDeg);
  s.engine.max_translation_sigma = static_cast<float>(c.max_translation_sigma_mm);
  s.sweeps = c.sweeps == 1;
  s.sweep_min_speed = static_cast<float>(c.sweep_min_speed_mm_s);
  s.sweep_path_tolerance = static_cast<float>(c.sweep_path_tolerance_mm);
  s.sweep_speed_tolerance = static_cast<float>(c.sweep_speed_tolerance);
  s.sweep_min_profiles = c.sweep_min_profiles;
  s.sweep_max_gap_us = c.sweep_max_gap_us;
  s.engine.max_time_offset_sigma = static_cast<float>(c.max_time_offset_sigma_us * 1e-6);
  *out = s;
  return true;
}

}  // namespace

extern "C" {

size_t planecal_session_storage_size(void) { return sizeof(planecal_session); }

int planecal_default_config(planecal_config* config) {
  if (config == nullptr) return Code(Status::kBadInput);
  const planecal::SessionConfig<double> d;
  config->motion_translation_mm = d.motion_translation;
  config->motion_rotation_deg = d.motion_rotation * kRadToDeg;
  config->max_pose_gap_us = d.max_pose_gap_us;
  config->max_speed_mm_s = d.max_speed;
  config->max_angular_speed_deg_s = d.max_angular_speed * kRadToDeg;
  config->motion_window_us = d.motion_window_us;
  config->pose_noise = PLANECAL_POSE_NOISE_ESTIMATE;
  config->pose_sigma_mm = d.engine.pose_sigma_translation;
  config->pose_sigma_deg = d.engine.pose_sigma_rotation * kRadToDeg;
  config->max_rotation_sigma_deg = d.engine.max_rotation_sigma * kRadToDeg;
  config->max_translation_sigma_mm = d.engine.max_translation_sigma;
  config->sweeps = d.sweeps ? 1 : 0;
  config->sweep_min_speed_mm_s = d.sweep_min_speed;
  config->sweep_path_tolerance_mm = d.sweep_path_tolerance;
  config->sweep_speed_tolerance = d.sweep_speed_tolerance;
  config->sweep_min_profiles = static_cast<uint32_t>(d.sweep_min_profiles);
  config->sweep_max_gap_us = d.sweep_max_gap_us;
  config->max_time_offset_sigma_us = d.engine.max_time_offset_sigma * 1e6;
  return PLANECAL_OK;
}

int planecal_session_init_config(void* storage, size_t storage_size, const planecal_config* config,
                                 planecal_session** session) {
  planecal::SessionConfig<float> settings;
  if (storage == nullptr || session == nullptr || config == nullptr || storage_size < sizeof(planecal_session) ||
      reinterpret_cast<std::uintptr_t>(storage) % 8 != 0 || !ToSessionConfig(*config, &settings)) {
    return Code(Status::kBadInput);
  }
  if (settings.sweeps && !planecal::kSweepsCompiled) return Code(Status::kCapacityExceeded);
  *session = new (storage) planecal_session(settings);
  return PLANECAL_OK;
}

int planecal_session_init(void* storage, size_t storage_size, planecal_session** session) {
  planecal_config defaults;
  static_cast<void>(planecal_default_config(&defaults));  // cannot fail: non-null
  return planecal_session_init_config(storage, storage_size, &defaults, session);
}

int planecal_rebase(planecal_session* session) {
  if (session == nullptr) return Code(Status::kBadInput);
  return Code(session->session.Rebase());
}

int planecal_set_station(planecal_session* session, uint32_t id) {
  if (session == nullptr) return Code(Status::kBadInput);
  return Code(session->session.SetStation(id));
}

int planecal_add_pose(planecal_session* session, int64_t t_us, const double position_mm[3],
                      const double quaternion_wxyz[4]) {
  if (session == nullptr || position_mm == nullptr || quaternion_wxyz == nullptr) return Code(Status::kBadInput);
  planecal::Transform<float> pose;
  const Status made = TransformOf(position_mm, quaternion_wxyz, &pose);
  if (made != Status::kOk) return Code(made);
  return Code(session->session.AddPose(t_us, pose));
}

int planecal_set_kinematics(planecal_session* session, const double* dh_rows, size_t joints) {
  if (session == nullptr || dh_rows == nullptr) return Code(Status::kBadInput);
  if (joints > planecal::kMaxDhJoints) return Code(Status::kCapacityExceeded);
  planecal::DhJoint<float> table[planecal::kMaxDhJoints];
  for (size_t i = 0; i < joints; ++i) {
    table[i].a = static_cast<float>(dh_rows[4 * i]);
    table[i].alpha = static_cast<float>(dh_rows[4 * i + 1]);
    table[i].d = static_cast<float>(dh_rows[4 * i + 2]);
    table[i].theta_offset = static_cast<float>(dh_rows[4 * i + 3]);
  }
  return Code(session->session.SetKinematics(planecal::Span<const planecal::DhJoint<float>>(table, joints)));
}

int planecal_add_joints(planecal_session* session, int64_t t_us, const double* q_rad, size_t count) {
  if (session == nullptr || q_rad == nullptr || count > planecal::kMaxDhJoints) return Code(Status::kBadInput);
  float q[planecal::kMaxDhJoints];
  for (size_t i = 0; i < count; ++i) q[i] = static_cast<float>(q_rad[i]);
  return Code(session->session.AddJoints(t_us, planecal::Span<const float>(q, count)));
}

int planecal_add_profile(planecal_session* session, int64_t t_us, const planecal_point* points, size_t count) {
  if (session == nullptr || (points == nullptr && count > 0)) return Code(Status::kBadInput);
  // planecal_point and ProfilePoint<float> are the same two floats.
  const auto* p = reinterpret_cast<const planecal::ProfilePoint<float>*>(points);
  return Code(session->session.AddProfile(t_us, planecal::Span<const planecal::ProfilePoint<float>>(p, count)));
}

int planecal_solve(planecal_session* session, planecal_result* result) {
  if (session == nullptr || result == nullptr) return Code(Status::kBadInput);
  planecal::Calibration<float> cal;
  const Status st = session->session.Solve(&cal);
  if (st != Status::kOk && st != Status::kWeakGeometry && st != Status::kNotConverged &&
      st != Status::kInconsistentData) {
    return Code(st);
  }
  for (int i = 0; i < 9; ++i) result->rotation[i] = static_cast<double>(cal.flange_T_sensor.rotation(i / 3, i % 3));
  for (int i = 0; i < 3; ++i) {
    result->translation_mm[i] = static_cast<double>(cal.flange_T_sensor.translation(i));
    result->rotation_sigma_deg[i] = kRadToDeg * static_cast<double>(cal.rotation_sigma(i));
    result->translation_sigma_mm[i] = static_cast<double>(cal.translation_sigma(i));
  }
  result->residual_rms_mm = static_cast<double>(cal.residual_rms);
  result->captures = static_cast<uint32_t>(cal.captures);
  result->stations = static_cast<uint32_t>(cal.station_count);
  result->converged = cal.converged ? 1u : 0u;
  result->iterations = static_cast<uint32_t>(cal.iterations);
  for (int i = 0; i < 3; ++i) {
    result->weakest_rotation_axis[i] = static_cast<double>(cal.weakest_rotation_axis(i));
    result->weakest_translation_axis[i] = static_cast<double>(cal.weakest_translation_axis(i));
  }
  result->weakest_rotation_sigma_deg = kRadToDeg * static_cast<double>(cal.weakest_rotation_sigma);
  result->weakest_translation_sigma_mm = static_cast<double>(cal.weakest_translation_sigma);
  result->consistency = static_cast<double>(cal.consistency);
  result->stations_unused = static_cast<uint32_t>(cal.unused_station_count);
  result->sweeps = static_cast<uint32_t>(cal.sweeps);
  result->time_offset_us = 1e6 * static_cast<double>(cal.time_offset);
  result->time_offset_sigma_us = 1e6 * static_cast<double>(cal.time_offset_sigma);
  result->time_offset_weak = cal.time_offset_weak ? 1u : 0u;
  return Code(st);
}

int planecal_predict(const planecal_session* session, const double position_mm[3], const double quaternion_wxyz[4],
                     planecal_prediction* prediction) {
  if (session == nullptr || position_mm == nullptr || quaternion_wxyz == nullptr || prediction == nullptr) {
    return Code(Status::kBadInput);
  }
  planecal::Transform<float> nominal;
  const Status made = TransformOf(position_mm, quaternion_wxyz, &nominal);
  if (made != Status::kOk) return Code(made);
  planecal::Prediction<float> p;
  const Status st = session->session.Predict(nominal, &p);
  if (st != Status::kOk) return Code(st);
  for (int i = 0; i < 3; ++i) {
    prediction->rotation_sigma_deg[i] = kRadToDeg * static_cast<double>(p.rotation_sigma(i));
    prediction->translation_sigma_mm[i] = static_cast<double>(p.translation_sigma(i));
    prediction->weakest_rotation_axis[i] = static_cast<double>(p.weakest_rotation_axis(i));
    prediction->weakest_translation_axis[i] = static_cast<double>(p.weakest_translation_axis(i));
  }
  prediction->weakest_rotation_sigma_deg = kRadToDeg * static_cast<double>(p.weakest_rotation_sigma);
  prediction->weakest_translation_sigma_mm = static_cast<double>(p.weakest_translation_sigma);
  prediction->undetermined = static_cast<uint32_t>(p.undetermined);
  prediction->captures = static_cast<uint32_t>(p.captures);
  prediction->stations = static_cast<uint32_t>(p.stations);
  return PLANECAL_OK;
}

int planecal_counts(const planecal_session* session, size_t* used, size_t* rejected) {
  if (session == nullptr) return Code(Status::kBadInput);
  if (used != nullptr) *used = session->session.counts().used;
  if (rejected != nullptr) *rejected = session->session.counts().rejected;
  return PLANECAL_OK;
}

const char* planecal_status_name(int status) {
  if (status < 0 || status > PLANECAL_AMBIGUOUS) return "unknown";
  return planecal::StatusName(static_cast<Status>(status));
}

}  // extern "C"
