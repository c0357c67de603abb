# Test helpers, and the end-to-end tests that run the stage binaries.
add_library(groundslam_testing STATIC testing.cpp box_session.cpp)
target_include_directories(groundslam_testing PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(groundslam_testing PUBLIC groundslam_io nlohmann_json::nlohmann_json GTest::gtest)
groundslam_warnings(groundslam_testing)

groundslam_test(e2e_test SOURCES e2e_test.cpp LIBS groundslam_io)

# The maps read back with PCL and OctoMap (the receiving teams' libraries;
# PCL only here, in one translation unit). PCL through pkg-config: Debian's
# PCLConfig.cmake drags in VTK, whose targets fail to configure without MPI.
pkg_check_modules(PCL_IO QUIET IMPORTED_TARGET pcl_io)
find_package(octomap QUIET)
# io::read_pcd against PCL's own writer (PCL only in that translation unit).
if(PCL_IO_FOUND)
  groundslam_test(pcl_pcd_test SOURCES pcl_pcd_test.cpp LIBS groundslam_io PkgConfig::PCL_IO)
endif()
if(PCL_IO_FOUND AND octomap_FOUND)
  groundslam_test(maps_readback_test SOURCES maps_readback_test.cpp LIBS groundslam_io PkgConfig::PCL_IO ${OCTOMAP_LIBRARIES})
  target_include_directories(maps_readback_test SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
else()
  message(WARNING "PCL (pkg-config pcl_io) or OctoMap not found: maps_readback_test is not built (scripts/install-deps installs them)")
endif()

# ENGINE=slurm on a one-node Slurm the test starts itself (label slurm:
# `ctest -LE slurm` leaves it out; it skips, saying why, where Slurm cannot start).
groundslam_test(slurm_test SOURCES slurm_test.cpp LIBS groundslam_io LABELS slurm)
