#include "io/tilt_check.hpp"

#include <cmath>
#include <map>

#include "io/json_artifact.hpp"
#include "pipeline/errors.hpp"

namespace gs::io {
namespace fs = std::filesystem;
using json = nlohmann::json;

int TiltCheck::count(const std::string& verdict) const {
  int n = 0;
  for (const TiltVerdict& v : keyframes) n += v.verdict == verdict;
  return n;
}

json tilt_check_json(const TiltCheck& c) {
  json doc = {{"checked", c.checked},
              {"trusted", c.trusted},
              {"threshold_chi2", c.threshold_chi2},
              {"max_inflation", c.max_inflation},
              {"run_windows", c.run_windows},
              {"run_chi2", c.run_chi2},
              {"run_threshold_chi2", c.run_threshold_chi2},
              {"shared_fits", c.shared_fits},
              {"shared_offset_deg", c.shared_offset_deg},
              {"shared_sigma_deg", c.shared_sigma_deg},
              {"priors", int(c.keyframes.size())},
              {"passed", c.count("pass")},
              {"inflated", c.count("inflated")},
              {"dropped", c.count("dropped")},
              {"keyframes", json::array()}};
  for (const TiltVerdict& v : c.keyframes)
    doc["keyframes"].push_back({{"id", v.keyframe},
                                {"verdict", v.verdict},
                                {"sigma_scale", v.sigma_scale},
                                {"reason", v.reason},
                                {"chi2_relative", v.chi2_relative},
                                {"chi2_absolute", v.chi2_absolute},
                                {"level_fits", v.level_fits}});
  return doc;
}

void write_tilt_check(const fs::path& file, const TiltCheck& check) {
  write_artifact(file, tilt_check_json(check), "groundslam.tilt_check", 1);
}

TiltCheck read_tilt_check(const fs::path& file) {
  const json doc = read_artifact(file, "groundslam.tilt_check", 1);
  TiltCheck c;
  try {
    c.checked = doc.at("checked").get<bool>();
    c.trusted = doc.at("trusted").get<bool>();
    c.threshold_chi2 = doc.at("threshold_chi2").get<double>();
    c.max_inflation = doc.at("max_inflation").get<double>();
    c.run_windows = json_int(doc, "run_windows", file, "tilt check", 0);
    c.run_chi2 = doc.at("run_chi2").get<double>();
    c.run_threshold_chi2 = doc.at("run_threshold_chi2").get<double>();
    c.shared_fits = json_int(doc, "shared_fits", file, "tilt check", 0);
    c.shared_offset_deg = doc.at("shared_offset_deg").get<double>();
    c.shared_sigma_deg = doc.at("shared_sigma_deg").get<double>();
    if (!(c.shared_sigma_deg >= 0.0 && std::isfinite(c.shared_sigma_deg)))
      throw InputError(file, "shared_sigma_deg must be a number >= 0");
    for (const json& k : doc.at("keyframes")) {
      TiltVerdict v;
      v.keyframe = json_int(k, "id", file, "tilt verdict", 0);
      const std::string where = "key-frame " + std::to_string(v.keyframe);
      v.verdict = k.at("verdict").get<std::string>();
      if (v.verdict != "pass" && v.verdict != "inflated" && v.verdict != "dropped")
        throw InputError(file, where + ": verdict must be pass, inflated or dropped, not '" + v.verdict + "'");
      v.sigma_scale = k.at("sigma_scale").get<double>();
      if (!(v.sigma_scale >= 1.0 && std::isfinite(v.sigma_scale)))
        throw InputError(file, where + ": sigma_scale must be a number >= 1");
      v.reason = k.at("reason").get<std::string>();
      v.chi2_relative = k.at("chi2_relative").get<double>();
      v.chi2_absolute = k.at("chi2_absolute").get<double>();
      v.level_fits = json_int(k, "level_fits", file, where, 0);
      c.keyframes.push_back(v);
    }
  } catch (const json::exception& e) {
    throw InputError(file, std::string("malformed tilt check: ") + e.what());
  }
  return c;
}

std::vector<pose_graph::TiltObservation> apply_tilt_check(const std::vector<pose_graph::TiltObservation>& priors,
                                                          const TiltCheck& check) {
  std::map<int, const TiltVerdict*> by_kf;
  for (const TiltVerdict& v : check.keyframes) by_kf[v.keyframe] = &v;
  std::vector<pose_graph::TiltObservation> out;
  for (pose_graph::TiltObservation o : priors) {
    const auto it = by_kf.find(o.keyframe);
    if (it == by_kf.end() || it->second->verdict == "dropped") continue;
    const double shared_rad = check.shared_sigma_deg * 3.14159265358979323846 / 180.0;
    o.sigma_rad = std::hypot(o.sigma_rad * it->second->sigma_scale, shared_rad);
    out.push_back(o);
  }
  return out;
}

}  // namespace gs::io
