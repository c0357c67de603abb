// Bags of either ROS as one kind of source for the importer: the messages it
// takes (PointCloud2, Imu, Odometry / TwistStamped, TFMessage) in a form
// that names no ROS version, and the interface a bag reader implements.
// bag_common.cpp holds everything that does not depend on how a bag is
// stored or serialized (topic choice, per-point time, stamps, the session
// written); ros1_bag.cpp and ros2_bag.cpp read the bags. No ROS header here.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace gs::import::detail {

// sensor_msgs PointField datatypes (the same numbers in ROS 1 and ROS 2).
enum PointType : uint8_t { kInt8 = 1, kUint8, kInt16, kUint16, kInt32, kUint32, kFloat32, kFloat64 };

struct CloudField {
  std::string name;
  uint32_t offset = 0;    // [bytes] from the start of a point
  uint8_t datatype = 0;   // PointType
  uint32_t count = 1;     // values of the field per point
};

// sensor_msgs PointCloud2.
struct CloudMsg {
  double stamp_s = 0.0;  // header.stamp; exactly 0 when unset
  std::string frame_id;
  uint32_t height = 0, width = 0, point_step = 0, row_step = 0;
  bool is_bigendian = false;  // byte order of `data`
  bool is_dense = false;
  std::vector<CloudField> fields;
  std::vector<uint8_t> data;
};

// sensor_msgs Imu: the rates and accelerations the session keeps.
struct ImuMsg {
  double stamp_s = 0.0;
  std::string frame_id;
  Eigen::Vector3d gyro = Eigen::Vector3d::Zero();   // angular_velocity [rad/s]
  Eigen::Vector3d accel = Eigen::Vector3d::Zero();  // linear_acceleration [m/s^2]
};

// Forward speed: nav_msgs Odometry twist.twist.linear.x (child frame) or
// geometry_msgs TwistStamped twist.linear.x.
struct WheelMsg {
  double stamp_s = 0.0;
  double v_mps = 0.0;
};

// One transform of a tf2_msgs TFMessage (tf_static).
struct TransformMsg {
  std::string parent, child;
  Eigen::Isometry3d T_parent_child = Eigen::Isometry3d::Identity();
};

struct TopicInfo {
  std::string topic, type;  // type as the bag names it (sensor_msgs/PointCloud2, sensor_msgs/msg/PointCloud2)
  size_t messages = 0;
  double first_s = 0.0, last_s = 0.0;  // record times of the first and last message
};

// "pkg/msg/Name" (ROS 2) and "pkg/Name" (ROS 1) compare as "pkg/Name".
std::string canonical_type(const std::string& type);

// One message of a bag, decoded on demand. Each decoder throws InputError
// naming where() when the message is not what its type says.
class BagMessage {
 public:
  virtual ~BagMessage() = default;
  virtual const std::string& topic() const = 0;
  virtual double record_s() const = 0;  // the bag's record (log) time
  virtual std::string where() const = 0;  // "FILE: TOPIC message N (...)" for errors
  virtual CloudMsg cloud() const = 0;
  virtual ImuMsg imu() const = 0;
  virtual WheelMsg wheel() const = 0;  // Odometry or TwistStamped, by the topic's type
  virtual std::vector<TransformMsg> transforms() const = 0;
};

// A bag of either storage. Errors of the storage are InputErrors naming the
// file and the record.
class BagSource {
 public:
  virtual ~BagSource() = default;
  // Every topic with its type, count and record-time span.
  virtual std::vector<TopicInfo> topics() = 0;
  // What describe_bag reports beyond the topics: format, version, size,
  // compression, storage files.
  virtual nlohmann::json facts() = 0;
  // The messages of `topics` in the bag's order (record order in each file,
  // files in order). `fn` returns false to stop.
  virtual void read(const std::vector<std::string>& topics, const std::function<bool(const BagMessage&)>& fn) = 0;
};

std::unique_ptr<BagSource> open_ros1_bag(const std::filesystem::path& bag);
// A rosbag2 folder (metadata.yaml with .db3 or .mcap files), a single .mcap
// file or a single .db3 file.
std::unique_ptr<BagSource> open_ros2_bag(const std::filesystem::path& bag);
// True for what open_ros2_bag reads: a folder, or a file starting with the
// MCAP or SQLite magic (or named *.mcap / *.db3).
bool is_ros2_bag(const std::filesystem::path& bag);

}  // namespace gs::import::detail
