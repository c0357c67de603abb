#include "pipeline/registration.hpp"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <omp.h>

#include <algorithm>
#include <fstream>
#include <numeric>
#include <iostream>
#include <random>

#include "io/pcd.hpp"
#include "pipeline/parallel.hpp"
#include "pipeline/registration_test_scene.hpp"
#include "tests/testing.hpp"

namespace gs {
namespace {

constexpr double kDeg = M_PI / 180.0;

using test_scene::pose;
using test_scene::pose_error;

TEST(SensorPointCovariance, RangeAlongTheRayAngleAcross) {
  const PointNoise noise{0.02, 0.001};
  const Eigen::Vector3d p(0.0, 30.0, 0.0);
  const Eigen::Matrix3d S = sensor_point_covariance(p, noise);
  EXPECT_NEAR(S(1, 1), 0.02 * 0.02, 1e-12);
  EXPECT_NEAR(S(0, 0), 0.03 * 0.03, 1e-12);
  EXPECT_NEAR(S(2, 2), 0.03 * 0.03, 1e-12);
  EXPECT_NEAR(S(0, 1), 0.0, 1e-12);
}

TEST(VoxelDownsample, OnePointPerVoxel) {
  std::vector<Eigen::Vector3d> pts;
  for (int i = 0; i < 100; ++i) pts.emplace_back(0.01 * i, 0.0, 0.0);  // 0 .. 0.99 m
  const auto kept = voxel_downsample(pts, 0.25);
  ASSERT_EQ(kept.size(), 4u);
  EXPECT_DOUBLE_EQ(kept[0].x(), 0.0);  // the first point met in its voxel
  EXPECT_NEAR(kept[1].x(), 0.25, 1e-9);
  // Negative coordinates fall in their own voxels (floor, not truncation).
  EXPECT_EQ(voxel_downsample({{-0.1, 0, 0}, {0.1, 0, 0}}, 1.0).size(), 2u);
}

TEST(VoxelHashMap, NearestMatchesBruteForce) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-5.0, 5.0);
  std::vector<Eigen::Vector3d> pts(5000);
  for (auto& p : pts) p = Eigen::Vector3d(u(rng), u(rng), u(rng));
  VoxelHashMap map;
  map.build(pts, 0.5);
  for (int k = 0; k < 500; ++k) {
    const Eigen::Vector3d q(u(rng), u(rng), u(rng));
    int brute = -1;
    double best = 0.4 * 0.4;
    for (size_t i = 0; i < pts.size(); ++i)
      if ((pts[i] - q).squaredNorm() < best) best = (pts[i] - q).squaredNorm(), brute = int(i);
    EXPECT_EQ(map.nearest(q, 0.4), brute);
    // A search radius beyond one voxel visits more voxels.
    int brute2 = -1;
    best = 1.2 * 1.2;
    for (size_t i = 0; i < pts.size(); ++i)
      if ((pts[i] - q).squaredNorm() < best) best = (pts[i] - q).squaredNorm(), brute2 = int(i);
    EXPECT_EQ(map.nearest(q, 1.2), brute2);
  }
}

TEST(VoxelHashMap, NormalsOfAPlane) {
  std::vector<Eigen::Vector3d> pts;
  const Eigen::Vector3d n = Eigen::Vector3d(0.2, -0.3, 1.0).normalized();
  const Eigen::Vector3d a = n.unitOrthogonal(), b = n.cross(a);
  for (int i = -20; i <= 20; ++i)
    for (int j = -20; j <= 20; ++j) pts.push_back(0.1 * i * a + 0.1 * j * b + 2.0 * n);
  VoxelHashMap map;
  map.build(pts, 1.0);
  map.ensure_normals({0, 400, 800}, 0.5, 5, 20, 0.1);
  for (int i : {0, 400, 800}) {
    ASSERT_TRUE(map.normal_valid(i));
    EXPECT_NEAR(std::abs(map.normal(i).dot(n)), 1.0, 1e-9);
  }
}

TEST(VoxelDownsample, ManyVoxelsKeepTheFirstPointOfEach) {
  // More voxels than the table starts with: it grows, the result does not change.
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-20.0, 20.0);
  std::vector<Eigen::Vector3d> pts(20000);
  for (auto& p : pts) p = Eigen::Vector3d(u(rng), u(rng), u(rng));
  std::vector<uint32_t> brute;
  std::vector<Eigen::Vector3i> seen;
  for (size_t i = 0; i < pts.size(); ++i) {
    const Eigen::Vector3i c = (pts[i] / 2.0).array().floor().cast<int>();
    if (std::find(seen.begin(), seen.end(), c) != seen.end()) continue;
    seen.push_back(c);
    brute.push_back(uint32_t(i));
  }
  ASSERT_GT(brute.size(), 20000u / 16);
  EXPECT_EQ(voxel_downsample_indices(pts, 2.0), brute);
}

TEST(VoxelHashMap, ForEachNearVisitsEveryPointWithinTheRadius) {
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> u(-5.0, 5.0);
  std::vector<Eigen::Vector3d> pts(5000);
  for (auto& p : pts) p = Eigen::Vector3d(u(rng), u(rng), u(rng));
  VoxelHashMap map;
  map.build(pts, 1.0);
  for (int k = 0; k < 200; ++k) {
    const Eigen::Vector3d q(u(rng), u(rng), u(rng));
    std::vector<int> brute, visited;
    for (size_t i = 0; i < pts.size(); ++i)
      if ((pts[i] - q).squaredNorm() <= 1.5 * 1.5) brute.push_back(int(i));
    map.for_each_near(q, 1.5, [&](int i) {
      if ((pts[i] - q).squaredNorm() <= 1.5 * 1.5) visited.push_back(i);
    });
    std::sort(visited.begin(), visited.end());
    EXPECT_EQ(visited, brute);
  }
}

// Points on the faces of a box (planes, edges, corners: valid and invalid normals).
std::vector<Eigen::Vector3d> box_surface(std::mt19937& rng, int n) {
  std::uniform_real_distribution<double> u(-3.0, 3.0);
  std::vector<Eigen::Vector3d> pts;
  for (int i = 0; i < n; ++i) {
    Eigen::Vector3d p(u(rng), u(rng), u(rng));
    p(i % 3) = (i / 3) % 2 ? 3.0 : -3.0;
    pts.push_back(p);
  }
  return pts;
}

// The normals of `a` (kept through rebuilds) equal those of a fresh index over the same points.
void expect_same_normals(VoxelHashMap& a, const std::vector<Eigen::Vector3d>& pts) {
  VoxelHashMap fresh;
  fresh.build(pts, 1.0);
  std::vector<int> all(pts.size());
  std::iota(all.begin(), all.end(), 0);
  fresh.ensure_normals(all, 1.5, 5, 30, 0.02);
  a.ensure_normals(all, 1.5, 5, 30, 0.02);
  int valid = 0;
  for (int i : all) {
    ASSERT_EQ(a.normal_valid(i), fresh.normal_valid(i)) << "point " << i;
    if (!fresh.normal_valid(i)) continue;
    ++valid;
    EXPECT_NEAR(std::abs(a.normal(i).dot(fresh.normal(i))), 1.0, 1e-9);
    EXPECT_LT((a.plane_point(i) - fresh.plane_point(i)).norm(), 1e-9);
  }
  EXPECT_GT(valid, int(pts.size()) / 2);
  EXPECT_LT(valid, int(pts.size()));
}

TEST(VoxelHashMap, NormalsKeptThroughAMotionAndAnEditEqualFreshOnes) {
  std::mt19937 rng(6);
  std::vector<Eigen::Vector3d> pts = box_surface(rng, 6000);
  VoxelHashMap map;
  map.build(pts, 1.0);
  std::vector<int> all(pts.size());
  std::iota(all.begin(), all.end(), 0);
  map.ensure_normals(all, 1.5, 5, 30, 0.02);

  // A rigid motion: every normal moves with its point.
  const Eigen::Isometry3d T = pose(10, -20, 35, {0.7, -1.3, 0.4});
  for (auto& p : pts) p = T * p;
  std::vector<int> from(all);
  map.rebuild_keeping_normals(T, from, {});
  expect_same_normals(map, pts);

  // An edit: every third point removed, new points added on one face.
  std::vector<Eigen::Vector3d> edited, removed;
  from.clear();
  for (size_t i = 0; i < pts.size(); ++i) {
    if (i % 3 == 0 && pts[i].x() > 0) {
      removed.push_back(pts[i]);
      continue;
    }
    edited.push_back(pts[i]);
    from.push_back(int(i));
  }
  for (const Eigen::Vector3d& p : box_surface(rng, 300)) {
    edited.push_back(T * p);
    from.push_back(-1);
  }
  pts = edited;  // the map's array, edited in place
  map.rebuild_keeping_normals(Eigen::Isometry3d::Identity(), from, removed);
  expect_same_normals(map, pts);
}

TEST(PointToPlane, AnalyticJacobianMatchesNumerical) {
  const Eigen::Isometry3d T = pose(3, -7, 40, {1.0, -2.0, 0.5});
  const Eigen::Vector3d p(4.0, -1.0, 2.0), m(3.0, 1.0, -0.5);
  const Eigen::Vector3d n = Eigen::Vector3d(0.3, 0.5, -0.8).normalized();
  Eigen::Matrix<double, 1, 6> J;
  point_to_plane_residual(T, p, m, n, &J);
  const double h = 1e-6;
  for (int k = 0; k < 6; ++k) {
    Vector6d d = Vector6d::Zero();
    d(k) = h;
    const double num = (point_to_plane_residual(T * se3_exp(d), p, m, n) -
                        point_to_plane_residual(T * se3_exp(-d), p, m, n)) / (2 * h);
    EXPECT_NEAR(J(k), num, 1e-7) << "column " << k;
  }
}

TEST(RobustWeight, Kernels) {
  EXPECT_DOUBLE_EQ(robust_weight("none", 0.1, 5.0), 1.0);
  EXPECT_DOUBLE_EQ(robust_weight("geman_mcclure", 0.1, 0.0), 1.0);
  EXPECT_LT(robust_weight("geman_mcclure", 0.1, 0.5), 0.01);
  EXPECT_DOUBLE_EQ(robust_weight("huber", 0.1, 0.05), 1.0);
  EXPECT_DOUBLE_EQ(robust_weight("huber", 0.1, 0.4), 0.25);
}

TEST(Icp, RecoversAKnownTransformBetweenSyntheticScans) {
  const test_scene::Room room;
  const Eigen::Isometry3d T_world_target = pose(0.5, -0.3, 10.0, {0.0, 0.0, 0.0});
  const Eigen::Isometry3d T_world_source = pose(-1.0, 1.5, 14.0, {0.6, -0.25, 0.05});
  const Eigen::Isometry3d T_target_source = T_world_target.inverse() * T_world_source;
  const std::vector<Eigen::Vector3d> target =
      voxel_downsample(test_scene::scan(room, T_world_target, 32, 1024), 0.1);
  const std::vector<Eigen::Vector3d> source =
      voxel_downsample(test_scene::scan(room, T_world_source, 32, 1024), 0.3);
  VoxelHashMap map;
  map.build(target, 1.0);
  const IcpResult r =
      register_point_to_plane(source, map, Eigen::Isometry3d::Identity(), IcpConfig{}, PointNoise{});
  ASSERT_TRUE(r.converged) << "iterations " << r.iterations << " inliers " << r.inliers;
  const auto [dt, dr] = pose_error(T_target_source, r.T_target_source);
  EXPECT_LT(dt, 0.01);
  EXPECT_LT(dr, 0.05);
  EXPECT_GT(r.inliers, int(source.size()) / 2);
  EXPECT_LT(r.rms_m, 0.1);  // noise-free, but points near edges match the other surface
  // The covariance is symmetric positive definite.
  EXPECT_TRUE(r.covariance.isApprox(r.covariance.transpose()));
  EXPECT_GT(Eigen::SelfAdjointEigenSolver<Matrix6d>(r.covariance).eigenvalues().minCoeff(), 0.0);
}

// Out of iterations with the last update under settled_factor times the
// convergence thresholds: accepted as converged and flagged settled; under
// factor 1 the same run is not converged.
TEST(Icp, AcceptsARunOutOfIterationsThatSettledAsConverged) {
  const test_scene::Room room;
  const auto target = voxel_downsample(test_scene::scan(room, Eigen::Isometry3d::Identity(), 32, 1024), 0.1);
  const auto source = voxel_downsample(test_scene::scan(room, pose(0, 0, 3.0, {0.3, 0.1, 0.0}), 32, 1024), 0.2);
  VoxelHashMap map;
  map.build(target, 1.0);
  IcpConfig config;
  config.max_iterations = 8;
  config.convergence_translation_m = 1e-12;  // unreachable: the run ends out of iterations
  config.convergence_rotation_deg = 1e-10;
  config.settled_factor = 1.0;
  const IcpResult strict = register_point_to_plane(source, map, Eigen::Isometry3d::Identity(), config, {});
  EXPECT_FALSE(strict.converged);
  EXPECT_FALSE(strict.settled);
  EXPECT_EQ(strict.iterations, 8);
  // A factor that admits the last step actually taken.
  config.settled_factor = 1.01 * std::max(strict.last_step_m / config.convergence_translation_m,
                                          strict.last_step_deg / config.convergence_rotation_deg);
  const IcpResult settled = register_point_to_plane(source, map, Eigen::Isometry3d::Identity(), config, {});
  EXPECT_TRUE(settled.converged);
  EXPECT_TRUE(settled.settled);
  EXPECT_EQ(settled.T_target_source.matrix(), strict.T_target_source.matrix());
}

TEST(Icp, ThreadCountDoesNotChangeTheResult) {
  const test_scene::Room room;
  const Eigen::Isometry3d T_world_source = pose(0, 0, 3.0, {0.3, 0.1, 0.0});
  const auto target = voxel_downsample(test_scene::scan(room, Eigen::Isometry3d::Identity(), 32, 1024), 0.1);
  const auto source = voxel_downsample(test_scene::scan(room, T_world_source, 32, 1024), 0.2);
  ASSERT_GT(source.size(), 1024u);  // large enough for the parallel path
  VoxelHashMap map1, map2;
  map1.build(target, 1.0);
  map2.build(target, 1.0);
  const int threads = omp_get_max_threads();
  omp_set_num_threads(1);
  parallel::set_threads(1);
  const IcpResult a = register_point_to_plane(source, map1, Eigen::Isometry3d::Identity(), {}, {});
  omp_set_num_threads(std::max(2, threads));
  parallel::set_threads(std::max(2, threads));
  const IcpResult b = register_point_to_plane(source, map2, Eigen::Isometry3d::Identity(), {}, {});
  omp_set_num_threads(threads);
  parallel::set_threads(1);
  EXPECT_EQ(a.iterations, b.iterations);
  EXPECT_EQ(a.T_target_source.matrix(), b.T_target_source.matrix());
  EXPECT_EQ(a.covariance, b.covariance);
}

// Censi's covariance against the empirical covariance of ICP estimates over
// noisy trials of the same scene.
TEST(Icp, CensiCovarianceAgreesWithMonteCarlo) {
  const test_scene::Room room;
  const PointNoise noise{0.03, 0.003};
  const Eigen::Isometry3d T_world_source = pose(0.0, 0.0, 5.0, {0.4, 0.2, 0.0});
  const Eigen::Isometry3d T_target_source = T_world_source;  // target at the world origin
  std::mt19937 rng(7);
  const int trials = 120;
  std::vector<Vector6d> errors;
  Matrix6d censi_mean = Matrix6d::Zero();
  IcpConfig config;
  config.kernel_scale_m = 0.5;  // noise well inside the kernel: weights ≈ 1, as Censi assumes
  for (int k = 0; k < trials; ++k) {
    // A dense target: nearest neighbours close by, so that the normals' own
    // errors (which Censi's model leaves out) stay small.
    const auto target = voxel_downsample(test_scene::scan(room, Eigen::Isometry3d::Identity(), 48, 1536,
                                                          &noise, &rng), 0.1);
    const auto source = voxel_downsample(test_scene::scan(room, T_world_source, 16, 512, &noise, &rng), 0.4);
    VoxelHashMap map;
    map.build(target, 1.0);
    const IcpResult r = register_point_to_plane(source, map, T_target_source, config, noise);
    ASSERT_TRUE(r.converged) << "trial " << k << " iterations " << r.iterations << " inliers " << r.inliers
                             << " last step " << r.last_step_m << " m " << r.last_step_deg << " deg";
    errors.push_back(se3_log(T_target_source.inverse() * r.T_target_source));
    censi_mean += r.covariance / trials;
  }
  Vector6d mean = Vector6d::Zero();
  for (const auto& e : errors) mean += e / trials;
  Matrix6d empirical = Matrix6d::Zero();
  for (const auto& e : errors) empirical += (e - mean) * (e - mean).transpose() / (trials - 1);
  std::cout << "empirical / Censi variance per axis [wx wy wz vx vy vz]:";
  for (int k = 0; k < 6; ++k) std::cout << " " << empirical(k, k) / censi_mean(k, k);
  std::cout << "\n";
  for (int k = 0; k < 6; ++k) {
    const double ratio = empirical(k, k) / censi_mean(k, k);
    EXPECT_GT(ratio, 0.5) << "axis " << k << " empirical " << empirical(k, k) << " censi " << censi_mean(k, k);
    EXPECT_LT(ratio, 2.0) << "axis " << k << " empirical " << empirical(k, k) << " censi " << censi_mean(k, k);
  }
  // The whole matrix too: the empirical spread in Censi's metric is about the identity.
  const Eigen::LLT<Matrix6d> llt(censi_mean);
  const Matrix6d W = llt.matrixL().solve(Matrix6d(llt.matrixL().solve(empirical).transpose()));
  const Eigen::VectorXd ev = Eigen::SelfAdjointEigenSolver<Matrix6d>(W).eigenvalues();
  EXPECT_GT(ev.minCoeff(), 0.4) << ev.transpose();
  EXPECT_LT(ev.maxCoeff(), 2.5) << ev.transpose();
}

TEST(CalibrateCovariance, ScalesAndFloors) {
  Matrix6d S = Matrix6d::Identity() * 1e-10;
  S(3, 3) = 1e-2;
  CovarianceCalibration c;
  c.scale = 4.0;
  const Matrix6d out = calibrate_covariance(S, c);
  EXPECT_NEAR(out(3, 3), 4e-2, 1e-12);  // scaled, above the floor
  EXPECT_NEAR(out(4, 4), c.min_sigma_translation_m * c.min_sigma_translation_m, 1e-15);
  EXPECT_NEAR(out(0, 0), std::pow(c.min_sigma_rotation_deg * kDeg, 2), 1e-15);
}

// The real-data registration tests (kitti-pair, issue 8) are in gicp_test.cpp.

}  // namespace
}  // namespace gs
