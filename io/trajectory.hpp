// Trajectories: TUM (`t tx ty tz qx qy qz qw` a line) and KITTI (3×4
// row-major pose a line) read and write.
#pragma once

#include <Eigen/Geometry>
#include <filesystem>
#include <vector>

namespace gs::io {

struct StampedPose {
  double stamp = 0.0;                                   // [s]
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();  // T_world_frame
};
using Trajectory = std::vector<StampedPose>;

// Blank lines and lines starting with '#' are skipped; anything else that is
// not 8 finite numbers, or a stamp that does not increase, is an InputError
// naming the file and line.
Trajectory read_tum(const std::filesystem::path& path);
void write_tum(const std::filesystem::path& path, const Trajectory& trajectory);  // atomic

// KITTI poses: 12 numbers a line. InputError on a malformed line.
std::vector<Eigen::Isometry3d> read_kitti_poses(const std::filesystem::path& path);
void write_kitti_poses(const std::filesystem::path& path,
                       const std::vector<Eigen::Isometry3d>& poses);  // atomic

}  // namespace gs::io
