// PCD (Point Cloud Data, v0.7) read and write, and PLY read (for fixtures).
//
// Fields understood by name: x y z; per-point time as "t" or "time" (float
// seconds relative to the scan's stamp; uint32 "t" is taken as nanoseconds,
// the Ouster convention); "intensity" (or "reflectance"); "ring"; any other
// scalar field goes to PointCloud::extra as float.
#pragma once

#include <filesystem>
#include <string>

#include "pipeline/cloud.hpp"

namespace gs::io {

enum class PcdEncoding { ascii, binary, binary_compressed };

struct CloudReadStats {
  size_t points_in_file = 0;     // as the header declares
  size_t nonfinite_dropped = 0;  // points with a NaN or Inf coordinate, dropped
  std::string point_time = "recorded";  // io::read_scan: per-point time recorded | azimuth (io/point_time.hpp) | none
  double azimuth_coverage = 1.0;        // azimuth time: share of 1° azimuth bins holding a point
};

// Reads ascii, binary and binary_compressed PCD. Bad input (truncated data,
// a header that lies about its point count, unknown encoding, missing x y z)
// is an InputError naming the file and the problem. NaN/Inf points are
// dropped and counted, never returned.
PointCloud read_pcd(const std::filesystem::path& path, CloudReadStats* stats = nullptr);

// Writes atomically (temporary name, flush, rename).
void write_pcd(const std::filesystem::path& path, const PointCloud& cloud,
               PcdEncoding encoding = PcdEncoding::binary);

// Reads binary_little_endian or ascii PLY with vertex x y z [intensity].
PointCloud read_ply(const std::filesystem::path& path, CloudReadStats* stats = nullptr);

// Reads a KITTI velodyne .bin: float32 x y z reflectance per point.
PointCloud read_kitti_bin(const std::filesystem::path& path, CloudReadStats* stats = nullptr);

}  // namespace gs::io
