// Recorded sessions: the native format (what simulate writes and importers
// produce, documented in io/SESSION_FORMAT.md, schema
// output_schema/session.schema.json) and KITTI odometry sequence folders.
//
// A native session folder:
//   session.yaml          what the recording holds (SessionMeta below)
//   lidar/NNNNNN.pcd      raw scans, LiDAR frame, per-point time `t` relative to the stamp
//   lidar/stamps.txt      one stamp [s] a line, line i for scan i
//   imu.csv               t,wx,wy,wz,ax,ay,az   (s, rad/s, m/s², IMU frame, gravity included)
//   wheel.csv             t,v                   (s, forward m/s)
//   ground_truth.tum      LiDAR pose in the world frame at each scan's stamp (optional)
//   truth/levels.csv      scan,level (level -1 on a ramp; optional, simulated sessions)
#pragma once

#include <Eigen/Geometry>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "io/pcd.hpp"
#include "io/trajectory.hpp"

namespace gs::io {

enum class SessionKind { native, kitti };

struct LidarModel {
  std::string type = "spinning";            // "spinning" | "other"
  int beams = 0;                            // 0: unknown
  int columns = 0;                          // firings per revolution (0: unknown)
  double rate_hz = 10.0;                    // scans per second
  std::vector<double> vertical_angles_deg;  // nominal beam elevations (as reported)
  double min_range_m = 0.0;
  double max_range_m = 0.0;                 // 0: unknown
  double range_noise_m = 0.0;               // 1σ range noise
  double angle_noise_deg = 0.0;             // 1σ angular noise
  std::string spin = "ccw";                 // "ccw" | "cw" seen from above
  double start_azimuth_deg = 0.0;           // azimuth of the first firing of a sweep
  bool point_time = false;                  // scans carry per-point time `t`
  bool deskewed = false;                    // scans are already motion-compensated
};

struct LevelTruth {
  int id = 0;              // level index (0 = first level driven)
  double floor_z_m = 0.0;  // floor height in the world frame [m]
};

struct SessionMeta {
  std::string name;                 // free text
  LidarModel lidar;
  // Extrinsics: base is the vehicle frame on the ground under the rear axle,
  // x forward, z up.
  Eigen::Isometry3d T_base_lidar = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d T_base_imu = Eigen::Isometry3d::Identity();
  bool has_imu = false;             // imu.csv present
  double imu_rate_hz = 0.0;
  bool has_wheel = false;           // wheel.csv present
  double wheel_rate_hz = 0.0;
  bool has_ground_truth = false;    // ground_truth.tum present
  std::vector<LevelTruth> levels;   // simulated sessions: each level's floor height
  std::string source;               // what produced it ("simulate garage seed 1", "kitti", "bag ...")
};

struct ImuSample {
  double t = 0.0;              // [s]
  Eigen::Vector3d gyro;        // [rad/s], IMU frame
  Eigen::Vector3d accel;       // [m/s²], IMU frame, gravity included
};

struct WheelSample {
  double t = 0.0;  // [s]
  double v = 0.0;  // forward speed [m/s]
};

struct Session {
  SessionKind kind = SessionKind::native;
  std::filesystem::path dir;
  SessionMeta meta;
  std::vector<double> stamps;                   // one per scan, strictly increasing
  std::vector<std::filesystem::path> scan_files;
  std::filesystem::path imu_csv, wheel_csv;     // empty when absent
  std::filesystem::path ground_truth;           // TUM, or KITTI poses/NN.txt; empty when absent
  Eigen::Isometry3d kitti_Tr = Eigen::Isometry3d::Identity();  // KITTI: LiDAR → camera 0
  size_t size() const { return stamps.size(); }
};

// Opens a native session or a KITTI sequence folder and checks what the
// layout promises: scans present, one stamp per scan, stamps finite and
// strictly increasing, calib.txt with Tr for KITTI. InputError otherwise.
Session open_session(const std::filesystem::path& dir);

// Scan i in the LiDAR frame as recorded (not compensated). NaN/Inf points
// are dropped and counted. An empty scan is an InputError.
PointCloud read_scan(const Session& session, size_t index, CloudReadStats* stats = nullptr);

std::vector<ImuSample> read_imu(const std::filesystem::path& csv);
std::vector<WheelSample> read_wheel(const std::filesystem::path& csv);

// Ground truth as LiDAR poses in the world frame (the first scan's LiDAR
// frame for KITTI: Tr⁻¹ · P · Tr), stamped with the scan stamps. Empty when
// the session has none.
Trajectory read_ground_truth(const Session& session);

// Level of each scan (-1 on a ramp) from truth/levels.csv; empty when absent.
std::vector<int> read_scan_levels(const Session& session);

// session.yaml read and write (write is atomic). Unknown keys are an error.
SessionMeta read_session_meta(const std::filesystem::path& yaml_file);
void write_session_meta(const std::filesystem::path& yaml_file, const SessionMeta& meta);

// Writers used by simulate and the importers (atomic each).
void write_stamps(const std::filesystem::path& file, const std::vector<double>& stamps);
void write_imu(const std::filesystem::path& csv, const std::vector<ImuSample>& samples);
void write_wheel(const std::filesystem::path& csv, const std::vector<WheelSample>& samples);
void write_scan_levels(const std::filesystem::path& csv, const std::vector<int>& levels);

}  // namespace gs::io
