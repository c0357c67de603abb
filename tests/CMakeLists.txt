# Test helpers, and the end-to-end tests that run the stage binaries.
add_library(groundslam_testing STATIC testing.cpp box_session.cpp)
target_include_directories(groundslam_testing PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(groundslam_testing PUBLIC groundslam_io nlohmann_json::nlohmann_json GTest::gtest)
groundslam_warnings(groundslam_testing)

groundslam_test(e2e_test SOURCES e2e_test.cpp LIBS groundslam_io)
