// The value types' preconditions: Result and Span assert on misuse in
// debug builds (death tests; the release build compiles the checks out and
// only the well-defined uses are run), and Result::value_or.
#include <gtest/gtest.h>

#include "planecal/line_fit.h"
#include "planecal/span.h"
#include "planecal/status.h"

namespace planecal {
namespace {

TEST(Result, ValueOrGivesTheValueOrTheFallback) {
  const Result<int> good(7);
  const Result<int> bad(Status::kBadInput);
  EXPECT_EQ(good.value_or(3), 7);
  EXPECT_EQ(bad.value_or(3), 3);
  EXPECT_EQ(bad.status(), Status::kBadInput);
}

TEST(Span, SubspanAndFirstWithinBounds) {
  int a[5] = {0, 1, 2, 3, 4};
  const Span<int> s(a);
  EXPECT_EQ(s.subspan(2).size(), 3u);
  EXPECT_EQ(s.subspan(2)[0], 2);
  EXPECT_EQ(s.subspan(5).size(), 0u);
  EXPECT_EQ(s.subspan(1, 4).size(), 4u);
  EXPECT_EQ(s.first(2)[1], 1);
  const Span<const int> c = s;  // adding const converts
  EXPECT_EQ(c.data(), a);
}

#if PLANECAL_DEBUG_ASSERTS
TEST(ResultDeathTest, ValueOfAFailedResultAsserts) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  const Result<int> bad(Status::kBadInput);
  EXPECT_DEATH(static_cast<void>(bad.value()), "ok\\(\\)");
  EXPECT_DEATH(static_cast<void>(*bad), "ok\\(\\)");
  const Result<LineEstimate<double>> no_line(Status::kTooFewPoints);
  EXPECT_DEATH(static_cast<void>(no_line->residual_variance), "ok\\(\\)");
}

TEST(ResultDeathTest, AFailedResultFromOkAsserts) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  EXPECT_DEATH(static_cast<void>(Result<int>(Status::kOk)), "status != Status::kOk");
}

TEST(SpanDeathTest, OutOfRangeSubspanAndIndexAssert) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  int a[5] = {};
  const Span<int> s(a);
  EXPECT_DEATH(static_cast<void>(s.subspan(6)), "offset <= size_");
  EXPECT_DEATH(static_cast<void>(s.subspan(3, 3)), "count <= size_ - offset");
  EXPECT_DEATH(static_cast<void>(s[5]), "i < size_");
}
#endif

}  // namespace
}  // namespace planecal
