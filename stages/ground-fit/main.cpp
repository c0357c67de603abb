// groundslam-ground-fit: the ground plane under each key-frame, CP form, Σ_Π.
#include "stages/ground-fit/ground_fit.hpp"

int main(int argc, char** argv) {
  using gs::ground_fit::GroundFitConfig;
  return gs::run_stage<GroundFitConfig>(
      argc, argv,
      {"ground-fit",
       "ground near the path in each key-frame's local map: RANSAC, then the weighted "
       "Gauss-Newton CP fit of eqs. (7)-(13) with its covariance"},
      [](const GroundFitConfig& config, gs::StageContext& ctx) { gs::ground_fit::run(config, ctx); });
}
