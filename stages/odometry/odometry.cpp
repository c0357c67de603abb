// The odometry's building blocks: the config's check, the prediction's
// covariance and tilt fusion, the prediction gate (PredictionScale,
// judge_prediction), the constant-velocity twist (TwistSmoother), the NEES.
// The per-scan loop, run_odometry(), is in odometry_run.cpp.
#include "stages/odometry/odometry.hpp"

#include <algorithm>
#include <cmath>
#include <numeric>

#include <Eigen/Dense>

#include "pipeline/errors.hpp"

namespace gs::odometry {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;

}  // namespace

void fuse_prediction_tilt(const Eigen::Isometry3d& T_pred, double sigma_rad, Eigen::Isometry3d* T_est, Matrix6d* cov) {
  const Vector6d d = se3_log(T_pred.inverse() * *T_est);
  const Matrix6d info_est = cov->inverse();
  Matrix6d info = info_est;
  info(0, 0) += 1.0 / (sigma_rad * sigma_rad);
  info(1, 1) += 1.0 / (sigma_rad * sigma_rad);
  const Matrix6d fused = info.inverse();
  *T_est = T_pred * se3_exp(fused * info_est * d);
  *cov = 0.5 * (fused + fused.transpose());
}

bool fuse_open_directions(const Eigen::Isometry3d& T_pred, double sigma_m, const Matrix6d& cov,
                          Eigen::Isometry3d* T_est) {
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(cov.bottomRightCorner<3, 3>());
  const Eigen::Vector3d delta = T_est->translation() - T_pred.translation();
  Eigen::Vector3d t = T_est->translation();
  bool fused = false;
  for (int i = 0; i < 3; ++i) {
    const double lambda = eig.eigenvalues()[i];
    if (!(lambda > sigma_m * sigma_m)) continue;
    const Eigen::Vector3d v = eig.eigenvectors().col(i);
    t -= v * v.dot(delta) * lambda / (lambda + sigma_m * sigma_m);
    fused = true;
  }
  if (fused) T_est->translation() = t;
  return fused;
}

Matrix6d failure_covariance(const OdometryConfig& c, bool deskew_prediction, double gap) {
  Vector6d var;
  const double sr = (deskew_prediction ? c.failure_sigma_deskew_rotation_deg : c.failure_sigma_rotation_deg) * kDeg;
  const double st = deskew_prediction ? c.failure_sigma_deskew_translation_m : c.failure_sigma_translation_m;
  var << sr * sr, sr * sr, sr * sr, st * st, st * st, st * st;
  // Deskew's error grows with the time it integrates over: after dropped
  // scans (a gap of 1.5 periods or more; jitter below that is not a gap).
  const double s = deskew_prediction && gap >= 1.5 ? gap : 1.0;
  return (s * s * var).asDiagonal();
}

void OdometryConfig::validate() const {
  auto positive = [](double v, const char* key) {
    if (!(v > 0)) throw ConfigError(std::string("odometry.") + key + " must be > 0");
  };
  positive(max_range_m, "max_range_m");
  positive(icp_voxel_m, "icp_voxel_m");
  positive(failure_sigma_translation_m, "failure_sigma_translation_m");
  positive(failure_sigma_rotation_deg, "failure_sigma_rotation_deg");
  positive(failure_sigma_deskew_translation_m, "failure_sigma_deskew_translation_m");
  positive(failure_sigma_deskew_rotation_deg, "failure_sigma_deskew_rotation_deg");
  if (!(prediction_gate_chi2 >= 0)) throw ConfigError("odometry.prediction_gate_chi2 must be >= 0");
  if (prediction_gate_window < 0) throw ConfigError("odometry.prediction_gate_window must be >= 0");
  positive(icp.max_correspondence_distance_m, "icp.max_correspondence_distance_m");
  positive(icp.normal_radius_m, "icp.normal_radius_m");
  if (!(icp.settled_factor >= 1)) throw ConfigError("odometry.icp.settled_factor must be >= 1");
  sliding_map.validate("odometry.sliding_map");
  positive(covariance.scale, "covariance.scale");
  if (!(min_range_m >= 0 && min_range_m < max_range_m))
    throw ConfigError("odometry.min_range_m must be in [0, max_range_m)");
  if (icp.max_iterations < 1) throw ConfigError("odometry.icp.max_iterations must be >= 1");
  if (!(cv_prediction_sigma_m >= 0)) throw ConfigError("odometry.cv_prediction_sigma_m must be >= 0");
  if (cv_smoothing_window < 0) throw ConfigError("odometry.cv_smoothing_window must be >= 0");
  if (!(max_failed_share >= 0 && max_failed_share <= 1))
    throw ConfigError("odometry.max_failed_share must be in [0, 1]");
}

void PredictionScale::add(double d2) {
  if (window_ <= 0 || !std::isfinite(d2)) return;
  if (recent_.size() < size_t(window_)) {
    recent_.push_back(d2);
  } else {
    recent_[next_] = d2;
    next_ = (next_ + 1) % recent_.size();
  }
}

double PredictionScale::quantile90() const {
  if (recent_.size() < 10) return 0.0;
  std::vector<double> v = recent_;
  const size_t q = size_t(0.9 * double(v.size() - 1) + 0.5);
  std::nth_element(v.begin(), v.begin() + long(q), v.end());
  return v[q];
}

double PredictionScale::scale() const {
  constexpr double kChi2Q90Dof6 = 10.645;  // 90 % quantile of chi-square with 6 dof
  return recent_.size() < 10 ? 1.0 : std::max(1.0, quantile90() / kChi2Q90Dof6);
}

GateVerdict judge_prediction(double d2_icp_prediction, double d2_icp_history, double d2_prediction_history,
                             double threshold) {
  if (d2_icp_prediction <= threshold) return GateVerdict::agree;
  // The ICP agrees with its history and the prediction with neither: the prediction is off.
  if (d2_icp_history <= threshold && d2_prediction_history > threshold) return GateVerdict::prediction_off;
  return GateVerdict::icp_off;
}

// The variogram of the local-level model: the lag-l differences of the
// measured twists have variance l·q + 2r, so lags 1 and L give
// q = (V_L - V_1) / (L - 1) and r = (L·V_1 - V_L) / (2 (L - 1)). (Lag 1's
// covariance alone, -r, leaves q the small difference of two noisy
// variances: on a pure shake its gain wandered up to 0.7.)
Vector6d TwistSmoother::gain() const {
  Vector6d K = Vector6d::Ones();
  if (window_ <= 0 || measured_.size() < 11) return K;
  const size_t L = std::max<size_t>(2, std::min<size_t>(10, measured_.size() / 5));
  auto variance = [&](size_t lag, int a) {
    double mean = 0, sq = 0;
    const double n = double(measured_.size() - lag);
    for (size_t i = lag; i < measured_.size(); ++i) mean += (measured_[i][a] - measured_[i - lag][a]) / n;
    for (size_t i = lag; i < measured_.size(); ++i) {
      const double e = measured_[i][a] - measured_[i - lag][a] - mean;
      sq += e * e / n;
    }
    return sq;
  };
  // Noise is only taken for noise where it shows: the differences' lag-1
  // autocorrelation (-r / V_1 in the model) below -2/sqrt(n), twice its
  // standard error when there is none. Otherwise a twist that wanders (a car
  // in and out of turns) reads a chance r > 0 off the variogram and lags
  // (gain 0.4 for a gain of 0.99). The gain never falls below 2 / (window
  // + 1), an exponential average as long as the window.
  const double n1 = double(measured_.size() - 1), K_min = 2.0 / double(window_ + 1);
  for (int a = 0; a < 6; ++a) {
    const double v1 = variance(1, a), vL = variance(L, a);
    if (!(v1 > 1e-12)) continue;  // no noise at all (rad²/s², m²/s²): the increments as they are
    double mean = 0, cov1 = 0;
    for (size_t i = 1; i < measured_.size(); ++i) mean += (measured_[i][a] - measured_[i - 1][a]) / n1;
    for (size_t i = 2; i < measured_.size(); ++i)
      cov1 += (measured_[i][a] - measured_[i - 1][a] - mean) * (measured_[i - 1][a] - measured_[i - 2][a] - mean) / (n1 - 1);
    if (!(cov1 / v1 < -2.0 / std::sqrt(n1))) continue;
    const double q = std::max(0.0, (vL - v1) / double(L - 1));
    const double r = std::max(0.0, (double(L) * v1 - vL) / (2.0 * double(L - 1)));
    if (!(r > 0)) continue;
    const double P = 0.5 * (q + std::sqrt(q * q + 4 * q * r));
    K[a] = std::max(K_min, P / (P + r));
  }
  return K;
}

Vector6d TwistSmoother::peek(const Vector6d& m) const {
  if (window_ <= 0 || measured_.empty()) return m;
  const Vector6d K = gain();
  Vector6d out = m;  // gain 1: m itself, bit for bit (the odometry's outcome is sensitive to the last digit)
  for (int a = 0; a < 6; ++a)
    if (K[a] < 1) out[a] = estimate_[a] + K[a] * (m[a] - estimate_[a]);
  return out;
}

Vector6d TwistSmoother::update(const Vector6d& m) {
  if (window_ <= 0) return estimate_ = m;
  estimate_ = peek(m);
  measured_.push_back(m);
  if (measured_.size() > size_t(window_) + 1) measured_.pop_front();
  return estimate_;
}

NeesStats relative_nees(const std::vector<Edge>& edges, const io::Trajectory& truth) {
  NeesStats s;
  if (truth.empty()) return s;
  std::vector<double> nees;
  for (const Edge& e : edges) {
    if (e.to >= truth.size()) continue;
    const Eigen::Isometry3d T_gt = truth[e.from].T.inverse() * truth[e.to].T;
    // T_est = T_gt Exp(ε): ε = Log(T_gt⁻¹ T_est), right perturbation as Σ.
    const Vector6d err = se3_log(T_gt.inverse() * e.T_from_to);
    nees.push_back(err.dot(e.covariance.ldlt().solve(err)));
  }
  if (nees.empty()) return s;
  s.edges = nees.size();
  s.mean = std::accumulate(nees.begin(), nees.end(), 0.0) / double(nees.size());
  s.mean_per_dof = s.mean / 6.0;
  std::sort(nees.begin(), nees.end());
  s.median = nees[nees.size() / 2];
  return s;
}

}  // namespace gs::odometry
