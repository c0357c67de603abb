// WORK/keyframe-export/keyframes.json (schema groundslam.keyframes, version 1,
// output_schema/keyframes.schema.json) and the local maps beside it
// (kf_NNNNNN.pcd, the key-frame's LiDAR frame, per-point covariance fields
// cxx cxy cxz cyy cyz czz [m²]).
//
//   {"schema": "groundslam.keyframes", "version": 1,
//    "keyframes": [{"id", "scan", "stamp", "T_world_kf": [tx,ty,tz,qx,qy,qz,qw]}],
//    "edges": [{"from", "to", "T_from_to": [7], "cov": [36]}]}
//
// An edge's cov is the covariance of T_from_to as a right perturbation
// [ω, v] (row-major 6×6). Header-only: readers of several stages share it.
#pragma once

#include <Eigen/Geometry>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/json_artifact.hpp"
#include "pipeline/errors.hpp"
#include "pipeline/geometry.hpp"

namespace gs::io {

struct Keyframe {
  int id = 0;                                                    // 0, 1, ... in scan order
  int scan = 0;                                                  // index of its scan in the session
  double stamp = 0.0;                                            // the scan's stamp [s]
  Eigen::Isometry3d T_world_kf = Eigen::Isometry3d::Identity();  // odometry pose of its LiDAR frame
};

struct KeyframeEdge {
  int from = 0, to = 0;                                         // key-frame ids
  Eigen::Isometry3d T_from_to = Eigen::Isometry3d::Identity();  // p_from = T_from_to p_to
  Matrix6d cov = Matrix6d::Identity();                          // of T_from_to, right perturbation [ω, v]
};

struct Keyframes {
  std::vector<Keyframe> keyframes;
  std::vector<KeyframeEdge> edges;  // consecutive key-frames, composed along the odometry chain
};

inline nlohmann::json pose_to_json(const Eigen::Isometry3d& T) {
  const Eigen::Quaterniond q(T.linear());
  const Eigen::Vector3d t = T.translation();
  return nlohmann::json::array({t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w()});
}

inline Eigen::Isometry3d pose_from_json(const nlohmann::json& j, const std::filesystem::path& file,
                                        const std::string& where) {
  if (!j.is_array() || j.size() != 7)
    throw InputError(file, where + ": a pose must be [tx, ty, tz, qx, qy, qz, qw]");
  double v[7];
  for (int i = 0; i < 7; ++i) {
    if (!j[i].is_number()) throw InputError(file, where + ": pose element " + std::to_string(i) + " is not a number");
    v[i] = j[i].get<double>();
  }
  Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
  if (!(std::abs(q.norm() - 1.0) < 1e-3))
    throw InputError(file, where + ": the pose's quaternion is not unit");
  return make_pose({v[0], v[1], v[2]}, q.normalized());
}

template <int R, int C>
nlohmann::json matrix_to_json(const Eigen::Matrix<double, R, C>& m) {
  nlohmann::json a = nlohmann::json::array();
  for (int r = 0; r < R; ++r)
    for (int c = 0; c < C; ++c) a.push_back(m(r, c));
  return a;
}

template <int R, int C>
Eigen::Matrix<double, R, C> matrix_from_json(const nlohmann::json& j,
                                             const std::filesystem::path& file,
                                             const std::string& where) {
  if (!j.is_array() || j.size() != size_t(R * C))
    throw InputError(file, where + ": expected " + std::to_string(R * C) + " numbers (row-major)");
  Eigen::Matrix<double, R, C> m;
  for (int r = 0; r < R; ++r)
    for (int c = 0; c < C; ++c) {
      const auto& e = j[size_t(r * C + c)];
      if (!e.is_number()) throw InputError(file, where + ": element " + std::to_string(r * C + c) + " is not a number");
      m(r, c) = e.get<double>();
    }
  return m;
}

inline std::filesystem::path local_map_path(const std::filesystem::path& dir, int keyframe_id) {
  char name[32];
  std::snprintf(name, sizeof name, "kf_%06d.pcd", keyframe_id);
  return dir / name;
}

inline Keyframes read_keyframes(const std::filesystem::path& file) {
  const nlohmann::json doc = read_artifact(file, "groundslam.keyframes", 1);
  Keyframes out;
  try {
    for (const auto& k : doc.at("keyframes")) {
      Keyframe kf;
      kf.id = json_int(k, "id", file, "key-frame " + std::to_string(out.keyframes.size()), 0);
      kf.scan = json_int(k, "scan", file, "key-frame " + std::to_string(kf.id), 0);
      kf.stamp = k.at("stamp").get<double>();
      kf.T_world_kf = pose_from_json(k.at("T_world_kf"), file, "key-frame " + std::to_string(kf.id));
      if (kf.id != int(out.keyframes.size()))
        throw InputError(file, "key-frame ids must be 0, 1, ... in order; got " + std::to_string(kf.id));
      out.keyframes.push_back(kf);
    }
    for (const auto& e : doc.at("edges")) {
      KeyframeEdge edge;
      edge.from = json_int(e, "from", file, "edge " + std::to_string(out.edges.size()), 0);
      edge.to = json_int(e, "to", file, "edge " + std::to_string(out.edges.size()), 0);
      const std::string where = "edge " + std::to_string(edge.from) + "->" + std::to_string(edge.to);
      if (edge.from < 0 || edge.to < 0 || edge.from >= int(out.keyframes.size()) ||
          edge.to >= int(out.keyframes.size()))
        throw InputError(file, where + ": names a key-frame that does not exist");
      edge.T_from_to = pose_from_json(e.at("T_from_to"), file, where);
      edge.cov = matrix_from_json<6, 6>(e.at("cov"), file, where + " cov");
      out.edges.push_back(edge);
    }
  } catch (const nlohmann::json::exception& e) {
    throw InputError(file, std::string("malformed key-frames: ") + e.what());
  }
  return out;
}

inline nlohmann::json keyframes_to_json(const Keyframes& kfs) {
  nlohmann::json doc = {{"schema", "groundslam.keyframes"}, {"version", 1},
                        {"keyframes", nlohmann::json::array()}, {"edges", nlohmann::json::array()}};
  for (const Keyframe& k : kfs.keyframes)
    doc["keyframes"].push_back(
        {{"id", k.id}, {"scan", k.scan}, {"stamp", k.stamp}, {"T_world_kf", pose_to_json(k.T_world_kf)}});
  for (const KeyframeEdge& e : kfs.edges)
    doc["edges"].push_back({{"from", e.from}, {"to", e.to}, {"T_from_to", pose_to_json(e.T_from_to)},
                            {"cov", matrix_to_json<6, 6>(e.cov)}});
  return doc;
}

inline void write_keyframes(const std::filesystem::path& file, const Keyframes& kfs) {
  write_artifact(file, keyframes_to_json(kfs), "groundslam.keyframes", 1);
}

}  // namespace gs::io
