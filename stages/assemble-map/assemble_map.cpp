#include "stages/assemble-map/assemble_map.hpp"

#include <octomap/OcTree.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <fstream>
#include <limits>
#include <map>
#include <unordered_map>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/pcd.hpp"
#include "io/scan_reader.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "pipeline/motion.hpp"
#include "pipeline/registration.hpp"

namespace gs::assemble_map {

namespace fs = std::filesystem;
using json = nlohmann::json;

void AssembleMapConfig::validate() const {
  auto require = [](bool ok, const char* what) {
    if (!ok) throw ConfigError(std::string("assemble-map.") + what);
  };
  require(voxel_m > 0, "voxel_m must be > 0");
  require(octree_resolution_m > 0, "octree_resolution_m must be > 0");
  require(max_ray_m > 0, "max_ray_m must be > 0");
  require(octree_points_per_scan > 0, "octree_points_per_scan must be > 0");
  require(octree_scan_stride >= 1, "octree_scan_stride must be >= 1");
  require(octree_batch_scans >= 1, "octree_batch_scans must be >= 1");
  require(max_range_m > min_range_m && min_range_m >= 0, "max_range_m must be > min_range_m >= 0");
  require(ground_band_m > 0, "ground_band_m must be > 0");
  require(thickness_voxel_m > 0, "thickness_voxel_m must be > 0");
  require(raster_cell_m > 0, "raster_cell_m must be > 0");
  require(raster_max_cells >= 8, "raster_max_cells must be >= 8");
  require(fusion_column_m > 0, "fusion_column_m must be > 0");
  require(fusion_sigma_ratio >= 1.01, "fusion_sigma_ratio must be >= 1.01");
  require(range_sigma_m >= 0, "range_sigma_m must be >= 0 (0: from the session)");
  require(elevation_sigma_deg >= 0, "elevation_sigma_deg must be >= 0");
  require(bowl_far_m > bowl_near_m && bowl_near_m > 0, "bowl_far_m must be > bowl_near_m > 0");
}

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

std::vector<Eigen::Vector3d> ground_points(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n,
                                           double d, double band_m, double voxel_m) {
  VoxelCentroids v(voxel_m);
  for (const auto& p : points)
    if (std::abs(n.dot(p) - d) <= band_m) v.add(p);
  return v.centroids();
}

Thickness ground_thickness(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n, double d,
                           double band_m, double voxel_m) {
  return plane_thickness(ground_points(points, n, d, band_m, voxel_m), n, d);
}

Thickness plane_thickness(const std::vector<Eigen::Vector3d>& g, const Eigen::Vector3d& n, double d) {
  Thickness t;
  t.points = int(g.size());
  t.normal = n;
  t.offset_m = d;
  if (g.size() < 3) return t;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : g) mean += p;
  mean /= double(g.size());
  Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
  for (const auto& p : g) C += (p - mean) * (p - mean).transpose();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(C);
  Eigen::Vector3d nf = es.eigenvectors().col(0);
  if (nf.dot(n) < 0) nf = -nf;
  double s2 = 0;
  for (const auto& p : g) s2 += std::pow(nf.dot(p - mean), 2);
  t.rms_m = std::sqrt(s2 / double(g.size()));
  t.normal = nf;
  t.offset_m = nf.dot(mean);
  return t;
}

namespace {
double median(std::vector<double> v) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  const size_t m = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + long(m), v.end());
  if (v.size() % 2) return v[m];
  return 0.5 * (v[m] + *std::max_element(v.begin(), v.begin() + long(m)));
}
// 2-D points bucketed by cells of the radius: whether any is within it of q
// looks at the 3 × 3 cells around q's.
class PathGrid {
 public:
  PathGrid(const std::vector<Eigen::Vector2d>& pts, double radius_m) : r_(radius_m) {
    for (const auto& p : pts) cells_[key(cell(p.x()), cell(p.y()))].push_back(p);
  }
  bool any_within(const Eigen::Vector2d& q) const {
    const int64_t cx = cell(q.x()), cy = cell(q.y());
    for (int64_t dx = -1; dx <= 1; ++dx)
      for (int64_t dy = -1; dy <= 1; ++dy) {
        const auto it = cells_.find(key(cx + dx, cy + dy));
        if (it == cells_.end()) continue;
        for (const auto& p : it->second)
          if ((p - q).squaredNorm() <= r_ * r_) return true;
      }
    return false;
  }

 private:
  int64_t cell(double v) const { return int64_t(std::floor(v / r_)); }
  static int64_t key(int64_t x, int64_t y) { return x * 73856093 ^ y * 19349663; }
  double r_;
  std::unordered_map<int64_t, std::vector<Eigen::Vector2d>> cells_;
};
}  // namespace

Bowl bowl_metric(const std::vector<Eigen::Vector3d>& ground, const Eigen::Vector3d& n_in, double d,
                 const std::vector<Eigen::Vector3d>& path, double near_m, double far_m) {
  Bowl b;
  b.near_m = near_m, b.far_m = far_m;
  if (path.empty()) return b;
  // Horizontal: coordinates (e1, e2) in the plane ⟂ n.
  const Eigen::Vector3d n = n_in.normalized();
  const Eigen::Vector3d e1 = n.unitOrthogonal(), e2 = n.cross(e1);
  std::vector<Eigen::Vector2d> path_2d;
  path_2d.reserve(path.size());
  for (const auto& k : path) path_2d.emplace_back(e1.dot(k), e2.dot(k));
  const PathGrid near_grid(path_2d, near_m), far_grid(path_2d, far_m);
  std::vector<double> near, far;
  for (const auto& p : ground) {
    const Eigen::Vector2d q(e1.dot(p), e2.dot(p));
    if (near_grid.any_within(q)) near.push_back(n.dot(p) - d);
    else if (!far_grid.any_within(q)) far.push_back(n.dot(p) - d);
  }
  b.near_points = int(near.size()), b.far_points = int(far.size());
  b.near_median_m = median(near), b.far_median_m = median(far);
  if (!near.empty() && !far.empty()) b.bowl_m = b.far_median_m - b.near_median_m;
  return b;
}

namespace {
// A raster over (u, w) = two coordinates of the points; f accumulates per cell.
template <class F>
json raster(const std::string& name, const std::vector<Eigen::Vector3d>& points, int iu, int iw, double cell_m,
            int max_cells, F&& f) {
  double u0 = 0, w0 = 0, u1 = 0, w1 = 0;
  if (!points.empty()) {
    u0 = u1 = points[0][iu];
    w0 = w1 = points[0][iw];
    for (const auto& p : points)
      u0 = std::min(u0, p[iu]), u1 = std::max(u1, p[iu]), w0 = std::min(w0, p[iw]), w1 = std::max(w1, p[iw]);
  }
  const double span = std::max(u1 - u0, w1 - w0);
  const double cell = std::max(cell_m, span / max_cells);
  const int W = std::max(1, int(std::ceil((u1 - u0) / cell + 1e-9))), H = std::max(1, int(std::ceil((w1 - w0) / cell + 1e-9)));
  std::vector<double> v(size_t(W) * size_t(H), std::numeric_limits<double>::quiet_NaN());
  for (const auto& p : points) {
    const int c = std::min(W - 1, int((p[iu] - u0) / cell)), r = std::min(H - 1, int((p[iw] - w0) / cell));
    f(v[size_t(r) * size_t(W) + size_t(c)], p);
  }
  json values = json::array();
  for (double x : v) values.push_back(std::isnan(x) ? json() : json(x));
  return {{"name", name}, {"width", W}, {"height", H}, {"x0", u0}, {"y0", w0}, {"cell_m", cell}, {"values", values}};
}
}  // namespace

json raster_top(const std::vector<Eigen::Vector3d>& points, double cell_m, int max_cells) {
  return raster("top", points, 0, 1, cell_m, max_cells, [](double& c, const Eigen::Vector3d& p) {
    c = std::isnan(c) ? p.z() : std::max(c, p.z());
  });
}

json raster_side(const std::vector<Eigen::Vector3d>& points, double cell_m, int max_cells) {
  return raster("side", points, 0, 2, cell_m, max_cells, [](double& c, const Eigen::Vector3d&) {
    c = std::isnan(c) ? 1.0 : c + 1.0;
  });
}

json raster_ground_residual(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n, double d,
                            double band_m, double cell_m, int max_cells) {
  // The paper's Fig. 1: the signed distance of each ground point to the
  // floor's plane, averaged per cell over x, y; a bowl shows as a ring.
  std::vector<Eigen::Vector3d> ground;
  for (const auto& p : points)
    if (std::abs(n.dot(p) - d) <= band_m) ground.push_back(p);
  json sum = raster("ground_residual", ground, 0, 1, cell_m, max_cells, [&](double& c, const Eigen::Vector3d& p) {
    c = (std::isnan(c) ? 0.0 : c) + (n.dot(p) - d);
  });
  const json count = raster("count", ground, 0, 1, cell_m, max_cells, [](double& c, const Eigen::Vector3d&) {
    c = std::isnan(c) ? 1.0 : c + 1.0;
  });
  for (size_t i = 0; i < sum["values"].size(); ++i)
    if (!sum["values"][i].is_null()) sum["values"][i] = sum["values"][i].get<double>() / count["values"][i].get<double>();
  sum["kind"] = "ground_residual";
  sum["unit"] = "m";
  return sum;
}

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
  FlatTable<Counts> batch;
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
    if (!occ || *occ == 0) out.free.push_back(key);
  });
}

void Octree::add(const RayKeys& keys) {
  Impl& m = *impl_;
  for (uint64_t k : keys.free) {
    Counts& c = m.batch[k];
    if (c.misses < 65535) ++c.misses;
  }
  for (uint64_t k : keys.occupied) {
    Counts& c = m.batch[k];
    if (c.hits < 65535) ++c.hits;
  }
  m.rays += keys.rays;
  if (++m.in_batch >= m.batch_scans) flush();
}

void Octree::flush() {
  Impl& m = *impl_;
  if (m.in_batch == 0) return;
  const auto t0 = std::chrono::steady_clock::now();
  m.stats.max_batch_cells = std::max(m.stats.max_batch_cells, m.batch.size());
  const float hit = m.tree.getProbHitLog(), miss = m.tree.getProbMissLog();
  const float lo_min = m.tree.getClampingThresMinLog(), lo_max = m.tree.getClampingThresMaxLog();
  octomap::OcTree& t = m.tree;
  const unsigned depth = t.getTreeDepth();
  // One descent a cell (updateNode would search first, then descend again), lazy: the inner
  // nodes are updated once in finish_and_write.
  // In Morton order, so consecutive descents share their path (cache-friendly).
  std::vector<std::pair<uint64_t, Counts>> cells;
  cells.reserve(m.batch.size());
  m.batch.for_each([&](uint64_t kv, const Counts& c) { cells.emplace_back(morton(kv), c); });
  std::sort(cells.begin(), cells.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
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
  m.batch.clear();
  m.in_batch = 0;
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
  impl_->batch.release();
  impl_->tree.updateInnerOccupancy();
  impl_->tree.prune();
  OctreeStats s = impl_->stats;
  s.rays = impl_->rays;
  for (auto it = impl_->tree.begin_leafs(), end = impl_->tree.end_leafs(); it != end; ++it)
    (impl_->tree.isNodeOccupied(*it) ? s.occupied_leaves : s.free_leaves) += 1;
  const fs::path tmp = file.string() + ".tmp";
  if (!impl_->tree.writeBinary(tmp.string())) throw std::runtime_error("cannot write " + tmp.string());
  fs::rename(tmp, file);
  return s;
}

int octree_state(const fs::path& file, const Eigen::Vector3d& p) {
  octomap::OcTree tree(0.1);
  if (!tree.readBinary(file.string())) throw InputError(file, "not an OctoMap binary tree");
  const octomap::OcTreeNode* n = tree.search(p.x(), p.y(), p.z());
  if (!n) return -1;
  return tree.isNodeOccupied(n) ? 1 : 0;
}

namespace {
struct Stopwatch {
  std::chrono::steady_clock::time_point t0 = std::chrono::steady_clock::now();
  double lap() {
    const auto t = std::chrono::steady_clock::now();
    const double s = std::chrono::duration<double>(t - t0).count();
    t0 = t;
    return s;
  }
};

std::vector<Eigen::Vector3d> stride_sample(const std::vector<Eigen::Vector3d>& pts, int target) {
  if (int(pts.size()) <= target) return pts;
  std::vector<Eigen::Vector3d> out;
  const double step = double(pts.size()) / target;
  for (double i = 0; i < double(pts.size()); i += step) out.push_back(pts[size_t(i)]);
  return out;
}

// The final trajectory: loop-close, else optimize, else odometry.
fs::path final_trajectory(const fs::path& work, std::string* which) {
  for (const char* s : {"loop-close", "optimize", "odometry"}) {
    const fs::path f = work / s / "trajectory.tum";
    if (fs::exists(f)) return *which = s, f;
  }
  throw InputError(work / "odometry" / "trajectory.tum", "no trajectory (loop-close, optimize or odometry)");
}
}  // namespace

Result run(const AssembleMapConfig& config, StageContext& ctx) {
  config.validate();
  const io::Session session = io::open_session(ctx.session);
  ctx.qa.input(ctx.session, "session");
  std::string source;
  const fs::path traj_file = final_trajectory(ctx.work, &source);
  const io::Trajectory traj = io::read_tum(traj_file);
  ctx.qa.input(traj_file, "trajectory");
  const size_t n_scans = std::min(traj.size(), session.scan_files.size());
  if (traj.size() != session.scan_files.size())
    ctx.qa.warn(strf("%s has %zu poses for %zu scans: the first %zu assembled", traj_file.c_str(), traj.size(),
                     session.scan_files.size(), n_scans));

  // Floors: the key-frames of each floor; a scan goes with its last key-frame.
  std::vector<int> scan_floor(n_scans, -1);
  json floor_plane;  // normal, offset of floor K
  std::map<int, FloorPlane> planes;  // every floor's plane: the optimized landmark's, else associate's
  std::vector<Eigen::Vector3d> floor_path;  // floor K's key-frame positions under the final poses (the bowl's centre)
  const fs::path floors_file = ctx.work / "associate" / "floors.json";
  const fs::path kf_file = ctx.work / "keyframe-export" / "keyframes.json";
  if (fs::exists(floors_file) && fs::exists(kf_file)) {
    const json floors = io::read_artifact(floors_file, "groundslam.floors", 1);
    const io::Keyframes kfs = io::read_keyframes(kf_file);
    ctx.qa.input(floors_file, "floors");
    std::vector<int> kf_floor(kfs.keyframes.size(), -1);
    try {
      for (const json& f : floors.at("floors")) {
        const int id = json_int(f, "id", floors_file, "floor", 0);
        for (int k : json_ints(f.at("keyframes"), floors_file, "floor " + std::to_string(id) + ": \"keyframes\""))
          if (k >= 0 && size_t(k) < kf_floor.size()) kf_floor[size_t(k)] = id;
        if (ctx.floor && id == *ctx.floor)
          floor_plane = {{"normal", f.at("normal")}, {"offset_m", f.at("height_m")}, {"from", "floors.json (associate)"}};
        planes[id] = {id, io::matrix_from_json<3, 1>(f.at("normal"), floors_file, "floor normal").normalized(),
                      f.at("height_m").get<double>()};
      }
    } catch (const json::exception& e) {
      throw InputError(floors_file, std::string("malformed floors: ") + e.what());
    }
    size_t k = 0;
    for (size_t s = 0; s < n_scans && !kfs.keyframes.empty(); ++s) {
      while (k + 1 < kfs.keyframes.size() && kfs.keyframes[k + 1].scan <= int(s)) ++k;
      scan_floor[s] = kf_floor[k];
    }
    for (size_t i = 0; i < kfs.keyframes.size(); ++i)
      if (ctx.floor && kf_floor[i] == *ctx.floor && kfs.keyframes[i].scan >= 0 && size_t(kfs.keyframes[i].scan) < n_scans)
        floor_path.push_back(traj[size_t(kfs.keyframes[i].scan)].T.translation());
    // The optimized planes of the floors, when there are.
    for (const char* st : {"loop-close", "optimize"}) {
      const fs::path g = ctx.work / st / "keyframes_optimized.json";
      if (!fs::exists(g)) continue;
      const json doc = io::read_artifact(g, "groundslam.keyframes_optimized", 1);
      try {
        for (const json& l : doc.at("landmarks")) {
          if (l.at("floor").is_null()) continue;
          const int id = json_int(l, "floor", g, "landmark");
          if (ctx.floor && id == *ctx.floor)
            floor_plane = {{"normal", l.at("normal_world")}, {"offset_m", l.at("offset_m")}, {"from", std::string(st)}};
          planes[id] = {id, io::matrix_from_json<3, 1>(l.at("normal_world"), g, "landmark normal").normalized(),
                        l.at("offset_m").get<double>()};
        }
      } catch (const json::exception& e) {
        throw InputError(g, std::string("malformed optimized key-frames: ") + e.what());
      }
      break;
    }
  } else if (ctx.floor) {
    throw InputError(floors_file, "--floor given but the floors (and key-frames) are missing");
  }
  if (ctx.floor && floor_plane.is_null()) throw InputError(floors_file, strf("no floor %d", *ctx.floor));

  // Scans through io::ScanReader (compensated as every stage after the odometry sees them), read,
  // transformed and ray cast in parallel a chunk at a time; accumulated in scan order.
  // ... with groundslam-calibrate's calibration when it ran (the identity when disabled or refused).
  const io::ScanReader reader(session, ctx.work, 0.0, io::work_calibration(ctx.work));
  if (reader.motion_source() != "none") ctx.qa.input(ctx.work / reader.motion_source(), "scan motion");
  if (fs::exists(ctx.work / "calibrate" / "calibration.json"))
    ctx.qa.input(ctx.work / "calibrate" / "calibration.json", "LiDAR calibration");
  std::vector<size_t> todo;
  for (size_t s = 0; s < n_scans; ++s)
    if (!ctx.floor || scan_floor[s] == *ctx.floor) todo.push_back(s);
  // Ground fusion: floor K's plane (the site: every floor's); none fuses every return.
  std::vector<FloorPlane> fusion_planes;
  if (config.ground_fusion == "nearest")
    for (const auto& [id, plane] : planes)
      if (!ctx.floor || id == *ctx.floor) fusion_planes.push_back(plane);
  // σ_r: the config's, else the session's sensor model, else the datasheets' 2 cm.
  const double range_sigma_m = config.range_sigma_m > 0                   ? config.range_sigma_m
                               : session.meta.lidar.range_noise_m > 0 ? session.meta.lidar.range_noise_m
                                                                        : 0.02;
  const SigmaModel sigma{range_sigma_m, config.elevation_sigma_deg * M_PI / 180.0};
  MapVoxels map(config.voxel_m, fusion_planes, config.ground_band_m, sigma, config.fusion_sigma_ratio,
                config.fusion_column_m);
  Octree octree(config.octree_resolution_m, config.max_ray_m, config.octree_batch_scans);
  Result result;
  Progress progress(ctx.floor ? strf("assembling floor %d", *ctx.floor) : std::string("assembling the site"), todo.size());
  const size_t chunk = size_t(std::max(1, ctx.threads)) * 4;
  Stopwatch sw;
  double t_read = 0, t_voxels = 0, t_octree = 0;
  const size_t stride = size_t(config.octree_scan_stride);
  std::vector<std::vector<Eigen::Vector3d>> world(chunk);
  std::vector<RayKeys> keys(chunk);
  std::vector<std::vector<MapVoxels::Tag>> tags(chunk);  // ground or not, σ bin: in parallel, the fusion serial
  for (size_t c0 = 0; c0 < todo.size(); c0 += chunk) {
    const int n = int(std::min(chunk, todo.size() - c0));
    std::exception_ptr error;
#pragma omp parallel for schedule(dynamic, 1)
    for (int i = 0; i < n; ++i) {
      try {
        const size_t s = todo[c0 + size_t(i)];
        const PointCloud scan = reader.read(s);
        const Eigen::Isometry3d& T = traj[s].T;
        std::vector<Eigen::Vector3d>& w = world[size_t(i)];
        w.clear();
        w.reserve(scan.size());
        const double r0 = config.min_range_m * config.min_range_m, r1 = config.max_range_m * config.max_range_m;
        for (const auto& p : scan.xyz) {
          const Eigen::Vector3d q = p.cast<double>();
          const double r2 = q.squaredNorm();
          if (r2 < r0 || r2 > r1) continue;
          w.push_back(T * q);
        }
        std::vector<MapVoxels::Tag>& tg = tags[size_t(i)];
        tg.resize(w.size());
        for (size_t j = 0; j < w.size(); ++j) tg[j] = map.tag(w[j], T.translation());
        if ((c0 + size_t(i)) % stride == 0)
          octree.ray_keys(stride_sample(w, config.octree_points_per_scan), T.translation(), keys[size_t(i)]);
      } catch (...) {
#pragma omp critical(assemble_map_error)
        if (!error) error = std::current_exception();
      }
    }
    if (error) std::rethrow_exception(error);
    t_read += sw.lap();
    for (int i = 0; i < n; ++i) {
      const std::vector<Eigen::Vector3d>& w = world[size_t(i)];
      for (size_t j = 0; j < w.size(); ++j) map.add(w[j], tags[size_t(i)][j]);
      result.points += world[size_t(i)].size();
      t_voxels += sw.lap();
      if ((c0 + size_t(i)) % stride == 0) octree.add(keys[size_t(i)]);
      t_octree += sw.lap();
      progress.tick();
    }
  }
  progress.done();
  const size_t used = todo.size();
  world.clear();
  keys.clear();
  tags.clear();
  result.scans = used;
  if (used == 0) ctx.qa.warn(ctx.floor ? strf("no scan on floor %d", *ctx.floor) : std::string("no scans"));

  FusionStats fusion;
  const std::vector<Eigen::Vector3d> pts = map.centroids(&fusion);
  result.voxels = pts.size();
  PointCloud cloud;
  cloud.xyz.reserve(pts.size());
  for (const auto& p : pts) cloud.xyz.push_back(p.cast<float>());
  const fs::path pcd_file = ctx.floor ? ctx.out / strf("floor_%d.pcd", *ctx.floor) : ctx.out / "map.pcd";
  const fs::path bt_file = ctx.floor ? ctx.out / strf("floor_%d.bt", *ctx.floor) : ctx.out / "map.bt";
  // Binary: LZF does not pay on float centroids (4.8 MB compressed for 4.9 MB raw on garage-small).
  const double t_centroids = sw.lap();
  io::write_pcd(pcd_file, cloud, io::PcdEncoding::binary);
  const double t_pcd = sw.lap();
  ctx.qa.output(pcd_file);
  const OctreeStats os = octree.finish_and_write(bt_file);
  const double t_bt = sw.lap();
  ctx.qa.output(bt_file);

  ctx.qa.count("scans", double(result.scans));
  ctx.qa.count("points", double(result.points));
  ctx.qa.count("voxels", double(result.voxels));
  ctx.qa.count("octree_occupied_leaves", double(os.occupied_leaves));
  ctx.qa.count("octree_free_leaves", double(os.free_leaves));
  ctx.qa.count("octree_rays", double(os.rays));
  for (const auto& [key, value] : reader.counts().qa_counts()) ctx.qa.count(key, double(value));  // how the scans were compensated
  ctx.qa.count("octree_max_nodes", double(os.max_nodes));
  ctx.qa.count("octree_max_batch_cells", double(os.max_batch_cells));
  json& q = ctx.qa.quality();
  q["trajectory"] = source;
  q["fusion"] = {{"mode", config.ground_fusion}, {"planes", fusion_planes.size()}, {"range_sigma_m", range_sigma_m},
                 {"ground_points", fusion.ground_points}, {"kept_points", fusion.kept_points},
                 {"ground_voxels", fusion.ground_voxels}, {"kept_voxels", fusion.kept_voxels},
                 {"columns", fusion.columns}};
  json top = raster_top(pts, config.raster_cell_m, config.raster_max_cells);
  json side = raster_side(pts, config.raster_cell_m, config.raster_max_cells);
  top["kind"] = "top_view";
  top["unit"] = "m";
  side["kind"] = "side_view";
  side["unit"] = "points";
  side["axes"] = {"x [m]", "z [m]"};
  if (ctx.floor) top["floor"] = side["floor"] = *ctx.floor;
  q["rasters"] = json::array({top, side});
  if (ctx.floor) {
    const Eigen::Vector3d n = io::matrix_from_json<3, 1>(floor_plane.at("normal"), floors_file, "floor normal").normalized();
    const std::vector<Eigen::Vector3d> ground = ground_points(pts, n, floor_plane.at("offset_m").get<double>(),
                                                              config.ground_band_m, config.thickness_voxel_m);
    const Thickness t = plane_thickness(ground, n, floor_plane.at("offset_m").get<double>());
    const Bowl bowl = bowl_metric(ground, t.normal, t.offset_m, floor_path, config.bowl_near_m, config.bowl_far_m);
    auto number = [](double v) { return std::isfinite(v) ? json(v) : json(); };
    q["floor"] = *ctx.floor;
    q["plane_from"] = floor_plane.at("from");
    q["ground_points"] = t.points;
    q["ground_thickness_m"] = t.rms_m;
    q["ground_normal"] = {t.normal.x(), t.normal.y(), t.normal.z()};
    q["ground_offset_m"] = t.offset_m;
    q["ground_bowl_m"] = number(bowl.bowl_m);
    q["bowl"] = {{"near_m", bowl.near_m}, {"far_m", bowl.far_m}, {"path_points", floor_path.size()},
                 {"near_points", bowl.near_points}, {"far_points", bowl.far_points},
                 {"near_median_m", number(bowl.near_median_m)}, {"far_median_m", number(bowl.far_median_m)}};
    if (!std::isfinite(bowl.bowl_m))
      ctx.qa.warn(strf("floor %d: no bowl metric: %d ground points within %.0f m of its key-frames, %d beyond %.0f m",
                       *ctx.floor, bowl.near_points, bowl.near_m, bowl.far_points, bowl.far_m));
    json residual = raster_ground_residual(pts, t.normal, t.offset_m, config.ground_band_m, config.raster_cell_m,
                                           config.raster_max_cells);
    residual["floor"] = *ctx.floor;
    q["rasters"].push_back(residual);
    log::info(strf("floor %d: %zu scans, %zu voxels, ground thickness %.3f m, bowl %.3f m (fusion %s: %zu of %zu ground returns kept)",
                   *ctx.floor, used, pts.size(), t.rms_m, bowl.bowl_m, config.ground_fusion.c_str(),
                   fusion.kept_points, fusion.ground_points));
  } else {
    // Merge the floors' QA: thickness and the angle between floors (parallelism, Fig. 10).
    json floors = json::array();
    std::vector<Eigen::Vector3d> normals;
    for (int k = 0; k < 1000; ++k) {
      const fs::path f = ctx.out / strf("floor_%d.qa.json", k);
      if (!fs::exists(f)) continue;
      std::ifstream in(f);
      const json fq = json::parse(in, nullptr, false);
      if (fq.is_discarded()) throw InputError(f, "not valid JSON");
      ctx.qa.input(f, "floor QA");
      json entry = fq.at("quality");
      entry["counts"] = fq.at("counts");
      floors.push_back(entry);
      if (entry.contains("ground_normal"))
        normals.push_back(io::matrix_from_json<3, 1>(entry["ground_normal"], f, "ground_normal"));
    }
    double max_angle = 0;
    for (size_t a = 0; a < normals.size(); ++a)
      for (size_t b = a + 1; b < normals.size(); ++b)
        max_angle = std::max(max_angle, std::acos(std::min(1.0, std::abs(normals[a].normalized().dot(normals[b].normalized())))));
    q["floors"] = floors;
    q["max_angle_between_floors_deg"] = max_angle * 180.0 / M_PI;
    log::info(strf("site: %zu scans, %zu voxels, %zu floors merged", used, pts.size(), floors.size()));
  }
  q["timing_s"] = {{"read_transform_raycast", t_read}, {"voxels", t_voxels}, {"octree_update", t_octree}, {"octree_tree_update", os.tree_update_s},
                   {"centroids", t_centroids}, {"write_pcd", t_pcd}, {"octree_finish_write", t_bt},
                   {"qa", sw.lap()}};
  log::info(strf("timing [s]: read+transform+ray cast %.2f, voxels %.2f, octree counts+update %.2f (tree %.2f), "
                 "centroids %.2f, pcd %.2f, octree finish+write %.2f; octree max %zu nodes, batch %zu cells",
                 t_read, t_voxels, t_octree, os.tree_update_s, t_centroids, t_pcd, t_bt, os.max_nodes,
                 os.max_batch_cells));
  return result;
}

}  // namespace gs::assemble_map
