#include "stages/report/report.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <ctime>
#include <fstream>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>

#include "io/json_artifact.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"
#include "stages/report/floors.hpp"
#include "stages/report/svg.hpp"
#include "stages/report/verdict.hpp"

namespace gs::report {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// The pipeline's stages in data-flow order (DESIGN.md): the overview lists
// each, run or not.
const std::vector<std::string> kChain = {"deskew",     "odometry",   "keyframe-export",
                                         "ground-fit", "associate",  "optimize",
                                         "loop-close", "assemble-map", "evaluate"};

// make ablation's range-based variant: WORK/ablation/range/<stage>.
const std::string kRangeOdometry = "ablation/range/odometry";

// The paper's names of the trajectory variants (Table III).
std::string variant_name(const std::string& folder) {
  if (folder == kRangeOdometry) return "ICP-Odom* (range-based map)";
  if (folder == "odometry") return "ICP-Odom (odometry)";
  if (folder == "optimize") return "Ground-Odom (optimize)";
  if (folder == "loop-close") return "Ground-SLAM (loop-close)";
  return folder;
}

std::string lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return s;
}

std::string trim(const std::string& s) {
  const size_t a = s.find_first_not_of(" \t\r\"");
  if (a == std::string::npos) return "";
  return s.substr(a, s.find_last_not_of(" \t\r\"") - a + 1);
}

std::string num(double v, int decimals = 3) {
  if (!std::isfinite(v)) return "–";
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

// A count or figure as read from JSON: integers without decimals.
std::string figure(double v) {
  if (std::isfinite(v) && v == std::round(v) && std::abs(v) < 1e15) return num(v, 0);
  return std::abs(v) >= 100 ? num(v, 1) : num(v, 4);
}

std::string bytes(double b) {
  const char* units[] = {"B", "KiB", "MiB", "GiB", "TiB"};
  int u = 0;
  while (b >= 1024.0 && u < 4) b /= 1024.0, ++u;
  return u == 0 ? num(b, 0) + " B" : num(b, 1) + " " + units[u];
}

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return kNaN;
  std::sort(v.begin(), v.end());
  const double i = p * double(v.size() - 1);
  const size_t a = size_t(i);
  const size_t b = std::min(a + 1, v.size() - 1);
  return v[a] + (i - double(a)) * (v[b] - v[a]);
}

struct Stats {
  double mean = kNaN, std = kNaN, max = kNaN;
  size_t n = 0;
};
Stats stats(const std::vector<double>& v) {
  Stats s;
  double sum = 0.0, sum2 = 0.0;
  for (double x : v)
    if (std::isfinite(x)) {
      sum += x, sum2 += x * x, ++s.n;
      s.max = s.n == 1 ? x : std::max(s.max, x);
    }
  if (s.n) {
    s.mean = sum / double(s.n);
    s.std = std::sqrt(std::max(0.0, sum2 / double(s.n) - s.mean * s.mean));
  }
  return s;
}

std::string utc_now() {
  std::time_t now = std::time(nullptr);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%d %H:%M:%S UTC", std::gmtime(&now));
  return buf;
}

// ---- HTML helpers: every text goes through escape(). ----

struct Cell {
  std::string text;
  std::string cls;  // CSS class of the <td>; "" for none
  Cell(std::string t, std::string c = "") : text(std::move(t)), cls(std::move(c)) {}
  Cell(const char* t) : text(t) {}
};

std::string table(const std::vector<std::string>& head, const std::vector<std::vector<Cell>>& rows,
                  const std::string& cls = "") {
  std::string o = "<table" + (cls.empty() ? std::string() : " class=\"" + cls + "\"") + "><thead><tr>";
  for (const auto& h : head) o += "<th>" + escape(h) + "</th>";
  o += "</tr></thead><tbody>\n";
  for (const auto& row : rows) {
    o += "<tr>";
    for (const auto& c : row)
      o += (c.cls.empty() ? "<td>" : "<td class=\"" + c.cls + "\">") + escape(c.text) + "</td>";
    o += "</tr>\n";
  }
  return o + "</tbody></table>\n";
}

std::string note(const std::string& text) { return "<p class=\"note\">" + escape(text) + "</p>\n"; }

std::string figure_html(const std::string& svg, const std::string& caption) {
  return "<figure>" + svg + "<figcaption>" + escape(caption) + "</figcaption></figure>\n";
}

std::string section(const std::string& id, const std::string& title, const std::string& content) {
  return "<section id=\"" + escape(id) + "\"><h2>" + escape(title) + "</h2>\n" + content + "</section>\n";
}

// A JSON value for display, with long arrays (rasters, per-scan lists) elided.
json elide(const json& j) {
  if (j.is_array() && j.size() > 24) return "[… " + std::to_string(j.size()) + " values]";
  if (j.is_array() || j.is_object()) {
    json out = j;
    for (auto it = out.begin(); it != out.end(); ++it) *it = elide(*it);
    return out;
  }
  return j;
}

double number_or(const json& j, const char* key, double fallback) {
  if (!j.is_object()) return fallback;
  const auto it = j.find(key);
  return it != j.end() && it->is_number() ? it->get<double>() : fallback;
}

// The first of `keys` present as a number in the object.
std::optional<double> first_number(const json& obj, const std::vector<std::string>& keys) {
  if (!obj.is_object()) return std::nullopt;
  for (const auto& k : keys) {
    const auto it = obj.find(k);
    if (it != obj.end() && it->is_number()) return it->get<double>();
  }
  return std::nullopt;
}

// ---- What the work dir holds. ----

struct StageQa {
  std::string stage;          // the folder name
  std::optional<int> floor;   // floor_K.qa.json
  fs::path file;
  json doc;                   // null when unreadable
  std::string error;          // why it is unreadable
  std::string label() const {
    return floor ? stage + " (floor " + std::to_string(*floor) + ")" : stage;
  }
  std::string anchor() const {
    return "stage-" + stage + (floor ? "-floor-" + std::to_string(*floor) : "");
  }
};

// Folder order: the chain first, then the others by name.
std::vector<std::string> stage_folders(const fs::path& work) {
  std::vector<std::string> others;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(work, ec)) {
    const std::string name = e.path().filename().string();
    // "ablation" holds make ablation's extra work dirs, not a stage.
    if (!e.is_directory() || name.empty() || name[0] == '.' || name == "report" || name == "ablation") continue;
    if (std::find(kChain.begin(), kChain.end(), name) == kChain.end()) others.push_back(name);
  }
  std::sort(others.begin(), others.end());
  std::vector<std::string> all;
  for (const auto& s : kChain)
    if (fs::is_directory(work / s)) all.push_back(s);
  all.insert(all.end(), others.begin(), others.end());
  return all;
}

class Builder {
 public:
  Builder(const ReportConfig& config, fs::path work, fs::path session, Qa& qa)
      : config_(config), work_(std::move(work)), session_(std::move(session)), qa_(qa) {}

  std::string build(std::vector<Flag>& flags);

 private:
  void load_qa();
  void load_trajectories();
  std::string trajectories_section();
  std::vector<std::string> error_plots(double t0);
  std::string odometry_section();
  std::string accuracy_section();
  std::string rasters_sections(std::string& side_view);
  std::string loops_section();
  std::string ablation_section();
  std::string details_section();
  std::string overview();
  std::string verdict_line() const;

  void flag(const std::string& stage, const std::string& message) {
    flags_.push_back({stage, message});
    qa_.warn(stage + ": " + message);
  }
  void input(const fs::path& path, const std::string& role) {
    std::error_code ec;
    if (fs::exists(path, ec)) qa_.input(path, role);
  }
  std::string rel(const std::string& path) const {
    const fs::path p(path);
    const std::string w = work_.string() + "/";
    return path.rfind(w, 0) == 0 ? "WORK/" + path.substr(w.size()) : p.string();
  }
  const StageQa* find_stage(const std::string& stage) const {
    for (const auto& s : stages_)
      if (s.stage == stage && !s.floor && !s.doc.is_null()) return &s;
    return nullptr;
  }

  const ReportConfig& config_;
  fs::path work_, session_;
  Qa& qa_;
  std::vector<StageQa> stages_;
  std::vector<Flag> flags_;
  std::vector<Check> checks_;  // the verdict (verdict.hpp)
  struct Variant {
    std::string folder, name, colour;
    io::Trajectory poses;
    bool dashed = false;
  };
  std::vector<Variant> variants_;  // ground truth first when present
  std::vector<std::string> trajectory_errors_;
  std::string gt_note_;
  std::optional<Raster> map_top_;  // assemble-map's top view, under the loops
  std::string map_top_unit_;
  int plots_ = 0;
  std::map<std::string, std::string> sections_;  // section → "shown" or why it is skipped
};

void Builder::load_qa() {
  for (const auto& folder : stage_folders(work_)) {
    std::vector<fs::path> files;
    if (fs::exists(work_ / folder / "qa.json")) files.push_back(work_ / folder / "qa.json");
    std::vector<std::pair<int, fs::path>> floors;
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(work_ / folder, ec)) {
      const std::string n = e.path().filename().string();
      int k = -1;
      if (n.rfind("floor_", 0) == 0 && n.size() > 14 && n.substr(n.size() - 8) == ".qa.json") {
        const std::string digits = n.substr(6, n.size() - 14);
        if (std::from_chars(digits.data(), digits.data() + digits.size(), k).ptr ==
                digits.data() + digits.size() && k >= 0)
          floors.push_back({k, e.path()});
      }
    }
    std::sort(floors.begin(), floors.end());
    auto load = [&](const fs::path& file, std::optional<int> floor) {
      StageQa s{folder, floor, file, nullptr, ""};
      try {
        s.doc = io::read_artifact(file, "groundslam.qa", 1);
        input(file, "qa");
      } catch (const std::exception& e) {
        s.doc = nullptr;
        s.error = e.what();
        qa_.warn(std::string("unreadable QA report: ") + e.what());
      }
      stages_.push_back(std::move(s));
    };
    for (const auto& f : files) load(f, std::nullopt);
    for (const auto& [k, f] : floors) load(f, k);
    if (files.empty() && floors.empty())
      stages_.push_back({folder, std::nullopt, work_ / folder / "qa.json", nullptr,
                         "no qa.json: the stage did not finish"});
  }
}

void Builder::load_trajectories() {
  if (session_.empty()) {
    gt_note_ = "No --session given: ground truth is not shown.";
  } else {
    const io::Session session = io::open_session(session_);
    io::Trajectory gt = io::read_ground_truth(session);
    if (gt.empty()) {
      gt_note_ = "The session has no ground truth.";
    } else {
      input(session.ground_truth, "ground truth");
      variants_.push_back({"", "ground truth", "#111827", std::move(gt), true});
    }
  }
  size_t colour = 0;
  std::vector<std::string> folders = stage_folders(work_);
  folders.insert(folders.begin(), kRangeOdometry);  // ICP-Odom*, when make ablation ran
  for (const auto& folder : folders) {
    const fs::path file = work_ / folder / "trajectory.tum";
    if (folder == "evaluate" || !fs::exists(file)) continue;
    try {
      io::Trajectory t = io::read_tum(file);
      input(file, "trajectory");
      if (t.empty()) {
        trajectory_errors_.push_back(rel(file.string()) + ": no poses");
        continue;
      }
      // The paper's variants keep their colours on every plot; others take the rest.
      const std::map<std::string, size_t> fixed = {
          {"odometry", 0}, {"loop-close", 1}, {"optimize", 2}, {kRangeOdometry, 3}};
      const size_t c = fixed.count(folder) ? fixed.at(folder) : 4 + colour++;
      variants_.push_back({folder, variant_name(folder), series_colour(c), std::move(t), false});
    } catch (const std::exception& e) {
      trajectory_errors_.push_back(e.what());
      qa_.warn(std::string("unreadable trajectory: ") + e.what());
    }
  }
}

std::string Builder::trajectories_section() {
  std::string o;
  if (!gt_note_.empty()) o += note(gt_note_);
  for (const auto& e : trajectory_errors_) o += "<p class=\"flag\">" + escape(e) + "</p>\n";
  const bool any_estimate =
      std::any_of(variants_.begin(), variants_.end(), [](const Variant& v) { return !v.folder.empty(); });
  if (!any_estimate)
    o += note("No trajectory yet: no stage has written WORK/<stage>/trajectory.tum (odometry "
              "hasn't run).");
  if (variants_.empty()) {
    sections_["trajectories"] = "skipped: no trajectory";
    return section("trajectories", "Trajectories", o);
  }
  double t0 = std::numeric_limits<double>::infinity();
  for (const auto& v : variants_) t0 = std::min(t0, v.poses.front().stamp);

  Plot top("x [m]", "y [m]", 600, 480), height("time since start [s]", "z [m]", 600, 480);
  top.equal_aspect();
  std::vector<std::vector<Cell>> rows;
  // The ground truth (first) is drawn last, on top of the variants it judges.
  std::vector<const Variant*> drawn;
  for (const auto& v : variants_) drawn.push_back(&v);
  if (variants_.front().folder.empty()) std::rotate(drawn.begin(), drawn.begin() + 1, drawn.end());
  for (const Variant* v : drawn) {
    std::vector<double> x, y, t, z;
    for (const auto& pose : v->poses) {
      const Eigen::Vector3d p = pose.T.translation();
      x.push_back(p.x()), y.push_back(p.y()), z.push_back(p.z());
      t.push_back(pose.stamp - t0);
    }
    const double stroke = v->dashed ? 1.6 : 1.8;
    top.line(x, y, v->colour, v->name, v->dashed, stroke);
    height.line(t, z, v->colour, v->name, v->dashed, stroke);
  }
  {
    const Eigen::Vector3d start = variants_.front().poses.front().T.translation();
    top.scatter({start.x()}, {start.y()}, "#111827", "", 4.0);
  }
  for (const auto& v : variants_) {
    std::vector<double> z;
    double length = 0.0;
    for (size_t i = 0; i < v.poses.size(); ++i) {
      const Eigen::Vector3d p = v.poses[i].T.translation();
      z.push_back(p.z());
      if (i) length += (p - v.poses[i - 1].T.translation()).norm();
    }
    const Eigen::Vector3d end = v.poses.back().T.translation();
    const auto [z_lo, z_hi] = std::minmax_element(z.begin(), z.end());
    rows.push_back({v.name, v.folder.empty() ? "session" : "WORK/" + v.folder + "/trajectory.tum",
                    std::to_string(v.poses.size()), num(v.poses.back().stamp - v.poses.front().stamp, 1),
                    num(length, 1), num(end.x(), 2) + ", " + num(end.y(), 2) + ", " + num(end.z(), 2),
                    num(*z_lo, 2) + " … " + num(*z_hi, 2)});
  }
  o += table({"trajectory", "file", "poses", "duration [s]", "length [m]", "end x, y, z [m]",
              "z range [m]"},
             rows);
  o += "<div class=\"figs\">";
  o += figure_html(top.svg(), "Top view: every trajectory variant, equal scale on both axes; the black dot is the start.");
  o += figure_html(height.svg(),
                   "Height over time: the vertical drift the paper is about (the world frame is the "
                   "first scan's LiDAR frame).");
  plots_ += 2;
  for (const std::string& plot : error_plots(t0)) {
    o += plot;
    ++plots_;
  }
  o += "</div>\n";
  sections_["trajectories"] = "shown";
  return section("trajectories", "Trajectories", o);
}

// Each variant's horizontal and height error against the ground truth over
// time, after evaluate's alignment T_ref_est (ate.json): the residuals behind
// the ATE's trans and trans-z columns, so the drift the table sums up shows
// where it happens. Empty without ground truth.
std::vector<std::string> Builder::error_plots(double t0) {
  if (variants_.empty() || !variants_.front().folder.empty()) return {};  // no ground truth
  const io::Trajectory& gt = variants_.front().poses;
  std::map<std::string, Eigen::Isometry3d> align;  // variant folder → T_ref_est
  auto read_alignments = [&](const fs::path& file, const std::string& prefix) {
    if (!fs::exists(file)) return;
    try {
      const json doc = io::read_artifact(file, "groundslam.ate", 1);
      for (const auto& t : doc.value("trajectories", json::array())) {
        const json a = t.value("alignment", json::object());
        const json tr = a.value("T_ref_est_translation_m", json()), q = a.value("T_ref_est_quaternion_xyzw", json());
        if (!tr.is_array() || tr.size() != 3 || !q.is_array() || q.size() != 4) continue;
        Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
        T.linear() = Eigen::Quaterniond(q[3].get<double>(), q[0].get<double>(), q[1].get<double>(),
                                        q[2].get<double>()).normalized().toRotationMatrix();
        T.translation() = Eigen::Vector3d(tr[0].get<double>(), tr[1].get<double>(), tr[2].get<double>());
        align[prefix + t.value("folder", std::string())] = T;
      }
    } catch (const std::exception&) {
      // the accuracy section shows why the file is unreadable
    }
  };
  read_alignments(work_ / "evaluate" / "ate.json", "");
  read_alignments(work_ / "ablation" / "range" / "evaluate" / "ate.json", "ablation/range/");
  Plot pz("time since start [s]", "z − ground-truth z [m]", 600, 480);
  Plot pxy("time since start [s]", "horizontal error ‖Δxy‖ [m]", 600, 480);
  for (const auto& v : variants_) {
    if (v.folder.empty() || !align.count(v.folder)) continue;
    const Eigen::Isometry3d& T = align.at(v.folder);
    std::vector<double> t, dz, dxy;
    size_t j = 0;
    for (const auto& pose : v.poses) {  // the nearest ground-truth stamp, both sorted
      while (j + 1 < gt.size() && std::abs(gt[j + 1].stamp - pose.stamp) <= std::abs(gt[j].stamp - pose.stamp)) ++j;
      if (std::abs(gt[j].stamp - pose.stamp) > 0.05) continue;
      const Eigen::Vector3d d = T * pose.T.translation() - gt[j].T.translation();
      t.push_back(pose.stamp - t0);
      dz.push_back(d.z());
      dxy.push_back(d.head<2>().norm());
    }
    if (!t.empty()) {
      pxy.line(t, dxy, v.colour, v.name, false, 1.4);
      pz.line(t, dz, v.colour, v.name, false, 1.4);
    }
  }
  if (pz.empty()) return {};
  return {figure_html(pxy.svg(), "Horizontal error over time: the distance in x, y between each variant and "
                                 "the ground truth, after the SE(3) alignment of the ATE."),
          figure_html(pz.svg(), "Height error over time: each variant's z minus the ground truth's, "
                                "after the SE(3) alignment of the ATE (its RMSE is the trans-z column).")};
}

std::string Builder::odometry_section() {
  const std::string title = "Odometry per scan";
  // ICP-Odom's scans.csv, and ICP-Odom*'s when make ablation ran: the
  // paper's Tables I–II and Fig. 6 compare the two sliding-map maintenances.
  struct Run {
    std::string name, colour, rel;
    Csv csv;
    int scan = -1, map = -1, ms = -1, res = -1, used = -1, in = -1, iter = -1;
    double col(int c, size_t i) const { return csv.columns[size_t(c)][i]; }
  };
  std::vector<Run> runs;
  std::string o;
  for (const auto& [folder, name, colour] :
       std::vector<std::array<std::string, 3>>{{"odometry", "ICP-Odom", series_colour(0)},
                                               {kRangeOdometry, "ICP-Odom*", series_colour(3)}}) {
    const fs::path file = work_ / folder / "scans.csv";
    if (!fs::exists(file)) continue;
    Run r{name, colour, "WORK/" + folder + "/scans.csv", {}};
    try {
      r.csv = read_csv(file);
      input(file, "odometry scans");
    } catch (const std::exception& e) {
      qa_.warn(std::string("unreadable scans.csv: ") + e.what());
      o += "<p class=\"flag\">" + escape(e.what()) + "</p>\n";
      continue;
    }
    const Csv& csv = r.csv;
    r.scan = find_column(csv, {"scan", "index", "scan_index", "i"});
    r.map = find_column(csv, {"map_points", "map_size", "sliding_map_points", "map"}, {"map"});
    r.ms = find_column(csv, {"ms", "time_ms", "total_ms", "odometry_ms"}, {"_ms", "ms_"});
    r.res = find_column(csv, {"residual", "residual_m", "rms", "rms_m", "icp_residual"}, {"resid", "rms"});
    r.used = find_column(csv, {"points_used", "used", "inliers"}, {"used", "inlier"});
    r.in = find_column(csv, {"points_in", "points", "input_points"}, {"points_in"});
    r.iter = find_column(csv, {"iterations", "icp_iterations", "iters"}, {"iter"});
    runs.push_back(std::move(r));
  }
  if (runs.empty() || runs.front().name != "ICP-Odom") {
    const bool absent = !fs::exists(work_ / "odometry" / "scans.csv");
    sections_["odometry"] = absent ? "skipped: no scans.csv" : "skipped: unreadable scans.csv";
    if (absent) o += note("The odometry hasn't run: WORK/odometry/scans.csv is absent.");
    return section("odometry", title, o);
  }
  auto scans = [](const Run& r) {
    std::vector<double> scan(r.csv.rows());
    for (size_t i = 0; i < scan.size(); ++i) scan[i] = r.scan >= 0 ? r.col(r.scan, i) : double(i);
    return scan;
  };
  const Run& odo = runs.front();
  const std::string x_label = "scan index";
  const bool both = runs.size() > 1;
  auto label = [&](const Run& r, int c) { return both ? r.name : r.csv.header[size_t(c)]; };

  for (const auto& r : runs)
    o += "<p>" + escape(r.name + ": " + std::to_string(r.csv.rows()) + " scans in " + r.rel + ".") + "</p>\n";

  // Tables I–II of the paper: sliding-map size and time per scan.
  std::vector<std::vector<Cell>> rows;
  for (const auto& r : runs) {
    auto stat_row = [&](int c, const std::string& what, int decimals) {
      if (c < 0) return;
      const Stats s = stats(r.csv.columns[size_t(c)]);
      rows.push_back({Cell(r.name, "name"), Cell(what, "name"), Cell(r.csv.header[size_t(c)], "mono"),
                      num(s.mean, decimals), num(s.std, decimals), num(s.max, decimals)});
    };
    stat_row(r.map, "sliding-map points", 0);
    stat_row(r.ms, "odometry time [ms]", 1);
    stat_row(r.in, "points in", 0);
    stat_row(r.used, "points used", 0);
    stat_row(r.iter, "ICP iterations", 1);
    stat_row(r.res, "ICP residual [m]", 4);
  }
  if (!rows.empty()) o += table({"variant", "per scan", "column", "mean", "std", "max"}, rows, "numeric");

  std::vector<std::string> missing;
  o += "<div class=\"figs\">";
  if (odo.map >= 0) {
    Plot p(x_label, "sliding-map points");
    for (auto it = runs.rbegin(); it != runs.rend(); ++it)
      if (it->map >= 0) p.line(scans(*it), it->csv.columns[size_t(it->map)], it->colour, label(*it, it->map), false, 1.2);
    if (!both && odo.used >= 0)
      p.line(scans(odo), odo.csv.columns[size_t(odo.used)], series_colour(2), odo.csv.header[size_t(odo.used)], false, 1.2);
    o += figure_html(p.svg(), both ? "Size of the sliding map over the run: range-based (ICP-Odom*) "
                                     "and observation-based (ICP-Odom) maintenance, as in the "
                                     "paper's Fig. 6 and Tables I–II."
                                   : "Size of the sliding map over the run (and the points ICP used).");
    ++plots_;
  } else {
    missing.push_back("sliding-map size");
  }
  if (odo.ms >= 0) {
    Plot p(x_label, "odometry time per scan [ms]");
    for (auto it = runs.rbegin(); it != runs.rend(); ++it)
      if (it->ms >= 0) p.line(scans(*it), it->csv.columns[size_t(it->ms)], it->colour, label(*it, it->ms), false, 1.0);
    o += figure_html(p.svg(), std::string("Odometry time per scan") +
                                  (both ? " of both maintenance methods (wall clock)." : "."));
    ++plots_;
  } else {
    missing.push_back("time per scan");
  }
  if (odo.res >= 0) {
    const auto& r = odo.csv.columns[size_t(odo.res)];
    const std::vector<double> scan = scans(odo);
    double median = kNaN;
    const std::vector<size_t> spike = spikes(r, config_.icp_residual_spike_factor, &median);
    const std::string res_name = odo.csv.header[size_t(odo.res)];
    Plot p(x_label, "ICP residual" + std::string(res_name.size() > 2 && res_name.substr(res_name.size() - 2) == "_m" ? " [m]" : ""));
    p.line(scan, r, series_colour(4), res_name, false, 1.0);
    if (std::isfinite(median) && !scan.empty()) {
      const double limit = median * config_.icp_residual_spike_factor;
      p.line({scan.front(), scan.back()}, {limit, limit}, "#9ca3af",
             num(config_.icp_residual_spike_factor, 1) + " × median", true, 1.2);
    }
    std::vector<double> sx, sy;
    for (size_t i : spike) sx.push_back(scan[i]), sy.push_back(r[i]);
    if (!spike.empty()) {
      p.scatter(sx, sy, "#dc2626", "spikes", 3.5);
      std::string list;
      for (size_t k = 0; k < std::min<size_t>(spike.size(), 10); ++k)
        list += (k ? ", " : "") + figure(sx[k]);
      if (spike.size() > 10) list += ", …";
      flag("odometry", std::to_string(spike.size()) + " ICP residual spike" +
                           (spike.size() > 1 ? "s" : "") + " above " +
                           num(config_.icp_residual_spike_factor, 1) + " × the median " +
                           num(median, 4) + " (scan " + list + ")");
    }
    o += figure_html(p.svg(), "ICP residual per scan (ICP-Odom); spikes (above " +
                                  num(config_.icp_residual_spike_factor, 1) +
                                  " × the median) marked in red.");
    ++plots_;
  } else {
    missing.push_back("ICP residual");
  }
  o += "</div>\n";
  if (!missing.empty()) {
    std::string m, have;
    for (const auto& s : missing) m += (m.empty() ? "" : ", ") + s;
    for (const auto& h : odo.csv.header) have += (have.empty() ? "" : ", ") + h;
    o += note("Not in scans.csv: " + m + " (its columns: " + have + ").");
  }
  sections_["odometry"] = "shown";
  return section("odometry", title, o);
}

std::string Builder::accuracy_section() {
  const fs::path file = work_ / "evaluate" / "ate.json";
  const std::string title = "Accuracy (ATE)";
  if (!fs::exists(file)) {
    sections_["accuracy"] = "skipped: no ate.json";
    return section("accuracy", title,
                   note("The evaluation hasn't run: WORK/evaluate/ate.json is absent (it runs when "
                        "the session has ground truth)."));
  }
  json doc;
  try {
    doc = io::read_artifact(file, "groundslam.ate", 1);
    input(file, "ate");
  } catch (const std::exception& e) {
    sections_["accuracy"] = "skipped: unreadable ate.json";
    qa_.warn(std::string("unreadable ate.json: ") + e.what());
    return section("accuracy", title, "<p class=\"flag\">" + escape(e.what()) + "</p>");
  }
  const json& trajectories = doc.value("trajectories", json::array());
  if (doc.value("reference", json()).is_null() || trajectories.empty()) {
    sections_["accuracy"] = "skipped: no ground truth";
    return section("accuracy", title,
                   note("No ATE: the session has no ground truth, or no trajectory was evaluated."));
  }
  static const char* keys[] = {"trans_x_m", "trans_y_m", "trans_z_m", "trans_m",
                               "roll_deg",  "pitch_deg", "yaw_deg",   "rot_deg"};
  std::vector<std::string> head = {"method"};
  const json& columns = doc.value("columns", json::array());
  for (size_t i = 0; i < 8; ++i) {
    std::string h = i < columns.size() && columns[i].is_string() ? columns[i].get<std::string>() : keys[i];
    if (h.find('[') == std::string::npos) h += i < 4 ? " [m]" : " [deg]";
    head.push_back(h);
  }
  head.insert(head.end(), {"matched frames", "RPE [%]", "RPE [deg/m]"});
  // ICP-Odom* (make ablation's range-based odometry) first, as in Table III.
  json all = json::array();
  const fs::path range_file = work_ / "ablation" / "range" / "evaluate" / "ate.json";
  if (fs::exists(range_file)) {
    try {
      const json range = io::read_artifact(range_file, "groundslam.ate", 1);
      for (json t : range.value("trajectories", json::array()))
        if (t.value("folder", std::string()) == "odometry") {
          t["name"] = "ICP-Odom*";
          all.push_back(t);
        }
      input(range_file, "ate (ICP-Odom*)");
    } catch (const std::exception& e) {
      qa_.warn(std::string("unreadable ate.json: ") + e.what());
    }
  }
  for (const auto& t : trajectories) all.push_back(t);
  std::vector<std::vector<Cell>> rows;
  for (const auto& t : all) {
    std::vector<Cell> row = {Cell(t.value("name", std::string("?")), "name")};
    for (const char* k : keys) row.push_back(num(number_or(t, k, kNaN)));
    row.push_back(figure(number_or(t, "matched_frames", kNaN)));
    const json rpe = t.value("rpe", json::object());
    row.push_back(num(number_or(rpe, "trans_pct", kNaN), 2));
    row.push_back(num(number_or(rpe, "rot_deg_per_m", kNaN), 4));
    rows.push_back(std::move(row));
  }
  std::string o = table(head, rows, "numeric");
  o += note("ATE RMSE after an SE(3) alignment over all frames, laid out as the paper's Table III "
            "(trans in m, angles in deg); reference: " + rel(doc["reference"].get<std::string>()) + ".");
  sections_["accuracy"] = "shown";
  return section("accuracy", title, o);
}

// Parses one raster (format in report.hpp); "" or what is wrong.
std::string parse_raster(const json& j, Raster& r) {
  if (!j.is_object()) return "not an object";
  for (const char* k : {"width", "height", "x0", "y0", "cell_m"})
    if (!j.contains(k) || !j[k].is_number()) return std::string("no number '") + k + "'";
  r.width = j["width"].get<int>();
  r.height = j["height"].get<int>();
  r.x0 = j["x0"].get<double>();
  r.y0 = j["y0"].get<double>();
  r.cell = j["cell_m"].get<double>();
  if (r.width <= 0 || r.height <= 0 || !(r.cell > 0)) return "width, height and cell_m must be positive";
  const auto it = j.find("values");
  if (it == j.end() || !it->is_array()) return "no 'values' array";
  if (it->size() != size_t(r.width) * size_t(r.height))
    return "'values' holds " + std::to_string(it->size()) + " cells, width × height is " +
           std::to_string(size_t(r.width) * size_t(r.height));
  r.values.clear();
  for (const auto& v : *it) {
    if (v.is_null()) r.values.push_back(std::nullopt);
    else if (v.is_number() && std::isfinite(v.get<double>())) r.values.push_back(v.get<double>());
    else return "a value that is neither a number nor null";
  }
  return "";
}

std::string Builder::rasters_sections(std::string& side_view) {
  // Rasters from assemble-map's site and per-floor QA, in that order.
  struct Named {
    std::string name, kind, unit, origin;
    std::vector<std::string> axes;
    std::optional<int> floor;
    json raw;
  };
  std::vector<Named> rasters;
  std::map<int, double> thickness;  // quality.floors[].thickness_m
  std::map<int, FloorFlatness> flatness;  // quality.floors[].ground_bowl_m (issue 18)
  bool assembled = false;
  for (const auto& s : stages_) {
    if (s.stage != "assemble-map" || s.doc.is_null()) continue;
    assembled = true;
    const json q = s.doc.value("quality", json::object());
    const json list = q.value("rasters", json());
    auto add = [&](const std::string& key, const json& r) {
      Named n;
      n.name = r.is_object() ? r.value("name", key) : key;
      n.kind = r.is_object() ? r.value("kind", std::string()) : "";
      n.unit = r.is_object() ? r.value("unit", std::string("m")) : "m";
      if (r.is_object() && r.contains("floor") && r["floor"].is_number_integer()) n.floor = r["floor"].get<int>();
      else if (s.floor) n.floor = s.floor;
      if (r.is_object() && r.contains("axes") && r["axes"].is_array())
        for (const auto& a : r["axes"])
          if (a.is_string()) n.axes.push_back(a.get<std::string>());
      n.origin = rel(s.file.string());
      n.raw = r;
      for (const auto& e : rasters)
        if (e.name == n.name && e.floor == n.floor) return;  // the site QA may repeat a floor's raster
      // The site's top view (heights) is the map the loops are drawn on.
      if (n.kind == "top_view" && (!n.floor || !map_top_)) {
        Raster top;
        if (parse_raster(r, top).empty()) map_top_ = std::move(top), map_top_unit_ = n.unit;
      }
      rasters.push_back(std::move(n));
    };
    if (list.is_array())
      for (size_t i = 0; i < list.size(); ++i) add("raster " + std::to_string(i), list[i]);
    else if (list.is_object())
      for (auto it = list.begin(); it != list.end(); ++it) add(it.key(), it.value());
    const json floors = q.value("floors", json::array());
    if (floors.is_array())
      for (const auto& f : floors) {
        const int id = f.contains("floor") && f["floor"].is_number_integer() ? f["floor"].get<int>() : s.floor.value_or(0);
        if (const auto t = first_number(f, {"thickness_m", "ground_thickness_m"})) thickness[id] = *t;
        if (!f.is_object() || !f.contains("bowl")) continue;
        FloorFlatness& b = flatness[id];
        b.bowl_m = first_number(f, {"ground_bowl_m"});
        const json detail = f["bowl"].is_object() ? f["bowl"] : json::object();
        b.near_m = first_number(detail, {"near_m"}).value_or(b.near_m);
        b.far_m = first_number(detail, {"far_m"}).value_or(b.far_m);
      }
  }

  // signed: distances to a plane, white on it; heights: a top view coloured
  // by z; counts: a side view's points per cell on a log scale, so a few
  // dense cells (walls seen edge-on) do not leave the rest black.
  enum class Style { signed_distance, heights, counts };
  // Signed rasters share one colour scale across floors (±m: the largest |2 %| or |98 %| of any).
  auto signed_range = [&](const std::string& kind) {
    std::vector<std::vector<double>> values;
    for (const auto& n : rasters) {
      Raster r;
      if (n.kind != kind || !parse_raster(n.raw, r).empty()) continue;
      values.emplace_back();
      for (const auto& c : r.values)
        if (c) values.back().push_back(*c);
    }
    return shared_signed_range(values);
  };
  auto render = [&](const std::string& kind, Style style, std::string& body) {
    std::string errors;
    body += "<div class=\"figs\">";
    const double signed_m = style == Style::signed_distance ? signed_range(kind) : 0.0;
    for (const auto& n : rasters) {
      if (n.kind != kind) continue;
      if (style == Style::heights && !n.floor) continue;  // the site's is drawn under the loops
      Raster r;
      const std::string error = parse_raster(n.raw, r);
      if (!error.empty()) {
        errors += "<p class=\"flag\">" + escape(n.origin + ": raster '" + n.name + "': " + error) + "</p>\n";
        qa_.warn(n.origin + ": raster '" + n.name + "': " + error);
        continue;
      }
      const bool log_scale = style == Style::counts && n.unit == "points";
      if (log_scale)
        for (auto& c : r.values)
          if (c) *c = std::log10(1.0 + std::max(0.0, *c));
      std::vector<double> v;
      for (const auto& c : r.values)
        if (c) v.push_back(*c);
      double lo = percentile(v, 0.02), hi = percentile(v, 0.98);
      if (log_scale) lo = 0.0, hi = v.empty() ? 1.0 : *std::max_element(v.begin(), v.end());
      if (style == Style::signed_distance) {  // symmetric about zero, so white is on the plane
        lo = -signed_m, hi = signed_m;
        if (n.floor && !thickness.count(*n.floor) && v.size() >= 2)
          thickness[*n.floor] = percentile(v, 0.95) - percentile(v, 0.05);
      }
      const bool from_above = style != Style::counts;
      const std::string xl = n.axes.size() > 0 ? n.axes[0] : "x [m]";
      const std::string yl = n.axes.size() > 1 ? n.axes[1] : from_above ? "y [m]" : "z [m]";
      Plot p(xl, yl, 600, 480);
      p.equal_aspect();
      p.fit_height();
      // A bare unit names its quantity on the colour bar.
      const std::string bar = style == Style::signed_distance && n.unit == "m" ? "distance to the floor plane [m]"
                              : style == Style::heights && n.unit == "m"       ? "height z [m]"
                              : log_scale                                      ? "log10(1 + points per cell)"
                                                                               : n.unit;
      p.raster(r, style == Style::signed_distance ? ColourMap::diverging : ColourMap::viridis, lo, hi, bar);
      const bool named_floor = lower(n.name).find("floor") != std::string::npos;
      body += figure_html(p.svg(), n.name +
                                       (n.floor && !named_floor ? " (floor " + std::to_string(*n.floor) + ")" : "") +
                                       " — " + std::to_string(r.width) + " × " +
                                       std::to_string(r.height) + " cells of " + num(r.cell, 2) +
                                       " m, from " + n.origin + "; grey: no data.");
      ++plots_;
    }
    body += "</div>\n" + errors;
  };
  auto count = [&](const std::string& kind) {
    return std::count_if(rasters.begin(), rasters.end(), [&](const Named& n) { return n.kind == kind; });
  };

  std::string ground;
  if (!assembled) {
    ground = note("The map hasn't been assembled: WORK/assemble-map/qa.json is absent.");
    sections_["ground_residual"] = "skipped: assemble-map hasn't run";
  } else if (!count("ground_residual")) {
    ground = note("assemble-map's qa.json holds no quality.rasters of kind ground_residual.");
    sections_["ground_residual"] = "skipped: no ground_residual raster";
  } else {
    ground += "<p>Distance of the ground points to their floor plane, seen from above (the "
              "paper's Fig. 1): a bowl shows as a ring of one colour around another; a flat "
              "floor is white. One colour scale for every floor: ±" +
              num(signed_range("ground_residual"), 3) + " m.</p>\n";
    const std::string bowl = bowl_sentence(flatness, config_.max_bowl_m);
    if (!bowl.empty()) ground += "<p>" + escape(bowl) + "</p>\n";
    render("ground_residual", Style::signed_distance, ground);
    sections_["ground_residual"] = "shown";
  }
  // Floor thickness: the figure behind "floors with thick ground".
  if (!thickness.empty()) {
    std::vector<std::vector<Cell>> rows;
    const bool with_bowl = !flatness.empty();
    for (const auto& [floor, t] : thickness) {
      const bool thick = t > config_.max_floor_thickness_m;
      rows.push_back({std::to_string(floor), Cell(num(t, 3), thick ? "bad" : "")});
      if (with_bowl) {
        const auto it = flatness.find(floor);
        const std::optional<double> b = it == flatness.end() ? std::nullopt : it->second.bowl_m;
        rows.back().push_back(Cell(b ? num(*b, 3) : "–", b && std::abs(*b) > config_.max_bowl_m ? "bad" : ""));
      }
      if (thick)
        flag("assemble-map", "floor " + std::to_string(floor) + ": ground " + num(t, 3) +
                                 " m thick, above " + num(config_.max_floor_thickness_m, 3) + " m");
    }
    std::vector<std::string> head = {"floor", "ground thickness [m]"};
    if (with_bowl) {
      const FloorFlatness& f = flatness.begin()->second;
      head.push_back("bowl [m] (median residual beyond " + num(f.far_m, 0) + " m of the path − within " +
                     num(f.near_m, 0) + " m)");
    }
    ground += table(head, rows);
  }

  if (!assembled) {
    side_view = note("The map hasn't been assembled: WORK/assemble-map/qa.json is absent.");
    sections_["side_view"] = "skipped: assemble-map hasn't run";
  } else if (!count("side_view")) {
    side_view = note("assemble-map's qa.json holds no quality.rasters of kind side_view.");
    sections_["side_view"] = "skipped: no side_view raster";
  } else {
    side_view = "<p>The floors seen from the side (the paper's Fig. 10): parallel, separate "
                "bands mean the floors are consistent.</p>\n";
    render("side_view", Style::counts, side_view);
    sections_["side_view"] = "shown";
  }
  // Each floor's map from above, coloured by height: the map without a viewer.
  if (assembled && std::any_of(rasters.begin(), rasters.end(),
                               [](const Named& n) { return n.kind == "top_view" && n.floor; })) {
    side_view += "<h3>Each floor's map from above</h3>\n<p>The assembled floor maps seen from above, "
                 "coloured by height: ramps show as gradients, clutter above the floor as bright cells.</p>\n";
    render("top_view", Style::heights, side_view);
  }
  return ground;
}

std::string Builder::loops_section() {
  const std::string title = "Loops";
  const fs::path loops_file = work_ / "loop-close" / "loops.json";
  // The key-frames where the map puts them: loop-close's result, else the odometry's.
  fs::path kf_file = work_ / "loop-close" / "keyframes_optimized.json";
  if (!fs::exists(kf_file)) kf_file = work_ / "keyframe-export" / "keyframes.json";
  if (!fs::exists(loops_file)) {
    sections_["loops"] = "skipped: no loops.json";
    return section("loops", title,
                   note("Loop closure hasn't run: WORK/loop-close/loops.json is absent."));
  }
  json loops, kfs;
  try {
    loops = json::parse(read_file(loops_file));
    input(loops_file, "loops");
  } catch (const std::exception& e) {
    sections_["loops"] = "skipped: unreadable loops.json";
    qa_.warn(rel(loops_file.string()) + ": " + e.what());
    return section("loops", title,
                   "<p class=\"flag\">" + escape(rel(loops_file.string()) + ": " + e.what()) + "</p>");
  }
  // loop-close writes {"candidates": [...]}; {"loops": [...]} and a bare array are read too.
  if (loops.is_object()) loops = loops.contains("candidates") ? loops["candidates"] : loops.value("loops", json::array());
  if (!loops.is_array()) loops = json::array();

  // Key-frame positions.
  std::map<long long, Eigen::Vector3d> position;
  std::vector<Eigen::Vector3d> path;
  std::string o;
  if (!fs::exists(kf_file)) {
    o += note("No key-frames (WORK/loop-close/keyframes_optimized.json, "
              "WORK/keyframe-export/keyframes.json): the loops are listed, not drawn.");
  } else {
    try {
      kfs = json::parse(read_file(kf_file));
      input(kf_file, "keyframes");
      const json list = kfs.is_object() ? kfs.value("keyframes", json::array()) : kfs;
      for (const auto& k : list) {
        if (!k.is_object() || !k.contains("T_world_kf") || !k["T_world_kf"].is_array() ||
            k["T_world_kf"].size() != 7 || !k["T_world_kf"][0].is_number())
          continue;
        const auto& T = k["T_world_kf"];
        const Eigen::Vector3d p(T[0].get<double>(), T[1].get<double>(), T[2].get<double>());
        position[k.value("id", (long long)path.size())] = p;
        path.push_back(p);
      }
    } catch (const std::exception& e) {
      o += "<p class=\"flag\">" + escape(rel(kf_file.string()) + ": " + e.what()) + "</p>\n";
    }
  }

  std::vector<std::array<double, 4>> accepted, rejected;
  std::vector<std::vector<Cell>> rows;
  size_t n_rejected = 0;
  for (const auto& l : loops) {
    if (!l.is_object()) continue;
    const long long a = l.value("from_kf", -1LL), b = l.value("to_kf", -1LL);
    const bool ok = l.value("accepted", false);
    n_rejected += !ok;
    if (position.count(a) && position.count(b)) {
      const auto &pa = position[a], &pb = position[b];
      (ok ? accepted : rejected).push_back({pa.x(), pa.y(), pb.x(), pb.y()});
    }
    if (rows.size() < 200)
      rows.push_back({std::to_string(a), std::to_string(b),
                      Cell(ok ? "accepted" : "rejected", ok ? "good" : "warn"),
                      l.value("reason", std::string())});
  }
  o += "<p>" + escape(std::to_string(loops.size()) + " loop candidates: " +
                      std::to_string(loops.size() - n_rejected) + " accepted, " +
                      std::to_string(n_rejected) + " rejected.") + "</p>\n";
  if (!loops.empty()) {
    const double share = double(n_rejected) / double(loops.size());
    if (share > config_.max_rejected_loop_share)
      flag("loop-close", std::to_string(n_rejected) + " of " + std::to_string(loops.size()) +
                             " loop candidates rejected (" + num(100 * share, 0) + " %, above " +
                             num(100 * config_.max_rejected_loop_share, 0) + " %)");
  }
  if (!path.empty()) {
    Plot p("x [m]", "y [m]", 900, 640);
    p.equal_aspect();
    p.fit_height();
    if (map_top_) {
      std::vector<double> v;
      for (const auto& c : map_top_->values)
        if (c) v.push_back(*c);
      p.raster(*map_top_, ColourMap::grey, percentile(v, 0.02), percentile(v, 0.98),
               "map top view: " + (map_top_unit_ == "m" ? std::string("height [m]") : map_top_unit_));
    }
    std::vector<double> x, y;
    for (const auto& q : path) x.push_back(q.x()), y.push_back(q.y());
    p.line(x, y, "#60a5fa", "key-frame path", false, 1.0);
    // A loop joins nearby places: its ends are marked, so a short one still shows on a big map.
    auto ends = [&](const std::vector<std::array<double, 4>>& segs, const std::string& colour, double radius) {
      std::vector<double> ex, ey;
      for (const auto& e : segs) ex.insert(ex.end(), {e[0], e[2]}), ey.insert(ey.end(), {e[1], e[3]});
      p.scatter(ex, ey, colour, "", radius);
    };
    if (!rejected.empty()) {
      p.segments(rejected, "#dc2626", "rejected (" + std::to_string(rejected.size()) + ")", true, 1.8);
      ends(rejected, "#dc2626", 2.5);
    }
    if (!accepted.empty()) {
      p.segments(accepted, "#15803d", "accepted (" + std::to_string(accepted.size()) + ")", false, 2.6);
      ends(accepted, "#15803d", 3.5);
    }
    o += "<div class=\"figs\">" +
         figure_html(p.svg(), "Loop candidates between key-frames (positions from " + rel(kf_file.string()) +
                                  (map_top_ ? ") over the assembled map seen from above" : ")") +
                                  ": accepted in green, rejected dashed red.") +
         "</div>\n";
    ++plots_;
  }
  if (!rows.empty()) {
    o += "<details><summary>" + escape("loop candidates (" + std::to_string(loops.size()) + ")") +
         "</summary>";
    o += table({"from key-frame", "to key-frame", "decision", "reason"}, rows);
    if (loops.size() > rows.size()) o += note("The first " + std::to_string(rows.size()) + " are listed.");
    o += "</details>\n";
  }
  sections_["loops"] = "shown";
  return section("loops", title, o);
}

// Ground fits failed on more than the set share of key-frames.
std::string Builder::details_section() {
  std::string o;
  for (const auto& s : stages_) {
    o += "<div class=\"card\" id=\"" + escape(s.anchor()) + "\"><h3>" + escape(s.label());
    if (s.doc.is_null()) {
      o += " <span class=\"badge bad\">incomplete</span></h3>" +
           note(s.error.empty() ? "unreadable" : s.error) + "</div>\n";
      continue;
    }
    const json& d = s.doc;
    o += " <span class=\"badge good\">" + escape(d.value("status", std::string("?"))) + "</span></h3>\n";
    const json timing = d.value("timing", json::object());
    const double wall = number_or(timing, "wall_s", kNaN), cpu = number_or(timing, "cpu_s", kNaN);
    o += "<p class=\"meta\">" +
         escape("started " + d.value("started_at", std::string("?")) + " · groundslam " +
                d.value("version_groundslam", std::string("?")) + " · " +
                std::to_string(d.value("threads", 0)) + " threads · config " +
                (d.value("config_file", std::string()).empty() ? std::string("built-in defaults")
                                                                : d["config_file"].get<std::string>())) +
         "</p>\n";
    o += "<p class=\"timing\">" +
         escape("wall " + num(wall, 2) + " s · CPU " + num(cpu, 2) + " s" +
                (wall > 0 ? " (" + num(cpu / wall, 2) + " × wall)" : std::string()) + " · peak RSS " +
                num(number_or(d, "peak_rss_mib", kNaN), 1) + " MiB") +
         "</p>\n";
    // Flags and warnings first: they are what a person looks for.
    for (const auto& f : flags_)
      if (f.stage == s.label())
        o += "<p class=\"flag\">" + escape("threshold: " + f.message) + "</p>\n";
    for (const auto& w : d.value("warnings", json::array()))
      if (w.is_string()) o += "<p class=\"warning\">" + escape(w.get<std::string>()) + "</p>\n";
    o += "<div class=\"cols\">";
    std::vector<std::vector<Cell>> counts;
    const json count_values = d.value("counts", json::object());  // named: items() must not outlive it
    for (const auto& [k, v] : count_values.items())
      if (v.is_number()) counts.push_back({k, Cell(figure(v.get<double>()), "num")});
    o += "<div><h4>counts</h4>" + (counts.empty() ? note("none") : table({"count", "value"}, counts)) + "</div>";
    std::vector<std::vector<Cell>> inputs;
    for (const auto& in : d.value("inputs", json::array()))
      inputs.push_back({in.value("role", std::string()), rel(in.value("path", std::string())),
                        Cell(bytes(number_or(in, "bytes", 0)) +
                                 (in.contains("files") ? " in " + figure(number_or(in, "files", 0)) + " files" : ""),
                             "num"),
                        Cell(in.value("hash", std::string()), "mono")});
    // Long input lists (a file per key-frame) fold away: the first few stay in sight.
    constexpr size_t kShownInputs = 8;
    std::string in_html;
    if (inputs.empty()) {
      in_html = note("none");
    } else if (inputs.size() <= kShownInputs + 2) {
      in_html = table({"role", "path", "size", "hash"}, inputs);
    } else {
      const std::vector<std::vector<Cell>> first(inputs.begin(), inputs.begin() + kShownInputs);
      in_html = table({"role", "path", "size", "hash"}, first) + "<details><summary>" +
                escape("all " + std::to_string(inputs.size()) + " inputs") + "</summary>" +
                table({"role", "path", "size", "hash"}, inputs) + "</details>";
    }
    o += "<div><h4>inputs</h4>" + in_html + "</div>";
    o += "</div>\n";
    std::vector<std::vector<Cell>> outputs;
    for (const auto& out : d.value("outputs", json::array()))
      outputs.push_back({rel(out.value("path", std::string())), Cell(bytes(number_or(out, "bytes", 0)), "num")});
    if (!outputs.empty())
      o += "<details><summary>" + escape("outputs (" + std::to_string(outputs.size()) + ")") +
           "</summary>" + table({"path", "size"}, outputs) + "</details>\n";
    o += "<details><summary>effective config</summary><pre>" +
         escape(d.value("config", json::object()).dump(2)) + "</pre></details>\n";
    const json quality = d.value("quality", json::object());
    if (!quality.empty())
      o += "<details><summary>quality</summary><pre>" + escape(elide(quality).dump(2)) +
           "</pre></details>\n";
    o += "</div>\n";
  }
  if (stages_.empty()) o = note("No stage has run in this work dir yet.");
  return section("stages", "Stage details", o);
}

// The page's first word: can the map be trusted, by the verdict's checks.
std::string Builder::verdict_line() const {
  size_t failed = 0;
  for (const Check& c : checks_) failed += c.passed ? 0 : 1;
  if (checks_.empty())
    return "<p class=\"verdict\">No check of the verdict applies: no stage has written its figures.</p>";
  if (failed == 0)
    return "<p class=\"verdict good\">" +
           escape(strf("The map can be trusted: all %zu checks of the verdict pass.", checks_.size())) + "</p>";
  return "<p class=\"verdict bad\">" +
         escape(strf("Do not trust this map: %zu of %zu checks of the verdict fail (in red below).", failed,
                     checks_.size())) +
         "</p>";
}

std::string Builder::overview() {
  std::vector<std::vector<Cell>> rows;
  auto flags_of = [&](const StageQa& s) {
    return std::count_if(flags_.begin(), flags_.end(),
                         [&](const Flag& f) { return f.stage == s.label(); });
  };
  std::vector<std::string> listed;
  auto row = [&](const StageQa& s) {
    if (s.doc.is_null()) {
      rows.push_back({Cell(s.label(), "name"), Cell("incomplete", "bad"), "–", "–", "–", "–", "–", "–"});
      return;
    }
    const json timing = s.doc.value("timing", json::object());
    const size_t warnings = s.doc.value("warnings", json::array()).size();
    const auto f = flags_of(s);
    rows.push_back({Cell(s.label(), "name"), Cell(s.doc.value("status", std::string("?")), "good"),
                    Cell(num(number_or(timing, "wall_s", kNaN), 2), "num"),
                    Cell(num(number_or(timing, "cpu_s", kNaN), 2), "num"),
                    Cell(num(number_or(s.doc, "peak_rss_mib", kNaN), 1), "num"),
                    Cell(std::to_string(s.doc.value("inputs", json::array()).size()), "num"),
                    Cell(std::to_string(warnings), warnings ? "warn num" : "num"),
                    Cell(std::to_string(f), f ? "bad num" : "num")});
  };
  for (const auto& stage : kChain) {
    bool found = false;
    for (const auto& s : stages_)
      if (s.stage == stage) row(s), found = true;
    if (!found) rows.push_back({Cell(stage, "name"), Cell("not run", "muted"), "", "", "", "", "", ""});
  }
  for (const auto& s : stages_)
    if (std::find(kChain.begin(), kChain.end(), s.stage) == kChain.end()) row(s);
  std::string o;
  if (flags_.empty()) {
    o += "<p class=\"ok-banner\">No figure crosses the report's thresholds.</p>\n";
  } else {
    o += "<div class=\"flags\"><strong>" +
         escape(std::to_string(flags_.size()) + " threshold" + (flags_.size() > 1 ? "s" : "") +
                " crossed") +
         "</strong><ul>";
    for (const auto& f : flags_) o += "<li>" + escape(f.stage + ": " + f.message) + "</li>";
    o += "</ul></div>\n";
  }
  std::vector<std::vector<Cell>> check_rows;
  for (const Check& c : checks_)
    check_rows.push_back({Cell(c.name, "name"), c.stage, Cell(c.passed ? "pass" : "FAIL", c.passed ? "good" : "bad"),
                          c.figure, Cell(rel(c.file), "mono")});
  if (!check_rows.empty()) {
    o += "<h3>Verdict</h3>\n";
    o += table({"check", "stage", "result", "figure and threshold", "from"}, check_rows, "checks");
  }
  o += table({"stage", "status", "wall [s]", "CPU [s]", "peak RSS [MiB]", "inputs", "warnings", "flags"},
             rows, "overview");
  o += note("Thresholds: the verdict's as listed; ICP residual spike above " +
            num(config_.icp_residual_spike_factor, 1) + " × median; ground thicker than " +
            num(config_.max_floor_thickness_m, 3) + " m (report.* in the config).");
  return section("overview", "Overview", o);
}

const char* kStyle = R"CSS(
:root { --fg: #111827; --muted: #6b7280; --line: #e5e7eb; --bg: #f9fafb; }
* { box-sizing: border-box; }
body { margin: 0; font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; color: var(--fg); background: var(--bg); }
header { background: #1f2937; color: #f9fafb; padding: 18px 32px 14px; }
header h1 { margin: 0 0 4px; font-size: 22px; font-weight: 600; }
header p { margin: 0; color: #d1d5db; font-size: 13px; }
nav { background: #fff; border-bottom: 1px solid var(--line); padding: 8px 32px; position: sticky; top: 0; }
nav a { color: #1d4ed8; text-decoration: none; margin-right: 18px; font-size: 13px; }
main { max-width: 1360px; margin: 0 auto; padding: 8px 24px 48px; }
section { background: #fff; border: 1px solid var(--line); border-radius: 8px; padding: 4px 20px 16px; margin: 18px 0; }
h2 { font-size: 18px; font-weight: 600; margin: 14px 0 10px; }
h3 { font-size: 15px; margin: 4px 0 6px; }
h4 { font-size: 13px; margin: 8px 0 4px; color: var(--muted); font-weight: 600; }
table { border-collapse: collapse; margin: 6px 0 10px; font-size: 13px; }
th, td { padding: 4px 10px; border-bottom: 1px solid var(--line); text-align: left; vertical-align: top; }
th { background: #f3f4f6; font-weight: 600; }
tbody tr:nth-child(even) { background: #fafafa; }
table.numeric td:not(.name), td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.mono { font-family: ui-monospace, monospace; font-size: 12px; color: var(--muted); }
td.good { color: #15803d; font-weight: 600; }
td.warn { color: #b45309; font-weight: 600; }
td.bad { color: #b91c1c; font-weight: 700; background: #fef2f2; }
td.muted { color: #9ca3af; }
td.name { font-weight: 600; }
table.paper { color: #6b7280; font-style: italic; }
.note { color: var(--muted); font-style: italic; }
.warning { background: #fffbeb; border-left: 4px solid #f59e0b; padding: 4px 10px; margin: 4px 0; }
.flag { background: #fef2f2; border-left: 4px solid #dc2626; padding: 4px 10px; margin: 4px 0; color: #7f1d1d; }
.flags { background: #fef2f2; border: 1px solid #fecaca; border-radius: 6px; padding: 8px 14px; color: #7f1d1d; }
.flags ul { margin: 4px 0 0; padding-left: 20px; }
header p.verdict { margin-top: 8px; font-size: 15px; font-weight: 600; color: #f9fafb; }
header p.verdict.good { color: #86efac; }
header p.verdict.bad { color: #fca5a5; }
.ok-banner { background: #f0fdf4; border: 1px solid #bbf7d0; border-radius: 6px; padding: 8px 14px; color: #166534; }
.figs { display: flex; flex-wrap: wrap; gap: 16px; }
figure { margin: 6px 0; }
figcaption { color: var(--muted); font-size: 12px; max-width: 600px; margin-top: 2px; }
svg.plot { display: block; background: #fff; }
.card { border: 1px solid var(--line); border-radius: 6px; padding: 8px 14px; margin: 10px 0; }
.badge { font-size: 11px; padding: 1px 8px; border-radius: 10px; vertical-align: middle; margin-left: 6px; }
.badge.good { background: #dcfce7; color: #166534; }
.badge.bad { background: #fee2e2; color: #991b1b; }
.meta { color: var(--muted); font-size: 12px; margin: 0 0 2px; }
.timing { font-size: 13px; margin: 0 0 6px; font-variant-numeric: tabular-nums; }
.cols { display: flex; flex-wrap: wrap; gap: 24px; }
details { margin: 4px 0; }
summary { cursor: pointer; color: #1d4ed8; font-size: 13px; }
pre { background: #f3f4f6; padding: 8px; border-radius: 4px; font-size: 12px; overflow-x: auto; max-height: 360px; }
)CSS";

// WORK/ablation.md (make ablation): its Markdown tables as HTML tables,
// other lines as paragraphs. The paper's Tables I–IV for this session.
std::string Builder::ablation_section() {
  const std::string title = "Ablation (paper Tables I–IV)";
  const fs::path file = work_ / "ablation.md";
  if (!fs::exists(file)) {
    sections_["ablation"] = "skipped: no ablation.md";
    return section("ablation", title, note("Run make ablation SESSION=... WORK=... to compare the paper's four variants."));
  }
  std::string text;
  try {
    text = read_file(file);
  } catch (const std::exception& e) {
    sections_["ablation"] = "skipped: unreadable ablation.md";
    return section("ablation", title, "<p class=\"flag\">" + escape(e.what()) + "</p>");
  }
  std::string o;
  bool in_table = false, header = false, paper = false;
  std::istringstream lines(text);
  for (std::string line; std::getline(lines, line);) {
    if (line.rfind("|", 0) == 0) {
      if (line.find("---") != std::string::npos) continue;  // the header rule
      // The paper's own tables (after a "## ... paper ..." heading) look quoted.
      if (!in_table) o += paper ? "<table class=\"paper numeric\">" : "<table class=\"numeric\">", in_table = header = true;
      o += "<tr>";
      std::istringstream cells(line.substr(1));
      bool first = true;
      for (std::string cell; std::getline(cells, cell, '|'); first = false) {
        const auto b = cell.find_first_not_of(' '), e = cell.find_last_not_of(' ');
        const std::string v = b == std::string::npos ? "" : cell.substr(b, e - b + 1);
        o += (header ? "<th>" : first ? "<td class=\"name\">" : "<td>") + escape(v) + (header ? "</th>" : "</td>");
      }
      o += "</tr>";
      header = false;
      continue;
    }
    if (in_table) o += "</table>", in_table = false;
    if (line.rfind("# ", 0) == 0) continue;  // the page has its own title
    if (line.rfind("## ", 0) == 0) {
      paper = lower(line).find("paper") != std::string::npos;
      o += "<h3>" + escape(line.substr(3)) + "</h3>";
      continue;
    }
    if (!line.empty()) o += "<p>" + escape(line) + "</p>";
  }
  if (in_table) o += "</table>";
  input(file, "ablation");
  sections_["ablation"] = "shown";
  return section("ablation", title, o);
}

std::string Builder::build(std::vector<Flag>& flags) {
  load_qa();
  load_trajectories();
  checks_ = run_checks(config_, work_, session_);
  for (const Check& c : checks_)
    if (!c.passed) flag(c.stage, c.name + ": " + c.figure);
  // Sections that raise flags come before the overview that lists them.
  const std::string trajectories = trajectories_section();
  const std::string odometry = odometry_section();
  const std::string accuracy = accuracy_section();
  const std::string ablation = ablation_section();
  std::string side_view;
  const std::string ground = section("ground", "Ground residual map", rasters_sections(side_view));
  const std::string floors = section("floors", "Floors: side views, and each floor from above", side_view);
  const std::string loops = loops_section();
  const std::string details = details_section();
  const std::string head = overview();

  std::string html = "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n";
  html += "<title>" + escape("groundslam report — " + work_.filename().string()) + "</title>\n";
  html += "<style>" + std::string(kStyle) + "</style>\n</head>\n<body>\n";
  html += "<header><h1>groundslam report</h1><p>" +
          escape("work dir " + work_.string() +
                 (session_.empty() ? std::string() : " · session " + session_.string()) +
                 " · generated " + utc_now()) +
          "</p>" + verdict_line() + "</header>\n";
  html += "<nav>";
  for (const auto& [id, label] :
       std::vector<std::pair<std::string, std::string>>{{"overview", "Overview"},
                                                        {"trajectories", "Trajectories"},
                                                        {"odometry", "Odometry"},
                                                        {"accuracy", "Accuracy"},
                                                        {"ablation", "Ablation"},
                                                        {"ground", "Ground residual"},
                                                        {"floors", "Floors"},
                                                        {"loops", "Loops"},
                                                        {"stages", "Stage details"}})
    html += "<a href=\"#" + id + "\">" + escape(label) + "</a>";
  html += "</nav>\n<main>\n";
  html += head + trajectories + odometry + accuracy + ablation + ground + floors + loops + details;
  html += "</main>\n</body>\n</html>\n";

  qa_.count("stages", double(std::count_if(stages_.begin(), stages_.end(),
                                           [](const StageQa& s) { return !s.doc.is_null(); })));
  qa_.count("trajectories", double(variants_.size()));
  qa_.count("plots", plots_);
  qa_.count("flags", double(flags_.size()));
  json f = json::array();
  for (const auto& x : flags_) f.push_back({{"stage", x.stage}, {"message", x.message}});
  qa_.quality()["flags"] = f;
  qa_.quality()["sections"] = sections_;
  json checks = json::array();
  for (const Check& c : checks_)
    checks.push_back({{"stage", c.stage}, {"check", c.name}, {"passed", c.passed}, {"figure", c.figure}, {"file", c.file}});
  qa_.quality()["checks"] = checks;
  qa_.quality()["trusted"] = trusted(checks_);
  flags = flags_;
  return html;
}

}  // namespace

void ReportConfig::validate() const {
  if (!(icp_residual_spike_factor > 1.0))
    throw ConfigError("report.icp_residual_spike_factor must be above 1");
  if (!(max_failed_ground_share >= 0.0 && max_failed_ground_share <= 1.0))
    throw ConfigError("report.max_failed_ground_share must be in [0, 1]");
  if (!(max_rejected_loop_share >= 0.0 && max_rejected_loop_share <= 1.0))
    throw ConfigError("report.max_rejected_loop_share must be in [0, 1]");
  if (!(max_floor_thickness_m > 0.0)) throw ConfigError("report.max_floor_thickness_m must be positive");
  if (!(max_bowl_m > 0.0)) throw ConfigError("report.max_bowl_m must be positive");
  if (!(max_odometry_failed_share >= 0.0 && max_odometry_failed_share <= 1.0))
    throw ConfigError("report.max_odometry_failed_share must be in [0, 1]");
  if (!(max_nis_per_dof > 0.0)) throw ConfigError("report.max_nis_per_dof must be positive");
  if (!(max_edge_nees_per_dof > 0.0)) throw ConfigError("report.max_edge_nees_per_dof must be positive");
  if (!(max_ate_path_share > 0.0)) throw ConfigError("report.max_ate_path_share must be positive");
  if (!(max_rejected_prior_share >= 0.0 && max_rejected_prior_share <= 1.0))
    throw ConfigError("report.max_rejected_prior_share must be in [0, 1]");
}

Csv read_csv(const fs::path& path) {
  std::istringstream in(read_file(path));
  std::string line;
  Csv csv;
  auto split = [](const std::string& l) {
    std::vector<std::string> out;
    std::string cell;
    std::istringstream s(l);
    while (std::getline(s, cell, ',')) out.push_back(trim(cell));
    if (!l.empty() && l.back() == ',') out.push_back("");
    return out;
  };
  while (std::getline(in, line)) {
    if (trim(line).empty()) continue;
    if (csv.header.empty()) {
      std::string h = line;
      if (!h.empty() && h[0] == '#') h.erase(0, 1);  // "# scan,stamp,..." headers too
      csv.header = split(h);
      csv.columns.resize(csv.header.size());
      continue;
    }
    if (line[0] == '#') continue;
    const auto cells = split(line);
    for (size_t c = 0; c < csv.header.size(); ++c) {
      double v = kNaN;
      if (c < cells.size()) {
        const std::string& s = cells[c];
        const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
        if (r.ec != std::errc() || r.ptr != s.data() + s.size()) v = kNaN;
      }
      csv.columns[c].push_back(v);
    }
  }
  if (csv.header.empty()) throw InputError(path, "empty: no header line");
  return csv;
}

int find_column(const Csv& csv, const std::vector<std::string>& names, const std::vector<std::string>& parts) {
  for (const auto& n : names)
    for (size_t c = 0; c < csv.header.size(); ++c)
      if (lower(csv.header[c]) == n) return int(c);
  for (const auto& p : parts)
    for (size_t c = 0; c < csv.header.size(); ++c)
      if (lower(csv.header[c]).find(p) != std::string::npos) return int(c);
  return -1;
}

std::vector<size_t> spikes(const std::vector<double>& values, double factor, double* median) {
  std::vector<double> finite;
  for (double v : values)
    if (std::isfinite(v)) finite.push_back(v);
  const double m = percentile(finite, 0.5);
  if (median) *median = m;
  std::vector<size_t> out;
  if (!(m > 0)) return out;
  for (size_t i = 0; i < values.size(); ++i)
    if (std::isfinite(values[i]) && values[i] > factor * m) out.push_back(i);
  return out;
}

std::string build_html(const ReportConfig& config, const fs::path& work, const fs::path& session,
                       Qa& qa, std::vector<Flag>& flags) {
  return Builder(config, work, session, qa).build(flags);
}

void run(const ReportConfig& config, StageContext& ctx, const fs::path& session) {
  config.validate();
  std::vector<Flag> flags;
  const fs::path s = session.empty() ? fs::path() : fs::absolute(session).lexically_normal();
  const std::string html = build_html(config, ctx.work, s, ctx.qa, flags);
  const fs::path out = ctx.out / "index.html";
  write_file_atomic(out, html);
  ctx.qa.output(out);
  // The verdict for make map's summary: the same checks as the page's, then
  // the page's other thresholds crossed ("flag" lines: worth a look, not a verdict).
  const std::vector<Check> checks = run_checks(config, ctx.work, s);
  std::string text = verdict_text(checks);
  for (const Flag& f : flags) {
    const bool from_check = std::any_of(checks.begin(), checks.end(), [&](const Check& c) {
      return !c.passed && f.stage == c.stage && f.message == c.name + ": " + c.figure;
    });
    if (!from_check) text += "flag " + f.stage + ": " + f.message + "\n";
  }
  const fs::path verdict = ctx.out / "verdict.txt";
  write_file_atomic(verdict, text);
  ctx.qa.output(verdict);
}

}  // namespace gs::report
