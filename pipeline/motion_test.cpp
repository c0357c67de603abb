#include "pipeline/motion.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "pipeline/registration_test_scene.hpp"

namespace gs {
namespace {

// A sweep of the room taken while moving with a constant twist: point i is
// measured at t_i (by azimuth, over 0.1 s) from the pose Exp(t_i ξ) relative
// to the stamp's. Returns the distorted cloud; `static_points` gets the points
// as a sensor at rest at the stamp would see them.
PointCloud moving_sweep(const Vector6d& twist, std::vector<Eigen::Vector3f>* static_points) {
  const test_scene::Room room;
  const std::vector<Eigen::Vector3d> at_stamp = test_scene::scan(room, Eigen::Isometry3d::Identity(), 16, 1024);
  PointCloud cloud;
  for (const Eigen::Vector3d& p : at_stamp) {
    const double az = std::atan2(p.y(), p.x()) + M_PI;  // 0 .. 2π
    const double t = 0.1 * az / (2 * M_PI);
    cloud.xyz.push_back((se3_exp(t * twist).inverse() * p).cast<float>());
    cloud.time_s.push_back(float(t));
    cloud.intensity.push_back(1.0f);
    static_points->push_back(p.cast<float>());
  }
  return cloud;
}

double max_error(const PointCloud& a, const std::vector<Eigen::Vector3f>& b) {
  double e = 0;
  for (size_t i = 0; i < b.size(); ++i) e = std::max(e, double((a.xyz[i] - b[i]).norm()));
  return e;
}

Vector6d driving_twist() {
  Vector6d xi;
  xi << 0.02, -0.03, 0.6, 12.0, 0.4, -0.2;  // 0.6 rad/s yaw rate, 12 m/s forward
  return xi;
}

TEST(Motion, ConstantTwistRecoversTheStaticScan) {
  std::vector<Eigen::Vector3f> truth;
  const PointCloud sweep = moving_sweep(driving_twist(), &truth);
  ASSERT_GT(max_error(sweep, truth), 0.5);  // the distortion is real
  const PointCloud out = compensate(sweep, SweepMotion::constant_velocity(driving_twist()));
  EXPECT_LT(max_error(out, truth), 1e-3);
  EXPECT_FALSE(out.has_time());
  EXPECT_EQ(out.intensity.size(), out.size());  // other columns kept
}

TEST(Motion, PoseTableRecoversTheStaticScan) {
  // High-rate poses (100 Hz) of a body moving with the twist, around a stamp
  // that is not on a sample.
  const Vector6d xi = driving_twist();
  Eigen::Isometry3d T_world_0 = Eigen::Isometry3d::Identity();
  T_world_0.linear() = so3_exp(Eigen::Vector3d(0.0, 0.0, 1.0));
  T_world_0.translation() = Eigen::Vector3d(100.0, -50.0, 3.0);
  const double stamp = 1000.003;
  std::vector<double> times;
  std::vector<Eigen::Isometry3d> poses;
  for (int k = 0; k <= 30; ++k) {
    const double t = 999.9 + 0.01 * k;
    times.push_back(t);
    poses.push_back(T_world_0 * se3_exp((t - 999.0) * xi));
  }
  std::vector<Eigen::Vector3f> truth;
  const PointCloud sweep = moving_sweep(xi, &truth);
  const SweepMotion motion = SweepMotion::from_poses(times, poses, stamp);
  EXPECT_LT((motion.pose_at(0.05).matrix() - se3_exp(0.05 * xi).matrix()).norm(), 1e-9);
  EXPECT_LT(max_error(compensate(sweep, motion), truth), 1e-3);
}

TEST(Motion, ScansWithoutTimePassThrough) {
  PointCloud c;
  c.xyz = {{1, 2, 3}, {4, 5, 6}};
  const PointCloud out = compensate(c, SweepMotion::constant_velocity(driving_twist()));
  EXPECT_EQ(out.xyz, c.xyz);
  // Identity motion passes a timed scan through as well.
  c.time_s = {0.0f, 0.05f};
  EXPECT_EQ(compensate(c, SweepMotion()).xyz, c.xyz);
  // Compensating twice is compensating once.
  const PointCloud once = compensate(c, SweepMotion::constant_velocity(driving_twist()));
  EXPECT_EQ(compensate(once, SweepMotion::constant_velocity(driving_twist())).xyz, once.xyz);
}

}  // namespace
}  // namespace gs
