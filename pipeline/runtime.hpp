// The stage runtime: the common command line, config loading, logging, the
// qa.json writer and the mapping of errors to exit codes (DESIGN.md, "The
// stage contract"). A stage's main() is one call:
//
//   int main(int argc, char** argv) {
//     return gs::run_stage<OdometryConfig>(argc, argv, {"odometry", "LiDAR odometry"},
//         [](const OdometryConfig& config, gs::StageContext& ctx) { run(config, ctx); });
//   }
#pragma once

#include <filesystem>
#include <functional>
#include <optional>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "pipeline/config.hpp"
#include "pipeline/qa.hpp"

namespace CLI {
class App;
}

namespace gs {

struct StageSpec {
  std::string name;            // "odometry": the binary is groundslam-<name>, the folder WORK/<name>
  std::string summary;         // one line for --help
  bool needs_session = true;   // --session required
  bool needs_work = true;      // --work required; the stage writes WORK/<name>/
  bool per_floor = false;      // accepts --floor K (writes floor_K.*)
};

struct StageContext {
  std::filesystem::path session;   // empty when the stage takes none
  std::filesystem::path work;      // empty when the stage takes none
  std::filesystem::path out;       // WORK/<stage>
  std::optional<int> floor;        // --floor K of a per-floor stage
  int threads = 1;                 // --threads, applied to OpenMP
  Qa qa;
  // The name a per-floor stage gives its artifacts: "floor_K.<suffix>" or "<suffix>".
  std::filesystem::path artifact(const std::string& suffix) const;
};

// The config profile a session runs with when no --config is given:
// config/kitti.yaml for a KITTI-layout folder, none (struct defaults) otherwise.
std::filesystem::path default_profile(const std::filesystem::path& session);
// The project's config/ folder (compiled in; GROUNDSLAM_CONFIG_DIR overrides).
std::filesystem::path config_dir();

struct ConfigHooks {
  std::function<void(const config::Source&)> load;  // throws ConfigError
  std::function<std::string()> yaml;                 // effective config as YAML
  std::function<nlohmann::json()> json;              // effective config as JSON
};

int run_stage(int argc, char** argv, const StageSpec& spec, const ConfigHooks& hooks,
              const std::function<void(StageContext&)>& body,
              const std::function<void(CLI::App&)>& add_options = {});

// Config structs with a validate() member (ConfigError when a value is out of
// range) are validated on load, so --print-config never prints a config the
// stage would refuse.
template <class Config, class = void>
struct has_validate : std::false_type {};
template <class Config>
struct has_validate<Config, std::void_t<decltype(std::declval<const Config&>().validate())>> : std::true_type {};

template <class Config>
int run_stage(int argc, char** argv, const StageSpec& spec,
              const std::function<void(const Config&, StageContext&)>& body,
              const std::function<void(CLI::App&)>& add_options = {}) {
  Config config;
  ConfigHooks hooks{
      [&](const config::Source& s) {
        config = config::load<Config>(s, spec.name);
        if constexpr (has_validate<Config>::value) config.validate();
      },
      [&] { return config::to_yaml(config, spec.name); },
      [&] { return config::to_json(config); }};
  return run_stage(argc, argv, spec, hooks, [&](StageContext& ctx) { body(config, ctx); },
                   add_options);
}

}  // namespace gs
