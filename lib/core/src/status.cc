// Names of the status codes, as the contract spells them.
#include "planecal/status.h"

namespace planecal {

const char* StatusName(Status status) {
  switch (status) {
    case Status::kOk: return "ok";
    case Status::kBadInput: return "bad_input";
    case Status::kTooFewPoints: return "too_few_points";
    case Status::kTooFewInliers: return "too_few_inliers";
    case Status::kTooFewProfiles: return "too_few_profiles";
    case Status::kDegenerateTranslations: return "degenerate_translations";
    case Status::kDegenerateOrientations: return "degenerate_orientations";
    case Status::kDegenerateRotations: return "degenerate_rotations";
    case Status::kCapacityExceeded: return "capacity_exceeded";
    case Status::kNotConverged: return "not_converged";
    case Status::kDeviceError: return "device_error";
    case Status::kUnavailable: return "unavailable";
    case Status::kNotFound: return "not_found";
    case Status::kWeakGeometry: return "weak_geometry";
    case Status::kInconsistentData: return "inconsistent_data";
    case Status::kAmbiguous: return "ambiguous";
  }
  return "unknown";
}

}  // namespace planecal
