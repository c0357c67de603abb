// The vehicle's true motion: a uniform cubic B-spline of the base frame's
// position in the site frame, in time. Cubic B-splines are C2, so velocity
// and acceleration are continuous and the IMU derived from them is
// consistent. The base's x axis points along the velocity (yaw and pitch from
// the tangent, no roll: ramps have no cross slope), z up, on the driving surface.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <vector>

namespace gs::sim {

struct MotionState {
  Eigen::Isometry3d T_site_base = Eigen::Isometry3d::Identity();
  Eigen::Vector3d v_site = Eigen::Vector3d::Zero();      // base origin velocity [m/s]
  Eigen::Vector3d a_site = Eigen::Vector3d::Zero();      // base origin acceleration [m/s²]
  Eigen::Vector3d omega_base = Eigen::Vector3d::Zero();  // angular velocity in the base frame [rad/s]
};

// The body's roll and pitch on its suspension, on top of the path's attitude:
// vibration (three sinusoids per axis at f, 1.37 f and 2.11 f with seeded
// phases, RMS `vibration_rad` per axis) and the suspension's response to
// acceleration (pitch −k·a_forward: the nose rises when accelerating; roll
// +k·a_left: the body leans out of a turn).
struct BodyMotion {
  double vibration_rad = 0.0;    // RMS per axis [rad]
  double vibration_hz = 12.0;    // main frequency [Hz]
  double suspension_rad_per_mps2 = 0.0;
  double phase[2][3] = {{0, 0, 0}, {0, 0, 0}};  // per axis (roll, pitch) and harmonic [rad]
  bool active() const { return vibration_rad > 0 || suspension_rad_per_mps2 > 0; }
};

class Motion {
 public:
  Motion() = default;
  // Control points P_i (site frame) spaced `knot_s` apart in time, starting at
  // `t0_s`. Segment j ∈ [0, n-4] covers [t0 + j·knot, t0 + (j+1)·knot].
  Motion(std::vector<Eigen::Vector3d> control_site, double knot_s, double t0_s = 0.0);

  double t_begin() const { return t0_; }
  double t_end() const { return t0_ + knot_ * static_cast<double>(segments()); }
  int segments() const { return static_cast<int>(ctrl_.size()) - 3; }

  MotionState state(double t) const;
  Eigen::Isometry3d T_site_base(double t) const { return state(t).T_site_base; }
  // d^k p / dt^k at t, k ∈ {0, 1, 2}.
  Eigen::Vector3d derivative(double t, int k) const;
  void set_body(const BodyMotion& body) { body_ = body; }

 private:
  Eigen::Matrix3d rotation(const Eigen::Vector3d& v, double t) const;
  MotionState path_state(double t) const;
  Eigen::Matrix3d body_rotation(double t) const;
  BodyMotion body_;
  std::vector<Eigen::Vector3d> ctrl_;
  std::vector<double> rest_yaw_;  // heading to use while at rest, per segment
  double knot_ = 1.0, t0_ = 0.0;
};

// True IMU readings for an IMU at T_base_imu: angular velocity and specific
// force (gravity included: at rest it reads +g up) in the IMU frame.
struct ImuTruth {
  Eigen::Vector3d gyro_imu = Eigen::Vector3d::Zero();   // [rad/s]
  Eigen::Vector3d accel_imu = Eigen::Vector3d::Zero();  // [m/s²]
};
constexpr double kGravity = 9.80665;  // [m/s²]
ImuTruth imu_truth(const Motion& motion, double t, const Eigen::Isometry3d& T_base_imu);

// How a route is driven in time.
struct RouteTiming {
  double knot_s = 1.5;          // B-spline knot interval [s]
  double still_s = 2.0;         // at rest at the end, and at the start unless start_still_s >= 0 [s]
  double start_still_s = -1.0;  // at rest at the start [s]; -1: still_s; 0: already at cruise speed
  double accel_mps2 = 0.8;      // speed changes at most this fast [m/s²]
  double corner_speed = 0.5;    // speed through a 90° turn, relative to the segment's
  int stops = 0;                // stops on the way, in the middle of the longest level segments
  double stop_s = 6.0;          // length of each stop [s]
};

// Control points from a polyline of waypoints (site frame), walked at
// `speed_mps[i]` on segment i: one control point per knot interval at the
// distance driven in it, so straight stretches stay straight and the spline
// rounds the corners. The speed changes at most `accel_mps2`, slows to
// `corner_speed`·speed through a 90° turn (less for gentler turns), and the
// vehicle is at rest for `still_s` at the end and as `timing` says at the
// start and on the way.
std::vector<Eigen::Vector3d> control_points(const std::vector<Eigen::Vector3d>& waypoints_site,
                                            const std::vector<double>& speed_mps, const RouteTiming& timing);

}  // namespace gs::sim
