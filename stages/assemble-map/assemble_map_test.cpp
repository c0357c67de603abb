// Map assembly pieces: the ground thickness of a synthetic flat floor, the
// rasters, free space along the OctoMap's rays.
#include "stages/assemble-map/assemble_map.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <iterator>
#include <random>
#include <tuple>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/pcd.hpp"
#include "io/trajectory.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"
#include "pipeline/registration.hpp"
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

  // No clutter: the surface is the band's ground (a few centroids in the Gaussian's tails).
  EXPECT_LT(t.clutter_share, 0.01);
  EXPECT_NEAR(t.surface_rms_m, t.rms_m, 0.001);

  // Wheel stops and kerbs within the band (a 0.3 m strip along the floor,
  // 12 cm high) fatten the band's RMS, not the surface's. Their 600 voxel
  // centroids are 1.5 % of the band's (the floor's noise straddles a voxel
  // boundary: two centroids per column).
  std::vector<Eigen::Vector3d> cluttered = pts;
  for (double x = 0; x < 20; x += 0.03)
    for (double y = 0; y < 0.3; y += 0.03) cluttered.emplace_back(x, y, 0.62 + noise(rng));
  const Thickness c = ground_thickness(cluttered, Eigen::Vector3d::UnitZ(), 0.55, 0.2, 0.1);
  EXPECT_GT(c.rms_m, 0.015);
  EXPECT_LT(c.surface_rms_m, 0.01);
  EXPECT_NEAR(c.clutter_share, 0.015, 0.005);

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

// The σ model (SigmaModel): along the normal, the range error at normal
// incidence, the elevation error times the range at grazing incidence.
TEST(AssembleMap, SigmaAlongTheNormal) {
  const SigmaModel m{0.02, 0.1 * M_PI / 180};
  EXPECT_NEAR(m.normal_m(5.0, 1.0), 0.02, 1e-12);
  EXPECT_NEAR(m.normal_m(30.0, 0.0), 30.0 * 0.1 * M_PI / 180, 1e-12);
  // A floor seen from 1.8 m: the farther return has the larger σ.
  auto floor_sigma = [&](double rho) { return m.normal_m(std::hypot(rho, 1.8), 1.8 / std::hypot(rho, 1.8)); };
  EXPECT_LT(floor_sigma(5.0), floor_sigma(10.0));
  EXPECT_LT(floor_sigma(10.0), floor_sigma(20.0));
}

// Range-aware fusion: a ground column keeps its nearest observation (issue
// 18). Floor z = 0 seen at (10, 0) from 2 m away and from 30 m away, the far
// return displaced (as a far, biased one is): once in the same voxel, once
// in the voxel below, in either order of the scans; fusing every return
// keeps both.
TEST(AssembleMap, FusionKeepsTheNearestObservationOfAVoxel) {
  const SigmaModel sigma{0.02, 0.1 * M_PI / 180};
  const std::vector<FloorPlane> floor = {{0, Eigen::Vector3d::UnitZ(), 0.0}};
  const Eigen::Vector3d near_origin(12.0, 0.02, 1.8), far_origin(-20.0, 0.02, 1.8);
  const Eigen::Vector3d near_p(10.02, 0.02, 0.01);
  for (const double far_z : {0.04, -0.04})
    for (const bool near_first : {true, false}) {
      const Eigen::Vector3d far_p(10.02, 0.02, far_z);
      const Eigen::Vector3d wall(10.02, 0.02, 1.0);  // not ground: kept from any range
      MapVoxels fused(0.05, floor, 0.2, sigma, 2.0), every(0.05);
      for (MapVoxels* m : {&fused, &every}) {
        if (near_first) m->add(near_p, near_origin);
        m->add(far_p, far_origin);
        m->add(wall, far_origin);
        if (!near_first) m->add(near_p, near_origin);
      }
      FusionStats st;
      const auto c = fused.centroids(&st);
      ASSERT_EQ(c.size(), 2u) << far_z << " " << near_first;
      EXPECT_NEAR(c[0].z(), 0.01, 1e-6);  // the nearest observation alone
      EXPECT_NEAR(c[1].z(), 1.0, 1e-6);
      EXPECT_EQ(st.ground_points, 2u);
      EXPECT_EQ(st.kept_points, 1u);
      EXPECT_EQ(st.columns, 1u);
      const auto all = every.centroids();
      EXPECT_EQ(all.size(), far_z > 0 ? 2u : 3u);  // every return: the far one too
      EXPECT_NEAR(all[far_z > 0 ? 0 : 1].z(), far_z > 0 ? 0.025 : 0.01, 1e-6);
    }
}

// What a column keeps: σ within √ratio of the best is kept, beyond ratio
// dropped, across voxels of the column; another column keeps its own best.
// Range error negligible, so σ = σ_θ · horizontal distance.
TEST(AssembleMap, FusionKeepsSigmaWithinTheRatio) {
  const SigmaModel sigma{1e-6, 0.1 * M_PI / 180};
  MapVoxels m(0.05, {{0, Eigen::Vector3d::UnitZ(), 0.0}}, 0.2, sigma, 2.0);
  const Eigen::Vector3d p(0.01, 0.01, 0.01), q(1.01, 0.01, 0.01);
  auto from = [](const Eigen::Vector3d& x, double rho) { return Eigen::Vector3d(x.x() + rho, x.y(), 1.8); };
  m.add(p + Eigen::Vector3d(0, 0, -0.03), from(p, 10.0));  // 2.5 × the best σ: dropped (voxel below)
  m.add(p + Eigen::Vector3d(0, 0, 0.02), from(p, 4.8));    // 1.2 ×: kept
  m.add(p, from(p, 4.0));                                  // the best
  m.add(q + Eigen::Vector3d(0, 0, 0.02), from(q, 10.0));   // another column: its best, kept
  FusionStats st;
  const auto c = m.centroids(&st);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_NEAR(c[0].z(), 0.02, 1e-6);  // mean of 0.01 and 0.03
  EXPECT_NEAR(c[1].z(), 0.03, 1e-6);
  EXPECT_EQ(st.ground_points, 4u);
  EXPECT_EQ(st.kept_points, 3u);
  EXPECT_EQ(st.ground_voxels, 3u);
  EXPECT_EQ(st.kept_voxels, 2u);
  EXPECT_EQ(st.columns, 2u);
}

// The bowl metric: 0 on a flat floor; on a floor bent as z = k ρ² (ρ the
// horizontal distance to the path, a line along x) the median within 5 m is
// k·2.5², beyond 20 m (to 30 m) k·25²: the metric is k (25² − 2.5²),
// whatever the plane's offset; NaN without far ground.
TEST(AssembleMap, BowlMetric) {
  std::vector<Eigen::Vector3d> path;
  for (int j = -50; j <= 450; ++j) path.emplace_back(0.1 * j, 0.0, 1.8);
  std::vector<Eigen::Vector3d> flat, bent;
  const double k = 1e-4;
  for (int i = 0; i < 40; ++i)  // on the path's points: ρ = |y|
    for (double x = i, y = -29.995; y < 30; y += 0.01) {
      flat.emplace_back(x, y, 0.3);
      bent.emplace_back(x, y, k * y * y);
    }
  const Bowl f = bowl_metric(flat, Eigen::Vector3d::UnitZ(), 0.3, path, 5.0, 20.0);
  EXPECT_GT(f.near_points, 1000);
  EXPECT_GT(f.far_points, 1000);
  EXPECT_NEAR(f.bowl_m, 0.0, 1e-12);
  for (const double d : {0.0, 0.04}) {
    const Bowl b = bowl_metric(bent, Eigen::Vector3d::UnitZ(), d, path, 5.0, 20.0);
    EXPECT_NEAR(b.bowl_m, k * (25.0 * 25.0 - 2.5 * 2.5), 1e-5) << d;
    EXPECT_NEAR(b.near_median_m, k * 2.5 * 2.5 - d, 1e-5);
  }
  // The dome (the floor bent down) is negative.
  std::vector<Eigen::Vector3d> dome;
  for (const auto& p : bent) dome.emplace_back(p.x(), p.y(), -p.z());
  EXPECT_LT(bowl_metric(dome, Eigen::Vector3d::UnitZ(), 0.0, path, 5.0, 20.0).bowl_m, -0.06);
  // Nothing beyond 20 m: no number.
  std::vector<Eigen::Vector3d> narrow;
  for (const auto& p : flat)
    if (std::abs(p.y()) < 10) narrow.push_back(p);
  const Bowl n = bowl_metric(narrow, Eigen::Vector3d::UnitZ(), 0.3, path, 5.0, 20.0);
  EXPECT_EQ(n.far_points, 0);
  EXPECT_TRUE(std::isnan(n.bowl_m));
}

namespace fs = std::filesystem;

// A work dir for the box session: the truth as the final trajectory, every
// scan a key-frame, floor 0 the first three scans, floor 1 the last three
// (the same physical floor: two parts of the scans), the middle ones on none.
fs::path box_work(const fs::path& dir, const fs::path& session, int scans) {
  const fs::path work = dir;
  fs::create_directories(work / "odometry");
  fs::create_directories(work / "keyframe-export");
  fs::create_directories(work / "associate");
  fs::create_directories(work / "assemble-map");
  const io::Trajectory truth = io::read_tum(session / "ground_truth.tum");
  io::write_tum(work / "odometry" / "trajectory.tum", truth);
  io::Keyframes kfs;
  for (int i = 0; i < scans; ++i) kfs.keyframes.push_back({i, i, truth[size_t(i)].stamp, truth[size_t(i)].T});
  io::write_keyframes(work / "keyframe-export" / "keyframes.json", kfs);
  nlohmann::json floors = {{"floors", nlohmann::json::array()}};
  floors["floors"].push_back({{"id", 0}, {"keyframes", {0, 1, 2}}, {"normal", {0, 0, 1}}, {"height_m", 0.0}});
  floors["floors"].push_back({{"id", 1}, {"keyframes", {scans - 3, scans - 2, scans - 1}}, {"normal", {0, 0, 1}}, {"height_m", 0.0}});
  io::write_artifact(work / "associate" / "floors.json", floors, "groundslam.floors", 1);
  return work;
}

StageContext box_context(const fs::path& session, const fs::path& work, std::optional<int> floor) {
  StageContext ctx{session, work, work / "assemble-map", floor, 2, Qa("assemble-map")};
  // The header run_stage writes.
  ctx.qa.doc().update({{"started_at", "2026-01-01T00:00:00Z"}, {"version_groundslam", "test"}, {"config", nlohmann::json::object()},
                       {"config_file", ""}, {"threads", 2}});
  return ctx;
}

std::string bytes_of(const fs::path& f) {
  std::ifstream in(f, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// Streamed site assembly (issue 19): the site run that assembles its floors in
// the same pass merges the floors' voxel sums and the rest's into the site's.
// It gives the same voxels as every scan summed into one map in memory (a
// session without floors), centroids within float rounding; the same site
// map, bit for bit, as the site run alone (as on Slurm); and each floor
// exactly the map and OctoMap of its own run.
TEST(AssembleMap, StreamedSiteGivesTheSameVoxelsAsInMemory) {
  gs::testing::TempDir dir;
  const int scans = 8;
  const fs::path session = gs::testing::write_box_session(dir / "session", scans);
  const fs::path streamed = box_work(dir / "streamed", session, scans);
  const fs::path apart = box_work(dir / "apart", session, scans);
  AssembleMapConfig config;
  config.octree_scan_stride = 2;
  StageContext one = box_context(session, streamed, std::nullopt);
  const Result r = run(config, one, {0, 1});
  StageContext site = box_context(session, apart, std::nullopt);
  const Result in_memory = run(config, site);
  for (int k : {0, 1}) {
    StageContext f = box_context(session, apart, k);
    run(config, f);
    gs::write_file_atomic(apart / "assemble-map" / strf("floor_%d.qa.json", k), f.qa.doc().dump());
    EXPECT_EQ(bytes_of(streamed / "assemble-map" / strf("floor_%d.pcd", k)),
              bytes_of(apart / "assemble-map" / strf("floor_%d.pcd", k))) << "floor " << k;
    const auto a = nlohmann::json::parse(bytes_of(streamed / "assemble-map" / strf("floor_%d.qa.json", k)));
    EXPECT_EQ(a.at("counts").at("voxels"), f.qa.doc().at("counts").at("voxels"));
    EXPECT_EQ(a.at("counts").at("octree_occupied_leaves"), f.qa.doc().at("counts").at("octree_occupied_leaves"));
    EXPECT_EQ(a.at("counts").at("octree_free_leaves"), f.qa.doc().at("counts").at("octree_free_leaves"));
    EXPECT_DOUBLE_EQ(a.at("quality").at("ground_thickness_m").get<double>(),
                     f.qa.doc().at("quality").at("ground_thickness_m").get<double>());
    EXPECT_EQ(gs::testing::schema_errors(a, "qa.schema.json"), "");
  }
  EXPECT_EQ(r.scans, size_t(scans));
  EXPECT_EQ(r.points, in_memory.points);
  ASSERT_EQ(r.voxels, in_memory.voxels);
  EXPECT_EQ(bytes_of(streamed / "assemble-map" / "map.pcd"), bytes_of(apart / "assemble-map" / "map.pcd"));
  // In memory: no floors, every scan in one map.
  const fs::path whole = box_work(dir / "whole", session, scans);
  io::write_artifact(whole / "associate" / "floors.json", nlohmann::json{{"floors", nlohmann::json::array()}},
                     "groundslam.floors", 1);
  StageContext all = box_context(session, whole, std::nullopt);
  const Result in_one_map = run(config, all);
  EXPECT_EQ(r.voxels, in_one_map.voxels);
  const PointCloud a = io::read_pcd(streamed / "assemble-map" / "map.pcd");
  const PointCloud b = io::read_pcd(whole / "assemble-map" / "map.pcd");
  ASSERT_EQ(a.size(), b.size());
  ASSERT_GT(a.size(), 1000u);
  double max_diff = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    // The same voxel (sorted by voxel in both), the centroid within float rounding of the sums.
    ASSERT_EQ(voxel_key((a.xyz[i].cast<double>() / config.voxel_m).array().floor().cast<int>().matrix()),
              voxel_key((b.xyz[i].cast<double>() / config.voxel_m).array().floor().cast<int>().matrix())) << i;
    max_diff = std::max(max_diff, double((a.xyz[i] - b.xyz[i]).norm()));
  }
  EXPECT_LT(max_diff, 1e-5);
  // The site's OctoMap: the same scans cast, the same tree.
  EXPECT_EQ(one.qa.doc()["counts"]["octree_occupied_leaves"], site.qa.doc()["counts"]["octree_occupied_leaves"]);
  EXPECT_EQ(one.qa.doc()["counts"]["octree_free_leaves"], site.qa.doc()["counts"]["octree_free_leaves"]);
  EXPECT_EQ(bytes_of(streamed / "assemble-map" / "map.bt"), bytes_of(apart / "assemble-map" / "map.bt"));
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
