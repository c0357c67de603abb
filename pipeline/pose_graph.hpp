// The pose graph of Ground-Odom and Ground-SLAM (paper §IV-E, Fig. 5): key-frame
// poses, ground-plane landmarks, odometry and loop edges, and the
// Levenberg–Marquardt solve of eq. (18)
//
//   F(x) = Σ_<i,j>∈C r_ijᵀ Ω_ij r_ij                                  eq. (18)
//
// over three kinds of residual:
//   - odometry edges: relative poses of consecutive key-frames with their
//     covariance composed along the odometry chain (keyframe-export);
//   - SE3-plane factors, eq. (19), one per ground observation;
//   - loop edges (loop-close), under a robust loss.
//
// Shared by the optimize and loop-close stages. This header is light: Ceres
// stays in pose_graph_factors.hpp (internal: the factors) and the two .cpp
// files that include it, pose_graph_factors.cpp and pose_graph_solve.cpp
// (DESIGN.md: heavy templates behind light headers); the graph's JSON is
// pose_graph_io.cpp.
//
// Conventions (DESIGN.md): T_a_b maps points of frame b into frame a; poses
// are perturbed on the right, T ⊞ ξ = T · Exp(ξ), ξ = [ω, v]; the Ceres
// manifold of a pose is exactly that (pose_graph_factors.hpp, Se3Manifold).
//
// Landmark parameterization (SolverOptions::landmark_frame; DESIGN.md, "CP is
// singular for a plane through the origin: anchor OR reject ‖Π‖ below a
// documented bound"):
//   - "world" (the paper's eq. 19 as written): the landmark's parameter is its
//     CP in the world frame, Π^w, a free 3-vector; each observation of
//     key-frame j gives r = Π^w − f(Π^j, T_j^w), a factor on Π^w and T_w_j
//     only. The world origin is the first LiDAR frame (~1.8 m above floor 0),
//     so floors are far from CP's singularity; a landmark with
//     ‖Π^w‖ < min_world_cp_norm_m at the initial estimate (a ramp whose plane
//     passes near the world origin) falls back to the anchored form below.
//   - "anchor": Π^a lives in the LiDAR frame of its anchor key-frame, ~1–2 m
//     above the ground; each observation's factor then also depends on the
//     anchor's pose (T_a_j = T_w_a⁻¹ T_w_j), which couples the anchor's tilt
//     with far key-frames through long lever arms.
// Either way the graph stores Π^a (PlaneLandmark::cp_anchor): the world form
// converts at entry (Π^w = f(Π^a, T_a_w) at the initial estimate) and back
// at exit with the optimized anchor pose.
//
// Gauge: the pose of key-frame `fixed_keyframe` (0: the first) is held
// constant; everything else (poses and landmarks) is free. In the world form
// the fixed key-frame's own observation then determines the Π^w of its floor
// (up to that observation's Σ_Π), and with it the height and tilt of all the
// key-frames that see the floor.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/geometry.hpp"

namespace gs::pose_graph {

// A relative-pose measurement: T_from_to (p_from = T_from_to p_to) with the
// covariance of its right perturbation [ω, v].
struct RelativeEdge {
  int from = 0, to = 0;                                         // key-frame indices
  Eigen::Isometry3d T_from_to = Eigen::Isometry3d::Identity();
  Matrix6d cov = Matrix6d::Identity();
};

// A ground observation: key-frame j saw the plane as Π^j (its LiDAR frame).
struct PlaneObservation {
  int keyframe = 0;
  Eigen::Vector3d cp_kf = Eigen::Vector3d::Zero();  // Π^j [m]
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();    // Σ_Π^j [m²]
};

// A ground landmark anchored in the LiDAR frame of key-frame `anchor`.
struct PlaneLandmark {
  int id = 0;
  int anchor = 0;                                     // anchor key-frame (its first observer)
  int floor = -1;                                     // floor id of associate/floors.json, -1 when none
  Eigen::Vector3d cp_anchor = Eigen::Vector3d::Zero();  // Π^a [m]
  std::vector<PlaneObservation> observations;
};

// A tilt measurement of a key-frame (beyond the paper): the direction of
// gravity's up seen in its LiDAR frame, from an orientation that is
// referenced to gravity (the deskew EKF's). It constrains roll and pitch,
// never yaw or position: the residual is r = R_w_kᵀ up_world − up_kf, two
// effective dof, σ per tangent axis.
struct TiltObservation {
  int keyframe = 0;
  Eigen::Vector3d up_kf = Eigen::Vector3d::UnitZ();     // unit, LiDAR frame of the key-frame
  Eigen::Vector3d up_world = Eigen::Vector3d::UnitZ();  // unit, world frame
  double sigma_rad = 0.0;                               // 1σ of the tilt per axis [rad]
};

struct Graph {
  std::vector<Eigen::Isometry3d> T_world_kf;  // one per key-frame, index = key-frame id
  std::vector<RelativeEdge> odometry;         // consecutive key-frames
  std::vector<RelativeEdge> loops;            // loop closures (robust loss)
  std::vector<PlaneLandmark> landmarks;
  std::vector<TiltObservation> tilts;         // gravity-referenced tilt priors (may be empty)
};

struct SolverOptions {
  bool use_planes = true;              // false: odometry (and loop) edges only — ICP-Odom
  int fixed_keyframe = 0;              // gauge: this key-frame's pose is held constant
  int max_iterations = 100;            // LM iterations at most
  double function_tolerance = 1e-10;   // Ceres' relative cost change for convergence
  double gradient_tolerance = 1e-12;
  double parameter_tolerance = 1e-10;
  std::string plane_loss = "none";     // none | huber | cauchy, on the whitened plane residual
  double plane_loss_scale = 3.0;       // loss scale in σ (whitened units)
  std::string loop_loss = "cauchy";    // none | huber | cauchy, on the whitened loop residual
  double loop_loss_scale = 3.0;        // loss scale in σ (whitened units)
  bool loop_loss_annealing = true;     // graduated non-convexity: the loop loss narrows from wide to loop_loss_scale
  double loop_loss_annealing_factor = 3.0;  // the scale shrinks by this factor per solve
  // Landmark parameterization (see the header comment): world | anchor.
  std::string landmark_frame = "world";
  // World form: a landmark with ‖Π^w‖ below this at the initial estimate is
  // anchored instead [m] (CP's singularity; the floors of a garage are ≥ ~1 m
  // from the first LiDAR frame, a ramp's infinite plane may pass closer).
  double min_world_cp_norm_m = 0.5;
  // Σ_r = J_Π Σ_Π^j J_Πᵀ (J_Π = ∂r/∂Π^j) depends on the estimate. It is
  // computed at the initial estimate, then recomputed at the current one and
  // the problem solved again, this many times (0: frozen at the initial estimate).
  // Default 0, measured: garage-demo Ground-Odom ATE 0.357 m / 0.895 deg with 0,
  // 0.393 / 1.147 with 2, 0.409 / 1.252 with 5 (world form; garage-small 0.025 m
  // either way): re-linearizing at an estimate the planes have already bent
  // does not help while the observations disagree with each other.
  int plane_covariance_updates = 0;
  // Floors of a structured building are parallel: a factor between the
  // normal of every floor landmark (PlaneLandmark::floor >= 0, world form)
  // and the normal of the first floor's, σ per axis [deg]; 0: off. Beyond
  // the paper: it keeps a level reached over a ramp from inheriting the
  // odometry's tilt there when nothing else references it to gravity.
  double parallel_floors_sigma_deg = 0.0;
  // The ground factor of a world-form landmark: "cp", eq. (19) (the whole
  // CP, 3 dof), or "distance", the key-frame's height above the plane only
  // (1 dof, pose_graph_factors.hpp HeightFactor), for graphs whose tilt comes from
  // tilt priors. Beyond the paper.
  std::string plane_residual = "cp";
  // "distance": each observation's normal also enters, as its own residual
  // R_w_j n_j − n_w in the world (pose_graph_factors.hpp NormalFactor), with the σ of
  // Σ_Π's tangent part: a ramp's slope then comes from its fits under the
  // tilt-referenced key-frames rather than from the odometry's height gain
  // along it. false: only a weak prior per landmark at its initial normal.
  bool distance_normals = true;
  // distance_normals false: each landmark's normal held at its initial
  // estimate with this 1σ, so that a landmark whose key-frames lie on a line
  // is determined [deg].
  double distance_normal_sigma_deg = 1.0;
  bool use_tilts = true;               // the graph's tilt priors (Graph::tilts) in the solve
  // > 0: the odometry edges' constant roll and pitch rate bias per metre
  // (pose_graph_factors.hpp BiasedRelativePoseFactor) is estimated with a zero-mean
  // prior of this 1σ, when the graph has tilt priors; the solved graph's
  // odometry edges come without it. 0: none. Beyond the paper [deg/m].
  double tilt_rate_bias_sigma_deg_per_m = 0.0;
  int threads = 1;
};

// Statistics of one kind of residual; χ² = rᵀ Ω r (the terms of eq. 18).
struct FactorStats {
  int count = 0;
  double chi2_sum = 0.0;
  double chi2_mean = 0.0;
  double chi2_median = 0.0;
  double chi2_max = 0.0;
  double rms_translation_m = 0.0;  // pose edges: RMS of the translation error [m]
  double rms_rotation_deg = 0.0;   // pose edges: RMS of the rotation error [deg]
  double rms_m = 0.0;              // planes: RMS of ‖r‖ of eq. (19) [m]
  double max_m = 0.0;              // planes: largest ‖r‖ [m]
};

struct GraphStats {
  FactorStats odometry, loops, planes;
  FactorStats tilts;     // rms_rotation_deg: RMS tilt disagreement with the priors [deg]
  FactorStats parallel;  // rms_rotation_deg: RMS angle of the floors to the first floor [deg]
  double total_chi2 = 0.0;  // F(x) of eq. (18), without the robust losses (and the tilt-rate bias prior; after the solve the edges come without the bias)
};

struct SolveResult {
  Graph graph;                    // the input with optimized poses and landmark CPs
  bool converged = false;         // Ceres terminated by a tolerance (not by iterations or failure)
  bool usable = false;            // Ceres' solution is usable
  std::string termination;        // Ceres' full report line
  int iterations = 0;             // LM iterations (successful and not)
  double cost_initial = 0.0;      // Ceres cost ½ Σ ρ(‖S r‖²) before (first solve's loss)
  double cost_final = 0.0;        // ... after (the final loss)
  int solves = 0;                 // Ceres solves (more than one when the loop loss is annealed)
  GraphStats before, after;       // per-factor statistics (no robust loss)
  std::vector<double> loop_chi2;  // per loop edge, after
  std::vector<double> loop_weight;  // per loop edge, the robust loss's weight ρ'(χ²) after (1: fully trusted)
  int plane_factors = 0;          // SE3-plane residual blocks in the problem
  int tilt_factors = 0;           // tilt priors in the problem
  int parallel_factors = 0;       // parallel-floor factors in the problem
  std::string plane_residual;     // the options' ground factor (cp | distance), for a later re-solve
  double parallel_floors_sigma_deg = 0.0;  // the options' parallel-floor σ, likewise
  bool distance_normals = false;  // the options' distance_normals, likewise
  double tilt_rate_bias_sigma_deg_per_m = 0.0;  // the bias prior solved with (0: not estimated), likewise
  Eigen::Vector2d tilt_rate_bias_deg_per_m = Eigen::Vector2d::Zero();  // the odometry's roll, pitch rate bias solved [deg/m]
  int world_landmarks = 0;        // landmarks solved as Π^w (landmark_frame world)
  int anchored_landmarks = 0;     // ... as Π^a (landmark_frame anchor, or the ‖Π^w‖ fallback)
  int fixed_keyframe = 0;
};

// Throws std::invalid_argument when the graph is inconsistent (an edge or an
// observation naming a key-frame that does not exist, a landmark without its
// anchor, a non-positive-definite covariance).
void validate(const Graph& graph);

// The solve of eq. (18). Odometry edges and plane factors get their
// information from their covariances; loops likewise, under options.loop_loss.
SolveResult optimize(const Graph& graph, const SolverOptions& options);

// The statistics of a graph as it stands (the same residuals as the solve).
GraphStats evaluate(const Graph& graph, const SolverOptions& options);

// ---------------------------------------------------------------------------
// The residuals, in plain Eigen (the Ceres factors compute the same).

// Relative-pose residual: r = Log(T_from_to_measured⁻¹ · T_world_from⁻¹ · T_world_to) = [ω, v],
// the right perturbation that takes the measurement to the estimate; its
// information is the edge's cov⁻¹.
Vector6d relative_pose_residual(const Eigen::Isometry3d& T_world_from,
                                const Eigen::Isometry3d& T_world_to,
                                const Eigen::Isometry3d& T_from_to_measured);

// Covariance of the anchored eq. (19) residual from Σ_Π^j (DESIGN.md: "the
// information of (19) lives in the frame of the residual: propagate Σ_Π^j
// through ∂r/∂Π^j"): Σ_r = J Σ_Π^j Jᵀ, J = ∂r/∂Π^j.
Eigen::Matrix3d plane_residual_covariance(const Eigen::Vector3d& cp_anchor,
                                          const Eigen::Isometry3d& T_world_anchor,
                                          const Eigen::Isometry3d& T_world_kf,
                                          const PlaneObservation& observation);

// Tilt prior residual (unwhitened): R_w_kᵀ up_world − up_kf.
Eigen::Vector3d tilt_residual(const Eigen::Isometry3d& T_world_kf, const TiltObservation& observation);

// Covariance of T_a_c = T_a_b · T_b_c from the covariances of the two factors
// (right perturbations, independent): Ad(T_b_c⁻¹) Σ_ab Ad(T_b_c⁻¹)ᵀ + Σ_bc.
Matrix6d compose_covariance(const Matrix6d& cov_ab, const Eigen::Isometry3d& T_b_c,
                            const Matrix6d& cov_bc);

// ---------------------------------------------------------------------------
// Checks of the Ceres factors (for tests): the analytic Jacobians against
// Ceres' numeric differentiation (ceres::GradientChecker, in the tangent
// space of the SE(3) manifold), and the manifold's own consistency.

struct JacobianCheck {
  bool ok = false;
  double max_abs_error = 0.0;       // largest |J_analytic − J_numeric| over the blocks (whitened)
  double max_relative_error = 0.0;  // as Ceres reports it
  std::string message;              // GradientChecker's report when not ok
};
// The world-frame SE3-plane factor (eq. 19 as written) for observation `cp_j`
// of key-frame j and the landmark Π^w.
JacobianCheck check_world_plane_factor(const Eigen::Vector3d& cp_world, const Eigen::Isometry3d& T_world_kf,
                                       const PlaneObservation& observation);
// Covariance of the world-frame eq. (19) residual: Σ_r = J Σ_Π^j Jᵀ, J = ∂r/∂Π^j
// (it depends on T_w_j, not on Π^w).
Eigen::Matrix3d world_plane_residual_covariance(const Eigen::Vector3d& cp_world, const Eigen::Isometry3d& T_world_kf,
                                                const PlaneObservation& observation);
// The SE3-plane factor (anchored eq. 19) for observation `cp_j` of key-frame j
// with the landmark in anchor a's frame.
JacobianCheck check_plane_factor(const Eigen::Vector3d& cp_anchor, const Eigen::Isometry3d& T_world_anchor,
                                 const Eigen::Isometry3d& T_world_kf, const PlaneObservation& observation);
// The relative-pose factor (autodiff) with the manifold.
JacobianCheck check_relative_pose_factor(const Eigen::Isometry3d& T_world_from,
                                         const Eigen::Isometry3d& T_world_to, const RelativeEdge& edge);
// The odometry edge with the tilt-rate bias b [rad/m] (autodiff), likewise:
// its residual is that of the edge with the bias taken out, T̃ B⁻¹.
JacobianCheck check_biased_relative_pose_factor(const Eigen::Isometry3d& T_world_from,
                                                const Eigen::Isometry3d& T_world_to, const RelativeEdge& edge,
                                                const Eigen::Vector2d& bias_rad_per_m);
// The tilt prior (autodiff) with the manifold; also its residual against tilt_residual / σ.
JacobianCheck check_tilt_factor(const Eigen::Isometry3d& T_world_kf, const TiltObservation& observation);
// Plus/Minus/PlusJacobian/MinusJacobian of the SE(3) manifold at T against
// finite differences and against gs::se3_exp; returns the largest error.
double check_se3_manifold(const Eigen::Isometry3d& T, const Vector6d& delta);

// ---------------------------------------------------------------------------
// Key-frame poses carried to every scan (DESIGN.md, "Names the tools and
// tests rely on"):
//   T_world_scan = T_world_kf(optimized) · T_world_kf(odometry)⁻¹ · T_world_scan(odometry),
// kf the last key-frame at or before the scan (by scan index). Scans before
// the first key-frame use it. `keyframe_scans` increasing.
std::vector<Eigen::Isometry3d> carry_to_scans(const std::vector<Eigen::Isometry3d>& T_world_scan_odometry,
                                              const std::vector<int>& keyframe_scans,
                                              const std::vector<Eigen::Isometry3d>& T_world_kf_odometry,
                                              const std::vector<Eigen::Isometry3d>& T_world_kf_optimized);

// ---------------------------------------------------------------------------
// The graph on disk (inside optimize's keyframes_optimized.json, "graph"):
// {"keyframes": [[7]...], "odometry": [{from, to, T_from_to, cov}], "loops": [...],
//  "landmarks": [{id, anchor, floor, cp_anchor, observations: [{keyframe, cp_kf, cov}]}]}.
nlohmann::json graph_to_json(const Graph& graph);
// The landmarks' planes in the world under the graph's poses, as
// keyframes_optimized.json lists them: [{id, anchor_keyframe, floor (or
// null), cp_anchor, cp_world, normal_world (oriented up), offset_m (n_wᵀ p of
// its points), observations}].
nlohmann::json landmarks_world_json(const Graph& graph);
// InputError naming `file` on a malformed graph.
Graph graph_from_json(const nlohmann::json& j, const std::filesystem::path& file);
nlohmann::json stats_to_json(const GraphStats& stats);

// [tx, ty, tz, qx, qy, qz, qw]
nlohmann::json pose_json(const Eigen::Isometry3d& T);

}  // namespace gs::pose_graph
