#include "stages/assemble-map/octree.hpp"

#include <octomap/OcTree.h>

#include <algorithm>
#include <chrono>
#include <sstream>
#include <stdexcept>

#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "stages/assemble-map/voxels.hpp"

namespace gs::assemble_map {

namespace fs = std::filesystem;

namespace {
uint64_t pack(const octomap::OcTreeKey& k) { return (uint64_t(k[0]) << 32) | (uint64_t(k[1]) << 16) | uint64_t(k[2]); }
// Morton code of a packed key (x, y, z bits interleaved, x the most significant of each triple).
uint64_t spread16(uint64_t v) {
  v &= 0xFFFF;
  v = (v | (v << 16)) & 0x0000FF0000FFull;
  v = (v | (v << 8)) & 0x00F00F00F00Full;
  v = (v | (v << 4)) & 0x0C30C30C30C3ull;
  v = (v | (v << 2)) & 0x249249249249ull;
  return v;
}
uint64_t compact16(uint64_t v) {
  v &= 0x249249249249ull;
  v = (v | (v >> 2)) & 0x0C30C30C30C3ull;
  v = (v | (v >> 4)) & 0x00F00F00F00Full;
  v = (v | (v >> 8)) & 0x0000FF0000FFull;
  v = (v | (v >> 16)) & 0xFFFF;
  return v;
}
uint64_t morton(uint64_t packed) {
  return (spread16(packed >> 32) << 2) | (spread16(packed >> 16) << 1) | spread16(packed);
}
octomap::OcTreeKey unmorton(uint64_t m) {
  return octomap::OcTreeKey(uint16_t(compact16(m >> 2)), uint16_t(compact16(m >> 1)), uint16_t(compact16(m)));
}
struct Counts {
  uint16_t misses = 0, hits = 0;
};
}  // namespace

struct Octree::Impl {
  octomap::OcTree tree;
  double max_ray_m;
  int batch_scans;
  int in_batch = 0;
  std::vector<RayKeys> batch;  // the batch's scans, their cells in Morton order
  size_t rays = 0;
  size_t size_at_prune = 0;
  OctreeStats stats;
  Impl(double res, double max_ray, int batch_n) : tree(res), max_ray_m(max_ray), batch_scans(std::max(1, batch_n)) {}
};

Octree::Octree(double resolution_m, double max_ray_m, int batch_scans)
    : impl_(new Impl(resolution_m, max_ray_m, batch_scans)) {}
Octree::~Octree() { delete impl_; }

void Octree::ray_keys(const std::vector<Eigen::Vector3d>& points_world, const Eigen::Vector3d& origin_world,
                      RayKeys& out) const {
  const octomap::OcTree& tree = impl_->tree;
  thread_local FlatTable<uint8_t> ends;   // end cell → 1 when within max_ray_m (occupied)
  thread_local FlatTable<uint8_t> frees;  // cells the rays cross
  thread_local std::vector<octomap::OcTreeKey> end_keys;
  thread_local octomap::KeyRay ray;
  ends.clear(), frees.clear(), end_keys.clear();
  out.free.clear(), out.occupied.clear();
  out.rays = 0;
  const octomap::point3d o(float(origin_world.x()), float(origin_world.y()), float(origin_world.z()));
  // Discretized: one ray to the centre of each end cell.
  octomap::OcTreeKey k;
  for (const auto& p : points_world)
    if (tree.coordToKeyChecked(octomap::point3d(float(p.x()), float(p.y()), float(p.z())), k) && ends.insert(pack(k)))
      end_keys.push_back(k);
  const double max_ray = impl_->max_ray_m;
  for (const octomap::OcTreeKey& ek : end_keys) {
    octomap::point3d e = tree.keyToCoord(ek);
    const double d = (e - o).norm();
    if (d <= max_ray) {
      ends[pack(ek)] = 1;
      out.occupied.push_back(pack(ek));
    } else {
      e = o + (e - o) * float(max_ray / d);
    }
    if (!tree.computeRayKeys(o, e, ray)) continue;
    ++out.rays;
    for (const octomap::OcTreeKey& rk : ray) frees.insert(pack(rk));
  }
  out.free.reserve(frees.size());
  frees.for_each([&](uint64_t key, uint8_t) {
    const uint8_t* occ = ends.find(key);
    if (!occ || *occ == 0) out.free.push_back(morton(key));
  });
  for (uint64_t& key : out.occupied) key = morton(key);
  // Sorted here (the thread casting rays), so the batch merges them in tree order.
  std::sort(out.free.begin(), out.free.end());
  std::sort(out.occupied.begin(), out.occupied.end());
}

void Octree::add(const RayKeys& keys) {
  Impl& m = *impl_;
  if (m.batch.size() <= size_t(m.in_batch)) m.batch.emplace_back();
  RayKeys& b = m.batch[size_t(m.in_batch)];
  b.free.assign(keys.free.begin(), keys.free.end());
  b.occupied.assign(keys.occupied.begin(), keys.occupied.end());
  m.rays += keys.rays;
  if (++m.in_batch >= m.batch_scans) flush();
}

namespace {
// The cells of a batch's scans with their counts, in Morton order: its sorted lists merged
// (a cell's misses: the scans whose rays cross it, its hits: those ending in it).
std::vector<std::pair<uint64_t, Counts>> merge_counts(const std::vector<RayKeys>& scans, size_t n) {
  std::vector<const std::vector<uint64_t>*> lists;
  size_t total = 0;
  for (size_t i = 0; i < n; ++i) {
    lists.push_back(&scans[i].free), lists.push_back(&scans[i].occupied);
    total += scans[i].free.size() + scans[i].occupied.size();
  }
  std::vector<size_t> at(lists.size(), 0);
  std::vector<std::pair<uint64_t, Counts>> cells;
  cells.reserve(total / std::max<size_t>(1, n));
  while (true) {
    uint64_t code = ~uint64_t(0);  // no Morton code of 48 bits
    for (size_t i = 0; i < lists.size(); ++i)
      if (at[i] < lists[i]->size()) code = std::min(code, (*lists[i])[at[i]]);
    if (code == ~uint64_t(0)) break;
    Counts c;
    for (size_t i = 0; i < lists.size(); ++i)
      if (at[i] < lists[i]->size() && (*lists[i])[at[i]] == code) {
        ++at[i];
        ++(i % 2 ? c.hits : c.misses);
      }
    cells.emplace_back(code, c);
  }
  return cells;
}
}  // namespace

void Octree::flush() {
  Impl& m = *impl_;
  if (m.in_batch == 0) return;
  update(m.batch, size_t(m.in_batch));
  m.in_batch = 0;
}

void Octree::add_batch(const std::vector<RayKeys>& scans, size_t n) {
  flush();
  for (size_t i = 0; i < n; ++i) impl_->rays += scans[i].rays;
  if (n > 0) update(scans, n);
}

void Octree::update(const std::vector<RayKeys>& scans, size_t n) {
  Impl& m = *impl_;
  const auto t0 = std::chrono::steady_clock::now();
  // In Morton order, so consecutive descents share their path (cache-friendly).
  const std::vector<std::pair<uint64_t, Counts>> cells = merge_counts(scans, n);
  m.stats.max_batch_cells = std::max(m.stats.max_batch_cells, cells.size());
  const float hit = m.tree.getProbHitLog(), miss = m.tree.getProbMissLog();
  const float lo_min = m.tree.getClampingThresMinLog(), lo_max = m.tree.getClampingThresMaxLog();
  octomap::OcTree& t = m.tree;
  const unsigned depth = t.getTreeDepth();
  // One descent a cell (updateNode would search first, then descend again), lazy: the inner
  // nodes are updated once in finish_and_write.
  for (const auto& [code, c] : cells) {
    const octomap::OcTreeKey key = unmorton(code);
    const float update = float(c.hits) * hit + float(c.misses) * miss;
    if (!t.getRoot()) {  // the first cell creates the root
      t.updateNode(key, update, true);
      continue;
    }
    octomap::OcTreeNode* node = t.getRoot();
    bool created = false;
    for (unsigned d = 0; d < depth; ++d) {
      const unsigned pos = octomap::computeChildIdx(key, int(depth - 1 - d));
      if (!t.nodeChildExists(node, pos)) {
        if (!t.nodeHasChildren(node) && !created) {
          t.expandNode(node);  // a pruned node: its children take its value
        } else {
          t.createNodeChild(node, pos);
          created = true;
        }
      }
      node = t.getNodeChild(node, pos);
    }
    const float v = node->getLogOdds() + update;
    node->setLogOdds(std::min(lo_max, std::max(lo_min, v)));
  }
  // Memory: collapse the (clamped, equal) free leaves when the tree has doubled since.
  m.stats.max_nodes = std::max(m.stats.max_nodes, m.tree.size());
  if (m.tree.size() > 2 * m.size_at_prune + 1000000) {
    m.tree.prune();
    m.size_at_prune = m.tree.size();
  }
  m.stats.tree_update_s += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

void Octree::insert(const std::vector<Eigen::Vector3d>& points_world, const Eigen::Vector3d& origin_world) {
  RayKeys keys;
  ray_keys(points_world, origin_world, keys);
  add(keys);
}

OctreeStats Octree::finish_and_write(const fs::path& file) {
  flush();
  std::vector<RayKeys>().swap(impl_->batch);
  impl_->tree.updateInnerOccupancy();
  impl_->tree.prune();
  OctreeStats s = impl_->stats;
  s.rays = impl_->rays;
  for (auto it = impl_->tree.begin_leafs(), end = impl_->tree.end_leafs(); it != end; ++it)
    (impl_->tree.isNodeOccupied(*it) ? s.occupied_leaves : s.free_leaves) += 1;
  // Through memory (a .bt is a few MB) and write_file_atomic: a folder or
  // disk that refuses it is an InputError with the system's reason (exit 3),
  // and a killed run's temporary is one the rerun removes.
  std::ostringstream bytes;
  if (!impl_->tree.writeBinary(bytes)) throw std::runtime_error("OctoMap could not encode " + file.string());
  write_file_atomic(file, bytes.str());
  return s;
}

int octree_state(const fs::path& file, const Eigen::Vector3d& p) {
  octomap::OcTree tree(0.1);
  if (!tree.readBinary(file.string())) throw InputError(file, "not an OctoMap binary tree");
  const octomap::OcTreeNode* n = tree.search(p.x(), p.y(), p.z());
  if (!n) return -1;
  return tree.isNodeOccupied(n) ? 1 : 0;
}


}  // namespace gs::assemble_map
