#include "stages/calibrate/calibrate.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <exception>
#include <map>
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
using nlohmann::json;
constexpr double kDeg = M_PI / 180.0;

void CalibrateConfig::validate() const {
  auto need = [](bool ok, const char* what) {
    if (!ok) throw ConfigError(std::string("calibrate: ") + what);
  };
  need(max_scans >= 1 && points_per_scan >= 1, "max_scans and points_per_scan must be >= 1");
  need(min_range_m >= 0 && max_range_m > min_range_m, "need 0 <= min_range_m < max_range_m");
  need(band_m > 0 && loss_scale_m > 0, "band_m and loss_scale_m must be > 0");
  need(iterations >= 1 && min_beam_points >= 1 && min_points >= 1, "iterations, min_beam_points, min_points must be >= 1");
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
  std::vector<GroundSample> found;
  for (size_t i = 0; i < raw.size(); ++i) {
    const Eigen::Vector3d q = raw.xyz[i].cast<double>();
    const double rho = q.norm();
    if (rho < config.min_range_m || rho > config.max_range_m || beam_of[i] < 0) continue;
    const Eigen::Vector3d p = scan.xyz[i].cast<double>();
    size_t best = 0;
    double r = std::numeric_limits<double>::infinity();
    for (size_t k = 0; k < n_s.size(); ++k) {
      const double rk = n_s[k].dot(p) - d_s[k];
      if (std::abs(rk) < std::abs(r)) r = rk, best = k;
    }
    if (!(std::abs(r) <= config.band_m)) continue;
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

Estimate estimate(const std::vector<GroundSample>& samples, int n_beams, const CalibrateConfig& config) {
  Estimate e;
  e.beam_points.assign(size_t(n_beams), 0);
  for (const GroundSample& s : samples) ++e.beam_points[size_t(s.beam)];
  // Parameters: δ_b of each observed beam, then c1, c2.
  std::vector<int> param(size_t(n_beams), -1);
  int nb = 0;
  for (int b = 0; b < n_beams; ++b)
    if (e.beam_points[size_t(b)] >= config.min_beam_points) param[size_t(b)] = nb++;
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

  const int P = nb + 2, G = e.groups;
  Eigen::VectorXd x = Eigen::VectorXd::Zero(P), offset = Eigen::VectorXd::Zero(G);
  auto residual = [&](const GroundSample& s) {  // r_i(x) before the group offset
    return s.residual_at(x[param[size_t(s.beam)]], x[nb], x[nb + 1]);
  };
  auto jac = [&](const GroundSample& s, int* idx, double* val) {  // the 3 non-zeros of ∂r_i/∂x at x
    const double d = x[param[size_t(s.beam)]];
    const double along = s.n_dot_u * std::cos(d) + s.n_dot_up * std::sin(d);
    const double xi = std::acos(std::min(1.0, std::abs(along))) / (M_PI / 2);
    // The corrected ray's range to the plane n·p = d_s + o_g (d_s = ρ n·u − r0), not the measured
    // one: a Jacobian that carries the range noise correlates with the residual and biases δ by
    // ~σ_ρ² n·u / (ρ² n·ê) (errors in variables); far from grazing only, the measured one there.
    const double plane = s.range_m * s.n_dot_u - s.residual_m + offset[s.group];
    const double range = std::abs(along) > 0.05 ? plane / along : s.range_m - x[nb] * xi - x[nb + 1] * xi * xi;
    idx[0] = param[size_t(s.beam)], idx[1] = nb, idx[2] = nb + 1;
    val[0] = range * (-s.n_dot_u * std::sin(d) + s.n_dot_up * std::cos(d));  // the point moves by ρ δ ê
    val[1] = -xi * along, val[2] = -xi * xi * along;                           // ... by −β u
  };
  std::vector<double> w(used.size(), 1.0);
  Eigen::MatrixXd H(P, P);
  // Gauss-Newton on Σ w (r_i(x) − o_g)², re-weighted by a Cauchy loss that narrows from half the
  // band to its scale (far residuals start at decimetres). The offsets o_g are eliminated
  // (Schur complement): H = Σ w J Jᵀ − Σ_g b_g b_gᵀ / a_g, g = Σ w J r − Σ_g b_g (Σ_g w r) / a_g.
  for (int it = 0; it < config.iterations + 2; ++it) {
    const double scale = std::max(config.loss_scale_m, 0.5 * config.band_m * std::pow(0.5, it));
    if (it > 0)
      for (size_t i = 0; i < used.size(); ++i) {
        const double r = (residual(used[i]) - offset[used[i].group]) / scale;
        w[i] = 1.0 / (1.0 + r * r);
      }
    H.setZero();
    Eigen::VectorXd grad = Eigen::VectorXd::Zero(P);
    Eigen::MatrixXd b = Eigen::MatrixXd::Zero(P, G);
    Eigen::VectorXd a = Eigen::VectorXd::Zero(G), ar = Eigen::VectorXd::Zero(G);
    std::vector<double> r(used.size());
    for (size_t i = 0; i < used.size(); ++i) {
      const GroundSample& s = used[i];
      int idx[3];
      double val[3];
      jac(s, idx, val);
      r[i] = residual(s);
      for (int j = 0; j < 3; ++j) {
        for (int k = 0; k < 3; ++k) H(idx[j], idx[k]) += w[i] * val[j] * val[k];
        grad[idx[j]] += w[i] * val[j] * r[i];
        b(idx[j], s.group) += w[i] * val[j];
      }
      a[s.group] += w[i], ar[s.group] += w[i] * r[i];
    }
    for (int g = 0; g < G; ++g) {
      if (a[g] <= 0) continue;
      H.noalias() -= b.col(g) * b.col(g).transpose() / a[g];
      grad.noalias() -= b.col(g) * (ar[g] / a[g]);
    }
    const double ridge = 1e-12 * std::max(1e-30, H.trace() / P);
    x += -(H + ridge * Eigen::MatrixXd::Identity(P, P)).ldlt().solve(grad);
    // The offsets that minimise the weighted residuals at the new x.
    Eigen::VectorXd swr = Eigen::VectorXd::Zero(G);
    for (size_t i = 0; i < used.size(); ++i) swr[used[i].group] += w[i] * residual(used[i]);
    offset = swr.cwiseQuotient(a.cwiseMax(1e-12));
  }
  // Covariances: least squares σ̂² H⁻¹ and the sandwich H⁻¹ (Σ_scans s sᵀ) H⁻¹, s = Σ w J r̃.
  const Eigen::MatrixXd Hinv = H.ldlt().solve(Eigen::MatrixXd::Identity(P, P));
  Eigen::MatrixXd S = Eigen::MatrixXd::Zero(P, e.scans);
  double swr2 = 0, sw = 0, swr02 = 0;
  Eigen::VectorXd offset0 = Eigen::VectorXd::Zero(G), w0 = Eigen::VectorXd::Zero(G);
  for (size_t i = 0; i < used.size(); ++i) offset0[used[i].group] += w[i] * used[i].residual_m, w0[used[i].group] += w[i];
  offset0 = offset0.cwiseQuotient(w0.cwiseMax(1e-12));
  for (size_t i = 0; i < used.size(); ++i) {
    const GroundSample& s = used[i];
    const double r = residual(s) - offset[s.group];
    int idx[3];
    double val[3];
    jac(s, idx, val);
    for (int j = 0; j < 3; ++j) S(idx[j], s.scan) += w[i] * val[j] * r;
    swr2 += w[i] * r * r, sw += w[i];
    swr02 += w[i] * std::pow(s.residual_m - offset0[s.group], 2);
  }
  const double dof = std::max(1.0, double(used.size()) - P - G);
  const Eigen::MatrixXd V_ls = (swr2 / dof) * Hinv, V_sandwich = Hinv * (S * S.transpose()) * Hinv;
  const Eigen::MatrixXd V = V_ls.diagonal().sum() > V_sandwich.diagonal().sum() ? V_ls : V_sandwich;
  e.rms_before_m = std::sqrt(swr02 / std::max(1e-12, sw));
  e.rms_after_m = std::sqrt(swr2 / std::max(1e-12, sw));

  // The common offset: the mean of the observed beams' δ_b, σ from aᵀ V a.
  Eigen::VectorXd mean = Eigen::VectorXd::Zero(P);
  mean.head(nb).setConstant(1.0 / nb);
  e.common_deg = mean.dot(x) / kDeg;
  e.common_sigma_deg = std::sqrt(std::max(0.0, mean.dot(V * mean))) / kDeg;
  e.offset_deg.assign(size_t(n_beams), e.common_deg);
  e.offset_sigma_deg.assign(size_t(n_beams), e.common_sigma_deg);
  for (int b = 0; b < n_beams; ++b)
    if (param[size_t(b)] >= 0) {
      const int k = param[size_t(b)];
      e.offset_deg[size_t(b)] = x[k] / kDeg;
      e.offset_sigma_deg[size_t(b)] = std::sqrt(std::max(0.0, V(k, k))) / kDeg;
    }
  e.c1_m = x[nb], e.c2_m = x[nb + 1];
  e.bias_cov = V.block<2, 2>(nb, nb);
  if (!(e.common_sigma_deg <= config.max_elevation_sigma_deg))
    e.reason = strf("the common elevation offset's sigma %.4f deg exceeds %.4f deg", e.common_sigma_deg,
                    config.max_elevation_sigma_deg);
  else if (!(e.bias_sigma_at_m(80.0) <= config.max_bias_sigma_m))
    e.reason = strf("the range bias' sigma at 80 deg %.4f m exceeds %.4f m", e.bias_sigma_at_m(80.0), config.max_bias_sigma_m);
  e.refused = !e.reason.empty();
  return e;
}

namespace {

fs::path first_existing(const fs::path& work, const std::string& file, std::string* stage) {
  for (const char* st : {"loop-close", "optimize"})
    if (fs::exists(work / st / file)) {
      *stage = st;
      return work / st / file;
    }
  throw InputError(work / "loop-close" / file, "missing (and no optimize/" + file + "): calibrate runs after loop-close");
}

std::vector<FloorPlane> read_floors(const fs::path& file) {
  const json doc = io::read_artifact(file, "groundslam.keyframes_optimized", 1);
  std::vector<FloorPlane> floors;
  try {
    for (const json& l : doc.at("landmarks")) {
      if (l.at("floor").is_null()) continue;
      FloorPlane f;
      f.floor = json_int(l, "floor", file, "landmark");
      f.normal_world = io::matrix_from_json<3, 1>(l.at("normal_world"), file, "landmark normal").normalized();
      f.offset_m = l.at("offset_m").get<double>();
      floors.push_back(f);
    }
  } catch (const json::exception& e) {
    throw InputError(file, std::string("malformed landmarks: ") + e.what());
  }
  return floors;
}

io::LidarCalibration identity_for(const io::Session& session, const std::string& beams_from, int n_beams) {
  io::LidarCalibration c;
  c.beams_from = beams_from;
  if (beams_from == "nominal") c.beam_elevation_deg = session.meta.lidar.vertical_angles_deg;
  c.elevation_offset_deg.assign(size_t(n_beams), 0.0);
  return c;
}

json quality_of(const Estimate& e) {
  json q = {{"refused", e.refused}, {"reason", e.reason}, {"points", e.points}, {"scans", e.scans},
            {"groups", e.groups}, {"far_share", e.far_share}, {"incidence_p05_deg", e.incidence_p05_deg},
            {"incidence_p95_deg", e.incidence_p95_deg}};
  if (e.refused) return q;
  json beams = json::array();
  for (size_t b = 0; b < e.offset_deg.size(); ++b)
    beams.push_back({{"beam", b}, {"points", e.beam_points[b]}, {"observed", bool(e.beam_observed[b])},
                     {"offset_deg", e.offset_deg[b]}, {"sigma_deg", e.offset_sigma_deg[b]}});
  q["common_offset_deg"] = e.common_deg;
  q["common_offset_sigma_deg"] = e.common_sigma_deg;
  q["beams"] = beams;
  q["bias"] = {{"model", "incidence_poly2"},
               {"c1_m", e.c1_m}, {"c1_sigma_m", std::sqrt(std::max(0.0, e.bias_cov(0, 0)))},
               {"c2_m", e.c2_m}, {"c2_sigma_m", std::sqrt(std::max(0.0, e.bias_cov(1, 1)))},
               {"at_45_deg_m", e.bias_at_m(45)}, {"at_45_deg_sigma_m", e.bias_sigma_at_m(45)},
               {"at_80_deg_m", e.bias_at_m(80)}, {"at_80_deg_sigma_m", e.bias_sigma_at_m(80)}};
  q["rms_before_m"] = e.rms_before_m;
  q["rms_after_m"] = e.rms_after_m;
  return q;
}

}  // namespace

void run(const CalibrateConfig& config, StageContext& ctx) {
  const io::Session session = io::open_session(ctx.session);
  ctx.qa.input(ctx.session, "session");
  // Beams: the ring column, else the nominal angles, else one beam.
  const PointCloud first = io::read_scan(session, 0);
  std::string beams_from = !first.ring.empty() ? "ring" : !session.meta.lidar.vertical_angles_deg.empty() ? "nominal" : "single";
  int n_beams = beams_from == "nominal" ? int(session.meta.lidar.vertical_angles_deg.size()) : 1;
  if (beams_from == "ring") {
    n_beams = std::max(1, session.meta.lidar.beams);
    for (uint16_t r : first.ring) n_beams = std::max(n_beams, int(r) + 1);
  }
  io::LidarCalibration cal = identity_for(session, beams_from, n_beams);
  json& q = ctx.qa.quality();
  q["enabled"] = config.enabled;
  q["beams_from"] = beams_from;
  q["beams"] = n_beams;
  const fs::path out = ctx.out / "calibration.json";
  if (!config.enabled) {
    q["refused"] = false;
    io::write_artifact(out, io::lidar_calibration_json(cal), "groundslam.lidar_calibration", 1);
    ctx.qa.output(out);
    ctx.qa.warn("calibration disabled (calibrate.enabled: false): the identity calibration is written");
    return;
  }
  std::string traj_stage, floors_stage;
  const fs::path traj_file = first_existing(ctx.work, "trajectory.tum", &traj_stage);
  const fs::path floors_file = first_existing(ctx.work, "keyframes_optimized.json", &floors_stage);
  const io::Trajectory traj = io::read_tum(traj_file);
  ctx.qa.input(traj_file, "trajectory");
  ctx.qa.input(floors_file, "floor landmarks");
  if (traj.size() != session.size())
    throw InputError(traj_file, strf("%zu poses for %zu scans", traj.size(), session.size()));
  const std::vector<FloorPlane> floors = read_floors(floors_file);
  // The scans as recorded, compensated by the recorded motion; no vertical-angle correction:
  // the estimate is the sensor's whole offset.
  const io::ScanReader reader(session, ctx.work);
  if (reader.motion_source() != "none") ctx.qa.input(ctx.work / reader.motion_source(), "scan motion");

  std::vector<size_t> todo;
  const size_t stride = std::max<size_t>(1, (session.size() + size_t(config.max_scans) - 1) / size_t(config.max_scans));
  for (size_t s = 0; s < session.size(); s += stride) todo.push_back(s);
  std::vector<std::vector<GroundSample>> per_scan(todo.size());
  Progress progress("sampling the floors", todo.size());
  std::exception_ptr error;
  if (!floors.empty()) {
#pragma omp parallel for schedule(dynamic, 1)
    for (long k = 0; k < long(todo.size()); ++k) {
      try {
        const size_t s = todo[size_t(k)];
        const PointCloud raw = io::read_scan(session, s);
        const PointCloud scan = compensate(raw, reader.motion(s));
        std::vector<int> beam_of(raw.size());
        for (size_t i = 0; i < raw.size(); ++i) beam_of[i] = std::min(cal.beam(raw, i), n_beams - 1);
        sample_scan(raw, scan, beam_of, traj[s].T, floors, int(s), config, per_scan[size_t(k)]);
      } catch (...) {
#pragma omp critical(calibrate_error)
        if (!error) error = std::current_exception();
      }
      progress.tick();
    }
  }
  progress.done();
  if (error) std::rethrow_exception(error);
  std::vector<GroundSample> samples;
  for (const auto& v : per_scan) samples.insert(samples.end(), v.begin(), v.end());
  ctx.qa.count("scans_sampled", double(todo.size()));
  ctx.qa.count("floors", double(floors.size()));
  ctx.qa.count("ground_samples", double(samples.size()));

  Estimate e = estimate(samples, n_beams, config);
  if (floors.empty()) e.reason = "no floor landmarks in " + floors_file.string();
  q.update(quality_of(e));
  q["beams_from"] = beams_from;
  if (e.refused) {
    ctx.qa.warn("calibration refused, the identity is written: " + e.reason);
  } else {
    cal.identity = false;
    cal.elevation_offset_deg = e.offset_deg;
    cal.bias_c1_m = e.c1_m, cal.bias_c2_m = e.c2_m;
    log::info(strf("common elevation offset %.4f ± %.4f deg; range bias %.4f ± %.4f m at 45 deg, %.4f ± %.4f m at 80 deg",
                   e.common_deg, e.common_sigma_deg, e.bias_at_m(45), e.bias_sigma_at_m(45), e.bias_at_m(80),
                   e.bias_sigma_at_m(80)));
  }
  io::write_artifact(out, io::lidar_calibration_json(cal), "groundslam.lidar_calibration", 1);
  ctx.qa.output(out);
}

}  // namespace gs::calibrate
