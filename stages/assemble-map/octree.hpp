// The OctoMap of a map's rays (OctoMap only in octree.cpp).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <vector>

namespace gs::assemble_map {

// The OctoMap of rays from origins to their points; written to `file`
// (binary .bt, atomically). Returns counts of leaf nodes.
//
// Insertion is discretized as insertPointCloud(discretize = true) does it: a
// scan's end points are merged per octree cell, one ray to each cell's
// centre; the cells a scan's rays cross are free once per scan (minus its
// end cells), its end cells (within max_ray_m) occupied once. The rays of a
// scan are cast by ray_keys(), const and thread-safe, so scans can be cast in
// parallel (each scan's cells as sorted cell codes: 8×8×8-cell blocks in Morton
// order, then the cell in its block); add() keeps them for a
// batch of `batch_scans` scans, whose sorted lists are merged into per-cell
// counts and applied to the tree once per cell in code order (log-odds:
// hits · hit + misses · miss, then clamped;
// lazy, the inner nodes updated once in finish_and_write). Batching only
// differs from one update per scan for cells both hit and missed in the batch
// near the clamping bounds.
struct OctreeStats {
  size_t occupied_leaves = 0, free_leaves = 0;
  size_t rays = 0;
  size_t max_batch_cells = 0;  // the largest batch (cells with counts)
  size_t max_nodes = 0;        // the tree's size before the final prune
  double tree_update_s = 0;    // time in the tree updates (the batches' flushes)
  double ray_s = 0, add_s = 0, finish_s = 0;  // ray casting, counts + tree updates, finish + write (build_octree)
};
struct RayKeys {
  std::vector<uint64_t> free, occupied;  // cell codes of octomap keys, sorted, unique within the scan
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
  // A whole batch (n ≤ batch_scans scans) read in place: as add() of each, then the batch's update.
  void add_batch(const std::vector<RayKeys>& scans, size_t n);
  // ray_keys + add.
  void insert(const std::vector<Eigen::Vector3d>& points_world, const Eigen::Vector3d& origin_world);
  OctreeStats finish_and_write(const std::filesystem::path& file);

 private:
  void flush();
  void update(const std::vector<RayKeys>& scans, size_t n);  // one batch's counts into the tree
  struct Impl;
  Impl* impl_;
};
// For tests: the occupancy of a point in a written .bt: 1 occupied, 0 free, -1 unknown.
int octree_state(const std::filesystem::path& file, const Eigen::Vector3d& p);

}  // namespace gs::assemble_map
