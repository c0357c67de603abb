// The two kinds of site, built from boxes, and the route through each.
#include <algorithm>
#include <cmath>
#include <random>

#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "stages/simulate/simulate.hpp"

namespace gs::sim {
namespace {

constexpr double kConcrete = 0.35, kWall = 0.45, kPillar = 0.55, kCar = 0.8, kGrass = 0.25, kFacade = 0.5;

using V3 = Eigen::Vector3d;

// A row of parking slots along x (cars 1.9 m wide, 4.6 m deep, slots 2.6 m
// apart) or along y. Every third slot holds a pillar through all levels
// (pillars are the same on every level, cars are drawn per level).
struct Row {
  double x0, x1, y0, y1;  // footprint [m]
  bool along_x;
};

void fill_row(const Row& row, const std::vector<double>& floors_z, double top_z, double p_car,
              std::mt19937_64& rng, std::vector<Box>* boxes,
              const std::vector<std::pair<double, double>>& skip_x = {}) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const double len = row.along_x ? row.x1 - row.x0 : row.y1 - row.y0;
  const double depth = row.along_x ? row.y1 - row.y0 : row.x1 - row.x0;
  const int slots = static_cast<int>(std::floor(len / 2.6));
  const double margin = 0.5 * (len - 2.6 * slots);
  for (int i = 0; i < slots; ++i) {
    const double c = (row.along_x ? row.x0 : row.y0) + margin + 2.6 * (i + 0.5);
    bool skipped = false;
    for (const auto& [a, b] : skip_x) skipped |= row.along_x && c > a - 1.3 && c < b + 1.3;
    if (skipped) continue;
    const double mid = row.along_x ? 0.5 * (row.y0 + row.y1) : 0.5 * (row.x0 + row.x1);
    if (i % 3 == 1) {  // a pillar in the row's middle line, bottom slab to roof
      const V3 c3 = row.along_x ? V3(c, mid, 0) : V3(mid, c, 0);
      boxes->push_back(make_aabb(V3(c3.x() - 0.3, c3.y() - 0.3, floors_z.back() - 0.5),
                                 V3(c3.x() + 0.3, c3.y() + 0.3, top_z), kPillar));
      continue;
    }
    // Back-to-back rows (depth ≥ 9 m) hold two cars per slot.
    const int cars = depth > 9.0 ? 2 : 1;
    for (double floor_z : floors_z)
      for (int k = 0; k < cars; ++k) {
        if (u(rng) >= p_car) continue;
        const double sub = cars == 2 ? (k == 0 ? -0.25 : 0.25) * depth : 0.0;
        const double w = 0.9 + 0.1 * u(rng), l = 2.1 + 0.3 * u(rng), h = 1.4 + 0.4 * u(rng);
        const double jitter = 0.3 * (u(rng) - 0.5);
        const V3 cc = row.along_x ? V3(c + jitter, mid + sub, 0) : V3(mid + sub, c + jitter, 0);
        const V3 half = row.along_x ? V3(w, l, 0) : V3(l, w, 0);
        boxes->push_back(make_aabb(V3(cc.x() - half.x(), cc.y() - half.y(), floor_z + 0.15),
                                   V3(cc.x() + half.x(), cc.y() + half.y(), floor_z + h), kCar));
      }
  }
}

// One waypoint polyline with a speed per segment: ramps (segments that
// change height) are driven at the ramp speed.
struct Route {
  std::vector<V3> points;
  void add(double x, double y, double z) { points.emplace_back(x, y, z); }
};

std::vector<double> speeds(const Route& r, const TrajectoryConfig& t) {
  std::vector<double> v;
  for (size_t i = 0; i + 1 < r.points.size(); ++i)
    v.push_back(std::abs(r.points[i + 1].z() - r.points[i].z()) > 1e-6 ? t.ramp_speed_mps : t.speed_mps);
  return v;
}

// The route driven in time, with the body's vibration and suspension.
Motion drive(const Route& r, const std::vector<double>& speed_mps, const SimulateConfig& config) {
  const TrajectoryConfig& t = config.trajectory;
  RouteTiming timing;
  timing.knot_s = t.knot_s;
  timing.still_s = t.still_s;
  timing.start_still_s = t.start_still_s;
  timing.accel_mps2 = t.accel_mps2;
  timing.corner_speed = t.corner_speed;
  timing.stops = t.stops;
  timing.stop_s = t.stop_s;
  Motion motion(control_points(r.points, speed_mps, timing), t.knot_s);
  const VehicleConfig& vehicle = config.vehicle;
  BodyMotion body;
  body.vibration_rad = vehicle.vibration_deg * M_PI / 180.0;
  body.vibration_hz = vehicle.vibration_hz;
  body.suspension_rad_per_mps2 = vehicle.suspension_deg_per_mps2 * M_PI / 180.0;
  std::mt19937_64 rng(scan_seed(config.seed, 0xB0D1u));
  std::uniform_real_distribution<double> u(0.0, 2 * M_PI);
  for (auto& axis : body.phase)
    for (double& p : axis) p = u(rng);
  motion.set_body(body);
  return motion;
}

// An underground garage: levels 0..L-1 downwards, floors at z = -k·H. A
// ramp lane along the south wall holds one ramp per pair of levels, all
// stacked (each descends eastwards, H below the one above), through
// openings in the slabs; an inner wall separates the lane from the parking.
Site build_garage(const SimulateConfig& config) {
  const WorldConfig& w = config.world;
  const int L = w.levels;
  const double H = w.level_height_m, th = w.slab_thickness_m;
  const double lane_w = 7.0, y_d = 5.25, y_u = 1.75;  // ramp lane width, down / up driving lines
  const double ramp_len = H / w.ramp_slope;
  const double x_w = 8.5, xr0 = x_w + 6.0, xr1 = xr0 + ramp_len;  // west aisle, ramp ends
  const double Lx = w.size_x_m, x_e = Lx - 8.5, x_a = x_e - 7.0;  // east aisles
  const double y_m = lane_w + 8.8, y_n = y_m + 17.0, Ly = y_n + 8.8;  // middle and north aisles
  if (x_a < xr1 + 4.0)
    throw ConfigError(strf("simulate.world.size_x_m: %.1f m is too short for the ramps; need at least %.1f m", Lx, xr1 + 4.0 + 15.5));

  std::vector<double> floors(L);
  for (int k = 0; k < L; ++k) floors[k] = -k * H;
  const double bottom = floors.back() - th, top = H;
  std::vector<Box> boxes;
  // Slabs: floor k at its top z_k; openings over the ramp lane except at the bottom.
  for (int k = 0; k < L; ++k) {
    const double z1 = floors[k], z0 = z1 - th;
    if (k == L - 1) {
      boxes.push_back(make_aabb(V3(0, 0, z0), V3(Lx, Ly, z1), kConcrete));
      continue;
    }
    boxes.push_back(make_aabb(V3(0, 0, z0), V3(xr0, Ly, z1), kConcrete));
    boxes.push_back(make_aabb(V3(xr1, 0, z0), V3(Lx, Ly, z1), kConcrete));
    boxes.push_back(make_aabb(V3(xr0, lane_w, z0), V3(xr1, Ly, z1), kConcrete));
    // Ramp k from level k (west end) down to level k+1 (east end).
    boxes.push_back(make_plank_x(xr0, floors[k], xr1, floors[k + 1], 0.3, lane_w, th, kConcrete));
  }
  boxes.push_back(make_aabb(V3(0, 0, top - th), V3(Lx, Ly, top), kConcrete));  // roof
  // Outer walls, and the inner wall along the ramp lane.
  boxes.push_back(make_aabb(V3(0, 0, bottom), V3(0.3, Ly, top), kWall));
  boxes.push_back(make_aabb(V3(Lx - 0.3, 0, bottom), V3(Lx, Ly, top), kWall));
  boxes.push_back(make_aabb(V3(0, 0, bottom), V3(Lx, 0.3, top), kWall));
  boxes.push_back(make_aabb(V3(0, Ly - 0.3, bottom), V3(Lx, Ly, top), kWall));
  boxes.push_back(make_aabb(V3(xr0, lane_w, bottom), V3(xr1, lane_w + 0.3, top), kWall));
  // A stair core in the middle of the double row.
  const double core_x = 0.5 * (x_w + x_e);
  boxes.push_back(make_aabb(V3(core_x - 3, y_m + 4.0, bottom), V3(core_x + 3, y_m + 13.0, top), kWall));

  std::mt19937_64 rng(static_cast<uint64_t>(config.seed) * 0x9E3779B97F4A7C15ull + 17);
  const double p = w.car_probability;
  fill_row({x_w + 3.5, x_a - 3.5, lane_w + 0.5, lane_w + 5.3, true}, floors, top, p, rng, &boxes);  // south
  fill_row({x_w + 3.5, x_e - 3.5, y_m + 3.5, y_n - 3.5, true}, floors, top, p, rng, &boxes,
           {{core_x - 3, core_x + 3}});                                                      // double
  fill_row({x_w + 3.5, x_e - 3.5, y_n + 3.5, Ly - 0.5, true}, floors, top, p, rng, &boxes);   // north
  fill_row({0.5, x_w - 3.5, lane_w + 0.5, Ly - 0.5, false}, floors, top, p, rng, &boxes);     // west
  fill_row({x_e + 3.5, Lx - 0.5, lane_w + 0.5, Ly - 0.5, false}, floors, top, p, rng, &boxes); // east

  // The route (see simulate.hpp): down level by level, up again, and back on level 0.
  Route r;
  auto z = [&](int k) { return floors[k]; };
  if (config.trajectory.loop_each_level) {
    r.add(xr1 + 3.0, y_d, z(0));
    for (int k = 0; k < L - 1; ++k) {
      r.add(x_e, y_d, z(k)), r.add(x_e, y_n, z(k)), r.add(x_w, y_n, z(k)), r.add(x_w, y_d, z(k));
      r.add(xr0, y_d, z(k)), r.add(xr1, y_d, z(k + 1));
    }
    const int b = L - 1;
    r.add(x_e, y_d, z(b)), r.add(x_e, y_n, z(b)), r.add(x_w, y_n, z(b)), r.add(x_w, y_m, z(b));
  } else {
    r.add(x_w - 0.5, y_d, z(0)), r.add(xr0, y_d, z(0)), r.add(xr1, y_d, z(1));
    for (int k = 1; k < L - 1; ++k) {
      r.add(x_e, y_d, z(k)), r.add(x_e, y_m, z(k)), r.add(x_w, y_m, z(k)), r.add(x_w, y_d, z(k));
      r.add(xr0, y_d, z(k)), r.add(xr1, y_d, z(k + 1));
    }
    const int b = L - 1;
    r.add(x_e, y_d, z(b)), r.add(x_e, y_m, z(b));
  }
  // Turn round on the bottom level and climb: each level's ramp up starts at its east end.
  for (int k = L - 1; k >= 1; --k) {
    if (k < L - 1) r.add(x_w, y_u, z(k)), r.add(x_w, y_m, z(k));
    r.add(x_a, y_m, z(k)), r.add(x_a, y_u, z(k)), r.add(xr1, y_u, z(k)), r.add(xr0, y_u, z(k - 1));
  }
  if (config.trajectory.loop_each_level) {
    // Re-drive most of level 0's loop (in reverse) back to the start.
    r.add(x_w, y_u, z(0)), r.add(x_w, y_n, z(0)), r.add(x_e, y_n, z(0)), r.add(x_e, y_d, z(0));
    r.add(xr1 + 8.0, y_d, z(0));
  } else {
    r.add(x_w + 1.5, y_u, z(0));
  }

  Site site;
  site.scene = Scene(std::move(boxes));
  site.motion = drive(r, speeds(r, config.trajectory), config);
  site.level_floor_z_m = floors;
  return site;
}

// A campus: flat ground at z = 0 with box buildings, crossed north-south by
// a ridge whose height h·sin²(π(x − x0)/L) changes gradually (the road's
// slope never jumps: the paper's stated weak case). A rectangular road loop
// crosses it twice; the route drives the loop and part of it again.
Site build_campus(const SimulateConfig& config) {
  const WorldConfig& w = config.world;
  const double Sx = std::max(120.0, w.size_x_m), Sy = 160.0;
  const double hill_x0 = 0.4 * Sx, hill_len = w.campus_hill_length_m, hill_h = w.campus_hill_height_m;
  auto terrain = [&](double x) {
    if (x <= hill_x0 || x >= hill_x0 + hill_len) return 0.0;
    const double s = std::sin(M_PI * (x - hill_x0) / hill_len);
    return hill_h * s * s;
  };
  std::vector<Box> boxes;
  boxes.push_back(make_aabb(V3(-30, -30, -1), V3(hill_x0, Sy + 30, 0), kGrass));
  boxes.push_back(make_aabb(V3(hill_x0 + hill_len, -30, -1), V3(Sx + 30, Sy + 30, 0), kGrass));
  const int strips = static_cast<int>(std::ceil(hill_len / 2.0));
  for (int i = 0; i < strips; ++i) {
    const double xa = hill_x0 + hill_len * i / strips, xb = hill_x0 + hill_len * (i + 1) / strips;
    boxes.push_back(make_plank_x(xa, terrain(xa), xb, terrain(xb), -30, Sy + 30, 1.0, kGrass));
  }
  // Roads: the loop x ∈ {20, Sx−20}, y ∈ {20, Sy−20}; buildings keep 8 m from them.
  const double rx0 = 20, rx1 = Sx - 20, ry0 = 20, ry1 = Sy - 20;
  auto clear_of_roads = [&](double x0, double y0, double x1, double y1) {
    const double m = 8.0;
    auto crosses = [&](double lo, double hi, double line) { return lo - m < line && hi + m > line; };
    const bool in_x = x1 + m > rx0 && x0 - m < rx1, in_y = y1 + m > ry0 && y0 - m < ry1;
    return !((crosses(x0, x1, rx0) || crosses(x0, x1, rx1)) && in_y) &&
           !((crosses(y0, y1, ry0) || crosses(y0, y1, ry1)) && in_x);
  };
  std::mt19937_64 rng(static_cast<uint64_t>(config.seed) * 0x9E3779B97F4A7C15ull + 29);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  int placed = 0;
  for (int attempt = 0; attempt < 2000 && placed < w.campus_buildings; ++attempt) {
    const double sx = 10 + 25 * u(rng), sy = 10 + 25 * u(rng), h = 6 + 18 * u(rng);
    const double x0 = -20 + (Sx + 40) * u(rng), y0 = -20 + (Sy + 40) * u(rng);
    if (!clear_of_roads(x0, y0, x0 + sx, y0 + sy)) continue;
    bool overlap = false;
    for (size_t i = 3 + strips; i < boxes.size(); ++i) {
      const Box& b = boxes[i];
      overlap |= std::abs(b.center_site.x() - (x0 + 0.5 * sx)) < b.half_m.x() + 0.5 * sx + 4 &&
                 std::abs(b.center_site.y() - (y0 + 0.5 * sy)) < b.half_m.y() + 0.5 * sy + 4;
    }
    if (overlap) continue;
    boxes.push_back(make_aabb(V3(x0, y0, -2), V3(x0 + sx, y0 + sy, h + terrain(x0 + 0.5 * sx)), kFacade));
    ++placed;
  }
  // The loop, with waypoints every 2 m where the road follows the ridge.
  Route r;
  auto line = [&](double xa, double ya, double xb, double yb) {
    const int n = std::max(1, static_cast<int>(std::ceil(std::hypot(xb - xa, yb - ya) / 2.0)));
    for (int i = 1; i <= n; ++i) {
      const double x = xa + (xb - xa) * i / n, y = ya + (yb - ya) * i / n;
      r.add(x, y, terrain(x));
    }
  };
  r.add(rx0 + 5, ry0, 0.0);
  line(rx0 + 5, ry0, rx1, ry0);
  line(rx1, ry0, rx1, ry1);
  line(rx1, ry1, rx0, ry1);
  line(rx0, ry1, rx0, ry0);
  line(rx0, ry0, hill_x0 + hill_len + 15, ry0);
  Site site;
  site.scene = Scene(std::move(boxes), 4.0);
  // On the ridge every segment changes height: drive at cruising speed there.
  site.motion = drive(r, std::vector<double>(r.points.size() - 1, config.trajectory.speed_mps), config);
  site.level_floor_z_m = {0.0};
  return site;
}

// A garage whose levels are joined by a helical ramp: a round tower against
// the east wall, one turn per pair of levels (the common design of real
// garages: the vehicle climbs on a continuous curve). The helix is flat for
// ±kFlat about its junction with each level (the west point of the circle,
// where a short landing leads through a door in the garage's east wall) and
// descends linearly over the rest of the turn, counter-clockwise seen from
// above; it is built of 5° planks. Levels may be spaced unevenly
// (world.level_heights_m). Route: a loop on each level, down the helix to
// the next, up again (clockwise, the middle levels' loops again), and part of
// level 0's loop again
// (trajectory.loop_each_level false: no loop on level 0 before going down).
Site build_garage_helix(const SimulateConfig& config) {
  const WorldConfig& w = config.world;
  const int L = w.levels;
  const double th = w.slab_thickness_m;
  std::vector<double> floors(L, 0.0);
  for (int k = 1; k < L; ++k)
    floors[k] = floors[k - 1] - (w.level_heights_m.empty() ? w.level_height_m : w.level_heights_m[k - 1]);
  const double top = w.level_heights_m.empty() ? w.level_height_m : w.level_heights_m.front();
  const double bottom = floors.back() - th;
  const double Lx = w.size_x_m, Ly = 40.0;
  const double r_in = 3.5, r_out = 10.5, r_drive = 7.0, R_t = 11.0;  // helix annulus, driving line, tower half size
  const double cx = Lx + R_t, cy = 0.5 * Ly;
  const double kFlat = 20.0 * M_PI / 180.0, kStep = 5.0 * M_PI / 180.0;
  const double y_s = 6.0, y_n = Ly - 6.0, x_w = 6.0, x_e = Lx - 8.0;  // aisles
  if (Lx < 40.0) throw ConfigError(strf("simulate.world.size_x_m: %.1f m is too short for garage-helix; need 40 m", Lx));

  std::vector<Box> boxes;
  for (int k = 0; k < L; ++k) boxes.push_back(make_aabb(V3(0, 0, floors[k] - th), V3(Lx, Ly, floors[k]), kConcrete));
  boxes.push_back(make_aabb(V3(0, 0, top - th), V3(cx + R_t, Ly, top), kConcrete));  // roof over garage and tower
  boxes.push_back(make_aabb(V3(0, 0, bottom), V3(0.3, Ly, top), kWall));
  boxes.push_back(make_aabb(V3(0, 0, bottom), V3(Lx, 0.3, top), kWall));
  boxes.push_back(make_aabb(V3(0, Ly - 0.3, bottom), V3(Lx, Ly, top), kWall));
  // The east wall with a door (5 m wide, 2.5 m high) onto the helix on every level.
  const double door = 2.5;
  boxes.push_back(make_aabb(V3(Lx - 0.3, 0, bottom), V3(Lx, cy - door, top), kWall));
  boxes.push_back(make_aabb(V3(Lx - 0.3, cy + door, bottom), V3(Lx, Ly, top), kWall));
  for (int k = 0; k < L; ++k) {
    const double ceiling = k == 0 ? top - th : floors[k - 1] - th;
    boxes.push_back(make_aabb(V3(Lx - 0.3, cy - door, floors[k] + 2.5), V3(Lx, cy + door, ceiling), kWall));
  }
  // The tower: walls, a core inside the annulus, a landing per level, the helix.
  boxes.push_back(make_aabb(V3(Lx, cy - R_t, bottom), V3(cx + R_t, cy - R_t + 0.3, top), kWall));
  boxes.push_back(make_aabb(V3(Lx, cy + R_t - 0.3, bottom), V3(cx + R_t, cy + R_t, top), kWall));
  boxes.push_back(make_aabb(V3(cx + R_t - 0.3, cy - R_t, bottom), V3(cx + R_t, cy + R_t, top), kWall));
  boxes.push_back(make_aabb(V3(cx - 2.4, cy - 2.4, bottom), V3(cx + 2.4, cy + 2.4, top), kPillar));
  boxes.push_back(make_aabb(V3(cx - R_t, cy - R_t, bottom), V3(cx + R_t, cy + R_t, bottom + th), kConcrete));
  for (int k = 0; k < L; ++k)
    boxes.push_back(make_aabb(V3(Lx - 0.3, cy - door, floors[k] - th), V3(cx - r_drive + 2.0, cy + door, floors[k]), kConcrete));
  // Height of the helix at φ past the junction of level k (φ ∈ [0, 2π]).
  auto helix_z = [&](int k, double phi) {
    if (phi <= kFlat) return floors[k];
    if (phi >= 2 * M_PI - kFlat) return floors[k + 1];
    return floors[k] + (floors[k + 1] - floors[k]) * (phi - kFlat) / (2 * M_PI - 2 * kFlat);
  };
  auto position = [&](double phi, double r) { return V3(cx + r * std::cos(M_PI + phi), cy + r * std::sin(M_PI + phi), 0); };
  for (int k = 0; k + 1 < L; ++k)
    for (double a = k == 0 ? -kFlat : kFlat; a < 2 * M_PI - 1e-9; a += kStep) {
      const double b = a + kStep;
      const double za = a < 0 ? floors[k] : helix_z(k, a), zb = helix_z(k, b);
      const double mid = 0.5 * (a + b), r_mid = 0.5 * (r_in + r_out);
      const V3 radial = position(mid, 1.0) - V3(cx, cy, 0);
      const V3 tangent(-radial.y(), radial.x(), 0);  // counter-clockwise
      const double run = r_drive * kStep, slope = std::atan2(zb - za, run);
      Box box;
      box.R_site_box.col(0) = std::cos(slope) * tangent + std::sin(slope) * V3::UnitZ();
      box.R_site_box.col(1) = radial;
      box.R_site_box.col(2) = box.R_site_box.col(0).cross(radial);
      if (box.R_site_box(2, 2) < 0) box.R_site_box.col(1) = -radial, box.R_site_box.col(2) *= -1;
      box.half_m = V3(0.5 * r_out * kStep * 1.05, 0.5 * (r_out - r_in), 0.5 * th);
      const V3 surface = position(mid, r_mid) + V3(0, 0, 0.5 * (za + zb));
      box.center_site = surface - box.R_site_box.col(2) * (0.5 * th);
      box.reflectivity = kConcrete;
      box.axis_aligned = false;
      boxes.push_back(box);
    }

  std::mt19937_64 rng(static_cast<uint64_t>(config.seed) * 0x9E3779B97F4A7C15ull + 41);
  const double p = w.car_probability;
  fill_row({x_w + 3.5, x_e - 3.5, y_s + 3.5, 0.5 * Ly - 3.5, true}, floors, top, p, rng, &boxes);
  fill_row({x_w + 3.5, x_e - 3.5, 0.5 * Ly + 3.5, y_n - 3.5, true}, floors, top, p, rng, &boxes);

  // The route. A loop on level k ends at the east aisle's middle, facing the door.
  Route r;
  auto loop = [&](int k) {
    r.add(x_e, cy, floors[k]), r.add(x_e, y_n, floors[k]), r.add(x_w, y_n, floors[k]);
    r.add(x_w, y_s, floors[k]), r.add(x_e, y_s, floors[k]), r.add(x_e, cy, floors[k]);
  };
  auto helix = [&](int k, bool down) {  // from level k's junction to the next level's, down or up
    const V3 j = position(0, r_drive);
    r.add(Lx + 1.0, cy, floors[k]);
    r.add(j.x(), j.y(), floors[k]);
    const int n = 36;
    for (int i = 1; i < n; ++i) {
      const double phi = 2 * M_PI * i / n;
      if (down) {
        const V3 q = position(phi, r_drive);
        r.add(q.x(), q.y(), helix_z(k, phi));
      } else {  // clockwise from level k up to k − 1: the mirror of the way down
        const V3 q = position(-phi, r_drive);
        r.add(q.x(), q.y(), helix_z(k - 1, 2 * M_PI - phi));
      }
    }
    const double z_next = floors[down ? k + 1 : k - 1];
    r.add(j.x(), j.y(), z_next);
    r.add(Lx + 1.0, cy, z_next);
    r.add(x_e, cy, z_next);
  };
  r.add(x_e - 10.0, cy, floors[0]);
  for (int k = 0; k < L; ++k) {
    if (k > 0 || config.trajectory.loop_each_level) loop(k);  // else level 0 only at the end
    if (k + 1 < L) helix(k, true);
  }
  for (int k = L - 1; k >= 1; --k) {
    // Up through a middle level: its loop again, to come back to the door facing it
    // (the way from the helix to the east aisle and back would be a reversal on the spot).
    if (k < L - 1) loop(k);
    helix(k, false);
  }
  r.add(x_e, y_n, floors[0]), r.add(x_w, y_n, floors[0]), r.add(x_w, y_s, floors[0]);

  Site site;
  site.scene = Scene(std::move(boxes));
  site.motion = drive(r, speeds(r, config.trajectory), config);
  site.level_floor_z_m = floors;
  return site;
}

// A warehouse on a split level: the lower floor (level 0, z = 0) on the
// south half and the upper one (level 1, world.warehouse_split_m higher) on
// the north, joined by a ramp lane along the west wall. Their footprints
// differ and overlap in x; between them a retaining wall shows the step, so
// the ground near the edge holds both floors in view. Racks (5 m high) in
// rows; route: a loop below, up the ramp, a loop above, down, and part of
// the lower loop again.
Site build_warehouse(const SimulateConfig& config) {
  const WorldConfig& w = config.world;
  const double dz = w.warehouse_split_m, th = w.slab_thickness_m, ramp_len = dz / w.ramp_slope;
  const double Lx = w.size_x_m, y_step = 24.0, y_top = y_step + ramp_len, Ly = y_top + 26.0, lane = 7.0;
  const double roof = dz + 7.0;
  if (Lx < 40.0) throw ConfigError(strf("simulate.world.size_x_m: %.1f m is too short for the warehouse; need 40 m", Lx));
  std::vector<Box> boxes;
  boxes.push_back(make_aabb(V3(0, 0, -th), V3(Lx, y_step, 0), kConcrete));                   // lower floor
  boxes.push_back(make_aabb(V3(lane, y_step, -th), V3(Lx, y_top, dz), kConcrete));           // the step's block
  boxes.push_back(make_aabb(V3(0, y_top, dz - th), V3(Lx, Ly, dz), kConcrete));              // upper floor
  {  // the ramp along y at the west wall, rising northwards
    Box b = make_plank_x(y_step, 0.0, y_top, dz, -lane, 0.0, th, kConcrete);
    // make_plank_x builds along x: turn it by 90° about z onto the y axis ((x, y) → (−y, x)).
    const Eigen::Matrix3d Rz = Eigen::AngleAxisd(M_PI / 2, V3::UnitZ()).toRotationMatrix();
    b.R_site_box = Rz * b.R_site_box;
    b.center_site = Rz * b.center_site;
    boxes.push_back(b);
  }
  boxes.push_back(make_aabb(V3(0, 0, roof - th), V3(Lx, Ly, roof), kConcrete));
  boxes.push_back(make_aabb(V3(0, 0, -th), V3(0.3, Ly, roof), kWall));
  boxes.push_back(make_aabb(V3(Lx - 0.3, 0, -th), V3(Lx, Ly, roof), kWall));
  boxes.push_back(make_aabb(V3(0, 0, -th), V3(Lx, 0.3, roof), kWall));
  boxes.push_back(make_aabb(V3(0, Ly - 0.3, -th), V3(Lx, Ly, roof), kWall));
  // Racks: rows along x, 1.2 m deep, 5 m high, with gaps for cross aisles.
  std::mt19937_64 rng(static_cast<uint64_t>(config.seed) * 0x9E3779B97F4A7C15ull + 53);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  auto racks = [&](double y0, double y1, double z0) {
    for (double y = y0; y + 1.2 <= y1; y += 5.0)
      for (double x = 14.0; x + 10.0 <= Lx - 10.0; x += 12.0) {
        const double h = 3.5 + 1.5 * u(rng);
        boxes.push_back(make_aabb(V3(x, y, z0), V3(x + 10.0, y + 1.2, z0 + h), kCar));
      }
  };
  racks(7.0, y_step - 6.0, 0.0);
  racks(y_top + 6.0, Ly - 7.0, dz);

  Route r;
  const double xr = 0.5 * lane, x_e = Lx - 5.0;
  r.add(20.0, 3.5, 0.0), r.add(x_e, 3.5, 0.0), r.add(x_e, y_step - 3.5, 0.0), r.add(xr, y_step - 3.5, 0.0);
  r.add(xr, y_step, 0.0), r.add(xr, y_top, dz);
  r.add(xr, y_top + 3.0, dz), r.add(x_e, y_top + 3.0, dz), r.add(x_e, Ly - 3.5, dz), r.add(xr, Ly - 3.5, dz);
  r.add(xr, y_top, dz), r.add(xr, y_step, 0.0);
  r.add(xr, 3.5, 0.0), r.add(x_e, 3.5, 0.0), r.add(x_e, y_step - 3.5, 0.0), r.add(0.5 * Lx, y_step - 3.5, 0.0);

  Site site;
  site.scene = Scene(std::move(boxes));
  site.motion = drive(r, speeds(r, config.trajectory), config);
  site.level_floor_z_m = {0.0, dz};
  return site;
}

}  // namespace

Site build_site(const SimulateConfig& config) {
  if (config.world.site == "campus") return build_campus(config);
  if (config.world.site == "garage-helix") return build_garage_helix(config);
  if (config.world.site == "warehouse") return build_warehouse(config);
  return build_garage(config);
}

}  // namespace gs::sim
