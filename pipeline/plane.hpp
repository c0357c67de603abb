// Infinite planes in Closest-Point (CP) form (paper §III-B): Π^a = d^a n^a,
// the point of the plane closest to the origin of frame a, with the Hesse
// form (HF) [n^a, d^a], (n^a)ᵀ p^a = d^a (eq. 1), as the intermediate.
//
// Shared by ground-fit, associate, optimize and loop-close: conversions, the
// transform of a plane between frames (eqs. 3–4) with its Jacobians, the CP
// fit residual (8) and its Jacobian (10), the association function f and
// ∂f/∂Π (eq. 17), and the SE3-plane residual (19) with its exact Jacobians.
//
// Frames follow DESIGN.md: T_a_b maps points of frame b into frame a
// (p_a = T_a_b p_b, the paper's T_b^a). Pose perturbations are on the right,
// T ⊞ ξ = T · Exp(ξ), ξ = [ω, v] (pipeline/geometry.hpp).
//
// Singularity: CP is undefined for a plane through the origin of its frame
// (‖Π‖ = 0, the normal is lost). The project ANCHORS every landmark in the
// frame of its first observing key-frame, whose LiDAR sits ~1–2 m above the
// ground, so ‖Π‖ stays far from 0; functions that divide by ‖Π‖ assert
// ‖Π‖ > kMinCpNorm (a plane that close to a frame's origin is rejected by
// the stages before it gets here, ground-fit's min_plane_distance_m).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "pipeline/geometry.hpp"

namespace gs {

using Matrix36d = Eigen::Matrix<double, 3, 6>;

// Smallest ‖Π‖ the plane math accepts [m] (asserted; see the header comment).
constexpr double kMinCpNorm = 1e-6;

struct HessePlane {
  Eigen::Vector3d n = Eigen::Vector3d::UnitZ();  // unit normal
  double d = 0.0;                                // nᵀ p = d for points p on the plane [m]
};

// HF → CP: Π = d n (eq. 4). Any sign of d gives the same Π.
Eigen::Vector3d cp_from_hesse(const HessePlane& plane);
// CP → HF with d = ‖Π‖ ≥ 0 and n = Π / ‖Π‖ (n points from the origin to the plane).
HessePlane hesse_from_cp(const Eigen::Vector3d& cp);
// Signed distance of p to the plane (positive on the far side from the origin).
double signed_distance(const Eigen::Vector3d& cp, const Eigen::Vector3d& p);

// Eqs. (3)–(4): the plane given in frame a, expressed in frame b, with
// T_a_b = T_b^a (p_a = R p_b + t):
//   n^b = Rᵀ n^a,  d^b = d^a − (n^a)ᵀ t,  Π^b = d^b n^b.
// This is the association function f of eq. (14): f(Π^{i+1}, T_i^{i+1}) =
// transform_cp(cp_{i+1}, T_{i+1}_{i}).
Eigen::Vector3d transform_cp(const Eigen::Vector3d& cp_a, const Eigen::Isometry3d& T_a_b);

// ∂Π^b/∂Π^a: eq. (17) with R, t of T_a_b. Checked against numerical
// differentiation in plane_test; the paper's formula is right.
Eigen::Matrix3d transform_cp_jacobian_plane(const Eigen::Vector3d& cp_a,
                                            const Eigen::Isometry3d& T_a_b);
// ∂Π^b/∂ξ for T_a_b ⊞ ξ (right perturbation, [ω, v]):
//   [d^b [n^b]×,  −n^b (n^b)ᵀ].
Matrix36d transform_cp_jacobian_pose(const Eigen::Vector3d& cp_a, const Eigen::Isometry3d& T_a_b);

// Eq. (8): r_i = p_iᵀ Π / ‖Π‖ − ‖Π‖, the signed point-to-plane distance.
double cp_fit_residual(const Eigen::Vector3d& cp, const Eigen::Vector3d& p);
// Eq. (10): J_i = ∂r_i/∂Π (a row), at the linearization point cp.
Eigen::RowVector3d cp_fit_jacobian(const Eigen::Vector3d& cp, const Eigen::Vector3d& p);
// Eq. (9): Ω_{r_i} = (Πᵀ Σ_p Π / ‖Π‖²)⁻¹, the information of r_i.
double cp_fit_information(const Eigen::Vector3d& cp, const Eigen::Matrix3d& cov_p);

// Eq. (19): the SE3-plane residual of a landmark Π^w observed as Π^j by the
// frame with pose T_w_j:
//   r = Π^w − d^j R n^j − (R n^j)ᵀ t (R n^j)  =  Π^w − transform_cp(Π^j, T_w_j⁻¹).
Eigen::Vector3d plane_residual(const Eigen::Vector3d& cp_w, const Eigen::Isometry3d& T_w_j,
                               const Eigen::Vector3d& cp_j);

struct PlaneResidualJacobians {
  Eigen::Matrix3d J_landmark;     // ∂r/∂Π^w = I (eq. 20)
  Matrix36d J_pose;               // ∂r/∂ξ_j for T_w_j ⊞ ξ_j, [ω, v]
  Eigen::Matrix3d J_observation;  // ∂r/∂Π^j: propagates Σ_Π^j into the frame of the residual
};
// Exact Jacobians of eq. (19), with n^w = R n^j and d^w = d^j + (n^w)ᵀ t:
//   ∂r/∂ω = (d^w [n^w]× + n^w tᵀ [n^w]×) R
//         (eq. 21, J_R ≈ −d^j (R n^j)^∧, is this with the terms in t dropped,
//          d^w → d^j, and a left perturbation of R);
//   ∂r/∂v = −n^w (n^w)ᵀ R
//         (eq. 22 is n nᵀ for a perturbation of t in the world frame; the
//          sign follows r = Π^w − f, eq. 22 drops it).
PlaneResidualJacobians plane_residual_jacobians(const Eigen::Vector3d& cp_w,
                                                const Eigen::Isometry3d& T_w_j,
                                                const Eigen::Vector3d& cp_j);

// Eq. (19) with the landmark anchored in the frame of key-frame a (DESIGN.md:
// no landmark at CP's singularity): the world frame of (19) is replaced by
// frame a, T_a_j = T_w_a⁻¹ T_w_j,
//   r = Π^a − transform_cp(Π^j, T_a_j⁻¹).
Eigen::Vector3d anchored_plane_residual(const Eigen::Vector3d& cp_a, const Eigen::Isometry3d& T_w_a,
                                        const Eigen::Isometry3d& T_w_j,
                                        const Eigen::Vector3d& cp_j);
struct AnchoredResidualJacobians {
  Eigen::Matrix3d J_landmark;     // ∂r/∂Π^a = I
  Matrix36d J_anchor_pose;        // ∂r/∂ξ_a for T_w_a ⊞ ξ_a
  Matrix36d J_pose;               // ∂r/∂ξ_j for T_w_j ⊞ ξ_j
  Eigen::Matrix3d J_observation;  // ∂r/∂Π^j
};
// When a = j the pose Jacobians are zero (the residual does not depend on the pose).
AnchoredResidualJacobians anchored_plane_residual_jacobians(const Eigen::Vector3d& cp_a,
                                                            const Eigen::Isometry3d& T_w_a,
                                                            const Eigen::Isometry3d& T_w_j,
                                                            const Eigen::Vector3d& cp_j);

// Angle between the normals of two CP planes [rad], in [0, π/2] (sign-free).
double normal_angle(const Eigen::Vector3d& cp_a, const Eigen::Vector3d& cp_b);

// Quantile of the chi-square distribution with `dof` degrees of freedom
// (1, 2 or 3; closed-form CDFs, bisection) at probability p ∈ (0, 1).
double chi2_quantile(int dof, double p);

}  // namespace gs
