#include "stages/simulate/simulate.hpp"

#include <omp.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <fstream>
#include <mutex>

#include "io/pcd.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"

namespace gs::sim {
namespace fs = std::filesystem;

constexpr double kDeg = M_PI / 180.0;

const std::vector<std::string>& preset_names() {
  static const std::vector<std::string> names = {"garage", "garage-demo", "garage-small", "campus"};
  return names;
}

SimulateConfig preset_config(const std::string& preset) {
  SimulateConfig c;
  if (preset == "garage") {
    // 3 levels, 64 beams like the HDL-64E (+2° .. −24.8°), 1,800 columns.
    c.world.levels = 3;
    c.world.size_x_m = 80.0;
    c.sensor.beams = 64;
    c.sensor.fov_up_deg = 2.0;
    c.sensor.fov_down_deg = -24.8;
    c.sensor.columns = 1800;
    c.sensor.max_range_m = 120.0;
  } else if (preset == "garage-demo") {
    // 32 beams like the HDL-32E (+10.67° .. −30.67°).
    c.world.levels = 3;
    c.world.size_x_m = 60.0;
    c.trajectory.loop_each_level = false;  // a loop on the middle level only
    c.trajectory.speed_mps = 4.5;
    c.trajectory.accel_mps2 = 1.0;
    c.trajectory.corner_speed = 0.6;
    c.sensor.beams = 32;
    c.sensor.fov_up_deg = 10.67;
    c.sensor.fov_down_deg = -30.67;
    c.sensor.columns = 1024;
  } else if (preset == "garage-small") {
    // 2 levels, the shortest route, 16 beams like the VLP-16 (±15°).
    c.world.levels = 2;
    c.world.size_x_m = 60.0;
    c.trajectory.loop_each_level = false;
    c.trajectory.speed_mps = 5.0;
    c.trajectory.ramp_speed_mps = 5.0;
    c.trajectory.accel_mps2 = 1.5;
    c.trajectory.corner_speed = 0.6;
    c.trajectory.still_s = 0.0;  // at rest only at the first instant
    c.sensor.beams = 16;
    c.sensor.fov_up_deg = 15.0;
    c.sensor.fov_down_deg = -15.0;
    c.sensor.columns = 900;
  } else if (preset == "campus") {
    // 40 beams (+15° .. −25°), like the paper's sensor.
    c.world.site = "campus";
    c.world.levels = 1;
    c.world.size_x_m = 240.0;
    c.trajectory.speed_mps = 5.0;
    c.sensor.beams = 40;
    c.sensor.fov_up_deg = 15.0;
    c.sensor.fov_down_deg = -25.0;
    c.sensor.columns = 1200;
    c.sensor.max_range_m = 120.0;
  } else {
    std::string list;
    for (const auto& n : preset_names()) list += (list.empty() ? "" : ", ") + n;
    throw ConfigError("--preset '" + preset + "': unknown preset (one of " + list + ")");
  }
  return c;
}

void validate(const SimulateConfig& c) {
  auto need = [](bool ok, const std::string& what) {
    if (!ok) throw ConfigError("simulate." + what);
  };
  need(c.world.levels >= 1 && c.world.levels <= 20, "world.levels must be in [1, 20]");
  need(c.world.level_height_m > 2.5, "world.level_height_m must exceed 2.5 m");
  need(c.world.slab_thickness_m > 0 && c.world.slab_thickness_m < 1, "world.slab_thickness_m must be in (0, 1) m");
  need(c.world.ramp_slope > 0.02 && c.world.ramp_slope < 0.3, "world.ramp_slope must be in (0.02, 0.3)");
  need(c.world.car_probability >= 0 && c.world.car_probability <= 1, "world.car_probability must be in [0, 1]");
  need(c.sensor.beams >= 1 && c.sensor.beams <= 256, "sensor.beams must be in [1, 256]");
  need(c.sensor.vertical_angles_deg.empty() ||
           static_cast<int>(c.sensor.vertical_angles_deg.size()) == c.sensor.beams,
       "sensor.vertical_angles_deg must be empty or hold sensor.beams angles");
  need(c.sensor.columns >= 8, "sensor.columns must be at least 8");
  need(c.sensor.rate_hz > 0, "sensor.rate_hz must be positive");
  need(c.sensor.min_range_m >= 0 && c.sensor.max_range_m > c.sensor.min_range_m,
       "sensor.max_range_m must exceed sensor.min_range_m >= 0");
  need(c.sensor.mount_xyz_m.size() == 3 && c.sensor.mount_rpy_deg.size() == 3,
       "sensor.mount_xyz_m and mount_rpy_deg must hold 3 numbers");
  need(c.imu.mount_xyz_m.size() == 3 && c.imu.mount_rpy_deg.size() == 3,
       "imu.mount_xyz_m and mount_rpy_deg must hold 3 numbers");
  need(c.errors.range_noise_m >= 0 && c.errors.angle_noise_deg >= 0, "errors: noise must be >= 0");
  need(c.errors.bias_sign == 1.0 || c.errors.bias_sign == -1.0, "errors.bias_sign must be +1 or -1");
  need(c.errors.dropout_grazing >= 0 && c.errors.dropout_grazing <= 1, "errors.dropout_grazing must be in [0, 1]");
  need(c.trajectory.speed_mps > 0.5 && c.trajectory.ramp_speed_mps > 0.5, "trajectory: speeds must exceed 0.5 m/s");
  need(c.trajectory.knot_s > 0.1, "trajectory.knot_s must exceed 0.1 s");
  need(c.trajectory.max_scans >= 0, "trajectory.max_scans must be >= 0");
  need(c.imu.rate_hz > 0 && c.wheel.rate_hz > 0, "imu/wheel rate_hz must be positive");
  need(c.sensor.layout == "uniform" || (c.sensor.beams == 64 && c.sensor.vertical_angles_deg.empty()),
       "sensor.layout hdl64 needs sensor.beams: 64 and no vertical_angles_deg");
  for (double h : c.world.level_heights_m) need(h > 2.5, "world.level_heights_m: every height must exceed 2.5 m");
  need(c.world.level_heights_m.empty() ||
           static_cast<int>(c.world.level_heights_m.size()) == c.world.levels - 1,
       "world.level_heights_m must be empty or hold world.levels - 1 heights");
  need(c.world.level_heights_m.empty() || c.world.site == "garage-helix",
       "world.level_heights_m is only for site garage-helix (the straight ramps share one lane)");
  need(c.world.warehouse_split_m > 0.3 && c.world.warehouse_split_m < 3.0,
       "world.warehouse_split_m must be in (0.3, 3) m");
  need(c.trajectory.start_still_s == -1.0 || c.trajectory.start_still_s >= 0,
       "trajectory.start_still_s must be -1 (still_s) or >= 0");
  need(c.trajectory.stops >= 0 && c.trajectory.stop_s > 0, "trajectory: stops must be >= 0 and stop_s > 0");
  need(c.errors.dropout_random >= 0 && c.errors.dropout_random < 1, "errors.dropout_random must be in [0, 1)");
  need(c.errors.azimuth_spread_deg >= 0, "errors.azimuth_spread_deg must be >= 0");
  need(c.imu.gyro_bias_walk >= 0 && c.imu.accel_bias_walk >= 0 && c.imu.scale_factor_sigma >= 0 &&
           c.imu.misalignment_sigma_deg >= 0 && c.imu.g_sensitivity >= 0,
       "imu: error terms must be >= 0");
  need(std::abs(c.imu.time_offset_s) < 1.0, "imu.time_offset_s must be within (-1, 1) s");
  need(c.wheel.slip_events >= 0 && c.wheel.slip_s > 0 && c.wheel.slip_ratio > -1 && c.wheel.quantum_mps >= 0,
       "wheel: slip_events >= 0, slip_s > 0, slip_ratio > -1, quantum_mps >= 0");
  need(c.vehicle.vibration_deg >= 0 && c.vehicle.vibration_deg < 5 && c.vehicle.vibration_hz > 0 &&
           c.vehicle.suspension_deg_per_mps2 >= 0 && c.vehicle.suspension_deg_per_mps2 < 5,
       "vehicle: vibration_deg in [0, 5), vibration_hz > 0, suspension_deg_per_mps2 in [0, 5)");
}

// Datasheet-class values per grade (README: which sensors each stands for).
// Noise densities become per-sample σ at the configured rate: σ = density·√rate.
ImuErrors imu_errors(const ImuConfig& imu) {
  ImuErrors e;
  if (imu.grade == "custom") {
    e.gyro_noise = imu.gyro_noise, e.accel_noise = imu.accel_noise;
    e.gyro_bias = imu.gyro_bias, e.accel_bias = imu.accel_bias;
    e.gyro_bias_walk = imu.gyro_bias_walk, e.accel_bias_walk = imu.accel_bias_walk;
    e.scale_factor_sigma = imu.scale_factor_sigma, e.misalignment_sigma_deg = imu.misalignment_sigma_deg;
    e.g_sensitivity = imu.g_sensitivity;
    return e;
  }
  if (imu.grade == "ideal") return e;
  struct Grade {
    double gyro_density, accel_density, gyro_bias, accel_bias, gyro_walk, accel_walk, scale, misalign_deg, g_sens;
  };
  // gyro [rad/s/√Hz], accel [m/s²/√Hz], turn-on biases [rad/s], [m/s²], walks per √s, scale, [deg], [rad/s per m/s²]
  static const Grade tactical{3.6e-5, 1.1e-4, 5e-6, 0.01, 1e-6, 1e-5, 1.5e-4, 0.01, 0.0};
  static const Grade industrial{1.2e-4, 6e-4, 1e-3, 0.02, 2e-5, 2e-4, 5e-4, 0.05, 1e-4};
  static const Grade consumer{5e-4, 2.5e-3, 0.01, 0.1, 1e-4, 1e-3, 0.01, 0.5, 1e-3};
  const Grade& g = imu.grade == "tactical" ? tactical : imu.grade == "industrial" ? industrial : consumer;
  const double sqrt_rate = std::sqrt(imu.rate_hz);
  e.gyro_noise = g.gyro_density * sqrt_rate, e.accel_noise = g.accel_density * sqrt_rate;
  e.gyro_bias = g.gyro_bias, e.accel_bias = g.accel_bias;
  e.gyro_bias_walk = g.gyro_walk, e.accel_bias_walk = g.accel_walk;
  e.scale_factor_sigma = g.scale, e.misalignment_sigma_deg = g.misalign_deg, e.g_sensitivity = g.g_sens;
  return e;
}

static Eigen::Isometry3d mount(const std::vector<double>& xyz, const std::vector<double>& rpy_deg) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = Eigen::Vector3d(xyz[0], xyz[1], xyz[2]);
  T.linear() = (Eigen::AngleAxisd(rpy_deg[2] * kDeg, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(rpy_deg[1] * kDeg, Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(rpy_deg[0] * kDeg, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  return T;
}
Eigen::Isometry3d T_base_lidar(const SimulateConfig& c) { return mount(c.sensor.mount_xyz_m, c.sensor.mount_rpy_deg); }
Eigen::Isometry3d T_base_imu(const SimulateConfig& c) { return mount(c.imu.mount_xyz_m, c.imu.mount_rpy_deg); }

std::vector<double> nominal_elevations_deg(const SensorConfig& s) {
  if (!s.vertical_angles_deg.empty()) return s.vertical_angles_deg;
  std::vector<double> a(s.beams);
  if (s.layout == "hdl64") {
    // Two blocks of 32 as the HDL-64E: lower −24.33° .. −8.83° (0.5° apart), upper −8.33° .. +2° (1/3° apart).
    for (int b = 0; b < 32; ++b) a[b] = -24.33 + 0.5 * b, a[32 + b] = -8.33 + (10.33 / 31.0) * b;
    return a;
  }
  // Ring 0 is the lowest beam.
  for (int b = 0; b < s.beams; ++b)
    a[b] = s.beams == 1 ? s.fov_down_deg : s.fov_down_deg + (s.fov_up_deg - s.fov_down_deg) * b / (s.beams - 1);
  return a;
}

std::vector<double> true_elevations_deg(const SimulateConfig& c) {
  std::vector<double> a = nominal_elevations_deg(c.sensor);
  if (!c.errors.elevation_error) return a;
  std::mt19937_64 rng(scan_seed(c.seed, 0xBEA3u));
  std::normal_distribution<double> n(0.0, 1.0);
  for (double& e : a) e += c.errors.elevation_offset_deg + c.errors.elevation_spread_deg * n(rng);
  return a;
}

double range_bias_m(const ErrorsConfig& e, double incidence_rad) {
  if (!e.range_bias) return 0.0;
  const double x = std::clamp(incidence_rad / (M_PI / 2), 0.0, 1.0);
  double g = x * x;  // quadratic
  if (e.bias_law == "linear") g = x;
  if (e.bias_law == "cosine") g = 1.0 - std::cos(incidence_rad);
  return e.bias_sign * e.bias_max_m * g;
}

uint64_t scan_seed(int seed, size_t index) {
  // splitmix64 of both, so neighbouring scans get unrelated streams.
  auto mix = [](uint64_t z) {
    z += 0x9E3779B97F4A7C15ull;
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  };
  return mix(mix(static_cast<uint64_t>(seed)) ^ static_cast<uint64_t>(index));
}

std::vector<double> scan_stamps(const SimulateConfig& c, const Motion& motion) {
  std::vector<double> stamps;
  const double period = 1.0 / c.sensor.rate_hz;
  for (size_t i = 0;; ++i) {
    const double t = motion.t_begin() + static_cast<double>(i) * period;
    if (t + period > motion.t_end() + 1e-9) break;
    if (c.trajectory.max_scans > 0 && static_cast<int>(i) >= c.trajectory.max_scans) break;
    stamps.push_back(t);
  }
  return stamps;
}

Eigen::Isometry3d T_world_site(const SimulateConfig& c, const Motion& motion, double first_stamp) {
  const Eigen::Isometry3d T_site_lidar0 = motion.T_site_base(first_stamp) * T_base_lidar(c);
  const Eigen::Matrix3d R = T_site_lidar0.linear();
  const double yaw = std::atan2(R(1, 0), R(0, 0));
  Eigen::Isometry3d T_site_world = Eigen::Isometry3d::Identity();
  T_site_world.linear() = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T_site_world.translation() = T_site_lidar0.translation();
  return T_site_world.inverse();
}

int level_at(const Site& site, double t) {
  const double z = site.motion.derivative(t, 0).z();
  for (size_t k = 0; k < site.level_floor_z_m.size(); ++k)
    if (std::abs(z - site.level_floor_z_m[k]) < 0.15) return static_cast<int>(k);
  return -1;
}

static Eigen::Vector3d beam_dir(double elevation_rad, double azimuth_rad) {
  const double ce = std::cos(elevation_rad);
  return {ce * std::cos(azimuth_rad), ce * std::sin(azimuth_rad), std::sin(elevation_rad)};
}

std::vector<double> azimuth_errors_deg(const SimulateConfig& c) {
  std::vector<double> a(c.sensor.beams, 0.0);
  if (c.errors.azimuth_spread_deg <= 0) return a;
  std::mt19937_64 rng(scan_seed(c.seed, 0xA213u));
  std::normal_distribution<double> n(0.0, 1.0);
  for (double& e : a) e = c.errors.azimuth_spread_deg * n(rng);
  return a;
}

PointCloud simulate_scan(const SimulateConfig& c, const Site& site, double stamp, uint64_t rng_seed) {
  const SensorConfig& s = c.sensor;
  const ErrorsConfig& e = c.errors;
  const std::vector<double> nominal = nominal_elevations_deg(s), truth = true_elevations_deg(c);
  const std::vector<double> azimuth_error = azimuth_errors_deg(c);
  // Extra draws of the new error terms come from a stream of their own, so
  // that with them off every scan is the same bytes as before they existed.
  std::mt19937_64 extra_rng(rng_seed ^ 0x5EEDE77A5ull);
  const Eigen::Isometry3d T_bl = T_base_lidar(c);
  std::mt19937_64 rng(rng_seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  const double spin = s.spin == "ccw" ? 1.0 : -1.0;
  const double sweep_s = 1.0 / s.rate_hz;

  PointCloud cloud;
  const size_t capacity = static_cast<size_t>(s.columns) * s.beams;
  cloud.xyz.reserve(capacity);
  cloud.time_s.reserve(capacity);
  cloud.intensity.reserve(capacity);
  cloud.ring.reserve(capacity);
  // Beam elevations as (cos, sin), true and nominal: no trigonometry per ray.
  std::vector<Eigen::Vector2d> cs_true(s.beams), cs_nominal(s.beams);
  for (int b = 0; b < s.beams; ++b) {
    cs_true[b] = {std::cos(truth[b] * kDeg), std::sin(truth[b] * kDeg)};
    cs_nominal[b] = {std::cos(nominal[b] * kDeg), std::sin(nominal[b] * kDeg)};
  }
  Eigen::Isometry3d T_site_lidar = site.motion.T_site_base(stamp) * T_bl;
  for (int col = 0; col < s.columns; ++col) {
    // All beams of a column fire together at t_rel after the sweep start.
    const double t_rel = sweep_s * col / s.columns;
    if (s.motion_distortion) T_site_lidar = site.motion.T_site_base(stamp + t_rel) * T_bl;
    const Eigen::Matrix3d R = T_site_lidar.linear();
    const Eigen::Vector3d origin = T_site_lidar.translation();
    const double azimuth = s.start_azimuth_deg * kDeg + spin * 2.0 * M_PI * col / s.columns;
    const double ca = std::cos(azimuth), sa = std::sin(azimuth);
    for (int b = 0; b < s.beams; ++b) {
      // The ray leaves along the TRUE elevation; the point is reported along
      // the NOMINAL one at the measured range: a calibration error bends the far ground.
      Eigen::Vector3d dir_lidar(cs_true[b].x() * ca, cs_true[b].x() * sa, cs_true[b].y());
      if (azimuth_error[b] != 0.0) dir_lidar = beam_dir(truth[b] * kDeg, azimuth + azimuth_error[b] * kDeg);
      if (e.angle_noise_deg > 0)
        dir_lidar = beam_dir(truth[b] * kDeg + e.angle_noise_deg * kDeg * normal(rng),
                             azimuth + azimuth_error[b] * kDeg + e.angle_noise_deg * kDeg * normal(rng));
      const Eigen::Vector3d dir_site = R * dir_lidar;
      Hit hit;
      if (!site.scene.cast(origin, dir_site, s.max_range_m, &hit)) continue;
      const double cos_incidence = std::min(1.0, std::abs(dir_site.dot(hit.normal_site)));
      const double incidence = std::acos(cos_incidence);
      if (e.dropout_grazing > 0) {
        const double p_drop = e.dropout_grazing * std::pow(incidence / (M_PI / 2), e.dropout_power);
        if (uniform(rng) < p_drop) continue;
      }
      if (e.dropout_random > 0 && uniform(extra_rng) < e.dropout_random) continue;
      double range = hit.range_m + range_bias_m(e, incidence);
      if (e.range_noise_m > 0) range += e.range_noise_m * normal(rng);
      if (range < s.min_range_m || range > s.max_range_m) continue;
      const Eigen::Vector3d dir_reported(cs_nominal[b].x() * ca, cs_nominal[b].x() * sa, cs_nominal[b].y());
      cloud.xyz.push_back((range * dir_reported).cast<float>());
      if (s.point_time) cloud.time_s.push_back(static_cast<float>(t_rel));
      // Intensity: reflectivity, Lambertian falloff with incidence, weaker with range.
      const double intensity = 255.0 * hit.reflectivity * (0.2 + 0.8 * cos_incidence) /
                                   (1.0 + (range / 60.0) * (range / 60.0)) + 2.0 * normal(rng);
      cloud.intensity.push_back(static_cast<float>(std::clamp(intensity, 0.0, 255.0)));
      cloud.ring.push_back(static_cast<uint16_t>(b));
    }
  }
  return cloud;
}

std::vector<io::ImuSample> simulate_imu(const SimulateConfig& c, const Motion& motion) {
  std::vector<io::ImuSample> out;
  const ImuErrors err = imu_errors(c.imu);
  std::mt19937_64 rng(scan_seed(c.seed, 0x1A10u));
  std::normal_distribution<double> n(0.0, 1.0);
  auto noise3 = [&](std::mt19937_64& r) { return Eigen::Vector3d(n(r), n(r), n(r)); };
  Eigen::Vector3d gyro_bias = err.gyro_bias * noise3(rng);
  Eigen::Vector3d accel_bias = err.accel_bias * noise3(rng);
  // Scale factor and misalignment: measured = (I + S + M)·true, S diagonal,
  // M off-diagonal (small-angle axis tilts); from their own stream.
  std::mt19937_64 sensor_rng(scan_seed(c.seed, 0x1A11u));
  auto axes_error = [&] {
    Eigen::Matrix3d A = Eigen::Matrix3d::Identity();
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j)
        A(i, j) += i == j ? err.scale_factor_sigma * n(sensor_rng) : err.misalignment_sigma_deg * kDeg * n(sensor_rng);
    return A;
  };
  const Eigen::Matrix3d gyro_axes = axes_error(), accel_axes = axes_error();
  std::mt19937_64 walk_rng(scan_seed(c.seed, 0x1A12u));
  const double dt = 1.0 / c.imu.rate_hz;
  const bool model_axes = err.scale_factor_sigma > 0 || err.misalignment_sigma_deg > 0;
  const Eigen::Isometry3d T_bi = T_base_imu(c);
  for (size_t k = 0;; ++k) {
    const double t = motion.t_begin() + static_cast<double>(k) / c.imu.rate_hz;
    if (t > motion.t_end() + 1e-9) break;
    const ImuTruth truth = imu_truth(motion, t, T_bi);
    io::ImuSample s;
    s.t = t + c.imu.time_offset_s;
    const Eigen::Vector3d gyro_true = model_axes ? Eigen::Vector3d(gyro_axes * truth.gyro_imu) : truth.gyro_imu;
    const Eigen::Vector3d accel_true = model_axes ? Eigen::Vector3d(accel_axes * truth.accel_imu) : truth.accel_imu;
    s.gyro = gyro_true + gyro_bias + err.gyro_noise * noise3(rng);
    s.accel = accel_true + accel_bias + err.accel_noise * noise3(rng);
    if (err.g_sensitivity > 0) s.gyro += err.g_sensitivity * truth.accel_imu;
    if (err.gyro_bias_walk > 0) gyro_bias += err.gyro_bias_walk * std::sqrt(dt) * noise3(walk_rng);
    if (err.accel_bias_walk > 0) accel_bias += err.accel_bias_walk * std::sqrt(dt) * noise3(walk_rng);
    out.push_back(s);
  }
  return out;
}

// Wheel slip windows: from the first moment of motion, then from the foot of
// each ramp (the first sample climbing or descending faster than 0.1 m/s
// after a level stretch), `slip_events` in all.
static std::vector<double> slip_starts(const SimulateConfig& c, const Motion& motion) {
  std::vector<double> starts;
  bool moving = false, on_ramp = true;
  for (double t = motion.t_begin(); t <= motion.t_end() && static_cast<int>(starts.size()) < c.wheel.slip_events;
       t += 0.05) {
    const Eigen::Vector3d v = motion.derivative(t, 1);
    if (!moving && v.norm() > 0.1) moving = true, starts.push_back(t);
    const bool ramp = std::abs(v.z()) > 0.1;
    if (moving && ramp && !on_ramp && (starts.empty() || t > starts.back() + c.wheel.slip_s)) starts.push_back(t);
    on_ramp = ramp;
  }
  return starts;
}

std::vector<io::WheelSample> simulate_wheel(const SimulateConfig& c, const Motion& motion) {
  std::vector<io::WheelSample> out;
  std::mt19937_64 rng(scan_seed(c.seed, 0x3EE1u));
  std::normal_distribution<double> n(0.0, 1.0);
  const std::vector<double> slips = slip_starts(c, motion);
  for (size_t k = 0;; ++k) {
    const double t = motion.t_begin() + static_cast<double>(k) / c.wheel.rate_hz;
    if (t > motion.t_end() + 1e-9) break;
    // The base's x axis is along its velocity: forward speed = |v|. A wheel at rest reads 0.
    const double v = motion.derivative(t, 1).norm();
    const double noise = c.wheel.noise_mps * n(rng);
    double reading = v < 1e-3 ? 0.0 : (1.0 + c.wheel.scale_error) * v + noise;
    for (double t0 : slips)
      if (t >= t0 && t < t0 + c.wheel.slip_s) reading *= 1.0 + c.wheel.slip_ratio;
    if (c.wheel.quantum_mps > 0) reading = c.wheel.quantum_mps * std::round(reading / c.wheel.quantum_mps);
    out.push_back({t, reading});
  }
  return out;
}

io::SessionMeta session_meta(const SimulateConfig& c, const Site& site, double first_stamp,
                             const std::string& preset) {
  io::SessionMeta m;
  m.name = "simulated " + c.world.site + " (" + preset + ")";
  m.lidar.type = "spinning";
  m.lidar.beams = c.sensor.beams;
  m.lidar.columns = c.sensor.columns;
  m.lidar.rate_hz = c.sensor.rate_hz;
  m.lidar.vertical_angles_deg = nominal_elevations_deg(c.sensor);
  m.lidar.min_range_m = c.sensor.min_range_m;
  m.lidar.max_range_m = c.sensor.max_range_m;
  m.lidar.range_noise_m = c.errors.range_noise_m;
  m.lidar.angle_noise_deg = c.errors.angle_noise_deg;
  m.lidar.spin = c.sensor.spin;
  m.lidar.start_azimuth_deg = c.sensor.start_azimuth_deg;
  m.lidar.point_time = c.sensor.point_time;
  m.lidar.deskewed = false;
  m.T_base_lidar = T_base_lidar(c);
  m.T_base_imu = T_base_imu(c);
  m.has_imu = c.imu.enabled;
  m.imu_rate_hz = c.imu.enabled ? c.imu.rate_hz : 0.0;
  m.has_wheel = c.wheel.enabled;
  m.wheel_rate_hz = c.wheel.enabled ? c.wheel.rate_hz : 0.0;
  m.has_ground_truth = true;
  // T_world_site only rotates about z: a level's floor height shifts by its z translation.
  const double dz = T_world_site(c, site.motion, first_stamp).translation().z();
  for (size_t k = 0; k < site.level_floor_z_m.size(); ++k)
    m.levels.push_back({static_cast<int>(k), site.level_floor_z_m[k] + dz});
  m.source = "groundslam-simulate --preset " + preset + " --seed " + std::to_string(c.seed);
  return m;
}

// The files simulate writes; only these are removed when rerunning over an
// earlier run's folder.
static const char* kMarker = ".groundslam-simulate";

static void prepare_out_dir(const fs::path& dir, const std::string& preset, int seed) {
  if (fs::exists(dir)) {
    if (!fs::is_directory(dir)) throw ConfigError("--out " + dir.string() + ": exists and is not a folder");
    const bool empty = fs::is_empty(dir);
    if (!empty && !fs::exists(dir / kMarker))
      throw ConfigError("--out " + dir.string() +
                        ": folder is not empty and was not written by groundslam-simulate; refusing to "
                        "overwrite it (choose an empty or new folder)");
    // Our own earlier run (complete or killed): un-mark it complete first.
    fs::remove(dir / "session.yaml");
    for (const char* f : {"imu.csv", "wheel.csv", "ground_truth.tum"}) fs::remove(dir / f);
    fs::remove_all(dir / "lidar");
    fs::remove_all(dir / "truth");
  }
  fs::create_directories(dir / "lidar");
  fs::create_directories(dir / "truth");
  write_file_atomic(dir / kMarker, "groundslam-simulate --preset " + preset + " --seed " + std::to_string(seed) +
                                       "\nsession.yaml is written last: without it the run did not finish.\n");
}

SimulateResult simulate_session(const SimulateConfig& c, const fs::path& out_dir, const std::string& preset) {
  validate(c);
  const Site site = build_site(c);
  const std::vector<double> stamps = scan_stamps(c, site.motion);
  if (stamps.size() < 2) throw ConfigError("simulate: the route yields fewer than 2 scans");
  prepare_out_dir(out_dir, preset, c.seed);
  log::info(strf("%s: %zu boxes, %zu scans of %d x %d rays, %.1f s", c.world.site.c_str(),
                 site.scene.boxes().size(), stamps.size(), c.sensor.beams, c.sensor.columns,
                 site.motion.t_end() - site.motion.t_begin()));

  // Scans in parallel, each from its own seed: the bytes do not depend on the thread count.
  std::atomic<size_t> points{0};
  std::string error;
  std::mutex error_mutex;
  Progress progress("simulate", stamps.size());
#pragma omp parallel for schedule(dynamic, 1)
  for (long i = 0; i < static_cast<long>(stamps.size()); ++i) {
    try {
      const PointCloud scan = simulate_scan(c, site, stamps[i], scan_seed(c.seed, static_cast<size_t>(i)));
      if (scan.empty()) throw InputError("scan " + std::to_string(i) + " has no returns");
      io::write_pcd(out_dir / "lidar" / strf("%06ld.pcd", i), scan, io::PcdEncoding::binary);
      points += scan.size();
    } catch (const std::exception& ex) {
      std::lock_guard<std::mutex> lock(error_mutex);
      if (error.empty()) error = ex.what();
    }
    progress.tick();
  }
  progress.done();
  if (!error.empty()) throw std::runtime_error(error);

  io::write_stamps(out_dir / "lidar" / "stamps.txt", stamps);
  const Eigen::Isometry3d T_ws = T_world_site(c, site.motion, stamps.front());
  io::Trajectory gt;
  std::vector<int> levels;
  for (double t : stamps) {
    gt.push_back({t, T_ws * site.motion.T_site_base(t) * T_base_lidar(c)});
    levels.push_back(level_at(site, t));
  }
  io::write_tum(out_dir / "ground_truth.tum", gt);
  io::write_scan_levels(out_dir / "truth" / "levels.csv", levels);
  if (c.imu.enabled) io::write_imu(out_dir / "imu.csv", simulate_imu(c, site.motion));
  if (c.wheel.enabled) io::write_wheel(out_dir / "wheel.csv", simulate_wheel(c, site.motion));
  // Last: session.yaml marks the session complete.
  io::write_session_meta(out_dir / "session.yaml", session_meta(c, site, stamps.front(), preset));

  SimulateResult r;
  r.scans = stamps.size();
  r.points = points;
  r.duration_s = site.motion.t_end() - site.motion.t_begin();
  for (size_t k = 1; k < gt.size(); ++k)
    r.route_length_m += (gt[k].T.translation() - gt[k - 1].T.translation()).norm();
  return r;
}

}  // namespace gs::sim
