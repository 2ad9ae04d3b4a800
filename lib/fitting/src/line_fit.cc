// Streaming robust line fit: moment kernels, TLS, consensus search, gating.
#include "planecal/line_fit.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>
#if defined(__ARM_FEATURE_SAT) || defined(__ARM_FEATURE_SIMD32)
#include <arm_acle.h>
#endif

#include "planecal/scalar.h"
#include "small_matrix.h"

namespace planecal {
namespace {

// Sums over one pass, relative to a reference point (x0, z0) and in the
// frame of unit axis (c, s): u = c dx + s dz, v = c dz - s dx.
template <typename S>
struct FrameSums {
  S valid = S(0);
  S count = S(0);  // points that passed the gate
  S su = S(0), sv = S(0), suu = S(0), suv = S(0), svv = S(0);
};

// On an x86-64 host the kernel is compiled three times, for AVX-512, AVX2
// and the baseline (SSE2), and the loader picks the widest the processor
// has (GCC's and clang's target_clones; an ifunc, so ELF only). The lanes
// change the order of the additions, so float sums differ in their last
// bits between processors, as they do between the host and a Cortex-M.
// Define PLANECAL_NO_MULTIVERSION for the baseline everywhere.
#if defined(__x86_64__) && defined(__ELF__) && defined(__linux__) && !defined(PLANECAL_NO_MULTIVERSION)
#define PLANECAL_WIDE_VECTORS __attribute__((target_clones("avx512f", "avx2", "default")))
#define PLANECAL_SELECT_BY_BISECTION 1
#else
#define PLANECAL_WIDE_VECTORS
#endif

// The consensus search's residuals: floats for the host's SIMD search over
// buckets; elsewhere their bit patterns (non-negative floats order as
// their bits, and NaN's lie above +inf's), which a Cortex-M compares and
// selects in its integer registers: its float compare takes a transfer of
// the flags besides.
#if defined(PLANECAL_SELECT_BY_BISECTION)
using Residual = float;
#else
using Residual = std::uint32_t;
#endif

// A float's bit pattern, and back.
std::uint32_t BitsOf(float value) {
  std::uint32_t bits = 0;
  std::memcpy(&bits, &value, sizeof bits);
  return bits;
}
float FloatOf(std::uint32_t bits) {
  float value = 0.0f;
  std::memcpy(&value, &bits, sizeof value);
  return value;
}
#if !defined(PLANECAL_SELECT_BY_BISECTION)  // (the host's SIMD path tests floats as floats)
// +inf's bits shifted left by one, past the sign: a float's shifted bits
// lie below it exactly when the float is finite.
constexpr std::uint32_t kInfShifted = 0xFF000000u;
#endif

#if defined(__ARM_ARCH_PROFILE) && (__ARM_ARCH_PROFILE == 'M') && defined(__thumb2__) && defined(__ARM_FP) && \
    ((__ARM_FP & 4) != 0) && !defined(PLANECAL_NO_ARM_ASM)
// A Cortex-M4F/M7's kAlongX pass over whole groups of four points, p to
// stop (a multiple of four points apart), in assembly: the same operations
// in the same order as take() below for each accumulator, so the same
// sums to the bit, in fewer instructions than GCC makes of it (12 an
// inlier and 10 a point off the band, against 15 and 13):
// - one VLDM loads four points, where GCC loads each coordinate apart;
// - the gate compares |v| < band on the integers: v's bits shifted left
//   by one (the sign dropped) against band's, one compare with a shifted
//   operand and a branch, against an absolute value, a float compare, the
//   flags' transfer and a branch. Both order the same for any v (a NaN's
//   shifted bits lie above +inf's: off the band, as its float compare is)
//   with band positive, +inf included; a band that is not positive (or
//   NaN) compares as 0, below every v, as its float compare does;
// - a point off the band is counted twice in one word by one ADC: 1 in
//   the high half, and in the low half the carry of a compare of v's
//   shifted bits with those of the largest finite float, 1 when v is
//   finite. Points without a return (NaN) are so counted as they come,
//   not by a second pass over their block. A block (256 points) fits
//   either half.
#define PLANECAL_ARM_FP_ASM 1
#define PLANECAL_ALONG_X_POINT(X, Z, OUT, BACK)          \
  "vsub.f32 " X ", " X ", %[x0]\n\t"                     \
  "vsub.f32 " Z ", " Z ", %[z0]\n\t"                     \
  "vnmul.f32 s8, " X ", %[s]\n\t"                        \
  "vfma.f32 s8, %[c], " Z "\n\t"                         \
  "vmov %[bits], s8\n\t"                                 \
  "cmp.w %[band2], %[bits], lsl #1\n\t"                  \
  "bls " OUT "f\n\t"                                     \
  "vfma.f32 %[svv], s8, s8\n\t"                          \
  "vfma.f32 %[sxx], " X ", " X "\n\t"                    \
  "vfma.f32 %[sxv], " X ", s8\n\t"                       \
  "vadd.f32 %[sv], %[sv], s8\n\t"                        \
  "vadd.f32 %[sx], %[sx], " X "\n"                       \
  BACK ":\n\t"
#define PLANECAL_ALONG_X_OFF(OUT, BACK)                  \
  OUT ":\n\t"                                            \
  "cmp.w %[finite2], %[bits], lsl #1\n\t"                \
  "adc.w %[off], %[off], #65536\n\t"                     \
  "b " BACK "b\n\t"
// Adds the points off the band to *off_band and those of them that are
// finite (v, not only the coordinates) to *off_finite.
[[gnu::always_inline]] inline void AlongXPassAsm(const float* p, const float* stop, float x0, float z0, float c,
                                                 float s, float band, float* sv, float* svv, float* sx, float* sxx,
                                                 float* sxv, std::uint32_t* off_band, std::uint32_t* off_finite) {
  const std::uint32_t band2 = band > 0.0f ? BitsOf(band) << 1 : 0u;
  std::uint32_t bits = 0;
  float a_sv = *sv, a_svv = *svv, a_sx = *sx, a_sxx = *sxx, a_sxv = *sxv;
  std::uint32_t off = 0;  // off the band: all in the high half, the finite in the low
  const std::uint32_t finite2 = kInfShifted - 1u;  // the largest finite float's bits shifted left by one
  __asm__(
      "cmp %[p], %[stop]\n\t"
      "beq 9f\n"
      "1:\n\t"
      "vldmia %[p]!, {s0-s7}\n\t"
      PLANECAL_ALONG_X_POINT("s0", "s1", "11", "21")
      PLANECAL_ALONG_X_POINT("s2", "s3", "12", "22")
      PLANECAL_ALONG_X_POINT("s4", "s5", "13", "23")
      PLANECAL_ALONG_X_POINT("s6", "s7", "14", "24")
      "cmp %[p], %[stop]\n\t"
      "bne 1b\n\t"
      "b 9f\n\t"
      PLANECAL_ALONG_X_OFF("11", "21")
      PLANECAL_ALONG_X_OFF("12", "22")
      PLANECAL_ALONG_X_OFF("13", "23")
      PLANECAL_ALONG_X_OFF("14", "24")
      "9:\n\t"
      : [p] "+r"(p), [bits] "=&r"(bits), [off] "+r"(off), [sv] "+t"(a_sv), [svv] "+t"(a_svv), [sx] "+t"(a_sx),
        [sxx] "+t"(a_sxx), [sxv] "+t"(a_sxv)
      : [stop] "r"(stop), [band2] "r"(band2), [finite2] "r"(finite2), [x0] "t"(x0), [z0] "t"(z0), [c] "t"(c),
        [s] "t"(s)
      : "s0", "s1", "s2", "s3", "s4", "s5", "s6", "s7", "s8", "cc", "memory");
  *sv = a_sv;
  *svv = a_svv;
  *sx = a_sx;
  *sxx = a_sxx;
  *sxv = a_sxv;
  *off_band += off >> 16;
  *off_finite += off & 0xFFFFu;
}
#undef PLANECAL_ALONG_X_POINT
#undef PLANECAL_ALONG_X_OFF
#endif

// The hot loop. Points are valid when both coordinates are finite; they pass
// when also |nx dx + nz dz| < band. Branch-free, and the sums are declared
// a SIMD reduction (OpenMP simd, -fopenmp-simd: no runtime) so the compiler
// may keep one partial sum per vector lane: without it the strict order of
// the additions forbids vectorising. Blocks of kBlock points are summed
// apart and then added, so float rounding grows with the block, not the
// profile, also on a core without SIMD.
//
// A point is valid when its distance from the gate is finite: both
// coordinates finite (a coefficient times an infinity or NaN is not), barring
// a difference that overflows float's range, which counts as not finite.
//
// The gate: any line (kAny); the frame's v axis (nx = -s, nz = c: kFrame
// and kAlongX), so the distance is v and is not computed twice.
enum class Gate { kAny, kFrame, kAlongX };

template <typename S, Gate kGate>
[[gnu::always_inline]] inline FrameSums<S> AccumulateFrameKernel(const ProfilePoint<S>* points, std::size_t n, S x0,
                                                                S z0, S c, S s, S nx, S nz, S band) {
  constexpr S kInf = std::numeric_limits<S>::infinity();
  // The gate's distance of (dx, dz), given its frame coordinate v0.
  const auto gate_distance = [nx, nz](S dx, S dz, S v0) __attribute__((always_inline)) {
    return std::abs(kGate == Gate::kAny ? nx * dx + nz * dz : v0);
  };
#if defined(PLANECAL_SELECT_BY_BISECTION)
  constexpr std::size_t kBlock = 1024;  // 64 points a lane of AVX-512, 256 of SSE2
#else
  constexpr std::size_t kBlock = 256;
#endif
  FrameSums<S> out;
  for (std::size_t begin = 0; begin < n; begin += kBlock) {
    const std::size_t end = n - begin > kBlock ? begin + kBlock : n;
    S valid = S(0), count = S(0), su = S(0), sv = S(0), suu = S(0), suv = S(0), svv = S(0);
#if defined(__ARM_ARCH_PROFILE) && (__ARM_ARCH_PROFILE == 'M')
    // A Cortex-M has no vector unit and no select for floats: the same sums
    // in the same order with branches, the rejected points skipped instead
    // of adding zeros. Only the points off the band are counted (an
    // integer); the inliers are the block's points less those. A loop on a
    // pointer to its end (a counted for loop took four more instructions a
    // point at -Os), four points a turn in the kAlongX kernel (one compare
    // and branch for four).
    //
    // kAlongX (a frame gate whose axis is within 60 degrees of x): the
    // inliers are summed in (dx, v), not (u, v), which saves computing u,
    // two instructions an inlier; with dx = c u - s v the (u, v) sums are
    // exact combinations of them (below the loop), and the small v sums,
    // which carry the line, are the same numbers as before.
    //
    // A point off the band adds its distance to a sum instead of being
    // tested for finite (two instructions, not four); only a block whose sum
    // is not finite (a point that is not, or distances that overflow it) is
    // counted again, point by point.
    std::uint32_t inside = 0;
    std::uint32_t outside = 0;
    S off_sum = S(0);
    std::uint32_t off_band = 0;    // the assembly's points off the band (none elsewhere)
    std::uint32_t off_finite = 0;  // and of them, those with a finite distance
    const ProfilePoint<S>* p = points + begin;
    const ProfilePoint<S>* const stop = points + end;
    S sx = S(0), sxx = S(0), sxv = S(0);  // kAlongX: sums of dx, dx^2, dx v
    const auto take = [&](S x, S z) __attribute__((always_inline)) {
      const S dx = x - x0;
      const S dz = z - z0;
      const S v0 = c * dz - s * dx;
      const S dist = gate_distance(dx, dz, v0);
      if (dist < band) {  // an inlier: the block's count less those outside
        sv += v0;
        svv += v0 * v0;
        if constexpr (kGate == Gate::kAlongX) {
          sx += dx;
          sxx += dx * dx;
          sxv += dx * v0;
        } else {
          const S u = c * dx + s * dz;
          su += u;
          suu += u * u;
          suv += u * v0;
        }
      } else {
        // An empty asm keeps this branch a branch: without it GCC turns
        // both into conditional instructions, and every point pays for both.
        __asm__ volatile("");
        ++outside;
        off_sum += dist;
      }
    };
    if constexpr (kGate == Gate::kAlongX) {  // the hot kernel; the general one (steep or any lines) in one loop
      for (std::size_t k = (end - begin) & 3u; k > 0; --k, ++p) take(p->x, p->z);
#if defined(PLANECAL_ARM_FP_ASM)
      if constexpr (std::is_same_v<S, float>) {  // the loop below is then dead code, not compiled
        static_assert(kBlock < 65536, "a block's counts fit the halves of a word");
        AlongXPassAsm(&p->x, &stop->x, x0, z0, c, s, band, &sv, &svv, &sx, &sxx, &sxv, &off_band, &off_finite);
        p = stop;
      }
#endif
      while (p != stop) {
        take(p[0].x, p[0].z);
        take(p[1].x, p[1].z);
        take(p[2].x, p[2].z);
        take(p[3].x, p[3].z);
        p += 4;
      }
    } else {
      for (; p != stop; ++p) take(p->x, p->z);
    }
    if (off_sum - off_sum == S(0)) {  // every point off the band finite: the others are inliers
      // (the assembly's points off the band counted apart: the finite
      // among them are valid, the others not)
      inside = static_cast<std::uint32_t>(end - begin) - outside - off_band;
      outside += off_finite;
    } else {  // a point not finite, or distances that overflow the sum
      outside = 0;
      for (const ProfilePoint<S>* q = points + begin; q != stop; ++q) {
        const S dx = q->x - x0;
        const S dz = q->z - z0;
        const S dist = gate_distance(dx, dz, c * dz - s * dx);
        inside += dist < band ? 1u : 0u;
        outside += dist >= band && dist < kInf ? 1u : 0u;
      }
    }
    if constexpr (kGate == Gate::kAlongX) {
      // u = (dx + s v) / c.
      const S inv_c = S(1) / c;
      su = (sx + s * sv) * inv_c;
      suv = (sxv + s * svv) * inv_c;
      suu = (sxx + s * (S(2) * sxv + s * svv)) * inv_c * inv_c;
    }
    count = static_cast<S>(inside);
    valid = static_cast<S>(inside + outside);
#else
#pragma omp simd reduction(+ : valid, count, su, sv, suu, suv, svv)
    for (std::size_t i = begin; i < end; ++i) {
      const S dx = points[i].x - x0;
      const S dz = points[i].z - z0;
      const S u0 = c * dx + s * dz;
      const S v0 = c * dz - s * dx;
      const S dist = gate_distance(dx, dz, v0);
      // Only values are selected, nothing branches: bitwise on purpose (&&
      // would be kept as control flow and GCC would not vectorise).
      const int ok = static_cast<int>(dist < kInf);
      const int in = ok & static_cast<int>(dist < band);
      const S u = in != 0 ? u0 : S(0);
      const S v = in != 0 ? v0 : S(0);
      valid += ok != 0 ? S(1) : S(0);
      count += in != 0 ? S(1) : S(0);
      su += u;
      sv += v;
      suu += u * u;
      suv += u * v;
      svv += v * v;
    }
#endif
    out.valid += valid;
    out.count += count;
    out.su += su;
    out.sv += sv;
    out.suu += suu;
    out.suv += suv;
    out.svv += svv;
  }
  return out;
}

// Not templates: clang's target_clones takes only plain functions.
// A gate whose normal is the frame's v axis (the robust fit's passes and a
// capture's chunks: their moments' frame is their gate's line) has a
// kernel of its own, which takes the distance as v (two instructions a
// point less on a Cortex-M).
template <typename S>
[[gnu::always_inline]] inline FrameSums<S> AccumulateFrameAny(const ProfilePoint<S>* points, std::size_t n, S x0, S z0,
                                                             S c, S s, S nx, S nz, S band) {
  const bool frame = nx == -s && nz == c;
#if defined(__ARM_ARCH_PROFILE) && (__ARM_ARCH_PROFILE == 'M')
  // A steep frame (rare: the line within 30 degrees of the range axis) takes
  // the general kernel: one kernel less in flash.
  if (frame && std::abs(c) >= S(0.5)) return AccumulateFrameKernel<S, Gate::kAlongX>(points, n, x0, z0, c, s, nx, nz, band);
#else
  if (frame) return AccumulateFrameKernel<S, Gate::kFrame>(points, n, x0, z0, c, s, nx, nz, band);
#endif
  return AccumulateFrameKernel<S, Gate::kAny>(points, n, x0, z0, c, s, nx, nz, band);
}
PLANECAL_WIDE_VECTORS FrameSums<float> AccumulateFrame(const ProfilePoint<float>* points, std::size_t n, float x0,
                                                       float z0, float c, float s, float nx, float nz, float band) {
  return AccumulateFrameAny<float>(points, n, x0, z0, c, s, nx, nz, band);
}
PLANECAL_WIDE_VECTORS FrameSums<double> AccumulateFrame(const ProfilePoint<double>* points, std::size_t n, double x0,
                                                        double z0, double c, double s, double nx, double nz,
                                                        double band) {
  return AccumulateFrameAny<double>(points, n, x0, z0, c, s, nx, nz, band);
}

#if defined(PLANECAL_ARM_FP_ASM)
// The Cortex-M4F/M7's packed scoring (ScoreKernel's kCompact loop) over x to
// x_end, a multiple of eight residuals, in assembly: two VLDMs load eight
// x and eight z, and each residual takes the loop's operations in its
// order (so the same bits: |fma(x, nx, nz z) - offset|), 8.25 instructions
// a residual against GCC's 12. Returns the new count below.
#define PLANECAL_SCORE_ONE(X, Z)                                  \
  "vmul.f32 " Z ", %[nz], " Z "\n\t"                              \
  "vfma.f32 " Z ", " X ", %[nx]\n\t"                              \
  "vsub.f32 " Z ", " Z ", %[off]\n\t"                             \
  "vabs.f32 " Z ", " Z "\n\t"                                     \
  "vmov %[bits], " Z "\n\t"                                       \
  "str.w %[bits], [%[res], %[below], lsl #2]\n\t"                 \
  "sub.w %[bits], %[bits], %[best]\n\t"                           \
  "add.w %[below], %[below], %[bits], lsr #31\n\t"
[[gnu::always_inline]] inline std::uint32_t ScorePackedAsm(const float* x, const float* z, const float* x_end, float nx,
                                                          float nz, float offset, std::uint32_t best_bits,
                                                          std::uint32_t below, std::uint32_t* residual) {
  std::uint32_t bits = 0;
  __asm__(
      "1:\n\t"
      "vldmia %[x]!, {s0-s7}\n\t"
      "vldmia %[z]!, {s8-s15}\n\t"
      PLANECAL_SCORE_ONE("s0", "s8")
      PLANECAL_SCORE_ONE("s1", "s9")
      PLANECAL_SCORE_ONE("s2", "s10")
      PLANECAL_SCORE_ONE("s3", "s11")
      PLANECAL_SCORE_ONE("s4", "s12")
      PLANECAL_SCORE_ONE("s5", "s13")
      PLANECAL_SCORE_ONE("s6", "s14")
      PLANECAL_SCORE_ONE("s7", "s15")
      "cmp %[x], %[x_end]\n\t"
      "bne 1b\n\t"
      : [x] "+r"(x), [z] "+r"(z), [below] "+r"(below), [bits] "=&r"(bits)
      : [x_end] "r"(x_end), [res] "r"(residual), [best] "r"(best_bits), [nx] "t"(nx), [nz] "t"(nz),
        [off] "t"(offset)
      : "s0", "s1", "s2", "s3", "s4", "s5", "s6", "s7", "s8", "s9", "s10", "s11", "s12", "s13", "s14", "s15", "cc",
        "memory");
  return below;
}
#undef PLANECAL_SCORE_ONE
#endif

// One consensus hypothesis, the line through (xi, zi) with unit normal
// (nx, nz), against the m-point subsample: writes the absolute residuals and
// returns how many are below `best`. The hypothesis can beat the best
// median only with more than `median` of them; once the residuals at or
// above `best` make that impossible it stops early and returns a count at or
// below `median`, with `residual` partly written. That cannot happen before
// m - median residuals are seen: the first check comes there, the next
// every 8 points (a hypothesis through an outlier has a few residuals below
// the best near where it crosses the line, and stops some 8 residuals
// later; on the M4F's bench profiles, with the Cortex-M's scoring eight
// residuals at a time (ScorePackedAsm), checks every 8 points cost 28.83
// instructions a fit point at 3,200 points, every 16 28.95, every 32
// 29.45; at 800 points 80.17, 80.74 and 82.61).
// kFixedM, when not 0, is the arrays' length known at
// compile time, passed as m (points past the real ones are NaN, +inf
// residuals): whole vectors, no remainder loops, no early stop.
// Inlined into the host's cloned search; on a Cortex-M a call of its own,
// so that its loop has the core registers to itself (inlined, -Os kept the
// best median and two of the array pointers on the stack: 17 instructions
// a point instead of 13).
#if defined(PLANECAL_SELECT_BY_BISECTION)
#define PLANECAL_SCORE_INLINING [[gnu::always_inline]] inline
#else
#define PLANECAL_SCORE_INLINING [[gnu::noinline]]
#endif
// kCompact (a Cortex-M's search): the residuals below `best` only, packed
// at the front of `residual` in their order (the others overwritten), so
// that the median is selected among those alone: when more than `median`
// lie below the best, the median of all is one of them.
template <std::uint32_t kFixedM, bool kCompact = false>
PLANECAL_SCORE_INLINING std::uint32_t ScoreKernel(const float* sub_x, const float* sub_z, std::uint32_t m_given,
                                                       float xi, float zi, float nx, float nz, float best,
                                                       std::uint32_t median, Residual* residual) {
  constexpr std::uint32_t kChunk = 8;
  constexpr float kInf = std::numeric_limits<float>::infinity();
  std::uint32_t best_bits = 0;
  std::memcpy(&best_bits, &best, sizeof best_bits);
  const std::uint32_t m = kFixedM != 0 ? kFixedM : m_given;
  const std::uint32_t ruled_out = m - median;  // residuals at or above best that rule it out
  std::uint32_t below = 0;
  std::uint32_t begin = 0;
  // With the size fixed (on the host's vector units) the whole subsample
  // in one pass is cheaper than the checks: 8 AVX-512 vectors, one
  // reduction, no branch to mispredict.
  std::uint32_t end = kFixedM != 0 ? kFixedM : ruled_out;
#if !defined(PLANECAL_SELECT_BY_BISECTION)
  // A Cortex-M takes the line's offset once: three operations a point, not four.
  const float offset = nx * xi + nz * zi;
#else
  static_assert(!kCompact, "the packed residuals are the Cortex-M's");
#endif
  for (;;) {
    if constexpr (kCompact) {
#if !defined(PLANECAL_SELECT_BY_BISECTION)
      // begin < end: at least one residual a chunk (ruled_out >= 1).
      const float* x = sub_x + begin;
      const float* z = sub_z + begin;
      const float* const x_end = sub_x + end;
      const auto score = [&]() __attribute__((always_inline)) {
        const float r = std::abs(nx * *x++ + nz * *z++ - offset);
        std::uint32_t bits = 0;
        std::memcpy(&bits, &r, sizeof bits);
        residual[below] = bits;
        below += (bits - best_bits) >> 31;  // as below: bits < best_bits
      };
#if defined(PLANECAL_ARM_FP_ASM)
      // The residuals short of a multiple of eight here, the rest eight at a
      // time in assembly (ScorePackedAsm), in order.
      for (std::uint32_t k = (end - begin) & 7u; k > 0; --k) score();
      if (x != x_end) below = ScorePackedAsm(x, z, x_end, nx, nz, offset, best_bits, below, residual);
#else
      do score(); while (x != x_end);
#endif
#endif
    } else {
      std::uint32_t chunk_below = 0;
#pragma omp simd reduction(+ : chunk_below)
      for (std::uint32_t k = begin; k < end; ++k) {
#if defined(PLANECAL_SELECT_BY_BISECTION)
        const float r = std::abs(nx * (sub_x[k] - xi) + nz * (sub_z[k] - zi));
#else
        const float r = std::abs(nx * sub_x[k] + nz * sub_z[k] - offset);
#endif
        if constexpr (std::is_same_v<Residual, float>) {
          // NaN (a double point beyond float's range) ranks as infinitely
          // far: the median selection needs ordered values to make progress.
          // (The casts are no-ops: each branch stores the type it computes.
          // Clang checks the discarded one too, Residual not being a
          // template parameter.)
          residual[k] = static_cast<Residual>(r < kInf ? r : kInf);
          chunk_below += r < best ? 1u : 0u;
        } else {  // the bits order NaN above +inf by themselves
          std::uint32_t bits = 0;
          std::memcpy(&bits, &r, sizeof bits);
          residual[k] = static_cast<Residual>(bits);
          // Both below 2^31 (no sign bit: r is an absolute value, best is not
          // negative), so bits < best_bits is the sign of their difference:
          // a subtraction and a shifted add, not a compare and a conditional.
          chunk_below += (bits - best_bits) >> 31;
        }
      }
      below += chunk_below;
    }
    if (end == m || end - below >= ruled_out) return below;  // when it stops early, below <= median
    begin = end;
    end = m - end > kChunk ? end + kChunk : m;
  }
}


// Moments of the gated points from their sums (axis (c, s), reference p0).
template <typename S>
Moments<S> MomentsFromSums(const FrameSums<S>& sums, const Vec2<S>& p0, const Vec2<S>& axis) {
  const std::size_t n = static_cast<std::size_t>(sums.count);
  if (n == 0) return Moments<S>(axis);
  const S inv_n = S(1) / sums.count;
  const S mu = sums.su * inv_n;
  const S mv = sums.sv * inv_n;
  Mat2<S> scatter;
  scatter(0, 0) = std::max(S(0), sums.suu - sums.count * mu * mu);
  scatter(0, 1) = sums.suv - sums.count * mu * mv;
  scatter(1, 0) = scatter(0, 1);
  scatter(1, 1) = std::max(S(0), sums.svv - sums.count * mv * mv);
  const Vec2<S> left(-axis.y(), axis.x());
  return Moments<S>::FromParts(n, p0 + mu * axis + mv * left, axis, scatter);
}

// Unit direction of a line (normal rotated clockwise: normal is its left normal).
template <typename S>
Vec2<S> Direction(const Line<S>& line) {
  return Vec2<S>(line.normal.y(), -line.normal.x());
}

// Variance of a unit normal truncated to [-k, k], over the untruncated one:
// 1 - 2 k phi(k) / erf(k / sqrt 2). With the series erf(x) = 2/sqrt(pi)
// exp(-x^2) sum 2^n x^(2n+1) / (2n+1)!!, the exponentials cancel and the
// factor is 1 - 1 / T(k), T(k) = sum k^(2n) / (2n+1)!!: positive terms,
// no erf or exp (2.6 KB of a Cortex-M's flash), equal to the closed form to
// rounding (checked against it in double for k from 0.1 to 8). Beyond k = 8
// the factor is 1 to double precision.
template <typename S>
constexpr S TruncatedVarianceSeries(S k) {
  if (!(k > S(0)) || k > S(8)) return S(1);
  S sum = S(0);
  S term = S(1);
  for (int n = 0; n < 200 && term > sum * std::numeric_limits<S>::epsilon(); ++n) {
    sum += term;
    term *= k * k / static_cast<S>(2 * n + 3);
  }
  const S factor = S(1) - S(1) / sum;
  return factor > S(0.05) ? factor : S(0.05);
}

// The series is a chain of some 25 divisions at the default 3 sigmas; that
// band's factor is the compiler's (the same operations, the same rounding).
template <typename S>
S TruncatedVarianceFactor(S k) {
  constexpr S kDefaultBand = RobustFitConfig<S>().band_sigmas;
  constexpr S kDefaultFactor = TruncatedVarianceSeries(kDefaultBand);
  return k == kDefaultBand ? kDefaultFactor : TruncatedVarianceSeries(k);
}

template <typename S>
bool IsFinitePoint(S x, S z) {
  return std::isfinite(x) && std::isfinite(z);
}

// Deterministic pseudo-random index stream for the consensus search (24-bit
// values).
class IndexStream {
 public:
  std::uint32_t Next() {
    state_ = state_ * 1664525u + 1013904223u;
    return state_ >> 8;
  }

 private:
  std::uint32_t state_ = 0x2545F491u;
};

// x mod m for x < 2^24 and 0 < m <= 2^10 with one multiplication instead of
// a division. Exact: with inv = ceil(2^40 / m), x inv / 2^40 exceeds x / m
// by less than 2^24 / 2^40 = 2^-16, less than the 1 / m that separates
// x / m from the next integer.
class SmallModulus {
 public:
  explicit SmallModulus(std::uint32_t m) : m_(m), inv_(CeilTwoToFortyOver(m)) {}
  std::uint32_t Of(std::uint32_t x) const { return x - static_cast<std::uint32_t>((x * inv_) >> 40) * m_; }

 private:
  // ceil(2^40 / m) by long division in 16-bit digits (2^40 is 0x100 followed
  // by two zero digits), each step a 32-bit division: the remainder is below
  // m <= 2^10, so a step's dividend stays below 2^26. A 32-bit core then
  // needs no 64-bit division routine (800 bytes of a Cortex-M's flash), and
  // a Cortex-M divides in hardware: three divisions, not forty-one steps
  // of one bit each (the M4F's fit of 3,200 points: 102 instructions in
  // these constructors, 930 bit by bit).
  static std::uint64_t CeilTwoToFortyOver(std::uint32_t m) {
    std::uint64_t quotient = 0;
    std::uint32_t rest = 0;
    constexpr std::uint32_t kDigits[] = {0x100u, 0u, 0u};
    for (const std::uint32_t digit : kDigits) {
      const std::uint32_t dividend = (rest << 16) | digit;
      quotient = (quotient << 16) | (dividend / m);
      rest = dividend % m;
    }
    return quotient + (rest != 0 ? 1u : 0u);
  }

  std::uint32_t m_;
  std::uint64_t inv_;
};
static_assert(kRobustSubsample <= 1024, "SmallModulus needs m <= 2^10");

// The consensus search ranks hypotheses by the median of their absolute
// residuals to a relative resolution of 2^-6, not exactly: by its bucket,
// the residual's bit pattern without its low kBucketShift bits
// (non-negative floats order as their bits, so buckets do too, each 1/64 of
// an octave wide). Ranking finer than the median's own sampling spread (some
// 10 % over 128 points) buys nothing, and the bucket takes half the passes of
// the exact value.
constexpr int kBucketShift = 17;
constexpr std::uint32_t kBucketOfInf = 0x7F800000u >> kBucketShift;  // +inf's low bits are zero

// The smallest value of a bucket, and its middle (the median's estimate).
float BucketEdge(std::uint32_t bucket) { return FloatOf(bucket << kBucketShift); }
float BucketMiddle(std::uint32_t bucket) { return FloatOf((bucket << kBucketShift) | (1u << (kBucketShift - 1))); }

#if defined(PLANECAL_SELECT_BY_BISECTION)
// The bucket of the k-th smallest of the non-negative a[0, n) (k < n; +inf
// allowed, no NaN), known to lie in [0, last]: a search over the buckets,
// each pass SIMD counts of the values in or below three probe buckets: 8
// passes over n for the whole range, 2 to 4 for the usual improvement of a
// few percent, which on a wide vector unit beats a quickselect's scalar
// partitions; the same bucket as the exact k-th smallest has.
template <std::uint32_t kFixedN>
[[gnu::always_inline]] inline std::uint32_t SelectKthBucket(float* a, std::uint32_t n_given, std::uint32_t k,
                                                           std::uint32_t last) {
  const std::uint32_t n = kFixedN != 0 ? kFixedN : n_given;
  std::uint32_t lo = 0;
  std::uint32_t hi = last;  // the answer lies in [lo, hi]
  // Four ways at a time: three counts in one pass over a, two bits a pass.
  // The first pass probes 4, 16 and 64 buckets below the top instead (a
  // sixteenth, a quarter and a whole octave): a hypothesis that beats the
  // best usually beats it by a few percent, and a bracket that narrow takes
  // one to three passes more, not the six of the whole range.
  constexpr std::uint32_t kLowBits = (1u << kBucketShift) - 1u;
  bool top = true;
  while (lo < hi) {
    const std::uint32_t quarter = (hi - lo) / 4;
    const std::uint32_t below_top[3] = {hi - lo > 64 ? hi - 64 : lo, hi - lo > 16 ? hi - 16 : lo,
                                        hi - lo > 4 ? hi - 4 : lo};
    const std::uint32_t b1 = top ? below_top[0] : lo + quarter;
    const std::uint32_t b2 = top ? below_top[1] : b1 + quarter;
    const std::uint32_t b3 = top ? below_top[2] : b2 + quarter;  // below hi <= the bucket of +inf: finite tops
    top = false;
    const float t1 = FloatOf((b1 << kBucketShift) | kLowBits);  // the buckets' largest values
    const float t2 = FloatOf((b2 << kBucketShift) | kLowBits);
    const float t3 = FloatOf((b3 << kBucketShift) | kLowBits);
    std::uint32_t c1 = 0, c2 = 0, c3 = 0;  // values in buckets up to b1, b2, b3
#pragma omp simd reduction(+ : c1, c2, c3)
    for (std::uint32_t i = 0; i < n; ++i) {
      c1 += a[i] <= t1 ? 1u : 0u;
      c2 += a[i] <= t2 ? 1u : 0u;
      c3 += a[i] <= t3 ? 1u : 0u;
    }
    if (c1 > k) {
      hi = b1;
    } else if (c2 > k) {
      lo = b1 + 1;
      hi = b2;
    } else if (c3 > k) {
      lo = b2 + 1;
      hi = b3;
    } else {
      lo = b3 + 1;
    }
  }
  return lo;
}
#else

// Elsewhere (a Cortex-M has no vector unit) an exact selection, then its
// bucket: the same bucket. A new best's packed residuals are mostly a few
// more than the median needs, so the k-th smallest is among the few
// largest: kept in order in a short list while the others are passed with
// one compare (about 5 instructions a residual, against the quickselect's
// 9 a residual and pass); otherwise the quickselect of small_matrix.h. On
// the M4F's bench profiles a list of up to 16 cost the fit 29.56
// instructions a point at 3,200 points, of 4 or 8 29.63, of 32 31.04, the
// quickselect alone 29.90 (measured before the step scan's halfwords).
constexpr std::uint32_t kFewLargest = 16;
template <std::uint32_t kFixedN>
std::uint32_t SelectKthBucket(std::uint32_t* a, std::uint32_t n, std::uint32_t k, std::uint32_t /*last*/) {
  static_assert(kFixedN == 0, "one instance on a Cortex-M");
  const std::uint32_t rank = n - 1 - k;  // from the largest, 0 the largest
  if (rank >= kFewLargest) return detail::SelectKth<std::uint32_t>(a, n, k) >> kBucketShift;
  std::uint32_t top[kFewLargest];  // the rank + 1 largest so far, largest first
  // v into top[0, j], in order, past those at or above it (top[j] drops out).
  const auto insert = [&top](std::uint32_t v, std::uint32_t j) {
    for (; j > 0 && top[j - 1] < v; --j) top[j] = top[j - 1];
    top[j] = v;
  };
  const std::uint32_t size = rank + 1;
  for (std::uint32_t i = 0; i < size; ++i) insert(a[i], i);  // the first ones
  std::uint32_t least = top[rank];
  for (std::uint32_t i = size; i < n; ++i) {
    if (a[i] <= least) continue;
    insert(a[i], rank);
    least = top[rank];
  }
  return least >> kBucketShift;
}
#endif

// A Cortex-M's consensus selects each new best median among the residuals
// below the old best only (ScoreKernel's kCompact).
#if defined(PLANECAL_SELECT_BY_BISECTION)
constexpr bool kPackedScores = false;
#else
constexpr bool kPackedScores = true;
#endif

// The best hypothesis of the consensus search (bucket kBucketOfInf: none).
struct Hypothesis {
  float xi = 0.0f, zi = 0.0f;  // a point on it
  float nx = 0.0f, nz = 0.0f;  // its unit normal
  std::uint32_t bucket = kBucketOfInf;
};

// Least median of squares over kRobustHypotheses point pairs of the
// m-point screen that are well apart, in a deterministic order; residual
// holds n values.
template <std::uint32_t kFixedM>
[[gnu::always_inline]] inline Hypothesis ConsensusKernel(const float* sub_x, const float* sub_z, std::uint32_t m,
                                                         Residual* residual) {
  // The arrays' length: m, or kFixedM with NaN after the m points (their
  // residuals are +inf: never below a best, always above a median).
  const std::uint32_t n = kFixedM != 0 ? kFixedM : m;
  const std::uint32_t median = m / 2;
  float best = std::numeric_limits<float>::infinity();  // the best median bucket's edge
  Hypothesis out;
  IndexStream stream;
  const std::uint32_t min_gap = m / 4 > 0 ? m / 4 : 1;
  const SmallModulus mod_m(m);
  const SmallModulus mod_gap(m / 2 > 0 ? m / 2 : 1);
  for (std::size_t h = 0; h < kRobustHypotheses; ++h) {
    const std::uint32_t i = mod_m.Of(stream.Next());
    const std::uint32_t ahead = i + min_gap + mod_gap.Of(stream.Next());  // < 2 m
    const std::uint32_t j = ahead >= m ? ahead - m : ahead;
    const float xi = sub_x[i];
    const float zi = sub_z[i];
    const float dx = sub_x[j] - xi;
    const float dz = sub_z[j] - zi;
    const float length = std::sqrt(dx * dx + dz * dz);
    // A pair whose distance overflows (a point some 1e19 mm off) would give
    // a zero normal, every residual 0: skipped, as a pair of one point is.
    if (i == j || !(length > 0.0f) || !(length < std::numeric_limits<float>::infinity())) continue;
    const float nx = -dz / length;
    const float nz = dx / length;
    const std::uint32_t below =
        ScoreKernel<kFixedM, kPackedScores>(sub_x, sub_z, n, xi, zi, nx, nz, best, median, residual);
    if (below <= median) continue;  // its median's bucket is not below the best's
    // More than `median` residuals below the best bucket's edge: its median
    // lies in a lower bucket (never +inf's).
    out.bucket =
        SelectKthBucket<kFixedM>(residual, kPackedScores ? below : n, median, (BitsOf(best) >> kBucketShift) - 1u);
    best = BucketEdge(out.bucket);
    out.xi = xi;
    out.zi = zi;
    out.nx = nx;
    out.nz = nz;
  }
  return out;
}

// The median bucket of a hypothesis' residuals over the m points (+inf's
// bucket: more than half of them beyond float's range).
template <std::uint32_t kFixedM>
[[gnu::always_inline]] inline std::uint32_t MedianBucket(const float* sub_x, const float* sub_z, std::uint32_t m,
                                                         const Hypothesis& h, Residual* residual) {
  const std::uint32_t n = kFixedM != 0 ? kFixedM : m;
  // Every residual written: no best to beat (+inf), and a median of 0, so
  // that no count of residuals at or above it (+inf's, NaN's) stops the
  // scoring early (with m / 2 half the subsample at +inf stopped it, and
  // the selection read residuals never set).
  ScoreKernel<kFixedM>(sub_x, sub_z, n, h.xi, h.zi, h.nx, h.nz, std::numeric_limits<float>::infinity(), 0, residual);
  return SelectKthBucket<kFixedM>(residual, n, m / 2, kBucketOfInf);
}

// The consensus of the m-point subsample, searched among its first
// `screen` points (the whole subsample, or the half of it that one
// subsample point in two makes: the same pairs well apart, at half the
// residuals a hypothesis), its median taken over all m (the noise scale
// sigma0 of FitLineRobust). One function for the whole search, cloned on
// the host: the scoring and the selection inline into it (no call through
// the loader's dispatch per hypothesis), and with the sizes compile-time
// constants: shorter sets are padded with NaN. sub_x and sub_z hold
// kRobustSubsample values.
constexpr std::uint32_t kScreen = (kRobustSubsample + 1) / 2;  // the screen's largest size
PLANECAL_WIDE_VECTORS Hypothesis ConsensusSearch(float* sub_x, float* sub_z, std::uint32_t screen, std::uint32_t m) {
  PLANECAL_DEBUG_ASSERT(screen <= kScreen && screen <= m);
  Residual residual[kRobustSubsample];
#if defined(PLANECAL_SELECT_BY_BISECTION)  // not on a Cortex-M: flash matters more there than a few cycles
  constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
  for (std::uint32_t k = m; k < kRobustSubsample; ++k) {
    sub_x[k] = kNaN;
    sub_z[k] = kNaN;
  }
  float screen_x[kScreen];
  float screen_z[kScreen];
  for (std::uint32_t k = 0; k < kScreen; ++k) {
    screen_x[k] = k < screen ? sub_x[k] : kNaN;
    screen_z[k] = k < screen ? sub_z[k] : kNaN;
  }
  constexpr std::uint32_t kScreenSize = kScreen;
  constexpr std::uint32_t kAllSize = kRobustSubsample;
#else
  const float* const screen_x = sub_x;  // the screen is the subsample's first points
  const float* const screen_z = sub_z;
  constexpr std::uint32_t kScreenSize = 0;  // sizes known at run time
  constexpr std::uint32_t kAllSize = 0;
#endif
  Hypothesis out = ConsensusKernel<kScreenSize>(screen_x, screen_z, screen, residual);
  if (screen == m || out.bucket == kBucketOfInf) return out;
  out.bucket = MedianBucket<kAllSize>(sub_x, sub_z, m, out, residual);
  return out;
}

// Calls slot(begin, start, end) for each of `slots` even slots of n points,
// slot by slot: its bounds, and a start that moves through the slot by the
// golden-ratio (Weyl) sequence frac(j / phi), so the positions, unlike a
// fixed stride, cannot alias with a pattern that repeats every p points (a
// spike on every 25th point of 3,200 would otherwise fill the subsample).
// The slot bounds floor(j n / slots) advance by exact integer steps: no
// division per slot.
template <typename Slot>
[[gnu::always_inline]] inline void ForEachSlotStart(std::size_t n, std::size_t slots, Slot slot) {
  if (slots == 0) return;
  const std::size_t step = n / slots;
  const std::size_t rem = n % slots;
  std::size_t begin = 0;
  std::size_t frac = 0;  // (j n) mod slots
  std::uint32_t weyl = 0x80000000u;  // frac(1/2 + j / phi) in 32-bit fixed point
  for (std::size_t j = 0; j < slots; ++j) {
    std::size_t end = begin + step;
    frac += rem;
    if (frac >= slots) {
      ++end;
      frac -= slots;
    }
    const std::size_t width = end - begin;
    const std::size_t start =
        begin + static_cast<std::size_t>((static_cast<std::uint64_t>(weyl) * width) >> 32);  // < end
    weyl += 0x9E3779B9u;  // 2^32 / phi
    slot(begin, start, end);
    begin = end;
  }
}

// Calls visit(index) for one valid point in each slot of ForEachSlotStart:
// the first valid one from its start, to its end and on from its beginning.
template <typename S, typename Visit>
void ForEachSlotPoint(const ProfilePoint<S>* points, std::size_t n, std::size_t slots, Visit visit) {
  ForEachSlotStart(n, slots, [&](std::size_t begin, std::size_t start, std::size_t end) {
    const std::size_t width = end - begin;
    for (std::size_t k = 0; k < width; ++k) {
      const std::size_t idx = start + k < end ? start + k : start + k - width;
      if (IsFinitePoint(points[idx].x, points[idx].z)) {
        visit(idx);
        break;
      }
    }
  });
}

// The subsample: one valid point in each of `slots` slots (ForEachSlotPoint),
// copied in float, the first, third, ... to sub_x[0, ...) and the others to
// sub_x[kScreen, ...); returns how many. A frame of its own on plain
// arguments: inlined into FitLineRobust, -Os kept the loop's state on the
// stack.
template <typename S>
[[gnu::noinline]] std::uint32_t DrawSubsample(const ProfilePoint<S>* points, std::size_t n, std::size_t slots,
                                              float* sub_x, float* sub_z) {
  std::uint32_t count = 0;
#if !defined(PLANECAL_SELECT_BY_BISECTION)
  if constexpr (std::is_same_v<S, float>) {
    // A Cortex-M's float points: each tested and copied as its bits in the
    // integer registers (finite: the bits shifted past the sign below all
    // ones'), the slot scanned from its start to its end, then from its
    // beginning; the same points as ForEachSlotPoint.
    const auto take = [&](std::size_t idx) __attribute__((always_inline)) {
      // The bits straight from memory to the integer registers (BitsOf
      // takes a float: its argument would pass through a float register).
      std::uint32_t x = 0, z = 0;
      std::memcpy(&x, &points[idx].x, sizeof x);
      std::memcpy(&z, &points[idx].z, sizeof z);
      if ((x << 1) >= kInfShifted || (z << 1) >= kInfShifted) return false;
      const std::uint32_t at = (count >> 1) + ((count & 1u) != 0 ? kScreen : 0u);
      std::memcpy(&sub_x[at], &x, sizeof x);
      std::memcpy(&sub_z[at], &z, sizeof z);
      ++count;
      return true;
    };
    ForEachSlotStart(n, slots, [&](std::size_t begin, std::size_t start, std::size_t end) {
      for (std::size_t idx = start; idx < end; ++idx) {
        if (take(idx)) return;
      }
      for (std::size_t idx = begin; idx < start; ++idx) {
        if (take(idx)) return;
      }
    });
    return count;
  }
#endif
  ForEachSlotPoint(points, n, slots, [&](std::size_t idx) {
    const std::uint32_t at = (count >> 1) + ((count & 1u) != 0 ? kScreen : 0u);
    sub_x[at] = static_cast<float>(points[idx].x);
    sub_z[at] = static_cast<float>(points[idx].z);
    ++count;
  });
  return count;
}

constexpr double kMinNormalZ = 0.1;  // |normal.z| below this: line along the range axis

// The inlier half-width for noise sigma: band_sigmas sigmas within
// [min_band, max_band].
template <typename S>
S BandFor(S sigma, const RobustFitConfig<S>& config) {
  return std::min(std::max(config.band_sigmas * sigma, config.min_band), config.max_band);
}

// The step scan's units: kStepUnit to a sigma, a residual held to
// kStepHoldUnits (4 sigmas) either way.
constexpr std::int32_t kStepUnit = 16;
constexpr std::int32_t kStepHoldUnits = 4 * kStepUnit;
constexpr std::int32_t kStepDrift = kStepUnit;  // the scan's drift: 1 sigma a place

// A point's residual from `line` in the step scan's integer units
// (to_units a unit of length), held to [-kStepHoldUnits, kStepHoldUnits);
// 0 where it lies `far` units or more off (a spike) or is not finite.
// far < 2^31.
template <typename S>
[[gnu::always_inline]] inline std::int32_t StepUnits(const Line<S>& line, const ProfilePoint<S>& p, S to_units,
                                                    S far) {
  // Line::Distance spelled out (the same operations): -Os would call it
  // once the scan's loops are more than two.
  const S t = (line.normal.x() * p.x + line.normal.y() * p.z + line.offset) * to_units;
  // |t| < far, on a Cortex-M's integer registers for float (as the pass's
  // gate: the bits shifted past the sign; a NaN t lies above every far).
  // far is not negative and not NaN (FitLineRobust makes it 0 then).
#if !defined(PLANECAL_SELECT_BY_BISECTION)
  constexpr bool kOnBits = std::is_same_v<S, float>;
#else
  constexpr bool kOnBits = false;
#endif
  std::int32_t raw = 0;
  if constexpr (kOnBits) {
    raw = (BitsOf(t) << 1) < (BitsOf(far) << 1) ? static_cast<std::int32_t>(t) : 0;
  } else {
    raw = std::abs(t) < far ? static_cast<std::int32_t>(t) : 0;
  }
#if defined(__ARM_FEATURE_SAT)
  // [-64, 64) is a signed 7-bit saturation: one SSAT.
  static_assert(kStepHoldUnits == 64, "SSAT to 7 bits holds +-64 units");
  return __ssat(raw, 7);
#else
  const std::int32_t low = raw < -kStepHoldUnits ? -kStepHoldUnits : raw;
  return low > kStepHoldUnits - 1 ? kStepHoldUnits - 1 : low;
#endif
}

// The step scan's places: one every max(1, floor(n / 256)) points, fewer
// than 512 for any n (256 + ceil(r / s) for n = 256 s + r).
constexpr std::size_t kMaxStepPlaces = 512;

#if defined(PLANECAL_SELECT_BY_BISECTION)
// StepUnits at every stride-th point, into out (kMaxStepPlaces): the units
// fit an int8_t. Not templates, for target_clones.
template <typename S>
[[gnu::always_inline]] inline void StepUnitsKernel(const ProfilePoint<S>* points, std::size_t n, std::size_t stride,
                                                  S nx, S nz, S offset, S to_units, S far, std::int8_t* out) {
  Line<S> line;
  line.normal = Vec2<S>(nx, nz);
  line.offset = offset;
  const std::size_t places = (n + stride - 1) / stride;
#pragma omp simd
  for (std::size_t k = 0; k < places; ++k) {
    out[k] = static_cast<std::int8_t>(StepUnits(line, points[k * stride], to_units, far));
  }
}
PLANECAL_WIDE_VECTORS void StepUnitsAt(const ProfilePoint<float>* points, std::size_t n, std::size_t stride, float nx,
                                       float nz, float offset, float to_units, float far, std::int8_t* out) {
  StepUnitsKernel<float>(points, n, stride, nx, nz, offset, to_units, far, out);
}
PLANECAL_WIDE_VECTORS void StepUnitsAt(const ProfilePoint<double>* points, std::size_t n, std::size_t stride,
                                       double nx, double nz, double offset, double to_units, double far,
                                       std::int8_t* out) {
  StepUnitsKernel<double>(points, n, stride, nx, nz, offset, to_units, far, out);
}
#endif

// max(v, 0): one USAT on a core with the saturating instructions.
[[gnu::always_inline]] inline std::int32_t AtLeastZero(std::int32_t v) {
#if defined(__ARM_FEATURE_SAT)
  return static_cast<std::int32_t>(__usat(v, 31));
#else
  return v > 0 ? v : 0;
#endif
}

// The step scan's largest sums of units less kStepDrift a place, up and
// down (Kadane's scan, branch-free: the restarts follow the noise, which a
// branch predictor cannot), over the places' units from units_at(place,
// idx). Where the stretch ends is wanted only for a step (rarely): the
// caller scans again for the first place its sum reaches the largest.
template <typename UnitsAt>
[[gnu::always_inline]] inline void LargestStepSums(const UnitsAt& units_at, std::size_t n, std::size_t stride,
                                                   std::int32_t* best_up, std::int32_t* best_down) {
#if defined(__ARM_FEATURE_SIMD32)
  // Both sides at once, as the halves of one word (up low, down high): the
  // DSP extension's halfword add, saturation and select do each step for
  // both. The sums stay within a halfword: a place adds at most
  // kStepHoldUnits - kStepDrift = 48 units to either (the units lie in
  // [-64, 64)), and takes at most 80 from one at or above 0, over fewer
  // than kMaxStepPlaces places.
  static_assert((kStepHoldUnits - kStepDrift) * static_cast<std::int32_t>(kMaxStepPlaces) < 32768,
                "the step sums fit a halfword");
  int16x2_t runs = 0, best = 0;
  for (std::size_t place = 0, idx = 0; idx < n; ++place, idx += stride) {
    const std::int32_t z = units_at(place, idx);
    const std::uint32_t steps = (static_cast<std::uint32_t>(z - kStepDrift) & 0xFFFFu) |
                                (static_cast<std::uint32_t>(-z - kStepDrift) << 16);
    runs = __sadd16(__usat16(runs, 15), static_cast<int16x2_t>(steps));
    (void)__ssub16(runs, best);  // the lanes' GE flags: runs >= best
    best = __sel(runs, best);
  }
  const std::uint32_t both = static_cast<std::uint32_t>(best);
  *best_up = static_cast<std::int16_t>(both & 0xFFFFu);
  *best_down = static_cast<std::int16_t>(both >> 16);
#else
  std::int32_t run_up = 0, run_down = 0, up = 0, down = 0;
  for (std::size_t place = 0, idx = 0; idx < n; ++place, idx += stride) {
    const std::int32_t z = units_at(place, idx);
    run_up = AtLeastZero(run_up) + z - kStepDrift;
    run_down = AtLeastZero(run_down) - z - kStepDrift;
    up = std::max(up, run_up);
    down = std::max(down, run_down);
  }
  *best_up = up;
  *best_down = down;
#endif
}

#if !defined(PLANECAL_SELECT_BY_BISECTION)
// The Cortex-M's scan from the points themselves (StepUnits at each
// place), in a frame of its own on plain arguments: inlined into
// FitLineRobust, or with the line in a closure, -Os kept a place's units
// and the stride on the stack or reloaded the line at every place.
template <typename S>
[[gnu::noinline]] void LargestStepSumsAt(const ProfilePoint<S>* points, std::size_t n, std::size_t stride, S nx, S nz,
                                         S offset, S to_units, S far, std::int32_t* best_up, std::int32_t* best_down) {
  Line<S> line;
  line.normal = Vec2<S>(nx, nz);
  line.offset = offset;
  LargestStepSums([&](std::size_t, std::size_t idx) { return StepUnits(line, points[idx], to_units, far); }, n, stride,
                  best_up, best_down);
}
#endif

// The noise scale of the points nearest a line, from one point in each of
// `slots` slots (the subsample's places): the median of |distance| / cut
// over those below cut, in quarter octaves (a histogram of the ratio's
// float bits), times cut over 0.4418, that median for a normal line's
// residuals cut at one sigma. For a normal line cut far above its sigma
// it is 1.53 sigmas (the median of all, 0.6745 sigma, over 0.4418). 0
// with fewer than 8 below the cut. A call of its own: inlined, it cost
// every fit 0.13 instructions a point on the M4F, where it rarely runs.
template <typename S>
[[gnu::noinline]] S CoreScale(const ProfilePoint<S>* points, std::size_t n, std::size_t slots, const Line<S>& line,
                              S cut) {
  constexpr std::uint32_t kBins = 48;  // 12 octaves below the cut
  std::uint16_t bins[kBins] = {};
  std::uint32_t below = 0;
  const S inv_cut = S(1) / cut;
  ForEachSlotPoint(points, n, slots, [&](std::size_t idx) {
    const float ratio = static_cast<float>(std::abs(line.Distance(points[idx].x, points[idx].z)) * inv_cut);
    if (!(ratio < 1.0f)) return;  // NaN too
    // Bin 0 holds the ratios just below 1, each next one a quarter octave
    // lower (the exponent and the mantissa's top two bits); the last, every
    // smaller one.
    const std::uint32_t bin = (0x3F7FFFFFu - BitsOf(ratio)) >> 21;
    ++bins[bin < kBins ? bin : kBins - 1];
    ++below;
  });
  if (below < 8) return S(0);
  std::uint32_t seen = 0;
  std::uint32_t bin = kBins;
  while (bin > 0 && 2 * seen < below) seen += bins[--bin];  // from the smallest up to the median's bin
  const float middle = FloatOf(0x3F7FFFFFu - (bin << 21) - (1u << 20));
  return static_cast<S>(middle) * cut / S(0.4418);
}

// Fewest subsample points off the first line that can make a competing
// surface.
constexpr std::uint32_t kMinCompetitorPoints = 8;

}  // namespace

template <typename S>
Moments<S> Moments<S>::FromParts(std::size_t count, const Vec2<S>& mean, const Vec2<S>& axis,
                                 const Mat2<S>& frame_scatter) {
  Moments m(axis);
  m.count_ = count;
  m.mean_ = mean;
  m.scatter_ = frame_scatter;
  return m;
}

template <typename S>
void Moments<S>::Add(S x, S z) {
  ++count_;
  const S dx = x - mean_.x();
  const S dz = z - mean_.y();
  const S du = axis_.x() * dx + axis_.y() * dz;
  const S dv = axis_.x() * dz - axis_.y() * dx;
  const S inv_n = S(1) / static_cast<S>(count_);
  mean_.x() += dx * inv_n;
  mean_.y() += dz * inv_n;
  const S w = S(1) - inv_n;  // (n - 1) / n
  scatter_(0, 0) += w * du * du;
  scatter_(0, 1) += w * du * dv;
  scatter_(1, 1) += w * dv * dv;
  scatter_(1, 0) = scatter_(0, 1);
}

template <typename S>
std::size_t Moments<S>::AddPoints(Span<const ProfilePoint<S>> points) {
  std::size_t first = 0;
  while (first < points.size() && !IsFinitePoint(points[first].x, points[first].z)) ++first;
  if (first == points.size()) return points.size();
  const Vec2<S> p0(points[first].x, points[first].z);
  const Span<const ProfilePoint<S>> rest = points.subspan(first, points.size() - first);
  const FrameSums<S> sums = AccumulateFrame(rest.data(), rest.size(), p0.x(), p0.y(), axis_.x(), axis_.y(),
                                            S(0), S(0), std::numeric_limits<S>::infinity());
  Merge(MomentsFromSums(sums, p0, axis_));
  return points.size() - static_cast<std::size_t>(sums.count);
}

template <typename S>
void Moments<S>::Merge(const Moments& other) {
  if (other.count_ == 0) return;
  // Rotation from the other's (u, v) frame into ours.
  const S cos_phi = axis_.dot(other.axis_);
  const S sin_phi = axis_.x() * other.axis_.y() - axis_.y() * other.axis_.x();
  Mat2<S> rot;
  rot << cos_phi, -sin_phi, sin_phi, cos_phi;
  const Mat2<S> other_scatter = rot * other.scatter_ * rot.transpose();
  if (count_ == 0) {  // keep our frame; take the other's points
    count_ = other.count_;
    mean_ = other.mean_;
    scatter_ = other_scatter;
    return;
  }
  const Vec2<S> delta = other.mean_ - mean_;
  const Vec2<S> d(axis_.x() * delta.x() + axis_.y() * delta.y(), axis_.x() * delta.y() - axis_.y() * delta.x());
  const S na = static_cast<S>(count_);
  const S nb = static_cast<S>(other.count_);
  const S n = na + nb;
  mean_ += delta * (nb / n);
  scatter_ += other_scatter + (d * d.transpose()) * (na * nb / n);
  count_ += other.count_;
}

template <typename S>
Mat2<S> Moments<S>::Scatter() const {
  Mat2<S> r;  // columns: axis and its left normal
  r << axis_.x(), -axis_.y(), axis_.y(), axis_.x();
  return r * scatter_ * r.transpose();
}

template <typename S>
Result<LineEstimate<S>> FitLine(const Moments<S>& moments) {
  const std::size_t n = moments.count();
  if (n < 2) return Status::kTooFewPoints;
  const Mat2<S>& c = moments.frame_scatter();
  const S cuu = c(0, 0);
  const S cvv = c(1, 1);
  const S cuv = c(0, 1);
  const S trace = cuu + cvv;
  const S scale = S(1) + moments.mean().cwiseAbs().maxCoeff();
  const S tiny = ScalarTraits<S>::kEpsilon * scale;
  if (!(trace > static_cast<S>(n) * tiny * tiny)) return Status::kTooFewPoints;  // also NaN
  const S half_diff = (cuu - cvv) / S(2);
  const S radius = std::sqrt(half_diff * half_diff + cuv * cuv);
  const S lambda_max = trace / S(2) + radius;
  // The small eigenvalue as det / lambda_max: no cancellation of large terms.
  const S lambda_min = std::max(S(0), (cuu * cvv - cuv * cuv) / lambda_max);
  // The major axis at angle theta to the frame's, tan(2 theta) =
  // 2 cuv / (cuu - cvv), theta in (-pi/2, pi/2]: its cosine and sine from
  // those of 2 theta (half_diff and cuv over radius) by the half-angle
  // formulas, each taken where it does not cancel. No trigonometry: on a
  // Cortex-M4 the float sine's argument reduction runs in software double.
  S ct = S(1), st = S(0);  // isotropic scatter (radius 0): the frame's axis
  if (radius > S(0)) {
    const S cos2 = half_diff / radius;
    const S sin2 = cuv / radius;
    if (cos2 >= S(0)) {
      ct = std::sqrt((S(1) + cos2) / S(2));
      st = sin2 / (S(2) * ct);
    } else {
      st = std::sqrt((S(1) - cos2) / S(2));
      st = sin2 < S(0) ? -st : st;  // 2 theta = pi for sin2 = +0: theta = pi/2
      ct = sin2 / (S(2) * st);
    }
  }
  const Vec2<S>& a = moments.axis();
  const Vec2<S> direction(a.x() * ct - a.y() * st, a.y() * ct + a.x() * st);
  Vec2<S> normal(-direction.y(), direction.x());
  if (normal.y() < S(0) || (normal.y() == S(0) && normal.x() < S(0))) normal = -normal;
  if (normal.y() < static_cast<S>(kMinNormalZ)) return Status::kBadInput;
  LineEstimate<S> out;
  out.line.normal = normal;
  out.line.offset = -normal.dot(moments.mean());
  out.residual_variance = lambda_min / static_cast<S>(n);
  return out;
}

template <typename S>
PointCounts GateIntoMoments(Span<const ProfilePoint<S>> points, const Line<S>& line, const Vec2<S>& anchor,
                            S band, Moments<S>* inliers) {
  const Vec2<S> p0 = anchor - line.Distance(anchor.x(), anchor.y()) * line.normal;
  const Vec2<S>& axis = inliers->axis();
  const FrameSums<S> sums = AccumulateFrame(points.data(), points.size(), p0.x(), p0.y(), axis.x(), axis.y(),
                                            line.normal.x(), line.normal.y(), band);
  inliers->Merge(MomentsFromSums(sums, p0, axis));
  PointCounts counts;
  counts.valid = static_cast<std::size_t>(sums.valid);
  counts.invalid = points.size() - counts.valid;
  counts.inliers = static_cast<std::size_t>(sums.count);
  return counts;
}

namespace {

// True when the lines of a profile's two halves disagree where they meet:
// in position or in angle by more than max_break_sigmas of the difference's
// own standard deviation (from the noise sigma and each half's spread), and
// in position by more than break_floor_sigmas of the noise (or, for the
// angle, that much across the shorter half). A step beside the plate or a
// kink shows here, even when it lies inside the band; a straight line
// passes with probability 1 - 1e-6 at 5 sigmas.
template <typename S>
bool HalvesBreak(const Moments<S>& a, const Moments<S>& b, S sigma, const RobustFitConfig<S>& config) {
  const std::size_t min_points = config.min_inliers > 3 ? config.min_inliers : 3;
  if (a.count() < min_points || b.count() < min_points || !(sigma > S(0))) return false;
  const Result<LineEstimate<S>> la = FitLine(a);
  const Result<LineEstimate<S>> lb = FitLine(b);
  if (!la.ok() || !lb.ok()) return false;
  // The meeting point: halfway between the halves' centroids.
  const Vec2<S> junction = (a.mean() + b.mean()) / S(2);
  const S da = la->line.Distance(junction.x(), junction.y());
  const S db = lb->line.Distance(junction.x(), junction.y());
  // The spread of each half along its own line (the moments' frame axis is
  // within a fraction of the band of it) and the junction's lever arm.
  const S suu_a = a.frame_scatter()(0, 0);
  const S suu_b = b.frame_scatter()(0, 0);
  if (!(suu_a > S(0)) || !(suu_b > S(0))) return false;
  const Vec2<S> axis = a.axis();
  const S lever_a = axis.dot(junction - a.mean());
  const S lever_b = axis.dot(junction - b.mean());
  const S var_offset = sigma * sigma *
                       (S(1) / static_cast<S>(a.count()) + lever_a * lever_a / suu_a +
                        S(1) / static_cast<S>(b.count()) + lever_b * lever_b / suu_b);
  const S offset_gap = std::abs(da - db);
  const Vec2<S>& na = la->line.normal;
  const Vec2<S>& nb = lb->line.normal;
  const S angle_gap = std::abs(na.x() * nb.y() - na.y() * nb.x());
  const S var_angle = sigma * sigma * (S(1) / suu_a + S(1) / suu_b);
  const S limit = config.max_break_sigmas;
  const S floor = config.break_floor_sigmas * sigma;
  const S shorter = std::sqrt(S(12) * std::min(suu_a / static_cast<S>(a.count()), suu_b / static_cast<S>(b.count())));
  const bool offset_breaks = offset_gap * offset_gap > limit * limit * var_offset && offset_gap > floor;
  const bool angle_breaks = angle_gap * angle_gap > limit * limit * var_angle && angle_gap * shorter > floor;
  return offset_breaks || angle_breaks;
}

}  // namespace

template <typename S>
Result<LineFit<S>> FitLineRobust(Span<const ProfilePoint<S>> points, const RobustFitConfig<S>& config) {
  // 1. A subsample spread evenly over the profile: one valid point per slot,
  // copied in float whatever S is (it only ranks hypotheses; 1.5 KB of stack
  // with the residuals), as two arrays the consensus loop runs over in SIMD.
  // The first, third, ... points go to the front, the others from kScreen
  // on, then close up: the subsample's first `evens` points are every other
  // one of it, the consensus' screen.
  float sub_x[kRobustSubsample];
  float sub_z[kRobustSubsample];
  const std::size_t n = points.size();
  if (n > 0xFFFFFFFFu) return Status::kCapacityExceeded;
  const std::size_t slots = n < kRobustSubsample ? n : kRobustSubsample;
  const std::uint32_t m = DrawSubsample(points.data(), n, slots, sub_x, sub_z);
  const std::uint32_t evens = (m + 1) / 2;  // the points alternate: first, third, ... to the front
  const std::uint32_t odds = m / 2;
  if (m < 2) return Status::kTooFewPoints;
  if (evens < kScreen) {  // fewer slots than the subsample's, or slots without a valid point
    for (std::uint32_t k = 0; k < odds; ++k) {
      sub_x[evens + k] = sub_x[kScreen + k];
      sub_z[evens + k] = sub_z[kScreen + k];
    }
  }
  // Above kScreen points the consensus screens on the evens: its pairs as
  // well apart, at half the residuals a hypothesis.
  const auto screen_of = [](std::uint32_t all, std::uint32_t first) { return all > kScreen ? first : all; };

  // 2. Least median of squares over point pairs that are well apart.
  const Hypothesis best = ConsensusSearch(sub_x, sub_z, screen_of(m, evens), m);
  if (best.bucket == kBucketOfInf) return Status::kTooFewPoints;
  Line<S> best_line;
  best_line.normal = Vec2<S>(static_cast<S>(best.nx), static_cast<S>(best.nz));
  const Vec2<S> best_anchor(static_cast<S>(best.xi), static_cast<S>(best.zi));
  best_line.offset = -best_line.normal.dot(best_anchor);

  // 3. Refit the subsample's inliers for a better line and noise scale.
  const S k = config.band_sigmas;
  const S truncation = TruncatedVarianceFactor(k);
  const S small_sample = m > 2 ? S(1) + S(5) / static_cast<S>(m - 2) : S(1);
  const S sigma0 = S(1.4826) * small_sample * static_cast<S>(BucketMiddle(best.bucket));
  const S band0 = BandFor(sigma0, config);
  // The same subsample again at the points' own precision (in float the
  // copy is exact; in double the profile is walked again), summed in the
  // hypothesis' frame about its anchor (a point on it): no division and no
  // chain of dependent updates per point, as Moments::Add would have.
  const Vec2<S> axis0 = Direction(best_line);
  FrameSums<S> sub_sums;
  if constexpr (std::is_same_v<S, float>) {
    // The copy's two arrays: the same sums as a SIMD reduction.
    const float ax = best_anchor.x(), az = best_anchor.y();
    const float nx = best_line.normal.x(), nz = best_line.normal.y();
    const float ux = axis0.x(), uz = axis0.y();
    float count = 0.0f, su = 0.0f, sv = 0.0f, suu = 0.0f, suv = 0.0f, svv = 0.0f;
#pragma omp simd reduction(+ : count, su, sv, suu, suv, svv)
    for (std::uint32_t i = 0; i < m; ++i) {
      const float dx = sub_x[i] - ax;
      const float dz = sub_z[i] - az;
      const float distance = nx * dx + nz * dz;
      const bool inside = std::abs(distance) < band0;
      const float v = inside ? distance : 0.0f;
      const float u = inside ? ux * dx + uz * dz : 0.0f;
      count += inside ? 1.0f : 0.0f;
      su += u;
      sv += v;
      suu += u * u;
      suv += u * v;
      svv += v * v;
    }
    sub_sums.count = count;
    sub_sums.su = su;
    sub_sums.sv = sv;
    sub_sums.suu = suu;
    sub_sums.suv = suv;
    sub_sums.svv = svv;
  } else {  // the double build's, point by point
    const auto add = [&](S x, S z) {
      const S dx = x - best_anchor.x();
      const S dz = z - best_anchor.y();
      const S distance = best_line.normal.x() * dx + best_line.normal.y() * dz;
      // Branch-free (the outliers would make a branch mispredict): points
      // outside the band add zeros; selects, not products, so NaN adds none.
      const bool inside = std::abs(distance) < band0;
      const S v = inside ? distance : S(0);
      const S u = inside ? axis0.x() * dx + axis0.y() * dz : S(0);
      sub_sums.count += inside ? S(1) : S(0);
      sub_sums.su += u;
      sub_sums.sv += v;
      sub_sums.suu += u * u;
      sub_sums.suv += u * v;
      sub_sums.svv += v * v;
    };
    ForEachSlotPoint(points.data(), n, slots, [&](std::size_t idx) { add(points[idx].x, points[idx].z); });
  }
  const Moments<S> sub_moments = MomentsFromSums(sub_sums, best_anchor, axis0);
  Line<S> line1 = best_line;
  S band1 = band0;
  const Result<LineEstimate<S>> sub_fit = FitLine(sub_moments);
  if (sub_fit.ok()) {
    line1 = sub_fit->line;
    band1 = BandFor(std::sqrt(sub_fit->residual_variance / truncation), config);
  }  // otherwise keep the hypothesis; the full pass below decides
  Vec2<S> anchor = sub_moments.count() > 0 ? sub_moments.mean() : best_anchor;  // near the data

  // 4. A competing surface: the subsample points off line1's band, searched
  // again (in place: the subsample is not needed after this). A line among
  // them that holds competitor_ratio of line1's points is a second surface
  // (a floor, a fixture), and this profile alone cannot tell which of the
  // two is the plate. Random outliers form no such line: few of them lie
  // within a band of any one line. The verdict waits for the passes below:
  // a profile where no line holds enough points is kTooFewInliers.
  bool competing = false;
  if (config.competitor_ratio < S(1)) {
    std::uint32_t off = 0;
    std::uint32_t off_evens = 0;  // of them among the subsample's evens
    for (std::uint32_t i = 0; i < m; ++i) {  // branch-free: every point is copied, off advances past the far ones
      const bool near = std::abs(line1.Distance(static_cast<S>(sub_x[i]), static_cast<S>(sub_z[i]))) < band1;
      sub_x[off] = sub_x[i];
      sub_z[off] = sub_z[i];
      off += near ? 0u : 1u;
      off_evens = i + 1 == evens ? off : off_evens;
    }
    const std::uint32_t on = m - off;
    const S needed_support = std::max(config.competitor_ratio * static_cast<S>(on), S(kMinCompetitorPoints));
    if (static_cast<S>(off) >= needed_support) {
      const Hypothesis second = ConsensusSearch(sub_x, sub_z, screen_of(off, off_evens), off);
      if (second.bucket != kBucketOfInf) {
        // Its support within twice line1's band: a surface about as smooth.
        const float band2 = 2.0f * static_cast<float>(band1);
        std::uint32_t support = 0;
        for (std::uint32_t i = 0; i < off; ++i) {
          const float d = second.nx * (sub_x[i] - second.xi) + second.nz * (sub_z[i] - second.zi);
          support += std::abs(d) < band2 ? 1u : 0u;
        }
        competing = static_cast<S>(support) >= needed_support;
      }
    }
  }

  // 5. Passes over the whole profile: gate, accumulate, refit, and the band
  // again from the refit's noise, until the band changes by less than a
  // tenth and the line moves by less than a tenth of the band across its
  // inliers (one pass for about two profiles in three; at most max_passes).
  LineFit<S> fit;
  Line<S> gate = line1;
  S band = band1;
  const std::size_t passes = config.max_passes > 0 ? config.max_passes : 1;
  // The two halves of the profile (in its point order) are gated apart, so
  // their lines can be compared afterwards.
  const std::size_t half = n / 2;
  Moments<S> first_half;
  Moments<S> second_half;
  // A stretch [skip_lo, skip_hi) left out (a step beside the plate, 5b):
  // its points count as valid, none as inliers.
  std::size_t skip_lo = 0;
  std::size_t skip_hi = 0;
  const auto gate_part = [&](std::size_t begin, std::size_t end, Moments<S>* into) {
    const std::size_t lo = std::min(std::max(skip_lo, begin), end);
    const std::size_t hi = std::min(std::max(skip_hi, lo), end);
    PointCounts counts;
    if (lo > begin) counts += GateIntoMoments(points.subspan(begin, lo - begin), gate, anchor, band, into);
    for (std::size_t q = lo; q < hi; ++q) {
      const bool finite = IsFinitePoint(points[q].x, points[q].z);
      counts.valid += finite ? 1 : 0;
      counts.invalid += finite ? 0 : 1;
    }
    if (end > hi) counts += GateIntoMoments(points.subspan(hi, end - hi), gate, anchor, band, into);
    return counts;
  };
  // The passes, and (5c) once more from a narrower band when the one they
  // settled on took in outliers.
  for (int attempt = 0; attempt < 2; ++attempt) {
    // Round 0: the passes; round 1 (5b below found a step): again without it.
    for (int round = 0; round < 2; ++round) {
      for (std::size_t pass = 0; pass < passes; ++pass) {
        first_half = Moments<S>(Direction(gate));
        second_half = first_half;
        fit.counts = gate_part(0, half, &first_half);
        fit.counts += gate_part(half, n, &second_half);
        fit.moments = first_half;
        fit.moments.Merge(second_half);
        fit.band = band;
        fit.gate = gate;
        if (fit.counts.valid < 2) return Status::kTooFewPoints;
        if (!EnoughInliers(fit.counts, config)) return Status::kTooFewInliers;
        const Result<LineEstimate<S>> estimate = FitLine(fit.moments);
        if (!estimate.ok()) return estimate.status();
        fit.line = estimate->line;
        fit.sigma = std::sqrt(estimate->residual_variance / truncation);
        const S next_band = BandFor(fit.sigma, config);
        // How far the refit departs from the gate over the inliers' extent
        // (their mean plus and minus sqrt(3) standard deviations along the gate,
        // the moments' frame axis).
        const Vec2<S> mean = fit.moments.mean();
        const Vec2<S> along = Direction(fit.line);
        const S half_extent =
            std::sqrt(S(3) * fit.moments.frame_scatter()(0, 0) / static_cast<S>(fit.moments.count()));
        const Vec2<S> end_a = mean + half_extent * along;
        const Vec2<S> end_b = mean - half_extent * along;
        const S moved =
            std::max(std::abs(gate.Distance(end_a.x(), end_a.y())), std::abs(gate.Distance(end_b.x(), end_b.y())));
        if (std::abs(next_band - band) <= S(0.1) * band && moved <= S(0.1) * band) break;
        gate = fit.line;
        band = next_band;
        anchor = mean;
      }
      if (round == 1 || config.min_step_points == 0) break;

      // 5b. A step beside the plate, a few sigma high: the points of it that
      // the noise carries into the band tilt the line (which then leaves most
      // of the others inside it too), and the halves' test below has too
      // little resolution for a narrow one. What shows it is the mean of the
      // residuals over its stretch. A stride through the profile (twice as
      // many points as the subsample, or every point) gives each side a sum
      // of the residual in sigmas (held to 4; a spike beyond four bands counts
      // as 0) less kStepDrift; the stretch with the largest sum (Kadane's
      // scan) holds a step when that sum reaches kStepThreshold and it spans
      // min_step_points stride points. On a clean profile the sum falls by
      // kStepDrift a point on average, and a rise to the threshold has a
      // chance of about exp(-2 kStepDrift kStepThreshold) from each start. The
      // stretch is left out and the passes run again. The sums run in
      // integers, kStepUnit to a sigma: on a Cortex-M4 a float compare and
      // select takes four instructions, an integer one two or three.
      constexpr std::int32_t kStepThreshold = 10 * kStepUnit;  // 10 sigmas
      const std::size_t stride = n / (2 * slots) > 0 ? n / (2 * slots) : 1;
      // The noise no smaller than the band's floor allows: a noise-free
      // line's residuals are rounding, which is no step.
      const S to_units = S(kStepUnit) / std::max(fit.sigma, config.min_band / config.band_sigmas);
      // Beyond four bands (a spike) a point counts as one on the line. The
      // bound is at most 4 band_sigmas kStepUnit, so the conversion is in
      // range. A NaN bound passes no point; 0 does the same on StepUnits'
      // integer test, which takes no NaN.
      S far = std::min(S(4) * fit.band * to_units, S(1 << 20));
      if (!(far > S(0))) far = S(0);
      // Kadane's scan for each side (LargestStepSums): a running sum that
      // restarts at 0 where it fell to 0, and its largest value; where that
      // was, for a step only, by a second scan, and where the stretch began
      // walking back from its end.
#if defined(PLANECAL_SELECT_BY_BISECTION)
      // On the host the places' units first, in one vectorised pass (the
      // scan below is a chain of dependent steps that cannot be).
      std::int8_t units[kMaxStepPlaces];
      StepUnitsAt(points.data(), n, stride, fit.line.normal.x(), fit.line.normal.y(), fit.line.offset, to_units, far,
                  units);
      const auto units_at = [&](std::size_t place, std::size_t /*idx*/) -> std::int32_t { return units[place]; };
#else
      // Inlined into the scan (-Os made it a call a place, which reloaded the
      // line from the closure each time), on copies of the line and the
      // points' address (through the fit and the span -Os reloaded them from
      // the stack at every place).
      const Line<S> scan_line = fit.line;
      const ProfilePoint<S>* const scan_points = points.data();
      const auto units_at = [scan_line, scan_points, to_units, far](std::size_t /*place*/, std::size_t idx)
                                __attribute__((always_inline)) {
        return StepUnits(scan_line, scan_points[idx], to_units, far);
      };
#endif
      std::int32_t best_up = 0, best_down = 0;
#if defined(PLANECAL_SELECT_BY_BISECTION)
      LargestStepSums(units_at, n, stride, &best_up, &best_down);
#else
      LargestStepSumsAt(points.data(), n, stride, fit.line.normal.x(), fit.line.normal.y(), fit.line.offset, to_units,
                        far, &best_up, &best_down);
#endif
      const bool up = best_up >= best_down;
      const std::int32_t best_sum = up ? best_up : best_down;
      if (best_sum < kStepThreshold) break;
      std::size_t best_end = 0;
      std::int32_t run = 0;
      for (std::size_t place = 0, idx = 0; idx < n; ++place, idx += stride) {
        const std::int32_t z = units_at(place, idx);
        run = AtLeastZero(run) + (up ? z : -z) - kStepDrift;
        if (run >= best_sum) {
          best_end = idx;
          break;
        }
      }
      const std::size_t best_hi = best_end + 1;
      // Back from the end, the stretch's start: where the sum from there to
      // the end first reaches the largest sum.
      std::size_t best_lo = best_hi - 1;
      for (std::int32_t sum = 0;; best_lo -= stride) {
        const std::int32_t z = units_at(best_lo / stride, best_lo);  // stride points are places: exact
        sum += (up ? z : -z) - kStepDrift;
        if (sum >= best_sum || best_lo < stride) break;
      }
      const std::size_t spanned = (best_hi - 1 - best_lo) / stride + 1;
      if (spanned < config.min_step_points) break;
      // Out to the neighbouring stride points either way, a few points more
      // and an eighth of the stretch (the sum starts to rise only some way
      // into the step, where its points first outweigh the drift).
      const std::size_t margin = 2 * stride + 4 + (best_hi - best_lo) / 8;
      skip_lo = best_lo > margin ? best_lo - margin : 0;
      skip_hi = std::min(best_hi + margin, n);
      if (2 * (skip_hi - skip_lo) > n) return Status::kAmbiguous;
      gate = fit.line;
      band = fit.band;
      anchor = fit.moments.mean();
    }

    // 5c. A band widened by outliers. With half the subsample or more off
    // the plate, the consensus' median residual (sigma0) can lie among the
    // outliers, and the band then takes in those nearest the plate (spikes
    // a few tenths of a millimetre off a 0.02 mm line): their share lifts
    // the inliers over min_inlier_fraction, their spread becomes the noise,
    // and the line, right within that noise, is not the plate's fit. The
    // plate's own scale shows in the smallest distances (CoreScale): where
    // the noise is more than twice it, the passes run again from the band
    // of twice that scale (some 9 of the plate's sigmas: CoreScale gives
    // 1.53 of them there; on a clean line that happens to pass the test,
    // about 3), and the plate's points decide alone: a fit of them, or too
    // few inliers. Only where the inliers are under two thirds of the
    // valid points: with a third or more of the profile off the plate can
    // the subsample's median fall among them.
    if (attempt == 1 || !(3 * fit.counts.inliers < 2 * fit.counts.valid)) break;
    const S core = CoreScale(points.data(), n, slots, fit.line, fit.sigma);
    if (!(core > S(0)) || !(fit.sigma > S(2) * core)) break;
    gate = fit.line;
    band = BandFor(S(2) * core, config);
    anchor = fit.moments.mean();
    skip_lo = 0;
    skip_hi = 0;
  }

  // 6. A competing surface, or a final noise far above the consensus'
  // robust scale: something besides the plate's noise lies inside the band
  // (a step of a few sigma).
  if (competing) return Status::kAmbiguous;
  const S robust_sigma = std::max(sigma0, config.min_band / k);
  if (config.max_scale_ratio > S(0) && fit.sigma > config.max_scale_ratio * robust_sigma) return Status::kAmbiguous;
  // The noise no smaller than the band's floor allows (min_band / k): the
  // halves of a noise-free line differ by rounding, which is no step.
  const S break_sigma = std::max(fit.sigma, config.min_band / k);
  if (config.max_break_sigmas > S(0) && HalvesBreak(first_half, second_half, break_sigma, config)) {
    return Status::kAmbiguous;
  }
  return fit;
}

template <typename S>
void CaptureLine<S>::Refit() {
  const Result<LineEstimate<S>> est = FitLine(fit_.moments);
  if (!est.ok()) return;  // keep the previous line; the moments stay exact
  fit_.line = est->line;
  fit_.sigma = std::sqrt(est->residual_variance / TruncatedVarianceFactor(config_.band_sigmas));
  // The capture's noise estimate is better than the first subsample's.
  fit_.band = BandFor(fit_.sigma, config_);
}

template <typename S>
Status CaptureLine<S>::AddChunk(Span<const ProfilePoint<S>> points) {
  if (!has_fit_) {
    const Result<LineFit<S>> first = FitLineRobust(points, config_);
    if (!first.ok()) return first.status();
    fit_ = first.value();
    has_fit_ = true;
    in_first_profile_ = true;
    profile_counts_ = fit_.counts;
    pending_ = Moments<S>(Direction(fit_.line));
    return Status::kOk;
  }
  Moments<S> chunk(Direction(fit_.line));
  const PointCounts c = GateIntoMoments(points, fit_.line, fit_.moments.mean(), fit_.band, &chunk);
  profile_counts_ += c;
  if (in_first_profile_) {
    fit_.moments.Merge(chunk);
    Refit();
  } else {
    pending_.Merge(chunk);
  }
  return Status::kOk;
}

template <typename S>
Status CaptureLine<S>::EndProfile() {
  const PointCounts c = profile_counts_;
  profile_counts_ = PointCounts();
  Moments<S> pending = pending_;
  pending_ = Moments<S>(Direction(fit_.line));
  if (!has_fit_) return Status::kOk;
  const bool enough = c.valid == 0 || EnoughInliers(c, config_);
  if (in_first_profile_) {
    in_first_profile_ = false;
    if (!enough) {
      ++rejected_profiles_;
      has_fit_ = false;
      fit_ = LineFit<S>();
      return Status::kTooFewInliers;
    }
    fit_.counts = c;
    ++accepted_profiles_;
    Refit();
    return Status::kOk;
  }
  if (!enough) {
    ++rejected_profiles_;
    return Status::kTooFewInliers;
  }
  fit_.moments.Merge(pending);
  fit_.counts += c;
  ++accepted_profiles_;
  Refit();
  return Status::kOk;
}

template <typename S>
Status CaptureLine<S>::AddProfile(Span<const ProfilePoint<S>> points) {
  const Status chunk = AddChunk(points);
  if (chunk != Status::kOk) {
    ++rejected_profiles_;
    profile_counts_ = PointCounts();
    return chunk;
  }
  return EndProfile();
}

template <typename S>
void CaptureLine<S>::Reset() {
  *this = CaptureLine(config_);
}

#define PLANECAL_INSTANTIATE_LINE_FIT(S)                                                             \
  template class Moments<S>;                                                                         \
  template class CaptureLine<S>;                                                                     \
  template Result<LineEstimate<S>> FitLine<S>(const Moments<S>&);                                    \
  template PointCounts GateIntoMoments<S>(Span<const ProfilePoint<S>>, const Line<S>&, const Vec2<S>&, S, \
                                          Moments<S>*);                                              \
  template Result<LineFit<S>> FitLineRobust<S>(Span<const ProfilePoint<S>>, const RobustFitConfig<S>&);

PLANECAL_INSTANTIATE_LINE_FIT(float)
PLANECAL_INSTANTIATE_LINE_FIT(double)

}  // namespace planecal
