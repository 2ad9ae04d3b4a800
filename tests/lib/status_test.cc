// Status names match the contract's error codes.
#include "planecal/status.h"

#include <cstring>

#include "ptest.h"

namespace planecal {

PTEST(Status, ContractNames) {
  PEXPECT_EQ(std::strcmp(StatusName(Status::kOk), "ok"), 0);
  PEXPECT_EQ(std::strcmp(StatusName(Status::kBadInput), "bad_input"), 0);
  PEXPECT_EQ(std::strcmp(StatusName(Status::kTooFewProfiles), "too_few_profiles"), 0);
  PEXPECT_EQ(std::strcmp(StatusName(Status::kDegenerateTranslations), "degenerate_translations"), 0);
  PEXPECT_EQ(std::strcmp(StatusName(Status::kDegenerateOrientations), "degenerate_orientations"), 0);
  PEXPECT_EQ(std::strcmp(StatusName(Status::kDegenerateRotations), "degenerate_rotations"), 0);
  PEXPECT_EQ(std::strcmp(StatusName(Status::kCapacityExceeded), "capacity_exceeded"), 0);
}

PTEST(Status, ResultCarriesValueOrStatus) {
  const Result<int> good(42);
  PEXPECT_TRUE(good.ok());
  PEXPECT_EQ(good.value(), 42);
  const Result<int> bad(Status::kBadInput);
  PEXPECT_FALSE(bad.ok());
  PEXPECT_EQ(bad.status(), Status::kBadInput);
}

}  // namespace planecal
