#include "stages/calibrate/calibrate.hpp"

#include <gtest/gtest.h>

#include "io/lidar_calibration.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"
#include "tests/testing.hpp"

#include <cmath>
#include <cstdio>
#include <random>

namespace gs::calibrate {
namespace {
constexpr double kDeg = M_PI / 180.0;

// A spinning sensor over the floor z = 0 with known beam errors: the ray
// leaves along the TRUE elevation, the range is measured long by the bias
// law, the point is reported along the NOMINAL elevation (as the simulator).
struct Sensor {
  std::vector<double> nominal_deg, offset_deg;  // offset = true − nominal
  double c1 = 0.0, c2 = 0.2;                    // β = c1 x + c2 x²: 0.2 m (α/90°)²
  double noise_m = 0.02;
  int columns = 720;
};

Sensor make_sensor() {
  Sensor s;
  std::mt19937 rng(5);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int b = 0; b < 32; ++b) {
    s.nominal_deg.push_back(-30.0 + 40.0 * b / 31.0);
    s.offset_deg.push_back(-0.2 + 0.05 * n(rng));
  }
  return s;
}

PointCloud floor_scan(const Sensor& s, const Eigen::Isometry3d& T_world_lidar, double max_range_m, std::mt19937& rng) {
  std::normal_distribution<double> noise(0.0, s.noise_m);
  PointCloud c;
  const Eigen::Vector3d o = T_world_lidar.translation();
  for (int col = 0; col < s.columns; ++col) {
    const double az = 2 * M_PI * col / s.columns;
    for (size_t b = 0; b < s.nominal_deg.size(); ++b) {
      const double e_true = (s.nominal_deg[b] + s.offset_deg[b]) * kDeg, e_nom = s.nominal_deg[b] * kDeg;
      const Eigen::Vector3d u_true(std::cos(e_true) * std::cos(az), std::cos(e_true) * std::sin(az), std::sin(e_true));
      const Eigen::Vector3d d = T_world_lidar.linear() * u_true;
      if (d.z() > -1e-3) continue;
      const double r = -o.z() / d.z();
      if (r > max_range_m) continue;
      const double x = std::acos(std::abs(d.z())) / (M_PI / 2);
      const double rho = r + s.c1 * x + s.c2 * x * x + noise(rng);
      c.xyz.push_back((rho * Eigen::Vector3d(std::cos(e_nom) * std::cos(az), std::cos(e_nom) * std::sin(az),
                                             std::sin(e_nom)))
                          .cast<float>());
      c.ring.push_back(uint16_t(b));
    }
  }
  return c;
}

// Scans from several heights and tilts (a vehicle on ramps and over bumps):
// each beam sees the floor at several ranges and incidences.
std::vector<GroundSample> samples_of(const Sensor& s, double max_range_m, const CalibrateConfig& config) {
  std::mt19937 rng(7);
  std::vector<GroundSample> out;
  const std::vector<FloorPlane> floors = {FloorPlane{0, Eigen::Vector3d::UnitZ(), 0.0}};
  int k = 0;
  for (double h : {1.2, 1.8, 2.4, 3.0})
    for (double pitch : {-8.0, -4.0, 0.0, 4.0, 8.0})
      for (double roll : {-3.0, 3.0}) {
        Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
        T.linear() = (Eigen::AngleAxisd(roll * kDeg, Eigen::Vector3d::UnitX()) *
                      Eigen::AngleAxisd(pitch * kDeg, Eigen::Vector3d::UnitY()))
                         .toRotationMatrix();
        T.translation() = Eigen::Vector3d(3.0 * k, 0, h);
        const PointCloud c = floor_scan(s, T, max_range_m, rng);
        std::vector<int> beam(c.ring.begin(), c.ring.end());
        sample_scan(c, c, beam, T, floors, k++, config, out);
      }
  return out;
}

CalibrateConfig test_config() {
  CalibrateConfig c;
  c.points_per_scan = 20000;
  return c;
}

// The common offset and the law are recovered within their σ when the beams share one offset
// (the first, tied fit's model); per-beam scatter is the next test's.
TEST(Calibrate, RecoversElevationOffsetsAndBiasLawWithinSigma) {
  Sensor s = make_sensor();
  for (double& o : s.offset_deg) o = -0.2;
  const CalibrateConfig config = test_config();
  const Estimate e = estimate(samples_of(s, 60.0, config), 32, config);
  ASSERT_FALSE(e.refused) << e.reason;
  double truth_mean = 0;
  int observed = 0;
  for (size_t b = 0; b < 32; ++b) {
    if (!e.beam_observed[b]) continue;
    ++observed;
    truth_mean += s.offset_deg[b];
    EXPECT_NEAR(e.offset_deg[b], s.offset_deg[b], 0.03) << "beam " << b;  // the issue's per-beam target
    EXPECT_LT(e.offset_sigma_deg[b], 0.02);
  }
  ASSERT_GT(observed, 10);
  truth_mean /= observed;
  EXPECT_NEAR(e.common_deg, truth_mean, 3 * e.common_sigma_deg + 1e-4);
  for (double a : {45.0, 80.0}) {
    const double x = a / 90.0, truth = s.c1 * x + s.c2 * x * x;
    EXPECT_NEAR(e.bias_at_m(a), truth, 3 * e.bias_sigma_at_m(a) + 1e-4) << a << " deg";
    EXPECT_LT(e.bias_sigma_at_m(a), 0.2 * truth) << a << " deg";
  }
  EXPECT_LT(e.rms_after_m, e.rms_before_m);
}

// Another unit: beams tilted up, ranges short at grazing (the matrix's demo32-lidar-errors law).
TEST(Calibrate, RecoversAShortCosineLawAndUpwardBeams) {
  Sensor s = make_sensor();
  for (double& o : s.offset_deg) o = 0.25;
  // −0.2 m (1 − cos α) as c1 x + c2 x² is approximate: the test asks 20 % at 45° and 80°.
  const CalibrateConfig config = test_config();
  s.c1 = -0.2 * 0.145, s.c2 = -0.2 * 0.883;
  const Estimate e = estimate(samples_of(s, 60.0, config), 32, config);
  ASSERT_FALSE(e.refused) << e.reason;
  EXPECT_NEAR(e.common_deg, 0.25, 0.03);
  for (double a : {45.0, 80.0}) {
    const double truth = -0.2 * (1 - std::cos(a * kDeg));
    EXPECT_NEAR(e.bias_at_m(a), truth, 0.2 * std::abs(truth)) << a << " deg";
  }
}

TEST(Calibrate, AFloorSeenOnlyWithinFiveMetresIsRefused) {
  const Sensor s = make_sensor();
  const CalibrateConfig config = test_config();
  const Estimate e = estimate(samples_of(s, 5.0, config), 32, config);
  EXPECT_TRUE(e.refused);
  EXPECT_NE(e.reason.find("close by"), std::string::npos) << e.reason;
  EXPECT_TRUE(e.offset_deg.empty());  // a refusal, not a number
}

// The calibration applied on read (io::apply_lidar_calibration, as ScanReader does): the true
// calibration puts a level floor seen through the sensor's errors back on its plane.
TEST(Calibrate, TheTrueCalibrationFlattensTheFloor) {
  const Sensor s = make_sensor();
  std::mt19937 rng(9);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = Eigen::Vector3d(0, 0, 1.8);
  Sensor clean = s;
  clean.noise_m = 0.0;
  PointCloud c = floor_scan(clean, T, 40.0, rng);
  io::LidarCalibration cal;
  cal.identity = false;
  cal.elevation_offset_deg = s.offset_deg;
  cal.bias_c1_m = s.c1, cal.bias_c2_m = s.c2;
  auto rms_height = [](const PointCloud& p) {
    double s2 = 0;
    for (const auto& q : p.xyz) s2 += std::pow(q.z() + 1.8, 2);
    return std::sqrt(s2 / double(p.size()));
  };
  const double before = rms_height(c);
  const std::vector<float> alpha = io::incidence_angles(c, cal);
  int known = 0;
  for (size_t i = 0; i < c.size(); ++i)
    if (std::isfinite(alpha[i])) {
      ++known;
      const double truth = std::acos(1.8 / double(c.xyz[i].norm()));  // ≈, the reported point
      EXPECT_NEAR(alpha[i], truth, 3 * kDeg) << i;
    }
  EXPECT_GT(known, int(c.size()) * 9 / 10);
  io::apply_lidar_calibration(c, cal);
  const double after = rms_height(c);
  EXPECT_GT(before, 0.03);
  EXPECT_LT(after, 0.1 * before) << before;
}

// The stage (off by default): the identity calibration and a qa.json valid against the schemas,
// read back by io as the identity; on, without a loop-close or optimize trajectory: exit 3.
TEST(Calibrate, StageWritesTheIdentityWhenDisabledAndValidArtifacts) {
  gs::testing::TempDir dir;
  const auto session = gs::testing::write_box_session(dir.path(), 3);
  const auto work = dir / "work";
  const auto r = gs::testing::run(gs::testing::bin("calibrate").string() + " --session " + session.string() +
                                  " --work " + work.string());
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const auto cal = nlohmann::json::parse(gs::read_file(work / "calibrate" / "calibration.json"));
  EXPECT_EQ(gs::testing::schema_errors(cal, "calibration.schema.json"), "");
  const auto qa = nlohmann::json::parse(gs::read_file(work / "calibrate" / "qa.json"));
  EXPECT_EQ(gs::testing::schema_errors(qa, "qa.schema.json"), "");
  EXPECT_FALSE(qa["quality"]["enabled"].get<bool>());
  EXPECT_TRUE(io::work_calibration(work).identity);
  const auto on = gs::testing::run(gs::testing::bin("calibrate").string() + " --session " + session.string() +
                                   " --work " + work.string() + " --set calibrate.enabled=true");
  EXPECT_EQ(on.exit_code, 3) << on.out;

  // take_file (pass 2 of make map PASSES=2): the calibration given, as it is, without the floors.
  io::LidarCalibration given;
  given.identity = false;
  given.elevation_offset_deg = {-0.2, -0.25, -0.1};
  given.bias_c2_m = 0.2;
  gs::write_file_atomic(dir / "given.json", io::lidar_calibration_json(given).dump());
  const auto taken = gs::testing::run(gs::testing::bin("calibrate").string() + " --session " + session.string() +
                                      " --work " + work.string() + " --set calibrate.enabled=true --set take_file=" +
                                      (dir / "given.json").string());
  ASSERT_EQ(taken.exit_code, 0) << taken.out;
  const io::LidarCalibration back = io::work_calibration(work);
  EXPECT_FALSE(back.identity);
  EXPECT_EQ(back.elevation_offset_deg, given.elevation_offset_deg);
  EXPECT_DOUBLE_EQ(back.bias_c2_m, 0.2);
  const auto taken_qa = nlohmann::json::parse(gs::read_file(work / "calibrate" / "qa.json"));
  EXPECT_EQ(gs::testing::schema_errors(taken_qa, "qa.schema.json"), "");
  EXPECT_EQ(taken_qa["quality"]["taken_from"], (dir / "given.json").string());
  const auto missing = gs::testing::run(gs::testing::bin("calibrate").string() + " --session " + session.string() +
                                        " --work " + work.string() + " --set calibrate.enabled=true --set take_file=" +
                                        (dir / "nope.json").string() + " 2>&1");
  EXPECT_EQ(missing.exit_code, 3) << missing.out;
  EXPECT_NE(missing.out.find("nope.json"), std::string::npos) << missing.out;
}

TEST(Calibrate, CalibrationJsonRoundTripsAndMatchesItsSchema) {
  io::LidarCalibration c;
  c.identity = false;
  c.elevation_offset_deg = {-0.2, -0.25};
  c.bias_c1_m = 0.01, c.bias_c2_m = 0.19;
  const nlohmann::json j = io::lidar_calibration_json(c);
  EXPECT_EQ(gs::testing::schema_errors(j, "calibration.schema.json"), "");
  gs::testing::TempDir dir;
  gs::write_file_atomic(dir / "c.json", j.dump());
  const io::LidarCalibration back = io::read_lidar_calibration(dir / "c.json");
  EXPECT_EQ(back.elevation_offset_deg, c.elevation_offset_deg);
  EXPECT_DOUBLE_EQ(back.range_bias_m(M_PI / 2), 0.2);
  gs::write_file_atomic(dir / "bad.json", R"({"schema": "groundslam.lidar_calibration", "version": 1})");
  EXPECT_THROW(io::read_lidar_calibration(dir / "bad.json"), InputError);
}


// Poses as the garage-demo drive: most scans level 1.8 m over their floor, the rest on ramps
// pitched up to ±7° at 1.8-4.8 m over the floor below (the matrix sessions' ground truth).
std::vector<GroundSample> garage_samples(const Sensor& s, double level_share, const CalibrateConfig& config, int seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<GroundSample> out;
  const std::vector<FloorPlane> floors = {FloorPlane{0, Eigen::Vector3d::UnitZ(), 0.0}};
  for (int k = 0; k < 120; ++k) {
    const bool level = u(rng) < level_share;
    const double pitch = level ? 0.0 : (2 * u(rng) - 1) * 7.0, h = level ? 1.8 : 1.8 + 3.0 * u(rng);
    const double yaw = 360.0 * u(rng);
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = (Eigen::AngleAxisd(yaw * kDeg, Eigen::Vector3d::UnitZ()) *
                  Eigen::AngleAxisd(pitch * kDeg, Eigen::Vector3d::UnitY())).toRotationMatrix();
    T.translation() = Eigen::Vector3d(3.0 * k, 0, h);
    const PointCloud c = floor_scan(s, T, 60.0, rng);
    std::vector<int> beam(c.ring.begin(), c.ring.end());
    sample_scan(c, c, beam, T, floors, k, config, out);
  }
  return out;
}

// The estimate against the truth over the beams it observed: the truth's mean, its least-spread
// gauge (δ_b + k tan|e_b|, k minimising the spread: what the floors can fix, README), and the
// per-beam RMS error against the latter.
struct Scores {
  int beams = 0;
  double truth_mean_deg = 0, gauge_mean_deg = 0, rms_deg = 0;
};
Scores score(const Sensor& s, const Estimate& e) {
  std::vector<double> t, d;
  std::vector<size_t> idx;
  for (size_t b = 0; b < s.offset_deg.size(); ++b)
    if (e.beam_observed[b])
      t.push_back(std::tan(std::abs(s.nominal_deg[b] * kDeg))), d.push_back(s.offset_deg[b]), idx.push_back(b);
  Scores out;
  out.beams = int(t.size());
  if (t.size() < 3) return out;
  const double n = double(t.size());
  double mt = 0, md = 0, num = 0, den = 0;
  for (size_t i = 0; i < t.size(); ++i) mt += t[i] / n, md += d[i] / n;
  for (size_t i = 0; i < t.size(); ++i) num += (d[i] - md) * (t[i] - mt), den += (t[i] - mt) * (t[i] - mt);
  const double k = -num / den;
  out.truth_mean_deg = md;
  for (size_t i = 0; i < t.size(); ++i) {
    out.gauge_mean_deg += (d[i] + k * t[i]) / n;
    out.rms_deg += std::pow(e.offset_deg[idx[i]] - d[i] - k * t[i], 2) / n;
  }
  out.rms_deg = std::sqrt(out.rms_deg);
  return out;
}

// The issue's targets on a garage drive with the simulator's error model (elevation −0.2° common
// and 0.05° per beam, 0.2 m (α/90°)² range bias, 2 cm noise): ramps show each beam at several
// incidences, so one joint fit separates the beams' offsets from the law. The tied fit's answer
// (the estimator before) was off by 0.05° and 50 % here.
TEST(Calibrate, RecoversPerBeamOffsetsAndTheLawFromAGarageDriveWithRamps) {
  const Sensor s = make_sensor();
  CalibrateConfig config = test_config();
  config.points_per_scan = 3000;
  const Estimate e = estimate(garage_samples(s, 0.57, config, 3), 32, config);
  ASSERT_FALSE(e.refused) << e.reason;
  const Scores sc = score(s, e);
  ASSERT_GT(sc.beams, 20);
  EXPECT_LT(sc.rms_deg, 0.03);                                   // the issue's per-beam target
  EXPECT_NEAR(e.common_deg, sc.gauge_mean_deg, 3 * e.common_sigma_deg + 0.005);
  EXPECT_NEAR(e.common_deg, sc.truth_mean_deg, 0.03);           // the issue's common target
  for (double a : {45.0, 80.0}) {
    const double x = a / 90.0, truth = s.c1 * x + s.c2 * x * x;
    EXPECT_NEAR(e.bias_at_m(a), truth, 0.2 * truth) << a << " deg";
  }
}

// A level drive sees each beam at one incidence: its offset and the law there are one unknown,
// so the σ of the joint fit is large and the estimate is refused, not a number.
TEST(Calibrate, ALevelDriveWithBeamSpreadIsRefused) {
  const Sensor s = make_sensor();
  CalibrateConfig config = test_config();
  config.points_per_scan = 3000;
  const Estimate e = estimate(garage_samples(s, 1.0, config, 3), 32, config);
  EXPECT_TRUE(e.refused);
  EXPECT_NE(e.reason.find("sigma"), std::string::npos) << e.reason;
}

// The foot of a wall within the band of the floor is not a floor point: the beam above hits the
// same wall higher up. The floor in front of it is kept.
TEST(Calibrate, WallFeetAreNotSampledAsFloor) {
  Sensor s = make_sensor();
  for (double& o : s.offset_deg) o = 0.0;
  s.c2 = 0.0, s.noise_m = 0.0;
  const double wall_x = 6.0;
  // The floor z = −1.8 (sensor frame at the origin), and a wall x = wall_x in front.
  PointCloud c;
  for (int col = 0; col < s.columns; ++col) {
    const double az = 2 * M_PI * col / s.columns;
    for (size_t b = 0; b < s.nominal_deg.size(); ++b) {
      const double e = s.nominal_deg[b] * kDeg;
      const Eigen::Vector3d u(std::cos(e) * std::cos(az), std::cos(e) * std::sin(az), std::sin(e));
      double r = u.z() < -1e-3 ? 1.8 / -u.z() : 1e9;
      if (u.x() > 1e-3) r = std::min(r, wall_x / u.x());
      if (r > 60.0) continue;
      c.xyz.push_back((r * u).cast<float>());
      c.ring.push_back(uint16_t(b));
    }
  }
  const std::vector<int> beam(c.ring.begin(), c.ring.end());
  const std::vector<FloorPlane> floors = {FloorPlane{0, Eigen::Vector3d::UnitZ(), -1.8}};
  std::vector<GroundSample> out;
  CalibrateConfig config = test_config();
  config.points_per_scan = 1000000;
  sample_scan(c, c, beam, Eigen::Isometry3d::Identity(), floors, 0, config, out);
  int wall = 0, floor = 0;
  for (const GroundSample& g : out) (g.residual_m > 0.01 ? wall : floor) += 1;
  EXPECT_EQ(wall, 0);
  EXPECT_GT(floor, 5000);
  // Without the wall test the band alone would keep the wall's bottom 0.3 m.
  CalibrateConfig loose = config;
  loose.max_slope_deg = 89.9;
  loose.range_noise_m = 10.0;
  std::vector<GroundSample> all;
  sample_scan(c, c, beam, Eigen::Isometry3d::Identity(), floors, 0, loose, all);
  int wall_all = 0;
  for (const GroundSample& g : all) wall_all += g.residual_m > 0.01;
  EXPECT_GT(wall_all, 20);
}

TEST(Calibrate, TooFewPointsAreRefused) {
  const CalibrateConfig config = test_config();
  const Estimate e = estimate({}, 32, config);
  EXPECT_TRUE(e.refused);
  EXPECT_FALSE(e.reason.empty());
}

}  // namespace
}  // namespace gs::calibrate
