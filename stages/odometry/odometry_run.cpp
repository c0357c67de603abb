// run_odometry(): the per-scan loop of odometry.hpp's steps 1–4, as
// OdometryRun: scan preparation (read ahead, compensate, range-filter,
// downsample), the registration step (prediction, coarse-to-fine ICP, the
// prediction gate, the acceleration hold, recompensation) and the
// bookkeeping (flags, edges, trajectory, the map's move and maintenance).
#include "stages/odometry/odometry.hpp"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <future>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Dense>

#include "io/json_artifact.hpp"
#include "io/point_time.hpp"
#include "io/scan_reader.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/log.hpp"
#include "pipeline/motion.hpp"

namespace gs::odometry {
namespace fs = std::filesystem;

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = kPi / 180.0;

using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// The high-rate motion of deskew's imu mode: T_odom_lidar at increasing times.
struct DeskewMotion {
  std::vector<double> times_s;
  std::vector<Eigen::Isometry3d> T_odom_lidar;
  bool present() const { return !times_s.empty(); }

  // Pose at absolute time t (geodesic interpolation, clamped at the ends).
  Eigen::Isometry3d at(double t) const {
    if (t <= times_s.front()) return T_odom_lidar.front();
    if (t >= times_s.back()) return T_odom_lidar.back();
    const size_t j = size_t(std::upper_bound(times_s.begin(), times_s.end(), t) - times_s.begin());
    const double s = (t - times_s[j - 1]) / (times_s[j] - times_s[j - 1]);
    return interpolate(T_odom_lidar[j - 1], T_odom_lidar[j], s);
  }

  // The motion over one sweep [stamp + t_lo, stamp + t_hi]: only the part of
  // the table that covers it (one sample beyond each end), so that a scan
  // costs O(sweep) and not O(session).
  SweepMotion sweep(double stamp_s, double t_lo_s, double t_hi_s) const {
    auto lo = std::lower_bound(times_s.begin(), times_s.end(), stamp_s + std::min(0.0, t_lo_s));
    auto hi = std::upper_bound(times_s.begin(), times_s.end(), stamp_s + std::max(0.0, t_hi_s));
    size_t a = size_t(lo - times_s.begin()), b = size_t(hi - times_s.begin());
    a = a > 0 ? a - 1 : 0;
    b = std::min(times_s.size(), b + 1);
    const std::vector<double> t(times_s.begin() + long(a), times_s.begin() + long(b));
    const std::vector<Eigen::Isometry3d> T(T_odom_lidar.begin() + long(a), T_odom_lidar.begin() + long(b));
    return SweepMotion::from_poses(t, T, stamp_s);
  }
};

DeskewMotion read_deskew_motion(const fs::path& tum, const io::Session& session) {
  DeskewMotion m;
  for (const io::StampedPose& p : io::read_tum(tum)) {
    m.times_s.push_back(p.stamp);
    m.T_odom_lidar.push_back(p.T);
  }
  if (m.times_s.empty() || m.times_s.front() > session.stamps.front() ||
      m.times_s.back() < session.stamps.back())
    throw InputError(tum, "does not cover the session's scan stamps");
  return m;
}

// deskew.json's mode, "" when deskew did not run.
std::string deskew_mode(const fs::path& work) {
  const fs::path file = work / "deskew" / "deskew.json";
  if (!fs::exists(file)) return "";
  const nlohmann::json doc = nlohmann::json::parse(read_file(file), nullptr, false);
  if (doc.is_discarded() || !doc.contains("mode") || !doc["mode"].is_string())
    throw InputError(file, "not a deskew report (no string 'mode')");
  return doc["mode"].get<std::string>();
}

PointNoise session_noise(const io::LidarModel& lidar) {
  PointNoise noise;
  if (lidar.range_noise_m > 0) noise.range_sigma_m = lidar.range_noise_m;
  if (lidar.angle_noise_deg > 0) noise.angle_sigma_rad = lidar.angle_noise_deg * kDeg;
  return noise;
}

// The scan's points within [min_range, max_range] as doubles (reusing `out`).
void range_filter(const PointCloud& cloud, double min_range_m, double max_range_m,
                  std::vector<Eigen::Vector3d>& out) {
  out.clear();
  out.reserve(cloud.size());
  const double lo2 = min_range_m * min_range_m, hi2 = max_range_m * max_range_m;
  for (const Eigen::Vector3f& p : cloud.xyz) {
    const double r2 = double(p.squaredNorm());
    if (r2 >= lo2 && r2 <= hi2) out.push_back(p.cast<double>());
  }
}

// Squared Mahalanobis distance of an estimate from the prediction,
// ε = Log(T_pred⁻¹ T_est) under the sum of their covariances.
double prediction_distance2(const Eigen::Isometry3d& T_pred, const Eigen::Isometry3d& T_est,
                            const Matrix6d& cov) {
  const Vector6d e = se3_log(T_pred.inverse() * T_est);
  return e.dot(cov.ldlt().solve(e));
}

void add_flag(std::string& flags, const char* flag) {
  if (!flags.empty()) flags += "+";
  flags += flag;
}

// One scan read and made ready for the registration and the maintenance.
struct PreparedScan {
  PointCloud raw;                          // as read, vertical angle corrected (until compensated)
  std::string point_time;                  // io::read_scan's: recorded | azimuth | none
  double azimuth_coverage = 1.0;
  int points_in = 0;                       // finite points read
  Vector6d twist = Vector6d::Zero();       // the constant-velocity twist it was compensated with
  std::vector<Eigen::Vector3d> points;     // compensated, range-filtered (sensor frame at the stamp)
  std::vector<Eigen::Vector3d> source;     // ... downsampled at icp_voxel_m: registered
  std::vector<Eigen::Vector3d> map_points; // ... downsampled at scan_voxel_m: maintains the map
  std::vector<Eigen::Matrix3d> map_covariances;
  // The frame the points are in, in the sensor frame at the stamp: identity,
  // or (mid_sweep) the pose at the sweep's middle.
  Eigen::Isometry3d T_stamp_reg = Eigen::Isometry3d::Identity();
  double ms = 0.0;                         // time taken [ms]
};

// Coarse-to-fine ICP: a wide kernel first (robust to a poor prediction, such
// as the zero motion of the second scan), then the configured kernel from
// there (precise: points matched across a corner no longer pull).
IcpResult register_coarse_to_fine(const std::vector<Eigen::Vector3d>& source, VoxelHashMap& map,
                                  const Eigen::Isometry3d& T_map_scan_guess, const OdometryConfig& config,
                                  const PointNoise& noise) {
  if (!(config.coarse_kernel_scale_m > config.icp.kernel_scale_m))
    return register_point_to_plane(source, map, T_map_scan_guess, config.icp, noise);
  IcpConfig coarse = config.icp;
  coarse.kernel_scale_m = config.coarse_kernel_scale_m;
  coarse.convergence_translation_m *= 10;  // the fine pass finishes the job
  coarse.convergence_rotation_deg *= 10;
  const IcpResult first = register_point_to_plane(source, map, T_map_scan_guess, coarse, noise);
  IcpResult fine = register_point_to_plane(source, map, first.T_target_source, config.icp, noise);
  fine.iterations += first.iterations;
  return fine;
}


// What a run starts from: the compensation (see the header), the scan period,
// the LiDAR calibration.
struct RunSetup {
  PointNoise noise;
  DeskewMotion deskew;
  std::string compensation;  // OdometryResult::compensation
  double nominal_dt = 0;
  io::LidarCalibration calibration;
};

RunSetup set_up(const io::Session& session, const fs::path& work, const OdometryConfig& config,
                bool ignore_deskew) {
  RunSetup s;
  const io::LidarModel& lidar = session.meta.lidar;
  s.noise = session_noise(lidar);
  const size_t n = session.size();

  // Which compensation runs (see the header).
  const fs::path motion_file = work / "deskew" / "motion.tum";
  const std::string mode = deskew_mode(work);
  if (fs::exists(motion_file) && !ignore_deskew) s.deskew = read_deskew_motion(motion_file, session);
  // Raw sweeps: with recorded time, or with the azimuth time io::read_scan gives them.
  const bool raw_sweeps = io::point_time_of(lidar) != io::PointTime::none && mode != "off";
  s.compensation = s.deskew.present() ? "deskew/motion.tum" : raw_sweeps ? "constant_velocity" : "none";
  log::info("compensation: " + s.compensation);

  // The scan period: the median stamp difference.
  if (n > 1) {
    std::vector<double> dts;
    for (size_t k = 1; k < n; ++k) dts.push_back(session.stamps[k] - session.stamps[k - 1]);
    std::nth_element(dts.begin(), dts.begin() + long(dts.size() / 2), dts.end());
    s.nominal_dt = dts[dts.size() / 2];
  }
  s.calibration =
      config.calibration_file.empty() ? io::LidarCalibration{} : io::read_lidar_calibration(config.calibration_file);
  if (!s.calibration.identity) log::info("calibration: " + config.calibration_file);
  return s;
}

// T_{k-1,k} between registration frames and its covariance (right
// perturbation, [ω, v]), as the registration step leaves it.
struct Increment {
  Eigen::Isometry3d T_prev_curr = Eigen::Isometry3d::Identity();
  Matrix6d cov = Matrix6d::Identity();
};

// One run of the odometry over a session: its state across scans, and the
// per-scan steps of the header as member functions.
class OdometryRun {
 public:
  OdometryRun(const io::Session& session, const OdometryConfig& config, RunSetup setup);
  OdometryResult run();

 private:
  // Step 1, scan preparation.
  void read(size_t k, PreparedScan& p);
  void finish(size_t k, const Vector6d& twist, PreparedScan& p, bool keep_raw);
  void prepare_map(PreparedScan& p);
  void prepare_ahead(size_t k, const Vector6d& twist);
  PreparedScan& next_scan(size_t k);
  // Steps 2–3, the registration.
  Increment register_scan(size_t k, double dt, double gap, PreparedScan& scan, ScanStats& st);
  bool gate(size_t k, double dt, double gap, const IcpResult& icp, const Eigen::Isometry3d& T_prev_curr_guess,
            const Increment& inc, ScanStats& st);
  void hold_translation(size_t k, double dt, const Eigen::Isometry3d& T_prev_curr_guess, bool final_pass,
                        Increment& inc, ScanStats& st);
  void recompensate_and_register(size_t k, double dt, PreparedScan& scan, ScanStats& st, Increment& inc);
  void fuse_along_open_directions(size_t k, const Eigen::Isometry3d& T_prev_curr_guess, Increment& inc,
                                  ScanStats& st) const;
  // Step 4 and the bookkeeping.
  void record_first(PreparedScan& scan, ScanStats& st, Clock::time_point t0);
  void record(size_t k, double dt, const PreparedScan& scan, const Increment& inc, ScanStats& st,
              Clock::time_point t0);
  void check_limits(size_t k, double dt, const Eigen::Isometry3d& T_edge,
                    const Eigen::Isometry3d& T_world_curr_stamp, const Increment& inc, ScanStats& st);
  void move_map(const PreparedScan& scan, const Increment& inc, ScanStats& st);
  void close_scan(ScanStats& st, Clock::time_point t0);

  const io::Session& session_;
  const OdometryConfig& config_;
  const PointNoise noise_;
  const size_t n_;
  const DeskewMotion deskew_;
  const bool cv_;
  const double nominal_dt_;
  const io::LidarCalibration calibration_;
  OdometryResult out_;
  SlidingMap map_;
  // Registration frames (PreparedScan::T_stamp_reg): the map, the ICP and
  // the constant-velocity history live in them; trajectory and edges are at
  // the stamps.
  Eigen::Isometry3d T_world_prev_ = Eigen::Isometry3d::Identity();  // scan k-1's registration frame
  Eigen::Isometry3d T_stamp_reg_prev_ = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d T_world_prev_stamp_ = Eigen::Isometry3d::Identity();  // scan k-1's pose at its stamp
  Vector6d twist_prev_ = Vector6d::Zero();  // Log(T_{k-2,k-1}) / dt, [ω, v] [rad/s, m/s]
  TwistSmoother smoother_;                  // ... smoothed (cv_smoothing_window)
  Eigen::Vector3d velocity_prev_ = Eigen::Vector3d::Zero();  // world frame [m/s]
  PredictionScale prediction_scale_;
  PredictionScale departures_;  // the last accepted departures from constant velocity [m/s²] (hold_translation)
  Progress progress_;
  // Scan k+1 is read and compensated in a second thread while scan k is
  // registered. At constant velocity the twist it is compensated with is the
  // last one known then (of T_{k-2,k-1}); once scan k+1's own increment is
  // registered, it is compensated again with that increment's twist and
  // registered once more (recompensate_cv; without it, the scan is
  // compensated on this thread with the last twist). `ahead_` is declared after the
  // buffers it fills: it is waited for first.
  const bool recompensate_;
  std::array<PreparedScan, 2> prepared_;
  std::future<void> ahead_;
};

OdometryRun::OdometryRun(const io::Session& session, const OdometryConfig& config, RunSetup setup)
    : session_(session),
      config_(config),
      noise_(setup.noise),
      n_(session.size()),
      deskew_(std::move(setup.deskew)),
      cv_(setup.compensation == "constant_velocity"),
      nominal_dt_(setup.nominal_dt),
      calibration_(std::move(setup.calibration)),
      map_(config.sliding_map),
      smoother_(config.cv_smoothing_window),
      prediction_scale_(config.prediction_gate_window),
      departures_(50),
      progress_("odometry", n_),
      recompensate_(cv_ && config.recompensate_cv) {
  out_.compensation = std::move(setup.compensation);
  out_.trajectory.reserve(n_);
  out_.twists.reserve(n_);
  out_.scans.reserve(n_);
}

// Step 1 for scan k, into `p`, in two parts: read (any time), then
// compensate (twist: the constant velocity, when that is the compensation,
// known only once scan k-1 is registered), range-filter, downsample for the
// registration and for the maintenance.
void OdometryRun::read(size_t k, PreparedScan& p) {
  const Clock::time_point t0 = Clock::now();
  io::CloudReadStats stats;
  p.raw = io::read_scan(session_, k, &stats);
  p.point_time = stats.point_time;
  p.azimuth_coverage = stats.azimuth_coverage;
  p.points_in = int(p.raw.size());
  io::correct_vertical_angle(p.raw, config_.vertical_angle_correction_deg);
  io::apply_lidar_calibration(p.raw, calibration_);  // as io::ScanReader: after the correction
  p.ms = ms_since(t0);
}

// keep_raw: the raw scan stays for a second compensation (constant velocity).
void OdometryRun::finish(size_t k, const Vector6d& twist, PreparedScan& p, bool keep_raw) {
  const Clock::time_point t0 = Clock::now();
  p.twist = Vector6d::Zero();
  p.T_stamp_reg = Eigen::Isometry3d::Identity();
  bool to_reg = false;  // the points are moved from the stamp's frame to T_stamp_reg's
  PointCloud scan;
  if (deskew_.present() && p.raw.has_time()) {
    const auto [lo, hi] = std::minmax_element(p.raw.time_s.begin(), p.raw.time_s.end());
    scan = compensate(p.raw, deskew_.sweep(session_.stamps[k], *lo, *hi));
    if (config_.mid_sweep) {
      const double stamp = session_.stamps[k];
      p.T_stamp_reg = deskew_.at(stamp).inverse() * deskew_.at(stamp + 0.5 * double(*lo + *hi));
      to_reg = true;
    }
  } else if (cv_ && p.raw.has_time()) {
    p.twist = twist;
    scan = compensate(p.raw, SweepMotion::constant_velocity(twist));
    if (config_.mid_sweep) {
      const auto [lo, hi] = std::minmax_element(p.raw.time_s.begin(), p.raw.time_s.end());
      p.T_stamp_reg = se3_exp(0.5 * double(*lo + *hi) * twist);
      to_reg = true;
    }
  } else {
    scan = keep_raw ? p.raw : std::move(p.raw);
  }
  if (!keep_raw) p.raw = PointCloud();
  range_filter(scan, config_.min_range_m, config_.max_range_m, p.points);
  if (p.points.size() < 10)
    throw InputError(session_.scan_files[k], strf("scan %zu: only %zu points within %.1f .. %.1f m", k,
                                                  p.points.size(), config_.min_range_m, config_.max_range_m));
  if (to_reg) {
    const Eigen::Isometry3d T_reg_stamp = p.T_stamp_reg.inverse();
    for (Eigen::Vector3d& q : p.points) q = T_reg_stamp * q;
  }
  p.source = voxel_downsample(p.points, config_.icp_voxel_m);
  p.ms += ms_since(t0);
}

void OdometryRun::prepare_map(PreparedScan& p) {
  const Clock::time_point t0 = Clock::now();
  map_.prepare_scan(p.points, noise_, p.map_points, p.map_covariances);
  p.ms += ms_since(t0);
}

// Scan k read (and, but at constant velocity without recompensate_cv,
// compensated and prepared) on the second thread.
void OdometryRun::prepare_ahead(size_t k, const Vector6d& twist) {
  ahead_ = std::async(std::launch::async, [this, k, twist] {
    read(k, prepared_[k % 2]);
    if (cv_ && !recompensate_) return;  // compensated on the main thread, with the latest twist
    finish(k, twist, prepared_[k % 2], recompensate_);
    if (!recompensate_) prepare_map(prepared_[k % 2]);
  });
}

// Scan k, once the second thread has it (compensated here with the latest
// twist at constant velocity without recompensate_cv); scan k+1 is started.
PreparedScan& OdometryRun::next_scan(size_t k) {
  PreparedScan& scan = prepared_[k % 2];
  ahead_.get();
  if (cv_ && !recompensate_) {
    finish(k, twist_prev_, scan, false);
    prepare_map(scan);
  }
  if (k + 1 < n_) prepare_ahead(k + 1, twist_prev_);
  return scan;
}

OdometryResult OdometryRun::run() {
  prepare_ahead(0, Vector6d::Zero());
  for (size_t k = 0; k < n_; ++k) {
    const Clock::time_point t0 = Clock::now();
    ScanStats st;
    st.scan = k;
    st.stamp = session_.stamps[k];
    PreparedScan& scan = next_scan(k);
    st.point_time = scan.point_time;
    st.azimuth_coverage = scan.azimuth_coverage;
    st.points_in = scan.points_in;
    st.points_used = int(scan.source.size());
    if (k == 0) {
      record_first(scan, st, t0);
      continue;
    }
    const double dt = session_.stamps[k] - session_.stamps[k - 1];
    const double gap = nominal_dt_ > 0 ? dt / nominal_dt_ : 1.0;  // scans dropped before this one: > 1
    const Increment inc = register_scan(k, dt, gap, scan, st);
    record(k, dt, scan, inc, st, t0);
  }
  progress_.done();
  return std::move(out_);
}

// Steps 2–3 for scan k >= 1: T_{k-1,k} and its covariance, the scan's
// registration statistics and flags in `st`.
Increment OdometryRun::register_scan(size_t k, double dt, double gap, PreparedScan& scan, ScanStats& st) {
  const std::vector<Eigen::Vector3d>& source = scan.source;

  // 2. Prediction of T_{k-1,k}.
  const Eigen::Isometry3d T_prev_curr_guess =
      deskew_.present() ? T_stamp_reg_prev_.inverse() * deskew_.at(session_.stamps[k - 1]).inverse() *
                              deskew_.at(st.stamp) * scan.T_stamp_reg
                        : se3_exp(twist_prev_ * dt);

  // 3. Scan-to-map registration: the map is in L_{k-1}, so T_map_scan = T_{k-1,k}
  // (between registration frames).
  const Clock::time_point t_icp = Clock::now();
  const IcpResult icp = register_coarse_to_fine(source, map_.index(), T_prev_curr_guess, config_, noise_);
  st.ms_icp = ms_since(t_icp);
  st.iterations = icp.iterations;
  st.residual_m = icp.rms_m;
  st.inliers = icp.inliers;
  st.overlap = source.empty() ? 0.0 : double(icp.inliers) / double(source.size());
  const bool kept_unconverged = !icp.converged && !deskew_.present() && config_.keep_supported_unconverged &&
                                st.overlap >= config_.min_overlap;
  st.converged = icp.converged || kept_unconverged;
  Increment inc;
  inc.T_prev_curr = icp.T_target_source;
  inc.cov = calibrate_covariance(icp.covariance, config_.covariance);
  const bool off_prediction = gate(k, dt, gap, icp, T_prev_curr_guess, inc, st);
  // The map is moved with the edge's covariance (eq. 6). After a failed
  // registration the edge is the prediction: without deskew's motion the map
  // ages as if the motion were unknown (failure_sigma_*), so the points it
  // holds are re-observed or dropped before they mislead the next scans;
  // with it, by the prediction's own σ (failure_sigma_deskew_*): wiping a
  // map on a good prediction leaves the next scans a map of a few scans,
  // against which they drift (measured on campus, README).
  if (kept_unconverged) {
    add_flag(st.flag, "unconverged");
  } else if (!icp.converged || off_prediction) {
    // Keep going with the prediction; the edge carries that prediction's covariance.
    inc.T_prev_curr = T_prev_curr_guess;
    inc.cov = st.gate_scale * failure_covariance(config_, deskew_.present(), gap);
    st.converged = false;
    add_flag(st.flag, off_prediction ? "off_prediction" : "not_converged");
  } else if (deskew_.present() && config_.prediction_tilt_sigma_deg > 0) {
    fuse_prediction_tilt(T_prev_curr_guess, config_.prediction_tilt_sigma_deg * kDeg, &inc.T_prev_curr, &inc.cov);
  }
  hold_translation(k, dt, T_prev_curr_guess, !recompensate_, inc, st);
  if (recompensate_) {
    recompensate_and_register(k, dt, scan, st, inc);
    hold_translation(k, dt, T_prev_curr_guess, true, inc, st);
  }
  fuse_along_open_directions(k, T_prev_curr_guess, inc, st);
  if (icp.settled) add_flag(st.flag, "settled");
  if (st.inliers < config_.min_inliers) add_flag(st.flag, "few_inliers");
  if (st.overlap < config_.min_overlap) add_flag(st.flag, "low_overlap");
  return inc;
}

// Without deskew: the translation fused with the constant-velocity
// prediction along the directions the scene does not fix
// (fuse_open_directions; the covariance is left as it is: the prediction
// comes from the same registrations).
void OdometryRun::fuse_along_open_directions(size_t k, const Eigen::Isometry3d& T_prev_curr_guess, Increment& inc,
                                             ScanStats& st) const {
  const double s = config_.cv_prediction_sigma_m;
  if (deskew_.present() || !(s > 0) || k < 2 || !st.converged) return;
  if (fuse_open_directions(T_prev_curr_guess, s, inc.cov, &inc.T_prev_curr)) add_flag(st.flag, "prediction_fused");
}

// The prediction gate (deskew's prediction): true when it rules the ICP's
// estimate out (off_prediction). Sets st.gate_scale, and st.gate_d2* when
// tested.
bool OdometryRun::gate(size_t k, double dt, double gap, const IcpResult& icp,
                       const Eigen::Isometry3d& T_prev_curr_guess, const Increment& inc, ScanStats& st) {
  bool off_prediction = false;
  // The prediction's σ² as the accepted ICPs so far have found it
  // (PredictionScale): wider when its recent distances from them exceed
  // what its σ allows. (The ICP's own history, the third opinion, is kept
  // at the nominal σ: under vibration it is as far off as a poor IMU, and
  // widened it agrees with both.)
  st.gate_scale = deskew_.present() ? prediction_scale_.scale() : 1.0;
  if (icp.converged && deskew_.present() && config_.prediction_gate_chi2 > 0) {
    const Matrix6d prediction_cov = failure_covariance(config_, true, gap);
    st.gate_d2_nominal = prediction_distance2(T_prev_curr_guess, inc.T_prev_curr, prediction_cov + inc.cov);
    prediction_scale_.add(st.gate_d2_nominal);
    const Matrix6d gate_cov = st.gate_scale * prediction_cov + inc.cov;
    const double d2 = prediction_distance2(T_prev_curr_guess, inc.T_prev_curr, gate_cov);
    st.gate_d2 = d2;
    GateVerdict verdict = d2 > config_.prediction_gate_chi2 ? GateVerdict::icp_off : GateVerdict::agree;
    if (verdict != GateVerdict::agree && config_.prediction_gate_history && k >= 2) {
      // The ICP's own history: its last increment at constant velocity.
      const Eigen::Isometry3d T_history = se3_exp(twist_prev_ * dt);
      verdict = judge_prediction(d2, prediction_distance2(T_history, inc.T_prev_curr, gate_cov),
                                 prediction_distance2(T_history, T_prev_curr_guess, gate_cov),
                                 config_.prediction_gate_chi2);
    }
    off_prediction = verdict == GateVerdict::icp_off;
    if (verdict == GateVerdict::prediction_off) add_flag(st.flag, "prediction_overruled");
  }
  return off_prediction;
}

// Without deskew the platform's acceleration bounds the translation
// (MotionLimits::hold_translation): the constant-velocity prediction is
// off by at most a·dt² over one scan (the velocity it extrapolates is the
// last increment's mean, a scan older), a registration farther from it
// slid along a direction the scene does not fix.
// The bound is checked against the registration's own noise: at least
// hold_noise_factor × the 90 % quantile of the recent departures.
void OdometryRun::hold_translation(size_t k, double dt, const Eigen::Isometry3d& T_prev_curr_guess,
                                   bool final_pass, Increment& inc, ScanStats& st) {
  if (deskew_.present() || !config_.limits.hold_translation || k < 2 || !(dt > 0) || !st.converged) return;
  const Eigen::Vector3d t_cv = T_prev_curr_guess.translation();
  const double departure_m_s2 = (inc.T_prev_curr.translation() - t_cv).norm() / (dt * dt);
  const double bound_m_s2 =
      std::max(config_.limits.max_accel_m_s2, config_.limits.hold_noise_factor * departures_.quantile90());
  if (departure_m_s2 <= bound_m_s2) {
    if (final_pass) departures_.add(departure_m_s2);
    return;
  }
  inc.T_prev_curr.translation() = t_cv;
  const double sigma_m = bound_m_s2 * dt * dt;  // the prediction's error under the bound
  inc.cov.bottomRows<3>().setZero();
  inc.cov.rightCols<3>().setZero();
  inc.cov.bottomRightCorner<3, 3>() = Eigen::Matrix3d::Identity() * sigma_m * sigma_m;
  if (st.flag.find("held_translation") == std::string::npos) add_flag(st.flag, "held_translation");
}

// Constant velocity, once scan k's increment is known: compensate the scan
// with that increment's own twist and register it again from there (fine
// pass). Compensating with the previous increment's twist alone feeds each
// registration's error into the next scan's distortion: with the stamp at
// the sweep's start, a twist error δ/dt shifts the compensated scan by
// about δ/2, so the increments' errors follow ε_k = -ε_{k-1}/2 + ε_{k-2}/2,
// whose root -1 never decays (LiDAR-only garage: 0.13 m median error per
// scan against 0.013 m uncompensated). With the scan's own twist the error
// contracts (roots of modulus ≈ 0.6 with the two-scan lag of reading ahead).
void OdometryRun::recompensate_and_register(size_t k, double dt, PreparedScan& scan, ScanStats& st,
                                            Increment& inc) {
  finish(k, dt > 0 ? smoother_.peek(se3_log(inc.T_prev_curr) / dt) : Vector6d::Zero(), scan, false);
  if (st.converged) {
    const Clock::time_point t0 = Clock::now();
    const IcpResult again = register_point_to_plane(scan.source, map_.index(), inc.T_prev_curr, config_.icp, noise_);
    st.ms_icp += ms_since(t0);
    st.iterations += again.iterations;
    if (again.converged) {
      inc.T_prev_curr = again.T_target_source;
      inc.cov = calibrate_covariance(again.covariance, config_.covariance);
      st.residual_m = again.rms_m;
      st.inliers = again.inliers;
      st.overlap = scan.source.empty() ? 0.0 : double(again.inliers) / double(scan.source.size());
    }
  }
  prepare_map(scan);
}

// Scan 0: the map's first points, the world frame.
void OdometryRun::record_first(PreparedScan& scan, ScanStats& st, Clock::time_point t0) {
  if (recompensate_) prepare_map(scan);
  st.ms_read = scan.ms;
  out_.twists.push_back(scan.twist);
  map_.maintain(scan.map_points, scan.map_covariances);
  T_world_prev_ = T_stamp_reg_prev_ = scan.T_stamp_reg;
  st.overlap = 1.0;
  st.map_points = int(map_.size());
  out_.trajectory.push_back({st.stamp, Eigen::Isometry3d::Identity()});
  close_scan(st, t0);
}

// Scan k >= 1 once registered: its edge and pose, the limits' flag and the
// constant-velocity history, step 4.
void OdometryRun::record(size_t k, double dt, const PreparedScan& scan, const Increment& inc, ScanStats& st,
                         Clock::time_point t0) {
  st.ms_read = scan.ms;
  out_.twists.push_back(scan.twist);
  st.sigma_pos_m = std::sqrt(std::max(0.0, inc.cov.bottomRightCorner<3, 3>().trace()));

  // The edge between the stamps: T_{s,k-1} T_{k-1,k} T_{s,k}⁻¹ with
  // T_s = T_stamp_reg; a right perturbation ε of T_{k-1,k} is Ad(T_{s,k}) ε
  // of the stamps' edge.
  const Eigen::Isometry3d T_edge = T_stamp_reg_prev_ * inc.T_prev_curr * scan.T_stamp_reg.inverse();
  const Matrix6d Ad = se3_adjoint(scan.T_stamp_reg);
  const Matrix6d cov_edge = Ad * inc.cov * Ad.transpose();
  T_stamp_reg_prev_ = scan.T_stamp_reg;

  const Eigen::Isometry3d T_world_curr = T_world_prev_ * inc.T_prev_curr;
  const Eigen::Isometry3d T_world_curr_stamp = T_world_curr * scan.T_stamp_reg.inverse();
  if (dt > 0) check_limits(k, dt, T_edge, T_world_curr_stamp, inc, st);
  move_map(scan, inc, st);

  out_.edges.push_back({k - 1, k, T_edge, cov_edge});
  out_.trajectory.push_back({st.stamp, T_world_curr_stamp});
  T_world_prev_ = T_world_curr;
  T_world_prev_stamp_ = T_world_curr_stamp;
  close_scan(st, t0);
}

// Motion beyond the platform's limits, between the stamps' poses (the
// trajectory handed on); the constant-velocity history (dt > 0).
void OdometryRun::check_limits(size_t k, double dt, const Eigen::Isometry3d& T_edge,
                               const Eigen::Isometry3d& T_world_curr_stamp, const Increment& inc, ScanStats& st) {
  const Eigen::Vector3d velocity = (T_world_curr_stamp.translation() - T_world_prev_stamp_.translation()) / dt;
  const double turn_rate_deg_s = rotation_angle(T_edge.linear()) / kDeg / dt;
  const bool beyond = velocity.norm() > config_.limits.max_speed_m_s ||
                      (k > 1 && (velocity - velocity_prev_).norm() / dt > config_.limits.max_accel_m_s2) ||
                      turn_rate_deg_s > config_.limits.max_turn_rate_deg_s;
  if (beyond) add_flag(st.flag, "motion_limit");
  velocity_prev_ = velocity;
  // The history (the constant-velocity prediction, and the prediction
  // gate's third opinion) is made of accepted registrations only: a scan
  // that kept a prediction must not vouch for that prediction.
  if (st.converged) twist_prev_ = smoother_.update(se3_log(inc.T_prev_curr) / dt);
  st.cv_gain = smoother_.gain();
}

// 4. The map into L_k (eqs. 5–6: T_{k,k-1} = T_{k-1,k}⁻¹ with the
// covariance of the inverse), then §IV-B maintenance with the scan.
void OdometryRun::move_map(const PreparedScan& scan, const Increment& inc, ScanStats& st) {
  const Clock::time_point t_map = Clock::now();
  map_.move(inc.T_prev_curr.inverse(), covariance_of_inverse(inc.T_prev_curr, inc.cov));
  map_.maintain(scan.map_points, scan.map_covariances);
  st.map_points = int(map_.size());
  st.ms_map = ms_since(t_map);
}

void OdometryRun::close_scan(ScanStats& st, Clock::time_point t0) {
  st.ms = ms_since(t0);
  out_.scans.push_back(st);
  progress_.tick();
}

}  // namespace

OdometryResult run_odometry(const io::Session& session, const fs::path& work, const OdometryConfig& config,
                            bool ignore_deskew) {
  OdometryRun run(session, config, set_up(session, work, config, ignore_deskew));
  return run.run();
}

}  // namespace gs::odometry
