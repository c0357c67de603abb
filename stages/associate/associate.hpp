// groundslam-associate: ground planes observed at key-frames grouped into
// landmarks (paper §IV-D), landmarks grouped into floors.
//
// Consecutive observations (key-frames i, i+1 with a ground plane):
//   ΔΠ^i = Π^i − f(Π^{i+1}, T_i^{i+1})                       eq. (14)
//   e = ΔΠᵀ Ω ΔΠ ≤ χ²₃(probability)  → the same landmark      eq. (15)
//   Ω⁻¹ = Σ_Π^i + J Σ_Π^{i+1} Jᵀ (+ J_T Σ_T J_Tᵀ)            eq. (16) as J Σ Jᵀ
// with f of eqs. (3)–(4), J = ∂f/∂Π of eq. (17); the paper neglects the
// odometry's uncertainty Σ_T, pose_covariance adds it from the edges.
// Then the observation is tested against its landmark's running estimate
// (all its observations fused in the anchor frame, the relative pose's
// covariance composed along the odometry chain), so that a slope that
// changes slowly splits once the accumulated change is significant instead
// of chaining into one tilted plane (the paper's weakness, §VI).
//
// Landmarks are anchored in their first observing key-frame's LiDAR frame
// (DESIGN.md: no landmark at CP's singularity).
//
// Floors: a landmark whose world normal is within level_max_angle_deg of up
// and that spans floor_min_keyframes or more is a floor candidate; others
// (ramps, short pieces) are never floors. Candidates merge into one floor by
// world height under the key-frames solved with the landmarks' ground
// factors (level_with_ground; else under the odometry), within floor_merge_sigma of the
// drift-grown uncertainty (clamped to [floor_merge_min_m, floor_merge_max_m]),
// and by normal angle: every pair's heights, and the normal against the
// floor's key-frame-weighted mean normal (floor_merge_max_angle_deg), so
// landmarks tilted either way of one level by a shaking sensor's poses are
// one floor; groups formed before their mean was known merge by the same
// test. Under poses the ground has levelled, the odometry
// edges' vertical residuals where a landmark observes both key-frames give
// an a-posteriori variance factor of the odometry's vertical drift (vᵀPv/n,
// as in least-squares adjustment); a chain whose covariance claims less
// drift than the ground shows has its vertical variance scaled up by it.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "io/keyframes.hpp"
#include "pipeline/pose_graph.hpp"
#include "pipeline/runtime.hpp"

namespace gs::associate {

struct AssociateConfig {
  double probability = 0.999;            // chi-square test probability (3 dof) for "same plane"
  bool running_test = true;              // also test each observation against its landmark's running estimate
  bool pose_covariance = true;           // add the odometry edges' covariance to Ω (the paper neglects it)
  std::string up = "session";            // up direction: session (base z from T_base_lidar) | lidar-z
  double level_max_angle_deg = 2.0;      // a floor's normal is within this of up [deg]
  int floor_min_keyframes = 3;           // a floor landmark spans at least this many key-frames
  double floor_merge_sigma = 3.0;        // level landmarks merge within this many σ of height uncertainty
  double floor_merge_min_m = 0.15;       // height tolerance at least this [m]
  double floor_merge_max_m = 1.0;        // height tolerance at most this [m]
  double floor_merge_max_angle_deg = 2.0;  // merged landmarks' normals within this [deg]
  // Beyond the paper: the odometry tilts on ramps, so a level's landmarks sit
  // at heights that differ by the tilt times their distance and are not merged.
  bool level_with_tilt = true;           // heights and normals under the odometry levelled by the deskew EKF's tilt (mode imu)
  double tilt_sigma_deg = 0.1;           // added in quadrature to the EKF's tilt σ, as optimize's [deg]
  // Beyond the paper: the odometry's height also drifts along its own z
  // (campus: +0.95 m over 800 m with the tilt right), so a level revisited
  // across a slope sits metres off under it. The floors are merged under
  // the key-frames solved with every landmark's ground factors (each its own
  // plane, as optimize's; no floor yet), where the height follows the ground.
  // Off by default (issue 16's re-judging): on the 18 matrix cases and both
  // presets it changes no floor and no figure (Ground-Odom to 1 mm); the
  // heights under the odometry, with the chain's variance factor, merge
  // campus32-fast's revisits since the mid-sweep odometry.
  bool level_with_ground = false;        // merge floors by heights under the odometry solved with the landmarks' ground factors
  double tilt_rate_bias_sigma_deg_per_m = 0.05;  // that solve's odometry tilt-rate bias prior, as optimize's [deg/m]
  // Beyond the paper (issue 16): every tilt prior is checked against the
  // LiDAR (stages/associate/tilt_check.hpp) before associate's levelling and
  // optimize's priors use it; the verdict goes to associate/tilt_check.json.
  bool tilt_check = true;                     // false: every prior passes unchecked
  int tilt_check_window_keyframes = 10;       // window of the tests: ~12 m at the 1.2 m key-frame spacing, several fits averaged, shorter than a ramp
  double tilt_check_probability = 0.999;      // chi-square (2 dof) probability of a pass, as the plane test's
  // The run's test is one test per run, not one per key-frame: it needs no
  // margin for many tests, so the conventional single-test level.
  double tilt_check_run_probability = 0.99;   // chi-square (2M dof) probability of a pass of the run's test of the EKF's claimed σ
  double tilt_check_max_inflation = 2.0;      // a prior whose σ must grow more than this to pass is dropped: a σ off by more is not repaired by scaling
  double tilt_check_floor_sigma_deg = 0.2;    // a level floor's fitted normal beyond its Σ_Π, common to a window (flatness, fit bias; garage: 0.19° per axis observed, 0.12° claimed) [deg]
  double tilt_check_max_dropped_share = 0.5;  // more of the priors dropped than this: the EKF is not trusted, every prior dropped (the paper's graph)
  // The odometry's LiDAR-only fallback judges deskew's IMU + wheel
  // prediction of the motion, this check the EKF's tilt: a wheel that slips
  // breaks the first, not the second. Off (issue 16's matrix): on
  // demo32-stops-slip, whose prediction the odometry rejected, the check
  // trusts the tilt (run test 23.8 < 68.7, the EKF's tilt NEES 1.19 for 2
  // dof) and Ground-SLAM goes 0.043 -> 0.033 m; demo32-industrial-vibe's
  // diverged EKF fails the run's test by itself (162 > 61), as before.
  bool tilt_check_drop_on_rejected_prediction = false;  // the odometry rejected deskew's prediction for the LiDAR alone: every tilt prior dropped, whatever the check says
  bool tilt_check_shared_offset = true;       // every prior's σ covers the EKF's offset from the level floors averaged over the run (an error the priors share, tilt_check.hpp)
  template <class V>
  void visit(V& v) {
    v("probability", probability, "chi-square test probability (3 dof) for the same plane");
    v("running_test", running_test,
      "also test each observation against its landmark's running estimate (slow slope changes split)");
    v("pose_covariance", pose_covariance,
      "add the odometry edges' covariance to the test's uncertainty (the paper neglects it)");
    v.choice("up", up, {"session", "lidar-z"},
             "up direction: the base z axis from the session's T_base_lidar, or the LiDAR's z axis");
    v("level_max_angle_deg", level_max_angle_deg, "a floor's normal is within this of up [deg]");
    v("floor_min_keyframes", floor_min_keyframes, "a floor landmark spans at least this many key-frames");
    v("floor_merge_sigma", floor_merge_sigma,
      "level landmarks merge within this many sigma of their height uncertainty");
    v("floor_merge_min_m", floor_merge_min_m, "height tolerance of a merge at least this [m]");
    v("floor_merge_max_m", floor_merge_max_m, "height tolerance of a merge at most this [m]");
    v("floor_merge_max_angle_deg", floor_merge_max_angle_deg, "merged landmarks' normals within this [deg]");
    v("level_with_tilt", level_with_tilt,
      "world heights and normals under the odometry levelled by the deskew EKF's gravity-referenced tilt (odometry edges + tilt priors solved, deskew mode imu); beyond the paper");
    v("tilt_sigma_deg", tilt_sigma_deg, "added in quadrature to the EKF's own 1 sigma tilt, as optimize's [deg]");
    v("level_with_ground", level_with_ground,
      "floors merged by heights under the key-frames solved with the landmarks' ground factors (each "
      "landmark its own plane) instead of under the odometry, whose height drifts; beyond the paper");
    v("tilt_rate_bias_sigma_deg_per_m", tilt_rate_bias_sigma_deg_per_m,
      "level_with_ground: the solve's prior on the odometry's roll/pitch rate bias, as optimize's (0: none) [deg/m]");
    v("tilt_check", tilt_check,
      "every deskew tilt prior checked against the odometry's relative rotation and the level floors' fits before "
      "associate or optimize uses it (associate/tilt_check.json); false: unchecked; beyond the paper");
    v("tilt_check_window_keyframes", tilt_check_window_keyframes,
      "the check's sliding window, key-frames (centred on the prior's)");
    v("tilt_check_probability", tilt_check_probability, "chi-square (2 dof) probability below which a prior passes");
    v("tilt_check_run_probability", tilt_check_run_probability,
      "chi-square (2M dof) probability below which the run's test of the EKF's claimed sigma (the summed "
      "absolute d2 of M disjoint key-frame blocks) passes; one test per run, so no many-test margin");
    v("tilt_check_max_inflation", tilt_check_max_inflation,
      "a prior that passes only with its sigma scaled by more than this is dropped");
    v("tilt_check_floor_sigma_deg", tilt_check_floor_sigma_deg,
      "a level floor's fitted normal error beyond its covariance, common to a window (flatness, fit bias) [deg]");
    v("tilt_check_max_dropped_share", tilt_check_max_dropped_share,
      "more of the priors dropped than this share: the EKF is not trusted and every prior is dropped (the paper's graph)");
    v("tilt_check_drop_on_rejected_prediction", tilt_check_drop_on_rejected_prediction,
      "the odometry rejected deskew's IMU + wheel prediction for the LiDAR alone (odometry/qa.json): every tilt prior "
      "is dropped; false: the tilt check alone judges them");
    v("tilt_check_shared_offset", tilt_check_shared_offset,
      "every prior's sigma covers the EKF's offset from the level floors averaged over the run (an error the priors share); "
      "false: the priors' own sigma only");
  }
  void validate() const;  // ConfigError when a value is out of range
};

// A ground observation of ground-fit.
struct Observation {
  int keyframe = 0;
  Eigen::Vector3d cp_kf = Eigen::Vector3d::Zero();  // Π in the key-frame's LiDAR frame
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();    // its covariance
};

// One association test.
struct Gate {
  double chi2 = 0.0;   // eq. (15)
  bool same = false;   // chi2 ≤ threshold
};

// Eqs. (14)–(17) for consecutive observations i (prev) and i+1 (cur); T_prev_cur
// maps cur's points into prev (the paper's T_{i+1}^{i}), cov_T its covariance
// (right perturbation; zero to neglect it as the paper does).
Gate consecutive_test(const Observation& prev, const Observation& cur, const Eigen::Isometry3d& T_prev_cur,
                      const Matrix6d& cov_T, double threshold);

struct LandmarkEstimate {
  int anchor = 0;                                     // anchor key-frame
  Eigen::Vector3d cp_anchor = Eigen::Vector3d::Zero();
  Eigen::Matrix3d cov_anchor = Eigen::Matrix3d::Zero();
  Eigen::Matrix3d information = Eigen::Matrix3d::Zero();  // Σ of the fused observations' information
  Eigen::Vector3d information_vector = Eigen::Vector3d::Zero();
};
// The observation against the running estimate, T_anchor_cur its pose relative to the anchor.
Gate running_test(const LandmarkEstimate& estimate, const Observation& cur,
                  const Eigen::Isometry3d& T_anchor_cur, const Matrix6d& cov_T, double threshold);
// Fuses the observation into the estimate (information form, in the anchor frame).
void fuse(LandmarkEstimate* estimate, const Observation& cur, const Eigen::Isometry3d& T_anchor_cur,
          const Matrix6d& cov_T);

// Covariance of T_a_b T_b_c (right perturbations, independent).
Matrix6d compose_covariance(const Matrix6d& cov_ab, const Eigen::Isometry3d& T_b_c, const Matrix6d& cov_bc);

struct Decision {
  int from = 0, to = 0;                // key-frames of consecutive observations
  double chi2_consecutive = 0.0;
  std::optional<double> chi2_running;  // when tested
  bool same = false;
  std::string reason;                  // "same", "consecutive", "running"
};

struct Landmark {
  int id = 0;
  LandmarkEstimate estimate;
  std::vector<Observation> observations;
  std::vector<double> chi2_consecutive, chi2_running;  // per observation (NaN for the first)
  Eigen::Vector3d cp_world = Eigen::Vector3d::Zero();     // under the key-frame poses placed with
  Eigen::Vector3d normal_world = Eigen::Vector3d::UnitZ();  // oriented up
  double height_m = 0.0;   // mean height of the plane under its key-frames [m]
  double height_sigma_m = 0.0;  // σ of the height from the anchor's estimate [m]
  bool level = false;      // normal within level_max_angle_deg of up
  int floor = -1;          // floor id, -1 when none
};

struct Floor {
  int id = 0;
  double height_m = 0.0;
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  std::vector<int> landmarks, keyframes;
};

struct Association {
  double threshold = 0.0;  // χ²₃(probability)
  Eigen::Vector3d up_world = Eigen::Vector3d::UnitZ();
  std::vector<Landmark> landmarks;
  std::vector<Floor> floors;
  std::vector<Decision> decisions;
  // The merge's a-posteriori variance factor of the odometry's vertical drift
  // (place_and_merge): the mean of r²/σ² of the edges' vertical residuals
  // under the poses placed with, over the edges both of whose key-frames see
  // the same landmark; the chain's vertical variance is scaled by it when
  // above 1. 0 with no such edge (under the odometry itself: residuals 0).
  double vertical_variance_factor = 0.0;
  int vertical_residual_edges = 0;
};

// The whole association over the key-frames' observations (in key-frame
// order). up_lidar: up in the LiDAR frame (R_lidar_base e_z).
Association associate(const io::Keyframes& keyframes, const std::vector<Observation>& observations,
                      const Eigen::Vector3d& up_lidar, const AssociateConfig& config);

// The landmarks' world planes, heights and levels under the key-frame poses
// given, and the floors merged from them (what associate() ends with); run
// again under poses the ground has levelled (run()).
void place_and_merge(const io::Keyframes& keyframes, const AssociateConfig& config, Association* a);

nlohmann::json landmarks_json(const Association& a, const AssociateConfig& config);
nlohmann::json floors_json(const Association& a);

// Accepted observations of WORK/ground-fit/planes.json.
std::vector<Observation> read_planes(const std::filesystem::path& file);

// The key-frame poses of the odometry levelled by tilt priors: the graph of
// the odometry edges and the priors, solved (pipeline/pose_graph.hpp). The
// relative poses change only by the tilt corrections.
io::Keyframes level_keyframes(const io::Keyframes& keyframes, const std::vector<pose_graph::TiltObservation>& tilts);

// The key-frame poses solved with the odometry edges, the tilt priors (may
// be empty) and every landmark's ground factors, each landmark its own
// plane (optimize's default factors and loss, the tilt-rate bias with the
// prior given); nullopt when the solve fails. The merge tolerance stays the
// odometry chain's (an upper bound on the drift left, clamped to
// floor_merge_max_m, below a storey).
std::optional<io::Keyframes> ground_keyframes(const io::Keyframes& keyframes,
                                              const std::vector<pose_graph::TiltObservation>& tilts,
                                              const Association& a, double tilt_rate_bias_sigma_deg_per_m);

// The stage: reads keyframe-export/keyframes.json, ground-fit/planes.json and
// the session's mounting; writes associate/landmarks.json and floors.json.
Association run(const AssociateConfig& config, StageContext& ctx);

}  // namespace gs::associate
