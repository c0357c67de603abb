#include "stages/report/verdict.hpp"

#include <nlohmann/json.hpp>
#include <optional>

#include "io/session.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"

namespace gs::report {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const char* const kChainStages[] = {"deskew",   "odometry",   "keyframe-export", "ground-fit",   "associate",
                                    "optimize", "loop-close", "assemble-map",    "evaluate"};

// A JSON file, or null when absent or unreadable (the report's sections say why).
json read_json(const fs::path& file) {
  std::error_code ec;
  if (!fs::exists(file, ec)) return nullptr;
  try {
    return json::parse(read_file(file));
  } catch (const std::exception&) {
    return nullptr;
  }
}

std::optional<double> number_at(const json& doc, std::initializer_list<const char*> path) {
  const json* j = &doc;
  for (const char* key : path) {
    if (!j->is_object() || !j->contains(key)) return std::nullopt;
    j = &(*j)[key];
  }
  if (!j->is_number()) return std::nullopt;
  return j->get<double>();
}

std::string pct(double share) { return strf("%.1f %%", 100.0 * share); }

// The levels session.yaml states (0 when it states none, or is not native).
size_t stated_levels(const fs::path& session) {
  if (session.empty() || !fs::exists(session / "session.yaml")) return 0;
  try {
    return io::read_session_meta(session / "session.yaml").levels.size();
  } catch (const std::exception&) {
    return 0;  // the stages have already refused a bad session.yaml
  }
}

}  // namespace

std::vector<Check> run_checks(const ReportConfig& config, const fs::path& work, const fs::path& session) {
  std::vector<Check> checks;
  auto qa_of = [&](const std::string& stage) { return read_json(work / stage / "qa.json"); };
  auto add = [&](const std::string& stage, const std::string& name, const std::string& figure, bool passed,
                 const fs::path& file) { checks.push_back({stage, name, figure, passed, file.string()}); };

  for (const char* stage : kChainStages) {
    std::error_code ec;
    if (fs::is_directory(work / stage, ec) && !fs::exists(work / stage / "qa.json", ec))
      add(stage, "stage finished", "no qa.json: the stage failed or was stopped", false, work / stage);
  }

  if (const json odo = qa_of("odometry"); !odo.is_null()) {
    const fs::path file = work / "odometry" / "qa.json";
    const auto scans = number_at(odo, {"counts", "scans"});
    const auto failed = number_at(odo, {"counts", "not_converged_scans"});
    if (scans && failed && *scans > 1) {
      const double share = *failed / (*scans - 1);
      add("odometry", "odometry failed",
          strf("ICP failed on %.0f of %.0f scans (%s; at most %s, report.max_odometry_failed_share)", *failed,
               *scans - 1, pct(share).c_str(), pct(config.max_odometry_failed_share).c_str()),
          share <= config.max_odometry_failed_share, file);
    }
    if (const auto nees = number_at(odo, {"quality", "nees", "mean_per_dof"}))
      add("odometry", "edge consistency",
          strf("NEES per dof of the odometry edges against the ground truth %.2f (at most %.1f, "
               "report.max_edge_nees_per_dof; 1 when the covariances are right)",
               *nees, config.max_edge_nees_per_dof),
          *nees <= config.max_edge_nees_per_dof, file);
  }

  if (const json dsk = qa_of("deskew"); !dsk.is_null()) {
    const auto nis = number_at(dsk, {"quality", "nis_mean_per_dof"});
    if (nis && *nis > 0)
      add("deskew", "EKF consistency",
          strf("NIS per dof of the EKF's velocity updates %.2f (at most %.1f, report.max_nis_per_dof; 1 when "
               "the filter is consistent)",
               *nis, config.max_nis_per_dof),
          *nis <= config.max_nis_per_dof, work / "deskew" / "qa.json");
    // The EKF scales its noise from a running NIS (issue 16): at its bound,
    // the noise model could not be made to fit and the filter's σ are too small.
    const auto scale = number_at(dsk, {"quality", "noise_scale", "max"});
    const auto bound = number_at(dsk, {"quality", "noise_scale", "bound"});
    if (scale && bound)
      add("deskew", "EKF noise model",
          strf("the EKF scaled its noise up to %.1fx to fit the sensors (below its bound %.0fx, "
               "deskew.noise_scale_max; 1 when the configured noise fits)",
               *scale, *bound),
          *scale < *bound, work / "deskew" / "qa.json");
  }

  if (const json gf = qa_of("ground-fit"); !gf.is_null()) {
    auto rejected = number_at(gf, {"counts", "rejected"});  // key-frames without a ground fit
    if (!rejected) rejected = number_at(gf, {"counts", "failed"});
    const auto keyframes = number_at(gf, {"counts", "keyframes"});
    if (rejected && keyframes && *keyframes > 0) {
      const double share = *rejected / *keyframes;
      add("ground-fit", "ground fits",
          strf("no ground fit on %.0f of %.0f key-frames (%s; at most %s, report.max_failed_ground_share)",
               *rejected, *keyframes, pct(share).c_str(), pct(config.max_failed_ground_share).c_str()),
          share <= config.max_failed_ground_share, work / "ground-fit" / "qa.json");
    }
  }

  if (const json as = qa_of("associate"); !as.is_null()) {
    const size_t levels = stated_levels(session);
    const auto floors = number_at(as, {"counts", "floors"});
    if (levels > 0 && floors)
      add("associate", "floors",
          strf("%.0f floor(s) found, the session states %zu level(s)", *floors, levels),
          size_t(*floors) == levels, work / "associate" / "qa.json");
    // The tilt priors associate's check dropped (stages/associate/tilt_check.hpp).
    const auto priors = number_at(as, {"quality", "tilt_check", "priors"});
    const auto dropped = number_at(as, {"quality", "tilt_check", "dropped"});
    if (priors && dropped && *priors > 0) {
      const double share = *dropped / *priors;
      add("associate", "priors rejected",
          strf("%.0f of %.0f tilt priors of the deskew EKF dropped by the check against the LiDAR (%s; at most %s, "
               "report.max_rejected_prior_share)",
               *dropped, *priors, pct(share).c_str(), pct(config.max_rejected_prior_share).c_str()),
          share <= config.max_rejected_prior_share, work / "associate" / "qa.json");
    }
  }

  if (const json lc = qa_of("loop-close"); !lc.is_null()) {
    const auto candidates = number_at(lc, {"counts", "candidates"});
    const auto rejected = number_at(lc, {"counts", "rejected"});
    if (candidates && rejected && *candidates > 0) {
      const double share = *rejected / *candidates;
      add("loop-close", "loops rejected",
          strf("%.0f of %.0f loop candidates rejected (%s; at most %s, report.max_rejected_loop_share)", *rejected,
               *candidates, pct(share).c_str(), pct(config.max_rejected_loop_share).c_str()),
          share <= config.max_rejected_loop_share, work / "loop-close" / "qa.json");
    }
  }

  // The final trajectory's ATE against the path the ground truth drives.
  const fs::path ate_file = work / "evaluate" / "ate.json";
  if (const json ate = read_json(ate_file); !ate.is_null() && ate.contains("trajectories")) {
    const json* final_row = nullptr;
    int rank = -1;
    for (const json& t : ate["trajectories"]) {
      const std::string folder = t.value("folder", std::string());
      const int r = folder == "loop-close" ? 3 : folder == "optimize" ? 2 : folder == "odometry" ? 1 : -1;
      if (r > rank) rank = r, final_row = &t;
    }
    if (final_row) {
      const auto trans = number_at(*final_row, {"trans_m"});
      const auto path = number_at(*final_row, {"rpe", "path_length_m"});
      if (trans && path && *path > 0) {
        const double share = *trans / *path;
        add("evaluate", "accuracy",
            strf("%s: ATE %.3f m on a %.1f m path (%.2f %%; at most %s, report.max_ate_path_share)",
                 final_row->value("name", std::string("final")).c_str(), *trans, *path, 100.0 * share,
                 pct(config.max_ate_path_share).c_str()),
            share <= config.max_ate_path_share, ate_file);
      }
    }
  }
  return checks;
}

std::string verdict_text(const std::vector<Check>& checks) {
  size_t failed = 0;
  for (const Check& c : checks) failed += c.passed ? 0 : 1;
  std::string o = failed ? strf("verdict: not trusted (%zu of %zu checks failed)\n", failed, checks.size())
                         : strf("verdict: trusted (%zu checks passed)\n", checks.size());
  for (const Check& c : checks)
    o += (c.passed ? "ok   " : "FAIL ") + c.stage + ": " + c.name + ": " + c.figure + " [" + c.file + "]\n";
  return o;
}

}  // namespace gs::report
