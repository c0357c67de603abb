#include "io/session.hpp"
#include "io/point_time.hpp"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <climits>
#include <cmath>
#include <map>
#include <stdexcept>

#include "io/text.hpp"
#include "pipeline/config.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"

namespace gs::io {
namespace fs = std::filesystem;
using detail::at_line;
using detail::format;

namespace {

constexpr const char* kFormatName = "groundslam.session";
constexpr int kFormatVersion = 1;
// Ground-truth stamps must be the scans' stamps (both written with %.9f).
constexpr double kStampMatchTolerance_s = 1e-6;

// ---------------------------------------------------------------------------
// session.yaml reading: typed values, key paths in every message.

std::string yaml_text(const YAML::Node& v) {
  YAML::Emitter e;
  e << YAML::Flow << v;
  return e.c_str();
}

std::string join(const std::string& path, const std::string& key) {
  return path.empty() ? key : path + "." + key;
}

// A map's keys must all be in `allowed`.
void check_keys(const YAML::Node& map, const std::string& path,
                std::initializer_list<const char*> allowed, const fs::path& file) {
  if (!map.IsMap())
    throw InputError(file, "'" + (path.empty() ? std::string("(top level)") : path) +
                               "' must be a map of keys to values");
  for (const auto& kv : map) {
    const std::string key = kv.first.as<std::string>();
    if (std::none_of(allowed.begin(), allowed.end(), [&](const char* a) { return key == a; }))
      throw InputError(file, "unknown key '" + join(path, key) + "'");
  }
}

const char* type_name(const bool&) { return "a boolean (true/false)"; }
const char* type_name(const int&) { return "an integer"; }
const char* type_name(const double&) { return "a finite number"; }
const char* type_name(const std::string&) { return "a string"; }

template <class T>
T scalar_as(const YAML::Node& v, const std::string& key_path, const fs::path& file) {
  T value{};
  bool ok = v.IsScalar();
  if (ok) {
    try {
      value = v.as<T>();
    } catch (const YAML::Exception&) {
      ok = false;
    }
  }
  if constexpr (std::is_same_v<T, double>) ok = ok && std::isfinite(value);
  if (!ok)
    throw InputError(file, "'" + key_path + "' must be " + type_name(value) + ", got '" +
                               yaml_text(v) + "'");
  return value;
}

// Reads map[key] into value when present; false when absent.
template <class T>
bool get(const YAML::Node& map, const char* key, const std::string& path, T& value,
         const fs::path& file) {
  const YAML::Node v = map[key];
  if (!v) return false;
  value = scalar_as<T>(v, join(path, key), file);
  return true;
}

bool get(const YAML::Node& map, const char* key, const std::string& path,
         std::vector<double>& value, const fs::path& file) {
  const YAML::Node v = map[key];
  if (!v) return false;
  const std::string key_path = join(path, key);
  if (!v.IsSequence())
    throw InputError(file, "'" + key_path + "' must be a list of numbers, got '" + yaml_text(v) +
                               "'");
  value.clear();
  for (size_t i = 0; i < v.size(); ++i)
    value.push_back(scalar_as<double>(v[i], key_path + "[" + std::to_string(i) + "]", file));
  return true;
}

Eigen::Isometry3d read_pose(const YAML::Node& node, const std::string& path, const fs::path& file) {
  check_keys(node, path, {"translation_m", "quaternion_xyzw"}, file);
  std::vector<double> t, q;
  if (!get(node, "translation_m", path, t, file) || t.size() != 3)
    throw InputError(file, "'" + join(path, "translation_m") + "' must be a list of 3 numbers");
  if (!get(node, "quaternion_xyzw", path, q, file) || q.size() != 4)
    throw InputError(file, "'" + join(path, "quaternion_xyzw") + "' must be a list of 4 numbers");
  Eigen::Isometry3d T;
  const std::string why = detail::pose_from_tum(t.data(), q.data(), T);
  if (!why.empty()) throw InputError(file, "'" + join(path, "quaternion_xyzw") + "': " + why);
  return T;
}

// Which presence flags a session.yaml states (KITTI folders detect the rest).
struct Stated {
  bool imu = false, wheel = false, ground_truth = false;
};

// "" when the meta is consistent, else what is wrong (with its key path).
std::string meta_problem(const SessionMeta& m) {
  const LidarModel& l = m.lidar;
  if (l.type != "spinning" && l.type != "other")
    return "'lidar.type' must be spinning or other, got '" + l.type + "'";
  if (l.spin != "ccw" && l.spin != "cw") return "'lidar.spin' must be ccw or cw, got '" + l.spin + "'";
  if (l.beams < 0 || l.beams > 65536) return "'lidar.beams' must be 0..65536 (0: unknown; rings are 16-bit)";
  if (l.columns < 0) return "'lidar.columns' must be >= 0 (0: unknown)";
  if (!(l.rate_hz > 0.0) || !std::isfinite(l.rate_hz)) return "'lidar.rate_hz' must be > 0";
  const std::pair<const char*, double> non_negative[] = {
      {"lidar.min_range_m", l.min_range_m},         {"lidar.max_range_m", l.max_range_m},
      {"lidar.range_noise_m", l.range_noise_m},     {"lidar.angle_noise_deg", l.angle_noise_deg},
      {"imu.rate_hz", m.imu_rate_hz},               {"wheel.rate_hz", m.wheel_rate_hz}};
  for (const auto& [key, v] : non_negative)
    if (!(v >= 0.0) || !std::isfinite(v)) return std::string("'") + key + "' must be >= 0";
  if (!std::isfinite(l.start_azimuth_deg)) return "'lidar.start_azimuth_deg' must be finite";
  if (l.max_range_m > 0.0 && l.max_range_m <= l.min_range_m)
    return "'lidar.max_range_m' must exceed 'lidar.min_range_m' (or be 0: unknown)";
  for (double a : l.vertical_angles_deg)
    if (!std::isfinite(a)) return "'lidar.vertical_angles_deg' must be finite";
  if (!l.vertical_angles_deg.empty() && l.beams > 0 &&
      int(l.vertical_angles_deg.size()) != l.beams)
    return format("'lidar.vertical_angles_deg' has %zu angles for %d beams",
                  l.vertical_angles_deg.size(), l.beams);
  if (!m.T_base_lidar.matrix().allFinite() || !m.T_base_imu.matrix().allFinite())
    return "'extrinsics' must be finite";
  for (size_t i = 0; i < m.levels.size(); ++i) {
    if (!std::isfinite(m.levels[i].floor_z_m))
      return format("'levels[%zu].floor_z_m' must be finite", i);
    for (size_t j = 0; j < i; ++j)
      if (m.levels[j].id == m.levels[i].id)
        return format("'levels' lists id %d twice", m.levels[i].id);
  }
  return "";
}

// Applies the keys present in a session.yaml document onto `meta`.
Stated apply_meta_yaml_keys(const YAML::Node& root, const fs::path& file, SessionMeta& meta) {
  check_keys(root, "",
             {"format", "version", "name", "source", "lidar", "extrinsics", "imu", "wheel",
              "ground_truth", "levels"},
             file);
  std::string format_name;
  if (!get(root, "format", "", format_name, file))
    throw InputError(file, std::string("'format' is missing (expected ") + kFormatName + ")");
  if (format_name != kFormatName)
    throw InputError(file, "'format' is '" + format_name + "', expected " + kFormatName);
  int version = 0;
  if (!get(root, "version", "", version, file)) throw InputError(file, "'version' is missing");
  if (version != kFormatVersion)
    throw InputError(file, format("'version' is %d; this build reads version %d", version,
                                  kFormatVersion));
  get(root, "name", "", meta.name, file);
  get(root, "source", "", meta.source, file);

  if (const YAML::Node lidar = root["lidar"]) {
    const std::string p = "lidar";
    check_keys(lidar, p,
               {"type", "beams", "columns", "rate_hz", "vertical_angles_deg", "min_range_m",
                "max_range_m", "range_noise_m", "angle_noise_deg", "spin", "start_azimuth_deg",
                "point_time", "deskewed"},
               file);
    LidarModel& l = meta.lidar;
    get(lidar, "type", p, l.type, file);
    get(lidar, "beams", p, l.beams, file);
    get(lidar, "columns", p, l.columns, file);
    get(lidar, "rate_hz", p, l.rate_hz, file);
    get(lidar, "vertical_angles_deg", p, l.vertical_angles_deg, file);
    get(lidar, "min_range_m", p, l.min_range_m, file);
    get(lidar, "max_range_m", p, l.max_range_m, file);
    get(lidar, "range_noise_m", p, l.range_noise_m, file);
    get(lidar, "angle_noise_deg", p, l.angle_noise_deg, file);
    get(lidar, "spin", p, l.spin, file);
    get(lidar, "start_azimuth_deg", p, l.start_azimuth_deg, file);
    get(lidar, "point_time", p, l.point_time, file);
    get(lidar, "deskewed", p, l.deskewed, file);
  }
  if (const YAML::Node ext = root["extrinsics"]) {
    check_keys(ext, "extrinsics", {"T_base_lidar", "T_base_imu"}, file);
    if (ext["T_base_lidar"])
      meta.T_base_lidar = read_pose(ext["T_base_lidar"], "extrinsics.T_base_lidar", file);
    if (ext["T_base_imu"])
      meta.T_base_imu = read_pose(ext["T_base_imu"], "extrinsics.T_base_imu", file);
  }
  Stated stated;
  if (const YAML::Node imu = root["imu"]) {
    check_keys(imu, "imu", {"present", "rate_hz"}, file);
    stated.imu = get(imu, "present", "imu", meta.has_imu, file);
    get(imu, "rate_hz", "imu", meta.imu_rate_hz, file);
  }
  if (const YAML::Node wheel = root["wheel"]) {
    check_keys(wheel, "wheel", {"present", "rate_hz"}, file);
    stated.wheel = get(wheel, "present", "wheel", meta.has_wheel, file);
    get(wheel, "rate_hz", "wheel", meta.wheel_rate_hz, file);
  }
  if (const YAML::Node gt = root["ground_truth"]) {
    check_keys(gt, "ground_truth", {"present"}, file);
    stated.ground_truth = get(gt, "present", "ground_truth", meta.has_ground_truth, file);
  }
  if (const YAML::Node levels = root["levels"]) {
    if (!levels.IsSequence()) throw InputError(file, "'levels' must be a list of {id, floor_z_m}");
    meta.levels.clear();
    for (size_t i = 0; i < levels.size(); ++i) {
      const std::string p = "levels[" + std::to_string(i) + "]";
      check_keys(levels[i], p, {"id", "floor_z_m"}, file);
      LevelTruth level;
      if (!get(levels[i], "id", p, level.id, file))
        throw InputError(file, "'" + p + ".id' is missing");
      if (!get(levels[i], "floor_z_m", p, level.floor_z_m, file))
        throw InputError(file, "'" + p + ".floor_z_m' is missing");
      meta.levels.push_back(level);
    }
  }
  const std::string problem = meta_problem(meta);
  if (!problem.empty()) throw InputError(file, problem);
  return stated;
}

Stated apply_meta_yaml(const YAML::Node& root, const fs::path& file, SessionMeta& meta) {
  try {
    return apply_meta_yaml_keys(root, file, meta);
  } catch (const YAML::Exception& e) {
    // Structures the typed reads do not expect (a list as a key, ...).
    throw InputError(file, std::string("unexpected YAML structure: ") + e.what());
  }
}

YAML::Node load_yaml(const fs::path& file) {
  const std::string text = detail::read_bytes(file);
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    throw InputError(file, std::string("not valid YAML: ") + e.what());
  }
  if (!root || root.IsNull()) throw InputError(file, "is empty");
  return root;
}

// ---------------------------------------------------------------------------
// session.yaml writing.

std::string number(double v) { return config::format_double(v); }

void emit_pose(YAML::Emitter& e, const char* key, const Eigen::Isometry3d& T) {
  Eigen::Quaterniond q(T.rotation());
  q.normalize();
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  const Eigen::Vector3d t = T.translation();
  e << YAML::Key << key << YAML::Value << YAML::BeginMap;
  e << YAML::Key << "translation_m" << YAML::Value << YAML::Flow << YAML::BeginSeq << number(t.x())
    << number(t.y()) << number(t.z()) << YAML::EndSeq;
  e << YAML::Key << "quaternion_xyzw" << YAML::Value << YAML::Flow << YAML::BeginSeq
    << number(q.x()) << number(q.y()) << number(q.z()) << number(q.w()) << YAML::EndSeq;
  e << YAML::EndMap;
}

// ---------------------------------------------------------------------------
// Folder layout.

// Stamps, one a line; finite and strictly increasing.
std::vector<double> read_stamps(const fs::path& file) {
  const std::string text = detail::read_bytes(file);
  const auto lines = detail::split_lines(text);
  std::vector<double> stamps;
  for (size_t l = 0; l < lines.size(); ++l) {
    if (detail::is_blank(lines[l])) continue;
    const std::string_view token = detail::trim(lines[l]);
    double t = 0.0;
    if (!detail::parse_double(token, t))
      throw InputError(file, at_line(l + 1) + "'" + std::string(token) + "' is not a stamp");
    if (!std::isfinite(t)) throw InputError(file, at_line(l + 1) + "stamp is not finite");
    if (!stamps.empty() && !(t > stamps.back()))
      throw InputError(file, at_line(l + 1) +
                                 format("stamp %.9f does not increase (previous %.9f)", t,
                                        stamps.back()));
    stamps.push_back(t);
  }
  return stamps;
}

// Scan files `folder/NNNNNN.ext`, numbered from 0 without gaps.
std::vector<fs::path> list_scans(const fs::path& folder, const std::string& ext) {
  std::error_code ec;
  if (!fs::is_directory(folder, ec)) throw InputError(folder, "missing (the scans' folder)");
  std::map<size_t, fs::path> by_index;
  size_t digits = 6;
  for (const auto& entry : fs::directory_iterator(folder, ec)) {
    const fs::path& p = entry.path();
    if (p.extension() != ext) continue;
    const std::string stem = p.stem().string();
    if (stem.empty() || stem.find_first_not_of("0123456789") != std::string::npos)
      throw InputError(p, "scan files must be named by their index: NNNNNN" + ext);
    if (!entry.is_regular_file(ec)) throw InputError(p, "is not a regular file");
    const size_t index = std::stoul(stem);
    if (!by_index.emplace(index, p).second)
      throw InputError(p, "scan index " + std::to_string(index) + " appears twice (also " +
                              by_index[index].filename().string() + ")");
    digits = stem.size();
  }
  if (ec) throw InputError(folder, "cannot list: " + ec.message());
  if (by_index.empty()) throw InputError(folder, "holds no scans (NNNNNN" + ext + ")");
  std::vector<fs::path> files;
  for (const auto& [index, p] : by_index) {
    if (index != files.size()) {
      const fs::path gap = folder / format("%0*zu%s", int(digits), files.size(), ext.c_str());
      throw InputError(gap, format("missing: scans are numbered up to %zu but this one is absent",
                                   by_index.rbegin()->first));
    }
    files.push_back(p);
  }
  return files;
}

void check_stamp_count(const fs::path& stamps_file, size_t stamps, size_t scans) {
  if (stamps != scans)
    throw InputError(stamps_file, format("has %zu stamps for %zu scans (one a line, line i for "
                                         "scan i)",
                                         stamps, scans));
}

bool is_file(const fs::path& p) {
  std::error_code ec;
  return fs::exists(p, ec);
}

// A sensor file and its presence flag must agree.
fs::path optional_file(const fs::path& file, bool present, const std::string& flag,
                       const fs::path& yaml_file) {
  const bool exists = is_file(file);
  if (present && !exists) throw InputError(file, "missing, but " + flag + " is true in " + yaml_file.string());
  if (!present && exists)
    throw InputError(yaml_file, flag + " is false (or unset) but " + file.string() +
                                    " exists: say present: true, or remove the file");
  return present ? file : fs::path();
}

Session open_native(const fs::path& dir) {
  Session s;
  s.kind = SessionKind::native;
  s.dir = dir;
  const fs::path yaml_file = dir / "session.yaml";
  s.meta = read_session_meta(yaml_file);
  s.scan_files = list_scans(dir / "lidar", ".pcd");
  const fs::path stamps_file = dir / "lidar" / "stamps.txt";
  if (!is_file(stamps_file)) throw InputError(stamps_file, "missing (one scan stamp a line)");
  s.stamps = read_stamps(stamps_file);
  check_stamp_count(stamps_file, s.stamps.size(), s.scan_files.size());
  s.imu_csv = optional_file(dir / "imu.csv", s.meta.has_imu, "imu.present", yaml_file);
  s.wheel_csv = optional_file(dir / "wheel.csv", s.meta.has_wheel, "wheel.present", yaml_file);
  s.ground_truth = optional_file(dir / "ground_truth.tum", s.meta.has_ground_truth,
                                 "ground_truth.present", yaml_file);
  return s;
}

// calib.txt: "KEY: 12 numbers" lines; Tr maps LiDAR points into camera 0.
Eigen::Isometry3d read_kitti_tr(const fs::path& calib) {
  if (!is_file(calib)) throw InputError(calib, "missing (KITTI calibration with Tr)");
  const std::string text = detail::read_bytes(calib);
  const auto lines = detail::split_lines(text);
  std::vector<double> v;
  for (size_t l = 0; l < lines.size(); ++l) {
    const auto tokens = detail::split_ws(lines[l]);
    if (tokens.empty() || (tokens[0] != "Tr:" && tokens[0] != "Tr_velo_to_cam:")) continue;
    const std::vector<std::string_view> numbers(tokens.begin() + 1, tokens.end());
    size_t bad = 0;
    if (!detail::parse_finite_doubles(numbers, v, bad))
      throw InputError(calib, at_line(l + 1) + "Tr: '" + std::string(numbers[bad]) +
                                  "' is not a finite number");
    Eigen::Isometry3d Tr;
    const std::string why = detail::pose_from_3x4(v, Tr);
    if (!why.empty()) throw InputError(calib, at_line(l + 1) + "Tr: " + why);
    return Tr;
  }
  throw InputError(calib, "has no 'Tr:' line (LiDAR to camera 0 transform)");
}

// KITTI odometry defaults: HDL-64E, motion-compensated, no per-point time.
SessionMeta kitti_meta(const std::string& name) {
  SessionMeta m;
  m.name = name;
  m.source = "kitti";
  m.lidar.type = "spinning";
  m.lidar.beams = 64;
  m.lidar.rate_hz = 10.0;
  m.lidar.deskewed = true;
  m.lidar.point_time = false;
  return m;
}

Session open_kitti(const fs::path& dir) {
  Session s;
  s.kind = SessionKind::kitti;
  s.dir = dir;
  fs::path abs = fs::absolute(dir).lexically_normal();
  if (abs.filename().empty()) abs = abs.parent_path();
  const std::string name = abs.filename().string();
  s.meta = kitti_meta(name);

  // An optional session.yaml says what the layout cannot.
  const fs::path yaml_file = dir / "session.yaml";
  Stated stated;
  if (is_file(yaml_file)) stated = apply_meta_yaml(load_yaml(yaml_file), yaml_file, s.meta);
  if (s.meta.lidar.point_time)
    throw InputError(yaml_file, "'lidar.point_time' is true, but KITTI .bin scans carry no "
                                "per-point time");

  s.scan_files = list_scans(dir / "velodyne", ".bin");
  const fs::path times = dir / "times.txt";
  if (!is_file(times)) throw InputError(times, "missing (one scan time a line)");
  s.stamps = read_stamps(times);
  check_stamp_count(times, s.stamps.size(), s.scan_files.size());
  s.kitti_Tr = read_kitti_tr(dir / "calib.txt");

  const fs::path poses = abs.parent_path().parent_path() / "poses" / (name + ".txt");
  if (stated.ground_truth) {
    s.ground_truth = optional_file(poses, s.meta.has_ground_truth, "ground_truth.present", yaml_file);
  } else {
    s.meta.has_ground_truth = is_file(poses);
    if (s.meta.has_ground_truth) s.ground_truth = poses;
  }
  s.imu_csv = optional_file(dir / "imu.csv", s.meta.has_imu, "imu.present", yaml_file);
  s.wheel_csv = optional_file(dir / "wheel.csv", s.meta.has_wheel, "wheel.present", yaml_file);
  return s;
}

// A CSV with a fixed header line; rows of finite numbers with increasing t.
std::vector<std::vector<double>> read_sensor_csv(const fs::path& csv, const std::string& header) {
  const std::string text = detail::read_bytes(csv);
  const auto lines = detail::split_lines(text);
  const auto columns = detail::split_on(header, ',');
  std::vector<std::vector<double>> rows;
  bool have_header = false;
  std::vector<double> v;
  for (size_t l = 0; l < lines.size(); ++l) {
    if (detail::is_blank(lines[l])) continue;
    const auto fields = detail::split_on(lines[l], ',');
    if (!have_header) {
      if (fields != columns)
        throw InputError(csv, at_line(l + 1) + "expected the header '" + header + "', got '" +
                                  std::string(detail::trim(lines[l]).substr(0, 80)) + "'");
      have_header = true;
      continue;
    }
    if (fields.size() != columns.size())
      throw InputError(csv, at_line(l + 1) + format("%zu fields, expected %zu (%s)", fields.size(),
                                                    columns.size(), header.c_str()));
    size_t bad = 0;
    if (!detail::parse_finite_doubles(fields, v, bad))
      throw InputError(csv, at_line(l + 1) + std::string(columns[bad]) + ": '" +
                                std::string(fields[bad]) + "' is not a finite number");
    if (!rows.empty() && !(v[0] > rows.back()[0]))
      throw InputError(csv, at_line(l + 1) + format("t %.9f does not increase (previous %.9f)",
                                                    v[0], rows.back()[0]));
    rows.push_back(v);
  }
  if (!have_header) throw InputError(csv, "is empty (expected the header '" + header + "')");
  if (rows.empty()) throw InputError(csv, "holds no samples");
  return rows;
}

void check_increasing(const fs::path& file, const std::vector<double>& t, const char* what) {
  for (size_t i = 0; i < t.size(); ++i) {
    if (!std::isfinite(t[i]))
      throw std::invalid_argument(file.string() + ": " + what + " " + std::to_string(i) +
                                  " is not finite");
    if (i && !(t[i] > t[i - 1]))
      throw std::invalid_argument(file.string() + ": " + what + " " + std::to_string(i) +
                                  " does not increase");
  }
}

}  // namespace

// ---------------------------------------------------------------------------

Session open_session(const fs::path& dir) {
  std::error_code ec;
  if (!fs::exists(dir, ec)) throw InputError(dir, "session folder does not exist");
  if (!fs::is_directory(dir, ec)) throw InputError(dir, "is not a folder (a session is a folder)");
  if (fs::exists(dir / "velodyne", ec)) return open_kitti(dir);
  if (fs::exists(dir / "session.yaml", ec)) return open_native(dir);
  throw InputError(dir, "is neither a native session (no session.yaml) nor a KITTI sequence "
                        "(no velodyne/)");
}

PointCloud read_scan(const Session& session, size_t index, CloudReadStats* stats) {
  if (index >= session.scan_files.size())
    throw std::out_of_range("read_scan: index " + std::to_string(index) + " of " +
                            std::to_string(session.scan_files.size()) + " scans");
  const fs::path& file = session.scan_files[index];
  CloudReadStats local;
  PointCloud cloud = session.kind == SessionKind::kitti ? read_kitti_bin(file, &local)
                                                        : read_pcd(file, &local);
  if (cloud.empty()) {
    if (local.nonfinite_dropped)
      throw InputError(file, format("scan is empty: all %zu points have a NaN or Inf coordinate",
                                    local.nonfinite_dropped));
    throw InputError(file, "scan is empty (0 points)");
  }
  if (session.meta.lidar.point_time && !cloud.has_time())
    throw InputError(file, "has no per-point time field 't', but session.yaml says "
                           "lidar.point_time: true");
  // Raw sweeps without time get it from the azimuth here, so that every stage
  // compensates them alike (DESIGN.md).
  if (!cloud.has_time()) {
    if (point_time_of(session.meta.lidar) == PointTime::azimuth) {
      cloud.time_s = azimuth_times(cloud, session.meta.lidar);
      local.point_time = to_string(PointTime::azimuth);
      local.azimuth_coverage = azimuth_coverage(cloud);
    } else {
      local.point_time = to_string(PointTime::none);
    }
  }
  if (stats) *stats = local;
  return cloud;
}

std::vector<ImuSample> read_imu(const fs::path& csv) {
  std::vector<ImuSample> samples;
  for (const auto& r : read_sensor_csv(csv, "t,wx,wy,wz,ax,ay,az")) {
    ImuSample s;
    s.t = r[0];
    s.gyro = Eigen::Vector3d(r[1], r[2], r[3]);
    s.accel = Eigen::Vector3d(r[4], r[5], r[6]);
    samples.push_back(s);
  }
  return samples;
}

std::vector<WheelSample> read_wheel(const fs::path& csv) {
  std::vector<WheelSample> samples;
  for (const auto& r : read_sensor_csv(csv, "t,v")) samples.push_back({r[0], r[1]});
  return samples;
}

Trajectory read_ground_truth(const Session& session) {
  if (session.ground_truth.empty()) return {};
  const fs::path& file = session.ground_truth;
  Trajectory gt;
  if (session.kind == SessionKind::kitti) {
    // poses/NN.txt holds camera-0 poses P_i; the LiDAR pose is Tr⁻¹ · P_i · Tr.
    const auto P = read_kitti_poses(file);
    if (P.size() != session.size())
      throw InputError(file, format("has %zu poses for %zu scans", P.size(), session.size()));
    const Eigen::Isometry3d Tr_inv = session.kitti_Tr.inverse();
    for (size_t i = 0; i < P.size(); ++i) gt.push_back({session.stamps[i], Tr_inv * P[i] * session.kitti_Tr});
    return gt;
  }
  gt = read_tum(file);
  if (gt.size() != session.size())
    throw InputError(file, format("has %zu poses for %zu scans (one pose at each scan's stamp)",
                                  gt.size(), session.size()));
  for (size_t i = 0; i < gt.size(); ++i)
    if (std::abs(gt[i].stamp - session.stamps[i]) > kStampMatchTolerance_s)
      throw InputError(file, format("pose %zu: stamp %.9f is not scan %zu's stamp %.9f", i,
                                    gt[i].stamp, i, session.stamps[i]));
  return gt;
}

std::vector<int> read_scan_levels(const Session& session) {
  const fs::path csv = session.dir / "truth" / "levels.csv";
  if (!is_file(csv)) return {};
  const std::string text = detail::read_bytes(csv);
  const auto lines = detail::split_lines(text);
  std::vector<int> levels;
  bool have_header = false;
  for (size_t l = 0; l < lines.size(); ++l) {
    if (detail::is_blank(lines[l])) continue;
    const auto fields = detail::split_on(lines[l], ',');
    if (!have_header) {
      if (fields.size() != 2 || fields[0] != "scan" || fields[1] != "level")
        throw InputError(csv, at_line(l + 1) + "expected the header 'scan,level'");
      have_header = true;
      continue;
    }
    long long scan = 0, level = 0;
    if (fields.size() != 2 || !detail::parse_int(fields[0], scan) ||
        !detail::parse_int(fields[1], level))
      throw InputError(csv, at_line(l + 1) + "expected 'scan,level' as two integers");
    if (scan != (long long)levels.size())
      throw InputError(csv, at_line(l + 1) + format("scan %lld, expected %zu (one row per scan, "
                                                    "in order)",
                                                    scan, levels.size()));
    if (level < -1 || level > INT_MAX)
      throw InputError(csv, at_line(l + 1) + "level must be an index >= 0, or -1 on a ramp");
    levels.push_back(int(level));
  }
  if (levels.size() != session.size())
    throw InputError(csv, format("has %zu rows for %zu scans", levels.size(), session.size()));
  return levels;
}

SessionMeta read_session_meta(const fs::path& yaml_file) {
  SessionMeta meta;
  apply_meta_yaml(load_yaml(yaml_file), yaml_file, meta);
  return meta;
}

void write_session_meta(const fs::path& yaml_file, const SessionMeta& meta) {
  const std::string problem = meta_problem(meta);
  if (!problem.empty()) throw std::invalid_argument(yaml_file.string() + ": " + problem);
  const LidarModel& l = meta.lidar;
  YAML::Emitter e;
  e << YAML::BeginMap;
  e << YAML::Key << "format" << YAML::Value << kFormatName;
  e << YAML::Key << "version" << YAML::Value << kFormatVersion;
  e << YAML::Key << "name" << YAML::Value << YAML::DoubleQuoted << meta.name;
  e << YAML::Key << "source" << YAML::Value << YAML::DoubleQuoted << meta.source;
  e << YAML::Key << "lidar" << YAML::Value << YAML::BeginMap;
  e << YAML::Key << "type" << YAML::Value << l.type;
  e << YAML::Key << "beams" << YAML::Value << l.beams;
  e << YAML::Key << "columns" << YAML::Value << l.columns;
  e << YAML::Key << "rate_hz" << YAML::Value << number(l.rate_hz);
  e << YAML::Key << "vertical_angles_deg" << YAML::Value << YAML::Flow << YAML::BeginSeq;
  for (double a : l.vertical_angles_deg) e << number(a);
  e << YAML::EndSeq;
  e << YAML::Key << "min_range_m" << YAML::Value << number(l.min_range_m);
  e << YAML::Key << "max_range_m" << YAML::Value << number(l.max_range_m);
  e << YAML::Key << "range_noise_m" << YAML::Value << number(l.range_noise_m);
  e << YAML::Key << "angle_noise_deg" << YAML::Value << number(l.angle_noise_deg);
  e << YAML::Key << "spin" << YAML::Value << l.spin;
  e << YAML::Key << "start_azimuth_deg" << YAML::Value << number(l.start_azimuth_deg);
  e << YAML::Key << "point_time" << YAML::Value << l.point_time;
  e << YAML::Key << "deskewed" << YAML::Value << l.deskewed;
  e << YAML::EndMap;
  e << YAML::Key << "extrinsics" << YAML::Value << YAML::BeginMap;
  emit_pose(e, "T_base_lidar", meta.T_base_lidar);
  emit_pose(e, "T_base_imu", meta.T_base_imu);
  e << YAML::EndMap;
  e << YAML::Key << "imu" << YAML::Value << YAML::BeginMap;
  e << YAML::Key << "present" << YAML::Value << meta.has_imu;
  e << YAML::Key << "rate_hz" << YAML::Value << number(meta.imu_rate_hz);
  e << YAML::EndMap;
  e << YAML::Key << "wheel" << YAML::Value << YAML::BeginMap;
  e << YAML::Key << "present" << YAML::Value << meta.has_wheel;
  e << YAML::Key << "rate_hz" << YAML::Value << number(meta.wheel_rate_hz);
  e << YAML::EndMap;
  e << YAML::Key << "ground_truth" << YAML::Value << YAML::BeginMap;
  e << YAML::Key << "present" << YAML::Value << meta.has_ground_truth;
  e << YAML::EndMap;
  e << YAML::Key << "levels" << YAML::Value << YAML::BeginSeq;
  for (const LevelTruth& level : meta.levels) {
    e << YAML::Flow << YAML::BeginMap;
    e << YAML::Key << "id" << YAML::Value << level.id;
    e << YAML::Key << "floor_z_m" << YAML::Value << number(level.floor_z_m);
    e << YAML::EndMap;
  }
  e << YAML::EndSeq;
  e << YAML::EndMap;
  if (!e.good()) throw std::logic_error(yaml_file.string() + ": YAML emitter: " + e.GetLastError());
  write_file_atomic(yaml_file, std::string(e.c_str()) + "\n");
}

void write_stamps(const fs::path& file, const std::vector<double>& stamps) {
  check_increasing(file, stamps, "stamp");
  std::string out;
  out.reserve(stamps.size() * 20);
  for (double t : stamps) out += format("%.9f\n", t);
  write_file_atomic(file, out);
}

void write_imu(const fs::path& csv, const std::vector<ImuSample>& samples) {
  std::vector<double> t;
  for (const auto& s : samples) {
    t.push_back(s.t);
    if (!s.gyro.allFinite() || !s.accel.allFinite())
      throw std::invalid_argument(csv.string() + ": IMU sample " + std::to_string(t.size() - 1) +
                                  " is not finite");
  }
  check_increasing(csv, t, "IMU sample");
  std::string out = "t,wx,wy,wz,ax,ay,az\n";
  out.reserve(samples.size() * 100);
  for (const auto& s : samples)
    out += format("%.9f,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", s.t, s.gyro.x(), s.gyro.y(), s.gyro.z(),
                  s.accel.x(), s.accel.y(), s.accel.z());
  write_file_atomic(csv, out);
}

void write_wheel(const fs::path& csv, const std::vector<WheelSample>& samples) {
  std::vector<double> t;
  for (const auto& s : samples) {
    t.push_back(s.t);
    if (!std::isfinite(s.v))
      throw std::invalid_argument(csv.string() + ": wheel sample " +
                                  std::to_string(t.size() - 1) + " is not finite");
  }
  check_increasing(csv, t, "wheel sample");
  std::string out = "t,v\n";
  for (const auto& s : samples) out += format("%.9f,%.9g\n", s.t, s.v);
  write_file_atomic(csv, out);
}

void write_scan_levels(const fs::path& csv, const std::vector<int>& levels) {
  std::string out = "scan,level\n";
  for (size_t i = 0; i < levels.size(); ++i) {
    if (levels[i] < -1)
      throw std::invalid_argument(csv.string() + ": level of scan " + std::to_string(i) +
                                  " must be >= -1");
    out += format("%zu,%d\n", i, levels[i]);
  }
  write_file_atomic(csv, out);
}

}  // namespace gs::io
