// groundslam-odometry: scan-to-map point-to-plane ICP on the sensor-centric
// sliding map (paper §IV-B).
//
// Per scan k (stamp s_k):
//   1. read the raw scan, correct the vertical angle (io::correct_vertical_angle),
//      compensate it to its stamp (pipeline/motion.hpp) with
//        - WORK/deskew/motion.tum when deskew ran in imu mode, else
//        - a constant velocity: first ξ = Log(T_{k-2,k-1}) / (s_{k-1} - s_{k-2})
//          (read ahead, the last twist known then; zero for the first
//          scans), then, once T_{k-1,k} is registered, its own twist, and the
//          scan registered again (recompensate_cv); the points are then
//          moved into the sensor frame at the sweep's middle (mid_sweep),
//          in which steps 2–4 run, and the pose brought back to the stamp
//          with the same twist (deskew motion: likewise), else
//        - nothing, for already compensated scans (KITTI) or scans without
//          per-point time;
//   2. predict T_{k-1,k}: the deskew motion between the stamps, or constant
//      velocity Exp(ξ (s_k - s_{k-1})); raw sweeps without per-point time get
//      it from the azimuth on read (io::read_scan);
//   3. register the voxel-downsampled scan to the sliding map (which lives in
//      L_{k-1}): T_{k-1,k} = T_map_scan, with Censi's covariance, scaled and
//      floored (CovarianceCalibration);
//   4. move the map into L_k, eqs. (5)–(6), and maintain it with the scan
//      (observation-based, or range-based = ICP-Odom*).
//
// Outputs (WORK/odometry/, all atomic):
//   trajectory.tum   T_world_lidar per scan, world = the first scan's LiDAR frame
//   edges.json       T_{k,k+1} and its covariance per consecutive pair
//                    (output_schema/odometry_edges.schema.json)
//   scan_motion.csv  the twist each scan was compensated with (zeros when
//                    none; written whenever deskew/motion.tum is absent, so
//                    io::ScanReader compensates as the odometry did)
//   scans.csv        per-scan statistics and flags
//   qa.json          counts, map size and time statistics (Tables I–II), NEES
#pragma once

#include <Eigen/Geometry>
#include <deque>
#include <filesystem>
#include <string>
#include <vector>

#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/geometry.hpp"
#include "pipeline/registration.hpp"
#include "pipeline/runtime.hpp"
#include "pipeline/sliding_map.hpp"

namespace gs::odometry {

// Physical limits of the platform: a motion beyond them flags the scan
// ("motion_limit"); without deskew the translation is also held to the
// acceleration bound (hold_translation): in a featureless stretch the ICP
// stopped a 4.5 m/s drive within a scan (helix32-noimu, before mid-sweep).
struct MotionLimits {
  double max_speed_m_s = 30.0;         // faster: flagged [m/s]
  double max_accel_m_s2 = 15.0;        // larger change of velocity between scans: flagged [m/s²] (1.5 g, beyond any ground vehicle's braking)
  double max_turn_rate_deg_s = 120.0;  // faster rotation: flagged [deg/s]
  bool hold_translation = true;        // without deskew: a translation off the constant-velocity prediction by more than max_accel_m_s2·dt² takes the prediction's (flag held_translation)
  // ... and beyond hold_noise_factor × the 90 % quantile of the last 50
  // scans' departures from it: a vibrating platform's registration departs
  // from constant velocity by its noise alone (demo32-industrial-vibe
  // LiDAR-only: 22 scans held, Ground-SLAM 0.071 -> 0.189 m, without this).
  // 3 × the 90 % quantile: about 7.5 σ of a 3-d Gaussian departure.
  double hold_noise_factor = 3.0;      // the hold's bound is at least this × the 90 % quantile of the recent departures
  template <class V>
  void visit(V& v) {
    v("max_speed_m_s", max_speed_m_s, "faster: the scan is flagged motion_limit [m/s]");
    v("max_accel_m_s2", max_accel_m_s2,
      "larger change of velocity between consecutive scans: flagged motion_limit [m/s^2]");
    v("max_turn_rate_deg_s", max_turn_rate_deg_s, "faster rotation: flagged motion_limit [deg/s]");
    v("hold_noise_factor", hold_noise_factor,
      "the hold's bound is also at least this times the 90 % quantile of the last 50 accepted "
      "scans' departures from constant velocity [m/s^2]: the registration's own noise (3: ~7.5 sigma)");
    v("hold_translation", hold_translation,
      "without deskew's prediction: a registered translation off the constant-velocity prediction by "
      "more than max_accel_m_s2 dt^2 takes the prediction's, with that as its sigma (flag "
      "held_translation; the rotation stays the ICP's)");
  }
};

// The covariance defaults of the odometry, calibrated by NEES on the
// simulator's garage-small preset (deskew imu mode, default config; never on
// the session measured). Mean NEES/6 of the 284 frame-to-frame edges against
// the ground truth: scale 10, floors 5 mm / 0.02° (pipeline's provisional
// defaults): 0.09 (far too pessimistic); scale 1, same floors: 0.37; scale 3,
// floors 1 mm / 0.005°: 0.31; scale 1, floors 1 mm / 0.005°: 1.00. The
// simulator's noise is the sensor model Censi assumes; on real data expect
// NEES/6 above 1 (systematic errors) and raise `scale` in the profile.
inline CovarianceCalibration default_calibration() {
  CovarianceCalibration c;
  c.scale = 1.0;
  c.min_sigma_translation_m = 0.001;
  c.min_sigma_rotation_deg = 0.005;
  return c;
}

// The registration defaults of the odometry (pipeline's IcpConfig defaults
// otherwise): tighter planarity and a narrow fine kernel, so that points
// matched across an edge or corner, or to the normal of a curved ring arc,
// bias the estimate less; a wider normal neighbourhood, so that a sparse
// sensor's rings (16 beams at 2° are ~1 m apart on the floor) still make a
// surface. Chosen on the box test scene and checked on KITTI 05 (never on the
// garage presets); the coarse pass (coarse_kernel_scale_m) keeps the
// convergence basin wide.
inline IcpConfig default_icp() {
  IcpConfig c;
  c.kernel_scale_m = 0.03;
  c.normal_radius_m = 1.5;
  c.normal_max_neighbours = 30;
  c.normal_max_curvature = 0.02;
  return c;
}

// The sliding map of the odometry: the paper's steps 1–4, and (beyond the
// paper) an associated point takes its observation's position when that
// observation's σ is at most half the point's current one (its last
// observation's, step 2, grown by the motion since, eq. 6): a surface first
// seen from afar (range bias, elevation error) or not seen for a while gives
// way to a much closer look, while the steady re-observations of a point keep
// it where it is, so the map does not follow the current pose (with any
// tighter sighting it does: garage yaw 0.055 -> 0.214 deg in session 2).
// Garage ICP-Odom trans / rot: steps 1–4 0.562 m / 0.406 deg, with the
// refresh 0.161 / 0.522 (README "Beyond the paper").
inline SlidingMapConfig default_sliding_map() {
  SlidingMapConfig c;
  c.refresh_positions = true;
  c.refresh_sigma_ratio = 0.5;
  return c;
}

struct OdometryConfig {
  double vertical_angle_correction_deg = 0.0;  // elevation correction of every point (KITTI's HDL-64E: ~0.2) [deg]
  std::string calibration_file = "";           // groundslam-calibrate's calibration.json applied to every raw scan on read ("": none)
  double min_range_m = 1.0;                    // nearer points (the vehicle itself) are dropped [m]
  double max_range_m = 100.0;                  // farther points are dropped [m]
  double icp_voxel_m = 0.5;                    // the scan registered is downsampled at this [m]
  double coarse_kernel_scale_m = 0.3;          // first ICP pass with this kernel scale, then icp.kernel_scale_m (0: one pass) [m]
  double failure_sigma_translation_m = 0.5;    // 1σ per axis of a failed scan's edge without deskew motion, and of the map's ageing after any failure [m]
  double failure_sigma_rotation_deg = 2.0;     // ... and of its rotation [deg]
  // With deskew's IMU + wheel motion as the prediction a failed scan keeps a
  // motion whose error over one scan the EKF holds under 1 cm and 0.05°
  // (deskew's tests; garage-small: 5 mm, 0.016° RMS): twice that as 1σ, so a
  // failed scan does not become a hinge the ground constraints bend.
  double failure_sigma_deskew_translation_m = 0.02;  // 1σ per axis of a failed scan's edge, deskew prediction [m]
  double failure_sigma_deskew_rotation_deg = 0.1;    // ... and of its rotation [deg]
  // An ICP estimate that deskew's prediction rules out is a failure: in a
  // tunnel the registration can converge 0.4 m along the axis (garage's ramps),
  // and the map it then moves holds every later scan to the wrong position.
  double prediction_tilt_sigma_deg = 0.0;      // > 0: each registration fused with deskew's roll and pitch increment of this 1σ (0: off) [deg]
  double prediction_gate_chi2 = 27.86;         // Mahalanobis² of ICP − deskew prediction beyond this (chi², 6 dof, p = 1e-4): failed, flagged off_prediction (0: off)
  // A prediction is itself checked before it may fail an ICP: on an
  // independent campus the EKF's prediction was off by 0.1 m / 0.3° on 17
  // scans, and gating them held the whole heading drift of the run (issue 15).
  bool prediction_gate_history = true;         // a gated scan keeps its ICP when the ICP's constant-velocity history sides with it (flag prediction_overruled)
  // The prediction's σ is itself checked against the ICP (issue 15): on a
  // handheld walk with a consumer IMU the EKF's increments were off by more
  // than their σ on most scans, the gate failed 19 % of them (ATE 11.9 m),
  // and the ICP alone, ungated, was at 0.031 m.
  int prediction_gate_window = 50;             // scans (5 s at 10 Hz) over which the gate's 90 % quantile of d² is measured against χ²₆'s, 10.645: a ratio above 1 widens the gate and a kept prediction's σ² by it (0: fixed gate)
  double min_overlap = 0.3;                    // fewer source points matched to the map: flagged low_overlap
  // Without deskew's prediction the fallback of a failed ICP is the constant
  // velocity (0.5 m / 2° σ) and a wiped map; an ICP that ran out of
  // iterations while most of its points matched is far better than that
  // (KISS-ICP keeps every estimate). On a LiDAR-only garage 8 % of the scans
  // failed so, each wipe leaving the next scans a map of a few scans.
  bool keep_supported_unconverged = true;      // no deskew: an unconverged ICP with overlap >= min_overlap keeps its estimate (flag unconverged)
  bool recompensate_cv = true;                 // constant velocity: each scan compensated again with its own increment and re-registered
  // In a ramp's tunnel the ICP cannot fix the motion along the axis: its
  // covariance says so (σ 2-3 cm there against 5 mm), and its estimate
  // slid or oscillated 0.1 m a scan (demo64 LiDAR-only, demo64-noimu).
  // 0.01 m: the constant-velocity prediction's error a·dt² at 1 m/s² and
  // 10 Hz, a car's or walker's typical acceleration.
  double cv_prediction_sigma_m = 0.01;         // constant velocity: along covariance directions with σ beyond this, the translation fused with the prediction (flag prediction_fused; 0: off) [m]
  // 50: 5 s at 10 Hz, as the gate's window: 50 differences give a variance
  // to ~20 %, and a change of gait or floor is followed within seconds.
  int cv_smoothing_window = 50;                // constant velocity: the twist smoothed by TwistSmoother over this many accepted increments (0: the last increment alone)
  // A twist error δ over the sweep shifts a scan compensated to its stamp
  // (the sweep's start) by about δ·T/2; in the frame at the middle of its
  // sweep the same error bends it symmetrically and, to first order, does
  // not move it (KISS-ICP deskewed so before v1.2). At constant velocity that error
  // fed the next twist; with deskew's motion it is the EKF's error over the
  // sweep. The stamp pose is recovered with the same motion.
  bool mid_sweep = true;                       // each raw sweep registered in the sensor frame at the middle of its sweep
  int min_inliers = 200;                       // fewer ICP inliers: flagged few_inliers
  double max_failed_share = 0.05;              // more failed scans than this share: exit 4 (unreliable)
  bool allow_unreliable = false;               // true: a run beyond max_failed_share finishes with a loud warning
  // A diverged EKF (industrial IMU on a vibrating van: 53 % of the scans off
  // its prediction, which ran metres from the truth) must not take the
  // odometry with it: the LiDAR alone tracks such a drive (issue 15).
  bool lidar_only_fallback = true;             // > max_failed_share of the scans off deskew's prediction at its nominal σ: rerun without it (constant velocity), keep the run with fewer doubtful scans
  IcpConfig icp = default_icp();               // scan-to-map registration
  SlidingMapConfig sliding_map = default_sliding_map();  // the sensor-centric sliding map
  CovarianceCalibration covariance = default_calibration();  // Censi's covariance scaled and floored
  MotionLimits limits;                         // platform limits for the per-scan flags

  template <class V>
  void visit(V& v) {
    v("vertical_angle_correction_deg", vertical_angle_correction_deg,
      "elevation correction applied to every point (KITTI's HDL-64E needs ~0.2; 0: none) [deg]");
    v("calibration_file", calibration_file,
      "groundslam-calibrate's calibration.json applied to every raw scan on read (a second pass on calibrated scans; \"\": none)");
    v("min_range_m", min_range_m, "nearer points (the vehicle itself) are dropped [m]");
    v("max_range_m", max_range_m, "farther points are dropped [m]");
    v("icp_voxel_m", icp_voxel_m, "the scan is downsampled at this before registration [m]");
    v("coarse_kernel_scale_m", coarse_kernel_scale_m,
      "coarse-to-fine: a first ICP pass with this wide kernel pulls in a poor prediction, the "
      "second with icp.kernel_scale_m refines it (0: one pass) [m]");
    v("failure_sigma_translation_m", failure_sigma_translation_m,
      "1-sigma per axis of the edge of a scan whose ICP failed (the prediction is kept) [m]");
    v("failure_sigma_rotation_deg", failure_sigma_rotation_deg,
      "1-sigma per axis of the rotation of such an edge [deg]");
    v("failure_sigma_deskew_translation_m", failure_sigma_deskew_translation_m,
      "1-sigma per axis of a failed scan's edge when the prediction is deskew's IMU + wheel motion [m]");
    v("failure_sigma_deskew_rotation_deg", failure_sigma_deskew_rotation_deg, "... and of its rotation [deg]");
    v("prediction_tilt_sigma_deg", prediction_tilt_sigma_deg,
      "> 0: each registration is fused with deskew's roll and pitch increment over the scan, of this "
      "1 sigma (the EKF's is ~0.004 deg per scan on garage against the ICP's 0.01-0.016); 0: off [deg]");
    v("prediction_gate_chi2", prediction_gate_chi2,
      "with deskew's prediction: an ICP estimate whose squared Mahalanobis distance from it (the "
      "prediction's and the ICP's covariance) is beyond this is a failed scan, flagged "
      "off_prediction (chi-square, 6 dof: 27.86 is p = 1e-4; 0: no gate)");
    v("prediction_gate_history", prediction_gate_history,
      "the gate asks a third opinion, the ICP's own last increment at constant velocity: when it "
      "sides with the ICP against deskew's prediction, the prediction loses (prediction_overruled)");
    v("prediction_gate_window", prediction_gate_window,
      "the gate's prediction checked against the ICP: over the last this many registrations the "
      "90 % quantile of their squared distance from the prediction, against chi-square 6 dof's "
      "(10.645); above 1, the ratio scales the prediction's covariance in the gate and on a failed "
      "scan's edge (qa.json: prediction_gate; 0: the gate as configured)");
    v("min_overlap", min_overlap,
      "share of registered points matched to the map below this: flagged low_overlap");
    v("mid_sweep", mid_sweep,
      "each raw sweep is registered in the sensor frame at the middle of its sweep, where an error "
      "of the motion it was compensated with (the constant velocity's twist, the EKF's) bends it "
      "symmetrically instead of shifting it; trajectory and edges are brought back to the stamps "
      "with that motion");
    v("recompensate_cv", recompensate_cv,
      "constant-velocity compensation (no deskew motion): once a scan is registered it is "
      "compensated again with its own increment's twist and registered once more; with only the "
      "previous increment's twist the errors oscillate undamped from scan to scan");
    v("cv_prediction_sigma_m", cv_prediction_sigma_m,
      "constant velocity: along each eigen-direction of the registration's translation covariance "
      "whose sigma exceeds this, the translation is fused with the constant-velocity prediction of "
      "this sigma (a direction the scene does not fix, a ramp's tunnel; flag prediction_fused); "
      "0: off [m]");
    v("cv_smoothing_window", cv_smoothing_window,
      "constant velocity: the twist that predicts and compensates a scan is the increments' twist "
      "smoothed by a local-level Kalman filter whose noise is measured over this many accepted "
      "increments (a shake faster than the scan rate is averaged out, a twist that wanders more "
      "than its noise keeps gain ~1); 0: the last increment alone");
    v("min_inliers", min_inliers, "fewer ICP inliers: flagged few_inliers");
    v("keep_supported_unconverged", keep_supported_unconverged,
      "without deskew's prediction: an ICP that ran out of iterations keeps its estimate when at "
      "least min_overlap of its points matched the map (flag unconverged), instead of the "
      "constant-velocity guess and a wiped map");
    v("max_failed_share", max_failed_share,
      "share of failed scans (not converged, off the prediction) above this: the odometry is "
      "unreliable, exit 4, the chain stops (see allow_unreliable)");
    v("lidar_only_fallback", lidar_only_fallback,
      "when more than max_failed_share of the scans are off deskew's prediction at its nominal sigma, "
      "the odometry runs again without deskew's motion (constant velocity, LiDAR only) and keeps the "
      "run with fewer doubtful scans (failed, unconverged, motion_limit, low_overlap); qa.json says so");
    v("allow_unreliable", allow_unreliable,
      "true: an unreliable odometry finishes anyway, with an ODOMETRY UNRELIABLE warning in qa.json");
    v.section("icp", icp, "scan-to-map point-to-plane ICP");
    v.section("sliding_map", sliding_map, "sensor-centric sliding map (paper §IV-B)");
    v.section("covariance", covariance,
              "Censi's covariance scale and floor (NEES-calibrated on garage-small)");
    v.section("limits", limits, "platform limits: motion beyond them flags the scan");
  }
  // ConfigError when a value is out of range.
  void validate() const;
};

// The covariance of a failed scan's edge: that of the prediction it keeps
// (failure_sigma_*), deskew's grown by `gap`, the time since the previous
// scan in scan periods (> 1 when scans were dropped).
Matrix6d failure_covariance(const OdometryConfig& config, bool deskew_prediction, double gap = 1.0);

// The ICP estimate T_est (covariance cov, right perturbation [ω, v]) fused
// with the prediction's roll and pitch increment (ω_x, ω_y of
// Log(T_pred⁻¹ T_est) held to 0 with σ): information form in the
// prediction's tangent space; yaw and translation are the ICP's alone.
void fuse_prediction_tilt(const Eigen::Isometry3d& T_pred, double sigma_rad, Eigen::Isometry3d* T_est, Matrix6d* cov);

// Along each eigen-direction v of the estimate's translation covariance
// (right perturbation [ω, v], cov's lower block) whose σ² = λ exceeds the
// prediction's sigma_m², the translation moves towards the prediction's by
// the Kalman weight: t -= v vᵀ(t - t_pred) λ / (λ + sigma_m²). Directions
// the scene fixes (λ <= sigma_m²) keep the estimate. True when any moved.
bool fuse_open_directions(const Eigen::Isometry3d& T_pred, double sigma_m, const Matrix6d& cov,
                          Eigen::Isometry3d* T_est);

// One scan's statistics (a row of scans.csv).
struct ScanStats {
  size_t scan = 0;
  double stamp = 0.0;
  int points_in = 0;       // points read (finite)
  int points_used = 0;     // points registered (range-filtered, downsampled)
  int map_points = 0;      // sliding-map size after maintenance
  int iterations = 0;      // ICP iterations
  double residual_m = 0.0; // RMS point-to-plane residual of the inliers [m]
  int inliers = 0;         // ICP inliers
  double overlap = 0.0;    // inliers / points_used
  double sigma_pos_m = 0.0;  // sqrt(trace) of the calibrated translation covariance [m]
  double ms = 0.0;         // wall time of the scan, reading included [ms]
  double ms_read = 0.0;    // ... of which reading, compensating, filtering, downsampling [ms]
  double ms_icp = 0.0;     // ... registration [ms]
  double ms_map = 0.0;     // ... sliding-map move and maintenance [ms]
  bool converged = true;   // the ICP's estimate is the scan's (false: not converged, or off the prediction)
  std::string flag;        // "" or flags joined by '+'
  std::string point_time = "recorded";  // how its per-point time came: recorded | azimuth | none (io::read_scan)
  double azimuth_coverage = 1.0;        // azimuth time: share of 1° azimuth bins with points
  double gate_d2 = -1.0;    // squared Mahalanobis distance of the ICP from deskew's prediction (-1: not tested)
  double gate_d2_nominal = -1.0;  // ... under the prediction's nominal σ (unscaled)
  double gate_scale = 1.0;  // the prediction-consistency scale the gate applied (PredictionScale)
  Vector6d cv_gain = Vector6d::Ones();  // constant velocity: TwistSmoother's gain per axis [ω, v] after this scan (1: unsmoothed)
};

struct Edge {
  size_t from = 0, to = 0;
  Eigen::Isometry3d T_from_to = Eigen::Isometry3d::Identity();
  Matrix6d covariance = Matrix6d::Identity();  // right perturbation of T_from_to, [ω, v]
};

struct OdometryResult {
  io::Trajectory trajectory;       // T_world_lidar per scan
  std::vector<Edge> edges;         // consecutive scans
  std::vector<Vector6d> twists;    // compensation twist per scan (zeros: none)
  std::vector<ScanStats> scans;
  std::string compensation;        // "deskew/motion.tum" | "constant_velocity" | "none"
};

// The prediction gate's verdict on one registration. A prediction may judge
// the ICP only where the ICP's own recent history (the constant-velocity
// extrapolation of the accepted increments) does not side with the ICP
// against it: of the three, the one the other two contradict loses.
enum class GateVerdict { agree, icp_off, prediction_off };
// d2_*: squared Mahalanobis distances under the same covariance, of the ICP
// estimate from deskew's prediction and from the history's, and of the two
// predictions from each other.
GateVerdict judge_prediction(double d2_icp_prediction, double d2_icp_history, double d2_prediction_history,
                             double threshold);

// The prediction's consistency with the ICP: the 90 % quantile of the last
// `window` squared distances d² of converged registrations from the
// prediction (under its nominal σ + the ICP's covariance) against that of
// χ² with 6 dof, 10.645. A consistent prediction gives scale 1; one whose
// σ is s times too small in variance gives about s. A quantile, not the
// mean: the few scans the gate is for (an ICP sliding in a tunnel) must not
// widen it; the 90 %, not the median: a prediction off in every turn (a
// gyro scale error) is off on a tenth of the scans, not half. Fewer than 10
// distances: 1.
class PredictionScale {
 public:
  explicit PredictionScale(int window) : window_(window) {}
  void add(double d2);
  double scale() const;
  double quantile90() const;  // of the recent values (0: fewer than 10)
 private:
  int window_;
  std::vector<double> recent_;  // ring of the last window_ distances
  size_t next_ = 0;
};

// The constant-velocity twist as a local-level model (random walk plus
// noise) per axis: each accepted increment's twist m_k = v_k + n_k, with
// v_k = v_{k-1} + w_k. The differences d_k = m_k - m_{k-1} then have
// var(d) = q + 2r and lag-1 covariance -r; the recent increments give r
// and q (TwistSmoother::gain), and the steady-state Kalman gain K = P / (P + r), with
// P = (q + sqrt(q^2 + 4qr)) / 2, weighs the newest increment against the
// estimate. A platform whose twist wanders more than its noise keeps K
// near 1 (the last increment, as before); a walker's 12-25 Hz shake,
// aliased by a 10 Hz scan rate, is noise n_k that alternates from scan to
// scan, and is averaged out. Noise is taken only where the differences'
// lag-1 autocorrelation shows it, and K >= 2 / (window + 1).
class TwistSmoother {
 public:
  explicit TwistSmoother(int window) : window_(window) {}
  // The estimate with the newest increment's twist m taken in (peek) and
  // committed (update).
  Vector6d peek(const Vector6d& m) const;
  Vector6d update(const Vector6d& m);
  const Vector6d& estimate() const { return estimate_; }
  Vector6d gain() const;  // per axis, 1 until 10 differences are known
 private:
  int window_;
  Vector6d estimate_ = Vector6d::Zero();
  std::deque<Vector6d> measured_;  // the last window_ + 1 measured twists m_k
};

// Scan-to-map odometry over a whole session. `work` holds deskew/motion.tum
// when deskew ran in imu mode. Throws InputError on a bad scan.
// ignore_deskew: as if deskew had not run (LiDAR only, constant velocity).
OdometryResult run_odometry(const io::Session& session, const std::filesystem::path& work,
                            const OdometryConfig& config, bool ignore_deskew = false);

// NEES of relative-pose estimates against ground truth: e = Log(T_gt⁻¹ T_est)
// (right perturbation), NEES = eᵀ Σ⁻¹ e, 6 dof. Mean over the edges.
struct NeesStats {
  size_t edges = 0;
  double mean = 0.0;         // mean NEES
  double mean_per_dof = 0.0; // mean / 6: ≈ 1 when the covariance is consistent
  double median = 0.0;
};
NeesStats relative_nees(const std::vector<Edge>& edges, const io::Trajectory& truth);

// The stage: writes WORK/odometry/{trajectory.tum, edges.json, scan_motion.csv,
// scans.csv} and fills ctx.qa.
void run(const OdometryConfig& config, StageContext& ctx);

}  // namespace gs::odometry
