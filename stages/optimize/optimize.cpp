#include "stages/optimize/optimize.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <stdexcept>

#include "io/deskew_tilt.hpp"
#include "io/json_artifact.hpp"
#include "io/tilt_check.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "pipeline/plane.hpp"

namespace gs::optimize {

namespace fs = std::filesystem;
using json = nlohmann::json;

void OptimizeConfig::validate() const {
  if (max_iterations < 1) throw ConfigError("optimize.max_iterations must be >= 1");
  if (!(function_tolerance > 0)) throw ConfigError("optimize.function_tolerance must be > 0");
  if (!(plane_loss_scale > 0)) throw ConfigError("optimize.plane_loss_scale must be > 0");
  if (!(min_world_cp_norm_m > 0)) throw ConfigError("optimize.min_world_cp_norm_m must be > 0");
  if (plane_covariance_updates < 0) throw ConfigError("optimize.plane_covariance_updates must be >= 0");
  if (!(tilt_sigma_deg > 0)) throw ConfigError("optimize.tilt_sigma_deg must be > 0");
  if (!(parallel_floors_sigma_deg >= 0)) throw ConfigError("optimize.parallel_floors_sigma_deg must be >= 0");
  if (!(tilt_rate_bias_sigma_deg_per_m >= 0)) throw ConfigError("optimize.tilt_rate_bias_sigma_deg_per_m must be >= 0");
}


std::vector<GroundObservation> read_planes(const fs::path& file) {
  const json doc = io::read_artifact(file, "groundslam.planes", 1);
  std::vector<GroundObservation> out;
  try {
    for (const json& k : doc.at("keyframes")) {
      if (k.at("rejected").get<bool>()) continue;
      GroundObservation o;
      o.keyframe = json_int(k, "id", file, "key-frame", 0);
      const std::string where = "key-frame " + std::to_string(o.keyframe);
      o.cp_kf = io::matrix_from_json<3, 1>(k.at("cp_lidar"), file, where + " cp_lidar");
      o.cov = io::matrix_from_json<3, 3>(k.at("cov"), file, where + " cov");
      if (!(o.cp_kf.norm() > kMinCpNorm)) throw InputError(file, where + ": plane through the LiDAR (CP singular)");
      if (Eigen::LLT<Eigen::Matrix3d>(o.cov).info() != Eigen::Success)
        throw InputError(file, where + ": cov is not positive definite");
      out.push_back(o);
    }
  } catch (const json::exception& e) {
    throw InputError(file, std::string("malformed planes: ") + e.what());
  }
  return out;
}

std::vector<LandmarkMembership> read_landmarks(const fs::path& file) {
  const json doc = io::read_artifact(file, "groundslam.landmarks", 1);
  std::vector<LandmarkMembership> out;
  try {
    for (const json& l : doc.at("landmarks")) {
      LandmarkMembership m;
      m.id = json_int(l, "id", file, "landmark", 0);
      const std::string where = "landmark " + std::to_string(m.id);
      m.anchor = json_int(l, "anchor_keyframe", file, where, 0);
      m.floor = l.at("floor").is_null() ? -1 : json_int(l, "floor", file, where, 0);
      m.cp_anchor = io::matrix_from_json<3, 1>(l.at("cp_anchor"), file, "landmark " + std::to_string(m.id));
      m.keyframes = json_ints(l.at("keyframes"), file, where + ": \"keyframes\"", 0);
      out.push_back(m);
    }
  } catch (const json::exception& e) {
    throw InputError(file, std::string("malformed landmarks: ") + e.what());
  }
  return out;
}

std::vector<std::pair<int, std::vector<int>>> read_floors(const fs::path& file) {
  const json doc = io::read_artifact(file, "groundslam.floors", 1);
  std::vector<std::pair<int, std::vector<int>>> out;
  try {
    for (const json& f : doc.at("floors")) {
      const int id = json_int(f, "id", file, "floor", 0);
      out.emplace_back(id, json_ints(f.at("landmarks"), file, "floor " + std::to_string(id) + ": \"landmarks\"", 0));
    }
  } catch (const json::exception& e) {
    throw InputError(file, std::string("malformed floors: ") + e.what());
  }
  return out;
}

pose_graph::Graph build_graph(const io::Keyframes& keyframes, const std::vector<GroundObservation>& planes,
                              const std::vector<LandmarkMembership>& landmarks,
                              const std::vector<std::pair<int, std::vector<int>>>& floors,
                              bool one_landmark_per_floor, const fs::path& landmarks_file) {
  pose_graph::Graph g;
  for (const io::Keyframe& k : keyframes.keyframes) g.T_world_kf.push_back(k.T_world_kf);
  for (const io::KeyframeEdge& e : keyframes.edges) g.odometry.push_back({e.from, e.to, e.T_from_to, e.cov});

  std::map<int, const GroundObservation*> by_kf;
  for (const GroundObservation& o : planes) by_kf[o.keyframe] = &o;
  std::map<int, const LandmarkMembership*> by_id;
  for (const LandmarkMembership& m : landmarks) by_id[m.id] = &m;

  // Groups of landmark ids that become one graph landmark.
  std::vector<std::pair<int, std::vector<int>>> groups;  // floor id (or -1), landmark ids
  std::set<int> grouped;
  if (one_landmark_per_floor)
    for (const auto& [floor, ids] : floors) {
      std::vector<int> present;
      for (int id : ids)
        if (by_id.count(id) && !grouped.count(id)) present.push_back(id), grouped.insert(id);
      if (!present.empty()) groups.emplace_back(floor, present);
    }
  for (const LandmarkMembership& m : landmarks)
    if (!grouped.count(m.id)) groups.emplace_back(m.floor, std::vector<int>{m.id});

  for (const auto& [floor, ids] : groups) {
    // The earliest anchor of the group anchors the merged landmark.
    const LandmarkMembership* first = by_id.at(ids.front());
    for (int id : ids)
      if (by_id.at(id)->anchor < first->anchor) first = by_id.at(id);
    pose_graph::PlaneLandmark lm;
    lm.id = first->id;
    lm.anchor = first->anchor;
    lm.floor = floor;
    lm.cp_anchor = first->cp_anchor;
    std::set<int> seen;
    for (int id : ids)
      for (int kf : by_id.at(id)->keyframes) {
        if (seen.count(kf)) continue;
        const auto it = by_kf.find(kf);
        if (it == by_kf.end())
          throw InputError(landmarks_file, "landmark " + std::to_string(id) + " names key-frame " +
                                               std::to_string(kf) + ", which has no accepted ground observation");
        seen.insert(kf);
        lm.observations.push_back({kf, it->second->cp_kf, it->second->cov});
      }
    if (!seen.count(lm.anchor))
      throw InputError(landmarks_file, "landmark " + std::to_string(lm.id) + " is not observed by its anchor key-frame " +
                                           std::to_string(lm.anchor));
    std::sort(lm.observations.begin(), lm.observations.end(),
              [](const auto& a, const auto& b) { return a.keyframe < b.keyframe; });
    g.landmarks.push_back(lm);
  }
  return g;
}

pose_graph::SolverOptions solver_options(const OptimizeConfig& config, int threads) {
  pose_graph::SolverOptions o;
  o.use_planes = config.ground;
  o.max_iterations = config.max_iterations;
  o.function_tolerance = config.function_tolerance;
  o.plane_loss = config.plane_loss;
  o.plane_loss_scale = config.plane_loss_scale;
  o.landmark_frame = config.landmark_frame;
  o.min_world_cp_norm_m = config.min_world_cp_norm_m;
  o.plane_covariance_updates = config.plane_covariance_updates;
  o.parallel_floors_sigma_deg = config.parallel_floors_sigma_deg;
  o.distance_normals = config.distance_normals;
  o.tilt_rate_bias_sigma_deg_per_m = config.tilt_rate_bias_sigma_deg_per_m;
  o.use_tilts = config.tilt_prior;
  o.plane_residual = config.plane_residual == "distance" ? "distance" : "cp";
  o.threads = threads;
  return o;
}


json keyframes_optimized_json(const io::Keyframes& keyframes, const pose_graph::SolveResult& r,
                              const OptimizeConfig& config) {
  json doc;
  doc["ground"] = config.ground;
  doc["fixed_keyframe"] = r.fixed_keyframe;
  doc["keyframes"] = json::array();
  for (size_t k = 0; k < keyframes.keyframes.size(); ++k) {
    const io::Keyframe& kf = keyframes.keyframes[k];
    const Eigen::Isometry3d& T = r.graph.T_world_kf[k];
    const Eigen::Isometry3d D = kf.T_world_kf.inverse() * T;
    doc["keyframes"].push_back({{"id", kf.id},
                                {"scan", kf.scan},
                                {"stamp", kf.stamp},
                                {"T_world_kf", pose_graph::pose_json(T)},
                                {"T_world_kf_odometry", pose_graph::pose_json(kf.T_world_kf)},
                                {"correction_translation_m", (T.translation() - kf.T_world_kf.translation()).norm()},
                                {"correction_rotation_deg", rotation_angle(D.linear()) * 180.0 / M_PI}});
  }
  doc["landmarks"] = pose_graph::landmarks_world_json(r.graph);
  doc["solver"] = {{"converged", r.converged},
                   {"usable", r.usable},
                   {"termination", r.termination},
                   {"iterations", r.iterations},
                   {"solves", r.solves},
                   {"plane_factors", r.plane_factors},
                   {"plane_residual", r.plane_residual},
                   {"parallel_floors_sigma_deg", r.parallel_floors_sigma_deg},
                   {"distance_normals", r.distance_normals},
                   {"tilt_rate_bias_sigma_deg_per_m", r.tilt_rate_bias_sigma_deg_per_m},
                   {"tilt_rate_bias_deg_per_m", {r.tilt_rate_bias_deg_per_m.x(), r.tilt_rate_bias_deg_per_m.y()}},
                   {"tilt_factors", r.tilt_factors},
                   {"parallel_floor_factors", r.parallel_factors},
                   {"cost_initial", r.cost_initial},
                   {"cost_final", r.cost_final},
                   {"F_initial", r.before.total_chi2},
                   {"F_final", r.after.total_chi2}};
  doc["residuals"] = {{"before", pose_graph::stats_to_json(r.before)}, {"after", pose_graph::stats_to_json(r.after)}};
  doc["graph"] = pose_graph::graph_to_json(r.graph);
  return doc;
}

Result run(const OptimizeConfig& config, StageContext& ctx) {
  config.validate();
  const fs::path kf_file = ctx.work / "keyframe-export" / "keyframes.json";
  const fs::path planes_file = ctx.work / "ground-fit" / "planes.json";
  const fs::path lm_file = ctx.work / "associate" / "landmarks.json";
  const fs::path floors_file = ctx.work / "associate" / "floors.json";
  const fs::path odom_file = ctx.work / "odometry" / "trajectory.tum";

  const io::Keyframes kfs = io::read_keyframes(kf_file);
  ctx.qa.input(kf_file, "keyframes");
  if (kfs.keyframes.empty()) throw InputError(kf_file, "no key-frames");
  const io::Trajectory odom = io::read_tum(odom_file);
  ctx.qa.input(odom_file, "odometry trajectory");
  for (const io::Keyframe& k : kfs.keyframes)
    if (k.scan < 0 || size_t(k.scan) >= odom.size())
      throw InputError(kf_file, "key-frame " + std::to_string(k.id) + " names scan " + std::to_string(k.scan) + " but " +
                                    odom_file.string() + " has " + std::to_string(odom.size()) + " poses");

  std::vector<GroundObservation> planes;
  std::vector<LandmarkMembership> landmarks;
  std::vector<std::pair<int, std::vector<int>>> floors;
  if (config.ground) {
    std::vector<std::string> missing;
    for (const fs::path& f : {planes_file, lm_file, floors_file})
      if (!fs::exists(f)) missing.push_back(f.string());
    if (missing.empty()) {
      planes = read_planes(planes_file);
      ctx.qa.input(planes_file, "ground planes");
      landmarks = read_landmarks(lm_file);
      ctx.qa.input(lm_file, "landmarks");
      floors = read_floors(floors_file);
      ctx.qa.input(floors_file, "floors");
    } else {
      std::string list;
      for (const std::string& m : missing) list += (list.empty() ? "" : ", ") + m;
      ctx.qa.warn("ground factors on but " + list + " missing: odometry edges only (the result equals the odometry)");
    }
  }
  pose_graph::Graph graph = build_graph(kfs, planes, landmarks, floors, config.one_landmark_per_floor, lm_file);
  int observations = 0;
  for (const auto& lm : graph.landmarks) observations += int(lm.observations.size());
  if (config.ground && observations == 0 && !landmarks.empty())
    ctx.qa.warn("landmarks without observations: odometry edges only");
  if (config.ground && fs::exists(planes_file) && planes.empty())
    ctx.qa.warn("no ground observations in " + planes_file.string() +
                ": odometry edges only (the result equals the odometry)");
  if (!config.ground) log::info("ground factors off (ICP-Odom): the result equals the odometry");

  // Tilt priors: only from an EKF that saw gravity (deskew mode imu), and
  // only as associate's check against the LiDAR let them in
  // (associate/tilt_check.json, stages/associate/tilt_check.hpp): passed,
  // inflated, or dropped. Unchecked priors are never used.
  const io::DeskewTiltFiles tilt_files = io::deskew_tilt_files(ctx.work);
  const fs::path check_file = ctx.work / "associate" / "tilt_check.json";
  if (config.tilt_prior && tilt_files.present() && !fs::exists(check_file)) {
    ctx.qa.warn("no " + check_file.string() + " (associate's check of the tilt priors): no tilt priors");
  } else if (config.tilt_prior && tilt_files.present()) {
    const std::vector<pose_graph::TiltObservation> priors = io::read_tilt_priors(tilt_files, kfs, config.tilt_sigma_deg);
    ctx.qa.input(tilt_files.motion, "deskew motion (gravity-referenced tilt)");
    ctx.qa.input(tilt_files.sigma, "deskew tilt sigma");
    const io::TiltCheck check = io::read_tilt_check(check_file);
    ctx.qa.input(check_file, "tilt priors' check");
    graph.tilts = io::apply_tilt_check(priors, check);
    ctx.qa.count("tilt_priors_passed", double(check.count("pass")));
    ctx.qa.count("tilt_priors_inflated", double(check.count("inflated")));
    ctx.qa.count("tilt_priors_dropped", double(check.count("dropped")));
    ctx.qa.quality()["tilt_priors_trusted"] = check.trusted;
    if (!check.trusted) log::info("associate's check does not trust the deskew EKF's tilt: no tilt priors (the paper's graph)");
    if (priors.size() < kfs.keyframes.size())
      ctx.qa.warn(strf("tilt priors for %zu of %zu key-frames: the others are outside %s", priors.size(),
                       kfs.keyframes.size(), tilt_files.motion.c_str()));
  } else if (config.tilt_prior) {
    log::info("no " + tilt_files.sigma.string() + " (deskew did not run in mode imu): no tilt priors");
  }

  pose_graph::SolverOptions options = solver_options(config, ctx.threads);
  if (config.plane_residual == "auto") options.plane_residual = graph.tilts.empty() ? "cp" : "distance";
  pose_graph::SolveResult r;
  try {
    r = pose_graph::optimize(graph, options);
  } catch (const std::invalid_argument& e) {
    throw InputError(kf_file, std::string("the pose graph is inconsistent: ") + e.what());
  }
  if (!r.usable) throw std::runtime_error("Ceres returned no usable solution: " + r.termination);
  if (!r.converged) ctx.qa.warn("LM did not converge: " + r.termination);
  log::info(r.termination);

  const fs::path out_json = ctx.out / "keyframes_optimized.json";
  io::write_artifact(out_json, keyframes_optimized_json(kfs, r, config), "groundslam.keyframes_optimized", 1);
  ctx.qa.output(out_json);

  std::vector<Eigen::Isometry3d> scans_odom, kf_odom;
  std::vector<int> kf_scans;
  for (const io::StampedPose& p : odom) scans_odom.push_back(p.T);
  for (const io::Keyframe& k : kfs.keyframes) kf_scans.push_back(k.scan), kf_odom.push_back(k.T_world_kf);
  const auto scans = pose_graph::carry_to_scans(scans_odom, kf_scans, kf_odom, r.graph.T_world_kf);
  io::Trajectory traj = odom;
  for (size_t s = 0; s < traj.size(); ++s) traj[s].T = scans[s];
  const fs::path out_tum = ctx.out / "trajectory.tum";
  io::write_tum(out_tum, traj);
  ctx.qa.output(out_tum);

  double max_dt = 0, max_dz = 0;
  for (size_t k = 0; k < kfs.keyframes.size(); ++k) {
    const Eigen::Vector3d d = r.graph.T_world_kf[k].translation() - kfs.keyframes[k].T_world_kf.translation();
    max_dt = std::max(max_dt, d.norm());
    max_dz = std::max(max_dz, std::abs(d.z()));
  }
  ctx.qa.count("keyframes", double(kfs.keyframes.size()));
  ctx.qa.count("scans", double(traj.size()));
  ctx.qa.count("odometry_edges", double(graph.odometry.size()));
  ctx.qa.count("landmarks", double(config.ground ? graph.landmarks.size() : 0));
  ctx.qa.count("plane_factors", double(r.plane_factors));
  ctx.qa.count("tilt_factors", double(r.tilt_factors));
  ctx.qa.count("parallel_floor_factors", double(r.parallel_factors));
  ctx.qa.count("world_landmarks", double(r.world_landmarks));
  ctx.qa.count("anchored_landmarks", double(r.anchored_landmarks));
  ctx.qa.count("iterations", double(r.iterations));
  json& q = ctx.qa.quality();
  q["ground"] = config.ground;
  q["landmark_frame"] = config.landmark_frame;
  q["plane_residual"] = options.plane_residual;
  q["converged"] = r.converged;
  q["termination"] = r.termination;
  q["cost_initial"] = r.cost_initial;
  q["cost_final"] = r.cost_final;
  q["F_initial"] = r.before.total_chi2;
  q["F_final"] = r.after.total_chi2;
  q["residuals_before"] = pose_graph::stats_to_json(r.before);
  q["residuals_after"] = pose_graph::stats_to_json(r.after);
  q["max_correction_m"] = max_dt;
  q["max_correction_z_m"] = max_dz;
  log::info(strf("%zu key-frames, %d plane factors: F %.4g -> %.4g, largest correction %.3f m (z %.3f m)",
                 kfs.keyframes.size(), r.plane_factors, r.before.total_chi2, r.after.total_chi2, max_dt, max_dz));
  return {r, r.plane_factors > 0};
}

}  // namespace gs::optimize
