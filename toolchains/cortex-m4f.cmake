# Cortex-M4F: single-precision FPU only (double is software-emulated).
set(PLANECAL_ARM_CPU_FLAGS "-mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard")
set(PLANECAL_TARGET_CPU cortex-m4)
set(PLANECAL_QEMU_MACHINE mps2-an386)
set(PLANECAL_BENCH_CORE m4f)  # the key of scripts/target-bench results and budgets
set(PLANECAL_ARM_SINGLE_PRECISION_FPU ON)
include(${CMAKE_CURRENT_LIST_DIR}/arm-none-eabi-common.cmake)
