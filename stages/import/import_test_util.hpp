// Helpers shared by the import tests of ROS 1 bags (import_test.cpp) and
// ROS 2 bags (ros2_import_test.cpp): a small recording, the check that an
// imported session equals it, and the binary run on a bad recording.
#pragma once

#include <gtest/gtest.h>

#include <filesystem>
#include <string>
#include <vector>

#include "io/session.hpp"
#include "tests/testing.hpp"

namespace gs::import::test_util {
namespace fs = std::filesystem;

// A small native session plus IMU and wheel samples over its span (the box
// session has neither).
struct Recording {
  io::Session session;
  std::vector<io::ImuSample> imu;
  std::vector<io::WheelSample> wheel;
};

inline Recording make_recording(const fs::path& dir, int scans = 3) {
  Recording r;
  r.session = io::open_session(gs::testing::write_box_session(dir, scans));
  const double t0 = r.session.stamps.front(), t1 = r.session.stamps.back() + 0.1;
  for (int k = 0; t0 + 0.01 * k < t1; ++k) {
    const double t = t0 + 0.01 * k;
    r.imu.push_back({t, Eigen::Vector3d(0.001 * k, -0.002, 0.1), Eigen::Vector3d(0.3, 0.01 * k, 9.81)});
    if (k % 2 == 0) r.wheel.push_back({t, 3.0 + 0.01 * k});
  }
  return r;
}

// The imported session holds the same points, stamps and motion.
inline void expect_same_session(const Recording& r, const fs::path& imported, bool has_wheel = true) {
  const io::Session s = io::open_session(imported);
  ASSERT_EQ(s.size(), r.session.size());
  for (size_t i = 0; i < s.size(); ++i) {
    EXPECT_NEAR(s.stamps[i], r.session.stamps[i], 2e-6) << "scan " << i;
    const PointCloud a = io::read_scan(r.session, i), b = io::read_scan(s, i);
    ASSERT_EQ(a.size(), b.size()) << "scan " << i;
    ASSERT_TRUE(b.has_time());
    ASSERT_EQ(b.ring.size(), a.size());
    ASSERT_EQ(b.intensity.size(), a.size());
    for (size_t k = 0; k < a.size(); ++k) {
      ASSERT_EQ(a.xyz[k], b.xyz[k]) << "scan " << i << " point " << k;
      ASSERT_NEAR(a.time_s[k], b.time_s[k], 2e-6) << "scan " << i << " point " << k;
      ASSERT_EQ(a.ring[k], b.ring[k]);
      ASSERT_EQ(a.intensity[k], b.intensity[k]);
    }
  }
  const auto imu = io::read_imu(s.imu_csv);
  ASSERT_EQ(imu.size(), r.imu.size());
  for (size_t k = 0; k < imu.size(); ++k) {
    EXPECT_NEAR(imu[k].t, r.imu[k].t, 1e-6);
    EXPECT_TRUE(imu[k].gyro.isApprox(r.imu[k].gyro, 1e-9));
    EXPECT_TRUE(imu[k].accel.isApprox(r.imu[k].accel, 1e-9));
  }
  if (!has_wheel) return;
  const auto wheel = io::read_wheel(s.wheel_csv);
  ASSERT_EQ(wheel.size(), r.wheel.size());
  for (size_t k = 0; k < wheel.size(); ++k) {
    EXPECT_NEAR(wheel[k].t, r.wheel[k].t, 1e-6);
    EXPECT_NEAR(wheel[k].v, r.wheel[k].v, 1e-12);
  }
  EXPECT_TRUE(s.meta.has_imu);
  EXPECT_TRUE(s.meta.lidar.point_time);
  EXPECT_EQ(s.meta.lidar.beams, 16);
  EXPECT_NEAR(s.meta.lidar.rate_hz, 10.0, 1e-3);
  EXPECT_NEAR(s.meta.imu_rate_hz, 100.0, 0.1);
}

struct BadBagResult {
  gs::testing::CommandResult run;
  bool out_exists = false;
  bool tmp_left = false;
};

inline BadBagResult run_import(const std::string& args, const fs::path& out) {
  BadBagResult r;
  r.run = gs::testing::run(gs::testing::bin("import").string() + " " + args + " --out " + out.string() +
                           " --log-level error 2>&1");
  r.out_exists = fs::exists(out);
  for (const auto& e : fs::directory_iterator(out.parent_path()))
    if (e.path().filename().string().rfind(out.filename().string() + ".tmp.", 0) == 0) r.tmp_left = true;
  return r;
}

inline void expect_bad_bag(const BadBagResult& r, const fs::path& bag, const std::string& problem) {
  EXPECT_EQ(r.run.exit_code, 3) << r.run.out;
  EXPECT_NE(r.run.out.find(bag.string()), std::string::npos) << r.run.out;
  EXPECT_NE(r.run.out.find(problem), std::string::npos) << r.run.out;
  EXPECT_FALSE(r.out_exists);
  EXPECT_FALSE(r.tmp_left);
}

}  // namespace gs::import::test_util
