// groundslam-report: one self-contained HTML page (WORK/report/index.html)
// from every stage's qa.json and artifacts under a work dir, with the plots a
// person would rather look at than read, and the figures that cross the
// configured thresholds marked.
//
// What it reads (each section says plainly when its input is absent):
//   WORK/*/qa.json, WORK/*/floor_*.qa.json   every stage's QA (qa.schema.json)
//   WORK/*/trajectory.tum                     every trajectory variant
//   SESSION ground truth (--session)          via io::read_ground_truth
//   WORK/odometry/scans.csv                   per-scan statistics; columns found by
//                                             their header names (see find_column)
//   WORK/evaluate/ate.json                    the ATE table (ate.schema.json)
//   WORK/assemble-map/qa.json (and floor_K.qa.json) quality.rasters, quality.floors
//   WORK/loop-close/loops.json                loops drawn on the key-frame map
//   WORK/loop-close/keyframes_optimized.json  key-frame positions for the loops, else
//   WORK/keyframe-export/keyframes.json       the odometry's
//   WORK/ablation.md                          make ablation's Tables I–IV
//   WORK/ablation/range/odometry/             make ablation's ICP-Odom* (range-based
//     trajectory.tum, scans.csv               sliding map): drawn beside ICP-Odom
//   WORK/ablation/range/evaluate/ate.json     its ATE row
//
// Planned artifact formats the report expects (for the stages not written yet):
//
// quality.rasters in assemble-map's qa.json (or floor_K.qa.json): an array
// (or an object keyed by name) of rasters
//   {"name": "ground_residual_floor_0",      unique, shown as the plot title
//    "kind": "ground_residual" | "side_view" | "top_view",
//                                            ground_residual: signed distance of ground
//                                            points to their floor plane, top view
//                                            (x, y) — the paper's Fig. 1;
//                                            side_view: the floors seen from the side
//                                            (horizontal x, vertical z), e.g. point
//                                            counts or heights — the paper's Fig. 10;
//                                            top_view: the map from above (the site's,
//                                            floor null, is drawn under the loops)
//    "floor": 0,                             optional
//    "unit": "m",                            optional, the colour bar's label
//    "axes": ["x [m]", "z [m]"],             optional axis labels
//    "width": W, "height": H,                cells
//    "x0": -10.0, "y0": -5.0,                world coordinates of the lower-left corner
//                                            (y0 is z0 for a side view) [m]
//    "cell_m": 0.5,                          cell size [m]
//    "values": [W·H numbers or null]}        row-major, row 0 at the bottom (y0):
//                                            cell (col, row) is values[row·W + col] and
//                                            covers x0 + col·cell_m .. +cell_m; null: empty
// quality.floors in assemble-map's qa.json (optional): [{"floor": K,
//   "thickness_m" or "ground_thickness_m": spread of the ground points about the
//   floor plane}]; without
//   it a floor's thickness is the 5–95 % span of its ground_residual raster.
//
// WORK/loop-close/loops.json: {"loops": [{"from_kf": i, "to_kf": j,
//   "accepted": bool, "reason": "text"}]} (a bare array is accepted too).
// WORK/keyframe-export/keyframes.json: {"keyframes": [{"id": i, "scan": s,
//   "stamp": t, "T_world_kf": [tx, ty, tz, qx, qy, qz, qw]}]}.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "pipeline/runtime.hpp"

namespace gs::report {

struct ReportConfig {
  double icp_residual_spike_factor = 3.0;  // a scan's ICP residual above this × the run's median is a spike
  double max_failed_ground_share = 0.2;    // ground fits failed on more than this share of key-frames is marked
  double max_rejected_loop_share = 0.5;    // more than this share of loop candidates rejected is marked
  double max_floor_thickness_m = 0.10;     // a floor whose ground is thicker than this is marked [m]
  double max_bowl_m = 0.01;                // a floor whose bowl metric is larger than this (either sign) keeps a bowl (issue 18's target: ±1 cm) [m]
  // The verdict's thresholds (verdict.hpp): a check past one says the map is not to be trusted.
  double max_odometry_failed_share = 0.05;  // ICP failed on more scans than this share (odometry.max_failed_share's default)
  double max_nis_per_dof = 3.0;             // EKF NIS per dof above this: covariances 3x too small (consistent: 1)
  double max_edge_nees_per_dof = 3.0;       // odometry edges' NEES per dof above this vs ground truth (calibrated: ~1)
  double max_ate_path_share = 0.02;         // final ATE above this share of the path (ICP-Odom drifts ~1 %)
  double max_rejected_prior_share = 0.1;    // tilt priors dropped by associate's check above this share: the EKF disagrees with the LiDAR (an honest one: ~0)
  template <class V>
  void visit(V& v) {
    v("icp_residual_spike_factor", icp_residual_spike_factor,
      "a scan's ICP residual above this x the run's median is a spike");
    v("max_failed_ground_share", max_failed_ground_share,
      "ground fits failed on more than this share of key-frames is marked");
    v("max_rejected_loop_share", max_rejected_loop_share,
      "more than this share of loop candidates rejected is marked");
    v("max_floor_thickness_m", max_floor_thickness_m,
      "a floor whose ground is thicker than this is marked [m]");
    v("max_bowl_m", max_bowl_m,
      "a floor whose bowl metric is larger than this (either sign) keeps a bowl (issue 18's target: 1 cm) [m]");
    v("max_odometry_failed_share", max_odometry_failed_share,
      "verdict: ICP failed on more scans than this share (odometry.max_failed_share's default)");
    v("max_nis_per_dof", max_nis_per_dof,
      "verdict: EKF NIS per dof above this means covariances 3x too small (consistent: 1)");
    v("max_edge_nees_per_dof", max_edge_nees_per_dof,
      "verdict: odometry edges' NEES per dof above this against ground truth (calibrated: ~1)");
    v("max_ate_path_share", max_ate_path_share,
      "verdict: final ATE above this share of the path length (ICP-Odom drifts ~1 %)");
    v("max_rejected_prior_share", max_rejected_prior_share,
      "verdict: more than this share of the deskew EKF's tilt priors dropped by associate's check against the "
      "LiDAR (an honest filter: almost none)");
  }
  // ConfigError when a value is out of range.
  void validate() const;
};

// A CSV file with a header line, every cell read as a number (NaN when it is
// not one). InputError when the file cannot be read or has no header.
struct Csv {
  std::vector<std::string> header;            // as written, trimmed
  std::vector<std::vector<double>> columns;   // columns[c][row]
  size_t rows() const { return columns.empty() ? 0 : columns[0].size(); }
};
Csv read_csv(const std::filesystem::path& path);

// The index of the first column whose lower-cased name equals one of `names`,
// else the first that contains one of `parts`; -1 when none.
int find_column(const Csv& csv, const std::vector<std::string>& names,
                const std::vector<std::string>& parts = {});

// Indices of the values above factor × their median (finite values only;
// none when the median is not positive).
std::vector<size_t> spikes(const std::vector<double>& values, double factor, double* median = nullptr);

// A threshold crossed: shown at the top of the page, beside its stage, and
// kept in the report's qa.json warnings.
struct Flag {
  std::string stage;
  std::string message;
};

// The page for a work dir; `session` may be empty. Every file read is
// recorded with `qa` (inputs), the flags are returned in `flags`.
std::string build_html(const ReportConfig& config, const std::filesystem::path& work,
                       const std::filesystem::path& session, Qa& qa, std::vector<Flag>& flags);

// The stage: writes WORK/report/index.html and fills the report's QA.
void run(const ReportConfig& config, StageContext& ctx, const std::filesystem::path& session);

}  // namespace gs::report
