// Reading the work dir: every stage's QA, the trajectory variants (and the
// session's ground truth), and the CSV reader of scans.csv.
#include <algorithm>
#include <charconv>
#include <cmath>
#include <sstream>

#include "io/json_artifact.hpp"
#include "io/session.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "stages/report/builder.hpp"
#include "stages/report/html.hpp"

namespace gs::report {
namespace fs = std::filesystem;

namespace internal {

// The pipeline's stages in data-flow order (DESIGN.md): the overview lists
// each, run or not.
const std::vector<std::string> kChain = {"deskew",     "odometry",   "keyframe-export",
                                         "ground-fit", "associate",  "optimize",
                                         "loop-close", "assemble-map", "evaluate"};

// make ablation's range-based variant: WORK/ablation/range/<stage>.
const std::string kRangeOdometry = "ablation/range/odometry";

namespace {

// The paper's names of the trajectory variants (Table III).
std::string variant_name(const std::string& folder) {
  if (folder == kRangeOdometry) return "ICP-Odom* (range-based map)";
  if (folder == "odometry") return "ICP-Odom (odometry)";
  if (folder == "optimize") return "Ground-Odom (optimize)";
  if (folder == "loop-close") return "Ground-SLAM (loop-close)";
  return folder;
}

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

}  // namespace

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

}  // namespace internal

namespace {

using internal::kNaN;
using internal::lower;
using internal::percentile;

std::string trim(const std::string& s) {
  const size_t a = s.find_first_not_of(" \t\r\"");
  if (a == std::string::npos) return "";
  return s.substr(a, s.find_last_not_of(" \t\r\"") - a + 1);
}

}  // namespace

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

}  // namespace gs::report
