#include "pipeline/plane.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>

namespace gs {

Eigen::Vector3d cp_from_hesse(const HessePlane& plane) { return plane.d * plane.n; }  // eq. (4)

HessePlane hesse_from_cp(const Eigen::Vector3d& cp) {
  const double d = cp.norm();
  assert(d > kMinCpNorm && "CP plane through the origin of its frame (singular)");
  return {cp / d, d};
}

double signed_distance(const Eigen::Vector3d& cp, const Eigen::Vector3d& p) {
  return cp_fit_residual(cp, p);
}

Eigen::Vector3d transform_cp(const Eigen::Vector3d& cp_a, const Eigen::Isometry3d& T_a_b) {
  const HessePlane a = hesse_from_cp(cp_a);
  const Eigen::Matrix3d R = T_a_b.linear();
  const Eigen::Vector3d t = T_a_b.translation();
  const Eigen::Vector3d n_b = R.transpose() * a.n;  // eq. (3)
  const double d_b = a.d - a.n.dot(t);              // eq. (3)
  return d_b * n_b;                                 // eq. (4)
}

Eigen::Matrix3d transform_cp_jacobian_plane(const Eigen::Vector3d& cp_a,
                                            const Eigen::Isometry3d& T_a_b) {
  // f(Π) = (1 − Πᵀt/‖Π‖²) Rᵀ Π; differentiating gives eq. (17) term by term:
  //   ∂f/∂Π = Rᵀ − (Rᵀ Π tᵀ + Πᵀt Rᵀ)/‖Π‖² + 2 Πᵀt Rᵀ Π Πᵀ/‖Π‖⁴.
  const Eigen::Vector3d& P = cp_a;
  const double s2 = P.squaredNorm();
  assert(s2 > kMinCpNorm * kMinCpNorm);
  const Eigen::Matrix3d Rt = T_a_b.linear().transpose();
  const Eigen::Vector3d t = T_a_b.translation();
  const double Pt = P.dot(t);
  return Rt - (Rt * P * t.transpose() + Pt * Rt) / s2 +
         2.0 * Pt * Rt * P * P.transpose() / (s2 * s2);  // eq. (17)
}

Matrix36d transform_cp_jacobian_pose(const Eigen::Vector3d& cp_a, const Eigen::Isometry3d& T_a_b) {
  // T_a_b Exp([ω, v]): R → R Exp(ω), t → t + R v. Then
  //   n^b → Exp(ω)ᵀ n^b ≈ n^b + [n^b]× ω,   d^b → d^b − (n^b)ᵀ v.
  const HessePlane a = hesse_from_cp(cp_a);
  const Eigen::Vector3d n_b = T_a_b.linear().transpose() * a.n;
  const double d_b = a.d - a.n.dot(T_a_b.translation());
  Matrix36d J;
  J.leftCols<3>() = d_b * hat(n_b);
  J.rightCols<3>() = -n_b * n_b.transpose();
  return J;
}

double cp_fit_residual(const Eigen::Vector3d& cp, const Eigen::Vector3d& p) {
  const double s = cp.norm();
  assert(s > kMinCpNorm);
  return p.dot(cp) / s - s;  // eq. (8)
}

Eigen::RowVector3d cp_fit_jacobian(const Eigen::Vector3d& cp, const Eigen::Vector3d& p) {
  const double s = cp.norm();
  assert(s > kMinCpNorm);
  // eq. (10): pᵀ/‖Π‖ − Πᵀ/‖Π‖ − (pᵀΠ) Πᵀ/‖Π‖³
  return (p.transpose() - cp.transpose()) / s - p.dot(cp) * cp.transpose() / (s * s * s);
}

double cp_fit_information(const Eigen::Vector3d& cp, const Eigen::Matrix3d& cov_p) {
  const double var = cp.dot(cov_p * cp) / cp.squaredNorm();  // eq. (9)
  return 1.0 / var;
}

Eigen::Vector3d plane_residual(const Eigen::Vector3d& cp_w, const Eigen::Isometry3d& T_w_j,
                               const Eigen::Vector3d& cp_j) {
  const HessePlane j = hesse_from_cp(cp_j);
  const Eigen::Vector3d n_w = T_w_j.linear() * j.n;
  // eq. (19): Π^w − d^j R n^j − (R n^j)ᵀ t (R n^j)
  return cp_w - j.d * n_w - n_w.dot(T_w_j.translation()) * n_w;
}

PlaneResidualJacobians plane_residual_jacobians(const Eigen::Vector3d& cp_w,
                                                const Eigen::Isometry3d& T_w_j,
                                                const Eigen::Vector3d& cp_j) {
  const HessePlane j = hesse_from_cp(cp_j);
  const Eigen::Matrix3d R = T_w_j.linear();
  const Eigen::Vector3d t = T_w_j.translation();
  const Eigen::Vector3d n_w = R * j.n;
  const double d_w = j.d + n_w.dot(t);
  const Eigen::Matrix3d N = hat(n_w);
  PlaneResidualJacobians J;
  J.J_landmark = Eigen::Matrix3d::Identity();  // eq. (20)
  // Exact rotation Jacobian; eq. (21) approximates it by −d^j (R n^j)^∧.
  J.J_pose.leftCols<3>() = (d_w * N + n_w * t.transpose() * N) * R;
  // eq. (22), for the right perturbation t → t + R v.
  J.J_pose.rightCols<3>() = -n_w * n_w.transpose() * R;
  // r = Π^w − f(Π^j, T_j_w), f of eqs. (3)–(4): ∂r/∂Π^j = −eq. (17).
  J.J_observation = -transform_cp_jacobian_plane(cp_j, T_w_j.inverse());
  return J;
}

Eigen::Vector3d anchored_plane_residual(const Eigen::Vector3d& cp_a, const Eigen::Isometry3d& T_w_a,
                                        const Eigen::Isometry3d& T_w_j,
                                        const Eigen::Vector3d& cp_j) {
  return plane_residual(cp_a, T_w_a.inverse() * T_w_j, cp_j);  // eq. (19) in frame a
}

AnchoredResidualJacobians anchored_plane_residual_jacobians(const Eigen::Vector3d& cp_a,
                                                            const Eigen::Isometry3d& T_w_a,
                                                            const Eigen::Isometry3d& T_w_j,
                                                            const Eigen::Vector3d& cp_j) {
  const Eigen::Isometry3d T_a_j = T_w_a.inverse() * T_w_j;
  const PlaneResidualJacobians J = plane_residual_jacobians(cp_a, T_a_j, cp_j);
  AnchoredResidualJacobians out;
  out.J_landmark = J.J_landmark;
  out.J_observation = J.J_observation;
  // T_w_j Exp(ξ_j): T_a_j Exp(ξ_j).  T_w_a Exp(ξ_a): Exp(−ξ_a) T_a_j = T_a_j Exp(−Ad(T_j_a) ξ_a).
  out.J_pose = J.J_pose;
  out.J_anchor_pose = -J.J_pose * se3_adjoint(T_a_j.inverse());
  return out;
}

double normal_angle(const Eigen::Vector3d& cp_a, const Eigen::Vector3d& cp_b) {
  const double c = std::abs(cp_a.normalized().dot(cp_b.normalized()));
  return std::acos(std::min(1.0, c));
}

namespace {
double chi2_cdf(int dof, double x) {
  if (x <= 0) return 0.0;
  const double pi = 3.14159265358979323846;
  switch (dof) {
    case 1: return std::erf(std::sqrt(x / 2));
    case 2: return 1.0 - std::exp(-x / 2);
    default: return std::erf(std::sqrt(x / 2)) - std::sqrt(2 * x / pi) * std::exp(-x / 2);
  }
}
}  // namespace

double chi2_quantile(int dof, double p) {
  assert(dof >= 1 && dof <= 3 && p > 0 && p < 1);
  double lo = 0.0, hi = 1.0;
  while (chi2_cdf(dof, hi) < p) hi *= 2;
  for (int i = 0; i < 200 && hi - lo > 1e-12 * hi; ++i) {
    const double mid = 0.5 * (lo + hi);
    (chi2_cdf(dof, mid) < p ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

}  // namespace gs
