// The C interface over Session<float>.
#include "planecal/planecal_c.h"

#include <cmath>
#include <cstdint>
#include <new>

#include "planecal/session.h"

#ifndef PLANECAL_C_PENDING_PROFILES
#define PLANECAL_C_PENDING_PROFILES 32  // profiles that may wait for their later pose sample
#endif

struct planecal_session {
  planecal::Session<float> session;
  planecal::PendingProfile<float> pending[PLANECAL_C_PENDING_PROFILES];
  explicit planecal_session(int) : session(planecal::Span<planecal::PendingProfile<float>>(pending)) {}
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

}  // namespace

extern "C" {

size_t planecal_session_storage_size(void) { return sizeof(planecal_session); }

int planecal_session_init(void* storage, size_t storage_size, planecal_session** session) {
  if (storage == nullptr || session == nullptr || storage_size < sizeof(planecal_session) ||
      reinterpret_cast<std::uintptr_t>(storage) % 8 != 0) {
    return Code(Status::kBadInput);
  }
  *session = new (storage) planecal_session(0);
  return PLANECAL_OK;
}

int planecal_set_station(planecal_session* session, uint32_t id) {
  if (session == nullptr) return Code(Status::kBadInput);
  return Code(session->session.SetStation(id));
}

int planecal_add_pose(planecal_session* session, int64_t t_us, const double position_mm[3],
                      const double quaternion_wxyz[4]) {
  if (session == nullptr || position_mm == nullptr || quaternion_wxyz == nullptr) return Code(Status::kBadInput);
  const planecal::Result<planecal::Quat<double>> q = planecal::QuaternionFromWxyz<double>(
      quaternion_wxyz[0], quaternion_wxyz[1], quaternion_wxyz[2], quaternion_wxyz[3]);
  if (!q.ok()) return Code(q.status());
  planecal::Transform<float> pose;
  pose.rotation = q->toRotationMatrix().cast<float>();
  pose.translation = planecal::Vec3<double>(position_mm[0], position_mm[1], position_mm[2]).cast<float>();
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
  if (st != Status::kOk) return Code(st);
  constexpr double kRadToDeg = 57.29577951308232;
  for (int i = 0; i < 9; ++i) result->rotation[i] = static_cast<double>(cal.flange_T_sensor.rotation(i / 3, i % 3));
  for (int i = 0; i < 3; ++i) {
    result->translation_mm[i] = static_cast<double>(cal.flange_T_sensor.translation(i));
    result->rotation_sigma_deg[i] = kRadToDeg * static_cast<double>(cal.rotation_sigma(i));
    result->translation_sigma_mm[i] = static_cast<double>(cal.translation_sigma(i));
  }
  result->residual_rms_mm = static_cast<double>(cal.residual_rms);
  result->captures = static_cast<uint32_t>(cal.captures);
  result->stations = static_cast<uint32_t>(cal.station_count);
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
