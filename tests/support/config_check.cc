// Compiled (never linked) by the config_* tests. Every range check of a
// compile-time setting is a static_assert in planecal/config.h, so a
// config_rejects_* case compiles that header alone (PLANECAL_CONFIG_ONLY:
// a tenth of a second, against seconds for the Eigen headers behind the
// session); config_defaults_compile compiles the session too, whose
// workspace checks its storage against the settings.
#include "planecal/config.h"
#ifndef PLANECAL_CONFIG_ONLY
#include "planecal/session.h"
#endif

int planecal_config_check() { return static_cast<int>(planecal::kMaxCaptures + planecal::kPoseHistory); }
