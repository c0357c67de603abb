#include "stages/deskew/ekf.hpp"

#include <cassert>

#include "pipeline/geometry.hpp"

namespace gs::deskew {

namespace {
const Eigen::Vector3d kGravity_odom(0.0, 0.0, -kGravity_m_s2);
}

Eigen::Isometry3d NominalState::T_odom_imu() const {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = R_odom_imu;
  T.translation() = p_odom_imu;
  return T;
}

Eigen::Vector3d NominalState::rate(const Eigen::Vector3d& gyro_rad_s, const Eigen::Vector3d& turn_axis_imu) const {
  return gyro_rad_s - gyro_bias_rad_s - gyro_axis_error * turn_axis_imu.dot(gyro_rad_s);
}

NominalState boxplus(const NominalState& x, const ErrVector& dx) {
  NominalState y = x;
  y.R_odom_imu = x.R_odom_imu * so3_exp(dx.segment<3>(kTheta));
  y.p_odom_imu += dx.segment<3>(kPos);
  y.v_odom_imu += dx.segment<3>(kVel);
  y.gyro_bias_rad_s += dx.segment<3>(kBg);
  y.accel_bias_m_s2 += dx.segment<3>(kBa);
  y.gyro_axis_error += dx.segment<3>(kKg);
  return y;
}

ErrVector boxminus(const NominalState& y, const NominalState& x) {
  ErrVector dx;
  dx.segment<3>(kTheta) = so3_log(x.R_odom_imu.transpose() * y.R_odom_imu);
  dx.segment<3>(kPos) = y.p_odom_imu - x.p_odom_imu;
  dx.segment<3>(kVel) = y.v_odom_imu - x.v_odom_imu;
  dx.segment<3>(kBg) = y.gyro_bias_rad_s - x.gyro_bias_rad_s;
  dx.segment<3>(kBa) = y.accel_bias_m_s2 - x.accel_bias_m_s2;
  dx.segment<3>(kKg) = y.gyro_axis_error - x.gyro_axis_error;
  return dx;
}

NominalState propagate(const NominalState& x, const ImuInterval& imu) {
  const double dt = imu.dt_s;
  const Eigen::Vector3d omega = x.rate(imu.gyro_rad_s, imu.turn_axis_imu);
  const Eigen::Vector3d a_imu = imu.accel_m_s2 - x.accel_bias_m_s2;
  // Specific force rotated with the mid-interval attitude (second order in ω dt).
  const Eigen::Vector3d a_odom = x.R_odom_imu * so3_exp(0.5 * dt * omega) * a_imu + kGravity_odom;
  NominalState y = x;
  y.R_odom_imu = x.R_odom_imu * so3_exp(dt * omega);
  y.p_odom_imu = x.p_odom_imu + dt * x.v_odom_imu + 0.5 * dt * dt * a_odom;
  y.v_odom_imu = x.v_odom_imu + dt * a_odom;
  return y;
}

ErrMatrix propagation_jacobian(const NominalState& x, const ImuInterval& imu) {
  const double dt = imu.dt_s;
  const Eigen::Vector3d omega = x.rate(imu.gyro_rad_s, imu.turn_axis_imu);
  const Eigen::Vector3d a_imu = imu.accel_m_s2 - x.accel_bias_m_s2;
  const Eigen::Matrix3d R_half = so3_exp(0.5 * dt * omega);
  const Eigen::Matrix3d R_mid = x.R_odom_imu * R_half;
  const Eigen::Matrix3d I = Eigen::Matrix3d::Identity();

  // ∂(R_mid a)/∂· per unit dt of velocity change: R Exp(δθ) R_half a =
  // R_mid Exp(R_halfᵀ δθ) a ≈ R_mid a − R_mid [a]× R_halfᵀ δθ; the bias enters
  // through Exp(½(ω − δb_g) dt) ≈ R_half Exp(−Jr(½ω dt) ½dt δb_g).
  const Eigen::Matrix3d dA_dtheta = -R_mid * hat(a_imu) * R_half.transpose();
  const Eigen::Matrix3d dA_dbg = R_mid * hat(a_imu) * so3_right_jacobian(0.5 * dt * omega) * (0.5 * dt);
  const Eigen::Matrix3d dA_dba = -R_mid;

  ErrMatrix F = ErrMatrix::Identity();
  F.block<3, 3>(kTheta, kTheta) = so3_exp(dt * omega).transpose();
  F.block<3, 3>(kTheta, kBg) = -so3_right_jacobian(dt * omega) * dt;

  F.block<3, 3>(kVel, kTheta) = dt * dA_dtheta;
  F.block<3, 3>(kVel, kBg) = dt * dA_dbg;
  F.block<3, 3>(kVel, kBa) = dt * dA_dba;

  F.block<3, 3>(kPos, kVel) = dt * I;
  F.block<3, 3>(kPos, kTheta) = 0.5 * dt * dt * dA_dtheta;
  F.block<3, 3>(kPos, kBg) = 0.5 * dt * dt * dA_dbg;
  F.block<3, 3>(kPos, kBa) = 0.5 * dt * dt * dA_dba;
  // k enters as b_g does, scaled by the rate about the turn axis.
  const double turn_rate = imu.turn_axis_imu.dot(imu.gyro_rad_s);
  for (int row : {kTheta, kVel, kPos}) F.block<3, 3>(row, kKg) = turn_rate * F.block<3, 3>(row, kBg);
  return F;
}

Eigen::Vector3d base_velocity(const NominalState& x, const Eigen::Vector3d& gyro_rad_s,
                              const Eigen::Isometry3d& T_base_imu) {
  const Eigen::Vector3d r_imu_base = T_base_imu.inverse().translation();  // base origin, IMU frame
  const Eigen::Vector3d omega = x.rate(gyro_rad_s, T_base_imu.linear().row(2).transpose());
  return T_base_imu.linear() *
         (x.R_odom_imu.transpose() * x.v_odom_imu + omega.cross(r_imu_base));
}

Matrix3xErr base_velocity_jacobian(const NominalState& x, const Eigen::Vector3d& gyro_rad_s,
                                   const Eigen::Isometry3d& T_base_imu) {
  const Eigen::Matrix3d R_base_imu = T_base_imu.linear();
  const Eigen::Vector3d r_imu_base = T_base_imu.inverse().translation();
  Matrix3xErr H = Matrix3xErr::Zero();
  // (R Exp(δθ))ᵀ v ≈ Rᵀv − [δθ]× Rᵀv = Rᵀv + [Rᵀv]× δθ
  H.block<3, 3>(0, kTheta) = R_base_imu * hat(x.R_odom_imu.transpose() * x.v_odom_imu);
  H.block<3, 3>(0, kVel) = R_base_imu * x.R_odom_imu.transpose();
  // (ω_m − b_g) × r = −[r]× (ω_m − b_g): ∂/∂b_g = [r]×
  H.block<3, 3>(0, kBg) = R_base_imu * hat(r_imu_base);
  H.block<3, 3>(0, kKg) = R_base_imu.row(2).dot(gyro_rad_s) * H.block<3, 3>(0, kBg);
  return H;
}

Ekf::Ekf(const NominalState& x0, const ErrMatrix& P0, const EkfNoise& noise)
    : x_(x0), P_(P0), noise_(noise) {}

void Ekf::predict(const ImuInterval& imu) {
  const double dt = imu.dt_s;
  assert(dt > 0.0);
  const ErrMatrix F = propagation_jacobian(x_, imu);
  // Discrete process noise: white noise densities σ² integrated over dt enter
  // the rotation and velocity; bias random walks the biases (the position
  // term ¼σ_a²dt³ is negligible at 100 Hz and left out).
  ErrMatrix Q = ErrMatrix::Zero();
  const auto sq = [](double s) { return s * s; };
  Q.block<3, 3>(kTheta, kTheta).diagonal().setConstant(sq(noise_.gyro_noise_rad_s_sqrt_hz) * dt);
  Q.block<3, 3>(kVel, kVel).diagonal().setConstant(sq(noise_.accel_noise_m_s2_sqrt_hz) * dt);
  Q.block<3, 3>(kBg, kBg).diagonal().setConstant(sq(noise_.gyro_bias_walk_rad_s2_sqrt_hz) * dt);
  Q.block<3, 3>(kBa, kBa).diagonal().setConstant(sq(noise_.accel_bias_walk_m_s3_sqrt_hz) * dt);
  // k is a constant of the sensor (no walk).
  x_ = propagate(x_, imu);
  P_ = F * P_ * F.transpose() + noise_scale_ * Q;
  P_ = 0.5 * (P_ + P_.transpose());
}

bool Ekf::update_base_velocity(const Eigen::Vector3d& gyro_rad_s, const Eigen::Isometry3d& T_base_imu,
                               const Eigen::Vector3d& z, const Eigen::Vector3d& sigma, int first_row,
                               int rows, double gate_chi2, InnovationStats& stats, double* nis_out) {
  assert(first_row >= 0 && rows >= 1 && first_row + rows <= 3);
  const Eigen::Vector3d h = base_velocity(x_, gyro_rad_s, T_base_imu);
  const Matrix3xErr H3 = base_velocity_jacobian(x_, gyro_rad_s, T_base_imu);
  const Eigen::MatrixXd H = H3.middleRows(first_row, rows);
  const Eigen::VectorXd y = (z - h).segment(first_row, rows);
  Eigen::MatrixXd Rm = Eigen::MatrixXd::Zero(rows, rows);
  for (int i = 0; i < rows; ++i) Rm(i, i) = sigma(first_row + i) * sigma(first_row + i);
  const Eigen::MatrixXd S = H * P_ * H.transpose() + Rm;
  const Eigen::LDLT<Eigen::MatrixXd> S_ldlt(S);
  const double nis = y.dot(S_ldlt.solve(y));
  if (nis_out) *nis_out = nis;
  if (gate_chi2 > 0.0 && nis > gate_chi2) {
    ++stats.rejected;
    return false;
  }
  const Eigen::MatrixXd K = P_ * H.transpose() * S_ldlt.solve(Eigen::MatrixXd::Identity(rows, rows));
  const ErrVector dx = K * y;
  x_ = boxplus(x_, dx);
  if (axis_error_bound_ > 0 && x_.gyro_axis_error.cwiseAbs().maxCoeff() > axis_error_bound_) {
    x_.gyro_axis_error = x_.gyro_axis_error.cwiseMax(-axis_error_bound_).cwiseMin(axis_error_bound_);
    ++axis_error_clamped_;
  }
  // Joseph form keeps P symmetric and positive. (The reset Jacobian of the
  // right perturbation, I − ½[δθ]×, is ≈ I for the small corrections here.)
  const ErrMatrix IKH = ErrMatrix::Identity() - K * H;
  P_ = IKH * P_ * IKH.transpose() + K * Rm * K.transpose();
  P_ = 0.5 * (P_ + P_.transpose());
  ++stats.updates;
  stats.nis_sum += nis;
  stats.dof_sum += rows;
  for (int i = 0; i < rows; ++i) {
    stats.n(first_row + i) += 1.0;
    stats.sum(first_row + i) += y(i);
    stats.sum_sq(first_row + i) += y(i) * y(i);
  }
  return true;
}

}  // namespace gs::deskew
