# groundslam-associate: ground landmarks and floors (paper §IV-D).
add_library(groundslam_associate STATIC associate.cpp tilt_check.cpp)
target_link_libraries(groundslam_associate PUBLIC groundslam_io)
groundslam_warnings(groundslam_associate)

groundslam_stage(associate SOURCES main.cpp LIBS groundslam_associate)
groundslam_test(associate_test SOURCES associate_test.cpp LIBS groundslam_associate)
