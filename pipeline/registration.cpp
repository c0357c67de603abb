#include "pipeline/registration.hpp"

#include "pipeline/parallel.hpp"

#include <omp.h>

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cassert>
#include <functional>
#include <limits>
#include <stdexcept>

namespace gs {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Fibonacci hashing of a voxel key into a table of 2^k slots.
inline uint64_t slot_hash(uint64_t key) { return key * 0x9E3779B97F4A7C15ull; }

size_t table_size_for(size_t n) {
  size_t cap = 16;
  while (cap < 2 * n) cap <<= 1;
  return cap;
}

// Fixed number of work chunks: reductions sum the chunks in order, so the
// result does not depend on the number of threads.
constexpr int kChunks = 64;

// The kChunks chunks of a loop: on the pool when it pays (parallel), else here.
void for_each_chunk(bool parallel, const std::function<void(int)>& fn) {
  if (parallel)
    parallel::for_chunks(kChunks, fn);
  else
    for (int c = 0; c < kChunks; ++c) fn(c);
}

// Second eigenvalue of a planar neighbourhood: at least this share of the total.
constexpr double kMinSpread = 0.05;

}  // namespace

// ---------------------------------------------------------------------------

Eigen::Matrix3d sensor_point_covariance(const Eigen::Vector3d& p_sensor, const PointNoise& noise) {
  const double range = p_sensor.norm();
  const double across = noise.angle_sigma_rad * range;
  const double sr2 = noise.range_sigma_m * noise.range_sigma_m, sa2 = across * across;
  if (range < 1e-9) return Eigen::Matrix3d::Identity() * std::max(sr2, 1e-12);
  const Eigen::Vector3d u = p_sensor / range;
  // Σ = σ_r² u uᵀ + (σ_θ r)² (I - u uᵀ)
  return sa2 * Eigen::Matrix3d::Identity() + (sr2 - sa2) * (u * u.transpose());
}

// ---------------------------------------------------------------------------

std::vector<uint32_t> voxel_downsample_indices(const std::vector<Eigen::Vector3d>& points,
                                               double voxel_m) {
  assert(voxel_m > 0);
  const double inv = 1.0 / voxel_m;
  auto key_of = [&](size_t i) { return voxel_key((points[i] * inv).array().floor().cast<int>()); };
  // The table holds the kept voxels only: it starts small (a scan has far
  // fewer voxels than points, and a small table stays in cache) and doubles
  // when half full.
  size_t cap = table_size_for(points.size() / 16);
  uint64_t mask = cap - 1;
  int shift = 64 - __builtin_ctzll(cap);
  std::vector<uint64_t> table(cap, ~uint64_t(0));
  // The slot of key: where it is, or the free slot where it goes.
  auto slot_of = [&](uint64_t key) {
    uint64_t s = (slot_hash(key) >> shift) & mask;
    while (table[s] != ~uint64_t(0) && table[s] != key) s = (s + 1) & mask;
    return s;
  };
  std::vector<uint32_t> kept;
  kept.reserve(points.size() / 4 + 16);
  for (size_t i = 0; i < points.size(); ++i) {
    const uint64_t key = key_of(i);
    const uint64_t s = slot_of(key);
    if (table[s] == key) continue;
    table[s] = key;
    kept.push_back(uint32_t(i));
    if (2 * kept.size() > cap) {  // rehash the kept voxels into twice the slots
      cap *= 2;
      mask = cap - 1;
      shift = 64 - __builtin_ctzll(cap);
      table.assign(cap, ~uint64_t(0));
      for (const uint32_t j : kept) {
        const uint64_t kj = key_of(j);
        table[slot_of(kj)] = kj;
      }
    }
  }
  return kept;
}

std::vector<Eigen::Vector3d> voxel_downsample(const std::vector<Eigen::Vector3d>& points,
                                              double voxel_m) {
  const std::vector<uint32_t> idx = voxel_downsample_indices(points, voxel_m);
  std::vector<Eigen::Vector3d> out(idx.size());
  for (size_t i = 0; i < idx.size(); ++i) out[i] = points[idx[i]];
  return out;
}

// ---------------------------------------------------------------------------

int64_t VoxelHashMap::find_slot(uint64_t key) const {
  const int shift = 64 - __builtin_ctzll(mask_ + 1);
  uint64_t s = (slot_hash(key) >> shift) & mask_;
  while (true) {
    const uint64_t k = slot_key_[s];
    if (k == key) return int64_t(s);
    if (k == kEmpty) return -1;
    s = (s + 1) & mask_;
  }
}

void VoxelHashMap::build(const std::vector<Eigen::Vector3d>& points, double voxel_m) {
  assert(voxel_m > 0);
  assert(points.size() < std::numeric_limits<uint32_t>::max());
  points_ = &points;
  voxel_m_ = voxel_m;
  inv_voxel_ = 1.0 / voxel_m;
  index_points();
  const size_t n = points.size();
  normal_state_.assign(n, 0);
  normals_.resize(n);
  centroids_.resize(n);
}

void VoxelHashMap::rebuild_keeping_normals(const Eigen::Isometry3d& T_new_old, const std::vector<int>& from,
                                           const std::vector<Eigen::Vector3d>& removed) {
  assert(points_);
  const std::vector<Eigen::Vector3d>& pts = *points_;
  const size_t n = pts.size();
  assert(points_->size() < std::numeric_limits<uint32_t>::max());
  assert(n == from.size());
  {  // the normals in the new order
    state_scratch_.assign(n, 0);
    normal_scratch_.resize(n);
    centroid_scratch_.resize(n);
    for (size_t j = 0; j < n; ++j) {
      if (from[j] < 0) continue;
      state_scratch_[j] = normal_state_[from[j]];
      normal_scratch_[j] = normals_[from[j]];
      centroid_scratch_[j] = centroids_[from[j]];
    }
    normal_state_.swap(state_scratch_);
    normals_.swap(normal_scratch_);
    centroids_.swap(centroid_scratch_);
  }
  if (!T_new_old.matrix().isIdentity(0.0)) {
    const Eigen::Matrix3d R = T_new_old.linear();
    for (size_t j = 0; j < n; ++j)
      if (normal_state_[j] == 1) {
        normals_[j] = R * normals_[j];
        centroids_[j] = T_new_old * centroids_[j];
      }
  }
  index_points();
  if (normal_radius_m_ <= 0) return;
  // Points within the normal radius of a removed or added point: their
  // neighbourhood changed (a margin for rounding: rather one too many).
  const double reach2 = normal_radius_m_ * normal_radius_m_ * (1.0 + 1e-9) + 1e-12;
  auto invalidate_near = [&](const Eigen::Vector3d& q) {
    for_each_near_point(q, normal_radius_m_, [&](int i, const Eigen::Vector3d& p) {
      if ((p - q).squaredNorm() <= reach2) normal_state_[i] = 0;
    });
  };
  for (const Eigen::Vector3d& q : removed) invalidate_near(q);
  for (size_t j = 0; j < from.size(); ++j)
    if (from[j] < 0) invalidate_near(pts[j]);
}

void VoxelHashMap::index_points() {
  const std::vector<Eigen::Vector3d>& points = *points_;
  const size_t n = points.size();
  point_slot_.resize(n);
  // The table holds the voxels, not the points: sized from the last build's
  // voxel count (a sliding map changes little from one build to the next) or
  // an eighth of the points, and doubled whenever half full — a small table
  // stays in cache.
  size_t cap = table_size_for(std::max(voxels_, n / 8));
  for (;; cap *= 2) {
    mask_ = cap - 1;
    const int shift = 64 - __builtin_ctzll(cap);
    slot_key_.assign(cap, kEmpty);
    slot_count_.assign(cap, 0);
    voxels_ = 0;
    // Pass 1: the slot of every point's voxel, and the voxels' counts.
    bool fits = true;
    for (size_t i = 0; i < n && fits; ++i) {
      const uint64_t key = voxel_key(voxel_of(points[i]));
      uint64_t s = (slot_hash(key) >> shift) & mask_;
      while (slot_key_[s] != kEmpty && slot_key_[s] != key) s = (s + 1) & mask_;
      if (slot_key_[s] == kEmpty) {
        slot_key_[s] = key;
        fits = 2 * ++voxels_ <= cap;
      }
      ++slot_count_[s];
      point_slot_[i] = uint32_t(s);
    }
    if (fits) break;
  }
  // Pass 2: counting sort of the points by slot.
  slot_begin_.resize(cap);
  uint32_t running = 0;
  for (size_t s = 0; s < cap; ++s) {
    slot_begin_[s] = running;
    running += slot_count_[s];
  }
  order_.resize(n);
  for (size_t i = 0; i < n; ++i) order_[slot_begin_[point_slot_[i]]++] = uint32_t(i);
  for (size_t s = 0; s < cap; ++s) slot_begin_[s] -= slot_count_[s];
  sorted_.resize(n);
  for (size_t e = 0; e < n; ++e) sorted_[e] = points[order_[e]];
}

int VoxelHashMap::nearest(const Eigen::Vector3d& q, double max_dist_m, double* dist2_m2) const {
  int best = -1;
  double best_d2 = max_dist_m * max_dist_m;
  if (!points_ || voxels_ == 0) {
    if (dist2_m2) *dist2_m2 = best_d2;
    return best;
  }
  const Eigen::Vector3i c = voxel_of(q);
  const int r = std::max(1, int(std::ceil(max_dist_m * inv_voxel_)));
  // q's offset inside its voxel [m]: the distance from q to the voxel at
  // offset d along one axis is 0 for d = 0, (d - 1) · voxel + (voxel - f) for
  // d > 0, and (-d - 1) · voxel + f for d < 0.
  const Eigen::Vector3d f = q - c.cast<double>() * voxel_m_;
  auto gap = [&](int d, double fa) {
    return d == 0 ? 0.0 : d > 0 ? (d - 1) * voxel_m_ + (voxel_m_ - fa) : (-d - 1) * voxel_m_ + fa;
  };
  auto scan_voxel = [&](const Eigen::Vector3i& v) {
    const int64_t s = find_slot(voxel_key(v));
    if (s < 0) return;
    const uint32_t end = slot_begin_[s] + slot_count_[s];
    for (uint32_t e = slot_begin_[s]; e != end; ++e) {
      const double d2 = (sorted_[e] - q).squaredNorm();
      if (d2 < best_d2) {
        best_d2 = d2;
        best = int(order_[e]);
      }
    }
  };
  // q's own voxel first (the likely winner), then the others unless their
  // box lies farther than the best so far: same result, far fewer lookups.
  scan_voxel(c);
  for (int dx = -r; dx <= r; ++dx) {
    const double gx = gap(dx, f.x()), gx2 = gx * gx;
    if (gx2 >= best_d2) continue;
    for (int dy = -r; dy <= r; ++dy) {
      const double gy = gap(dy, f.y()), gxy2 = gx2 + gy * gy;
      if (gxy2 >= best_d2) continue;
      for (int dz = -r; dz <= r; ++dz) {
        if (dx == 0 && dy == 0 && dz == 0) continue;
        const double gz = gap(dz, f.z());
        if (gxy2 + gz * gz >= best_d2) continue;
        scan_voxel(c + Eigen::Vector3i(dx, dy, dz));
      }
    }
  }
  if (dist2_m2) *dist2_m2 = best_d2;
  return best;
}

int VoxelHashMap::count_in_voxel(const Eigen::Vector3d& q) const {
  if (!points_ || voxels_ == 0) return 0;
  const int64_t s = find_slot(voxel_key(voxel_of(q)));
  return s < 0 ? 0 : int(slot_count_[s]);
}

void VoxelHashMap::ensure_normals(const std::vector<int>& indices, double radius_m,
                                  int min_neighbours, int max_neighbours, double max_curvature) {
  if (radius_m != normal_radius_m_ || min_neighbours != normal_min_neighbours_ ||
      max_neighbours != normal_max_neighbours_ || max_curvature != normal_max_curvature_) {
    std::fill(normal_state_.begin(), normal_state_.end(), uint8_t(0));  // computed otherwise
    normal_radius_m_ = radius_m;
    normal_min_neighbours_ = min_neighbours;
    normal_max_neighbours_ = max_neighbours;
    normal_max_curvature_ = max_curvature;
  }
  // Collect the missing ones once (serially, so that no two threads write the
  // same normal), then compute them in parallel.
  todo_.clear();
  for (const int i : indices)
    if (i >= 0 && normal_state_[i] == 0) {
      normal_state_[i] = 3;  // queued
      todo_.push_back(i);
    }
  const std::vector<Eigen::Vector3d>& pts = *points_;
  const double r2 = radius_m * radius_m;
  parallel::for_range(todo_.size(), 256, [&](size_t begin, size_t end) {
    for (size_t k = begin; k < end; ++k) {
      const int i = todo_[k];
      const Eigen::Vector3d& c = pts[i];
      // The k nearest within the radius; moments about the query point (well
      // conditioned: the offsets are small).
      thread_local std::vector<std::pair<double, int>> near;
      near.clear();
      for_each_near_point(c, radius_m, [&](int j, const Eigen::Vector3d& p) {
        const double d2 = (p - c).squaredNorm();
        if (d2 <= r2) near.emplace_back(d2, j);
      });
      if (int(near.size()) > max_neighbours) {
        std::nth_element(near.begin(), near.begin() + max_neighbours, near.end());
        near.resize(max_neighbours);
      }
      Eigen::Vector3d sum = Eigen::Vector3d::Zero();
      Eigen::Matrix3d sum2 = Eigen::Matrix3d::Zero();
      const int count = int(near.size());
      for (const auto& [d2, j] : near) {
        const Eigen::Vector3d d = pts[j] - c;
        sum += d;
        sum2.noalias() += d * d.transpose();
      }
      uint8_t state = 2;
      if (count >= min_neighbours) {
        const Eigen::Vector3d mean = sum / count;
        const Eigen::Matrix3d cov = sum2 / count - mean * mean.transpose();
        Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es;
        es.computeDirect(cov);
        const Eigen::Vector3d ev = es.eigenvalues();  // ascending
        const double total = ev.sum();
        // Planar: thin across (surface variation λ0/Σλ small) and wide along
        // two directions (λ1 not negligible: points along one scan ring are a
        // line, whose smallest-eigenvalue direction is arbitrary).
        if (total > 0 && ev(0) / total <= max_curvature && ev(1) >= kMinSpread * total) {
          normals_[i] = es.eigenvectors().col(0).normalized();
          centroids_[i] = c + mean;
          state = 1;
        }
      }
      normal_state_[i] = state;
    }
  });
}

// ---------------------------------------------------------------------------

double robust_weight(const std::string& kernel, double scale_m, double r_m) {
  if (kernel == "geman_mcclure") {
    // ρ(r) = (κ r²/2) / (κ + r²) with κ = scale²: w = ρ'(r)/r = κ² / (κ + r²)².
    const double k = scale_m * scale_m;
    const double d = k + r_m * r_m;
    return (k * k) / (d * d);
  }
  if (kernel == "huber") {
    const double a = std::abs(r_m);
    return a <= scale_m ? 1.0 : scale_m / a;
  }
  return 1.0;
}

Matrix6d calibrate_covariance(const Matrix6d& censi, const CovarianceCalibration& c) {
  Matrix6d S = c.scale * censi;
  const double floor_r = c.min_sigma_rotation_deg * kPi / 180.0;
  const double floor_t = c.min_sigma_translation_m;
  Vector6d d;
  for (int k = 0; k < 6; ++k) {
    const double floor_sigma = k < 3 ? floor_r : floor_t;
    const double sigma = std::sqrt(std::max(S(k, k), 0.0));
    d(k) = sigma >= floor_sigma ? 1.0 : (sigma > 0 ? floor_sigma / sigma : 0.0);
    if (sigma <= 0) {  // no information on this axis from Censi: floor alone
      S.row(k).setZero();
      S.col(k).setZero();
      S(k, k) = floor_sigma * floor_sigma;
      d(k) = 1.0;
    }
  }
  return d.asDiagonal() * S * d.asDiagonal();
}

double point_to_plane_residual(const Eigen::Isometry3d& T, const Eigen::Vector3d& p,
                               const Eigen::Vector3d& m, const Eigen::Vector3d& n,
                               Eigen::Matrix<double, 1, 6>* J) {
  const double r = n.dot(T * p - m);
  if (J) {
    // r(ξ) = nᵀ(R (Exp(ω) p + v) + t - m) to first order in ξ = [ω, v]:
    // ∂r/∂ω = -nᵀ R [p]×  = (p × Rᵀn)ᵀ,  ∂r/∂v = nᵀ R = (Rᵀn)ᵀ.
    const Eigen::Vector3d n_s = T.linear().transpose() * n;
    J->head<3>() = p.cross(n_s).transpose();
    J->tail<3>() = n_s.transpose();
  }
  return r;
}

namespace {

struct Accumulator {
  Matrix6d H = Matrix6d::Zero();
  Vector6d g = Vector6d::Zero();
  Matrix6d M = Matrix6d::Zero();  // Censi: Σ_i B_i Σ_z B_iᵀ
  double r2 = 0.0;
  int inliers = 0;
  void clear() { *this = Accumulator(); }
};

// Sums chunk accumulators in chunk order (deterministic).
Accumulator sum_chunks(const std::array<Accumulator, kChunks>& chunks) {
  Accumulator total;
  for (const Accumulator& a : chunks) {
    total.H += a.H;
    total.g += a.g;
    total.M += a.M;
    total.r2 += a.r2;
    total.inliers += a.inliers;
  }
  return total;
}

}  // namespace

IcpResult register_point_to_plane(const std::vector<Eigen::Vector3d>& source,
                                  VoxelHashMap& target,
                                  const Eigen::Isometry3d& T_target_source_guess,
                                  const IcpConfig& config, const PointNoise& noise) {
  if (config.kernel != "geman_mcclure" && config.kernel != "huber" && config.kernel != "none")
    throw std::invalid_argument("icp.kernel: unknown kernel '" + config.kernel + "'");
  IcpResult result;
  result.T_target_source = T_target_source_guess;
  const size_t n = source.size();
  if (n == 0 || target.size() == 0) return result;

  const std::vector<Eigen::Vector3d>& map = target.points();
  const double max_d = config.max_correspondence_distance_m;
  const double eps_rot = config.convergence_rotation_deg * kPi / 180.0;
  std::vector<int> match(n, -1);
  std::array<Accumulator, kChunks> chunks;
  const size_t chunk_len = (n + kChunks - 1) / kChunks;

  // Nearest map point of every source point at T, normals for the matched.
  const bool parallel = n > 1024;  // below, threads cost more than they save
  auto associate = [&](const Eigen::Isometry3d& T) {
    for_each_chunk(parallel, [&](int c) {
      const size_t end = std::min(n, (c + 1) * chunk_len);
      for (size_t i = c * chunk_len; i < end; ++i) match[i] = target.nearest(T * source[i], max_d);
    });
    target.ensure_normals(match, config.normal_radius_m, config.normal_min_neighbours,
                          config.normal_max_neighbours, config.normal_max_curvature);
  };

  // Normal equations of the robust point-to-plane cost at T; with censi, also
  // Censi's Σ_i B_i Σ_z B_iᵀ.
  auto linearize = [&](const Eigen::Isometry3d& T, bool censi) {
    const Eigen::Matrix3d R = T.linear();
    for_each_chunk(parallel, [&](int c) {
      Accumulator& acc = chunks[c];
      acc.clear();
      const size_t end = std::min(n, (c + 1) * chunk_len);
      for (size_t i = c * chunk_len; i < end; ++i) {
        const int j = match[i];
        if (j < 0 || !target.normal_valid(j)) continue;
        const Eigen::Vector3d& nrm = target.normal(j);
        Eigen::Matrix<double, 1, 6> J;
        const double r = point_to_plane_residual(T, source[i], map[j], nrm, &J);
        const double w = robust_weight(config.kernel, config.kernel_scale_m, r);
        acc.H.noalias() += w * J.transpose() * J;
        acc.g.noalias() += w * r * J.transpose();
        acc.r2 += r * r;
        ++acc.inliers;
        if (censi) {
          // Censi [33]: Σ_x = (∂²E/∂x²)⁻¹ (∂²E/∂z∂x) Σ_z (∂²E/∂z∂x)ᵀ (∂²E/∂x²)⁻¹,
          // E = ½ Σ w r², z = (p_i source, m_j target), normals held fixed:
          //   ∂²E/∂x∂p = w (Jᵀ ∂r/∂p + r ∂Jᵀ/∂p) = w (Jᵀ n_sᵀ + r [-[n_s]×; 0])
          //   ∂²E/∂x∂m = w (Jᵀ ∂r/∂m)           = -w Jᵀ nᵀ
          const Eigen::Vector3d n_s = R.transpose() * nrm;
          Eigen::Matrix<double, 6, 3> Bp = J.transpose() * n_s.transpose();
          Bp.topRows<3>() -= r * hat(n_s);
          const Eigen::Matrix<double, 6, 3> Bm = -J.transpose() * nrm.transpose();
          const Eigen::Matrix3d Sp = sensor_point_covariance(source[i], noise);
          const Eigen::Matrix3d Sm = sensor_point_covariance(map[j], noise);
          acc.M.noalias() += (w * w) * (Bp * Sp * Bp.transpose() + Bm * Sm * Bm.transpose());
        }
      }
    });
    return sum_chunks(chunks);
  };

  Eigen::Isometry3d T = T_target_source_guess;
  Vector6d prev_dx = Vector6d::Zero();
  double step_scale = 1.0;
  for (int it = 0; it < config.max_iterations; ++it) {
    associate(T);
    const Accumulator a = linearize(T, false);
    result.iterations = it + 1;
    if (a.inliers < 6) break;
    // Gauss-Newton step (IRLS weights fixed), a trace-relative damping keeps a
    // degenerate direction (a corridor's axis) from blowing up.
    Matrix6d H = a.H;
    H.diagonal().array() += 1e-9 * H.trace();
    Vector6d dx = -H.ldlt().solve(a.g);
    // Nearest-neighbour correspondences can flip back and forth between two
    // sets (a limit cycle of a fraction of a millimetre): a step reversing
    // the previous one is halved, and so on, so the iteration settles.
    if (it > 0 && dx.dot(prev_dx) < -0.5 * dx.norm() * prev_dx.norm()) step_scale *= 0.5;
    dx *= step_scale;
    prev_dx = dx;
    T = T * se3_exp(dx);
    result.last_step_m = dx.tail<3>().norm();
    result.last_step_deg = dx.head<3>().norm() / kPi * 180.0;
    T.linear() = Eigen::Quaterniond(T.linear()).normalized().toRotationMatrix();
    if (dx.head<3>().norm() < eps_rot && dx.tail<3>().norm() < config.convergence_translation_m) {
      result.converged = true;
      break;
    }
  }
  if (!result.converged && result.iterations == config.max_iterations &&
      result.last_step_deg * kPi / 180.0 < config.settled_factor * eps_rot &&
      result.last_step_m < config.settled_factor * config.convergence_translation_m)
    result.converged = result.settled = true;

  // Diagnostics and covariance at the estimate.
  associate(T);
  const Accumulator a = linearize(T, true);
  result.T_target_source = T;
  result.inliers = a.inliers;
  result.rms_m = a.inliers > 0 ? std::sqrt(a.r2 / a.inliers) : 0.0;
  result.information = a.H;
  if (a.inliers < config.min_inliers) result.converged = false;
  const Eigen::FullPivLU<Matrix6d> lu(a.H);
  if (lu.isInvertible()) {
    const Matrix6d Hinv = lu.inverse();
    result.covariance = Hinv * a.M * Hinv.transpose();
    result.covariance = 0.5 * (result.covariance + result.covariance.transpose()).eval();
  } else {
    result.converged = false;
    result.covariance = Matrix6d::Identity() * 1e6;  // no information: say so loudly
  }
  return result;
}

}  // namespace gs
