// Cortex-M port services: semihosting output and exit, stack high-water mark.
#pragma once

#include <cstddef>

namespace planecal::port {

// Exit codes that reach the shell through semihosting.
inline constexpr int kExitFault = 3;      // a fault handler ran
inline constexpr int kExitAssert = 4;     // PLANECAL_ASSERT failed

// Writes a NUL-terminated string to the host console (semihosting SYS_WRITE0).
void SemihostWrite(const char* text);

// Ends the program with an exit status the shell sees (SYS_EXIT_EXTENDED).
[[noreturn]] void SemihostExit(int code);

// Bytes of the main stack that have ever been used since reset (the stack is
// painted at reset and scanned here).
std::size_t StackHighWaterBytes();

// Size of the main stack region from the linker script.
std::size_t StackSizeBytes();

// Bytes of .data and .bss: the image's static RAM.
std::size_t StaticRamBytes();

}  // namespace planecal::port
