# groundslam-deskew: IMU + wheel EKF motion for scan compensation (paper §IV-A).
add_library(groundslam_deskew STATIC ekf.cpp estimate_motion.cpp deskew.cpp)
target_link_libraries(groundslam_deskew PUBLIC groundslam_io)
groundslam_warnings(groundslam_deskew)

groundslam_stage(deskew SOURCES main.cpp LIBS groundslam_deskew)
groundslam_test(deskew_test SOURCES deskew_test.cpp LIBS groundslam_deskew)
