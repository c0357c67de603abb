# groundslam-optimize: Ground-Odom (paper §IV-E); Ceres lives in pipeline/pose_graph_solve.cpp and pose_graph_factors.*.
add_library(groundslam_optimize STATIC optimize.cpp)
target_link_libraries(groundslam_optimize PUBLIC groundslam_io)
groundslam_warnings(groundslam_optimize)

groundslam_stage(optimize SOURCES main.cpp LIBS groundslam_optimize)
groundslam_test(optimize_test SOURCES optimize_test.cpp LIBS groundslam_optimize groundslam_associate)
