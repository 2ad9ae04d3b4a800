// Compiled (never linked) by the config_* tests: includes every header that
// checks a compile-time setting, so an impossible value stops here.
#include "planecal/config.h"
#include "planecal/session.h"

int planecal_config_check() { return static_cast<int>(planecal::kMaxCaptures + planecal::kPoseHistory); }
