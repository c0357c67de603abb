// Scans as every stage after odometry reads them: from the session, with the
// vertical-angle correction of the sensor applied, compensated to the scan's
// stamp by the motion that deskew (IMU mode) or the odometry (constant
// velocity) recorded. One place, so all stages see the same points; the
// session's scans are never copied.
#pragma once

#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "io/lidar_calibration.hpp"
#include "io/session.hpp"
#include "pipeline/geometry.hpp"
#include "pipeline/motion.hpp"

namespace gs::io {

// Rotates every point about the horizontal axis perpendicular to its azimuth
// by `correction_deg` (positive raises it): the elevation-angle correction a
// spinning sensor such as KITTI's HDL-64E needs (≈ 0.2°).
void correct_vertical_angle(PointCloud& cloud, double correction_deg);

// The constant-velocity motion the odometry used, one body twist [ω, v]
// [rad/s, m/s] a scan: WORK/odometry/scan_motion.csv (`scan,wx,wy,wz,vx,vy,vz`).
void write_scan_twists(const std::filesystem::path& csv, const std::vector<Vector6d>& twists);
std::vector<Vector6d> read_scan_twists(const std::filesystem::path& csv);

// How the scans a stage read were compensated, counted as they were read
// (issue 15: from what happened, not from the session's flags): their
// per-point time (recorded, from the azimuth, none), whether a motion moved
// them to their stamp, and the azimuth-timed ones whose azimuths cover less
// than 90 % of a sweep (a sector LiDAR, a cropped scan).
struct CompensationCounts {
  size_t time_recorded = 0, time_azimuth = 0, time_none = 0;
  size_t compensated = 0, uncompensated = 0, partial_sweep = 0;
  // As qa.json counts: scans_time_recorded, …, scans_partial_sweep.
  std::map<std::string, size_t> qa_counts() const;
};

class ScanReader {
 public:
  // Picks the motion the odometry compensated with: WORK/odometry/scan_motion.csv
  // when present (the odometry writes it exactly when it did not use deskew's
  // motion), else WORK/deskew/motion.tum, else none (scans already
  // compensated, or without per-point time). InputError when a motion file is malformed or
  // does not cover the session. The calibration (groundslam-calibrate's,
  // io::work_calibration) is applied to each raw scan before compensation,
  // after the vertical-angle correction.
  ScanReader(Session session, const std::filesystem::path& work, double vertical_correction_deg = 0.0,
             LidarCalibration calibration = {});

  size_t size() const { return session_.size(); }
  const Session& session() const { return session_; }
  // "deskew/motion.tum", "odometry/scan_motion.csv" or "none".
  const std::string& motion_source() const { return source_; }
  // The motion over scan i's sweep.
  SweepMotion motion(size_t i) const;
  // Scan i in the LiDAR frame at its stamp. Thread-safe.
  PointCloud read(size_t i, CloudReadStats* stats = nullptr) const;
  // Of every read() so far (a scan read twice counts twice).
  CompensationCounts counts() const;

 private:
  Session session_;
  double vertical_correction_deg_ = 0.0;
  LidarCalibration calibration_;
  std::string source_ = "none";
  std::vector<double> motion_times_s_;               // deskew: pose table
  std::vector<Eigen::Isometry3d> motion_poses_;
  std::vector<Vector6d> twists_;                     // odometry: per scan
  struct Tally {
    std::mutex mutex;
    CompensationCounts counts;
  };
  std::shared_ptr<Tally> tally_ = std::make_shared<Tally>();  // shared by copies, locked by read()
};

}  // namespace gs::io
