// groundslam-import: bags written from a native session with the same ROS 1
// libraries and imported back; every kind of bad bag; PCD folders.
#include <gtest/gtest.h>
#include <yaml-cpp/yaml.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <functional>

#include "io/pcd.hpp"
#include "io/session.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "stages/import/bag_fixture.hpp"
#include "stages/import/import.hpp"
#include "stages/import/import_detail.hpp"
#include "stages/import/import_test_util.hpp"
#include "tests/testing.hpp"

namespace gs::import {
namespace {
namespace fs = std::filesystem;
using gs::testing::TempDir;
using json = nlohmann::json;
using test_util::BadBagResult;
using test_util::expect_bad_bag;
using test_util::expect_same_session;
using test_util::make_recording;
using test_util::Recording;
using test_util::run_import;

// The library's progress lines stay out of the test log.
const bool quiet_logs = (gs::log::set_level(gs::LogLevel::warn), true);

// ----- per-point time conventions and stamps ---------------------------------

TEST(PointTime, UnitsAndFieldNames) {
  EXPECT_EQ(detail::seconds_per_unit("auto", true), 1.0);
  EXPECT_EQ(detail::seconds_per_unit("auto", false), 1e-9);
  EXPECT_EQ(detail::seconds_per_unit("us", true), 1e-6);
  EXPECT_EQ(detail::find_time_field({"x", "y", "z", "t"}, ""), "t");
  EXPECT_EQ(detail::find_time_field({"x", "time", "t"}, ""), "time");
  EXPECT_EQ(detail::find_time_field({"x", "y", "z"}, ""), "");
  EXPECT_EQ(detail::find_time_field({"x", "stamp_us"}, "stamp_us"), "stamp_us");
  EXPECT_EQ(detail::find_time_field({"x", "t"}, "stamp_us"), "");
}

TEST(PointTime, RelativeTimesKeepTheStamp) {
  const auto s = detail::sweep_times({0.0, 0.05, 0.099}, 100.0, "auto", 1.0, "here");
  EXPECT_FALSE(s.absolute);
  EXPECT_EQ(s.stamp_s, 100.0);
  EXPECT_EQ(s.shift_s, 0.0);
  EXPECT_FLOAT_EQ(s.offset_s[2], 0.099f);
}

TEST(PointTime, NegativeTimesMoveTheStampToTheSweepStart) {
  const auto s = detail::sweep_times({-0.1, -0.05, 0.0}, 100.0, "relative", 1.0, "here");
  EXPECT_DOUBLE_EQ(s.stamp_s, 99.9);
  EXPECT_DOUBLE_EQ(s.shift_s, -0.1);
  EXPECT_FLOAT_EQ(s.offset_s[0], 0.0f);
  EXPECT_FLOAT_EQ(s.offset_s[2], 0.1f);
}

TEST(PointTime, AbsoluteTimesDetectedByMagnitude) {
  const auto s = detail::sweep_times({1.7e9 + 0.01, 1.7e9 + 0.09}, 1.7e9, "auto", 1.0, "here");
  EXPECT_TRUE(s.absolute);
  EXPECT_NEAR(s.offset_s[0], 0.01f, 1e-6);
  EXPECT_NEAR(s.offset_s[1], 0.09f, 1e-6);
}

TEST(PointTime, WrongUnitIsAnError) {
  // Nanoseconds taken for seconds: a "sweep" of 1e8 s.
  try {
    detail::sweep_times({0.0, 1e8}, 100.0, "relative", 1.0, "bag.bag: /points message 0");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("time_unit"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("bag.bag"), std::string::npos) << e.what();
  }
  EXPECT_THROW(detail::sweep_times({1.7e9, 1.7e9 + 0.1}, 1000.0, "auto", 1.0, "x"), InputError);
}

TEST(Stamps, SecondsOrNanosecondsByMagnitude) {
  double t = 0;
  ASSERT_TRUE(detail::parse_stamp("1634567890.123456", t));
  EXPECT_DOUBLE_EQ(t, 1634567890.123456);
  ASSERT_TRUE(detail::parse_stamp("1634567890123456789", t));
  EXPECT_NEAR(t, 1634567890.123456789, 1e-6);
  ASSERT_TRUE(detail::parse_stamp("12", t));
  EXPECT_EQ(t, 12.0);
  EXPECT_FALSE(detail::parse_stamp("scan_12", t));
  EXPECT_FALSE(detail::parse_stamp("", t));
}

// ----- bags ------------------------------------------------------------------

fs::path write_test_bag(const Recording& r, const fs::path& bag, const testing::BagWriteOptions& o) {
  testing::write_bag(r.session, r.imu, r.wheel, bag, o);
  return bag;
}

using Variant = std::tuple<std::string, std::string>;  // convention, compression

class BagRoundTrip : public ::testing::TestWithParam<Variant> {};

TEST_P(BagRoundTrip, SamePointsStampsAndMotion) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path());
  testing::BagWriteOptions o;
  o.convention = std::get<0>(GetParam());
  o.compression = std::get<1>(GetParam());
  const fs::path bag = write_test_bag(r, tmp / "run.bag", o);
  const auto summary = import_bag(bag, tmp / "imported", {}, {}, ImportConfig{});
  EXPECT_EQ(summary["topics"]["lidar"], "/velodyne_points");
  EXPECT_EQ(summary["topics"]["imu"], "/imu/data");
  EXPECT_EQ(summary["topics"]["wheel"], "/odom");
  EXPECT_EQ(summary["stamps_shifted"]["scans"], 0);
  expect_same_session(r, tmp / "imported");
  EXPECT_TRUE(fs::exists(tmp / "imported" / "import.json"));

  const json facts = describe_bag(bag);
  EXPECT_EQ(facts["compression"], o.compression);
  EXPECT_EQ(facts["point_time"]["field"], o.convention == "ouster" ? "t" : "time");
  EXPECT_EQ(facts["point_time"]["unit"], o.convention == "ouster" ? "ns" : "s");
  EXPECT_EQ(facts["point_time"]["reference"], "relative");
  EXPECT_EQ(facts["selected"]["lidar"], "/velodyne_points");
}

INSTANTIATE_TEST_SUITE_P(ConventionsAndCompressions, BagRoundTrip,
                         ::testing::Combine(::testing::Values("velodyne", "ouster"),
                                            ::testing::Values("none", "lz4", "bz2")),
                         [](const auto& info) {
                           return std::get<0>(info.param) + "_" + std::get<1>(info.param);
                         });

TEST(BagImport, StampAtSweepEndMovesBackToTheSweepStart) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path());
  testing::BagWriteOptions o;
  o.stamp_at_sweep_end = true;
  const auto summary = import_bag(write_test_bag(r, tmp / "end.bag", o), tmp / "imported", {}, {}, ImportConfig{});
  EXPECT_EQ(summary["stamps_shifted"]["scans"], 3);
  EXPECT_NEAR(summary["stamps_shifted"]["max_shift_s"].get<double>(), 0.1, 1e-6);
  ASSERT_EQ(summary["warnings"].size(), 1u);
  EXPECT_NE(summary["warnings"][0].get<std::string>().find("sweep start"), std::string::npos);
  expect_same_session(r, tmp / "imported");
}

TEST(BagImport, NanPointsDroppedAndCounted) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path());
  testing::BagWriteOptions o;
  o.nan_point_per_scan = true;
  const auto summary = import_bag(write_test_bag(r, tmp / "nan.bag", o), tmp / "imported", {}, {}, ImportConfig{});
  EXPECT_EQ(summary["nonfinite_dropped"], 3);
  expect_same_session(r, tmp / "imported");
}

TEST(BagImport, WheelFromTwistStampedAndExtrinsics) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path());
  testing::BagWriteOptions o;
  o.wheel_as_twist = true;
  o.chatter_topic = true;  // an unrelated topic is ignored
  const fs::path extrinsics = tmp / "extrinsics.yaml";
  std::ofstream(extrinsics) << "extrinsics:\n"
                               "  T_base_lidar: {translation_m: [0.5, 0, 1.8], quaternion_xyzw: [0, 0, 0, 1]}\n"
                               "  T_base_imu: {translation_m: [0.1, 0.2, 0.3], quaternion_xyzw: [0, 0, 0.7071068, 0.7071068]}\n";
  const auto summary =
      import_bag(write_test_bag(r, tmp / "twist.bag", o), tmp / "imported", {}, extrinsics, ImportConfig{});
  EXPECT_EQ(summary["topics"]["wheel"], "/twist");
  expect_same_session(r, tmp / "imported");
  const auto meta = io::read_session_meta(tmp / "imported" / "session.yaml");
  EXPECT_TRUE(meta.T_base_lidar.translation().isApprox(Eigen::Vector3d(0.5, 0, 1.8)));
  EXPECT_NEAR(Eigen::AngleAxisd(meta.T_base_imu.rotation()).angle(), M_PI / 2, 1e-6);
}

TEST(BagImport, TfStaticGivesTheExtrinsics) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path());
  testing::BagWriteOptions o;
  o.tf_static = true;
  const auto summary = import_bag(write_test_bag(r, tmp / "tf.bag", o), tmp / "imported", {}, {}, ImportConfig{});
  EXPECT_EQ(summary["extrinsics"], "tf_static, base frame base_link");
  expect_same_session(r, tmp / "imported");
  const auto meta = io::read_session_meta(tmp / "imported" / "session.yaml");
  const auto* l = testing::kBagTfLidarXyz;
  const auto* i = testing::kBagTfImuXyz;
  EXPECT_TRUE(meta.T_base_lidar.translation().isApprox(Eigen::Vector3d(l[0], l[1], l[2])));
  EXPECT_TRUE(meta.T_base_imu.translation().isApprox(Eigen::Vector3d(i[0], i[1], i[2])));
  EXPECT_NEAR(Eigen::AngleAxisd(meta.T_base_imu.rotation()).angle(), M_PI / 2, 1e-9);
}

TEST(BagImport, TopicsNamedOrLeftOut) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path());
  const fs::path bag = write_test_bag(r, tmp / "run.bag", {});
  BagTopics topics{"/velodyne_points", "/imu/data", "none"};
  import_bag(bag, tmp / "imported", topics, {}, ImportConfig{});
  const io::Session s = io::open_session(tmp / "imported");
  EXPECT_TRUE(s.wheel_csv.empty());
  EXPECT_FALSE(s.meta.has_wheel);
  expect_same_session(r, tmp / "imported", false);
}

TEST(BagImport, ConfiguredTimeFieldAndUnit) {
  // Velodyne's float seconds read as milliseconds: a sweep of 0.1 ms.
  TempDir tmp;
  const Recording r = make_recording(tmp.path(), 2);
  const fs::path bag = write_test_bag(r, tmp / "run.bag", {});
  ImportConfig config;
  config.time_field = "time";
  config.time_unit = "ms";
  import_bag(bag, tmp / "imported", {}, {}, config);
  const io::Session s = io::open_session(tmp / "imported");
  const PointCloud a = io::read_scan(r.session, 1), b = io::read_scan(s, 1);
  ASSERT_EQ(a.size(), b.size());
  for (size_t k = 0; k < a.size(); k += 97) EXPECT_NEAR(b.time_s[k], a.time_s[k] * 1e-3, 1e-9);
  config.time_field = "offset_ns";
  EXPECT_THROW(import_bag(bag, tmp / "other", {}, {}, config), InputError);
  EXPECT_FALSE(fs::exists(tmp / "other"));
}

// YAML to JSON: plain scalars typed as YAML reads them, quoted ones strings.
json yaml_to_json(const YAML::Node& n) {
  if (n.IsMap()) {
    json j = json::object();
    for (const auto& kv : n) j[kv.first.as<std::string>()] = yaml_to_json(kv.second);
    return j;
  }
  if (n.IsSequence()) {
    json j = json::array();
    for (const auto& x : n) j.push_back(yaml_to_json(x));
    return j;
  }
  if (n.IsNull()) return nullptr;
  const std::string v = n.Scalar();
  if (n.Tag() != "!") {
    if (v == "true" || v == "false") return v == "true";
    long long i = 0;
    double d = 0;
    if (YAML::convert<long long>::decode(n, i)) return i;
    if (YAML::convert<double>::decode(n, d)) return d;
  }
  return v;
}

// The native session an import writes is what the format and its schema say.
TEST(BagImport, SessionValidatesAgainstTheSchema) {
  TempDir tmp;
  const Recording r = make_recording(tmp.path(), 2);
  import_bag(write_test_bag(r, tmp / "run.bag", {}), tmp / "imported", {}, {}, ImportConfig{});
  const json doc = yaml_to_json(YAML::LoadFile((tmp / "imported" / "session.yaml").string()));
  EXPECT_EQ(gs::testing::schema_errors(doc, "session.schema.json"), "") << doc.dump(2);
  const io::Session s = io::open_session(tmp / "imported");
  for (size_t i = 0; i < s.size(); ++i) EXPECT_FALSE(io::read_scan(s, i).empty());
}

// ----- the binary: bad bags --------------------------------------------------

TEST(BadBag, Truncated) {
  TempDir tmp;
  const fs::path bag = write_test_bag(make_recording(tmp.path()), tmp / "cut.bag", {});
  fs::resize_file(bag, fs::file_size(bag) / 2);
  expect_bad_bag(run_import("--bag " + bag.string(), tmp / "out"), bag, "truncated");
}

// An interrupted recording: the header's index_pos never written (0), and
// nothing after the last chunk (no index, no chunk infos).
TEST(BadBag, Unindexed) {
  TempDir tmp;
  const fs::path bag = write_test_bag(make_recording(tmp.path()), tmp / "unindexed.bag", {});
  std::string bytes;
  {
    std::ifstream in(bag, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  const size_t p = bytes.find("index_pos=");
  ASSERT_NE(p, std::string::npos);
  uint64_t index_pos = 0;
  std::memcpy(&index_pos, bytes.data() + p + 10, 8);
  ASSERT_GT(index_pos, 4096u);
  ASSERT_LT(index_pos, bytes.size());
  std::memset(bytes.data() + p + 10, 0, 8);
  bytes.resize(index_pos);
  std::ofstream(bag, std::ios::binary | std::ios::trunc) << bytes;
  expect_bad_bag(run_import("--bag " + bag.string(), tmp / "out"), bag, "unindexed");
}

TEST(BadBag, UnknownMessageTypeOnNamedTopic) {
  TempDir tmp;
  testing::BagWriteOptions o;
  o.chatter_topic = true;
  const fs::path bag = write_test_bag(make_recording(tmp.path()), tmp / "chatter.bag", o);
  expect_bad_bag(run_import("--bag " + bag.string() + " --lidar-topic /chatter", tmp / "out"), bag,
                 "std_msgs/String");
  expect_bad_bag(run_import("--bag " + bag.string() + " --imu-topic /nope", tmp / "out"), bag, "not in the bag");
}

TEST(BadBag, NoPoints) {
  TempDir tmp;
  testing::BagWriteOptions o;
  o.empty_clouds = true;
  const fs::path bag = write_test_bag(make_recording(tmp.path()), tmp / "empty.bag", o);
  expect_bad_bag(run_import("--bag " + bag.string(), tmp / "out"), bag, "no points");
}

TEST(BadBag, NotABag) {
  TempDir tmp;
  const fs::path bag = tmp / "text.bag";
  std::ofstream(bag) << "hello\n";
  expect_bad_bag(run_import("--bag " + bag.string(), tmp / "out"), bag, "not a bag");
  expect_bad_bag(run_import("--bag " + (tmp / "missing.bag").string(), tmp / "out"), tmp / "missing.bag",
                 "no such bag");
}

// Ouster's nanoseconds read as seconds (--set time_unit=s): a "sweep" of
// 1e8 s is refused, naming the message and the setting.
TEST(BadBag, WrongTimeUnit) {
  TempDir tmp;
  testing::BagWriteOptions o;
  o.convention = "ouster";
  const fs::path bag = write_test_bag(make_recording(tmp.path()), tmp / "ouster.bag", o);
  const auto r = run_import("--bag " + bag.string() + " --set time_unit=s", tmp / "out");
  expect_bad_bag(r, bag, "/velodyne_points message 0");
  EXPECT_NE(r.run.out.find("import.time_unit"), std::string::npos) << r.run.out;
}

TEST(BagCli, AmbiguousLidarTopicNamesTheCandidates) {
  TempDir tmp;
  testing::BagWriteOptions o;
  o.second_cloud_topic = true;
  const fs::path bag = write_test_bag(make_recording(tmp.path()), tmp / "two.bag", o);
  const auto r = run_import("--bag " + bag.string(), tmp / "out");
  EXPECT_EQ(r.run.exit_code, 2) << r.run.out;
  EXPECT_NE(r.run.out.find("/velodyne_points"), std::string::npos) << r.run.out;
  EXPECT_NE(r.run.out.find("/points_2"), std::string::npos) << r.run.out;
  EXPECT_NE(r.run.out.find("--lidar-topic"), std::string::npos) << r.run.out;
  EXPECT_FALSE(r.out_exists);
  const auto ok = run_import("--bag " + bag.string() + " --lidar-topic /points_2", tmp / "out");
  EXPECT_EQ(ok.run.exit_code, 0) << ok.run.out;
  EXPECT_TRUE(io::open_session(tmp / "out").size() == 3);
  // An existing --out is kept unless --force.
  const auto again = run_import("--bag " + bag.string() + " --lidar-topic /points_2", tmp / "out");
  EXPECT_EQ(again.run.exit_code, 2) << again.run.out;
  EXPECT_TRUE(again.out_exists);
}

TEST(BagCli, DryRunDescribesWithoutWriting) {
  TempDir tmp;
  testing::BagWriteOptions o;
  o.convention = "ouster";
  o.compression = "lz4";
  const fs::path bag = write_test_bag(make_recording(tmp.path()), tmp / "run.bag", o);
  const auto r = run_import("--bag " + bag.string() + " --dry-run", tmp / "out");
  EXPECT_EQ(r.run.exit_code, 0) << r.run.out;
  EXPECT_FALSE(r.out_exists);
  for (const char* s : {"/velodyne_points", "sensor_msgs/PointCloud2", "/imu/data", "sensor_msgs/Imu", "/odom",
                        "nav_msgs/Odometry", "lz4", "t:uint32", "ouster"})
    EXPECT_NE(r.run.out.find(s), std::string::npos) << s << "\n" << r.run.out;
  const auto j = gs::testing::run(gs::testing::bin("import").string() + " --bag " + bag.string() + " --dry-run --json --log-level quiet");
  ASSERT_EQ(j.exit_code, 0) << j.out;
  const json facts = json::parse(j.out);
  ASSERT_EQ(facts["topics"].size(), 3u);
  EXPECT_EQ(facts["topics"][0]["topic"], "/imu/data");
  EXPECT_NEAR(facts["topics"][0]["rate_hz"].get<double>(), 100.0, 1.0);
  EXPECT_EQ(facts["topics"][2]["messages"], 3);
}

// ----- PCD folders -----------------------------------------------------------

// The box session's scans copied as a PCD folder with the given names.
std::vector<fs::path> write_pcd_folder(const io::Session& s, const fs::path& dir,
                                       const std::function<std::string(size_t)>& name) {
  fs::create_directories(dir);
  std::vector<fs::path> files;
  for (size_t i = 0; i < s.size(); ++i) {
    files.push_back(dir / name(i));
    io::write_pcd(files.back(), io::read_scan(s, i));
  }
  return files;
}

void expect_same_scans(const io::Session& a, const fs::path& imported) {
  const io::Session b = io::open_session(imported);
  ASSERT_EQ(b.size(), a.size());
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_NEAR(b.stamps[i], a.stamps[i], 1e-6);
    const PointCloud pa = io::read_scan(a, i), pb = io::read_scan(b, i);
    ASSERT_EQ(pa.size(), pb.size());
    for (size_t k = 0; k < pa.size(); k += 13) {
      ASSERT_EQ(pa.xyz[k], pb.xyz[k]);
      ASSERT_EQ(pa.time_s[k], pb.time_s[k]);
    }
  }
  EXPECT_TRUE(b.meta.lidar.point_time);
  EXPECT_EQ(b.meta.lidar.beams, 16);
}

TEST(PcdDir, StampsFromAFile) {
  TempDir tmp;
  const io::Session s = io::open_session(gs::testing::write_box_session(tmp.path(), 3));
  write_pcd_folder(s, tmp / "pcds", [](size_t i) { return "frame_" + std::to_string(i) + ".pcd"; });
  std::ofstream stamps(tmp / "stamps.txt");
  stamps << "# sweep starts\n";
  for (double t : s.stamps) stamps << strf("%.9f\n", t);
  stamps.close();
  const auto summary = import_pcd_dir(tmp / "pcds", tmp / "imported", {tmp / "stamps.txt"}, {}, ImportConfig{});
  EXPECT_EQ(summary["stamps_from"], "file");
  expect_same_scans(s, tmp / "imported");
}

TEST(PcdDir, StampsFromNamesInSecondsAndNanoseconds) {
  TempDir tmp;
  const io::Session s = io::open_session(gs::testing::write_box_session(tmp.path(), 3));
  write_pcd_folder(s, tmp / "seconds", [&](size_t i) { return strf("%.6f.pcd", s.stamps[i]); });
  import_pcd_dir(tmp / "seconds", tmp / "from_s", {}, {}, ImportConfig{});
  expect_same_scans(s, tmp / "from_s");
  write_pcd_folder(s, tmp / "nanos", [&](size_t i) {
    return std::to_string(1600000000000000000LL + std::llround(s.stamps[i] * 1e9)) + ".pcd";
  });
  import_pcd_dir(tmp / "nanos", tmp / "from_ns", {}, {}, ImportConfig{});
  const io::Session b = io::open_session(tmp / "from_ns");
  for (size_t i = 0; i < s.size(); ++i) EXPECT_NEAR(b.stamps[i], 1.6e9 + s.stamps[i], 1e-6);
  const json facts = describe_pcd_dir(tmp / "nanos");
  EXPECT_EQ(facts["files"], 3);
  EXPECT_EQ(facts["stamps_from"], "names");
  EXPECT_NEAR(facts["rate_hz"].get<double>(), 10.0, 1e-3);
}

TEST(PcdDir, BadFoldersExitThree) {
  TempDir tmp;
  const io::Session s = io::open_session(gs::testing::write_box_session(tmp.path(), 3));
  fs::create_directories(tmp / "empty");
  auto r = run_import("--pcd-dir " + (tmp / "empty").string(), tmp / "out");
  EXPECT_EQ(r.run.exit_code, 3) << r.run.out;
  EXPECT_NE(r.run.out.find("no .pcd files"), std::string::npos) << r.run.out;
  EXPECT_FALSE(r.out_exists);

  const auto files = write_pcd_folder(s, tmp / "corrupt", [&](size_t i) { return strf("%.6f.pcd", s.stamps[i]); });
  fs::resize_file(files[2], fs::file_size(files[2]) / 2);
  r = run_import("--pcd-dir " + (tmp / "corrupt").string(), tmp / "out");
  EXPECT_EQ(r.run.exit_code, 3) << r.run.out;
  EXPECT_NE(r.run.out.find(files[2].filename().string()), std::string::npos) << r.run.out;
  EXPECT_FALSE(r.out_exists);
  EXPECT_FALSE(r.tmp_left);

  write_pcd_folder(s, tmp / "numbered", [](size_t i) { return strf("%06zu.pcd", i); });
  r = run_import("--pcd-dir " + (tmp / "numbered").string(), tmp / "out");
  EXPECT_EQ(r.run.exit_code, 3) << r.run.out;
  EXPECT_NE(r.run.out.find("--stamps"), std::string::npos) << r.run.out;
  std::ofstream(tmp / "short.txt") << "1.0\n2.0\n";
  r = run_import("--pcd-dir " + (tmp / "numbered").string() + " --stamps " + (tmp / "short.txt").string(), tmp / "out");
  EXPECT_EQ(r.run.exit_code, 3) << r.run.out;
  EXPECT_NE(r.run.out.find("2 stamps for 3"), std::string::npos) << r.run.out;
}

TEST(PcdDir, DryRun) {
  TempDir tmp;
  const io::Session s = io::open_session(gs::testing::write_box_session(tmp.path(), 2));
  write_pcd_folder(s, tmp / "pcds", [&](size_t i) { return strf("%.6f.pcd", s.stamps[i]); });
  const auto r = run_import("--pcd-dir " + (tmp / "pcds").string() + " --dry-run", tmp / "out");
  EXPECT_EQ(r.run.exit_code, 0) << r.run.out;
  EXPECT_NE(r.run.out.find("2 files"), std::string::npos) << r.run.out;
  EXPECT_NE(r.run.out.find("x y z t intensity ring"), std::string::npos) << r.run.out;
  EXPECT_FALSE(r.out_exists);
}

}  // namespace
}  // namespace gs::import
