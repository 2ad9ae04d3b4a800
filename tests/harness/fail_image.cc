// Harness self-test: a target test that fails must turn ctest red.
#include "ptest.h"

PTEST(Harness, DeliberateFailure) { PEXPECT_EQ(1 + 1, 3); }
