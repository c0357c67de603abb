// Motion compensation of a scan on read (DESIGN.md: scans are compensated by
// one function in pipeline/, with the motion that deskew — or the odometry,
// at constant velocity — recorded; a session's scans are never copied).
//
// A sweep's motion is T_stamp_t(t): the pose of the sensor at time t
// (relative to the scan's stamp) in the sensor frame at the stamp, so a point
// p measured at t is p_stamp = T_stamp_t(t) · p.
#pragma once

#include <Eigen/Geometry>
#include <vector>

#include "pipeline/cloud.hpp"
#include "pipeline/geometry.hpp"

namespace gs {

class SweepMotion {
 public:
  // No motion: compensation is the identity.
  SweepMotion() = default;

  // Constant velocity: T_stamp_t(t) = Exp(t · ξ), ξ = [ω, v] the body twist
  // [rad/s, m/s] (for consecutive scans at stamps s_k, s_{k+1} with relative
  // pose T_k_k+1: ξ = Log(T_k_k+1) / (s_{k+1} - s_k)).
  static SweepMotion constant_velocity(const Vector6d& twist_per_s);

  // High-rate poses T_world_body at absolute times (strictly increasing), for
  // a scan stamped `stamp_s`: T_stamp_t(t) = T_world(stamp)⁻¹ · T_world(stamp + t),
  // both interpolated with gs::interpolate (geodesic), clamped at the table's
  // ends.
  static SweepMotion from_poses(const std::vector<double>& times_s,
                                const std::vector<Eigen::Isometry3d>& T_world_body, double stamp_s);

  bool is_identity() const { return kind_ == Kind::none; }
  // T_stamp_t at time t relative to the stamp [s].
  Eigen::Isometry3d pose_at(double t_s) const;

 private:
  enum class Kind { none, twist, table };
  Kind kind_ = Kind::none;
  Vector6d twist_ = Vector6d::Zero();
  std::vector<double> t_rel_;                 // table: times relative to the stamp [s]
  std::vector<Eigen::Isometry3d> T_stamp_;    // table: T_stamp_t at t_rel_
};

// THE compensation: the scan's points in the sensor frame at the scan's
// stamp. Other columns are kept; time_s is cleared (the points now all belong
// to the stamp, so compensating twice is a no-op). A scan without per-point
// time, or an identity motion, passes through unchanged.
//
// Vectorised: the motion is sampled at `bins` + 1 times over the scan's time
// span, and within a bin p_stamp = R_j (p + s (ω_j × p + v_j)) + t_j, with
// ξ_j = Log(T_j⁻¹ T_j+1) and s the fraction of the bin — the first order of
// T_j Exp(s ξ_j) p, exact to O(|ω_j|²) (|ω_j| ≈ 5e-5 rad at 1 rad/s, 0.1 s
// sweep and 2048 bins: a 1e-7 m error at 50 m).
PointCloud compensate(const PointCloud& scan, const SweepMotion& motion, int bins = 2048);

}  // namespace gs
