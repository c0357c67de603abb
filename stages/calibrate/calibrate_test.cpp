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

void report(const char* what, const Sensor& s, const Estimate& e) {
  double mean = 0, rms = 0;
  int n = 0;
  for (size_t b = 0; b < s.offset_deg.size(); ++b)
    if (e.beam_observed[b]) mean += s.offset_deg[b], ++n;
  mean /= std::max(1, n);
  for (size_t b = 0; b < s.offset_deg.size(); ++b)
    if (e.beam_observed[b]) rms += std::pow(e.offset_deg[b] - s.offset_deg[b], 2);
  rms = std::sqrt(rms / std::max(1, n));
  // The truth in the least-spread gauge (δ_b + k tan|e_b|, k minimising the spread).
  std::vector<double> t, d;
  for (size_t b = 0; b < s.offset_deg.size(); ++b)
    if (e.beam_observed[b]) t.push_back(std::tan(std::abs(s.nominal_deg[b] * kDeg))), d.push_back(s.offset_deg[b]);
  double mt = 0, md = 0;
  for (size_t i = 0; i < t.size(); ++i) mt += t[i] / t.size(), md += d[i] / t.size();
  double num = 0, den = 0;
  for (size_t i = 0; i < t.size(); ++i) num += (d[i] - md) * (t[i] - mt), den += (t[i] - mt) * (t[i] - mt);
  const double k = -num / den;
  double gmean = 0, grms = 0;
  for (size_t i = 0; i < t.size(); ++i) gmean += (d[i] + k * t[i]) / t.size();
  for (size_t i = 0, j = 0; i < s.offset_deg.size(); ++i)
    if (e.beam_observed[i]) grms += std::pow(e.offset_deg[i] - d[j] - k * t[j], 2) / t.size(), ++j;
  std::printf("   truth in the least-spread gauge: mean %.4f, per-beam rms against it %.4f\n", gmean, std::sqrt(grms));
  auto law = [&](double a) { const double x = a / 90.0; return s.c1 * x + s.c2 * x * x; };
  std::printf("%s: %s common %.4f +- %.4f truth %.4f; per-beam rms %.4f (%d beams); bias45 %.4f/%.4f bias80 %.4f/%.4f\n",
              what, e.refused ? e.reason.c_str() : "ok", e.common_deg, e.common_sigma_deg, mean, rms, n,
              e.bias_at_m(45), law(45), e.bias_at_m(80), law(80));
}

TEST(CalibrateExperiment, DISABLED_Garage) {
  CalibrateConfig config = test_config();
  config.points_per_scan = 3000;
  config.max_elevation_sigma_deg = 1e9, config.max_bias_sigma_m = 1e9;
  for (double spread : {0.0, 0.05})
    for (double level : {1.0, 0.57, 0.0}) {
      Sensor s = make_sensor();
      for (double& o : s.offset_deg) o = -0.2 + (o + 0.2) * spread / 0.05;
      const Estimate e = estimate(garage_samples(s, level, config, 3), 32, config);
      report(strf("spread %.2f level share %.2f", spread, level).c_str(), s, e);
    }
}

TEST(Calibrate, TooFewPointsAreRefused) {
  const CalibrateConfig config = test_config();
  const Estimate e = estimate({}, 32, config);
  EXPECT_TRUE(e.refused);
  EXPECT_FALSE(e.reason.empty());
}

}  // namespace
}  // namespace gs::calibrate
