// The pre-flight check that `make map` runs before any stage
// (groundslam-info --check): every scan's header against its file's size,
// the stamps, the sensor files and the ground truth, without decoding a
// point, so that a truncated scan deep in a recording stops the run in
// seconds instead of hours into the odometry.
//
// Scans are judged by their header and size only (the full readers in io/
// still check every record when a stage reads them):
//   PCD binary             POINTS × record size fits in what follows DATA
//   PCD binary_compressed  the compressed block fits, and its uncompressed
//                          size is POINTS × record size
//   PCD ascii              something follows DATA
//   PLY binary             the vertex records (after fixed-size elements) fit
//   KITTI .bin             a positive multiple of 16 bytes (x, y, z, intensity)
// Stamps are checked by io::open_session; the IMU, wheel, ground-truth and
// levels files are read whole (they are small).
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>

#include "io/session.hpp"

namespace gs::info {

// InputError naming the file and the problem when a scan's header does not
// fit its size; the scan's declared point count otherwise.
size_t check_scan_header(const std::filesystem::path& scan);

// Every check above; InputError on the first bad file. The counts found.
nlohmann::json preflight(const io::Session& session);

}  // namespace gs::info
