#include "pipeline/sliding_map.hpp"

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <random>

namespace gs {
namespace {

constexpr double kDeg = M_PI / 180.0;

Matrix6d pose_covariance(double sigma_rot_rad, double sigma_t_m) {
  Vector6d d;
  d << Eigen::Vector3d::Constant(sigma_rot_rad * sigma_rot_rad), Eigen::Vector3d::Constant(sigma_t_m * sigma_t_m);
  return d.asDiagonal();
}

Eigen::Isometry3d some_pose() {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = so3_exp(Eigen::Vector3d(0.05, -0.1, 0.4));
  T.translation() = Eigen::Vector3d(1.5, -0.3, 0.2);
  return T;
}

TEST(SlidingMapMath, TransformJacobiansMatchNumerical) {
  const Eigen::Isometry3d T = some_pose();
  const Eigen::Vector3d p(12.0, -4.0, 1.5);
  Eigen::Matrix<double, 3, 6> J_xi;
  Eigen::Matrix3d J_p;
  transform_point_jacobians(T, p, &J_xi, &J_p);
  const double h = 1e-6;
  for (int k = 0; k < 6; ++k) {
    Vector6d d = Vector6d::Zero();
    d(k) = h;
    const Eigen::Vector3d num = ((T * se3_exp(d)) * p - (T * se3_exp(-d)) * p) / (2 * h);
    EXPECT_LT((J_xi.col(k) - num).norm(), 1e-6) << "xi column " << k;
  }
  for (int k = 0; k < 3; ++k) {
    const Eigen::Vector3d dp = Eigen::Vector3d::Unit(k) * h;
    const Eigen::Vector3d num = (T * (p + dp) - T * (p - dp)) / (2 * h);
    EXPECT_LT((J_p.col(k) - num).norm(), 1e-6) << "p column " << k;
  }
}

// Eq. (6) against the spread of p' = T Exp(ξ) p over sampled ξ and p.
TEST(SlidingMapMath, Eq6PropagationAgreesWithMonteCarlo) {
  const Eigen::Isometry3d T = some_pose();
  const Eigen::Vector3d p(15.0, 8.0, -1.5);
  Matrix6d cov_xi = pose_covariance(0.3 * kDeg, 0.03);
  cov_xi(0, 4) = cov_xi(4, 0) = 0.3 * std::sqrt(cov_xi(0, 0) * cov_xi(4, 4));  // a correlation
  Eigen::Matrix3d cov_p;
  cov_p << 4e-4, 1e-4, 0, 1e-4, 9e-4, -2e-4, 0, -2e-4, 2.5e-3;
  const Eigen::Matrix3d predicted = propagate_point_covariance(T, cov_xi, p, cov_p);

  std::mt19937 rng(11);
  std::normal_distribution<double> g(0.0, 1.0);
  const Matrix6d Lx = cov_xi.llt().matrixL();
  const Eigen::Matrix3d Lp = cov_p.llt().matrixL();
  const int n = 200000;
  std::vector<Eigen::Vector3d> samples(n);
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (int i = 0; i < n; ++i) {
    Vector6d z;
    for (int k = 0; k < 6; ++k) z(k) = g(rng);
    const Eigen::Vector3d zp(g(rng), g(rng), g(rng));
    samples[i] = (T * se3_exp(Lx * z)) * (p + Lp * zp);
    mean += samples[i] / n;
  }
  Eigen::Matrix3d empirical = Eigen::Matrix3d::Zero();
  for (const auto& s : samples) empirical += (s - mean) * (s - mean).transpose() / (n - 1);
  EXPECT_LT((empirical - predicted).norm() / predicted.norm(), 0.02)
      << "empirical\n" << empirical << "\npredicted\n" << predicted;
}

TEST(SlidingMapMath, CovarianceOfInverseMatchesMonteCarlo) {
  const Eigen::Isometry3d T = some_pose();
  const Matrix6d cov = pose_covariance(0.5 * kDeg, 0.05);
  const Matrix6d predicted = covariance_of_inverse(T, cov);
  std::mt19937 rng(5);
  std::normal_distribution<double> g(0.0, 1.0);
  const Matrix6d L = cov.llt().matrixL();
  const int n = 50000;
  Matrix6d empirical = Matrix6d::Zero();
  for (int i = 0; i < n; ++i) {
    Vector6d z;
    for (int k = 0; k < 6; ++k) z(k) = g(rng);
    const Vector6d e = se3_log(T.inverse().inverse() * (T * se3_exp(L * z)).inverse());  // (T⁻¹)⁻¹ · sample
    empirical += e * e.transpose() / n;
  }
  EXPECT_LT((empirical - predicted).norm() / predicted.norm(), 0.03);
}

TEST(SlidingMap, MoveAppliesEq5And6ToEveryPoint) {
  SlidingMap map;
  const PointNoise noise;
  const std::vector<Eigen::Vector3d> scan{{10, 0, 0}, {0, 20, 1}, {-5, -5, -1.5}};
  map.maintain(scan, noise);
  ASSERT_EQ(map.size(), 3u);
  const std::vector<Eigen::Matrix3d> before = map.covariances();
  const std::vector<Eigen::Vector3d> before_p = map.points();
  const Eigen::Isometry3d T = some_pose();
  const Matrix6d cov = pose_covariance(0.1 * kDeg, 0.01);
  map.move(T, cov);
  for (size_t i = 0; i < 3; ++i) {
    EXPECT_LT((map.points()[i] - T * before_p[i]).norm(), 1e-12);
    EXPECT_LT((map.covariances()[i] - propagate_point_covariance(T, cov, before_p[i], before[i])).norm(), 1e-15);
  }
  // The index follows the moved points.
  EXPECT_EQ(map.index().nearest(T * before_p[1], 0.1), 1);
}

// A wall at 10 m seen every scan, a wall at 20 m seen once: the first stays,
// the second goes exactly when its covariance trace passes the threshold.
TEST(SlidingMap, KeepsReobservedPointsDropsUnobservedOnes) {
  SlidingMapConfig config;
  config.max_point_sigma_m = 0.2;
  SlidingMap map(config);
  const PointNoise noise;
  std::vector<Eigen::Vector3d> seen, unseen;
  for (int i = -10; i <= 10; ++i)
    for (int j = -5; j <= 5; ++j) {
      seen.emplace_back(10.0, 0.5 * i, 0.5 * j);
      unseen.push_back(20.0 * Eigen::Vector3d(-0.5 * i, 20.0, 0.5 * j).normalized());  // all at 20 m
    }
  std::vector<Eigen::Vector3d> first = seen;
  first.insert(first.end(), unseen.begin(), unseen.end());
  const MaintenanceStats s0 = map.maintain(first, noise);
  ASSERT_EQ(s0.added, int(first.size()));

  const Matrix6d pose_cov = calibrate_covariance(Matrix6d::Zero(), CovarianceCalibration{});
  const int expected = unobserved_lifetime_scans(20.0, noise, pose_cov, config.max_point_sigma_m);
  int gone_at = -1;
  for (int k = 1; k <= expected + 5; ++k) {
    map.move(Eigen::Isometry3d::Identity(), pose_cov);
    const MaintenanceStats s = map.maintain(seen, noise);
    EXPECT_EQ(s.associated, int(seen.size()));
    EXPECT_EQ(s.added, 0);
    if (gone_at < 0 && map.size() == seen.size()) gone_at = k;
    if (gone_at < 0) {
      ASSERT_EQ(map.size(), first.size()) << "scan " << k;
    }
  }
  // Every re-observed point is there, with its observation's covariance.
  ASSERT_EQ(map.size(), seen.size());
  for (size_t i = 0; i < map.size(); ++i)
    EXPECT_LT((map.covariances()[i] - sensor_point_covariance(map.points()[i], noise)).norm(), 1e-15);
  // The unobserved ones went when the trace test of step 3 says (the scan
  // where the propagated trace first exceeds the threshold).
  EXPECT_EQ(gone_at, expected);
}

// The lifetimes the header documents for the defaults.
// refresh_positions (beyond the paper): a point first seen far away, 10 cm
// off, seen again from nearby takes the nearer observation's position; the
// paper's steps 1–4 keep the first one. A farther observation never moves it.
TEST(SlidingMap, RefreshPositionsTakesTheTighterObservation) {
  const PointNoise noise{0.02, 0.0015};
  for (const bool refresh : {false, true}) {
    SlidingMapConfig config;
    config.refresh_positions = refresh;
    SlidingMap map(config);
    map.maintain({Eigen::Vector3d(30.0, 0.0, -1.70)}, noise);  // far, 10 cm high
    // The sensor drives 25 m towards it: the point is now 5 m ahead.
    map.move(make_pose(Eigen::Vector3d(-25.0, 0, 0), Eigen::Quaterniond::Identity()), Matrix6d::Zero());
    map.maintain({Eigen::Vector3d(5.0, 0.0, -1.80)}, noise);
    ASSERT_EQ(map.size(), 1u);
    EXPECT_NEAR(map.points()[0].z(), refresh ? -1.80 : -1.70, 1e-12) << "refresh " << refresh;
    // A farther observation of it does not move it back.
    map.move(make_pose(Eigen::Vector3d(10.0, 0, 0), Eigen::Quaterniond::Identity()), Matrix6d::Zero());
    map.maintain({Eigen::Vector3d(15.0, 0.0, -1.75)}, noise);
    ASSERT_EQ(map.size(), 1u);
    EXPECT_NEAR(map.points()[0].z(), refresh ? -1.80 : -1.70, 1e-12) << "refresh " << refresh;
  }
}

// refresh_sigma_ratio: the odometry refreshes only a sighting with at most
// half the point's current σ (its last observation's, step 2, grown by the
// motion since). The point first seen at 30 m (σ 6.7 cm with this noise) is
// seen again at 20 m (σ 4.7 cm, ratio 0.70: kept, its covariance reset to the
// 20 m one), then at 3 m (σ 2.1 cm, ratio 0.45: refreshed).
TEST(SlidingMap, RefreshSigmaRatioRefreshesOnlyAMuchTighterObservation) {
  const PointNoise noise{0.02, 0.0015};
  SlidingMapConfig config;
  config.refresh_positions = true;
  config.refresh_sigma_ratio = 0.5;
  SlidingMap map(config);
  map.maintain({Eigen::Vector3d(30.0, 0.0, -1.70)}, noise);
  map.move(make_pose(Eigen::Vector3d(-10.0, 0, 0), Eigen::Quaterniond::Identity()), Matrix6d::Zero());
  map.maintain({Eigen::Vector3d(20.0, 0.0, -1.80)}, noise);
  ASSERT_EQ(map.size(), 1u);
  EXPECT_NEAR(map.points()[0].z(), -1.70, 1e-12);
  map.move(make_pose(Eigen::Vector3d(-17.0, 0, 0), Eigen::Quaterniond::Identity()), Matrix6d::Zero());
  map.maintain({Eigen::Vector3d(3.0, 0.0, -1.80)}, noise);
  ASSERT_EQ(map.size(), 1u);
  EXPECT_NEAR(map.points()[0].z(), -1.80, 1e-12);
  SlidingMapConfig bad = config;
  bad.refresh_sigma_ratio = 0.0;
  EXPECT_THROW(SlidingMap{bad}, std::invalid_argument);
}

TEST(SlidingMap, DocumentedLifetimesOfUnobservedPoints) {
  const SlidingMapConfig config;
  const Matrix6d pose_cov = calibrate_covariance(Matrix6d::Zero(), CovarianceCalibration{});
  const PointNoise noise;
  EXPECT_NEAR(unobserved_lifetime_scans(20.0, noise, pose_cov, config.max_point_sigma_m), 220, 5);
  EXPECT_NEAR(unobserved_lifetime_scans(40.0, noise, pose_cov, config.max_point_sigma_m), 70, 3);
  EXPECT_NEAR(unobserved_lifetime_scans(80.0, noise, pose_cov, config.max_point_sigma_m), 7, 1);
}

TEST(SlidingMap, RangeBasedKeepsUnobservedPointsWithinTheCutOff) {
  SlidingMapConfig config;
  config.maintenance = "range";
  SlidingMap map(config);
  const PointNoise noise;
  std::vector<Eigen::Vector3d> scan{{10, 0, 0}, {0, 20, 0}, {0, 0, 79}};
  map.maintain(scan, noise);
  ASSERT_EQ(map.size(), 3u);
  const Matrix6d pose_cov = calibrate_covariance(Matrix6d::Zero(), CovarianceCalibration{});
  for (int k = 0; k < 300; ++k) map.move(Eigen::Isometry3d::Identity(), pose_cov);
  map.maintain(std::vector<Eigen::Vector3d>{}, noise);
  EXPECT_EQ(map.size(), 3u);  // covariance is no criterion here
  Eigen::Isometry3d up = Eigen::Isometry3d::Identity();
  up.translation() = Eigen::Vector3d(0, 0, 2.0);  // the sensor went down 2 m: the 79 m point is at 81 m
  map.move(up, pose_cov);
  const MaintenanceStats s = map.maintain(std::vector<Eigen::Vector3d>{}, noise);
  EXPECT_EQ(s.eliminated, 1);
  EXPECT_EQ(map.size(), 2u);
}

TEST(SlidingMap, BoundsPointsPerVoxelAndAssociatesByMahalanobis) {
  SlidingMapConfig config;
  config.max_points_per_voxel = 5;
  config.scan_voxel_m = 0.05;
  config.association = "mahalanobis";
  SlidingMap map(config);
  const PointNoise noise;
  std::vector<Eigen::Vector3d> dense;
  for (int i = 0; i < 20; ++i)
    for (int j = 0; j < 20; ++j) dense.emplace_back(10.0 + 0.05 * i, 0.05 * j, 0.0);  // 1 m x 1 m patch
  const MaintenanceStats s = map.maintain(dense, noise);
  EXPECT_EQ(s.size, 5);  // one voxel of 1 m holds five at most
  EXPECT_EQ(s.voxel_full, int(dense.size()) - 5);
  // The same points observed again associate (d² = 0) and add nothing.
  const std::vector<Eigen::Vector3d> again = map.points();
  const MaintenanceStats s2 = map.maintain(again, noise);
  EXPECT_EQ(s2.associated, 5);
  EXPECT_EQ(s2.added, 0);
  // Far from any map point in Mahalanobis terms: not associated.
  const MaintenanceStats s3 = map.maintain(std::vector<Eigen::Vector3d>{{10.3, 0.3, 0.6}}, noise);
  EXPECT_EQ(s3.associated, 0);
}

}  // namespace
}  // namespace gs
