#include "stages/assemble-map/assemble_map.hpp"

#include <algorithm>
#include <climits>
#include <chrono>
#include <cmath>
#include <exception>
#include <fstream>
#include <map>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/pcd.hpp"
#include "io/scan_reader.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "pipeline/files.hpp"
#include "pipeline/qa.hpp"
#include "stages/assemble-map/scan_pass.hpp"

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
// The final trajectory: loop-close, else optimize, else odometry.
fs::path final_trajectory(const fs::path& work, std::string* which) {
  for (const char* s : {"loop-close", "optimize", "odometry"}) {
    const fs::path f = work / s / "trajectory.tum";
    if (fs::exists(f)) return *which = s, f;
  }
  throw InputError(work / "odometry" / "trajectory.tum", "no trajectory (loop-close, optimize or odometry)");
}
}  // namespace

namespace {
// What the run knows of a floor: its plane (the optimized landmark's, else associate's) and path.
struct FloorInfo {
  json plane;                         // normal, offset_m, from
  FloorPlane fusion_plane;
  std::vector<Eigen::Vector3d> path;  // its key-frame positions under the final poses (the bowl's centre)
};
struct Floors {
  std::vector<int> scan_floor;  // per scan, -1: none (a ramp)
  std::map<int, FloorInfo> info;
};

Floors read_floors(StageContext& ctx, const io::Trajectory& traj, size_t n_scans) {
  Floors out;
  out.scan_floor.assign(n_scans, -1);
  const fs::path floors_file = ctx.work / "associate" / "floors.json";
  const fs::path kf_file = ctx.work / "keyframe-export" / "keyframes.json";
  if (!fs::exists(floors_file) || !fs::exists(kf_file)) return out;
  const json floors = io::read_artifact(floors_file, "groundslam.floors", 1);
  const io::Keyframes kfs = io::read_keyframes(kf_file);
  ctx.qa.input(floors_file, "floors");
  std::vector<int> kf_floor(kfs.keyframes.size(), -1);
  try {
    for (const json& f : floors.at("floors")) {
      const int id = json_int(f, "id", floors_file, "floor", 0);
      for (int k : json_ints(f.at("keyframes"), floors_file, "floor " + std::to_string(id) + ": \"keyframes\""))
        if (k >= 0 && size_t(k) < kf_floor.size()) kf_floor[size_t(k)] = id;
      FloorInfo& fi = out.info[id];
      fi.plane = {{"normal", f.at("normal")}, {"offset_m", f.at("height_m")}, {"from", "floors.json (associate)"}};
      fi.fusion_plane = {id, io::matrix_from_json<3, 1>(f.at("normal"), floors_file, "floor normal").normalized(),
                         f.at("height_m").get<double>()};
    }
  } catch (const json::exception& e) {
    throw InputError(floors_file, std::string("malformed floors: ") + e.what());
  }
  size_t k = 0;
  for (size_t s = 0; s < n_scans && !kfs.keyframes.empty(); ++s) {
    while (k + 1 < kfs.keyframes.size() && kfs.keyframes[k + 1].scan <= int(s)) ++k;
    out.scan_floor[s] = kf_floor[k];
  }
  for (size_t i = 0; i < kfs.keyframes.size(); ++i)
    if (kf_floor[i] >= 0 && kfs.keyframes[i].scan >= 0 && size_t(kfs.keyframes[i].scan) < n_scans)
      out.info[kf_floor[i]].path.push_back(traj[size_t(kfs.keyframes[i].scan)].T.translation());
  // The optimized planes of the floors, when there are.
  for (const char* st : {"loop-close", "optimize"}) {
    const fs::path g = ctx.work / st / "keyframes_optimized.json";
    if (!fs::exists(g)) continue;
    const json doc = io::read_artifact(g, "groundslam.keyframes_optimized", 1);
    try {
      for (const json& l : doc.at("landmarks")) {
        if (l.at("floor").is_null()) continue;
        const int id = json_int(l, "floor", g, "landmark");
        FloorInfo& fi = out.info[id];
        fi.plane = {{"normal", l.at("normal_world")}, {"offset_m", l.at("offset_m")}, {"from", std::string(st)}};
        fi.fusion_plane = {id, io::matrix_from_json<3, 1>(l.at("normal_world"), g, "landmark normal").normalized(),
                           l.at("offset_m").get<double>()};
      }
    } catch (const json::exception& e) {
      throw InputError(g, std::string("malformed optimized key-frames: ") + e.what());
    }
    break;
  }
  return out;
}

json number(double v) { return std::isfinite(v) ? json(v) : json(); }

// The top and side rasters of a map.
json view_rasters(const AssembleMapConfig& config, const std::vector<Eigen::Vector3d>& pts, std::optional<int> floor) {
  json top = raster_top(pts, config.raster_cell_m, config.raster_max_cells);
  json side = raster_side(pts, config.raster_cell_m, config.raster_max_cells);
  top["kind"] = "top_view";
  top["unit"] = "m";
  side["kind"] = "side_view";
  side["unit"] = "points";
  side["axes"] = {"x [m]", "z [m]"};
  if (floor) top["floor"] = side["floor"] = *floor;
  return json::array({top, side});
}

// A floor's quality figures (thickness, bowl, rasters) into q; warnings into qa.
void floor_quality(const AssembleMapConfig& config, int floor, const FloorInfo& fi,
                   const std::vector<Eigen::Vector3d>& pts, json& q, Qa& qa, const fs::path& floors_file) {
  const Eigen::Vector3d n = io::matrix_from_json<3, 1>(fi.plane.at("normal"), floors_file, "floor normal").normalized();
  const double d = fi.plane.at("offset_m").get<double>();
  const std::vector<Eigen::Vector3d> ground = ground_points(pts, n, d, config.ground_band_m, config.thickness_voxel_m);
  const Thickness t = plane_thickness(ground, n, d);
  const Bowl bowl = bowl_metric(ground, t.normal, t.offset_m, fi.path, config.bowl_near_m, config.bowl_far_m);
  q["floor"] = floor;
  q["plane_from"] = fi.plane.at("from");
  q["ground_points"] = t.points;
  q["ground_thickness_m"] = t.rms_m;
  q["ground_surface_thickness_m"] = t.surface_rms_m;
  q["ground_clutter_share"] = t.clutter_share;
  q["ground_normal"] = {t.normal.x(), t.normal.y(), t.normal.z()};
  q["ground_offset_m"] = t.offset_m;
  q["ground_bowl_m"] = number(bowl.bowl_m);
  q["bowl"] = {{"near_m", bowl.near_m}, {"far_m", bowl.far_m}, {"path_points", fi.path.size()},
               {"near_points", bowl.near_points}, {"far_points", bowl.far_points},
               {"near_median_m", number(bowl.near_median_m)}, {"far_median_m", number(bowl.far_median_m)}};
  if (!std::isfinite(bowl.bowl_m))
    qa.warn(strf("floor %d: no bowl metric: %d ground points within %.0f m of its key-frames, %d beyond %.0f m", floor,
                 bowl.near_points, bowl.near_m, bowl.far_points, bowl.far_m));
  json residual = raster_ground_residual(pts, t.normal, t.offset_m, config.ground_band_m, config.raster_cell_m,
                                         config.raster_max_cells);
  residual["floor"] = floor;
  q["rasters"].push_back(residual);
  log::info(strf("floor %d: %zu voxels, ground thickness %.3f m (surface %.3f m, %.1f %% clutter), bowl %.3f m", floor,
                 pts.size(), t.rms_m, t.surface_rms_m, 100.0 * t.clutter_share, bowl.bowl_m));
}

void write_cloud(const fs::path& file, const std::vector<Eigen::Vector3d>& pts) {
  PointCloud cloud;
  cloud.xyz.reserve(pts.size());
  for (const auto& p : pts) cloud.xyz.push_back(p.cast<float>());
  // Binary: LZF does not pay on float centroids (4.8 MB compressed for 4.9 MB raw on garage-small).
  io::write_pcd(file, cloud, io::PcdEncoding::binary);
}

// A map's counts and fusion figures, as its QA holds them.
void map_counts(Qa& qa, const MapPart& part, size_t voxels, const OctreeStats& os, const AssembleMapConfig& config,
                double range_sigma_m) {
  qa.count("scans", double(part.scans.size()));
  qa.count("points", double(part.points));
  qa.count("voxels", double(voxels));
  qa.count("octree_occupied_leaves", double(os.occupied_leaves));
  qa.count("octree_free_leaves", double(os.free_leaves));
  qa.count("octree_rays", double(os.rays));
  qa.count("octree_max_nodes", double(os.max_nodes));
  qa.count("octree_max_batch_cells", double(os.max_batch_cells));
  json& q = qa.quality();
  const FusionStats& f = part.fusion;
  q["fusion"] = {{"mode", config.ground_fusion}, {"planes", part.fusion_planes.size()}, {"range_sigma_m", range_sigma_m},
                 {"ground_points", f.ground_points}, {"kept_points", f.kept_points},
                 {"ground_voxels", f.ground_voxels}, {"kept_voxels", f.kept_voxels}, {"columns", f.columns}};
}

// Floor K's QA file of a site run that assembled it: the run's header, the floor's figures.
void write_floor_qa(const StageContext& ctx, Qa& fqa, int floor, double wall_s, double cpu_s) {
  json& d = fqa.doc();
  for (const char* k : {"started_at", "version_groundslam", "config", "config_file", "threads", "inputs"})
    if (ctx.qa.doc().contains(k)) d[k] = ctx.qa.doc()[k];
  d["floor"] = floor;
  d["status"] = "ok";
  d["timing"] = {{"wall_s", wall_s}, {"cpu_s", cpu_s}};
  d["peak_rss_mib"] = peak_rss_mib();
  // The config it ran with, as a floor's own run leaves it.
  if (fs::exists(ctx.out / "config.yaml"))
    fs::copy_file(ctx.out / "config.yaml", ctx.out / strf("floor_%d.config.yaml", floor), fs::copy_options::overwrite_existing);
  write_file_atomic(ctx.out / strf("floor_%d.qa.json", floor), d.dump(2) + "\n");
}
// The site's QA merges the floors' files: thickness and the angle between floors (parallelism, Fig. 10).
void merge_floor_qa(StageContext& ctx) {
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
  json& q = ctx.qa.quality();
  q["floors"] = floors;
  q["max_angle_between_floors_deg"] = max_angle * 180.0 / M_PI;
  log::info(strf("site: %zu floors merged", floors.size()));
}
}  // namespace

Result run(const AssembleMapConfig& config, StageContext& ctx, const std::vector<int>& with_floors) {
  config.validate();
  const auto wall_start = std::chrono::steady_clock::now();
  const double cpu_start = cpu_seconds();
  if (ctx.floor && !with_floors.empty()) throw ConfigError("--floors is for the site run, not with --floor");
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
  const fs::path floors_file = ctx.work / "associate" / "floors.json";
  const Floors floors = read_floors(ctx, traj, n_scans);
  if (ctx.floor && floors.info.empty())
    throw InputError(floors_file, "--floor given but the floors (and key-frames) are missing");
  std::vector<int> assembled = ctx.floor ? std::vector<int>{*ctx.floor} : with_floors;
  std::sort(assembled.begin(), assembled.end());
  assembled.erase(std::unique(assembled.begin(), assembled.end()), assembled.end());
  for (int k : assembled)
    if (!floors.info.count(k)) throw InputError(floors_file, strf("no floor %d", k));
  // The floors' done-markers (and last errors) are gone until this run writes them.
  for (int k : with_floors)
    for (const char* f : {"qa.json", "error.txt"}) fs::remove(ctx.out / strf("floor_%d.%s", k, f));

  // Scans through io::ScanReader (compensated as every stage after the odometry sees them)
  // ... with groundslam-calibrate's calibration when it ran (the identity when disabled or refused).
  const io::ScanReader reader(session, ctx.work, 0.0, io::work_calibration(ctx.work));
  if (reader.motion_source() != "none") ctx.qa.input(ctx.work / reader.motion_source(), "scan motion");
  if (fs::exists(ctx.work / "calibrate" / "calibration.json"))
    ctx.qa.input(ctx.work / "calibrate" / "calibration.json", "LiDAR calibration");
  // σ_r: the config's, else the session's sensor model, else the datasheets' 2 cm.
  const double range_sigma_m = config.range_sigma_m > 0                   ? config.range_sigma_m
                               : session.meta.lidar.range_noise_m > 0 ? session.meta.lidar.range_noise_m
                                                                        : 0.02;
  const SigmaModel sigma{range_sigma_m, config.elevation_sigma_deg * M_PI / 180.0};
  const bool nearest = config.ground_fusion == "nearest";

  // The parts: each assembled floor; the site (without --floor): its own voxels, or
  // (fusion all, floors assembled) the floors' and the rest's merged, with its own tree.
  std::vector<MapPart> parts;
  for (int k : assembled) {
    MapPart p;
    p.name = strf("floor %d", k);
    p.floor = k;
    for (size_t s = 0; s < n_scans; ++s)
      if (floors.scan_floor[s] == k) p.scans.push_back(s);
    if (nearest) p.fusion_planes = {floors.info.at(k).fusion_plane};
    parts.push_back(std::move(p));
  }
  const size_t n_floor_parts = parts.size();
  const bool site = !ctx.floor;
  // The site's voxels (fusion all): the sums of every floor's voxels and of
  // the scans on no floor, merged in floor order, whichever floors this run
  // assembles, so the site map is the same bit for bit when the site runs
  // alone (Slurm, floors up to date) or with its floors (make).
  const bool merged_site = site && !nearest;
  if (site) {
    MapPart p;
    p.name = "site";
    for (size_t s = 0; s < n_scans; ++s) p.scans.push_back(s);
    if (nearest)
      for (const auto& [id, fi] : floors.info) p.fusion_planes.push_back(fi.fusion_plane);
    p.has_voxels = !merged_site;
    parts.push_back(std::move(p));
  }
  if (merged_site) {
    for (const auto& [k, fi] : floors.info) {
      if (std::binary_search(assembled.begin(), assembled.end(), k)) continue;
      MapPart p;  // voxels for the site only: no file, no tree
      p.name = strf("floor %d (the site's voxels)", k);
      p.site_floor = k;
      for (size_t s = 0; s < n_scans; ++s)
        if (floors.scan_floor[s] == k) p.scans.push_back(s);
      p.octree = false;
      parts.push_back(std::move(p));
    }
    MapPart p;
    p.name = "rest";
    for (size_t s = 0; s < n_scans; ++s)
      if (!floors.info.count(floors.scan_floor[s])) p.scans.push_back(s);
    p.octree = false;
    parts.push_back(std::move(p));
  }

  PassTiming timing;
  OctreeSamples samples;
  scan_pass(config, reader, traj, sigma, parts, samples, ctx.threads,
            ctx.floor ? strf("assembling floor %d", *ctx.floor)
                      : strf("assembling the site and %zu floor(s)", n_floor_parts),
            timing);
  auto t0 = std::chrono::steady_clock::now();
  auto lap = [&t0] {
    const auto t = std::chrono::steady_clock::now();
    const double s = std::chrono::duration<double>(t - t0).count();
    t0 = t;
    return s;
  };

  // The floors' maps and QA figures (the site run keeps them for their files).
  std::vector<Qa> floor_qa;
  std::vector<size_t> floor_voxels;
  double t_pcd = 0, t_qa = 0;
  for (size_t i = 0; i < n_floor_parts; ++i) {
    const MapPart& p = parts[i];
    const int k = *p.floor;
    Qa& qa = ctx.floor ? ctx.qa : floor_qa.emplace_back("assemble-map");
    const std::vector<Eigen::Vector3d> pts = centroids(p.voxels, config.voxel_m);
    floor_voxels.push_back(pts.size());
    t_qa += lap();
    const fs::path pcd = ctx.out / strf("floor_%d.pcd", k);
    write_cloud(pcd, pts);
    qa.output(pcd);
    t_pcd += lap();
    json& q = qa.quality();
    q["trajectory"] = source;
    q["rasters"] = view_rasters(config, pts, k);
    floor_quality(config, k, floors.info.at(k), pts, q, qa, floors_file);
    if (p.scans.empty()) qa.warn(strf("no scan on floor %d", k));
    t_qa += lap();
  }
  // The site's map.
  size_t site_voxels = 0;
  if (site) {
    // In floor order, the rest last (the summation order of a shared voxel).
    std::vector<std::pair<int, const MapPart*>> order;
    for (const MapPart& p : parts)
      if (p.name == "site" ? p.has_voxels : merged_site)
        order.emplace_back(p.floor ? *p.floor : p.site_floor ? *p.site_floor : INT_MAX, &p);
    std::stable_sort(order.begin(), order.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
    std::vector<const std::vector<VoxelSum>*> lists;
    for (const auto& [key, p] : order) lists.push_back(&p->voxels);
    std::vector<Eigen::Vector3d> pts = merged_centroids(lists, config.voxel_m);
    for (MapPart& p : parts) std::vector<VoxelSum>().swap(p.voxels);
    site_voxels = pts.size();
    t_qa += lap();
    write_cloud(ctx.out / "map.pcd", pts);
    ctx.qa.output(ctx.out / "map.pcd");
    t_pcd += lap();
    ctx.qa.quality()["trajectory"] = source;
    ctx.qa.quality()["rasters"] = view_rasters(config, pts, std::nullopt);
    t_qa += lap();
  }
  for (MapPart& p : parts) std::vector<VoxelSum>().swap(p.voxels);

  // The OctoMaps from the pass's samples, one tree at a time (the memory of one); each
  // scan's samples freed once no tree left takes them.
  log::info(strf("voxel maps written, peak RSS %.0f MiB", peak_rss_mib()));
  std::vector<int> uses(n_scans, 0);
  for (const MapPart& p : parts)
    if (p.octree)
      for (size_t s : p.octree_scans) ++uses[s];
  size_t n_trees = 0;
  std::vector<OctreeStats> tree_stats(parts.size());
  for (size_t i = 0; i < parts.size(); ++i) {
    const MapPart& p = parts[i];
    if (!p.octree) continue;
    const fs::path bt = ctx.out / (p.floor ? strf("floor_%d.bt", *p.floor) : std::string("map.bt"));
    tree_stats[i] = build_octree(config, p, samples, traj, bt);
    ++n_trees;
    for (size_t s : p.octree_scans)
      if (--uses[s] == 0) std::vector<Eigen::Vector3f>().swap(samples.points[s]);
  }
  samples.points.clear();
  const double t_octree = lap();

  // QA: each floor's file (the site run's), then the site's merging them.
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - wall_start).count();
  const double cpu = cpu_seconds() - cpu_start;
  for (size_t i = 0; i < n_floor_parts; ++i) {
    Qa& qa = ctx.floor ? ctx.qa : floor_qa[i];
    const int k = *parts[i].floor;
    qa.output(ctx.out / strf("floor_%d.bt", k));
    map_counts(qa, parts[i], floor_voxels[i], tree_stats[i], config, range_sigma_m);
    if (ctx.floor)
      for (const auto& [key, value] : reader.counts().qa_counts()) qa.count(key, double(value));  // how the scans were compensated
    else
      write_floor_qa(ctx, qa, k, wall, cpu);  // the shared pass's time and memory
  }
  Result result;
  if (site) {
    const MapPart& sp = parts[n_floor_parts];
    ctx.qa.output(ctx.out / "map.bt");
    map_counts(ctx.qa, sp, site_voxels, tree_stats[n_floor_parts], config, range_sigma_m);
    for (const auto& [key, value] : reader.counts().qa_counts()) ctx.qa.count(key, double(value));
    size_t points = 0;
    for (size_t i = 0; i < parts.size(); ++i)
      if (parts[i].has_voxels && (i >= n_floor_parts || merged_site)) points += parts[i].points;
    ctx.qa.count("points", double(points));
    merge_floor_qa(ctx);
    result = {sp.scans.size(), points, site_voxels};
  } else {
    result = {parts[0].scans.size(), parts[0].points, floor_voxels[0]};
  }
  const double t_write_qa = lap();
  ctx.qa.quality()["timing_s"] = {{"read_transform", timing.read_s}, {"voxels", timing.voxels_s},
                                  {"centroids", timing.extract_s}, {"write_pcd", t_pcd}, {"floor_qa", t_qa},
                                  {"octrees", t_octree}, {"qa", t_write_qa}};
  log::info(strf("timing [s]: read+transform %.2f, voxels %.2f, centroids %.2f, pcd %.2f, floor QA+rasters %.2f, "
                 "octrees %.2f (%zu trees), QA files %.2f",
                 timing.read_s, timing.voxels_s, timing.extract_s, t_pcd, t_qa, t_octree, n_trees, t_write_qa));
  return result;
}

}  // namespace gs::assemble_map
