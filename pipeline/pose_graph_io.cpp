// The pose graph on disk (pose_graph.hpp): the graph, its landmarks in the
// world and its statistics as JSON. No Ceres here.
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "pipeline/errors.hpp"
#include "pipeline/json_int.hpp"
#include "pipeline/plane.hpp"
#include "pipeline/pose_graph.hpp"
#include "pipeline/pose_graph_block.hpp"

namespace gs::pose_graph {
using namespace internal;

// ---------------------------------------------------------------------------
// JSON.

nlohmann::json pose_json(const Eigen::Isometry3d& T) {
  const PoseBlock b = to_block(T);
  return nlohmann::json::array({b[0], b[1], b[2], b[3], b[4], b[5], b[6]});
}

namespace {
template <int R, int C>
nlohmann::json mat_json(const Eigen::Matrix<double, R, C>& m) {
  nlohmann::json a = nlohmann::json::array();
  for (int r = 0; r < R; ++r)
    for (int c = 0; c < C; ++c) a.push_back(m(r, c));
  return a;
}

template <int R, int C>
Eigen::Matrix<double, R, C> mat_from(const nlohmann::json& j, const std::filesystem::path& file,
                                     const std::string& where) {
  if (!j.is_array() || j.size() != size_t(R * C))
    throw InputError(file, where + ": expected " + std::to_string(R * C) + " numbers");
  Eigen::Matrix<double, R, C> m;
  for (int r = 0; r < R; ++r)
    for (int c = 0; c < C; ++c) m(r, c) = j.at(size_t(r * C + c)).get<double>();
  return m;
}

Eigen::Isometry3d pose_from(const nlohmann::json& j, const std::filesystem::path& file, const std::string& where) {
  const Eigen::Matrix<double, 7, 1> v = mat_from<7, 1>(j, file, where);
  const Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
  if (!(std::abs(q.norm() - 1.0) < 1e-3)) throw InputError(file, where + ": quaternion is not unit");
  return make_pose(v.head<3>(), q.normalized());
}

nlohmann::json edges_json(const std::vector<RelativeEdge>& edges) {
  nlohmann::json a = nlohmann::json::array();
  for (const RelativeEdge& e : edges)
    a.push_back({{"from", e.from}, {"to", e.to}, {"T_from_to", pose_json(e.T_from_to)}, {"cov", mat_json<6, 6>(e.cov)}});
  return a;
}

std::vector<RelativeEdge> edges_from(const nlohmann::json& a, const std::filesystem::path& file,
                                     const std::string& kind) {
  std::vector<RelativeEdge> out;
  for (const auto& e : a) {
    RelativeEdge edge;
    edge.from = json_int(e, "from", file, kind + " edge " + std::to_string(out.size()));
    edge.to = json_int(e, "to", file, kind + " edge " + std::to_string(out.size()));
    const std::string where = kind + " edge " + std::to_string(edge.from) + "->" + std::to_string(edge.to);
    edge.T_from_to = pose_from(e.at("T_from_to"), file, where);
    edge.cov = mat_from<6, 6>(e.at("cov"), file, where + " cov");
    out.push_back(edge);
  }
  return out;
}
}  // namespace

nlohmann::json landmarks_world_json(const Graph& graph) {
  const auto vec = [](const Eigen::Vector3d& v) { return nlohmann::json::array({v.x(), v.y(), v.z()}); };
  nlohmann::json out = nlohmann::json::array();
  for (const PlaneLandmark& lm : graph.landmarks) {
    const Eigen::Isometry3d& T_w_a = graph.T_world_kf[size_t(lm.anchor)];
    const HessePlane h = hesse_from_cp(lm.cp_anchor);
    Eigen::Vector3d n_w = T_w_a.linear() * h.n;
    double d_w = h.d + n_w.dot(T_w_a.translation());  // eq. (3), into the world
    if (n_w.z() < 0) n_w = -n_w, d_w = -d_w;
    out.push_back({{"id", lm.id},
                   {"anchor_keyframe", lm.anchor},
                   {"floor", lm.floor >= 0 ? nlohmann::json(lm.floor) : nlohmann::json()},
                   {"cp_anchor", vec(lm.cp_anchor)},
                   {"cp_world", vec(d_w * n_w)},
                   {"normal_world", vec(n_w)},
                   {"offset_m", d_w},
                   {"observations", lm.observations.size()}});
  }
  return out;
}

nlohmann::json graph_to_json(const Graph& graph) {
  nlohmann::json j;
  j["keyframes"] = nlohmann::json::array();
  for (const Eigen::Isometry3d& T : graph.T_world_kf) j["keyframes"].push_back(pose_json(T));
  j["odometry"] = edges_json(graph.odometry);
  j["loops"] = edges_json(graph.loops);
  j["landmarks"] = nlohmann::json::array();
  for (const PlaneLandmark& lm : graph.landmarks) {
    nlohmann::json obs = nlohmann::json::array();
    for (const PlaneObservation& o : lm.observations)
      obs.push_back({{"keyframe", o.keyframe}, {"cp_kf", mat_json<3, 1>(o.cp_kf)}, {"cov", mat_json<3, 3>(o.cov)}});
    j["landmarks"].push_back({{"id", lm.id},
                              {"anchor", lm.anchor},
                              {"floor", lm.floor},
                              {"cp_anchor", mat_json<3, 1>(lm.cp_anchor)},
                              {"observations", obs}});
  }
  j["tilts"] = nlohmann::json::array();
  for (const TiltObservation& o : graph.tilts)
    j["tilts"].push_back({{"keyframe", o.keyframe},
                          {"up_kf", mat_json<3, 1>(o.up_kf)},
                          {"up_world", mat_json<3, 1>(o.up_world)},
                          {"sigma_deg", o.sigma_rad * kRadToDeg}});
  return j;
}

Graph graph_from_json(const nlohmann::json& j, const std::filesystem::path& file) {
  Graph g;
  try {
    for (const auto& p : j.at("keyframes"))
      g.T_world_kf.push_back(pose_from(p, file, "graph key-frame " + std::to_string(g.T_world_kf.size())));
    g.odometry = edges_from(j.at("odometry"), file, "odometry");
    g.loops = edges_from(j.at("loops"), file, "loop");
    for (const auto& l : j.at("landmarks")) {
      PlaneLandmark lm;
      lm.id = json_int(l, "id", file, "landmark " + std::to_string(g.landmarks.size()));
      const std::string where = "landmark " + std::to_string(lm.id);
      lm.anchor = json_int(l, "anchor", file, where);
      lm.floor = json_int(l, "floor", file, where);
      lm.cp_anchor = mat_from<3, 1>(l.at("cp_anchor"), file, where + " cp_anchor");
      for (const auto& o : l.at("observations")) {
        PlaneObservation ob;
        ob.keyframe = json_int(o, "keyframe", file, where);
        ob.cp_kf = mat_from<3, 1>(o.at("cp_kf"), file, where + " cp_kf");
        ob.cov = mat_from<3, 3>(o.at("cov"), file, where + " cov");
        lm.observations.push_back(ob);
      }
      g.landmarks.push_back(lm);
    }
    if (j.contains("tilts"))
      for (const auto& t : j.at("tilts")) {
        TiltObservation o;
        o.keyframe = json_int(t, "keyframe", file, "tilt prior");
        o.up_kf = mat_from<3, 1>(t.at("up_kf"), file, "tilt prior up_kf");
        o.up_world = mat_from<3, 1>(t.at("up_world"), file, "tilt prior up_world");
        o.sigma_rad = t.at("sigma_deg").get<double>() / kRadToDeg;
        g.tilts.push_back(o);
      }
  } catch (const nlohmann::json::exception& e) {
    throw InputError(file, std::string("malformed pose graph: ") + e.what());
  }
  try {
    validate(g);
  } catch (const std::invalid_argument& e) {
    throw InputError(file, std::string("inconsistent pose graph: ") + e.what());
  }
  return g;
}

nlohmann::json stats_to_json(const GraphStats& stats) {
  auto one = [](const FactorStats& s, bool pose) {
    nlohmann::json j = {{"count", s.count},           {"chi2_sum", s.chi2_sum}, {"chi2_mean", s.chi2_mean},
                        {"chi2_median", s.chi2_median}, {"chi2_max", s.chi2_max}};
    if (pose) {
      j["rms_translation_m"] = s.rms_translation_m;
      j["rms_rotation_deg"] = s.rms_rotation_deg;
    } else {
      j["rms_m"] = s.rms_m;
      j["max_m"] = s.max_m;
    }
    return j;
  };
  return {{"odometry", one(stats.odometry, true)},
          {"loops", one(stats.loops, true)},
          {"planes", one(stats.planes, false)},
          {"tilts", one(stats.tilts, true)},
          {"parallel_floors", one(stats.parallel, true)},
          {"total_chi2", stats.total_chi2}};
}

}  // namespace gs::pose_graph
