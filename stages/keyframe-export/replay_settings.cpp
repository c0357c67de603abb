// The replay's settings of keyframe-export (replay_settings): its own
// config, overridden by the odometry's effective config where that holds the
// sliding map, the vertical-angle correction, the range limits or the noise.
#include <string>
#include <vector>

#include "pipeline/config.hpp"
#include "pipeline/errors.hpp"
#include "stages/keyframe-export/keyframe_export.hpp"

namespace gs::keyframe_export {
namespace fs = std::filesystem;

namespace {
constexpr double kDeg = M_PI / 180.0;
}  // namespace

// ---------------------------------------------------------------------------
// The replay's settings.

namespace {

// The first map below `node` (itself included, depth-first, at most `depth`
// levels down) that holds `key`, with its dotted path; a non-map node when
// there is none (test with IsMap(): a default node converts to true).
YAML::Node find_map_with(const YAML::Node& node, const std::string& key, int depth, std::string* path) {
  if (!node.IsMap()) return YAML::Node();
  if (node[key]) return node;
  if (depth == 0) return YAML::Node();
  for (const auto& kv : node) {
    std::string sub;
    YAML::Node found = find_map_with(kv.second, key, depth - 1, &sub);
    if (found.IsMap()) {
      *path = kv.first.as<std::string>() + (sub.empty() ? "" : "." + sub);
      return found;
    }
  }
  return YAML::Node();
}

// Collects the keys of a visitable struct that are present in a YAML map.
struct PresentKeys {
  const YAML::Node& node;
  std::vector<std::string> keys;
  template <class T>
  void operator()(const char* key, T&, const char*) {
    if (node[key]) keys.push_back(key);
  }
  void choice(const char* key, std::string& v, std::initializer_list<const char*>, const char* c) {
    (*this)(key, v, c);
  }
  template <class S>
  void section(const char*, S&, const char*) {}
};

// A scalar double at node[key], recorded in *taken as "odometry.<prefix><key>".
bool take_double(const YAML::Node& node, const std::string& key, const std::string& prefix,
                 const fs::path& file, double* value, std::vector<std::string>* taken) {
  if (!node.IsMap() || !node[key]) return false;
  try {
    *value = node[key].as<double>();
  } catch (const YAML::Exception&) {
    throw InputError(file, "odometry." + prefix + key + " is not a number");
  }
  taken->push_back("odometry." + prefix + key);
  return true;
}

// The vertical-angle correction of the odometry: a number-valued key with
// "vertical" in its name, ending in _deg, anywhere in the section.
bool find_vertical_correction(const YAML::Node& node, const std::string& prefix, const fs::path& file,
                              double* value, std::vector<std::string>* taken) {
  if (!node.IsMap()) return false;
  for (const auto& kv : node) {
    const std::string k = kv.first.as<std::string>();
    if (kv.second.IsScalar() && k.find("vertical") != std::string::npos && k.size() > 4 &&
        k.compare(k.size() - 4, 4, "_deg") == 0)
      return take_double(node, k, prefix, file, value, taken);
    if (kv.second.IsMap() && find_vertical_correction(kv.second, prefix + k + ".", file, value, taken)) return true;
  }
  return false;
}

}  // namespace

ReplaySettings replay_settings(const KeyframeExportConfig& config, const fs::path& odometry_config,
                               const io::LidarModel& lidar) {
  ReplaySettings s;
  s.sliding_map = config.sliding_map;
  s.vertical_correction_deg = config.vertical_angle_correction_deg;
  s.min_range_m = config.min_range_m;
  s.max_range_m = config.max_range_m;
  // Noise: the session's sensor model, else PointNoise's defaults; the config's when set.
  if (lidar.range_noise_m > 0) s.noise.range_sigma_m = lidar.range_noise_m;
  if (lidar.angle_noise_deg > 0) s.noise.angle_sigma_rad = lidar.angle_noise_deg * kDeg;
  if (config.range_sigma_m > 0) s.noise.range_sigma_m = config.range_sigma_m;
  if (config.angle_sigma_deg > 0) s.noise.angle_sigma_rad = config.angle_sigma_deg * kDeg;
  s.source = "keyframe-export config";
  if (config.replay_settings != "odometry" || !fs::exists(odometry_config)) return s;

  YAML::Node odo;
  try {
    odo = config::read_section(odometry_config, "odometry");
  } catch (const ConfigError& e) {
    throw InputError(odometry_config, std::string("the odometry's effective config: ") + e.what());
  }
  s.source = "odometry/config.yaml";
  if (!odo || !odo.IsMap()) return s;

  // The sliding map: the sub-map holding SlidingMapConfig's keys (read
  // leniently: the keys it has override, others stay as configured here).
  std::string map_path;
  const YAML::Node map_node = find_map_with(odo, "max_points_per_voxel", 2, &map_path);
  if (map_node.IsMap()) {
    const std::string prefix = "odometry" + (map_path.empty() ? "" : "." + map_path);
    try {
      config::Reader reader(map_node, prefix, odometry_config.string());
      s.sliding_map.visit(reader);  // no finish(): the odometry's other keys are its own
    } catch (const ConfigError& e) {
      throw InputError(odometry_config, e.what());
    }
    s.sliding_map.refresh_positions = config.sliding_map.refresh_positions;  // the replay's own (see the header)
    s.sliding_map.refresh_sigma_ratio = config.sliding_map.refresh_sigma_ratio;
    PresentKeys present{map_node, {}};
    s.sliding_map.visit(present);
    for (const std::string& k : present.keys)
      if (k != "refresh_positions" && k != "refresh_sigma_ratio") s.from_odometry.push_back(prefix + "." + k);
  }
  find_vertical_correction(odo, "", odometry_config, &s.vertical_correction_deg, &s.from_odometry);
  // The LiDAR calibration the odometry applied (a second pass on calibrated scans).
  if (odo["calibration_file"] && odo["calibration_file"].IsScalar() && !odo["calibration_file"].Scalar().empty()) {
    s.calibration_file = odo["calibration_file"].Scalar();
    s.from_odometry.push_back("odometry.calibration_file");
  }
  // Range limits of the scans fed to the map, at the section's top level.
  take_double(odo, "min_range_m", "", odometry_config, &s.min_range_m, &s.from_odometry);
  take_double(odo, "max_range_m", "", odometry_config, &s.max_range_m, &s.from_odometry);
  // Point noise, when the odometry configures it (PointNoise's names or the session's).
  std::string noise_path;
  const YAML::Node noise_node = find_map_with(odo, "range_sigma_m", 2, &noise_path);
  const std::string np = noise_path.empty() ? "" : noise_path + ".";
  if (noise_node.IsMap()) {
    take_double(noise_node, "range_sigma_m", np, odometry_config, &s.noise.range_sigma_m, &s.from_odometry);
    double deg = 0;
    if (take_double(noise_node, "angle_sigma_deg", np, odometry_config, &deg, &s.from_odometry))
      s.noise.angle_sigma_rad = deg * kDeg;
    take_double(noise_node, "angle_sigma_rad", np, odometry_config, &s.noise.angle_sigma_rad, &s.from_odometry);
  }
  return s;
}

}  // namespace gs::keyframe_export
