// Hooks newlib's semihosting stdio (rdimon) into start-up and exit, so
// printf reaches the host and nothing buffered is lost at exit.
#include <cstdio>

extern "C" void initialise_monitor_handles(void);

extern "C" void planecal_port_init_io(void) { initialise_monitor_handles(); }

extern "C" void planecal_port_flush_io(void) {
  std::fflush(stdout);
  std::fflush(stderr);
}
