// Target test runner: runs every registered PTEST and reports
// "N passed, N failed"; the exit status reaches the shell by semihosting.
#include <cstdio>

#include "planecal_port/cortex_m.h"
#include "ptest.h"

namespace ptest {
namespace {
TestCase* g_first = nullptr;
TestCase* g_last = nullptr;
bool g_failed = false;
}  // namespace

void Register(TestCase* test) {
  if (g_last == nullptr) {
    g_first = test;
  } else {
    g_last->next = test;
  }
  g_last = test;
}

void Fail(const char* file, int line, const char* what) {
  g_failed = true;
  std::printf("%s:%d: Failure: %s\n", file, line, what);
}

void FailNear(const char* file, int line, const char* what, double a, double b, double tol) {
  g_failed = true;
  std::printf("%s:%d: Failure: %s (%.9g vs %.9g, tolerance %.3g)\n", file, line, what, a, b, tol);
}

}  // namespace ptest

// An image may run a share of the tests (the build links the same test
// objects into PTEST_SHARDS images, which QEMU runs side by side). Test k
// goes to shard (k + k / PTEST_SHARDS) mod PTEST_SHARDS: each run of
// PTEST_SHARDS consecutive tests is dealt out once, rotated by one from the
// run before, so a test's float and double twins (registered one after the
// other; double costs far more on an M4F) do not all land in one shard.
#ifndef PTEST_SHARDS
#define PTEST_SHARDS 1
#define PTEST_SHARD 0
#endif
static_assert(PTEST_SHARD >= 0 && PTEST_SHARD < PTEST_SHARDS, "PTEST_SHARD must be in [0, PTEST_SHARDS)");

int main() {
  int passed = 0;
  int failed = 0;
  int place = 0;
  std::printf("shard %d of %d\n", PTEST_SHARD + 1, PTEST_SHARDS);
  for (ptest::TestCase* t = ptest::g_first; t != nullptr; t = t->next, ++place) {
    if ((place + place / PTEST_SHARDS) % PTEST_SHARDS != PTEST_SHARD) {
      continue;
    }
    std::printf("[ RUN      ] %s.%s\n", t->suite, t->name);
    ptest::g_failed = false;
    t->function();
    if (ptest::g_failed) {
      ++failed;
      std::printf("[  FAILED  ] %s.%s\n", t->suite, t->name);
    } else {
      ++passed;
      std::printf("[       OK ] %s.%s\n", t->suite, t->name);
    }
  }
  std::printf("stack high-water: %u of %u bytes\n",
              static_cast<unsigned>(planecal::port::StackHighWaterBytes()),
              static_cast<unsigned>(planecal::port::StackSizeBytes()));
  std::printf("%d passed, %d failed\n", passed, failed);
  return failed == 0 ? 0 : 1;
}
