// Folders of PCD files to native sessions: scans sorted by name, stamps from
// a stamps file or from the file names, per-point time when a field holds it.
#include <algorithm>
#include <cmath>

#include "io/pcd.hpp"
#include "pipeline/config.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"
#include "stages/import/import_detail.hpp"

namespace gs::import {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

struct PcdScan {
  fs::path file;
  double stamp_s = 0.0;
};

// The scans of a folder with their stamps, in time order.
struct PcdPlan {
  std::vector<PcdScan> scans;
  std::string stamps_from;  // "file" or "names"
};

std::vector<fs::path> pcd_files(const fs::path& dir) {
  if (!fs::is_directory(dir)) throw InputError(dir, "no such folder (--pcd-dir)");
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(dir)) {
    std::string ext = e.path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
    if (e.is_regular_file() && ext == ".pcd") files.push_back(e.path());
  }
  if (files.empty()) throw InputError(dir, "holds no .pcd files");
  std::sort(files.begin(), files.end());
  return files;
}

std::vector<double> read_stamps_file(const fs::path& file, size_t expected) {
  const std::string text = read_file(file);
  std::vector<double> stamps;
  size_t line_no = 0, begin = 0;
  while (begin <= text.size()) {
    size_t end = text.find('\n', begin);
    if (end == std::string::npos) end = text.size();
    std::string line = text.substr(begin, end - begin);
    begin = end + 1;
    ++line_no;
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line.resize(hash);
    line.erase(0, line.find_first_not_of(" \t\r"));
    line.erase(line.find_last_not_of(" \t\r") + 1);
    if (line.empty()) continue;
    double t = 0.0;
    if (!detail::parse_stamp(line, t))
      throw InputError(file, strf("line %zu: '%s' is not a stamp", line_no, line.c_str()));
    stamps.push_back(t);
  }
  if (stamps.size() != expected)
    throw InputError(file, strf("holds %zu stamps for %zu .pcd files (one stamp a line, one per file)",
                                stamps.size(), expected));
  return stamps;
}

// Stamps from numeric file names. Names 0, 1, 2, ... (any zero padding) are
// frame numbers, not stamps: an error asking for --stamps.
std::vector<PcdScan> scans_from_names(const std::vector<fs::path>& files) {
  std::vector<PcdScan> scans;
  bool frame_numbers = true;
  for (size_t i = 0; i < files.size(); ++i) {
    const std::string stem = files[i].stem().string();
    double t = 0.0;
    if (!detail::parse_stamp(stem, t))
      throw InputError(files[i], "the name is not a stamp (seconds or nanoseconds); give the stamps with --stamps FILE");
    if (t != double(i)) frame_numbers = false;
    scans.push_back({files[i], t});
  }
  if (frame_numbers && files.size() > 1)
    throw InputError(files.front().parent_path(),
                     "the file names are frame numbers (0, 1, 2, ...), not stamps; give the stamps with --stamps FILE");
  // Names of different lengths sort wrongly as text: order by stamp.
  std::stable_sort(scans.begin(), scans.end(), [](const PcdScan& a, const PcdScan& b) { return a.stamp_s < b.stamp_s; });
  return scans;
}

PcdPlan plan_of(const fs::path& dir, const PcdDirOptions& options) {
  const auto files = pcd_files(dir);
  PcdPlan plan;
  if (!options.stamps_file.empty()) {
    const auto stamps = read_stamps_file(options.stamps_file, files.size());
    for (size_t i = 0; i < files.size(); ++i) plan.scans.push_back({files[i], stamps[i]});
    plan.stamps_from = "file";
  } else {
    plan.scans = scans_from_names(files);
    plan.stamps_from = "names";
  }
  for (size_t i = 1; i < plan.scans.size(); ++i)
    if (!(plan.scans[i].stamp_s > plan.scans[i - 1].stamp_s))
      throw InputError(plan.scans[i].file, strf("stamp %.9f s is not after the previous scan's %.9f s (%s)",
                                                plan.scans[i].stamp_s, plan.scans[i - 1].stamp_s,
                                                plan.scans[i - 1].file.filename().c_str()));
  return plan;
}

struct LoadedScan {
  PointCloud cloud;
  double stamp_s = 0.0;
  double shift_s = 0.0;
  size_t nonfinite = 0;
};

// A scan read with io::read_pcd (`t`/`time`: float seconds or integer
// nanoseconds), or with its time taken from the field import.time_field
// names (read as float, scaled by import.time_unit).
LoadedScan load_scan(const PcdScan& scan, const ImportConfig& config) {
  LoadedScan r;
  io::CloudReadStats stats;
  r.cloud = io::read_pcd(scan.file, &stats);
  r.nonfinite = stats.nonfinite_dropped;
  if (r.cloud.empty()) throw InputError(scan.file, "holds no points (after dropping NaN/Inf ones)");
  r.stamp_s = scan.stamp_s;
  std::vector<double> values;
  const std::string& name = config.time_field;
  if (!name.empty() && name != "t" && name != "time") {
    auto it = std::find_if(r.cloud.extra.begin(), r.cloud.extra.end(), [&](const auto& e) { return e.first == name; });
    if (it == r.cloud.extra.end()) throw InputError(scan.file, "no field '" + name + "' (import.time_field)");
    const double scale = detail::seconds_per_unit(config.time_unit, true);
    for (float v : it->second) values.push_back(double(v) * scale);
    r.cloud.extra.erase(it);
  } else {
    if (!name.empty() && !r.cloud.has_time()) throw InputError(scan.file, "no field '" + name + "' (import.time_field)");
    values.assign(r.cloud.time_s.begin(), r.cloud.time_s.end());
  }
  if (!values.empty()) {
    const auto sweep = detail::sweep_times(values, scan.stamp_s, config.time_reference, config.max_sweep_s,
                                           scan.file.string());
    if (sweep.absolute)
      throw InputError(scan.file, "per-point clock times in a PCD field are read as float32, too coarse for "
                                  "clock times; only offsets from the scan's stamp are supported");
    r.cloud.time_s = sweep.offset_s;
    r.stamp_s = sweep.stamp_s;
    r.shift_s = sweep.shift_s;
  }
  return r;
}

}  // namespace

json describe_pcd_dir(const fs::path& dir, const PcdDirOptions& options, const ImportConfig& config) {
  const PcdPlan plan = plan_of(dir, options);
  std::vector<double> stamps;
  for (const auto& s : plan.scans) stamps.push_back(s.stamp_s);
  json j;
  j["schema"] = "groundslam.import.describe";
  j["version"] = 1;
  j["pcd_dir"] = fs::absolute(dir).string();
  j["files"] = plan.scans.size();
  j["first_file"] = plan.scans.front().file.filename().string();
  j["last_file"] = plan.scans.back().file.filename().string();
  j["stamps_from"] = plan.stamps_from;
  j["start_s"] = stamps.front();
  j["end_s"] = stamps.back();
  j["rate_hz"] = detail::median_rate_hz(stamps);
  const LoadedScan first = load_scan(plan.scans.front(), config);
  j["first_scan_points"] = first.cloud.size();
  j["lidar_fields"] = field_names(first.cloud);
  if (first.cloud.has_time()) {
    const auto [lo, hi] = std::minmax_element(first.cloud.time_s.begin(), first.cloud.time_s.end());
    j["point_time"] = {{"field", config.time_field.empty() ? "t/time" : config.time_field},
                       {"sweep_s", double(*hi - *lo)},
                       {"stamp_shift_s", first.shift_s}};
  } else {
    j["point_time"] = nullptr;
  }
  j["warnings"] = json::array();
  return j;
}

json import_pcd_dir(const fs::path& dir, const fs::path& out, const PcdDirOptions& options,
                    const fs::path& extrinsics_yaml, const ImportConfig& config, bool replace) {
  io::SessionMeta meta;
  if (!extrinsics_yaml.empty()) detail::read_extrinsics(extrinsics_yaml, meta);
  const PcdPlan plan = plan_of(dir, options);
  detail::StagingDir staging(out, replace);
  const auto encoding = config.pcd_encoding == "binary" ? io::PcdEncoding::binary : io::PcdEncoding::binary_compressed;

  std::vector<double> stamps;
  size_t nonfinite = 0, points = 0, shifted = 0;
  double max_shift_s = 0.0;
  int max_ring = -1;
  bool has_time = false;
  Progress progress("reading " + dir.filename().string(), plan.scans.size());
  for (size_t i = 0; i < plan.scans.size(); ++i) {
    LoadedScan scan = load_scan(plan.scans[i], config);
    if (i == 0) has_time = scan.cloud.has_time();
    else if (scan.cloud.has_time() != has_time)
      throw InputError(plan.scans[i].file, "per-point time present in some scans and not others");
    if (!stamps.empty() && !(scan.stamp_s > stamps.back()))
      throw InputError(plan.scans[i].file, strf("stamp %.9f s (after moving it to the first point) is not "
                                                "after the previous scan's %.9f s", scan.stamp_s, stamps.back()));
    if (scan.shift_s < 0) {
      ++shifted;
      max_shift_s = std::min(max_shift_s, scan.shift_s);
    }
    nonfinite += scan.nonfinite;
    points += scan.cloud.size();
    for (uint16_t r : scan.cloud.ring) max_ring = std::max(max_ring, int(r));
    io::write_pcd(staging.path() / "lidar" / detail::scan_name(i), scan.cloud, encoding);
    stamps.push_back(scan.stamp_s);
    progress.tick();
  }
  progress.done();

  json warnings = json::array();
  if (shifted)
    warnings.push_back(strf("%zu scans had per-point times before their stamp: their stamps moved back to the "
                            "first point (by up to %.6f s), so each stamp is its sweep start",
                            shifted, -max_shift_s));
  for (const auto& w : warnings) log::warn(w.get<std::string>());
  if (nonfinite) log::info(strf("%zu NaN/Inf points dropped", nonfinite));

  meta.name = fs::absolute(dir).lexically_normal().filename().string();
  meta.source = "pcd folder " + fs::absolute(dir).string();
  meta.lidar.rate_hz = stamps.size() > 1 ? detail::median_rate_hz(stamps) : 10.0;
  meta.lidar.beams = max_ring >= 0 ? max_ring + 1 : 0;
  meta.lidar.point_time = has_time;
  io::write_stamps(staging.path() / "lidar" / "stamps.txt", stamps);
  io::write_session_meta(staging.path() / "session.yaml", meta);

  json summary;
  summary["schema"] = "groundslam.import";
  summary["version"] = 1;
  summary["pcd_dir"] = fs::absolute(dir).string();
  summary["stamps_from"] = plan.stamps_from;
  summary["config"] = config::to_json(config);
  summary["scans"] = stamps.size();
  summary["points"] = points;
  summary["nonfinite_dropped"] = nonfinite;
  summary["stamps_shifted"] = {{"scans", shifted}, {"max_shift_s", -max_shift_s}};
  summary["point_time"] = has_time ? "relative" : "none";
  summary["warnings"] = warnings;
  write_file_atomic(staging.path() / "import.json", summary.dump(2) + "\n");
  staging.commit();
  return summary;
}

}  // namespace gs::import
