// groundslam-assemble-map: the maps (paper §IV-E, Fig. 10). Per floor
// (--floor K): the compensated scans of the floor's key-frames transformed by
// the final poses (loop-close, else optimize, else odometry trajectory.tum),
// voxel-centroid filtered → floor_K.pcd; an OctoMap floor_K.bt with free
// space by ray casting from scans downsampled to ~octree_points_per_scan
// points (max ray length, discretized insertion). Without --floor: every
// scan, ramps included → map.pcd + map.bt, and the floor_K.qa.json merged
// into qa.json (floors, parallelism). With --floors K,... (what `make map`
// runs) the site run assembles those floors too, in its one pass over the
// scans (scan_pass.hpp): each floor's files as its own run writes them, its
// floor_K.qa.json with the shared run's time and memory (and without the
// compensation counts, which the site's qa.json has for every scan).
//
// A scan belongs to the floor of the last key-frame at or before it
// (associate/floors.json lists each floor's key-frames); scans of key-frames
// without a floor (ramps) go to the site map only.
//
// Memory is bounded by streaming: a chunk of 4 × threads scans at a time
// (read and transformed in parallel through io::ScanReader, summed into the
// voxels in parallel shards), flat voxel hashes of sums (32-64 bytes a voxel:
// the maps' size, not the session's), the octrees' stride-sampled points (12
// bytes a point); then the OctoMaps one at a time, each with one batch of
// ray-cast cell counts.
//
// Ground fusion (issue 18, ground_fusion: nearest; off by default): the map voxels near a
// floor's plane keep, per x-y column, only the returns with the least σ
// along the floor's normal (SigmaModel: range and incidence), so far,
// grazing returns do not fatten the floor where nearer ones exist; `all`
// fuses every return (as before). The OctoMap always takes every return.
//
// QA (quality): points, voxels; ground thickness = RMS distance of the
// floor's ground points (within ground_band_m of the floor's plane from the
// optimized landmarks, 0.1 m voxel centroids) to their least-squares plane;
// the bowl metric (bowl_metric: the median residual of those ground points
// beyond bowl_far_m of the floor's key-frames minus that within
// bowl_near_m); the fusion's counts;
// the floor's normal (the site run gives the angle between floors); rasters
// for the report: {name, width, height, x0, y0, cell_m, values (row-major,
// row 0 at y0 / z0, null = empty)} — "top" (max height per x-y cell) and
// "side" (point count per x-z cell).
#pragma once

#include <string>
#include <vector>

#include "pipeline/runtime.hpp"
#include "stages/assemble-map/floor_qa.hpp"
#include "stages/assemble-map/octree.hpp"
#include "stages/assemble-map/voxels.hpp"

namespace gs::assemble_map {

struct AssembleMapConfig {
  double voxel_m = 0.05;               // map voxel (centroid per voxel) [m]
  double octree_resolution_m = 0.1;    // OctoMap resolution [m]
  double max_ray_m = 30.0;             // rays longer than this are cut (free space up to it) [m]
  int octree_points_per_scan = 10000;  // each scan downsampled to about this many points for ray casting
  int octree_scan_stride = 5;          // every N-th scan is ray cast into the octree
  int octree_batch_scans = 10;         // ray-cast scans counted together, then one tree update per cell
  double max_range_m = 80.0;           // points farther from the sensor are dropped [m]
  double min_range_m = 1.0;            // points closer (the vehicle) are dropped [m]
  double ground_band_m = 0.2;          // ground points: within this of the floor's plane [m]
  double thickness_voxel_m = 0.1;      // ground points voxel-centroid filtered at this before the RMS [m]
  double raster_cell_m = 0.25;         // raster cell [m]
  int raster_max_cells = 400;          // the raster's larger side at most this many cells (cell grows)
  // Range-aware fusion of the ground (issue 18, GroundFusion below).
  // Default all: on the matrix's demo32 and demo64 `nearest` changed no
  // floor's thickness or bowl by more than 0.8 cm, for worse as often as for
  // better, and costs 19 % site RSS; the bowl is the sensor's (calibrate).
  std::string ground_fusion = "all";  // nearest: a ground column keeps its least-σ observations; all: every return
  double fusion_column_m = 0.05;       // ground columns whose returns compete: the map voxel's side (issue 18: "a map voxel's ground points") [m]
  double fusion_sigma_ratio = 2.0;     // kept: σ within √ratio..ratio of the column's best (σ binned by √ratio)
  double range_sigma_m = 0.0;          // σ model: range error, 1σ (0: session.yaml's lidar.range_noise_m, else 0.02, the HDL-32E / VLP-16 datasheets' ±2 cm) [m]
  double elevation_sigma_deg = 0.1;    // σ model: beam elevation error, 1σ (the order intrinsic calibrations find; KITTI's hand fix is 0.22°) [deg]
  double bowl_near_m = 5.0;            // bowl metric: ground within this of the floor's key-frames (issue 18's definition) [m]
  double bowl_far_m = 20.0;            // bowl metric: against ground farther than this from them (issue 18's definition) [m]
  template <class V>
  void visit(V& v) {
    v("voxel_m", voxel_m, "map voxel (one centroid per voxel) [m]");
    v("octree_resolution_m", octree_resolution_m, "OctoMap resolution [m]");
    v("max_ray_m", max_ray_m, "rays are cut at this length, free space up to it [m]");
    v("octree_points_per_scan", octree_points_per_scan, "scans downsampled to about this many points for ray casting");
    v("octree_scan_stride", octree_scan_stride, "every N-th scan is ray cast into the octree");
    v("octree_batch_scans", octree_batch_scans, "ray-cast scans counted together, then one tree update per cell (1: per scan)");
    v("max_range_m", max_range_m, "points farther from the sensor are dropped [m]");
    v("min_range_m", min_range_m, "points closer to the sensor (the vehicle) are dropped [m]");
    v("ground_band_m", ground_band_m, "ground points: within this of the floor's plane [m]");
    v("thickness_voxel_m", thickness_voxel_m, "ground points voxel-centroid filtered at this before the RMS [m]");
    v("raster_cell_m", raster_cell_m, "raster cell [m]");
    v("raster_max_cells", raster_max_cells, "the raster's larger side at most this many cells");
    v.choice("ground_fusion", ground_fusion, {"nearest", "all"},
             "nearest: a map column's ground points from its least-sigma observations (range, incidence); all: every return");
    v("fusion_column_m", fusion_column_m, "ground columns whose returns compete: this side in x, y [m]");
    v("fusion_sigma_ratio", fusion_sigma_ratio,
      "ground points kept when their sigma is within sqrt(ratio)..ratio of their column's best (sigma binned by sqrt(ratio))");
    v("range_sigma_m", range_sigma_m,
      "sigma model: range error, 1 sigma; 0: session.yaml's lidar.range_noise_m, else 0.02 (HDL-32E / VLP-16 datasheets) [m]");
    v("elevation_sigma_deg", elevation_sigma_deg,
      "sigma model: beam elevation error, 1 sigma (the order intrinsic calibrations find; KITTI's hand fix is 0.22) [deg]");
    v("bowl_near_m", bowl_near_m, "bowl metric: median of the ground within this of the floor's key-frames [m]");
    v("bowl_far_m", bowl_far_m, "bowl metric: minus it from the median farther than this [m]");
  }
  void validate() const;
};

struct Result {
  size_t scans = 0, points = 0, voxels = 0;
};
// --floor K: floor K's map; else the site's, and with `with_floors` those floors' in the same pass.
Result run(const AssembleMapConfig& config, StageContext& ctx, const std::vector<int>& with_floors = {});

}  // namespace gs::assemble_map
