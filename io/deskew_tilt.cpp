#include "io/deskew_tilt.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

#include "pipeline/errors.hpp"
#include "pipeline/geometry.hpp"
#include "pipeline/log.hpp"

namespace gs::io {
namespace fs = std::filesystem;

namespace {
// The motion's orientation at time t (slerp between its samples); false
// outside its time span.
bool orientation_at(const Trajectory& motion, double t, Eigen::Matrix3d* R) {
  if (motion.empty() || t < motion.front().stamp || t > motion.back().stamp) return false;
  const auto it = std::lower_bound(motion.begin(), motion.end(), t,
                                   [](const StampedPose& p, double x) { return p.stamp < x; });
  if (it == motion.begin()) return *R = it->T.linear(), true;
  const StampedPose& a = *(it - 1);
  const double span = it->stamp - a.stamp;
  *R = interpolate(a.T, it->T, span > 0 ? (t - a.stamp) / span : 0.0).linear();
  return true;
}
}  // namespace

std::vector<std::pair<double, double>> read_tilt_sigma(const fs::path& file) {
  std::ifstream in(file);
  if (!in) throw InputError(file, "cannot read");
  std::vector<std::pair<double, double>> out;
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    if (line.empty() || line[0] == '#') continue;
    std::istringstream ss(line);
    double t, s;
    if (!(ss >> t >> s) || !std::isfinite(t) || !(s >= 0 && std::isfinite(s)) || (!out.empty() && t < out.back().first))
      throw InputError(file, strf("line %d: expected 'stamp sigma_deg' with increasing stamps and sigma >= 0", n));
    out.emplace_back(t, s);
  }
  return out;
}

std::vector<pose_graph::TiltObservation> tilt_priors(const Keyframes& keyframes, const Trajectory& motion,
                                                     const std::vector<std::pair<double, double>>& ekf_sigma,
                                                     double sigma_deg) {
  std::vector<pose_graph::TiltObservation> out;
  Eigen::Matrix3d R_odom_lidar0;
  if (keyframes.keyframes.empty()) return out;
  const Keyframe& first = keyframes.keyframes.front();
  if (!orientation_at(motion, first.stamp, &R_odom_lidar0)) return out;
  const Eigen::Vector3d up_world =
      (first.T_world_kf.linear() * R_odom_lidar0.transpose() * Eigen::Vector3d::UnitZ()).normalized();
  for (const Keyframe& k : keyframes.keyframes) {
    Eigen::Matrix3d R;
    if (!orientation_at(motion, k.stamp, &R)) continue;
    pose_graph::TiltObservation o;
    o.keyframe = k.id;
    o.up_kf = (R.transpose() * Eigen::Vector3d::UnitZ()).normalized();
    o.up_world = up_world;
    const auto it = std::lower_bound(ekf_sigma.begin(), ekf_sigma.end(), std::make_pair(k.stamp, -1.0));
    const double ekf = it == ekf_sigma.end() ? (ekf_sigma.empty() ? 0.0 : ekf_sigma.back().second) : it->second;
    o.sigma_rad = std::hypot(ekf, sigma_deg) * M_PI / 180.0;
    out.push_back(o);
  }
  return out;
}

DeskewTiltFiles deskew_tilt_files(const fs::path& work) {
  return {work / "deskew" / "motion.tum", work / "deskew" / "tilt_sigma.txt"};
}

std::vector<pose_graph::TiltObservation> read_tilt_priors(const DeskewTiltFiles& files, const Keyframes& keyframes,
                                                          double sigma_deg) {
  return tilt_priors(keyframes, read_tum(files.motion), read_tilt_sigma(files.sigma), sigma_deg);
}

}  // namespace gs::io
