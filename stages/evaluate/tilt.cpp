#include "stages/evaluate/tilt.hpp"

#include <algorithm>
#include <cmath>

#include "pipeline/geometry.hpp"

namespace gs::evaluate {

namespace {
constexpr double kDeg = 180.0 / M_PI;

// The motion's rotation at t (geodesic between the samples around it); false outside it.
bool rotation_at(const io::Trajectory& motion, double t, Eigen::Matrix3d* R) {
  if (motion.empty() || t < motion.front().stamp || t > motion.back().stamp) return false;
  const auto it = std::lower_bound(motion.begin(), motion.end(), t,
                                   [](const io::StampedPose& p, double x) { return p.stamp < x; });
  if (it == motion.begin()) return *R = it->T.linear(), true;
  const io::StampedPose& a = *(it - 1);
  const double span = it->stamp - a.stamp;
  *R = interpolate(a.T, it->T, span > 0 ? (t - a.stamp) / span : 0.0).linear();
  return true;
}

// The filter's σ at t: the sample at or after t (the files share the motion's stamps).
double sigma_at(const std::vector<std::pair<double, double>>& sigma, double t) {
  const auto it = std::lower_bound(sigma.begin(), sigma.end(), std::make_pair(t, -1.0));
  return it == sigma.end() ? sigma.back().second : it->second;
}
}  // namespace

TiltEvaluation evaluate_tilt(const io::Trajectory& truth, const io::Trajectory& motion,
                             const std::vector<std::pair<double, double>>& sigma) {
  TiltEvaluation ev;
  if (sigma.empty()) return ev.reason = "tilt_sigma.txt holds no sample", ev;
  double sum_sq = 0, roll_sq = 0, pitch_sq = 0, nees_sum = 0;
  size_t within = 0;
  std::vector<double> sigmas;
  for (const io::StampedPose& p : truth) {
    Eigen::Matrix3d R_odom_lidar;
    if (!rotation_at(motion, p.stamp, &R_odom_lidar)) continue;
    const double s = sigma_at(sigma, p.stamp);
    if (!(s > 0)) continue;
    // Up in the LiDAR frame, true and estimated; the error is the rotation
    // taking the estimate onto the truth, in the plane across the true up
    // (axes: the LiDAR's x and y made perpendicular to it).
    const Eigen::Vector3d u_true = p.T.linear().transpose() * Eigen::Vector3d::UnitZ();
    const Eigen::Vector3d u_est = R_odom_lidar.transpose() * Eigen::Vector3d::UnitZ();
    const Eigen::Vector3d axis = u_est.cross(u_true);
    const double angle = std::atan2(axis.norm(), u_est.dot(u_true));
    const Eigen::Vector3d e = axis.norm() > 0 ? Eigen::Vector3d(axis.normalized() * angle) : Eigen::Vector3d::Zero();
    const Eigen::Vector3d a_roll = (Eigen::Vector3d::UnitX() - u_true.x() * u_true).normalized();
    const Eigen::Vector3d a_pitch = u_true.cross(a_roll);
    const double roll_deg = e.dot(a_roll) * kDeg, pitch_deg = e.dot(a_pitch) * kDeg;
    sum_sq += angle * angle * kDeg * kDeg;
    roll_sq += roll_deg * roll_deg;
    pitch_sq += pitch_deg * pitch_deg;
    ev.max_deg = std::max(ev.max_deg, angle * kDeg);
    within += (std::abs(roll_deg) <= 2 * s) + (std::abs(pitch_deg) <= 2 * s);
    nees_sum += (roll_deg * roll_deg + pitch_deg * pitch_deg) / (s * s);
    sigmas.push_back(s);
    ++ev.frames;
  }
  if (ev.frames == 0) return ev.reason = "no ground-truth stamp inside the motion's time span", ev;
  const double n = double(ev.frames);
  ev.available = true;
  ev.rms_deg = std::sqrt(sum_sq / n);
  ev.roll_rms_deg = std::sqrt(roll_sq / n);
  ev.pitch_rms_deg = std::sqrt(pitch_sq / n);
  ev.within_2sigma_share = double(within) / (2 * n);
  ev.nees_mean = nees_sum / n;
  std::nth_element(sigmas.begin(), sigmas.begin() + long(sigmas.size() / 2), sigmas.end());
  ev.sigma_median_deg = sigmas[sigmas.size() / 2];
  return ev;
}

}  // namespace gs::evaluate
