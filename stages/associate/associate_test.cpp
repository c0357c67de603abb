// associate on synthetic key-frame chains: a flat floor, floor junctions
// with ramps, a revisited level, a slowly changing slope.
#include "stages/associate/associate.hpp"

#include <gtest/gtest.h>

#include <Eigen/Cholesky>
#include <cmath>
#include <functional>
#include <random>
#include <fstream>
#include <algorithm>

#include "io/tilt_check.hpp"
#include "io/trajectory.hpp"
#include "stages/associate/tilt_check.hpp"

#include "io/json_artifact.hpp"
#include "pipeline/plane.hpp"
#include "tests/testing.hpp"

namespace gs::associate {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kLidarHeight = 1.8;

// A ground profile z(x) with slope z'(x); the vehicle drives along x, its
// base on the ground pitched with the slope, the LiDAR kLidarHeight above.
struct Profile {
  std::function<double(double)> z, slope;  // height [m], dz/dx
  Eigen::Isometry3d T_world_lidar(double x) const {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(x, 0, z(x) - kLidarHeight);  // world: first LiDAR frame ≈ 1.8 m up
    T.linear() = Eigen::AngleAxisd(-std::atan(slope(x)), Eigen::Vector3d::UnitY()).toRotationMatrix();
    Eigen::Isometry3d up = Eigen::Isometry3d::Identity();
    up.translation().z() = kLidarHeight;
    return T * up;
  }
  // The plane under the vehicle at x, in its LiDAR frame (computed from the
  // world Hesse form, so no CP singularity in the world).
  Eigen::Vector3d cp_kf(double x_plane, double x_kf) const {
    const double s = slope(x_plane);
    const Eigen::Vector3d n_w = Eigen::Vector3d(-s, 0, 1).normalized();
    const Eigen::Vector3d p_w(x_plane, 0, z(x_plane) - kLidarHeight);
    const double d_w = n_w.dot(p_w);
    const Eigen::Isometry3d T = T_world_lidar(x_kf);
    const Eigen::Vector3d n = T.linear().transpose() * n_w;
    return (d_w - n_w.dot(T.translation())) * n;  // eqs. (3)–(4)
  }
};

Eigen::Matrix3d plane_cov(const Eigen::Vector3d& cp, double sigma_d, double sigma_tilt_deg) {
  const Eigen::Vector3d n = cp.normalized();
  const double t = cp.norm() * sigma_tilt_deg * kDeg;
  return sigma_d * sigma_d * n * n.transpose() + t * t * (Eigen::Matrix3d::Identity() - n * n.transpose());
}

struct Chain {
  io::Keyframes kfs;
  std::vector<Observation> obs;
};

// Key-frames every `step` m from x0 to x1, each observing the plane under it
// with noise drawn from its covariance; odometry exact, edges with a small covariance.
Chain make_chain(const Profile& p, double x0, double x1, double step, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> g(0, 1);
  Chain c;
  int id = 0;
  for (double x = x0; x <= x1 + 1e-9; x += step, ++id) {
    c.kfs.keyframes.push_back({id, id * 10, id * 1.0, p.T_world_lidar(x)});
    if (id) {
      Matrix6d cov = Matrix6d::Zero();
      cov.topLeftCorner<3, 3>().diagonal().setConstant(std::pow(0.005 * kDeg, 2));
      cov.bottomRightCorner<3, 3>().diagonal().setConstant(0.002 * 0.002);
      const auto& K = c.kfs.keyframes;
      c.kfs.edges.push_back({id - 1, id, K[size_t(id - 1)].T_world_kf.inverse() * K[size_t(id)].T_world_kf, cov});
    }
    Observation o;
    o.keyframe = id;
    const Eigen::Vector3d cp = p.cp_kf(x, x);
    o.cov = plane_cov(cp, 0.01, 0.1);
    const Eigen::Matrix3d L = o.cov.llt().matrixL();
    o.cp_kf = cp + L * Eigen::Vector3d(g(rng), g(rng), g(rng));
    c.obs.push_back(o);
  }
  return c;
}

const Eigen::Vector3d kUp = Eigen::Vector3d::UnitZ();

TEST(Associate, Eq14IsZeroForTheSamePlaneAndLargeAcrossAJunction) {
  Profile flat{[](double) { return 0.0; }, [](double) { return 0.0; }};
  const Eigen::Isometry3d T0 = flat.T_world_lidar(0), T1 = flat.T_world_lidar(1.0);
  Observation a{0, flat.cp_kf(0, 0), plane_cov({0, 0, -1.8}, 0.01, 0.1)};
  Observation b{1, flat.cp_kf(1, 1), a.cov};
  const Gate same = consecutive_test(a, b, T0.inverse() * T1, Matrix6d::Zero(), 11.34);
  EXPECT_LT(same.chi2, 1e-12);
  EXPECT_TRUE(same.same);
  // The next key-frame sees a 5° ramp.
  Profile ramp{[](double x) { return x < 0.5 ? 0.0 : (x - 0.5) * std::tan(5 * kDeg); },
               [](double x) { return x < 0.5 ? 0.0 : std::tan(5 * kDeg); }};
  Observation c{1, ramp.cp_kf(1, 1), a.cov};
  const Gate split = consecutive_test(a, c, ramp.T_world_lidar(0).inverse() * ramp.T_world_lidar(1), Matrix6d::Zero(), 11.34);
  EXPECT_GT(split.chi2, 100.0);
  EXPECT_FALSE(split.same);
}

TEST(Associate, ComposeCovariance) {
  // Pure translations: covariances add.
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = Eigen::Vector3d(1, 0, 0);
  const Matrix6d c = compose_covariance(Matrix6d::Identity() * 1e-4, T, Matrix6d::Identity() * 1e-4);
  EXPECT_NEAR(c(3, 3), 2e-4, 1e-12);
  // A rotation σ of the first edge moves the second's origin: y gets (1 m)² σ_ωz².
  EXPECT_NEAR(c(4, 4), 2e-4 + 1e-4, 1e-12);
}

TEST(Associate, OneLandmarkAlongAFlatFloor) {
  Profile flat{[](double) { return 0.0; }, [](double) { return 0.0; }};
  const Chain c = make_chain(flat, 0, 80, 1.0, 1);
  const Association a = associate(c.kfs, c.obs, kUp, AssociateConfig{});
  ASSERT_EQ(a.landmarks.size(), 1u);
  EXPECT_EQ(a.landmarks[0].observations.size(), c.obs.size());
  ASSERT_EQ(a.floors.size(), 1u);
  EXPECT_NEAR(a.floors[0].height_m, -kLidarHeight, 0.01);
  EXPECT_EQ(a.floors[0].keyframes.size(), c.obs.size());
}

// Level 0, a ramp up 3 m, level 1, a ramp down, level 0 again: splits at each
// junction; two floors, level 0's two landmarks merged; ramps are not floors.
// Level 0 for 20 m, an 8° ramp up 3 m, level 1 for `top_m`, the ramp down,
// level 0 again; *end: where the second ramp ends.
Profile up_and_down(double top_m, double* end) {
  const double s = std::tan(8 * kDeg), len = 3.0 / s;
  const double a0 = 20, a1 = a0 + len, b0 = a1 + top_m, b1 = b0 + len;
  *end = b1;
  return {[=](double x) {
            if (x < a0) return 0.0;
            if (x < a1) return (x - a0) * s;
            if (x < b0) return 3.0;
            if (x < b1) return 3.0 - (x - b0) * s;
            return 0.0;
          },
          [=](double x) {
            if (x < a0 || (x >= a1 && x < b0) || x >= b1) return 0.0;
            return x < a1 ? s : -s;
          }};
}

TEST(Associate, SplitsAtFloorJunctionsAndMergesARevisitedLevel) {
  double b1 = 0;
  const Profile garage = up_and_down(30, &b1);
  const Chain c = make_chain(garage, 0, b1 + 25, 1.0, 2);
  const Association a = associate(c.kfs, c.obs, kUp, AssociateConfig{});
  ASSERT_EQ(a.landmarks.size(), 5u);
  int ramps = 0;
  for (const Landmark& L : a.landmarks) ramps += !L.level;
  EXPECT_EQ(ramps, 2);
  ASSERT_EQ(a.floors.size(), 2u);
  EXPECT_EQ(a.floors[0].landmarks.size(), 2u);  // level 0, driven twice
  EXPECT_EQ(a.floors[1].landmarks.size(), 1u);
  EXPECT_NEAR(a.floors[1].height_m - a.floors[0].height_m, 3.0, 0.05);
  for (const Landmark& L : a.landmarks)
    if (!L.level) {
      EXPECT_EQ(L.floor, -1);
    }

  // Outputs valid against their schemas.
  EXPECT_EQ(gs::testing::schema_errors(
                [&] { auto d = landmarks_json(a, AssociateConfig{}); d["schema"] = "groundslam.landmarks"; d["version"] = 1; return d; }(),
                "landmarks.schema.json"), "");
  EXPECT_EQ(gs::testing::schema_errors(
                [&] { auto d = floors_json(a); d["schema"] = "groundslam.floors"; d["version"] = 1; return d; }(),
                "floors.schema.json"), "");
}

// A slope whose gradient changes by 0.1° per metre: the consecutive tests
// pass (but for noise), the running estimate splits it into pieces that span
// at most ~2° of slope change (§VI); with the running test off it chains into
// one or two tilted planes, the paper's weakness.
TEST(Associate, SplitsASlowlyChangingSlope) {
  const double k = 0.1 * kDeg;  // change of the slope angle per metre
  Profile hill{[=](double x) { return std::log(1.0 / std::cos(k * x)) / k; },
               [=](double x) { return std::tan(k * x); }};
  const Chain c = make_chain(hill, 0, 80, 1.0, 3);
  const Association a = associate(c.kfs, c.obs, kUp, AssociateConfig{});
  int consecutive_pass = 0;
  for (const Decision& d : a.decisions) consecutive_pass += d.chi2_consecutive <= a.threshold;
  EXPECT_GE(consecutive_pass, int(0.95 * double(a.decisions.size())));
  EXPECT_GE(a.landmarks.size(), 3u);
  for (const Landmark& L : a.landmarks) EXPECT_LE(L.observations.size(), 25u) << "landmark " << L.id;
  AssociateConfig paper;
  paper.running_test = false;
  const Association b = associate(c.kfs, c.obs, kUp, paper);
  EXPECT_LE(b.landmarks.size(), 2u);
  EXPECT_GT(a.landmarks.size(), 2 * b.landmarks.size());
}

// Levelling (beyond the paper): an odometry that pitches 0.05 deg per edge
// over a flat 100 m drive puts its end 4 m low; with gravity-referenced tilt
// priors the heights agree again, so a level's landmarks merge.
TEST(Associate, LevelKeyframesWithTiltPriors) {
  io::Keyframes kfs;
  std::vector<pose_graph::TiltObservation> tilts;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  for (int k = 0; k < 50; ++k) {
    if (k > 0) {
      io::KeyframeEdge e;
      e.from = k - 1, e.to = k;
      e.T_from_to = Eigen::Isometry3d::Identity();
      e.T_from_to.translation().x() = 2.0;
      e.T_from_to.linear() = Eigen::AngleAxisd(0.05 * kDeg, Eigen::Vector3d::UnitY()).toRotationMatrix();
      e.cov = Matrix6d::Identity() * 1e-6;
      kfs.edges.push_back(e);
      T = T * e.T_from_to;
    }
    kfs.keyframes.push_back({k, k, 0.1 * k, T});
    pose_graph::TiltObservation o;
    o.keyframe = k;
    o.sigma_rad = 0.1 * kDeg;  // the truth is level: up_kf = up_world = z
    tilts.push_back(o);
  }
  ASSERT_GT(std::abs(kfs.keyframes.back().T_world_kf.translation().z()), 2.0);
  const io::Keyframes level = level_keyframes(kfs, tilts);
  for (const io::Keyframe& k : level.keyframes) {
    EXPECT_LT(std::abs(k.T_world_kf.translation().z()), 0.05) << "key-frame " << k.id;
    EXPECT_LT(std::acos(std::min(1.0, k.T_world_kf.linear()(2, 2))), 0.1 * kDeg) << "key-frame " << k.id;  // from 2.5 deg
  }
}

// Levelling with the ground (beyond the paper): an odometry whose height
// drifts along its own z (6 mm per metre here, 0.6 σ of each edge; campus:
// ~1 mm, 2-3 σ) puts a level revisited across a hill 0.5 m off, beyond 3 σ
// of the chain, with its tilt right. Under the key-frames solved with the landmarks' ground factors the
// level's two landmarks agree again and merge; the hill top stays a floor.
TEST(Associate, MergesALevelRevisitedAcrossAHillUnderTheGround) {
  double b1 = 0;
  const Profile hill = up_and_down(15, &b1);
  Chain c = make_chain(hill, 0, b1 + 20, 1.0, 4);
  // The odometry: each edge rises 6 mm along its own z, with a σ of 1 cm.
  std::vector<pose_graph::TiltObservation> tilts;
  for (size_t k = 0; k < c.kfs.keyframes.size(); ++k) {
    pose_graph::TiltObservation o;
    o.keyframe = int(k);
    o.up_kf = c.kfs.keyframes[k].T_world_kf.linear().transpose() * kUp;  // the truth's tilt
    o.sigma_rad = 0.1 * kDeg;
    tilts.push_back(o);
  }
  for (io::KeyframeEdge& e : c.kfs.edges) {
    e.T_from_to.translation().z() += 0.006;
    e.cov.bottomRightCorner<3, 3>().diagonal().setConstant(0.01 * 0.01);
  }
  for (size_t k = 1; k < c.kfs.keyframes.size(); ++k)
    c.kfs.keyframes[k].T_world_kf = c.kfs.keyframes[k - 1].T_world_kf * c.kfs.edges[k - 1].T_from_to;
  ASSERT_GT(c.kfs.keyframes.back().T_world_kf.translation().z() - c.kfs.keyframes.front().T_world_kf.translation().z(),
            0.5);

  Association a = associate(c.kfs, c.obs, kUp, AssociateConfig{});
  EXPECT_EQ(a.floors.size(), 3u);  // under the odometry: the level's two visits, 0.5 m apart, and the top
  const auto solved = ground_keyframes(c.kfs, tilts, a, AssociateConfig{}.tilt_rate_bias_sigma_deg_per_m);
  ASSERT_TRUE(solved.has_value());
  place_and_merge(*solved, AssociateConfig{}, &a);
  ASSERT_EQ(a.floors.size(), 2u);
  EXPECT_EQ(a.floors[0].landmarks.size(), 2u);  // the level, driven before and after the hill
  EXPECT_EQ(a.floors[1].landmarks.size(), 1u);  // the top
  EXPECT_NEAR(a.floors[1].height_m - a.floors[0].height_m, 3.0, 0.1);
  for (const Floor& f : a.floors)  // the landmarks carry the floors they were merged into, and only those
    for (int id : f.landmarks) EXPECT_EQ(a.landmarks[size_t(id)].floor, f.id);
  int on_floors = 0;
  for (const Landmark& L : a.landmarks) on_floors += L.floor >= 0;
  EXPECT_EQ(on_floors, 3);
}

// The odometry climbs 6 mm an edge along its own z while its edges claim a
// σ of 1 cm (a bias, not noise): a flat level seen for 25 m, then 100 m
// without ground, then 25 m again. Over the gap the chain's 3 σ (0.3 m) is
// short of the 0.6 m the odometry climbed, so the two visits were two
// floors; under the ground-solved key-frames, each visit's own span shows the
// chain climbing several σ more than the ground lets it (the a-posteriori
// variance factor), the tolerance grows by its root, and the visits merge.
TEST(Associate, DriftTheGroundShowsWidensTheMerge) {
  Profile flat{[](double) { return 0.0; }, [](double) { return 0.0; }};
  Chain c = make_chain(flat, 0, 150, 1.0, 5);
  std::vector<Observation> seen;
  for (const Observation& o : c.obs)
    if (o.keyframe <= 25 || o.keyframe >= 125) seen.push_back(o);
  for (io::KeyframeEdge& e : c.kfs.edges) {
    e.T_from_to.translation().z() += 0.006;
    e.cov.bottomRightCorner<3, 3>().diagonal().setConstant(0.01 * 0.01);
  }
  for (size_t k = 1; k < c.kfs.keyframes.size(); ++k)
    c.kfs.keyframes[k].T_world_kf = c.kfs.keyframes[k - 1].T_world_kf * c.kfs.edges[k - 1].T_from_to;

  Association a = associate(c.kfs, seen, kUp, AssociateConfig{});
  const auto solved = ground_keyframes(c.kfs, {}, a, AssociateConfig{}.tilt_rate_bias_sigma_deg_per_m);
  ASSERT_TRUE(solved.has_value());
  Association unscaled = a;
  place_and_merge(*solved, AssociateConfig{}, &a);
  EXPECT_GT(a.vertical_variance_factor, 4.0);
  EXPECT_GE(a.vertical_residual_edges, 2);
  ASSERT_EQ(a.floors.size(), 1u);
  ASSERT_EQ(a.floors[0].landmarks.size(), 2u);
  // The gap's climb stays under the solve: the visits' heights differ by more
  // than the unscaled tolerance (3 σ of 100 edges of 1 cm: 0.3 m).
  const Landmark& L0 = a.landmarks[size_t(a.floors[0].landmarks[0])];
  const Landmark& L1 = a.landmarks[size_t(a.floors[0].landmarks[1])];
  EXPECT_GT(std::abs(L1.height_m - L0.height_m), 0.45);
  // Under the odometry itself the poses are the chain's: no residual, no factor.
  place_and_merge(c.kfs, AssociateConfig{}, &unscaled);
  EXPECT_LT(unscaled.vertical_variance_factor, 1e-6);
  EXPECT_EQ(unscaled.floors.size(), 2u);
}

// A shaking sensor's poses tilt a level's landmarks about 1.1° either way of
// the level (small16-walk-noimu): three visits of one flat floor, observed
// tilted +1.1°, 0° and -1.1°. The first and last are 2.2° apart, beyond
// floor_merge_max_angle_deg (2°) against each other, but each is 1.1° from
// the floor's mean normal: one floor, whatever the order of their heights.
// With a 0.5° bound they are three.
TEST(Associate, LandmarksTiltedEitherWayOfTheirMeanAreOneFloor) {
  Profile flat{[](double) { return 0.0; }, [](double) { return 0.0; }};
  Chain c = make_chain(flat, 0, 44, 1.0, 6);
  for (Observation& o : c.obs) {
    const double tilt_deg = o.keyframe < 15 ? 1.1 : o.keyframe < 30 ? 0.0 : -1.1;
    o.cp_kf = Eigen::AngleAxisd(tilt_deg * kDeg, Eigen::Vector3d::UnitY()) * o.cp_kf;
  }
  const Association a = associate(c.kfs, c.obs, kUp, AssociateConfig{});
  ASSERT_GE(a.landmarks.size(), 3u);
  EXPECT_EQ(a.floors.size(), 1u) << a.landmarks.size() << " landmarks";
  AssociateConfig tight;
  tight.floor_merge_max_angle_deg = 0.5;
  EXPECT_EQ(associate(c.kfs, c.obs, kUp, tight).floors.size(), 3u);
}


TEST(Associate, StageWritesValidArtifacts) {
  gs::testing::TempDir dir;
  const auto work = dir.path() / "work";
  std::filesystem::create_directories(work / "keyframe-export");
  std::filesystem::create_directories(work / "ground-fit");
  Profile flat{[](double) { return 0.0; }, [](double) { return 0.0; }};
  const Chain c = make_chain(flat, 0, 10, 1.0, 4);
  io::write_keyframes(work / "keyframe-export" / "keyframes.json", c.kfs);
  nlohmann::json planes = {{"frame", "keyframe LiDAR"}, {"keyframes", nlohmann::json::array()},
                           {"accepted", 0}, {"rejected", 0}};
  for (size_t k = 0; k < c.obs.size(); ++k) {
    const bool reject = k == 4;
    nlohmann::json e = {{"id", int(k)}, {"scan", int(k) * 10}, {"rejected", reject},
                        {"reason", reject ? "too few inliers (3 < 100)" : ""}, {"region", "path"}, {"path_samples", 1},
                        {"candidates", 500}, {"ransac_inliers", 400}, {"inliers", 400},
                        {"iterations", 3}, {"converged", true}};
    if (!reject) {
      e["cp_lidar"] = {c.obs[k].cp_kf.x(), c.obs[k].cp_kf.y(), c.obs[k].cp_kf.z()};
      e["cov"] = io::matrix_to_json<3, 3>(c.obs[k].cov);
      e["cov_raw"] = io::matrix_to_json<3, 3>(c.obs[k].cov);
      e["rcond"] = 0.02;
      e["residuals"] = {{"rms_m", 0.01}, {"mean_m", 0.0}, {"max_abs_m", 0.03}, {"chi2_per_dof", 1.0}};
    }
    planes["keyframes"].push_back(e);
  }
  io::write_artifact(work / "ground-fit" / "planes.json", planes, "groundslam.planes", 1);
  EXPECT_EQ(gs::testing::schema_errors(io::read_artifact(work / "ground-fit" / "planes.json", "groundslam.planes", 1),
                                       "planes.schema.json"), "");

  StageContext ctx{{}, work, work / "associate", std::nullopt, 1, Qa("associate")};
  std::filesystem::create_directories(ctx.out);
  AssociateConfig config;
  config.up = "lidar-z";
  const Association a = run(config, ctx);
  EXPECT_EQ(a.landmarks.size(), 1u);
  EXPECT_EQ(a.landmarks[0].observations.size(), c.obs.size() - 1);
  const auto lm = io::read_artifact(ctx.out / "landmarks.json", "groundslam.landmarks", 1);
  const auto fl = io::read_artifact(ctx.out / "floors.json", "groundslam.floors", 1);
  EXPECT_EQ(gs::testing::schema_errors(lm, "landmarks.schema.json"), "");
  EXPECT_EQ(gs::testing::schema_errors(fl, "floors.schema.json"), "");
  EXPECT_EQ(fl["floors"].size(), 1u);
}


// --- The tilt priors' check against the LiDAR (tilt_check.hpp; issue 16) ---

// The EKF's tilt at each key-frame of `c` (its poses are the truth), as
// priors: up_kf = R_errᵀ R_world_kfᵀ e_z with R_err = Rx(roll_deg) Ry(pitch_deg(x)).
std::vector<pose_graph::TiltObservation> ekf_priors(const Chain& c, double roll_deg,
                                                    const std::function<double(int)>& pitch_deg, double sigma_deg) {
  std::vector<pose_graph::TiltObservation> out;
  for (const io::Keyframe& k : c.kfs.keyframes) {
    const Eigen::Matrix3d R_err = (Eigen::AngleAxisd(roll_deg * kDeg, Eigen::Vector3d::UnitX()) *
                                   Eigen::AngleAxisd(pitch_deg(k.id) * kDeg, Eigen::Vector3d::UnitY()))
                                      .toRotationMatrix();
    pose_graph::TiltObservation o;
    o.keyframe = k.id;
    o.up_kf = R_err.transpose() * k.T_world_kf.linear().transpose() * kUp;
    o.sigma_rad = sigma_deg * kDeg;
    out.push_back(o);
  }
  return out;
}

const auto kNoPitchError = [](int) { return 0.0; };

TEST(TiltCheck, AnHonestPriorStreamPasses) {
  double b1 = 0;
  const Chain c = make_chain(up_and_down(30, &b1), 0, b1 + 25, 1.0, 5);
  const auto priors = ekf_priors(c, 0.0, kNoPitchError, 0.135);
  const AssociateConfig config;
  const io::TiltCheck check = check_tilts(c.kfs, priors, level_fits(associate(c.kfs, c.obs, kUp, config), config), config);
  EXPECT_TRUE(check.trusted);
  ASSERT_EQ(check.keyframes.size(), priors.size());
  EXPECT_EQ(check.count("pass"), int(priors.size()));
  int absolute = 0;
  for (const io::TiltVerdict& v : check.keyframes) absolute += v.chi2_absolute >= 0;
  EXPECT_GT(absolute, int(priors.size()) / 2);  // the level floors' fits test most key-frames
  EXPECT_EQ(io::apply_tilt_check(priors, check).size(), priors.size());
}

// A constant 1.5° roll offset (an IMU mounted off its calibration) agrees
// with the odometry's relative rotations and is caught by the level floors.
TEST(TiltCheck, ARollOffsetIsDroppedAndTheEkfNotTrusted) {
  double b1 = 0;
  const Chain c = make_chain(up_and_down(30, &b1), 0, b1 + 25, 1.0, 6);
  const auto priors = ekf_priors(c, 1.5, kNoPitchError, 0.135);
  const AssociateConfig config;
  const io::TiltCheck check = check_tilts(c.kfs, priors, level_fits(associate(c.kfs, c.obs, kUp, config), config), config);
  EXPECT_FALSE(check.trusted);
  EXPECT_EQ(check.count("dropped"), int(priors.size()));
  int absolute = 0, relative_failed = 0;
  for (const io::TiltVerdict& v : check.keyframes) {
    absolute += v.reason == "absolute";
    relative_failed += v.chi2_relative > check.threshold_chi2;
  }
  EXPECT_GT(absolute, int(priors.size()) / 2);
  EXPECT_EQ(relative_failed, 0);  // an offset does not change the tilt between key-frames
  EXPECT_TRUE(io::apply_tilt_check(priors, check).empty());
  // Unchecked, the same stream passes.
  AssociateConfig off = config;
  off.tilt_check = false;
  EXPECT_EQ(check_tilts(c.kfs, priors, {}, off).count("pass"), int(priors.size()));
}

// The same 1.5° offset from an EKF that claims 0.4° (consumer grade): each
// absolute window alone passes it (d² ≈ 2.25 / (0.4² + 0.2²) ≈ 11 <
// χ²₂(0.999) = 13.8), the run's sum over disjoint blocks does not: not
// trusted, every prior dropped. The same claim without the offset holds. 60 m of
// level floor: 6 blocks of 11 key-frames.
TEST(TiltCheck, AnOffsetUnderEachWindowsThresholdFailsTheRunsTest) {
  const Profile level{[](double) { return 0.0; }, [](double) { return 0.0; }};
  const Chain c = make_chain(level, 0, 60, 1.0, 6);
  const AssociateConfig config;
  const auto fits = level_fits(associate(c.kfs, c.obs, kUp, config), config);
  const auto priors = ekf_priors(c, 1.5, kNoPitchError, 0.4);
  const io::TiltCheck check = check_tilts(c.kfs, priors, fits, config);
  int windows_over = 0, tested = 0;
  for (const io::TiltVerdict& v : check.keyframes)
    tested += v.chi2_absolute >= 0, windows_over += v.chi2_absolute > check.threshold_chi2;
  EXPECT_GT(tested, int(priors.size()) / 2);
  EXPECT_LT(windows_over, tested / 4);  // the windows alone would let most of it in
  EXPECT_GE(check.run_windows, 3);
  EXPECT_GT(check.run_chi2, check.run_threshold_chi2);
  EXPECT_FALSE(check.trusted);
  EXPECT_EQ(check.count("dropped"), int(priors.size()));
  EXPECT_TRUE(io::apply_tilt_check(priors, check).empty());

  const io::TiltCheck honest = check_tilts(c.kfs, ekf_priors(c, 0.0, kNoPitchError, 0.4), fits, config);
  EXPECT_TRUE(honest.trusted);
  EXPECT_LE(honest.run_chi2, honest.run_threshold_chi2);
  EXPECT_EQ(honest.count("pass"), int(priors.size()));
}

// The run's test is one test per run, at tilt_check_run_probability (0.99),
// not at the per-window 0.999: an offset whose sum over the blocks falls
// between the two quantiles (small16-walk's EKF: 40.1 between 34.8 and
// 42.3) is not trusted at the default and trusted at 0.999.
TEST(TiltCheck, TheRunsTestIsTakenAtItsOwnProbability) {
  const Profile level{[](double) { return 0.0; }, [](double) { return 0.0; }};
  const Chain c = make_chain(level, 0, 60, 1.0, 6);
  const AssociateConfig config;
  AssociateConfig lenient = config;
  lenient.tilt_check_run_probability = 0.999;
  const auto fits = level_fits(associate(c.kfs, c.obs, kUp, config), config);
  bool found = false;
  for (double roll_deg = 0.5; roll_deg <= 1.5 && !found; roll_deg += 0.02) {
    const auto priors = ekf_priors(c, roll_deg, kNoPitchError, 0.4);
    const io::TiltCheck strict = check_tilts(c.kfs, priors, fits, config);
    const io::TiltCheck loose = check_tilts(c.kfs, priors, fits, lenient);
    ASSERT_EQ(strict.run_chi2, loose.run_chi2);  // the same statistic, two thresholds
    ASSERT_LT(strict.run_threshold_chi2, loose.run_threshold_chi2);
    if (strict.run_chi2 <= strict.run_threshold_chi2 || strict.run_chi2 > loose.run_threshold_chi2) continue;
    found = true;
    EXPECT_FALSE(strict.trusted) << roll_deg;
    EXPECT_TRUE(io::apply_tilt_check(priors, strict).empty()) << roll_deg;
    EXPECT_TRUE(loose.trusted) << roll_deg;
  }
  EXPECT_TRUE(found) << "no offset between the run test's 0.99 and 0.999 quantiles";
}

// A trusted EKF whose error the key-frames share: a 0.35° roll offset
// under a claimed 0.4° passes every window and the run's test, and the
// offset from the level floors averaged over the run (0.35°, beyond
// tilt_sigma_deg's 0.1°) is added to every prior's σ in quadrature. An
// honest stream gets nothing added; the layer off adds nothing either.
TEST(TiltCheck, AnOffsetThePriorsShareWidensEveryPrior) {
  const Profile level{[](double) { return 0.0; }, [](double) { return 0.0; }};
  const Chain c = make_chain(level, 0, 60, 1.0, 6);
  const AssociateConfig config;
  const auto fits = level_fits(associate(c.kfs, c.obs, kUp, config), config);
  const auto priors = ekf_priors(c, 0.35, kNoPitchError, 0.4);
  const io::TiltCheck check = check_tilts(c.kfs, priors, fits, config);
  EXPECT_TRUE(check.trusted);
  EXPECT_EQ(check.count("pass"), int(priors.size()));
  EXPECT_GT(check.shared_fits, int(priors.size()) / 2);
  EXPECT_NEAR(check.shared_offset_deg, 0.35, 0.05);
  const double expected = std::sqrt(check.shared_offset_deg * check.shared_offset_deg - 0.1 * 0.1);
  EXPECT_NEAR(check.shared_sigma_deg, expected, 1e-9);
  const auto widened = io::apply_tilt_check(priors, check);
  ASSERT_EQ(widened.size(), priors.size());
  for (size_t k = 0; k < priors.size(); ++k)
    EXPECT_NEAR(widened[k].sigma_rad, std::hypot(priors[k].sigma_rad, expected * kDeg), 1e-12);

  const io::TiltCheck honest = check_tilts(c.kfs, ekf_priors(c, 0.0, kNoPitchError, 0.4), fits, config);
  EXPECT_LT(honest.shared_offset_deg, 0.1);
  EXPECT_EQ(honest.shared_sigma_deg, 0.0);
  AssociateConfig off = config;
  off.tilt_check_shared_offset = false;
  EXPECT_EQ(check_tilts(c.kfs, priors, fits, off).shared_sigma_deg, 0.0);
}

// A pitch that drifts by 2° over 10 key-frames on a ramp (after 10 m of
// level floor), where no level floor is near: the relative test against the
// odometry drops it there; before and after the drift the priors pass.
TEST(TiltCheck, ATiltDriftIsCaughtByTheOdometry) {
  const double s = std::tan(8 * kDeg);
  Profile ramp{[=](double x) { return x < 10 ? 0.0 : (x - 10) * s; }, [=](double x) { return x < 10 ? 0.0 : s; }};
  const Chain c = make_chain(ramp, 0, 60, 1.0, 7);
  const auto drift = [](int k) { return k >= 30 && k < 40 ? 0.2 * (k - 30) : k >= 40 ? 2.0 : 0.0; };
  const auto priors = ekf_priors(c, 0.0, drift, 0.135);
  const AssociateConfig config;
  const io::TiltCheck check = check_tilts(c.kfs, priors, level_fits(associate(c.kfs, c.obs, kUp, config), config), config);
  ASSERT_EQ(check.keyframes.size(), priors.size());
  EXPECT_TRUE(check.trusted);
  for (const io::TiltVerdict& v : check.keyframes) {
    if (v.keyframe > 16) {
      EXPECT_EQ(v.level_fits, 0) << "key-frame " << v.keyframe;  // a ramp is never a floor
    }
    if (v.keyframe < 24 || v.keyframe > 46) {
      EXPECT_EQ(v.verdict, "pass") << "key-frame " << v.keyframe;
    }
    if (v.keyframe == 35) {
      EXPECT_EQ(v.verdict, "dropped");
      EXPECT_EQ(v.reason, "relative");
    }
  }
}

// Three levels (ramps of 8°, 3 m) driven up and down again, along x: level 0,
// 1, 2, 1, 0; the odometry exact (its edges' σ 0.005°, 2 mm), *truth its poses.
Chain three_level_garage(unsigned seed, std::vector<Eigen::Isometry3d>* truth) {
  const double s = std::tan(8 * kDeg), len = 3.0 / s;
  std::vector<double> at = {20};  // where each ramp starts
  for (int i = 0; i < 3; ++i) at.push_back(at.back() + len + 25);
  const std::vector<double> sign = {1, 1, -1, -1};
  auto z = [=](double x) {
    double h = 0;
    for (size_t i = 0; i < at.size(); ++i) h += sign[i] * std::clamp(x - at[i], 0.0, len) * s;
    return h;
  };
  auto slope = [=](double x) {
    for (size_t i = 0; i < at.size(); ++i)
      if (x >= at[i] && x < at[i] + len) return sign[i] * s;
    return 0.0;
  };
  Chain c = make_chain(Profile{z, slope}, 0, at.back() + len + 20, 1.0, seed);
  truth->clear();
  for (const io::Keyframe& k : c.kfs.keyframes) truth->push_back(k.T_world_kf);
  return c;
}

// WORK/{keyframe-export,ground-fit,deskew}/ for associate's stage: the
// chain's key-frames and fits, and the EKF's motion with its tilt error at
// each key-frame (T_odom_lidar = truth · R_err) and a claimed σ.
void write_stage_inputs(const std::filesystem::path& work, const Chain& c, const std::vector<Eigen::Isometry3d>& truth,
                        double roll_deg, const std::function<double(int)>& pitch_deg, double sigma_deg) {
  namespace fs = std::filesystem;
  fs::create_directories(work / "keyframe-export");
  fs::create_directories(work / "ground-fit");
  fs::create_directories(work / "deskew");
  io::write_keyframes(work / "keyframe-export" / "keyframes.json", c.kfs);
  nlohmann::json planes = {{"frame", "keyframe LiDAR"}, {"keyframes", nlohmann::json::array()}};
  for (const Observation& o : c.obs)
    planes["keyframes"].push_back({{"id", o.keyframe}, {"scan", o.keyframe * 10}, {"rejected", false}, {"reason", ""},
                                   {"cp_lidar", {o.cp_kf.x(), o.cp_kf.y(), o.cp_kf.z()}},
                                   {"cov", io::matrix_to_json<3, 3>(o.cov)}});
  io::write_artifact(work / "ground-fit" / "planes.json", planes, "groundslam.planes", 1);
  io::Trajectory motion;
  std::ofstream sigma(work / "deskew" / "tilt_sigma.txt");
  for (const io::Keyframe& k : c.kfs.keyframes) {
    Eigen::Isometry3d T = truth[size_t(k.id)];
    T.linear() = T.linear() * (Eigen::AngleAxisd(roll_deg * kDeg, Eigen::Vector3d::UnitX()) *
                               Eigen::AngleAxisd(pitch_deg(k.id) * kDeg, Eigen::Vector3d::UnitY()))
                                  .toRotationMatrix();
    motion.push_back({k.stamp, T});
    sigma << k.stamp << " " << sigma_deg << "\n";
  }
  io::write_tum(work / "deskew" / "motion.tum", motion);
}

// The issue's garage: the EKF's roll 1.5° off and its pitch on the ramps 6 %
// short (0.5° of 8°), while it claims 0.09°. The check drops the priors, and
// the floors are one per level, as with the priors switched off.
TEST(TiltCheck, AGarageWithItsEkfTiltCorruptedStillHasOneFloorPerLevel) {
  std::vector<Eigen::Isometry3d> truth;
  const Chain c = three_level_garage(8, &truth);
  auto short_on_ramps = [&](int k) {
    const double pitch = std::asin(-(truth[size_t(k)].linear().transpose() * kUp).x()) / kDeg;  // the true pitch
    return -0.06 * pitch;
  };
  auto floors = [&](double roll_deg, bool check) {
    gs::testing::TempDir dir;
    const auto work = dir.path() / "work";
    write_stage_inputs(work, c, truth, roll_deg, short_on_ramps, 0.09);
    StageContext ctx{{}, work, work / "associate", std::nullopt, 1, Qa("associate")};
    std::filesystem::create_directories(ctx.out);
    AssociateConfig config;
    config.up = "lidar-z";
    config.tilt_check = check;
    const Association a = run(config, ctx);
    const auto doc = io::read_artifact(ctx.out / "tilt_check.json", "groundslam.tilt_check", 1);
    EXPECT_EQ(gs::testing::schema_errors(doc, "tilt_check.schema.json"), "");
    const auto& q = ctx.qa.doc()["quality"]["tilt_check"];
    EXPECT_EQ(q["priors"].get<int>(), int(c.kfs.keyframes.size()));
    EXPECT_EQ(q["passed"].get<int>() + q["inflated"].get<int>() + q["dropped"].get<int>(), q["priors"].get<int>());
    return std::make_pair(a.floors.size(), q["dropped"].get<int>());
  };
  const auto [checked, dropped] = floors(1.5, true);
  EXPECT_EQ(checked, 3u);
  EXPECT_EQ(dropped, int(c.kfs.keyframes.size()));
  const auto [honest, honest_dropped] = floors(0.0, true);  // the same garage with an honest EKF
  EXPECT_EQ(honest, 3u);
  EXPECT_EQ(honest_dropped, 0);
  EXPECT_EQ(floors(1.5, false).second, 0);  // unchecked (associate.tilt_check false): nothing dropped
}

// An odometry that rejected deskew's prediction (lidar_only_fallback, e.g.
// wheels that slip) leaves the tilt to the check: an honest stream passes.
// With tilt_check_drop_on_rejected_prediction every prior is dropped.
TEST(TiltCheck, PriorsOfAnEkfTheOdometryRejectedAreLeftToTheCheck) {
  std::vector<Eigen::Isometry3d> truth;
  const Chain c = three_level_garage(8, &truth);
  gs::testing::TempDir dir;
  const auto work = dir.path() / "work";
  write_stage_inputs(work, c, truth, 0.0, [](int) { return 0.0; }, 0.09);
  std::filesystem::create_directories(work / "odometry");
  std::ofstream(work / "odometry" / "qa.json")
      << R"({"quality": {"deskew_prediction_rejected": {"kept": "lidar_only", "failed_scans_with_deskew": 520}}})";
  for (const bool drop : {false, true}) {
    StageContext ctx{{}, work, work / "associate", std::nullopt, 1, Qa("associate")};
    std::filesystem::create_directories(ctx.out);
    AssociateConfig config;
    config.up = "lidar-z";
    config.tilt_check_drop_on_rejected_prediction = drop;
    const Association a = run(config, ctx);
    const auto& q = ctx.qa.doc()["quality"]["tilt_check"];
    EXPECT_EQ(q["trusted"].get<bool>(), !drop);
    EXPECT_EQ(q["dropped"].get<int>(), drop ? int(c.kfs.keyframes.size()) : 0);
    EXPECT_EQ(a.floors.size(), 3u);
  }
}

}  // namespace
}  // namespace gs::associate

