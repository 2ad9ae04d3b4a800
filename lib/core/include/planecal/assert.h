/// \file
/// PLANECAL_ASSERT: for programmer errors only, never for data or device errors.
///
/// The handler is a link-time backend: each port (port/host, port/cortex_m)
/// defines planecal_assert_failed. It must not return.
#pragma once

#include "planecal/config.h"

/// The port's assertion handler: reports file, line and the failed
/// expression and never returns (host: abort; Cortex-M: semihosting exit).
extern "C" [[noreturn]] void planecal_assert_failed(const char* file, int line, const char* expr);

/// Calls planecal_assert_failed when cond is false (in every build type).
#define PLANECAL_ASSERT(cond) \
  ((cond) ? static_cast<void>(0) : planecal_assert_failed(__FILE__, __LINE__, #cond))

// PLANECAL_DEBUG_ASSERT(cond): PLANECAL_ASSERT when PLANECAL_DEBUG_ASSERTS
// (config.h) is 1, nothing otherwise.
#if PLANECAL_DEBUG_ASSERTS
/// PLANECAL_ASSERT(cond) in debug builds, nothing in release builds.
#define PLANECAL_DEBUG_ASSERT(cond) PLANECAL_ASSERT(cond)
#else
/// PLANECAL_ASSERT(cond) in debug builds, nothing in release builds.
#define PLANECAL_DEBUG_ASSERT(cond) static_cast<void>(0)
#endif
