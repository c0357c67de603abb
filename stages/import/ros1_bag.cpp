// ROS 1 bags as a BagSource, read with Debian's rosbag_storage (no ROS
// install): the messages bag_common.cpp takes, converted from ROS 1's
// generated types. The only file of the importer that includes ROS 1 headers
// besides the test fixture.
#include <geometry_msgs/TwistStamped.h>
#include <nav_msgs/Odometry.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/Imu.h>
#include <sensor_msgs/PointCloud2.h>

#include <cstring>
#include <fstream>
#include <map>

#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "stages/import/bag_check.hpp"
#include "stages/import/bag_source.hpp"

namespace gs::import::detail {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// rosbag's exceptions (all ros::Exception) become InputErrors naming the bag.
void open_bag(rosbag::Bag& bag, const fs::path& path) {
  if (!fs::is_regular_file(path)) throw InputError(path, "no such bag file");
  // rosbag trusts every length and offset in the file: checked first.
  check_bag_records(path);
  try {
    bag.open(path.string(), rosbag::bagmode::Read);
  } catch (const rosbag::BagUnindexedException&) {
    throw InputError(path,
                     "the bag is unindexed (its recording stopped before the index was "
                     "written); reindex it (`rosbag reindex FILE` with ROS 1's tools) and "
                     "import the reindexed bag");
  } catch (const ros::Exception& e) {
    throw InputError(path, std::string("cannot open as a ROS 1 bag (truncated or not a bag?): ") + e.what());
  }
}

// The compression of the first chunk ("none", "bz2", "lz4"), read from its
// record header: rosbag_storage reads every kind but does not say which.
// Record header fields are <int32 length>"name=value".
std::string compression_of(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::string head(65536, '\0');
  in.read(head.data(), std::streamsize(head.size()));
  head.resize(size_t(in.gcount()));
  const std::string key = "compression=";
  const size_t p = head.find(key);
  if (p == std::string::npos || p < 4) return "unknown";
  uint32_t length = 0;
  std::memcpy(&length, head.data() + p - 4, 4);
  if (length < key.size() || p + length > head.size()) return "unknown";
  return head.substr(p + key.size(), length - key.size());
}

double seconds(const ros::Time& t) { return t.isZero() ? 0.0 : t.toSec(); }

// tf2_msgs/TFMessage in ROS 1 serialization (little-endian, packed), read
// from the raw bytes: Debian has no ROS 1 tf2_msgs package.
std::vector<TransformMsg> parse_tf(const std::vector<uint8_t>& b, const std::string& where) {
  size_t p = 0;
  const auto need = [&](size_t n) {
    if (p + n > b.size()) throw InputError(where, strf("TFMessage ends at byte %zu, shorter than its type needs", b.size()));
  };
  const auto u32 = [&] { need(4); uint32_t v; std::memcpy(&v, b.data() + p, 4); p += 4; return v; };
  const auto f64 = [&] { need(8); double v; std::memcpy(&v, b.data() + p, 8); p += 8; return v; };
  const auto str = [&] { const uint32_t n = u32(); need(n); std::string s(b.begin() + long(p), b.begin() + long(p + n)); p += n; return s; };
  std::vector<TransformMsg> out(u32());
  for (auto& t : out) {
    u32(), u32(), u32();  // header seq and stamp
    t.parent = str();
    t.child = str();
    const double x = f64(), y = f64(), z = f64();
    const double qx = f64(), qy = f64(), qz = f64(), qw = f64();
    t.T_parent_child.linear() = Eigen::Quaterniond(qw, qx, qy, qz).normalized().toRotationMatrix();
    t.T_parent_child.translation() = Eigen::Vector3d(x, y, z);
  }
  return out;
}

class Ros1Message : public BagMessage {
 public:
  Ros1Message(const rosbag::MessageInstance& m, const fs::path& bag, size_t index, const std::string& type)
      : m_(m), topic_(m.getTopic()), where_(bag.string() + ": " + topic_ + " message " + std::to_string(index)),
        type_(type) {}
  const std::string& topic() const override { return topic_; }
  double record_s() const override { return m_.getTime().toSec(); }
  std::string where() const override { return where_; }

  CloudMsg cloud() const override {
    const auto msg = instantiate<sensor_msgs::PointCloud2>();
    CloudMsg c;
    c.stamp_s = seconds(msg->header.stamp);
    c.frame_id = msg->header.frame_id;
    c.height = msg->height;
    c.width = msg->width;
    c.point_step = msg->point_step;
    c.row_step = msg->row_step;
    c.is_bigendian = msg->is_bigendian;
    c.is_dense = msg->is_dense;
    for (const auto& f : msg->fields) c.fields.push_back({f.name, f.offset, f.datatype, f.count});
    c.data = std::move(msg->data);
    return c;
  }
  ImuMsg imu() const override {
    const auto msg = instantiate<sensor_msgs::Imu>();
    const auto& w = msg->angular_velocity;
    const auto& a = msg->linear_acceleration;
    return {seconds(msg->header.stamp), msg->header.frame_id, {w.x, w.y, w.z}, {a.x, a.y, a.z}};
  }
  WheelMsg wheel() const override {
    if (type_ == "nav_msgs/Odometry") {
      const auto msg = instantiate<nav_msgs::Odometry>();
      return {seconds(msg->header.stamp), msg->twist.twist.linear.x};
    }
    const auto msg = instantiate<geometry_msgs::TwistStamped>();
    return {seconds(msg->header.stamp), msg->twist.linear.x};
  }
  std::vector<TransformMsg> transforms() const override {
    std::vector<uint8_t> bytes(m_.size());
    ros::serialization::OStream stream(bytes.data(), uint32_t(bytes.size()));
    m_.write(stream);
    return parse_tf(bytes, where_);
  }

 private:
  template <class Msg>
  boost::shared_ptr<Msg> instantiate() const {
    auto p = m_.instantiate<Msg>();
    if (!p)
      throw InputError(where_, "cannot be read as " + std::string(ros::message_traits::datatype<Msg>()) + " (type " +
                                   m_.getDataType() + ", md5 " + m_.getMD5Sum() + ")");
    return p;
  }
  const rosbag::MessageInstance& m_;
  std::string topic_, where_, type_;
};

class Ros1Bag : public BagSource {
 public:
  explicit Ros1Bag(const fs::path& path) : path_(path) { open_bag(bag_, path); }

  std::vector<TopicInfo> topics() override {
    return guarded([&] {
      rosbag::View all(bag_);
      std::map<std::string, TopicInfo> by_topic;
      for (const rosbag::ConnectionInfo* c : all.getConnections()) {
        TopicInfo& t = by_topic[c->topic];
        t.topic = c->topic;
        if (t.type.empty()) t.type = c->datatype;
        else if (t.type != c->datatype) t.type += "|" + c->datatype;
      }
      std::vector<TopicInfo> out;
      for (auto& [name, t] : by_topic) {
        rosbag::View one(bag_, rosbag::TopicQuery(name));
        t.messages = one.size();
        if (t.messages > 0) {
          t.first_s = one.getBeginTime().toSec();
          t.last_s = one.getEndTime().toSec();
        }
        out.push_back(t);
        types_[name] = t.type;
      }
      return out;
    });
  }

  json facts() override {
    return guarded([&] {
      return json{{"format", "ROS 1 bag"},
                  {"bag_version", std::to_string(bag_.getMajorVersion()) + "." + std::to_string(bag_.getMinorVersion())},
                  {"size_bytes", bag_.getSize()},
                  {"compression", compression_of(path_)}};
    });
  }

  void read(const std::vector<std::string>& topics, const std::function<bool(const BagMessage&)>& fn) override {
    if (types_.empty()) this->topics();
    guarded([&] {
      rosbag::View view(bag_, rosbag::TopicQuery(topics));
      std::map<std::string, size_t> index;
      for (const rosbag::MessageInstance& m : view) {
        const std::string topic = m.getTopic();
        if (!fn(Ros1Message(m, path_, index[topic]++, types_[topic]))) break;
      }
      return 0;
    });
  }

 private:
  // rosbag throws ros::Exception for a damaged bag at any read.
  template <class F>
  auto guarded(F f) -> decltype(f()) {
    try {
      return f();
    } catch (const ros::Exception& e) {
      throw InputError(path_, std::string("damaged bag (truncated?): ") + e.what());
    }
  }
  fs::path path_;
  rosbag::Bag bag_;
  std::map<std::string, std::string> types_;
};

}  // namespace

std::unique_ptr<BagSource> open_ros1_bag(const fs::path& bag) { return std::make_unique<Ros1Bag>(bag); }

}  // namespace gs::import::detail
