// A point cloud as plain columns. Optional columns are empty when absent;
// present ones have one value per point.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace gs {

struct PointCloud {
  std::vector<Eigen::Vector3f> xyz;   // [m], in the frame its owner names
  std::vector<float> time_s;          // per-point time relative to the scan's stamp [s]
  std::vector<float> intensity;       // return intensity (sensor units)
  std::vector<uint16_t> ring;         // beam index
  // Further float columns by name (e.g. covariance terms "cxx", "cxy", ...).
  std::vector<std::pair<std::string, std::vector<float>>> extra;

  size_t size() const { return xyz.size(); }
  bool empty() const { return xyz.empty(); }
  bool has_time() const { return !time_s.empty(); }
};

// The columns a cloud holds, as a PCD FIELDS line names them ("x y z t intensity ring ...").
inline std::string field_names(const PointCloud& c) {
  std::string f = "x y z";
  if (c.has_time()) f += " t";
  if (!c.intensity.empty()) f += " intensity";
  if (!c.ring.empty()) f += " ring";
  for (const auto& e : c.extra) f += " " + e.first;
  return f;
}

}  // namespace gs
