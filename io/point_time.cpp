#include "io/point_time.hpp"

#include <cmath>

namespace gs::io {

const char* to_string(PointTime t) {
  switch (t) {
    case PointTime::recorded: return "recorded";
    case PointTime::azimuth: return "azimuth";
    default: return "none";
  }
}

PointTime point_time_of(const LidarModel& lidar) {
  if (lidar.point_time) return PointTime::recorded;
  if (!lidar.deskewed && lidar.type == "spinning" && lidar.rate_hz > 0) return PointTime::azimuth;
  return PointTime::none;
}

std::vector<float> azimuth_times(const PointCloud& scan, const LidarModel& lidar) {
  const double period_s = 1.0 / lidar.rate_hz;
  const double sign = lidar.spin == "cw" ? -1.0 : 1.0;
  const double start = lidar.start_azimuth_deg * M_PI / 180.0;
  std::vector<float> t(scan.size());
  for (size_t i = 0; i < scan.size(); ++i) {
    const auto& p = scan.xyz[i];
    double turned = std::fmod(sign * (std::atan2(double(p.y()), double(p.x())) - start), 2.0 * M_PI);
    if (turned < 0.0) turned += 2.0 * M_PI;
    t[i] = float(turned / (2.0 * M_PI) * period_s);
  }
  return t;
}

double azimuth_coverage(const PointCloud& scan) {
  std::vector<bool> hit(360, false);
  for (const auto& p : scan.xyz) {
    const double deg = std::atan2(double(p.y()), double(p.x())) * 180.0 / M_PI + 180.0;
    hit[static_cast<size_t>(std::min(359.0, std::max(0.0, std::floor(deg))))] = true;
  }
  size_t n = 0;
  for (bool h : hit) n += h;
  return double(n) / 360.0;
}

}  // namespace gs::io
