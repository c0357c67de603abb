#include "pipeline/sliding_map.hpp"

#include <omp.h>

#include <Eigen/Dense>
#include <cassert>
#include <cmath>
#include <numeric>
#include <stdexcept>

#include "pipeline/errors.hpp"
#include "pipeline/parallel.hpp"

namespace gs {

void transform_point_jacobians(const Eigen::Isometry3d& T, const Eigen::Vector3d& p,
                               Eigen::Matrix<double, 3, 6>* J_xi, Eigen::Matrix3d* J_p) {
  const Eigen::Matrix3d R = T.linear();
  // T Exp(ξ) p ≈ R (p + ω × p + v) + t = T p + R (-[p]× ω + v)
  if (J_xi) {
    J_xi->leftCols<3>() = -R * hat(p);
    J_xi->rightCols<3>() = R;
  }
  if (J_p) *J_p = R;
}

Eigen::Matrix3d propagate_point_covariance(const Eigen::Isometry3d& T, const Matrix6d& cov_xi,
                                           const Eigen::Vector3d& p, const Eigen::Matrix3d& cov_p) {
  Eigen::Matrix<double, 3, 6> J_xi;
  Eigen::Matrix3d J_p;
  transform_point_jacobians(T, p, &J_xi, &J_p);
  // eq. (6), as J Σ Jᵀ with J the Jacobian of the output (DESIGN.md)
  return J_xi * cov_xi * J_xi.transpose() + J_p * cov_p * J_p.transpose();
}

Matrix6d covariance_of_inverse(const Eigen::Isometry3d& T, const Matrix6d& cov) {
  const Matrix6d Ad = se3_adjoint(T);
  return Ad * cov * Ad.transpose();
}

int unobserved_lifetime_scans(double range_m, const PointNoise& noise, const Matrix6d& pose_cov,
                              double max_sigma_m) {
  const Eigen::Vector3d p(range_m, 0.0, 0.0);
  Eigen::Matrix3d cov = sensor_point_covariance(p, noise);
  const Eigen::Isometry3d I = Eigen::Isometry3d::Identity();
  const double limit = max_sigma_m * max_sigma_m;
  for (int k = 0; k < 1000000; ++k) {
    if (cov.trace() > limit) return k;
    cov = propagate_point_covariance(I, pose_cov, p, cov);
  }
  return 1000000;
}

void SlidingMapConfig::validate(const std::string& section) const {
  if (!(voxel_size_m > 0) || !(scan_voxel_m > 0))
    throw ConfigError(section + ": voxel_size_m and scan_voxel_m must be > 0");
  if (max_points_per_voxel < 1) throw ConfigError(section + ".max_points_per_voxel must be >= 1");
  if (!(refresh_sigma_ratio > 0 && refresh_sigma_ratio <= 1))
    throw ConfigError(section + ".refresh_sigma_ratio must be in (0, 1]");
}

SlidingMap::SlidingMap(const SlidingMapConfig& config) : config_(config) {
  if (config_.maintenance != "observation" && config_.maintenance != "range")
    throw std::invalid_argument("sliding_map.maintenance: unknown method '" + config_.maintenance + "'");
  if (config_.association != "euclidean" && config_.association != "mahalanobis")
    throw std::invalid_argument("sliding_map.association: unknown metric '" + config_.association + "'");
  if (!(config_.refresh_sigma_ratio > 0 && config_.refresh_sigma_ratio <= 1))
    throw std::invalid_argument("sliding_map.refresh_sigma_ratio must be in (0, 1]");
  rebuild_index();
}

void SlidingMap::move(const Eigen::Isometry3d& T_new_old, const Matrix6d& cov_xi) {
  const Eigen::Matrix3d R = T_new_old.linear();
  const Eigen::Vector3d t = T_new_old.translation();
  // Σ_ξ split for the point-wise products below.
  const Eigen::Matrix3d S_ww = cov_xi.topLeftCorner<3, 3>(), S_wv = cov_xi.topRightCorner<3, 3>(),
                        S_vv = cov_xi.bottomRightCorner<3, 3>();
  const long n = long(points_.size());
  parallel::for_range(size_t(n), 2048, [&](size_t begin, size_t end) {
    for (long i = long(begin); i < long(end); ++i) {
      const Eigen::Vector3d p = points_[i];
      // J_ξ Σ_ξ J_ξᵀ = R K Σ_ξ Kᵀ Rᵀ with K = [-[p]×, I]:
      //   K Σ Kᵀ = P S_ww Pᵀ - P S_wv - S_vw Pᵀ + S_vv, P = [p]×
      const Eigen::Matrix3d P = hat(p);
      const Eigen::Matrix3d PSwv = P * S_wv;
      const Eigen::Matrix3d K = P * S_ww * P.transpose() - PSwv - PSwv.transpose() + S_vv;
      // eq. (6): Σ_p' = J_R Σ_R J_Rᵀ + J_p Σ_p J_pᵀ + Σ_t (J Σ Jᵀ, J_p = R)
      covariances_[i] = R * (covariances_[i] + K) * R.transpose();
      // eq. (5): p' = R p + t
      points_[i] = R * p + t;
    }
  });
  // A rigid motion: the index's normals move with the points.
  from_.resize(points_.size());
  std::iota(from_.begin(), from_.end(), 0);
  removed_.clear();
  index_.rebuild_keeping_normals(T_new_old, from_, removed_);
}

void SlidingMap::prepare_scan(const std::vector<Eigen::Vector3d>& scan_sensor, const PointNoise& noise,
                              std::vector<Eigen::Vector3d>& points, std::vector<Eigen::Matrix3d>& covariances) const {
  const std::vector<uint32_t> keep = voxel_downsample_indices(scan_sensor, config_.scan_voxel_m);
  points.resize(keep.size());
  covariances.resize(keep.size());
  for (size_t i = 0; i < keep.size(); ++i) {
    points[i] = scan_sensor[keep[i]];
    covariances[i] = sensor_point_covariance(points[i], noise);
  }
}

MaintenanceStats SlidingMap::maintain(const std::vector<Eigen::Vector3d>& scan_sensor,
                                      const PointNoise& noise) {
  prepare_scan(scan_sensor, noise, scan_points_, scan_cov_);
  return maintain(scan_points_, scan_cov_);
}

MaintenanceStats SlidingMap::maintain(const std::vector<Eigen::Vector3d>& scan,
                                      const std::vector<Eigen::Matrix3d>& scan_cov) {
  assert(scan.size() == scan_cov.size());
  MaintenanceStats stats;
  stats.scan_points = int(scan.size());
  const long n = long(scan.size());
  const bool mahalanobis = config_.association == "mahalanobis";
  // Mahalanobis: the Euclidean nearest neighbour within one voxel, gated on
  // d² = Δᵀ (Σ_scan + Σ_map)⁻¹ Δ (both observations of one surface point).
  const double search_m = mahalanobis ? config_.voxel_size_m : config_.association_distance_m;

  // Step 1: association of the registered scan points with the map.
  match_.assign(scan.size(), -1);
  parallel::for_range(size_t(n), 1024, [&](size_t begin, size_t end) {
    for (long i = long(begin); i < long(end); ++i) {
      const int j = index_.nearest(scan[i], search_m);
      if (j < 0) continue;
      if (mahalanobis) {
        const Eigen::Vector3d d = scan[i] - points_[j];
        const Eigen::Matrix3d S = scan_cov[i] + covariances_[j];
        if (d.dot(S.ldlt().solve(d)) > config_.association_chi2) continue;
      }
      match_[i] = j;
    }
  });

  // Step 2: associated map points take their observation's covariance (in
  // scan order: the last observation of a map point wins, deterministically).
  refreshed_.assign(points_.size(), 0);
  refreshed_old_.clear();
  const double refresh_trace_ratio = config_.refresh_sigma_ratio * config_.refresh_sigma_ratio;
  for (long i = 0; i < n; ++i)
    if (match_[i] >= 0) {
      const int j = match_[i];
      if (config_.refresh_positions && scan_cov[i].trace() < refresh_trace_ratio * covariances_[j].trace()) {
        refreshed_old_.push_back(points_[j]);  // its old neighbourhood loses it: normals there are recomputed
        refreshed_[j] = 1;
        points_[j] = scan[i];
      }
      covariances_[j] = scan_cov[i];
      ++stats.associated;
    }

  // Step 3: elimination — the trace test, or the range cut-off of ICP-Odom*.
  // Step 4: unassociated scan points join the map, while their voxel has room.
  // The index still holds the map before elimination: a voxel's room is
  // max_points_per_voxel minus its count there, less its eliminated points,
  // plus this step's additions — the net change per voxel is kept in a small
  // open-addressing table, and the index is rebuilt once at the end.
  const bool by_range = config_.maintenance == "range";
  const double max_trace = config_.max_point_sigma_m * config_.max_point_sigma_m;
  const double max_r2 = config_.range_cutoff_m * config_.range_cutoff_m;
  const double inv_voxel = 1.0 / config_.voxel_size_m;
  drop_.assign(points_.size(), 0);
  size_t dropped = 0;
  for (size_t j = 0; j < points_.size(); ++j) {
    drop_[j] = by_range ? points_[j].squaredNorm() > max_r2 : covariances_[j].trace() > max_trace;
    dropped += drop_[j];
  }
  size_t cap = 64;
  while (cap < 2 * (scan.size() + dropped)) cap <<= 1;
  net_key_.assign(cap, ~uint64_t(0));
  net_count_.assign(cap, 0);
  const uint64_t mask = cap - 1;
  auto net = [&](const Eigen::Vector3d& p) -> int& {  // the net change of p's voxel
    const uint64_t key = voxel_key((p * inv_voxel).array().floor().cast<int>());
    uint64_t s = (key * 0x9E3779B97F4A7C15ull >> 20) & mask;
    while (net_key_[s] != ~uint64_t(0) && net_key_[s] != key) s = (s + 1) & mask;
    net_key_[s] = key;
    return net_count_[s];
  };
  for (size_t j = 0; j < points_.size(); ++j)
    if (drop_[j]) --net(points_[j]);
  add_.assign(scan.size(), 0);
  for (long i = 0; i < n; ++i) {
    if (match_[i] >= 0) continue;
    if (by_range && scan[i].squaredNorm() > max_r2) continue;
    int& change = net(scan[i]);
    if (index_.count_in_voxel(scan[i]) + change >= config_.max_points_per_voxel) {
      ++stats.voxel_full;
      continue;
    }
    ++change;
    add_[i] = 1;
    ++stats.added;
  }
  // The edit, and where each point came from (the index keeps the normals
  // of the points whose neighbourhood did not change).
  from_.clear();
  removed_ = refreshed_old_;
  size_t kept = 0;
  for (size_t j = 0; j < points_.size(); ++j) {
    if (drop_[j]) {
      removed_.push_back(points_[j]);
      continue;
    }
    points_[kept] = points_[j];
    covariances_[kept] = covariances_[j];
    from_.push_back(refreshed_[j] ? -1 : int(j));  // a moved point gets a new normal
    ++kept;
  }
  stats.eliminated = int(points_.size() - kept);
  points_.resize(kept);
  covariances_.resize(kept);
  for (long i = 0; i < n; ++i)
    if (add_[i]) {
      points_.push_back(scan[i]);
      covariances_.push_back(scan_cov[i]);
      from_.push_back(-1);
    }
  index_.rebuild_keeping_normals(Eigen::Isometry3d::Identity(), from_, removed_);
  stats.size = int(points_.size());
  return stats;
}

}  // namespace gs
