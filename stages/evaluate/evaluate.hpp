// groundslam-evaluate: trajectory errors against ground truth in the paper's
// columns (Tables III–VI), for every trajectory.tum of a work dir or for two
// trajectory files.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/trajectory.hpp"
#include "pipeline/runtime.hpp"
#include "stages/evaluate/metrics.hpp"
#include "stages/evaluate/tilt.hpp"

namespace gs::evaluate {

struct EvaluateConfig {
  double match_tolerance_s = 0.02;  // TUM poses pair up when their stamps differ by at most this [s]
  std::vector<double> rpe_lengths_m = {100, 200, 300, 400, 500, 600, 700, 800};  // relative error segment lengths (KITTI) [m]
  int rpe_step_frames = 10;         // a relative error segment starts at every N-th matched frame (KITTI: 10)
  template <class V>
  void visit(V& v) {
    v("match_tolerance_s", match_tolerance_s,
      "TUM poses pair up when their stamps differ by at most this [s]");
    v("rpe_lengths_m", rpe_lengths_m, "relative error segment lengths (KITTI) [m]");
    v("rpe_step_frames", rpe_step_frames,
      "a relative error segment starts at every N-th matched frame (KITTI: 10)");
  }
  // ConfigError when a value is out of range.
  void validate() const;
};

// One evaluated trajectory: a row of the table.
struct Row {
  std::string name;              // "ICP-Odom", "Ground-Odom", "Ground-SLAM", else the folder
  std::string folder;            // WORK/<folder>/trajectory.tum; "" in the two-file mode
  std::filesystem::path file;    // the estimate
  size_t estimate_frames = 0;    // poses in the estimate
  size_t reference_frames = 0;   // poses in the reference
  size_t matched_frames = 0;     // pairs compared
  double max_dt_s = 0.0;         // largest stamp difference of a pair [s]
  Ate ate;
  Rpe rpe;
};

struct Evaluation {
  std::filesystem::path reference;  // the ground truth file; empty when there is none
  std::string matching;             // "stamp" | "index"
  double match_tolerance_s = 0.0;
  std::vector<Row> rows;
  TiltEvaluation deskew_tilt;       // the deskew EKF's roll/pitch and 1σ against the truth (when deskew wrote them)
};

// The row name of a work-dir folder (the paper's Table III names).
std::string row_name(const std::string& folder);

// Compares `estimate` with `reference`: by nearest stamp within the config's
// tolerance, or line by line (`by_index`, equal sizes required). InputError
// naming `estimate_file` when nothing matches or the sizes differ.
Row evaluate_trajectory(const io::Trajectory& reference, const io::Trajectory& estimate,
                        const EvaluateConfig& config, bool by_index,
                        const std::filesystem::path& estimate_file);

// Every WORK/*/trajectory.tum (pipeline order first, then by name), except
// the evaluate folder's own.
std::vector<std::filesystem::path> find_trajectories(const std::filesystem::path& work);

// The stage: reads the session's ground truth and every trajectory of the
// work dir, writes WORK/evaluate/ate.json and ate.md. A session without
// ground truth gives an empty evaluation and a warning.
Evaluation run(const EvaluateConfig& config, StageContext& ctx);

// Two files, "tum" (by stamp), "kitti" (line by line) or "auto" (by the
// column count of the first pose line).
Evaluation run_files(const EvaluateConfig& config, const std::filesystem::path& reference,
                     const std::filesystem::path& estimate, const std::string& format);

// "tum" or "kitti" from a file's first pose line; InputError when neither.
std::string detect_format(const std::filesystem::path& file);

// ate.json's document (schema groundslam.ate, version 1).
nlohmann::json to_json(const Evaluation& evaluation);
// The Markdown table laid out as the paper's Table III (3 decimals), then the
// relative errors; cells padded so that it reads as plain text too.
std::string table(const Evaluation& evaluation);

}  // namespace gs::evaluate
