#include "stages/evaluate/evaluate.hpp"

#include <algorithm>
#include <array>
#include <fstream>
#include <set>
#include <sstream>

#include "io/deskew_tilt.hpp"
#include "io/json_artifact.hpp"
#include "io/session.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"

namespace gs::evaluate {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

// The stages whose trajectories the paper's tables name, in pipeline order.
const std::array<std::pair<const char*, const char*>, 3> kNamedFolders = {{
    {"odometry", "ICP-Odom"}, {"optimize", "Ground-Odom"}, {"loop-close", "Ground-SLAM"}}};

const std::array<const char*, 8> kColumns = {"trans-x [m]", "trans-y [m]", "trans-z [m]",
                                             "trans [m]",   "roll [deg]",  "pitch [deg]",
                                             "yaw [deg]",   "rot [deg]"};

Poses poses_of(const io::Trajectory& trajectory, const std::vector<size_t>& index) {
  Poses out;
  out.reserve(index.size());
  for (size_t i : index) out.push_back(trajectory[i].T);
  return out;
}

std::vector<double> stamps_of(const io::Trajectory& trajectory) {
  std::vector<double> s;
  s.reserve(trajectory.size());
  for (const auto& p : trajectory) s.push_back(p.stamp);
  return s;
}

json stats_json(const Stats& s) {
  return {{"rmse", s.rmse}, {"mean", s.mean}, {"median", s.median},
          {"std", s.std},   {"min", s.min},   {"max", s.max}};
}

json rpe_json(const Rpe& rpe) {
  json j = {{"available", rpe.available},
            {"reason", rpe.reason},
            {"path_length_m", rpe.path_length_m},
            {"segments", rpe.segments},
            {"trans_pct", rpe.available ? json(rpe.trans_pct) : json()},
            {"rot_deg_per_m", rpe.available ? json(rpe.rot_deg_per_m) : json()},
            {"by_length", json::array()},
            {"skipped_lengths_m", rpe.skipped_lengths_m}};
  for (const auto& l : rpe.by_length)
    j["by_length"].push_back({{"length_m", l.length_m},
                              {"segments", l.segments},
                              {"trans_pct", l.trans_pct},
                              {"rot_deg_per_m", l.rot_deg_per_m}});
  return j;
}

// The eight columns of a row, in table order.
std::array<double, 8> columns_of(const Ate& a) {
  return {a.trans_xyz_m.x(), a.trans_xyz_m.y(), a.trans_xyz_m.z(), a.trans_m,
          a.rpy_deg.x(),     a.rpy_deg.y(),     a.rpy_deg.z(),     a.rot_deg};
}

// A Markdown table with every column padded to its widest cell.
std::string markdown(const std::vector<std::vector<std::string>>& cells) {
  std::vector<size_t> width(cells.front().size(), 3);
  for (const auto& row : cells)
    for (size_t c = 0; c < row.size(); ++c) width[c] = std::max(width[c], row[c].size());
  std::ostringstream out;
  auto line = [&](const std::vector<std::string>& row) {
    out << "|";
    for (size_t c = 0; c < row.size(); ++c) {
      const std::string pad(width[c] - row[c].size(), ' ');
      out << " " << (c == 0 ? row[c] + pad : pad + row[c]) << " |";  // names left, numbers right
    }
    out << "\n";
  };
  line(cells.front());
  out << "|";
  for (size_t c = 0; c < width.size(); ++c)
    out << (c == 0 ? ":" : "-") << std::string(width[c], '-') << (c == 0 ? "-" : ":") << "|";
  out << "\n";
  for (size_t r = 1; r < cells.size(); ++r) line(cells[r]);
  return out.str();
}

// ate.md's paragraph on deskew's tilt; empty when it was not evaluated.
std::string tilt_text(const TiltEvaluation& t) {
  if (!t.available) return "";
  return strf("\nDeskew EKF tilt against the truth (%zu frames): RMS %.3f deg (roll %.3f, pitch %.3f, max "
              "%.3f); the filter's 1 sigma median %.3f deg; %.1f %% of roll/pitch errors within 2 sigma "
              "(95.4 %% when honest); NEES mean %.2f for %d dof.\n",
              t.frames, t.rms_deg, t.roll_rms_deg, t.pitch_rms_deg, t.max_deg, t.sigma_median_deg,
              100.0 * t.within_2sigma_share, t.nees_mean, t.nees_dof);
}

}  // namespace

void EvaluateConfig::validate() const {
  if (!(match_tolerance_s >= 0.0))
    throw ConfigError("evaluate.match_tolerance_s must be >= 0, got " + config::format_double(match_tolerance_s));
  for (double l : rpe_lengths_m)
    if (!(l > 0.0))
      throw ConfigError("evaluate.rpe_lengths_m must hold lengths > 0, got " + config::format_double(l));
  if (rpe_step_frames < 1)
    throw ConfigError("evaluate.rpe_step_frames must be >= 1, got " + std::to_string(rpe_step_frames));
}

std::string row_name(const std::string& folder) {
  for (const auto& [f, name] : kNamedFolders)
    if (folder == f) return name;
  return folder;
}

Row evaluate_trajectory(const io::Trajectory& reference, const io::Trajectory& estimate,
                        const EvaluateConfig& config, bool by_index, const fs::path& estimate_file) {
  if (estimate.empty()) throw InputError(estimate_file, "the trajectory holds no pose");
  if (reference.empty()) throw InputError(estimate_file, "the reference trajectory holds no pose");
  Matches m;
  if (by_index) {
    if (estimate.size() != reference.size())
      throw InputError(estimate_file, strf("%zu poses, but the reference has %zu: line-by-line "
                                           "comparison needs as many",
                                           estimate.size(), reference.size()));
    m = match_by_index(estimate.size());
  } else {
    m = match_by_stamp(stamps_of(reference), stamps_of(estimate), config.match_tolerance_s);
    if (m.size() == 0)
      throw InputError(estimate_file,
                       strf("no stamp within %g s of a reference stamp (estimate %.6f..%.6f s, "
                            "reference %.6f..%.6f s)",
                            config.match_tolerance_s, estimate.front().stamp, estimate.back().stamp,
                            reference.front().stamp, reference.back().stamp));
  }
  Row row;
  row.file = estimate_file;
  row.estimate_frames = estimate.size();
  row.reference_frames = reference.size();
  row.matched_frames = m.size();
  row.max_dt_s = m.max_dt_s;
  const Poses ref = poses_of(reference, m.ref_index);
  const Poses est = poses_of(estimate, m.est_index);
  row.ate = compute_ate(ref, est);
  row.rpe = compute_rpe(ref, est, config.rpe_lengths_m, config.rpe_step_frames);
  return row;
}

std::vector<fs::path> find_trajectories(const fs::path& work) {
  std::vector<fs::path> named, others;
  for (const auto& [folder, name] : kNamedFolders)
    if (fs::is_regular_file(work / folder / "trajectory.tum")) named.push_back(work / folder / "trajectory.tum");
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(work, ec)) {
    const std::string folder = entry.path().filename().string();
    if (!entry.is_directory() || folder == "evaluate" || row_name(folder) != folder) continue;
    if (fs::is_regular_file(entry.path() / "trajectory.tum")) others.push_back(entry.path() / "trajectory.tum");
  }
  std::sort(others.begin(), others.end());
  named.insert(named.end(), others.begin(), others.end());
  return named;
}

Evaluation run(const EvaluateConfig& config, StageContext& ctx) {
  config.validate();
  Evaluation ev;
  ev.matching = "stamp";
  ev.match_tolerance_s = config.match_tolerance_s;

  const io::Session session = io::open_session(ctx.session);
  const io::Trajectory ground_truth = io::read_ground_truth(session);
  const std::vector<fs::path> files = find_trajectories(ctx.work);
  if (ground_truth.empty()) {
    ctx.qa.warn("the session has no ground truth (" + ctx.session.string() +
                "): nothing to evaluate, ate.json is empty");
  } else {
    ev.reference = session.ground_truth;
    ctx.qa.input(session.ground_truth, "ground_truth");
    if (files.empty())
      ctx.qa.warn("no trajectory.tum under " + ctx.work.string() + ": nothing to evaluate");
  }

  std::string rpe_unavailable;  // why no relative error fits: the reference path's, the same for every row
  for (const fs::path& file : ground_truth.empty() ? std::vector<fs::path>{} : files) {
    ctx.qa.input(file, "trajectory");
    Row row = evaluate_trajectory(ground_truth, io::read_tum(file), config, false, file);
    row.folder = file.parent_path().filename().string();
    row.name = row_name(row.folder);
    if (row.matched_frames < row.estimate_frames)
      ctx.qa.warn(strf("%s: %zu of %zu poses have a ground-truth pose within %g s; the others are "
                       "not evaluated", file.string().c_str(), row.matched_frames,
                       row.estimate_frames, config.match_tolerance_s));
    if (row.ate.alignment.degenerate)
      ctx.qa.warn(file.string() + ": the positions are (nearly) collinear; the alignment's "
                  "rotation about that line is arbitrary, so the per-axis and rotation columns are too");
    // Lengths that do not fit while shorter ones do are no warning (ate.json says which).
    if (!row.rpe.available) rpe_unavailable = row.rpe.reason;
    log::info(strf("%s (%s): %zu frames, trans %.3f m, rot %.3f deg", row.name.c_str(),
                   row.folder.c_str(), row.matched_frames, row.ate.trans_m, row.ate.rot_deg));
    ev.rows.push_back(std::move(row));
  }

  if (!rpe_unavailable.empty()) ctx.qa.warn("no relative error (RPE): " + rpe_unavailable);
  if (const io::DeskewTiltFiles tilt = io::deskew_tilt_files(ctx.work); !ground_truth.empty() && tilt.present()) {
    ctx.qa.input(tilt.motion, "deskew_motion");
    ctx.qa.input(tilt.sigma, "deskew_tilt_sigma");
    ev.deskew_tilt = evaluate_tilt(ground_truth, io::read_tum(tilt.motion), io::read_tilt_sigma(tilt.sigma));
    if (!ev.deskew_tilt.available) ctx.qa.warn("deskew's tilt not evaluated: " + ev.deskew_tilt.reason);
  }

  const json doc = to_json(ev);
  const fs::path json_path = ctx.out / "ate.json", md_path = ctx.out / "ate.md";
  io::write_artifact(json_path, doc, "groundslam.ate", 1);
  ctx.qa.output(json_path);
  write_file_atomic(md_path, "# Absolute trajectory error (RMSE)\n\n" + table(ev) + tilt_text(ev.deskew_tilt));
  ctx.qa.output(md_path);

  ctx.qa.count("trajectories", double(ev.rows.size()));
  json& quality = ctx.qa.quality();
  quality["ground_truth"] = !ground_truth.empty();
  for (const Row& row : ev.rows)
    quality["trajectories"][row.folder] = {
        {"name", row.name},
        {"matched_frames", row.matched_frames},
        {"trans_m", row.ate.trans_m},
        {"trans_z_m", row.ate.trans_xyz_m.z()},
        {"rot_deg", row.ate.rot_deg},
        {"rpe_trans_pct", row.rpe.available ? json(row.rpe.trans_pct) : json()},
        {"rpe_rot_deg_per_m", row.rpe.available ? json(row.rpe.rot_deg_per_m) : json()}};
  if (const TiltEvaluation& t = ev.deskew_tilt; t.available)
    quality["deskew_tilt"] = {{"frames", t.frames},
                              {"rms_deg", t.rms_deg},
                              {"roll_rms_deg", t.roll_rms_deg},
                              {"pitch_rms_deg", t.pitch_rms_deg},
                              {"max_deg", t.max_deg},
                              {"sigma_median_deg", t.sigma_median_deg},
                              {"within_2sigma_share", t.within_2sigma_share},
                              {"nees_mean", t.nees_mean},
                              {"nees_dof", t.nees_dof}};
  return ev;
}

std::string detect_format(const fs::path& file) {
  std::ifstream in(file);
  if (!in) throw InputError(file, "cannot be read");
  std::string line;
  size_t number = 0;
  while (std::getline(in, line)) {
    ++number;
    const auto first = line.find_first_not_of(" \t\r");
    if (first == std::string::npos || line[first] == '#') continue;
    std::istringstream fields(line);
    std::string field;
    size_t count = 0;
    while (fields >> field) ++count;
    if (count == 8) return "tum";
    if (count == 12) return "kitti";
    throw InputError(file, strf("line %zu: %zu numbers, neither TUM (8) nor KITTI (12); "
                                "say which with --format",
                                number, count));
  }
  throw InputError(file, "holds no pose");
}

Evaluation run_files(const EvaluateConfig& config, const fs::path& reference,
                     const fs::path& estimate, const std::string& format) {
  config.validate();
  std::string ref_format = format, est_format = format;
  if (format == "auto") {
    ref_format = detect_format(reference);
    est_format = detect_format(estimate);
    if (ref_format != est_format)
      throw InputError(estimate, "looks like a " + est_format + " file, but the reference " +
                                     reference.string() + " looks like " + ref_format +
                                     "; say which with --format");
  }
  const bool kitti = ref_format == "kitti";
  auto read = [&](const fs::path& file) {
    if (!kitti) return io::read_tum(file);
    io::Trajectory t;
    for (const auto& T : io::read_kitti_poses(file)) t.push_back({double(t.size()), T});
    return t;
  };
  Evaluation ev;
  ev.reference = reference;
  ev.matching = kitti ? "index" : "stamp";
  ev.match_tolerance_s = config.match_tolerance_s;
  Row row = evaluate_trajectory(read(reference), read(estimate), config, kitti, estimate);
  row.name = estimate.stem().string();
  if (row.matched_frames < row.estimate_frames)
    log::warn(strf("%s: %zu of %zu poses have a reference pose within %g s", estimate.string().c_str(),
                   row.matched_frames, row.estimate_frames, config.match_tolerance_s));
  ev.rows.push_back(std::move(row));
  return ev;
}

json to_json(const Evaluation& ev) {
  json doc = {{"schema", "groundslam.ate"},
              {"version", 1},
              {"reference", ev.reference.empty() ? json() : json(ev.reference.string())},
              {"matching", ev.matching},
              {"match_tolerance_s", ev.match_tolerance_s},
              {"columns", kColumns},
              {"trajectories", json::array()}};
  for (const Row& r : ev.rows) {
    const Ate& a = r.ate;
    const Eigen::Quaterniond q(a.alignment.T_ref_est.linear());
    const Eigen::Vector3d t = a.alignment.T_ref_est.translation();
    const Eigen::Vector3d& sv = a.alignment.singular_values;
    doc["trajectories"].push_back(
        {{"name", r.name},
         {"folder", r.folder},
         {"file", fs::absolute(r.file).lexically_normal().string()},
         {"estimate_frames", r.estimate_frames},
         {"reference_frames", r.reference_frames},
         {"matched_frames", r.matched_frames},
         {"max_dt_s", r.max_dt_s},
         {"trans_x_m", a.trans_xyz_m.x()},
         {"trans_y_m", a.trans_xyz_m.y()},
         {"trans_z_m", a.trans_xyz_m.z()},
         {"trans_m", a.trans_m},
         {"roll_deg", a.rpy_deg.x()},
         {"pitch_deg", a.rpy_deg.y()},
         {"yaw_deg", a.rpy_deg.z()},
         {"rot_deg", a.rot_deg},
         {"trans_error_m", stats_json(a.trans_error_m)},
         {"rot_error_deg", stats_json(a.rot_error_deg)},
         {"alignment",
          {{"T_ref_est_translation_m", {t.x(), t.y(), t.z()}},
           {"T_ref_est_quaternion_xyzw", {q.x(), q.y(), q.z(), q.w()}},
           {"residual_rms_m", a.alignment.rms_m},
           {"singular_values", {sv.x(), sv.y(), sv.z()}},
           {"degenerate", a.alignment.degenerate}}},
         {"rpe", rpe_json(r.rpe)}});
  }
  return doc;
}

std::string table(const Evaluation& ev) {
  if (ev.rows.empty())
    return ev.reference.empty() ? "No ground truth: nothing evaluated.\n"
                                : "No trajectory to evaluate.\n";
  std::vector<std::vector<std::string>> ate = {{"Approach"}};
  for (const char* c : kColumns) ate[0].push_back(c);
  std::vector<std::vector<std::string>> rpe = {
      {"Approach", "frames", "path [m]", "segments", "rel. trans [%]", "rel. rot [deg/m]"}};
  std::string notes;
  std::set<std::string> rpe_reasons;  // the reference path's: said once, not once per row
  for (const Row& r : ev.rows) {
    std::vector<std::string> cells = {r.name};
    for (double v : columns_of(r.ate)) cells.push_back(strf("%.3f", v));
    ate.push_back(cells);
    rpe.push_back({r.name, std::to_string(r.matched_frames), strf("%.1f", r.rpe.path_length_m),
                   std::to_string(r.rpe.segments),
                   r.rpe.available ? strf("%.3f", r.rpe.trans_pct) : "n/a",
                   r.rpe.available ? strf("%.4f", r.rpe.rot_deg_per_m) : "n/a"});
    if (!r.rpe.reason.empty() && rpe_reasons.insert(r.rpe.reason).second) notes += "- " + r.rpe.reason + "\n";
    if (r.ate.alignment.degenerate)
      notes += "- " + r.name + ": the path is (nearly) a straight line: the alignment's rotation "
               "about it, hence roll/pitch/yaw, is ill-determined\n";
  }
  std::string out = markdown(ate) + "\nRelative error over segments (KITTI metric):\n\n" + markdown(rpe);
  if (!notes.empty()) out += "\n" + notes;
  return out;
}

}  // namespace gs::evaluate
