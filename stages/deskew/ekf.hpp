// Error-state EKF on SO(3) fusing IMU and wheel odometry at their rate: the
// paper's pre-processing module, §IV-A ("IMU and wheel encoder measurements
// are fused using the Extended Kalman Filter (EKF) methods to provide
// high-frequency motion estimation result").
//
// Frames: odom is gravity-aligned (z up), fixed at the IMU's position and
// heading at initialisation; imu is the IMU's frame; base is the vehicle
// frame (x forward, z up) under the rear axle.
//
// Nominal state x: R_odom_imu, p_odom_imu [m], v_odom_imu [m/s] (velocity of
// the IMU's origin in odom), gyro bias b_g [rad/s], accel bias b_a [m/s²],
// and the gyro's axis error k about the vehicle's turn axis u (the base's up
// in the IMU frame): a MEMS gyro reads ω_m = ω + b_g + k (uᵀω), k being the
// column of its scale-factor and misalignment matrix along u. A ground
// vehicle turns about u, so this column is what turns rate into error: 0.5°
// of misalignment tilts the attitude by 0.5° · (angle turned), 1.6° per half
// turn, which a bias cannot absorb (issue 16: the yaw-rate bias came out
// −0.020 rad/s for a true 0.002).
// Error state δx ∈ R¹⁸ = [δθ, δp, δv, δb_g, δb_a, δk], with the project's right
// perturbation on the rotation: R = R̂ · Exp(δθ); the others add.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace gs::deskew {

constexpr int kErrDim = 18;  // size of δx
using ErrVector = Eigen::Matrix<double, kErrDim, 1>;
using ErrMatrix = Eigen::Matrix<double, kErrDim, kErrDim>;
using Matrix3xErr = Eigen::Matrix<double, 3, kErrDim>;

// Indices of the blocks of δx.
constexpr int kTheta = 0, kPos = 3, kVel = 6, kBg = 9, kBa = 12, kKg = 15;

constexpr double kGravity_m_s2 = 9.80665;

struct NominalState {
  Eigen::Matrix3d R_odom_imu = Eigen::Matrix3d::Identity();
  Eigen::Vector3d p_odom_imu = Eigen::Vector3d::Zero();  // [m]
  Eigen::Vector3d v_odom_imu = Eigen::Vector3d::Zero();  // [m/s]
  Eigen::Vector3d gyro_bias_rad_s = Eigen::Vector3d::Zero();
  Eigen::Vector3d accel_bias_m_s2 = Eigen::Vector3d::Zero();
  Eigen::Vector3d gyro_axis_error = Eigen::Vector3d::Zero();  // k [rad/s per rad/s]
  // The true rate from a measured one: ω = ω_m − b_g − k (uᵀω_m) (first order in k).
  Eigen::Vector3d rate(const Eigen::Vector3d& gyro_rad_s, const Eigen::Vector3d& turn_axis_imu) const;
  Eigen::Isometry3d T_odom_imu() const;
};

// x ⊞ δx (right perturbation on R) and its inverse: y ⊟ x = δx with x ⊞ δx = y.
NominalState boxplus(const NominalState& x, const ErrVector& dx);
ErrVector boxminus(const NominalState& y, const NominalState& x);

// One IMU interval [t_a, t_b]: the two samples' mean (trapezoid) is held over it.
struct ImuInterval {
  Eigen::Vector3d gyro_rad_s = Eigen::Vector3d::Zero();   // mean measured rate, IMU frame
  Eigen::Vector3d accel_m_s2 = Eigen::Vector3d::Zero();   // mean specific force, IMU frame
  double dt_s = 0.0;
  Eigen::Vector3d turn_axis_imu = Eigen::Vector3d::UnitZ();  // u: the base's up in the IMU frame
};

// Strapdown mechanisation over one interval, with ω = ω_m − b_g − k (uᵀω_m), a = a_m − b_a,
// g = (0, 0, −9.80665) in odom, R_half = Exp(ω dt / 2) (rotation at mid-interval):
//   R' = R Exp(ω dt)
//   v' = v + (R R_half a + g) dt
//   p' = p + v dt + ½ (R R_half a + g) dt²
// Biases are constant (random walks in the covariance only).
NominalState propagate(const NominalState& x, const ImuInterval& imu);

// F = ∂δx'/∂δx of propagate() at x (analytic; checked numerically in the tests):
//   δθ' = Exp(ω dt)ᵀ δθ − Jr(ω dt) dt δb_g
//   δv' = δv − R R_half [a]× R_halfᵀ dt δθ + R R_half [a]× Jr(ω dt/2) (dt/2) dt δb_g − R R_half dt δb_a
//   δp' = δp + dt δv + (dt/2) · (the δv' terms other than δv)
ErrMatrix propagation_jacobian(const NominalState& x, const ImuInterval& imu);

// The velocity of the base frame's origin, expressed in the base frame, from
// the state and the measured gyro rate (rigid body, lever arm r = p_imu_base,
// the base origin in the IMU frame):
//   v_base = R_base_imu (R_odom_imuᵀ v + ω × r),  ω = x.rate(ω_m, u), u = R_base_imuᵀ e_z.
// A ground vehicle's wheels measure v_base.x; the non-holonomic constraint
// says v_base.y ≈ 0 (no side slip) and v_base.z ≈ 0 (stays on the ground).
Eigen::Vector3d base_velocity(const NominalState& x, const Eigen::Vector3d& gyro_rad_s,
                              const Eigen::Isometry3d& T_base_imu);
// H = ∂v_base/∂δx:
//   ∂/∂δθ   = R_base_imu [R_odom_imuᵀ v]×
//   ∂/∂δv   = R_base_imu R_odom_imuᵀ
//   ∂/∂δb_g = R_base_imu [r]×
Matrix3xErr base_velocity_jacobian(const NominalState& x, const Eigen::Vector3d& gyro_rad_s,
                                   const Eigen::Isometry3d& T_base_imu);

struct EkfNoise {
  double gyro_noise_rad_s_sqrt_hz = 1e-3;      // gyro white noise density
  double accel_noise_m_s2_sqrt_hz = 1e-2;      // accelerometer white noise density
  double gyro_bias_walk_rad_s2_sqrt_hz = 1e-4; // gyro bias random walk
  double accel_bias_walk_m_s3_sqrt_hz = 1e-3;  // accelerometer bias random walk
};

// Innovation statistics of one kind of measurement.
struct InnovationStats {
  size_t updates = 0;                    // accepted
  size_t rejected = 0;                   // failed the χ² gate
  double nis_sum = 0.0;                  // Σ yᵀ S⁻¹ y over accepted updates
  double dof_sum = 0.0;                  // Σ rows of the accepted updates (E[NIS] = dof)
  Eigen::Vector3d n = Eigen::Vector3d::Zero();       // accepted updates per component
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();     // Σ y (per component)
  Eigen::Vector3d sum_sq = Eigen::Vector3d::Zero();  // Σ y²
};

class Ekf {
 public:
  Ekf(const NominalState& x0, const ErrMatrix& P0, const EkfNoise& noise);

  // Predicts over one IMU interval: x ← propagate(x), P ← F P Fᵀ + s·Q, s
  // the noise scale (set_noise_scale).
  void predict(const ImuInterval& imu);
  // Multiplies the process noise Q (and, in the caller, the measurement
  // noise) by s: the adaptation to an IMU noisier than configured.
  void set_noise_scale(double s) { noise_scale_ = s; }
  double noise_scale() const { return noise_scale_; }

  // Update with the measured base velocity components `rows` of v_base (0 =
  // forward, 1 = lateral, 2 = vertical), measured values `z` and 1σ `sigma`.
  // Rejected (state untouched) when yᵀS⁻¹y exceeds `gate_chi2` (0: no gate).
  // Returns whether it was accepted; `nis_out` (when given) receives yᵀS⁻¹y
  // whether accepted or not.
  bool update_base_velocity(const Eigen::Vector3d& gyro_rad_s, const Eigen::Isometry3d& T_base_imu,
                            const Eigen::Vector3d& z, const Eigen::Vector3d& sigma, int first_row,
                            int rows, double gate_chi2, InnovationStats& stats, double* nis_out = nullptr);

  // Holds each component of the gyro axis error within ±bound after every
  // update (a projection onto the physically possible states; 0: none).
  void set_axis_error_bound(double bound) { axis_error_bound_ = bound; }
  size_t axis_error_clamped() const { return axis_error_clamped_; }

  const NominalState& state() const { return x_; }
  const ErrMatrix& covariance() const { return P_; }

 private:
  NominalState x_;
  ErrMatrix P_;
  EkfNoise noise_;
  double noise_scale_ = 1.0;
  double axis_error_bound_ = 0.0;
  size_t axis_error_clamped_ = 0;
};

}  // namespace gs::deskew
