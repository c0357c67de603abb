#include "pipeline/gicp.hpp"

#include <omp.h>

#include <Eigen/Dense>
#include <algorithm>
#include <array>
#include <cmath>
#include <utility>

namespace gs {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Fixed number of work chunks: the sums do not depend on the thread count.
constexpr int kChunks = 64;

struct Accumulator {
  Matrix6d H = Matrix6d::Zero();
  Vector6d g = Vector6d::Zero();
  double d2 = 0.0;  // Σ |m − T p|² [m²]
  int inliers = 0;
};

}  // namespace

std::vector<Eigen::Matrix3d> plane_covariances(const VoxelHashMap& map, int k, double radius_m,
                                               double epsilon) {
  const std::vector<Eigen::Vector3d>& pts = map.points();
  std::vector<Eigen::Matrix3d> out(pts.size(), Eigen::Matrix3d::Identity());
  const double r2 = radius_m * radius_m;
#pragma omp parallel for schedule(dynamic, 256)
  for (size_t i = 0; i < pts.size(); ++i) {
    const Eigen::Vector3d& c = pts[i];
    thread_local std::vector<std::pair<double, int>> near;
    near.clear();
    map.for_each_near(c, radius_m, [&](int j) {
      const double d2 = (pts[j] - c).squaredNorm();
      if (d2 <= r2) near.emplace_back(d2, j);
    });
    if (int(near.size()) > k) {
      std::nth_element(near.begin(), near.begin() + k, near.end());
      near.resize(k);
    }
    if (near.size() < 3) continue;
    // Scatter about the mean, offsets taken from the query point (small
    // numbers, well conditioned).
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    Eigen::Matrix3d sum2 = Eigen::Matrix3d::Zero();
    for (const auto& [d2, j] : near) {
      const Eigen::Vector3d d = pts[j] - c;
      sum += d;
      sum2.noalias() += d * d.transpose();
    }
    const double n = double(near.size());
    const Eigen::Vector3d mean = sum / n;
    const Eigen::Matrix3d cov = sum2 / n - mean * mean.transpose();
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es;
    es.computeDirect(cov);
    const Eigen::Matrix3d U = es.eigenvectors();  // columns by ascending eigenvalue
    // Segal et al. §III-B: the surface's normal gets ε, the two in-plane
    // directions 1.
    out[i] = U * Eigen::Vector3d(epsilon, 1.0, 1.0).asDiagonal() * U.transpose();
  }
  return out;
}

Eigen::Vector3d gicp_residual(const Eigen::Isometry3d& T, const Eigen::Vector3d& p,
                              const Eigen::Vector3d& m, Eigen::Matrix<double, 3, 6>* J) {
  if (J) {
    // T Exp(ξ) p ≈ T p + R (ω × p + v) = T p − R [p]× ω + R v, so
    // ∂r/∂ω = R [p]×, ∂r/∂v = −R.
    const Eigen::Matrix3d R = T.linear();
    J->leftCols<3>() = R * hat(p);
    J->rightCols<3>() = -R;
  }
  return m - T * p;
}

GicpResult register_gicp(const std::vector<Eigen::Vector3d>& source,
                         const std::vector<Eigen::Matrix3d>& source_cov, const VoxelHashMap& target,
                         const std::vector<Eigen::Matrix3d>& target_cov,
                         const Eigen::Isometry3d& T_guess, const GicpConfig& config) {
  GicpResult result;
  result.T_target_source = T_guess;
  const size_t n = source.size();
  if (n == 0 || target.size() == 0) return result;
  const std::vector<Eigen::Vector3d>& map = target.points();
  const double eps_rot = config.convergence_rotation_deg * kPi / 180.0;
  const size_t chunk_len = (n + kChunks - 1) / kChunks;
  std::array<Accumulator, kChunks> chunks;
  const bool parallel = n > 1024;

  // Nearest target point of every source point at T, and the Gauss-Newton
  // normal equations of Σ rᵀ (C_m + R C_p Rᵀ)⁻¹ r (Segal et al. eq. (2)),
  // the weights held at T.
  auto linearize = [&](const Eigen::Isometry3d& T) {
    const Eigen::Matrix3d R = T.linear();
#pragma omp parallel for schedule(dynamic, 4) if (parallel)
    for (int c = 0; c < kChunks; ++c) {
      Accumulator& acc = chunks[c];
      acc = Accumulator();
      const size_t end = std::min(n, (c + 1) * chunk_len);
      for (size_t i = c * chunk_len; i < end; ++i) {
        const int j = target.nearest(T * source[i], config.max_correspondence_distance_m);
        if (j < 0) continue;
        Eigen::Matrix<double, 3, 6> J;
        const Eigen::Vector3d r = gicp_residual(T, source[i], map[j], &J);
        const Eigen::Matrix3d W = (target_cov[j] + R * source_cov[i] * R.transpose()).inverse();
        const Eigen::Matrix<double, 6, 3> JtW = J.transpose() * W;
        acc.H.noalias() += JtW * J;
        acc.g.noalias() += JtW * r;
        acc.d2 += r.squaredNorm();
        ++acc.inliers;
      }
    }
    Accumulator total;
    for (const Accumulator& a : chunks) {
      total.H += a.H;
      total.g += a.g;
      total.d2 += a.d2;
      total.inliers += a.inliers;
    }
    return total;
  };

  Eigen::Isometry3d T = T_guess;
  for (int it = 0; it < config.max_iterations; ++it) {
    const Accumulator a = linearize(T);
    result.iterations = it + 1;
    if (a.inliers < 6) break;
    Matrix6d H = a.H;
    H.diagonal().array() += 1e-9 * H.trace();  // keeps a degenerate direction finite
    const Vector6d dx = -H.ldlt().solve(a.g);
    T = T * se3_exp(dx);
    T.linear() = Eigen::Quaterniond(T.linear()).normalized().toRotationMatrix();
    if (dx.head<3>().norm() < eps_rot && dx.tail<3>().norm() < config.convergence_translation_m) {
      result.converged = true;
      break;
    }
  }

  const Accumulator a = linearize(T);
  result.T_target_source = T;
  result.inliers = a.inliers;
  result.rms_m = a.inliers > 0 ? std::sqrt(a.d2 / a.inliers) : 0.0;
  result.information = a.H;
  if (a.inliers < config.min_inliers) result.converged = false;
  return result;
}

}  // namespace gs
