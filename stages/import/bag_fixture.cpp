#include "stages/import/bag_fixture.hpp"

#include <geometry_msgs/TransformStamped.h>
#include <geometry_msgs/TwistStamped.h>
#include <nav_msgs/Odometry.h>
#include <rosbag/bag.h>
#include <sensor_msgs/Imu.h>
#include <sensor_msgs/PointCloud2.h>
#include <std_msgs/String.h>

#include <cmath>
#include <cstring>

// tf2_msgs/TFMessage for ROS 1, which Debian does not package: the message
// and the traits rosbag needs to write it.
namespace gs::import::testing {
struct TFMessage {
  std::vector<geometry_msgs::TransformStamped> transforms;
};
}  // namespace gs::import::testing

namespace ros::message_traits {
template <>
struct MD5Sum<gs::import::testing::TFMessage> {
  static const char* value() { return "94810edda583a504dfda3829e70d7eec"; }
  static const char* value(const gs::import::testing::TFMessage&) { return value(); }
};
template <>
struct DataType<gs::import::testing::TFMessage> {
  static const char* value() { return "tf2_msgs/TFMessage"; }
  static const char* value(const gs::import::testing::TFMessage&) { return value(); }
};
template <>
struct Definition<gs::import::testing::TFMessage> {
  static const char* value() { return "geometry_msgs/TransformStamped[] transforms\n"; }
  static const char* value(const gs::import::testing::TFMessage&) { return value(); }
};
}  // namespace ros::message_traits

namespace ros::serialization {
template <>
struct Serializer<gs::import::testing::TFMessage> {
  template <typename Stream, typename T>
  inline static void allInOne(Stream& stream, T m) {
    stream.next(m.transforms);
  }
  ROS_DECLARE_ALLINONE_SERIALIZER
};
}  // namespace ros::serialization

namespace gs::import::testing {

const double kBagTfLidarXyz[3] = {0.4, 0.0, 1.5};
const double kBagTfImuXyz[3] = {-0.1, 0.05, 0.2};

namespace {

geometry_msgs::TransformStamped transform(const std::string& child, const double xyz[3], double qz, double qw) {
  geometry_msgs::TransformStamped t;
  t.header.frame_id = "base_link";
  t.child_frame_id = child;
  t.transform.translation.x = xyz[0];
  t.transform.translation.y = xyz[1];
  t.transform.translation.z = xyz[2];
  t.transform.rotation.z = qz;
  t.transform.rotation.w = qw;
  return t;
}

void add_field(sensor_msgs::PointCloud2& msg, const std::string& name, uint8_t datatype, uint32_t bytes) {
  sensor_msgs::PointField f;
  f.name = name;
  f.offset = msg.point_step;
  f.datatype = datatype;
  f.count = 1;
  msg.fields.push_back(f);
  msg.point_step += bytes;
}

template <class T>
void put(uint8_t* p, const sensor_msgs::PointField& f, T value) {
  std::memcpy(p + f.offset, &value, sizeof(T));
}

// x y z intensity ring time, built by hand as drivers do.
sensor_msgs::PointCloud2 to_msg(const PointCloud& cloud, double stamp_s, const BagWriteOptions& o) {
  sensor_msgs::PointCloud2 msg;
  const double time_offset_s = o.stamp_at_sweep_end ? -0.1 : 0.0;
  msg.header.stamp = ros::Time(stamp_s - time_offset_s);
  msg.header.frame_id = "lidar";
  add_field(msg, "x", sensor_msgs::PointField::FLOAT32, 4);
  add_field(msg, "y", sensor_msgs::PointField::FLOAT32, 4);
  add_field(msg, "z", sensor_msgs::PointField::FLOAT32, 4);
  add_field(msg, "intensity", sensor_msgs::PointField::FLOAT32, 4);
  add_field(msg, "ring", sensor_msgs::PointField::UINT16, 2);
  const bool ouster = o.convention == "ouster";
  add_field(msg, ouster ? "t" : "time", ouster ? sensor_msgs::PointField::UINT32 : sensor_msgs::PointField::FLOAT32, 4);
  msg.point_step += 2;  // padding, as drivers align points
  const size_t n = o.empty_clouds ? 0 : cloud.size() + (o.nan_point_per_scan ? 1 : 0);
  msg.height = 1;
  msg.width = uint32_t(n);
  msg.row_step = msg.point_step * msg.width;
  msg.is_dense = !o.nan_point_per_scan;
  msg.data.assign(msg.row_step, 0);
  for (size_t k = 0; k < n; ++k) {
    uint8_t* p = msg.data.data() + k * msg.point_step;
    const bool nan = k == cloud.size();
    const Eigen::Vector3f xyz = nan ? Eigen::Vector3f::Constant(std::nanf("")) : cloud.xyz[k];
    put(p, msg.fields[0], xyz.x());
    put(p, msg.fields[1], xyz.y());
    put(p, msg.fields[2], xyz.z());
    put(p, msg.fields[3], nan ? 0.f : cloud.intensity[k]);
    put(p, msg.fields[4], nan ? uint16_t(0) : cloud.ring[k]);
    const double t_s = (nan ? 0.0 : double(cloud.time_s[k])) + time_offset_s;
    if (ouster) put(p, msg.fields[5], uint32_t(std::llround(t_s * 1e9)));
    else put(p, msg.fields[5], float(t_s));
  }
  return msg;
}

}  // namespace

void write_bag(const io::Session& session, const std::vector<io::ImuSample>& imu,
               const std::vector<io::WheelSample>& wheel, const std::filesystem::path& path,
               const BagWriteOptions& o) {
  rosbag::Bag bag;
  bag.open(path.string(), rosbag::bagmode::Write);
  if (o.compression == "bz2") bag.setCompression(rosbag::compression::BZ2);
  if (o.compression == "lz4") bag.setCompression(rosbag::compression::LZ4);
  if (o.tf_static) {
    TFMessage tf;
    tf.transforms = {transform("lidar", kBagTfLidarXyz, 0.0, 1.0), transform("imu", kBagTfImuXyz, std::sqrt(0.5), std::sqrt(0.5))};
    for (auto& t : tf.transforms) t.header.stamp = ros::Time(session.stamps.front());
    bag.write("/tf_static", ros::Time(session.stamps.front()), tf);
  }
  for (size_t i = 0; i < session.size(); ++i) {
    const auto msg = to_msg(io::read_scan(session, i), session.stamps[i], o);
    // Record time: a little after the sweep's end, as a driver publishes it.
    const ros::Time record(session.stamps[i] + 0.11);
    bag.write("/velodyne_points", record, msg);
    if (o.second_cloud_topic) bag.write("/points_2", record, msg);
    if (o.chatter_topic) {
      std_msgs::String s;
      s.data = "scan " + std::to_string(i);
      bag.write("/chatter", record, s);
    }
  }
  for (const auto& s : imu) {
    sensor_msgs::Imu msg;
    msg.header.stamp = ros::Time(s.t);
    msg.header.frame_id = "imu";
    msg.angular_velocity.x = s.gyro.x();
    msg.angular_velocity.y = s.gyro.y();
    msg.angular_velocity.z = s.gyro.z();
    msg.linear_acceleration.x = s.accel.x();
    msg.linear_acceleration.y = s.accel.y();
    msg.linear_acceleration.z = s.accel.z();
    bag.write("/imu/data", ros::Time(s.t + 0.001), msg);
  }
  for (const auto& s : wheel) {
    if (o.wheel_as_twist) {
      geometry_msgs::TwistStamped msg;
      msg.header.stamp = ros::Time(s.t);
      msg.twist.linear.x = s.v;
      bag.write("/twist", ros::Time(s.t + 0.001), msg);
    } else {
      nav_msgs::Odometry msg;
      msg.header.stamp = ros::Time(s.t);
      msg.twist.twist.linear.x = s.v;
      bag.write("/odom", ros::Time(s.t + 0.001), msg);
    }
  }
  bag.close();
}

}  // namespace gs::import::testing
