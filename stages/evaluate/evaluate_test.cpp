#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <random>

#include "io/json_artifact.hpp"
#include "io/pcd.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/geometry.hpp"
#include "stages/evaluate/align.hpp"
#include "stages/evaluate/evaluate.hpp"
#include "stages/evaluate/metrics.hpp"
#include "tests/testing.hpp"

namespace gs::evaluate {
namespace {
namespace fs = std::filesystem;
using Eigen::Isometry3d;
using Eigen::Matrix3d;
using Eigen::Vector3d;
constexpr double kDeg = M_PI / 180.0;

Matrix3d rot_xyz(double roll, double pitch, double yaw) {
  return (Eigen::AngleAxisd(yaw, Vector3d::UnitZ()) * Eigen::AngleAxisd(pitch, Vector3d::UnitY()) *
          Eigen::AngleAxisd(roll, Vector3d::UnitX()))
      .toRotationMatrix();
}

// A drive around a hilly loop of radius 20 m, heading along the path: a
// trajectory whose positions span 3D (the alignment is well posed).
Poses loop_drive(size_t n) {
  Poses poses;
  for (size_t i = 0; i < n; ++i) {
    const double a = 2.0 * M_PI * double(i) / double(n);
    Isometry3d T = Isometry3d::Identity();
    T.translation() = Vector3d(20.0 * std::cos(a), 20.0 * std::sin(a), 1.5 * std::sin(3.0 * a));
    T.linear() = rot_xyz(0.02 * std::sin(a), 0.03 * std::cos(3.0 * a), a + M_PI / 2);
    poses.push_back(T);
  }
  return poses;
}

io::Trajectory stamped(const Poses& poses, double t0 = 100.0, double dt = 0.1) {
  io::Trajectory t;
  for (size_t i = 0; i < poses.size(); ++i) t.push_back({t0 + dt * double(i), poses[i]});
  return t;
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  return "";
}

TEST(AlignSe3, RecoversARigidTransform) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-10.0, 10.0);
  Isometry3d T_ref_est = Isometry3d::Identity();
  T_ref_est.linear() = rot_xyz(0.3, -0.2, 1.1);
  T_ref_est.translation() = Vector3d(5, -3, 2);
  std::vector<Vector3d> p_ref, p_est;
  for (int i = 0; i < 50; ++i) {
    p_est.emplace_back(u(rng), u(rng), u(rng));
    p_ref.push_back(T_ref_est * p_est.back());
  }
  const Alignment a = align_se3(p_ref, p_est);
  EXPECT_TRUE(a.T_ref_est.isApprox(T_ref_est, 1e-12));
  EXPECT_LT(a.rms_m, 1e-12);
  EXPECT_EQ(a.points, 50u);
  EXPECT_FALSE(a.degenerate);
}

TEST(AlignSe3, NeverReturnsAReflection) {
  // Mirror images: the best proper rotation, not the reflection.
  std::vector<Vector3d> p_ref = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {1, 1, 1}};
  std::vector<Vector3d> p_est;
  for (const auto& p : p_ref) p_est.emplace_back(p.x(), p.y(), -p.z());
  const Alignment a = align_se3(p_ref, p_est);
  EXPECT_NEAR(a.T_ref_est.linear().determinant(), 1.0, 1e-12);
  EXPECT_TRUE(a.reflection_fixed);
}

TEST(AlignSe3, FlagsCollinearPoints) {
  std::vector<Vector3d> p = {{0, 0, 0}, {1, 0, 0}, {2, 0, 0}};
  EXPECT_TRUE(align_se3(p, p).degenerate);
}

TEST(AlignSe3, FlagsANearlyStraightDrive) {
  // 5 m straight ahead with millimetre sideways wiggle: roll about the path is
  // left to the wiggle.
  std::vector<Vector3d> p;
  for (int i = 0; i < 10; ++i) p.emplace_back(0.55 * i, 0.002 * std::sin(i), 0.001 * std::cos(2 * i));
  EXPECT_TRUE(align_se3(p, p).degenerate);
  p.back().y() += 0.5;  // a real turn
  EXPECT_FALSE(align_se3(p, p).degenerate);
}

TEST(Metrics, EulerXyzRecoversTheAngles) {
  const Vector3d rpy = euler_xyz(rot_xyz(0.1, -0.4, 2.5));
  EXPECT_NEAR(rpy.x(), 0.1, 1e-12);
  EXPECT_NEAR(rpy.y(), -0.4, 1e-12);
  EXPECT_NEAR(rpy.z(), 2.5, 1e-12);
}

TEST(Metrics, StatisticsAsEvo) {
  const Stats s = statistics({4.0, 1.0, 3.0, 2.0});
  EXPECT_DOUBLE_EQ(s.mean, 2.5);
  EXPECT_DOUBLE_EQ(s.median, 2.5);  // even count: mean of the middle two
  EXPECT_DOUBLE_EQ(s.std, std::sqrt(1.25));  // population deviation
  EXPECT_DOUBLE_EQ(s.rmse, std::sqrt(7.5));
  EXPECT_DOUBLE_EQ(s.min, 1.0);
  EXPECT_DOUBLE_EQ(s.max, 4.0);
  EXPECT_DOUBLE_EQ(statistics({3.0, 1.0, 2.0}).median, 2.0);
}

TEST(Ate, RigidOffsetGivesZeroError) {
  const Poses gt = loop_drive(300);
  Isometry3d T_est_ref = Isometry3d::Identity();  // the estimate's world is another frame
  T_est_ref.linear() = rot_xyz(0.2, -0.1, 0.7);
  T_est_ref.translation() = Vector3d(12, -4, 3);
  Poses est;
  for (const auto& T : gt) est.push_back(T_est_ref * T);
  const Ate ate = compute_ate(gt, est);
  EXPECT_EQ(ate.frames, 300u);
  EXPECT_LT(ate.trans_m, 1e-9);
  EXPECT_LT(ate.trans_xyz_m.maxCoeff(), 1e-9);
  EXPECT_LT(ate.rot_deg, 1e-6);
  EXPECT_LT(ate.rpy_deg.maxCoeff(), 1e-6);
  EXPECT_TRUE(ate.alignment.T_ref_est.isApprox(T_est_ref.inverse(), 1e-9));
}

// A drive out along a curved road and back along the same road (p(s) = p(−s)
// with s the time from the turn-around), while the estimate climbs at a
// constant k per frame: z error e_i = k·s_i, s_i = i − (N−1)/2. The error is
// odd in s and the centred positions even, so Σ (p_i − p̄) e_i = 0 and
// Σ e_i = 0: the cross-covariance of Umeyama is that of the reference with
// itself, whose best rotation is the identity, and the translation is
// zero. Nothing of the ramp is absorbed: trans-z = trans = k·√((N²−1)/12).
TEST(Ate, VerticalRampGivesItsAnalyticRmse) {
  const size_t n = 401;  // odd: the turn-around is a frame
  const double k = 0.01;  // [m per frame]
  Poses gt, est;
  for (size_t i = 0; i < n; ++i) {
    const double s = double(i) - double(n - 1) / 2.0;
    const double u = std::abs(s) * 0.5;  // distance from the turn-around [m]
    Isometry3d T = Isometry3d::Identity();
    T.translation() = Vector3d(u, 0.002 * u * u, 0.0);  // a gentle curve in the plane
    T.linear() = rot_xyz(0.0, 0.0, s < 0 ? 0.0 : M_PI);
    gt.push_back(T);
    T.translation().z() += k * s;
    est.push_back(T);
  }
  const double expected = k * std::sqrt((double(n) * n - 1.0) / 12.0);
  const Ate ate = compute_ate(gt, est);
  EXPECT_NEAR(ate.trans_xyz_m.z(), expected, 1e-9);
  EXPECT_NEAR(ate.trans_m, expected, 1e-9);
  EXPECT_LT(ate.trans_xyz_m.x(), 1e-9);
  EXPECT_LT(ate.trans_xyz_m.y(), 1e-9);
  EXPECT_LT(ate.rot_deg, 1e-6);
  EXPECT_NEAR(ate.trans_error_m.max, k * double(n - 1) / 2.0, 1e-9);
  EXPECT_NEAR(ate.trans_error_m.mean, k * double((n - 1) / 2) * double((n + 1) / 2) / double(n) , 1e-9);
}

TEST(Ate, ConstantRotationErrorGivesItsAngle) {
  // The estimate has the right positions and every frame turned by the same
  // R_err in its own frame: R_ref⁻¹ · R_est = R_err at every pose.
  const Poses gt = loop_drive(200);
  const Matrix3d R_err = rot_xyz(1.0 * kDeg, -2.0 * kDeg, 3.0 * kDeg);
  Poses est;
  for (const auto& T : gt) {
    Isometry3d T_est = T;
    T_est.linear() = T.linear() * R_err;
    est.push_back(T_est);
  }
  const Ate ate = compute_ate(gt, est);
  EXPECT_LT(ate.trans_m, 1e-9);
  EXPECT_NEAR(ate.rot_deg, Eigen::AngleAxisd(R_err).angle() / kDeg, 1e-9);
  EXPECT_NEAR(ate.rpy_deg.x(), 1.0, 1e-9);
  EXPECT_NEAR(ate.rpy_deg.y(), 2.0, 1e-9);
  EXPECT_NEAR(ate.rpy_deg.z(), 3.0, 1e-9);
  EXPECT_NEAR(ate.rot_error_deg.std, 0.0, 1e-9);
}

TEST(Match, NearestStampWithinTolerance) {
  const std::vector<double> ref = {0.0, 0.1, 0.2, 0.3, 0.4, 0.5};
  // 0.015 late (kept), 0.03 late (dropped), two candidates for 0.3 (the closer wins),
  // exactly between 0.4 and 0.5 but 0.05 away from both (dropped).
  const std::vector<double> est = {0.015, 0.13, 0.29, 0.305, 0.45};
  const Matches m = match_by_stamp(ref, est, 0.02);
  ASSERT_EQ(m.size(), 2u);
  EXPECT_EQ(m.ref_index, (std::vector<size_t>{0, 3}));
  EXPECT_EQ(m.est_index, (std::vector<size_t>{0, 3}));
  EXPECT_NEAR(m.max_dt_s, 0.015, 1e-12);
}

TEST(Evaluate, MatchesByStampAndCountsTheFrames) {
  const Poses gt = loop_drive(100);
  io::Trajectory ref = stamped(gt), est = stamped(gt, 100.012);  // 12 ms late: matched
  est.resize(60);
  const Row row = evaluate_trajectory(ref, est, EvaluateConfig{}, false, "est.tum");
  EXPECT_EQ(row.matched_frames, 60u);
  EXPECT_EQ(row.estimate_frames, 60u);
  EXPECT_EQ(row.reference_frames, 100u);
  EXPECT_NEAR(row.max_dt_s, 0.012, 1e-9);
}

TEST(Evaluate, NoMatchingStampIsAnInputErrorNamingTheFile) {
  const Poses gt = loop_drive(50);
  const std::string what = error_of([&] {
    evaluate_trajectory(stamped(gt), stamped(gt, 200.0), EvaluateConfig{}, false, "/x/odometry/trajectory.tum");
  });
  EXPECT_NE(what.find("/x/odometry/trajectory.tum"), std::string::npos) << what;
}

TEST(Evaluate, LineByLineNeedsEqualCounts) {
  const Poses gt = loop_drive(50);
  io::Trajectory est = stamped(gt);
  est.pop_back();
  const std::string what =
      error_of([&] { evaluate_trajectory(stamped(gt), est, EvaluateConfig{}, true, "est.txt"); });
  EXPECT_NE(what.find("est.txt"), std::string::npos) << what;
}

TEST(Rpe, ScaleErrorOnAStraightRoad) {
  // 1 m a frame along x; the estimate travels 1 % too far. The devkit's
  // segment of length L ends at the first frame strictly beyond L, L + 1 m
  // away: the error is 1 % of L + 1, divided by L.
  Poses gt, est;
  for (int i = 0; i < 1000; ++i) {
    Isometry3d T = Isometry3d::Identity();
    T.translation().x() = i;
    gt.push_back(T);
    T.translation().x() = 1.01 * i;
    est.push_back(T);
  }
  const Rpe rpe = compute_rpe(gt, est, {100, 200, 800}, 10);
  ASSERT_TRUE(rpe.available);
  ASSERT_EQ(rpe.by_length.size(), 3u);
  for (const auto& l : rpe.by_length) {
    EXPECT_NEAR(l.trans_pct, (l.length_m + 1.0) / l.length_m, 1e-9) << l.length_m;
    EXPECT_NEAR(l.rot_deg_per_m, 0.0, 1e-12);
  }
  // Starts 0, 10, ... with first + L + 1 <= 999.
  EXPECT_EQ(rpe.by_length[0].segments, 90u);
  EXPECT_EQ(rpe.by_length[2].segments, 20u);
  EXPECT_TRUE(rpe.skipped_lengths_m.empty());
}

TEST(Rpe, ShortPathSaysSo) {
  const Poses gt = loop_drive(100);  // 126 m around
  const Rpe rpe = compute_rpe(gt, gt, EvaluateConfig{}.rpe_lengths_m, 10);
  EXPECT_TRUE(rpe.available);  // 100 m fits
  EXPECT_EQ(rpe.by_length.size(), 1u);
  EXPECT_EQ(rpe.skipped_lengths_m.size(), 7u);
  EXPECT_NE(rpe.reason.find("200"), std::string::npos) << rpe.reason;

  Poses tiny(gt.begin(), gt.begin() + 20);
  const Rpe none = compute_rpe(tiny, tiny, EvaluateConfig{}.rpe_lengths_m, 10);
  EXPECT_FALSE(none.available);
  EXPECT_NE(none.reason.find("long"), std::string::npos) << none.reason;
}

TEST(Evaluate, JsonValidatesAgainstTheSchema) {
  const Poses gt = loop_drive(300);
  Evaluation ev;
  ev.reference = "/data/ground_truth.tum";
  ev.matching = "stamp";
  ev.match_tolerance_s = 0.02;
  Row row = evaluate_trajectory(stamped(gt), stamped(gt), EvaluateConfig{}, false, "/w/odometry/trajectory.tum");
  row.folder = "odometry";
  row.name = row_name("odometry");
  ev.rows.push_back(row);
  Row short_row = evaluate_trajectory(stamped(gt), stamped(Poses(gt.begin(), gt.begin() + 5)),
                                      EvaluateConfig{}, false, "/w/x/trajectory.tum");
  short_row.folder = short_row.name = "x";
  ev.rows.push_back(short_row);  // no relative error: nulls
  EXPECT_EQ(testing::schema_errors(to_json(ev), "ate.schema.json"), "");
  EXPECT_EQ(testing::schema_errors(to_json(Evaluation{}), "ate.schema.json"), "");
  EXPECT_EQ(row.name, "ICP-Odom");
  EXPECT_EQ(row_name("optimize"), "Ground-Odom");
  EXPECT_EQ(row_name("loop-close"), "Ground-SLAM");

  const std::string t = table(ev);
  EXPECT_NE(t.find("| Approach"), std::string::npos) << t;
  EXPECT_NE(t.find("trans-x [m]"), std::string::npos) << t;
  EXPECT_NE(t.find("| ICP-Odom"), std::string::npos) << t;
  EXPECT_NE(t.find("0.000"), std::string::npos) << t;
}

// ../shared/data/evo-kitti00: evo_ape kitti gt est -a (translation part).
struct EvoCase {
  const char* file;
  double rmse, mean, median, std, min, max;
};

TEST(Evo, ReproducesEvoOnKitti00) {
  GS_REQUIRE_SHARED_DATA();
  const fs::path dir = testing::shared_data() / "evo-kitti00";
  const EvoCase cases[] = {
      {"KITTI_00_ORB.txt", 1.3034497, 1.1569971, 1.0656248, 0.6002823, 0.0693132, 3.5879491},
      {"KITTI_00_SPTAM.txt", 3.7384879, 3.4909766, 3.6425846, 1.3376748, 0.6947873, 7.7689774}};
  for (const auto& c : cases) {
    const Evaluation ev = run_files(EvaluateConfig{}, dir / "KITTI_00_gt.txt", dir / c.file, "auto");
    ASSERT_EQ(ev.rows.size(), 1u);
    const Row& row = ev.rows[0];
    EXPECT_EQ(ev.matching, "index");
    EXPECT_EQ(row.matched_frames, 4541u);
    const Stats& s = row.ate.trans_error_m;
    EXPECT_NEAR(row.ate.trans_m, c.rmse, 1e-6) << c.file;  // a millimetre is 1e-3
    EXPECT_NEAR(s.mean, c.mean, 1e-6) << c.file;
    EXPECT_NEAR(s.median, c.median, 1e-6) << c.file;
    EXPECT_NEAR(s.std, c.std, 1e-6) << c.file;
    EXPECT_NEAR(s.min, c.min, 1e-6) << c.file;
    EXPECT_NEAR(s.max, c.max, 1e-6) << c.file;
    EXPECT_TRUE(row.rpe.available);
    EXPECT_EQ(row.rpe.by_length.size(), 8u);
  }
}

TEST(Evaluate, KittiFilesLineByLine) {
  testing::TempDir tmp;
  const Poses gt = loop_drive(120);
  Poses est = gt;
  for (auto& T : est) T.translation().z() += 0.5;  // a rigid offset
  io::write_kitti_poses(tmp / "gt.txt", gt);
  io::write_kitti_poses(tmp / "est.txt", est);
  const Evaluation ev = run_files(EvaluateConfig{}, tmp / "gt.txt", tmp / "est.txt", "kitti");
  ASSERT_EQ(ev.rows.size(), 1u);
  EXPECT_EQ(ev.rows[0].matched_frames, 120u);
  EXPECT_LT(ev.rows[0].ate.trans_m, 1e-6);
  EXPECT_EQ(detect_format(tmp / "gt.txt"), "kitti");

  est.pop_back();
  io::write_kitti_poses(tmp / "short.txt", est);
  const std::string what =
      error_of([&] { run_files(EvaluateConfig{}, tmp / "gt.txt", tmp / "short.txt", "kitti"); });
  EXPECT_NE(what.find("short.txt"), std::string::npos) << what;
}

// A tiny native session: scans, stamps, session.yaml and, optionally, ground truth.
void write_session(const fs::path& dir, const io::Trajectory& gt, bool with_ground_truth) {
  fs::create_directories(dir / "lidar");
  std::vector<double> stamps;
  PointCloud cloud;
  for (int i = 0; i < 20; ++i) cloud.xyz.emplace_back(float(i), 1.0f, -1.5f);
  for (size_t i = 0; i < gt.size(); ++i) {
    stamps.push_back(gt[i].stamp);
    char name[32];
    std::snprintf(name, sizeof name, "%06zu.pcd", i);
    io::write_pcd(dir / "lidar" / name, cloud);
  }
  io::write_stamps(dir / "lidar" / "stamps.txt", stamps);
  io::SessionMeta meta;
  meta.name = "evaluate test";
  meta.lidar.beams = 1;
  meta.has_ground_truth = with_ground_truth;
  meta.source = "evaluate_test";
  io::write_session_meta(dir / "session.yaml", meta);
  if (with_ground_truth) io::write_tum(dir / "ground_truth.tum", gt);
}

TEST(EndToEnd, BinaryOnASmallSession) {
  testing::TempDir tmp;
  const io::Trajectory gt = stamped(loop_drive(60), 1000.0);
  write_session(tmp / "session", gt, true);
  io::Trajectory drifted = gt, offset = gt;
  for (size_t i = 0; i < gt.size(); ++i) {
    drifted[i].T.translation().z() += 0.01 * double(i);
    offset[i].T.translation() += Vector3d(3, 2, 1);
  }
  fs::create_directories(tmp / "work" / "odometry");
  fs::create_directories(tmp / "work" / "loop-close");
  fs::create_directories(tmp / "work" / "my-tool");
  io::write_tum(tmp / "work" / "odometry" / "trajectory.tum", drifted);
  io::write_tum(tmp / "work" / "loop-close" / "trajectory.tum", offset);
  io::write_tum(tmp / "work" / "my-tool" / "trajectory.tum", gt);

  const std::string base = testing::bin("evaluate").string() + " --session " +
                           (tmp / "session").string() + " --work " + (tmp / "work").string() +
                           " --log-level error";
  const auto text = testing::run(base);
  ASSERT_EQ(text.exit_code, 0) << text.out;
  EXPECT_NE(text.out.find("| Approach"), std::string::npos) << text.out;
  EXPECT_NE(text.out.find("ICP-Odom"), std::string::npos) << text.out;
  EXPECT_NE(text.out.find("Ground-SLAM"), std::string::npos) << text.out;
  EXPECT_NE(text.out.find("my-tool"), std::string::npos) << text.out;

  const auto as_json = testing::run(base + " --json");
  ASSERT_EQ(as_json.exit_code, 0) << as_json.out;
  const nlohmann::json printed = nlohmann::json::parse(as_json.out);
  ASSERT_EQ(printed["trajectories"].size(), 3u);
  EXPECT_EQ(printed["trajectories"][0]["name"], "ICP-Odom");
  EXPECT_EQ(printed["trajectories"][0]["matched_frames"], 60);
  EXPECT_LT(printed["trajectories"][1]["trans_m"].get<double>(), 1e-6);

  const nlohmann::json doc = io::read_artifact(tmp / "work" / "evaluate" / "ate.json", "groundslam.ate", 1);
  EXPECT_EQ(testing::schema_errors(doc, "ate.schema.json"), "");
  EXPECT_EQ(doc["trajectories"], printed["trajectories"]);
  EXPECT_TRUE(fs::exists(tmp / "work" / "evaluate" / "ate.md"));
  std::ifstream qa(tmp / "work" / "evaluate" / "qa.json");
  ASSERT_TRUE(qa.good());
  const nlohmann::json qa_doc = nlohmann::json::parse(qa);
  EXPECT_EQ(testing::schema_errors(qa_doc, "qa.schema.json"), "");
  EXPECT_EQ(qa_doc["quality"]["trajectories"]["odometry"]["name"], "ICP-Odom");

  // Two files, no session.
  const auto pair = testing::run(testing::bin("evaluate").string() + " --reference " +
                                 (tmp / "session" / "ground_truth.tum").string() + " --estimate " +
                                 (tmp / "work" / "loop-close" / "trajectory.tum").string() +
                                 " --json --log-level error");
  ASSERT_EQ(pair.exit_code, 0) << pair.out;
  EXPECT_LT(nlohmann::json::parse(pair.out)["trajectories"][0]["trans_m"].get<double>(), 1e-6);
}

TEST(EndToEnd, SessionWithoutGroundTruthSucceedsEmpty) {
  testing::TempDir tmp;
  const io::Trajectory gt = stamped(loop_drive(10), 5.0);
  write_session(tmp / "session", gt, false);
  fs::create_directories(tmp / "work" / "odometry");
  io::write_tum(tmp / "work" / "odometry" / "trajectory.tum", gt);
  const auto r = testing::run(testing::bin("evaluate").string() + " --session " +
                              (tmp / "session").string() + " --work " + (tmp / "work").string() +
                              " --log-level error");
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json doc = io::read_artifact(tmp / "work" / "evaluate" / "ate.json", "groundslam.ate", 1);
  EXPECT_TRUE(doc["trajectories"].empty());
  EXPECT_EQ(testing::schema_errors(doc, "ate.schema.json"), "");
  std::ifstream qa(tmp / "work" / "evaluate" / "qa.json");
  const nlohmann::json qa_doc = nlohmann::json::parse(qa);
  ASSERT_FALSE(qa_doc["warnings"].empty());
  EXPECT_NE(qa_doc["warnings"][0].get<std::string>().find("ground truth"), std::string::npos);
}

TEST(EndToEnd, NoMatchingStampExitsWithBadInput) {
  testing::TempDir tmp;
  const io::Trajectory gt = stamped(loop_drive(10), 5.0);
  write_session(tmp / "session", gt, true);
  fs::create_directories(tmp / "work" / "odometry");
  io::write_tum(tmp / "work" / "odometry" / "trajectory.tum", stamped(loop_drive(10), 50.0));
  const auto r = testing::run(testing::bin("evaluate").string() + " --session " +
                              (tmp / "session").string() + " --work " + (tmp / "work").string());
  EXPECT_EQ(r.exit_code, 3) << r.out;
  EXPECT_NE(r.out.find("odometry/trajectory.tum"), std::string::npos) << r.out;
}

}  // namespace
// Deskew's tilt against the truth (issue 16): a motion rolled 0.5° off the
// truth, whatever its yaw and position (odom and world differ by both), with
// a claimed σ of 0.3°: RMS 0.5°, every component within 2σ, NEES 0.25/0.09.
TEST(DeskewTilt, ErrorShareAndNeesAgainstTheTruth) {
  const Poses truth = loop_drive(50);
  io::Trajectory reference = stamped(truth), motion;
  std::vector<std::pair<double, double>> sigma;
  for (const auto& p : reference) {
    Isometry3d T = Isometry3d::Identity();
    T.linear() = rot_xyz(0, 0, 0.7);  // odom's yaw against the world's
    T.translation() = Vector3d(5, -3, 1);
    T = T * p.T;
    T.linear() = T.linear() * rot_xyz(0.5 * kDeg, 0, 0);  // rolled about the LiDAR's x
    motion.push_back({p.stamp, T});
    sigma.emplace_back(p.stamp, 0.3);
  }
  const TiltEvaluation t = evaluate_tilt(reference, motion, sigma);
  ASSERT_TRUE(t.available) << t.reason;
  EXPECT_EQ(t.frames, reference.size());
  EXPECT_NEAR(t.rms_deg, 0.5, 1e-3);  // the up vector moves by the roll scaled by its tilt against the LiDAR x
  EXPECT_NEAR(t.roll_rms_deg, 0.5, 0.01);
  EXPECT_LT(t.pitch_rms_deg, 0.01);
  EXPECT_EQ(t.within_2sigma_share, 1.0);
  EXPECT_NEAR(t.nees_mean, 0.25 / 0.09, 0.01);
  // A claimed σ of 0.1°: half the components (the rolls) outside 2σ.
  for (auto& s : sigma) s.second = 0.1;
  EXPECT_NEAR(evaluate_tilt(reference, motion, sigma).within_2sigma_share, 0.5, 1e-12);
  // Nothing inside the motion's time span.
  for (auto& p : motion) p.stamp += 1000.0;
  EXPECT_FALSE(evaluate_tilt(reference, motion, sigma).available);
}

}  // namespace gs::evaluate
