// ground-fit on synthetic local maps written by the tests: known planes with
// noise of known covariance, outliers, a ramp junction.
#include "stages/ground-fit/ground_fit.hpp"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <cmath>
#include <random>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/pcd.hpp"
#include "pipeline/plane.hpp"
#include "tests/testing.hpp"

namespace gs::ground_fit {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kLidarHeight = 1.8;

// A covariance with σ_r along the ray from the sensor and σ_t across it, as a
// LiDAR's range and angle noise give.
Eigen::Matrix3d ray_covariance(const Eigen::Vector3d& p, double sigma_r, double sigma_t) {
  const Eigen::Vector3d u = p.normalized();
  return sigma_r * sigma_r * u * u.transpose() +
         sigma_t * sigma_t * (Eigen::Matrix3d::Identity() - u * u.transpose());
}

Eigen::Vector3d sample(const Eigen::Matrix3d& cov, std::mt19937& rng) {
  std::normal_distribution<double> g(0.0, 1.0);
  const Eigen::Matrix3d L = cov.llt().matrixL();
  return L * Eigen::Vector3d(g(rng), g(rng), g(rng));
}

// Ground of the synthetic site: flat (z = 0) for x < x_junction, then a ramp
// rising at `slope_deg`.
struct Site {
  double x_junction = 1e9;
  double slope_deg = 0.0;
  double z(double x) const { return x < x_junction ? 0.0 : (x - x_junction) * std::tan(slope_deg * kDeg); }
  double pitch(double x) const { return x < x_junction ? 0.0 : slope_deg * kDeg; }
  // The vehicle's base on the ground at x (pitched with the ground under its rear axle),
  // and the LiDAR kLidarHeight above it.
  Eigen::Isometry3d T_world_lidar(double x) const {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(x, 0, z(x));
    T.linear() = Eigen::AngleAxisd(-pitch(x), Eigen::Vector3d::UnitY()).toRotationMatrix();
    Eigen::Isometry3d T_base_lidar = Eigen::Isometry3d::Identity();
    T_base_lidar.translation().z() = kLidarHeight;
    return T * T_base_lidar;
  }
};

// The local map of the key-frame at x_kf: ground every 0.1 m over ±15 m × ±5 m,
// boxes and clutter above it, noise drawn from each point's covariance.
LocalMap make_local_map(const Site& site, double x_kf, std::mt19937& rng, double outlier_fraction = 0.1) {
  const Eigen::Isometry3d T_kf_world = site.T_world_lidar(x_kf).inverse();
  LocalMap map;
  std::uniform_real_distribution<double> u(0.0, 1.0);
  auto add = [&](const Eigen::Vector3d& p_world) {
    const Eigen::Vector3d p = T_kf_world * p_world;
    const Eigen::Matrix3d cov = ray_covariance(p, 0.02, 0.003 * p.norm() + 0.002);
    map.points.push_back(p + sample(cov, rng));
    map.covariances.push_back(cov);
  };
  for (double x = x_kf - 15; x <= x_kf + 15; x += 0.1)
    for (double y = -5; y <= 5; y += 0.1) {
      add({x, y, site.z(x)});
      if (u(rng) < outlier_fraction) add({x, y, site.z(x) + 0.05 + 2.0 * u(rng)});  // clutter above
    }
  for (double x = x_kf - 3; x <= x_kf + 3; x += 0.1)  // a wall 2.5 m to the left
    for (double z = 0; z < 3; z += 0.1) add({x, 2.5, site.z(x) + z});
  return map;
}

std::vector<Eigen::Isometry3d> path_poses(const Site& site, double x0, double x1, double step) {
  std::vector<Eigen::Isometry3d> poses;
  for (double x = x0; x <= x1 + 1e-9; x += step) poses.push_back(site.T_world_lidar(x));
  return poses;
}

Eigen::Isometry3d lidar_base() {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation().z() = -kLidarHeight;
  return T;
}

GroundFit fit_at(const Site& site, double x_kf, std::mt19937& rng, const GroundFitConfig& config = {}) {
  const LocalMap map = make_local_map(site, x_kf, rng);
  const std::vector<Eigen::Isometry3d> poses = path_poses(site, x_kf - 20, x_kf + 20, 0.25);
  int sample = 0;
  const std::vector<PathSample> path = path_near(poses, 80, lidar_base(), config, &sample);
  return fit_keyframe(map, path, sample, config, 7);
}

TEST(GroundFit, PathNearIsInTheKeyframeFrame) {
  const Site site;
  const std::vector<Eigen::Isometry3d> poses = path_poses(site, 0, 40, 0.25);
  GroundFitConfig config;
  int sample = -1;
  const std::vector<PathSample> path = path_near(poses, 80, lidar_base(), config, &sample);
  ASSERT_GE(sample, 0);
  EXPECT_EQ(path.size(), 41u);  // ±10 m at 0.5 m
  EXPECT_LT((path[size_t(sample)].contact - Eigen::Vector3d(0, 0, -kLidarHeight)).norm(), 1e-9);
  EXPECT_LT((path.back().contact - Eigen::Vector3d(10, 0, -kLidarHeight)).norm(), 1e-9);
}

TEST(GroundFit, RecoversAFlatFloorUnderClutter) {
  std::mt19937 rng(1);
  const GroundFit fit = fit_at(Site{}, 0.0, rng);
  ASSERT_TRUE(fit.accepted) << fit.reason;
  EXPECT_EQ(fit.region, GroundRegion::kPath);  // the paper's region where it has the points
  EXPECT_LT((fit.cp_lidar - Eigen::Vector3d(0, 0, -kLidarHeight)).norm(), 0.005);
  EXPECT_GT(fit.inliers, 1000);
  EXPECT_LT(fit.contact_distance_m, 0.01);
  EXPECT_LT(fit.residuals.rms_m, 0.03);
  // The segmentation keeps the strip near the path: no wall, little clutter.
  EXPECT_LT(fit.candidates, 0.35 * 30 * 10 * 100);
}

// Eq. (13) against Monte Carlo: the same plane, the same point covariances,
// fresh noise each trial; the sample covariance of Π agrees with Σ_Π within
// a factor of 2 in every direction.
TEST(GroundFit, CovarianceAgreesWithMonteCarlo) {
  std::mt19937 rng(2);
  const HessePlane truth{Eigen::Vector3d(0.03, -0.02, -1).normalized(), 1.7};
  const Eigen::Vector3d cp_true = cp_from_hesse(truth);
  const Eigen::Vector3d u = truth.n.unitOrthogonal(), w = truth.n.cross(u);
  std::uniform_real_distribution<double> along(-10, 10), across(-1.5, 1.5);
  std::vector<Eigen::Vector3d> clean;
  std::vector<Eigen::Matrix3d> covs;
  for (int i = 0; i < 800; ++i) {
    const Eigen::Vector3d p = cp_true + along(rng) * u + across(rng) * w;
    clean.push_back(p);
    covs.push_back(ray_covariance(p, 0.03, 0.004 * p.norm()));
  }
  const int trials = 400;
  std::vector<Eigen::Vector3d> estimates;
  Eigen::Matrix3d predicted = Eigen::Matrix3d::Zero();
  for (int t = 0; t < trials; ++t) {
    std::vector<Eigen::Vector3d> noisy = clean;
    for (size_t i = 0; i < noisy.size(); ++i) noisy[i] += sample(covs[i], rng);
    const Eigen::Vector3d cp0 = cp_true + Eigen::Vector3d(0.02, 0.02, -0.03);  // a rough RANSAC start
    const WeightedFit fit = fit_cp_plane(noisy, covs, cp0, 20, 1e-10);
    ASSERT_TRUE(fit.converged);
    estimates.push_back(fit.cp);
    predicted += fit.cov / trials;
  }
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& e : estimates) mean += e / trials;
  Eigen::Matrix3d mc = Eigen::Matrix3d::Zero();
  for (const auto& e : estimates) mc += (e - mean) * (e - mean).transpose() / (trials - 1);
  EXPECT_LT((mean - cp_true).norm(), 3 * std::sqrt(predicted.trace() / trials) + 1e-6);
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(predicted);
  for (int k = 0; k < 3; ++k) {
    const Eigen::Vector3d e = es.eigenvectors().col(k);
    const double ratio = e.dot(mc * e) / e.dot(predicted * e);
    EXPECT_GT(ratio, 0.5) << "direction " << e.transpose();
    EXPECT_LT(ratio, 2.0) << "direction " << e.transpose();
  }
}

TEST(GroundFit, RansacIgnoresOutliers) {
  std::mt19937 rng(3);
  LocalMap map;
  std::uniform_real_distribution<double> x(-10, 10), y(-1.5, 1.5), z(-0.3, 0.3);
  const int n_plane = 1000, n_out = 600;
  for (int i = 0; i < n_plane; ++i) map.points.push_back({x(rng), y(rng), -kLidarHeight});
  for (int i = 0; i < n_out; ++i) map.points.push_back({x(rng), y(rng), -kLidarHeight + z(rng)});
  map.covariances.assign(map.points.size(), Eigen::Matrix3d::Identity() * 1e-4);
  std::vector<int> all(map.points.size());
  for (size_t i = 0; i < all.size(); ++i) all[i] = int(i);
  const PathSample vehicle{{0, 0, -kLidarHeight}, Eigen::Vector3d::UnitZ(), Eigen::Vector3d::UnitX()};
  const RansacResult r = ransac_plane(map, all, vehicle, GroundFitConfig{}, 5);
  ASSERT_TRUE(r.found);
  EXPECT_LT((r.cp - Eigen::Vector3d(0, 0, -kLidarHeight)).norm(), 0.02);
  int plane_in = 0;
  for (int k : r.inliers) plane_in += k < n_plane;
  EXPECT_EQ(plane_in, n_plane);
  EXPECT_LT(int(r.inliers.size()) - plane_in, n_out / 4);  // only outliers within the band
}

// At a ramp junction the local map holds two planes; the one under the vehicle wins.
TEST(GroundFit, RampJunctionPlaneUnderTheVehicleWins) {
  const Site site{0.0, 10.0};
  for (double x_kf : {-3.0, -1.0, -0.3, 0.6, 1.5, 4.0}) {
    std::mt19937 rng(4);
    const GroundFit fit = fit_at(site, x_kf, rng);
    ASSERT_TRUE(fit.accepted) << "x_kf " << x_kf << ": " << fit.reason;
    // In the key-frame's frame the plane under the vehicle is its own base plane.
    EXPECT_LT(normal_angle(fit.cp_lidar, Eigen::Vector3d::UnitZ()), 0.5 * kDeg) << "x_kf " << x_kf;
    EXPECT_NEAR(fit.cp_lidar.norm(), kLidarHeight, 0.02) << "x_kf " << x_kf;
  }
}

// A gentle ramp (4°, as garage ramps are): its points pass the height band near
// the junction, and a fit over both planes tilts. The plane under the vehicle
// must come out level in its frame, to a small fraction of a degree.
TEST(GroundFit, GentleRampDoesNotTiltTheFloorFit) {
  const Site site{0.0, 4.0};
  for (double x_kf : {-6.0, -3.0, 3.0, 6.0}) {
    std::mt19937 rng(11);
    const GroundFit fit = fit_at(site, x_kf, rng);
    ASSERT_TRUE(fit.accepted) << "x_kf " << x_kf << ": " << fit.reason;
    EXPECT_LT(normal_angle(fit.cp_lidar, Eigen::Vector3d::UnitZ()), 0.05 * kDeg) << "x_kf " << x_kf;
    EXPECT_NEAR(fit.cp_lidar.norm(), kLidarHeight, 0.005) << "x_kf " << x_kf;
  }
}

TEST(GroundFit, PathOnOwnPlaneStopsAtTheRamp) {
  std::vector<PathSample> path;
  for (int i = 0; i < 10; ++i) {
    const double pitch = i < 6 ? 0.0 : 4.0 * kDeg;
    path.push_back({Eigen::Vector3d(i, 0, 0), Eigen::Vector3d(-std::sin(pitch), 0, std::cos(pitch)),
                    Eigen::Vector3d(std::cos(pitch), 0, std::sin(pitch))});
  }
  int sample = 3;
  const std::vector<PathSample> own = path_on_own_plane(path, &sample, 1.0);
  EXPECT_EQ(own.size(), 6u);
  EXPECT_EQ(sample, 3);
}

// The key-frame local maps are sparse: the sliding map keeps each scan at a
// 0.3 m voxel, and a 16-beam sensor lays the ground down in rings. Here: rings
// across the path every 0.5 m, a point every 0.3 m along each. The local
// normals must still be found (with a radius below the ring spacing the
// neighbours all lie on one ring and the normal is arbitrary).
TEST(GroundFit, SparseLocalMapStillYieldsGround) {
  const Eigen::Isometry3d T_kf_world = Site{}.T_world_lidar(0.0).inverse();
  LocalMap map;
  std::mt19937 rng(12);
  for (double x = -15; x <= 15; x += 0.5)
    for (double y = -5; y <= 5; y += 0.3) {
      const Eigen::Vector3d p = T_kf_world * Eigen::Vector3d(x, y, 0.0);
      const Eigen::Matrix3d cov = ray_covariance(p, 0.02, 0.003 * p.norm() + 0.002);
      map.points.push_back(p + sample(cov, rng));
      map.covariances.push_back(cov);
    }
  const GroundFitConfig config;
  const std::vector<Eigen::Isometry3d> poses = path_poses(Site{}, -20, 20, 0.25);
  int s = 0;
  const std::vector<PathSample> path = path_near(poses, 80, lidar_base(), config, &s);
  const GroundFit fit = fit_keyframe(map, path, s, config, 3);
  ASSERT_TRUE(fit.accepted) << fit.reason;
  // ±10 m × ±1.5 m of ground, 0.5 m × 0.3 m: ~400 points, nearly all of them ground.
  EXPECT_GT(fit.candidates, 300);
  EXPECT_LT((fit.cp_lidar - Eigen::Vector3d(0, 0, -kLidarHeight)).norm(), 0.01);
}

// The start of a drive, as on the KITTI 05 head: the key-frame has 5 m of
// path behind it and none ahead, and its local map holds the scans taken
// along those 5 m, each seeing the ground only beyond the blind circle of a
// 64-beam sensor (lowest beam 24.8° down: 1.8 / tan 24.8° = 3.9 m). The strip
// along the path lies in those circles, so the path region has (almost) no
// ground; the fit comes from the local map's disc, and it is the true plane.
TEST(GroundFit, ShortPathTakesTheGroundFromTheLocalMap) {
  const Site site{20.0, 3.0};  // a ramp starts 20 m ahead: beyond the disc's reach
  const double blind_m = kLidarHeight / std::tan(24.8 * kDeg);
  const std::vector<Eigen::Isometry3d> poses = path_poses(site, -5.0, 0.0, 0.25);  // 5 m behind, key-frame last
  const Eigen::Isometry3d T_kf_world = poses.back().inverse();
  LocalMap map;
  std::mt19937 rng(13);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  auto add = [&](const Eigen::Vector3d& p_world) {
    const Eigen::Vector3d p = T_kf_world * p_world;
    const Eigen::Matrix3d cov = ray_covariance(p, 0.02, 0.003 * p.norm() + 0.002);
    map.points.push_back(p + sample(cov, rng));
    map.covariances.push_back(cov);
  };
  for (double x = -25; x <= 25; x += 0.3)
    for (double y = -12; y <= 12; y += 0.3) {
      // Only the ground outside every scan's blind circle (the strictest case:
      // a point one scan misses and another sees is left out too).
      bool blind = false;
      for (const Eigen::Isometry3d& T : poses)
        blind = blind || std::hypot(x - T.translation().x(), y - T.translation().y()) <= blind_m;
      if (blind) continue;
      add({x, y, site.z(x)});
      if (u(rng) < 0.1) add({x, y, site.z(x) + 0.05 + 2.0 * u(rng)});  // clutter above
    }
  for (double x = -10; x <= 10; x += 0.1)  // a row of parked cars' sides, 4 m to the right
    for (double z = 0.3; z < 1.5; z += 0.1) add({x, -4.0, z});

  GroundFitConfig config;
  int s = 0;
  const std::vector<PathSample> path = path_near(poses, poses.size() - 1, lidar_base(), config, &s);
  EXPECT_EQ(s, int(path.size()) - 1);  // nothing ahead of the key-frame
  EXPECT_NEAR(config.disc_radius(), config.height_tolerance_m / std::tan(config.path_max_tilt_deg * kDeg), 1e-12);

  const GroundFit fit = fit_keyframe(map, path, s, config, 9);
  ASSERT_TRUE(fit.accepted) << fit.reason;
  EXPECT_EQ(fit.region, GroundRegion::kLocalMap);
  EXPECT_LT(fit.path_ransac_inliers, config.min_inliers);
  EXPECT_NE(fit.path_reason.find("too few"), std::string::npos) << fit.path_reason;
  EXPECT_GT(fit.inliers, 1000);
  EXPECT_LT((fit.cp_lidar - Eigen::Vector3d(0, 0, -kLidarHeight)).norm(), 0.005);
  EXPECT_LT(normal_angle(fit.cp_lidar, Eigen::Vector3d::UnitZ()), 0.05 * kDeg);

  // Without the fallback the same key-frame has no ground observation: the
  // paper's region alone is what KITTI's first key-frames had.
  config.local_map_fallback = false;
  const GroundFit path_only = fit_keyframe(map, path, s, config, 9);
  EXPECT_FALSE(path_only.accepted);
  EXPECT_EQ(path_only.region, GroundRegion::kPath);
  EXPECT_EQ(path_only.ransac_inliers, fit.path_ransac_inliers);
}

// The disc assumes one plane around the key-frame: where the path shows a
// ramp starting 2 m ahead, the disc is cut by the line across the path there.
// The nearby ground is in the blind circle; the ground behind and beside the
// key-frame gives the fit, the level floor's, not one over both planes.
TEST(GroundFit, DiscEndsWhereThePathLeavesThePlane) {
  const Site site{2.0, 4.0};
  const std::vector<Eigen::Isometry3d> poses = path_poses(site, -5.0, 10.0, 0.25);
  const Eigen::Isometry3d T_kf_world = poses[20].inverse();  // x = 0
  LocalMap map;
  const double blind_m = kLidarHeight / std::tan(24.8 * kDeg);
  for (double x = -20; x <= 20; x += 0.3)
    for (double y = -10; y <= 10; y += 0.3) {
      bool blind = false;  // the scans up to the key-frame's: none sees inside its blind circle
      for (size_t i = 0; i <= 20; ++i)
        blind = blind || std::hypot(x - poses[i].translation().x(), y) <= blind_m;
      if (blind) continue;
      map.points.push_back(T_kf_world * Eigen::Vector3d(x, y, site.z(x)));
      map.covariances.push_back(Eigen::Matrix3d::Identity() * 1e-4);
    }
  const GroundFitConfig config;
  int s = 0;
  const std::vector<PathSample> path = path_near(poses, 20, lidar_base(), config, &s);
  const GroundFit fit = fit_keyframe(map, path, s, config, 2);
  EXPECT_EQ(fit.region, GroundRegion::kLocalMap);
  EXPECT_NEAR(fit.disc_cut_m, 2.0, config.path_step_m);
  EXPECT_DOUBLE_EQ(fit.disc_radius_m, config.disc_radius());
  ASSERT_TRUE(fit.accepted) << fit.reason;
  EXPECT_LT((fit.cp_lidar - Eigen::Vector3d(0, 0, -kLidarHeight)).norm(), 0.005);
  EXPECT_LT(normal_angle(fit.cp_lidar, Eigen::Vector3d::UnitZ()), 0.05 * kDeg);

  // The cut itself: no point at or beyond it is a candidate.
  const PathSample& vehicle = path[size_t(s)];
  const DiscCut cut{vehicle.forward, fit.disc_cut_m};
  for (int k : segment_ground_disc(map, vehicle, config.disc_radius(), config, {cut}))
    EXPECT_LT(vehicle.forward.dot(map.points[size_t(k)] - vehicle.contact), fit.disc_cut_m);
}

// A disc radius set explicitly bounds the region: a disc that holds fewer
// ground points than min_inliers gives no fit, with the disc's reason.
TEST(GroundFit, DiscRadiusBoundsTheRegion) {
  LocalMap map;
  for (double x = 3; x <= 15; x += 0.2)  // ground only 3–15 m ahead
    for (double y = -3; y <= 3; y += 0.2) {
      map.points.push_back({x, y, -kLidarHeight});
      map.covariances.push_back(Eigen::Matrix3d::Identity() * 1e-4);
    }
  const PathSample vehicle{{0, 0, -kLidarHeight}, Eigen::Vector3d::UnitZ(), Eigen::Vector3d::UnitX()};
  GroundFitConfig config;
  const size_t all = segment_ground_disc(map, vehicle, config.disc_radius(), config).size();
  EXPECT_GT(all, 1000u);
  config.disc_radius_m = 2.5;
  EXPECT_EQ(segment_ground_disc(map, vehicle, config.disc_radius(), config).size(), 0u);
  const GroundFit fit = fit_keyframe(map, {vehicle}, 0, config, 1);
  EXPECT_FALSE(fit.accepted);
  EXPECT_EQ(fit.region, GroundRegion::kLocalMap);
  EXPECT_NE(fit.reason.find("local map's disc"), std::string::npos) << fit.reason;
}

TEST(GroundFit, RejectsWithAReason) {
  std::mt19937 rng(5);
  GroundFitConfig few;
  few.min_inliers = 1000000;
  GroundFit fit = fit_at(Site{}, 0.0, rng, few);
  EXPECT_FALSE(fit.accepted);
  EXPECT_NE(fit.reason.find("too few"), std::string::npos) << fit.reason;

  GroundFitConfig strict;
  strict.min_rcond = 0.5;
  fit = fit_at(Site{}, 0.0, rng, strict);
  EXPECT_FALSE(fit.accepted);
  EXPECT_NE(fit.reason.find("ill-conditioned"), std::string::npos) << fit.reason;

  // No ground under the path at all: only a wall.
  LocalMap wall;
  for (double x = -5; x < 5; x += 0.1)
    for (double z = 0; z < 3; z += 0.1) {
      wall.points.push_back({x, 2.5, z - kLidarHeight});
      wall.covariances.push_back(Eigen::Matrix3d::Identity() * 1e-4);
    }
  int sample = 0;
  const GroundFitConfig config;
  const auto path = path_near(path_poses(Site{}, -20, 20, 0.25), 80, lidar_base(), config, &sample);
  fit = fit_keyframe(wall, path, sample, config, 1);
  EXPECT_FALSE(fit.accepted);
  EXPECT_FALSE(fit.reason.empty());
}

TEST(GroundFit, ScaledCovarianceAddsTheFloor) {
  GroundFitConfig config;
  config.cov_scale = 2.0;
  config.sigma_floor_distance_m = 0.01;
  config.sigma_floor_angle_deg = 0.1;
  const Eigen::Vector3d cp(0, 0, -2);
  const Eigen::Matrix3d c = scaled_covariance(cp, Eigen::Matrix3d::Identity() * 1e-6, config);
  EXPECT_NEAR(c(2, 2), 2e-6 + 1e-4, 1e-12);
  EXPECT_NEAR(c(0, 0), 2e-6 + std::pow(2 * 0.1 * kDeg, 2), 1e-12);
}

// The stage on a work dir written here: keyframes.json and three local maps
// along a flat floor; planes.json valid against its schema.
TEST(GroundFit, StageWritesPlanesValidAgainstTheSchema) {
  gs::testing::TempDir dir;
  const auto kf_dir = dir.path() / "work" / "keyframe-export";
  std::filesystem::create_directories(kf_dir);
  const Site site;
  io::Keyframes kfs;
  std::mt19937 rng(6);
  for (int k = 0; k < 4; ++k) {
    const double x = 2.0 * k;
    kfs.keyframes.push_back({k, 10 * k, 0.1 * 10 * k, site.T_world_lidar(x)});
    LocalMap map = k == 3 ? LocalMap{} : make_local_map(site, x, rng, 0.0);
    if (k == 3)  // a key-frame that sees no ground
      for (int i = 0; i < 50; ++i) map.points.push_back({double(i), 5, 0}), map.covariances.push_back(Eigen::Matrix3d::Identity() * 1e-4);
    PointCloud cloud;
    const char* names[6] = {"cxx", "cxy", "cxz", "cyy", "cyz", "czz"};
    const int idx[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
    for (int f = 0; f < 6; ++f) cloud.extra.emplace_back(names[f], std::vector<float>());
    for (size_t i = 0; i < map.points.size(); ++i) {
      cloud.xyz.push_back(map.points[i].cast<float>());
      for (int f = 0; f < 6; ++f) cloud.extra[size_t(f)].second.push_back(float(map.covariances[i](idx[f][0], idx[f][1])));
    }
    io::write_pcd(io::local_map_path(kf_dir, k), cloud);
    if (k) kfs.edges.push_back({k - 1, k, kfs.keyframes[size_t(k - 1)].T_world_kf.inverse() * kfs.keyframes[size_t(k)].T_world_kf, Matrix6d::Identity() * 1e-6});
  }
  io::write_keyframes(kf_dir / "keyframes.json", kfs);
  EXPECT_EQ(gs::testing::schema_errors(io::read_artifact(kf_dir / "keyframes.json", "groundslam.keyframes", 1),
                                       "keyframes.schema.json"), "");

  StageContext ctx{{}, dir.path() / "work", dir.path() / "work" / "ground-fit", std::nullopt, 1, Qa("ground-fit")};
  std::filesystem::create_directories(ctx.out);
  GroundFitConfig config;
  config.lidar_height_m = kLidarHeight;
  const Result result = run(config, ctx);
  EXPECT_EQ(result.accepted, 3);
  const auto doc = io::read_artifact(ctx.out / "planes.json", "groundslam.planes", 1);
  EXPECT_EQ(gs::testing::schema_errors(doc, "planes.schema.json"), "");
  ASSERT_EQ(doc["keyframes"].size(), 4u);
  EXPECT_TRUE(doc["keyframes"][3]["rejected"].get<bool>());
  // The path along the flat floor holds its ground: the paper's region, no fallback.
  EXPECT_EQ(doc["keyframes"][1]["region"], "path");
  EXPECT_EQ(ctx.qa.quality()["accepted_by_region"]["path"], 3);
  EXPECT_EQ(ctx.qa.quality()["accepted_by_region"]["local_map"], 0);
  // The key-frame without ground tried the disc too, and says what the path gave.
  EXPECT_EQ(doc["keyframes"][3]["region"], "local_map");
  EXPECT_TRUE(doc["keyframes"][3].contains("path_region"));
  EXPECT_NEAR(doc["keyframes"][1]["cp_lidar"][2].get<double>(), -kLidarHeight, 0.01);
}

}  // namespace
}  // namespace gs::ground_fit
