// groundslam-assemble-map: per-floor and whole-site PCD + OctoMap maps with their QA.
#include <CLI/CLI.hpp>

#include "stages/assemble-map/assemble_map.hpp"

int main(int argc, char** argv) {
  using gs::assemble_map::AssembleMapConfig;
  gs::StageSpec spec{"assemble-map",
                     "the maps: compensated scans under the final poses, voxel-filtered PCD and OctoMap, "
                     "per floor (--floor K) or for the whole site (merging the floors' QA), the site with "
                     "floors in the same pass over the scans (--floors K,K,...)"};
  spec.per_floor = true;
  std::vector<int> floors;
  return gs::run_stage<AssembleMapConfig>(
      argc, argv, spec,
      [&](const AssembleMapConfig& config, gs::StageContext& ctx) { gs::assemble_map::run(config, ctx, floors); },
      [&](CLI::App& app) {
        app.add_option("--floors", floors,
                       "site run: also assemble these floors (floor_K.*) in its one pass over the scans")
            ->delimiter(',')
            ->check(CLI::NonNegativeNumber);
      });
}
