// The odometry's prediction gate, its LiDAR-only fallback, the acceleration
// hold and the unreliable-run exit (issue 15); odometry_test.cpp has the rest.
#include "stages/odometry/odometry.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <random>
#include <sstream>

#include "io/json_artifact.hpp"
#include "io/scan_reader.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/files.hpp"
#include "pipeline/geometry.hpp"
#include "tests/testing.hpp"

#include "stages/odometry/odometry_test_support.hpp"

namespace fs = std::filesystem;
using gs::testing::TempDir;
using namespace gs::odometry::testing;

// A failed registration keeps the prediction, and its edge carries the
// prediction's σ: deskew's motion 2 cm (failure_sigma_deskew_*), none 0.5 m.
// The map is moved with that same covariance (eq. 6), so with deskew it
// survives and without it its unobserved points are dropped (the sliding
// map's own tests). Every registration is made to fail (one iteration,
// unreachable convergence thresholds, no settled test).
TEST(Odometry, AFailedScanCarriesThePredictionsSigma) {
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 6);
  const std::string fail =
      "--set coarse_kernel_scale_m=0 --set icp.max_iterations=1 --set icp.settled_factor=1 "
      "--set icp.convergence_translation_m=1e-15 --set icp.convergence_rotation_deg=1e-15 "
      "--set keep_supported_unconverged=false --set allow_unreliable=true";
  // Deskew's output, written from the ground truth (the box scans are not
  // distorted, so the sweep compensation is small; the test is on the map).
  const fs::path with = dir / "with_deskew";
  fs::create_directories(with / "deskew");
  gs::io::write_tum(with / "deskew" / "motion.tum", gs::io::read_tum(session / "ground_truth.tum"));
  {
    std::ofstream(with / "deskew" / "deskew.json") << R"({"mode": "imu"})";
  }
  const fs::path without = dir / "without_deskew";
  deskew_off(session, without);
  for (const fs::path& work : {with, without}) {
    const auto res = gs::testing::run(odometry_cmd(session, work, fail));
    ASSERT_EQ(res.exit_code, 0) << res.out;
  }
  const std::vector<double> converged_with = scans_column(with, 11), converged_without = scans_column(without, 11);
  const std::vector<double> sigma_with = scans_column(with, 9), sigma_without = scans_column(without, 9);
  ASSERT_EQ(converged_with.size(), 6u);
  ASSERT_EQ(converged_without.size(), 6u);
  for (size_t k = 1; k < 6; ++k) {
    EXPECT_EQ(converged_with[k], 0.0) << "scan " << k;
    EXPECT_EQ(converged_without[k], 0.0) << "scan " << k;
    EXPECT_NEAR(sigma_with[k], std::sqrt(3.0) * 0.02, 1e-6) << "scan " << k;
    EXPECT_NEAR(sigma_without[k], std::sqrt(3.0) * 0.5, 1e-6) << "scan " << k;
  }
}

// An ICP estimate that deskew's prediction rules out is a failed scan: the
// prediction is kept with its σ and the scan is flagged off_prediction. Here
// the prediction is the one that is wrong (deskew's motion jumps 15 cm along
// the path, 7.5σ of its 2 cm, between scans 2 and 3; each sweep itself is
// compensated correctly), so the gate is seen to act; with the gate off the
// ICP's estimate, the truth, is kept.
// Deskew's prediction jumps 15 cm at scan 3 while the ICP follows the truth.
// The ICP's own history (its last increment at constant velocity) sides with
// the ICP: the prediction is overruled and the ICP kept. Without the history
// check the gate trusts the prediction, and the scan keeps its jump.
TEST(Odometry, APredictionTheIcpAndItsHistoryContradictIsOverruled) {
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 6);
  const gs::io::Trajectory truth = gs::io::read_tum(session / "ground_truth.tum");
  gs::io::Trajectory motion;
  Eigen::Isometry3d jump = Eigen::Isometry3d::Identity();
  jump.translation() = Eigen::Vector3d(0.15, 0, 0);
  for (size_t k = 0; k < truth.size(); ++k) {
    if (k == 3)  // the last instant of scan 2's sweep, before the jump
      motion.push_back({truth[k].stamp - 1e-4, gs::interpolate(truth[k - 1].T, truth[k].T, 0.999)});
    motion.push_back({truth[k].stamp, k >= 3 ? jump * truth[k].T : truth[k].T});
  }
  // As deskew's motion.tum, the table covers the last sweep too (its middle
  // is the last scan's registration frame): one scan on at the last increment.
  const size_t last = truth.size() - 1;
  motion.push_back({2 * truth[last].stamp - truth[last - 1].stamp,
                    jump * truth[last].T * (truth[last - 1].T.inverse() * truth[last].T)});
  const fs::path judged = dir / "judged", gated = dir / "gated", ungated = dir / "ungated";
  for (const fs::path& work : {judged, gated, ungated}) {
    fs::create_directories(work / "deskew");
    gs::io::write_tum(work / "deskew" / "motion.tum", motion);
    std::ofstream(work / "deskew" / "deskew.json") << R"({"mode": "imu"})";
  }
  // One failed scan of six is beyond max_failed_share: allowed here, and no
  // LiDAR-only rerun, the test is on the gate.
  const std::string allow = "--set allow_unreliable=true --set lidar_only_fallback=false ";
  const auto judged_run = gs::testing::run(odometry_cmd(session, judged, allow));
  ASSERT_EQ(judged_run.exit_code, 0) << judged_run.out;
  ASSERT_EQ(gs::testing::run(odometry_cmd(session, gated, allow + "--set prediction_gate_history=false")).exit_code, 0);
  ASSERT_EQ(gs::testing::run(odometry_cmd(session, ungated, allow + "--set prediction_gate_chi2=0")).exit_code, 0);

  const auto row = [](const fs::path& work, size_t k) { return lines_of(work / "odometry" / "scans.csv")[k + 1]; };
  EXPECT_NE(row(judged, 3).find(",1,prediction_overruled,"), std::string::npos) << row(judged, 3);
  EXPECT_NE(row(gated, 3).find(",0,off_prediction,"), std::string::npos) << row(gated, 3);
  EXPECT_NEAR(scans_column(gated, 9)[3], std::sqrt(3.0) * 0.02, 1e-6);
  EXPECT_EQ(row(ungated, 3).find("off_prediction"), std::string::npos) << row(ungated, 3);
  for (size_t k = 1; k <= 2; ++k) EXPECT_EQ(row(gated, k).find("off_prediction"), std::string::npos) << row(gated, k);
  EXPECT_EQ(read_json(judged / "odometry" / "qa.json")["counts"]["prediction_overruled_scans"], 1)
      << row(judged, 1) << "\n" << row(judged, 2) << "\n" << row(judged, 3) << "\n" << row(judged, 4) << "\n" << row(judged, 5);

  // Scan 2 -> 3: the prediction's 15 cm jump when the gate trusts it, the truth otherwise.
  const auto step = [&](const fs::path& work) -> Eigen::Vector3d {
    const gs::io::Trajectory est = gs::io::read_tum(work / "odometry" / "trajectory.tum");
    return (est[2].T.inverse() * est[3].T).translation();
  };
  const Eigen::Vector3d true_step = (truth[2].T.inverse() * truth[3].T).translation();
  EXPECT_NEAR((step(gated) - true_step).norm(), 0.15, 0.01);
  EXPECT_LT((step(judged) - true_step).norm(), 0.01);
  EXPECT_LT((step(ungated) - true_step).norm(), 0.01);
}

// A deskew motion that runs away (its filter diverged: 3 m/s sideways on top
// of the truth from scan 1 on) fails most scans against its prediction (the
// gate's history check is off here: on its own it already overrules most of
// them); the odometry then runs again LiDAR-only, keeps that run (none
// failed), says so in qa.json, and records its constant-velocity scan
// motion, which the later stages' ScanReader then prefers to deskew's.
// Without the fallback the run is unreliable: exit 4, or with
// allow_unreliable a trajectory farther from the truth.
TEST(Odometry, ADivergedDeskewMotionIsRejectedForTheLidarAlone) {
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 8);
  const gs::io::Trajectory truth = gs::io::read_tum(session / "ground_truth.tum");
  gs::io::Trajectory motion;
  for (const auto& p : truth) {
    Eigen::Isometry3d drift = Eigen::Isometry3d::Identity();
    drift.translation() = Eigen::Vector3d(0, std::max(0.0, p.stamp - truth[1].stamp) * 3.0, 0);
    motion.push_back({p.stamp, drift * p.T});
  }
  const std::string no_history = "--set prediction_gate_history=false ";
  auto work_with_deskew = [&](const std::string& name) {
    const fs::path work = dir / name;
    fs::create_directories(work / "deskew");
    gs::io::write_tum(work / "deskew" / "motion.tum", motion);
    std::ofstream(work / "deskew" / "deskew.json") << R"({"mode": "imu"})";
    return work;
  };
  const fs::path work = work_with_deskew("fallback");
  const auto res = gs::testing::run(odometry_cmd(session, work, no_history));
  ASSERT_EQ(res.exit_code, 0) << res.out;
  const nlohmann::json qa = read_json(work / "odometry" / "qa.json");
  EXPECT_EQ(qa["quality"]["compensation"], "constant_velocity");
  EXPECT_EQ(qa["quality"]["deskew_prediction_rejected"]["kept"], "lidar_only");
  EXPECT_GE(qa["quality"]["deskew_prediction_rejected"]["failed_scans_with_deskew"].get<int>(), 5);
  EXPECT_EQ(qa["quality"]["deskew_prediction_rejected"]["failed_scans_lidar_only"].get<int>(), 0);
  ASSERT_TRUE(fs::exists(work / "odometry" / "scan_motion.csv"));
  EXPECT_EQ(gs::io::ScanReader(gs::io::open_session(session), work).motion_source(), "odometry/scan_motion.csv");

  EXPECT_EQ(gs::testing::run(odometry_cmd(session, work_with_deskew("gated"), no_history +
                                          "--set lidar_only_fallback=false")).exit_code, 4);
  const fs::path kept = work_with_deskew("kept");
  ASSERT_EQ(gs::testing::run(odometry_cmd(session, kept, no_history +
                                          "--set lidar_only_fallback=false --set allow_unreliable=true")).exit_code, 0);
  const double lidar_only_m = max_absolute_error(gs::io::read_tum(work / "odometry" / "trajectory.tum"), truth).first;
  const double deskew_m = max_absolute_error(gs::io::read_tum(kept / "odometry" / "trajectory.tum"), truth).first;
  EXPECT_LT(lidar_only_m, 0.5 * deskew_m);
}

// Of the ICP, deskew's prediction and the ICP's history, the one the other
// two contradict loses; a history that sides with neither leaves the gate's
// verdict (the ICP loses), as do the first scans, which have no history.
TEST(Odometry, TheGateJudgesByTheRecentHistory) {
  using gs::odometry::GateVerdict;
  using gs::odometry::judge_prediction;
  const double t = 27.86;
  EXPECT_EQ(judge_prediction(5, 500, 500, t), GateVerdict::agree);
  EXPECT_EQ(judge_prediction(100, 3, 90, t), GateVerdict::prediction_off);  // the prediction jumped
  EXPECT_EQ(judge_prediction(100, 95, 2, t), GateVerdict::icp_off);         // the ICP jumped (a tunnel)
  EXPECT_EQ(judge_prediction(100, 60, 60, t), GateVerdict::icp_off);        // nobody agrees
  EXPECT_EQ(judge_prediction(100, 3, 3, t), GateVerdict::icp_off);          // history too loose to tell
}

// The prediction's consistency: χ²₆ draws under a consistent σ keep the
// scale at 1, and a few outliers (the tunnel scans the gate is for) do not
// widen it; draws whose variance is 4× the nominal give about 4; fewer than
// ten distances, 1; window 0, always 1.
// The hold's noise check reads the 90 % quantile of the last values: of
// 1..100 in a window of 50, the last 50 (51..100), whose 90 % is ~95; a
// single outlier does not move it.
TEST(Odometry, TheHoldsNoiseQuantileFollowsTheLastDepartures) {
  gs::odometry::PredictionScale departures(50);
  EXPECT_EQ(departures.quantile90(), 0.0);  // fewer than 10: no check
  for (int i = 1; i <= 100; ++i) departures.add(double(i));
  EXPECT_NEAR(departures.quantile90(), 95.0, 1.0);
  gs::odometry::PredictionScale steady(50);
  for (int i = 0; i < 49; ++i) steady.add(2.0);
  steady.add(1000.0);
  EXPECT_EQ(steady.quantile90(), 2.0);
}

TEST(Odometry, PredictionScaleFollowsTheRecentDistances) {
  std::mt19937 rng(7);
  std::chi_squared_distribution<double> chi2(6.0);
  gs::odometry::PredictionScale consistent(50), wide(50), few(50), off(0);
  for (int i = 0; i < 400; ++i) {
    const double d2 = chi2(rng);
    consistent.add(i % 25 == 0 ? 400.0 : d2);  // one scan in 25 far off
    wide.add(4.0 * d2);
    off.add(4.0 * d2);
    if (i < 9) few.add(100.0);
  }
  EXPECT_LT(consistent.scale(), 1.3);
  EXPECT_NEAR(wide.scale(), 4.0, 1.2);
  EXPECT_EQ(few.scale(), 1.0);
  EXPECT_EQ(off.scale(), 1.0);
}

// A prediction off by more than its σ on every scan (each increment's yaw
// 0.6°, six times deskew's 0.1°: a gyro scale error in a long turn), while
// the ICP follows the truth. With a fixed gate (window 0) nearly every scan
// fails and keeps the prediction; with the gate checked against the ICP,
// only the first ones, before ten distances are in, and the run ends nearer
// the truth. A prediction that is the truth widens nothing.
TEST(Odometry, APredictionOffByMoreThanItsSigmaWidensTheGate) {
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 30);
  const gs::io::Trajectory truth = gs::io::read_tum(session / "ground_truth.tum");
  auto work_with = [&](const std::string& name, double yaw_deg_per_scan) {
    gs::io::Trajectory motion;
    for (size_t k = 0; k < truth.size(); ++k)
      motion.push_back({truth[k].stamp, truth[k].T * Eigen::AngleAxisd(yaw_deg_per_scan * kDeg * double(k),
                                                                       Eigen::Vector3d::UnitZ())});
    const fs::path work = dir / name;
    fs::create_directories(work / "deskew");
    gs::io::write_tum(work / "deskew" / "motion.tum", motion);
    std::ofstream(work / "deskew" / "deskew.json") << R"({"mode": "imu"})";
    return work;
  };
  const std::string allow = "--set allow_unreliable=true --set lidar_only_fallback=false --set prediction_gate_history=false ";
  const fs::path fixed = work_with("fixed", 0.6), checked = work_with("checked", 0.6), exact = work_with("exact", 0.0);
  ASSERT_EQ(gs::testing::run(odometry_cmd(session, fixed, allow + "--set prediction_gate_window=0")).exit_code, 0);
  const auto res = gs::testing::run(odometry_cmd(session, checked, allow));
  ASSERT_EQ(res.exit_code, 0) << res.out;
  ASSERT_EQ(gs::testing::run(odometry_cmd(session, exact, allow)).exit_code, 0);

  const auto qa = [](const fs::path& work) { return read_json(work / "odometry" / "qa.json"); };
  EXPECT_GE(qa(fixed)["counts"]["off_prediction_scans"].get<int>(), 25);
  EXPECT_LE(qa(checked)["counts"]["off_prediction_scans"].get<int>(), 11);
  EXPECT_GT(qa(checked)["quality"]["prediction_gate"]["scale_max"].get<double>(), 2.0);
  EXPECT_NE(res.out.find("farther from the ICP than its sigma says"), std::string::npos) << res.out;
  EXPECT_EQ(qa(exact)["quality"]["prediction_gate"]["widened_scans"].get<int>(), 0);
  const auto error_of = [&](const fs::path& work) {
    return max_absolute_error(gs::io::read_tum(work / "odometry" / "trajectory.tum"), truth).second;
  };
  EXPECT_LT(error_of(checked), 0.5 * error_of(fixed));
}

// Without deskew, a registration that stops the platform within a scan is
// held to its acceleration limit (off the constant-velocity prediction by
// more than max_accel dt²). Scans 6..9 of the box session are copies
// of scan 5, as a featureless corridor whose only axial cue moves with the
// sensor would look: the ICP says the 3 m/s drive stopped (30 m/s² in one
// scan, beyond the 15 m/s² limit). With hold_translation the translation is
// the constant-velocity prediction's (flag held_translation), without it the
// trajectory stops.
TEST(Odometry, AStopWithinOneScanIsHeldToTheAccelerationLimit) {
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 10);
  for (int i = 6; i < 10; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "%06d.pcd", i);
    fs::copy_file(session / "lidar" / "000005.pcd", session / "lidar" / name, fs::copy_options::overwrite_existing);
  }
  const fs::path held = dir / "held", free_run = dir / "free";
  deskew_off(session, held);
  deskew_off(session, free_run);
  ASSERT_EQ(gs::testing::run(odometry_cmd(session, held)).exit_code, 0);
  ASSERT_EQ(gs::testing::run(odometry_cmd(session, free_run, "--set limits.hold_translation=false")).exit_code, 0);
  const auto step = [](const fs::path& work, size_t k) {
    const gs::io::Trajectory est = gs::io::read_tum(work / "odometry" / "trajectory.tum");
    return (est[k - 1].T.inverse() * est[k].T).translation().norm();
  };
  for (size_t k = 6; k < 10; ++k) {
    EXPECT_NEAR(step(held, k), 0.3, 0.03) << "scan " << k;
    EXPECT_LT(step(free_run, k), 0.05) << "scan " << k;
    EXPECT_NE(lines_of(held / "odometry" / "scans.csv")[k + 1].find("held_translation"), std::string::npos) << k;
  }
  for (size_t k = 2; k < 6; ++k)
    EXPECT_EQ(lines_of(held / "odometry" / "scans.csv")[k + 1].find("held_translation"), std::string::npos) << k;
}

// A run whose registrations mostly fail (one ICP iteration, no settling) is
// unreliable: exit 4, no qa.json, the message names scans.csv; with
// allow_unreliable it finishes with the warning. The box session's ordinary
// run (above) passes the check.
TEST(Odometry, AnUnreliableRunStopsWithExitFour) {
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 8);
  const fs::path work = dir / "work";
  const std::string broken = "--set icp.max_iterations=1 --set icp.settled_factor=1 --set coarse_kernel_scale_m=0 "
                             "--set icp.convergence_translation_m=1e-9 --set icp.convergence_rotation_deg=1e-9 "
                             "--set keep_supported_unconverged=false";
  const auto res = gs::testing::run(odometry_cmd(session, work, broken));
  EXPECT_EQ(res.exit_code, 4) << res.out;
  EXPECT_NE(res.out.find("odometry unreliable"), std::string::npos) << res.out;
  EXPECT_NE(res.out.find("scans.csv"), std::string::npos) << res.out;
  EXPECT_FALSE(fs::exists(work / "odometry" / "qa.json"));
  EXPECT_TRUE(fs::exists(work / "odometry" / "scans.csv"));  // left for inspection
  const auto again = gs::testing::run(odometry_cmd(session, work, broken + " --set allow_unreliable=true"));
  ASSERT_EQ(again.exit_code, 0) << again.out;
  const nlohmann::json qa = read_json(work / "odometry" / "qa.json");
  EXPECT_NE(qa["warnings"].dump().find("ODOMETRY UNRELIABLE"), std::string::npos);
}

// Deskew's prediction over a gap of dropped scans is looser in proportion;
// the constant-velocity one is already the wipe.
TEST(Odometry, FailureCovarianceGrowsWithTheGapUnderDeskew) {
  const gs::odometry::OdometryConfig c;
  const double one = gs::odometry::failure_covariance(c, true)(3, 3);
  EXPECT_NEAR(std::sqrt(one), c.failure_sigma_deskew_translation_m, 1e-12);
  EXPECT_NEAR(gs::odometry::failure_covariance(c, true, 3.0)(3, 3), 9.0 * one, 1e-12);
  EXPECT_NEAR(gs::odometry::failure_covariance(c, true, 0.5)(3, 3), one, 1e-12);
  EXPECT_NEAR(gs::odometry::failure_covariance(c, true, 1.2)(3, 3), one, 1e-12);  // jitter, not a gap
  EXPECT_NEAR(std::sqrt(gs::odometry::failure_covariance(c, false, 3.0)(3, 3)), c.failure_sigma_translation_m, 1e-12);
}

// Fused with the prediction's roll and pitch: an estimate 0.02° off in roll
// with σ 0.01° meets a prediction of σ 0.01° halfway; its yaw and
// translation, which the prediction does not hold, stay.
TEST(Odometry, FusingThePredictionsTiltMovesOnlyRollAndPitch) {
  const Eigen::Isometry3d T_pred = gs::se3_exp((gs::Vector6d() << 0.001, -0.002, 0.03, 0.5, 0.01, 0.0).finished());
  const gs::Vector6d d = (gs::Vector6d() << 0.02 * kDeg, -0.04 * kDeg, 0.01 * kDeg, 0.003, 0.002, -0.001).finished();
  Eigen::Isometry3d T = T_pred * gs::se3_exp(d);
  gs::Matrix6d cov = gs::Matrix6d::Zero();
  cov.diagonal() << std::pow(0.01 * kDeg, 2), std::pow(0.01 * kDeg, 2), std::pow(0.01 * kDeg, 2), 1e-6, 1e-6, 1e-6;
  gs::odometry::fuse_prediction_tilt(T_pred, 0.01 * kDeg, &T, &cov);
  const gs::Vector6d f = gs::se3_log(T_pred.inverse() * T);
  EXPECT_NEAR(f[0], 0.5 * d[0], 1e-9);
  EXPECT_NEAR(f[1], 0.5 * d[1], 1e-9);
  for (int i = 2; i < 6; ++i) EXPECT_NEAR(f[i], d[i], 1e-9) << i;
  EXPECT_NEAR(std::sqrt(cov(0, 0)), 0.01 * kDeg / std::sqrt(2.0), 1e-12);
  EXPECT_NEAR(cov(3, 3), 1e-6, 1e-15);
}

// The constant-velocity twist smoothed as a local-level model. A walker's
// shake aliased by the scan rate, white noise of 0.15 rad/s on a slow turn,
// is averaged out (the estimate's error a third of the noise's or less); a
// car's accelerating turn without noise keeps gain 1 and follows the
// increments exactly; a twist that wanders much more than its noise (a
// random walk of 0.2 per scan against noise of 0.01) keeps a gain near 1;
// window 0 is always the last increment.
TEST(Odometry, TheTwistSmootherAveragesAShakeAndFollowsASmoothDrive) {
  using gs::Vector6d;
  std::mt19937 rng(3);
  std::normal_distribution<double> unit(0.0, 1.0);
  gs::odometry::TwistSmoother walk(50), ramp(50), wander(50), off(0);
  double walk_err2 = 0, noise2 = 0;
  int n = 0;
  Vector6d wandering = Vector6d::Zero();
  for (int k = 0; k < 300; ++k) {
    Vector6d truth = Vector6d::Zero();
    truth[2] = 0.1;  // a slow turn [rad/s]
    Vector6d m = truth;
    for (int a = 0; a < 6; ++a) m[a] += 0.15 * unit(rng);
    const Vector6d est = walk.update(m);
    off.update(m);
    if (k >= 100) {
      walk_err2 += (est - truth).squaredNorm();
      noise2 += (m - truth).squaredNorm();
      ++n;
    }
    Vector6d smooth = Vector6d::Zero();
    smooth[2] = 0.01 * k;        // yaw rate ramping up, 0.1 rad/s² at 10 Hz
    smooth[3] = 2.0 + 0.02 * k;  // accelerating, 0.2 m/s²
    EXPECT_TRUE(ramp.update(smooth).isApprox(smooth, 1e-12)) << k;
    Vector6d seen = wandering;
    for (int a = 0; a < 6; ++a) {
      wandering[a] += 0.2 * unit(rng);
      seen[a] = wandering[a] + 0.01 * unit(rng);
    }
    wander.update(seen);
  }
  EXPECT_LT(std::sqrt(walk_err2 / n), std::sqrt(noise2 / n) / 3);
  EXPECT_LT(walk.gain().maxCoeff(), 0.3);
  EXPECT_GT(wander.gain().minCoeff(), 0.8);
  EXPECT_EQ(off.gain(), Vector6d::Ones());
  EXPECT_EQ(ramp.gain(), Vector6d::Ones());
}

// A registration in a ramp's tunnel: its translation σ is 3 cm along the
// axis (x, turned 30° in the plane) and 3 mm across. Fused with a
// constant-velocity prediction of 1 cm σ, the estimate moves towards the
// prediction along the axis by the Kalman weight 9 / (9 + 1) and not at all
// across it; where every σ is below the prediction's nothing moves.
TEST(Odometry, TheTranslationFusesWithThePredictionOnlyAlongOpenDirections) {
  const Eigen::Vector3d axis(std::cos(0.5236), std::sin(0.5236), 0.0), across(-axis.y(), axis.x(), 0.0);
  gs::Matrix6d cov = gs::Matrix6d::Identity() * 1e-8;
  cov.bottomRightCorner<3, 3>() = 0.03 * 0.03 * axis * axis.transpose() +
                                  0.003 * 0.003 * (Eigen::Matrix3d::Identity() - axis * axis.transpose());
  Eigen::Isometry3d T_pred = Eigen::Isometry3d::Identity();
  T_pred.translation() = Eigen::Vector3d(0.30, 0.0, 0.0);
  Eigen::Isometry3d T_est = T_pred;
  T_est.translation() += 0.12 * axis + 0.004 * across;  // slid 12 cm along the tunnel
  const Eigen::Isometry3d T_icp = T_est;
  ASSERT_TRUE(gs::odometry::fuse_open_directions(T_pred, 0.01, cov, &T_est));
  const Eigen::Vector3d moved = T_est.translation() - T_icp.translation();
  EXPECT_NEAR(moved.dot(axis), -0.12 * 0.9, 1e-9);
  EXPECT_NEAR(moved.dot(across), 0.0, 1e-9);
  EXPECT_NEAR(moved.z(), 0.0, 1e-9);
  EXPECT_TRUE(T_est.linear().isApprox(T_icp.linear()));
  gs::Matrix6d fixed = gs::Matrix6d::Identity() * 0.005 * 0.005;  // every direction fixed by the scene
  Eigen::Isometry3d T_fixed = T_icp;
  EXPECT_FALSE(gs::odometry::fuse_open_directions(T_pred, 0.01, fixed, &T_fixed));
  EXPECT_TRUE(T_fixed.isApprox(T_icp, 0.0));
}
