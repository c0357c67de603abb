// The OctoMap of assemble-map's Octree against OctoMap's own insertion:
// insertPointCloud(discretize = true, maxrange) of the same scans, one at a
// time, gives every cell the same state (a .bt keeps states, not log-odds).
#include "stages/assemble-map/octree.hpp"

#include <gtest/gtest.h>
#include <octomap/OcTree.h>

#include <random>

#include "tests/testing.hpp"

namespace gs::assemble_map {
namespace {

// A box room (walls, floor, ceiling) seen from `origin`, with points beyond
// the room through a gap.
std::vector<Eigen::Vector3d> room_scan(const Eigen::Vector3d& origin, std::mt19937& rng) {
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::normal_distribution<double> noise(0.0, 0.02);
  std::vector<Eigen::Vector3d> pts;
  for (int i = 0; i < 6000; ++i) {
    Eigen::Vector3d d(unit(rng), unit(rng), 0.4 * unit(rng));
    d.normalize();
    // Walls at x = ±9 and y = ±6, floor at z = -1.5, ceiling at z = 2; the wall x = +9 has a
    // gap (|y| < 1) to a far wall at x = 25.
    double t = 1e9;
    for (int a = 0; a < 3; ++a) {
      const double lo = a == 0 ? -9 : a == 1 ? -6 : -1.5, hi = a == 0 ? 9 : a == 1 ? 6 : 2;
      if (d[a] > 1e-9) t = std::min(t, (hi - origin[a]) / d[a]);
      if (d[a] < -1e-9) t = std::min(t, (lo - origin[a]) / d[a]);
    }
    Eigen::Vector3d p = origin + t * d;
    if (p.x() > 8.99 && std::abs(p.y()) < 1.0) p = origin + (25.0 - origin.x()) / d.x() * d;
    pts.push_back(p + Eigen::Vector3d(noise(rng), noise(rng), noise(rng)));
  }
  return pts;
}

TEST(AssembleMapOctree, SameCellsAsOctomapsDiscretizedInsertion) {
  gs::testing::TempDir dir;
  std::mt19937 rng(7);
  // Every ray within max_ray_m: a cut ray's end is o + (e − o)·max/d here and
  // o + max·(e − o)/|e − o| in OctoMap, which round apart, and a ray's cells
  // near a cell corner follow its end's last bits (OctreeCutsLongRays: the cut).
  const double res = 0.1, max_ray = 40.0;
  Octree ours(res, max_ray, 1);
  octomap::OcTree ref(res);
  const std::vector<Eigen::Vector3d> origins = {{0, 0, 0}, {2.3, 1.1, 0.2}, {-4.1, -2.0, -0.3}, {6.0, 0.4, 0.1}};
  for (const Eigen::Vector3d& o : origins) {
    const std::vector<Eigen::Vector3d> pts = room_scan(o, rng);
    ours.insert(pts, o);
    octomap::Pointcloud cloud;
    for (const auto& p : pts) cloud.push_back(float(p.x()), float(p.y()), float(p.z()));
    ref.insertPointCloud(cloud, octomap::point3d(float(o.x()), float(o.y()), float(o.z())), max_ray, false, true);
  }
  const OctreeStats s = ours.finish_and_write(dir / "ours.bt");
  octomap::OcTree mine(res);
  ASSERT_TRUE(mine.readBinary((dir / "ours.bt").string()));
  ref.updateInnerOccupancy();
  ref.prune();
  size_t ref_occupied = 0, ref_free = 0;
  // Each tree's leaves looked up in the other (a pruned leaf's cells all share its value).
  for (int pass = 0; pass < 2; ++pass) {
    octomap::OcTree& a = pass == 0 ? ref : mine;
    octomap::OcTree& b = pass == 0 ? mine : ref;
    for (auto it = a.begin_leafs(), end = a.end_leafs(); it != end; ++it) {
      const octomap::OcTreeNode* n = b.search(it.getKey());
      ASSERT_NE(n, nullptr) << it.getCoordinate();
      EXPECT_EQ(a.isNodeOccupied(*it), b.isNodeOccupied(n)) << it.getCoordinate();
      if (pass == 0) ++(a.isNodeOccupied(*it) ? ref_occupied : ref_free);
    }
  }
  EXPECT_EQ(s.occupied_leaves, ref_occupied);
  EXPECT_EQ(s.free_leaves, ref_free);
  EXPECT_GT(ref_occupied, 1000u);
  EXPECT_GT(ref_free, 10000u);
}

// The cell codes survive the whole key range (a key's bits above the lowest 3
// in Morton order, then the cell in its block): cells at the tree's corners
// and either side of its centre are where OctoMap puts them.
TEST(AssembleMapOctree, CellsAtTheKeyRangesEnds) {
  gs::testing::TempDir dir;
  const double res = 0.1;
  Octree tree(res, 1e4, 1);
  const double edge = 32768 * res - 0.5 * res;  // the outermost cells' centres
  const std::vector<Eigen::Vector3d> ends = {{edge - 0.01, 0.05, 0.05}, {-edge + 0.01, 0.05, 0.05},
                                             {0.05, edge - 0.01, -edge + 0.01}, {-0.05, -0.05, -0.05}};
  tree.insert(ends, Eigen::Vector3d(0.05, 0.05, 0.05));
  tree.finish_and_write(dir / "t.bt");
  for (const auto& p : ends) EXPECT_EQ(octree_state(dir / "t.bt", p), 1) << p.transpose();
  EXPECT_EQ(octree_state(dir / "t.bt", {1000.05, 0.05, 0.05}), 0);  // on the first ray: free
}

}  // namespace
}  // namespace gs::assemble_map
