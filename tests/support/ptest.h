// One set of test sources for host and target: these macros map to
// GoogleTest on the host and to a small static registry on Cortex-M.
#pragma once

#if defined(PTEST_HOST)

#include <gtest/gtest.h>

#include <ostream>

#include "planecal/status.h"

namespace planecal {
inline void PrintTo(Status status, std::ostream* os) { *os << StatusName(status); }
}  // namespace planecal

#define PTEST(suite, name) TEST(suite, name)
#define PEXPECT_TRUE(c) EXPECT_TRUE(c)
#define PEXPECT_FALSE(c) EXPECT_FALSE(c)
#define PEXPECT_EQ(a, b) EXPECT_EQ(a, b)
#define PEXPECT_NE(a, b) EXPECT_NE(a, b)
#define PEXPECT_LT(a, b) EXPECT_LT(a, b)
#define PEXPECT_LE(a, b) EXPECT_LE(a, b)
#define PEXPECT_GT(a, b) EXPECT_GT(a, b)
#define PEXPECT_GE(a, b) EXPECT_GE(a, b)
#define PEXPECT_NEAR(a, b, tol) EXPECT_NEAR(a, b, tol)
#define PASSERT_TRUE(c) ASSERT_TRUE(c)

#else  // target

namespace ptest {

struct TestCase {
  const char* suite;
  const char* name;
  void (*function)();
  TestCase* next;
};

// Appends a test to the registry (called from static registrars).
void Register(TestCase* test);
// Marks the running test failed and prints where and what.
void Fail(const char* file, int line, const char* what);
void FailNear(const char* file, int line, const char* what, double a, double b, double tol);

struct Registrar {
  Registrar(TestCase* test) { Register(test); }
};

}  // namespace ptest

#define PTEST_CONCAT2(a, b) a##b
#define PTEST_CONCAT(a, b) PTEST_CONCAT2(a, b)
#define PTEST(suite, name)                                                                   \
  static void ptest_##suite##_##name();                                                      \
  static ::ptest::TestCase ptest_case_##suite##_##name = {#suite, #name, &ptest_##suite##_##name, \
                                                          nullptr};                          \
  static ::ptest::Registrar ptest_registrar_##suite##_##name(&ptest_case_##suite##_##name);  \
  static void ptest_##suite##_##name()

#define PTEST_CHECK(cond, text) \
  do {                          \
    if (!(cond)) ::ptest::Fail(__FILE__, __LINE__, text); \
  } while (0)
#define PEXPECT_TRUE(c) PTEST_CHECK((c), #c)
#define PEXPECT_FALSE(c) PTEST_CHECK(!(c), "!(" #c ")")
#define PEXPECT_EQ(a, b) PTEST_CHECK((a) == (b), #a " == " #b)
#define PEXPECT_NE(a, b) PTEST_CHECK((a) != (b), #a " != " #b)
#define PEXPECT_LT(a, b) PTEST_CHECK((a) < (b), #a " < " #b)
#define PEXPECT_LE(a, b) PTEST_CHECK((a) <= (b), #a " <= " #b)
#define PEXPECT_GT(a, b) PTEST_CHECK((a) > (b), #a " > " #b)
#define PEXPECT_GE(a, b) PTEST_CHECK((a) >= (b), #a " >= " #b)
#define PEXPECT_NEAR(a, b, tol)                                                              \
  do {                                                                                       \
    const double ptest_a = static_cast<double>(a);                                           \
    const double ptest_b = static_cast<double>(b);                                           \
    const double ptest_t = static_cast<double>(tol);                                         \
    const double ptest_d = ptest_a > ptest_b ? ptest_a - ptest_b : ptest_b - ptest_a;        \
    if (!(ptest_d <= ptest_t))                                                               \
      ::ptest::FailNear(__FILE__, __LINE__, #a " ~ " #b, ptest_a, ptest_b, ptest_t);         \
  } while (0)
#define PASSERT_TRUE(c)                           \
  do {                                            \
    if (!(c)) {                                   \
      ::ptest::Fail(__FILE__, __LINE__, #c);      \
      return;                                     \
    }                                             \
  } while (0)

#endif
