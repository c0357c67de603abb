// Internals of the pose graph's .cpp files, not part of its interface
// (pose_graph.hpp): the layout of a pose's parameter block and the degree
// constant. Ceres-free, so that the graph's JSON (pose_graph_io.cpp) compiles
// without Ceres; the factors (pose_graph_factors.hpp) build on it.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>

#include "pipeline/geometry.hpp"

namespace gs::pose_graph::internal {

inline constexpr double kRadToDeg = 180.0 / 3.14159265358979323846;

// ---------------------------------------------------------------------------
// Parameter blocks. A pose is 7 doubles [tx, ty, tz, qx, qy, qz, qw] (Eigen's
// quaternion memory order after the translation), a landmark 3 doubles Π^a.

using PoseBlock = std::array<double, 7>;

inline PoseBlock to_block(const Eigen::Isometry3d& T) {
  const Eigen::Quaterniond q(T.linear());
  const Eigen::Vector3d t = T.translation();
  return {t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w()};
}

inline Eigen::Isometry3d from_block(const double* x) {
  const Eigen::Quaterniond q(x[6], x[3], x[4], x[5]);
  return make_pose({x[0], x[1], x[2]}, q.normalized());
}

}  // namespace gs::pose_graph::internal
