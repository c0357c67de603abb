// groundslam-import: recordings that are not native sessions (ROS 1 bags,
// ROS 2 bags, folders of PCD files) converted into native sessions
// (io/SESSION_FORMAT.md).
//
// The output is written into a temporary folder beside the target
// (OUT.tmp.<pid>) and renamed to OUT when whole; on any failure the temporary
// is removed, so a bad recording never leaves a half-written session.
//
// This header is light: no ROS header is included; ros1_bag.cpp holds them.
// Decisions are documented in stages/import/README.md.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

namespace gs::import {

struct ImportConfig {
  std::string time_field = "";          // per-point time field; "" detects time, t, timestamp, offset_time, time_offset
  std::string time_unit = "auto";       // unit of the time field; auto: float fields s, integer fields ns
  std::string time_reference = "auto";  // relative: offset from the scan's stamp; absolute: clock time; auto: by magnitude
  std::string stamp_source = "header";  // scan/IMU/wheel stamps: header.stamp, or the bag's record time
  double max_sweep_s = 1.0;             // per-point times spread wider than this are an error (wrong unit?) [s]
  std::string pcd_encoding = "binary_compressed";  // scans written as binary or binary_compressed PCD
  template <class V>
  void visit(V& v) {
    v("time_field", time_field,
      "per-point time field; \"\" detects time, t, timestamp, offset_time, time_offset");
    v.choice("time_unit", time_unit, {"auto", "s", "ms", "us", "ns"},
             "unit of the time field; auto: float fields s, integer fields ns");
    v.choice("time_reference", time_reference, {"auto", "relative", "absolute"},
             "relative: offset from the scan's stamp; absolute: clock time; auto: by magnitude");
    v.choice("stamp_source", stamp_source, {"header", "bag"},
             "scan/IMU/wheel stamps: header.stamp, or the bag's record time");
    v("max_sweep_s", max_sweep_s,
      "per-point times spread wider than this are an error (wrong unit?) [s]");
    v.choice("pcd_encoding", pcd_encoding, {"binary", "binary_compressed"},
             "scans written as binary or binary_compressed PCD");
  }
};

// Topics of a bag to import. "" finds the topic by message type (an error
// when two topics qualify); "none" leaves the stream out.
struct BagTopics {
  std::string lidar;  // sensor_msgs/PointCloud2
  std::string imu;    // sensor_msgs/Imu
  std::string wheel;  // nav_msgs/Odometry or geometry_msgs/TwistStamped
};

struct PcdDirOptions {
  std::filesystem::path stamps_file;  // one stamp a line; empty: stamps from the file names
};

// `bag`: a ROS 1 .bag file, a rosbag2 folder, or a single .mcap or .db3 file.
// What a bag holds, without writing anything: topics, types, message counts,
// rates, the fields of the first PointCloud2 and the per-point time detected,
// and which topics an import would take. InputError for an unreadable bag.
nlohmann::json describe_bag(const std::filesystem::path& bag, const ImportConfig& config = {});

// What a PCD folder holds: files, stamps (file or names), rate, the first
// scan's fields and per-point time. InputError when it holds no usable scans.
nlohmann::json describe_pcd_dir(const std::filesystem::path& dir, const PcdDirOptions& options = {},
                                const ImportConfig& config = {});

// Imports into `out` (which must not exist, unless `replace`). Returns a
// summary (also written as OUT/import.json): counts, topics, dropped points,
// stamp shifts, warnings. InputError (exit 3) for a bad recording,
// ConfigError (exit 2) for bad options.
nlohmann::json import_bag(const std::filesystem::path& bag, const std::filesystem::path& out,
                          const BagTopics& topics, const std::filesystem::path& extrinsics_yaml,
                          const ImportConfig& config, bool replace = false);
nlohmann::json import_pcd_dir(const std::filesystem::path& dir, const std::filesystem::path& out,
                              const PcdDirOptions& options,
                              const std::filesystem::path& extrinsics_yaml,
                              const ImportConfig& config, bool replace = false);

// The facts of describe_* as lines a person reads.
std::string to_text(const nlohmann::json& facts);

}  // namespace gs::import
