// groundslam-simulate: synthetic sessions with exact ground truth (issue 3).
//
// A site (a multi-level parking garage or a campus) is built from boxes, a
// route is driven through it as a C2 B-spline (motion.hpp), and a spinning
// multi-beam LiDAR, an IMU and wheel odometry are simulated along it, with
// the sensor's systematic errors: incidence-angle range bias and beam
// elevation calibration error (both on by default, at fixed physical
// magnitudes), range noise, dropouts at grazing incidence, motion distortion.
//
// Frames: the site frame has level 0's floor at z = 0, x east, z up. The
// world frame of the session (ground_truth.tum, SessionMeta::levels) is the
// first scan's LiDAR frame levelled: its origin at the LiDAR's position at the
// first stamp, z up, x along the LiDAR's heading. With the LiDAR mounted
// level (the default) the first ground-truth pose is the identity.
#pragma once

#include <Eigen/Geometry>
#include <cstdint>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "io/session.hpp"
#include "pipeline/cloud.hpp"
#include "stages/simulate/motion.hpp"
#include "stages/simulate/scene.hpp"

namespace gs::sim {

struct WorldConfig {
  std::string site = "garage";        // garage | garage-helix | warehouse | campus
  int levels = 3;                     // garage levels, 0 on top, driven downwards
  double level_height_m = 3.0;        // floor-to-floor height [m]
  double slab_thickness_m = 0.3;      // floor / ceiling slab thickness [m]
  double ramp_slope = 0.12;           // rise over run of the ramps between levels
  double size_x_m = 90.0;             // site extent east-west [m] (garage: ramp length + 34.5 m at least)
  double car_probability = 0.75;      // chance that a parking slot holds a car
  double campus_hill_height_m = 3.0;  // campus: height of the road's crest [m]
  double campus_hill_length_m = 80.0; // campus: length of the gradually sloped section [m]
  int campus_buildings = 24;          // campus: number of box buildings
  std::vector<double> level_heights_m;  // garage-helix: floor-to-floor height of each pair of levels, top down; empty: level_height_m
  double warehouse_split_m = 1.2;     // warehouse: height of the upper floor above the lower [m]
  template <class V> void visit(V& v) {
    v.choice("site", site, {"garage", "garage-helix", "warehouse", "campus"},
             "garage | garage-helix | warehouse | campus");
    v("levels", levels, "garage levels, 0 on top, driven downwards");
    v("level_height_m", level_height_m, "floor-to-floor height [m]");
    v("slab_thickness_m", slab_thickness_m, "floor / ceiling slab thickness [m]");
    v("ramp_slope", ramp_slope, "rise over run of the ramps between levels");
    v("size_x_m", size_x_m, "site extent east-west [m] (garage: ramp length + 34.5 m at least)");
    v("car_probability", car_probability, "chance that a parking slot holds a car");
    v("campus_hill_height_m", campus_hill_height_m, "campus: height of the road's crest [m]");
    v("campus_hill_length_m", campus_hill_length_m, "campus: length of the gradually sloped section [m]");
    v("campus_buildings", campus_buildings, "campus: number of box buildings");
    v("level_heights_m", level_heights_m,
      "garage-helix: floor-to-floor height of each pair of levels, top down; empty: level_height_m");
    v("warehouse_split_m", warehouse_split_m, "warehouse: height of the upper floor above the lower [m]");
  }
};

struct SensorConfig {
  int beams = 16;                             // number of beams (rings)
  std::string layout = "uniform";             // uniform over the fov | hdl64: two blocks of 32 (+2..-8.33 deg, -8.83..-24.33 deg)
  std::vector<double> vertical_angles_deg;    // nominal beam elevations; empty: from the layout
  double fov_up_deg = 15.0;                   // elevation of the top beam when uniform [deg]
  double fov_down_deg = -15.0;                // elevation of the bottom beam when uniform [deg]
  int columns = 900;                          // firings per revolution
  double rate_hz = 10.0;                      // revolutions (scans) per second
  double min_range_m = 0.5;                   // returns closer than this are dropped [m]
  double max_range_m = 100.0;                 // returns farther than this are lost [m]
  std::string spin = "ccw";                   // ccw | cw seen from above
  double start_azimuth_deg = 180.0;           // azimuth of a sweep's first firing [deg]
  bool motion_distortion = true;              // each firing from the pose at its own time
  bool point_time = true;                     // write per-point time t (false: raw sweeps without t, like KITTI raw)
  std::vector<double> mount_xyz_m = {1.2, 0.0, 1.8};   // LiDAR origin in the base frame [m]
  std::vector<double> mount_rpy_deg = {0.0, 0.0, 0.0}; // LiDAR roll, pitch, yaw on the base [deg]
  template <class V> void visit(V& v) {
    v("beams", beams, "number of beams (rings)");
    v.choice("layout", layout, {"uniform", "hdl64"},
             "uniform over the fov | hdl64: two blocks of 32 (+2..-8.33 deg, -8.83..-24.33 deg)");
    v("vertical_angles_deg", vertical_angles_deg, "nominal beam elevations; empty: from the layout");
    v("fov_up_deg", fov_up_deg, "elevation of the top beam when uniform [deg]");
    v("fov_down_deg", fov_down_deg, "elevation of the bottom beam when uniform [deg]");
    v("columns", columns, "firings per revolution");
    v("rate_hz", rate_hz, "revolutions (scans) per second");
    v("min_range_m", min_range_m, "returns closer than this are dropped [m]");
    v("max_range_m", max_range_m, "returns farther than this are lost [m]");
    v.choice("spin", spin, {"ccw", "cw"}, "ccw | cw seen from above");
    v("start_azimuth_deg", start_azimuth_deg, "azimuth of a sweep's first firing [deg]");
    v("motion_distortion", motion_distortion, "each firing from the pose at its own time");
    v("point_time", point_time, "write per-point time t (false: raw sweeps without t, like KITTI raw)");
    v("mount_xyz_m", mount_xyz_m, "LiDAR origin in the base frame [m]");
    v("mount_rpy_deg", mount_rpy_deg, "LiDAR roll, pitch, yaw on the base [deg]");
  }
};

// The sensor's errors. The defaults are physical magnitudes fixed once
// (issue 3): never tune them to make a downstream target pass.
struct ErrorsConfig {
  double range_noise_m = 0.02;         // 1σ Gaussian range noise [m]
  double angle_noise_deg = 0.0;        // 1σ jitter of the true beam direction [deg]
  bool range_bias = true;              // incidence-angle range bias (Laconte et al.)
  std::string bias_law = "quadratic";  // bias(α) = sign·max·g(α/90°): linear g=x | quadratic g=x² | cosine g=1−cos α
  double bias_max_m = 0.2;             // bias magnitude at grazing incidence (α = 90°) [m]
  double bias_sign = 1.0;              // +1: ranges measured too long, −1: too short
  bool elevation_error = true;         // beam elevation calibration error
  double elevation_offset_deg = -0.2;  // true − reported elevation, common to all beams [deg]
  double elevation_spread_deg = 0.05;  // 1σ per-beam true − reported elevation [deg]
  double dropout_grazing = 0.5;        // dropout probability at grazing incidence
  double dropout_power = 4.0;          // dropout probability = grazing·(α/90°)^power
  double dropout_random = 0.0;         // extra dropout probability of any return (rain, dark targets)
  double azimuth_spread_deg = 0.0;     // 1σ per-beam true − reported azimuth [deg]
  template <class V> void visit(V& v) {
    v("range_noise_m", range_noise_m, "1 sigma Gaussian range noise [m]");
    v("angle_noise_deg", angle_noise_deg, "1 sigma jitter of the true beam direction [deg]");
    v("range_bias", range_bias, "incidence-angle range bias (Laconte et al.)");
    v.choice("bias_law", bias_law, {"linear", "quadratic", "cosine"},
             "bias(a) = sign*max*g(a/90deg): linear g=x | quadratic g=x^2 | cosine g=1-cos a");
    v("bias_max_m", bias_max_m, "bias magnitude at grazing incidence [m]");
    v("bias_sign", bias_sign, "+1: ranges measured too long, -1: too short");
    v("elevation_error", elevation_error, "beam elevation calibration error");
    v("elevation_offset_deg", elevation_offset_deg, "true - reported elevation, common to all beams [deg]");
    v("elevation_spread_deg", elevation_spread_deg, "1 sigma per-beam true - reported elevation [deg]");
    v("dropout_grazing", dropout_grazing, "dropout probability at grazing incidence");
    v("dropout_power", dropout_power, "dropout probability = grazing*(a/90deg)^power");
    v("dropout_random", dropout_random, "extra dropout probability of any return (rain, dark targets)");
    v("azimuth_spread_deg", azimuth_spread_deg, "1 sigma per-beam true - reported azimuth [deg]");
  }
};

struct TrajectoryConfig {
  double speed_mps = 4.0;         // cruising speed in the aisles [m/s]
  double ramp_speed_mps = 3.0;    // speed on ramps [m/s]
  double knot_s = 1.5;            // B-spline knot interval [s]
  double accel_mps2 = 0.8;        // speed changes at most this fast [m/s²]
  double corner_speed = 0.5;      // speed through a 90° turn, relative to the aisle speed
  double still_s = 2.0;           // standing still at the start and the end [s]
  double start_still_s = -1.0;    // standing still at the start [s]; -1: still_s; 0: the first scan already at cruise speed
  int stops = 0;                  // stops in the middle of the drive (a vehicle waiting at a barrier)
  double stop_s = 6.0;            // length of each stop [s]
  bool loop_each_level = true;    // garage: a loop on every level (false: the shortest route)
  int max_scans = 0;              // simulate only the first N scans (0: the whole route)
  template <class V> void visit(V& v) {
    v("speed_mps", speed_mps, "cruising speed in the aisles [m/s]");
    v("ramp_speed_mps", ramp_speed_mps, "speed on ramps [m/s]");
    v("knot_s", knot_s, "B-spline knot interval [s]");
    v("accel_mps2", accel_mps2, "speed changes at most this fast [m/s^2]");
    v("corner_speed", corner_speed, "speed through a 90 deg turn, relative to the aisle speed");
    v("still_s", still_s, "standing still at the start and the end [s]");
    v("start_still_s", start_still_s,
      "standing still at the start [s]; -1: still_s; 0: the first scan already at cruise speed");
    v("stops", stops, "stops in the middle of the drive (a vehicle waiting at a barrier)");
    v("stop_s", stop_s, "length of each stop [s]");
    v("loop_each_level", loop_each_level, "garage: a loop on every level (false: the shortest route)");
    v("max_scans", max_scans, "simulate only the first N scans (0: the whole route)");
  }
};

// An IMU's error terms. `grade` other than custom replaces every term below
// it with that grade's datasheet values (imu_errors(), README).
struct ImuConfig {
  bool enabled = true;                                   // write imu.csv (the session's imu.present)
  double rate_hz = 100.0;                                // sample rate [Hz]
  std::string grade = "custom";                          // custom: the terms below | ideal | tactical | industrial | consumer
  double gyro_noise = 0.002;                             // 1σ white noise per sample [rad/s]
  double accel_noise = 0.02;                             // 1σ white noise per sample [m/s²]
  double gyro_bias = 0.001;                              // 1σ of the constant per-axis bias [rad/s]
  double accel_bias = 0.02;                              // 1σ of the constant per-axis bias [m/s²]
  double gyro_bias_walk = 0.0;                           // bias random walk [rad/s/√s]
  double accel_bias_walk = 0.0;                          // bias random walk [m/s²/√s]
  double scale_factor_sigma = 0.0;                       // 1σ per-axis scale-factor error (fraction)
  double misalignment_sigma_deg = 0.0;                   // 1σ axis misalignment (non-orthogonality) [deg]
  double g_sensitivity = 0.0;                            // gyro bias per unit of specific force [rad/s per m/s²]
  double time_offset_s = 0.0;                            // IMU clock − LiDAR clock: the truth at t is stamped t + offset [s]
  std::vector<double> mount_xyz_m = {0.4, 0.1, 0.5};     // IMU origin in the base frame [m]
  std::vector<double> mount_rpy_deg = {0.0, 0.0, 90.0};  // IMU roll, pitch, yaw on the base [deg]
  template <class V> void visit(V& v) {
    v("enabled", enabled, "write imu.csv (the session's imu.present)");
    v("rate_hz", rate_hz, "sample rate [Hz]");
    v.choice("grade", grade, {"custom", "ideal", "tactical", "industrial", "consumer"},
             "custom: the terms below | ideal | tactical | industrial | consumer (replaces them)");
    v("gyro_noise", gyro_noise, "1 sigma white noise per sample [rad/s]");
    v("accel_noise", accel_noise, "1 sigma white noise per sample [m/s^2]");
    v("gyro_bias", gyro_bias, "1 sigma of the constant per-axis bias [rad/s]");
    v("accel_bias", accel_bias, "1 sigma of the constant per-axis bias [m/s^2]");
    v("gyro_bias_walk", gyro_bias_walk, "bias random walk [rad/s/sqrt(s)]");
    v("accel_bias_walk", accel_bias_walk, "bias random walk [m/s^2/sqrt(s)]");
    v("scale_factor_sigma", scale_factor_sigma, "1 sigma per-axis scale-factor error (fraction)");
    v("misalignment_sigma_deg", misalignment_sigma_deg, "1 sigma axis misalignment (non-orthogonality) [deg]");
    v("g_sensitivity", g_sensitivity, "gyro bias per unit of specific force [rad/s per m/s^2]");
    v("time_offset_s", time_offset_s, "IMU clock - LiDAR clock: the truth at t is stamped t + offset [s]");
    v("mount_xyz_m", mount_xyz_m, "IMU origin in the base frame [m]");
    v("mount_rpy_deg", mount_rpy_deg, "IMU roll, pitch, yaw on the base [deg]");
  }
};

struct WheelConfig {
  bool enabled = true;        // write wheel.csv
  double rate_hz = 100.0;     // sample rate [Hz]
  double scale_error = 0.01;  // measured = (1 + scale_error)·true + noise
  double noise_mps = 0.02;    // 1σ white noise per sample [m/s]
  int slip_events = 0;        // wheel slip windows: at start-up, then at the foot of each ramp
  double slip_s = 1.5;        // length of a slip window [s]
  double slip_ratio = 0.3;    // reading = (1 + slip_ratio)·reading within a window (spinning wheels)
  double quantum_mps = 0.0;   // readings rounded to multiples of this (encoder resolution) [m/s]; 0: none
  template <class V> void visit(V& v) {
    v("enabled", enabled, "write wheel.csv");
    v("rate_hz", rate_hz, "sample rate [Hz]");
    v("scale_error", scale_error, "measured = (1 + scale_error) * true + noise");
    v("noise_mps", noise_mps, "1 sigma white noise per sample [m/s]");
    v("slip_events", slip_events, "wheel slip windows: at start-up, then at the foot of each ramp");
    v("slip_s", slip_s, "length of a slip window [s]");
    v("slip_ratio", slip_ratio, "reading = (1 + slip_ratio) * reading within a window (spinning wheels)");
    v("quantum_mps", quantum_mps, "readings rounded to multiples of this (encoder resolution) [m/s]; 0: none");
  }
};

// The vehicle body on its suspension: roll and pitch about the base origin
// on top of the path's own attitude (motion.hpp, BodyMotion).
struct VehicleConfig {
  double vibration_deg = 0.0;            // RMS roll and pitch vibration (engine, rough floor) [deg]
  double vibration_hz = 12.0;            // main vibration frequency [Hz]
  double suspension_deg_per_mps2 = 0.0;  // body pitch per m/s² of longitudinal and roll per m/s² of lateral acceleration [deg]
  template <class V> void visit(V& v) {
    v("vibration_deg", vibration_deg, "RMS roll and pitch vibration (engine, rough floor) [deg]");
    v("vibration_hz", vibration_hz, "main vibration frequency [Hz]");
    v("suspension_deg_per_mps2", suspension_deg_per_mps2,
      "body pitch per m/s^2 of longitudinal and roll per m/s^2 of lateral acceleration [deg]");
  }
};

struct SimulateConfig {
  int seed = 1;                 // random seed (cars, beam errors, noise); --seed overrides
  WorldConfig world;            // the site
  SensorConfig sensor;          // the LiDAR
  ErrorsConfig errors;          // the LiDAR's errors
  TrajectoryConfig trajectory;  // the route and its timing
  ImuConfig imu;                // the IMU
  WheelConfig wheel;            // wheel odometry
  VehicleConfig vehicle;        // vibration and suspension
  template <class V> void visit(V& v) {
    v("seed", seed, "random seed (cars, beam errors, noise); --seed overrides");
    v.section("world", world, "the site");
    v.section("sensor", sensor, "the LiDAR");
    v.section("errors", errors, "the LiDAR's errors");
    v.section("trajectory", trajectory, "the route and its timing");
    v.section("imu", imu, "the IMU");
    v.section("wheel", wheel, "wheel odometry");
    v.section("vehicle", vehicle, "vibration and suspension");
  }
};

// garage | garage-demo | garage-small | campus; ConfigError otherwise.
SimulateConfig preset_config(const std::string& preset);
const std::vector<std::string>& preset_names();
// Checks ranges and consistency; ConfigError naming the key.
void validate(const SimulateConfig& config);

// The site and the route through it.
struct Site {
  Scene scene;
  Motion motion;                        // base frame in the site frame
  std::vector<double> level_floor_z_m;  // floor height of each level, site frame
};
Site build_site(const SimulateConfig& config);

// The IMU's error terms in effect: the config's own (custom) or its grade's.
struct ImuErrors {
  double gyro_noise = 0, accel_noise = 0;            // 1σ per sample [rad/s], [m/s²]
  double gyro_bias = 0, accel_bias = 0;              // 1σ turn-on bias per axis
  double gyro_bias_walk = 0, accel_bias_walk = 0;    // random walk per √s
  double scale_factor_sigma = 0, misalignment_sigma_deg = 0, g_sensitivity = 0;
};
ImuErrors imu_errors(const ImuConfig& imu);

// Derived sensor quantities.
Eigen::Isometry3d T_base_lidar(const SimulateConfig& config);
Eigen::Isometry3d T_base_imu(const SimulateConfig& config);
std::vector<double> nominal_elevations_deg(const SensorConfig& sensor);
// True elevations: nominal + offset + per-beam spread (seeded by config.seed).
std::vector<double> true_elevations_deg(const SimulateConfig& config);
// Per-beam true − reported azimuth (errors.azimuth_spread_deg, seeded) [deg].
std::vector<double> azimuth_errors_deg(const SimulateConfig& config);
// Range bias at incidence angle α [rad] (0 when the bias is off) [m].
double range_bias_m(const ErrorsConfig& errors, double incidence_rad);

// Scan stamps (sweep starts) along the route.
std::vector<double> scan_stamps(const SimulateConfig& config, const Motion& motion);
// T_world_site: the world frame is the first scan's LiDAR frame, levelled.
Eigen::Isometry3d T_world_site(const SimulateConfig& config, const Motion& motion, double first_stamp);
// Level of the base at time t (-1 when not within 0.15 m of a level's floor).
int level_at(const Site& site, double t);

// One raw scan: points in the LiDAR frame at each firing's time, `t`
// relative to `stamp`. `rng_seed` makes it reproducible.
PointCloud simulate_scan(const SimulateConfig& config, const Site& site, double stamp, uint64_t rng_seed);
// The per-scan seed from (seed, scan index).
uint64_t scan_seed(int seed, size_t scan_index);

std::vector<io::ImuSample> simulate_imu(const SimulateConfig& config, const Motion& motion);
std::vector<io::WheelSample> simulate_wheel(const SimulateConfig& config, const Motion& motion);
io::SessionMeta session_meta(const SimulateConfig& config, const Site& site, double first_stamp,
                             const std::string& preset);

struct SimulateResult {
  size_t scans = 0;
  size_t points = 0;
  double route_length_m = 0.0;
  double duration_s = 0.0;
};
// Writes the whole session into `out_dir` (session.yaml last: the
// completion marker). Refuses (ConfigError) a folder holding anything but an
// earlier run of simulate. Uses OpenMP over scans.
SimulateResult simulate_session(const SimulateConfig& config, const std::filesystem::path& out_dir,
                                const std::string& preset = "custom");

}  // namespace gs::sim
