// WORK/associate/tilt_check.json (schema groundslam.tilt_check, version 1,
// output_schema/tilt_check.schema.json): associate's verdict on each tilt
// prior of the deskew EKF (io/deskew_tilt.hpp), checked against the LiDAR
// before any stage uses it. Associate's levelling and optimize's priors
// both apply it (apply_tilt_check), so the two stages cannot disagree.
//
//   {"schema": "groundslam.tilt_check", "version": 1, "checked", "trusted",
//    "threshold_chi2", "max_inflation", "run_windows", "run_chi2", "run_threshold_chi2",
//    "shared_fits", "shared_offset_deg", "shared_sigma_deg",
//    "priors", "passed", "inflated", "dropped",
//    "keyframes": [{"id", "verdict": "pass|inflated|dropped", "sigma_scale",
//                   "reason", "chi2_relative", "chi2_absolute", "level_fits"}]}
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "pipeline/pose_graph.hpp"

namespace gs::io {

struct TiltVerdict {
  int keyframe = 0;
  std::string verdict = "pass";  // pass | inflated | dropped
  double sigma_scale = 1.0;      // the prior enters with its σ times this (1 when passed)
  // Why: "" (passed), "relative" (its tilt change against the odometry's),
  // "absolute" (its tilt against the level floors' fitted normals), "not
  // trusted" (the run's test against the level floors failed, or too many
  // priors of the run dropped), "unchecked" (check off).
  std::string reason;
  double chi2_relative = -1.0;  // the window's statistic (2 dof) at scale 1, -1 when not tested
  double chi2_absolute = -1.0;  // likewise
  int level_fits = 0;           // level-floor ground fits in the absolute window
};

struct TiltCheck {
  bool checked = true;   // false: associate.tilt_check off, every prior passes unchecked
  bool trusted = true;   // false: the EKF is not trusted at all, every prior dropped (the paper's graph)
  double threshold_chi2 = 0.0;  // χ²₂ at the check's probability
  double max_inflation = 1.0;   // a prior needing a larger σ scale is dropped
  // The run's test of the EKF's claimed σ: the absolute windows of disjoint
  // key-frame blocks, their d² summed (χ² with 2 run_windows dof).
  int run_windows = 0;             // blocks with level-floor fits (0: no run test)
  double run_chi2 = -1.0;          // Σ d² at the claimed σ, -1 when not tested
  double run_threshold_chi2 = -1.0;  // χ²_{2·run_windows} at the check's probability, -1 when not tested
  // The error the priors share: the angle between the EKF's up and the
  // level floors' fitted normals averaged over the run (tilt_check.hpp), and
  // the σ every prior gets added in quadrature for it.
  int shared_fits = 0;              // level-floor fits averaged
  double shared_offset_deg = 0.0;   // |mean residual| over them [deg]
  double shared_sigma_deg = 0.0;    // added in quadrature to every prior's σ (0: none) [deg]
  std::vector<TiltVerdict> keyframes;  // one per key-frame with a prior, in key-frame order
  int count(const std::string& verdict) const;
};

nlohmann::json tilt_check_json(const TiltCheck& check);  // without schema and version
void write_tilt_check(const std::filesystem::path& file, const TiltCheck& check);
TiltCheck read_tilt_check(const std::filesystem::path& file);  // InputError naming the file

// The priors the verdict lets in: passed ones as they are, inflated ones
// with σ × sigma_scale, both with shared_sigma_deg added in quadrature;
// dropped ones and key-frames without a verdict are left out.
std::vector<pose_graph::TiltObservation> apply_tilt_check(const std::vector<pose_graph::TiltObservation>& priors,
                                                          const TiltCheck& check);

}  // namespace gs::io
