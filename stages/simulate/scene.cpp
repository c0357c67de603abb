#include "stages/simulate/scene.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace gs::sim {

Box make_aabb(const Eigen::Vector3d& min_site, const Eigen::Vector3d& max_site, double reflectivity) {
  Box b;
  b.center_site = 0.5 * (min_site + max_site);
  b.half_m = 0.5 * (max_site - min_site);
  b.reflectivity = reflectivity;
  return b;
}

Box make_plank_x(double x0, double z0_top, double x1, double z1_top, double y0, double y1,
                 double thickness_m, double reflectivity) {
  // Box frame: x along the slope, z along the top face's normal.
  const Eigen::Vector3d a(x0, 0.5 * (y0 + y1), z0_top), b(x1, 0.5 * (y0 + y1), z1_top);
  const Eigen::Vector3d ex = (b - a).normalized();
  const Eigen::Vector3d ey = Eigen::Vector3d::UnitY();
  const Eigen::Vector3d ez = ex.cross(ey);
  Box box;
  box.R_site_box.col(0) = ex;
  box.R_site_box.col(1) = ey;
  box.R_site_box.col(2) = ez.z() > 0 ? ez : -ez;
  box.R_site_box.col(1) = box.R_site_box.col(2).cross(ex);  // right-handed
  box.half_m = Eigen::Vector3d(0.5 * (b - a).norm(), 0.5 * std::abs(y1 - y0), 0.5 * thickness_m);
  box.center_site = 0.5 * (a + b) - box.R_site_box.col(2) * (0.5 * thickness_m);
  box.reflectivity = reflectivity;
  box.axis_aligned = false;
  return box;
}

// xy bounds of a box's corners.
static void xy_bounds(const Box& b, Eigen::Vector2d* lo, Eigen::Vector2d* hi) {
  const Eigen::Vector3d ext = b.R_site_box.cwiseAbs() * b.half_m;
  *lo = (b.center_site - ext).head<2>();
  *hi = (b.center_site + ext).head<2>();
}

Scene::Scene(std::vector<Box> boxes, double cell_m) : boxes_(std::move(boxes)), cell_m_(cell_m) {
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(std::numeric_limits<double>::max());
  Eigen::Vector2d hi = -lo;
  for (const Box& b : boxes_) {
    Eigen::Vector2d l, h;
    xy_bounds(b, &l, &h);
    lo = lo.cwiseMin(l);
    hi = hi.cwiseMax(h);
  }
  if (boxes_.empty()) lo = hi = Eigen::Vector2d::Zero();
  grid_min_ = lo;
  nx_ = std::max(1, static_cast<int>(std::ceil((hi.x() - lo.x()) / cell_m_)));
  ny_ = std::max(1, static_cast<int>(std::ceil((hi.y() - lo.y()) / cell_m_)));
  cells_.assign(static_cast<size_t>(nx_) * ny_, {});
  for (int i = 0; i < static_cast<int>(boxes_.size()); ++i) {
    Eigen::Vector2d l, h;
    xy_bounds(boxes_[i], &l, &h);
    const int ix0 = std::clamp(static_cast<int>(std::floor((l.x() - lo.x()) / cell_m_)), 0, nx_ - 1);
    const int ix1 = std::clamp(static_cast<int>(std::floor((h.x() - lo.x()) / cell_m_)), 0, nx_ - 1);
    const int iy0 = std::clamp(static_cast<int>(std::floor((l.y() - lo.y()) / cell_m_)), 0, ny_ - 1);
    const int iy1 = std::clamp(static_cast<int>(std::floor((h.y() - lo.y()) / cell_m_)), 0, ny_ - 1);
    // Big boxes (slabs, long walls) would sit in most cells: test them once per ray instead.
    if ((ix1 - ix0 + 1) * (iy1 - iy0 + 1) > 24) {
      global_.push_back(i);
      continue;
    }
    for (int iy = iy0; iy <= iy1; ++iy)
      for (int ix = ix0; ix <= ix1; ++ix) cells_[static_cast<size_t>(iy) * nx_ + ix].push_back(i);
  }
}

// Slab test of the ray o + t d against the box [-h, h] in box coordinates;
// the entry face gives the normal. Rays starting inside are a miss.
static bool slab_test(const Eigen::Vector3d& o, const Eigen::Vector3d& d, const Eigen::Vector3d& inv_d,
                      const Eigen::Vector3d& h, double* t_enter, int* axis) {
  double t0 = -std::numeric_limits<double>::infinity(), t1 = std::numeric_limits<double>::infinity();
  int ax = -1;
  for (int i = 0; i < 3; ++i) {
    if (d[i] == 0.0) {
      if (o[i] < -h[i] || o[i] > h[i]) return false;
      continue;
    }
    double a = (-h[i] - o[i]) * inv_d[i], b = (h[i] - o[i]) * inv_d[i];
    if (a > b) std::swap(a, b);
    if (a > t0) {
      t0 = a;
      ax = i;
    }
    t1 = std::min(t1, b);
    if (t0 > t1) return false;
  }
  if (t0 <= 0.0 || ax < 0) return false;
  *t_enter = t0;
  *axis = ax;
  return true;
}

void Scene::test(int index, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                 const Eigen::Vector3d& inv_d, double* best_t, Hit* hit) const {
  const Box& b = boxes_[index];
  double t;
  int axis;
  if (b.axis_aligned) {
    if (!slab_test(o - b.center_site, d, inv_d, b.half_m, &t, &axis) || t >= *best_t) return;
    *best_t = t;
    hit->normal_site = Eigen::Vector3d::Zero();
    hit->normal_site[axis] = d[axis] > 0 ? -1.0 : 1.0;
  } else {
    const Eigen::Vector3d ob = b.R_site_box.transpose() * (o - b.center_site);
    const Eigen::Vector3d db = b.R_site_box.transpose() * d;
    const Eigen::Vector3d inv_db = db.cwiseInverse();
    if (!slab_test(ob, db, inv_db, b.half_m, &t, &axis) || t >= *best_t) return;
    *best_t = t;
    hit->normal_site = b.R_site_box.col(axis) * (db[axis] > 0 ? -1.0 : 1.0);
  }
  hit->range_m = t;
  hit->reflectivity = b.reflectivity;
}

bool Scene::cast(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double max_range_m, Hit* hit) const {
  const Eigen::Vector3d inv_d = d.cwiseInverse();
  double best = max_range_m;
  bool found = false;
  auto run = [&](int i) {
    const double before = best;
    test(i, o, d, inv_d, &best, hit);
    found |= best < before;
  };
  for (int i : global_) run(i);

  // 2-D DDA over the grid (Amanatides & Woo), from the origin until the
  // nearest hit is closer than the next cell's entry.
  const Eigen::Vector2d p = (o.head<2>() - grid_min_) / cell_m_;
  const Eigen::Vector2d dir = d.head<2>() / cell_m_;  // cells per metre along the ray
  double t_cell = 0.0;
  // A ray starting outside the grid: advance to its entry.
  {
    double t_in = 0.0, t_out = best;
    for (int k = 0; k < 2; ++k) {
      const double n = k == 0 ? nx_ : ny_;
      if (dir[k] == 0.0) {
        if (p[k] < 0.0 || p[k] >= n) return found;
        continue;
      }
      double a = (0.0 - p[k]) / dir[k], b = (n - p[k]) / dir[k];
      if (a > b) std::swap(a, b);
      t_in = std::max(t_in, a);
      t_out = std::min(t_out, b);
    }
    if (t_in > t_out) return found;
    t_cell = t_in;
  }
  const Eigen::Vector2d q = p + t_cell * dir;
  int ix = std::clamp(static_cast<int>(std::floor(q.x())), 0, nx_ - 1);
  int iy = std::clamp(static_cast<int>(std::floor(q.y())), 0, ny_ - 1);
  const int step_x = dir.x() > 0 ? 1 : -1, step_y = dir.y() > 0 ? 1 : -1;
  const double inf = std::numeric_limits<double>::infinity();
  const double dt_x = dir.x() != 0 ? std::abs(1.0 / dir.x()) : inf;
  const double dt_y = dir.y() != 0 ? std::abs(1.0 / dir.y()) : inf;
  double t_next_x = dir.x() != 0 ? ((ix + (step_x > 0 ? 1 : 0)) - p.x()) / dir.x() : inf;
  double t_next_y = dir.y() != 0 ? ((iy + (step_y > 0 ? 1 : 0)) - p.y()) / dir.y() : inf;
  while (t_cell < best) {
    for (int i : cells_[static_cast<size_t>(iy) * nx_ + ix]) run(i);
    const double t_exit = std::min(t_next_x, t_next_y);
    if (best <= t_exit) break;
    t_cell = t_exit;
    if (t_next_x < t_next_y) {
      ix += step_x;
      t_next_x += dt_x;
      if (ix < 0 || ix >= nx_) break;
    } else {
      iy += step_y;
      t_next_y += dt_y;
      if (iy < 0 || iy >= ny_) break;
    }
  }
  return found;
}

double Scene::distance_to_surface(const Eigen::Vector3d& p_site) const {
  double best = std::numeric_limits<double>::infinity();
  for (const Box& b : boxes_) {
    const Eigen::Vector3d q = b.R_site_box.transpose() * (p_site - b.center_site);
    const Eigen::Vector3d out = (q.cwiseAbs() - b.half_m);
    const double d = out.maxCoeff() > 0 ? out.cwiseMax(0.0).norm() : -out.maxCoeff();
    best = std::min(best, d);
  }
  return best;
}

}  // namespace gs::sim
