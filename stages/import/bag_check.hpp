// The records of a ROS 1 bag (format 2.0) checked before Debian's
// rosbag_storage reads them. rosbag trusts the file: a record header's length
// becomes an allocation (a 4-byte length of 2.3 GB is a 2.3 GB buffer), a
// header field's length is read past its buffer (ros::Header::parse), and the
// offsets of the index are followed without a bound. No ROS headers here.
#pragma once

#include <filesystem>

namespace gs::import::detail {

// Walks every record of the bag: each length within the file (and within its
// header or chunk), each header field well formed, the bag header's index
// position and every chunk-info position on a record of the right kind, the
// index entries on message records inside their chunk (chunks are
// decompressed, lz4 and bz2, up to 1 GiB each), every connection id declared.
// InputError naming the file, the byte offset and what is wrong. An
// unindexed bag (index position 0) passes: rosbag reports it.
void check_bag_records(const std::filesystem::path& bag);

}  // namespace gs::import::detail
