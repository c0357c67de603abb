#include "stages/assemble-map/octree.hpp"

#include <octomap/OcTree.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <sstream>
#include <stdexcept>

#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "stages/assemble-map/voxels.hpp"

namespace gs::assemble_map {

namespace fs = std::filesystem;

namespace {
// Morton code of three 13-bit values (x, y, z bits interleaved, x the most significant of each triple).
uint64_t spread13(uint64_t v) {
  v &= 0x1FFF;
  v = (v | (v << 16)) & 0x0000FF0000FFull;
  v = (v | (v << 8)) & 0x00F00F00F00Full;
  v = (v | (v << 4)) & 0x0C30C30C30C3ull;
  v = (v | (v << 2)) & 0x249249249249ull;
  return v;
}
uint64_t compact13(uint64_t v) {
  v &= 0x249249249249ull;
  v = (v | (v >> 2)) & 0x0C30C30C30C3ull;
  v = (v | (v >> 4)) & 0x00F00F00F00Full;
  v = (v | (v >> 8)) & 0x0000FF0000FFull;
  v = (v | (v >> 16)) & 0x1FFF;
  return v;
}
// A cell's code, the order the tree is updated in: its 8×8×8-cell block (the
// key's bits above the lowest 3, in Morton order: a block is a subtree of
// depth 3, and nearby blocks share the path above), then the cell within the
// block, x-major. A bijection of the key (48 bits), so sorted codes are a
// total order every scan's list shares.
uint64_t block_of(const octomap::OcTreeKey& k) {
  return (spread13(k[0] >> 3) << 2) | (spread13(k[1] >> 3) << 1) | spread13(k[2] >> 3);
}
unsigned cell_in_block(const octomap::OcTreeKey& k) { return ((k[0] & 7u) << 6) | ((k[1] & 7u) << 3) | (k[2] & 7u); }
uint64_t cell_code(const octomap::OcTreeKey& k) { return (block_of(k) << 9) | cell_in_block(k); }
octomap::OcTreeKey key_of(uint64_t code) {
  const uint64_t b = code >> 9;
  const unsigned c = unsigned(code & 511);
  return octomap::OcTreeKey(uint16_t((compact13(b >> 2) << 3) | (c >> 6)),
                            uint16_t((compact13(b >> 1) << 3) | ((c >> 3) & 7)),
                            uint16_t((compact13(b) << 3) | (c & 7)));
}

// The cells a scan's rays cross, as a sparse bit set of 8×8×8-cell blocks (64
// bytes each) found by block in a hash table. A ray crosses ~8 cells of a
// block, so remembering the last block skips the hash on most steps (one
// hash insert per cell was the ray casting's main cost).
class CellSet {
 public:
  void clear() {
    index_.clear(), blocks_.clear(), keys_.clear();
    last_ = kNone;
  }
  void set(const octomap::OcTreeKey& k) {
    const uint64_t b = block_of(k);
    if (b != last_) {
      uint32_t& at = index_[b];  // its position + 1, 0 when new
      if (at == 0) blocks_.emplace_back(), keys_.push_back(b), at = uint32_t(blocks_.size());
      last_ = b, last_at_ = at - 1;
    }
    const unsigned c = cell_in_block(k);
    blocks_[last_at_].bits[c >> 6] |= uint64_t(1) << (c & 63);
  }
  void reset(const octomap::OcTreeKey& k) {
    const uint32_t* at = index_.find(block_of(k));
    if (!at) return;
    const unsigned c = cell_in_block(k);
    blocks_[*at - 1].bits[c >> 6] &= ~(uint64_t(1) << (c & 63));
  }
  // The set's cell codes, ascending.
  void codes(std::vector<uint64_t>& out) {
    order_.resize(keys_.size());
    for (uint32_t i = 0; i < order_.size(); ++i) order_[i] = i;
    std::sort(order_.begin(), order_.end(), [&](uint32_t a, uint32_t b) { return keys_[a] < keys_[b]; });
    for (uint32_t i : order_)
      for (unsigned w = 0; w < 8; ++w)
        for (uint64_t bits = blocks_[i].bits[w]; bits; bits &= bits - 1)
          out.push_back((keys_[i] << 9) | (w << 6) | unsigned(__builtin_ctzll(bits)));
  }

 private:
  static constexpr uint64_t kNone = ~uint64_t(0);
  struct Block {
    uint64_t bits[8] = {};
  };
  FlatTable<uint32_t> index_;
  std::vector<Block> blocks_;
  std::vector<uint64_t> keys_;  // each block's code
  std::vector<uint32_t> order_;
  uint64_t last_ = kNone;
  uint32_t last_at_ = 0;
};
struct Counts {
  uint16_t misses = 0, hits = 0;
};
}  // namespace

struct Octree::Impl {
  octomap::OcTree tree;
  double max_ray_m;
  int batch_scans;
  int in_batch = 0;
  std::vector<RayKeys> batch;  // the batch's scans, their cells in code order
  std::vector<std::pair<uint64_t, Counts>> cells;  // a batch's cells with their counts (memory kept)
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
  thread_local FlatTable<uint8_t> ends;  // the scan's end cells (packed keys)
  thread_local CellSet frees;            // cells the rays cross
  thread_local std::vector<octomap::OcTreeKey> end_keys, occupied;
  thread_local octomap::KeyRay ray;
  ends.clear(), frees.clear(), end_keys.clear(), occupied.clear();
  out.free.clear(), out.occupied.clear();
  out.rays = 0;
  const octomap::point3d o(float(origin_world.x()), float(origin_world.y()), float(origin_world.z()));
  // Discretized: one ray to the centre of each end cell.
  octomap::OcTreeKey k;
  for (const auto& p : points_world)
    if (tree.coordToKeyChecked(octomap::point3d(float(p.x()), float(p.y()), float(p.z())), k) &&
        ends.insert((uint64_t(k[0]) << 32) | (uint64_t(k[1]) << 16) | uint64_t(k[2])))
      end_keys.push_back(k);
  const double max_ray = impl_->max_ray_m;
  for (const octomap::OcTreeKey& ek : end_keys) {
    octomap::point3d e = tree.keyToCoord(ek);
    const double d = (e - o).norm();
    if (d <= max_ray)
      occupied.push_back(ek);
    else
      e = o + (e - o) * float(max_ray / d);
    if (!tree.computeRayKeys(o, e, ray)) continue;
    ++out.rays;
    for (const octomap::OcTreeKey& rk : ray) frees.set(rk);
  }
  // Free: crossed and not an occupied end of this scan (an end beyond max_ray stays free).
  for (const octomap::OcTreeKey& ok : occupied) frees.reset(ok);
  frees.codes(out.free);
  for (const octomap::OcTreeKey& ok : occupied) out.occupied.push_back(cell_code(ok));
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
using CellCounts = std::vector<std::pair<uint64_t, Counts>>;
// The cells of a batch's scans with their counts, in code order (a cell's
// misses: the scans whose rays cross it, its hits: those ending in it), into
// `cells`, whose memory is reused batch after batch (fresh pages are costly).
// The scans' sorted lists are merged a block at a time: a min-heap of the
// lists' next blocks, each list's run of cells in the smallest block counted
// into a 512-cell array, which is then emitted in cell order.
void merge_counts(const std::vector<RayKeys>& scans, size_t n, CellCounts& cells) {
  struct Head {
    uint64_t block;  // of list[at]
    const std::vector<uint64_t>* list;
    size_t at;
    bool hit;
  };
  std::vector<Head> heap;
  for (size_t i = 0; i < n; ++i) {
    if (!scans[i].free.empty()) heap.push_back({scans[i].free[0] >> 9, &scans[i].free, 0, false});
    if (!scans[i].occupied.empty()) heap.push_back({scans[i].occupied[0] >> 9, &scans[i].occupied, 0, true});
  }
  const auto later = [](const Head& a, const Head& b) { return a.block > b.block; };
  std::make_heap(heap.begin(), heap.end(), later);
  std::array<Counts, 512> acc{};
  std::array<uint64_t, 8> seen{};  // cells of acc counted
  cells.clear();
  while (!heap.empty()) {
    const uint64_t block = heap.front().block;
    while (!heap.empty() && heap.front().block == block) {
      std::pop_heap(heap.begin(), heap.end(), later);
      Head& h = heap.back();
      const std::vector<uint64_t>& list = *h.list;
      for (; h.at < list.size() && (list[h.at] >> 9) == block; ++h.at) {
        const unsigned c = unsigned(list[h.at] & 511);
        ++(h.hit ? acc[c].hits : acc[c].misses);
        seen[c >> 6] |= uint64_t(1) << (c & 63);
      }
      if (h.at < list.size()) {
        h.block = list[h.at] >> 9;
        std::push_heap(heap.begin(), heap.end(), later);
      } else {
        heap.pop_back();
      }
    }
    for (unsigned w = 0; w < 8; ++w) {
      for (uint64_t bits = seen[w]; bits; bits &= bits - 1) {
        const unsigned c = (w << 6) | unsigned(__builtin_ctzll(bits));
        cells.emplace_back((block << 9) | c, acc[c]);
        acc[c] = Counts{};
      }
      seen[w] = 0;
    }
  }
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
  // In code order (blocks in Morton order), so consecutive descents share their path (cache-friendly).
  CellCounts& cells = m.cells;
  merge_counts(scans, n, cells);
  m.stats.max_batch_cells = std::max(m.stats.max_batch_cells, cells.size());
  const float hit = m.tree.getProbHitLog(), miss = m.tree.getProbMissLog();
  const float lo_min = m.tree.getClampingThresMinLog(), lo_max = m.tree.getClampingThresMaxLog();
  octomap::OcTree& t = m.tree;
  const unsigned depth = t.getTreeDepth();
  // One descent a cell (updateNode would search first, then descend again), lazy: the inner
  // nodes are updated once in finish_and_write. A cell shares its path with the cell before
  // down to the depth of the highest key bit where they differ (nodes are not freed within a
  // batch), so the descent resumes there; a resumed descent created nothing above it.
  std::vector<octomap::OcTreeNode*> path(depth + 1, nullptr);  // the last descent's node at each depth
  octomap::OcTreeKey prev;
  bool resume = false;
  for (const auto& [code, c] : cells) {
    const octomap::OcTreeKey key = key_of(code);
    const float update = float(c.hits) * hit + float(c.misses) * miss;
    if (!t.getRoot()) {  // the first cell creates the root
      t.updateNode(key, update, true);
      continue;
    }
    unsigned d0 = 0;
    if (resume) {
      const unsigned diff = unsigned(key[0] ^ prev[0]) | unsigned(key[1] ^ prev[1]) | unsigned(key[2] ^ prev[2]);
      d0 = depth - 1 - unsigned(31 - __builtin_clz(diff));  // codes are unique: diff > 0
    }
    octomap::OcTreeNode* node = d0 == 0 ? t.getRoot() : path[d0];
    bool created = false;
    for (unsigned d = d0; d < depth; ++d) {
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
      path[d + 1] = node;
    }
    const float v = node->getLogOdds() + update;
    node->setLogOdds(std::min(lo_max, std::max(lo_min, v)));
    prev = key, resume = true;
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
  std::vector<std::pair<uint64_t, Counts>>().swap(impl_->cells);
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
