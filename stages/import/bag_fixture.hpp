// Test fixture: native sessions written as ROS 1 bags with rosbag_storage,
// the way drivers record them (light header; ROS headers in bag_fixture.cpp).
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "io/session.hpp"

namespace gs::import::testing {

struct BagWriteOptions {
  std::string convention = "velodyne";  // velodyne: float32 `time` [s]; ouster: uint32 `t` [ns]
  std::string compression = "none";     // none | bz2 | lz4
  bool stamp_at_sweep_end = false;      // header.stamp at the sweep's end, per-point times negative
  bool nan_point_per_scan = false;      // one NaN point added to every cloud
  bool empty_clouds = false;            // clouds with no points
  bool wheel_as_twist = false;          // geometry_msgs/TwistStamped instead of nav_msgs/Odometry
  bool second_cloud_topic = false;      // also /points_2, a second PointCloud2 topic
  bool chatter_topic = false;           // also /chatter, std_msgs/String
  bool tf_static = false;               // also /tf_static: base_link -> lidar, base_link -> imu
};

extern const double kBagTfLidarXyz[3];  // base_link -> lidar translation [m], no rotation
extern const double kBagTfImuXyz[3];    // base_link -> imu translation [m], 90 deg about z

// Writes the session's scans (/velodyne_points), `imu` (/imu/data) and
// `wheel` (/odom or /twist) into `bag`.
void write_bag(const io::Session& session, const std::vector<io::ImuSample>& imu,
               const std::vector<io::WheelSample>& wheel, const std::filesystem::path& bag,
               const BagWriteOptions& options);

}  // namespace gs::import::testing
