# Host port: the assert backend for programs that run on the build machine.
add_library(planecal_port_host STATIC assert_host.cc)
target_link_libraries(planecal_port_host PUBLIC planecal PRIVATE planecal_strict_warnings)
