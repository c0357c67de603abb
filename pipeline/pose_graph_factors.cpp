// The residuals of the pose graph in plain Eigen, and the checks of its Ceres
// factors (pose_graph.hpp; the factors are in pose_graph_factors.hpp).
#include <ceres/gradient_checker.h>

#include <algorithm>
#include <array>
#include <memory>
#include <string>
#include <vector>

#include "pipeline/plane.hpp"
#include "pipeline/pose_graph.hpp"
#include "pipeline/pose_graph_factors.hpp"

namespace gs::pose_graph {
using namespace internal;

Vector6d relative_pose_residual(const Eigen::Isometry3d& T_world_from, const Eigen::Isometry3d& T_world_to,
                                const Eigen::Isometry3d& T_from_to_measured) {
  return se3_log(T_from_to_measured.inverse() * T_world_from.inverse() * T_world_to);
}

Eigen::Matrix3d plane_residual_covariance(const Eigen::Vector3d& cp_anchor,
                                          const Eigen::Isometry3d& T_world_anchor,
                                          const Eigen::Isometry3d& T_world_kf,
                                          const PlaneObservation& observation) {
  const AnchoredResidualJacobians J =
      anchored_plane_residual_jacobians(cp_anchor, T_world_anchor, T_world_kf, observation.cp_kf);
  const Eigen::Matrix3d cov = J.J_observation * observation.cov * J.J_observation.transpose();
  return 0.5 * (cov + cov.transpose());
}

Eigen::Matrix3d world_plane_residual_covariance(const Eigen::Vector3d& cp_world, const Eigen::Isometry3d& T_world_kf,
                                                const PlaneObservation& observation) {
  const PlaneResidualJacobians J = plane_residual_jacobians(cp_world, T_world_kf, observation.cp_kf);
  const Eigen::Matrix3d cov = J.J_observation * observation.cov * J.J_observation.transpose();
  return 0.5 * (cov + cov.transpose());
}

Eigen::Vector3d tilt_residual(const Eigen::Isometry3d& T_world_kf, const TiltObservation& o) {
  return T_world_kf.linear().transpose() * o.up_world - o.up_kf;
}

Matrix6d compose_covariance(const Matrix6d& cov_ab, const Eigen::Isometry3d& T_b_c, const Matrix6d& cov_bc) {
  const Matrix6d Ad = se3_adjoint(T_b_c.inverse());
  return Ad * cov_ab * Ad.transpose() + cov_bc;
}

// ---------------------------------------------------------------------------
// Checks.

namespace {
JacobianCheck run_checker(const ceres::CostFunction& f, const std::vector<const ceres::Manifold*>& manifolds,
                          const std::vector<const double*>& params) {
  ceres::NumericDiffOptions nd;
  nd.relative_step_size = 1e-7;
  ceres::GradientChecker checker(&f, &manifolds, nd);
  ceres::GradientChecker::ProbeResults results;
  JacobianCheck out;
  const bool probe_ok = checker.Probe(params.data(), 1e-5, &results);
  out.max_relative_error = results.maximum_relative_error;
  double scale = 1.0;
  for (size_t b = 0; b < results.local_jacobians.size(); ++b) {
    out.max_abs_error = std::max(
        out.max_abs_error, (results.local_jacobians[b] - results.local_numeric_jacobians[b]).cwiseAbs().maxCoeff());
    scale = std::max(scale, results.local_jacobians[b].cwiseAbs().maxCoeff());
  }
  // GradientChecker's relative test fails on entries that are zero up to
  // round-off (1e-15 against 1e-13); judge by the error relative to the
  // Jacobian's largest entry instead.
  out.ok = results.return_value && out.max_abs_error <= 1e-6 * scale;
  if (!probe_ok) out.message = results.error_log;
  return out;
}

// The factor's residual r against the closed form it should equal.
void compare_residual(const Eigen::VectorXd& r, const Eigen::VectorXd& expected, const std::string& what,
                      JacobianCheck* out) {
  const double error = (r - expected).cwiseAbs().maxCoeff();
  out->max_abs_error = std::max(out->max_abs_error, error);
  if (error > 1e-9 * std::max(1.0, expected.cwiseAbs().maxCoeff())) {
    out->ok = false;
    out->message += "residual differs from " + what + " by " + std::to_string(error);
  }
}
}  // namespace

JacobianCheck check_plane_factor(const Eigen::Vector3d& cp_anchor, const Eigen::Isometry3d& T_world_anchor,
                                 const Eigen::Isometry3d& T_world_kf, const PlaneObservation& observation) {
  const Eigen::Matrix3d cov = plane_residual_covariance(cp_anchor, T_world_anchor, T_world_kf, observation);
  PlaneFactor f(observation.cp_kf, cov);
  Se3Manifold manifold;
  const PoseBlock a = to_block(T_world_anchor), j = to_block(T_world_kf);
  return run_checker(f, {nullptr, &manifold, &manifold}, {cp_anchor.data(), a.data(), j.data()});
}

JacobianCheck check_world_plane_factor(const Eigen::Vector3d& cp_world, const Eigen::Isometry3d& T_world_kf,
                                       const PlaneObservation& observation) {
  const Eigen::Matrix3d cov = world_plane_residual_covariance(cp_world, T_world_kf, observation);
  WorldPlaneFactor f(observation.cp_kf, cov);
  Se3Manifold manifold;
  const PoseBlock j = to_block(T_world_kf);
  return run_checker(f, {nullptr, &manifold}, {cp_world.data(), j.data()});
}

JacobianCheck check_relative_pose_factor(const Eigen::Isometry3d& T_world_from, const Eigen::Isometry3d& T_world_to,
                                         const RelativeEdge& edge) {
  std::unique_ptr<ceres::CostFunction> f(RelativePoseFactor::create(edge));
  Se3Manifold manifold;
  const PoseBlock a = to_block(T_world_from), b = to_block(T_world_to);
  JacobianCheck out = run_checker(*f, {&manifold, &manifold}, {a.data(), b.data()});
  // The factor's residual is S · Log(E) exactly (gs::se3_log).
  const double* params[2] = {a.data(), b.data()};
  Vector6d r;
  f->Evaluate(params, r.data(), nullptr);
  const Vector6d expected = sqrt_information<6>(edge.cov) * relative_pose_residual(T_world_from, T_world_to, edge.T_from_to);
  compare_residual(r, expected, "S Log(E)", &out);
  return out;
}

JacobianCheck check_biased_relative_pose_factor(const Eigen::Isometry3d& T_world_from,
                                                const Eigen::Isometry3d& T_world_to, const RelativeEdge& edge,
                                                const Eigen::Vector2d& bias_rad_per_m) {
  std::unique_ptr<ceres::CostFunction> f(BiasedRelativePoseFactor::create(edge));
  Se3Manifold manifold;
  const PoseBlock a = to_block(T_world_from), b = to_block(T_world_to);
  std::array<double, 2> bias = {bias_rad_per_m.x(), bias_rad_per_m.y()};
  JacobianCheck out = run_checker(*f, {&manifold, &manifold, nullptr}, {a.data(), b.data(), bias.data()});
  const double* params[3] = {a.data(), b.data(), bias.data()};
  Vector6d r;
  f->Evaluate(params, r.data(), nullptr);
  const Vector6d expected = sqrt_information<6>(edge.cov) *
                            relative_pose_residual(T_world_from, T_world_to, unbiased(edge, bias_rad_per_m).T_from_to);
  compare_residual(r, expected, "S Log((T B^-1)^-1 T_a^-1 T_b)", &out);
  return out;
}

JacobianCheck check_tilt_factor(const Eigen::Isometry3d& T_world_kf, const TiltObservation& observation) {
  std::unique_ptr<ceres::CostFunction> f(TiltFactor::create(observation));
  Se3Manifold manifold;
  const PoseBlock x = to_block(T_world_kf);
  JacobianCheck out = run_checker(*f, {&manifold}, {x.data()});
  const double* params[1] = {x.data()};
  Eigen::Vector3d r;
  f->Evaluate(params, r.data(), nullptr);
  const Eigen::Vector3d expected = tilt_residual(T_world_kf, observation) / observation.sigma_rad;
  compare_residual(r, expected, "tilt_residual / sigma", &out);
  return out;
}

double check_se3_manifold(const Eigen::Isometry3d& T, const Vector6d& delta) {
  Se3Manifold m;
  const PoseBlock x = to_block(T);
  double err = 0.0;
  // Plus against se3_exp, Minus as its inverse.
  PoseBlock y;
  m.Plus(x.data(), delta.data(), y.data());
  const Eigen::Isometry3d Ty = from_block(y.data()), Te = T * se3_exp(delta);
  err = std::max(err, (Ty.matrix() - Te.matrix()).cwiseAbs().maxCoeff());
  Vector6d back;
  m.Minus(y.data(), x.data(), back.data());
  err = std::max(err, (back - delta).cwiseAbs().maxCoeff());
  // PlusJacobian by central differences, and MinusJacobian · PlusJacobian = I.
  Eigen::Matrix<double, 7, 6, Eigen::RowMajor> P;
  m.PlusJacobian(x.data(), P.data());
  const double h = 1e-6;
  for (int c = 0; c < 6; ++c) {
    Vector6d dp = Vector6d::Zero(), dm = Vector6d::Zero();
    dp[c] = h;
    dm[c] = -h;
    PoseBlock yp, ym;
    m.Plus(x.data(), dp.data(), yp.data());
    m.Plus(x.data(), dm.data(), ym.data());
    // Same quaternion hemisphere as x (to_block may flip the sign of q).
    for (PoseBlock* yy : {&yp, &ym}) {
      double dot = 0;
      for (int i = 3; i < 7; ++i) dot += (*yy)[size_t(i)] * x[size_t(i)];
      if (dot < 0)
        for (int i = 3; i < 7; ++i) (*yy)[size_t(i)] = -(*yy)[size_t(i)];
    }
    for (int r = 0; r < 7; ++r)
      err = std::max(err, std::abs((yp[size_t(r)] - ym[size_t(r)]) / (2 * h) - P(r, c)));
  }
  Eigen::Matrix<double, 6, 7, Eigen::RowMajor> Pm;
  m.MinusJacobian(x.data(), Pm.data());
  err = std::max(err, (Pm * P - Matrix6d::Identity()).cwiseAbs().maxCoeff());
  return err;
}

}  // namespace gs::pose_graph
