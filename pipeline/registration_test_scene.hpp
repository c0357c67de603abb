// Synthetic scenes for the registration and sliding-map tests: a room with
// pillars (axis-aligned boxes), scanned by a simulated spinning LiDAR.
#pragma once

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <utility>
#include <vector>

#include "pipeline/geometry.hpp"
#include "pipeline/registration.hpp"

namespace gs::test_scene {

struct Box {
  Eigen::Vector3d lo, hi;
};

struct Room {
  Box walls{{-15.0, -8.0, -1.8}, {15.0, 8.0, 3.2}};  // the sensor is inside; ground at z = -1.8
  std::vector<Box> pillars{{{3.0, 2.0, -1.8}, {3.6, 2.6, 3.2}},
                           {{-5.0, -4.0, -1.8}, {-4.4, -3.4, 3.2}},
                           {{8.0, -3.0, -1.8}, {9.5, -2.0, 0.2}},   // a low block
                           {{-9.0, 3.0, -1.8}, {-8.0, 5.5, 1.0}}};
};

// Distance along the unit ray o + s d to the first surface of the room.
inline double cast(const Room& room, const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
  double best = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) {  // inside the walls: the exit distance
    if (std::abs(d[a]) < 1e-12) continue;
    const double s = ((d[a] > 0 ? room.walls.hi[a] : room.walls.lo[a]) - o[a]) / d[a];
    if (s > 0) best = std::min(best, s);
  }
  for (const Box& b : room.pillars) {  // slab test: the entry distance
    double t0 = 0.0, t1 = std::numeric_limits<double>::infinity();
    bool hit = true;
    for (int a = 0; a < 3 && hit; ++a) {
      if (std::abs(d[a]) < 1e-12) {
        hit = o[a] > b.lo[a] && o[a] < b.hi[a];
        continue;
      }
      double s0 = (b.lo[a] - o[a]) / d[a], s1 = (b.hi[a] - o[a]) / d[a];
      if (s0 > s1) std::swap(s0, s1);
      t0 = std::max(t0, s0);
      t1 = std::min(t1, s1);
      hit = t0 <= t1;
    }
    if (hit && t0 > 1e-6) best = std::min(best, t0);
  }
  return best;
}

// A scan from the sensor at T_world_sensor: points in the sensor frame,
// `beams` rings from -25° to +15°, `columns` azimuths. With noise, each
// point is perturbed by sensor_point_covariance (range along the ray, angle
// across it).
inline std::vector<Eigen::Vector3d> scan(const Room& room, const Eigen::Isometry3d& T_world_sensor,
                                         int beams = 32, int columns = 1024,
                                         const PointNoise* noise = nullptr, std::mt19937* rng = nullptr) {
  std::vector<Eigen::Vector3d> out;
  out.reserve(size_t(beams) * columns);
  std::normal_distribution<double> g(0.0, 1.0);
  std::mt19937 no_rng;
  std::mt19937& r = rng ? *rng : no_rng;
  const Eigen::Vector3d o = T_world_sensor.translation();
  const Eigen::Matrix3d R = T_world_sensor.linear();
  for (int b = 0; b < beams; ++b) {
    const double el = (-25.0 + 40.0 * b / std::max(1, beams - 1)) * M_PI / 180.0;
    for (int c = 0; c < columns; ++c) {
      const double az = 2.0 * M_PI * c / columns;
      const Eigen::Vector3d d_s(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
      const double s = cast(room, o, R * d_s);
      if (!std::isfinite(s) || s > 100.0) continue;
      Eigen::Vector3d p = s * d_s;
      if (noise && rng) {
        const Eigen::Matrix3d L = sensor_point_covariance(p, *noise).llt().matrixL();
        const double a = g(r), b = g(r), c3 = g(r);
        p += L * Eigen::Vector3d(a, b, c3);
      }
      out.push_back(p);
    }
  }
  return out;
}

// A pose from roll, pitch, yaw [deg] (applied x, then y, then z) and t [m].
inline Eigen::Isometry3d pose(double roll_deg, double pitch_deg, double yaw_deg, const Eigen::Vector3d& t) {
  const double deg = M_PI / 180.0;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = (Eigen::AngleAxisd(yaw_deg * deg, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(pitch_deg * deg, Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(roll_deg * deg, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() = t;
  return T;
}

// Translation [m] and rotation [deg] of T_a⁻¹ T_b.
inline std::pair<double, double> pose_error(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
  const Eigen::Isometry3d d = a.inverse() * b;
  return {d.translation().norm(), rotation_angle(d.linear()) * 180.0 / M_PI};
}

}  // namespace gs::test_scene
