// Reset handler, vector table and fault handlers for Cortex-M (mps2 boards).
#include <cstddef>
#include <cstdint>
#include <cstring>

#include "planecal/assert.h"
#include "planecal_port/cortex_m.h"

extern "C" {
// Symbols from mps2.ld.
extern std::uint32_t __data_load__;
extern std::uint32_t __data_start__;
extern std::uint32_t __data_end__;
extern std::uint32_t __bss_start__;
extern std::uint32_t __bss_end__;
extern std::uint32_t __stack_limit__;
extern std::uint32_t __stack_top__;

void __libc_init_array(void);

// Overridden by the stdio backend; images without stdio need no set-up.
__attribute__((weak)) void planecal_port_init_io(void) {}
__attribute__((weak)) void planecal_port_flush_io(void) {}

// __libc_init_array calls these; with -nostartfiles nothing else defines them.
void _init(void) {}
void _fini(void) {}

void planecal_reset_handler(void);  // reset.c: start-up, main, exit
void planecal_port_startup(void);
[[noreturn]] void planecal_port_exit(int code);
}

namespace {

constexpr std::uint32_t kStackPaint = 0xC0FFEE55u;

[[noreturn]] void Fault(const char* name) {
  planecal::port::SemihostWrite("FAULT: ");
  planecal::port::SemihostWrite(name);
  planecal::port::SemihostWrite("\n");
  planecal::port::SemihostExit(planecal::port::kExitFault);
}

extern "C" void NmiHandler(void) { Fault("NMI"); }
extern "C" void HardFaultHandler(void) { Fault("HardFault"); }
extern "C" void MemManageHandler(void) { Fault("MemManage"); }
extern "C" void BusFaultHandler(void) { Fault("BusFault"); }
extern "C" void UsageFaultHandler(void) { Fault("UsageFault"); }
extern "C" void UnexpectedHandler(void) { Fault("unexpected exception or interrupt"); }

using Handler = void (*)(void);

// Paints the unused part of the main stack so StackHighWaterBytes can find
// the deepest use. Runs before anything deep is on the stack.
__attribute__((noinline)) void PaintStack() {
  std::uint32_t* here = reinterpret_cast<std::uint32_t*>(__builtin_frame_address(0));
  // Leave a margin below the current frame.
  std::uint32_t* stop = here - 64;
  for (std::uint32_t* p = &__stack_limit__; p < stop; ++p) *p = kStackPaint;
}

}  // namespace

// SysTick: a fault unless an image defines planecal_systick_handler (the
// target benchmark counts the timer's wraps with it).
extern "C" __attribute__((weak)) void planecal_systick_handler(void) { Fault("unexpected SysTick"); }

extern "C" __attribute__((used, section(".isr_vector"))) const Handler planecal_vector_table[48] = {
    reinterpret_cast<Handler>(&__stack_top__),
    planecal_reset_handler,
    NmiHandler,
    HardFaultHandler,
    MemManageHandler,
    BusFaultHandler,
    UsageFaultHandler,
    UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler,  // reserved
    UnexpectedHandler,  // SVCall
    UnexpectedHandler,  // DebugMonitor
    UnexpectedHandler,  // reserved
    UnexpectedHandler,  // PendSV
    planecal_systick_handler,  // SysTick
    // External interrupts: none is enabled; any that fires is a fault.
    UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler,
    UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler,
    UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler,
    UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler,
    UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler,
    UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler, UnexpectedHandler,
    UnexpectedHandler, UnexpectedHandler,
};

extern "C" void planecal_port_startup(void) {
#if defined(__ARM_FP)
  // Full access to CP10 and CP11 (the FPU) before any float instruction.
  volatile std::uint32_t* cpacr = reinterpret_cast<volatile std::uint32_t*>(0xE000ED88u);
  *cpacr |= (0xFu << 20);
  __asm__ volatile("dsb\n\tisb" ::: "memory");
#endif
  // Trap divide by zero and unaligned access as UsageFault, so they cannot
  // pass silently (CCR at 0xE000ED14: DIV_0_TRP is bit 4).
  volatile std::uint32_t* ccr = reinterpret_cast<volatile std::uint32_t*>(0xE000ED14u);
  *ccr |= (1u << 4);
  // Enable the MemManage, BusFault and UsageFault handlers (SHCSR).
  volatile std::uint32_t* shcsr = reinterpret_cast<volatile std::uint32_t*>(0xE000ED24u);
  *shcsr |= (1u << 16) | (1u << 17) | (1u << 18);

  const std::size_t data_bytes = static_cast<std::size_t>(reinterpret_cast<char*>(&__data_end__) -
                                                          reinterpret_cast<char*>(&__data_start__));
  std::memcpy(&__data_start__, &__data_load__, data_bytes);
  const std::size_t bss_bytes = static_cast<std::size_t>(reinterpret_cast<char*>(&__bss_end__) -
                                                         reinterpret_cast<char*>(&__bss_start__));
  std::memset(&__bss_start__, 0, bss_bytes);
  PaintStack();

  planecal_port_init_io();
  __libc_init_array();
}

extern "C" void planecal_port_exit(int code) {
  planecal_port_flush_io();
  planecal::port::SemihostExit(code);
}

namespace planecal::port {

std::size_t StackSizeBytes() {
  return static_cast<std::size_t>(reinterpret_cast<char*>(&__stack_top__) -
                                  reinterpret_cast<char*>(&__stack_limit__));
}

std::size_t StaticRamBytes() {
  return static_cast<std::size_t>(reinterpret_cast<char*>(&__bss_end__) - reinterpret_cast<char*>(&__data_start__));
}

std::size_t StackHighWaterBytes() {
  const std::uint32_t* p = &__stack_limit__;
  while (p < &__stack_top__ && *p == kStackPaint) ++p;
  return static_cast<std::size_t>(reinterpret_cast<const char*>(&__stack_top__) -
                                  reinterpret_cast<const char*>(p));
}

}  // namespace planecal::port

extern "C" void planecal_assert_failed(const char* file, int line, const char* expr) {
  (void)line;
  planecal::port::SemihostWrite("planecal assertion failed: ");
  planecal::port::SemihostWrite(expr);
  planecal::port::SemihostWrite(" at ");
  planecal::port::SemihostWrite(file);
  planecal::port::SemihostWrite("\n");
  planecal::port::SemihostExit(planecal::port::kExitAssert);
}
