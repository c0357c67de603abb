// groundslam-associate: ground planes of consecutive key-frames into landmarks, landmarks into floors.
#include "stages/associate/associate.hpp"

int main(int argc, char** argv) {
  using gs::associate::AssociateConfig;
  return gs::run_stage<AssociateConfig>(
      argc, argv,
      {"associate",
       "ground landmarks from consecutive key-frames' planes (eqs. (14)-(17), chi-square test) and "
       "floors from level landmarks"},
      [](const AssociateConfig& config, gs::StageContext& ctx) { gs::associate::run(config, ctx); });
}
