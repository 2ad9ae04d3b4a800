// PLANECAL_ASSERT: for programmer errors only, never for data or device errors.
//
// The handler is a link-time backend: each port (port/host, port/cortex_m)
// defines planecal_assert_failed. It must not return.
#pragma once

extern "C" [[noreturn]] void planecal_assert_failed(const char* file, int line, const char* expr);

#define PLANECAL_ASSERT(cond) \
  ((cond) ? static_cast<void>(0) : planecal_assert_failed(__FILE__, __LINE__, #cond))
