# Included by ctest after the discovered GoogleTest cases (tests/CMakeLists.txt).
# ctest starts the costliest tests first, and on a clean build (CI) it has no
# timing record yet (Testing/Temporary/CTestCostData.txt): without these a
# long test can start last and run alone on one core while the other idles
# (the plan tool's study from a session alone did: 70 s under the sanitizers,
# the last 40 s of the host preset's tests). The costs are the seconds each
# took in that preset on the 2-core CI machine; a name a build does not have
# is ignored. Once ctest has timed a run, its own record takes over.
foreach(entry
    # host (ASan + UBSan)
    "ToolPlan.NextWithoutACellFromTheSessionAlone|70"
    "ToolImport.VendorRecordingsCalibrateToTruth|19"
    "Tool.HostileSessionsExitWithTheirCodeAndLine|15"
    "Tool.MemoryDoesNotGrowWithTheSession|10"
    # host-release (the Monte Carlo studies)
    "Sweeps.JointSpaceErrorOnFivePlatesIsHonest|113"
    "EnginePlan.PredictionUnderJointSpaceNoise|52"
    "EngineCrlb.FixedPlatePoseNoiseWeightedReachesTheBound|51"
    "ToolPlan.NextRepairsEachRefusal|36"
    "EngineCrlb.SeedProtocolPoseNoiseWeightedReachesTheBound|26")
  string(REPLACE "|" ";" parts "${entry}")
  list(GET parts 0 name)
  list(GET parts 1 cost)
  set_tests_properties("${name}" PROPERTIES COST "${cost}")
endforeach()
