// Loop closure: candidates never across floors; verification accepts a true
// loop and rejects two look-alike floors; the stage on a synthetic revisit.
#include "stages/loop-close/loop_close.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/pcd.hpp"
#include "io/trajectory.hpp"
#include "tests/testing.hpp"

namespace gs::loop_close {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

Eigen::Isometry3d pose(double x, double y, double z, double yaw) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(x, y, z);
  return T;
}

// One garage level (world frame, floor at z = level_z): floor, ceiling 3 m up,
// walls of a 60 × 24 m room, irregular pillars and boxes; 0.1 m grid.
std::vector<Eigen::Vector3d> level(double level_z) {
  std::vector<Eigen::Vector3d> p;
  const double s = 0.1;
  for (double x = -10; x <= 50; x += s)
    for (double y = -12; y <= 12; y += s) {
      p.emplace_back(x, y, level_z);
      if (std::fmod(x + 100, 0.3) < s && std::fmod(y + 100, 0.3) < s) p.emplace_back(x, y, level_z + 3.0);
    }
  for (double z = level_z; z <= level_z + 3.0; z += s) {
    for (double x = -10; x <= 50; x += s) p.emplace_back(x, -12, z), p.emplace_back(x, 12, z);
    for (double y = -12; y <= 12; y += s) p.emplace_back(-10, y, z), p.emplace_back(50, y, z);
    const double pillars[][2] = {{3, 4}, {9, -5}, {17, 6}, {24, -3}, {31, 7}, {38, -6}, {44, 2}, {-4, -7}};
    for (const auto& c : pillars)
      for (double a = 0; a < 2 * M_PI; a += 0.15) p.emplace_back(c[0] + 0.4 * std::cos(a), c[1] + 0.4 * std::sin(a), z);
  }
  // Boxes (parked cars) at the floor, each different.
  for (int b = 0; b < 8; ++b) {
    const double cx = -6 + 7 * b, cy = (b % 2 ? 8.5 : -8.5), lx = 2 + 0.3 * b, ly = 1.8, h = 1.2 + 0.1 * b;
    for (double x = cx; x <= cx + lx; x += s)
      for (double y = cy; y <= cy + ly; y += s) p.emplace_back(x, y, level_z + h);
    for (double z = level_z; z <= level_z + h; z += s) {
      for (double x = cx; x <= cx + lx; x += s) p.emplace_back(x, cy, z), p.emplace_back(x, cy + ly, z);
      for (double y = cy; y <= cy + ly; y += s) p.emplace_back(cx, y, z), p.emplace_back(cx + lx, y, z);
    }
  }
  return p;
}

// The local map of a key-frame: scene points within 20 m, in its frame.
std::vector<Eigen::Vector3d> local_map(const std::vector<Eigen::Vector3d>& scene, const Eigen::Isometry3d& T_world_kf) {
  std::vector<Eigen::Vector3d> out;
  const Eigen::Isometry3d inv = T_world_kf.inverse();
  for (const auto& p : scene)
    if ((p - T_world_kf.translation()).head<2>().norm() < 20.0) out.push_back(inv * p);
  return voxel_downsample(out, 0.25);
}

TEST(LoopClose, CandidatesNeverAcrossFloors) {
  // Floor 0: out along x and back. Floor 1: the same path 3 m up, but the
  // estimate has collapsed it onto floor 0's height: only the floor ids differ.
  std::vector<Eigen::Isometry3d> T;
  std::vector<int> floor_of;
  for (int f = 0; f < 2; ++f)
    for (int k = 0; k < 40; ++k) {
      const double x = k < 20 ? 2.0 * k : 2.0 * (39 - k);
      T.push_back(pose(x, k < 20 ? 0.0 : 1.0, 1.8, 0));
      floor_of.push_back(f);
    }
  floor_of[79] = -1;  // a ramp key-frame: no floor, never a loop
  std::vector<pose_graph::RelativeEdge> edges;
  for (size_t k = 0; k + 1 < T.size(); ++k) {
    pose_graph::RelativeEdge e{int(k), int(k + 1), T[k].inverse() * T[k + 1], Matrix6d::Identity() * 1e-4};
    edges.push_back(e);
  }
  LoopCloseConfig c;
  const auto cands = find_candidates(T, edges, floor_of, c);
  ASSERT_FALSE(cands.empty());
  bool floor0 = false, floor1 = false;
  for (const Candidate& k : cands) {
    EXPECT_EQ(floor_of[size_t(k.from)], floor_of[size_t(k.to)]) << k.from << "->" << k.to;
    EXPECT_GE(floor_of[size_t(k.from)], 0);
    EXPECT_GE(k.path_separation_m, c.min_path_separation_m);
    EXPECT_LE(k.distance_m, k.radius_m);
    floor0 |= k.floor == 0;
    floor1 |= k.floor == 1;
  }
  EXPECT_TRUE(floor0 && floor1);
}

TEST(LoopClose, VerificationAcceptsATrueLoop) {
  const auto scene = level(0.0);
  const Eigen::Isometry3d A = pose(5.0, 0.0, 1.8, 0.0), B = pose(6.0, 1.0, 1.8, 0.15);
  const Eigen::Isometry3d truth = A.inverse() * B;
  const Eigen::Isometry3d guess = truth * pose(0.6, -0.4, 0.05, 0.04);
  LoopCloseConfig c;
  const Verification v = verify_candidate(local_map(scene, A), local_map(scene, B), guess, 4.0, c);
  EXPECT_TRUE(v.accepted) << v.reason << " fitness " << v.fitness << " overlap " << v.overlap;
  const Eigen::Isometry3d D = truth.inverse() * v.T_from_to;
  EXPECT_LT(D.translation().norm(), 0.05);
  EXPECT_LT(rotation_angle(D.linear()), 0.2 * M_PI / 180);
  EXPECT_TRUE(v.cov.allFinite());
}

TEST(LoopClose, VerificationRejectsTwoLevelsOfTheSameLayout) {
  // Levels 3 m apart, identical layouts: in their own frames the two local
  // maps look the same, and ICP pulls the graph's guess (3 m apart) onto the
  // wrong level. The correction exceeds the search radius: rejected.
  const Eigen::Isometry3d A = pose(5.0, 0.0, 1.8, 0.0), B = pose(5.3, 0.2, 5.0, 0.05);
  const std::vector<Eigen::Vector3d> map_a = local_map(level(0.0), A), map_b = local_map(level(3.2), B);
  LoopCloseConfig c;
  const Verification v = verify_candidate(map_a, map_b, A.inverse() * B, 2.0, c);
  EXPECT_FALSE(v.accepted) << v.reason;
  std::printf("two levels: %s\n", v.reason.c_str());
}

TEST(LoopClose, ParallelAndSerialVerificationAcceptTheSameLoops) {
  // Out along y = 0 and back along y = 1.5 with drift; candidates from the
  // estimate, and pairs too far apart to overlap, so that some are accepted
  // and some rejected.
  const auto scene = level(0.0);
  std::vector<Eigen::Isometry3d> truth, est;
  std::vector<std::vector<Eigen::Vector3d>> maps;
  for (int k = 0; k < 40; ++k) {
    const double x = k < 20 ? 2.0 * k : 2.0 * (39 - k);
    truth.push_back(pose(x, k < 20 ? 0.0 : 1.5, 1.8, k < 20 ? 0.0 : M_PI));
    est.push_back(truth.back() * pose(0.02 * k, 0, 0, 0.001 * k));
    maps.push_back(local_map(scene, truth.back()));
  }
  std::vector<Candidate> cands;
  for (int j = 21; j < 40; j += 6) cands.push_back({39 - j, j, 0, 0.0, 4.0, 40.0});
  for (int i = 0; i < 2; ++i) cands.push_back({i, 19 - i, 0, 0.0, 4.0, 40.0});  // 32-38 m apart
  const auto map_of = [&](int k) { return maps[size_t(k)]; };
  const LoopCloseConfig c;
  const std::vector<Verification> serial = verify_candidates(cands, est, map_of, c, 1);
  const std::vector<Verification> parallel = verify_candidates(cands, est, map_of, c, 3);
  ASSERT_EQ(serial.size(), cands.size());
  ASSERT_EQ(parallel.size(), cands.size());
  int accepted = 0;
  for (size_t k = 0; k < cands.size(); ++k) {
    EXPECT_EQ(serial[k].accepted, parallel[k].accepted) << k;
    EXPECT_EQ(serial[k].reason, parallel[k].reason) << k;
    EXPECT_EQ(serial[k].iterations, parallel[k].iterations) << k;
    // Bit for bit: the registration sums in fixed chunks, in order.
    EXPECT_EQ(serial[k].fitness, parallel[k].fitness) << k;
    EXPECT_EQ(serial[k].overlap, parallel[k].overlap) << k;
    EXPECT_TRUE(serial[k].T_from_to.matrix() == parallel[k].T_from_to.matrix()) << k;
    accepted += serial[k].accepted;
  }
  std::printf("parallel vs serial: %zu candidates, %d accepted by both\n", cands.size(), accepted);
  EXPECT_GT(accepted, 0);
  EXPECT_LT(accepted, int(cands.size()));
}

TEST(LoopClose, StageOnARevisitWritesEveryCandidate) {
  gs::testing::TempDir dir;
  const fs::path work = dir.path();
  const auto scene = level(0.0);
  // Out along y = 0 and back along y = 1.5: 2 m per key-frame; drift along x grows.
  std::vector<Eigen::Isometry3d> truth, est;
  for (int k = 0; k < 40; ++k) {
    const double x = k < 20 ? 2.0 * k : 2.0 * (39 - k);
    truth.push_back(pose(x, k < 20 ? 0.0 : 1.5, 1.8, k < 20 ? 0.0 : M_PI));
    est.push_back(truth.back() * pose(0.02 * k, 0, 0, 0.001 * k));
  }
  io::Keyframes kfs;
  io::Trajectory odom;
  fs::create_directories(work / "keyframe-export");
  for (int k = 0; k < 40; ++k) {
    kfs.keyframes.push_back({k, k, 0.5 * k, est[size_t(k)]});
    odom.push_back({0.5 * k, est[size_t(k)]});
    PointCloud cloud;
    for (const auto& p : local_map(scene, truth[size_t(k)])) cloud.xyz.push_back(p.cast<float>());
    io::write_pcd(io::local_map_path(work / "keyframe-export", k), cloud);
  }
  pose_graph::Graph g;
  g.T_world_kf = est;
  for (int k = 0; k + 1 < 40; ++k) {
    Matrix6d cov = Matrix6d::Zero();
    cov.diagonal() << 1e-6, 1e-6, 1e-5, 1e-4, 1e-4, 1e-4;
    const io::KeyframeEdge e{k, k + 1, est[size_t(k)].inverse() * est[size_t(k + 1)], cov};
    kfs.edges.push_back(e);
    g.odometry.push_back({e.from, e.to, e.T_from_to, e.cov});
  }
  io::write_keyframes(work / "keyframe-export" / "keyframes.json", kfs);
  fs::create_directories(work / "odometry");
  io::write_tum(work / "odometry" / "trajectory.tum", odom);
  fs::create_directories(work / "optimize");
  json opt = {{"ground", true}, {"fixed_keyframe", 0}, {"keyframes", json::array()}, {"landmarks", json::array()},
              {"solver", json::object()}, {"residuals", json::object()}, {"graph", pose_graph::graph_to_json(g)}};
  for (int k = 0; k < 40; ++k)
    opt["keyframes"].push_back({{"id", k}, {"scan", k}, {"stamp", 0.5 * k},
                                {"T_world_kf", pose_graph::pose_json(est[size_t(k)])},
                                {"T_world_kf_odometry", pose_graph::pose_json(est[size_t(k)])},
                                {"correction_translation_m", 0.0}, {"correction_rotation_deg", 0.0}});
  io::write_artifact(work / "optimize" / "keyframes_optimized.json", opt, "groundslam.keyframes_optimized", 1);
  io::write_tum(work / "optimize" / "trajectory.tum", odom);
  json ids = json::array();
  for (int k = 0; k < 40; ++k) ids.push_back(k);
  fs::create_directories(work / "associate");
  io::write_artifact(work / "associate" / "floors.json",
                     {{"up_world", {0, 0, 1}}, {"floors", json::array({{{"id", 0}, {"height_m", 0.0}, {"normal", {0, 0, 1}},
                                                                         {"landmarks", {0}}, {"keyframes", ids}}})},
                      {"non_floor_landmarks", json::array()}},
                     "groundslam.floors", 1);

  StageContext ctx{{}, work, work / "loop-close", std::nullopt, 1, Qa("loop-close")};
  fs::create_directories(ctx.out);
  const LoopCloseConfig on;
  const Result r = run(on, ctx);
  std::printf("revisit: %zu candidates, %d accepted\n", r.candidates.size(), r.accepted);
  ASSERT_FALSE(r.candidates.empty());
  EXPECT_GT(r.accepted, 0);
  EXPECT_TRUE(r.reoptimized);
  const json loops = io::read_artifact(ctx.out / "loops.json", "groundslam.loops", 1);
  EXPECT_EQ(gs::testing::schema_errors(loops, "loops.schema.json"), "");
  EXPECT_EQ(loops["candidates"].size(), r.candidates.size());
  const json graph = io::read_artifact(ctx.out / "keyframes_optimized.json", "groundslam.keyframes_optimized", 1);
  EXPECT_EQ(gs::testing::schema_errors(graph, "keyframes_optimized.schema.json"), "");
  const io::Trajectory out = io::read_tum(ctx.out / "trajectory.tum");
  ASSERT_EQ(out.size(), 40u);
  // The loops pull the returning key-frames back towards the truth.
  double before = 0, after = 0;
  for (int k = 30; k < 40; ++k) {
    before += (est[size_t(k)].translation() - truth[size_t(k)].translation()).norm();
    after += (out[size_t(k)].T.translation() - truth[size_t(k)].translation()).norm();
  }
  EXPECT_LT(after, 0.5 * before);
  EXPECT_EQ(ctx.qa.quality()["verification"]["parallel_candidates"], 1);
  EXPECT_GE(ctx.qa.quality()["verification"]["wall_s"].get<double>(), 0.0);

  // On two threads (two candidates at once): the same candidates, decisions
  // and registrations, bit for bit; the joint solve (Ceres on two threads)
  // to floating-point noise.
  StageContext two{{}, work, work / "loop-close-2", std::nullopt, 2, Qa("loop-close")};
  fs::create_directories(two.out);
  run(on, two);
  EXPECT_EQ(two.qa.quality()["verification"]["parallel_candidates"], 2);
  json loops2 = io::read_artifact(two.out / "loops.json", "groundslam.loops", 1);
  json loops1 = loops;
  for (json* l : {&loops1, &loops2})
    for (json& c : (*l)["candidates"]) c.erase("chi2_after"), c.erase("weight_after");
  EXPECT_TRUE(loops1 == loops2);
  const io::Trajectory out2 = io::read_tum(two.out / "trajectory.tum");
  ASSERT_EQ(out2.size(), out.size());
  for (size_t s = 0; s < out.size(); ++s) EXPECT_LT((out2[s].T.matrix() - out[s].T.matrix()).norm(), 1e-9) << s;

  // Switched off: optimize's trajectory, a note, no candidates.
  StageContext off{{}, work, work / "loop-close", std::nullopt, 1, Qa("loop-close")};
  LoopCloseConfig c;
  c.enabled = false;
  run(c, off);
  EXPECT_FALSE(off.qa.doc()["warnings"].empty());
  const json none = io::read_artifact(off.out / "loops.json", "groundslam.loops", 1);
  EXPECT_EQ(gs::testing::schema_errors(none, "loops.schema.json"), "");
  EXPECT_TRUE(none["candidates"].empty());
}

}  // namespace
}  // namespace gs::loop_close
