// groundslam-simulate --preset NAME [--seed N] --out DIR [--config FILE] [--set key=value]...
// The preset chooses the starting config; the file's `simulate` section and
// --set override it; --seed overrides `seed`.
#include <CLI/CLI.hpp>
#include <optional>

#include "pipeline/log.hpp"
#include "pipeline/runtime.hpp"
#include "stages/simulate/simulate.hpp"

int main(int argc, char** argv) {
  using namespace gs;
  std::string preset = "garage", out;
  std::optional<int> seed;
  sim::SimulateConfig config;
  ConfigHooks hooks{
      [&](const config::Source& source) {
        config = sim::preset_config(preset);
        if (!source.file.empty())
          config::read_into(config, config::read_section(source.file, "simulate"), "simulate",
                            source.file.string());
        if (!source.sets.empty())
          config::read_into(config, config::sets_node(source.sets, "simulate"), "simulate", "--set");
        if (seed) config.seed = *seed;
        sim::validate(config);
      },
      [&] { return config::to_yaml(config, "simulate"); },
      [&] { return config::to_json(config); }};
  const StageSpec spec{"simulate", "synthetic session (LiDAR, IMU, wheel, ground truth) of a preset site",
                       false, false, false};
  return run_stage(
      argc, argv, spec, hooks,
      [&](StageContext& ctx) {
        if (out.empty()) throw ConfigError("--out DIR is required (see --help)");
        const sim::SimulateResult r = sim::simulate_session(config, out, preset);
        log::info(strf("wrote %s: %zu scans, %zu points, %.0f m in %.1f s of driving", out.c_str(), r.scans,
                       r.points, r.route_length_m, r.duration_s));
      },
      [&](CLI::App& app) {
        std::string list;
        for (const auto& n : sim::preset_names()) list += (list.empty() ? "" : " | ") + n;
        app.add_option("--preset", preset, "site and sensor preset: " + list + " (default garage)");
        app.add_option("--seed", seed, "random seed (overrides the config's seed)");
        app.add_option("--out", out, "session folder to write (created; must be new, empty, or an earlier "
                                     "groundslam-simulate output; required)");
      });
}
