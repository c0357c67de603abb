// The motion estimate of the deskew stage (paper §IV-A): the static (or
// moving) alignment of the first window, then the EKF (ekf.hpp) run over the
// IMU samples with the wheel speed and the non-holonomic constraint as
// measurements, and the output motion chained from its predictions; wheel
// dead reckoning without an IMU. The stage's run and its files: deskew.cpp.
#include <algorithm>
#include <cmath>
#include <stdexcept>

#include "pipeline/errors.hpp"
#include "pipeline/geometry.hpp"
#include "pipeline/log.hpp"
#include "stages/deskew/deskew.hpp"

namespace gs::deskew {
namespace fs = std::filesystem;

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = 180.0 / kPi;

// Wheel speed at time t, linear between the two samples around it; false
// outside the wheel data.
bool wheel_speed_at(const std::vector<io::WheelSample>& wheel, double t, double& v_m_s) {
  if (wheel.empty() || t < wheel.front().t || t > wheel.back().t) return false;
  const auto it = std::lower_bound(wheel.begin(), wheel.end(), t,
                                   [](const io::WheelSample& w, double s) { return w.t < s; });
  if (it->t == t || it == wheel.begin()) {
    v_m_s = it->v;
    return true;
  }
  const auto& a = *(it - 1);
  const auto& b = *it;
  v_m_s = a.v + (b.v - a.v) * (t - a.t) / (b.t - a.t);
  return true;
}

// Roll and pitch (yaw 0) of the IMU from the specific force at rest, f ≈
// R_odom_imuᵀ (0, 0, g): with R = Ry(pitch) Rx(roll), f/|f| = (−sin pitch,
// sin roll cos pitch, cos roll cos pitch).
Eigen::Matrix3d level_from_gravity(const Eigen::Vector3d& f_imu, double& roll, double& pitch) {
  roll = std::atan2(f_imu.y(), f_imu.z());
  pitch = std::atan2(-f_imu.x(), std::hypot(f_imu.y(), f_imu.z()));
  return (Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
          Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()))
      .toRotationMatrix();
}

// The wheel speed at t from a straight line fitted to the samples within
// `span_s` of it on one side (towards t + side·span_s): the noise of one
// sample averaged down without the lag of a plain mean. Interpolated when
// fewer than 3 samples are there; false outside the wheel data.
bool fitted_wheel_speed(const std::vector<io::WheelSample>& wheel, double t, double span_s, int side, double& v_m_s) {
  double s0 = 0, s1 = 0, s2 = 0, sv = 0, stv = 0;
  for (const auto& w : wheel) {
    const double d = w.t - t;
    if (d * side < 0 || std::abs(d) > span_s) continue;
    s0 += 1, s1 += d, s2 += d * d, sv += w.v, stv += d * w.v;
  }
  const double det = s0 * s2 - s1 * s1;
  if (s0 < 3 || !(det > 0)) return wheel_speed_at(wheel, t, v_m_s);
  v_m_s = (s2 * sv - s1 * stv) / det;  // the line's value at d = 0
  return true;
}

// Gravity in the IMU frame at the first sample while moving (issue 16): the
// accelerometer minus the acceleration that the wheel speed and the gyro
// predict, over the first n samples, each rotated into the first sample's
// frame by the gyro's integration R_0i:
//   g u_0 = mean_i(R_0i f_i) − (R_0T v_T − v_0) / T,
// v_i = R_imu_base (v_wheel,i e_x + ω_b,i × r) the IMU's velocity in its own
// frame (no side slip; r the IMU in the base frame, ω_b = R_base_imu ω_m):
// the mean acceleration over the window is the change of velocity over it,
// so the centripetal and lever-arm terms need no differentiation.
struct MovingAlignment {
  bool ok = false;
  Eigen::Vector3d gravity_imu = Eigen::Vector3d::Zero();  // g u_0 [m/s²]
  Eigen::Vector3d v_imu_0 = Eigen::Vector3d::Zero();      // v_0 [m/s]
  double mean_speed_m_s = 0.0;
  double accel_m_s2 = 0.0;  // |(R_0T v_T − v_0) / T|, the acceleration removed
  double window_s = 0.0;
};
MovingAlignment moving_alignment(const std::vector<io::ImuSample>& imu, const std::vector<io::WheelSample>& wheel,
                                 size_t n, const Eigen::Isometry3d& T_base_imu) {
  MovingAlignment m;
  if (n < 10 || wheel.empty()) return m;
  const double t0 = imu.front().t, t1 = imu[n - 1].t, span = std::min(0.2, 0.5 * (t1 - t0));
  const Eigen::Matrix3d R_base_imu = T_base_imu.linear();
  const Eigen::Vector3d r_base = T_base_imu.translation();
  double v0 = 0.0, v1 = 0.0;
  if (!(t1 > t0) || !fitted_wheel_speed(wheel, t0, span, +1, v0) || !fitted_wheel_speed(wheel, t1, span, -1, v1))
    return m;
  const auto v_imu = [&](double v_wheel, const Eigen::Vector3d& gyro) -> Eigen::Vector3d {
    return R_base_imu.transpose() * (v_wheel * Eigen::Vector3d::UnitX() + (R_base_imu * gyro).cross(r_base));
  };
  Eigen::Matrix3d R_0i = Eigen::Matrix3d::Identity();
  Eigen::Vector3d f_sum = imu[0].accel;
  double speed_sum = std::abs(v0);
  for (size_t i = 1; i < n; ++i) {
    R_0i = R_0i * so3_exp(0.5 * (imu[i].gyro + imu[i - 1].gyro) * (imu[i].t - imu[i - 1].t));
    f_sum += R_0i * imu[i].accel;
    double v = 0.0;
    if (wheel_speed_at(wheel, imu[i].t, v)) speed_sum += std::abs(v);
  }
  m.v_imu_0 = v_imu(v0, imu[0].gyro);
  const Eigen::Vector3d accel = (R_0i * v_imu(v1, imu[n - 1].gyro) - m.v_imu_0) / (t1 - t0);
  m.gravity_imu = f_sum / double(n) - accel;
  m.accel_m_s2 = accel.norm();
  m.mean_speed_m_s = speed_sum / double(n);
  m.window_s = t1 - t0;
  m.ok = true;
  return m;
}

// No IMU: the base moves along its x axis at the wheel speed, no rotation
// (trapezoid on the speed).
MotionResult wheel_dead_reckoning(const std::vector<io::WheelSample>& wheel,
                                  const Eigen::Isometry3d& T_base_lidar) {
  MotionResult out;
  out.report.estimator = "wheel-dead-reckoning";
  out.report.warnings.push_back(
      "no IMU: the motion is wheel dead reckoning along the vehicle's x axis, rotation within a "
      "sweep is not compensated");
  double x_m = 0.0;
  for (size_t i = 0; i < wheel.size(); ++i) {
    if (i) x_m += 0.5 * (wheel[i].v + wheel[i - 1].v) * (wheel[i].t - wheel[i - 1].t);
    Eigen::Isometry3d T_odom_base = Eigen::Isometry3d::Identity();
    T_odom_base.translation().x() = x_m;
    out.T_odom_lidar.push_back({wheel[i].t, T_odom_base * T_base_lidar});
    out.report.max_speed_m_s = std::max(out.report.max_speed_m_s, std::abs(wheel[i].v));
  }
  out.report.wheel_samples_used = wheel.size();
  return out;
}

}  // namespace

MotionResult estimate_motion(const std::vector<io::ImuSample>& imu,
                             const std::vector<io::WheelSample>& wheel,
                             const Eigen::Isometry3d& T_base_imu,
                             const Eigen::Isometry3d& T_base_lidar, const DeskewConfig& config,
                             const fs::path& imu_file) {
  if (imu.empty()) {
    if (wheel.empty()) throw std::invalid_argument("estimate_motion: neither IMU nor wheel samples");
    return wheel_dead_reckoning(wheel, T_base_lidar);
  }
  MotionResult out;
  FilterReport& rep = out.report;
  rep.estimator = wheel.empty() ? "ekf-imu-only" : "ekf";
  if (wheel.empty())
    rep.warnings.push_back(
        "no wheel odometry: only the non-holonomic constraint bounds the velocity; the forward "
        "speed drifts with the accelerometer bias");

  // Static alignment over the first init_window_s (§IV-A's EKF needs an
  // initial attitude): roll and pitch from the mean specific force, yaw 0;
  // when the vehicle is still, the mean gyro rate is the gyro bias.
  const double t0 = imu.front().t;
  Eigen::Vector3d gyro_mean, accel_mean;
  size_t n = 0;
  bool still = false;
  // The window ends still_margin_s before the wheels first turn (the speed
  // crosses still_speed_m_s only after the acceleration began), and halves
  // (down to a quarter) until the IMU is still too: a recording may start
  // moving before init_window_s.
  double first_window_s = config.init_window_s;
  for (const auto& w : wheel)
    if (std::abs(w.v) > config.still_speed_m_s) {
      first_window_s = std::min(first_window_s, std::max(0.1, w.t - t0 - config.still_margin_s));
      break;
    }
  for (double window_s = first_window_s;; window_s *= 0.5) {
    const bool last_try = window_s < 0.2 * first_window_s;
    if (last_try) window_s = config.init_window_s;  // not still: level from the whole window
    gyro_mean.setZero();
    accel_mean.setZero();
    n = 0;
    while (n < imu.size() && (n == 0 || imu[n].t <= t0 + window_s)) {
      gyro_mean += imu[n].gyro;
      accel_mean += imu[n].accel;
      ++n;
    }
    gyro_mean /= double(n);
    accel_mean /= double(n);
    if (last_try) break;
    still = n >= 10;
    for (size_t i = 0; i < n && still; ++i)
      still = (imu[i].gyro - gyro_mean).norm() <= config.still_gyro_rad_s &&
              (imu[i].accel - accel_mean).norm() <= config.still_accel_m_s2;
    // Every wheel sample at rest: a window that reaches the start of the
    // motion would level gravity with the first acceleration in it (0.1 m/s²
    // forward tilts the level by 0.6°).
    for (const auto& w : wheel)
      if (w.t <= t0 + window_s && std::abs(w.v) > config.still_speed_m_s) still = false;
    if (still) break;
  }
  // At rest but vibrating (an engine, a rough floor): the wheels stand still
  // over the whole first window while the IMU does not. Levelled as at rest;
  // the gyro bias is the window's mean rate, known to the vibration's spread.
  bool vibrating = false;
  double gyro_spread_rad_s = 0.0;  // 1σ of the window's mean gyro rate from the samples' scatter
  // (Over at least half init_window_s, so that the vibration averages out.)
  if (!still && !wheel.empty() && wheel.front().t <= t0 + 0.1 && first_window_s >= 0.5 * config.init_window_s) {
    bool at_rest = true;
    for (const auto& w : wheel)
      if (w.t <= t0 + first_window_s && std::abs(w.v) > config.still_speed_m_s) at_rest = false;
    if (at_rest) {
      Eigen::Vector3d g_sum = Eigen::Vector3d::Zero(), f_sum = Eigen::Vector3d::Zero();
      size_t m = 0;
      for (; m < imu.size() && (m == 0 || imu[m].t <= t0 + first_window_s); ++m) g_sum += imu[m].gyro, f_sum += imu[m].accel;
      const Eigen::Vector3d g_mean = g_sum / double(m), f_mean = f_sum / double(m);
      if (m >= 10 && std::abs(f_mean.norm() - kGravity_m_s2) < 0.05 * kGravity_m_s2) {
        double ss = 0.0;
        for (size_t i = 0; i < m; ++i) ss += (imu[i].gyro - g_mean).squaredNorm() / 3.0;
        gyro_spread_rad_s = std::sqrt(ss / double(m - 1) / double(m));
        gyro_mean = g_mean, accel_mean = f_mean, n = m;
        still = vibrating = true;
      }
    }
  }
  rep.still_at_start = still;
  rep.init_samples = n;
  rep.gravity_m_s2 = accel_mean.norm();
  if (std::abs(rep.gravity_m_s2 - kGravity_m_s2) > 0.3 * kGravity_m_s2)
    throw InputError(imu_file, strf("the mean specific force over the first %.2f s is %.3f m/s², "
                          "far from gravity (9.81): accelerations must be in m/s², gravity included",
                          config.init_window_s, rep.gravity_m_s2));
  // Moving: gravity is the accelerometer minus the predicted acceleration.
  const MovingAlignment moving = still ? MovingAlignment{} : moving_alignment(imu, wheel, n, T_base_imu);
  const Eigen::Vector3d up_imu = moving.ok ? moving.gravity_imu : accel_mean;
  // Its 1σ: the accelerometer bias over g (as at rest), the gyro bias over
  // the window (rotating the samples into the first one's frame, and ω × v),
  // the wheel noise of the velocity change (a line through 20 samples at each end, its
  // end value to 2σ/√20) and a 1 %
  // wheel scale error on the acceleration removed; at least 0.2°.
  double moving_tilt_sigma = 2.0 / kDeg;
  if (moving.ok) {
    const double g = kGravity_m_s2, bg = config.init_gyro_bias_sigma_rad_s;
    const double T = std::max(moving.window_s, 0.1);
    moving_tilt_sigma = std::max(0.2 / kDeg, std::sqrt(std::pow(config.init_accel_bias_sigma_m_s2 / g, 2) +
                                                       std::pow(bg * T / 2, 2) +
                                                       std::pow(bg * moving.mean_speed_m_s / g, 2) +
                                                       std::pow(std::sqrt(2.0) * 2 * config.wheel_speed_sigma_m_s / std::sqrt(20.0) / (T * g), 2) +
                                                       std::pow(0.01 * moving.accel_m_s2 / g, 2)));
  }
  if (vibrating)
    rep.warnings.push_back(strf("the wheels stand still over the first %.2f s but the IMU vibrates: levelled "
                                "from the mean, the gyro bias from the mean rate (1σ %.4f rad/s)",
                                first_window_s, gyro_spread_rad_s));
  else if (moving.ok)
    rep.warnings.push_back(strf(
        "the vehicle is moving at the start (%.1f m/s): roll and pitch are levelled from the accelerometer minus "
        "the acceleration that the wheel speed and the gyro predict (%.2f m/s² over %.2f s), 1σ %.2f°; the gyro "
        "bias starts at 0",
        moving.mean_speed_m_s, moving.accel_m_s2, moving.window_s, moving_tilt_sigma * kDeg));
  else if (!still)
    rep.warnings.push_back(strf(
        "the vehicle is not still over the first %.2f s (nor its first half or quarter): roll and pitch are levelled from a "
        "moving average, the gyro bias starts at 0",
        config.init_window_s));
  else if (std::abs(rep.gravity_m_s2 - kGravity_m_s2) > 0.05 * kGravity_m_s2)
    rep.warnings.push_back(strf("the accelerometer reads %.3f m/s² at rest (gravity 9.807)",
                                rep.gravity_m_s2));

  NominalState x0;
  x0.R_odom_imu = level_from_gravity(up_imu, rep.roll_deg, rep.pitch_deg);
  rep.roll_deg *= kDeg;
  rep.pitch_deg *= kDeg;
  rep.moving_start = moving.ok;
  if (still) x0.gyro_bias_rad_s = gyro_mean;
  rep.gyro_bias_init_rad_s = x0.gyro_bias_rad_s;
  double v0_m_s = 0.0;
  if (moving.ok)
    x0.v_odom_imu = x0.R_odom_imu * moving.v_imu_0;
  else if (!still && wheel_speed_at(wheel, t0, v0_m_s))
    x0.v_odom_imu = x0.R_odom_imu * T_base_imu.linear().transpose() * Eigen::Vector3d(v0_m_s, 0, 0);

  ErrVector sigma0;
  const double window_s = std::max(imu[n - 1].t - t0, 1e-3);
  const double bg_sigma = still ? std::max({1e-4, 3.0 * config.gyro_noise_rad_s_sqrt_hz / std::sqrt(window_s),
                                            gyro_spread_rad_s})
                                : config.init_gyro_bias_sigma_rad_s;
  // Levelled at rest, the tilt is known to the accelerometer bias over g
  // (the two are indistinguishable until the vehicle turns).
  const double tilt_sigma = still ? std::max(0.2 / kDeg, config.init_accel_bias_sigma_m_s2 / kGravity_m_s2) : moving_tilt_sigma;
  sigma0 << tilt_sigma, tilt_sigma, 1e-4,     // roll, pitch from gravity; yaw 0 by definition
      1e-4, 1e-4, 1e-4,                       // the odom origin is the IMU at t0
      Eigen::Vector3d::Constant(still ? 0.02 : (wheel.empty() ? 1.0 : 0.2)),
      Eigen::Vector3d::Constant(bg_sigma),
      Eigen::Vector3d::Constant(config.init_accel_bias_sigma_m_s2),
      Eigen::Vector3d::Constant(config.gyro_axis_error_sigma);
  const ErrMatrix P0 = sigma0.cwiseAbs2().asDiagonal();
  EkfNoise noise{config.gyro_noise_rad_s_sqrt_hz, config.accel_noise_m_s2_sqrt_hz,
                 config.gyro_bias_walk_rad_s2_sqrt_hz, config.accel_bias_walk_m_s3_sqrt_hz};
  Ekf ekf(x0, P0, noise);
  ekf.set_axis_error_bound(config.gyro_axis_error_max);

  const Eigen::Isometry3d T_imu_lidar = T_base_imu.inverse() * T_base_lidar;
  const Eigen::Vector3d wheel_sigma(config.wheel_speed_sigma_m_s, config.nhc_sigma_m_s,
                                    config.nhc_sigma_m_s);
  // The output motion is the chain of the filter's predicted increments,
  //   T_out(k+1) = T_out(k) · T̂(k)⁻¹ · T̂⁻(k+1)     (T̂⁻: predicted, before the update),
  // so a measurement update changes the motion that follows (velocity,
  // biases) but never makes it jump: over a sweep the motion is the IMU's
  // integration from the filtered state, which is what deskewing needs. (The
  // updates move the unobservable yaw by a few 0.01° each at speed — jitter
  // that would otherwise land inside every sweep.) T_out is pulled towards
  // the filter's pose with time constant output_blend_s, so it stays
  // levelled and does not drift away from it.
  out.T_odom_lidar.reserve(imu.size());
  Eigen::Isometry3d T_out_imu = ekf.state().T_odom_imu();
  out.T_odom_lidar.push_back({imu[0].t, T_out_imu * T_imu_lidar});
  // The tilt's 1σ: δθ (IMU frame, right perturbation) across the IMU-frame up.
  const auto tilt_sigma_deg = [&]() {
    const Eigen::Vector3d up = ekf.state().R_odom_imu.transpose() * Eigen::Vector3d::UnitZ();
    const Eigen::Matrix3d across = Eigen::Matrix3d::Identity() - up * up.transpose();
    const Eigen::Matrix3d P = across * ekf.covariance().block<3, 3>(kTheta, kTheta) * across;
    return std::sqrt(std::max(0.0, 0.5 * P.trace())) * kDeg;
  };
  out.tilt_sigma_deg.reserve(imu.size());
  out.tilt_sigma_deg.push_back(tilt_sigma_deg());
  size_t next_wheel = 0;  // first wheel sample not yet used
  while (next_wheel < wheel.size() && wheel[next_wheel].t <= t0) ++next_wheel;
  const Eigen::Vector3d turn_axis_imu = T_base_imu.linear().row(2).transpose();  // the base's up
  // The noise scale s follows the velocity updates' NIS per dof, r:
  // s ← s (1 + α (r − 1)), α = 1 / (updates in noise_adapt_s), clamped to
  // [1, noise_scale_max]; r taken at most at the gate, so that gated updates
  // count too. Its fixed point is the s at which r averages 1.
  double noise_scale = 1.0, scale_sum = 0.0;
  size_t scale_n = 0;
  const double wheel_rate_hz = wheel.size() > 1 ? double(wheel.size() - 1) / (wheel.back().t - wheel.front().t) : 100.0;
  const double adapt_gain = config.noise_adapt_s > 0 ? 1.0 / (config.noise_adapt_s * std::max(1.0, wheel_rate_hz)) : 0.0;
  const auto adapt = [&](double nis, int rows) {
    if (adapt_gain <= 0.0) return;
    const double r = std::min(nis, config.gate_chi2 > 0 ? config.gate_chi2 : nis) / double(rows);
    noise_scale = std::clamp(noise_scale * (1.0 + adapt_gain * (r - 1.0)), 1.0, config.noise_scale_max);
    ekf.set_noise_scale(noise_scale);
  };
  for (size_t k = 1; k < imu.size(); ++k) {
    ImuInterval interval;
    interval.dt_s = imu[k].t - imu[k - 1].t;
    interval.gyro_rad_s = 0.5 * (imu[k].gyro + imu[k - 1].gyro);
    interval.accel_m_s2 = 0.5 * (imu[k].accel + imu[k - 1].accel);
    interval.turn_axis_imu = turn_axis_imu;
    rep.max_imu_interval_s = std::max(rep.max_imu_interval_s, interval.dt_s);
    if (interval.dt_s > config.max_imu_gap_s) ++rep.imu_gaps;
    const Eigen::Isometry3d T_before = ekf.state().T_odom_imu();
    ekf.predict(interval);
    T_out_imu = T_out_imu * (T_before.inverse() * ekf.state().T_odom_imu());

    // A wheel sample arrived in (t_k-1, t_k]: one update at t_k with the speed
    // interpolated to t_k and the NHC (§IV-A: wheel speed as measurement).
    bool fresh = false;
    while (next_wheel < wheel.size() && wheel[next_wheel].t <= imu[k].t) {
      fresh = true;
      ++next_wheel;
      ++rep.wheel_samples_used;
    }
    double v_m_s = 0.0, nis = 0.0;
    const Eigen::Vector3d sigma = std::sqrt(noise_scale) * wheel_sigma;
    if (fresh && wheel_speed_at(wheel, imu[k].t, v_m_s)) {
      ekf.update_base_velocity(imu[k].gyro, T_base_imu, Eigen::Vector3d(v_m_s, 0, 0), sigma, 0, 3,
                               config.gate_chi2, rep.wheel, &nis);
      adapt(nis, 3);
    } else if (wheel.empty()) {
      ekf.update_base_velocity(imu[k].gyro, T_base_imu, Eigen::Vector3d::Zero(), sigma, 1, 2,
                               config.gate_chi2, rep.nhc_only, &nis);
      adapt(nis, 2);
    }
    scale_sum += noise_scale;
    ++scale_n;
    rep.noise_scale_max = std::max(rep.noise_scale_max, noise_scale);
    rep.max_speed_m_s = std::max(rep.max_speed_m_s, ekf.state().v_odom_imu.norm());
    Vector6d to_filter = se3_log(T_out_imu.inverse() * ekf.state().T_odom_imu());
    rep.max_output_offset_m = std::max(rep.max_output_offset_m, to_filter.tail<3>().norm());
    rep.max_output_offset_deg = std::max(rep.max_output_offset_deg, to_filter.head<3>().norm() * kDeg);
    // Pulled towards the filter: the tilt (rotation across up) with time
    // constant output_tilt_blend_s, so that the motion's roll and pitch are the
    // filter's, whose σ tilt_sigma.txt states; yaw and position with output_blend_s.
    const Eigen::Vector3d up_out = T_out_imu.linear().transpose() * Eigen::Vector3d::UnitZ();
    const Eigen::Vector3d rot = to_filter.head<3>();
    const Eigen::Vector3d rot_yaw = up_out * up_out.dot(rot);
    const auto gain = [&](double tau_s) { return tau_s > 0.0 ? std::min(1.0, interval.dt_s / tau_s) : 0.0; };
    to_filter.head<3>() = gain(config.output_blend_s) * rot_yaw + gain(config.output_tilt_blend_s) * (rot - rot_yaw);
    to_filter.tail<3>() *= gain(config.output_blend_s);
    T_out_imu = T_out_imu * se3_exp(to_filter);
    T_out_imu.linear() = Eigen::Quaterniond(T_out_imu.linear()).normalized().toRotationMatrix();
    out.T_odom_lidar.push_back({imu[k].t, T_out_imu * T_imu_lidar});
    out.tilt_sigma_deg.push_back(tilt_sigma_deg());
  }
  rep.noise_scale_final = noise_scale;
  rep.noise_scale_mean = scale_n ? scale_sum / double(scale_n) : 1.0;
  rep.final_state = ekf.state();
  rep.axis_error_clamped = ekf.axis_error_clamped();
  if (rep.axis_error_clamped)
    rep.warnings.push_back(strf("the gyro's axis error ran beyond deskew.gyro_axis_error_max (%.3f) after %zu velocity "
                                "updates and was held there: the filter's model lacks an error of this IMU or rig "
                                "(vibration, a lever arm, a clock offset)",
                                config.gyro_axis_error_max, rep.axis_error_clamped));
  rep.final_sigma = ekf.covariance().diagonal().cwiseSqrt();
  if (rep.imu_gaps)
    rep.warnings.push_back(strf("%zu IMU interval(s) longer than %.3f s (longest %.3f s)",
                                rep.imu_gaps, config.max_imu_gap_s, rep.max_imu_interval_s));
  const size_t rejected = rep.wheel.rejected + rep.nhc_only.rejected;
  const size_t tried = rejected + rep.wheel.updates + rep.nhc_only.updates;
  if (tried && rejected > tried / 100)
    rep.warnings.push_back(strf("%zu of %zu velocity updates failed the χ² gate (%.1f %%): wheel "
                                "slip, wrong extrinsics or noise settings",
                                rejected, tried, 100.0 * double(rejected) / double(tried)));
  // The noise model does not fit when the adaptation had to scale it: say by how much.
  if (rep.noise_scale_max >= 2.0)
    rep.warnings.push_back(strf(
        "the EKF's noise model does not fit this IMU/wheel: its velocity NIS per dof ran above 1, so its process "
        "and measurement noise were scaled up to %.1fx (mean %.1fx, at the end %.1fx; bound deskew.noise_scale_max "
        "%.0f%s): set deskew's noise densities to the sensor's",
        rep.noise_scale_max, rep.noise_scale_mean, rep.noise_scale_final, config.noise_scale_max,
        rep.noise_scale_max >= config.noise_scale_max ? ", reached: the filter's σ are too small still" : ""));
  return out;
}

}  // namespace gs::deskew
