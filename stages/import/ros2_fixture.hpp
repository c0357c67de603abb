// Test fixture: native sessions written as ROS 2 bags, with a writer of the
// subset of MCAP, rosbag2-sqlite3, metadata.yaml and CDR that the import
// tests need (independent of the readers; no ROS install).
#pragma once

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "io/session.hpp"

namespace gs::import::testing {

struct Ros2WriteOptions {
  std::string storage = "mcap";        // mcap | sqlite3
  std::string compression = "none";    // MCAP chunks: none | zstd | lz4 | any other name (records kept raw)
  bool big_endian = false;             // CDR and point data big-endian
  bool summary = true;                 // MCAP: summary with schemas, channels and chunk indexes
  bool chunked = true;                 // MCAP: messages in chunks (else directly in the data section)
  size_t messages_per_chunk = 40;      // MCAP chunk size
  size_t files = 1;                    // split bag: storage files of a rosbag2 folder
  bool message_compression = false;    // rosbag2 compression_mode MESSAGE (each message zstd)
  bool file_compression = false;       // rosbag2 compression_mode FILE (each storage file zstd, NAME_k.EXT.zstd)
  bool tf_static = false;              // /tf_static: base_link -> lidar, base_link -> imu
  bool tf_at_run_time = false;         // the same transforms on /tf instead
  std::string convention = "velodyne";  // velodyne: float32 `time` [s]; ouster: uint32 `t` [ns]
  bool wheel_as_twist = false;          // geometry_msgs/msg/TwistStamped instead of nav_msgs/msg/Odometry
  size_t short_cloud_bytes = 0;         // the first cloud's CDR cut short by this many bytes
};

// The tf_static the fixture writes (Ros2WriteOptions::tf_static).
extern const double kTfLidarXyz[3];  // base_link -> lidar translation [m], no rotation
extern const double kTfImuXyz[3];    // base_link -> imu translation [m], 90 deg about z

// Writes the session's scans (/velodyne_points), `imu` (/imu/data) and
// `wheel` (/odom or /twist) as a rosbag2 folder `dir`: metadata.yaml and
// NAME_0.mcap|db3 ... (NAME = the folder's name). Returns the storage files.
std::vector<std::filesystem::path> write_ros2_bag(const io::Session& session, const std::vector<io::ImuSample>& imu,
                                                  const std::vector<io::WheelSample>& wheel,
                                                  const std::filesystem::path& dir, const Ros2WriteOptions& options);

}  // namespace gs::import::testing
