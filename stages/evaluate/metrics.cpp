#include "stages/evaluate/metrics.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <limits>

#include "pipeline/geometry.hpp"
#include "pipeline/log.hpp"

namespace gs::evaluate {
namespace {
constexpr double kDeg = 180.0 / M_PI;
}

Matches match_by_stamp(const std::vector<double>& ref_stamps, const std::vector<double>& est_stamps,
                       double tolerance_s) {
  // best[j]: the estimate closest to reference j within the tolerance (npos: none).
  constexpr size_t npos = std::numeric_limits<size_t>::max();
  std::vector<size_t> best(ref_stamps.size(), npos);
  std::vector<double> best_dt(ref_stamps.size(), std::numeric_limits<double>::infinity());
  for (size_t i = 0; i < est_stamps.size(); ++i) {
    const double t = est_stamps[i];
    const auto it = std::lower_bound(ref_stamps.begin(), ref_stamps.end(), t);
    size_t j = npos;
    double dt = std::numeric_limits<double>::infinity();
    if (it != ref_stamps.end()) {
      j = size_t(it - ref_stamps.begin());
      dt = *it - t;
    }
    if (it != ref_stamps.begin() && t - *(it - 1) < dt) {
      j = size_t(it - ref_stamps.begin()) - 1;
      dt = t - *(it - 1);
    }
    if (j == npos || !(dt <= tolerance_s) || dt >= best_dt[j]) continue;
    best[j] = i;
    best_dt[j] = dt;
  }
  Matches m;
  for (size_t j = 0; j < best.size(); ++j) {
    if (best[j] == npos) continue;
    m.ref_index.push_back(j);
    m.est_index.push_back(best[j]);
    m.max_dt_s = std::max(m.max_dt_s, best_dt[j]);
  }
  return m;
}

Matches match_by_index(size_t count) {
  Matches m;
  for (size_t i = 0; i < count; ++i) {
    m.ref_index.push_back(i);
    m.est_index.push_back(i);
  }
  return m;
}

Stats statistics(std::vector<double> v) {
  Stats s;
  if (v.empty()) return s;
  const double n = double(v.size());
  double sum = 0.0, sum_sq = 0.0;
  for (double x : v) {
    sum += x;
    sum_sq += x * x;
  }
  s.mean = sum / n;
  s.rmse = std::sqrt(sum_sq / n);
  double var = 0.0;  // two-pass: no cancellation
  for (double x : v) var += (x - s.mean) * (x - s.mean);
  s.std = std::sqrt(var / n);
  std::sort(v.begin(), v.end());
  s.min = v.front();
  s.max = v.back();
  const size_t h = v.size() / 2;
  s.median = v.size() % 2 ? v[h] : 0.5 * (v[h - 1] + v[h]);
  return s;
}

Eigen::Vector3d euler_xyz(const Eigen::Matrix3d& R) {
  // R = Rz(ψ) Ry(θ) Rx(φ) has R20 = −sin θ, R21 = cos θ sin φ, R22 = cos θ cos φ,
  // R10 = sin ψ cos θ, R00 = cos ψ cos θ.
  const double roll = std::atan2(R(2, 1), R(2, 2));
  const double pitch = std::asin(std::clamp(-R(2, 0), -1.0, 1.0));
  const double yaw = std::atan2(R(1, 0), R(0, 0));
  return {roll, pitch, yaw};
}

Ate compute_ate(const Poses& T_world_ref, const Poses& T_world_est) {
  assert(T_world_ref.size() == T_world_est.size() && !T_world_ref.empty());
  const size_t n = T_world_ref.size();
  std::vector<Eigen::Vector3d> p_ref(n), p_est(n);
  for (size_t i = 0; i < n; ++i) {
    p_ref[i] = T_world_ref[i].translation();
    p_est[i] = T_world_est[i].translation();
  }
  Ate ate;
  ate.frames = n;
  ate.alignment = align_se3(p_ref, p_est);
  const Eigen::Isometry3d& T_ref_est = ate.alignment.T_ref_est;

  Eigen::Vector3d sum_sq_xyz = Eigen::Vector3d::Zero(), sum_sq_rpy = Eigen::Vector3d::Zero();
  std::vector<double> trans_err(n), rot_err(n);
  for (size_t i = 0; i < n; ++i) {
    // Estimate in the reference world: T_world_ref ≈ T_ref_est · T_world_est.
    const Eigen::Isometry3d T_aligned = T_ref_est * T_world_est[i];
    const Eigen::Vector3d e = T_world_ref[i].translation() - T_aligned.translation();
    // Rotation error in the frame itself: R_ref⁻¹ · R_est (DESIGN.md, "Measuring").
    const Eigen::Matrix3d R_err = T_world_ref[i].linear().transpose() * T_aligned.linear();
    const Eigen::Vector3d rpy = euler_xyz(R_err);
    sum_sq_xyz += e.cwiseAbs2();
    sum_sq_rpy += rpy.cwiseAbs2();
    trans_err[i] = e.norm();
    rot_err[i] = rotation_angle(R_err) * kDeg;
  }
  ate.trans_xyz_m = (sum_sq_xyz / double(n)).cwiseSqrt();
  ate.rpy_deg = (sum_sq_rpy / double(n)).cwiseSqrt() * kDeg;
  ate.trans_error_m = statistics(std::move(trans_err));
  ate.rot_error_deg = statistics(std::move(rot_err));
  ate.trans_m = ate.trans_error_m.rmse;
  ate.rot_deg = ate.rot_error_deg.rmse;
  return ate;
}

Rpe compute_rpe(const Poses& T_world_ref, const Poses& T_world_est,
                const std::vector<double>& lengths_m, int step) {
  assert(T_world_ref.size() == T_world_est.size() && step >= 1);
  const size_t n = T_world_ref.size();
  Rpe rpe;
  // Distance along the reference path at each frame.
  std::vector<double> dist(n, 0.0);
  for (size_t i = 1; i < n; ++i)
    dist[i] = dist[i - 1] +
              (T_world_ref[i].translation() - T_world_ref[i - 1].translation()).norm();
  rpe.path_length_m = n ? dist.back() : 0.0;

  double sum_t = 0.0, sum_r = 0.0;
  for (double length : lengths_m) {
    RpeLength row;
    row.length_m = length;
    for (size_t first = 0; first < n; first += size_t(step)) {
      // The first frame strictly more than `length` further along (devkit's
      // lastFrameFromSegmentLength); dist is non-decreasing.
      const auto it = std::upper_bound(dist.begin() + long(first), dist.end(), dist[first] + length);
      if (it == dist.end()) break;  // later starts are shorter still
      const size_t last = size_t(it - dist.begin());
      const Eigen::Isometry3d delta_ref = T_world_ref[first].inverse() * T_world_ref[last];
      const Eigen::Isometry3d delta_est = T_world_est[first].inverse() * T_world_est[last];
      const Eigen::Isometry3d error = delta_est.inverse() * delta_ref;
      const double t_rel = error.translation().norm() / length;
      const double r_rel = rotation_angle(error.linear()) / length;
      row.segments += 1;
      row.trans_pct += 100.0 * t_rel;
      row.rot_deg_per_m += kDeg * r_rel;
    }
    if (row.segments == 0) {
      rpe.skipped_lengths_m.push_back(length);
      continue;
    }
    rpe.segments += row.segments;
    sum_t += row.trans_pct;
    sum_r += row.rot_deg_per_m;
    row.trans_pct /= double(row.segments);
    row.rot_deg_per_m /= double(row.segments);
    rpe.by_length.push_back(row);
  }
  rpe.available = rpe.segments > 0;
  if (rpe.available) {
    rpe.trans_pct = sum_t / double(rpe.segments);
    rpe.rot_deg_per_m = sum_r / double(rpe.segments);
  }
  if (!rpe.skipped_lengths_m.empty()) {
    std::string list;
    for (double l : rpe.skipped_lengths_m) list += (list.empty() ? "" : ", ") + strf("%g", l);
    rpe.reason = strf("the reference path is %.1f m long: no segment of %s m fits",
                      rpe.path_length_m, list.c_str());
  }
  return rpe;
}

}  // namespace gs::evaluate
