#include "pipeline/motion.hpp"

#include "pipeline/parallel.hpp"

#include <algorithm>
#include <cassert>
#include <stdexcept>

namespace gs {

SweepMotion SweepMotion::constant_velocity(const Vector6d& twist_per_s) {
  SweepMotion m;
  m.kind_ = Kind::twist;
  m.twist_ = twist_per_s;
  return m;
}

// Pose of a table at absolute time t (geodesic interpolation, clamped).
static Eigen::Isometry3d table_pose(const std::vector<double>& times,
                                    const std::vector<Eigen::Isometry3d>& poses, double t) {
  if (t <= times.front()) return poses.front();
  if (t >= times.back()) return poses.back();
  const size_t j = size_t(std::upper_bound(times.begin(), times.end(), t) - times.begin());
  const double s = (t - times[j - 1]) / (times[j] - times[j - 1]);
  return interpolate(poses[j - 1], poses[j], s);
}

SweepMotion SweepMotion::from_poses(const std::vector<double>& times_s,
                                    const std::vector<Eigen::Isometry3d>& T_world_body,
                                    double stamp_s) {
  if (times_s.size() != T_world_body.size() || times_s.empty())
    throw std::invalid_argument("SweepMotion::from_poses: need as many poses as times, at least one");
  for (size_t i = 1; i < times_s.size(); ++i)
    if (!(times_s[i] > times_s[i - 1]))
      throw std::invalid_argument("SweepMotion::from_poses: times must increase strictly");
  SweepMotion m;
  m.kind_ = Kind::table;
  const Eigen::Isometry3d T_world_stamp_inv = table_pose(times_s, T_world_body, stamp_s).inverse();
  m.t_rel_.reserve(times_s.size());
  m.T_stamp_.reserve(times_s.size());
  for (size_t i = 0; i < times_s.size(); ++i) {
    m.t_rel_.push_back(times_s[i] - stamp_s);
    m.T_stamp_.push_back(T_world_stamp_inv * T_world_body[i]);
  }
  return m;
}

Eigen::Isometry3d SweepMotion::pose_at(double t_s) const {
  switch (kind_) {
    case Kind::none: return Eigen::Isometry3d::Identity();
    case Kind::twist: return se3_exp(t_s * twist_);
    case Kind::table: return table_pose(t_rel_, T_stamp_, t_s);
  }
  return Eigen::Isometry3d::Identity();
}

PointCloud compensate(const PointCloud& scan, const SweepMotion& motion, int bins) {
  assert(bins >= 1);
  if (!scan.has_time() || motion.is_identity()) return scan;
  assert(scan.time_s.size() == scan.size());
  PointCloud out = scan;
  out.time_s.clear();
  const auto [lo, hi] = std::minmax_element(scan.time_s.begin(), scan.time_s.end());
  const double t0 = *lo, span = double(*hi) - double(*lo);
  if (span <= 0.0) {  // one instant: one rigid transform
    const Eigen::Isometry3f T = motion.pose_at(t0).cast<float>();
    for (auto& p : out.xyz) p = T * p;
    return out;
  }
  // The motion at the bin edges, and each bin's twist.
  const double dt = span / bins;
  std::vector<Eigen::Matrix3f> R(bins);
  std::vector<Eigen::Vector3f> t(bins), w(bins), v(bins);
  Eigen::Isometry3d T_prev = motion.pose_at(t0);
  for (int j = 0; j < bins; ++j) {
    const Eigen::Isometry3d T_next = motion.pose_at(t0 + (j + 1) * dt);
    const Vector6d xi = se3_log(T_prev.inverse() * T_next);
    R[j] = T_prev.linear().cast<float>();
    t[j] = T_prev.translation().cast<float>();
    w[j] = xi.head<3>().cast<float>();
    v[j] = xi.tail<3>().cast<float>();
    T_prev = T_next;
  }
  const float inv_dt = float(1.0 / dt);
  const long n = long(scan.size());
  parallel::for_range(size_t(n), 4096, [&](size_t begin, size_t end) {
    for (long i = long(begin); i < long(end); ++i) {
      const float u = float(scan.time_s[i] - t0) * inv_dt;
      const int j = std::min(bins - 1, std::max(0, int(u)));
      const float s = u - float(j);
      const Eigen::Vector3f& p = scan.xyz[i];
      // first order of T_j Exp(s ξ_j) p
      out.xyz[i] = R[j] * (p + s * (w[j].cross(p) + v[j])) + t[j];
    }
  });
  return out;
}

}  // namespace gs
