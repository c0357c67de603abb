// What both importers share: extrinsics files, the staging folder, the text
// form of describe_*.
#include <unistd.h>
#include <yaml-cpp/yaml.h>

#include <cmath>
#include <cstdio>
#include <sstream>

#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "stages/import/import_detail.hpp"

namespace gs::import {
namespace fs = std::filesystem;

namespace detail {

namespace {

// One pose {translation_m: [3], quaternion_xyzw: [4]} of an extrinsics file.
Eigen::Isometry3d read_pose(const YAML::Node& node, const fs::path& file, const std::string& key) {
  if (!node.IsMap()) throw InputError(file, "'" + key + "' must be a map with translation_m and quaternion_xyzw");
  for (const auto& kv : node) {
    const std::string k = kv.first.as<std::string>();
    if (k != "translation_m" && k != "quaternion_xyzw") throw InputError(file, "unknown key '" + key + "." + k + "'");
  }
  const auto numbers = [&](const char* name, size_t n) {
    const YAML::Node v = node[name];
    if (!v || !v.IsSequence() || v.size() != n)
      throw InputError(file, strf("'%s.%s' must be a list of %zu numbers", key.c_str(), name, n));
    std::vector<double> out;
    for (const auto& x : v) {
      try {
        out.push_back(x.as<double>());
      } catch (const YAML::Exception&) {
        throw InputError(file, strf("'%s.%s' must hold numbers", key.c_str(), name));
      }
      if (!std::isfinite(out.back())) throw InputError(file, strf("'%s.%s' must be finite", key.c_str(), name));
    }
    return out;
  };
  const auto t = numbers("translation_m", 3);
  const auto q = numbers("quaternion_xyzw", 4);
  const Eigen::Quaterniond quat(q[3], q[0], q[1], q[2]);
  if (std::abs(quat.norm() - 1.0) > 1e-2)
    throw InputError(file, strf("'%s.quaternion_xyzw' must have unit norm, has %.6g", key.c_str(), quat.norm()));
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = quat.normalized().toRotationMatrix();
  T.translation() = Eigen::Vector3d(t[0], t[1], t[2]);
  return T;
}

}  // namespace

void read_extrinsics(const fs::path& yaml_file, io::SessionMeta& meta) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(yaml_file.string());
  } catch (const YAML::BadFile&) {
    throw InputError(yaml_file, "cannot read the extrinsics file");
  } catch (const YAML::Exception& e) {
    throw InputError(yaml_file, std::string("not valid YAML: ") + e.what());
  }
  if (root.IsMap() && root["extrinsics"]) root = root["extrinsics"];
  if (!root.IsMap()) throw InputError(yaml_file, "must be a map with T_base_lidar and/or T_base_imu");
  bool any = false;
  for (const auto& kv : root) {
    const std::string k = kv.first.as<std::string>();
    if (k == "T_base_lidar") meta.T_base_lidar = read_pose(kv.second, yaml_file, k);
    else if (k == "T_base_imu") meta.T_base_imu = read_pose(kv.second, yaml_file, k);
    else throw InputError(yaml_file, "unknown key '" + k + "' (expected T_base_lidar, T_base_imu)");
    any = true;
  }
  if (!any) throw InputError(yaml_file, "holds neither T_base_lidar nor T_base_imu");
}

StagingDir::StagingDir(const fs::path& out, bool replace)
    : out_(fs::absolute(out).lexically_normal()), replace_(replace) {
  if (out_.has_filename() == false) out_ = out_.parent_path();
  if (fs::exists(out_) && !replace_)
    throw ConfigError(out_.string() + " already exists (remove it, or pass --force to replace it)");
  if (!fs::is_directory(out_.parent_path()))
    throw ConfigError(out_.parent_path().string() + ": the folder for --out does not exist");
  tmp_ = out_.parent_path() / (out_.filename().string() + ".tmp." + std::to_string(::getpid()));
  fs::remove_all(tmp_);
  fs::create_directories(tmp_ / "lidar");
}

StagingDir::~StagingDir() {
  if (committed_) return;
  std::error_code ec;
  fs::remove_all(tmp_, ec);
}

void StagingDir::commit() {
  if (replace_ && fs::exists(out_)) fs::remove_all(out_);
  fs::rename(tmp_, out_);
  committed_ = true;
}

std::string scan_name(size_t index) {
  char name[32];
  std::snprintf(name, sizeof name, "%06zu.pcd", index);
  return name;
}

}  // namespace detail

namespace {

std::string number(const nlohmann::json& v) {
  if (v.is_number_float()) return strf("%.4g", v.get<double>());
  return v.dump();
}

}  // namespace

std::string to_text(const nlohmann::json& facts) {
  std::ostringstream s;
  if (facts.contains("bag")) {
    s << "bag          " << facts["bag"].get<std::string>() << "\n";
    if (facts.contains("format")) s << "format       " << facts["format"].get<std::string>() << "\n";
    s << "version      " << facts.value("bag_version", "") << ", " << facts.value("size_bytes", 0)
      << " bytes, compression " << facts.value("compression", "") << "\n";
    s << "span         " << number(facts.value("start_s", 0.0)) << " .. " << number(facts.value("end_s", 0.0))
      << " s (" << number(facts.value("duration_s", 0.0)) << " s)\n";
    s << "topics\n";
    for (const auto& t : facts["topics"])
      s << "  " << t["topic"].get<std::string>() << "  " << t["type"].get<std::string>() << "  "
        << t["messages"].get<size_t>() << " msgs  " << number(t["rate_hz"]) << " Hz\n";
  } else {
    s << "pcd folder   " << facts.value("pcd_dir", "") << "\n";
    s << "scans        " << facts.value("files", 0) << " files, stamps from "
      << facts.value("stamps_from", "") << ", " << number(facts.value("rate_hz", 0.0)) << " Hz\n";
  }
  if (facts.contains("lidar_fields")) {
    s << "lidar fields " << facts["lidar_fields"].get<std::string>() << "\n";
    s << "point time   " << facts.value("point_time", nlohmann::json("none")).dump() << "\n";
  }
  if (facts.contains("selected")) {
    s << "import takes";
    for (const auto& [k, v] : facts["selected"].items()) s << "  " << k << "=" << v.get<std::string>();
    s << "\n";
  }
  for (const auto& w : facts.value("warnings", nlohmann::json::array()))
    s << "warning: " << w.get<std::string>() << "\n";
  return s.str();
}

}  // namespace gs::import
