// Tests of groundslam-simulate (issue 3): geometry, the sensor's errors,
// motion distortion, IMU consistency, determinism, presets.
#include <gtest/gtest.h>
#include <omp.h>

#include <cmath>
#include <map>
#include <random>
#include <set>

#include "io/session.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/geometry.hpp"
#include "pipeline/log.hpp"
#include "stages/simulate/simulate.hpp"
#include "tests/testing.hpp"

namespace gs::sim {
namespace {

constexpr double kDeg = M_PI / 180.0;

// garage-small with every error off: exact geometry.
SimulateConfig exact_config() {
  SimulateConfig c = preset_config("garage-small");
  c.sensor.columns = 360;
  c.errors.range_noise_m = 0.0;
  c.errors.angle_noise_deg = 0.0;
  c.errors.range_bias = false;
  c.errors.elevation_error = false;
  return c;
}

// A static sensor over an infinite-looking flat floor (top face at z = 0).
Site flat_floor_site() {
  Site site;
  site.scene = Scene({make_aabb({-500, -500, -1}, {500, 500, 0}, 0.4)}, 20.0);
  site.motion = Motion({Eigen::Vector3d::Zero()}, 1.0);
  site.level_floor_z_m = {0.0};
  return site;
}

SimulateConfig static_config() {
  SimulateConfig c;
  c.sensor.beams = 8;
  c.sensor.fov_up_deg = -2.0;
  c.sensor.fov_down_deg = -16.0;
  c.sensor.columns = 90;
  c.sensor.max_range_m = 200.0;
  c.errors.range_noise_m = 0.0;
  c.errors.dropout_grazing = 0.0;
  c.errors.range_bias = false;
  c.errors.elevation_error = false;
  return c;
}

// Quiet progress output in the tests.
const bool kQuiet = [] {
  log::set_level(LogLevel::warn);
  return true;
}();

TEST(Scene, GridCastMatchesBruteForce) {
  const Site site = build_site(preset_config("garage-small"));
  std::vector<Scene> singles;
  for (const Box& b : site.scene.boxes()) singles.emplace_back(std::vector<Box>{b});
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int i = 0; i < 300; ++i) {
    const Eigen::Vector3d o(30 + 25 * u(rng), 20 + 15 * u(rng), 1.0 + 0.5 * u(rng));
    const Eigen::Vector3d d = Eigen::Vector3d(u(rng), u(rng), 0.5 * u(rng)).normalized();
    double brute = 1e9;
    for (const Scene& s : singles) {
      Hit h;
      if (s.cast(o, d, 150.0, &h)) brute = std::min(brute, h.range_m);
    }
    Hit hit;
    const bool found = site.scene.cast(o, d, 150.0, &hit);
    ASSERT_EQ(found, brute < 1e9) << "ray " << i;
    if (found) {
      EXPECT_NEAR(hit.range_m, brute, 1e-9) << "ray " << i;
    }
  }
}

// Bias and noise off: every point, placed with the pose at its own firing
// time, lies on a surface of the scene.
TEST(Simulate, PointsLieOnTheSurfacesTheyHit) {
  const SimulateConfig c = exact_config();
  const Site site = build_site(c);
  const std::vector<double> stamps = scan_stamps(c, site.motion);
  const Eigen::Isometry3d T_bl = T_base_lidar(c);
  for (size_t i : {size_t{0}, size_t{60}, stamps.size() / 2, stamps.size() - 1}) {
    const PointCloud scan = simulate_scan(c, site, stamps[i], scan_seed(c.seed, i));
    ASSERT_GT(scan.size(), 1000u);
    double worst = 0.0;
    for (size_t k = 0; k < scan.size(); ++k) {
      const Eigen::Isometry3d T = site.motion.T_site_base(stamps[i] + scan.time_s[k]) * T_bl;
      worst = std::max(worst, site.scene.distance_to_surface(T * scan.xyz[k].cast<double>()));
    }
    EXPECT_LT(worst, 1e-4) << "scan " << i;
  }
}

// Compensating a raw scan with the true motion gives the undistorted scan:
// each point, moved from its firing pose into the stamp's LiDAR frame,
// lies on the surfaces seen from the stamp's pose within 1 mm; left raw, it
// does not.
TEST(Simulate, CompensatingWithTrueMotionUndistorts) {
  SimulateConfig c = exact_config();
  const Site site = build_site(c);
  const std::vector<double> stamps = scan_stamps(c, site.motion);
  const Eigen::Isometry3d T_bl = T_base_lidar(c);
  const size_t i = 60;  // cruising
  ASSERT_GT(site.motion.derivative(stamps[i], 1).norm(), 2.0);
  const PointCloud raw = simulate_scan(c, site, stamps[i], scan_seed(c.seed, i));
  const Eigen::Isometry3d T_site_lidar = site.motion.T_site_base(stamps[i]) * T_bl;
  double worst_compensated = 0.0, worst_raw = 0.0;
  for (size_t k = 0; k < raw.size(); ++k) {
    const Eigen::Isometry3d T_fire = site.motion.T_site_base(stamps[i] + raw.time_s[k]) * T_bl;
    const Eigen::Vector3d p = raw.xyz[k].cast<double>();
    const Eigen::Vector3d p_stamp = T_site_lidar.inverse() * T_fire * p;  // the deskewed point
    worst_compensated = std::max(worst_compensated, site.scene.distance_to_surface(T_site_lidar * p_stamp));
    worst_raw = std::max(worst_raw, site.scene.distance_to_surface(T_site_lidar * p));
  }
  EXPECT_LT(worst_compensated, 1e-3);
  EXPECT_GT(worst_raw, 0.1);

  // The same through gs::interpolate between the ground-truth poses of a
  // scan's stamp and the next, on a stretch of constant velocity.
  c.sensor.columns = 120;
  const Eigen::Isometry3d T_next = site.motion.T_site_base(stamps[i + 1]) * T_bl;
  const PointCloud scan = simulate_scan(c, site, stamps[i], scan_seed(c.seed, i));
  const double accel = site.motion.derivative(stamps[i] + 0.05, 2).norm();
  if (accel < 0.05) {
    for (size_t k = 0; k < scan.size(); ++k) {
      const Eigen::Isometry3d T_fire = interpolate(T_site_lidar, T_next, scan.time_s[k] / 0.1);
      EXPECT_LT(site.scene.distance_to_surface(T_fire * scan.xyz[k].cast<double>()), 1e-3);
    }
  }
}

// Bias on: every floor point is displaced along its ray by the configured law.
TEST(Simulate, RangeBiasFollowsTheConfiguredLaw) {
  const Site site = flat_floor_site();
  const double h = 1.8;  // LiDAR height above the floor
  for (const std::string law : {"quadratic", "linear", "cosine"})
    for (double sign : {1.0, -1.0}) {
      SimulateConfig c = static_config();
      c.errors.range_bias = true;
      c.errors.bias_law = law;
      c.errors.bias_sign = sign;
      const std::vector<double> el = nominal_elevations_deg(c.sensor);
      const PointCloud scan = simulate_scan(c, site, 0.0, 1);
      ASSERT_EQ(scan.size(), static_cast<size_t>(c.sensor.beams * c.sensor.columns));
      for (size_t k = 0; k < scan.size(); ++k) {
        const double down = -el[scan.ring[k]] * kDeg;  // angle below horizontal
        const double r_true = h / std::sin(down);
        const double alpha = M_PI / 2 - down;          // incidence from the floor's normal
        const double x = alpha / (M_PI / 2);
        const double g = law == "linear" ? x : law == "quadratic" ? x * x : 1.0 - std::cos(alpha);
        const double bias = sign * 0.2 * g;
        EXPECT_NEAR(scan.xyz[k].cast<double>().norm(), r_true + bias, 1e-4);
        // Below (or above) the floor by the bias' vertical part.
        EXPECT_NEAR(scan.xyz[k].z() + h, -bias * std::sin(down), 1e-4);
      }
    }
  // The default: at most 0.2 m, reached at grazing incidence.
  const ErrorsConfig defaults;
  EXPECT_TRUE(defaults.range_bias);
  EXPECT_NEAR(range_bias_m(defaults, M_PI / 2), 0.2, 1e-12);
  EXPECT_NEAR(range_bias_m(defaults, 0.0), 0.0, 1e-12);
}

// Elevation error on: the floor seen from a static sensor bends by
// Δz = h + r·sin θ_reported with r = h / sin(−θ_true).
TEST(Simulate, ElevationErrorBendsTheFloorAsPredicted) {
  const Site site = flat_floor_site();
  const double h = 1.8;
  SimulateConfig c = static_config();
  c.errors.elevation_error = true;
  c.errors.elevation_spread_deg = 0.0;  // common offset only
  const std::vector<double> nominal = nominal_elevations_deg(c.sensor);
  const PointCloud scan = simulate_scan(c, site, 0.0, 1);
  ASSERT_FALSE(scan.empty());
  for (size_t k = 0; k < scan.size(); ++k) {
    const double theta_n = nominal[scan.ring[k]] * kDeg, theta_t = theta_n - 0.2 * kDeg;
    const double r = h / std::sin(-theta_t);
    EXPECT_NEAR(scan.xyz[k].z() + h, h + r * std::sin(theta_n), 1e-4);
  }
  // The far ring (−2°): about 0.16 m up, a bowl.
  const size_t far = 0;
  for (size_t k = 0; k < scan.size(); ++k)
    if (scan.ring[k] == c.sensor.beams - 1) {
      EXPECT_NEAR(scan.xyz[k].z() + h, h * (1.0 - std::sin(2.0 * kDeg) / std::sin(2.2 * kDeg)), 1e-4);
      EXPECT_GT(scan.xyz[k].z() + h, 0.15);
      (void)far;
      break;
    }

  // With the per-beam spread: each ring bends by its own true angle; the
  // spread is seeded and of the configured size.
  SimulateConfig s = preset_config("garage");
  const std::vector<double> n = nominal_elevations_deg(s.sensor), t = true_elevations_deg(s);
  double mean = 0.0, var = 0.0;
  for (size_t b = 0; b < n.size(); ++b) mean += (t[b] - n[b]) / n.size();
  for (size_t b = 0; b < n.size(); ++b) var += std::pow(t[b] - n[b] - mean, 2) / (n.size() - 1);
  EXPECT_NEAR(mean, -0.2, 0.03);
  EXPECT_NEAR(std::sqrt(var), 0.05, 0.02);
  EXPECT_EQ(t, true_elevations_deg(s));
  c.errors.elevation_spread_deg = 0.05;
  const std::vector<double> tt = true_elevations_deg(c);
  const PointCloud spread = simulate_scan(c, site, 0.0, 1);
  for (size_t k = 0; k < spread.size(); ++k) {
    const double theta_n = nominal[spread.ring[k]] * kDeg, theta_t = tt[spread.ring[k]] * kDeg;
    EXPECT_NEAR(spread.xyz[k].z() + h, h + h / std::sin(-theta_t) * std::sin(theta_n), 1e-4);
  }
}

// Integrating the noise-free IMU from the true initial state reproduces the trajectory.
TEST(Simulate, NoiseFreeImuIntegratesToTheTrajectory) {
  SimulateConfig c = preset_config("garage-small");
  c.imu.gyro_noise = c.imu.accel_noise = c.imu.gyro_bias = c.imu.accel_bias = 0.0;
  const Site site = build_site(c);
  const std::vector<io::ImuSample> imu = simulate_imu(c, site.motion);
  const Eigen::Isometry3d T_bi = T_base_imu(c);
  auto truth = [&](double t, Eigen::Vector3d* v_site) {
    const MotionState s = site.motion.state(t);
    *v_site = s.v_site + s.T_site_base.linear() * s.omega_base.cross(T_bi.translation());
    return Eigen::Isometry3d(s.T_site_base * T_bi);
  };
  Eigen::Vector3d v;
  const Eigen::Isometry3d T0 = truth(imu.front().t, &v);
  Eigen::Matrix3d R = T0.linear();
  Eigen::Vector3d p = T0.translation();
  const Eigen::Vector3d g(0, 0, -kGravity);
  double worst_p = 0.0, worst_r = 0.0;
  for (size_t k = 0; k + 1 < imu.size(); ++k) {
    const double dt = imu[k + 1].t - imu[k].t;
    const Eigen::Vector3d a0 = R * imu[k].accel + g;
    const Eigen::Matrix3d R1 = R * so3_exp(0.5 * (imu[k].gyro + imu[k + 1].gyro) * dt);
    const Eigen::Vector3d a1 = R1 * imu[k + 1].accel + g;
    const Eigen::Vector3d v1 = v + 0.5 * (a0 + a1) * dt;
    p += 0.5 * (v + v1) * dt;
    v = v1;
    R = R1;
    Eigen::Vector3d v_true;
    const Eigen::Isometry3d T = truth(imu[k + 1].t, &v_true);
    worst_p = std::max(worst_p, (p - T.translation()).norm());
    worst_r = std::max(worst_r, rotation_angle(T.linear().transpose() * R));
  }
  EXPECT_GT(site.motion.t_end() - site.motion.t_begin(), 20.0);
  EXPECT_LT(worst_p, 0.05);
  EXPECT_LT(worst_r, 0.05 * kDeg);
  // At rest the accelerometer reads +g up.
  EXPECT_NEAR(imu.front().accel.norm(), kGravity, 1e-9);
}

SimulateConfig tiny_config() {
  SimulateConfig c = preset_config("garage-small");
  c.trajectory.max_scans = 6;
  c.sensor.columns = 180;
  return c;
}

std::map<std::string, std::string> hashes(const std::filesystem::path& dir) {
  std::map<std::string, std::string> h;
  for (const auto& e : std::filesystem::recursive_directory_iterator(dir))
    if (e.is_regular_file()) h[std::filesystem::relative(e.path(), dir).string()] = hash_file(e.path());
  return h;
}

TEST(Simulate, SameSeedSameBytesWhateverTheThreads) {
  testing::TempDir tmp;
  const SimulateConfig c = tiny_config();
  const int threads = omp_get_max_threads();
  omp_set_num_threads(1);
  simulate_session(c, tmp / "a", "garage-small");
  omp_set_num_threads(2);
  simulate_session(c, tmp / "b", "garage-small");
  omp_set_num_threads(threads);
  const auto a = hashes(tmp / "a"), b = hashes(tmp / "b");
  EXPECT_GE(a.size(), 6u + 7u);
  EXPECT_EQ(a, b);
  SimulateConfig other = c;
  other.seed = 2;
  simulate_session(other, tmp / "c", "garage-small");
  EXPECT_NE(hashes(tmp / "c").at("lidar/000000.pcd"), a.at("lidar/000000.pcd"));
}

TEST(Simulate, WritesAReadableSessionAndRefusesForeignFolders) {
  testing::TempDir tmp;
  const SimulateConfig c = tiny_config();
  const SimulateResult r = simulate_session(c, tmp / "s", "garage-small");
  EXPECT_EQ(r.scans, 6u);
  const io::Session s = io::open_session(tmp / "s");
  ASSERT_EQ(s.size(), 6u);
  const PointCloud scan = io::read_scan(s, 0);
  EXPECT_TRUE(scan.has_time());
  EXPECT_EQ(scan.ring.size(), scan.size());
  const io::Trajectory gt = io::read_ground_truth(s);
  ASSERT_EQ(gt.size(), 6u);
  // World = the first scan's LiDAR frame (mounted level): the first pose is the identity.
  EXPECT_LT((gt[0].T.matrix() - Eigen::Matrix4d::Identity()).norm(), 1e-9);
  ASSERT_EQ(s.meta.levels.size(), 2u);
  EXPECT_NEAR(s.meta.levels[0].floor_z_m, -1.8, 1e-9);
  EXPECT_NEAR(s.meta.levels[1].floor_z_m, -4.8, 1e-9);
  EXPECT_EQ(io::read_scan_levels(s), std::vector<int>(6, 0));
  // Rerunning over our own output is fine; a foreign folder is refused.
  EXPECT_NO_THROW(simulate_session(c, tmp / "s", "garage-small"));
  std::filesystem::create_directories(tmp / "foreign");
  write_file_atomic(tmp / "foreign" / "notes.txt", "mine\n");
  EXPECT_THROW(simulate_session(c, tmp / "foreign", "garage-small"), ConfigError);
}

// The presets as specified (configs and routes only: nothing big is simulated).
TEST(Simulate, PresetsHaveTheSpecifiedSizes) {
  struct Expect {
    std::string name;
    size_t min_scans, max_scans;
    int beams;
  };
  for (const Expect& e : {Expect{"garage", 2500, 4000, 64}, Expect{"garage-demo", 600, 1000, 32},
                          Expect{"garage-small", 200, 300, 16}, Expect{"campus", 600, 4000, 40}}) {
    const SimulateConfig c = preset_config(e.name);
    const Site site = build_site(c);
    const size_t scans = scan_stamps(c, site.motion).size();
    EXPECT_GE(scans, e.min_scans) << e.name;
    EXPECT_LE(scans, e.max_scans) << e.name;
    EXPECT_EQ(c.sensor.beams, e.beams) << e.name;
    EXPECT_TRUE(c.errors.range_bias && c.errors.elevation_error) << e.name;
    if (e.name.rfind("garage", 0) == 0) {
      EXPECT_GE(site.level_floor_z_m.size(), e.name == "garage-small" ? 2u : 3u) << e.name;
      // Every level is driven, and ramps between them.
      std::set<int> levels;
      for (double t : scan_stamps(c, site.motion)) levels.insert(level_at(site, t));
      EXPECT_EQ(levels.size(), site.level_floor_z_m.size() + 1) << e.name;
    }
  }
  const SimulateConfig g = preset_config("garage");
  EXPECT_EQ(g.sensor.columns, 1800);
  EXPECT_NEAR(nominal_elevations_deg(g.sensor).front(), -24.8, 1e-9);
  EXPECT_NEAR(nominal_elevations_deg(g.sensor).back(), 2.0, 1e-9);
  EXPECT_THROW(preset_config("nope"), ConfigError);
}

}  // namespace
}  // namespace gs::sim
