// The optimize stage on a synthetic work dir: a level drive whose odometry
// climbs (a pitch bias per edge), every key-frame observing the floor.
#include "stages/optimize/optimize.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/tilt_check.hpp"
#include "io/trajectory.hpp"
#include "stages/associate/associate.hpp"
#include "tests/testing.hpp"

namespace gs::optimize {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

Eigen::Isometry3d pose(double x, double y, double z, double yaw) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(x, y, z);
  return T;
}

struct Fixture {
  std::vector<Eigen::Isometry3d> truth_scans;  // two scans per key-frame
  int keyframes = 0;
};

// WORK/{odometry,keyframe-export,ground-fit,associate}/ for n key-frames.
Fixture write_work(const fs::path& work, int n, bool with_ground) {
  Fixture f;
  f.keyframes = n;
  for (int s = 0; s < 2 * n; ++s) f.truth_scans.push_back(pose(1.0 * s, 0.0, 1.8, 0.02 * s));
  const Vector6d bias = (Vector6d() << 0, 0.002, 0, 0, 0, 0).finished();  // pitch per scan: climbs
  io::Trajectory odom;
  Eigen::Isometry3d T = f.truth_scans[0];
  for (int s = 0; s < 2 * n; ++s) {
    if (s > 0) T = T * (f.truth_scans[size_t(s - 1)].inverse() * f.truth_scans[size_t(s)] * se3_exp(bias));
    odom.push_back({0.1 * s, T});
  }
  fs::create_directories(work / "odometry");
  io::write_tum(work / "odometry" / "trajectory.tum", odom);

  io::Keyframes kfs;
  for (int k = 0; k < n; ++k) kfs.keyframes.push_back({k, 2 * k, 0.2 * k, odom[size_t(2 * k)].T});
  for (int k = 0; k + 1 < n; ++k) {
    io::KeyframeEdge e;
    e.from = k;
    e.to = k + 1;
    e.T_from_to = kfs.keyframes[size_t(k)].T_world_kf.inverse() * kfs.keyframes[size_t(k + 1)].T_world_kf;
    e.cov = Matrix6d::Zero();
    e.cov.diagonal() << 1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e-4;
    kfs.edges.push_back(e);
  }
  fs::create_directories(work / "keyframe-export");
  io::write_keyframes(work / "keyframe-export" / "keyframes.json", kfs);
  if (!with_ground) return f;

  json planes = {{"frame", "keyframe LiDAR"}, {"keyframes", json::array()}};
  json ids = json::array();
  Eigen::Vector3d cp0;
  for (int k = 0; k < n; ++k) {
    const Eigen::Isometry3d& Tk = f.truth_scans[size_t(2 * k)];
    const Eigen::Vector3d cp = -Tk.translation().z() * (Tk.linear().transpose() * Eigen::Vector3d::UnitZ());
    if (k == 0) cp0 = cp;
    const Eigen::Vector3d u = cp.normalized();
    const double sd = 0.01, st = 1.8 * 0.1 * M_PI / 180;
    const Eigen::Matrix3d cov = sd * sd * u * u.transpose() + st * st * (Eigen::Matrix3d::Identity() - u * u.transpose());
    planes["keyframes"].push_back({{"id", k}, {"scan", 2 * k}, {"rejected", false}, {"reason", ""},
                                   {"cp_lidar", {cp.x(), cp.y(), cp.z()}}, {"cov", io::matrix_to_json<3, 3>(cov)}});
    ids.push_back(k);
  }
  fs::create_directories(work / "ground-fit");
  io::write_artifact(work / "ground-fit" / "planes.json", planes, "groundslam.planes", 1);
  fs::create_directories(work / "associate");
  io::write_artifact(work / "associate" / "landmarks.json",
                     {{"landmarks", json::array({{{"id", 0}, {"anchor_keyframe", 0}, {"floor", 0},
                                                  {"cp_anchor", {cp0.x(), cp0.y(), cp0.z()}}, {"keyframes", ids}}})}},
                     "groundslam.landmarks", 1);
  io::write_artifact(work / "associate" / "floors.json",
                     {{"floors", json::array({{{"id", 0}, {"landmarks", {0}}, {"keyframes", ids}}})}},
                     "groundslam.floors", 1);
  return f;
}

double max_z_error(const io::Trajectory& t, const Fixture& f) {
  double m = 0;
  for (size_t s = 0; s < t.size(); ++s) m = std::max(m, std::abs(t[s].T.translation().z() - f.truth_scans[s].translation().z()));
  return m;
}

StageContext context(const fs::path& work) {
  StageContext ctx{{}, work, work / "optimize", std::nullopt, 1, Qa("optimize")};
  fs::create_directories(ctx.out);
  return ctx;
}

TEST(Optimize, GroundPlanesFlattenTheTrajectory) {
  gs::testing::TempDir dir;
  const Fixture f = write_work(dir.path(), 30, true);
  StageContext ctx = context(dir.path());
  // The factors alone, least squares: the 3 m drift goes below 0.1 m.
  OptimizeConfig plain;
  plain.plane_loss = "none";
  const Result r = run(plain, ctx);
  EXPECT_TRUE(r.ground_used);
  EXPECT_TRUE(r.solve.converged) << r.solve.termination;

  const io::Trajectory odom = io::read_tum(dir.path() / "odometry" / "trajectory.tum");
  const io::Trajectory opt = io::read_tum(ctx.out / "trajectory.tum");
  ASSERT_EQ(opt.size(), odom.size());  // one pose per scan
  const double before = max_z_error(odom, f), after = max_z_error(opt, f);
  EXPECT_GT(before, 1.0);
  EXPECT_LT(after, 0.1) << "before " << before;
  for (size_t s = 0; s < opt.size(); ++s) EXPECT_EQ(opt[s].stamp, odom[s].stamp);
  // The default robust (Cauchy) plane loss starts with every plane many σ off
  // and still removes more than 95 % of the drift.
  StageContext ctx_default = context(dir.path());
  run(OptimizeConfig{}, ctx_default);
  EXPECT_LT(max_z_error(io::read_tum(ctx_default.out / "trajectory.tum"), f), 0.05 * before);

  const json doc = io::read_artifact(ctx.out / "keyframes_optimized.json", "groundslam.keyframes_optimized", 1);
  EXPECT_EQ(gs::testing::schema_errors(doc, "keyframes_optimized.schema.json"), "");
  EXPECT_LT(doc["solver"]["F_final"].get<double>(), doc["solver"]["F_initial"].get<double>());
  EXPECT_EQ(doc["landmarks"].size(), 1u);
  EXPECT_GT(doc["landmarks"][0]["normal_world"][2].get<double>(), 0.999);
  EXPECT_TRUE(ctx.qa.doc()["warnings"].empty() || ctx.qa.doc()["warnings"].is_null());
}

TEST(Optimize, GroundOffEqualsTheOdometry) {
  gs::testing::TempDir dir;
  write_work(dir.path(), 10, true);
  StageContext ctx = context(dir.path());
  OptimizeConfig c;
  c.ground = false;
  const Result r = run(c, ctx);
  EXPECT_FALSE(r.ground_used);
  const io::Trajectory odom = io::read_tum(dir.path() / "odometry" / "trajectory.tum");
  const io::Trajectory opt = io::read_tum(ctx.out / "trajectory.tum");
  ASSERT_EQ(opt.size(), odom.size());
  for (size_t s = 0; s < opt.size(); ++s) EXPECT_LT((opt[s].T.matrix() - odom[s].T.matrix()).norm(), 1e-6);
}

TEST(Optimize, NoGroundObservationsStillOptimizesAndWarns) {
  gs::testing::TempDir dir;
  write_work(dir.path(), 6, false);
  StageContext ctx = context(dir.path());
  const Result r = run(OptimizeConfig{}, ctx);
  EXPECT_FALSE(r.ground_used);
  ASSERT_FALSE(ctx.qa.doc()["warnings"].empty());
  const json doc = io::read_artifact(ctx.out / "keyframes_optimized.json", "groundslam.keyframes_optimized", 1);
  EXPECT_EQ(gs::testing::schema_errors(doc, "keyframes_optimized.schema.json"), "");
  EXPECT_EQ(io::read_tum(ctx.out / "trajectory.tum").size(), 12u);
}

TEST(Optimize, OneLandmarkPerFloorRampsApart) {
  io::Keyframes kfs;
  for (int k = 0; k < 15; ++k) kfs.keyframes.push_back({k, k, double(k), pose(k, 0, 1.8, 0)});
  std::vector<GroundObservation> planes;
  for (int k = 0; k < 15; ++k) planes.push_back({k, Eigen::Vector3d(0, 0, -1.8), Eigen::Matrix3d::Identity() * 1e-4});
  std::vector<LandmarkMembership> lms = {{0, 0, 0, {0, 0, -1.8}, {0, 1, 2, 3, 4}},
                                         {1, 5, -1, {0, 0, -1.8}, {5, 6, 7, 8, 9}},
                                         {2, 10, 0, {0, 0, -1.8}, {10, 11, 12, 13, 14}}};
  const auto g = build_graph(kfs, planes, lms, {{0, {0, 2}}}, true, "landmarks.json");
  ASSERT_EQ(g.landmarks.size(), 2u);
  EXPECT_EQ(g.landmarks[0].anchor, 0);
  EXPECT_EQ(g.landmarks[0].floor, 0);
  EXPECT_EQ(g.landmarks[0].observations.size(), 10u);
  EXPECT_EQ(g.landmarks[1].floor, -1);
  EXPECT_EQ(build_graph(kfs, planes, lms, {{0, {0, 2}}}, false, "landmarks.json").landmarks.size(), 3u);
  planes.pop_back();  // key-frame 14 has no observation, but landmark 2 names it
  EXPECT_THROW(build_graph(kfs, planes, lms, {{0, {0, 2}}}, true, "landmarks.json"), InputError);
}


// The deskew EKF's motion at every scan of the fixture, its orientation the
// truth's turned by a roll offset in the LiDAR frame, claiming 0.09°.
void write_deskew(const fs::path& work, const Fixture& f, double roll_deg) {
  fs::create_directories(work / "deskew");
  io::Trajectory motion;
  std::ofstream sigma(work / "deskew" / "tilt_sigma.txt");
  for (size_t s = 0; s < f.truth_scans.size(); ++s) {
    Eigen::Isometry3d T = f.truth_scans[s];
    T.linear() = T.linear() * Eigen::AngleAxisd(roll_deg * M_PI / 180, Eigen::Vector3d::UnitX()).toRotationMatrix();
    motion.push_back({0.1 * double(s), T});
    sigma << 0.1 * double(s) << " 0.09\n";
  }
  io::write_tum(work / "deskew" / "motion.tum", motion);
}

// associate (the check, landmarks, floors), then optimize; the key-frames solved.
std::vector<Eigen::Isometry3d> associate_and_optimize(const fs::path& work, bool tilt_prior, Result* r) {
  StageContext actx{{}, work, work / "associate", std::nullopt, 1, Qa("associate")};
  fs::create_directories(actx.out);
  associate::AssociateConfig ac;
  ac.up = "lidar-z";
  associate::run(ac, actx);
  StageContext ctx = context(work);
  OptimizeConfig c;
  c.tilt_prior = tilt_prior;
  *r = run(c, ctx);
  return r->solve.graph.T_world_kf;
}

// Issue 16: a prior stream with a 1.5° roll offset is rejected by associate's
// check, and optimize's graph is then the paper's: the same solution as with
// the tilt priors switched off. The same stream without the offset enters.
TEST(Optimize, ARolledPriorStreamIsRejectedAndTheGraphIsThePapers) {
  gs::testing::TempDir dir;
  const Fixture f = write_work(dir.path(), 30, true);
  write_deskew(dir.path(), f, 1.5);
  Result with, without;
  const auto kf_with = associate_and_optimize(dir.path(), true, &with);
  const io::TiltCheck check = io::read_tilt_check(dir.path() / "associate" / "tilt_check.json");
  EXPECT_FALSE(check.trusted);
  EXPECT_EQ(check.count("dropped"), f.keyframes);
  EXPECT_EQ(with.solve.tilt_factors, 0);
  const auto kf_without = associate_and_optimize(dir.path(), false, &without);
  ASSERT_EQ(kf_with.size(), kf_without.size());
  for (size_t k = 0; k < kf_with.size(); ++k)
    EXPECT_LT((kf_with[k].matrix() - kf_without[k].matrix()).norm(), 1e-12) << "key-frame " << k;
  EXPECT_EQ(with.solve.plane_residual, without.solve.plane_residual);  // the same ground factor in both

  write_deskew(dir.path(), f, 0.0);  // an honest EKF: its priors enter
  Result honest;
  associate_and_optimize(dir.path(), true, &honest);
  EXPECT_TRUE(io::read_tilt_check(dir.path() / "associate" / "tilt_check.json").trusted);
  EXPECT_GT(honest.solve.tilt_factors, 0);
}

}  // namespace
}  // namespace gs::optimize
