// ROS 2 bags (rosbag2) as a BagSource: a rosbag2 folder (metadata.yaml and
// its .db3 or .mcap files, split bags in the order metadata.yaml lists them),
// a single .mcap file or a single .db3 file. sqlite3 files through libsqlite3
// (rosbag2's schema: tables topics and messages), MCAP files through
// mcap.hpp, messages decoded from CDR by cdr.hpp. rosbag2's zstd compression
// is read in both modes (whole files, or each message). No ROS header.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>

#include "stages/import/bag_source.hpp"

namespace gs::import::detail {

// Declared in bag_source.hpp: open_ros2_bag, is_ros2_bag.

// zstd frames (a rosbag2 message or file compressed by rosbag2) decompressed;
// InputError naming `where` when damaged.
std::vector<uint8_t> zstd_decompress(const uint8_t* data, size_t size, const std::string& where);

// The bound of one storage file of a rosbag2 FILE-mode bag decompressed into
// the temporary folder: 64 GiB, above an hour of a 128-beam LiDAR's clouds
// (~10 MB/s, 36 GiB), which rosbag2 would have split into several files;
// more from one file is a damaged file or a zstd bomb.
constexpr uint64_t kMaxDecompressedFileBytes = uint64_t(64) << 30;
// Free space the decompression leaves on the temporary folder's file system
// (the system's other users, and the session the import writes when OUT is
// on the same file system get at least this much): 1 GiB.
constexpr uint64_t kTempSpaceMarginBytes = uint64_t(1) << 30;

// The zstd file `file` (a rosbag2 FILE-mode storage file) decompressed,
// streamed, into `out`, bounded: InputError naming `file` ("decompresses to
// more than ...; free space in TMPDIR ...") once the output would exceed the
// smaller of `max_bytes` and the free space of out's file system less
// kTempSpaceMarginBytes. Checked before writing (the frame header's content
// size, when it states one) and as the output grows (the free space looked
// at again every 64 MiB). On any error `out` is removed.
void decompress_zstd_file(const std::filesystem::path& file, const std::filesystem::path& out,
                          uint64_t max_bytes = kMaxDecompressedFileBytes);

// open_ros2_bag (bag_source.hpp) with the bound of decompress_zstd_file for
// a FILE-mode bag's storage files (tests pass a small one).
std::unique_ptr<BagSource> open_ros2_bag(const std::filesystem::path& bag, uint64_t max_decompressed_file_bytes);

}  // namespace gs::import::detail
