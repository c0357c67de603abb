// Generalized-ICP, plane-to-plane variant (Segal, Hähnel, Thrun, RSS 2009):
// every point carries the shape of its neighbourhood as a covariance, and a
// match m ↔ T p costs the Mahalanobis distance of m − T p under
// C_m + R C_p Rᵀ. Both scans' local surfaces enter, not only the target's
// normal: less biased than point-to-plane where one side's normals are poor
// (sparse far rings of a spinning LiDAR).
//
// Frames: source points in the source frame, the map in the target frame;
// the estimate is T_target_source. Tangent space: [ω, v], right
// perturbation, T ⊞ ξ = T · Exp(ξ) (pipeline/geometry.hpp).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <vector>

#include "pipeline/geometry.hpp"
#include "pipeline/registration.hpp"

namespace gs {

struct GicpConfig {
  int max_iterations = 30;                      // Gauss-Newton iterations at most
  double max_correspondence_distance_m = 1.0;   // nearest target point farther away: no match [m]
  int covariance_neighbours = 10;               // a point's covariance: its k nearest neighbours
  double covariance_radius_m = 1.0;             // ... within this distance [m]
  double plane_epsilon = 1e-3;                  // eigenvalues set to (ε, 1, 1): a plane of thickness ε
  double convergence_translation_m = 1e-4;      // converged when an update moves less than this [m]
  double convergence_rotation_deg = 1e-3;       // ... and turns less than this [deg]
  int min_inliers = 30;                         // fewer matches: not converged
};

// The plane-to-plane covariance of every point of `map`: the scatter of its
// k nearest neighbours within radius_m (the point included), with the
// eigenvalues replaced by (ε, 1, 1), so only the local plane's orientation is
// kept (Segal et al. §III-B). A point with fewer than 3 neighbours gets the
// identity (a weak point-to-point term).
std::vector<Eigen::Matrix3d> plane_covariances(const VoxelHashMap& map, int k, double radius_m,
                                               double epsilon);

struct GicpResult {
  Eigen::Isometry3d T_target_source = Eigen::Isometry3d::Identity();
  bool converged = false;   // update below the thresholds with enough inliers
  int iterations = 0;       // Gauss-Newton iterations run
  int inliers = 0;          // source points with a match, at the estimate
  double rms_m = 0.0;       // RMS Euclidean distance of the matches [m]
  Matrix6d information = Matrix6d::Zero();  // Σ JᵀWJ at the estimate (Hessian of the cost)
};

// Registers source (source frame, with its plane covariances) to the target
// map (target frame, with its covariances, indexed like target.points()),
// from the initial guess. Parallel with OpenMP, deterministic whatever the
// thread count (fixed chunks summed in order).
GicpResult register_gicp(const std::vector<Eigen::Vector3d>& source,
                         const std::vector<Eigen::Matrix3d>& source_covariances,
                         const VoxelHashMap& target,
                         const std::vector<Eigen::Matrix3d>& target_covariances,
                         const Eigen::Isometry3d& T_target_source_guess, const GicpConfig& config);

// GICP residual r = m − T p and its Jacobian with respect to ξ
// (T ⊞ ξ = T Exp(ξ), ξ = [ω, v]): J = [R [p]×, −R]. Exposed for tests.
Eigen::Vector3d gicp_residual(const Eigen::Isometry3d& T_target_source, const Eigen::Vector3d& p_source,
                              const Eigen::Vector3d& m_target, Eigen::Matrix<double, 3, 6>* J = nullptr);

}  // namespace gs
