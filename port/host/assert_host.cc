// Host backend of PLANECAL_ASSERT: report on stderr and abort.
#include <cstdio>
#include <cstdlib>

#include "planecal/assert.h"

extern "C" void planecal_assert_failed(const char* file, int line, const char* expr) {
  std::fprintf(stderr, "planecal assertion failed: %s at %s:%d\n", expr, file, line);
  std::abort();
}
