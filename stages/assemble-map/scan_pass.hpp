// The one pass over the scans that feeds every map of a run (issue 19): each
// assembled floor's voxels and the site's, and the points the OctoMaps ray
// cast, kept for the trees built after it.
//
// A scan is read, compensated (io::ScanReader) and transformed once, a chunk
// of 4 × threads scans in parallel; its points are bucketed by shard (a hash
// of the voxel's fusion column, so a column's voxels share a shard) and the
// shards take them in parallel, each in scan order: every voxel sums the same
// returns in the same order as a serial pass, whatever the threads.
//
// The site's voxels: with ground_fusion all, the sums of every floor's
// voxels (a floor the run does not assemble is a part for the site alone)
// and of the rest (the scans on no floor) added up in floor order
// (merged_centroids): the same site map bit for bit whichever floors a run
// assembles, its centroids differing from one serial sum only in float
// rounding where two parts share a voxel; with nearest (a site column's
// returns compete across floors) the site is its own part.
//
// The OctoMaps: every octree_scan_stride-th scan of a part (as a run of the
// part alone picks them) keeps its stride-sampled points in the sensor frame
// (~octree_points_per_scan × 12 bytes); the trees are built from them after
// the pass, one at a time, so the voxel tables and the trees never share the
// memory and the trees not with each other; a tree takes two threads, one
// casting the next batch's rays while the other counts the current batch in.
#pragma once

#include <Eigen/Geometry>
#include <optional>
#include <string>
#include <vector>

#include "io/scan_reader.hpp"
#include "io/trajectory.hpp"
#include "stages/assemble-map/assemble_map.hpp"

namespace gs::assemble_map {

// A map of the run: a floor's (its scans), the site's (every scan), or, for
// the site's voxels, a floor not assembled or the rest (the scans on no floor).
struct MapPart {
  std::string name;                      // "floor 3", "site", "rest"
  std::optional<int> floor;              // the floor's id (an assembled floor: its files)
  std::optional<int> site_floor;         // a floor this run does not assemble: its voxels for the site's
  std::vector<size_t> scans;             // the scans it takes, ascending
  std::vector<FloorPlane> fusion_planes; // ground fusion's planes (none: every return)
  bool has_voxels = true;                // its own voxels (the site's tree alone when the site is merged)
  bool octree = true;                    // its own OctoMap
  // Filled by the pass:
  std::vector<VoxelSum> voxels;          // sorted by key, one a voxel
  FusionStats fusion;
  size_t points = 0;                     // returns in range
  std::vector<size_t> octree_scans;      // the scans its OctoMap ray casts
};

struct PassTiming {
  double read_s = 0, voxels_s = 0, extract_s = 0;  // read+transform+bucket, voxel sums, sorted extraction
};

// The ray-cast points of the scans the OctoMaps take, in the sensor frame.
struct OctreeSamples {
  std::vector<std::vector<Eigen::Vector3f>> points;  // by scan; empty when no tree takes it
};

// Runs the pass over every part's scans; fills the parts and the samples.
void scan_pass(const AssembleMapConfig& config, const io::ScanReader& reader, const io::Trajectory& traj,
               const SigmaModel& sigma, std::vector<MapPart>& parts, OctreeSamples& samples, int threads,
               const std::string& what, PassTiming& timing);

// The OctoMap of a part's octree_scans from the samples, written to `file`.
OctreeStats build_octree(const AssembleMapConfig& config, const MapPart& part, const OctreeSamples& samples,
                         const io::Trajectory& traj, const std::filesystem::path& file);

}  // namespace gs::assemble_map
