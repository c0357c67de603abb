// Map assembly pieces: the ground thickness of a synthetic flat floor, the
// rasters, free space along the OctoMap's rays.
#include "stages/assemble-map/assemble_map.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <tuple>

#include "tests/testing.hpp"

namespace gs::assemble_map {
namespace {

TEST(AssembleMap, ThicknessOfAFlatFloor) {
  std::mt19937 rng(1);
  std::normal_distribution<double> noise(0.0, 0.01);
  std::vector<Eigen::Vector3d> pts;
  for (double x = 0; x < 20; x += 0.03)
    for (double y = 0; y < 10; y += 0.03) pts.emplace_back(x, y, 0.5 + noise(rng));
  for (double z = 0.5; z < 3.0; z += 0.03) pts.emplace_back(5.0, 5.0, z);  // a pillar: not ground
  // The floor's plane a little off (as an optimized landmark may be): z = 0.55.
  const Thickness t = ground_thickness(pts, Eigen::Vector3d::UnitZ(), 0.55, 0.2, 0.1);
  EXPECT_GT(t.points, 15000);
  // 0.1 m voxel centroids of ~11 points each: σ / √11 ≈ 3 mm.
  EXPECT_LT(t.rms_m, 0.01);
  EXPECT_NEAR(t.offset_m, 0.5, 0.005);
  EXPECT_GT(t.normal.z(), 0.9999);

  // A bowl (the drift the paper's Fig. 1a shows) is thicker.
  std::vector<Eigen::Vector3d> bowl;
  for (const auto& p : pts) bowl.emplace_back(p.x(), p.y(), p.z() + 0.002 * std::pow(p.x() - 10, 2));
  EXPECT_GT(ground_thickness(bowl, Eigen::Vector3d::UnitZ(), 0.55, 0.3, 0.1).rms_m, 0.02);
}

TEST(AssembleMap, Rasters) {
  std::vector<Eigen::Vector3d> pts = {{0, 0, 1}, {1, 0, 2}, {0.1, 0.1, 3}, {2, 1, 0}};
  const auto top = raster_top(pts, 0.5, 100);
  EXPECT_EQ(top["name"], "top");
  EXPECT_EQ(top["width"].get<int>(), 5);  // cells [0, 0.5) ... [2, 2.5)
  EXPECT_EQ(top["height"].get<int>(), 3);
  ASSERT_EQ(top["values"].size(), 15u);
  EXPECT_DOUBLE_EQ(top["values"][0].get<double>(), 3.0);  // max z of the two points in cell (0, 0)
  EXPECT_TRUE(top["values"][1].is_null());
  const auto side = raster_side(pts, 0.5, 2);  // the cell grows so the larger side is at most 2 cells
  EXPECT_LE(std::max(side["width"].get<int>(), side["height"].get<int>()), 3);
}

TEST(AssembleMap, OctreeHasFreeCellsAlongRays) {
  gs::testing::TempDir dir;
  std::vector<Eigen::Vector3d> wall;
  for (double y = -2; y <= 2; y += 0.05)
    for (double z = -1; z <= 1; z += 0.05) wall.emplace_back(5.0, y, z);
  Octree tree(0.1, 30.0);
  tree.insert(wall, Eigen::Vector3d::Zero());
  const OctreeStats s = tree.finish_and_write(dir / "t.bt");
  EXPECT_GT(s.occupied_leaves, 100u);
  EXPECT_GT(s.free_leaves, 100u);
  EXPECT_EQ(octree_state(dir / "t.bt", {5.02, 0.01, 0.01}), 1);   // the wall
  EXPECT_EQ(octree_state(dir / "t.bt", {2.5, 0.01, 0.01}), 0);    // along the rays: free
  EXPECT_EQ(octree_state(dir / "t.bt", {8.0, 0.01, 0.01}), -1);   // behind the wall: unknown
}

// Batched insertion (one tree update per cell for several scans) gives the
// same map as one update per scan when no cell is both hit and missed near
// the clamping bounds: two views of a wall.
TEST(AssembleMap, OctreeBatchedEqualsPerScan) {
  gs::testing::TempDir dir;
  std::vector<Eigen::Vector3d> wall;
  for (double y = -3; y <= 3; y += 0.04)
    for (double z = -1; z <= 1; z += 0.04) wall.emplace_back(6.0, y, z);
  const std::vector<Eigen::Vector3d> origins = {{0, 0, 0}, {1.0, 1.0, 0.2}, {0.5, -1.0, -0.1}};
  OctreeStats st[2];
  for (int b = 0; b < 2; ++b) {
    Octree tree(0.1, 30.0, b == 0 ? 1 : 3);
    for (const auto& o : origins) tree.insert(wall, o);
    st[b] = tree.finish_and_write(dir / (b == 0 ? "a.bt" : "b.bt"));
  }
  EXPECT_EQ(st[0].occupied_leaves, st[1].occupied_leaves);
  EXPECT_EQ(st[0].free_leaves, st[1].free_leaves);
  EXPECT_GT(st[0].rays, 1000u);
  for (double x = -0.45; x < 8; x += 0.5)
    for (double y = -2.95; y < 3; y += 0.5) {
      const Eigen::Vector3d p(x, y, 0.05);
      EXPECT_EQ(octree_state(dir / "a.bt", p), octree_state(dir / "b.bt", p)) << p.transpose();
    }
}

// Rays longer than max_ray_m are cut: free up to the cut, the end not occupied.
TEST(AssembleMap, OctreeCutsLongRays) {
  gs::testing::TempDir dir;
  std::vector<Eigen::Vector3d> far;
  for (double y = -1; y <= 1; y += 0.05) far.emplace_back(12.0, y, 0.0);
  Octree tree(0.1, 5.0);
  tree.insert(far, Eigen::Vector3d::Zero());
  const OctreeStats s = tree.finish_and_write(dir / "t.bt");
  EXPECT_EQ(s.occupied_leaves, 0u);
  EXPECT_EQ(octree_state(dir / "t.bt", {4.0, 0.01, 0.01}), 0);
  EXPECT_EQ(octree_state(dir / "t.bt", {7.0, 0.01, 0.01}), -1);
  EXPECT_EQ(octree_state(dir / "t.bt", {12.02, 0.01, 0.01}), -1);
}

TEST(AssembleMap, FlatTable) {
  FlatTable<int> t;
  for (uint64_t k = 0; k < 10000; ++k) t[k * 7919] += int(k);
  for (uint64_t k = 0; k < 10000; ++k) t[k * 7919] += 1;
  EXPECT_EQ(t.size(), 10000u);
  ASSERT_NE(t.find(42 * 7919), nullptr);
  EXPECT_EQ(*t.find(42 * 7919), 43);
  EXPECT_EQ(t.find(3), nullptr);
  EXPECT_FALSE(t.insert(7919));
  EXPECT_TRUE(t.insert(3));
  t.clear();
  EXPECT_EQ(t.size(), 0u);
  EXPECT_EQ(t.find(7919), nullptr);
}

TEST(AssembleMap, VoxelCentroids) {
  VoxelCentroids v(1.0);
  v.add({0.2, 0.2, 0.2});
  v.add({0.4, 0.4, 0.4});
  v.add({1.5, 0.0, 0.0});
  ASSERT_EQ(v.size(), 2u);
  const auto c = v.centroids();
  EXPECT_NEAR(c[0].x(), 0.3, 1e-7);  // float sums within the voxel: ~1e-8 of the voxel
  // Sorted by voxel, whatever the hash order.
  VoxelCentroids w(0.1);
  std::mt19937 rng(2);
  std::uniform_real_distribution<double> u(-5, 5);
  for (int i = 0; i < 20000; ++i) w.add({u(rng), u(rng), u(rng)});
  const auto d = w.centroids();
  ASSERT_EQ(d.size(), w.size());
  for (size_t i = 1; i < d.size(); ++i) {
    const Eigen::Vector3i a = (d[i - 1] / 0.1).array().floor().cast<int>(), b = (d[i] / 0.1).array().floor().cast<int>();
    ASSERT_TRUE(std::tie(a.x(), a.y(), a.z()) < std::tie(b.x(), b.y(), b.z())) << i;
  }
}

}  // namespace
}  // namespace gs::assemble_map

// The Fig. 1 raster: a floor bent up at its far edge shows positive cells there.
TEST(Rasters, GroundResidualShowsTheBend) {
  std::vector<Eigen::Vector3d> pts;
  for (double x = 0; x < 20; x += 0.1)
    for (double y = 0; y < 5; y += 0.1) pts.emplace_back(x, y, x > 15 ? 0.05 : 0.0);
  const auto r = gs::assemble_map::raster_ground_residual(pts, Eigen::Vector3d::UnitZ(), 0.0, 0.2, 1.0, 100);
  EXPECT_EQ(r["kind"], "ground_residual");
  const int W = r["width"];
  EXPECT_NEAR(r["values"][0].get<double>(), 0.0, 1e-9);
  EXPECT_NEAR(r["values"][W - 1].get<double>(), 0.05, 1e-9);
}
