// OMG CDR (XCDR1, the encoding of ROS 2 messages in rosbag2) decoded for the
// messages the importer takes: sensor_msgs/msg/PointCloud2, Imu,
// nav_msgs/msg/Odometry, geometry_msgs/msg/TwistStamped and
// tf2_msgs/msg/TFMessage. Little- and big-endian, as the 4-byte
// encapsulation header says; primitives aligned to their size from the end
// of that header. A message shorter than its type needs is an InputError
// naming `where` and the byte offset.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "stages/import/bag_source.hpp"

namespace gs::import::detail {

class CdrReader {
 public:
  CdrReader(const uint8_t* data, size_t size, std::string where);
  bool big_endian() const { return big_endian_; }
  uint8_t u8();
  bool boolean() { return u8() != 0; }
  uint32_t u32();
  int32_t i32() { return int32_t(u32()); }
  double f64();
  std::string str();
  std::vector<uint8_t> bytes();  // sequence<uint8>
  void skip_f64(size_t n);        // n float64 values (covariances)
  size_t offset() const { return pos_; }

 private:
  void take(void* out, size_t n);  // aligned to n, byte-swapped when big-endian
  const uint8_t* data_;
  size_t size_, pos_ = 4;  // offsets count from the start of the buffer; alignment from byte 4
  bool big_endian_ = false;
  std::string where_;
};

CloudMsg decode_cloud(const uint8_t* data, size_t size, const std::string& where);
ImuMsg decode_imu(const uint8_t* data, size_t size, const std::string& where);
WheelMsg decode_odometry(const uint8_t* data, size_t size, const std::string& where);
WheelMsg decode_twist_stamped(const uint8_t* data, size_t size, const std::string& where);
std::vector<TransformMsg> decode_tf(const uint8_t* data, size_t size, const std::string& where);

}  // namespace gs::import::detail
