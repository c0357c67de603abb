# groundslam-evaluate: trajectory errors against ground truth.
add_library(groundslam_evaluate STATIC align.cpp metrics.cpp tilt.cpp evaluate.cpp)
target_link_libraries(groundslam_evaluate PUBLIC groundslam_io)
groundslam_warnings(groundslam_evaluate)

groundslam_stage(evaluate SOURCES main.cpp LIBS groundslam_evaluate CLI11::CLI11)
groundslam_test(evaluate_test SOURCES evaluate_test.cpp LIBS groundslam_evaluate)
