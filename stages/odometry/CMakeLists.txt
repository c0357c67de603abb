# groundslam-odometry: scan-to-map ICP on the sensor-centric sliding map (paper §IV-B).
add_library(groundslam_odometry STATIC odometry.cpp odometry_run.cpp odometry_stage.cpp)
target_link_libraries(groundslam_odometry PUBLIC groundslam_io)
groundslam_warnings(groundslam_odometry)

groundslam_stage(odometry SOURCES main.cpp LIBS groundslam_odometry)
groundslam_test(odometry_test SOURCES odometry_test.cpp LIBS groundslam_odometry)
groundslam_test(odometry_gate_test SOURCES odometry_gate_test.cpp LIBS groundslam_odometry)
