# libFuzzer targets, one per reader (make fuzz; GROUNDSLAM_FUZZ=ON, clang).
# Everything else in this build is compiled with -fsanitize=fuzzer-no-link
# too, so the fuzzers see the readers' coverage.
function(groundslam_fuzzer name)
  cmake_parse_arguments(ARG "" "" "LIBS" ${ARGN})
  add_executable(fuzz_${name} fuzz_${name}.cpp)
  target_link_libraries(fuzz_${name} PRIVATE ${ARG_LIBS})
  target_include_directories(fuzz_${name} PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  set_target_properties(fuzz_${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fuzz)
  set(GROUNDSLAM_FUZZERS ${GROUNDSLAM_FUZZERS} fuzz_${name} PARENT_SCOPE)
endfunction()

groundslam_fuzzer(pcd LIBS groundslam_io)
groundslam_fuzzer(ply LIBS groundslam_io)
groundslam_fuzzer(kitti_bin LIBS groundslam_io)
groundslam_fuzzer(session_yaml LIBS groundslam_io)
groundslam_fuzzer(sensor_csv LIBS groundslam_io)
groundslam_fuzzer(poses LIBS groundslam_io)
groundslam_fuzzer(json LIBS groundslam_optimize groundslam_associate groundslam_keyframe_export)
groundslam_fuzzer(bag LIBS groundslam_import)
groundslam_fuzzer(ros2 LIBS groundslam_import)

# The seed corpus: valid files as the writers make them.
add_executable(fuzz_seeds fuzz_seeds.cpp ${PROJECT_SOURCE_DIR}/stages/import/bag_fixture.cpp
                          ${PROJECT_SOURCE_DIR}/stages/import/ros2_fixture.cpp)
target_include_directories(fuzz_seeds PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(fuzz_seeds PRIVATE groundslam_import groundslam_ros1 groundslam_ros2_deps)
set_target_properties(fuzz_seeds PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fuzz)

add_custom_target(fuzzers DEPENDS ${GROUNDSLAM_FUZZERS} fuzz_seeds)
