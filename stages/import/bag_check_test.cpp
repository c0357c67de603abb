// The bag records' check: valid bags pass, malformed ones (found by
// fuzzing: header lengths of 2.3 GB, header fields longer than their header,
// chunk sizes beyond the file, offsets that point nowhere) are InputErrors
// naming the file and the offset, before rosbag_storage reads them.
#include <gtest/gtest.h>

#include <cstring>
#include <fstream>
#include <map>

#include "io/pcd.hpp"
#include "io/session.hpp"
#include "pipeline/errors.hpp"
#include "stages/import/bag_check.hpp"
#include "stages/import/bag_fixture.hpp"
#include "stages/import/import.hpp"
#include "tests/testing.hpp"

namespace fs = std::filesystem;
namespace gi = gs::import;
using gs::testing::TempDir;

namespace {

std::string read_all(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

fs::path write_all(const fs::path& p, const std::string& bytes) {
  std::ofstream(p, std::ios::binary) << bytes;
  return p;
}

std::string u32(uint32_t v) { return std::string(reinterpret_cast<const char*>(&v), 4); }
std::string u64(uint64_t v) { return std::string(reinterpret_cast<const char*>(&v), 8); }

// One record: header fields name=value, then data.
std::string record(const std::vector<std::pair<std::string, std::string>>& fields, const std::string& data) {
  std::string header;
  for (const auto& [k, v] : fields) header += u32(uint32_t(k.size() + 1 + v.size())) + k + "=" + v;
  return u32(uint32_t(header.size())) + header + u32(uint32_t(data.size())) + data;
}

std::string bag_header(uint64_t index_pos, uint32_t conns, uint32_t chunks) {
  return record({{"op", "\x03"}, {"index_pos", u64(index_pos)}, {"conn_count", u32(conns)}, {"chunk_count", u32(chunks)}},
                std::string(64, ' '));
}

// A small bag as drivers record it: 2 scans of 4 points, IMU and wheel.
fs::path small_bag(const fs::path& dir, const std::string& compression) {
  const fs::path s = dir / "session";
  fs::create_directories(s / "lidar");
  gs::PointCloud c;
  for (int k = 0; k < 4; ++k) {
    c.xyz.emplace_back(float(k), 1.f, 2.f);
    c.time_s.push_back(0.01f * float(k));
    c.intensity.push_back(float(k));
    c.ring.push_back(uint16_t(k));
  }
  gs::io::write_pcd(s / "lidar" / "000000.pcd", c);
  gs::io::write_pcd(s / "lidar" / "000001.pcd", c);
  gs::io::write_stamps(s / "lidar" / "stamps.txt", {100.0, 100.1});
  gs::io::SessionMeta meta;
  meta.lidar.point_time = true;
  gs::io::write_session_meta(s / "session.yaml", meta);
  gi::testing::BagWriteOptions o;
  o.compression = compression;
  const fs::path bag = dir / ("small_" + compression + ".bag");
  gi::testing::write_bag(gs::io::open_session(s), {{100.0, {0, 0, 0}, {0, 0, 9.81}}}, {{100.0, 1.0}}, bag, o);
  return bag;
}

std::string check_error(const fs::path& bag) {
  try {
    gi::detail::check_bag_records(bag);
  } catch (const gs::InputError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no InputError for " << bag;
  return "";
}

#define EXPECT_BAG_ERROR(bag, fragment)                                   \
  do {                                                                    \
    const std::string m_ = check_error(bag);                              \
    EXPECT_NE(m_.find((bag).string()), std::string::npos) << m_;          \
    EXPECT_NE(m_.find(fragment), std::string::npos) << m_;                \
  } while (0)

}  // namespace

TEST(BagCheck, ValidBagsPassInEveryCompression) {
  TempDir dir;
  for (const char* compression : {"none", "lz4", "bz2"}) {
    const fs::path bag = small_bag(dir.path(), compression);
    EXPECT_NO_THROW(gi::detail::check_bag_records(bag)) << compression;
    EXPECT_EQ(gi::describe_bag(bag)["topics"].size(), 3u) << compression;
  }
}

TEST(BagCheck, AHeaderLengthBeyondTheFileIsRefusedBeforeAnyAllocation) {
  // rosbag once allocated the 2.3 GB this length asks for.
  TempDir dir;
  std::string b = read_all(small_bag(dir.path(), "none"));
  const std::string huge = u32(0x89abcdefu);
  b.replace(13, 4, huge);
  const fs::path bag = write_all(dir / "huge.bag", b);
  EXPECT_BAG_ERROR(bag, "offset 13: record header of 2309737967 bytes runs past the end");
  // Through the importer's open path: the same InputError.
  try {
    gi::describe_bag(bag);
    ADD_FAILURE() << "no error";
  } catch (const gs::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("offset 13"), std::string::npos) << e.what();
  }
}

TEST(BagCheck, AHeaderFieldLongerThanItsHeaderIsAnError) {
  // 96 bytes: ros::Header::parse read past its buffer on this one.
  TempDir dir;
  std::string b = "#ROSBAG V2.0\n" + u32(12) + u32(1000) + "op=\x03xxxx" + u32(60) + std::string(60, ' ');
  b.resize(96, ' ');
  const fs::path bag = write_all(dir / "field.bag", b);
  EXPECT_BAG_ERROR(bag, "offset 13: a header field of 1000 bytes runs past its header");
  const fs::path noeq = write_all(dir / "noeq.bag", "#ROSBAG V2.0\n" + u32(8) + u32(4) + "op\x03x" + u32(0));
  EXPECT_BAG_ERROR(noeq, "has no '='");
}

TEST(BagCheck, TruncatedBagsNameTheOffset) {
  TempDir dir;
  const std::string b = read_all(small_bag(dir.path(), "lz4"));
  for (size_t cut : {size_t(14), size_t(20), b.size() / 2, b.size() - 3}) {
    const fs::path bag = write_all(dir / ("cut" + std::to_string(cut) + ".bag"), b.substr(0, cut));
    EXPECT_BAG_ERROR(bag, "offset ");
  }
}

TEST(BagCheck, ChunkSizesAndOffsetsAreChecked) {
  TempDir dir;
  const std::string magic = "#ROSBAG V2.0\n";
  const std::string header = bag_header(0, 0, 1);
  // An uncompressed chunk declaring 4 GB.
  const fs::path big = write_all(dir / "big.bag", magic + header +
                                                      record({{"op", "\x05"}, {"compression", "none"}, {"size", u32(0xfffffff0u)}}, "x"));
  EXPECT_BAG_ERROR(big, "more than 1 GiB");
  // An lz4 chunk of 8 bytes declaring 512 MB.
  const fs::path lz = write_all(dir / "lz.bag", magic + header +
                                                    record({{"op", "\x05"}, {"compression", "lz4"}, {"size", u32(1u << 29)}}, "12345678"));
  EXPECT_BAG_ERROR(lz, "cannot hold");
  // A message record inside a chunk whose data runs past the chunk.
  const std::string inner = record({{"op", "\x02"}, {"conn", u32(0)}, {"time", u64(1)}}, "abcd");
  std::string bad_inner = inner;
  bad_inner.replace(bad_inner.size() - 8, 4, u32(4000));
  const fs::path in = write_all(dir / "inner.bag", magic + header +
                                                       record({{"op", "\x05"}, {"compression", "none"}, {"size", u32(uint32_t(bad_inner.size()))}}, bad_inner));
  EXPECT_BAG_ERROR(in, "inside the chunk, byte ");
  // The bag header's index position on no record.
  const fs::path idx = write_all(dir / "idx.bag", magic + bag_header(7, 0, 0));
  EXPECT_BAG_ERROR(idx, "index_pos 7 is no record's start");
  // An index entry pointing into the middle of a record.
  const std::string chunk = record({{"op", "\x05"}, {"compression", "none"}, {"size", u32(uint32_t(inner.size()))}}, inner);
  const std::string index = record({{"op", "\x04"}, {"ver", u32(1)}, {"conn", u32(0)}, {"count", u32(1)}}, u64(1) + u32(3));
  const fs::path entry = write_all(dir / "entry.bag", magic + header + chunk + index);
  EXPECT_BAG_ERROR(entry, "points at chunk offset 3");
}

TEST(BagCheck, OtherFormatVersionsAndNonBagsAreErrors) {
  TempDir dir;
  const fs::path old = write_all(dir / "old.bag", "#ROSBAG V1.2\n" + std::string(100, '\0'));
  EXPECT_BAG_ERROR(old, "version 1.2");
  const fs::path text = write_all(dir / "text.bag", "hello, this is not a bag\n");
  EXPECT_BAG_ERROR(text, "offset 0: not a bag: does not start with '#ROSBAG V2.0'");
  const fs::path empty = write_all(dir / "empty.bag", "");
  EXPECT_BAG_ERROR(empty, "offset 0");
}
