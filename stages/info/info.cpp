#include "stages/info/info.hpp"

#include <algorithm>
#include <cmath>
#include <sstream>

#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"

namespace gs::info {
namespace {

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

// Rate, span and gaps of a stamp series.
nlohmann::json stream_facts(const std::vector<double>& t, const InfoConfig& config) {
  nlohmann::json j = {{"count", t.size()}};
  if (t.size() < 2) return j;
  std::vector<double> dt(t.size() - 1);
  for (size_t i = 1; i < t.size(); ++i) dt[i - 1] = t[i] - t[i - 1];
  const double med = median(dt);
  j["start_s"] = t.front();
  j["end_s"] = t.back();
  j["span_s"] = t.back() - t.front();
  j["median_interval_s"] = med;
  j["rate_hz"] = med > 0 ? 1.0 / med : 0.0;
  nlohmann::json gaps = nlohmann::json::array();
  size_t n_gaps = 0, n_backwards = 0;
  for (size_t i = 0; i < dt.size(); ++i) {
    if (dt[i] <= 0) ++n_backwards;
    if (dt[i] > config.gap_factor * med) {
      if (int(gaps.size()) < config.max_listed) gaps.push_back({{"after_index", i}, {"interval_s", dt[i]}});
      ++n_gaps;
    }
  }
  j["gaps"] = n_gaps;
  j["gaps_listed"] = gaps;
  j["non_monotonic"] = n_backwards;
  return j;
}

std::vector<double> stamps_of(const std::vector<io::ImuSample>& s) {
  std::vector<double> t;
  for (const auto& x : s) t.push_back(x.t);
  return t;
}
std::vector<double> stamps_of(const std::vector<io::WheelSample>& s) {
  std::vector<double> t;
  for (const auto& x : s) t.push_back(x.t);
  return t;
}

}  // namespace

nlohmann::json describe(const io::Session& session, const InfoConfig& config) {
  nlohmann::json j;
  j["schema"] = "groundslam.info";
  j["version"] = 1;
  j["session"] = session.dir.string();
  j["kind"] = session.kind == io::SessionKind::kitti ? "kitti" : "native";
  j["name"] = session.meta.name;
  j["scans"] = stream_facts(session.stamps, config);

  // Every scan read once, in parallel: point counts, fields, bad files.
  const size_t n = session.size();
  std::vector<long> points(n, -1), dropped(n, 0);
  std::vector<std::string> errors(n), fields(n);
  Progress progress("reading scans", n);
#pragma omp parallel for schedule(dynamic, 4)
  for (long i = 0; i < long(n); ++i) {
    try {
      io::CloudReadStats stats;
      const PointCloud cloud = io::read_scan(session, size_t(i), &stats);
      points[i] = long(cloud.size());
      dropped[i] = long(stats.nonfinite_dropped);
      if (i == 0) fields[0] = field_names(cloud);
    } catch (const std::exception& e) {
      errors[i] = e.what();
    }
    progress.tick();
  }
  progress.done();
  std::vector<double> good;
  nlohmann::json bad = nlohmann::json::array();
  size_t n_bad = 0, n_dropped = 0;
  for (size_t i = 0; i < n; ++i) {
    n_dropped += size_t(dropped[i]);
    if (points[i] >= 0) {
      good.push_back(double(points[i]));
    } else {
      if (int(bad.size()) < config.max_listed) bad.push_back({{"index", i}, {"error", errors[i]}});
      ++n_bad;
    }
  }
  nlohmann::json pts = {{"nonfinite_dropped", n_dropped}};
  if (!good.empty()) {
    pts["min"] = *std::min_element(good.begin(), good.end());
    pts["median"] = median(good);
    pts["max"] = *std::max_element(good.begin(), good.end());
  }
  j["points_per_scan"] = pts;
  j["fields"] = fields[0];
  j["bad_scans"] = n_bad;
  j["bad_scans_listed"] = bad;

  const auto& lidar = session.meta.lidar;
  j["lidar"] = {{"type", lidar.type},          {"beams", lidar.beams},
                {"columns", lidar.columns},    {"rate_hz", lidar.rate_hz},
                {"point_time", lidar.point_time}, {"deskewed", lidar.deskewed},
                {"max_range_m", lidar.max_range_m}};
  j["imu"] = {{"present", !session.imu_csv.empty()}};
  if (!session.imu_csv.empty()) j["imu"].update(stream_facts(stamps_of(io::read_imu(session.imu_csv)), config));
  j["wheel"] = {{"present", !session.wheel_csv.empty()}};
  if (!session.wheel_csv.empty())
    j["wheel"].update(stream_facts(stamps_of(io::read_wheel(session.wheel_csv)), config));
  j["ground_truth"] = {{"present", !session.ground_truth.empty()}};
  if (!session.ground_truth.empty()) {
    const auto gt = io::read_ground_truth(session);
    double length = 0.0;
    for (size_t i = 1; i < gt.size(); ++i) length += (gt[i].T.translation() - gt[i - 1].T.translation()).norm();
    j["ground_truth"]["poses"] = gt.size();
    j["ground_truth"]["path_length_m"] = length;
    j["ground_truth"]["file"] = session.ground_truth.string();
  }
  nlohmann::json levels = nlohmann::json::array();
  for (const auto& l : session.meta.levels) levels.push_back({{"id", l.id}, {"floor_z_m", l.floor_z_m}});
  j["levels"] = levels;
  return j;
}

std::string to_text(const nlohmann::json& j) {
  std::ostringstream o;
  const auto& s = j["scans"];
  o << "session:      " << j["session"].get<std::string>() << " (" << j["kind"].get<std::string>() << ")\n";
  o << "scans:        " << s["count"].get<size_t>();
  if (s.contains("span_s"))
    o << strf(", %.3f .. %.3f s (%.1f s), %.2f Hz", s["start_s"].get<double>(), s["end_s"].get<double>(),
              s["span_s"].get<double>(), s["rate_hz"].get<double>());
  o << "\n";
  const auto& p = j["points_per_scan"];
  if (p.contains("median"))
    o << strf("points/scan:  min %.0f / median %.0f / max %.0f", p["min"].get<double>(), p["median"].get<double>(),
              p["max"].get<double>());
  if (p["nonfinite_dropped"].get<size_t>() > 0)
    o << strf(" (%zu NaN/Inf points dropped)", p["nonfinite_dropped"].get<size_t>());
  o << "\n";
  o << "fields:       " << j["fields"].get<std::string>() << "\n";
  const auto& l = j["lidar"];
  o << "lidar:        " << l["type"].get<std::string>() << ", " << l["beams"].get<int>() << " beams, "
    << (l["point_time"].get<bool>() ? "per-point time" : "no per-point time")
    << (l["deskewed"].get<bool>() ? ", already motion-compensated" : "") << "\n";
  auto stream = [&](const char* name, const nlohmann::json& x) {
    o << name;
    if (!x["present"].get<bool>()) {
      o << "absent\n";
      return;
    }
    o << x["count"].get<size_t>() << " samples";
    if (x.contains("rate_hz")) o << strf(", %.1f Hz, gaps %zu", x["rate_hz"].get<double>(), x["gaps"].get<size_t>());
    o << "\n";
  };
  stream("imu:          ", j["imu"]);
  stream("wheel:        ", j["wheel"]);
  const auto& g = j["ground_truth"];
  o << "ground truth: ";
  if (g["present"].get<bool>())
    o << g["poses"].get<size_t>() << strf(" poses, path %.1f m\n", g["path_length_m"].get<double>());
  else
    o << "absent\n";
  if (!j["levels"].empty()) o << "levels:       " << j["levels"].size() << "\n";
  if (s.contains("gaps")) {
    o << "scan gaps:    " << s["gaps"].get<size_t>();
    for (const auto& gap : s["gaps_listed"])
      o << strf("  [after scan %zu: %.3f s]", gap["after_index"].get<size_t>(), gap["interval_s"].get<double>());
    o << "\n";
  }
  if (j["bad_scans"].get<size_t>() > 0) {
    o << "bad scans:    " << j["bad_scans"].get<size_t>() << "\n";
    for (const auto& b : j["bad_scans_listed"]) o << "  " << b["error"].get<std::string>() << "\n";
  }
  return o.str();
}

}  // namespace gs::info
