// keyframe-export's stage: key-frame selection, the covariance along the
// chain, edges.json, the inputs' checks and run(), which replays the sliding
// map over the scans and writes keyframes.json and the local maps. The
// replay's settings: replay_settings.cpp; its worker threads: replay.hpp.
#include "stages/keyframe-export/keyframe_export.hpp"

#include <omp.h>

#include <Eigen/Cholesky>
#include <algorithm>
#include <cmath>

#include "io/json_artifact.hpp"
#include "io/local_map.hpp"
#include "io/pcd.hpp"
#include "io/scan_reader.hpp"
#include "io/session.hpp"
#include "pipeline/parallel.hpp"
#include "pipeline/config.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "stages/keyframe-export/replay.hpp"

namespace gs::keyframe_export {
namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {
constexpr double kDeg = M_PI / 180.0;
constexpr double kStampTolerance_s = 1e-4;  // trajectory stamps vs the session's
}  // namespace

void KeyframeExportConfig::validate() const {
  if (!(keyframes.distance_m > 0)) throw ConfigError("keyframe-export.keyframes.distance_m must be > 0");
  if (!(keyframes.angle_deg > 0)) throw ConfigError("keyframe-export.keyframes.angle_deg must be > 0");
  if (!(keyframes.time_s >= 0)) throw ConfigError("keyframe-export.keyframes.time_s must be >= 0 (0: off)");
  sliding_map.validate("keyframe-export.sliding_map");
  if (range_sigma_m < 0 || angle_sigma_deg < 0)
    throw ConfigError("keyframe-export: range_sigma_m and angle_sigma_deg must be >= 0 (0: from the session)");
  if (min_range_m < 0 || max_range_m < 0 || (max_range_m > 0 && max_range_m <= min_range_m))
    throw ConfigError("keyframe-export: need 0 <= min_range_m < max_range_m (max_range_m 0: no limit)");
  if (!(max_edge_mismatch_m > 0) || !(max_edge_mismatch_deg > 0))
    throw ConfigError("keyframe-export: max_edge_mismatch_m and max_edge_mismatch_deg must be > 0");
}

// ---------------------------------------------------------------------------
// Key-frame selection.

std::vector<int> select_keyframes(const io::Trajectory& trajectory, const KeyframeThresholds& th) {
  std::vector<int> scans;
  if (trajectory.empty()) return scans;
  scans.push_back(0);  // scan 0 is a key-frame (DESIGN.md)
  const double max_angle_rad = th.angle_deg * kDeg;
  for (size_t i = 1; i < trajectory.size(); ++i) {
    const io::StampedPose& kf = trajectory[size_t(scans.back())];
    // The scan's LiDAR frame in the last key-frame's: T_kf_scan = T_world_kf⁻¹ T_world_scan.
    const Eigen::Isometry3d T_kf_scan = kf.T.inverse() * trajectory[i].T;
    const bool far = T_kf_scan.translation().norm() >= th.distance_m;
    const bool turned = rotation_angle(T_kf_scan.linear()) >= max_angle_rad;
    const bool late = th.time_s > 0 && trajectory[i].stamp - kf.stamp >= th.time_s;
    if (far || turned || late) scans.push_back(int(i));
  }
  return scans;
}

// ---------------------------------------------------------------------------
// Covariance along the chain.

// A scan edge's covariance without its rotation–translation cross terms.
static Matrix6d decoupled(const Matrix6d& cov) {
  Matrix6d c = cov;
  c.topRightCorner<3, 3>().setZero();
  c.bottomLeftCorner<3, 3>().setZero();
  return c;
}

Matrix6d compose_covariance(const Eigen::Isometry3d& T_bc, const Matrix6d& cov_ab, const Matrix6d& cov_bc) {
  // T_ab Exp(ξ_ab) T_bc Exp(ξ_bc) = T_ab T_bc Exp(Ad(T_bc⁻¹) ξ_ab) Exp(ξ_bc)
  // ⇒ ξ_ac ≈ Ad(T_bc)⁻¹ ξ_ab + ξ_bc (first order, independent ξ_ab, ξ_bc).
  const Matrix6d A = se3_adjoint(T_bc.inverse());  // = Ad(T_bc)⁻¹
  const Matrix6d cov = A * cov_ab * A.transpose() + cov_bc;
  return 0.5 * (cov + cov.transpose());
}

// ---------------------------------------------------------------------------
// edges.json of the odometry.

std::vector<OdometryEdge> read_odometry_edges(const fs::path& file) {
  const json doc = io::read_artifact(file, "groundslam.odometry_edges", 1);
  std::vector<OdometryEdge> edges;
  try {
    size_t n = 0;
    for (const json& e : doc.at("edges")) {
      OdometryEdge edge;
      edge.from = json_int(e, "from", file, strf("edge %zu", n), 0);
      edge.to = json_int(e, "to", file, strf("edge %zu", n), 0);
      const std::string where = strf("edge %zu (%d->%d)", n, edge.from, edge.to);
      edge.T_from_to = io::pose_from_json(e.at("T_from_to"), file, where);
      edge.cov = io::matrix_from_json<6, 6>(e.at("cov"), file, where + " cov");
      if (!edge.cov.allFinite() || (edge.cov - edge.cov.transpose()).norm() > 1e-9 * (1 + edge.cov.norm()) ||
          edge.cov.llt().info() != Eigen::Success)
        throw InputError(file, where + ": cov is not a symmetric positive-definite 6x6 matrix");
      edges.push_back(edge);
      ++n;
    }
  } catch (const json::exception& e) {
    throw InputError(file, std::string("malformed odometry edges: ") + e.what());
  }
  return edges;
}

void write_odometry_edges(const fs::path& file, const std::vector<OdometryEdge>& edges) {
  json doc = {{"edges", json::array()}};
  for (const OdometryEdge& e : edges)
    doc["edges"].push_back({{"from", e.from}, {"to", e.to}, {"T_from_to", io::pose_to_json(e.T_from_to)},
                            {"cov", io::matrix_to_json<6, 6>(e.cov)}});
  io::write_artifact(file, doc, "groundslam.odometry_edges", 1);
}

namespace {

// Every input checked before anything is written.
struct Inputs {
  io::Trajectory trajectory;
  std::vector<OdometryEdge> edges;
};

Inputs read_inputs(const io::Session& session, const fs::path& traj_file, const fs::path& edges_file,
                   const KeyframeExportConfig& config) {
  Inputs in;
  if (!fs::exists(traj_file)) throw InputError(traj_file, "missing: run the odometry first");
  if (!fs::exists(edges_file)) throw InputError(edges_file, "missing: run the odometry first");
  in.trajectory = io::read_tum(traj_file);
  const size_t n = session.size();
  if (in.trajectory.size() != n)
    throw InputError(traj_file, strf("%zu poses for %zu scans of %s: the odometry must give one pose per scan",
                                     in.trajectory.size(), n, session.dir.string().c_str()));
  for (size_t i = 0; i < n; ++i)
    if (std::abs(in.trajectory[i].stamp - session.stamps[i]) > kStampTolerance_s)
      throw InputError(traj_file, strf("pose %zu: stamp %.6f, but scan %zu's is %.6f", i, in.trajectory[i].stamp,
                                       i, session.stamps[i]));
  in.edges = read_odometry_edges(edges_file);
  if (in.edges.size() + 1 != n)
    throw InputError(edges_file, strf("%zu edges for %zu scans: expected one between consecutive scans",
                                      in.edges.size(), n));
  for (size_t i = 0; i + 1 < n; ++i) {
    const OdometryEdge& e = in.edges[i];
    if (e.from != int(i) || e.to != int(i + 1))
      throw InputError(edges_file, strf("edge %zu is %d->%d, expected %zu->%zu", i, e.from, e.to, i, i + 1));
    // The edge must be the trajectory's relative pose.
    const Eigen::Isometry3d T_prev_cur = in.trajectory[i].T.inverse() * in.trajectory[i + 1].T;
    const Eigen::Isometry3d D = e.T_from_to.inverse() * T_prev_cur;
    const double dt = D.translation().norm(), da = rotation_angle(D.linear()) / kDeg;
    if (dt > config.max_edge_mismatch_m || da > config.max_edge_mismatch_deg)
      throw InputError(edges_file, strf("edge %zu->%zu differs from %s's relative pose by %.4f m, %.4f deg", i,
                                        i + 1, "trajectory.tum", dt, da));
  }
  return in;
}

// OpenMP regions of the calling thread, and the pool's loops
// (pipeline/parallel.hpp) of every thread, run serially while it lives:
// the replay's own threads are the parallelism.
struct SerialLoops {
  const int omp_threads = omp_get_max_threads(), pool_threads = parallel::threads();
  SerialLoops() {
    omp_set_num_threads(1);
    parallel::set_threads(1);
  }
  ~SerialLoops() {
    omp_set_num_threads(omp_threads);
    parallel::set_threads(pool_threads);
  }
};

void remove_outputs(const fs::path& out) {
  if (!fs::is_directory(out)) return;
  fs::remove(out / "keyframes.json");
  for (const auto& entry : fs::directory_iterator(out)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind("kf_", 0) == 0 && entry.path().extension() == ".pcd") fs::remove(entry.path());
  }
}

double path_length_m(const io::Trajectory& t) {
  double d = 0;
  for (size_t i = 1; i < t.size(); ++i) d += (t[i].T.translation() - t[i - 1].T.translation()).norm();
  return d;
}

}  // namespace

Result run(const KeyframeExportConfig& config, StageContext& ctx) {
  config.validate();
  // A stale key-frame set from an earlier run must not survive a failed one.
  remove_outputs(ctx.out);

  const fs::path odo_dir = ctx.work / "odometry";
  const fs::path traj_file = odo_dir / "trajectory.tum", edges_file = odo_dir / "edges.json",
                 odo_config = odo_dir / "config.yaml";
  const io::Session session = io::open_session(ctx.session);
  if (session.size() == 0) throw InputError(ctx.session, "the session has no scans");
  const Inputs in = read_inputs(session, traj_file, edges_file, config);
  ctx.qa.input(traj_file, "odometry trajectory");
  ctx.qa.input(edges_file, "odometry edges");
  const ReplaySettings settings = replay_settings(config, odo_config, session.meta.lidar);
  if (settings.source == "odometry/config.yaml") ctx.qa.input(odo_config, "odometry config");
  else if (config.replay_settings == "odometry")
    ctx.qa.warn("no " + odo_config.string() + ": the replay uses keyframe-export's own sliding_map, "
                "vertical_angle_correction_deg, noise and range settings");
  const SlidingMapConfig& map_config = settings.sliding_map;
  const io::LidarCalibration calibration = settings.calibration_file.empty()
                                               ? io::LidarCalibration{}
                                               : io::read_lidar_calibration(settings.calibration_file);
  if (!settings.calibration_file.empty()) ctx.qa.input(settings.calibration_file, "LiDAR calibration (the odometry's)");
  const io::ScanReader reader(session, ctx.work, settings.vertical_correction_deg, calibration);
  const size_t n = session.size();

  Result result;
  const std::vector<int> kf_scans = select_keyframes(in.trajectory, config.keyframes);
  std::vector<int> kf_of_scan(n, -1);
  for (size_t k = 0; k < kf_scans.size(); ++k) kf_of_scan[size_t(kf_scans[k])] = int(k);
  const io::PcdEncoding encoding =
      config.pcd_encoding == "binary_compressed" ? io::PcdEncoding::binary_compressed : io::PcdEncoding::binary;

  std::vector<fs::path> written;
  ReplayTiming timing;
  const auto wall_start = Clock::now();
  const double cpu_start = thread_cpu_s();
  try {
    SlidingMap map(map_config);
    // Chain from the last key-frame a to scan k: T_ak (from the trajectory) and Σ_ak.
    Matrix6d cov_kf_scan = Matrix6d::Zero();
    long associated = 0, eliminated = 0, added = 0;
    Progress progress("keyframe-export", n);
    // Scans are prepared (read, decompressed, compensated, range-filtered,
    // downsampled, with their sensor covariances) by threads - 1 workers
    // ahead of this thread, which moves and maintains the map and prepares a
    // scan itself when it would wait for one; the local maps are written by
    // another thread. The replay's arithmetic is the serial one's. Its own
    // parallel loops run serially: beside busy workers their barriers stall
    // on a descheduled thread (garage on 2 cores: move + maintain 83 s
    // instead of ~20 s).
    const SerialLoops serial;
    const int threads = std::max(1, ctx.threads);
    ScanPrefetch prefetch(reader, map_config, settings, threads - 1, size_t(4 * threads));
    LocalMapWriter writer(encoding, config.local_map_covariance == "float32" ? io::LocalMapLayout::float32
                                                                             : io::LocalMapLayout::compact);
    for (size_t k = 0; k < n; ++k) {
      auto t0 = Clock::now();
      PreparedScan scan = prefetch.next();
      auto t1 = Clock::now();
      timing.wait_read_s += seconds(t0, t1);
      if (k > 0) {
        const OdometryEdge& edge = in.edges[k - 1];
        // The odometry's registration of scan k: T_{k-1}^{k} from the trajectory.
        const Eigen::Isometry3d T_prev_cur = in.trajectory[k - 1].T.inverse() * in.trajectory[k].T;
        // eqs. (5)–(6) move the map from L_{k-1} to L_k with T_cur_prev and
        // its covariance Ad(T_prev_cur) Σ Ad(T_prev_cur)ᵀ.
        map.move(T_prev_cur.inverse(), covariance_of_inverse(T_prev_cur, edge.cov));
        cov_kf_scan = compose_covariance(T_prev_cur, cov_kf_scan,
                                         config.decouple_scan_covariance ? decoupled(edge.cov) : edge.cov);
      }
      auto t2 = Clock::now();
      timing.move_s += seconds(t1, t2);
      const MaintenanceStats st = map.maintain(scan.points, scan.covariances);
      auto t3 = Clock::now();
      timing.maintain_s += seconds(t2, t3);
      associated += st.associated, eliminated += st.eliminated, added += st.added;
      const int id = kf_of_scan[k];
      if (id >= 0) {
        io::Keyframe kf;
        kf.id = id;
        kf.scan = int(k);
        kf.stamp = session.stamps[k];
        kf.T_world_kf = in.trajectory[k].T;
        if (id > 0) {
          const io::Keyframe& prev = result.keyframes.keyframes.back();
          io::KeyframeEdge e;
          e.from = prev.id;
          e.to = id;
          e.T_from_to = prev.T_world_kf.inverse() * kf.T_world_kf;  // p_from = T_from_to p_to
          e.cov = cov_kf_scan;
          result.keyframes.edges.push_back(e);
        }
        result.keyframes.keyframes.push_back(kf);
        cov_kf_scan.setZero();
        // The local map: the sliding map now, in L_k (the key-frame's LiDAR frame).
        const fs::path pcd = io::local_map_path(ctx.out, id);
        written.push_back(pcd);  // removed on a failure, whether or not its write got done
        timing.wait_write_s += writer.push(pcd, map.points(), map.covariances());
        result.map_sizes.push_back(int(map.size()));
        timing.copy_s += seconds(t3, Clock::now());
      }
      progress.tick();
    }
    writer.finish();
    progress.done();
    timing.read_s = prefetch.read_s();
    timing.prepare_s = prefetch.prepare_s();
    timing.write_s = writer.busy_s();
    ctx.qa.count("map_associated", double(associated));
    ctx.qa.count("map_eliminated", double(eliminated));
    ctx.qa.count("map_added", double(added));
  } catch (...) {
    for (const fs::path& p : written) fs::remove(p);
    throw;
  }
  timing.wall_s = seconds(wall_start, Clock::now());
  timing.main_cpu_s = thread_cpu_s() - cpu_start;

  const fs::path kf_file = ctx.out / "keyframes.json";
  io::write_keyframes(kf_file, result.keyframes);
  ctx.qa.output(kf_file);
  for (const fs::path& p : written) ctx.qa.output(p);

  // QA.
  result.distance_m = path_length_m(in.trajectory);
  const size_t nk = result.keyframes.keyframes.size();
  ctx.qa.count("scans", double(n));
  ctx.qa.count("keyframes", double(nk));
  ctx.qa.count("edges", double(result.keyframes.edges.size()));
  for (const auto& [key, value] : reader.counts().qa_counts()) ctx.qa.count(key, double(value));  // how the scans were compensated
  json& q = ctx.qa.quality();
  double sum = 0;
  int max_size = 0, min_size = result.map_sizes.empty() ? 0 : result.map_sizes.front();
  for (int s : result.map_sizes) sum += s, max_size = std::max(max_size, s), min_size = std::min(min_size, s);
  q["local_map_points_mean"] = nk ? sum / double(nk) : 0.0;
  q["local_map_points_max"] = max_size;
  q["local_map_points_min"] = min_size;
  q["distance_m"] = result.distance_m;
  q["keyframe_spacing_mean_m"] = nk > 1 ? result.distance_m / double(nk - 1) : 0.0;
  double max_sigma_t = 0, max_sigma_r = 0;
  for (const io::KeyframeEdge& e : result.keyframes.edges) {
    max_sigma_r = std::max(max_sigma_r, std::sqrt(e.cov.topLeftCorner<3, 3>().trace()));
    max_sigma_t = std::max(max_sigma_t, std::sqrt(e.cov.bottomRightCorner<3, 3>().trace()));
  }
  q["edge_sigma_translation_max_m"] = max_sigma_t;
  q["edge_sigma_rotation_max_deg"] = max_sigma_r / kDeg;
  q["motion_source"] = reader.motion_source();
  q["replay_timing_s"] = {{"wall", timing.wall_s},
                          {"main_thread_cpu", timing.main_cpu_s},
                          {"wait_for_scans", timing.wait_read_s},
                          {"move", timing.move_s},
                          {"maintain", timing.maintain_s},
                          {"copy_local_maps", timing.copy_s},
                          {"wait_for_writer", timing.wait_write_s},
                          {"read_workers", timing.read_s},
                          {"prepare_workers", timing.prepare_s},
                          {"write_thread", timing.write_s}};
  q["replay"] = {{"settings_from", settings.source},
                 {"keys_from_odometry", settings.from_odometry},
                 {"sliding_map", config::to_json(settings.sliding_map)},
                 {"vertical_correction_deg", settings.vertical_correction_deg},
                 {"range_sigma_m", settings.noise.range_sigma_m},
                 {"angle_sigma_deg", settings.noise.angle_sigma_rad / kDeg},
                 {"min_range_m", settings.min_range_m},
                 {"max_range_m", settings.max_range_m}};
  if (nk == 1) ctx.qa.warn("one key-frame only (the path stays within the thresholds): no edges");
  for (size_t k = 0; k < nk; ++k)
    if (result.map_sizes[k] == 0) ctx.qa.warn(strf("key-frame %zu: the local map is empty", k));
  log::info(strf("%zu key-frames over %zu scans, %.1f m; local maps %.0f points on average (max %d)", nk, n,
                 result.distance_m, nk ? sum / double(nk) : 0.0, max_size));
  return result;
}

}  // namespace gs::keyframe_export
