// The pose graph's Ceres solve (pose_graph.hpp): building the problem from the
// factors of pose_graph_factors.hpp, the solve, its statistics, and the poses
// carried to the scans.
#include <ceres/ceres.h>

#include <algorithm>
#include <array>
#include <cassert>
#include <cmath>
#include <stdexcept>

#include "pipeline/plane.hpp"
#include "pipeline/pose_graph.hpp"
#include "pipeline/pose_graph_factors.hpp"

namespace gs::pose_graph {
using namespace internal;
namespace {

template <int N>
bool positive_definite(const Eigen::Matrix<double, N, N>& m) {
  if (!m.allFinite()) return false;
  Eigen::LLT<Eigen::Matrix<double, N, N>> llt(0.5 * (m + m.transpose()));
  return llt.info() == Eigen::Success;
}

ceres::LossFunction* make_loss(const std::string& name, double scale) {
  if (name == "none") return nullptr;
  if (name == "huber") return new ceres::HuberLoss(scale);
  if (name == "cauchy") return new ceres::CauchyLoss(scale);
  throw std::invalid_argument("unknown robust loss '" + name + "' (none, huber, cauchy)");
}

// ρ'(s) of the loss at s = ‖S r‖²: the weight the residual ends up with.
double loss_weight(const std::string& name, double scale, double s) {
  if (name == "huber") return s <= scale * scale ? 1.0 : scale / std::sqrt(s);
  if (name == "cauchy") return 1.0 / (1.0 + s / (scale * scale));
  return 1.0;
}

// Which landmarks take the world form (1) and which the anchored one (0) at
// the graph's estimate: the world form unless options say anchor, or the
// landmark's ‖Π^w‖ is below min_world_cp_norm_m (CP's singularity).
std::vector<char> world_form(const Graph& graph, const SolverOptions& options) {
  if (options.landmark_frame != "world" && options.landmark_frame != "anchor")
    throw std::invalid_argument("unknown landmark_frame '" + options.landmark_frame + "' (world, anchor)");
  std::vector<char> out(graph.landmarks.size(), 0);
  if (options.landmark_frame != "world") return out;
  for (size_t l = 0; l < graph.landmarks.size(); ++l) {
    const PlaneLandmark& lm = graph.landmarks[l];
    const Eigen::Vector3d cp_w = transform_cp(lm.cp_anchor, graph.T_world_kf[size_t(lm.anchor)].inverse());
    out[l] = cp_w.norm() >= options.min_world_cp_norm_m;
  }
  return out;
}

// The landmark's solve parameter: Π^w (world form) or Π^a.
Eigen::Vector3d landmark_parameter(const Graph& graph, size_t l, bool world) {
  const PlaneLandmark& lm = graph.landmarks[l];
  return world ? transform_cp(lm.cp_anchor, graph.T_world_kf[size_t(lm.anchor)].inverse()) : lm.cp_anchor;
}

// The eq. (19) residual of observation o of landmark l in its form.
Eigen::Vector3d plane_residual_of(const Graph& graph, size_t l, const PlaneObservation& o, bool world) {
  const PlaneLandmark& lm = graph.landmarks[l];
  if (world) return plane_residual(landmark_parameter(graph, l, true), graph.T_world_kf[size_t(o.keyframe)], o.cp_kf);
  return anchored_plane_residual(lm.cp_anchor, graph.T_world_kf[size_t(lm.anchor)],
                                 graph.T_world_kf[size_t(o.keyframe)], o.cp_kf);
}

// Σ_r of every plane observation at the given graph: [landmark][observation].
std::vector<std::vector<Eigen::Matrix3d>> plane_covariances(const Graph& graph, const std::vector<char>& world) {
  std::vector<std::vector<Eigen::Matrix3d>> out(graph.landmarks.size());
  for (size_t l = 0; l < graph.landmarks.size(); ++l) {
    const PlaneLandmark& lm = graph.landmarks[l];
    for (const PlaneObservation& o : lm.observations)
      out[l].push_back(world[l] ? world_plane_residual_covariance(Eigen::Vector3d::Zero(),
                                                                  graph.T_world_kf[size_t(o.keyframe)], o)
                                : plane_residual_covariance(lm.cp_anchor, graph.T_world_kf[size_t(lm.anchor)],
                                                            graph.T_world_kf[size_t(o.keyframe)], o));
  }
  return out;
}

double median_of(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + long(mid), v.end());
  return v[mid];
}

void finish(FactorStats* s, std::vector<double> chi2, double sum_t2, double sum_r2) {
  s->count = int(chi2.size());
  if (chi2.empty()) return;
  for (double c : chi2) {
    s->chi2_sum += c;
    s->chi2_max = std::max(s->chi2_max, c);
  }
  s->chi2_mean = s->chi2_sum / double(chi2.size());
  s->chi2_median = median_of(std::move(chi2));
  s->rms_translation_m = std::sqrt(sum_t2 / double(s->count));
  s->rms_rotation_deg = std::sqrt(sum_r2 / double(s->count)) * kRadToDeg;
}

FactorStats edge_stats(const Graph& graph, const std::vector<RelativeEdge>& edges,
                       std::vector<double>* chi2_out = nullptr) {
  FactorStats s;
  std::vector<double> chi2;
  double sum_t2 = 0.0, sum_r2 = 0.0;
  for (const RelativeEdge& e : edges) {
    const Eigen::Isometry3d& T_wa = graph.T_world_kf[size_t(e.from)];
    const Eigen::Isometry3d& T_wb = graph.T_world_kf[size_t(e.to)];
    const Vector6d r = relative_pose_residual(T_wa, T_wb, e.T_from_to);
    chi2.push_back(r.dot(e.cov.inverse() * r));
    const Eigen::Isometry3d E = e.T_from_to.inverse() * T_wa.inverse() * T_wb;
    sum_t2 += E.translation().squaredNorm();
    sum_r2 += r.head<3>().squaredNorm();
  }
  if (chi2_out) *chi2_out = chi2;
  finish(&s, std::move(chi2), sum_t2, sum_r2);
  return s;
}

// The landmark pairs of the parallel-floor factors: every floor landmark in
// the world form with the first one (the floor of the earliest anchor).
std::vector<std::pair<size_t, size_t>> parallel_pairs(const Graph& graph, const std::vector<char>& world) {
  std::vector<size_t> floors;
  for (size_t l = 0; l < graph.landmarks.size(); ++l)
    if (graph.landmarks[l].floor >= 0 && world[l]) floors.push_back(l);
  std::vector<std::pair<size_t, size_t>> pairs;
  if (floors.empty()) return pairs;
  const size_t first = *std::min_element(floors.begin(), floors.end(), [&](size_t a, size_t b) {
    return graph.landmarks[a].anchor < graph.landmarks[b].anchor;
  });
  for (size_t l : floors)
    if (l != first) pairs.emplace_back(first, l);
  return pairs;
}

GraphStats graph_stats(const Graph& graph, const SolverOptions& options,
                       const std::vector<std::vector<Eigen::Matrix3d>>& plane_cov, const std::vector<char>& world) {
  GraphStats st;
  st.odometry = edge_stats(graph, graph.odometry);
  st.loops = edge_stats(graph, graph.loops);
  if (options.use_planes) {
    std::vector<double> chi2;
    double sum2 = 0.0, max_m = 0.0;
    for (size_t l = 0; l < graph.landmarks.size(); ++l) {
      const PlaneLandmark& lm = graph.landmarks[l];
      for (size_t k = 0; k < lm.observations.size(); ++k) {
        const PlaneObservation& o = lm.observations[k];
        const Eigen::Vector3d r = plane_residual_of(graph, l, o, world[l]);
        chi2.push_back(r.dot(plane_cov[l][k].inverse() * r));
        sum2 += r.squaredNorm();
        max_m = std::max(max_m, r.norm());
      }
    }
    finish(&st.planes, std::move(chi2), 0.0, 0.0);
    if (st.planes.count > 0) st.planes.rms_m = std::sqrt(sum2 / st.planes.count);
    st.planes.max_m = max_m;
  }
  if (options.use_tilts) {
    std::vector<double> chi2;
    double sum_r2 = 0.0;
    for (const TiltObservation& o : graph.tilts) {
      const Eigen::Vector3d r = tilt_residual(graph.T_world_kf[size_t(o.keyframe)], o);
      chi2.push_back(r.squaredNorm() / (o.sigma_rad * o.sigma_rad));
      sum_r2 += r.squaredNorm();
    }
    finish(&st.tilts, std::move(chi2), 0.0, sum_r2);
  }
  if (options.use_planes && options.parallel_floors_sigma_deg > 0) {
    std::vector<double> chi2;
    double sum_r2 = 0.0;
    const double sigma = options.parallel_floors_sigma_deg / kRadToDeg;
    for (const auto& [a, b] : parallel_pairs(graph, world)) {
      const Eigen::Vector3d na = landmark_parameter(graph, a, true).normalized();
      const Eigen::Vector3d nb = landmark_parameter(graph, b, true).normalized();
      const Eigen::Vector3d r = na - (na.dot(nb) < 0 ? -nb : nb);
      chi2.push_back(r.squaredNorm() / (sigma * sigma));
      sum_r2 += r.squaredNorm();
    }
    finish(&st.parallel, std::move(chi2), 0.0, sum_r2);
  }
  st.total_chi2 = st.odometry.chi2_sum + st.loops.chi2_sum + st.planes.chi2_sum + st.tilts.chi2_sum +
                  st.parallel.chi2_sum;
  return st;
}

}  // namespace

void validate(const Graph& graph) {
  const int n = int(graph.T_world_kf.size());
  auto check_kf = [&](int k, const std::string& what) {
    if (k < 0 || k >= n)
      throw std::invalid_argument(what + " names key-frame " + std::to_string(k) + " of " +
                                  std::to_string(n));
  };
  for (const auto* edges : {&graph.odometry, &graph.loops})
    for (const RelativeEdge& e : *edges) {
      const std::string what = "edge " + std::to_string(e.from) + "->" + std::to_string(e.to);
      check_kf(e.from, what);
      check_kf(e.to, what);
      if (e.from == e.to) throw std::invalid_argument(what + " joins a key-frame to itself");
      if (!positive_definite<6>(e.cov)) throw std::invalid_argument(what + ": covariance not positive definite");
    }
  for (const PlaneLandmark& lm : graph.landmarks) {
    const std::string what = "landmark " + std::to_string(lm.id);
    check_kf(lm.anchor, what + " anchor");
    if (!(lm.cp_anchor.norm() > kMinCpNorm))
      throw std::invalid_argument(what + ": CP at the singularity (|Π| ~ 0) in its anchor frame");
    for (const PlaneObservation& o : lm.observations) {
      check_kf(o.keyframe, what + " observation");
      if (!(o.cp_kf.norm() > kMinCpNorm))
        throw std::invalid_argument(what + ": observation of key-frame " + std::to_string(o.keyframe) +
                                    " at the singularity (|Π| ~ 0)");
      if (!positive_definite<3>(o.cov))
        throw std::invalid_argument(what + ": observation of key-frame " + std::to_string(o.keyframe) +
                                    " has a covariance that is not positive definite");
    }
  }
  for (const TiltObservation& o : graph.tilts) {
    check_kf(o.keyframe, "tilt prior");
    if (!(o.sigma_rad > 0) || std::abs(o.up_kf.norm() - 1) > 1e-6 || std::abs(o.up_world.norm() - 1) > 1e-6)
      throw std::invalid_argument("tilt prior of key-frame " + std::to_string(o.keyframe) +
                                  ": sigma must be > 0 and the up vectors unit");
  }
}

GraphStats evaluate(const Graph& graph, const SolverOptions& options) {
  validate(graph);
  const std::vector<char> world = world_form(graph, options);
  return graph_stats(graph, options, plane_covariances(graph, world), world);
}

SolveResult optimize(const Graph& graph, const SolverOptions& options) {
  validate(graph);
  SolveResult result;
  result.graph = graph;
  result.fixed_keyframe = options.fixed_keyframe;
  result.plane_residual = options.plane_residual;
  result.parallel_floors_sigma_deg = options.parallel_floors_sigma_deg;
  result.distance_normals = options.distance_normals;
  const std::vector<char> world = world_form(graph, options);
  auto plane_cov = plane_covariances(graph, world);  // at the initial estimate (updated between solves)
  result.before = graph_stats(graph, options, plane_cov, world);

  std::vector<PoseBlock> poses;
  poses.reserve(graph.T_world_kf.size());
  for (const Eigen::Isometry3d& T : graph.T_world_kf) poses.push_back(to_block(T));
  // Π^w (world form, from the initial estimate of the anchor, its first observer) or Π^a.
  std::vector<Eigen::Vector3d> cps;
  for (size_t l = 0; l < graph.landmarks.size(); ++l) cps.push_back(landmark_parameter(graph, l, world[l]));

  Se3Manifold manifold;
  ceres::Problem::Options problem_options;
  problem_options.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(problem_options);
  auto pose = [&](int k) {
    double* x = poses[size_t(k)].data();
    if (!problem.HasParameterBlock(x)) problem.AddParameterBlock(x, 7, &manifold);
    return x;
  };

  // The odometry's tilt-rate bias [rad/m], estimated against the tilt priors
  // (without them a bias turning the whole chain led LM from a start with
  // every plane many σ off into a wrong minimum: optimize_test's 3 m drift).
  const bool with_bias = options.tilt_rate_bias_sigma_deg_per_m > 0 && options.use_tilts && !graph.tilts.empty() &&
                         !graph.odometry.empty();
  result.tilt_rate_bias_sigma_deg_per_m = with_bias ? options.tilt_rate_bias_sigma_deg_per_m : 0.0;
  std::array<double, 2> bias = {0.0, 0.0};
  for (const RelativeEdge& e : graph.odometry) {
    if (with_bias)
      problem.AddResidualBlock(BiasedRelativePoseFactor::create(e), nullptr, pose(e.from), pose(e.to), bias.data());
    else
      problem.AddResidualBlock(RelativePoseFactor::create(e), nullptr, pose(e.from), pose(e.to));
  }
  if (with_bias)
    problem.AddResidualBlock(BiasPriorFactor::create(options.tilt_rate_bias_sigma_deg_per_m / kRadToDeg), nullptr,
                             bias.data());
  // Loops under a loss wrapper, so that the annealing below can change its scale.
  std::vector<ceres::LossFunctionWrapper*> loop_losses;
  for (const RelativeEdge& e : graph.loops) {
    ceres::LossFunction* loss = make_loss(options.loop_loss, options.loop_loss_scale);
    if (loss) {
      loop_losses.push_back(new ceres::LossFunctionWrapper(loss, ceres::TAKE_OWNERSHIP));
      loss = loop_losses.back();
    }
    problem.AddResidualBlock(RelativePoseFactor::create(e), loss, pose(e.from), pose(e.to));
  }
  std::vector<std::vector<WhitenedPlaneFactor*>> plane_factors(graph.landmarks.size());
  if (options.use_planes) {
    for (size_t l = 0; l < graph.landmarks.size(); ++l) {
      const PlaneLandmark& lm = graph.landmarks[l];
      (world[l] ? result.world_landmarks : result.anchored_landmarks) += 1;
      for (size_t k = 0; k < lm.observations.size(); ++k) {
        const PlaneObservation& o = lm.observations[k];
        ceres::LossFunction* loss = make_loss(options.plane_loss, options.plane_loss_scale);
        if (world[l] && options.plane_residual == "distance") {
          const Eigen::Vector3d n_j = o.cp_kf.normalized();
          const double d = cps[l].norm();
          const double side = d - cps[l].dot(graph.T_world_kf[size_t(o.keyframe)].translation()) / d >= 0 ? 1.0 : -1.0;
          problem.AddResidualBlock(HeightFactor::create(o.cp_kf.norm(), side, std::sqrt(n_j.dot(o.cov * n_j))), loss,
                                   cps[l].data(), pose(o.keyframe));
          if (options.distance_normals)
            problem.AddResidualBlock(NormalFactor::create(o, side),
                                     make_loss(options.plane_loss, options.plane_loss_scale), cps[l].data(),
                                     pose(o.keyframe));
        } else if (world[l]) {
          auto* f = new WorldPlaneFactor(o.cp_kf, plane_cov[l][k]);
          problem.AddResidualBlock(f, loss, cps[l].data(), pose(o.keyframe));
          plane_factors[l].push_back(f);
        } else if (o.keyframe == lm.anchor) {
          auto* f = new PlaneAtAnchorFactor(o.cp_kf, plane_cov[l][k]);
          problem.AddResidualBlock(f, loss, cps[l].data());
          plane_factors[l].push_back(f);
        } else {
          auto* f = new PlaneFactor(o.cp_kf, plane_cov[l][k]);
          problem.AddResidualBlock(f, loss, cps[l].data(), pose(lm.anchor), pose(o.keyframe));
          plane_factors[l].push_back(f);
        }
        ++result.plane_factors;
      }
    }
  }
  // Height factors alone leave a landmark's normal free about the line of
  // its key-frames (a ramp driven straight, a single observation): without
  // the normal factors a weak prior holds it at the initial estimate (a
  // landmark's own observations, under the levelled poses) there.
  if (options.use_planes && options.plane_residual == "distance" && !options.distance_normals)
    for (size_t l = 0; l < graph.landmarks.size(); ++l)
      if (world[l]) {
        const Eigen::Vector3d n0 = cps[l].normalized();
        problem.AddResidualBlock(NormalPriorFactor::create(n0, options.distance_normal_sigma_deg / kRadToDeg), nullptr,
                                 cps[l].data());
      }
  if (options.use_tilts)
    for (const TiltObservation& o : graph.tilts) {
      problem.AddResidualBlock(TiltFactor::create(o), nullptr, pose(o.keyframe));
      ++result.tilt_factors;
    }
  if (options.use_planes && options.parallel_floors_sigma_deg > 0)
    for (const auto& [a, b] : parallel_pairs(graph, world)) {
      const double sign = cps[a].dot(cps[b]) < 0 ? -1.0 : 1.0;
      problem.AddResidualBlock(ParallelFactor::create(sign, options.parallel_floors_sigma_deg / kRadToDeg), nullptr,
                               cps[a].data(), cps[b].data());
      ++result.parallel_factors;
    }
  // The graph at the current values of the parameter blocks (Π^a stored).
  auto current_graph = [&]() {
    Graph g = graph;
    for (size_t k = 0; k < poses.size(); ++k) g.T_world_kf[k] = from_block(poses[k].data());
    for (size_t l = 0; l < cps.size(); ++l)
      g.landmarks[l].cp_anchor = world[l] ? transform_cp(cps[l], g.T_world_kf[size_t(g.landmarks[l].anchor)]) : cps[l];
    return g;
  };
  // Gauge freedom (the graph is invariant to one global SE(3)): fix one pose.
  if (!poses.empty() && options.fixed_keyframe >= 0 && options.fixed_keyframe < int(poses.size()) &&
      problem.HasParameterBlock(poses[size_t(options.fixed_keyframe)].data()))
    problem.SetParameterBlockConstant(poses[size_t(options.fixed_keyframe)].data());

  if (problem.NumResidualBlocks() > 0) {
    ceres::Solver::Options so;
    so.minimizer_type = ceres::TRUST_REGION;
    so.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;  // eq. (18) by LM
    so.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    so.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
    so.max_num_iterations = options.max_iterations;
    so.function_tolerance = options.function_tolerance;
    so.gradient_tolerance = options.gradient_tolerance;
    so.parameter_tolerance = options.parameter_tolerance;
    so.num_threads = std::max(1, options.threads);
    so.logging_type = ceres::SILENT;
    so.minimizer_progress_to_stdout = false;
    // Graduated non-convexity on the loops' robust loss: from the odometry's
    // estimate a true loop can be many σ off (the drift it corrects), and a
    // loss at its final scale would reject it along with the wrong ones. So
    // the loss starts wide (the worst loop within its quadratic zone, i.e.
    // plain least squares), then narrows by loop_loss_annealing_factor each
    // solve down to loop_loss_scale: the loops that agree with the rest pull
    // the graph together, the one that disagrees ends far out on the loss.
    std::vector<double> scales;
    if (!loop_losses.empty() && options.loop_loss_annealing) {
      std::vector<double> chi2;
      edge_stats(graph, graph.loops, &chi2);
      const double worst = *std::max_element(chi2.begin(), chi2.end());
      for (double c = std::sqrt(worst); c > options.loop_loss_scale && scales.size() < 12;
           c /= options.loop_loss_annealing_factor)
        scales.push_back(c);
    }
    scales.push_back(options.loop_loss_scale);
    // Σ_r recomputed at the current estimate between solves; the last
    // plane_covariance_updates solves are at the final loop scale.
    if (result.plane_factors > 0)
      for (int u = 0; u < options.plane_covariance_updates; ++u) scales.push_back(options.loop_loss_scale);
    for (size_t round = 0; round < scales.size(); ++round) {
      if (round > 0 && result.plane_factors > 0 && options.plane_covariance_updates > 0) {
        plane_cov = plane_covariances(current_graph(), world);
        for (size_t l = 0; l < plane_factors.size(); ++l)
          for (size_t k = 0; k < plane_factors[l].size(); ++k) plane_factors[l][k]->set_covariance(plane_cov[l][k]);
      }
      for (ceres::LossFunctionWrapper* w : loop_losses)
        w->Reset(make_loss(options.loop_loss, scales[round]), ceres::TAKE_OWNERSHIP);
      ceres::Solver::Summary summary;
      ceres::Solve(so, &problem, &summary);
      if (round == 0) result.cost_initial = summary.initial_cost;
      result.termination = summary.BriefReport();
      result.converged = summary.termination_type == ceres::CONVERGENCE;
      result.usable = summary.IsSolutionUsable();
      result.iterations += summary.num_successful_steps + summary.num_unsuccessful_steps;
      result.cost_final = summary.final_cost;
      if (!result.usable) break;
    }
    result.solves = int(scales.size());
  } else {
    result.termination = "nothing to optimize (no residuals)";
    result.converged = result.usable = true;
  }

  if (result.usable) {
    result.graph = current_graph();
    const Eigen::Vector2d b(bias[0], bias[1]);
    result.tilt_rate_bias_deg_per_m = b * kRadToDeg;
    for (RelativeEdge& e : result.graph.odometry) e = unbiased(e, b);
  }
  result.after = graph_stats(result.graph, options, plane_cov, world);
  edge_stats(result.graph, result.graph.loops, &result.loop_chi2);
  for (double c : result.loop_chi2) result.loop_weight.push_back(loss_weight(options.loop_loss, options.loop_loss_scale, c));
  return result;
}

// ---------------------------------------------------------------------------

std::vector<Eigen::Isometry3d> carry_to_scans(const std::vector<Eigen::Isometry3d>& T_world_scan_odometry,
                                              const std::vector<int>& keyframe_scans,
                                              const std::vector<Eigen::Isometry3d>& T_world_kf_odometry,
                                              const std::vector<Eigen::Isometry3d>& T_world_kf_optimized) {
  assert(keyframe_scans.size() == T_world_kf_odometry.size());
  assert(keyframe_scans.size() == T_world_kf_optimized.size());
  std::vector<Eigen::Isometry3d> out;
  out.reserve(T_world_scan_odometry.size());
  if (keyframe_scans.empty()) return T_world_scan_odometry;
  size_t k = 0;
  for (size_t s = 0; s < T_world_scan_odometry.size(); ++s) {
    while (k + 1 < keyframe_scans.size() && keyframe_scans[k + 1] <= int(s)) ++k;
    const Eigen::Isometry3d correction = T_world_kf_optimized[k] * T_world_kf_odometry[k].inverse();
    Eigen::Isometry3d T = correction * T_world_scan_odometry[s];
    T.linear() = Eigen::Quaterniond(T.linear()).normalized().toRotationMatrix();
    out.push_back(T);
  }
  return out;
}

}  // namespace gs::pose_graph
