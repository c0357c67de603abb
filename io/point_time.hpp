// Per-point time of raw sweeps that carry none (KITTI raw, PCD exports):
// derived from each point's azimuth, in io, so that every stage that reads a
// scan compensates it the same way (DESIGN.md, "Names the tools and tests
// rely on").
#pragma once

#include <string>
#include <vector>

#include "io/session.hpp"
#include "pipeline/cloud.hpp"

namespace gs::io {

// How a scan's per-point time was obtained.
enum class PointTime { recorded, azimuth, none };
const char* to_string(PointTime t);

// Which time a session's scans get on read: recorded when they carry `t`;
// azimuth for raw sweeps (deskewed: false) of a spinning sensor without it;
// none otherwise (already compensated, or a sensor whose firing order is unknown).
PointTime point_time_of(const LidarModel& lidar);

// Per-point time [s, relative to the stamp] of a spinning sensor's sweep
// from each point's azimuth: the sweep starts at `start_azimuth_deg` and turns
// `spin` ("ccw" seen from above: azimuth atan2(y, x) increasing; "cw":
// decreasing) once in 1 / rate_hz:
//   t = wrap₂π(±(atan2(y, x) − start)) / 2π · (1 / rate_hz).
std::vector<float> azimuth_times(const PointCloud& scan, const LidarModel& lidar);

// Share of 1° azimuth bins that hold a point: a full sweep is near 1; a
// sector LiDAR or a cropped scan is not, and its azimuth times then cover
// only part of the period (they are not stretched over it).
double azimuth_coverage(const PointCloud& scan);

}  // namespace gs::io
