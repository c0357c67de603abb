// Trajectory error metrics: pose matching, the absolute trajectory error in
// the paper's columns (Tables III–VI) and KITTI's relative segment error.
// Data in, data out: poses are T_world_frame, reference (ground truth) and
// estimate in their own world frames.
#pragma once

#include <Eigen/Geometry>
#include <string>
#include <vector>

#include "stages/evaluate/align.hpp"

namespace gs::evaluate {

using Poses = std::vector<Eigen::Isometry3d>;

// Which reference pose each estimated pose is compared with.
struct Matches {
  std::vector<size_t> ref_index, est_index;  // pairs, in increasing stamp order
  double max_dt_s = 0.0;                     // largest |stamp_ref − stamp_est| among the pairs
  size_t size() const { return ref_index.size(); }
};

// Each estimate stamp takes the nearest reference stamp when within
// `tolerance_s`; a reference pose is used once (by the closest estimate).
// Both stamp lists must increase.
Matches match_by_stamp(const std::vector<double>& ref_stamps, const std::vector<double>& est_stamps,
                       double tolerance_s);
// Line by line (KITTI files): pose i with pose i.
Matches match_by_index(size_t count);

// Summary of a list of errors; std is the population deviation (as evo's).
struct Stats {
  double rmse = 0, mean = 0, median = 0, std = 0, min = 0, max = 0;
};
Stats statistics(std::vector<double> values);

// Roll, pitch, yaw [rad] of R = Rz(yaw) · Ry(pitch) · Rx(roll): rotations
// about the fixed x, y, z axes in that order ("xyz" Euler angles).
Eigen::Vector3d euler_xyz(const Eigen::Matrix3d& R);

// Absolute trajectory error after aligning the estimate onto the reference
// with align_se3 over all pairs.
struct Ate {
  Alignment alignment;
  size_t frames = 0;
  // The paper's columns: RMSE of each component of the aligned position
  // error p_ref − T_ref_est · p_est (reference world axes) and of its norm [m];
  // RMSE of each Euler angle of R_ref⁻¹ · R_ref_est · R_est and of its angle [deg].
  Eigen::Vector3d trans_xyz_m = Eigen::Vector3d::Zero();
  double trans_m = 0;
  Eigen::Vector3d rpy_deg = Eigen::Vector3d::Zero();
  double rot_deg = 0;
  Stats trans_error_m;    // of the position error's norm
  Stats rot_error_deg;    // of the rotation error's angle
};
// ref[i] is compared with est[i]; requires equal sizes >= 1.
Ate compute_ate(const Poses& T_world_ref, const Poses& T_world_est);

// KITTI's relative error (devkit evaluate_odometry.cpp): from every
// `step`-th frame, for each length L, the first frame at least L further
// along the reference path closes a segment; the error of the estimated
// relative motion over it, divided by L.
struct RpeLength {
  double length_m = 0;
  size_t segments = 0;
  double trans_pct = 0;      // mean translation error / L [%]
  double rot_deg_per_m = 0;  // mean rotation error / L [deg/m]
};
struct Rpe {
  bool available = false;               // at least one segment fits the path
  std::string reason;                   // why not (or which lengths did not fit)
  double path_length_m = 0;             // along the reference
  size_t segments = 0;                  // over all lengths
  double trans_pct = 0;                 // mean over all segments [%]
  double rot_deg_per_m = 0;             // mean over all segments [deg/m]
  std::vector<RpeLength> by_length;     // lengths with at least one segment
  std::vector<double> skipped_lengths_m;  // lengths longer than the path allows
};
Rpe compute_rpe(const Poses& T_world_ref, const Poses& T_world_est,
                const std::vector<double>& lengths_m, int step);

}  // namespace gs::evaluate
