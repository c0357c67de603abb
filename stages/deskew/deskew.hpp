// groundslam-deskew: the high-rate motion that compensates each scan (paper
// §IV-A). The stage writes the motion, never copies of the scans: the later
// stages compensate scan i on read (pipeline/motion.hpp) with
//   p_stamp = T(stamp_i)⁻¹ · T(stamp_i + t_k) · p_k,
// T = T_odom_lidar interpolated from WORK/deskew/motion.tum.
//
//   WORK/deskew/motion.tum    T_odom_lidar at every IMU stamp (mode imu only)
//   WORK/deskew/deskew.json   which mode ran and why, rates, counts, filter
//                             diagnostics (output_schema/deskew.schema.json)
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/cloud.hpp"
#include "pipeline/geometry.hpp"
#include "pipeline/runtime.hpp"
#include "stages/deskew/ekf.hpp"

namespace gs::deskew {

struct DeskewConfig {
  std::string mode = "auto";                 // auto | imu | cv | off (auto: imu with IMU or wheel data, off for deskewed scans, cv otherwise)
  double init_window_s = 1.0;                // static alignment uses the IMU samples of the first this many seconds, halved to a quarter while not still [s]
  double still_gyro_rad_s = 0.05;            // still: every gyro sample of the window within this of the mean [rad/s]
  double still_accel_m_s2 = 0.5;             // still: every accel sample of the window within this of the mean [m/s²]
  double still_speed_m_s = 0.05;             // still: every wheel speed |v| of the window below this [m/s]
  double still_margin_s = 0.2;               // ... and this long after it (the speed crosses the threshold after the acceleration began) [s]
  double gyro_noise_rad_s_sqrt_hz = 1e-3;    // gyro white noise density [rad/s/√Hz]
  double accel_noise_m_s2_sqrt_hz = 1e-2;    // accelerometer white noise density [m/s²/√Hz]
  double gyro_bias_walk_rad_s2_sqrt_hz = 1e-4;  // gyro bias random walk [rad/s²/√Hz]
  double accel_bias_walk_m_s3_sqrt_hz = 1e-3;   // accelerometer bias random walk [m/s³/√Hz]
  double init_gyro_bias_sigma_rad_s = 0.01;  // 1σ of the initial gyro bias when the start is not still [rad/s]
  double init_accel_bias_sigma_m_s2 = 0.1;   // 1σ of the initial accelerometer bias [m/s²]
  double gyro_axis_error_sigma = 0.01;       // 1σ of the gyro's scale-factor/misalignment column along the turn axis (MEMS datasheets: ±1 % scale, ±1 % cross-axis)
  double gyro_axis_error_max = 0.03;         // bound of that column's estimate, 3σ of the datasheets' ±1 %: beyond it the state absorbs what the model lacks (handheld walk: 0.21), so it is held there (0: unbounded)
  double wheel_speed_sigma_m_s = 0.05;       // 1σ of a wheel speed measurement [m/s]
  double nhc_sigma_m_s = 0.05;               // 1σ of the non-holonomic constraint (lateral, vertical base velocity ≈ 0) [m/s]
  double gate_chi2 = 16.27;                  // reject a velocity update whose NIS exceeds this (χ²₃ 99.9 %; 0: no gate)
  double max_imu_gap_s = 0.05;               // IMU intervals longer than this are counted and warned about [s]
  double output_blend_s = 10.0;              // the output motion follows the filter's pose with this time constant (0: pure chain of increments) [s]
  double output_tilt_blend_s = 0.5;          // ... and its roll/pitch with this one: five sweeps, so a sweep sees a fifth of a tilt correction (0: pure chain) [s]
  double noise_adapt_s = 20.0;               // the noise scale follows the velocity NIS with this time constant (0: no adaptation) [s]
  double noise_scale_max = 25.0;             // bound of the noise scale: a gyro 5x noisier in density than configured (issue 16's recording) [variance ratio]

  template <class V>
  void visit(V& v) {
    v.choice("mode", mode, {"auto", "imu", "cv", "off"},
             "auto | imu | cv | off (auto: imu with IMU or wheel data, off for deskewed scans, cv otherwise)");
    v("init_window_s", init_window_s, "static alignment uses the IMU samples of the first this many seconds, halved to a quarter while not still [s]");
    v("still_gyro_rad_s", still_gyro_rad_s, "still: every gyro sample of the window within this of the mean [rad/s]");
    v("still_accel_m_s2", still_accel_m_s2, "still: every accel sample of the window within this of the mean [m/s²]");
    v("still_speed_m_s", still_speed_m_s, "still: every wheel speed |v| of the window below this [m/s]");
    v("still_margin_s", still_margin_s,
      "... and this long after it: the speed crosses the threshold only after the acceleration began [s]");
    v("gyro_noise_rad_s_sqrt_hz", gyro_noise_rad_s_sqrt_hz, "gyro white noise density [rad/s/√Hz]");
    v("accel_noise_m_s2_sqrt_hz", accel_noise_m_s2_sqrt_hz, "accelerometer white noise density [m/s²/√Hz]");
    v("gyro_bias_walk_rad_s2_sqrt_hz", gyro_bias_walk_rad_s2_sqrt_hz, "gyro bias random walk [rad/s²/√Hz]");
    v("accel_bias_walk_m_s3_sqrt_hz", accel_bias_walk_m_s3_sqrt_hz, "accelerometer bias random walk [m/s³/√Hz]");
    v("init_gyro_bias_sigma_rad_s", init_gyro_bias_sigma_rad_s,
      "1σ of the initial gyro bias when the start is not still [rad/s]");
    v("init_accel_bias_sigma_m_s2", init_accel_bias_sigma_m_s2, "1σ of the initial accelerometer bias [m/s²]");
    v("gyro_axis_error_sigma", gyro_axis_error_sigma,
      "1σ of the gyro's scale-factor/misalignment column along the turn axis (MEMS datasheets: ±1 % scale, ±1 % cross-axis)");
    v("gyro_axis_error_max", gyro_axis_error_max,
      "bound of each component of that column's estimate (3 sigma of the datasheets' 1 %): beyond it the "
      "state absorbs errors the model lacks, so it is held at the bound and counted (0: unbounded)");
    v("wheel_speed_sigma_m_s", wheel_speed_sigma_m_s, "1σ of a wheel speed measurement [m/s]");
    v("nhc_sigma_m_s", nhc_sigma_m_s,
      "1σ of the non-holonomic constraint (lateral, vertical base velocity ≈ 0) [m/s]");
    v("gate_chi2", gate_chi2, "reject a velocity update whose NIS exceeds this (χ²₃ 99.9 %; 0: no gate)");
    v("max_imu_gap_s", max_imu_gap_s, "IMU intervals longer than this are counted and warned about [s]");
    v("output_blend_s", output_blend_s,
      "the output motion follows the filter's pose with this time constant (0: pure chain of increments) [s]");
    v("output_tilt_blend_s", output_tilt_blend_s,
      "... and its roll/pitch with this one: five sweeps, so a sweep sees a fifth of a tilt correction (0: pure chain) [s]");
    v("noise_adapt_s", noise_adapt_s,
      "the noise scale follows the velocity NIS with this time constant (0: no adaptation) [s]");
    v("noise_scale_max", noise_scale_max,
      "bound of the noise scale: a gyro 5x noisier in density than configured (issue 16's recording) [variance ratio]");
  }
  // ConfigError when a value is out of range.
  void validate() const;
};

// The mode that runs for a session, and why.
struct ModeChoice {
  std::string mode;    // "imu" | "cv" | "off"
  std::string reason;  // one sentence for deskew.json and the log
};
// auto → off when the scans are already motion-compensated (KITTI), imu when
// the session has IMU or wheel data, cv otherwise. An explicit mode is kept;
// InputError naming session.yaml when imu is asked for and there is neither.
ModeChoice resolve_mode(const std::string& requested, const io::Session& session);

// Where the per-point time of the scans comes from.
struct PointTimeSource {
  std::string source;  // "recorded" | "azimuth" | "none"
  std::string note;    // what it means for the compensation
};
PointTimeSource point_time_source(const io::LidarModel& lidar);

// What the filter did, for deskew.json.
struct FilterReport {
  std::string estimator;                 // "ekf" | "ekf-imu-only" | "wheel-dead-reckoning"
  bool still_at_start = false;           // the initial window was still (gyro bias initialised from it)
  bool moving_start = false;             // levelled while moving (accelerometer minus predicted acceleration)
  size_t init_samples = 0;               // IMU samples of the initial window
  double gravity_m_s2 = 0.0;             // |mean specific force| over the window
  double roll_deg = 0.0, pitch_deg = 0.0;  // initial attitude of the IMU from gravity (yaw 0)
  Eigen::Vector3d gyro_bias_init_rad_s = Eigen::Vector3d::Zero();
  InnovationStats wheel;                 // wheel speed + NHC updates (3 components)
  InnovationStats nhc_only;              // NHC-only updates (IMU without wheel)
  size_t wheel_samples_used = 0;         // wheel samples inside the IMU's time span
  size_t imu_gaps = 0;                   // IMU intervals longer than max_imu_gap_s
  double max_imu_interval_s = 0.0;
  NominalState final_state;              // at the last IMU stamp
  ErrVector final_sigma = ErrVector::Zero();  // √diag(P) at the last IMU stamp
  double max_speed_m_s = 0.0;            // largest estimated speed
  double max_output_offset_m = 0.0;      // largest distance of the output motion from the filter's pose [m]
  double max_output_offset_deg = 0.0;    // largest angle of the output motion from the filter's pose [deg]
  size_t axis_error_clamped = 0;         // velocity updates after which the gyro axis error was held at gyro_axis_error_max
  double noise_scale_max = 1.0;          // the adaptation's largest noise scale (1: the configured noise fits)
  double noise_scale_mean = 1.0;         // ... its mean over the run
  double noise_scale_final = 1.0;        // ... at the last IMU stamp
  std::vector<std::string> warnings;     // for qa.json
};

struct MotionResult {
  io::Trajectory T_odom_lidar;  // at every IMU stamp (wheel stamps without IMU)
  // With an IMU: the filter's 1σ tilt (roll/pitch against gravity) at each of
  // those stamps, sqrt(tr(P⊥ P_θθ P⊥)/2), P⊥ the projection across up [deg].
  // Empty without an IMU (the motion is then not referenced to gravity).
  std::vector<double> tilt_sigma_deg;
  FilterReport report;
};

// The motion of the LiDAR from IMU and/or wheel samples (at least one of the
// two non-empty; `imu_file` names the IMU data in errors). T_odom_lidar = T_odom_imu · T_base_imu⁻¹ · T_base_lidar.
MotionResult estimate_motion(const std::vector<io::ImuSample>& imu,
                             const std::vector<io::WheelSample>& wheel,
                             const Eigen::Isometry3d& T_base_imu,
                             const Eigen::Isometry3d& T_base_lidar, const DeskewConfig& config,
                             const std::filesystem::path& imu_file = "imu.csv");

// The stage: reads the session, writes WORK/deskew/{motion.tum, deskew.json}
// and fills ctx.qa. Returns deskew.json's content.
nlohmann::json run(const DeskewConfig& config, StageContext& ctx);

}  // namespace gs::deskew
