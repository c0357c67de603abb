// Writes a small seed corpus for every fuzz target: OUT/<target>/seed_*,
// valid files as the project's writers produce them (a few KB each), so
// the fuzzers start inside the formats. Usage: fuzz_seeds OUT
#include <cstring>
#include <fstream>
#include <functional>
#include <iostream>
#include <map>
#include <set>

#include "io/keyframes.hpp"
#include "io/pcd.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "stages/import/bag_fixture.hpp"
#include "stages/import/mcap.hpp"
#include "stages/import/ros2_fixture.hpp"

namespace fs = std::filesystem;
using namespace gs;

namespace {

std::string read(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

void put(const fs::path& dir, const std::string& name, const std::string& bytes) {
  fs::create_directories(dir);
  std::ofstream(dir / name, std::ios::binary) << bytes;
}

PointCloud small_cloud(int n, bool columns) {
  PointCloud c;
  for (int k = 0; k < n; ++k) {
    c.xyz.emplace_back(float(k), 0.5f * float(k), -1.f);
    if (columns) {
      c.time_s.push_back(0.001f * float(k));
      c.intensity.push_back(float(k % 7));
      c.ring.push_back(uint16_t(k % 16));
    }
  }
  return c;
}

// ROS 2 bags (fuzz_ros2.cpp's modes): each variant of the fixture as a single
// .mcap or .db3 file (mode 0, 1) and as metadata.yaml with its storage file
// (mode 2); one CDR message of each type, both byte orders (mode 3).
void write_ros2_seeds(const io::Session& session, const std::vector<io::ImuSample>& imu,
                      const std::vector<io::WheelSample>& wheel, const fs::path& tmp, const fs::path& out) {
  struct Variant {
    const char* name;
    import::testing::Ros2WriteOptions o;
  };
  std::vector<Variant> variants;
  const auto add = [&](const char* name, const std::function<void(import::testing::Ros2WriteOptions&)>& set) {
    import::testing::Ros2WriteOptions o;
    o.messages_per_chunk = 4;
    set(o);
    variants.push_back({name, o});
  };
  add("mcap", [](auto&) {});
  add("mcap_zstd", [](auto& o) { o.compression = "zstd"; });
  add("mcap_lz4", [](auto& o) { o.compression = "lz4"; });
  add("mcap_nosummary", [](auto& o) { o.summary = false; });
  add("mcap_unchunked", [](auto& o) { o.chunked = false; o.summary = false; });
  add("mcap_be_ouster_tf", [](auto& o) { o.big_endian = true; o.convention = "ouster"; o.tf_static = true; });
  add("mcap_twist", [](auto& o) { o.wheel_as_twist = true; });
  add("mcap_message_zstd", [](auto& o) { o.message_compression = true; });
  add("mcap_file_zstd", [](auto& o) { o.file_compression = true; });
  add("db3", [](auto& o) { o.storage = "sqlite3"; });
  add("db3_be_tf", [](auto& o) { o.storage = "sqlite3"; o.big_endian = true; o.tf_static = true; });
  add("db3_message_zstd", [](auto& o) { o.storage = "sqlite3"; o.message_compression = true; });
  const fs::path dir = tmp / "bag";  // fuzz_ros2 writes the storage file as bag_0.*
  for (const auto& v : variants) {
    fs::remove_all(dir);
    const auto files = import::testing::write_ros2_bag(session, imu, wheel, dir, v.o);
    const std::string storage = read(files.at(0)), yaml = read(dir / "metadata.yaml");
    if (!v.o.file_compression && !v.o.message_compression)  // the compression is named only in metadata.yaml
      put(out, std::string("seed_") + v.name, std::string(1, v.o.storage == "mcap" ? 0 : 1) + storage);
    const uint32_t n = uint32_t(yaml.size());
    std::string folder(1, char(2));
    folder.append(reinterpret_cast<const char*>(&n), 4);
    put(out, std::string("seed_folder_") + v.name, folder + yaml + storage);
    if (v.o.storage != "mcap" || v.o.compression != "none" || !v.o.summary || v.o.message_compression ||
        v.o.file_compression)
      continue;
    // One message of each type: mode 3, the type byte as fuzz_ros2.cpp numbers them.
    const std::map<std::string, char> type = {{"sensor_msgs/msg/PointCloud2", 0}, {"sensor_msgs/msg/Imu", 1},
                                              {"nav_msgs/msg/Odometry", 2}, {"geometry_msgs/msg/TwistStamped", 3},
                                              {"tf2_msgs/msg/TFMessage", 4}};
    std::set<char> done;
    import::detail::McapReader reader(files.at(0));
    reader.read([&](const import::detail::McapMessage& m) {
      const auto t = type.find(reader.channels().at(m.channel).schema_name);
      if (t != type.end() && done.insert(t->second).second)
        put(out, std::string("seed_cdr_") + v.name + "_" + std::to_string(int(t->second)),
            std::string(1, char(3)) + std::string(1, t->second) + std::string(reinterpret_cast<const char*>(m.data), m.size));
      return true;
    });
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::cerr << "usage: fuzz_seeds OUT\n";
    return 2;
  }
  const fs::path out = argv[1];
  const fs::path tmp = out / "work";
  fs::create_directories(tmp);

  // PCD in every encoding; PLY ascii and binary; KITTI .bin.
  const io::PcdEncoding encodings[] = {io::PcdEncoding::ascii, io::PcdEncoding::binary,
                                       io::PcdEncoding::binary_compressed};
  for (int e = 0; e < 3; ++e) {
    io::write_pcd(tmp / "a.pcd", small_cloud(6, e != 0), encodings[e]);
    put(out / "pcd", "seed_" + std::to_string(e), read(tmp / "a.pcd"));
  }
  put(out / "pcd", "seed_organised",
      "VERSION 0.7\nFIELDS x y z _ rgb\nSIZE 4 4 4 1 4\nTYPE F F F U F\nCOUNT 1 1 1 4 1\nWIDTH 2\nHEIGHT 2\n"
      "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n1 2 3 0 0 0 0 4.2e-38\nnan nan nan 0 0 0 0 0\n"
      "4 5 6 0 0 0 0 1\n7 8 9 0 0 0 0 2\n");
  put(out / "ply", "seed_ascii",
      "ply\nformat ascii 1.0\ncomment seed\nelement vertex 2\nproperty float x\nproperty float y\n"
      "property float z\nproperty float intensity\nelement face 0\nproperty list uchar int vertex_indices\n"
      "end_header\n1 2 3 4\n5 6 7 8\n");
  {
    std::string bin =
        "ply\nformat binary_little_endian 1.0\nelement camera 1\nproperty float k\nelement vertex 3\n"
        "property float x\nproperty float y\nproperty float z\nproperty uchar label\nend_header\n";
    const float k = 1.f;
    bin.append(reinterpret_cast<const char*>(&k), 4);
    for (int v = 0; v < 3; ++v) {
      const float p[3] = {float(v), 1.f, 2.f};
      bin.append(reinterpret_cast<const char*>(p), 12);
      bin.push_back(char(v));
    }
    put(out / "ply", "seed_binary", bin);
  }
  {
    std::string bin;
    for (int v = 0; v < 4; ++v) {
      const float p[4] = {float(v), 1.f, 2.f, 0.5f};
      bin.append(reinterpret_cast<const char*>(p), 16);
    }
    put(out / "kitti_bin", "seed_0", bin);
  }

  // session.yaml, IMU and wheel CSV, TUM and KITTI poses.
  io::SessionMeta meta;
  meta.name = "seed";
  meta.has_imu = meta.has_wheel = true;
  meta.levels.push_back({0, 0.0});
  io::write_session_meta(tmp / "session.yaml", meta);
  put(out / "session_yaml", "seed_0", read(tmp / "session.yaml"));
  io::write_imu(tmp / "imu.csv", {{0.0, {0.1, 0.2, 0.3}, {0, 0, 9.81}}, {0.01, {0.1, 0.2, 0.3}, {0, 0, 9.8}}});
  put(out / "sensor_csv", "seed_imu", read(tmp / "imu.csv"));
  io::write_wheel(tmp / "wheel.csv", {{0.0, 1.0}, {0.02, 1.1}});
  put(out / "sensor_csv", "seed_wheel", read(tmp / "wheel.csv"));
  io::Trajectory traj;
  for (int k = 0; k < 3; ++k) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(k, 0.1 * k, 0);
    traj.push_back({0.1 * k, T});
  }
  io::write_tum(tmp / "gt.tum", traj);
  put(out / "poses", "seed_tum", read(tmp / "gt.tum"));
  std::vector<Eigen::Isometry3d> poses;
  for (const auto& p : traj) poses.push_back(p.T);
  io::write_kitti_poses(tmp / "00.txt", poses);
  put(out / "poses", "seed_kitti", read(tmp / "00.txt"));

  // JSON artifacts: the first byte picks the reader (fuzz_json.cpp).
  io::Keyframes kfs;
  for (int k = 0; k < 2; ++k) kfs.keyframes.push_back({k, 2 * k, 0.2 * k, Eigen::Isometry3d::Identity()});
  kfs.edges.push_back({0, 1, Eigen::Isometry3d::Identity(), Matrix6d::Identity() * 1e-4});
  const std::string kf = io::keyframes_to_json(kfs).dump();
  const std::string json_seeds[] = {
      kf,
      R"({"schema":"groundslam.floors","version":1,"floors":[{"id":0,"landmarks":[0,1],"keyframes":[0,1]}]})",
      R"({"schema":"groundslam.planes","version":1,"keyframes":[{"id":0,"rejected":false,"cp_lidar":[0,0,-1.7],"cov":[1e-4,0,0,0,1e-4,0,0,0,1e-4]}]})",
      R"({"schema":"groundslam.landmarks","version":1,"landmarks":[{"id":0,"anchor_keyframe":0,"floor":0,"cp_anchor":[0,0,-1.7],"keyframes":[0,1]}]})",
      R"({"schema":"groundslam.planes","version":1,"keyframes":[{"id":1,"rejected":false,"cp_lidar":[0,0,-1.7],"cov":[1e-4,0,0,0,1e-4,0,0,0,1e-4]}]})",
      R"({"schema":"groundslam.odometry_edges","version":1,"edges":[{"from":0,"to":1,"T_from_to":[1,0,0,0,0,0,1],"cov":[)" +
          std::string("1e-4,0,0,0,0,0,0,1e-4,0,0,0,0,0,0,1e-4,0,0,0,0,0,0,1e-4,0,0,0,0,0,0,1e-4,0,0,0,0,0,0,1e-4]}]}"),
      R"({"schema":"groundslam.keyframes_optimized","version":1,"graph":{"keyframes":[[0,0,0,0,0,0,1],[1,0,0,0,0,0,1]],"odometry":[],"loops":[],"landmarks":[{"id":0,"anchor":0,"floor":0,"cp_anchor":[0,0,-1.7],"observations":[{"keyframe":1,"cp_kf":[0,0,-1.7],"cov":[1e-4,0,0,0,1e-4,0,0,0,1e-4]}]}],"tilts":[]}})"};
  for (int k = 0; k < 7; ++k) put(out / "json", "seed_" + std::to_string(k), std::string(1, char(k)) + json_seeds[k]);

  // ROS 1 bags: a session of 2 tiny scans, uncompressed, lz4 and bz2.
  const fs::path s = tmp / "session";
  fs::create_directories(s / "lidar");
  for (int k = 0; k < 2; ++k) {
    char name[16];
    std::snprintf(name, sizeof name, "%06d.pcd", k);
    io::write_pcd(s / "lidar" / name, small_cloud(4, true));
  }
  io::write_stamps(s / "lidar" / "stamps.txt", {100.0, 100.1});
  io::SessionMeta bag_meta;
  bag_meta.lidar.point_time = true;
  io::write_session_meta(s / "session.yaml", bag_meta);
  const io::Session session = io::open_session(s);
  const std::vector<io::ImuSample> imu = {{100.0, {0, 0, 0.1}, {0, 0, 9.81}}, {100.05, {0, 0, 0.1}, {0, 0, 9.81}}};
  const std::vector<io::WheelSample> wheel = {{100.0, 1.0}, {100.05, 1.0}};
  for (const char* compression : {"none", "lz4", "bz2"}) {
    import::testing::BagWriteOptions o;
    o.compression = compression;
    import::testing::write_bag(session, imu, wheel, tmp / "seed.bag", o);
    put(out / "bag", std::string("seed_") + compression, read(tmp / "seed.bag"));
  }
  write_ros2_seeds(session, imu, wheel, tmp, out / "ros2");
  fs::remove_all(tmp);
  std::cout << "fuzz_seeds: corpus written to " << out << "\n";
  return 0;
}
