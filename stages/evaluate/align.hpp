// Rigid alignment of two point sets (Umeyama 1991, without scale): the
// transform that brings an estimated trajectory into the reference's world
// frame before its absolute error is measured.
#pragma once

#include <Eigen/Geometry>
#include <vector>

namespace gs::evaluate {

struct Alignment {
  Eigen::Isometry3d T_ref_est = Eigen::Isometry3d::Identity();  // p_ref ≈ T_ref_est · p_est
  size_t points = 0;                                             // point pairs used
  double rms_m = 0.0;                  // RMS of |p_ref − T_ref_est · p_est| after alignment [m]
  Eigen::Vector3d singular_values = Eigen::Vector3d::Zero();  // of the cross-covariance, descending
  bool reflection_fixed = false;       // det(U)·det(V) < 0: the nearest rotation was taken
  bool degenerate = false;             // points (nearly) collinear: rotation about the line ill-posed
};

// The rigid T minimizing Σ |p_ref_i − T · p_est_i|² over all pairs.
// Requires p_ref.size() == p_est.size() >= 1.
Alignment align_se3(const std::vector<Eigen::Vector3d>& p_ref,
                    const std::vector<Eigen::Vector3d>& p_est);

}  // namespace gs::evaluate
