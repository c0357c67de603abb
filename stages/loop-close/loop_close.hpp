// groundslam-loop-close: Ground-SLAM (paper §IV-E, Fig. 5 step 2). Loop
// candidates in the Ground-Odom estimate, verified by registering the two
// key-frames' local maps, then the joint re-optimization of eq. (18) with
// odometry, ground and loop residuals, a robust loss on the loops.
//
// Candidates (find_candidates): key-frames i < j
//   - on the SAME floor of associate/floors.json (both key-frames' ground
//     observations belong to it). A key-frame on a ramp or without a ground
//     observation has no floor and gets no loop: a loop between two floors of
//     look-alike garage levels is impossible by construction;
//   - far apart along the trajectory: j − i ≥ min_keyframe_separation and
//     path length between them ≥ min_path_separation_m;
//   - close in the Ground-Odom estimate: ‖t_i − t_j‖ ≤ r_ij with
//       r_ij = min(max_search_radius_m, search_radius_m + radius_sigma · σ_ij),
//     σ_ij the largest 1σ of the translation of T_i_j's covariance composed
//     along the odometry chain i → j (the drift the loop may have to absorb).
//   One candidate per key-frame j (its nearest i), at most one per
//   candidate_stride consecutive key-frames.
// Verification (verify_candidate): point-to-plane ICP (pipeline/registration)
// of j's local map onto i's from the graph's guess T_i_j, coarse then fine
// (the coarse pass on j's map downsampled to coarse_voxel_m when set);
// accepted when converged, fitness (matched fraction of the source) ≥
// min_fitness, symmetric overlap ≥ min_overlap, RMS ≤ max_rms_m, and the
// correction of the guess within the search radius and max_correction_deg.
// The edge's covariance is Censi's, calibrated (scale and floors).
// Candidates are verified in parallel, one per thread (verify_candidates),
// and decided in candidate order: the accepted loops do not depend on the
// thread count.
//
// Writes WORK/loop-close/loops.json (output_schema/loops.schema.json: every
// candidate, accepted or not and why), WORK/loop-close/trajectory.tum (one
// pose per scan, carried over from the key-frames as optimize does) and
// WORK/loop-close/keyframes_optimized.json (the final graph). enabled: false
// (the ablation's Ground-Odom): no candidates, the trajectory is optimize's.
#pragma once

#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/pose_graph.hpp"
#include "pipeline/registration.hpp"
#include "pipeline/runtime.hpp"

namespace gs::loop_close {

// The verification ICP: registration's defaults, but converged at 1 mm and
// 0.01° within 50 iterations. Local maps of tens of thousands of points
// settle to sub-millimetre oscillation, never to registration's 0.1 mm /
// 0.001° (on garage 40 of 56 candidates failed only on that), and a loop
// edge's own uncertainty is centimetres.
inline IcpConfig verification_icp() {
  IcpConfig c;
  c.max_iterations = 50;
  c.convergence_translation_m = 1e-3;
  c.convergence_rotation_deg = 1e-2;
  return c;
}

struct LoopCloseConfig {
  bool enabled = true;                   // false: no loop closure (the trajectory is optimize's)
  double search_radius_m = 4.0;          // base search radius [m]
  double radius_sigma = 3.0;             // + this many σ of the chain-composed translation uncertainty
  double max_search_radius_m = 15.0;     // search radius at most [m]
  double min_path_separation_m = 30.0;   // path length between the two key-frames at least [m]
  int min_keyframe_separation = 10;      // key-frame ids at least this far apart
  int candidate_stride = 3;              // at most one candidate per this many consecutive key-frames
  double voxel_m = 0.25;                 // local maps downsampled to this voxel before ICP [m]
  double coarse_correspondence_m = 3.0;  // first ICP pass: matches up to this far [m]
  double coarse_voxel_m = 0.0;           // first ICP pass on the source downsampled to this voxel, 0: the whole local map, as the verification always did (1.0: garage 48 of 74 loops accepted, not 39, the 9 more within 12 mm of the truth, 2.4x less CPU; demo32, warehouse32 the same loops) [m]
  IcpConfig icp = verification_icp();    // the fine ICP pass
  double range_sigma_m = 0.02;           // point noise for Censi's covariance: range 1σ [m]
  double angle_sigma_rad = 0.0015;       // ... angular 1σ [rad]
  double min_fitness = 0.4;              // matched fraction of the source points at least
  double min_overlap = 0.4;              // symmetric overlap at least
  double overlap_distance_m = 0.3;       // a point overlaps when the other map has a point this close [m]
  double max_rms_m = 0.25;               // point-to-plane RMS of the matches at most: the local maps keep points up to 0.2 m 1σ (sliding_map.max_point_sigma_m), and the RMS is over every match within 1 m; garage true loops 0.13-0.23 m [m]
  double max_correction_deg = 10.0;      // ICP may turn the guess by at most this [deg]
  CovarianceCalibration covariance;      // the accepted edge's covariance
  std::string loss = "cauchy";           // robust loss on the loop residuals: none | huber | cauchy
  double loss_scale = 3.0;               // its scale in σ (whitened residual)
  bool annealing = true;                 // the loop loss narrows from wide to loss_scale over several solves
  int max_iterations = 100;              // LM iterations per solve at most
  // The plane factors of the joint solve, as optimize's (keep them equal to
  // optimize.landmark_frame / min_world_cp_norm_m / plane_covariance_updates).
  std::string landmark_frame = "world";  // world (Π^w, eq. 19 as written) | anchor (Π^a)
  double min_world_cp_norm_m = 0.5;      // world: a landmark with |Π^w| below this is anchored instead [m]
  int plane_covariance_updates = 0;      // Σ_r recomputed at the current estimate and re-solved this many times
  std::string plane_loss = "cauchy";     // robust loss on the plane factors: none | huber | cauchy (as optimize's)
  double plane_loss_scale = 3.0;         // its scale in σ (whitened residual)
  template <class V>
  void visit(V& v) {
    v("enabled", enabled, "loop closure on; false: the trajectory is optimize's (Ground-Odom)");
    v("search_radius_m", search_radius_m, "base search radius [m]");
    v("radius_sigma", radius_sigma, "plus this many sigma of the chain-composed translation uncertainty");
    v("max_search_radius_m", max_search_radius_m, "search radius at most [m]");
    v("min_path_separation_m", min_path_separation_m, "path length between the two key-frames at least [m]");
    v("min_keyframe_separation", min_keyframe_separation, "key-frame ids at least this far apart");
    v("candidate_stride", candidate_stride, "at most one candidate per this many consecutive key-frames");
    v("voxel_m", voxel_m, "local maps downsampled to this voxel before ICP [m]");
    v("coarse_correspondence_m", coarse_correspondence_m, "first ICP pass: matches up to this far [m]");
    v("coarse_voxel_m", coarse_voxel_m,
      "first ICP pass on the source local map downsampled to this voxel (faster, may change a decision); 0: the whole map [m]");
    v.section("icp", icp, "the fine ICP pass");
    v("range_sigma_m", range_sigma_m, "point noise for the covariance: range 1-sigma [m]");
    v("angle_sigma_rad", angle_sigma_rad, "point noise for the covariance: angular 1-sigma [rad]");
    v("min_fitness", min_fitness, "matched fraction of the source points at least");
    v("min_overlap", min_overlap, "symmetric overlap at least");
    v("overlap_distance_m", overlap_distance_m, "a point overlaps when the other map has a point this close [m]");
    v("max_rms_m", max_rms_m, "point-to-plane RMS of the matches at most; the local maps keep points up to 0.2 m 1 sigma and the RMS is over every match within 1 m [m]");
    v("max_correction_deg", max_correction_deg, "ICP may turn the guess by at most this [deg]");
    v.section("covariance", covariance, "the accepted loop edge's covariance: Censi's, scaled and floored");
    v.choice("loss", loss, {"none", "huber", "cauchy"}, "robust loss on the loop residuals");
    v("loss_scale", loss_scale, "scale of the loop loss in sigma (whitened residual)");
    v("annealing", annealing, "the loop loss narrows from wide to loss_scale over several solves");
    v("max_iterations", max_iterations, "Levenberg-Marquardt iterations per solve at most");
    v.choice("landmark_frame", landmark_frame, {"world", "anchor"},
             "plane factors of the joint solve: landmark CP in the world frame (eq. 19) or the first observer's");
    v("min_world_cp_norm_m", min_world_cp_norm_m,
      "world frame: a landmark with |CP| below this (near CP's singularity) is anchored instead [m]");
    v("plane_covariance_updates", plane_covariance_updates,
      "the plane residual covariance is recomputed at the current estimate and re-solved this many times");
    v.choice("plane_loss", plane_loss, {"none", "huber", "cauchy"}, "robust loss on the plane factors (as optimize's)");
    v("plane_loss_scale", plane_loss_scale, "scale of the plane loss in sigma (whitened residual)");
  }
  void validate() const;  // ConfigError when a value is out of range
};

struct Candidate {
  int from = 0, to = 0;            // key-frames i < j
  int floor = -1;
  double distance_m = 0.0;         // ‖t_i − t_j‖ in the Ground-Odom estimate
  double radius_m = 0.0;           // r_ij
  double path_separation_m = 0.0;  // path length between them
};

// floor_of_keyframe[k]: the floor id of key-frame k, -1 when none.
std::vector<Candidate> find_candidates(const std::vector<Eigen::Isometry3d>& T_world_kf,
                                       const std::vector<pose_graph::RelativeEdge>& odometry,
                                       const std::vector<int>& floor_of_keyframe, const LoopCloseConfig& config);

struct Verification {
  bool accepted = false;
  std::string reason;              // "accepted" or why not
  double fitness = 0.0;            // matched fraction of the source points
  double overlap = 0.0;            // min of the two directions' overlap fractions
  double rms_m = 0.0;
  int iterations = 0;
  double correction_m = 0.0;       // ICP's change of the guess
  double correction_deg = 0.0;
  Eigen::Isometry3d T_from_to = Eigen::Isometry3d::Identity();
  Matrix6d cov = Matrix6d::Identity();
};

// Registers the `to` local map (its LiDAR frame) onto the `from` one from the
// guess T_from_to. Both maps already downsampled.
Verification verify_candidate(const std::vector<Eigen::Vector3d>& from_map, const std::vector<Eigen::Vector3d>& to_map,
                              const Eigen::Isometry3d& T_from_to_guess, double search_radius_m,
                              const LoopCloseConfig& config);

// The graph's guess T_from_to of a candidate: T_world_from⁻¹ T_world_to.
Eigen::Isometry3d guess_of(const std::vector<Eigen::Isometry3d>& T_world_kf, const Candidate& c);

// How many candidates verify_candidates verifies at once: `threads` when
// there are at least as many candidates, else 1 (the registration itself
// then runs on the threads).
int verification_threads(size_t candidates, int threads);

// verify_candidate for every candidate, from the graph's guess; local_map(k)
// gives key-frame k's local map, downsampled (called from several threads at
// once). The candidates are verified in parallel over `threads`, one per
// thread; the result, one per candidate in their order, does not depend on
// the thread count.
std::vector<Verification> verify_candidates(const std::vector<Candidate>& candidates,
                                            const std::vector<Eigen::Isometry3d>& T_world_kf,
                                            const std::function<std::vector<Eigen::Vector3d>(int)>& local_map,
                                            const LoopCloseConfig& config, int threads);

struct Result {
  std::vector<Candidate> candidates;
  std::vector<Verification> verifications;  // one per candidate
  int accepted = 0;
  pose_graph::SolveResult solve;            // the joint re-optimization (when any loop was accepted)
  bool reoptimized = false;
};
Result run(const LoopCloseConfig& config, StageContext& ctx);

}  // namespace gs::loop_close
