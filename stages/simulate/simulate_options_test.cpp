// Tests of the simulator's scenario options (issue 14): each option changes
// what it claims, and with every option at its default the presets are the
// same bytes as before the options existed.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <set>

#include "io/pcd.hpp"
#include "io/point_time.hpp"
#include "pipeline/motion.hpp"
#include "io/session.hpp"
#include "pipeline/files.hpp"
#include "pipeline/geometry.hpp"
#include "pipeline/log.hpp"
#include "stages/simulate/simulate.hpp"
#include "tests/testing.hpp"

namespace gs::sim {
namespace {

constexpr double kDeg = M_PI / 180.0;

const bool kQuiet = [] {
  log::set_level(LogLevel::warn);
  return true;
}();

// XXH3 of "relpath hash" lines over a session's files, sorted (hidden files
// left out): one figure per preset.
std::string manifest_hash(const std::filesystem::path& dir, std::string* listing) {
  std::vector<std::string> files;
  for (const auto& e : std::filesystem::recursive_directory_iterator(dir))
    if (e.is_regular_file() && e.path().filename().string().front() != '.')
      files.push_back(std::filesystem::relative(e.path(), dir).string());
  std::sort(files.begin(), files.end());
  for (const std::string& f : files) *listing += f + " " + hash_file(dir / f) + "\n";
  return hash_bytes(listing->data(), listing->size());
}

// The presets' first 3 scans, IMU, wheel and truth, as written by the
// simulator before any scenario option existed (hashes taken with that binary:
// groundslam-simulate --preset P --seed 1 --set trajectory.max_scans=3).
TEST(SimulateOptions, DefaultsKeepThePresetsBytes) {
#ifdef __clang__
  GTEST_SKIP() << "the hashes are of gcc's build; clang's floating point gives other bytes (make sanitize)";
#endif
  const std::map<std::string, std::string> expected = {
      {"garage", "f437d3ad00a13568"},
      {"garage-demo", "5d657ed4c91cc0e5"},
      {"garage-small", "abd7ef9c52648cf6"},
      {"campus", "eb3ef2a27ee513fe"}};
  testing::TempDir tmp;
  for (const auto& [preset, hash] : expected) {
    SimulateConfig c = preset_config(preset);
    c.trajectory.max_scans = 3;
    simulate_session(c, tmp / preset, preset);
    std::string listing;
    EXPECT_EQ(manifest_hash(tmp / preset, &listing), hash) << preset << ":\n" << listing;
  }
}

TEST(SimulateOptions, StartMovingGivesCruiseSpeedAtTheFirstImuSample) {
  SimulateConfig c = preset_config("garage-small");
  c.trajectory.start_still_s = 0.0;
  const Site site = build_site(c);
  const std::vector<io::ImuSample> imu = simulate_imu(c, site.motion);
  const double v0 = site.motion.derivative(imu.front().t, 1).norm();
  EXPECT_GT(v0, 1.0);
  EXPECT_NEAR(v0, c.trajectory.speed_mps, 0.5);
  // The default starts at rest.
  const Site still = build_site(preset_config("garage-small"));
  EXPECT_LT(still.motion.derivative(still.motion.t_begin(), 1).norm(), 1e-6);
}

TEST(SimulateOptions, StopsHoldTheVehicleAtRestOnTheWay) {
  SimulateConfig c = preset_config("garage-demo");
  c.trajectory.stops = 2;
  c.trajectory.stop_s = 6.0;
  const Site site = build_site(c);
  // Rest intervals strictly inside the drive (not the start or the end).
  std::vector<double> rests;
  double rest_begin = -1;
  const double t0 = site.motion.t_begin() + c.trajectory.still_s + 5.0, t1 = site.motion.t_end() - c.trajectory.still_s - 5.0;
  for (double t = t0; t < t1; t += 0.05) {
    const bool at_rest = site.motion.derivative(t, 1).norm() < 0.01;
    if (at_rest && rest_begin < 0) rest_begin = t;
    if (!at_rest && rest_begin >= 0) rests.push_back(t - rest_begin), rest_begin = -1;
  }
  ASSERT_EQ(rests.size(), 2u);
  for (double r : rests) EXPECT_GT(r, 4.0);
  EXPECT_GT(site.motion.t_end(), build_site(preset_config("garage-demo")).motion.t_end() + 12.0);
}

// A vehicle at rest for 100 s: the IMU reads its errors alone.
Motion at_rest(double seconds) {
  return Motion(std::vector<Eigen::Vector3d>(static_cast<size_t>(seconds) + 3, Eigen::Vector3d::Zero()), 1.0);
}

double rms(const std::vector<double>& x, bool remove_mean) {
  double mean = 0.0;
  if (remove_mean) {
    for (double v : x) mean += v;
    mean /= static_cast<double>(x.size());
  }
  double s = 0.0;
  for (double v : x) s += (v - mean) * (v - mean);
  return std::sqrt(s / static_cast<double>(x.size()));
}

TEST(SimulateOptions, EachImuGradesSampleNoiseMatchesItsDensity) {
  struct Grade {
    const char* name;
    double gyro_density, accel_density;  // datasheet values in simulate.cpp
  };
  for (const Grade& g : {Grade{"tactical", 3.6e-5, 1.1e-4}, Grade{"industrial", 1.2e-4, 6e-4},
                         Grade{"consumer", 5e-4, 2.5e-3}}) {
    SimulateConfig c;
    c.imu.grade = g.name;
    c.imu.rate_hz = 200.0;
    const std::vector<io::ImuSample> imu = simulate_imu(c, at_rest(10.0));
    ASSERT_GE(imu.size(), 2000u);
    for (int axis = 0; axis < 3; ++axis) {
      std::vector<double> gyro, accel;
      for (const io::ImuSample& s : imu) gyro.push_back(s.gyro[axis]), accel.push_back(s.accel[axis]);
      // Per-sample σ = density·√rate; the bias walk over 10 s is far below it.
      EXPECT_NEAR(rms(gyro, true) / (g.gyro_density * std::sqrt(c.imu.rate_hz)), 1.0, 0.2) << g.name << " gyro " << axis;
      EXPECT_NEAR(rms(accel, true) / (g.accel_density * std::sqrt(c.imu.rate_hz)), 1.0, 0.2) << g.name << " accel " << axis;
    }
  }
  SimulateConfig ideal;
  ideal.imu.grade = "ideal";
  const std::vector<io::ImuSample> imu = simulate_imu(ideal, at_rest(2.0));
  EXPECT_LT(imu.back().gyro.norm(), 1e-12);
  EXPECT_NEAR(imu.back().accel.z(), kGravity, 1e-9);  // mounted level about x, z up
}

TEST(SimulateOptions, BiasRandomWalkGrowsAsTheSquareRootOfTime) {
  std::vector<double> at_10s, at_40s;
  const double walk = 1e-4;  // [rad/s/√s]
  const Motion rest = at_rest(41.0);
  for (int seed = 1; seed <= 60; ++seed) {
    SimulateConfig c;
    c.seed = seed;
    c.imu.gyro_noise = c.imu.gyro_bias = 0.0;
    c.imu.gyro_bias_walk = walk;
    const std::vector<io::ImuSample> imu = simulate_imu(c, rest);
    for (int axis = 0; axis < 3; ++axis) at_10s.push_back(imu[1000].gyro[axis]), at_40s.push_back(imu[4000].gyro[axis]);
  }
  // 180 draws each: the RMS is known to about 5 %.
  EXPECT_NEAR(rms(at_10s, false) / (walk * std::sqrt(10.0)), 1.0, 0.15);
  EXPECT_NEAR(rms(at_40s, false) / (walk * std::sqrt(40.0)), 1.0, 0.15);
  EXPECT_NEAR(rms(at_40s, false) / rms(at_10s, false), 2.0, 0.3);
}

TEST(SimulateOptions, TimeOffsetShiftsTheImuAgainstTheTrueMotion) {
  SimulateConfig c = preset_config("garage-small");
  const Site site = build_site(c);
  const std::vector<io::ImuSample> a = simulate_imu(c, site.motion);
  c.imu.time_offset_s = 0.037;
  const std::vector<io::ImuSample> b = simulate_imu(c, site.motion);
  ASSERT_EQ(a.size(), b.size());
  for (size_t k = 0; k < a.size(); k += 97) {
    EXPECT_NEAR(b[k].t - a[k].t, 0.037, 1e-12);
    EXPECT_EQ(a[k].gyro, b[k].gyro);  // the same truth and noise, stamped later
  }
}

TEST(SimulateOptions, ScaleFactorAndMisalignmentBendTheReadings) {
  SimulateConfig c;
  c.imu.gyro_noise = c.imu.accel_noise = c.imu.gyro_bias = c.imu.accel_bias = 0.0;
  c.imu.mount_rpy_deg = {0.0, 0.0, 0.0};
  c.imu.scale_factor_sigma = 0.01;
  c.imu.misalignment_sigma_deg = 0.5;
  const std::vector<io::ImuSample> imu = simulate_imu(c, at_rest(2.0));
  // At rest the accelerometer reads (I + S + M)·(0, 0, g): x and y pick up g·misalignment.
  const Eigen::Vector3d f = imu.back().accel;
  EXPECT_GT(std::hypot(f.x(), f.y()), 1e-4 * kGravity);
  EXPECT_LT(std::hypot(f.x(), f.y()), 0.05 * kGravity);
  EXPECT_GT(std::abs(f.z() - kGravity), 1e-6);
}

TEST(SimulateOptions, PointTimeFalseWritesScansWithoutT) {
  testing::TempDir tmp;
  SimulateConfig c = preset_config("garage-small");
  c.trajectory.max_scans = 2;
  c.sensor.columns = 180;
  c.sensor.point_time = false;
  simulate_session(c, tmp / "s", "garage-small");
  const io::Session s = io::open_session(tmp / "s");
  EXPECT_FALSE(s.meta.lidar.point_time);
  const PointCloud scan = io::read_pcd(s.scan_files[0]);
  EXPECT_FALSE(scan.has_time());
  EXPECT_GT(scan.size(), 100u);
  std::ifstream pcd(s.scan_files[0]);
  std::string line;
  while (std::getline(pcd, line) && line.rfind("FIELDS", 0) != 0) {
  }
  EXPECT_EQ(line.find(" t "), std::string::npos) << line;
}

TEST(SimulateOptions, Hdl64LayoutHasTwoBlocks) {
  SensorConfig s;
  s.beams = 64;
  s.layout = "hdl64";
  const std::vector<double> a = nominal_elevations_deg(s);
  ASSERT_EQ(a.size(), 64u);
  EXPECT_NEAR(a.front(), -24.33, 1e-9);
  EXPECT_NEAR(a.back(), 2.0, 1e-9);
  EXPECT_NEAR(a[1] - a[0], 0.5, 1e-9);      // lower block
  EXPECT_NEAR(a[63] - a[62], 1.0 / 3.0, 1e-3);  // upper block
  EXPECT_TRUE(std::is_sorted(a.begin(), a.end()));
}

TEST(SimulateOptions, WheelSlipsAndQuantises) {
  SimulateConfig c = preset_config("garage-small");
  c.wheel.noise_mps = 0.0;
  c.wheel.scale_error = 0.0;
  c.wheel.slip_events = 2;
  c.wheel.quantum_mps = 0.05;
  const Site site = build_site(c);
  const std::vector<io::WheelSample> w = simulate_wheel(c, site.motion);
  int slipping = 0;
  for (const io::WheelSample& s : w) {
    EXPECT_NEAR(s.v / 0.05, std::round(s.v / 0.05), 1e-9);
    const double v = site.motion.derivative(s.t, 1).norm();
    if (v > 1.0 && s.v > 1.2 * v) ++slipping;
  }
  // Two windows of 1.5 s at 100 Hz, most of them moving faster than 1 m/s.
  EXPECT_GT(slipping, 100);
  EXPECT_LE(slipping, 300);
}

// Roll angles of the body over the drive, and the worst mismatch between
// the motion's ω and a central difference of its attitude.
double body_roll_rms(const Site& site, double* worst_rate_error) {
  std::vector<double> roll;
  double worst = 0.0;
  for (double t = site.motion.t_begin() + 1.0; t < site.motion.t_end() - 1.0; t += 0.0137) {
    const MotionState s = site.motion.state(t);
    const Eigen::Matrix3d R = s.T_site_base.linear();
    roll.push_back(std::atan2(R(2, 1), R(2, 2)));
    const double h = 1e-6;
    const Eigen::Matrix3d Ra = site.motion.state(t - h).T_site_base.linear();
    const Eigen::Matrix3d Rb = site.motion.state(t + h).T_site_base.linear();
    worst = std::max(worst, (so3_log(Ra.transpose() * Rb) / (2 * h) - s.omega_base).norm());
  }
  *worst_rate_error = worst;
  return rms(roll, false);
}

TEST(SimulateOptions, VibrationAndSuspensionRollTheBodyWithConsistentRates) {
  SimulateConfig c = preset_config("garage-small");
  double worst = 0.0;
  EXPECT_LT(body_roll_rms(build_site(c), &worst), 1e-12);  // no roll by default
  c.vehicle.vibration_deg = 0.2;
  EXPECT_NEAR(body_roll_rms(build_site(c), &worst) / kDeg, 0.2, 0.04);
  EXPECT_LT(worst, 1e-3);  // rad/s, against vibration rates of ~0.03 rad/s
  // The suspension leans the body out of the turns: more roll, rates still consistent.
  c.vehicle.suspension_deg_per_mps2 = 0.5;
  EXPECT_GT(body_roll_rms(build_site(c), &worst) / kDeg, 0.3);
  EXPECT_LT(worst, 1e-3);
}

// Azimuth time (io::azimuth_times, what read_scan gives raw sweeps without
// `t`) against the simulator's true firing times: every point within one
// column period, both spin directions, a start azimuth that is not 0.
TEST(SimulateOptions, AzimuthTimeMatchesTheFiringTimes) {
  for (const char* spin : {"ccw", "cw"}) {
    SimulateConfig c = preset_config("garage-small");
    c.sensor.spin = spin;
    c.sensor.start_azimuth_deg = 37.0;
    c.sensor.columns = 360;
    const Site site = build_site(c);
    const double stamp = scan_stamps(c, site.motion)[60];
    const PointCloud scan = simulate_scan(c, site, stamp, scan_seed(c.seed, 60));
    io::LidarModel lidar;
    lidar.spin = spin;
    lidar.start_azimuth_deg = 37.0;
    lidar.rate_hz = c.sensor.rate_hz;
    const std::vector<float> t = io::azimuth_times(scan, lidar);
    const double column_s = 1.0 / (c.sensor.columns * c.sensor.rate_hz);
    double worst = 0.0;
    for (size_t k = 0; k < scan.size(); ++k) {
      // A firing at the very start may read as the very end of the sweep (the azimuth wraps).
      const double d = std::abs(double(t[k]) - double(scan.time_s[k]));
      worst = std::max(worst, std::min(d, 1.0 / c.sensor.rate_hz - d));
    }
    EXPECT_LT(worst, column_s) << spin;
    EXPECT_GT(io::azimuth_coverage(scan), 0.9);
  }
}

// A raw sweep written without `t` and read through io::read_scan gets its
// time from the azimuth; compensated with the true motion it matches the
// undistorted scan within 1 cm (left raw, it does not).
TEST(SimulateOptions, RawSweepWithAzimuthTimeCompensatesLikeRecordedTime) {
  testing::TempDir tmp;
  SimulateConfig c = preset_config("garage-small");
  c.sensor.point_time = false;
  c.sensor.columns = 360;
  c.trajectory.max_scans = 61;
  c.errors.range_noise_m = 0.0;  // exact geometry: what is left is the compensation's error
  c.errors.range_bias = c.errors.elevation_error = false;
  simulate_session(c, tmp / "s", "garage-small");
  const io::Session session = io::open_session(tmp / "s");
  io::CloudReadStats stats;
  const PointCloud raw = io::read_scan(session, 60, &stats);
  EXPECT_EQ(stats.point_time, "azimuth");
  ASSERT_TRUE(raw.has_time());
  const Site site = build_site(c);
  const double stamp = session.stamps[60];
  ASSERT_GT(site.motion.derivative(stamp, 1).norm(), 2.0);
  // The true motion over the sweep, as deskew would record it.
  std::vector<double> times;
  std::vector<Eigen::Isometry3d> poses;
  const Eigen::Isometry3d T_bl = T_base_lidar(c);
  for (double t = stamp - 0.05; t < stamp + 0.2; t += 0.005) {
    times.push_back(t);
    poses.push_back(site.motion.T_site_base(t) * T_bl);
  }
  const PointCloud fixed = compensate(raw, SweepMotion::from_poses(times, poses, stamp));
  const Eigen::Isometry3d T_site_lidar = site.motion.T_site_base(stamp) * T_bl;
  std::vector<double> compensated, left_raw;
  for (size_t k = 0; k < raw.size(); ++k) {
    compensated.push_back(site.scene.distance_to_surface(T_site_lidar * fixed.xyz[k].cast<double>()));
    left_raw.push_back(site.scene.distance_to_surface(T_site_lidar * raw.xyz[k].cast<double>()));
  }
  EXPECT_LT(*std::max_element(compensated.begin(), compensated.end()), 0.01);
  EXPECT_GT(*std::max_element(left_raw.begin(), left_raw.end()), 0.1);
}

// The base sits on the surface below it: a ray cast down from 1 m above
// the base hits at 1 m (the spline rounds the ramps' ends by a few cm).
std::vector<double> surface_gaps(const Site& site, const std::vector<double>& stamps, bool off_level_only) {
  std::vector<double> gaps;
  for (double t : stamps) {
    if (off_level_only && level_at(site, t) != -1) continue;
    const Eigen::Vector3d p = site.motion.derivative(t, 0) + Eigen::Vector3d(0, 0, 1.0);
    Hit hit;
    gaps.push_back(site.scene.cast(p, -Eigen::Vector3d::UnitZ(), 5.0, &hit) ? std::abs(hit.range_m - 1.0) : 1e9);
  }
  std::sort(gaps.begin(), gaps.end());
  return gaps;
}

// The fastest turn of the base over the drive, between samples 0.1 s apart
// [deg/s]: a vehicle never turns on the spot (a route that reverses would
// flip the heading by 180° at rest).
double max_turn_rate_deg_s(const Site& site) {
  double worst = 0.0;
  for (double t = site.motion.t_begin(); t + 0.1 < site.motion.t_end(); t += 0.1) {
    const Eigen::Matrix3d Ra = site.motion.T_site_base(t).linear(), Rb = site.motion.T_site_base(t + 0.1).linear();
    worst = std::max(worst, rotation_angle(Ra.transpose() * Rb) / kDeg / 0.1);
  }
  return worst;
}

TEST(SimulateOptions, HelicalGarageTruthLiesOnItsRampAndLevelsAreUneven) {
  SimulateConfig c = preset_config("garage-demo");
  c.world.site = "garage-helix";
  c.world.levels = 3;
  c.world.level_heights_m = {2.9, 3.6};
  const Site site = build_site(c);
  ASSERT_EQ(site.level_floor_z_m.size(), 3u);
  EXPECT_NEAR(site.level_floor_z_m[0] - site.level_floor_z_m[1], 2.9, 1e-9);
  EXPECT_NEAR(site.level_floor_z_m[1] - site.level_floor_z_m[2], 3.6, 1e-9);
  const std::vector<double> stamps = scan_stamps(c, site.motion);
  std::set<int> levels;
  for (double t : stamps) levels.insert(level_at(site, t));
  EXPECT_EQ(levels, (std::set<int>{-1, 0, 1, 2}));
  const std::vector<double> on_helix = surface_gaps(site, stamps, true);
  ASSERT_GT(on_helix.size(), 100u);
  EXPECT_LT(on_helix[on_helix.size() / 2], 0.03);
  EXPECT_LT(on_helix[on_helix.size() * 95 / 100], 0.15);
  // The climb is a continuous curve: the heading turns through more than 360° per pair of levels.
  double turned = 0.0, last = std::nan("");
  for (double t : stamps) {
    if (level_at(site, t) != -1) continue;
    const Eigen::Vector3d v = site.motion.derivative(t, 1);
    const double yaw = std::atan2(v.y(), v.x());
    if (!std::isnan(last)) turned += std::abs(std::remainder(yaw - last, 2 * M_PI));
    last = yaw;
  }
  EXPECT_GT(turned, 4 * 2 * M_PI * 0.9);  // two turns down and two up
  EXPECT_LT(max_turn_rate_deg_s(site), 90.0);
}

TEST(SimulateOptions, WarehouseSplitLevelIsDrivenOnBothFloors) {
  SimulateConfig c = preset_config("garage-demo");
  c.world.site = "warehouse";
  c.world.size_x_m = 70.0;
  const Site site = build_site(c);
  ASSERT_EQ(site.level_floor_z_m.size(), 2u);
  EXPECT_NEAR(site.level_floor_z_m[1] - site.level_floor_z_m[0], 1.2, 1e-9);
  const std::vector<double> stamps = scan_stamps(c, site.motion);
  std::map<int, int> scans_per_level;
  for (double t : stamps) ++scans_per_level[level_at(site, t)];
  EXPECT_GT(scans_per_level[0], 100);
  EXPECT_GT(scans_per_level[1], 100);
  EXPECT_GT(scans_per_level[-1], 5);  // the ramp
  const std::vector<double> gaps = surface_gaps(site, stamps, false);
  EXPECT_LT(gaps[gaps.size() / 2], 0.01);
  EXPECT_LT(gaps[gaps.size() * 95 / 100], 0.1);
  EXPECT_LT(max_turn_rate_deg_s(site), 90.0);
}

}  // namespace
}  // namespace gs::sim
