#include "stages/assemble-map/floor_qa.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <string>
#include <unordered_map>

#include "stages/assemble-map/voxels.hpp"

namespace gs::assemble_map {

using json = nlohmann::json;

std::vector<Eigen::Vector3d> ground_points(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n,
                                           double d, double band_m, double voxel_m) {
  VoxelCentroids v(voxel_m);
  for (const auto& p : points)
    if (std::abs(n.dot(p) - d) <= band_m) v.add(p);
  return v.centroids();
}

Thickness ground_thickness(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n, double d,
                           double band_m, double voxel_m) {
  return plane_thickness(ground_points(points, n, d, band_m, voxel_m), n, d);
}

namespace {
struct PcaPlane {
  Eigen::Vector3d normal, mean;
  double rms_m = 0.0;
};
// The least-squares plane of g (oriented along n) and its RMS residual.
PcaPlane pca_plane(const std::vector<Eigen::Vector3d>& g, const Eigen::Vector3d& n) {
  PcaPlane out;
  out.mean = Eigen::Vector3d::Zero();
  for (const auto& p : g) out.mean += p;
  out.mean /= double(g.size());
  Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
  for (const auto& p : g) C += (p - out.mean) * (p - out.mean).transpose();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(C);
  out.normal = es.eigenvectors().col(0);
  if (out.normal.dot(n) < 0) out.normal = -out.normal;
  double s2 = 0;
  for (const auto& p : g) s2 += std::pow(out.normal.dot(p - out.mean), 2);
  out.rms_m = std::sqrt(s2 / double(g.size()));
  return out;
}
double median(std::vector<double> v) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  const size_t m = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + long(m), v.end());
  if (v.size() % 2) return v[m];
  return 0.5 * (v[m] + *std::max_element(v.begin(), v.begin() + long(m)));
}
}  // namespace

Thickness plane_thickness(const std::vector<Eigen::Vector3d>& g, const Eigen::Vector3d& n, double d) {
  Thickness t;
  t.points = int(g.size());
  t.normal = n;
  t.offset_m = d;
  if (g.size() < 3) return t;
  const PcaPlane all = pca_plane(g, n);
  t.rms_m = all.rms_m;
  t.normal = all.normal;
  t.offset_m = all.normal.dot(all.mean);
  // The surface: within 3 robust σ of the median residual (1.4826·MAD is σ
  // for a Gaussian surface; what stands on the floor is not Gaussian).
  std::vector<double> r(g.size());
  for (size_t i = 0; i < g.size(); ++i) r[i] = all.normal.dot(g[i] - all.mean);
  const double med = median(r);
  std::vector<double> dev(r.size());
  for (size_t i = 0; i < r.size(); ++i) dev[i] = std::abs(r[i] - med);
  const double cut = 3.0 * 1.4826 * median(dev);
  std::vector<Eigen::Vector3d> surface;
  for (size_t i = 0; i < g.size(); ++i)
    if (std::abs(r[i] - med) <= cut) surface.push_back(g[i]);
  t.clutter_share = 1.0 - double(surface.size()) / double(g.size());
  t.surface_rms_m = surface.size() >= 3 ? pca_plane(surface, n).rms_m : all.rms_m;
  return t;
}

namespace {
// 2-D points bucketed by cells of the radius: whether any is within it of q
// looks at the 3 × 3 cells around q's.
class PathGrid {
 public:
  PathGrid(const std::vector<Eigen::Vector2d>& pts, double radius_m) : r_(radius_m) {
    for (const auto& p : pts) cells_[key(cell(p.x()), cell(p.y()))].push_back(p);
  }
  bool any_within(const Eigen::Vector2d& q) const {
    const int64_t cx = cell(q.x()), cy = cell(q.y());
    for (int64_t dx = -1; dx <= 1; ++dx)
      for (int64_t dy = -1; dy <= 1; ++dy) {
        const auto it = cells_.find(key(cx + dx, cy + dy));
        if (it == cells_.end()) continue;
        for (const auto& p : it->second)
          if ((p - q).squaredNorm() <= r_ * r_) return true;
      }
    return false;
  }

 private:
  int64_t cell(double v) const { return int64_t(std::floor(v / r_)); }
  static int64_t key(int64_t x, int64_t y) { return x * 73856093 ^ y * 19349663; }
  double r_;
  std::unordered_map<int64_t, std::vector<Eigen::Vector2d>> cells_;
};
}  // namespace

Bowl bowl_metric(const std::vector<Eigen::Vector3d>& ground, const Eigen::Vector3d& n_in, double d,
                 const std::vector<Eigen::Vector3d>& path, double near_m, double far_m) {
  Bowl b;
  b.near_m = near_m, b.far_m = far_m;
  if (path.empty()) return b;
  // Horizontal: coordinates (e1, e2) in the plane ⟂ n.
  const Eigen::Vector3d n = n_in.normalized();
  const Eigen::Vector3d e1 = n.unitOrthogonal(), e2 = n.cross(e1);
  std::vector<Eigen::Vector2d> path_2d;
  path_2d.reserve(path.size());
  for (const auto& k : path) path_2d.emplace_back(e1.dot(k), e2.dot(k));
  const PathGrid near_grid(path_2d, near_m), far_grid(path_2d, far_m);
  std::vector<double> near, far;
  for (const auto& p : ground) {
    const Eigen::Vector2d q(e1.dot(p), e2.dot(p));
    if (near_grid.any_within(q)) near.push_back(n.dot(p) - d);
    else if (!far_grid.any_within(q)) far.push_back(n.dot(p) - d);
  }
  b.near_points = int(near.size()), b.far_points = int(far.size());
  b.near_median_m = median(near), b.far_median_m = median(far);
  if (!near.empty() && !far.empty()) b.bowl_m = b.far_median_m - b.near_median_m;
  return b;
}

namespace {
// A raster over (u, w) = two coordinates of the points; f accumulates per cell.
template <class F>
json raster(const std::string& name, const std::vector<Eigen::Vector3d>& points, int iu, int iw, double cell_m,
            int max_cells, F&& f) {
  double u0 = 0, w0 = 0, u1 = 0, w1 = 0;
  if (!points.empty()) {
    u0 = u1 = points[0][iu];
    w0 = w1 = points[0][iw];
    for (const auto& p : points)
      u0 = std::min(u0, p[iu]), u1 = std::max(u1, p[iu]), w0 = std::min(w0, p[iw]), w1 = std::max(w1, p[iw]);
  }
  const double span = std::max(u1 - u0, w1 - w0);
  const double cell = std::max(cell_m, span / max_cells);
  const int W = std::max(1, int(std::ceil((u1 - u0) / cell + 1e-9))), H = std::max(1, int(std::ceil((w1 - w0) / cell + 1e-9)));
  std::vector<double> v(size_t(W) * size_t(H), std::numeric_limits<double>::quiet_NaN());
  for (const auto& p : points) {
    const int c = std::min(W - 1, int((p[iu] - u0) / cell)), r = std::min(H - 1, int((p[iw] - w0) / cell));
    f(v[size_t(r) * size_t(W) + size_t(c)], p);
  }
  json values = json::array();
  for (double x : v) values.push_back(std::isnan(x) ? json() : json(x));
  return {{"name", name}, {"width", W}, {"height", H}, {"x0", u0}, {"y0", w0}, {"cell_m", cell}, {"values", values}};
}
}  // namespace

json raster_top(const std::vector<Eigen::Vector3d>& points, double cell_m, int max_cells) {
  return raster("top", points, 0, 1, cell_m, max_cells, [](double& c, const Eigen::Vector3d& p) {
    c = std::isnan(c) ? p.z() : std::max(c, p.z());
  });
}

json raster_side(const std::vector<Eigen::Vector3d>& points, double cell_m, int max_cells) {
  return raster("side", points, 0, 2, cell_m, max_cells, [](double& c, const Eigen::Vector3d&) {
    c = std::isnan(c) ? 1.0 : c + 1.0;
  });
}

json raster_ground_residual(const std::vector<Eigen::Vector3d>& points, const Eigen::Vector3d& n, double d,
                            double band_m, double cell_m, int max_cells) {
  // The paper's Fig. 1: the signed distance of each ground point to the
  // floor's plane, averaged per cell over x, y; a bowl shows as a ring.
  std::vector<Eigen::Vector3d> ground;
  for (const auto& p : points)
    if (std::abs(n.dot(p) - d) <= band_m) ground.push_back(p);
  json sum = raster("ground_residual", ground, 0, 1, cell_m, max_cells, [&](double& c, const Eigen::Vector3d& p) {
    c = (std::isnan(c) ? 0.0 : c) + (n.dot(p) - d);
  });
  const json count = raster("count", ground, 0, 1, cell_m, max_cells, [](double& c, const Eigen::Vector3d&) {
    c = std::isnan(c) ? 1.0 : c + 1.0;
  });
  for (size_t i = 0; i < sum["values"].size(); ++i)
    if (!sum["values"][i].is_null()) sum["values"][i] = sum["values"][i].get<double>() / count["values"][i].get<double>();
  sum["kind"] = "ground_residual";
  sum["unit"] = "m";
  return sum;
}

}  // namespace gs::assemble_map
