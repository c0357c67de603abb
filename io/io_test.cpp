// Tests of every on-disk format: fixtures are written by the tests into
// temporary folders; real-data tests read ../shared/data when it is there.
#include <gtest/gtest.h>
#include <yaml-cpp/yaml.h>

#include <charconv>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <random>

#include "io/json_artifact.hpp"
#include "io/lzf.hpp"
#include "io/pcd.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "tests/testing.hpp"

namespace fs = std::filesystem;
using gs::InputError;
using gs::PointCloud;
using gs::testing::TempDir;
namespace io = gs::io;

namespace {

void write_text(const fs::path& path, const std::string& text) {
  fs::create_directories(path.parent_path());
  std::ofstream out(path, std::ios::binary);
  out << text;
}

std::string read_text(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

// The message of the InputError `f` throws; a test failure when it throws
// nothing or something else.
template <class F>
std::string input_error(F&& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "expected InputError, got another exception: " << e.what();
    return "";
  }
  ADD_FAILURE() << "expected InputError, nothing was thrown";
  return "";
}

// Asserts that `statement` throws an InputError whose message names `file`
// and contains `fragment`.
#define EXPECT_INPUT_ERROR(statement, file, fragment)                               \
  do {                                                                              \
    const std::string message_ = input_error([&] { statement; });                   \
    EXPECT_NE(message_.find(fs::path(file).string()), std::string::npos) << message_; \
    EXPECT_NE(message_.find(fragment), std::string::npos) << message_;              \
  } while (0)

// A cloud with every column: time, intensity, ring and two extra fields.
PointCloud full_cloud(size_t n, unsigned seed = 1) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> pos(-50.f, 50.f), unit(0.f, 1.f);
  PointCloud c;
  std::vector<float> cxx, cxy;
  for (size_t k = 0; k < n; ++k) {
    c.xyz.emplace_back(pos(rng), pos(rng), pos(rng) * 0.1f);
    c.time_s.push_back(0.1f * float(k) / float(n));
    c.intensity.push_back(255.f * unit(rng));
    c.ring.push_back(uint16_t(k % 64));
    cxx.push_back(1e-4f * unit(rng));
    cxy.push_back(-1e-5f * unit(rng));
  }
  c.extra = {{"cxx", cxx}, {"cxy", cxy}};
  return c;
}

void expect_same_cloud(const PointCloud& a, const PointCloud& b) {
  ASSERT_EQ(a.size(), b.size());
  ASSERT_EQ(a.time_s.size(), b.time_s.size());
  ASSERT_EQ(a.intensity.size(), b.intensity.size());
  ASSERT_EQ(a.ring.size(), b.ring.size());
  ASSERT_EQ(a.extra.size(), b.extra.size());
  for (size_t k = 0; k < a.size(); ++k) {
    ASSERT_EQ(a.xyz[k], b.xyz[k]) << "point " << k;
    if (!a.time_s.empty()) {
      ASSERT_EQ(a.time_s[k], b.time_s[k]) << "point " << k;
    }
    if (!a.intensity.empty()) {
      ASSERT_EQ(a.intensity[k], b.intensity[k]) << "point " << k;
    }
    if (!a.ring.empty()) {
      ASSERT_EQ(a.ring[k], b.ring[k]) << "point " << k;
    }
  }
  for (size_t e = 0; e < a.extra.size(); ++e) {
    EXPECT_EQ(a.extra[e].first, b.extra[e].first);
    EXPECT_EQ(a.extra[e].second, b.extra[e].second);
  }
}

// A hand-made binary PCD: header text, then raw bytes.
template <class... T>
void append_raw(std::string& s, T... values) {
  (s.append(reinterpret_cast<const char*>(&values), sizeof(values)), ...);
}

std::string xyz_header(size_t points, const std::string& data, size_t width = 0) {
  return "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH " +
         std::to_string(width ? width : points) + "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " +
         std::to_string(points) + "\nDATA " + data + "\n";
}

Eigen::Isometry3d random_pose(std::mt19937& rng, double translation_m = 10.0) {
  std::normal_distribution<double> n(0.0, 1.0);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized().toRotationMatrix();
  T.translation() = translation_m * Eigen::Vector3d(n(rng), n(rng), n(rng));
  return T;
}

std::string row_3x4(const Eigen::Isometry3d& T) {
  std::string s;
  char buf[40];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) {
      std::snprintf(buf, sizeof buf, "%.12e", T.matrix()(r, c));
      s += (s.empty() ? "" : " ") + std::string(buf);
    }
  return s;
}

// A small cloud that every scan of the synthetic sessions uses.
PointCloud scan_cloud(size_t n, bool with_time) {
  PointCloud c;
  for (size_t k = 0; k < n; ++k) {
    c.xyz.emplace_back(float(k), 1.f, 0.5f);
    if (with_time) c.time_s.push_back(0.001f * float(k));
    c.intensity.push_back(float(k));
  }
  return c;
}

io::SessionMeta native_meta() {
  io::SessionMeta m;
  m.name = "unit-test garage";
  m.source = "io_test";
  m.lidar.beams = 16;
  m.lidar.columns = 1024;
  m.lidar.vertical_angles_deg = std::vector<double>(16, 0.0);
  for (int b = 0; b < 16; ++b) m.lidar.vertical_angles_deg[size_t(b)] = -15.0 + 2.0 * b;
  m.lidar.min_range_m = 0.5;
  m.lidar.max_range_m = 100.0;
  m.lidar.range_noise_m = 0.02;
  m.lidar.angle_noise_deg = 0.05;
  m.lidar.point_time = true;
  m.T_base_lidar.translation() = Eigen::Vector3d(1.2, 0.0, 1.8);
  m.T_base_lidar.linear() =
      Eigen::AngleAxisd(0.1, Eigen::Vector3d(0.3, 0.2, 1.0).normalized()).toRotationMatrix();
  m.T_base_imu.translation() = Eigen::Vector3d(0.1, -0.2, 0.3);
  m.has_imu = true;
  m.imu_rate_hz = 100.0;
  m.has_wheel = true;
  m.wheel_rate_hz = 50.0;
  m.has_ground_truth = true;
  m.levels = {{0, 0.0}, {1, 3.1}};
  return m;
}

// A native session of `n` scans with IMU, wheel, ground truth and levels.
fs::path make_native_session(const fs::path& dir, size_t n) {
  const io::SessionMeta meta = native_meta();
  io::write_session_meta(dir / "session.yaml", meta);
  std::vector<double> stamps;
  io::Trajectory gt;
  for (size_t i = 0; i < n; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "%06zu.pcd", i);
    io::write_pcd(dir / "lidar" / name, scan_cloud(20 + i, true));
    stamps.push_back(100.0 + 0.1 * double(i));
    io::StampedPose p;
    p.stamp = stamps.back();
    p.T.translation() = Eigen::Vector3d(double(i), 0.0, 0.0);
    gt.push_back(p);
  }
  io::write_stamps(dir / "lidar" / "stamps.txt", stamps);
  io::write_tum(dir / "ground_truth.tum", gt);
  std::vector<io::ImuSample> imu;
  for (int k = 0; k < 50; ++k)
    imu.push_back({100.0 + 0.01 * k, Eigen::Vector3d(0.0, 0.0, 0.01 * k), Eigen::Vector3d(0, 0, 9.81)});
  io::write_imu(dir / "imu.csv", imu);
  io::write_wheel(dir / "wheel.csv", {{100.0, 1.0}, {100.02, 1.1}});
  std::vector<int> levels(n, 0);
  if (n > 1) levels.back() = -1;
  io::write_scan_levels(dir / "truth" / "levels.csv", levels);
  return dir;
}

struct KittiFixture {
  fs::path sequence;  // ROOT/sequences/07
  fs::path poses;     // ROOT/poses/07.txt
  Eigen::Isometry3d Tr;
  std::vector<Eigen::Isometry3d> P;  // camera-0 poses
};

// A KITTI odometry layout with `n` scans of a few points each.
KittiFixture make_kitti(const fs::path& root, size_t n, unsigned seed = 7) {
  std::mt19937 rng(seed);
  KittiFixture k;
  k.sequence = root / "sequences" / "07";
  k.poses = root / "poses" / "07.txt";
  k.Tr = random_pose(rng, 0.5);
  fs::create_directories(k.sequence / "velodyne");
  std::string times, poses;
  for (size_t i = 0; i < n; ++i) {
    std::string bin;
    for (int p = 0; p < 10; ++p) append_raw(bin, float(p), float(i), 1.0f, 0.5f);
    char name[32];
    std::snprintf(name, sizeof name, "%06zu.bin", i);
    write_text(k.sequence / "velodyne" / name, bin);
    times += std::to_string(0.1 * double(i)) + "\n";
    k.P.push_back(i == 0 ? Eigen::Isometry3d::Identity() : random_pose(rng));
    poses += row_3x4(k.P.back()) + "\n";
  }
  write_text(k.sequence / "times.txt", times);
  write_text(k.sequence / "calib.txt",
             "P0: 7.07e+02 0 6.01e+02 0 0 7.07e+02 1.83e+02 0 0 0 1 0\nTr: " + row_3x4(k.Tr) + "\n");
  write_text(k.poses, poses);
  return k;
}

// YAML to JSON the way a YAML 1.2 loader types plain scalars; quoted ones
// stay strings.
nlohmann::json yaml_to_json(const YAML::Node& node) {
  switch (node.Type()) {
    case YAML::NodeType::Scalar: {
      const std::string s = node.Scalar();
      if (node.Tag() == "!") return s;
      if (s == "true") return true;
      if (s == "false") return false;
      if (s == "null" || s == "~") return nullptr;
      long long i = 0;
      auto ri = std::from_chars(s.data(), s.data() + s.size(), i);
      if (ri.ec == std::errc() && ri.ptr == s.data() + s.size()) return i;
      double d = 0;
      auto rd = std::from_chars(s.data(), s.data() + s.size(), d);
      if (rd.ec == std::errc() && rd.ptr == s.data() + s.size()) return d;
      return s;
    }
    case YAML::NodeType::Sequence: {
      nlohmann::json a = nlohmann::json::array();
      for (const auto& e : node) a.push_back(yaml_to_json(e));
      return a;
    }
    case YAML::NodeType::Map: {
      nlohmann::json o = nlohmann::json::object();
      for (const auto& kv : node) o[kv.first.as<std::string>()] = yaml_to_json(kv.second);
      return o;
    }
    default:
      return nullptr;
  }
}

}  // namespace

// ===========================================================================
// LZF

TEST(Lzf, RoundTripsRandomAndRepetitiveData) {
  std::mt19937 rng(3);
  for (size_t size : {0u, 1u, 2u, 3u, 31u, 32u, 33u, 1000u, 200000u}) {
    std::vector<uint8_t> random(size), repetitive(size);
    for (size_t k = 0; k < size; ++k) {
      random[k] = uint8_t(rng());
      // A ring column: uint16 beam indices 0..63 over and over.
      repetitive[k] = k % 2 ? 0 : uint8_t((k / 2) % 64);
    }
    for (const auto* data : {&random, &repetitive}) {
      const auto packed = io::detail::lzf_compress(data->data(), data->size());
      std::vector<uint8_t> back(size);
      ASSERT_TRUE(io::detail::lzf_decompress(packed.data(), packed.size(), back.data(), size))
          << "size " << size;
      EXPECT_EQ(back, *data) << "size " << size;
    }
    if (size >= 100000) {
      const auto packed = io::detail::lzf_compress(repetitive.data(), size);
      EXPECT_LT(packed.size(), size / 50) << "repetitive data should compress";
    }
  }
}

TEST(Lzf, RejectsCorruptStreams) {
  std::vector<uint8_t> out(16);
  const uint8_t back_before_start[] = {0x20, 0x05};  // reference 6 bytes behind position 0
  EXPECT_FALSE(io::detail::lzf_decompress(back_before_start, 2, out.data(), out.size()));
  const uint8_t literal_past_end[] = {0x05, 'a', 'b'};  // says 6 literals, holds 2
  EXPECT_FALSE(io::detail::lzf_decompress(literal_past_end, 3, out.data(), out.size()));
  const uint8_t short_result[] = {0x01, 'a', 'b'};  // 2 bytes, 16 expected
  EXPECT_FALSE(io::detail::lzf_decompress(short_result, 3, out.data(), out.size()));
}

// ===========================================================================
// PCD

class PcdEncodings : public ::testing::TestWithParam<io::PcdEncoding> {};

TEST_P(PcdEncodings, RoundTripsEveryColumn) {
  TempDir dir;
  const PointCloud cloud = full_cloud(5000);
  const fs::path file = dir / "cloud.pcd";
  io::write_pcd(file, cloud, GetParam());
  io::CloudReadStats stats;
  const PointCloud back = io::read_pcd(file, &stats);
  expect_same_cloud(cloud, back);
  EXPECT_EQ(stats.points_in_file, 5000u);
  EXPECT_EQ(stats.nonfinite_dropped, 0u);
  // Atomic write: nothing but the file itself is left in the folder.
  EXPECT_EQ(std::distance(fs::directory_iterator(dir.path()), fs::directory_iterator()), 1);
}

TEST_P(PcdEncodings, RoundTripsXyzOnlyAndEmptyClouds) {
  TempDir dir;
  PointCloud cloud;
  cloud.xyz = {{1.f, 2.f, 3.f}, {-4.f, 5.5f, 1e-7f}};
  io::write_pcd(dir / "a.pcd", cloud, GetParam());
  expect_same_cloud(cloud, io::read_pcd(dir / "a.pcd"));
  io::write_pcd(dir / "empty.pcd", PointCloud(), GetParam());
  EXPECT_TRUE(io::read_pcd(dir / "empty.pcd").empty());
}

TEST_P(PcdEncodings, DropsAndCountsNonFinitePoints) {
  TempDir dir;
  PointCloud cloud = full_cloud(100);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  cloud.xyz[3].x() = nan;
  cloud.xyz[50].z() = inf;
  cloud.xyz[99].y() = -inf;
  io::write_pcd(dir / "nan.pcd", cloud, GetParam());
  io::CloudReadStats stats;
  const PointCloud back = io::read_pcd(dir / "nan.pcd", &stats);
  EXPECT_EQ(stats.points_in_file, 100u);
  EXPECT_EQ(stats.nonfinite_dropped, 3u);
  ASSERT_EQ(back.size(), 97u);
  // Every column dropped the same points: point 4 of the file is now point 3.
  EXPECT_EQ(back.xyz[3], cloud.xyz[4]);
  EXPECT_EQ(back.time_s[3], cloud.time_s[4]);
  EXPECT_EQ(back.intensity[49], cloud.intensity[51]);
  EXPECT_EQ(back.ring[49], cloud.ring[51]);
  for (const auto& e : back.extra) {
    ASSERT_EQ(e.second.size(), 97u);
    EXPECT_EQ(e.second[3], cloud.extra[e.first == "cxx" ? 0 : 1].second[4]);
  }
  for (const auto& p : back.xyz) EXPECT_TRUE(p.allFinite());
}

INSTANTIATE_TEST_SUITE_P(Io, PcdEncodings,
                         ::testing::Values(io::PcdEncoding::ascii, io::PcdEncoding::binary,
                                           io::PcdEncoding::binary_compressed),
                         [](const auto& info) {
                           return info.param == io::PcdEncoding::ascii    ? std::string("ascii")
                                  : info.param == io::PcdEncoding::binary ? std::string("binary")
                                                                          : std::string("compressed");
                         });

TEST(Pcd, ReadsOusterNanosecondTimeAndOtherTypes) {
  TempDir dir;
  // Ouster-like: uint32 t [ns], uint16 reflectivity, uint8 ring, a COUNT 3
  // field that is skipped, a padding field.
  std::string s =
      "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z _ t reflectivity ring normal intensity\n"
      "SIZE 8 4 4 4 4 2 1 4 4\nTYPE F F F U U U U F F\nCOUNT 1 1 1 1 1 1 1 3 1\n"
      "WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA binary\n";
  for (int k = 0; k < 2; ++k)
    append_raw(s, double(1.5 + k), float(2.f), float(-3.f), uint32_t(0), uint32_t(50000000u * k),
               uint16_t(700 + k), uint8_t(5 + k), 0.f, 0.f, 1.f, float(10.f * k));
  write_text(dir / "ouster.pcd", s);
  const PointCloud c = io::read_pcd(dir / "ouster.pcd");
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c.xyz[1], Eigen::Vector3f(2.5f, 2.f, -3.f));
  ASSERT_EQ(c.time_s.size(), 2u);
  EXPECT_FLOAT_EQ(c.time_s[1], 0.05f);  // 50 ms in ns
  EXPECT_EQ(c.ring, (std::vector<uint16_t>{5, 6}));
  EXPECT_EQ(c.intensity, (std::vector<float>{0.f, 10.f}));
  ASSERT_EQ(c.extra.size(), 1u);  // reflectivity; _ and normal are skipped
  EXPECT_EQ(c.extra[0].first, "reflectivity");
  EXPECT_EQ(c.extra[0].second, (std::vector<float>{700.f, 701.f}));
}

TEST(Pcd, ReadsFloatTimeAndReflectanceInAscii) {
  TempDir dir;
  write_text(dir / "a.pcd",
             "VERSION .7\nFIELDS x y z time reflectance\nSIZE 4 4 4 4 4\nTYPE F F F F F\n"
             "WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3 0.01 7\r\n4 5 6 0.02 8\n");
  const PointCloud c = io::read_pcd(dir / "a.pcd");
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c.xyz[1], Eigen::Vector3f(4, 5, 6));
  EXPECT_EQ(c.time_s, (std::vector<float>{0.01f, 0.02f}));
  EXPECT_EQ(c.intensity, (std::vector<float>{7.f, 8.f}));
}

TEST(Pcd, HeaderPointsDisagreeingWithWidthTimesHeightIsAnError) {
  TempDir dir;
  std::string s = xyz_header(3, "binary", 2);
  for (int k = 0; k < 3; ++k) append_raw(s, 1.f, 2.f, 3.f);
  write_text(dir / "lies.pcd", s);
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "lies.pcd"), dir / "lies.pcd", "lies about its point count");
}

TEST(Pcd, DataBeyondTheDeclaredPointsIsIgnored) {
  // PCL's writer pads its binary data; the declared points are what is read.
  TempDir dir;
  std::string s = xyz_header(2, "binary");
  for (int k = 0; k < 5; ++k) append_raw(s, 1.f, 2.f, float(k));
  write_text(dir / "pad.pcd", s);
  const PointCloud c = io::read_pcd(dir / "pad.pcd");
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c.xyz[1].z(), 1.f);
}

TEST(Pcd, ToleratesALineBreakAfterBinaryData) {
  TempDir dir;
  std::string s = xyz_header(2, "binary");
  append_raw(s, 1.f, 2.f, 3.f, 4.f, 5.f, 6.f);
  write_text(dir / "nl.pcd", s + "\n");
  EXPECT_EQ(io::read_pcd(dir / "nl.pcd").size(), 2u);
}

TEST(Pcd, CompressedBlockOfAnotherSizeThanTheHeaderSaysIsAnError) {
  TempDir dir;
  PointCloud cloud;
  cloud.xyz.assign(10, Eigen::Vector3f(1, 2, 3));
  io::write_pcd(dir / "c.pcd", cloud, io::PcdEncoding::binary_compressed);
  std::string s = read_text(dir / "c.pcd");
  const size_t at = s.find("POINTS 10");
  s.replace(at, 9, "POINTS 12");
  s.replace(s.find("WIDTH 10"), 8, "WIDTH 12");
  write_text(dir / "c.pcd", s);
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "c.pcd"), dir / "c.pcd", "lies about its point count");
}

TEST(Pcd, TruncatedBinaryDataIsAnError) {
  TempDir dir;
  io::write_pcd(dir / "t.pcd", full_cloud(100), io::PcdEncoding::binary);
  std::string s = read_text(dir / "t.pcd");
  s.resize(s.size() - 10);
  write_text(dir / "t.pcd", s);
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "t.pcd"), dir / "t.pcd", "truncated");
}

TEST(Pcd, TruncatedCompressedDataIsAnError) {
  TempDir dir;
  io::write_pcd(dir / "t.pcd", full_cloud(100), io::PcdEncoding::binary_compressed);
  std::string s = read_text(dir / "t.pcd");
  s.resize(s.size() - 10);
  write_text(dir / "t.pcd", s);
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "t.pcd"), dir / "t.pcd", "truncated");
}

TEST(Pcd, TruncatedAsciiDataIsAnError) {
  TempDir dir;
  write_text(dir / "t.pcd", xyz_header(3, "ascii") + "1 2 3\n4 5 6\n");
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "t.pcd"), dir / "t.pcd", "POINTS 3 but the data has 2");
  write_text(dir / "short.pcd", xyz_header(2, "ascii") + "1 2 3\n4 5\n");
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "short.pcd"), dir / "short.pcd", "line 12: 2 values");
}

TEST(Pcd, MissingXyzIsAnError) {
  TempDir dir;
  write_text(dir / "noz.pcd",
             "VERSION 0.7\nFIELDS x y intensity\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\n"
             "HEIGHT 1\nPOINTS 1\nDATA ascii\n1 2 3\n");
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "noz.pcd"), dir / "noz.pcd", "missing field(s) z");
}

TEST(Pcd, UnknownDataEncodingIsAnError) {
  TempDir dir;
  write_text(dir / "enc.pcd", xyz_header(1, "binary_zstd") + "xxxxxxxxxxxx");
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "enc.pcd"), dir / "enc.pcd", "unknown DATA encoding 'binary_zstd'");
}

TEST(Pcd, GarbageHeaderIsAnError) {
  TempDir dir;
  std::mt19937 rng(5);
  std::string garbage(4000, '\0');
  for (char& c : garbage) c = char(rng());
  write_text(dir / "garbage.pcd", garbage);
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "garbage.pcd"), dir / "garbage.pcd", "");
  write_text(dir / "text.pcd", "hello world\nthis is not a point cloud\n");
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "text.pcd"), dir / "text.pcd", "not a PCD header line");
  write_text(dir / "nodata.pcd", "VERSION 0.7\nFIELDS x y z\n");
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "nodata.pcd"), dir / "nodata.pcd", "no DATA line");
  write_text(dir / "type.pcd",
             "FIELDS x y z\nSIZE 4 4 2\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n");
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "type.pcd"), dir / "type.pcd", "field 'z' has TYPE F with SIZE 2");
}

TEST(Pcd, CorruptLzfIsAnError) {
  TempDir dir;
  io::write_pcd(dir / "z.pcd", full_cloud(500), io::PcdEncoding::binary_compressed);
  std::string s = read_text(dir / "z.pcd");
  const size_t data = s.find("DATA binary_compressed\n") + 23 + 8;
  // A back-reference far before the start of the output.
  s[data] = char(0xff);
  s[data + 1] = char(0x00);
  s[data + 2] = char(0xff);
  write_text(dir / "z.pcd", s);
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "z.pcd"), dir / "z.pcd", "corrupt LZF");
}

TEST(Pcd, MissingFileAndFolderAreErrorsNamingThePath) {
  TempDir dir;
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "absent.pcd"), dir / "absent.pcd", "does not exist");
  fs::create_directories(dir / "folder.pcd");
  EXPECT_INPUT_ERROR(io::read_pcd(dir / "folder.pcd"), dir / "folder.pcd", "is a folder");
}

// ===========================================================================
// PLY and KITTI .bin

TEST(Ply, ReadsBinaryAndAscii) {
  TempDir dir;
  std::string bin =
      "ply\nformat binary_little_endian 1.0\ncomment test\nelement vertex 3\nproperty float x\n"
      "property float y\nproperty float z\nproperty float scalar_intensity\nproperty uchar label\n"
      "element face 0\nproperty list uchar int vertex_indices\nend_header\n";
  for (int k = 0; k < 3; ++k) append_raw(bin, float(k), 2.f * k, -1.f, 0.5f * k, uint8_t(k));
  write_text(dir / "b.ply", bin);
  const PointCloud b = io::read_ply(dir / "b.ply");
  ASSERT_EQ(b.size(), 3u);
  EXPECT_EQ(b.xyz[2], Eigen::Vector3f(2.f, 4.f, -1.f));
  EXPECT_EQ(b.intensity, (std::vector<float>{0.f, 0.5f, 1.f}));

  write_text(dir / "a.ply",
             "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
             "property float z\nproperty float intensity\nend_header\n1 2 3 4\n5 6 7 8\n");
  const PointCloud a = io::read_ply(dir / "a.ply");
  ASSERT_EQ(a.size(), 2u);
  EXPECT_EQ(a.xyz[1], Eigen::Vector3f(5, 6, 7));
  EXPECT_EQ(a.intensity, (std::vector<float>{4.f, 8.f}));
}

TEST(Ply, TruncatedAndBigEndianAreErrors) {
  TempDir dir;
  std::string bin =
      "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
      "property float y\nproperty float z\nend_header\n";
  append_raw(bin, 1.f, 2.f, 3.f);
  write_text(dir / "t.ply", bin);
  EXPECT_INPUT_ERROR(io::read_ply(dir / "t.ply"), dir / "t.ply", "truncated");
  write_text(dir / "be.ply", "ply\nformat binary_big_endian 1.0\nelement vertex 0\nend_header\n");
  EXPECT_INPUT_ERROR(io::read_ply(dir / "be.ply"), dir / "be.ply", "binary_big_endian");
}

TEST(Ply, ReadsTheRealKittiPair) {
  GS_REQUIRE_SHARED_DATA();
  io::CloudReadStats stats;
  const PointCloud c = io::read_ply(gs::testing::shared_data() / "kitti-pair" / "source.ply", &stats);
  EXPECT_EQ(stats.points_in_file, 69792u);
  EXPECT_EQ(c.size() + stats.nonfinite_dropped, 69792u);
  EXPECT_EQ(c.size(), 69792u);
  EXPECT_EQ(c.intensity.size(), c.size());
  // A car-mounted HDL-64E: points within ~120 m, mostly around the sensor.
  double max_range = 0;
  for (const auto& p : c.xyz) max_range = std::max(max_range, double(p.norm()));
  EXPECT_GT(max_range, 10.0);
  EXPECT_LT(max_range, 200.0);
}

TEST(KittiBin, ReadsPoints) {
  TempDir dir;
  std::string bin;
  append_raw(bin, 1.f, 2.f, 3.f, 0.25f, std::numeric_limits<float>::quiet_NaN(), 0.f, 0.f, 0.f,
             4.f, 5.f, 6.f, 0.75f);
  write_text(dir / "000000.bin", bin);
  io::CloudReadStats stats;
  const PointCloud c = io::read_kitti_bin(dir / "000000.bin", &stats);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(stats.points_in_file, 3u);
  EXPECT_EQ(stats.nonfinite_dropped, 1u);
  EXPECT_EQ(c.xyz[1], Eigen::Vector3f(4, 5, 6));
  EXPECT_EQ(c.intensity, (std::vector<float>{0.25f, 0.75f}));
}

TEST(KittiBin, SizeNotAMultipleOf16IsAnError) {
  TempDir dir;
  write_text(dir / "000000.bin", std::string(16 * 3 + 5, '\0'));
  EXPECT_INPUT_ERROR(io::read_kitti_bin(dir / "000000.bin"), dir / "000000.bin", "53 bytes");
}

// ===========================================================================
// Trajectories

TEST(Tum, RoundTrips) {
  TempDir dir;
  std::mt19937 rng(11);
  io::Trajectory t;
  for (int i = 0; i < 50; ++i) t.push_back({1.7e9 + 0.1 * i + 1e-9 * i, random_pose(rng, 300.0)});
  io::write_tum(dir / "t.tum", t);
  const io::Trajectory back = io::read_tum(dir / "t.tum");
  ASSERT_EQ(back.size(), t.size());
  for (size_t i = 0; i < t.size(); ++i) {
    EXPECT_NEAR(back[i].stamp, t[i].stamp, 1e-6);
    EXPECT_LT((back[i].T.translation() - t[i].T.translation()).norm(), 1e-5);
    const Eigen::Matrix3d dR = back[i].T.rotation().transpose() * t[i].T.rotation();
    EXPECT_LT(Eigen::AngleAxisd(dR).angle(), 1e-8);
  }
}

TEST(Tum, SkipsCommentsAndNormalizesQuaternions) {
  TempDir dir;
  write_text(dir / "t.tum", "# t tx ty tz qx qy qz qw\n\n1.0 1 2 3 0 0 0 1.001\n2.0 0 0 0 0 0 0.7071 0.7071\n");
  const io::Trajectory t = io::read_tum(dir / "t.tum");
  ASSERT_EQ(t.size(), 2u);
  EXPECT_TRUE(t[0].T.rotation().isApprox(Eigen::Matrix3d::Identity()));
  EXPECT_NEAR(Eigen::AngleAxisd(t[1].T.rotation()).angle(), M_PI / 2, 1e-4);
}

TEST(Tum, MalformedLinesAreErrorsNamingTheLine) {
  TempDir dir;
  write_text(dir / "few.tum", "1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n");
  EXPECT_INPUT_ERROR(io::read_tum(dir / "few.tum"), dir / "few.tum", "line 2: expected 8 numbers");
  write_text(dir / "nan.tum", "1 0 0 0 0 0 0 1\n2 nan 0 0 0 0 0 1\n");
  EXPECT_INPUT_ERROR(io::read_tum(dir / "nan.tum"), dir / "nan.tum", "line 2: 'nan' is not a finite number");
  write_text(dir / "order.tum", "1 0 0 0 0 0 0 1\n\n1 0 0 0 0 0 0 1\n");
  EXPECT_INPUT_ERROR(io::read_tum(dir / "order.tum"), dir / "order.tum", "line 3: stamp");
  write_text(dir / "q.tum", "1 0 0 0 0 0 0 2\n");
  EXPECT_INPUT_ERROR(io::read_tum(dir / "q.tum"), dir / "q.tum", "line 1: quaternion");
}

TEST(KittiPoses, RoundTrips) {
  TempDir dir;
  std::mt19937 rng(12);
  std::vector<Eigen::Isometry3d> poses;
  for (int i = 0; i < 30; ++i) poses.push_back(random_pose(rng, 500.0));
  io::write_kitti_poses(dir / "p.txt", poses);
  const auto back = io::read_kitti_poses(dir / "p.txt");
  ASSERT_EQ(back.size(), poses.size());
  for (size_t i = 0; i < poses.size(); ++i)
    EXPECT_LT((back[i].matrix() - poses[i].matrix()).cwiseAbs().maxCoeff(), 1e-9) << i;
}

TEST(KittiPoses, MalformedLinesAreErrorsNamingTheLine) {
  TempDir dir;
  write_text(dir / "p.txt", "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n");
  EXPECT_INPUT_ERROR(io::read_kitti_poses(dir / "p.txt"), dir / "p.txt", "line 2: expected 12 numbers");
  write_text(dir / "r.txt", "2 0 0 0 0 1 0 0 0 0 1 0\n");
  EXPECT_INPUT_ERROR(io::read_kitti_poses(dir / "r.txt"), dir / "r.txt", "line 1: the 3x3 part is not a rotation");
}

// ===========================================================================
// Native sessions

TEST(NativeSession, OpensAndReadsEverything) {
  TempDir dir;
  make_native_session(dir.path(), 4);
  const io::Session s = io::open_session(dir.path());
  EXPECT_EQ(s.kind, io::SessionKind::native);
  ASSERT_EQ(s.size(), 4u);
  ASSERT_EQ(s.scan_files.size(), 4u);
  EXPECT_DOUBLE_EQ(s.stamps[3], 100.3);
  EXPECT_EQ(s.meta.name, "unit-test garage");
  EXPECT_TRUE(s.meta.lidar.point_time);
  EXPECT_FALSE(s.imu_csv.empty());
  EXPECT_FALSE(s.wheel_csv.empty());

  io::CloudReadStats stats;
  const PointCloud scan = io::read_scan(s, 2, &stats);
  EXPECT_EQ(scan.size(), 22u);
  EXPECT_TRUE(scan.has_time());
  EXPECT_EQ(stats.points_in_file, 22u);

  const auto imu = io::read_imu(s.imu_csv);
  ASSERT_EQ(imu.size(), 50u);
  EXPECT_DOUBLE_EQ(imu[10].t, 100.1);
  EXPECT_DOUBLE_EQ(imu[10].accel.z(), 9.81);
  const auto wheel = io::read_wheel(s.wheel_csv);
  ASSERT_EQ(wheel.size(), 2u);
  EXPECT_DOUBLE_EQ(wheel[1].v, 1.1);

  const io::Trajectory gt = io::read_ground_truth(s);
  ASSERT_EQ(gt.size(), 4u);
  EXPECT_DOUBLE_EQ(gt[3].T.translation().x(), 3.0);
  EXPECT_EQ(io::read_scan_levels(s), (std::vector<int>{0, 0, 0, -1}));
}

TEST(NativeSession, EmptyScanIsAnError) {
  TempDir dir;
  make_native_session(dir.path(), 3);
  io::write_pcd(dir / "lidar/000001.pcd", PointCloud());
  const io::Session s = io::open_session(dir.path());
  EXPECT_INPUT_ERROR(io::read_scan(s, 1), dir / "lidar/000001.pcd", "scan is empty");
}

TEST(NativeSession, ScanOfOnlyNonFinitePointsIsAnError) {
  TempDir dir;
  make_native_session(dir.path(), 3);
  PointCloud nan_cloud = scan_cloud(5, true);
  for (auto& p : nan_cloud.xyz) p.x() = std::numeric_limits<float>::quiet_NaN();
  io::write_pcd(dir / "lidar/000002.pcd", nan_cloud);
  const io::Session s = io::open_session(dir.path());
  EXPECT_INPUT_ERROR(io::read_scan(s, 2), dir / "lidar/000002.pcd", "all 5 points have a NaN");
}

TEST(NativeSession, ScanWithoutPointTimeIsAnErrorWhenTheMetaPromisesIt) {
  TempDir dir;
  make_native_session(dir.path(), 2);
  io::write_pcd(dir / "lidar/000000.pcd", scan_cloud(5, false));
  const io::Session s = io::open_session(dir.path());
  EXPECT_INPUT_ERROR(io::read_scan(s, 0), dir / "lidar/000000.pcd", "no per-point time");
}

TEST(NativeSession, FewerStampsThanScansIsAnError) {
  TempDir dir;
  make_native_session(dir.path(), 3);
  io::write_stamps(dir / "lidar/stamps.txt", {1.0, 2.0});
  EXPECT_INPUT_ERROR(io::open_session(dir.path()), dir / "lidar/stamps.txt", "has 2 stamps for 3 scans");
}

TEST(NativeSession, NonMonotonicStampsAreAnErrorNamingTheLine) {
  TempDir dir;
  make_native_session(dir.path(), 3);
  write_text(dir / "lidar/stamps.txt", "1.0\n2.0\n1.5\n");
  EXPECT_INPUT_ERROR(io::open_session(dir.path()), dir / "lidar/stamps.txt", "line 3: stamp 1.5");
}

TEST(NativeSession, NonFiniteStampIsAnErrorNamingTheLine) {
  TempDir dir;
  make_native_session(dir.path(), 3);
  write_text(dir / "lidar/stamps.txt", "1.0\ninf\n3.0\n");
  EXPECT_INPUT_ERROR(io::open_session(dir.path()), dir / "lidar/stamps.txt", "line 2: stamp is not finite");
}

TEST(NativeSession, ScanMissingFromTheNumberingIsAnError) {
  TempDir dir;
  make_native_session(dir.path(), 4);
  fs::remove(dir / "lidar/000002.pcd");
  EXPECT_INPUT_ERROR(io::open_session(dir.path()), dir / "lidar/000002.pcd", "missing");
}

TEST(NativeSession, NoScansIsAnError) {
  TempDir dir;
  make_native_session(dir.path(), 2);
  fs::remove(dir / "lidar/000000.pcd");
  fs::remove(dir / "lidar/000001.pcd");
  EXPECT_INPUT_ERROR(io::open_session(dir.path()), dir / "lidar", "holds no scans");
}

TEST(NativeSession, UnreadableSessionYamlIsAnError) {
  // Tests run as root, so chmod 000 does not make a file unreadable: a
  // folder in its place does.
  TempDir dir;
  make_native_session(dir.path(), 2);
  fs::remove(dir / "session.yaml");
  fs::create_directories(dir / "session.yaml");
  EXPECT_INPUT_ERROR(io::open_session(dir.path()), dir / "session.yaml", "is a folder");
}

TEST(NativeSession, UnreadableScanIsAnError) {
  TempDir dir;
  make_native_session(dir.path(), 2);
  fs::remove(dir / "lidar/000001.pcd");
  fs::create_directories(dir / "lidar/000001.pcd");
  EXPECT_INPUT_ERROR(io::open_session(dir.path()), dir / "lidar/000001.pcd", "not a regular file");
}

TEST(NativeSession, MissingStampsFileIsAnError) {
  TempDir dir;
  make_native_session(dir.path(), 2);
  fs::remove(dir / "lidar/stamps.txt");
  EXPECT_INPUT_ERROR(io::open_session(dir.path()), dir / "lidar/stamps.txt", "missing");
}

TEST(NativeSession, SensorFileAndPresenceFlagMustAgree) {
  TempDir dir;
  make_native_session(dir.path(), 2);
  fs::remove(dir / "imu.csv");
  EXPECT_INPUT_ERROR(io::open_session(dir.path()), dir / "imu.csv", "imu.present is true");
}

TEST(NativeSession, GroundTruthWithAnotherCountIsAnError) {
  TempDir dir;
  make_native_session(dir.path(), 3);
  write_text(dir / "ground_truth.tum", "100.0 0 0 0 0 0 0 1\n");
  const io::Session s = io::open_session(dir.path());
  EXPECT_INPUT_ERROR(io::read_ground_truth(s), dir / "ground_truth.tum", "has 1 poses for 3 scans");
}

TEST(NativeSession, NotASessionFolderIsAnError) {
  TempDir dir;
  EXPECT_INPUT_ERROR(io::open_session(dir / "absent"), dir / "absent", "does not exist");
  EXPECT_INPUT_ERROR(io::open_session(dir.path()), dir.path(), "neither a native session");
}

TEST(SensorCsv, ErrorsNameFileAndLine) {
  TempDir dir;
  write_text(dir / "imu.csv", "t,wx,wy,wz,ax,ay,az\n0.0,0,0,0,0,0,9.8\n0.01,0,0,x,0,0,9.8\n");
  EXPECT_INPUT_ERROR(io::read_imu(dir / "imu.csv"), dir / "imu.csv", "line 3: wz: 'x'");
  write_text(dir / "order.csv", "t,wx,wy,wz,ax,ay,az\n0.0,0,0,0,0,0,9.8\n0.0,0,0,0,0,0,9.8\n");
  EXPECT_INPUT_ERROR(io::read_imu(dir / "order.csv"), dir / "order.csv", "line 3: t 0.000000000 does not increase");
  write_text(dir / "head.csv", "time,v\n0.0,1\n");
  EXPECT_INPUT_ERROR(io::read_wheel(dir / "head.csv"), dir / "head.csv", "line 1: expected the header 't,v'");
  write_text(dir / "cols.csv", "t,v\n0.0,1,2\n");
  EXPECT_INPUT_ERROR(io::read_wheel(dir / "cols.csv"), dir / "cols.csv", "line 2: 3 fields, expected 2");
}

// ===========================================================================
// KITTI sequences

TEST(KittiSession, OpensWithKittiDefaults) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 5);
  const io::Session s = io::open_session(k.sequence);
  EXPECT_EQ(s.kind, io::SessionKind::kitti);
  ASSERT_EQ(s.size(), 5u);
  EXPECT_EQ(s.meta.lidar.beams, 64);
  EXPECT_TRUE(s.meta.lidar.deskewed);
  EXPECT_FALSE(s.meta.lidar.point_time);
  EXPECT_TRUE(s.meta.T_base_lidar.isApprox(Eigen::Isometry3d::Identity()));
  EXPECT_TRUE(s.meta.has_ground_truth);
  EXPECT_EQ(s.meta.name, "07");
  EXPECT_TRUE(s.kitti_Tr.isApprox(k.Tr, 1e-9));
  EXPECT_EQ(io::read_scan(s, 4).size(), 10u);
  // A trailing slash names the same folder (and the same ground truth).
  EXPECT_EQ(io::open_session(k.sequence.string() + "/").ground_truth, s.ground_truth);
}

TEST(KittiSession, GroundTruthIsConvertedToTheLidarFrame) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 6);
  const io::Session s = io::open_session(k.sequence);
  const io::Trajectory gt = io::read_ground_truth(s);
  ASSERT_EQ(gt.size(), 6u);
  EXPECT_TRUE(gt[0].T.isApprox(Eigen::Isometry3d::Identity(), 1e-9));
  for (size_t i = 0; i < gt.size(); ++i) {
    EXPECT_DOUBLE_EQ(gt[i].stamp, s.stamps[i]);
    const Eigen::Isometry3d expected = k.Tr.inverse() * k.P[i] * k.Tr;
    EXPECT_LT((gt[i].T.matrix() - expected.matrix()).cwiseAbs().maxCoeff(), 1e-9) << i;
    // The meaning: a LiDAR point of scan i lands where camera 0 sees it.
    const Eigen::Vector3d p_lidar(3.0, -1.0, 0.5);
    const Eigen::Vector3d via_lidar = k.Tr * (gt[i].T * p_lidar);
    const Eigen::Vector3d via_camera = k.P[i] * (k.Tr * p_lidar);
    EXPECT_LT((via_lidar - via_camera).norm(), 1e-9) << i;
  }
}

TEST(KittiSession, GroundTruthWithAnotherCountIsAnError) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 3);
  write_text(k.poses, row_3x4(Eigen::Isometry3d::Identity()) + "\n");
  const io::Session s = io::open_session(k.sequence);
  EXPECT_INPUT_ERROR(io::read_ground_truth(s), k.poses, "has 1 poses for 3 scans");
}

TEST(KittiSession, NoGroundTruthWhenPosesAreAbsent) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 3);
  fs::remove(k.poses);
  const io::Session s = io::open_session(k.sequence);
  EXPECT_FALSE(s.meta.has_ground_truth);
  EXPECT_TRUE(io::read_ground_truth(s).empty());
}

TEST(KittiSession, TimesWithFewerLinesThanScansIsAnError) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 4);
  write_text(k.sequence / "times.txt", "0.0\n0.1\n0.2\n");
  EXPECT_INPUT_ERROR(io::open_session(k.sequence), k.sequence / "times.txt", "has 3 stamps for 4 scans");
}

TEST(KittiSession, TimesWithMoreLinesThanScansIsAnError) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 2);
  write_text(k.sequence / "times.txt", "0.0\n0.1\n0.2\n");
  EXPECT_INPUT_ERROR(io::open_session(k.sequence), k.sequence / "times.txt", "has 3 stamps for 2 scans");
}

TEST(KittiSession, NonMonotonicTimesAreAnErrorNamingTheLine) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 3);
  write_text(k.sequence / "times.txt", "0.0\n0.1\n0.1\n");
  EXPECT_INPUT_ERROR(io::open_session(k.sequence), k.sequence / "times.txt", "line 3: stamp");
}

TEST(KittiSession, MissingCalibIsAnError) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 2);
  fs::remove(k.sequence / "calib.txt");
  EXPECT_INPUT_ERROR(io::open_session(k.sequence), k.sequence / "calib.txt", "missing");
}

TEST(KittiSession, CalibWithoutTrIsAnError) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 2);
  write_text(k.sequence / "calib.txt", "P0: 1 0 0 0 0 1 0 0 0 0 1 0\n");
  EXPECT_INPUT_ERROR(io::open_session(k.sequence), k.sequence / "calib.txt", "has no 'Tr:' line");
}

TEST(KittiSession, UnreadableCalibIsAnError) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 2);
  fs::remove(k.sequence / "calib.txt");
  fs::create_directories(k.sequence / "calib.txt");
  EXPECT_INPUT_ERROR(io::open_session(k.sequence), k.sequence / "calib.txt", "is a folder");
}

TEST(KittiSession, ScanMissingFromTheNumberingIsAnError) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 4);
  fs::remove(k.sequence / "velodyne/000001.bin");
  EXPECT_INPUT_ERROR(io::open_session(k.sequence), k.sequence / "velodyne/000001.bin", "missing");
}

TEST(KittiSession, NoScansIsAnError) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 1);
  fs::remove(k.sequence / "velodyne/000000.bin");
  EXPECT_INPUT_ERROR(io::open_session(k.sequence), k.sequence / "velodyne", "holds no scans");
}

TEST(KittiSession, EmptyScanIsAnError) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 2);
  write_text(k.sequence / "velodyne/000001.bin", "");
  const io::Session s = io::open_session(k.sequence);
  EXPECT_INPUT_ERROR(io::read_scan(s, 1), k.sequence / "velodyne/000001.bin", "scan is empty");
}

TEST(KittiSession, SessionYamlBesideTimesOverridesTheDefaults) {
  TempDir dir;
  const KittiFixture k = make_kitti(dir.path(), 2);
  write_text(k.sequence / "session.yaml",
             "format: groundslam.session\nversion: 1\nlidar: {deskewed: false, spin: cw, "
             "start_azimuth_deg: 180}\nextrinsics:\n  T_base_lidar: {translation_m: [1, 0, 1.7], "
             "quaternion_xyzw: [0, 0, 0, 1]}\n");
  const io::Session s = io::open_session(k.sequence);
  EXPECT_FALSE(s.meta.lidar.deskewed);
  EXPECT_EQ(s.meta.lidar.spin, "cw");
  EXPECT_DOUBLE_EQ(s.meta.lidar.start_azimuth_deg, 180.0);
  EXPECT_EQ(s.meta.lidar.beams, 64);  // still KITTI's
  EXPECT_DOUBLE_EQ(s.meta.T_base_lidar.translation().z(), 1.7);
  EXPECT_TRUE(s.meta.has_ground_truth);

  write_text(k.sequence / "session.yaml",
             "format: groundslam.session\nversion: 1\nlidar: {point_time: true}\n");
  EXPECT_INPUT_ERROR(io::open_session(k.sequence), k.sequence / "session.yaml", "point_time");
}

TEST(KittiSession, RealSequence05Head) {
  GS_REQUIRE_SHARED_DATA();
  const fs::path seq = gs::testing::shared_data() / "kitti-05-head" / "sequences" / "05";
  const io::Session s = io::open_session(seq);
  EXPECT_EQ(s.kind, io::SessionKind::kitti);
  ASSERT_EQ(s.size(), 10u);
  const io::Trajectory gt = io::read_ground_truth(s);
  ASSERT_EQ(gt.size(), 10u);
  EXPECT_TRUE(gt[0].T.isApprox(Eigen::Isometry3d::Identity(), 1e-6));
  // The car drives forward (LiDAR x) about 1 m a frame.
  const Eigen::Vector3d t9 = gt[9].T.translation();
  EXPECT_GT(t9.x(), 3.0);
  EXPECT_LT(std::abs(t9.z()), 1.0);
  io::CloudReadStats stats;
  const PointCloud scan = io::read_scan(s, 0, &stats);
  EXPECT_EQ(stats.points_in_file, 2031296u / 16);
  EXPECT_GT(scan.size(), 100000u);
}

// ===========================================================================
// session.yaml

TEST(SessionYaml, RoundTripsAndValidatesAgainstTheSchema) {
  TempDir dir;
  const io::SessionMeta meta = native_meta();
  io::write_session_meta(dir / "session.yaml", meta);
  const io::SessionMeta back = io::read_session_meta(dir / "session.yaml");
  EXPECT_EQ(back.name, meta.name);
  EXPECT_EQ(back.source, meta.source);
  EXPECT_EQ(back.lidar.type, meta.lidar.type);
  EXPECT_EQ(back.lidar.beams, meta.lidar.beams);
  EXPECT_EQ(back.lidar.columns, meta.lidar.columns);
  EXPECT_EQ(back.lidar.rate_hz, meta.lidar.rate_hz);
  EXPECT_EQ(back.lidar.vertical_angles_deg, meta.lidar.vertical_angles_deg);
  EXPECT_EQ(back.lidar.min_range_m, meta.lidar.min_range_m);
  EXPECT_EQ(back.lidar.max_range_m, meta.lidar.max_range_m);
  EXPECT_EQ(back.lidar.range_noise_m, meta.lidar.range_noise_m);
  EXPECT_EQ(back.lidar.angle_noise_deg, meta.lidar.angle_noise_deg);
  EXPECT_EQ(back.lidar.spin, meta.lidar.spin);
  EXPECT_EQ(back.lidar.start_azimuth_deg, meta.lidar.start_azimuth_deg);
  EXPECT_EQ(back.lidar.point_time, meta.lidar.point_time);
  EXPECT_EQ(back.lidar.deskewed, meta.lidar.deskewed);
  EXPECT_TRUE(back.T_base_lidar.isApprox(meta.T_base_lidar, 1e-12));
  EXPECT_TRUE(back.T_base_imu.isApprox(meta.T_base_imu, 1e-12));
  EXPECT_EQ(back.has_imu, meta.has_imu);
  EXPECT_EQ(back.imu_rate_hz, meta.imu_rate_hz);
  EXPECT_EQ(back.has_wheel, meta.has_wheel);
  EXPECT_EQ(back.wheel_rate_hz, meta.wheel_rate_hz);
  EXPECT_EQ(back.has_ground_truth, meta.has_ground_truth);
  ASSERT_EQ(back.levels.size(), 2u);
  EXPECT_EQ(back.levels[1].id, 1);
  EXPECT_EQ(back.levels[1].floor_z_m, 3.1);

  const nlohmann::json doc = yaml_to_json(YAML::LoadFile((dir / "session.yaml").string()));
  EXPECT_EQ(gs::testing::schema_errors(doc, "session.schema.json"), "") << doc.dump(2);
  // The schema is not vacuous: a typo'd key fails it.
  nlohmann::json bad = doc;
  bad["lidar"]["beam"] = 16;
  EXPECT_NE(gs::testing::schema_errors(bad, "session.schema.json"), "");
  // A default meta (no levels, no angles) validates too.
  io::write_session_meta(dir / "default.yaml", io::SessionMeta());
  const nlohmann::json def = yaml_to_json(YAML::LoadFile((dir / "default.yaml").string()));
  EXPECT_EQ(gs::testing::schema_errors(def, "session.schema.json"), "") << def.dump(2);
}

TEST(SessionYaml, NamesThatLookLikeOtherTypesStayStrings) {
  TempDir dir;
  io::SessionMeta meta;
  meta.name = "true";
  meta.source = "1.5: \"quoted\" # not a comment";
  io::write_session_meta(dir / "s.yaml", meta);
  const io::SessionMeta back = io::read_session_meta(dir / "s.yaml");
  EXPECT_EQ(back.name, meta.name);
  EXPECT_EQ(back.source, meta.source);
}

TEST(SessionYaml, UnknownKeyIsAnErrorNamingTheKeyPath) {
  TempDir dir;
  io::write_session_meta(dir / "session.yaml", native_meta());
  std::string text = read_text(dir / "session.yaml");
  text.replace(text.find("  beams:"), 8, "  beamz: 3\n  beams:");
  write_text(dir / "session.yaml", text);
  EXPECT_INPUT_ERROR(io::read_session_meta(dir / "session.yaml"), dir / "session.yaml",
                     "unknown key 'lidar.beamz'");
}

TEST(SessionYaml, WrongTypesAndValuesAreErrorsNamingTheKey) {
  TempDir dir;
  const std::string head = "format: groundslam.session\nversion: 1\n";
  write_text(dir / "a.yaml", head + "lidar: {beams: sixteen}\n");
  EXPECT_INPUT_ERROR(io::read_session_meta(dir / "a.yaml"), dir / "a.yaml", "'lidar.beams' must be an integer");
  write_text(dir / "b.yaml", head + "lidar: {spin: sideways}\n");
  EXPECT_INPUT_ERROR(io::read_session_meta(dir / "b.yaml"), dir / "b.yaml", "'lidar.spin' must be ccw or cw");
  write_text(dir / "c.yaml", "version: 1\n");
  EXPECT_INPUT_ERROR(io::read_session_meta(dir / "c.yaml"), dir / "c.yaml", "'format' is missing");
  write_text(dir / "d.yaml", "format: groundslam.session\nversion: 2\n");
  EXPECT_INPUT_ERROR(io::read_session_meta(dir / "d.yaml"), dir / "d.yaml", "'version' is 2");
  write_text(dir / "e.yaml", head + "extrinsics: {T_base_imu: {translation_m: [0, 0], quaternion_xyzw: [0, 0, 0, 1]}}\n");
  EXPECT_INPUT_ERROR(io::read_session_meta(dir / "e.yaml"), dir / "e.yaml", "'extrinsics.T_base_imu.translation_m'");
  write_text(dir / "f.yaml", head + "levels: [{id: 0, floor_z_m: 0}, {id: 1, height: 3}]\n");
  EXPECT_INPUT_ERROR(io::read_session_meta(dir / "f.yaml"), dir / "f.yaml", "unknown key 'levels[1].height'");
  write_text(dir / "g.yaml", "format: [unclosed\n");
  EXPECT_INPUT_ERROR(io::read_session_meta(dir / "g.yaml"), dir / "g.yaml", "not valid YAML");
}

TEST(SessionWriters, StampsAndLevelsRoundTrip) {
  TempDir dir;
  make_native_session(dir.path(), 3);
  io::write_stamps(dir / "lidar/stamps.txt", {1700000000.123456789, 1700000000.2, 1700000000.3});
  const io::Session s = io::open_session(dir.path());
  EXPECT_NEAR(s.stamps[0], 1700000000.123456789, 1e-6);
  EXPECT_THROW(io::write_stamps(dir / "x.txt", {2.0, 1.0}), std::invalid_argument);
}

// ===========================================================================
// JSON artifacts

TEST(JsonArtifact, RoundTripsAndChecksSchemaAndVersion) {
  TempDir dir;
  io::write_artifact(dir / "planes.json", {{"planes", {1, 2, 3}}}, "groundslam.planes", 1);
  const nlohmann::json doc = io::read_artifact(dir / "planes.json", "groundslam.planes", 1);
  EXPECT_EQ(doc["planes"].size(), 3u);
  EXPECT_EQ(doc["schema"], "groundslam.planes");
  EXPECT_INPUT_ERROR(io::read_artifact(dir / "planes.json", "groundslam.loops", 1),
                     dir / "planes.json", "expected \"groundslam.loops\"");
  EXPECT_INPUT_ERROR(io::read_artifact(dir / "planes.json", "groundslam.planes", 2),
                     dir / "planes.json", "version 1");
  write_text(dir / "bad.json", "{\"schema\": ");
  EXPECT_INPUT_ERROR(io::read_artifact(dir / "bad.json", "x", 1), dir / "bad.json", "not valid JSON");
  EXPECT_INPUT_ERROR(io::read_artifact(dir / "none.json", "x", 1), dir / "none.json", "does not exist");
}

// ---------------------------------------------------------------------------
// ScanReader: the one way later stages read compensated scans.

#include "io/scan_reader.hpp"

TEST(ScanReader, VerticalAngleCorrectionRaisesPointsByTheAngle) {
  gs::PointCloud c;
  c.xyz = {Eigen::Vector3f(20, 0, 0), Eigen::Vector3f(0, -10, -1), Eigen::Vector3f(0, 0, 5)};
  gs::io::correct_vertical_angle(c, 0.2);
  const double lift = 20 * std::sin(0.2 * M_PI / 180);
  EXPECT_NEAR(c.xyz[0].z(), lift, 1e-5);
  EXPECT_NEAR(c.xyz[0].norm(), 20, 1e-4);
  const double el = std::atan2(c.xyz[1].z(), std::hypot(c.xyz[1].x(), c.xyz[1].y())) * 180 / M_PI;
  EXPECT_NEAR(el, std::atan2(-1.0, 10.0) * 180 / M_PI + 0.2, 1e-4);
  EXPECT_NEAR(c.xyz[2].z(), 5, 1e-6);  // on the axis: unchanged
}

TEST(ScanReader, UsesTheOdometryTwistsAndChecksTheirCount) {
  gs::testing::TempDir dir;
  const auto session_dir = gs::testing::write_box_session(dir.path(), 2);
  const auto session = gs::io::open_session(session_dir);
  const auto work = dir / "work";
  {
    gs::io::ScanReader none(session, work);
    EXPECT_EQ(none.motion_source(), "none");
    EXPECT_EQ(none.read(1).size(), gs::io::read_scan(session, 1).size());
  }
  gs::Vector6d xi;
  xi << 0, 0, 0.5, 3, 0, 0;
  gs::io::write_scan_twists(work / "odometry" / "scan_motion.csv", {xi, xi});
  EXPECT_EQ(gs::io::read_scan_twists(work / "odometry" / "scan_motion.csv")[1], xi);
  gs::io::ScanReader cv(session, work);
  EXPECT_EQ(cv.motion_source(), "odometry/scan_motion.csv");
  const auto raw = gs::io::read_scan(session, 1);
  const auto compensated = cv.read(1);
  ASSERT_EQ(raw.size(), compensated.size());
  const size_t last = raw.size() - 1;  // fired at the end of the sweep
  const Eigen::Vector3d expected = gs::se3_exp(raw.time_s[last] * xi) * raw.xyz[last].cast<double>();
  EXPECT_LT((compensated.xyz[last].cast<double>() - expected).norm(), 1e-4);
  gs::io::write_scan_twists(work / "odometry" / "scan_motion.csv", {xi});
  EXPECT_THROW(gs::io::ScanReader(session, work), gs::InputError);
}
