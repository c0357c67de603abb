#include "stages/loop-close/loop_close.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/pcd.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"

namespace gs::loop_close {

namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {
constexpr double kDeg = M_PI / 180.0;
void require(bool ok, const std::string& what) {
  if (!ok) throw ConfigError("loop-close." + what);
}
}  // namespace

void LoopCloseConfig::validate() const {
  require(search_radius_m > 0, "search_radius_m must be > 0");
  require(radius_sigma >= 0, "radius_sigma must be >= 0");
  require(max_search_radius_m >= search_radius_m, "max_search_radius_m must be >= search_radius_m");
  require(min_path_separation_m >= 0, "min_path_separation_m must be >= 0");
  require(min_keyframe_separation >= 1, "min_keyframe_separation must be >= 1");
  require(candidate_stride >= 1, "candidate_stride must be >= 1");
  require(voxel_m > 0, "voxel_m must be > 0");
  require(coarse_correspondence_m > 0, "coarse_correspondence_m must be > 0");
  require(coarse_voxel_m >= 0, "coarse_voxel_m must be >= 0");
  require(min_fitness >= 0 && min_fitness <= 1, "min_fitness must be in [0, 1]");
  require(min_overlap >= 0 && min_overlap <= 1, "min_overlap must be in [0, 1]");
  require(overlap_distance_m > 0, "overlap_distance_m must be > 0");
  require(max_rms_m > 0, "max_rms_m must be > 0");
  require(min_world_cp_norm_m > 0, "min_world_cp_norm_m must be > 0");
  require(plane_covariance_updates >= 0, "plane_covariance_updates must be >= 0");
  require(max_correction_deg > 0, "max_correction_deg must be > 0");
  require(loss_scale > 0, "loss_scale must be > 0");
  require(max_iterations >= 1, "max_iterations must be >= 1");
}

std::vector<Candidate> find_candidates(const std::vector<Eigen::Isometry3d>& T_world_kf,
                                       const std::vector<pose_graph::RelativeEdge>& odometry,
                                       const std::vector<int>& floor_of_keyframe, const LoopCloseConfig& config) {
  const size_t n = T_world_kf.size();
  // Edge k−1 → k of the chain, when there is one.
  std::vector<const pose_graph::RelativeEdge*> edge_into(n, nullptr);
  for (const auto& e : odometry)
    if (e.to == e.from + 1 && e.to > 0 && size_t(e.to) < n) edge_into[size_t(e.to)] = &e;
  std::vector<double> path(n, 0.0);
  for (size_t k = 1; k < n; ++k)
    path[k] = path[k - 1] + (T_world_kf[k].translation() - T_world_kf[k - 1].translation()).norm();

  std::vector<Candidate> best(n);
  std::vector<bool> has(n, false);
  for (size_t i = 0; i < n; ++i) {
    if (floor_of_keyframe[i] < 0) continue;
    Matrix6d cov = Matrix6d::Zero();
    for (size_t j = i + 1; j < n; ++j) {
      if (!edge_into[j]) break;  // the chain is broken: no covariance beyond
      cov = pose_graph::compose_covariance(cov, edge_into[j]->T_from_to, edge_into[j]->cov);
      // Same floor, by construction (a key-frame without a floor never matches).
      if (floor_of_keyframe[j] != floor_of_keyframe[i]) continue;
      if (int(j - i) < config.min_keyframe_separation) continue;
      const double separation = path[j] - path[i];
      if (separation < config.min_path_separation_m) continue;
      const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov.bottomRightCorner<3, 3>());
      const double sigma = std::sqrt(std::max(0.0, es.eigenvalues().maxCoeff()));
      const double radius = std::min(config.max_search_radius_m, config.search_radius_m + config.radius_sigma * sigma);
      const double d = (T_world_kf[i].translation() - T_world_kf[j].translation()).norm();
      if (d > radius) continue;
      if (!has[j] || d < best[j].distance_m) {
        best[j] = {int(i), int(j), floor_of_keyframe[i], d, radius, separation};
        has[j] = true;
      }
    }
  }
  std::vector<Candidate> out;
  for (size_t j = 0; j < n; ++j) {
    if (!has[j]) continue;
    if (!out.empty() && int(j) - out.back().to < config.candidate_stride) continue;
    out.push_back(best[j]);
  }
  return out;
}

namespace {
// Fraction of `points` (already in the other map's frame) with a point of `map` within d.
double overlap_fraction(const std::vector<Eigen::Vector3d>& points, const VoxelHashMap& map, double d) {
  if (points.empty()) return 0.0;
  size_t hit = 0;
#pragma omp parallel for reduction(+ : hit) schedule(static)
  for (long i = 0; i < long(points.size()); ++i) hit += map.nearest(points[size_t(i)], d) >= 0;
  return double(hit) / double(points.size());
}
}  // namespace

Verification verify_candidate(const std::vector<Eigen::Vector3d>& from_map, const std::vector<Eigen::Vector3d>& to_map,
                              const Eigen::Isometry3d& T_from_to_guess, double search_radius_m,
                              const LoopCloseConfig& config) {
  Verification v;
  v.T_from_to = T_from_to_guess;
  if (from_map.empty() || to_map.empty()) {
    v.reason = "empty local map";
    return v;
  }
  const PointNoise noise{config.range_sigma_m, config.angle_sigma_rad};
  IcpConfig coarse = config.icp;
  coarse.max_correspondence_distance_m = std::max(config.coarse_correspondence_m, config.icp.max_correspondence_distance_m);
  coarse.kernel_scale_m = std::max(config.icp.kernel_scale_m, 0.5 * config.coarse_correspondence_m);
  // The target's voxels as large as the widest search (coarse matches,
  // normals): every nearest-neighbour query then visits at most 3³ voxels
  // (KISS-ICP's layout). The voxel size changes no match (but for exact ties
  // in distance) and no normal (the searches are exact within their radius;
  // the k nearest for a normal are chosen by distance, then index), only the
  // order of a normal's sums (floating-point noise). 1 m voxels made a 3 m
  // search visit up to 7³ and the verification twice as slow.
  VoxelHashMap target;
  target.build(from_map, std::max({coarse.max_correspondence_distance_m, config.icp.normal_radius_m, config.voxel_m}));
  // Coarse to fine: the coarse pass on a sparser source when coarse_voxel_m is set.
  const IcpResult c = config.coarse_voxel_m > 0
                          ? register_point_to_plane(voxel_downsample(to_map, config.coarse_voxel_m), target,
                                                    T_from_to_guess, coarse, noise)
                          : register_point_to_plane(to_map, target, T_from_to_guess, coarse, noise);
  const IcpResult f = register_point_to_plane(to_map, target, c.T_target_source, config.icp, noise);
  v.T_from_to = f.T_target_source;
  v.iterations = c.iterations + f.iterations;
  v.rms_m = f.rms_m;
  v.fitness = double(f.inliers) / double(to_map.size());
  const Eigen::Isometry3d D = T_from_to_guess.inverse() * f.T_target_source;
  v.correction_m = D.translation().norm();
  v.correction_deg = rotation_angle(D.linear()) / kDeg;

  std::vector<Eigen::Vector3d> to_in_from(to_map.size()), from_in_to(from_map.size());
  for (size_t i = 0; i < to_map.size(); ++i) to_in_from[i] = f.T_target_source * to_map[i];
  const Eigen::Isometry3d inv = f.T_target_source.inverse();
  for (size_t i = 0; i < from_map.size(); ++i) from_in_to[i] = inv * from_map[i];
  VoxelHashMap source;
  source.build(to_map, std::max(config.overlap_distance_m, config.voxel_m));
  VoxelHashMap target_overlap;
  target_overlap.build(from_map, std::max(config.overlap_distance_m, config.voxel_m));
  v.overlap = std::min(overlap_fraction(to_in_from, target_overlap, config.overlap_distance_m),
                       overlap_fraction(from_in_to, source, config.overlap_distance_m));

  if (!f.converged) v.reason = strf("ICP did not converge (%d inliers)", f.inliers);
  else if (v.correction_m > search_radius_m)
    v.reason = strf("ICP moved the guess by %.2f m, beyond the search radius %.2f m", v.correction_m, search_radius_m);
  else if (v.correction_deg > config.max_correction_deg)
    v.reason = strf("ICP turned the guess by %.1f deg > %.1f", v.correction_deg, config.max_correction_deg);
  else if (v.fitness < config.min_fitness) v.reason = strf("fitness %.2f < %.2f", v.fitness, config.min_fitness);
  else if (v.overlap < config.min_overlap) v.reason = strf("overlap %.2f < %.2f", v.overlap, config.min_overlap);
  else if (v.rms_m > config.max_rms_m) v.reason = strf("rms %.3f m > %.3f m", v.rms_m, config.max_rms_m);
  else {
    v.accepted = true;
    v.reason = "accepted";
    v.cov = calibrate_covariance(f.covariance, config.covariance);
    if (!v.cov.allFinite() || Eigen::LLT<Matrix6d>(v.cov).info() != Eigen::Success) {
      v.accepted = false;
      v.reason = "degenerate registration (covariance not positive definite)";
    }
  }
  return v;
}

Eigen::Isometry3d guess_of(const std::vector<Eigen::Isometry3d>& T_world_kf, const Candidate& c) {
  return T_world_kf[size_t(c.from)].inverse() * T_world_kf[size_t(c.to)];
}

int verification_threads(size_t candidates, int threads) {
  return threads > 1 && candidates >= size_t(threads) ? threads : 1;
}

std::vector<Verification> verify_candidates(const std::vector<Candidate>& candidates,
                                            const std::vector<Eigen::Isometry3d>& T_world_kf,
                                            const std::function<std::vector<Eigen::Vector3d>(int)>& local_map,
                                            const LoopCloseConfig& config, int threads) {
  std::vector<Verification> out(candidates.size());
  Progress progress("verifying loops", candidates.size());
  // One candidate per thread: each loads its two local maps and runs its
  // ICP on that thread (the nested parallel regions of the registration
  // then run serially, and it is deterministic whatever the thread count).
  // With fewer candidates than threads the candidates go one by one and the
  // registration uses the threads instead.
  const int n = int(candidates.size());
  const int outer = verification_threads(candidates.size(), threads);
  std::exception_ptr error;
#pragma omp parallel for schedule(dynamic, 1) num_threads(outer) if (outer > 1)
  for (int k = 0; k < n; ++k) {
    try {
      const Candidate& c = candidates[size_t(k)];
      const std::vector<Eigen::Vector3d> from_map = local_map(c.from), to_map = local_map(c.to);
      out[size_t(k)] = verify_candidate(from_map, to_map, guess_of(T_world_kf, c), c.radius_m, config);
    } catch (...) {
#pragma omp critical(loop_close_error)
      if (!error) error = std::current_exception();
    }
    progress.tick();
  }
  progress.done();
  if (error) std::rethrow_exception(error);
  return out;
}

namespace {
std::vector<Eigen::Vector3d> load_local_map(const fs::path& file, double voxel_m) {
  const PointCloud cloud = io::read_pcd(file);
  std::vector<Eigen::Vector3d> pts;
  pts.reserve(cloud.size());
  for (const auto& p : cloud.xyz) pts.push_back(p.cast<double>());
  return voxel_downsample(pts, voxel_m);
}

void write_trajectory(const fs::path& file, const io::Trajectory& odom, const io::Keyframes& kfs,
                      const std::vector<Eigen::Isometry3d>& T_world_kf) {
  std::vector<Eigen::Isometry3d> scans, kf_odom;
  std::vector<int> kf_scans;
  for (const io::StampedPose& p : odom) scans.push_back(p.T);
  for (const io::Keyframe& k : kfs.keyframes) kf_scans.push_back(k.scan), kf_odom.push_back(k.T_world_kf);
  const auto carried = pose_graph::carry_to_scans(scans, kf_scans, kf_odom, T_world_kf);
  io::Trajectory out = odom;
  for (size_t s = 0; s < out.size(); ++s) out[s].T = carried[s];
  io::write_tum(file, out);
}

json candidate_json(const Candidate& c, const Verification& v, const Eigen::Isometry3d& guess) {
  return {{"from_kf", c.from},
          {"to_kf", c.to},
          {"floor", c.floor},
          {"distance_m", c.distance_m},
          {"radius_m", c.radius_m},
          {"path_separation_m", c.path_separation_m},
          {"accepted", v.accepted},
          {"reason", v.reason},
          {"fitness", v.fitness},
          {"overlap", v.overlap},
          {"rms_m", v.rms_m},
          {"iterations", v.iterations},
          {"correction_m", v.correction_m},
          {"correction_deg", v.correction_deg},
          {"T_guess", pose_graph::pose_json(guess)},
          {"T", pose_graph::pose_json(v.T_from_to)},
          {"cov", v.accepted ? io::matrix_to_json<6, 6>(v.cov) : json()}};
}
}  // namespace

Result run(const LoopCloseConfig& config, StageContext& ctx) {
  config.validate();
  const fs::path opt_file = ctx.work / "optimize" / "keyframes_optimized.json";
  const fs::path opt_tum = ctx.work / "optimize" / "trajectory.tum";
  const fs::path kf_file = ctx.work / "keyframe-export" / "keyframes.json";
  const fs::path floors_file = ctx.work / "associate" / "floors.json";
  const fs::path odom_file = ctx.work / "odometry" / "trajectory.tum";
  const fs::path loops_file = ctx.out / "loops.json";
  const fs::path out_tum = ctx.out / "trajectory.tum";
  const fs::path out_graph = ctx.out / "keyframes_optimized.json";

  Result result;
  json loops = {{"enabled", config.enabled}, {"candidates", json::array()}};
  if (!config.enabled) {
    // Ground-Odom for the ablation: optimize's trajectory as it is.
    const io::Trajectory t = io::read_tum(opt_tum);
    ctx.qa.input(opt_tum, "optimize trajectory");
    io::write_tum(out_tum, t);
    ctx.qa.output(out_tum);
    io::write_artifact(loops_file, loops, "groundslam.loops", 1);
    ctx.qa.output(loops_file);
    ctx.qa.warn("loop closure switched off (loop-close.enabled: false): the trajectory is optimize's");
    ctx.qa.count("candidates", 0);
    ctx.qa.count("accepted", 0);
    ctx.qa.quality()["enabled"] = false;
    return result;
  }

  const json opt = io::read_artifact(opt_file, "groundslam.keyframes_optimized", 1);
  ctx.qa.input(opt_file, "Ground-Odom graph");
  pose_graph::Graph graph;
  bool ground = true;
  std::string plane_residual = "cp";  // the ground factors as optimize solved them
  double parallel_floors_sigma_deg = 0.0;
  bool distance_normals = false;
  try {
    graph = pose_graph::graph_from_json(opt.at("graph"), opt_file);
    ground = opt.at("ground").get<bool>();
    const json solver = opt.value("solver", json::object());
    plane_residual = solver.value("plane_residual", plane_residual);
    parallel_floors_sigma_deg = solver.value("parallel_floors_sigma_deg", parallel_floors_sigma_deg);
    distance_normals = solver.value("distance_normals", distance_normals);
  } catch (const json::exception& e) {
    throw InputError(opt_file, std::string("malformed: ") + e.what());
  }
  const io::Keyframes kfs = io::read_keyframes(kf_file);
  ctx.qa.input(kf_file, "keyframes");
  if (kfs.keyframes.size() != graph.T_world_kf.size())
    throw InputError(opt_file, strf("graph has %zu key-frames, %s has %zu", graph.T_world_kf.size(),
                                    kf_file.c_str(), kfs.keyframes.size()));
  const io::Trajectory odom = io::read_tum(odom_file);
  ctx.qa.input(odom_file, "odometry trajectory");
  for (const io::Keyframe& k : kfs.keyframes)
    if (k.scan < 0 || size_t(k.scan) >= odom.size())
      throw InputError(kf_file, strf("key-frame %d names scan %d but %s has %zu poses", k.id, k.scan, odom_file.c_str(),
                                     odom.size()));

  std::vector<int> floor_of(graph.T_world_kf.size(), -1);
  if (fs::exists(floors_file)) {
    const json floors = io::read_artifact(floors_file, "groundslam.floors", 1);
    ctx.qa.input(floors_file, "floors");
    try {
      for (const json& f : floors.at("floors")) {
        const int id = json_int(f, "id", floors_file, "floor", 0);
        for (int k : json_ints(f.at("keyframes"), floors_file, "floor " + std::to_string(id) + ": \"keyframes\""))
          if (k >= 0 && size_t(k) < floor_of.size()) floor_of[size_t(k)] = id;
      }
    } catch (const json::exception& e) {
      throw InputError(floors_file, std::string("malformed floors: ") + e.what());
    }
  } else {
    ctx.qa.warn(floors_file.string() + " missing: no key-frame is on a floor, so no loop candidates");
  }

  result.candidates = find_candidates(graph.T_world_kf, graph.odometry, floor_of, config);
  log::info(strf("%zu loop candidates", result.candidates.size()));
  const fs::path kf_dir = ctx.work / "keyframe-export";
  const auto verify_start = std::chrono::steady_clock::now();
  const double verify_cpu_start = cpu_seconds();
  result.verifications = verify_candidates(
      result.candidates, graph.T_world_kf,
      [&](int k) { return load_local_map(io::local_map_path(kf_dir, k), config.voxel_m); }, config, ctx.threads);
  // Where loop-close's time goes (issue #19): loading and verifying the candidates.
  const json verification = {
      {"wall_s", std::chrono::duration<double>(std::chrono::steady_clock::now() - verify_start).count()},
      {"cpu_s", cpu_seconds() - verify_cpu_start},
      {"parallel_candidates", verification_threads(result.candidates.size(), ctx.threads)}};
  // The decisions in candidate order, serially: the same loops, in the same
  // order, whatever the threads.
  for (size_t k = 0; k < result.candidates.size(); ++k) {
    const Candidate& c = result.candidates[k];
    const Verification& v = result.verifications[k];
    if (v.accepted) {
      graph.loops.push_back({c.from, c.to, v.T_from_to, v.cov});
      ++result.accepted;
    }
    loops["candidates"].push_back(candidate_json(c, v, guess_of(graph.T_world_kf, c)));
  }
  if (!result.candidates.empty()) ctx.qa.input(ctx.work / "keyframe-export", "local maps");

  std::vector<Eigen::Isometry3d> final_poses = graph.T_world_kf;
  if (result.accepted > 0) {
    pose_graph::SolverOptions so;
    so.use_planes = ground;
    so.loop_loss = config.loss;
    so.loop_loss_scale = config.loss_scale;
    so.loop_loss_annealing = config.annealing;
    so.max_iterations = config.max_iterations;
    so.landmark_frame = config.landmark_frame;
    so.min_world_cp_norm_m = config.min_world_cp_norm_m;
    so.plane_covariance_updates = config.plane_covariance_updates;
    so.plane_loss = config.plane_loss;
    so.plane_loss_scale = config.plane_loss_scale;
    // The ground factors as optimize solved them (its tilt priors are in the graph).
    so.plane_residual = plane_residual;
    so.parallel_floors_sigma_deg = parallel_floors_sigma_deg;
    so.distance_normals = distance_normals;
    // The graph's odometry edges come without the tilt-rate bias optimize
    // solved against the tilt priors; it is not solved again (a zero-mean
    // prior here would pull the total towards optimize's value, not 0).
    so.tilt_rate_bias_sigma_deg_per_m = 0.0;
    so.threads = ctx.threads;
    result.solve = pose_graph::optimize(graph, so);
    if (!result.solve.usable) throw std::runtime_error("Ceres returned no usable solution: " + result.solve.termination);
    if (!result.solve.converged) ctx.qa.warn("LM did not converge: " + result.solve.termination);
    result.reoptimized = true;
    final_poses = result.solve.graph.T_world_kf;
    // Each accepted loop's residual after the joint solve and the weight the robust loss left it.
    size_t l = 0;
    for (json& c : loops["candidates"])
      if (c["accepted"].get<bool>()) {
        c["chi2_after"] = result.solve.loop_chi2[l];
        c["weight_after"] = result.solve.loop_weight[l];
        ++l;
      }
    log::info(result.solve.termination);
  } else {
    ctx.qa.warn(result.candidates.empty() ? "no loop candidates: the trajectory is optimize's"
                                          : "no loop candidate verified: the trajectory is optimize's");
    result.solve.graph = graph;
    result.solve.usable = result.solve.converged = true;
    pose_graph::SolverOptions so;
    so.use_planes = ground;
    so.landmark_frame = config.landmark_frame;
    so.min_world_cp_norm_m = config.min_world_cp_norm_m;
    so.parallel_floors_sigma_deg = parallel_floors_sigma_deg;
    result.solve.before = result.solve.after = pose_graph::evaluate(graph, so);
  }

  io::write_artifact(loops_file, loops, "groundslam.loops", 1);
  ctx.qa.output(loops_file);
  write_trajectory(out_tum, odom, kfs, final_poses);
  ctx.qa.output(out_tum);
  json g = opt;
  g.erase("schema");
  g.erase("version");
  g["loops"] = true;
  g["graph"] = pose_graph::graph_to_json(result.solve.graph);
  if (result.reoptimized) g["landmarks"] = pose_graph::landmarks_world_json(result.solve.graph);  // the floors' planes after the loops
  g["residuals"] = {{"before", pose_graph::stats_to_json(result.solve.before)},
                    {"after", pose_graph::stats_to_json(result.solve.after)}};
  for (size_t k = 0; k < g["keyframes"].size() && k < final_poses.size(); ++k) {
    const Eigen::Isometry3d& T = final_poses[k];
    const Eigen::Isometry3d& T0 = kfs.keyframes[k].T_world_kf;
    g["keyframes"][k]["T_world_kf"] = pose_graph::pose_json(T);
    g["keyframes"][k]["correction_translation_m"] = (T.translation() - T0.translation()).norm();
    g["keyframes"][k]["correction_rotation_deg"] = rotation_angle((T0.inverse() * T).linear()) / kDeg;
  }
  // The re-solve's figures over optimize's: what it solved with (ground
  // factor, normals, parallel floors, the tilt-rate bias) stays on record.
  if (result.reoptimized)
    g["solver"].update({{"converged", result.solve.converged},       {"usable", result.solve.usable},
                        {"termination", result.solve.termination},   {"iterations", result.solve.iterations},
                        {"solves", result.solve.solves},             {"plane_factors", result.solve.plane_factors},
                        {"cost_initial", result.solve.cost_initial}, {"cost_final", result.solve.cost_final},
                        {"F_initial", result.solve.before.total_chi2}, {"F_final", result.solve.after.total_chi2}});
  io::write_artifact(out_graph, g, "groundslam.keyframes_optimized", 1);
  ctx.qa.output(out_graph);

  ctx.qa.count("keyframes", double(graph.T_world_kf.size()));
  ctx.qa.count("candidates", double(result.candidates.size()));
  ctx.qa.count("accepted", double(result.accepted));
  ctx.qa.count("rejected", double(result.candidates.size() - size_t(result.accepted)));
  json& q = ctx.qa.quality();
  q["enabled"] = true;
  q["ground"] = ground;
  q["reoptimized"] = result.reoptimized;
  q["landmark_frame"] = config.landmark_frame;
  q["verification"] = verification;
  if (result.reoptimized) {
    q["termination"] = result.solve.termination;
    q["cost_initial"] = result.solve.cost_initial;
    q["cost_final"] = result.solve.cost_final;
    q["iterations"] = result.solve.iterations;
    q["residuals_before"] = pose_graph::stats_to_json(result.solve.before);
    q["residuals_after"] = pose_graph::stats_to_json(result.solve.after);
    int down = 0;
    for (double w : result.solve.loop_weight) down += w < 0.1;
    q["loops_downweighted"] = down;  // accepted loops the robust loss left with weight < 0.1
  }
  log::info(strf("%zu candidates, %d accepted", result.candidates.size(), result.accepted));
  return result;
}

}  // namespace gs::loop_close
