// The deskew EKF's tilt read back for later stages (optimize, associate):
// WORK/deskew/motion.tum (T_odom_lidar at the IMU rate, odom gravity-aligned)
// and WORK/deskew/tilt_sigma.txt (the filter's 1σ tilt at the same stamps),
// turned into tilt priors of the pose graph (pipeline/pose_graph.hpp).
#pragma once

#include <filesystem>
#include <utility>
#include <vector>

#include "io/keyframes.hpp"
#include "io/trajectory.hpp"
#include "pipeline/pose_graph.hpp"

namespace gs::io {

// Tilt priors for the key-frames from the deskew motion (T_odom_lidar at
// high rate, odom gravity-aligned): up_kf = R_odom_lidar(t_k)ᵀ e_z, and the
// world's up through the first key-frame's pose (scan 0, which defines the
// world): up_world = R_world_kf0 R_odom_lidar(t_0)ᵀ e_z. Key-frames outside
// the motion's time span get none.
// σ_k = sqrt(σ_ekf(t_k)² + sigma_deg²), σ_ekf from `ekf_sigma` (stamp, σ [deg],
// the stamps of `motion`).
std::vector<pose_graph::TiltObservation> tilt_priors(const Keyframes& keyframes, const Trajectory& motion,
                                                     const std::vector<std::pair<double, double>>& ekf_sigma,
                                                     double sigma_deg);
// deskew/tilt_sigma.txt: "stamp sigma_deg" lines; InputError naming the file.
std::vector<std::pair<double, double>> read_tilt_sigma(const std::filesystem::path& file);

// WORK/deskew's motion and tilt files; present() when deskew wrote both (mode imu with an IMU).
struct DeskewTiltFiles {
  std::filesystem::path motion, sigma;
  bool present() const { return std::filesystem::exists(motion) && std::filesystem::exists(sigma); }
};
DeskewTiltFiles deskew_tilt_files(const std::filesystem::path& work);

// Both files read, then tilt_priors(); InputError naming the file.
std::vector<pose_graph::TiltObservation> read_tilt_priors(const DeskewTiltFiles& files, const Keyframes& keyframes,
                                                          double sigma_deg);

}  // namespace gs::io
