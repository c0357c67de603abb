// The deskew stage: its config's check, the mode and the per-point time's
// source, and run(): the session's IMU and wheel data in, motion.tum,
// tilt_sigma.txt and deskew.json out. The motion itself: estimate_motion.cpp.
#include "stages/deskew/deskew.hpp"

#include "io/point_time.hpp"

#include <algorithm>
#include <cmath>

#include "io/json_artifact.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/files.hpp"
#include "pipeline/geometry.hpp"
#include "pipeline/log.hpp"

namespace gs::deskew {
namespace fs = std::filesystem;

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDeg = 180.0 / kPi;

nlohmann::json vec(const Eigen::Vector3d& v) { return {v.x(), v.y(), v.z()}; }

double median_interval(const std::vector<double>& t) {
  if (t.size() < 2) return 0.0;
  std::vector<double> d(t.size() - 1);
  for (size_t i = 1; i < t.size(); ++i) d[i - 1] = t[i] - t[i - 1];
  std::nth_element(d.begin(), d.begin() + long(d.size() / 2), d.end());
  return d[d.size() / 2];
}

template <class S>
std::vector<double> stamps_of(const std::vector<S>& samples) {
  std::vector<double> t;
  t.reserve(samples.size());
  for (const auto& s : samples) t.push_back(s.t);
  return t;
}

nlohmann::json innovation_json(const InnovationStats& s, const char* const names[3]) {
  nlohmann::json per = nlohmann::json::object();
  for (int i = 0; i < 3; ++i) {
    if (s.n(i) == 0) continue;
    const double mean = s.sum(i) / s.n(i);
    per[names[i]] = {{"updates", size_t(s.n(i))},
                     {"mean_m_s", mean},
                     {"rms_m_s", std::sqrt(s.sum_sq(i) / s.n(i))}};
  }
  return {{"updates", s.updates},
          {"rejected", s.rejected},
          {"nis_mean", s.updates ? s.nis_sum / double(s.updates) : 0.0},
          {"nis_mean_per_dof", s.dof_sum > 0 ? s.nis_sum / s.dof_sum : 0.0},
          {"components", per}};
}

}  // namespace

void DeskewConfig::validate() const {
  const auto positive = [](const char* key, double v) {
    if (!(v > 0.0)) throw ConfigError(strf("deskew.%s must be > 0, got %g", key, v));
  };
  positive("init_window_s", init_window_s);
  positive("still_gyro_rad_s", still_gyro_rad_s);
  positive("still_accel_m_s2", still_accel_m_s2);
  positive("still_speed_m_s", still_speed_m_s);
  positive("gyro_noise_rad_s_sqrt_hz", gyro_noise_rad_s_sqrt_hz);
  positive("accel_noise_m_s2_sqrt_hz", accel_noise_m_s2_sqrt_hz);
  positive("gyro_bias_walk_rad_s2_sqrt_hz", gyro_bias_walk_rad_s2_sqrt_hz);
  positive("accel_bias_walk_m_s3_sqrt_hz", accel_bias_walk_m_s3_sqrt_hz);
  positive("init_gyro_bias_sigma_rad_s", init_gyro_bias_sigma_rad_s);
  positive("init_accel_bias_sigma_m_s2", init_accel_bias_sigma_m_s2);
  positive("wheel_speed_sigma_m_s", wheel_speed_sigma_m_s);
  positive("gyro_axis_error_sigma", gyro_axis_error_sigma);
  if (!(gyro_axis_error_max >= 0)) throw ConfigError("deskew.gyro_axis_error_max must be >= 0");
  if (!(output_tilt_blend_s >= 0.0))
    throw ConfigError(strf("deskew.output_tilt_blend_s must be >= 0, got %g", output_tilt_blend_s));
  if (!(noise_adapt_s >= 0.0)) throw ConfigError(strf("deskew.noise_adapt_s must be >= 0, got %g", noise_adapt_s));
  if (!(noise_scale_max >= 1.0))
    throw ConfigError(strf("deskew.noise_scale_max must be >= 1, got %g", noise_scale_max));
  positive("nhc_sigma_m_s", nhc_sigma_m_s);
  positive("max_imu_gap_s", max_imu_gap_s);
  if (!(output_blend_s >= 0.0))
    throw ConfigError(strf("deskew.output_blend_s must be >= 0, got %g", output_blend_s));
  if (!(gate_chi2 >= 0.0)) throw ConfigError(strf("deskew.gate_chi2 must be >= 0, got %g", gate_chi2));
}

ModeChoice resolve_mode(const std::string& requested, const io::Session& session) {
  const io::SessionMeta& m = session.meta;
  const bool sensors = !session.imu_csv.empty() || !session.wheel_csv.empty();
  if (requested == "imu") {
    if (!sensors)
      throw InputError(session.dir / "session.yaml",
                       "deskew.mode is imu, but the session has neither imu.csv nor wheel.csv "
                       "(use deskew.mode: auto, cv or off)");
    return {"imu", "deskew.mode is imu"};
  }
  if (requested == "cv") return {"cv", "deskew.mode is cv"};
  if (requested == "off") return {"off", "deskew.mode is off"};
  if (m.lidar.deskewed)
    return {"off", "auto: the scans are already motion-compensated (lidar.deskewed)"};
  if (sensors)
    return {"imu", std::string("auto: the session has ") +
                       (!session.imu_csv.empty() && !session.wheel_csv.empty() ? "IMU and wheel data"
                        : !session.imu_csv.empty()                             ? "IMU data"
                                                                               : "wheel data")};
  return {"cv", "auto: the session has no IMU or wheel data"};
}

PointTimeSource point_time_source(const io::LidarModel& lidar) {
  const io::PointTime t = io::point_time_of(lidar);
  if (t == io::PointTime::recorded) return {"recorded", "the scans carry per-point time 't'"};
  if (t == io::PointTime::azimuth)
    return {"azimuth",
            strf("no per-point time: it is derived from each point's azimuth (spin %s, start "
                 "azimuth %g deg, %g Hz; io::azimuth_times, on read in every stage)",
                 lidar.spin.c_str(), lidar.start_azimuth_deg, lidar.rate_hz)};
  return {"none", lidar.deskewed ? "the scans are already motion-compensated"
                                 : "no per-point time and not a spinning sensor: the scans pass through uncompensated"};
}

nlohmann::json run(const DeskewConfig& config, StageContext& ctx) {
  config.validate();
  const io::Session session = io::open_session(ctx.session);
  const io::SessionMeta& meta = session.meta;
  if (session.kind == io::SessionKind::native) {
    ctx.qa.input(session.dir / "session.yaml", "session");
    if (fs::exists(session.dir / "lidar" / "stamps.txt"))
      ctx.qa.input(session.dir / "lidar" / "stamps.txt", "stamps");
  } else {
    ctx.qa.input(session.dir / "times.txt", "stamps");
  }

  const ModeChoice mode = resolve_mode(config.mode, session);
  const PointTimeSource point_time = point_time_source(meta.lidar);
  log::info("mode " + mode.mode + " (" + mode.reason + ")");

  const double sweep_s = meta.lidar.rate_hz > 0 ? 1.0 / meta.lidar.rate_hz : 0.1;
  nlohmann::json doc;
  doc["mode"] = mode.mode;
  doc["mode_requested"] = config.mode;
  doc["reason"] = mode.reason;
  doc["point_time"] = {{"source", point_time.source},
                       {"note", point_time.note},
                       {"spin", meta.lidar.spin},
                       {"start_azimuth_deg", meta.lidar.start_azimuth_deg}};
  doc["scans"] = {{"count", session.size()},
                  {"sweep_s", sweep_s},
                  {"first_stamp_s", session.stamps.front()},
                  {"last_stamp_s", session.stamps.back()}};

  const fs::path motion_file = ctx.out / "motion.tum";
  const fs::path tilt_file = ctx.out / "tilt_sigma.txt";
  std::vector<io::ImuSample> imu;
  std::vector<io::WheelSample> wheel;
  if (mode.mode == "imu") {
    if (!session.imu_csv.empty()) {
      ctx.qa.input(session.imu_csv, "imu");
      imu = io::read_imu(session.imu_csv);
    }
    if (!session.wheel_csv.empty()) {
      ctx.qa.input(session.wheel_csv, "wheel");
      wheel = io::read_wheel(session.wheel_csv);
    }
  }
  const auto sensor_json = [&](bool present, double meta_rate, const std::vector<double>& t) {
    nlohmann::json j = {{"present", present}, {"used", !t.empty()}, {"samples", t.size()},
                        {"rate_hz_session", meta_rate}};
    const double dt = median_interval(t);
    j["rate_hz_measured"] = dt > 0 ? 1.0 / dt : 0.0;
    j["first_s"] = t.empty() ? 0.0 : t.front();
    j["last_s"] = t.empty() ? 0.0 : t.back();
    return j;
  };
  doc["imu"] = sensor_json(!session.imu_csv.empty(), meta.imu_rate_hz, stamps_of(imu));
  doc["wheel"] = sensor_json(!session.wheel_csv.empty(), meta.wheel_rate_hz, stamps_of(wheel));

  if (mode.mode != "imu") {
    // A motion.tum of an earlier imu run must not outlive it.
    fs::remove(motion_file);
    fs::remove(tilt_file);
    doc["compensation"] =
        mode.mode == "cv"
            ? "the odometry compensates each scan with a constant-velocity model from the previous "
              "scans' motion"
            : "none: the scans are used as recorded";
    doc["motion_file"] = nullptr;
    doc["estimator"] = "none";
    doc["filter"] = nullptr;
    doc["coverage"] = nullptr;
    if (mode.mode == "off" && !meta.lidar.deskewed && config.mode == "off")
      ctx.qa.warn("deskew.mode is off but the scans are raw sweeps: they stay motion-distorted");
  } else {
    if (meta.lidar.deskewed)
      ctx.qa.warn("deskew.mode is imu but the scans are already motion-compensated "
                  "(lidar.deskewed): they will be compensated twice");
    if (point_time.source == "none")
      ctx.qa.warn("the scans carry no per-point time and the sensor is not spinning: they pass "
                  "through uncompensated (motion.tum still gives the odometry its prior)");
    MotionResult motion = estimate_motion(imu, wheel, meta.T_base_imu, meta.T_base_lidar, config,
                                          session.imu_csv);
    const FilterReport& rep = motion.report;
    for (const auto& w : rep.warnings) ctx.qa.warn(w);

    // Every sweep [stamp, stamp + sweep] inside the motion's time span?
    const double m0 = motion.T_odom_lidar.front().stamp, m1 = motion.T_odom_lidar.back().stamp;
    size_t covered = 0;
    for (double s : session.stamps)
      if (s >= m0 && s + sweep_s <= m1) ++covered;
    const size_t uncovered = session.size() - covered;
    if (covered == 0)
      throw InputError(!session.imu_csv.empty() ? session.imu_csv : session.wheel_csv,
                       strf("covers %.6f .. %.6f s, but no scan's sweep lies inside (scans %.6f .. "
                            "%.6f s): different clocks?",
                            m0, m1, session.stamps.front(), session.stamps.back() + sweep_s));
    if (uncovered) {
      ctx.qa.warn(strf("%zu of %zu scans' sweeps reach outside the motion (%.6f .. %.6f s): the "
                       "motion is held at its ends there",
                       uncovered, session.size(), m0, m1));
      // Held: the end poses repeated at the first stamp and the last sweep's
      // end, so that every reader of motion.tum covers every scan (an IMU
      // whose clock starts after the LiDAR's, issue 14's matrix).
      auto& poses = motion.T_odom_lidar;
      auto& sigma = motion.tilt_sigma_deg;
      const double first = session.stamps.front(), last = session.stamps.back() + sweep_s;
      if (first < m0) {
        poses.insert(poses.begin(), {first, poses.front().T});
        if (!sigma.empty()) sigma.insert(sigma.begin(), sigma.front());
      }
      if (last > m1) {
        poses.push_back({last, poses.back().T});
        if (!sigma.empty()) sigma.push_back(sigma.back());
      }
    }
    io::write_tum(motion_file, motion.T_odom_lidar);
    ctx.qa.output(motion_file);
    if (!motion.tilt_sigma_deg.empty()) {
      // The tilt's uncertainty beside the motion, for optimize's tilt priors.
      std::string text = "# stamp tilt_sigma_deg: the EKF's 1 sigma of roll/pitch against gravity at each motion.tum pose\n";
      for (size_t i = 0; i < motion.tilt_sigma_deg.size(); ++i)
        text += strf("%.9f %.6f\n", motion.T_odom_lidar[i].stamp, motion.tilt_sigma_deg[i]);
      write_file_atomic(tilt_file, text);
      ctx.qa.output(tilt_file);
      double worst = 0;
      for (double v : motion.tilt_sigma_deg) worst = std::max(worst, v);
      ctx.qa.quality()["tilt_sigma_deg"] = {{"first", motion.tilt_sigma_deg.front()},
                                            {"last", motion.tilt_sigma_deg.back()},
                                            {"max", worst}};
    }

    doc["compensation"] =
        "later stages compensate each scan on read from motion.tum: p_stamp = T(stamp)^-1 "
        "T(stamp + t) p";
    doc["motion_file"] = "motion.tum";
    doc["motion_frame"] =
        "T_odom_lidar; odom is gravity-aligned (z up), at the IMU's position and heading (yaw 0) "
        "at its first sample";
    doc["estimator"] = rep.estimator;
    doc["coverage"] = {{"motion_first_s", m0}, {"motion_last_s", m1}, {"poses", motion.T_odom_lidar.size()},
                       {"scans_covered", covered}, {"scans_not_covered", uncovered}};
    if (rep.estimator == "wheel-dead-reckoning") {
      doc["filter"] = nullptr;
    } else {
      static const char* const kNames[3] = {"forward", "lateral", "vertical"};
      const NominalState& xf = rep.final_state;
      doc["filter"] = {
          {"initialization",
           {{"still", rep.still_at_start},
            {"moving", rep.moving_start},
            {"window_s", config.init_window_s},
            {"samples", rep.init_samples},
            {"gravity_m_s2", rep.gravity_m_s2},
            {"roll_deg", rep.roll_deg},
            {"pitch_deg", rep.pitch_deg},
            {"gyro_bias_rad_s", vec(rep.gyro_bias_init_rad_s)}}},
          {"wheel_updates", innovation_json(rep.wheel, kNames)},
          {"nhc_only_updates", innovation_json(rep.nhc_only, kNames)},
          {"wheel_samples_used", rep.wheel_samples_used},
          {"imu_gaps", rep.imu_gaps},
          {"max_imu_interval_s", rep.max_imu_interval_s},
          {"max_speed_m_s", rep.max_speed_m_s},
          {"noise_scale", {{"max", rep.noise_scale_max},
                           {"mean", rep.noise_scale_mean},
                           {"final", rep.noise_scale_final},
                           {"bound", config.noise_scale_max}}},
          {"output_offset", {{"blend_s", config.output_blend_s},
                             {"tilt_blend_s", config.output_tilt_blend_s},
                             {"max_m", rep.max_output_offset_m},
                             {"max_deg", rep.max_output_offset_deg}}},
          {"final",
           {{"gyro_bias_rad_s", vec(xf.gyro_bias_rad_s)},
            {"gyro_bias_sigma_rad_s", vec(rep.final_sigma.segment<3>(kBg))},
            {"accel_bias_m_s2", vec(xf.accel_bias_m_s2)},
            {"accel_bias_sigma_m_s2", vec(rep.final_sigma.segment<3>(kBa))},
            {"gyro_axis_error", vec(xf.gyro_axis_error)},
            {"gyro_axis_error_sigma", vec(rep.final_sigma.segment<3>(kKg))},
            {"gyro_axis_error_clamped_updates", rep.axis_error_clamped},
            {"position_sigma_m", vec(rep.final_sigma.segment<3>(kPos))},
            {"attitude_sigma_deg", vec(rep.final_sigma.segment<3>(kTheta) * kDeg)},
            {"position_m", vec(xf.p_odom_imu)}}}};
      ctx.qa.quality()["nis_mean_per_dof"] =
          doc["filter"]["wheel_updates"]["nis_mean_per_dof"].get<double>();
      ctx.qa.quality()["gyro_bias_rad_s"] = vec(xf.gyro_bias_rad_s);
      ctx.qa.quality()["accel_bias_m_s2"] = vec(xf.accel_bias_m_s2);
      ctx.qa.quality()["still_at_start"] = rep.still_at_start;
      ctx.qa.quality()["moving_start"] = rep.moving_start;
      ctx.qa.quality()["gyro_axis_error"] = vec(xf.gyro_axis_error);
      ctx.qa.quality()["noise_scale"] = doc["filter"]["noise_scale"];
      ctx.qa.count("velocity_updates", double(rep.wheel.updates + rep.nhc_only.updates));
      ctx.qa.count("velocity_updates_rejected", double(rep.wheel.rejected + rep.nhc_only.rejected));
      ctx.qa.count("imu_gaps", double(rep.imu_gaps));
    }
    ctx.qa.count("motion_poses", double(motion.T_odom_lidar.size()));
    ctx.qa.count("scans_not_covered", double(uncovered));
  }
  if (point_time.source == "none" && mode.mode == "cv")
    ctx.qa.warn("the scans carry no per-point time and the sensor is not spinning: they pass "
                "through uncompensated");

  ctx.qa.count("scans", double(session.size()));
  ctx.qa.count("imu_samples", double(imu.size()));
  ctx.qa.count("wheel_samples", double(wheel.size()));
  ctx.qa.quality()["mode"] = mode.mode;
  ctx.qa.quality()["mode_reason"] = mode.reason;
  ctx.qa.quality()["point_time"] = point_time.source;
  ctx.qa.quality()["estimator"] = doc["estimator"];

  const fs::path json_file = ctx.out / "deskew.json";
  io::write_artifact(json_file, doc, "groundslam.deskew", 1);
  ctx.qa.output(json_file);
  doc["schema"] = "groundslam.deskew";
  doc["version"] = 1;
  return doc;
}

}  // namespace gs::deskew
