# Cortex-M7 with the double-precision FPU (fpv5-d16).
set(PLANECAL_ARM_CPU_FLAGS "-mcpu=cortex-m7 -mfpu=fpv5-d16 -mfloat-abi=hard")
set(PLANECAL_TARGET_CPU cortex-m7)
set(PLANECAL_QEMU_MACHINE mps2-an500)
set(PLANECAL_BENCH_CORE m7)  # the key of scripts/target-bench results and budgets
set(PLANECAL_ARM_SINGLE_PRECISION_FPU OFF)
include(${CMAKE_CURRENT_LIST_DIR}/arm-none-eabi-common.cmake)
