#include "stages/assemble-map/scan_pass.hpp"

#include <omp.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <exception>

#include "pipeline/log.hpp"
#include "pipeline/qa.hpp"

namespace gs::assemble_map {

namespace {
constexpr int kShards = 16;  // voxel-table shards a part's voxels are split into (parallel sums)

double seconds_since(std::chrono::steady_clock::time_point& t0) {
  const auto t = std::chrono::steady_clock::now();
  const double s = std::chrono::duration<double>(t - t0).count();
  t0 = t;
  return s;
}

// The indices stride-sampled to about `target` of n (as the OctoMap's input always was).
std::vector<size_t> stride_indices(size_t n, int target) {
  std::vector<size_t> out;
  if (n <= size_t(target)) {
    for (size_t i = 0; i < n; ++i) out.push_back(i);
    return out;
  }
  const double step = double(n) / target;
  for (double i = 0; i < double(n); i += step) out.push_back(size_t(i));
  return out;
}

// A point's shard: a hash of its voxel's fusion column (x, y), so a column's
// voxels are summed, and their best σ found, within one shard.
int shard_of(const Eigen::Vector3d& p, double voxel_m, double column_m) {
  const Eigen::Vector2d centre = ((p.head<2>() / voxel_m).array().floor() + 0.5) * voxel_m;
  const Eigen::Vector2i xy = (centre / column_m).array().floor().cast<int>();
  uint64_t h = (uint64_t(uint32_t(xy.x())) << 32) | uint32_t(xy.y());
  h ^= h >> 33, h *= 0xff51afd7ed558ccdull, h ^= h >> 33;
  return int(h >> 60);  // kShards = 16
}
static_assert(kShards == 16, "shard_of takes the hash's top 4 bits");

// One scan of a chunk: its points in the world, bucketed by shard.
struct ScanPoints {
  size_t scan = 0;
  std::vector<Eigen::Vector3d> world;
  std::vector<uint32_t> order;         // point indices, grouped by shard, ascending within one
  std::vector<uint32_t> begin;         // kShards + 1 offsets into order
};

void read_scan(const AssembleMapConfig& config, const io::ScanReader& reader, const io::Trajectory& traj,
               bool sampled, ScanPoints& sp, std::vector<Eigen::Vector3f>* samples) {
  const PointCloud scan = reader.read(sp.scan);
  const Eigen::Isometry3d& T = traj[sp.scan].T;
  sp.world.clear();
  sp.world.reserve(scan.size());
  std::vector<Eigen::Vector3f> kept;  // in range, sensor frame (the OctoMap's samples are taken from these)
  if (sampled) kept.reserve(scan.size());
  const double r0 = config.min_range_m * config.min_range_m, r1 = config.max_range_m * config.max_range_m;
  for (const auto& p : scan.xyz) {
    const Eigen::Vector3d q = p.cast<double>();
    const double r2 = q.squaredNorm();
    if (r2 < r0 || r2 > r1) continue;
    sp.world.push_back(T * q);
    if (sampled) kept.push_back(p);
  }
  if (sampled && samples) {
    samples->clear();
    for (size_t i : stride_indices(kept.size(), config.octree_points_per_scan)) samples->push_back(kept[i]);
  }
  // Counting sort by shard (stable: a shard's points in scan order).
  const double column_m = config.ground_fusion == "nearest" ? config.fusion_column_m : config.voxel_m;
  std::vector<uint8_t> shard(sp.world.size());
  sp.begin.assign(kShards + 1, 0);
  for (size_t i = 0; i < sp.world.size(); ++i) {
    shard[i] = uint8_t(shard_of(sp.world[i], config.voxel_m, column_m));
    ++sp.begin[shard[i] + 1];
  }
  for (int s = 0; s < kShards; ++s) sp.begin[s + 1] += sp.begin[s];
  std::vector<uint32_t> next(sp.begin.begin(), sp.begin.end() - 1);
  sp.order.resize(sp.world.size());
  for (size_t i = 0; i < sp.world.size(); ++i) sp.order[next[shard[i]]++] = uint32_t(i);
}
}  // namespace

void scan_pass(const AssembleMapConfig& config, const io::ScanReader& reader, const io::Trajectory& traj,
               const SigmaModel& sigma, std::vector<MapPart>& parts, OctreeSamples& samples, int threads,
               const std::string& what, PassTiming& timing) {
  const size_t n_scans = traj.size();
  // Which parts take a scan, and whether a tree ray casts it.
  std::vector<std::vector<uint16_t>> takers(n_scans);
  std::vector<char> sampled(n_scans, 0);
  const size_t stride = size_t(config.octree_scan_stride);
  for (size_t k = 0; k < parts.size(); ++k) {
    MapPart& part = parts[k];
    part.octree_scans.clear();
    for (size_t j = 0; j < part.scans.size(); ++j) {
      if (part.has_voxels) takers[part.scans[j]].push_back(uint16_t(k));
      if (part.octree && j % stride == 0) part.octree_scans.push_back(part.scans[j]), sampled[part.scans[j]] = 1;
    }
  }
  std::vector<size_t> todo;
  for (size_t s = 0; s < n_scans; ++s)
    if (!takers[s].empty() || sampled[s]) todo.push_back(s);
  samples.points.assign(n_scans, {});

  // Each part's voxels in kShards tables.
  std::vector<std::vector<MapVoxels>> shards(parts.size());
  for (size_t k = 0; k < parts.size(); ++k)
    for (int s = 0; s < kShards; ++s)
      shards[k].emplace_back(config.voxel_m, parts[k].fusion_planes, config.ground_band_m, sigma,
                             config.fusion_sigma_ratio, config.fusion_column_m);

  Progress progress(what, todo.size());
  const size_t chunk = size_t(std::max(1, threads)) * 4;
  std::vector<ScanPoints> buf(chunk);
  auto t0 = std::chrono::steady_clock::now();
  for (size_t c0 = 0; c0 < todo.size(); c0 += chunk) {
    const int n = int(std::min(chunk, todo.size() - c0));
    std::exception_ptr error;
#pragma omp parallel for schedule(dynamic, 1)
    for (int i = 0; i < n; ++i) {
      try {
        ScanPoints& sp = buf[size_t(i)];
        sp.scan = todo[c0 + size_t(i)];
        read_scan(config, reader, traj, sampled[sp.scan], sp, &samples.points[sp.scan]);
      } catch (...) {
#pragma omp critical(assemble_map_error)
        if (!error) error = std::current_exception();
      }
    }
    if (error) std::rethrow_exception(error);
    timing.read_s += seconds_since(t0);
    // Each shard takes its points of every scan of the chunk, in scan order.
#pragma omp parallel for schedule(dynamic, 1)
    for (int s = 0; s < kShards; ++s)
      for (int i = 0; i < n; ++i) {
        const ScanPoints& sp = buf[size_t(i)];
        const Eigen::Vector3d origin = traj[sp.scan].T.translation();
        for (uint16_t k : takers[sp.scan]) {
          MapVoxels& m = shards[k][size_t(s)];
          for (uint32_t e = sp.begin[size_t(s)]; e < sp.begin[size_t(s) + 1]; ++e) m.add(sp.world[sp.order[e]], origin);
        }
      }
    for (int i = 0; i < n; ++i)
      for (uint16_t k : takers[buf[size_t(i)].scan]) parts[k].points += buf[size_t(i)].world.size();
    timing.voxels_s += seconds_since(t0);
    progress.tick(size_t(n));
  }
  progress.done();
  buf.clear();
  // The parts' voxels, sorted; each shard's table freed once read.
  for (size_t k = 0; k < parts.size(); ++k) {
    std::vector<VoxelSum>& v = parts[k].voxels;
    size_t n = 0;
    for (const MapVoxels& m : shards[k]) n += m.size();
    v.reserve(n);
    for (MapVoxels& m : shards[k]) {
      m.sums(v, parts[k].fusion);
      m = MapVoxels(config.voxel_m);
    }
    merge_sums(v);
  }
  timing.extract_s += seconds_since(t0);
  log::info(strf("%s: the pass's peak RSS %.0f MiB", what.c_str(), peak_rss_mib()));
}

OctreeStats build_octree(const AssembleMapConfig& config, const MapPart& part, const OctreeSamples& samples,
                         const io::Trajectory& traj, const std::filesystem::path& file) {
  Octree tree(config.octree_resolution_m, config.max_ray_m, config.octree_batch_scans);
  // Two stages a batch of scans at a time: one thread casts the next batch's rays while the
  // other counts the current batch into the tree (in scan order: the batches of a serial run),
  // then helps casting; the next batch's scans are taken one at a time by either.
  const std::vector<size_t>& scans = part.octree_scans;
  const size_t batch = size_t(config.octree_batch_scans);
  std::vector<RayKeys> cur(batch), next(batch);
  std::atomic<size_t> taken{0};
  auto cast = [&](size_t b0, std::vector<RayKeys>& keys) {
    std::vector<Eigen::Vector3d> world;
    const size_t end = std::min(scans.size(), b0 + batch);
    for (size_t i; (i = b0 + taken.fetch_add(1)) < end;) {
      const Eigen::Isometry3d& T = traj[scans[i]].T;
      world.clear();
      for (const Eigen::Vector3f& p : samples.points[scans[i]]) world.push_back(T * p.cast<double>());
      tree.ray_keys(world, T.translation(), keys[i - b0]);
    }
  };
  auto t0 = std::chrono::steady_clock::now();
  double ray_s = 0, add_s = 0;
  cast(0, cur);
  ray_s += seconds_since(t0);
  for (size_t b0 = 0; b0 < scans.size(); b0 += batch) {
    double cast_s = 0, count_s = 0;
    taken = 0;
#pragma omp parallel sections num_threads(std::min(2, omp_get_max_threads()))
    {
#pragma omp section
      {
        auto t = std::chrono::steady_clock::now();
        cast(b0 + batch, next);
        cast_s = seconds_since(t);
      }
#pragma omp section
      {
        auto t = std::chrono::steady_clock::now();
        tree.add_batch(cur, std::min(scans.size(), b0 + batch) - b0);
        count_s = seconds_since(t);
        cast(b0 + batch, next);
      }
    }
    ray_s += cast_s, add_s += count_s;
    std::swap(cur, next);
  }
  cur.clear(), next.clear();
  t0 = std::chrono::steady_clock::now();
  OctreeStats st = tree.finish_and_write(file);
  st.ray_s = ray_s;
  st.add_s = add_s;
  st.finish_s = seconds_since(t0);
  log::info(strf("%s: OctoMap of %zu scans: ray casting %.2f s, counts+tree %.2f s (tree %.2f s), finish+write %.2f s; "
                 "%zu nodes at most, peak RSS %.0f MiB",
                 part.name.c_str(), part.octree_scans.size(), ray_s, add_s, st.tree_update_s, st.finish_s, st.max_nodes,
                 peak_rss_mib()));
  return st;
}

}  // namespace gs::assemble_map
