#include "pipeline/geometry.hpp"

#include <gtest/gtest.h>

#include <random>

namespace {

gs::Vector6d random_twist(std::mt19937& rng, double scale) {
  std::normal_distribution<double> n(0.0, scale);
  gs::Vector6d xi;
  for (int i = 0; i < 6; ++i) xi[i] = n(rng);
  return xi;
}

TEST(Geometry, ExpLogRoundTrip) {
  std::mt19937 rng(1);
  for (int i = 0; i < 100; ++i) {
    const gs::Vector6d xi = random_twist(rng, 0.8);
    EXPECT_LT((gs::se3_log(gs::se3_exp(xi)) - xi).norm(), 1e-9);
  }
  EXPECT_LT((gs::se3_log(gs::se3_exp(gs::Vector6d::Zero()))).norm(), 1e-15);
}

TEST(Geometry, AdjointMovesPerturbations) {
  std::mt19937 rng(2);
  const Eigen::Isometry3d T = gs::se3_exp(random_twist(rng, 1.0));
  const gs::Vector6d xi = random_twist(rng, 0.1);
  const Eigen::Isometry3d lhs = T * gs::se3_exp(xi) * T.inverse();
  const Eigen::Isometry3d rhs = gs::se3_exp(gs::se3_adjoint(T) * xi);
  EXPECT_LT((lhs.matrix() - rhs.matrix()).norm(), 1e-9);
}

TEST(Geometry, RightJacobianMatchesNumerical) {
  std::mt19937 rng(3);
  const Eigen::Vector3d w = random_twist(rng, 0.7).head<3>();
  const Eigen::Matrix3d Jr = gs::so3_right_jacobian(w);
  const double h = 1e-6;
  for (int k = 0; k < 3; ++k) {
    const Eigen::Vector3d d = Eigen::Vector3d::Unit(k) * h;
    // Exp(w)⁻¹ Exp(w + d) ≈ Exp(Jr d)
    const Eigen::Vector3d numeric = gs::so3_log(gs::so3_exp(w).transpose() * gs::so3_exp(w + d)) / h;
    EXPECT_LT((numeric - Jr.col(k)).norm(), 1e-5);
  }
}

TEST(Geometry, InterpolateEndsAndMiddle) {
  std::mt19937 rng(4);
  const Eigen::Isometry3d a = gs::se3_exp(random_twist(rng, 1.0));
  const Eigen::Isometry3d b = gs::se3_exp(random_twist(rng, 1.0));
  EXPECT_LT((gs::interpolate(a, b, 0.0).matrix() - a.matrix()).norm(), 1e-12);
  EXPECT_LT((gs::interpolate(a, b, 1.0).matrix() - b.matrix()).norm(), 1e-9);
  const Eigen::Isometry3d m = gs::interpolate(a, b, 0.5);
  EXPECT_LT((gs::interpolate(a, m, 1.0).matrix() - m.matrix()).norm(), 1e-9);
  EXPECT_NEAR(gs::rotation_angle((a.inverse() * m).rotation()),
              gs::rotation_angle((m.inverse() * b).rotation()), 1e-9);
}

TEST(Geometry, RotationAngleSmall) {
  const Eigen::Matrix3d R = gs::so3_exp(Eigen::Vector3d(1e-7, 0, 0));
  EXPECT_NEAR(gs::rotation_angle(R), 1e-7, 1e-12);
}

}  // namespace
