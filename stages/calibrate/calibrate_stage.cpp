// The calibrate stage: reads the floors and poses, samples the scans,
// estimates (calibrate.cpp), writes calibration.json and qa.json.
#include "stages/calibrate/calibrate.hpp"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <exception>
#include <map>
#include <set>
#include <unordered_map>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/scan_reader.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/config.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "pipeline/motion.hpp"

namespace gs::calibrate {
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

fs::path first_existing(const fs::path& work, const std::string& file, std::string* stage) {
  for (const char* st : {"loop-close", "optimize"})
    if (fs::exists(work / st / file)) {
      *stage = st;
      return work / st / file;
    }
  throw InputError(work / "loop-close" / file, "missing (and no optimize/" + file + "): calibrate runs after loop-close");
}

std::vector<FloorPlane> read_floors(const fs::path& file) {
  const json doc = io::read_artifact(file, "groundslam.keyframes_optimized", 1);
  std::vector<FloorPlane> floors;
  try {
    for (const json& l : doc.at("landmarks")) {
      FloorPlane f;
      // Ground landmarks off every floor (ramps) are kept as floor −1: a point nearer one of them
      // is not a floor point.
      f.floor = l.at("floor").is_null() ? -1 : json_int(l, "floor", file, "landmark");
      f.normal_world = io::matrix_from_json<3, 1>(l.at("normal_world"), file, "landmark normal").normalized();
      f.offset_m = l.at("offset_m").get<double>();
      floors.push_back(f);
    }
  } catch (const json::exception& e) {
    throw InputError(file, std::string("malformed landmarks: ") + e.what());
  }
  return floors;
}

io::LidarCalibration identity_for(const io::Session& session, const std::string& beams_from, int n_beams) {
  io::LidarCalibration c;
  c.beams_from = beams_from;
  if (beams_from == "nominal") c.beam_elevation_deg = session.meta.lidar.vertical_angles_deg;
  c.elevation_offset_deg.assign(size_t(n_beams), 0.0);
  return c;
}

json quality_of(const Estimate& e) {
  json q = {{"refused", e.refused}, {"reason", e.reason}, {"points", e.points}, {"scans", e.scans},
            {"groups", e.groups}, {"far_share", e.far_share}, {"incidence_p05_deg", e.incidence_p05_deg},
            {"incidence_p95_deg", e.incidence_p95_deg}};
  if (e.refused) return q;
  json beams = json::array();
  for (size_t b = 0; b < e.offset_deg.size(); ++b)
    beams.push_back({{"beam", b}, {"points", e.beam_points[b]}, {"scans", e.beam_scans[b]}, {"observed", bool(e.beam_observed[b])},
                     {"offset_deg", e.offset_deg[b]}, {"sigma_deg", e.offset_sigma_deg[b]}});
  q["common_offset_deg"] = e.common_deg;
  q["common_offset_sigma_deg"] = e.common_sigma_deg;
  q["beams"] = beams;
  q["bias"] = {{"model", "incidence_poly2"},
               {"c1_m", e.c1_m}, {"c1_sigma_m", std::sqrt(std::max(0.0, e.bias_cov(0, 0)))},
               {"c2_m", e.c2_m}, {"c2_sigma_m", std::sqrt(std::max(0.0, e.bias_cov(1, 1)))},
               {"at_45_deg_m", e.bias_at_m(45)}, {"at_45_deg_sigma_m", e.bias_sigma_at_m(45)},
               {"at_80_deg_m", e.bias_at_m(80)}, {"at_80_deg_sigma_m", e.bias_sigma_at_m(80)}};
  q["rms_before_m"] = e.rms_before_m;
  q["rms_after_m"] = e.rms_after_m;
  return q;
}

}  // namespace

void run(const CalibrateConfig& config, StageContext& ctx) {
  const io::Session session = io::open_session(ctx.session);
  ctx.qa.input(ctx.session, "session");
  // Beams: the ring column, else the nominal angles, else one beam.
  const PointCloud first = io::read_scan(session, 0);
  std::string beams_from = !first.ring.empty() ? "ring" : !session.meta.lidar.vertical_angles_deg.empty() ? "nominal" : "single";
  int n_beams = beams_from == "nominal" ? int(session.meta.lidar.vertical_angles_deg.size()) : 1;
  if (beams_from == "ring") {
    n_beams = std::max(1, session.meta.lidar.beams);
    for (uint16_t r : first.ring) n_beams = std::max(n_beams, int(r) + 1);
  }
  io::LidarCalibration cal = identity_for(session, beams_from, n_beams);
  json& q = ctx.qa.quality();
  q["enabled"] = config.enabled;
  q["beams_from"] = beams_from;
  q["beams"] = n_beams;
  const fs::path out = ctx.out / "calibration.json";
  if (!config.take_file.empty()) {
    // Pass 2 of make map PASSES=2: re-estimated from the floors of calibrated local maps, the
    // calibration came out worse than pass 1's (demo32: common offset −0.147° for −0.199°, the
    // law +73 % at 80°; pass 1's −0.202°, +10 %), and the odometry ran on pass 1's.
    cal = io::read_lidar_calibration(config.take_file);
    ctx.qa.input(config.take_file, "calibration taken (calibrate.take_file)");
    q["refused"] = false;
    q["taken_from"] = config.take_file;
    io::write_artifact(out, io::lidar_calibration_json(cal), "groundslam.lidar_calibration", 1);
    ctx.qa.output(out);
    return;
  }
  if (!config.enabled) {
    q["refused"] = false;
    io::write_artifact(out, io::lidar_calibration_json(cal), "groundslam.lidar_calibration", 1);
    ctx.qa.output(out);
    ctx.qa.warn("calibration disabled (calibrate.enabled: false): the identity calibration is written");
    return;
  }
  std::string traj_stage, floors_stage;
  const fs::path traj_file = first_existing(ctx.work, "trajectory.tum", &traj_stage);
  const fs::path floors_file = first_existing(ctx.work, "keyframes_optimized.json", &floors_stage);
  const io::Trajectory traj = io::read_tum(traj_file);
  ctx.qa.input(traj_file, "trajectory");
  ctx.qa.input(floors_file, "floor landmarks");
  if (traj.size() != session.size())
    throw InputError(traj_file, strf("%zu poses for %zu scans", traj.size(), session.size()));
  const std::vector<FloorPlane> floors = read_floors(floors_file);
  // The scans as recorded, compensated by the recorded motion; no vertical-angle correction:
  // the estimate is the sensor's whole offset.
  const io::ScanReader reader(session, ctx.work);
  if (reader.motion_source() != "none") ctx.qa.input(ctx.work / reader.motion_source(), "scan motion");

  std::vector<size_t> todo;
  const size_t stride = std::max<size_t>(1, (session.size() + size_t(config.max_scans) - 1) / size_t(config.max_scans));
  for (size_t s = 0; s < session.size(); s += stride) todo.push_back(s);
  std::vector<std::vector<GroundSample>> per_scan(todo.size());
  Progress progress("sampling the floors", todo.size());
  std::exception_ptr error;
  if (!floors.empty()) {
#pragma omp parallel for schedule(dynamic, 1)
    for (long k = 0; k < long(todo.size()); ++k) {
      try {
        const size_t s = todo[size_t(k)];
        const PointCloud raw = io::read_scan(session, s);
        const PointCloud scan = compensate(raw, reader.motion(s));
        std::vector<int> beam_of(raw.size());
        for (size_t i = 0; i < raw.size(); ++i) beam_of[i] = std::min(cal.beam(raw, i), n_beams - 1);
        sample_scan(raw, scan, beam_of, traj[s].T, floors, int(s), config, per_scan[size_t(k)]);
      } catch (...) {
#pragma omp critical(calibrate_error)
        if (!error) error = std::current_exception();
      }
      progress.tick();
    }
  }
  progress.done();
  if (error) std::rethrow_exception(error);
  std::vector<GroundSample> samples;
  for (const auto& v : per_scan) samples.insert(samples.end(), v.begin(), v.end());
  ctx.qa.count("scans_sampled", double(todo.size()));
  ctx.qa.count("floors", double(floors.size()));
  ctx.qa.count("ground_samples", double(samples.size()));

  Estimate e = estimate(samples, n_beams, config);
  if (floors.empty()) e.reason = "no floor landmarks in " + floors_file.string();
  q.update(quality_of(e));
  q["beams_from"] = beams_from;
  if (e.refused) {
    ctx.qa.warn("calibration refused, the identity is written: " + e.reason);
  } else {
    cal.identity = false;
    cal.elevation_offset_deg = e.offset_deg;
    cal.bias_c1_m = e.c1_m, cal.bias_c2_m = e.c2_m;
    log::info(strf("common elevation offset %.4f ± %.4f deg; range bias %.4f ± %.4f m at 45 deg, %.4f ± %.4f m at 80 deg",
                   e.common_deg, e.common_sigma_deg, e.bias_at_m(45), e.bias_sigma_at_m(45), e.bias_at_m(80),
                   e.bias_sigma_at_m(80)));
  }
  io::write_artifact(out, io::lidar_calibration_json(cal), "groundslam.lidar_calibration", 1);
  ctx.qa.output(out);
}

}  // namespace gs::calibrate
