// groundslam-info: what a recording holds.
//   groundslam-info --session DIR [--json]   a native session or KITTI sequence
//   groundslam-info --bag BAG [--json]       a ROS 1 or ROS 2 bag (before import)
//   groundslam-info --pcd-dir DIR [--json]   a folder of PCD scans (before import)
//   groundslam-info --session DIR --check    the pre-flight check of make map: headers,
//                                            sizes, stamps, sensor files; no point decoded
#include <CLI/CLI.hpp>
#include <chrono>
#include <cstring>
#include <iostream>

#include "pipeline/errors.hpp"
#include "pipeline/log.hpp"
#include "pipeline/runtime.hpp"
#include "stages/import/import.hpp"
#include "stages/info/info.hpp"
#include "stages/info/preflight.hpp"

namespace {
bool has_option(int argc, char** argv, const char* name) {
  for (int i = 1; i < argc; ++i)
    if (std::strcmp(argv[i], name) == 0 || std::strncmp(argv[i], (std::string(name) + "=").c_str(), std::strlen(name) + 1) == 0)
      return true;
  return false;
}
}  // namespace

int main(int argc, char** argv) {
  bool as_json = false, check = false;
  std::string bag, pcd_dir;
  const bool raw_source = has_option(argc, argv, "--bag") || has_option(argc, argv, "--pcd-dir");
  const gs::StageSpec spec{"info", "what a recording holds: scans, rates, points, sensors, gaps",
                           !raw_source, false};
  return gs::run_stage<gs::info::InfoConfig>(
      argc, argv, spec,
      [&](const gs::info::InfoConfig& config, gs::StageContext& ctx) {
        nlohmann::json facts;
        if (check) {
          if (!bag.empty() || !pcd_dir.empty()) throw gs::ConfigError("--check takes a --session");
          const auto start = std::chrono::steady_clock::now();
          facts = gs::info::preflight(gs::io::open_session(ctx.session));
          const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
          if (as_json) {
            std::cout << facts.dump(2) << "\n";
          } else {
            std::cout << gs::strf("groundslam: pre-flight ok: %zu scans (headers and sizes)",
                                  facts["scans"].get<size_t>());
            for (const char* k : {"imu_samples", "wheel_samples", "ground_truth_poses"})
              if (facts.contains(k)) std::cout << ", " << facts[k].get<size_t>() << " " << k;
            std::cout << gs::strf(" (%.2f s)\n", s);
          }
          return;
        }
        if (!bag.empty()) {
          facts = gs::import::describe_bag(bag);
        } else if (!pcd_dir.empty()) {
          facts = gs::import::describe_pcd_dir(pcd_dir);
        } else {
          facts = gs::info::describe(gs::io::open_session(ctx.session), config);
        }
        const bool native = bag.empty() && pcd_dir.empty();
        std::cout << (as_json ? facts.dump(2) + "\n" : native ? gs::info::to_text(facts) : gs::import::to_text(facts))
                  << std::flush;
        if (native && facts["bad_scans"].get<size_t>() > 0)
          throw gs::InputError(ctx.session, std::to_string(facts["bad_scans"].get<size_t>()) +
                                                " scan(s) cannot be read (listed above)");
      },
      [&](CLI::App& app) {
        app.add_flag("--json", as_json, "print the facts as JSON");
        app.add_flag("--check", check,
                     "pre-flight check only: every scan's header against its size, the stamps, the sensor "
                     "files (no point decoded); exit 3 naming the first bad file");
        app.add_option("--bag", bag, "describe a bag instead of a session: ROS 1 .bag, rosbag2 folder, .mcap or .db3 "
                       "(topics, types, rates, fields)");
        app.add_option("--pcd-dir", pcd_dir, "describe a folder of PCD scans instead of a session");
      });
}
