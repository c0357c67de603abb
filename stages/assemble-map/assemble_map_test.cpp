// Map assembly pieces: the ground thickness of a synthetic flat floor, the
// rasters, free space along the OctoMap's rays.
#include "stages/assemble-map/assemble_map.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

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

TEST(AssembleMap, VoxelCentroids) {
  VoxelCentroids v(1.0);
  v.add({0.2, 0.2, 0.2});
  v.add({0.4, 0.4, 0.4});
  v.add({1.5, 0.0, 0.0});
  ASSERT_EQ(v.size(), 2u);
  const auto c = v.centroids();
  EXPECT_NEAR(c[0].x(), 0.3, 1e-12);
}

}  // namespace
}  // namespace gs::assemble_map
