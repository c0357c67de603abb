#include "stages/evaluate/align.hpp"

#include <Eigen/SVD>
#include <cassert>
#include <cmath>

namespace gs::evaluate {
namespace {
constexpr double kCollinearRatio = 0.01;  // √(σ₁/σ₀) below this: rotation about the path ill-posed
}

Alignment align_se3(const std::vector<Eigen::Vector3d>& p_ref,
                    const std::vector<Eigen::Vector3d>& p_est) {
  assert(p_ref.size() == p_est.size() && !p_ref.empty());
  const size_t n = p_ref.size();
  Alignment out;
  out.points = n;

  Eigen::Vector3d mu_ref = Eigen::Vector3d::Zero(), mu_est = Eigen::Vector3d::Zero();
  for (size_t i = 0; i < n; ++i) {
    mu_ref += p_ref[i];
    mu_est += p_est[i];
  }
  mu_ref /= double(n);
  mu_est /= double(n);

  // Cross-covariance Σ = 1/n Σ_i (p_ref_i − μ_ref)(p_est_i − μ_est)ᵀ (Umeyama eq. 38).
  Eigen::Matrix3d sigma = Eigen::Matrix3d::Zero();
  for (size_t i = 0; i < n; ++i) sigma += (p_ref[i] - mu_ref) * (p_est[i] - mu_est).transpose();
  sigma /= double(n);

  // Σ = U D Vᵀ; R = U S Vᵀ with S = diag(1, 1, det(U)·det(V)) so that R is a
  // rotation, never a reflection (Umeyama eqs. 39–40). t = μ_ref − R μ_est (eq. 41).
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(sigma, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d& U = svd.matrixU();
  const Eigen::Matrix3d& V = svd.matrixV();
  Eigen::Matrix3d S = Eigen::Matrix3d::Identity();
  if (U.determinant() * V.determinant() < 0.0) {
    S(2, 2) = -1.0;
    out.reflection_fixed = true;
  }
  const Eigen::Matrix3d R = U * S * V.transpose();
  out.T_ref_est.linear() = R;
  out.T_ref_est.translation() = mu_ref - R * mu_est;
  out.singular_values = svd.singularValues();
  // The rotation is unique when rank(Σ) >= 2 (Umeyama, Lemma); below that the
  // points lie on a line (or a point) and any rotation about it fits as well.
  // Nearly so in practice: a short straight drive whose sideways spread
  // (√σ₁) is under 1 % of its spread along the path (√σ₀) leaves the rotation
  // about the path to centimetre-level wiggles and the estimate's noise.
  const double s0 = out.singular_values(0);
  out.degenerate = !(s0 > 0.0) || out.singular_values(1) <= kCollinearRatio * kCollinearRatio * s0;

  double sum_sq = 0.0;
  for (size_t i = 0; i < n; ++i) sum_sq += (p_ref[i] - out.T_ref_est * p_est[i]).squaredNorm();
  out.rms_m = std::sqrt(sum_sq / double(n));
  return out;
}

}  // namespace gs::evaluate
