#include "stages/info/info.hpp"

#include <gtest/gtest.h>

#include "pipeline/errors.hpp"
#include "stages/info/preflight.hpp"

#include <fstream>

#include "io/session.hpp"
#include "pipeline/geometry.hpp"
#include "tests/testing.hpp"

namespace fs = std::filesystem;
using gs::testing::run;
using gs::testing::TempDir;

namespace {

void write_bin(const fs::path& path, int points, float z) {
  std::ofstream out(path, std::ios::binary);
  for (int i = 0; i < points; ++i) {
    const float p[4] = {float(i % 50), float(i / 50), z, 0.5f};
    out.write(reinterpret_cast<const char*>(p), sizeof p);
  }
}

// SEQ/velodyne/*.bin, SEQ/times.txt, SEQ/calib.txt and ROOT/poses/NN.txt.
fs::path write_kitti(const TempDir& dir, int scans, const std::string& times) {
  const fs::path seq = dir / "sequences" / "07";
  fs::create_directories(seq / "velodyne");
  fs::create_directories(dir / "poses");
  for (int i = 0; i < scans; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "%06d.bin", i);
    write_bin(seq / "velodyne" / name, 100 + 10 * i, -1.7f);
  }
  std::ofstream(seq / "times.txt") << times;
  std::ofstream(seq / "calib.txt") << "P0: 1 0 0 0 0 1 0 0 0 0 1 0\n"
                                      "Tr: 0 -1 0 0 0 0 -1 0 1 0 0 0\n";
  std::ofstream poses(dir / "poses" / "07.txt");
  for (int i = 0; i < scans; ++i) poses << "1 0 0 0 0 1 0 0 0 0 1 " << i << "\n";
  return seq;
}

fs::path write_native(const TempDir& dir, int scans) {
  const fs::path s = dir / "native";
  fs::create_directories(s / "lidar");
  std::vector<double> stamps;
  gs::io::Trajectory gt;
  for (int i = 0; i < scans; ++i) {
    gs::PointCloud c;
    for (int k = 0; k < 200; ++k) {
      c.xyz.emplace_back(float(k) * 0.1f, 1.0f, -1.5f);
      c.time_s.push_back(float(k) * 0.0005f);
      c.intensity.push_back(1.0f);
      c.ring.push_back(uint16_t(k % 16));
    }
    char name[32];
    std::snprintf(name, sizeof name, "%06d.pcd", i);
    gs::io::write_pcd(s / "lidar" / name, c);
    stamps.push_back(100.0 + 0.1 * i + (i >= 3 ? 0.3 : 0.0));  // a gap after scan 2
    gt.push_back({stamps.back(), gs::make_pose(Eigen::Vector3d(i, 0, 0), Eigen::Quaterniond::Identity())});
  }
  gs::io::write_stamps(s / "lidar" / "stamps.txt", stamps);
  std::vector<gs::io::ImuSample> imu;
  for (int k = 0; k < 100 * scans / 10 + 50; ++k)
    imu.push_back({100.0 + 0.01 * k, Eigen::Vector3d::Zero(), Eigen::Vector3d(0, 0, 9.81)});
  gs::io::write_imu(s / "imu.csv", imu);
  gs::io::write_tum(s / "ground_truth.tum", gt);
  gs::io::SessionMeta meta;
  meta.name = "fixture";
  meta.lidar.beams = 16;
  meta.lidar.point_time = true;
  meta.has_imu = true;
  meta.imu_rate_hz = 100;
  meta.has_ground_truth = true;
  gs::io::write_session_meta(s / "session.yaml", meta);
  return s;
}

TEST(Info, KittiLayout) {
  TempDir dir;
  const fs::path seq = write_kitti(dir, 3, "0.0\n0.1\n0.2\n");
  const auto facts = gs::info::describe(gs::io::open_session(seq), {});
  EXPECT_EQ(facts["kind"], "kitti");
  EXPECT_EQ(facts["scans"]["count"], 3);
  EXPECT_NEAR(facts["scans"]["rate_hz"].get<double>(), 10.0, 1e-9);
  EXPECT_EQ(facts["points_per_scan"]["min"], 100);
  EXPECT_EQ(facts["points_per_scan"]["median"], 110);
  EXPECT_EQ(facts["points_per_scan"]["max"], 120);
  EXPECT_EQ(facts["ground_truth"]["poses"], 3);
  EXPECT_NEAR(facts["ground_truth"]["path_length_m"].get<double>(), 2.0, 1e-9);
  EXPECT_FALSE(facts["lidar"]["point_time"].get<bool>());
  EXPECT_FALSE(facts["imu"]["present"].get<bool>());
  EXPECT_EQ(gs::testing::schema_errors(facts, "info.schema.json"), "");
}

TEST(Info, NativeSessionWithGap) {
  TempDir dir;
  const fs::path s = write_native(dir, 6);
  const auto facts = gs::info::describe(gs::io::open_session(s), {});
  EXPECT_EQ(facts["kind"], "native");
  EXPECT_EQ(facts["scans"]["count"], 6);
  EXPECT_EQ(facts["scans"]["gaps"], 1);
  EXPECT_EQ(facts["scans"]["gaps_listed"][0]["after_index"], 2);
  EXPECT_EQ(facts["points_per_scan"]["median"], 200);
  EXPECT_EQ(facts["fields"], "x y z t intensity ring");
  EXPECT_TRUE(facts["imu"]["present"].get<bool>());
  EXPECT_NEAR(facts["imu"]["rate_hz"].get<double>(), 100.0, 1e-6);
  EXPECT_EQ(facts["ground_truth"]["poses"], 6);
  EXPECT_EQ(gs::testing::schema_errors(facts, "info.schema.json"), "");
}

TEST(InfoBinary, PrintsTheFactsAndJson) {
  TempDir dir;
  const fs::path seq = write_kitti(dir, 3, "0.0\n0.1\n0.2\n");
  auto r = run(gs::testing::bin("info").string() + " --session " + seq.string());
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("scans:        3"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("min 100 / median 110 / max 120"), std::string::npos) << r.out;
  r = run(gs::testing::bin("info").string() + " --log-level quiet --json --session " + write_native(dir, 4).string());
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_EQ(nlohmann::json::parse(r.out)["scans"]["count"], 4);
}

TEST(InfoBinary, BadInputExitsThreeNamingTheFile) {
  TempDir dir;
  const fs::path seq = write_kitti(dir, 3, "0.0\n0.1\n");  // fewer stamps than scans
  auto r = run(gs::testing::bin("info").string() + " --session " + seq.string());
  EXPECT_EQ(r.exit_code, 3) << r.out;
  EXPECT_NE(r.out.find("times.txt"), std::string::npos) << r.out;

  TempDir dir2;
  const fs::path seq2 = write_kitti(dir2, 3, "0.0\n0.1\n0.2\n");
  std::ofstream(seq2 / "velodyne" / "000001.bin", std::ios::app) << "xyz";  // 3 stray bytes
  r = run(gs::testing::bin("info").string() + " --session " + seq2.string());
  EXPECT_EQ(r.exit_code, 3) << r.out;
  EXPECT_NE(r.out.find("000001.bin"), std::string::npos) << r.out;

  r = run(gs::testing::bin("info").string() + " --session " + (dir2 / "nowhere").string());
  EXPECT_EQ(r.exit_code, 3) << r.out;
  r = run(gs::testing::bin("info").string() + " --session " + seq2.string() + " --set gap_factr=2");
  EXPECT_EQ(r.exit_code, 2) << r.out;
  EXPECT_NE(r.out.find("gap_factr"), std::string::npos) << r.out;
  r = run(gs::testing::bin("info").string() + " --session " + seq2.string() + " --set gap_factor=wide");
  EXPECT_EQ(r.exit_code, 2) << r.out;
  r = run(gs::testing::bin("info").string() + " --bogus");
  EXPECT_EQ(r.exit_code, 2) << r.out;
}

}  // namespace

namespace {

// A folder of PCD scans, before import: info describes it too.
TEST(InfoBinary, DescribesAPcdFolder) {
  TempDir dir;
  const fs::path native = write_native(dir, 3);
  fs::create_directories(dir / "pcds");
  fs::copy_file(native / "lidar" / "000000.pcd", dir / "pcds" / "100.0.pcd");
  fs::copy_file(native / "lidar" / "000001.pcd", dir / "pcds" / "100.1.pcd");
  auto r = run(gs::testing::bin("info").string() + " --log-level quiet --json --pcd-dir " + (dir / "pcds").string());
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("100.1.pcd"), std::string::npos) << r.out;
  r = run(gs::testing::bin("info").string() + " --pcd-dir " + (dir / "nowhere").string());
  EXPECT_EQ(r.exit_code, 3) << r.out;
}

}  // namespace

namespace {

// The pre-flight judges a scan by its header and size: each encoding's
// truncation is caught, whole files pass with their declared point count.
TEST(Preflight, ScanHeadersAgainstTheirSize) {
  TempDir dir;
  gs::PointCloud c;
  for (int k = 0; k < 300; ++k) c.xyz.emplace_back(float(k), 1.0f, 2.0f), c.intensity.push_back(1.0f);
  for (auto encoding : {gs::io::PcdEncoding::binary, gs::io::PcdEncoding::binary_compressed, gs::io::PcdEncoding::ascii}) {
    const fs::path f = dir / ("scan" + std::to_string(int(encoding)) + ".pcd");
    gs::io::write_pcd(f, c, encoding);
    EXPECT_EQ(gs::info::check_scan_header(f), 300u) << f;
    if (encoding == gs::io::PcdEncoding::ascii) continue;  // its records are not sized
    fs::resize_file(f, fs::file_size(f) - 7);
    try {
      gs::info::check_scan_header(f);
      ADD_FAILURE() << f << ": a truncated scan passed";
    } catch (const gs::InputError& e) {
      EXPECT_NE(std::string(e.what()).find(f.string() + ": truncated"), std::string::npos) << e.what();
    }
  }
  write_bin(dir / "a.bin", 10, 0.0f);
  EXPECT_EQ(gs::info::check_scan_header(dir / "a.bin"), 10u);
  std::ofstream(dir / "a.bin", std::ios::app) << "xyz";
  EXPECT_THROW(gs::info::check_scan_header(dir / "a.bin"), gs::InputError);
  std::ofstream(dir / "empty.pcd") << "";
  EXPECT_THROW(gs::info::check_scan_header(dir / "empty.pcd"), gs::InputError);
  std::ofstream(dir / "v.ply", std::ios::binary) << "ply\nformat binary_little_endian 1.0\nelement vertex 4\n"
                                                     "property float x\nproperty float y\nproperty float z\nend_header\n"
                                                 << std::string(4 * 12 - 1, '\0');
  EXPECT_THROW(gs::info::check_scan_header(dir / "v.ply"), gs::InputError);
}

// --check: a truncated scan deep in the session is exit 3 naming it, with no
// point decoded; a whole session passes with its counts.
TEST(InfoBinary, CheckStopsAtATruncatedScan) {
  TempDir dir;
  const fs::path s = write_native(dir, 8);
  auto r = run(gs::testing::bin("info").string() + " --session " + s.string() + " --check");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  EXPECT_NE(r.out.find("pre-flight ok: 8 scans"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("imu_samples"), std::string::npos) << r.out;
  fs::resize_file(s / "lidar" / "000006.pcd", 500);
  r = run(gs::testing::bin("info").string() + " --session " + s.string() + " --check");
  EXPECT_EQ(r.exit_code, 3) << r.out;
  EXPECT_NE(r.out.find("000006.pcd: truncated"), std::string::npos) << r.out;

  TempDir dir2;
  const fs::path s2 = write_native(dir2, 3);
  std::ofstream(s2 / "imu.csv", std::ios::app) << "not,a,sample,0,0,0,0\n";
  r = run(gs::testing::bin("info").string() + " --session " + s2.string() + " --check");
  EXPECT_EQ(r.exit_code, 3) << r.out;
  EXPECT_NE(r.out.find("imu.csv"), std::string::npos) << r.out;
}

}  // namespace
