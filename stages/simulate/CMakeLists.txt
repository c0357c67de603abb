# groundslam-simulate: synthetic sessions with exact ground truth.
add_library(groundslam_simulate STATIC scene.cpp motion.cpp site.cpp simulate.cpp)
target_include_directories(groundslam_simulate PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(groundslam_simulate PUBLIC groundslam_io groundslam_pipeline)
groundslam_warnings(groundslam_simulate)

groundslam_stage(simulate SOURCES main.cpp LIBS groundslam_simulate CLI11::CLI11)
groundslam_test(simulate_test SOURCES simulate_test.cpp simulate_options_test.cpp LIBS groundslam_simulate)
