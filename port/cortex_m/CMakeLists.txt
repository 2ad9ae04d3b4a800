# Cortex-M port: start-up, fault handlers, semihosting exit, linker script,
# and the QEMU runner used by ctest.
set(PLANECAL_LINKER_SCRIPT ${CMAKE_CURRENT_SOURCE_DIR}/mps2.ld CACHE INTERNAL "")
set(PLANECAL_QEMU_RUNNER ${CMAKE_CURRENT_SOURCE_DIR}/run_qemu.sh CACHE INTERNAL "")

# Start-up without stdio: reset, vectors, faults, exit, assert backend.
add_library(planecal_port_cortex_m STATIC reset.c startup.cc semihost.cc)
add_library(planecal::port_cortex_m ALIAS planecal_port_cortex_m)
set_target_properties(planecal_port_cortex_m PROPERTIES EXPORT_NAME port_cortex_m)
target_include_directories(planecal_port_cortex_m PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(planecal_port_cortex_m PUBLIC planecal PRIVATE $<BUILD_INTERFACE:planecal_strict_warnings>)
# The mps2 linker script: from the source tree here, from the package
# (share/planecal) once installed.
target_link_options(planecal_port_cortex_m INTERFACE -nostartfiles
  $<BUILD_INTERFACE:-T${PLANECAL_LINKER_SCRIPT}>
  $<INSTALL_INTERFACE:-T$<INSTALL_PREFIX>/${CMAKE_INSTALL_DATADIR}/planecal/mps2.ld>
  -Wl,-Map=$<TARGET_PROPERTY:NAME>.map)
install(TARGETS planecal_port_cortex_m EXPORT planecal-targets)
install(DIRECTORY include/planecal_port DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(FILES mps2.ld DESTINATION ${CMAKE_INSTALL_DATADIR}/planecal)
install(PROGRAMS run_qemu.sh DESTINATION ${CMAKE_INSTALL_DATADIR}/planecal)

# printf to the host through newlib's semihosting library (rdimon). Only
# test and demo images link it: newlib's stdio allocates. An object library,
# so its strong hooks replace the weak defaults of the start-up.
add_library(planecal_port_cortex_m_stdio OBJECT stdio_rdimon.cc)
add_library(planecal::port_cortex_m_stdio ALIAS planecal_port_cortex_m_stdio)
set_target_properties(planecal_port_cortex_m_stdio PROPERTIES EXPORT_NAME port_cortex_m_stdio)
target_link_libraries(planecal_port_cortex_m_stdio PUBLIC planecal_port_cortex_m
  PRIVATE $<BUILD_INTERFACE:planecal_strict_warnings>)
install(TARGETS planecal_port_cortex_m_stdio EXPORT planecal-targets
  OBJECTS DESTINATION ${CMAKE_INSTALL_LIBDIR}/planecal-objects)
target_link_options(planecal_port_cortex_m_stdio INTERFACE --specs=rdimon.specs)

# The heap guard: every object of lib/ (whole archive, no section garbage
# collection) linked with every allocator symbol wrapped, so any reference to
# the heap is an undefined symbol and the link fails.
set(PLANECAL_HEAP_WRAP_FLAGS
  -Wl,--wrap=malloc,--wrap=_malloc_r,--wrap=calloc,--wrap=_calloc_r,--wrap=realloc,--wrap=_realloc_r,--wrap=free,--wrap=_free_r,--wrap=_sbrk,--wrap=_sbrk_r,--wrap=_Znwj,--wrap=_Znaj,--wrap=_ZdlPv,--wrap=_ZdaPv,--wrap=_ZdlPvj,--wrap=_ZdaPvj
  CACHE INTERNAL "")
add_executable(heap_guard heap_guard_main.cc)
target_link_libraries(heap_guard PRIVATE planecal_port_cortex_m planecal_strict_warnings
  -Wl,--whole-archive planecal planecal_math -Wl,--no-whole-archive)
target_link_options(heap_guard PRIVATE --specs=nano.specs --specs=nosys.specs -Wl,--no-gc-sections
  ${PLANECAL_HEAP_WRAP_FLAGS})
set_target_properties(heap_guard PROPERTIES SUFFIX .elf)

# Footprint images (scripts/footprint): a float firmware's use of the library
# and the empty baseline it is measured against. Built, never run.
# footprint_predict is footprint_main that also calls Session::Predict after
# each capture (the per-capture prediction's share of flash and stack).
foreach(image footprint_main footprint_empty footprint_predict)
  if(image STREQUAL "footprint_predict")
    add_executable(${image} footprint_main.cc)
    target_compile_definitions(${image} PRIVATE PLANECAL_FOOTPRINT_PREDICT=1)
  else()
    add_executable(${image} ${image}.cc)
  endif()
  target_link_libraries(${image} PRIVATE planecal_port_cortex_m planecal_strict_warnings)
  target_link_options(${image} PRIVATE --specs=nano.specs --specs=nosys.specs)
  set_target_properties(${image} PROPERTIES SUFFIX .elf)
endforeach()
