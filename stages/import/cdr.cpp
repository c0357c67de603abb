// CDR decoding of the ROS 2 messages the importer takes (see cdr.hpp). The
// field orders are those of the .msg definitions of ROS 2 (Humble to Jazzy).
#include "stages/import/cdr.hpp"

#include <algorithm>
#include <cstring>

#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"

namespace gs::import::detail {

CdrReader::CdrReader(const uint8_t* data, size_t size, std::string where)
    : data_(data), size_(size), where_(std::move(where)) {
  if (size < 4) throw InputError(where_, strf("CDR message of %zu bytes has no encapsulation header", size));
  // Encapsulation: {0, 0} CDR big-endian, {0, 1} CDR little-endian; the
  // parameter-list and XCDR2 kinds are not what rosbag2 records.
  if (data[0] != 0 || data[1] > 1)
    throw InputError(where_, strf("CDR encapsulation 0x%02x%02x is not plain CDR (0x0000 big-endian, 0x0001 "
                                  "little-endian)", data[0], data[1]));
  big_endian_ = data[1] == 0;
}

void CdrReader::take(void* out, size_t n) {
  const size_t aligned = 4 + (pos_ - 4 + n - 1) / n * n;
  if (aligned + n > size_)
    throw InputError(where_, strf("CDR ends at byte %zu, shorter than its type needs (a %zu-byte value at byte %zu)",
                                  size_, n, aligned));
  uint8_t* o = static_cast<uint8_t*>(out);
  if (big_endian_) std::reverse_copy(data_ + aligned, data_ + aligned + n, o);
  else std::memcpy(o, data_ + aligned, n);
  pos_ = aligned + n;
}

uint8_t CdrReader::u8() {
  uint8_t v;
  take(&v, 1);
  return v;
}

uint32_t CdrReader::u32() {
  uint32_t v;
  take(&v, 4);
  return v;
}

double CdrReader::f64() {
  double v;
  take(&v, 8);
  return v;
}

std::string CdrReader::str() {
  const uint32_t n = u32();  // with the terminating NUL
  if (n > size_ - pos_)
    throw InputError(where_, strf("CDR ends at byte %zu, shorter than its type needs (a string of %u bytes at byte %zu)",
                                  size_, n, pos_));
  std::string s(reinterpret_cast<const char*>(data_ + pos_), n > 0 ? n - 1 : 0);
  pos_ += n;
  return s;
}

std::vector<uint8_t> CdrReader::bytes() {
  const uint32_t n = u32();
  if (n > size_ - pos_)
    throw InputError(where_, strf("CDR ends at byte %zu, shorter than its type needs (%u bytes of data at byte %zu)",
                                  size_, n, pos_));
  std::vector<uint8_t> b(data_ + pos_, data_ + pos_ + n);
  pos_ += n;
  return b;
}

void CdrReader::skip_f64(size_t n) {
  for (size_t k = 0; k < n; ++k) f64();
}

namespace {

// std_msgs/Header: builtin_interfaces/Time stamp (int32 sec, uint32 nanosec), string frame_id.
double header(CdrReader& r, std::string* frame_id) {
  const int32_t sec = r.i32();
  const uint32_t nsec = r.u32();
  std::string frame = r.str();
  if (frame_id) *frame_id = std::move(frame);
  return double(sec) + double(nsec) * 1e-9;
}

Eigen::Vector3d vector3(CdrReader& r) {
  const double x = r.f64(), y = r.f64(), z = r.f64();
  return {x, y, z};
}

}  // namespace

CloudMsg decode_cloud(const uint8_t* data, size_t size, const std::string& where) {
  CdrReader r(data, size, where);
  CloudMsg c;
  c.stamp_s = header(r, &c.frame_id);
  c.height = r.u32();
  c.width = r.u32();
  const uint32_t n = r.u32();
  if (n > size) throw InputError(where, strf("CDR names %u point fields in a message of %zu bytes", n, size));
  for (uint32_t k = 0; k < n; ++k) {
    CloudField f;
    f.name = r.str();
    f.offset = r.u32();
    f.datatype = r.u8();
    f.count = r.u32();
    c.fields.push_back(std::move(f));
  }
  c.is_bigendian = r.boolean();
  c.point_step = r.u32();
  c.row_step = r.u32();
  c.data = r.bytes();
  c.is_dense = r.boolean();
  return c;
}

ImuMsg decode_imu(const uint8_t* data, size_t size, const std::string& where) {
  CdrReader r(data, size, where);
  ImuMsg m;
  m.stamp_s = header(r, &m.frame_id);
  r.skip_f64(4 + 9);  // orientation, its covariance
  m.gyro = vector3(r);
  r.skip_f64(9);
  m.accel = vector3(r);
  r.skip_f64(9);
  return m;
}

WheelMsg decode_odometry(const uint8_t* data, size_t size, const std::string& where) {
  CdrReader r(data, size, where);
  WheelMsg w;
  w.stamp_s = header(r, nullptr);
  r.str();                 // child_frame_id
  r.skip_f64(3 + 4 + 36);  // pose, its covariance
  w.v_mps = r.f64();       // twist.twist.linear.x
  r.skip_f64(2 + 3 + 36);
  return w;
}

WheelMsg decode_twist_stamped(const uint8_t* data, size_t size, const std::string& where) {
  CdrReader r(data, size, where);
  WheelMsg w;
  w.stamp_s = header(r, nullptr);
  w.v_mps = r.f64();  // twist.linear.x
  r.skip_f64(2 + 3);
  return w;
}

std::vector<TransformMsg> decode_tf(const uint8_t* data, size_t size, const std::string& where) {
  CdrReader r(data, size, where);
  const uint32_t n = r.u32();
  if (n > size) throw InputError(where, strf("CDR names %u transforms in a message of %zu bytes", n, size));
  // Grown as transforms are read (each takes at least 72 bytes), not to n.
  std::vector<TransformMsg> out;
  for (uint32_t k = 0; k < n; ++k) {
    TransformMsg& t = out.emplace_back();
    header(r, &t.parent);
    t.child = r.str();
    const Eigen::Vector3d p = vector3(r);
    const double qx = r.f64(), qy = r.f64(), qz = r.f64(), qw = r.f64();
    t.T_parent_child.linear() = Eigen::Quaterniond(qw, qx, qy, qz).normalized().toRotationMatrix();
    t.T_parent_child.translation() = p;
  }
  return out;
}

}  // namespace gs::import::detail
