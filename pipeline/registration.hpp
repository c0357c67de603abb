// Point-to-plane ICP on a voxel-hash map, with Censi's covariance (paper
// §IV-B, refs. [32], [33]).
//
// Frames: the source points are in the source frame, the map in the target
// frame; the estimate is T_target_source (p_target = T_target_source * p_source).
// Tangent space: [ω, v], right perturbation, T ⊞ ξ = T · Exp(ξ)
// (pipeline/geometry.hpp); the covariance is of that ξ [rad², rad·m, m²].
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "pipeline/geometry.hpp"

namespace gs {

// ---------------------------------------------------------------------------
// Sensor noise of one point.

// 1σ noise of a LiDAR return: along the ray and across it (angular).
struct PointNoise {
  double range_sigma_m = 0.02;      // 1σ range noise [m]
  double angle_sigma_rad = 0.0015;  // 1σ angular noise [rad]
};

// Covariance [m²] of a point measured at p_sensor (sensor frame): σ_range² along
// the ray, (σ_angle · range)² in the two directions across it.
Eigen::Matrix3d sensor_point_covariance(const Eigen::Vector3d& p_sensor, const PointNoise& noise);

// ---------------------------------------------------------------------------
// Voxel downsampling.

// Indices of one point per occupied voxel of edge voxel_m: the first point met
// in each voxel (a real measurement, not a centroid), in input order.
std::vector<uint32_t> voxel_downsample_indices(const std::vector<Eigen::Vector3d>& points,
                                               double voxel_m);
std::vector<Eigen::Vector3d> voxel_downsample(const std::vector<Eigen::Vector3d>& points,
                                              double voxel_m);

// ---------------------------------------------------------------------------
// Voxel-hash map (KISS-ICP style): a spatial hash of cubic voxels over an
// external array of points, for nearest-neighbour search and normals.
//
// build() indexes the points by voxel (counting sort into one flat index
// array; an open-addressing table voxel → range). Buffers are reused from one
// build to the next, so the per-scan rebuild allocates nothing once sizes
// settle. The point array is kept by pointer: it must stay alive and
// unchanged until the next build() (or rebuild_keeping_normals()).
class VoxelHashMap {
 public:
  void build(const std::vector<Eigen::Vector3d>& points, double voxel_m);
  // Rebuilds over the same point array after its owner changed it, keeping
  // the normals computed so far instead of dropping them: new point j was
  // old point from[j] (-1: added), moved rigidly by
  // T_new_old; `removed` holds the old points no longer in the array (in the
  // new frame). A normal depends only on the points within the normal radius
  // of its point, which a rigid motion does not change: it survives unless a
  // point was added or removed within that radius.
  void rebuild_keeping_normals(const Eigen::Isometry3d& T_new_old, const std::vector<int>& from,
                               const std::vector<Eigen::Vector3d>& removed);

  double voxel_size() const { return voxel_m_; }
  size_t size() const { return points_ ? points_->size() : 0; }
  size_t voxel_count() const { return voxels_; }
  const std::vector<Eigen::Vector3d>& points() const { return *points_; }

  // Nearest point to q within max_dist_m, or -1. *dist2_m2 gets its squared
  // distance. Searches the voxels within max_dist_m of q's voxel.
  int nearest(const Eigen::Vector3d& q, double max_dist_m, double* dist2_m2 = nullptr) const;
  // Number of points in the voxel holding q.
  int count_in_voxel(const Eigen::Vector3d& q) const;
  // Calls f(index) for every point in the voxels that reach within radius_m
  // of q (a superset of the points within radius_m).
  template <class F>
  void for_each_near(const Eigen::Vector3d& q, double radius_m, F&& f) const;

  // Normals from the map: PCA of the (at most max_neighbours) nearest points
  // within radius_m of point i
  // (smallest-eigenvalue eigenvector), anchored at their centroid. A normal
  // is valid when at least min_neighbours points are in reach, the surface
  // variation λ0 / (λ0 + λ1 + λ2) is at most max_curvature, and λ1 is at
  // least 5 % of the sum (a surface, not the line of one scan ring). Computed on demand and
  // kept until the next build() (see rebuild_keeping_normals), or a call
  // with other parameters: ensure_normals computes the missing ones among
  // `indices` (in parallel); normal(i) is then ready.
  void ensure_normals(const std::vector<int>& indices, double radius_m, int min_neighbours,
                      int max_neighbours, double max_curvature);
  bool normal_valid(int i) const { return normal_state_[i] == 1; }
  const Eigen::Vector3d& normal(int i) const { return normals_[i]; }
  // The centroid of point i's neighbours: the plane's anchor (less noisy than the point).
  const Eigen::Vector3d& plane_point(int i) const { return centroids_[i]; }

 private:
  static constexpr uint64_t kEmpty = ~uint64_t(0);
  Eigen::Vector3i voxel_of(const Eigen::Vector3d& p) const {
    return (p * inv_voxel_).array().floor().cast<int>();
  }
  int64_t find_slot(uint64_t key) const;  // -1 when absent
  void index_points();                    // the hash over *points_
  // for_each_near, with f(index, point) (the point read from sorted_).
  template <class F>
  void for_each_near_point(const Eigen::Vector3d& q, double radius_m, F&& f) const;

  const std::vector<Eigen::Vector3d>* points_ = nullptr;
  double voxel_m_ = 1.0, inv_voxel_ = 1.0;
  size_t voxels_ = 0;
  uint64_t mask_ = 0;
  std::vector<uint64_t> slot_key_;      // voxel key per table slot (kEmpty: free)
  std::vector<uint32_t> slot_begin_;    // first entry in order_ of the slot's voxel
  std::vector<uint32_t> slot_count_;    // points in the slot's voxel
  std::vector<uint32_t> order_;         // point indices grouped by voxel
  std::vector<Eigen::Vector3d> sorted_; // the points in order_'s order (a voxel's are contiguous)
  std::vector<uint32_t> point_slot_;    // build scratch: slot of each point
  std::vector<uint8_t> normal_state_;   // 0 not computed, 1 valid, 2 invalid
  std::vector<Eigen::Vector3d> normals_;
  std::vector<Eigen::Vector3d> centroids_;
  // The parameters the normals were computed with (radius 0: none yet).
  double normal_radius_m_ = 0.0, normal_max_curvature_ = 0.0;
  int normal_min_neighbours_ = 0, normal_max_neighbours_ = 0;
  std::vector<int> todo_;               // ensure_normals scratch
  std::vector<uint8_t> state_scratch_;  // rebuild_keeping_normals scratch
  std::vector<Eigen::Vector3d> normal_scratch_, centroid_scratch_;
};

// Packs integer voxel coordinates (each within ±2^20) into one key.
inline uint64_t voxel_key(const Eigen::Vector3i& c) {
  constexpr int64_t kOffset = int64_t(1) << 20;
  constexpr uint64_t kMask = (uint64_t(1) << 21) - 1;
  return ((uint64_t(c.x() + kOffset) & kMask) << 42) | ((uint64_t(c.y() + kOffset) & kMask) << 21) |
         (uint64_t(c.z() + kOffset) & kMask);
}

template <class F>
void VoxelHashMap::for_each_near_point(const Eigen::Vector3d& q, double radius_m, F&& f) const {
  if (!points_ || voxels_ == 0) return;
  const Eigen::Vector3i c = voxel_of(q);
  const int r = std::max(1, int(std::ceil(radius_m * inv_voxel_)));
  // Voxels whose box lies beyond radius_m of q hold no point within it and
  // are skipped (with a margin for rounding, so the points within radius_m
  // and their order are those of the full (2r+1)³ block).
  const Eigen::Vector3d off = q - c.cast<double>() * voxel_m_;  // q's offset inside its voxel [m]
  auto gap = [&](int d, double fa) {
    return d == 0 ? 0.0 : d > 0 ? (d - 1) * voxel_m_ + (voxel_m_ - fa) : (-d - 1) * voxel_m_ + fa;
  };
  const double reach2 = radius_m * radius_m * (1.0 + 1e-9) + 1e-12;
  for (int dx = -r; dx <= r; ++dx) {
    const double gx = gap(dx, off.x()), gx2 = gx * gx;
    if (gx2 > reach2) continue;
    for (int dy = -r; dy <= r; ++dy) {
      const double gy = gap(dy, off.y()), gxy2 = gx2 + gy * gy;
      if (gxy2 > reach2) continue;
      for (int dz = -r; dz <= r; ++dz) {
        const double gz = gap(dz, off.z());
        if (gxy2 + gz * gz > reach2) continue;
        const int64_t s = find_slot(voxel_key(c + Eigen::Vector3i(dx, dy, dz)));
        if (s < 0) continue;
        const uint32_t end = slot_begin_[s] + slot_count_[s];
        for (uint32_t e = slot_begin_[s]; e != end; ++e) f(int(order_[e]), sorted_[e]);
      }
    }
  }
}

template <class F>
void VoxelHashMap::for_each_near(const Eigen::Vector3d& q, double radius_m, F&& f) const {
  for_each_near_point(q, radius_m, [&](int i, const Eigen::Vector3d&) { f(i); });
}

// ---------------------------------------------------------------------------
// Point-to-plane ICP.

struct IcpConfig {
  int max_iterations = 30;                      // Gauss-Newton iterations at most
  double max_correspondence_distance_m = 1.0;   // nearest map point farther away: no match [m]
  std::string kernel = "geman_mcclure";         // robust kernel on the point-to-plane residual
  double kernel_scale_m = 0.1;                  // kernel scale (Geman-McClure κ, Huber k) [m]
  double normal_radius_m = 1.0;                 // neighbours of a map point for its normal [m]
  int normal_min_neighbours = 5;                // fewer neighbours: no normal, no match
  int normal_max_neighbours = 20;               // the normal is fitted to at most this many nearest
  double normal_max_curvature = 0.1;            // surface variation above this: not planar, no match
  double convergence_translation_m = 1e-4;      // converged when an update moves less than this [m]
  double convergence_rotation_deg = 1e-3;       // ... and turns less than this [deg]
  // Out of iterations with the last update below settled_factor times the
  // convergence thresholds: the estimate creeps by a fraction of a
  // millimetre (a near limit cycle of the correspondences), it has not
  // failed; accepted as converged and reported as settled.
  double settled_factor = 10.0;
  int min_inliers = 30;                         // fewer matches: not converged
  template <class V>
  void visit(V& v) {
    v("max_iterations", max_iterations, "Gauss-Newton iterations at most");
    v("max_correspondence_distance_m", max_correspondence_distance_m,
      "nearest map point farther away: no match [m]");
    v.choice("kernel", kernel, {"geman_mcclure", "huber", "none"},
             "robust kernel on the point-to-plane residual");
    v("kernel_scale_m", kernel_scale_m, "kernel scale (Geman-McClure kappa, Huber k) [m]");
    v("normal_radius_m", normal_radius_m, "neighbours of a map point for its normal [m]");
    v("normal_min_neighbours", normal_min_neighbours, "fewer neighbours: no normal, no match");
    v("normal_max_neighbours", normal_max_neighbours,
      "the normal is fitted to at most this many nearest neighbours");
    v("normal_max_curvature", normal_max_curvature,
      "surface variation lambda_min/sum above this: not planar, no match");
    v("convergence_translation_m", convergence_translation_m,
      "converged when an update moves less than this [m]");
    v("convergence_rotation_deg", convergence_rotation_deg, "... and turns less than this [deg]");
    v("settled_factor", settled_factor,
      "out of iterations with the last update below this multiple of the convergence thresholds: "
      "accepted as converged (settled); 1: off");
    v("min_inliers", min_inliers, "fewer matches: not converged");
  }
};

struct IcpResult {
  Eigen::Isometry3d T_target_source = Eigen::Isometry3d::Identity();
  bool converged = false;   // update below the thresholds with enough inliers
  bool settled = false;     // converged by the settled test (IcpConfig::settled_factor)
  int iterations = 0;       // Gauss-Newton iterations run
  int inliers = 0;          // source points with a match and a valid normal, at the estimate
  double rms_m = 0.0;       // RMS point-to-plane residual of the inliers [m]
  double last_step_m = 0.0;     // translation of the last Gauss-Newton update [m]
  double last_step_deg = 0.0;   // rotation of the last Gauss-Newton update [deg]
  // Censi's covariance of ξ (right perturbation of T_target_source, [ω, v])
  // from the sensor's point noise; not yet scaled or floored.
  Matrix6d covariance = Matrix6d::Zero();
  Matrix6d information = Matrix6d::Zero();  // Σ w JᵀJ at the estimate (Hessian of the cost)
};

// Registers source_points (source frame) to the map (target frame), from the
// initial guess. Normals are estimated from the map. Parallel with OpenMP,
// and deterministic whatever the thread count (fixed chunks, summed in order).
IcpResult register_point_to_plane(const std::vector<Eigen::Vector3d>& source_points,
                                  VoxelHashMap& target,
                                  const Eigen::Isometry3d& T_target_source_guess,
                                  const IcpConfig& config, const PointNoise& noise);

// Censi's covariance is far too confident once the sensor's systematic errors
// are in play (DESIGN.md, "The paper, read carefully"): the covariance used
// downstream (eq. (6), the pose graph) is Censi's times a factor, with a floor
// on each axis.
struct CovarianceCalibration {
  // Provisional defaults, pending the NEES calibration on garage-small.
  double scale = 10.0;                   // factor on Censi's covariance
  double min_sigma_translation_m = 0.005; // floor of the 1σ translation per axis, per scan [m]
  double min_sigma_rotation_deg = 0.02;   // floor of the 1σ rotation per axis, per scan [deg]
  template <class V>
  void visit(V& v) {
    v("scale", scale, "factor on Censi's covariance (provisional, pending NEES calibration)");
    v("min_sigma_translation_m", min_sigma_translation_m,
      "floor of the 1-sigma translation per axis, per scan [m]");
    v("min_sigma_rotation_deg", min_sigma_rotation_deg,
      "floor of the 1-sigma rotation per axis, per scan [deg]");
  }
};

// scale · Σ, then each axis's variance raised to its floor (the correlations
// kept: Σ ← D Σ D with D the per-axis ratio of floored to actual σ).
Matrix6d calibrate_covariance(const Matrix6d& censi, const CovarianceCalibration& calibration);

// Robust weight w(r) of a residual r [m] for the IRLS normal equations.
double robust_weight(const std::string& kernel, double scale_m, double r_m);

// Point-to-plane residual r = nᵀ(T p - m) and its Jacobian with respect to ξ
// (T ⊞ ξ = T Exp(ξ), ξ = [ω, v]): J = [(p × Rᵀn)ᵀ, (Rᵀn)ᵀ]. Exposed for tests.
double point_to_plane_residual(const Eigen::Isometry3d& T_target_source, const Eigen::Vector3d& p_source,
                               const Eigen::Vector3d& m_target, const Eigen::Vector3d& n_target,
                               Eigen::Matrix<double, 1, 6>* J = nullptr);

}  // namespace gs
