# Test helpers, and the end-to-end tests that run the stage binaries.
add_library(groundslam_testing STATIC testing.cpp)
target_include_directories(groundslam_testing PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(groundslam_testing PUBLIC nlohmann_json::nlohmann_json GTest::gtest)
groundslam_warnings(groundslam_testing)
