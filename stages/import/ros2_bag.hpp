// ROS 2 bags (rosbag2) as a BagSource: a rosbag2 folder (metadata.yaml and
// its .db3 or .mcap files, split bags in the order metadata.yaml lists them),
// a single .mcap file or a single .db3 file. sqlite3 files through libsqlite3
// (rosbag2's schema: tables topics and messages), MCAP files through
// mcap.hpp, messages decoded from CDR by cdr.hpp. rosbag2's zstd compression
// is read in both modes (whole files, or each message). No ROS header.
#pragma once

#include "stages/import/bag_source.hpp"

namespace gs::import::detail {

// Declared in bag_source.hpp: open_ros2_bag, is_ros2_bag.

// zstd frames (a rosbag2 message or file compressed by rosbag2) decompressed;
// InputError naming `where` when damaged.
std::vector<uint8_t> zstd_decompress(const uint8_t* data, size_t size, const std::string& where);

}  // namespace gs::import::detail
