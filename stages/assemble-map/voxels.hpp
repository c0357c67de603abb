// Voxel fusion of the maps: a flat hash table, voxel centroids and the
// range-aware ground fusion (issue 18).
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <cstdint>
#include <vector>

namespace gs::assemble_map {

// An open-addressing hash table keyed by uint64 (linear probing, power-of-two
// capacity, at most max_load_pct % full, half by default; the key ~0 is
// reserved): no allocation per entry, memory ~ 100 / max_load_pct sizeof(key,
// value) bytes an entry at the fullest, one cache line a lookup.
template <class V>
class FlatTable {
 public:
  static constexpr uint64_t kEmpty = ~uint64_t(0);
  explicit FlatTable(size_t expected = 0, int max_load_pct = 50) : max_load_pct_(max_load_pct) { reserve(expected); }
  void reserve(size_t n) {
    size_t cap = 16;
    while (full(n, cap)) cap <<= 1;
    if (cap > slots_.size()) rehash(cap);
  }
  // The value of `key`, value-initialized when new.
  V& operator[](uint64_t key) {
    if (full(size_ + 1, slots_.size())) rehash(std::max<size_t>(16, 2 * slots_.size()));
    Slot& e = slots_[slot(key)];
    if (e.key == kEmpty) e.key = key, e.val = V(), ++size_;
    return e.val;
  }
  // Inserts key; true when it was new.
  bool insert(uint64_t key) {
    if (full(size_ + 1, slots_.size())) rehash(std::max<size_t>(16, 2 * slots_.size()));
    Slot& e = slots_[slot(key)];
    if (e.key != kEmpty) return false;
    e.key = key, e.val = V(), ++size_;
    return true;
  }
  const V* find(uint64_t key) const {
    if (slots_.empty()) return nullptr;
    const Slot& e = slots_[slot(key)];
    return e.key == kEmpty ? nullptr : &e.val;
  }
  size_t size() const { return size_; }
  size_t capacity() const { return slots_.size(); }
  void clear() {
    for (Slot& e : slots_) e.key = kEmpty;
    size_ = 0;
  }
  // Frees the memory too.
  void release() {
    std::vector<Slot>().swap(slots_);
    size_ = 0;
  }
  template <class F>
  void for_each(F&& f) const {
    for (const Slot& e : slots_)
      if (e.key != kEmpty) f(e.key, e.val);
  }

 private:
  struct Slot {
    uint64_t key = kEmpty;
    V val{};
  };
  bool full(size_t n, size_t cap) const { return 100 * n > size_t(max_load_pct_) * cap; }
  int max_load_pct_;
  size_t slot(uint64_t key) const {
    const size_t mask = slots_.size() - 1;
    uint64_t h = key;  // murmur3's finalizer: every key bit reaches the slot bits
    h ^= h >> 33, h *= 0xff51afd7ed558ccdull, h ^= h >> 33, h *= 0xc4ceb9fe1a85ec53ull, h ^= h >> 33;
    size_t i = size_t(h) & mask;
    while (slots_[i].key != kEmpty && slots_[i].key != key) i = (i + 1) & mask;
    return i;
  }
  void rehash(size_t cap) {
    std::vector<Slot> old(cap);
    old.swap(slots_);
    for (const Slot& e : old)
      if (e.key != kEmpty) slots_[slot(e.key)] = e;
  }
  std::vector<Slot> slots_;
  size_t size_ = 0;
};

// A voxel's points: their sum relative to the voxel's corner (float keeps
// ~1e-8 m) and count; the centroid corner + sum / n. Sums of the same voxel
// from parts of the scans add up (merge_sums).
struct VoxelSum {
  uint64_t key = 0;  // voxel_key (pipeline/registration.hpp)
  float sum[3] = {0, 0, 0};
  uint32_t n = 0;
};
// The voxel's corner [m].
Eigen::Vector3d voxel_corner(uint64_t key, double voxel_m);
inline Eigen::Vector3d centroid(const VoxelSum& v, double voxel_m) {
  return voxel_corner(v.key, voxel_m) + Eigen::Vector3d(v.sum[0], v.sum[1], v.sum[2]) / double(v.n);
}
// Sorted by key, the sums of equal keys added (in the order given): one entry a voxel.
void merge_sums(std::vector<VoxelSum>& sums);
// The centroids of sums sorted by key.
std::vector<Eigen::Vector3d> centroids(const std::vector<VoxelSum>& sorted, double voxel_m);
// The centroids of several sorted lists of sums (one entry a voxel each) merged: sorted by
// key, a voxel in several lists summed in the lists' order.
std::vector<Eigen::Vector3d> merged_centroids(const std::vector<const std::vector<VoxelSum>*>& lists, double voxel_m);

// Voxel-hash of centroids (flat: 32-64 bytes a voxel, no allocation per point).
class VoxelCentroids {
 public:
  explicit VoxelCentroids(double voxel_m, size_t expected_voxels = 0)
      : inv_(1.0 / voxel_m), cells_(expected_voxels, kMaxLoadPct) {}
  void add(const Eigen::Vector3d& p);
  // Sorted by voxel (x, then y, then z index): the same order for the same points.
  std::vector<Eigen::Vector3d> centroids() const;
  // Unsorted, appended to `out`.
  void sums(std::vector<VoxelSum>& out) const;
  size_t size() const { return cells_.size(); }

 private:
  struct Cell {
    float sum[3] = {0, 0, 0};  // relative to the voxel's corner: float keeps ~1e-8 m
    uint32_t n = 0;
  };
  // The map's table is most of the stage's memory: 3/4 full at most (linear
  // probing's expected probes a lookup ~2.5 hit, ~8.5 miss, against 1.5 and 2.5 half full).
  static constexpr int kMaxLoadPct = 75;
  double inv_;
  FlatTable<Cell> cells_;
};

// Range-aware fusion of the ground (issue 18). A return off a floor is
// displaced along the floor's normal n by the sensor's errors: a range error
// e_r by e_r·cos α, a beam elevation error δ by r·δ·sin α (r the range, α the
// incidence: cos α = |n·u|, u the ray's direction). Far returns, seen at
// grazing incidence, are displaced most (Laconte et al.'s bias grows with α,
// the elevation term with r); where a column of the map was also seen from
// nearer they only fatten the floor and bend it into a bowl. The model that
// ranks the observations, σ along the normal:
//   σ_n² = (σ_r cos α)² + (r σ_θ sin α)²
struct SigmaModel {
  double range_m = 0.02;        // σ_r
  double elevation_rad = 0.0;   // σ_θ
  double normal_m(double range_m, double cos_incidence) const;
};
struct FloorPlane {
  int floor = 0;
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // n, up
  double offset_m = 0.0;                              // d: the plane n·p = d (world)
};
struct FusionStats {
  size_t ground_points = 0, kept_points = 0;  // returns into ground voxels, and those kept
  size_t ground_voxels = 0, kept_voxels = 0;  // ground voxels, and those with a kept return
  size_t columns = 0;                         // ground columns (x, y of the voxel, floor)
  FusionStats& operator+=(const FusionStats& o) {
    ground_points += o.ground_points, kept_points += o.kept_points, ground_voxels += o.ground_voxels;
    kept_voxels += o.kept_voxels, columns += o.columns;
    return *this;
  }
};
// The map's voxels with the ground fused range-aware. A ground voxel: its
// centre within band_m of a floor's plane; its column: the voxel's x, y and
// that floor. A column keeps the returns whose σ bin ⌊ln σ_n / ln b⌋
// (b = √sigma_ratio) is at most one above the column's best bin, so σ_n
// within b..b² of the least in the column; the column's other returns are
// dropped. Streaming (one pass over the scans): a ground voxel holds its own
// best bin and the sums of that bin and the next; the column's best is taken
// when every scan is in. Every other voxel keeps every return, as
// VoxelCentroids; with no planes (ground_fusion: all) it is VoxelCentroids.
class MapVoxels {
 public:
  // column_m: the column's side (0: voxel_m).
  MapVoxels(double voxel_m, std::vector<FloorPlane> planes, double band_m, SigmaModel sigma, double sigma_ratio,
            double column_m = 0.0);
  explicit MapVoxels(double voxel_m) : MapVoxels(voxel_m, {}, 0.0, {}, 2.0) {}
  // A return's class: ground (near which plane) and σ bin, from its sensor origin (thread-safe).
  struct Tag {
    int16_t bin = 0;
    uint8_t plane = 0;
    bool ground = false;
  };
  Tag tag(const Eigen::Vector3d& p_world, const Eigen::Vector3d& origin_world) const;
  void add(const Eigen::Vector3d& p_world, const Tag& tag);
  void add(const Eigen::Vector3d& p_world, const Eigen::Vector3d& origin_world) { add(p_world, tag(p_world, origin_world)); }
  size_t size() const { return other_.size() + ground_.size(); }  // voxels (an upper bound on sums())
  // Sorted by voxel as VoxelCentroids::centroids; `stats` filled when given.
  std::vector<Eigen::Vector3d> centroids(FusionStats* stats = nullptr) const;
  // Unsorted, appended to `out` (a ground voxel: its kept returns); `stats` added to.
  void sums(std::vector<VoxelSum>& out, FusionStats& stats) const;

 private:
  struct GroundCell {
    float sum[2][3] = {{0, 0, 0}, {0, 0, 0}};  // [0]: the voxel's best bin, [1]: the next; relative to the corner
    uint32_t n[2] = {0, 0};
    int16_t bin = INT16_MAX;  // the voxel's best σ bin
    uint8_t plane = 0;        // index into planes_
  };
  uint64_t column_key(uint64_t voxel, uint8_t plane) const;
  double voxel_m_, inv_, column_m_, band_m_;
  std::vector<FloorPlane> planes_;
  SigmaModel sigma_;
  double inv_log_bin_;
  VoxelCentroids other_;
  FlatTable<GroundCell> ground_;
  size_t ground_points_ = 0;
};

}  // namespace gs::assemble_map
