// SE(3) and SO(3) on Eigen, with the one tangent-space convention of the
// project: a twist is [ω, v] (rotation first), perturbations act on the right,
// T ⊞ ξ = T · Exp(ξ) (DESIGN.md, "Tangent spaces"; the Ceres manifold uses
// the same).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace gs {

using Vector6d = Eigen::Matrix<double, 6, 1>;
using Matrix6d = Eigen::Matrix<double, 6, 6>;

// Skew-symmetric matrix: hat(a) * b = a × b.
Eigen::Matrix3d hat(const Eigen::Vector3d& a);

// Rodrigues: rotation of angle |ω| about ω/|ω|.
Eigen::Matrix3d so3_exp(const Eigen::Vector3d& omega);
Eigen::Vector3d so3_log(const Eigen::Matrix3d& R);
// Right Jacobian of SO(3): Exp(ω + δ) ≈ Exp(ω) Exp(Jr(ω) δ).
Eigen::Matrix3d so3_right_jacobian(const Eigen::Vector3d& omega);

// Exp of a twist [ω, v]: rotation so3_exp(ω), translation V(ω) v.
Eigen::Isometry3d se3_exp(const Vector6d& xi);
Vector6d se3_log(const Eigen::Isometry3d& T);

// Adjoint in the [ω, v] order: Ad(T) ξ = log(T Exp(ξ) T⁻¹).
Matrix6d se3_adjoint(const Eigen::Isometry3d& T);

// Pose from translation and unit quaternion (x, y, z, w order of TUM files).
Eigen::Isometry3d make_pose(const Eigen::Vector3d& t, const Eigen::Quaterniond& q);

// Interpolates between two poses at fraction s ∈ [0, 1] (geodesic on SE(3)).
Eigen::Isometry3d interpolate(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b, double s);

// Angle of a rotation [rad].
double rotation_angle(const Eigen::Matrix3d& R);

}  // namespace gs
