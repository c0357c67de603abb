# The core every stage shares: geometry, config, the stage runtime.
add_library(groundslam_pipeline STATIC
  config.cpp
  files.cpp
  geometry.cpp
  gicp.cpp
  log.cpp
  motion.cpp
  plane.cpp
  pose_graph.cpp
  qa.cpp
  registration.cpp
  runtime.cpp
  sliding_map.cpp)
target_include_directories(groundslam_pipeline PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(groundslam_pipeline
  PUBLIC Eigen3::Eigen yaml-cpp nlohmann_json::nlohmann_json OpenMP::OpenMP_CXX
  PRIVATE CLI11::CLI11 PkgConfig::XXHASH)
target_compile_definitions(groundslam_pipeline PRIVATE
  GROUNDSLAM_CONFIG_DIR="${PROJECT_SOURCE_DIR}/config"
  GROUNDSLAM_VERSION="${PROJECT_VERSION}")
# Ceres (LM with SuiteSparse) for pose_graph.cpp only; its headers stay out of pose_graph.hpp.
find_package(Ceres REQUIRED)
target_link_libraries(groundslam_pipeline PRIVATE Ceres::ceres)
groundslam_warnings(groundslam_pipeline)

groundslam_test(pipeline_test
  SOURCES config_test.cpp files_test.cpp geometry_test.cpp
  LIBS groundslam_pipeline)

groundslam_test(registration_test SOURCES registration_test.cpp sliding_map_test.cpp motion_test.cpp LIBS groundslam_pipeline groundslam_io)

groundslam_test(gicp_test SOURCES gicp_test.cpp LIBS groundslam_pipeline groundslam_io)

groundslam_test(plane_test SOURCES plane_test.cpp LIBS groundslam_pipeline)

groundslam_test(pose_graph_test SOURCES pose_graph_test.cpp LIBS groundslam_pipeline)
