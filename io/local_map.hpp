// The local maps of groundslam-keyframe-export (WORK/keyframe-export/
// kf_NNNNNN.pcd, io::local_map_path): the sliding map at a key-frame, points
// in the key-frame's LiDAR frame, each with its 3×3 covariance [m²]. PCD,
// so any PCD tool (and io::read_pcd, which loop-close uses for the points)
// reads them. Two layouts, told apart by their field names:
//
//   float32  x y z cxx cxy cxz cyy cyz czz, all F4: 36 bytes a point.
//   compact  x y z (F4), sx sy sz (U2), qxy qxz qyz (I1): 21 bytes a point.
//            The standard deviations σ_i = sqrt(Σ_ii) on a log scale,
//              σ_i = kSigmaMin_m · exp(s_i · kLogSigmaStep),  s_i ∈ [0, 65535]
//            (1e-5 m … 10 m, a step of 2.1e-4: σ within 1.1e-4 and Σ_ii
//            within 2.2e-4 of their value, relative), and the correlations
//              ρ_ij = Σ_ij / (σ_i σ_j) = q_ij / 127   (within 0.004),
//            shrunk towards 0 where the rounding would leave Σ not
//            positive definite (a convex step towards diag(σ²), which is).
//            Σ_ij = ρ_ij σ_i σ_j. The points are the same floats as in
//            float32: only the covariances are rounded, well below what the
//            noise model behind them knows (its σ are given to 1–2 digits).
//            Read too: the earlier compact layout, rxy rxz ryz (I2, ρ =
//            r / 32767, 24 bytes a point).
//
// Either layout in binary or binary_compressed PCD encoding.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <vector>

#include "io/pcd.hpp"

namespace gs::io {

enum class LocalMapLayout { float32, compact };

struct LocalMap {
  std::vector<Eigen::Vector3d> points;       // key-frame LiDAR frame [m] (float32 values)
  std::vector<Eigen::Matrix3d> covariances;  // [m²]
};

// Writes atomically (temporary name, flush, rename). Throws
// std::invalid_argument when points and covariances differ in count.
void write_local_map(const std::filesystem::path& path, const std::vector<Eigen::Vector3d>& points,
                     const std::vector<Eigen::Matrix3d>& covariances, LocalMapLayout layout,
                     PcdEncoding encoding = PcdEncoding::binary);

// Reads either layout. InputError naming the file when it is not a local
// map (no covariance fields of either layout) or a point's covariance is not
// finite with a positive trace.
LocalMap read_local_map(const std::filesystem::path& path);

// The compact layout's codes, exposed for tests. A σ outside the scale is
// clamped to it; a correlation outside [-1, 1] (not from a covariance) to it.
constexpr double kSigmaMin_m = 1e-5;
constexpr double kSigmaMax_m = 10.0;
uint16_t sigma_code(double sigma_m);
double sigma_from_code(double code);
int8_t correlation_code(double rho);
double correlation_from_code(double code);

}  // namespace gs::io
