// groundslam-assemble-map: the maps (paper §IV-E, Fig. 10). Per floor
// (--floor K): the compensated scans of the floor's key-frames transformed by
// the final poses (loop-close, else optimize, else odometry trajectory.tum),
// voxel-centroid filtered → floor_K.pcd; an OctoMap floor_K.bt with free
// space by ray casting from scans downsampled to ~octree_points_per_scan
// points (max ray length, discretized insertion). Without --floor: every
// scan, ramps included → map.pcd + map.bt, and the floor_K.qa.json merged
// into qa.json (floors, parallelism).
//
// A scan belongs to the floor of the last key-frame at or before it
// (associate/floors.json lists each floor's key-frames); scans of key-frames
// without a floor (ramps) go to the site map only.
//
// Memory is bounded by streaming: a chunk of 4 × threads scans at a time
// (read, transformed and ray cast in parallel through io::ScanReader, then
// accumulated in scan order), a flat voxel hash of centroids (~48 bytes a
// voxel: the map's size, not the session's), the octree and one batch of
// ray-cast cell counts.
//
// Ground fusion (issue 18, ground_fusion: nearest; off by default): the map voxels near a
// floor's plane keep, per x-y column, only the returns with the least σ
// along the floor's normal (SigmaModel: range and incidence), so far,
// grazing returns do not fatten the floor where nearer ones exist; `all`
// fuses every return (as before). The OctoMap always takes every return.
//
// QA (quality): points, voxels; ground thickness = RMS distance of the
// floor's ground points (within ground_band_m of the floor's plane from the
// optimized landmarks, 0.1 m voxel centroids) to their least-squares plane;
// the bowl metric (bowl_metric: the median residual of those ground points
// beyond bowl_far_m of the floor's key-frames minus that within
// bowl_near_m); the fusion's counts;
// the floor's normal (the site run gives the angle between floors); rasters
// for the report: {name, width, height, x0, y0, cell_m, values (row-major,
// row 0 at y0 / z0, null = empty)} — "top" (max height per x-y cell) and
// "side" (point count per x-z cell).
#pragma once

#include <Eigen/Core>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <algorithm>
#include <cstdint>
#include <limits>
#include <vector>

#include "pipeline/runtime.hpp"

namespace gs::assemble_map {

struct AssembleMapConfig {
  double voxel_m = 0.05;               // map voxel (centroid per voxel) [m]
  double octree_resolution_m = 0.1;    // OctoMap resolution [m]
  double max_ray_m = 30.0;             // rays longer than this are cut (free space up to it) [m]
  int octree_points_per_scan = 10000;  // each scan downsampled to about this many points for ray casting
  int octree_scan_stride = 5;          // every N-th scan is ray cast into the octree
  int octree_batch_scans = 10;         // ray-cast scans counted together, then one tree update per cell
  double max_range_m = 80.0;           // points farther from the sensor are dropped [m]
  double min_range_m = 1.0;            // points closer (the vehicle) are dropped [m]
  double ground_band_m = 0.2;          // ground points: within this of the floor's plane [m]
  double thickness_voxel_m = 0.1;      // ground points voxel-centroid filtered at this before the RMS [m]
  double raster_cell_m = 0.25;         // raster cell [m]
  int raster_max_cells = 400;          // the raster's larger side at most this many cells (cell grows)
  // Range-aware fusion of the ground (issue 18, GroundFusion below).
  // Default all: on the matrix's demo32 and demo64 `nearest` changed no
  // floor's thickness or bowl by more than 0.8 cm, for worse as often as for
  // better, and costs 19 % site RSS; the bowl is the sensor's (calibrate).
  std::string ground_fusion = "all";  // nearest: a ground column keeps its least-σ observations; all: every return
  double fusion_column_m = 0.05;       // ground columns whose returns compete: the map voxel's side (issue 18: "a map voxel's ground points") [m]
  double fusion_sigma_ratio = 2.0;     // kept: σ within √ratio..ratio of the column's best (σ binned by √ratio)
  double range_sigma_m = 0.0;          // σ model: range error, 1σ (0: session.yaml's lidar.range_noise_m, else 0.02, the HDL-32E / VLP-16 datasheets' ±2 cm) [m]
  double elevation_sigma_deg = 0.1;    // σ model: beam elevation error, 1σ (the order intrinsic calibrations find; KITTI's hand fix is 0.22°) [deg]
  double bowl_near_m = 5.0;            // bowl metric: ground within this of the floor's key-frames (issue 18's definition) [m]
  double bowl_far_m = 20.0;            // bowl metric: against ground farther than this from them (issue 18's definition) [m]
  template <class V>
  void visit(V& v) {
    v("voxel_m", voxel_m, "map voxel (one centroid per voxel) [m]");
    v("octree_resolution_m", octree_resolution_m, "OctoMap resolution [m]");
    v("max_ray_m", max_ray_m, "rays are cut at this length, free space up to it [m]");
    v("octree_points_per_scan", octree_points_per_scan, "scans downsampled to about this many points for ray casting");
    v("octree_scan_stride", octree_scan_stride, "every N-th scan is ray cast into the octree");
    v("octree_batch_scans", octree_batch_scans, "ray-cast scans counted together, then one tree update per cell (1: per scan)");
    v("max_range_m", max_range_m, "points farther from the sensor are dropped [m]");
    v("min_range_m", min_range_m, "points closer to the sensor (the vehicle) are dropped [m]");
    v("ground_band_m", ground_band_m, "ground points: within this of the floor's plane [m]");
    v("thickness_voxel_m", thickness_voxel_m, "ground points voxel-centroid filtered at this before the RMS [m]");
    v("raster_cell_m", raster_cell_m, "raster cell [m]");
    v("raster_max_cells", raster_max_cells, "the raster's larger side at most this many cells");
    v.choice("ground_fusion", ground_fusion, {"nearest", "all"},
             "nearest: a map column's ground points from its least-sigma observations (range, incidence); all: every return");
    v("fusion_column_m", fusion_column_m, "ground columns whose returns compete: this side in x, y [m]");
    v("fusion_sigma_ratio", fusion_sigma_ratio,
      "ground points kept when their sigma is within sqrt(ratio)..ratio of their column's best (sigma binned by sqrt(ratio))");
    v("range_sigma_m", range_sigma_m,
      "sigma model: range error, 1 sigma; 0: session.yaml's lidar.range_noise_m, else 0.02 (HDL-32E / VLP-16 datasheets) [m]");
    v("elevation_sigma_deg", elevation_sigma_deg,
      "sigma model: beam elevation error, 1 sigma (the order intrinsic calibrations find; KITTI's hand fix is 0.22) [deg]");
    v("bowl_near_m", bowl_near_m, "bowl metric: median of the ground within this of the floor's key-frames [m]");
    v("bowl_far_m", bowl_far_m, "bowl metric: minus it from the median farther than this [m]");
  }
  void validate() const;
};

// An open-addressing hash table keyed by uint64 (linear probing, power-of-two
// capacity, at most half full; the key ~0 is reserved): no allocation per
// entry, memory ~ 2 sizeof(key, value) bytes an entry, one cache line a lookup.
template <class V>
class FlatTable {
 public:
  static constexpr uint64_t kEmpty = ~uint64_t(0);
  explicit FlatTable(size_t expected = 0) { reserve(expected); }
  void reserve(size_t n) {
    size_t cap = 16;
    while (cap < 2 * n) cap <<= 1;
    if (cap > slots_.size()) rehash(cap);
  }
  // The value of `key`, value-initialized when new.
  V& operator[](uint64_t key) {
    if (2 * (size_ + 1) > slots_.size()) rehash(std::max<size_t>(16, 2 * slots_.size()));
    Slot& e = slots_[slot(key)];
    if (e.key == kEmpty) e.key = key, e.val = V(), ++size_;
    return e.val;
  }
  // Inserts key; true when it was new.
  bool insert(uint64_t key) {
    if (2 * (size_ + 1) > slots_.size()) rehash(std::max<size_t>(16, 2 * slots_.size()));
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

// Voxel-hash of centroids (flat: ~64 bytes a voxel, no allocation per point).
class VoxelCentroids {
 public:
  explicit VoxelCentroids(double voxel_m, size_t expected_voxels = 0) : inv_(1.0 / voxel_m), cells_(expected_voxels) {}
  void add(const Eigen::Vector3d& p);
  // Sorted by voxel (x, then y, then z index): the same order for the same points.
  std::vector<Eigen::Vector3d> centroids() const;
  // Unsorted, with their voxel_key (pipeline/registration.hpp).
  std::vector<std::pair<uint64_t, Eigen::Vector3d>> keyed_centroids() const;
  size_t size() const { return cells_.size(); }

 private:
  struct Cell {
    float sum[3] = {0, 0, 0};  // relative to the voxel's corner: float keeps ~1e-8 m
    uint32_t n = 0;
  };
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
  // Sorted by voxel as VoxelCentroids::centroids; `stats` filled when given.
  std::vector<Eigen::Vector3d> centroids(FusionStats* stats = nullptr) const;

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

struct Thickness {
  int points = 0;                 // ground points (voxel centroids)
  double rms_m = 0.0;             // RMS distance to their plane
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // fitted, oriented up
  double offset_m = 0.0;          // nᵀ p of the fitted plane
};
// Ground points: within band_m of the plane (n, d); voxel-centroid filtered.
std::vector<Eigen::Vector3d> ground_points(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n,
                                           double d, double band_m, double voxel_m);
// Their least-squares plane (PCA) and the RMS distance to it; (n, d) orients it.
Thickness plane_thickness(const std::vector<Eigen::Vector3d>& ground, const Eigen::Vector3d& n, double d);
// ground_points, then plane_thickness.
Thickness ground_thickness(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n, double d,
                           double band_m, double voxel_m);

// The bowl metric (issue 18): the median signed residual n·p − d of the
// ground points farther than far_m from the path minus that of those within
// near_m, distances horizontal (in the plane ⟂ n) to the nearest path point
// (the floor's key-frame positions). > 0: the rim above the centre (a bowl,
// the paper's Fig. 1a), < 0: a dome, 0 on a flat floor. NaN when either
// set is empty.
struct Bowl {
  double near_m = 0, far_m = 0;
  int near_points = 0, far_points = 0;
  double near_median_m = std::numeric_limits<double>::quiet_NaN();
  double far_median_m = std::numeric_limits<double>::quiet_NaN();
  double bowl_m = std::numeric_limits<double>::quiet_NaN();
};
Bowl bowl_metric(const std::vector<Eigen::Vector3d>& ground, const Eigen::Vector3d& n, double d,
                 const std::vector<Eigen::Vector3d>& path, double near_m, double far_m);

// Rasters: "top" max z per x-y cell, "side" counts per x-z cell.
nlohmann::json raster_top(const std::vector<Eigen::Vector3d>& points, double cell_m, int max_cells);
nlohmann::json raster_side(const std::vector<Eigen::Vector3d>& points, double cell_m, int max_cells);
// Mean signed distance [m] of the ground points (within band_m of the plane
// n·p = d) to that plane per x, y cell (kind "ground_residual").
nlohmann::json raster_ground_residual(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n,
                                      double d, double band_m, double cell_m, int max_cells);

// The OctoMap of rays from origins to their points; written to `file`
// (binary .bt, atomically). Returns counts of leaf nodes.
//
// Insertion is discretized as insertPointCloud(discretize = true) does it: a
// scan's end points are merged per octree cell, one ray to each cell's
// centre; the cells a scan's rays cross are free once per scan (minus its
// end cells), its end cells (within max_ray_m) occupied once. The rays of a
// scan are cast by ray_keys(), const and thread-safe, so scans can be cast in
// parallel; add() counts them into a batch of `batch_scans` scans, applied to
// the tree once per cell (log-odds: hits · hit + misses · miss, then clamped;
// lazy, the inner nodes updated once in finish_and_write). Batching only
// differs from one update per scan for cells both hit and missed in the batch
// near the clamping bounds.
struct OctreeStats {
  size_t occupied_leaves = 0, free_leaves = 0;
  size_t rays = 0;
  size_t max_batch_cells = 0;  // the largest batch (cells with counts)
  size_t max_nodes = 0;        // the tree's size before the final prune
  double tree_update_s = 0;    // time in the tree updates (the batches' flushes)
};
struct RayKeys {
  std::vector<uint64_t> free, occupied;  // packed octomap keys, unique within the scan
  size_t rays = 0;
};
class Octree {
 public:
  Octree(double resolution_m, double max_ray_m, int batch_scans = 1);
  ~Octree();
  Octree(const Octree&) = delete;
  Octree& operator=(const Octree&) = delete;
  // The cells of one scan's rays (thread-safe).
  void ray_keys(const std::vector<Eigen::Vector3d>& points_world, const Eigen::Vector3d& origin_world, RayKeys& out) const;
  void add(const RayKeys& keys);
  // ray_keys + add.
  void insert(const std::vector<Eigen::Vector3d>& points_world, const Eigen::Vector3d& origin_world);
  OctreeStats finish_and_write(const std::filesystem::path& file);

 private:
  void flush();
  struct Impl;
  Impl* impl_;
};
// For tests: the occupancy of a point in a written .bt: 1 occupied, 0 free, -1 unknown.
int octree_state(const std::filesystem::path& file, const Eigen::Vector3d& p);

struct Result {
  size_t scans = 0, points = 0, voxels = 0;
};
Result run(const AssembleMapConfig& config, StageContext& ctx);

}  // namespace gs::assemble_map
