#include "stages/deskew/deskew.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <random>

#include "io/json_artifact.hpp"
#include "io/session.hpp"
#include "pipeline/files.hpp"
#include "pipeline/geometry.hpp"
#include "pipeline/motion.hpp"
#include "stages/deskew/ekf.hpp"
#include "tests/testing.hpp"

namespace fs = std::filesystem;
using namespace gs::deskew;
using gs::testing::TempDir;

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = 180.0 / kPi;

Eigen::Isometry3d pose_rpy(const Eigen::Vector3d& t, double roll_deg, double pitch_deg, double yaw_deg) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = (Eigen::AngleAxisd(yaw_deg / kDeg, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(pitch_deg / kDeg, Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(roll_deg / kDeg, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  T.translation() = t;
  return T;
}

// ---------------------------------------------------------------------------
// A ground vehicle on a smooth analytic path, for IMU and wheel truth.
//
// Path (site frame, parameter u ≈ distance along x):
//   f(u) = (u, A sin(u/L), H/2 (1 + tanh((u − u_ramp)/w)))   curves and a ramp
// The base frame's x axis is the tangent f'(u) (no side slip), z up with no
// roll (ramps have no cross slope): R = Rz(ψ) Ry(θ), ψ = atan(y'),
// θ = −atan2(z', √(1 + y'²)). The vehicle stands still for `still_s`, then
// u̇(t) = V S(τ) (1 + 0.2 sin(0.7 τ')), S the quintic smoothstep of the start
// (accelerating), the sine the accelerations and decelerations while driving.
// Derivatives are analytic except the angular acceleration (central
// difference of the analytic rate), which only enters the IMU's lever arm.
class Vehicle {
 public:
  static constexpr double A = 10.0, L = 10.0, H = 3.0, w = 10.0, u_ramp = 60.0;
  static constexpr double V = 4.0, still_s = 2.0, accel_s = 3.0;
  explicit Vehicle(double t0_s = 0.0, double t_end_s = 45.0) : t0_(t0_s) {
    // u(t) on a 10 ms grid by 5-point Gauss-Legendre per cell; finer queries
    // integrate from the cell start.
    u_grid_.push_back(0.0);
    for (double t = 0.0; t < t_end_s + 1.0; t += kCell) u_grid_.push_back(u_grid_.back() + integral(t, t + kCell));
  }

  struct State {
    Eigen::Isometry3d T_site_base;
    Eigen::Vector3d omega_base;   // [rad/s] base frame
    Eigen::Vector3d v_site;       // base origin velocity
    Eigen::Vector3d a_site;       // base origin acceleration
    double forward_m_s;
  };

  State state(double t_abs) const {
    const double t = t_abs - t0_;
    const double ud = speed(t), udd = speed_rate(t), u = position(t);
    const Eigen::Vector3d f1 = d1(u), f2 = d2(u);
    const double yp = f1.y(), ypp = f2.y(), zp = f1.z(), zpp = f2.z();
    const double h = std::sqrt(1.0 + yp * yp), hp = yp * ypp / h;
    const double psi = std::atan(yp), theta = -std::atan2(zp, h);
    const double psi_u = ypp / (1.0 + yp * yp);
    const double theta_u = -(h * zpp - zp * hp) / (h * h + zp * zp);
    State s;
    s.T_site_base = Eigen::Isometry3d::Identity();
    const Eigen::Matrix3d Ry = Eigen::AngleAxisd(theta, Eigen::Vector3d::UnitY()).toRotationMatrix();
    s.T_site_base.linear() = Eigen::AngleAxisd(psi, Eigen::Vector3d::UnitZ()).toRotationMatrix() * Ry;
    s.T_site_base.translation() = f0(u);
    s.omega_base = Ry.transpose() * Eigen::Vector3d(0, 0, ud * psi_u) + Eigen::Vector3d(0, ud * theta_u, 0);
    s.v_site = f1 * ud;
    s.a_site = f2 * ud * ud + f1 * udd;
    s.forward_m_s = ud * f1.norm();
    return s;
  }
  Eigen::Isometry3d T_site_base(double t_abs) const { return state(t_abs).T_site_base; }

  // True IMU reading of an IMU at T_base_imu (specific force: gravity included).
  gs::io::ImuSample imu(double t_abs, const Eigen::Isometry3d& T_base_imu) const {
    const State s = state(t_abs);
    const double h = 1e-5;
    const Eigen::Vector3d omega_dot =
        (state(t_abs + h).omega_base - state(t_abs - h).omega_base) / (2.0 * h);
    const Eigen::Matrix3d R = s.T_site_base.linear();
    const Eigen::Vector3d r = T_base_imu.translation();
    // d²/dt² (R r) = R ([ω̇]× + [ω]×²) r for body rates
    const Eigen::Vector3d a_imu_site =
        s.a_site + R * (gs::hat(omega_dot) + gs::hat(s.omega_base) * gs::hat(s.omega_base)) * r;
    const Eigen::Matrix3d R_site_imu = R * T_base_imu.linear();
    gs::io::ImuSample m;
    m.t = t_abs;
    m.gyro = T_base_imu.linear().transpose() * s.omega_base;
    m.accel = R_site_imu.transpose() * (a_imu_site - Eigen::Vector3d(0, 0, -kGravity_m_s2));
    return m;
  }

 private:
  static constexpr double kCell = 0.01;
  static double smooth(double x) {  // quintic smoothstep and its derivative
    x = std::clamp(x, 0.0, 1.0);
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x);
  }
  static double smooth_d(double x) {
    if (x <= 0.0 || x >= 1.0) return 0.0;
    return 30.0 * x * x * (1.0 - x) * (1.0 - x);
  }
  static double speed(double t) {
    if (t <= still_s) return 0.0;
    const double tau = (t - still_s) / accel_s;
    return V * smooth(tau) * (1.0 + 0.2 * std::sin(0.7 * (t - still_s)));
  }
  static double speed_rate(double t) {
    if (t <= still_s) return 0.0;
    const double tau = (t - still_s) / accel_s, ph = 0.7 * (t - still_s);
    return V * (smooth_d(tau) / accel_s * (1.0 + 0.2 * std::sin(ph)) + smooth(tau) * 0.2 * 0.7 * std::cos(ph));
  }
  static double integral(double a, double b) {
    static const double x[5] = {-0.9061798459386640, -0.5384693101056831, 0.0, 0.5384693101056831, 0.9061798459386640};
    static const double wt[5] = {0.2369268850561891, 0.4786286704993665, 0.5688888888888889, 0.4786286704993665, 0.2369268850561891};
    double sum = 0.0;
    for (int i = 0; i < 5; ++i) sum += wt[i] * speed(0.5 * (a + b) + 0.5 * (b - a) * x[i]);
    return 0.5 * (b - a) * sum;
  }
  double position(double t) const {
    if (t <= 0.0) return 0.0;
    const size_t k = std::min(u_grid_.size() - 1, size_t(t / kCell));
    return u_grid_[k] + integral(double(k) * kCell, t);
  }
  static Eigen::Vector3d f0(double u) {
    return {u, A * std::sin(u / L), 0.5 * H * (1.0 + std::tanh((u - u_ramp) / w))};
  }
  static Eigen::Vector3d d1(double u) {
    const double c = 1.0 / std::cosh((u - u_ramp) / w);
    return {1.0, A / L * std::cos(u / L), 0.5 * H / w * c * c};
  }
  static Eigen::Vector3d d2(double u) {
    const double s = (u - u_ramp) / w, c = 1.0 / std::cosh(s);
    return {0.0, -A / (L * L) * std::sin(u / L), -H / (w * w) * c * c * std::tanh(s)};
  }
  double t0_;
  std::vector<double> u_grid_;
};

struct Rig {
  Eigen::Isometry3d T_base_imu = pose_rpy({0.3, 0.1, 0.5}, 0.5, -1.0, 2.0);
  Eigen::Isometry3d T_base_lidar = pose_rpy({1.2, 0.0, 1.8}, 0.0, 0.0, 0.5);
};

struct Recording {
  std::vector<gs::io::ImuSample> imu;
  std::vector<gs::io::WheelSample> wheel;
};

// 100 Hz IMU and wheel on [t0, t1], with white noise and constant biases at
// the level of a MEMS IMU (gyro 2e-4 rad/s/√Hz, 0.3 °/s bias; accelerometer
// 2e-3 m/s²/√Hz, 0.05 m/s² bias) and a wheel encoder (0.02 m/s).
Recording record(const Vehicle& car, const Rig& rig, double t0, double t1, bool noise = true,
                 double wheel_offset_s = 0.0, double wheel_rate_hz = 100.0) {
  std::mt19937 rng(7);
  std::normal_distribution<double> n01(0.0, 1.0);
  const auto noise3 = [&](double s) -> Eigen::Vector3d { return Eigen::Vector3d(n01(rng), n01(rng), n01(rng)) * s; };
  const Eigen::Vector3d bg(0.004, -0.003, 0.005), ba(0.05, -0.04, 0.03);
  Recording rec;
  for (int k = 0; t0 + k * 0.01 <= t1 + 1e-9; ++k) {
    gs::io::ImuSample m = car.imu(t0 + k * 0.01, rig.T_base_imu);
    if (noise) {
      m.gyro += bg + noise3(2e-3);
      m.accel += ba + noise3(2e-2);
    }
    rec.imu.push_back(m);
  }
  for (int k = 0; t0 + wheel_offset_s + k / wheel_rate_hz <= t1 + 1e-9; ++k) {
    const double t = t0 + wheel_offset_s + k / wheel_rate_hz;
    rec.wheel.push_back({t, car.state(t).forward_m_s + (noise ? 0.02 * n01(rng) : 0.0)});
  }
  return rec;
}

struct Table {
  std::vector<double> t;
  std::vector<Eigen::Isometry3d> T;
};
Table table_of(const gs::io::Trajectory& traj) {
  Table tab;
  for (const auto& p : traj) {
    tab.t.push_back(p.stamp);
    tab.T.push_back(p.T);
  }
  return tab;
}

// Largest error of the sweep motion T(s)⁻¹ T(s + t), t ∈ (0, sweep], of the
// estimate against the truth, over the given scan stamps.
struct SweepError {
  double trans_m = 0.0, rot_deg = 0.0;
};
SweepError sweep_error(const Table& est, const Vehicle& car, const Rig& rig,
                       const std::vector<double>& stamps, double sweep_s) {
  SweepError e;
  for (double s : stamps) {
    const gs::SweepMotion motion = gs::SweepMotion::from_poses(est.t, est.T, s);
    const Eigen::Isometry3d T_true_s = car.T_site_base(s) * rig.T_base_lidar;
    for (int j = 1; j <= 20; ++j) {
      const double t = sweep_s * j / 20.0;
      const Eigen::Isometry3d T_true = T_true_s.inverse() * car.T_site_base(s + t) * rig.T_base_lidar;
      const Eigen::Isometry3d D = T_true.inverse() * motion.pose_at(t);
      e.trans_m = std::max(e.trans_m, D.translation().norm());
      e.rot_deg = std::max(e.rot_deg, gs::rotation_angle(D.linear()) * kDeg);
      if (j == 20 && std::getenv("DESKEW_DEBUG"))
        std::printf("%.2f %.5f %.5f\n", s, D.translation().norm(), gs::rotation_angle(D.linear()) * kDeg);
    }
  }
  return e;
}

std::vector<double> scan_stamps(double first, double last) {
  std::vector<double> s;
  for (double t = first; t <= last; t += 0.1) s.push_back(t);
  return s;
}

NominalState random_state(std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  const auto v3 = [&](double s) -> Eigen::Vector3d { return Eigen::Vector3d(u(rng), u(rng), u(rng)) * s; };
  NominalState x;
  x.R_odom_imu = gs::so3_exp(v3(2.0));
  x.p_odom_imu = v3(10.0);
  x.v_odom_imu = v3(5.0);
  x.gyro_bias_rad_s = v3(0.02);
  x.accel_bias_m_s2 = v3(0.2);
  x.gyro_axis_error = v3(0.02);
  return x;
}

}  // namespace

// ---------------------------------------------------------------------------
// The generator itself: noise-free IMU integrated by the mechanisation from
// the true initial state follows the true trajectory.
TEST(DeskewGenerator, NoiseFreeImuIntegratesToTruth) {
  const Vehicle car;
  const Rig rig;
  for (double t0 : {1.5, 4.0, 10.0, 14.0, 16.0, 25.0, 33.0}) {
  const auto s0 = car.state(t0);
  NominalState x;
  const Eigen::Isometry3d T_site_imu = s0.T_site_base * rig.T_base_imu;
  x.R_odom_imu = T_site_imu.linear();
  x.p_odom_imu = T_site_imu.translation();
  x.v_odom_imu = s0.v_site + s0.T_site_base.linear() * s0.omega_base.cross(rig.T_base_imu.translation());
  gs::io::ImuSample prev = car.imu(t0, rig.T_base_imu);
  for (int k = 1; k <= 100; ++k) {
    const gs::io::ImuSample m = car.imu(t0 + 0.01 * k, rig.T_base_imu);
    x = propagate(x, {0.5 * (prev.gyro + m.gyro), 0.5 * (prev.accel + m.accel), 0.01});
    prev = m;
  }
  const Eigen::Isometry3d T_true = car.T_site_base(t0 + 1.0) * rig.T_base_imu;
  EXPECT_LT((x.p_odom_imu - T_true.translation()).norm(), 2e-3) << t0;
  EXPECT_LT(gs::rotation_angle(T_true.linear().transpose() * x.R_odom_imu) * kDeg, 0.01) << t0;
  }
  const double t0 = 10.0;
  // The wheel's forward speed is the base velocity's x; y and z are zero.
  const auto s = car.state(t0 + 1.0);
  const Eigen::Vector3d v_base = s.T_site_base.linear().transpose() * s.v_site;
  EXPECT_NEAR(v_base.x(), s.forward_m_s, 1e-9);
  EXPECT_NEAR(v_base.y(), 0.0, 1e-9);
  EXPECT_NEAR(v_base.z(), 0.0, 1e-9);
}

// ---------------------------------------------------------------------------
// Jacobians: analytic against central differences on the manifold.
TEST(DeskewEkf, PropagationJacobianMatchesNumeric) {
  std::mt19937 rng(3);
  for (int trial = 0; trial < 5; ++trial) {
    const NominalState x = random_state(rng);
    ImuInterval imu{Eigen::Vector3d(0.3, -0.5, 1.2), Eigen::Vector3d(1.0, -2.0, 9.5), 0.01 + 0.02 * trial,
                    Eigen::Vector3d(0.1, -0.2, 1.0).normalized()};
    const ErrMatrix F = propagation_jacobian(x, imu);
    const NominalState y = propagate(x, imu);
    ErrMatrix F_num;
    const double eps = 1e-6;
    for (int i = 0; i < kErrDim; ++i) {
      ErrVector d = ErrVector::Zero();
      d(i) = eps;
      F_num.col(i) = (boxminus(propagate(boxplus(x, d), imu), y) -
                      boxminus(propagate(boxplus(x, -d), imu), y)) / (2 * eps);
    }
    EXPECT_LT((F - F_num).cwiseAbs().maxCoeff(), 1e-6) << "trial " << trial << "\nF\n" << F << "\nnumeric\n" << F_num;
  }
}

TEST(DeskewEkf, BaseVelocityJacobianMatchesNumeric) {
  std::mt19937 rng(5);
  const Rig rig;
  for (int trial = 0; trial < 5; ++trial) {
    const NominalState x = random_state(rng);
    const Eigen::Vector3d gyro(0.2, -0.1, 0.6);
    const Matrix3xErr H = base_velocity_jacobian(x, gyro, rig.T_base_imu);
    Matrix3xErr H_num;
    const double eps = 1e-6;
    for (int i = 0; i < kErrDim; ++i) {
      ErrVector d = ErrVector::Zero();
      d(i) = eps;
      H_num.col(i) = (base_velocity(boxplus(x, d), gyro, rig.T_base_imu) -
                      base_velocity(boxplus(x, -d), gyro, rig.T_base_imu)) / (2 * eps);
    }
    EXPECT_LT((H - H_num).cwiseAbs().maxCoeff(), 1e-7) << "H\n" << H << "\nnumeric\n" << H_num;
  }
}

// The gyro axis error is held within its physical bound (deskew's
// gyro_axis_error_max): an update that would push it past (here a lateral
// velocity innovation the lever arm explains through k, with a loose prior)
// leaves it at the bound and counts it; unbounded, the same update does not.
TEST(DeskewEkf, AxisErrorHeldWithinItsBound) {
  const Rig rig;
  ErrVector sigma0 = ErrVector::Constant(1e-3);
  sigma0.segment<3>(kKg).setConstant(1.0);
  const ErrMatrix P0 = sigma0.cwiseAbs2().asDiagonal();
  const Eigen::Vector3d gyro(0.0, 0.0, 1.5);  // turning at 1.5 rad/s about the IMU's z
  const Eigen::Vector3d z_base(2.0, 0.4, 0.0), sigma(0.05, 0.05, 0.05);
  auto k_after = [&](double bound, size_t* clamped) {
    gs::deskew::Ekf ekf(NominalState{}, P0, gs::deskew::EkfNoise{});
    ekf.set_axis_error_bound(bound);
    gs::deskew::InnovationStats stats;
    EXPECT_TRUE(ekf.update_base_velocity(gyro, rig.T_base_imu, z_base, sigma, 0, 3, 0.0, stats));
    *clamped = ekf.axis_error_clamped();
    return ekf.state().gyro_axis_error;
  };
  size_t clamped = 0;
  const Eigen::Vector3d free_k = k_after(0.0, &clamped);
  ASSERT_GT(free_k.cwiseAbs().maxCoeff(), 0.03);  // the update does push k past the bound
  EXPECT_EQ(clamped, 0u);
  const Eigen::Vector3d held_k = k_after(0.03, &clamped);
  EXPECT_LE(held_k.cwiseAbs().maxCoeff(), 0.03 + 1e-12);
  EXPECT_NEAR(held_k.cwiseAbs().maxCoeff(), 0.03, 1e-12);
  EXPECT_EQ(clamped, 1u);
}

TEST(DeskewEkf, BoxplusBoxminusRoundTrip) {
  std::mt19937 rng(11);
  const NominalState x = random_state(rng);
  ErrVector d;
  for (int i = 0; i < kErrDim; ++i) d(i) = 0.01 * (i + 1) * (i % 2 ? 1 : -1);
  EXPECT_LT((boxminus(boxplus(x, d), x) - d).norm(), 1e-12);
}

// ---------------------------------------------------------------------------
// The numbers (issue 4): on simulated IMU + wheel data, the motion's
// error over one scan's duration (0.1 s) stays under 1 cm and 0.05°.
TEST(DeskewEkf, SweepMotionErrorUnderOneCentimetreAndFiveHundredthsOfADegree) {
  const Vehicle car;
  const Rig rig;
  const Recording rec = record(car, rig, 0.0, 44.0, !std::getenv("DESKEW_NONOISE"));
  const MotionResult m = estimate_motion(rec.imu, rec.wheel, rig.T_base_imu, rig.T_base_lidar, DeskewConfig{});
  EXPECT_EQ(m.report.estimator, "ekf");
  EXPECT_TRUE(m.report.still_at_start);
  ASSERT_EQ(m.T_odom_lidar.size(), rec.imu.size());
  // Still at the start, accelerating, curves, the ramp (u ≈ 40–80 m), speed changes.
  const SweepError e = sweep_error(table_of(m.T_odom_lidar), car, rig, scan_stamps(1.0, 43.8), 0.1);
  std::printf("sweep motion error (0.1 s, max over 429 scans): %.4f m, %.5f deg\n", e.trans_m, e.rot_deg);
  EXPECT_LT(e.trans_m, 0.01);
  EXPECT_LT(e.rot_deg, 0.05);
  // The gyro bias is found (true: 0.004, -0.003, 0.005 rad/s in the IMU frame).
  const Eigen::Vector3d bg_error = m.report.final_state.gyro_bias_rad_s - Eigen::Vector3d(0.004, -0.003, 0.005);
  std::printf("gyro bias error %.5f %.5f %.5f rad/s\n", bg_error.x(), bg_error.y(), bg_error.z());
  EXPECT_LT(bg_error.norm(), 2e-3);
  // Consistent innovations: the normalised innovation squared per dof near 1
  // for the default noise settings (which are more pessimistic than the data).
  const double nis = m.report.wheel.nis_sum / m.report.wheel.dof_sum;
  std::printf("NIS per dof %.3f, updates %zu, rejected %zu\n", nis, m.report.wheel.updates, m.report.wheel.rejected);
  EXPECT_LT(nis, 2.0);
  EXPECT_EQ(m.report.wheel.rejected, 0u);
}

// Wheel at 50 Hz, offset from the IMU's clock ticks: interpolated to IMU stamps.
TEST(DeskewEkf, WheelAtOtherRateAndPhase) {
  const Vehicle car;
  const Rig rig;
  const Recording rec = record(car, rig, 0.0, 30.0, true, 0.0037, 50.0);
  const MotionResult m = estimate_motion(rec.imu, rec.wheel, rig.T_base_imu, rig.T_base_lidar, DeskewConfig{});
  const SweepError e = sweep_error(table_of(m.T_odom_lidar), car, rig, scan_stamps(1.0, 29.8), 0.1);
  EXPECT_LT(e.trans_m, 0.01);
  EXPECT_LT(e.rot_deg, 0.05);
  EXPECT_GT(m.report.wheel.updates, 1400u);
  EXPECT_LT(m.report.wheel.updates, 1510u);
}

// Started while moving: no static alignment, still within the numbers once
// the filter has settled (after 10 s).
TEST(DeskewEkf, StartWhileMoving) {
  const Vehicle car;
  const Rig rig;
  const Recording rec = record(car, rig, 8.0, 40.0);
  const MotionResult m = estimate_motion(rec.imu, rec.wheel, rig.T_base_imu, rig.T_base_lidar, DeskewConfig{});
  EXPECT_FALSE(m.report.still_at_start);
  EXPECT_FALSE(m.report.warnings.empty());
  const SweepError e = sweep_error(table_of(m.T_odom_lidar), car, rig, scan_stamps(18.0, 39.8), 0.1);
  EXPECT_LT(e.trans_m, 0.01);
  EXPECT_LT(e.rot_deg, 0.05);
}

// The tilt error of the motion against the truth: the angle between the
// LiDAR's true up and the estimated one, and its two components across the
// true up (roll-like about the LiDAR's x, pitch-like about y) [deg].
struct TiltError {
  double angle_deg, roll_deg, pitch_deg;
};
TiltError tilt_error(const Eigen::Isometry3d& T_odom_lidar, const Eigen::Isometry3d& T_site_lidar) {
  const Eigen::Vector3d u_true = T_site_lidar.linear().transpose() * Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d u_est = T_odom_lidar.linear().transpose() * Eigen::Vector3d::UnitZ();
  const Eigen::Vector3d axis = u_est.cross(u_true);
  const double angle = std::atan2(axis.norm(), u_est.dot(u_true));
  const Eigen::Vector3d e = axis.norm() > 0 ? Eigen::Vector3d(axis.normalized() * angle) : Eigen::Vector3d::Zero();
  const Eigen::Vector3d a_roll = (Eigen::Vector3d::UnitX() - u_true.x() * u_true).normalized();
  return {angle * kDeg, e.dot(a_roll) * kDeg, e.dot(u_true.cross(a_roll)) * kDeg};
}

// Issue 16: started at cruise speed (4 m/s, on the curves, 10 s into the
// drive), the EKF is levelled from the accelerometer minus the acceleration
// the wheel and gyro predict; within 10 s its tilt error is under 0.2°, and
// its σ covers the error: every roll and pitch error within 3σ, 95 % within 2σ.
TEST(DeskewEkf, CruiseStartLevelsWithinTenSecondsAndItsSigmaCoversTheError) {
  const Vehicle car;
  const Rig rig;
  const double t0 = 10.0;
  ASSERT_GT(car.state(t0).forward_m_s, 3.0);
  const Recording rec = record(car, rig, t0, 44.0, !std::getenv("DESKEW_NONOISE"));
  // The recording's gyro has no scale-factor or misalignment error: configured
  // as such (a tactical-grade datasheet's 1.5e-4). With the MEMS default
  // (0.01) the filter needs the turns to learn k and stays within 0.24° here.
  DeskewConfig config;
  config.gyro_axis_error_sigma = 2e-4;
  const MotionResult m = estimate_motion(rec.imu, rec.wheel, rig.T_base_imu, rig.T_base_lidar, config);
  EXPECT_FALSE(m.report.still_at_start);
  EXPECT_TRUE(m.report.moving_start);
  ASSERT_EQ(m.tilt_sigma_deg.size(), m.T_odom_lidar.size());
  double worst_after_10s = 0.0;
  size_t within_2sigma = 0, components = 0;
  for (size_t i = 0; i < m.T_odom_lidar.size(); i += 10) {
    const double t = m.T_odom_lidar[i].stamp;
    const TiltError e = tilt_error(m.T_odom_lidar[i].T, car.T_site_base(t) * rig.T_base_lidar);
    const double sigma = m.tilt_sigma_deg[i];
    if (t >= t0 + 10.0) worst_after_10s = std::max(worst_after_10s, e.angle_deg);
    for (double c : {e.roll_deg, e.pitch_deg}) {
      EXPECT_LE(std::abs(c), 3.0 * sigma) << "t " << t;
      within_2sigma += std::abs(c) <= 2.0 * sigma;
      ++components;
    }
  }
  EXPECT_LT(worst_after_10s, 0.2);
  EXPECT_GE(double(within_2sigma), 0.95 * double(components));
  // The first pose: levelled to within the σ it claims (not 2°, the old moving average's).
  const TiltError e0 = tilt_error(m.T_odom_lidar.front().T, car.T_site_base(t0) * rig.T_base_lidar);
  EXPECT_LE(e0.angle_deg, 2.0 * m.tilt_sigma_deg.front());
  EXPECT_LT(m.tilt_sigma_deg.front(), 1.0);
}

// A recording that starts at rest keeps the static alignment: roll, pitch and
// gyro bias from the window's mean specific force and rate, exactly as
// before issue 16 (the moving alignment and the vibration branch never run).
TEST(DeskewEkf, StartAtRestKeepsTheStaticAlignment) {
  const Vehicle car;
  const Rig rig;
  Recording rec = record(car, rig, 0.0, 8.0);
  for (auto& w : rec.wheel)
    if (car.state(w.t).forward_m_s == 0.0) w.v = 0.0;  // an encoder at rest reads 0
  const DeskewConfig config;
  const MotionResult m = estimate_motion(rec.imu, rec.wheel, rig.T_base_imu, rig.T_base_lidar, config);
  EXPECT_TRUE(m.report.still_at_start);
  EXPECT_FALSE(m.report.moving_start);
  // The window: the first init_window_s (the wheels turn only after 2 s).
  Eigen::Vector3d gyro = Eigen::Vector3d::Zero(), accel = Eigen::Vector3d::Zero();
  size_t n = 0;
  for (; n < rec.imu.size() && rec.imu[n].t <= rec.imu.front().t + config.init_window_s; ++n)
    gyro += rec.imu[n].gyro, accel += rec.imu[n].accel;
  gyro /= double(n);
  accel /= double(n);
  EXPECT_EQ(m.report.init_samples, n);
  EXPECT_NEAR(m.report.gravity_m_s2, accel.norm(), 1e-12);
  EXPECT_NEAR(m.report.roll_deg, std::atan2(accel.y(), accel.z()) * kDeg, 1e-9);
  EXPECT_NEAR(m.report.pitch_deg, std::atan2(-accel.x(), std::hypot(accel.y(), accel.z())) * kDeg, 1e-9);
  EXPECT_LT((m.report.gyro_bias_init_rad_s - gyro).norm(), 1e-12);
  EXPECT_NEAR(m.tilt_sigma_deg.front(), config.init_accel_bias_sigma_m_s2 / kGravity_m_s2 * kDeg, 0.01);
  // No adaptation needed: the configured noise is pessimistic for this IMU.
  EXPECT_EQ(m.report.noise_scale_max, 1.0);
}

// An IMU noisier than configured (white noise 10x the density deskew
// assumes): the running NIS makes the filter scale its noise up, within its
// bound, and say so; its NIS per dof is then near 1 again.
TEST(DeskewEkf, NoiseModelThatDoesNotFitIsScaledAndWarned) {
  const Vehicle car;
  const Rig rig;
  const Recording rec = record(car, rig, 0.0, 40.0);
  DeskewConfig config;
  config.gyro_noise_rad_s_sqrt_hz = 2e-5;     // the recording's: 2e-4
  config.accel_noise_m_s2_sqrt_hz = 2e-4;     // the recording's: 2e-3
  config.wheel_speed_sigma_m_s = 0.002;       // the recording's: 0.02
  config.nhc_sigma_m_s = 0.002;
  const MotionResult m = estimate_motion(rec.imu, rec.wheel, rig.T_base_imu, rig.T_base_lidar, config);
  EXPECT_GT(m.report.noise_scale_max, 10.0);
  EXPECT_LE(m.report.noise_scale_max, config.noise_scale_max);
  bool warned = false;
  for (const auto& w : m.report.warnings) warned |= w.find("noise model does not fit") != std::string::npos;
  EXPECT_TRUE(warned);
  EXPECT_LT(m.report.wheel.nis_sum / m.report.wheel.dof_sum, 3.0);
  // Without the adaptation the same settings are far off.
  config.noise_adapt_s = 0.0;
  const MotionResult fixed = estimate_motion(rec.imu, rec.wheel, rig.T_base_imu, rig.T_base_lidar, config);
  EXPECT_EQ(fixed.report.noise_scale_max, 1.0);
  EXPECT_GT(fixed.report.wheel.nis_sum / fixed.report.wheel.dof_sum + double(fixed.report.wheel.rejected), 10.0);
}

// Static alignment: the odom frame is levelled by gravity.
TEST(DeskewEkf, StaticAlignmentLevelsTheOdomFrame) {
  const Vehicle car;
  Rig rig;
  rig.T_base_imu = pose_rpy({0.3, 0.1, 0.5}, 3.0, -5.0, 40.0);
  const Recording rec = record(car, rig, 0.0, 1.5, false);
  const MotionResult m = estimate_motion(rec.imu, rec.wheel, rig.T_base_imu, rig.T_base_lidar, DeskewConfig{});
  // The base is level at rest: in odom, its z axis is up.
  const Eigen::Isometry3d T_odom_base = m.T_odom_lidar.back().T * rig.T_base_lidar.inverse();
  EXPECT_LT(std::acos(std::min(1.0, T_odom_base.linear().col(2).z())) * kDeg, 0.01);
  EXPECT_NEAR(m.report.gravity_m_s2, kGravity_m_s2, 1e-6);
  EXPECT_TRUE(m.report.still_at_start);
}

// A recording that starts 0.5 s before the vehicle moves: the wheel speed
// crosses still_speed_m_s only 0.3 s after the acceleration began, so a window
// judged by the speed alone would level gravity with the start's acceleration
// in it (0.8 deg here); ending it still_margin_s before keeps it level. The
// filter's tilt σ at rest is at least the accelerometer-bias prior over g.
TEST(DeskewEkf, StaticAlignmentStopsBeforeTheMotion) {
  const Vehicle car;
  const Rig rig;
  const Recording rec = record(car, rig, 1.5, 6.0, false);
  const DeskewConfig config;
  const MotionResult m = estimate_motion(rec.imu, rec.wheel, rig.T_base_imu, rig.T_base_lidar, config);
  EXPECT_TRUE(m.report.still_at_start);
  const Eigen::Isometry3d T_odom_base = m.T_odom_lidar.front().T * rig.T_base_lidar.inverse();
  EXPECT_LT(std::acos(std::min(1.0, T_odom_base.linear().col(2).z())) * kDeg, 0.1);
  ASSERT_EQ(m.tilt_sigma_deg.size(), m.T_odom_lidar.size());
  EXPECT_NEAR(m.tilt_sigma_deg.front(), config.init_accel_bias_sigma_m_s2 / kGravity_m_s2 * kDeg, 0.01);
}

// ---------------------------------------------------------------------------
// Deskewing a simulated scan (issue 4): the RMS point error left after
// compensation is at most a fifth of the uncompensated one and at most 1 cm,
// points at 20 m, fired over 0.1 s, the vehicle at ~5 m/s and turning.
TEST(DeskewScan, CompensatedScanErrorAtTwentyMetres) {
  const Vehicle car;
  const Rig rig;
  const Recording rec = record(car, rig, 0.0, 44.0);
  const MotionResult m = estimate_motion(rec.imu, rec.wheel, rig.T_base_imu, rig.T_base_lidar, DeskewConfig{});
  const Table est = table_of(m.T_odom_lidar);
  for (double stamp : {8.05, 14.33, 21.7, 30.02}) {  // turning at 4-6 m/s; 14.33 on the ramp
    const auto st = car.state(stamp);
    ASSERT_GT(st.forward_m_s, 3.0);
    gs::PointCloud scan;
    std::vector<Eigen::Vector3d> truth;  // in the LiDAR frame at the stamp
    const int firings = 1800, beams = 16;
    const Eigen::Isometry3d T_site_lidar_s = car.T_site_base(stamp) * rig.T_base_lidar;
    for (int k = 0; k < firings; ++k) {
      const double t = 0.1 * k / firings, az = 2.0 * kPi * k / firings;
      const Eigen::Isometry3d T_s_t = T_site_lidar_s.inverse() * car.T_site_base(stamp + t) * rig.T_base_lidar;
      for (int b = 0; b < beams; ++b) {
        const double el = (-15.0 + 2.0 * b) / kDeg;
        const Eigen::Vector3d p = 20.0 * Eigen::Vector3d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
        scan.xyz.push_back(p.cast<float>());
        scan.time_s.push_back(float(t));
        truth.push_back(T_s_t * p);
      }
    }
    const gs::PointCloud out = gs::compensate(scan, gs::SweepMotion::from_poses(est.t, est.T, stamp));
    double sq_raw = 0, sq_comp = 0;
    for (size_t i = 0; i < scan.size(); ++i) {
      sq_raw += (scan.xyz[i].cast<double>() - truth[i]).squaredNorm();
      sq_comp += (out.xyz[i].cast<double>() - truth[i]).squaredNorm();
    }
    const double rms_raw = std::sqrt(sq_raw / double(scan.size()));
    const double rms_comp = std::sqrt(sq_comp / double(scan.size()));
    std::printf("scan at %.2f s (%.1f m/s, yaw rate %.1f deg/s): RMS raw %.3f m, compensated %.4f m\n",
                stamp, st.forward_m_s, st.omega_base.z() * kDeg, rms_raw, rms_comp);
    EXPECT_LE(rms_comp, rms_raw / 5.0);
    EXPECT_LE(rms_comp, 0.01);
  }
}

TEST(DeskewMode, AutoChoosesFromTheSession) {
  gs::io::Session s;
  s.dir = "/x";
  EXPECT_EQ(resolve_mode("auto", s).mode, "cv");
  s.imu_csv = "/x/imu.csv";
  EXPECT_EQ(resolve_mode("auto", s).mode, "imu");
  s.meta.lidar.deskewed = true;
  EXPECT_EQ(resolve_mode("auto", s).mode, "off");
  EXPECT_EQ(resolve_mode("imu", s).mode, "imu");
  s.meta.lidar.deskewed = false;
  s.imu_csv.clear();
  s.wheel_csv = "/x/wheel.csv";
  EXPECT_EQ(resolve_mode("auto", s).mode, "imu");
  s.wheel_csv.clear();
  EXPECT_THROW(resolve_mode("imu", s), gs::InputError);
  EXPECT_EQ(resolve_mode("cv", s).mode, "cv");
  EXPECT_EQ(resolve_mode("off", s).mode, "off");

  gs::io::LidarModel lidar;
  lidar.point_time = true;
  EXPECT_EQ(point_time_source(lidar).source, "recorded");
  lidar.point_time = false;
  EXPECT_EQ(point_time_source(lidar).source, "azimuth");
  lidar.type = "other";
  EXPECT_EQ(point_time_source(lidar).source, "none");
}

TEST(DeskewConfigTest, RejectsNonPositiveNoise) {
  DeskewConfig c;
  EXPECT_NO_THROW(c.validate());
  c.wheel_speed_sigma_m_s = 0.0;
  EXPECT_THROW(c.validate(), gs::ConfigError);
}

// ---------------------------------------------------------------------------
// The binary on a small session: the box room with IMU and wheel data added.
namespace {

fs::path session_with_sensors(const TempDir& dir, const Recording& rec) {
  const fs::path s = gs::testing::write_box_session(dir / "session", 8);
  gs::io::SessionMeta meta = gs::io::read_session_meta(s / "session.yaml");
  meta.has_imu = true;
  meta.imu_rate_hz = 100;
  meta.has_wheel = true;
  meta.wheel_rate_hz = 100;
  meta.T_base_imu = Rig().T_base_imu;
  gs::io::write_session_meta(s / "session.yaml", meta);
  gs::io::write_imu(s / "imu.csv", rec.imu);
  gs::io::write_wheel(s / "wheel.csv", rec.wheel);
  return s;
}

std::string stage(const fs::path& session, const fs::path& work, const std::string& extra = "") {
  return gs::testing::bin("deskew").string() + " --session " + session.string() + " --work " +
         work.string() + " --log-level warn " + extra + " 2>&1";
}

// The box session's scans are at 10.0 .. 10.7 s: the vehicle's clock shifted
// so it drives (from 8 s on) through them.
Recording box_recording() { return record(Vehicle(6.0), Rig(), 6.0, 12.0); }

}  // namespace

TEST(DeskewStage, WritesMotionAndValidReports) {
  TempDir dir;
  const fs::path s = session_with_sensors(dir, box_recording());
  const auto r = gs::testing::run(stage(s, dir / "work"));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const fs::path out = dir / "work" / "deskew";
  const auto motion = gs::io::read_tum(out / "motion.tum");
  EXPECT_EQ(motion.size(), 601u);
  const auto doc = gs::io::read_artifact(out / "deskew.json", "groundslam.deskew", 1);
  EXPECT_EQ(gs::testing::schema_errors(doc, "deskew.schema.json"), "");
  EXPECT_EQ(doc["mode"], "imu");
  EXPECT_EQ(doc["estimator"], "ekf");
  EXPECT_EQ(doc["coverage"]["scans_not_covered"], 0);
  EXPECT_EQ(doc["point_time"]["source"], "recorded");
  const auto qa = nlohmann::json::parse(gs::read_file(out / "qa.json"));
  EXPECT_EQ(gs::testing::schema_errors(qa, "qa.schema.json"), "");
  EXPECT_EQ(qa["quality"]["mode"], "imu");
  bool has_imu_input = false;
  for (const auto& in : qa["inputs"]) has_imu_input |= in["role"] == "imu";
  EXPECT_TRUE(has_imu_input);
}

TEST(DeskewStage, CvAndOffWriteNoMotion) {
  TempDir dir;
  const fs::path s = session_with_sensors(dir, box_recording());
  ASSERT_EQ(gs::testing::run(stage(s, dir / "work")).exit_code, 0);
  ASSERT_TRUE(fs::exists(dir / "work" / "deskew" / "motion.tum"));
  for (const char* mode : {"cv", "off"}) {
    const auto r = gs::testing::run(stage(s, dir / "work", std::string("--set deskew.mode=") + mode));
    ASSERT_EQ(r.exit_code, 0) << r.out;
    EXPECT_FALSE(fs::exists(dir / "work" / "deskew" / "motion.tum")) << mode;  // the imu run's is gone
    const auto doc = gs::io::read_artifact(dir / "work" / "deskew" / "deskew.json", "groundslam.deskew", 1);
    EXPECT_EQ(gs::testing::schema_errors(doc, "deskew.schema.json"), "");
    EXPECT_EQ(doc["mode"], mode);
    EXPECT_TRUE(doc["motion_file"].is_null());
    EXPECT_NE(doc["compensation"].get<std::string>().find(std::string(mode) == "cv" ? "constant-velocity" : "none"),
              std::string::npos);
  }
}

TEST(DeskewStage, AutoWithoutSensorsIsCv) {
  TempDir dir;
  const fs::path s = gs::testing::write_box_session(dir / "session", 3);
  const auto r = gs::testing::run(stage(s, dir / "work"));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const auto doc = gs::io::read_artifact(dir / "work" / "deskew" / "deskew.json", "groundslam.deskew", 1);
  EXPECT_EQ(doc["mode"], "cv");
  EXPECT_EQ(gs::testing::schema_errors(doc, "deskew.schema.json"), "");
  // imu asked for without sensors: bad input (exit 3), naming session.yaml.
  const auto bad = gs::testing::run(stage(s, dir / "work", "--set deskew.mode=imu"));
  EXPECT_EQ(bad.exit_code, 3) << bad.out;
  EXPECT_NE(bad.out.find("session.yaml"), std::string::npos) << bad.out;
  // An unknown key is a config error (exit 2).
  EXPECT_EQ(gs::testing::run(stage(s, dir / "work", "--set deskew.mdoe=imu")).exit_code, 2);
}

TEST(DeskewStage, BadImuIsExitThreeNamingTheFile) {
  const Recording rec = box_recording();
  struct Case {
    const char* what;
    std::string line;
  };
  for (const Case& c : {Case{"stamp not increasing", "7.005,0,0,0,0,0,9.8"},
                        Case{"NaN", "nan"}}) {
    TempDir dir;
    const fs::path s = session_with_sensors(dir, rec);
    // Rewrite line 300 of imu.csv.
    std::vector<std::string> lines;
    {
      std::ifstream in(s / "imu.csv");
      for (std::string l; std::getline(in, l);) lines.push_back(l);
    }
    ASSERT_GT(lines.size(), 400u);
    if (c.line == "nan") {
      lines[300] = lines[300].substr(0, lines[300].rfind(',')) + ",nan";
    } else {
      lines[300] = c.line;
    }
    {
      std::ofstream out(s / "imu.csv");
      for (const auto& l : lines) out << l << "\n";
    }
    const auto r = gs::testing::run(stage(s, dir / "work"));
    EXPECT_EQ(r.exit_code, 3) << c.what << ": " << r.out;
    EXPECT_NE(r.out.find("imu.csv"), std::string::npos) << c.what << ": " << r.out;
    EXPECT_FALSE(fs::exists(dir / "work" / "deskew" / "qa.json"));
    EXPECT_FALSE(fs::exists(dir / "work" / "deskew" / "motion.tum"));
  }
}
