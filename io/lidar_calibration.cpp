#include "io/lidar_calibration.hpp"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "io/json_artifact.hpp"
#include "pipeline/errors.hpp"

namespace gs::io {
namespace fs = std::filesystem;
using nlohmann::json;

double LidarCalibration::range_bias_m(double incidence_rad) const {
  const double x = std::clamp(incidence_rad / (M_PI / 2), 0.0, 1.0);
  return bias_c1_m * x + bias_c2_m * x * x;
}

int LidarCalibration::beam(const PointCloud& raw, size_t i) const {
  if (beams_from == "ring") return raw.ring.empty() ? -1 : int(raw.ring[i]);
  if (beams_from == "single" || beam_elevation_deg.empty()) return 0;
  const Eigen::Vector3f& p = raw.xyz[i];
  const double e = std::atan2(double(p.z()), std::hypot(double(p.x()), double(p.y()))) * 180.0 / M_PI;
  int best = 0;
  for (size_t b = 1; b < beam_elevation_deg.size(); ++b)
    if (std::abs(beam_elevation_deg[b] - e) < std::abs(beam_elevation_deg[best] - e)) best = int(b);
  return best;
}

json lidar_calibration_json(const LidarCalibration& c) {
  return {{"schema", "groundslam.lidar_calibration"}, {"version", 1}, {"identity", c.identity},
          {"beams_from", c.beams_from}, {"beam_elevation_deg", c.beam_elevation_deg},
          {"elevation_offset_deg", c.elevation_offset_deg}, {"bias_model", "incidence_poly2"},
          {"bias_c1_m", c.bias_c1_m}, {"bias_c2_m", c.bias_c2_m}};
}

LidarCalibration read_lidar_calibration(const fs::path& file) {
  const json d = read_artifact(file, "groundslam.lidar_calibration", 1);
  LidarCalibration c;
  try {
    c.identity = d.at("identity").get<bool>();
    c.beams_from = d.at("beams_from").get<std::string>();
    c.beam_elevation_deg = d.at("beam_elevation_deg").get<std::vector<double>>();
    c.elevation_offset_deg = d.at("elevation_offset_deg").get<std::vector<double>>();
    c.bias_c1_m = d.at("bias_c1_m").get<double>();
    c.bias_c2_m = d.at("bias_c2_m").get<double>();
    if (d.at("bias_model").get<std::string>() != "incidence_poly2")
      throw InputError(file, "bias_model: only incidence_poly2 is known");
  } catch (const json::exception& e) {
    throw InputError(file, std::string("malformed calibration: ") + e.what());
  }
  if (c.beams_from != "ring" && c.beams_from != "nominal" && c.beams_from != "single")
    throw InputError(file, "beams_from: expected ring, nominal or single, got '" + c.beams_from + "'");
  if (c.beams_from == "nominal" && c.beam_elevation_deg.size() != c.elevation_offset_deg.size())
    throw InputError(file, "beam_elevation_deg and elevation_offset_deg differ in length");
  return c;
}

LidarCalibration work_calibration(const fs::path& work) {
  const fs::path f = work / "calibrate" / "calibration.json";
  return fs::exists(f) ? read_lidar_calibration(f) : LidarCalibration();
}

namespace {
double azimuth(const Eigen::Vector3f& p) { return std::atan2(double(p.y()), double(p.x())); }
// The angle between a and b exceeds one whose cosine is cos_max (without an atan2 a point).
bool bent_beyond(const Eigen::Vector3d& a, const Eigen::Vector3d& b, double cos_max) {
  return a.dot(b) < cos_max * a.norm() * b.norm();
}
}  // namespace

std::vector<float> incidence_angles(const PointCloud& raw, const LidarCalibration& c) {
  const size_t n = raw.size();
  std::vector<float> alpha(n, std::numeric_limits<float>::quiet_NaN());
  // The range image: each beam's points sorted by azimuth; beams ordered by their mean elevation.
  std::vector<int> beam(n);
  int n_beams = 0;
  for (size_t i = 0; i < n; ++i) beam[i] = c.beam(raw, i), n_beams = std::max(n_beams, beam[i] + 1);
  if (n_beams < 2) return alpha;
  const size_t beams_n = size_t(n_beams);
  std::vector<std::vector<size_t>> rows(beams_n);
  std::vector<double> elevation_sum(size_t(n_beams), 0.0);
  for (size_t i = 0; i < n; ++i) {
    if (beam[i] < 0) return alpha;
    rows[size_t(beam[i])].push_back(i);
    const Eigen::Vector3f& p = raw.xyz[i];
    elevation_sum[size_t(beam[i])] += std::atan2(double(p.z()), std::hypot(double(p.x()), double(p.y())));
  }
  // Each point's azimuth once (an atan2 per comparison made this the odometry's bottleneck on
  // calibrated 64-beam scans: read 20 -> 100 ms a scan).
  std::vector<double> point_az(n);
  for (size_t i = 0; i < n; ++i) point_az[i] = azimuth(raw.xyz[i]);
  std::vector<std::vector<double>> az(beams_n);
  std::vector<std::pair<double, size_t>> keyed;
  for (size_t b = 0; b < rows.size(); ++b) {
    keyed.clear();
    for (size_t i : rows[b]) keyed.emplace_back(point_az[i], i);
    std::sort(keyed.begin(), keyed.end());  // by azimuth, then index: the order of a sort by azimuth, ties by index
    az[b].resize(keyed.size());
    for (size_t k = 0; k < keyed.size(); ++k) az[b][k] = keyed[k].first, rows[b][k] = keyed[k].second;
  }
  std::vector<int> order;  // beams with points, bottom up
  for (int b = 0; b < n_beams; ++b)
    if (!rows[size_t(b)].empty()) order.push_back(b);
  std::sort(order.begin(), order.end(), [&](int a, int b) {
    return elevation_sum[size_t(a)] / double(rows[size_t(a)].size()) < elevation_sum[size_t(b)] / double(rows[size_t(b)].size());
  });
  auto nearest = [&](int b, double a) -> size_t {  // the point of beam b nearest in azimuth to a
    const std::vector<double>& v = az[size_t(b)];
    size_t k = size_t(std::lower_bound(v.begin(), v.end(), a) - v.begin());
    if (k == v.size()) k = 0;  // wraps around
    const size_t prev = (k + v.size() - 1) % v.size();
    auto gap = [&](size_t j) {  // |v[j] − a| wrapped to [0, π] (both in [−π, π])
      const double d = std::abs(v[j] - a);
      return d > M_PI ? 2 * M_PI - d : d;
    };
    return rows[size_t(b)][gap(prev) < gap(k) ? prev : k];
  };
  const double cos_max_kink = std::cos(30.0 * M_PI / 180.0);  // a neighbourhood bent more than 30° is an edge, not a surface
  constexpr double kBaseline_m = 0.15;              // along-beam half baseline: the range noise (2 cm) tilts it < 10°
  for (size_t o = 0; o < order.size(); ++o) {
    const int b = order[o];
    const std::vector<size_t>& row = rows[size_t(b)];
    const size_t m = row.size();
    if (m < 8) continue;
    const double gap_rad = 2 * M_PI / double(m);
    for (size_t j = 0; j < m; ++j) {
      const Eigen::Vector3d p = raw.xyz[row[j]].cast<double>();
      const double rho = p.norm(), horizontal = std::hypot(p.x(), p.y());
      if (rho < 1e-3) continue;
      const size_t k = size_t(std::clamp(std::ceil(kBaseline_m / std::max(1e-6, horizontal * gap_rad)), 1.0, double(m / 8)));
      const Eigen::Vector3d a1 = raw.xyz[row[(j + k) % m]].cast<double>() - p;
      const Eigen::Vector3d b1 = p - raw.xyz[row[(j + m - k) % m]].cast<double>();
      const double along_max = 4.0 * kBaseline_m + 0.05 * rho;
      if (a1.norm() > along_max || b1.norm() > along_max || bent_beyond(a1, b1, cos_max_kink)) continue;
      const double a = point_az[row[j]];
      // Across beams: both neighbours, one-sided on the outermost beams.
      const bool up = o + 1 < order.size(), down = o > 0;
      const Eigen::Vector3d a2 = up ? Eigen::Vector3d(raw.xyz[nearest(order[o + 1], a)].cast<double>() - p) : Eigen::Vector3d::Zero();
      const Eigen::Vector3d b2 = down ? Eigen::Vector3d(p - raw.xyz[nearest(order[o - 1], a)].cast<double>()) : Eigen::Vector3d::Zero();
      if (up && down && bent_beyond(a2, b2, cos_max_kink)) continue;
      const Eigen::Vector3d normal = (a1 + b1).cross(a2 + b2);
      if (normal.norm() < 1e-12) continue;
      alpha[row[j]] = float(std::acos(std::min(1.0, std::abs(normal.normalized().dot(p / rho)))));
    }
  }
  return alpha;
}

void apply_lidar_calibration(PointCloud& raw, const LidarCalibration& c) {
  if (c.identity) return;
  const bool bias = c.bias_c1_m != 0.0 || c.bias_c2_m != 0.0;
  const std::vector<float> alpha = bias ? incidence_angles(raw, c) : std::vector<float>();
  // Each beam's elevation offset δ as its cosine and sine, once.
  std::vector<double> cos_d(c.elevation_offset_deg.size()), sin_d(c.elevation_offset_deg.size());
  for (size_t b = 0; b < cos_d.size(); ++b)
    cos_d[b] = std::cos(c.elevation_offset_deg[b] * M_PI / 180.0), sin_d[b] = std::sin(c.elevation_offset_deg[b] * M_PI / 180.0);
  for (size_t i = 0; i < raw.size(); ++i) {
    const int b = c.beam(raw, i);
    Eigen::Vector3d p = raw.xyz[i].cast<double>();
    const double rho = p.norm();
    if (rho < 1e-6) continue;
    if (bias && std::isfinite(alpha[i])) p *= std::max(0.0, rho - c.range_bias_m(alpha[i])) / rho;
    if (b >= 0 && size_t(b) < cos_d.size() && c.elevation_offset_deg[size_t(b)] != 0.0) {
      // Raised by δ towards z in the vertical plane through p (a rotation about z × p by −δ,
      // as io::correct_vertical_angle): horizontal h and height z turn by δ.
      const double h = std::hypot(p.x(), p.y());
      if (h > 1e-9) {
        const double h2 = h * cos_d[size_t(b)] - p.z() * sin_d[size_t(b)];
        const double z2 = h * sin_d[size_t(b)] + p.z() * cos_d[size_t(b)];
        p = Eigen::Vector3d(p.x() * h2 / h, p.y() * h2 / h, z2);
      }
    }
    raw.xyz[i] = p.cast<float>();
  }
}

}  // namespace gs::io
