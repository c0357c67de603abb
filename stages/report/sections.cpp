// The page's sections on the trajectories: the variants drawn from above and
// over time with their errors against the ground truth, the odometry per
// scan (Tables I-II, Fig. 6), the ATE table (Table III) and make ablation's
// tables.
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <map>
#include <sstream>

#include "io/json_artifact.hpp"
#include "pipeline/files.hpp"
#include "stages/report/builder.hpp"
#include "stages/report/html.hpp"

namespace gs::report::internal {

namespace {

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

}  // namespace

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

}  // namespace gs::report::internal
