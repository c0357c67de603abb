// What a bag import does whatever the bag's ROS version and storage: the
// topics chosen by type or name, PointCloud2 to scans with per-point time,
// stamps, IMU and wheel samples, extrinsics from tf_static or a file, and the
// session written all or nothing. The readers (ros1_bag.cpp, ros2_bag.cpp)
// only hand out messages.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <set>

#include "pipeline/config.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"
#include "stages/import/bag_source.hpp"
#include "stages/import/import_detail.hpp"

namespace gs::import {
namespace fs = std::filesystem;
using nlohmann::json;
using detail::BagMessage;
using detail::BagSource;
using detail::CloudMsg;
using detail::TopicInfo;

namespace detail {

std::string canonical_type(const std::string& type) {
  const size_t p = type.find("/msg/");
  return p == std::string::npos ? type : type.substr(0, p) + type.substr(p + 4);
}

}  // namespace detail

namespace {

const std::string kCloudType = "sensor_msgs/PointCloud2";
const std::string kImuType = "sensor_msgs/Imu";
const std::string kOdometryType = "nav_msgs/Odometry";
const std::string kTwistType = "geometry_msgs/TwistStamped";
const std::string kTfType = "tf2_msgs/TFMessage";

std::unique_ptr<BagSource> open_source(const fs::path& path) {
  if (!fs::exists(path)) throw InputError(path, "no such bag file or folder");
  return detail::is_ros2_bag(path) ? detail::open_ros2_bag(path) : detail::open_ros1_bag(path);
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
  std::string type;   // canonical
  std::string error;  // why there is no usable choice
  bool ambiguous = false;
};

TopicChoice choose_topic(const std::vector<TopicInfo>& topics, const std::string& requested,
                         const std::vector<std::string>& types, const std::string& option) {
  TopicChoice c;
  const auto accepted = [&](const std::string& type) {
    return std::find(types.begin(), types.end(), detail::canonical_type(type)) != types.end();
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
      c.type = detail::canonical_type(t.type);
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
    c.type = detail::canonical_type(candidates[0]->type);
  } else if (candidates.size() > 1) {
    std::string list;
    for (const auto* t : candidates) list += (list.empty() ? "" : ", ") + t->topic + " (" + t->type + ")";
    c.error = std::to_string(candidates.size()) + " topics hold " + wanted + ": " + list +
              "; choose one with " + option;
    c.ambiguous = true;
  }
  return c;
}

// The tf_static topic, when the bag has one.
std::string tf_static_topic(const std::vector<TopicInfo>& topics) {
  for (const auto& t : topics)
    if (t.topic == "/tf_static" && detail::canonical_type(t.type) == kTfType) return t.topic;
  return "";
}

// ----- PointCloud2 ---------------------------------------------------------

bool is_float(uint8_t datatype) { return datatype == detail::kFloat32 || datatype == detail::kFloat64; }

size_t size_of(uint8_t datatype) {
  switch (datatype) {
    case detail::kInt8:
    case detail::kUint8: return 1;
    case detail::kInt16:
    case detail::kUint16: return 2;
    case detail::kInt32:
    case detail::kUint32:
    case detail::kFloat32: return 4;
    case detail::kFloat64: return 8;
    default: return 0;
  }
}

const char* type_name(uint8_t datatype) {
  static const char* names[] = {"?", "int8", "uint8", "int16", "uint16", "int32", "uint32", "float32", "float64"};
  return datatype <= 8 ? names[datatype] : "?";
}

// One value of a field, in the cloud's byte order (this machine is little-endian).
double value_at(const uint8_t* p, uint8_t datatype, bool big_endian) {
  uint8_t b[8];
  const size_t n = size_of(datatype);
  if (big_endian) std::reverse_copy(p, p + n, b);
  else std::memcpy(b, p, n);
  switch (datatype) {
    case detail::kInt8: return int8_t(b[0]);
    case detail::kUint8: return b[0];
    case detail::kInt16: { int16_t v; std::memcpy(&v, b, 2); return v; }
    case detail::kUint16: { uint16_t v; std::memcpy(&v, b, 2); return v; }
    case detail::kInt32: { int32_t v; std::memcpy(&v, b, 4); return v; }
    case detail::kUint32: { uint32_t v; std::memcpy(&v, b, 4); return v; }
    case detail::kFloat32: { float v; std::memcpy(&v, b, 4); return v; }
    case detail::kFloat64: { double v; std::memcpy(&v, b, 8); return v; }
    default: return std::nan("");
  }
}

std::string fields_text(const CloudMsg& msg) {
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

CloudLayout layout_of(const CloudMsg& msg, const ImportConfig& config, const std::string& where) {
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
    if (size_t(f.offset) + bytes * std::max<uint32_t>(f.count, 1) > msg.point_step)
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

ScanResult convert_cloud(const CloudMsg& msg, double stamp_s, const ImportConfig& config, const std::string& where) {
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
      const auto get = [&](int i) { return value_at(p + field(i).offset, field(i).datatype, msg.is_bigendian); };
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
    if (sweep.absolute && field(l.time).datatype == detail::kFloat32)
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
json time_facts(const CloudMsg& msg, const ImportConfig& config) {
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
      const ScanResult r = convert_cloud(msg, msg.stamp_s, config, "first cloud");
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

// ----- stamps, samples, extrinsics ------------------------------------------

double stamp_of(double header_s, const BagMessage& m, const ImportConfig& config) {
  if (config.stamp_source == "bag") return m.record_s();
  if (header_s == 0.0)
    throw InputError(m.where(), "header.stamp is 0 (unset by the driver); import with --set stamp_source=bag");
  return header_s;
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

// T_base_frame from tf_static: the chain of transforms from `frame` up to
// `base`. False when `frame` does not hang below `base`.
bool chain_to(const std::map<std::string, detail::TransformMsg>& by_child, const std::string& base,
              const std::string& frame, Eigen::Isometry3d& T_base_frame) {
  T_base_frame = Eigen::Isometry3d::Identity();
  std::string f = frame;
  for (size_t depth = 0; f != base; ++depth) {
    const auto it = by_child.find(f);
    if (it == by_child.end() || depth > by_child.size()) return false;
    T_base_frame = it->second.T_parent_child * T_base_frame;
    f = it->second.parent;
  }
  return true;
}

// The base frame of a tf tree: base_link, else base_footprint, else the root
// above the LiDAR's frame.
std::string base_frame(const std::map<std::string, detail::TransformMsg>& by_child, const std::string& lidar_frame) {
  std::set<std::string> frames;
  for (const auto& [child, t] : by_child) frames.insert({child, t.parent});
  for (const char* name : {"base_link", "base_footprint"})
    if (frames.count(name)) return name;
  std::string f = lidar_frame;
  for (size_t depth = 0; by_child.count(f) && depth <= by_child.size(); ++depth) f = by_child.at(f).parent;
  return f;
}

// Sets T_base_lidar and T_base_imu from tf_static; returns what it did, for
// import.json, and adds a warning for a frame tf_static does not reach.
std::string extrinsics_from_tf(const std::vector<detail::TransformMsg>& tf, const std::string& lidar_frame,
                               const std::string& imu_frame, io::SessionMeta& meta, json& warnings) {
  std::map<std::string, detail::TransformMsg> by_child;
  for (const auto& t : tf) by_child[t.child] = t;
  const std::string base = base_frame(by_child, lidar_frame);
  const auto set = [&](const std::string& frame, const char* what, Eigen::Isometry3d& T) {
    if (frame.empty()) return;
    if (!chain_to(by_child, base, frame, T)) {
      T = Eigen::Isometry3d::Identity();
      warnings.push_back("tf_static has no transform from " + base + " to the " + what + " frame '" + frame +
                         "': T_base_" + what + " is identity (pass --extrinsics)");
    }
  };
  set(lidar_frame, "lidar", meta.T_base_lidar);
  set(imu_frame, "imu", meta.T_base_imu);
  return "tf_static, base frame " + base;
}

// Topics with their rates, as describe_bag lists them.
json topics_json(const std::vector<TopicInfo>& topics) {
  json list = json::array();
  for (const auto& t : topics) {
    const double span = t.last_s - t.first_s;
    list.push_back({{"topic", t.topic}, {"type", t.type}, {"messages", t.messages},
                    {"rate_hz", t.messages > 1 && span > 0 ? double(t.messages - 1) / span : 0.0}});
  }
  return list;
}

}  // namespace

json describe_bag(const fs::path& path, const ImportConfig& config) {
  const auto source = open_source(path);
  json j;
  j["schema"] = "groundslam.import.describe";
  j["version"] = 1;
  j["bag"] = fs::absolute(path).string();
  j.update(source->facts());
  const auto topics = source->topics();
  double start_s = 0.0, end_s = 0.0;
  bool any = false;
  for (const auto& t : topics) {
    if (t.messages == 0) continue;
    start_s = any ? std::min(start_s, t.first_s) : t.first_s;
    end_s = any ? std::max(end_s, t.last_s) : t.last_s;
    any = true;
  }
  j["start_s"] = start_s;
  j["end_s"] = end_s;
  j["duration_s"] = end_s - start_s;
  j["topics"] = topics_json(topics);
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
  selected["extrinsics"] = tf_static_topic(topics).empty() ? "none in the bag" : "/tf_static";
  j["selected"] = selected;
  // The first cloud of every PointCloud2 topic: its fields and time field.
  for (const auto& t : topics) {
    if (detail::canonical_type(t.type) != kCloudType || t.messages == 0) continue;
    source->read({t.topic}, [&](const BagMessage& m) {
      const CloudMsg msg = m.cloud();
      json cloud = {{"topic", t.topic},       {"fields", fields_text(msg)}, {"width", msg.width},
                    {"height", msg.height}, {"point_step", msg.point_step}, {"is_dense", msg.is_dense},
                    {"point_time", time_facts(msg, config)}};
      j["clouds"].push_back(cloud);
      if (t.topic == lidar.topic || (lidar.topic.empty() && !j.contains("lidar_fields"))) {
        j["lidar_fields"] = cloud["fields"];
        j["point_time"] = cloud["point_time"];
      }
      return false;
    });
  }
  j["warnings"] = warnings;
  return j;
}

json import_bag(const fs::path& path, const fs::path& out, const BagTopics& requested,
                const fs::path& extrinsics_yaml, const ImportConfig& config, bool replace) {
  io::SessionMeta meta;
  if (!extrinsics_yaml.empty()) detail::read_extrinsics(extrinsics_yaml, meta);
  const auto source = open_source(path);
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
  std::vector<detail::TransformMsg> tf_static;
  std::string lidar_frame, imu_frame;
  size_t nonfinite = 0, empty_scans = 0, shifted = 0, points = 0, nan_samples = 0;
  double max_shift_s = 0.0;
  bool any_time = false, any_absolute = false, first_cloud = true;
  int max_ring = -1, width = 0, height = 0;

  const auto topics = source->topics();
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
  // tf_static gives the extrinsics unless a file does.
  const std::string tf_topic = extrinsics_yaml.empty() ? tf_static_topic(topics) : "";
  summary["topics"] = {{"lidar", lidar.topic}, {"imu", imu_topic.topic}, {"wheel", wheel_topic.topic}};

  std::vector<std::string> wanted = {lidar.topic};
  size_t total = 0;
  for (const auto* t : {&imu_topic.topic, &wheel_topic.topic, &tf_topic})
    if (!t->empty()) wanted.push_back(*t);
  for (const auto& t : topics)
    if (std::find(wanted.begin(), wanted.end(), t.topic) != wanted.end()) total += t.messages;
  std::map<std::string, size_t> index;  // messages seen per topic
  Progress progress("reading " + path.filename().string(), total);
  const auto encoding =
      config.pcd_encoding == "binary" ? io::PcdEncoding::binary : io::PcdEncoding::binary_compressed;
  source->read(wanted, [&](const BagMessage& m) {
    const std::string& topic = m.topic();
    const std::string where = m.where();
    ++index[topic];
    progress.tick();
    if (topic == lidar.topic) {
      const CloudMsg msg = m.cloud();
      ScanResult scan = convert_cloud(msg, stamp_of(msg.stamp_s, m, config), config, where);
      nonfinite += scan.nonfinite;
      if (scan.cloud.empty()) {
        ++empty_scans;
        return true;
      }
      if (first_cloud) {
        any_time = scan.cloud.has_time();
        width = int(msg.width);
        height = int(msg.height);
        lidar_frame = msg.frame_id;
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
      const detail::ImuMsg msg = m.imu();
      if (imu_frame.empty()) imu_frame = msg.frame_id;
      io::ImuSample s;
      s.t = stamp_of(msg.stamp_s, m, config);
      s.gyro = msg.gyro;
      s.accel = msg.accel;
      if (s.gyro.allFinite() && s.accel.allFinite()) imu.push_back(s);
      else ++nan_samples;
    } else if (topic == wheel_topic.topic) {
      const detail::WheelMsg msg = m.wheel();
      const io::WheelSample s{stamp_of(msg.stamp_s, m, config), msg.v_mps};
      if (std::isfinite(s.v)) wheel.push_back(s);
      else ++nan_samples;
    } else if (topic == tf_topic) {
      for (auto& t : m.transforms()) tf_static.push_back(std::move(t));
    }
    return true;
  });
  progress.done();
  if (stamps.empty())
    throw InputError(path, lidar.topic + " holds " + std::to_string(index[lidar.topic]) +
                               " clouds but no points (every cloud is empty or all NaN)");
  if (!imu_topic.topic.empty() && imu.empty()) throw InputError(path, imu_topic.topic + " holds no usable IMU sample");
  if (!wheel_topic.topic.empty() && wheel.empty())
    throw InputError(path, wheel_topic.topic + " holds no usable wheel sample");
  meta.source = "bag " + fs::absolute(path).string() + " " + lidar.topic;
  summary["messages"] = index;
  if (extrinsics_yaml.empty() && tf_static.empty() &&
      std::any_of(topics.begin(), topics.end(), [](const TopicInfo& t) { return t.topic == "/tf"; }))
    warnings.push_back("the bag has /tf but no /tf_static: extrinsics are identity (transforms at run time are "
                       "not read; pass --extrinsics)");
  summary["extrinsics"] = !extrinsics_yaml.empty() ? "file " + fs::absolute(extrinsics_yaml).string()
                          : !tf_static.empty()     ? extrinsics_from_tf(tf_static, lidar_frame, imu_frame, meta, warnings)
                                                   : std::string("identity (no --extrinsics, no /tf_static)");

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

  // A rosbag2 folder is named by the folder, a file by its stem.
  const fs::path named = fs::absolute(path).lexically_normal();
  meta.name = fs::is_directory(path) ? (named.has_filename() ? named.filename() : named.parent_path().filename()).string()
                                     : path.stem().string();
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
