// The deskew EKF's tilt (roll and pitch against gravity) against the ground
// truth, with the filter's own 1σ: is the covariance it hands to associate
// and optimize honest (issue 16)?
//
// Frames: the truth is T_world_lidar, the motion T_odom_lidar; world and odom
// are both gravity-aligned (z up) and differ by a yaw and a translation, so
// the LiDAR's up, u = R_·_lidarᵀ e_z, is comparable between the two without
// any alignment (the LiDAR/IMU mount is already inside motion.tum).
#pragma once

#include <string>
#include <utility>
#include <vector>

#include "io/trajectory.hpp"

namespace gs::evaluate {

struct TiltEvaluation {
  bool available = false;
  std::string reason;              // why not, when not available
  size_t frames = 0;               // truth poses inside the motion's time span
  double rms_deg = 0.0;            // RMS of the angle between the true and estimated up
  double roll_rms_deg = 0.0;       // RMS of its component about the LiDAR's x (across the true up)
  double pitch_rms_deg = 0.0;      // ... about the LiDAR's y
  double max_deg = 0.0;
  double sigma_median_deg = 0.0;   // median of the filter's 1σ per axis
  // Share of the roll and pitch errors (each counted) within 2σ of the
  // filter's: 0.954 when the error is Gaussian with the σ claimed.
  double within_2sigma_share = 0.0;
  // Mean of (e_roll² + e_pitch²)/σ²: 2 (its dof) when the σ is right, above
  // when it is too small.
  double nees_mean = 0.0;
  int nees_dof = 2;
};

// `truth` T_world_lidar, `motion` T_odom_lidar (deskew/motion.tum), `sigma`
// (stamp, 1σ [deg]) at the motion's stamps (deskew/tilt_sigma.txt). The
// motion is slerped to each truth stamp; truth stamps outside it are left out.
TiltEvaluation evaluate_tilt(const io::Trajectory& truth, const io::Trajectory& motion,
                             const std::vector<std::pair<double, double>>& sigma);

}  // namespace gs::evaluate
