// The sensor-centric sliding map of the paper's LiDAR odometry (§IV-B).
//
// Map points live in the CURRENT sensor frame L_k, each with a 3×3
// covariance [m²]. When scan k+1 is registered (T_{L_k}^{L_{k+1}} and its
// covariance), every point is moved into L_{k+1} by eq. (5) and its
// covariance propagated by eq. (6); then the map is maintained with the
// registered scan:
//
//   observation-based (ICP-Odom), §IV-B steps 1–4:
//     1. associate each scan point with the map (Euclidean or Mahalanobis);
//     2. reset the covariance of each associated map point to its
//        observation's (the scan point's sensor covariance);
//     3. eliminate the map points whose covariance trace exceeds
//        max_point_sigma_m²;
//     4. add the scan points that found no association.
//   range-based (ICP-Odom*): the same, with step 3 replaced by a cut-off
//     radius (80 m in the paper) around the sensor.
//
// Both bound the map to max_points_per_voxel per voxel of voxel_size_m, and
// downsample the scan at scan_voxel_m, so their point counts compare.
//
// The elimination threshold in user units. An unobserved point's trace grows
// each scan by trace(J_ξ Σ_ξ J_ξᵀ) ≈ 2 r² σ_rot² + 3 σ_t² (r its range, σ
// the per-axis pose noise per scan), from an initial 2 (σ_angle r)² + σ_range².
// With the default pose-noise floor (σ_t = 5 mm, σ_rot = 0.02°, see
// CovarianceCalibration), the default sensor noise (2 cm, 0.086°) and
// max_point_sigma_m = 0.2 m, a point at 20 m that is not observed again
// survives about 220 scans (22 s at 10 Hz) when the sensor stands still; one at
// 40 m about 70 scans, one at 80 m about 7 scans (unobserved_lifetime_scans()
// computes it; sliding_map_test checks it against the map). In motion the
// points the sensor drives away from grow faster (r increases) and go sooner.
// The odometry's calibrated floors (1 mm, 0.005°; stages/odometry) are far
// lower: there the growth follows each scan's own Censi covariance, and a
// point at 20 m can live up to ~4,000 scans on the floors alone, which is why
// its observation-based map is barely smaller than the range-based one on
// short, slow sessions (garage-small: 94 %; garage-demo: 43 %; the full
// garage preset, 2610 scans over three levels: 25 %, 34k vs 137k points mean,
// the 80 m cut-off keeping the other levels and the far end of each floor).
//
// The index's normals survive move() and maintain() (VoxelHashMap::
// rebuild_keeping_normals): a rigid motion changes no neighbourhood, and a
// maintenance only those within the normal radius of a point it removed or
// added.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "pipeline/geometry.hpp"
#include "pipeline/registration.hpp"

namespace gs {

struct SlidingMapConfig {
  std::string maintenance = "observation";  // observation (ICP-Odom) | range (ICP-Odom*)
  double voxel_size_m = 1.0;                // voxel of the map's hash (and of its point bound) [m]
  int max_points_per_voxel = 20;            // a full voxel takes no new points
  double scan_voxel_m = 0.3;                // the scan is downsampled at this before maintenance [m]
  std::string association = "euclidean";    // step 1 metric: euclidean | mahalanobis
  double association_distance_m = 0.3;      // euclidean: nearest map point within this [m]
  double association_chi2 = 11.34;          // mahalanobis: gate on d² (3 dof, 99 %)
  double max_point_sigma_m = 0.2;           // observation: drop when sqrt(trace Σ) exceeds this [m]
  double range_cutoff_m = 80.0;             // range: drop points farther from the sensor [m]
  // Beyond the paper (steps 1–4 reset only the covariance): an associated
  // point also takes its observation's position when that observation is
  // tighter than the point was (seen nearer). Keeps the long-range first
  // sighting of the ground (range bias, elevation error) from outliving a
  // close look at it.
  bool refresh_positions = false;
  double refresh_sigma_ratio = 1.0;         // refresh only when the observation's sqrt(trace Σ) is below this share of the point's current one
  // ConfigError naming `section` (e.g. "odometry.sliding_map") when a value
  // is out of range.
  void validate(const std::string& section) const;
  template <class V>
  void visit(V& v) {
    v.choice("maintenance", maintenance, {"observation", "range"},
             "observation-based (ICP-Odom) or range-based (ICP-Odom*) map maintenance");
    v("voxel_size_m", voxel_size_m, "voxel of the map's hash and of its point bound [m]");
    v("max_points_per_voxel", max_points_per_voxel, "a full voxel takes no new points");
    v("scan_voxel_m", scan_voxel_m, "the scan is downsampled at this before maintenance [m]");
    v.choice("association", association, {"euclidean", "mahalanobis"},
             "metric associating scan points with map points (step 1)");
    v("association_distance_m", association_distance_m,
      "euclidean: nearest map point within this [m]");
    v("association_chi2", association_chi2,
      "mahalanobis: gate on the squared distance (3 dof; 11.34 = 99 %)");
    v("max_point_sigma_m", max_point_sigma_m,
      "observation: drop a point once sqrt(trace cov) exceeds this [m]; 0.2 m: an unobserved "
      "point at 20 m lives ~22 s at 10 Hz standing still, at 80 m ~0.7 s");
    v("range_cutoff_m", range_cutoff_m, "range: drop points farther from the sensor [m]");
    v("refresh_positions", refresh_positions,
      "an associated point also takes its observation's position when that is tighter than the point is (refresh_sigma_ratio; beyond the paper's steps 1-4)");
    v("refresh_sigma_ratio", refresh_sigma_ratio,
      "refresh_positions: only when the observation's sqrt(trace cov) is below this share of the point's current one (1: any tighter observation)");
  }
};

// Eq. (5)–(6) for one point: p_new = T_new_old p, and
//   Σ_new = J_ξ Σ_ξ J_ξᵀ + J_p Σ_p J_pᵀ
// with ξ the right perturbation of T_new_old (T_new_old · Exp(ξ), [ω, v]):
//   J_ξ = [-R [p]×, R],  J_p = R.
// With no rotation–translation correlation in Σ_ξ this is eq. (6)'s three
// terms, J_R Σ_R J_Rᵀ + J_p Σ_p J_pᵀ + R Σ_t Rᵀ, in the J Σ Jᵀ order
// (DESIGN.md: the paper's Jᵀ Σ J is a typo).
void transform_point_jacobians(const Eigen::Isometry3d& T_new_old, const Eigen::Vector3d& p_old,
                               Eigen::Matrix<double, 3, 6>* J_xi, Eigen::Matrix3d* J_p);
Eigen::Matrix3d propagate_point_covariance(const Eigen::Isometry3d& T_new_old,
                                           const Matrix6d& cov_xi, const Eigen::Vector3d& p_old,
                                           const Eigen::Matrix3d& cov_p_old);

// Covariance of T⁻¹ from that of T, both as right perturbations:
// (T Exp(ξ))⁻¹ = T⁻¹ Exp(-Ad(T) ξ), so Σ_inv = Ad(T) Σ Ad(T)ᵀ.
Matrix6d covariance_of_inverse(const Eigen::Isometry3d& T, const Matrix6d& cov);

// Scans an unobserved point at range_m survives with a static sensor and
// pose covariance pose_cov per scan: the first step at which sqrt(trace Σ)
// exceeds max_sigma_m.
int unobserved_lifetime_scans(double range_m, const PointNoise& noise, const Matrix6d& pose_cov,
                              double max_sigma_m);

struct MaintenanceStats {
  int scan_points = 0;  // scan points after downsampling
  int associated = 0;   // step 1–2: scan points associated with a map point
  int eliminated = 0;   // step 3 (or the range cut-off)
  int added = 0;        // step 4
  int voxel_full = 0;   // unassociated points not added: their voxel was full
  int size = 0;         // map points after maintenance
};

class SlidingMap {
 public:
  explicit SlidingMap(const SlidingMapConfig& config = {});

  // Moves the map from L_k into L_{k+1}: eqs. (5)–(6) on every point.
  // T_new_old = T_{L_k}^{L_{k+1}} (the inverse of the registration's
  // T_map_scan), cov_xi its covariance (right perturbation, [ω, v]).
  void move(const Eigen::Isometry3d& T_new_old, const Matrix6d& cov_xi);

  // §IV-B maintenance with a registered scan in the current sensor frame:
  // downsampled at scan_voxel_m, each point's covariance from the sensor
  // noise (sensor_point_covariance).
  MaintenanceStats maintain(const std::vector<Eigen::Vector3d>& scan_sensor, const PointNoise& noise);
  // The same with the downsampled points and their covariances given.
  MaintenanceStats maintain(const std::vector<Eigen::Vector3d>& scan_points,
                            const std::vector<Eigen::Matrix3d>& scan_covariances);
  // The scan as the first maintain() makes it for the second: downsampled at
  // scan_voxel_m, with the sensor covariance of each point (thread-safe: the
  // odometry prepares the next scan while the map registers this one).
  void prepare_scan(const std::vector<Eigen::Vector3d>& scan_sensor, const PointNoise& noise,
                    std::vector<Eigen::Vector3d>& points, std::vector<Eigen::Matrix3d>& covariances) const;

  const SlidingMapConfig& config() const { return config_; }
  size_t size() const { return points_.size(); }
  const std::vector<Eigen::Vector3d>& points() const { return points_; }
  const std::vector<Eigen::Matrix3d>& covariances() const { return covariances_; }
  // The voxel hash over points(), current after move() and maintain(): the
  // registration target.
  VoxelHashMap& index() { return index_; }

 private:
  void rebuild_index() { index_.build(points_, config_.voxel_size_m); }
  SlidingMapConfig config_;
  std::vector<Eigen::Vector3d> points_;
  std::vector<Eigen::Matrix3d> covariances_;
  VoxelHashMap index_;
  // Scratch reused from scan to scan.
  std::vector<int> match_;
  std::vector<Eigen::Vector3d> scan_points_;
  std::vector<Eigen::Matrix3d> scan_cov_;
  std::vector<uint8_t> refreshed_;            // step 2 moved this map point (refresh_positions)
  std::vector<Eigen::Vector3d> refreshed_old_;  // ... from here
  std::vector<uint8_t> drop_, add_;
  std::vector<int> from_;                 // maintain: old index of each point (-1: added)
  std::vector<Eigen::Vector3d> removed_;  // maintain: the points eliminated
  std::vector<uint64_t> net_key_;
  std::vector<int> net_count_;
};

}  // namespace gs
