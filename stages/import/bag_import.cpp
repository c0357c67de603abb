// ROS 1 bags to native sessions, with Debian's rosbag_storage (no ROS
// install): sensor_msgs/PointCloud2 scans, sensor_msgs/Imu, and wheel speed
// from nav_msgs/Odometry or geometry_msgs/TwistStamped. The only file of the
// importer that includes ROS headers.
#include <geometry_msgs/TwistStamped.h>
#include <nav_msgs/Odometry.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/Imu.h>
#include <sensor_msgs/PointCloud2.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <set>

#include "pipeline/config.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"
#include "stages/import/bag_check.hpp"
#include "stages/import/import_detail.hpp"

namespace gs::import {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const std::string kCloudType = "sensor_msgs/PointCloud2";
const std::string kImuType = "sensor_msgs/Imu";
const std::string kOdometryType = "nav_msgs/Odometry";
const std::string kTwistType = "geometry_msgs/TwistStamped";

// rosbag's exceptions (all ros::Exception) become InputErrors naming the bag.
void open_bag(rosbag::Bag& bag, const fs::path& path) {
  if (!fs::is_regular_file(path)) throw InputError(path, "no such bag file");
  // rosbag trusts every length and offset in the file: checked first.
  detail::check_bag_records(path);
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

struct TopicInfo {
  std::string topic, type;
  size_t messages = 0;
  double first_s = 0.0, last_s = 0.0;  // bag record times
};

std::vector<TopicInfo> list_topics(const rosbag::Bag& bag) {
  rosbag::View all(bag);
  std::map<std::string, TopicInfo> by_topic;
  for (const rosbag::ConnectionInfo* c : all.getConnections()) {
    TopicInfo& t = by_topic[c->topic];
    t.topic = c->topic;
    if (t.type.empty()) t.type = c->datatype;
    else if (t.type != c->datatype) t.type += "|" + c->datatype;
  }
  for (auto& [name, t] : by_topic) {
    rosbag::View one(bag, rosbag::TopicQuery(name));
    t.messages = one.size();
    if (t.messages > 0) {
      t.first_s = one.getBeginTime().toSec();
      t.last_s = one.getEndTime().toSec();
    }
  }
  std::vector<TopicInfo> out;
  for (auto& kv : by_topic) out.push_back(kv.second);
  return out;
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

template <class Sample>
std::vector<double> stamps_of_samples(const std::vector<Sample>& samples) {
  std::vector<double> t;
  for (const auto& s : samples) t.push_back(s.t);
  return t;
}

// A topic chosen by name or found by type. `error` is set instead of a
// topic when the choice fails.
struct TopicChoice {
  std::string topic;  // "" when none
  std::string type;
  std::string error;  // why there is no usable choice
  bool ambiguous = false;
};

TopicChoice choose_topic(const std::vector<TopicInfo>& topics, const std::string& requested,
                         const std::vector<std::string>& types, const std::string& option) {
  TopicChoice c;
  const auto accepted = [&](const std::string& type) {
    return std::find(types.begin(), types.end(), type) != types.end();
  };
  std::string wanted;
  for (const auto& t : types) wanted += (wanted.empty() ? "" : " or ") + t;
  if (requested == "none") return c;
  if (!requested.empty()) {
    for (const auto& t : topics) {
      if (t.topic != requested) continue;
      if (!accepted(t.type)) {
        c.error = "topic " + requested + " (" + option + ") holds " + t.type + ", not " + wanted;
        return c;
      }
      c.topic = t.topic;
      c.type = t.type;
      return c;
    }
    std::string list;
    for (const auto& t : topics) list += (list.empty() ? "" : ", ") + t.topic;
    c.error = "topic " + requested + " (" + option + ") is not in the bag; it holds: " + list;
    return c;
  }
  std::vector<const TopicInfo*> candidates;
  for (const auto& t : topics)
    if (accepted(t.type)) candidates.push_back(&t);
  if (candidates.size() == 1) {
    c.topic = candidates[0]->topic;
    c.type = candidates[0]->type;
  } else if (candidates.size() > 1) {
    std::string list;
    for (const auto* t : candidates) list += (list.empty() ? "" : ", ") + t->topic + " (" + t->type + ")";
    c.error = std::to_string(candidates.size()) + " topics hold " + wanted + ": " + list +
              "; choose one with " + option;
    c.ambiguous = true;
  }
  return c;
}

// ----- PointCloud2 ---------------------------------------------------------

bool is_float(uint8_t datatype) {
  return datatype == sensor_msgs::PointField::FLOAT32 || datatype == sensor_msgs::PointField::FLOAT64;
}

size_t size_of(uint8_t datatype) {
  switch (datatype) {
    case sensor_msgs::PointField::INT8:
    case sensor_msgs::PointField::UINT8: return 1;
    case sensor_msgs::PointField::INT16:
    case sensor_msgs::PointField::UINT16: return 2;
    case sensor_msgs::PointField::INT32:
    case sensor_msgs::PointField::UINT32:
    case sensor_msgs::PointField::FLOAT32: return 4;
    case sensor_msgs::PointField::FLOAT64: return 8;
    default: return 0;
  }
}

const char* type_name(uint8_t datatype) {
  static const char* names[] = {"?", "int8", "uint8", "int16", "uint16", "int32", "uint32", "float32", "float64"};
  return datatype <= 8 ? names[datatype] : "?";
}

// One little-endian value of a field.
double value_at(const uint8_t* p, uint8_t datatype) {
  switch (datatype) {
    case sensor_msgs::PointField::INT8: { int8_t v; std::memcpy(&v, p, 1); return v; }
    case sensor_msgs::PointField::UINT8: return *p;
    case sensor_msgs::PointField::INT16: { int16_t v; std::memcpy(&v, p, 2); return v; }
    case sensor_msgs::PointField::UINT16: { uint16_t v; std::memcpy(&v, p, 2); return v; }
    case sensor_msgs::PointField::INT32: { int32_t v; std::memcpy(&v, p, 4); return v; }
    case sensor_msgs::PointField::UINT32: { uint32_t v; std::memcpy(&v, p, 4); return v; }
    case sensor_msgs::PointField::FLOAT32: { float v; std::memcpy(&v, p, 4); return v; }
    case sensor_msgs::PointField::FLOAT64: { double v; std::memcpy(&v, p, 8); return v; }
    default: return std::nan("");
  }
}

std::string fields_text(const sensor_msgs::PointCloud2& msg) {
  std::string s;
  for (const auto& f : msg.fields)
    s += (s.empty() ? "" : " ") + f.name + ":" + type_name(f.datatype) +
         (f.count != 1 ? "[" + std::to_string(f.count) + "]" : "");
  return s;
}

// The columns of a cloud: index into msg.fields, -1 when absent.
struct CloudLayout {
  int x = -1, y = -1, z = -1, time = -1, intensity = -1, ring = -1;
  std::vector<int> extras;  // other count-1 fields, carried as float columns
};

CloudLayout layout_of(const sensor_msgs::PointCloud2& msg, const ImportConfig& config,
                      const std::string& where) {
  if (msg.is_bigendian) throw InputError(where, "big-endian PointCloud2 is not supported");
  std::vector<std::string> names;
  for (const auto& f : msg.fields) names.push_back(f.name);
  const std::string time_name = detail::find_time_field(names, config.time_field);
  if (!config.time_field.empty() && time_name.empty())
    throw InputError(where, "no field '" + config.time_field + "' (import.time_field); fields: " + fields_text(msg));
  CloudLayout l;
  static const std::set<std::string> reserved = {"x", "y", "z", "t", "time", "intensity", "ring"};
  for (size_t k = 0; k < msg.fields.size(); ++k) {
    const auto& f = msg.fields[k];
    const size_t bytes = size_of(f.datatype);
    if (bytes == 0) throw InputError(where, "field '" + f.name + "' has unknown datatype " + std::to_string(f.datatype));
    if (f.offset + bytes * std::max<uint32_t>(f.count, 1) > msg.point_step)
      throw InputError(where, "field '" + f.name + "' lies beyond point_step " + std::to_string(msg.point_step));
    const int i = int(k);
    if (f.name == "x") l.x = i;
    else if (f.name == "y") l.y = i;
    else if (f.name == "z") l.z = i;
    else if (f.name == time_name) l.time = i;
    else if (f.name == "intensity" || (f.name == "reflectance" && l.intensity < 0)) l.intensity = i;
    else if (f.name == "ring") l.ring = i;
    else if (f.count == 1 && !reserved.count(f.name) && f.name != "_") l.extras.push_back(i);
  }
  if (l.x < 0 || l.y < 0 || l.z < 0) throw InputError(where, "no x y z fields; fields: " + fields_text(msg));
  return l;
}

struct ScanResult {
  PointCloud cloud;
  double stamp_s = 0.0;
  double shift_s = 0.0;
  size_t nonfinite = 0;
  bool absolute = false;
};

ScanResult convert_cloud(const sensor_msgs::PointCloud2& msg, double stamp_s, const ImportConfig& config,
                         const std::string& where) {
  const CloudLayout l = layout_of(msg, config, where);
  if (msg.height > 0 && (size_t(msg.row_step) * msg.height > msg.data.size() ||
                         size_t(msg.point_step) * msg.width > msg.row_step))
    throw InputError(where, strf("data holds %zu bytes, fewer than width %u x height %u points of %u bytes",
                                 msg.data.size(), msg.width, msg.height, msg.point_step));
  const auto field = [&](int i) { return msg.fields[size_t(i)]; };
  const double time_scale =
      l.time >= 0 ? detail::seconds_per_unit(config.time_unit, is_float(field(l.time).datatype)) : 0.0;

  ScanResult r;
  std::vector<double> time_values;
  std::vector<std::vector<float>> extras(l.extras.size());
  for (uint32_t row = 0; row < msg.height; ++row) {
    for (uint32_t col = 0; col < msg.width; ++col) {
      const uint8_t* p = msg.data.data() + size_t(row) * msg.row_step + size_t(col) * msg.point_step;
      const auto get = [&](int i) { return value_at(p + field(i).offset, field(i).datatype); };
      const Eigen::Vector3d xyz(get(l.x), get(l.y), get(l.z));
      const double t = l.time >= 0 ? get(l.time) * time_scale : 0.0;
      if (!xyz.allFinite() || !std::isfinite(t)) {
        ++r.nonfinite;
        continue;
      }
      r.cloud.xyz.push_back(xyz.cast<float>());
      if (l.time >= 0) time_values.push_back(t);
      if (l.intensity >= 0) r.cloud.intensity.push_back(float(get(l.intensity)));
      if (l.ring >= 0) r.cloud.ring.push_back(uint16_t(std::clamp(get(l.ring), 0.0, 65535.0)));
      for (size_t e = 0; e < l.extras.size(); ++e) extras[e].push_back(float(get(l.extras[e])));
    }
  }
  for (size_t e = 0; e < l.extras.size(); ++e) r.cloud.extra.emplace_back(field(l.extras[e]).name, std::move(extras[e]));
  r.stamp_s = stamp_s;
  if (l.time >= 0 && !r.cloud.empty()) {
    const auto sweep = detail::sweep_times(time_values, stamp_s, config.time_reference, config.max_sweep_s, where);
    if (sweep.absolute && field(l.time).datatype == sensor_msgs::PointField::FLOAT32)
      throw InputError(where, "time field '" + field(l.time).name +
                                  "' holds clock times as float32, which cannot resolve them to the millisecond");
    r.cloud.time_s = sweep.offset_s;
    r.stamp_s = sweep.stamp_s;
    r.shift_s = sweep.shift_s;
    r.absolute = sweep.absolute;
  }
  return r;
}

// What the time field of a cloud is, for describe_bag.
json time_facts(const sensor_msgs::PointCloud2& msg, const ImportConfig& config, double stamp_s) {
  std::vector<std::string> names;
  for (const auto& f : msg.fields) names.push_back(f.name);
  const std::string name = detail::find_time_field(names, config.time_field);
  if (name.empty()) return nullptr;
  for (const auto& f : msg.fields) {
    if (f.name != name) continue;
    json j = {{"field", name}, {"datatype", type_name(f.datatype)}};
    j["unit"] = config.time_unit == "auto" ? (is_float(f.datatype) ? "s" : "ns") : config.time_unit;
    const std::string convention = name == "time" && is_float(f.datatype) ? "velodyne (float s from the sweep start)"
                                   : name == "t" && !is_float(f.datatype) ? "ouster (uint32 ns from the sweep start)"
                                                                           : "other";
    j["convention"] = convention;
    try {
      const ScanResult r = convert_cloud(msg, stamp_s, config, "first cloud");
      if (!r.cloud.time_s.empty()) {
        const auto [lo, hi] = std::minmax_element(r.cloud.time_s.begin(), r.cloud.time_s.end());
        j["reference"] = r.absolute ? "absolute" : "relative";
        j["sweep_s"] = double(*hi - *lo);
        j["stamp_shift_s"] = r.shift_s;
      }
    } catch (const InputError& e) {
      j["problem"] = e.what();
    }
    return j;
  }
  return nullptr;
}

// ----- IMU and wheels --------------------------------------------------------

double stamp_of(const ros::Time& header, const rosbag::MessageInstance& m, const ImportConfig& config,
                const std::string& where) {
  if (config.stamp_source == "bag") return m.getTime().toSec();
  if (header.isZero())
    throw InputError(where, "header.stamp is 0 (unset by the driver); import with --set stamp_source=bag");
  return header.toSec();
}

// Sorts by time and drops repeated stamps (imu.csv and wheel.csv need them
// strictly increasing); returns how many were dropped.
template <class Sample>
size_t sort_unique(std::vector<Sample>& s) {
  std::stable_sort(s.begin(), s.end(), [](const Sample& a, const Sample& b) { return a.t < b.t; });
  const size_t before = s.size();
  s.erase(std::unique(s.begin(), s.end(), [](const Sample& a, const Sample& b) { return a.t == b.t; }), s.end());
  return before - s.size();
}

std::string where_of(const fs::path& bag, const std::string& topic, size_t index) {
  return bag.string() + ": " + topic + " message " + std::to_string(index);
}

template <class Msg>
boost::shared_ptr<Msg> instantiate(const rosbag::MessageInstance& m, const std::string& where) {
  auto p = m.instantiate<Msg>();
  if (!p)
    throw InputError(where, "cannot be read as " + std::string(ros::message_traits::datatype<Msg>()) + " (type " +
                                m.getDataType() + ", md5 " + m.getMD5Sum() + ")");
  return p;
}

}  // namespace

json describe_bag(const fs::path& path, const ImportConfig& config) {
  rosbag::Bag bag;
  open_bag(bag, path);
  json j;
  j["schema"] = "groundslam.import.describe";
  j["version"] = 1;
  j["bag"] = fs::absolute(path).string();
  try {
    j["bag_version"] = std::to_string(bag.getMajorVersion()) + "." + std::to_string(bag.getMinorVersion());
    j["size_bytes"] = bag.getSize();
    const auto topics = list_topics(bag);
    rosbag::View all(bag);
    j["start_s"] = all.size() ? all.getBeginTime().toSec() : 0.0;
    j["end_s"] = all.size() ? all.getEndTime().toSec() : 0.0;
    j["duration_s"] = j["end_s"].get<double>() - j["start_s"].get<double>();
    j["compression"] = compression_of(path);
    json list = json::array();
    for (const auto& t : topics) {
      const double span = t.last_s - t.first_s;
      list.push_back({{"topic", t.topic}, {"type", t.type}, {"messages", t.messages},
                      {"rate_hz", t.messages > 1 && span > 0 ? double(t.messages - 1) / span : 0.0}});
    }
    j["topics"] = list;
    json selected, warnings = json::array();
    const auto pick = [&](const char* role, const std::vector<std::string>& types, const char* option) {
      const TopicChoice c = choose_topic(topics, "", types, option);
      selected[role] = !c.topic.empty() ? c.topic : c.ambiguous ? "ambiguous" : "none";
      if (!c.error.empty()) warnings.push_back(c.error);
      return c;
    };
    const TopicChoice lidar = pick("lidar", {kCloudType}, "--lidar-topic");
    pick("imu", {kImuType}, "--imu-topic");
    pick("wheel", {kOdometryType, kTwistType}, "--wheel-topic");
    j["selected"] = selected;
    // The first cloud of every PointCloud2 topic: its fields and time field.
    for (const auto& t : topics) {
      if (t.type != kCloudType || t.messages == 0) continue;
      rosbag::View one(bag, rosbag::TopicQuery(t.topic));
      const auto msg = instantiate<sensor_msgs::PointCloud2>(*one.begin(), where_of(path, t.topic, 0));
      json cloud = {{"topic", t.topic},       {"fields", fields_text(*msg)}, {"width", msg->width},
                    {"height", msg->height}, {"point_step", msg->point_step}, {"is_dense", bool(msg->is_dense)},
                    {"point_time", time_facts(*msg, config, msg->header.stamp.toSec())}};
      j["clouds"].push_back(cloud);
      if (t.topic == lidar.topic || (lidar.topic.empty() && !j.contains("lidar_fields"))) {
        j["lidar_fields"] = cloud["fields"];
        j["point_time"] = cloud["point_time"];
      }
    }
    j["warnings"] = warnings;
  } catch (const ros::Exception& e) {
    throw InputError(path, std::string("damaged bag (truncated?): ") + e.what());
  }
  return j;
}

json import_bag(const fs::path& path, const fs::path& out, const BagTopics& requested,
                const fs::path& extrinsics_yaml, const ImportConfig& config, bool replace) {
  io::SessionMeta meta;
  if (!extrinsics_yaml.empty()) detail::read_extrinsics(extrinsics_yaml, meta);
  rosbag::Bag bag;
  open_bag(bag, path);
  detail::StagingDir staging(out, replace);

  json summary;
  summary["schema"] = "groundslam.import";
  summary["version"] = 1;
  summary["bag"] = fs::absolute(path).string();
  summary["config"] = config::to_json(config);
  json warnings = json::array();

  std::vector<double> stamps;
  std::vector<io::ImuSample> imu;
  std::vector<io::WheelSample> wheel;
  size_t nonfinite = 0, empty_scans = 0, shifted = 0, points = 0, nan_samples = 0;
  double max_shift_s = 0.0;
  bool any_time = false, any_absolute = false, first_cloud = true;
  int max_ring = -1, width = 0, height = 0;
  try {
    const auto topics = list_topics(bag);
    const auto take = [&](const std::string& req, const std::vector<std::string>& types, const char* option) {
      TopicChoice c = choose_topic(topics, req, types, option);
      if (c.ambiguous) throw ConfigError(path.string() + ": " + c.error);
      if (!c.error.empty()) throw InputError(path, c.error);
      return c;
    };
    const TopicChoice lidar = take(requested.lidar, {kCloudType}, "--lidar-topic");
    const TopicChoice imu_topic = take(requested.imu, {kImuType}, "--imu-topic");
    const TopicChoice wheel_topic = take(requested.wheel, {kOdometryType, kTwistType}, "--wheel-topic");
    if (lidar.topic.empty()) throw InputError(path, "holds no " + kCloudType + " topic: no scans to import");
    summary["topics"] = {{"lidar", lidar.topic}, {"imu", imu_topic.topic}, {"wheel", wheel_topic.topic}};

    std::vector<std::string> wanted = {lidar.topic};
    if (!imu_topic.topic.empty()) wanted.push_back(imu_topic.topic);
    if (!wheel_topic.topic.empty()) wanted.push_back(wheel_topic.topic);
    rosbag::View view(bag, rosbag::TopicQuery(wanted));
    std::map<std::string, size_t> index;  // messages seen per topic
    Progress progress("reading " + path.filename().string(), view.size());
    const auto encoding =
        config.pcd_encoding == "binary" ? io::PcdEncoding::binary : io::PcdEncoding::binary_compressed;
    for (const rosbag::MessageInstance& m : view) {
      const std::string topic = m.getTopic();
      const std::string where = where_of(path, topic, index[topic]++);
      progress.tick();
      if (topic == lidar.topic) {
        const auto msg = instantiate<sensor_msgs::PointCloud2>(m, where);
        ScanResult scan = convert_cloud(*msg, stamp_of(msg->header.stamp, m, config, where), config, where);
        nonfinite += scan.nonfinite;
        if (scan.cloud.empty()) {
          ++empty_scans;
          continue;
        }
        if (first_cloud) {
          any_time = scan.cloud.has_time();
          width = int(msg->width);
          height = int(msg->height);
          first_cloud = false;
        } else if (scan.cloud.has_time() != any_time) {
          throw InputError(where, "per-point time present in some clouds and not others");
        }
        if (!stamps.empty() && !(scan.stamp_s > stamps.back()))
          throw InputError(where, strf("scan stamp %.9f s is not after the previous scan's %.9f s",
                                       scan.stamp_s, stamps.back()));
        if (scan.shift_s < 0) {
          ++shifted;
          max_shift_s = std::min(max_shift_s, scan.shift_s);
        }
        any_absolute = any_absolute || scan.absolute;
        for (uint16_t r : scan.cloud.ring) max_ring = std::max(max_ring, int(r));
        points += scan.cloud.size();
        io::write_pcd(staging.path() / "lidar" / detail::scan_name(stamps.size()), scan.cloud, encoding);
        stamps.push_back(scan.stamp_s);
      } else if (topic == imu_topic.topic) {
        const auto msg = instantiate<sensor_msgs::Imu>(m, where);
        io::ImuSample s;
        s.t = stamp_of(msg->header.stamp, m, config, where);
        s.gyro = {msg->angular_velocity.x, msg->angular_velocity.y, msg->angular_velocity.z};
        s.accel = {msg->linear_acceleration.x, msg->linear_acceleration.y, msg->linear_acceleration.z};
        if (s.gyro.allFinite() && s.accel.allFinite()) imu.push_back(s);
        else ++nan_samples;
      } else if (topic == wheel_topic.topic) {
        io::WheelSample s;
        if (wheel_topic.type == kOdometryType) {
          const auto msg = instantiate<nav_msgs::Odometry>(m, where);
          s = {stamp_of(msg->header.stamp, m, config, where), msg->twist.twist.linear.x};
        } else {
          const auto msg = instantiate<geometry_msgs::TwistStamped>(m, where);
          s = {stamp_of(msg->header.stamp, m, config, where), msg->twist.linear.x};
        }
        if (std::isfinite(s.v)) wheel.push_back(s);
        else ++nan_samples;
      }
    }
    progress.done();
    if (stamps.empty())
      throw InputError(path, lidar.topic + " holds " + std::to_string(index[lidar.topic]) +
                                 " clouds but no points (every cloud is empty or all NaN)");
    if (!imu_topic.topic.empty() && imu.empty()) throw InputError(path, imu_topic.topic + " holds no usable IMU sample");
    if (!wheel_topic.topic.empty() && wheel.empty())
      throw InputError(path, wheel_topic.topic + " holds no usable wheel sample");
    meta.source = "bag " + fs::absolute(path).string() + " " + lidar.topic;
    summary["messages"] = index;
  } catch (const ros::Exception& e) {
    throw InputError(path, std::string("damaged bag (truncated?): ") + e.what());
  }

  const size_t imu_dup = sort_unique(imu), wheel_dup = sort_unique(wheel);
  if (empty_scans) warnings.push_back(strf("%zu empty clouds skipped", empty_scans));
  if (shifted)
    warnings.push_back(strf("%zu scans had per-point times before header.stamp: their stamps moved back to "
                            "the first point (by up to %.6f s), so each stamp is its sweep start",
                            shifted, -max_shift_s));
  if (imu_dup + wheel_dup) warnings.push_back(strf("%zu IMU and %zu wheel samples with a repeated stamp dropped", imu_dup, wheel_dup));
  if (nan_samples) warnings.push_back(strf("%zu IMU/wheel samples with NaN values dropped", nan_samples));
  if (nonfinite) log::info(strf("%zu NaN/Inf points dropped", nonfinite));
  for (const auto& w : warnings) log::warn(w.get<std::string>());

  meta.name = path.stem().string();
  meta.lidar.type = "spinning";
  meta.lidar.rate_hz = stamps.size() > 1 ? detail::median_rate_hz(stamps) : 10.0;
  meta.lidar.beams = max_ring >= 0 ? max_ring + 1 : (height > 1 ? height : 0);
  meta.lidar.columns = height > 1 ? width : 0;
  meta.lidar.point_time = any_time;
  meta.has_imu = !imu.empty();
  meta.imu_rate_hz = detail::median_rate_hz(stamps_of_samples(imu));
  meta.has_wheel = !wheel.empty();
  meta.wheel_rate_hz = detail::median_rate_hz(stamps_of_samples(wheel));

  const fs::path dir = staging.path();
  io::write_stamps(dir / "lidar" / "stamps.txt", stamps);
  if (meta.has_imu) io::write_imu(dir / "imu.csv", imu);
  if (meta.has_wheel) io::write_wheel(dir / "wheel.csv", wheel);
  io::write_session_meta(dir / "session.yaml", meta);

  summary["scans"] = stamps.size();
  summary["points"] = points;
  summary["nonfinite_dropped"] = nonfinite;
  summary["empty_clouds_skipped"] = empty_scans;
  summary["stamps_shifted"] = {{"scans", shifted}, {"max_shift_s", -max_shift_s}};
  summary["point_time"] = any_time ? (any_absolute ? "absolute" : "relative") : "none";
  summary["imu_samples"] = imu.size();
  summary["wheel_samples"] = wheel.size();
  summary["warnings"] = warnings;
  write_file_atomic(dir / "import.json", summary.dump(2) + "\n");
  staging.commit();
  return summary;
}

}  // namespace gs::import
