# groundslam-ground-fit: the ground plane under each key-frame (paper §IV-C).
add_library(groundslam_ground-fit STATIC ground_fit.cpp)
target_link_libraries(groundslam_ground-fit PUBLIC groundslam_io)
groundslam_warnings(groundslam_ground-fit)

groundslam_stage(ground-fit SOURCES main.cpp LIBS groundslam_ground-fit)
groundslam_test(ground-fit_test SOURCES ground_fit_test.cpp LIBS groundslam_ground-fit)
