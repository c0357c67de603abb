# Every on-disk format.
add_library(groundslam_io STATIC
  pcd.cpp
  lzf.cpp
  local_map.cpp
  text.cpp
  trajectory.cpp
  session.cpp
  json_artifact.cpp
  scan_reader.cpp
  lidar_calibration.cpp
  point_time.cpp
  deskew_tilt.cpp
  tilt_check.cpp)
target_include_directories(groundslam_io PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(groundslam_io PUBLIC groundslam_pipeline)
groundslam_warnings(groundslam_io)

groundslam_test(io_test SOURCES io_test.cpp readers_regression_test.cpp local_map_test.cpp LIBS groundslam_io)
