// groundslam-ground-fit: the ground plane under each key-frame (paper §IV-C).
//
// For each key-frame's local map (its LiDAR frame, per-point covariance):
//   1. segment the ground near the path: within lateral_half_width_m of the
//      trajectory over path_half_length_m around the key-frame, within
//      height_tolerance_m of the ground the sensor mounting predicts at the
//      nearest path pose (T_base_lidar: base is on the ground under the rear
//      axle), local normal within max_point_normal_angle_deg of that pose's up.
//      Where that region yields fewer than min_inliers RANSAC inliers (a short
//      path, as at a drive's start, most of it in the sensor's blind circle),
//      the region is a disc of the local map under the key-frame instead
//      (local_map_fallback; beyond the paper): within disc_radius_m of the
//      wheel contact point across the key-frame's up (where the path leaves
//      the key-frame's plane, the disc is cut by the line across the path
//      there, so a ramp ahead does not take the ground behind), the same height
//      band and normal test against the key-frame's up;
//   2. an initial CP plane Π_0 by RANSAC among planes that contain the wheel
//      contact point (within contact_tolerance_m) and whose normal is within
//      max_plane_normal_angle_deg of the vehicle's up: at a ramp junction the
//      plane the vehicle stands on wins;
//   3. the weighted Gauss-Newton fit of eqs. (7)–(12) over the RANSAC
//      inliers, Σ_Π by eq. (13), scaled and floored (cov_scale, sigma floors).
// A fit with too few inliers, an ill-conditioned information matrix or a
// plane closer than min_plane_distance_m to the LiDAR gives no observation,
// with the reason. Writes WORK/ground-fit/planes.json (schema
// groundslam.planes, output_schema/planes.schema.json).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/runtime.hpp"

namespace gs::ground_fit {

struct GroundFitConfig {
  double lateral_half_width_m = 1.5;          // ground within this of the path, sideways [m]
  double path_half_length_m = 10.0;           // path used: this far along it either side of the key-frame [m]
  double path_step_m = 0.5;                   // the path is resampled at this spacing [m]
  double path_max_tilt_deg = 1.0;             // the path ends where its up leaves the key-frame's by more than this: the ground beyond is another plane (ramp) [deg]
  double height_tolerance_m = 0.3;            // within this of the ground the mounting predicts [m]
  double lidar_height_m = 0.0;                // > 0: the LiDAR is this high above a level ground (overrides the session's T_base_lidar) [m]
  double normal_radius_m = 0.8;               // neighbourhood of a point's local normal [m]; ~2.5x the local map's point spacing (the sliding map keeps scans at 0.3 m), else the neighbours are one ring and the normal is arbitrary
  int normal_min_neighbors = 5;               // fewer neighbours: no normal, not ground
  double max_point_normal_angle_deg = 20.0;   // local normal within this of the path pose's up [deg]
  int ransac_iterations = 300;                // RANSAC hypotheses per key-frame
  double ransac_inlier_m = 0.05;              // RANSAC and fit inlier distance [m]
  double contact_tolerance_m = 0.1;           // the plane passes within this of the wheel contact point [m]
  double max_plane_normal_angle_deg = 8.0;    // plane normal within this of the vehicle's up [deg]
  int seed = 1;                               // RANSAC random seed (per key-frame: seed + id)
  int max_iterations = 20;                    // Gauss-Newton iterations at most
  double convergence_m = 1e-9;                // converged when ‖ΔΠ‖ falls below this [m]
  int min_inliers = 40;                       // fewer inliers: no ground observation (a 16-beam local map holds ~20 ground points per metre of path: 40 ≈ 2 m)
  double min_rcond = 1e-3;                    // λmin/λmax of Σ JᵢᵀΩᵢJᵢ below this: ill-conditioned
  double min_plane_distance_m = 0.3;          // ‖Π‖ below this: too close to CP's singularity [m]
  double cov_scale = 1.0;                     // eq. (13)'s Σ_Π is multiplied by this
  double sigma_floor_distance_m = 0.01;       // added to Σ_Π: σ of the plane distance [m]
  double sigma_floor_angle_deg = 0.12;        // added to Σ_Π: σ of the normal's tilt [deg]; with sigma_floor_distance_m calibrated by NEES on garage-small (mean 3.0 over 32 level key-frames, 3 dof; eq. 13 alone: 124)
  bool local_map_fallback = true;             // the path region gives < min_inliers RANSAC inliers (a short path, e.g. a drive's first metres): take the ground from a disc of the local map under the key-frame (beyond the paper)
  double disc_radius_m = 0.0;                 // that disc's radius across the key-frame's up [m]; 0: height_tolerance_m / tan(path_max_tilt_deg) (17.2 m), as far as a ground tilted by the path's own bound stays inside the height band
  template <class V>
  void visit(V& v) {
    v("lateral_half_width_m", lateral_half_width_m, "ground within this of the path, sideways [m]");
    v("path_half_length_m", path_half_length_m,
      "path used: this far along it either side of the key-frame [m]");
    v("path_step_m", path_step_m, "the path is resampled at this spacing [m]");
    v("path_max_tilt_deg", path_max_tilt_deg,
      "the path ends where its up leaves the key-frame's by more than this: the ground beyond is another plane, e.g. a ramp [deg]");
    v("height_tolerance_m", height_tolerance_m,
      "within this of the ground the sensor mounting predicts [m]");
    v("lidar_height_m", lidar_height_m,
      "> 0: the LiDAR is this high above a level ground, overriding the session's T_base_lidar [m]");
    v("normal_radius_m", normal_radius_m,
      "neighbourhood of a point's local normal; about 2.5x the local map's point spacing (0.3 m scan voxel), or the neighbours lie on one ring and the normal is arbitrary [m]");
    v("normal_min_neighbors", normal_min_neighbors, "fewer neighbours: no normal, not ground");
    v("max_point_normal_angle_deg", max_point_normal_angle_deg,
      "local normal within this of the path pose's up [deg]");
    v("ransac_iterations", ransac_iterations, "RANSAC hypotheses per key-frame");
    v("ransac_inlier_m", ransac_inlier_m, "RANSAC and fit inlier distance [m]");
    v("contact_tolerance_m", contact_tolerance_m,
      "the plane passes within this of the wheel contact point [m]");
    v("max_plane_normal_angle_deg", max_plane_normal_angle_deg,
      "plane normal within this of the vehicle's up [deg]");
    v("seed", seed, "RANSAC random seed (per key-frame: seed + id)");
    v("max_iterations", max_iterations, "Gauss-Newton iterations at most");
    v("convergence_m", convergence_m, "converged when the update's norm falls below this [m]");
    v("min_inliers", min_inliers, "fewer inliers: no ground observation");
    v("min_rcond", min_rcond,
      "smallest/largest eigenvalue of the fit's information below this: ill-conditioned");
    v("min_plane_distance_m", min_plane_distance_m,
      "plane closer than this to the LiDAR: too near CP's singularity, rejected [m]");
    v("cov_scale", cov_scale, "eq. (13)'s covariance is multiplied by this");
    v("sigma_floor_distance_m", sigma_floor_distance_m,
      "added to the covariance: sigma of the plane distance [m]");
    v("sigma_floor_angle_deg", sigma_floor_angle_deg,
      "added to the covariance: sigma of the normal's tilt [deg]");
    v("local_map_fallback", local_map_fallback,
      "when the path region gives fewer than min_inliers RANSAC inliers (a short path, e.g. a drive's first metres), take the ground from a disc of the local map under the key-frame; beyond the paper");
    v("disc_radius_m", disc_radius_m,
      "that disc's radius across the key-frame's up; 0: height_tolerance_m / tan(path_max_tilt_deg), as far as a ground tilted by the path's own bound stays inside the height band [m]");
  }
  double disc_radius() const;  // disc_radius_m, or its derived value when 0 [m]
  void validate() const;  // ConfigError when a value is out of range
};

// The vehicle's path near a key-frame, in the key-frame's LiDAR frame.
struct PathSample {
  Eigen::Vector3d contact;  // wheel contact point (base origin) [m]
  Eigen::Vector3d up;       // base z axis
  Eigen::Vector3d forward;  // base x axis
};

// The part of the path on the key-frame's own ground plane: from the key-frame's
// sample outwards while each sample's up stays within max_tilt_deg of the
// key-frame's (a ramp's start or a vertical curve ends it). Updates *keyframe_sample.
std::vector<PathSample> path_on_own_plane(const std::vector<PathSample>& path, int* keyframe_sample,
                                          double max_tilt_deg);

// A local map: points in the key-frame's LiDAR frame with their covariances.
struct LocalMap {
  std::vector<Eigen::Vector3d> points;
  std::vector<Eigen::Matrix3d> covariances;
};

struct ResidualStats {
  double rms_m = 0.0;         // RMS point-to-plane distance of the inliers [m]
  double mean_m = 0.0;        // mean signed distance [m]
  double max_abs_m = 0.0;     // largest |distance| [m]
  double chi2_per_dof = 0.0;  // Σ rᵢ² Ωᵢ / (N − 3): 1 when the point covariances are right
};

// Where a fit's ground points came from.
enum class GroundRegion { kPath, kLocalMap };
const char* region_name(GroundRegion region);  // "path", "local_map"

struct GroundFit {
  bool accepted = false;
  std::string reason;                                     // why not, when rejected
  GroundRegion region = GroundRegion::kPath;              // the region the fit (or its rejection) is from
  int path_ransac_inliers = 0;  // the path region's RANSAC inliers (its reason in path_reason) when region is kLocalMap
  std::string path_reason;      // why the path region gave no fit, when region is kLocalMap
  double disc_radius_m = 0.0;   // the disc's radius, when region is kLocalMap: disc_radius() [m]
  double disc_cut_m = 0.0;      // the nearest cut's distance (where the path leaves the plane; 0: none) [m]
  Eigen::Vector3d cp_lidar = Eigen::Vector3d::Zero();     // Π in the key-frame's LiDAR frame [m]
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();          // Σ_Π, scaled and floored [m²]
  Eigen::Matrix3d cov_raw = Eigen::Matrix3d::Zero();      // eq. (13) as computed [m²]
  int path_samples = 0;      // path samples used
  int candidates = 0;        // points segmented as ground in the region
  int ransac_inliers = 0;    // inliers of the RANSAC plane
  int inliers = 0;           // points in the weighted fit
  int iterations = 0;        // Gauss-Newton iterations
  bool converged = false;
  double rcond = 0.0;                  // λmin/λmax of Σ JᵢᵀΩᵢJᵢ
  double normal_angle_to_up_deg = 0.0; // plane normal vs the vehicle's up at the key-frame
  double contact_distance_m = 0.0;     // plane to wheel contact point [m]
  ResidualStats residuals;
};

// Step 1: indices of the map points that are ground near the path. path[0]
// must be the key-frame's own sample; the others in path order.
std::vector<int> segment_ground(const LocalMap& map, const std::vector<PathSample>& path,
                                int keyframe_sample, const GroundFitConfig& config);
// A line across the ground that ends the fallback disc: points at or beyond
// distance_m along `direction` (a unit vector across the vehicle's up, from
// its contact point) are not the key-frame's plane.
struct DiscCut {
  Eigen::Vector3d direction = Eigen::Vector3d::UnitX();
  double distance_m = 0.0;
};
// Step 1, the fallback region: ground in the disc of radius_m around the
// vehicle's contact point, across its up, short of every cut.
std::vector<int> segment_ground_disc(const LocalMap& map, const PathSample& vehicle, double radius_m,
                                     const GroundFitConfig& config, const std::vector<DiscCut>& cuts = {});

struct RansacResult {
  bool found = false;
  Eigen::Vector3d cp = Eigen::Vector3d::Zero();
  std::vector<int> inliers;  // indices into the map
};
// Step 2 over the candidate indices.
RansacResult ransac_plane(const LocalMap& map, const std::vector<int>& candidates,
                          const PathSample& vehicle, const GroundFitConfig& config, unsigned seed);

struct WeightedFit {
  Eigen::Vector3d cp = Eigen::Vector3d::Zero();
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();  // eq. (13)
  Eigen::Matrix3d information = Eigen::Matrix3d::Zero();
  int iterations = 0;
  bool converged = false;
  ResidualStats residuals;
};
// Step 3: eqs. (7)–(13) from cp0 over the given points.
WeightedFit fit_cp_plane(const std::vector<Eigen::Vector3d>& points,
                         const std::vector<Eigen::Matrix3d>& covariances, const Eigen::Vector3d& cp0,
                         int max_iterations, double convergence_m);

// Σ_Π · cov_scale + the floor (σ_d along the normal, ‖Π‖ σ_angle across it).
Eigen::Matrix3d scaled_covariance(const Eigen::Vector3d& cp, const Eigen::Matrix3d& cov_raw,
                                  const GroundFitConfig& config);

// The whole key-frame: steps 1–3 and the acceptance checks, on the path
// region, then on the disc when the path region has too few points.
GroundFit fit_keyframe(const LocalMap& map, const std::vector<PathSample>& path, int keyframe_sample,
                       const GroundFitConfig& config, unsigned seed);

// The path near key-frame k in its LiDAR frame, resampled every path_step_m
// along the trajectory of LiDAR poses T_world_lidar (with the base pose
// T_lidar_base). Returns the samples and sets *keyframe_sample.
std::vector<PathSample> path_near(const std::vector<Eigen::Isometry3d>& T_world_lidar,
                                  size_t keyframe_pose, const Eigen::Isometry3d& T_lidar_base,
                                  const GroundFitConfig& config, int* keyframe_sample);

// A local map of either layout (io/local_map.hpp: float32 or compact
// covariance fields); InputError naming the file when it has neither.
LocalMap read_local_map(const std::filesystem::path& pcd);

// planes.json's entry of a key-frame.
nlohmann::json to_json(int keyframe_id, int scan, const GroundFit& fit);

struct Result {
  std::vector<GroundFit> fits;  // one per key-frame
  int accepted = 0;
};
// The stage: reads WORK/keyframe-export/ (keyframes.json, kf_*.pcd),
// WORK/odometry/trajectory.tum when present (the path; else the key-frame
// poses), the session's mounting; writes WORK/ground-fit/planes.json.
Result run(const GroundFitConfig& config, StageContext& ctx);

}  // namespace gs::ground_fit
