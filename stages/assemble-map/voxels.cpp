#include "stages/assemble-map/voxels.hpp"

#include <cmath>

#include "pipeline/registration.hpp"

namespace gs::assemble_map {

namespace {
// The voxel of a voxel_key (pipeline/registration.hpp).
Eigen::Vector3d voxel_corner(uint64_t k, double voxel_m) {
  constexpr int64_t kOffset = int64_t(1) << 20;
  constexpr uint64_t kMask = (uint64_t(1) << 21) - 1;
  return Eigen::Vector3d(double(int64_t((k >> 42) & kMask) - kOffset), double(int64_t((k >> 21) & kMask) - kOffset),
                         double(int64_t(k & kMask) - kOffset)) *
         voxel_m;
}
}  // namespace

void VoxelCentroids::add(const Eigen::Vector3d& p) {
  const Eigen::Vector3d q = p * inv_;
  const Eigen::Vector3d f = q.array().floor();
  const Eigen::Vector3i c = f.cast<int>();
  Cell& cell = cells_[voxel_key(c)];
  const Eigen::Vector3d r = p - f / inv_;  // within the voxel
  cell.sum[0] += float(r.x()), cell.sum[1] += float(r.y()), cell.sum[2] += float(r.z());
  ++cell.n;
}

std::vector<std::pair<uint64_t, Eigen::Vector3d>> VoxelCentroids::keyed_centroids() const {
  std::vector<std::pair<uint64_t, Eigen::Vector3d>> kc;
  kc.reserve(cells_.size());
  const double voxel_m = 1.0 / inv_;
  cells_.for_each([&](uint64_t k, const Cell& c) {
    kc.emplace_back(k, voxel_corner(k, voxel_m) + Eigen::Vector3d(c.sum[0], c.sum[1], c.sum[2]) / double(c.n));
  });
  return kc;
}

namespace {
std::vector<Eigen::Vector3d> sorted_by_key(std::vector<std::pair<uint64_t, Eigen::Vector3d>> kc) {
  std::sort(kc.begin(), kc.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
  std::vector<Eigen::Vector3d> out;
  out.reserve(kc.size());
  for (const auto& e : kc) out.push_back(e.second);
  return out;
}
}  // namespace

std::vector<Eigen::Vector3d> VoxelCentroids::centroids() const { return sorted_by_key(keyed_centroids()); }

double SigmaModel::normal_m(double range_m_, double cos_incidence) const {
  const double c2 = std::min(1.0, cos_incidence * cos_incidence);
  const double along_range = range_m * range_m * c2;                                   // (σ_r cos α)²
  const double across = range_m_ * range_m_ * elevation_rad * elevation_rad * (1.0 - c2);  // (r σ_θ sin α)²
  return std::sqrt(along_range + across);
}

MapVoxels::MapVoxels(double voxel_m, std::vector<FloorPlane> planes, double band_m, SigmaModel sigma,
                     double sigma_ratio, double column_m)
    : voxel_m_(voxel_m),
      inv_(1.0 / voxel_m),
      column_m_(column_m > 0 ? column_m : voxel_m),
      band_m_(band_m),
      planes_(std::move(planes)),
      sigma_(sigma),
      inv_log_bin_(1.0 / std::log(std::sqrt(sigma_ratio))),
      other_(voxel_m) {
  if (planes_.size() > 255) planes_.resize(255);
}

MapVoxels::Tag MapVoxels::tag(const Eigen::Vector3d& p, const Eigen::Vector3d& origin) const {
  Tag t;
  if (planes_.empty()) return t;
  const Eigen::Vector3d centre = ((p * inv_).array().floor() + 0.5).matrix() * voxel_m_;
  size_t k = 0;
  while (k < planes_.size() && std::abs(planes_[k].normal.dot(centre) - planes_[k].offset_m) > band_m_) ++k;
  if (k == planes_.size()) return t;
  // A ground return: its σ bin (σ_n ≥ ~1e-9 m, so the bin fits int16 for ratios ≥ 1.01).
  const Eigen::Vector3d ray = p - origin;
  const double range_m = ray.norm();
  const double cos_a = range_m > 0 ? std::abs(planes_[k].normal.dot(ray)) / range_m : 1.0;
  const double sigma_m = std::max(1e-9, sigma_.normal_m(range_m, cos_a));
  t.bin = int16_t(std::clamp(std::floor(std::log(sigma_m) * inv_log_bin_), -32000.0, 32000.0));
  t.plane = uint8_t(k);
  t.ground = true;
  return t;
}

void MapVoxels::add(const Eigen::Vector3d& p, const Tag& t) {
  if (!t.ground) return other_.add(p);
  const Eigen::Vector3d f = (p * inv_).array().floor();
  const int bin = t.bin;
  ++ground_points_;
  GroundCell& c = ground_[voxel_key(f.cast<int>())];
  c.plane = t.plane;
  if (bin < c.bin) {  // a better bin: the old best becomes the next, or both are dropped
    const bool shift = c.bin != INT16_MAX && bin == c.bin - 1;
    for (int j = 0; j < 3; ++j) c.sum[1][j] = shift ? c.sum[0][j] : 0.0f, c.sum[0][j] = 0.0f;
    c.n[1] = shift ? c.n[0] : 0, c.n[0] = 0;
    c.bin = int16_t(bin);
  }
  const int j = bin - c.bin;
  if (j > 1) return;
  const Eigen::Vector3d r = p - f * voxel_m_;  // within the voxel
  c.sum[j][0] += float(r.x()), c.sum[j][1] += float(r.y()), c.sum[j][2] += float(r.z());
  ++c.n[j];
}

namespace {
struct BestBin {
  int16_t bin = INT16_MAX;
};
}  // namespace

// A ground voxel's column: the column_m cell of its centre's x, y and the floor (in place of z).
uint64_t MapVoxels::column_key(uint64_t voxel, uint8_t plane) const {
  const Eigen::Vector3d c = voxel_corner(voxel, voxel_m_).array() + 0.5 * voxel_m_;
  const Eigen::Vector2i xy = (c.head<2>() / column_m_).array().floor().cast<int>();
  return voxel_key(Eigen::Vector3i(xy.x(), xy.y(), int(plane)));
}

std::vector<Eigen::Vector3d> MapVoxels::centroids(FusionStats* stats) const {
  FusionStats st;
  if (planes_.empty()) {
    if (stats) *stats = st;
    return other_.centroids();
  }
  FlatTable<BestBin> best(ground_.size() / 4);
  ground_.for_each([&](uint64_t k, const GroundCell& c) {
    BestBin& b = best[column_key(k, c.plane)];
    b.bin = std::min(b.bin, c.bin);
  });
  std::vector<std::pair<uint64_t, Eigen::Vector3d>> kc = other_.keyed_centroids();
  ground_.for_each([&](uint64_t k, const GroundCell& c) {
    const int top = best.find(column_key(k, c.plane))->bin + 1;  // the last bin kept
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    uint32_t n = 0;
    for (int j = 0; j < 2; ++j)
      if (c.bin + j <= top) sum += Eigen::Vector3d(c.sum[j][0], c.sum[j][1], c.sum[j][2]), n += c.n[j];
    if (n == 0) return;
    kc.emplace_back(k, voxel_corner(k, voxel_m_) + sum / double(n));
    st.kept_points += n;
    ++st.kept_voxels;
  });
  st.ground_points = ground_points_;
  st.ground_voxels = ground_.size();
  st.columns = best.size();
  if (stats) *stats = st;
  return sorted_by_key(std::move(kc));
}

}  // namespace gs::assemble_map
