// groundslam-odometry as a stage: the artifacts of run_odometry() and the
// QA (counts, Tables I–II, flags, compensation, NEES, the unreliable check).
#include "stages/odometry/odometry.hpp"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <map>
#include <numeric>
#include <sstream>

#include <Eigen/Dense>

#include "io/json_artifact.hpp"
#include "io/point_time.hpp"
#include "io/scan_reader.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"

namespace gs::odometry {
namespace fs = std::filesystem;

namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

struct Summary {
  double mean = 0, std = 0, max = 0, median = 0, p95 = 0;
};

Summary summarize(std::vector<double> v) {
  Summary s;
  if (v.empty()) return s;
  const double n = double(v.size());
  s.mean = std::accumulate(v.begin(), v.end(), 0.0) / n;
  double ss = 0;
  for (double x : v) ss += (x - s.mean) * (x - s.mean);
  s.std = std::sqrt(ss / n);
  std::sort(v.begin(), v.end());
  s.max = v.back();
  s.median = v[v.size() / 2];
  s.p95 = v[std::min(v.size() - 1, size_t(std::ceil(0.95 * n)) - 1)];
  return s;
}

nlohmann::json summary_json(const Summary& s, bool with_quantiles) {
  nlohmann::json j = {{"mean", s.mean}, {"std", s.std}, {"max", s.max}};
  if (with_quantiles) {
    j["median"] = s.median;
    j["p95"] = s.p95;
  }
  return j;
}

}  // namespace

namespace {

// Ground truth matched to the scans by stamp (within 0.02 s, as evaluate), one
// pose per scan; empty when any scan has no match.
io::Trajectory truth_per_scan(const io::Session& session) {
  const io::Trajectory gt = io::read_ground_truth(session);
  if (gt.empty()) return {};
  io::Trajectory out;
  out.reserve(session.size());
  size_t j = 0;
  for (double s : session.stamps) {
    while (j + 1 < gt.size() && std::abs(gt[j + 1].stamp - s) <= std::abs(gt[j].stamp - s)) ++j;
    if (std::abs(gt[j].stamp - s) > 0.02) return {};
    out.push_back(gt[j]);
  }
  return out;
}

// [tx, ty, tz, qx, qy, qz, qw], as a TUM line.
nlohmann::json pose_json(const Eigen::Isometry3d& T) {
  const Eigen::Quaterniond q(T.linear());
  const Eigen::Vector3d t = T.translation();
  return nlohmann::json::array({t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w()});
}

void write_edges(const fs::path& file, const std::vector<Edge>& edges) {
  nlohmann::json doc;
  doc["frame"] = "T_from_to maps points of scan `to`'s LiDAR frame into scan `from`'s; cov is the "
                 "covariance of its right perturbation [omega, v] (rad, m), row-major 6x6";
  nlohmann::json list = nlohmann::json::array();
  for (const Edge& e : edges) {
    nlohmann::json j;
    j["from"] = e.from;
    j["to"] = e.to;
    j["T_from_to"] = pose_json(e.T_from_to);
    std::vector<double> cov(36);
    for (int r = 0; r < 6; ++r)
      for (int c = 0; c < 6; ++c) cov[size_t(6 * r + c)] = e.covariance(r, c);
    j["cov"] = cov;
    list.push_back(std::move(j));
  }
  doc["edges"] = std::move(list);
  io::write_artifact(file, std::move(doc), "groundslam.odometry_edges", 1);
}

void write_scans_csv(const fs::path& file, const std::vector<ScanStats>& scans) {
  std::ostringstream out;
  out << "scan,stamp,points_in,points_used,map_points,iterations,residual_m,inliers,overlap,"
         "sigma_pos_m,ms,converged,flag,ms_read,ms_icp,ms_map,point_time,azimuth_coverage\n";
  for (const ScanStats& s : scans)
    out << strf("%zu,%.9f,%d,%d,%d,%d,%.6f,%d,%.4f,%.6f,%.3f,%d,%s,%.3f,%.3f,%.3f,%s,%.3f\n", s.scan, s.stamp,
                s.points_in, s.points_used, s.map_points, s.iterations, s.residual_m, s.inliers, s.overlap,
                s.sigma_pos_m, s.ms, s.converged ? 1 : 0, s.flag.c_str(), s.ms_read, s.ms_icp, s.ms_map,
                s.point_time.c_str(), s.azimuth_coverage);
  write_file_atomic(file, out.str());
}

}  // namespace

namespace {

size_t failed_scans(const OdometryResult& r) {
  return size_t(std::count_if(r.scans.begin(), r.scans.end(), [](const ScanStats& s) { return !s.converged; }));
}

// Scans that would have failed against the prediction at its nominal σ.
size_t off_nominal_scans(const OdometryResult& r, double chi2) {
  return size_t(std::count_if(r.scans.begin(), r.scans.end(), [&](const ScanStats& s) {
    return !s.converged || s.gate_d2_nominal > chi2;
  }));
}

// Scans the odometry itself doubts: failed, kept unconverged, beyond the
// platform's limits, or matched on little of the map.
size_t doubtful_scans(const OdometryResult& r) {
  return size_t(std::count_if(r.scans.begin(), r.scans.end(), [](const ScanStats& s) {
    return !s.converged || s.flag.find("unconverged") != std::string::npos ||
           s.flag.find("motion_limit") != std::string::npos || s.flag.find("low_overlap") != std::string::npos;
  }));
}

// The odometry with deskew's prediction, and, when that failed on more than
// The prediction gate's consistency check (PredictionScale) over the run.
nlohmann::json gate_json(const std::vector<ScanStats>& scans, int window) {
  std::vector<double> d2, scale;
  int widened = 0;
  for (const ScanStats& s : scans) {
    if (s.gate_d2 < 0) continue;
    d2.push_back(s.gate_d2);
    scale.push_back(s.gate_scale);
    if (s.gate_scale > 1.0) ++widened;
  }
  const auto median = [](std::vector<double> v) {
    if (v.empty()) return 0.0;
    std::nth_element(v.begin(), v.begin() + long(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  return {{"window", window}, {"tested_scans", d2.size()}, {"d2_median", median(d2)},
          {"scale_median", scale.empty() ? 1.0 : median(scale)},
          {"scale_max", scale.empty() ? 1.0 : *std::max_element(scale.begin(), scale.end())},
          {"widened_scans", widened},
          {"note", "the prediction's covariance in the gate, scaled by the 90 % quantile of the squared "
                   "distances of the last `window` registrations from it over chi-square 6 dof's, when above 1"}};
}

// How far the constant-velocity twist was smoothed (TwistSmoother): the
// scans on which any axis had gain < 1, and the median gain per axis.
nlohmann::json smoothing_json(const OdometryResult& r, int window) {
  nlohmann::json j = {{"window", window}, {"scans_smoothed", 0}, {"median_gain", nullptr}};
  if (r.compensation != "constant_velocity" || window <= 0 || r.scans.empty()) return j;
  std::array<std::vector<double>, 6> gains;
  int smoothed = 0;
  for (const ScanStats& s : r.scans) {
    if (s.cv_gain.minCoeff() < 1) ++smoothed;
    for (int a = 0; a < 6; ++a) gains[size_t(a)].push_back(s.cv_gain[a]);
  }
  nlohmann::json median = nlohmann::json::array();
  for (auto& g : gains) {
    std::nth_element(g.begin(), g.begin() + long(g.size() / 2), g.end());
    median.push_back(g[g.size() / 2]);
  }
  j["scans_smoothed"] = smoothed;
  j["median_gain"] = median;
  j["note"] = "constant velocity: the twist's Kalman gain per axis [roll, pitch, yaw rate, vx, vy, vz] "
              "(TwistSmoother), 1 where the increments show no noise";
  return j;
}

// run_odometry, and, when more than max_failed_share of the scans are off
// deskew's prediction at its nominal σ (the gate, widened, may have let
// them through), again without it
// (lidar_only_fallback): the run with fewer doubtful scans is kept (failed,
// unconverged, beyond the platform's limits, low overlap: a diverged EKF
// gives scans that slide once the gate no longer holds them, a CV model on
// a shaky rig scans that overshoot), and qa.json says which and why.
OdometryResult run_with_fallback(const io::Session& session, const OdometryConfig& config, StageContext& ctx) {
  OdometryResult r = run_odometry(session, ctx.work, config);
  const size_t n = r.scans.size(), off = off_nominal_scans(r, config.prediction_gate_chi2);
  if (r.compensation != "deskew/motion.tum" || !config.lidar_only_fallback || n < 2 ||
      double(off) <= config.max_failed_share * double(n - 1))
    return r;
  log::warn(strf("%zu of %zu scans off deskew's prediction at its sigma: running again LiDAR-only", off, n - 1));
  OdometryResult lidar_only = run_odometry(session, ctx.work, config, true);
  const size_t failed = failed_scans(r), failed_lidar_only = failed_scans(lidar_only);
  const size_t doubtful = doubtful_scans(r), doubtful_lidar_only = doubtful_scans(lidar_only);
  const bool keep = doubtful_lidar_only < doubtful;
  ctx.qa.quality()["deskew_prediction_rejected"] = {
      {"off_nominal_scans_with_deskew", off},
      {"failed_scans_with_deskew", failed}, {"failed_scans_lidar_only", failed_lidar_only},
      {"doubtful_scans_with_deskew", doubtful}, {"doubtful_scans_lidar_only", doubtful_lidar_only},
      {"kept", keep ? "lidar_only" : "deskew"}};
  ctx.qa.warn(strf("%s: %zu of %zu scans were off deskew's IMU + wheel prediction at its sigma (its filter "
                   "diverged or its noise model does not fit this IMU: see deskew's qa.json); doubtful scans "
                   "(failed, unconverged, beyond the limits, low overlap) %zu with it, %zu LiDAR-only at "
                   "constant velocity: %s",
                   keep ? "DESKEW PREDICTION REJECTED" : "deskew's prediction kept", off, n - 1, doubtful,
                   doubtful_lidar_only,
                   keep ? "kept the LiDAR-only run (its scan motion is odometry/scan_motion.csv)"
                        : "kept the run with deskew"));
  return keep ? lidar_only : r;
}

}  // namespace

// The session's files and deskew's that the run reads, as qa.json inputs;
// a bad calibration file fails here, before any scan is read.
void record_inputs(const io::Session& session, const OdometryConfig& config, StageContext& ctx) {
  if (session.kind == io::SessionKind::native) {
    ctx.qa.input(session.dir / "session.yaml", "session");
    if (fs::exists(session.dir / "lidar" / "stamps.txt"))
      ctx.qa.input(session.dir / "lidar" / "stamps.txt", "stamps");
  } else {
    ctx.qa.input(session.dir / "times.txt", "stamps");
  }
  const fs::path motion_file = ctx.work / "deskew" / "motion.tum";
  if (fs::exists(motion_file)) ctx.qa.input(motion_file, "deskew motion");
  if (fs::exists(ctx.work / "deskew" / "deskew.json"))
    ctx.qa.input(ctx.work / "deskew" / "deskew.json", "deskew report");
  if (!config.calibration_file.empty()) {
    io::read_lidar_calibration(config.calibration_file);  // a missing or bad file: exit 3 before any scan
    ctx.qa.input(config.calibration_file, "LiDAR calibration");
  }
}

// How each scan was compensated, from what happened to it (not the session's
// flags); returns the scans whose azimuth time covers under 90 % of a sweep.
size_t count_compensation(const OdometryResult& r, StageContext& ctx) {
  std::map<std::string, size_t> by_time;
  size_t partial_sweeps = 0;
  for (const ScanStats& s : r.scans) {
    ++by_time[s.point_time];
    if (s.point_time == "azimuth" && s.azimuth_coverage < 0.9) ++partial_sweeps;
  }
  for (const char* t : {"recorded", "azimuth", "none"}) ctx.qa.count(std::string("scans_time_") + t, double(by_time[t]));
  const size_t n = r.scans.size(), timed = by_time["recorded"] + by_time["azimuth"];
  const bool compensating = r.compensation != "none";
  ctx.qa.count("scans_compensated", double(compensating ? timed : 0));
  ctx.qa.count("scans_uncompensated", double(compensating ? n - timed : n));
  ctx.qa.count("scans_partial_sweep", double(partial_sweeps));
  return partial_sweeps;
}

// The NEES of the edges against the simulator's truth, when there is one.
nlohmann::json nees_json(const OdometryResult& r, const io::Session& session) {
  const io::Trajectory truth = truth_per_scan(session);
  if (truth.empty()) return nullptr;
  const NeesStats nees = relative_nees(r.edges, truth);
  log::info(strf("NEES/6 of %zu edges: %.3f", nees.edges, nees.mean_per_dof));
  return {{"edges", nees.edges},
          {"mean", nees.mean},
          {"mean_per_dof", nees.mean_per_dof},
          {"median", nees.median},
          {"note", "NEES of the frame-to-frame edges against the ground truth, e = Log(T_gt^-1 "
                   "T_est); mean_per_dof ~ 1 when the covariance is consistent"}};
}

// The warnings of a run, and its end when it is unreliable (UnreliableError,
// exit 4) unless allow_unreliable.
void warn_and_check(const OdometryConfig& config, size_t n, size_t flagged, size_t not_converged,
                    size_t partial_sweeps, const std::map<std::string, int>& flag_counts,
                    const fs::path& scans_file, StageContext& ctx) {
  const nlohmann::json& q = ctx.qa.quality();
  auto count = [&](const char* f) { return flag_counts.count(f) ? flag_counts.at(f) : 0; };
  if (flagged)
    ctx.qa.warn(strf("%zu of %zu scans flagged (%s): see scans.csv", flagged, n,
                     [&] {
                       std::string s;
                       for (const auto& [f, c] : flag_counts) s += (s.empty() ? "" : ", ") + f + " " + std::to_string(c);
                       return s;
                     }()
                         .c_str()));
  if (not_converged)
    ctx.qa.warn(strf("ICP failed on %zu scans (not converged, or off deskew's prediction): their "
                     "poses are the constant-velocity or deskew prediction",
                     not_converged));
  if (count("prediction_overruled"))
    ctx.qa.warn(strf("deskew's prediction was off the ICP and the ICP's own recent motion on %d scans "
                     "(kept the ICP, flagged prediction_overruled): the IMU's noise model may not fit "
                     "it; see deskew's NIS",
                     count("prediction_overruled")));
  if (q["prediction_gate"]["scale_max"].get<double>() > 2.0)
    ctx.qa.warn(strf("deskew's prediction was farther from the ICP than its sigma says (90 %% quantile of the "
                     "squared distance up to %.1fx chi-square's over %d scans): the gate and the failed scans' "
                     "edges widened by that on %d scans; deskew's noise model does not fit this IMU",
                     q["prediction_gate"]["scale_max"].get<double>(), config.prediction_gate_window,
                     q["prediction_gate"]["widened_scans"].get<int>()));
  if (partial_sweeps)
    ctx.qa.warn(strf("%zu scans without per-point time cover less than 90 %% of the azimuths (a sector "
                     "sensor or a cropped scan): their azimuth time spans only part of the sweep",
                     partial_sweeps));
  if (n > 1 && double(not_converged) > config.max_failed_share * double(n - 1)) {
    const std::string what =
        strf("odometry unreliable: %zu of %zu scans failed (%.1f %%, more than odometry.max_failed_share "
             "%.1f %%); see %s",
             not_converged, n - 1, 100.0 * double(not_converged) / double(n - 1), 100.0 * config.max_failed_share,
             scans_file.c_str());
    if (!config.allow_unreliable)
      throw UnreliableError(what + " (--set odometry.allow_unreliable=true goes on anyway)");
    ctx.qa.warn("ODOMETRY UNRELIABLE: " + what + "; the trajectory is mostly prediction there "
                "(odometry.allow_unreliable is set)");
  }
}

// trajectory.tum, edges.json, scans.csv, and scan_motion.csv (the twists
// io::ScanReader compensates with) unless deskew's motion was used.
void write_artifacts(const OdometryResult& r, StageContext& ctx) {
  io::write_tum(ctx.out / "trajectory.tum", r.trajectory);
  ctx.qa.output(ctx.out / "trajectory.tum");
  write_edges(ctx.out / "edges.json", r.edges);
  ctx.qa.output(ctx.out / "edges.json");
  if (r.compensation != "deskew/motion.tum") {
    io::write_scan_twists(ctx.out / "scan_motion.csv", r.twists);
    ctx.qa.output(ctx.out / "scan_motion.csv");
  }
  write_scans_csv(ctx.out / "scans.csv", r.scans);
  ctx.qa.output(ctx.out / "scans.csv");
}

void run(const OdometryConfig& config, StageContext& ctx) {
  config.validate();
  const Clock::time_point t0 = Clock::now();
  const fs::path trajectory_file = ctx.out / "trajectory.tum", edges_file = ctx.out / "edges.json",
                 twists_file = ctx.out / "scan_motion.csv", scans_file = ctx.out / "scans.csv";
  // A failed run must not leave the artifacts of an earlier one behind.
  for (const fs::path& f : {trajectory_file, edges_file, twists_file, scans_file}) fs::remove(f);

  const io::Session session = io::open_session(ctx.session);
  if (session.size() < 1) throw InputError(ctx.session, "the session has no scans");
  record_inputs(session, config, ctx);

  const OdometryResult r = run_with_fallback(session, config, ctx);
  const double wall_ms = ms_since(t0);

  write_artifacts(r, ctx);

  // QA: counts, the paper's Table I–II columns, flags, NEES.
  std::vector<double> map_sizes, ms, ms_read, ms_icp, ms_map, iterations, residuals;
  size_t not_converged = 0, flagged = 0;
  nlohmann::json flagged_list = nlohmann::json::array();
  std::map<std::string, int> flag_counts;
  for (const ScanStats& s : r.scans) {
    map_sizes.push_back(s.map_points);
    ms.push_back(s.ms);
    ms_read.push_back(s.ms_read);
    ms_icp.push_back(s.ms_icp);
    ms_map.push_back(s.ms_map);
    if (s.scan > 0) {
      iterations.push_back(s.iterations);
      residuals.push_back(s.residual_m);
    }
    if (!s.converged) ++not_converged;
    if (s.flag.empty()) continue;
    ++flagged;
    std::stringstream fl(s.flag);
    for (std::string f; std::getline(fl, f, '+');) ++flag_counts[f];
    if (flagged_list.size() < 200) flagged_list.push_back({{"scan", s.scan}, {"flag", s.flag}});
  }
  double path_m = 0;
  for (const Edge& e : r.edges) path_m += e.T_from_to.translation().norm();

  const size_t n = r.scans.size();
  ctx.qa.count("scans", double(n));
  ctx.qa.count("edges", double(r.edges.size()));
  ctx.qa.count("flagged_scans", double(flagged));
  ctx.qa.count("not_converged_scans", double(not_converged));  // off_prediction ones included
  ctx.qa.count("off_prediction_scans", double(flag_counts["off_prediction"]));
  ctx.qa.count("prediction_overruled_scans", double(flag_counts["prediction_overruled"]));
  const size_t partial_sweeps = count_compensation(r, ctx);
  nlohmann::json& q = ctx.qa.quality();
  q["compensation"] = r.compensation;
  q["maintenance"] = config.sliding_map.maintenance;
  q["path_length_m"] = path_m;
  q["map_points"] = summary_json(summarize(map_sizes), false);
  q["ms_per_scan"] = summary_json(summarize(ms), true);
  q["wall_ms_per_scan"] = n ? wall_ms / double(n) : 0.0;
  q["ms_per_scan_parts"] = {{"read", summarize(ms_read).mean},
                            {"icp", summarize(ms_icp).mean},
                            {"map", summarize(ms_map).mean},
                            {"note", "mean per scan: reading (decode, compensation, filter, downsampling), "
                                     "registration, sliding-map move and maintenance [ms]"}};
  q["icp"] = {{"iterations_mean", summarize(iterations).mean},
              {"residual_m_mean", summarize(residuals).mean},
              {"not_converged", not_converged}};
  q["prediction_gate"] = gate_json(r.scans, config.prediction_gate_window);
  q["twist_smoothing"] = smoothing_json(r, config.cv_smoothing_window);
  q["flags"] = flag_counts;
  q["flagged"] = flagged_list;
  q["covariance_calibration"] = {{"scale", config.covariance.scale},
                                 {"min_sigma_translation_m", config.covariance.min_sigma_translation_m},
                                 {"min_sigma_rotation_deg", config.covariance.min_sigma_rotation_deg}};

  q["nees"] = nees_json(r, session);
  warn_and_check(config, n, flagged, not_converged, partial_sweeps, flag_counts, scans_file, ctx);
  log::info(strf("%zu scans, %.1f ms/scan (wall), map %.0f points mean", n,
                 n ? wall_ms / double(n) : 0.0, summarize(map_sizes).mean));
}

}  // namespace gs::odometry
