#include "pipeline/gicp.hpp"

#include <gtest/gtest.h>
#include <omp.h>

#include <Eigen/Dense>
#include <chrono>
#include <fstream>
#include <iostream>

#include "io/pcd.hpp"
#include "pipeline/registration_test_scene.hpp"
#include "tests/testing.hpp"

namespace gs {
namespace {

constexpr double kDeg = M_PI / 180.0;

using test_scene::pose;
using test_scene::pose_error;

// Both scans downsampled at voxel_m, plane covariances from their own
// neighbours, then GICP.
GicpResult register_scans(const std::vector<Eigen::Vector3d>& source_raw,
                          const std::vector<Eigen::Vector3d>& target_raw, double voxel_m,
                          const Eigen::Isometry3d& guess, const GicpConfig& config = {}) {
  const std::vector<Eigen::Vector3d> source = voxel_downsample(source_raw, voxel_m);
  const std::vector<Eigen::Vector3d> target = voxel_downsample(target_raw, voxel_m);
  VoxelHashMap source_map, target_map;
  source_map.build(source, 1.0);
  target_map.build(target, 1.0);
  const auto sc = plane_covariances(source_map, config.covariance_neighbours, config.covariance_radius_m,
                                    config.plane_epsilon);
  const auto tc = plane_covariances(target_map, config.covariance_neighbours, config.covariance_radius_m,
                                    config.plane_epsilon);
  return register_gicp(source, sc, target_map, tc, guess, config);
}

}  // namespace

TEST(Gicp, AnalyticJacobianMatchesNumerical) {
  const Eigen::Isometry3d T = pose(3, -7, 40, {1.0, -2.0, 0.5});
  const Eigen::Vector3d p(4.0, -1.0, 2.0), m(3.0, 1.0, -0.5);
  Eigen::Matrix<double, 3, 6> J;
  gicp_residual(T, p, m, &J);
  const double h = 1e-6;
  for (int k = 0; k < 6; ++k) {
    Vector6d d = Vector6d::Zero();
    d(k) = h;
    const Eigen::Vector3d num =
        (gicp_residual(T * se3_exp(d), p, m) - gicp_residual(T * se3_exp(-d), p, m)) / (2 * h);
    EXPECT_LT((J.col(k) - num).norm(), 1e-7) << "column " << k;
  }
}

TEST(Gicp, PlaneCovarianceIsFlatAcrossAPlane) {
  // A tilted plane sampled on a grid: the covariance's smallest direction is
  // the normal, with ε; the two others 1.
  const Eigen::Vector3d n = Eigen::Vector3d(0.2, -0.3, 1.0).normalized();
  const Eigen::Vector3d u = n.unitOrthogonal(), v = n.cross(u);
  std::vector<Eigen::Vector3d> pts;
  for (int i = -10; i <= 10; ++i)
    for (int j = -10; j <= 10; ++j) pts.push_back(Eigen::Vector3d(1, 2, 3) + 0.1 * i * u + 0.1 * j * v);
  VoxelHashMap map;
  map.build(pts, 1.0);
  const auto cov = plane_covariances(map, 10, 1.0, 1e-3);
  ASSERT_EQ(cov.size(), pts.size());
  for (size_t i : {size_t(0), size_t(220), pts.size() - 1}) {
    EXPECT_NEAR(n.dot(cov[i] * n), 1e-3, 1e-9);
    EXPECT_NEAR(u.dot(cov[i] * u), 1.0, 1e-9);
    EXPECT_NEAR(v.dot(cov[i] * v), 1.0, 1e-9);
  }
}

TEST(Gicp, RecoversAKnownTransformBetweenSyntheticScans) {
  const test_scene::Room room;
  const Eigen::Isometry3d T_world_target = pose(0.5, -0.3, 10.0, {0.0, 0.0, 0.0});
  const Eigen::Isometry3d T_world_source = pose(-1.0, 1.5, 14.0, {0.6, -0.25, 0.05});
  const Eigen::Isometry3d T_target_source = T_world_target.inverse() * T_world_source;
  const auto target = test_scene::scan(room, T_world_target, 64, 2048);
  const auto source = test_scene::scan(room, T_world_source, 64, 2048);
  const GicpResult r = register_scans(source, target, 0.1, Eigen::Isometry3d::Identity());
  ASSERT_TRUE(r.converged) << "iterations " << r.iterations << " inliers " << r.inliers;
  const auto [dt, dr] = pose_error(T_target_source, r.T_target_source);
  std::cout << "synthetic room: " << r.iterations << " iterations, error " << dt * 1000 << " mm, " << dr
            << " deg\n";
  EXPECT_LT(dt, 0.001);
  EXPECT_LT(dr, 0.01);
  EXPECT_GT(r.inliers, 1000);
  // The Hessian is symmetric positive definite: all six directions constrained.
  EXPECT_TRUE(r.information.isApprox(r.information.transpose()));
  EXPECT_GT(Eigen::SelfAdjointEigenSolver<Matrix6d>(r.information).eigenvalues().minCoeff(), 0.0);
}

TEST(Gicp, ThreadCountDoesNotChangeTheResult) {
  const test_scene::Room room;
  const auto target = test_scene::scan(room, Eigen::Isometry3d::Identity(), 32, 1024);
  const auto source = test_scene::scan(room, pose(0, 0, 3.0, {0.3, 0.1, 0.0}), 32, 1024);
  const int threads = omp_get_max_threads();
  omp_set_num_threads(1);
  const GicpResult a = register_scans(source, target, 0.2, Eigen::Isometry3d::Identity());
  omp_set_num_threads(std::max(2, threads));
  const GicpResult b = register_scans(source, target, 0.2, Eigen::Isometry3d::Identity());
  omp_set_num_threads(threads);
  ASSERT_GT(a.inliers, 1024);  // large enough for the parallel path
  EXPECT_EQ(a.iterations, b.iterations);
  EXPECT_EQ(a.T_target_source.matrix(), b.T_target_source.matrix());
}

// ---------------------------------------------------------------------------
// Real data (issue 8): two consecutive scans from small_gicp's test fixture,
// registered from identity. ../shared/data/kitti-pair/README.md calls them
// KITTI HDL-64E scans; they are in fact from a 32-beam sensor (32 elevations
// from −30.67° to +10.67° in 1.33° steps, the HDL-32E's; range-image points
// at exact azimuths, not motion-compensated; ~5,100 no-return points at the
// origin each). T_target_source.txt is an estimate, not a surveyed truth.

struct KittiPair {
  std::vector<Eigen::Vector3d> source, target;
  Eigen::Isometry3d T_target_source = Eigen::Isometry3d::Identity();
};

// Reads the pair, dropping the points nearer than 1 m (the no-return
// points at the origin; the odometry's min_range_m).
KittiPair read_kitti_pair() {
  const auto dir = testing::shared_data() / "kitti-pair";
  auto read = [](const std::filesystem::path& file) {
    std::vector<Eigen::Vector3d> out;
    for (const Eigen::Vector3f& p : io::read_ply(file).xyz)
      if (p.norm() >= 1.0f) out.push_back(p.cast<double>());
    return out;
  };
  KittiPair pair;
  pair.source = read(dir / "source.ply");
  pair.target = read(dir / "target.ply");
  Eigen::Matrix4d M;
  std::ifstream in(dir / "T_target_source.txt");
  for (int i = 0; i < 16; ++i) in >> M(i / 4, i % 4);
  EXPECT_TRUE(in) << "cannot read " << (dir / "T_target_source.txt");
  pair.T_target_source = Eigen::Isometry3d(M);
  return pair;
}

// Point-to-plane ICP (the odometry's estimator) with IcpConfig's defaults:
// 8.5 mm and 0.26° from the fixture, almost all of it roll (+0.21°) and yaw
// (−0.15°), and the same from the fixture's own transform as the guess (an
// estimator bias, not convergence). Its normals come from the target alone;
// on the ground their neighbourhoods are one or two rings, tilted radially
// by several degrees, and with more ground on one side of the street the
// tilts do not cancel in roll.
TEST(IcpRealData, KittiPairFromIdentity) {
  GS_REQUIRE_SHARED_DATA();
  const KittiPair pair = read_kitti_pair();
  const std::vector<Eigen::Vector3d> target = voxel_downsample(pair.target, 0.1);
  const std::vector<Eigen::Vector3d> source = voxel_downsample(pair.source, 0.25);
  VoxelHashMap map;
  map.build(target, 1.0);
  const IcpResult r =
      register_point_to_plane(source, map, Eigen::Isometry3d::Identity(), IcpConfig{}, PointNoise{});
  const auto [dt, dr] = pose_error(pair.T_target_source, r.T_target_source);
  std::cout << "kitti-pair point-to-plane: " << source.size() << " source points, " << target.size()
            << " target points, " << r.iterations << " iterations, error " << dt * 1000 << " mm, " << dr
            << " deg\n";
  EXPECT_TRUE(r.converged);
  EXPECT_LT(dt, 0.02);
  EXPECT_LT(dr, 0.3);
}

// Issue 8's target: 1 cm and 0.05° from identity, with GICP on both scans at
// 0.1 m voxels (about the point spacing of a 32/64-beam ring at 5-10 m) and
// the textbook plane-to-plane settings (10 neighbours, ε = 1e-3, 1 m
// correspondence distance). Measured: 1.8 mm, 0.013°, 6 iterations. On this
// pair the answer moves with the sampling (0.25 m voxels: 10 mm, 0.13°;
// 0.05 m: 0.9 mm, 0.08°), so this checks agreement with the fixture's
// estimator at one reasonable setting, not a margin.
TEST(GicpRealData, KittiPairMeetsIssue8Target) {
  GS_REQUIRE_SHARED_DATA();
  const KittiPair pair = read_kitti_pair();
  const auto start = std::chrono::steady_clock::now();
  const GicpResult r = register_scans(pair.source, pair.target, 0.1, Eigen::Isometry3d::Identity());
  const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  const auto [dt, dr] = pose_error(pair.T_target_source, r.T_target_source);
  std::cout << "kitti-pair GICP: " << r.inliers << " inliers, " << r.iterations << " iterations, error "
            << dt * 1000 << " mm, " << dr << " deg, " << ms << " ms (downsampling and covariances included)\n";
  EXPECT_TRUE(r.converged);
  EXPECT_LT(dt, 0.01);
  EXPECT_LT(dr, 0.05);
}

}  // namespace gs
