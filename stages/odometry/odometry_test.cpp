#include "stages/odometry/odometry.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <random>
#include <sstream>

#include "io/json_artifact.hpp"
#include "io/lidar_calibration.hpp"
#include "io/pcd.hpp"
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


TEST(Odometry, BoxSessionFollowsTheGroundTruthWithValidOutputs) {
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 8);
  const fs::path work = dir / "work";
  deskew_off(session, work);
  const auto res = gs::testing::run(odometry_cmd(session, work));
  ASSERT_EQ(res.exit_code, 0) << res.out;

  const auto est = gs::io::read_tum(work / "odometry" / "trajectory.tum");
  const auto gt = gs::io::read_tum(session / "ground_truth.tum");
  ASSERT_EQ(est.size(), 8u);
  EXPECT_TRUE(est.front().T.isApprox(Eigen::Isometry3d::Identity()));
  for (size_t k = 0; k < est.size(); ++k) EXPECT_DOUBLE_EQ(est[k].stamp, gt[k].stamp);
  const auto [dt, dr] = max_absolute_error(est, gt);
  EXPECT_LT(dt, 0.01);
  EXPECT_LT(dr, 0.1);

  const nlohmann::json edges = read_json(work / "odometry" / "edges.json");
  EXPECT_EQ(gs::testing::schema_errors(edges, "odometry_edges.schema.json"), "");
  ASSERT_EQ(edges["edges"].size(), 7u);
  EXPECT_EQ(edges["edges"][0]["from"], 0);
  EXPECT_EQ(edges["edges"][0]["to"], 1);
  EXPECT_EQ(edges["edges"][0]["cov"].size(), 36u);

  const nlohmann::json qa = read_json(work / "odometry" / "qa.json");
  EXPECT_EQ(gs::testing::schema_errors(qa, "qa.schema.json"), "");
  EXPECT_EQ(qa["quality"]["compensation"], "none");
  EXPECT_EQ(qa["counts"]["scans_time_recorded"], 8);
  EXPECT_EQ(qa["counts"]["scans_uncompensated"], 8);
  ASSERT_TRUE(qa["quality"]["nees"].is_object());
  EXPECT_EQ(qa["quality"]["nees"]["edges"], 7);
  EXPECT_TRUE(qa["quality"]["ms_per_scan"].contains("p95"));

  const auto scans = lines_of(work / "odometry" / "scans.csv");
  ASSERT_EQ(scans.size(), 9u);
  EXPECT_EQ(scans[0],
            "scan,stamp,points_in,points_used,map_points,iterations,residual_m,inliers,overlap,"
            "sigma_pos_m,ms,converged,flag,ms_read,ms_icp,ms_map,point_time,azimuth_coverage");
  EXPECT_TRUE(qa["quality"]["ms_per_scan_parts"].contains("icp"));
  // No compensation: the twists recorded for the later stages are zeros.
  const auto twists = gs::io::read_scan_twists(work / "odometry" / "scan_motion.csv");
  ASSERT_EQ(twists.size(), 8u);
  for (const auto& t : twists) EXPECT_EQ(t.norm(), 0.0);
}

TEST(Odometry, ConstantVelocityCompensationRecordsTheMotionItUsed) {
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 6);
  const gs::io::Session opened = gs::io::open_session(session);
  struct Variant {
    const char* name;
    const char* sets;
    bool again, mid;
  };
  for (const Variant& v : {Variant{"once", "--set odometry.recompensate_cv=false --set odometry.mid_sweep=false", false, false},
                           Variant{"once-mid", "--set odometry.recompensate_cv=false", false, true},
                           Variant{"again", "", true, true}}) {
    const fs::path work = dir / v.name;
    const auto res = gs::testing::run(odometry_cmd(session, work, v.sets));  // no deskew: constant velocity
    ASSERT_EQ(res.exit_code, 0) << res.out;
    const nlohmann::json qa = read_json(work / "odometry" / "qa.json");
    EXPECT_EQ(qa["quality"]["compensation"], "constant_velocity");
    const auto est = gs::io::read_tum(work / "odometry" / "trajectory.tum");
    const auto twists = gs::io::read_scan_twists(work / "odometry" / "scan_motion.csv");
    ASSERT_EQ(twists.size(), 6u);
    EXPECT_EQ(twists[0].norm(), 0.0) << v.name;  // the first scan: no motion known
    // The registration frame of scan k in its stamp's: the middle of the sweep
    // at the scan's own twist (mid_sweep), else the stamp's.
    auto T_stamp_reg = [&](size_t k) {
      if (!v.mid) return Eigen::Isometry3d(Eigen::Isometry3d::Identity());
      const gs::PointCloud scan = gs::io::read_scan(opened, k);
      const auto [lo, hi] = std::minmax_element(scan.time_s.begin(), scan.time_s.end());
      return gs::se3_exp(0.5 * double(*lo + *hi) * twists[k]);
    };
    for (size_t k = 2; k < est.size(); ++k) {
      EXPECT_GT(twists[k][3], 1.0) << v.name << " scan " << k;  // moving forward
      if (v.again) continue;  // its own increment's twist, from the first registration (not recorded)
      // Once: ξ = Log(T_{k-2,k-1}) / dt, the previous increment's between
      // registration frames; none for scan 1.
      const double dt = est[k - 1].stamp - est[k - 2].stamp;
      const Eigen::Isometry3d T_reg = T_stamp_reg(k - 2).inverse() * est[k - 2].T.inverse() * est[k - 1].T * T_stamp_reg(k - 1);
      const gs::Vector6d previous = gs::se3_log(T_reg) / dt;
      EXPECT_LT((twists[k] - previous).norm(), 1e-5) << v.name << " scan " << k;
    }
    if (!v.again) {
      EXPECT_EQ(twists[1].norm(), 0.0) << v.name;
    }
  }
}

// The 90 % quantiles of the per-scan increment errors against the truth,
// translation [m] and rotation [deg].
std::pair<double, double> increment_error_q90(const gs::io::Trajectory& est, const gs::io::Trajectory& gt) {
  std::vector<double> dt, dr;
  for (size_t k = 1; k < est.size() && k < gt.size(); ++k) {
    const Eigen::Isometry3d D = (gt[k - 1].T.inverse() * gt[k].T).inverse() * (est[k - 1].T.inverse() * est[k].T);
    dt.push_back(D.translation().norm());
    dr.push_back(Eigen::AngleAxisd(D.rotation()).angle() * 180.0 / M_PI);
  }
  auto q90 = [](std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return v.empty() ? 0.0 : v[size_t(0.9 * double(v.size() - 1))];
  };
  return {q90(dt), q90(dr)};
}

// LiDAR-only (issue 15): a 16-beam drive through the small garage without
// IMU or wheel, compensated at constant velocity, stays within 1 % of its
// path (before the re-compensation with each scan's own twist: 34.9 m on a
// 101 m path on the whole preset). Registered in the frame at the middle of
// each sweep, a twist's error no longer shifts the scan it compensates: the
// per-scan errors' 90 % quantiles are well below those of the stamp's frame
// (measured 0.008 m / 0.03° against 0.015 m / 0.085°).
TEST(Odometry, SixteenBeamDriveWithoutImuStaysWithinOnePercentOfItsPath) {
  TempDir dir;
  const fs::path session = dir / "s";
  const auto sim = gs::testing::run(gs::testing::bin("simulate").string() + " --preset garage-small --seed 5 --out " +
                                    session.string() + " --log-level warn --set imu.enabled=false " +
                                    "--set wheel.enabled=false --set trajectory.max_scans=130 --set sensor.columns=450 2>&1");
  ASSERT_EQ(sim.exit_code, 0) << sim.out;
  const auto gt = gs::io::read_tum(session / "ground_truth.tum");
  double path_m = 0;
  for (size_t k = 1; k < gt.size(); ++k) path_m += (gt[k].T.translation() - gt[k - 1].T.translation()).norm();
  ASSERT_GT(path_m, 25.0);
  std::pair<double, double> q90_mid, q90_stamp;
  for (const bool mid : {true, false}) {
    const fs::path work = dir / (mid ? "mid" : "stamp");
    const auto res = gs::testing::run(odometry_cmd(session, work, mid ? "" : "--set odometry.mid_sweep=false"));
    ASSERT_EQ(res.exit_code, 0) << res.out;
    const auto est = gs::io::read_tum(work / "odometry" / "trajectory.tum");
    ASSERT_EQ(est.size(), gt.size());
    (mid ? q90_mid : q90_stamp) = increment_error_q90(est, gt);
    if (!mid) continue;
    const auto [trans_m, rot_deg] = max_absolute_error(est, gt);
    EXPECT_LT(trans_m, 0.01 * path_m) << "path " << path_m << " m, largest rotation error " << rot_deg << " deg";
  }
  EXPECT_LT(q90_mid.first, 0.8 * q90_stamp.first);
  EXPECT_LT(q90_mid.second, 0.6 * q90_stamp.second);
}

TEST(Odometry, RangeBasedMaintenanceAlsoTracks) {
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 6);
  const fs::path work = dir / "work";
  deskew_off(session, work);
  const auto res = gs::testing::run(odometry_cmd(session, work, "--set sliding_map.maintenance=range"));
  ASSERT_EQ(res.exit_code, 0) << res.out;
  const auto est = gs::io::read_tum(work / "odometry" / "trajectory.tum");
  const auto gt = gs::io::read_tum(session / "ground_truth.tum");
  const auto [dt, dr] = max_absolute_error(est, gt);
  EXPECT_LT(dt, 0.01);
  EXPECT_LT(dr, 0.1);
  EXPECT_EQ(read_json(work / "odometry" / "qa.json")["quality"]["maintenance"], "range");
}

TEST(Odometry, CorruptScanIsBadInputAndLeavesNoArtifacts) {
  TempDir dir;
  const fs::path session = gs::testing::write_box_session(dir.path(), 5);
  const fs::path work = dir / "work";
  // A finished run first: its artifacts must not survive the failed one.
  ASSERT_EQ(gs::testing::run(odometry_cmd(session, work)).exit_code, 0);
  const fs::path bad = session / "lidar" / "000002.pcd";
  {
    std::ofstream f(bad, std::ios::binary | std::ios::trunc);
    f << "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 100\nHEIGHT 1\n"
         "POINTS 100\nDATA binary\n"
      << std::string(17, '\x01');
  }
  const auto res = gs::testing::run(odometry_cmd(session, work));
  EXPECT_EQ(res.exit_code, 3) << res.out;
  EXPECT_NE(res.out.find("000002.pcd"), std::string::npos) << res.out;
  EXPECT_FALSE(fs::exists(work / "odometry" / "trajectory.tum"));
  EXPECT_FALSE(fs::exists(work / "odometry" / "qa.json"));
  EXPECT_FALSE(fs::exists(work / "odometry" / "edges.json"));
}

// A second pass on calibrated scans (PASSES=2): the calibration file undoes a
// sensor's elevation error before the registration, as io::ScanReader does
// for the later stages. Every point of the box session lowered by 1°, then
// raised by a calibration of +1°, gives the clean session's trajectory.
TEST(Odometry, ACalibrationFileUndoesTheSensorsElevationError) {
  TempDir dir;
  const fs::path clean = gs::testing::write_box_session(dir / "clean", 8);
  const fs::path bent = gs::testing::write_box_session(dir / "bent", 8);
  gs::io::LidarCalibration lower;
  lower.identity = false;
  lower.beams_from = "single";
  lower.elevation_offset_deg = {-1.0};
  const gs::io::Session session = gs::io::open_session(bent);
  for (size_t k = 0; k < session.size(); ++k) {
    gs::PointCloud raw = gs::io::read_scan(session, k);
    gs::io::apply_lidar_calibration(raw, lower);
    gs::io::write_pcd(session.scan_files[k], raw);
  }
  gs::io::LidarCalibration raise = lower;
  raise.elevation_offset_deg = {1.0};
  const fs::path cal = dir / "calibration.json";
  gs::io::write_artifact(cal, gs::io::lidar_calibration_json(raise), "groundslam.lidar_calibration", 1);

  auto trajectory = [&](const fs::path& s, const std::string& name, const std::string& extra) {
    const fs::path work = dir / name;
    deskew_off(s, work);
    const auto res = gs::testing::run(odometry_cmd(s, work, extra));
    EXPECT_EQ(res.exit_code, 0) << res.out;
    return gs::io::read_tum(work / "odometry" / "trajectory.tum");
  };
  const auto truth = gs::io::read_tum(clean / "ground_truth.tum");
  const auto ref = trajectory(clean, "w-clean", "");
  const auto uncorrected = trajectory(bent, "w-bent", "");
  const auto corrected = trajectory(bent, "w-cal", "--set calibration_file=" + cal.string());
  const auto [bent_m, bent_deg] = max_absolute_error(uncorrected, truth);
  const auto [ref_m, ref_deg] = max_absolute_error(ref, truth);
  const auto [same_m, same_deg] = max_absolute_error(corrected, ref);
  EXPECT_GT(bent_m, 3 * ref_m) << "the 1° error must matter for the test to mean anything";
  EXPECT_LT(same_m, 1e-4);
  EXPECT_LT(same_deg, 1e-3);
  const nlohmann::json qa = read_json(dir / "w-cal" / "odometry" / "qa.json");
  EXPECT_NE(qa["inputs"].dump().find("calibration.json"), std::string::npos) << qa["inputs"].dump();

  // A calibration file that is not there: exit 3 naming it, nothing written.
  const auto missing = gs::testing::run(
      odometry_cmd(bent, dir / "w-missing", "--set calibration_file=" + (dir / "nope.json").string()));
  EXPECT_EQ(missing.exit_code, 3) << missing.out;
  EXPECT_NE(missing.out.find("nope.json"), std::string::npos) << missing.out;
  EXPECT_FALSE(fs::exists(dir / "w-missing" / "odometry" / "trajectory.tum"));
}

TEST(Odometry, ConfigRejectsUnknownKeysAndPrintsItsSection) {
  TempDir dir;
  const auto bad = gs::testing::run(gs::testing::bin("odometry").string() +
                                    " --session . --work " + (dir / "w").string() +
                                    " --set icp.max_iterationz=3 2>&1");
  EXPECT_EQ(bad.exit_code, 2) << bad.out;
  const auto print = gs::testing::run(gs::testing::bin("odometry").string() + " --print-config 2>&1");
  ASSERT_EQ(print.exit_code, 0) << print.out;
  EXPECT_EQ(print.out.rfind("odometry:\n", 0), 0u) << print.out;
  EXPECT_NE(print.out.find("vertical_angle_correction_deg: 0"), std::string::npos);
  EXPECT_NE(print.out.find("range_cutoff_m: 80"), std::string::npos);
}

TEST(Odometry, NeesOfExactEdgesIsZeroAndScalesWithTheError) {
  gs::io::Trajectory truth;
  std::vector<gs::odometry::Edge> edges;
  for (int k = 0; k < 4; ++k)
    truth.push_back({0.1 * k, gs::make_pose(Eigen::Vector3d(k, 0.1 * k, 0),
                                            Eigen::Quaterniond(Eigen::AngleAxisd(0.05 * k, Eigen::Vector3d::UnitZ())))});
  for (size_t k = 1; k < truth.size(); ++k) {
    gs::odometry::Edge e;
    e.from = k - 1;
    e.to = k;
    e.T_from_to = truth[k - 1].T.inverse() * truth[k].T;
    e.covariance = gs::Matrix6d::Identity() * 1e-4;  // σ = 1 cm, 0.01 rad
    edges.push_back(e);
  }
  EXPECT_NEAR(gs::odometry::relative_nees(edges, truth).mean, 0.0, 1e-12);
  // A 1 cm error along x of every edge: NEES = (0.01)² / 1e-4 = 1.
  gs::Vector6d xi = gs::Vector6d::Zero();
  xi[3] = 0.01;
  for (auto& e : edges) e.T_from_to = e.T_from_to * gs::se3_exp(xi);
  const auto nees = gs::odometry::relative_nees(edges, truth);
  EXPECT_EQ(nees.edges, 3u);
  EXPECT_NEAR(nees.mean, 1.0, 1e-6);
  EXPECT_NEAR(nees.mean_per_dof, 1.0 / 6.0, 1e-6);
}

// Real data (issue 8): KITTI 05, frames 0–9, with the KITTI profile.
TEST(OdometryRealData, Kitti05HeadFrameToFrameWithinTwoCentimetresAndATenthOfADegree) {
  GS_REQUIRE_SHARED_DATA();
  const fs::path session = gs::testing::shared_data() / "kitti-05-head" / "sequences" / "05";
  ASSERT_TRUE(fs::exists(session / "velodyne")) << session;
  TempDir dir;
  const fs::path work = dir / "work";
  const auto res = gs::testing::run(
      odometry_cmd(session, work, "--config " + (gs::testing::source_dir() / "config" / "kitti.yaml").string()));
  ASSERT_EQ(res.exit_code, 0) << res.out;
  const auto est = gs::io::read_tum(work / "odometry" / "trajectory.tum");
  const auto gt = gs::io::read_ground_truth(gs::io::open_session(session));
  ASSERT_EQ(est.size(), 10u);
  ASSERT_EQ(gt.size(), 10u);
  for (size_t k = 1; k < est.size(); ++k) {
    const Eigen::Isometry3d rel_est = est[k - 1].T.inverse() * est[k].T;
    const Eigen::Isometry3d rel_gt = gt[k - 1].T.inverse() * gt[k].T;
    const Eigen::Isometry3d err = rel_gt.inverse() * rel_est;
    EXPECT_LT(err.translation().norm(), 0.02) << "frame " << k;
    EXPECT_LT(gs::rotation_angle(err.linear()) / kDeg, 0.1) << "frame " << k;
  }
  const nlohmann::json qa = read_json(work / "odometry" / "qa.json");
  EXPECT_EQ(qa["quality"]["compensation"], "none");
  EXPECT_EQ(qa["config"]["sliding_map"]["range_cutoff_m"], 80.0);
  // KITTI's scans are compensated already: the recorded twists are zeros.
  for (const auto& t : gs::io::read_scan_twists(work / "odometry" / "scan_motion.csv"))
    EXPECT_EQ(t.norm(), 0.0);
}
