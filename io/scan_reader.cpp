#include "io/scan_reader.hpp"

#include <cmath>
#include <fstream>
#include <sstream>

#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"

namespace gs::io {
namespace fs = std::filesystem;

void correct_vertical_angle(PointCloud& cloud, double correction_deg) {
  if (correction_deg == 0.0) return;
  const double angle = correction_deg * M_PI / 180.0;
  for (Eigen::Vector3f& p : cloud.xyz) {
    const Eigen::Vector3d q = p.cast<double>();
    const Eigen::Vector3d axis = Eigen::Vector3d::UnitZ().cross(q);
    if (axis.norm() < 1e-9) continue;
    // Rotating about z × p by +angle lifts p towards z.
    p = (Eigen::AngleAxisd(-angle, axis.normalized()) * q).cast<float>();
  }
}

void write_scan_twists(const fs::path& csv, const std::vector<Vector6d>& twists) {
  std::ostringstream out;
  out << "scan,wx,wy,wz,vx,vy,vz\n";
  char buf[256];
  for (size_t i = 0; i < twists.size(); ++i) {
    const Vector6d& x = twists[i];
    std::snprintf(buf, sizeof buf, "%zu,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", i, x[0], x[1], x[2], x[3], x[4], x[5]);
    out << buf;
  }
  write_file_atomic(csv, out.str());
}

std::vector<Vector6d> read_scan_twists(const fs::path& csv) {
  std::istringstream in(read_file(csv));
  std::string line;
  if (!std::getline(in, line) || line.rfind("scan,wx,wy,wz,vx,vy,vz", 0) != 0)
    throw InputError(csv, "line 1: expected the header scan,wx,wy,wz,vx,vy,vz");
  std::vector<Vector6d> twists;
  for (size_t n = 2; std::getline(in, line); ++n) {
    if (line.empty()) continue;
    for (char& c : line)
      if (c == ',') c = ' ';
    std::istringstream fields(line);
    size_t scan;
    Vector6d x;
    if (!(fields >> scan >> x[0] >> x[1] >> x[2] >> x[3] >> x[4] >> x[5]) || !x.allFinite())
      throw InputError(csv, "line " + std::to_string(n) + ": expected a scan index and 6 finite numbers");
    if (scan != twists.size())
      throw InputError(csv, "line " + std::to_string(n) + ": scan " + std::to_string(scan) + " out of order");
    twists.push_back(x);
  }
  return twists;
}

ScanReader::ScanReader(Session session, const fs::path& work, double vertical_correction_deg,
                       LidarCalibration calibration)
    : session_(std::move(session)), vertical_correction_deg_(vertical_correction_deg),
      calibration_(std::move(calibration)) {
  const fs::path deskew = work / "deskew" / "motion.tum", odometry = work / "odometry" / "scan_motion.csv";
  // The odometry writes scan_motion.csv exactly when it did not compensate
  // with deskew's motion (no deskew motion, or deskew's prediction rejected).
  if (fs::exists(odometry)) {
    twists_ = read_scan_twists(odometry);
    if (twists_.size() != session_.size())
      throw InputError(odometry, std::to_string(twists_.size()) + " twists for " +
                                     std::to_string(session_.size()) + " scans");
    source_ = "odometry/scan_motion.csv";
  } else if (fs::exists(deskew)) {
    for (const StampedPose& p : read_tum(deskew)) {
      motion_times_s_.push_back(p.stamp);
      motion_poses_.push_back(p.T);
    }
    if (motion_times_s_.empty() || motion_times_s_.front() > session_.stamps.front() ||
        motion_times_s_.back() < session_.stamps.back())
      throw InputError(deskew, "does not cover the session's scan stamps");
    source_ = "deskew/motion.tum";
  }
}

SweepMotion ScanReader::motion(size_t i) const {
  if (!motion_poses_.empty()) return SweepMotion::from_poses(motion_times_s_, motion_poses_, session_.stamps[i]);
  if (!twists_.empty()) return SweepMotion::constant_velocity(twists_[i]);
  return SweepMotion();
}

PointCloud ScanReader::read(size_t i, CloudReadStats* stats) const {
  CloudReadStats own;
  CloudReadStats& st = stats ? *stats : own;
  PointCloud raw = read_scan(session_, i, &st);
  correct_vertical_angle(raw, vertical_correction_deg_);
  apply_lidar_calibration(raw, calibration_);
  const SweepMotion m = motion(i);
  const bool moved = raw.has_time() && !m.is_identity();
  {
    const std::lock_guard<std::mutex> lock(tally_->mutex);
    CompensationCounts& c = tally_->counts;
    ++(st.point_time == "azimuth" ? c.time_azimuth : st.point_time == "none" ? c.time_none : c.time_recorded);
    ++(moved ? c.compensated : c.uncompensated);
    if (st.point_time == "azimuth" && st.azimuth_coverage < 0.9) ++c.partial_sweep;
  }
  return compensate(raw, m);
}

CompensationCounts ScanReader::counts() const {
  const std::lock_guard<std::mutex> lock(tally_->mutex);
  return tally_->counts;
}

std::map<std::string, size_t> CompensationCounts::qa_counts() const {
  return {{"scans_time_recorded", time_recorded}, {"scans_time_azimuth", time_azimuth},
          {"scans_time_none", time_none},         {"scans_compensated", compensated},
          {"scans_uncompensated", uncompensated}, {"scans_partial_sweep", partial_sweep}};
}

}  // namespace gs::io
