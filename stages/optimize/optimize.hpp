// groundslam-optimize: Ground-Odom (paper §IV-E, Fig. 5 step 1). The
// key-frame poses of the odometry and the ground landmarks of associate in
// one Levenberg–Marquardt solve of eq. (18): odometry edges weighted by
// their covariance + SE3-plane factors of eq. (19) (pipeline/pose_graph.hpp).
//
// Reads   WORK/keyframe-export/keyframes.json   key-frames, odometry edges + covariance
//         WORK/ground-fit/planes.json           Π^j and Σ_Π^j per key-frame
//         WORK/associate/landmarks.json         which observations form a landmark
//         WORK/associate/floors.json            which landmarks form a floor
//         WORK/odometry/trajectory.tum          one pose per scan (carried over)
// Writes  WORK/optimize/keyframes_optimized.json  (output_schema/keyframes_optimized.schema.json)
//         WORK/optimize/trajectory.tum            one pose per scan:
//           T_world_scan = T_world_kf(opt) · T_world_kf(odom)⁻¹ · T_world_scan(odom)
//
// One landmark per floor: the landmarks associate merged into a floor (a
// level revisited) become one landmark, anchored at the earliest anchor
// key-frame; ramps and short level pieces stay landmarks of their own.
// ground: false is the paper's ICP-Odom (the result equals the odometry).
// Without ground observations (or without associate's output) the graph has
// odometry edges only: the stage succeeds, equal to the odometry, and warns.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/keyframes.hpp"
#include "io/trajectory.hpp"
#include "pipeline/pose_graph.hpp"
#include "pipeline/runtime.hpp"

namespace gs::optimize {

struct OptimizeConfig {
  bool ground = true;                   // SE3-plane factors (false: ICP-Odom, odometry edges only)
  bool one_landmark_per_floor = true;   // merge a floor's landmarks into one
  int max_iterations = 100;             // LM iterations at most
  double function_tolerance = 1e-10;    // relative cost change for convergence
  // Cauchy by default: one wrongly associated or biased ground observation
  // must not bend the trajectory (measured: garage Ground-Odom trans ATE
  // 6.89 m without, 1.02 m with; garage-demo 0.67 / 0.43 m; garage-small 0.030 / 0.034 m).
  std::string plane_loss = "cauchy";    // robust loss on the plane factors: none | huber | cauchy
  double plane_loss_scale = 3.0;        // its scale in σ (whitened residual)
  std::string landmark_frame = "world"; // landmark CP parameter: world (Π^w, eq. 19 as written) | anchor (Π^a)
  double min_world_cp_norm_m = 0.5;     // world: a landmark with |Π^w| below this is anchored instead [m]
  int plane_covariance_updates = 0;     // Σ_r recomputed at the current estimate and re-solved this many times
  // Beyond the paper (README "Beyond the paper"): the ground constraints fix
  // each key-frame's tilt relative to its floor, not the floor's tilt in the
  // world; that comes from the odometry chain, which tilts on ramps.
  bool tilt_prior = true;               // roll/pitch of each key-frame from the deskew EKF (gravity), when it ran in mode imu
  double tilt_sigma_deg = 0.1;          // added in quadrature to the EKF's own tilt σ (deskew/tilt_sigma.txt): its errors are correlated in time [deg]
  double parallel_floors_sigma_deg = 0.2;  // > 0: floor landmarks held parallel to the first floor with this 1σ (issue 6: floors parallel within 0.2°) [deg]
  // The ground factor. distance: eq. (19)'s observation split into the
  // key-frame's height above the landmark and (distance_normals) its normal.
  // In eq. (19)'s world form the observed normal's error δn enters the
  // height residual times the key-frame's horizontal distance from the world
  // origin (d_obs^w = d^j + (R n^j)ᵀ t): a 0.3° bias is 0.15 m at 30 m, beyond
  // Σ_Π, and the graph bends the weakest edges to absorb it. Basis: the 18
  // matrix cases (issue 16; those with tilt priors used it already): on the
  // 9 without, Ground-Odom helix32-noimu 0.180 -> 0.095 m, rawsweep-cw-noimu
  // 0.058 -> 0.046, industrial-vibe z 0.055 -> 0.042; the largest loss,
  // demo64-noimu Ground-SLAM z 0.032 -> 0.036 (its odometry 0.036).
  // cp: eq. (19) as written (make ablation's paper graph); auto: distance
  // with tilt priors, else cp (the default before).
  std::string plane_residual = "distance";  // distance (height + normal) | cp (eq. 19 as written) | auto: distance with tilt priors, else cp
  // distance: each observation's normal as its own residual, σ from Σ_Π
  // (garage Ground-Odom z 0.052 -> 0.040 m, floors 3.065 / 3.040 -> 3.046 /
  // 3.029 m apart, rot 0.130 -> 0.159 deg); false: a weak prior per landmark.
  bool distance_normals = true;
  // The ICP pitches systematically (campus −0.011°, garage −0.015° per
  // key-frame edge): a constant roll/pitch rate per metre is estimated with
  // the poses, so the tilt priors do not bend every edge to remove it (which
  // turned the heading: campus Ground-Odom yaw error 0.19° at the end).
  double tilt_rate_bias_sigma_deg_per_m = 0.05;  // > 0: the odometry's roll/pitch rate bias estimated, zero-mean prior of this 1σ; 0: none [deg/m]
  template <class V>
  void visit(V& v) {
    v("ground", ground, "SE3-plane factors of eq. (19); false: odometry edges only (ICP-Odom)");
    v("one_landmark_per_floor", one_landmark_per_floor,
      "the landmarks of one floor (revisits of a level) become one landmark");
    v("max_iterations", max_iterations, "Levenberg-Marquardt iterations at most");
    v("function_tolerance", function_tolerance, "relative cost change below which LM has converged");
    v.choice("plane_loss", plane_loss, {"none", "huber", "cauchy"}, "robust loss on the plane factors");
    v("plane_loss_scale", plane_loss_scale, "scale of the plane loss in sigma (whitened residual)");
    v.choice("landmark_frame", landmark_frame, {"world", "anchor"},
             "landmark CP parameter: world (the paper's eq. 19) or the first observer's frame");
    v("min_world_cp_norm_m", min_world_cp_norm_m,
      "world frame: a landmark with |CP| below this (near CP's singularity) is anchored instead [m]");
    v("plane_covariance_updates", plane_covariance_updates,
      "the plane residual covariance is recomputed at the current estimate and re-solved this many times");
    v("tilt_prior", tilt_prior,
      "roll and pitch of every key-frame referenced to gravity by the deskew EKF (WORK/deskew/motion.tum, mode imu); beyond the paper");
    v("tilt_sigma_deg", tilt_sigma_deg,
      "added in quadrature to the EKF's own 1 sigma tilt (deskew/tilt_sigma.txt), whose errors are correlated in time [deg]");
    v.choice("plane_residual", plane_residual, {"auto", "cp", "distance"},
             "ground factor: distance (the key-frame's height above the plane, and its normal with distance_normals), cp (eq. 19 as written, 3 dof), auto: distance when tilt priors are in the graph, else cp");
    v("distance_normals", distance_normals,
      "plane_residual distance: each observation's normal as its own residual with the sigma of its fit "
      "(the height factor alone leaves it to a weak prior per landmark); beyond the paper");
    v("tilt_rate_bias_sigma_deg_per_m", tilt_rate_bias_sigma_deg_per_m,
      "> 0: a constant roll and pitch rate bias of the odometry edges per metre is estimated with a "
      "zero-mean prior of this 1 sigma (the ICP's systematic pitch); 0: none; beyond the paper [deg/m]");
    v("parallel_floors_sigma_deg", parallel_floors_sigma_deg,
      "> 0: every floor landmark held parallel to the first floor with this 1 sigma; 0: off; beyond the paper [deg]");
  }
  void validate() const;  // ConfigError when a value is out of range
};

// One accepted ground observation of planes.json.
struct GroundObservation {
  int keyframe = 0;
  Eigen::Vector3d cp_kf = Eigen::Vector3d::Zero();
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
};

// A landmark of landmarks.json: its anchor, initial CP, floor, observers.
struct LandmarkMembership {
  int id = 0;
  int anchor = 0;
  int floor = -1;
  Eigen::Vector3d cp_anchor = Eigen::Vector3d::Zero();
  std::vector<int> keyframes;
};

std::vector<GroundObservation> read_planes(const std::filesystem::path& file);
std::vector<LandmarkMembership> read_landmarks(const std::filesystem::path& file);
// floors.json: the landmark ids of each floor, by floor id.
std::vector<std::pair<int, std::vector<int>>> read_floors(const std::filesystem::path& file);

// The graph: key-frame poses and odometry edges, and (when ground) one
// landmark per floor plus the non-floor landmarks, with their observations.
// InputError naming the file when a landmark names a key-frame without an
// accepted observation.
pose_graph::Graph build_graph(const io::Keyframes& keyframes, const std::vector<GroundObservation>& planes,
                              const std::vector<LandmarkMembership>& landmarks,
                              const std::vector<std::pair<int, std::vector<int>>>& floors,
                              bool one_landmark_per_floor, const std::filesystem::path& landmarks_file);

pose_graph::SolverOptions solver_options(const OptimizeConfig& config, int threads);



// keyframes_optimized.json (without schema and version).
nlohmann::json keyframes_optimized_json(const io::Keyframes& keyframes, const pose_graph::SolveResult& result,
                                        const OptimizeConfig& config);

struct Result {
  pose_graph::SolveResult solve;
  bool ground_used = false;  // plane factors in the graph
};
Result run(const OptimizeConfig& config, StageContext& ctx);

}  // namespace gs::optimize
