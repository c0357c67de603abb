// keyframe-export on the box-room session of tests/testing.hpp, with an
// odometry work dir written from its ground truth (trajectory.tum,
// edges.json, scan_motion.csv), and the pieces on synthetic inputs.
#include "stages/keyframe-export/keyframe_export.hpp"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <cmath>
#include <fstream>
#include <random>

#include "io/json_artifact.hpp"
#include "io/lidar_calibration.hpp"
#include "io/local_map.hpp"
#include "io/pcd.hpp"
#include "io/scan_reader.hpp"
#include "io/session.hpp"
#include "tests/testing.hpp"
#ifdef GS_HAVE_GROUND_FIT
#include "stages/ground-fit/ground_fit.hpp"
#endif

namespace gs::keyframe_export {
namespace {
namespace fs = std::filesystem;
constexpr double kDeg = M_PI / 180.0;

// Per-scan odometry covariance of the fixture: σ 0.05° in rotation, 5 mm in
// translation, per axis, with a small rotation–translation correlation.
Matrix6d fixture_edge_cov() {
  Vector6d sigma;
  sigma << 0.05 * kDeg, 0.05 * kDeg, 0.05 * kDeg, 0.005, 0.005, 0.005;
  Matrix6d cov = sigma.asDiagonal() * Matrix6d::Identity() * sigma.asDiagonal();
  cov(0, 4) = cov(4, 0) = 0.3 * sigma[0] * sigma[4];
  return cov;
}

// The odometry's artifacts from the box session's ground truth. `poses`
// limits the trajectory (fewer than the scans: bad input).
void write_odometry_fixture(const fs::path& session_dir, const fs::path& work, int poses = -1) {
  const io::Session session = io::open_session(session_dir);
  io::Trajectory truth = io::read_ground_truth(session);
  const fs::path odo = work / "odometry";
  fs::create_directories(odo);
  std::vector<OdometryEdge> edges;
  for (size_t i = 0; i + 1 < truth.size(); ++i)
    edges.push_back({int(i), int(i + 1), truth[i].T.inverse() * truth[i + 1].T, fixture_edge_cov()});
  write_odometry_edges(odo / "edges.json", edges);
  // The box scans have per-point time but no motion distortion: zero twists.
  io::write_scan_twists(odo / "scan_motion.csv", std::vector<Vector6d>(truth.size(), Vector6d::Zero()));
  if (poses >= 0) truth.resize(size_t(poses));
  io::write_tum(odo / "trajectory.tum", truth);
}

StageContext make_context(const fs::path& session, const fs::path& work) {
  StageContext ctx{session, work, work / "keyframe-export", std::nullopt, 2, Qa("keyframe-export")};
  fs::create_directories(ctx.out);
  return ctx;
}

// Distance from a point of the box room (room frame) to its nearest surface:
// the walls, floor and ceiling seen from inside, the pillars from outside
// (tests/box_session.cpp's geometry).
double distance_to_room_surface(const Eigen::Vector3d& p) {
  const Eigen::Vector3d lo(-4, -6, 0), hi(16, 6, 4);
  double d = 1e9;
  for (int k = 0; k < 3; ++k) d = std::min({d, std::abs(p[k] - lo[k]), std::abs(p[k] - hi[k])});
  const Eigen::Vector3d pillars[3][2] = {{{3, 2, 0}, {3.6, 2.6, 4}}, {{7, -3, 0}, {7.5, -2.4, 4}},
                                         {{11, 1, 0}, {11.8, 1.5, 2.5}}};
  for (const auto& b : pillars) {
    // Box SDF: outside distance, or the depth inside.
    const Eigen::Vector3d c = 0.5 * (b[0] + b[1]), h = 0.5 * (b[1] - b[0]);
    const Eigen::Vector3d q = (p - c).cwiseAbs() - h;
    const double sdf = q.cwiseMax(0.0).norm() + std::min(q.maxCoeff(), 0.0);
    d = std::min(d, std::abs(sdf));
  }
  return d;
}

io::Trajectory line_trajectory(int n, const Eigen::Vector3d& step_m, double yaw_step_rad, double dt_s) {
  io::Trajectory t;
  for (int i = 0; i < n; ++i)
    t.push_back({i * dt_s, make_pose(i * step_m, Eigen::Quaterniond(Eigen::AngleAxisd(
                                                      i * yaw_step_rad, Eigen::Vector3d::UnitZ())))});
  return t;
}

// ---------------------------------------------------------------------------
// Key-frame selection, one threshold at a time.

TEST(KeyframeSelection, ScanZeroThenEveryDistance) {
  KeyframeThresholds th;
  th.angle_deg = 90, th.time_s = 0;
  th.distance_m = 1.0;
  // 0.3 m a scan: 0.9 m after 3 scans, 1.2 m after 4.
  const std::vector<int> kf = select_keyframes(line_trajectory(13, {0.3, 0, 0}, 0, 0.1), th);
  EXPECT_EQ(kf, (std::vector<int>{0, 4, 8, 12}));
}

TEST(KeyframeSelection, EveryAngle) {
  KeyframeThresholds th;
  th.distance_m = 100, th.time_s = 0;
  th.angle_deg = 10.0;
  // Turning on the spot 3° a scan: 9° after 3 scans, 12° after 4.
  const std::vector<int> kf = select_keyframes(line_trajectory(10, {0, 0, 0}, 3 * kDeg, 0.1), th);
  EXPECT_EQ(kf, (std::vector<int>{0, 4, 8}));
}

TEST(KeyframeSelection, EveryTimeAndOffWhenZero) {
  KeyframeThresholds th;
  th.distance_m = 100, th.angle_deg = 90;
  th.time_s = 2.0;
  // Standing still, a scan every 0.25 s: 2 s after 8 scans.
  const io::Trajectory still = line_trajectory(20, {0, 0, 0}, 0, 0.25);
  EXPECT_EQ(select_keyframes(still, th), (std::vector<int>{0, 8, 16}));
  th.time_s = 0;
  EXPECT_EQ(select_keyframes(still, th), (std::vector<int>{0}));
  EXPECT_TRUE(select_keyframes({}, th).empty());
}

// ---------------------------------------------------------------------------
// Covariance along the chain against Monte Carlo.

Matrix6d random_covariance(std::mt19937& rng, double sigma_rot, double sigma_t) {
  std::normal_distribution<double> g(0.0, 1.0);
  Matrix6d A;
  for (int r = 0; r < 6; ++r)
    for (int c = 0; c < 6; ++c) A(r, c) = g(rng);
  Vector6d s;
  s << sigma_rot, sigma_rot, sigma_rot, sigma_t, sigma_t, sigma_t;
  const Matrix6d C = A * A.transpose() / 6.0 + Matrix6d::Identity() * 0.2;
  return s.asDiagonal() * C * s.asDiagonal();
}

Vector6d draw(const Matrix6d& cov, std::mt19937& rng) {
  std::normal_distribution<double> g(0.0, 1.0);
  Vector6d z;
  for (int i = 0; i < 6; ++i) z[i] = g(rng);
  return Matrix6d(cov.llt().matrixL()) * z;
}

TEST(CovarianceComposition, ChainAgreesWithMonteCarlo) {
  std::mt19937 rng(7);
  // Ten odometry steps of a turning vehicle: 1 m forward, 8° yaw, some pitch.
  std::vector<Eigen::Isometry3d> steps;
  std::vector<Matrix6d> covs;
  for (int i = 0; i < 10; ++i) {
    steps.push_back(se3_exp((Vector6d() << 0.01, 0.02 * (i % 3), 8 * kDeg, 1.0, 0.1, 0.02).finished()));
    covs.push_back(random_covariance(rng, 0.3 * kDeg, 0.02));
  }
  Eigen::Isometry3d T_chain = Eigen::Isometry3d::Identity();
  Matrix6d cov_chain = Matrix6d::Zero();
  for (size_t i = 0; i < steps.size(); ++i) {
    cov_chain = compose_covariance(steps[i], cov_chain, covs[i]);
    T_chain = T_chain * steps[i];
  }
  // Sample: T = Π T_i Exp(ξ_i), ξ_ac = Log(T_chain⁻¹ T).
  const int samples = 20000;
  Matrix6d mc = Matrix6d::Zero();
  for (int s = 0; s < samples; ++s) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    for (size_t i = 0; i < steps.size(); ++i) T = T * steps[i] * se3_exp(draw(covs[i], rng));
    const Vector6d xi = se3_log(T_chain.inverse() * T);
    mc += xi * xi.transpose();
  }
  mc /= samples;
  // Whitened by the predicted covariance, the sample covariance is ≈ I.
  const Eigen::Matrix<double, 6, 6> L_inv = Matrix6d(cov_chain.llt().matrixL()).inverse();
  const Matrix6d W = L_inv * mc * L_inv.transpose();
  EXPECT_LT((W - Matrix6d::Identity()).cwiseAbs().maxCoeff(), 0.06) << W;
  // And one step on its own is the identity of the composition.
  EXPECT_TRUE(compose_covariance(steps[0], Matrix6d::Zero(), covs[0]).isApprox(covs[0]));
}

TEST(CovarianceComposition, PureTranslationCarriesRotationIntoPosition) {
  // T_bc = 2 m along x: a yaw error at a turns into a lateral error at c.
  Eigen::Isometry3d T_bc = Eigen::Isometry3d::Identity();
  T_bc.translation() = Eigen::Vector3d(2, 0, 0);
  Matrix6d cov_ab = Matrix6d::Zero();
  cov_ab(2, 2) = 1e-4;  // σ_yaw = 0.01 rad
  const Matrix6d cov = compose_covariance(T_bc, cov_ab, Matrix6d::Zero());
  EXPECT_NEAR(cov(2, 2), 1e-4, 1e-12);
  EXPECT_NEAR(cov(4, 4), 4e-4, 1e-12);  // (2 m · 0.01)² in y
  EXPECT_NEAR(cov(3, 3), 0.0, 1e-12);
}

// ---------------------------------------------------------------------------
// The stage on the box session.

class BoxRoom : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new testing::TempDir();
    session_ = testing::write_box_session(dir_->path(), kScans);
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  fs::path fresh_work(const std::string& name) const {
    const fs::path w = dir_->path() / name;
    fs::remove_all(w);
    write_odometry_fixture(session_, w);
    return w;
  }
  static constexpr int kScans = 24;
  static testing::TempDir* dir_;
  static fs::path session_;
};
testing::TempDir* BoxRoom::dir_ = nullptr;
fs::path BoxRoom::session_;

TEST_F(BoxRoom, LocalMapsAreTheSlidingMapOnTheRoomsSurfaces) {
  const fs::path work = fresh_work("replay");
  StageContext ctx = make_context(session_, work);
  KeyframeExportConfig config;
  const Result result = run(config, ctx);
  // 0.3 m a scan, 0.57° yaw: a key-frame every 4 scans (1.2 m).
  const std::vector<io::Keyframe>& kfs = result.keyframes.keyframes;
  ASSERT_EQ(kfs.size(), 6u);
  for (size_t k = 0; k < kfs.size(); ++k) EXPECT_EQ(kfs[k].scan, int(4 * k));

  // An independent replay with SlidingMap itself, up to the last key-frame.
  const io::Session session = io::open_session(session_);
  const io::Trajectory truth = io::read_ground_truth(session);
  const io::ScanReader reader(session, work);
  PointNoise noise{0.01, 0.01 * kDeg};  // the box session's sensor model
  SlidingMap map(config.sliding_map);
  const int last = kfs.back().scan;
  for (int k = 0; k <= last; ++k) {
    if (k > 0) {
      const Eigen::Isometry3d T_prev_cur = truth[size_t(k - 1)].T.inverse() * truth[size_t(k)].T;
      map.move(T_prev_cur.inverse(), covariance_of_inverse(T_prev_cur, fixture_edge_cov()));
    }
    std::vector<Eigen::Vector3d> pts;  // within the default range limits, 1–100 m
    for (const auto& p : reader.read(size_t(k)).xyz)
      if (p.norm() >= 1.0f && p.norm() <= 100.0f) pts.push_back(p.cast<double>());
    map.maintain(pts, noise);
  }
  // The compact layout (the default): the map's points as floats, its
  // covariances within io/local_map.hpp's rounding.
  const io::LocalMap local = io::read_local_map(io::local_map_path(ctx.out, kfs.back().id));
  ASSERT_EQ(local.points.size(), map.size());
  ASSERT_EQ(int(map.size()), result.map_sizes.back());
  ASSERT_GT(map.size(), 1000u);
  EXPECT_EQ(field_names(io::read_pcd(io::local_map_path(ctx.out, kfs.back().id))), "x y z sx sy sz qxy qxz qyz");

  // Room frame: T_room_world is the first scan's pose in the room (0, 0, 1.8).
  Eigen::Isometry3d T_room_world = Eigen::Isometry3d::Identity();
  T_room_world.translation() = Eigen::Vector3d(0, 0, 1.8);
  const Eigen::Isometry3d T_room_kf = T_room_world * kfs.back().T_world_kf;
  int far = 0;
  for (size_t i = 0; i < local.points.size(); ++i) {
    const Eigen::Vector3d& p = local.points[i];
    ASSERT_EQ(p, map.points()[i].cast<float>().cast<double>()) << "point " << i;
    const Eigen::Matrix3d& c = local.covariances[i];
    const Eigen::Matrix3d& m = map.covariances()[i];
    // Σ_ii within 2.2e-4, Σ_ij within 1/254 + 2.2e-4 of σ_i σ_j (8-bit correlations).
    for (int r = 0; r < 3; ++r)
      for (int q = 0; q < 3; ++q)
        ASSERT_LE(std::abs(c(r, q) - m(r, q)), (r == q ? 2.4e-4 : 1.0 / 254 + 2.4e-4) * std::sqrt(m(r, r) * m(q, q)))
            << "point " << i;
    ASSERT_GT(Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(c).eigenvalues().minCoeff(), 0.0) << "point " << i;
    if (distance_to_room_surface(T_room_kf * p) > 0.02) ++far;
  }
  EXPECT_EQ(far, 0) << "local-map points off the room's surfaces";
}

// The float32 layout holds the same key-frames and points as the compact
// one, with the covariances as float32 values of the replayed map's; and
// one thread (no workers: the map's thread prepares every scan) replays
// what two do.
TEST_F(BoxRoom, Float32LocalMapsHoldTheSameMaps) {
  const fs::path compact_work = fresh_work("compact"), float_work = fresh_work("float32");
  StageContext compact_ctx = make_context(session_, compact_work), float_ctx = make_context(session_, float_work);
  float_ctx.threads = 1;
  KeyframeExportConfig config;
  const Result compact = run(config, compact_ctx);
  config.local_map_covariance = "float32";
  const Result full = run(config, float_ctx);
  ASSERT_EQ(compact.keyframes.keyframes.size(), full.keyframes.keyframes.size());
  EXPECT_EQ(compact.map_sizes, full.map_sizes);
  for (const io::Keyframe& kf : full.keyframes.keyframes) {
    const fs::path f = io::local_map_path(float_ctx.out, kf.id), c = io::local_map_path(compact_ctx.out, kf.id);
    EXPECT_EQ(field_names(io::read_pcd(f)), "x y z cxx cxy cxz cyy cyz czz");
    EXPECT_LT(fs::file_size(c), fs::file_size(f) * 21 / 36 + 400);  // 21 of 36 bytes a point
    const io::LocalMap a = io::read_local_map(f), b = io::read_local_map(c);
    ASSERT_EQ(a.points, b.points);
    for (size_t i = 0; i < a.points.size(); ++i)
      ASSERT_LT((a.covariances[i] - b.covariances[i]).norm(), 0.01 * a.covariances[i].norm()) << "point " << i;
  }
}

TEST_F(BoxRoom, KeyframesAndEdgesAreValidAndComposed) {
  const fs::path work = fresh_work("valid");
  StageContext ctx = make_context(session_, work);
  const Result result = run(KeyframeExportConfig{}, ctx);
  const fs::path kf_file = ctx.out / "keyframes.json";
  ASSERT_TRUE(fs::exists(kf_file));
  EXPECT_EQ(testing::schema_errors(nlohmann::json::parse(std::ifstream(kf_file)), "keyframes.schema.json"), "");
  // qa.json as the runtime would write it.
  nlohmann::json qa = ctx.qa.doc();
  qa["status"] = "ok";
  qa["started_at"] = "2024-01-01T00:00:00Z";
  qa["version_groundslam"] = "test";
  qa["config"] = config::to_json(KeyframeExportConfig{});
  qa["config_file"] = "";
  qa["threads"] = 2;
  qa["timing"] = {{"wall_s", 0.1}, {"cpu_s", 0.1}};
  qa["peak_rss_mib"] = 1.0;
  EXPECT_EQ(testing::schema_errors(qa, "qa.schema.json"), "");
  EXPECT_EQ(qa["counts"]["keyframes"], 6);
  EXPECT_GT(qa["quality"]["local_map_points_mean"].get<double>(), 1000);
  EXPECT_NEAR(qa["quality"]["distance_m"].get<double>(), 23 * std::hypot(0.3, 0.02), 0.01);

  const io::Keyframes read = io::read_keyframes(kf_file);
  ASSERT_EQ(read.keyframes.size(), 6u);
  ASSERT_EQ(read.edges.size(), 5u);
  const io::Trajectory truth = io::read_ground_truth(io::open_session(session_));
  for (size_t k = 0; k < read.edges.size(); ++k) {
    const io::KeyframeEdge& e = read.edges[k];
    EXPECT_EQ(e.from, int(k));
    EXPECT_EQ(e.to, int(k + 1));
    const int a = read.keyframes[k].scan, c = read.keyframes[k + 1].scan;
    const Eigen::Isometry3d T_ac = truth[size_t(a)].T.inverse() * truth[size_t(c)].T;
    EXPECT_LT((e.T_from_to.inverse() * T_ac).translation().norm(), 1e-6);
    // The chain's covariance, composed scan by scan from the scan edges
    // without their rotation-translation cross term (decouple_scan_covariance).
    Matrix6d scan_cov = fixture_edge_cov();
    scan_cov(0, 4) = scan_cov(4, 0) = 0.0;
    Matrix6d cov = Matrix6d::Zero();
    for (int i = a; i < c; ++i)
      cov = compose_covariance(truth[size_t(i)].T.inverse() * truth[size_t(i + 1)].T, cov, scan_cov);
    EXPECT_LT((e.cov - cov).norm(), 1e-9 * cov.norm());
    EXPECT_EQ(e.cov.llt().info(), Eigen::Success);
  }
}

TEST_F(BoxRoom, GroundFitReadsTheOutput) {
  const fs::path work = fresh_work("ground-fit");
  {
    StageContext ctx = make_context(session_, work);
    run(KeyframeExportConfig{}, ctx);
  }
#ifdef GS_HAVE_GROUND_FIT
  const io::Keyframes kfs = io::read_keyframes(work / "keyframe-export" / "keyframes.json");
  for (const io::Keyframe& kf : kfs.keyframes) {
    const ground_fit::LocalMap m = ground_fit::read_local_map(io::local_map_path(work / "keyframe-export", kf.id));
    EXPECT_GT(m.points.size(), 1000u);
  }
#else
  GTEST_SKIP() << "ground-fit is not in the build";
#endif
  const fs::path gf = testing::bin("ground-fit");
  if (fs::exists(gf)) {
    const testing::CommandResult r = testing::run(gf.string() + " --session " + session_.string() + " --work " +
                                                  work.string() + " --log-level warn");
    EXPECT_EQ(r.exit_code, 0) << r.out;
    const nlohmann::json planes = io::read_artifact(work / "ground-fit" / "planes.json", "groundslam.planes", 1);
    // Every key-frame read and judged (the box room's 16 beams see the floor
    // only beyond 6.7 m, off the short path: few ground points near it).
    EXPECT_EQ(planes["keyframes"].size(), kfs.keyframes.size());
  }
}

TEST_F(BoxRoom, ThresholdsChangeTheKeyframes) {
  const fs::path work = fresh_work("thresholds");
  StageContext ctx = make_context(session_, work);
  KeyframeExportConfig config;
  config.keyframes.distance_m = 100;
  config.keyframes.angle_deg = 5.0;  // 0.01 rad a scan: 5° after 9 scans
  config.keyframes.time_s = 0;
  const Result r = run(config, ctx);
  ASSERT_EQ(r.keyframes.keyframes.size(), 3u);
  EXPECT_EQ(r.keyframes.keyframes[1].scan, 9);
  EXPECT_EQ(r.keyframes.keyframes[2].scan, 18);
  // A re-run with other thresholds leaves no stale local map behind.
  config.keyframes.angle_deg = 90;
  StageContext ctx2 = make_context(session_, work);
  run(config, ctx2);
  EXPECT_TRUE(fs::exists(io::local_map_path(ctx.out, 0)));
  EXPECT_FALSE(fs::exists(io::local_map_path(ctx.out, 1)));
}

TEST_F(BoxRoom, SettingsComeFromTheOdometrysConfig) {
  const fs::path work = fresh_work("settings");
  std::ofstream(work / "odometry" / "config.yaml") << "odometry:\n"
                                                      "  max_range_m: 50  # c\n"
                                                      "  vertical_angle_correction_deg: 0.25\n"
                                                      "  icp:\n"
                                                      "    max_iterations: 30\n"
                                                      "  sliding_map:\n"
                                                      "    maintenance: range\n"
                                                      "    voxel_size_m: 0.5\n"
                                                      "    max_points_per_voxel: 10\n";
  io::LidarModel lidar;
  lidar.range_noise_m = 0.03;
  const ReplaySettings s = replay_settings(KeyframeExportConfig{}, work / "odometry" / "config.yaml", lidar);
  EXPECT_EQ(s.source, "odometry/config.yaml");
  EXPECT_EQ(s.sliding_map.maintenance, "range");
  EXPECT_EQ(s.sliding_map.voxel_size_m, 0.5);
  EXPECT_EQ(s.sliding_map.max_points_per_voxel, 10);
  EXPECT_EQ(s.sliding_map.scan_voxel_m, SlidingMapConfig{}.scan_voxel_m);
  EXPECT_EQ(s.vertical_correction_deg, 0.25);
  EXPECT_EQ(s.max_range_m, 50);
  EXPECT_EQ(s.noise.range_sigma_m, 0.03);
  EXPECT_EQ(s.from_odometry.size(), 5u);  // 3 sliding-map keys, the correction, max_range_m
  KeyframeExportConfig own;
  own.replay_settings = "own";
  EXPECT_EQ(replay_settings(own, work / "odometry" / "config.yaml", lidar).sliding_map.maintenance, "observation");
  // And the stage runs with them.
  StageContext ctx = make_context(session_, work);
  run(KeyframeExportConfig{}, ctx);
  EXPECT_EQ(ctx.qa.doc()["quality"]["replay"]["settings_from"], "odometry/config.yaml");
}

// A second pass on calibrated scans: the replay applies the calibration the
// odometry applied (its config's calibration_file), so the local maps are of
// the same scans the trajectory was registered on.
TEST_F(BoxRoom, TheReplayAppliesTheOdometrysCalibration) {
  io::LidarCalibration raise;
  raise.identity = false;
  raise.beams_from = "single";
  raise.elevation_offset_deg = {1.0};
  const fs::path cal = dir_->path() / "calibration.json";
  io::write_artifact(cal, io::lidar_calibration_json(raise), "groundslam.lidar_calibration", 1);
  auto first_map = [&](const std::string& name, const std::string& odometry_yaml) {
    const fs::path work = fresh_work(name);
    std::ofstream(work / "odometry" / "config.yaml") << "odometry:\n" << odometry_yaml;
    StageContext ctx = make_context(session_, work);
    run(KeyframeExportConfig{}, ctx);
    return std::make_pair(io::read_local_map(io::local_map_path(ctx.out, 0)), ctx.qa.doc());
  };
  const auto [plain, plain_qa] = first_map("uncalibrated", "  max_range_m: 100\n");
  const auto [raised, raised_qa] = first_map("calibrated", "  calibration_file: " + cal.string() + "\n");
  EXPECT_EQ(plain_qa["inputs"].dump().find("calibration.json"), std::string::npos);
  EXPECT_NE(raised_qa["inputs"].dump().find("calibration.json"), std::string::npos);
  // Raised by 1° in each scan's own frame: seen from the key-frame, over a
  // map merged from several scans, the mean elevation grows by most of it.
  auto mean_elevation_deg = [](const io::LocalMap& m) {
    double sum = 0;
    for (const Eigen::Vector3d& p : m.points) sum += std::atan2(p.z(), p.head<2>().norm());
    return sum / double(m.points.size()) * 180.0 / M_PI;
  };
  const double raised_by_deg = mean_elevation_deg(raised) - mean_elevation_deg(plain);
  EXPECT_GT(raised_by_deg, 0.5);
  EXPECT_LT(raised_by_deg, 1.2);
}

// ---------------------------------------------------------------------------
// Bad input.

TEST_F(BoxRoom, ShortTrajectoryIsBadInputAndWritesNothing) {
  const fs::path work = dir_->path() / "short";
  fs::remove_all(work);
  write_odometry_fixture(session_, work, kScans - 3);
  {
    StageContext ctx = make_context(session_, work);
    try {
      run(KeyframeExportConfig{}, ctx);
      FAIL() << "no error";
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find("trajectory.tum"), std::string::npos) << e.what();
    }
  }
  EXPECT_FALSE(fs::exists(work / "keyframe-export" / "keyframes.json"));
  const fs::path exe = testing::bin("keyframe-export");
  if (!fs::exists(exe)) GTEST_SKIP() << exe << " not built";
  // A stale output of an earlier run must go too.
  std::ofstream(work / "keyframe-export" / "keyframes.json") << "{}";
  std::ofstream(work / "keyframe-export" / "qa.json") << "{}";
  const testing::CommandResult r =
      testing::run(exe.string() + " --session " + session_.string() + " --work " + work.string());
  EXPECT_EQ(r.exit_code, 3) << r.out;
  EXPECT_NE(r.out.find((work / "odometry" / "trajectory.tum").string()), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(work / "keyframe-export" / "keyframes.json"));
  EXPECT_FALSE(fs::exists(work / "keyframe-export" / "qa.json"));
  EXPECT_FALSE(fs::exists(io::local_map_path(work / "keyframe-export", 0)));
}

TEST_F(BoxRoom, EdgesThatDisagreeOrAreMissingAreBadInput) {
  const fs::path work = fresh_work("bad-edges");
  const fs::path edges_file = work / "odometry" / "edges.json";
  std::vector<OdometryEdge> edges = read_odometry_edges(edges_file);
  edges[5].T_from_to.translation().x() += 0.1;
  write_odometry_edges(edges_file, edges);
  StageContext ctx = make_context(session_, work);
  EXPECT_THROW(run(KeyframeExportConfig{}, ctx), InputError);
  edges.pop_back();
  write_odometry_edges(edges_file, edges);
  EXPECT_THROW(run(KeyframeExportConfig{}, ctx), InputError);
  fs::remove(edges_file);
  EXPECT_THROW(run(KeyframeExportConfig{}, ctx), InputError);
  EXPECT_FALSE(fs::exists(ctx.out / "keyframes.json"));
}

TEST(OdometryEdges, NonPositiveCovarianceIsBadInput) {
  testing::TempDir dir;
  OdometryEdge e;
  e.cov = -Matrix6d::Identity();
  write_odometry_edges(dir / "edges.json", {e});
  EXPECT_THROW(read_odometry_edges(dir / "edges.json"), InputError);
}

}  // namespace
}  // namespace gs::keyframe_export
