# groundslam-loop-close: Ground-SLAM (paper §IV-E, Fig. 5); Ceres lives in pipeline/pose_graph_solve.cpp and pose_graph_factors.*.
add_library(groundslam_loop-close STATIC loop_close.cpp)
target_link_libraries(groundslam_loop-close PUBLIC groundslam_io)
groundslam_warnings(groundslam_loop-close)

groundslam_stage(loop-close SOURCES main.cpp LIBS groundslam_loop-close)
groundslam_test(loop-close_test SOURCES loop_close_test.cpp LIBS groundslam_loop-close)
