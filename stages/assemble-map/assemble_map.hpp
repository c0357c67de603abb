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
// QA (quality): points, voxels; ground thickness = RMS distance of the
// floor's ground points (within ground_band_m of the floor's plane from the
// optimized landmarks, 0.1 m voxel centroids) to their least-squares plane;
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
  size_t size() const { return cells_.size(); }

 private:
  struct Cell {
    float sum[3] = {0, 0, 0};  // relative to the voxel's corner: float keeps ~1e-8 m
    uint32_t n = 0;
  };
  double inv_;
  FlatTable<Cell> cells_;
};

struct Thickness {
  int points = 0;                 // ground points (voxel centroids)
  double rms_m = 0.0;             // RMS distance to their plane
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // fitted, oriented up
  double offset_m = 0.0;          // nᵀ p of the fitted plane
};
// Ground points: within band_m of the plane (n, d); voxel-centroid filtered;
// their least-squares plane (PCA) and the RMS distance to it.
Thickness ground_thickness(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n, double d,
                           double band_m, double voxel_m);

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
