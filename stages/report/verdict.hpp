// The run's verdict: a short list of checks on the stages' own figures, each
// against a threshold of ReportConfig (report.max_* in the config). The
// report's top box shows it, and WORK/report/verdict.txt carries it to
// `make map`'s summary (scripts/show-results), so both say the same thing.
//
//   check                figure (file)                                      threshold
//   odometry failed      ICP not converged / scans           (odometry/qa.json) max_odometry_failed_share
//   EKF consistency      deskew's wheel/NHC NIS per dof      (deskew/qa.json)   max_nis_per_dof
//   edge consistency     odometry edges' NEES per dof, vs ground truth
//                                                            (odometry/qa.json) max_edge_nees_per_dof
//   ground fits          failed ground fits / key-frames     (ground-fit/qa.json) max_failed_ground_share
//   floors               floors found == the session's levels, when session.yaml states them
//                                                            (associate/qa.json)
//   priors rejected      tilt priors dropped by associate's check / priors
//                                                            (associate/qa.json) max_rejected_prior_share
//   loops rejected       rejected / candidates               (loop-close/qa.json) max_rejected_loop_share
//   accuracy             ATE of the final trajectory / path length, with ground truth
//                                                            (evaluate/ate.json) max_ate_path_share
//   stage finished       every chain stage that has a folder has its qa.json
//
// A check whose figure is absent (the stage has not run, no IMU, no ground
// truth) is not listed: the verdict judges what the run produced.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "stages/report/report.hpp"

namespace gs::report {

struct Check {
  std::string stage;   // where the figure comes from
  std::string name;    // "odometry failed", ...
  std::string figure;  // the figure and its threshold, as a sentence
  bool passed = true;
  std::string file;    // the file the figure is read from
};

std::vector<Check> run_checks(const ReportConfig& config, const std::filesystem::path& work,
                              const std::filesystem::path& session);

// Whether a map built by a run with these checks can be trusted.
inline bool trusted(const std::vector<Check>& checks) {
  for (const Check& c : checks)
    if (!c.passed) return false;
  return true;
}

// The head of WORK/report/verdict.txt: "verdict: trusted | not trusted (K of
// N checks failed)", then one line per check: "FAIL|ok <stage>: <name>:
// <figure> [file]". The report stage appends the page's other thresholds
// crossed as "flag <stage>: <message>" lines.
std::string verdict_text(const std::vector<Check>& checks);

}  // namespace gs::report
