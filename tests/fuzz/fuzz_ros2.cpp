// libFuzzer target: ROS 2 bags (stages/import/ros2_bag.cpp, mcap.cpp,
// cdr.cpp). The first byte picks what the rest of the input is:
//   0  an .mcap file        describe_bag, then every message decoded by its type
//   1  a .db3 file          the same through sqlite3
//   2  a rosbag2 folder     u32 n (little-endian), n bytes of metadata.yaml,
//                           then the storage file, written under every name
//                           the fixture's metadata.yaml uses (bag_0.mcap,
//                           bag_0.db3 and their .zstd for FILE compression)
//   3  one CDR message      the next byte picks the type (PointCloud2, Imu,
//                           Odometry, TwistStamped, TFMessage)
// The seeds (fuzz_seeds) are bags written by stages/import/ros2_fixture.cpp.
#include <algorithm>
#include <cstring>
#include <map>

#include "stages/import/bag_source.hpp"
#include "stages/import/cdr.hpp"
#include "stages/import/import.hpp"
#include "tests/fuzz/fuzz_input.hpp"

namespace {
using namespace gs::import;

// What describe_bag leaves out: every message of every topic decoded.
void decode_all(const std::filesystem::path& bag) {
  describe_bag(bag);
  const auto source = detail::open_ros2_bag(bag);
  std::vector<std::string> topics;
  std::map<std::string, std::string> type;
  for (const auto& t : source->topics()) {
    topics.push_back(t.topic);
    type[t.topic] = detail::canonical_type(t.type);
  }
  source->read(topics, [&](const detail::BagMessage& m) {
    const std::string& t = type[m.topic()];
    if (t == "sensor_msgs/PointCloud2") m.cloud();
    else if (t == "sensor_msgs/Imu") m.imu();
    else if (t == "nav_msgs/Odometry" || t == "geometry_msgs/TwistStamped") m.wheel();
    else if (t == "tf2_msgs/TFMessage") m.transforms();
    return true;
  });
}

void folder(const uint8_t* data, size_t size) {
  uint32_t n = 0;
  if (size >= 4) std::memcpy(&n, data, 4);
  const size_t yaml = size >= 4 ? std::min<size_t>(n, size - 4) : 0;
  const std::filesystem::path dir = gs::fuzz::scratch() / "bag";
  std::filesystem::create_directories(dir);
  const uint8_t* storage = data + 4 + yaml;
  const size_t storage_size = size >= 4 ? size - 4 - yaml : 0;
  gs::fuzz::write_input(size >= 4 ? data + 4 : data, yaml, "bag/metadata.yaml");
  for (const char* name : {"bag/bag_0.mcap", "bag/bag_0.db3", "bag/bag_0.mcap.zstd", "bag/bag_0.db3.zstd"})
    gs::fuzz::write_input(storage, storage_size, name);
  decode_all(dir);
}

void cdr(const uint8_t* data, size_t size) {
  if (size == 0) return;
  const uint8_t* p = data + 1;
  const size_t n = size - 1;
  switch (data[0] % 5) {
    case 0: detail::decode_cloud(p, n, "cdr"); break;
    case 1: detail::decode_imu(p, n, "cdr"); break;
    case 2: detail::decode_odometry(p, n, "cdr"); break;
    case 3: detail::decode_twist_stamped(p, n, "cdr"); break;
    default: detail::decode_tf(p, n, "cdr");
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  const uint8_t* rest = data + 1;
  const size_t n = size - 1;
  return gs::fuzz::run([&] {
    switch (data[0] % 4) {
      case 0: decode_all(gs::fuzz::write_input(rest, n, "input.mcap")); break;
      case 1: decode_all(gs::fuzz::write_input(rest, n, "input.db3")); break;
      case 2: folder(rest, n); break;
      default: cdr(rest, n);
    }
  });
}
