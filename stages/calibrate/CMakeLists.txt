# groundslam-calibrate: the LiDAR's beam elevations and range bias from the floors (issue 18).
add_library(groundslam_calibrate STATIC calibrate.cpp calibrate_stage.cpp)
target_link_libraries(groundslam_calibrate PUBLIC groundslam_io)
groundslam_warnings(groundslam_calibrate)

groundslam_stage(calibrate SOURCES main.cpp LIBS groundslam_calibrate)
groundslam_test(calibrate_test SOURCES calibrate_test.cpp LIBS groundslam_calibrate)
