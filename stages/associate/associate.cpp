#include "stages/associate/associate.hpp"

#include <algorithm>
#include <climits>
#include <cmath>
#include <limits>

#include "io/deskew_tilt.hpp"
#include "io/json_artifact.hpp"
#include "io/session.hpp"
#include "io/tilt_check.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"
#include "pipeline/plane.hpp"
#include "stages/associate/tilt_check.hpp"

namespace gs::associate {
namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {
constexpr double kDeg = 3.14159265358979323846 / 180.0;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

double mahalanobis(const Eigen::Vector3d& delta, const Eigen::Matrix3d& S) {
  return delta.dot(S.ldlt().solve(delta));  // eq. (15): ΔΠᵀ Ω ΔΠ, Ω = S⁻¹
}

// Covariance of T⁻¹ from that of T (right perturbations): (T Exp(ξ))⁻¹ = T⁻¹ Exp(−Ad(T) ξ).
Matrix6d inverse_covariance(const Eigen::Isometry3d& T, const Matrix6d& cov) {
  const Matrix6d Ad = se3_adjoint(T);
  return Ad * cov * Ad.transpose();
}

// Relative pose covariance along the odometry chain, key-frames a < b.
struct Chain {
  explicit Chain(const io::Keyframes& kfs) : next(kfs.keyframes.size(), nullptr) {
    for (const io::KeyframeEdge& e : kfs.edges)
      if (e.to == e.from + 1) next[size_t(e.from)] = &e;
  }
  std::vector<const io::KeyframeEdge*> next;  // next[k]: the edge k → k+1
  // Covariance of T_a_b composed along the edges a → b; zero when the
  // odometry's uncertainty is neglected (`with` false, as the paper does).
  Matrix6d cov(int a, int b, bool with = true) const {
    Matrix6d c = Matrix6d::Zero();
    if (!with || a == b) return c;
    for (int k = a; k < b; ++k)
      if (!next[size_t(k)])
        throw InputError(strf("keyframes.json has no edge %d -> %d (needed for the association's pose covariance)", k, k + 1));
    for (int k = a; k < b; ++k) c = compose_covariance(c, next[size_t(k)]->T_from_to, next[size_t(k)]->cov);
    return c;
  }
};
}  // namespace

void AssociateConfig::validate() const {
  auto require = [](bool ok, const std::string& what) {
    if (!ok) throw ConfigError("associate." + what);
  };
  require(probability > 0 && probability < 1, "probability must be in (0, 1)");
  require(level_max_angle_deg > 0 && level_max_angle_deg < 90, "level_max_angle_deg must be in (0, 90)");
  require(floor_min_keyframes >= 1, "floor_min_keyframes must be >= 1");
  require(floor_merge_sigma > 0, "floor_merge_sigma must be > 0");
  require(floor_merge_min_m >= 0 && floor_merge_max_m >= floor_merge_min_m,
          "floor_merge_min_m must be >= 0 and <= floor_merge_max_m");
  require(floor_merge_max_angle_deg > 0, "floor_merge_max_angle_deg must be > 0");
  require(tilt_rate_bias_sigma_deg_per_m >= 0, "tilt_rate_bias_sigma_deg_per_m must be >= 0");
  require(tilt_check_window_keyframes >= 1, "tilt_check_window_keyframes must be >= 1");
  require(tilt_check_probability > 0 && tilt_check_probability < 1, "tilt_check_probability must be in (0, 1)");
  require(tilt_check_run_probability > 0 && tilt_check_run_probability < 1, "tilt_check_run_probability must be in (0, 1)");
  require(tilt_check_max_inflation >= 1, "tilt_check_max_inflation must be >= 1");
  require(tilt_check_floor_sigma_deg >= 0, "tilt_check_floor_sigma_deg must be >= 0");
  require(tilt_check_max_dropped_share >= 0 && tilt_check_max_dropped_share <= 1,
          "tilt_check_max_dropped_share must be in [0, 1]");
}

Matrix6d compose_covariance(const Matrix6d& cov_ab, const Eigen::Isometry3d& T_b_c, const Matrix6d& cov_bc) {
  // T_a_b Exp(ξ1) T_b_c Exp(ξ2) = T_a_b T_b_c Exp(Ad(T_c_b) ξ1) Exp(ξ2).
  const Matrix6d Ad = se3_adjoint(T_b_c.inverse());
  return Ad * cov_ab * Ad.transpose() + cov_bc;
}

Gate consecutive_test(const Observation& prev, const Observation& cur, const Eigen::Isometry3d& T_prev_cur,
                      const Matrix6d& cov_T, double threshold) {
  // f(Π^{i+1}, T_i^{i+1}): the plane of i+1 in frame i; T_i^{i+1} maps frame i into i+1,
  // i.e. T_cur_prev in DESIGN.md's naming.
  const Eigen::Isometry3d T_cur_prev = T_prev_cur.inverse();
  const Eigen::Vector3d delta = prev.cp_kf - transform_cp(cur.cp_kf, T_cur_prev);  // eq. (14)
  const Eigen::Matrix3d J = transform_cp_jacobian_plane(cur.cp_kf, T_cur_prev);     // eq. (17)
  // eq. (16), propagated as J Σ Jᵀ; ∂ΔΠ/∂Π^i = I.
  Eigen::Matrix3d S = prev.cov + J * cur.cov * J.transpose();
  if (!cov_T.isZero()) {
    const Matrix36d JT = transform_cp_jacobian_pose(cur.cp_kf, T_cur_prev);
    S += JT * inverse_covariance(T_prev_cur, cov_T) * JT.transpose();  // not in the paper: Σ_T
  }
  const double chi2 = mahalanobis(delta, S);  // eq. (15)
  return {chi2, chi2 <= threshold};
}

Gate running_test(const LandmarkEstimate& est, const Observation& cur, const Eigen::Isometry3d& T_anchor_cur,
                  const Matrix6d& cov_T, double threshold) {
  // The estimate predicted in the current frame, eqs. (3)–(4); the same test as (14)–(16).
  const Eigen::Vector3d delta = cur.cp_kf - transform_cp(est.cp_anchor, T_anchor_cur);
  const Eigen::Matrix3d J = transform_cp_jacobian_plane(est.cp_anchor, T_anchor_cur);  // eq. (17)
  Eigen::Matrix3d S = cur.cov + J * est.cov_anchor * J.transpose();
  if (!cov_T.isZero()) {
    const Matrix36d JT = transform_cp_jacobian_pose(est.cp_anchor, T_anchor_cur);
    S += JT * cov_T * JT.transpose();
  }
  const double chi2 = mahalanobis(delta, S);
  return {chi2, chi2 <= threshold};
}

void fuse(LandmarkEstimate* est, const Observation& cur, const Eigen::Isometry3d& T_anchor_cur,
          const Matrix6d& cov_T) {
  // The observation in the anchor frame (eqs. 3–4) with its covariance J Σ Jᵀ.
  const Eigen::Isometry3d T_cur_anchor = T_anchor_cur.inverse();
  const Eigen::Vector3d x = transform_cp(cur.cp_kf, T_cur_anchor);
  const Eigen::Matrix3d J = transform_cp_jacobian_plane(cur.cp_kf, T_cur_anchor);
  Eigen::Matrix3d C = J * cur.cov * J.transpose();
  if (!cov_T.isZero()) {
    const Matrix36d JT = transform_cp_jacobian_pose(cur.cp_kf, T_cur_anchor);
    C += JT * inverse_covariance(T_anchor_cur, cov_T) * JT.transpose();
  }
  const Eigen::Matrix3d W = C.inverse();
  est->information += W;
  est->information_vector += W * x;
  est->cov_anchor = est->information.inverse();
  est->cp_anchor = est->cov_anchor * est->information_vector;
}

namespace {
// The a-posteriori variance factor of the odometry's vertical drift under
// the poses given: for each landmark, between its first and last observing
// key-frames a < b (there the ground fixes their relative height), r_v the
// odometry chain's translation a → b against the poses', along up (frame a),
// and σ_v² the chain's variance along it (composed edge by edge, as the merge
// tolerance is); the mean of r_v² / σ_v². Over a landmark's whole span, so a
// drift that builds up (a bias the per-edge noise does not hold) shows.
std::pair<double, int> vertical_variance_factor(const io::Keyframes& kfs, const Association& a, const Chain& chain) {
  const auto& K = kfs.keyframes;
  double sum = 0;
  int n = 0;
  for (const Landmark& L : a.landmarks) {
    int first = INT_MAX, last = -1;
    for (const Observation& o : L.observations) first = std::min(first, o.keyframe), last = std::max(last, o.keyframe);
    if (last <= first) continue;
    Eigen::Isometry3d T_odom = Eigen::Isometry3d::Identity();
    bool chained = true;
    for (int k = first; k < last && chained; ++k)
      if (const io::KeyframeEdge* e = chain.next[size_t(k)]) T_odom = T_odom * e->T_from_to;
      else chained = false;
    if (!chained) continue;
    const Matrix6d c = chain.cov(first, last);
    const Eigen::Isometry3d T_solved = K[size_t(first)].T_world_kf.inverse() * K[size_t(last)].T_world_kf;
    const Eigen::Vector3d u = K[size_t(first)].T_world_kf.linear().transpose() * a.up_world;  // up in frame a
    const Eigen::Matrix3d R = T_odom.linear();
    const double var = u.dot(R * c.bottomRightCorner<3, 3>() * R.transpose() * u);
    if (!(var > 0)) continue;
    const double r = u.dot(T_solved.translation() - T_odom.translation());
    sum += r * r / var, ++n;
  }
  return {n > 0 ? sum / n : 0.0, n};
}
}  // namespace

void place_and_merge(const io::Keyframes& kfs, const AssociateConfig& config, Association* a) {
  Association& out = *a;
  out.floors.clear();
  for (Landmark& L : out.landmarks) L.floor = -1;
  const auto& K = kfs.keyframes;
  const Chain chain(kfs);
  auto rel_cov = [&](int a, int b) { return chain.cov(a, b, config.pose_covariance); };
  auto T_rel = [&](int a, int b) { return K[size_t(a)].T_world_kf.inverse() * K[size_t(b)].T_world_kf; };

  // World planes under the key-frame poses given, levels.
  const Eigen::Vector3d up = out.up_world;
  for (Landmark& L : out.landmarks) {
    const Eigen::Isometry3d& T_w_a = K[size_t(L.estimate.anchor)].T_world_kf;
    const HessePlane h = hesse_from_cp(L.estimate.cp_anchor);
    Eigen::Vector3d n_w = T_w_a.linear() * h.n;                 // eq. (3), into the world
    double d_w = h.d + n_w.dot(T_w_a.translation());
    if (n_w.dot(up) < 0) n_w = -n_w, d_w = -d_w;
    L.cp_world = d_w * n_w;                                     // eq. (4)
    L.normal_world = n_w;
    L.level = std::acos(std::min(1.0, n_w.dot(up))) <= config.level_max_angle_deg * kDeg;
    double sum = 0;
    for (const Observation& o : L.observations) {
      const Eigen::Vector3d p = K[size_t(o.keyframe)].T_world_kf.translation();
      const double s = (d_w - n_w.dot(p)) / n_w.dot(up);  // along up from the key-frame to the plane
      sum += up.dot(p + s * up);
    }
    L.height_m = sum / double(L.observations.size());
    L.height_sigma_m = std::sqrt(h.n.dot(L.estimate.cov_anchor * h.n));
  }

  // Floors: level landmarks spanning enough key-frames, merged by height and normal.
  const auto [factor, factor_edges] = vertical_variance_factor(kfs, out, chain);
  out.vertical_variance_factor = factor, out.vertical_residual_edges = factor_edges;
  const double drift_scale = std::max(1.0, factor);
  std::vector<int> candidates;
  for (const Landmark& L : out.landmarks)
    if (L.level && int(L.observations.size()) >= config.floor_min_keyframes) candidates.push_back(L.id);
  std::sort(candidates.begin(), candidates.end(),
            [&](int x, int y) { return out.landmarks[size_t(x)].height_m < out.landmarks[size_t(y)].height_m; });
  auto tolerance = [&](const Landmark& A, const Landmark& B) {
    const int a = std::min(A.estimate.anchor, B.estimate.anchor), b = std::max(A.estimate.anchor, B.estimate.anchor);
    double var = A.height_sigma_m * A.height_sigma_m + B.height_sigma_m * B.height_sigma_m;
    if (config.pose_covariance && a != b) {
      const Matrix6d c = rel_cov(a, b);
      const Eigen::Vector3d u_a = K[size_t(a)].T_world_kf.linear().transpose() * up;  // up in frame a
      // t_a_b + R_a_b v: the translation's covariance in frame a is R_a_b Σ_v R_a_bᵀ.
      const Eigen::Matrix3d R_ab = T_rel(a, b).linear();
      var += drift_scale * u_a.dot(R_ab * c.bottomRightCorner<3, 3>() * R_ab.transpose() * u_a);  // vertical drift
    }
    return std::clamp(config.floor_merge_sigma * std::sqrt(var), config.floor_merge_min_m, config.floor_merge_max_m);
  };
  // A landmark joins a group when its height is within tolerance of every
  // member's and its normal within floor_merge_max_angle_deg of the group's
  // mean normal (weighted by key-frames, as the floor's): against every
  // member, two landmarks tilted 1° either way by a shaking sensor's poses
  // split one floor in two (small16-walk-noimu: 2.2° apart, both 1.1° from
  // the mean of the level's 38 key-frames).
  std::vector<std::vector<int>> groups;
  std::vector<Eigen::Vector3d> group_normals;  // Σ key-frames × normal
  for (int id : candidates) {
    const Landmark& L = out.landmarks[size_t(id)];
    const double w = double(L.observations.size());
    bool placed = false;
    for (size_t gi = 0; gi < groups.size() && !placed; ++gi) {
      bool fits = std::acos(std::min(1.0, L.normal_world.dot(group_normals[gi].normalized()))) <=
                  config.floor_merge_max_angle_deg * kDeg;
      for (int m : groups[gi]) {
        const Landmark& M = out.landmarks[size_t(m)];
        if (std::abs(L.height_m - M.height_m) > tolerance(L, M)) fits = false;
      }
      if (fits) {
        groups[gi].push_back(id);
        group_normals[gi] += w * L.normal_world;
        placed = true;
      }
    }
    if (!placed) {
      groups.push_back({id});
      group_normals.push_back(w * L.normal_world);
    }
  }
  // Groups formed before their common mean was known (the order is by
  // height) merge by the same test: every height pair, and the mean normals.
  auto compatible = [&](size_t i, size_t j) {
    if (std::acos(std::min(1.0, group_normals[i].normalized().dot(group_normals[j].normalized()))) >
        config.floor_merge_max_angle_deg * kDeg)
      return false;
    for (int a : groups[i])
      for (int b : groups[j]) {
        const Landmark &A = out.landmarks[size_t(a)], &B = out.landmarks[size_t(b)];
        if (std::abs(A.height_m - B.height_m) > tolerance(A, B)) return false;
      }
    return true;
  };
  for (bool merged = true; merged;) {
    merged = false;
    for (size_t i = 0; i < groups.size() && !merged; ++i)
      for (size_t j = i + 1; j < groups.size() && !merged; ++j)
        if (compatible(i, j)) {
          groups[i].insert(groups[i].end(), groups[j].begin(), groups[j].end());
          group_normals[i] += group_normals[j];
          groups.erase(groups.begin() + long(j));
          group_normals.erase(group_normals.begin() + long(j));
          merged = true;
        }
  }
  for (const auto& g : groups) {
    Floor f;
    f.id = int(out.floors.size());
    double weight = 0;
    Eigen::Vector3d n = Eigen::Vector3d::Zero();
    for (int m : g) {
      Landmark& L = out.landmarks[size_t(m)];
      L.floor = f.id;
      const double w = double(L.observations.size());
      f.height_m += w * L.height_m, n += w * L.normal_world, weight += w;
      f.landmarks.push_back(m);
      for (const Observation& o : L.observations) f.keyframes.push_back(o.keyframe);
    }
    f.height_m /= weight;
    f.normal = n.normalized();
    std::sort(f.landmarks.begin(), f.landmarks.end());
    std::sort(f.keyframes.begin(), f.keyframes.end());
    out.floors.push_back(f);
  }
}

Association associate(const io::Keyframes& kfs, const std::vector<Observation>& observations,
                      const Eigen::Vector3d& up_lidar, const AssociateConfig& config) {
  Association out;
  out.threshold = chi2_quantile(3, config.probability);
  const auto& K = kfs.keyframes;
  if (!K.empty()) out.up_world = (K.front().T_world_kf.linear() * up_lidar).normalized();
  const Chain chain(kfs);
  auto rel_cov = [&](int a, int b) { return chain.cov(a, b, config.pose_covariance); };
  auto T_rel = [&](int a, int b) { return K[size_t(a)].T_world_kf.inverse() * K[size_t(b)].T_world_kf; };

  auto start = [&](const Observation& o) {
    Landmark L;
    L.id = int(out.landmarks.size());
    L.estimate.anchor = o.keyframe;
    fuse(&L.estimate, o, Eigen::Isometry3d::Identity(), Matrix6d::Zero());
    L.observations.push_back(o);
    L.chi2_consecutive.push_back(kNaN);
    L.chi2_running.push_back(kNaN);
    out.landmarks.push_back(L);
  };

  for (size_t k = 0; k < observations.size(); ++k) {
    const Observation& o = observations[k];
    if (o.keyframe < 0 || o.keyframe >= int(K.size()))
      throw InputError(strf("ground observation of key-frame %d, which keyframes.json does not have", o.keyframe));
    if (k == 0) {
      start(o);
      continue;
    }
    const Observation& prev = observations[k - 1];
    Decision d;
    d.from = prev.keyframe, d.to = o.keyframe;
    const Gate c = consecutive_test(prev, o, T_rel(prev.keyframe, o.keyframe), rel_cov(prev.keyframe, o.keyframe),
                                    out.threshold);
    d.chi2_consecutive = c.chi2;
    d.same = c.same;
    d.reason = c.same ? "same" : "consecutive";
    Landmark& L = out.landmarks.back();
    const int a = L.estimate.anchor;
    const Matrix6d cov_a = rel_cov(a, o.keyframe);
    if (d.same && config.running_test) {
      const Gate r = running_test(L.estimate, o, T_rel(a, o.keyframe), cov_a, out.threshold);
      d.chi2_running = r.chi2;
      if (!r.same) d.same = false, d.reason = "running";
    }
    out.decisions.push_back(d);
    if (!d.same) {
      start(o);
      continue;
    }
    fuse(&L.estimate, o, T_rel(a, o.keyframe), cov_a);
    L.observations.push_back(o);
    L.chi2_consecutive.push_back(d.chi2_consecutive);
    L.chi2_running.push_back(d.chi2_running ? *d.chi2_running : kNaN);
  }

  place_and_merge(kfs, config, &out);
  return out;
}

namespace {
json vec(const Eigen::Vector3d& v) { return json::array({v.x(), v.y(), v.z()}); }
json number_or_null(double x) { return std::isnan(x) ? json() : json(x); }
}  // namespace

json landmarks_json(const Association& a, const AssociateConfig& config) {
  json doc = {{"anchor_frame", "first observing key-frame's LiDAR frame"},
              {"probability", config.probability},
              {"threshold_chi2", a.threshold},
              {"up_world", vec(a.up_world)},
              {"landmarks", json::array()},
              {"decisions", json::array()}};
  for (const Landmark& L : a.landmarks) {
    json obs = json::array(), ids = json::array();
    for (size_t k = 0; k < L.observations.size(); ++k) {
      obs.push_back({{"keyframe", L.observations[k].keyframe},
                     {"cp_kf", vec(L.observations[k].cp_kf)},
                     {"chi2_consecutive", number_or_null(L.chi2_consecutive[k])},
                     {"chi2_running", number_or_null(L.chi2_running[k])}});
      ids.push_back(L.observations[k].keyframe);
    }
    doc["landmarks"].push_back({{"id", L.id},
                                {"anchor_keyframe", L.estimate.anchor},
                                {"cp_anchor", vec(L.estimate.cp_anchor)},
                                {"cov_anchor", io::matrix_to_json<3, 3>(L.estimate.cov_anchor)},
                                {"cp_world", vec(L.cp_world)},
                                {"normal_world", vec(L.normal_world)},
                                {"height_m", L.height_m},
                                {"level", L.level},
                                {"floor", L.floor >= 0 ? json(L.floor) : json()},
                                {"keyframes", ids},
                                {"observations", obs}});
  }
  for (const Decision& d : a.decisions)
    doc["decisions"].push_back({{"from", d.from},
                                {"to", d.to},
                                {"chi2_consecutive", d.chi2_consecutive},
                                {"chi2_running", d.chi2_running ? json(*d.chi2_running) : json()},
                                {"same", d.same},
                                {"reason", d.reason}});
  return doc;
}

json floors_json(const Association& a) {
  json doc = {{"up_world", vec(a.up_world)}, {"floors", json::array()}, {"non_floor_landmarks", json::array()}};
  for (const Floor& f : a.floors)
    doc["floors"].push_back({{"id", f.id},
                             {"height_m", f.height_m},
                             {"normal", vec(f.normal)},
                             {"landmarks", f.landmarks},
                             {"keyframes", f.keyframes}});
  for (const Landmark& L : a.landmarks)
    if (L.floor < 0) doc["non_floor_landmarks"].push_back(L.id);
  return doc;
}

std::vector<Observation> read_planes(const fs::path& file) {
  const json doc = io::read_artifact(file, "groundslam.planes", 1);
  std::vector<Observation> out;
  try {
    for (const json& k : doc.at("keyframes")) {
      if (k.at("rejected").get<bool>()) continue;
      Observation o;
      o.keyframe = json_int(k, "id", file, "key-frame", 0);
      const std::string where = "key-frame " + std::to_string(o.keyframe);
      o.cp_kf = io::matrix_from_json<3, 1>(k.at("cp_lidar"), file, where + " cp_lidar");
      o.cov = io::matrix_from_json<3, 3>(k.at("cov"), file, where + " cov");
      if (o.cp_kf.norm() < kMinCpNorm) throw InputError(file, where + ": plane through the LiDAR (CP singular)");
      if (!out.empty() && o.keyframe <= out.back().keyframe)
        throw InputError(file, where + ": key-frames out of order");
      Eigen::LLT<Eigen::Matrix3d> llt(o.cov);
      if (llt.info() != Eigen::Success) throw InputError(file, where + ": cov is not positive definite");
      out.push_back(o);
    }
  } catch (const json::exception& e) {
    throw InputError(file, std::string("malformed planes: ") + e.what());
  }
  return out;
}

namespace {
// The key-frames' odometry graph with the tilt priors and `landmarks`,
// solved; nullopt when the solve fails (std::invalid_argument when the
// graph is inconsistent).
std::optional<io::Keyframes> solve_keyframes(const io::Keyframes& keyframes,
                                             const std::vector<pose_graph::TiltObservation>& tilts,
                                             std::vector<pose_graph::PlaneLandmark> landmarks,
                                             const pose_graph::SolverOptions& options) {
  pose_graph::Graph g;
  for (const io::Keyframe& k : keyframes.keyframes) g.T_world_kf.push_back(k.T_world_kf);
  for (const io::KeyframeEdge& e : keyframes.edges) g.odometry.push_back({e.from, e.to, e.T_from_to, e.cov});
  g.tilts = tilts;
  g.landmarks = std::move(landmarks);
  const pose_graph::SolveResult r = pose_graph::optimize(g, options);
  if (!r.usable) return std::nullopt;
  io::Keyframes out = keyframes;
  for (size_t k = 0; k < out.keyframes.size(); ++k) out.keyframes[k].T_world_kf = r.graph.T_world_kf[k];
  return out;
}
}  // namespace

io::Keyframes level_keyframes(const io::Keyframes& keyframes, const std::vector<pose_graph::TiltObservation>& tilts) {
  pose_graph::SolverOptions so;
  so.use_planes = false;
  return solve_keyframes(keyframes, tilts, {}, so).value_or(keyframes);
}

std::optional<io::Keyframes> ground_keyframes(const io::Keyframes& keyframes,
                                              const std::vector<pose_graph::TiltObservation>& tilts,
                                              const Association& a, double tilt_rate_bias_sigma_deg_per_m) {
  std::vector<pose_graph::PlaneLandmark> landmarks;
  for (const Landmark& L : a.landmarks) {
    pose_graph::PlaneLandmark lm;
    lm.id = L.id;
    lm.anchor = L.estimate.anchor;
    lm.cp_anchor = L.estimate.cp_anchor;
    for (const Observation& o : L.observations) lm.observations.push_back({o.keyframe, o.cp_kf, o.cov});
    landmarks.push_back(lm);
  }
  pose_graph::SolverOptions so;  // optimize's defaults
  so.plane_loss = "cauchy";
  so.plane_residual = tilts.empty() ? "cp" : "distance";
  so.tilt_rate_bias_sigma_deg_per_m = tilt_rate_bias_sigma_deg_per_m;
  try {
    return solve_keyframes(keyframes, tilts, std::move(landmarks), so);
  } catch (const std::invalid_argument&) {
    return std::nullopt;
  }
}

namespace {
// The check's figures for QA: how many priors passed, were inflated or
// dropped, and why.
// The odometry rejected deskew's IMU + wheel prediction for the LiDAR alone
// (odometry.lidar_only_fallback). With tilt_check_drop_on_rejected_prediction
// its tilt is then no prior either, whatever the check finds.
bool odometry_rejected_deskew(const fs::path& work) {
  const fs::path file = work / "odometry" / "qa.json";
  if (!fs::exists(file)) return false;
  const json doc = json::parse(read_file(file), nullptr, false);
  if (doc.is_discarded()) throw InputError(file, "not JSON");
  const json* q = doc.contains("quality") ? &doc["quality"] : nullptr;
  if (!q || !q->contains("deskew_prediction_rejected")) return false;
  const json& r = (*q)["deskew_prediction_rejected"];
  return r.is_object() && r.value("kept", "") == "lidar_only";
}

json tilt_check_summary(const io::TiltCheck& c) {
  auto count = [&](const std::string& verdict, const std::string& reason) {
    int n = 0;
    for (const io::TiltVerdict& v : c.keyframes) n += v.verdict == verdict && v.reason == reason;
    return n;
  };
  const int priors = int(c.keyframes.size()), dropped = c.count("dropped");
  return {{"checked", c.checked},
          {"trusted", c.trusted},
          {"threshold_chi2", c.threshold_chi2},
          {"priors", priors},
          {"passed", c.count("pass")},
          {"inflated", c.count("inflated")},
          {"dropped", dropped},
          {"inflated_relative", count("inflated", "relative")},
          {"inflated_absolute", count("inflated", "absolute")},
          {"dropped_relative", count("dropped", "relative")},
          {"dropped_absolute", count("dropped", "absolute")},
          {"dropped_not_trusted", count("dropped", "not trusted")},
          {"shared_offset_deg", c.shared_offset_deg},
          {"shared_sigma_deg", c.shared_sigma_deg},
          {"run_windows", c.run_windows},
          {"run_chi2", c.run_chi2},
          {"run_threshold_chi2", c.run_threshold_chi2},
          {"rejected_share", priors ? double(dropped) / priors : 0.0}};
}
}  // namespace

Association run(const AssociateConfig& config, StageContext& ctx) {
  config.validate();
  const fs::path kf_file = ctx.work / "keyframe-export" / "keyframes.json";
  const fs::path planes_file = ctx.work / "ground-fit" / "planes.json";
  io::Keyframes kfs = io::read_keyframes(kf_file);
  ctx.qa.input(kf_file, "keyframes");
  const std::vector<Observation> obs = read_planes(planes_file);
  ctx.qa.input(planes_file, "planes");
  Eigen::Vector3d up_lidar = Eigen::Vector3d::UnitZ();
  if (config.up == "session") {
    const io::Session session = io::open_session(ctx.session);
    up_lidar = session.meta.T_base_lidar.linear().transpose() * Eigen::Vector3d::UnitZ();
  }

  // The deskew EKF's tilt priors, checked against the LiDAR under the
  // odometry as it is (tilt_check.hpp); optimize applies the same verdict.
  const io::DeskewTiltFiles tilt_files = io::deskew_tilt_files(ctx.work);
  io::TiltCheck check;
  check.checked = config.tilt_check;
  std::vector<pose_graph::TiltObservation> tilts;
  if (tilt_files.present()) {
    const std::vector<pose_graph::TiltObservation> priors = io::read_tilt_priors(tilt_files, kfs, config.tilt_sigma_deg);
    ctx.qa.input(tilt_files.motion, "deskew motion (gravity-referenced tilt)");
    ctx.qa.input(tilt_files.sigma, "deskew tilt sigma");
    check = check_tilts(kfs, priors, level_fits(associate(kfs, obs, up_lidar, config), config), config);
    const bool rejected =
        config.tilt_check && config.tilt_check_drop_on_rejected_prediction && odometry_rejected_deskew(ctx.work);
    if (rejected) {
      check.trusted = false;
      for (io::TiltVerdict& v : check.keyframes) v.verdict = "dropped", v.sigma_scale = 1.0, v.reason = "not trusted";
      ctx.qa.input(ctx.work / "odometry" / "qa.json", "odometry QA (deskew's prediction rejected)");
      ctx.qa.warn("the odometry rejected deskew's prediction for the LiDAR alone (odometry/qa.json, "
                  "deskew_prediction_rejected): the same EKF's tilt priors are all dropped, the graph is the paper's");
    }
    if (config.level_with_tilt) tilts = io::apply_tilt_check(priors, check);
    if (!check.trusted && !rejected && check.run_chi2 > check.run_threshold_chi2) {
      ctx.qa.warn(strf("the deskew EKF's tilt disagrees with the level floors over the run (sum of chi2 %.1f over %d "
                       "blocks > %.1f): every tilt prior dropped, the graph is the paper's",
                       check.run_chi2, check.run_windows, check.run_threshold_chi2));
    } else if (!check.trusted && !rejected) {
      const json q = tilt_check_summary(check);
      ctx.qa.warn(strf("the deskew EKF's tilt disagrees with the LiDAR (%d of %zu priors failed the check): every "
                       "tilt prior dropped, the graph is the paper's",
                       q["dropped_relative"].get<int>() + q["dropped_absolute"].get<int>(), check.keyframes.size()));
    } else if (check.trusted && check.shared_sigma_deg > 0) {
      ctx.qa.warn(strf("the deskew EKF's up is %.2f deg off the level floors' over the run (%d fits), more than "
                       "associate.tilt_sigma_deg %.2f: an error the priors share; every prior's sigma gets %.2f deg "
                       "added in quadrature",
                       check.shared_offset_deg, check.shared_fits, config.tilt_sigma_deg, check.shared_sigma_deg));
    }
  }
  const fs::path check_file = ctx.out / "tilt_check.json";
  io::write_tilt_check(check_file, check);
  ctx.qa.output(check_file);
  ctx.qa.quality()["tilt_check"] = tilt_check_summary(check);
  ctx.qa.count("tilt_priors", double(check.keyframes.size()));
  ctx.qa.count("tilt_priors_passed", double(check.count("pass")));
  ctx.qa.count("tilt_priors_inflated", double(check.count("inflated")));
  ctx.qa.count("tilt_priors_dropped", double(check.count("dropped")));
  log::info(strf("tilt priors: %d passed, %d inflated, %d dropped%s; run test %.1f / %.1f over %d blocks",
                 check.count("pass"), check.count("inflated"), check.count("dropped"),
                 check.trusted ? "" : " (EKF not trusted)", check.run_chi2, check.run_threshold_chi2,
                 check.run_windows));

  bool levelled = false;
  if (!tilts.empty()) kfs = level_keyframes(kfs, tilts), levelled = true;
  ctx.qa.quality()["levelled_with_tilt"] = levelled;
  log::info(levelled ? "heights under the odometry levelled by the deskew EKF's checked tilt"
                     : "heights under the odometry as it is (no deskew tilt, or none passed the check)");
  Association a = associate(kfs, obs, up_lidar, config);
  bool grounded = false;
  if (config.level_with_ground && !a.landmarks.empty()) {
    if (const auto solved = ground_keyframes(kfs, tilts, a, config.tilt_rate_bias_sigma_deg_per_m)) {
      place_and_merge(*solved, config, &a);
      grounded = true;
    } else {
      ctx.qa.warn("the solve with the landmarks' ground factors failed: floors merged under the odometry");
    }
  }
  ctx.qa.quality()["levelled_with_ground"] = grounded;
  if (!a.landmarks.empty())
    log::info(grounded ? "floors merged under the key-frames solved with the ground factors"
                       : "floors merged under the odometry");

  const fs::path lm = ctx.out / "landmarks.json", fl = ctx.out / "floors.json";
  io::write_artifact(lm, landmarks_json(a, config), "groundslam.landmarks", 1);
  ctx.qa.output(lm);
  io::write_artifact(fl, floors_json(a), "groundslam.floors", 1);
  ctx.qa.output(fl);

  int level = 0, splits_consecutive = 0, splits_running = 0;
  for (const Landmark& L : a.landmarks) level += L.level;
  for (const Decision& d : a.decisions)
    splits_consecutive += d.reason == "consecutive", splits_running += d.reason == "running";
  ctx.qa.count("keyframes", double(kfs.keyframes.size()));
  ctx.qa.count("observations", double(obs.size()));
  ctx.qa.count("landmarks", double(a.landmarks.size()));
  ctx.qa.count("floors", double(a.floors.size()));
  json& q = ctx.qa.quality();
  q["threshold_chi2"] = a.threshold;
  q["level_landmarks"] = level;
  q["splits_consecutive"] = splits_consecutive;
  q["splits_running"] = splits_running;
  q["vertical_variance_factor"] = a.vertical_variance_factor;
  q["vertical_residual_edges"] = a.vertical_residual_edges;
  q["floor_heights_m"] = json::array();
  for (const Floor& f : a.floors) q["floor_heights_m"].push_back(f.height_m);
  if (obs.empty()) ctx.qa.warn("no ground observations in " + planes_file.string() + ": no landmarks, no floors");
  else if (a.floors.empty()) ctx.qa.warn("no level landmark spans enough key-frames: no floors");
  log::info(strf("%zu observations -> %zu landmarks, %zu floors", obs.size(), a.landmarks.size(), a.floors.size()));
  return a;
}

}  // namespace gs::associate
