// The floors' quality figures: ground thickness, the bowl metric and the
// rasters of the report.
#pragma once

#include <Eigen/Core>
#include <limits>
#include <nlohmann/json.hpp>
#include <vector>

namespace gs::assemble_map {

struct Thickness {
  int points = 0;                 // ground points (voxel centroids)
  double rms_m = 0.0;             // RMS distance to their plane
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();  // fitted, oriented up
  double offset_m = 0.0;          // nᵀ p of the fitted plane
  // The floor's surface without what stands on it or shows through it
  // within the band (wheel stops, kerbs, the feet of walls, a ramp below):
  // the plane refitted to the points within 3 robust σ (1.4826·MAD) of the
  // first fit, their RMS to it, and the share of the points left out.
  double surface_rms_m = 0.0;
  double clutter_share = 0.0;
};
// Ground points: within band_m of the plane (n, d); voxel-centroid filtered.
std::vector<Eigen::Vector3d> ground_points(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n,
                                           double d, double band_m, double voxel_m);
// Their least-squares plane (PCA) and the RMS distance to it; (n, d) orients
// it. Then the surface's: the same within 3 robust σ of that plane.
Thickness plane_thickness(const std::vector<Eigen::Vector3d>& ground, const Eigen::Vector3d& n, double d);
// ground_points, then plane_thickness.
Thickness ground_thickness(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n, double d,
                           double band_m, double voxel_m);

// The bowl metric (issue 18): the median signed residual n·p − d of the
// ground points farther than far_m from the path minus that of those within
// near_m, distances horizontal (in the plane ⟂ n) to the nearest path point
// (the floor's key-frame positions). > 0: the rim above the centre (a bowl,
// the paper's Fig. 1a), < 0: a dome, 0 on a flat floor. NaN when either
// set is empty.
struct Bowl {
  double near_m = 0, far_m = 0;
  int near_points = 0, far_points = 0;
  double near_median_m = std::numeric_limits<double>::quiet_NaN();
  double far_median_m = std::numeric_limits<double>::quiet_NaN();
  double bowl_m = std::numeric_limits<double>::quiet_NaN();
};
Bowl bowl_metric(const std::vector<Eigen::Vector3d>& ground, const Eigen::Vector3d& n, double d,
                 const std::vector<Eigen::Vector3d>& path, double near_m, double far_m);

// Rasters: "top" max z per x-y cell, "side" counts per x-z cell.
nlohmann::json raster_top(const std::vector<Eigen::Vector3d>& points, double cell_m, int max_cells);
nlohmann::json raster_side(const std::vector<Eigen::Vector3d>& points, double cell_m, int max_cells);
// Mean signed distance [m] of the ground points (within band_m of the plane
// n·p = d) to that plane per x, y cell (kind "ground_residual").
nlohmann::json raster_ground_residual(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n,
                                      double d, double band_m, double cell_m, int max_cells);

}  // namespace gs::assemble_map
