#include "io/local_map.hpp"

#include <cmath>
#include <cstring>
#include <stdexcept>
#include <string>

#include "io/lzf.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"

namespace gs::io {
namespace fs = std::filesystem;

namespace {
const double kLogSigmaStep = std::log(kSigmaMax_m / kSigmaMin_m) / 65535.0;
const char* const kFloatNames[6] = {"cxx", "cxy", "cxz", "cyy", "cyz", "czz"};
const int kRow[6] = {0, 0, 0, 1, 1, 2}, kCol[6] = {0, 1, 2, 1, 2, 2};
const char* const kSigmaNames[3] = {"sx", "sy", "sz"};
const char* const kRhoNames[3] = {"qxy", "qxz", "qyz"};      // 8-bit, ρ = q / 127
const char* const kRho16Names[3] = {"rxy", "rxz", "ryz"};    // the earlier 16-bit, ρ = r / 32767
const int kRhoRow[3] = {0, 0, 1}, kRhoCol[3] = {1, 2, 2};

void write_float32(const fs::path& path, const std::vector<Eigen::Vector3d>& points,
                   const std::vector<Eigen::Matrix3d>& covs, PcdEncoding encoding) {
  PointCloud cloud;
  cloud.xyz.reserve(points.size());
  for (const Eigen::Vector3d& p : points) cloud.xyz.push_back(p.cast<float>());
  for (int k = 0; k < 6; ++k) {
    std::vector<float> values;
    values.reserve(covs.size());
    for (const Eigen::Matrix3d& c : covs) values.push_back(float(c(kRow[k], kCol[k])));
    cloud.extra.emplace_back(kFloatNames[k], std::move(values));
  }
  write_pcd(path, cloud, encoding);
}

// The compact layout's nine columns, field-major (PCD binary_compressed's
// order; binary interleaves them).
struct CompactColumns {
  std::vector<float> xyz[3];
  std::vector<uint16_t> sigma[3];
  std::vector<int8_t> rho[3];
};

// Σ from σ and ρ: its leading minors (Sylvester: all > 0 is positive
// definite) and its determinant.
struct Minors {
  double m1, m2, det;
};
Minors minors(const double sigma[3], const double rho[3]) {
  const double sxx = sigma[0] * sigma[0], syy = sigma[1] * sigma[1], szz = sigma[2] * sigma[2];
  const double sxy = rho[0] * sigma[0] * sigma[1], sxz = rho[1] * sigma[0] * sigma[2], syz = rho[2] * sigma[1] * sigma[2];
  const double m2 = sxx * syy - sxy * sxy;
  const double det = sxx * (syy * szz - syz * syz) - sxy * (sxy * szz - syz * sxz) + sxz * (sxy * syz - syy * sxz);
  return {sxx, m2, det};
}

CompactColumns compact_columns(const std::vector<Eigen::Vector3d>& points, const std::vector<Eigen::Matrix3d>& covs) {
  const size_t n = points.size();
  CompactColumns c;
  for (int a = 0; a < 3; ++a) c.xyz[a].resize(n), c.sigma[a].resize(n), c.rho[a].resize(n);
  for (size_t i = 0; i < n; ++i) {
    const Eigen::Matrix3d& S = covs[i];
    double sigma[3];
    for (int a = 0; a < 3; ++a) {
      c.xyz[a][i] = float(points[i][a]);
      sigma[a] = std::sqrt(std::max(S(a, a), 0.0));
      c.sigma[a][i] = sigma_code(sigma[a]);
    }
    double rho[3], decoded[3], sigma_decoded[3];
    for (int a = 0; a < 3; ++a) sigma_decoded[a] = sigma_from_code(c.sigma[a][i]);
    for (int q = 0; q < 3; ++q) {
      const double d = sigma[kRhoRow[q]] * sigma[kRhoCol[q]];
      rho[q] = d > 0 ? S(kRhoRow[q], kRhoCol[q]) / d : 0.0;
    }
    // Rounded; where that would leave Σ indefinite or squash its thin
    // direction (a determinant below half the unrounded one: the rounding
    // moves the smallest eigenvalue most, the one a plane fit weighs by), the
    // correlations are shrunk by 1 % steps: Σ(t) = diag(σ²) + t (Σ − diag(σ²))
    // is positive definite for t in [0, 1] when Σ is, and its determinant
    // grows towards diag(σ²)'s. Sliding maps' covariances need none (garage:
    // the smallest eigenvalue within 1.3 % at the 99th percentile).
    const double det = minors(sigma_decoded, rho).det;
    for (double t = 1.0;; t = std::max(0.0, t - 0.01)) {
      for (int q = 0; q < 3; ++q) decoded[q] = correlation_from_code(correlation_code(t * rho[q]));
      const Minors m = minors(sigma_decoded, decoded);
      if (t == 0.0 || (m.m1 > 0 && m.m2 > 0 && m.det > 0 && m.det >= 0.5 * det)) break;
    }
    for (int q = 0; q < 3; ++q) c.rho[q][i] = correlation_code(decoded[q]);
  }
  return c;
}

void write_compact(const fs::path& path, const std::vector<Eigen::Vector3d>& points,
                   const std::vector<Eigen::Matrix3d>& covs, PcdEncoding encoding) {
  if (encoding == PcdEncoding::ascii) throw std::invalid_argument(path.string() + ": local maps are binary PCD");
  const size_t n = points.size();
  const CompactColumns c = compact_columns(points, covs);
  std::string out =
      "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z sx sy sz qxy qxz qyz\n"
      "SIZE 4 4 4 2 2 2 1 1 1\nTYPE F F F U U U I I I\nCOUNT 1 1 1 1 1 1 1 1 1\nWIDTH " +
      std::to_string(n) + "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " + std::to_string(n) + "\nDATA " +
      (encoding == PcdEncoding::binary ? "binary\n" : "binary_compressed\n");
  struct Column {
    const void* data;
    size_t size;
  };
  const Column cols[9] = {{c.xyz[0].data(), 4},   {c.xyz[1].data(), 4},   {c.xyz[2].data(), 4},
                          {c.sigma[0].data(), 2}, {c.sigma[1].data(), 2}, {c.sigma[2].data(), 2},
                          {c.rho[0].data(), 1},   {c.rho[1].data(), 1},   {c.rho[2].data(), 1}};
  constexpr size_t kRecord = 21;
  if (encoding == PcdEncoding::binary) {
    const size_t start = out.size();
    out.resize(start + n * kRecord);
    size_t offset = 0;
    for (const Column& col : cols) {
      char* dst = out.data() + start + offset;
      const char* src = static_cast<const char*>(col.data);
      for (size_t k = 0; k < n; ++k) std::memcpy(dst + k * kRecord, src + k * col.size, col.size);
      offset += col.size;
    }
  } else {
    // Field-major block, LZF-compressed, after two uint32 sizes (PCL's layout).
    std::vector<uint8_t> block(n * kRecord);
    size_t start = 0;
    for (const Column& col : cols) {
      if (n) std::memcpy(block.data() + start, col.data, n * col.size);
      start += n * col.size;
    }
    if (block.size() > 0xffffffffu) throw std::invalid_argument(path.string() + ": local map too large for PCD");
    const std::vector<uint8_t> packed = detail::lzf_compress(block.data(), block.size());
    const uint32_t sizes[2] = {uint32_t(packed.size()), uint32_t(block.size())};
    out.append(reinterpret_cast<const char*>(sizes), sizeof sizes);
    out.append(reinterpret_cast<const char*>(packed.data()), packed.size());
  }
  write_file_atomic(path, out);
}

// The columns named, or empty when one of them is missing.
template <size_t N>
std::vector<const std::vector<float>*> columns(const PointCloud& cloud, const char* const (&names)[N]) {
  std::vector<const std::vector<float>*> col(N, nullptr);
  for (const auto& [name, values] : cloud.extra)
    for (size_t k = 0; k < N; ++k)
      if (name == names[k]) col[k] = &values;
  for (const auto* c : col)
    if (!c) return {};
  return col;
}
}  // namespace

uint16_t sigma_code(double sigma_m) {
  if (!(sigma_m > kSigmaMin_m)) return 0;  // NaN too: the smallest σ
  if (sigma_m >= kSigmaMax_m) return 65535;
  return uint16_t(std::lround(std::log(sigma_m / kSigmaMin_m) / kLogSigmaStep));
}

double sigma_from_code(double code) { return kSigmaMin_m * std::exp(code * kLogSigmaStep); }

int8_t correlation_code(double rho) {
  if (!(rho > -1.0)) return -127;  // NaN too: a correlation cannot be one
  if (rho >= 1.0) return 127;
  return int8_t(std::lround(rho * 127.0));
}

double correlation_from_code(double code) { return code / 127.0; }

void write_local_map(const fs::path& path, const std::vector<Eigen::Vector3d>& points,
                     const std::vector<Eigen::Matrix3d>& covariances, LocalMapLayout layout, PcdEncoding encoding) {
  if (points.size() != covariances.size())
    throw std::invalid_argument(path.string() + ": " + std::to_string(points.size()) + " points but " +
                                std::to_string(covariances.size()) + " covariances");
  if (layout == LocalMapLayout::float32) return write_float32(path, points, covariances, encoding);
  write_compact(path, points, covariances, encoding);
}

LocalMap read_local_map(const fs::path& path) {
  const PointCloud cloud = read_pcd(path);
  const auto full = columns(cloud, kFloatNames);
  const auto sigma = full.empty() ? columns(cloud, kSigmaNames) : decltype(full){};
  auto rho = full.empty() ? columns(cloud, kRhoNames) : decltype(full){};
  double rho_max = 127;  // the code of ρ = 1
  if (full.empty() && rho.empty()) rho = columns(cloud, kRho16Names), rho_max = 32767;
  if (full.empty() && (sigma.empty() || rho.empty()))
    throw InputError(path, "not a local map: needs the covariance fields cxx cxy cxz cyy cyz czz "
                           "(float32 layout) or sx sy sz qxy qxz qyz (compact layout; rxy rxz ryz: its 16-bit form)");
  LocalMap map;
  const size_t n = cloud.size();
  map.points.reserve(n);
  map.covariances.reserve(n);
  for (size_t i = 0; i < n; ++i) {
    Eigen::Matrix3d c;
    if (!full.empty()) {
      for (int k = 0; k < 6; ++k) c(kRow[k], kCol[k]) = c(kCol[k], kRow[k]) = (*full[size_t(k)])[i];
    } else {
      double s[3];
      for (int a = 0; a < 3; ++a) {
        const double code = (*sigma[size_t(a)])[i];
        if (!(code >= 0 && code <= 65535)) throw InputError(path, "point " + std::to_string(i) + ": sigma code out of range");
        s[a] = sigma_from_code(code);
        c(a, a) = s[a] * s[a];
      }
      for (int q = 0; q < 3; ++q) {
        const double code = (*rho[size_t(q)])[i];
        if (!(code >= -rho_max && code <= rho_max))
          throw InputError(path, "point " + std::to_string(i) + ": correlation code out of range");
        c(kRhoRow[q], kRhoCol[q]) = c(kRhoCol[q], kRhoRow[q]) = code / rho_max * s[kRhoRow[q]] * s[kRhoCol[q]];
      }
    }
    if (!c.allFinite() || c.trace() <= 0)
      throw InputError(path, "point " + std::to_string(i) + " has an invalid covariance");
    map.points.push_back(cloud.xyz[i].cast<double>());
    map.covariances.push_back(c);
  }
  return map;
}

}  // namespace gs::io
