/// \file
/// Compile-time capacities and tolerances: the one place a firmware sets them.
///
/// Override any of these with a -D definition on the planecal target (the same
/// value in every translation unit). Running out of a capacity at run time is
/// Status::kCapacityExceeded, never an overflow.
#pragma once

#include <cstddef>

#ifndef PLANECAL_MAX_CAPTURES
#if defined(__ARM_ARCH_PROFILE) && __ARM_ARCH_PROFILE == 'M'
#define PLANECAL_MAX_CAPTURES 128  ///< captures (one flange pose at one station); 256 on a host
#else
#define PLANECAL_MAX_CAPTURES 256  ///< captures (one flange pose at one station); 128 on a Cortex-M
#endif
#endif
#ifndef PLANECAL_MAX_SWEEPS
#if defined(__ARM_ARCH_PROFILE) && __ARM_ARCH_PROFILE == 'M'
#define PLANECAL_MAX_SWEEPS 0  ///< of the captures, how many may be sweeps (constant-velocity moves); 64 on a host; 0 (a Cortex-M's default) compiles calibration from motion out
#else
#define PLANECAL_MAX_SWEEPS 64  ///< of the captures, how many may be sweeps (constant-velocity moves); 0 on a Cortex-M, which compiles calibration from motion out
#endif
#endif
#ifndef PLANECAL_MAX_STATIONS
#define PLANECAL_MAX_STATIONS 16  ///< plate placements
#endif
#ifndef PLANECAL_MAX_DH_JOINTS
#define PLANECAL_MAX_DH_JOINTS 7  ///< joints of a DH pose feed (contract: at most 7)
#endif
#ifndef PLANECAL_POSE_HISTORY
#if defined(__ARM_ARCH_PROFILE) && __ARM_ARCH_PROFILE == 'M' && PLANECAL_MAX_SWEEPS > 0
#define PLANECAL_POSE_HISTORY 32  ///< pose samples a session keeps for profiles that arrive late and for the sweeps' still test (12 ms either side of a profile: 25 samples of a 1 kHz feed); 16 on a Cortex-M without sweeps, 64 on a host
#elif defined(__ARM_ARCH_PROFILE) && __ARM_ARCH_PROFILE == 'M'
#define PLANECAL_POSE_HISTORY 16  ///< pose samples a session keeps for profiles that arrive late (32 on a Cortex-M with sweeps, 64 on a host)
#else
#define PLANECAL_POSE_HISTORY 64  ///< pose samples a session keeps for profiles that arrive late (16 on a Cortex-M, 32 with sweeps)
#endif
#endif
#ifndef PLANECAL_C_PENDING_PROFILES
#define PLANECAL_C_PENDING_PROFILES 32  ///< profiles a C API session holds while they wait for their later pose sample
#endif
#ifndef PLANECAL_MAX_PROFILE_POINTS
#define PLANECAL_MAX_PROFILE_POINTS 4096  ///< points in one profile
#endif

namespace planecal {

inline constexpr std::size_t kMaxCaptures = PLANECAL_MAX_CAPTURES;            ///< see PLANECAL_MAX_CAPTURES
inline constexpr std::size_t kMaxStations = PLANECAL_MAX_STATIONS;            ///< see PLANECAL_MAX_STATIONS
inline constexpr std::size_t kMaxSweeps = PLANECAL_MAX_SWEEPS;                ///< see PLANECAL_MAX_SWEEPS
inline constexpr std::size_t kMaxDhJoints = PLANECAL_MAX_DH_JOINTS;           ///< see PLANECAL_MAX_DH_JOINTS
inline constexpr std::size_t kPoseHistory = PLANECAL_POSE_HISTORY;            ///< see PLANECAL_POSE_HISTORY
inline constexpr std::size_t kMaxProfilePoints = PLANECAL_MAX_PROFILE_POINTS;  ///< see PLANECAL_MAX_PROFILE_POINTS
inline constexpr std::size_t kCPendingProfiles = PLANECAL_C_PENDING_PROFILES;  ///< see PLANECAL_C_PENDING_PROFILES

static_assert(kMaxCaptures >= 6 && kMaxCaptures <= 65535,
              "PLANECAL_MAX_CAPTURES must be in [6, 65535]: a calibration needs at least six captures");
static_assert(kMaxSweeps <= kMaxCaptures, "PLANECAL_MAX_SWEEPS must be in [0, PLANECAL_MAX_CAPTURES]");
/// Calibration from motion compiled in (PLANECAL_MAX_SWEEPS > 0). Without
/// it, Engine::AddSweep and a session configured with sweeps return
/// Status::kCapacityExceeded, and the time offset's code and storage are
/// left out of the image.
inline constexpr bool kSweepsCompiled = kMaxSweeps > 0;
/// Length of the arrays kept per sweep (one unused slot when compiled out).
inline constexpr std::size_t kSweepSlots = kSweepsCompiled ? kMaxSweeps : 1;
static_assert(kMaxStations >= 1 && kMaxStations <= 255, "PLANECAL_MAX_STATIONS must be in [1, 255]");
static_assert(kMaxStations <= kMaxCaptures, "PLANECAL_MAX_STATIONS cannot exceed PLANECAL_MAX_CAPTURES");
static_assert(kMaxDhJoints >= 1 && kMaxDhJoints <= 7, "PLANECAL_MAX_DH_JOINTS must be in [1, 7]");
static_assert(kPoseHistory >= 2 && kPoseHistory <= 1024, "PLANECAL_POSE_HISTORY must be in [2, 1024]");
static_assert(kCPendingProfiles >= 1 && kCPendingProfiles <= 4096, "PLANECAL_C_PENDING_PROFILES must be in [1, 4096]");
static_assert(kMaxProfilePoints >= 8 && kMaxProfilePoints <= 65535,
              "PLANECAL_MAX_PROFILE_POINTS must be in [8, 65535]");

}  // namespace planecal

// Robust line fit: points drawn from a profile for the consensus search, and
// the number of line hypotheses tried. The work is bounded by their product.
#ifndef PLANECAL_ROBUST_SUBSAMPLE
#define PLANECAL_ROBUST_SUBSAMPLE 128  ///< points of a profile the consensus search draws
#endif
#ifndef PLANECAL_ROBUST_HYPOTHESES
#define PLANECAL_ROBUST_HYPOTHESES 32  ///< line hypotheses the consensus search tries
#endif

namespace planecal {
inline constexpr std::size_t kRobustSubsample = PLANECAL_ROBUST_SUBSAMPLE;    ///< see PLANECAL_ROBUST_SUBSAMPLE
inline constexpr std::size_t kRobustHypotheses = PLANECAL_ROBUST_HYPOTHESES;  ///< see PLANECAL_ROBUST_HYPOTHESES
static_assert(kRobustSubsample >= 16 && kRobustSubsample <= 1024, "PLANECAL_ROBUST_SUBSAMPLE must be in [16, 1024]");
static_assert(kRobustHypotheses >= 4 && kRobustHypotheses <= 1024, "PLANECAL_ROBUST_HYPOTHESES must be in [4, 1024]");
}  // namespace planecal

// Debug assertions: the preconditions of the small value types (Span's
// bounds, Result's value) checked by PLANECAL_DEBUG_ASSERT. On in builds
// without NDEBUG (the host's debug and sanitizer builds), off otherwise, so
// they cost no flash in a release firmware. Define PLANECAL_DEBUG_ASSERTS=1
// to keep them in an NDEBUG build, 0 to drop them from a debug one.
#ifndef PLANECAL_DEBUG_ASSERTS
#ifdef NDEBUG
#define PLANECAL_DEBUG_ASSERTS 0  ///< 1: PLANECAL_DEBUG_ASSERT checks (default without NDEBUG)
#else
#define PLANECAL_DEBUG_ASSERTS 1  ///< 1: PLANECAL_DEBUG_ASSERT checks (default without NDEBUG)
#endif
#endif
