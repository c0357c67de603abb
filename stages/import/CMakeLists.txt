# groundslam-import: ROS 1 and ROS 2 bags and PCD folders to native sessions.
#
# Debian ships ROS 1's bag libraries without a usable CMake package (their
# catkin config and pkg-config files name ROS 2 pluginlib, which has no .pc),
# so they are found and linked explicitly. Only the .cpp files that read or
# write ROS 1 bags include ROS headers (ros1_bag.cpp, bag_fixture.cpp). ROS 2
# bags are read by our own code (ros2_bag.cpp, mcap.cpp, cdr.cpp) with
# Debian's sqlite3, zstd and lz4.
set(GS_ROS1_LIBS rosbag_storage roscpp_serialization rostime cpp_common console_bridge roslz4
    class_loader ament_index_cpp rcutils rcpputils boost_filesystem bz2)
set(GS_ROS1_LINK "")
foreach(lib ${GS_ROS1_LIBS})
  find_library(GS_ROS1_${lib} NAMES ${lib} REQUIRED)
  list(APPEND GS_ROS1_LINK ${GS_ROS1_${lib}})
endforeach()
add_library(groundslam_ros1 INTERFACE)
# rosbag/bag.h includes pluginlib/class_loader.hpp, whose ROS 2 headers live
# one folder deeper than ROS 1 code expects.
target_include_directories(groundslam_ros1 SYSTEM INTERFACE
  /usr/include/pluginlib /usr/include/class_loader /usr/include/rcutils
  /usr/include/rcpputils /usr/include/ament_index_cpp)
target_link_libraries(groundslam_ros1 INTERFACE ${GS_ROS1_LINK})

find_library(GS_SQLITE3 NAMES sqlite3 REQUIRED)
find_library(GS_ZSTD NAMES zstd REQUIRED)
find_library(GS_LZ4 NAMES lz4 REQUIRED)
add_library(groundslam_ros2_deps INTERFACE)
target_link_libraries(groundslam_ros2_deps INTERFACE ${GS_SQLITE3} ${GS_ZSTD} ${GS_LZ4})

add_library(groundslam_import STATIC import.cpp point_time.cpp bag_common.cpp ros1_bag.cpp bag_check.cpp ros2_bag.cpp
            mcap.cpp cdr.cpp pcd_import.cpp)
target_link_libraries(groundslam_import PUBLIC groundslam_io PRIVATE groundslam_ros1 groundslam_ros2_deps)
groundslam_warnings(groundslam_import)
groundslam_stage(import SOURCES main.cpp LIBS groundslam_import CLI11::CLI11)
groundslam_test(import_test SOURCES import_test.cpp ros2_import_test.cpp bag_fixture.cpp ros2_fixture.cpp
                LIBS groundslam_import groundslam_ros1 groundslam_ros2_deps)
groundslam_test(bag_check_test SOURCES bag_check_test.cpp bag_fixture.cpp LIBS groundslam_import groundslam_ros1)
