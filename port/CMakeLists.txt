# port/: platform backends. port/host for the build machine, port/cortex_m
# for bare-metal Cortex-M (mps2 boards under QEMU).
if(PLANECAL_TARGET_BUILD)
  add_subdirectory(cortex_m)
else()
  add_subdirectory(host)
endif()
add_subdirectory(demo)
