#include "stages/simulate/motion.hpp"

#include <algorithm>
#include <cmath>

namespace gs::sim {

Motion::Motion(std::vector<Eigen::Vector3d> control_site, double knot_s, double t0_s)
    : ctrl_(std::move(control_site)), knot_(knot_s), t0_(t0_s) {
  while (ctrl_.size() < 4) ctrl_.push_back(ctrl_.empty() ? Eigen::Vector3d::Zero() : ctrl_.back());
  // Heading at rest: the direction of the next move (or of the last one, at the end).
  const int n = static_cast<int>(ctrl_.size());
  std::vector<double> yaw(n, 0.0);
  std::vector<bool> known(n, false);
  for (int k = n - 2; k >= 0; --k) {
    const Eigen::Vector2d d = (ctrl_[k + 1] - ctrl_[k]).head<2>();
    if (d.norm() > 1e-9) {
      yaw[k] = std::atan2(d.y(), d.x());
      known[k] = true;
    } else if (known[k + 1]) {
      yaw[k] = yaw[k + 1];
      known[k] = true;
    }
  }
  for (int k = 1; k < n; ++k)
    if (!known[k] && known[k - 1]) {
      yaw[k] = yaw[k - 1];
      known[k] = true;
    }
  rest_yaw_ = yaw;
}

// Uniform cubic B-spline basis and its derivatives w.r.t. the local parameter s ∈ [0, 1].
static void basis(double s, int k, double b[4]) {
  const double s2 = s * s, s3 = s2 * s, u = 1.0 - s;
  switch (k) {
    case 0:
      b[0] = u * u * u / 6.0;
      b[1] = (3 * s3 - 6 * s2 + 4) / 6.0;
      b[2] = (-3 * s3 + 3 * s2 + 3 * s + 1) / 6.0;
      b[3] = s3 / 6.0;
      break;
    case 1:
      b[0] = -0.5 * u * u;
      b[1] = 1.5 * s2 - 2 * s;
      b[2] = -1.5 * s2 + s + 0.5;
      b[3] = 0.5 * s2;
      break;
    default:
      b[0] = u;
      b[1] = 3 * s - 2;
      b[2] = -3 * s + 1;
      b[3] = s;
      break;
  }
}

Eigen::Vector3d Motion::derivative(double t, int k) const {
  const double u = (std::clamp(t, t_begin(), t_end()) - t0_) / knot_;
  const int j = std::clamp(static_cast<int>(std::floor(u)), 0, segments() - 1);
  double b[4];
  basis(u - j, k, b);
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  for (int i = 0; i < 4; ++i) p += b[i] * ctrl_[j + i];
  return p / std::pow(knot_, k);
}

Eigen::Matrix3d Motion::rotation(const Eigen::Vector3d& v, double t) const {
  const double h = v.head<2>().norm();
  double yaw, pitch = 0.0;
  if (h > 1e-9) {
    yaw = std::atan2(v.y(), v.x());
    pitch = -std::atan2(v.z(), h);  // R = Rz(yaw) Ry(pitch): x axis along v, nose up is pitch < 0
  } else {
    const double u = (std::clamp(t, t_begin(), t_end()) - t0_) / knot_;
    yaw = rest_yaw_[std::clamp(static_cast<int>(std::floor(u)), 0, static_cast<int>(rest_yaw_.size()) - 1)];
  }
  return (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) * Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()))
      .toRotationMatrix();
}

MotionState Motion::state(double t) const {
  MotionState s = path_state(t);
  if (!body_.active()) return s;
  // R = R_path · R_body: ω_base = R_bodyᵀ ω_path + ω_body, the latter by a
  // central difference of R_body (smooth, so h² error only).
  const Eigen::Matrix3d R_body = body_rotation(t);
  const double h = 1e-5;
  const Eigen::AngleAxisd d(body_rotation(t - h).transpose() * body_rotation(t + h));
  const Eigen::Vector3d omega_body = d.axis() * d.angle() / (2 * h);
  s.omega_base = R_body.transpose() * s.omega_base + omega_body;
  s.T_site_base.linear() = s.T_site_base.linear() * R_body;
  return s;
}

Eigen::Matrix3d Motion::body_rotation(double t) const {
  double angle[2] = {0.0, 0.0};  // roll, pitch [rad]
  if (body_.vibration_rad > 0) {
    // Three harmonics of equal amplitude a: RMS a·√(3/2) per axis.
    const double a = body_.vibration_rad / std::sqrt(1.5);
    const double f[3] = {1.0, 1.37, 2.11};
    for (int axis = 0; axis < 2; ++axis)
      for (int k = 0; k < 3; ++k)
        angle[axis] += a * std::sin(2 * M_PI * body_.vibration_hz * f[k] * t + body_.phase[axis][k]);
  }
  if (body_.suspension_rad_per_mps2 > 0) {
    const MotionState p = path_state(t);
    const Eigen::Vector3d a_base = p.T_site_base.linear().transpose() * p.a_site;
    angle[0] += body_.suspension_rad_per_mps2 * a_base.y();
    angle[1] -= body_.suspension_rad_per_mps2 * a_base.x();
  }
  return (Eigen::AngleAxisd(angle[0], Eigen::Vector3d::UnitX()) * Eigen::AngleAxisd(angle[1], Eigen::Vector3d::UnitY()))
      .toRotationMatrix();
}

MotionState Motion::path_state(double t) const {
  MotionState s;
  s.v_site = derivative(t, 1);
  s.a_site = derivative(t, 2);
  s.T_site_base.translation() = derivative(t, 0);
  const Eigen::Matrix3d R = rotation(s.v_site, t);
  s.T_site_base.linear() = R;
  // Rates of yaw ψ = atan2(vy, vx) and pitch θ = -atan2(vz, h), h = |v_xy|;
  // ω_site = ψ̇ e_z + θ̇ Rz(ψ) e_y. Below 1 mm/s the vehicle is at rest or
  // leaving rest on a straight line, where both rates are zero.
  const Eigen::Vector3d& v = s.v_site;
  const Eigen::Vector3d& a = s.a_site;
  const double h = v.head<2>().norm();
  if (h > 1e-3) {
    const double yaw_rate = (v.x() * a.y() - v.y() * a.x()) / (h * h);
    const double h_dot = (v.x() * a.x() + v.y() * a.y()) / h;
    const double pitch_rate = -(h * a.z() - v.z() * h_dot) / (h * h + v.z() * v.z());
    const Eigen::Vector3d e_y_yawed(-v.y() / h, v.x() / h, 0.0);  // Rz(ψ) e_y
    const Eigen::Vector3d omega_site = yaw_rate * Eigen::Vector3d::UnitZ() + pitch_rate * e_y_yawed;
    s.omega_base = R.transpose() * omega_site;
  }
  return s;
}

ImuTruth imu_truth(const Motion& motion, double t, const Eigen::Isometry3d& T_base_imu) {
  const MotionState s = motion.state(t);
  const Eigen::Matrix3d R = s.T_site_base.linear();
  // Angular acceleration by a central difference of ω (ω is C0 with kinks at
  // the knots; h is small enough that only samples within 1e-4 s of a knot see them).
  const double h = 1e-4;
  const double ta = std::max(motion.t_begin(), t - h), tb = std::min(motion.t_end(), t + h);
  const Eigen::Vector3d omega_dot =
      tb > ta ? Eigen::Vector3d((motion.state(tb).omega_base - motion.state(ta).omega_base) / (tb - ta))
              : Eigen::Vector3d::Zero();
  const Eigen::Vector3d& w = s.omega_base;
  const Eigen::Vector3d r = T_base_imu.translation();
  // Specific force f = R⁻¹(a − g), g = (0, 0, −g0), plus the lever arm's
  // tangential and centripetal terms: p_imu = p + R r ⇒ p̈_imu = a + R(ω̇×r + ω×(ω×r)).
  const Eigen::Vector3d f_base =
      R.transpose() * (s.a_site + kGravity * Eigen::Vector3d::UnitZ()) + omega_dot.cross(r) + w.cross(w.cross(r));
  ImuTruth out;
  out.gyro_imu = T_base_imu.linear().transpose() * w;
  out.accel_imu = T_base_imu.linear().transpose() * f_base;
  return out;
}

std::vector<Eigen::Vector3d> control_points(const std::vector<Eigen::Vector3d>& wp,
                                            const std::vector<double>& speed_mps, const RouteTiming& timing) {
  std::vector<Eigen::Vector3d> out;
  if (wp.empty()) return out;
  const double knot_s = timing.knot_s, accel = timing.accel_mps2, corner_speed = timing.corner_speed;
  // Cumulative arc length at each waypoint, and the corner speeds.
  std::vector<double> s_wp(wp.size(), 0.0);
  for (size_t i = 1; i < wp.size(); ++i) s_wp[i] = s_wp[i - 1] + (wp[i] - wp[i - 1]).norm();
  const double length = s_wp.back();
  auto segment_of = [&](double s) {
    size_t i = 0;
    while (i + 2 < wp.size() && s >= s_wp[i + 1]) ++i;
    return i;
  };
  auto point_at = [&](double s) -> Eigen::Vector3d {
    const size_t i = segment_of(s);
    const double l = s_wp[i + 1] - s_wp[i];
    const double f = l > 0 ? std::clamp((s - s_wp[i]) / l, 0.0, 1.0) : 0.0;
    return wp[i] + f * (wp[i + 1] - wp[i]);
  };
  std::vector<std::pair<double, double>> corners;      // (s, speed limit)
  for (size_t i = 1; i + 1 < wp.size(); ++i) {
    const Eigen::Vector2d a = (wp[i] - wp[i - 1]).head<2>(), b = (wp[i + 1] - wp[i]).head<2>();
    if (a.norm() < 1e-9 || b.norm() < 1e-9) continue;
    const double turn = std::acos(std::clamp(a.normalized().dot(b.normalized()), -1.0, 1.0));
    const double v_seg = std::min(speed_mps[i - 1], speed_mps[i]);
    corners.emplace_back(s_wp[i], v_seg * (1.0 - (1.0 - corner_speed) * std::min(1.0, turn / (M_PI / 2))));
  }
  // Stops in the middle of the longest level segments, in the order driven.
  std::vector<double> stops;
  {
    std::vector<std::pair<double, size_t>> level;  // (length, segment)
    for (size_t i = 0; i + 1 < wp.size(); ++i)
      if (std::abs(wp[i + 1].z() - wp[i].z()) < 1e-6) level.emplace_back(s_wp[i + 1] - s_wp[i], i);
    std::sort(level.rbegin(), level.rend());
    for (int k = 0; k < timing.stops && k < static_cast<int>(level.size()); ++k)
      stops.push_back(0.5 * (s_wp[level[k].second] + s_wp[level[k].second + 1]));
    std::sort(stops.begin(), stops.end());
    for (double s_stop : stops) corners.emplace_back(s_stop, 0.0);
  }
  const int stop_knots = static_cast<int>(std::ceil(timing.stop_s / knot_s));

  double s = 0.0, v = 0.0;
  auto target_speed = [&](double at) {
    double target = speed_mps[std::min(segment_of(at), speed_mps.size() - 1)];
    target = std::min(target, std::sqrt(2.0 * accel * std::max(0.0, length - at)));
    for (const auto& [s_c, v_c] : corners)
      if (s_c > at) target = std::min(target, std::sqrt(v_c * v_c + 2.0 * accel * (s_c - at)));
    return target;
  };
  if (timing.start_still_s == 0.0) {
    // Already moving: a control point one knot behind the start on the first
    // segment's line gives the spline the cruise speed at its first instant.
    v = target_speed(0.0);
    const Eigen::Vector3d dir = (wp.size() > 1 ? (wp[1] - wp[0]).normalized() : Eigen::Vector3d::UnitX().eval());
    out.push_back(wp.front() - v * knot_s * dir);
    out.push_back(wp.front());
  } else {
    const double still_start = timing.start_still_s > 0 ? timing.start_still_s : timing.still_s;
    const int still = 3 + static_cast<int>(std::ceil(still_start / knot_s));
    for (int i = 0; i < still; ++i) out.push_back(wp.front());
  }
  // Walk the polyline in time steps of one knot; the speed follows the
  // segment's speed, limited by the acceleration, by braking distance to the
  // next corners, stops and the end.
  size_t next_stop = 0;
  while (length - s > 1e-6) {
    v = std::clamp(target_speed(s), v - accel * knot_s, v + accel * knot_s);
    v = std::max(v, 0.25);  // always progress
    if (next_stop < stops.size() && s + v * knot_s >= stops[next_stop]) {
      // Reach the stop and stand there: repeated control points hold the spline at rest.
      s = stops[next_stop++];
      for (int i = 0; i < 3 + stop_knots; ++i) out.push_back(point_at(s));
      v = 0.0;
      continue;
    }
    s = std::min(length, s + v * knot_s);
    out.push_back(point_at(s));
  }
  const int still_end = 3 + static_cast<int>(std::ceil(timing.still_s / knot_s));
  for (int i = 0; i < still_end; ++i) out.push_back(wp.back());
  return out;
}

}  // namespace gs::sim
