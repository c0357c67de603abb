// The plane math against direct computations and numerical differentiation.
#include "pipeline/plane.hpp"

#include <gtest/gtest.h>

#include <functional>
#include <random>

namespace gs {
namespace {

Eigen::Isometry3d random_pose(std::mt19937& rng, double rot = 0.6, double trans = 3.0) {
  std::normal_distribution<double> g(0.0, 1.0);
  Vector6d xi;
  for (int i = 0; i < 3; ++i) xi(i) = rot * g(rng);
  for (int i = 3; i < 6; ++i) xi(i) = trans * g(rng);
  return se3_exp(xi);
}

Eigen::Vector3d random_cp(std::mt19937& rng) {
  std::normal_distribution<double> g(0.0, 1.0);
  Eigen::Vector3d n(g(rng), g(rng), g(rng));
  n.normalize();
  std::uniform_real_distribution<double> u(0.5, 4.0);
  return u(rng) * n;
}

// Central differences of f: R³ → R³.
Eigen::Matrix3d numeric_jacobian3(const std::function<Eigen::Vector3d(const Eigen::Vector3d&)>& f,
                                  const Eigen::Vector3d& x, double h = 1e-6) {
  Eigen::Matrix3d J;
  for (int k = 0; k < 3; ++k) {
    Eigen::Vector3d dx = Eigen::Vector3d::Zero();
    dx(k) = h;
    J.col(k) = (f(x + dx) - f(x - dx)) / (2 * h);
  }
  return J;
}

// Central differences over a right perturbation of T.
Matrix36d numeric_pose_jacobian(const std::function<Eigen::Vector3d(const Eigen::Isometry3d&)>& f,
                                const Eigen::Isometry3d& T, double h = 1e-6) {
  Matrix36d J;
  for (int k = 0; k < 6; ++k) {
    Vector6d xi = Vector6d::Zero();
    xi(k) = h;
    J.col(k) = (f(T * se3_exp(xi)) - f(T * se3_exp(-xi))) / (2 * h);
  }
  return J;
}

TEST(Plane, HesseRoundTrip) {
  std::mt19937 rng(1);
  for (int k = 0; k < 20; ++k) {
    const Eigen::Vector3d cp = random_cp(rng);
    const HessePlane h = hesse_from_cp(cp);
    EXPECT_NEAR(h.n.norm(), 1.0, 1e-12);
    EXPECT_GT(h.d, 0.0);
    EXPECT_LT((cp_from_hesse(h) - cp).norm(), 1e-12);
    EXPECT_LT((cp_from_hesse({-h.n, -h.d}) - cp).norm(), 1e-12);
  }
}

// Eqs. (3)–(4) against a direct computation: transform three points of the
// plane and take the closest point of the plane through them.
TEST(Plane, TransformMatchesDirectComputation) {
  std::mt19937 rng(2);
  for (int k = 0; k < 50; ++k) {
    const Eigen::Vector3d cp_a = random_cp(rng);
    const Eigen::Isometry3d T_a_b = random_pose(rng);
    const HessePlane a = hesse_from_cp(cp_a);
    const Eigen::Vector3d u = a.n.unitOrthogonal(), w = a.n.cross(u);
    const Eigen::Vector3d p0 = cp_a + 1.3 * u, p1 = cp_a - 0.7 * w + 2.0 * u, p2 = cp_a + 3.0 * w;
    const Eigen::Isometry3d T_b_a = T_a_b.inverse();
    const Eigen::Vector3d q0 = T_b_a * p0, q1 = T_b_a * p1, q2 = T_b_a * p2;
    const Eigen::Vector3d n_b = (q1 - q0).cross(q2 - q0).normalized();
    const Eigen::Vector3d expected = n_b.dot(q0) * n_b;  // closest point to the origin of b
    EXPECT_LT((transform_cp(cp_a, T_a_b) - expected).norm(), 1e-9);
    // And back.
    EXPECT_LT((transform_cp(transform_cp(cp_a, T_a_b), T_b_a) - cp_a).norm(), 1e-9);
  }
}

// Eq. (17) against numerical differentiation: the paper's formula holds.
TEST(Plane, Eq17MatchesNumericalDifferentiation) {
  std::mt19937 rng(3);
  for (int k = 0; k < 50; ++k) {
    const Eigen::Vector3d cp = random_cp(rng);
    const Eigen::Isometry3d T = random_pose(rng, 0.3, 1.0);
    const Eigen::Matrix3d analytic = transform_cp_jacobian_plane(cp, T);
    const Eigen::Matrix3d numeric = numeric_jacobian3(
        [&](const Eigen::Vector3d& x) { return transform_cp(x, T); }, cp);
    EXPECT_LT((analytic - numeric).norm(), 1e-6 * (1 + numeric.norm())) << analytic << "\n\n"
                                                                        << numeric;
  }
}

TEST(Plane, TransformPoseJacobianMatchesNumerical) {
  std::mt19937 rng(4);
  for (int k = 0; k < 50; ++k) {
    const Eigen::Vector3d cp = random_cp(rng);
    const Eigen::Isometry3d T = random_pose(rng);
    const Matrix36d analytic = transform_cp_jacobian_pose(cp, T);
    const Matrix36d numeric = numeric_pose_jacobian(
        [&](const Eigen::Isometry3d& X) { return transform_cp(cp, X); }, T);
    EXPECT_LT((analytic - numeric).norm(), 1e-6 * (1 + numeric.norm()));
  }
}

TEST(Plane, FitResidualAndEq10Jacobian) {
  std::mt19937 rng(5);
  std::normal_distribution<double> g(0.0, 2.0);
  for (int k = 0; k < 50; ++k) {
    const Eigen::Vector3d cp = random_cp(rng);
    const Eigen::Vector3d p(g(rng), g(rng), g(rng));
    const HessePlane h = hesse_from_cp(cp);
    EXPECT_NEAR(cp_fit_residual(cp, p), h.n.dot(p) - h.d, 1e-12);  // eq. (8) is the distance
    const Eigen::RowVector3d analytic = cp_fit_jacobian(cp, p);
    Eigen::RowVector3d numeric;
    for (int c = 0; c < 3; ++c) {
      Eigen::Vector3d dx = Eigen::Vector3d::Zero();
      dx(c) = 1e-6;
      numeric(c) = (cp_fit_residual(cp + dx, p) - cp_fit_residual(cp - dx, p)) / 2e-6;
    }
    EXPECT_LT((analytic - numeric).norm(), 1e-7 * (1 + numeric.norm()));
  }
  // Eq. (9): the variance of the distance is nᵀ Σ n.
  const Eigen::Vector3d cp(0, 0, -1.8);
  Eigen::Matrix3d cov = Eigen::Matrix3d::Identity() * 1e-4;
  cov(2, 2) = 4e-4;
  EXPECT_NEAR(cp_fit_information(cp, cov), 1.0 / 4e-4, 1e-6);
}

TEST(Plane, Eq19ResidualIsZeroForAConsistentObservation) {
  std::mt19937 rng(6);
  for (int k = 0; k < 20; ++k) {
    const Eigen::Vector3d cp_w = random_cp(rng);
    const Eigen::Isometry3d T_w_j = random_pose(rng);
    const Eigen::Vector3d cp_j = transform_cp(cp_w, T_w_j);
    EXPECT_LT(plane_residual(cp_w, T_w_j, cp_j).norm(), 1e-9);
    EXPECT_LT((plane_residual(cp_w, T_w_j, cp_j) -
               (cp_w - transform_cp(cp_j, T_w_j.inverse()))).norm(), 1e-9);
  }
}

TEST(Plane, Eq19ExactJacobiansMatchNumerical) {
  std::mt19937 rng(7);
  for (int k = 0; k < 50; ++k) {
    const Eigen::Vector3d cp_w = random_cp(rng);
    const Eigen::Isometry3d T_w_j = random_pose(rng);
    // An observation slightly off the prediction: the Jacobians hold off the optimum too.
    const Eigen::Vector3d cp_j = transform_cp(cp_w, T_w_j) + Eigen::Vector3d(0.02, -0.01, 0.03);
    const PlaneResidualJacobians J = plane_residual_jacobians(cp_w, T_w_j, cp_j);
    EXPECT_LT((J.J_landmark - numeric_jacobian3([&](const Eigen::Vector3d& x) {
                 return plane_residual(x, T_w_j, cp_j);
               }, cp_w)).norm(), 1e-7);
    const Matrix36d num_pose = numeric_pose_jacobian(
        [&](const Eigen::Isometry3d& X) { return plane_residual(cp_w, X, cp_j); }, T_w_j);
    EXPECT_LT((J.J_pose - num_pose).norm(), 1e-6 * (1 + num_pose.norm())) << J.J_pose << "\n\n"
                                                                         << num_pose;
    const Eigen::Matrix3d num_obs = numeric_jacobian3(
        [&](const Eigen::Vector3d& x) { return plane_residual(cp_w, T_w_j, x); }, cp_j);
    EXPECT_LT((J.J_observation - num_obs).norm(), 1e-6 * (1 + num_obs.norm()));
  }
}

// Eq. (21) is the exact rotation Jacobian with the terms in t dropped: equal
// when t = 0 (up to the perturbation side: left, δR R, for eq. 21).
TEST(Plane, Eq21IsTheExactJacobianWithoutTranslationTerms) {
  std::mt19937 rng(8);
  const Eigen::Vector3d cp_j = random_cp(rng);
  Eigen::Isometry3d T_w_j = random_pose(rng);
  T_w_j.translation().setZero();
  const Eigen::Vector3d cp_w = transform_cp(cp_j, T_w_j.inverse());
  const PlaneResidualJacobians J = plane_residual_jacobians(cp_w, T_w_j, cp_j);
  const HessePlane h = hesse_from_cp(cp_j);
  const Eigen::Vector3d n_w = T_w_j.linear() * h.n;
  // Right perturbation ω = Rᵀ ω_left: J_right = J_left R.
  const Eigen::Matrix3d J_left = J.J_pose.leftCols<3>() * T_w_j.linear().transpose();
  // eq. (21) −d^j (R n^j)^∧, sign per r = Π^w − f: here +d^j [n^w]×.
  EXPECT_LT((J_left - h.d * hat(n_w)).norm(), 1e-9);
}

TEST(Plane, AnchoredResidualJacobiansMatchNumerical) {
  std::mt19937 rng(9);
  for (int k = 0; k < 30; ++k) {
    const Eigen::Isometry3d T_w_a = random_pose(rng), T_w_j = random_pose(rng);
    const Eigen::Vector3d cp_a = random_cp(rng);
    const Eigen::Vector3d cp_j =
        transform_cp(cp_a, T_w_a.inverse() * T_w_j) + Eigen::Vector3d(0.01, 0.02, -0.02);
    const AnchoredResidualJacobians J = anchored_plane_residual_jacobians(cp_a, T_w_a, T_w_j, cp_j);
    const Matrix36d num_a = numeric_pose_jacobian(
        [&](const Eigen::Isometry3d& X) { return anchored_plane_residual(cp_a, X, T_w_j, cp_j); },
        T_w_a);
    const Matrix36d num_j = numeric_pose_jacobian(
        [&](const Eigen::Isometry3d& X) { return anchored_plane_residual(cp_a, T_w_a, X, cp_j); },
        T_w_j);
    EXPECT_LT((J.J_anchor_pose - num_a).norm(), 1e-6 * (1 + num_a.norm()));
    EXPECT_LT((J.J_pose - num_j).norm(), 1e-6 * (1 + num_j.norm()));
  }
}

TEST(Plane, Chi2Quantiles) {
  EXPECT_NEAR(chi2_quantile(1, 0.95), 3.841459, 1e-5);
  EXPECT_NEAR(chi2_quantile(2, 0.95), 5.991465, 1e-5);
  EXPECT_NEAR(chi2_quantile(3, 0.95), 7.814728, 1e-5);
  EXPECT_NEAR(chi2_quantile(3, 0.99), 11.344867, 1e-5);
  EXPECT_NEAR(chi2_quantile(3, 0.999), 16.266236, 1e-5);
}

TEST(Plane, NormalAngle) {
  EXPECT_NEAR(normal_angle({0, 0, 2}, {0, 0, -1}), 0.0, 1e-12);
  EXPECT_NEAR(normal_angle({0, 0, 2}, {0, 1, 0}), M_PI / 2, 1e-12);
}

}  // namespace
}  // namespace gs
