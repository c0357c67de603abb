// The simulated world: oriented boxes (slabs, walls, pillars, cars, ramps,
// terrain strips) in the site frame (x east, y north, z up; level 0's floor
// at z = 0), with a uniform 2-D grid over xy for ray casting.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <vector>

namespace gs::sim {

// A box with centre, orientation and half extents. Most are axis-aligned
// (R = I), ramps and terrain strips are rotated about y.
struct Box {
  Eigen::Vector3d center_site = Eigen::Vector3d::Zero();
  Eigen::Matrix3d R_site_box = Eigen::Matrix3d::Identity();
  Eigen::Vector3d half_m = Eigen::Vector3d::Constant(0.5);
  double reflectivity = 0.4;  // ∈ [0, 1], scales the intensity
  bool axis_aligned = true;
};

Box make_aabb(const Eigen::Vector3d& min_site, const Eigen::Vector3d& max_site, double reflectivity);
// A plank of `thickness_m` whose top face runs from (x0, y0..y1, z0_top) to
// (x1, y0..y1, z1_top): a ramp or a terrain strip, rotated about y.
Box make_plank_x(double x0, double z0_top, double x1, double z1_top, double y0, double y1,
                 double thickness_m, double reflectivity);

struct Hit {
  double range_m = 0.0;                                // distance along the unit ray
  Eigen::Vector3d normal_site = Eigen::Vector3d::UnitZ();  // outward normal of the face hit
  double reflectivity = 0.0;
};

class Scene {
 public:
  Scene() = default;
  Scene(std::vector<Box> boxes, double cell_m = 2.0);

  // Nearest hit of the ray origin + t·dir (dir unit, site frame) with t in
  // (0, max_range_m]; false when nothing is hit. Rays starting inside a box
  // ignore that box.
  bool cast(const Eigen::Vector3d& origin_site, const Eigen::Vector3d& dir_site, double max_range_m,
            Hit* hit) const;
  // Unsigned distance from a point to the nearest box surface [m] (tests).
  double distance_to_surface(const Eigen::Vector3d& p_site) const;
  const std::vector<Box>& boxes() const { return boxes_; }

 private:
  void test(int index, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
            const Eigen::Vector3d& inv_d, double* best_t, Hit* hit) const;
  std::vector<Box> boxes_;
  std::vector<int> global_;              // boxes covering many cells: tested once per ray
  double cell_m_ = 2.0;
  Eigen::Vector2d grid_min_ = Eigen::Vector2d::Zero();
  int nx_ = 0, ny_ = 0;
  std::vector<std::vector<int>> cells_;  // small boxes per cell, row-major (iy * nx + ix)
};

}  // namespace gs::sim
