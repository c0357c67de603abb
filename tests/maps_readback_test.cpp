// The maps handed over load in the libraries the receiving teams use: every
// PCD of WORK/assemble-map/ read back with PCL (the same point count and
// bounds as our own reader), every .bt with OctoMap (the resolution of the
// config, occupied cells inside the map's bounds). Over `make map` of a tiny
// box session written by the test.
#include <gtest/gtest.h>
#include <pcl/common/common.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <octomap/OcTree.h>

#include <fstream>
#include <regex>

#include "io/pcd.hpp"
#include "tests/testing.hpp"

namespace fs = std::filesystem;
using gs::testing::TempDir;

namespace {

TEST(Maps, LoadBackInPclAndOctomap) {
  if (!fs::exists(gs::testing::bin("assemble-map"))) GTEST_SKIP() << "assemble-map is not built";
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 3);
  const fs::path work = dir / "work";
  const std::string cmd = "make --no-print-directory -f " + (gs::testing::source_dir() / "pipeline/groundslam.mk").string() +
                          " map SESSION=" + session.string() + " WORK=" + work.string() +
                          " BIN=" + gs::testing::bin("x").parent_path().string() + " LOG_LEVEL=warn";
  const auto r = gs::testing::run(cmd);
  ASSERT_EQ(r.exit_code, 0) << r.out;

  int pcds = 0, trees = 0;
  Eigen::Vector3f lo = Eigen::Vector3f::Constant(1e30f), hi = -lo;
  for (const auto& e : fs::directory_iterator(work / "assemble-map")) {
    if (e.path().extension() != ".pcd") continue;
    ++pcds;
    const gs::PointCloud ours = gs::io::read_pcd(e.path());
    pcl::PointCloud<pcl::PointXYZ> theirs;
    ASSERT_EQ(pcl::io::loadPCDFile(e.path().string(), theirs), 0) << e.path();
    ASSERT_EQ(theirs.size(), ours.size()) << e.path();
    ASSERT_GT(theirs.size(), 0u) << e.path();
    pcl::PointXYZ mn, mx;
    pcl::getMinMax3D(theirs, mn, mx);
    Eigen::Vector3f our_lo = Eigen::Vector3f::Constant(1e30f), our_hi = -our_lo;
    for (const auto& p : ours.xyz) our_lo = our_lo.cwiseMin(p), our_hi = our_hi.cwiseMax(p);
    EXPECT_LT((mn.getVector3fMap() - our_lo).norm(), 1e-5f) << e.path();
    EXPECT_LT((mx.getVector3fMap() - our_hi).norm(), 1e-5f) << e.path();
    lo = lo.cwiseMin(our_lo), hi = hi.cwiseMax(our_hi);
  }
  EXPECT_GE(pcds, 1) << "no PCD map in " << (work / "assemble-map");

  std::ifstream cfg(work / "assemble-map" / "config.yaml");
  const std::string text((std::istreambuf_iterator<char>(cfg)), std::istreambuf_iterator<char>());
  std::smatch m;
  ASSERT_TRUE(std::regex_search(text, m, std::regex("octree_resolution_m: *([0-9.eE+-]+)"))) << text;
  const double resolution_m = std::stod(m[1].str());
  for (const auto& e : fs::directory_iterator(work / "assemble-map")) {
    if (e.path().extension() != ".bt") continue;
    ++trees;
    octomap::OcTree tree(0.1);
    ASSERT_TRUE(tree.readBinary(e.path().string())) << e.path();
    EXPECT_GT(tree.getNumLeafNodes(), 0u) << e.path();
    EXPECT_NEAR(tree.getResolution(), resolution_m, 1e-9) << e.path();
    // Occupied cells lie where the points are (two cells of slack).
    const double slack = 2 * tree.getResolution();
    for (auto it = tree.begin_leafs(); it != tree.end_leafs(); ++it) {
      if (!tree.isNodeOccupied(*it)) continue;
      const octomap::point3d c = it.getCoordinate();
      EXPECT_TRUE(c.x() > lo.x() - slack && c.x() < hi.x() + slack && c.y() > lo.y() - slack &&
                  c.y() < hi.y() + slack && c.z() > lo.z() - slack && c.z() < hi.z() + slack)
          << e.path() << ": occupied cell at " << c;
    }
  }
  EXPECT_GE(trees, 1) << "no OctoMap in " << (work / "assemble-map");
}

}  // namespace
