// Semihosting calls (ARM "bkpt 0xAB" convention) used for output and exit.
#include <cstdint>

#include "planecal_port/cortex_m.h"

namespace planecal::port {
namespace {

constexpr std::uint32_t kSysWrite0 = 0x04;
constexpr std::uint32_t kSysExitExtended = 0x20;
constexpr std::uint32_t kAdpStoppedApplicationExit = 0x20026;

std::uint32_t SemihostCall(std::uint32_t op, const void* arg) {
  register std::uint32_t r0 __asm__("r0") = op;
  register const void* r1 __asm__("r1") = arg;
  __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}

}  // namespace

void SemihostWrite(const char* text) { SemihostCall(kSysWrite0, text); }

void SemihostExit(int code) {
  // Plain SYS_EXIT reports 0 to the shell whatever the code; the extended
  // call carries the status.
  const std::uint32_t block[2] = {kAdpStoppedApplicationExit, static_cast<std::uint32_t>(code)};
  SemihostCall(kSysExitExtended, block);
  for (;;) {
  }
}

}  // namespace planecal::port
