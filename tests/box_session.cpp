#include <cmath>

#include "io/session.hpp"
#include "pipeline/geometry.hpp"
#include "tests/testing.hpp"

namespace gs::testing {
namespace fs = std::filesystem;

namespace {

struct Box {
  Eigen::Vector3d lo, hi;
};

// Distance along a unit ray from p to the first surface: the room's walls
// seen from inside, and the pillars seen from outside.
double cast(const Eigen::Vector3d& p, const Eigen::Vector3d& d, const Box& room,
            const std::vector<Box>& pillars) {
  double best = 1e9;
  for (int k = 0; k < 3; ++k) {
    if (std::abs(d[k]) < 1e-12) continue;
    const double t = ((d[k] > 0 ? room.hi[k] : room.lo[k]) - p[k]) / d[k];
    if (t > 0) best = std::min(best, t);
  }
  for (const Box& b : pillars) {  // slab test
    double t0 = 0, t1 = 1e9;
    for (int k = 0; k < 3; ++k) {
      if (std::abs(d[k]) < 1e-12) {
        if (p[k] < b.lo[k] || p[k] > b.hi[k]) t0 = 1e9;
        continue;
      }
      double a = (b.lo[k] - p[k]) / d[k], c = (b.hi[k] - p[k]) / d[k];
      if (a > c) std::swap(a, c);
      t0 = std::max(t0, a);
      t1 = std::min(t1, c);
    }
    if (t0 < t1 && t0 > 0) best = std::min(best, t0);
  }
  return best;
}

}  // namespace

fs::path write_box_session(const fs::path& dir, int scans) {
  const fs::path s = dir / "box-session";
  fs::create_directories(s / "lidar");
  const Box room{{-4, -6, 0}, {16, 6, 4}};
  const std::vector<Box> pillars = {{{3, 2, 0}, {3.6, 2.6, 4}}, {{7, -3, 0}, {7.5, -2.4, 4}},
                                    {{11, 1, 0}, {11.8, 1.5, 2.5}}};
  const int beams = 16, columns = 720;
  std::vector<double> stamps;
  io::Trajectory truth;
  Eigen::Isometry3d T_room_world = Eigen::Isometry3d::Identity();
  for (int i = 0; i < scans; ++i) {
    const double stamp = 10.0 + 0.1 * i;
    // LiDAR 1.8 m above the floor, moving along x with a slight yaw.
    const Eigen::Isometry3d T_room_lidar =
        make_pose(Eigen::Vector3d(0.3 * i, 0.02 * i, 1.8),
                  Eigen::Quaterniond(Eigen::AngleAxisd(0.01 * i, Eigen::Vector3d::UnitZ())));
    PointCloud cloud;
    for (int c = 0; c < columns; ++c) {
      const double azimuth = 2 * M_PI * c / columns;
      for (int b = 0; b < beams; ++b) {
        const double elevation = (-15.0 + 2.0 * b) * M_PI / 180.0;
        const Eigen::Vector3d d_lidar(std::cos(elevation) * std::cos(azimuth),
                                      std::cos(elevation) * std::sin(azimuth), std::sin(elevation));
        const Eigen::Vector3d d_room = T_room_lidar.rotation() * d_lidar;
        const double range = cast(T_room_lidar.translation(), d_room, room, pillars);
        if (range > 100) continue;
        cloud.xyz.push_back((range * d_lidar).cast<float>());
        cloud.time_s.push_back(float(0.1 * c / columns));
        cloud.intensity.push_back(float(b));
        cloud.ring.push_back(uint16_t(b));
      }
    }
    char name[32];
    std::snprintf(name, sizeof name, "%06d.pcd", i);
    io::write_pcd(s / "lidar" / name, cloud);
    stamps.push_back(stamp);
    // World = the first scan's LiDAR frame.
    if (i == 0) T_room_world = T_room_lidar;
    truth.push_back({stamp, T_room_world.inverse() * T_room_lidar});
  }
  io::write_stamps(s / "lidar" / "stamps.txt", stamps);
  io::write_tum(s / "ground_truth.tum", truth);
  io::SessionMeta meta;
  meta.name = "box room";
  meta.source = "tests/box_session.cpp";
  meta.lidar.beams = beams;
  meta.lidar.columns = columns;
  meta.lidar.max_range_m = 100;
  meta.lidar.range_noise_m = 0.01;
  meta.lidar.angle_noise_deg = 0.01;
  meta.lidar.point_time = true;
  for (int b = 0; b < beams; ++b) meta.lidar.vertical_angles_deg.push_back(-15.0 + 2.0 * b);
  meta.T_base_lidar.translation() = Eigen::Vector3d(0, 0, 1.8);
  meta.has_ground_truth = true;
  io::write_session_meta(s / "session.yaml", meta);
  return s;
}

}  // namespace gs::testing
