#include "stages/ground-fit/ground_fit.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <map>
#include <random>
#include <unordered_map>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/local_map.hpp"
#include "io/pcd.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "pipeline/plane.hpp"

namespace gs::ground_fit {
namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {
constexpr double kDeg = 3.14159265358979323846 / 180.0;

void require(bool ok, const std::string& what) {
  if (!ok) throw ConfigError("ground-fit." + what);
}

// Voxel hash of point indices, for the local normals.
struct Grid {
  double cell;
  std::unordered_map<uint64_t, std::vector<int>> cells;
  static uint64_t key(const Eigen::Vector3i& c) {
    return (uint64_t(uint32_t(c.x()) & 0x1FFFFF) << 42) | (uint64_t(uint32_t(c.y()) & 0x1FFFFF) << 21) |
           uint64_t(uint32_t(c.z()) & 0x1FFFFF);
  }
  Eigen::Vector3i coord(const Eigen::Vector3d& p) const {
    return (p / cell).array().floor().cast<int>();
  }
};
}  // namespace

void GroundFitConfig::validate() const {
  require(lateral_half_width_m > 0, "lateral_half_width_m must be > 0");
  require(path_half_length_m >= 0, "path_half_length_m must be >= 0");
  require(path_step_m > 0, "path_step_m must be > 0");
  require(path_max_tilt_deg > 0 && path_max_tilt_deg < 90, "path_max_tilt_deg must be in (0, 90)");
  require(height_tolerance_m > 0, "height_tolerance_m must be > 0");
  require(lidar_height_m >= 0, "lidar_height_m must be >= 0");
  require(normal_radius_m > 0, "normal_radius_m must be > 0");
  require(normal_min_neighbors >= 3, "normal_min_neighbors must be >= 3");
  require(ransac_iterations > 0, "ransac_iterations must be > 0");
  require(ransac_inlier_m > 0, "ransac_inlier_m must be > 0");
  require(contact_tolerance_m > 0, "contact_tolerance_m must be > 0");
  require(max_plane_normal_angle_deg > 0 && max_plane_normal_angle_deg < 90,
          "max_plane_normal_angle_deg must be in (0, 90)");
  require(max_point_normal_angle_deg > 0 && max_point_normal_angle_deg < 90,
          "max_point_normal_angle_deg must be in (0, 90)");
  require(max_iterations > 0, "max_iterations must be > 0");
  require(min_inliers >= 3, "min_inliers must be >= 3");
  require(min_rcond >= 0 && min_rcond < 1, "min_rcond must be in [0, 1)");
  require(min_plane_distance_m > 0, "min_plane_distance_m must be > 0");
  require(cov_scale > 0, "cov_scale must be > 0");
  require(sigma_floor_distance_m >= 0 && sigma_floor_angle_deg >= 0, "sigma floors must be >= 0");
  require(disc_radius_m >= 0, "disc_radius_m must be >= 0");
}

double GroundFitConfig::disc_radius() const {
  // A ground tilted by path_max_tilt_deg against the vehicle's (the bound at
  // which the path region ends: another plane) leaves the height band at this
  // distance; nearer, the band cannot tell it from the vehicle's own plane.
  return disc_radius_m > 0 ? disc_radius_m : height_tolerance_m / std::tan(path_max_tilt_deg * kDeg);
}

const char* region_name(GroundRegion region) {
  return region == GroundRegion::kPath ? "path" : "local_map";
}

std::vector<PathSample> path_near(const std::vector<Eigen::Isometry3d>& T_world_lidar,
                                  size_t keyframe_pose, const Eigen::Isometry3d& T_lidar_base,
                                  const GroundFitConfig& config, int* keyframe_sample) {
  assert(keyframe_pose < T_world_lidar.size());
  const size_t n = T_world_lidar.size();
  std::vector<Eigen::Isometry3d> T_world_base(n);
  std::vector<double> s(n, 0.0);  // arc length of the contact point
  for (size_t i = 0; i < n; ++i) {
    T_world_base[i] = T_world_lidar[i] * T_lidar_base;
    if (i) s[i] = s[i - 1] + (T_world_base[i].translation() - T_world_base[i - 1].translation()).norm();
  }
  const Eigen::Isometry3d T_kf_world = T_world_lidar[keyframe_pose].inverse();
  const double s_kf = s[keyframe_pose];
  const double lo = std::max(s.front(), s_kf - config.path_half_length_m);
  const double hi = std::min(s.back(), s_kf + config.path_half_length_m);
  std::vector<double> targets;
  for (double x = s_kf; x >= lo - 1e-9; x -= config.path_step_m) targets.insert(targets.begin(), x);
  *keyframe_sample = int(targets.size()) - 1;
  for (double x = s_kf + config.path_step_m; x <= hi + 1e-9; x += config.path_step_m) targets.push_back(x);

  std::vector<PathSample> out;
  size_t i = 0;
  for (double x : targets) {
    Eigen::Isometry3d T;
    if (std::abs(x - s_kf) < 1e-12) {
      T = T_world_base[keyframe_pose];
    } else {
      while (i + 1 < n && s[i + 1] < x) ++i;
      const size_t j = std::min(i + 1, n - 1);
      const double len = s[j] - s[i];
      T = len > 1e-12 ? interpolate(T_world_base[i], T_world_base[j], std::clamp((x - s[i]) / len, 0.0, 1.0))
                      : T_world_base[i];
    }
    const Eigen::Isometry3d T_kf_base = T_kf_world * T;
    out.push_back({T_kf_base.translation(), T_kf_base.linear().col(2), T_kf_base.linear().col(0)});
  }
  return out;
}

std::vector<PathSample> path_on_own_plane(const std::vector<PathSample>& path, int* keyframe_sample,
                                          double max_tilt_deg) {
  const int k = *keyframe_sample;
  assert(k >= 0 && k < int(path.size()));
  const double cos_max = std::cos(max_tilt_deg * kDeg);
  const Eigen::Vector3d& up = path[size_t(k)].up;
  int lo = k, hi = k;
  while (lo > 0 && path[size_t(lo - 1)].up.dot(up) >= cos_max) --lo;
  while (hi + 1 < int(path.size()) && path[size_t(hi + 1)].up.dot(up) >= cos_max) ++hi;
  *keyframe_sample = k - lo;
  return {path.begin() + lo, path.begin() + hi + 1};
}

namespace {
// The gated points (near[q], gated against path[sample_of[q]]) whose local
// normal, among the gated points within normal_radius_m, is within
// max_point_normal_angle_deg of that sample's up.
std::vector<int> with_ground_normals(const LocalMap& map, const std::vector<int>& near,
                                     const std::vector<int>& sample_of, const std::vector<PathSample>& path,
                                     const GroundFitConfig& config) {
  Grid grid{config.normal_radius_m, {}};
  for (int k : near) grid.cells[Grid::key(grid.coord(map.points[size_t(k)]))].push_back(k);
  const double r2 = config.normal_radius_m * config.normal_radius_m;
  const double cos_max = std::cos(config.max_point_normal_angle_deg * kDeg);
  std::vector<int> out;
  for (size_t q = 0; q < near.size(); ++q) {
    const Eigen::Vector3d& p = map.points[size_t(near[q])];
    const Eigen::Vector3i c = grid.coord(p);
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    Eigen::Matrix3d sum2 = Eigen::Matrix3d::Zero();
    int count = 0;
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz) {
          const auto it = grid.cells.find(Grid::key(c + Eigen::Vector3i(dx, dy, dz)));
          if (it == grid.cells.end()) continue;
          for (int k : it->second) {
            const Eigen::Vector3d& o = map.points[size_t(k)];
            if ((o - p).squaredNorm() > r2) continue;
            sum += o;
            sum2 += o * o.transpose();
            ++count;
          }
        }
    if (count < config.normal_min_neighbors) continue;
    const Eigen::Vector3d mean = sum / count;
    const Eigen::Matrix3d cov = sum2 / count - mean * mean.transpose();
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
    const Eigen::Vector3d normal = es.eigenvectors().col(0);
    if (std::abs(normal.dot(path[size_t(sample_of[q])].up)) < cos_max) continue;
    out.push_back(near[q]);
  }
  return out;
}
}  // namespace

std::vector<int> segment_ground(const LocalMap& map, const std::vector<PathSample>& path,
                                int keyframe_sample, const GroundFitConfig& config) {
  assert(!path.empty() && keyframe_sample >= 0 && keyframe_sample < int(path.size()));
  const Eigen::Vector3d c0 = path[size_t(keyframe_sample)].contact;
  double reach = 0;
  for (const PathSample& s : path) reach = std::max(reach, (s.contact - c0).norm());
  reach += config.lateral_half_width_m + config.height_tolerance_m + config.path_step_m;
  const double reach2 = reach * reach;

  // Lateral, height and path-end gates against the nearest path sample.
  std::vector<int> near;
  std::vector<int> sample_of;
  for (size_t k = 0; k < map.points.size(); ++k) {
    const Eigen::Vector3d& p = map.points[k];
    if ((p - c0).squaredNorm() > reach2) continue;
    size_t best = 0;
    double best_d2 = 1e300;
    for (size_t s = 0; s < path.size(); ++s) {
      const double d2 = (p - path[s].contact).squaredNorm();
      if (d2 < best_d2) best_d2 = d2, best = s;
    }
    const PathSample& ps = path[best];
    const Eigen::Vector3d d = p - ps.contact;
    const double h = ps.up.dot(d);
    const double along = ps.forward.dot(d);
    const double lateral = (d - h * ps.up - along * ps.forward).norm();
    if (std::abs(h) > config.height_tolerance_m || lateral > config.lateral_half_width_m) continue;
    const bool end = best == 0 || best + 1 == path.size();
    if (end && std::abs(along) > config.path_step_m) continue;
    near.push_back(int(k));
    sample_of.push_back(int(best));
  }

  return with_ground_normals(map, near, sample_of, path, config);
}

std::vector<int> segment_ground_disc(const LocalMap& map, const PathSample& vehicle, double radius_m,
                                     const GroundFitConfig& config, const std::vector<DiscCut>& cuts) {
  // The ground the vehicle stands on, assumed one plane near it (paper §IV-C),
  // in every direction instead of along a path that is not there yet: height
  // along the vehicle's up within the band, distance across it within the disc.
  const double r2 = radius_m * radius_m;
  std::vector<int> near;
  for (size_t k = 0; k < map.points.size(); ++k) {
    const Eigen::Vector3d d = map.points[k] - vehicle.contact;
    const double h = vehicle.up.dot(d);
    if (std::abs(h) > config.height_tolerance_m || d.squaredNorm() - h * h > r2) continue;
    const bool cut = std::any_of(cuts.begin(), cuts.end(),
                                 [&](const DiscCut& c) { return c.direction.dot(d) >= c.distance_m; });
    if (!cut) near.push_back(int(k));
  }
  return with_ground_normals(map, near, std::vector<int>(near.size(), 0), {vehicle}, config);
}

RansacResult ransac_plane(const LocalMap& map, const std::vector<int>& candidates,
                          const PathSample& vehicle, const GroundFitConfig& config, unsigned seed) {
  RansacResult best;
  if (candidates.size() < 3) return best;
  std::mt19937 rng(seed);
  std::uniform_int_distribution<size_t> pick(0, candidates.size() - 1);
  const double cos_max = std::cos(config.max_plane_normal_angle_deg * kDeg);
  size_t best_count = 0;
  HessePlane best_plane;
  for (int it = 0; it < config.ransac_iterations; ++it) {
    const Eigen::Vector3d& a = map.points[size_t(candidates[pick(rng)])];
    const Eigen::Vector3d& b = map.points[size_t(candidates[pick(rng)])];
    const Eigen::Vector3d& c = map.points[size_t(candidates[pick(rng)])];
    Eigen::Vector3d n = (b - a).cross(c - a);
    const double len = n.norm();
    if (len < 1e-6) continue;
    n /= len;
    if (std::abs(n.dot(vehicle.up)) < cos_max) continue;             // normal close to the vehicle's up
    const double d = n.dot(a);
    if (std::abs(n.dot(vehicle.contact) - d) > config.contact_tolerance_m) continue;  // through the wheels
    size_t count = 0;
    for (int k : candidates)
      if (std::abs(n.dot(map.points[size_t(k)]) - d) <= config.ransac_inlier_m) ++count;
    if (count > best_count) best_count = count, best_plane = {n, d};
  }
  if (best_count == 0) return best;
  best.found = true;
  best.cp = cp_from_hesse(best_plane);  // eq. (4)
  for (int k : candidates)
    if (std::abs(best_plane.n.dot(map.points[size_t(k)]) - best_plane.d) <= config.ransac_inlier_m)
      best.inliers.push_back(k);
  return best;
}

WeightedFit fit_cp_plane(const std::vector<Eigen::Vector3d>& points,
                         const std::vector<Eigen::Matrix3d>& covariances, const Eigen::Vector3d& cp0,
                         int max_iterations, double convergence_m) {
  assert(points.size() == covariances.size() && points.size() >= 3);
  WeightedFit fit;
  fit.cp = cp0;  // Π_l, the linearization point
  auto normal_equations = [&](const Eigen::Vector3d& cp, Eigen::Matrix3d* H, Eigen::Vector3d* g,
                              double* chi2) {
    H->setZero();
    g->setZero();
    *chi2 = 0;
    for (size_t i = 0; i < points.size(); ++i) {
      const double r = cp_fit_residual(cp, points[i]);                            // eq. (8)
      const double w = 1.0 / std::max(1.0 / cp_fit_information(cp, covariances[i]), 1e-12);  // eq. (9)
      const Eigen::RowVector3d J = cp_fit_jacobian(cp, points[i]);               // eq. (10)
      *H += J.transpose() * w * J;                                               // eq. (11): Σ Jᵢᵀ Ωᵢ Jᵢ
      *g += J.transpose() * w * r;                                               // eq. (11): Σ Jᵢᵀ Ωᵢ rᵢ
      *chi2 += r * w * r;                                                        // eq. (7)
    }
  };
  Eigen::Matrix3d H;
  Eigen::Vector3d g;
  double chi2 = 0;
  for (fit.iterations = 0; fit.iterations < max_iterations;) {
    normal_equations(fit.cp, &H, &g, &chi2);
    const Eigen::Vector3d delta = -H.ldlt().solve(g);  // eq. (11)
    if (!delta.allFinite()) break;
    fit.cp += delta;                                   // eq. (12)
    ++fit.iterations;
    if (fit.cp.norm() < kMinCpNorm) break;
    if (delta.norm() < convergence_m) {
      fit.converged = true;
      break;
    }
  }
  if (fit.cp.norm() < kMinCpNorm) {
    fit.converged = false;
    return fit;
  }
  normal_equations(fit.cp, &H, &g, &chi2);
  fit.information = H;
  fit.cov = H.inverse();  // eq. (13): (Σ Jᵢᵀ Ωᵢ Jᵢ)⁻¹
  double sum = 0, sum2 = 0, max_abs = 0;
  for (const Eigen::Vector3d& p : points) {
    const double r = cp_fit_residual(fit.cp, p);
    sum += r, sum2 += r * r, max_abs = std::max(max_abs, std::abs(r));
  }
  const double n = double(points.size());
  fit.residuals = {std::sqrt(sum2 / n), sum / n, max_abs, n > 3 ? chi2 / (n - 3) : 0.0};
  return fit;
}

Eigen::Matrix3d scaled_covariance(const Eigen::Vector3d& cp, const Eigen::Matrix3d& cov_raw,
                                  const GroundFitConfig& config) {
  const HessePlane h = hesse_from_cp(cp);
  const Eigen::Matrix3d along = h.n * h.n.transpose();
  const double tangential = h.d * config.sigma_floor_angle_deg * kDeg;  // a tilt δ moves Π by d δ across n
  return config.cov_scale * cov_raw +
         config.sigma_floor_distance_m * config.sigma_floor_distance_m * along +
         tangential * tangential * (Eigen::Matrix3d::Identity() - along);
}

namespace {
// Steps 2–3 and the acceptance checks over one region's candidates.
GroundFit fit_region(const LocalMap& map, const std::vector<int>& candidates, const PathSample& vehicle,
                     GroundRegion region, const GroundFitConfig& config, unsigned seed) {
  GroundFit out;
  out.region = region;
  out.candidates = int(candidates.size());
  if (out.candidates < config.min_inliers) {
    out.reason = strf("too few ground points %s (%d < min_inliers %d)",
                      region == GroundRegion::kPath ? "near the path" : "in the local map's disc",
                      out.candidates, config.min_inliers);
    return out;
  }
  const RansacResult ransac = ransac_plane(map, candidates, vehicle, config, seed);
  out.ransac_inliers = int(ransac.inliers.size());
  if (!ransac.found) {
    out.reason = "RANSAC found no plane through the wheel contact point with a normal close to the vehicle's up";
    return out;
  }
  if (out.ransac_inliers < config.min_inliers) {
    out.reason = strf("too few inliers (%d < min_inliers %d)", out.ransac_inliers, config.min_inliers);
    return out;
  }
  if (ransac.cp.norm() < config.min_plane_distance_m) {
    out.reason = strf("plane %.3f m from the LiDAR, below min_plane_distance_m (CP singularity)",
                      ransac.cp.norm());
    return out;
  }
  std::vector<Eigen::Vector3d> pts;
  std::vector<Eigen::Matrix3d> covs;
  for (int k : ransac.inliers) pts.push_back(map.points[size_t(k)]), covs.push_back(map.covariances[size_t(k)]);
  const WeightedFit fit = fit_cp_plane(pts, covs, ransac.cp, config.max_iterations, config.convergence_m);
  out.inliers = int(pts.size());
  out.iterations = fit.iterations;
  out.converged = fit.converged;
  out.residuals = fit.residuals;
  if (!fit.converged) {
    out.reason = strf("the weighted fit did not converge in %d iterations", fit.iterations);
    return out;
  }
  out.cp_lidar = fit.cp;
  const Eigen::Vector3d ev = Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(fit.information).eigenvalues();
  out.rcond = ev(2) > 0 ? std::max(0.0, ev(0)) / ev(2) : 0.0;
  const HessePlane h = hesse_from_cp(fit.cp);
  out.normal_angle_to_up_deg = std::acos(std::min(1.0, std::abs(h.n.dot(vehicle.up)))) / kDeg;
  out.contact_distance_m = std::abs(h.n.dot(vehicle.contact) - h.d);
  if (out.rcond < config.min_rcond || !fit.cov.allFinite()) {
    out.reason = strf("ill-conditioned fit (rcond %.3g < min_rcond %.3g)", out.rcond, config.min_rcond);
    return out;
  }
  if (h.d < config.min_plane_distance_m) {
    out.reason = strf("plane %.3f m from the LiDAR, below min_plane_distance_m (CP singularity)", h.d);
    return out;
  }
  out.cov_raw = fit.cov;
  out.cov = scaled_covariance(fit.cp, fit.cov, config);
  out.accepted = true;
  return out;
}
}  // namespace

GroundFit fit_keyframe(const LocalMap& map, const std::vector<PathSample>& full_path, int keyframe_sample,
                       const GroundFitConfig& config, unsigned seed) {
  // Only the ground the vehicle stands on: at a ramp junction or on a
  // vertical curve the path beyond is another plane, whose points within the
  // height band would tilt the fit.
  const int full_sample = keyframe_sample;
  const std::vector<PathSample> path = path_on_own_plane(full_path, &keyframe_sample, config.path_max_tilt_deg);
  const PathSample& vehicle = path[size_t(keyframe_sample)];
  GroundFit out = fit_region(map, segment_ground(map, path, keyframe_sample, config), vehicle,
                             GroundRegion::kPath, config, seed);
  out.path_samples = int(path.size());
  // The paper's region where it holds enough ground; where it does not (too
  // few candidates or RANSAC inliers: a short path), the disc under the
  // key-frame. Other rejections (ill-conditioned, no convergence, CP
  // singularity) are the plane's, not the region's, and stand.
  if (out.accepted || out.ransac_inliers >= config.min_inliers || !config.local_map_fallback) return out;
  // The disc assumes one plane around the key-frame. Where the path shows
  // the ground bending (path_on_own_plane cut it: a ramp's start, a vertical
  // curve), the disc is cut by the line across the path at each sample
  // beyond the cut: the ramp ahead is left out, the ground behind and beside
  // stays. (Ending the disc at that sample's distance left a 16-beam
  // sensor, which meets the floor 6.7 m out, no ground at all on the first
  // key-frames of a garage whose ramp starts 2 m ahead: small16-noimu.)
  const double radius_m = config.disc_radius();
  const int lo = full_sample - keyframe_sample, hi = lo + int(path.size());
  std::vector<DiscCut> cuts;
  double nearest_cut_m = 0.0;
  for (int i = 0; i < int(full_path.size()); ++i) {
    if (i >= lo && i < hi) continue;
    const Eigen::Vector3d d = full_path[size_t(i)].contact - vehicle.contact;
    // Samples above or below the height band (a helix's turn overhead) do
    // not cut: the path's first samples beyond the cut, near the plane, do.
    if (std::abs(vehicle.up.dot(d)) > config.height_tolerance_m) continue;
    const Eigen::Vector3d across = d - vehicle.up * vehicle.up.dot(d);
    const double distance_m = across.norm();
    if (distance_m >= radius_m) continue;
    if (distance_m < 1e-6) {  // the path leaves the plane under the key-frame itself: no disc
      cuts = {DiscCut{vehicle.forward, 0.0}, DiscCut{-vehicle.forward, 0.0}};
      nearest_cut_m = 0.0;
      break;
    }
    cuts.push_back({across / distance_m, distance_m});
    nearest_cut_m = nearest_cut_m > 0 ? std::min(nearest_cut_m, distance_m) : distance_m;
  }
  GroundFit disc = fit_region(map, segment_ground_disc(map, vehicle, radius_m, config, cuts), vehicle,
                              GroundRegion::kLocalMap, config, seed);
  disc.disc_radius_m = radius_m;
  disc.disc_cut_m = nearest_cut_m;
  disc.path_samples = out.path_samples;
  disc.path_ransac_inliers = out.ransac_inliers;
  disc.path_reason = out.reason;
  return disc;
}

LocalMap read_local_map(const fs::path& pcd) {
  io::LocalMap m = io::read_local_map(pcd);  // either layout (io/local_map.hpp), covariances checked
  return LocalMap{std::move(m.points), std::move(m.covariances)};
}

json to_json(int keyframe_id, int scan, const GroundFit& fit) {
  json j = {{"id", keyframe_id},
            {"scan", scan},
            {"rejected", !fit.accepted},
            {"reason", fit.reason},
            {"region", region_name(fit.region)},
            {"path_samples", fit.path_samples},
            {"candidates", fit.candidates},
            {"ransac_inliers", fit.ransac_inliers},
            {"inliers", fit.inliers},
            {"iterations", fit.iterations},
            {"converged", fit.converged}};
  if (fit.region == GroundRegion::kLocalMap)
    j["path_region"] = {{"ransac_inliers", fit.path_ransac_inliers}, {"reason", fit.path_reason},
                        {"disc_radius_m", fit.disc_radius_m}, {"disc_cut_m", fit.disc_cut_m}};
  if (fit.inliers > 0)
    j["residuals"] = {{"rms_m", fit.residuals.rms_m},
                      {"mean_m", fit.residuals.mean_m},
                      {"max_abs_m", fit.residuals.max_abs_m},
                      {"chi2_per_dof", fit.residuals.chi2_per_dof}};
  if (fit.accepted) {
    j["cp_lidar"] = {fit.cp_lidar.x(), fit.cp_lidar.y(), fit.cp_lidar.z()};
    j["cov"] = io::matrix_to_json<3, 3>(fit.cov);
    j["cov_raw"] = io::matrix_to_json<3, 3>(fit.cov_raw);
    j["rcond"] = fit.rcond;
    j["normal_angle_to_up_deg"] = fit.normal_angle_to_up_deg;
    j["contact_distance_m"] = fit.contact_distance_m;
  }
  return j;
}

namespace {
double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + long(v.size() / 2), v.end());
  return v[v.size() / 2];
}
}  // namespace

Result run(const GroundFitConfig& config, StageContext& ctx) {
  config.validate();
  const fs::path kf_dir = ctx.work / "keyframe-export";
  const fs::path kf_file = kf_dir / "keyframes.json";
  const io::Keyframes kfs = io::read_keyframes(kf_file);
  ctx.qa.input(kf_file, "keyframes");

  Eigen::Isometry3d T_base_lidar = Eigen::Isometry3d::Identity();
  if (config.lidar_height_m > 0) {
    T_base_lidar.translation() = Eigen::Vector3d(0, 0, config.lidar_height_m);
  } else {
    const io::Session session = io::open_session(ctx.session);
    T_base_lidar = session.meta.T_base_lidar;
    if (T_base_lidar.translation().z() <= 0)
      ctx.qa.warn("the session's T_base_lidar puts the LiDAR at height " +
                  strf("%.3f", T_base_lidar.translation().z()) +
                  " m above the base frame: set ground-fit.lidar_height_m if the ground is not found");
  }
  const Eigen::Isometry3d T_lidar_base = T_base_lidar.inverse();

  // The path: the odometry's every scan when present, else the key-frames.
  std::vector<Eigen::Isometry3d> poses;
  std::vector<size_t> kf_pose(kfs.keyframes.size());
  const fs::path traj_file = ctx.work / "odometry" / "trajectory.tum";
  if (fs::exists(traj_file)) {
    const io::Trajectory traj = io::read_tum(traj_file);
    ctx.qa.input(traj_file, "trajectory");
    for (const auto& p : traj) poses.push_back(p.T);
    for (size_t k = 0; k < kfs.keyframes.size(); ++k) {
      const io::Keyframe& kf = kfs.keyframes[k];
      if (kf.scan < 0 || size_t(kf.scan) >= traj.size() || std::abs(traj[size_t(kf.scan)].stamp - kf.stamp) > 1e-3)
        throw InputError(kf_file, strf("key-frame %d: scan %d has no pose with its stamp in %s", kf.id,
                                       kf.scan, traj_file.string().c_str()));
      kf_pose[k] = size_t(kf.scan);
      poses[size_t(kf.scan)] = kf.T_world_kf;  // the key-frame's own frame, exactly
    }
  } else {
    ctx.qa.warn("no " + traj_file.string() + ": the path near each key-frame is the key-frame poses");
    for (size_t k = 0; k < kfs.keyframes.size(); ++k) poses.push_back(kfs.keyframes[k].T_world_kf), kf_pose[k] = k;
  }

  Result result;
  result.fits.resize(kfs.keyframes.size());
  std::vector<std::string> errors(kfs.keyframes.size());
  Progress progress("ground-fit", kfs.keyframes.size());
#pragma omp parallel for schedule(dynamic)
  for (long k = 0; k < long(kfs.keyframes.size()); ++k) {
    try {
      const io::Keyframe& kf = kfs.keyframes[size_t(k)];
      const LocalMap map = read_local_map(io::local_map_path(kf_dir, kf.id));
      int sample = 0;
      const std::vector<PathSample> path = path_near(poses, kf_pose[size_t(k)], T_lidar_base, config, &sample);
      result.fits[size_t(k)] = fit_keyframe(map, path, sample, config, unsigned(config.seed + kf.id));
    } catch (const std::exception& e) {
      errors[size_t(k)] = e.what();
    }
    progress.tick();
  }
  progress.done();
  for (const std::string& e : errors)
    if (!e.empty()) throw InputError(e);

  json doc = {{"frame", "keyframe LiDAR"}, {"keyframes", json::array()}};
  std::map<std::string, int> reasons;
  std::map<std::string, int> by_region = {{region_name(GroundRegion::kPath), 0},
                                          {region_name(GroundRegion::kLocalMap), 0}};
  std::vector<double> rms, chi2, sigma_d, sigma_angle;
  for (size_t k = 0; k < result.fits.size(); ++k) {
    const GroundFit& fit = result.fits[k];
    ctx.qa.input(io::local_map_path(kf_dir, kfs.keyframes[k].id), "local_map");
    doc["keyframes"].push_back(to_json(kfs.keyframes[k].id, kfs.keyframes[k].scan, fit));
    if (!fit.accepted) {
      ++reasons[fit.reason.substr(0, fit.reason.find(" ("))];
      continue;
    }
    ++result.accepted;
    ++by_region[region_name(fit.region)];
    const HessePlane h = hesse_from_cp(fit.cp_lidar);
    rms.push_back(fit.residuals.rms_m);
    chi2.push_back(fit.residuals.chi2_per_dof);
    sigma_d.push_back(std::sqrt(h.n.dot(fit.cov * h.n)));
    sigma_angle.push_back(std::sqrt(std::max(0.0, fit.cov.trace() - h.n.dot(fit.cov * h.n)) / 2) / h.d / kDeg);
  }
  doc["accepted"] = result.accepted;
  doc["rejected"] = int(result.fits.size()) - result.accepted;
  const fs::path out = ctx.out / "planes.json";
  io::write_artifact(out, doc, "groundslam.planes", 1);
  ctx.qa.output(out);

  ctx.qa.count("keyframes", double(result.fits.size()));
  ctx.qa.count("ground_observations", result.accepted);
  ctx.qa.count("rejected", double(result.fits.size()) - result.accepted);
  json& q = ctx.qa.quality();
  q["rejection_reasons"] = reasons;
  q["accepted_by_region"] = by_region;  // path: the paper's region; local_map: the disc fallback
  q["median_rms_m"] = median(rms);
  q["median_chi2_per_dof"] = median(chi2);
  q["median_sigma_distance_m"] = median(sigma_d);
  q["median_sigma_tilt_deg"] = median(sigma_angle);
  if (result.fits.empty()) ctx.qa.warn("no key-frames: planes.json is empty");
  else if (result.accepted == 0) ctx.qa.warn("no key-frame has a ground observation (see rejection_reasons)");
  log::info(strf("%d of %zu key-frames observe the ground (%d from the path, %d from the local map's disc)",
                 result.accepted, result.fits.size(), by_region["path"], by_region["local_map"]));
  return result;
}

}  // namespace gs::ground_fit
