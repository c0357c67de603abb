#include "stages/calibrate/calibrate.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <exception>
#include <map>
#include <set>
#include <unordered_map>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/scan_reader.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/config.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "pipeline/motion.hpp"

namespace gs::calibrate {
namespace fs = std::filesystem;
constexpr double kDeg = M_PI / 180.0;

void CalibrateConfig::validate() const {
  auto need = [](bool ok, const char* what) {
    if (!ok) throw ConfigError(std::string("calibrate: ") + what);
  };
  need(max_scans >= 1 && points_per_scan >= 1, "max_scans and points_per_scan must be >= 1");
  need(min_range_m >= 0 && max_range_m > min_range_m, "need 0 <= min_range_m < max_range_m");
  need(band_m > 0 && loss_sigmas > 0 && range_noise_m > 0 && residual_floor_m > 0,
       "band_m, loss_sigmas, range_noise_m and residual_floor_m must be > 0");
  need(max_slope_deg > 0 && max_slope_deg < 90 && max_beam_sigma_deg > 0, "need 0 < max_slope_deg < 90, max_beam_sigma_deg > 0");
  need(iterations >= 1 && min_beam_points >= 1 && min_beam_scans >= 1 && min_points >= 1,
       "iterations, min_beam_points, min_beam_scans, min_points must be >= 1");
  need(far_range_m > 0 && min_far_share >= 0 && min_far_share <= 1, "far_range_m > 0, 0 <= min_far_share <= 1");
  need(min_incidence_span_deg >= 0 && max_elevation_sigma_deg > 0 && max_bias_sigma_m > 0,
       "min_incidence_span_deg >= 0, max_elevation_sigma_deg and max_bias_sigma_m > 0");
}

void sample_scan(const PointCloud& raw, const PointCloud& scan, const std::vector<int>& beam_of,
                 const Eigen::Isometry3d& T_world_lidar, const std::vector<FloorPlane>& floors, int scan_index,
                 const CalibrateConfig& config, std::vector<GroundSample>& out) {
  assert(raw.size() == scan.size() && beam_of.size() == raw.size());
  // The floors in the LiDAR frame at the stamp: n_s·p = d_s with n_s = Rᵀ n_w, d_s = offset − n_w·t.
  std::vector<Eigen::Vector3d> n_s;
  std::vector<double> d_s;
  for (const FloorPlane& f : floors) {
    n_s.push_back(T_world_lidar.linear().transpose() * f.normal_world);
    d_s.push_back(f.offset_m - f.normal_world.dot(T_world_lidar.translation()));
  }
  // The range image: each beam's points in azimuth order, the beams bottom up (mean elevation).
  int n_beams = 0;
  for (int b : beam_of) n_beams = std::max(n_beams, b + 1);
  std::vector<std::vector<size_t>> rows(static_cast<size_t>(n_beams));
  std::vector<std::vector<double>> azimuths(static_cast<size_t>(n_beams));
  std::vector<double> elevation_sum(size_t(n_beams), 0.0);
  auto azimuth = [&](size_t i) { return std::atan2(double(raw.xyz[i].y()), double(raw.xyz[i].x())); };
  for (size_t i = 0; i < raw.size(); ++i)
    if (beam_of[i] >= 0) {
      rows[size_t(beam_of[i])].push_back(i);
      const Eigen::Vector3d q = raw.xyz[i].cast<double>();
      elevation_sum[size_t(beam_of[i])] += std::atan2(q.z(), std::hypot(q.x(), q.y()));
    }
  std::vector<int> order, rank(size_t(n_beams), -1);
  for (int b = 0; b < n_beams; ++b)
    if (!rows[size_t(b)].empty()) {
      order.push_back(b);
      std::sort(rows[size_t(b)].begin(), rows[size_t(b)].end(), [&](size_t i, size_t j) { return azimuth(i) < azimuth(j); });
      for (size_t i : rows[size_t(b)]) azimuths[size_t(b)].push_back(azimuth(i));
    }
  std::sort(order.begin(), order.end(), [&](int a, int b) {
    return elevation_sum[size_t(a)] / double(rows[size_t(a)].size()) < elevation_sum[size_t(b)] / double(rows[size_t(b)].size());
  });
  for (size_t o = 0; o < order.size(); ++o) rank[size_t(order[o])] = int(o);
  auto mean_elevation = [&](int o) { const int b = order[size_t(o)]; return elevation_sum[size_t(b)] / double(rows[size_t(b)].size()); };
  auto nearest = [&](int b, double a) -> size_t {  // the point of beam b nearest in azimuth to a
    const std::vector<double>& v = azimuths[size_t(b)];
    size_t k = size_t(std::lower_bound(v.begin(), v.end(), a) - v.begin());
    if (k == v.size()) k = 0;
    const size_t prev = (k + v.size() - 1) % v.size();
    auto gap = [&](size_t j) { return std::abs(std::remainder(v[j] - a, 2 * M_PI)); };
    return rows[size_t(b)][gap(prev) < gap(k) ? prev : k];
  };
  // A floor point's neighbours on the beams above and below (nearest in azimuth) lie on a level
  // surface with it: the segment to each climbs less than max_slope_deg over its length along the
  // floor, up to twice the range noise. The foot of a wall, a car or a pillar fails (the beam
  // above hits the same vertical face higher up), and so does a point beside one.
  const double slope = std::tan(config.max_slope_deg * kDeg);
  constexpr double kNeighbourGapDeg = 1.0;  // a vertical face climbs ≥ 5 cm between such beams at 3 m: above twice the range noise
  auto on_level_surface = [&](size_t i, const Eigen::Vector3d& n) {
    if (order.size() < 2) return true;
    const int o = rank[size_t(beam_of[i])];
    const Eigen::Vector3d p = scan.xyz[i].cast<double>();
    for (int step : {-1, 1}) {
      // The nearest beam at least kNeighbourGapDeg away: on a dense sensor (64 beams, 0.3°) the
      // next beam's point on a wall climbs less than the range noise.
      int on = o + step;
      while (on >= 0 && on < int(order.size()) && std::abs(mean_elevation(on) - mean_elevation(o)) < kNeighbourGapDeg * kDeg) on += step;
      if (on < 0 || on >= int(order.size())) continue;
      const Eigen::Vector3d d = scan.xyz[nearest(order[size_t(on)], azimuth(i))].cast<double>() - p;
      const double up = n.dot(d), along = (d - up * n).norm();
      if (std::abs(up) > slope * along + 2.0 * config.range_noise_m) return false;
    }
    return true;
  };
  std::vector<GroundSample> found;
  for (size_t i = 0; i < raw.size(); ++i) {
    const Eigen::Vector3d q = raw.xyz[i].cast<double>();
    const double rho = q.norm();
    if (rho < config.min_range_m || rho > config.max_range_m || beam_of[i] < 0) continue;
    const Eigen::Vector3d p = scan.xyz[i].cast<double>();
    size_t best = 0;
    double r = std::numeric_limits<double>::infinity();
    for (size_t k = 0; k < n_s.size(); ++k) {
      // Floors below the sensor only (it is on the side the normal points to, by more than the
      // band): the underside of the slab above is a ceiling, not the floor on top of it.
      if (-d_s[k] < config.band_m) continue;
      const double rk = n_s[k].dot(p) - d_s[k];
      if (std::abs(rk) < std::abs(r)) r = rk, best = k;
    }
    if (!(std::abs(r) <= config.band_m) || floors[best].floor < 0) continue;
    if (!on_level_surface(i, n_s[best])) continue;
    const Eigen::Vector3d u = q / rho;
    const double horizontal = std::hypot(u.x(), u.y());
    if (horizontal < 1e-6) continue;
    // ê: the unit vector of increasing elevation at u (d u / d e).
    const Eigen::Vector3d e_up(-u.z() * u.x() / horizontal, -u.z() * u.y() / horizontal, horizontal);
    const Eigen::Vector3d& n = n_s[best];
    const double nu = n.dot(u);
    const double incidence = std::acos(std::min(1.0, std::abs(nu)));
    GroundSample s;
    s.group = scan_index * 64 + int(best % 64);
    s.scan = scan_index;
    s.beam = beam_of[i];
    s.residual_m = r;
    s.range_m = rho;
    s.n_dot_u = nu;
    s.n_dot_up = n.dot(e_up);
    s.incidence_rad = incidence;
    s.x_m = p.x(), s.y_m = p.y();
    s.elevation_rad = std::asin(std::clamp(u.z(), -1.0, 1.0));
    found.push_back(s);
  }
  // Evenly over the firing order: every range and azimuth keeps its share.
  const size_t keep = size_t(config.points_per_scan);
  if (found.size() <= keep) {
    out.insert(out.end(), found.begin(), found.end());
    return;
  }
  for (size_t k = 0; k < keep; ++k) out.push_back(found[k * found.size() / keep]);
}

double GroundSample::residual_at(double delta_rad, double c1, double c2) const {
  const double along = n_dot_u * std::cos(delta_rad) + n_dot_up * std::sin(delta_rad);
  const double x = std::acos(std::min(1.0, std::abs(along))) / (M_PI / 2);
  return residual_m + (range_m - c1 * x - c2 * x * x) * along - range_m * n_dot_u;
}

double Estimate::bias_at_m(double incidence_deg) const {
  const double x = std::clamp(incidence_deg / 90.0, 0.0, 1.0);
  return c1_m * x + c2_m * x * x;
}
double Estimate::bias_sigma_at_m(double incidence_deg) const {
  const double x = std::clamp(incidence_deg / 90.0, 0.0, 1.0);
  const Eigen::Vector2d g(x, x * x);
  return std::sqrt(std::max(0.0, g.dot(bias_cov * g)));
}

namespace {

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  const size_t k = size_t(q * double(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + long(k), v.end());
  return v[k];
}

// The coverage checks: enough points, far ones, a spread of incidences.
std::string coverage(const std::vector<GroundSample>& used, const CalibrateConfig& config, Estimate& e) {
  std::vector<double> incidence_deg;
  size_t far = 0;
  for (const GroundSample& s : used) {
    incidence_deg.push_back(s.incidence_rad / kDeg);
    if (s.range_m >= config.far_range_m) ++far;
  }
  e.points = int(used.size());
  e.far_share = used.empty() ? 0.0 : double(far) / double(used.size());
  e.incidence_p05_deg = quantile(incidence_deg, 0.05);
  e.incidence_p95_deg = quantile(incidence_deg, 0.95);
  if (e.points < config.min_points)
    return strf("%d ground points on beams with %d or more, need %d", e.points, config.min_beam_points, config.min_points);
  if (e.far_share < config.min_far_share)
    return strf("%.1f %% of the ground points beyond %.0f m, need %.1f %%: the floors are seen only close by",
                100 * e.far_share, config.far_range_m, 100 * config.min_far_share);
  if (e.incidence_p95_deg - e.incidence_p05_deg < config.min_incidence_span_deg)
    return strf("incidences span %.1f deg (5-95 %%), need %.1f deg", e.incidence_p95_deg - e.incidence_p05_deg,
                config.min_incidence_span_deg);
  return "";
}

}  // namespace

namespace {

struct Solution {
  Eigen::VectorXd x;  // the elevation parameters [rad], then c1, c2 [m] when free
  Eigen::MatrixXd V;  // their covariance
  double rms_before_m = 0, rms_after_m = 0;
};

// Gauss-Newton on Σ w (r_i(x) − zᵢᵀ o_g)², zᵢ = (1, x_i, y_i): each (scan, floor) group g has a
// free plane offset and tilt o_g (the planes and the poses came from the same biased points, and
// a pose's tilt error must not leak into the beams), eliminated in closed form (Schur):
//   H = Σ w J Jᵀ − Σ_g B_g A_g⁻¹ B_gᵀ,  g = Σ w J r − Σ_g B_g A_g⁻¹ (Σ_g w z r),
//   A_g = Σ_g w z zᵀ, B_g = Σ_g w J zᵀ.
// Weighted by 1/σᵢ² and re-weighted by Tukey's biweight (see the loop). Beam b's elevation is
// parameter delta_param[b]; c1, c2 follow when free_bias, // else they are fixed. σ: the larger of σ̂² H⁻¹ and the sandwich H⁻¹ (Σ_scans s sᵀ) H⁻¹, s = Σ w J r̃.
Solution solve(const std::vector<GroundSample>& used, const std::vector<int>& delta_param, int n_delta,
               bool free_bias, double c1_fixed, double c2_fixed, double delta_prior_rad, int G, int n_scans,
               int n_beams, const CalibrateConfig& config) {
  using Mat3 = Eigen::Matrix3d;
  using Vec3 = Eigen::Vector3d;
  const int P = n_delta + (free_bias ? 2 : 0), K = free_bias ? 3 : 1;
  Eigen::VectorXd x = Eigen::VectorXd::Zero(P);
  x.head(n_delta).setConstant(delta_prior_rad);
  std::vector<Vec3> offset(size_t(G), Vec3::Zero());
  auto c1 = [&] { return free_bias ? x[n_delta] : c1_fixed; };
  auto c2 = [&] { return free_bias ? x[n_delta + 1] : c2_fixed; };
  auto z = [](const GroundSample& s) { return Vec3(1.0, s.x_m, s.y_m); };
  auto residual = [&](const GroundSample& s) {  // r_i(x) before the group's offset and tilt
    return s.residual_at(x[delta_param[size_t(s.beam)]], c1(), c2());
  };
  auto jac = [&](const GroundSample& s, int* idx, double* val) {  // the K non-zeros of ∂r_i/∂x at x
    const double d = x[delta_param[size_t(s.beam)]];
    const double along = s.n_dot_u * std::cos(d) + s.n_dot_up * std::sin(d);
    const double xi = std::acos(std::min(1.0, std::abs(along))) / (M_PI / 2);
    // The corrected ray's range to the plane n·p = d_s + o_g (d_s = ρ n·u − r0), not the measured
    // one: a Jacobian that carries the range noise correlates with the residual and biases δ by
    // ~σ_ρ² n·u / (ρ² n·ê) (errors in variables); far from grazing only, the measured one there.
    const double plane = s.range_m * s.n_dot_u - s.residual_m + z(s).dot(offset[size_t(s.group)]);
    const double range = std::abs(along) > 0.05 ? plane / along : s.range_m - c1() * xi - c2() * xi * xi;
    idx[0] = delta_param[size_t(s.beam)];
    val[0] = range * (-s.n_dot_u * std::sin(d) + s.n_dot_up * std::cos(d));  // the point moves by ρ δ ê
    if (free_bias) idx[1] = n_delta, idx[2] = n_delta + 1, val[1] = -xi * along, val[2] = -xi * xi * along;  // by −β u
  };
  // Per-beam offsets have a gauge: δ_b ∝ tan|e_b| lifts every beam's floor alike, as a plane
  // offset does (exactly so from a level sensor at any height). A pin along that direction
  // alone, towards delta_prior_rad, fixes it (estimate() then reports the offsets in the
  // least-spread gauge, whatever the pin chose); a pull of a millionth of each parameter's own
  // information keeps H definite where the floors leave other directions unobserved (refused
  // then by σ). A pull of a thousandth of each, as before, biased the law by 40 % on demo64.
  Eigen::VectorXd gauge = Eigen::VectorXd::Zero(n_delta);
  if (n_delta > 1) {
    std::vector<double> elevation_sum(size_t(n_delta), 0.0), count(size_t(n_delta), 0.0);
    for (const GroundSample& s : used) {
      elevation_sum[size_t(delta_param[size_t(s.beam)])] += s.elevation_rad;
      count[size_t(delta_param[size_t(s.beam)])] += 1.0;
    }
    for (int k = 0; k < n_delta; ++k) gauge[k] = std::tan(std::abs(elevation_sum[size_t(k)] / std::max(1.0, count[size_t(k)])));
    gauge.normalize();
  }
  auto pin_gauge = [&](Eigen::MatrixXd& Hm, Eigen::VectorXd* grad) {
    if (n_delta < 2) return;
    const double lambda = Hm.topLeftCorner(n_delta, n_delta).trace() / n_delta;
    Hm.topLeftCorner(n_delta, n_delta) += lambda * gauge * gauge.transpose();
    if (grad) grad->head(n_delta) += lambda * gauge * gauge.dot((x.head(n_delta).array() - delta_prior_rad).matrix());
    for (int k = 0; k < n_delta; ++k) {
      const double pull = 1e-6 * Hm(k, k);
      Hm(k, k) += pull;
      if (grad) (*grad)[k] += pull * (x[k] - delta_prior_rad);
    }
  };
  std::vector<double> w(used.size(), 1.0);
  Eigen::MatrixXd H(P, P);
  const size_t n_groups = size_t(G);
  std::vector<Mat3> A(n_groups);
  std::vector<Eigen::Matrix<double, Eigen::Dynamic, 3>> B(n_groups);
  std::vector<Vec3> Ar(n_groups);
  // The group terms at the current x and w; with `step`, also H and the gradient.
  auto accumulate = [&](Eigen::VectorXd* grad) {
    for (int g = 0; g < G; ++g) A[size_t(g)].setZero(), B[size_t(g)].setZero(P, 3), Ar[size_t(g)].setZero();
    H.setZero();
    if (grad) grad->setZero(P);
    for (size_t i = 0; i < used.size(); ++i) {
      const GroundSample& s = used[i];
      int idx[3];
      double val[3];
      jac(s, idx, val);
      const double r = residual(s);
      const Vec3 zi = z(s);
      const size_t g = size_t(s.group);
      A[g] += w[i] * zi * zi.transpose();
      Ar[g] += w[i] * zi * r;
      for (int j = 0; j < K; ++j) {
        for (int k = 0; k < K; ++k) H(idx[j], idx[k]) += w[i] * val[j] * val[k];
        if (grad) (*grad)[idx[j]] += w[i] * val[j] * r;
        B[g].row(idx[j]) += w[i] * val[j] * zi.transpose();
      }
    }
  };
  auto fit_offsets = [&] {  // o_g minimising the group's weighted residuals at x
    for (int g = 0; g < G; ++g) A[size_t(g)].setZero(), Ar[size_t(g)].setZero();
    for (size_t i = 0; i < used.size(); ++i) {
      const Vec3 zi = z(used[i]);
      A[size_t(used[i].group)] += w[i] * zi * zi.transpose();
      Ar[size_t(used[i].group)] += w[i] * zi * residual(used[i]);
    }
    for (int g = 0; g < G; ++g) offset[size_t(g)] = A[size_t(g)].ldlt().solve(Ar[size_t(g)]);
  };
  auto weighted_rms = [&] {
    double s2 = 0, sw = 0;
    for (size_t i = 0; i < used.size(); ++i)
      s2 += w[i] * std::pow(residual(used[i]) - z(used[i]).dot(offset[size_t(used[i].group)]), 2), sw += w[i];
    return std::sqrt(s2 / std::max(1e-12, sw));
  };
  Solution out;
  for (int it = 0; it < config.iterations + 2; ++it) {
    // Weights: 1/σᵢ² (σᵢ: the range noise's share across the floor, |n·u| σ_ρ, and the floor of
    // what pose and plane errors leave), re-weighted by Tukey's biweight with a cut at
    // loss_sigmas σᵢ, which anneals from half the band (far residuals start at decimetres): the
    // feet of walls and cars, ramp ends and slab edges that pass the selection weigh nothing.
    const double band_cut = 0.5 * config.band_m * std::pow(0.5, it);
    for (size_t i = 0; i < used.size(); ++i) {
      const GroundSample& s = used[i];
      const double d = x[delta_param[size_t(s.beam)]];
      const double along = s.n_dot_u * std::cos(d) + s.n_dot_up * std::sin(d);
      const double sigma = std::hypot(config.range_noise_m * along, config.residual_floor_m);
      if (it == 0) {
        w[i] = 1.0 / (sigma * sigma);
        continue;
      }
      const double u = (residual(s) - z(s).dot(offset[size_t(s.group)])) / std::max(config.loss_sigmas * sigma, band_cut);
      w[i] = std::abs(u) < 1.0 ? std::pow(1.0 - u * u, 2) / (sigma * sigma) : 0.0;
    }
    Eigen::VectorXd grad;
    accumulate(&grad);
    for (int g = 0; g < G; ++g) {
      const Eigen::LDLT<Mat3> Ag(A[size_t(g)] + 1e-9 * Mat3::Identity());
      H.noalias() -= B[size_t(g)] * Ag.solve(B[size_t(g)].transpose());
      grad.noalias() -= B[size_t(g)] * Ag.solve(Ar[size_t(g)]);
    }
    pin_gauge(H, &grad);
    const double ridge = 1e-12 * std::max(1e-30, H.trace() / P);
    x += -(H + ridge * Eigen::MatrixXd::Identity(P, P)).ldlt().solve(grad);
    fit_offsets();
    if (it == 0) {  // the residuals as recorded (x = 0), offsets and tilts removed, unweighted
      const Eigen::VectorXd kept = x;
      x.setZero();
      fit_offsets();
      out.rms_before_m = weighted_rms();
      x = kept;
      fit_offsets();
    }
  }
  // Covariances at the solution.
  accumulate(nullptr);
  std::vector<Eigen::Matrix<double, Eigen::Dynamic, 3>> M(n_groups);  // B_g A_g⁻¹: J̃_i = J_i − M_g z_i
  for (int g = 0; g < G; ++g) {
    M[size_t(g)] = Eigen::LDLT<Mat3>(A[size_t(g)] + 1e-9 * Mat3::Identity()).solve(B[size_t(g)].transpose()).transpose();
    H.noalias() -= M[size_t(g)] * B[size_t(g)].transpose();
  }
  pin_gauge(H, nullptr);  // the gauge's own variance is removed by the least-spread report
  const Eigen::MatrixXd Hinv = H.ldlt().solve(Eigen::MatrixXd::Identity(P, P));
  // Two sandwiches: clustered by scan (one pose error per scan) and by beam (one beam's own
  // offset, common to all scans, is what the tied fit leaves in its residuals).
  Eigen::MatrixXd S = Eigen::MatrixXd::Zero(P, n_scans), S_beam = Eigen::MatrixXd::Zero(P, n_beams);
  double swr2 = 0;
  for (size_t i = 0; i < used.size(); ++i) {
    const GroundSample& s = used[i];
    const double r = residual(s) - z(s).dot(offset[size_t(s.group)]);
    int idx[3];
    double val[3];
    jac(s, idx, val);
    // The Jacobian with the group's offset and tilt projected out (the scores of a scan need not:
    // a scan's groups sum w z r̃ to zero).
    Eigen::VectorXd J = -M[size_t(s.group)] * z(s);
    for (int j = 0; j < K; ++j) S(idx[j], s.scan) += w[i] * val[j] * r, J[idx[j]] += val[j];
    S_beam.col(s.beam) += w[i] * r * J;
    swr2 += w[i] * r * r;
  }
  const double dof = std::max(1.0, double(used.size()) - P - 3.0 * G);
  out.V = (swr2 / dof) * Hinv;
  for (const Eigen::MatrixXd& C : {S, S_beam}) {
    const Eigen::MatrixXd V = Hinv * (C * C.transpose()) * Hinv;
    if (V.diagonal().sum() > out.V.diagonal().sum()) out.V = V;
  }
  out.x = x;
  out.rms_after_m = weighted_rms();
  return out;
}

}  // namespace

Estimate estimate(const std::vector<GroundSample>& samples, int n_beams, const CalibrateConfig& config) {
  Estimate e;
  e.beam_points.assign(size_t(n_beams), 0);
  std::vector<std::set<int>> beam_scans(static_cast<size_t>(n_beams));
  for (const GroundSample& s : samples) ++e.beam_points[size_t(s.beam)], beam_scans[size_t(s.beam)].insert(s.scan);
  e.beam_scans.assign(size_t(n_beams), 0);
  for (int b = 0; b < n_beams; ++b) e.beam_scans[size_t(b)] = int(beam_scans[size_t(b)].size());
  // Parameters: δ_b of each observed beam, then c1, c2.
  std::vector<int> param(size_t(n_beams), -1);
  int nb = 0;
  for (int b = 0; b < n_beams; ++b)
    if (e.beam_points[size_t(b)] >= config.min_beam_points && e.beam_scans[size_t(b)] >= config.min_beam_scans) param[size_t(b)] = nb++;
  e.beam_observed.assign(size_t(n_beams), false);
  for (int b = 0; b < n_beams; ++b) e.beam_observed[size_t(b)] = param[size_t(b)] >= 0;
  std::vector<GroundSample> used;
  for (const GroundSample& s : samples)
    if (param[size_t(s.beam)] >= 0) used.push_back(s);
  std::unordered_map<int, int> group_index, scan_index;
  for (GroundSample& s : used) {
    s.group = group_index.emplace(s.group, int(group_index.size())).first->second;
    s.scan = scan_index.emplace(s.scan, int(scan_index.size())).first->second;
  }
  e.groups = int(group_index.size());
  e.scans = int(scan_index.size());
  e.reason = coverage(used, config, e);
  if (!e.reason.empty()) return e;

  // A level sensor over a level floor sees each beam at one range and incidence: there its
  // elevation offset and the bias shift the beam's floor alike, and only a tilted sensor (ramps,
  // the floor below seen from a ramp) sees one beam at several incidences and tells them apart.
  // So all are estimated together: (1) every beam tied to one offset, with c1, c2 (the start,
  // and the answer with one beam); (2) one offset per beam with c1, c2 free. Fixing the law from
  // (1) and fitting the beams after it (as before) leaks the beams' own spread into the law and
  // the law's error into the steep beams (a 1 cm error at 60° moves a beam at 3 m by 0.1°).
  const std::vector<int> tied(size_t(n_beams), 0);
  const Solution common = solve(used, tied, 1, true, 0.0, 0.0, 0.0, e.groups, e.scans, n_beams, config);
  const Solution joint = nb > 1 ? solve(used, param, nb, true, 0.0, 0.0, common.x[0], e.groups, e.scans, n_beams, config)
                                : common;
  e.rms_before_m = common.rms_before_m;
  e.rms_after_m = joint.rms_after_m;
  // The gauge: δ_b + k tan|e_b| lifts every beam's floor by the same k h (a change of the sensor's
  // height h over the floor, which the free plane offsets absorb; exactly so from a level sensor
  // at any height), so the floors fix the offsets only up to k. Reported in the least-spread
  // gauge: k minimising the offsets' spread over the well observed beams (those with σ within
  // max_beam_sigma_deg); their mean is the common offset. With no spread this is the truth; with
  // a spread s over N beams its mean is uncertain by ~s/√N beyond σ (README).
  Eigen::VectorXd tan_e = Eigen::VectorXd::Zero(nb);
  {
    std::vector<double> elevation_sum(size_t(n_beams), 0.0);
    for (const GroundSample& s : used) elevation_sum[size_t(s.beam)] += s.elevation_rad;
    for (int b = 0; b < n_beams; ++b)
      if (param[size_t(b)] >= 0) tan_e[param[size_t(b)]] = std::tan(std::abs(elevation_sum[size_t(b)] / e.beam_points[size_t(b)]));
  }
  auto least_spread = [&](const std::vector<bool>& good) {  // δ ↦ δ + k(δ) tan|e|, k over the good beams
    double n = 0, mean_t = 0;
    for (int k = 0; k < nb; ++k)
      if (good[size_t(k)]) n += 1, mean_t += tan_e[k];
    mean_t /= std::max(1.0, n);
    Eigen::VectorXd tc = Eigen::VectorXd::Zero(nb);
    for (int k = 0; k < nb; ++k)
      if (good[size_t(k)]) tc[k] = tan_e[k] - mean_t;
    Eigen::MatrixXd M = Eigen::MatrixXd::Identity(nb, nb);
    if (n >= 3 && tc.squaredNorm() > 1e-12) M -= tan_e * tc.transpose() / tc.squaredNorm();
    return M;
  };
  std::vector<bool> good(size_t(nb), true);
  Eigen::VectorXd delta = joint.x.head(nb);
  Eigen::MatrixXd V = joint.V.topLeftCorner(nb, nb);
  if (nb > 1)
    for (int pass = 0; pass < 2; ++pass) {
      const Eigen::MatrixXd M = least_spread(good);
      delta = M * joint.x.head(nb);
      V = M * joint.V.topLeftCorner(nb, nb) * M.transpose();
      for (int k = 0; k < nb; ++k) good[size_t(k)] = std::sqrt(std::max(0.0, V(k, k))) <= config.max_beam_sigma_deg * kDeg;
      if (std::count(good.begin(), good.end(), true) < 3) good.assign(size_t(nb), true);
    }
  Eigen::VectorXd mean_of = Eigen::VectorXd::Zero(nb);
  for (int k = 0; k < nb; ++k)
    if (good[size_t(k)]) mean_of[k] = 1.0;
  mean_of /= mean_of.sum();
  e.common_deg = mean_of.dot(delta) / kDeg;
  e.common_sigma_deg = std::sqrt(std::max(0.0, mean_of.dot(V * mean_of))) / kDeg;
  e.offset_deg.assign(size_t(n_beams), e.common_deg);
  e.offset_sigma_deg.assign(size_t(n_beams), e.common_sigma_deg);
  for (int b = 0; b < n_beams; ++b) {
    const int k = param[size_t(b)];
    if (k < 0) continue;
    e.beam_observed[size_t(b)] = good[size_t(k)];
    if (!good[size_t(k)]) continue;  // too weakly observed: the common offset
    e.offset_deg[size_t(b)] = delta[k] / kDeg;
    e.offset_sigma_deg[size_t(b)] = std::sqrt(std::max(0.0, V(k, k))) / kDeg;
  }
  e.c1_m = joint.x[nb], e.c2_m = joint.x[nb + 1];
  e.bias_cov = joint.V.block<2, 2>(nb, nb);
  if (!(e.common_sigma_deg <= config.max_elevation_sigma_deg))
    e.reason = strf("the common elevation offset's sigma %.4f deg exceeds %.4f deg", e.common_sigma_deg,
                    config.max_elevation_sigma_deg);
  else if (!(e.bias_sigma_at_m(80.0) <= config.max_bias_sigma_m))
    e.reason = strf("the range bias' sigma at 80 deg %.4f m exceeds %.4f m", e.bias_sigma_at_m(80.0), config.max_bias_sigma_m);
  e.refused = !e.reason.empty();
  return e;
}

}  // namespace gs::calibrate
