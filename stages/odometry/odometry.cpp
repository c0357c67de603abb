#include "stages/odometry/odometry.hpp"

#include <algorithm>
#include <array>
#include <chrono>
#include <future>
#include <cmath>
#include <map>
#include <numeric>
#include <sstream>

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

namespace {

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

}  // namespace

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
  if (cv_smoothing_window < 0) throw ConfigError("odometry.cv_smoothing_window must be >= 0");
  if (!(max_failed_share >= 0 && max_failed_share <= 1))
    throw ConfigError("odometry.max_failed_share must be in [0, 1]");
}

OdometryResult run_odometry(const io::Session& session, const fs::path& work,
                            const OdometryConfig& config, bool ignore_deskew) {
  const io::LidarModel& lidar = session.meta.lidar;
  const PointNoise noise = session_noise(lidar);
  const size_t n = session.size();

  // Which compensation runs (see the header).
  const fs::path motion_file = work / "deskew" / "motion.tum";
  const std::string mode = deskew_mode(work);
  DeskewMotion deskew;
  if (fs::exists(motion_file) && !ignore_deskew) deskew = read_deskew_motion(motion_file, session);
  OdometryResult out;
  // Raw sweeps: with recorded time, or with the azimuth time io::read_scan gives them.
  const bool raw_sweeps = io::point_time_of(lidar) != io::PointTime::none && mode != "off";
  out.compensation = deskew.present() ? "deskew/motion.tum" : raw_sweeps ? "constant_velocity" : "none";
  const bool cv = out.compensation == "constant_velocity";
  log::info("compensation: " + out.compensation);

  // The scan period: the median stamp difference.
  double nominal_dt = 0;
  if (n > 1) {
    std::vector<double> dts;
    for (size_t k = 1; k < n; ++k) dts.push_back(session.stamps[k] - session.stamps[k - 1]);
    std::nth_element(dts.begin(), dts.begin() + long(dts.size() / 2), dts.end());
    nominal_dt = dts[dts.size() / 2];
  }
  const io::LidarCalibration calibration =
      config.calibration_file.empty() ? io::LidarCalibration{} : io::read_lidar_calibration(config.calibration_file);
  if (!calibration.identity) log::info("calibration: " + config.calibration_file);
  SlidingMap map(config.sliding_map);
  // Registration frames (PreparedScan::T_stamp_reg): the map, the ICP and
  // the constant-velocity history live in them; trajectory and edges are at
  // the stamps.
  Eigen::Isometry3d T_world_prev = Eigen::Isometry3d::Identity();  // scan k-1's registration frame
  Eigen::Isometry3d T_stamp_reg_prev = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d T_world_prev_stamp = Eigen::Isometry3d::Identity();  // scan k-1's pose at its stamp
  Vector6d twist_prev = Vector6d::Zero();  // Log(T_{k-2,k-1}) / dt, [ω, v] [rad/s, m/s]
  // ... smoothed, when cv_smoothing_window > 0: where its noise over half a
  // sweep (a period) exceeds the points' own.
  const double half_sweep_s = 0.5 * (nominal_dt > 0 ? nominal_dt : 0.1);
  Vector6d twist_noise_floor;
  twist_noise_floor << Eigen::Vector3d::Constant(noise.angle_sigma_rad / half_sweep_s),
      Eigen::Vector3d::Constant(noise.range_sigma_m / half_sweep_s);
  TwistSmoother smoother(config.cv_smoothing_window, twist_noise_floor);
  Eigen::Vector3d velocity_prev = Eigen::Vector3d::Zero();  // world frame [m/s]
  PredictionScale prediction_scale(config.prediction_gate_window);
  PredictionScale departures(50);  // the last accepted departures from constant velocity [m/s²] (hold_translation)
  Progress progress("odometry", n);
  out.trajectory.reserve(n);
  out.twists.reserve(n);
  out.scans.reserve(n);

  // Step 1 for scan k, into `p`, in two parts: read (any time), then
  // compensate (twist: the constant velocity, when that is the compensation,
  // known only once scan k-1 is registered), range-filter, downsample for the
  // registration and for the maintenance.
  auto read = [&](size_t k, PreparedScan& p) {
    const Clock::time_point t0 = Clock::now();
    io::CloudReadStats stats;
    p.raw = io::read_scan(session, k, &stats);
    p.point_time = stats.point_time;
    p.azimuth_coverage = stats.azimuth_coverage;
    p.points_in = int(p.raw.size());
    io::correct_vertical_angle(p.raw, config.vertical_angle_correction_deg);
    io::apply_lidar_calibration(p.raw, calibration);  // as io::ScanReader: after the correction
    p.ms = ms_since(t0);
  };
  // keep_raw: the raw scan stays for a second compensation (constant velocity).
  auto finish = [&](size_t k, const Vector6d& twist, PreparedScan& p, bool keep_raw) {
    const Clock::time_point t0 = Clock::now();
    p.twist = Vector6d::Zero();
    p.T_stamp_reg = Eigen::Isometry3d::Identity();
    bool to_reg = false;  // the points are moved from the stamp's frame to T_stamp_reg's
    PointCloud scan;
    if (deskew.present() && p.raw.has_time()) {
      const auto [lo, hi] = std::minmax_element(p.raw.time_s.begin(), p.raw.time_s.end());
      scan = compensate(p.raw, deskew.sweep(session.stamps[k], *lo, *hi));
      if (config.mid_sweep) {
        const double stamp = session.stamps[k];
        p.T_stamp_reg = deskew.at(stamp).inverse() * deskew.at(stamp + 0.5 * double(*lo + *hi));
        to_reg = true;
      }
    } else if (cv && p.raw.has_time()) {
      p.twist = twist;
      scan = compensate(p.raw, SweepMotion::constant_velocity(twist));
      if (config.mid_sweep) {
        const auto [lo, hi] = std::minmax_element(p.raw.time_s.begin(), p.raw.time_s.end());
        p.T_stamp_reg = se3_exp(0.5 * double(*lo + *hi) * twist);
        to_reg = true;
      }
    } else {
      scan = keep_raw ? p.raw : std::move(p.raw);
    }
    if (!keep_raw) p.raw = PointCloud();
    range_filter(scan, config.min_range_m, config.max_range_m, p.points);
    if (p.points.size() < 10)
      throw InputError(session.scan_files[k], strf("scan %zu: only %zu points within %.1f .. %.1f m", k,
                                                   p.points.size(), config.min_range_m, config.max_range_m));
    if (to_reg) {
      const Eigen::Isometry3d T_reg_stamp = p.T_stamp_reg.inverse();
      for (Eigen::Vector3d& q : p.points) q = T_reg_stamp * q;
    }
    p.source = voxel_downsample(p.points, config.icp_voxel_m);
    p.ms += ms_since(t0);
  };
  auto prepare_map = [&](PreparedScan& p) {
    const Clock::time_point t0 = Clock::now();
    map.prepare_scan(p.points, noise, p.map_points, p.map_covariances);
    p.ms += ms_since(t0);
  };
  // Scan k+1 is read and compensated in a second thread while scan k is
  // registered. At constant velocity the twist it is compensated with is the
  // last one known then (of T_{k-2,k-1}); once scan k+1's own increment is
  // registered, it is compensated again with that increment's twist and
  // registered once more (recompensate_cv; without it, the scan is
  // compensated on this thread with the last twist). `ahead` is declared after the
  // buffers it fills: it is waited for first.
  const bool recompensate = cv && config.recompensate_cv;
  std::array<PreparedScan, 2> prepared;
  std::future<void> ahead;
  auto prepare_ahead = [&](size_t k, const Vector6d& twist) {
    ahead = std::async(std::launch::async, [&, k, twist] {
      read(k, prepared[k % 2]);
      if (cv && !recompensate) return;  // compensated on the main thread, with the latest twist
      finish(k, twist, prepared[k % 2], recompensate);
      if (!recompensate) prepare_map(prepared[k % 2]);
    });
  };
  prepare_ahead(0, Vector6d::Zero());

  // Constant velocity, once scan k's increment is known: compensate the scan
  // with that increment's own twist and register it again from there (fine
  // pass). Compensating with the previous increment's twist alone feeds each
  // registration's error into the next scan's distortion: with the stamp at
  // the sweep's start, a twist error δ/dt shifts the compensated scan by
  // about δ/2, so the increments' errors follow ε_k = -ε_{k-1}/2 + ε_{k-2}/2,
  // whose root -1 never decays (LiDAR-only garage: 0.13 m median error per
  // scan against 0.013 m uncompensated). With the scan's own twist the error
  // contracts (roots of modulus ≈ 0.6 with the two-scan lag of reading ahead).
  auto recompensate_and_register = [&](size_t k, double dt, PreparedScan& scan, ScanStats& st,
                                       Eigen::Isometry3d& T_prev_curr, Matrix6d& cov) {
    finish(k, dt > 0 ? smoother.peek(se3_log(T_prev_curr) / dt) : Vector6d::Zero(), scan, false);
    if (st.converged) {
      const Clock::time_point t0 = Clock::now();
      const IcpResult again = register_point_to_plane(scan.source, map.index(), T_prev_curr, config.icp, noise);
      st.ms_icp += ms_since(t0);
      st.iterations += again.iterations;
      if (again.converged) {
        T_prev_curr = again.T_target_source;
        cov = calibrate_covariance(again.covariance, config.covariance);
        st.residual_m = again.rms_m;
        st.inliers = again.inliers;
        st.overlap = scan.source.empty() ? 0.0 : double(again.inliers) / double(scan.source.size());
      }
    }
    prepare_map(scan);
  };

  for (size_t k = 0; k < n; ++k) {
    const Clock::time_point t0 = Clock::now();
    ScanStats st;
    st.scan = k;
    st.stamp = session.stamps[k];
    PreparedScan& scan = prepared[k % 2];
    ahead.get();
    if (cv && !recompensate) {
      finish(k, twist_prev, scan, false);
      prepare_map(scan);
    }
    if (k + 1 < n) prepare_ahead(k + 1, twist_prev);
    st.point_time = scan.point_time;
    st.azimuth_coverage = scan.azimuth_coverage;
    st.points_in = scan.points_in;
    st.points_used = int(scan.source.size());
    const std::vector<Eigen::Vector3d>& source = scan.source;

    if (k == 0) {
      if (recompensate) prepare_map(scan);
      st.ms_read = scan.ms;
      out.twists.push_back(scan.twist);
      map.maintain(scan.map_points, scan.map_covariances);
      T_world_prev = T_stamp_reg_prev = scan.T_stamp_reg;
      st.overlap = 1.0;
      st.map_points = int(map.size());
      out.trajectory.push_back({st.stamp, Eigen::Isometry3d::Identity()});
      st.ms = ms_since(t0);
      out.scans.push_back(st);
      progress.tick();
      continue;
    }
    const double dt = session.stamps[k] - session.stamps[k - 1];
    const double gap = nominal_dt > 0 ? dt / nominal_dt : 1.0;  // scans dropped before this one: > 1

    // 2. Prediction of T_{k-1,k}.
    const Eigen::Isometry3d T_prev_curr_guess =
        deskew.present() ? T_stamp_reg_prev.inverse() * deskew.at(session.stamps[k - 1]).inverse() *
                               deskew.at(st.stamp) * scan.T_stamp_reg
                         : se3_exp(twist_prev * dt);

    // 3. Scan-to-map registration: the map is in L_{k-1}, so T_map_scan = T_{k-1,k}
    // (between registration frames).
    const Clock::time_point t_icp = Clock::now();
    const IcpResult icp = register_coarse_to_fine(source, map.index(), T_prev_curr_guess, config, noise);
    st.ms_icp = ms_since(t_icp);
    st.iterations = icp.iterations;
    st.residual_m = icp.rms_m;
    st.inliers = icp.inliers;
    st.overlap = source.empty() ? 0.0 : double(icp.inliers) / double(source.size());
    const bool kept_unconverged = !icp.converged && !deskew.present() && config.keep_supported_unconverged &&
                                  st.overlap >= config.min_overlap;
    st.converged = icp.converged || kept_unconverged;
    Eigen::Isometry3d T_prev_curr = icp.T_target_source;
    Matrix6d cov = calibrate_covariance(icp.covariance, config.covariance);
    // The map is moved with the edge's covariance (eq. 6). After a failed
    // registration the edge is the prediction: without deskew's motion the map
    // ages as if the motion were unknown (failure_sigma_*), so the points it
    // holds are re-observed or dropped before they mislead the next scans;
    // with it, by the prediction's own σ (failure_sigma_deskew_*): wiping a
    // map on a good prediction leaves the next scans a map of a few scans,
    // against which they drift (measured on campus, README).
    bool off_prediction = false;
    // The prediction's σ² as the accepted ICPs so far have found it
    // (PredictionScale): wider when its recent distances from them exceed
    // what its σ allows. (The ICP's own history, the third opinion, is kept
    // at the nominal σ: under vibration it is as far off as a poor IMU, and
    // widened it agrees with both.)
    st.gate_scale = deskew.present() ? prediction_scale.scale() : 1.0;
    if (icp.converged && deskew.present() && config.prediction_gate_chi2 > 0) {
      const Matrix6d prediction_cov = failure_covariance(config, true, gap);
      st.gate_d2_nominal = prediction_distance2(T_prev_curr_guess, T_prev_curr, prediction_cov + cov);
      prediction_scale.add(st.gate_d2_nominal);
      const Matrix6d gate_cov = st.gate_scale * prediction_cov + cov;
      const double d2 = prediction_distance2(T_prev_curr_guess, T_prev_curr, gate_cov);
      st.gate_d2 = d2;
      GateVerdict verdict = d2 > config.prediction_gate_chi2 ? GateVerdict::icp_off : GateVerdict::agree;
      if (verdict != GateVerdict::agree && config.prediction_gate_history && k >= 2) {
        // The ICP's own history: its last increment at constant velocity.
        const Eigen::Isometry3d T_history = se3_exp(twist_prev * dt);
        verdict = judge_prediction(d2, prediction_distance2(T_history, T_prev_curr, gate_cov),
                                   prediction_distance2(T_history, T_prev_curr_guess, gate_cov),
                                   config.prediction_gate_chi2);
      }
      off_prediction = verdict == GateVerdict::icp_off;
      if (verdict == GateVerdict::prediction_off) add_flag(st.flag, "prediction_overruled");
    }
    if (kept_unconverged) {
      add_flag(st.flag, "unconverged");
    } else if (!icp.converged || off_prediction) {
      // Keep going with the prediction; the edge carries that prediction's covariance.
      T_prev_curr = T_prev_curr_guess;
      cov = st.gate_scale * failure_covariance(config, deskew.present(), gap);
      st.converged = false;
      add_flag(st.flag, off_prediction ? "off_prediction" : "not_converged");
    } else if (deskew.present() && config.prediction_tilt_sigma_deg > 0) {
      fuse_prediction_tilt(T_prev_curr_guess, config.prediction_tilt_sigma_deg * kDeg, &T_prev_curr, &cov);
    }
    // Without deskew the platform's acceleration bounds the translation
    // (MotionLimits::hold_translation): the constant-velocity prediction is
    // off by at most a·dt² over one scan (the velocity it extrapolates is the
    // last increment's mean, a scan older), a registration farther from it
    // slid along a direction the scene does not fix.
    // The bound is checked against the registration's own noise: at least
    // hold_noise_factor × the 90 % quantile of the recent departures.
    auto hold_translation = [&](bool final_pass) {
      if (deskew.present() || !config.limits.hold_translation || k < 2 || !(dt > 0) || !st.converged) return;
      const Eigen::Vector3d t_cv = T_prev_curr_guess.translation();
      const double departure_m_s2 = (T_prev_curr.translation() - t_cv).norm() / (dt * dt);
      const double bound_m_s2 =
          std::max(config.limits.max_accel_m_s2, config.limits.hold_noise_factor * departures.quantile90());
      if (departure_m_s2 <= bound_m_s2) {
        if (final_pass) departures.add(departure_m_s2);
        return;
      }
      T_prev_curr.translation() = t_cv;
      const double sigma_m = bound_m_s2 * dt * dt;  // the prediction's error under the bound
      cov.bottomRows<3>().setZero();
      cov.rightCols<3>().setZero();
      cov.bottomRightCorner<3, 3>() = Eigen::Matrix3d::Identity() * sigma_m * sigma_m;
      if (st.flag.find("held_translation") == std::string::npos) add_flag(st.flag, "held_translation");
    };
    hold_translation(!recompensate);
    if (recompensate) {
      recompensate_and_register(k, dt, scan, st, T_prev_curr, cov);
      hold_translation(true);
    }
    st.ms_read = scan.ms;
    out.twists.push_back(scan.twist);
    if (icp.settled) add_flag(st.flag, "settled");
    if (st.inliers < config.min_inliers) add_flag(st.flag, "few_inliers");
    if (st.overlap < config.min_overlap) add_flag(st.flag, "low_overlap");
    st.sigma_pos_m = std::sqrt(std::max(0.0, cov.bottomRightCorner<3, 3>().trace()));

    // The edge between the stamps: T_{s,k-1} T_{k-1,k} T_{s,k}⁻¹ with
    // T_s = T_stamp_reg; a right perturbation ε of T_{k-1,k} is Ad(T_{s,k}) ε
    // of the stamps' edge.
    const Eigen::Isometry3d T_edge = T_stamp_reg_prev * T_prev_curr * scan.T_stamp_reg.inverse();
    const Matrix6d Ad = se3_adjoint(scan.T_stamp_reg);
    const Matrix6d cov_edge = Ad * cov * Ad.transpose();
    T_stamp_reg_prev = scan.T_stamp_reg;

    // Motion beyond the platform's limits, between the stamps' poses (the
    // trajectory handed on).
    const Eigen::Isometry3d T_world_curr = T_world_prev * T_prev_curr;
    const Eigen::Isometry3d T_world_curr_stamp = T_world_curr * scan.T_stamp_reg.inverse();
    if (dt > 0) {
      const Eigen::Vector3d velocity = (T_world_curr_stamp.translation() - T_world_prev_stamp.translation()) / dt;
      const double turn_rate_deg_s = rotation_angle(T_edge.linear()) / kDeg / dt;
      const bool beyond = velocity.norm() > config.limits.max_speed_m_s ||
                          (k > 1 && (velocity - velocity_prev).norm() / dt > config.limits.max_accel_m_s2) ||
                          turn_rate_deg_s > config.limits.max_turn_rate_deg_s;
      if (beyond) add_flag(st.flag, "motion_limit");
      velocity_prev = velocity;
      // The history (the constant-velocity prediction, and the prediction
      // gate's third opinion) is made of accepted registrations only: a scan
      // that kept a prediction must not vouch for that prediction.
      if (st.converged) twist_prev = smoother.update(se3_log(T_prev_curr) / dt);
      st.cv_gain = smoother.gain();
    }

    // 4. The map into L_k (eqs. 5–6: T_{k,k-1} = T_{k-1,k}⁻¹ with the
    // covariance of the inverse), then §IV-B maintenance with the scan.
    const Clock::time_point t_map = Clock::now();
    map.move(T_prev_curr.inverse(), covariance_of_inverse(T_prev_curr, cov));
    map.maintain(scan.map_points, scan.map_covariances);
    st.map_points = int(map.size());
    st.ms_map = ms_since(t_map);

    out.edges.push_back({k - 1, k, T_edge, cov_edge});
    out.trajectory.push_back({st.stamp, T_world_curr_stamp});
    T_world_prev = T_world_curr;
    T_world_prev_stamp = T_world_curr_stamp;
    st.ms = ms_since(t0);
    out.scans.push_back(st);
    progress.tick();
  }
  progress.done();
  return out;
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
  for (int a = 0; a < 6; ++a) {
    const double v1 = variance(1, a), vL = variance(L, a);
    const double q = std::max(0.0, (vL - v1) / double(L - 1));
    const double r = std::max(0.0, (double(L) * v1 - vL) / (2.0 * double(L - 1)));
    if (!(r > 0) || std::sqrt(r) <= floor_[a]) continue;
    const double P = 0.5 * (q + std::sqrt(q * q + 4 * q * r));
    K[a] = P / (P + r);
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
