#include "stages/assemble-map/voxels.hpp"

#include <cmath>

#include "pipeline/registration.hpp"

namespace gs::assemble_map {

// The voxel of a voxel_key (pipeline/registration.hpp).
Eigen::Vector3d voxel_corner(uint64_t k, double voxel_m) {
  constexpr int64_t kOffset = int64_t(1) << 20;
  constexpr uint64_t kMask = (uint64_t(1) << 21) - 1;
  return Eigen::Vector3d(double(int64_t((k >> 42) & kMask) - kOffset), double(int64_t((k >> 21) & kMask) - kOffset),
                         double(int64_t(k & kMask) - kOffset)) *
         voxel_m;
}

void merge_sums(std::vector<VoxelSum>& v) {
  std::stable_sort(v.begin(), v.end(), [](const VoxelSum& a, const VoxelSum& b) { return a.key < b.key; });
  size_t out = 0;
  for (size_t i = 0; i < v.size(); ++i) {
    if (out > 0 && v[out - 1].key == v[i].key) {
      VoxelSum& m = v[out - 1];
      for (int j = 0; j < 3; ++j) m.sum[j] += v[i].sum[j];
      m.n += v[i].n;
    } else {
      v[out++] = v[i];
    }
  }
  v.resize(out);
}

std::vector<Eigen::Vector3d> centroids(const std::vector<VoxelSum>& sorted, double voxel_m) {
  std::vector<Eigen::Vector3d> out;
  out.reserve(sorted.size());
  for (const VoxelSum& v : sorted) out.push_back(centroid(v, voxel_m));
  return out;
}

std::vector<Eigen::Vector3d> merged_centroids(const std::vector<const std::vector<VoxelSum>*>& lists, double voxel_m) {
  size_t total = 0;
  for (const auto* l : lists) total += l->size();
  std::vector<Eigen::Vector3d> out;
  out.reserve(total);
  std::vector<size_t> at(lists.size(), 0);
  while (true) {
    uint64_t key = ~uint64_t(0);
    for (size_t i = 0; i < lists.size(); ++i)
      if (at[i] < lists[i]->size()) key = std::min(key, (*lists[i])[at[i]].key);
    if (key == ~uint64_t(0)) break;  // every list read (~0 is no voxel_key)
    VoxelSum v{key, {0, 0, 0}, 0};
    for (size_t i = 0; i < lists.size(); ++i) {
      if (at[i] >= lists[i]->size() || (*lists[i])[at[i]].key != key) continue;
      const VoxelSum& s = (*lists[i])[at[i]++];
      for (int j = 0; j < 3; ++j) v.sum[j] += s.sum[j];
      v.n += s.n;
    }
    out.push_back(centroid(v, voxel_m));
  }
  return out;
}

void VoxelCentroids::add(const Eigen::Vector3d& p) {
  const Eigen::Vector3d q = p * inv_;
  const Eigen::Vector3d f = q.array().floor();
  const Eigen::Vector3i c = f.cast<int>();
  Cell& cell = cells_[voxel_key(c)];
  const Eigen::Vector3d r = p - f / inv_;  // within the voxel
  cell.sum[0] += float(r.x()), cell.sum[1] += float(r.y()), cell.sum[2] += float(r.z());
  ++cell.n;
}

void VoxelCentroids::sums(std::vector<VoxelSum>& out) const {
  out.reserve(out.size() + cells_.size());
  cells_.for_each([&](uint64_t k, const Cell& c) { out.push_back({k, {c.sum[0], c.sum[1], c.sum[2]}, c.n}); });
}

std::vector<Eigen::Vector3d> VoxelCentroids::centroids() const {
  std::vector<VoxelSum> s;
  sums(s);
  merge_sums(s);
  return assemble_map::centroids(s, 1.0 / inv_);
}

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

void MapVoxels::sums(std::vector<VoxelSum>& out, FusionStats& stats) const {
  other_.sums(out);
  if (planes_.empty()) return;
  FlatTable<BestBin> best(ground_.size() / 4);
  ground_.for_each([&](uint64_t k, const GroundCell& c) {
    BestBin& b = best[column_key(k, c.plane)];
    b.bin = std::min(b.bin, c.bin);
  });
  ground_.for_each([&](uint64_t k, const GroundCell& c) {
    const int top = best.find(column_key(k, c.plane))->bin + 1;  // the last bin kept
    VoxelSum v{k, {0, 0, 0}, 0};
    for (int j = 0; j < 2; ++j)
      if (c.bin + j <= top)
        for (int i = 0; i < 3; ++i) v.sum[i] += c.sum[j][i];
    for (int j = 0; j < 2; ++j)
      if (c.bin + j <= top) v.n += c.n[j];
    if (v.n == 0) return;
    out.push_back(v);
    stats.kept_points += v.n;
    ++stats.kept_voxels;
  });
  stats.ground_points += ground_points_;
  stats.ground_voxels += ground_.size();
  stats.columns += best.size();
}

std::vector<Eigen::Vector3d> MapVoxels::centroids(FusionStats* stats) const {
  FusionStats st;
  std::vector<VoxelSum> s;
  sums(s, st);
  if (stats) *stats = st;
  merge_sums(s);
  return assemble_map::centroids(s, voxel_m_);
}

}  // namespace gs::assemble_map
