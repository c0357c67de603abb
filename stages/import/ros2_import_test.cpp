// groundslam-import on ROS 2 bags: a recording written as rosbag2 folders
// (MCAP and sqlite3), single files, split bags, compressed chunks and
// messages, big-endian CDR, tf_static; every kind of bad ROS 2 bag.
#include <gtest/gtest.h>
#include <unistd.h>
#include <zstd.h>

#include <cstring>
#include <fstream>

#include "io/session.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "stages/import/cdr.hpp"
#include "stages/import/import.hpp"
#include "stages/import/import_test_util.hpp"
#include "stages/import/mcap.hpp"
#include "stages/import/ros2_bag.hpp"
#include "stages/import/ros2_fixture.hpp"

namespace gs::import {
namespace {
namespace fs = std::filesystem;
using gs::testing::TempDir;
using json = nlohmann::json;
using test_util::expect_bad_bag;
using test_util::expect_same_session;
using test_util::make_recording;
using test_util::Recording;
using test_util::run_import;

const bool quiet_logs = (gs::log::set_level(gs::LogLevel::warn), true);

std::vector<fs::path> write_bag(const Recording& r, const fs::path& dir, const testing::Ros2WriteOptions& o) {
  return testing::write_ros2_bag(r.session, r.imu, r.wheel, dir, o);
}

TEST(Mcap, Crc32IsTheZlibCrc) {
  const std::string check = "123456789";  // the CRC catalogue's check input
  EXPECT_EQ(detail::crc32(reinterpret_cast<const uint8_t*>(check.data()), check.size()), 0xCBF43926u);
  EXPECT_EQ(detail::crc32(reinterpret_cast<const uint8_t*>(check.data()) + 4, 5,
                          detail::crc32(reinterpret_cast<const uint8_t*>(check.data()), 4)),
            0xCBF43926u);
}

TEST(Cdr, AlignmentAndByteOrder) {
  // uint8 1, then uint32 2 aligned to 4 and float64 3 aligned to 8, both
  // counted from the end of the 4-byte header: bytes 4, 8 and 12.
  const std::vector<uint8_t> le = {0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 8, 0x40};
  detail::CdrReader r(le.data(), le.size(), "le");
  EXPECT_FALSE(r.big_endian());
  EXPECT_EQ(r.u8(), 1);
  EXPECT_EQ(r.u32(), 2u);
  EXPECT_EQ(r.f64(), 3.0);
  EXPECT_EQ(r.offset(), le.size());
  const std::vector<uint8_t> be = {0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 2, 0x40, 8, 0, 0, 0, 0, 0, 0};
  detail::CdrReader b(be.data(), be.size(), "be");
  EXPECT_TRUE(b.big_endian());
  EXPECT_EQ(b.u8(), 1);
  EXPECT_EQ(b.u32(), 2u);
  EXPECT_EQ(b.f64(), 3.0);
  detail::CdrReader cut(be.data(), be.size() - 1, "cut.mcap: /x message 0");
  cut.u8();
  cut.u32();
  try {
    cut.f64();
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("cut.mcap: /x message 0: CDR ends at byte 19"), std::string::npos) << e.what();
  }
}

struct Variant {
  std::string storage, compression, convention;
  bool big_endian;
  friend void PrintTo(const Variant& v, std::ostream* os) {
    *os << v.storage << " " << v.compression << " " << v.convention << (v.big_endian ? " big-endian" : "");
  }
};

class Ros2RoundTrip : public ::testing::TestWithParam<Variant> {};

// A rosbag2 folder imports to a session whose scans, IMU and wheel samples
// equal the recording's.
TEST_P(Ros2RoundTrip, SamePointsStampsAndMotion) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path());
  testing::Ros2WriteOptions o;
  o.storage = GetParam().storage;
  o.compression = GetParam().compression;
  o.convention = GetParam().convention;
  o.big_endian = GetParam().big_endian;
  o.messages_per_chunk = 25;
  write_bag(r, tmp / "run", o);
  const auto summary = import_bag(tmp / "run", tmp / "imported", {}, {}, ImportConfig{});
  EXPECT_EQ(summary["topics"]["lidar"], "/velodyne_points");
  EXPECT_EQ(summary["topics"]["imu"], "/imu/data");
  EXPECT_EQ(summary["topics"]["wheel"], "/odom");
  expect_same_session(r, tmp / "imported");
  EXPECT_EQ(io::open_session(tmp / "imported").meta.name, "run");

  const json facts = describe_bag(tmp / "run");
  EXPECT_EQ(facts["format"], "rosbag2 (" + o.storage + ")");
  if (o.storage == "mcap") {
    EXPECT_EQ(facts["compression"], o.compression);
  }
  ASSERT_EQ(facts["topics"].size(), 3u);
  EXPECT_EQ(facts["topics"][0]["type"], "sensor_msgs/msg/Imu");  // topics in name order
  EXPECT_EQ(facts["topics"][2]["type"], "sensor_msgs/msg/PointCloud2");
  EXPECT_EQ(facts["topics"][2]["messages"], 3);
  EXPECT_EQ(facts["selected"]["lidar"], "/velodyne_points");
  EXPECT_EQ(facts["point_time"]["field"], o.convention == "ouster" ? "t" : "time");
}

INSTANTIATE_TEST_SUITE_P(Storages, Ros2RoundTrip,
                         ::testing::Values(Variant{"mcap", "none", "velodyne", false},
                                           Variant{"mcap", "zstd", "ouster", false},
                                           Variant{"mcap", "lz4", "velodyne", true},
                                           Variant{"sqlite3", "none", "velodyne", false},
                                           Variant{"sqlite3", "none", "ouster", true}),
                         [](const auto& info) {
                           return info.param.storage + "_" + info.param.compression + "_" + info.param.convention +
                                  (info.param.big_endian ? "_big_endian" : "");
                         });

// A single .mcap written without summary (and without chunks) is scanned; a
// single .db3 needs no metadata.yaml.
TEST(Ros2Import, SingleFilesWithoutMetadata) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path());
  testing::Ros2WriteOptions o;
  o.summary = false;
  const auto mcap = write_bag(r, tmp / "scan", o);
  import_bag(mcap.at(0), tmp / "from_scan", {}, {}, ImportConfig{});
  expect_same_session(r, tmp / "from_scan");
  EXPECT_EQ(io::open_session(tmp / "from_scan").meta.name, "scan_0");
  o.chunked = false;
  const auto flat = write_bag(r, tmp / "flat", o);
  import_bag(flat.at(0), tmp / "from_flat", {}, {}, ImportConfig{});
  expect_same_session(r, tmp / "from_flat");
  o = {};
  o.storage = "sqlite3";
  const auto db3 = write_bag(r, tmp / "db", o);
  import_bag(db3.at(0), tmp / "from_db3", {}, {}, ImportConfig{});
  expect_same_session(r, tmp / "from_db3");
}

// A split bag (rosbag2 --max-bag-size) imports its files in metadata.yaml's order.
TEST(Ros2Import, SplitBagImportsInOrder) {
  for (const std::string storage : {"mcap", "sqlite3"}) {
    TempDir tmp;
    const Recording r = make_recording(tmp.path(), 4);
    testing::Ros2WriteOptions o;
    o.storage = storage;
    o.files = 3;
    const auto files = write_bag(r, tmp / "split", o);
    ASSERT_EQ(files.size(), 3u);
    const auto summary = import_bag(tmp / "split", tmp / "imported", {}, {}, ImportConfig{});
    EXPECT_EQ(summary["scans"], 4) << storage;
    expect_same_session(r, tmp / "imported");
    EXPECT_EQ(describe_bag(tmp / "split")["storage_files"].size(), 3u);
    EXPECT_EQ(describe_bag(tmp / "split" / "metadata.yaml")["storage_files"].size(), 3u);
  }
}

TEST(Ros2Import, TfStaticGivesTheExtrinsicsUnlessAFileDoes) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path());
  testing::Ros2WriteOptions o;
  o.tf_static = true;
  o.wheel_as_twist = true;
  write_bag(r, tmp / "tf", o);
  const auto summary = import_bag(tmp / "tf", tmp / "imported", {}, {}, ImportConfig{});
  EXPECT_EQ(summary["topics"]["wheel"], "/twist");
  EXPECT_EQ(summary["extrinsics"], "tf_static, base frame base_link");
  expect_same_session(r, tmp / "imported");
  const auto meta = io::read_session_meta(tmp / "imported" / "session.yaml");
  EXPECT_TRUE(meta.T_base_lidar.translation().isApprox(
      Eigen::Vector3d(testing::kTfLidarXyz[0], testing::kTfLidarXyz[1], testing::kTfLidarXyz[2])));
  EXPECT_TRUE(meta.T_base_lidar.linear().isIdentity(1e-12));
  EXPECT_TRUE(meta.T_base_imu.translation().isApprox(
      Eigen::Vector3d(testing::kTfImuXyz[0], testing::kTfImuXyz[1], testing::kTfImuXyz[2])));
  EXPECT_NEAR(Eigen::AngleAxisd(meta.T_base_imu.rotation()).angle(), M_PI / 2, 1e-9);

  const fs::path extrinsics = tmp / "extrinsics.yaml";
  std::ofstream(extrinsics) << "T_base_lidar: {translation_m: [0, 0, 2], quaternion_xyzw: [0, 0, 0, 1]}\n";
  import_bag(tmp / "tf", tmp / "from_file", {}, extrinsics, ImportConfig{});
  const auto from_file = io::read_session_meta(tmp / "from_file" / "session.yaml");
  EXPECT_TRUE(from_file.T_base_lidar.translation().isApprox(Eigen::Vector3d(0, 0, 2)));
  EXPECT_TRUE(from_file.T_base_imu.isApprox(Eigen::Isometry3d::Identity()));
}

// Transforms on /tf only are not taken for extrinsics, and the import says so.
TEST(Ros2Import, TfAtRunTimeIsNotRead) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path(), 2);
  testing::Ros2WriteOptions o;
  o.tf_at_run_time = true;
  write_bag(r, tmp / "tf", o);
  const auto summary = import_bag(tmp / "tf", tmp / "imported", {}, {}, ImportConfig{});
  EXPECT_EQ(summary["extrinsics"], "identity (no --extrinsics, no /tf_static)");
  ASSERT_EQ(summary["warnings"].size(), 1u) << summary.dump(2);
  EXPECT_NE(summary["warnings"][0].get<std::string>().find("/tf but no /tf_static"), std::string::npos);
  EXPECT_TRUE(io::read_session_meta(tmp / "imported" / "session.yaml").T_base_lidar.isApprox(Eigen::Isometry3d::Identity()));
}

// rosbag2's compression_mode MESSAGE: every message's CDR zstd-compressed.
TEST(Ros2Import, MessageCompressionMode) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path(), 2);
  testing::Ros2WriteOptions o;
  o.storage = "sqlite3";
  o.message_compression = true;
  write_bag(r, tmp / "compressed", o);
  import_bag(tmp / "compressed", tmp / "imported", {}, {}, ImportConfig{});
  expect_same_session(r, tmp / "imported");
  EXPECT_EQ(describe_bag(tmp / "compressed")["compression"], "zstd (rosbag2 message mode)");
}

// rosbag2's compression_mode FILE: every storage file zstd-compressed whole.
TEST(Ros2Import, FileCompressionMode) {
  for (const std::string storage : {"mcap", "sqlite3"}) {
    TempDir tmp;
    const Recording r = make_recording(tmp.path(), 2);
    testing::Ros2WriteOptions o;
    o.storage = storage;
    o.file_compression = true;
    o.files = 2;
    const auto files = write_bag(r, tmp / "compressed", o);
    ASSERT_EQ(files[1].extension(), ".zstd");
    import_bag(tmp / "compressed", tmp / "imported", {}, {}, ImportConfig{});
    expect_same_session(r, tmp / "imported");
    EXPECT_EQ(describe_bag(tmp / "compressed")["compression"], "zstd (rosbag2 file mode)");
  }
}

// A zstd file rewritten as a stream whose frame header does not state the
// content size (as rosbag2's streaming compressor may write it).
void recompress_without_content_size(const fs::path& file) {
  std::string plain;
  {
    const fs::path tmp = file.string() + ".plain";
    detail::decompress_zstd_file(file, tmp);
    std::ifstream in(tmp, std::ios::binary);
    plain.assign(std::istreambuf_iterator<char>(in), {});
    fs::remove(tmp);
  }
  ZSTD_CCtx* c = ZSTD_createCCtx();
  ZSTD_CCtx_setParameter(c, ZSTD_c_contentSizeFlag, 0);
  std::string packed(ZSTD_compressBound(plain.size()), '\0');
  ZSTD_outBuffer out{packed.data(), packed.size(), 0};
  ZSTD_inBuffer in{plain.data(), plain.size(), 0};
  while (ZSTD_compressStream2(c, &out, &in, ZSTD_e_end) != 0) {
  }
  ZSTD_freeCCtx(c);
  packed.resize(out.pos);
  ASSERT_EQ(ZSTD_getFrameContentSize(packed.data(), packed.size()), ZSTD_CONTENTSIZE_UNKNOWN);
  std::ofstream(file, std::ios::binary | std::ios::trunc) << packed;
}

// The temporary files of this process's FILE-mode decompressions.
std::vector<fs::path> own_temporaries() {
  const std::string prefix = "groundslam-" + std::to_string(::getpid()) + "-";
  std::vector<fs::path> found;
  for (const auto& e : fs::directory_iterator(fs::temp_directory_path()))
    if (e.path().filename().string().rfind(prefix, 0) == 0) found.push_back(e.path());
  return found;
}

// rosbag2 FILE mode, bounded: a storage file that decompresses to more than
// the bound (by default the smaller of 64 GiB and the temporary folder's
// free space less 1 GiB; here half the file's size) is an InputError naming
// the file (exit 3), and leaves no temporary file behind: refused before
// writing when its zstd header states the size, and as the output grows
// when it does not.
TEST(BadRos2Bag, FileCompressionBeyondTheBoundIsRefused) {
  for (const bool size_stated : {true, false}) {
    SCOPED_TRACE(size_stated ? "content size stated" : "content size not stated");
    TempDir tmp;
    testing::Ros2WriteOptions o;
    o.file_compression = true;
    const auto files = write_bag(make_recording(tmp.path(), 6), tmp / "bomb", o);
    if (!size_stated) recompress_without_content_size(files[0]);
    detail::decompress_zstd_file(files[0], tmp / "plain.mcap");  // under the default bound: whole
    const uint64_t plain_bytes = fs::file_size(tmp / "plain.mcap");
    // More than two of zstd's output buffers: some output is written before the bound is met.
    ASSERT_GT(plain_bytes, 2 * ZSTD_DStreamOutSize());
    const uint64_t limit = plain_bytes / 2;

    const auto bag = detail::open_ros2_bag(tmp / "bomb", limit);
    try {
      bag->topics();  // opens the storage file
      ADD_FAILURE() << "a storage file beyond the bound was read";
    } catch (const InputError& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find(files[0].string()), std::string::npos) << what;
      EXPECT_NE(what.find("decompresses to more than"), std::string::npos) << what;
      EXPECT_NE(what.find("free space in TMPDIR"), std::string::npos) << what;
    }
    EXPECT_EQ(own_temporaries(), std::vector<fs::path>{});  // removed at once, not when the bag closes

    EXPECT_THROW(detail::decompress_zstd_file(files[0], tmp / "partial.mcap", limit), InputError);
    EXPECT_FALSE(fs::exists(tmp / "partial.mcap"));
    // At the file's size, the bound lets it through.
    detail::decompress_zstd_file(files[0], tmp / "exact.mcap", plain_bytes);
    EXPECT_EQ(fs::file_size(tmp / "exact.mcap"), plain_bytes);
  }
}

// The binary at the default bound: a FILE-mode storage file whose zstd
// header states 1 PiB (a zstd bomb's claim) is refused before anything is
// written, exit 3 naming the file.
TEST(BadRos2Bag, ZstdBombIsExitThree) {
  TempDir tmp;
  testing::Ros2WriteOptions o;
  o.file_compression = true;
  const auto files = write_bag(make_recording(tmp.path()), tmp / "bomb", o);
  // Magic, a single-segment frame header with an 8-byte content size, then one RLE block.
  std::string frame = {'\x28', '\xb5', '\x2f', '\xfd', '\xe0'};
  for (int i = 0; i < 8; ++i) frame += char(((uint64_t(1) << 50) >> (8 * i)) & 0xff);
  const uint32_t block = 1u | (1u << 1) | (131072u << 3);  // the last block, RLE, 128 KiB
  frame += {char(block & 0xff), char((block >> 8) & 0xff), char((block >> 16) & 0xff), 'x'};
  ASSERT_EQ(ZSTD_getFrameContentSize(frame.data(), frame.size()), uint64_t(1) << 50);
  std::ofstream(files[0], std::ios::binary | std::ios::trunc) << frame;
  expect_bad_bag(run_import("--bag " + (tmp / "bomb").string(), tmp / "out"), files[0], "decompresses to more than");
}

// ----- the binary: bad ROS 2 bags ---------------------------------------------

void flip_byte(const fs::path& file, uint64_t at) {
  std::fstream f(file, std::ios::binary | std::ios::in | std::ios::out);
  f.seekg(std::streamoff(at));
  const char c = char(f.get() ^ 0x5a);
  f.seekp(std::streamoff(at));
  f.put(c);
}

TEST(BadRos2Bag, TruncatedMcap) {
  TempDir tmp;
  const auto files = write_bag(make_recording(tmp.path()), tmp / "cut", {});
  fs::resize_file(files[0], fs::file_size(files[0]) * 6 / 10);
  expect_bad_bag(run_import("--bag " + (tmp / "cut").string(), tmp / "out"), files[0], "truncated MCAP");
  testing::Ros2WriteOptions scan;
  scan.summary = false;
  const auto unsummarized = write_bag(make_recording(tmp.path()), tmp / "cut2", scan);
  // Cut inside the data, then the closing magic put back: a scan meets a record running past the end.
  std::string bytes;
  {
    std::ifstream in(unsummarized[0], std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  const std::string tail = bytes.substr(bytes.size() - 37);
  bytes.resize(bytes.size() / 2);
  std::ofstream(unsummarized[0], std::ios::binary | std::ios::trunc) << bytes + tail;
  const auto r = run_import("--bag " + unsummarized[0].string(), tmp / "out");
  expect_bad_bag(r, unsummarized[0], "truncated MCAP: record at byte");
}

TEST(BadRos2Bag, TruncatedDb3) {
  TempDir tmp;
  testing::Ros2WriteOptions o;
  o.storage = "sqlite3";
  const auto files = write_bag(make_recording(tmp.path()), tmp / "cut", o);
  fs::resize_file(files[0], fs::file_size(files[0]) / 2);
  expect_bad_bag(run_import("--bag " + (tmp / "cut").string(), tmp / "out"), files[0], "malformed");
}

TEST(BadRos2Bag, BadCrc) {
  TempDir tmp;
  const auto files = write_bag(make_recording(tmp.path()), tmp / "crc", {});
  flip_byte(files[0], fs::file_size(files[0]) / 3);  // inside a chunk's records
  expect_bad_bag(run_import("--bag " + files[0].string(), tmp / "out"), files[0], "CRC mismatch");
  const auto r = run_import("--bag " + files[0].string(), tmp / "out");
  EXPECT_NE(r.run.out.find("chunk at byte"), std::string::npos) << r.run.out;
  // Without chunks, the data section's CRC.
  testing::Ros2WriteOptions flat;
  flat.summary = false;
  flat.chunked = false;
  const auto flat_files = write_bag(make_recording(tmp.path()), tmp / "flat", flat);
  flip_byte(flat_files[0], fs::file_size(flat_files[0]) / 3);
  expect_bad_bag(run_import("--bag " + flat_files[0].string(), tmp / "out"), flat_files[0],
                 "data section CRC mismatch");
}

TEST(BadRos2Bag, UnknownChunkCompression) {
  TempDir tmp;
  testing::Ros2WriteOptions o;
  o.compression = "bz2";
  const auto files = write_bag(make_recording(tmp.path()), tmp / "bz2", o);
  const auto r = run_import("--bag " + (tmp / "bz2").string(), tmp / "out");
  expect_bad_bag(r, files[0], "unknown chunk compression 'bz2'");
  EXPECT_NE(r.run.out.find("chunk at byte"), std::string::npos) << r.run.out;
}

TEST(BadRos2Bag, CdrShorterThanItsType) {
  for (const std::string storage : {"mcap", "sqlite3"}) {
    TempDir tmp;
    testing::Ros2WriteOptions o;
    o.storage = storage;
    o.short_cloud_bytes = 100;
    const auto files = write_bag(make_recording(tmp.path()), tmp / "short", o);
    const auto r = run_import("--bag " + (tmp / "short").string(), tmp / "out");
    expect_bad_bag(r, files[0], "/velodyne_points message 0");
    EXPECT_NE(r.run.out.find("CDR ends at byte"), std::string::npos) << r.run.out;
    EXPECT_NE(r.run.out.find(storage == "mcap" ? "message record at byte" : "messages row id"), std::string::npos)
        << r.run.out;
  }
}

// fuzz_ros2: an error thrown while a sqlite3 query steps (a bad message)
// left the statement unfinalized, so sqlite3_close could not free the
// connection (LeakSanitizer in the fuzzer; here under make sanitize).
TEST(BadRos2Bag, Db3MessageErrorInProcess) {
  TempDir tmp;
  testing::Ros2WriteOptions o;
  o.storage = "sqlite3";
  o.short_cloud_bytes = 100;
  const auto files = write_bag(make_recording(tmp.path()), tmp / "short", o);
  try {
    import_bag(files[0], tmp / "out", {}, {}, ImportConfig{});
    FAIL() << "no InputError";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(files[0].string() + ": /velodyne_points message 0 (messages row id"),
              std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(tmp / "out"));
}

// A chunk whose uncompressed_size asks for 3 GiB: refused before anything
// is allocated (the codec cannot make that of the chunk's bytes).
TEST(BadRos2Bag, ChunkClaimsMoreThanItsCodecCanMake) {
  for (const std::string compression : {"zstd", "lz4"}) {
    TempDir tmp;
    testing::Ros2WriteOptions o;
    o.compression = compression;
    const auto files = write_bag(make_recording(tmp.path()), tmp / "big", o);
    std::string bytes;
    {
      std::ifstream in(files[0], std::ios::binary);
      bytes.assign(std::istreambuf_iterator<char>(in), {});
    }
    // The records from byte 8: <opcode u8><length u64><content>, up to the first chunk.
    size_t pos = 8;
    uint64_t len = 0;
    while (pos + 9 < bytes.size() && uint8_t(bytes[pos]) != 0x06) {
      std::memcpy(&len, bytes.data() + pos + 1, 8);
      pos += 9 + len;
    }
    ASSERT_LT(pos + 9 + 24, bytes.size());
    const uint64_t claim = uint64_t(3) << 30;
    std::memcpy(bytes.data() + pos + 9 + 16, &claim, 8);  // after message_start_time, message_end_time
    std::ofstream(files[0], std::ios::binary | std::ios::trunc) << bytes;
    const auto r = run_import("--bag " + (tmp / "big").string(), tmp / "out");
    expect_bad_bag(r, files[0], strf("chunk at byte %zu: chunk claims 3221225472 uncompressed bytes", pos));
  }
}

TEST(BadRos2Bag, TfCountBeyondItsBytes) {
  // A TFMessage of 4 + 4 bytes naming 8 transforms (each needs 72 bytes or more).
  const std::vector<uint8_t> cdr = {0, 1, 0, 0, 8, 0, 0, 0};
  EXPECT_THROW(detail::decode_tf(cdr.data(), cdr.size(), "tf"), InputError);
  try {
    detail::decode_tf(cdr.data(), cdr.size(), "x.mcap: /tf_static message 0");
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("x.mcap: /tf_static message 0: CDR ends at byte 8"), std::string::npos)
        << e.what();
  }
}

// Dashing and Eloquent wrote relative_file_paths with the folder's name in front.
TEST(Ros2Import, OldMetadataPathsWithTheFolderName) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path(), 2);
  write_bag(r, tmp / "old", {});
  std::string yaml;
  {
    std::ifstream in(tmp / "old" / "metadata.yaml");
    yaml.assign(std::istreambuf_iterator<char>(in), {});
  }
  const size_t p = yaml.find("    - old_0.mcap");
  ASSERT_NE(p, std::string::npos);
  yaml.replace(p, 16, "    - old/old_0.mcap");
  std::ofstream(tmp / "old" / "metadata.yaml", std::ios::trunc) << yaml;
  import_bag(tmp / "old", tmp / "imported", {}, {}, ImportConfig{});
  expect_same_session(r, tmp / "imported");
}

TEST(BadRos2Bag, MetadataNamesAMissingFile) {
  TempDir tmp;
  testing::Ros2WriteOptions o;
  o.files = 2;
  const auto files = write_bag(make_recording(tmp.path()), tmp / "split", o);
  fs::remove(files[1]);
  const auto r = run_import("--bag " + (tmp / "split").string(), tmp / "out");
  expect_bad_bag(r, tmp / "split" / "metadata.yaml", "split_1.mcap");
  EXPECT_NE(r.run.out.find("missing"), std::string::npos) << r.run.out;
  // A name the system refuses (ENAMETOOLONG) is missing too, not an internal error.
  const std::string long_name(300, 'a');
  std::ofstream(tmp / "split" / "metadata.yaml", std::ios::trunc)
      << "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  relative_file_paths:\n    - "
      << long_name << ".mcap\n";
  expect_bad_bag(run_import("--bag " + (tmp / "split").string(), tmp / "out"), tmp / "split" / "metadata.yaml",
                 "names the storage file " + long_name + ".mcap (relative_file_paths), which is missing");
  fs::remove(tmp / "split" / "metadata.yaml");
  expect_bad_bag(run_import("--bag " + (tmp / "split").string(), tmp / "out"), tmp / "split", "no metadata.yaml");
}

// groundslam-info --bag and import --dry-run describe a ROS 2 bag as a ROS 1 bag.
TEST(Ros2Cli, InfoAndDryRunDescribeTheBag) {
  TempDir tmp;
  testing::Ros2WriteOptions o;
  o.compression = "zstd";
  o.tf_static = true;
  write_bag(make_recording(tmp.path()), tmp / "run", o);
  const fs::path info = gs::testing::bin("info");
  if (!fs::exists(info)) GTEST_SKIP() << info << " is not built";
  for (const std::string& cmd : {info.string() + " --bag " + (tmp / "run").string(),
                                gs::testing::bin("import").string() + " --dry-run --bag " + (tmp / "run").string()}) {
    const auto r = gs::testing::run(cmd + " --log-level error 2>&1");
    EXPECT_EQ(r.exit_code, 0) << r.out;
    for (const char* s : {"rosbag2 (mcap)", "zstd", "/velodyne_points", "sensor_msgs/msg/PointCloud2", "/imu/data",
                          "/odom", "nav_msgs/msg/Odometry", "/tf_static", "time:float32", "velodyne", "import takes",
                          "extrinsics=/tf_static"})
      EXPECT_NE(r.out.find(s), std::string::npos) << s << "\n" << r.out;
  }
  EXPECT_FALSE(fs::exists(tmp / "out"));
}

}  // namespace
}  // namespace gs::import
