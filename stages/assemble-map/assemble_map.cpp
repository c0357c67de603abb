#include "stages/assemble-map/assemble_map.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <exception>
#include <fstream>
#include <limits>
#include <map>
#include <unordered_map>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/pcd.hpp"
#include "io/scan_reader.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "pipeline/motion.hpp"
#include "pipeline/registration.hpp"

namespace gs::assemble_map {

namespace fs = std::filesystem;
using json = nlohmann::json;

void AssembleMapConfig::validate() const {
  auto require = [](bool ok, const char* what) {
    if (!ok) throw ConfigError(std::string("assemble-map.") + what);
  };
  require(voxel_m > 0, "voxel_m must be > 0");
  require(octree_resolution_m > 0, "octree_resolution_m must be > 0");
  require(max_ray_m > 0, "max_ray_m must be > 0");
  require(octree_points_per_scan > 0, "octree_points_per_scan must be > 0");
  require(octree_scan_stride >= 1, "octree_scan_stride must be >= 1");
  require(octree_batch_scans >= 1, "octree_batch_scans must be >= 1");
  require(max_range_m > min_range_m && min_range_m >= 0, "max_range_m must be > min_range_m >= 0");
  require(ground_band_m > 0, "ground_band_m must be > 0");
  require(thickness_voxel_m > 0, "thickness_voxel_m must be > 0");
  require(raster_cell_m > 0, "raster_cell_m must be > 0");
  require(raster_max_cells >= 8, "raster_max_cells must be >= 8");
  require(fusion_column_m > 0, "fusion_column_m must be > 0");
  require(fusion_sigma_ratio >= 1.01, "fusion_sigma_ratio must be >= 1.01");
  require(range_sigma_m >= 0, "range_sigma_m must be >= 0 (0: from the session)");
  require(elevation_sigma_deg >= 0, "elevation_sigma_deg must be >= 0");
  require(bowl_far_m > bowl_near_m && bowl_near_m > 0, "bowl_far_m must be > bowl_near_m > 0");
}

namespace {
struct Stopwatch {
  std::chrono::steady_clock::time_point t0 = std::chrono::steady_clock::now();
  double lap() {
    const auto t = std::chrono::steady_clock::now();
    const double s = std::chrono::duration<double>(t - t0).count();
    t0 = t;
    return s;
  }
};

std::vector<Eigen::Vector3d> stride_sample(const std::vector<Eigen::Vector3d>& pts, int target) {
  if (int(pts.size()) <= target) return pts;
  std::vector<Eigen::Vector3d> out;
  const double step = double(pts.size()) / target;
  for (double i = 0; i < double(pts.size()); i += step) out.push_back(pts[size_t(i)]);
  return out;
}

// The final trajectory: loop-close, else optimize, else odometry.
fs::path final_trajectory(const fs::path& work, std::string* which) {
  for (const char* s : {"loop-close", "optimize", "odometry"}) {
    const fs::path f = work / s / "trajectory.tum";
    if (fs::exists(f)) return *which = s, f;
  }
  throw InputError(work / "odometry" / "trajectory.tum", "no trajectory (loop-close, optimize or odometry)");
}
}  // namespace

Result run(const AssembleMapConfig& config, StageContext& ctx) {
  config.validate();
  const io::Session session = io::open_session(ctx.session);
  ctx.qa.input(ctx.session, "session");
  std::string source;
  const fs::path traj_file = final_trajectory(ctx.work, &source);
  const io::Trajectory traj = io::read_tum(traj_file);
  ctx.qa.input(traj_file, "trajectory");
  const size_t n_scans = std::min(traj.size(), session.scan_files.size());
  if (traj.size() != session.scan_files.size())
    ctx.qa.warn(strf("%s has %zu poses for %zu scans: the first %zu assembled", traj_file.c_str(), traj.size(),
                     session.scan_files.size(), n_scans));

  // Floors: the key-frames of each floor; a scan goes with its last key-frame.
  std::vector<int> scan_floor(n_scans, -1);
  json floor_plane;  // normal, offset of floor K
  std::map<int, FloorPlane> planes;  // every floor's plane: the optimized landmark's, else associate's
  std::vector<Eigen::Vector3d> floor_path;  // floor K's key-frame positions under the final poses (the bowl's centre)
  const fs::path floors_file = ctx.work / "associate" / "floors.json";
  const fs::path kf_file = ctx.work / "keyframe-export" / "keyframes.json";
  if (fs::exists(floors_file) && fs::exists(kf_file)) {
    const json floors = io::read_artifact(floors_file, "groundslam.floors", 1);
    const io::Keyframes kfs = io::read_keyframes(kf_file);
    ctx.qa.input(floors_file, "floors");
    std::vector<int> kf_floor(kfs.keyframes.size(), -1);
    try {
      for (const json& f : floors.at("floors")) {
        const int id = json_int(f, "id", floors_file, "floor", 0);
        for (int k : json_ints(f.at("keyframes"), floors_file, "floor " + std::to_string(id) + ": \"keyframes\""))
          if (k >= 0 && size_t(k) < kf_floor.size()) kf_floor[size_t(k)] = id;
        if (ctx.floor && id == *ctx.floor)
          floor_plane = {{"normal", f.at("normal")}, {"offset_m", f.at("height_m")}, {"from", "floors.json (associate)"}};
        planes[id] = {id, io::matrix_from_json<3, 1>(f.at("normal"), floors_file, "floor normal").normalized(),
                      f.at("height_m").get<double>()};
      }
    } catch (const json::exception& e) {
      throw InputError(floors_file, std::string("malformed floors: ") + e.what());
    }
    size_t k = 0;
    for (size_t s = 0; s < n_scans && !kfs.keyframes.empty(); ++s) {
      while (k + 1 < kfs.keyframes.size() && kfs.keyframes[k + 1].scan <= int(s)) ++k;
      scan_floor[s] = kf_floor[k];
    }
    for (size_t i = 0; i < kfs.keyframes.size(); ++i)
      if (ctx.floor && kf_floor[i] == *ctx.floor && kfs.keyframes[i].scan >= 0 && size_t(kfs.keyframes[i].scan) < n_scans)
        floor_path.push_back(traj[size_t(kfs.keyframes[i].scan)].T.translation());
    // The optimized planes of the floors, when there are.
    for (const char* st : {"loop-close", "optimize"}) {
      const fs::path g = ctx.work / st / "keyframes_optimized.json";
      if (!fs::exists(g)) continue;
      const json doc = io::read_artifact(g, "groundslam.keyframes_optimized", 1);
      try {
        for (const json& l : doc.at("landmarks")) {
          if (l.at("floor").is_null()) continue;
          const int id = json_int(l, "floor", g, "landmark");
          if (ctx.floor && id == *ctx.floor)
            floor_plane = {{"normal", l.at("normal_world")}, {"offset_m", l.at("offset_m")}, {"from", std::string(st)}};
          planes[id] = {id, io::matrix_from_json<3, 1>(l.at("normal_world"), g, "landmark normal").normalized(),
                        l.at("offset_m").get<double>()};
        }
      } catch (const json::exception& e) {
        throw InputError(g, std::string("malformed optimized key-frames: ") + e.what());
      }
      break;
    }
  } else if (ctx.floor) {
    throw InputError(floors_file, "--floor given but the floors (and key-frames) are missing");
  }
  if (ctx.floor && floor_plane.is_null()) throw InputError(floors_file, strf("no floor %d", *ctx.floor));

  // Scans through io::ScanReader (compensated as every stage after the odometry sees them), read,
  // transformed and ray cast in parallel a chunk at a time; accumulated in scan order.
  // ... with groundslam-calibrate's calibration when it ran (the identity when disabled or refused).
  const io::ScanReader reader(session, ctx.work, 0.0, io::work_calibration(ctx.work));
  if (reader.motion_source() != "none") ctx.qa.input(ctx.work / reader.motion_source(), "scan motion");
  if (fs::exists(ctx.work / "calibrate" / "calibration.json"))
    ctx.qa.input(ctx.work / "calibrate" / "calibration.json", "LiDAR calibration");
  std::vector<size_t> todo;
  for (size_t s = 0; s < n_scans; ++s)
    if (!ctx.floor || scan_floor[s] == *ctx.floor) todo.push_back(s);
  // Ground fusion: floor K's plane (the site: every floor's); none fuses every return.
  std::vector<FloorPlane> fusion_planes;
  if (config.ground_fusion == "nearest")
    for (const auto& [id, plane] : planes)
      if (!ctx.floor || id == *ctx.floor) fusion_planes.push_back(plane);
  // σ_r: the config's, else the session's sensor model, else the datasheets' 2 cm.
  const double range_sigma_m = config.range_sigma_m > 0                   ? config.range_sigma_m
                               : session.meta.lidar.range_noise_m > 0 ? session.meta.lidar.range_noise_m
                                                                        : 0.02;
  const SigmaModel sigma{range_sigma_m, config.elevation_sigma_deg * M_PI / 180.0};
  MapVoxels map(config.voxel_m, fusion_planes, config.ground_band_m, sigma, config.fusion_sigma_ratio,
                config.fusion_column_m);
  Octree octree(config.octree_resolution_m, config.max_ray_m, config.octree_batch_scans);
  Result result;
  Progress progress(ctx.floor ? strf("assembling floor %d", *ctx.floor) : std::string("assembling the site"), todo.size());
  const size_t chunk = size_t(std::max(1, ctx.threads)) * 4;
  Stopwatch sw;
  double t_read = 0, t_voxels = 0, t_octree = 0;
  const size_t stride = size_t(config.octree_scan_stride);
  std::vector<std::vector<Eigen::Vector3d>> world(chunk);
  std::vector<RayKeys> keys(chunk);
  std::vector<std::vector<MapVoxels::Tag>> tags(chunk);  // ground or not, σ bin: in parallel, the fusion serial
  for (size_t c0 = 0; c0 < todo.size(); c0 += chunk) {
    const int n = int(std::min(chunk, todo.size() - c0));
    std::exception_ptr error;
#pragma omp parallel for schedule(dynamic, 1)
    for (int i = 0; i < n; ++i) {
      try {
        const size_t s = todo[c0 + size_t(i)];
        const PointCloud scan = reader.read(s);
        const Eigen::Isometry3d& T = traj[s].T;
        std::vector<Eigen::Vector3d>& w = world[size_t(i)];
        w.clear();
        w.reserve(scan.size());
        const double r0 = config.min_range_m * config.min_range_m, r1 = config.max_range_m * config.max_range_m;
        for (const auto& p : scan.xyz) {
          const Eigen::Vector3d q = p.cast<double>();
          const double r2 = q.squaredNorm();
          if (r2 < r0 || r2 > r1) continue;
          w.push_back(T * q);
        }
        std::vector<MapVoxels::Tag>& tg = tags[size_t(i)];
        tg.resize(w.size());
        for (size_t j = 0; j < w.size(); ++j) tg[j] = map.tag(w[j], T.translation());
        if ((c0 + size_t(i)) % stride == 0)
          octree.ray_keys(stride_sample(w, config.octree_points_per_scan), T.translation(), keys[size_t(i)]);
      } catch (...) {
#pragma omp critical(assemble_map_error)
        if (!error) error = std::current_exception();
      }
    }
    if (error) std::rethrow_exception(error);
    t_read += sw.lap();
    for (int i = 0; i < n; ++i) {
      const std::vector<Eigen::Vector3d>& w = world[size_t(i)];
      for (size_t j = 0; j < w.size(); ++j) map.add(w[j], tags[size_t(i)][j]);
      result.points += world[size_t(i)].size();
      t_voxels += sw.lap();
      if ((c0 + size_t(i)) % stride == 0) octree.add(keys[size_t(i)]);
      t_octree += sw.lap();
      progress.tick();
    }
  }
  progress.done();
  const size_t used = todo.size();
  world.clear();
  keys.clear();
  tags.clear();
  result.scans = used;
  if (used == 0) ctx.qa.warn(ctx.floor ? strf("no scan on floor %d", *ctx.floor) : std::string("no scans"));

  FusionStats fusion;
  const std::vector<Eigen::Vector3d> pts = map.centroids(&fusion);
  result.voxels = pts.size();
  PointCloud cloud;
  cloud.xyz.reserve(pts.size());
  for (const auto& p : pts) cloud.xyz.push_back(p.cast<float>());
  const fs::path pcd_file = ctx.floor ? ctx.out / strf("floor_%d.pcd", *ctx.floor) : ctx.out / "map.pcd";
  const fs::path bt_file = ctx.floor ? ctx.out / strf("floor_%d.bt", *ctx.floor) : ctx.out / "map.bt";
  // Binary: LZF does not pay on float centroids (4.8 MB compressed for 4.9 MB raw on garage-small).
  const double t_centroids = sw.lap();
  io::write_pcd(pcd_file, cloud, io::PcdEncoding::binary);
  const double t_pcd = sw.lap();
  ctx.qa.output(pcd_file);
  const OctreeStats os = octree.finish_and_write(bt_file);
  const double t_bt = sw.lap();
  ctx.qa.output(bt_file);

  ctx.qa.count("scans", double(result.scans));
  ctx.qa.count("points", double(result.points));
  ctx.qa.count("voxels", double(result.voxels));
  ctx.qa.count("octree_occupied_leaves", double(os.occupied_leaves));
  ctx.qa.count("octree_free_leaves", double(os.free_leaves));
  ctx.qa.count("octree_rays", double(os.rays));
  for (const auto& [key, value] : reader.counts().qa_counts()) ctx.qa.count(key, double(value));  // how the scans were compensated
  ctx.qa.count("octree_max_nodes", double(os.max_nodes));
  ctx.qa.count("octree_max_batch_cells", double(os.max_batch_cells));
  json& q = ctx.qa.quality();
  q["trajectory"] = source;
  q["fusion"] = {{"mode", config.ground_fusion}, {"planes", fusion_planes.size()}, {"range_sigma_m", range_sigma_m},
                 {"ground_points", fusion.ground_points}, {"kept_points", fusion.kept_points},
                 {"ground_voxels", fusion.ground_voxels}, {"kept_voxels", fusion.kept_voxels},
                 {"columns", fusion.columns}};
  json top = raster_top(pts, config.raster_cell_m, config.raster_max_cells);
  json side = raster_side(pts, config.raster_cell_m, config.raster_max_cells);
  top["kind"] = "top_view";
  top["unit"] = "m";
  side["kind"] = "side_view";
  side["unit"] = "points";
  side["axes"] = {"x [m]", "z [m]"};
  if (ctx.floor) top["floor"] = side["floor"] = *ctx.floor;
  q["rasters"] = json::array({top, side});
  if (ctx.floor) {
    const Eigen::Vector3d n = io::matrix_from_json<3, 1>(floor_plane.at("normal"), floors_file, "floor normal").normalized();
    const std::vector<Eigen::Vector3d> ground = ground_points(pts, n, floor_plane.at("offset_m").get<double>(),
                                                              config.ground_band_m, config.thickness_voxel_m);
    const Thickness t = plane_thickness(ground, n, floor_plane.at("offset_m").get<double>());
    const Bowl bowl = bowl_metric(ground, t.normal, t.offset_m, floor_path, config.bowl_near_m, config.bowl_far_m);
    auto number = [](double v) { return std::isfinite(v) ? json(v) : json(); };
    q["floor"] = *ctx.floor;
    q["plane_from"] = floor_plane.at("from");
    q["ground_points"] = t.points;
    q["ground_thickness_m"] = t.rms_m;
    q["ground_normal"] = {t.normal.x(), t.normal.y(), t.normal.z()};
    q["ground_offset_m"] = t.offset_m;
    q["ground_bowl_m"] = number(bowl.bowl_m);
    q["bowl"] = {{"near_m", bowl.near_m}, {"far_m", bowl.far_m}, {"path_points", floor_path.size()},
                 {"near_points", bowl.near_points}, {"far_points", bowl.far_points},
                 {"near_median_m", number(bowl.near_median_m)}, {"far_median_m", number(bowl.far_median_m)}};
    if (!std::isfinite(bowl.bowl_m))
      ctx.qa.warn(strf("floor %d: no bowl metric: %d ground points within %.0f m of its key-frames, %d beyond %.0f m",
                       *ctx.floor, bowl.near_points, bowl.near_m, bowl.far_points, bowl.far_m));
    json residual = raster_ground_residual(pts, t.normal, t.offset_m, config.ground_band_m, config.raster_cell_m,
                                           config.raster_max_cells);
    residual["floor"] = *ctx.floor;
    q["rasters"].push_back(residual);
    log::info(strf("floor %d: %zu scans, %zu voxels, ground thickness %.3f m, bowl %.3f m (fusion %s: %zu of %zu ground returns kept)",
                   *ctx.floor, used, pts.size(), t.rms_m, bowl.bowl_m, config.ground_fusion.c_str(),
                   fusion.kept_points, fusion.ground_points));
  } else {
    // Merge the floors' QA: thickness and the angle between floors (parallelism, Fig. 10).
    json floors = json::array();
    std::vector<Eigen::Vector3d> normals;
    for (int k = 0; k < 1000; ++k) {
      const fs::path f = ctx.out / strf("floor_%d.qa.json", k);
      if (!fs::exists(f)) continue;
      std::ifstream in(f);
      const json fq = json::parse(in, nullptr, false);
      if (fq.is_discarded()) throw InputError(f, "not valid JSON");
      ctx.qa.input(f, "floor QA");
      json entry = fq.at("quality");
      entry["counts"] = fq.at("counts");
      floors.push_back(entry);
      if (entry.contains("ground_normal"))
        normals.push_back(io::matrix_from_json<3, 1>(entry["ground_normal"], f, "ground_normal"));
    }
    double max_angle = 0;
    for (size_t a = 0; a < normals.size(); ++a)
      for (size_t b = a + 1; b < normals.size(); ++b)
        max_angle = std::max(max_angle, std::acos(std::min(1.0, std::abs(normals[a].normalized().dot(normals[b].normalized())))));
    q["floors"] = floors;
    q["max_angle_between_floors_deg"] = max_angle * 180.0 / M_PI;
    log::info(strf("site: %zu scans, %zu voxels, %zu floors merged", used, pts.size(), floors.size()));
  }
  q["timing_s"] = {{"read_transform_raycast", t_read}, {"voxels", t_voxels}, {"octree_update", t_octree}, {"octree_tree_update", os.tree_update_s},
                   {"centroids", t_centroids}, {"write_pcd", t_pcd}, {"octree_finish_write", t_bt},
                   {"qa", sw.lap()}};
  log::info(strf("timing [s]: read+transform+ray cast %.2f, voxels %.2f, octree counts+update %.2f (tree %.2f), "
                 "centroids %.2f, pcd %.2f, octree finish+write %.2f; octree max %zu nodes, batch %zu cells",
                 t_read, t_voxels, t_octree, os.tree_update_s, t_centroids, t_pcd, t_bt, os.max_nodes,
                 os.max_batch_cells));
  return result;
}

}  // namespace gs::assemble_map

