// The report's page builder: what the work dir holds (every stage's QA, the
// trajectories) and one method per section of the page. Internal to the
// report stage; its methods are defined by responsibility in
//   load.cpp          reading the work dir's artifacts (QA, trajectories)
//   sections.cpp      trajectories, odometry, accuracy and ablation sections
//   map_sections.cpp  the assembled map's rasters (floors) and the loops over it
//   report.cpp        the stage details, the overview with the verdict, the page
#pragma once

#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "io/trajectory.hpp"
#include "pipeline/runtime.hpp"
#include "stages/report/report.hpp"
#include "stages/report/svg.hpp"
#include "stages/report/verdict.hpp"

namespace gs::report::internal {
namespace fs = std::filesystem;
using nlohmann::json;

// The pipeline's stages in data-flow order (DESIGN.md): the overview lists
// each, run or not.
extern const std::vector<std::string> kChain;

// make ablation's range-based variant: WORK/ablation/range/<stage>.
extern const std::string kRangeOdometry;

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

}  // namespace gs::report::internal
