# The core every stage shares: geometry, config, the stage runtime.
add_library(groundslam_pipeline STATIC
  config.cpp
  files.cpp
  geometry.cpp
  gicp.cpp
  log.cpp
  motion.cpp
  parallel.cpp
  plane.cpp
  pose_graph_factors.cpp
  pose_graph_io.cpp
  pose_graph_solve.cpp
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
# Ceres (LM with SuiteSparse) for pose_graph_factors.cpp and pose_graph_solve.cpp only (through the
# internal pose_graph_factors.hpp); its headers stay out of pose_graph.hpp.
find_package(Ceres REQUIRED)
target_link_libraries(groundslam_pipeline PRIVATE Ceres::ceres)
groundslam_warnings(groundslam_pipeline)

groundslam_test(pipeline_test
  SOURCES config_test.cpp files_test.cpp geometry_test.cpp parallel_test.cpp
  LIBS groundslam_pipeline)

groundslam_test(registration_test SOURCES registration_test.cpp sliding_map_test.cpp motion_test.cpp LIBS groundslam_pipeline groundslam_io)

groundslam_test(gicp_test SOURCES gicp_test.cpp LIBS groundslam_pipeline groundslam_io)

groundslam_test(plane_test SOURCES plane_test.cpp LIBS groundslam_pipeline)

groundslam_test(pose_graph_test SOURCES pose_graph_test.cpp LIBS groundslam_pipeline)

# The GNU make plugin that lets `make map` exit with the failing stage's code
# (make_exit.cpp); build/lib/groundslam_make_exit.so, loaded by the Makefile.
find_file(GNUMAKE_H gnumake.h)
if(GNUMAKE_H)
  add_library(groundslam_make_exit MODULE make_exit.cpp)
  set_target_properties(groundslam_make_exit PROPERTIES PREFIX "" LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
  if(GROUNDSLAM_SANITIZE)
    # make, which loads it, is not instrumented: an ASan-built plugin fails to load.
    target_compile_options(groundslam_make_exit PRIVATE -fno-sanitize=all)
    target_link_options(groundslam_make_exit PRIVATE -fno-sanitize=all)
  endif()
else()
  message(WARNING "gnumake.h not found (package make): make map exits 2 on any failure")
endif()
