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

int main() {
  int passed = 0;
  int failed = 0;
  for (ptest::TestCase* t = ptest::g_first; t != nullptr; t = t->next) {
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
