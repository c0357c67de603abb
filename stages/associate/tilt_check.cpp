#include "stages/associate/tilt_check.hpp"

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>
#include <map>
#include <optional>

#include "pipeline/geometry.hpp"
#include "pipeline/plane.hpp"

namespace gs::associate {
namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;

// Two unit axes tangent to the unit vector u: the LiDAR's x and y made
// orthogonal to u, so a residual's components are its roll/pitch-like parts
// in the key-frame's own frame (comparable across key-frames whatever the yaw).
Eigen::Matrix<double, 3, 2> tangent_basis(const Eigen::Vector3d& u) {
  Eigen::Vector3d b1 = Eigen::Vector3d::UnitX() - u.x() * u;
  if (b1.norm() < 1e-6) b1 = Eigen::Vector3d::UnitY() - u.y() * u;
  b1.normalize();
  Eigen::Matrix<double, 3, 2> B;
  B.col(0) = b1;
  B.col(1) = u.cross(b1);
  return B;
}

// One windowed test: residual r, the covariance of everything but the
// prior (S_other) and of the prior's own terms at scale 1 (S_prior).
struct Window {
  Eigen::Vector2d r = Eigen::Vector2d::Zero();
  Eigen::Matrix2d S_other = Eigen::Matrix2d::Zero(), S_prior = Eigen::Matrix2d::Zero();
  double chi2(double k) const {
    const Eigen::Matrix2d S = S_other + k * k * S_prior;
    return r.dot(S.ldlt().solve(r));
  }
  // The smallest scale in [1, k_max] that passes (bisection: d² falls with
  // k), or nullopt when even k_max does not.
  std::optional<double> scale(double threshold, double k_max) const {
    if (chi2(1.0) <= threshold) return 1.0;
    if (chi2(k_max) > threshold) return std::nullopt;
    double lo = 1.0, hi = k_max;
    for (int i = 0; i < 40; ++i) {
      const double mid = 0.5 * (lo + hi);
      (chi2(mid) <= threshold ? hi : lo) = mid;
    }
    return hi;
  }
};

Eigen::Matrix3d tangent_projector(const Eigen::Vector3d& u) {
  return Eigen::Matrix3d::Identity() - u * u.transpose();
}

// Quantile of χ² with an even number of degrees of freedom 2m at
// probability p: P(χ²_2m ≤ x) = 1 − Σ_{i<m} e^{−λ} λ^i / i!, λ = x/2 (closed
// form for even dof; the terms in logs, any m), inverted by bisection.
double chi2_quantile_even(int m, double p) {
  auto cdf = [m](double x) {
    const double lambda = 0.5 * x;
    if (lambda <= 0) return 0.0;
    double sum = 0.0;
    for (int i = 0; i < m; ++i) sum += std::exp(i * std::log(lambda) - lambda - std::lgamma(i + 1.0));
    return 1.0 - sum;
  };
  double lo = 0.0, hi = 2.0 * m + 10.0;
  while (cdf(hi) < p) hi *= 2.0;
  for (int i = 0; i < 100; ++i) {
    const double mid = 0.5 * (lo + hi);
    (cdf(mid) < p ? lo : hi) = mid;
  }
  return hi;
}

// The priors' shared error (tilt_check.hpp): the residual n − up of every
// level-floor fit with a prior, in its key-frame's tangent axes (roll- and
// pitch-like whatever the yaw), averaged over the run.
void shared_offset(const std::vector<LevelFit>& fits, const std::map<int, const pose_graph::TiltObservation*>& prior,
                   double tilt_sigma_deg, io::TiltCheck* out) {
  Eigen::Vector2d sum = Eigen::Vector2d::Zero();
  int n = 0;
  for (const LevelFit& f : fits) {
    const auto it = prior.find(f.keyframe);
    if (it == prior.end()) continue;
    const Eigen::Vector3d& up = it->second->up_kf;
    const Eigen::Vector3d n_up = f.normal_kf.dot(up) < 0 ? Eigen::Vector3d(-f.normal_kf) : f.normal_kf;
    sum += tangent_basis(up).transpose() * (n_up - up);
    ++n;
  }
  out->shared_fits = n;
  if (n == 0) return;
  out->shared_offset_deg = (sum / double(n)).norm() / kDeg;
  const double excess = out->shared_offset_deg * out->shared_offset_deg - tilt_sigma_deg * tilt_sigma_deg;
  out->shared_sigma_deg = excess > 0 ? std::sqrt(excess) : 0.0;
}

}  // namespace

std::vector<LevelFit> level_fits(const Association& a, const AssociateConfig& config) {
  std::vector<LevelFit> out;
  for (const Landmark& L : a.landmarks) {
    if (!L.level || int(L.observations.size()) < config.floor_min_keyframes) continue;
    for (const Observation& o : L.observations) {
      const double d = o.cp_kf.norm();
      LevelFit f;
      f.keyframe = o.keyframe;
      f.normal_kf = o.cp_kf / d;
      // n = Π/|Π|: δn = (I − n nᵀ) δΠ / |Π|.
      const Eigen::Matrix3d J = tangent_projector(f.normal_kf) / d;
      f.cov_normal = J * o.cov * J.transpose();
      out.push_back(f);
    }
  }
  std::sort(out.begin(), out.end(), [](const LevelFit& x, const LevelFit& y) { return x.keyframe < y.keyframe; });
  return out;
}

io::TiltCheck check_tilts(const io::Keyframes& kfs, const std::vector<pose_graph::TiltObservation>& priors,
                          const std::vector<LevelFit>& fits, const AssociateConfig& config) {
  io::TiltCheck out;
  out.checked = config.tilt_check;
  out.threshold_chi2 = chi2_quantile(2, config.tilt_check_probability);
  out.max_inflation = config.tilt_check_max_inflation;
  std::map<int, const pose_graph::TiltObservation*> prior;
  for (const pose_graph::TiltObservation& o : priors) prior[o.keyframe] = &o;
  if (!config.tilt_check) {
    for (const auto& [k, o] : prior) out.keyframes.push_back({k, "pass", 1.0, "unchecked", -1.0, -1.0, 0});
    return out;
  }
  std::vector<const io::KeyframeEdge*> next(kfs.keyframes.size(), nullptr);  // next[k]: the edge k → k+1
  for (const io::KeyframeEdge& e : kfs.edges)
    if (e.to == e.from + 1 && e.from >= 0 && size_t(e.to) < next.size()) next[size_t(e.from)] = &e;
  const int half = config.tilt_check_window_keyframes / 2;
  const double sigma_floor = config.tilt_check_floor_sigma_deg * kDeg;

  // relative: the window's outermost key-frames with priors and an unbroken edge chain.
  auto relative = [&](int k) -> std::optional<Window> {
    auto lo = prior.lower_bound(k - half), hi = prior.upper_bound(k + half);
    if (lo == hi || std::next(lo) == hi) return std::nullopt;
    const int a = lo->first, b = std::prev(hi)->first;
    Matrix6d cov = Matrix6d::Zero();
    for (int j = a; j < b; ++j) {
      if (!next[size_t(j)]) return std::nullopt;
      cov = compose_covariance(cov, next[size_t(j)]->T_from_to, next[size_t(j)]->cov);
    }
    const Eigen::Matrix3d R_ab = kfs.keyframes[size_t(a)].T_world_kf.linear().transpose() *
                                 kfs.keyframes[size_t(b)].T_world_kf.linear();
    const pose_graph::TiltObservation &pa = *prior.at(a), &pb = *prior.at(b);
    const Eigen::Vector3d p = R_ab.transpose() * pa.up_kf;  // up_a predicted in b by the odometry
    const Eigen::Matrix3d J = hat(p);                       // ∂p/∂ω for R_ab Exp(ω): p + p × ω
    const Eigen::Matrix<double, 3, 2> B = tangent_basis(pb.up_kf);
    Window w;
    w.r = B.transpose() * (p - pb.up_kf);
    w.S_other = B.transpose() * J * cov.topLeftCorner<3, 3>() * J.transpose() * B;
    w.S_prior = B.transpose() *
                (pa.sigma_rad * pa.sigma_rad * tangent_projector(p) + pb.sigma_rad * pb.sigma_rad * tangent_projector(pb.up_kf)) * B;
    return w;
  };
  // absolute: the level-floor fits of key-frames lo..hi with priors.
  auto absolute = [&](int lo, int hi, int* n) -> std::optional<Window> {
    Window w;
    Eigen::Matrix2d fit_cov = Eigen::Matrix2d::Zero();
    double prior_var = 0;
    *n = 0;
    for (const LevelFit& f : fits) {
      if (f.keyframe < lo || f.keyframe > hi || !prior.count(f.keyframe)) continue;
      const pose_graph::TiltObservation& o = *prior.at(f.keyframe);
      const Eigen::Vector3d n_up = f.normal_kf.dot(o.up_kf) < 0 ? Eigen::Vector3d(-f.normal_kf) : f.normal_kf;
      const Eigen::Matrix<double, 3, 2> B = tangent_basis(o.up_kf);
      w.r += B.transpose() * (n_up - o.up_kf);
      fit_cov += B.transpose() * f.cov_normal * B;
      prior_var += o.sigma_rad * o.sigma_rad;
      ++*n;
    }
    if (*n == 0) return std::nullopt;
    const double N = double(*n);
    w.r /= N;
    w.S_other = fit_cov / (N * N) + sigma_floor * sigma_floor * Eigen::Matrix2d::Identity();
    w.S_prior = prior_var / N * Eigen::Matrix2d::Identity();
    return w;
  };

  // The run's test of the EKF's claimed σ (tilt_check.hpp): the absolute
  // windows of a partition of the key-frames into blocks of the window's
  // width, no key-frame shared, their d² summed: χ²_2M under the claim.
  std::vector<Window> blocks;
  if (!prior.empty()) {
    const int width = 2 * half + 1;
    for (int lo = prior.begin()->first; lo <= prior.rbegin()->first; lo += width) {
      int n = 0;
      if (const std::optional<Window> w = absolute(lo, lo + width - 1, &n)) blocks.push_back(*w);
    }
  }
  out.run_windows = int(blocks.size());
  bool run_failed = false;
  if (!blocks.empty()) {
    out.run_chi2 = 0.0;
    for (const Window& w : blocks) out.run_chi2 += w.chi2(1.0);
    out.run_threshold_chi2 = chi2_quantile_even(out.run_windows, config.tilt_check_run_probability);
    run_failed = out.run_chi2 > out.run_threshold_chi2;
  }

  for (const auto& [k, o] : prior) {
    io::TiltVerdict v;
    v.keyframe = k;
    double scale = 1.0;
    bool dropped = false;
    auto judge = [&](const std::optional<Window>& w, const char* name, double* chi2) {
      if (!w) return;
      *chi2 = w->chi2(1.0);
      const std::optional<double> s = w->scale(out.threshold_chi2, config.tilt_check_max_inflation);
      if (!s) {
        if (!dropped) v.reason = name;
        dropped = true;
      } else if (*s > scale) {
        scale = *s;
        if (!dropped) v.reason = name;
      }
    };
    judge(relative(k), "relative", &v.chi2_relative);
    judge(absolute(k - half, k + half, &v.level_fits), "absolute", &v.chi2_absolute);
    v.verdict = dropped ? "dropped" : scale > 1.0 ? "inflated" : "pass";
    v.sigma_scale = dropped ? 1.0 : scale;
    if (v.verdict == "pass") v.reason.clear();
    out.keyframes.push_back(v);
  }
  // Not trusted at all: every prior dropped (the graph is then the paper's).
  // The share is taken over the priors the level floors tested when there
  // are any: an offset seen wherever the floors show it is not to be
  // believed absent where they do not (ramps, the odometry's tilt drifted).
  int tested = 0, tested_dropped = 0;
  for (const io::TiltVerdict& v : out.keyframes)
    if (v.chi2_absolute >= 0) ++tested, tested_dropped += v.verdict == "dropped";
  const double share = tested > 0 ? double(tested_dropped) / tested
                                  : out.keyframes.empty() ? 0.0
                                                          : double(out.count("dropped")) / double(out.keyframes.size());
  if (config.tilt_check_shared_offset) shared_offset(fits, prior, config.tilt_sigma_deg, &out);
  if (run_failed || share > config.tilt_check_max_dropped_share) {
    out.trusted = false;
    for (io::TiltVerdict& v : out.keyframes)
      if (v.verdict != "dropped") v.verdict = "dropped", v.sigma_scale = 1.0, v.reason = "not trusted";
  }
  return out;
}

}  // namespace gs::associate
