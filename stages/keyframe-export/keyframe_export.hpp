// groundslam-keyframe-export: key-frames and their local maps (paper §IV-B,
// §IV-C), without ICP.
//
// The odometry's sensor-centric sliding map (pipeline/sliding_map.hpp,
// eqs. 5–6 and the §IV-B maintenance) is replayed over the compensated scans
// (io::ScanReader) with the odometry's own registrations: for scan k,
//   T_{k-1}^{k}  = (T_world_{k-1}⁻¹ · T_world_k)⁻¹       from trajectory.tum,
//   Σ of it     = Ad(T_{k-1,k}) Σ_{k-1,k} Ad(T_{k-1,k})ᵀ  from edges.json
//                 (the edge's Σ is of T_from_to = T_{k-1,k}; covariance_of_inverse),
// then move() (eqs. 5–6) and maintain() with scan k. So key-frames can be
// re-chosen without rerunning the odometry.
//
// Key-frames: scan 0, then every scan whose pose relative to the last
// key-frame exceeds distance_m or angle_deg, or whose stamp is time_s past
// it. At each key-frame the sliding map, in the key-frame's LiDAR frame, is
// its local map: kf_NNNNNN.pcd with x y z and each point's covariance [m²]
// (io/local_map.hpp: compact 16-bit σ and correlations by default, or the
// float32 fields cxx cxy cxz cyy cyz czz; ground-fit reads either).
//
// Only the map's move and maintenance are serial; the scans are prepared
// (read, compensated, downsampled) by threads - 1 workers ahead of it, and
// the local maps written by a thread of their own, with the serial replay's
// arithmetic (the float32 layout's files are byte for byte the serial
// stage's).
//
// Edges between consecutive key-frames a → c: T_ac = T_world_a⁻¹ T_world_c,
// with the covariance composed along the odometry chain, first order, in the
// right-perturbation [ω, v] convention (pipeline/geometry.hpp):
//   T_ab Exp(ξ_ab) T_bc Exp(ξ_bc) = T_ac Exp(Ad(T_bc)⁻¹ ξ_ab) Exp(ξ_bc)
//   ⇒ ξ_ac ≈ Ad(T_bc)⁻¹ ξ_ab + ξ_bc,  Σ_ac = Ad(T_bc)⁻¹ Σ_ab Ad(T_bc)⁻ᵀ + Σ_bc
// (independent edges).
//
// Reads   SESSION (scans, sensor noise), WORK/odometry/trajectory.tum,
//         WORK/odometry/edges.json, WORK/odometry/config.yaml (the replay's
//         settings, see replay_settings), WORK/deskew/motion.tum or
//         WORK/odometry/scan_motion.csv (through io::ScanReader).
// Writes  WORK/keyframe-export/keyframes.json (io/keyframes.hpp,
//         output_schema/keyframes.schema.json) and kf_NNNNNN.pcd.
#pragma once

#include <Eigen/Geometry>
#include <filesystem>
#include <string>
#include <vector>

#include "io/keyframes.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/cloud.hpp"
#include "pipeline/registration.hpp"
#include "pipeline/runtime.hpp"
#include "pipeline/sliding_map.hpp"

namespace gs::keyframe_export {

struct KeyframeThresholds {
  double distance_m = 1.0;  // a new key-frame once the LiDAR is this far from the last one [m]
  double angle_deg = 10.0;  // ... or has turned this much [deg]
  double time_s = 2.0;      // ... or this long has passed (0: off) [s]
  template <class V>
  void visit(V& v) {
    v("distance_m", distance_m, "a new key-frame once the LiDAR is this far from the last one [m]");
    v("angle_deg", angle_deg, "... or has turned this much relative to it [deg]");
    v("time_s", time_s, "... or this long has passed since it (0: off) [s]");
  }
};

// The replay's own settings. With replay_settings = odometry (default) the
// sliding map (odometry.sliding_map), the vertical-angle correction
// (odometry.vertical_angle_correction_deg) and the range limits
// (odometry.min_range_m, max_range_m) are taken from WORK/odometry/config.yaml
// (the effective config the odometry ran with) where it holds them, so the
// replay is the odometry's map; the fields below, with the odometry's
// defaults, are used for what it does not hold (all of them when the file is
// absent, with a warning). replay_settings = own: these only. The point
// noise is the session's sensor model, as the odometry's.
struct KeyframeExportConfig {
  KeyframeThresholds keyframes;             // key-frame selection
  std::string replay_settings = "odometry"; // odometry | own
  // The map maintenance replayed (defaults as the odometry's, but for
  // refresh_positions and refresh_sigma_ratio: on, at any tighter sighting,
  // here, and never taken from the odometry — the local maps feed the ground
  // fits, which the first long-range sighting of the ground would bias;
  // garage Ground-Odom z 0.073 -> 0.038 m; the replay has no registration a
  // map following the current pose could drift).
  SlidingMapConfig sliding_map = [] {
    SlidingMapConfig c;
    c.refresh_positions = true;
    return c;
  }();
  double vertical_angle_correction_deg = 0.0;  // elevation-angle correction of the scans [deg]
  double range_sigma_m = 0.0;               // point noise along the ray (0: session.yaml's, else 0.02) [m]
  double angle_sigma_deg = 0.0;             // point noise across it (0: session.yaml's, else 0.086) [deg]
  double min_range_m = 1.0;                 // scan points nearer than this are dropped (as the odometry) [m]
  double max_range_m = 100.0;               // ... farther than this (0: no limit) [m]
  double max_edge_mismatch_m = 0.01;        // edges.json vs trajectory.tum: larger gap is bad input [m]
  double max_edge_mismatch_deg = 0.05;      // ... in rotation [deg]
  // Each scan edge's rotation–translation cross-covariance (Censi's, a
  // property of the sensor's white noise) is dropped before the key-frame
  // edges are composed; the composition still couples them through the
  // lever arm. The odometry's drift is systematic (the sliding map's range
  // bias) and does not follow those cross terms: with them, the tilt priors'
  // correction of a ramp's pitch drift moved the key-frames along the ramp
  // (garage Ground-Odom trans-x 0.032 -> 0.021 m, 0.155 -> 0.089 m with the
  // session-3 odometry; NEES/6 on garage-small 0.93 with them, 0.89 without).
  bool decouple_scan_covariance = true;
  // Local maps: binary (default) | binary_compressed. LZF does not pay on
  // float coordinates and covariances: on garage-small the compressed local
  // maps were 2.6 % larger than binary.
  std::string pcd_encoding = "binary";
  // Local-map covariances (io/local_map.hpp): compact (default; σ on a
  // 16-bit log scale, Σ_ii within 2.2e-4 relative, correlations in 8 bits,
  // within 0.004; 21 bytes a point — the noise model behind it is given to
  // 1–2 digits) | float32 (the 6 upper-triangle values, 36 bytes a point).
  // The points are float32 in both.
  std::string local_map_covariance = "compact";
  template <class V>
  void visit(V& v) {
    v.section("keyframes", keyframes, "key-frame selection thresholds");
    v.choice("replay_settings", replay_settings, {"odometry", "own"},
             "odometry: sliding map, vertical correction, noise and range limits from "
             "WORK/odometry/config.yaml where it has them; own: this section only");
    v.section("sliding_map", sliding_map, "the sliding-map maintenance replayed (as the odometry's)");
    v("vertical_angle_correction_deg", vertical_angle_correction_deg,
      "elevation-angle correction of the scans (as the odometry's) [deg]");
    v("range_sigma_m", range_sigma_m, "point noise along the ray; 0: session.yaml's, else 0.02 [m]");
    v("angle_sigma_deg", angle_sigma_deg, "point noise across the ray; 0: session.yaml's, else 0.086 [deg]");
    v("min_range_m", min_range_m, "scan points nearer than this are dropped [m]");
    v("max_range_m", max_range_m, "scan points farther than this are dropped (0: no limit) [m]");
    v("max_edge_mismatch_m", max_edge_mismatch_m,
      "an odometry edge and the trajectory's relative pose further apart than this: bad input [m]");
    v("max_edge_mismatch_deg", max_edge_mismatch_deg, "... in rotation [deg]");
    v("decouple_scan_covariance", decouple_scan_covariance,
      "drop each scan edge's rotation-translation cross-covariance before composing the key-frame edges "
      "(the odometry's drift is systematic and does not follow Censi's cross terms); beyond the paper");
    v.choice("pcd_encoding", pcd_encoding, {"binary", "binary_compressed"},
             "local map PCD encoding (compression does not pay on float covariances: ~3 % larger)");
    v.choice("local_map_covariance", local_map_covariance, {"compact", "float32"},
             "local-map covariances: compact (log-scale sigma in 16 bits, within 2.2e-4 relative, correlations in 8 bits, "
             "within 0.004; 21 bytes a point; the noise model is known to 1-2 digits) or float32 (36 bytes a point)");
  }
  void validate() const;  // ConfigError when a value is out of range
};

// ---------------------------------------------------------------------------
// Pieces, exposed for tests.

// Key-frame selection over a trajectory (one pose per scan): scan indices,
// scan 0 first.
std::vector<int> select_keyframes(const io::Trajectory& trajectory, const KeyframeThresholds& thresholds);

// Σ_ac of T_ac = T_ab T_bc from Σ_ab and Σ_bc (right perturbation, [ω, v]).
Matrix6d compose_covariance(const Eigen::Isometry3d& T_bc, const Matrix6d& cov_ab, const Matrix6d& cov_bc);

// One odometry edge of WORK/odometry/edges.json.
struct OdometryEdge {
  int from = 0, to = 0;
  Eigen::Isometry3d T_from_to = Eigen::Isometry3d::Identity();  // p_from = T_from_to p_to
  Matrix6d cov = Matrix6d::Identity();                          // right perturbation [ω, v]
};
// Reads edges.json; InputError naming the file and the edge when malformed.
std::vector<OdometryEdge> read_odometry_edges(const std::filesystem::path& file);
void write_odometry_edges(const std::filesystem::path& file, const std::vector<OdometryEdge>& edges);

// What the replay runs with, and where each part came from.
struct ReplaySettings {
  SlidingMapConfig sliding_map;
  double vertical_correction_deg = 0.0;
  std::string calibration_file;            // the odometry's calibration_file ("" : none)
  PointNoise noise;
  double min_range_m = 0.0, max_range_m = 0.0;
  std::vector<std::string> from_odometry;  // keys taken from WORK/odometry/config.yaml
  std::string source;                      // "odometry/config.yaml" | "keyframe-export config"
};
// The settings: the config's, overridden by the odometry's effective config
// file (when replay_settings = odometry and the file exists), the noise
// defaulting to the session's sensor model.
ReplaySettings replay_settings(const KeyframeExportConfig& config, const std::filesystem::path& odometry_config,
                               const io::LidarModel& lidar);


struct Result {
  io::Keyframes keyframes;
  std::vector<int> map_sizes;   // local-map points per key-frame
  double distance_m = 0.0;      // path length of the trajectory [m]
};
// The stage: validates every input before writing anything; on a failure
// removes what it wrote (no keyframes.json, no local map left behind).
Result run(const KeyframeExportConfig& config, StageContext& ctx);

}  // namespace gs::keyframe_export
